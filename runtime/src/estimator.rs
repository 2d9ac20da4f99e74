//! State estimation: an extended Kalman filter on the state augmented with the unmeasured
//! disturbance (a random walk), so that the controller can reject a disturbance without offset
//! and filter sensor noise; or no estimator at all (the controller takes the measurement).
//!
//! # Model
//!
//! Augmented state `z = [x; d]` (`NZ = NX + ND`), input `u` held over the sample (ZOH):
//!
//! ```text
//! x(k+1) = Phi(x(k), u(k), d(k)) + w_x,    Phi: RK4 of xdot = f(x, u, d) over Ts
//! d(k+1) = d(k) + w_d                      (random walk)
//! y(k)   = x(k) + v                        (all states measured)
//! ```
//!
//! `w_x ~ N(0, diag(state_noise))`, `w_d ~ N(0, diag(disturbance_noise))`,
//! `v ~ N(0, diag(measurement_noise))`.
//!
//! # Linearisation
//!
//! The transition Jacobian is the exact derivative of the discrete map, not an Euler
//! approximation: RK4's stages are differentiated with the model's exact Jacobians. For the
//! augmented dynamics `zdot = g(z) = [f(x, u, d); 0]` the continuous Jacobian is
//! `G = [[df/dx, df/dd], [0, 0]]`, and one RK4 step `z+ = z + h/6 (k1 + 2 k2 + 2 k3 + k4)`,
//! `k_i = g(z + c_i h k_{i-1})`, has
//!
//! ```text
//! dk1/dz = G(z),   dk_i/dz = G(z + c_i h k_{i-1}) (I + c_i h dk_{i-1}/dz),
//! F = dz+/dz = I + h/6 (dk1/dz + 2 dk2/dz + 2 dk3/dz + dk4/dz).
//! ```
//!
//! The disturbance enters `F` through `df/dd` in the stages; its own row stays `[0, I]`.
//! Over `n` substeps the step Jacobians multiply. The update is the Joseph form, which keeps
//! `P` symmetric positive semi-definite in floating point.

use alloc::boxed::Box;
use generated::Model;
use nalgebra::{SMatrix, SVector};

use crate::discretisation::rk4;
use crate::math;

/// Errors of the estimator.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    /// `NZ` is not `NX + ND`.
    #[error("augmented dimension NZ = {nz} must equal NX + ND = {nx} + {nd}")]
    Dimension {
        /// NX.
        nx: usize,
        /// ND.
        nd: usize,
        /// NZ.
        nz: usize,
    },
    /// A setting is out of range.
    #[error("estimator setting `{0}` is invalid: {1}")]
    BadSetting(&'static str, &'static str),
    /// A measurement or input contains NaN or infinity: the estimate is left as it was.
    #[error("non-finite {0}: the estimate is left unchanged")]
    NonFinite(&'static str),
    /// The innovation covariance is not positive definite (cannot happen with positive
    /// measurement noise unless `P` became non-finite).
    #[error("innovation covariance not positive definite")]
    Singular,
    /// The measurement is too far from the prediction to be believed (its normalised
    /// innovation exceeds the gate): it is not used, the estimate is the prior.
    #[error(
        "measurement rejected as an outlier (normalised innovation {nis:.3e} > {gate:.1e}; \
         {in_a_row} in a row)"
    )]
    Outlier {
        /// The normalised innovation squared `e' S^-1 e`.
        nis: f64,
        /// The gate it exceeded.
        gate: f64,
        /// Consecutive rejections so far, this one included.
        in_a_row: usize,
    },
}

/// Innovation gating of [`Ekf::update`]: a measurement whose normalised innovation squared
/// `e' S^-1 e` (chi-square with `NX` degrees of freedom for a consistent filter) exceeds
/// `nis_max` is rejected; after `reinit_after` rejections in a row the filter is restarted at
/// the measurement (the plant really is elsewhere: a bump, a re-zeroed sensor), so rejection
/// cannot go on forever.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// The largest normalised innovation squared that is believed.
    pub nis_max: f64,
    /// Consecutive rejections after which the filter restarts at the measurement (>= 1).
    pub reinit_after: usize,
}

