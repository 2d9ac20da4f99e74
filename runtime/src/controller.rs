//! The closed-loop controller around [`SqpSolver`]: first-call initialisation, warm start by
//! shifting, angle branches, a safe fallback, and a per-step report.
//!
//! Per sample, call [`NmpcController::step`] with the measured state; it returns a
//! [`StepReport`] whose `input` is always finite and within the input bounds. In the
//! real-time-iteration mode the step is `feedback` (the short part, after the measurement)
//! followed by shifting and `prepare` for the next sample; the two are timed separately.

use crate::error::NmpcError;
use crate::problem::OcpDefinition;
use crate::qp::QpStatus;
use crate::sqp::{SqpSettings, SqpSolver, SqpStatus};
use generated::Model;
use std::time::{Duration, Instant};

/// Which solve runs at each sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolveMode {
    /// Real-time iteration: one QP per sample, linearised before the measurement.
    RealTimeIteration,
    /// SQP to convergence at every sample.
    SqpToConvergence,
    /// Advanced-step real-time iteration: the preparation runs SQP to convergence for the
    /// *predicted* next state (the shifted plan's `x(0)`) and linearises there; the feedback is
    /// one QP, as in RTI. Closed-loop behaviour of SQP to convergence with RTI's feedback
    /// latency.
    AdvancedStep,
}

/// Controller settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerSettings {
    /// RTI (default) or SQP to convergence.
    pub mode: SolveMode,
    /// SQP loop and QP settings.
    pub sqp: SqpSettings,
    /// SQP iteration cap of the first call (forward rollout, then SQP).
    pub initial_sqp_iterations: usize,
    /// State components that are angles (`2 pi`-periodic): measurements are taken on the branch
    /// nearest the prediction, and the reference on the branch nearest the state.
    pub angle_states: Vec<usize>,
    /// Warm start by shifting the previous solution one sample (otherwise it is reused as is).
    pub shift_warm_start: bool,
    /// The reference branch of an angle changes only once the state is farther than
    /// `pi + hysteresis` from it (so that it does not flip at the bottom).
    pub branch_hysteresis: f64,
}

impl ControllerSettings {
    /// The Furuta defaults: plain real-time iteration (one QP per sample, as acados's SQP-RTI),
    /// a first call of up to 30 SQP iterations from a rollout, `theta1` (index 2) is an angle,
    /// hysteresis 0.3 rad.
    ///
    /// Plain RTI swings up with the default OCP because its terminal cost is the LQR
    /// cost-to-go times [`OcpDefinition::TERMINAL_SCALE`]: with the exact cost-to-go (factor 1)
    /// every `Hp = 10` plan that Gauss-Newton reaches from hanging at rest is a "swing up
    /// later" stationary point (the quadratic cost-to-go, extrapolated far from the upright,
    /// prices an end state 1.8 rad short of it with a fast arm at a fraction of its true cost),
    /// and no solve mode leaves it for Q1 or Q2.
    pub fn furuta() -> Self {
        ControllerSettings {
            mode: SolveMode::RealTimeIteration,
            sqp: SqpSettings::default(),
            initial_sqp_iterations: 30,
            angle_states: vec![2],
            shift_warm_start: true,
            branch_hysteresis: 0.3,
        }
    }
}

/// Why the controller applied a fallback input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FallbackReason {
    /// The measurement had a NaN or infinity.
    NonFiniteMeasurement,
    /// The QP failed (infeasible, iteration limit, numerical trouble).
    QpFailed(QpStatus),
    /// A NaN or infinity appeared in the solve.
    NonFiniteSolution,
}

/// The outcome of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepOutcome {
    /// The input comes from this step's solve.
    Solved,
    /// The input is the previous plan's next input, clamped to the bounds, because the solve
    /// failed or was not attempted.
    Fallback(FallbackReason),
}

/// What one step returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport<const NU: usize> {
    /// The input to apply: always finite and within the input bounds.
    pub input: [f64; NU],
    /// Solved or fallback, and why.
    pub outcome: StepOutcome,
    /// The SQP/RTI status of this step's solve.
    pub sqp_status: SqpStatus,
    /// SQP iterations (QPs) this step.
    pub sqp_iterations: usize,
    /// Interior-point iterations this step.
    pub qp_iterations: u32,
    /// KKT residual of the last QP's linearisation point.
    pub kkt_residual: f64,
    /// Cost of the plan.
    pub cost: f64,
    /// Time from the measurement to the input (feedback, or the whole SQP solve).
    pub feedback_time: Duration,
    /// Time of the preparation for the next sample (shift + linearisation; RTI only).
    pub prepare_time: Duration,
    /// Consecutive steps that ended in a fallback (0 when solved).
    pub consecutive_fallbacks: usize,
}

