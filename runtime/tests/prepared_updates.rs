//! A reference or disturbance change between the RTI preparation and the feedback keeps the
//! prepared QP (no second linearisation). The reference's update is checked against a solver
//! prepared afresh at the new reference (equal to rounding: the cost is quadratic in it). The
//! disturbance's (the defects moved by `Bd delta`, `A` and `B` kept) against SQP to
//! convergence at the new disturbance: its step is no further from that than the step of a QP
//! linearised again, and far nearer than ignoring the change.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{model, ControllerModel};
use runtime::{OcpDefinition, SqpSettings, SqpSolver};

const X0: [f64; 4] = [0.1, 0.2, core::f64::consts::PI - 0.15, 0.3];
const X_HAT: [f64; 4] = [0.105, 0.19, core::f64::consts::PI - 0.145, 0.33];

fn solver(ocp: OcpDefinition<4, 1>) -> SqpSolver<ControllerModel, 4, 1, 1> {
    let mut s = SqpSolver::new(model(), ocp, SqpSettings::default()).unwrap();
    s.set_previous_input(&[0.02]);
    s
}

/// The iterate after one feedback: the moves, then the states, flat.
fn plan(s: &SqpSolver<ControllerModel, 4, 1, 1>) -> Vec<f64> {
    let mut v: Vec<f64> = s.moves().iter().flatten().copied().collect();
    v.extend(s.states().iter().flatten());
    v
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Prepared at `before` then moved to `after` by `change` (and left prepared), against a
/// solver given `after` then prepared at the same iterate: the plans after one feedback from
/// `x_hat`. The iterate: the rollout from `X0`, or (`converged`) the SQP's converged plan for
/// `X0` at `before`.
fn moved_and_fresh(
    ocp: &OcpDefinition<4, 1>,
    (x_hat, converged): (&[f64; 4], bool),
    set: impl Fn(&mut SqpSolver<ControllerModel, 4, 1, 1>, bool),
) -> (Vec<f64>, Vec<f64>, bool) {
    let start = |s: &mut SqpSolver<ControllerModel, 4, 1, 1>| {
        set(s, false);
        s.initialise(&X0, &[0.05]);
        if converged {
            assert!(s.solve(&X0).status.is_usable());
        }
    };
    let mut moved = solver(ocp.clone());
    start(&mut moved);
    moved.prepare();
    set(&mut moved, true);
    let kept = moved.is_prepared();
    assert!(moved.feedback(x_hat).status.is_usable());
    // The same iterate (the rollout reads the disturbance), linearised at the new value.
    let mut fresh = solver(ocp.clone());
    start(&mut fresh);
    set(&mut fresh, true);
    fresh.prepare();
    assert!(fresh.feedback(x_hat).status.is_usable());
    (plan(&moved), plan(&fresh), kept)
}

#[test]
fn a_reference_change_after_the_preparation_gives_the_freshly_prepared_step() {
    let base = OcpDefinition::furuta_default();
    let mut bounded = base.clone();
    bounded.input_bounds = Some(runtime::Bounds::symmetric([0.05]));
    let mut no_terminal = base.clone();
    no_terminal.terminal_cost = runtime::TerminalCost::None;
    for (name, ocp) in [
        ("default (LQR terminal)", base),
        ("active input bound", bounded),
        ("no terminal cost", no_terminal),
    ] {
        let r0 = ocp.reference;
        let hp = ocp.prediction_horizon;
        // A constant new reference, then one moving along the horizon.
        let constant = |s: &mut SqpSolver<ControllerModel, 4, 1, 1>, after: bool| {
            let mut r = r0;
            if after {
                r[0] += 0.3;
                r[2] -= 0.05;
            }
            s.set_reference(&[r]).unwrap();
        };
        let moving = |s: &mut SqpSolver<ControllerModel, 4, 1, 1>, after: bool| {
            let traj: Vec<[f64; 4]> = (0..=hp)
                .map(|i| {
                    let mut r = r0;
                    if after {
                        r[0] += 0.02 * i as f64;
                        r[1] = 0.4;
                    }
                    r
                })
                .collect();
            s.set_reference(&traj).unwrap();
        };
        let branch = |s: &mut SqpSolver<ControllerModel, 4, 1, 1>, after: bool| {
            if after {
                s.shift_reference_component(0, 2.0 * core::f64::consts::PI);
            }
        };
        for (what, (moved, fresh, kept)) in [
            ("constant", moved_and_fresh(&ocp, (&X_HAT, false), constant)),
            ("trajectory", moved_and_fresh(&ocp, (&X_HAT, false), moving)),
            (
                "branch shift",
                moved_and_fresh(&ocp, (&X_HAT, false), branch),
            ),
        ] {
            assert!(kept, "{name}, {what}: the QP was not kept prepared");
            let d = max_diff(&moved, &fresh);
            assert!(
                d < 1e-10,
                "{name}, {what}: moved and fresh plans differ by {d:e}"
            );
            // The change did something: the plan differs from the one at the old reference.
            let (unchanged, _, _) =
                moved_and_fresh(&ocp, (&X_HAT, false), |s, _| constant(s, false));
            assert!(
                max_diff(&moved, &unchanged) > 1e-3,
                "{name}, {what}: no effect"
            );
        }
    }
}

#[test]
fn a_disturbance_change_after_the_preparation_is_taken_to_first_order() {
    for (name, ocp) in [
        ("default", OcpDefinition::furuta_default()),
        ("4 substeps, |u| <= 0.08", {
            let mut o = OcpDefinition::furuta_default();
            o.substeps = 4;
            o.input_bounds = Some(runtime::Bounds::symmetric([0.08]));
            o
        }),
    ] {
        let d0 = 0.004;
        for x_hat in [X0, X_HAT] {
            for delta in [4e-4, 1e-4, -2e-4] {
                let to = |s: &mut SqpSolver<ControllerModel, 4, 1, 1>, after: bool| {
                    s.set_disturbance(&[if after { d0 + delta } else { d0 }]);
                };
                // The plan of the moved QP, of one prepared afresh at d0 + delta, and of one
                // left at d0, each after one feedback from the plan converged at d0.
                let (moved, fresh, kept) = moved_and_fresh(&ocp, (&x_hat, true), to);
                assert!(kept, "{name}, delta {delta}: the QP was not kept prepared");
                let (ignored, _, _) = moved_and_fresh(&ocp, (&x_hat, true), |s, _| to(s, false));
                // The reference: SQP to convergence at d0 + delta.
                let mut t = solver(ocp.clone());
                to(&mut t, false);
                t.initialise(&X0, &[0.05]);
                assert!(t.solve(&X0).status.is_usable());
                to(&mut t, true);
                assert_eq!(t.solve(&x_hat).status, runtime::SqpStatus::Converged);
                let truth = plan(&t);
                // One Gauss-Newton step from the old plan errs by O(delta) whichever way the
                // QP is made; the moved QP (A and B at d0, the defects moved by Bd delta)
                // errs no more than the one linearised again, and ignoring the change errs
                // far more. First the applied input, then the whole plan.
                let err = |p: &[f64], n: usize| max_diff(&p[..n], &truth[..n]);
                for (what, n) in [("first move", 1), ("plan", moved.len())] {
                    let (m, f) = (err(&moved, n), err(&fresh, n));
                    assert!(
                        m <= 1.25 * f + 1e-12,
                        "{name}, x_hat {x_hat:?}, delta {delta}, {what}: moved {m:e}, fresh {f:e}"
                    );
                }
                let (m, i) = (err(&moved, 1), err(&ignored, 1));
                assert!(
                    m <= 0.2 * i,
                    "{name}, delta {delta}: first move {m:e}, ignored {i:e}"
                );
                let (m, i) = (err(&moved, moved.len()), err(&ignored, moved.len()));
                assert!(m < i, "{name}, delta {delta}: plan {m:e}, ignored {i:e}");
            }
        }
    }
}

#[test]
fn the_first_disturbance_and_interior_output_points_make_the_feedback_linearise_again() {
    // The first call: the preparation did not compute Bd.
    let mut s = solver(OcpDefinition::furuta_default());
    s.initialise(&X0, &[0.05]);
    s.prepare();
    s.set_disturbance(&[0.003]);
    assert!(!s.is_prepared());
    // From then on it stays prepared; the same value again changes nothing either.
    s.prepare();
    s.set_disturbance(&[0.004]);
    assert!(s.is_prepared());
    s.set_disturbance(&[0.004]);
    assert!(s.is_prepared());
    // Pre-stabilised predictions read the reference in their policy: a reference change
    // linearises again.
    let mut pf = OcpDefinition::furuta_default();
    pf.prediction_feedback = Some(runtime::PredictionFeedback {
        offsets: runtime::ControlHorizon::Moves(2),
        gain: runtime::FeedbackGain::Lqr,
        region: f64::INFINITY,
        output_costs_outside: false,
        pump: None,
    });
    let mut s = solver(pf);
    s.initialise(&X0, &[0.05]);
    s.prepare();
    let mut r = s.reference()[0];
    r[0] += 0.1;
    s.set_reference(&[r]).unwrap();
    assert!(!s.is_prepared());
}
