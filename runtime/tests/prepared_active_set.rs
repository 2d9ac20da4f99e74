//! The condensed active-set methods take what depends on `H` and `A_in S` alone (their
//! finiteness and definiteness checks, the rows' spans, the variables `H` decouples, the
//! reduced QP of a soft bound's slacks at zero with its factorisation) in the RTI preparation,
//! so that the feedback starts from it. The reference is the same solver with that preparation
//! dropped before every feedback, which then computes all of it after the measurement as
//! before: along RTI closed loops through every path of the methods (the box method; the dual
//! method on hard rows; on soft bounds with the slacks fixed, freed, and on the whole QP) both
//! give the same moves, states, slacks, multipliers, KKT residual and cost bit for bit, and the
//! prepared solver does use its preparation (so the comparison is not of one path with
//! itself).

mod common;

use common::cartpole_ocp;
use generated::cartpole::Nominal as Cartpole;
use generated::furuta_simplified::Nominal as Furuta;
use generated::Model;
use runtime::qp::QpBackend;
use runtime::{Bounds, OcpDefinition, Softening, SqpSettings, SqpSolver, StateBound};

/// Per loop: samples, samples whose QP used the preparation's checks and spans, samples whose
/// QP used its factorisation of the reduced QP.
fn compare<M: Model<4, 1, 1> + Copy>(
    model: M,
    def: &OcpDefinition<4, 1>,
    x0: [f64; 4],
    seconds: f64,
) -> (usize, usize, usize) {
    // The condensed active set at every horizon (the Riccati methods come first from
    // `riccati_min_horizon` on otherwise).
    let mut settings = SqpSettings::default();
    settings.qp.riccati_all_rows = false;
    compare_solvers(model, def, x0, seconds, || {
        SqpSolver::new(model, def.clone(), settings).unwrap()
    })
}

/// [`compare`] for solvers made by `make` (a model with outputs).
fn compare_solvers<M: Model<4, 1, 1> + Copy>(
    model: M,
    def: &OcpDefinition<4, 1>,
    x0: [f64; 4],
    seconds: f64,
    make: impl Fn() -> SqpSolver<M, 4, 1, 1>,
) -> (usize, usize, usize) {
    let mut a = make();
    let mut b = make();
    let mut x = x0;
    for s in [&mut a, &mut b] {
        s.initialise(&x, &[0.0]);
        let first = s.solve(&x);
        assert!(first.status.is_usable(), "{first:?}");
        s.shift();
    }
    let mut u = a.moves()[0][0];
    x = runtime::rk4(&model, &x, &[u], &[0.0], def.ts, 20);
    let (mut samples, mut spans, mut factor) = (0, 0, 0);
    for k in 1..(seconds / def.ts) as usize {
        a.set_previous_input(&[u]);
        b.set_previous_input(&[u]);
        a.prepare();
        b.prepare();
        b.forget_qp_preparation();
        let (ra, rb) = (a.feedback(&x), b.feedback(&x));
        let at = format!("{} Hp {} sample {k}", M::NAME, def.prediction_horizon);
        assert!(ra.status.is_usable(), "{at}: {ra:?}");
        assert_eq!(a.qp_backend(), QpBackend::ActiveSet, "{at}");
        assert_eq!(b.qp_backend(), QpBackend::ActiveSet, "{at}");
        assert_eq!(b.qp_used_preparation(), (false, false), "{at}");
        let used = a.qp_used_preparation();
        spans += used.0 as usize;
        factor += used.1 as usize;
        let bits = |v: &[f64]| v.iter().map(|t| t.to_bits()).collect::<Vec<_>>();
        let flat = |s: &SqpSolver<M, 4, 1, 1>| {
            let mut v: Vec<f64> = s.states().iter().flatten().copied().collect();
            v.extend(s.moves().iter().flatten());
            v.extend(s.slacks());
            v
        };
        assert_eq!(bits(&flat(&a)), bits(&flat(&b)), "{at}: iterate");
        assert_eq!(
            bits(a.qp_multipliers()),
            bits(b.qp_multipliers()),
            "{at}: multipliers"
        );
        assert_eq!(ra.kkt_residual.to_bits(), rb.kkt_residual.to_bits(), "{at}");
        assert_eq!(ra.cost.to_bits(), rb.cost.to_bits(), "{at}");
        assert_eq!(ra.qp_iterations, rb.qp_iterations, "{at}");
        samples += 1;
        u = a.moves()[0][0];
        x = runtime::rk4(&model, &x, &[u], &[0.0], def.ts, 20);
        a.shift();
        b.shift();
    }
    (samples, spans, factor)
}

