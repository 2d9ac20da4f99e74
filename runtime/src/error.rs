//! Errors, by layer.

use alloc::string::String;
use alloc::vec::Vec;
use thiserror::Error;

/// An invalid [`crate::OcpDefinition`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OcpError {
    /// `ts` must be finite and positive.
    #[error("sampling time must be finite and positive, found {0}")]
    SamplingTime(f64),
    /// At least one RK4 substep.
    #[error("RK4 substeps must be at least 1")]
    Substeps,
    /// At least one point per interval for the output bounds.
    #[error("output_bound_points must be at least 1")]
    OutputBoundPoints,
    /// `1 <= Hc <= Hp`.
    #[error("horizons must satisfy 1 <= Hc <= Hp, found Hp = {hp}, Hc = {hc}")]
    Horizons {
        /// Prediction horizon.
        hp: usize,
        /// Control horizon.
        hc: usize,
    },
    /// Move-blocking block lengths that are not a partition of the prediction horizon.
    #[error("control horizon blocks {blocks:?}: {why}")]
    Blocks {
        /// The lengths given.
        blocks: Vec<usize>,
        /// What is wrong.
        why: String,
    },
    /// Pre-stabilised predictions need one input per stage in the iterate.
    #[error(
        "prediction feedback needs one input per stage (control horizon Hc = Hp = {hp}, found \
         {moves} moves); its free offsets are PredictionFeedback::offsets"
    )]
    FeedbackLayout {
        /// Moves of the control horizon.
        moves: usize,
        /// Prediction horizon.
        hp: usize,
    },
    /// A weight matrix is not finite, symmetric and (semi)definite on its diagonal.
    #[error("{0} must be finite and symmetric with a nonnegative (R: positive) diagonal")]
    Weight(&'static str),
    /// The energy pump of pre-stabilised predictions is ill-posed ([`crate::EnergyPump`]).
    #[error("energy pump: {0}")]
    EnergyPump(&'static str),
    /// The terminal matrix has the wrong size.
    #[error("terminal cost matrix must have (NX+NU)^2 = {expected} entries, found {found}")]
    TerminalSize {
        /// `(NX+NU)^2`.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// A bound with `lower > upper`, NaN, or an empty side.
    #[error("{0}: each bound needs lower <= upper and no NaN")]
    Bounds(&'static str),
    /// A state bound on a state that does not exist.
    #[error("state bound on index {index}, but the state has {nx} entries")]
    StateIndex {
        /// Given index.
        index: usize,
        /// State dimension.
        nx: usize,
    },
    /// Output cost terms or bounds, but the solver was built without the model's outputs.
    #[error(
        "the OCP has output cost terms or bounds: build the solver with the model's outputs \
         (SqpSolver::with_outputs / NmpcController::with_outputs)"
    )]
    OutputsUnavailable,
    /// An output term on an output that does not exist.
    #[error("output term on output {index}, but the model has {ny} outputs")]
    OutputIndex {
        /// Given index.
        index: usize,
        /// Number of outputs.
        ny: usize,
    },
    /// A non-finite value where a number is needed.
    #[error("{0} must be finite")]
    NonFinite(&'static str),
    /// The LQR terminal cost could not be computed.
    #[error("LQR terminal cost: {0}")]
    Lqr(#[from] LqrError),
}

/// The discrete Riccati iteration failed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LqrError {
    /// No convergence within the iteration cap (the pair is probably not stabilisable).
    #[error("Riccati iteration did not converge in {0} iterations")]
    NotConverged(usize),
    /// `R + B' P B` is singular.
    #[error("R + B'PB is singular")]
    Singular,
    /// NaN or infinity appeared.
    #[error("non-finite value in the Riccati iteration")]
    NonFinite,
}

/// Errors of the NMPC solver's construction.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NmpcError {
    /// The OCP is invalid.
    #[error("invalid OCP: {0}")]
    Ocp(#[from] OcpError),
    /// A controller setting is out of range.
    #[error("controller setting `{name}` = {value}: {why}")]
    Setting {
        /// Which setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is allowed.
        why: &'static str,
    },
    /// The OCP or the QP settings need the Clarabel back end, and the crate was built without
    /// its `clarabel` feature: a soft state bound whose slack has no positive quadratic
    /// weight (the active-set methods need a positive definite condensed Hessian) or
    /// `QpSettings::condensed_box = false`. Not returned when the feature is on.
    #[error("{0} needs the Clarabel QP back end: build runtime with its `clarabel` feature")]
    NeedsClarabel(&'static str),
    /// Clarabel rejected the QP at setup.
    #[error("QP setup failed: {0}")]
    QpSetup(String),
    /// A slice of the wrong length was given.
    #[error("{what}: expected length {expected}, found {found}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        found: usize,
    },
}
