//! The expression DAG: a hash-consed arena of nodes addressed by [`ExprId`].
//!
//! Invariant (as in egg's `RecExpr`): a node's children always have smaller ids than the node
//! itself, so iterating ids in increasing order visits children before parents. Every node is
//! built through the smart constructors ([`Graph::add`], [`Graph::mul`], [`Graph::pow`], ...),
//! which bring it to a canonical form before looking it up in the memo: constants folded,
//! neutral and absorbing elements dropped, sums and products flattened with their operands
//! sorted, equal terms of a sum collected (`2 x + 3 x = 5 x`) and equal factors of a product
//! collected (`x^2 x^-1 = x`). Two equal canonical subexpressions therefore get the same id by
//! construction: that is most of common-subexpression elimination, for free.

use std::collections::HashMap;

/// Index of a node in a [`Graph`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ExprId(pub(crate) u32);

impl ExprId {
    /// The node's position in the arena.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Index of an interned symbol name in a [`Graph`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SymbolId(pub(crate) u32);

impl SymbolId {
    /// The symbol's position in the graph's symbol table.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Elementary functions of one argument.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Func {
    /// `sin`
    Sin,
    /// `cos`
    Cos,
    /// `tan`
    Tan,
    /// `exp`
    Exp,
    /// natural logarithm `ln`
    Ln,
    /// `sqrt`
    Sqrt,
}

impl Func {
    /// All functions, for parsing and tests.
    pub const ALL: [Func; 6] = [
        Func::Sin,
        Func::Cos,
        Func::Tan,
        Func::Exp,
        Func::Ln,
        Func::Sqrt,
    ];

    /// The name used in spec expressions and in the emitted code.
    pub fn name(self) -> &'static str {
        match self {
            Func::Sin => "sin",
            Func::Cos => "cos",
            Func::Tan => "tan",
            Func::Exp => "exp",
            Func::Ln => "ln",
            Func::Sqrt => "sqrt",
        }
    }

    /// Looks a function up by the name written in a spec (`log` is accepted for `ln`).
    pub fn from_name(name: &str) -> Option<Func> {
        match name {
            "log" => Some(Func::Ln),
            _ => Func::ALL.into_iter().find(|f| f.name() == name),
        }
    }

    /// Evaluates the function.
    pub fn apply(self, x: f64) -> f64 {
        match self {
            Func::Sin => x.sin(),
            Func::Cos => x.cos(),
            Func::Tan => x.tan(),
            Func::Exp => x.exp(),
            Func::Ln => x.ln(),
            Func::Sqrt => x.sqrt(),
        }
    }
}

/// One node of the DAG. Children are [`ExprId`]s of earlier nodes.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Node {
    /// A finite constant, stored by its bit pattern (`-0.0` is stored as `0.0`) so that
    /// `Eq` and `Hash` are sound.
    Const(u64),
    /// A named symbol (coordinate, velocity, input, parameter).
    Sym(SymbolId),
    /// A sum of at least two terms, sorted by id; at most one of them is a constant.
    Add(Box<[ExprId]>),
    /// A product of at least two factors. A constant coefficient, if any, comes first; the other
    /// factors are sorted by id and have pairwise different bases.
    Mul(Box<[ExprId]>),
    /// `base ^ exponent`.
    Pow(ExprId, ExprId),
    /// An elementary function of one argument.
    Func(Func, ExprId),
}

impl Node {
    /// Calls `f` on every child, in order (including both operands of `Pow`).
    pub fn for_each_child(&self, mut f: impl FnMut(ExprId)) {
        match self {
            Node::Const(_) | Node::Sym(_) => {}
            Node::Add(xs) | Node::Mul(xs) => xs.iter().for_each(|&x| f(x)),
            Node::Pow(b, e) => {
                f(*b);
                f(*e);
            }
            Node::Func(_, a) => f(*a),
        }
    }
}

fn const_bits(v: f64) -> u64 {
    if v == 0.0 {
        0.0f64.to_bits()
    } else {
        v.to_bits()
    }
}

/// The arena of hash-consed nodes plus the symbol table.
#[derive(Clone, Debug, Default)]
pub struct Graph {
    nodes: Vec<Node>,
    memo: HashMap<Node, ExprId>,
    symbols: Vec<String>,
    symbol_ids: HashMap<String, SymbolId>,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of nodes in the arena.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// True when the arena holds no node.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// The node behind an id.
    pub fn node(&self, id: ExprId) -> &Node {
        &self.nodes[id.index()]
    }

