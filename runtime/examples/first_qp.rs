//! Diagnostic: the terminal matrix and the first Gauss-Newton step (or, with `SOLVE=1`, SQP to
//! convergence) from the zero guess at hanging rest, default OCP (`Q1=1`: weight Q1; `HP=n`;
//! `NOBOUND=1`: no input bound; `N=n`: that many full RTI steps).
//!
//! `cargo run -p runtime --release --example first_qp`
#[path = "../tests/common/mod.rs"]
mod common;
use common::model;
use runtime::{OcpDefinition, SqpSettings, SqpSolver};

fn main() {
    let mut ocp = OcpDefinition::furuta_default();
    if std::env::var("Q1").is_ok() {
        ocp.state_weight = [
            [0.1, 0., 0., 0.],
            [0., 0.9, 0., 0.],
            [0., 0., 7., 0.],
            [0., 0., 0., 1.],
        ];
    }
    ocp.prediction_horizon = std::env::var("HP")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10);
    ocp.control_horizon = ocp.prediction_horizon.into();
    if std::env::var("NOBOUND").is_ok() {
        ocp.input_bounds = None;
    }
    let mut s = SqpSolver::<_, 4, 1, 1>::new(model(), ocp, SqpSettings::default()).unwrap();
    let t = s.terminal_matrix().unwrap().to_vec();
    println!("terminal P:");
    for r in 0..5 {
        println!(
            "  {:?}",
            &t[r * 5..r * 5 + 5]
                .iter()
                .map(|v| format!("{v:10.3}"))
                .collect::<Vec<_>>()
        );
    }
    s.initialise(&[0.0; 4], &[0.0]);
    let n = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    for it in 0..n {
        let r = if std::env::var("SOLVE").is_ok() {
            s.settings.max_iterations = 200;
            s.solve(&[0.0; 4])
        } else {
            s.feedback(&[0.0; 4])
        };
        println!("iter {it}: {r:?}");
        for (i, x) in s.states().iter().enumerate() {
            let u = if i < s.ocp().prediction_horizon {
                s.input(i)[0]
            } else {
                f64::NAN
            };
            println!(
                "  {i:2} x [{:8.3} {:8.3} {:8.3} {:8.3}] u {u:8.4}",
                x[0], x[1], x[2], x[3]
            );
        }
    }
}
