//! `furuta simulate`, `furuta run-all` and `furuta control` end to end: the files they write
//! (whole CSVs with the documented columns, valid PNGs, SVGs, summary.md), and `control`'s
//! answers to good and bad lines.

mod support;
use support::{furuta, scenario};

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;

fn temp_dir(tag: &str) -> PathBuf {
    support::temp_dir("loop", tag)
}

/// A copy of a shipped scenario with a shorter duration, in `dir`.
fn short_copy(dir: &Path, name: &str, duration: f64) -> PathBuf {
    let text = std::fs::read_to_string(scenario(name)).unwrap();
    let text = text.replace("duration = 20.0", &format!("duration = {duration}"));
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// `furuta simulate PATH --out OUT`: whether it succeeded, and its stderr.
fn simulate(path: &Path, out: &Path) -> (bool, String) {
    let o = furuta()
        .args(["simulate", path.to_str().unwrap(), "--out"])
        .arg(out)
        .output()
        .unwrap();
    (o.status.success(), String::from_utf8(o.stderr).unwrap())
}

/// `furuta simulate PATH --out OUT`, which must succeed: its stderr.
fn simulate_ok(path: &Path, out: &Path) -> String {
    let (ok, err) = simulate(path, out);
    assert!(ok, "{err}");
    err
}

/// Width and height from a PNG's IHDR, after checking the signature.
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(&b[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
    (be(16), be(20))
}

#[test]
fn simulate_writes_the_csv_and_the_figures() {
    let dir = temp_dir("simulate");
    let sc = short_copy(&dir, "6.4-disturbance.toml", 11.0);
    let out = dir.join("out");
    let o = furuta()
        .arg("simulate")
        .arg(&sc)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("6.4-disturbance.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        &header[..7],
        &[
            "t",
            "theta0",
            "theta0_dot",
            "theta1",
            "theta1_dot",
            "u",
            "tau2"
        ]
    );
    for col in ["status", "solve_us"] {
        assert!(header.contains(&col), "missing column {col}: {header:?}");
    }
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    assert_eq!(rows.len(), 220, "one row per 50 ms sample over 11 s");
    assert!(rows.iter().all(|r| r.len() == header.len()));
    // The pulse of 6.4 is in the tau2 column at t = 10 s, and nowhere else.
    let tau2: Vec<(f64, f64)> = rows
        .iter()
        .map(|r| (r[0].parse().unwrap(), r[6].parse().unwrap()))
        .collect();
    assert!(tau2
        .iter()
        .all(|&(t, d)| if (10.0..10.1 - 1e-9).contains(&t) {
            d == 0.01
        } else {
            d == 0.0
        }));
    // The bound |u| <= 0.35 holds in every row.
    assert!(rows
        .iter()
        .all(|r| r[5].parse::<f64>().unwrap().abs() <= 0.35 + 1e-12));
    for fig in ["6.4-disturbance-states", "6.4-disturbance-input"] {
        let (w, h) = png_size(&out.join(format!("{fig}.png")));
        assert!(w >= 400 && h >= 300, "{fig}: {w}x{h}");
        let svg = std::fs::read_to_string(out.join(format!("{fig}.svg"))).unwrap();
        assert!(
            svg.starts_with("<svg") || svg.starts_with("<?xml"),
            "{fig}.svg"
        );
    }
    // No temporary files left behind.
    assert!(std::fs::read_dir(&out).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .ends_with(".tmp")));
}

#[test]
fn a_bad_scenario_is_refused_before_anything_runs() {
    let dir = temp_dir("bad");
    let text = std::fs::read_to_string(scenario("6.2-input-bounds.toml"))
        .unwrap()
        .replace("hc = 10", "hc = 12");
    std::fs::write(dir.join("6.2-input-bounds.toml"), text).unwrap();
    std::fs::copy(
        scenario("6.1-no-input-bounds.toml"),
        dir.join("6.1-no-input-bounds.toml"),
    )
    .unwrap();
    let out = dir.join("out");
    let o = furuta()
        .args(["run-all", "--no-pulse-search", "--scenarios"])
        .arg(&dir)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("6.2-input-bounds.toml:") && err.contains("controller.hc"),
        "{err}"
    );
    assert!(!out.exists(), "nothing ran, nothing was written");
}

