//! Pre-stabilised predictions (`OcpDefinition::prediction_feedback`): the input of stage `i` in
//! the QP is `ubar(i) + K(i) (x(i) - xbar(i)) + w(c(i))` with only the block offsets `w` free.
//!
//! - On a linear model the RTI step is exact, so the plan after one step must equal the dense
//!   least-squares minimiser over the two offsets, built here by hand with gains computed here
//!   (the upright LQR gain, and the time-varying Riccati gains from its cost-to-go).
//! - With one offset per stage the parameterisation is a change of variables of the `Hc = Hp`
//!   QP, so on the nonlinear model with binding input bounds the plans must equal the plain
//!   controller's, step by step.

#![allow(clippy::needless_range_loop)]

mod common;

use common::{rk4_linear_map, LinearModel};
use nalgebra::DMatrix;
use runtime::{
    Bounds, ControlHorizon, FeedbackGain, OcpDefinition, OcpError, PredictionFeedback, SqpSettings,
    SqpSolver, TerminalCost,
};

const X_ITER: [f64; 4] = [0.1, 0.2, -0.15, 0.4];
const X_HAT: [f64; 4] = [0.3, -0.5, 0.2, 1.0];
const U_PREV: f64 = 0.05;
const R: f64 = 0.01;

fn ocp(gain: FeedbackGain, offsets: ControlHorizon) -> OcpDefinition<4, 1> {
    OcpDefinition {
        reference: [0.0; 4],
        input_bounds: None,
        terminal_cost: TerminalCost::LqrPlusStage(1.0),
        prediction_feedback: Some(PredictionFeedback {
            offsets,
            gain,
            region: f64::INFINITY,
            output_costs_outside: false,
            pump: None,
        }),
        ..OcpDefinition::furuta_default()
    }
}

fn q3() -> DMatrix<f64> {
    DMatrix::from_fn(4, 4, |i, j| if i == j { OcpDefinition::Q3[i] } else { 0.0 })
}

/// The DARE `(P, K)` for `x+ = M x + N u`, `u = -K x`, by plain iteration.
fn dare(m: &DMatrix<f64>, n: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let q = q3();
    let r = DMatrix::from_element(1, 1, R);
    let mut p = q.clone();
    for _ in 0..100_000 {
        let k = (&r + n.transpose() * &p * n).try_inverse().unwrap() * n.transpose() * &p * m;
        let next = &q + m.transpose() * &p * (m - n * &k);
        if (&next - &p).amax() < 1e-13 * (1.0 + p.amax()) {
            return (next, k);
        }
        p = next;
    }
    panic!("DARE did not converge");
}

/// The gains `u = -K(i) x` per stage `0..hp`.
fn gains(gain: FeedbackGain, hp: usize) -> Vec<DMatrix<f64>> {
    let (m, n) = rk4_linear_map(&LinearModel::upright(), 0.05, 2);
    let (p_ref, k_ref) = dare(&m, &n);
    match gain {
        FeedbackGain::Lqr => vec![k_ref; hp],
        FeedbackGain::Tvlqr => {
            let r = DMatrix::from_element(1, 1, R);
            let mut p = p_ref;
            let mut out = vec![DMatrix::zeros(1, 4); hp];
            for i in (0..hp).rev() {
                let k =
                    (&r + n.transpose() * &p * &n).try_inverse().unwrap() * n.transpose() * &p * &m;
                let acl = &m - &n * &k;
                p = q3() + acl.transpose() * &p * &acl + k.transpose() * &r * &k;
                out[i] = k;
            }
            out
        }
    }
}

