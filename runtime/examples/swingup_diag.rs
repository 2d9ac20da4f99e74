//! Diagnostic: closed loop from hanging at rest on the hand-written simplified plant, knobs via
//! environment variables (MODE=rti|as|sqp, INIT=iterations of the first call, HYST=branch
//! hysteresis, Q=1|2|3, HC, SUB=substeps, TRACE=1 prints every step).
//!
//! `cargo run -p runtime --release --example swingup_diag`
#[path = "../tests/common/mod.rs"]
mod common;
use common::{model, plant_step, upright_error, Simplified};
use runtime::{ControllerSettings, NmpcController, OcpDefinition, SolveMode};

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

fn main() {
    let mut ocp = OcpDefinition::furuta_default();
    ocp.state_weight = match env("Q", 3) {
        1 => diag(OcpDefinition::Q1),
        2 => diag(OcpDefinition::Q2),
        _ => diag(OcpDefinition::Q3),
    };
    ocp.control_horizon = env("HC", ocp.moves()).into();
    ocp.substeps = env("SUB", ocp.substeps);
    if std::env::var("TERM_STD").is_ok() {
        let lin = runtime::rk4_with_sensitivities(
            &model(),
            &ocp.reference,
            &[0.0],
            &[0.0],
            ocp.ts,
            ocp.substeps,
        );
        let a = nalgebra::DMatrix::from_fn(4, 4, |i, j| lin.a[i][j]);
        let b = nalgebra::DMatrix::from_fn(4, 1, |i, _| lin.b[i][0]);
        let q = nalgebra::DMatrix::from_fn(4, 4, |i, j| ocp.state_weight[i][j]);
        let r = nalgebra::DMatrix::from_element(1, 1, env("TERM_R", 0.01));
        let (p, _) = runtime::lqr::discrete_riccati(&a, &b, &q, &r, 1e-12, 200_000).unwrap();
        let mut m = vec![0.0; 25];
        for i in 0..4 {
            for j in 0..4 {
                m[i * 5 + j] = p[(i, j)];
            }
        }
        eprintln!(
            "std P diag {:?}",
            (0..4).map(|i| p[(i, i)]).collect::<Vec<_>>()
        );
        ocp.terminal_cost = runtime::TerminalCost::Matrix(m);
    }
    let tscale: f64 = env("TSCALE", 1.0);
    let tadd: f64 = env("TADD", 0.0);
    if tscale != 1.0 || tadd != 0.0 {
        let sv = runtime::SqpSolver::<_, 4, 1, 1>::new(
            model(),
            ocp.clone(),
            runtime::SqpSettings::default(),
        )
        .unwrap();
        let mut m: Vec<f64> = sv
            .terminal_matrix()
            .unwrap()
            .iter()
            .map(|v| v * tscale)
            .collect();
        m[2 * 5 + 2] += tadd;
        ocp.terminal_cost = runtime::TerminalCost::Matrix(m);
    }
    if std::env::var("NOTERM").is_ok() {
        ocp.terminal_cost = runtime::TerminalCost::None;
    }
    ocp.prediction_horizon = env("HP", ocp.prediction_horizon);
    if std::env::var("HC").is_err() {
        ocp.control_horizon = ocp.prediction_horizon.into();
    }
    let mut s = ControllerSettings::furuta();
    s.shift_warm_start = env("SHIFT", 1) == 1;
    s.mode = match std::env::var("MODE").as_deref() {
        Ok("rti") => SolveMode::RealTimeIteration,
        Ok("sqp") => SolveMode::SqpToConvergence,
        _ => s.mode,
    };
    s.sqp.qp.tolerance = env("QPTOL", s.sqp.qp.tolerance);
    if std::env::var("NOBOUND").is_ok() {
        ocp.input_bounds = None;
    }
    s.initial_sqp_iterations = env("INIT", s.initial_sqp_iterations);
    s.branch_hysteresis = env("HYST", s.branch_hysteresis);
    s.sqp.line_search = env("LS", 1) == 1;
    let trace = env("TRACE", 0) == 1;
    let mut c = NmpcController::new(model(), ocp, s).unwrap();
    let plant = Simplified::default();
    let mut x = [0.0; 4];
    let (mut settle, mut max_u, mut max_t) = (None, 0.0f64, 0.0f64);
    let mut times = Vec::new();
    let mut qpit = Vec::new();
    for k in 0..120 {
        let r = c.step(&x);
        times.push((r.feedback_time + r.prepare_time).as_secs_f64() * 1e6);
        qpit.push(r.qp_iterations);
        max_u = max_u.max(r.input[0].abs());
        if trace {
            let pred = c.predicted_states();
            println!(
                "k {k:3} x [{:7.3} {:7.3} {:7.3} {:7.3}] u {:7.4} cost {:9.2} kkt {:9.2e} it {} pred_end_th1 {:7.3} ref {:6.3} {:?}",
                x[0], x[1], x[2], x[3], r.input[0], r.cost, r.kkt_residual, r.sqp_iterations,
                pred[pred.len() - 1][2], c.solver().reference()[0][2], r.outcome
            );
        }
        x = plant_step(&plant, x, r.input[0], 0.0, 0.05);
        max_t = max_t.max(x[3].abs());
        if upright_error(x[2]) < 0.05 {
            settle.get_or_insert((k + 1) as f64 * 0.05);
        } else {
            settle = None;
        }
    }
    qpit.sort();
    println!(
        "qp iterations median {} max {}",
        qpit[qpit.len() / 2],
        qpit[qpit.len() - 1]
    );
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "settle {settle:?} max|u| {max_u:.3} peak|th1dot| {max_t:.2} step median {:.0} us max {:.0} us",
        times[times.len() / 2],
        times[times.len() - 1]
    );
}

fn diag(d: [f64; 4]) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for i in 0..4 {
        m[i][i] = d[i];
    }
    m
}
