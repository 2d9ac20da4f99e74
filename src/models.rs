//! The generated models the simulator can run, by the names scenario files give them
//! (`[controller] model`, `[plant] model`).
//!
//! Everything downstream (closed loop, estimator, metrics, CSV columns, plot labels) is
//! generic over the model's dimensions and takes its names and angle coordinates from the
//! generated constants ([`Model::STATE_NAMES`], [`Model::ANGLES`], ...). Adding a model means
//! one `model!` line in `generated` (`generated/src/lib.rs`) and one entry here: [`MODELS`] and the arms of
//! [`run_pair`] / [`run_model`] (the dimensions are const generics, fixed per pair at compile
//! time).

use generated::{cartpole, furuta_full, furuta_simplified, Model};
use runtime::OutputEval;

/// A slice of the simulator's (scenario vectors, a controller's input) as the model's array:
/// its first `N` entries, missing ones 0 (the lengths were checked when the file was read).
pub fn array<const N: usize>(v: &[f64]) -> [f64; N] {
    core::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0))
}

/// The index of the rate of state `i` among `state_names` (`<name>_dot`), if there is one.
pub fn rate_of(state_names: &[&str], i: usize) -> Option<usize> {
    let rate = format!("{}_dot", state_names[i]);
    state_names.iter().position(|n| *n == rate)
}

/// What the simulator knows of a model besides its functions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelInfo {
    /// The name (the spec's `name`).
    pub name: &'static str,
    /// State names in state order (`q0, q0_dot, q1, q1_dot, ...`).
    pub state_names: &'static [&'static str],
    /// Input names.
    pub input_names: &'static [&'static str],
    /// Disturbance names.
    pub disturbance_names: &'static [&'static str],
    /// Per state: a coordinate of kind angle (wrapped, branch-tracked).
    pub angles: &'static [bool],
    /// Parameter names, in the order of [`ModelInfo::nominal_parameters`].
    pub parameter_names: &'static [&'static str],
    /// The spec's parameter values.
    pub nominal_parameters: &'static [f64],
    /// Output names (`generated::Outputs::NAMES`; `"energy"` first).
    pub output_names: &'static [&'static str],
}

impl ModelInfo {
    /// The number of states.
    pub fn nx(&self) -> usize {
        self.state_names.len()
    }

    /// The index of the state called `name`.
    pub fn state_index(&self, name: &str) -> Option<usize> {
        self.state_names.iter().position(|n| *n == name)
    }

    /// The index of the output called `name`.
    pub fn output_index(&self, name: &str) -> Option<usize> {
        self.output_names.iter().position(|n| *n == name)
    }

    /// The default pendulum of a model: its last angle coordinate (theta1 of the Furuta
    /// pendulum, phi of the cart-pole), the coordinate the swing-up metrics watch.
    pub fn default_pendulum(&self) -> Option<usize> {
        self.angles.iter().rposition(|a| *a)
    }
}

macro_rules! info {
    ($m:ident) => {{
        const PARAMS: [f64; $m::NP] = $m::Params::NOMINAL.to_array();
        ModelInfo {
            name: $m::MODEL_NAME,
            state_names: &$m::STATE_NAMES,
            input_names: &$m::INPUT_NAMES,
            disturbance_names: &$m::DISTURBANCE_NAMES,
            angles: &$m::ANGLES,
            parameter_names: &$m::PARAMETER_NAMES,
            nominal_parameters: &PARAMS,
            output_names: &$m::OUTPUT_NAMES,
        }
    }};
}

/// Every model of [`generated`] the simulator can run.
pub const MODELS: [ModelInfo; 3] = [
    info!(furuta_full),
    info!(furuta_simplified),
    info!(cartpole),
];

/// The model called `name`.
pub fn info(name: &str) -> Option<&'static ModelInfo> {
    MODELS.iter().find(|m| m.name == name)
}

/// The names of [`MODELS`], for error messages.
pub fn names() -> String {
    MODELS
        .iter()
        .map(|m| format!("\"{}\"", m.name))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Something to run on a controller model and a plant model of the same dimensions: the
/// controller's model with its spec's parameters as run-time values (`Params::NOMINAL`, so
/// that the estimator can take identified ones, [`crate::closed_loop::Controller::model_update`]),
/// the plant's with the scenario's parameter values (`Params`). `NZ = NX + ND` (the EKF's augmented state).
pub trait PairJob {
    /// What the job returns.
    type Output;
    /// Runs the job on the pair.
    fn run<C, P, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
        self,
        controller: C,
        plant: P,
    ) -> Self::Output
    where
        C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static,
        P: Model<NX, NU, ND> + Clone + Send + Sync + 'static;
}

/// Something to run on a controller model alone (see [`PairJob`]), given with its outputs
/// (for the NMPC's output terms).
pub trait ModelJob {
    /// What the job returns.
    type Output;
    /// Runs the job on the model.
    fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
        self,
        controller: C,
        outputs: OutputEval<C, NX, NU>,
    ) -> Self::Output
    where
        C: Model<NX, NU, ND> + Clone + Send + Sync + 'static;
}

