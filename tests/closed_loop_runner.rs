//! The closed-loop runner with a test controller (a discrete LQR on the upright linearisation,
//! computed here by its own Riccati iteration): the plant, estimator and log are wired as the
//! module documents, runs are reproducible, and a bad controller output is never applied.

use std::f64::consts::PI;

use furuta::closed_loop::{run, ControlOutput, Controller};
use furuta::metrics::compute;
use furuta::scenario::Scenario;
use generated::{furuta_simplified, Model};
use nalgebra::{SMatrix, SVector};

struct Lqr {
    k: SMatrix<f64, 1, 4>,
    /// Use the estimated disturbance: regulate to the equilibrium it implies.
    use_estimate: bool,
}

impl Lqr {
    fn new(ts: f64) -> Self {
        let j = furuta_simplified::Nominal.jacobians(&[0.0, 0.0, PI, 0.0], &[0.0], &[0.0]);
        // Van Loan: exp([[A, B], [0, 0]] Ts) = [[Ad, Bd], [0, I]] (ZOH discretisation).
        let mut m = SMatrix::<f64, 5, 5>::zeros();
        for i in 0..4 {
            for c in 0..4 {
                m[(i, c)] = j.dfdx[i][c] * ts;
            }
            m[(i, 4)] = j.dfdu[i][0] * ts;
        }
        let e = m.exp();
        let ad: SMatrix<f64, 4, 4> = e.fixed_view::<4, 4>(0, 0).into_owned();
        let bd: SMatrix<f64, 4, 1> = e.fixed_view::<4, 1>(0, 4).into_owned();
        let q = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([4.0, 0.9, 9.0, 1.0]));
        let r = 1.0;
        let mut p = q;
        let mut k = SMatrix::<f64, 1, 4>::zeros();
        for _ in 0..5000 {
            let s = r + (bd.transpose() * p * bd)[(0, 0)];
            k = (bd.transpose() * p * ad) / s;
            p = q + ad.transpose() * p * (ad - bd * k);
        }
        Lqr {
            k,
            use_estimate: true,
        }
    }
}

impl Controller for Lqr {
    fn step(&mut self, _t: f64, x: &[f64], d: &[f64]) -> ControlOutput {
        let d = d[0];
        // A constant torque d on the pendulum cannot be cancelled by the arm at rest: the
        // equilibrium leans, g m2 l2 sin(theta1) = d, i.e. theta1 = pi - asin(d / (g m2 l2)),
        // with theta0 = 0 and u = 0. Regulating to it removes the offset in theta0.
        let p = furuta_simplified::Params::default();
        let lean = if self.use_estimate {
            -(d / (p.g * p.m2 * p.l2)).clamp(-1.0, 1.0).asin()
        } else {
            0.0
        };
        let e = SVector::<f64, 4>::from([x[0], x[1], x[2] - PI - lean, x[3]]);
        ControlOutput {
            u: vec![-(self.k * e)[(0, 0)]],
            status: "lqr".into(),
            ok: true,
            iterations: 0,
        }
    }
}

