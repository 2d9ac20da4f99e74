//! `model!("path/to/spec.toml")`: reads a Lagrangian spec file at compile time and expands to
//! the model's items (dimensions, `Params`, `Jacobians`, `dynamics`, `dynamics_jacobians`,
//! `mass_matrix`, `energy`, `outputs`, `outputs_jacobians`, ...) in the module where it is called.
//!
//! The path is relative to the calling crate's `CARGO_MANIFEST_DIR`. The expansion includes
//! the spec with `include_bytes!`, so cargo rebuilds when the spec changes. A spec error
//! becomes a `compile_error!` at the macro's argument that quotes the spec's `line:column`;
//! every error of the file is reported, and stub items with the right signatures are emitted
//! beside them so that the caller does not get a cascade of "cannot find" errors.
//!
//! The thin-shell shape follows serde_derive: all the work is in `model_spec`.

use proc_macro::TokenStream;
use quote::quote;
use syn::{parse_macro_input, LitStr};

/// Expands a spec file into model code. See the crate docs.
#[proc_macro]
pub fn model(input: TokenStream) -> TokenStream {
    let lit = parse_macro_input!(input as LitStr);
    expand(&lit).into()
}

fn expand(lit: &LitStr) -> proc_macro2::TokenStream {
    let rel = lit.value();
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let full = std::path::Path::new(&dir).join(&rel);
    let full_str = full.display().to_string();
    let text = match std::fs::read_to_string(&full) {
        Ok(t) => t,
        Err(e) => {
            let msg = format!("{rel}: cannot read the spec file: {e}");
            return syn::Error::new(lit.span(), msg).into_compile_error();
        }
    };
    let track = quote! {
        const _: &[u8] = include_bytes!(#full_str);
    };
    match model_spec::compile_str(&rel, &text) {
        Ok(model) => {
            let opts = model_spec::EmitOptions {
                math: model_spec::MathBackend::StdFeature,
                spec_label: rel.clone(),
            };
            let items = model_spec::emit_items(&model, &opts);
            quote! { #track #items }
        }
        Err(errors) => {
            let mut out = track;
            for e in &errors.0 {
                out.extend(syn::Error::new(lit.span(), e.to_string()).into_compile_error());
            }
            out.extend(fallback());
            out
        }
    }
}

/// Stubs with the model's usual signatures, emitted beside spec errors so that users of the
/// module see the spec error and not a cascade of unresolved names.
fn fallback() -> proc_macro2::TokenStream {
    quote! {
        pub const NQ: usize = 0;
        pub const NX: usize = 0;
        pub const NU: usize = 0;
        pub const ND: usize = 0;
        pub const NY: usize = 0;
        pub const OUTPUT_NAMES: [&str; NY] = [];
        pub const MODEL_NAME: &str = "";
        pub const STATE_NAMES: [&str; NX] = [];
        pub const INPUT_NAMES: [&str; NU] = [];
        pub const DISTURBANCE_NAMES: [&str; ND] = [];
        pub const ANGLES: [bool; NX] = [];
        #[derive(Clone, Copy, Debug, PartialEq, Default)]
        pub struct Params {}
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct Jacobians { pub xdot: [f64; NX], pub dfdx: [[f64; NX]; NX], pub dfdu: [[f64; NU]; NX], pub dfdd: [[f64; ND]; NX] }
        pub fn dynamics(_x: &[f64; NX], _u: &[f64; NU], _d: &[f64; ND]) -> [f64; NX] { unimplemented!("the spec has errors") }
        pub fn dynamics_jacobians(_x: &[f64; NX], _u: &[f64; NU], _d: &[f64; ND]) -> Jacobians { unimplemented!("the spec has errors") }
        pub fn mass_matrix(_q: &[f64; NQ]) -> [[f64; NQ]; NQ] { unimplemented!("the spec has errors") }
        pub fn energy(_x: &[f64; NX]) -> f64 { unimplemented!("the spec has errors") }
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct OutputJacobians { pub y: [f64; NY], pub dydx: [[f64; NX]; NY], pub dydu: [[f64; NU]; NY] }
        pub fn outputs(_x: &[f64; NX], _u: &[f64; NU]) -> [f64; NY] { unimplemented!("the spec has errors") }
        pub fn outputs_jacobians(_x: &[f64; NX], _u: &[f64; NU]) -> OutputJacobians { unimplemented!("the spec has errors") }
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