/// The plan (inputs of stages `0..hp`) minimising the cost over the offsets, by hand, from the
/// measurement `X_HAT`. With the upright LQR gain the input is the policy
/// `u(i) = -K x(i) + w(c(i))` (the reference is 0); with the time-varying gains it is
/// `ubar(i) - K(i) (x(i) - xbar(i)) + w(c(i))` about the iterate, the rollout of `X_ITER` with
/// zero input.
fn dense_plan(gain: FeedbackGain, stage_offset: &[usize], terminal: &[f64]) -> Vec<f64> {
    let hp = stage_offset.len();
    let nw = stage_offset[hp - 1] + 1;
    let (m, n) = rk4_linear_map(&LinearModel::upright(), 0.05, 2);
    let k = gains(gain, hp);
    // The state the feedback is about: the reference (0) or the iterate.
    let about_iterate = gain == FeedbackGain::Tvlqr;
    // Affine maps in w: x(i) = xa + xg w, u(i) = ua + ug w (deviation dx = x - xbar evolves
    // by the closed loop; xbar itself by the open loop with zero input).
    let mut xbar = DMatrix::from_column_slice(4, 1, &X_ITER);
    let mut dxa = DMatrix::from_column_slice(4, 1, &X_HAT) - &xbar;
    let mut dxg = DMatrix::<f64>::zeros(4, nw);
    let q = q3();
    let mut h = DMatrix::<f64>::zeros(nw, nw);
    let mut g = DMatrix::<f64>::zeros(nw, 1);
    let (mut ua_prev, mut ug_prev) = (DMatrix::from_element(1, 1, U_PREV), DMatrix::zeros(1, nw));
    let mut u_maps = Vec::new();
    for i in 0..hp {
        let mut e = DMatrix::<f64>::zeros(1, nw);
        e[(0, stage_offset[i])] = 1.0;
        let ua = if about_iterate {
            -&k[i] * &dxa
        } else {
            -&k[i] * (&xbar + &dxa)
        };
        let ug = -&k[i] * &dxg + &e;
        // R on the change from the previous input.
        let (da, dg) = (&ua - &ua_prev, &ug - &ug_prev);
        h += dg.transpose() * &dg * R;
        g += dg.transpose() * &da * R;
        u_maps.push((ua.clone(), ug.clone()));
        dxa = &m * &dxa + &n * &ua;
        dxg = &m * &dxg + &n * &ug;
        xbar = &m * &xbar;
        let (xa, xg) = (&xbar + &dxa, dxg.clone());
        if i + 1 == hp {
            let t = DMatrix::from_row_slice(5, 5, terminal);
            let mut za = DMatrix::<f64>::zeros(5, 1);
            za.view_mut((0, 0), (4, 1)).copy_from(&xa);
            za[(4, 0)] = ua[(0, 0)];
            let mut zg = DMatrix::<f64>::zeros(5, nw);
            zg.view_mut((0, 0), (4, nw)).copy_from(&xg);
            zg.view_mut((4, 0), (1, nw)).copy_from(&ug);
            h += zg.transpose() * &t * &zg;
            g += zg.transpose() * &t * &za;
        } else {
            h += xg.transpose() * &q * &xg;
            g += xg.transpose() * &q * &xa;
        }
        ua_prev = ua;
        ug_prev = ug;
    }
    let w = h.lu().solve(&(-g)).unwrap();
    u_maps
        .iter()
        .map(|(ua, ug)| (ua + ug * &w)[(0, 0)])
        .collect()
}

#[test]
fn rti_step_on_a_linear_model_is_the_dense_least_squares_plan_over_two_offsets() {
    for gain in [FeedbackGain::Lqr, FeedbackGain::Tvlqr] {
        for offsets in [
            ControlHorizon::Moves(2),
            ControlHorizon::Blocks(vec![3, 7]),
            ControlHorizon::Blocks(vec![2, 3, 5]),
        ] {
            let def = ocp(gain, offsets.clone());
            let stage_offset = OcpDefinition {
                control_horizon: offsets.clone(),
                ..def.clone()
            }
            .stage_moves();
            let mut s = SqpSolver::new(LinearModel::upright(), def, SqpSettings::default())
                .expect("valid OCP");
            s.set_previous_input(&[U_PREV]);
            s.initialise(&X_ITER, &[0.0]);
            let terminal = s.terminal_matrix().expect("LQR terminal").to_vec();
            let report = s.feedback(&X_HAT);
            assert!(
                report.status.is_usable(),
                "{gain:?} {offsets:?}: {report:?}"
            );
            let expected = dense_plan(gain, &stage_offset, &terminal);
            let got: Vec<f64> = s.moves().iter().map(|v| v[0]).collect();
            assert_eq!(got.len(), 10);
            for (i, (a, b)) in got.iter().zip(&expected).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-8 * (1.0 + b.abs()),
                    "{gain:?} {offsets:?} stage {i}: NMPC {a}, dense {b}\n{got:?}\n{expected:?}"
                );
            }
            // The offsets are the only freedom: a plan of one free move per stage differs.
            let free = dense_plan(gain, &(0..10).collect::<Vec<_>>(), &terminal);
            assert!(got.iter().zip(&free).any(|(a, b)| (a - b).abs() > 1e-4));
        }
    }
}

