//! Bad input of every kind, driven through the `furuta` binary as a user would: every bad
//! line, file, value or stream gets a clear message (naming the line, the key, the limit) and
//! loses nothing that was good.

mod support;
use support::{furuta, scenario};

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

fn temp_dir(tag: &str) -> PathBuf {
    support::temp_dir("rel", tag)
}

/// Runs `cmd` with `input` on stdin; stdout and stderr captured.
fn run_with_stdin(cmd: &mut Command, input: &[u8]) -> Output {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let input = input.to_vec();
    // Written from a thread so a child that answers while reading cannot deadlock us.
    let writer = std::thread::spawn(move || {
        let _ = stdin.write_all(&input);
    });
    let o = child.wait_with_output().unwrap();
    writer.join().unwrap();
    o
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn json_lines(o: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

// ---- 1. A non-UTF-8 byte is one bad line, not the end of the stream -------------------------

#[test]
fn control_answers_every_line_after_a_non_utf8_byte() {
    let mut input: Vec<u8> = Vec::new();
    input.extend_from_slice(b"{\"t\":0.0,\"y\":[0,0,0,0]}\n");
    input.extend_from_slice(b"{\"t\":0.05,\"y\":[0,0,0,0]}\xff\xfe\n");
    input.extend_from_slice(b"{\"t\":0.1,\"y\":[0,0.1,0.02,0.3]}\r\n");
    input.extend_from_slice(b"\xc3\n");
    input.extend_from_slice(b"{\"t\":0.2,\"y\":[0.01,0.3,0.08,0.6]}\n");
    let o = run_with_stdin(furuta().arg("control").arg(scenario("6.3-q3.toml")), &input);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    let answers = json_lines(&o);
    assert_eq!(answers.len(), 5, "one answer per line: {answers:?}");
    for (i, a) in answers.iter().enumerate() {
        let status = a["status"].as_str().unwrap();
        let bad = i == 1 || i == 3;
        assert_eq!(
            status.contains(&format!("bad_input_line_{}", i + 1)),
            bad,
            "line {}: {status}",
            i + 1
        );
        if bad {
            assert!(status.contains("UTF-8"), "{status}");
        }
        assert!(a["u"].as_f64().unwrap().is_finite());
    }
    // The bad byte's place, counted from 1 as lines and columns are: line 2 has 24 good bytes
    // before its 0xFF, line 4 is one lone 0xC3.
    assert!(
        err.contains("line 2: not valid UTF-8 (byte 25 of the line, counting from 1, is 0xFF)"),
        "{err}"
    );
    assert!(
        err.contains("line 4: not valid UTF-8 (byte 1 of the line, counting from 1, is 0xC3)"),
        "{err}"
    );
}

#[test]
fn eval_answers_every_line_after_a_non_utf8_byte() {
    let mut input: Vec<u8> = Vec::new();
    input.extend_from_slice(b"{\"x\":[0,0,0.1,0]}\n");
    input.extend_from_slice(b"{\"x\":[0,0,0.1,\x80]}\n");
    input.extend_from_slice(b"{\"x\":[0,0,0.2,0]}\n");
    let o = run_with_stdin(furuta().arg("eval"), &input);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    // One output line per input line: the bad one answered in its place with its error, so
    // that a consumer reading the answers in step with its inputs stays in step.
    let answers = json_lines(&o);
    assert_eq!(answers.len(), 3, "every line is answered: {answers:?}");
    assert!(answers[0]["xdot"].is_array() && answers[2]["xdot"].is_array());
    assert_ne!(answers[0]["xdot"], answers[2]["xdot"]);
    assert_eq!(answers[1]["line"], 2, "{}", answers[1]);
    assert!(answers[1].get("xdot").is_none());
    let error = answers[1]["error"].as_str().unwrap();
    assert!(
        error.starts_with("not valid UTF-8 (byte 15 of the line"),
        "{error}"
    );
    assert!(err.contains(&format!("line 2: {error}")), "{err}");
}

// ---- 2. Escapes in spec strings: no panic, and columns are the file's ----------------------

fn write_spec(dir: &Path, name: &str, potential: &str) -> PathBuf {
    let text = format!(
        "name = \"pend\"\ncoordinates = [\"theta\"]\n[parameters]\nm = {{ value = 1.0, unit = \"kg\" }}\n\
         [energy]\nkinetic = \"m*theta_dot^2/2\"\npotential = {potential}\n"
    );
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// 1-based (line, column in characters) of the first `needle` at or after line `from_line`.
fn line_col_of(text: &str, needle: &str, from_line: usize) -> (usize, usize) {
    for (i, line) in text.lines().enumerate().skip(from_line - 1) {
        if let Some(b) = line.find(needle) {
            return (i + 1, line[..b].chars().count() + 1);
        }
    }
    panic!("{needle} not in {text}");
}

#[test]
fn spec_errors_after_escapes_name_the_files_column() {
    let dir = temp_dir("escapes");
    // (the TOML value of `potential`, the character the error is at, its message)
    let cases = [
        // An escape, then a 2-byte character: the error offset used to land inside it (panic).
        ("\"1\\t\u{a0}$\"", "$", "unexpected `$`"),
        ("\"theta\\t+ \\u0020 + ¤\"", "¤", "unexpected `¤`"),
        ("\"theta + \\\"é\\\" \"", "\\\"é", "unexpected `\"`"),
        (
            "\"\\u00e9\\u00e9 * theta\"",
            "\\u00e9",
            "unknown symbol `éé`",
        ),
        ("\"theta\\t\\t*\\t(\\t%\"", "%", "unexpected `%`"),
        // A line-ending backslash in a multi-line string.
        (
            "\"\"\"\ntheta + \\\n     ¤ + 1\"\"\"",
            "¤",
            "unexpected `¤`",
        ),
        // A literal string has no escapes: the backslash itself is the error.
        ("'theta\\t'", "\\t", "unexpected `\\`"),
    ];
    for (k, (value, at, message)) in cases.iter().enumerate() {
        let path = write_spec(&dir, &format!("s{k}.toml"), value);
        let text = std::fs::read_to_string(&path).unwrap();
        let o = furuta().arg("codegen").arg(&path).output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{value}: {err}");
        assert!(!err.contains("panicked"), "{value}: {err}");
        let (line, col) = line_col_of(&text, at, 7);
        let want = format!(
            "{}:{line}:{col}: energy.potential: {message}",
            path.display()
        );
        assert!(err.contains(&want), "{value}:\n  got  {err}\n  want {want}");
    }
}

// ---- 3. Deep expressions: an error naming line:column, not a stack overflow ---------------

#[test]
fn deeply_nested_expressions_are_refused_with_their_position() {
    let dir = temp_dir("deep");
    let cases = [
        format!("\"{}theta{}\"", "(".repeat(30_000), ")".repeat(30_000)),
        format!("\"{}theta\"", "-".repeat(50_000)),
        format!("\"theta{}\"", "^theta".repeat(50_000)),
        format!("\"{}theta{}\"", "sin(".repeat(5_000), ")".repeat(5_000)),
    ];
    for (k, value) in cases.iter().enumerate() {
        let path = write_spec(&dir, &format!("deep{k}.toml"), value);
        let o = furuta().arg("codegen").arg(&path).output().unwrap();
        let err = stderr(&o);
        // A stack overflow is a signal (no exit code).
        assert_eq!(o.status.code(), Some(1), "case {k}: {err}");
        let want = format!("{}:7:", path.display());
        assert!(
            err.contains(&want) && err.contains("energy.potential: the expression nests more than"),
            "case {k}: {err}"
        );
        // The column is inside the string, past the opening quote.
        let col: usize = err[err.find(&want).unwrap() + want.len()..]
            .split(':')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(col > 13 && col < value.len() + 13, "case {k}: column {col}");
    }
    // Derived parameters nest into each other: each is shallow, their substitution is not.
    let mut text = String::from(
        "name = \"pend\"\ncoordinates = [\"theta\"]\n[parameters]\nm = { value = 1.0, unit = \"kg\" }\np0 = { value = 0.5 }\n",
    );
    for k in 1..=400 {
        text.push_str(&format!("p{k} = {{ expr = \"sin(p{})\" }}\n", k - 1));
    }
    text.push_str("[energy]\nkinetic = \"m*theta_dot^2/2\"\npotential = \"p400*cos(theta)\"\n");
    let path = dir.join("chain.toml");
    std::fs::write(&path, &text).unwrap();
    let o = furuta().arg("codegen").arg(&path).output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let line = text
        .lines()
        .position(|l| l.starts_with("potential"))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!("{}:{line}:14: energy.potential:", path.display()))
            && err.contains("levels deep"),
        "{err}"
    );
}

#[test]
fn an_expression_just_under_the_nesting_limit_still_generates_code() {
    let dir = temp_dir("deep-ok");
    let value = format!("\"{}theta{}\"", "sin(".repeat(150), ")".repeat(150));
    let path = write_spec(&dir, "ok.toml", &value);
    let o = furuta().arg("codegen").arg(&path).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let code = String::from_utf8_lossy(&o.stdout);
    assert!(code.matches("sin(").count() >= 150, "the nesting is kept");
}

// ---- 4. Absurd sizes are refused up front, naming the key and the limit ------------------

/// A copy of a shipped scenario with `edits` (`(old, new)` text replacements) applied.
fn edited_scenario(dir: &Path, base: &str, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(scenario(base)).unwrap();
    for (old, new) in edits {
        assert!(text.contains(old), "{base} has no `{old}`");
        text = text.replacen(old, new, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// Runs `cmd`, killing it (and failing) after `secs` seconds. Its output is drained while it
/// runs (a full pipe would stall it).
fn output_within(cmd: &mut Command, secs: u64) -> Output {
    use std::io::Read;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let drain = |mut r: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            let _ = r.read_to_end(&mut v);
            v
        })
    };
    let out = drain(Box::new(child.stdout.take().unwrap()));
    let err = drain(Box::new(child.stderr.take().unwrap()));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            let e = err.join().unwrap();
            panic!(
                "still running after {secs} s; stderr: {}",
                String::from_utf8_lossy(&e)
            );
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    Output {
        status,
        stdout: out.join().unwrap(),
        stderr: err.join().unwrap(),
    }
}

#[test]
fn scenarios_asking_for_absurd_work_are_refused_naming_the_key_and_the_limit() {
    let dir = temp_dir("sizes");
    type Case<'a> = (&'a [(&'a str, &'a str)], &'a str, &'a str);
    let cases: &[Case] = &[
        (
            &[("duration = 20.0", "duration = 1e300")],
            "key `duration`",
            "max_samples",
        ),
        (
            &[("duration = 20.0", "duration = 1e9")],
            "key `duration`",
            "max_samples",
        ),
        (
            &[("dt = 0.001 ", "dt = 1e-9 ")],
            "key `plant.dt`",
            "max_plant_steps",
        ),
        (
            &[("dt = 0.001 ", "dt = 1e-300 ")],
            "key `plant.dt`",
            "max_plant_steps",
        ),
        (
            &[("hp = 10 ", "hp = 100000 ")],
            "key `controller.hp`",
            "max_horizon_steps",
        ),
        (
            &[("hp = 10 ", "hp = 9223372036854775807 ")],
            "key `controller.hp`",
            "max_horizon_steps",
        ),
        (
            &[("hc = 10\n", "hc = 10\nrk4_substeps = 1000000\n")],
            "key `controller.rk4_substeps`",
            "max_horizon_steps",
        ),
    ];
    for (k, (edits, key, limit)) in cases.iter().enumerate() {
        let path = edited_scenario(&dir, "6.4-disturbance.toml", &format!("big{k}.toml"), edits);
        let o = output_within(
            furuta()
                .arg("simulate")
                .arg(&path)
                .arg("--out")
                .arg(dir.join("out")),
            20,
        );
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "case {k}: {err}");
        assert!(
            err.contains(&format!("big{k}.toml:"))
                && err.contains(key)
                && err.contains(limit)
                && err.contains("more than the limit"),
            "case {k}: {err}"
        );
        let o = output_within(furuta().arg("control").arg(&path), 20);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "control, case {k}: {err}");
        assert!(
            err.contains(key) && err.contains(limit),
            "control, case {k}: {err}"
        );
    }
    assert!(!dir.join("out").exists(), "nothing was written");
}

