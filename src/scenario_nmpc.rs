//! The NMPC as a scenario's controller: [`ScenarioNmpc`] builds an [`NmpcController`] on the
//! scenario's controller model (`[controller] model`, nominal parameters; the simplified
//! Furuta model by default) from its `[controller]` section, and implements [`Controller`]
//! for the closed loop; [`controller_for`] picks the model by name.
//!
//! With the estimator on, the estimated disturbance `d`, filtered ([`DisturbancePath`]),
//! enters the prediction model, and the pendulum's reference is moved to the equilibrium that
//! disturbance implies (target calculation for offset-free control): the pendulum angle at
//! which the model at rest has zero acceleration under `d`, by Newton's method on the
//! generated dynamics and their exact Jacobian ([`equilibrium_angle`]; for the Furuta
//! pendulum `theta1 = pi - asin(d / (g m2 l2))`). With a constant torque the upright is no
//! longer an equilibrium, and insisting on it pulls `theta0` away from its reference.

use crate::models::array;
use generated::Model;

use crate::closed_loop::{ClosedLoopError, ControlOutput, Controller};
use crate::identification::{Adapt, IdentifySettings, ParameterFit, Tunable};
use crate::scenario::{
    BoundKind, ControllerConfig, IterationMode, OutputReference, QpMethod, Scenario, TerminalKind,
};
use runtime::controller::{
    dead_time_split, ControllerSettings, NmpcController, SolveMode, StepOutcome, StepReport,
};
use runtime::error::NmpcError;
use runtime::problem::{
    Bounds, ControlHorizon, EnergyPump, OcpDefinition, OutputBound, OutputCost, OutputTerms,
    PredictionFeedback, Softening, StateBound, TerminalCost,
};
use runtime::sqp::SqpSolver;
use runtime::OutputEval;

