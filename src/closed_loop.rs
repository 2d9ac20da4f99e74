//! The closed loop of a scenario: plant (with disturbance and noise) -> measurement ->
//! estimator -> controller -> input held over the sample -> plant, logged per sample.
//!
//! The controller is anything that implements [`Controller`]; the NMPC plugs in through a
//! small adapter. Per sample `k` at `t_k = k Ts`:
//!
//! 1. `y_k = plant.measure()` (true state + noise);
//! 2. `(x_hat, d_hat) = estimator.update(y_k)` (or `y_k` and 0 with the estimator off);
//! 3. `u_k = controller.step(t_k, x_hat, d_hat)` (timed: `solve_us`), then
//!    `controller.after_step()`, the work the input does not wait for (the online
//!    identification's fit; timed apart: `after_step_us`);
//! 4. `estimator.predict(u_k)`, then `plant.advance(u_k, Ts)` (ZOH, fine RK4), recording the
//!    largest |x_i| of every state over the interval at the plant's integration steps.
//!
//! The models are the scenario's (`[controller] model`, `[plant] model`, [`crate::models`]):
//! everything here is generic over their dimensions.
//!
//! A non-finite input from the controller is never applied: the previous input is held and the
//! row's status says so. A non-finite measurement (cannot happen with the simulated plant) makes
//! the estimator keep its prior.

use std::time::Instant;

use generated::Model;

use crate::log::{ClosedLoopLog, LogLayout, LogRow};
use crate::metrics::{Limits, MetricsContext};
use crate::models::{array, rate_of, ModelError, PairJob};
use crate::plant::{Disturbance, Plant, PlantError, PlantSettings, SensorNoise};
use crate::scenario::{Scenario, ScenarioError};
use runtime::estimator::{Ekf, EkfSettings, Estimator};

/// What a controller returns for one sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// The input to apply over the next sample (one value per model input).
    pub u: Vec<f64>,
    /// A short status word (no commas), e.g. `solved`, `max_iter`, `fallback`.
    pub status: String,
    /// Whether the controller's own plan was used (not a fallback).
    pub ok: bool,
    /// Iterations spent (however the controller counts them).
    pub iterations: u32,
}

impl ControlOutput {
    /// The input as the model's array, if it has the model's length and is finite (what may
    /// be applied; otherwise the caller holds the previous input).
    pub fn input<const NU: usize>(&self) -> Option<[f64; NU]> {
        (self.u.len() == NU && self.u.iter().all(|v| v.is_finite())).then(|| array(&self.u))
    }
}

/// A feedback controller, called once per sample. The state and disturbance come in the
/// model's order ([`crate::models::ModelInfo`]).
pub trait Controller {
    /// The input for the sample starting at `t`, from the state estimate `x` and the estimated
    /// disturbance `d` (zero when the estimator is off).
    fn step(&mut self, t: f64, x: &[f64], d: &[f64]) -> ControlOutput;

    /// Called once before the loop with the first estimate: time to make a first plan (the
    /// NMPC's [`runtime::NmpcController::warm_up`]) so that the first sample is not late.
    fn warm_up(&mut self, _x: &[f64], _d: &[f64]) {}

    /// The sample's raw measurement (what the estimator was given), before [`Self::step`]:
    /// what an online identification fits (an estimate made on the nominal model would bias
    /// it toward that model). Ignored by default.
    fn observe(&mut self, _y: &[f64]) {}

    /// Work after [`Self::step`] that the sample's input does not wait for (the online
    /// identification's fit: a model it adopts takes effect from the next step). The closed
    /// loop calls it once the input is known and times it apart from the step. Nothing by
    /// default.
    fn after_step(&mut self) {}

    /// After a [`Self::after_step`] that changed the controller's model (online identification),
    /// the model's parameter values, in its `PARAMETER_NAMES` order, once; the closed loop
    /// hands them to the estimator, so that both predict with the same model.
    fn model_update(&mut self) -> Option<Vec<f64>> {
        None
    }

    /// The input the controller's plan holds `k` samples after the last step's (`None`: no
    /// plan), for a sample whose measurement is unusable.
    fn planned_input(&self, _k: usize) -> Option<Vec<f64>> {
        None
    }
}

