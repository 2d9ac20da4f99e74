//! The condensed box-constrained QP (states eliminated, active-set method) against the sparse
//! QP solved by Clarabel, an independent solver: at random linearisation points (infeasible
//! iterates, active input bounds, several horizons and move blocking) both give the same step,
//! the same KKT residual (which uses the multipliers), and the same RTI plan.

mod common;

use common::{model, Rng};
use runtime::{OcpDefinition, SqpSettings, SqpSolver};

fn solver(
    def: &OcpDefinition<4, 1>,
    condensed: bool,
) -> SqpSolver<common::ControllerModel, 4, 1, 1> {
    let mut settings = SqpSettings::default();
    settings.qp.condensed_box = condensed;
    // The reference is the sparse QP solved by Clarabel (the form this test was written for).
    settings.qp.form = runtime::QpForm::Sparse;
    SqpSolver::new(model(), def.clone(), settings).unwrap()
}

#[test]
fn condensed_box_qp_equals_sparse_clarabel_qp() {
    let mut rng = Rng(0x5EED);
    let mut active_seen = 0;
    for case in 0..24 {
        let hp = [10, 10, 15, 6][case % 4];
        let hc = if case % 3 == 0 { 2 } else { hp };
        let def = OcpDefinition {
            prediction_horizon: hp,
            control_horizon: hc.into(),
            input_bounds: Some(runtime::Bounds::symmetric([[0.35, 0.1, 0.05][case % 3]])),
            ..OcpDefinition::furuta_default()
        };
        let x0 = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-3.0, 3.0),
            rng.uniform(-3.2, 3.2),
            rng.uniform(-5.0, 5.0),
        ];
        let x_hat: [f64; 4] = core::array::from_fn(|k| x0[k] + rng.uniform(-0.1, 0.1));
        let u0 = rng.uniform(-0.05, 0.05);
        let u_prev = rng.uniform(-0.05, 0.05);
        let (mut a, mut b) = (solver(&def, true), solver(&def, false));
        let mut states = Vec::new();
        let mut x = x0;
        for _ in 0..=hp {
            states.push(x);
            // A perturbed trajectory: continuity defects are nonzero.
            x = core::array::from_fn(|k| x[k] + rng.uniform(-0.2, 0.2));
        }
        let moves: Vec<f64> = (0..hc).map(|_| u0 + rng.uniform(-0.3, 0.3)).collect();
        for s in [&mut a, &mut b] {
            s.set_previous_input(&[u_prev]);
            s.set_iterate(&states, |j| [moves[j]]);
        }
        let (ra, rb) = (a.feedback(&x_hat), b.feedback(&x_hat));
        assert!(
            ra.status.is_usable() && rb.status.is_usable(),
            "{ra:?} {rb:?}"
        );
        let bound = def.input_bounds.unwrap().upper[0];
        active_seen += a
            .moves()
            .iter()
            .filter(|v| (v[0].abs() - bound).abs() < 1e-9)
            .count();
        for (va, vb) in a.moves().iter().zip(b.moves()) {
            assert!(
                (va[0] - vb[0]).abs() < 1e-6,
                "case {case}: moves {va:?} vs {vb:?}"
            );
        }
        for (xa, xb) in a.states().iter().zip(b.states()) {
            for k in 0..4 {
                assert!(
                    (xa[k] - xb[k]).abs() < 1e-5 * (1.0 + xb[k].abs()),
                    "case {case}: states {xa:?} vs {xb:?}"
                );
            }
        }
        let scale = 1.0 + rb.kkt_residual.abs();
        assert!(
            (ra.kkt_residual - rb.kkt_residual).abs() < 1e-4 * scale,
            "case {case}: KKT {} vs {}",
            ra.kkt_residual,
            rb.kkt_residual
        );
    }
    assert!(
        active_seen > 10,
        "too few active bounds exercised: {active_seen}"
    );
}

