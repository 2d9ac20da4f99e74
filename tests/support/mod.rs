//! Helpers of the root package's integration tests that drive the `furuta` binary: the
//! command, scratch folders, the shipped scenarios, and the libm rlib to link a no_std
//! codegen file against. Each test file uses a part of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The path of the `furuta` binary cargo built for the tests.
pub fn furuta_bin() -> &'static str {
    env!("CARGO_BIN_EXE_furuta")
}

/// A command running the `furuta` binary.
pub fn furuta() -> Command {
    Command::new(furuta_bin())
}

/// A fresh (emptied) folder `furuta-PREFIX-TAG-PID` in the system's temp folder.
pub fn temp_dir(prefix: &str, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("furuta-{prefix}-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A fresh (emptied) folder `name` in cargo's temp folder for integration tests.
pub fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A shipped scenario file, `scenarios/NAME`.
pub fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
}

/// The libm rlib that cargo built for the workspace (`generated` without std uses it), to
/// link a no_std codegen file against.
pub fn libm_rlib() -> PathBuf {
    let deps = Path::new(furuta_bin()).parent().unwrap().join("deps");
    std::fs::read_dir(&deps)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| {
            let n = p.file_name().unwrap().to_string_lossy().to_string();
            n.starts_with("liblibm-") && n.ends_with(".rlib")
        })
        .expect("libm rlib in target/*/deps")
}

/// A shipped scenario file (`scenarios/NAME`, the extension included), loaded.
pub fn load_scenario(name: &str) -> furuta::scenario::Scenario {
    furuta::scenario::Scenario::load(scenario(name)).unwrap()
}

/// The first time from which `inside` holds at every later row of `rows` (the first row's
/// time if it always does), `None` if it does not hold at the last row.
pub fn within_for_good(
    rows: &[furuta::log::LogRow],
    inside: impl Fn(&furuta::log::LogRow) -> bool,
) -> Option<f64> {
    match rows.iter().rposition(|r| !inside(r)) {
        None => Some(rows.first()?.t),
        Some(i) if i + 1 < rows.len() => Some(rows[i + 1].t),
        Some(_) => None,
    }
}

/// Time after which |theta1 - pi| < `band` for the rest of `rows`.
pub fn settled_after(rows: &[furuta::log::LogRow], band: f64) -> Option<f64> {
    within_for_good(rows, |r| {
        furuta::metrics::upright_error(r.x[2]).abs() < band
    })
}

/// Asserts that the pendulum is back within 0.05 rad of upright for good within `within`
/// seconds of a pulse that starts at `start` (`name` in the messages).
pub fn assert_recovers(rows: &[furuta::log::LogRow], start: f64, within: f64, name: &str) {
    let after: Vec<_> = rows.iter().filter(|r| r.t >= start).cloned().collect();
    let back = settled_after(&after, 0.05)
        .unwrap_or_else(|| panic!("{name}: never recovers from the pulse"));
    assert!(
        back - start <= within,
        "{name}: recovers {} s after the pulse",
        back - start
    );
}
