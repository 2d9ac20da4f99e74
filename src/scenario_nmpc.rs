//! The NMPC as a scenario's controller: [`ScenarioNmpc`] builds an [`NmpcController`] on the
//! simplified model (the design model, nominal parameters) from a scenario's `[controller]`
//! section, and implements [`Controller`] for the closed loop.
//!
//! With the estimator on, the estimated disturbance torque `d`, low-pass filtered (see
//! [`TARGET_TIME_CONSTANT`]), enters the prediction model, and the pendulum's reference is
//! moved to the equilibrium that torque implies,
//! `theta1 = pi - asin(d / (g m2 l2))` (target calculation for offset-free control): with a
//! constant torque the upright is no longer an equilibrium, and insisting on it pulls `theta0`
//! away from its reference.

use generated::furuta_simplified;

use crate::closed_loop::{ControlOutput, Controller};
use crate::scenario::{BoundKind, ControllerConfig, IterationMode, Scenario, TerminalKind};
use runtime::controller::{ControllerSettings, NmpcController, SolveMode, StepOutcome, StepReport};
use runtime::error::NmpcError;
use runtime::problem::{Bounds, OcpDefinition, Softening, StateBound, TerminalCost};

/// The OCP a scenario's `[controller]` section describes.
pub fn ocp_from_config(c: &ControllerConfig) -> OcpDefinition<4, 1> {
    let mut ocp = OcpDefinition::furuta_default();
    ocp.ts = c.ts;
    ocp.prediction_horizon = c.hp;
    ocp.control_horizon = c.hc.clone();
    ocp.state_weight = [
        [c.q[0], 0.0, 0.0, 0.0],
        [0.0, c.q[1], 0.0, 0.0],
        [0.0, 0.0, c.q[2], 0.0],
        [0.0, 0.0, 0.0, c.q[3]],
    ];
    ocp.input_rate_weight = [[c.r]];
    ocp.terminal_cost = match c.terminal_cost {
        TerminalKind::Lqr => {
            TerminalCost::ScaledLqr(c.terminal_scale.unwrap_or(OcpDefinition::TERMINAL_SCALE))
        }
        TerminalKind::LqrPlusStage => TerminalCost::LqrPlusStage(c.terminal_scale.unwrap_or(1.0)),
        TerminalKind::None => TerminalCost::None,
    };
    ocp.reference = c.reference;
    ocp.input_bounds = c.u_max.map(|m| Bounds::symmetric([m]));
    ocp.input_rate_bounds = c.du_max.map(|m| Bounds::symmetric([m]));
    if let Some(substeps) = c.rk4_substeps {
        ocp.substeps = substeps;
    }
    ocp.state_bounds = c
        .theta1_dot_max
        .map(|m| {
            let soft = OcpDefinition::theta1_rate_bound_soft();
            StateBound {
                index: 3,
                lower: -m,
                upper: m,
                softening: match c.theta1_dot_bound {
                    BoundKind::Hard => Softening::Hard,
                    BoundKind::Soft { penalty } => match (soft.softening, penalty) {
                        (
                            Softening::Soft {
                                quadratic_weight, ..
                            },
                            Some(p),
                        ) => Softening::Soft {
                            linear_weight: p,
                            quadratic_weight,
                        },
                        (s, _) => s,
                    },
                },
            }
        })
        .into_iter()
        .collect();
    ocp
}

/// The controller settings a scenario's `[controller]` section describes.
pub fn settings_from_config(c: &ControllerConfig) -> ControllerSettings {
    let mut s = ControllerSettings::furuta();
    match c.mode {
        Some(IterationMode::Rti) => s.mode = SolveMode::RealTimeIteration,
        Some(IterationMode::Sqp) => s.mode = SolveMode::SqpToConvergence,
        None => {}
    }
    s.delay = c.delay;
    s
}

/// A one-word status of a step report (no commas, for the CSV).
pub fn status_word(r: &StepReport<1>) -> String {
    match r.outcome {
        StepOutcome::Solved => format!("{:?}", r.sqp_status).to_lowercase(),
        StepOutcome::Fallback(why) => format!("fallback_{why:?}")
            .to_lowercase()
            .replace([' ', '(', ')', ','], "_"),
    }
}

/// Time constant \[s\] of the first-order filter between the EKF's disturbance estimate and the
/// NMPC. The NMPC holds the disturbance it is given constant over its horizon; given the raw
/// estimate of a 0.1 s pulse it keeps pushing after the pulse has ended (measured on 6.4: peak
/// deviation 0.39 rad, against 0.17 with the EKF off). Filtered, a constant torque still comes
/// through whole (offset-free: the steady theta0 error stays below 0.002 rad with 0.002 N m)
/// while a short pulse mostly does not (6.4: 0.21 rad with 1 s; 0.23 with 0.5 s, 0.19 with
/// 2 s, but 2 s leaves a 0.005 rad theta0 error 10 s after the pulse).
pub const TARGET_TIME_CONSTANT: f64 = 0.25;

/// Distance \[rad\] of the pendulum from its reference beyond which the disturbance estimate
/// is taken as zero: see [`DisturbancePath::gate`].
pub const DISTURBANCE_GATE: f64 = 0.5;

/// Window \[s\] of the running median on the disturbance estimate, before the first-order
/// filter: see [`DisturbancePath`].
pub const MEDIAN_WINDOW: f64 = 1.0;