    /// Checks the arena invariant: every child id is smaller than its parent's.
    pub fn is_dag(&self) -> bool {
        self.nodes.iter().enumerate().all(|(i, n)| {
            let mut ok = true;
            n.for_each_child(|c| ok &= c.index() < i);
            ok
        })
    }

    /// Interns a symbol name.
    pub fn symbol_id(&mut self, name: &str) -> SymbolId {
        if let Some(&s) = self.symbol_ids.get(name) {
            return s;
        }
        let s = SymbolId(self.symbols.len() as u32);
        self.symbols.push(name.to_string());
        self.symbol_ids.insert(name.to_string(), s);
        s
    }

    /// Looks up an already interned symbol.
    pub fn find_symbol(&self, name: &str) -> Option<SymbolId> {
        self.symbol_ids.get(name).copied()
    }

    /// A symbol's name.
    pub fn symbol_name(&self, s: SymbolId) -> &str {
        &self.symbols[s.index()]
    }

    /// Number of interned symbols.
    pub fn symbol_count(&self) -> usize {
        self.symbols.len()
    }

    fn intern(&mut self, node: Node) -> ExprId {
        if let Some(&id) = self.memo.get(&node) {
            return id;
        }
        let id = ExprId(self.nodes.len() as u32);
        debug_assert!({
            let mut ok = true;
            node.for_each_child(|c| ok &= c < id);
            ok
        });
        self.nodes.push(node.clone());
        self.memo.insert(node, id);
        id
    }

    /// A constant. Non-finite values are allowed (they come from folding e.g. `1/0`) but are
    /// never produced by valid specs: the spec checker rejects them.
    pub fn constant(&mut self, v: f64) -> ExprId {
        self.intern(Node::Const(const_bits(v)))
    }

    /// A symbol node by name.
    pub fn sym(&mut self, name: &str) -> ExprId {
        let s = self.symbol_id(name);
        self.intern(Node::Sym(s))
    }

    /// A symbol node by id.
    pub fn sym_id(&mut self, s: SymbolId) -> ExprId {
        self.intern(Node::Sym(s))
    }

    /// The value of a constant node, if it is one.
    pub fn as_const(&self, id: ExprId) -> Option<f64> {
        match self.node(id) {
            Node::Const(bits) => Some(f64::from_bits(*bits)),
            _ => None,
        }
    }

    /// `0`
    pub fn zero(&mut self) -> ExprId {
        self.constant(0.0)
    }

    /// `1`
    pub fn one(&mut self) -> ExprId {
        self.constant(1.0)
    }

    /// Splits a term into `coefficient * rest` (rest is `None` for a pure constant).
    pub fn split_coeff(&mut self, id: ExprId) -> (f64, Option<ExprId>) {
        match self.node(id).clone() {
            Node::Const(b) => (f64::from_bits(b), None),
            Node::Mul(fs) => match self.as_const(fs[0]) {
                Some(c) => {
                    let rest = if fs.len() == 2 {
                        fs[1]
                    } else {
                        self.intern(Node::Mul(fs[1..].into()))
                    };
                    (c, Some(rest))
                }
                None => (1.0, Some(id)),
            },
            _ => (1.0, Some(id)),
        }
    }

    /// `a + b`
    pub fn add(&mut self, a: ExprId, b: ExprId) -> ExprId {
        self.sum(&[a, b])
    }

    /// `a - b`
    pub fn sub(&mut self, a: ExprId, b: ExprId) -> ExprId {
        let nb = self.neg(b);
        self.sum(&[a, nb])
    }

    /// `-a`
    pub fn neg(&mut self, a: ExprId) -> ExprId {
        let m1 = self.constant(-1.0);
        self.product(&[m1, a])
    }

    /// `a * b`
    pub fn mul(&mut self, a: ExprId, b: ExprId) -> ExprId {
        self.product(&[a, b])
    }

    /// `a / b`
    pub fn div(&mut self, a: ExprId, b: ExprId) -> ExprId {
        let inv = self.powi(b, -1);
        self.product(&[a, inv])
    }

    /// `c * a` for a numeric coefficient.
    pub fn scale(&mut self, c: f64, a: ExprId) -> ExprId {
        let c = self.constant(c);
        self.product(&[c, a])
    }

