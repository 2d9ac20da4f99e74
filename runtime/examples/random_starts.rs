//! Diagnostic: how many of N random initial states (|theta1| up to pi, velocities up to 3
//! rad/s) the default controller settles (|theta1 - pi| < 0.05 for good) within 3 s, on the
//! hand-written simplified plant. Environment: N (default 100), HYST (branch hysteresis),
//! INIT (first-call SQP iterations), Q=1|2|3.
//!
//! `cargo run -p runtime --release --example random_starts`
#[path = "../tests/common/mod.rs"]
mod common;
use common::{model, plant_step, upright_error, Rng, Simplified};
use runtime::{ControllerSettings, NmpcController, OcpDefinition};

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn main() {
    let n: usize = env("N", 100);
    let mut ocp = OcpDefinition::furuta_default();
    let q = match env("Q", 3) {
        1 => OcpDefinition::Q1,
        2 => OcpDefinition::Q2,
        _ => OcpDefinition::Q3,
    };
    for (i, qi) in q.iter().enumerate() {
        ocp.state_weight[i][i] = *qi;
    }
    let mut s = ControllerSettings::furuta();
    s.branch_hysteresis = env("HYST", s.branch_hysteresis);
    s.initial_sqp_iterations = env("INIT", s.initial_sqp_iterations);
    let plant = Simplified::default();
    let mut rng = Rng(0xDEC0DE);
    let (mut ok, mut worst) = (0, 0.0f64);
    for _ in 0..n {
        let x0 = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-3.0, 3.0),
            rng.uniform(-core::f64::consts::PI, core::f64::consts::PI),
            rng.uniform(-3.0, 3.0),
        ];
        let mut c = NmpcController::new(model(), ocp.clone(), s.clone()).unwrap();
        let (mut x, mut settle) = (x0, None);
        for k in 0..100 {
            let r = c.step(&x);
            x = plant_step(&plant, x, r.input[0], 0.0, 0.05);
            if upright_error(x[2]) < 0.05 {
                settle.get_or_insert((k + 1) as f64 * 0.05);
            } else {
                settle = None;
            }
        }
        if let Some(t) = settle.filter(|&t| t <= 3.0) {
            ok += 1;
            worst = worst.max(t);
        }
    }
    println!("{ok} of {n} settle within 3 s (worst {worst:.2} s)");
}
