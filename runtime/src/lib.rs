//! Runtime of `furuta`: RK4 with exact sensitivities and a multiple-shooting Gauss-Newton NMPC
//! on Clarabel.
//!
//! # The optimal control problem
//!
//! At each sample `k`, with measured state \\(\hat x\\) and last applied input \\(u_{-1}\\),
//! the controller solves (seed eq. 22, with an optional terminal term)
//!
//! \\[
//! \min_{x_0..x_{H_p},\, v_0..v_{H_c-1},\, s}\;
//!   \sum_{i=1}^{H_p - 1} \lVert x_i - r_i \rVert_Q^2 + \ell_T(x_{H_p}, u_{H_p-1}) +
//!   \sum_{j=0}^{H_c-1} \lVert v_j - v_{j-1} \rVert_R^2 +
//!   \sum_{i=1}^{H_p} \sum_{b\ \mathrm{soft}} \left(\rho_b\, s_{i,b} + \sigma_b\, s_{i,b}^2\right)
//! \\]
//!
//! subject to \\(x_0 = \hat x\\), \\(x_{i+1} = \Phi(x_i, u_i, d)\\) (RK4 over \\(T_s\\) with
//! \\(N\\) substeps), \\(u_i = v_{\min(i, H_c-1)}\\) (move blocking), \\(v_{-1} = u_{-1}\\),
//! \\(\underline u \le v_j \le \overline u\\), \\(\underline{\Delta u} \le v_j - v_{j-1} \le
//! \overline{\Delta u}\\), and for each state bound on stages \\(1..H_p\\):
//! hard \\(\underline x \le x_{i,k} \le \overline x\\) or soft
//! \\(\underline x - s_{i,b} \le x_{i,k} \le \overline x + s_{i,b}\\), \\(s_{i,b} \ge 0\\).
//! Without a terminal cost, \\(\ell_T = \lVert x_{H_p} - r_{H_p}\rVert_Q^2\\) (the seed);
//! with one, \\(\ell_T = z^\top P z\\), \\(z = [x_{H_p} - r_{H_p};\ u_{H_p-1} - u_{\mathrm{ref}}]\\),
//! where `P` is given or is the discrete LQR cost-to-go of the move-penalised problem at the
//! reference ([`lqr`]), optionally times a factor `lambda` ([`TerminalCost::ScaledLqr`]).
//!
//! # Solution method
//!
//! Multiple shooting: states and moves are decision variables and continuity is an equality
//! constraint. Gauss-Newton SQP: the cost is an exact quadratic, so the QP Hessian is the
//! cost's (constant); only the dynamics are linearised, with exact RK4 sensitivities
//! ([`discretisation`]) from the generated Jacobians. The QP ([`qp`]) is built once with its
//! full sparsity pattern and updated in place. Without soft bounds it is condensed (states
//! eliminated) and solved exactly by an active-set method (a primal one for input bounds only,
//! Goldfarb-Idnani's dual one for rate and hard state bounds), about 20-30 us per RTI step;
//! with soft bounds (slack variables) Clarabel solves it, sparse or condensed ([`QpForm`]),
//! the forms giving the same step and multipliers (`QpSettings::condensed_box = false` forces
//! Clarabel everywhere). Three modes ([`SolveMode`]): the real-time iteration (`prepare`
//! before the measurement, `feedback` after it: one QP, the default), SQP to convergence (KKT
//! residual tolerance, iteration cap, L1-merit backtracking line search), and advanced-step
//! RTI (SQP to convergence on the *predicted* state in the preparation, one QP in the
//! feedback). The [`controller`] adds warm starts by shifting, angle-branch handling, a safe
//! fallback input and a per-step report.
//!
//! # Defaults and why
//!
//! [`OcpDefinition::furuta_default`]: `Ts = 0.05 s`, `Hp = Hc = 10`, `Q = Q3`, `R = 0.01`,
//! `|u| <= 0.35 N m`, LQR terminal cost times 2 (the exact cost-to-go leaves Q1 and Q2 at the
//! bottom: see [`TerminalCost::ScaledLqr`]), 2 RK4 substeps per interval.
//! [`ControllerSettings::furuta`]: plain real-time iteration (one QP per sample).
//! [`OcpDefinition::seed_exact`]: the seed's `Hc = 2` without terminal cost.
//!
//! - *Terminal cost*: without it no `Hp = 10` controller swings up (the seed's settings settle
//!   in a local minimum at the bottom); with the exact LQR cost-to-go (factor 1) Gauss-Newton
//!   from hanging at rest reaches a "swing up later" stationary point and plain RTI follows it
//!   (with Q3, SQP to convergence and [`SolveMode::AdvancedStep`] leave it; the scaled
//!   cost-to-go makes plain RTI leave it for Q1, Q2 and Q3).
//! - *2 substeps*: in closed loop 1, 2 and 4 substeps all swing up from every start tried;
//!   2 give the same settle times as 4 at half the linearisation cost, while 1 is a little
//!   slower. Along a swing-up the worst one-step prediction error over 50 ms is 3.4e-2 with 1
//!   substep, 8.9e-4 with 2 and 3.8e-5 with 4 (`examples/rk4_accuracy.rs`): with 1 the model
//!   the controller optimises is visibly not the plant's, with 2 the error is below the seed's
//!   sensor noise (0.01).
//!
//! # Example
//!
//! ```
//! use generated::furuta_simplified::Nominal;
//! use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition, StepOutcome};
//!
//! let mut controller =
//!     NmpcController::new(Nominal, OcpDefinition::furuta_default(), ControllerSettings::furuta())
//!         .expect("the default OCP is valid");
//! let mut x = [0.0; 4]; // hanging at rest
//! for _ in 0..5 {
//!     let report = controller.step(&x); // measurement in, input out
//!     assert_eq!(report.outcome, StepOutcome::Solved);
//!     assert!(report.input[0].abs() <= 0.35);
//!     // report.sqp_status, .sqp_iterations, .qp_iterations, .kkt_residual, .cost,
//!     // .feedback_time, .prepare_time; controller.predicted_states(), .planned_inputs()
//!     x = rk4(&Nominal, &x, &report.input, &[0.0], 0.05, 50); // a plant
//! }
//! ```
//!
//! # Closed loop
//!
//! [`plant`] (full model, fine RK4, zero-order hold, disturbances, sensor noise), [`estimator`]
//! (EKF with an augmented disturbance state), [`scenario`] (the seed's simulations as files),
//! [`closed_loop`], [`log`] and [`metrics`]; [`open_loop`] for `furuta plant`.
#![warn(missing_docs)]
#![forbid(unsafe_code)]
// Index loops over small fixed-size blocks read like the math (A[i][j], rows/columns at once).
#![allow(clippy::needless_range_loop)]

mod active_set;
mod condensed;
pub mod controller;
pub mod discretisation;
pub mod error;
pub mod lqr;
pub mod problem;
pub mod qp;
pub mod sqp;

// The closed loop around the NMPC: plant, estimator, scenarios, logs and metrics.
pub mod closed_loop;
pub mod estimator;
pub mod log;
pub mod metrics;
pub mod open_loop;
pub mod plant;
pub mod scenario;
pub mod scenario_nmpc;

pub use controller::{
    ControllerSettings, FallbackReason, FirstPlanReport, InitialGuess, NmpcController, SolveMode,
    StepOutcome, StepReport,
};
pub use discretisation::{rk4, rk4_with_sensitivities, Discretised};
pub use error::{LqrError, NmpcError, OcpError};
pub use problem::{Bounds, OcpDefinition, Softening, StateBound, TerminalCost};
pub use qp::{QpForm, QpSettings, QpStatus};
pub use sqp::{SqpReport, SqpSettings, SqpSolver, SqpStatus};
