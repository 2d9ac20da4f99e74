//! `furuta sweep`: the same seed gives the same table whatever the number of threads; bad
//! ranges and bad parameter names are refused with a clear message; the files are written.

use std::path::{Path, PathBuf};
use std::process::Command;

use furuta::scenario::Scenario;
use furuta::sweep::{csv, run_sweep, write_sweep, StartRange, SweepSettings};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn scenario() -> Scenario {
    Scenario::load(root().join("scenarios/6.2-input-bounds.toml")).unwrap()
}

fn settings() -> SweepSettings {
    SweepSettings {
        runs: 6,
        seed: 42,
        mismatch: 0.2,
        params: None,
        starts: vec![StartRange::parse("theta1=-0.5:0.5").unwrap()],
        duration: Some(3.0),
    }
}

fn sweep_csv(threads: usize) -> String {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let rows = pool
        .install(|| run_sweep(&scenario(), &settings(), &|| {}))
        .unwrap();
    csv(&rows)
}

#[test]
fn same_seed_gives_the_same_csv_with_one_and_two_threads() {
    let one = sweep_csv(1);
    let two = sweep_csv(2);
    assert_eq!(one, two);
    assert_eq!(one.lines().count(), 7, "{one}");
    // The draws are really random: the factors and the starts differ between runs.
    let lines: Vec<&str> = one.lines().skip(1).collect();
    assert_ne!(lines[0].split(',').nth(1), lines[1].split(',').nth(1));
    // ... and a different seed gives different draws.
    let mut s = settings();
    s.seed = 43;
    let other = csv(&run_sweep(&scenario(), &s, &|| {}).unwrap());
    assert_ne!(one, other);
}

#[test]
fn factors_and_starts_stay_in_their_ranges_and_reach_the_plant() {
    let base = scenario();
    let s = settings();
    for i in 0..20 {
        let (sc, factors) = furuta::sweep::run_scenario(&base, &s, i).unwrap();
        // Every non-zero parameter but g is scaled (b1 is zero in table 3.1).
        assert_eq!(factors.len(), 13, "{factors:?}");
        assert!(factors.iter().all(|(n, _)| n != "g" && n != "b1"));
        for (_, f) in &factors {
            assert!((0.8..=1.2).contains(f), "factor {f}");
        }
        assert!((-0.5..=0.5).contains(&sc.initial_state[2]));
        assert_eq!(sc.initial_state[0], base.initial_state[0]);
        let p = sc.plant_params().unwrap();
        let p0 = base.plant_params().unwrap();
        let names = generated::furuta_full::PARAMETER_NAMES;
        let m2 = names.iter().position(|n| *n == "m2").unwrap();
        let f = factors.iter().find(|(n, _)| n == "m2").unwrap().1;
        assert!((p[m2] - f * p0[m2]).abs() < 1e-15);
    }
}

#[test]
fn bad_ranges_are_refused_with_a_clear_message() {
    for (text, says) in [
        (
            "theta1=0.5:-0.5",
            "lower end 0.5 is above the upper end -0.5",
        ),
        ("theta9=-1:1", "unknown state `theta9`"),
        ("theta1=-1", "no `:`"),
        ("theta1", "no `=`"),
        ("theta1=a:1", "`a` is not a finite number"),
        ("theta1=-inf:1", "is not a finite number"),
        // Beyond the bound of a scenario's initial_state (scenario::PLAUSIBLE_STATE).
        ("theta1=-1000:1000", "`-1000` is not a plausible state"),
        ("theta0_dot=0:100.5", "`100.5` is not a plausible state"),
    ] {
        let e = StartRange::parse(text).unwrap_err().to_string();
        assert!(e.contains(says), "{text}: {e}");
        assert!(e.contains("theta0, theta0_dot, theta1, theta1_dot"), "{e}");
    }
}

#[test]
fn start_ranges_are_held_to_the_initial_state_bound() {
    let bound = furuta::scenario::PLAUSIBLE_STATE;
    let r = StartRange::parse(&format!("theta1=-{bound}:{bound}")).unwrap();
    assert_eq!((r.lo, r.hi), (-bound, bound));
    // A range built in the program is checked too, before anything runs.
    let mut s = settings();
    s.starts = vec![StartRange {
        state: 2,
        lo: -10.0 * bound,
        hi: 10.0 * bound,
    }];
    let e = run_sweep(&scenario(), &s, &|| {}).unwrap_err().to_string();
    assert!(
        e.contains("start range of theta1") && e.contains(&format!("+-{bound}")),
        "{e}"
    );
}

