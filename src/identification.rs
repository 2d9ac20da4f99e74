//! Online identification of the controller model's parameters from the closed loop's own
//! samples (`[controller.identify]`).
//!
//! The NMPC predicts with a model whose parameters come from a data sheet; a real rig differs.
//! Near the upright the seed's weights give a high-gain (cheap-control) feedback, and a plant
//! whose arm-to-pendulum coupling is 40-60 % stronger than the model's is driven into a growing
//! period-2 oscillation by it (a linear analysis of the +-30 % mismatch sweep predicts exactly
//! the lost plants). The same controller on a model with the plant's own parameters catches
//! every one of them. So the controller fits the parameters it is told to, on a sliding window
//! of the samples it has seen, and takes the fitted model when the fit explains the data
//! clearly better ([`runtime::NmpcController::set_model`]).
//!
//! The fit: `theta_j = ln(p_j / p_j,spec)` for the chosen parameters (a parameter whose spec
//! value is zero, such as an unmodelled damping `b1 = 0`, is fitted on an absolute scale
//! instead: `theta_j = p_j - p_j,spec`, its prior spread given in its own unit,
//! [`IdentifySettings::spreads`], and kept >= 0), minimising
//!
//! ```text
//! sum_k |W (x_{k+1} - Phi(x_k, u; theta))|^2 / s^2  +  sum_j (theta_j / sigma)^2
//! ```
//!
//! over the window, where `Phi` is an RK4 rollout of the model over the sample (with the
//! inputs that were applied over it, the dead time included), `W` weighs a position error as
//! `2 / Ts` times a rate error (a position error over one sample is about `Ts / 2` times the
//! rate error that caused it), `s` is [`IdentifySettings::residual_scale`] and `sigma` the
//! prior spread [`IdentifySettings::prior`] (the data sheet is trusted to about that; for an
//! absolute parameter its spread). A few
//! Gauss-Newton iterations with forward-difference sensitivities in `theta` (the fit is not
//! the controller's hot path: exact parameter Jacobians are not generated) solve it. With
//! little excitation (hanging at rest) the prior keeps the parameters where they are.

use generated::Model;

/// A model whose parameters can be read and replaced at run time (every generated model's
/// `Params`).
pub trait Tunable<const NX: usize, const NU: usize, const ND: usize>:
    Model<NX, NU, ND> + Copy
{
    /// Parameter names, in the order of [`Tunable::parameter`].
    const PARAMETER_NAMES: &'static [&'static str];
    /// Parameter `i`'s value.
    fn parameter(&self, i: usize) -> f64;
    /// The same model with parameter `i` set to `value`.
    fn with_parameter(&self, i: usize, value: f64) -> Self;
}

/// `model` with every parameter set from `values` (in its `PARAMETER_NAMES` order), if
/// `values` has one per parameter.
pub fn with_parameters<M, const NX: usize, const NU: usize, const ND: usize>(
    model: M,
    values: &[f64],
) -> Option<M>
where
    M: Tunable<NX, NU, ND>,
{
    (values.len() == M::PARAMETER_NAMES.len()).then(|| {
        values
            .iter()
            .enumerate()
            .fold(model, |m, (i, &v)| m.with_parameter(i, v))
    })
}

/// Implements [`Tunable`] for a generated model module's `Params`.
macro_rules! impl_tunable {
    ($($m:ident),*) => {$(
        impl Tunable<{ generated::$m::NX }, { generated::$m::NU }, { generated::$m::ND }>
            for generated::$m::Params
        {
            const PARAMETER_NAMES: &'static [&'static str] = &generated::$m::PARAMETER_NAMES;
            fn parameter(&self, i: usize) -> f64 {
                self.to_array()[i]
            }
            fn with_parameter(&self, i: usize, value: f64) -> Self {
                let mut v = self.to_array();
                v[i] = value;
                generated::$m::Params::from_array(v)
            }
        }
    )*};
}
impl_tunable!(furuta_simplified, furuta_full, cartpole);