/// The NMPC controller.
pub struct NmpcController<M, const NX: usize, const NU: usize, const ND: usize> {
    solver: SqpSolver<M, NX, NU, ND>,
    settings: ControllerSettings,
    initialised: bool,
    u_prev: [f64; NU],
    plan: Vec<[f64; NU]>,
    plan_age: usize,
    has_plan: bool,
}

impl<M, const NX: usize, const NU: usize, const ND: usize> NmpcController<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    /// Builds the solver (validating the OCP, computing the LQR terminal cost if asked).
    pub fn new(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: ControllerSettings,
    ) -> Result<Self, NmpcError> {
        for &k in &settings.angle_states {
            if k >= NX {
                return Err(crate::error::OcpError::StateIndex { index: k, nx: NX }.into());
            }
        }
        let hp = ocp.prediction_horizon;
        let solver = SqpSolver::new(model, ocp, settings.sqp)?;
        Ok(NmpcController {
            solver,
            settings,
            initialised: false,
            u_prev: [0.0; NU],
            plan: vec![[0.0; NU]; hp],
            plan_age: 0,
            has_plan: false,
        })
    }

    /// The solver (predicted trajectory, moves, OCP).
    pub fn solver(&self) -> &SqpSolver<M, NX, NU, ND> {
        &self.solver
    }

    /// Mutable solver access (e.g. to set a reference trajectory or a disturbance estimate).
    pub fn solver_mut(&mut self) -> &mut SqpSolver<M, NX, NU, ND> {
        &mut self.solver
    }

    /// The predicted states of the current plan (after the last step: `x(0)` is the
    /// measurement of that step, on the unwound angle branch).
    ///
    /// Note that in RTI mode the plan is shifted after the step, so this is the prediction
    /// for the next sample onwards.
    pub fn predicted_states(&self) -> &[[f64; NX]] {
        self.solver.states()
    }

    /// The planned inputs `u(0..Hp)` of the last successful step.
    pub fn planned_inputs(&self) -> &[[f64; NU]] {
        &self.plan
    }

    /// The input applied last.
    pub fn previous_input(&self) -> [f64; NU] {
        self.u_prev
    }

    /// Forgets the warm start (the next step initialises from a rollout).
    pub fn reset(&mut self) {
        self.initialised = false;
        self.has_plan = false;
    }

    /// Clamps `u` to the input bounds and to the rate bounds around the last input.
    fn clamp(&self, u: [f64; NU]) -> [f64; NU] {
        let ocp = self.solver.ocp();
        let mut u = u;
        for m in 0..NU {
            if !u[m].is_finite() {
                u[m] = self.u_prev[m];
            }
            if let Some(r) = &ocp.input_rate_bounds {
                u[m] = u[m].clamp(self.u_prev[m] + r.lower[m], self.u_prev[m] + r.upper[m]);
            }
            if let Some(b) = &ocp.input_bounds {
                u[m] = u[m].clamp(b.lower[m], b.upper[m]);
            }
            if !u[m].is_finite() {
                u[m] = 0.0;
            }
        }
        u
    }

    fn fallback(
        &mut self,
        reason: FallbackReason,
        sqp: Option<crate::sqp::SqpReport>,
        t0: Instant,
    ) -> StepReport<NU> {
        let hp = self.plan.len();
        let candidate = if self.has_plan {
            self.plan[(self.plan_age + 1).min(hp - 1)]
        } else {
            self.u_prev
        };
        self.plan_age += 1;
        let input = self.clamp(candidate);
        self.u_prev = input;
        let feedback_time = t0.elapsed();
        StepReport {
            input,
            outcome: StepOutcome::Fallback(reason),
            sqp_status: sqp.map_or(SqpStatus::NonFinite, |r| r.status),
            sqp_iterations: sqp.map_or(0, |r| r.sqp_iterations),
            qp_iterations: sqp.map_or(0, |r| r.qp_iterations),
            kkt_residual: sqp.map_or(f64::NAN, |r| r.kkt_residual),
            cost: sqp.map_or(f64::NAN, |r| r.cost),
            feedback_time,
            prepare_time: Duration::ZERO,
            consecutive_fallbacks: self.plan_age,
        }
    }

    /// The preparation for the next sample (after the shift).
    fn prepare_next(&mut self) {
        match self.settings.mode {
            SolveMode::RealTimeIteration => self.solver.prepare(),
            SolveMode::AdvancedStep => {
                let predicted = self.solver.states()[0];
                let _ = self.solver.solve(&predicted);
                self.solver.prepare();
            }
            SolveMode::SqpToConvergence => {}
        }
    }

    /// Moves angle `k` of `x` onto the branch nearest `near`.
    fn nearest_branch(x: f64, near: f64) -> f64 {
        let two_pi = 2.0 * core::f64::consts::PI;
        x - two_pi * ((x - near) / two_pi).round()
    }

    /// Re-chooses the reference branch of each angle from the predicted `x(0)`.
    fn update_reference_branches(&mut self) {
        let x0 = self.solver.states()[0];
        for &k in &self.settings.angle_states {
            let r = self.solver.reference()[0][k];
            let dist = (x0[k] - r).abs();
            if dist > core::f64::consts::PI + self.settings.branch_hysteresis {
                let target = Self::nearest_branch(r, x0[k]);
                self.solver.shift_reference_component(k, target - r);
            }
        }
    }

    /// One control step for the measured state `x_meas`. Never panics; on any failure the
    /// report says so and the input is the previous plan's next input clamped to the bounds.
    pub fn step(&mut self, x_meas: &[f64; NX]) -> StepReport<NU> {
        let t0 = Instant::now();
        if x_meas.iter().any(|v| !v.is_finite()) {
            let report = self.fallback(FallbackReason::NonFiniteMeasurement, None, t0);
            if self.initialised {
                self.solver.set_previous_input(&report.input);
                if self.settings.shift_warm_start {
                    self.solver.shift();
                }
            }
            return report;
        }
        let mut x = *x_meas;
        if !self.initialised || !self.solver.iterate_is_finite() {
            // Angles: the measurement's own branch; reference on the branch nearest it.
            self.solver.set_previous_input(&self.u_prev);
            self.solver.initialise(&x, &self.u_prev);
            self.update_reference_branches();
            let saved = self.solver.settings.max_iterations;
            self.solver.settings.max_iterations = self.settings.initial_sqp_iterations;
            let report = self.solver.solve(&x);
            self.solver.settings.max_iterations = saved;
            return self.finish(report, t0, true);
        }
        // Angles: the measurement on the branch nearest the prediction.
        let pred = self.solver.states()[0];
        for &k in &self.settings.angle_states {
            x[k] = Self::nearest_branch(x[k], pred[k]);
        }
        let report = match self.settings.mode {
            SolveMode::RealTimeIteration | SolveMode::AdvancedStep => self.solver.feedback(&x),
            SolveMode::SqpToConvergence => self.solver.solve(&x),
        };
        self.finish(report, t0, false)
    }

    fn finish(
        &mut self,
        report: crate::sqp::SqpReport,
        t0: Instant,
        first: bool,
    ) -> StepReport<NU> {
        if !report.status.is_usable() || !self.solver.iterate_is_finite() {
            let reason = match report.status {
                SqpStatus::QpFailed(s) => FallbackReason::QpFailed(s),
                _ => FallbackReason::NonFiniteSolution,
            };
            let out = self.fallback(reason, Some(report), t0);
            if !self.solver.iterate_is_finite() || first {
                self.initialised = false;
            } else {
                let t1 = Instant::now();
                self.solver.set_previous_input(&out.input);
                if self.settings.shift_warm_start {
                    self.solver.shift();
                }
                self.update_reference_branches();
                self.prepare_next();
                return StepReport {
                    prepare_time: t1.elapsed(),
                    ..out
                };
            }
            return out;
        }
        self.initialised = true;
        for (i, p) in self.plan.iter_mut().enumerate() {
            *p = self.solver.input(i);
        }
        self.has_plan = true;
        self.plan_age = 0;
        let input = self.clamp(self.plan[0]);
        self.u_prev = input;
        let feedback_time = t0.elapsed();
        let t1 = Instant::now();
        self.solver.set_previous_input(&input);
        if self.settings.shift_warm_start {
            self.solver.shift();
        }
        self.update_reference_branches();
        self.prepare_next();
        StepReport {
            input,
            outcome: StepOutcome::Solved,
            sqp_status: report.status,
            sqp_iterations: report.sqp_iterations,
            qp_iterations: report.qp_iterations,
            kkt_residual: report.kkt_residual,
            cost: report.cost,
            feedback_time,
            prepare_time: t1.elapsed(),
            consecutive_fallbacks: 0,
        }
    }
}