/// The OCP a scenario's `[controller]` section describes, for a model with `NX` states and
/// `NU` inputs: the Furuta defaults ([`OcpDefinition::furuta_default`]: Ts, Hp, Hc, 2 RK4
/// substeps) with the file's values; `u_max` and `du_max` apply to every input.
pub fn ocp_from_config<const NX: usize, const NU: usize>(
    c: &ControllerConfig,
) -> OcpDefinition<NX, NU> {
    let base = OcpDefinition::furuta_default();
    let mut state_weight = [[0.0; NX]; NX];
    for (i, row) in state_weight.iter_mut().enumerate() {
        row[i] = c.q.get(i).copied().unwrap_or(0.0);
    }
    let mut reference = [0.0; NX];
    for (r, v) in reference.iter_mut().zip(&c.reference) {
        *r = *v;
    }
    let mut input_rate_weight = [[0.0; NU]; NU];
    for (i, row) in input_rate_weight.iter_mut().enumerate() {
        row[i] = c.r;
    }
    let soft = OcpDefinition::theta1_rate_bound_soft();
    OcpDefinition {
        ts: c.ts,
        substeps: c.rk4_substeps.unwrap_or(base.substeps),
        prediction_horizon: c.hp,
        // Pre-stabilised predictions: one input per stage in the iterate, the hc blocks' offsets
        // free.
        control_horizon: match c.prediction_feedback {
            Some(_) => ControlHorizon::Moves(c.hp),
            None => c.hc.clone(),
        },
        state_weight,
        input_rate_weight,
        terminal_cost: match c.terminal_cost {
            TerminalKind::Lqr => {
                TerminalCost::ScaledLqr(c.terminal_scale.unwrap_or(OcpDefinition::TERMINAL_SCALE))
            }
            TerminalKind::LqrPlusStage => {
                TerminalCost::LqrPlusStage(c.terminal_scale.unwrap_or(1.0))
            }
            TerminalKind::None => TerminalCost::None,
        },
        reference,
        input_reference: [0.0; NU],
        input_bounds: c.u_max.map(|m| Bounds::symmetric([m; NU])),
        input_rate_bounds: c.du_max.map(|m| Bounds::symmetric([m; NU])),
        state_bounds: c
            .state_bounds
            .iter()
            .map(|b| StateBound {
                index: b.index,
                lower: -b.max,
                upper: b.max,
                softening: match b.kind {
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
            })
            .collect(),
        outputs: OutputTerms::default(),
        output_bound_points: c.output_bound_points,
        prediction_feedback: c.prediction_feedback.map(|gain| PredictionFeedback {
            offsets: c.hc.clone(),
            gain,
            region: c.prediction_feedback_region,
            output_costs_outside: c.output_costs_outside_region,
            pump: c.prediction_feedback_pump.as_ref().map(|p| EnergyPump {
                energy: p.energy_index,
                phase: p.phase_index,
                // An "upright" target is resolved with the model (`output_terms_from_config`).
                target: match p.target {
                    OutputReference::Value(v) => v,
                    OutputReference::Upright => f64::NAN,
                },
                gain: p.gain,
                limit: p.limit,
                input: 0,
            }),
        }),
    }
}

/// The output cost terms and bounds of a scenario's `[controller]` section
/// (`[[controller.output_costs]]`, `[controller.output_bounds]`) for `model`: a reference
/// `"upright"` is the output at `reference` with zero input; a soft bound's penalty is the
/// state bounds' default unless the file gives one.
pub fn output_terms_from_config<M, const NX: usize, const NU: usize>(
    c: &ControllerConfig,
    model: &M,
    outputs: &OutputEval<M, NX, NU>,
    reference: &[f64; NX],
) -> OutputTerms {
    let soft = OcpDefinition::theta1_rate_bound_soft().softening;
    OutputTerms {
        costs: c
            .output_costs
            .iter()
            .map(|t| OutputCost {
                output: t.index,
                weight: t.weight,
                reference: match t.reference {
                    OutputReference::Value(v) => v,
                    OutputReference::Upright => {
                        outputs.value(model, reference, &[0.0; NU], t.index)
                    }
                },
                stages: t.stages,
            })
            .collect(),
        bounds: c
            .output_bounds
            .iter()
            .map(|b| OutputBound {
                output: b.index,
                lower: b.min,
                upper: b.max,
                softening: match (b.kind, soft) {
                    (BoundKind::Hard, _) => Softening::Hard,
                    (
                        BoundKind::Soft { penalty: Some(p) },
                        Softening::Soft {
                            quadratic_weight, ..
                        },
                    ) => Softening::Soft {
                        linear_weight: p,
                        quadratic_weight,
                    },
                    (BoundKind::Soft { .. }, s) => s,
                },
            })
            .collect(),
    }
}

/// The controller settings a scenario's `[controller]` section describes.
pub fn settings_from_config(c: &ControllerConfig) -> ControllerSettings {
    let mut s = ControllerSettings::furuta();
    match c.mode {
        Some(IterationMode::Rti) => s.mode = SolveMode::RealTimeIteration,
        Some(IterationMode::Sqp) => s.mode = SolveMode::SqpToConvergence,
        None => {}
    }
    match c.qp_method {
        QpMethod::Auto => {}
        QpMethod::Riccati => {
            s.sqp.qp.riccati_min_horizon = 0;
            s.sqp.qp.riccati_all_rows = true;
        }
        QpMethod::Condensed => s.sqp.qp.riccati_min_horizon = usize::MAX,
    }
    s.delay = c.delay;
    s
}

/// A one-word status of a step report (no commas, for the CSV): lower-case words joined by
/// single underscores, e.g. `rtistep`, `fallback_qpfailed_numericalerror`.
pub fn status_word<const NU: usize>(r: &StepReport<NU>) -> String {
    let text = match r.outcome {
        StepOutcome::Solved => format!("{:?}", r.sqp_status),
        StepOutcome::Fallback(why) => format!("fallback_{why:?}"),
    };
    one_word(&text)
}

/// `text` lower-cased with every run of other characters than letters and digits (the
/// brackets and commas of a `Debug` form) made one underscore, none at the ends.
fn one_word(text: &str) -> String {
    text.to_lowercase()
        .split(|c: char| !c.is_ascii_alphanumeric())
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join("_")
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
/// is taken as zero: see [`DisturbancePath::gate`]. 1.5 rad: the bottom half of the swing (the
/// fastest part, where the estimate is mostly model mismatch) is left out. Measured on 6.4
/// with `[disturbance] constant` added (`furuta simulate`, settling time) and by
/// `furuta sweep --mismatch 0.3 --duration 12` (plants that settle): with 0.5 rad (until
/// 18 December) constant torques of -0.02 and -0.01 N m were never caught (the swing-up planned
/// without the torque that pushes back fails, over and over); with 1.5 rad every constant from
/// -0.02 to +0.02 N m (0.74 of the pendulum's largest gravity torque) settles within 3.3 s, and
/// the sweeps keep their figures (50 plants, seeds 7 and 11: 6.4 49 + 49 against 49 + 47, 6.5
/// 49 + 49 against 49 + 48, 6.6 24 + 23 against 24 + 22; 6.5, 300 plants, seed 3: 288 against
/// 290; +-20 %, 100 plants, seeds 7 and 3: 6.4 and 6.5 100, 100, 99, 100 with both). 2 rad
/// lost 3 of 100 6.5 plants at +-20 %.
pub const DISTURBANCE_GATE: f64 = 1.5;

/// Distance \[rad\] of the pendulum from its reference beyond which the online identification
/// keeps the model (`[controller.identify]`): a new model in the middle of the swing-up would
/// leave the one-QP-per-step plan behind.
pub const IDENTIFY_GATE: f64 = 0.5;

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

/// The largest shift of the pendulum's reference the disturbance may cause \[rad\]
/// (`asin(0.87)`: 0.87 of the largest gravity torque; the pendulum can be held up to 1).
pub const MAX_TARGET_SHIFT: f64 = core::f64::consts::FRAC_PI_3;

/// The angle of state `pendulum` near `reference[pendulum]` at which `model` at rest (the
/// other states at `reference`, velocities zero, input `u`) has zero acceleration in the
/// pendulum's rate `rate` under the disturbance `d`: Newton's method with the exact Jacobian,
/// the shift kept within [`MAX_TARGET_SHIFT`].
pub fn equilibrium_angle<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    reference: &[f64; NX],
    pendulum: usize,
    rate: usize,
    u: &[f64; NU],
    d: &[f64; ND],
) -> f64
where
    M: Model<NX, NU, ND>,
{
    let r = reference[pendulum];
    let mut x = *reference;
    for _ in 0..30 {
        let j = model.jacobians(&x, u, d);
        let (f, slope) = (j.xdot[rate], j.dfdx[rate][pendulum]);
        if !(f.is_finite() && slope.is_finite()) || slope == 0.0 {
            break;
        }
        let next = (x[pendulum] - f / slope).clamp(r - MAX_TARGET_SHIFT, r + MAX_TARGET_SHIFT);
        let done = (next - x[pendulum]).abs() <= 1e-15 * (1.0 + r.abs());
        x[pendulum] = next;
        if done {
            break;
        }
    }
    x[pendulum]
}

/// A filtered disturbance estimate on its way to the NMPC: the prediction's disturbance and/or
/// the reference moved to the equilibrium it holds ([`DisturbancePath`]).
#[derive(Clone, Copy, Debug)]
struct DisturbanceUpdate<const NX: usize, const ND: usize> {
    d: [f64; ND],
    reference: [f64; NX],
    pendulum: usize,
    rate: usize,
    path: DisturbancePath,
}

impl<const NX: usize, const ND: usize> DisturbanceUpdate<NX, ND> {
    fn apply<M: Model<NX, NU, ND>, const NU: usize>(self, solver: &mut SqpSolver<M, NX, NU, ND>) {
        if self.path.in_prediction {
            solver.set_disturbance(&self.d);
        }
        if self.path.in_target {
            let mut r = self.reference;
            r[self.pendulum] = equilibrium_angle(
                solver.model(),
                &self.reference,
                self.pendulum,
                self.rate,
                &[0.0; NU],
                &self.d,
            );
            // A one-entry reference applies to every stage; it cannot fail.
            let _ = solver.set_reference(&[r]);
        }
    }
}

/// The NMPC of a scenario on model `M`, as a closed-loop [`Controller`].
pub struct ScenarioNmpc<M, const NX: usize, const NU: usize, const ND: usize> {
    inner: NmpcController<M, NX, NU, ND>,
    reference: [f64; NX],
    pendulum: usize,
    rate: usize,
    use_disturbance: bool,
    last_disturbance: [f64; ND],
    /// The disturbance estimate filtered ([`DisturbancePath`]): what the prediction uses and
    /// the reference is moved for.
    target_disturbance: [f64; ND],
    ts: f64,
    /// How the disturbance estimate reaches the NMPC.
    pub disturbance_path: DisturbancePath,
    /// The last estimates per disturbance, newest first (for the running median), and a
    /// sorting scratch.
    recent: Vec<[f64; ND]>,
    scratch: Vec<f64>,
    seen: usize,
    /// The last step's full report (for `furuta control` and diagnostics).
    pub last_report: Option<StepReport<NU>>,
    /// Online identification of the model's parameters (`[controller.identify]`).
    identify: Option<Box<dyn Adapt<M, NX, NU, ND>>>,
    /// The previous step's state, and the inputs sent at the last two steps (what the plant
    /// ran on between the last two measurements, the dead time included).
    prev_x: Option<[f64; NX]>,
    /// The inputs sent, newest first (as many as the dead time spans, plus two).
    sent: Vec<[f64; NU]>,
    /// Whole samples of dead time.
    delay_samples: usize,
    /// The sample's raw measurement ([`Controller::observe`]), if the loop gives one.
    measurement: Option<[f64; NX]>,
    /// Whether the last step changed the model ([`Controller::model_update`]).
    model_changed: bool,
    /// The measurement of the last step, when its fit is still to be tried
    /// ([`Controller::after_step`]).
    fit_pending: Option<[f64; NX]>,
}

/// How fast the controller model's fastest unstable mode at the reference grows over one
/// sample: the spectral radius `rho` of the discretised `A` (RK4 over `Ts` with the scenario's
/// substeps, at the reference state with zero input and disturbance), as the rate
/// `lambda = ln(rho) / Ts` [1/s] and the growth `rho^Hp` over the prediction horizon. `None`
/// when the model is unknown or the linearisation is not finite.
pub fn reference_instability(scenario: &Scenario) -> Option<(f64, f64)> {
    const SQUARINGS: i32 = 30;
    struct Job<'a>(&'a Scenario);
    impl crate::models::ModelJob for Job<'_> {
        type Output = Option<(f64, f64)>;
        fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
            self,
            model: C,
            _outputs: OutputEval<C, NX, NU>,
        ) -> Self::Output
        where
            C: Model<NX, NU, ND> + Clone + Send + Sync + 'static,
        {
            let ocp = ocp_from_config::<NX, NU>(&self.0.controller);
            if ocp.substeps == 0 || ocp.ts.is_nan() || ocp.ts <= 0.0 {
                return None;
            }
            let a = runtime::rk4_with_sensitivities(
                &model,
                &ocp.reference,
                &[0.0; NU],
                &[0.0; ND],
                ocp.ts,
                ocp.substeps,
            )
            .a;
            // rho = lim ||A^k||^(1/k): A squared 30 times (k = 2^30, so that the constant
            // of ||A^k|| ~ c rho^k, the unstable mode's projector, and the polynomial factor of
            // a Jordan block, such as a cyclic coordinate's, weigh nothing), rescaled at each
            // squaring so that nothing overflows, the scales summed as logarithms.
            let norm = |m: &[[f64; NX]; NX]| m.iter().flatten().fold(0.0f64, |s, v| s.max(v.abs()));
            let (mut m, mut log_scale) = (a, 0.0);
            for _ in 0..SQUARINGS {
                let n = norm(&m);
                if !(n > 0.0 && n.is_finite()) {
                    return None;
                }
                m.iter_mut().flatten().for_each(|v| *v /= n);
                log_scale = 2.0 * (log_scale + n.ln());
                let p = m;
                m = core::array::from_fn(|i| {
                    core::array::from_fn(|j| (0..NX).map(|k| p[i][k] * p[k][j]).sum())
                });
            }
            let n = norm(&m);
            if !(n > 0.0 && n.is_finite()) {
                return None;
            }
            let log_rho = (log_scale + n.ln()) / f64::powi(2.0, SQUARINGS);
            Some((
                log_rho / ocp.ts,
                (log_rho * ocp.prediction_horizon as f64).exp(),
            ))
        }
    }
    crate::models::run_model(&scenario.controller.model, Job(scenario)).ok()?
}

