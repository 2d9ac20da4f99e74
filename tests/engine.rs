//! The symbolic engine against independent references: the emitted code against the graph
//! interpreter, spec errors with positions, `furuta codegen` output compiled by plain rustc,
//! a parameter change in a copied spec, and `furuta eval`.

mod common;

mod support;
use support::{furuta_bin, libm_rlib, scratch};

use common::Rng;
use generated::{cartpole, furuta_full, furuta_simplified};
use model_spec::eval::Evaluator;
use model_spec::{compile_file, compile_str};
use std::path::{Path, PathBuf};
use std::process::Command;

fn spec_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("model-spec/specs")
        .join(name)
}

fn spec_text(name: &str) -> String {
    std::fs::read_to_string(spec_path(name)).unwrap()
}

/// Element-wise `|a - b| <= tol * max(|b|, scale)`, with `scale` the largest magnitude in `b`
/// times 1e-3, so entries that cancel to nearly zero are judged against the block's size.
fn assert_close_elementwise(a: &[f64], b: &[f64], tol: f64, what: &str) {
    let big = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        let scale = y.abs().max(1e-3 * big).max(1e-300);
        assert!((x - y).abs() <= tol * scale, "{what}[{i}]: {x} vs {y}");
    }
}

macro_rules! emitted_vs_interpreter {
    ($module:ident, $file:literal, $seed:expr) => {{
        let model = compile_file(&spec_path($file)).unwrap();
        let f = &model.folded;
        let mut roots = f.jacobian_outputs();
        roots.push(f.energy);
        roots.extend(f.output_jacobian_outputs());
        let plan = Evaluator::new(&model.graph, &roots);
        let mut rng = Rng($seed);
        for _ in 0..200 {
            let x = rng.state(8.0);
            let (u, d) = ([rng.uniform(-0.5, 0.5)], [rng.uniform(-0.05, 0.05)]);
            let mut env = vec![0.0; model.graph.symbol_count()];
            for (s, v) in f
                .state
                .iter()
                .zip(&x)
                .chain(f.inputs.iter().zip(&u))
                .chain(f.disturbances.iter().zip(&d))
            {
                env[s.index()] = *v;
            }
            let interp = plan.run(&model.graph, &env);
            let j = $module::dynamics_jacobians(&x, &u, &d);
            let mut emitted = j.xdot.to_vec();
            emitted.extend(j.dfdx.as_flattened());
            emitted.extend(j.dfdu.as_flattened());
            emitted.extend(j.dfdd.as_flattened());
            emitted.push($module::energy(&x));
            let y = $module::outputs_jacobians(&x, &u);
            emitted.extend(y.y);
            emitted.extend(y.dydx.as_flattened());
            emitted.extend(y.dydu.as_flattened());
            assert_close_elementwise(&y.y, &$module::outputs(&x, &u), 1e-15, "outputs()");
            assert_eq!(interp.len(), emitted.len());
            assert_close_elementwise(
                &emitted,
                &interp,
                1e-13,
                concat!(stringify!($module), " emitted vs interpreter"),
            );
        }
    }};
}

#[test]
fn emitted_code_agrees_with_the_interpreter() {
    emitted_vs_interpreter!(furuta_full, "furuta_full.toml", 10);
    emitted_vs_interpreter!(furuta_simplified, "furuta_simplified.toml", 11);
    emitted_vs_interpreter!(cartpole, "cartpole.toml", 12);
}

fn first_error(file: &str, text: &str) -> model_spec::SpecError {
    match compile_str(file, text) {
        Ok(_) => panic!("{file} should be refused"),
        Err(e) => e.0[0].clone(),
    }
}

