//! Independent references for the integration tests: written by hand from the corrected
//! equations (ERRATA.md), never generated, so that they can disagree with the generator.
#![allow(dead_code)]

// The hand-solved reference model and the test-point generator, shared with the root
// package's integration tests (one copy of the reference).
#[path = "../../../tests/common/mod.rs"]
mod reference;
#[allow(unused_imports)]
pub use reference::{Rng, Simplified};

// ---------------------------------------------------------------------------------------------
// Test support for the runtime: the controller's model, and a plant on the hand-solved reference.

use generated::{Jacobians, Model};

/// The controller's model: the generated simplified Furuta model (exact Jacobians).
pub type ControllerModel = generated::furuta_simplified::Nominal;

/// The controller's model in the tests.
pub fn model() -> ControllerModel {
    generated::furuta_simplified::Nominal
}

/// The plant: the hand-written simplified model integrated by its own classical RK4 with a
/// 1 ms step over one 50 ms zero-order-hold interval (independent of the runtime's RK4).
pub fn plant_step(p: &Simplified, x: [f64; 4], u: f64, d: f64, ts: f64) -> [f64; 4] {
    let n = (ts / 1e-3).round().max(1.0) as usize;
    let h = ts / n as f64;
    let mut x = x;
    let add = |x: [f64; 4], c: f64, k: [f64; 4]| -> [f64; 4] {
        core::array::from_fn(|i| x[i] + c * k[i])
    };
    for _ in 0..n {
        let k1 = p.xdot(x, u, d);
        let k2 = p.xdot(add(x, 0.5 * h, k1), u, d);
        let k3 = p.xdot(add(x, 0.5 * h, k2), u, d);
        let k4 = p.xdot(add(x, h, k3), u, d);
        x = core::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    x
}

/// The distance of `theta1` from the nearest upright branch (`pi + 2 pi n`).
pub fn upright_error(theta1: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let e = (theta1 - core::f64::consts::PI).rem_euclid(two_pi);
    e.min(two_pi - e)
}

/// A linear model `xdot = A (x - x_eq) + B u + Bd d`, here the Jacobian of the hand model at the
/// upright point (so `A`, `B` come from a model the tests wrote).
#[derive(Clone, Copy, Debug)]
pub struct LinearModel {
    pub a: [[f64; 4]; 4],
    pub b: [f64; 4],
    pub bd: [f64; 4],
}

impl LinearModel {
    /// The hand model linearised at the upright point, in deviation coordinates.
    pub fn upright() -> Self {
        let j = model().jacobians(&[0.0, 0.0, core::f64::consts::PI, 0.0], &[0.0], &[0.0]);
        LinearModel {
            a: j.dfdx,
            b: core::array::from_fn(|i| j.dfdu[i][0]),
            bd: core::array::from_fn(|i| j.dfdd[i][0]),
        }
    }
}

impl Model<4, 1, 1> for LinearModel {
    const NAME: &'static str = generated::furuta_simplified::MODEL_NAME;
    const STATE_NAMES: [&'static str; 4] = generated::furuta_simplified::STATE_NAMES;
    const INPUT_NAMES: [&'static str; 1] = generated::furuta_simplified::INPUT_NAMES;
    const DISTURBANCE_NAMES: [&'static str; 1] = generated::furuta_simplified::DISTURBANCE_NAMES;
    const ANGLES: [bool; 4] = generated::furuta_simplified::ANGLES;
    fn dynamics(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> [f64; 4] {
        core::array::from_fn(|i| {
            (0..4).map(|j| self.a[i][j] * x[j]).sum::<f64>() + self.b[i] * u[0] + self.bd[i] * d[0]
        })
    }
    fn jacobians(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> Jacobians<4, 1, 1> {
        Jacobians {
            xdot: self.dynamics(x, u, d),
            dfdx: self.a,
            dfdu: core::array::from_fn(|i| [self.b[i]]),
            dfdd: core::array::from_fn(|i| [self.bd[i]]),
        }
    }
    fn energy(&self, _x: &[f64; 4]) -> f64 {
        0.0
    }
}

/// RK4 of a linear model over `ts` with `substeps`, written out: `x+ = M x + N u` with
/// `M = T^n`, `T = I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24`,
/// `N = sum_k T^k (h I + h^2 A/2 + h^3 A^2/6 + h^4 A^3/24) B`.
pub fn rk4_linear_map(
    lin: &LinearModel,
    ts: f64,
    substeps: usize,
) -> (nalgebra::DMatrix<f64>, nalgebra::DMatrix<f64>) {
    use nalgebra::DMatrix;
    let h = ts / substeps as f64;
    let a = DMatrix::from_fn(4, 4, |i, j| lin.a[i][j]);
    let b = DMatrix::from_fn(4, 1, |i, _| lin.b[i]);
    let i4 = DMatrix::<f64>::identity(4, 4);
    let ha = &a * h;
    let ha2 = &ha * &ha;
    let ha3 = &ha2 * &ha;
    let ha4 = &ha3 * &ha;
    let t = &i4 + &ha + &ha2 / 2.0 + &ha3 / 6.0 + &ha4 / 24.0;
    let nb = (&i4 + &ha / 2.0 + &ha2 / 6.0 + &ha3 / 24.0) * &b * h;
    let mut m = i4.clone();
    let mut n = DMatrix::<f64>::zeros(4, 1);
    for _ in 0..substeps {
        n = &t * &n + &nb;
        m = &t * &m;
    }
    (m, n)
}

/// The moves of the SQP solved to convergence on the linear model with its outputs, from `x0`
/// with the previous input `u_prev` (the output-term tests' plans).
pub fn converged_moves<const NY: usize>(
    def: runtime::OcpDefinition<4, 1>,
    qp: runtime::QpSettings,
    x0: &[f64; 4],
    u_prev: f64,
) -> Vec<f64>
where
    LinearModel: generated::Outputs<4, 1, NY>,
{
    let m = LinearModel::upright();
    let settings = runtime::SqpSettings {
        qp,
        ..runtime::SqpSettings::default()
    };
    let mut s =
        runtime::SqpSolver::with_outputs(m, def, settings, runtime::OutputEval::new(&m)).unwrap();
    s.set_previous_input(&[u_prev]);
    s.initialise(x0, &[0.0]);
    let r = s.solve(x0);
    assert_eq!(r.status, runtime::SqpStatus::Converged, "{r:?}");
    s.moves().iter().map(|v| v[0]).collect()
}

/// The OCP of `scenarios/cartpole-swingup.toml` (for `generated::cartpole`) with horizon `hp`
/// and the track bound `|s| <= track`, soft with the penalty `(linear, quadratic)`.
pub fn cartpole_ocp(
    hp: usize,
    track: f64,
    (linear, quadratic): (f64, f64),
) -> runtime::OcpDefinition<4, 1> {
    let mut q = [[0.0; 4]; 4];
    for (k, w) in [5.0, 0.1, 10.0, 0.1].into_iter().enumerate() {
        q[k][k] = w;
    }
    runtime::OcpDefinition {
        ts: 0.05,
        prediction_horizon: hp,
        control_horizon: hp.into(),
        state_weight: q,
        input_rate_weight: [[0.001]],
        input_bounds: Some(runtime::Bounds::symmetric([10.0])),
        state_bounds: vec![runtime::StateBound {
            index: 0,
            lower: -track,
            upper: track,
            softening: runtime::Softening::Soft {
                linear_weight: linear,
                quadratic_weight: quadratic,
            },
        }],
        ..runtime::OcpDefinition::furuta_default()
    }
}
