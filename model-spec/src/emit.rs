//! Emission of a derived model as straight-line Rust (`proc_macro2::TokenStream`): one `let`
//! per common subexpression, fixed-size arrays, no heap, no loops or branches.

use crate::cse::{schedule_named, Schedule};
use crate::graph::{ExprId, Func, Graph, Node, SymbolId};
use crate::lagrange::{Derivation, Model};
use crate::spec::CoordinateKind;
use proc_macro2::{Ident, Span, TokenStream};
use quote::{format_ident, quote};
use std::collections::HashMap;

/// Where `sin`, `cos`, ... come from in the emitted code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MathBackend {
    /// `f64` methods from `std` (the code needs `std`).
    Std,
    /// The `libm` crate (the code is `no_std` with `libm` as its only dependency).
    Libm,
    /// `std` when the including crate's `std` feature is on, `libm` otherwise.
    StdFeature,
}

/// Options for [`emit_items`] and [`standalone_file`].
#[derive(Clone, Debug)]
pub struct EmitOptions {
    /// The math backend.
    pub math: MathBackend,
    /// Text naming the spec in the header (a relative path or a label; never an absolute path).
    pub spec_label: String,
}

fn lit(v: f64) -> TokenStream {
    // Model::derive refuses non-finite constants; should one get here, it is still Rust.
    if v.is_nan() {
        return quote!(f64::NAN);
    }
    if v.is_infinite() {
        return if v > 0.0 {
            quote!(f64::INFINITY)
        } else {
            quote!((-f64::INFINITY))
        };
    }
    let s = format!("{:?}", v.abs());
    let t: TokenStream = s.parse().expect("f64 Debug output is a valid literal");
    if v < 0.0 || (v == 0.0 && v.is_sign_negative()) {
        quote!((-#t))
    } else {
        t
    }
}

fn ident(s: &str) -> Ident {
    Ident::new(s, Span::call_site())
}

/// Prints the expressions of one function.
struct Printer<'a> {
    g: &'a Graph,
    s: &'a Schedule,
}

impl Printer<'_> {
    /// A node as an operand: its name if named, its literal, or its inlined expression wrapped
    /// in parentheses when it is compound.
    fn operand(&self, id: ExprId) -> TokenStream {
        if let Some(n) = self.s.name(id) {
            let n = ident(n);
            return quote!(#n);
        }
        match self.g.node(id) {
            Node::Const(b) => lit(f64::from_bits(*b)),
            Node::Func(_, _) => self.body(id),
            _ => {
                let b = self.body(id);
                quote!((#b))
            }
        }
    }

    /// `b * b * ...` (`n` factors).
    fn repeated(&self, b: ExprId, n: usize) -> TokenStream {
        let o = self.operand(b);
        let mut t = o.clone();
        for _ in 1..n {
            t = quote!(#t * #o);
        }
        t
    }

    fn product(&self, coeff: f64, factors: &[ExprId]) -> TokenStream {
        let mut num: Vec<TokenStream> = Vec::new();
        let mut den: Vec<TokenStream> = Vec::new();
        for &f in factors {
            if self.s.is_named(f) {
                num.push(self.operand(f));
                continue;
            }
            match self.g.node(f) {
                Node::Pow(b, e) => match self.g.as_const(*e) {
                    Some(n) if n.fract() == 0.0 && (2.0..=4.0).contains(&n) => {
                        num.push(self.repeated(*b, n as usize))
                    }
                    Some(n) if n.fract() == 0.0 && (-4.0..=-1.0).contains(&n) => {
                        den.push(self.repeated(*b, -n as usize))
                    }
                    _ => num.push(self.operand(f)),
                },
                _ => num.push(self.operand(f)),
            }
        }
        let neg = coeff < 0.0;
        let c = coeff.abs();
        if c != 1.0 || num.is_empty() {
            num.insert(0, lit(c));
        }
        let mut t = num[0].clone();
        for x in &num[1..] {
            t = quote!(#t * #x);
        }
        if !den.is_empty() {
            let d = if den.len() == 1 && !den[0].to_string().contains('*') {
                den[0].clone()
            } else {
                let mut d = den[0].clone();
                for x in &den[1..] {
                    d = quote!(#d * #x);
                }
                quote!((#d))
            };
            t = quote!(#t / #d);
        }
        if neg {
            quote!(-#t)
        } else {
            t
        }
    }

    /// A term of a sum as (is_negative, magnitude tokens).
    fn term(&self, id: ExprId) -> (bool, TokenStream) {
        if !self.s.is_named(id) {
            match self.g.node(id) {
                Node::Const(b) => {
                    let v = f64::from_bits(*b);
                    return (v < 0.0, lit(v.abs()));
                }
                Node::Mul(fs) => {
                    if let Some(c) = self.g.as_const(fs[0]) {
                        if c < 0.0 {
                            return (true, self.product(-c, &fs[1..]));
                        }
                    }
                }
                _ => {}
            }
        }
        (false, self.operand_in_sum(id))
    }

    fn operand_in_sum(&self, id: ExprId) -> TokenStream {
        if self.s.is_named(id) {
            return self.operand(id);
        }
        match self.g.node(id) {
            Node::Mul(_) | Node::Pow(_, _) | Node::Func(_, _) => self.body(id),
            _ => self.operand(id),
        }
    }

    /// A node's defining expression (what goes right of `let name =`).
    fn body(&self, id: ExprId) -> TokenStream {
        match self.g.node(id) {
            Node::Const(b) => lit(f64::from_bits(*b)),
            Node::Sym(s) => {
                let n = ident(self.g.symbol_name(*s));
                quote!(#n)
            }
            Node::Add(xs) => {
                let terms: Vec<(bool, TokenStream)> = xs.iter().map(|&x| self.term(x)).collect();
                let mut t: Option<TokenStream> = None;
                for (neg, x) in terms
                    .iter()
                    .filter(|(n, _)| !n)
                    .chain(terms.iter().filter(|(n, _)| *n))
                {
                    t = Some(match (t, neg) {
                        (None, false) => x.clone(),
                        (None, true) => quote!(-#x),
                        (Some(a), false) => quote!(#a + #x),
                        (Some(a), true) => quote!(#a - #x),
                    });
                }
                t.expect("a sum has terms")
            }
            Node::Mul(xs) => match self.g.as_const(xs[0]) {
                Some(c) => self.product(c, &xs[1..]),
                None => self.product(1.0, xs),
            },
            Node::Pow(b, e) => match self.g.as_const(*e) {
                Some(n) if n.fract() == 0.0 && (2.0..=4.0).contains(&n) => {
                    self.repeated(*b, n as usize)
                }
                Some(n) if n.fract() == 0.0 && (-4.0..=-1.0).contains(&n) => {
                    let d = self.repeated(*b, -n as usize);
                    if n == -1.0 {
                        quote!(1.0 / #d)
                    } else {
                        quote!(1.0 / (#d))
                    }
                }
                Some(0.5) => {
                    let o = self.operand(*b);
                    quote!(sqrt(#o))
                }
                Some(n) if n.fract() == 0.0 && n.abs() < i32::MAX as f64 => {
                    let o = self.operand(*b);
                    let k = proc_macro2::Literal::i32_unsuffixed(n as i32);
                    quote!(powi(#o, #k))
                }
                _ => {
                    let o = self.operand(*b);
                    let p = self.operand(*e);
                    quote!(powf(#o, #p))
                }
            },
            Node::Func(f, a) => {
                let fname = ident(f.name());
                let arg = self.body_or_name(*a);
                quote!(#fname(#arg))
            }
        }
    }

    fn body_or_name(&self, id: ExprId) -> TokenStream {
        if self.s.is_named(id) {
            self.operand(id)
        } else {
            self.body(id)
        }
    }

    /// The `let` lines of every bound node.
    fn lets(&self) -> TokenStream {
        let mut out = TokenStream::new();
        for &n in &self.s.bound {
            let name = ident(self.s.name(n).expect("bound nodes are named"));
            let b = self.body(n);
            out.extend(quote!(let #name = #b;));
        }
        out
    }

    /// How an output is referred to after the `let`s.
    fn output(&self, id: ExprId) -> TokenStream {
        self.operand(id)
    }
}

/// Where each symbol of a function comes from: `let name = source;`.
struct Bindings {
    map: HashMap<SymbolId, TokenStream>,
    order: Vec<SymbolId>,
}

impl Bindings {
    fn new() -> Self {
        Bindings {
            map: HashMap::new(),
            order: Vec::new(),
        }
    }

    fn array(&mut self, syms: &[SymbolId], arg: &str) {
        let a = ident(arg);
        for (i, &s) in syms.iter().enumerate() {
            let i = proc_macro2::Literal::usize_unsuffixed(i);
            self.map.insert(s, quote!(#a[#i]));
            self.order.push(s);
        }
    }

    fn fields(&mut self, g: &Graph, syms: &[SymbolId]) {
        for &s in syms {
            let f = ident(g.symbol_name(s));
            self.map.insert(s, quote!(self.#f));
            self.order.push(s);
        }
    }

    /// The `let` lines for the symbols that `roots` actually use, in argument order.
    fn prelude(&self, g: &Graph, roots: &[ExprId]) -> TokenStream {
        let used: std::collections::HashSet<SymbolId> = g
            .reachable(roots)
            .into_iter()
            .filter_map(|n| match g.node(n) {
                Node::Sym(s) => Some(*s),
                _ => None,
            })
            .collect();
        let mut out = TokenStream::new();
        for s in &self.order {
            if used.contains(s) {
                let name = ident(g.symbol_name(*s));
                let src = &self.map[s];
                out.extend(quote!(let #name = #src;));
            }
        }
        out
    }
}

fn function_body(
    g: &Graph,
    bind: &Bindings,
    roots: &[ExprId],
    shape: impl FnOnce(&[TokenStream]) -> TokenStream,
) -> TokenStream {
    function_body_named(g, bind, roots, &[], shape)
}

/// [`function_body`] with names for some nodes (the outputs' names from the spec).
fn function_body_named(
    g: &Graph,
    bind: &Bindings,
    roots: &[ExprId],
    names: &[(ExprId, String)],
    shape: impl FnOnce(&[TokenStream]) -> TokenStream,
) -> TokenStream {
    let sched = schedule_named(g, roots, names);
    let p = Printer { g, s: &sched };
    let prelude = bind.prelude(g, roots);
    let lets = p.lets();
    let outs: Vec<TokenStream> = roots.iter().map(|&r| p.output(r)).collect();
    let result = shape(&outs);
    quote! { #prelude #lets #result }
}

fn matrix(outs: &[TokenStream], rows: usize, cols: usize) -> TokenStream {
    let rows_t: Vec<TokenStream> = (0..rows)
        .map(|i| {
            let row = &outs[i * cols..(i + 1) * cols];
            quote!([#(#row),*])
        })
        .collect();
    quote!([#(#rows_t),*])
}

/// The model functions of one derivation (free functions when folded, `Params` methods when
/// symbolic).
fn functions(model: &Model, der: &Derivation, methods: bool) -> TokenStream {
    let g = &model.graph;
    let n = model.spec.coordinates.len();
    let (nx, nu, nd) = (2 * n, der.inputs.len(), der.disturbances.len());
    let q_syms: Vec<SymbolId> = (0..n).map(|i| der.state[2 * i]).collect();
    let recv = if methods { quote!(&self,) } else { quote!() };
    let vis = quote!(pub);

    let mut bind_x = Bindings::new();
    bind_x.array(&der.state, "x");
    bind_x.array(&der.inputs, "u");
    bind_x.array(&der.disturbances, "d");
    let mut bind_q = Bindings::new();
    bind_q.array(&q_syms, "q");
    if methods {
        bind_x.fields(g, &der.params);
        bind_q.fields(g, &der.params);
    }
    let src = if methods {
        "the parameters in `self`"
    } else {
        "the spec's parameter values folded in"
    };

    let dyn_body = function_body(g, &bind_x, &der.xdot, |o| quote!([#(#o),*]));
    let jac_roots = der.jacobian_outputs();
    let jac_body = function_body(g, &bind_x, &jac_roots, |o| {
        let xdot = &o[..nx];
        let a = matrix(&o[nx..nx + nx * nx], nx, nx);
        let b = matrix(&o[nx + nx * nx..nx + nx * nx + nx * nu], nx, nu);
        let bd = matrix(&o[nx + nx * nx + nx * nu..], nx, nd);
        quote!(Jacobians { xdot: [#(#xdot),*], dfdx: #a, dfdu: #b, dfdd: #bd })
    });
    // Which entries of dfdx are the same constant at every point (structural zeros, the ones
    // of the velocity rows): the integrator skips the zeros and adds instead of multiplying by
    // the ones.
    let dfdx_constants: Vec<TokenStream> = der
        .dfdx
        .iter()
        .map(|row| {
            let entries = row.iter().map(|&e| match g.as_const(e) {
                Some(v) => {
                    let v = lit(v);
                    quote!(Some(#v))
                }
                None => quote!(None),
            });
            quote!([#(#entries),*])
        })
        .collect();
    let d_constants = format!(
        " Per entry of `dfdx` (as returned by `dynamics_jacobians`, with {src}), its value when it is the same constant at every point, `None` when it varies."
    );
    let mass_roots: Vec<ExprId> = der.mass.iter().flatten().copied().collect();
    let mass_body = function_body(g, &bind_q, &mass_roots, |o| matrix(o, n, n));
    let e_body = function_body(g, &bind_x, &[der.energy], |o| o[0].clone());
    let t_body = function_body(g, &bind_x, &[der.kinetic], |o| o[0].clone());
    let v_body = function_body(g, &bind_x, &[der.potential], |o| o[0].clone());

    let d_dyn = format!(" dynamics: (x[{nx}], u[{nu}], d[{nd}]) -> xdot[{nx}], with {src}.");
    let d_jac = format!(
        " dynamics_jacobians: (x[{nx}], u[{nu}], d[{nd}]) -> xdot[{nx}], dfdx[{nx}x{nx}], dfdu[{nx}x{nu}], dfdd[{nx}x{nd}] (row-major), with {src}."
    );
    let d_mass = format!(" mass_matrix: (q[{n}]) -> M[{n}x{n}] = d2T/dqdot2, with {src}.");
    let d_e = format!(" energy: (x[{nx}]) -> T + V, with {src}.");
    let d_t = format!(" kinetic_energy: (x[{nx}]) -> T, with {src}.");
    let d_v = format!(" potential_energy: (x[{nx}]) -> V, with {src}.");
    let outputs = output_functions(model, der, &bind_x, methods, src);
    let attrs = quote! {
        #[inline]
        #[must_use]
        #[allow(unused_variables, unused_parens, clippy::all)]
    };
    quote! {
        #[doc = #d_constants]
        #vis const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = [#(#dfdx_constants),*];
        #[doc = #d_dyn]
        #attrs
        #vis fn dynamics(#recv x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> [f64; NX] { #dyn_body }
        #[doc = #d_jac]
        #attrs
        #vis fn dynamics_jacobians(#recv x: &[f64; NX], u: &[f64; NU], d: &[f64; ND]) -> Jacobians { #jac_body }
        #[doc = #d_mass]
        #attrs
        #vis fn mass_matrix(#recv q: &[f64; NQ]) -> [[f64; NQ]; NQ] { #mass_body }
        #[doc = #d_e]
        #attrs
        #vis fn energy(#recv x: &[f64; NX]) -> f64 { #e_body }
        #[doc = #d_t]
        #attrs
        #vis fn kinetic_energy(#recv x: &[f64; NX]) -> f64 { #t_body }
        #[doc = #d_v]
        #attrs
        #vis fn potential_energy(#recv x: &[f64; NX]) -> f64 { #v_body }
        #outputs
    }
}

/// The output names in output order: the energy, then the spec's `[outputs]`.
fn output_names(model: &Model) -> Vec<String> {
    std::iter::once(crate::spec::ENERGY_OUTPUT.to_string())
        .chain(model.spec.outputs.iter().map(|o| o.name.clone()))
        .collect()
}

/// `outputs` and `outputs_jacobians` of one derivation.
fn output_functions(
    model: &Model,
    der: &Derivation,
    bind_x: &Bindings,
    methods: bool,
    src: &str,
) -> TokenStream {
    let g = &model.graph;
    let (nx, nu, ny) = (der.state.len(), der.inputs.len(), der.outputs.len());
    let recv = if methods { quote!(&self,) } else { quote!() };
    let names: Vec<(ExprId, String)> = der
        .outputs
        .iter()
        .copied()
        .zip(output_names(model))
        .collect();
    let y_body = function_body_named(g, bind_x, &der.outputs, &names, |o| quote!([#(#o),*]));
    let roots = der.output_jacobian_outputs();
    let jac_body = function_body_named(g, bind_x, &roots, &names, |o| {
        let y = &o[..ny];
        let a = matrix(&o[ny..ny + ny * nx], ny, nx);
        let b = matrix(&o[ny + ny * nx..], ny, nu);
        quote!(OutputJacobians { y: [#(#y),*], dydx: #a, dydu: #b })
    });
    let mut d_y = vec![format!(
        " outputs: (x[{nx}], u[{nu}]) -> y[{ny}], with {src}:"
    )];
    d_y.push(String::new());
    d_y.push(" - `y[0]` `energy`: T + V".to_string());
    for (k, o) in model.spec.outputs.iter().enumerate() {
        let unit = if o.unit.is_empty() {
            String::new()
        } else {
            format!(" [{}]", o.unit)
        };
        let doc = if o.doc.is_empty() {
            String::new()
        } else {
            format!(": {}", o.doc)
        };
        d_y.push(format!(
            " - `y[{}]` `{}` = `{}`{unit}{doc}",
            k + 1,
            o.name,
            o.expr.text.trim().replace('\n', " ")
        ));
    }
    let d_jac = format!(
        " outputs_jacobians: (x[{nx}], u[{nu}]) -> y[{ny}], dydx[{ny}x{nx}], dydu[{ny}x{nu}] (row-major, exact), with {src}."
    );
    let attrs = quote! {
        #[inline]
        #[must_use]
        #[allow(unused_variables, unused_parens, clippy::all)]
    };
    quote! {
        #(#[doc = #d_y])*
        #attrs
        pub fn outputs(#recv x: &[f64; NX], u: &[f64; NU]) -> [f64; NY] { #y_body }
        #[doc = #d_jac]
        #attrs
        pub fn outputs_jacobians(#recv x: &[f64; NX], u: &[f64; NU]) -> OutputJacobians { #jac_body }
    }
}

fn math_module(backend: MathBackend) -> TokenStream {
    let fns: Vec<TokenStream> = Func::ALL
        .iter()
        .map(|f| {
            let name = ident(f.name());
            let std_name = ident(match f {
                Func::Ln => "ln",
                _ => f.name(),
            });
            let libm_name = ident(match f {
                Func::Ln => "log",
                _ => f.name(),
            });
            let std_body = quote!(x.#std_name());
            let libm_body = quote!(::libm::#libm_name(x));
            match backend {
                MathBackend::Std => {
                    quote!(#[inline(always)] pub fn #name(x: f64) -> f64 { #std_body })
                }
                MathBackend::Libm => {
                    quote!(#[inline(always)] pub fn #name(x: f64) -> f64 { #libm_body })
                }
                MathBackend::StdFeature => quote! {
                    #[cfg(feature = "std")]
                    #[inline(always)] pub fn #name(x: f64) -> f64 { #std_body }
                    #[cfg(not(feature = "std"))]
                    #[inline(always)] pub fn #name(x: f64) -> f64 { #libm_body }
                },
            }
        })
        .collect();
    let pow = match backend {
        MathBackend::Std => quote! {
            #[inline(always)] pub fn powi(x: f64, n: i32) -> f64 { x.powi(n) }
            #[inline(always)] pub fn powf(x: f64, y: f64) -> f64 { x.powf(y) }
        },
        MathBackend::Libm => quote! {
            #[inline(always)] pub fn powi(x: f64, n: i32) -> f64 { ::libm::pow(x, n as f64) }
            #[inline(always)] pub fn powf(x: f64, y: f64) -> f64 { ::libm::pow(x, y) }
        },
        MathBackend::StdFeature => quote! {
            #[cfg(feature = "std")]
            #[inline(always)] pub fn powi(x: f64, n: i32) -> f64 { x.powi(n) }
            #[cfg(feature = "std")]
            #[inline(always)] pub fn powf(x: f64, y: f64) -> f64 { x.powf(y) }
            #[cfg(not(feature = "std"))]
            #[inline(always)] pub fn powi(x: f64, n: i32) -> f64 { ::libm::pow(x, n as f64) }
            #[cfg(not(feature = "std"))]
            #[inline(always)] pub fn powf(x: f64, y: f64) -> f64 { ::libm::pow(x, y) }
        },
    };
    quote! {
        /// Elementary functions used by the model code.
        #[allow(dead_code)]
        mod math {
            #(#fns)*
            #pow
        }
        #[allow(unused_imports)]
        use self::math::*;
    }
}

fn str_array(names: &[String]) -> TokenStream {
    quote!([#(#names),*])
}

/// The items of a model module: dimensions, names, `Params`, `Jacobians`, the folded free
/// functions and the `Params` methods.
pub fn emit_items(model: &Model, opts: &EmitOptions) -> TokenStream {
    let spec = &model.spec;
    let g = &model.graph;
    let n = spec.coordinates.len();
    let [nq, nx, nu, nd] = [n, 2 * n, spec.inputs.len(), spec.disturbances.len()]
        .map(proc_macro2::Literal::usize_unsuffixed);
    let state_names = str_array(&spec.state_names());
    let angles = model
        .kinds
        .iter()
        .flat_map(|k| [*k == CoordinateKind::Angle, false]);
    let angles = quote!([#(#angles),*]);
    let model_name = &spec.name;
    let input_names = str_array(
        &spec
            .inputs
            .iter()
            .map(|(s, _)| s.clone())
            .collect::<Vec<_>>(),
    );
    let dist_names = str_array(
        &spec
            .disturbances
            .iter()
            .map(|(s, _)| s.clone())
            .collect::<Vec<_>>(),
    );
    let ny = proc_macro2::Literal::usize_unsuffixed(model.folded.outputs.len());
    let out_names = str_array(&output_names(model));
    let pnames: Vec<String> = spec.parameters.iter().map(|p| p.name.clone()).collect();
    let np = proc_macro2::Literal::usize_unsuffixed(pnames.len());
    let param_names = str_array(&pnames);
    let fields: Vec<TokenStream> = spec
        .parameters
        .iter()
        .map(|p| {
            let f = ident(&p.name);
            let doc = format!(
                " {} [{}] (spec value {:?})",
                if p.doc.is_empty() { &p.name } else { &p.doc },
                p.unit,
                p.value
            );
            quote!(#[doc = #doc] pub #f: f64,)
        })
        .collect();
    let inits: Vec<TokenStream> = spec
        .parameters
        .iter()
        .map(|p| {
            let f = ident(&p.name);
            let v = lit(p.value);
            quote!(#f: #v,)
        })
        .collect();
    let field_names: Vec<Ident> = spec.parameters.iter().map(|p| ident(&p.name)).collect();
    let field_index: Vec<proc_macro2::Literal> = (0..spec.parameters.len())
        .map(proc_macro2::Literal::usize_unsuffixed)
        .collect();
    let derived_doc: Vec<String> = spec
        .derived
        .iter()
        .map(|d| {
            format!(
                " - `{} = {}` [{}]{}",
                d.name,
                d.expr.text.trim(),
                d.unit,
                if d.doc.is_empty() {
                    String::new()
                } else {
                    format!(": {}", d.doc)
                }
            )
        })
        .collect();
    let folded = functions(model, &model.folded, false);
    let symbolic = functions(model, &model.symbolic, true);
    let math = math_module(opts.math);
    let _ = g;
    let params_doc =
        " Parameter values given at run time. `Default` and `NOMINAL` are the spec's values; \
derived parameters are computed from these inside each function.";
    let mut derived_tokens = TokenStream::new();
    if !derived_doc.is_empty() {
        derived_doc
            .iter()
            .for_each(|d| derived_tokens.extend(quote!(#[doc = #d])));
    }
    let derived_header = if derived_doc.is_empty() {
        String::new()
    } else {
        " Derived parameters:".to_string()
    };
    quote! {
        /// Number of generalized coordinates.
        pub const NQ: usize = #nq;
        /// Number of states (`q`, `q_dot` interleaved).
        pub const NX: usize = #nx;
        /// Number of inputs.
        pub const NU: usize = #nu;
        /// Number of disturbances.
        pub const ND: usize = #nd;
        /// Number of parameters in [`Params`].
        pub const NP: usize = #np;
        /// The model's name (the spec's `name`).
        pub const MODEL_NAME: &str = #model_name;
        /// State names, in state order.
        pub const STATE_NAMES: [&str; NX] = #state_names;
        /// Per state, whether it is a coordinate of kind `angle` (the model is `2*pi`-periodic
        /// in it, so it may be wrapped); velocities and `linear` coordinates are `false`.
        pub const ANGLES: [bool; NX] = #angles;
        /// Input names.
        pub const INPUT_NAMES: [&str; NU] = #input_names;
        /// Disturbance names.
        pub const DISTURBANCE_NAMES: [&str; ND] = #dist_names;
        /// Parameter names, in [`Params`] field order.
        pub const PARAMETER_NAMES: [&str; NP] = #param_names;
        /// Number of outputs `y(x, u)` (the energy and the spec's `[outputs]`).
        pub const NY: usize = #ny;
        /// Output names, in output order (`energy` first).
        pub const OUTPUT_NAMES: [&str; NY] = #out_names;

        #[doc = #params_doc]
        #[doc = #derived_header]
        #derived_tokens
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Params { #(#fields)* }

        impl Params {
            /// The spec's parameter values.
            pub const NOMINAL: Params = Params { #(#inits)* };
            /// The values in [`PARAMETER_NAMES`] order.
            #[must_use]
            pub const fn to_array(&self) -> [f64; NP] { [#(self.#field_names),*] }
            /// Parameters from values in [`PARAMETER_NAMES`] order.
            #[must_use]
            pub const fn from_array(v: [f64; NP]) -> Params { Params { #(#field_names: v[#field_index]),* } }
            #symbolic
        }

        impl Default for Params {
            fn default() -> Self { Self::NOMINAL }
        }

        /// `xdot` with its exact Jacobians, row-major (`dfdx[i][j] = d xdot_i / d x_j`).
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Jacobians {
            /// State derivative.
            pub xdot: [f64; NX],
            /// `d xdot / d x`.
            pub dfdx: [[f64; NX]; NX],
            /// `d xdot / d u`.
            pub dfdu: [[f64; NU]; NX],
            /// `d xdot / d d`.
            pub dfdd: [[f64; ND]; NX],
        }

        /// The outputs `y` with their exact Jacobians, row-major (`dydx[k][j] = d y_k / d x_j`).
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct OutputJacobians {
            /// The outputs, in [`OUTPUT_NAMES`] order.
            pub y: [f64; NY],
            /// `d y / d x`.
            pub dydx: [[f64; NX]; NY],
            /// `d y / d u`.
            pub dydu: [[f64; NU]; NY],
        }

        #folded
        #math
    }
}

/// A standalone Rust source file for the model: a library crate of its own (`no_std` with the
/// `libm` crate when `no_std` is set), formatted for reading.
pub fn standalone_file(model: &Model, opts: &EmitOptions, no_std: bool) -> String {
    let opts = EmitOptions {
        math: if no_std {
            MathBackend::Libm
        } else {
            MathBackend::Std
        },
        spec_label: opts.spec_label.clone(),
    };
    let items = emit_items(model, &opts);
    let header = format!(
        " `{}`: generated by `furuta codegen` from `{}`. Do not edit: change the spec and regenerate.",
        model.spec.name, opts.spec_label
    );
    let doc = if model.spec.doc.is_empty() {
        String::new()
    } else {
        format!(" {}", model.spec.doc)
    };
    let nostd = if no_std { quote!(#![no_std]) } else { quote!() };
    let name = format_ident!("{}", "allow");
    let file = quote! {
        #![doc = #header]
        #![doc = ""]
        #![doc = #doc]
        #nostd
        #![#name(non_snake_case, clippy::excessive_precision, clippy::approx_constant)]
        #items
    };
    format_tokens(file)
}

/// Formats a token stream as a Rust source file.
pub fn format_tokens(tokens: TokenStream) -> String {
    match syn::parse2::<syn::File>(tokens.clone()) {
        Ok(f) => prettyplease::unparse(&f),
        Err(_) => tokens.to_string(),
    }
}
