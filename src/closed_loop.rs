//! The closed loop of a scenario: plant (with disturbance and noise) -> measurement ->
//! estimator -> controller -> input held over the sample -> plant, logged per sample.
//!
//! The controller is anything that implements [`Controller`]; the NMPC plugs in through a
//! small adapter. Per sample `k` at `t_k = k Ts`:
//!
//! 1. `y_k = plant.measure()` (true state + noise);
//! 2. `(x_hat, d_hat) = estimator.update(y_k)` (or `y_k` and 0 with the estimator off);
//! 3. `u_k = controller.step(t_k, x_hat, d_hat)` (timed: `solve_us`);
//! 4. `estimator.predict(u_k)`, then `plant.advance(u_k, Ts)` (ZOH, fine RK4), recording the
//!    largest |theta1_dot| over the interval at the plant's integration steps.
//!
//! A non-finite input from the controller is never applied: the previous input is held and the
//! row's status says so. A non-finite measurement (cannot happen with the simulated plant) makes
//! the estimator keep its prior.

use std::time::Instant;

use generated::{furuta_full, furuta_simplified, Jacobians, Model};

use crate::log::{ClosedLoopLog, LogRow};
use crate::metrics::{Limits, MetricsContext};
use crate::plant::{Disturbance, Plant, PlantError, PlantSettings, SensorNoise};
use crate::scenario::{ModelKind, Scenario, ScenarioError};
use runtime::estimator::{EkfSettings, Estimator, FurutaEkf};

/// What a controller returns for one sample.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// The input to apply over the next sample [N m].
    pub u: f64,
    /// A short status word (no commas), e.g. `solved`, `max_iter`, `fallback`.
    pub status: String,
    /// Whether the controller's own plan was used (not a fallback).
    pub ok: bool,
    /// Iterations spent (however the controller counts them).
    pub iterations: u32,
}

/// A feedback controller for the Furuta pendulum, called once per sample.
pub trait Controller {
    /// The input for the sample starting at `t`, from the state estimate `x` and the estimated
    /// disturbance torque `d` (zero when the estimator is off).
    fn step(&mut self, t: f64, x: &[f64; 4], d: f64) -> ControlOutput;

    /// Called once before the loop with the first estimate: time to make a first plan (the
    /// NMPC's [`runtime::NmpcController::warm_up`]) so that the first sample is not late.
    fn warm_up(&mut self, _x: &[f64; 4], _d: f64) {}
}

/// The plant model a scenario selects, with its parameter overrides applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FurutaPlantModel {
    /// The full model (inertia tensors).
    Full(furuta_full::Params),
    /// The simplified model.
    Simplified(furuta_simplified::Params),
}

impl FurutaPlantModel {
    /// The model `scenario.plant` asks for, with its parameter overrides.
    pub fn from_scenario(scenario: &Scenario) -> Result<Self, ScenarioError> {
        Ok(match scenario.plant.model {
            ModelKind::Full => FurutaPlantModel::Full(scenario.full_params()?),
            ModelKind::Simplified => FurutaPlantModel::Simplified(scenario.simplified_params()?),
        })
    }
}

