//! The parse stage: a spec's expression strings (derived parameters, energies, damping,
//! outputs) become syntax trees with their names resolved ([`parse_spec`]), once, with every
//! error placed in the file; the derivation builds the trees into the graph ([`Tree::lower`]).
//! Also: printing of graph nodes back to strings that parse to the same node.
//!
//! Grammar (usual precedence; `^` and `**` are right-associative and bind tighter than unary
//! minus, so `-x^2 = -(x^2)`):
//!
//! ```text
//! expr   := term (("+" | "-") term)*
//! term   := unary (("*" | "/") unary)*
//! unary  := "-" unary | "+" unary | power
//! power  := atom (("^" | "**") unary)?
//! atom   := number | name | name "(" expr ")" | "(" expr ")"
//! ```
//!
//! Functions: `sin cos tan exp ln (log) sqrt`; constant `pi`.

use crate::graph::{ExprId, Func, Graph, Node};
use crate::spec::{Located, Spec, SpecError, SpecErrors};
use std::collections::HashMap;
use std::fmt::Write;

/// A parse error at a byte offset of the expression string.
#[derive(Clone, Debug, PartialEq)]
pub struct ParseError {
    /// Byte offset in the expression string.
    pub offset: usize,
    /// What is wrong.
    pub message: String,
}

/// Turns an identifier at a byte offset into a name of type `N`, or refuses it.
pub type Resolver<'a, N> = dyn FnMut(&str, usize) -> Result<N, ParseError> + 'a;

/// How deeply parentheses, function calls, unary signs and powers may nest in one expression.
/// The parser is recursive; the limit keeps it (and the later passes over the expression) far
/// from the end of the stack. Hand-written energies nest a few levels deep.
pub const MAX_NESTING: usize = 200;

/// A binary operator of a [`Tree::Chain`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `+`
    Add,
    /// `-`
    Sub,
    /// `*`
    Mul,
    /// `/`
    Div,
}

/// A parsed expression with its names resolved to `N`. [`Tree::lower`] builds it into graph
/// nodes with exactly the constructor calls, in the same order, that parsing straight into the
/// graph would make, so one tree can be built several times (with parameters as constants or
/// as symbols) and always gives the nodes of the text.
#[derive(Clone, Debug, PartialEq)]
pub enum Tree<N> {
    /// A finite number (or `pi`).
    Number(f64),
    /// A resolved name.
    Name(N),
    /// `-a`.
    Neg(Box<Tree<N>>),
    /// `a op b op c ...`, folded from the left (a sum or a product, kept flat so that long sums
    /// do not nest).
    Chain(Box<Tree<N>>, Vec<(Op, Tree<N>)>),
    /// `a ^ b`.
    Pow(Box<Tree<N>>, Box<Tree<N>>),
    /// `f(a)`.
    Call(Func, Box<Tree<N>>),
}

impl<N> Tree<N> {
    /// Builds the tree into `g`, each name through `leaf`.
    pub fn lower(&self, g: &mut Graph, leaf: &mut dyn FnMut(&mut Graph, &N) -> ExprId) -> ExprId {
        match self {
            Tree::Number(v) => g.constant(*v),
            Tree::Name(n) => leaf(g, n),
            Tree::Neg(a) => {
                let a = a.lower(g, leaf);
                g.neg(a)
            }
            Tree::Chain(first, rest) => {
                let mut acc = first.lower(g, leaf);
                for (op, t) in rest {
                    let t = t.lower(g, leaf);
                    acc = match op {
                        Op::Add => g.add(acc, t),
                        Op::Sub => g.sub(acc, t),
                        Op::Mul => g.mul(acc, t),
                        Op::Div => g.div(acc, t),
                    };
                }
                acc
            }
            Tree::Pow(b, e) => {
                let b = b.lower(g, leaf);
                let e = e.lower(g, leaf);
                g.pow(b, e)
            }
            Tree::Call(f, a) => {
                let a = a.lower(g, leaf);
                g.func(*f, a)
            }
        }
    }
}

struct Parser<'s, 'r, 'a, N> {
    src: &'s str,
    pos: usize,
    depth: usize,
    resolve: &'r mut Resolver<'a, N>,
}