#[test]
fn condensed_sqp_converges_to_the_sparse_solution() {
    let def = OcpDefinition::furuta_default();
    let x0 = [0.1, 0.2, core::f64::consts::PI - 0.15, 0.3];
    let (mut a, mut b) = (solver(&def, true), solver(&def, false));
    for s in [&mut a, &mut b] {
        s.initialise(&x0, &[0.0]);
    }
    let (ra, rb) = (a.solve(&x0), b.solve(&x0));
    assert!(
        ra.kkt_residual < 1e-7 && rb.kkt_residual < 1e-7,
        "{ra:?} {rb:?}"
    );
    for (va, vb) in a.moves().iter().zip(b.moves()) {
        assert!((va[0] - vb[0]).abs() < 1e-6, "{va:?} vs {vb:?}");
    }
}

/// General inequalities (rate bounds and a hard state bound, condensed into dense rows and
/// solved by the dual active-set method) against Clarabel on the sparse QP: the same step and
/// KKT residual when feasible, and both infeasible otherwise.
#[test]
fn condensed_general_qp_equals_sparse_clarabel_qp() {
    let mut rng = Rng(0xB0B);
    let (mut feasible, mut infeasible, mut state_active) = (0, 0, 0);
    for case in 0..40 {
        let hp = [10, 8, 12][case % 3];
        let hc = if case % 4 == 0 { 2 } else { hp };
        let limit = [6.0, 3.0, 1.5][case % 3];
        let def = OcpDefinition {
            prediction_horizon: hp,
            control_horizon: hc.into(),
            input_rate_bounds: (case % 2 == 0).then(|| runtime::Bounds::symmetric([0.05])),
            state_bounds: vec![runtime::StateBound {
                index: 3,
                lower: -limit,
                upper: limit,
                softening: runtime::Softening::Hard,
            }],
            ..OcpDefinition::furuta_default()
        };
        let x0 = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-2.0, 2.0),
            rng.uniform(-3.2, 3.2),
            rng.uniform(-2.0, 2.0),
        ];
        let (mut a, mut b) = (solver(&def, true), solver(&def, false));
        let u0 = rng.uniform(-0.1, 0.1);
        for s in [&mut a, &mut b] {
            s.set_previous_input(&[u0]);
            s.initialise(&x0, &[u0]);
        }
        let (ra, rb) = (a.feedback(&x0), b.feedback(&x0));
        if !rb.status.is_usable() {
            assert_eq!(ra.status, rb.status, "case {case}");
            infeasible += 1;
            continue;
        }
        assert!(ra.status.is_usable(), "case {case}: {ra:?} vs {rb:?}");
        feasible += 1;
        for (va, vb) in a.moves().iter().zip(b.moves()) {
            assert!(
                (va[0] - vb[0]).abs() < 1e-6,
                "case {case}: {va:?} vs {vb:?}"
            );
        }
        state_active += a
            .states()
            .iter()
            .filter(|x| (x[3].abs() - limit).abs() < 1e-6)
            .count();
        for (xa, xb) in a.states().iter().zip(b.states()) {
            for k in 0..4 {
                assert!(
                    (xa[k] - xb[k]).abs() < 1e-5 * (1.0 + xb[k].abs()),
                    "case {case}"
                );
            }
        }
        let scale = 1.0 + rb.kkt_residual.abs();
        assert!(
            (ra.kkt_residual - rb.kkt_residual).abs() < 1e-4 * scale,
            "case {case}: KKT {} vs {}",
            ra.kkt_residual,
            rb.kkt_residual
        );
    }
    eprintln!("feasible {feasible}, infeasible {infeasible}, active state bounds {state_active}");
    assert!(
        feasible >= 12 && infeasible >= 1 && state_active > 5,
        "{feasible} {infeasible} {state_active}"
    );
}