/// Line and column (1-based) of the first occurrence of `needle` in `text`.
fn position_of(text: &str, needle: &str) -> (usize, usize) {
    let at = text.find(needle).expect("needle in text");
    let line = text[..at].matches('\n').count() + 1;
    let col = at - text[..at].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

#[test]
fn spec_errors_name_the_place_and_the_problem() {
    let base = spec_text("furuta_simplified.toml");

    // Syntax error: an unterminated string.
    let text = base.replace(
        "potential = \"g*m2*l2*(1 - cos(theta1))\"",
        "potential = \"g*m2*l2*(1 - cos(theta1))",
    );
    let e = first_error("bad.toml", &text);
    assert_eq!(e.file, "bad.toml");
    assert_eq!(e.line, position_of(&text, "potential = ").0, "{e}");

    // Syntax error inside an expression: position points at the offending character.
    let text = base.replace(
        "potential = \"g*m2*l2*(1 - cos(theta1))\"",
        "potential = \"g*m2*l2*(1 - cos(theta1)))\"",
    );
    let e = first_error("bad.toml", &text);
    let (line, col) = position_of(&text, "g*m2*l2*(1 - cos(theta1)))");
    assert_eq!(
        (e.line, e.column),
        (line, col + "g*m2*l2*(1 - cos(theta1))".len()),
        "{e}"
    );
    assert_eq!(e.field, "energy.potential");
    assert!(e.message.contains("unexpected `)`"), "{e}");

    // Unknown symbol in a multi-line kinetic energy: exact line and column of the name.
    let text = base.replace(
        "+ 1/2 * J2hat * theta1_dot^2",
        "+ 1/2 * J2hat * theta2_dot^2",
    );
    let e = first_error("bad.toml", &text);
    assert_eq!((e.line, e.column), position_of(&text, "theta2_dot"), "{e}");
    assert!(e.message.contains("unknown symbol `theta2_dot`"), "{e}");
    assert_eq!(e.field, "energy.kinetic");

    // Missing parameter: m2 used but no longer declared.
    let text = base.replace(
        "m2 = { value = 0.02195, unit = \"kg\", doc = \"mass of the pendulum\" }\n",
        "",
    );
    let e = first_error("bad.toml", &text);
    assert!(e.message.contains("unknown symbol `m2`"), "{e}");
    assert_eq!((e.line, e.column), position_of(&text, "m2*L1^2"), "{e}");

    // Parameter declared without a value.
    let text = base.replace("b1 = { value = 0.0, unit", "b1 = { unit");
    let e = first_error("bad.toml", &text);
    assert!(e.message.contains("missing `value`"), "{e}");
    assert_eq!(e.field, "parameters.b1");

    // Non-positive mass and inertia, reported together.
    let text = base
        .replace("m1 = { value = 0.05,", "m1 = { value = -0.05,")
        .replace("J2 = { value = 0.00011462,", "J2 = { value = 0.0,");
    let errors = compile_str("bad.toml", &text).unwrap_err().0;
    assert_eq!(errors.len(), 2, "{errors:?}");
    assert!(
        errors[0].message.contains("a mass must be positive"),
        "{}",
        errors[0]
    );
    assert_eq!(errors[0].line, position_of(&text, "m1 = ").0);
    assert!(
        errors[1].message.contains("an inertia must be positive"),
        "{}",
        errors[1]
    );

    // A mass matrix that is not positive definite somewhere: a kinetic energy with a
    // cross term too large for its diagonal.
    let text = base.replace(
        "+ m2*L1*l2*cos(theta1)*theta0_dot*theta1_dot",
        "+ 10*m2*L1*l2*cos(theta1)*theta0_dot*theta1_dot",
    );
    let e = first_error("bad.toml", &text);
    assert!(e.message.contains("not positive definite"), "{e}");
    assert_eq!(e.field, "energy.kinetic");
    assert_eq!(e.line, position_of(&text, "  1/2 * (J0hat").0, "{e}");

    // Unknown key, and a velocity in the potential energy.
    let e = first_error(
        "bad.toml",
        &base.replace("[damping]", "[damping]\ntheta9 = \"b1\""),
    );
    assert!(e.message.contains("`theta9` is not a coordinate"), "{e}");
    let e = first_error("bad.toml", &format!("extra = 1\n{base}"));
    assert!(e.message.contains("unknown field `extra`"), "{e}");
    let e = first_error(
        "bad.toml",
        &base.replace(
            "potential = \"g*m2*l2*(1 - cos(theta1))\"",
            "potential = \"theta1_dot^2\"",
        ),
    );
    assert!(
        e.message.contains("velocity `theta1_dot` cannot appear"),
        "{e}"
    );

    // An unreadable file.
    let e = compile_file(Path::new("does/not/exist.toml")).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("does/not/exist.toml: cannot read the spec file: "),
        "{e}"
    );
}

