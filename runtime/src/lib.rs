//! Runtime (in progress): the NMPC (branch `runtime-nmpc`) and the closed-loop pieces: the
//! simulated plant, the estimator, scenario files and summary metrics.
#![warn(missing_docs)]

pub mod closed_loop;
pub mod estimator;
pub mod log;
pub mod metrics;
pub mod open_loop;
pub mod plant;
pub mod scenario;