/// Soft state bounds (slacks with the exact L1 penalty) on the active-set path: the dual method
/// handles the slacks as condensed variables. Against Clarabel on the sparse QP: the same step
/// (states, moves, slacks), the same multipliers of every row and the same KKT residual, with
/// the soft bound active at some stages (positive slacks) and input and rate bounds beside it.
#[test]
fn soft_bounds_on_the_active_set_path_equal_sparse_clarabel() {
    let mut rng = Rng(0x50F7);
    let (mut compared, mut slack_active, mut multipliers_compared) = (0, 0, 0);
    for case in 0..30 {
        let hp = [10, 8, 12][case % 3];
        let hc = if case % 4 == 0 { 3 } else { hp };
        let limit = [4.0, 2.0, 1.0][case % 3];
        let def = OcpDefinition {
            prediction_horizon: hp,
            control_horizon: hc.into(),
            input_rate_bounds: (case % 2 == 0).then(|| runtime::Bounds::symmetric([0.08])),
            state_bounds: vec![runtime::StateBound {
                index: 3,
                lower: -limit,
                upper: limit,
                softening: runtime::Softening::Soft {
                    linear_weight: [1.0e3, 20.0, 1.0][case % 3],
                    quadratic_weight: [1.0, 0.5, 10.0][case % 3],
                },
            }],
            ..OcpDefinition::furuta_default()
        };
        let x0 = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-2.0, 2.0),
            rng.uniform(-3.2, 3.2),
            rng.uniform(-4.0, 4.0),
        ];
        let x_hat: [f64; 4] = core::array::from_fn(|k| x0[k] + rng.uniform(-0.05, 0.05));
        // The reference at a tighter tolerance than the default 1e-9: with penalty weights up
        // to 1e3 the default leaves moves about 1e-5 off.
        let mut b = {
            let mut settings = SqpSettings::default();
            settings.qp.condensed_box = false;
            settings.qp.form = runtime::QpForm::Sparse;
            settings.qp.tolerance = 1e-12;
            SqpSolver::new(model(), def.clone(), settings).unwrap()
        };
        let mut a = solver(&def, true);
        let u0 = rng.uniform(-0.1, 0.1);
        for s in [&mut a, &mut b] {
            s.set_previous_input(&[u0]);
            s.initialise(&x0, &[u0]);
        }
        let (ra, rb) = (a.feedback(&x_hat), b.feedback(&x_hat));
        assert!(
            ra.status.is_usable() && rb.status.is_usable(),
            "case {case}: soft bounds keep the QP feasible: {ra:?} {rb:?}"
        );
        assert_eq!(
            a.qp_backend(),
            runtime::qp::QpBackend::ActiveSet,
            "case {case}"
        );
        assert_eq!(b.qp_backend(), runtime::qp::QpBackend::ClarabelSparse);
        compared += 1;
        for (va, vb) in a.moves().iter().zip(b.moves()) {
            assert!(
                (va[0] - vb[0]).abs() < 1e-6,
                "case {case}: {va:?} vs {vb:?}"
            );
        }
        for (xa, xb) in a.states().iter().zip(b.states()) {
            for k in 0..4 {
                assert!(
                    (xa[k] - xb[k]).abs() < 1e-5 * (1.0 + xb[k].abs()),
                    "case {case}: states {xa:?} vs {xb:?}"
                );
            }
        }
        for (sa, sb) in a.slacks().iter().zip(b.slacks()) {
            assert!(
                (sa - sb).abs() < 1e-6 * (1.0 + sb.abs()),
                "case {case}: slacks {sa} vs {sb}"
            );
        }
        slack_active += a.slacks().iter().filter(|&&s| s > 1e-6).count();
        // The multipliers: the QP after the step is a new one, so compare those of a second
        // linearisation and QP at the same iterate for both (prepare + solve_qp).
        a.prepare();
        b.prepare();
        let (sa, sb) = (a.solve_qp(&x_hat), b.solve_qp(&x_hat));
        assert!(sa.is_usable() && sb.is_usable(), "case {case}");
        let (za, zb) = (a.qp_multipliers().to_vec(), b.qp_multipliers().to_vec());
        assert_eq!(za.len(), zb.len());
        let scale = 1.0 + zb.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (r, (p, q)) in za.iter().zip(&zb).enumerate() {
            assert!(
                (p - q).abs() < 1e-5 * scale,
                "case {case}: multiplier {r}: {p} vs {q} (scale {scale})"
            );
        }
        multipliers_compared += 1;
        let scale = 1.0 + rb.kkt_residual.abs();
        assert!(
            (ra.kkt_residual - rb.kkt_residual).abs() < 1e-4 * scale,
            "case {case}: KKT {} vs {}",
            ra.kkt_residual,
            rb.kkt_residual
        );
    }
    eprintln!("{compared} compared, {slack_active} positive slacks, {multipliers_compared} multiplier sets");
    assert!(
        compared == 30 && slack_active > 20,
        "{compared} {slack_active}"
    );
}