/// Parses `src` into a tree, resolving each identifier through `resolve` (in text order; the
/// first error ends the parse).
pub fn parse_tree<N>(src: &str, resolve: &mut Resolver<'_, N>) -> Result<Tree<N>, ParseError> {
    let mut p = Parser {
        src,
        pos: 0,
        depth: 0,
        resolve,
    };
    p.skip_ws();
    if p.pos == src.len() {
        return Err(p.err("empty expression"));
    }
    let e = p.expr()?;
    p.skip_ws();
    if p.pos < src.len() {
        return Err(p.err(&format!(
            "unexpected `{}` after a complete expression",
            p.peek_char().unwrap_or(' ')
        )));
    }
    Ok(e)
}

/// Parses `src` into `g`, taking every identifier as a symbol of that name.
pub fn parse_expr(g: &mut Graph, src: &str) -> Result<ExprId, ParseError> {
    let tree = parse_tree(src, &mut |name, _| Ok(name.to_string()))?;
    Ok(tree.lower(g, &mut |g, name: &String| g.sym(name)))
}

/// `first (op next)*` as one node (`first` alone when there is no operator).
fn chain<N>(first: Tree<N>, rest: Vec<(Op, Tree<N>)>) -> Tree<N> {
    if rest.is_empty() {
        first
    } else {
        Tree::Chain(Box::new(first), rest)
    }
}

impl<N> Parser<'_, '_, '_, N> {
    fn err(&self, message: &str) -> ParseError {
        ParseError {
            offset: self.pos,
            message: message.to_string(),
        }
    }

    fn peek_char(&self) -> Option<char> {
        self.src[self.pos..].chars().next()
    }

    fn skip_ws(&mut self) {
        while let Some(c) = self.peek_char() {
            if c.is_whitespace() {
                self.pos += c.len_utf8();
            } else {
                break;
            }
        }
    }

    fn eat(&mut self, tok: &str) -> bool {
        self.skip_ws();
        if self.src[self.pos..].starts_with(tok) {
            self.pos += tok.len();
            true
        } else {
            false
        }
    }

    fn expr(&mut self) -> Result<Tree<N>, ParseError> {
        let first = self.term()?;
        let mut rest = Vec::new();
        loop {
            let op = if self.eat("+") {
                Op::Add
            } else if self.eat("-") {
                Op::Sub
            } else {
                return Ok(chain(first, rest));
            };
            rest.push((op, self.term()?));
        }
    }

    fn term(&mut self) -> Result<Tree<N>, ParseError> {
        let first = self.unary()?;
        let mut rest = Vec::new();
        loop {
            self.skip_ws();
            if self.src[self.pos..].starts_with("**") {
                return Ok(chain(first, rest));
            }
            let op = if self.eat("*") {
                Op::Mul
            } else if self.eat("/") {
                Op::Div
            } else {
                return Ok(chain(first, rest));
            };
            rest.push((op, self.unary()?));
        }
    }

    fn unary(&mut self) -> Result<Tree<N>, ParseError> {
        // Every level of nesting (a parenthesis, a function's argument, a sign, an exponent)
        // passes here.
        self.depth += 1;
        if self.depth > MAX_NESTING {
            self.skip_ws();
            return Err(self.err(&format!(
                "the expression nests more than {MAX_NESTING} levels deep (parentheses, \
                 function calls, signs and powers)"
            )));
        }
        let r = self.unary_inner();
        self.depth -= 1;
        r
    }

    fn unary_inner(&mut self) -> Result<Tree<N>, ParseError> {
        if self.eat("-") {
            Ok(Tree::Neg(Box::new(self.unary()?)))
        } else if self.eat("+") {
            self.unary()
        } else {
            self.power()
        }
    }

    fn power(&mut self) -> Result<Tree<N>, ParseError> {
        let base = self.atom()?;
        if self.eat("^") || self.eat("**") {
            let e = self.unary()?;
            Ok(Tree::Pow(Box::new(base), Box::new(e)))
        } else {
            Ok(base)
        }
    }

    fn atom(&mut self) -> Result<Tree<N>, ParseError> {
        self.skip_ws();
        let start = self.pos;
        let Some(c) = self.peek_char() else {
            return Err(self.err("expected a number, a name or `(` but the expression ended"));
        };
        if c == '(' {
            self.pos += 1;
            let e = self.expr()?;
            if !self.eat(")") {
                return Err(self.err("expected `)`"));
            }
            return Ok(e);
        }
        if c.is_ascii_digit() || c == '.' {
            return self.number(start);
        }
        if c.is_alphabetic() || c == '_' {
            let len: usize = self.src[start..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .map(char::len_utf8)
                .sum();
            let name = &self.src[start..start + len];
            self.pos += len;
            if let Some(f) = Func::from_name(name) {
                if !self.eat("(") {
                    return Err(self.err(&format!("expected `(` after function `{name}`")));
                }
                let a = self.expr()?;
                if !self.eat(")") {
                    return Err(self.err(&format!("expected `)` closing `{name}(`")));
                }
                return Ok(Tree::Call(f, Box::new(a)));
            }
            if name == "pi" {
                return Ok(Tree::Number(std::f64::consts::PI));
            }
            return (self.resolve)(name, start).map(Tree::Name);
        }
        Err(self.err(&format!("unexpected `{c}`")))
    }

    fn number(&mut self, start: usize) -> Result<Tree<N>, ParseError> {
        let bytes = self.src.as_bytes();
        let mut end = start;
        while end < bytes.len() && (bytes[end].is_ascii_digit() || bytes[end] == b'.') {
            end += 1;
        }
        if end < bytes.len() && (bytes[end] == b'e' || bytes[end] == b'E') {
            let mut k = end + 1;
            if k < bytes.len() && (bytes[k] == b'+' || bytes[k] == b'-') {
                k += 1;
            }
            if k < bytes.len() && bytes[k].is_ascii_digit() {
                while k < bytes.len() && bytes[k].is_ascii_digit() {
                    k += 1;
                }
                end = k;
            }
        }
        let text = &self.src[start..end];
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => {
                self.pos = end;
                Ok(Tree::Number(v))
            }
            _ => Err(ParseError {
                offset: start,
                message: format!("`{text}` is not a finite number"),
            }),
        }
    }
}

