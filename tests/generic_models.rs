//! The simulator is generic over the model (issue 9):
//!
//! - the seven Furuta scenarios give the summary they gave before the closed loop became
//!   generic: here a closed loop written from the controller API alone (the NMPC, the EKF and
//!   the disturbance path wired by hand, the equilibrium by its closed form
//!   `theta1 = pi - asin(d / (g m2 l2))`, the metrics computed here) against
//!   `furuta::closed_loop`, to 1e-9;
//! - the cart-pole scenario swings up within 5 s and holds, with its force and track bounds
//!   kept in the plant at its integration steps;
//! - a pair of models with different states is refused with a message naming both.

use std::f64::consts::PI;
use std::path::Path;

use furuta::cli::sim_cmd::simulate_scenario;
use furuta::metrics::angle_error;
use furuta::plant::{Disturbance, Plant, PlantSettings, SensorNoise};
use furuta::scenario::Scenario;
use furuta::scenario_nmpc::{ocp_from_config, settings_from_config};
use generated::{furuta_full, furuta_simplified};
use runtime::estimator::{Ekf, EkfSettings};
use runtime::NmpcController;

fn load(name: &str) -> Scenario {
    Scenario::load(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenarios")
            .join(name),
    )
    .unwrap()
}

/// The first time from which |e| < band holds to the end of `e` (sampled at `ts`).
fn enters(e: &[f64], band: f64, ts: f64) -> Option<f64> {
    match e.iter().rposition(|v| v.abs() >= band) {
        None => Some(0.0),
        Some(i) if i + 1 < e.len() => Some((i + 1) as f64 * ts),
        Some(_) => None,
    }
}

/// What the comparison reads: swing-up and settling before the pulse, the pulse's peak,
/// max |u|, the input energy, the mean theta0 over the last 2 s.
#[derive(Debug)]
struct Summary {
    t_up: Option<f64>,
    settle: Option<f64>,
    peak: Option<f64>,
    max_u: f64,
    energy: f64,
    theta0_tail: f64,
}

fn summary(t: &[f64], theta0: &[f64], theta1: &[f64], u: &[f64], s: &Scenario) -> Summary {
    let ts = s.controller.ts;
    let e: Vec<f64> = theta1.iter().map(|v| angle_error(*v, PI)).collect();
    let end = match s.disturbance.pulse {
        Some(p) => t.partition_point(|ti| *ti < p.start),
        None => e.len(),
    };
    let tail: Vec<f64> = t
        .iter()
        .zip(theta0)
        .filter(|(ti, _)| **ti >= t[t.len() - 1] - 2.0 + 1e-9)
        .map(|(_, v)| *v)
        .collect();
    Summary {
        t_up: enters(&e[..end], 0.1, ts),
        settle: enters(&e[..end], 0.05, ts),
        peak: s
            .disturbance
            .pulse
            .map(|_| e[end..].iter().fold(0.0f64, |m, v| m.max(v.abs()))),
        max_u: u.iter().fold(0.0f64, |m, v| m.max(v.abs())),
        energy: u.iter().map(|v| v * v * ts).sum(),
        theta0_tail: tail.iter().sum::<f64>() / tail.len() as f64,
    }
}

/// The closed loop of a Furuta scenario (no dead time) from the controller API: the full-model
/// plant, the EKF on the simplified model with the disturbance path of
/// `furuta::scenario_nmpc::DisturbancePath` (gate 1.5 rad, 1 s running median, 0.25 s
/// low-pass, into the prediction and the target), the NMPC.
/// The largest disturbance-to-gravity torque ratio whose equilibrium the target moves to
/// (`sin(pi / 3)`).
const RATIO: f64 = 0.866_025_403_784_438_6;