#[test]
fn a_limits_table_raises_a_limit_and_is_itself_checked() {
    let dir = temp_dir("limits");
    let short = [("duration = 20.0", "duration = 1.0")];
    // 20 samples against a limit of 10: refused; against 30: runs.
    let low = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "low.toml",
        &[
            short[0],
            (
                "enabled = true",
                "enabled = true\n[limits]\nmax_samples = 10",
            ),
        ],
    );
    let o = output_within(
        furuta()
            .arg("simulate")
            .arg(&low)
            .arg("--out")
            .arg(dir.join("a")),
        60,
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("limit of 10") && err.contains("2.000e1 controller samples"),
        "{err}"
    );
    let high = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "high.toml",
        &[
            short[0],
            (
                "enabled = true",
                "enabled = true\n[limits]\nmax_samples = 30",
            ),
        ],
    );
    let o = output_within(
        furuta()
            .arg("simulate")
            .arg(&high)
            .arg("--out")
            .arg(dir.join("b")),
        60,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(dir.join("b").join("high.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 20);
    let bad = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "bad.toml",
        &[(
            "enabled = true",
            "enabled = true\n[limits]\nmax_sampels = 30",
        )],
    );
    let o = output_within(
        furuta()
            .arg("simulate")
            .arg(&bad)
            .arg("--out")
            .arg(dir.join("c")),
        60,
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("limits.max_sampels"), "{err}");
}

#[test]
fn the_pulse_search_ends_on_a_zero_pulse() {
    let dir = temp_dir("zero-pulse");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    edited_scenario(
        &scenarios,
        "6.4-disturbance.toml",
        "zero.toml",
        &[
            ("duration = 20.0", "duration = 9.0"),
            (
                "pulse = { start = 10.0, duration = 0.1, magnitude = 0.01 }",
                "pulse = { start = 4.0, duration = 0.1, magnitude = 0.0 }",
            ),
        ],
    );
    let out = dir.join("results");
    let o = output_within(
        furuta()
            .arg("run-all")
            .arg("--scenarios")
            .arg(&scenarios)
            .arg("--out")
            .arg(&out),
        300,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    let at = summary
        .find("## Largest rejected pulse")
        .unwrap_or_else(|| panic!("{summary}"));
    let section = &summary[at..];
    // "... up to LO N m; HI N m is not": LO > 0 (the search moved off zero) and LO < HI.
    let num = |after: &str| -> f64 {
        let i = section.find(after).unwrap() + after.len();
        section[i..]
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let lo = num("up to ");
    let hi = num("N m; ");
    assert!(lo > 0.0 && lo < hi, "{section}");
}

// ---- 13. `plant`: --dt and --duration checked, the step never grows past --dt -------------

fn plant_input(dir: &Path) -> PathBuf {
    let input = dir.join("input.csv");
    std::fs::write(&input, "t,tau1,tau2\n0,0.01,0\n0.5,0,0\n").unwrap();
    input
}

#[test]
fn plant_refuses_bad_steps_and_durations_with_a_clear_message() {
    let dir = temp_dir("plant-args");
    let input = plant_input(&dir);
    for (args, want) in [
        (
            ["--duration", "1", "--dt", "10"],
            "--dt 10: the RK4 step must be from",
        ),
        (
            ["--duration", "1", "--dt", "0"],
            "--dt 0: the RK4 step must be from",
        ),
        (
            ["--duration", "1", "--dt", "-0.001"],
            "--dt -0.001: the RK4 step",
        ),
        (
            ["--duration", "1", "--dt", "1e-12"],
            "the RK4 step must be from",
        ),
        (
            ["--duration", "-1", "--dt", "0.001"],
            "--duration -1: must be a finite",
        ),
        (
            ["--duration", "inf", "--dt", "0.001"],
            "--duration inf: must be a finite",
        ),
        (["--duration", "10", "--dt", "1e-9"], "--max-steps 1000000"),
        (
            ["--duration", "1e12", "--dt", "0.01"],
            "integration steps, more than",
        ),
    ] {
        let o = output_within(
            furuta()
                .args(["plant", "--x0", "0,0,0.1,0", "--input"])
                .arg(&input)
                .args(args),
            20,
        );
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(o.stdout.is_empty());
    }
    // --max-steps raises the limit.
    let o = output_within(
        furuta()
            .args(["plant", "--x0", "0,0,0.1,0", "--input"])
            .arg(&input)
            .args([
                "--duration",
                "0.002",
                "--dt",
                "1e-7",
                "--max-steps",
                "30000",
            ]),
        60,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).lines().count(),
        1 + 1 + 20_000
    );
}

#[test]
fn plant_steps_never_exceed_dt_on_a_long_run() {
    let dir = temp_dir("plant-long");
    let input = plant_input(&dir);
    let dt = 0.01;
    let o = output_within(
        furuta()
            .args(["plant", "--x0", "0,0,0.1,0", "--input"])
            .arg(&input)
            .args(["--duration", "9999.99", "--dt", "0.01"]),
        120,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8(o.stdout).unwrap();
    let times: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!((times.last().unwrap() - 9999.99).abs() < 1e-6);
    let largest = times.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(largest <= dt * (1.0 + 1e-6), "largest step {largest}");
}

// ---- 5. Output paths: write through devices, pipes and links; keep a file's mode ----------

fn builtin_spec() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("model-spec/specs/furuta_simplified.toml")
}

#[cfg(unix)]
#[test]
fn codegen_out_writes_through_links_pipes_and_devices_and_keeps_the_mode() {
    use std::os::unix::fs::{FileTypeExt, MetadataExt, PermissionsExt};
    let dir = temp_dir("outputs");
    let reference = furuta()
        .arg("codegen")
        .arg(builtin_spec())
        .output()
        .unwrap();
    assert!(reference.status.success());
    let code = reference.stdout;
    assert!(code.len() > 1000);

    // A mode-600 file stays mode 600 and gets the new contents.
    let private = dir.join("private.rs");
    std::fs::write(&private, "old").unwrap();
    std::fs::set_permissions(&private, std::fs::Permissions::from_mode(0o600)).unwrap();
    let o = furuta()
        .arg("codegen")
        .arg(builtin_spec())
        .arg("--out")
        .arg(&private)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(&private).unwrap(), code);
    assert_eq!(std::fs::metadata(&private).unwrap().mode() & 0o777, 0o600);

    // A symbolic link stays a link; its target gets the contents.
    let target = dir.join("target.rs");
    std::fs::write(&target, "old").unwrap();
    let link = dir.join("link.rs");
    std::os::unix::fs::symlink("target.rs", &link).unwrap();
    let o = furuta()
        .arg("codegen")
        .arg(builtin_spec())
        .arg("--out")
        .arg(&link)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(std::fs::read(&target).unwrap(), code);

    // A named pipe is written through, not replaced by a file.
    let fifo = dir.join("pipe");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read(&fifo).unwrap())
    };
    let o = output_within(
        furuta()
            .arg("codegen")
            .arg(builtin_spec())
            .arg("--out")
            .arg(&fifo),
        30,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(reader.join().unwrap(), code);
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());

    // A device: /dev/null stays a character device (as root it used to become a file).
    let o = furuta()
        .arg("codegen")
        .arg(builtin_spec())
        .arg("--out")
        .arg("/dev/null")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::metadata("/dev/null")
        .unwrap()
        .file_type()
        .is_char_device());
    // No temporary files left behind.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
}

