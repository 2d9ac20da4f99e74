//! Scenario files: one TOML file per seed simulation (`scenarios/6.4-disturbance.toml`), read
//! into a typed [`Scenario`] and checked before anything runs.
//!
//! The reader walks the TOML document itself (on `toml::de::DeTable`, which keeps the byte span
//! of every key and value) rather than going through `serde`, so that every refusal names the
//! file, the full key (`controller.hc`) and the line and column, for all kinds of mistake alike:
//! syntax, unknown key, wrong type, missing key, value out of range, `Hc > Hp`.
//!
//! # Format
//!
//! ```toml
//! description = "what this run shows"   # optional
//! duration = 20.0                        # s, > 0
//! initial_state = [0.0, 0.0, 0.0, 0.0]   # theta0, theta0_dot, theta1, theta1_dot (hanging at rest)
//!
//! [controller]
//! model = "furuta_simplified"  # optional: the model the NMPC and EKF predict with (any model of
//!                           # `generated`, see crate::models; default furuta_simplified). Every
//!                           # state vector below has its length and order
//! ts = 0.05                 # sample time [s], > 0
//! hp = 10                   # prediction horizon [samples], >= 1
//! hc = 10                   # control horizon: free moves, 1 <= hc <= hp (blocks 1, ..., 1,
//!                           # hp - hc + 1), or block lengths, each >= 1, summing to hp: [5, 5]
//! q = [4.0, 0.9, 9.0, 1.0]  # diag(Q), each >= 0
//! r = 0.01                  # weight R on du, > 0 (the QP needs R positive definite)
//! du_reading = "weight"     # how the seed's "du = 0.01" is read: "weight" (R) or "hard-bound" (du_max)
//! du_max = 0.01             # optional: hard bound |u(k) - u(k-1)| <= du_max [N m], > 0
//! terminal_cost = "lqr-plus-stage"  # "lqr-plus-stage" (discrete LQR cost-to-go at the upright
//!                           # point added to the stage cost at Hp), "lqr" (the cost-to-go in
//!                           # place of it) or "none"
//! terminal_scale = 1.0      # optional: factor on the cost-to-go, > 0 (default 1 for
//!                           # "lqr-plus-stage", OcpDefinition::TERMINAL_SCALE for "lqr"; not
//!                           # with "none")
//! delay = 0.0               # optional: dead time [s] the controller compensates, from the
//!                           # instant a measurement describes to the instant its input acts
//! u_max = 0.35              # optional: |u| <= u_max [N m], > 0
//! theta1_dot_max = 14.5     # optional (Furuta shorthand): |theta1_dot| <= bound [rad/s], > 0
//! theta1_dot_bound = "hard" # "hard" or "soft" (slack with an exact penalty)
//! soft_penalty = 1000.0     # optional: the soft bound's penalty weight, > 0 (only with
//!                           # theta1_dot_bound = "soft"; theta1_dot_bound needs theta1_dot_max)
//! reference = [0.0, 0.0, 3.141592653589793, 0.0]  # optional, default: the pendulum at pi, rest 0
//! rk4_substeps = 1          # optional: RK4 substeps per interval in the prediction, >= 1
//! mode = "rti"              # optional: "rti" (real-time iteration) or "sqp" (to convergence)
//! qp_method = "auto"        # optional: which QP method comes first, "auto" (the default:
//!                           # from Hp = 25 the Riccati methods for input bounds alone, the
//!                           # condensed active set with rate, state or output rows),
//!                           # "riccati" or "condensed" (that one for every QP and horizon)
//! prediction_feedback = "tvlqr"  # optional: pre-stabilised predictions, "tvlqr" (Riccati along
//!                           # the linearisation) or "lqr" (the upright gain): the input of stage
//!                           # i is the plan's plus K(i) (x(i) - plan) plus the offset of its
//!                           # block, and the hc blocks' offsets are the only free variables
//!                           # (runtime::PredictionFeedback); default none
//! prediction_feedback_region = 50.0  # optional: feed back only stages whose planned state has
//!                           # an upright-LQR cost-to-go (x - r)'P(x - r) <= this, > 0 (default:
//!                           # every stage); needs prediction_feedback
//! output_costs_outside_region = true  # optional: the output cost terms only at stages outside
//!                           # that region (energy shaping off near the upright); default false
//!
//! [controller.prediction_feedback_pump]  # optional, needs prediction_feedback = "lqr" and a
//!                           # region: outside the region the prediction's first input is the
//!                           # energy pump limit tanh(gain (target - E) s / limit) in place of 0
//!                           # (runtime::EnergyPump; docs/hc2.md)
//! energy = "pendulum_energy"  # the output E to pump (a model output's name)
//! phase = "pump_phase"      # the output s: an input of its sign raises E
//! target = "upright"        # a number, or "upright": E at the controller's reference
//! gain = 0.5                # >= 0
//! limit = 0.2               # > 0: the pump's largest input, below u_max
//!
//! [controller.state_bounds]  # optional: |x_i| <= max on any state, by name
//! s = { max = 0.45, limit = 0.5, kind = "soft", penalty = 1000.0 }  # limit (>= max, default
//!                           # max): the physical bound checked in the plant; kind hard | soft
//!                           # (default hard); penalty only on a soft bound
//!
//! [[controller.output_costs]]  # optional, repeatable: weight * (y - reference)^2 on a model
//! output = "energy"         # output (the model's output names; "energy" = T + V always exists)
//! weight = 1.0              # >= 0
//! reference = "upright"     # a number, or "upright": the output at the controller's reference
//!                           # state with zero input
//! stages = "both"           # "stage" (1..Hp-1), "terminal" (Hp) or "both" (1..=Hp)
//!
//! [controller.output_bounds]  # optional: min <= y <= max on model outputs, by name, at 1..=Hp
//! tip_height = { min = -0.1, kind = "soft", penalty = 1000.0 }  # min and/or max (min <= max);
//!                           # kind hard | soft (default hard), penalty as for state bounds
//! # output_bound_points = 10  # ([controller], optional, 1..=100, default 1) points per sample
//!                           # interval at which the output bounds hold: 1 the samples only,
//!                           # P > 1 also at t + k ts / P, k = 1..P-1 (runtime::OutputBound)
//!
//! [metrics]                 # optional
//! pendulum = "theta1"       # the angle coordinate the swing-up metrics watch (default: the
//!                           # model's last angle coordinate)
//!
//! [plant]
//! model = "full"            # any model with the controller's states: "furuta_full",
//!                           # "furuta_simplified", "cartpole" ("full", "simplified": Furuta)
//! dt = 0.001                # RK4 step [s], 0 < dt <= ts
//! delay = 0.0               # optional: measurement dead time [s] of the simulated rig
//!                           # (default: the controller's delay)
//! [plant.params]            # optional: parameter overrides, e.g. m2 = 0.03
//!
//! [disturbance]             # optional
//! constant = 0.0            # constant torque on the pendulum [N m]
//! pulse = { start = 10.0, duration = 0.1, magnitude = 0.01 }
//!
//! [noise]                   # optional: uniform sensor noise
//! amplitude = 0.01          # half-width, one number or four, >= 0
//! seed = 1                  # generator seed (integer >= 0)
//!
//! [estimator]               # optional (default: off)
//! enabled = true
//! state_noise = [1e-6, 1e-4, 1e-6, 1e-4]  # optional: process noise variances per state
//! disturbance_noise = 1e-6  # optional: random-walk variance of tau2 per sample
//! measurement_noise = [3.3e-5, 3.3e-5, 3.3e-5, 3.3e-5]  # optional: measurement variances
//!
//! [limits]                  # optional: raise the refusal of absurd sizes (defaults below)
//! max_samples = 200000      # controller samples, duration / ts
//! max_plant_steps = 20000000  # plant RK4 steps, duration / dt
//! max_horizon_steps = 2000  # RK4 steps along the prediction, hp * rk4_substeps
//! ```

use std::ops::Range;
use std::path::{Path, PathBuf};

use toml::de::{DeTable, DeValue};
use toml::Spanned;

use runtime::problem::ControlHorizon;

/// What kind of mistake a scenario file has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScenarioErrorKind {
    /// The file cannot be read.
    Unreadable,
    /// The file is not valid TOML.
    Syntax,
    /// A key this format does not have.
    UnknownKey,
    /// A value of the wrong type (e.g. a string where a number belongs).
    WrongType,
    /// A required key is absent.
    Missing,
    /// A value out of its range, or inconsistent with another (`hc > hp`).
    Invalid,
}

/// A refused scenario file: which file, where, which key, and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    /// The file.
    pub file: PathBuf,
    /// 1-based line, when the mistake has a place.
    pub line: Option<usize>,
    /// 1-based column (in characters), when the mistake has a place.
    pub column: Option<usize>,
    /// The full dotted key, e.g. `controller.hc`, when there is one.
    pub key: Option<String>,
    /// The kind of mistake.
    pub kind: ScenarioErrorKind,
    /// What is wrong and what was expected.
    pub message: String,
}

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(col) = self.column {
                write!(f, ":{col}")?;
            }
        }
        write!(f, ": ")?;
        if let Some(key) = &self.key {
            write!(f, "key `{key}`: ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for ScenarioError {}

/// Which terminal cost the NMPC uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminalKind {
    /// None (the seed's eq. 22).
    None,
    /// The discrete LQR cost-to-go at the upright point in place of the stage cost at `Hp`
    /// (times `terminal_scale`, default [`runtime::OcpDefinition::TERMINAL_SCALE`]).
    Lqr,
    /// The discrete LQR cost-to-go added to the stage cost at `Hp` (times `terminal_scale`,
    /// default 1): [`runtime::TerminalCost::LqrPlusStage`].
    LqrPlusStage,
}

/// Which NMPC iteration runs at each sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IterationMode {
    /// Real-time iteration (one QP per sample, prepared before the measurement).
    Rti,
    /// SQP to convergence at every sample.
    Sqp,
}

