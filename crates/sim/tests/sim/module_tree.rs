//! The sim's top-level modules form a tree, not a circle: shared types live in leaf modules.
//!
//! Reads `src/` and collects, per top-level module (`arena`, `obs`, …), every `crate::<module>`
//! path outside comments; the resulting dependency graph must have no cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use corral_sim::testing::repo_path;

/// Top-level module of a file below `src/` (`arena/physics.rs` → `arena`).
fn top_module(rel: &Path) -> Option<String> {
    let first = rel.components().next()?.as_os_str().to_str()?.to_string();
    let name = first.strip_suffix(".rs").unwrap_or(&first).to_string();
    (name != "lib").then_some(name)
}

/// `crate::<lower_case>` paths of one line.
fn crate_paths(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        let name: String = rest.chars().take_while(|c| c.is_ascii_lowercase() || *c == '_' || c.is_ascii_digit()).collect();
        if !name.is_empty() {
            out.push(name);
        }
    }
    out
}

fn visit(dir: &Path, src: &Path, graph: &mut BTreeMap<String, BTreeSet<String>>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir).expect("reads src").filter_map(Result::ok).collect();
    entries.sort_by_key(|e| e.path());
    for entry in entries {
        let path = entry.path();
        if path.is_dir() {
            visit(&path, src, graph);
            continue;
        }
        let Some(module) = path.strip_prefix(src).ok().and_then(top_module) else { continue };
        let text = std::fs::read_to_string(&path).expect("reads a source file");
        let deps = graph.entry(module.clone()).or_default();
        for line in text.lines().filter(|l| !l.trim_start().starts_with("//")) {
            deps.extend(crate_paths(line).into_iter().filter(|d| *d != module));
        }
    }
}

/// A cycle of the graph, if any (depth-first search).
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn dfs<'a>(
        n: &'a str,
        graph: &'a BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<&'a str, u8>,
        stack: &mut Vec<&'a str>,
    ) -> Option<Vec<String>> {
        state.insert(n, 1);
        stack.push(n);
        for d in graph.get(n).into_iter().flatten() {
            match state.get(d.as_str()) {
                Some(1) => {
                    let at = stack.iter().position(|s| *s == d).unwrap_or(0);
                    let mut cycle: Vec<String> = stack[at..].iter().map(|s| s.to_string()).collect();
                    cycle.push(d.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = dfs(d, graph, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(n, 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in graph.keys() {
        if !state.contains_key(n.as_str()) {
            if let Some(c) = dfs(n, graph, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn sim_modules_form_a_tree_not_a_circle() {
    let src = Path::new(&repo_path("crates/sim/src")).to_path_buf();
    let mut graph = BTreeMap::new();
    visit(&src, &src, &mut graph);
    assert!(graph.len() > 10, "found only {} modules under {}", graph.len(), src.display());
    for (m, deps) in &graph {
        println!("{m} -> {}", deps.iter().cloned().collect::<Vec<_>>().join(", "));
    }
    assert_eq!(find_cycle(&graph), None, "import circle among the sim's modules");
}

#[test]
fn cycle_finder_sees_a_circle() {
    let edge = |a: &str, b: &str| (a.to_string(), BTreeSet::from([b.to_string()]));
    let circle = BTreeMap::from([edge("a", "b"), edge("b", "c"), edge("c", "a")]);
    assert!(find_cycle(&circle).is_some());
    let tree = BTreeMap::from([edge("a", "b"), edge("b", "c")]);
    assert_eq!(find_cycle(&tree), None);
}