fn scenario(extra: &str, plant: &str) -> Scenario {
    let text = format!(
        r#"duration = 6.0
initial_state = [0.0, 0.0, 3.0, 0.0]
[controller]
ts = 0.05
hp = 10
hc = 10
q = [4.0, 0.9, 9.0, 1.0]
r = 0.01
du_reading = "weight"
terminal_cost = "lqr"
u_max = 0.35
[plant]
model = "{plant}"
dt = 0.001
{extra}
"#
    );
    Scenario::parse(&text, "scenarios/test.toml").unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn lqr_holds_the_full_plant_upright_and_the_log_has_every_sample() {
    let s = scenario("", "full");
    let mut lqr = Lqr::new(0.05);
    let mut calls = 0;
    let log = run(&s, &mut lqr, |k, n| {
        calls += 1;
        assert!(k <= n);
    })
    .unwrap();
    assert_eq!(log.rows.len(), 120);
    assert_eq!(calls, 120);
    assert!((log.rows[1].t - 0.05).abs() < 1e-12);
    let last = log.rows.last().unwrap();
    assert!((last.x[2] - PI).abs() < 1e-3, "{:?}", last.x);
    // No noise, no estimator: the controller saw the true state.
    assert_eq!(log.rows[10].x_hat, log.rows[10].x);
    let m = compute(&log, &furuta::closed_loop::metrics_context(&s));
    assert!(m.settling_time.unwrap() < 2.0, "{m:?}");
    assert_eq!(m.u_violations.count, 0);
}

#[test]
fn ekf_in_the_loop_finds_a_constant_disturbance_and_removes_the_offset() {
    let extra = "[disturbance]\nconstant = 0.002\n[estimator]\nenabled = true\n";
    let s = scenario(extra, "full");
    let log = run(&s, &mut Lqr::new(0.05), |_, _| {}).unwrap();
    let last = log.rows.last().unwrap();
    assert!(
        (last.d_hat[0] - 0.002).abs() < 1e-4,
        "tau2_hat = {}",
        last.d_hat[0]
    );
    assert!(log.rows.iter().all(|r| r.d[0] == 0.002));
    // With the estimate the arm returns to theta0 = 0 (the pendulum leans against the torque)...
    let p = furuta_simplified::Params::default();
    let lean = -(0.002 / (p.g * p.m2 * p.l2)).asin();
    assert!(last.x[0].abs() < 0.01, "{:?}", last.x);
    assert!((last.x[2] - PI - lean).abs() < 0.01, "{:?}", last.x);
    // ...while the same LQR without the estimator leaves an offset in theta0, like the seed's.
    let s_off = scenario("[disturbance]\nconstant = 0.002\n", "full");
    let mut blind = Lqr::new(0.05);
    blind.use_estimate = false;
    let off = run(&s_off, &mut blind, |_, _| {}).unwrap();
    let last_off = off.rows.last().unwrap();
    println!(
        "steady theta0: with EKF {:.2e}, without {:.2e}",
        last.x[0], last_off.x[0]
    );
    assert!(last_off.x[0].abs() > 0.1, "{:?}", last_off.x);
}

#[test]
fn noisy_runs_are_reproducible() {
    let extra = "[noise]\namplitude = 0.01\nseed = 5\n[estimator]\nenabled = true\n";
    let s = scenario(extra, "simplified");
    let a = run(&s, &mut Lqr::new(0.05), |_, _| {}).unwrap();
    let b = run(&s, &mut Lqr::new(0.05), |_, _| {}).unwrap();
    for (ra, rb) in a.rows.iter().zip(&b.rows) {
        assert_eq!(
            (&ra.x, &ra.y, &ra.u, &ra.x_hat),
            (&rb.x, &rb.y, &rb.u, &rb.x_hat)
        );
        assert_ne!(ra.y, ra.x);
    }
}

struct Broken;
impl Controller for Broken {
    fn step(&mut self, t: f64, _x: &[f64], _d: &[f64]) -> ControlOutput {
        ControlOutput {
            u: vec![if t < 0.2 { 0.01 } else { f64::NAN }],
            status: "broken".into(),
            ok: true,
            iterations: 1,
        }
    }
}

#[test]
fn a_non_finite_input_is_never_applied() {
    let s = scenario("", "simplified");
    let log = run(&s, &mut Broken, |_, _| {}).unwrap();
    let later = &log.rows[10];
    assert_eq!(later.u, [0.01], "the last finite input is held");
    assert!(!later.ok);
    assert_eq!(later.status, "broken_nonfinite_input_held");
    assert!(log.rows.iter().all(|r| r.x.iter().all(|v| v.is_finite())));
}

/// Records the order of the runner's calls; `after_step` spins for a known time.
struct Ordered {
    calls: Vec<&'static str>,
    spin: std::time::Duration,
    update_at: usize,
}
impl Controller for Ordered {
    fn step(&mut self, _t: f64, _x: &[f64], _d: &[f64]) -> ControlOutput {
        self.calls.push("step");
        ControlOutput {
            u: vec![0.0],
            status: "ordered".into(),
            ok: true,
            iterations: 1,
        }
    }
    fn after_step(&mut self) {
        self.calls.push("after_step");
        let t0 = std::time::Instant::now();
        while t0.elapsed() < self.spin {
            std::hint::spin_loop();
        }
    }
    fn model_update(&mut self) -> Option<Vec<f64>> {
        self.calls.push("model_update");
        let steps = self.calls.iter().filter(|c| **c == "step").count();
        // A model change once (the parameters' own values: the run stays the nominal one).
        (steps == self.update_at).then(|| furuta_simplified::Params::default().to_array().to_vec())
    }
}

#[test]
fn the_work_after_the_input_runs_after_each_step_and_is_timed_apart() {
    let s = scenario("", "simplified");
    let spin = std::time::Duration::from_micros(300);
    let mut c = Ordered {
        calls: Vec::new(),
        spin,
        update_at: 5,
    };
    let log = run(&s, &mut c, |_, _| {}).unwrap();
    // Per sample: the step, then the work after it, then the model hand-over (which the
    // estimator takes before its time update).
    assert_eq!(c.calls.len(), 3 * log.rows.len());
    for (k, w) in c.calls.chunks(3).enumerate() {
        assert_eq!(w, ["step", "after_step", "model_update"], "sample {k}");
    }
    for r in &log.rows {
        // The spin is in after_step_us (at least its length), not in solve_us's share.
        assert!(r.after_step_us >= 300.0, "{}", r.after_step_us);
    }
    let csv = log.to_csv();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "after_step_us").unwrap();
    let v: f64 = csv
        .lines()
        .nth(3)
        .unwrap()
        .split(',')
        .nth(col)
        .unwrap()
        .parse()
        .unwrap();
    assert!(v >= 300.0, "{v}");
    let m = compute(&log, &furuta::closed_loop::metrics_context(&s));
    assert!(m.after_step_us_max >= 300.0);
}