/// How the parameters are identified (`[controller.identify]`).
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifySettings {
    /// The parameters to fit, by name (of the controller model).
    pub parameters: Vec<String>,
    /// Length of the sliding window of samples \[s\].
    pub window: f64,
    /// Time between fits \[s\].
    pub every: f64,
    /// Fits are made over the first `duration` seconds of the loop (the swing-up and the catch
    /// excite the model well; afterwards the model is kept, so that a disturbance pulse later
    /// on is not mistaken for a change of parameters) \[s\]; infinite: always.
    pub duration: f64,
    /// Prior spread of `ln(p / p_spec)` (0.3: the data sheet within about 30 %).
    pub prior: f64,
    /// Parameters fitted on an absolute scale, with the prior spread of each in its own unit
    /// (`p = p_spec + theta`, kept >= 0): needed for a parameter whose spec value is zero
    /// (`ln` cannot move it), e.g. the motor bearing's damping `b1`.
    pub spreads: Vec<(String, f64)>,
    /// Residual scale `s` of the weighted one-sample prediction error \[rad/s\].
    pub residual_scale: f64,
    /// Scale `c` of the robust (Cauchy) loss on a sample's weighted prediction error, in units
    /// of `residual_scale`: a sample whose error is well above `c` (a disturbance pulse, a
    /// glitch) counts as `c^2 ln(1 + |r|^2 / c^2)`, far less than `|r|^2`.
    pub robust_scale: f64,
    /// RK4 substeps per sample in the fit's rollouts.
    pub substeps: usize,
    /// Gauss-Newton iterations per fit.
    pub iterations: usize,
    /// The fitted model is taken when the fit's decrease of the window's cost, in units of the
    /// residual variance left after the fit (`cost / (rows - parameters)`), is above this: a
    /// likelihood-ratio (F) test, 20 being about the 0.9995 quantile of chi-square with 4
    /// degrees of freedom. Noise alone does not pass it.
    pub significance: f64,
    /// ... and when some parameter moves by more than this fraction (`|ln(p / p_now)|`).
    pub min_change: f64,
    /// After this many fits in a row that keep the model, the identification has converged
    /// and stops (0: never stops).
    pub stop_after: usize,
}

impl Default for IdentifySettings {
    fn default() -> Self {
        IdentifySettings {
            parameters: Vec::new(),
            window: 1.0,
            every: 0.1,
            duration: f64::INFINITY,
            prior: 0.3,
            spreads: Vec::new(),
            residual_scale: 0.01,
            robust_scale: 30.0,
            substeps: 4,
            iterations: 3,
            significance: 20.0,
            min_change: 0.01,
            stop_after: 3,
        }
    }
}

/// One sample interval: the state at its start and end and the inputs applied over it
/// (`u_before` for the first `delay` seconds, then `u`).
#[derive(Debug, Clone, Copy)]
struct Interval<const NX: usize, const NU: usize> {
    x0: [f64; NX],
    u_before: [f64; NU],
    u: [f64; NU],
    x1: [f64; NX],
}

/// The identifier: a window of samples, the accepted parameters, and when to fit next.
#[derive(Debug, Clone)]
pub struct ParameterFit<M, const NX: usize, const NU: usize, const ND: usize> {
    spec: M,
    indices: Vec<usize>,
    spec_values: Vec<f64>,
    /// Per parameter: `None` for a fit of `ln(p / p_spec)`, `Some(spread)` for an absolute one.
    absolute: Vec<Option<f64>>,
    /// The accepted `ln(p / p_spec)` (or `p - p_spec`).
    theta: Vec<f64>,
    settings: IdentifySettings,
    ts: f64,
    delay: f64,
    window: Vec<Interval<NX, NU>>,
    capacity: usize,
    every: usize,
    since_fit: usize,
    /// Intervals recorded, and the last one a fit may use.
    recorded: usize,
    last_fit_interval: usize,
    /// Fits in a row that kept the model.
    kept_in_a_row: usize,
    /// Fits made and models taken (for reports).
    pub fits: usize,
    /// Models taken.
    pub updates: usize,
    // scratch
    jac: Vec<f64>,
    res: Vec<f64>,
}