#[test]
fn soft_bounds_give_the_same_plans_with_the_reduced_qp_prepared() {
    // The scenario (Hp = 40, the plan on the 0.45 m bound in the swing-up), and Hp = 10 with
    // a track of 0.2 m, where slacks come out positive (fixed slacks freed again).
    for (hp, track) in [(40, 0.45), (10, 0.2)] {
        let (samples, spans, factor) = compare(
            Cartpole,
            &cartpole_ocp(hp, track, (1e3, 1.0)),
            [0.0; 4],
            4.0,
        );
        assert_eq!(spans, samples, "Hp {hp}: every QP prepared");
        assert!(
            factor * 10 >= samples * 9,
            "Hp {hp}: the prepared reduced QP used in {factor} of {samples} samples"
        );
    }
}

#[test]
fn hard_rows_and_input_bounds_give_the_same_plans_prepared() {
    // The Furuta swing-up: input bounds only (the box method), then with a hard
    // |theta1_dot| <= 10 rad/s bound and an input-rate bound (the dual method on the whole
    // QP: no slacks to fix).
    let plain = OcpDefinition::furuta_default();
    let rows = OcpDefinition {
        input_rate_bounds: Some(Bounds::symmetric([0.2])),
        state_bounds: vec![StateBound {
            lower: -10.0,
            upper: 10.0,
            softening: Softening::Hard,
            ..OcpDefinition::theta1_rate_bound_soft()
        }],
        ..OcpDefinition::furuta_default()
    };
    for def in [plain, rows] {
        let (samples, spans, factor) = compare(Furuta, &def, [0.0; 4], 3.0);
        assert_eq!(spans, samples);
        assert_eq!(factor, 0, "no reduced QP without slacks");
    }
}

#[test]
fn a_soft_output_bound_from_rest_gives_the_same_plans_prepared() {
    // A soft bound on the motor's power tau1 theta0_dot at 25 points per interval, from
    // rest: there the power's rows have only their slack's entry (tau1 = theta0_dot = 0), so
    // the reduced QP has rows on fixed variables alone (a copy of 182e394 indexed past them).
    let k =
        <Furuta as generated::Outputs<4, 1, { generated::furuta_simplified::NY }>>::output_index(
            "motor_power",
        )
        .unwrap();
    let mut def = OcpDefinition {
        output_bound_points: 25,
        ..OcpDefinition::furuta_default()
    };
    def.outputs.bounds.push(runtime::OutputBound {
        output: k,
        lower: -1.2,
        upper: 1.2,
        softening: Softening::Soft {
            linear_weight: 1.0e3,
            quadratic_weight: 1.0,
        },
    });
    // The condensed active set at every horizon (the Riccati methods come first from
    // `riccati_min_horizon` on otherwise).
    let mut settings = SqpSettings::default();
    settings.qp.riccati_all_rows = false;
    let (samples, spans, factor) = compare_solvers(Furuta, &def, [0.0; 4], 2.0, || {
        SqpSolver::with_outputs(
            Furuta,
            def.clone(),
            settings,
            runtime::OutputEval::new(&Furuta),
        )
        .unwrap()
    });
    assert_eq!(spans, samples);
    assert!(factor > 0, "the prepared reduced QP never used");
}
