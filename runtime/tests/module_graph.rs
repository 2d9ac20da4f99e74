//! No module of the controller imports a module that imports it back, directly or around a
//! circle: the graph of `crate::<module>` references in code (`use` lines and paths; comments
//! and doc links, which import nothing, and a module's `#[cfg(test)]` part left out) between
//! the files of `src/` is acyclic.
//! References to items the crate root re-exports (`crate::NmpcController`) are not module
//! edges; the root itself (`lib.rs`) only declares and re-exports.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[path = "../../tests/common/crate_refs.rs"]
mod crate_refs;
use crate_refs::crate_references;

/// Module name -> the modules it refers to.
fn graph_of(sources: &BTreeMap<String, String>) -> BTreeMap<String, BTreeSet<String>> {
    sources
        .iter()
        .map(|(name, code)| {
            let refs = crate_references(code)
                .into_iter()
                .filter(|r| r != name && sources.contains_key(r))
                .collect();
            (name.clone(), refs)
        })
        .collect()
}

/// A circle of modules, if the graph has one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    // Depth-first search with the path on the stack: an edge back into the path is a circle.
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == node) {
            let mut cycle = path[i..].to_vec();
            cycle.push(node.to_string());
            return Some(cycle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in graph.get(node).into_iter().flatten() {
            if let Some(c) = visit(next, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for node in graph.keys() {
        if let Some(c) = visit(node, graph, &mut Vec::new(), &mut done) {
            return Some(c);
        }
    }
    None
}

#[test]
fn the_modules_of_the_controller_import_each_other_in_no_circle() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut sources = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        if path.extension().is_some_and(|e| e == "rs") && name != "lib" {
            let text = std::fs::read_to_string(&path).unwrap();
            let code: String = text
                .split("#[cfg(test)]")
                .next()
                .unwrap()
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            sources.insert(name, code);
        }
    }
    assert!(sources.contains_key("controller") && sources.contains_key("sqp"));
    let graph = graph_of(&sources);
    assert_eq!(find_cycle(&graph), None, "module graph: {graph:?}");
}

#[test]
fn the_circle_finder_finds_the_old_qp_condensed_circle() {
    let sources: BTreeMap<String, String> = [
        ("qp", "use crate::condensed::Condensed;"),
        ("condensed", "use crate::{qp::QpStatus, problem, sqp::X};"),
        ("problem", "use crate::lqr;"),
        ("lqr", ""),
        ("sqp", "use crate::problem::Ocp; use crate::NmpcError;"),
    ]
    .into_iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    let graph = graph_of(&sources);
    assert_eq!(graph["condensed"].len(), 3, "{graph:?}");
    let cycle = find_cycle(&graph).expect("qp <-> condensed is a circle");
    assert_eq!(cycle.first(), cycle.last());
    assert!(cycle.contains(&"qp".to_string()) && cycle.contains(&"condensed".to_string()));
    // Without the back edge it is a tree.
    let mut sources = sources;
    sources.insert("condensed".into(), "use crate::problem::P;".into());
    assert_eq!(find_cycle(&graph_of(&sources)), None);
}
