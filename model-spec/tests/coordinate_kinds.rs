//! Coordinate kinds: as written in a spec, by the default rule, and the errors of a bad entry.

use model_spec::spec::CoordinateKind::{self, Angle, Linear};
use model_spec::{compile_str, BUILTIN_SPECS};

/// A one-mass spec with the given `coordinates` value, energies and extra sections.
fn spec(coordinates: &str, kinetic: &str, potential: &str, extra: &str) -> String {
    format!(
        "name = \"m\"\ncoordinates = {coordinates}\n[parameters]\nm = {{ value = 1.0, unit = \"kg\" }}\n\
         k = {{ value = 2.0 }}\n[energy]\nkinetic = \"{kinetic}\"\npotential = \"{potential}\"\n{extra}"
    )
}

fn kinds(text: &str) -> Vec<CoordinateKind> {
    match compile_str("k.toml", text) {
        Ok(m) => m.kinds,
        Err(e) => panic!("{e}\n{text}"),
    }
}

fn builtin(name: &str) -> &'static str {
    BUILTIN_SPECS.iter().find(|(n, _)| *n == name).unwrap().1
}

#[test]
fn kinds_written_in_the_spec_are_kept_even_against_the_rule() {
    let t = "m*(a_dot^2 + b_dot^2)/2";
    let text = spec(
        "[{ name = \"a\", kind = \"linear\" }, { name = \"b\", kind = \"angle\" }, \"c\"]",
        &format!("{t} + m*c_dot^2/2"),
        "m*(cos(a) + b^2 + c^2)",
        "",
    );
    // `a` occurs only in cos (the rule would say angle), `b` in a square (the rule: linear).
    assert_eq!(kinds(&text), [Linear, Angle, Linear]);
    let model = compile_str("k.toml", &text).unwrap();
    assert_eq!(
        model.spec.kinds,
        [Some(Linear), Some(Angle), None],
        "the spec keeps what was written"
    );
}

#[test]
fn a_plain_name_is_an_angle_only_where_the_model_is_periodic_in_it() {
    let one =
        |potential: &str, extra: &str| kinds(&spec("[\"r\"]", "m*r_dot^2/2", potential, extra))[0];
    // Only inside trigonometric functions of integer multiples: 2*pi-periodic.
    assert_eq!(one("m*(1 - cos(r))", ""), Angle);
    assert_eq!(one("m*sin(2*r)^2 + cos(r)*tan(3*r - 1)", ""), Angle);
    // Outside a trigonometric function, or a non-integer multiple, or a parameter's multiple.
    assert_eq!(one("m*r^2/2", ""), Linear);
    assert_eq!(one("m*(1 - cos(r)) + r", ""), Linear);
    assert_eq!(one("m*cos(r/2)", ""), Linear);
    assert_eq!(one("m*cos(k*r)", ""), Linear);
    assert_eq!(one("m*exp(sin(r))", ""), Angle);
    // The damping and the outputs count too: wrapping must change nothing the model computes.
    assert_eq!(one("m*cos(r)", "[damping]\nr = \"1 + r^2\"\n"), Linear);
    assert_eq!(one("m*cos(r)", "[outputs]\nw = \"r + sin(r)\"\n"), Linear);
    assert_eq!(one("m*cos(r)", "[outputs]\nw = \"sin(r)\"\n"), Angle);
    // A coordinate that occurs nowhere (cyclic) cannot be told from a length: linear.
    assert_eq!(one("0", ""), Linear);
}

