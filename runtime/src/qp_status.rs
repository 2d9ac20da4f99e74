//! The outcome of a QP solve, shared by the QP interface ([`crate::qp`]) and its back ends
//! (below it, so that the dependencies run one way: `qp` -> back ends -> `qp_status`).

#[cfg(feature = "clarabel")]
use clarabel::solver::SolverStatus;

/// The outcome of one QP solve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    /// Solved to tolerance.
    Solved,
    /// Solved to Clarabel's reduced tolerance.
    AlmostSolved,
    /// The QP is primal infeasible (a hard bound cannot be met).
    Infeasible,
    /// Dual infeasible (unbounded): cannot happen with a positive definite `R`.
    Unbounded,
    /// Iteration (or time) limit.
    MaxIterations,
    /// Numerical trouble or insufficient progress.
    NumericalError,
    /// Clarabel rejected the data (setup or update error).
    SetupFailed,
}

impl QpStatus {
    /// Whether the solution can be used.
    pub fn is_usable(self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }

    #[cfg(feature = "clarabel")]
    pub(crate) fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                QpStatus::Infeasible
            }
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
                QpStatus::Unbounded
            }
            SolverStatus::MaxIterations | SolverStatus::MaxTime => QpStatus::MaxIterations,
            _ => QpStatus::NumericalError,
        }
    }
}
