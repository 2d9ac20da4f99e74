//! Common-subexpression elimination and scheduling: which nodes of a set of outputs get a
//! `let` of their own, in which order, under which name.
//!
//! Hash-consing already made every repeated subexpression one node; scheduling decides how to
//! print them. A node gets a `let` when it is used more than once (a common subexpression),
//! when it is an output, or when inlining it would make a line too long to read; everything
//! else is inlined into its single user. Names come from the spec where they can
//! (`sin_theta1`, `theta1_dot_sq`), otherwise `t<k>` in order of appearance. Order is by node
//! id, which is a topological order (children first), so the body is one forward pass.

use crate::graph::{ExprId, Func, Graph, Node};

/// Inlined subexpressions larger than this many operations get a `let` of their own.
const INLINE_LIMIT: usize = 6;

/// The plan for printing one function's outputs.
#[derive(Clone, Debug)]
pub struct Schedule {
    /// Nodes with a `let`, in emission order.
    pub bound: Vec<ExprId>,
    /// Name per node id (only for bound nodes and symbols).
    names: Vec<Option<String>>,
    /// Number of parents (plus output references) per node id.
    pub uses: Vec<u32>,
    /// The outputs.
    pub roots: Vec<ExprId>,
}

impl Schedule {
    /// The name a node is referred to by, if it is bound or a symbol.
    pub fn name(&self, id: ExprId) -> Option<&str> {
        self.names[id.index()].as_deref()
    }

    /// True when the node has a `let` (or is a symbol bound from the arguments).
    pub fn is_named(&self, id: ExprId) -> bool {
        self.names[id.index()].is_some()
    }
}

/// Operations a node costs on its own (adds, multiplies, divisions, function calls), as the
/// emitter prints it.
pub fn own_ops(g: &Graph, id: ExprId) -> usize {
    match g.node(id) {
        Node::Const(_) | Node::Sym(_) => 0,
        Node::Add(xs) | Node::Mul(xs) => xs.len() - 1,
        Node::Pow(_, e) => match g.as_const(*e) {
            Some(n) if n.fract() == 0.0 => {
                (n.abs() as usize).saturating_sub(1) + usize::from(n < 0.0)
            }
            _ => 1,
        },
        Node::Func(_, _) => 1,
    }
}

/// Operation counts of a set of outputs: as a tree (every use recomputed, as if there were no
/// common-subexpression elimination) and as the DAG the emitter prints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OpCount {
    /// Without sharing.
    pub tree: u128,
    /// With sharing.
    pub dag: u128,
}

/// Counts operations of `roots` with and without sharing.
pub fn op_count(g: &Graph, roots: &[ExprId]) -> OpCount {
    let order = g.reachable(roots);
    let mut tree = vec![0u128; g.len()];
    let mut dag = 0u128;
    for &n in &order {
        let own = own_ops(g, n) as u128;
        let mut t = own;
        g.node(n)
            .for_each_child(|c| t = t.saturating_add(tree[c.index()]));
        tree[n.index()] = t;
        dag += own;
    }
    OpCount {
        tree: roots
            .iter()
            .fold(0u128, |a, r| a.saturating_add(tree[r.index()])),
        dag,
    }
}

fn sym_name(g: &Graph, id: ExprId) -> Option<&str> {
    match g.node(id) {
        Node::Sym(s) => Some(g.symbol_name(*s)),
        _ => None,
    }
}

fn spec_name(g: &Graph, id: ExprId) -> Option<String> {
    match g.node(id) {
        Node::Func(f, a) => sym_name(g, *a).map(|s| format!("{}_{s}", f.name())),
        Node::Pow(b, e) => {
            let n = g.as_const(*e)?;
            let base = match g.node(*b) {
                Node::Sym(_) => sym_name(g, *b)?.to_string(),
                Node::Func(f @ (Func::Sin | Func::Cos), a) => {
                    format!("{}_{}", f.name(), sym_name(g, *a)?)
                }
                _ => return None,
            };
            match n {
                2.0 => Some(format!("{base}_sq")),
                3.0 => Some(format!("{base}_cube")),
                -1.0 => Some(format!("inv_{base}")),
                _ => None,
            }
        }
        _ => None,
    }
}

/// Plans the printing of `roots`.
pub fn schedule(g: &Graph, roots: &[ExprId]) -> Schedule {
    schedule_named(g, roots, &[])
}

/// Plans the printing of `roots`, giving the nodes in `preferred` the names beside them when
/// they get a `let` (a name that is a symbol's, or given twice, is not used).
pub fn schedule_named(g: &Graph, roots: &[ExprId], preferred: &[(ExprId, String)]) -> Schedule {
    let order = g.reachable(roots);
    let mut uses = vec![0u32; g.len()];
    for &n in &order {
        g.node(n).for_each_child(|c| uses[c.index()] += 1);
    }
    for r in roots {
        uses[r.index()] += 1;
    }
    let mut names: Vec<Option<String>> = vec![None; g.len()];
    let mut size = vec![0usize; g.len()];
    let mut bound = Vec::new();
    let mut counter = 0usize;
    let mut taken: std::collections::HashSet<String> = (0..g.symbol_count())
        .map(|i| g.symbol_name(crate::graph::SymbolId(i as u32)).to_string())
        .collect();
    let mut wanted: std::collections::HashMap<ExprId, String> = std::collections::HashMap::new();
    for (id, name) in preferred {
        if !taken.contains(name) && !wanted.contains_key(id) {
            taken.insert(name.clone());
            wanted.insert(*id, name.clone());
        }
    }
    for &n in &order {
        match g.node(n) {
            Node::Sym(s) => {
                names[n.index()] = Some(g.symbol_name(*s).to_string());
                taken.insert(g.symbol_name(*s).to_string());
                continue;
            }
            Node::Const(_) => continue,
            _ => {}
        }
        let mut s = own_ops(g, n);
        g.node(n).for_each_child(|c| {
            if names[c.index()].is_none() {
                s += size[c.index()]
            }
        });
        let is_root = roots.contains(&n);
        let shared = uses[n.index()] >= 2;
        if shared || is_root || s > INLINE_LIMIT {
            let name = match (wanted.remove(&n), spec_name(g, n)) {
                (Some(nm), _) => nm,
                (None, Some(nm)) if !taken.contains(&nm) => nm,
                (None, _) => loop {
                    let nm = format!("t{counter}");
                    counter += 1;
                    if !taken.contains(&nm) {
                        break nm;
                    }
                },
            };
            taken.insert(name.clone());
            names[n.index()] = Some(name);
            bound.push(n);
            size[n.index()] = 0;
        } else {
            size[n.index()] = s;
        }
    }
    Schedule {
        bound,
        names,
        uses,
        roots: roots.to_vec(),
    }
}
