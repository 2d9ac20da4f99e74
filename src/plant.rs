//! The simulated plant: a continuous-time [`Model`] integrated with a fixed-step RK4 between
//! controller samples, the input held (zero-order hold), an unmeasured disturbance schedule and
//! seeded uniform sensor noise.
//!
//! # How a closed loop drives it
//!
//! ```text
//! let mut plant = Plant::new(model, x0, PlantSettings::default())?
//!     .with_disturbance(Disturbance::pulse(10.0, 0.1, [0.01]))
//!     .with_noise(SensorNoise::uniform([0.01; 4], 42));
//! for k in 0..n_samples {
//!     let y = plant.measure();              // true state + noise, at t_k
//!     let u = controller.step(y);           // the controller's business
//!     plant.advance(&u, ts)?;               // ZOH u over [t_k, t_k + ts)
//! }
//! ```
//!
//! Integration steps never straddle a change of the disturbance schedule: each sample interval
//! is cut at the schedule's breakpoints (pulse edges, table rows) and every piece is integrated
//! with steps of at most `dt`, so a piecewise-constant input is integrated without a
//! discontinuity inside a step.

use generated::Model;

/// Errors of the plant simulation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// A setting is out of range (named, with the value).
    #[error("plant setting `{name}` = {value} is invalid: {why}")]
    BadSetting {
        /// The setting's name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        why: &'static str,
    },
    /// An input, disturbance or state became NaN or infinite.
    #[error("non-finite {what} at t = {t}")]
    NonFinite {
        /// What was not finite.
        what: &'static str,
        /// Simulation time.
        t: f64,
    },
}

/// Plant settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSettings {
    /// Largest RK4 step \[s\] (default 1 ms). A sample interval is split into
    /// `ceil(interval / dt)` equal steps.
    pub dt: f64,
}

impl Default for PlantSettings {
    fn default() -> Self {
        PlantSettings { dt: 1e-3 }
    }
}

/// One classical RK4 step of `xdot = f(x, u, d)` over `h` with `u`, `d` held constant: the
/// controller's integrator ([`runtime::rk4`]) with one substep, so plant and controller
/// integrate with the same arithmetic.
pub fn rk4_step<M, const NX: usize, const NU: usize, const ND: usize>(
    model: &M,
    x: &[f64; NX],
    u: &[f64; NU],
    d: &[f64; ND],
    h: f64,
) -> [f64; NX]
where
    M: Model<NX, NU, ND> + ?Sized,
{
    runtime::rk4(model, x, u, d, h, 1)
}

/// A piecewise-constant unmeasured disturbance `d(t)` (for the Furuta pendulum: the torque
/// `tau2` on the pendulum). Values are right-continuous: a pulse that starts at `t0` is on at
/// `t0` and off at `t0 + duration`.
#[derive(Debug, Clone, PartialEq)]
pub enum Disturbance<const ND: usize> {
    /// No disturbance.
    None,
    /// A constant disturbance for all time.
    Constant([f64; ND]),
    /// A rectangular pulse: `magnitude` on `[start, start + duration)`, zero elsewhere.
    Pulse {
        /// Start time \[s\].
        start: f64,
        /// Duration \[s\].
        duration: f64,
        /// The value while on.
        magnitude: [f64; ND],
    },
    /// A table of `(t, d)` rows sorted by time, each value held until the next row's time; zero
    /// before the first row.
    Table(Vec<(f64, [f64; ND])>),
    /// The sum of several schedules (e.g. a constant torque plus a pulse).
    Sum(Vec<Disturbance<ND>>),
}

impl<const ND: usize> Disturbance<ND> {
    /// A pulse of `magnitude` from `start` for `duration` seconds.
    pub fn pulse(start: f64, duration: f64, magnitude: [f64; ND]) -> Self {
        Disturbance::Pulse {
            start,
            duration,
            magnitude,
        }
    }

    /// The disturbance at time `t`.
    pub fn at(&self, t: f64) -> [f64; ND] {
        match self {
            Disturbance::None => [0.0; ND],
            Disturbance::Constant(d) => *d,
            Disturbance::Pulse {
                start,
                duration,
                magnitude,
            } => {
                if t >= *start && t < start + duration {
                    *magnitude
                } else {
                    [0.0; ND]
                }
            }
            Disturbance::Table(rows) => {
                // Last row with row.t <= t.
                let idx = rows.partition_point(|(tr, _)| *tr <= t);
                if idx == 0 {
                    [0.0; ND]
                } else {
                    rows[idx - 1].1
                }
            }
            Disturbance::Sum(parts) => {
                let mut out = [0.0; ND];
                for p in parts {
                    let v = p.at(t);
                    for i in 0..ND {
                        out[i] += v[i];
                    }
                }
                out
            }
        }
    }

