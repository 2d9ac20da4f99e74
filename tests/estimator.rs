//! The EKF on the Furuta pendulum (the generated simplified model in the filter, the generated
//! full model as the plant, so with model mismatch): its transition Jacobian is the derivative
//! of its prediction, a constant disturbance torque is found within 1 s, and with sensor noise
//! the estimate is closer to the truth than the measurement.

mod common;

use furuta::plant::{Disturbance, Plant, PlantSettings, SensorNoise};
use generated::{furuta_full, furuta_simplified};
use nalgebra::SVector;
use runtime::estimator::{EkfSettings, FurutaEkf};

const TS: f64 = 0.05;

#[test]
fn transition_jacobian_matches_finite_differences_of_the_prediction() {
    let ekf = FurutaEkf::new(
        furuta_simplified::Nominal,
        [0.0; 4],
        [0.0],
        EkfSettings::furuta(TS, 0.01),
    )
    .unwrap();
    let mut rng = common::Rng(11);
    for _ in 0..20 {
        let x = rng.state(5.0);
        let z = SVector::<f64, 5>::from([x[0], x[1], x[2], x[3], rng.uniform(-0.01, 0.01)]);
        let u = [rng.uniform(-0.3, 0.3)];
        let (_, f) = ekf.transition(&z, &u);
        for j in 0..5 {
            let h = 1e-6;
            let (mut zp, mut zm) = (z, z);
            zp[j] += h;
            zm[j] -= h;
            let col = (ekf.transition(&zp, &u).0 - ekf.transition(&zm, &u).0) / (2.0 * h);
            for i in 0..5 {
                let scale = 1.0 + f[(i, j)].abs();
                assert!(
                    (f[(i, j)] - col[i]).abs() < 1e-5 * scale,
                    "F[{i}][{j}] = {} vs finite difference {}",
                    f[(i, j)],
                    col[i]
                );
            }
        }
        // The disturbance row is the random walk: [0 0 0 0 1].
        for j in 0..4 {
            assert_eq!(f[(4, j)], 0.0);
        }
        assert_eq!(f[(4, 4)], 1.0);
    }
}

/// Runs plant + EKF for `seconds` with a swinging input; returns per sample
/// (t, true x, measured y, estimated x, estimated d).
#[allow(clippy::type_complexity)]
fn run(
    d_true: f64,
    noise: Option<u64>,
    seconds: f64,
) -> Vec<(f64, [f64; 4], [f64; 4], [f64; 4], f64)> {
    let x0 = [0.0, 0.0, 0.4, 0.0];
    let mut plant = Plant::new(furuta_full::Nominal, x0, PlantSettings::default())
        .unwrap()
        .with_disturbance(Disturbance::Constant([d_true]));
    let amplitude = if noise.is_some() { 0.01 } else { 0.0 };
    if let Some(seed) = noise {
        plant = plant.with_noise(SensorNoise::uniform([0.01; 4], seed));
    }
    let mut y = plant.measure();
    let mut ekf = FurutaEkf::new(
        furuta_simplified::Nominal,
        y,
        [0.0],
        EkfSettings::furuta(TS, amplitude),
    )
    .unwrap();
    let mut out = Vec::new();
    let n = (seconds / TS).round() as usize;
    for k in 0..n {
        let t = k as f64 * TS;
        if k > 0 {
            y = plant.measure();
        }
        let e = ekf.update(&y).unwrap();
        out.push((t, plant.state(), y, e.x, e.d[0]));
        let u = [0.02 * (3.0 * t).sin()];
        ekf.predict(&u).unwrap();
        plant.advance(&u, TS).unwrap();
    }
    out
}

#[test]
fn constant_disturbance_is_estimated_within_one_second() {
    for d_true in [0.004, -0.002] {
        let log = run(d_true, None, 4.0);
        for (t, _, _, _, d_hat) in &log {
            if *t >= 1.0 {
                assert!(
                    (d_hat - d_true).abs() < 0.02 * d_true.abs(),
                    "t = {t}: d_hat = {d_hat}, true {d_true}"
                );
            }
        }
    }
}

#[test]
fn constant_disturbance_is_estimated_within_one_second_despite_noise() {
    let d_true = 0.004;
    let log = run(d_true, Some(3), 4.0);
    for (t, _, _, _, d_hat) in &log {
        if *t >= 1.0 {
            assert!(
                (d_hat - d_true).abs() < 0.1 * d_true,
                "t = {t}: d_hat = {d_hat}, true {d_true}"
            );
        }
    }
}

#[test]
fn estimate_is_closer_to_the_truth_than_the_noisy_measurement() {
    for seed in [1, 2, 3] {
        let log = run(0.003, Some(seed), 10.0);
        let mut est = [0.0; 4];
        let mut raw = [0.0; 4];
        for (_, x, y, xh, _) in &log {
            for i in 0..4 {
                est[i] += (xh[i] - x[i]).powi(2);
                raw[i] += (y[i] - x[i]).powi(2);
            }
        }
        let n = log.len() as f64;
        for i in 0..4 {
            let (est, raw) = ((est[i] / n).sqrt(), (raw[i] / n).sqrt());
            // Uniform +-0.01 has RMS 0.0058: the raw error must be about that.
            assert!(
                (raw - 0.01 / 3f64.sqrt()).abs() < 0.001,
                "state {i}: raw {raw}"
            );
            println!("seed {seed} state {i}: RMS estimate error {est:.5}, measurement {raw:.5}");
            assert!(
                est < raw,
                "state {i}: estimate RMS {est} >= measurement RMS {raw}"
            );
        }
    }
}