#[test]
fn output_spec_errors_name_the_place_and_the_problem() {
    let base = spec_text("furuta_simplified.toml");
    let tip = "tip_height = { expr = \"-L2*cos(theta1)\", unit = \"m\", doc = \"pendulum tip above the pivot: -L2 hanging, +L2 upright\" }";
    assert!(base.contains(tip));
    let with = |line: &str| base.replace(tip, line);

    // An unknown symbol, at its exact line and column; in the string form too.
    let text = with("tip_height = { expr = \"-L3*cos(theta1)\" }");
    let e = first_error("bad.toml", &text);
    assert_eq!((e.line, e.column), position_of(&text, "L3*cos"), "{e}");
    assert_eq!(e.field, "outputs.tip_height");
    assert!(e.message.contains("unknown symbol `L3`"), "{e}");
    let text = with("tip_height = \"-L2*cos(theta9)\"");
    let e = first_error("bad.toml", &text);
    assert_eq!((e.line, e.column), position_of(&text, "theta9"), "{e}");
    assert!(e.message.contains("unknown symbol `theta9`"), "{e}");

    // A disturbance is not measured: refused in an output. An input is allowed.
    let e = first_error("bad.toml", &with("tip_height = \"tau2*theta1_dot\""));
    assert!(
        e.message
            .contains("disturbance `tau2` cannot appear in an output"),
        "{e}"
    );
    assert!(compile_str("ok.toml", &with("tip_height = \"tau1*theta1_dot\"")).is_ok());

    // `energy` is always there; other names may not clash either.
    let text = with("energy = \"theta1\"");
    let e = first_error("bad.toml", &text);
    assert_eq!(e.field, "outputs.energy");
    assert_eq!(
        (e.line, e.column),
        position_of(&text, "energy = \"theta1\""),
        "{e}"
    );
    assert!(e.message.contains("always output 0"), "{e}");
    let e = first_error("bad.toml", &with("m2 = \"theta1\""));
    assert!(e.message.contains("`m2` is already a parameter"), "{e}");
    let e = first_error("bad.toml", &with("\"tip height\" = \"theta1\""));
    assert!(e.message.contains("is not an identifier"), "{e}");

    // A table without `expr`, and a table with an unknown key.
    let text = with("tip_height = { unit = \"m\" }");
    let e = first_error("bad.toml", &text);
    assert!(e.message.contains("missing `expr`"), "{e}");
    assert_eq!(e.line, position_of(&text, "tip_height = { unit").0, "{e}");
    let text = with("tip_height = { expr = \"theta1\", units = \"m\" }");
    let e = first_error("bad.toml", &text);
    assert!(e.message.contains("unknown field `units`"), "{e}");
    assert_eq!(e.line, position_of(&text, "tip_height = { expr").0, "{e}");

    // An output error is reported together with an energy error.
    let text = with("tip_height = \"-L3*cos(theta1)\"").replace(
        "+ 1/2 * J2hat * theta1_dot^2",
        "+ 1/2 * J2hat * theta2_dot^2",
    );
    let errors = compile_str("bad.toml", &text).unwrap_err().0;
    assert!(
        errors.iter().any(|e| e.message.contains("`theta2_dot`"))
            && errors.iter().any(|e| e.message.contains("`L3`")),
        "{errors:?}"
    );

    // Without an [outputs] section the energy is still output 0, T + V.
    let bare = base[..base.find("[outputs]").unwrap()].to_string();
    let model = compile_str("bare.toml", &bare).unwrap();
    let f = &model.folded;
    assert_eq!(f.outputs.len(), 1);
    assert_eq!(f.dydx.len(), 1);
    let mut rng = Rng(21);
    for _ in 0..20 {
        let x = rng.state(5.0);
        let mut env = vec![0.0; model.graph.symbol_count()];
        for (s, v) in f.state.iter().zip(&x) {
            env[s.index()] = *v;
        }
        let v = Evaluator::new(&model.graph, &[f.outputs[0], f.kinetic, f.potential])
            .run(&model.graph, &env);
        assert!((v[0] - v[1] - v[2]).abs() <= 1e-15 * v[0].abs().max(1e-300));
        assert!((v[0] - furuta_simplified::energy(&x)).abs() <= 1e-13 * v[0].abs());
    }
}