/// Errors of a closed-loop run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClosedLoopError {
    /// The scenario cannot be turned into a plant or estimator.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The scenario's models cannot be run together.
    #[error("models: {0}")]
    Model(#[from] ModelError),
    /// The controller cannot be built.
    #[error("controller: {0}")]
    Controller(#[from] runtime::NmpcError),
    /// The plant simulation failed (e.g. the state blew up).
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// The closed loop diverged: the plant's state (or the input) became non-finite within
    /// the sample of the log's last row. The log up to and including that sample is kept, so
    /// that the run can still be looked at.
    #[error(
        "plant: {source} (the closed loop diverged; the log ends with the sample at t = {t} s)"
    )]
    Diverged {
        /// What the plant reported.
        source: PlantError,
        /// The sample time of the log's last row \[s\].
        t: f64,
        /// The log up to the divergence.
        log: Box<ClosedLoopLog>,
    },
    /// The estimator's settings are invalid.
    #[error("estimator: {0}")]
    Estimator(#[from] runtime::estimator::EstimatorError),
    /// The online identification's settings are invalid.
    #[error("{0}")]
    Identification(String),
}

impl ClosedLoopError {
    /// The message, said about the scenario file `file`: a scenario error names its file (and
    /// its line and key) already; the others get the file in front.
    pub fn in_file(&self, file: &std::path::Path) -> String {
        match self {
            ClosedLoopError::Scenario(e) => e.to_string(),
            e => format!("{}: {e}", file.display()),
        }
    }
}

/// The plant a scenario describes on `model` (the scenario's plant model with its
/// parameters): RK4 step, disturbance (applied to every disturbance input), noise, initial
/// state.
pub fn plant_from_scenario<P, const NX: usize, const NU: usize, const ND: usize>(
    scenario: &Scenario,
    model: P,
) -> Result<Plant<P, NX, NU, ND>, ClosedLoopError>
where
    P: Model<NX, NU, ND>,
{
    let mut parts = Vec::new();
    if scenario.disturbance.constant != 0.0 {
        parts.push(Disturbance::Constant([scenario.disturbance.constant; ND]));
    }
    if let Some(p) = scenario.disturbance.pulse {
        parts.push(Disturbance::pulse(p.start, p.duration, [p.magnitude; ND]));
    }
    let disturbance = match parts.len() {
        0 => Disturbance::None,
        1 => parts.pop().unwrap_or(Disturbance::None),
        _ => Disturbance::Sum(parts),
    };
    let mut plant = Plant::new(
        model,
        array(&scenario.initial_state),
        PlantSettings {
            dt: scenario.plant.dt,
        },
    )?
    .with_disturbance(disturbance);
    if let Some(n) = &scenario.noise {
        plant = plant.with_noise(SensorNoise::uniform(array(&n.amplitude), n.seed));
    }
    Ok(plant)
}

/// The estimator a scenario describes: off, or the EKF on the controller's model `model`,
/// tuned from the noise amplitude ([`EkfSettings::mechanism`]) unless the file says otherwise.
pub fn estimator_from_scenario<
    C,
    const NX: usize,
    const NU: usize,
    const ND: usize,
    const NZ: usize,
>(
    scenario: &Scenario,
    model: C,
    x0: [f64; NX],
) -> Result<Estimator<C, NX, NU, ND, NZ>, ClosedLoopError>
where
    C: Model<NX, NU, ND>,
{
    if !scenario.estimator.enabled {
        return Ok(Estimator::Off);
    }
    let amplitude = scenario
        .noise
        .as_ref()
        .map(|n| n.amplitude.iter().copied().fold(0.0, f64::max))
        .unwrap_or(0.0);
    let mut settings = EkfSettings::mechanism(scenario.controller.ts, amplitude, C::ANGLES);
    let e = &scenario.estimator;
    if let Some(q) = &e.state_noise {
        settings.state_noise = array(q);
    }
    if let Some(q) = e.disturbance_noise {
        settings.disturbance_noise = [q; ND];
    }
    if let Some(r) = &e.measurement_noise {
        settings.measurement_noise = array(r);
    }
    Ok(Estimator::Ekf(Box::new(Ekf::new(
        model, x0, [0.0; ND], settings,
    )?)))
}

