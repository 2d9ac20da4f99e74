//! `model-spec`: a small symbolic engine that turns a mechanism's Lagrangian into exact
//! straight-line Rust.
//!
//! The pipeline reads one way, one module per stage, each using only the stages before it
//! (and the shared utilities [`graph`], [`diff`], [`eval`]); [`compile_str`] and
//! [`compile_file`] run them in order:
//!
//! 1. [`spec`]: the TOML spec file (parameters, coordinates and their kinds, kinetic energy
//!    `T(q, q̇)`, potential energy `V(q)`, damping, inputs, disturbances, outputs) is read and
//!    its declarations checked. Errors: TOML syntax and types, names, values.
//! 2. [`parse`]: every expression string is parsed once into a syntax tree whose names are
//!    resolved to the spec's parameters, coordinates, velocities and inputs. Errors: syntax,
//!    unknown symbols, symbols out of scope; reported together with the declarations' errors.
//! 3. [`lagrange`]: the trees are built into a hash-consed expression DAG ([`graph`]), once
//!    with the parameters folded in and once with them as run-time symbols, and Euler-Lagrange
//!    is applied, with [`diff`] for the symbolic derivatives:
//!    $M(q) = \partial^2 T / \partial \dot q^2$,
//!    $h = (\partial^2 T/\partial \dot q \partial q)\,\dot q - \partial T/\partial q + \partial V/\partial q + b \circ \dot q$,
//!    $\ddot q = M^{-1}(B u + B_d d - h)$ by an unrolled $LDL^T$, and the exact Jacobians
//!    $\partial \ddot q/\partial z = M^{-1}(\partial(Bu + B_d d - h)/\partial z - (\partial M/\partial z)\ddot q)$;
//!    then the outputs and their Jacobians, and the coordinates' kinds. Errors only a
//!    derivation can find: derived parameters' values, expressions too deep once derived
//!    parameters are substituted, negative damping, and (on the simplified model) a kinetic
//!    energy not quadratic in the velocities, non-finite constants, a mass matrix not positive
//!    definite.
//! 4. [`simplify`]: a rule table applied to a fixpoint (the smart constructors already fold
//!    constants, drop neutral elements and collect equal terms and factors).
//! 5. [`cse`]: scheduling of shared nodes into `let`s; [`emit`]: `proc_macro2::TokenStream`,
//!    the generated items (`furuta-derive`'s `model!` and `furuta codegen` print them).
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
pub use parse::Parsed;
pub use spec::{Spec, SpecError, SpecErrors};

/// Reads, checks and derives a spec file.
pub fn compile_file(path: &std::path::Path) -> Result<Model, SpecErrors> {
    let (spec, errors) = Spec::read_file(path)?;
    derive(parse::parse_spec(spec, errors)?)
}

/// Checks and derives a spec given as text; `file` names it in error messages.
pub fn compile_str(file: &str, text: &str) -> Result<Model, SpecErrors> {
    let (spec, errors) = Spec::read(file, text)?;
    derive(parse::parse_spec(spec, errors)?)
}

/// The derivation, simplification and checks of a parsed spec: both forms of the model (folded
/// and symbolic parameters) in one graph.
///
/// Each form's dynamics are simplified before the next form is derived, and the outputs come
/// after both: the graph numbers its nodes in the order they are made, and the generated code
/// follows that order, so that the dynamics' code is the same with or without outputs.
pub fn derive(parsed: Parsed) -> Result<Model, SpecErrors> {
    let mut graph = graph::Graph::new();
    let mut dynamics = |mode| {
        let mut der = lagrange::derive_dynamics(&parsed, &mut graph, mode)?;
        simplify::simplify_derivation(&mut graph, &mut der);
        Ok::<_, SpecErrors>(der)
    };
    let mut folded = dynamics(ParamMode::Folded)?;
    let mut symbolic = dynamics(ParamMode::Symbolic)?;
    for der in [&mut folded, &mut symbolic] {
        lagrange::derive_outputs(&parsed, &mut graph, der);
        simplify::simplify_outputs(&mut graph, der);
    }
    let kinds = lagrange::coordinate_kinds(&parsed);
    let model = Model {
        spec: parsed.spec,
        graph,
        folded,
        symbolic,
        kinds,
    };
    model.check()?;
    Ok(model)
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