fn by_hand(s: &Scenario) -> Summary {
    let ts = s.controller.ts;
    let x0: [f64; 4] = s.initial_state.clone().try_into().unwrap();
    let mut plant = Plant::new(
        furuta_full::Params::NOMINAL,
        x0,
        PlantSettings { dt: s.plant.dt },
    )
    .unwrap();
    if let Some(p) = s.disturbance.pulse {
        plant = plant.with_disturbance(Disturbance::pulse(p.start, p.duration, [p.magnitude]));
    }
    if let Some(n) = &s.noise {
        plant = plant.with_noise(SensorNoise::uniform([n.amplitude[0]; 4], n.seed));
    }
    let mut nmpc = NmpcController::new(
        furuta_simplified::Nominal,
        ocp_from_config::<4, 1>(&s.controller),
        settings_from_config(&s.controller),
    )
    .unwrap();
    let reference: [f64; 4] = s.controller.reference.clone().try_into().unwrap();
    let amplitude = s.noise.as_ref().map_or(0.0, |n| n.amplitude[0]);
    // The first measurement; the EKF starts there with no disturbance.
    let mut y = plant.measure();
    let mut ekf = s.estimator.enabled.then(|| {
        Ekf::<_, 4, 1, 1, 5>::new(
            furuta_simplified::Nominal,
            y,
            [0.0],
            EkfSettings::furuta(ts, amplitude),
        )
        .unwrap()
    });
    let p = furuta_simplified::Params::NOMINAL;
    let (mut recent, mut filtered, mut last_applied): (Vec<f64>, f64, f64) = (Vec::new(), 0.0, 0.0);
    let window = (1.0 / ts).round() as usize;
    let mut apply = |nmpc: &mut NmpcController<_, 4, 1, 1>, d: f64| {
        if d == last_applied {
            return;
        }
        last_applied = d;
        nmpc.solver_mut().set_disturbance(&[d]);
        let mut r = reference;
        r[2] = reference[2] - (d / (p.g * p.m2 * p.l2)).clamp(-RATIO, RATIO).asin();
        nmpc.solver_mut().set_reference(&[r]).unwrap();
    };
    let _ = nmpc.warm_up(&y);
    let (mut t, mut theta0, mut theta1, mut u) = (vec![], vec![], vec![], vec![]);
    for k in 0..s.samples() {
        if k > 0 {
            y = plant.measure();
        }
        let (x, d) = match &mut ekf {
            Some(e) => {
                let est = e.update(&y).unwrap();
                (est.x, est.d[0])
            }
            None => (y, 0.0),
        };
        if ekf.is_some() {
            let err = (x[2] - reference[2]).rem_euclid(2.0 * PI);
            let d = if err.min(2.0 * PI - err) > 1.5 {
                0.0
            } else {
                d
            };
            recent.insert(0, d);
            recent.truncate(window);
            let mut sorted = recent.clone();
            sorted.sort_by(f64::total_cmp);
            let m = sorted.len();
            let median = if m % 2 == 1 {
                sorted[m / 2]
            } else {
                0.5 * (sorted[m / 2 - 1] + sorted[m / 2])
            };
            filtered += (ts / 0.25).min(1.0) * (median - filtered);
            apply(&mut nmpc, filtered);
        }
        let report = nmpc.step(&x);
        let x_now = plant.state();
        t.push(k as f64 * ts);
        theta0.push(x_now[0]);
        theta1.push(x_now[2]);
        u.push(report.input[0]);
        if let Some(e) = &mut ekf {
            e.predict(&report.input).unwrap();
        }
        plant.advance(&report.input, ts).unwrap();
    }
    summary(&t, &theta0, &theta1, &u, s)
}

#[test]
fn the_furuta_scenarios_give_the_summaries_of_a_loop_written_by_hand() {
    for name in [
        "6.1-no-input-bounds.toml",
        "6.2-input-bounds.toml",
        "6.3-q2.toml",
        "6.3-q3.toml",
        "6.4-disturbance.toml",
        "6.5-noise.toml",
        "6.6-output-bounds.toml",
    ] {
        let s = load(name);
        let want = by_hand(&s);
        let run = simulate_scenario(&s, false).unwrap();
        let rows = &run.log.rows;
        let col = |f: &dyn Fn(&furuta::log::LogRow) -> f64| rows.iter().map(f).collect::<Vec<_>>();
        let got = summary(
            &col(&|r| r.t),
            &col(&|r| r.x[0]),
            &col(&|r| r.x[2]),
            &col(&|r| r.u[0]),
            &s,
        );
        eprintln!("{name}: by hand {want:?}\n{name}: simulator {got:?}");
        assert_eq!((got.t_up, got.settle), (want.t_up, want.settle), "{name}");
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9;
        assert!(
            got.peak.zip(want.peak).is_none_or(|(a, b)| close(a, b)),
            "{name}: pulse peak {got:?} vs {want:?}"
        );
        assert_eq!(got.peak.is_some(), want.peak.is_some());
        assert!(close(got.max_u, want.max_u), "{name}: max |u|");
        assert!(close(got.energy, want.energy), "{name}: input energy");
        assert!(close(got.theta0_tail, want.theta0_tail), "{name}: theta0");
        // The simulator's own metrics agree with the ones computed here.
        assert_eq!(run.metrics.swing_up_time, want.t_up, "{name}");
        assert!(close(run.metrics.input_energy, want.energy), "{name}");
    }
}

