//! A fixed workload for instruction counting (`scripts/instruction-counts`): `n` calls of one
//! hot function on recorded swing-up data, after a setup that does not depend on `n`, so that
//! the count of `n = 2000` minus that of `n = 1000` is the cost of 1000 calls.
//!
//! `icount_probe dynamics|jacobians|rk4_sensitivities[_1|_4]|rk4_x_u_sensitivities_1|_4|rti_step|rti_step_soft|rti_hp{H}_{condensed|riccati} N`
//! (`rk4_sensitivities`: 2 substeps, `_1` and `_4`: 1 and 4 as in the bench
//! `rk4_interval_with_sensitivities`; `rk4_x_u_sensitivities_1` and `_4`: the SQP's variant
//! without `Bd`, as in the bench `rk4_interval_x_u_sensitivities`; `rti_step`: balancing at the upright after a swing-up,
//! the plant's step included; `rti_step_soft`: the same with the soft bound
//! |theta1_dot| <= 10 rad/s of the soft 6.6 variant, whose slacks the dual active-set method
//! handles; `rti_hp{H}_{condensed|riccati}`: `rti_step` with Hp = Hc = H on the condensed or
//! the Riccati QP path)

use generated::furuta_simplified::Nominal;
use generated::Model;
use runtime::{
    rk4, rk4_with_sensitivities, rk4_with_state_input_sensitivities, ControllerSettings,
    NmpcController, OcpDefinition,
};
use std::hint::black_box;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (what, n) = match (
        args.get(1),
        args.get(2).and_then(|v| v.parse::<usize>().ok()),
    ) {
        (Some(w), Some(n)) => (w.as_str(), n),
        _ => {
            eprintln!(
                "usage: icount_probe dynamics|jacobians|rk4_sensitivities[_1|_4]|rk4_x_u_sensitivities_1|_4|rti_step|rti_step_soft N"
            );
            std::process::exit(2);
        }
    };
    // Setup (the same for every n): a default swing-up from hanging, 40 samples.
    let mut def = OcpDefinition::furuta_default();
    if what == "rti_step_soft" {
        def.state_bounds = vec![runtime::StateBound {
            lower: -10.0,
            upper: 10.0,
            ..OcpDefinition::theta1_rate_bound_soft()
        }];
    }
    // `rti_hp{H}_{condensed|riccati}`: the RTI step with Hp = Hc = H on one QP path (the
    // switch between them, `QpSettings::riccati_min_horizon`, was chosen from these counts).
    let mut settings = ControllerSettings::furuta();
    let mut what = what;
    if let Some(rest) = what.strip_prefix("rti_hp") {
        let (h, path) = rest.split_once('_').unwrap_or((rest, "condensed"));
        let hp: usize = h.parse().unwrap_or(10);
        def.prediction_horizon = hp;
        def.control_horizon = hp.into();
        settings.sqp.qp.riccati_min_horizon = if path == "riccati" { 0 } else { usize::MAX };
        what = "rti_step";
    }
    let mut c = NmpcController::new(Nominal, def, settings).expect("the OCP is valid");
    let mut x = [0.0; 4];
    let mut states = Vec::new();
    c.warm_up(&x);
    for _ in 0..40 {
        let r = c.step(&x);
        states.push((x, r.input[0]));
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
    }
    // The controller goes on balancing from where the swing-up ended (its own plant).
    let mut acc = 0.0;
    let mut plant = x;
    for k in 0..n {
        let (x, u) = states[k % states.len()];
        acc += match what {
            "dynamics" => black_box(Nominal.dynamics(black_box(&x), &[u], &[0.0]))[3],
            "jacobians" => black_box(Nominal.jacobians(black_box(&x), &[u], &[0.0])).dfdx[3][2],
            // 2 substeps; `_1` and `_4`: as many as the bench `rk4_interval_with_sensitivities`.
            "rk4_sensitivities" | "rk4_sensitivities_1" | "rk4_sensitivities_4" => {
                let substeps = match what {
                    "rk4_sensitivities_1" => 1,
                    "rk4_sensitivities_4" => 4,
                    _ => 2,
                };
                black_box(rk4_with_sensitivities(
                    &Nominal,
                    black_box(&x),
                    &[u],
                    &[0.0],
                    0.05,
                    black_box(substeps),
                ))
                .a[3][2]
            }
            "rk4_x_u_sensitivities_1" | "rk4_x_u_sensitivities_4" => {
                let substeps = if what == "rk4_x_u_sensitivities_1" {
                    1
                } else {
                    4
                };
                black_box(rk4_with_state_input_sensitivities(
                    &Nominal,
                    black_box(&x),
                    &[u],
                    &[0.0],
                    0.05,
                    black_box(substeps),
                ))
                .a[3][2]
            }
            // One controller step (RTI) balancing at the upright, on a plant of the same
            // model: the plant's 50-substep RK4 is included (about 20 000 instructions).
            "rti_step" | "rti_step_soft" => {
                let _ = x;
                let r = black_box(c.step(black_box(&plant)));
                plant = rk4(&Nominal, &plant, &r.input, &[0.0], 0.05, 50);
                r.input[0]
            }
            other => {
                eprintln!("unknown workload `{other}`");
                std::process::exit(2);
            }
        };
    }
    println!("{acc}");
}
