//! A scenario run end to end with a stand-in controller (zero torque: the NMPC is not needed to
//! check the files): the CSV has a header and one row per sample, the figures decode, the
//! comparison and the summary are written, nothing half-written is left behind.

use furuta::closed_loop::{metrics_context, run, ControlOutput, Controller};
use furuta::report::{write_comparison, write_run, write_summary};
use furuta::scenario::Scenario;

struct Zero;
impl Controller for Zero {
    fn step(&mut self, _t: f64, _x: &[f64], _d: &[f64]) -> ControlOutput {
        ControlOutput {
            u: vec![0.0],
            status: "zero".into(),
            ok: true,
            iterations: 0,
        }
    }
}

#[test]
fn a_run_writes_csv_figures_comparison_and_summary() {
    let dir = std::env::temp_dir().join(format!("furuta-report-test-{}", std::process::id()));
    let mut s = Scenario::load("scenarios/6.5-noise.toml").unwrap();
    s.duration = 1.0;
    let log = run(&s, &mut Zero, |_, _| {}).unwrap();
    let m = write_run(&dir, &s, &log).unwrap();
    assert_eq!(m.swing_up_time, None, "zero torque does not swing up");
    let csv = std::fs::read_to_string(dir.join("6.5-noise.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("t,theta0,theta0_dot,theta1,theta1_dot,u,tau2,y_theta0"));
    assert_eq!(lines.count(), 20);
    let q2 = Scenario::load("scenarios/6.3-q2.toml").unwrap();
    let q3 = Scenario::load("scenarios/6.3-q3.toml").unwrap();
    let paths = write_comparison(
        &dir,
        "6.3-comparison",
        &[("Q2", &q2, &log), ("Q3", &q3, &log)],
    )
    .unwrap();
    assert_eq!(paths.len(), 4);
    let text = write_summary(&dir, &[(s.name.clone(), metrics_context(&s).bounds, m)]).unwrap();
    assert!(text.contains("| 6.5-noise | never |"), "{text}");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "6.3-comparison-input.png",
            "6.3-comparison-input.svg",
            "6.3-comparison-states.png",
            "6.3-comparison-states.svg",
            "6.5-noise-input.png",
            "6.5-noise-input.svg",
            "6.5-noise-states.png",
            "6.5-noise-states.svg",
            "6.5-noise.csv",
            "summary.md",
        ]
    );
    for n in names.iter().filter(|n| n.ends_with(".png")) {
        let bytes = std::fs::read(dir.join(n)).unwrap();
        png::Decoder::new(&bytes[..])
            .read_info()
            .expect("a valid PNG");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
