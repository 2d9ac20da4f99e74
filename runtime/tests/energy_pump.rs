//! The energy pump of pre-stabilised predictions (`runtime::EnergyPump`) on the Furuta
//! pendulum's design model, with the spec's `pendulum_energy` and `pump_phase` outputs:
//!
//! - its input is the Astrom-Furuta law written here from the parameters (the pendulum's energy
//!   about its pivot, `1/2 J2hat theta1_dot^2 + m2 g l2 (1 - cos theta1)`, the phase
//!   `-theta1_dot cos theta1`), and its gain (the gradient the QP's prediction uses) equals
//!   central differences of that input, at random states;
//! - on its own, in closed loop on the model (input held over 50 ms samples, as the NMPC's
//!   prediction holds it), it raises the pendulum's energy from near hanging to 95 % of the
//!   upright's without ever exceeding its limit (unforced it stays small): the sign of the
//!   phase is the one that pumps.
//! - Ill-posed pumps are refused with an error, not a panic.

use generated::furuta_simplified::{Nominal, Params};
use generated::Outputs;
use runtime::{
    rk4, ControlHorizon, EnergyPump, FeedbackGain, NmpcError, OcpDefinition, OcpError, OutputEval,
    PredictionFeedback, SqpSettings, SqpSolver,
};

const ENERGY: usize = 5;
const PHASE: usize = 6;

/// `2 m2 g l2`: the pendulum's energy upright at rest.
fn upright_energy() -> f64 {
    let p = Params::default();
    2.0 * p.m2 * p.g * p.l2
}

fn pump(gain: f64, limit: f64) -> EnergyPump {
    EnergyPump {
        energy: ENERGY,
        phase: PHASE,
        target: upright_energy(),
        gain,
        limit,
        input: 0,
    }
}

/// The pump's input and gradient at `x` from the model's outputs.
fn pumped(p: &EnergyPump, x: &[f64; 4]) -> (f64, [f64; 4]) {
    let j = Nominal.output_jacobians(x, &[0.0]);
    p.policy(
        (j.y[p.energy], &j.dydx[p.energy]),
        (j.y[p.phase], &j.dydx[p.phase]),
    )
}

/// Astrom and Furuta's law written from the parameters.
fn closed_form(p: &EnergyPump, x: &[f64; 4]) -> f64 {
    let q = Params::default();
    let j2hat = q.J2 + q.m2 * q.l2 * q.l2;
    let e = 0.5 * j2hat * x[3] * x[3] + q.m2 * q.g * q.l2 * (1.0 - x[2].cos());
    let s = -x[3] * x[2].cos();
    p.limit * (p.gain * (p.target - e) * s / p.limit).tanh()
}

struct Rng(u64);
impl Rng {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}

#[test]
fn the_outputs_are_the_ones_the_pump_names() {
    assert_eq!(Nominal::output_index("pendulum_energy"), Some(ENERGY));
    assert_eq!(Nominal::output_index("pump_phase"), Some(PHASE));
}

#[test]
fn the_pump_is_the_astrom_furuta_law_and_its_gain_its_gradient() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for (gain, limit) in [(0.5, 0.2), (3.0, 0.3), (0.05, 1.0)] {
        let p = pump(gain, limit);
        for _ in 0..200 {
            let x = [
                rng.uniform(-10.0, 10.0),
                rng.uniform(-20.0, 20.0),
                rng.uniform(-7.0, 7.0),
                rng.uniform(-20.0, 20.0),
            ];
            let (u, grad) = pumped(&p, &x);
            // The input alone (what the iterate's projection uses) is the same number.
            let y = Nominal.outputs(&x, &[0.0]);
            assert_eq!(p.input(y[ENERGY], y[PHASE]), u);
            let want = closed_form(&p, &x);
            assert!(
                (u - want).abs() <= 1e-14 * (1.0 + want.abs()),
                "u {u} vs {want} at {x:?}"
            );
            assert!(u.abs() <= limit, "|u| = {u} above the limit {limit}");
            for l in 0..4 {
                let h = 1e-6 * (1.0 + x[l].abs());
                let (mut xp, mut xm) = (x, x);
                xp[l] += h;
                xm[l] -= h;
                let fd = (closed_form(&p, &xp) - closed_form(&p, &xm)) / (2.0 * h);
                let scale = grad.iter().fold(1e-3, |m: f64, g| m.max(g.abs()));
                assert!(
                    (grad[l] - fd).abs() <= 1e-6 * scale,
                    "d u / d x[{l}] = {} vs central differences {fd} at {x:?} (gain {gain})",
                    grad[l]
                );
            }
        }
    }
}

