//! Runtime of `furuta`: RK4 with exact sensitivities and a multiple-shooting Gauss-Newton NMPC
//! (active-set and Clarabel QPs), `no_std` + `alloc` without its default features.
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
//! \\(N\\) substeps), \\(u_i = v_{b(i)}\\) (move blocking, [`ControlHorizon`]: for a scalar
//! \\(H_c\\), \\(b(i) = \min(i, H_c-1)\\), MATLAB's blocks \\(1, \dots, 1, H_p - H_c + 1\\);
//! for block lengths, \\(b(i)\\) is the block holding stage \\(i\\)), \\(v_{-1} = u_{-1}\\),
//! \\(\underline u \le v_j \le \overline u\\), \\(\underline{\Delta u} \le v_j - v_{j-1} \le
//! \overline{\Delta u}\\), and for each state bound on stages \\(1..H_p\\):
//! hard \\(\underline x \le x_{i,k} \le \overline x\\) or soft
//! \\(\underline x - s_{i,b} \le x_{i,k} \le \overline x + s_{i,b}\\), \\(s_{i,b} \ge 0\\).
//! Without a terminal cost, \\(\ell_T = \lVert x_{H_p} - r_{H_p}\rVert_Q^2\\) (the seed);
//! with one, \\(\ell_T = z^\top P z\\), \\(z = [x_{H_p} - r_{H_p};\ u_{H_p-1} - u_{\mathrm{ref}}]\\),
//! where `P` is given or is the discrete LQR cost-to-go of the move-penalised problem at the
//! reference ([`lqr`]), optionally times a factor `lambda` ([`TerminalCost::ScaledLqr`]); or
//! (the default, [`TerminalCost::LqrPlusStage`]) \(\ell_T = \lVert x_{H_p} - r_{H_p}\rVert_Q^2 +
//! z^\top P z\), the stage cost kept and the cost-to-go added, as CasADi and acados
//! formulations write it.
//!
//! # Solution method
//!
//! Multiple shooting: states and moves are decision variables and continuity is an equality
//! constraint. Gauss-Newton SQP: the cost is an exact quadratic (plus, when the OCP has
//! output terms, Gauss-Newton terms `2 w J'J` from the outputs' exact Jacobians, rewritten at
//! each linearisation), so the QP Hessian is the cost's; only the dynamics are linearised, with exact RK4 sensitivities
//! ([`discretisation`]) from the generated Jacobians. The QP ([`qp`]) is built once with its
//! full sparsity pattern and updated in place. It is condensed (states eliminated, the
//! Hessian and the condensed rows in the preparation, with what the active-set methods take
//! from them alone: checks, row spans, the reduced QP of the soft bounds' slacks and its
//! factorisation) and solved exactly by an active-set method (a primal one for
//! input bounds only, Goldfarb-Idnani's dual one for rate, hard and soft state bounds, the
//! slacks of soft bounds as condensed variables); Clarabel, sparse or condensed ([`QpForm`]),
//! is the fallback for a degenerate active set and for soft bounds without a quadratic slack
//! weight, the forms giving the same step and multipliers (`QpSettings::condensed_box = false`
//! forces Clarabel everywhere). Three modes ([`SolveMode`]): the real-time iteration (`prepare`
//! before the measurement, `feedback` after it: one QP, the default), SQP to convergence (KKT
//! residual tolerance, iteration cap, L1-merit backtracking line search), and advanced-step
//! RTI (SQP to convergence on the *predicted* state in the preparation, one QP in the
//! feedback).
//!
//! # Long horizons: the Riccati path
//!
//! From `Hp >= 25` ([`QpSettings::riccati_min_horizon`]) a QP whose only inequalities are input
//! bounds is not condensed: a stagewise method on the sparse QP solves it (a QP with other rows
//! keeps the condensed active set first and has the stagewise method as its fallback, before
//! Clarabel; [`QpSettings::riccati_all_rows`] puts it first for those too), the
//! states kept as variables and the Newton systems
//! solved by a Riccati recursion over the stages (HPIPM's approach), `O(Hp)` per iteration:
//! first a primal active-set method on the input bounds with every slack at zero (warm-started
//! from the bounds the shifted iterate is on: one Riccati factorisation per RTI step along a
//! swing-up), which is the solution when every other row holds there; else (a violated rate,
//! state or output row, or a stall) Mehrotra's predictor-corrector interior-point method with
//! the inequality rows of each stage in that stage's Newton block. Every feature of the OCP runs on it (move blocking, terminal cost,
//! output terms, soft bounds with or without a quadratic slack weight); a QP it cannot solve
//! goes to Clarabel on the sparse QP (without the `clarabel` feature: its status is the
//! step's). Which comes first for QPs with rate, state or output rows depends on the QP
//! (`furuta simulate`, one pinned core each, load 1.3-1.9, median / p99 / max): the cart-pole
//! scenario (Hp = 40, soft track bound, 40 moves and 40 slacks) runs 44-70 / 505-598 /
//! 538-647 us with the stagewise methods first and 82-85 / 507-548 / 703-732 us with the
//! condensed active set first, the same swing-up; its scenario asks for them
//! (`qp_method = "riccati"`). But 6.6 at Hp = Hc = 30 with a rate bound |du| <= 0.05 runs
//! 68 / 3180 / 3573 us with them first against 94 / 218 / 239 us (the rate rows active along
//! the swing-up: the interior-point method at every step, three steps of 3.2-3.6 ms),
//! and at Hp = 40, Hc = 5 with a rate bound 270 / 405 / 473 against 48 / 100 / 176 us (five
//! condensed moves), so the default keeps the condensed active set first there. The threshold is where the two cost the same: instructions per RTI controller
//! step with `Hp = Hc` on the Furuta swing-up (`examples/icount_probe.rs rti_hp{H}_{path}`)
//! are 169 k / 221 k (condensed / Riccati) at `Hp = 10`, 376 k / 392 k at 20, 685 k / 572 k
//! at 30, and 765 k at 40, 1.50 M at 80 on the Riccati path (linear); the condensed path grows
//! as `Hp^2` to condense and `Hp^3` to factorise, and from `Hp` about 35 its condensed Hessian
//! (sensitivities of the unstable pendulum over 2 s) is no longer numerically positive
//! definite, so its active set hands the QP to Clarabel, which fails on most of them
//! (`examples/horizon_profile.rs`: 171 of 195 RTI steps at `Hp = 40` along a swing-up). The [`controller`] adds warm starts by shifting, angle-branch handling, a safe
//! fallback input and a per-step report.
//!
//! # Defaults and why
//!
//! [`OcpDefinition::furuta_default`]: `Ts = 0.05 s`, `Hp = Hc = 10`, `Q = Q3`, `R = 0.01`,
//! `|u| <= 0.35 N m`, the LQR cost-to-go added to the stage cost at `Hp`
//! ([`TerminalCost::LqrPlusStage`] with factor 1), 2 RK4 substeps per interval.
//! [`ControllerSettings::furuta`]: a first plan ([`NmpcController::warm_up`]) by SQP to
//! convergence with full Gauss-Newton steps from several initial guesses (again with the
//! L1-merit line search if none gives a usable plan so: `FirstPlanReport::line_search_retry`),
//! then plain
//! real-time iteration (one QP per sample). [`OcpDefinition::seed_exact`]: the seed's `Hc = 2`
//! without terminal cost.
//!
//! Measured in closed loop on the seed's scenarios (full-model plant; `cargo run --release
//! --example quality` in the root package; t_up / settle = first sample after which |theta1 - pi| stays
//! below 0.1 / 0.05 rad):
//!
//! | terminal cost | first plan | 6.3-q3 t_up / settle | 6.3-q2 | 6.2 | near-upright starts caught |
//! |---|---|---|---|---|---|
//! | cost-to-go x 2 in place of `Q` (earlier default) | line search, 30 iterations | 0.65 / 1.15 s | 0.70 / 1.15 | 0.70 / 0.75 | 2 of 11 |
//! | cost-to-go x 2 in place of `Q` | full steps, converged, 2 guesses | 0.50 / 1.00 | 0.55 / 1.00 | 0.60 / 0.65 | 11 of 11 |
//! | `P + Q` | line search, converged | 1.35 / 1.40 | 1.55 / 2.00 | 0.60 / 0.65 | |
//! | **`P + Q` (default)** | **full steps, converged, 2 guesses** | **0.50 / 0.95** | **0.55 / 0.90** | **0.60 / 0.65** | **11 of 11** |
//! | cost-to-go x 1 in place of `Q` | full steps, converged | 0.55 / 0.95 | 0.55 / 0.90 | never | |
//!
//! - *Terminal cost*: without one no `Hp = 10` controller swings up (the seed's settings
//!   settle in a local minimum at the bottom). With the cost-to-go in place of the stage cost
//!   at `Hp`, factor 1 stays at the bottom with Q1 (the quadratic cost-to-go, extrapolated far
//!   from the upright, prices an end state short of it with a fast arm at a fraction of its
//!   true cost); keeping the stage cost and adding `P` works with factor 1, so there is no
//!   tuned factor, and it is the formulation of the CasADi reference, whose figures it
//!   reproduces.
//! - *First plan*: the L1-merit line search hurts there: from a rollout far from the optimum
//!   it rejects the long steps that leave the rollout, so the plan stays near the falling
//!   zero-input rollout (a pendulum held 0.2-0.5 rad from upright was dropped, the swing-up
//!   started late); full Gauss-Newton steps converge in 20-250 iterations. The rollout of the
//!   saturated LQR policy is the second candidate, the one chosen near upright. The line
//!   search stays on for [`SolveMode::SqpToConvergence`] steps after the first.
//! - *Dead time* ([`ControllerSettings::delay`]): the state is predicted over it with the
//!   inputs already sent; 20, 30 and 50 ms then give the no-delay swing-up (0.50 s).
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
//! A reference or disturbance estimate that changes every sample: given to the solver before
//! [`NmpcController::step`] ([`SqpSolver::set_reference`], [`SqpSolver::set_disturbance`]),
//! it moves the prepared QP (the gradient exactly, the defects to first order), so the step
//! stays one QP. Where it cannot ([`SqpSolver::reference_moves_prepared_qp`],
//! [`SqpSolver::disturbance_moves_prepared_qp`]: prediction feedback or output cost terms for
//! the reference, output bounds at interior points for the disturbance), give it with
//! [`NmpcController::step_then`] instead: it goes into the step's preparation and acts from
//! the next step, and the step does not linearise the horizon twice
//! ([`SqpSolver::linearisations`] counts).
//!
//! # Features
//!
//! Both default; with neither the crate is `#![no_std]` and needs only `alloc` (a global
//! allocator): every buffer is allocated in the constructors, and a control step allocates
//! nothing (`examples/alloc_probe.rs` counts it under valgrind's dhat, in both builds).
//!
//! - `std`: the platform's `f64` math (`sqrt`, `floor`, `ceil`, `round`; without it `libm`'s,
//!   which may differ in the last bit) and `std::time::Instant` for the times of
//!   [`StepReport`] and [`FirstPlanReport`]. Without it the times come from
//!   [`ControllerSettings::clock`] (a `fn() -> u64` of nanoseconds the caller passes, e.g. a
//!   timer counter), and are zero when none is given. Also switches on `std` in `nalgebra`,
//!   `thiserror` and `generated`.
//! - `clarabel` (implies `std`: Clarabel needs it): the Clarabel interior-point back end, the
//!   sparse and condensed [`QpForm`]s. It is what solves QPs with soft state bounds whose
//!   slack has no quadratic weight, QPs with `QpSettings::condensed_box = false`, and, as a
//!   second method, a QP on which the active-set method stops at its iteration cap or a
//!   degenerate active set. Without it every QP goes to the active-set methods (soft bounds
//!   with a quadratic slack weight included, the default): an OCP with a purely linear soft
//!   penalty, or `condensed_box = false`, is refused at construction
//!   ([`NmpcError::NeedsClarabel`]), the
//!   [`QpForm`] setting has no effect, and an active-set failure is reported as the step's QP
//!   status (the controller then applies its fallback input) instead of being retried.
//!
//! `cargo build -p runtime --no-default-features` and `cargo test -p runtime
//! --no-default-features` run in CI (the tests that compare against Clarabel need `clarabel`
//! and run in the default build), and `runtime/no_std_check` (a `no_std` crate
//! with its own panic handler, which fails to build if anything in the graph links `std`)
//! proves that the build is really `no_std`. The models of the tests come from `generated`'s
//! default features; the crate itself uses only its `Model` trait.
//!
//! # What is not here
//!
//! This crate is the controller and only the controller: the OCP, its discretisation, the
//! condensing and the QP solvers, SQP/RTI, the controller, LQR and the [`estimator`]. The
//! simulator around it (plant, scenario files, closed and open loop, logs, metrics) is the
//! root package `furuta`, which depends on this one and never the other way.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]
#![forbid(unsafe_code)]
// Index loops over small fixed-size blocks read like the math (A[i][j], rows/columns at once).
#![allow(clippy::needless_range_loop)]