#[test]
fn codegen_output_compiles_with_plain_rustc_std_and_no_std() {
    let dir = scratch("codegen");
    for spec in ["furuta_full.toml", "cartpole.toml"] {
        for no_std in [false, true] {
            let out = dir.join(format!(
                "{}{}.rs",
                spec.trim_end_matches(".toml"),
                if no_std { "_nostd" } else { "" }
            ));
            let mut cmd = Command::new(furuta_bin());
            cmd.arg("codegen").arg(spec_path(spec)).arg("-o").arg(&out);
            if no_std {
                cmd.arg("--no-std");
            }
            let status = cmd.status().unwrap();
            assert!(status.success());
            let text = std::fs::read_to_string(&out).unwrap();
            assert_eq!(text.contains("#![no_std]"), no_std);
            assert!(
                !text.contains(env!("CARGO_MANIFEST_DIR")),
                "no absolute paths in the output"
            );
            let code: Vec<&str> = text
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect();
            for bad in [
                " in ", "while ", "loop ", "if ", "match ", "Vec", "Box", "unsafe",
            ] {
                assert!(
                    !code.iter().any(|l| l.contains(bad)),
                    "straight-line, no heap: `{bad}` in {}",
                    out.display()
                );
            }
            let mut rustc = Command::new(std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into()));
            rustc
                .args([
                    "--crate-type",
                    "lib",
                    "--edition",
                    "2021",
                    "-D",
                    "warnings",
                    "--out-dir",
                ])
                .arg(&dir)
                .arg(&out);
            if no_std {
                rustc
                    .arg("--extern")
                    .arg(format!("libm={}", libm_rlib().display()));
            }
            let o = rustc.output().unwrap();
            assert!(
                o.status.success(),
                "rustc failed on {}:\n{}",
                out.display(),
                String::from_utf8_lossy(&o.stderr)
            );
        }
    }
    // The standalone file exposes the outputs: a program built against it prints them, and
    // they are the tip's position written here from the kinematics and the energy, with the
    // macro-generated Jacobians.
    let main = dir.join("use_outputs.rs");
    std::fs::write(
        &main,
        "fn main() {\n\
         let (x, u) = ([0.3, -1.2, 2.0, 0.7], [0.1]);\n\
         let j = furuta_full::outputs_jacobians(&x, &u);\n\
         let p = furuta_full::Params::default().outputs(&x, &u);\n\
         println!(\"{}\", furuta_full::OUTPUT_NAMES.join(\",\"));\n\
         for v in j.y.iter().chain(j.dydx.as_flattened()).chain(j.dydu.as_flattened()).chain(p.iter()) { println!(\"{v:?}\"); }\n\
         }\n",
    )
    .unwrap();
    let exe = dir.join("use_outputs");
    let o = Command::new(std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into()))
        .args(["--edition", "2021", "-D", "warnings", "-o"])
        .arg(&exe)
        .arg("--extern")
        .arg(format!(
            "furuta_full={}",
            dir.join("libfuruta_full.rlib").display()
        ))
        .arg(&main)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(&exe).output().unwrap();
    let text = String::from_utf8(o.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("energy,tip_x,tip_y,tip_height,motor_power,pendulum_energy,pump_phase")
    );
    let v: Vec<f64> = lines.map(|l| l.parse().unwrap()).collect();
    let (x, u): ([f64; 4], [f64; 1]) = ([0.3, -1.2, 2.0, 0.7], [0.1]);
    let (big_l1, big_l2) = (0.25, 0.25);
    let (s0, c0, s1, c1) = (x[0].sin(), x[0].cos(), x[2].sin(), x[2].cos());
    let want_y = [
        furuta_full::energy(&x),
        big_l1 * c0 - big_l2 * s0 * s1,
        big_l1 * s0 + big_l2 * c0 * s1,
        -big_l2 * c1,
        u[0] * x[1],
        // The pendulum's own energy: the total with the arm at rest.
        furuta_full::energy(&[x[0], 0.0, x[2], x[3]]),
        -x[3] * c1,
    ];
    let j = furuta_full::outputs_jacobians(&x, &u);
    let mut want: Vec<f64> = want_y.to_vec();
    want.extend(j.dydx.as_flattened());
    want.extend(j.dydu.as_flattened());
    want.extend(want_y);
    assert_eq!(v.len(), want.len());
    assert_close_elementwise(&v, &want, 1e-14, "standalone outputs");

    // The same spec gives the same bytes.
    let a = Command::new(furuta_bin())
        .arg("codegen")
        .arg(spec_path("furuta_full.toml"))
        .output()
        .unwrap()
        .stdout;
    let b = Command::new(furuta_bin())
        .arg("codegen")
        .arg(spec_path("furuta_full.toml"))
        .output()
        .unwrap()
        .stdout;
    assert_eq!(a, b);
}