    /// The first time in `(t0, t1)` where the schedule may change value, if any.
    pub fn next_breakpoint(&self, t0: f64, t1: f64) -> Option<f64> {
        let inside = |t: f64| (t > t0 && t < t1).then_some(t);
        match self {
            Disturbance::None | Disturbance::Constant(_) => None,
            Disturbance::Pulse {
                start, duration, ..
            } => inside(*start).or_else(|| inside(start + duration)),
            Disturbance::Table(rows) => {
                let idx = rows.partition_point(|(tr, _)| *tr <= t0);
                rows.get(idx).and_then(|(tr, _)| inside(*tr))
            }
            Disturbance::Sum(parts) => parts
                .iter()
                .filter_map(|p| p.next_breakpoint(t0, t1))
                .reduce(f64::min),
        }
    }
}

/// SplitMix64 (Steele, Lea and Flood, 2014): a tiny, fast, well-mixed 64-bit generator.
///
/// Written here instead of taking `rand` + `rand_chacha` because the noise only needs uniform
/// draws, and a fixed algorithm in our own code keeps every run reproducible bit for bit across
/// dependency upgrades (rand's value streams are not promised stable across its versions).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator from a seed (every seed, including 0, is fine).
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    pub fn next_unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[-a, a)`.
    pub fn symmetric(&mut self, a: f64) -> f64 {
        a * (2.0 * self.next_unit() - 1.0)
    }
}

/// Uniform sensor noise: each measured state gets an independent draw in `[-a_i, a_i)`.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorNoise<const NX: usize> {
    /// Half-width of the uniform noise on each state.
    pub amplitude: [f64; NX],
    rng: SplitMix64,
}

impl<const NX: usize> SensorNoise<NX> {
    /// Uniform noise of half-width `amplitude[i]` on state `i`, from generator seed `seed`.
    pub fn uniform(amplitude: [f64; NX], seed: u64) -> Self {
        SensorNoise {
            amplitude,
            rng: SplitMix64::new(seed),
        }
    }

    /// One noise vector.
    pub fn sample(&mut self) -> [f64; NX] {
        let mut out = [0.0; NX];
        for (o, a) in out.iter_mut().zip(self.amplitude.iter()) {
            *o = self.rng.symmetric(*a);
        }
        out
    }
}

/// One integration step's record, for open-loop output (`furuta plant`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSample<const NX: usize, const NU: usize, const ND: usize> {
    /// Time at the end of the step \[s\].
    pub t: f64,
    /// The true state at `t`.
    pub x: [f64; NX],
    /// The input held over the step that ended at `t`.
    pub u: [f64; NU],
    /// The disturbance over the step that ended at `t`.
    pub d: [f64; ND],
}

/// The simulated plant. See the module docs for the loop.
#[derive(Debug, Clone)]
pub struct Plant<M, const NX: usize, const NU: usize, const ND: usize> {
    model: M,
    x: [f64; NX],
    t: f64,
    settings: PlantSettings,
    disturbance: Disturbance<ND>,
    noise: Option<SensorNoise<NX>>,
}

impl<M, const NX: usize, const NU: usize, const ND: usize> Plant<M, NX, NU, ND>
where
    M: Model<NX, NU, ND>,
{
    /// A plant at `t = 0` in state `x0`, no disturbance, no noise.
    ///
    /// Refuses a non-positive or non-finite `dt` and a non-finite `x0`.
    pub fn new(model: M, x0: [f64; NX], settings: PlantSettings) -> Result<Self, PlantError> {
        if !(settings.dt.is_finite() && settings.dt > 0.0) {
            return Err(PlantError::BadSetting {
                name: "dt",
                value: settings.dt,
                why: "must be finite and > 0",
            });
        }
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(PlantError::NonFinite {
                what: "initial state",
                t: 0.0,
            });
        }
        Ok(Plant {
            model,
            x: x0,
            t: 0.0,
            settings,
            disturbance: Disturbance::None,
            noise: None,
        })
    }

    /// Sets the disturbance schedule.
    #[must_use]
    pub fn with_disturbance(mut self, disturbance: Disturbance<ND>) -> Self {
        self.disturbance = disturbance;
        self
    }

    /// Sets the sensor noise (without it, [`Plant::measure`] returns the true state).
    #[must_use]
    pub fn with_noise(mut self, noise: SensorNoise<NX>) -> Self {
        self.noise = Some(noise);
        self
    }

    /// The true state now.
    pub fn state(&self) -> [f64; NX] {
        self.x
    }

    /// Simulation time now \[s\].
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The model (e.g. for its energy).
    pub fn model(&self) -> &M {
        &self.model
    }

    /// The disturbance schedule's value at time `t`.
    pub fn disturbance_at(&self, t: f64) -> [f64; ND] {
        self.disturbance.at(t)
    }

    /// The measured state now: the true state plus one draw of sensor noise (if any).
    pub fn measure(&mut self) -> [f64; NX] {
        let x = self.x;
        self.measure_state(&x)
    }

    /// A measurement of the state `x` (e.g. a past state, for a delayed sensor): `x` plus one
    /// draw of sensor noise (if any).
    pub fn measure_state(&mut self, x: &[f64; NX]) -> [f64; NX] {
        let mut y = *x;
        if let Some(noise) = self.noise.as_mut() {
            let e = noise.sample();
            for i in 0..NX {
                y[i] += e[i];
            }
        }
        y
    }

    /// Integrates over `[t, t + duration]` with `u` held constant (zero-order hold).
    pub fn advance(&mut self, u: &[f64; NU], duration: f64) -> Result<(), PlantError> {
        self.advance_with(u, duration, |_| {})
    }

    /// As [`Plant::advance`], calling `on_step` after every integration step.
    pub fn advance_with(
        &mut self,
        u: &[f64; NU],
        duration: f64,
        mut on_step: impl FnMut(&PlantSample<NX, NU, ND>),
    ) -> Result<(), PlantError> {
        if !(duration.is_finite() && duration >= 0.0) {
            return Err(PlantError::BadSetting {
                name: "duration",
                value: duration,
                why: "must be finite and >= 0",
            });
        }
        if u.iter().any(|v| !v.is_finite()) {
            return Err(PlantError::NonFinite {
                what: "input",
                t: self.t,
            });
        }
        let t_end = self.t + duration;
        // Cut the interval at the schedule's breakpoints; tiny remainders (round-off) are merged.
        let eps = 1e-12 * (1.0 + t_end.abs());
        while self.t < t_end - eps {
            let piece_end = self
                .disturbance
                .next_breakpoint(self.t + eps, t_end - eps)
                .unwrap_or(t_end);
            let d = self.disturbance.at(0.5 * (self.t + piece_end));
            if d.iter().any(|v| !v.is_finite()) {
                return Err(PlantError::NonFinite {
                    what: "disturbance",
                    t: self.t,
                });
            }
            let span = piece_end - self.t;
            let n = (span / self.settings.dt - 1e-9).ceil().max(1.0) as usize;
            let h = span / n as f64;
            let t0 = self.t;
            for i in 0..n {
                self.x = rk4_step(&self.model, &self.x, u, &d, h);
                self.t = if i + 1 == n {
                    piece_end
                } else {
                    t0 + (i + 1) as f64 * h
                };
                if self.x.iter().any(|v| !v.is_finite()) {
                    return Err(PlantError::NonFinite {
                        what: "state",
                        t: self.t,
                    });
                }
                on_step(&PlantSample {
                    t: self.t,
                    x: self.x,
                    u: *u,
                    d,
                });
            }
        }
        self.t = t_end;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A damped linear oscillator with a disturbance input: x' = v, v' = -x - c v + u + d.
    struct Oscillator {
        c: f64,
    }

    impl Model<2, 1, 1> for Oscillator {
        const NAME: &'static str = "oscillator";
        const STATE_NAMES: [&'static str; 2] = ["x", "x_dot"];
        const INPUT_NAMES: [&'static str; 1] = ["u"];
        const DISTURBANCE_NAMES: [&'static str; 1] = ["d"];
        const ANGLES: [bool; 2] = [false, false];
        fn dynamics(&self, x: &[f64; 2], u: &[f64; 1], d: &[f64; 1]) -> [f64; 2] {
            [x[1], -x[0] - self.c * x[1] + u[0] + d[0]]
        }
        fn jacobians(
            &self,
            x: &[f64; 2],
            u: &[f64; 1],
            d: &[f64; 1],
        ) -> generated::Jacobians<2, 1, 1> {
            generated::Jacobians {
                xdot: self.dynamics(x, u, d),
                dfdx: [[0.0, 1.0], [-1.0, -self.c]],
                dfdu: [[0.0], [1.0]],
                dfdd: [[0.0], [1.0]],
            }
        }
        fn energy(&self, x: &[f64; 2]) -> f64 {
            0.5 * (x[0] * x[0] + x[1] * x[1])
        }
    }

    #[test]
    fn harmonic_oscillator_matches_closed_form() {
        let mut plant =
            Plant::new(Oscillator { c: 0.0 }, [1.0, 0.0], PlantSettings::default()).unwrap();
        for _ in 0..100 {
            plant.advance(&[0.0], 0.05).unwrap();
        }
        let t: f64 = plant.time();
        assert!((t - 5.0).abs() < 1e-12);
        let x = plant.state();
        assert!((x[0] - t.cos()).abs() < 1e-10, "{x:?}");
        assert!((x[1] + t.sin()).abs() < 1e-10, "{x:?}");
    }

    #[test]
    fn step_input_response_matches_closed_form() {
        // x'' + x = 1 from rest: x = 1 - cos t. Input applied through the ZOH.
        let mut plant = Plant::new(
            Oscillator { c: 0.0 },
            [0.0, 0.0],
            PlantSettings { dt: 1e-3 },
        )
        .unwrap();
        plant.advance(&[1.0], 2.0).unwrap();
        assert!((plant.state()[0] - (1.0 - 2.0f64.cos())).abs() < 1e-10);
    }

    #[test]
    fn pulse_is_integrated_exactly_even_off_the_step_grid() {
        // A pulse of d = 1 on [0.0123, 0.0123 + 0.0456): the plant cuts its steps at the edges,
        // so a coarse step (10 ms) still gives the closed form of the piecewise problem.
        let (t0, w) = (0.0123, 0.0456);
        let mut plant = Plant::new(
            Oscillator { c: 0.0 },
            [0.0, 0.0],
            PlantSettings { dt: 0.01 },
        )
        .unwrap()
        .with_disturbance(Disturbance::pulse(t0, w, [1.0]));
        plant.advance(&[0.0], 0.05).unwrap();
        plant.advance(&[0.0], 0.05).unwrap();
        // Exact: x = (1 - cos(t - t0)) - (1 - cos(t - t0 - w)) for t > t0 + w.
        let t: f64 = 0.1;
        let exact = (t - t0 - w).cos() - (t - t0).cos();
        assert!(
            (plant.state()[0] - exact).abs() < 1e-9,
            "{:?}",
            plant.state()
        );
    }

    #[test]
    fn disturbance_schedules() {
        let p = Disturbance::pulse(10.0, 0.1, [0.5]);
        assert_eq!(p.at(9.999), [0.0]);
        assert_eq!(p.at(10.0), [0.5]);
        assert_eq!(p.at(10.05), [0.5]);
        assert_eq!(p.at(10.1), [0.0]);
        assert_eq!(p.next_breakpoint(9.0, 11.0), Some(10.0));
        assert_eq!(p.next_breakpoint(10.0, 11.0), Some(10.1));
        let table = Disturbance::Table(vec![(1.0, [2.0]), (3.0, [-1.0])]);
        assert_eq!(table.at(0.5), [0.0]);
        assert_eq!(table.at(1.0), [2.0]);
        assert_eq!(table.at(2.9), [2.0]);
        assert_eq!(table.at(100.0), [-1.0]);
        assert_eq!(table.next_breakpoint(1.0, 5.0), Some(3.0));
        let sum = Disturbance::Sum(vec![Disturbance::Constant([0.25]), p]);
        assert_eq!(sum.at(10.0), [0.75]);
        assert_eq!(sum.at(0.0), [0.25]);
        assert_eq!(sum.next_breakpoint(0.0, 20.0), Some(10.0));
    }

    #[test]
    fn noise_is_bounded_reproducible_and_roughly_uniform() {
        let mut a = SensorNoise::uniform([0.01; 4], 7);
        let mut b = SensorNoise::uniform([0.01; 4], 7);
        let mut c = SensorNoise::uniform([0.01; 4], 8);
        let n = 20000;
        let (mut sum, mut sum2, mut differs) = (0.0, 0.0, false);
        for _ in 0..n {
            let (ea, eb, ec) = (a.sample(), b.sample(), c.sample());
            assert_eq!(ea, eb);
            differs |= ea != ec;
            for v in ea {
                assert!((-0.01..0.01).contains(&v));
                sum += v;
                sum2 += v * v;
            }
        }
        assert!(differs);
        let m = (4 * n) as f64;
        // Uniform on [-a, a): mean 0, variance a^2 / 3.
        assert!((sum / m).abs() < 2e-4);
        assert!(((sum2 / m) / (1e-4 / 3.0) - 1.0).abs() < 0.03);
    }

    #[test]
    fn bad_settings_and_inputs_are_errors_not_panics() {
        assert!(matches!(
            Plant::new(Oscillator { c: 0.0 }, [0.0, 0.0], PlantSettings { dt: 0.0 }),
            Err(PlantError::BadSetting { name: "dt", .. })
        ));
        let mut plant =
            Plant::new(Oscillator { c: 0.0 }, [0.0, 0.0], PlantSettings::default()).unwrap();
        assert!(matches!(
            plant.advance(&[f64::NAN], 0.05),
            Err(PlantError::NonFinite { what: "input", .. })
        ));
        assert!(plant.advance(&[0.0], -1.0).is_err());
    }
}
