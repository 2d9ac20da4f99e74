//! Parsing of expression strings (the energies, damping and derived parameters of a spec) into
//! the graph, and printing of graph nodes back to strings that parse to the same node.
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
use std::fmt::Write;

/// A parse error at a byte offset of the expression string.
#[derive(Clone, Debug, PartialEq)]
pub struct ParseError {
    /// Byte offset in the expression string.
    pub offset: usize,
    /// What is wrong.
    pub message: String,
}

/// Turns an identifier at a byte offset into a node, or refuses it.
pub type Resolver<'a> = dyn FnMut(&mut Graph, &str, usize) -> Result<ExprId, ParseError> + 'a;

/// How deeply parentheses, function calls, unary signs and powers may nest in one expression.
/// The parser is recursive; the limit keeps it (and the later passes over the expression) far
/// from the end of the stack. Hand-written energies nest a few levels deep.
pub const MAX_NESTING: usize = 200;

struct Parser<'s, 'r, 'a> {
    src: &'s str,
    pos: usize,
    depth: usize,
    g: &'s mut Graph,
    resolve: &'r mut Resolver<'a>,
}

/// Parses `src`, resolving each identifier through `resolve`.
pub fn parse_expr_with(
    g: &mut Graph,
    src: &str,
    resolve: &mut Resolver<'_>,
) -> Result<ExprId, ParseError> {
    let mut p = Parser {
        src,
        pos: 0,
        depth: 0,
        g,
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

/// Parses `src`, taking every identifier as a symbol of that name.
pub fn parse_expr(g: &mut Graph, src: &str) -> Result<ExprId, ParseError> {
    parse_expr_with(g, src, &mut |g, name, _| Ok(g.sym(name)))
}

impl Parser<'_, '_, '_> {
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

    fn expr(&mut self) -> Result<ExprId, ParseError> {
        let mut acc = self.term()?;
        loop {
            if self.eat("+") {
                let t = self.term()?;
                acc = self.g.add(acc, t);
            } else if self.eat("-") {
                let t = self.term()?;
                acc = self.g.sub(acc, t);
            } else {
                return Ok(acc);
            }
        }
    }

    fn term(&mut self) -> Result<ExprId, ParseError> {
        let mut acc = self.unary()?;
        loop {
            self.skip_ws();
            if self.src[self.pos..].starts_with("**") {
                return Ok(acc);
            }
            if self.eat("*") {
                let t = self.unary()?;
                acc = self.g.mul(acc, t);
            } else if self.eat("/") {
                let t = self.unary()?;
                acc = self.g.div(acc, t);
            } else {
                return Ok(acc);
            }
        }
    }

    fn unary(&mut self) -> Result<ExprId, ParseError> {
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

    fn unary_inner(&mut self) -> Result<ExprId, ParseError> {
        if self.eat("-") {
            let a = self.unary()?;
            Ok(self.g.neg(a))
        } else if self.eat("+") {
            self.unary()
        } else {
            self.power()
        }
    }

    fn power(&mut self) -> Result<ExprId, ParseError> {
        let base = self.atom()?;
        if self.eat("^") || self.eat("**") {
            let e = self.unary()?;
            Ok(self.g.pow(base, e))
        } else {
            Ok(base)
        }
    }

    fn atom(&mut self) -> Result<ExprId, ParseError> {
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
                return Ok(self.g.func(f, a));
            }
            if name == "pi" {
                return Ok(self.g.constant(std::f64::consts::PI));
            }
            return (self.resolve)(self.g, name, start);
        }
        Err(self.err(&format!("unexpected `{c}`")))
    }

    fn number(&mut self, start: usize) -> Result<ExprId, ParseError> {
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
                Ok(self.g.constant(v))
            }
            _ => Err(ParseError {
                offset: start,
                message: format!("`{text}` is not a finite number"),
            }),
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
