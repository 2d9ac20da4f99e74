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
//! reference ([`lqr`]).
//!
//! # Solution method
//!
//! Multiple shooting: states and moves are decision variables and continuity is an equality
//! constraint. Gauss-Newton SQP: the cost is an exact quadratic, so the QP Hessian is the
//! cost's (constant); only the dynamics are linearised, with exact RK4 sensitivities
//! ([`discretisation`]) from the generated Jacobians. The QP ([`qp`]) is built once with its
//! full sparsity pattern and updated in place in Clarabel (presolve off, structural zeros
//! kept); it is solved either sparse or condensed (states eliminated, [`QpForm`]), the two
//! giving the same step and multipliers. Three modes ([`SolveMode`]): the real-time iteration
//! (`prepare` before the measurement, `feedback` after it: one QP), SQP to convergence (KKT
//! residual tolerance, iteration cap, L1-merit backtracking line search), and the default
//! advanced-step RTI (SQP to convergence on the *predicted* state in the preparation, one QP
//! in the feedback). The [`controller`] adds warm starts by shifting, angle-branch handling,
//! a safe fallback input and a per-step report.
//!
//! # Defaults and why
//!
//! [`OcpDefinition::furuta_default`]: `Ts = 0.05 s`, `Hp = Hc = 10`, `Q = Q3`, `R = 0.01` on
//! `du`, `|u| <= 0.35 N m`, the LQR cost-to-go at the upright point as terminal cost, 2 RK4
//! substeps per interval. [`OcpDefinition::seed_exact`]: the seed's `Hc = 2` without terminal
//! cost, which stays near the bottom (a test shows it).
//!
//! - *Terminal cost*: without it no `Hp = 10` controller swings up (the seed's settings settle
//!   in a local minimum at the bottom).
//! - *Advanced-step RTI, not plain RTI*: from hanging at rest, Gauss-Newton on the `Hp = 10`
//!   problem converges to a "swing up later" stationary point whose end state looks cheap to
//!   the terminal cost; plain RTI follows that branch and never swings up (4 of 30 random
//!   starts). SQP to convergence leaves it when it disappears and swings up from every start
//!   tried (30 of 30); the advanced-step variant has the same closed loop with a one-QP
//!   feedback. See `examples/compare_modes.rs`.
//! - *2 substeps*: in closed loop 1, 2 and 4 substeps all swing up from every start tried;
//!   2 give the same settle times as 4 (1.10 s from rest, 1.35 s worst of 30 random starts) at
//!   half the linearisation cost, while 1 is a little slower (1.15 s, 1.40 s). Along a
//!   swing-up the worst one-step prediction error over 50 ms is 3.4e-2 with 1 substep, 8.9e-4
//!   with 2 and 3.8e-5 with 4 (`examples/rk4_accuracy.rs`): with 1 the model the controller
//!   optimises is visibly not the plant's, with 2 the error is below the seed's sensor noise
//!   (0.01).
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
#![warn(missing_docs)]
#![forbid(unsafe_code)]
// Index loops over small fixed-size blocks read like the math (A[i][j], rows/columns at once).
#![allow(clippy::needless_range_loop)]

mod condensed;
pub mod controller;
pub mod discretisation;
pub mod error;
pub mod lqr;
pub mod problem;
pub mod qp;
pub mod sqp;

pub use controller::{
    ControllerSettings, FallbackReason, NmpcController, SolveMode, StepOutcome, StepReport,
};
pub use discretisation::{rk4, rk4_with_sensitivities, Discretised};
pub use error::{LqrError, NmpcError, OcpError};
pub use problem::{Bounds, OcpDefinition, Softening, StateBound, TerminalCost};
pub use qp::{QpForm, QpSettings, QpStatus};
pub use sqp::{SqpReport, SqpSettings, SqpSolver, SqpStatus};
