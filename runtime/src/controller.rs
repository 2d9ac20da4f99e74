//! The closed-loop controller around [`SqpSolver`]: first-call initialisation, warm start by
//! shifting, angle branches, a safe fallback, and a per-step report.
//!
//! Per sample, call [`NmpcController::step`] with the measured state; it returns a
//! [`StepReport`] whose `input` is always finite and within the input bounds. In the
//! real-time-iteration mode the step is `feedback` (the short part, after the measurement)
//! followed by shifting and `prepare` for the next sample; the two are timed separately.

use crate::discretisation::rk4;
use crate::error::NmpcError;
use crate::math;
use crate::problem::OcpDefinition;
use crate::qp::QpStatus;
use crate::sqp::{SqpSettings, SqpSolver, SqpStatus};
use alloc::vec;
use alloc::vec::Vec;
use core::time::Duration;
use generated::Model;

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

/// A candidate initial guess of the first plan (see [`NmpcController::warm_up`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitialGuess {
    /// A rollout from the measurement holding the last applied input (zero at the start).
    HoldInput,
    /// A rollout of the saturated LQR policy `u = clamp(u_ref - K (x - r))` (the 4-state
    /// regulator at the reference, `R` on `u`): right near the reference, where the
    /// hold-input rollout falls away from it.
    SaturatedLqr,
    /// The controller's current (shifted) plan, when it has a finite one: after a fallback.
    ShiftedPlan,
}

/// Controller settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerSettings {
    /// RTI (default) or SQP to convergence.
    pub mode: SolveMode,
    /// SQP loop and QP settings.
    pub sqp: SqpSettings,
    /// SQP iteration cap of the first plan, per candidate initial guess.
    pub initial_sqp_iterations: usize,
    /// Whether the first plan's SQP backtracks on the L1 merit function. Off by default:
    /// from a rollout far from the optimum the merit function rejects the long steps that
    /// leave the rollout (a pendulum held near upright is dropped, the swing-up starts late),
    /// while full Gauss-Newton steps converge (see the crate docs for the measurements).
    pub initial_line_search: bool,
    /// The candidate initial guesses of the first plan, tried in order; the converged plan of
    /// lowest cost is kept (an unconverged one only if none converged).
    pub initial_guesses: Vec<InitialGuess>,
    /// SQP iterations, over all candidates, of a re-initialisation inside
    /// [`NmpcController::step`] (after a fallback), so that such a step stays within about
    /// 1 ms (an iteration is 10-20 us). [`NmpcController::warm_up`], and a first step without
    /// a warm-up, make the first plan whole.
    pub step_iteration_budget: usize,
    /// Dead time \[s\] from the instant a measurement describes to the instant the input
    /// computed from it takes effect (transport, computation, actuation). The controller
    /// predicts the state over it with the model and the inputs already sent (each held one
    /// sample, the newest ending when the new input takes effect), then optimises from the
    /// predicted state. `0` <= delay <= [`ControllerSettings::MAX_DELAY_SAMPLES`] samples.
    pub delay: f64,
    /// State components that are angles (`2 pi`-periodic): measurements are taken on the branch
    /// nearest the prediction, and the reference on the branch nearest the state.
    pub angle_states: Vec<usize>,
    /// Warm start by shifting the previous solution one sample (otherwise it is reused as is).
    pub shift_warm_start: bool,
    /// The reference branch of an angle changes only once the state is farther than
    /// `pi + hysteresis` from it (so that it does not flip at the bottom).
    pub branch_hysteresis: f64,
    /// A monotonic clock, in nanoseconds from any fixed origin, for the times of
    /// [`StepReport`] and [`FirstPlanReport`] (an embedded target passes its cycle or timer
    /// counter scaled to ns). `None` (the default): `std::time::Instant` with the `std`
    /// feature; without `std` there is then no clock and every reported time is zero. A clock
    /// that runs backwards gives zero.
    pub clock: Option<Clock>,
}