/// The scenario keys an error of the controller's construction is about (the main one
/// first), and what to try.
pub fn keys_of(e: &NmpcError) -> (Vec<&'static str>, Option<&'static str>) {
    use runtime::error::OcpError as O;
    let keys: Vec<&'static str> = match e {
        NmpcError::Ocp(o) => match o {
            O::SamplingTime(_) => vec!["controller.ts"],
            O::Substeps => vec!["controller.rk4_substeps"],
            O::OutputBoundPoints => vec!["controller.output_bound_points"],
            O::Horizons { .. } | O::Blocks { .. } => vec!["controller.hc", "controller.hp"],
            O::FeedbackLayout { .. } => vec!["controller.prediction_feedback", "controller.hc"],
            O::Weight(w) => match *w {
                "state_weight Q" => vec!["controller.q"],
                "input_rate_weight R" => vec!["controller.r"],
                "terminal_cost" => vec!["controller.terminal_scale", "controller.terminal_cost"],
                "prediction_feedback region" => vec!["controller.prediction_feedback_region"],
                "output cost weight" => vec!["controller.output_costs"],
                "soft bound penalty" => vec![
                    "controller.soft_penalty",
                    "controller.state_bounds",
                    "controller.output_bounds",
                ],
                _ => vec![],
            },
            O::EnergyPump(_) => vec!["controller.prediction_feedback_pump"],
            O::Bounds(b) => match *b {
                "input_bounds" => vec!["controller.u_max"],
                "input_rate_bounds" => vec!["controller.du_max"],
                "output_bounds" => vec!["controller.output_bounds"],
                "state_bounds" => vec!["controller.state_bounds", "controller.theta1_dot_max"],
                _ => vec![],
            },
            O::NonFinite("reference") => vec!["controller.reference"],
            O::NonFinite(_) => vec!["controller.output_costs"],
            O::Lqr(_) => vec![
                "controller.terminal_cost",
                "controller.ts",
                "controller.q",
                "controller.r",
            ],
            _ => vec![],
        },
        NmpcError::Setting { name: "delay", .. } => vec!["controller.delay"],
        NmpcError::NeedsClarabel(_) => vec!["controller.state_bounds", "controller.output_bounds"],
        _ => vec![],
    };
    let hint = match e {
        NmpcError::Ocp(runtime::error::OcpError::Lqr(_)) => Some(
            "the LQR cost-to-go at the reference does not exist for this model, sample time \
             and weights; try `terminal_cost = \"none\"` or another `ts`",
        ),
        _ => None,
    };
    (keys, hint)
}