/// Which QP method a long-horizon QP tries first (`qp_method`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpMethod {
    /// The runtime's default: from `runtime::QpSettings::riccati_min_horizon` on, the Riccati
    /// methods first for a QP whose only inequalities are input bounds, the condensed active
    /// set first for one with rate, state or output rows.
    Auto,
    /// The Riccati methods (sparse QP by stages) first for every QP at every horizon.
    Riccati,
    /// The condensed active set first for every QP at every horizon.
    Condensed,
}

/// How the seed's "du = 0.01 N m" is read (ERRATA.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DuReading {
    /// As the weight R on du in eq. 22 (the plausible reading: see ERRATA.md).
    Weight,
    /// As a hard bound on |u(k) - u(k-1)| per sample (makes swing-up take >= 4 s).
    HardBound,
}

/// Whether an output bound is hard or softened with a slack variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoundKind {
    /// Never violated in the plan (the QP may become infeasible).
    Hard,
    /// Violation allowed at the cost `penalty * slack` (exact penalty; the QP stays feasible).
    Soft {
        /// Penalty weight on the slack (`None`: the controller's default).
        penalty: Option<f64>,
    },
}

/// A bound `|x_i| <= max` on one state, hard or soft, on every predicted stage.
#[derive(Debug, Clone, PartialEq)]
pub struct StateBoundConfig {
    /// The state's name (e.g. `theta1_dot`, `s`).
    pub name: String,
    /// Its index in the model's state vector.
    pub index: usize,
    /// The bound the controller plans with, > 0.
    pub max: f64,
    /// The physical limit the plant is checked against at its integration steps (the
    /// summary's violations), >= `max` (default `max`): a plan that keeps the bound at the
    /// samples can pass it between them, so a controller bound inside the physical one leaves
    /// a margin.
    pub limit: f64,
    /// Hard or soft.
    pub kind: BoundKind,
}

/// The reference of an output cost term.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OutputReference {
    /// A number.
    Value(f64),
    /// The output's value at the controller's reference state with zero input (`"upright"`).
    Upright,
}

/// A nonlinear least-squares cost term `weight * (y - reference)^2` on a model output
/// (`[[controller.output_costs]]`).
#[derive(Debug, Clone, PartialEq)]
pub struct OutputCostConfig {
    /// The output's name.
    pub name: String,
    /// Its index in the model's outputs.
    pub index: usize,
    /// Weight, >= 0.
    pub weight: f64,
    /// Reference.
    pub reference: OutputReference,
    /// Stages.
    pub stages: runtime::OutputStages,
}

/// A bound `min <= y <= max` on a model output (`[controller.output_bounds]`).
#[derive(Debug, Clone, PartialEq)]
pub struct OutputBoundConfig {
    /// The output's name.
    pub name: String,
    /// Its index in the model's outputs.
    pub index: usize,
    /// Lower bound (`-inf`: none).
    pub min: f64,
    /// Upper bound (`+inf`: none).
    pub max: f64,
    /// Hard or soft.
    pub kind: BoundKind,
}

/// Controller settings of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// The model the controller predicts with (a model of `generated`, default
    /// `furuta_simplified`): see [`crate::models`].
    pub model: String,
    /// Sample time Ts \[s\].
    pub ts: f64,
    /// Prediction horizon Hp \[samples\].
    pub hp: usize,
    /// Control horizon: `Moves(Hc)` (`1 <= Hc <= Hp`; the input is held from stage `Hc - 1`
    /// on) or the block lengths (move blocking, each >= 1, summing to Hp).
    pub hc: ControlHorizon,
    /// diag(Q) on `x - r` (one weight per state).
    pub q: Vec<f64>,
    /// Weight R on du.
    pub r: f64,
    /// How this scenario reads the seed's "du = 0.01".
    pub du_reading: DuReading,
    /// Hard bound on |du| per sample, if any.
    pub du_max: Option<f64>,
    /// Terminal cost.
    pub terminal_cost: TerminalKind,
    /// Factor on the LQR cost-to-go (`None`: the terminal kind's default).
    pub terminal_scale: Option<f64>,
    /// Dead time \[s\] the controller compensates (0: none); see
    /// [`runtime::ControllerSettings::delay`].
    pub delay: f64,
    /// |u| <= u_max on every input, if any.
    pub u_max: Option<f64>,
    /// State bounds (`[controller.state_bounds]`, or the Furuta shorthand `theta1_dot_max`).
    pub state_bounds: Vec<StateBoundConfig>,
    /// Output cost terms (`[[controller.output_costs]]`).
    pub output_costs: Vec<OutputCostConfig>,
    /// Output bounds (`[controller.output_bounds]`).
    pub output_bounds: Vec<OutputBoundConfig>,
    /// The reference state (default: the pendulum at `pi`, everything else 0; for the Furuta
    /// pendulum upright at rest, `[0, 0, pi, 0]`).
    pub reference: Vec<f64>,
    /// RK4 substeps per prediction interval (`None`: the controller's default).
    pub rk4_substeps: Option<usize>,
    /// Points per interval at which the output bounds are imposed (`output_bound_points`,
    /// default 1: the samples only; see [`runtime::OcpDefinition::output_bound_points`]).
    pub output_bound_points: usize,
    /// RTI or SQP to convergence (`None`: the controller's default).
    pub mode: Option<IterationMode>,
    /// Which QP method comes first (`qp_method`, default `Auto`).
    pub qp_method: QpMethod,
    /// Online identification of the controller model's parameters (`[controller.identify]`).
    pub identify: Option<crate::identification::IdentifySettings>,
    /// Pre-stabilised predictions with this gain, the `hc` blocks' offsets free
    /// ([`runtime::PredictionFeedback`]; `None`: the moves are free, the default).
    pub prediction_feedback: Option<runtime::FeedbackGain>,
    /// The feedback region of [`runtime::PredictionFeedback::region`] (`INFINITY`: every stage).
    pub prediction_feedback_region: f64,
    /// [`runtime::PredictionFeedback::output_costs_outside`].
    pub output_costs_outside_region: bool,
    /// The energy pump outside the feedback region (`[controller.prediction_feedback_pump]`,
    /// [`runtime::EnergyPump`]).
    pub prediction_feedback_pump: Option<PumpConfig>,
}

/// An energy-pumping prediction policy outside the feedback region
/// (`[controller.prediction_feedback_pump]`, [`runtime::EnergyPump`]), on the first input.
#[derive(Debug, Clone, PartialEq)]
pub struct PumpConfig {
    /// The energy output's name and index.
    pub energy: String,
    /// Index of [`Self::energy`] in the model's outputs.
    pub energy_index: usize,
    /// The phase output's name.
    pub phase: String,
    /// Index of [`Self::phase`] in the model's outputs.
    pub phase_index: usize,
    /// The energy to pump to.
    pub target: OutputReference,
    /// [`runtime::EnergyPump::gain`].
    pub gain: f64,
    /// [`runtime::EnergyPump::limit`].
    pub limit: f64,
}

/// One parameter override of the plant model, kept with its place for later checks.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamOverride {
    /// The parameter's name as written (e.g. `m2`).
    pub name: String,
    /// Its value.
    pub value: f64,
    /// 1-based line in the scenario file.
    pub line: usize,
}

/// Plant settings of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// Which model simulates the plant (a model of `generated` with the controller's states;
    /// the old names `"full"` and `"simplified"` mean `furuta_full` and `furuta_simplified`).
    pub model: String,
    /// RK4 step \[s\].
    pub dt: f64,
    /// Measurement dead time \[s\] of the simulated rig: the controller at `t_k` gets the
    /// state of `t_k - delay` (default: the controller's `delay`).
    pub delay: f64,
    /// Parameter overrides (in file order).
    pub params: Vec<ParamOverride>,
}

/// A rectangular disturbance pulse on the pendulum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// Start \[s\].
    pub start: f64,
    /// Duration \[s\].
    pub duration: f64,
    /// Torque [N m].
    pub magnitude: f64,
}

/// The disturbance torque tau2 of a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DisturbanceConfig {
    /// A constant torque [N m] (0 if absent).
    pub constant: f64,
    /// A pulse, if any.
    pub pulse: Option<Pulse>,
}

/// Uniform sensor noise.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseConfig {
    /// Half-width on each measured state.
    pub amplitude: Vec<f64>,
    /// Generator seed.
    pub seed: u64,
}

/// Estimator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimatorConfig {
    /// Whether the EKF runs (off: the controller takes the measurement).
    pub enabled: bool,
    /// Process-noise variances of the states per sample (`None`: estimator default).
    pub state_noise: Option<Vec<f64>>,
    /// Random-walk variance of the disturbance per sample (`None`: estimator default).
    pub disturbance_noise: Option<f64>,
    /// Measurement-noise variances (`None`: from the noise amplitude, a^2 / 3, or a default).
    pub measurement_noise: Option<Vec<f64>>,
}