/// As [`ModelJob`], on the model's run-time-parameter handle (`Params`), whose parameters
/// can be changed (online identification).
pub trait TunableJob {
    /// What the job returns.
    type Output;
    /// Runs the job on the model.
    fn run<C, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>(
        self,
        controller: C,
        outputs: OutputEval<C, NX, NU>,
    ) -> Self::Output
    where
        C: crate::identification::Tunable<NX, NU, ND> + Clone + Send + Sync + 'static;
}

/// Why a pair of models cannot be run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    /// No model of that name.
    #[error("no model called \"{0}\"; the models are {models}", models = names())]
    Unknown(String),
    /// The plant's states, inputs or disturbances are not the controller's.
    #[error(
        "the plant model \"{plant}\" (states {plant_states:?}) does not have the states, inputs \
         and disturbances of the controller's model \"{controller}\" (states {controller_states:?})"
    )]
    Mismatch {
        /// The controller's model.
        controller: String,
        /// Its states.
        controller_states: Vec<String>,
        /// The plant's model.
        plant: String,
        /// Its states.
        plant_states: Vec<String>,
    },
    /// The parameter vector has the wrong length.
    #[error("the model \"{model}\" has {expected} parameters, {found} were given")]
    Parameters {
        /// The model.
        model: String,
        /// Its number of parameters.
        expected: usize,
        /// The number given.
        found: usize,
    },
}

/// Checks that a plant model can be simulated under a controller model: the same states,
/// inputs and disturbances, by name and order.
pub fn check_pair(controller: &str, plant: &str) -> Result<(), ModelError> {
    let c = info(controller).ok_or_else(|| ModelError::Unknown(controller.into()))?;
    let p = info(plant).ok_or_else(|| ModelError::Unknown(plant.into()))?;
    if c.state_names != p.state_names
        || c.input_names != p.input_names
        || c.disturbance_names != p.disturbance_names
    {
        return Err(ModelError::Mismatch {
            controller: controller.into(),
            controller_states: c.state_names.iter().map(|s| s.to_string()).collect(),
            plant: plant.into(),
            plant_states: p.state_names.iter().map(|s| s.to_string()).collect(),
        });
    }
    Ok(())
}

fn params<const NP: usize>(model: &str, values: &[f64]) -> Result<[f64; NP], ModelError> {
    values.try_into().map_err(|_| ModelError::Parameters {
        model: model.into(),
        expected: NP,
        found: values.len(),
    })
}

/// Runs `job` on the controller model `controller` and the plant model `plant` with the
/// parameter values `plant_params` (in the plant's [`ModelInfo::parameter_names`] order).
pub fn run_pair<J: PairJob>(
    controller: &str,
    plant: &str,
    plant_params: &[f64],
    job: J,
) -> Result<J::Output, ModelError> {
    check_pair(controller, plant)?;
    use cartpole as cp;
    use furuta_full as ff;
    use furuta_simplified as fs;
    Ok(match (controller, plant) {
        ("furuta_simplified", "furuta_full") => job.run::<_, _, 4, 1, 1, 5>(
            fs::Params::NOMINAL,
            ff::Params::from_array(params(plant, plant_params)?),
        ),
        ("furuta_simplified", "furuta_simplified") => job.run::<_, _, 4, 1, 1, 5>(
            fs::Params::NOMINAL,
            fs::Params::from_array(params(plant, plant_params)?),
        ),
        ("furuta_full", "furuta_full") => job.run::<_, _, 4, 1, 1, 5>(
            ff::Params::NOMINAL,
            ff::Params::from_array(params(plant, plant_params)?),
        ),
        ("furuta_full", "furuta_simplified") => job.run::<_, _, 4, 1, 1, 5>(
            ff::Params::NOMINAL,
            fs::Params::from_array(params(plant, plant_params)?),
        ),
        ("cartpole", "cartpole") => job.run::<_, _, 4, 1, 1, 5>(
            cp::Params::NOMINAL,
            cp::Params::from_array(params(plant, plant_params)?),
        ),
        // check_pair accepted it, so it is a pair of equal dimensions missing above.
        _ => {
            return Err(ModelError::Mismatch {
                controller: controller.into(),
                controller_states: Vec::new(),
                plant: plant.into(),
                plant_states: Vec::new(),
            })
        }
    })
}

/// Runs `job` on the controller model `controller` (its `Nominal` handle).
pub fn run_model<J: ModelJob>(controller: &str, job: J) -> Result<J::Output, ModelError> {
    Ok(match controller {
        "furuta_simplified" => {
            let m = furuta_simplified::Nominal;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        "furuta_full" => {
            let m = furuta_full::Nominal;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        "cartpole" => {
            let m = cartpole::Nominal;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        other => return Err(ModelError::Unknown(other.into())),
    })
}

/// Runs `job` on the controller model `controller` with its spec's parameters as run-time
/// values (its `Params` handle).
pub fn run_tunable_model<J: TunableJob>(controller: &str, job: J) -> Result<J::Output, ModelError> {
    Ok(match controller {
        "furuta_simplified" => {
            let m = furuta_simplified::Params::NOMINAL;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        "furuta_full" => {
            let m = furuta_full::Params::NOMINAL;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        "cartpole" => {
            let m = cartpole::Params::NOMINAL;
            let outputs = OutputEval::new(&m);
            job.run::<_, 4, 1, 1, 5>(m, outputs)
        }
        other => return Err(ModelError::Unknown(other.into())),
    })
}