// ---- 6, 7. Specs whose code would not compile, or whose model would be wrong -------------

/// A spec text with the given coordinates, extra parameter lines and energies.
fn spec_text(coordinates: &str, params: &str, kinetic: &str, potential: &str) -> String {
    format!(
        "name = \"pend\"\ncoordinates = {coordinates}\n[parameters]\nm = {{ value = 1.0, unit = \"kg\" }}\n{params}\n\
         [energy]\nkinetic = \"{kinetic}\"\npotential = \"{potential}\"\n"
    )
}

#[test]
fn codegen_refuses_names_that_would_not_compile_naming_the_place_and_the_reason() {
    let dir = temp_dir("names");
    let keyword = "is a Rust keyword";
    let generated = "the generated code uses this name itself";
    let cases: &[(&str, &str)] = &[
        ("break", keyword),
        ("continue", keyword),
        ("extern", keyword),
        ("abstract", keyword),
        ("try", keyword),
        ("yield", keyword),
        ("gen", keyword),
        ("_", "`_` alone is not a name"),
        ("Some", generated),
        ("None", generated),
        ("Ok", generated),
        ("Err", generated),
        ("NP", generated),
        ("STATE_NAMES", generated),
        ("PARAMETER_NAMES", generated),
        ("powi", generated),
        ("u", generated),
        ("sin", "function or constant of the expression language"),
    ];
    for (k, (name, why)) in cases.iter().enumerate() {
        let text = spec_text(
            "[\"theta\"]",
            &format!("{name} = {{ value = 2.0 }}"),
            "m*theta_dot^2/2",
            "cos(theta)",
        );
        let path = dir.join(format!("n{k}.toml"));
        std::fs::write(&path, &text).unwrap();
        let o = furuta().arg("codegen").arg(&path).output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{name}: {err}");
        assert!(o.stdout.is_empty(), "{name}: no code on stdout");
        let want = format!("{}:5:1: parameters.{name}: ", path.display());
        assert!(err.contains(&want) && err.contains(why), "{name}: {err}");
        assert!(!err.contains("not a valid"), "{name}: {err}");
    }
    // As a coordinate: the keyword, and the keyword its velocity would be.
    let text = spec_text("[\"r#x\", \"mut\"]", "", "m*theta_dot^2/2", "0");
    let path = dir.join("coords.toml");
    std::fs::write(&path, &text).unwrap();
    let err = stderr(&furuta().arg("codegen").arg(&path).output().unwrap());
    assert!(
        err.contains(":2:16: coordinates: `r#x` is not an identifier"),
        "{err}"
    );
    assert!(
        err.contains(":2:23: coordinates: `mut` is a Rust keyword"),
        "{err}"
    );
}

