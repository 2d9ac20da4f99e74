//! Property tests of the engine on random expressions, against a plain recursive tree written
//! here (no hash-consing, no simplification): differentiation against central finite
//! differences, simplification and CSE preserving the value, and printing/parsing round trips.

use model_spec::diff::diff;
use model_spec::eval::eval;
use model_spec::graph::{ExprId, Graph};
use model_spec::parse::{parse_expr, print};
use model_spec::simplify::{simplify_all, Limits};
use proptest::prelude::*;

#[derive(Clone, Debug)]
enum Tree {
    X,
    Y,
    Num(f64),
    Add(Box<Tree>, Box<Tree>),
    Sub(Box<Tree>, Box<Tree>),
    Mul(Box<Tree>, Box<Tree>),
    /// a / (1 + b^2): never divides by zero.
    SafeDiv(Box<Tree>, Box<Tree>),
    Pow(Box<Tree>, u8),
    Neg(Box<Tree>),
    Sin(Box<Tree>),
    Cos(Box<Tree>),
    /// sqrt(1 + a^2)
    SafeSqrt(Box<Tree>),
    /// ln(1 + a^2)
    SafeLn(Box<Tree>),
}

impl Tree {
    fn value(&self, x: f64, y: f64) -> f64 {
        match self {
            Tree::X => x,
            Tree::Y => y,
            Tree::Num(v) => *v,
            Tree::Add(a, b) => a.value(x, y) + b.value(x, y),
            Tree::Sub(a, b) => a.value(x, y) - b.value(x, y),
            Tree::Mul(a, b) => a.value(x, y) * b.value(x, y),
            Tree::SafeDiv(a, b) => a.value(x, y) / (1.0 + b.value(x, y).powi(2)),
            Tree::Pow(a, n) => a.value(x, y).powi(*n as i32),
            Tree::Neg(a) => -a.value(x, y),
            Tree::Sin(a) => a.value(x, y).sin(),
            Tree::Cos(a) => a.value(x, y).cos(),
            Tree::SafeSqrt(a) => (1.0 + a.value(x, y).powi(2)).sqrt(),
            Tree::SafeLn(a) => (1.0 + a.value(x, y).powi(2)).ln(),
        }
    }

    /// Fully parenthesised source text.
    fn text(&self) -> String {
        match self {
            Tree::X => "x".into(),
            Tree::Y => "y".into(),
            Tree::Num(v) => format!("({v:?})"),
            Tree::Add(a, b) => format!("({} + {})", a.text(), b.text()),
            Tree::Sub(a, b) => format!("({} - {})", a.text(), b.text()),
            Tree::Mul(a, b) => format!("({} * {})", a.text(), b.text()),
            Tree::SafeDiv(a, b) => format!("({} / (1 + {}^2))", a.text(), b.text()),
            Tree::Pow(a, n) => format!("(({})^{n})", a.text()),
            Tree::Neg(a) => format!("(-{})", a.text()),
            Tree::Sin(a) => format!("sin({})", a.text()),
            Tree::Cos(a) => format!("cos({})", a.text()),
            Tree::SafeSqrt(a) => format!("sqrt(1 + ({})^2)", a.text()),
            Tree::SafeLn(a) => format!("ln(1 + ({})^2)", a.text()),
        }
    }

    /// Builds the tree in the graph through the smart constructors.
    fn build(&self, g: &mut Graph) -> ExprId {
        match self {
            Tree::X => g.sym("x"),
            Tree::Y => g.sym("y"),
            Tree::Num(v) => g.constant(*v),
            Tree::Add(a, b) => {
                let (a, b) = (a.build(g), b.build(g));
                g.add(a, b)
            }
            Tree::Sub(a, b) => {
                let (a, b) = (a.build(g), b.build(g));
                g.sub(a, b)
            }
            Tree::Mul(a, b) => {
                let (a, b) = (a.build(g), b.build(g));
                g.mul(a, b)
            }
            Tree::SafeDiv(a, b) => {
                let (a, b) = (a.build(g), b.build(g));
                let b2 = g.powi(b, 2);
                let one = g.one();
                let den = g.add(one, b2);
                g.div(a, den)
            }
            Tree::Pow(a, n) => {
                let a = a.build(g);
                g.powi(a, *n as i32)
            }
            Tree::Neg(a) => {
                let a = a.build(g);
                g.neg(a)
            }
            Tree::Sin(a) => {
                let a = a.build(g);
                g.sin(a)
            }
            Tree::Cos(a) => {
                let a = a.build(g);
                g.cos(a)
            }
            Tree::SafeSqrt(a) | Tree::SafeLn(a) => {
                let a = a.build(g);
                let a2 = g.powi(a, 2);
                let one = g.one();
                let s = g.add(one, a2);
                let f = if matches!(self, Tree::SafeSqrt(_)) {
                    model_spec::graph::Func::Sqrt
                } else {
                    model_spec::graph::Func::Ln
                };
                g.func(f, s)
            }
        }
    }
}