impl Default for Gate {
    /// `nis_max = 1e8`: ten thousand standard deviations. Far beyond the model mismatch and
    /// the disturbances of a normal run (the seed scenarios, noise-free or noisy, stay below
    /// about 1.1e4, and the innovation grows with the square of a pulse's size: 1e8 is a pulse
    /// a hundred times the 6.4 one), far below a wrong reading (a velocity off by 1000 rad/s
    /// is about 1e10). Restart after 3 in a row.
    fn default() -> Self {
        Gate {
            nis_max: 1e8,
            reinit_after: 3,
        }
    }
}

/// What the gate has done so far.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GateCounts {
    /// Measurements rejected.
    pub rejected: u64,
    /// Rejections in a row up to the last update.
    pub in_a_row: usize,
    /// Restarts at the measurement.
    pub restarts: u64,
    /// Whether the last update restarted the filter.
    pub last_restarted: bool,
    /// The normalised innovation squared of the last update.
    pub last_nis: f64,
}

/// Tuning of the EKF. Variances are per sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfSettings<const NX: usize, const ND: usize> {
    /// Sample time \[s\] (the controller's Ts).
    pub ts: f64,
    /// RK4 substeps over one sample in the prediction (default 10: 5 ms steps at Ts = 50 ms).
    pub substeps: usize,
    /// Process-noise variance of each state per sample.
    pub state_noise: [f64; NX],
    /// Random-walk variance of each disturbance per sample.
    pub disturbance_noise: [f64; ND],
    /// Measurement-noise variance of each state (uniform noise of half-width a: a^2 / 3).
    pub measurement_noise: [f64; NX],
    /// Initial variance of each state.
    pub initial_state_variance: [f64; NX],
    /// Initial variance of each disturbance.
    pub initial_disturbance_variance: [f64; ND],
    /// States that are angles: their innovation is taken on the branch nearest the estimate,
    /// `y - x_hat` wrapped into `(-pi, pi]`.
    pub angles: [bool; NX],
}

impl<const NX: usize, const ND: usize> EkfSettings<NX, ND> {
    /// Defaults for a mechanism at `ts` whose states alternate position and rate
    /// (`q0, q0_dot, q1, q1_dot, ...`, the generated models' order), tuned for sensor noise of
    /// half-width `noise_amplitude` (0: noise-free measurement, a small floor variance is
    /// used); `angles` marks the angle coordinates (the model's `ANGLES`). Process noise
    /// `1e-8` per sample on positions, `1e-7` on rates, `1e-8` on each disturbance.
    pub fn mechanism(ts: f64, noise_amplitude: f64, angles: [bool; NX]) -> Self {
        let r = (noise_amplitude * noise_amplitude / 3.0).max(1e-10);
        EkfSettings {
            ts,
            substeps: 10,
            state_noise: core::array::from_fn(|i| if i % 2 == 0 { 1e-8 } else { 1e-7 }),
            disturbance_noise: [1e-8; ND],
            measurement_noise: [r; NX],
            initial_state_variance: [r.max(1e-6); NX],
            initial_disturbance_variance: [1e-4; ND],
            angles,
        }
    }
}

impl EkfSettings<4, 1> {
    /// Defaults for the Furuta pendulum at `ts` ([`EkfSettings::mechanism`] with `theta0` and
    /// `theta1` angles).
    pub fn furuta(ts: f64, noise_amplitude: f64) -> Self {
        Self::mechanism(ts, noise_amplitude, [true, false, true, false])
    }
}

/// The estimate after a measurement update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate<const NX: usize, const ND: usize> {
    /// The estimated state.
    pub x: [f64; NX],
    /// The estimated disturbance.
    pub d: [f64; ND],
}