#[test]
fn codegen_refuses_models_that_would_be_wrong() {
    let dir = temp_dir("models");
    let cases: &[(&str, String, &str)] = &[
        (
            "a coordinate named like another's velocity",
            spec_text("[\"a_dot\", \"a\"]", "", "m*a_dot^2/2 + m*a_dot_dot^2/2", "cos(a)"),
            ":2:25: coordinates: the velocity of `a` would be `a_dot`, which is already a coordinate",
        ),
        (
            "the same the other way round",
            spec_text("[\"a\", \"a_dot\"]", "", "m*a_dot^2/2 + m*a_dot_dot^2/2", "cos(a)"),
            ":2:21: coordinates: `a_dot` is already the velocity of coordinate `a`",
        ),
        (
            "a kinetic energy quartic in the velocity",
            spec_text("[\"theta\"]", "", "m*theta_dot^4/2", "cos(theta)"),
            ":7:12: energy.kinetic: the kinetic energy must be quadratic in the velocities",
        ),
        (
            "a constant that overflows",
            spec_text(
                "[\"theta\"]",
                "big = { value = 1e300 }",
                "big*big*m*theta_dot^2/2",
                "cos(theta)",
            ),
            ":7:12: energy.kinetic: the derived dynamics contain the constant inf",
        ),
        (
            "a mass matrix singular only at pi/2",
            spec_text("[\"theta\"]", "", "m*cos(theta)^2*theta_dot^2/2", "cos(theta)"),
            ":7:12: energy.kinetic: the mass matrix d2T/dqdot2 is not positive definite at theta = ",
        ),
        (
            "a division by zero in V",
            spec_text("[\"theta\"]", "", "m*theta_dot^2/2", "1/theta"),
            ":8:14: energy.potential: the potential energy is inf at theta = 0.0000",
        ),
        (
            "sqrt of a negative in V",
            spec_text("[\"theta\"]", "", "m*theta_dot^2/2", "sqrt(theta)"),
            ":8:14: energy.potential: the potential energy is NaN at theta = -",
        ),
        (
            "ln of a negative in V",
            spec_text("[\"theta\"]", "", "m*theta_dot^2/2", "ln(cos(theta))"),
            ":8:14: energy.potential: the potential energy is NaN at theta = ",
        ),
    ];
    for (k, (what, text, want)) in cases.iter().enumerate() {
        let path = dir.join(format!("m{k}.toml"));
        std::fs::write(&path, text).unwrap();
        let o = furuta().arg("codegen").arg(&path).output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{what}: {err}");
        assert!(
            err.contains(&format!("{}{want}", path.display())),
            "{what}:\n  got  {err}\n  want {want}"
        );
    }
    // A Lagrangian with a term linear in the velocity (a gyroscopic term) is still a model.
    let path = dir.join("linear.toml");
    std::fs::write(
        &path,
        spec_text(
            "[\"theta\"]",
            "",
            "m*theta_dot^2/2 + 0.1*theta_dot",
            "cos(theta)",
        ),
    )
    .unwrap();
    let o = furuta().arg("codegen").arg(&path).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

// ---- 8. `eval`: a non-finite result is an error on stderr, not JSON null ------------------

#[test]
fn eval_reports_a_non_finite_result_with_its_line_and_exits_1() {
    let input = b"{\"x\":[0,0,0.1,0]}\n{\"x\":[0,1e300,0.1,1e300]}\n{\"x\":[0,0,0.2,0]}\n";
    let o = run_with_stdin(furuta().args(["eval", "--model", "full"]), input);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("line 2: the model is not finite at this point: "),
        "{err}"
    );
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(!out.contains("null"), "{out}");
    let answers = json_lines(&o);
    assert_eq!(
        answers.len(),
        3,
        "lines 1 and 3 answered, line 2 with its error"
    );
    assert!(answers[0]["xdot"].is_array() && answers[2]["xdot"].is_array());
    assert_eq!(answers[1]["line"], 2);
    assert!(answers[1]["error"]
        .as_str()
        .unwrap()
        .starts_with("the model is not finite at this point: "));
}

// ---- 9. A closed or full standard output: a message and exit 1, never a panic ------------

/// Runs `cmd` with its stdout on `/dev/full` (every write fails with ENOSPC).
#[cfg(unix)]
fn with_full_stdout(cmd: &mut Command, input: &[u8]) -> Output {
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::from(full))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let _ = stdin.write_all(input);
    drop(stdin);
    child.wait_with_output().unwrap()
}

/// Runs `cmd` with its stdout a pipe whose reading end is already closed (EPIPE).
#[cfg(unix)]
fn with_closed_stdout(cmd: &mut Command, input: &[u8]) -> Output {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let mut stdin = child.stdin.take().unwrap();
    let _ = stdin.write_all(input);
    drop(stdin);
    child.wait_with_output().unwrap()
}