/// What a name in one of a spec's expressions refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Symbol {
    /// `spec.parameters[i]` (a parameter given by value).
    Parameter(usize),
    /// `spec.derived[i]` (a parameter given by an expression).
    Derived(usize),
    /// `spec.coordinates[i]`.
    Coordinate(usize),
    /// The velocity of `spec.coordinates[i]`.
    Velocity(usize),
    /// `spec.inputs[i]`.
    Input(usize),
}

/// One of a spec's expressions, parsed, its names resolved.
pub type Expr = Tree<Symbol>;

/// Which symbols an expression may use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scope {
    /// Parameters only (derived parameters may use the ones declared before them).
    Parameters,
    /// Parameters and coordinates (potential energy, damping).
    Configuration,
    /// Parameters, coordinates and velocities (kinetic energy).
    State,
    /// Parameters, coordinates, velocities and inputs (outputs `y(q, q_dot, u)`).
    Output,
}

/// A spec with every expression parsed, once: what the derivation reads.
#[derive(Clone, Debug)]
pub struct Parsed {
    /// The checked spec.
    pub spec: Spec,
    /// The derived parameters' expressions, in `spec.derived` order.
    pub derived: Vec<Expr>,
    /// `T(q, q_dot)`.
    pub kinetic: Expr,
    /// `V(q)`.
    pub potential: Expr,
    /// Per coordinate, its damping coefficient `b(q)` (`None`: undamped).
    pub damping: Vec<Option<Expr>>,
    /// The `[outputs]`, in `spec.outputs` order.
    pub outputs: Vec<Expr>,
}