extern crate alloc;

mod active_set;
#[cfg(feature = "clarabel")]
mod condensed;
mod condensing;
pub mod controller;
#[cfg(not(feature = "clarabel"))]
mod csc;
pub mod discretisation;
pub mod error;
pub mod estimator;
mod feedback;
pub mod lqr;
mod math;
pub mod outputs;
pub mod problem;
pub mod qp;
mod qp_status;
mod riccati;
pub mod sqp;

pub use active_set::cholesky_solve;
pub use controller::{
    Clock, ControllerSettings, FallbackReason, FirstPlanReport, InitialGuess, NmpcController,
    SolveMode, StepOutcome, StepReport,
};
pub use discretisation::{
    rk4, rk4_with_sensitivities, rk4_with_state_input_sensitivities,
    rk4_with_state_input_sensitivities_at_points, Discretised, StateInputSensitivities,
};
pub use error::{LqrError, NmpcError, OcpError};
pub use outputs::OutputEval;
pub use problem::{
    Bounds, ControlHorizon, EnergyPump, FeedbackGain, OcpDefinition, OutputBound, OutputCost,
    OutputStages, OutputTerms, PredictionFeedback, Softening, StateBound, TerminalCost,
};
pub use qp::{QpForm, QpSettings, QpStatus};
pub use sqp::{SqpReport, SqpSettings, SqpSolver, SqpStatus};