#[cfg(unix)]
#[test]
fn a_closed_or_full_stdout_is_reported_never_a_panic() {
    let dir = temp_dir("stdout");
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "short.toml",
        &[("duration = 20.0", "duration = 0.5")],
    );
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    std::fs::copy(&sc, scenarios.join("short.toml")).unwrap();
    let control_input = b"{\"t\":0.0,\"y\":[0,0,0,0]}\n".repeat(3);
    let eval_input = b"{\"x\":[0,0,0.1,0]}\n".repeat(3);
    for how in ["full", "closed"] {
        let run = |cmd: &mut Command, input: &[u8]| {
            if how == "full" {
                with_full_stdout(cmd, input)
            } else {
                with_closed_stdout(cmd, input)
            }
        };
        let cases: Vec<(&str, Output)> = vec![
            (
                "simulate",
                run(
                    furuta()
                        .arg("simulate")
                        .arg(&sc)
                        .arg("--out")
                        .arg(dir.join(how)),
                    b"",
                ),
            ),
            (
                "run-all",
                run(
                    furuta()
                        .args(["run-all", "--no-pulse-search", "--scenarios"])
                        .arg(&scenarios)
                        .arg("--out")
                        .arg(dir.join(format!("{how}-all"))),
                    b"",
                ),
            ),
            (
                "codegen",
                run(furuta().arg("codegen").arg(builtin_spec()), b""),
            ),
            ("eval", run(furuta().arg("eval"), &eval_input)),
            (
                "control",
                run(furuta().arg("control").arg(&sc), &control_input),
            ),
        ];
        for (what, o) in cases {
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(1), "{what}, stdout {how}: {err}");
            assert!(!err.contains("panicked"), "{what}, stdout {how}: {err}");
            assert!(
                err.contains("standard output"),
                "{what}, stdout {how}: no message: {err}"
            );
        }
    }
}

// ---- 11. One outlier measurement does not disable `control` with the EKF on --------------

/// The measurements of a closed-loop run of `scenario` (simulated), as `control` input lines.
fn recorded_measurements(dir: &Path, sc: &Path) -> Vec<(f64, [f64; 4])> {
    let out = dir.join("recorded");
    let o = furuta()
        .arg("simulate")
        .arg(sc)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let name = sc.file_stem().unwrap().to_string_lossy().into_owned();
    let csv = std::fs::read_to_string(out.join(format!("{name}.csv"))).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let cols = [
        col("t"),
        col("y_theta0"),
        col("y_theta0_dot"),
        col("y_theta1"),
        col("y_theta1_dot"),
    ];
    lines
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect();
            (f[cols[0]], [f[cols[1]], f[cols[2]], f[cols[3]], f[cols[4]]])
        })
        .collect()
}

fn control_replay(sc: &Path, samples: &[(f64, [f64; 4])]) -> Vec<serde_json::Value> {
    let mut input = String::new();
    for (t, y) in samples {
        input.push_str(&serde_json::json!({"t": t, "y": y}).to_string());
        input.push('\n');
    }
    let o = run_with_stdin(furuta().arg("control").arg(sc), input.as_bytes());
    assert!(o.status.success(), "{}", stderr(&o));
    let answers = json_lines(&o);
    assert_eq!(answers.len(), samples.len());
    answers
}

#[test]
fn control_with_the_ekf_recovers_within_a_few_lines_after_one_outlier() {
    let dir = temp_dir("outlier");
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "ekf.toml",
        &[("duration = 20.0", "duration = 12.0")],
    );
    let samples = recorded_measurements(&dir, &sc);
    // Replayed unchanged: the reference answers.
    let baseline = control_replay(&sc, &samples);
    let k = 160; // t = 8 s: upright, before the pulse.
    for (what, bad) in [
        ("y = 1e6", [1e6; 4]),
        ("theta1_dot = 1000", {
            let mut y = samples[k].1;
            y[3] = 1000.0;
            y
        }),
    ] {
        let mut s = samples.clone();
        s[k].1 = bad;
        let answers = control_replay(&sc, &s);
        let est = answers[k]["estimator"].as_str().unwrap();
        assert!(est.contains("rejected as an outlier"), "{what}: {est}");
        // From the next line on the controller answers as without the outlier (it never saw
        // it); a few lines of tolerance for the estimator's one skipped update.
        let u = |a: &serde_json::Value| a["u"].as_f64().unwrap();
        for j in k + 1..k + 40 {
            assert_eq!(
                answers[j]["status"],
                baseline[j]["status"],
                "{what}: line {}",
                j + 1
            );
            if j >= k + 3 {
                assert!(
                    (u(&answers[j]) - u(&baseline[j])).abs() < 1e-3,
                    "{what}: line {}: u = {} instead of {}",
                    j + 1,
                    u(&answers[j]),
                    u(&baseline[j])
                );
            }
        }
        let fallbacks = |a: &[serde_json::Value]| {
            a.iter()
                .filter(|a| a["status"].as_str().unwrap().contains("fallback"))
                .count()
        };
        assert_eq!(
            fallbacks(&answers[k..]),
            fallbacks(&baseline[k..]),
            "{what}"
        );
    }
}

// ---- 10. `control` checks its input as `simulate` does --------------------------------

#[test]
fn control_refuses_time_going_backwards_and_says_so() {
    let input = [
        "{\"t\":0.0,\"y\":[0,0,0,0]}",
        "{\"t\":0.05,\"y\":[0,0,0.01,0.1]}",
        "{\"t\":0.05,\"y\":[0,0,0.02,0.2]}",
        "{\"t\":0.01,\"y\":[0,0,0.02,0.2]}",
        "{\"t\":0.1,\"y\":[0,0,0.03,0.3]}",
    ]
    .join("\n");
    let o = run_with_stdin(
        furuta()
            .arg("control")
            .arg(scenario("6.4-disturbance.toml")),
        input.as_bytes(),
    );
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    let answers = json_lines(&o);
    assert_eq!(answers.len(), 5);
    for (i, a) in answers.iter().enumerate() {
        let status = a["status"].as_str().unwrap();
        let backwards = i == 2 || i == 3;
        assert_eq!(
            status.contains("does not increase"),
            backwards,
            "line {}: {status}",
            i + 1
        );
        if backwards {
            assert!(
                status.contains(&format!("bad_input_line_{}", i + 1)),
                "{status}"
            );
            assert!(err.contains(&format!("line {}: `t` = ", i + 1)), "{err}");
        }
    }
}

#[test]
fn control_refuses_a_scenario_whose_estimator_cannot_be_built_like_simulate() {
    let dir = temp_dir("bad-ekf");
    // Finite, so the scenario reads; its variance (a^2/3) overflows, so no EKF can be built.
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "huge-noise.toml",
        &[(
            "[estimator]",
            "[noise]\namplitude = 1e200\nseed = 1\n\n[estimator]",
        )],
    );
    let sim = furuta()
        .arg("simulate")
        .arg(&sc)
        .arg("--out")
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert_eq!(sim.status.code(), Some(1), "{}", stderr(&sim));
    let o = run_with_stdin(
        furuta().arg("control").arg(&sc),
        b"{\"t\":0.0,\"y\":[0,0,0,0]}\n",
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("huge-noise.toml") && err.contains("estimator"),
        "{err}"
    );
    assert!(
        o.stdout.is_empty(),
        "no answer from a controller without its estimator"
    );
}