/// Extended Kalman filter on `z = [x; d]`. `NZ` must be `NX + ND` (checked by [`Ekf::new`];
/// stable Rust cannot compute it from the others). For the Furuta pendulum:
/// `Ekf<M, 4, 1, 1, 5>`, see [`FurutaEkf`].
///
/// Call order per sample `k`: [`Ekf::update`] with `y(k)` gives `x_hat(k|k)`, `d_hat(k|k)` for
/// the controller; then [`Ekf::predict`] with the input `u(k)` that is applied over the sample.
#[derive(Debug, Clone)]
pub struct Ekf<M, const NX: usize, const NU: usize, const ND: usize, const NZ: usize> {
    model: M,
    settings: EkfSettings<NX, ND>,
    z: SVector<f64, NZ>,
    p: SMatrix<f64, NZ, NZ>,
    q: SMatrix<f64, NZ, NZ>,
    r: SMatrix<f64, NX, NX>,
    gate: Option<Gate>,
    counts: GateCounts,
}

/// The Furuta pendulum's EKF: 4 states, 1 input, 1 disturbance (tau2), 5 augmented states.
pub type FurutaEkf<M> = Ekf<M, 4, 1, 1, 5>;

fn all_positive(v: &[f64]) -> bool {
    v.iter().all(|a| a.is_finite() && *a > 0.0)
}

fn wrap_angle(a: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let w = a - two_pi * math::round(a / two_pi);
    if w <= -core::f64::consts::PI {
        w + two_pi
    } else {
        w
    }
}