/// A checked scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    /// The file it was read from (as given).
    pub file: PathBuf,
    /// The file's stem, e.g. `6.4-disturbance` (names the CSV and plots).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Simulated time \[s\].
    pub duration: f64,
    /// Initial plant state.
    pub initial_state: Vec<f64>,
    /// The controller.
    pub controller: ControllerConfig,
    /// The plant.
    pub plant: PlantConfig,
    /// The disturbance.
    pub disturbance: DisturbanceConfig,
    /// Sensor noise, if any.
    pub noise: Option<NoiseConfig>,
    /// The estimator.
    pub estimator: EstimatorConfig,
    /// The state index of the pendulum the swing-up metrics watch (`[metrics] pendulum`,
    /// default the controller model's last angle coordinate).
    pub pendulum: usize,
    /// The limits on the work of a run (`[limits]`, or the defaults of [`limits`]): a
    /// duration given later (`furuta sweep --duration`) is checked against them too
    /// ([`Scenario::with_duration`]).
    pub limits: WorkLimits,
    /// Where each key was written in the file (for refusals found after reading it, e.g.
    /// when the controller is built).
    pub places: KeyPlaces,
}

/// The line and column (1-based) of every key of a scenario file, by full dotted key
/// (`controller.ts`); empty for a scenario not read from a file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct KeyPlaces(Vec<(String, (usize, usize))>);

impl KeyPlaces {
    /// The line and column of `key` in the file, if it was written there.
    pub fn of(&self, key: &str) -> Option<(usize, usize)> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, p)| *p)
    }
}

impl Scenario {
    /// A refusal of this scenario found after it was read (e.g. when its controller is
    /// built), about `keys` (full dotted keys, the first the main one): placed at the first
    /// of them the file has, naming the others with their lines, then `hint` (what to try).
    pub fn refusal(&self, keys: &[&str], message: String, hint: Option<&str>) -> ScenarioError {
        let main = keys
            .iter()
            .find(|k| self.places.of(k).is_some())
            .or(keys.first());
        let place = main.and_then(|k| self.places.of(k));
        let others: Vec<String> = keys
            .iter()
            .filter(|k| Some(*k) != main)
            .map(|k| match self.places.of(k) {
                Some((line, _)) => format!("`{k}` (line {line})"),
                None => format!("`{k}` (not in the file: its default)"),
            })
            .collect();
        let mut message = message;
        if !others.is_empty() {
            message.push_str(&format!(" (with {})", others.join(", ")));
        }
        if let Some(hint) = hint {
            message.push_str(&format!(": {hint}"));
        }
        ScenarioError {
            file: self.file.clone(),
            line: place.map(|p| p.0),
            column: place.map(|p| p.1),
            key: main.map(|k| k.to_string()),
            kind: ScenarioErrorKind::Invalid,
            message,
        }
    }
}

/// The limits on the work one run of a scenario may ask for (`[limits]`; defaults in
/// [`limits`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WorkLimits {
    /// Controller samples, `duration / ts` (`max_samples`).
    pub max_samples: usize,
    /// Plant RK4 steps, `duration / dt` (`max_plant_steps`).
    pub max_plant_steps: usize,
    /// RK4 steps along the prediction, `hp * rk4_substeps` (`max_horizon_steps`).
    pub max_horizon_steps: usize,
}

impl Default for WorkLimits {
    fn default() -> Self {
        WorkLimits {
            max_samples: limits::MAX_SAMPLES,
            max_plant_steps: limits::MAX_PLANT_STEPS,
            max_horizon_steps: limits::MAX_HORIZON_STEPS,
        }
    }
}

/// Which size of a run is above its limit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DurationExcess {
    /// `duration / ts` above `max_samples`.
    Samples,
    /// `duration / dt` above `max_plant_steps`.
    PlantSteps,
}

