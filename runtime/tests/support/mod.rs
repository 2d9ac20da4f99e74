//! Test-only models: the hand-written simplified Furuta equations (`tests/common`, written from
//! ERRATA.md, independent of the generator) behind the `Model` trait, with central
//! finite-difference Jacobians.
#![allow(dead_code, unused_imports)]

#[path = "../../../tests/common/mod.rs"]
pub mod reference;

use generated::{Jacobians, Model};
pub use reference::{Rng, Simplified};

/// `Simplified` as a `Model<4, 1, 1>`; Jacobians by central differences (step 1e-6).
#[derive(Clone, Copy, Debug, Default)]
pub struct HandModel(pub Simplified);

impl Model<4, 1, 1> for HandModel {
    const NAME: &'static str = generated::furuta_simplified::MODEL_NAME;
    const STATE_NAMES: [&'static str; 4] = generated::furuta_simplified::STATE_NAMES;
    const INPUT_NAMES: [&'static str; 1] = generated::furuta_simplified::INPUT_NAMES;
    const DISTURBANCE_NAMES: [&'static str; 1] = generated::furuta_simplified::DISTURBANCE_NAMES;
    const ANGLES: [bool; 4] = generated::furuta_simplified::ANGLES;
    fn dynamics(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> [f64; 4] {
        self.0.xdot(*x, u[0], d[0])
    }

    fn jacobians(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> Jacobians<4, 1, 1> {
        let h = 1e-6;
        let f = |x: [f64; 4], u: f64, d: f64| self.0.xdot(x, u, d);
        let mut dfdx = [[0.0; 4]; 4];
        for j in 0..4 {
            let (mut xp, mut xm) = (*x, *x);
            xp[j] += h;
            xm[j] -= h;
            let (fp, fm) = (f(xp, u[0], d[0]), f(xm, u[0], d[0]));
            for i in 0..4 {
                dfdx[i][j] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let (up, um) = (f(*x, u[0] + h, d[0]), f(*x, u[0] - h, d[0]));
        let (dp, dm) = (f(*x, u[0], d[0] + h), f(*x, u[0], d[0] - h));
        let mut dfdu = [[0.0; 1]; 4];
        let mut dfdd = [[0.0; 1]; 4];
        for i in 0..4 {
            dfdu[i][0] = (up[i] - um[i]) / (2.0 * h);
            dfdd[i][0] = (dp[i] - dm[i]) / (2.0 * h);
        }
        Jacobians {
            xdot: f(*x, u[0], d[0]),
            dfdx,
            dfdu,
            dfdd,
        }
    }

    fn energy(&self, x: &[f64; 4]) -> f64 {
        self.0.energy(*x)
    }
}
