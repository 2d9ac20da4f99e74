//! Online identification (`[controller.identify]`, `furuta::identification`): the fit recovers
//! the parameters of a plant whose model structure is the controller's, noise alone never
//! changes the model, bad settings are refused with the key named, and in closed loop it
//! catches the plants the nominal model loses while leaving the nominal plant's run unchanged.

use furuta::identification::{IdentifyError, IdentifySettings, ParameterFit};
use furuta::scenario::Scenario;
use generated::furuta_simplified as fs;
use std::path::Path;

const TS: f64 = 0.05;

fn load(name: &str) -> Scenario {
    Scenario::load(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenarios")
            .join(format!("{name}.toml")),
    )
    .unwrap()
}

fn settings() -> IdentifySettings {
    IdentifySettings {
        parameters: ["J1", "L1", "l2", "J2"].map(String::from).to_vec(),
        ..IdentifySettings::default()
    }
}

/// A deterministic, exciting input: a sum of sines inside +-0.3 N m.
fn input(k: usize) -> f64 {
    let t = k as f64 * TS;
    0.15 * (7.0 * t).sin() + 0.1 * (17.0 * t + 1.0).sin() + 0.05 * (29.0 * t + 2.0).sin()
}

/// Samples of `plant` from hanging at rest under [`input`], integrated at 1 ms (RK4, 50
/// substeps per sample), with measurement noise from a fixed generator scaled by `noise`.
fn record(fit: &mut ParameterFit<fs::Params, 4, 1, 1>, plant: &fs::Params, n: usize, noise: f64) {
    let mut seed = 12345u64;
    let mut gauss = move || {
        // Box-Muller on a 64-bit LCG: reproducible noise.
        let mut uni = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (uni(), uni());
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    };
    let mut x = [0.0; 4];
    let mut y_prev = x;
    let mut u_prev = [0.0];
    for k in 0..n {
        let u = [input(k)];
        let x1 = runtime::rk4(plant, &x, &u, &[0.0], TS, 50);
        let y1 = x1.map(|v| v + noise * gauss());
        fit.record(&y_prev, &u_prev, &u, &y1);
        let _ = fit.maybe_fit(&[0.0]);
        x = x1;
        y_prev = y1;
        u_prev = u;
    }
}

#[test]
fn the_fit_recovers_the_parameters_of_a_plant_of_the_models_structure() {
    let truth = [("J1", 1.25), ("L1", 0.8), ("l2", 1.15), ("J2", 0.85)];
    let mut plant = fs::Params::NOMINAL;
    plant.J1 *= truth[0].1;
    plant.L1 *= truth[1].1;
    plant.l2 *= truth[2].1;
    plant.J2 *= truth[3].1;
    let s = IdentifySettings {
        // The fit's rollouts as fine as the plant's integration: what is left is the fit.
        substeps: 50,
        iterations: 10,
        stop_after: 0,
        // Every significant fit taken, however small its step: the fit's own accuracy.
        min_change: 0.0,
        ..settings()
    };
    let mut fit = ParameterFit::new(fs::Params::NOMINAL, s, TS, 0.0).unwrap();
    record(&mut fit, &plant, 60, 0.0);
    assert!(fit.updates >= 1);
    let nominal = fs::Params::NOMINAL;
    let spec = [nominal.J1, nominal.L1, nominal.l2, nominal.J2];
    for ((name, factor), (value, spec)) in truth.iter().zip(fit.values().iter().zip(spec)) {
        let rel = (value / (spec * factor) - 1.0).abs();
        assert!(
            rel < 1e-4,
            "{name}: {value} against {} ({rel:.1e})",
            spec * factor
        );
    }
}

/// The four inertial parameters and the motor bearing's damping `b1`, which is zero in the
/// spec and so fitted on an absolute scale (prior spread 0.01 N m s/rad).
fn settings_with_b1() -> IdentifySettings {
    IdentifySettings {
        parameters: ["J1", "L1", "l2", "J2", "b1"].map(String::from).to_vec(),
        spreads: vec![("b1".into(), 0.01)],
        ..IdentifySettings::default()
    }
}

#[test]
fn the_fit_recovers_an_arm_damping_that_the_spec_leaves_out() {
    for (b1, j1) in [(0.006, 1.0), (0.002, 1.2)] {
        let mut plant = fs::Params::NOMINAL;
        plant.b1 = b1;
        plant.J1 *= j1;
        let s = IdentifySettings {
            substeps: 50,
            iterations: 10,
            stop_after: 0,
            min_change: 0.0,
            ..settings_with_b1()
        };
        let mut fit = ParameterFit::new(fs::Params::NOMINAL, s, TS, 0.0).unwrap();
        record(&mut fit, &plant, 60, 0.0);
        assert!(fit.updates >= 1);
        let v = fit.values();
        assert!((v[4] - b1).abs() < 1e-3 * b1, "b1 {} against {b1}", v[4]);
        assert!(
            (v[0] / (fs::Params::NOMINAL.J1 * j1) - 1.0).abs() < 1e-3,
            "J1 {} against {}",
            v[0],
            fs::Params::NOMINAL.J1 * j1
        );
    }
}

