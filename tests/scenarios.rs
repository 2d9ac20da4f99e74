//! The seed's six simulations (seven files) in closed loop, full-model plant, as
//! `cargo run --release` runs them: each swings up from hanging and stays up, the hard bounds
//! hold in the plant, 6.4 recovers from its pulse, the noisy runs stay close, and with the EKF a
//! constant disturbance torque leaves no offset in theta0. Checked against the numbers,
//! computed from the plant's logged states here (not from the metrics module alone).

mod support;
use support::{load_scenario as load, settled_after};

use furuta::cli::sim_cmd::simulate_scenario;
use furuta::metrics::upright_error;

#[test]
fn every_seed_scenario_swings_up_holds_and_respects_its_bounds() {
    for name in [
        "6.1-no-input-bounds.toml",
        "6.2-input-bounds.toml",
        "6.3-q2.toml",
        "6.3-q3.toml",
        "6.4-disturbance.toml",
        "6.5-noise.toml",
        "6.6-output-bounds.toml",
    ] {
        let s = load(name);
        let run = simulate_scenario(&s, false).unwrap();
        let rows = &run.log.rows;
        assert!(rows.iter().all(|r| r.ok), "{name}: a step fell back");
        let pulse = s.disturbance.pulse;
        let before_pulse: Vec<_> = rows
            .iter()
            .filter(|r| pulse.is_none_or(|p| r.t < p.start))
            .cloned()
            .collect();
        let band = if s.noise.is_some() { 0.1 } else { 0.05 };
        let settle = settled_after(&before_pulse, band)
            .unwrap_or_else(|| panic!("{name}: never settles within {band} rad"));
        assert!(settle <= 3.0, "{name}: settles at {settle} s");
        if let Some(u_max) = s.controller.u_max {
            assert!(
                rows.iter().all(|r| r.u[0].abs() <= u_max + 1e-9),
                "{name}: |u| above {u_max}"
            );
        }
        if let Some(w) = s.state_bound("theta1_dot").map(|b| b.max) {
            let worst = rows.iter().fold(0.0f64, |m, r| m.max(r.peak_abs[3]));
            assert!(
                worst <= w + 1e-6,
                "{name}: |theta1_dot| reached {worst} > {w} in the plant"
            );
        }
        if s.noise.is_some() {
            let after: Vec<f64> = rows
                .iter()
                .filter(|r| {
                    r.t >= settle && pulse.is_none_or(|p| r.t < p.start || r.t > p.start + 2.0)
                })
                .map(|r| upright_error(r.x[2]))
                .collect();
            let rms = (after.iter().map(|e| e * e).sum::<f64>() / after.len() as f64).sqrt();
            assert!(rms < 0.02, "{name}: RMS {rms} after settling");
        }
        if let Some(p) = pulse {
            support::assert_recovers(rows, p.start, 2.0, name);
        }
    }
}

#[test]
fn with_the_ekf_a_constant_torque_leaves_no_offset_in_theta0() {
    let mut s = load("6.4-disturbance.toml");
    s.disturbance.pulse = None;
    s.disturbance.constant = 0.002;
    s.duration = 12.0;
    assert!(s.estimator.enabled);
    let run = simulate_scenario(&s, false).unwrap();
    let last: Vec<_> = run.log.rows.iter().filter(|r| r.t >= 10.0).collect();
    let mean_theta0 = last.iter().map(|r| r.x[0]).sum::<f64>() / last.len() as f64;
    assert!(
        mean_theta0.abs() < 0.01,
        "theta0 offset {mean_theta0} with the EKF"
    );
    // The pendulum leans to where gravity balances the torque, and the EKF knows the torque.
    let p = generated::furuta_full::Params::default();
    let lean = (0.002 / (p.g * p.m2 * p.l2)).asin();
    let mean_err = last.iter().map(|r| upright_error(r.x[2])).sum::<f64>() / last.len() as f64;
    assert!(
        (mean_err + lean).abs() < 0.01,
        "theta1 - pi = {mean_err}, expected about {}",
        -lean
    );
    let d_hat = last.iter().map(|r| r.d_hat[0]).sum::<f64>() / last.len() as f64;
    assert!((d_hat - 0.002).abs() < 2e-4, "estimated torque {d_hat}");
    // Without the EKF the seed's controller leaves an offset: ours too (that is what the EKF fixes).
    s.estimator.enabled = false;
    let run = simulate_scenario(&s, false).unwrap();
    let last: Vec<_> = run.log.rows.iter().filter(|r| r.t >= 10.0).collect();
    let mean_theta0 = last.iter().map(|r| r.x[0]).sum::<f64>() / last.len() as f64;
    assert!(
        mean_theta0.abs() > 0.05,
        "without the EKF theta0 should be off, got {mean_theta0}"
    );
}

#[test]
fn the_seed_exact_settings_stay_at_the_bottom() {
    let s = load("6.3-q3.toml").with_seed_settings();
    let run = simulate_scenario(&s, false).unwrap();
    assert!(
        run.log
            .rows
            .iter()
            .all(|r| upright_error(r.x[2]).abs() > 2.5),
        "Hc = 2 without a terminal cost does not swing up"
    );
}