#[test]
fn one_offset_per_stage_is_the_plain_controller_with_binding_input_bounds() {
    let model = common::model();
    // A tight bound, so that it binds in most plans.
    let plain_def = OcpDefinition {
        input_bounds: Some(Bounds::symmetric([0.05])),
        ..OcpDefinition::furuta_default()
    };
    let fb_def = OcpDefinition {
        prediction_feedback: Some(PredictionFeedback {
            offsets: ControlHorizon::Moves(10),
            gain: FeedbackGain::Tvlqr,
            region: f64::INFINITY,
            output_costs_outside: false,
            pump: None,
        }),
        ..plain_def.clone()
    };
    let mut plain = SqpSolver::new(model, plain_def, SqpSettings::default()).unwrap();
    let mut fb = SqpSolver::new(model, fb_def, SqpSettings::default()).unwrap();
    let p = common::Simplified::default();
    let mut x = [0.0, 0.0, 2.6, 0.0];
    for s in [&mut plain, &mut fb] {
        s.set_previous_input(&[0.0]);
        s.initialise(&x, &[0.0]);
    }
    let mut saturated = 0;
    for step in 0..60 {
        let (rp, rf) = (plain.feedback(&x), fb.feedback(&x));
        assert!(
            rp.status.is_usable() && rf.status.is_usable(),
            "step {step}: {rp:?} {rf:?}"
        );
        for (i, (a, b)) in plain.moves().iter().zip(fb.moves()).enumerate() {
            assert!(
                (a[0] - b[0]).abs() <= 1e-7,
                "step {step} stage {i}: plain {} feedback {}",
                a[0],
                b[0]
            );
        }
        let u = plain.moves()[0][0];
        saturated += usize::from(u.abs() >= 0.05 - 1e-9);
        x = common::plant_step(&p, x, u, 0.0, 0.05);
        for s in [&mut plain, &mut fb] {
            s.set_previous_input(&[u]);
            s.shift();
            s.prepare();
        }
    }
    assert!(
        saturated >= 5,
        "the input bound binds ({saturated} saturated moves)"
    );
}

#[test]
fn prediction_feedback_needs_one_input_per_stage() {
    let def = OcpDefinition {
        control_horizon: ControlHorizon::Moves(2),
        prediction_feedback: Some(PredictionFeedback {
            offsets: ControlHorizon::Moves(2),
            gain: FeedbackGain::Tvlqr,
            region: f64::INFINITY,
            output_costs_outside: false,
            pump: None,
        }),
        ..OcpDefinition::furuta_default()
    };
    assert_eq!(
        def.validate(),
        Err(OcpError::FeedbackLayout { moves: 2, hp: 10 })
    );
    let bad_blocks = OcpDefinition {
        prediction_feedback: Some(PredictionFeedback {
            offsets: ControlHorizon::Blocks(vec![4, 4]),
            gain: FeedbackGain::Lqr,
            region: f64::INFINITY,
            output_costs_outside: false,
            pump: None,
        }),
        ..OcpDefinition::furuta_default()
    };
    assert!(matches!(
        bad_blocks.validate(),
        Err(OcpError::Blocks { .. })
    ));
}
