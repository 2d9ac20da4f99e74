//! Closed-loop comparison of solve modes and RK4 substeps on the hand-written simplified
//! plant: settle time from hanging at rest, max |u|, and how many of 30 random starts settle
//! (|theta1 - pi| < 0.05 for good) within 3 s.
//!
//! `cargo run -p runtime --release --example compare_modes`
#[path = "../tests/common/mod.rs"]
mod common;
use common::{model, plant_step, upright_error, Rng, Simplified};
use runtime::{ControllerSettings, NmpcController, OcpDefinition, SolveMode};

fn run(ocp: &OcpDefinition<4, 1>, mode: SolveMode, x0: [f64; 4]) -> (Option<f64>, f64, usize) {
    let settings = ControllerSettings {
        mode,
        ..ControllerSettings::furuta()
    };
    let mut c = NmpcController::new(model(), ocp.clone(), settings).unwrap();
    let plant = Simplified::default();
    let (mut x, mut settle, mut max_u, mut max_qps) = (x0, None, 0.0f64, 0);
    for k in 0..100 {
        let r = c.step(&x);
        max_u = max_u.max(r.input[0].abs());
        max_qps = max_qps.max(r.sqp_iterations);
        x = plant_step(&plant, x, r.input[0], 0.0, 0.05);
        if upright_error(x[2]) < 0.05 {
            settle.get_or_insert((k + 1) as f64 * 0.05);
        } else {
            settle = None;
        }
    }
    (settle, max_u, max_qps)
}

fn main() {
    for substeps in [1usize, 2, 4] {
        let ocp = OcpDefinition {
            substeps,
            ..OcpDefinition::furuta_default()
        };
        for mode in [
            SolveMode::RealTimeIteration,
            SolveMode::AdvancedStep,
            SolveMode::SqpToConvergence,
        ] {
            let (rest, max_u, _) = run(&ocp, mode, [0.0; 4]);
            let mut rng = Rng(0xC0FFEE);
            let (mut ok, mut worst) = (0, 0.0f64);
            for _ in 0..30 {
                let pi = core::f64::consts::PI;
                let x0 = [
                    rng.uniform(-1.0, 1.0),
                    rng.uniform(-3.0, 3.0),
                    rng.uniform(-pi, pi),
                    rng.uniform(-3.0, 3.0),
                ];
                if let (Some(t), _, _) = run(&ocp, mode, x0) {
                    if t <= 3.0 {
                        ok += 1;
                        worst = worst.max(t);
                    }
                }
            }
            println!("substeps {substeps} {mode:?}: from rest settles at {rest:?} s (max |u| {max_u:.3}); random starts settled within 3 s: {ok}/30 (worst {worst:.2} s)");
        }
    }
}
