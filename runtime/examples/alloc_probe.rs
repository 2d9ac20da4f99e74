//! Runs `N` closed-loop steps of the default controller after a 40-step warm-up, for counting
//! heap allocations with an external tool, e.g.
//! `valgrind --tool=dhat target/release/examples/alloc_probe 0` vs `... 200`: the difference in
//! total blocks, divided by 200, is the allocations per control step.
use generated::furuta_simplified::Nominal;
use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition};

fn main() {
    let n: usize = std::env::args().nth(1).map_or(100, |s| s.parse().unwrap());
    let mut c = NmpcController::new(
        Nominal,
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let mut x = [0.0; 4];
    for _ in 0..40 + n {
        let r = c.step(&x);
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
    }
    println!("{x:?}");
}
