//! Controller-quality experiments (issue: beat the reference on the seed's metrics): every
//! variant of terminal cost and first plan on the seed scenarios, cold starts near upright,
//! pulses, dead time and parameter mismatch.
//!
//! `cargo run --release --example quality -- all|scenarios|cold|delay|pulse|mismatch
//! [variant...]`; environment knobs for the disturbance path and the OCP (TC, MEDIAN, GATE,
//! INPRED, INTARGET, DNOISE, CONST, R, HP, TS, SUB, SQP, CLARABEL) and diagnostics (SCEN, RUN,
//! DUMP, SHOWFAIL, ABLATE, LQRCHECK, LQR_R) are read in `sim`, `apply` and `main`.

use furuta::closed_loop::run;
use furuta::metrics::upright_error;
use furuta::scenario::{Scenario, TerminalKind};
use furuta::scenario_nmpc::{settings_from_config, ScenarioNmpc};
use runtime::{ControllerSettings, InitialGuess};
use std::path::Path;

#[derive(Clone, Copy)]
struct Variant {
    name: &'static str,
    terminal: TerminalKind,
    scale: Option<f64>,
    line_search_first: bool,
    cap: usize,
    lqr_guess: bool,
}

const VARIANTS: &[Variant] = &[
    Variant {
        name: "old",
        terminal: TerminalKind::Lqr,
        scale: None,
        line_search_first: true,
        cap: 30,
        lqr_guess: false,
    },
    Variant {
        name: "old-full",
        terminal: TerminalKind::Lqr,
        scale: None,
        line_search_first: false,
        cap: 200,
        lqr_guess: true,
    },
    Variant {
        name: "ps1-ls",
        terminal: TerminalKind::LqrPlusStage,
        scale: Some(1.0),
        line_search_first: true,
        cap: 200,
        lqr_guess: true,
    },
    Variant {
        name: "ps1-full",
        terminal: TerminalKind::LqrPlusStage,
        scale: Some(1.0),
        line_search_first: false,
        cap: 200,
        lqr_guess: true,
    },
    Variant {
        name: "ps1-full-nolqr",
        terminal: TerminalKind::LqrPlusStage,
        scale: Some(1.0),
        line_search_first: false,
        cap: 200,
        lqr_guess: false,
    },
    Variant {
        name: "lqr1-full",
        terminal: TerminalKind::Lqr,
        scale: Some(1.0),
        line_search_first: false,
        cap: 200,
        lqr_guess: true,
    },
];

fn load(name: &str) -> Scenario {
    Scenario::load(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenarios")
            .join(name),
    )
    .unwrap()
}

fn apply(v: &Variant, s: &Scenario) -> (Scenario, ControllerSettings) {
    let mut s = s.clone();
    s.controller.terminal_cost = v.terminal;
    s.controller.terminal_scale = v.scale;
    if let Some(r) = std::env::var("R").ok().and_then(|v| v.parse().ok()) {
        s.controller.r = r;
    }
    if let Some(r) = std::env::var("HP").ok().and_then(|v| v.parse().ok()) {
        s.controller.hp = r;
        s.controller.hc = runtime::ControlHorizon::Moves(r);
    }
    if let Some(r) = std::env::var("SUB").ok().and_then(|v| v.parse().ok()) {
        s.controller.rk4_substeps = Some(r);
    }
    if let Some(r) = std::env::var("TS").ok().and_then(|v| v.parse().ok()) {
        s.controller.ts = r;
    }
    if std::env::var("SQP").is_ok() {
        s.controller.mode = Some(furuta::scenario::IterationMode::Sqp);
    }
    let mut set = settings_from_config(&s.controller);
    set.initial_line_search = v.line_search_first;
    if std::env::var("CLARABEL").is_ok() {
        set.sqp.qp.condensed_box = false;
    }
    set.initial_sqp_iterations = v.cap;
    set.initial_guesses = if v.lqr_guess {
        vec![InitialGuess::HoldInput, InitialGuess::SaturatedLqr]
    } else {
        vec![InitialGuess::HoldInput]
    };
    (s, set)
}