/// A monotonic clock for [`ControllerSettings::clock`]: a function returning nanoseconds from
/// any fixed origin. Two clocks compare equal when they are the same function pointer.
#[derive(Clone, Copy, Debug)]
pub struct Clock(pub fn() -> u64);

impl PartialEq for Clock {
    fn eq(&self, other: &Self) -> bool {
        core::ptr::fn_addr_eq(self.0, other.0)
    }
}

impl ControllerSettings {
    /// The longest dead time, in samples, that [`ControllerSettings::delay`] accepts.
    pub const MAX_DELAY_SAMPLES: f64 = 20.0;

    /// The Furuta defaults: a first plan by SQP to convergence (full Gauss-Newton steps, up to
    /// 200 iterations per candidate) from the hold-input rollout, the saturated-LQR rollout and,
    /// after a fallback, the shifted plan; then plain real-time iteration (one QP per sample, as
    /// acados's SQP-RTI); `theta1` (index 2) is an angle, hysteresis 0.3 rad; no dead time.
    /// See the crate docs for the measurements behind each choice.
    pub fn furuta() -> Self {
        ControllerSettings {
            mode: SolveMode::RealTimeIteration,
            sqp: SqpSettings::default(),
            initial_sqp_iterations: 200,
            initial_line_search: false,
            initial_guesses: vec![
                InitialGuess::HoldInput,
                InitialGuess::SaturatedLqr,
                InitialGuess::ShiftedPlan,
            ],
            step_iteration_budget: 60,
            delay: 0.0,
            angle_states: vec![2],
            shift_warm_start: true,
            branch_hysteresis: 0.3,
            clock: None,
        }
    }
}

/// A started time measurement: the caller's clock ([`ControllerSettings::clock`]), else
/// `std::time::Instant`, else (without `std`) none.
#[derive(Clone, Copy)]
enum Stopwatch {
    Clock(Clock, u64),
    #[cfg(feature = "std")]
    Std(std::time::Instant),
    #[cfg(not(feature = "std"))]
    Off,
}

impl Stopwatch {
    fn start(clock: Option<Clock>) -> Self {
        match clock {
            Some(clock) => Stopwatch::Clock(clock, (clock.0)()),
            #[cfg(feature = "std")]
            None => Stopwatch::Std(std::time::Instant::now()),
            #[cfg(not(feature = "std"))]
            None => Stopwatch::Off,
        }
    }

    fn elapsed(&self) -> Duration {
        match *self {
            Stopwatch::Clock(clock, t0) => Duration::from_nanos((clock.0)().saturating_sub(t0)),
            #[cfg(feature = "std")]
            Stopwatch::Std(t0) => t0.elapsed(),
            #[cfg(not(feature = "std"))]
            Stopwatch::Off => Duration::ZERO,
        }
    }
}

/// A dead time as whole samples and the rest: `delay = whole * ts + part`, `0 <= part < ts`
/// (up to round-off). The controller's prediction over the delay and the simulator's delayed
/// estimator (the simulator's `closed_loop::AppliedInputs`) both split it so.
pub fn dead_time_split(delay: f64, ts: f64) -> (usize, f64) {
    let whole = math::floor(delay / ts) as usize;
    (whole, delay - whole as f64 * ts)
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
    /// The input is the previous plan's next input (once the plan is used up, the input
    /// reference), clamped to the rate and input bounds, because the solve failed or was not
    /// attempted.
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
    /// `K` of the saturated-LQR initial guess (NU x NX), if it could be computed.
    gain: Option<Vec<f64>>,
    /// Workspace of the first plan: the best candidate so far, and the plan before it.
    best_xs: Vec<[f64; NX]>,
    best_vs: Vec<[f64; NU]>,
    saved_xs: Vec<[f64; NX]>,
    saved_vs: Vec<[f64; NU]>,
    guess_xs: Vec<[f64; NX]>,
    guess_vs: Vec<[f64; NU]>,
    /// The inputs sent, newest first (for the dead-time prediction).
    sent: Vec<[f64; NU]>,
    last_first_plan: Option<FirstPlanReport>,
}

