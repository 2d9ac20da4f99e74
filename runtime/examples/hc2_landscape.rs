//! The cost landscape of the seed's Hc = 2 OCP from hanging at rest (Hp = 10, Q3, R = 0.01,
//! |u| <= 0.35, LQR-plus-stage terminal cost, the design model): the cost of every plan of two
//! moves on a 0.01 N m grid (single shooting: the rollout of the two moves), its minimum,
//! against the converged SQP of the same OCP and of Hc = Hp = 10 (the default); then the same
//! with the energy term of `scenarios/variants/6.4-hc2-feedback.toml` (5e3 (E - E_up)^2 at every stage).
//! docs/hc2.md quotes its output.
//!
//! `cargo run -p runtime --release --example hc2_landscape`
use generated::furuta_simplified::Nominal;
use runtime::{
    ControlHorizon, OcpDefinition, OutputCost, OutputEval, OutputStages, OutputTerms, SqpSettings,
    SqpSolver,
};

fn main() {
    let x0 = [0.0; 4];
    let energy = OutputTerms {
        costs: vec![OutputCost {
            output: 0,
            weight: 5e3,
            reference: 0.05383,
            stages: OutputStages::Both,
        }],
        bounds: Vec::new(),
    };
    for (label, outputs) in [
        ("Q, R, terminal", OutputTerms::default()),
        ("+ energy 5e3", energy),
    ] {
        let ocp = |hc: usize| OcpDefinition {
            control_horizon: ControlHorizon::Moves(hc),
            outputs: outputs.clone(),
            ..OcpDefinition::furuta_default()
        };
        let solver = |hc: usize| {
            let mut s = SqpSolver::with_outputs(
                Nominal,
                ocp(hc),
                SqpSettings {
                    max_iterations: 200,
                    ..SqpSettings::default()
                },
                OutputEval::new(&Nominal),
            )
            .unwrap();
            s.set_previous_input(&[0.0]);
            s
        };
        let mut s2 = solver(2);
        let (mut best, mut at, mut j00, mut near) = (f64::INFINITY, (0.0, 0.0), 0.0, 0);
        let n = 35;
        let mut costs = Vec::new();
        for a in -n..=n {
            for b in -n..=n {
                let v = [0.01 * a as f64, 0.01 * b as f64];
                s2.set_iterate(&[x0], |j| [v[j]]);
                let j = s2.cost_of_iterate();
                costs.push(j);
                if a == 0 && b == 0 {
                    j00 = j;
                }
                if j < best {
                    best = j;
                    at = (v[0], v[1]);
                }
            }
        }
        near += costs.iter().filter(|&&j| j <= best + 0.01 * best).count();
        let (lo, hi) = costs
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &j| (l.min(j), h.max(j)));
        s2.set_iterate(&[x0], |j| [if j == 0 { at.0 } else { at.1 }]);
        let theta1_end = s2.states()[10][2];
        println!(
            "{label}: two-move grid ({} plans): J(0, 0) = {j00:.3}, min J = {best:.3} at \
             ({:.2}, {:.2}) (theta1(Hp) = {theta1_end:.3}), range {lo:.3}..{hi:.3}, \
             {near} plans within 1 % of the min",
            costs.len(),
            at.0,
            at.1
        );
        for hc in [2usize, 10] {
            let mut s = solver(hc);
            s.initialise(&x0, &[0.0]);
            let r = s.solve(&x0);
            println!(
                "  SQP from hold-input, Hc = {hc}: {:?} after {} iterations, J = {:.3}, moves \
                 {:?}",
                r.status,
                r.sqp_iterations,
                r.cost,
                s.moves()
                    .iter()
                    .map(|v| (v[0] * 1000.0).round() / 1000.0)
                    .collect::<Vec<_>>()
            );
        }
    }
}
