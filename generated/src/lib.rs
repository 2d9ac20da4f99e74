//! Models generated at build time from Lagrangian spec files by `furuta-derive`.
//!
//! - [`furuta_full`]: the Furuta pendulum with full diagonal inertia tensors (the plant);
//! - [`furuta_simplified`]: the simplified model of the seed's section 2.4 (the controller's);
//! - [`cartpole`]: an unrelated mechanism, to show nothing is Furuta-specific.
//!
//! Each module has `dynamics`, `dynamics_jacobians`, `mass_matrix`, `energy`, `outputs`,
//! `outputs_jacobians` (the spec's named outputs, [`Outputs`]) as free functions
//! with the spec's parameters folded in (fastest), the same as methods of `Params` (parameters
//! given at run time), and two zero-cost handles implementing [`Model`] and [`Outputs`]: `Nominal` (folded) and
//! `Params` itself. Editing a spec file and running `cargo build` regenerates the code.
//!
//! `no_std` with `libm` when the default `std` feature is off; with `std`, the platform's
//! `sin`/`cos` are used (faster than libm's).
#![cfg_attr(not(feature = "std"), no_std)]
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
///
/// The associated constants describe the model for logs, plots and state wrapping; they make the
/// trait unusable as `dyn Model` (nothing in the workspace needs that: the runtime is generic
/// over `M: Model<NX, NU, ND> + ?Sized`).
pub trait Model<const NX: usize, const NU: usize, const ND: usize> {
    /// The model's name (the spec's `name`, e.g. `"cartpole"`).
    const NAME: &'static str;
    /// State names in state order (`q0, q0_dot, q1, q1_dot, ...`).
    const STATE_NAMES: [&'static str; NX];
    /// Input names.
    const INPUT_NAMES: [&'static str; NU];
    /// Disturbance names.
    const DISTURBANCE_NAMES: [&'static str; ND];
    /// Per state, whether it is a coordinate of kind `angle` (the model is `2*pi`-periodic in
    /// it, so it may be wrapped and its branch tracked); velocities and `linear` coordinates are
    /// `false`.
    const ANGLES: [bool; NX];
    /// Per entry of `dfdx` (as [`Model::jacobians`] returns it), its value when it is the same
    /// constant at every point (`Some(0.0)` for a structural zero, `Some(1.0)` for the unit
    /// entry of a position row `xdot_i = q_dot`), `None` when it varies. The integrator's
    /// sensitivity products skip the zeros and add instead of multiplying by the ones. The
    /// default, all `None`, claims nothing; a wrong `Some` gives wrong sensitivities (checked by
    /// a debug assertion).
    const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = [[None; NX]; NX];
    /// `xdot = f(x, u, d)`.
    fn dynamics(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX];
    /// `xdot` with `d xdot/dx`, `d xdot/du` and `d xdot/dd`, sharing subexpressions.
    fn jacobians(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> Jacobians<NX, NU, ND>;
    /// Total mechanical energy `T + V` (zero at the spec's rest configuration).
    fn energy(&self, x: &[f64; NX]) -> f64;
}

/// Outputs `y(x, u)` with their exact Jacobians, row-major: `dydx[k][j] = d y_k / d x_j`,
/// `dydu[k][j] = d y_k / d u_j`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputJacobians<const NX: usize, const NU: usize, const NY: usize> {
    /// The outputs, in [`Outputs::NAMES`] order.
    pub y: [f64; NY],
    /// `d y / d x`.
    pub dydx: [[f64; NX]; NY],
    /// `d y / d u`.
    pub dydu: [[f64; NU]; NY],
}

/// The named outputs `y(x, u)` of a model (output 0 is always the energy `T + V`, the others
/// come from the spec's `[outputs]`), with exact Jacobians: what nonlinear least-squares costs
/// and output constraints need. Implemented by the same handles as [`Model`].
pub trait Outputs<const NX: usize, const NU: usize, const NY: usize> {
    /// The outputs' names, in output order (`"energy"` first).
    const NAMES: [&'static str; NY];
    /// `y(x, u)`.
    fn outputs(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NY];
    /// `y` with `dy/dx` and `dy/du`, sharing subexpressions.
    fn output_jacobians(&self, x: &[f64; NX], u: &[f64; NU]) -> OutputJacobians<NX, NU, NY>;
    /// The index of the output called `name`.
    fn output_index(name: &str) -> Option<usize> {
        Self::NAMES.iter().position(|n| *n == name)
    }
}

/// Declares a generated model module and its [`Model`] handles.
macro_rules! generated_model {
    ($(#[$doc:meta])* $name:ident, $path:literal) => {
        $(#[$doc])*
        #[allow(non_snake_case, clippy::excessive_precision, clippy::approx_constant)]
        pub mod $name {
            furuta_derive::model!($path);

            /// The model with the spec's parameter values folded in as constants.
            #[derive(Clone, Copy, Debug, Default, PartialEq)]
            pub struct Nominal;

            impl crate::Model<NX, NU, ND> for Nominal {
                const NAME: &'static str = MODEL_NAME;
                const STATE_NAMES: [&'static str; NX] = STATE_NAMES;
                const INPUT_NAMES: [&'static str; NU] = INPUT_NAMES;
                const DISTURBANCE_NAMES: [&'static str; ND] = DISTURBANCE_NAMES;
                const ANGLES: [bool; NX] = ANGLES;
                const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = DFDX_CONSTANTS;
                #[inline]
                fn dynamics(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX] {
                    dynamics(x, u, d)
                }
                #[inline]
                fn jacobians(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> crate::Jacobians<NX, NU, ND> {
                    let j = dynamics_jacobians(x, u, d);
                    crate::Jacobians { xdot: j.xdot, dfdx: j.dfdx, dfdu: j.dfdu, dfdd: j.dfdd }
                }
                #[inline]
                fn energy(&self, x: &[f64; NX]) -> f64 {
                    energy(x)
                }
            }

            impl crate::Model<NX, NU, ND> for Params {
                const NAME: &'static str = MODEL_NAME;
                const STATE_NAMES: [&'static str; NX] = STATE_NAMES;
                const INPUT_NAMES: [&'static str; NU] = INPUT_NAMES;
                const DISTURBANCE_NAMES: [&'static str; ND] = DISTURBANCE_NAMES;
                const ANGLES: [bool; NX] = ANGLES;
                const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = Params::DFDX_CONSTANTS;
                #[inline]
                fn dynamics(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX] {
                    Params::dynamics(self, x, u, d)
                }
                #[inline]
                fn jacobians(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> crate::Jacobians<NX, NU, ND> {
                    let j = Params::dynamics_jacobians(self, x, u, d);
                    crate::Jacobians { xdot: j.xdot, dfdx: j.dfdx, dfdu: j.dfdu, dfdd: j.dfdd }
                }
                #[inline]
                fn energy(&self, x: &[f64; NX]) -> f64 {
                    Params::energy(self, x)
                }
            }

            impl crate::Outputs<NX, NU, NY> for Nominal {
                const NAMES: [&'static str; NY] = OUTPUT_NAMES;
                #[inline]
                fn outputs(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NY] {
                    outputs(x, u)
                }
                #[inline]
                fn output_jacobians(&self, x: &[f64; NX], u: &[f64; NU]) -> crate::OutputJacobians<NX, NU, NY> {
                    let j = outputs_jacobians(x, u);
                    crate::OutputJacobians { y: j.y, dydx: j.dydx, dydu: j.dydu }
                }
            }

            impl crate::Outputs<NX, NU, NY> for Params {
                const NAMES: [&'static str; NY] = OUTPUT_NAMES;
                #[inline]
                fn outputs(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NY] {
                    Params::outputs(self, x, u)
                }
                #[inline]
                fn output_jacobians(&self, x: &[f64; NX], u: &[f64; NU]) -> crate::OutputJacobians<NX, NU, NY> {
                    let j = Params::outputs_jacobians(self, x, u);
                    crate::OutputJacobians { y: j.y, dydx: j.dydx, dydu: j.dydu }
                }
            }
        }
    };
}

generated_model!(
    /// Furuta pendulum, full model: diagonal inertia tensors for both arms (the plant).
    furuta_full,
    "../model-spec/specs/furuta_full.toml"
);
generated_model!(
    /// Furuta pendulum, simplified model (seed section 2.4): the controller's design model.
    furuta_simplified,
    "../model-spec/specs/furuta_simplified.toml"
);
generated_model!(
    /// Cart-pole: a second, unrelated mechanism generated the same way.
    cartpole,
    "../model-spec/specs/cartpole.toml"
);