impl WorkLimits {
    /// Whether a run of `duration` at sample time `ts` and plant step `dt` fits the limits;
    /// otherwise which limit it passes and the message (the same for a file and a flag).
    fn check_duration(
        &self,
        duration: f64,
        ts: f64,
        dt: f64,
    ) -> Result<(), (DurationExcess, String)> {
        let samples = duration / ts;
        if samples.is_nan() || samples > self.max_samples as f64 {
            return Err((
                DurationExcess::Samples,
                format!(
                    "{duration} s at ts = {ts} s is {samples:.3e} controller samples, more than \
                     the limit of {} (raise it with `max_samples` in a `[limits]` table)",
                    self.max_samples
                ),
            ));
        }
        let steps = duration / dt;
        if steps.is_nan() || steps > self.max_plant_steps as f64 {
            return Err((
                DurationExcess::PlantSteps,
                format!(
                    "{duration} s of simulated time at dt = {dt} s is {steps:.3e} plant steps, \
                     more than the limit of {} (raise it with `max_plant_steps` in a \
                     `[limits]` table)",
                    self.max_plant_steps
                ),
            ));
        }
        Ok(())
    }
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            file: path.to_path_buf(),
            line: None,
            column: None,
            key: None,
            kind: ScenarioErrorKind::Unreadable,
            message: format!("cannot read the scenario file: {e}"),
        })?;
        Scenario::parse(&text, path)
    }

    /// Checks a scenario given as text; `file` names it in messages and gives the name.
    pub fn parse(text: &str, file: impl AsRef<Path>) -> Result<Scenario, ScenarioError> {
        let src = Source {
            file: file.as_ref(),
            text,
            places: Default::default(),
        };
        let doc = DeTable::parse(text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            let mut message = e.message().trim().to_string();
            if message == "duplicate key" {
                // Name it: the key written at the start of the error's line.
                let line = text
                    .get(span.start.min(text.len())..)
                    .and_then(|rest| rest.lines().next())
                    .unwrap_or("");
                let key: String = line
                    .trim_start()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
                    .collect();
                if !key.is_empty() {
                    message = format!("duplicate key `{key}`: it is already defined above");
                }
            }
            src.error(
                span,
                None,
                ScenarioErrorKind::Syntax,
                format!("not valid TOML: {message}"),
            )
        })?;
        let name = src
            .file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let mut top = Table::new(&src, doc.get_ref(), String::new());
        // The controller's model first: it gives the length of every state vector below.
        let mut c = top.required_table("controller")?;
        let (model_name, info) = match c.string("model")? {
            None => (
                DEFAULT_MODEL.to_string(),
                crate::models::info(DEFAULT_MODEL).expect("the default model is registered"),
            ),
            Some((m, span)) => match crate::models::info(&m) {
                Some(info) => (m, info),
                None => {
                    return Err(c.invalid(
                        "model",
                        &span,
                        format!(
                            "no model called \"{m}\"; the models are {}",
                            crate::models::names()
                        ),
                    ))
                }
            },
        };
        let nx = info.nx();
        let pendulum_default = info.default_pendulum();
        let description = top.string("description")?.map(|v| v.0).unwrap_or_default();
        let (duration, duration_span) = top.required_f64("duration")?;
        top.check(
            duration > 0.0 && duration.is_finite(),
            "duration",
            &duration_span,
            || format!("must be finite and > 0, found {duration}"),
        )?;
        let initial_state = match top.f64_vec("initial_state", nx)? {
            Some((v, span)) => {
                top.check(plausible_state(&v), "initial_state", &span, || {
                    format!("{v:?}: each value must be within +-{PLAUSIBLE_STATE} (rad, rad/s)")
                })?;
                v
            }
            None => vec![0.0; nx],
        };

        // [metrics]
        let mut pendulum = pendulum_default;
        if let Some(mut m) = top.table("metrics")? {
            if let Some((name, span)) = m.string("pendulum")? {
                match info.state_index(&name).filter(|&i| info.angles[i]) {
                    Some(i) => pendulum = Some(i),
                    None => {
                        let angles: Vec<&str> = (0..nx)
                            .filter(|&i| info.angles[i])
                            .map(|i| info.state_names[i])
                            .collect();
                        return Err(m.invalid(
                            "pendulum",
                            &span,
                            format!(
                                "\"{name}\" is not an angle coordinate of the {model_name} model; \
                                 expected one of: {}",
                                angles.join(", ")
                            ),
                        ));
                    }
                }
            }
            m.finish()?;
        }
        let Some(pendulum) = pendulum else {
            return Err(c.invalid(
                "model",
                &(0..0),
                format!("the {model_name} model has no angle coordinate to swing up"),
            ));
        };

        // [controller]
        let (ts, ts_span) = c.required_f64("ts")?;
        c.check(ts > 0.0 && ts.is_finite(), "ts", &ts_span, || {
            format!("the sample time must be finite and > 0, found {ts}")
        })?;
        let (hp, hp_span) = c.required_usize("hp", 1..=usize::MAX)?;
        let hc = c.required_control_horizon("hc", hp)?;
        let (q, q_span) = c.required_f64_vec("q", nx)?;
        c.check(
            q.iter().all(|w| *w >= 0.0 && w.is_finite()),
            "q",
            &q_span,
            || format!("weights must be finite and >= 0, found {q:?}"),
        )?;
        let (r, r_span) = c.required_f64("r")?;
        c.check(r > 0.0 && r.is_finite(), "r", &r_span, || {
            format!(
                "the weight R on du must be finite and > 0 (the controller's QP needs R \
                 positive definite), found {r}"
            )
        })?;
        let du_max = c.positive("du_max")?;
        let (du_reading_text, du_reading_span) = c.required_string("du_reading")?;
        let du_reading = match du_reading_text.as_str() {
            "weight" => DuReading::Weight,
            "hard-bound" => DuReading::HardBound,
            other => {
                return Err(c.invalid(
                    "du_reading",
                    &du_reading_span,
                    format!("expected \"weight\" or \"hard-bound\", found \"{other}\""),
                ))
            }
        };
        c.check(
            du_reading != DuReading::HardBound || du_max.is_some(),
            "du_reading",
            &du_reading_span,
            || "\"hard-bound\" needs `du_max` in [controller]".into(),
        )?;
        let (terminal_text, terminal_span) = c.required_string("terminal_cost")?;
        let terminal_cost = match terminal_text.as_str() {
            "lqr" => TerminalKind::Lqr,
            "lqr-plus-stage" => TerminalKind::LqrPlusStage,
            "none" => TerminalKind::None,
            other => {
                return Err(c.invalid(
                    "terminal_cost",
                    &terminal_span,
                    format!("expected \"lqr-plus-stage\", \"lqr\" or \"none\", found \"{other}\""),
                ))
            }
        };
        let terminal_scale = match c.positive_spanned("terminal_scale")? {
            None => None,
            Some((v, span)) => {
                c.check(
                    terminal_cost != TerminalKind::None,
                    "terminal_scale",
                    &span,
                    || {
                        "scales the LQR cost-to-go, and `terminal_cost = \"none\"` has none: \
                         remove it or choose \"lqr-plus-stage\" or \"lqr\""
                            .into()
                    },
                )?;
                Some(v)
            }
        };
        let max_delay = runtime::ControllerSettings::MAX_DELAY_SAMPLES * ts;
        let delay = match c.f64("delay")? {
            None => 0.0,
            Some((d, span)) => {
                c.check(d >= 0.0 && d <= max_delay, "delay", &span, || {
                    format!(
                        "the dead time must be in [0, {max_delay}] s ({} samples), found {d}",
                        runtime::ControllerSettings::MAX_DELAY_SAMPLES
                    )
                })?;
                d
            }
        };
        let u_max = c.positive("u_max")?;
        let mut state_bounds = Vec::new();
        // The Furuta shorthand: a bound on the state called theta1_dot.
        let theta1_dot_max = c.positive_spanned("theta1_dot_max")?;
        let soft_penalty = c.positive_spanned("soft_penalty")?;
        let theta1_dot_bound = match c.string("theta1_dot_bound")? {
            None => BoundKind::Hard,
            Some((s, span)) => {
                c.check(theta1_dot_max.is_some(), "theta1_dot_bound", &span, || {
                    "needs `theta1_dot_max` in [controller] (the bound it makes hard or soft)"
                        .into()
                })?;
                c.bound_kind(
                    "theta1_dot_bound",
                    &s,
                    &span,
                    soft_penalty.as_ref().map(|p| p.0),
                )?
            }
        };
        if let Some((_, span)) = &soft_penalty {
            c.check(
                matches!(theta1_dot_bound, BoundKind::Soft { .. }),
                "soft_penalty",
                span,
                || {
                    "is the penalty of a soft bound, and there is none: it needs \
                     `theta1_dot_max` with `theta1_dot_bound = \"soft\"` in [controller] (a \
                     hard bound has no penalty)"
                        .into()
                },
            )?;
        }
        if let Some((max, span)) = theta1_dot_max {
            let Some(index) = info.state_index("theta1_dot") else {
                return Err(c.invalid(
                    "theta1_dot_max",
                    &span,
                    format!(
                        "the {model_name} model has no state theta1_dot; bound its states in \
                         [controller.state_bounds]"
                    ),
                ));
            };
            state_bounds.push(StateBoundConfig {
                name: "theta1_dot".into(),
                index,
                max,
                limit: max,
                kind: theta1_dot_bound,
            });
        }
        if let Some(mut sb) = c.table("state_bounds")? {
            let keys: Vec<(String, Range<usize>)> = sb
                .table
                .iter()
                .map(|(k, _)| (k.get_ref().to_string(), k.span()))
                .collect();
            for (name, key_span) in keys {
                let Some(index) = info.state_index(&name) else {
                    return Err(src.error(
                        key_span,
                        Some(sb.full_key(&name)),
                        ScenarioErrorKind::UnknownKey,
                        format!(
                            "not a state of the {model_name} model; expected one of: {}",
                            info.state_names.join(", ")
                        ),
                    ));
                };
                if state_bounds
                    .iter()
                    .any(|b: &StateBoundConfig| b.index == index)
                {
                    return Err(sb.invalid(
                        &name,
                        &key_span,
                        "bounded twice (here and by theta1_dot_max)".into(),
                    ));
                }
                let mut b = sb
                    .table(&name)?
                    .ok_or_else(|| sb.invalid(&name, &key_span, "expected a table".into()))?;
                let (max, max_span) = b.required_f64("max")?;
                b.check(max > 0.0 && max.is_finite(), "max", &max_span, || {
                    format!("must be finite and > 0, found {max}")
                })?;
                let limit = match b.f64("limit")? {
                    None => max,
                    Some((l, span)) => {
                        b.check(l >= max && l.is_finite(), "limit", &span, || {
                            format!("must be finite and >= max = {max}, found {l}")
                        })?;
                        l
                    }
                };
                let penalty = b.positive_spanned("penalty")?;
                let kind = match b.string("kind")? {
                    None => BoundKind::Hard,
                    Some((s, span)) => {
                        b.bound_kind("kind", &s, &span, penalty.as_ref().map(|p| p.0))?
                    }
                };
                b.penalty_needs_soft(&penalty, &kind)?;
                b.finish()?;
                state_bounds.push(StateBoundConfig {
                    name,
                    index,
                    max,
                    limit,
                    kind,
                });
            }
            sb.finish()?;
            state_bounds.sort_by_key(|b| b.index);
        }
        let output_index = |t: &Table<'_, '_>, key: &str, name: &str, span: &Range<usize>| {
            info.output_index(name).ok_or_else(|| {
                t.invalid(
                    key,
                    span,
                    format!(
                        "\"{name}\" is not an output of the {model_name} model; expected one of: {}",
                        info.output_names.join(", ")
                    ),
                )
            })
        };
        let mut output_costs = Vec::new();
        for mut t in c.array_of_tables("output_costs")? {
            let (name, name_span) = t.required_string("output")?;
            let index = output_index(&t, "output", &name, &name_span)?;
            let (weight, w_span) = t.required_f64("weight")?;
            t.check(
                weight >= 0.0 && weight.is_finite(),
                "weight",
                &w_span,
                || format!("must be finite and >= 0, found {weight}"),
            )?;
            let reference = t.required_output_reference("reference")?;
            let (stages_text, stages_span) = t.required_string("stages")?;
            let stages = match stages_text.as_str() {
                "stage" => runtime::OutputStages::Stage,
                "terminal" => runtime::OutputStages::Terminal,
                "both" => runtime::OutputStages::Both,
                other => {
                    return Err(t.invalid(
                        "stages",
                        &stages_span,
                        format!("expected \"stage\", \"terminal\" or \"both\", found \"{other}\""),
                    ))
                }
            };
            t.finish()?;
            output_costs.push(OutputCostConfig {
                name,
                index,
                weight,
                reference,
                stages,
            });
        }
        let mut output_bounds = Vec::new();
        if let Some(mut ob) = c.table("output_bounds")? {
            let keys: Vec<(String, Range<usize>)> = ob
                .table
                .iter()
                .map(|(k, _)| (k.get_ref().to_string(), k.span()))
                .collect();
            for (name, key_span) in keys {
                let Some(index) = info.output_index(&name) else {
                    return Err(src.error(
                        key_span,
                        Some(ob.full_key(&name)),
                        ScenarioErrorKind::UnknownKey,
                        format!(
                            "not an output of the {model_name} model; expected one of: {}",
                            info.output_names.join(", ")
                        ),
                    ));
                };
                let mut b = ob
                    .table(&name)?
                    .ok_or_else(|| ob.invalid(&name, &key_span, "expected a table".into()))?;
                let side =
                    |b: &mut Table<'_, '_>, key: &str| -> Result<Option<f64>, ScenarioError> {
                        match b.f64(key)? {
                            None => Ok(None),
                            Some((v, span)) => {
                                b.check(v.is_finite(), key, &span, || {
                                    format!("must be finite, found {v}")
                                })?;
                                Ok(Some(v))
                            }
                        }
                    };
                let min = side(&mut b, "min")?;
                let max = side(&mut b, "max")?;
                let (min, max) = match (min, max) {
                    (None, None) => {
                        return Err(ob.invalid(&name, &key_span, "give min, max or both".into()))
                    }
                    (lo, hi) => (lo.unwrap_or(f64::NEG_INFINITY), hi.unwrap_or(f64::INFINITY)),
                };
                if min > max {
                    return Err(ob.invalid(
                        &name,
                        &key_span,
                        format!("min = {min} is above max = {max}"),
                    ));
                }
                let penalty = b.positive_spanned("penalty")?;
                let kind = match b.string("kind")? {
                    None => BoundKind::Hard,
                    Some((s, span)) => {
                        b.bound_kind("kind", &s, &span, penalty.as_ref().map(|p| p.0))?
                    }
                };
                b.penalty_needs_soft(&penalty, &kind)?;
                b.finish()?;
                output_bounds.push(OutputBoundConfig {
                    name,
                    index,
                    min,
                    max,
                    kind,
                });
            }
            ob.finish()?;
            output_bounds.sort_by_key(|b| b.index);
        }
        let reference = match c.f64_vec("reference", nx)? {
            Some((v, span)) => {
                c.check(plausible_state(&v), "reference", &span, || {
                    format!("{v:?}: each value must be within +-{PLAUSIBLE_STATE} (rad, rad/s)")
                })?;
                v
            }
            None => {
                let mut r = vec![0.0; nx];
                r[pendulum] = std::f64::consts::PI;
                r
            }
        };
        let mut rk4_span = None;
        let rk4_substeps = match c.usize("rk4_substeps", 1..=usize::MAX)? {
            None => None,
            Some((n, span)) => {
                rk4_span = Some(span);
                Some(n)
            }
        };
        let output_bound_points = c.usize("output_bound_points", 1..=100)?.map_or(1, |v| v.0);
        let identify = match c.table("identify")? {
            None => None,
            Some(mut t) => {
                let s = parse_identify(&mut t, info, &model_name, ts)?;
                t.finish()?;
                Some(s)
            }
        };
        let mode = match c.string("mode")? {
            None => None,
            Some((m, _)) if m == "rti" => Some(IterationMode::Rti),
            Some((m, _)) if m == "sqp" => Some(IterationMode::Sqp),
            Some((other, span)) => {
                return Err(c.invalid(
                    "mode",
                    &span,
                    format!("expected \"rti\" or \"sqp\", found \"{other}\""),
                ))
            }
        };
        let qp_method = match c.string("qp_method")? {
            None => QpMethod::Auto,
            Some((m, _)) if m == "auto" => QpMethod::Auto,
            Some((m, _)) if m == "riccati" => QpMethod::Riccati,
            Some((m, _)) if m == "condensed" => QpMethod::Condensed,
            Some((other, span)) => {
                return Err(c.invalid(
                    "qp_method",
                    &span,
                    format!("expected \"auto\", \"riccati\" or \"condensed\", found \"{other}\""),
                ))
            }
        };
        let prediction_feedback = match c.string("prediction_feedback")? {
            None => None,
            Some((m, _)) if m == "tvlqr" => Some(runtime::FeedbackGain::Tvlqr),
            Some((m, _)) if m == "lqr" => Some(runtime::FeedbackGain::Lqr),
            Some((other, span)) => {
                return Err(c.invalid(
                    "prediction_feedback",
                    &span,
                    format!("expected \"tvlqr\" or \"lqr\", found \"{other}\""),
                ))
            }
        };
        let prediction_feedback_region = match c.positive_spanned("prediction_feedback_region")? {
            None => f64::INFINITY,
            Some((v, span)) => {
                c.check(
                    prediction_feedback.is_some(),
                    "prediction_feedback_region",
                    &span,
                    || "needs `prediction_feedback` in [controller]".into(),
                )?;
                v
            }
        };
        let output_costs_outside_region = match c.bool("output_costs_outside_region")? {
            None => false,
            Some((v, span)) => {
                c.check(
                    !v || prediction_feedback_region.is_finite(),
                    "output_costs_outside_region",
                    &span,
                    || "needs `prediction_feedback_region` in [controller]".into(),
                )?;
                v
            }
        };
        let prediction_feedback_pump = match c.table("prediction_feedback_pump")? {
            None => None,
            Some(mut t) => {
                let (energy, e_span) = t.required_string("energy")?;
                let energy_index = output_index(&t, "energy", &energy, &e_span)?;
                let (phase, p_span) = t.required_string("phase")?;
                let phase_index = output_index(&t, "phase", &phase, &p_span)?;
                let target = t.required_output_reference("target")?;
                let (gain, g_span) = t.required_f64("gain")?;
                t.check(gain >= 0.0 && gain.is_finite(), "gain", &g_span, || {
                    format!("must be finite and >= 0, found {gain}")
                })?;
                let (limit, l_span) = t.required_f64("limit")?;
                t.check(limit > 0.0 && limit.is_finite(), "limit", &l_span, || {
                    format!("must be finite and > 0, found {limit}")
                })?;
                t.check(
                    prediction_feedback == Some(runtime::FeedbackGain::Lqr)
                        && prediction_feedback_region.is_finite(),
                    "gain",
                    &g_span,
                    || {
                        "the pump acts outside the feedback region: needs \
                         `prediction_feedback = \"lqr\"` and `prediction_feedback_region` in \
                         [controller]"
                            .into()
                    },
                )?;
                t.finish()?;
                Some(PumpConfig {
                    energy,
                    energy_index,
                    phase,
                    phase_index,
                    target,
                    gain,
                    limit,
                })
            }
        };
        c.finish()?;
        let controller = ControllerConfig {
            model: model_name.clone(),
            ts,
            hp,
            hc,
            q,
            r,
            du_reading,
            du_max,
            terminal_cost,
            terminal_scale,
            delay,
            u_max,
            state_bounds,
            output_costs,
            output_bounds,
            reference,
            rk4_substeps,
            output_bound_points,
            mode,
            qp_method,
            identify,
            prediction_feedback,
            prediction_feedback_region,
            output_costs_outside_region,
            prediction_feedback_pump,
        };

        // [plant]
        let mut p = top.required_table("plant")?;
        let (model_text, model_span) = p.required_string("model")?;
        let model = match model_text.as_str() {
            "full" => "furuta_full".to_string(),
            "simplified" => "furuta_simplified".to_string(),
            other => other.to_string(),
        };
        let plant_info = match crate::models::info(&model) {
            Some(i) => i,
            None => {
                return Err(p.invalid(
                    "model",
                    &model_span,
                    format!(
                        "no model called \"{model_text}\"; the models are {} (or \"full\", \
                         \"simplified\": the Furuta models)",
                        crate::models::names()
                    ),
                ))
            }
        };
        if let Err(e) = crate::models::check_pair(&model_name, &model) {
            return Err(p.invalid("model", &model_span, e.to_string()));
        }
        let (dt, dt_span) = p.required_f64("dt")?;
        p.check(dt > 0.0 && dt.is_finite(), "dt", &dt_span, || {
            format!("the integration step must be finite and > 0, found {dt}")
        })?;
        p.check(dt <= ts, "dt", &dt_span, || {
            format!("the integration step {dt} exceeds the sample time {ts}")
        })?;
        let plant_delay = match p.f64("delay")? {
            None => controller.delay,
            Some((d, span)) => {
                p.check(d >= 0.0 && d <= max_delay, "delay", &span, || {
                    format!("the dead time must be in [0, {max_delay}] s, found {d}")
                })?;
                d
            }
        };
        let mut params = Vec::new();
        if let Some(mut pp) = p.table("params")? {
            let names: &[&str] = plant_info.parameter_names;
            for (key, _) in pp.table.iter() {
                let name = key.get_ref().to_string();
                if !names.contains(&name.as_str()) {
                    return Err(src.error(
                        key.span(),
                        Some(pp.full_key(&name)),
                        ScenarioErrorKind::UnknownKey,
                        format!(
                            "not a parameter of the {model_text} model; expected one of: {}",
                            names.join(", ")
                        ),
                    ));
                }
                let (value, span) = pp.required_f64_dynamic(&name)?;
                pp.check(value.is_finite(), &name, &span, || "must be finite".into())?;
                // Every parameter of both models is a mass, a length, an inertia, a damping
                // or gravity: a negative one (a damping that creates energy) is a mistake.
                pp.check(value >= 0.0, &name, &span, || {
                    format!("{value}: a physical parameter of the plant must be >= 0")
                })?;
                params.push(ParamOverride {
                    name,
                    value,
                    line: src.line_col(span.start).0,
                });
            }
            params.sort_by_key(|p| p.line);
        }
        p.finish()?;
        let plant = PlantConfig {
            model,
            dt,
            delay: plant_delay,
            params,
        };

        // [disturbance]
        let mut disturbance = DisturbanceConfig::default();
        if let Some(mut d) = top.table("disturbance")? {
            if let Some((v, span)) = d.f64("constant")? {
                d.check(v.is_finite(), "constant", &span, || "must be finite".into())?;
                d.check(v.abs() <= PLAUSIBLE_TORQUE, "constant", &span, || {
                    format!("{v} N m: must be within +-{PLAUSIBLE_TORQUE} N m")
                })?;
                disturbance.constant = v;
            }
            if let Some(mut pulse) = d.table("pulse")? {
                let (start, start_span) = pulse.required_f64("start")?;
                pulse.check(
                    start >= 0.0 && start.is_finite(),
                    "start",
                    &start_span,
                    || format!("must be finite and >= 0, found {start}"),
                )?;
                let (duration, dur_span) = pulse.required_f64("duration")?;
                pulse.check(
                    duration >= 0.0 && duration.is_finite(),
                    "duration",
                    &dur_span,
                    || format!("must be finite and >= 0, found {duration}"),
                )?;
                let (magnitude, mag_span) = pulse.required_f64("magnitude")?;
                pulse.check(magnitude.is_finite(), "magnitude", &mag_span, || {
                    "must be finite".into()
                })?;
                pulse.check(
                    magnitude.abs() <= PLAUSIBLE_TORQUE,
                    "magnitude",
                    &mag_span,
                    || format!("{magnitude} N m: must be within +-{PLAUSIBLE_TORQUE} N m"),
                )?;
                pulse.finish()?;
                disturbance.pulse = Some(Pulse {
                    start,
                    duration,
                    magnitude,
                });
            }
            d.finish()?;
        }

        // [noise]
        let noise = match top.table("noise")? {
            None => None,
            Some(mut n) => {
                let amplitude = n.scalar_or_vec("amplitude", nx)?;
                let (amplitude, amp_span) = amplitude.ok_or_else(|| n.missing("amplitude"))?;
                n.check(
                    amplitude.iter().all(|a| *a >= 0.0 && a.is_finite()),
                    "amplitude",
                    &amp_span,
                    || format!("must be finite and >= 0, found {amplitude:?}"),
                )?;
                let (seed, seed_span) = n.required_integer("seed")?;
                n.check(seed >= 0, "seed", &seed_span, || {
                    format!("must be an integer >= 0, found {seed}")
                })?;
                n.finish()?;
                Some(NoiseConfig {
                    amplitude,
                    seed: seed as u64,
                })
            }
        };

        // [estimator]
        let mut estimator = EstimatorConfig {
            enabled: false,
            state_noise: None,
            disturbance_noise: None,
            measurement_noise: None,
        };
        if let Some(mut e) = top.table("estimator")? {
            estimator.enabled = e.required_bool("enabled")?.0;
            for (key, slot) in [
                ("state_noise", &mut estimator.state_noise),
                ("measurement_noise", &mut estimator.measurement_noise),
            ] {
                if let Some((v, span)) = e.f64_vec(key, nx)? {
                    e.check(
                        v.iter().all(|w| *w > 0.0 && w.is_finite()),
                        key,
                        &span,
                        || format!("variances must be finite and > 0, found {v:?}"),
                    )?;
                    *slot = Some(v);
                }
            }
            estimator.disturbance_noise = e.positive("disturbance_noise")?;
            e.finish()?;
        }
        let limits = check_work_limits(
            &mut top,
            WorkAsked {
                duration,
                duration_span: &duration_span,
                ts,
                hp,
                hp_span: &hp_span,
                rk4_substeps,
                rk4_span: rk4_span.as_ref(),
                dt,
                dt_span: &dt_span,
            },
        )?;
        top.finish()?;

        Ok(Scenario {
            file: src.file.to_path_buf(),
            name,
            description,
            duration,
            initial_state,
            controller,
            plant,
            disturbance,
            noise,
            estimator,
            pendulum,
            limits,
            places: KeyPlaces(
                src.places
                    .take()
                    .into_iter()
                    .map(|(key, offset)| (key, src.line_col(offset)))
                    .collect(),
            ),
        })
    }

    /// The same scenario with the seed's exact controller settings (Hc = 2, no terminal cost,
    /// du = 0.01 read as the weight R): the seed's section 6 as written, which does not swing
    /// up (ERRATA.md, issue 3).
    #[must_use]
    pub fn with_seed_settings(&self) -> Scenario {
        let mut s = self.clone();
        s.controller.hc = ControlHorizon::Moves(2.min(s.controller.hp));
        s.controller.terminal_cost = TerminalKind::None;
        s.controller.du_reading = DuReading::Weight;
        s.controller.r = 0.01;
        s.controller.du_max = None;
        s.controller.output_costs.clear();
        s.controller.output_bounds.clear();
        s.controller.prediction_feedback = None;
        s.controller.prediction_feedback_pump = None;
        s.name = format!("{}-seed", self.name);
        s
    }

    /// The plant model's parameter values (in its `PARAMETER_NAMES` order): the spec's, with
    /// this scenario's overrides (checked against the model's names when the file was read).
    pub fn plant_params(&self) -> Result<Vec<f64>, ScenarioError> {
        let err = |line: Option<usize>, key: String, message: String| ScenarioError {
            file: self.file.clone(),
            line,
            column: None,
            key: Some(key),
            kind: ScenarioErrorKind::Invalid,
            message,
        };
        let info = crate::models::info(&self.plant.model).ok_or_else(|| {
            err(
                None,
                "plant.model".into(),
                format!("no model called \"{}\"", self.plant.model),
            )
        })?;
        let mut values = info.nominal_parameters.to_vec();
        for o in &self.plant.params {
            match info.parameter_names.iter().position(|n| *n == o.name) {
                Some(i) => values[i] = o.value,
                None => {
                    return Err(err(
                        Some(o.line),
                        format!("plant.params.{}", o.name),
                        "no such parameter".into(),
                    ))
                }
            }
        }
        Ok(values)
    }

    /// The controller model's description (names, angles).
    pub fn model_info(&self) -> &'static crate::models::ModelInfo {
        crate::models::info(&self.controller.model).expect("checked when the file was read")
    }

    /// Whether the controller's model is a Furuta pendulum (the seed's mechanism): the
    /// seed's exact settings and the replay page (which draws the Furuta rig) apply only then.
    pub fn is_furuta(&self) -> bool {
        self.controller.model.starts_with("furuta")
    }

    /// The bound on the state called `name`, if the scenario has one.
    pub fn state_bound(&self, name: &str) -> Option<&StateBoundConfig> {
        self.controller.state_bounds.iter().find(|b| b.name == name)
    }

    /// The same scenario running for `duration` seconds instead, checked as the file's
    /// `duration` is (finite, > 0, within [`Scenario::limits`]); `flag` (e.g. `--duration`)
    /// names where the value came from in the message.
    pub fn with_duration(&self, duration: f64, flag: &str) -> Result<Scenario, String> {
        if !(duration.is_finite() && duration > 0.0) {
            return Err(format!(
                "{flag} {duration}: must be finite and > 0 (a time in seconds)"
            ));
        }
        self.limits
            .check_duration(duration, self.controller.ts, self.plant.dt)
            .map_err(|(_, why)| format!("{}: {flag} {duration}: {why}", self.file.display()))?;
        let mut s = self.clone();
        s.duration = duration;
        Ok(s)
    }

    /// The number of controller samples in the run: `round(duration / ts)`.
    pub fn samples(&self) -> usize {
        (self.duration / self.controller.ts).round() as usize
    }
}

