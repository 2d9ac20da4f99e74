//! A coordinate's `range` (the configurations the mechanism can be in, where the derivation
//! checks the mass matrix), and a coordinate without inertia. The spring pendulum in polar
//! coordinates has `M = diag(m, m r^2)`, singular only at `r = 0`, outside any real rig.

use model_spec::compile_str;

fn spring(r_entry: &str, kinetic: &str) -> String {
    format!(
        "name = \"spring_pendulum\"\ncoordinates = [ {r_entry}, {{ name = \"theta\", kind = \"angle\" }} ]\n\
         [parameters]\nm = {{ value = 0.5, unit = \"kg\" }}\nk = {{ value = 50.0, unit = \"N/m\" }}\n\
         r0 = {{ value = 0.3, unit = \"m\" }}\ng = {{ value = 9.81 }}\n\
         [energy]\nkinetic = \"{kinetic}\"\npotential = \"1/2*k*(r - r0)^2 - m*g*r*cos(theta)\"\n\
         [damping]\nr = \"0.5\"\ntheta = \"0.01\"\n[inputs]\ntau = \"theta\"\n"
    )
}

const T: &str = "1/2*m*(r_dot^2 + r^2*theta_dot^2)";

#[test]
fn a_length_that_reaches_zero_only_outside_its_range_is_accepted_with_the_range() {
    // Without a range the check samples r over [-pi, pi], 0 included, and refuses; the message
    // says how to give the range.
    let err = compile_str("s.toml", &spring("{ name = \"r\", kind = \"linear\" }", T))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("not positive definite at r = 0.0000")
            && err.contains("range = [0.1, 1.0]")
            && err.contains("name = \"r\""),
        "{err}"
    );
    let text = spring(
        "{ name = \"r\", kind = \"linear\", range = [0.05, 1.5] }",
        T,
    );
    let model = compile_str("s.toml", &text).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(model.spec.ranges, [Some((0.05, 1.5)), None]);
    // The dynamics against the closed form, written from Newton's laws in polar coordinates:
    // r_ddot = r theta_dot^2 - k/m (r - r0) + g cos(theta) - b_r/m r_dot,
    // theta_ddot = (tau - b_t theta_dot - m g r sin(theta) - 2 m r r_dot theta_dot) / (m r^2).
    let d = &model.folded;
    let mut env = vec![0.0; model.graph.symbol_count()];
    let x = [0.4, 0.2, 0.5, 0.7];
    for (s, v) in d.state.iter().zip(x) {
        env[s.index()] = v;
    }
    let tau = 0.1;
    env[d.inputs[0].index()] = tau;
    let xdot = model_spec::eval::eval(&model.graph, &d.xdot, &env);
    let (m, k, r0, g, br, bt) = (0.5, 50.0, 0.3, 9.81, 0.5, 0.01);
    let [r, rd, th, thd] = x;
    let expected = [
        rd,
        r * thd * thd - k / m * (r - r0) + g * th.cos() - br / m * rd,
        thd,
        (tau - bt * thd - m * g * r * th.sin() - 2.0 * m * r * rd * thd) / (m * r * r),
    ];
    for (i, (a, b)) in xdot.iter().zip(expected).enumerate() {
        assert!(
            (a - b).abs() <= 1e-12 * b.abs().max(1.0),
            "xdot[{i}]: {a} against {b}"
        );
    }
}

#[test]
fn a_range_is_still_checked_within_itself() {
    // Singular at r = 0, which the range includes: refused, at a point of the range.
    let err = compile_str(
        "s.toml",
        &spring("{ name = \"r\", kind = \"linear\", range = [0.0, 1.0] }", T),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("not positive definite at r = 0.0000"), "{err}");
    // A range that is not [lo, hi] with lo < hi, at its line and column.
    let text = spring("{ name = \"r\", kind = \"linear\", range = [1.0, 0.5] }", T);
    let err = compile_str("s.toml", &text).unwrap_err().to_string();
    let col = text.lines().nth(1).unwrap().find("[1.0").unwrap() + 1;
    assert!(
        err.contains(&format!(
            "s.toml:2:{col}: coordinates.r.range: expected two finite"
        )),
        "{err}"
    );
}

#[test]
fn a_coordinate_without_inertia_is_named() {
    let text = spring(
        "{ name = \"r\", kind = \"linear\", range = [0.05, 1.5] }",
        T,
    )
    .replace("1/2*m*(r_dot^2 + r^2*theta_dot^2)", "1/2*m*r^2*theta_dot^2");
    let err = compile_str("s.toml", &text).unwrap_err().to_string();
    assert!(
        err.contains("energy.kinetic: the velocity `r_dot` of coordinate `r` does not occur"),
        "{err}"
    );
}
