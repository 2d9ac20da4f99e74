//! `model-spec`: a small symbolic engine that turns a mechanism's Lagrangian into exact
//! straight-line Rust.
//!
//! The pipeline, one module per stage:
//!
//! 1. [`spec`]: a TOML spec file (parameters, coordinates, kinetic energy `T(q, q̇)`, potential
//!    energy `V(q)`, damping, inputs, disturbances) is parsed and checked; every error carries
//!    `file:line:column` and the field.
//! 2. [`parse`]: the energy strings become nodes of a hash-consed expression DAG ([`graph`]).
//! 3. [`lagrange`]: Euler-Lagrange, with [`diff`] for the symbolic derivatives:
//!    $M(q) = \partial^2 T / \partial \dot q^2$,
//!    $h = (\partial^2 T/\partial \dot q \partial q)\,\dot q - \partial T/\partial q + \partial V/\partial q + b \circ \dot q$,
//!    $\ddot q = M^{-1}(B u + B_d d - h)$ by an unrolled $LDL^T$, and the exact Jacobians
//!    $\partial \ddot q/\partial z = M^{-1}(\partial(Bu + B_d d - h)/\partial z - (\partial M/\partial z)\ddot q)$.
//! 4. [`simplify`]: a rule table applied to a fixpoint (the smart constructors already fold
//!    constants, drop neutral elements and collect equal terms and factors).
//! 5. [`cse`]: scheduling of shared nodes into `let`s; [`emit`]: `proc_macro2::TokenStream`.
//!
//! [`eval`] interprets the same graph numerically: `furuta eval --spec` and the tests use it.
//!
//! # What size of mechanism it is meant for
//!
//! A handful of coordinates: the Furuta pendulum (2) and the cart-pole (2) take a few
//! milliseconds. The cost grows steeply with the number of coordinates `n` when every pair is
//! coupled (a dense mass matrix: the symbolic `LDLᵀ` solve and the Jacobians of its solution).
//! Measured end to end (`furuta codegen`, release build) on a chain whose every pair of
//! coordinates is coupled by `c*cos(qi - qj)*qi_dot*qj_dot`: n = 8 in 0.2 s, 16 in 1.8 s,
//! 24 in 10 s (330 MB), roughly `n^4`; an outside probe measured 231 s at n = 100. Up to about
//! 15 coordinates it stays interactive. Expressions nest at most
//! [`parse::MAX_NESTING`] levels deep in the spec and [`lagrange::MAX_DEPTH`] after derived
//! parameters are substituted.
#![warn(missing_docs)]

pub mod cse;
pub mod diff;
pub mod emit;
pub mod eval;
pub mod graph;
pub mod lagrange;
pub mod parse;
pub mod simplify;
pub mod spec;

pub use emit::{emit_items, standalone_file, EmitOptions, MathBackend};
pub use lagrange::{Derivation, Model, ParamMode};
pub use spec::{Spec, SpecError, SpecErrors};

/// Reads, checks and derives a spec file.
pub fn compile_file(path: &std::path::Path) -> Result<Model, SpecErrors> {
    Model::derive(Spec::from_file(path)?)
}

/// Checks and derives a spec given as text; `file` names it in error messages.
pub fn compile_str(file: &str, text: &str) -> Result<Model, SpecErrors> {
    Model::derive(Spec::parse(file, text)?)
}

/// The Furuta and cart-pole specs shipped with this crate, as `(file name, text)`.
pub const BUILTIN_SPECS: &[(&str, &str)] = &[
    (
        "furuta_full.toml",
        include_str!("../specs/furuta_full.toml"),
    ),
    (
        "furuta_simplified.toml",
        include_str!("../specs/furuta_simplified.toml"),
    ),
    ("cartpole.toml", include_str!("../specs/cartpole.toml")),
];
