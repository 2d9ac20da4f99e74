//! The replay page's data (no browser: see tests/browser.rs for the page itself): one
//! self-contained file whose embedded runs read back as written, decimated to 50 ms with the
//! plant's peaks kept, and `update_index` adding a run to a page instead of replacing it.

use std::path::{Path, PathBuf};

use furuta::cli::sim_cmd::{simulate_scenario, Run};
use furuta::replay::{read_page, run_data, update_index, write_index, ReplayRun, INDEX};
use furuta::scenario::Scenario;
use serde_json::Value;

fn short(name: &str, seconds: f64) -> Run {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut s = Scenario::load(root.join("scenarios").join(format!("{name}.toml"))).unwrap();
    s.duration = seconds;
    simulate_scenario(&s, false).unwrap()
}

fn replay(r: &Run) -> ReplayRun<'_> {
    ReplayRun {
        scenario: &r.scenario,
        log: &r.log,
        metrics: &r.metrics,
    }
}

fn scratch(what: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("furuta-replay-{}-{what}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn names(runs: &[Value]) -> Vec<&str> {
    runs.iter().map(|r| r["name"].as_str().unwrap()).collect()
}

#[test]
fn the_page_embeds_every_run_and_reads_back() {
    let a = short("6.4-disturbance", 2.0);
    let b = short("6.2-input-bounds", 2.0);
    let dir = scratch("write");
    let path = write_index(&dir, &[replay(&a), replay(&b)]).unwrap();
    assert_eq!(path, dir.join(INDEX));
    let html = std::fs::read_to_string(&path).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(
        !html.contains("<script src") && !html.contains("<link"),
        "not self-contained"
    );
    let (columns, runs) = read_page(&html).expect("the page's data block");
    assert_eq!(columns[0], "scenario");
    assert!(columns.iter().any(|c| c == "swing-up [s]"));
    assert_eq!(names(&runs), ["6.4-disturbance", "6.2-input-bounds"]);
    let r = &runs[0];
    // 2 s at the controller's 50 ms: 40 samples, each state and the input.
    assert_eq!(r["t"].as_array().unwrap().len(), 40);
    assert_eq!(r["x"].as_array().unwrap().len(), 4);
    assert_eq!(r["u_max"].as_f64(), Some(0.35));
    assert_eq!(r["reference"][2].as_f64(), Some(std::f64::consts::PI));
    // The samples are the log's, rounded to 1e-4 rad.
    for (k, row) in a.log.rows.iter().enumerate() {
        let th1 = r["x"][2][k].as_f64().unwrap();
        assert!((th1 - row.x[2]).abs() <= 0.5e-4 + 1e-12, "sample {k}");
        let peak = r["peak"][k].as_f64().unwrap();
        assert!(peak + 0.5e-3 >= row.peak_abs[3]);
    }
    // The summary row is the one of summary.md.
    assert_eq!(r["cells"][0].as_str(), Some("6.4-disturbance"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_faster_controller_is_decimated_to_50_ms_keeping_the_plants_peaks() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut s = Scenario::load(root.join("scenarios/6.2-input-bounds.toml")).unwrap();
    s.duration = 1.0;
    s.controller.ts = 0.01;
    let run = simulate_scenario(&s, false).unwrap();
    let (_, data) = run_data(&replay(&run));
    let t = data["t"].as_array().unwrap();
    assert_eq!(t.len(), 20, "1 s at 50 ms");
    assert!((data["ts"].as_f64().unwrap() - 0.05).abs() < 1e-12);
    let peaks = data["peak"].as_array().unwrap();
    for (k, p) in peaks.iter().enumerate() {
        let want = run.log.rows[5 * k..5 * k + 5]
            .iter()
            .map(|r| r.peak_abs[3].max(r.x[3].abs()))
            .fold(0.0, f64::max);
        assert!(
            (p.as_f64().unwrap() - want).abs() <= 0.5e-3 + 1e-12,
            "peak {k}"
        );
    }
}

#[test]
fn update_index_adds_a_run_to_the_page_and_replaces_one_of_the_same_name() {
    let a = short("6.4-disturbance", 1.0);
    let b = short("6.2-input-bounds", 1.0);
    let dir = scratch("update");
    // No page yet: a page with the run alone.
    update_index(&dir, &dir, &replay(&a)).unwrap();
    let html = std::fs::read_to_string(dir.join(INDEX)).unwrap();
    assert_eq!(names(&read_page(&html).unwrap().1), ["6.4-disturbance"]);
    update_index(&dir, &dir, &replay(&b)).unwrap();
    let a2 = short("6.4-disturbance", 1.5);
    update_index(&dir, &dir, &replay(&a2)).unwrap();
    let html = std::fs::read_to_string(dir.join(INDEX)).unwrap();
    let (_, runs) = read_page(&html).unwrap();
    assert_eq!(names(&runs), ["6.4-disturbance", "6.2-input-bounds"]);
    assert_eq!(
        runs[0]["t"].as_array().unwrap().len(),
        30,
        "replaced by the 1.5 s run"
    );
    // A file that is not such a page is replaced by a page, not merged into.
    std::fs::write(dir.join(INDEX), "<html>something else</html>").unwrap();
    update_index(&dir, &dir, &replay(&b)).unwrap();
    let html = std::fs::read_to_string(dir.join(INDEX)).unwrap();
    assert_eq!(names(&read_page(&html).unwrap().1), ["6.2-input-bounds"]);
    // No temporary file left behind.
    assert!(std::fs::read_dir(&dir).unwrap().all(|e| !e
        .unwrap()
        .file_name()
        .to_string_lossy()
        .starts_with('.')));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_script_end_tag_in_the_data_cannot_close_the_block() {
    let mut a = short("6.2-input-bounds", 0.5);
    a.scenario.description = "</script><script>alert(1)</script>".into();
    let dir = scratch("escape");
    write_index(&dir, &[replay(&a)]).unwrap();
    let html = std::fs::read_to_string(dir.join(INDEX)).unwrap();
    assert!(!html.contains("</script><script>alert"));
    let (_, runs) = read_page(&html).unwrap();
    assert_eq!(
        runs[0]["description"].as_str(),
        Some("</script><script>alert(1)</script>")
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn furuta_simulate_writes_the_page_and_adds_to_it() {
    let dir = scratch("cli");
    let d = dir.to_string_lossy().to_string();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for extra in [&[][..], &["--seed-settings"][..]] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_furuta"))
            .args(["simulate", "scenarios/6.2-input-bounds.toml", "--out", &d])
            .args(extra)
            .current_dir(root)
            .output()
            .unwrap();
        assert!(out.status.success(), "{out:?}");
    }
    let html = std::fs::read_to_string(dir.join(INDEX)).unwrap();
    let (_, runs) = read_page(&html).unwrap();
    assert_eq!(names(&runs), ["6.2-input-bounds", "6.2-input-bounds-seed"]);
    assert_eq!(runs[0]["t"].as_array().unwrap().len(), 400, "20 s at 50 ms");
    let _ = std::fs::remove_dir_all(&dir);
}
