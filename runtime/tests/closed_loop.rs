//! Closed loop with the simplified model as the plant (the test's own 1 ms RK4 of the
//! hand-solved equations), the NMPC in the loop the whole time.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, plant_step, upright_error, Rng, Simplified};
use runtime::{ControllerSettings, NmpcController, OcpDefinition, StepOutcome};

struct Run {
    /// (t, x, u)
    log: Vec<(f64, [f64; 4], f64)>,
    fallbacks: usize,
}

fn run(ocp: OcpDefinition<4, 1>, settings: ControllerSettings, x0: [f64; 4], seconds: f64) -> Run {
    let plant = Simplified::default();
    let ts = ocp.ts;
    let mut c = NmpcController::new(model(), ocp, settings).unwrap();
    let mut x = x0;
    let mut log = Vec::new();
    let mut fallbacks = 0;
    let steps = (seconds / ts).round() as usize;
    for k in 0..steps {
        let r = c.step(&x);
        if r.outcome != StepOutcome::Solved {
            fallbacks += 1;
        }
        log.push((k as f64 * ts, x, r.input[0]));
        x = plant_step(&plant, x, r.input[0], 0.0, ts);
    }
    log.push((steps as f64 * ts, x, f64::NAN));
    Run { log, fallbacks }
}

/// First time after which |theta1 - pi| < tol for good (None if never).
fn settle_time(run: &Run, tol: f64) -> Option<f64> {
    let mut t_settle = None;
    for &(t, x, _) in &run.log {
        if upright_error(x[2]) < tol {
            t_settle.get_or_insert(t);
        } else {
            t_settle = None;
        }
    }
    t_settle
}

#[test]
fn default_swings_up_from_hanging_at_rest() {
    let r = run(
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
        [0.0; 4],
        6.0,
    );
    let max_u = r
        .log
        .iter()
        .filter(|e| e.2.is_finite())
        .fold(0.0f64, |m, e| m.max(e.2.abs()));
    let t = settle_time(&r, 0.05);
    let peak_rate = r.log.iter().fold(0.0f64, |m, e| m.max(e.1[3].abs()));
    eprintln!("hanging at rest: settled (|theta1 - pi| < 0.05 for good) at {t:?} s, max |u| {max_u:.3}, peak |theta1_dot| {peak_rate:.2}, fallbacks {}", r.fallbacks);
    assert!(max_u <= 0.35 + 1e-9);
    assert!(t.is_some_and(|t| t <= 3.0), "settle time {t:?}");
    assert_eq!(r.fallbacks, 0);
}

#[test]
fn default_swings_up_from_random_initial_states() {
    let mut rng = Rng(0xC0FFEE);
    let mut worst = 0.0f64;
    for n in 0..30 {
        let x0 = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-3.0, 3.0),
            rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
            rng.uniform(-3.0, 3.0),
        ];
        let r = run(
            OcpDefinition::furuta_default(),
            ControllerSettings::furuta(),
            x0,
            5.0,
        );
        let t = settle_time(&r, 0.05);
        let max_u = r
            .log
            .iter()
            .filter(|e| e.2.is_finite())
            .fold(0.0f64, |m, e| m.max(e.2.abs()));
        assert!(max_u <= 0.35 + 1e-9);
        assert!(
            t.is_some_and(|t| t <= 3.0),
            "start {n} {x0:?}: settle time {t:?}"
        );
        worst = worst.max(t.unwrap());
    }
    eprintln!("30 random starts: worst settle time {worst:.2} s");
}

#[test]
fn seed_exact_settings_stay_near_the_bottom() {
    let r = run(
        OcpDefinition::seed_exact(),
        ControllerSettings::furuta(),
        [0.0; 4],
        10.0,
    );
    let max_th = r.log.iter().fold(0.0f64, |m, e| m.max(e.1[2].abs()));
    let max_u = r
        .log
        .iter()
        .filter(|e| e.2.is_finite())
        .fold(0.0f64, |m, e| m.max(e.2.abs()));
    eprintln!(
        "seed exact (Hc = 2, no terminal cost): max |theta1| {max_th:.3} rad, max |u| {max_u:.4}"
    );
    assert!(
        max_th < 0.5,
        "the seed's settings unexpectedly left the bottom: {max_th}"
    );
}

