//! `furuta`: the facade over the workspace members, and the command line.
//!
//! - [`model_spec`]: the symbolic engine (expression graph, spec files, Euler-Lagrange, emission);
//! - [`generated`]: the Furuta models (and a cart-pole) generated at build time;
//! - [`runtime`]: RK4 with sensitivities, the multiple-shooting Gauss-Newton NMPC, plant, estimator;
//! - [`plot`]: figures of closed-loop runs (SVG and PNG, no system fonts needed);
//! - [`report`]: the files of a run (CSV, figures) and `summary.md`;
//! - [`replay`]: `index.html`, the self-contained page that replays the runs in 3D;
//! - [`sweep`]: Monte Carlo sweeps of a scenario (parameter mismatch, random starts).
#![warn(missing_docs)]

pub use generated;
pub use model_spec;
pub use runtime;

// The simulator: plant, scenario files, closed and open loop, logs and metrics.
pub mod closed_loop;
pub mod identification;
pub mod log;
pub mod metrics;
pub mod models;
pub mod open_loop;
pub mod plant;
pub mod scenario;
pub mod scenario_nmpc;

pub mod cli;
pub mod eval;
pub mod plot;
pub mod replay;
pub mod report;
pub mod sweep;
