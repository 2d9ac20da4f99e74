//! The model traits ([`Model`], [`Outputs`]), the [`model!`] macro that turns a Lagrangian spec
//! file into model code at build time (by `furuta-derive`), and the shipped models:
//!
//! - [`furuta_full`]: the Furuta pendulum with full diagonal inertia tensors (the plant);
//! - [`furuta_simplified`]: the simplified model of the seed's section 2.4 (the controller's);
//! - [`cartpole`]: an unrelated mechanism, to show nothing is Furuta-specific.
//!
//! Each model module has `dynamics`, `dynamics_jacobians`, `mass_matrix`, `energy`, `outputs`,
//! `outputs_jacobians` (the spec's named outputs, [`Outputs`]) as free functions
//! with the spec's parameters folded in (fastest), the same as methods of `Params` (parameters
//! given at run time), and two zero-cost handles implementing [`Model`] and [`Outputs`]: `Nominal` (folded) and
//! `Params` itself. Editing a spec file and running `cargo build` regenerates the code.
//!
//! # Features
//!
//! - `std` (default): the platform's `sin`/`cos` (faster than libm's). Without it the crate is
//!   `no_std` and the model code uses `libm`.
//! - `models` (default): the three shipped models above. Without it the crate is the traits
//!   and the macro only: what a crate with its own mechanism needs, and what `runtime` depends
//!   on.
//!
//! # Your own mechanism
//!
//! A crate outside this workspace depends on this one without the shipped models, and on
//! `runtime` for the controller (`examples/own-mechanism/` in the repository is a whole one):
//!
//! ```toml
//! [dependencies]
//! generated = { path = "../furuta/generated", default-features = false, features = ["std"] }
//! runtime = { path = "../furuta/runtime" }
//! ```
//!
//! and generates its model from its spec (the path is relative to its own
//! `CARGO_MANIFEST_DIR`; cargo rebuilds when the spec changes). No other dependency is needed:
//! the macro reaches `furuta-derive` and `libm` through this crate.
//!
//! ```
//! generated::model!(
//!     /// A cart-pole, as an outside crate would generate its own spec.
//!     pub mod my_mechanism = "../model-spec/specs/cartpole.toml"
//! );
//! use generated::Model;
//! use my_mechanism::{Nominal, Params, NX};
//!
//! assert_eq!(<Nominal as Model<4, 1, 1>>::NAME, "cartpole");
//! assert_eq!(<Nominal as Model<4, 1, 1>>::ANGLES, [false, false, true, false]);
//! // Hanging at rest is an equilibrium; tipped, the pole falls back.
//! let xdot = Nominal.dynamics(&[0.0; NX], &[0.0], &[0.0]);
//! assert_eq!(xdot, [0.0; NX]);
//! let tipped = Params::default().dynamics(&[0.0, 0.0, 0.1, 0.0], &[0.0], &[0.0]);
//! assert!(tipped[3] < 0.0);
//! // runtime::NmpcController::new(Nominal, ocp, settings) takes it as it takes ours.
//! ```
//!
//! `model!("spec.toml");` without a module puts the items in the current module instead.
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