#[test]
fn control_reports_a_missed_sample_deadline() {
    let dir = temp_dir("deadline");
    // A 0.1 ms sample time: the first (cold) solve takes longer than that.
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "fast.toml",
        &[
            ("ts = 0.05 ", "ts = 0.0001 "),
            ("dt = 0.001 ", "dt = 0.0001 "),
        ],
    );
    let input = "{\"t\":0.0,\"y\":[0,0,0,0]}\n{\"t\":0.0001,\"y\":[0,0,0,0]}\n";
    let o = run_with_stdin(furuta().arg("control").arg(&sc), input.as_bytes());
    assert!(o.status.success(), "{}", stderr(&o));
    let answers = json_lines(&o);
    for a in &answers {
        let missed = a["deadline_missed"].as_bool().unwrap();
        assert_eq!(missed, a["solve_us"].as_f64().unwrap() > 100.0, "{a}");
    }
    assert!(
        answers[0]["deadline_missed"].as_bool().unwrap(),
        "{}",
        answers[0]
    );
    // At the shipped 50 ms the same two lines are answered in time.
    let o = run_with_stdin(
        furuta()
            .arg("control")
            .arg(scenario("6.4-disturbance.toml")),
        input.as_bytes(),
    );
    for a in json_lines(&o) {
        assert!(!a["deadline_missed"].as_bool().unwrap(), "{a}");
    }
}

// ---- 12. Result folders: one failing run keeps the others; dead runs' leftovers go -------

#[test]
fn run_all_keeps_the_finished_runs_when_one_fails_and_cleans_dead_runs_leftovers() {
    let dir = temp_dir("run-all-fail");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    let short = ("duration = 20.0", "duration = 1.0");
    edited_scenario(&scenarios, "6.4-disturbance.toml", "a-good.toml", &[short]);
    // Reads, but its estimator cannot be built: the run fails.
    edited_scenario(
        &scenarios,
        "6.4-disturbance.toml",
        "b-bad.toml",
        &[
            short,
            (
                "[estimator]",
                "[noise]\namplitude = 1e200\nseed = 1\n\n[estimator]",
            ),
        ],
    );
    let out = dir.join("results");
    std::fs::create_dir_all(out.join(".staging-999999999")).unwrap();
    std::fs::write(out.join(".staging-999999999").join("a-good.csv"), "half").unwrap();
    std::fs::write(out.join(".a-good.csv.tmp-999999999"), "half").unwrap();
    let mine = format!(".keep.csv.tmp-{}", std::process::id());
    std::fs::write(out.join(&mine), "a live process's").unwrap();
    let o = output_within(
        furuta()
            .args(["run-all", "--no-pulse-search", "--scenarios"])
            .arg(&scenarios)
            .arg("--out")
            .arg(&out),
        120,
    );
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("b-bad failed:") && err.contains("estimator"),
        "{err}"
    );
    assert!(
        err.contains("2 of 4 runs failed (b-bad, b-bad-seed)"),
        "{err}"
    );
    let csv = std::fs::read_to_string(out.join("a-good.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 20, "the good run is written whole");
    assert!(out.join("a-good-seed.csv").exists());
    assert!(!out.join("b-bad.csv").exists());
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        summary.contains("| a-good |") || summary.contains("a-good"),
        "{summary}"
    );
    assert!(
        summary.contains("## Failed runs") && summary.contains("`b-bad`"),
        "{summary}"
    );
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names
            .iter()
            .any(|n| n.contains("999999999") || n.starts_with(".staging-")),
        "dead runs' leftovers removed: {names:?}"
    );
    assert!(
        names.contains(&mine),
        "a live process's file is kept: {names:?}"
    );
}

#[test]
fn a_failed_rerun_leaves_the_previous_results_untouched() {
    let dir = temp_dir("rerun");
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "run.toml",
        &[("duration = 20.0", "duration = 1.0")],
    );
    let out = dir.join("results");
    let o = furuta()
        .arg("simulate")
        .arg(&sc)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let snapshot = |d: &Path| -> Vec<(String, Vec<u8>)> {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().to_string_lossy().into_owned(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    let before = snapshot(&out);
    assert_eq!(before.len(), 6, "csv, 4 figures and the replay page");
    // The same scenario, now failing in the run.
    edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "run.toml",
        &[
            ("duration = 20.0", "duration = 1.0"),
            (
                "[estimator]",
                "[noise]\namplitude = 1e200\nseed = 1\n\n[estimator]",
            ),
        ],
    );
    let o = furuta()
        .arg("simulate")
        .arg(&sc)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(snapshot(&out), before);
    // --out naming a file: said so, and the file is left alone.
    let file = dir.join("not-a-dir");
    std::fs::write(&file, "mine").unwrap();
    let o = furuta()
        .arg("simulate")
        .arg(scenario("6.4-disturbance.toml"))
        .arg("--out")
        .arg(&file)
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("is a file, not a directory") && !err.contains("File exists"),
        "{err}"
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"mine");
}

// ---- 14. Messages name the real field, the duplicate key, the real reason -----------------

#[test]
fn toml_mistakes_in_a_spec_name_the_field_not_a_token() {
    let dir = temp_dir("toml-messages");
    let head = "name = \"pend\"\ncoordinates = [\"theta\"]\n[parameters]\n";
    let energy = "[energy]\nkinetic = \"m*theta_dot^2/2\"\npotential = \"cos(theta)\"\n";
    let cases = [
        (
            format!("{head}m =: 1.0\n{energy}"),
            ":4:4: parameters.m: string values must be quoted",
        ),
        (
            format!("{head}m = 1.0\n{energy}"),
            ":4:5: parameters.m: invalid type: floating point `1.0`, expected a table like { value",
        ),
        (
            format!("{head}m = {{ value = 0.1: }}\n{energy}"),
            ":4:18: parameters.m: invalid float",
        ),
        (
            format!("{head}m = {{ value = 1.0 }}\nm = 2\n{energy}"),
            ":5:1: parameters.m: duplicate key `m`: it is already defined above",
        ),
        (
            format!("name = \"a\"\n{head}"),
            ":2:1: name: duplicate key `name`",
        ),
        (
            format!("{head}m = {{ value = 1.0, fo = 1 }}\n{energy}"),
            ":4:20: parameters.m.fo: unknown field `fo`",
        ),
        (
            format!("{head}m = {{ value = 1.0 }}\n[energy]\nkinetic = \"m\"\n"),
            ":5:1: energy.potential: missing field `potential`",
        ),
    ];
    for (k, (text, want)) in cases.iter().enumerate() {
        let path = dir.join(format!("t{k}.toml"));
        std::fs::write(&path, text).unwrap();
        let err = stderr(&furuta().arg("codegen").arg(&path).output().unwrap());
        assert!(
            err.contains(&format!("{}{want}", path.display())),
            "case {k}:\n  got  {err}\n  want {want}"
        );
        assert!(
            !err.contains("RawParam") && !err.contains("(syntax)"),
            "case {k}: {err}"
        );
    }
    // The same for a scenario's duplicate key.
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "dup.toml",
        &[("hc = 10\n", "hc = 10\nhc = 5\n")],
    );
    let err = stderr(&furuta().arg("simulate").arg(&sc).output().unwrap());
    assert!(err.contains("duplicate key `hc`"), "{err}");
}