/// The default limits on the work one scenario asks for (a user who really wants more raises
/// them in the scenario's `[limits]` table, with the same key names).
pub mod limits {
    /// Controller samples in a run, `duration / ts` (`[limits] max_samples`).
    pub const MAX_SAMPLES: usize = 200_000;
    /// Plant integration steps in a run, `duration / dt` (`[limits] max_plant_steps`).
    pub const MAX_PLANT_STEPS: usize = 20_000_000;
    /// RK4 steps along the prediction horizon, `hp * rk4_substeps`
    /// (`[limits] max_horizon_steps`).
    pub const MAX_HORIZON_STEPS: usize = 2_000;
}

/// The largest magnitude of an initial state or reference value (rad, rad/s): a pendulum a
/// hundred radians (16 turns) from home, or spinning at 100 rad/s, is a typing mistake.
pub const PLAUSIBLE_STATE: f64 = 100.0;

/// The largest disturbance torque (N m), a thousand times the motor's 0.35 N m.
pub const PLAUSIBLE_TORQUE: f64 = 350.0;

/// The controller model of a file that names none.
pub const DEFAULT_MODEL: &str = "furuta_simplified";

/// `[controller.identify]`: the parameters to identify online and how (see
/// [`crate::identification`]).
fn parse_identify(
    t: &mut Table<'_, '_>,
    info: &crate::models::ModelInfo,
    model_name: &str,
    ts: f64,
) -> Result<crate::identification::IdentifySettings, ScenarioError> {
    let mut s = crate::identification::IdentifySettings::default();
    let Some((names, span)) = t.string_vec("parameters")? else {
        return Err(t.missing("parameters"));
    };
    t.check(!names.is_empty(), "parameters", &span, || {
        "name at least one parameter".into()
    })?;
    for (name, span) in names {
        t.check(
            info.parameter_names.contains(&name.as_str()),
            "parameters",
            &span,
            || {
                format!(
                    "{name:?} is not a parameter of the {model_name} model; expected some of: {}",
                    info.parameter_names.join(", ")
                )
            },
        )?;
        s.parameters.push(name);
    }
    if let Some((v, span)) = t.f64("window")? {
        t.check(v.is_finite() && v >= 2.0 * ts, "window", &span, || {
            format!("must be at least two samples ({} s), found {v}", 2.0 * ts)
        })?;
        s.window = v;
    }
    if let Some((v, span)) = t.f64("every")? {
        t.check(v.is_finite() && v >= ts, "every", &span, || {
            format!("must be at least one sample ({ts} s), found {v}")
        })?;
        s.every = v;
    }
    if let Some(v) = t.positive("duration")? {
        s.duration = v;
    }
    if let Some(v) = t.positive("prior")? {
        s.prior = v;
    }
    if let Some(mut sp) = t.table("spreads")? {
        let keys: Vec<(String, Range<usize>)> = sp
            .table
            .iter()
            .map(|(k, _)| (k.get_ref().to_string(), k.span()))
            .collect();
        for (name, key_span) in keys {
            sp.check(s.parameters.contains(&name), &name, &key_span, || {
                format!(
                    "{name:?} is not one of `parameters` ({})",
                    s.parameters.join(", ")
                )
            })?;
            let Some((v, span)) = sp.f64(&name)? else {
                continue;
            };
            sp.check(v.is_finite() && v > 0.0, &name, &span, || {
                format!("the prior spread must be finite and > 0, found {v}")
            })?;
            s.spreads.push((name, v));
        }
        sp.finish()?;
    }
    // A parameter that is zero in the spec is fitted on an absolute scale only with a spread.
    for name in &s.parameters {
        if let Some(i) = info.parameter_names.iter().position(|n| n == name) {
            let v = info.nominal_parameters[i];
            t.check(
                v > 0.0 || s.spreads.iter().any(|(n, _)| n == name),
                "parameters",
                &span,
                || {
                    format!(
                        "{name} = {v} in the {model_name} spec: a parameter that is not positive \
                         is fitted on an absolute scale; give its prior spread in \
                         `spreads = {{ {name} = ... }}`"
                    )
                },
            )?;
        }
    }
    if let Some(v) = t.positive("residual_scale")? {
        s.residual_scale = v;
    }
    if let Some(v) = t.positive("robust_scale")? {
        s.robust_scale = v;
    }
    if let Some((v, _)) = t.usize("substeps", 1..=100)? {
        s.substeps = v;
    }
    if let Some((v, _)) = t.usize("iterations", 1..=20)? {
        s.iterations = v;
    }
    if let Some((v, _)) = t.usize("stop_after", 0..=1000)? {
        s.stop_after = v;
    }
    if let Some((v, span)) = t.f64("significance")? {
        t.check(v.is_finite() && v >= 0.0, "significance", &span, || {
            format!("must be finite and >= 0, found {v}")
        })?;
        s.significance = v;
    }
    if let Some((v, span)) = t.f64("min_change")? {
        t.check(v.is_finite() && v >= 0.0, "min_change", &span, || {
            format!("must be finite and >= 0, found {v}")
        })?;
        s.min_change = v;
    }
    Ok(s)
}

