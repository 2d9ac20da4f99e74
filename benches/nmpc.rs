//! NMPC benchmarks: one RK4 interval with sensitivities (`[A, B, Bd]`, and `A`, `B` only as
//! the SQP's linearisation), the linearisation (RTI preparation),
//! the QP alone, the RTI feedback alone, a whole RTI step, SQP to convergence, for 1 and 4 RK4
//! substeps, the QP and the RTI step with a soft state bound, and the RTI step against the
//! horizon (Hp = 10..80, Hc = 2 and Hc = Hp; with Hc = Hp also each QP path forced: the
//! Riccati method and the condensed active set).
//!
//! Data: the states of a default-controller swing-up from hanging at rest (the first 2 s, 40
//! samples), replayed in turn, so every figure is "during a swing-up", like the acados ones.
//!
//! `cargo bench --bench nmpc -- --warm-up-time 1 --measurement-time 3`
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use generated::furuta_simplified::Nominal;
use runtime::{
    rk4, rk4_with_sensitivities, rk4_with_state_input_sensitivities, ControllerSettings,
    NmpcController, OcpDefinition, QpForm, QpSettings, SolveMode, SqpSettings, SqpSolver,
};
use std::hint::black_box;
use std::time::{Duration, Instant};

const TS: f64 = 0.05;

/// The states and inputs of a default-controller swing-up from rest (plant: the generated
/// simplified model, 50 RK4 substeps per sample).
fn swing_up_states() -> Vec<([f64; 4], f64)> {
    swing_up_states_of(OcpDefinition::furuta_default())
}

/// The states and inputs of a swing-up from rest by the controller of `def` (the first 2 s).
fn swing_up_states_of(def: OcpDefinition<4, 1>) -> Vec<([f64; 4], f64)> {
    let mut c = NmpcController::new(Nominal, def, ControllerSettings::furuta()).unwrap();
    let mut x = [0.0; 4];
    let mut out = Vec::new();
    for _ in 0..40 {
        let r = c.step(&x);
        out.push((x, r.input[0]));
        x = rk4(&Nominal, &x, &r.input, &[0.0], TS, 50);
    }
    out
}

fn ocp(substeps: usize, hp: usize, hc: usize) -> OcpDefinition<4, 1> {
    OcpDefinition {
        substeps,
        prediction_horizon: hp,
        control_horizon: hc.into(),
        ..OcpDefinition::furuta_default()
    }
}

/// A solver warm-started along the recorded trajectory: before each timed call, it gets the
/// next recorded state and last input, and a shift of its own previous plan.
struct Replay {
    solver: SqpSolver<Nominal, 4, 1, 1>,
    states: Vec<([f64; 4], f64)>,
    k: usize,
}

impl Replay {
    fn new(def: OcpDefinition<4, 1>, form: QpForm, states: &[([f64; 4], f64)]) -> Self {
        let qp = QpSettings {
            form,
            ..QpSettings::default()
        };
        Self::with_qp(def, qp, states)
    }

    fn with_qp(def: OcpDefinition<4, 1>, qp: QpSettings, states: &[([f64; 4], f64)]) -> Self {
        let settings = SqpSettings {
            qp,
            ..SqpSettings::default()
        };
        let outputs = runtime::OutputEval::new(&Nominal);
        let mut solver = SqpSolver::with_outputs(Nominal, def, settings, outputs).unwrap();
        first_plan(&mut solver, &states[0].0);
        Replay {
            solver,
            states: states.to_vec(),
            k: 0,
        }
    }

    /// Advance to the next recorded sample (untimed bookkeeping).
    fn next(&mut self) -> [f64; 4] {
        self.k = (self.k + 1) % self.states.len();
        if self.k == 0 {
            self.solver.set_previous_input(&[0.0]);
            first_plan(&mut self.solver, &self.states[0].0);
            self.k = 1;
        }
        let (_, u_prev) = self.states[self.k - 1];
        self.solver.set_previous_input(&[u_prev]);
        self.solver.shift();
        self.states[self.k].0
    }
}

/// The controller's first plan from the hold-input rollout: SQP to convergence with full
/// Gauss-Newton steps (with the merit line search it stays near the falling rollout, away from
/// the recorded swing-up, and every replayed QP then corrects a different plan).
fn first_plan(solver: &mut SqpSolver<Nominal, 4, 1, 1>, x0: &[f64; 4]) {
    let saved = solver.settings;
    solver.settings.line_search = false;
    solver.settings.max_iterations = 200;
    solver.initialise(x0, &[0.0]);
    let _ = solver.solve(x0);
    solver.settings = saved;
}

