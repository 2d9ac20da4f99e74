//! A 20 s closed loop from hanging at rest with the default controller (plant: the generated
//! simplified model, 50 RK4 substeps per sample): per-step feedback and preparation times, QP
//! iterations, and the slowest steps. `cargo run -p runtime --release --example closed_loop_timing`
use generated::furuta_simplified::Nominal;
use runtime::{rk4, ControllerSettings, NmpcController, OcpDefinition, QpForm, SolveMode};

fn main() {
    for form in [QpForm::Condensed, QpForm::Sparse] {
        let mut settings = ControllerSettings::furuta();
        settings.sqp.qp.form = form;
        let mode = settings.mode;
        let mut c =
            NmpcController::new(Nominal, OcpDefinition::furuta_default(), settings).unwrap();
        let mut x = [0.0; 4];
        let mut rows = Vec::new();
        for k in 0..400 {
            let r = c.step(&x);
            rows.push((
                k,
                r.feedback_time,
                r.prepare_time,
                r.qp_iterations,
                r.sqp_iterations,
                r.outcome,
            ));
            x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
        }
        let mut fb: Vec<_> = rows[1..].iter().map(|r| r.1).collect();
        fb.sort();
        let mut prep: Vec<_> = rows[1..].iter().map(|r| r.2).collect();
        prep.sort();
        let q = |v: &Vec<std::time::Duration>, p: usize| v[(v.len() - 1) * p / 100];
        println!("{mode:?} {form:?}: feedback median {:?} p99 {:?} max {:?}; prepare median {:?} p99 {:?} max {:?}", q(&fb, 50), q(&fb, 99), q(&fb, 100), q(&prep, 50), q(&prep, 99), q(&prep, 100));
        rows.sort_by_key(|r| std::cmp::Reverse(r.1));
        for r in rows.iter().take(4) {
            println!("  slow feedback: step {} feedback {:?} prepare {:?} QP iterations {} (SQP iterations {}) {:?}", r.0, r.1, r.2, r.3, r.4, r.5);
        }
        let _ = SolveMode::AdvancedStep;
    }
}
