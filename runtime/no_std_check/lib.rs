//! A `no_std` crate that builds the NMPC controller on a generated model through `runtime`
//! without its default features (see Cargo.toml for what this proves).
#![no_std]

use generated::furuta_simplified::Nominal;
use runtime::{ControllerSettings, NmpcController, OcpDefinition, StepReport};

/// One control step from hanging at rest (compiled, not run: the point is the link graph).
pub fn first_step() -> Option<StepReport<1>> {
    let mut c = NmpcController::new(
        Nominal,
        OcpDefinition::furuta_default(),
        ControllerSettings::furuta(),
    )
    .ok()?;
    Some(c.step(&[0.0; 4]))
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