#[test]
fn on_its_own_the_pump_raises_the_pendulum_energy_to_the_upright_one() {
    let energy = |x: &[f64; 4]| Nominal.outputs(x, &[0.0])[ENERGY];
    // From 0.05 rad off hanging, 50 ms samples of 50 RK4 steps of 1 ms: the first time the
    // pendulum's energy reaches 95 % of the upright's, and the largest |u| (None: no pump).
    let run = |p: Option<EnergyPump>| {
        let mut x = [0.0, 0.0, 0.05, 0.0];
        let (mut reached, mut peak_u) = (f64::INFINITY, 0.0f64);
        for k in 0..200 {
            let u = p.map_or(0.0, |p| pumped(&p, &x).0);
            peak_u = peak_u.max(u.abs());
            for _ in 0..50 {
                x = rk4(&Nominal, &x, &[u], &[0.0], 1e-3, 1);
            }
            if reached.is_infinite() && energy(&x) >= 0.95 * upright_energy() {
                reached = (k + 1) as f64 * 0.05;
            }
        }
        (reached, peak_u)
    };
    // Unforced, the pendulum keeps its small energy (the pin's damping takes some).
    assert_eq!(run(None).0, f64::INFINITY);
    // The classic strong pump, and the weak one the Hc = 2 scenarios predict with (it gets to
    // 70 % in about a second on its own; the NMPC's offsets do the rest).
    for (gain, limit, by) in [(3.0, 0.3, 3.0), (0.5, 0.2, 10.0)] {
        let (reached, peak_u) = run(Some(pump(gain, limit)));
        assert!(
            reached <= by,
            "gain {gain}: 95 % of the upright energy after {reached} s"
        );
        assert!(peak_u <= limit, "gain {gain}: |u| = {peak_u}");
    }
}

#[test]
fn an_ill_posed_pump_is_an_error() {
    let solver = |pump: EnergyPump, gain| {
        let ocp = OcpDefinition {
            control_horizon: ControlHorizon::Moves(10),
            prediction_feedback: Some(PredictionFeedback {
                offsets: ControlHorizon::Moves(2),
                gain,
                region: 50.0,
                output_costs_outside: false,
                pump: Some(pump),
            }),
            ..OcpDefinition::furuta_default()
        };
        SqpSolver::with_outputs(
            Nominal,
            ocp,
            SqpSettings::default(),
            OutputEval::new(&Nominal),
        )
        .err()
    };
    let good = pump(0.5, 0.2);
    assert!(solver(good, FeedbackGain::Lqr).is_none());
    for (bad, what) in [
        (EnergyPump { gain: -1.0, ..good }, "gain"),
        (EnergyPump { limit: 0.0, ..good }, "limit"),
        (
            EnergyPump {
                target: f64::NAN,
                ..good
            },
            "target",
        ),
        (EnergyPump { input: 1, ..good }, "input"),
    ] {
        let err = solver(bad, FeedbackGain::Lqr).expect(what);
        assert!(
            matches!(err, NmpcError::Ocp(OcpError::EnergyPump(m)) if m.contains(what)),
            "{what}: {err}"
        );
    }
    assert!(matches!(
        solver(good, FeedbackGain::Tvlqr),
        Some(NmpcError::Ocp(OcpError::EnergyPump(_)))
    ));
    // An output the model does not have.
    let err = solver(EnergyPump { phase: 7, ..good }, FeedbackGain::Lqr).unwrap();
    assert!(
        matches!(err, NmpcError::Ocp(OcpError::OutputIndex { index: 7, .. })),
        "{err}"
    );
}