impl<M, const NX: usize, const NU: usize, const ND: usize, const NZ: usize> Ekf<M, NX, NU, ND, NZ>
where
    M: Model<NX, NU, ND>,
{
    /// Replaces the model the filter predicts with (e.g. by one with identified parameters);
    /// the estimate and its covariance are kept.
    pub fn set_model(&mut self, model: M) {
        self.model = model;
    }

    /// A filter starting from `x0`, `d0` with the settings' initial variances.
    pub fn new(
        model: M,
        x0: [f64; NX],
        d0: [f64; ND],
        settings: EkfSettings<NX, ND>,
    ) -> Result<Self, EstimatorError> {
        if NZ != NX + ND {
            return Err(EstimatorError::Dimension {
                nx: NX,
                nd: ND,
                nz: NZ,
            });
        }
        if !(settings.ts.is_finite() && settings.ts > 0.0) {
            return Err(EstimatorError::BadSetting("ts", "must be finite and > 0"));
        }
        if settings.substeps == 0 {
            return Err(EstimatorError::BadSetting("substeps", "must be >= 1"));
        }
        if !all_positive(&settings.measurement_noise) {
            return Err(EstimatorError::BadSetting(
                "measurement_noise",
                "variances must be finite and > 0",
            ));
        }
        let nonneg = |v: &[f64]| v.iter().all(|a| a.is_finite() && *a >= 0.0);
        if !nonneg(&settings.state_noise)
            || !nonneg(&settings.disturbance_noise)
            || !nonneg(&settings.initial_state_variance)
            || !nonneg(&settings.initial_disturbance_variance)
        {
            return Err(EstimatorError::BadSetting(
                "noise / initial variance",
                "variances must be finite and >= 0",
            ));
        }
        if x0.iter().chain(d0.iter()).any(|v| !v.is_finite()) {
            return Err(EstimatorError::NonFinite("initial estimate"));
        }
        let mut z = SVector::<f64, NZ>::zeros();
        let mut p = SMatrix::<f64, NZ, NZ>::zeros();
        let mut q = SMatrix::<f64, NZ, NZ>::zeros();
        for i in 0..NX {
            z[i] = x0[i];
            p[(i, i)] = settings.initial_state_variance[i];
            q[(i, i)] = settings.state_noise[i];
        }
        for j in 0..ND {
            z[NX + j] = d0[j];
            p[(NX + j, NX + j)] = settings.initial_disturbance_variance[j];
            q[(NX + j, NX + j)] = settings.disturbance_noise[j];
        }
        let r = SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from(settings.measurement_noise));
        Ok(Ekf {
            model,
            settings,
            z,
            p,
            q,
            r,
            gate: Some(Gate::default()),
            counts: GateCounts::default(),
        })
    }

    /// The same filter with another innovation gate (`None`: every finite measurement is
    /// used, as a plain EKF does).
    #[must_use]
    pub fn with_gate(mut self, gate: Option<Gate>) -> Self {
        self.gate = gate.map(|g| Gate {
            reinit_after: g.reinit_after.max(1),
            ..g
        });
        self
    }

    /// What the innovation gate has done.
    pub fn gate_counts(&self) -> GateCounts {
        self.counts
    }

    /// Restarts the filter at the measurement `y` with the initial variances; the disturbance
    /// estimate is kept.
    fn restart_at(&mut self, y: &[f64; NX]) {
        self.p = SMatrix::<f64, NZ, NZ>::zeros();
        for i in 0..NX {
            self.z[i] = y[i];
            self.p[(i, i)] = self.settings.initial_state_variance[i];
        }
        for j in 0..ND {
            self.p[(NX + j, NX + j)] = self.settings.initial_disturbance_variance[j];
        }
    }

    /// The settings.
    pub fn settings(&self) -> &EkfSettings<NX, ND> {
        &self.settings
    }

    /// The current estimate (after the last update or prediction).
    pub fn estimate(&self) -> Estimate<NX, ND> {
        let mut x = [0.0; NX];
        let mut d = [0.0; ND];
        for (i, xi) in x.iter_mut().enumerate() {
            *xi = self.z[i];
        }
        for (j, dj) in d.iter_mut().enumerate() {
            *dj = self.z[NX + j];
        }
        Estimate { x, d }
    }

    /// The covariance of `[x; d]`.
    pub fn covariance(&self) -> &SMatrix<f64, NZ, NZ> {
        &self.p
    }

    /// Measurement update with `y = x + v`. A non-finite measurement, or one rejected by the
    /// innovation gate ([`Gate`]), is refused and leaves the estimate unchanged (the caller may
    /// go on with [`Ekf::estimate`], the prior); after the gate's `reinit_after` rejections in
    /// a row the filter restarts at `y` and returns that.
    pub fn update(&mut self, y: &[f64; NX]) -> Result<Estimate<NX, ND>, EstimatorError> {
        if y.iter().any(|v| !v.is_finite()) {
            return Err(EstimatorError::NonFinite("measurement"));
        }
        self.counts.last_restarted = false;
        if !self.z.iter().chain(self.p.iter()).all(|v| v.is_finite()) {
            // Cannot happen (every step checks), but a filter that lost its state restarts.
            self.restart_at(y);
            self.counts.restarts += 1;
            self.counts.last_restarted = true;
            return Ok(self.estimate());
        }
        let mut innovation = SVector::<f64, NX>::zeros();
        for i in 0..NX {
            let e = y[i] - self.z[i];
            innovation[i] = if self.settings.angles[i] {
                wrap_angle(e)
            } else {
                e
            };
        }
        // H = [I 0]: H P H' = P[x, x], P H' = P[:, x].
        let pht: SMatrix<f64, NZ, NX> = self.p.fixed_view::<NZ, NX>(0, 0).into_owned();
        let s: SMatrix<f64, NX, NX> = self.p.fixed_view::<NX, NX>(0, 0) + self.r;
        let chol = s.cholesky().ok_or(EstimatorError::Singular)?;
        let nis = innovation.dot(&chol.solve(&innovation));
        self.counts.last_nis = nis;
        if let Some(gate) = self.gate {
            if nis.is_nan() || nis > gate.nis_max {
                self.counts.rejected += 1;
                self.counts.in_a_row += 1;
                if self.counts.in_a_row >= gate.reinit_after {
                    self.counts.in_a_row = 0;
                    self.counts.restarts += 1;
                    self.counts.last_restarted = true;
                    self.restart_at(y);
                    return Ok(self.estimate());
                }
                return Err(EstimatorError::Outlier {
                    nis,
                    gate: gate.nis_max,
                    in_a_row: self.counts.in_a_row,
                });
            }
        }
        self.counts.in_a_row = 0;
        // K = P H' S^-1  <=>  S K' = H P (S symmetric).
        let k: SMatrix<f64, NZ, NX> = chol.solve(&pht.transpose()).transpose();
        let z_new = self.z + k * innovation;
        // Joseph form: P = (I - K H) P (I - K H)' + K R K'.
        let mut i_kh = SMatrix::<f64, NZ, NZ>::identity();
        for r in 0..NZ {
            for c in 0..NX {
                i_kh[(r, c)] -= k[(r, c)];
            }
        }
        let p_new = i_kh * self.p * i_kh.transpose() + k * self.r * k.transpose();
        if !z_new.iter().chain(p_new.iter()).all(|v| v.is_finite()) {
            return Err(EstimatorError::NonFinite("estimate after update"));
        }
        self.z = z_new;
        self.p = 0.5 * (p_new + p_new.transpose());
        Ok(self.estimate())
    }

    /// Time update over one sample with the input `u` held: `z <- Phi(z)`,
    /// `P <- F P F' + Q`.
    pub fn predict(&mut self, u: &[f64; NU]) -> Result<(), EstimatorError> {
        if u.iter().any(|v| !v.is_finite()) {
            return Err(EstimatorError::NonFinite("input"));
        }
        let (z, f_total) = self.transition(&self.z, u);
        self.commit_prediction(z, &f_total)
    }

    /// `z <- z_next`, `P <- F P F' + Q`, unless something is non-finite.
    fn commit_prediction(
        &mut self,
        z: SVector<f64, NZ>,
        f_total: &SMatrix<f64, NZ, NZ>,
    ) -> Result<(), EstimatorError> {
        let p_new = f_total * self.p * f_total.transpose() + self.q;
        if !z.iter().chain(p_new.iter()).all(|v| v.is_finite()) {
            return Err(EstimatorError::NonFinite("estimate after prediction"));
        }
        self.z = z;
        self.p = 0.5 * (p_new + p_new.transpose());
        Ok(())
    }

    /// Time update over one sample whose input changes within it: `(u, duration)` pieces in
    /// time order, durations summing to the sample time (e.g. a delayed measurement: the
    /// interval between two measured instants spans two applied inputs).
    pub fn predict_piecewise(&mut self, pieces: &[([f64; NU], f64)]) -> Result<(), EstimatorError> {
        let mut z = self.z;
        let mut f_total = SMatrix::<f64, NZ, NZ>::identity();
        for (u, duration) in pieces {
            if u.iter().any(|v| !v.is_finite()) {
                return Err(EstimatorError::NonFinite("input"));
            }
            if !(duration.is_finite() && *duration >= 0.0) {
                return Err(EstimatorError::BadSetting(
                    "duration",
                    "must be finite and >= 0",
                ));
            }
            let fraction = duration / self.settings.ts;
            let n = math::ceil(fraction * self.settings.substeps as f64) as usize;
            if n == 0 {
                continue;
            }
            self.integrate(&mut z, &mut f_total, u, duration / n as f64, n);
        }
        self.commit_prediction(z, &f_total)
    }

    fn split(&self, z: &SVector<f64, NZ>) -> ([f64; NX], [f64; ND]) {
        let mut x = [0.0; NX];
        let mut d = [0.0; ND];
        for (i, xi) in x.iter_mut().enumerate() {
            *xi = z[i];
        }
        for (j, dj) in d.iter_mut().enumerate() {
            *dj = z[NX + j];
        }
        (x, d)
    }

    /// `g(z)` and `G = dg/dz` of the augmented dynamics `[f(x, u, d); 0]`.
    fn augmented(
        &self,
        z: &SVector<f64, NZ>,
        u: &[f64; NU],
    ) -> (SVector<f64, NZ>, SMatrix<f64, NZ, NZ>) {
        let (x, d) = self.split(z);
        let jac = self.model.jacobians(&x, u, &d);
        let mut g = SVector::<f64, NZ>::zeros();
        let mut big_g = SMatrix::<f64, NZ, NZ>::zeros();
        for i in 0..NX {
            g[i] = jac.xdot[i];
            for j in 0..NX {
                big_g[(i, j)] = jac.dfdx[i][j];
            }
            for j in 0..ND {
                big_g[(i, NX + j)] = jac.dfdd[i][j];
            }
        }
        (g, big_g)
    }

    /// One RK4 step of the augmented dynamics with its exact Jacobian (module docs).
    fn rk4_with_sensitivity(
        &self,
        z: &SVector<f64, NZ>,
        u: &[f64; NU],
        h: f64,
    ) -> (SVector<f64, NZ>, SMatrix<f64, NZ, NZ>) {
        let eye = SMatrix::<f64, NZ, NZ>::identity();
        let (k1, g1) = self.augmented(z, u);
        let dk1 = g1;
        let (k2, g2) = self.augmented(&(z + 0.5 * h * k1), u);
        let dk2 = g2 * (eye + 0.5 * h * dk1);
        let (k3, g3) = self.augmented(&(z + 0.5 * h * k2), u);
        let dk3 = g3 * (eye + 0.5 * h * dk2);
        let (k4, g4) = self.augmented(&(z + h * k3), u);
        let dk4 = g4 * (eye + h * dk3);
        let z_next = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        let f = eye + (h / 6.0) * (dk1 + 2.0 * dk2 + 2.0 * dk3 + dk4);
        (z_next, f)
    }

    /// The augmented one-sample transition `z(k+1) = Phi(z(k), u)` and its exact Jacobian
    /// `F = dPhi/dz` (what [`Ekf::predict`] uses).
    pub fn transition(
        &self,
        z: &SVector<f64, NZ>,
        u: &[f64; NU],
    ) -> (SVector<f64, NZ>, SMatrix<f64, NZ, NZ>) {
        let h = self.settings.ts / self.settings.substeps as f64;
        let mut f_total = SMatrix::<f64, NZ, NZ>::identity();
        let mut z = *z;
        self.integrate(&mut z, &mut f_total, u, h, self.settings.substeps);
        (z, f_total)
    }

    /// `n` RK4 steps of `h` with `u` held: `z` advanced, the steps' Jacobians multiplied onto
    /// `f_total`.
    fn integrate(
        &self,
        z: &mut SVector<f64, NZ>,
        f_total: &mut SMatrix<f64, NZ, NZ>,
        u: &[f64; NU],
        h: f64,
        n: usize,
    ) {
        for _ in 0..n {
            let (z_next, f_step) = self.rk4_with_sensitivity(z, u, h);
            *z = z_next;
            *f_total = f_step * *f_total;
        }
    }

    /// The one-sample prediction of the state alone (no covariance), e.g. for checks.
    pub fn predict_state(&self, x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX] {
        rk4(
            &self.model,
            x,
            u,
            d,
            self.settings.ts,
            self.settings.substeps,
        )
    }
}