struct Out {
    osc: f64,
    t_up: Option<f64>,
    settle: Option<f64>,
    max_u: f64,
    peak: Option<f64>,
    recovery: Option<f64>,
    max_e_after0: f64,
    fails: usize,
    first_iters: usize,
    theta0_ss: f64,
}

fn sim(v: &Variant, s: &Scenario) -> Out {
    let (s, set) = apply(v, s);
    let mut c = ScenarioNmpc::with_settings(&s, set).unwrap();
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(tc) = env("TC") {
        c.disturbance_path.time_constant = tc;
    }
    if let Some(g) = env("GATE") {
        c.disturbance_path.gate = g;
    }
    if let Some(w) = env("MEDIAN") {
        c.disturbance_path.median_window = w;
    }
    if let Some(p) = env("INPRED") {
        c.disturbance_path.in_prediction = p != 0.0;
    }
    if let Some(p) = env("INTARGET") {
        c.disturbance_path.in_target = p != 0.0;
    }
    let mut s = s;
    if let Some(q) = env("DNOISE") {
        s.estimator.disturbance_noise = Some(q);
    }
    if let Some(q) = env("CONST") {
        s.disturbance.constant = q;
    }
    let log = match run(&s, &mut c, |_, _| {}) {
        Ok(l) => l,
        Err(e) => {
            eprintln!(
                "{} {}: {e}; first plan {:?}",
                s.name,
                v.name,
                c.controller().last_first_plan()
            );
            if let Some(r) = &c.last_report {
                eprintln!("last {:?}", r);
            }
            return Out {
                osc: f64::NAN,
                t_up: None,
                settle: None,
                max_u: f64::NAN,
                peak: None,
                recovery: None,
                max_e_after0: f64::NAN,
                fails: 999,
                first_iters: 0,
                theta0_ss: f64::NAN,
            };
        }
    };
    let m = furuta::metrics::compute(&log, &furuta::closed_loop::metrics_context(&s));
    if std::env::var("DUMP").is_ok() {
        for r in log.rows.iter().step_by(1).take(240) {
            eprintln!(
                "  t {:.2} e {:+.3} th0 {:+.3} th0d {:+.2} th1d {:+.2} u {:+.3} {} it {}",
                r.t,
                upright_error(r.x[2]),
                r.x[0],
                r.x[1],
                r.x[3],
                r.u[0],
                r.status,
                r.iterations
            );
        }
    }
    if std::env::var("SHOWFAIL").is_ok() {
        for r in log.rows.iter().filter(|r| !r.ok).take(8) {
            eprintln!(
                "  t {:.2} status {} x {:?} u {:.3}",
                r.t, r.status, r.x, r.u[0]
            );
        }
    }
    let first_iters = c
        .controller()
        .last_first_plan()
        .map_or(0, |f| f.sqp_iterations);
    // Period-2 oscillation after settling: amplitude of the alternating part of u over the
    // last 2 s (0 for a smooth input).
    let tail: Vec<f64> = log.rows.iter().rev().take(40).map(|r| r.u[0]).collect();
    let osc = tail
        .windows(3)
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).abs() / 4.0)
        .fold(0.0, f64::max);
    Out {
        osc,
        t_up: m.swing_up_time,
        settle: m.settling_time,
        max_u: m.max_abs_u,
        peak: m.disturbance_peak,
        recovery: m.recovery_time,
        max_e_after0: log
            .rows
            .iter()
            .map(|r| upright_error(r.x[2]).abs())
            .fold(0.0, f64::max),
        fails: m.failed_steps,
        first_iters,
        theta0_ss: m.steady_state_base_error,
    }
}

struct Lqr {
    k: Vec<f64>,
    umax: f64,
}

impl furuta::closed_loop::Controller for Lqr {
    fn step(&mut self, _t: f64, x: &[f64], _d: &[f64]) -> furuta::closed_loop::ControlOutput {
        let e = [x[0], x[1], upright_error(x[2]), x[3]];
        let u: f64 = -(0..4).map(|i| self.k[i] * e[i]).sum::<f64>();
        furuta::closed_loop::ControlOutput {
            u: vec![u.clamp(-self.umax, self.umax)],
            status: "lqr".into(),
            ok: true,
            iterations: 0,
        }
    }
}

