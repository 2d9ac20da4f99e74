//! One-step RK4 error over Ts = 50 ms for 1, 2 and 4 substeps along a default-controller
//! swing-up (reference: 400 substeps): `cargo run -p runtime --release --example rk4_accuracy`.
use generated::furuta_simplified::Nominal;
use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition};

fn main() {
    let mut c = NmpcController::new(
        Nominal,
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let mut x = [0.0; 4];
    let mut traj = Vec::new();
    for _ in 0..60 {
        let r = c.step(&x);
        traj.push((x, r.input));
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 400);
    }
    for n in [1usize, 2, 4] {
        let (mut worst_rel_step, mut worst_abs) = (0.0f64, 0.0f64);
        for (x, u) in &traj {
            let exact = rk4(&Nominal, x, u, &[0.0], 0.05, 400);
            let approx = rk4(&Nominal, x, u, &[0.0], 0.05, n);
            let err = (0..4)
                .map(|k| (approx[k] - exact[k]).abs())
                .fold(0.0, f64::max);
            let change = (0..4).map(|k| (exact[k] - x[k]).abs()).fold(0.0, f64::max);
            worst_abs = worst_abs.max(err);
            if change > 1e-3 {
                worst_rel_step = worst_rel_step.max(err / change);
            }
        }
        println!("{n} substeps: worst one-step error {worst_abs:.2e} (inf-norm), {worst_rel_step:.2e} relative to the step's change");
    }
}