#[test]
fn status_words_are_lower_case_words_joined_by_single_underscores() {
    use runtime::controller::{FallbackReason, StepOutcome, StepReport};
    use runtime::{QpStatus, SqpStatus};
    let report = |outcome, sqp_status| StepReport::<1> {
        input: [0.0],
        outcome,
        sqp_status,
        sqp_iterations: 1,
        qp_iterations: 1,
        kkt_residual: 0.0,
        cost: 0.0,
        feedback_time: std::time::Duration::ZERO,
        prepare_time: std::time::Duration::ZERO,
        consecutive_fallbacks: 0,
    };
    let word = |outcome, sqp| furuta::scenario_nmpc::status_word(&report(outcome, sqp));
    let failed = SqpStatus::QpFailed(QpStatus::NumericalError);
    assert_eq!(
        word(
            StepOutcome::Fallback(FallbackReason::QpFailed(QpStatus::NumericalError)),
            failed
        ),
        "fallback_qpfailed_numericalerror"
    );
    assert_eq!(word(StepOutcome::Solved, failed), "qpfailed_numericalerror");
    assert_eq!(word(StepOutcome::Solved, SqpStatus::RtiStep), "rtistep");
    for why in [
        FallbackReason::NonFiniteMeasurement,
        FallbackReason::NonFiniteSolution,
        FallbackReason::QpFailed(QpStatus::Infeasible),
    ] {
        let w = word(StepOutcome::Fallback(why), SqpStatus::NonFinite);
        assert!(w.starts_with("fallback_"), "{w}");
        assert!(
            !w.ends_with('_') && !w.contains("__") && !w.contains(['(', ')', ',', ' ']),
            "{w}"
        );
    }
}
