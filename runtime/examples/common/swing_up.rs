//! What the profiling examples share (each includes this file with `#[path]`; cargo builds
//! no example from a subdirectory without a `main.rs`).
#![allow(dead_code)]

use generated::furuta_simplified::Nominal;
use runtime::{rk4, NmpcController, SqpSolver};

/// `samples` samples of `c`'s swing-up from hanging at rest, on the model itself (RK4, 50
/// substeps per 50 ms sample): each sample's state with the input applied from it, and the
/// state after the last.
pub fn record(
    c: &mut NmpcController<Nominal, 4, 1, 1>,
    samples: usize,
) -> (Vec<([f64; 4], f64)>, [f64; 4]) {
    let mut x = [0.0; 4];
    let mut states = Vec::with_capacity(samples);
    for _ in 0..samples {
        let r = c.step(&x);
        states.push((x, r.input[0]));
        x = rk4(&Nominal, &x, &r.input, &[0.0], 0.05, 50);
    }
    (states, x)
}

/// A first plan for `x0` as the bench's replay makes it: SQP to convergence with full steps
/// (up to 200 iterations) from the hold-input rollout; the solver's settings are restored.
pub fn converge_at(s: &mut SqpSolver<Nominal, 4, 1, 1>, x0: &[f64; 4]) {
    let saved = s.settings;
    s.settings.line_search = false;
    s.settings.max_iterations = 200;
    s.initialise(x0, &[0.0]);
    let _ = s.solve(x0);
    s.settings = saved;
}