/// The metrics context of a scenario: its bounds, its pulse's start, its pendulum.
pub fn metrics_context(scenario: &Scenario) -> MetricsContext {
    let info = scenario.model_info();
    let pendulum = scenario.pendulum;
    MetricsContext {
        bounds: Limits {
            u_max: scenario.controller.u_max,
            du_max: scenario.controller.du_max,
            state_max: scenario
                .controller
                .state_bounds
                .iter()
                .map(|b| (b.index, b.limit))
                .collect(),
        },
        disturbance_start: scenario.disturbance.pulse.map(|p| p.start),
        pendulum,
        pendulum_reference: plant_equilibrium(scenario),
        pendulum_rate: rate_of(info.state_names, pendulum).unwrap_or(pendulum),
        base_reference: scenario.controller.reference[0],
    }
}

/// The pendulum angle the metrics measure from: the reference, or with a constant disturbance
/// torque the plant's own equilibrium near it under that torque (a torque on the pendulum
/// holds it off the upright by `asin(tau2 / (m2 g l2))` for good: no controller can hold it at
/// the reference, and the NMPC moves its target there too). Found by Newton's method on the
/// plant's model ([`crate::scenario_nmpc::equilibrium_angle`]), the reference if the plant
/// cannot be built.
pub fn plant_equilibrium(scenario: &Scenario) -> f64 {
    let pendulum = scenario.pendulum;
    let reference = scenario.controller.reference[pendulum];
    let constant = scenario.disturbance.constant;
    if constant == 0.0 {
        return reference;
    }
    struct Job<'a> {
        reference: &'a [f64],
        pendulum: usize,
        rate: usize,
        constant: f64,
    }
    impl PairJob for Job<'_> {
        type Output = f64;
        fn run<C, P, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
            self,
            _controller: C,
            plant: P,
        ) -> f64
        where
            C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
            P: Model<NX, NU, ND> + Clone + Send + Sync + 'static,
        {
            let mut d = [0.0; ND];
            if let Some(first) = d.first_mut() {
                *first = self.constant;
            }
            crate::scenario_nmpc::equilibrium_angle(
                &plant,
                &array::<NX>(self.reference),
                self.pendulum,
                self.rate,
                &[0.0; NU],
                &d,
            )
        }
    }
    scenario
        .plant_params()
        .ok()
        .and_then(|params| {
            crate::models::run_pair(
                &scenario.controller.model,
                &scenario.plant.model,
                &params,
                Job {
                    reference: &scenario.controller.reference,
                    pendulum,
                    rate: rate_of(scenario.model_info().state_names, pendulum).unwrap_or(pendulum),
                    constant,
                },
            )
            .ok()
        })
        .filter(|a| a.is_finite())
        .unwrap_or(reference)
}

/// The log layout of a scenario: the controller model's names; peaks of the pendulum's rate
/// and of every bounded state.
pub fn log_layout(scenario: &Scenario) -> LogLayout {
    let info = scenario.model_info();
    let mut peak_columns: Vec<usize> = rate_of(info.state_names, scenario.pendulum)
        .into_iter()
        .chain(scenario.controller.state_bounds.iter().map(|b| b.index))
        .collect();
    peak_columns.sort_unstable();
    peak_columns.dedup();
    LogLayout::new(info, peak_columns)
}

/// Runs a scenario's closed loop with its own NMPC ([`crate::scenario_nmpc::controller_for`]).
pub fn run_nmpc(
    scenario: &Scenario,
    progress: impl FnMut(usize, usize),
) -> Result<ClosedLoopLog, ClosedLoopError> {
    let mut controller = crate::scenario_nmpc::controller_for(scenario, None)?;
    run(scenario, controller.as_mut(), progress)
}

/// Runs a scenario's closed loop with `controller` for `scenario.samples()` samples, on the
/// scenario's plant model (its parameters) and, with the estimator on, an EKF on the
/// controller's model. `progress(k, n)` is called after every sample (for a progress
/// display; may do nothing).
pub fn run(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    mut progress: impl FnMut(usize, usize),
) -> Result<ClosedLoopLog, ClosedLoopError> {
    struct Job<'a> {
        scenario: &'a Scenario,
        controller: &'a mut dyn Controller,
        progress: &'a mut dyn FnMut(usize, usize),
    }
    impl PairJob for Job<'_> {
        type Output = Result<ClosedLoopLog, ClosedLoopError>;
        fn run<C, P, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
            self,
            controller_model: C,
            plant_model: P,
        ) -> Self::Output
        where
            C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
            P: Model<NX, NU, ND> + Clone + Send + Sync + 'static,
        {
            run_models::<C, P, NX, NU, ND, NZ>(
                self.scenario,
                self.controller,
                controller_model,
                plant_model,
                self.progress,
            )
        }
    }
    let params = scenario.plant_params()?;
    crate::models::run_pair(
        &scenario.controller.model,
        &scenario.plant.model,
        &params,
        Job {
            scenario,
            controller,
            progress: &mut progress,
        },
    )?
}