// Soft bounds and Clarabel need the `clarabel` feature.
#[cfg(feature = "clarabel")]
#[test]
fn soft_theta1_rate_bound_is_respected_during_the_swing_up() {
    // The seed's 6.6 bound (14.5 rad/s) is not active (peak about 12.3); 9 rad/s is, and the
    // controller swings up slower but within it (at the samples), with the exact penalty.
    for limit in [14.5, 9.0] {
        let mut bound = OcpDefinition::theta1_rate_bound_soft();
        bound.lower = -limit;
        bound.upper = limit;
        let ocp = OcpDefinition {
            state_bounds: vec![bound],
            ..OcpDefinition::furuta_default()
        };
        let r = run(ocp, ControllerSettings::furuta(), [0.0; 4], 6.0);
        let peak = r.log.iter().fold(0.0f64, |m, e| m.max(e.1[3].abs()));
        let t = settle_time(&r, 0.05);
        eprintln!("soft |theta1_dot| <= {limit}: settled at {t:?} s, sampled peak {peak:.3}");
        assert!(
            peak <= limit + 0.05,
            "peak {peak} over the soft bound {limit}"
        );
        assert!(t.is_some_and(|t| t <= 3.0), "settle time {t:?}");
        assert_eq!(r.fallbacks, 0);
    }
}

fn with_q(q: [f64; 4], terminal: runtime::TerminalCost) -> OcpDefinition<4, 1> {
    let mut w = [[0.0; 4]; 4];
    for i in 0..4 {
        w[i][i] = q[i];
    }
    OcpDefinition {
        state_weight: w,
        terminal_cost: terminal,
        ..OcpDefinition::furuta_default()
    }
}

/// The default controller (plain RTI, scaled LQR terminal cost) with the seed's weight `q`:
/// from hanging at rest, |theta1 - pi| < 0.05 for good within 3 s, |u| <= 0.35, no fallback.
fn default_swings_up_with(q: [f64; 4], name: &str) {
    let ocp = with_q(q, OcpDefinition::furuta_default().terminal_cost);
    let r = run(ocp, ControllerSettings::furuta(), [0.0; 4], 6.0);
    let max_u = r
        .log
        .iter()
        .filter(|e| e.2.is_finite())
        .fold(0.0f64, |m, e| m.max(e.2.abs()));
    let t = settle_time(&r, 0.05);
    eprintln!("{name}: settled at {t:?} s, max |u| {max_u:.3}");
    assert!(max_u <= 0.35 + 1e-9, "{name}: max |u| {max_u}");
    assert!(t.is_some_and(|t| t <= 3.0), "{name}: settle time {t:?}");
    assert_eq!(r.fallbacks, 0, "{name}");
}

#[test]
fn default_rti_swings_up_with_q1() {
    default_swings_up_with(OcpDefinition::Q1, "Q1");
}

#[test]
fn default_rti_swings_up_with_q2() {
    default_swings_up_with(OcpDefinition::Q2, "Q2");
}

#[test]
fn default_rti_swings_up_with_q3() {
    default_swings_up_with(OcpDefinition::Q3, "Q3");
}

/// The root cause, shown: with the exact LQR cost-to-go (factor 1) as terminal cost, Q1 and
/// plain RTI stay near the bottom: the quadratic cost-to-go extrapolated far from the upright
/// makes a "swing up later" plan stationary.
#[test]
fn exact_lqr_terminal_cost_with_q1_does_not_swing_up() {
    let ocp = with_q(OcpDefinition::Q1, runtime::TerminalCost::Lqr);
    let r = run(ocp, ControllerSettings::furuta(), [0.0; 4], 6.0);
    let max_th = r.log.iter().fold(0.0f64, |m, e| m.max(e.1[2].abs()));
    eprintln!("Q1, exact LQR terminal cost: max |theta1| {max_th:.3} rad");
    assert!(max_th < 1.0, "unexpectedly left the bottom: {max_th}");
}
