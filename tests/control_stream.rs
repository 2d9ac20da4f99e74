//! `furuta control` in a closed loop with a plant written here (the full model, RK4 at 1 ms,
//! the input held over each 50 ms sample), through the process's stdin and stdout one line at
//! a time, as a rig's program drives it: samples the plant failed to send (gaps in `t`) are
//! predicted over, and a clock glitch (one `t` far ahead) does not make the controller ignore
//! the plant for good.

mod support;
use support::{furuta, scenario};

use generated::furuta_full;
use std::f64::consts::PI;
use std::io::{BufRead, BufReader, Write};
use std::process::Stdio;

const TS: f64 = 0.05;

/// The plant over one sample with the input held (50 RK4 steps of 1 ms).
fn plant_step(x: [f64; 4], u: f64) -> [f64; 4] {
    runtime::rk4(&furuta_full::Params::NOMINAL, &x, &[u], &[0.0], TS, 50)
}

fn upright_error(theta1: f64) -> f64 {
    let e = (theta1 - PI).rem_euclid(2.0 * PI);
    e.min(2.0 * PI - e)
}

/// What the stream does at sample `k`.
enum Send {
    /// The sample, at its time.
    Sample,
    /// Nothing (the plant missed it and holds its input).
    Skip,
    /// A line whose `t` is far ahead (a glitch), with the sample's state.
    Glitch,
}

/// Runs 8 s of the 6.4 controller against the plant; returns the plant's states at the
/// samples and every answer (as JSON) with the sample index it answered.
fn run(plan: impl Fn(usize) -> Send) -> (Vec<[f64; 4]>, Vec<(usize, serde_json::Value)>) {
    let mut child = furuta()
        .arg("control")
        .arg(scenario("6.4-disturbance.toml"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let (mut x, mut u) = ([0.0; 4], 0.0);
    let (mut states, mut answers) = (Vec::new(), Vec::new());
    for k in 0..160 {
        states.push(x);
        let t = match plan(k) {
            Send::Skip => None,
            Send::Sample => Some(k as f64 * TS),
            Send::Glitch => Some(1e9),
        };
        if let Some(t) = t {
            writeln!(
                stdin,
                "{{\"t\":{t},\"y\":[{},{},{},{}]}}",
                x[0], x[1], x[2], x[3]
            )
            .unwrap();
            stdin.flush().unwrap();
            let mut line = String::new();
            stdout.read_line(&mut line).unwrap();
            let a: serde_json::Value = serde_json::from_str(&line).unwrap();
            u = a["u"].as_f64().unwrap();
            assert!(u.abs() <= 0.35 + 1e-12, "sample {k}: u = {u}");
            answers.push((k, a));
        }
        x = plant_step(x, u);
    }
    drop(stdin);
    assert!(child.wait().unwrap().success());
    (states, answers)
}

/// The sample from which the pendulum stays within `band` of upright, if it does.
fn up_for_good(states: &[[f64; 4]], band: f64) -> Option<usize> {
    match states.iter().rposition(|x| upright_error(x[2]) >= band) {
        None => Some(0),
        Some(i) if i + 1 < states.len() => Some(i + 1),
        Some(_) => None,
    }
}

#[test]
fn missed_samples_are_predicted_over_and_the_loop_still_swings_up_and_holds() {
    // Every fifth sample from the third on is not sent: the controller's input is held over
    // two samples there, in the swing-up too.
    let (states, answers) = run(|k| {
        if k >= 3 && k % 5 == 3 {
            Send::Skip
        } else {
            Send::Sample
        }
    });
    let up = up_for_good(&states, 0.05).expect("settles");
    assert!(up as f64 * TS <= 3.0, "settled at {} s", up as f64 * TS);
    // Each answer after a gap says the estimator predicted over it.
    for (k, a) in &answers {
        let note = a["estimator"].as_str().unwrap_or("");
        let after_gap = *k >= 4 && k % 5 == 4;
        assert_eq!(
            note.contains("1 sample(s) missed"),
            after_gap,
            "sample {k}: {note}"
        );
    }
    // After each gap the controller's state is the plant's: the estimate was carried over
    // the missed sample. (Updated from a prior one sample behind, it is 5e-3 off, measured
    // with the prediction over the gap removed; carried over, 1e-7.)
    let worst = answers
        .iter()
        .filter(|(k, _)| *k >= 4 && k % 5 == 4)
        .map(|(k, a)| {
            let xhat: Vec<f64> = a["xhat"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            (0..4)
                .map(|i| (xhat[i] - states[*k][i]).abs())
                .fold(0.0, f64::max)
        })
        .fold(0.0, f64::max);
    eprintln!("largest estimate error after a gap: {worst}");
    assert!(worst < 1e-3, "estimate off by {worst} after a gap");
    // No measurement rejected as an outlier once the pendulum is up.
    for (k, a) in answers.iter().filter(|(k, _)| *k >= up) {
        let note = a["estimator"].as_str().unwrap_or("");
        assert!(!note.contains("outlier"), "sample {k}: {note}");
    }
}

#[test]
fn a_clock_glitch_is_ignored_twice_then_taken_as_a_reset_and_the_pendulum_stays_up() {
    // Upright by sample 60 (3 s); at sample 80 one line carries t = 1e9. The next two
    // samples (t back on the plant's clock, below 1e9) are ignored with the plan's inputs,
    // the third is taken as a clock reset.
    let (states, answers) = run(|k| if k == 80 { Send::Glitch } else { Send::Sample });
    let status = |k: usize| {
        let a = &answers.iter().find(|(j, _)| *j == k).unwrap().1;
        (
            a["status"].as_str().unwrap().to_string(),
            a["estimator"].as_str().unwrap_or("").to_string(),
        )
    };
    for k in [81, 82] {
        let (s, _) = status(k);
        assert!(s.contains("does not increase"), "sample {k}: {s}");
    }
    let (s, e) = status(83);
    assert!(
        !s.contains("bad_input") && e.contains("clock was reset"),
        "{s} / {e}"
    );
    let (s, _) = status(84);
    assert!(!s.contains("bad_input"), "{s}");
    // Held upright throughout: the glitch and the two ignored samples cost nothing visible.
    let worst = states[60..]
        .iter()
        .map(|x| upright_error(x[2]))
        .fold(0.0, f64::max);
    assert!(worst < 0.1, "pendulum {worst} rad from upright after 3 s");
    assert!(upright_error(states.last().unwrap()[2]) < 0.05);
}
