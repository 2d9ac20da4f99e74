//! Symbolic differentiation on the graph (forward over the DAG, memoised per node so shared
//! subexpressions are differentiated once).

use crate::graph::{ExprId, Func, Graph, Node, SymbolId};
use std::collections::HashMap;

/// `d expr / d sym`, built through the smart constructors.
pub fn diff(g: &mut Graph, expr: ExprId, sym: SymbolId) -> ExprId {
    let mut memo = HashMap::new();
    diff_memo(g, expr, sym, &mut memo)
}

/// [`diff`] with a memo that can be shared across several expressions differentiated with
/// respect to the same symbol.
pub fn diff_memo(
    g: &mut Graph,
    expr: ExprId,
    sym: SymbolId,
    memo: &mut HashMap<ExprId, ExprId>,
) -> ExprId {
    // Post-order over the nodes reachable from `expr`; every node's derivative is built from
    // its children's derivatives, which the increasing-id order computes first.
    for n in g.reachable(&[expr]) {
        if memo.contains_key(&n) {
            continue;
        }
        let d = diff_node(g, n, sym, memo);
        memo.insert(n, d);
    }
    memo[&expr]
}

fn diff_node(g: &mut Graph, n: ExprId, sym: SymbolId, memo: &HashMap<ExprId, ExprId>) -> ExprId {
    let d = |c: ExprId| memo[&c];
    match g.node(n).clone() {
        Node::Const(_) => g.zero(),
        Node::Sym(s) => {
            if s == sym {
                g.one()
            } else {
                g.zero()
            }
        }
        Node::Add(xs) => {
            let ds: Vec<ExprId> = xs.iter().map(|&x| d(x)).collect();
            g.sum(&ds)
        }
        Node::Mul(xs) => {
            let mut terms = Vec::new();
            for i in 0..xs.len() {
                let di = d(xs[i]);
                if g.as_const(di) == Some(0.0) {
                    continue;
                }
                let mut fs: Vec<ExprId> = Vec::with_capacity(xs.len());
                fs.extend(
                    xs.iter()
                        .enumerate()
                        .filter(|(j, _)| *j != i)
                        .map(|(_, &x)| x),
                );
                fs.push(di);
                terms.push(g.product(&fs));
            }
            g.sum(&terms)
        }
        Node::Pow(b, e) => {
            let db = d(b);
            let de = d(e);
            if g.as_const(de) == Some(0.0) {
                // e * b^(e-1) * b'
                let one = g.one();
                let em1 = g.sub(e, one);
                let p = g.pow(b, em1);
                g.product(&[e, p, db])
            } else {
                // b^e (e' ln b + e b' / b)
                let lnb = g.func(Func::Ln, b);
                let t1 = g.mul(de, lnb);
                let q = g.div(db, b);
                let t2 = g.mul(e, q);
                let s = g.add(t1, t2);
                g.mul(n, s)
            }
        }
        Node::Func(f, a) => {
            let da = d(a);
            if g.as_const(da) == Some(0.0) {
                return g.zero();
            }
            let outer = match f {
                Func::Sin => g.cos(a),
                Func::Cos => {
                    let s = g.sin(a);
                    g.neg(s)
                }
                Func::Tan => {
                    let t2 = g.powi(n, 2);
                    let one = g.one();
                    g.add(one, t2)
                }
                Func::Exp => n,
                Func::Ln => g.powi(a, -1),
                Func::Sqrt => {
                    let inv = g.powi(n, -1);
                    g.scale(0.5, inv)
                }
            };
            g.mul(outer, da)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::eval;
    use crate::parse::parse_expr;

    fn check(src: &str, at: f64) {
        let mut g = Graph::new();
        let e = parse_expr(&mut g, src).unwrap();
        let x = g.symbol_id("x");
        let de = diff(&mut g, e, x);
        let f = |g: &Graph, v: f64| {
            let mut env = vec![0.0; g.symbol_count()];
            env[x.index()] = v;
            eval(g, &[e], &env)[0]
        };
        let h = 1e-6;
        let fd = (f(&g, at + h) - f(&g, at - h)) / (2.0 * h);
        let mut env = vec![0.0; g.symbol_count()];
        env[x.index()] = at;
        let exact = eval(&g, &[de], &env)[0];
        assert!(
            (fd - exact).abs() <= 1e-6 * (1.0 + exact.abs()),
            "{src}: fd {fd} exact {exact}"
        );
    }

    #[test]
    fn table_of_derivatives() {
        for s in [
            "x^3",
            "sin(x)^2",
            "cos(2*x)",
            "tan(x)",
            "exp(-x^2)",
            "ln(1 + x^2)",
            "sqrt(x)",
            "x^x",
            "1/(1 + x)",
            "sin(x)*cos(x)/x",
        ] {
            check(s, 0.7);
        }
    }
}
