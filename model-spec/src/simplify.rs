//! Simplification beyond the canonical forms of the smart constructors: a small table of
//! named, sound rewrite rules applied bottom-up until nothing changes, with an explicit
//! iteration bound and stop reason (in the spirit of egg's `Runner`).
//!
//! The constructors already do constant folding, neutral/absorbing elements, collection of
//! equal terms and factors and the parity rules `sin-neg`, `cos-neg`, `tan-neg`, `ln-exp`.
//! `sin(2a)` is never produced by differentiation and is left as written.

use crate::graph::{ExprId, Func, Graph, Node};
use crate::lagrange::Derivation;
use std::collections::HashMap;

/// A named rewrite rule applied to a freshly rebuilt node.
pub struct Rule {
    /// Name, egg style.
    pub name: &'static str,
    /// What it does, as an identity.
    pub identity: &'static str,
    /// Tries the rule on a node; returns the replacement when it applies.
    pub apply: fn(&mut Graph, ExprId) -> Option<ExprId>,
}

/// The rule table.
pub fn rules() -> Vec<Rule> {
    vec![Rule {
        name: "pythagorean",
        identity: "a*R*sin(t)^2 + b*R*cos(t)^2 = b*R + (a - b)*R*sin(t)^2",
        apply: pythagorean,
    }]
}

/// Why simplification stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// A pass changed nothing.
    Saturated,
    /// The iteration bound was reached first.
    IterationLimit(usize),
}

/// Bounds for [`simplify_all`].
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Maximum number of whole passes.
    pub iterations: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { iterations: 8 }
    }
}

/// Splits a term into (coefficient, non-constant factors).
fn factors_of(g: &mut Graph, t: ExprId) -> (f64, Vec<ExprId>) {
    let (c, rest) = g.split_coeff(t);
    match rest {
        None => (c, vec![]),
        Some(r) => match g.node(r) {
            Node::Mul(fs) => (c, fs.to_vec()),
            _ => (c, vec![r]),
        },
    }
}

/// Argument `a` when `f` is `trig(a)^2`.
fn trig_square(g: &Graph, f: ExprId, which: Func) -> Option<ExprId> {
    match g.node(f) {
        Node::Pow(b, e) if g.as_const(*e) == Some(2.0) => match g.node(*b) {
            Node::Func(h, a) if *h == which => Some(*a),
            _ => None,
        },
        _ => None,
    }
}

fn pythagorean(g: &mut Graph, id: ExprId) -> Option<ExprId> {
    let Node::Add(terms) = g.node(id).clone() else {
        return None;
    };
    let parts: Vec<(f64, Vec<ExprId>)> = terms.iter().map(|&t| factors_of(g, t)).collect();
    for (i, (ci, fi)) in parts.iter().enumerate() {
        for (k, &f) in fi.iter().enumerate() {
            let Some(arg) = trig_square(g, f, Func::Sin) else {
                continue;
            };
            let rest_i: Vec<ExprId> = fi
                .iter()
                .enumerate()
                .filter(|(m, _)| *m != k)
                .map(|(_, &x)| x)
                .collect();
            let ri = g.product(&rest_i);
            for (j, (cj, fj)) in parts.iter().enumerate() {
                if j == i {
                    continue;
                }
                for (m, &h) in fj.iter().enumerate() {
                    if trig_square(g, h, Func::Cos) != Some(arg) {
                        continue;
                    }
                    let rest_j: Vec<ExprId> = fj
                        .iter()
                        .enumerate()
                        .filter(|(x, _)| *x != m)
                        .map(|(_, &x)| x)
                        .collect();
                    let rj = g.product(&rest_j);
                    if ri != rj {
                        continue;
                    }
                    // ci*R*s^2 + cj*R*c^2 = cj*R + (ci - cj)*R*s^2
                    let mut out: Vec<ExprId> = terms
                        .iter()
                        .enumerate()
                        .filter(|(x, _)| *x != i && *x != j)
                        .map(|(_, &t)| t)
                        .collect();
                    out.push(g.scale(*cj, ri));
                    let s2 = f;
                    let t = g.mul(ri, s2);
                    out.push(g.scale(ci - cj, t));
                    return Some(g.sum(&out));
                }
            }
        }
    }
    None
}

/// Rebuilds `roots` bottom-up through the constructors, applying the rule table at every node,
/// until a pass changes nothing or the limit is reached. Returns the new roots.
pub fn simplify_all(g: &mut Graph, roots: &[ExprId], limits: &Limits) -> (Vec<ExprId>, StopReason) {
    let table = rules();
    let mut current = roots.to_vec();
    for _ in 0..limits.iterations {
        let mut memo: HashMap<ExprId, ExprId> = HashMap::new();
        let next: Vec<ExprId> = current
            .iter()
            .map(|&r| {
                g.rebuild(r, &mut memo, &mut |g, node, kids| {
                    let mut id = g.build(node, kids);
                    for rule in &table {
                        if let Some(new) = (rule.apply)(g, id) {
                            id = new;
                        }
                    }
                    id
                })
            })
            .collect();
        if next == current {
            return (next, StopReason::Saturated);
        }
        current = next;
    }
    (current, StopReason::IterationLimit(limits.iterations))
}

/// `(base, exponent)` of a factor; the exponent is a positive number when the factor is a
/// constant power, else the factor itself with exponent 1.
fn base_exp(g: &Graph, f: ExprId) -> (ExprId, f64) {
    match g.node(f) {
        Node::Pow(b, e) => match g.as_const(*e) {
            Some(n) if n > 0.0 && n.fract() == 0.0 => (*b, n),
            _ => (f, 1.0),
        },
        _ => (f, 1.0),
    }
}