/// A failure to build the controller of `scenario`, said as a refusal of the scenario: the
/// keys involved with their lines (see [`keys_of`]).
fn explain(scenario: &Scenario, e: ClosedLoopError) -> ClosedLoopError {
    match e {
        ClosedLoopError::Controller(inner) => {
            let (mut keys, hint) = keys_of(&inner);
            if keys.is_empty() {
                keys.push("controller");
            }
            ClosedLoopError::Scenario(scenario.refusal(
                &keys,
                format!("the controller cannot be built: {inner}"),
                hint,
            ))
        }
        e => e,
    }
}

/// Builds the NMPC of `scenario` on its controller model, chosen by name, as a boxed
/// [`Controller`] (with `settings`, or the scenario's when `None`). A failure names the
/// scenario keys involved ([`keys_of`]).
pub fn controller_for(
    scenario: &Scenario,
    settings: Option<ControllerSettings>,
) -> Result<Box<dyn Controller + Send>, ClosedLoopError> {
    controller_for_inner(scenario, settings).map_err(|e| explain(scenario, e))
}

fn controller_for_inner(
    scenario: &Scenario,
    settings: Option<ControllerSettings>,
) -> Result<Box<dyn Controller + Send>, ClosedLoopError> {
    struct Build<'a>(&'a Scenario, Option<ControllerSettings>);
    impl crate::models::ModelJob for Build<'_> {
        type Output = Result<Box<dyn Controller + Send>, ClosedLoopError>;
        fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
            self,
            model: C,
            outputs: OutputEval<C, NX, NU>,
        ) -> Self::Output
        where
            C: Model<NX, NU, ND> + Clone + Send + Sync + 'static,
        {
            let settings = self
                .1
                .unwrap_or_else(|| settings_from_config(&self.0.controller));
            Ok(Box::new(ScenarioNmpc::build(
                model, outputs, self.0, settings,
            )?))
        }
    }
    if let Some(identify) = &scenario.controller.identify {
        struct BuildTunable<'a>(&'a Scenario, Option<ControllerSettings>, IdentifySettings);
        impl crate::models::TunableJob for BuildTunable<'_> {
            type Output = Result<Box<dyn Controller + Send>, ClosedLoopError>;
            fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
                self,
                model: C,
                outputs: OutputEval<C, NX, NU>,
            ) -> Self::Output
            where
                C: Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
            {
                let settings = self
                    .1
                    .unwrap_or_else(|| settings_from_config(&self.0.controller));
                let ts = self.0.controller.ts;
                let fraction = dead_time_split(settings.delay, ts).1.clamp(0.0, 0.999 * ts);
                let fit = ParameterFit::new(model, self.2, ts, fraction)
                    .map_err(|e| ClosedLoopError::Identification(e.to_string()))?;
                Ok(Box::new(
                    ScenarioNmpc::build(model, outputs, self.0, settings)?
                        .with_identification(Box::new(fit)),
                ))
            }
        }
        let job = BuildTunable(scenario, settings, identify.clone());
        return crate::models::run_tunable_model(&scenario.controller.model, job)?;
    }
    crate::models::run_model(&scenario.controller.model, Build(scenario, settings))?
}

