//! Bonus experiment: the seed's move-blocked controller (Hp = 10, Hc = 2, no terminal cost)
//! tracking a swing-up reference trajectory r(k+i) planned beforehand by the default NMPC on
//! the design model (closed loop on the prediction model, no plant), then the upright.
//! Prints the settle time on the hand-written simplified plant. Result so far (negative): the
//! Hc = 2 controller follows the plan only to about 0.8 rad and never swings up; held inputs over
//! 9 of 10 stages cannot follow a plan whose input reverses every few samples.
//!
//! `cargo run -p runtime --release --example hc2_reference`
#[path = "../tests/common/mod.rs"]
mod common;
use common::{model, plant_step, upright_error, Simplified};
use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition};

fn main() {
    let ts = 0.05;
    // 1. The plan: the default controller on the design model, 3 s.
    let mut planner = NmpcController::new(
        model(),
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let mut plan = Vec::new();
    let mut x = [0.0; 4];
    for _ in 0..60 {
        plan.push(x);
        let r = planner.step(&x);
        x = rk4(&model(), &x, &r.input, &[0.0], ts, 4);
    }
    let up = [0.0, 0.0, core::f64::consts::PI, 0.0];
    // 2. The seed's Hc = 2 controller tracking it.
    let seed = OcpDefinition::seed_exact();
    let hp = seed.prediction_horizon;
    let mut c = NmpcController::new(model(), seed, ControllerSettings::furuta()).unwrap();
    let plant = Simplified::default();
    let (mut x, mut settle, mut max_u, mut max_th) = (plan[0], None, 0.0f64, 0.0f64);
    for k in 0..120 {
        let r: Vec<[f64; 4]> = (0..=hp)
            .map(|i| plan.get(k + i).copied().unwrap_or(up))
            .collect();
        let _ = c.solver_mut().set_reference(&r);
        let rep = c.step(&x);
        max_u = max_u.max(rep.input[0].abs());
        x = plant_step(&plant, x, rep.input[0], 0.0, ts);
        max_th = max_th.max(x[2].abs());
        if upright_error(x[2]) < 0.05 {
            settle.get_or_insert((k + 1) as f64 * ts);
        } else {
            settle = None;
        }
    }
    let plan_max = plan.iter().fold(0.0f64, |m, x| m.max(x[2].abs()));
    println!(
        "Hc = 2 tracking the planned swing-up (plan reaches |theta1| {plan_max:.2}): settle \
         {settle:?} s, max |u| {max_u:.3}, max |theta1| {max_th:.2}"
    );
}