#[test]
fn the_shipped_specs_give_their_kinds_and_the_rule_agrees_where_it_can_tell() {
    let explicit = |name| kinds(builtin(name));
    assert_eq!(explicit("cartpole.toml"), [Linear, Angle]);
    assert_eq!(explicit("furuta_full.toml"), [Angle, Angle]);
    assert_eq!(explicit("furuta_simplified.toml"), [Angle, Angle]);

    // With plain names instead, the rule finds the pole's angle and the cart's position (it
    // occurs in an output outside a trigonometric function), and both Furuta angles; the arm's
    // angle occurs only in the tip outputs (the dynamics do not depend on where the arm points):
    // without them the rule cannot tell it from a length.
    let plain = |name: &str, edits: &[(&str, &str)]| {
        let mut text = builtin(name).to_string();
        for (a, b) in edits {
            assert!(text.contains(a), "{name}: {a}");
            text = text.replace(a, b);
        }
        kinds(&text)
    };
    let cart = [
        ("{ name = \"s\", kind = \"linear\" }", "\"s\""),
        ("{ name = \"phi\", kind = \"angle\" }", "\"phi\""),
    ];
    assert_eq!(plain("cartpole.toml", &cart), [Linear, Angle]);
    let furuta = [
        ("{ name = \"theta0\", kind = \"angle\" }", "\"theta0\""),
        ("{ name = \"theta1\", kind = \"angle\" }", "\"theta1\""),
    ];
    for name in ["furuta_full.toml", "furuta_simplified.toml"] {
        assert_eq!(plain(name, &furuta), [Angle, Angle]);
        let no_tip = [
            furuta[0],
            furuta[1],
            ("tip_x = {", "# tip_x = {"),
            ("tip_y = {", "# tip_y = {"),
        ];
        assert_eq!(plain(name, &no_tip), [Linear, Angle]);
    }
}

/// Line and column (1-based) of the first occurrence of `needle` in `text` (ASCII).
fn position_of(text: &str, needle: &str) -> (usize, usize) {
    text.lines()
        .enumerate()
        .find_map(|(i, l)| Some((i + 1, l.find(needle)? + 1)))
        .expect("needle in text")
}

/// The errors of a spec that must be refused, `count` of them.
fn errors_of(text: &str, count: usize) -> Vec<model_spec::SpecError> {
    let errors = compile_str("k.toml", text).unwrap_err().0;
    assert_eq!(errors.len(), count, "{errors:?}");
    errors
}

#[test]
fn a_bad_coordinate_entry_is_an_error_at_its_place() {
    // An unknown kind: at the kind's value, naming the coordinate's field and the choices.
    let text = spec(
        "[\n  \"a\",\n  { name = \"b\", kind = \"rotary\" },\n]",
        "m*(a_dot^2 + b_dot^2)/2",
        "cos(b)",
        "",
    );
    let e = &errors_of(&text, 1)[0];
    assert_eq!((e.line, e.column), position_of(&text, "\"rotary\""), "{e}");
    assert_eq!(e.field, "coordinates.b.kind");
    assert!(
        e.message.contains("unknown coordinate kind `rotary`")
            && e.message.contains("`angle`")
            && e.message.contains("`linear`"),
        "{e}"
    );
    assert!(e.to_string().starts_with("k.toml:4:"), "{e}");

    // It is reported with the other errors of the file (here an unknown symbol).
    let text = spec(
        "[{ name = \"b\", kind = \"Angle\" }]",
        "m*b_dot^2/2",
        "cos(c)",
        "",
    );
    let errors = errors_of(&text, 2);
    assert!(errors[0].message.contains("`Angle`"), "{:?}", errors[0]);
    assert!(
        errors[1].message.contains("unknown symbol `c`"),
        "{:?}",
        errors[1]
    );

    // A table without a name, and a table with an unknown key.
    let text = spec("[{ kind = \"angle\" }]", "m", "0", "");
    let e = &errors_of(&text, 1)[0];
    assert_eq!((e.line, e.column), position_of(&text, "{ kind"), "{e}");
    assert_eq!(e.field, "coordinates");
    assert!(e.message.contains("missing `name`"), "{e}");
    let text = spec("[{ name = \"r\", knd = \"angle\" }]", "m*r_dot^2", "0", "");
    let e = &errors_of(&text, 1)[0];
    assert_eq!(e.line, 2, "{e}");
    assert!(e.message.contains("unknown field `knd`"), "{e}");
    assert_eq!(e.field, "coordinates.knd");
}
