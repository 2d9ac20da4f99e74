//! `model!("path/to/spec.toml")`: reads a Lagrangian spec file at compile time and expands to
//! the model's items (dimensions, `Params`, `Jacobians`, `dynamics`, `dynamics_jacobians`,
//! `mass_matrix`, `energy`, `outputs`, `outputs_jacobians`, ...) in the module where it is called.
//!
//! The path is relative to the calling crate's `CARGO_MANIFEST_DIR`. The expansion includes
//! the spec with `include_bytes!`, so cargo rebuilds when the spec changes. A spec error
//! becomes a `compile_error!` at the macro's argument that quotes the spec's `line:column`;
//! every error of the file is reported, and stubs of every item of a successful expansion
//! (with the sizes, names and parameter fields of the spec as far as its declarations could be
//! read; zero sizes when it is not a spec at all) are emitted beside them, so that the spec's
//! errors are the only errors of the calling crate.
//!
//! # Elementary functions
//!
//! The model code calls `sin`, `cos`, ... through a private `math` module. Which functions it
//! uses is an optional argument:
//!
//! - `model!("spec.toml")` (or `math = std_feature`): the `f64` methods of `std` when the
//!   calling crate's `std` feature is on, the `libm` crate otherwise (the calling crate then
//!   declares a `std` feature and depends on `libm`), as `generated` does;
//! - `model!("spec.toml", math = std)`: the `f64` methods (the calling crate has `std`);
//! - `model!("spec.toml", math = libm)`: `::libm` (the calling crate depends on `libm`);
//! - `model!("spec.toml", math = libm, libm = some::path)`: the `libm` crate at that path, e.g.
//!   a re-export (`generated::model!` passes its own, so that a crate using it needs no `libm`
//!   dependency).
//!
//! The thin-shell shape follows serde_derive: all the work is in `model_spec`.

use proc_macro::TokenStream;
use proc_macro2::{Spacing, TokenTree};
use quote::quote;
use syn::parse::{Parse, ParseStream};
use syn::{Ident, LitStr, Token};

/// Expands a spec file into model code. See the crate docs.
#[proc_macro]
pub fn model(input: TokenStream) -> TokenStream {
    match syn::parse::<Args>(input) {
        Ok(args) => expand_with(&args),
        Err(e) => e.into_compile_error(),
    }
    .into()
}

/// The macro's arguments: the spec path, then optional `math = ...` and `libm = path`.
struct Args {
    path: LitStr,
    math: model_spec::MathBackend,
    /// What `::libm` in the emitted code is replaced by.
    libm: Option<proc_macro2::TokenStream>,
}

impl Parse for Args {
    fn parse(input: ParseStream) -> syn::Result<Self> {
        let path: LitStr = input.parse()?;
        let mut math = model_spec::MathBackend::StdFeature;
        let mut libm = None;
        while !input.is_empty() {
            input.parse::<Token![,]>()?;
            if input.is_empty() {
                break;
            }
            let key: Ident = input.parse()?;
            input.parse::<Token![=]>()?;
            match key.to_string().as_str() {
                "math" => {
                    let value: Ident = input.parse()?;
                    math = match value.to_string().as_str() {
                        "std" => model_spec::MathBackend::Std,
                        "libm" => model_spec::MathBackend::Libm,
                        "std_feature" => model_spec::MathBackend::StdFeature,
                        _ => {
                            return Err(syn::Error::new(
                                value.span(),
                                "`math` is `std`, `libm` or `std_feature`",
                            ))
                        }
                    };
                }
                "libm" => {
                    // A path, taken as tokens up to the next comma (it may start with `$crate`).
                    let mut tokens = proc_macro2::TokenStream::new();
                    while !input.is_empty() && !input.peek(Token![,]) {
                        tokens.extend([input.parse::<TokenTree>()?]);
                    }
                    if tokens.is_empty() {
                        return Err(syn::Error::new(key.span(), "`libm = ` needs a path"));
                    }
                    libm = Some(tokens);
                }
                _ => {
                    return Err(syn::Error::new(
                        key.span(),
                        "unknown argument: the arguments are the spec path, `math = ...` and `libm = path`",
                    ))
                }
            }
        }
        Ok(Args { path, math, libm })
    }
}