fn tree() -> impl Strategy<Value = Tree> {
    let leaf = prop_oneof![
        Just(Tree::X),
        Just(Tree::Y),
        (-3.0f64..3.0).prop_map(|v| Tree::Num((v * 8.0).round() / 8.0)),
    ];
    leaf.prop_recursive(5, 40, 2, |inner| {
        prop_oneof![
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Tree::Add(a.into(), b.into())),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Tree::Sub(a.into(), b.into())),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Tree::Mul(a.into(), b.into())),
            (inner.clone(), inner.clone()).prop_map(|(a, b)| Tree::SafeDiv(a.into(), b.into())),
            (inner.clone(), 0u8..4).prop_map(|(a, n)| Tree::Pow(a.into(), n)),
            inner.clone().prop_map(|a| Tree::Neg(a.into())),
            inner.clone().prop_map(|a| Tree::Sin(a.into())),
            inner.clone().prop_map(|a| Tree::Cos(a.into())),
            inner.clone().prop_map(|a| Tree::SafeSqrt(a.into())),
            inner.prop_map(|a| Tree::SafeLn(a.into())),
        ]
    })
}

fn at(g: &Graph, x: f64, y: f64) -> Vec<f64> {
    let mut env = vec![0.0; g.symbol_count()];
    if let Some(s) = g.find_symbol("x") {
        env[s.index()] = x;
    }
    if let Some(s) = g.find_symbol("y") {
        env[s.index()] = y;
    }
    env
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn graph_value_equals_tree_value(t in tree(), x in -2.0f64..2.0, y in -2.0f64..2.0) {
        let mut g = Graph::new();
        let e = t.build(&mut g);
        prop_assert!(g.is_dag());
        let want = t.value(x, y);
        prop_assume!(want.is_finite() && want.abs() < 1e6);
        let got = eval(&g, &[e], &at(&g, x, y))[0];
        prop_assert!(close(got, want, 1e-9), "{} : {got} vs {want}", t.text());
        // simplification preserves the value
        let (s, _) = simplify_all(&mut g, &[e], &Limits::default());
        let got = eval(&g, &s, &at(&g, x, y))[0];
        prop_assert!(close(got, want, 1e-9), "simplified {} : {got} vs {want}", print(&g, s[0]));
    }

    #[test]
    fn derivative_matches_central_differences(t in tree(), x in -2.0f64..2.0, y in -2.0f64..2.0) {
        let h = 1e-5;
        let (fp, fm, f0) = (t.value(x + h, y), t.value(x - h, y), t.value(x, y));
        prop_assume!(fp.is_finite() && fm.is_finite() && f0.abs() < 1e4);
        let fd = (fp - fm) / (2.0 * h);
        // Skip points where the function is too curved for the step (FD itself is unreliable).
        let fd2 = (t.value(x + 2.0 * h, y) - t.value(x - 2.0 * h, y)) / (4.0 * h);
        prop_assume!(close(fd, fd2, 1e-6));
        let mut g = Graph::new();
        let e = t.build(&mut g);
        let sx = g.symbol_id("x");
        let d = diff(&mut g, e, sx);
        let exact = eval(&g, &[d], &at(&g, x, y))[0];
        prop_assert!(close(exact, fd, 1e-5), "d/dx {} : {exact} vs {fd}", t.text());
    }

    #[test]
    fn parsing_round_trips_through_printing(t in tree()) {
        let mut g = Graph::new();
        let built = t.build(&mut g);
        // the tree's own text parses to the node the constructors built
        let parsed = parse_expr(&mut g, &t.text()).unwrap();
        prop_assert_eq!(parsed, built);
        // and the graph's printing parses back to the same node
        let printed = print(&g, built);
        let again = parse_expr(&mut g, &printed).unwrap();
        prop_assert_eq!(again, built, "{}", printed);
    }

    #[test]
    fn sharing_never_changes_values(t in tree(), x in -2.0f64..2.0, y in -2.0f64..2.0) {
        // Build the same tree twice plus a combination: hash-consing must reuse nodes and the
        // combined value must be the sum of the parts.
        let mut g = Graph::new();
        let a = t.build(&mut g);
        let n = g.len();
        let b = t.build(&mut g);
        prop_assert_eq!(a, b);
        prop_assert_eq!(g.len(), n);
        let s = g.add(a, b);
        let want = 2.0 * t.value(x, y);
        prop_assume!(want.is_finite() && want.abs() < 1e6);
        let got = eval(&g, &[s], &at(&g, x, y))[0];
        prop_assert!(close(got, want, 1e-9));
    }
}