/// Parses every expression of `spec` (the derived parameters in order, the energies, the
/// damping, the outputs) and resolves its names. `errors` are the spec's declaration errors;
/// they are reported with the expressions' errors (unknown symbols, symbols out of scope,
/// syntax), all sorted by position.
pub fn parse_spec(spec: Spec, mut errors: Vec<SpecError>) -> Result<Parsed, SpecErrors> {
    let mut defined: HashMap<String, Symbol> = spec
        .parameters
        .iter()
        .enumerate()
        .map(|(i, p)| (p.name.clone(), Symbol::Parameter(i)))
        .collect();
    let mut derived = Vec::new();
    for (i, dp) in spec.derived.iter().enumerate() {
        // A derived parameter may use the ones before it, and only those that parsed.
        if let Some(e) = parse_located(&spec, &dp.expr, Scope::Parameters, &defined, &mut errors) {
            defined.insert(dp.name.clone(), Symbol::Derived(i));
            derived.push(e);
        }
    }
    let mut parse = |loc: &Located, scope| parse_located(&spec, loc, scope, &defined, &mut errors);
    let kinetic = parse(&spec.kinetic, Scope::State);
    let potential = parse(&spec.potential, Scope::Configuration);
    let damping: Vec<Option<Expr>> = spec
        .damping
        .iter()
        .map(|d| d.as_ref().and_then(|loc| parse(loc, Scope::Configuration)))
        .collect();
    let outputs: Vec<Expr> = spec
        .outputs
        .iter()
        .filter_map(|o| parse(&o.expr, Scope::Output))
        .collect();
    errors.sort_by_key(|e| (e.line, e.column));
    errors.dedup();
    match (kinetic, potential) {
        (Some(kinetic), Some(potential)) if errors.is_empty() => Ok(Parsed {
            spec,
            derived,
            kinetic,
            potential,
            damping,
            outputs,
        }),
        _ => Err(SpecErrors(errors)),
    }
}

/// Parses one expression of the spec, resolving its names in `scope` (`defined`: the
/// parameters usable here); an error is pushed to `errors` at its place in the file.
fn parse_located(
    spec: &Spec,
    loc: &Located,
    scope: Scope,
    defined: &HashMap<String, Symbol>,
    errors: &mut Vec<SpecError>,
) -> Option<Expr> {
    let mut resolve = |name: &str, at: usize| -> Result<Symbol, ParseError> {
        if let Some(&s) = defined.get(name) {
            return Ok(s);
        }
        let coordinate = spec.coordinates.iter().position(|c| c == name);
        let velocity = (0..spec.coordinates.len()).find(|&i| spec.velocity(i) == name);
        let input = spec.inputs.iter().position(|(n, _)| n == name);
        let state = coordinate
            .map(Symbol::Coordinate)
            .or(velocity.map(Symbol::Velocity));
        let allowed = match scope {
            Scope::Parameters => None,
            Scope::Configuration => coordinate.map(Symbol::Coordinate),
            Scope::State => state,
            Scope::Output => state.or(input.map(Symbol::Input)),
        };
        if let Some(s) = allowed {
            return Ok(s);
        }
        let message = if coordinate.is_some() || velocity.is_some() {
            let what = if coordinate.is_some() {
                "coordinate"
            } else {
                "velocity"
            };
            let place = match scope {
                Scope::Parameters => "a parameter's definition",
                Scope::Configuration => "an expression of the configuration only",
                Scope::State | Scope::Output => {
                    unreachable!("every state symbol is allowed in State and Output scope")
                }
            };
            format!("the {what} `{name}` cannot appear in {place}")
        } else if spec.parameters.iter().any(|p| p.name == name)
            || spec.derived.iter().any(|p| p.name == name)
        {
            format!("parameter `{name}` is used before it is defined")
        } else if spec.disturbances.iter().any(|(n, _)| n == name) && scope == Scope::Output {
            format!("the disturbance `{name}` cannot appear in an output (it is not measured)")
        } else {
            format!("unknown symbol `{name}`")
        };
        Err(ParseError {
            offset: at,
            message,
        })
    };
    match parse_tree(&loc.text, &mut resolve) {
        Ok(e) => Some(e),
        Err(pe) => {
            errors.push(spec.error_at_offset(loc.file_offset(pe.offset), &loc.field, pe.message));
            None
        }
    }
}

/// Prints `id` as an expression string; `parse_expr` of the result gives back `id` in the same
/// graph (constants use Rust's shortest round-trip form).
pub fn print(g: &Graph, id: ExprId) -> String {
    let mut out = String::new();
    print_into(g, id, &mut out);
    out
}

fn is_atom(g: &Graph, id: ExprId) -> bool {
    match g.node(id) {
        Node::Sym(_) | Node::Func(_, _) => true,
        Node::Const(b) => f64::from_bits(*b) >= 0.0,
        _ => false,
    }
}

