//! The names and coordinate kinds of the shipped models, through the [`Model`] trait.

use generated::{cartpole, furuta_full, furuta_simplified, Model};

/// Name, state, input and disturbance names, angles.
type Info = (
    &'static str,
    Vec<&'static str>,
    Vec<&'static str>,
    Vec<&'static str>,
    Vec<bool>,
);

/// What a generic user of the trait sees.
fn info<M: Model<NX, NU, ND>, const NX: usize, const NU: usize, const ND: usize>() -> Info {
    (
        M::NAME,
        M::STATE_NAMES.to_vec(),
        M::INPUT_NAMES.to_vec(),
        M::DISTURBANCE_NAMES.to_vec(),
        M::ANGLES.to_vec(),
    )
}

/// [`info`] of a model's two handles (4 states, 1 input, 1 disturbance).
fn both<A: Model<4, 1, 1>, B: Model<4, 1, 1>>() -> [Info; 2] {
    [info::<A, 4, 1, 1>(), info::<B, 4, 1, 1>()]
}

#[test]
fn the_shipped_models_name_their_states_and_mark_their_angles() {
    // The cart's position is a length; the pole's angle is an angle.
    let want = (
        "cartpole",
        vec!["s", "s_dot", "phi", "phi_dot"],
        vec!["force"],
        vec!["torque"],
        vec![false, false, true, false],
    );
    assert_eq!(info::<cartpole::Nominal, 4, 1, 1>(), want);
    assert_eq!(info::<cartpole::Params, 4, 1, 1>(), want);

    // Both Furuta arms turn: both coordinates are angles, the velocities are not.
    let furuta = |name| {
        (
            name,
            vec!["theta0", "theta0_dot", "theta1", "theta1_dot"],
            vec!["tau1"],
            vec!["tau2"],
            vec![true, false, true, false],
        )
    };
    for (name, handles) in [
        (
            "furuta_full",
            both::<furuta_full::Nominal, furuta_full::Params>(),
        ),
        (
            "furuta_simplified",
            both::<furuta_simplified::Nominal, furuta_simplified::Params>(),
        ),
    ] {
        assert_eq!(handles, [furuta(name), furuta(name)]);
    }
    // The module constants are the trait's.
    assert_eq!(
        cartpole::ANGLES,
        <cartpole::Nominal as Model<4, 1, 1>>::ANGLES
    );
    assert_eq!(furuta_full::MODEL_NAME, "furuta_full");
}

/// The trait stays usable behind `?Sized` generics (what the runtime's integrators take).
fn name_of<M: Model<4, 1, 1> + ?Sized>(_: &M) -> &'static str {
    M::NAME
}

#[test]
fn the_constants_are_reachable_through_a_maybe_unsized_generic() {
    assert_eq!(name_of(&cartpole::Nominal), "cartpole");
    assert_eq!(
        name_of(&furuta_simplified::Params::NOMINAL),
        "furuta_simplified"
    );
}