fn lqr_osc(s: &Scenario) -> (f64, f64) {
    let mut ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    if let Some(r) = std::env::var("LQR_R").ok().and_then(|v| v.parse().ok()) {
        ocp.input_rate_weight = [[r]];
    }
    let k = runtime::lqr::state_feedback_gain(&generated::furuta_simplified::Nominal, &ocp, &[0.0])
        .unwrap();
    let mut c = Lqr { k, umax: 0.35 };
    let mut s = s.clone();
    s.initial_state = vec![0.0, 0.0, std::f64::consts::PI + 0.1, 0.0];
    let log = run(&s, &mut c, |_, _| {}).unwrap();
    let tail: Vec<f64> = log.rows.iter().rev().take(40).map(|r| r.u[0]).collect();
    let osc = tail
        .windows(3)
        .map(|w| (w[0] - 2.0 * w[1] + w[2]).abs() / 4.0)
        .fold(0.0, f64::max);
    let e = log
        .rows
        .iter()
        .rev()
        .take(40)
        .map(|r| upright_error(r.x[2]).abs())
        .fold(0.0, f64::max);
    (osc, e)
}

fn f(o: Option<f64>) -> String {
    o.map_or("-".into(), |v| format!("{v:.3}"))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let what = args.first().cloned().unwrap_or("all".into());
    let variants: Vec<&Variant> = VARIANTS
        .iter()
        .filter(|v| args.len() < 2 || args[1..].iter().any(|a| a == v.name))
        .collect();
    if what == "all" || what == "scenarios" {
        for name in [
            "6.1-no-input-bounds",
            "6.2-input-bounds",
            "6.3-q2",
            "6.3-q3",
            "6.4-disturbance",
            "6.5-noise",
            "6.6-output-bounds",
        ] {
            let s = load(&format!("{name}.toml"));
            for v in &variants {
                let o = sim(v, &s);
                println!(
                    "{name:20} {:16} t_up {} settle {} max|u| {:.3} peak {} fails {} first_it {} th0ss {:.4}",
                    v.name, f(o.t_up), f(o.settle), o.max_u, f(o.peak), o.fails, o.first_iters, o.theta0_ss
                );
            }
        }
    }
    if what == "all" || what == "cold" {
        let base = load("6.3-q3.toml");
        let starts: Vec<(f64, f64)> = vec![
            (0.1, 0.0),
            (0.2, 0.0),
            (0.3, 0.0),
            (0.5, 0.0),
            (-0.3, 0.0),
            (0.033, 1.5),
            (0.033, -1.5),
            (0.033, 2.0),
            (0.033, -2.0),
            (0.033, 3.0),
            (0.033, -3.0),
        ];
        for v in &variants {
            let mut worst: f64 = 0.0;
            let mut line = String::new();
            for (e, w) in &starts {
                let mut s = base.clone();
                s.duration = 3.0;
                s.initial_state = vec![0.0, 0.0, std::f64::consts::PI + e, *w];
                let o = sim(v, &s);
                worst = worst.max(o.max_e_after0);
                line += &format!(" {:.2}", o.max_e_after0);
            }
            println!("cold {:16} worst {worst:.3} |{line}", v.name);
        }
    }
    if what == "all" || what == "delay" {
        for name in ["6.3-q3", "6.4-disturbance"] {
            let base = load(&format!("{name}.toml"));
            for v in &variants {
                let mut line = String::new();
                for (dp, dc) in [
                    (0.02, 0.02),
                    (0.03, 0.03),
                    (0.05, 0.05),
                    (0.02, 0.0),
                    (0.03, 0.0),
                ] {
                    let mut s = base.clone();
                    s.plant.delay = dp;
                    s.controller.delay = dc;
                    let o = sim(v, &s);
                    line += &format!(
                        " D{dp}/{dc}: up {} set {} pk {} |",
                        f(o.t_up),
                        f(o.settle),
                        f(o.peak)
                    );
                }
                println!("delay {name} {:12} {line}", v.name);
            }
        }
    }
    if what == "mismatch" {
        use generated::furuta_full;
        let names = furuta_full::PARAMETER_NAMES;
        let nominal = furuta_full::Params::NOMINAL.to_array();
        for scen in ["6.2-input-bounds", "6.3-q3", "6.4-disturbance"] {
            if std::env::var("SCEN").is_ok_and(|v| v != scen) {
                continue;
            }
            let base = load(&format!("{scen}.toml"));
            for v in &variants {
                for (a, n) in [(0.2, 100), (0.3, 50)] {
                    let mut rng = furuta::plant::SplitMix64::new(7);
                    let mut ok = 0;
                    let mut worst_up: f64 = 0.0;
                    let mut fails = String::new();
                    let only: Option<usize> =
                        std::env::var("RUN").ok().and_then(|v| v.parse().ok());
                    for run_i in 0..n {
                        let mut s = base.clone();
                        s.duration = 12.0;
                        s.disturbance.pulse = None;
                        s.plant.params = names
                            .iter()
                            .zip(nominal)
                            .map(|(name, v0)| furuta::scenario::ParamOverride {
                                name: name.to_string(),
                                value: if *name == "g" && std::env::var("SCALEG").is_err() {
                                    v0
                                } else {
                                    v0 * (1.0 + rng.symmetric(a))
                                },
                                line: 0,
                            })
                            .collect();
                        if only.is_some_and(|k| k != run_i) {
                            continue;
                        }
                        if only.is_some() {
                            for po in &s.plant.params {
                                eprint!(
                                    "{}={:.3} ",
                                    po.name,
                                    po.value
                                        / nominal
                                            [names.iter().position(|n| *n == po.name).unwrap()]
                                );
                            }
                            eprintln!();
                        }
                        if std::env::var("ABLATE").is_ok() && only.is_some() {
                            for j in 0..s.plant.params.len() {
                                let mut s2 = s.clone();
                                s2.plant.params[j].value = nominal[j];
                                let o2 = sim(v, &s2);
                                eprintln!(
                                    "  without {}: up {} osc {:.4}",
                                    names[j],
                                    f(o2.t_up),
                                    o2.osc
                                );
                            }
                        }
                        if std::env::var("LQRCHECK").is_ok() {
                            let (osc, e) = lqr_osc(&s);
                            if osc > 1e-3 || e > 0.1 {
                                eprintln!("  lqr run {run_i}: osc {osc:.4} e {e:.3}");
                            }
                        }
                        let o = sim(v, &s);
                        let good = o.t_up.is_some_and(|t| t <= 5.0)
                            && o.max_u <= 0.35 + 1e-9
                            && o.osc < 1e-3;
                        if good {
                            ok += 1;
                            worst_up = worst_up.max(o.t_up.unwrap());
                        } else {
                            fails += &format!(
                                " #{run_i}(up {} osc {:.4} fails {})",
                                f(o.t_up),
                                o.osc,
                                o.fails
                            );
                        }
                    }
                    println!("mismatch {scen} {:12} +-{a}: {ok}/{n} ok, worst t_up {worst_up:.2};{fails}", v.name);
                }
            }
        }
    }
    if what == "all" || what == "pulse" {
        let base = load("6.4-disturbance.toml");
        for v in &variants {
            for ekf in [true, false] {
                let mut first_fail = None;
                let mut peak01 = None;
                let mut m = 0.0;
                while m <= 0.0601 {
                    let mut s = base.clone();
                    s.estimator.enabled = ekf;
                    if let Some(p) = s.disturbance.pulse.as_mut() {
                        p.magnitude = m;
                    }
                    s.duration = 16.0;
                    let o = sim(v, &s);
                    if (m - 0.01f64).abs() < 1e-9 {
                        peak01 = o.peak;
                    }
                    let ok = o.recovery.is_some_and(|t| t <= 2.0) && o.fails == 0;
                    if !ok && first_fail.is_none() {
                        first_fail = Some(m);
                        break;
                    }
                    m += 0.001;
                }
                println!(
                    "pulse {:16} ekf {ekf} peak@0.01 {} first fail {}",
                    v.name,
                    f(peak01),
                    f(first_fail)
                );
            }
        }
    }
}