impl ScenarioNmpc<generated::furuta_simplified::Nominal, 4, 1, 1> {
    /// The controller of a Furuta `scenario` on the simplified model (validating its OCP).
    pub fn new(scenario: &Scenario) -> Result<Self, NmpcError> {
        Self::with_settings(scenario, settings_from_config(&scenario.controller))
    }

    /// As [`ScenarioNmpc::new`] with explicit controller settings (for experiments).
    pub fn with_settings(
        scenario: &Scenario,
        settings: ControllerSettings,
    ) -> Result<Self, NmpcError> {
        let model = generated::furuta_simplified::Nominal;
        Self::build(model, OutputEval::new(&model), scenario, settings)
    }
}

impl<M, const NX: usize, const NU: usize, const ND: usize> ScenarioNmpc<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    /// The controller of `scenario` on `model` (with its `outputs`, for the output terms) with
    /// `settings` (validating its OCP).
    pub fn build(
        model: M,
        outputs: OutputEval<M, NX, NU>,
        scenario: &Scenario,
        settings: ControllerSettings,
    ) -> Result<Self, NmpcError> {
        let c = &scenario.controller;
        let settings_delay = settings.delay;
        let mut ocp = ocp_from_config::<NX, NU>(c);
        ocp.outputs = output_terms_from_config(c, &model, &outputs, &ocp.reference);
        if let (Some(pump), Some(cp)) = (
            ocp.prediction_feedback
                .as_mut()
                .and_then(|pf| pf.pump.as_mut()),
            &c.prediction_feedback_pump,
        ) {
            if cp.target == OutputReference::Upright {
                pump.target = outputs.value(&model, &ocp.reference, &[0.0; NU], pump.energy);
            }
        }
        let reference = ocp.reference;
        let inner = NmpcController::with_outputs(model, ocp, settings, outputs)?;
        let pendulum = scenario.pendulum;
        let rate = crate::models::rate_of(&M::STATE_NAMES, pendulum).unwrap_or(pendulum + 1);
        Ok(ScenarioNmpc {
            inner,
            reference,
            pendulum,
            rate,
            use_disturbance: scenario.estimator.enabled,
            last_disturbance: [0.0; ND],
            target_disturbance: [0.0; ND],
            ts: c.ts,
            disturbance_path: DisturbancePath::default(),
            recent: vec![[0.0; ND]; 200],
            scratch: vec![0.0; 200],
            seen: 0,
            last_report: None,
            identify: None,
            prev_x: None,
            sent: vec![[0.0; NU]; dead_time_split(settings_delay, c.ts).0 + 2],
            delay_samples: dead_time_split(settings_delay, c.ts).0,
            measurement: None,
            model_changed: false,
            fit_pending: None,
        })
    }

    /// Identifies the model's parameters online with `fit` (see [`crate::identification`]).
    pub fn with_identification(mut self, fit: Box<dyn Adapt<M, NX, NU, ND>>) -> Self {
        self.identify = Some(fit);
        self
    }

    /// The identified parameters so far (empty without identification).
    pub fn identified(&self) -> Vec<(String, f64)> {
        self.identify
            .as_ref()
            .map(|i| i.estimate())
            .unwrap_or_default()
    }

    /// Records the last interval (before the step: the inputs sent so far are the ones the
    /// plant ran on).
    fn record(&mut self, x: &[f64; NX]) {
        let Some(id) = self.identify.as_mut() else {
            return;
        };
        // The measurements lag the input's switching instants by the dead time: between the
        // last two, the plant ran on the inputs sent `n + 1` and `n` steps ago.
        if let Some(prev) = self.prev_x {
            let n = self.delay_samples;
            id.record(&prev, &self.sent[n + 1], &self.sent[n], x);
        }
        self.fit_pending = Some(*x);
    }

    /// When a fit is due and takes, hands the model to the NMPC (for its next step: this runs
    /// after the input is out, [`Controller::after_step`]).
    fn adapt(&mut self) {
        let Some(x) = self.fit_pending.take() else {
            return;
        };
        let Some(id) = self.identify.as_mut() else {
            return;
        };
        // The model is changed only near the reference (the catch and after): a new model in
        // the middle of the swing-up would leave the one-QP-per-step plan behind.
        let two_pi = 2.0 * core::f64::consts::PI;
        let e = (x[self.pendulum] - self.reference[self.pendulum]).rem_euclid(two_pi);
        if e.min(two_pi - e) > IDENTIFY_GATE {
            return;
        }
        if let Some(m) = id.maybe_fit(&self.last_disturbance) {
            self.inner.set_model(m);
            self.model_changed = true;
        }
    }

    /// The wrapped controller.
    pub fn controller(&self) -> &NmpcController<M, NX, NU, ND> {
        &self.inner
    }

    /// Hands the filtered disturbance estimate to the NMPC (prediction and/or target) now.
    fn apply_disturbance(&mut self) {
        if let Some(update) = self.disturbance_update() {
            update.apply(self.inner.solver_mut());
        }
    }

    /// The filtered disturbance estimate for the NMPC, if it changed since the last one
    /// handed over (which it then counts as).
    fn disturbance_update(&mut self) -> Option<DisturbanceUpdate<NX, ND>> {
        let filtered = self.target_disturbance;
        if filtered == self.last_disturbance {
            return None;
        }
        self.last_disturbance = filtered;
        Some(DisturbanceUpdate {
            d: filtered,
            reference: self.reference,
            pendulum: self.pendulum,
            rate: self.rate,
            path: self.disturbance_path,
        })
    }

    /// The filtered disturbance after the estimate `d` (gated, running median, low-pass).
    fn filter_disturbance(&mut self, x: &[f64; NX], d: [f64; ND]) {
        // Far from the reference (the swing-up) the estimate is mostly model mismatch at
        // high speed, not a torque to compensate: the disturbance path sees zero there.
        let gate = self.disturbance_path.gate;
        let two_pi = 2.0 * core::f64::consts::PI;
        let e = (x[self.pendulum] - self.reference[self.pendulum]).rem_euclid(two_pi);
        let far = e.min(two_pi - e) > gate;
        let d = if far { [0.0; ND] } else { d };
        let n = self.recent.len();
        self.recent.copy_within(0..n - 1, 1);
        self.recent[0] = d;
        self.seen += 1;
        let w = ((self.disturbance_path.median_window / self.ts).round() as usize).clamp(1, n);
        let m = w.min(self.seen);
        let alpha = (self.ts / self.disturbance_path.time_constant).min(1.0);
        for k in 0..ND {
            let dk = if m > 1 {
                for (s, r) in self.scratch[..m].iter_mut().zip(&self.recent[..m]) {
                    *s = r[k];
                }
                self.scratch[..m].sort_unstable_by(f64::total_cmp);
                if m % 2 == 1 {
                    self.scratch[m / 2]
                } else {
                    0.5 * (self.scratch[m / 2 - 1] + self.scratch[m / 2])
                }
            } else {
                d[k]
            };
            self.target_disturbance[k] += alpha * (dk - self.target_disturbance[k]);
        }
    }
}

