//! Property tests of the engine on random expressions, against a plain recursive tree written
//! here (no hash-consing, no simplification): differentiation against central finite
//! differences, simplification and CSE preserving the value, and printing/parsing round trips.

use model_spec::cse::{schedule, Schedule};
use model_spec::diff::diff;
use model_spec::eval::eval;
use model_spec::eval::eval_node;
use model_spec::graph::Node;
use model_spec::graph::{ExprId, Graph};
use model_spec::parse::{parse_expr, print};
use model_spec::simplify::{factor_sums, simplify_all, Limits};
use proptest::prelude::*;
use std::collections::HashMap;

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
    /// tan(a / (2 + a^2)): the argument stays within +-0.36, far from the poles.
    SafeTan(Box<Tree>),
    /// exp(sin(a)): bounded.
    ExpSin(Box<Tree>),
    /// (1 + a^2)^(-n), n = 1..3: a negative power.
    InvPow(Box<Tree>, u8),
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
            Tree::SafeTan(a) => {
                let v = a.value(x, y);
                (v / (2.0 + v * v)).tan()
            }
            Tree::ExpSin(a) => a.value(x, y).sin().exp(),
            Tree::InvPow(a, n) => (1.0 + a.value(x, y).powi(2)).powi(-(*n as i32)),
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
            Tree::SafeTan(a) => format!("tan(({}) / (2 + ({})^2))", a.text(), a.text()),
            Tree::ExpSin(a) => format!("exp(sin({}))", a.text()),
            Tree::InvPow(a, n) => format!("((1 + ({})^2)^(-{n}))", a.text()),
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
            Tree::SafeTan(a) => {
                let a = a.build(g);
                let a2 = g.powi(a, 2);
                let two = g.constant(2.0);
                let den = g.add(two, a2);
                let q = g.div(a, den);
                g.func(model_spec::graph::Func::Tan, q)
            }
            Tree::ExpSin(a) => {
                let a = a.build(g);
                let s = g.sin(a);
                g.func(model_spec::graph::Func::Exp, s)
            }
            Tree::InvPow(a, n) => {
                let a = a.build(g);
                let a2 = g.powi(a, 2);
                let one = g.one();
                let b = g.add(one, a2);
                g.powi(b, -(*n as i32))
            }
        }
    }
}

fn tree() -> impl Strategy<Value = Tree> {
    let leaf = prop_oneof![
        Just(Tree::X),
        Just(Tree::Y),
        (-3.0f64..3.0).prop_map(|v| Tree::Num((v * 8.0).round() / 8.0)),
        // Constants that are not dyadic fractions (0.1, 1/3, ...): rounding in every fold.
        (-3.0f64..3.0).prop_map(Tree::Num),
        prop_oneof![Just(0.1), Just(1.0 / 3.0), Just(0.7), Just(-2.2)].prop_map(Tree::Num),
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
            inner.clone().prop_map(|a| Tree::SafeLn(a.into())),
            inner.clone().prop_map(|a| Tree::SafeTan(a.into())),
            inner.clone().prop_map(|a| Tree::ExpSin(a.into())),
            (inner, 1u8..4).prop_map(|(a, n)| Tree::InvPow(a.into(), n)),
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
    fn factoring_sums_never_changes_values(t in tree(), u in tree(), x in -2.0f64..2.0, y in -2.0f64..2.0) {
        let mut g = Graph::new();
        // A sum with a common factor, so factor_common has something to pull out.
        let (a, b) = (t.build(&mut g), u.build(&mut g));
        let ab = g.mul(a, b);
        let sa = g.sin(a);
        let a_sa = g.mul(a, sa);
        let e = g.add(ab, a_sa);
        let want = eval(&g, &[e, a, b], &at(&g, x, y));
        prop_assume!(want.iter().all(|v| v.is_finite() && v.abs() < 1e6));
        let f = factor_sums(&mut g, &[e, a, b]);
        let got = eval(&g, &f, &at(&g, x, y));
        for (w, v) in want.iter().zip(&got) {
            prop_assert!(close(*v, *w, 1e-9), "{} -> {}: {v} vs {w}", print(&g, e), print(&g, f[0]));
        }
    }

    #[test]
    fn the_cse_schedule_computes_the_outputs(t in tree(), u in tree(), x in -2.0f64..2.0, y in -2.0f64..2.0) {
        // Evaluate the schedule as the emitted code runs: the `let`s in order, each from the
        // names bound before it and its inlined subexpressions; then the outputs by name.
        let mut g = Graph::new();
        let (a, b) = (t.build(&mut g), u.build(&mut g));
        let ab = g.mul(a, b);
        let s = g.add(ab, a);
        let roots = [s, ab, a, b];
        let env = at(&g, x, y);
        let want = eval(&g, &roots, &env);
        prop_assume!(want.iter().all(|v| v.is_finite() && v.abs() < 1e6));
        let plan = schedule(&g, &roots);
        let mut bound: HashMap<ExprId, f64> = HashMap::new();
        fn inline(
            g: &Graph,
            plan: &Schedule,
            bound: &HashMap<ExprId, f64>,
            env: &[f64],
            n: ExprId,
            top: bool,
        ) -> Result<f64, String> {
            if !top && plan.is_named(n) && !matches!(g.node(n), Node::Sym(_)) {
                return bound
                    .get(&n)
                    .copied()
                    .ok_or_else(|| format!("{:?} used before its let", plan.name(n)));
            }
            let mut kids = HashMap::new();
            let mut err = None;
            g.node(n).for_each_child(|c| match inline(g, plan, bound, env, c, false) {
                Ok(v) => {
                    kids.insert(c, v);
                }
                Err(e) => err = Some(e),
            });
            if let Some(e) = err {
                return Err(e);
            }
            Ok(eval_node(g, g.node(n), env, |c| kids[&c]))
        }
        let mut names = std::collections::HashSet::new();
        for &n in &plan.bound {
            let v = inline(&g, &plan, &bound, &env, n, true);
            prop_assert!(v.is_ok(), "{}", v.unwrap_err());
            bound.insert(n, v.unwrap());
            prop_assert!(names.insert(plan.name(n).unwrap().to_string()), "a name bound twice");
        }
        for (r, w) in roots.iter().zip(&want) {
            let v = inline(&g, &plan, &bound, &env, *r, false).unwrap();
            prop_assert!(close(v, *w, 1e-12), "{}: {v} vs {w}", print(&g, *r));
        }
        // Every shared node and every output is named.
        for n in g.reachable(&roots) {
            if plan.uses[n.index()] >= 2 && !matches!(g.node(n), Node::Const(_)) {
                prop_assert!(plan.is_named(n), "shared {} not bound", print(&g, n));
            }
        }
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