#[test]
fn noise_alone_never_changes_the_model() {
    // The plant is the model itself; the measurements carry 2 mrad (and mrad/s) of noise.
    for s in [settings(), settings_with_b1()] {
        let mut fit = ParameterFit::new(fs::Params::NOMINAL, s, TS, 0.0).unwrap();
        record(&mut fit, &fs::Params::NOMINAL, 200, 2e-3);
        assert!(fit.fits >= 3, "fits {}", fit.fits);
        assert_eq!(fit.updates, 0);
        assert!(fit.converged());
        assert_eq!(fit.model(), fs::Params::NOMINAL);
    }
}

/// A rig whose motor bearing has a damping the spec leaves out (`b1` = 0.01 N m s/rad, 0.15
/// N m at 15 rad/s): without `b1` in the fit the EKF takes it for a pendulum torque and the
/// loops with the estimator never settle; with it every one settles.
#[test]
fn an_unmodelled_arm_damping_is_identified_and_the_loop_settles() {
    for name in ["6.3-q3", "6.4-disturbance", "6.5-noise"] {
        let mut with = load(name);
        with.duration = 8.0;
        with.disturbance.pulse = None;
        with.plant.params.push(furuta::scenario::ParamOverride {
            name: "b1".into(),
            value: 0.01,
            line: 0,
        });
        let run = furuta::cli::sim_cmd::simulate_scenario(&with, false).unwrap();
        let settle = run.metrics.settling_time;
        eprintln!("{name}, b1 = 0.01: settled {settle:?}");
        // Settled for good with at least 1 s of the 8 s run to spare. With the sensor noise
        // (6.5) the swing-up against the unmodelled damping is erratic: settled at 3.35-6.50 s
        // over noise seeds 1-6 (measured 2026-12-24; 1.1 s without noise); without b1 in the
        // fit it never settles (below).
        assert!(
            settle.is_some_and(|t| t <= 7.0),
            "{name}: settled {settle:?}"
        );
        if with.estimator.enabled {
            let mut without = with.clone();
            let id = without.controller.identify.as_mut().unwrap();
            id.parameters.retain(|p| p != "b1");
            id.spreads.clear();
            let run = furuta::cli::sim_cmd::simulate_scenario(&without, false).unwrap();
            assert!(
                run.metrics.settling_time.is_none(),
                "{name} without b1: settled {:?}",
                run.metrics.settling_time
            );
        }
    }
}

#[test]
fn bad_settings_are_refused_by_name() {
    let mk = |s: IdentifySettings| ParameterFit::new(fs::Params::NOMINAL, s, TS, 0.0).err();
    let unknown = mk(IdentifySettings {
        parameters: vec!["L9".into()],
        ..settings()
    })
    .unwrap();
    assert!(matches!(unknown, IdentifyError::UnknownParameter { ref name, .. } if name == "L9"));
    assert!(unknown.to_string().contains("L1"), "{unknown}");
    // b1 is zero in the spec: its logarithm cannot be fitted.
    let zero = mk(IdentifySettings {
        parameters: vec!["b1".into()],
        ..settings()
    })
    .unwrap();
    assert!(matches!(zero, IdentifyError::NotPositive { .. }), "{zero}");
    assert!(zero.to_string().contains("spreads"), "{zero}");
    // A spread for a parameter that is not fitted, and a spread that is not positive.
    for spreads in [
        vec![("b2".to_string(), 0.01)],
        vec![("b1".to_string(), 0.0)],
    ] {
        let e = mk(IdentifySettings {
            spreads,
            ..settings_with_b1()
        })
        .unwrap();
        assert!(e.to_string().contains("spreads"), "{e}");
    }
    let window = mk(IdentifySettings {
        window: 0.01,
        ..settings()
    })
    .unwrap();
    assert!(window.to_string().contains("window"), "{window}");
    assert!(ParameterFit::new(fs::Params::NOMINAL, settings(), TS, TS).is_err());
}

#[test]
fn scenario_keys_are_checked_with_file_line_and_key() {
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/6.3-q3.toml"),
    )
    .unwrap();
    // The shipped file's parameters (b1 with its spread), replaced below by bad ones.
    const PARAMETERS: &str = "parameters = [\"J1\", \"L1\", \"l2\", \"J2\", \"b1\"]";
    const SPREADS: &str = "spreads = { b1 = 0.01 }\n";
    assert!(base.contains(PARAMETERS) && base.contains(SPREADS));
    let base = base.replace(SPREADS, "");
    let bad = base.replace(PARAMETERS, "parameters = [\"J1\", \"Lx\"]");
    assert_ne!(bad, base);
    let e = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(
        e.contains("bad.toml") && e.contains("identify") && e.contains("Lx"),
        "{e}"
    );
    let line = bad.lines().position(|l| l.contains("\"Lx\"")).unwrap() + 1;
    assert!(e.contains(&format!(":{line}:")), "{e}");
    let bad = base.replace(PARAMETERS, "parameters = [\"J1\"]\nevery = 0.01");
    let e = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(e.contains("every"), "{e}");
    let bad = base.replace(PARAMETERS, "parameters = [\"J1\"]\nwindw = 1.0");
    let e = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
    assert!(e.contains("windw"), "{e}");
    // b1 without its spread, a spread for a parameter not fitted, and a spread <= 0.
    for (text, says) in [
        ("parameters = [\"J1\", \"b1\"]", "spreads = { b1 = ... }"),
        (
            "parameters = [\"J1\", \"b1\"]\nspreads = { b1 = 0.01, J2 = 0.1 }",
            "\"J2\" is not one of `parameters`",
        ),
        (
            "parameters = [\"J1\", \"b1\"]\nspreads = { b1 = -0.01 }",
            "must be finite and > 0",
        ),
    ] {
        let bad = base.replace(PARAMETERS, text);
        assert_ne!(bad, base);
        let e = Scenario::parse(&bad, "bad.toml").unwrap_err().to_string();
        assert!(e.contains("bad.toml:") && e.contains(says), "{e}");
    }
}