fn plausible_state(v: &[f64]) -> bool {
    v.iter().all(|x| x.abs() <= PLAUSIBLE_STATE)
}

/// The sizes a scenario asks for, with where each was given.
struct WorkAsked<'a> {
    duration: f64,
    duration_span: &'a Range<usize>,
    ts: f64,
    hp: usize,
    hp_span: &'a Range<usize>,
    rk4_substeps: Option<usize>,
    rk4_span: Option<&'a Range<usize>>,
    dt: f64,
    dt_span: &'a Range<usize>,
}

/// Refuses, before anything is allocated or run, a scenario whose run would take absurdly many
/// samples, plant steps or prediction steps; the limits come from `[limits]` (optional) or
/// [`limits`].
fn check_work_limits(
    top: &mut Table<'_, '_>,
    w: WorkAsked<'_>,
) -> Result<WorkLimits, ScenarioError> {
    let mut limits = WorkLimits::default();
    if let Some(mut l) = top.table("limits")? {
        for (key, slot) in [
            ("max_samples", &mut limits.max_samples),
            ("max_plant_steps", &mut limits.max_plant_steps),
            ("max_horizon_steps", &mut limits.max_horizon_steps),
        ] {
            if let Some((n, _)) = l.usize(key, 1..=usize::MAX)? {
                *slot = n;
            }
        }
        l.finish()?;
    }
    let max_horizon_steps = limits.max_horizon_steps;
    match limits.check_duration(w.duration, w.ts, w.dt) {
        Ok(()) => {}
        Err((DurationExcess::Samples, why)) => {
            return Err(top.invalid("duration", w.duration_span, why))
        }
        Err((DurationExcess::PlantSteps, why)) => {
            return Err(top.src.error(
                w.dt_span.clone(),
                Some("plant.dt".into()),
                ScenarioErrorKind::Invalid,
                why,
            ))
        }
    }
    let substeps = w.rk4_substeps.unwrap_or(1);
    let horizon = (w.hp as f64) * (substeps as f64);
    if horizon > max_horizon_steps as f64 {
        // Name the key that is out of proportion: the substeps when they exceed hp.
        let (span, key) = match w.rk4_span {
            Some(span) if substeps > w.hp => (span, "controller.rk4_substeps"),
            _ => (w.hp_span, "controller.hp"),
        };
        return Err(top.src.error(
            span.clone(),
            Some(key.into()),
            ScenarioErrorKind::Invalid,
            format!(
                "hp = {} with rk4_substeps = {substeps} is {horizon} RK4 steps along the \
                 prediction, more than the limit of {max_horizon_steps} (raise it with \
                 `max_horizon_steps` in a `[limits]` table)",
                w.hp
            ),
        ));
    }
    Ok(limits)
}

