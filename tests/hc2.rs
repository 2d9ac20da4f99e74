//! The seed's Hc = 2 (exactly two free moves per horizon), full-model plant at 1 ms, as
//! `cargo run --release` runs it. The seven `scenarios/6.x-*-hc2.toml`: pre-stabilised
//! predictions (`prediction_feedback = "lqr"`) with the Astrom-Furuta energy pump outside the
//! LQR region (`[controller.prediction_feedback_pump]`): from hanging each swings up and holds,
//! rejects its pulse (6.4-6.6), keeps |u| <= 0.35 and (6.6) |theta1_dot| <= 14.5 at every plant
//! step. The earlier attempt, `scenarios/variants/6.4-hc2-feedback.toml` (an energy cost term in
//! place of the pump, 5 of 7 from hanging: docs/hc2.md), swings up in 6.4, rejects the pulse,
//! and catches and holds from 0.64 rad off the upright in all seven. Checked on the plant's
//! logged states.

mod support;
use support::{load_scenario as load, settled_after};

use furuta::cli::sim_cmd::simulate_scenario;
use furuta::scenario::PumpConfig;
use furuta::scenario::{OutputCostConfig, OutputReference, Scenario};
use runtime::{ControlHorizon, FeedbackGain, OutputStages};

/// The seven seed scenarios with the seed's Hc = 2.
const HC2: [&str; 7] = [
    "6.1-no-input-bounds-hc2.toml",
    "6.2-input-bounds-hc2.toml",
    "6.3-q2-hc2.toml",
    "6.3-q3-hc2.toml",
    "6.4-disturbance-hc2.toml",
    "6.5-noise-hc2.toml",
    "6.6-output-bounds-hc2.toml",
];

#[test]
fn hc2_with_the_energy_pump_swings_up_from_hanging_in_all_seven_scenarios() {
    for name in HC2 {
        let s = load(name);
        // Exactly two free moves, the seed's Hp, Q, R and bounds as in the Hc = Hp file.
        let base = load(&name.replace("-hc2", ""));
        let c = &s.controller;
        assert_eq!(c.hc, ControlHorizon::Moves(2), "{name}");
        assert_eq!(c.prediction_feedback, Some(FeedbackGain::Lqr), "{name}");
        assert!(matches!(
            c.prediction_feedback_pump,
            Some(PumpConfig { ref energy, ref phase, .. })
                if energy == "pendulum_energy" && phase == "pump_phase"
        ));
        assert_eq!(
            (c.hp, &c.q, c.r, c.u_max, &c.state_bounds),
            (
                base.controller.hp,
                &base.controller.q,
                base.controller.r,
                base.controller.u_max,
                &base.controller.state_bounds
            ),
            "{name}"
        );
        assert_eq!(
            s.initial_state,
            vec![0.0; 4],
            "{name}: from hanging at rest"
        );
        // Measured: up (0.1 rad) between 1.35 and 7.35 s.
        check(name, &s, 0.1, 10.0);
    }
}

/// Checks a run: settled within `band` by `by` seconds (before any pulse), every step after
/// that solved, the pulse (if any) recovered within 2 s, |u| and |theta1_dot| within the
/// scenario's bounds at every plant step (the input is held over the sample).
fn check(name: &str, s: &Scenario, band: f64, by: f64) {
    let run = simulate_scenario(s, false).unwrap();
    let rows = &run.log.rows;
    let pulse = s.disturbance.pulse;
    let before: Vec<_> = rows
        .iter()
        .filter(|r| pulse.is_none_or(|p| r.t < p.start))
        .cloned()
        .collect();
    let settle = settled_after(&before, band)
        .unwrap_or_else(|| panic!("{name}: never settles within {band} rad"));
    assert!(settle <= by, "{name}: settles at {settle} s");
    assert!(
        rows.iter().filter(|r| r.t >= settle).all(|r| r.ok),
        "{name}: a step fell back after the swing-up"
    );
    if let Some(u_max) = s.controller.u_max {
        assert!(
            rows.iter().all(|r| r.u[0].abs() <= u_max + 1e-9),
            "{name}: |u| above {u_max}"
        );
    }
    if let Some(w) = s.state_bound("theta1_dot").map(|b| b.max) {
        let worst = rows.iter().fold(0.0f64, |m, r| m.max(r.peak_abs[3]));
        assert!(worst <= w + 1e-6, "{name}: |theta1_dot| reached {worst}");
    }
    if let Some(p) = pulse {
        support::assert_recovers(rows, p.start, 2.0, name);
    }
}

#[test]
fn hc2_with_prediction_feedback_swings_up_from_hanging_and_rejects_the_pulse() {
    let s = load("variants/6.4-hc2-feedback.toml");
    assert_eq!(s.controller.hc, ControlHorizon::Moves(2));
    assert_eq!(s.controller.prediction_feedback, Some(FeedbackGain::Lqr));
    // Measured: up (0.1 rad) at 4.70 s, within 0.05 rad from 6.20 s.
    check("6.4-hc2-feedback", &s, 0.1, 6.0);
}

#[test]
fn hc2_with_prediction_feedback_catches_in_all_seven_scenarios() {
    let reference = load("variants/6.4-hc2-feedback.toml").controller;
    for name in [
        "6.1-no-input-bounds.toml",
        "6.2-input-bounds.toml",
        "6.3-q2.toml",
        "6.3-q3.toml",
        "6.4-disturbance.toml",
        "6.5-noise.toml",
        "6.6-output-bounds.toml",
    ] {
        let mut s = load(name);
        s.initial_state = vec![0.0, 0.0, 2.5, 0.0];
        let c = &mut s.controller;
        c.hc = ControlHorizon::Moves(2);
        c.prediction_feedback = Some(FeedbackGain::Lqr);
        c.prediction_feedback_region = reference.prediction_feedback_region;
        c.output_costs_outside_region = true;
        c.output_costs = vec![OutputCostConfig {
            name: "energy".into(),
            index: 0,
            weight: 5e3,
            reference: OutputReference::Upright,
            stages: OutputStages::Both,
        }];
        assert_eq!(c.output_costs, reference.output_costs);
        // Measured: within 0.1 rad by 0.55-1.00 s in all seven.
        check(name, &s, 0.1, 1.5);
    }
}