    /// `a ^ n` for an integer `n`.
    pub fn powi(&mut self, a: ExprId, n: i32) -> ExprId {
        let e = self.constant(n as f64);
        self.pow(a, e)
    }

    /// The canonical sum of `terms`: flattened, equal terms collected, zero terms dropped, one
    /// constant term at most, sorted by id.
    pub fn sum(&mut self, terms: &[ExprId]) -> ExprId {
        let mut flat = Vec::with_capacity(terms.len());
        for &t in terms {
            match self.node(t) {
                Node::Add(xs) => flat.extend_from_slice(xs),
                _ => flat.push(t),
            }
        }
        let mut constant = 0.0;
        // (rest, coefficient), merged by rest.
        let mut collected: Vec<(ExprId, f64)> = Vec::with_capacity(flat.len());
        for t in flat {
            match self.split_coeff(t) {
                (c, None) => constant += c,
                (c, Some(rest)) => match collected.iter_mut().find(|(r, _)| *r == rest) {
                    Some(entry) => entry.1 += c,
                    None => collected.push((rest, c)),
                },
            }
        }
        let mut out: Vec<ExprId> = Vec::with_capacity(collected.len() + 1);
        for (rest, c) in collected {
            if c != 0.0 {
                out.push(if c == 1.0 { rest } else { self.scale(c, rest) });
            }
        }
        if constant != 0.0 || !constant.is_finite() {
            out.push(self.constant(constant));
        }
        out.sort_unstable();
        match out.len() {
            0 => self.zero(),
            1 => out[0],
            _ => self.intern(Node::Add(out.into())),
        }
    }

    /// The canonical product of `factors`: flattened, constants folded into one leading
    /// coefficient, equal bases collected by adding their exponents, sorted by id.
    pub fn product(&mut self, factors: &[ExprId]) -> ExprId {
        let mut flat = Vec::with_capacity(factors.len());
        for &f in factors {
            match self.node(f) {
                Node::Mul(xs) => flat.extend_from_slice(xs),
                _ => flat.push(f),
            }
        }
        let mut coeff = 1.0;
        // (base, exponent); exponent is a constant node when numeric, merged by base.
        let mut bases: Vec<(ExprId, ExprId)> = Vec::with_capacity(flat.len());
        for f in flat {
            if let Some(c) = self.as_const(f) {
                coeff *= c;
                continue;
            }
            let (base, exp) = match self.node(f) {
                Node::Pow(b, e) if self.as_const(*e).is_some() => (*b, *e),
                _ => (f, self.one()),
            };
            match bases.iter().position(|(b, _)| *b == base) {
                Some(i) => {
                    let e0 = bases[i].1;
                    bases[i].1 = self.add(e0, exp);
                }
                None => bases.push((base, exp)),
            }
        }
        if coeff == 0.0 {
            return self.zero();
        }
        let mut out: Vec<ExprId> = Vec::with_capacity(bases.len() + 1);
        for (b, e) in bases {
            let p = self.pow(b, e);
            match self.as_const(p) {
                Some(c) => coeff *= c,
                None => match self.node(p) {
                    // A power of a product distributes into more factors: keep it flat.
                    Node::Mul(xs) => {
                        let xs = xs.clone();
                        for &x in xs.iter() {
                            match self.as_const(x) {
                                Some(c) => coeff *= c,
                                None => out.push(x),
                            }
                        }
                    }
                    _ => out.push(p),
                },
            }
        }
        out.sort_unstable();
        if out.is_empty() {
            return self.constant(coeff);
        }
        if coeff == 1.0 && out.len() == 1 {
            return out[0];
        }
        // Merging after distribution may have produced repeated bases: re-run once if so.
        let mut seen = std::collections::HashSet::new();
        let repeated = out.iter().any(|&x| {
            let base = match self.node(x) {
                Node::Pow(b, e) if self.as_const(*e).is_some() => *b,
                _ => x,
            };
            !seen.insert(base)
        });
        if repeated {
            let c = self.constant(coeff);
            let mut again = vec![c];
            again.extend(out);
            return self.product(&again);
        }
        if coeff != 1.0 {
            out.insert(0, self.constant(coeff));
        }
        self.intern(Node::Mul(out.into()))
    }