/// How the estimator's disturbance estimate reaches the NMPC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisturbancePath {
    /// Time constant \[s\] of the first-order filter on the estimate.
    pub time_constant: f64,
    /// Window \[s\] of the running median taken before the first-order filter (0: none).
    pub median_window: f64,
    /// The filtered estimate enters the prediction model (held over the horizon).
    pub in_prediction: bool,
    /// The reference moves to the equilibrium the filtered estimate implies.
    pub in_target: bool,
    /// Beyond this distance \[rad\] of the pendulum from its reference the estimate is taken
    /// as zero (during the swing-up the estimate is model mismatch, not a torque).
    pub gate: f64,
}

impl Default for DisturbancePath {
    fn default() -> Self {
        DisturbancePath {
            time_constant: TARGET_TIME_CONSTANT,
            median_window: MEDIAN_WINDOW,
            in_prediction: true,
            in_target: true,
            gate: DISTURBANCE_GATE,
        }
    }
}

/// The NMPC of a scenario, as a closed-loop [`Controller`].
pub struct ScenarioNmpc {
    inner: NmpcController<furuta_simplified::Nominal, 4, 1, 1>,
    reference: [f64; 4],
    use_disturbance: bool,
    last_disturbance: f64,
    /// The disturbance estimate low-pass filtered (time constant [`TARGET_TIME_CONSTANT`]):
    /// what the prediction uses and the reference is moved for.
    target_disturbance: f64,
    ts: f64,
    /// How the disturbance estimate reaches the NMPC.
    pub disturbance_path: DisturbancePath,
    /// The last estimates, newest first (for the running median), and a sorting scratch.
    recent: Vec<f64>,
    scratch: Vec<f64>,
    seen: usize,
    /// The last step's full report (for `furuta control` and diagnostics).
    pub last_report: Option<StepReport<1>>,
}

impl ScenarioNmpc {
    /// Builds the controller of `scenario` (validating its OCP).
    pub fn new(scenario: &Scenario) -> Result<Self, NmpcError> {
        Self::with_settings(scenario, settings_from_config(&scenario.controller))
    }

    /// As [`ScenarioNmpc::new`] with explicit controller settings (for experiments).
    pub fn with_settings(
        scenario: &Scenario,
        settings: ControllerSettings,
    ) -> Result<Self, NmpcError> {
        let c = &scenario.controller;
        let inner = NmpcController::new(furuta_simplified::Nominal, ocp_from_config(c), settings)?;
        Ok(ScenarioNmpc {
            inner,
            reference: c.reference,
            use_disturbance: scenario.estimator.enabled,
            last_disturbance: 0.0,
            target_disturbance: 0.0,
            ts: c.ts,
            disturbance_path: DisturbancePath::default(),
            recent: vec![0.0; 200],
            scratch: vec![0.0; 200],
            seen: 0,
            last_report: None,
        })
    }

    /// The wrapped controller.
    pub fn controller(&self) -> &NmpcController<furuta_simplified::Nominal, 4, 1, 1> {
        &self.inner
    }

    /// Hands the filtered disturbance estimate to the NMPC (prediction and/or target).
    fn apply_disturbance(&mut self) {
        let filtered = self.target_disturbance;
        if filtered == self.last_disturbance {
            return;
        }
        self.last_disturbance = filtered;
        let path = self.disturbance_path;
        if path.in_prediction {
            self.inner.solver_mut().set_disturbance(&[filtered]);
        }
        if path.in_target {
            let mut r = self.reference;
            r[2] = self.equilibrium_theta1(filtered);
            // A one-entry reference applies to every stage; it cannot fail.
            let _ = self.inner.solver_mut().set_reference(&[r]);
        }
    }

    /// The pendulum angle at which the torque `d` is balanced by gravity (near upright).
    fn equilibrium_theta1(&self, d: f64) -> f64 {
        let p = furuta_simplified::Params::NOMINAL;
        let ratio = (d / (p.g * p.m2 * p.l2)).clamp(-0.5, 0.5);
        self.reference[2] - ratio.asin()
    }
}

impl Controller for ScenarioNmpc {
    fn warm_up(&mut self, x: &[f64; 4], d: f64) {
        if self.use_disturbance && d.is_finite() {
            self.target_disturbance = d;
            self.apply_disturbance();
        }
        let _ = self.inner.warm_up(x);
    }

    fn step(&mut self, _t: f64, x: &[f64; 4], d: f64) -> ControlOutput {
        if self.use_disturbance && d.is_finite() {
            // Far from the reference (the swing-up) the estimate is mostly model mismatch at
            // high speed, not a torque to compensate: the disturbance path sees zero there.
            let gate = self.disturbance_path.gate;
            let e = (x[2] - self.reference[2]).rem_euclid(2.0 * core::f64::consts::PI);
            let far = e.min(2.0 * core::f64::consts::PI - e) > gate;
            let d = if far { 0.0 } else { d };
            let n = self.recent.len();
            self.recent.copy_within(0..n - 1, 1);
            self.recent[0] = d;
            self.seen += 1;
            let w = ((self.disturbance_path.median_window / self.ts).round() as usize).clamp(1, n);
            let m = w.min(self.seen);
            let d = if m > 1 {
                self.scratch[..m].copy_from_slice(&self.recent[..m]);
                self.scratch[..m].sort_unstable_by(f64::total_cmp);
                if m % 2 == 1 {
                    self.scratch[m / 2]
                } else {
                    0.5 * (self.scratch[m / 2 - 1] + self.scratch[m / 2])
                }
            } else {
                d
            };
            let alpha = (self.ts / self.disturbance_path.time_constant).min(1.0);
            self.target_disturbance += alpha * (d - self.target_disturbance);
            self.apply_disturbance();
        }
        let report = self.inner.step(x);
        self.last_report = Some(report);
        ControlOutput {
            u: report.input[0],
            status: status_word(&report),
            ok: report.outcome == StepOutcome::Solved,
            iterations: report.sqp_iterations as u32,
        }
    }
}