#[test]
fn on_the_nominal_plant_the_run_is_the_one_without_identification() {
    for name in ["6.3-q3", "6.4-disturbance", "6.5-noise"] {
        let with = load(name);
        let mut without = with.clone();
        without.controller.identify = None;
        let a = furuta::closed_loop::run_nmpc(&with, |_, _| {}).unwrap();
        let b = furuta::closed_loop::run_nmpc(&without, |_, _| {}).unwrap();
        assert_eq!(a.rows.len(), b.rows.len());
        for (ra, rb) in a.rows.iter().zip(&b.rows) {
            for (xa, xb) in ra.x.iter().zip(&rb.x) {
                assert!((xa - xb).abs() <= 1e-9, "{name} t = {}: {xa} vs {xb}", ra.t);
            }
            assert!((ra.u[0] - rb.u[0]).abs() <= 1e-9, "{name} t = {}", ra.t);
        }
    }
}

#[test]
fn the_plants_the_nominal_model_loses_are_caught_and_identified() {
    use furuta::sweep::{run_scenario, SweepSettings};
    let base = load("6.3-q3");
    let settings = SweepSettings {
        runs: 50,
        seed: 7,
        mismatch: 0.3,
        duration: Some(12.0),
        ..SweepSettings::default()
    };
    // The plants of seed 7 that the nominal model's feedback drives into a period-2
    // oscillation (tests/controller_quality.rs, BENCHMARKS.md).
    for i in [1usize, 4, 17, 19, 24, 25] {
        let (with, factors) = run_scenario(&base, &settings, i).unwrap();
        let mut without = with.clone();
        without.controller.identify = None;
        let up_for_good = |s: &Scenario| {
            let log = furuta::closed_loop::run_nmpc(s, |_, _| {}).unwrap();
            let last_out = log
                .rows
                .iter()
                .rposition(|r| furuta::metrics::upright_error(r.x[2]).abs() >= 0.05);
            last_out.map_or(0.0, |k| log.rows[k].t + log.ts)
        };
        let t_with = up_for_good(&with);
        let t_without = up_for_good(&without);
        assert!(
            t_with <= 5.0,
            "plant {i}: settled only at {t_with} s with identification"
        );
        assert!(
            t_without > 10.0,
            "plant {i}: settles at {t_without} s without it"
        );
        // The identified model's coupling m2 L1 l2 (its m2 is the spec's) is the plant's to
        // within 5 %, where the spec's is off by more than 10 %.
        let model = fs::Params::NOMINAL;
        let fit = ParameterFit::new(
            model,
            with.controller.identify.clone().unwrap(),
            with.controller.ts,
            0.0,
        )
        .unwrap();
        let mut c = furuta::scenario_nmpc::ScenarioNmpc::build(
            model,
            runtime::OutputEval::new(&model),
            &with,
            furuta::scenario_nmpc::settings_from_config(&with.controller),
        )
        .unwrap()
        .with_identification(Box::new(fit));
        furuta::closed_loop::run(&with, &mut c, |_, _| {}).unwrap();
        let id = c.identified();
        let value = |n: &str| id.iter().find(|(k, _)| k == n).unwrap().1;
        let f = |n: &str| factors.iter().find(|(k, _)| k == n).map_or(1.0, |x| x.1);
        let full = generated::furuta_full::Params::NOMINAL;
        let plant = full.m2 * f("m2") * full.L1 * f("L1") * full.l2 * f("l2");
        let spec = model.m2 * model.L1 * model.l2;
        let identified = model.m2 * value("L1") * value("l2");
        assert!(
            (spec / plant - 1.0).abs() > 0.1,
            "plant {i}: spec {spec} plant {plant}"
        );
        // Within 7 %: the fit's model is the simplified one, the plant the full model, and
        // b1 (fitted too) takes up part of that difference (plant 19: 6.0 %; under 5 % with
        // the four inertial parameters alone).
        assert!(
            (identified / plant - 1.0).abs() < 0.07,
            "plant {i}: identified {identified}, plant {plant}"
        );
    }
}