#[test]
fn a_log_too_big_to_allocate_is_an_error_naming_the_key() {
    // Limits raised far beyond any machine: 1e13 samples of log cannot be allocated, and that
    // is said (the file, the key), not an abort.
    let dir = temp_dir("huge");
    let text = std::fs::read_to_string(scenario("6.2-input-bounds.toml"))
        .unwrap()
        .replace("duration = 20.0", "duration = 5e11");
    let file = dir.join("huge.toml");
    std::fs::write(
        &file,
        format!("{text}\n[limits]\nmax_samples = 1000000000000000\nmax_plant_steps = 1000000000000000000\n"),
    )
    .unwrap();
    let o = furuta()
        .arg("simulate")
        .arg(&file)
        .arg("--out")
        .arg(dir.join("out"))
        .env("RUST_BACKTRACE", "1")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(
            "huge.toml: key `duration`: cannot allocate the log of 10000000000000 samples"
        ),
        "{err}"
    );
    assert!(err.contains("`max_samples`"), "{err}");
    assert!(
        !err.contains("memory allocation of") && !err.contains("panicked"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every field README lists for `control`'s answers, of its type (`xhat`, `dhat`: arrays of
/// the model's lengths, or null for a bad line before the first estimate).
fn assert_documented_fields(a: &serde_json::Value, line: usize) {
    let o = a.as_object().unwrap_or_else(|| panic!("line {line}: {a}"));
    let mut keys: Vec<&str> = o.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        [
            "deadline_missed",
            "dhat",
            "estimator",
            "solve_us",
            "status",
            "u",
            "xhat"
        ],
        "line {line}: {a}"
    );
    assert!(a["u"].is_number(), "line {line}: {a}");
    assert!(
        a["status"].is_string() && a["estimator"].is_string(),
        "line {line}: {a}"
    );
    assert!(
        a["solve_us"].is_number() && a["deadline_missed"].is_boolean(),
        "line {line}: {a}"
    );
    for (field, n) in [("xhat", 4), ("dhat", 1)] {
        let v = &a[field];
        assert!(
            v.is_null()
                || v.as_array()
                    .is_some_and(|v| v.len() == n && v.iter().all(|e| e.is_number())),
            "line {line}: {field} = {v}"
        );
    }
}

/// Runs `furuta control` on the shipped scenario `name` with the whole `input` on stdin;
/// checks that it exits 0 and returns its stdout, its stderr and the answers parsed as JSON.
fn control(name: &str, input: &[u8]) -> (String, String, Vec<serde_json::Value>) {
    let mut child = furuta()
        .arg("control")
        .arg(scenario(name))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input).unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let answers = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (
        stdout,
        String::from_utf8_lossy(&o.stderr).into_owned(),
        answers,
    )
}

#[test]
fn control_answers_a_bad_first_line_with_every_field() {
    let (_, _, answers) = control(
        "6.3-q3.toml",
        b"\xff not utf-8\n{\"t\":0.0,\"y\":[0,0,0,0]}\n",
    );
    assert_eq!(answers.len(), 2);
    for (i, a) in answers.iter().enumerate() {
        assert_documented_fields(a, i + 1);
    }
    // No estimate yet: null, and the estimator did not run.
    assert!(answers[0]["xhat"].is_null() && answers[0]["dhat"].is_null());
    assert_eq!(answers[0]["estimator"], "not_run");
    assert!(answers[1]["xhat"].is_array());
    assert_ne!(answers[1]["estimator"], "not_run");
}

#[test]
fn control_answers_an_absurd_measurement_as_a_bad_line() {
    // y = 1e20 is no rig's measurement: a bad input line (the previous plan's next input,
    // bounded), not a plan made from it; the next good line is planned from again.
    let bound = furuta::cli::sim_cmd::MAX_MEASUREMENT;
    let input = format!(
        "{{\"t\":0.0,\"y\":[0,0,0,0]}}\n{{\"t\":0.05,\"y\":[0,0,1e20,0]}}\n\
         {{\"t\":0.1,\"y\":[0,0,{},0]}}\n{{\"t\":0.15,\"y\":[0,0,{bound},0.01]}}\n\
         {{\"t\":0.2,\"y\":[0,0,0.01,0]}}\n",
        -2.0 * bound
    );
    let (_, err, answers) = control("6.4-disturbance.toml", input.as_bytes());
    assert_eq!(answers.len(), 5);
    for (i, a) in answers.iter().enumerate() {
        assert_documented_fields(a, i + 1);
    }
    let status = |i: usize| answers[i]["status"].as_str().unwrap().to_string();
    for i in [1usize, 2] {
        assert!(
            status(i).starts_with(&format!("bad_input_line_{}: `y[2]`", i + 1))
                && status(i).contains(&format!("beyond +-{bound:e}")),
            "{}",
            status(i)
        );
        let u = answers[i]["u"].as_f64().unwrap();
        assert!(u.abs() <= 0.35, "{u}");
    }
    // At the bound it is a measurement (the EKF may call it an outlier, but it is planned on).
    for i in [0usize, 3, 4] {
        assert!(
            !status(i).contains("bad_input"),
            "line {}: {}",
            i + 1,
            status(i)
        );
    }
    assert!(err.contains("line 2: `y[2]` = 1e20 is beyond"), "{err}");
}