/// Why an identifier could not be built.
#[derive(Debug, Clone, PartialEq)]
pub enum IdentifyError {
    /// A parameter the model does not have.
    UnknownParameter {
        /// The name asked for.
        name: String,
        /// The model's parameter names.
        known: Vec<String>,
    },
    /// A parameter whose spec value is not positive (the fit is on its logarithm) and that has
    /// no absolute spread.
    NotPositive {
        /// The parameter.
        name: String,
        /// Its spec value.
        value: f64,
    },
    /// A setting out of range.
    Setting {
        /// The setting's key.
        name: &'static str,
        /// What is wrong.
        why: &'static str,
    },
}

impl std::fmt::Display for IdentifyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IdentifyError::UnknownParameter { name, known } => write!(
                f,
                "controller.identify.parameters: unknown parameter {name:?} (the model's: {})",
                known.join(", ")
            ),
            IdentifyError::NotPositive { name, value } => write!(
                f,
                "controller.identify.parameters: {name} = {value} in the spec; a parameter that \
                 is not positive is fitted on an absolute scale: give its prior spread, e.g. \
                 `spreads = {{ {name} = 0.01 }}`"
            ),
            IdentifyError::Setting { name, why } => {
                write!(f, "controller.identify.{name}: {why}")
            }
        }
    }
}

impl std::error::Error for IdentifyError {}