#[test]
fn codegen_reports_spec_errors_and_exits_nonzero() {
    let dir = scratch("codegen_err");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        spec_text("cartpole.toml").replace("mp*g*l*(1 - cos(phi))", "mp*g*l*(1 - cos(psi))"),
    )
    .unwrap();
    let o = Command::new(furuta_bin())
        .arg("codegen")
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("bad.toml:") && err.contains("unknown symbol `psi`"),
        "{err}"
    );
}

#[test]
fn codegen_names_a_missing_spec_file_without_a_made_up_line_and_column() {
    let dir = scratch("codegen_missing");
    let missing = dir.join("nonexist.toml");
    let o = Command::new(furuta_bin())
        .arg("codegen")
        .arg(&missing)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(o.stdout.is_empty());
    let err = String::from_utf8_lossy(&o.stderr);
    let want = format!("{}: cannot read the spec file: ", missing.display());
    assert!(err.starts_with(&want), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!err.contains(":0") && !err.contains("(file)"), "{err}");
}

#[test]
fn doubling_m2_in_a_copied_spec_changes_the_physics_as_expected() {
    let base = spec_text("furuta_full.toml");
    let doubled = base.replace("m2 = { value = 0.02195,", "m2 = { value = 0.0439,");
    assert_ne!(base, doubled);
    let eval = |text: &str, x: [f64; 4]| {
        let model = compile_str("copy.toml", text).unwrap();
        let f = &model.folded;
        let mut roots: Vec<_> = f.mass.iter().flatten().copied().collect();
        roots.push(f.potential);
        roots.push(f.xdot[3]);
        let mut env = vec![0.0; model.graph.symbol_count()];
        for (s, v) in f.state.iter().zip(&x) {
            env[s.index()] = *v;
        }
        Evaluator::new(&model.graph, &roots).run(&model.graph, &env)
    };
    let (m2, big_l1, l2, d2) = (0.02195, 0.25, 0.125, 0.01);
    let mut rng = Rng(20);
    for _ in 0..20 {
        let x = rng.state(3.0);
        let (a, b) = (eval(&base, x), eval(&doubled, x));
        let (s, c) = x[2].sin_cos();
        // T and V are linear in m2: the change is m2 times the m2-part of M and V.
        let j2xx = m2 * d2 * d2 / 8.0;
        let dm = [
            m2 * big_l1 * big_l1 + m2 * l2 * l2 * s * s + j2xx * c * c,
            m2 * big_l1 * l2 * c,
            m2 * big_l1 * l2 * c,
            m2 * l2 * l2,
        ];
        for k in 0..4 {
            assert!(
                (b[k] - a[k] - dm[k]).abs() < 1e-15,
                "M[{k}]: {} vs {}",
                b[k] - a[k],
                dm[k]
            );
        }
        assert!((b[4] - 2.0 * a[4]).abs() < 1e-14, "V doubles");
    }
    // Hanging at rest, tilted by 0.1 rad: with twice the pendulum mass the gravity torque
    // doubles but so does most of the inertia; the pendulum's acceleration changes, and stays
    // restoring.
    let x = [0.0, 0.0, 0.1, 0.0];
    let (a, b) = (eval(&base, x)[5], eval(&doubled, x)[5]);
    assert!(a < 0.0 && b < 0.0 && a != b);
}