/// The controller's view of the plant: the EKF's estimate, or the raw measurement when the
/// estimator is off (as in the seed).
#[derive(Debug, Clone)]
pub enum Estimator<M, const NX: usize, const NU: usize, const ND: usize, const NZ: usize> {
    /// No estimator: the state is the measurement, the disturbance zero.
    Off,
    /// The EKF.
    Ekf(Box<Ekf<M, NX, NU, ND, NZ>>),
}

impl<M, const NX: usize, const NU: usize, const ND: usize, const NZ: usize>
    Estimator<M, NX, NU, ND, NZ>
where
    M: Model<NX, NU, ND>,
{
    /// Replaces the EKF's model ([`Ekf::set_model`]); nothing without an EKF.
    pub fn set_model(&mut self, model: M) {
        if let Estimator::Ekf(e) = self {
            e.set_model(model);
        }
    }

    /// The state and disturbance the controller should use at this sample, from the
    /// measurement `y`. With the EKF, a non-finite `y` is an error (the estimate stays the
    /// prior, available from [`Estimator::prior`]).
    pub fn update(&mut self, y: &[f64; NX]) -> Result<Estimate<NX, ND>, EstimatorError> {
        match self {
            Estimator::Off => {
                if y.iter().any(|v| !v.is_finite()) {
                    return Err(EstimatorError::NonFinite("measurement"));
                }
                Ok(Estimate {
                    x: *y,
                    d: [0.0; ND],
                })
            }
            Estimator::Ekf(ekf) => ekf.update(y),
        }
    }

    /// After choosing the input `u` for this sample: the EKF's time update (nothing when off).
    pub fn predict(&mut self, u: &[f64; NU]) -> Result<(), EstimatorError> {
        match self {
            Estimator::Off => Ok(()),
            Estimator::Ekf(ekf) => ekf.predict(u),
        }
    }

    /// As [`Estimator::predict`] with the input changing within the sample (see
    /// [`Ekf::predict_piecewise`]).
    pub fn predict_piecewise(&mut self, pieces: &[([f64; NU], f64)]) -> Result<(), EstimatorError> {
        match self {
            Estimator::Off => Ok(()),
            Estimator::Ekf(ekf) => ekf.predict_piecewise(pieces),
        }
    }

    /// The EKF's current estimate (`None` when off).
    pub fn prior(&self) -> Option<Estimate<NX, ND>> {
        match self {
            Estimator::Off => None,
            Estimator::Ekf(ekf) => Some(ekf.estimate()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_takes_the_nearest_branch() {
        use core::f64::consts::PI;
        assert!((wrap_angle(0.1) - 0.1).abs() < 1e-15);
        assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-2.0 * PI - 0.1) + 0.1).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
    }

    /// A 1-state integrator with a disturbance: xdot = u + d.
    struct Integrator;
    impl Model<1, 1, 1> for Integrator {
        const NAME: &'static str = "integrator";
        const STATE_NAMES: [&'static str; 1] = ["x"];
        const INPUT_NAMES: [&'static str; 1] = ["u"];
        const DISTURBANCE_NAMES: [&'static str; 1] = ["d"];
        const ANGLES: [bool; 1] = [false];
        fn dynamics(&self, _x: &[f64; 1], u: &[f64; 1], d: &[f64; 1]) -> [f64; 1] {
            [u[0] + d[0]]
        }
        fn jacobians(
            &self,
            x: &[f64; 1],
            u: &[f64; 1],
            d: &[f64; 1],
        ) -> generated::Jacobians<1, 1, 1> {
            generated::Jacobians {
                xdot: self.dynamics(x, u, d),
                dfdx: [[0.0]],
                dfdu: [[1.0]],
                dfdd: [[1.0]],
            }
        }
        fn energy(&self, _x: &[f64; 1]) -> f64 {
            0.0
        }
    }

    fn integrator_settings() -> EkfSettings<1, 1> {
        EkfSettings {
            ts: 0.1,
            substeps: 3,
            state_noise: [0.0],
            disturbance_noise: [0.0],
            measurement_noise: [0.5],
            initial_state_variance: [2.0],
            initial_disturbance_variance: [3.0],
            angles: [false],
        }
    }

    #[test]
    fn linear_case_equals_the_kalman_filter_by_hand() {
        // z = [x, d], F = [[1, Ts], [0, 1]] exactly (the RK4 of a linear system is exact here),
        // H = [1, 0]. Compare one predict + update with the textbook formulas written out.
        let s = integrator_settings();
        let mut ekf: Ekf<_, 1, 1, 1, 2> = Ekf::new(Integrator, [1.0], [0.2], s).unwrap();
        ekf.predict(&[0.5]).unwrap();
        let ts = 0.1;
        // Prior.
        let (x, d) = (1.0 + ts * (0.5 + 0.2), 0.2);
        let (p00, p01, p11) = (2.0 + ts * ts * 3.0, ts * 3.0, 3.0);
        let e = ekf.estimate();
        assert!((e.x[0] - x).abs() < 1e-14 && (e.d[0] - d).abs() < 1e-14);
        let p = ekf.covariance();
        assert!((p[(0, 0)] - p00).abs() < 1e-12 && (p[(0, 1)] - p01).abs() < 1e-12);
        assert!((p[(1, 1)] - p11).abs() < 1e-12 && (p[(1, 0)] - p01).abs() < 1e-12);
        // Update with y = 1.2.
        let y = 1.2;
        let sv = p00 + 0.5;
        let (k0, k1) = (p00 / sv, p01 / sv);
        let e = ekf.update(&[y]).unwrap();
        assert!((e.x[0] - (x + k0 * (y - x))).abs() < 1e-14);
        assert!((e.d[0] - (d + k1 * (y - x))).abs() < 1e-14);
        let p = ekf.covariance();
        assert!((p[(0, 0)] - (1.0 - k0) * p00).abs() < 1e-12);
        assert!((p[(0, 1)] - (1.0 - k0) * p01).abs() < 1e-12);
        assert!((p[(1, 1)] - (p11 - k1 * p01)).abs() < 1e-12);
    }

    #[test]
    fn the_gate_rejects_an_outlier_and_restarts_after_repeated_ones() {
        let s = integrator_settings();
        let gate = Gate {
            nis_max: 100.0,
            reinit_after: 3,
        };
        let mut ekf: Ekf<_, 1, 1, 1, 2> = Ekf::new(Integrator, [1.0], [0.0], s)
            .unwrap()
            .with_gate(Some(gate));
        ekf.update(&[1.1]).unwrap();
        ekf.predict(&[0.0]).unwrap();
        // S is about P + R ~ 1: an innovation of 1000 is NIS ~ 1e6 > 100.
        let before = ekf.estimate();
        let e = ekf.update(&[1000.0]).unwrap_err();
        assert!(
            matches!(e, EstimatorError::Outlier { in_a_row: 1, nis, .. } if nis > 1e5),
            "{e:?}"
        );
        assert_eq!(
            ekf.estimate(),
            before,
            "the rejected measurement is not used"
        );
        // A believable measurement resets the run of rejections.
        ekf.update(&[1.2]).unwrap();
        assert_eq!(ekf.gate_counts().in_a_row, 0);
        assert_eq!(ekf.gate_counts().rejected, 1);
        // The plant really is elsewhere: rejected twice, then restarted at the measurement.
        for k in 1..=2 {
            let e = ekf.update(&[500.0]).unwrap_err();
            assert!(matches!(e, EstimatorError::Outlier { in_a_row, .. } if in_a_row == k));
        }
        let e = ekf.update(&[500.0]).unwrap();
        assert_eq!(e.x, [500.0]);
        let c = ekf.gate_counts();
        assert!(c.last_restarted && c.restarts == 1 && c.rejected == 4 && c.in_a_row == 0);
        assert_eq!(ekf.covariance()[(0, 0)], s.initial_state_variance[0]);
        // From there on the measurements near 500 are believed again.
        ekf.predict(&[0.0]).unwrap();
        let e = ekf.update(&[500.1]).unwrap();
        assert!((e.x[0] - 500.1).abs() < 0.1 && !ekf.gate_counts().last_restarted);
        // Without a gate the same outlier is used.
        let mut plain: Ekf<_, 1, 1, 1, 2> = Ekf::new(Integrator, [1.0], [0.0], s)
            .unwrap()
            .with_gate(None);
        assert!(plain.update(&[1000.0]).unwrap().x[0] > 100.0);
    }

    #[test]
    fn bad_inputs_are_errors_and_leave_the_estimate() {
        let s = integrator_settings();
        assert!(matches!(
            Ekf::<_, 1, 1, 1, 3>::new(Integrator, [0.0], [0.0], s),
            Err(EstimatorError::Dimension { .. })
        ));
        let mut ekf: Ekf<_, 1, 1, 1, 2> = Ekf::new(Integrator, [1.0], [0.0], s).unwrap();
        let before = ekf.estimate();
        assert!(ekf.update(&[f64::NAN]).is_err());
        assert!(ekf.predict(&[f64::INFINITY]).is_err());
        assert_eq!(ekf.estimate(), before);
        let mut off: Estimator<Integrator, 1, 1, 1, 2> = Estimator::Off;
        assert_eq!(off.update(&[0.3]).unwrap(), Estimate { x: [0.3], d: [0.0] });
        assert!(off.update(&[f64::NAN]).is_err());
    }
}
