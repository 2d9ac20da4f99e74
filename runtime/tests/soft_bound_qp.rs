//! The condensed active set on QPs with soft state bounds (slacks with the exact L1 penalty)
//! along RTI closed loops of the cart-pole (generated model, its scenario's OCP), Hp = 10 and
//! 40: the dual method first on the moves with the slacks the iterate has at zero fixed at
//! zero (freeing those whose bound's multiplier comes out negative), warm-started from the rows
//! the shifted iterate is on; and at Hp = 40 the Riccati methods (the default there: the box
//! method, then the interior-point method while the track row is active). At every sample
//! the same QP (same iterate, same measurement) is solved by Clarabel on the sparse QP, an
//! independent solver, at a tight tolerance: the same moves, states and slacks, the same
//! multipliers of every row and the same KKT residual.

mod common;

use common::cartpole_ocp;
use generated::cartpole::Nominal as Cartpole;
use runtime::qp::QpBackend;
use runtime::{OcpDefinition, SqpSettings, SqpSolver};

type Solver = SqpSolver<Cartpole, 4, 1, 1>;

/// `backend`: the one solving first, `ActiveSet` (the condensed active set, at every
/// horizon), `Riccati` (the default from `riccati_min_horizon` on) or `ClarabelSparse`.
fn solver(def: &OcpDefinition<4, 1>, backend: QpBackend) -> Solver {
    let mut settings = SqpSettings::default();
    settings.qp.condensed_box = backend != QpBackend::ClarabelSparse;
    settings.qp.riccati_all_rows = backend == QpBackend::Riccati;
    if backend == QpBackend::Riccati {
        assert!(def.prediction_horizon >= settings.qp.riccati_min_horizon);
    }
    if backend == QpBackend::ClarabelSparse {
        settings.qp.form = runtime::QpForm::Sparse;
        settings.qp.tolerance = 1e-11;
    }
    SqpSolver::new(Cartpole, def.clone(), settings).unwrap()
}