impl<M, const NX: usize, const NU: usize, const ND: usize> Controller
    for ScenarioNmpc<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    fn warm_up(&mut self, x: &[f64], d: &[f64]) {
        let (x, d) = (array::<NX>(x), array::<ND>(d));
        if self.use_disturbance && d.iter().all(|v| v.is_finite()) {
            self.target_disturbance = d;
            self.apply_disturbance();
        }
        let _ = self.inner.warm_up(&x);
    }

    fn step(&mut self, _t: f64, x: &[f64], d: &[f64]) -> ControlOutput {
        let (x, d) = (array::<NX>(x), array::<ND>(d));
        let update = if self.use_disturbance && d.iter().all(|v| v.is_finite()) {
            self.filter_disturbance(&x, d);
            self.disturbance_update()
        } else {
            None
        };
        let measured = self.measurement.take().unwrap_or(x);
        self.record(&measured);
        // Where the update cannot move the prepared QP (a moved reference under prediction
        // feedback or output cost terms, a disturbance with output bounds at interior points),
        // given before the step it would make the feedback linearise the whole horizon again
        // (315 of the 400 steps of 6.4-disturbance-hc2, doubling its median step). There the
        // filtered estimate (a 1 s median and a 0.25 s low-pass already) goes into the next
        // preparation instead, one sample later. Elsewhere the prepared QP moves (exactly, or
        // to first order) and the estimate is used at once.
        let solver = self.inner.solver();
        let path = self.disturbance_path;
        let defer = (path.in_target && !solver.reference_moves_prepared_qp())
            || (path.in_prediction && !solver.disturbance_moves_prepared_qp());
        let report = match update {
            Some(u) if defer => self.inner.step_then(&x, |solver| u.apply(solver)),
            Some(u) => {
                u.apply(self.inner.solver_mut());
                self.inner.step(&x)
            }
            None => self.inner.step(&x),
        };
        self.last_report = Some(report);
        if self.identify.is_some() {
            self.prev_x = Some(measured);
            self.sent.rotate_right(1);
            self.sent[0] = report.input;
        }
        ControlOutput {
            u: report.input.to_vec(),
            status: status_word(&report),
            ok: report.outcome == StepOutcome::Solved,
            iterations: report.sqp_iterations as u32,
        }
    }

    fn after_step(&mut self) {
        self.adapt();
    }

    fn model_update(&mut self) -> Option<Vec<f64>> {
        if !core::mem::take(&mut self.model_changed) {
            return None;
        }
        self.identify.as_ref().map(|i| i.parameters())
    }

    fn observe(&mut self, y: &[f64]) {
        if self.identify.is_some() && y.len() == NX {
            self.measurement = Some(array::<NX>(y));
        }
    }

    fn planned_input(&self, k: usize) -> Option<Vec<f64>> {
        self.inner.planned_inputs().get(k).map(|u| u.to_vec())
    }
}