fn timed<F: FnMut(&mut Replay, [f64; 4]) -> Duration>(
    replay: &mut Replay,
    iters: u64,
    mut f: F,
) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        let x = replay.next();
        total += f(replay, x);
    }
    total
}

fn bench_interval(c: &mut Criterion) {
    // The whole map (`[A, B, Bd]`) and the SQP's linearisation (`A` and `B` only).
    interval_group(c, "rk4_interval_with_sensitivities", |x, n| {
        rk4_with_sensitivities(&Nominal, x, black_box(&[0.2]), &[0.0], TS, n)
    });
    interval_group(c, "rk4_interval_x_u_sensitivities", |x, n| {
        rk4_with_state_input_sensitivities(&Nominal, x, black_box(&[0.2]), &[0.0], TS, n)
    });
}

/// One RK4 interval with sensitivities, for 1 and 4 substeps.
fn interval_group<R>(c: &mut Criterion, name: &str, f: impl Fn(&[f64; 4], usize) -> R) {
    let mut g = c.benchmark_group(name);
    let x = [0.3, 2.0, 1.2, 8.0];
    for substeps in [1usize, 4] {
        g.bench_with_input(BenchmarkId::from_parameter(substeps), &substeps, |b, &n| {
            b.iter(|| f(black_box(&x), n))
        });
    }
    g.finish();
}

/// One timed call of each workload, given the next replayed state (untimed work around it).
fn linearisation(r: &mut Replay, _: [f64; 4]) -> Duration {
    let t = Instant::now();
    r.solver.prepare();
    t.elapsed()
}

fn qp_alone(r: &mut Replay, x: [f64; 4]) -> Duration {
    r.solver.prepare();
    let t = Instant::now();
    black_box(r.solver.solve_qp(&x));
    let e = t.elapsed();
    let _ = r.solver.feedback(&x);
    e
}

fn rti_feedback(r: &mut Replay, x: [f64; 4]) -> Duration {
    r.solver.prepare();
    let t = Instant::now();
    black_box(r.solver.feedback(&x));
    t.elapsed()
}

fn rti_step(r: &mut Replay, x: [f64; 4]) -> Duration {
    let t = Instant::now();
    r.solver.prepare();
    black_box(r.solver.feedback(&x));
    t.elapsed()
}

fn sqp_converged(r: &mut Replay, x: [f64; 4]) -> Duration {
    let t = Instant::now();
    black_box(r.solver.solve(&x));
    t.elapsed()
}

type Workload = fn(&mut Replay, [f64; 4]) -> Duration;

/// Benchmarks each workload on its own replay of `states` with the OCP `def`.
fn bench_workloads(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    def: &OcpDefinition<4, 1>,
    form: QpForm,
    states: &[([f64; 4], f64)],
    workloads: &[(&str, Workload)],
) {
    for &(name, f) in workloads {
        let mut r = Replay::new(def.clone(), form, states);
        g.bench_function(name, |b| b.iter_custom(|iters| timed(&mut r, iters, f)));
    }
}

fn bench_parts(c: &mut Criterion) {
    let states = swing_up_states();
    for (substeps, form) in [
        (1usize, QpForm::Sparse),
        (1, QpForm::Condensed),
        (4, QpForm::Sparse),
        (4, QpForm::Condensed),
    ] {
        let mut g = c.benchmark_group(format!("hp10_hc10_substeps{substeps}_{form:?}"));
        let workloads: [(&str, Workload); 5] = [
            ("linearisation", linearisation),
            ("qp_alone", qp_alone),
            ("rti_feedback", rti_feedback),
            ("rti_step", rti_step),
            ("sqp_converged", sqp_converged),
        ];
        bench_workloads(&mut g, &ocp(substeps, 10, 10), form, &states, &workloads);
        g.finish();
    }
}

/// The default OCP with the soft bound |theta1_dot| <= 10 rad/s (slacks with the exact L1
/// penalty of `OcpDefinition::theta1_rate_bound_soft`, bound tightened so that it is active
/// during the swing-up), 1 substep: the QP alone and the RTI step, beside the plain rows.
fn bench_soft(c: &mut Criterion) {
    let states = swing_up_states();
    let mut g = c.benchmark_group("hp10_hc10_substeps1_soft10");
    let mut def = ocp(1, 10, 10);
    def.state_bounds = vec![runtime::StateBound {
        lower: -10.0,
        upper: 10.0,
        ..OcpDefinition::theta1_rate_bound_soft()
    }];
    let workloads: [(&str, Workload); 2] = [("qp_alone", qp_alone), ("rti_step", rti_step)];
    bench_workloads(&mut g, &def, QpForm::Condensed, &states, &workloads);
    g.finish();
}

