//! Along a default-controller swing-up, for Hp = Hc = 10..80 (1 RK4 substep, the bench's OCP),
//! on the condensed path and on the Riccati path: which QP back end solved each RTI step, its
//! iterations, failures, and the mean time of the preparation (linearisation and condensing)
//! and of the feedback (the QP):
//! `cargo run -p runtime --release --example horizon_profile [reps]`.
#[path = "common/swing_up.rs"]
mod swing_up;
use generated::furuta_simplified::Nominal;
use runtime::qp::QpBackend;
use runtime::{
    ControllerSettings, NmpcController, OcpDefinition, QpSettings, SqpSettings, SqpSolver,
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
    let reps: usize = std::env::args().nth(1).map_or(5, |s| s.parse().unwrap());
    // An optional second argument: a fixed number of moves Hc instead of Hc = Hp.
    let fixed_hc: Option<usize> = std::env::args().nth(2).map(|s| s.parse().unwrap());
    for (hp, min_hp) in [10usize, 20, 30, 40, 60, 80]
        .into_iter()
        .flat_map(|hp| [(hp, usize::MAX), (hp, 0)])
    {
        let def = OcpDefinition {
            substeps: 1,
            prediction_horizon: hp,
            control_horizon: fixed_hc.unwrap_or(hp).into(),
            ..OcpDefinition::furuta_default()
        };
        let settings = SqpSettings {
            qp: QpSettings {
                riccati_min_horizon: min_hp,
                ..QpSettings::default()
            },
            ..SqpSettings::default()
        };
        let mut s = SqpSolver::new(Nominal, def, settings).unwrap();
        let (mut prep, mut fb, mut n) = (0.0, 0.0, 0usize);
        let (mut active, mut clar_c, mut clar_s, mut ric, mut iters) = (0, 0, 0, 0, 0u64);
        let mut failed = 0;
        let mut fb_solved = 0.0;
        for _ in 0..reps {
            swing_up::converge_at(&mut s, &traj[0].0);
            for k in 1..traj.len() {
                s.set_previous_input(&[traj[k - 1].1]);
                s.shift();
                let t = Instant::now();
                s.prepare();
                prep += t.elapsed().as_secs_f64();
                let t = Instant::now();
                let r = s.feedback(&traj[k].0);
                let e = t.elapsed().as_secs_f64();
                fb += e;
                iters += r.qp_iterations as u64;
                failed += usize::from(!r.status.is_usable());
                if r.status.is_usable() {
                    fb_solved += e;
                }

                match s.qp_backend() {
                    QpBackend::ActiveSet => active += 1,
                    QpBackend::ClarabelCondensed => clar_c += 1,
                    QpBackend::ClarabelSparse => clar_s += 1,
                    QpBackend::Riccati => ric += 1,
                    QpBackend::None => {}
                }
                n += 1;
            }
        }
        println!(
            "Hp {hp} ({}): prepare {:.1} us, feedback {:.1} us; backends active-set {active} clarabel-condensed {clar_c} clarabel-sparse {clar_s} riccati {ric}; {:.1} QP iterations; {failed} failed (feedback of the solved ones {:.1} us)",
            if min_hp == 0 { "riccati" } else { "condensed" },
            1e6 * prep / n as f64,
            1e6 * fb / n as f64,
            iters as f64 / n as f64,
            1e6 * fb_solved / (n - failed).max(1) as f64
        );
    }
}
