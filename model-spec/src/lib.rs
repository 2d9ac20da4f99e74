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