#[test]
fn bad_settings_are_refused_before_anything_runs() {
    let base = scenario();
    let mut s = settings();
    s.params = Some(vec!["m2".into(), "mass".into()]);
    let e = run_sweep(&base, &s, &|| {}).unwrap_err().to_string();
    assert!(e.contains("`mass` is not a parameter"), "{e}");
    assert!(
        e.contains("m1, L1"),
        "the message lists the parameters: {e}"
    );
    let mut s = settings();
    s.mismatch = 1.5;
    assert!(run_sweep(&base, &s, &|| {})
        .unwrap_err()
        .0
        .contains("[0, 1)"));
    let mut s = settings();
    s.runs = 0;
    assert!(run_sweep(&base, &s, &|| {}).is_err());
}

fn furuta(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_furuta"))
        .args(args)
        .current_dir(root())
        .output()
        .unwrap()
}

#[test]
fn the_command_refuses_a_bad_range_or_parameter_with_exit_code_1() {
    for (args, says) in [
        (
            vec!["--start-range", "theta1=1:-1"],
            "lower end 1 is above the upper end -1",
        ),
        (vec!["--params", "m2,nope"], "`nope` is not a parameter"),
        // b1 is 0 in the spec and 6.2 does not override it: a factor on it is no mismatch.
        (
            vec!["--params", "m2,b1", "--mismatch", "0.2"],
            "`b1` is 0 in the plant",
        ),
        (vec!["--mismatch", "-0.1"], "--mismatch -0.1"),
    ] {
        let mut all = vec!["sweep", "scenarios/6.2-input-bounds.toml", "--runs", "2"];
        all.extend(args.iter());
        all.extend(["--out", "/nonexistent/never-written"]);
        let out = furuta(&all);
        assert_eq!(out.status.code(), Some(1), "{all:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{all:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn the_command_writes_the_table_the_report_and_the_figures() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("furuta-sweep-cmd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_string_lossy().to_string();
    let args = [
        "sweep",
        "scenarios/6.2-input-bounds.toml",
        "--mismatch",
        "0.2",
        "--random-starts",
        "--runs",
        "4",
        "--seed",
        "3",
        "--duration",
        "3",
    ];
    let out = furuta(&[&args[..], &["--threads", "2", "--out", &d]].concat());
    assert!(out.status.success(), "{out:?}");
    for f in [
        "sweep.csv",
        "sweep.md",
        "sweep-t_up.svg",
        "sweep-t_up.png",
        "sweep-failures.svg",
        "sweep-failures.png",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let table = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    assert_eq!(table.lines().count(), 5);
    assert!(table.starts_with("run,factor_m1,"));
    assert!(table
        .lines()
        .next()
        .unwrap()
        .ends_with(",t_up,settle,max_abs_u,violations,failed_steps,success,why"));
    let md = std::fs::read_to_string(dir.join("sweep.md")).unwrap();
    assert!(md.contains("- success: "), "{md}");
    assert!(md.contains("swing-up time"), "{md}");
    // `--run 2` replays run 2 alone, written as `furuta simulate` writes a run: its first
    // logged state is the start drawn in sweep.csv, and its swing-up time the same.
    let one = dir.join("run-2");
    let o = one.to_string_lossy().to_string();
    let replayed = furuta(&[&args[..], &["--run", "2", "--out", &o]].concat());
    assert!(replayed.status.success(), "{replayed:?}");
    let row: Vec<&str> = table.lines().nth(3).unwrap().split(',').collect();
    assert_eq!(row[0], "2");
    let header: Vec<&str> = table.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let log = std::fs::read_to_string(one.join("6.2-input-bounds-sweep-2.csv")).unwrap();
    let first: Vec<f64> = log
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .take(5)
        .map(|v| v.parse().unwrap())
        .collect();
    for (k, name) in ["theta0_0", "theta0_dot_0", "theta1_0", "theta1_dot_0"]
        .iter()
        .enumerate()
    {
        let drawn: f64 = row[col(name)].parse().unwrap();
        assert!(
            (first[k + 1] - drawn).abs() < 1e-6,
            "{name}: {} against {drawn}",
            first[k + 1]
        );
    }
    let printed = String::from_utf8_lossy(&replayed.stdout);
    let t_up = row[col("t_up")];
    let cells: Vec<&str> = printed
        .lines()
        .find(|l| l.starts_with("| 6.2-input-bounds-sweep-2 "))
        .unwrap_or_else(|| panic!("{printed}"))
        .split('|')
        .map(str::trim)
        .collect();
    assert_eq!(cells[2], t_up, "{printed}");
    let past = furuta(&[&args[..], &["--run", "4", "--out", &o]].concat());
    assert_eq!(past.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&past.stderr).contains("--run 4: the sweep has runs 0 to 3"));
    let _ = std::fs::remove_dir_all(&one);
    // No temporary files left behind.
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with('.')));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn write_sweep_lists_failures() {
    // A 0.5 s run cannot settle with 2 s to spare: every run fails, and says why.
    let mut s = settings();
    s.duration = Some(0.5);
    s.runs = 3;
    let base = scenario();
    let rows = run_sweep(&base, &s, &|| {}).unwrap();
    assert!(rows
        .iter()
        .all(|r| !r.success && !r.why.is_empty() && r.why != "ok"));
    let dir = std::env::temp_dir().join(format!("furuta-sweep-fail-{}", std::process::id()));
    let md = write_sweep(&dir, &base, &s, &rows, "").unwrap();
    assert!(md.contains("success: 0 of 3"), "{md}");
    assert!(md.contains("## Failures"), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_duration_override_is_held_to_the_scenario_limits() {
    // 20000 s at ts = 0.05 s is 400,000 samples: the limit a file's `duration` is held to.
    for d in ["20000", "1e9"] {
        let out = furuta(&[
            "sweep",
            "scenarios/6.2-input-bounds.toml",
            "--runs",
            "3",
            "--duration",
            d,
            "--out",
            "/nonexistent/never-written",
        ]);
        assert_eq!(out.status.code(), Some(1), "--duration {d}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("--duration {}", d.parse::<f64>().unwrap()))
                && err.contains("controller samples, more than the limit of 200000")
                && err.contains("`max_samples` in a `[limits]` table"),
            "{err}"
        );
        assert!(err.contains("6.2-input-bounds.toml"), "{err}");
        assert!(!err.contains("memory allocation"), "{err}");
    }
    // The same check in the library, against the file's own `[limits]`: raised samples let
    // 30000 s through the sample count, and the plant steps (3e7 at dt = 1 ms) stop it.
    let text = std::fs::read_to_string(root().join("scenarios/6.2-input-bounds.toml")).unwrap();
    let raised = format!("{text}\n[limits]\nmax_samples = 1000000\n");
    let base = Scenario::parse(&raised, "raised.toml").unwrap();
    assert_eq!(base.limits.max_samples, 1_000_000);
    assert_eq!(
        base.with_duration(15000.0, "--duration").unwrap().duration,
        15000.0
    );
    let e = base.with_duration(30000.0, "--duration").unwrap_err();
    assert!(
        e.contains("--duration 30000") && e.contains("`max_plant_steps`"),
        "{e}"
    );
    let mut s = settings();
    s.duration = Some(20000.0);
    let e = run_sweep(&scenario(), &s, &|| {}).unwrap_err().to_string();
    assert!(e.contains("--duration 20000"), "{e}");
}

#[test]
fn more_runs_than_the_limit_are_refused() {
    let out = furuta(&[
        "sweep",
        "scenarios/6.2-input-bounds.toml",
        "--runs",
        "10000000000",
        "--duration",
        "0.1",
        "--out",
        "/nonexistent/never-written",
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--runs 10000000000: more than the limit of 1000000 runs"),
        "{err}"
    );
    let mut s = settings();
    s.runs = furuta::sweep::MAX_RUNS + 1;
    let e = run_sweep(&scenario(), &s, &|| {}).unwrap_err().to_string();
    assert!(e.contains(&format!("--runs {}", s.runs)), "{e}");
}

#[test]
fn a_bad_out_folder_is_refused_before_anything_runs_with_simulates_words() {
    let dir = std::env::temp_dir().join(format!("furuta-sweep-out-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let f = file.to_string_lossy().to_string();
    for (out, says) in [
        (f.as_str(), format!("--out {f}: is a file, not a directory")),
        (
            "/proc/furuta-x",
            "--out /proc/furuta-x: cannot create the directory".to_string(),
        ),
    ] {
        let o = furuta(&[
            "sweep",
            "scenarios/6.2-input-bounds.toml",
            "--runs",
            "1",
            "--duration",
            "0.1",
            "--out",
            out,
        ]);
        assert_eq!(o.status.code(), Some(1), "{out}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(&says), "{err}");
        // `simulate` says the same of the same folder.
        let sim = furuta(&["simulate", "scenarios/6.2-input-bounds.toml", "--out", out]);
        let sim_err = String::from_utf8_lossy(&sim.stderr);
        assert!(sim_err.contains(&says), "{sim_err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_more_threads_than_runs_are_started() {
    use furuta::cli::sweep_cmd::threads;
    assert_eq!(threads(Some(1000), 3), 3);
    assert_eq!(threads(Some(2), 3), 2);
    assert!(threads(None, 1) == 1 && threads(None, 1000) >= 1);
    let dir = std::env::temp_dir().join(format!("furuta-sweep-threads-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_string_lossy().to_string();
    let o = furuta(&[
        "sweep",
        "scenarios/6.2-input-bounds.toml",
        "--runs",
        "2",
        "--duration",
        "0.5",
        "--threads",
        "1000",
        "--out",
        &d,
    ]);
    assert!(o.status.success(), "{o:?}");
    let md = std::fs::read_to_string(dir.join("sweep.md")).unwrap();
    assert!(md.contains(" on 2 threads."), "{md}");
    let _ = std::fs::remove_dir_all(&dir);
}