/// The text being read, for turning spans into lines; records where each key read was found.
struct Source<'a> {
    file: &'a Path,
    text: &'a str,
    places: std::cell::RefCell<Vec<(String, usize)>>,
}

impl Source<'_> {
    /// 1-based line and column (in characters) of byte `offset`.
    fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = offset.min(self.text.len());
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map(|i| i + 1).unwrap_or(0);
        let column = before[line_start..].chars().count() + 1;
        (line, column)
    }

    fn error(
        &self,
        span: Range<usize>,
        key: Option<String>,
        kind: ScenarioErrorKind,
        message: String,
    ) -> ScenarioError {
        let (line, column) = self.line_col(span.start);
        ScenarioError {
            file: self.file.to_path_buf(),
            line: Some(line),
            column: Some(column),
            key,
            kind,
            message,
        }
    }
}

type Value<'i> = Spanned<DeValue<'i>>;

/// A value found in the file with its byte span.
type Found<T> = Option<(T, Range<usize>)>;
/// A value with its span in the file.
type WithSpan<T> = (T, Range<usize>);

/// One table being read: remembers which keys were asked for, so that [`Table::finish`] can
/// refuse the others.
struct Table<'s, 'i> {
    src: &'s Source<'s>,
    table: &'s DeTable<'i>,
    path: String,
    known: Vec<String>,
    /// Where the table starts (for "missing key" messages).
    span_start: usize,
}

impl<'s, 'i> Table<'s, 'i> {
    fn new(src: &'s Source<'s>, table: &'s DeTable<'i>, path: String) -> Self {
        Table {
            src,
            table,
            path,
            known: Vec::new(),
            span_start: 0,
        }
    }