#[test]
fn run_all_writes_every_run_and_the_summary() {
    let dir = temp_dir("runall");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    short_copy(&scenarios, "6.3-q2.toml", 3.0);
    short_copy(&scenarios, "6.3-q3.toml", 3.0);
    let out = dir.join("results");
    let o = furuta()
        .args(["run-all", "--no-pulse-search", "--scenarios"])
        .arg(&scenarios)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    for name in ["6.3-q2", "6.3-q3", "6.3-q2-seed", "6.3-q3-seed"] {
        assert!(
            summary.contains(&format!("| {name} |")),
            "{name} missing from summary.md"
        );
        assert!(out.join(format!("{name}.csv")).exists());
        png_size(&out.join(format!("{name}-states.png")));
    }
    png_size(&out.join("6.3-comparison-states.png"));
    png_size(&out.join("6.3-comparison-input.png"));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("| scenario |"), "{stdout}");
}

#[test]
fn control_answers_every_line_and_survives_bad_ones() {
    let mut input = String::new();
    input.push_str("{\"t\":0.0,\"y\":[0,0,0,0]}\n");
    input.push_str("{\"t\":0.05,\"y\":[0,0.1,0.02,0.3]}\n");
    input.push_str("this is not json\n");
    input.push_str("{\"t\":0.1,\"y\":[0,0.1]}\n");
    input.push_str("{\"t\":0.15,\"y\":[0,0.2,0.05,null]}\n");
    input.push_str("{\"t\":0.2,\"y\":[0.01,0.3,0.08,0.6]}\n");
    let (stdout, _, answers) = control("6.3-q3.toml", input.as_bytes());
    assert_eq!(answers.len(), 6, "one answer per line");
    // solve_us is printed rounded to 0.1 us: at most one digit after the point.
    for line in stdout.lines() {
        let text = line.split("\"solve_us\":").nth(1).unwrap();
        let number: String = text
            .chars()
            .take_while(|c| c.is_ascii_digit() || *c == '.')
            .collect();
        let decimals = number.split('.').nth(1).map_or(0, str::len);
        assert!(decimals <= 1, "solve_us printed as {number}: {line}");
    }
    for (i, a) in answers.iter().enumerate() {
        let u = a["u"].as_f64().unwrap();
        assert!(u.is_finite() && u.abs() <= 0.35, "line {}: u = {u}", i + 1);
        assert!(a["solve_us"].as_f64().unwrap() >= 0.0);
        assert_documented_fields(a, i + 1);
    }
    // A bad line's answer carries the last estimate (that of line 2) and says the estimator
    // did not run.
    for i in [2usize, 3, 4] {
        assert_eq!(answers[i]["xhat"], answers[1]["xhat"], "line {}", i + 1);
        assert_eq!(answers[i]["dhat"], answers[1]["dhat"], "line {}", i + 1);
        assert_eq!(answers[i]["estimator"], "not_run", "line {}", i + 1);
    }
    for (i, what) in [
        (2usize, "not valid JSON"),
        (3, "`y` has 2 values"),
        (4, "`y[3]`"),
    ] {
        let status = answers[i]["status"].as_str().unwrap();
        assert!(
            status.contains(&format!("line_{}", i + 1)) && status.contains(what),
            "{status}"
        );
    }
    for i in [0usize, 1, 5] {
        let status = answers[i]["status"].as_str().unwrap();
        assert!(!status.contains("bad_input"), "line {}: {status}", i + 1);
    }
}

