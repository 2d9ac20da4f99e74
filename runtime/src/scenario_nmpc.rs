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
use crate::controller::{ControllerSettings, NmpcController, SolveMode, StepOutcome, StepReport};
use crate::error::NmpcError;
use crate::problem::{Bounds, OcpDefinition, Softening, StateBound, TerminalCost};
use crate::scenario::{BoundKind, ControllerConfig, IterationMode, Scenario, TerminalKind};

/// The OCP a scenario's `[controller]` section describes.
pub fn ocp_from_config(c: &ControllerConfig) -> OcpDefinition<4, 1> {
    let mut ocp = OcpDefinition::furuta_default();
    ocp.ts = c.ts;
    ocp.prediction_horizon = c.hp;
    ocp.control_horizon = c.hc;
    ocp.state_weight = [
        [c.q[0], 0.0, 0.0, 0.0],
        [0.0, c.q[1], 0.0, 0.0],
        [0.0, 0.0, c.q[2], 0.0],
        [0.0, 0.0, 0.0, c.q[3]],
    ];
    ocp.input_rate_weight = [[c.r]];
    ocp.terminal_cost = match c.terminal_cost {
        TerminalKind::Lqr => TerminalCost::ScaledLqr(OcpDefinition::TERMINAL_SCALE),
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
pub const TARGET_TIME_CONSTANT: f64 = 1.0;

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
    /// The last step's full report (for `furuta control` and diagnostics).
    pub last_report: Option<StepReport<1>>,
}

impl ScenarioNmpc {
    /// Builds the controller of `scenario` (validating its OCP).
    pub fn new(scenario: &Scenario) -> Result<Self, NmpcError> {
        let c = &scenario.controller;
        let inner = NmpcController::new(
            furuta_simplified::Nominal,
            ocp_from_config(c),
            settings_from_config(c),
        )?;
        Ok(ScenarioNmpc {
            inner,
            reference: c.reference,
            use_disturbance: scenario.estimator.enabled,
            last_disturbance: 0.0,
            target_disturbance: 0.0,
            ts: c.ts,
            last_report: None,
        })
    }

    /// The wrapped controller.
    pub fn controller(&self) -> &NmpcController<furuta_simplified::Nominal, 4, 1, 1> {
        &self.inner
    }

    /// The pendulum angle at which the torque `d` is balanced by gravity (near upright).
    fn equilibrium_theta1(&self, d: f64) -> f64 {
        let p = furuta_simplified::Params::NOMINAL;
        let ratio = (d / (p.g * p.m2 * p.l2)).clamp(-0.5, 0.5);
        self.reference[2] - ratio.asin()
    }
}

impl Controller for ScenarioNmpc {
    fn step(&mut self, _t: f64, x: &[f64; 4], d: f64) -> ControlOutput {
        if self.use_disturbance && d.is_finite() {
            let alpha = (self.ts / TARGET_TIME_CONSTANT).min(1.0);
            self.target_disturbance += alpha * (d - self.target_disturbance);
            let filtered = self.target_disturbance;
            if filtered != self.last_disturbance {
                self.last_disturbance = filtered;
                self.inner.solver_mut().set_disturbance(&[filtered]);
                let mut r = self.reference;
                r[2] = self.equilibrium_theta1(filtered);
                // A one-entry reference applies to every stage; it cannot fail.
                let _ = self.inner.solver_mut().set_reference(&[r]);
            }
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