/// How the first plan was made (by [`NmpcController::warm_up`], or by a step that had to
/// initialise).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstPlanReport {
    /// The chosen candidate.
    pub chosen: InitialGuess,
    /// Candidates tried.
    pub candidates: usize,
    /// Candidates whose SQP converged.
    pub converged: usize,
    /// SQP iterations over all candidates.
    pub sqp_iterations: usize,
    /// The chosen plan's solve.
    pub report: crate::sqp::SqpReport,
    /// Whether the candidates were solved again with the L1-merit line search, because none
    /// gave a usable plan with full steps ([`ControllerSettings::initial_line_search`] off).
    pub line_search_retry: bool,
    /// Time of the whole first plan.
    pub time: Duration,
}

impl<M, const NX: usize, const NU: usize, const ND: usize> NmpcController<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    /// Builds the solver (validating the OCP, computing the LQR terminal cost if asked). An
    /// OCP with output terms needs [`Self::with_outputs`].
    pub fn new(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: ControllerSettings,
    ) -> Result<Self, NmpcError> {
        Self::build(model, ocp, settings, None)
    }

    /// As [`Self::new`], with the model's outputs for the OCP's output cost terms and bounds
    /// ([`OcpDefinition::outputs`]): `OutputEval::new(&model)` for a model implementing
    /// [`generated::Outputs`] (every generated model does).
    pub fn with_outputs(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: ControllerSettings,
        outputs: crate::outputs::OutputEval<M, NX, NU>,
    ) -> Result<Self, NmpcError> {
        Self::build(model, ocp, settings, Some(outputs))
    }

    fn build(
        model: M,
        ocp: OcpDefinition<NX, NU>,
        settings: ControllerSettings,
        outputs: Option<crate::outputs::OutputEval<M, NX, NU>>,
    ) -> Result<Self, NmpcError> {
        for &k in &settings.angle_states {
            if k >= NX {
                return Err(crate::error::OcpError::StateIndex { index: k, nx: NX }.into());
            }
        }
        let (hp, hc) = (ocp.prediction_horizon, ocp.moves());
        let n_sent = math::ceil(settings.delay / ocp.ts) as usize + 1;
        // The solver validates the OCP before anything is computed from it.
        let solver = match outputs {
            Some(out) => SqpSolver::with_outputs(model, ocp, settings.sqp, out)?,
            None => SqpSolver::new(model, ocp, settings.sqp)?,
        };
        let max_delay = ControllerSettings::MAX_DELAY_SAMPLES * solver.ocp().ts;
        if !(settings.delay.is_finite() && settings.delay >= 0.0 && settings.delay <= max_delay) {
            return Err(NmpcError::Setting {
                name: "delay",
                value: settings.delay,
                why:
                    "must be finite, >= 0 and at most ControllerSettings::MAX_DELAY_SAMPLES samples",
            });
        }
        let gain = crate::lqr::state_feedback_gain(solver.model(), solver.ocp(), &[0.0; ND]).ok();
        Ok(NmpcController {
            solver,
            settings,
            initialised: false,
            u_prev: [0.0; NU],
            plan: vec![[0.0; NU]; hp],
            plan_age: 0,
            has_plan: false,
            gain,
            best_xs: vec![[0.0; NX]; hp + 1],
            best_vs: vec![[0.0; NU]; hc],
            saved_xs: vec![[0.0; NX]; hp + 1],
            saved_vs: vec![[0.0; NU]; hc],
            guess_xs: vec![[0.0; NX]; hp],
            guess_vs: vec![[0.0; NU]; hc],
            sent: vec![[0.0; NU]; n_sent],
            last_first_plan: None,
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

    /// Replaces the prediction model (e.g. by one with identified parameters): see
    /// [`crate::sqp::SqpSolver::set_model`]. The terminal cost and the saturated-LQR gain of
    /// the first plans stay those of the model the controller was built with; the plan is kept
    /// as the next warm start. Allocates nothing.
    pub fn set_model(&mut self, model: M) {
        self.solver.set_model(model);
    }

    /// Forgets the warm start (the next step makes a first plan again).
    pub fn reset(&mut self) {
        self.initialised = false;
        self.has_plan = false;
    }

    /// The settings.
    pub fn settings(&self) -> &ControllerSettings {
        &self.settings
    }

    /// How the last first plan was made (`None` before the first).
    pub fn last_first_plan(&self) -> Option<FirstPlanReport> {
        self.last_first_plan
    }

    /// Sets the input applied before the first step (the rig's current command, zero by
    /// default), also as the dead-time prediction's history.
    pub fn set_previous_input(&mut self, u: &[f64; NU]) {
        self.u_prev = *u;
        self.sent.iter_mut().for_each(|s| *s = *u);
        self.solver.set_previous_input(u);
    }

    /// Makes the first plan for the measured state `x_meas` before the control loop starts:
    /// SQP to convergence (full Gauss-Newton steps unless
    /// [`ControllerSettings::initial_line_search`]) from each candidate of
    /// [`ControllerSettings::initial_guesses`], keeping the converged plan of lowest cost.
    /// It takes longer than a step (a few ms); run it once before the loop so that the first
    /// step is an ordinary one. The first step afterwards corrects the plan for its own
    /// measurement by one QP (RTI) as every other step does. Without a warm-up, the first
    /// step makes the first plan itself.
    ///
    /// A non-finite measurement leaves the controller uninitialised.
    pub fn warm_up(&mut self, x_meas: &[f64; NX]) -> Option<FirstPlanReport> {
        if x_meas.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let x = self.predict_over_delay(x_meas);
        let report = self.first_plan(&x, usize::MAX);
        if report.report.status.is_usable() && self.solver.iterate_is_finite() {
            self.initialised = true;
            self.solver.prepare();
        }
        Some(report)
    }

    /// The state at the instant the next input takes effect, predicted from the measurement
    /// over [`ControllerSettings::delay`] with the inputs already sent.
    fn predict_over_delay(&self, x_meas: &[f64; NX]) -> [f64; NX] {
        let delay = self.settings.delay;
        if delay <= 0.0 {
            return *x_meas;
        }
        let ocp = self.solver.ocp();
        let ts = ocp.ts;
        let d = *self.solver.disturbance();
        let (whole, part) = dead_time_split(delay, ts);
        let mut x = *x_meas;
        // Oldest first: the partial sample (if any), then whole samples up to the newest.
        let segments = (part > 1e-12 * ts)
            .then_some((whole, part))
            .into_iter()
            .chain((0..whole).rev().map(|j| (j, ts)));
        for (j, span) in segments {
            let u = self.sent[j.min(self.sent.len() - 1)];
            let substeps = math::ceil((span / ts) * ocp.substeps as f64).max(1.0) as usize;
            x = rk4(self.solver.model(), &x, &u, &d, span, substeps);
        }
        if x.iter().all(|v| v.is_finite()) {
            x
        } else {
            *x_meas
        }
    }

    /// Records `u` as sent: the previous input of the next step and the newest entry of the
    /// dead-time prediction's history.
    fn record_sent(&mut self, u: [f64; NU]) {
        self.u_prev = u;
        let n = self.sent.len();
        self.sent.copy_within(0..n - 1, 1);
        self.sent[0] = u;
    }

    /// Sets the solver's iterate to the candidate `guess` for the first plan from `x` (the
    /// saved plan for [`InitialGuess::ShiftedPlan`], when `had_plan`), with the reference on
    /// the branch nearest the measurement. False when the guess does not apply (no plan to
    /// shift, no LQR rollout).
    fn start_candidate(&mut self, guess: InitialGuess, x: &[f64; NX], had_plan: bool) -> bool {
        match guess {
            InitialGuess::HoldInput => self.solver.initialise(x, &self.u_prev),
            InitialGuess::SaturatedLqr => {
                if !self.set_lqr_rollout(x) {
                    return false;
                }
            }
            InitialGuess::ShiftedPlan => {
                if !had_plan {
                    return false;
                }
                let (xs, vs) = (&self.saved_xs, &self.saved_vs);
                self.solver.set_iterate(xs, |j| vs[j]);
                // The plan's angles on the branch nearest the measurement.
                for &k in &self.settings.angle_states {
                    let x0 = self.solver.states()[0][k];
                    let delta = Self::nearest_branch(x0, x[k]) - x0;
                    if delta != 0.0 {
                        self.solver.shift_state_component(k, delta);
                    }
                }
            }
        }
        // The reference on the branch nearest the measurement.
        self.update_reference_branches();
        true
    }

    /// The first plan: every candidate initial guess, SQP to convergence, best kept. At most
    /// `budget` SQP iterations over all candidates (a step that has to re-initialise), the
    /// shifted plan tried first then.
    fn first_plan(&mut self, x: &[f64; NX], budget: usize) -> FirstPlanReport {
        let t0 = Stopwatch::start(self.settings.clock);
        let had_plan = self.solver.iterate_is_finite() && self.has_plan;
        self.saved_xs.copy_from_slice(self.solver.states());
        self.saved_vs.copy_from_slice(self.solver.moves());
        self.solver.set_previous_input(&self.u_prev);
        let saved_settings = self.solver.settings;
        let mut best: Option<(bool, f64, InitialGuess, crate::sqp::SqpReport)> = None;
        let mut failure: Option<crate::sqp::SqpReport> = None;
        let (mut candidates, mut converged, mut iterations) = (0, 0, 0);
        let mut guesses = core::mem::take(&mut self.settings.initial_guesses);
        // Within a step: the shifted plan (the likeliest to be near) first.
        let shifted_at = guesses
            .iter()
            .position(|g| *g == InitialGuess::ShiftedPlan)
            .filter(|_| budget != usize::MAX);
        if let Some(p) = shifted_at {
            guesses[..=p].rotate_right(1);
        }
        // Full Gauss-Newton steps first (unless the settings ask for the line search); if no
        // candidate gives a usable plan that way (the full steps diverge: e.g. a large input
        // weight against a tiny state weight, where the first QPs fail numerically), the same
        // candidates again with the L1-merit line search, which keeps the iterate bounded.
        // Only in the whole first plan: a re-initialisation within a step keeps its budget's
        // time (the line search's trial rollouts make an iteration several times dearer).
        let passes: &[bool] = if self.settings.initial_line_search {
            &[true]
        } else if budget == usize::MAX {
            &[false, true]
        } else {
            &[false]
        };
        let mut line_search_retry = false;
        for (pass, &line_search) in passes.iter().enumerate() {
            if pass > 0 {
                if best.is_some() {
                    break;
                }
                line_search_retry = true;
            }
            self.solver.settings.line_search = line_search;
            for &guess in &guesses {
                let left = budget.saturating_sub(iterations);
                if left == 0 {
                    break;
                }
                self.solver.settings.max_iterations =
                    self.settings.initial_sqp_iterations.clamp(1, left);
                if !self.start_candidate(guess, x, had_plan) {
                    continue;
                }
                candidates += 1;
                let report = self.solver.solve(x);
                iterations += report.sqp_iterations;
                let usable = report.status.is_usable() && self.solver.iterate_is_finite();
                if !usable {
                    failure.get_or_insert(report);
                    continue;
                }
                let ok = matches!(report.status, SqpStatus::Converged | SqpStatus::SmallStep);
                converged += usize::from(ok);
                let better = match &best {
                    None => true,
                    Some((b_ok, b_cost, _, _)) => {
                        (ok && !b_ok) || (ok == *b_ok && report.cost < *b_cost)
                    }
                };
                if better {
                    best = Some((ok, report.cost, guess, report));
                    self.best_xs.copy_from_slice(self.solver.states());
                    self.best_vs.copy_from_slice(self.solver.moves());
                }
            }
        }
        if let Some(p) = shifted_at {
            guesses[..=p].rotate_left(1);
        }
        self.settings.initial_guesses = guesses;
        self.solver.settings = saved_settings;
        let (chosen, report) = match best {
            Some((_, _, guess, report)) => {
                let (xs, vs) = (&self.best_xs, &self.best_vs);
                self.solver.set_iterate(xs, |j| vs[j]);
                (guess, report)
            }
            // No usable plan: the first candidate's failure says why.
            None => (
                InitialGuess::HoldInput,
                failure.unwrap_or(crate::sqp::SqpReport {
                    status: SqpStatus::NonFinite,
                    sqp_iterations: iterations,
                    qp_iterations: 0,
                    kkt_residual: f64::INFINITY,
                    cost: f64::NAN,
                }),
            ),
        };
        let out = FirstPlanReport {
            chosen,
            candidates,
            converged,
            sqp_iterations: iterations,
            report: crate::sqp::SqpReport {
                sqp_iterations: iterations,
                ..report
            },
            line_search_retry,
            time: t0.elapsed(),
        };
        self.last_first_plan = Some(out);
        out
    }

    /// Sets the iterate to a rollout of the saturated LQR policy from `x`; false without a
    /// gain.
    fn set_lqr_rollout(&mut self, x: &[f64; NX]) -> bool {
        let Some(k) = self.gain.as_deref() else {
            return false;
        };
        let ocp = self.solver.ocp();
        let (hc, ts, substeps) = (ocp.moves(), ocp.ts, ocp.substeps);
        let bounds = ocp.input_bounds;
        let u_ref = ocp.input_reference;
        let mut r = self.solver.reference()[0];
        for &a in &self.settings.angle_states {
            r[a] = Self::nearest_branch(r[a], x[a]);
        }
        let d = *self.solver.disturbance();
        let mut xi = *x;
        // States up to the start of the last block (its interior is rolled out by
        // `set_iterate` with the last move).
        let mut n_states = 0;
        for j in 0..hc {
            let mut u = u_ref;
            for m in 0..NU {
                for c in 0..NX {
                    u[m] -= k[m * NX + c] * (xi[c] - r[c]);
                }
                if let Some(b) = &bounds {
                    u[m] = u[m].clamp(b.lower[m], b.upper[m]);
                }
                if !u[m].is_finite() {
                    return false;
                }
            }
            self.guess_vs[j] = u;
            let len = if j + 1 < hc {
                self.solver.ocp().block_len(j)
            } else {
                1
            };
            for _ in 0..len {
                self.guess_xs[n_states] = xi;
                n_states += 1;
                xi = rk4(self.solver.model(), &xi, &u, &d, ts, substeps);
            }
        }
        let (xs, vs) = (&self.guess_xs[..n_states], &self.guess_vs);
        self.solver.set_iterate(xs, |j| vs[j]);
        true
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
        t0: Stopwatch,
    ) -> StepReport<NU> {
        // The previous plan's next input while the plan lasts; once it is used up, the input
        // reference (zero torque for the Furuta models), reached within the rate bounds: the
        // plan's last input held for good (say a saturated torque) drives the mechanism away
        // for as long as the failures last (an arm spun to hundreds of rad/s, measured).
        let hp = self.plan.len();
        let candidate = if self.has_plan && self.plan_age + 1 < hp {
            self.plan[self.plan_age + 1]
        } else if self.has_plan {
            self.solver.ocp().input_reference
        } else {
            self.u_prev
        };
        self.plan_age += 1;
        let input = self.clamp(candidate);
        self.record_sent(input);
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
        x - two_pi * math::round((x - near) / two_pi)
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
    /// report says so and the input is the previous plan's next input (once the plan is used
    /// up, the input reference) clamped to the rate and input bounds.
    pub fn step(&mut self, x_meas: &[f64; NX]) -> StepReport<NU> {
        self.step_then(x_meas, |_| {})
    }

    /// [`Self::step`], with `update` applied to the solver once this step's input is decided
    /// and before the next step's preparation (in every outcome, exactly once): a new
    /// disturbance estimate or reference for the next step that would otherwise cost this
    /// step's feedback a preparation of its own. Under prediction feedback
    /// ([`OcpDefinition::prediction_feedback`]) a reference change cannot move a prepared QP
    /// (the feedback law's inputs, defects and bound rows all move with it), so
    /// [`SqpSolver::set_reference`] before [`Self::step`] makes the feedback linearise the
    /// whole horizon again; given here, it goes into the preparation, one sample later.
    pub fn step_then(
        &mut self,
        x_meas: &[f64; NX],
        update: impl FnOnce(&mut SqpSolver<M, NX, NU, ND>),
    ) -> StepReport<NU> {
        let mut update = Some(update);
        let report = self.step_with(x_meas, &mut update);
        if let Some(u) = update.take() {
            u(&mut self.solver);
        }
        report
    }

    fn step_with<F: FnOnce(&mut SqpSolver<M, NX, NU, ND>)>(
        &mut self,
        x_meas: &[f64; NX],
        update: &mut Option<F>,
    ) -> StepReport<NU> {
        let t0 = Stopwatch::start(self.settings.clock);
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
        if !self.initialised || !self.solver.iterate_is_finite() {
            // Angles: the measurement's own branch; reference on the branch nearest it.
            let x = self.predict_over_delay(x_meas);
            // The first plan ever (no warm-up) is made whole; a re-initialisation after a
            // fallback keeps within the step's budget.
            let budget = if self.has_plan {
                self.settings.step_iteration_budget
            } else {
                usize::MAX
            };
            let first = self.first_plan(&x, budget);
            return self.finish(first.report, t0, true, update);
        }
        // Angles: the measurement on the branch nearest the prediction.
        let mut x = *x_meas;
        let pred = self.solver.states()[0];
        for &k in &self.settings.angle_states {
            x[k] = Self::nearest_branch(x[k], pred[k]);
        }
        let x = self.predict_over_delay(&x);
        let report = match self.settings.mode {
            SolveMode::RealTimeIteration | SolveMode::AdvancedStep => self.solver.feedback(&x),
            SolveMode::SqpToConvergence => self.solver.solve(&x),
        };
        self.finish(report, t0, false, update)
    }

    fn finish<F: FnOnce(&mut SqpSolver<M, NX, NU, ND>)>(
        &mut self,
        report: crate::sqp::SqpReport,
        t0: Stopwatch,
        first: bool,
        update: &mut Option<F>,
    ) -> StepReport<NU> {
        if !report.status.is_usable() || !self.solver.iterate_is_finite() {
            let reason = match report.status {
                SqpStatus::QpFailed(s) => FallbackReason::QpFailed(s),
                _ => FallbackReason::NonFiniteSolution,
            };
            let out = self.fallback(reason, Some(report), t0);
            // A failed QP (or a non-finite iterate) leaves a linearisation point that cannot be
            // trusted: the next step makes a first plan again from every candidate, the
            // shifted plan among them.
            if !self.solver.iterate_is_finite()
                || first
                || matches!(report.status, SqpStatus::QpFailed(_))
            {
                self.initialised = false;
            } else {
                let prepare_time = self.prepare_after(&out.input, update);
                return StepReport {
                    prepare_time,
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
        self.record_sent(input);
        let feedback_time = t0.elapsed();
        let prepare_time = self.prepare_after(&input, update);
        StepReport {
            input,
            outcome: StepOutcome::Solved,
            sqp_status: report.status,
            sqp_iterations: report.sqp_iterations,
            qp_iterations: report.qp_iterations,
            kkt_residual: report.kkt_residual,
            cost: report.cost,
            feedback_time,
            prepare_time,
            consecutive_fallbacks: 0,
        }
    }

    /// After the step's `input` is sent: the caller's `update`, then the next step's
    /// preparation (the warm start shifted, the reference branches chosen again); its time.
    fn prepare_after<F: FnOnce(&mut SqpSolver<M, NX, NU, ND>)>(
        &mut self,
        input: &[f64; NU],
        update: &mut Option<F>,
    ) -> Duration {
        let t1 = Stopwatch::start(self.settings.clock);
        if let Some(u) = update.take() {
            u(&mut self.solver);
        }
        self.solver.set_previous_input(input);
        if self.settings.shift_warm_start {
            self.solver.shift();
        }
        self.update_reference_branches();
        self.prepare_next();
        t1.elapsed()
    }
}