/// `c1*F*R1 + c2*F*R2 + ... = F*(c1*R1 + c2*R2 + ...)`: pulls the factors common to every term
/// of a sum out of it (one multiplication by `F` instead of one per term).
fn factor_common(g: &mut Graph, id: ExprId) -> Option<ExprId> {
    let Node::Add(terms) = g.node(id).clone() else {
        return None;
    };
    let parts: Vec<(f64, Vec<ExprId>)> = terms.iter().map(|&t| factors_of(g, t)).collect();
    let mut common: Vec<(ExprId, f64)> = parts[0].1.iter().map(|&f| base_exp(g, f)).collect();
    for (_, fs) in &parts[1..] {
        let here: Vec<(ExprId, f64)> = fs.iter().map(|&f| base_exp(g, f)).collect();
        common = common
            .into_iter()
            .filter_map(|(b, e)| {
                here.iter()
                    .find(|(hb, _)| *hb == b)
                    .map(|(_, he)| (b, e.min(*he)))
            })
            .collect();
        if common.is_empty() {
            return None;
        }
    }
    let inv: Vec<ExprId> = common
        .iter()
        .map(|&(b, e)| {
            let ne = g.constant(-e);
            g.pow(b, ne)
        })
        .collect();
    let reduced: Vec<ExprId> = terms
        .iter()
        .map(|&t| {
            let mut fs = vec![t];
            fs.extend(&inv);
            g.product(&fs)
        })
        .collect();
    let inner = g.sum(&reduced);
    let mut fs: Vec<ExprId> = common
        .iter()
        .map(|&(b, e)| {
            let ce = g.constant(e);
            g.pow(b, ce)
        })
        .collect();
    fs.push(inner);
    Some(g.product(&fs))
}

/// Rebuilds `roots` pulling common factors out of every sum, bottom-up (the last stage of
/// simplification: it trades canonical sums of products for fewer multiplications).
pub fn factor_sums(g: &mut Graph, roots: &[ExprId]) -> Vec<ExprId> {
    let mut memo: HashMap<ExprId, ExprId> = HashMap::new();
    roots
        .iter()
        .map(|&r| {
            g.rebuild(r, &mut memo, &mut |g, node, kids| {
                let id = g.build(node, kids);
                factor_common(g, id).unwrap_or(id)
            })
        })
        .collect()
}

/// Simplifies every output of a derivation in place (the dynamics, the mass matrix, the
/// energies, and the outputs if there are any yet).
pub fn simplify_derivation(g: &mut Graph, der: &mut Derivation) -> StopReason {
    simplify_slots(g, der.outputs_mut())
}

/// Simplifies the outputs `y` and their Jacobians of a derivation in place (what
/// `lagrange::derive_outputs` added after the dynamics were simplified).
pub fn simplify_outputs(g: &mut Graph, der: &mut Derivation) -> StopReason {
    simplify_slots(g, der.output_slots_mut())
}

/// [`simplify_all`], then [`factor_sums`], on the nodes in `slots`, written back.
fn simplify_slots(g: &mut Graph, mut slots: Vec<&mut ExprId>) -> StopReason {
    let roots: Vec<ExprId> = slots.iter().map(|r| **r).collect();
    let (new, stop) = simplify_all(g, &roots, &Limits::default());
    let new = factor_sums(g, &new);
    for (slot, v) in slots.iter_mut().zip(new) {
        **slot = v;
    }
    stop
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::parse_expr;

    macro_rules! simplifies {
        ($($src:expr => $want:expr),* $(,)?) => {
            $({
                let mut g = Graph::new();
                let a = parse_expr(&mut g, $src).unwrap();
                let b = parse_expr(&mut g, $want).unwrap();
                let (r, _) = simplify_all(&mut g, &[a], &Limits::default());
                assert_eq!(r[0], b, "{} should simplify to {}, got {}", $src, $want, crate::parse::print(&g, r[0]));
            })*
        };
    }

    #[test]
    fn rule_table_cases() {
        simplifies! {
            "sin(x)^2 + cos(x)^2" => "1",
            "3*y*sin(x)^2 + 3*y*cos(x)^2 + z" => "3*y + z",
            "a*sin(x)^2 + b*cos(x)^2" => "a*sin(x)^2 + b*cos(x)^2",
            "2*sin(x)^2 + 5*cos(x)^2" => "5 - 3*sin(x)^2",
            "sin(-x)" => "-sin(x)",
            "cos(-2*x)" => "cos(2*x)",
            "x*y/x" => "y",
            "x + x + x" => "3*x",
            "(x*y)^2/x" => "x*y^2",
            "0*sin(x) + 1*x^1" => "x",
            "ln(exp(x + 1))" => "x + 1",
            "sin(2*x)" => "sin(2*x)",
        }
    }

    #[test]
    fn common_factors_leave_sums() {
        let mut g = Graph::new();
        let a = parse_expr(&mut g, "2*x*y^2*z + 3*x*y*w").unwrap();
        let want = parse_expr(&mut g, "x*y*(2*y*z + 3*w)").unwrap();
        assert_eq!(factor_sums(&mut g, &[a])[0], want);
        let b = parse_expr(&mut g, "x + y").unwrap();
        assert_eq!(factor_sums(&mut g, &[b])[0], b);
    }
}