#[test]
fn a_sample_time_long_against_the_upright_mode_is_warned_about_and_a_usual_one_is_not() {
    let dir = temp_dir("slow-ts");
    let text = |ts: f64| {
        format!(
            "duration = 0.5\n[controller]\nts = {ts}\nhp = 10\nhc = 10\n\
             terminal_cost = \"lqr-plus-stage\"\ndu_reading = \"weight\"\nr = 0.01\n\
             q = [4.0, 0.9, 9.0, 1.0]\nu_max = 0.35\n[plant]\nmodel = \"full\"\ndt = 0.001\n"
        )
    };
    let fast = dir.join("fast.toml");
    std::fs::write(&fast, text(0.05)).unwrap();
    let slow = dir.join("slow.toml");
    std::fs::write(&slow, text(0.2)).unwrap();
    let run = |path: &Path| simulate_ok(path, &dir.join("out"));
    let err = run(&slow);
    assert!(
        err.contains("slow.toml: warning: key `controller.ts`:")
            && err.contains("grows by 6.8x per sample")
            && err.contains("ts = 0.2 s"),
        "{err}"
    );
    let err = run(&fast);
    assert!(!err.contains("warning"), "{err}");
}

#[test]
fn steps_that_fall_back_are_counted_on_stderr_as_in_the_csv() {
    // A start outside a hard state bound (|theta0| <= 1 from theta0 = 1.5 at rest: |u| <= 0.35
    // cannot bring it back in one sample): every QP is infeasible, every step falls back.
    let dir = temp_dir("fallback-warning");
    let path = dir.join("outside.toml");
    std::fs::write(
        &path,
        "duration = 0.5\ninitial_state = [1.5, 0.0, 0.0, 0.0]\n[controller]\nts = 0.05\n\
         hp = 10\nhc = 10\nterminal_cost = \"lqr-plus-stage\"\ndu_reading = \"weight\"\n\
         r = 0.01\nq = [4.0, 0.9, 9.0, 1.0]\nu_max = 0.35\n[controller.state_bounds]\n\
         theta0 = { max = 1.0, kind = \"hard\" }\n[plant]\nmodel = \"full\"\ndt = 0.001\n",
    )
    .unwrap();
    let err = simulate_ok(&path, &dir.join("out"));
    let csv = std::fs::read_to_string(dir.join("out").join("outside.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "status").unwrap();
    let statuses: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(col).unwrap())
        .collect();
    assert_eq!(statuses.len(), 10);
    assert!(
        statuses
            .iter()
            .all(|s| *s == "fallback_qpfailed_infeasible"),
        "{statuses:?}"
    );
    assert!(
        err.contains(
            "outside.toml: warning: 10 of 10 steps fell back (no new plan: the input is the \
             last plan's next one, or the input reference once that is used up), the first at \
             t = 0.00 s: fallback_qpfailed_infeasible 10; see the CSV's status column"
        ),
        "{err}"
    );
}

#[test]
fn a_loop_that_diverges_is_an_error_with_its_files_up_to_there() {
    // A pulse no controller can hold (350 N m, the largest a scenario takes, on the pendulum):
    // the plant's 1 ms RK4 overflows within the pulse's first sample, the 21st, at t = 1 s.
    let dir = temp_dir("diverged");
    let text = std::fs::read_to_string(scenario("6.2-input-bounds.toml"))
        .unwrap()
        .replace("duration = 20.0", "duration = 3.0");
    let text = format!(
        "{text}\n[disturbance]\npulse = {{ start = 1.0, duration = 0.1, magnitude = 350.0 }}\n"
    );
    let sc = dir.join("blows-up.toml");
    std::fs::write(&sc, text).unwrap();
    let out = dir.join("out");
    let (ok, err) = simulate(&sc, &out);
    assert!(!ok, "{err}");
    assert!(err.contains("blows-up.toml"), "{err}");
    assert!(err.contains("non-finite state"), "{err}");
    assert!(
        err.contains("diverged; the log ends with the sample at t = 1 s"),
        "{err}"
    );
    // The CSV: the header and the 21 samples from 0 to 1 s, every one whole.
    let csv = std::fs::read_to_string(out.join("blows-up.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 22, "{csv}");
    let columns = lines[0].split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == columns));
    let t_last: f64 = lines[21].split(',').next().unwrap().parse().unwrap();
    assert!((t_last - 1.0).abs() < 1e-9, "{}", lines[21]);
    for f in ["blows-up-states.png", "blows-up-input.png"] {
        assert!(png_size(&out.join(f)).0 > 0, "{f}");
    }
    assert!(out.join("blows-up-states.svg").is_file());
}
