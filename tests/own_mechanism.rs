//! `examples/own-mechanism` is a crate outside the workspace (its own `[workspace]`, path
//! dependencies on `generated` and `runtime`): build and run it as its own cargo project, as a
//! user would, and check from its output that it balances its reaction-wheel pendulum.
//!
//! It builds into its own target directory under this one, so that it does not wait for the
//! workspace's build lock; the first run compiles its dependencies (about 100 s on two cores),
//! later runs only what changed. `--locked`: its Cargo.lock pins the workspace's versions, so
//! no network is needed once the workspace's crates are fetched.

use std::path::Path;
use std::process::Command;

/// The number after the `: ` of the line of `text` that starts with `label`.
fn value_of(text: &str, label: &str) -> Option<f64> {
    let line = text.lines().find(|l| l.starts_with(label))?;
    let (_, value) = line.rsplit_once(": ")?;
    value.split_whitespace().next()?.parse().ok()
}

#[test]
fn the_out_of_tree_example_builds_and_balances_its_own_mechanism() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = root.join("examples/own-mechanism/Cargo.toml");
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("own-mechanism");
    let out = Command::new(env!("CARGO"))
        .args(["run", "--release", "--locked", "--quiet", "--manifest-path"])
        .arg(&manifest)
        .env("CARGO_TARGET_DIR", &target)
        .output()
        .expect("cargo runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "examples/own-mechanism failed ({}); if its Cargo.lock is out of date after a \
         dependency change in the workspace, refresh it with `cargo update --workspace \
         --manifest-path examples/own-mechanism/Cargo.toml`\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status
    );
    // The first row of the table: the start is well away from upright.
    let first = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("0.00 "))
        .unwrap_or_else(|| panic!("no first row:\n{stdout}"));
    let start: f64 = first.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(
        start.abs() > 0.3,
        "start {start} rad from upright:\n{stdout}"
    );
    let rows = stdout
        .lines()
        .filter(|l| l.split_whitespace().count() == 6)
        .count();
    assert!(rows > 20, "{rows} rows:\n{stdout}");
    let final_error = value_of(&stdout, "final |theta - pi|")
        .unwrap_or_else(|| panic!("no final error:\n{stdout}"));
    let hold_error = value_of(&stdout, "worst |theta - pi| over the last")
        .unwrap_or_else(|| panic!("no worst error over the last second:\n{stdout}"));
    assert!(
        final_error < 0.05,
        "final error {final_error} rad:\n{stdout}"
    );
    assert!(
        hold_error < 0.05,
        "error over the last second {hold_error} rad:\n{stdout}"
    );
    assert!(final_error <= hold_error, "{stdout}");
    assert!(stdout.contains("fallback steps: 0,"), "{stdout}");
    assert!(stdout.lines().any(|l| l == "stabilised"), "{stdout}");
}

/// A user's copy of the example whose spec has an error (an unknown symbol in the potential
/// energy): the build fails with that one error, at the spec's line and column, and nothing
/// else: the stubs `model!` emits beside a spec error have the sizes, names, parameter fields,
/// `Params` methods and constants of a successful expansion, so that neither the example's
/// code (`[f64; 4]` states, `Params { m_w: ... }`, `rk4(&plant, ...)`) nor the `Model` and
/// `Outputs` impls of `generated::model!` add errors of their own.
#[test]
fn a_spec_error_in_a_copy_of_the_example_is_the_only_error_of_its_build() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let example = root.join("examples/own-mechanism");
    let copy = Path::new(env!("CARGO_TARGET_TMPDIR")).join("own-mechanism-broken-spec");
    let _ = std::fs::remove_dir_all(&copy);
    std::fs::create_dir_all(copy.join("src")).unwrap();
    std::fs::copy(example.join("src/main.rs"), copy.join("src/main.rs")).unwrap();
    // A package name of its own: cargo hashes a path package's units by its path relative to
    // its workspace root, so under the example's name the copy's build would be the example's
    // unit in the shared target directory, and fresh whenever the test above built the
    // example after the copy was written (it was, once: the broken spec "built").
    let rename = |text: String| {
        assert_eq!(text.matches("name = \"own-mechanism\"").count(), 1);
        text.replace(
            "name = \"own-mechanism\"",
            "name = \"own-mechanism-broken-spec\"",
        )
    };
    let lock = std::fs::read_to_string(example.join("Cargo.lock")).unwrap();
    std::fs::write(copy.join("Cargo.lock"), rename(lock)).unwrap();
    let manifest = std::fs::read_to_string(example.join("Cargo.toml")).unwrap();
    let manifest = rename(manifest.replace("../../", &format!("{}/", root.display())));
    assert_eq!(manifest.matches(&*root.display().to_string()).count(), 2);
    std::fs::write(copy.join("Cargo.toml"), manifest).unwrap();
    let spec = std::fs::read_to_string(example.join("reaction_wheel.toml")).unwrap();
    let good = "potential = \"(m_b*l_b + m_w*l)*g*(1 - cos(theta))\"";
    assert!(spec.contains(good));
    let spec = spec.replace(good, &good.replace("*g*", "*gg*"));
    std::fs::write(copy.join("reaction_wheel.toml"), &spec).unwrap();
    let line = spec.lines().position(|l| l.contains("*gg*")).unwrap() + 1;
    let column = spec.lines().nth(line - 1).unwrap().find("gg").unwrap() + 1;

    // The target directory of the test above: the dependencies are built once for both.
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("own-mechanism");
    let out = Command::new(env!("CARGO"))
        .args(["build", "--release", "--locked", "--color", "never"])
        .arg("--manifest-path")
        .arg(copy.join("Cargo.toml"))
        .env("CARGO_TARGET_DIR", &target)
        .output()
        .expect("cargo runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the broken spec built:\n{stderr}");
    let errors: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("error"))
        .filter(|l| !l.starts_with("error: could not compile"))
        .collect();
    assert_eq!(
        errors,
        [format!(
            "error: reaction_wheel.toml:{line}:{column}: energy.potential: unknown symbol `gg`"
        )],
        "\n{stderr}"
    );
    assert!(stderr.contains("due to 1 previous error"), "{stderr}");
}