// ---- 15. Absurd but finite values are refused, naming the key ---------------------------

#[test]
fn absurd_but_finite_values_are_refused() {
    let dir = temp_dir("absurd");
    let cases: &[(&str, &str, &str, &str)] = &[
        (
            "u_max = 0.35",
            "u_max = 0.35\nreference = [0.0, 0.0, 1e300, 0.0]",
            "key `controller.reference`",
            "within +-100",
        ),
        (
            "initial_state = [0.0, 0.0, 0.0, 0.0]",
            "initial_state = [0.0, 0.0, 0.0, -1e9]",
            "key `initial_state`",
            "within +-100",
        ),
        (
            "magnitude = 0.01 }",
            "magnitude = 1e200 }",
            "key `disturbance.pulse.magnitude`",
            "must be within +-350 N m",
        ),
        (
            "dt = 0.001 ",
            "dt = 0.001\n[plant.params]\nb2 = -0.01\n",
            "key `plant.params.b2`",
            "must be >= 0",
        ),
    ];
    for (k, (old, new, key, why)) in cases.iter().enumerate() {
        let sc = edited_scenario(
            &dir,
            "6.4-disturbance.toml",
            &format!("a{k}.toml"),
            &[(old, new)],
        );
        let o = output_within(
            furuta()
                .arg("simulate")
                .arg(&sc)
                .arg("--out")
                .arg(dir.join("o")),
            30,
        );
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "case {k}: {err}");
        assert!(err.contains(key) && err.contains(why), "case {k}: {err}");
    }
    // A pulse after the end is legal (a shortened copy keeps its pulse) but said.
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "late-pulse.toml",
        &[("duration = 20.0", "duration = 2.0")],
    );
    let o = output_within(
        furuta()
            .arg("simulate")
            .arg(&sc)
            .arg("--out")
            .arg(dir.join("o")),
        30,
    );
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("late-pulse.toml: warning: key `disturbance.pulse.start`: the pulse starts at 10 s, after the run ends (2 s)"),
        "{err}"
    );
    // A negative damping in a spec.
    let text = spec_text(
        "[\"theta\"]",
        "b = { value = -0.1 }",
        "m*theta_dot^2/2",
        "cos(theta)",
    ) + "[damping]\ntheta = \"b\"\n";
    let path = dir.join("damping.toml");
    std::fs::write(&path, &text).unwrap();
    let err = stderr(&furuta().arg("codegen").arg(&path).output().unwrap());
    assert!(
        err.contains(&format!(
            "{}:10:10: damping.theta: the damping coefficient is -0.1",
            path.display()
        )),
        "{err}"
    );
}

// ---- 16. run-all's pulse search, --seed-settings and the -seed rows, exercised ------------

/// The value of `column` in the row of `name` of a markdown metrics table.
fn table_value(table: &str, name: &str, column: &str) -> String {
    let header: Vec<&str> = table
        .lines()
        .find(|l| l.starts_with("| scenario |"))
        .unwrap()
        .split('|')
        .map(str::trim)
        .collect();
    let i = header.iter().position(|h| h.starts_with(column)).unwrap();
    let row: Vec<&str> = table
        .lines()
        .find(|l| l.starts_with(&format!("| {name} |")))
        .unwrap_or_else(|| panic!("no row {name} in\n{table}"))
        .split('|')
        .map(str::trim)
        .collect();
    row[i].to_string()
}

