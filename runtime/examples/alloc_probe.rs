//! Runs `N` closed-loop steps of the default controller after a 40-step warm-up, for counting
//! heap allocations with an external tool, e.g.
//! `valgrind --tool=dhat target/release/examples/alloc_probe 0` vs `... 200`: the difference in
//! total blocks, divided by 200, is the allocations per control step. An optional second
//! argument sets `Hp = Hc` (e.g. 40: the Riccati QP path, `QpSettings::riccati_min_horizon`).
use generated::furuta_simplified::Nominal;
use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition};

fn main() {
    let n: usize = std::env::args().nth(1).map_or(100, |s| s.parse().unwrap());
    let mut def = OcpDefinition::furuta_default();
    if let Some(hp) = std::env::args().nth(2).map(|s| s.parse::<usize>().unwrap()) {
        def.prediction_horizon = hp;
        def.control_horizon = hp.into();
    }
    let mut c = NmpcController::new(Nominal, def, ControllerSettings::furuta()).unwrap();
    let mut x = [0.0; 4];
    for _ in 0..40 + n {
        let r = c.step(&x);
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
    }
    println!("{x:?}");
}
