//! `furuta plant`: the CSV on stdout or in a file, and clear errors for bad arguments and
//! input tables (exit status 1, message naming the file and line), never a panic.

mod support;
use support::furuta;

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("furuta-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn plant_writes_one_row_per_step_to_stdout_and_to_a_file() {
    let dir = temp_dir("ok");
    let input = dir.join("input.csv");
    std::fs::write(&input, "t,tau1,tau2\n0,0.05,0\n0.1,0,0.001\n").unwrap();
    let out = furuta()
        .args([
            "plant",
            "--x0",
            "-0.1,0,0.2,0",
            "--duration",
            "0.2",
            "--dt",
            "0.01",
            "--input",
        ])
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines[0],
        "t,theta0,theta0_dot,theta1,theta1_dot,tau1,tau2,energy"
    );
    assert_eq!(lines.len(), 1 + 21);
    assert!(
        lines[1].starts_with("0.0,-0.1,0.0,0.2,0.0,0.05,0.0,"),
        "{}",
        lines[1]
    );
    let last: Vec<f64> = lines[21].split(',').map(|f| f.parse().unwrap()).collect();
    assert!((last[0] - 0.2).abs() < 1e-12);
    assert_eq!((last[5], last[6]), (0.0, 0.001));

    let file = dir.join("plant.csv");
    let status = furuta()
        .args([
            "plant",
            "--x0",
            "-0.1,0,0.2,0",
            "--duration",
            "0.2",
            "--dt",
            "0.01",
            "--input",
        ])
        .arg(&input)
        .arg("--out")
        .arg(&file)
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(std::fs::read_to_string(&file).unwrap(), text);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn plant_refuses_bad_arguments_and_tables_with_clear_messages() {
    let dir = temp_dir("bad");
    let input = dir.join("input.csv");
    std::fs::write(&input, "t,tau1,tau2\n0,0.05,0\n0.1,oops,0\n").unwrap();
    let run = |x0: &str, input: &std::path::Path| {
        let out = furuta()
            .args(["plant", "--x0", x0, "--duration", "1", "--input"])
            .arg(input)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run("0,0,0,0", &input);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("input.csv:3: column `tau1`: `oops` is not a finite number"),
        "{err}"
    );
    let (code, err) = run("0,0,0", &input);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("--x0 `0,0,0`: expected 4 numbers, found 3"),
        "{err}"
    );
    // The bound of a scenario's initial_state (scenario::PLAUSIBLE_STATE), not a copy of it.
    let bound = furuta::scenario::PLAUSIBLE_STATE;
    let (code, err) = run("0,0,1e308,0", &input);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("--x0 `0,0,1e308,0`: value 3 (`1e308`) is not a plausible state")
            && err.contains(&format!("within +-{bound}")),
        "{err}"
    );
    let (code, err) = run(&format!("0,{},0,0", -1.5 * bound), &input);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("value 2"), "{err}");
    // At the bound it runs (and the bad table row is what stops it).
    let (code, err) = run(&format!("0,0,{bound},0"), &input);
    assert_eq!(code, Some(1));
    assert!(err.contains("input.csv:3:"), "{err}");
    let (code, err) = run("0,0,0,0", &dir.join("missing.csv"));
    assert_eq!(code, Some(1));
    assert!(
        err.contains("missing.csv: cannot read the input table") && !err.contains(":0:"),
        "{err}"
    );
    assert!(!err.contains("panicked"));
    std::fs::remove_dir_all(&dir).unwrap();
}
