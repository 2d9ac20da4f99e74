//! A binding output bound in closed loop (issue 10, part 2): the motor's power
//! `motor_power = tau1 * theta0_dot` bounded in the NMPC, checked at the plant's 1 ms steps
//! against the closed form computed here, on the full model as the plant.

use generated::{furuta_full, furuta_simplified, Outputs};
use runtime::{
    rk4, ControllerSettings, NmpcController, OcpDefinition, OutputBound, OutputEval, Softening,
};

/// Runs the default swing-up (Hc = Hp = 10, |u| <= 0.35) for `seconds` from hanging, with an
/// optional bound `|motor_power| <= p`; returns the peak |tau1 theta0_dot| over the plant's
/// 1 ms steps and the final pendulum error from upright.
fn run(bound: Option<(f64, Softening)>, seconds: f64) -> (f64, f64, f64) {
    run_with_points(bound, 1, seconds)
}

/// [`run`] with the bound imposed at `points` points per interval
/// ([`OcpDefinition::output_bound_points`]).
fn run_with_points(
    bound: Option<(f64, Softening)>,
    points: usize,
    seconds: f64,
) -> (f64, f64, f64) {
    let mut ocp = OcpDefinition {
        output_bound_points: points,
        ..OcpDefinition::furuta_default()
    };
    let model = furuta_simplified::Nominal;
    let k = <furuta_simplified::Nominal as Outputs<4, 1, { furuta_simplified::NY }>>::output_index(
        "motor_power",
    )
    .unwrap();
    if let Some((p, softening)) = bound {
        ocp.outputs.bounds.push(OutputBound {
            output: k,
            lower: -p,
            upper: p,
            softening,
        });
    }
    let mut c = NmpcController::with_outputs(
        model,
        ocp,
        ControllerSettings::furuta(),
        OutputEval::new(&model),
    )
    .unwrap();
    let plant = furuta_full::Nominal;
    let mut x = [0.0; 4];
    let mut peak = 0.0f64;
    let mut at_samples = 0.0f64;
    let samples = (seconds / 0.05).round() as usize;
    for _ in 0..samples {
        let r = c.step(&x);
        if !matches!(r.outcome, runtime::StepOutcome::Solved) {
            eprintln!("step outcome {:?}", r.outcome);
        }
        let u = r.input;
        at_samples = at_samples.max((u[0] * x[1]).abs());
        for _ in 0..50 {
            x = rk4(&plant, &x, &u, &[0.0], 0.001, 1);
            peak = peak.max((u[0] * x[1]).abs());
        }
    }
    let e = (x[2] - std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
    let e = e.min(2.0 * std::f64::consts::PI - e);
    (peak, at_samples, e)
}

/// The hard bound holds at every sample (stage 0 is the move sent, its power bounded with
/// the measured `theta0_dot`), binds (the free swing-up exceeds it) and the swing-up still
/// succeeds. Between samples it does not hold: the input is held for 50 ms while the arm
/// accelerates, so the power at the plant's 1 ms steps exceeds the bound (measured and
/// printed here: 2.4 to 4.6 times the bound). A bound at the 1 ms steps would need the
/// interval's end points (`u(i) theta0_dot(i+1)`), which the stage-wise output bound does not
/// constrain; this is documented in `OutputBound`.
#[test]
fn motor_power_bound_holds_at_the_samples() {
    let (free, free_at_samples, e_free) = run(None, 8.0);
    eprintln!(
        "free: peak power {free:.4} W (at samples {free_at_samples:.4}), final error {e_free:.2e}"
    );
    assert!(e_free < 1e-3);
    for frac in [0.8, 0.6, 0.4] {
        let p = frac * free_at_samples;
        let (peak, at, e) = run(Some((p, Softening::Hard)), 8.0);
        eprintln!(
            "hard bound {p:.4} W: at samples {at:.4} W, at the 1 ms steps {peak:.4} W \
             ({:.2} of the bound), final error {e:.2e}",
            peak / p
        );
        assert!(at <= p * (1.0 + 1e-6), "{at} above the bound {p}");
        assert!(e < 1e-3, "no swing-up with the bound {p}: final error {e}");
    }
}

/// With the bound imposed at 25 points per interval (every 2 ms,
/// `OcpDefinition::output_bound_points`), hard or soft, it holds at the plant's 1 ms steps
/// within 5 % where the same bound at the samples only is exceeded 2.4 times or more there, and
/// the swing-up still succeeds. The 5 %: the plant is the full model, the prediction the
/// simplified one (with 50 points, every 1 ms, the excess measured is 1.5 %, that mismatch),
/// and between the 2 ms points the power moves on.
#[test]
fn motor_power_bound_holds_at_the_plant_steps_with_interior_points() {
    let (_, free_at_samples, _) = run(None, 8.0);
    let soft = Softening::Soft {
        linear_weight: 1.0e3,
        quadratic_weight: 1.0,
    };
    for frac in [0.8, 0.6] {
        let p = frac * free_at_samples;
        let (sample_only, _, _) = run(Some((p, Softening::Hard)), 8.0);
        assert!(
            sample_only >= 2.35 * p,
            "bound {p} at the samples only: 1 ms peak {sample_only}"
        );
        for softening in [Softening::Hard, soft] {
            let (peak, at, e) = run_with_points(Some((p, softening)), 25, 8.0);
            eprintln!(
                "{softening:?} bound {p:.4} W at 25 points: 1 ms peak {peak:.4} W ({:.3} of the \
                 bound; {:.2} at the samples only), at the samples {at:.4} W, final error {e:.2e}",
                peak / p,
                sample_only / p
            );
            assert!(
                peak <= 1.05 * p,
                "{softening:?}: 1 ms peak {peak} above 1.05 x {p}"
            );
            assert!(
                e < 1e-3,
                "{softening:?}: no swing-up with the bound {p}: error {e}"
            );
        }
    }
}