impl<M, const NX: usize, const NU: usize, const ND: usize> ParameterFit<M, NX, NU, ND>
where
    M: Tunable<NX, NU, ND>,
{
    /// An identifier for `model`'s parameters named in `settings`, sampled every `ts`, with
    /// `delay` the fraction of a sample (`0 <= delay < ts`) by which the measurement lags the
    /// input's switching instants (the dead time modulo `ts`: [`Self::record`] takes the inputs
    /// that were applied over the measured interval).
    pub fn new(
        model: M,
        settings: IdentifySettings,
        ts: f64,
        delay: f64,
    ) -> Result<Self, IdentifyError> {
        let mut indices = Vec::new();
        let mut spec_values = Vec::new();
        let mut absolute = Vec::new();
        for (name, spread) in &settings.spreads {
            if !settings.parameters.contains(name) {
                return Err(IdentifyError::Setting {
                    name: "spreads",
                    why: "names a parameter that is not in `parameters`",
                });
            }
            if !(spread.is_finite() && *spread > 0.0) {
                return Err(IdentifyError::Setting {
                    name: "spreads",
                    why: "each spread must be finite and > 0",
                });
            }
        }
        for name in &settings.parameters {
            let Some(i) = M::PARAMETER_NAMES.iter().position(|n| n == name) else {
                return Err(IdentifyError::UnknownParameter {
                    name: name.clone(),
                    known: M::PARAMETER_NAMES.iter().map(|s| s.to_string()).collect(),
                });
            };
            let v = model.parameter(i);
            let spread = settings
                .spreads
                .iter()
                .find(|(n, _)| n == name)
                .map(|&(_, s)| s);
            // A logarithm needs a positive value; an absolute scale a finite one.
            if !v.is_finite() || (spread.is_none() && v <= 0.0) {
                return Err(IdentifyError::NotPositive {
                    name: name.clone(),
                    value: v,
                });
            }
            indices.push(i);
            spec_values.push(v);
            absolute.push(spread);
        }
        let check = |ok: bool, name: &'static str, why: &'static str| {
            if ok {
                Ok(())
            } else {
                Err(IdentifyError::Setting { name, why })
            }
        };
        let s = &settings;
        check(
            !indices.is_empty(),
            "parameters",
            "name at least one parameter",
        )?;
        check(
            s.window.is_finite() && s.window >= 2.0 * ts,
            "window",
            "must be at least two samples",
        )?;
        check(
            s.every.is_finite() && s.every >= ts,
            "every",
            "must be at least one sample",
        )?;
        check(s.duration > 0.0, "duration", "must be > 0")?;
        check(s.prior.is_finite() && s.prior > 0.0, "prior", "must be > 0")?;
        check(
            s.residual_scale.is_finite() && s.residual_scale > 0.0,
            "residual_scale",
            "must be > 0",
        )?;
        check(
            s.robust_scale.is_finite() && s.robust_scale > 0.0,
            "robust_scale",
            "must be > 0",
        )?;
        check(
            (1..=100).contains(&s.substeps),
            "substeps",
            "must be 1..=100",
        )?;
        check(
            (1..=20).contains(&s.iterations),
            "iterations",
            "must be 1..=20",
        )?;
        check(
            s.significance.is_finite() && s.significance >= 0.0,
            "significance",
            "must be finite and >= 0",
        )?;
        check(
            s.min_change.is_finite() && s.min_change >= 0.0,
            "min_change",
            "must be finite and >= 0",
        )?;
        check(
            (0.0..ts).contains(&delay),
            "parameters",
            "takes the dead time's fraction of a sample (0 <= delay < ts)",
        )?;
        let capacity = (s.window / ts).round() as usize;
        let every = (s.every / ts).round().max(1.0) as usize;
        let p = indices.len();
        Ok(ParameterFit {
            spec: model,
            indices,
            spec_values,
            absolute,
            theta: vec![0.0; p],
            ts,
            delay,
            window: Vec::with_capacity(capacity),
            capacity,
            every,
            since_fit: 0,
            recorded: 0,
            last_fit_interval: ((s.duration / ts).min(1e12)) as usize,
            kept_in_a_row: 0,
            fits: 0,
            updates: 0,
            jac: vec![0.0; capacity * NX * p],
            res: vec![0.0; capacity * NX],
            settings,
        })
    }

    /// The model with the accepted parameters.
    pub fn model(&self) -> M {
        self.model_at(&self.theta)
    }

    /// The accepted parameter values, in [`IdentifySettings::parameters`] order.
    pub fn values(&self) -> Vec<f64> {
        (0..self.theta.len())
            .map(|j| self.value(j, self.theta[j]))
            .collect()
    }

    /// Parameter `j`'s value at `t`.
    fn value(&self, j: usize, t: f64) -> f64 {
        let v = self.spec_values[j];
        match self.absolute[j] {
            None => v * t.exp(),
            Some(_) => (v + t).max(0.0),
        }
    }

    /// Parameter `j`'s prior spread (and the unit of its change thresholds).
    fn spread(&self, j: usize) -> f64 {
        self.absolute[j].unwrap_or(self.settings.prior)
    }

    /// Parameter `j`'s change that counts as a move ([`IdentifySettings::min_change`]).
    fn change_unit(&self, j: usize) -> f64 {
        self.absolute[j].unwrap_or(1.0)
    }

    fn model_at(&self, theta: &[f64]) -> M {
        let mut m = self.spec;
        for (j, (&i, &t)) in self.indices.iter().zip(theta).enumerate() {
            m = m.with_parameter(i, self.value(j, t));
        }
        m
    }

    /// Records one sample interval: `x0` at its start, `x1` at its end, `u_before` applied
    /// for the dead time, then `u`. Non-finite data is dropped.
    pub fn record(&mut self, x0: &[f64; NX], u_before: &[f64; NU], u: &[f64; NU], x1: &[f64; NX]) {
        let finite = |a: &[f64]| a.iter().all(|v| v.is_finite());
        if !(finite(x0) && finite(u_before) && finite(u) && finite(x1)) {
            return;
        }
        if self.window.len() == self.capacity {
            self.window.remove(0);
        }
        self.window.push(Interval {
            x0: *x0,
            u_before: *u_before,
            u: *u,
            x1: *x1,
        });
        self.since_fit += 1;
        self.recorded += 1;
    }

    /// Fits when one is due (every [`IdentifySettings::every`], once the window holds a few
    /// samples) with the disturbance `d` in the prediction; returns the new model when it is
    /// taken.
    pub fn maybe_fit(&mut self, d: &[f64; ND]) -> Option<M> {
        let min_samples = (2 * self.indices.len()).max(4).min(self.capacity);
        if self.since_fit < self.every
            || self.window.len() < min_samples
            || self.recorded > self.last_fit_interval
            || self.converged()
        {
            return None;
        }
        self.since_fit = 0;
        self.fits += 1;
        let current = self.theta.clone();
        let cost_now = self.cost(&current, d);
        let mut theta = current.clone();
        let mut cost = cost_now;
        for _ in 0..self.settings.iterations {
            let Some(step) = self.gauss_newton_step(&theta, d) else {
                break;
            };
            // Halve the step until the cost falls (at most a few times).
            let mut alpha = 1.0;
            let mut taken = false;
            for _ in 0..6 {
                let trial: Vec<f64> = theta
                    .iter()
                    .zip(&step)
                    .map(|(t, s)| t + alpha * s)
                    .collect();
                let c = self.cost(&trial, d);
                if c.is_finite() && c < cost {
                    theta = trial;
                    cost = c;
                    taken = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !taken {
                break;
            }
        }
        let dof = (self.window.len() * NX).saturating_sub(theta.len()).max(1) as f64;
        let variance = (cost / dof).max(f64::MIN_POSITIVE);
        let significant = (cost_now - cost) / variance > self.settings.significance;
        let moved = (0..theta.len()).any(|j| {
            (theta[j] - current[j]).abs() > self.settings.min_change * self.change_unit(j)
        });
        if significant && moved {
            self.theta = theta;
            self.updates += 1;
            self.kept_in_a_row = 0;
            Some(self.model())
        } else {
            self.kept_in_a_row += 1;
            None
        }
    }

    /// Whether [`IdentifySettings::stop_after`] fits in a row kept the model (no more fits).
    pub fn converged(&self) -> bool {
        self.settings.stop_after > 0 && self.kept_in_a_row >= self.settings.stop_after
    }

    /// One sample's weighted prediction error into `out`.
    fn residual(&self, m: &M, iv: &Interval<NX, NU>, d: &[f64; ND], out: &mut [f64]) {
        let n = self.settings.substeps;
        let mut x = iv.x0;
        if self.delay > 0.0 {
            let k = ((n as f64) * self.delay / self.ts).ceil().max(1.0) as usize;
            x = runtime::rk4(m, &x, &iv.u_before, d, self.delay, k);
        }
        x = runtime::rk4(m, &x, &iv.u, d, self.ts - self.delay, n);
        let pos_weight = 2.0 / self.ts;
        for i in 0..NX {
            let mut e = iv.x1[i] - x[i];
            if M::ANGLES[i] {
                e = (e + core::f64::consts::PI).rem_euclid(2.0 * core::f64::consts::PI)
                    - core::f64::consts::PI;
            }
            let w = if is_position::<M, NX, NU, ND>(i) {
                pos_weight
            } else {
                1.0
            };
            out[i] = w * e / self.settings.residual_scale;
        }
    }

    /// The fit's cost at `theta`.
    fn cost(&self, theta: &[f64], d: &[f64; ND]) -> f64 {
        let m = self.model_at(theta);
        let mut r = [0.0; NX];
        let mut c = 0.0;
        let c2 = self.settings.robust_scale * self.settings.robust_scale;
        for iv in &self.window {
            self.residual(&m, iv, d, &mut r);
            let n2 = r.iter().map(|v| v * v).sum::<f64>();
            c += c2 * (n2 / c2).ln_1p();
        }
        c + (0..theta.len())
            .map(|j| ((theta[j] - self.theta[j]) / self.spread(j)).powi(2))
            .sum::<f64>()
    }

    /// The Gauss-Newton step at `theta` (forward differences in `theta`).
    fn gauss_newton_step(&mut self, theta: &[f64], d: &[f64; ND]) -> Option<Vec<f64>> {
        let p = theta.len();
        let rows = self.window.len() * NX;
        let m0 = self.model_at(theta);
        let mut res = std::mem::take(&mut self.res);
        let mut jac = std::mem::take(&mut self.jac);
        let c2 = self.settings.robust_scale * self.settings.robust_scale;
        let mut weights = [0.0; 0].to_vec();
        for (k, iv) in self.window.iter().enumerate() {
            let rk = &mut res[k * NX..(k + 1) * NX];
            self.residual(&m0, iv, d, rk);
            // Iteratively reweighted least squares for the Cauchy loss.
            let n2 = rk.iter().map(|v| v * v).sum::<f64>();
            weights.push(1.0 / (1.0 + n2 / c2));
        }
        let mut r = [0.0; NX];
        for j in 0..p {
            let h = 1e-6 * self.change_unit(j);
            let mut t = theta.to_vec();
            t[j] += h;
            let mj = self.model_at(&t);
            for (k, iv) in self.window.iter().enumerate() {
                self.residual(&mj, iv, d, &mut r);
                for i in 0..NX {
                    jac[(k * NX + i) * p + j] = (r[i] - res[k * NX + i]) / h;
                }
            }
        }
        // (J'J + I / sigma^2) step = -(J'r + theta / sigma^2)
        let mut a = vec![0.0; p * p];
        let mut b = vec![0.0; p];
        for row in 0..rows {
            let w = weights[row / NX];
            let jr = &jac[row * p..(row + 1) * p];
            for i in 0..p {
                b[i] -= w * jr[i] * res[row];
                for j in 0..p {
                    a[i * p + j] += w * jr[i] * jr[j];
                }
            }
        }
        for i in 0..p {
            let inv_var = 1.0 / (self.spread(i) * self.spread(i));
            a[i * p + i] += inv_var;
            b[i] -= (theta[i] - self.theta[i]) * inv_var;
        }
        self.res = res;
        self.jac = jac;
        runtime::cholesky_solve(&mut a, &mut b, p).then_some(b)
    }
}

/// What the NMPC of a scenario needs of an identifier (object-safe, so that the controller
/// type does not depend on whether one is on).
pub trait Adapt<M, const NX: usize, const NU: usize, const ND: usize>: Send {
    /// See [`ParameterFit::record`].
    fn record(&mut self, x0: &[f64; NX], u_before: &[f64; NU], u: &[f64; NU], x1: &[f64; NX]);
    /// See [`ParameterFit::maybe_fit`].
    fn maybe_fit(&mut self, d: &[f64; ND]) -> Option<M>;
    /// The accepted values of the identified parameters, with their names.
    fn estimate(&self) -> Vec<(String, f64)>;
    /// Every parameter of the accepted model, in its `PARAMETER_NAMES` order.
    fn parameters(&self) -> Vec<f64>;
}

impl<M, const NX: usize, const NU: usize, const ND: usize> Adapt<M, NX, NU, ND>
    for ParameterFit<M, NX, NU, ND>
where
    M: Tunable<NX, NU, ND> + Send,
{
    fn record(&mut self, x0: &[f64; NX], u_before: &[f64; NU], u: &[f64; NU], x1: &[f64; NX]) {
        ParameterFit::record(self, x0, u_before, u, x1);
    }
    fn maybe_fit(&mut self, d: &[f64; ND]) -> Option<M> {
        ParameterFit::maybe_fit(self, d)
    }
    fn estimate(&self) -> Vec<(String, f64)> {
        self.settings
            .parameters
            .iter()
            .cloned()
            .zip(self.values())
            .collect()
    }
    fn parameters(&self) -> Vec<f64> {
        let m = self.model();
        (0..M::PARAMETER_NAMES.len())
            .map(|i| m.parameter(i))
            .collect()
    }
}

/// Whether state `i` is a coordinate (even index in `q0, q0_dot, q1, q1_dot, ...`).
fn is_position<M: Model<NX, NU, ND>, const NX: usize, const NU: usize, const ND: usize>(
    i: usize,
) -> bool {
    !M::STATE_NAMES[i].ends_with("_dot")
}
