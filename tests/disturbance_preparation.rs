//! The scenario NMPC hands a changing disturbance estimate (the EKF's, filtered) to its solver
//! without costing the next feedback a preparation of its own, whatever the OCP: where the
//! estimate (and the reference moved for it) can move a prepared QP it is given before the
//! step, where it cannot (prediction feedback, output cost terms, output bounds at interior
//! points) into the step's preparation (`NmpcController::step_then`). Every step linearises
//! the horizon once (its preparation; twice when the feedback has to prepare again, which
//! giving every update before the step does in the last three cases), and the solver holds
//! the filtered estimate, which follows the estimates given.

use furuta::closed_loop::Controller;
use furuta::scenario::Scenario;
use furuta::scenario_nmpc::ScenarioNmpc;

mod support;

const PI: f64 = core::f64::consts::PI;

/// 6.5 (EKF, noise, Hc = Hp = 10), with `extra` inserted before its `[controller.identify]`
/// table and `line` appended to its `[controller]` table.
fn variant(extra: &str, line: &str) -> Scenario {
    let path = support::scenario("6.5-noise.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text.replacen(
        "[controller.identify]",
        &format!("{extra}\n[controller.identify]"),
        1,
    );
    let text = text.replacen("u_max = 0.35", &format!("u_max = 0.35\n{line}"), 1);
    Scenario::parse(&text, &path).unwrap()
}

#[test]
fn a_changing_disturbance_estimate_costs_one_linearisation_per_step() {
    let cases = [
        ("6.5 (plain)", variant("", ""), true),
        (
            "6.5 with an output cost",
            variant(
                "[[controller.output_costs]]\noutput = \"energy\"\nweight = 1.0\n\
                 reference = \"upright\"\nstages = \"terminal\"\n",
                "",
            ),
            false,
        ),
        (
            "6.5 with output bounds at 5 points per interval",
            variant(
                "[controller.output_bounds]\ntip_height = { min = -1.0 }\n",
                "output_bound_points = 5",
            ),
            false,
        ),
        (
            "6.5-noise-hc2 (prediction feedback)",
            support::load_scenario("6.5-noise-hc2.toml"),
            false,
        ),
    ];
    for (name, scenario, moves) in cases {
        let mut c = ScenarioNmpc::new(&scenario).unwrap();
        let solver = c.controller().solver();
        let moves_both =
            solver.reference_moves_prepared_qp() && solver.disturbance_moves_prepared_qp();
        assert_eq!(moves_both, moves, "{name}");
        let mut x = [0.0, 0.0, PI - 0.02, 0.05];
        c.warm_up(&x, &[0.0]);
        let mut seen = Vec::new();
        // The first disturbance after the construction always prepares again (the solver's
        // linearisation leaves `Bd` out until then): counted from the step after it.
        let mut before = 0;
        for k in 0..40 {
            // Estimates near the upright (inside the disturbance path's gate), changing
            // every sample.
            let d = 0.002 + 1e-4 * k as f64;
            let out = c.step(0.05 * k as f64, &x, &[d]);
            assert!(out.ok, "{name}, step {k}: {}", out.status);
            let solver = c.controller().solver();
            assert!(solver.is_prepared(), "{name}, step {k}");
            if k == 0 {
                before = solver.linearisations();
            }
            assert_eq!(
                solver.linearisations() - before,
                k as u64,
                "{name}, step {k}: one linearisation per step"
            );
            seen.push(solver.disturbance()[0]);
            x[2] = PI - 0.02 + 0.001 * (k % 3) as f64;
        }
        // The filtered estimate reaches the solver and rises with the estimates given.
        assert!(seen[39] > 0.001 && seen[39] < 0.0062, "{name}: {seen:?}");
        assert!(seen.windows(2).all(|w| w[1] >= w[0]), "{name}: {seen:?}");
    }
}
