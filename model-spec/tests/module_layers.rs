//! The pipeline reads one way: every module of `model-spec` refers (`crate::<module>`, in
//! `use` lines, paths and doc links alike) only to modules before it, so no two modules import
//! each other, directly or around a circle. The shared utilities (graph, diff, eval) sit below
//! every stage. The crate root (`lib.rs`) runs the stages and is referred to by none of them.
//! A module's `#[cfg(test)]` tests are not counted: they may write their cases with the parser.

use std::collections::BTreeMap;
use std::path::Path;

/// Lowest first: a module may refer to the modules of lower rank only.
const LAYERS: &[&[&str]] = &[
    &["graph"],
    &["diff", "eval"],
    &["spec"],
    &["parse"],
    &["lagrange"],
    &["simplify"],
    &["cse"],
    &["emit"],
];

fn rank(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The first path segments after each `crate::` in `text` (`crate::{a, b::c}` gives `a`, `b`).
fn crate_references(text: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = Vec::new();
    for (at, _) in text.match_indices("crate::") {
        let rest = &text[at + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let inner = &group[..group.find('}').unwrap_or(group.len())];
            out.extend(inner.split(',').map(|p| ident(p.trim())));
        } else {
            out.push(ident(rest));
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// Each module's source without its `#[cfg(test)]` part, by module name.
fn modules() -> BTreeMap<String, String> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.extension().is_some_and(|e| e == "rs") && name != "lib" {
            let text = std::fs::read_to_string(&path).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap().to_string();
            out.insert(name, code);
        }
    }
    out
}

#[test]
fn every_module_refers_only_to_the_stages_before_it() {
    let modules = modules();
    // Every module file has its place (a new one must be placed on purpose).
    for name in modules.keys() {
        assert!(rank(name).is_some(), "src/{name}.rs has no layer in LAYERS");
    }
    assert_eq!(modules.len(), LAYERS.iter().map(|l| l.len()).sum::<usize>());
    let mut wrong = Vec::new();
    for (name, code) in &modules {
        let own = rank(name).unwrap();
        for r in crate_references(code) {
            match rank(&r) {
                Some(k) if k < own => {}
                Some(_) => wrong.push(format!("{name} refers to {r}, which is not before it")),
                None => wrong.push(format!("{name} refers to crate::{r} (the crate root)")),
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn the_reference_reader_sees_every_form_and_a_circle_would_fail() {
    let text = "use crate::graph::X;\n/// [`crate::parse::MAX`]\nuse crate::{spec, diff::d};";
    assert_eq!(crate_references(text), ["graph", "parse", "spec", "diff"]);
    // The old circle, spec -> lagrange -> simplify -> lagrange, breaks the layering at its
    // first step already: spec is below lagrange.
    assert!(rank("spec") < rank("lagrange") && rank("lagrange") < rank("simplify"));
    // The layers' order is the pipeline's.
    let stages: Vec<&str> = LAYERS[2..].iter().flat_map(|l| l.iter().copied()).collect();
    assert_eq!(
        stages,
        ["spec", "parse", "lagrange", "simplify", "cse", "emit"]
    );
}
