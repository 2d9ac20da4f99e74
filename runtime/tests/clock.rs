//! The step report's times come from the caller's clock when one is given (any build), from
//! `std::time::Instant` with the `std` feature, and are zero without either.

mod common;

use common::model;
use core::sync::atomic::{AtomicU64, Ordering};
use core::time::Duration;
use runtime::{Clock, ControllerSettings, NmpcController, OcpDefinition, SolveMode, StepOutcome};

/// A fake clock that advances 1 us at every reading.
static NOW: AtomicU64 = AtomicU64::new(0);
fn ticking() -> u64 {
    NOW.fetch_add(1_000, Ordering::Relaxed)
}

#[test]
fn a_caller_clock_times_the_steps() {
    let settings = ControllerSettings {
        clock: Some(Clock(ticking)),
        ..ControllerSettings::furuta()
    };
    assert_eq!(settings.mode, SolveMode::RealTimeIteration);
    let mut c = NmpcController::new(model(), OcpDefinition::furuta_default(), settings).unwrap();
    let first = c.warm_up(&[0.0; 4]).expect("a finite measurement");
    assert!(first.time >= Duration::from_micros(1), "{first:?}");
    let r = c.step(&[0.0; 4]);
    assert_eq!(r.outcome, StepOutcome::Solved);
    // Every interval spans at least one reading after its start.
    assert!(r.feedback_time >= Duration::from_micros(1), "{r:?}");
    assert!(r.prepare_time >= Duration::from_micros(1), "{r:?}");
    // A clock that runs backwards gives zero, not a panic.
    fn backwards() -> u64 {
        u64::MAX - NOW.fetch_add(1_000, Ordering::Relaxed)
    }
    let settings = ControllerSettings {
        clock: Some(Clock(backwards)),
        ..ControllerSettings::furuta()
    };
    let mut c = NmpcController::new(model(), OcpDefinition::furuta_default(), settings).unwrap();
    let r = c.step(&[0.0; 4]);
    assert_eq!(r.feedback_time, Duration::ZERO);
}

#[test]
fn without_a_clock_the_times_are_measured_with_std_and_zero_without() {
    let mut c = NmpcController::new(
        model(),
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .unwrap();
    let _ = c.warm_up(&[0.0; 4]);
    let r = c.step(&[0.0; 4]);
    assert_eq!(r.outcome, StepOutcome::Solved);
    if cfg!(feature = "std") {
        assert!(r.feedback_time > Duration::ZERO, "{r:?}");
    } else {
        assert_eq!(
            (r.feedback_time, r.prepare_time),
            (Duration::ZERO, Duration::ZERO)
        );
    }
}