    /// `base ^ exponent`, canonical: `x^0 = 1`, `x^1 = x`, constants folded, `(x^a)^n = x^(a n)`
    /// and `(x y)^n = x^n y^n` for integer `n`.
    pub fn pow(&mut self, base: ExprId, exponent: ExprId) -> ExprId {
        let e = self.as_const(exponent);
        if e == Some(0.0) {
            return self.one();
        }
        if e == Some(1.0) {
            return base;
        }
        if let (Some(b), Some(e)) = (self.as_const(base), e) {
            let v = if e.fract() == 0.0 && e.abs() <= i32::MAX as f64 {
                b.powi(e as i32)
            } else {
                b.powf(e)
            };
            if v.is_finite() {
                return self.constant(v);
            }
        }
        if let Some(n) = e.filter(|e| e.fract() == 0.0) {
            match self.node(base).clone() {
                Node::Pow(b, inner) => {
                    if let Some(a) = self.as_const(inner) {
                        let ne = self.constant(a * n);
                        return self.pow(b, ne);
                    }
                }
                Node::Mul(fs) => {
                    let parts: Vec<ExprId> = fs.iter().map(|&f| self.pow(f, exponent)).collect();
                    return self.product(&parts);
                }
                _ => {}
            }
        }
        self.intern(Node::Pow(base, exponent))
    }

    /// An elementary function, with the sound rewrites done at construction: constants folded,
    /// `sin(-x) = -sin(x)`, `cos(-x) = cos(x)`, `tan(-x) = -tan(x)`, `ln(exp(x)) = x`.
    pub fn func(&mut self, f: Func, a: ExprId) -> ExprId {
        if let Some(c) = self.as_const(a) {
            let v = f.apply(c);
            if v.is_finite() {
                return self.constant(v);
            }
        }
        let (c, rest) = self.split_coeff(a);
        if c < 0.0 {
            if let Some(rest) = rest {
                let pos = self.scale(-c, rest);
                match f {
                    Func::Sin | Func::Tan => {
                        let inner = self.func(f, pos);
                        return self.neg(inner);
                    }
                    Func::Cos => return self.func(f, pos),
                    _ => {}
                }
            }
        }
        if f == Func::Ln {
            if let Node::Func(Func::Exp, x) = self.node(a) {
                return *x;
            }
        }
        self.intern(Node::Func(f, a))
    }

    /// `sin(a)`
    pub fn sin(&mut self, a: ExprId) -> ExprId {
        self.func(Func::Sin, a)
    }

    /// `cos(a)`
    pub fn cos(&mut self, a: ExprId) -> ExprId {
        self.func(Func::Cos, a)
    }

    /// Rebuilds `id` through the smart constructors with every symbol in `map` replaced by the
    /// given expression (used to fold parameters into constants and to expand derived
    /// parameters). `memo` caches results across calls that share the same map.
    pub fn substitute(
        &mut self,
        id: ExprId,
        map: &HashMap<SymbolId, ExprId>,
        memo: &mut HashMap<ExprId, ExprId>,
    ) -> ExprId {
        self.rebuild(id, memo, &mut |g, node, kids| match node {
            Node::Sym(s) => map.get(s).copied().unwrap_or_else(|| g.sym_id(*s)),
            _ => g.build(node, kids),
        })
    }

    /// Rebuilds node `node` (whose children have been mapped to `kids`) through the smart
    /// constructors.
    pub fn build(&mut self, node: &Node, kids: &[ExprId]) -> ExprId {
        match node {
            Node::Const(b) => self.constant(f64::from_bits(*b)),
            Node::Sym(s) => self.sym_id(*s),
            Node::Add(_) => self.sum(kids),
            Node::Mul(_) => self.product(kids),
            Node::Pow(_, _) => self.pow(kids[0], kids[1]),
            Node::Func(f, _) => self.func(*f, kids[0]),
        }
    }

    /// Post-order rebuild of `id` with `f` deciding each node's image from its mapped children.
    /// Iterative (no recursion), so deep expressions cannot overflow the stack.
    pub fn rebuild(
        &mut self,
        id: ExprId,
        memo: &mut HashMap<ExprId, ExprId>,
        f: &mut dyn FnMut(&mut Graph, &Node, &[ExprId]) -> ExprId,
    ) -> ExprId {
        if let Some(&r) = memo.get(&id) {
            return r;
        }
        let mut stack: Vec<(ExprId, bool)> = vec![(id, false)];
        while let Some((n, expanded)) = stack.pop() {
            if memo.contains_key(&n) {
                continue;
            }
            let node = self.node(n).clone();
            if !expanded {
                stack.push((n, true));
                node.for_each_child(|c| {
                    if !memo.contains_key(&c) {
                        stack.push((c, false));
                    }
                });
            } else {
                let mut kids = Vec::new();
                node.for_each_child(|c| kids.push(memo[&c]));
                let r = f(self, &node, &kids);
                memo.insert(n, r);
            }
        }
        memo[&id]
    }