/// [`run`] on given models.
fn run_models<C, P, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    controller_model: C,
    plant_model: P,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ClosedLoopLog, ClosedLoopError>
where
    C: crate::identification::Tunable<NX, NU, ND>,
    P: Model<NX, NU, ND>,
{
    let ts = scenario.controller.ts;
    let n = scenario.samples();
    // The log of the whole run, allocated before anything runs: a size the limits let through
    // but the machine cannot hold is an error, not an abort. (A duration set in the program
    // rather than read is held to the limits here too.)
    let log_error = |message: String| {
        ClosedLoopError::Scenario(ScenarioError {
            file: scenario.file.clone(),
            line: None,
            column: None,
            key: Some("duration".into()),
            kind: crate::scenario::ScenarioErrorKind::Invalid,
            message,
        })
    };
    if n > scenario.limits.max_samples {
        return Err(log_error(format!(
            "{} s at ts = {ts} s is {n} controller samples, more than the limit of {} (raise \
             it with `max_samples` in a `[limits]` table)",
            scenario.duration, scenario.limits.max_samples
        )));
    }
    let mut rows = Vec::new();
    rows.try_reserve_exact(n).map_err(|e| {
        log_error(format!(
            "cannot allocate the log of {n} samples ({} s at ts = {ts} s; `max_samples` = {} \
             in `[limits]`): {e}",
            scenario.duration, scenario.limits.max_samples
        ))
    })?;
    let mut plant = plant_from_scenario(scenario, plant_model)?;
    let delay = scenario.plant.delay;
    let mut history = StateHistory::new(plant.state());
    let mut applied = AppliedInputs::<NU>::new(scenario.controller.delay, ts);
    let mut y = plant.measure();
    let mut estimator =
        estimator_from_scenario::<C, NX, NU, ND, NZ>(scenario, controller_model, y)?;
    // The first estimate is the measurement itself with no disturbance (the EKF starts at
    // `y` with `d = 0`, so its first update leaves both): the warm-up sees what the first
    // step will see.
    controller.warm_up(&y, &[0.0; ND]);
    let mut log = ClosedLoopLog {
        ts,
        layout: log_layout(scenario),
        rows,
    };
    let mut u_prev = [0.0; NU];
    for k in 0..n {
        let t = k as f64 * ts;
        if k > 0 {
            y = if delay > 0.0 {
                let past = history.at(t - delay);
                plant.measure_state(&past)
            } else {
                plant.measure()
            };
        }
        let estimate = match estimator.update(&y) {
            Ok(e) => e,
            Err(_) => match estimator.prior() {
                Some(prior) => prior,
                None => runtime::estimator::Estimate { x: y, d: [0.0; ND] },
            },
        };
        let start = Instant::now();
        controller.observe(&y);
        let out = controller.step(t, &estimate.x, &estimate.d);
        let solve_us = start.elapsed().as_secs_f64() * 1e6;
        let after = Instant::now();
        controller.after_step();
        let after_step_us = after.elapsed().as_secs_f64() * 1e6;
        if let Some(values) = controller.model_update() {
            if values.len() == C::PARAMETER_NAMES.len() {
                let m =
                    (0..values.len()).fold(controller_model, |m, i| m.with_parameter(i, values[i]));
                estimator.set_model(m);
            }
        }
        // The disturbance at the sample time, before the plant moves on.
        let d_now = plant.disturbance_at(t);
        let (u, status, ok) = if let Some(u) = out.input::<NU>() {
            (u, out.status, out.ok)
        } else {
            (
                u_prev,
                format!("{}_nonfinite_input_held", out.status),
                false,
            )
        };
        let x_now = plant.state();
        // Estimator prediction failing (non-finite) leaves it at its last estimate.
        let _ = applied.advance(&mut estimator, u);
        let mut peak = x_now.map(f64::abs);
        let advanced = plant.advance_with(&u, ts, |s| {
            for (p, v) in peak.iter_mut().zip(&s.x) {
                *p = p.max(v.abs());
            }
            if delay > 0.0 {
                history.push(s.t, s.x, t + ts - delay);
            }
        });
        log.rows.push(LogRow {
            t,
            x: x_now.to_vec(),
            u: u.to_vec(),
            d: d_now.to_vec(),
            y: y.to_vec(),
            x_hat: estimate.x.to_vec(),
            d_hat: estimate.d.to_vec(),
            status,
            ok,
            iterations: out.iterations,
            solve_us,
            after_step_us,
            peak_abs: peak.to_vec(),
        });
        if let Err(source) = advanced {
            return Err(ClosedLoopError::Diverged {
                source,
                t,
                log: Box::new(log),
            });
        }
        u_prev = u;
        progress(k + 1, n);
    }
    Ok(log)
}