/// `tokens` with every `::libm` path prefix replaced by `with`.
fn replace_libm(
    tokens: proc_macro2::TokenStream,
    with: &proc_macro2::TokenStream,
) -> proc_macro2::TokenStream {
    let trees: Vec<TokenTree> = tokens.into_iter().collect();
    let mut out = Vec::with_capacity(trees.len());
    let mut i = 0;
    while i < trees.len() {
        let leading = match out.last() {
            Some(TokenTree::Ident(_)) => false,
            Some(TokenTree::Punct(p)) => p.as_char() != '>',
            _ => true,
        };
        if leading && i + 2 < trees.len() {
            if let (TokenTree::Punct(a), TokenTree::Punct(b), TokenTree::Ident(name)) =
                (&trees[i], &trees[i + 1], &trees[i + 2])
            {
                if a.as_char() == ':'
                    && a.spacing() == Spacing::Joint
                    && b.as_char() == ':'
                    && name == "libm"
                {
                    out.extend(with.clone());
                    i += 3;
                    continue;
                }
            }
        }
        match &trees[i] {
            TokenTree::Group(g) => {
                let mut group =
                    proc_macro2::Group::new(g.delimiter(), replace_libm(g.stream(), with));
                group.set_span(g.span());
                out.push(TokenTree::Group(group));
            }
            t => out.push(t.clone()),
        }
        i += 1;
    }
    out.into_iter().collect()
}

#[cfg(test)]
fn expand(lit: &LitStr) -> proc_macro2::TokenStream {
    expand_with(&Args {
        path: lit.clone(),
        math: model_spec::MathBackend::StdFeature,
        libm: None,
    })
}

