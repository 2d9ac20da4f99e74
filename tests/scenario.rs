//! Scenario files: the shipped ones load with the values the seed's section 6 gives, and each
//! kind of mistake is refused with a message naming the file, the key and the line.

use furuta::scenario::{
    BoundKind, DuReading, IterationMode, Scenario, ScenarioError, ScenarioErrorKind, TerminalKind,
};
use runtime::ControlHorizon;

mod common;

const DIR: &str = "scenarios";

fn load(name: &str) -> Scenario {
    Scenario::load(format!("{DIR}/{name}.toml")).unwrap_or_else(|e| panic!("{e}"))
}

/// One row of the expected settings: name, Q, u_max, pulse?, noise?, theta1_dot_max.
type Expected = (&'static str, [f64; 4], Option<f64>, bool, bool, Option<f64>);

#[test]
fn shipped_scenarios_carry_the_seeds_settings_cumulatively() {
    let q1 = [0.1, 0.9, 7.0, 1.0];
    let q2 = [2.5, 0.9, 7.0, 1.0];
    let q3 = [4.0, 0.9, 9.0, 1.0];
    let table: [Expected; 7] = [
        ("6.1-no-input-bounds", q1, None, false, false, None),
        ("6.2-input-bounds", q1, Some(0.35), false, false, None),
        ("6.3-q2", q2, Some(0.35), false, false, None),
        ("6.3-q3", q3, Some(0.35), false, false, None),
        ("6.4-disturbance", q3, Some(0.35), true, false, None),
        ("6.5-noise", q3, Some(0.35), true, true, None),
        ("6.6-output-bounds", q3, Some(0.35), true, true, Some(14.5)),
    ];
    for (name, q, u_max, pulse, noise, th1d) in table {
        let s = load(name);
        assert_eq!(s.name, name);
        let c = &s.controller;
        assert_eq!(
            (c.ts, c.hp, &c.hc),
            (0.05, 10, &ControlHorizon::Moves(10)),
            "{name}"
        );
        assert_eq!(c.q, q, "{name}");
        assert_eq!(
            (c.r, c.du_reading, c.du_max),
            (0.01, DuReading::Weight, None)
        );
        assert_eq!(c.terminal_cost, TerminalKind::LqrPlusStage);
        assert_eq!((c.terminal_scale, c.delay, s.plant.delay), (None, 0.0, 0.0));
        assert_eq!(c.u_max, u_max, "{name}");
        assert_eq!(s.state_bound("theta1_dot").map(|b| b.max), th1d, "{name}");
        assert_eq!(c.state_bounds.len(), th1d.iter().count(), "{name}");
        if let Some(b) = s.state_bound("theta1_dot") {
            assert_eq!((b.index, &b.kind), (3, &BoundKind::Hard));
        }
        assert_eq!(c.reference, [0.0, 0.0, std::f64::consts::PI, 0.0]);
        assert_eq!((s.duration, &s.initial_state[..]), (20.0, &[0.0; 4][..]));
        assert_eq!(
            c.model, "furuta_simplified",
            "{name}: the default controller model"
        );
        assert_eq!((s.plant.model.as_str(), s.plant.dt), ("furuta_full", 1e-3));
        assert_eq!(s.pendulum, 2, "{name}: theta1");
        assert_eq!(s.samples(), 400);
        assert_eq!(s.disturbance.pulse.is_some(), pulse, "{name}");
        if let Some(p) = s.disturbance.pulse {
            assert_eq!((p.start, p.duration, p.magnitude), (10.0, 0.1, 0.01));
        }
        assert_eq!(s.estimator.enabled, pulse, "{name}: EKF on from 6.4");
        assert_eq!(s.noise.is_some(), noise, "{name}");
        if let Some(n) = &s.noise {
            assert_eq!(n.amplitude, [0.01; 4]);
        }
        let seed = s.with_seed_settings();
        assert_eq!(
            (seed.controller.hc, seed.controller.terminal_cost),
            (ControlHorizon::Moves(2), TerminalKind::None)
        );
    }
}

const GOOD: &str = r#"# a minimal scenario
duration = 5.0

[controller]
ts = 0.05
hp = 10
hc = 2
q = [0.1, 0.9, 7.0, 1.0]
r = 0.01
du_reading = "weight"
terminal_cost = "none"

[plant]
model = "simplified"
dt = 0.001
"#;

/// `GOOD` with `from` replaced by `to` (which must occur once).
fn with(from: &str, to: &str) -> String {
    assert_eq!(GOOD.matches(from).count(), 1, "{from}");
    GOOD.replace(from, to)
}

fn refuse(text: &str) -> ScenarioError {
    match Scenario::parse(text, "scenarios/bad.toml") {
        Ok(s) => panic!("accepted: {s:?}"),
        Err(e) => e,
    }
}

fn assert_names(e: &ScenarioError, kind: ScenarioErrorKind, key: &str, line: usize, says: &str) {
    let msg = e.to_string();
    println!("{msg}");
    assert_eq!(e.kind, kind, "{msg}");
    assert_eq!(e.key.as_deref(), Some(key), "{msg}");
    assert_eq!(e.line, Some(line), "{msg}");
    assert!(
        msg.starts_with(&format!("scenarios/bad.toml:{line}:")),
        "{msg}"
    );
    assert!(msg.contains(&format!("`{key}`")), "{msg}");
    assert!(msg.contains(says), "{msg}");
}

#[test]
fn good_minimal_file_is_accepted_with_defaults() {
    let s = Scenario::parse(GOOD, "scenarios/good.toml").unwrap();
    assert_eq!(s.name, "good");
    assert_eq!(s.initial_state, [0.0; 4]);
    assert_eq!(s.controller.model, "furuta_simplified");
    assert!(!s.estimator.enabled && s.noise.is_none() && s.disturbance.pulse.is_none());
    assert_eq!((s.controller.u_max, s.controller.du_max), (None, None));
}

#[test]
fn unknown_key_is_refused_with_file_key_and_line() {
    let e = refuse(&with("hc = 2\n", "hc = 2\nhcc = 3\n"));
    assert_names(
        &e,
        ScenarioErrorKind::UnknownKey,
        "controller.hcc",
        8,
        "unknown key",
    );
    assert!(e.to_string().contains("expected one of"), "{e}");
    // Also inside an inline table and at the top level.
    let e = refuse(&format!(
        "{GOOD}\n[disturbance]\npulse = {{ start = 1.0, duration = 0.1, magnitude = 0.1, size = 2 }}\n"
    ));
    assert_names(
        &e,
        ScenarioErrorKind::UnknownKey,
        "disturbance.pulse.size",
        18,
        "unknown key",
    );
    let e = refuse(&with(
        "duration = 5.0\n",
        "duration = 5.0\nduratoin = 4.0\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::UnknownKey,
        "duratoin",
        3,
        "unknown key",
    );
}

#[test]
fn wrong_type_is_refused_with_file_key_and_line() {
    let e = refuse(&with("hp = 10", "hp = \"ten\""));
    assert_names(
        &e,
        ScenarioErrorKind::WrongType,
        "controller.hp",
        6,
        "expected an integer, found string",
    );
    let e = refuse(&with("q = [0.1, 0.9, 7.0, 1.0]", "q = [0.1, 0.9, 7.0]"));
    assert_names(
        &e,
        ScenarioErrorKind::WrongType,
        "controller.q",
        8,
        "array of 4 numbers",
    );
    let e = refuse(&with("ts = 0.05", "ts = true"));
    assert_names(
        &e,
        ScenarioErrorKind::WrongType,
        "controller.ts",
        5,
        "expected a number",
    );
}

#[test]
fn a_horizon_below_one_gets_one_message_negative_or_zero() {
    // hp = -1 and hp = 0 are the same mistake: one message, at the value.
    for (key, from, line) in [("hp", "hp = 10", 6), ("hc", "hc = 2", 7)] {
        for bad in ["0", "-1"] {
            let e = refuse(&with(from, &format!("{key} = {bad}")));
            assert_names(
                &e,
                ScenarioErrorKind::Invalid,
                &format!("controller.{key}"),
                line,
                &format!("must be an integer >= 1, found {bad}"),
            );
        }
    }
}

#[test]
fn control_horizon_longer_than_prediction_horizon_is_refused() {
    let e = refuse(&with("hc = 2", "hc = 12"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.hc",
        7,
        "Hc = 12 exceeds the prediction horizon Hp = 10",
    );
}

#[test]
fn control_horizon_block_lengths_are_read_and_checked() {
    // A vector of block lengths (MATLAB's move blocking) is read as such and runs.
    let text = with("hc = 2", "hc = [5, 5]");
    let s = Scenario::parse(&text, "scenarios/blocks.toml").unwrap();
    assert_eq!(s.controller.hc, ControlHorizon::Blocks(vec![5, 5]));
    let ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    assert_eq!(ocp.moves(), 2);
    assert_eq!(
        (0..10).map(|i| ocp.block_of(i)).collect::<Vec<_>>(),
        [0, 0, 0, 0, 0, 1, 1, 1, 1, 1]
    );
    let c = furuta::scenario_nmpc::ScenarioNmpc::new(&s).unwrap();
    assert_eq!(c.controller().solver().moves().len(), 2);
    // The scalar form still means free moves.
    let s = Scenario::parse(GOOD, "scenarios/good.toml").unwrap();
    assert_eq!(s.controller.hc, ControlHorizon::Moves(2));

    // Lengths that do not sum to Hp, a zero length (named at its column), a non-integer, an
    // empty array, a wrong type.
    let e = refuse(&with("hc = 2", "hc = [5, 4]"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.hc",
        7,
        "the block lengths [5, 4] sum to 9, not to the prediction horizon Hp = 10",
    );
    assert_eq!(e.column, Some(6), "{e}");
    let e = refuse(&with("hc = 2", "hc = [5, 0, 5]"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.hc",
        7,
        "each block length must be an integer >= 1, found 0",
    );
    assert_eq!(e.column, Some(10), "{e}");
    let e = refuse(&with("hc = 2", "hc = [5, -5, 10]"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.hc",
        7,
        "found -5",
    );
    let e = refuse(&with("hc = 2", "hc = [5.0, 5]"));
    assert_names(
        &e,
        ScenarioErrorKind::WrongType,
        "controller.hc",
        7,
        "array of block lengths",
    );
    assert_eq!(e.column, Some(7), "{e}");
    let e = refuse(&with("hc = 2", "hc = []"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.hc",
        7,
        "at least one block",
    );
    let e = refuse(&with("hc = 2", "hc = \"two\""));
    assert_names(
        &e,
        ScenarioErrorKind::WrongType,
        "controller.hc",
        7,
        "expected an integer (free moves) or an array of block lengths, found string",
    );
}

#[test]
fn non_positive_sample_time_is_refused() {
    for bad in ["ts = 0.0", "ts = -0.05", "ts = nan"] {
        let e = refuse(&with("ts = 0.05", bad));
        assert_names(
            &e,
            ScenarioErrorKind::Invalid,
            "controller.ts",
            5,
            "sample time must be finite and > 0",
        );
    }
}

#[test]
fn negative_weight_is_refused() {
    let e = refuse(&with(
        "q = [0.1, 0.9, 7.0, 1.0]",
        "q = [0.1, -0.9, 7.0, 1.0]",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.q",
        8,
        "weights must be finite and >= 0",
    );
    // R weighs du in a QP that needs it positive definite: 0 is refused with the negatives,
    // where the file says it, not later by the controller.
    for bad in ["r = -0.01", "r = 0.0", "r = 0", "r = nan"] {
        let e = refuse(&with("r = 0.01", bad));
        assert_names(
            &e,
            ScenarioErrorKind::Invalid,
            "controller.r",
            9,
            "the weight R on du must be finite and > 0",
        );
        assert_eq!(e.column, Some(5), "{e}");
    }
}

#[test]
fn a_controller_that_cannot_be_built_names_the_keys_involved() {
    // A weight of 1e308 on theta0: the Riccati iteration of the LQR terminal cost overflows.
    // The refusal names the terminal cost where the file sets it, the keys it depends on with
    // their lines, and what to try.
    let text = with("q = [0.1, 0.9, 7.0, 1.0]", "q = [1e308, 0.9, 7.0, 1.0]").replace(
        "terminal_cost = \"none\"",
        "terminal_cost = \"lqr-plus-stage\"",
    );
    let s = Scenario::parse(&text, "scenarios/bad.toml").unwrap();
    let e = match furuta::scenario_nmpc::controller_for(&s, None) {
        Ok(_) => panic!("built a controller with q0 = 1e308"),
        Err(furuta::closed_loop::ClosedLoopError::Scenario(e)) => e,
        Err(e) => panic!("not a scenario refusal: {e}"),
    };
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.terminal_cost",
        11,
        "non-finite value in the Riccati iteration",
    );
    assert_eq!(e.column, Some(17), "{e}");
    let msg = e.to_string();
    for says in [
        "`controller.ts` (line 5)",
        "`controller.q` (line 8)",
        "`controller.r` (line 9)",
        "try `terminal_cost = \"none\"`",
    ] {
        assert!(msg.contains(says), "{says}: {msg}");
    }
    // The same file with no terminal cost builds.
    let none = Scenario::parse(
        &with("q = [0.1, 0.9, 7.0, 1.0]", "q = [1e308, 0.9, 7.0, 1.0]"),
        "scenarios/bad.toml",
    )
    .unwrap();
    assert!(furuta::scenario_nmpc::controller_for(&none, None).is_ok());
    // ts = 1e-5 puts every pole within 1e-4 of the unit circle: the fixed-point iteration
    // does not converge in its 200 000 iterations, but the cost-to-go exists (the pair is
    // stabilisable at any ts) and the doubling algorithm finds it.
    let fast = Scenario::parse(
        &with("ts = 0.05", "ts = 1e-5")
            .replace(
                "terminal_cost = \"none\"",
                "terminal_cost = \"lqr-plus-stage\"",
            )
            .replace("dt = 0.001", "dt = 1e-6")
            .replace("duration = 5.0", "duration = 0.5"),
        "scenarios/bad.toml",
    )
    .unwrap();
    assert!(furuta::scenario_nmpc::controller_for(&fast, None).is_ok());
}

#[test]
fn missing_key_and_bad_choice_are_refused() {
    let e = refuse(&with("dt = 0.001\n", ""));
    assert_eq!(e.kind, ScenarioErrorKind::Missing);
    assert_eq!(e.key.as_deref(), Some("plant.dt"));
    assert!(
        e.to_string()
            .contains("required key `dt` is missing in [plant]"),
        "{e}"
    );
    let e = refuse(&with("model = \"simplified\"", "model = \"exact\""));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "plant.model",
        14,
        "no model called \"exact\"; the models are \"furuta_full\", \"furuta_simplified\"",
    );
    let e = refuse(&with(
        "du_reading = \"weight\"",
        "du_reading = \"hard-bound\"",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.du_reading",
        10,
        "needs `du_max`",
    );
    let e = refuse(&with("hc = 2\n", "hc = 2\nmode = \"fast\"\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.mode",
        8,
        "expected \"rti\" or \"sqp\"",
    );
    let s = Scenario::parse(&with("hc = 2\n", "hc = 2\nmode = \"sqp\"\n"), "good.toml").unwrap();
    assert_eq!(s.controller.mode, Some(IterationMode::Sqp));
}

#[test]
fn syntax_error_is_refused_with_file_and_line() {
    let e = refuse(&with("hp = 10", "hp = = 10"));
    assert_eq!(e.kind, ScenarioErrorKind::Syntax);
    assert_eq!(e.line, Some(6), "{e}");
    assert!(e.to_string().starts_with("scenarios/bad.toml:6:"), "{e}");
}

#[test]
fn unreadable_file_is_refused_naming_the_file() {
    let e = Scenario::load("scenarios/no-such-scenario.toml").unwrap_err();
    assert_eq!(e.kind, ScenarioErrorKind::Unreadable);
    assert_eq!((e.line, e.key.as_deref()), (None, None));
    let msg = e.to_string();
    assert!(
        msg.starts_with("scenarios/no-such-scenario.toml: cannot read"),
        "{msg}"
    );
}

#[test]
fn parameter_overrides_are_applied_and_unknown_names_refused() {
    let text = with(
        "dt = 0.001\n",
        "dt = 0.001\n[plant.params]\nm2 = 0.03\nb2 = 0\n",
    );
    let s = Scenario::parse(&text, "scenarios/good.toml").unwrap();
    assert_eq!(s.plant.model, "furuta_simplified");
    let p = generated::furuta_simplified::Params::from_array(
        s.plant_params().unwrap().try_into().unwrap(),
    );
    assert_eq!((p.m2, p.b2), (0.03, 0.0));
    assert_eq!(p.m1, generated::furuta_simplified::Params::default().m1);
    let e = refuse(&with(
        "dt = 0.001\n",
        "dt = 0.001\n[plant.params]\nJ2yy = 0.03\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::UnknownKey,
        "plant.params.J2yy",
        17,
        "not a parameter of the simplified model",
    );
}

#[test]
fn prediction_feedback_keys_are_read_and_checked() {
    // Default: off, and the OCP is the plain one.
    let s = Scenario::parse(GOOD, "good.toml").unwrap();
    assert_eq!(s.controller.prediction_feedback, None);
    assert_eq!(s.controller.prediction_feedback_region, f64::INFINITY);
    assert!(!s.controller.output_costs_outside_region);
    let ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    assert_eq!(
        (ocp.control_horizon, ocp.prediction_feedback),
        (ControlHorizon::Moves(2), None)
    );
    // On: the iterate keeps one input per stage, the hc layout becomes the offsets.
    let text = with(
        "hc = 2\n",
        "hc = 2\nprediction_feedback = \"lqr\"\nprediction_feedback_region = 50.0\n\
         output_costs_outside_region = true\n",
    );
    let s = Scenario::parse(&text, "good.toml").unwrap();
    assert_eq!(
        s.controller.prediction_feedback,
        Some(runtime::FeedbackGain::Lqr)
    );
    let ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    assert_eq!(ocp.control_horizon, ControlHorizon::Moves(10));
    assert_eq!(
        ocp.prediction_feedback,
        Some(runtime::PredictionFeedback {
            offsets: ControlHorizon::Moves(2),
            gain: runtime::FeedbackGain::Lqr,
            region: 50.0,
            output_costs_outside: true,
            pump: None,
        })
    );
    assert_eq!(ocp.validate(), Ok(()));
    // The seed's settings switch it off.
    assert_eq!(s.with_seed_settings().controller.prediction_feedback, None);
    // Mistakes, by key and line.
    let e = refuse(&with("hc = 2\n", "hc = 2\nprediction_feedback = \"pid\"\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.prediction_feedback",
        8,
        "expected \"tvlqr\" or \"lqr\"",
    );
    let e = refuse(&with(
        "hc = 2\n",
        "hc = 2\nprediction_feedback_region = 5.0\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.prediction_feedback_region",
        8,
        "needs `prediction_feedback`",
    );
    let e = refuse(&with(
        "hc = 2\n",
        "hc = 2\nprediction_feedback = \"lqr\"\nprediction_feedback_region = -1.0\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.prediction_feedback_region",
        9,
        "must be finite and > 0",
    );
    let e = refuse(&with(
        "hc = 2\n",
        "hc = 2\nprediction_feedback = \"lqr\"\noutput_costs_outside_region = true\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.output_costs_outside_region",
        9,
        "needs `prediction_feedback_region`",
    );
    let e = refuse(&with(
        "hc = 2\n",
        "hc = 2\nprediction_feedback = \"lqr\"\nprediction_feedback_region = 5.0\n\
         output_costs_outside_region = 1\n",
    ));
    assert_eq!(e.kind, ScenarioErrorKind::WrongType, "{e}");
    assert_eq!(
        e.key.as_deref(),
        Some("controller.output_costs_outside_region")
    );
}

/// `[controller.prediction_feedback_pump]`: read into the OCP's `EnergyPump` (output names to
/// indices, a numeric target as given), and every mistake refused with file, key and line.
#[test]
fn the_energy_pump_table_is_read_and_checked() {
    let feedback = "hc = 2\nprediction_feedback = \"lqr\"\nprediction_feedback_region = 50.0\n";
    let pump = |body: &str| {
        with("hc = 2\n", feedback).replace(
            "\n[plant]",
            &format!("\n[controller.prediction_feedback_pump]\n{body}\n[plant]"),
        )
    };
    let good = "energy = \"pendulum_energy\"\nphase = \"pump_phase\"\ntarget = 0.048\n\
                gain = 0.5\nlimit = 0.2\n";
    let s = Scenario::parse(&pump(good), "good.toml").unwrap();
    let ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    let names = furuta::generated::furuta_simplified::OUTPUT_NAMES;
    let index = |n: &str| names.iter().position(|m| *m == n).unwrap();
    assert_eq!(
        ocp.prediction_feedback.and_then(|pf| pf.pump),
        Some(runtime::EnergyPump {
            energy: index("pendulum_energy"),
            phase: index("pump_phase"),
            target: 0.048,
            gain: 0.5,
            limit: 0.2,
            input: 0,
        })
    );
    // The seed's settings switch it off with the feedback.
    assert_eq!(
        s.with_seed_settings().controller.prediction_feedback_pump,
        None
    );
    // Table at line 15, its keys at 16-20.
    for (from, to, key, line, says) in [
        (
            "\"pump_phase\"",
            "\"phase\"",
            "phase",
            17,
            "is not an output of the furuta_simplified",
        ),
        (
            "target = 0.048",
            "target = \"top\"",
            "target",
            18,
            "a number or \"upright\"",
        ),
        (
            "gain = 0.5",
            "gain = -0.5",
            "gain",
            19,
            "must be finite and >= 0",
        ),
        (
            "limit = 0.2",
            "limit = 0.0",
            "limit",
            20,
            "must be finite and > 0",
        ),
    ] {
        let e = refuse(&pump(&good.replace(from, to)));
        let kind = if key == "target" {
            ScenarioErrorKind::WrongType
        } else {
            ScenarioErrorKind::Invalid
        };
        let key = format!("controller.prediction_feedback_pump.{key}");
        assert_names(&e, kind, &key, line, says);
    }
    let e = refuse(&pump(&good.replace("gain = 0.5\n", "")));
    assert_eq!(e.kind, ScenarioErrorKind::Missing, "{e}");
    // Only outside a region of the upright LQR gain.
    let e = refuse(&pump(good).replace("prediction_feedback_region = 50.0\n", ""));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.prediction_feedback_pump.gain",
        18,
        "needs `prediction_feedback = \"lqr\"` and `prediction_feedback_region`",
    );
}

/// `output_bound_points` (points per interval at which the output bounds hold): read into the
/// OCP, default 1, and every bad value refused with file, key and line.
#[test]
fn output_bound_points_are_read_and_bad_values_refused() {
    let s = Scenario::parse(GOOD, "scenarios/good.toml").unwrap();
    assert_eq!(s.controller.output_bound_points, 1);
    let s = Scenario::parse(
        &with("hc = 2", "hc = 2\noutput_bound_points = 25"),
        "scenarios/good.toml",
    )
    .unwrap();
    assert_eq!(s.controller.output_bound_points, 25);
    let ocp = furuta::scenario_nmpc::ocp_from_config::<4, 1>(&s.controller);
    assert_eq!(ocp.output_bound_points, 25);
    for (value, says) in [
        ("0", "must be an integer in 1..=100, found 0"),
        ("101", "must be an integer in 1..=100, found 101"),
        ("-3", "must be an integer in 1..=100, found -3"),
    ] {
        let e = refuse(&with(
            "hc = 2",
            &format!("hc = 2\noutput_bound_points = {value}"),
        ));
        assert_names(
            &e,
            ScenarioErrorKind::Invalid,
            "controller.output_bound_points",
            8,
            says,
        );
    }
    for value in ["-3", "2.5", "\"many\""] {
        let e = refuse(&with(
            "hc = 2",
            &format!("hc = 2\noutput_bound_points = {value}"),
        ));
        assert_eq!(
            e.key.as_deref(),
            Some("controller.output_bound_points"),
            "{e}"
        );
        assert_eq!(e.line, Some(8), "{e}");
        assert!(e.to_string().starts_with("scenarios/bad.toml:8:"), "{e}");
    }
}

#[test]
fn the_upright_modes_rate_is_the_linearised_pendulums_closed_form() {
    // Upright, at rest: with theta1 = pi + e, M(pi) [theta0_ddot; e_ddot] = [0; G e - b2 e_dot]
    // (G = g m2 l2), so e_ddot = (M^-1)_11 (G e - b2 e_dot), (M^-1)_11 = J0 / (J0 J2 - K^2);
    // the unstable root of lambda^2 + a b2 lambda - a G = 0 (the arm's modes are at 0).
    let p = common::Simplified::default();
    let j0 = p.j1 + p.m1 * p.l1 * p.l1 + p.m2 * p.big_l1 * p.big_l1;
    let j2 = p.j2 + p.m2 * p.l2 * p.l2;
    let k = p.m2 * p.big_l1 * p.l2;
    let a = j0 / (j0 * j2 - k * k);
    let g = p.g * p.m2 * p.l2;
    let lambda = 0.5 * (-a * p.b2 + ((a * p.b2).powi(2) + 4.0 * a * g).sqrt());
    for (ts, substeps, hp) in [(0.05, 2, 10), (0.2, 8, 10), (0.02, 1, 25)] {
        let mut s = load("6.2-input-bounds");
        s.controller.ts = ts;
        s.controller.rk4_substeps = Some(substeps);
        s.controller.hp = hp;
        let (rate, growth) = furuta::scenario_nmpc::reference_instability(&s).unwrap();
        // RK4's growth factor differs from exp(lambda h) by (lambda h)^5 / 120 per substep.
        assert!(
            (rate - lambda).abs() < 1e-4 * lambda,
            "ts {ts}: rate {rate} against the closed form {lambda}"
        );
        let expected = (lambda * ts * hp as f64).exp();
        assert!(
            (growth / expected - 1.0).abs() < 1e-3,
            "{growth} {expected}"
        );
    }
}

#[test]
fn a_penalty_or_scale_that_would_do_nothing_is_refused_and_the_soft_forms_are_read() {
    // soft_penalty without a soft theta1_dot bound: no bound at all, then a hard one.
    let e = refuse(&with("hc = 2\n", "hc = 2\nsoft_penalty = 5.0\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.soft_penalty",
        8,
        "theta1_dot_bound = \"soft\"",
    );
    let e = refuse(&with(
        "hc = 2\n",
        "hc = 2\ntheta1_dot_max = 10.0\nsoft_penalty = 5.0\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.soft_penalty",
        9,
        "a hard bound has no penalty",
    );
    // The documented form: the penalty reaches the soft bound.
    let s = Scenario::parse(
        &with(
            "hc = 2\n",
            "hc = 2\ntheta1_dot_max = 10.0\ntheta1_dot_bound = \"soft\"\nsoft_penalty = 5.0\n",
        ),
        "good.toml",
    )
    .unwrap();
    assert_eq!(s.controller.state_bounds.len(), 1);
    assert_eq!(
        s.controller.state_bounds[0].kind,
        BoundKind::Soft { penalty: Some(5.0) }
    );
    // theta1_dot_bound without the bound it qualifies.
    let e = refuse(&with("hc = 2\n", "hc = 2\ntheta1_dot_bound = \"soft\"\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.theta1_dot_bound",
        8,
        "needs `theta1_dot_max`",
    );
    // A state bound's penalty with the default (hard) kind, then with kind = "soft".
    let bound = |b: &str| {
        with(
            "dt = 0.001\n",
            &format!("dt = 0.001\n[controller.state_bounds]\ntheta0 = {{ {b} }}\n"),
        )
    };
    let e = refuse(&bound("max = 1.0, penalty = 5.0"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.state_bounds.theta0.penalty",
        17,
        "add `kind = \"soft\"`",
    );
    let s = Scenario::parse(
        &bound("max = 1.0, kind = \"soft\", penalty = 5.0"),
        "good.toml",
    )
    .unwrap();
    assert_eq!(
        s.controller.state_bounds[0].kind,
        BoundKind::Soft { penalty: Some(5.0) }
    );
    // An output bound's penalty on an explicitly hard bound.
    let e = refuse(&with(
        "dt = 0.001\n",
        "dt = 0.001\n[controller.output_bounds]\n\
         motor_power = { max = 1.0, kind = \"hard\", penalty = 5.0 }\n",
    ));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.output_bounds.motor_power.penalty",
        17,
        "this bound is hard",
    );
    // terminal_scale with no cost-to-go to scale; with one it is read.
    let e = refuse(&with("hc = 2\n", "hc = 2\nterminal_scale = 3.0\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.terminal_scale",
        8,
        "`terminal_cost = \"none\"` has none",
    );
    let text = with("hc = 2\n", "hc = 2\nterminal_scale = 3.0\n")
        .replace("terminal_cost = \"none\"", "terminal_cost = \"lqr\"");
    let s = Scenario::parse(&text, "good.toml").unwrap();
    assert_eq!(s.controller.terminal_scale, Some(3.0));
}

/// `qp_method` chooses the QP method that comes first: refused with its line when unknown,
/// read into the controller settings, and the QP layer's backend follows it along the
/// cart-pole's swing-up (whose scenario asks for the Riccati methods; the default would put
/// the condensed active set first for its soft track bound).
#[test]
fn qp_method_is_read_refused_when_unknown_and_chooses_the_qp_backend() {
    use furuta::closed_loop::Controller;
    use furuta::scenario::QpMethod;
    use furuta::scenario_nmpc::{settings_from_config, ScenarioNmpc};
    use runtime::qp::QpBackend;
    let e = refuse(&with("hc = 2\n", "hc = 2\nqp_method = \"fast\"\n"));
    assert_names(
        &e,
        ScenarioErrorKind::Invalid,
        "controller.qp_method",
        8,
        "expected \"auto\", \"riccati\" or \"condensed\"",
    );
    let default = runtime::QpSettings::default();
    for (word, method) in [
        ("auto", QpMethod::Auto),
        ("riccati", QpMethod::Riccati),
        ("condensed", QpMethod::Condensed),
    ] {
        let text = with("hc = 2\n", &format!("hc = 2\nqp_method = \"{word}\"\n"));
        let s = Scenario::parse(&text, "good.toml").unwrap();
        assert_eq!(s.controller.qp_method, method, "{word}");
        let qp = settings_from_config(&s.controller).sqp.qp;
        let expected = match method {
            QpMethod::Auto => (default.riccati_min_horizon, default.riccati_all_rows),
            QpMethod::Riccati => (0, true),
            QpMethod::Condensed => (usize::MAX, default.riccati_all_rows),
        };
        assert_eq!(
            (qp.riccati_min_horizon, qp.riccati_all_rows),
            expected,
            "{word}"
        );
    }
    let shipped = load("cartpole-swingup");
    assert_eq!(shipped.controller.qp_method, QpMethod::Riccati);
    let text = std::fs::read_to_string(format!("{DIR}/cartpole-swingup.toml")).unwrap();
    let auto = Scenario::parse(
        &text.replace("qp_method = \"riccati\"", "qp_method = \"auto\""),
        "auto.toml",
    )
    .unwrap();
    for (s, backend) in [
        (&shipped, QpBackend::Riccati),
        (&auto, QpBackend::ActiveSet),
    ] {
        use generated::cartpole::Nominal;
        let settings = settings_from_config(&s.controller);
        let mut c =
            ScenarioNmpc::build(Nominal, runtime::OutputEval::new(&Nominal), s, settings).unwrap();
        let mut x = [0.0; 4];
        c.warm_up(&x, &[0.0]);
        for k in 0..10 {
            let out = c.step(k as f64 * 0.05, &x, &[0.0]);
            assert!(out.ok, "{:?}: {}", backend, out.status);
            assert_eq!(c.controller().solver().qp_backend(), backend, "sample {k}");
            x = runtime::rk4(&Nominal, &x, &[out.u[0]], &[0.0], 0.05, 50);
        }
    }
}