/// Generates a model from a spec file, with its [`Model`] and [`Outputs`] handles: usable from
/// any crate (see the crate docs).
///
/// - `model!("spec.toml");` puts the model's items (`NX`, `Params`, `dynamics`, ...,
///   `Nominal`) in the current module;
/// - `model!(#[doc = "..."] pub mod name = "spec.toml");` (doc comments work too) puts them in
///   a new module, with the lints the generated code trips allowed (`non_snake_case` for
///   parameter names such as `Jp`, clippy's `excessive_precision`, `approx_constant`).
///
/// The path is relative to the calling crate's `CARGO_MANIFEST_DIR`. The elementary functions
/// are the `f64` methods when this crate's `std` feature is on, `libm` (through this crate)
/// otherwise: the calling crate needs no dependency besides this one.
#[macro_export]
macro_rules! model {
    ($path:literal $(,)?) => {
        $crate::__model_items!($path);
        $crate::__model_handles!();
    };
    ($(#[$attr:meta])* $vis:vis mod $name:ident = $path:literal $(;)?) => {
        $(#[$attr])*
        #[allow(non_snake_case, clippy::excessive_precision, clippy::approx_constant)]
        $vis mod $name {
            $crate::model!($path);
        }
    };
}

/// The generated items with this crate's elementary functions (`std`).
#[cfg(feature = "std")]
#[doc(hidden)]
#[macro_export]
macro_rules! __model_items {
    ($path:literal) => {
        $crate::__private::model!($path, math = std);
    };
}

/// The generated items with this crate's elementary functions (`libm`, re-exported).
#[cfg(not(feature = "std"))]
#[doc(hidden)]
#[macro_export]
macro_rules! __model_items {
    ($path:literal) => {
        $crate::__private::model!($path, math = libm, libm = $crate::__private::libm);
    };
}

/// `Nominal` and the [`Model`] and [`Outputs`] impls, beside the generated items.
#[doc(hidden)]
#[macro_export]
macro_rules! __model_handles {
    () => {
        /// The model with the spec's parameter values folded in as constants.
        #[derive(Clone, Copy, Debug, Default, PartialEq)]
        pub struct Nominal;

        impl $crate::Model<NX, NU, ND> for Nominal {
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
            #[inline(always)]
            fn jacobians(
                &self,
                x: &[f64; NX],
                u: &[f64; NU],
                d: &[f64; ND],
            ) -> $crate::Jacobians<NX, NU, ND> {
                let j = dynamics_jacobians(x, u, d);
                $crate::Jacobians {
                    xdot: j.xdot,
                    dfdx: j.dfdx,
                    dfdu: j.dfdu,
                    dfdd: j.dfdd,
                }
            }
            #[inline]
            fn energy(&self, x: &[f64; NX]) -> f64 {
                energy(x)
            }
        }

        impl $crate::Model<NX, NU, ND> for Params {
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
            #[inline(always)]
            fn jacobians(
                &self,
                x: &[f64; NX],
                u: &[f64; NU],
                d: &[f64; ND],
            ) -> $crate::Jacobians<NX, NU, ND> {
                let j = Params::dynamics_jacobians(self, x, u, d);
                $crate::Jacobians {
                    xdot: j.xdot,
                    dfdx: j.dfdx,
                    dfdu: j.dfdu,
                    dfdd: j.dfdd,
                }
            }
            #[inline]
            fn energy(&self, x: &[f64; NX]) -> f64 {
                Params::energy(self, x)
            }
        }

        impl $crate::Outputs<NX, NU, NY> for Nominal {
            const NAMES: [&'static str; NY] = OUTPUT_NAMES;
            #[inline]
            fn outputs(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NY] {
                outputs(x, u)
            }
            #[inline]
            fn output_jacobians(
                &self,
                x: &[f64; NX],
                u: &[f64; NU],
            ) -> $crate::OutputJacobians<NX, NU, NY> {
                let j = outputs_jacobians(x, u);
                $crate::OutputJacobians {
                    y: j.y,
                    dydx: j.dydx,
                    dydu: j.dydu,
                }
            }
        }

        impl $crate::Outputs<NX, NU, NY> for Params {
            const NAMES: [&'static str; NY] = OUTPUT_NAMES;
            #[inline]
            fn outputs(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NY] {
                Params::outputs(self, x, u)
            }
            #[inline]
            fn output_jacobians(
                &self,
                x: &[f64; NX],
                u: &[f64; NU],
            ) -> $crate::OutputJacobians<NX, NU, NY> {
                let j = Params::outputs_jacobians(self, x, u);
                $crate::OutputJacobians {
                    y: j.y,
                    dydx: j.dydx,
                    dydu: j.dydu,
                }
            }
        }
    };
}

/// What the exported macros use, not an API.
#[doc(hidden)]
pub mod __private {
    pub use furuta_derive::model;
    pub use libm;
}

#[cfg(feature = "models")]
model!(
    /// Furuta pendulum, full model: diagonal inertia tensors for both arms (the plant).
    pub mod furuta_full = "../model-spec/specs/furuta_full.toml"
);
#[cfg(feature = "models")]
model!(
    /// Furuta pendulum, simplified model (seed section 2.4): the controller's design model.
    pub mod furuta_simplified = "../model-spec/specs/furuta_simplified.toml"
);
#[cfg(feature = "models")]
model!(
    /// Cart-pole: a second, unrelated mechanism generated the same way.
    pub mod cartpole = "../model-spec/specs/cartpole.toml"
);
