//! A mechanism of one's own under the furuta NMPC: a reaction-wheel pendulum, written as a spec
//! (`reaction_wheel.toml`), generated at build time and balanced upright by
//! `runtime::NmpcController`. The plant is the same model with perturbed parameters,
//! integrated with a fine step; the controller sees only the nominal model.
//!
//! Prints a table and the final angle error; exits with status 1 if the pendulum is not held
//! within `TOLERANCE` of upright over the last `HOLD` seconds.

use generated::Model;
use runtime::{
    rk4, Bounds, ControlHorizon, ControllerSettings, NmpcController, OcpDefinition, OutputTerms,
    Softening, StateBound, StepOutcome, TerminalCost,
};
use std::f64::consts::PI;
use std::process::ExitCode;

generated::model!(
    /// The reaction-wheel pendulum of `reaction_wheel.toml` (path relative to this crate's
    /// Cargo.toml). Editing the spec and running `cargo build` regenerates it.
    pub mod reaction_wheel = "reaction_wheel.toml"
);
use reaction_wheel::{Nominal, Params, ND, NU, NX};

/// Sampling time \[s\]: the body's small-swing period is about 0.6 s.
const TS: f64 = 0.02;
/// Motor torque limit \[N m\].
const TAU_MAX: f64 = 0.2;
/// Wheel speed limit \[rad/s\] (soft).
const WHEEL_SPEED_MAX: f64 = 300.0;
/// Simulated time \[s\].
const DURATION: f64 = 4.0;
/// Start: this far from upright \[rad\], at rest.
const START_OFFSET: f64 = 0.35;
/// Success: |theta - pi| below this \[rad\] ...
const TOLERANCE: f64 = 0.05;
/// ... at every sample of the last `HOLD` seconds.
const HOLD: f64 = 1.0;
/// Plant integration: RK4 steps per sample (1 ms).
const PLANT_SUBSTEPS: usize = 20;

/// States are `[theta, theta_dot, phi, phi_dot]` (the spec's coordinates, each followed by its
/// velocity: `Nominal::STATE_NAMES`).
fn ocp() -> OcpDefinition<NX, NU> {
    // Q: the body's angle matters most; the wheel's speed a little (so that it is braked
    // once the body is up); the wheel's angle hardly (a small weight keeps the LQR terminal
    // cost well posed: the wheel angle is otherwise an undamped mode the cost does not see).
    let q = [10.0, 0.1, 1e-4, 1e-3];
    let mut state_weight = [[0.0; NX]; NX];
    for i in 0..NX {
        state_weight[i][i] = q[i];
    }
    OcpDefinition {
        ts: TS,
        substeps: 2,
        prediction_horizon: 25,
        control_horizon: ControlHorizon::Moves(25),
        state_weight,
        // R on the change of the torque per sample.
        input_rate_weight: [[1.0]],
        terminal_cost: TerminalCost::LqrPlusStage(1.0),
        reference: [PI, 0.0, 0.0, 0.0],
        input_reference: [0.0],
        input_bounds: Some(Bounds::symmetric([TAU_MAX])),
        input_rate_bounds: None,
        state_bounds: vec![StateBound {
            index: 3,
            lower: -WHEEL_SPEED_MAX,
            upper: WHEEL_SPEED_MAX,
            softening: Softening::Soft {
                linear_weight: 100.0,
                quadratic_weight: 1.0,
            },
        }],
        // No cost terms or bounds on the model's outputs (energy, ...): see OutputTerms.
        outputs: OutputTerms::default(),
        // Output bounds (none here) at the samples only.
        output_bound_points: 1,
        // The free moves are the control horizon's (no pre-stabilised predictions).
        prediction_feedback: None,
    }
}

fn settings() -> ControllerSettings {
    // The angle coordinates come from the spec's coordinate kinds.
    let angle_states = <Nominal as Model<NX, NU, ND>>::ANGLES
        .iter()
        .enumerate()
        .filter_map(|(i, &angle)| angle.then_some(i))
        .collect();
    ControllerSettings {
        angle_states,
        ..ControllerSettings::furuta()
    }
}

/// `theta - pi` wrapped into `(-pi, pi]`.
fn angle_error(theta: f64) -> f64 {
    let e = (theta - PI).rem_euclid(2.0 * PI);
    if e > PI {
        e - 2.0 * PI
    } else {
        e
    }
}

fn main() -> ExitCode {
    let mut controller = match NmpcController::new(Nominal, ocp(), settings()) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("the OCP is not valid: {e}");
            return ExitCode::FAILURE;
        }
    };
    // The rig is not the spec: heavier wheel, more friction, body centre of mass a little off.
    let nominal = Params::default();
    let plant = Params {
        m_w: nominal.m_w * 1.05,
        l_b: nominal.l_b * 1.03,
        b_b: nominal.b_b * 2.0,
        b_w: nominal.b_w * 2.0,
        ..nominal
    };
    let names = <Nominal as Model<NX, NU, ND>>::STATE_NAMES;
    println!(
        "reaction-wheel pendulum: start {START_OFFSET} rad from upright at rest, |tau| <= {TAU_MAX} N m, Ts = {TS} s"
    );
    println!(
        "{:>5}  {:>12}  {:>12}  {:>13}  {:>9}  {:>8}",
        "t [s]", "theta-pi", names[1], "wheel [rad/s]", "tau [N m]", "solve"
    );
    let mut x = [PI - START_OFFSET, 0.0, 0.0, 0.0];
    let steps = (DURATION / TS).round() as usize;
    let hold_from = steps - (HOLD / TS).round() as usize;
    let (mut worst_hold, mut fallbacks, mut max_tau) = (0.0f64, 0usize, 0.0f64);
    for k in 0..=steps {
        // On a rig: measure x here (encoders, an estimator), then step, then apply the input.
        let report = controller.step(&x);
        let tau = report.input;
        if report.outcome != StepOutcome::Solved {
            fallbacks += 1;
        }
        let error = angle_error(x[0]);
        if k >= hold_from {
            worst_hold = worst_hold.max(error.abs());
        }
        max_tau = max_tau.max(tau[0].abs());
        if k % 10 == 0 {
            println!(
                "{:5.2}  {:+12.6}  {:+12.4}  {:+13.2}  {:+9.4}  {:>8}",
                k as f64 * TS,
                error,
                x[1],
                x[1] + x[3],
                tau[0],
                if report.outcome == StepOutcome::Solved {
                    "ok"
                } else {
                    "fallback"
                }
            );
        }
        x = rk4(&plant, &x, &tau, &[0.0], TS, PLANT_SUBSTEPS);
        if !x.iter().all(|v| v.is_finite()) {
            eprintln!("the simulation diverged at t = {:.2} s", k as f64 * TS);
            return ExitCode::FAILURE;
        }
    }
    let final_error = angle_error(x[0]);
    println!("fallback steps: {fallbacks}, max |tau|: {max_tau:.4} N m");
    println!("final |theta - pi|: {:.3e} rad", final_error.abs());
    println!("worst |theta - pi| over the last {HOLD} s: {worst_hold:.3e} rad");
    println!("tolerance: {TOLERANCE} rad");
    if worst_hold < TOLERANCE && final_error.abs() < TOLERANCE {
        println!("stabilised");
        ExitCode::SUCCESS
    } else {
        println!("NOT stabilised");
        ExitCode::FAILURE
    }
}