/// The warm-started primal method along RTI closed loops (moves sit exactly on their bounds
/// after each full step and shift, so the warm start is exercised at almost every sample),
/// long horizons included: at every sample the active-set QP and Clarabel's sparse QP solve the
/// same QP (same iterate, same measurement) and give the same moves.
#[test]
fn warm_started_active_set_along_rti_closed_loops_equals_sparse_clarabel() {
    let (mut warm_bounds, mut compared) = (0, 0);
    for (hp, ts) in [(10usize, 0.05), (20, 0.025)] {
        let def = OcpDefinition {
            prediction_horizon: hp,
            control_horizon: hp.into(),
            ts,
            ..OcpDefinition::furuta_default()
        };
        let (mut a, mut b) = (solver(&def, true), {
            let mut settings = SqpSettings::default();
            settings.qp.condensed_box = false;
            settings.qp.form = runtime::QpForm::Sparse;
            SqpSolver::new(model(), def.clone(), settings).unwrap()
        });
        let mut x = [0.0; 4];
        a.initialise(&x, &[0.0]);
        let mut u_prev = 0.0;
        for k in 0..(2.5 / ts) as usize {
            // Both start from a's shifted plan.
            let (states, moves) = (a.states().to_vec(), a.moves().to_vec());
            b.set_previous_input(&[u_prev]);
            b.set_iterate(&states, |j| moves[j]);
            a.set_previous_input(&[u_prev]);
            let bound = 0.35;
            warm_bounds += moves
                .iter()
                .filter(|m| (m[0].abs() - bound).abs() < 1e-12)
                .count();
            let (ra, rb) = (a.feedback(&x), b.feedback(&x));
            assert!(
                ra.status.is_usable() && rb.status.is_usable(),
                "{k}: {ra:?} {rb:?}"
            );
            compared += 1;
            assert_eq!(a.qp_backend(), runtime::qp::QpBackend::ActiveSet);
            // The applied move to 1e-7, the rest of the plan (the tail of a 20-move plan is
            // the least determined, Clarabel's 1e-9 gap leaves it about 1e-6 off) to 1e-5.
            for (j, (va, vb)) in a.moves().iter().zip(b.moves()).enumerate() {
                assert!(
                    (va[0] - vb[0]).abs() < if j == 0 { 1e-7 } else { 1e-5 },
                    "Hp {hp}, sample {k}: {:?} vs {:?}",
                    a.moves(),
                    b.moves()
                );
            }
            let u = a.moves()[0];
            u_prev = u[0];
            x = runtime::rk4(&model(), &x, &u, &[0.0], ts, 20);
            a.shift();
        }
    }
    eprintln!("{compared} samples compared, {warm_bounds} moves on a bound before the solve");
    assert!(
        warm_bounds >= 10,
        "warm start exercised only {warm_bounds} times"
    );
}
