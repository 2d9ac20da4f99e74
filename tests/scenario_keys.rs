//! The scenario keys no shipped scenario uses, run in a closed loop through `furuta simulate`:
//! `du_reading = "hard-bound"`, a hard `theta1_dot_max` that binds (10 rad/s, checked in the
//! plant at its 1 ms steps as well as at the samples), `theta1_dot_bound = "soft"`,
//! `rk4_substeps`, `mode = "sqp"` and `[plant.params]`. Each must change the run the way the
//! key says, and the runs that should swing up must.

mod support;
use support::furuta;

use std::path::{Path, PathBuf};

fn temp_dir(tag: &str) -> PathBuf {
    support::temp_dir("keys", tag)
}

/// One column of a run's CSV, by name.
struct Run {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Run {
    fn col(&self, name: &str) -> Vec<f64> {
        let i = self.header.iter().position(|h| h == name).unwrap();
        self.rows.iter().map(|r| r[i].parse().unwrap()).collect()
    }
    fn statuses(&self) -> Vec<String> {
        let i = self.header.iter().position(|h| h == "status").unwrap();
        self.rows.iter().map(|r| r[i].clone()).collect()
    }
    /// Whether theta1 is within 0.1 rad of upright at every sample from `t` to `t_end`.
    fn upright_between(&self, t: f64, t_end: f64) -> bool {
        let ts = self.col("t");
        let th = self.col("theta1");
        ts.iter()
            .zip(&th)
            .filter(|(s, _)| **s >= t && **s < t_end)
            .all(|(_, x)| {
                (x - std::f64::consts::PI)
                    .rem_euclid(2.0 * std::f64::consts::PI)
                    .min((std::f64::consts::PI - x).rem_euclid(2.0 * std::f64::consts::PI))
                    < 0.1
            })
    }
}

/// Simulates 6.4 (12 s, no noise) with `edits` applied; returns its log.
fn simulate(dir: &Path, name: &str, edits: &[(&str, &str)]) -> Run {
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/6.4-disturbance.toml");
    let mut text = std::fs::read_to_string(base).unwrap();
    for (old, new) in std::iter::once(&("duration = 20.0", "duration = 12.0")).chain(edits) {
        assert!(text.contains(old), "no `{old}`");
        text = text.replacen(old, new, 1);
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    let out = dir.join("out");
    let o = furuta()
        .arg("simulate")
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let csv = std::fs::read_to_string(out.join(format!("{name}.csv"))).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    Run { header, rows }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

fn max_du(u: &[f64]) -> f64 {
    u.windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(u[0].abs(), f64::max)
}

#[test]
fn keys_without_a_shipped_scenario_change_the_closed_loop_as_they_say() {
    let dir = temp_dir("all");
    let base = simulate(&dir, "base", &[]);
    assert!(base.upright_between(5.0, 10.0), "the base run swings up");
    let base_u = base.col("u");
    let base_peak = max_abs(&base.col("peak_abs_theta1_dot"));
    assert!(
        base_peak > 12.0,
        "unbounded, the swing reaches {base_peak} rad/s"
    );

    // du read as a hard bound: |u(k) - u(k-1)| <= 0.01 N m at every sample (from u = 0), and
    // no swing-up in 12 s (ERRATA.md: it needs more than ~4 s and a different strategy).
    let hb = simulate(
        &dir,
        "hardbound",
        &[(
            "du_reading = \"weight\"",
            "du_reading = \"hard-bound\"\ndu_max = 0.01",
        )],
    );
    let du = max_du(&hb.col("u"));
    assert!(du <= 0.01 + 1e-9, "hard du bound: {du}");
    assert!(
        max_du(&base_u) > 0.1,
        "the weight reading moves u much faster"
    );
    assert!(
        !hb.upright_between(5.0, 12.0),
        "no swing-up at 0.01 N m per sample"
    );

    // A hard theta1_dot bound that binds: 10 rad/s, below the 13 rad/s of the free swing.
    let bound = (
        "u_max = 0.35",
        "u_max = 0.35\ntheta1_dot_max = 10.0\ntheta1_dot_bound = \"hard\"",
    );
    let hard = simulate(&dir, "hard10", &[bound]);
    assert!(
        hard.upright_between(5.0, 10.0),
        "swings up within the bound"
    );
    let at_samples = max_abs(&hard.col("theta1_dot"));
    assert!(at_samples > 9.9, "the bound binds: {at_samples}");
    assert!(
        at_samples <= 10.0 * (1.0 + 1e-3),
        "at the samples: {at_samples}"
    );
    // In the plant at its 1 ms steps: the bound is the controller's, on its samples; between
    // them the plant (the full model, not the controller's) overshoots by a few per cent.
    let in_plant = max_abs(&hard.col("peak_abs_theta1_dot"));
    assert!(in_plant <= 10.0 * 1.05, "between the samples: {in_plant}");
    assert!(in_plant < base_peak - 2.0);

    // The same bound soft: the QP may violate it at a price; still bounded, still upright.
    // The penalty is exact (its linear weight, 1e3, exceeds the hard bound's multiplier) and
    // every hard QP here is feasible, so the soft bound plans as the hard one does, to solver
    // tolerance (while Clarabel solved the soft QPs, only its round-off told them apart).
    let soft = simulate(
        &dir,
        "soft10",
        &[(
            "u_max = 0.35",
            "u_max = 0.35\ntheta1_dot_max = 10.0\ntheta1_dot_bound = \"soft\"",
        )],
    );
    assert!(soft.upright_between(5.0, 10.0));
    assert!(max_abs(&soft.col("theta1_dot")) <= 10.0 * 1.05);
    let (us, uh) = (soft.col("u"), hard.col("u"));
    assert_eq!(us.len(), uh.len());
    let gap = us
        .iter()
        .zip(&uh)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    assert!(gap < 1e-6, "soft and hard plans differ by {gap}");

    // More RK4 substeps in the prediction: a (slightly) different model, the same behaviour.
    let rk = simulate(
        &dir,
        "rk3",
        &[("u_max = 0.35", "u_max = 0.35\nrk4_substeps = 3")],
    );
    assert!(rk.upright_between(5.0, 10.0));
    assert_ne!(rk.col("u"), base_u);
    let close = rk
        .col("u")
        .iter()
        .zip(&base_u)
        .take(10)
        .all(|(a, b)| (a - b).abs() < 0.05);
    assert!(close, "the first inputs nearly agree with one substep");

    // SQP to convergence: the status says so at nearly every sample.
    let sqp = simulate(
        &dir,
        "sqp",
        &[("u_max = 0.35", "u_max = 0.35\nmode = \"sqp\"")],
    );
    assert!(sqp.upright_between(5.0, 10.0));
    let converged = sqp.statuses().iter().filter(|s| *s == "converged").count();
    assert!(
        converged * 10 >= sqp.rows.len() * 9,
        "{converged} of {}",
        sqp.rows.len()
    );
    let base_converged = base.statuses().iter().filter(|s| *s == "converged").count();
    assert!(
        base_converged * 10 < base.rows.len(),
        "RTI does not iterate to convergence"
    );

    // A heavier pendulum in the plant only: the controller (nominal model) still swings it
    // up, along another trajectory.
    let heavy = simulate(
        &dir,
        "params",
        &[("dt = 0.001 ", "dt = 0.001\n[plant.params]\nm2 = 0.026\n")],
    );
    assert!(heavy.upright_between(5.0, 10.0));
    assert_ne!(heavy.col("theta1"), base.col("theta1"));
    assert_eq!(heavy.col("theta1")[0], base.col("theta1")[0]);
}