#[test]
fn the_cart_pole_swings_up_within_5_s_and_keeps_its_force_and_track_bounds() {
    let s = load("cartpole-swingup.toml");
    assert_eq!(
        (s.controller.model.as_str(), s.plant.model.as_str()),
        ("cartpole", "cartpole")
    );
    let info = s.model_info();
    assert_eq!(info.state_names, ["s", "s_dot", "phi", "phi_dot"]);
    assert_eq!(info.angles, [false, false, true, false]);
    assert_eq!(s.pendulum, 2, "phi");
    let run = simulate_scenario(&s, false).unwrap();
    let rows = &run.log.rows;
    // From the logged states, not the metrics module: |phi - pi| < 0.05 from some t <= 5 s on.
    let e: Vec<f64> = rows.iter().map(|r| angle_error(r.x[2], PI)).collect();
    let up = enters(&e, 0.05, s.controller.ts).expect("never settles upright");
    assert!(up <= 5.0, "settled upright only at {up} s");
    assert!(rows.iter().all(|r| r.ok), "a step fell back");
    let f_max = s.controller.u_max.unwrap();
    assert!(rows.iter().all(|r| r.u[0].abs() <= f_max + 1e-9));
    // The rail, at the plant's 1 ms steps (each row's peak over its interval).
    let track = s.state_bound("s").unwrap();
    assert_eq!((track.max, track.limit), (0.45, 0.5));
    let worst = rows.iter().fold(0.0f64, |m, r| m.max(r.peak_abs[0]));
    assert!(worst <= track.limit, "the cart reached |s| = {worst} m");
    // The cart comes back to the middle of the rail.
    let last = rows.last().unwrap();
    assert!(last.x[0].abs() < 0.05, "{:?}", last.x);
    // CSV columns and summary use the cart-pole's names.
    let header = run.log.layout.csv_header();
    assert!(
        header.starts_with("t,s,s_dot,phi,phi_dot,u,torque,y_s,"),
        "{header}"
    );
    assert!(header.ends_with("peak_abs_s,peak_abs_phi_dot"), "{header}");
    assert_eq!(run.metrics.state_violations.count, 0);
}

#[test]
fn a_plant_with_other_states_than_the_controllers_is_refused() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/6.3-q3.toml"),
    )
    .unwrap()
    .replace("model = \"full\"", "model = \"cartpole\"");
    let e = Scenario::parse(&text, "scenarios/mixed.toml").unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("plant.model"), "{msg}");
    assert!(
        msg.contains("\"cartpole\"") && msg.contains("\"furuta_simplified\""),
        "{msg}"
    );
    // A controller model that does not exist, named at its line.
    let text = text.replace("[controller]\n", "[controller]\nmodel = \"pendubot\"\n");
    let msg = Scenario::parse(&text, "scenarios/mixed.toml")
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("controller.model") && msg.contains("pendubot"),
        "{msg}"
    );
}

#[test]
fn the_disturbance_equilibrium_by_newton_is_the_furuta_closed_form_and_the_cart_poles() {
    use furuta::scenario_nmpc::{equilibrium_angle, MAX_TARGET_SHIFT};
    let p = furuta_simplified::Params::NOMINAL;
    let r = [0.0, 0.0, PI, 0.0];
    for d in [-0.02, -0.005, -1e-4, 0.0, 1e-4, 0.003, 0.02] {
        let newton = equilibrium_angle(&furuta_simplified::Nominal, &r, 2, 3, &[0.0], &[d]);
        // g m2 l2 sin(theta1) = d near upright: theta1 = pi - asin(d / (g m2 l2)), the ratio
        // kept within +-sqrt(3)/2 (the shift within asin(sqrt(3)/2) = pi/3).
        let closed = PI - (d / (p.g * p.m2 * p.l2)).clamp(-RATIO, RATIO).asin();
        assert!(
            (newton - closed).abs() < 1e-12,
            "d = {d}: {newton} vs {closed}"
        );
    }
    // Beyond sqrt(3)/2 of the largest gravity torque the shift stops there.
    let big = 0.9 * p.g * p.m2 * p.l2;
    let newton = equilibrium_angle(&furuta_simplified::Nominal, &r, 2, 3, &[0.0], &[big]);
    assert!((newton - (PI - MAX_TARGET_SHIFT)).abs() < 1e-12, "{newton}");
    // The cart-pole: mp g l sin(phi) = d (the pole's torque balances gravity at rest).
    let c = generated::cartpole::Params::NOMINAL;
    let d = 0.01;
    let newton = equilibrium_angle(&generated::cartpole::Nominal, &r, 2, 3, &[0.0], &[d]);
    let closed = PI - (d / (c.mp * c.g * c.l)).asin();
    assert!((newton - closed).abs() < 1e-12, "{newton} vs {closed}");
}
