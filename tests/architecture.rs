//! Data flows one way: no top-level module of `src/` imports (through a `crate::` path) a module
//! that imports it back. Unit tests (`#[cfg(test)] mod tests`) may reach anywhere.
//! Run alone: `cargo test --test architecture`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The top-level modules each top-level module names in `crate::` paths.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src).unwrap();
            let first = rel.components().next().unwrap().as_os_str();
            let module = first.to_string_lossy().trim_end_matches(".rs").to_string();
            if module == "lib" || module == "main" {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let code = text.split("#[cfg(test)]\nmod tests").next().unwrap();
            let targets = graph.entry(module.clone()).or_default();
            for line in code.lines() {
                let line = line.split("//").next().unwrap();
                for (i, _) in line.match_indices("crate::") {
                    let rest = &line[i + "crate::".len()..];
                    let name: String = rest
                        .chars()
                        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                        .collect();
                    let preceded = line[..i]
                        .chars()
                        .last()
                        .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_');
                    if !name.is_empty() && !preceded && name != module {
                        targets.insert(name);
                    }
                }
            }
        }
    }
    graph
}

/// Whether `to` is reachable from `from`.
fn reaches(graph: &BTreeMap<String, BTreeSet<String>>, from: &str, to: &str) -> bool {
    let mut seen = BTreeSet::new();
    let mut todo = vec![from.to_string()];
    while let Some(m) = todo.pop() {
        if m == to {
            return true;
        }
        if seen.insert(m.clone()) {
            todo.extend(graph.get(&m).into_iter().flatten().cloned());
        }
    }
    false
}

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let graph = module_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    assert!(graph.len() >= 10, "modules found: {graph:?}");
    let mut cycles = Vec::new();
    for (m, targets) in &graph {
        for t in targets {
            if reaches(&graph, t, m) {
                cycles.push(format!("{m} → {t} → … → {m}"));
            }
        }
    }
    assert!(cycles.is_empty(), "import cycles: {cycles:#?}");
    // The layers the docs promise.
    for (low, high) in [
        ("sim", "control"),
        ("control", "episode"),
        ("episode", "session"),
        ("record", "session"),
        ("session", "tui"),
        ("session", "sweep"),
        ("sweep", "cli"),
        ("tui", "cli"),
    ] {
        assert!(
            !reaches(&graph, low, high),
            "`{low}` must not depend on `{high}`"
        );
    }
}

#[test]
fn the_checker_finds_a_cycle() {
    // The check itself can fail: two modules that name each other are a cycle.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.rs"), "use crate::b::X;\n").unwrap();
    std::fs::write(dir.path().join("b.rs"), "fn f() { crate::a::g() }\n").unwrap();
    std::fs::write(dir.path().join("c.rs"), "// crate::a in a comment\n").unwrap();
    let graph = module_graph(dir.path());
    assert!(reaches(&graph, "a", "b") && reaches(&graph, "b", "a"));
    assert!(!reaches(&graph, "c", "a"));
}