    /// Ids of all nodes reachable from `roots`, in increasing order (children first).
    pub fn reachable(&self, roots: &[ExprId]) -> Vec<ExprId> {
        let mut mark = vec![false; self.nodes.len()];
        let mut stack: Vec<ExprId> = roots.to_vec();
        while let Some(n) = stack.pop() {
            if std::mem::replace(&mut mark[n.index()], true) {
                continue;
            }
            self.node(n).for_each_child(|c| {
                if !mark[c.index()] {
                    stack.push(c)
                }
            });
        }
        mark.iter()
            .enumerate()
            .filter(|(_, &m)| m)
            .map(|(i, _)| ExprId(i as u32))
            .collect()
    }

    /// The depth of `id`: 1 for a leaf, 1 + the deepest child otherwise (iterative).
    pub fn depth(&self, id: ExprId) -> usize {
        let order = self.reachable(&[id]);
        let mut depth: std::collections::HashMap<ExprId, usize> =
            std::collections::HashMap::with_capacity(order.len());
        for &n in &order {
            let mut d = 0;
            self.node(n).for_each_child(|c| d = d.max(depth[&c]));
            depth.insert(n, d + 1);
        }
        depth[&id]
    }

    /// True when `id` depends on symbol `s`.
    pub fn depends_on(&self, id: ExprId, s: SymbolId) -> bool {
        self.reachable(&[id])
            .iter()
            .any(|&n| matches!(self.node(n), Node::Sym(t) if *t == s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_consing_gives_equal_ids() {
        let mut g = Graph::new();
        let x = g.sym("x");
        let y = g.sym("y");
        let a = g.add(x, y);
        let b = g.add(y, x);
        assert_eq!(a, b);
        let s1 = g.sin(a);
        let s2 = g.sin(b);
        assert_eq!(s1, s2);
        assert!(g.is_dag());
    }

    #[test]
    fn collects_terms_and_factors() {
        let mut g = Graph::new();
        let x = g.sym("x");
        let two_x = g.scale(2.0, x);
        let three_x = g.scale(3.0, x);
        let s = g.add(two_x, three_x);
        let five_x = g.scale(5.0, x);
        assert_eq!(s, five_x);
        let x2 = g.powi(x, 2);
        let xinv = g.powi(x, -1);
        assert_eq!(g.mul(x2, xinv), x);
        let d = g.sub(x, x);
        assert_eq!(g.as_const(d), Some(0.0));
        let q = g.div(x, x);
        assert_eq!(g.as_const(q), Some(1.0));
    }

    #[test]
    fn neutral_and_absorbing() {
        let mut g = Graph::new();
        let x = g.sym("x");
        let z = g.zero();
        let o = g.one();
        assert_eq!(g.add(x, z), x);
        assert_eq!(g.mul(x, o), x);
        assert_eq!(g.mul(x, z), z);
        assert_eq!(g.pow(x, o), x);
        assert_eq!(g.pow(x, z), o);
    }

    #[test]
    fn trig_parity() {
        let mut g = Graph::new();
        let x = g.sym("x");
        let nx = g.neg(x);
        let s = g.sin(nx);
        let sx = g.sin(x);
        assert_eq!(s, g.neg(sx));
        let c = g.cos(nx);
        assert_eq!(c, g.cos(x));
    }

    #[test]
    fn power_of_product_distributes() {
        let mut g = Graph::new();
        let x = g.sym("x");
        let y = g.sym("y");
        let xy = g.mul(x, y);
        let sq = g.powi(xy, 2);
        let x2 = g.powi(x, 2);
        let y2 = g.powi(y, 2);
        assert_eq!(sq, g.mul(x2, y2));
        let xyinv = g.powi(xy, -1);
        let r = g.mul(sq, xyinv);
        assert_eq!(r, xy);
    }
}