#[test]
fn eval_command_answers_each_line_and_flags_bad_ones() {
    use std::io::Write;
    let input = "{\"x\":[0.1,0.2,3.0,-0.4],\"u\":0.05,\"d\":0.001}\n{\"x\":[1,2]}\nnot json\n{\"x\":[0.5,-1.0,1.0,2.0],\"u\":-0.1,\"d\":0}\n";
    let run = |args: &[&str]| {
        let mut child = Command::new(furuta_bin())
            .args(args)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(input.as_bytes())
            .unwrap();
        child.wait_with_output().unwrap()
    };
    let spec = spec_path("furuta_full.toml").display().to_string();
    let builtin = run(&["eval", "--model", "full"]);
    let interpreted = run(&["eval", "--spec", &spec]);
    for o in [&builtin, &interpreted] {
        assert_eq!(o.status.code(), Some(1));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("line 2:")
                && err.contains("line 3:")
                && !err.contains("line 1:")
                && !err.contains("line 4:"),
            "{err}"
        );
    }
    let parse = |o: &std::process::Output| -> Vec<serde_json::Value> {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    // One output line per input line: lines 2 and 3 answered in their place with their error.
    let (all_a, all_b) = (parse(&builtin), parse(&interpreted));
    for all in [&all_a, &all_b] {
        assert_eq!(all.len(), 4);
        for (i, line) in [(1usize, 2), (2, 3)] {
            assert_eq!(all[i]["line"], line, "{}", all[i]);
            assert!(all[i]["error"].is_string() && all[i].get("xdot").is_none());
        }
    }
    let good = |all: &[serde_json::Value]| vec![all[0].clone(), all[3].clone()];
    let (a, b) = (good(&all_a), good(&all_b));
    assert!(a.iter().chain(&b).all(|v| v["xdot"].is_array()));
    let flat = |v: &serde_json::Value| -> Vec<f64> {
        let mut out = Vec::new();
        fn walk(v: &serde_json::Value, out: &mut Vec<f64>) {
            match v {
                serde_json::Value::Array(a) => a.iter().for_each(|e| walk(e, out)),
                serde_json::Value::Object(o) => o.values().for_each(|e| walk(e, out)),
                serde_json::Value::Number(n) => out.push(n.as_f64().unwrap()),
                _ => {}
            }
        }
        walk(v, &mut out);
        out
    };
    for (x, y) in a.iter().zip(&b) {
        assert_close_elementwise(&flat(x), &flat(y), 1e-12, "builtin vs --spec");
        assert_eq!(x["dfdx"].as_array().unwrap().len(), 4);
        assert_eq!(x["M"].as_array().unwrap().len(), 2);
        assert_eq!(x["y"].as_array().unwrap().len(), furuta_full::NY);
        assert_eq!(x["dydx"].as_array().unwrap().len(), furuta_full::NY);
        assert_eq!(x["dydu"].as_array().unwrap().len(), furuta_full::NY);
        assert_eq!(x["y"][0], x["energy"]);
    }
    // The outputs are the generated code's, to full precision.
    let (x, u) = ([0.1, 0.2, 3.0, -0.4], [0.05]);
    let j = furuta_full::outputs_jacobians(&x, &u);
    let nums = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .flat_map(|e| match e {
                serde_json::Value::Array(r) => r.iter().map(|n| n.as_f64().unwrap()).collect(),
                n => vec![n.as_f64().unwrap()],
            })
            .collect()
    };
    assert_eq!(nums(&a[0]["y"]), j.y.to_vec());
    assert_eq!(nums(&a[0]["dydx"]), j.dydx.as_flattened().to_vec());
    assert_eq!(nums(&a[0]["dydu"]), j.dydu.as_flattened().to_vec());
    assert_close_elementwise(&nums(&b[0]["y"]), &j.y, 1e-13, "--spec y");
    assert_close_elementwise(
        &nums(&b[0]["dydx"]),
        j.dydx.as_flattened(),
        1e-13,
        "--spec dydx",
    );
    // And the first answer is the generated code's.
    let xdot = furuta_full::dynamics(&[0.1, 0.2, 3.0, -0.4], &[0.05], &[0.001]);
    let got: Vec<f64> = a[0]["xdot"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(got, xdot.to_vec(), "full double precision round-trips");
}