#[test]
fn the_largest_rejected_pulse_is_rejected_and_the_next_is_not() {
    let dir = temp_dir("pulse-search");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    // The search runs to 4 s after the pulse: so does this scenario.
    let edits = [("duration = 20.0", "duration = 14.1")];
    edited_scenario(&scenarios, "6.4-disturbance.toml", "p.toml", &edits);
    let out = dir.join("results");
    let o = output_within(
        furuta()
            .arg("run-all")
            .arg("--scenarios")
            .arg(&scenarios)
            .arg("--out")
            .arg(&out),
        300,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    // Both rows, the working settings swinging up and the seed's not.
    assert!(table_value(&summary, "p", "swing-up")
        .parse::<f64>()
        .is_ok());
    assert_eq!(table_value(&summary, "p-seed", "swing-up"), "never");
    let section = &summary[summary.find("## Largest rejected pulse").unwrap()..];
    let number_after = |after: &str| -> String {
        let i = section.find(after).unwrap() + after.len();
        section[i..].split_whitespace().next().unwrap().to_string()
    };
    let (lo, hi) = (number_after("up to "), number_after("N m; "));
    let (lo_v, hi_v): (f64, f64) = (lo.parse().unwrap(), hi.parse().unwrap());
    assert!(lo_v > 0.01 && lo_v < hi_v && hi_v < 2.0 * lo_v, "{section}");
    // Rerun the scenario with each magnitude: LO recovers within 2 s, HI does not.
    for (magnitude, recovers) in [(&lo, true), (&hi, false)] {
        let name = if recovers { "lo" } else { "hi" };
        let sc = edited_scenario(
            &dir,
            "6.4-disturbance.toml",
            &format!("{name}.toml"),
            &[
                edits[0],
                ("magnitude = 0.01 }", &format!("magnitude = {magnitude} }}")),
            ],
        );
        let o = furuta()
            .arg("simulate")
            .arg(&sc)
            .arg("--out")
            .arg(dir.join("check"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let table = String::from_utf8_lossy(&o.stdout).into_owned();
        let recovery = table_value(&table, name, "recovery");
        let failed: u32 = table_value(&table, name, "failed steps").parse().unwrap();
        let ok = recovery.parse::<f64>().is_ok_and(|r| r <= 2.0) && failed == 0;
        assert_eq!(
            ok, recovers,
            "{magnitude} N m: recovery {recovery}, failed {failed}"
        );
    }
}

#[test]
fn simulate_with_seed_settings_runs_the_seeds_controller() {
    let dir = temp_dir("seed-settings");
    let sc = edited_scenario(
        &dir,
        "6.3-q3.toml",
        "q.toml",
        &[("duration = 20.0", "duration = 6.0")],
    );
    let run = |seed: bool| {
        let mut cmd = furuta();
        cmd.arg("simulate")
            .arg(&sc)
            .arg("--out")
            .arg(dir.join("out"));
        if seed {
            cmd.arg("--seed-settings");
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let (working, seed) = (run(false), run(true));
    assert!(table_value(&working, "q", "swing-up")
        .parse::<f64>()
        .is_ok());
    assert!(
        seed.contains("| q-seed |"),
        "the seed run is named so: {seed}"
    );
    assert_eq!(table_value(&seed, "q-seed", "swing-up"), "never");
    let csv = std::fs::read_to_string(dir.join("out").join("q-seed.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 120);
    assert!(
        dir.join("out").join("q.csv").exists(),
        "the working run's files stay"
    );
}

#[test]
fn a_write_error_names_the_path_once() {
    let dir = temp_dir("write-error");
    // A path under a file: every write fails with "Not a directory".
    let blocker = dir.join("file");
    std::fs::write(&blocker, "x").unwrap();
    let bad = blocker.join("model.rs");
    let o = furuta()
        .arg("codegen")
        .arg(builtin_spec())
        .arg("--out")
        .arg(&bad)
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.matches(&bad.display().to_string()).count(), 1, "{err}");
    let input = dir.join("in.csv");
    std::fs::write(&input, "t,tau1,tau2\n0,0,0\n").unwrap();
    let bad = blocker.join("plant.csv");
    let o = furuta()
        .args([
            "plant",
            "--x0",
            "0,0,0.1,0",
            "--duration",
            "0.01",
            "--input",
        ])
        .arg(&input)
        .arg("--out")
        .arg(&bad)
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.matches(&bad.display().to_string()).count(), 1, "{err}");
    let out = blocker.join("results");
    let o = furuta()
        .arg("simulate")
        .arg(scenario("6.4-disturbance.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.matches(&out.display().to_string()).count(), 1, "{err}");
}

#[cfg(unix)]
#[test]
fn a_killed_run_leaves_whole_files_and_the_next_run_cleans_up() {
    let dir = temp_dir("killed");
    let scenarios = dir.join("scenarios");
    std::fs::create_dir_all(&scenarios).unwrap();
    for name in ["6.3-q2.toml", "6.3-q3.toml", "6.4-disturbance.toml"] {
        edited_scenario(
            &scenarios,
            name,
            name,
            &[("duration = 20.0", "duration = 8.0")],
        );
    }
    let out = dir.join("results");
    let run_all = || {
        let mut c = furuta();
        c.args(["run-all", "--no-pulse-search", "--scenarios"])
            .arg(&scenarios)
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        c
    };
    // Every CSV in the folder is whole: a header and rows of the header's width.
    let check_whole = |when: &str| {
        for e in std::fs::read_dir(&out).into_iter().flatten() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "csv") {
                let text = std::fs::read_to_string(&p).unwrap();
                let mut lines = text.lines();
                let width = lines.next().unwrap().split(',').count();
                assert!(text.ends_with('\n'), "{when}: {} cut short", p.display());
                for l in lines {
                    assert_eq!(l.split(',').count(), width, "{when}: {}", p.display());
                }
            }
        }
    };
    for (k, after_ms) in [5u64, 40, 80, 150, 300].into_iter().enumerate() {
        let mut child = run_all().spawn().unwrap();
        std::thread::sleep(std::time::Duration::from_millis(after_ms));
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        check_whole(&format!("kill {k} after {after_ms} ms"));
    }
    // A complete run: whole files, nothing of the killed runs left.
    let status = run_all().status().unwrap();
    assert!(status.success());
    check_whole("after the complete run");
    let names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.iter().any(|n| n.starts_with('.')),
        "leftovers of killed runs: {names:?}"
    );
    assert_eq!(names.iter().filter(|n| n.ends_with(".csv")).count(), 6);
}

#[test]
fn an_error_during_a_run_starts_a_line_of_its_own_after_the_progress() {
    let dir = temp_dir("progress");
    // 350 N m on the pendulum at t = 10 s: the plant's state overflows mid-run.
    let sc = edited_scenario(
        &dir,
        "6.4-disturbance.toml",
        "blowup.toml",
        &[("magnitude = 0.01 }", "magnitude = 350.0 }")],
    );
    let o = furuta()
        .arg("simulate")
        .arg(&sc)
        .arg("--out")
        .arg(dir.join("o"))
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("s simulated"), "progress was shown: {err:?}");
    let line = err
        .split('\n')
        .find(|l| l.contains("non-finite"))
        .unwrap_or_else(|| panic!("{err:?}"));
    assert!(
        line.starts_with(&sc.display().to_string()),
        "the message shares a line with the progress: {line:?}"
    );
}

// ---- 17. Mutated specs through the binary: exit 0 or 1, never a crash; every line placed ---

#[test]
fn mutated_specs_through_codegen_exit_cleanly_with_placed_errors() {
    let dir = temp_dir("fuzz-bin");
    let bases: Vec<String> = [
        "furuta_full.toml",
        "furuta_simplified.toml",
        "cartpole.toml",
    ]
    .iter()
    .map(|n| {
        std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("model-spec/specs")
                .join(n),
        )
        .unwrap()
    })
    .collect();
    let snippets = [
        "(",
        ")",
        "^",
        "\"",
        "\\",
        "\\\"é",
        "\\u00e9",
        "é",
        "\u{a0}",
        "[",
        "]",
        "=",
        "\n",
        "1e999",
        "break",
        "_dot",
        "x",
        &"(".repeat(300),
        &"-".repeat(50_000),
        &"^x".repeat(50_000),
    ];
    let mut state = 0x0DDB_1A5E_5BAD_5EEDu64;
    let mut next = move |n: usize| {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) % n as u64) as usize
    };
    let (mut ok, mut refused) = (0, 0);
    for case in 0..150 {
        let mut text = bases[case % bases.len()].clone();
        for _ in 0..1 + next(3) {
            let cuts: Vec<usize> = text
                .char_indices()
                .map(|(i, _)| i)
                .chain([text.len()])
                .collect();
            let at = cuts[next(cuts.len())];
            if next(2) == 0 {
                text.insert_str(at, snippets[next(snippets.len())]);
            } else {
                let end = cuts[(cuts.iter().position(|&c| c == at).unwrap() + 1 + next(6))
                    .min(cuts.len() - 1)];
                text.replace_range(at..end, "");
            }
        }
        let path = dir.join(format!("m{case}.toml"));
        std::fs::write(&path, &text).unwrap();
        let o = furuta().arg("codegen").arg(&path).output().unwrap();
        let err = stderr(&o);
        match o.status.code() {
            Some(0) => {
                ok += 1;
                assert!(String::from_utf8_lossy(&o.stdout).contains("pub fn dynamics"));
            }
            Some(1) => {
                refused += 1;
                let prefix = format!("{}:", path.display());
                for line in err.lines() {
                    let rest = line
                        .strip_prefix(&prefix)
                        .unwrap_or_else(|| panic!("case {case}: unplaced line {line:?}"));
                    let mut parts = rest.splitn(3, ':');
                    let l: usize = parts.next().unwrap().parse().unwrap_or(0);
                    let c: usize = parts.next().unwrap().parse().unwrap_or(0);
                    assert!(l >= 1 && c >= 1, "case {case}: {line}");
                    assert!(l <= text.split('\n').count(), "case {case}: {line}");
                }
            }
            other => panic!("case {case}: exit {other:?}: {err}\n{text}"),
        }
    }
    assert!(
        ok >= 10 && refused >= 50,
        "{ok} accepted, {refused} refused"
    );
}