impl Model<4, 1, 1> for FurutaPlantModel {
    // Both variants are Furuta pendulums with the same coordinates: the full model's names.
    const NAME: &'static str = furuta_full::MODEL_NAME;
    const STATE_NAMES: [&'static str; 4] = furuta_full::STATE_NAMES;
    const INPUT_NAMES: [&'static str; 1] = furuta_full::INPUT_NAMES;
    const DISTURBANCE_NAMES: [&'static str; 1] = furuta_full::DISTURBANCE_NAMES;
    const ANGLES: [bool; 4] = furuta_full::ANGLES;
    fn dynamics(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> [f64; 4] {
        match self {
            FurutaPlantModel::Full(p) => p.dynamics(x, u, d),
            FurutaPlantModel::Simplified(p) => p.dynamics(x, u, d),
        }
    }
    fn jacobians(&self, x: &[f64; 4], u: &[f64; 1], d: &[f64; 1]) -> Jacobians<4, 1, 1> {
        match self {
            FurutaPlantModel::Full(p) => Model::jacobians(p, x, u, d),
            FurutaPlantModel::Simplified(p) => Model::jacobians(p, x, u, d),
        }
    }
    fn energy(&self, x: &[f64; 4]) -> f64 {
        match self {
            FurutaPlantModel::Full(p) => p.energy(x),
            FurutaPlantModel::Simplified(p) => p.energy(x),
        }
    }
}

/// Errors of a closed-loop run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClosedLoopError {
    /// The scenario cannot be turned into a plant or estimator.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The plant simulation failed (e.g. the state blew up).
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// The estimator's settings are invalid.
    #[error("estimator: {0}")]
    Estimator(#[from] runtime::estimator::EstimatorError),
}

/// The plant a scenario describes: model, RK4 step, disturbance, noise, initial state.
pub fn plant_from_scenario(
    scenario: &Scenario,
) -> Result<Plant<FurutaPlantModel, 4, 1, 1>, ClosedLoopError> {
    let model = FurutaPlantModel::from_scenario(scenario)?;
    let mut parts = Vec::new();
    if scenario.disturbance.constant != 0.0 {
        parts.push(Disturbance::Constant([scenario.disturbance.constant]));
    }
    if let Some(p) = scenario.disturbance.pulse {
        parts.push(Disturbance::pulse(p.start, p.duration, [p.magnitude]));
    }
    let disturbance = match parts.len() {
        0 => Disturbance::None,
        1 => parts.pop().unwrap_or(Disturbance::None),
        _ => Disturbance::Sum(parts),
    };
    let mut plant = Plant::new(
        model,
        scenario.initial_state,
        PlantSettings {
            dt: scenario.plant.dt,
        },
    )?
    .with_disturbance(disturbance);
    if let Some(n) = scenario.noise {
        plant = plant.with_noise(SensorNoise::uniform(n.amplitude, n.seed));
    }
    Ok(plant)
}

/// The estimator a scenario describes: off, or the EKF on the controller's model (the
/// simplified nominal model), tuned from the noise amplitude unless the file says otherwise.
pub fn estimator_from_scenario(
    scenario: &Scenario,
    x0: [f64; 4],
) -> Result<Estimator<furuta_simplified::Nominal, 4, 1, 1, 5>, ClosedLoopError> {
    if !scenario.estimator.enabled {
        return Ok(Estimator::Off);
    }
    let amplitude = scenario
        .noise
        .map(|n| n.amplitude.iter().copied().fold(0.0, f64::max))
        .unwrap_or(0.0);
    let mut settings = EkfSettings::furuta(scenario.controller.ts, amplitude);
    let e = &scenario.estimator;
    if let Some(q) = e.state_noise {
        settings.state_noise = q;
    }
    if let Some(q) = e.disturbance_noise {
        settings.disturbance_noise = [q];
    }
    if let Some(r) = e.measurement_noise {
        settings.measurement_noise = r;
    }
    Ok(Estimator::Ekf(Box::new(FurutaEkf::new(
        furuta_simplified::Nominal,
        x0,
        [0.0],
        settings,
    )?)))
}

/// The metrics context of a scenario: its bounds and its pulse's start.
pub fn metrics_context(scenario: &Scenario) -> MetricsContext {
    MetricsContext {
        bounds: Limits {
            u_max: scenario.controller.u_max,
            du_max: scenario.controller.du_max,
            theta1_dot_max: scenario.controller.theta1_dot_max,
        },
        disturbance_start: scenario.disturbance.pulse.map(|p| p.start),
        theta0_reference: scenario.controller.reference[0],
    }
}

/// Runs a scenario's closed loop with `controller` for `scenario.samples()` samples.
/// `progress(k, n)` is called after every sample (for a progress display; may do nothing).
pub fn run(
    scenario: &Scenario,
    controller: &mut dyn Controller,
    mut progress: impl FnMut(usize, usize),
) -> Result<ClosedLoopLog, ClosedLoopError> {
    let ts = scenario.controller.ts;
    let n = scenario.samples();
    let mut plant = plant_from_scenario(scenario)?;
    let delay = scenario.plant.delay;
    let mut history = StateHistory::new(plant.state());
    let mut applied = AppliedInputs::new(scenario.controller.delay, ts);
    let mut y = plant.measure();
    let mut estimator = estimator_from_scenario(scenario, y)?;
    // The first estimate is the measurement itself with no disturbance (the EKF starts at
    // `y` with `d = 0`, so its first update leaves both): the warm-up sees what the first
    // step will see.
    controller.warm_up(&y, 0.0);
    let mut log = ClosedLoopLog {
        ts,
        rows: Vec::with_capacity(n),
    };
    let mut u_prev = 0.0;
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
                None => runtime::estimator::Estimate { x: y, d: [0.0] },
            },
        };
        let start = Instant::now();
        let out = controller.step(t, &estimate.x, estimate.d[0]);
        let solve_us = start.elapsed().as_secs_f64() * 1e6;
        // The disturbance at the sample time, before the plant moves on.
        let tau2 = plant.disturbance_at(t)[0];
        let (u, status, ok) = if out.u.is_finite() {
            (out.u, out.status, out.ok)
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
        let mut peak = x_now[3].abs();
        plant.advance_with(&[u], ts, |s| {
            peak = peak.max(s.x[3].abs());
            if delay > 0.0 {
                history.push(s.t, s.x, t + ts - delay);
            }
        })?;
        log.rows.push(LogRow {
            t,
            x: x_now,
            u,
            tau2,
            y,
            x_hat: estimate.x,
            tau2_hat: estimate.d[0],
            status,
            ok,
            iterations: out.iterations,
            solve_us,
            peak_abs_theta1_dot: peak,
        });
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
pub struct AppliedInputs {
    /// Newest first; zero before the start.
    applied: Vec<f64>,
    delay: f64,
    ts: f64,
}

impl AppliedInputs {
    /// No input applied yet; `delay` \[s\] >= 0, `ts` \[s\] > 0.
    pub fn new(delay: f64, ts: f64) -> Self {
        let n = if delay > 0.0 && ts > 0.0 {
            (delay / ts).floor() as usize + 2
        } else {
            1
        };
        AppliedInputs {
            applied: vec![0.0; n],
            delay: delay.max(0.0),
            ts,
        }
    }

    /// Records `u` (applied from this sample on) and advances `estimator` from this measured
    /// instant to the next.
    pub fn advance<M: Model<4, 1, 1>>(
        &mut self,
        estimator: &mut Estimator<M, 4, 1, 1, 5>,
        u: f64,
    ) -> Result<(), runtime::estimator::EstimatorError> {
        let n = self.applied.len();
        self.applied.copy_within(0..n - 1, 1);
        self.applied[0] = u;
        if self.delay <= 0.0 {
            return estimator.predict(&[u]);
        }
        let (whole, part) = runtime::controller::dead_time_split(self.delay, self.ts);
        estimator.predict_piecewise(&[
            ([self.applied[whole + 1]], part),
            ([self.applied[whole]], self.ts - part),
        ])
    }
}

/// The plant's states at its integration steps over the last dead time, for a delayed
/// measurement (linear interpolation between steps; before `t = 0` the initial state).
struct StateHistory {
    rows: std::collections::VecDeque<(f64, [f64; 4])>,
}

impl StateHistory {
    fn new(x0: [f64; 4]) -> Self {
        let mut rows = std::collections::VecDeque::new();
        rows.push_back((0.0, x0));
        StateHistory { rows }
    }

    /// Records the state at `t`, dropping the rows no query at or after `keep_from` needs.
    fn push(&mut self, t: f64, x: [f64; 4], keep_from: f64) {
        self.rows.push_back((t, x));
        while self.rows.len() > 2 && self.rows[1].0 <= keep_from {
            self.rows.pop_front();
        }
    }

    /// The state at `t` (clamped to the recorded span).
    fn at(&self, t: f64) -> [f64; 4] {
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