/// Per configuration: samples compared, samples with a track row's multiplier positive,
/// samples with a positive slack.
fn closed_loop(
    def: &OcpDefinition<4, 1>,
    seconds: f64,
    backend: QpBackend,
) -> (usize, usize, usize) {
    let ts = def.ts;
    let hp = def.prediction_horizon;
    let n_eq = (hp + 1) * 4;
    let (mut a, mut b) = (solver(def, backend), solver(def, QpBackend::ClarabelSparse));
    let mut x = [0.0; 4];
    a.initialise(&x, &[0.0]);
    // The first plan to convergence, as the controller's warm-up makes it.
    let first = a.solve(&x);
    assert!(first.status.is_usable(), "{first:?}");
    let (mut compared, mut track_active, mut slack_positive) = (0, 0, 0);
    let mut u_prev = a.moves()[0][0];
    x = runtime::rk4(&Cartpole, &x, &[u_prev], &[0.0], ts, 20);
    a.shift();
    for k in 1..(seconds / ts) as usize {
        let (states, moves) = (a.states().to_vec(), a.moves().to_vec());
        b.set_previous_input(&[u_prev]);
        b.set_iterate(&states, |j| moves[j]);
        a.set_previous_input(&[u_prev]);
        for (sa, sb) in a.slacks().iter().zip(b.slacks()) {
            assert!(
                (sa - sb).abs() < 1e-9,
                "sample {k}: iterate slacks {sa} vs {sb}"
            );
        }
        let (ra, rb) = (a.feedback(&x), b.feedback(&x));
        assert!(
            ra.status.is_usable() && rb.status.is_usable(),
            "Hp {hp}, sample {k}: {ra:?} {rb:?}"
        );
        assert_eq!(a.qp_backend(), backend, "Hp {hp}, sample {k}");
        assert_eq!(b.qp_backend(), QpBackend::ClarabelSparse);
        for (j, (va, vb)) in a.moves().iter().zip(b.moves()).enumerate() {
            assert!(
                (va[0] - vb[0]).abs() < 1e-5,
                "Hp {hp}, sample {k}, move {j}: {} vs {}",
                va[0],
                vb[0]
            );
        }
        for (i, (xa, xb)) in a.states().iter().zip(b.states()).enumerate() {
            for c in 0..4 {
                assert!(
                    (xa[c] - xb[c]).abs() < 1e-6 * (1.0 + xb[c].abs()),
                    "Hp {hp}, sample {k}, stage {i}: {xa:?} vs {xb:?}"
                );
            }
        }
        for (sa, sb) in a.slacks().iter().zip(b.slacks()) {
            assert!(
                (sa - sb).abs() < 1e-7 * (1.0 + sb.abs()),
                "Hp {hp}, sample {k}: slacks {sa} vs {sb}"
            );
        }
        let scale = 1.0 + rb.kkt_residual.abs();
        assert!(
            (ra.kkt_residual - rb.kkt_residual).abs() < 1e-4 * scale,
            "Hp {hp}, sample {k}: KKT {} vs {}",
            ra.kkt_residual,
            rb.kkt_residual
        );
        if a.slacks().iter().any(|&s| s > 1e-6) {
            slack_positive += 1;
        }
        // The multipliers of a second QP at the same (stepped, unshifted) iterate for both:
        // its active rows are the ones the iterate is on, the warm start's whole guess.
        a.prepare();
        b.prepare();
        let (sa, sb) = (a.solve_qp(&x), b.solve_qp(&x));
        assert!(sa.is_usable() && sb.is_usable(), "Hp {hp}, sample {k}");
        assert_eq!(a.qp_backend(), backend, "Hp {hp}, sample {k}");
        let (za, zb) = (a.qp_multipliers(), b.qp_multipliers());
        assert_eq!(za.len(), zb.len());
        let scale = 1.0 + zb.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (r, (p, q)) in za.iter().zip(zb).enumerate() {
            assert!(
                (p - q).abs() < 1e-5 * scale,
                "Hp {hp}, sample {k}: multiplier {r}: {p} vs {q} (scale {scale})"
            );
        }
        // Rows per stage 1..=Hp after the 2 Hp input-bound rows: upper, lower, slack >= 0.
        let track_rows = (0..hp).flat_map(|i| {
            let r = n_eq + 2 * hp + 3 * i;
            [r, r + 1]
        });
        if track_rows.into_iter().any(|r| zb[r] > 1e-6 * scale) {
            track_active += 1;
        }
        compared += 1;
        u_prev = a.moves()[0][0];
        x = runtime::rk4(&Cartpole, &x, &[u_prev], &[0.0], ts, 20);
        a.shift();
    }
    (compared, track_active, slack_positive)
}

/// The scenario's QP at Hp = 40 (penalty 1e3: the plan rests on the track bound, slacks zero
/// at most samples) and at Hp = 10 with a tighter track, so that the bound is active there too.
#[test]
fn soft_track_bound_along_cartpole_swing_ups_equals_sparse_clarabel() {
    use QpBackend::{ActiveSet, Riccati};
    for (hp, track, penalty, seconds, backend) in [
        (40, 0.45, (1.0e3, 1.0), 3.0, ActiveSet),
        (40, 0.45, (1.0e3, 1.0), 3.0, Riccati),
        (10, 0.15, (1.0e3, 1.0), 3.0, ActiveSet),
    ] {
        let (compared, track_active, _) =
            closed_loop(&cartpole_ocp(hp, track, penalty), seconds, backend);
        eprintln!("Hp {hp} {backend:?}: {compared} samples, track bound active at {track_active}");
        assert!(
            track_active >= 5,
            "Hp {hp}: the track bound active at {track_active} of {compared} samples"
        );
    }
}

/// A small penalty (the plan pays to leave the track): positive slacks at many samples, so
/// that the method frees fixed slacks and the slacks the iterate has positive start free.
#[test]
fn positive_slacks_along_cartpole_swing_ups_equal_sparse_clarabel() {
    use QpBackend::{ActiveSet, Riccati};
    for (hp, track, backend) in [
        (40, 0.3, ActiveSet),
        (40, 0.3, Riccati),
        (10, 0.1, ActiveSet),
    ] {
        let (compared, _, slack_positive) =
            closed_loop(&cartpole_ocp(hp, track, (2.0, 5.0)), 2.5, backend);
        eprintln!("Hp {hp} {backend:?}: {compared} samples, positive slacks at {slack_positive}");
        assert!(
            slack_positive >= 5,
            "Hp {hp}: positive slacks at {slack_positive} of {compared} samples"
        );
    }
}
