//! The replay of `benches/nmpc.rs`'s `rti_step_vs_horizon/hc=hp_condensed/{H}` for instruction
//! counting and for the QP iterations per step: `passes` passes over the 40-sample swing-up of
//! the Hp = Hc = H controller, each RTI step (shift, prepare, feedback) from the recorded state:
//! `replay_profile H passes [verbose]`. Under callgrind, (count of 2 P passes - count of P) / P
//! is the cost of one pass of 39 RTI steps (the setup cancels).
#[path = "common/swing_up.rs"]
mod swing_up;
use generated::furuta_simplified::Nominal;
use runtime::{
    ControllerSettings, NmpcController, OcpDefinition, QpSettings, SqpSettings, SqpSolver,
};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let hp: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(80);
    let passes: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1);
    let verbose = args.get(3).is_some();
    let def = OcpDefinition {
        substeps: 1,
        prediction_horizon: hp,
        control_horizon: hp.into(),
        ..OcpDefinition::furuta_default()
    };
    let mut c = NmpcController::new(Nominal, def.clone(), ControllerSettings::furuta()).unwrap();
    let (states, _) = swing_up::record(&mut c, 40);
    let settings = SqpSettings {
        qp: QpSettings::default(),
        ..SqpSettings::default()
    };
    let mut s = SqpSolver::new(Nominal, def, settings).unwrap();
    let (mut iters, mut failed, mut total) = (0u64, 0usize, 0.0);
    for _ in 0..passes {
        s.set_previous_input(&[0.0]);
        swing_up::converge_at(&mut s, &states[0].0);
        for k in 1..states.len() {
            s.set_previous_input(&[states[k - 1].1]);
            s.shift();
            let t = Instant::now();
            let r = rti_step(&mut s, &states[k].0);
            let e = t.elapsed().as_secs_f64();
            total += e;
            iters += r.qp_iterations as u64;
            failed += usize::from(!r.status.is_usable());
            if verbose {
                println!(
                    "step {k:2}: qp iterations {:3}, {:?}, {:.1} us",
                    r.qp_iterations,
                    s.qp_backend(),
                    e * 1e6
                );
            }
        }
    }
    let n = (passes * (states.len() - 1)) as f64;
    println!(
        "hp {hp}: {passes} passes, mean qp iterations {:.2}, failed {failed}, mean step {:.1} us",
        iters as f64 / n,
        total / n * 1e6
    );
}

/// One RTI step (the bench's `rti_step`), not inlined: `--toggle-collect=*rti_step*` counts it
/// alone.
#[inline(never)]
fn rti_step(s: &mut SqpSolver<Nominal, 4, 1, 1>, x: &[f64; 4]) -> runtime::SqpReport {
    s.prepare();
    black_box(s.feedback(x))
}