    fn full_key(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_string()
        } else {
            format!("{}.{key}", self.path)
        }
    }

    fn get(&mut self, key: &str) -> Option<&'s Value<'i>> {
        self.known.push(key.to_string());
        let found = self.table.iter().find(|(k, _)| k.get_ref().as_ref() == key);
        if let Some((_, v)) = found {
            // Where the value starts, as the parser's own refusals place a key.
            self.src
                .places
                .borrow_mut()
                .push((self.full_key(key), v.span().start));
        }
        found.map(|(_, v)| v)
    }

    fn invalid(&self, key: &str, span: &Range<usize>, message: String) -> ScenarioError {
        self.src.error(
            span.clone(),
            Some(self.full_key(key)),
            ScenarioErrorKind::Invalid,
            message,
        )
    }

    fn check(
        &self,
        ok: bool,
        key: &str,
        span: &Range<usize>,
        message: impl FnOnce() -> String,
    ) -> Result<(), ScenarioError> {
        if ok {
            Ok(())
        } else {
            Err(self.invalid(key, span, message()))
        }
    }

    fn wrong_type(&self, key: &str, value: &Value<'_>, expected: &str) -> ScenarioError {
        self.src.error(
            value.span(),
            Some(self.full_key(key)),
            ScenarioErrorKind::WrongType,
            format!("expected {expected}, found {}", value.get_ref().type_str()),
        )
    }

    fn missing(&self, key: &str) -> ScenarioError {
        let where_ = if self.path.is_empty() {
            "at the top level".to_string()
        } else {
            format!("in [{}]", self.path)
        };
        self.src.error(
            self.span_start..self.span_start,
            Some(self.full_key(key)),
            ScenarioErrorKind::Missing,
            format!("required key `{key}` is missing {where_}"),
        )
    }

    fn number(&self, key: &str, value: &Value<'_>) -> Result<f64, ScenarioError> {
        let parsed = match value.get_ref() {
            DeValue::Float(f) => f.as_str().replace('_', "").parse::<f64>().ok(),
            DeValue::Integer(i) => i64::from_str_radix(&i.as_str().replace('_', ""), i.radix())
                .ok()
                .map(|v| v as f64),
            _ => return Err(self.wrong_type(key, value, "a number")),
        };
        parsed.ok_or_else(|| {
            self.src.error(
                value.span(),
                Some(self.full_key(key)),
                ScenarioErrorKind::WrongType,
                "not a representable number".into(),
            )
        })
    }

    fn integer(&self, key: &str, value: &Value<'_>) -> Result<i64, ScenarioError> {
        match value.get_ref() {
            DeValue::Integer(i) => i64::from_str_radix(&i.as_str().replace('_', ""), i.radix())
                .map_err(|_| self.wrong_type(key, value, "an integer that fits in 64 bits")),
            _ => Err(self.wrong_type(key, value, "an integer")),
        }
    }

    fn f64(&mut self, key: &str) -> Result<Option<(f64, Range<usize>)>, ScenarioError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => Ok(Some((self.number(key, v)?, v.span()))),
        }
    }

    fn required_f64(&mut self, key: &str) -> Result<(f64, Range<usize>), ScenarioError> {
        self.f64(key)?.ok_or_else(|| self.missing(key))
    }

    /// For tables whose keys are free (parameter overrides): no `known` bookkeeping needed.
    fn required_f64_dynamic(&mut self, key: &str) -> Result<(f64, Range<usize>), ScenarioError> {
        self.required_f64(key)
    }

    /// An optional number that must be > 0 and finite.
    fn positive(&mut self, key: &str) -> Result<Option<f64>, ScenarioError> {
        Ok(self.positive_spanned(key)?.map(|(v, _)| v))
    }

    fn positive_spanned(&mut self, key: &str) -> Result<Found<f64>, ScenarioError> {
        match self.f64(key)? {
            None => Ok(None),
            Some((v, span)) => {
                self.check(v > 0.0 && v.is_finite(), key, &span, || {
                    format!("must be finite and > 0, found {v}")
                })?;
                Ok(Some((v, span)))
            }
        }
    }

    fn required_integer(&mut self, key: &str) -> Result<(i64, Range<usize>), ScenarioError> {
        match self.get(key) {
            None => Err(self.missing(key)),
            Some(v) => Ok((self.integer(key, v)?, v.span())),
        }
    }

    /// An optional integer in `allowed`; one message for every value outside it, negative or
    /// not (`must be an integer >= 1, found 0`).
    fn usize(
        &mut self,
        key: &str,
        allowed: std::ops::RangeInclusive<usize>,
    ) -> Result<Option<(usize, Range<usize>)>, ScenarioError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => {
                let n = self.integer(key, v)?;
                match usize::try_from(n) {
                    Ok(u) if allowed.contains(&u) => Ok(Some((u, v.span()))),
                    _ => {
                        let range = if *allowed.end() == usize::MAX {
                            format!(">= {}", allowed.start())
                        } else {
                            format!("in {}..={}", allowed.start(), allowed.end())
                        };
                        Err(self.invalid(
                            key,
                            &v.span(),
                            format!("must be an integer {range}, found {n}"),
                        ))
                    }
                }
            }
        }
    }

    fn required_usize(
        &mut self,
        key: &str,
        allowed: std::ops::RangeInclusive<usize>,
    ) -> Result<(usize, Range<usize>), ScenarioError> {
        self.usize(key, allowed)?.ok_or_else(|| self.missing(key))
    }

    /// A control horizon: an integer `1 <= hc <= hp` (free moves) or an array of block lengths,
    /// each an integer >= 1, summing to `hp`.
    fn required_control_horizon(
        &mut self,
        key: &str,
        hp: usize,
    ) -> Result<ControlHorizon, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Err(self.missing(key));
        };
        let DeValue::Array(items) = v.get_ref() else {
            if !matches!(v.get_ref(), DeValue::Integer(_)) {
                return Err(self.wrong_type(
                    key,
                    v,
                    "an integer (free moves) or an array of block lengths",
                ));
            }
            let (hc, span) = self.required_usize(key, 1..=usize::MAX)?;
            self.check(hc <= hp, key, &span, || {
                format!("the control horizon Hc = {hc} exceeds the prediction horizon Hp = {hp}")
            })?;
            return Ok(ControlHorizon::Moves(hc));
        };
        let mut blocks = Vec::new();
        for item in items.iter() {
            if !matches!(item.get_ref(), DeValue::Integer(_)) {
                return Err(self.wrong_type(
                    key,
                    item,
                    "an integer or an array of block lengths (integers >= 1)",
                ));
            }
            let n = self.integer(key, item)?;
            self.check(n >= 1, key, &item.span(), || {
                format!("each block length must be an integer >= 1, found {n}")
            })?;
            blocks.push(usize::try_from(n).unwrap_or(usize::MAX));
        }
        self.check(!blocks.is_empty(), key, &v.span(), || {
            "an array of block lengths needs at least one block".into()
        })?;
        let sum = blocks.iter().fold(0usize, |a, &b| a.saturating_add(b));
        self.check(sum == hp, key, &v.span(), || {
            format!(
                "the block lengths {blocks:?} sum to {sum}, not to the prediction horizon Hp = {hp}"
            )
        })?;
        Ok(ControlHorizon::Blocks(blocks))
    }

    fn required_bool(&mut self, key: &str) -> Result<(bool, Range<usize>), ScenarioError> {
        match self.get(key) {
            None => Err(self.missing(key)),
            Some(v) => match v.get_ref() {
                DeValue::Boolean(b) => Ok((*b, v.span())),
                _ => Err(self.wrong_type(key, v, "true or false")),
            },
        }
    }

    fn bool(&mut self, key: &str) -> Result<Option<(bool, Range<usize>)>, ScenarioError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => match v.get_ref() {
                DeValue::Boolean(b) => Ok(Some((*b, v.span()))),
                _ => Err(self.wrong_type(key, v, "true or false")),
            },
        }
    }

    fn string(&mut self, key: &str) -> Result<Option<(String, Range<usize>)>, ScenarioError> {
        match self.get(key) {
            None => Ok(None),
            Some(v) => match v.get_ref() {
                DeValue::String(s) => Ok(Some((s.to_string(), v.span()))),
                _ => Err(self.wrong_type(key, v, "a string")),
            },
        }
    }

    /// An optional array of strings, each with its span.
    fn string_vec(&mut self, key: &str) -> Result<Found<Vec<WithSpan<String>>>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        let DeValue::Array(items) = v.get_ref() else {
            return Err(self.wrong_type(key, v, "an array of strings"));
        };
        let mut out = Vec::new();
        for item in items.iter() {
            match item.get_ref() {
                DeValue::String(text) => out.push((text.to_string(), item.span())),
                _ => return Err(self.wrong_type(key, item, "a string")),
            }
        }
        Ok(Some((out, v.span())))
    }

    fn required_string(&mut self, key: &str) -> Result<(String, Range<usize>), ScenarioError> {
        self.string(key)?.ok_or_else(|| self.missing(key))
    }

    fn f64_vec(&mut self, key: &str, n: usize) -> Result<Found<Vec<f64>>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        let expected = format!("an array of {n} numbers");
        let DeValue::Array(items) = v.get_ref() else {
            return Err(self.wrong_type(key, v, &expected));
        };
        let items: Vec<&Value<'i>> = items.iter().collect();
        if items.len() != n {
            return Err(self.src.error(
                v.span(),
                Some(self.full_key(key)),
                ScenarioErrorKind::WrongType,
                format!("expected {expected}, found {} elements", items.len()),
            ));
        }
        let mut out = vec![0.0; n];
        for (o, item) in out.iter_mut().zip(items) {
            *o = self.number(key, item)?;
        }
        Ok(Some((out, v.span())))
    }

    fn required_f64_vec(
        &mut self,
        key: &str,
        n: usize,
    ) -> Result<(Vec<f64>, Range<usize>), ScenarioError> {
        self.f64_vec(key, n)?.ok_or_else(|| self.missing(key))
    }

    /// One number (used for all `n`) or an array of `n`.
    fn scalar_or_vec(&mut self, key: &str, n: usize) -> Result<Found<Vec<f64>>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        if matches!(v.get_ref(), DeValue::Array(_)) {
            self.f64_vec(key, n)
        } else {
            match v.get_ref() {
                DeValue::Float(_) | DeValue::Integer(_) => {
                    Ok(Some((vec![self.number(key, v)?; n], v.span())))
                }
                _ => Err(self.wrong_type(key, v, &format!("a number or an array of {n} numbers"))),
            }
        }
    }

    /// A bound's `penalty` (with its place) belongs to a soft bound: refused on a hard one,
    /// where it would do nothing (the kind's default is hard).
    fn penalty_needs_soft(
        &self,
        penalty: &Found<f64>,
        kind: &BoundKind,
    ) -> Result<(), ScenarioError> {
        match penalty {
            Some((_, span)) => self.check(
                matches!(kind, BoundKind::Soft { .. }),
                "penalty",
                span,
                || {
                    "is the penalty of a soft bound, and this bound is hard (`kind = \"hard\"` \
                     is the default): add `kind = \"soft\"` or remove it"
                        .into()
                },
            ),
            None => Ok(()),
        }
    }

    /// `"hard"` or `"soft"` (with the soft bound's penalty, if given).
    fn bound_kind(
        &self,
        key: &str,
        text: &str,
        span: &Range<usize>,
        penalty: Option<f64>,
    ) -> Result<BoundKind, ScenarioError> {
        match text {
            "hard" => Ok(BoundKind::Hard),
            "soft" => Ok(BoundKind::Soft { penalty }),
            other => Err(self.invalid(
                key,
                span,
                format!("expected \"hard\" or \"soft\", found \"{other}\""),
            )),
        }
    }

    /// A required finite number, or `"upright"`: the output's value at the reference.
    fn required_output_reference(&mut self, key: &str) -> Result<OutputReference, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Err(self.missing(key));
        };
        match v.get_ref() {
            DeValue::String(text) if text.as_ref() == "upright" => Ok(OutputReference::Upright),
            DeValue::Float(_) | DeValue::Integer(_) => {
                let r = self.number(key, v)?;
                self.check(r.is_finite(), key, &v.span(), || "must be finite".into())?;
                Ok(OutputReference::Value(r))
            }
            _ => Err(self.wrong_type(key, v, "a number or \"upright\"")),
        }
    }

    fn table(&mut self, key: &str) -> Result<Option<Table<'s, 'i>>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(None);
        };
        match v.get_ref() {
            DeValue::Table(t) => {
                let mut sub = Table::new(self.src, t, self.full_key(key));
                sub.span_start = v.span().start;
                Ok(Some(sub))
            }
            _ => Err(self.wrong_type(key, v, "a table")),
        }
    }

    /// An array of tables (`[[key]]`), each named `key[i]` in messages; empty if absent.
    fn array_of_tables(&mut self, key: &str) -> Result<Vec<Table<'s, 'i>>, ScenarioError> {
        let Some(v) = self.get(key) else {
            return Ok(Vec::new());
        };
        let DeValue::Array(items) = v.get_ref() else {
            return Err(self.wrong_type(key, v, "an array of tables ([[...]])"));
        };
        let mut out = Vec::new();
        for (i, item) in items.iter().enumerate() {
            match item.get_ref() {
                DeValue::Table(t) => {
                    let mut sub = Table::new(self.src, t, format!("{}[{i}]", self.full_key(key)));
                    sub.span_start = item.span().start;
                    out.push(sub);
                }
                _ => return Err(self.wrong_type(key, item, "an array of tables ([[...]])")),
            }
        }
        Ok(out)
    }

    fn required_table(&mut self, key: &str) -> Result<Table<'s, 'i>, ScenarioError> {
        self.table(key)?.ok_or_else(|| self.missing(key))
    }

    /// Refuses every key that was not asked for (for free-key tables, all were).
    fn finish(self) -> Result<(), ScenarioError> {
        for (k, _) in self.table.iter() {
            let name = k.get_ref().as_ref();
            if !self.known.iter().any(|known| known == name) {
                let mut expected: Vec<&str> = self.known.iter().map(String::as_str).collect();
                expected.sort_unstable();
                expected.dedup();
                return Err(self.src.error(
                    k.span(),
                    Some(self.full_key(name)),
                    ScenarioErrorKind::UnknownKey,
                    format!("unknown key; expected one of: {}", expected.join(", ")),
                ));
            }
        }
        Ok(())
    }
}
