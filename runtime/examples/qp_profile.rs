//! Times the QP alone (sparse and condensed) along a default-controller swing-up, with the
//! interior-point iteration counts: `cargo run -p runtime --release --example qp_profile`.
#[path = "common/swing_up.rs"]
mod swing_up;
use generated::furuta_simplified::Nominal;
use runtime::{
    ControllerSettings, NmpcController, OcpDefinition, QpForm, QpSettings, SqpSettings, SqpSolver,
};
use std::time::Instant;

fn main() {
    let mut c = NmpcController::new(
        Nominal,
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let (traj, _) = swing_up::record(&mut c, 40);
    let reps: usize = std::env::args().nth(1).map_or(20, |s| s.parse().unwrap());
    for (form, refinement_steps, tolerance) in [
        (QpForm::Sparse, 10, 1e-9),
        (QpForm::Condensed, 10, 1e-9),
        (QpForm::Sparse, 0, 1e-9),
        (QpForm::Condensed, 0, 1e-9),
        (QpForm::Condensed, 0, 1e-8),
    ] {
        let settings = SqpSettings {
            qp: QpSettings {
                form,
                refinement_steps,
                tolerance,
                ..QpSettings::default()
            },
            ..SqpSettings::default()
        };
        let mut s = SqpSolver::new(Nominal, OcpDefinition::furuta_default(), settings).unwrap();
        let (mut total, mut iters, mut n) = (0.0, 0u64, 0u64);
        for _ in 0..reps {
            s.initialise(&traj[0].0, &[0.0]);
            let _ = s.solve(&traj[0].0);
            for k in 1..traj.len() {
                s.set_previous_input(&[traj[k - 1].1]);
                s.shift();
                s.prepare();
                let t = Instant::now();
                let st = s.solve_qp(&traj[k].0);
                total += t.elapsed().as_secs_f64();
                let r = s.feedback(&traj[k].0);
                iters += r.qp_iterations as u64;
                n += 1;
                let _ = st;
            }
        }
        println!(
            "{form:?} refinement {refinement_steps} tol {tolerance:e}: QP alone mean {:.1} us, {:.1} interior-point iterations on average",
            1e6 * total / n as f64,
            iters as f64 / n as f64
        );
    }
}