/// The inputs applied, for the estimator's time update when the measurements describe an
/// instant `delay` before the sample (the controller's dead time): the interval between two
/// measured instants then spans two applied inputs, the one `delay` earlier for its first
/// `delay mod Ts` and the next for the rest.
#[derive(Debug, Clone)]
pub struct AppliedInputs<const NU: usize> {
    /// Newest first; zero before the start.
    applied: Vec<[f64; NU]>,
    delay: f64,
    ts: f64,
}

impl<const NU: usize> AppliedInputs<NU> {
    /// No input applied yet; `delay` \[s\] >= 0, `ts` \[s\] > 0.
    pub fn new(delay: f64, ts: f64) -> Self {
        let n = if delay > 0.0 && ts > 0.0 {
            (delay / ts).floor() as usize + 2
        } else {
            1
        };
        AppliedInputs {
            applied: vec![[0.0; NU]; n],
            delay: delay.max(0.0),
            ts,
        }
    }

    /// Records `u` (applied from this sample on) and advances `estimator` from this measured
    /// instant to the next.
    pub fn advance<M, const NX: usize, const ND: usize, const NZ: usize>(
        &mut self,
        estimator: &mut Estimator<M, NX, NU, ND, NZ>,
        u: [f64; NU],
    ) -> Result<(), runtime::estimator::EstimatorError>
    where
        M: Model<NX, NU, ND>,
    {
        let n = self.applied.len();
        self.applied.copy_within(0..n - 1, 1);
        self.applied[0] = u;
        if self.delay <= 0.0 {
            return estimator.predict(&u);
        }
        let (whole, part) = runtime::controller::dead_time_split(self.delay, self.ts);
        estimator.predict_piecewise(&[
            (self.applied[whole + 1], part),
            (self.applied[whole], self.ts - part),
        ])
    }
}

/// The plant's states at its integration steps over the last dead time, for a delayed
/// measurement (linear interpolation between steps; before `t = 0` the initial state).
struct StateHistory<const NX: usize> {
    rows: std::collections::VecDeque<(f64, [f64; NX])>,
}

impl<const NX: usize> StateHistory<NX> {
    fn new(x0: [f64; NX]) -> Self {
        let mut rows = std::collections::VecDeque::new();
        rows.push_back((0.0, x0));
        StateHistory { rows }
    }

    /// Records the state at `t`, dropping the rows no query at or after `keep_from` needs.
    fn push(&mut self, t: f64, x: [f64; NX], keep_from: f64) {
        self.rows.push_back((t, x));
        while self.rows.len() > 2 && self.rows[1].0 <= keep_from {
            self.rows.pop_front();
        }
    }

    /// The state at `t` (clamped to the recorded span).
    fn at(&self, t: f64) -> [f64; NX] {
        let first = self.rows[0];
        if t <= first.0 {
            return first.1;
        }
        for w in self.rows.iter().zip(self.rows.iter().skip(1)) {
            let ((t0, x0), (t1, x1)) = (w.0, w.1);
            if t <= *t1 {
                let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
                return core::array::from_fn(|i| x0[i] + s * (x1[i] - x0[i]));
            }
        }
        self.rows[self.rows.len() - 1].1
    }
}