fn print_child(g: &Graph, id: ExprId, out: &mut String) {
    if is_atom(g, id) {
        print_into(g, id, out);
    } else {
        out.push('(');
        print_into(g, id, out);
        out.push(')');
    }
}

fn print_into(g: &Graph, id: ExprId, out: &mut String) {
    match g.node(id) {
        Node::Const(b) => {
            let v = f64::from_bits(*b);
            let _ = write!(out, "{v:?}");
        }
        Node::Sym(s) => out.push_str(g.symbol_name(*s)),
        Node::Add(xs) => {
            for (i, &x) in xs.iter().enumerate() {
                if i > 0 {
                    out.push_str(" + ");
                }
                print_child(g, x, out);
            }
        }
        Node::Mul(xs) => {
            for (i, &x) in xs.iter().enumerate() {
                if i > 0 {
                    out.push_str(" * ");
                }
                print_child(g, x, out);
            }
        }
        Node::Pow(b, e) => {
            print_child(g, *b, out);
            out.push('^');
            print_child(g, *e, out);
        }
        Node::Func(f, a) => {
            out.push_str(f.name());
            out.push('(');
            print_into(g, *a, out);
            out.push(')');
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(src: &str) {
        let mut g = Graph::new();
        let e = parse_expr(&mut g, src).unwrap();
        let printed = print(&g, e);
        let again = parse_expr(&mut g, &printed).unwrap();
        assert_eq!(e, again, "{src} -> {printed}");
    }

    #[test]
    fn precedence() {
        let mut g = Graph::new();
        let a = parse_expr(&mut g, "-x^2").unwrap();
        let b = parse_expr(&mut g, "-(x^2)").unwrap();
        assert_eq!(a, b);
        let a = parse_expr(&mut g, "2^3^2").unwrap();
        assert_eq!(g.as_const(a), Some(512.0));
        let a = parse_expr(&mut g, "1 - 2 - 3").unwrap();
        assert_eq!(g.as_const(a), Some(-4.0));
        let a = parse_expr(&mut g, "8 / 4 / 2").unwrap();
        assert_eq!(g.as_const(a), Some(1.0));
        let a = parse_expr(&mut g, "2 ** 3 * 2").unwrap();
        assert_eq!(g.as_const(a), Some(16.0));
        let a = parse_expr(&mut g, "1.5e-3 * 2E2").unwrap();
        assert_eq!(g.as_const(a), Some(0.3));
    }

    #[test]
    fn roundtrips() {
        for s in [
            "x + y",
            "x - 2*y^3",
            "sin(x)^2 * cos(2*x) / (1 + y)",
            "-x",
            "exp(-x) * ln(y) - sqrt(x*y)",
            "x^(-0.5) + x^y",
            "0.1 * x + 1e-7",
        ] {
            roundtrip(s);
        }
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_stack_overflow() {
        let mut g = Graph::new();
        let ok = format!(
            "{}x{}",
            "(".repeat(MAX_NESTING - 1),
            ")".repeat(MAX_NESTING - 1)
        );
        assert!(parse_expr(&mut g, &ok).is_ok());
        for deep in [
            format!("{}x{}", "(".repeat(30_000), ")".repeat(30_000)),
            format!("{}x", "-".repeat(50_000)),
            format!("x{}", "^x".repeat(50_000)),
            format!("{}x{}", "sin(".repeat(10_000), ")".repeat(10_000)),
        ] {
            let e = parse_expr(&mut g, &deep).unwrap_err();
            assert!(e.message.contains("nests more than"), "{}", e.message);
            assert!(e.offset > 0 && e.offset < deep.len());
        }
    }

    #[test]
    fn errors_have_offsets() {
        let mut g = Graph::new();
        let e = parse_expr(&mut g, "x + * y").unwrap_err();
        assert_eq!(e.offset, 4);
        let e = parse_expr(&mut g, "sin(x").unwrap_err();
        assert_eq!(e.offset, 5);
        let e = parse_expr(&mut g, "x y").unwrap_err();
        assert_eq!(e.offset, 2);
        let e = parse_expr(&mut g, "").unwrap_err();
        assert!(e.message.contains("empty"));
        let e = parse_expr(&mut g, "sin x").unwrap_err();
        assert!(e.message.contains("expected `(`"));
    }
}
