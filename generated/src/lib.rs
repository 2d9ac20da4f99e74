//! Models generated at build time from Lagrangian spec files by `furuta-derive`.
//!
//! Every model offers the same interface through [`Model`]: `xdot = f(x, u, d)` and its exact
//! Jacobians. State layout for a mechanism with coordinates `q`: `x = [q0, q0_dot, q1, q1_dot, ...]`.
#![no_std]
#![warn(missing_docs)]

/// `xdot` with the exact Jacobians of `xdot = f(x, u, d)`, row-major:
/// `dfdx[i][j] = d xdot_i / d x_j`, `dfdu[i][j] = d xdot_i / d u_j`, `dfdd[i][j] = d xdot_i / d d_j`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Jacobians<const NX: usize, const NU: usize, const ND: usize> {
    /// The state derivative.
    pub xdot: [f64; NX],
    /// `d xdot / d x`.
    pub dfdx: [[f64; NX]; NX],
    /// `d xdot / d u`.
    pub dfdu: [[f64; NU]; NX],
    /// `d xdot / d d` (the disturbance).
    pub dfdd: [[f64; ND]; NX],
}

/// A continuous-time model `xdot = f(x, u, d)` with exact Jacobians: what the runtime
/// (integrator, NMPC, estimator, plant) needs of a generated model.
///
/// Implemented by each generated model's `Nominal` (the spec's parameter values folded in as
/// constants) and `Params` (parameter values given at run time).
pub trait Model<const NX: usize, const NU: usize, const ND: usize> {
    /// `xdot = f(x, u, d)`.
    fn dynamics(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX];
    /// `xdot` with `d xdot/dx`, `d xdot/du` and `d xdot/dd`, sharing subexpressions.
    fn jacobians(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> Jacobians<NX, NU, ND>;
    /// Total mechanical energy `T + V` (zero at the spec's rest configuration).
    fn energy(&self, x: &[f64; NX]) -> f64;
}