fn expand_with(args: &Args) -> proc_macro2::TokenStream {
    let lit = &args.path;
    let rel = lit.value();
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let full = std::path::Path::new(&dir).join(&rel);
    let full_str = full.display().to_string();
    let text = match std::fs::read_to_string(&full) {
        Ok(t) => t,
        Err(e) => {
            let msg = format!("{rel}: cannot read the spec file: {e}");
            let mut out = syn::Error::new(lit.span(), msg).into_compile_error();
            out.extend(fallback(&Shape::default()));
            return out;
        }
    };
    let track = quote! {
        const _: &[u8] = include_bytes!(#full_str);
    };
    match model_spec::compile_str(&rel, &text) {
        Ok(model) => {
            let opts = model_spec::EmitOptions {
                math: args.math,
                spec_label: rel.clone(),
            };
            let mut items = model_spec::emit_items(&model, &opts);
            if let Some(path) = &args.libm {
                items = replace_libm(items, path);
            }
            quote! { #track #items }
        }
        Err(errors) => {
            let mut out = track;
            for e in &errors.0 {
                out.extend(syn::Error::new(lit.span(), e.to_string()).into_compile_error());
            }
            out.extend(fallback(&Shape::of(&rel, &text)));
            out
        }
    }
}

/// What the stubs of [`fallback`] are shaped by: as much of the spec as could be read (its
/// declarations), so that code using the model's sizes, names and parameter fields still
/// type-checks while the spec has errors.
#[derive(Default)]
struct Shape {
    name: String,
    state_names: Vec<String>,
    angles: Vec<bool>,
    input_names: Vec<String>,
    disturbance_names: Vec<String>,
    output_names: Vec<String>,
    /// `(field, value)`: the parameters whose names are identifiers.
    parameters: Vec<(Ident, f64)>,
}

impl Shape {
    /// The shape of the spec `text` as far as its declarations could be read; all empty (zero
    /// sizes) when it is not a spec at all (a TOML error, a missing section).
    fn of(rel: &str, text: &str) -> Shape {
        let Ok((spec, _)) = model_spec::Spec::read(rel, text) else {
            return Shape::default();
        };
        let mut parameters: Vec<(Ident, f64)> = Vec::new();
        for p in &spec.parameters {
            if let Ok(f) = syn::parse_str::<Ident>(&p.name) {
                if !parameters.iter().any(|(g, _)| *g == f) {
                    let v = if p.value.is_finite() { p.value } else { 0.0 };
                    parameters.push((f, v));
                }
            }
        }
        Shape {
            name: spec.name.clone(),
            state_names: spec.state_names(),
            angles: spec
                .kinds
                .iter()
                .flat_map(|k| [*k == Some(model_spec::spec::CoordinateKind::Angle), false])
                .collect(),
            input_names: spec.inputs.iter().map(|(n, _)| n.clone()).collect(),
            disturbance_names: spec.disturbances.iter().map(|(n, _)| n.clone()).collect(),
            output_names: std::iter::once(model_spec::spec::ENERGY_OUTPUT.to_string())
                .chain(spec.outputs.iter().map(|o| o.name.clone()))
                .collect(),
            parameters,
        }
    }
}

/// Stubs of every public item of a successful expansion (`model_spec::emit_items`: the sizes
/// and names, `Params` with its fields, constants and methods, `Jacobians`, `OutputJacobians`,
/// `DFDX_CONSTANTS` and the free functions, the `math` module), emitted beside spec errors so
/// that the module's users, and the `Nominal` handle and the `Model`/`Outputs` impls that
/// `generated::model!` adds, see the spec error and not a cascade of errors of their own. The
/// sizes, names and parameter fields are the spec's as far as its declarations could be read
/// (`shape`). The function bodies never run: the crate does not compile.
fn fallback(shape: &Shape) -> proc_macro2::TokenStream {
    let usize_lit = proc_macro2::Literal::usize_unsuffixed;
    let nq = usize_lit(shape.state_names.len() / 2);
    let nx = usize_lit(shape.state_names.len());
    let nu = usize_lit(shape.input_names.len());
    let nd = usize_lit(shape.disturbance_names.len());
    let ny = usize_lit(shape.output_names.len());
    let np = usize_lit(shape.parameters.len());
    let name = &shape.name;
    let states = &shape.state_names;
    let angles = &shape.angles;
    let inputs = &shape.input_names;
    let disturbances = &shape.disturbance_names;
    let outputs = &shape.output_names;
    let fields: Vec<&Ident> = shape.parameters.iter().map(|(f, _)| f).collect();
    let values: Vec<proc_macro2::TokenStream> = shape
        .parameters
        .iter()
        .map(|(_, v)| {
            let abs = proc_macro2::Literal::f64_suffixed(v.abs());
            if *v < 0.0 {
                quote!((-#abs))
            } else {
                quote!(#abs)
            }
        })
        .collect();
    let pnames: Vec<String> = fields.iter().map(|f| f.to_string()).collect();
    let index: Vec<proc_macro2::Literal> = (0..fields.len()).map(usize_lit).collect();
    let math: Vec<Ident> = model_spec::graph::Func::ALL
        .iter()
        .map(|f| Ident::new(f.name(), proc_macro2::Span::call_site()))
        .collect();
    let stub = quote!(unimplemented!("the spec has errors"));
    let functions = |recv: proc_macro2::TokenStream| {
        quote! {
            pub fn dynamics(#recv _x: &[f64; NX], _u: &[f64; NU], _d: &[f64; ND]) -> [f64; NX] { #stub }
            pub fn dynamics_jacobians(#recv _x: &[f64; NX], _u: &[f64; NU], _d: &[f64; ND]) -> Jacobians { #stub }
            pub fn mass_matrix(#recv _q: &[f64; NQ]) -> [[f64; NQ]; NQ] { #stub }
            pub fn energy(#recv _x: &[f64; NX]) -> f64 { #stub }
            pub fn kinetic_energy(#recv _x: &[f64; NX]) -> f64 { #stub }
            pub fn potential_energy(#recv _x: &[f64; NX]) -> f64 { #stub }
            pub fn outputs(#recv _x: &[f64; NX], _u: &[f64; NU]) -> [f64; NY] { #stub }
            pub fn outputs_jacobians(#recv _x: &[f64; NX], _u: &[f64; NU]) -> OutputJacobians { #stub }
        }
    };
    let free = functions(quote!());
    let methods = functions(quote!(&self,));
    quote! {
        pub const NQ: usize = #nq;
        pub const NX: usize = #nx;
        pub const NU: usize = #nu;
        pub const ND: usize = #nd;
        pub const NP: usize = #np;
        pub const MODEL_NAME: &str = #name;
        pub const STATE_NAMES: [&str; NX] = [#(#states),*];
        pub const ANGLES: [bool; NX] = [#(#angles),*];
        pub const INPUT_NAMES: [&str; NU] = [#(#inputs),*];
        pub const DISTURBANCE_NAMES: [&str; ND] = [#(#disturbances),*];
        pub const PARAMETER_NAMES: [&str; NP] = [#(#pnames),*];
        pub const NY: usize = #ny;
        pub const OUTPUT_NAMES: [&str; NY] = [#(#outputs),*];
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Params { #(pub #fields: f64,)* }
        impl Params {
            pub const NOMINAL: Params = Params { #(#fields: #values,)* };
            pub const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = [[None; NX]; NX];
            #[must_use]
            pub const fn to_array(&self) -> [f64; NP] { [#(self.#fields),*] }
            #[must_use]
            #[allow(unused_variables)]
            pub const fn from_array(v: [f64; NP]) -> Params { Params { #(#fields: v[#index]),* } }
            #methods
        }
        impl Default for Params {
            fn default() -> Self { Self::NOMINAL }
        }
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Jacobians { pub xdot: [f64; NX], pub dfdx: [[f64; NX]; NX], pub dfdu: [[f64; NU]; NX], pub dfdd: [[f64; ND]; NX] }
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct OutputJacobians { pub y: [f64; NY], pub dydx: [[f64; NX]; NY], pub dydu: [[f64; NU]; NY] }
        pub const DFDX_CONSTANTS: [[Option<f64>; NX]; NX] = [[None; NX]; NX];
        #free
        #[allow(dead_code)]
        mod math {
            #(pub fn #math(_x: f64) -> f64 { #stub })*
            pub fn powi(_x: f64, _n: i32) -> f64 { #stub }
            pub fn powf(_x: f64, _y: f64) -> f64 { #stub }
        }
        #[allow(unused_imports)]
        use self::math::*;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proc_macro2::Span;

    fn expand_text(spec: &str, name: &str) -> String {
        let dir = std::env::temp_dir().join(format!("furuta-derive-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, spec).unwrap();
        // The macro resolves paths against CARGO_MANIFEST_DIR; an absolute path joins as itself.
        let lit = LitStr::new(&path.display().to_string(), Span::call_site());
        expand(&lit).to_string()
    }

    #[test]
    fn a_spec_error_becomes_compile_errors_quoting_line_and_column() {
        let good = include_str!("../../model-spec/specs/cartpole.toml");
        let bad = good
            .replace("mp*g*l*(1 - cos(phi))", "mp*g*l*(1 - cos(psi))")
            .replace("mc = { value = 0.5,", "mc = { value = -0.5,");
        let out = expand_text(&bad, "bad.toml");
        assert!(out.contains("compile_error"), "{out}");
        assert!(out.contains("unknown symbol `psi`"), "{out}");
        assert!(out.contains("a mass must be positive"), "{out}");
        let line = bad.lines().position(|l| l.contains("cos(psi)")).unwrap() + 1;
        assert!(out.contains(&format!("bad.toml:{line}:")), "{out}");
        // Stubs keep the rest of the crate compiling against the usual names.
        assert!(out.contains("fn dynamics"));
    }

    #[test]
    fn the_stubs_beside_a_spec_error_have_the_sizes_names_and_items_of_the_spec() {
        let good = include_str!("../../model-spec/specs/cartpole.toml");
        let bad = good.replace("mp*g*l*(1 - cos(phi))", "mp*g*l*(1 - cos(psi))");
        let ok = expand_text(good, "shape-good.toml");
        let out = expand_text(&bad, "shape-bad.toml");
        assert!(out.contains("unknown symbol `psi`"), "{out}");
        // Every item of a successful expansion has a stub, the sizes are the spec's ...
        for item in [
            "pub const NQ : usize = 2 ;",
            "pub const NX : usize = 4 ;",
            "pub const NU : usize = 1 ;",
            "pub const ND : usize = 1 ;",
            "pub const NOMINAL : Params",
            "pub const DFDX_CONSTANTS : [[Option < f64 > ; NX] ; NX]",
            "pub const fn to_array (& self)",
            "pub const fn from_array (v : [f64 ; NP])",
            "fn dynamics_jacobians (& self ,",
            "fn outputs_jacobians (& self ,",
            "fn kinetic_energy (& self ,",
            "pub fn potential_energy (",
            "impl Default for Params",
            "pub struct OutputJacobians",
            "mod math",
        ] {
            assert!(ok.contains(item), "the expansion has no {item}: {ok}");
            assert!(out.contains(item), "the stubs have no {item}: {out}");
        }
        // ... and so are the names and the parameter fields.
        for item in ["pub const", "pub mc : f64", "\"cartpole\"", "\"phi_dot\""] {
            let n = ok.matches(item).count();
            assert_eq!(out.matches(item).count(), n, "{item}: {out}");
        }
        // A text that is not a spec at all: the stubs are there, of size zero.
        let out = expand_text("name = [", "shape-toml.toml");
        assert!(out.contains("compile_error") && out.contains("pub const NX : usize = 0 ;"));
        assert!(out.contains("pub struct Params { }"), "{out}");
        let lit = LitStr::new("no/such/spec.toml", Span::call_site());
        let out = expand(&lit).to_string();
        assert!(out.contains("fn dynamics_jacobians (& self ,"), "{out}");
    }

    #[test]
    fn a_good_spec_expands_to_the_model_and_tracks_the_file() {
        let out = expand_text(
            include_str!("../../model-spec/specs/cartpole.toml"),
            "good.toml",
        );
        assert!(!out.contains("compile_error"));
        assert!(
            out.contains("include_bytes"),
            "cargo must see the spec as an input"
        );
        assert!(out.contains("fn dynamics_jacobians"));
    }

    fn expand_args(spec: &str, name: &str, extra: &str) -> String {
        let dir = std::env::temp_dir().join(format!("furuta-derive-tests-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, spec).unwrap();
        let args: Args =
            syn::parse_str(&format!("{:?}{extra}", path.display().to_string())).unwrap();
        expand_with(&args).to_string()
    }

    #[test]
    fn the_math_argument_chooses_the_elementary_functions() {
        let spec = include_str!("../../model-spec/specs/cartpole.toml");
        let default = expand_args(spec, "math-default.toml", "");
        assert!(default.contains("feature = \"std\"") && default.contains(":: libm :: sin"));
        let std = expand_args(spec, "math-std.toml", ", math = std");
        assert!(!std.contains("libm") && !std.contains("feature"), "{std}");
        assert!(std.contains("x . sin ()"));
        let libm = expand_args(spec, "math-libm.toml", ", math = libm,");
        assert!(libm.contains(":: libm :: sin") && !libm.contains("feature"));
        let moved = expand_args(
            spec,
            "math-path.toml",
            ", math = libm, libm = my_crate::reexports::libm",
        );
        assert_eq!(
            moved.matches("libm ::").count(),
            moved.matches("my_crate :: reexports :: libm ::").count(),
            "{moved}"
        );
        assert!(
            moved.contains("{ my_crate :: reexports :: libm :: sin (x) }"),
            "{moved}"
        );
        assert!(moved.contains("my_crate :: reexports :: libm :: pow"));
    }

    #[test]
    fn bad_arguments_are_errors_naming_the_arguments() {
        for (args, says) in [
            (
                "\"a.toml\", math = fast",
                "`math` is `std`, `libm` or `std_feature`",
            ),
            ("\"a.toml\", speed = 3", "unknown argument"),
            ("\"a.toml\", libm = ", "needs a path"),
            ("\"a.toml\" math = std", "expected `,`"),
        ] {
            let err = syn::parse_str::<Args>(args).err().expect(args).to_string();
            assert!(err.contains(says), "{args}: {err}");
        }
    }

    #[test]
    fn only_leading_libm_paths_are_replaced() {
        let with = quote!(crate::m);
        let out = replace_libm(
            quote!(::libm::sin(x) + a::libm::cos(y) + <T>::libm::f()),
            &with,
        );
        assert_eq!(
            out.to_string(),
            quote!(crate::m::sin(x) + a::libm::cos(y) + <T>::libm::f()).to_string()
        );
    }

    #[test]
    fn an_unreadable_file_is_a_compile_error() {
        let lit = LitStr::new("no/such/spec.toml", Span::call_site());
        let out = expand(&lit).to_string();
        assert!(
            out.contains("compile_error")
                && out.contains("no/such/spec.toml")
                && out.contains("cannot read"),
            "{out}"
        );
    }
}