/// Each horizon replays the swing-up of its own Hc = Hp controller (at Hp = 10 the default's):
/// a plan 4 s long warm-started along another controller's trajectory (the Hp = 10 one, as
/// until 18 December) is not what that controller meets in closed loop, and from sample 24 of
/// it the RTI iterate's defects grew to ~1e5 and every QP failed.
fn bench_horizon(c: &mut Criterion) {
    let mut g = c.benchmark_group("rti_step_vs_horizon");
    for hp in [10usize, 20, 40, 80] {
        let states = swing_up_states_of(ocp(1, hp, hp));
        // `..._condensed`: the default settings (the condensed active set below
        // `QpSettings::RICCATI_MIN_HORIZON`, the Riccati path from it); `hc=hp_riccati` and
        // `hc=hp_condensed_only` force one path at every horizon.
        for (label, hc, form, min_hp) in [
            (
                "hc2_sparse",
                2usize,
                QpForm::Sparse,
                QpSettings::RICCATI_MIN_HORIZON,
            ),
            (
                "hc2_condensed",
                2,
                QpForm::Condensed,
                QpSettings::RICCATI_MIN_HORIZON,
            ),
            (
                "hc=hp_sparse",
                hp,
                QpForm::Sparse,
                QpSettings::RICCATI_MIN_HORIZON,
            ),
            (
                "hc=hp_condensed",
                hp,
                QpForm::Condensed,
                QpSettings::RICCATI_MIN_HORIZON,
            ),
            ("hc=hp_riccati", hp, QpForm::Condensed, 0),
            ("hc=hp_condensed_only", hp, QpForm::Condensed, usize::MAX),
        ] {
            let qp = QpSettings {
                form,
                riccati_min_horizon: min_hp,
                ..QpSettings::default()
            };
            let mut r = Replay::with_qp(ocp(1, hp, hc), qp, &states);
            // Untimed: how many of the replay's RTI steps fail (said beside the figure).
            let failed = (1..states.len())
                .filter(|_| {
                    let x = r.next();
                    r.solver.prepare();
                    !r.solver.feedback(&x).status.is_usable()
                })
                .count();
            if failed > 0 {
                eprintln!(
                    "rti_step_vs_horizon/{label}/{hp}: {failed} of {} replayed RTI steps failed",
                    states.len() - 1
                );
            }
            g.bench_function(BenchmarkId::new(label, hp), |b| {
                b.iter_custom(|iters| timed(&mut r, iters, rti_step))
            });
        }
    }
    g.finish();
}

/// The RTI step of the seed's Hc = 2 with pre-stabilised predictions (the upright LQR in the
/// prediction within its region, the two offsets free; `scenarios/variants/6.4-hc2-feedback.toml`
/// without its energy term), and with the energy pump outside the region (the seven
/// `scenarios/6.x-*-hc2.toml`), beside the default Hc = Hp = 10 and plain Hc = 2, 2 substeps,
/// along the default's swing-up.
fn bench_feedback(c: &mut Criterion) {
    let states = swing_up_states();
    let mut g = c.benchmark_group("hp10_substeps2_rti_step");
    let feedback = OcpDefinition {
        prediction_feedback: Some(runtime::PredictionFeedback {
            offsets: 2.into(),
            gain: runtime::FeedbackGain::Lqr,
            region: 50.0,
            output_costs_outside: true,
            pump: None,
        }),
        ..ocp(2, 10, 10)
    };
    // The seven `scenarios/6.x-*-hc2.toml`: the same with the energy pump outside the region.
    let name = |n: &str| {
        use generated::Outputs;
        Nominal::output_index(n).unwrap()
    };
    let p = generated::furuta_simplified::Params::default();
    let pump = OcpDefinition {
        prediction_feedback: feedback.prediction_feedback.clone().map(|pf| {
            runtime::PredictionFeedback {
                output_costs_outside: false,
                pump: Some(runtime::EnergyPump {
                    energy: name("pendulum_energy"),
                    phase: name("pump_phase"),
                    target: 2.0 * p.m2 * p.g * p.l2,
                    gain: 0.5,
                    limit: 0.2,
                    input: 0,
                }),
                ..pf
            }
        }),
        ..feedback.clone()
    };
    for (label, def) in [
        ("hc10_default", ocp(2, 10, 10)),
        ("hc2_plain", ocp(2, 10, 2)),
        ("hc2_feedback_lqr", feedback),
        ("hc2_pump", pump),
    ] {
        let mut r = Replay::new(def, QpForm::Condensed, &states);
        g.bench_function(label, |b| {
            b.iter_custom(|iters| timed(&mut r, iters, rti_step))
        });
    }
    g.finish();
}

/// The default controller in a 20 s closed loop from hanging at rest: median / p99 / worst
/// of the feedback (measurement to input) and of the whole step (feedback + preparation).
fn closed_loop_worst_step(_c: &mut Criterion) {
    for mode in [SolveMode::AdvancedStep, SolveMode::SqpToConvergence] {
        let settings = ControllerSettings {
            mode,
            ..ControllerSettings::furuta()
        };
        let mut c =
            NmpcController::new(Nominal, OcpDefinition::furuta_default(), settings).unwrap();
        let mut x = [0.0; 4];
        let (mut fb, mut total) = (Vec::new(), Vec::new());
        for _ in 0..400 {
            let r = c.step(&x);
            fb.push(r.feedback_time);
            total.push(r.feedback_time + r.prepare_time);
            x = rk4(&Nominal, &x, &r.input, &[0.0], TS, 50);
        }
        let stats = |v: &mut Vec<Duration>| {
            v.sort();
            (v[v.len() / 2], v[v.len() * 99 / 100], *v.last().unwrap())
        };
        // The first step (the first plan: SQP to convergence from each initial guess) is
        // reported apart; the closed loop of a scenario runs it as a warm-up before the loop.
        let first = (fb[0], total[0]);
        let (fb_rest, total_rest) = (&mut fb[1..].to_vec(), &mut total[1..].to_vec());
        let (f50, f99, fmax) = stats(fb_rest);
        let (t50, t99, tmax) = stats(total_rest);
        println!(
            "closed loop 20 s, {mode:?}: feedback median {f50:?} p99 {f99:?} max {fmax:?}; step (feedback + prepare) median {t50:?} p99 {t99:?} max {tmax:?}; first call {:?}; final |theta1 - pi| {:.1e}",
            first.1,
            (x[2] - core::f64::consts::PI).abs()
        );
    }
}

/// The whole controller step (`NmpcController::step`: branch handling, dead-time prediction,
/// RTI feedback, clamping, shift and preparation) along the recorded swing-up, with no dead
/// time and with 30 ms; and the first plan (`warm_up`) from hanging and from near upright.
fn bench_controller(c: &mut Criterion) {
    let states = swing_up_states();
    let mut g = c.benchmark_group("controller");
    for delay in [0.0, 0.03] {
        let settings = ControllerSettings {
            delay,
            ..ControllerSettings::furuta()
        };
        let mut ctl =
            NmpcController::new(Nominal, OcpDefinition::furuta_default(), settings).unwrap();
        let mut k = 0usize;
        g.bench_function(format!("step_delay_{}ms", (delay * 1e3).round()), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    if k == 0 {
                        ctl.reset();
                        ctl.warm_up(&states[0].0);
                    }
                    let x = states[k].0;
                    let t = Instant::now();
                    black_box(ctl.step(&x));
                    total += t.elapsed();
                    k = (k + 1) % states.len();
                }
                total
            })
        });
    }
    for (name, x0) in [
        ("warm_up_hanging", [0.0; 4]),
        (
            "warm_up_near_upright",
            [0.0, 0.0, core::f64::consts::PI + 0.3, 0.0],
        ),
    ] {
        let mut ctl = NmpcController::new(
            Nominal,
            OcpDefinition::furuta_default(),
            ControllerSettings::furuta(),
        )
        .unwrap();
        g.bench_function(name, |b| {
            b.iter(|| {
                ctl.reset();
                black_box(ctl.warm_up(&x0))
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    // No HTML plots: criterion's plotting backend needs system fonts a fresh machine lacks.
    config = Criterion::default().without_plots();
    targets = closed_loop_worst_step, bench_controller, bench_interval, bench_parts, bench_soft, bench_horizon, bench_feedback
}
criterion_main!(benches);
