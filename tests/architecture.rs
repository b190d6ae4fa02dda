//! Data flows one way: no top-level module of `src/` imports (through a `crate::` path) a module
//! that imports it back, and inside every folder no two files import each other in a circle
//! (through `super::` or the folder's `crate::` path). Unit tests (`#[cfg(test)] mod tests`) may
//! reach anywhere. No file over 900 lines, and no folder of 1,500 lines or more led by one file
//! holding over half of them. Run alone: `cargo test --test architecture`.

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
            let code = code_of(&text);
            let targets = graph.entry(module.clone()).or_default();
            for line in code.lines() {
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
        ("nn", "pets"),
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

/// The code of a source file without its unit tests and comments.
fn code_of(text: &str) -> String {
    let code = text.split("#[cfg(test)]\nmod tests").next().unwrap();
    code.lines()
        .map(|l| l.split("//").next().unwrap())
        .collect::<Vec<_>>()
        .join("\n")
}

/// The identifiers a path prefix names: `prefix::x` and each head of `prefix::{a, b::c}`.
fn named_after(code: &str, prefix: &str) -> BTreeSet<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut names = BTreeSet::new();
    for (i, _) in code.match_indices(prefix) {
        let preceded = code[..i]
            .chars()
            .last()
            .is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':');
        if preceded {
            continue;
        }
        let rest = &code[i + prefix.len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // The heads at the group's top level: after `{` and after each top-level comma.
            let (mut depth, mut head) = (0, true);
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => head = true,
                    c if head && !c.is_whitespace() => {
                        names.insert(ident(&group[j..]));
                        head = false;
                    }
                    _ => {}
                }
            }
        } else {
            names.insert(ident(rest));
        }
    }
    names.retain(|n| !n.is_empty());
    names
}

/// For every folder of `src` with two files or more (`mod.rs`, `lib.rs` and `main.rs` left out),
/// which of its files each file imports: `super::x` and `crate::<the folder's path>::x`.
fn folder_graphs(src: &Path) -> BTreeMap<String, BTreeMap<String, BTreeSet<String>>> {
    let mut graphs = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let mut files = BTreeMap::new();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let stem = path.file_stem().unwrap().to_string_lossy().to_string();
                if !["mod", "lib", "main"].contains(&stem.as_str()) {
                    files.insert(stem, code_of(&std::fs::read_to_string(&path).unwrap()));
                }
            }
        }
        if files.len() < 2 {
            continue;
        }
        let rel = dir.strip_prefix(src).unwrap();
        let folder: Vec<String> = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy().to_string())
            .collect();
        let crate_prefix = if folder.is_empty() {
            "crate::".to_string()
        } else {
            format!("crate::{}::", folder.join("::"))
        };
        let graph: BTreeMap<String, BTreeSet<String>> = files
            .iter()
            .map(|(name, code)| {
                let mut named = named_after(code, "super::");
                named.extend(named_after(code, &crate_prefix));
                named.retain(|n| n != name && files.contains_key(n));
                (name.clone(), named)
            })
            .collect();
        graphs.insert(format!("{}/", folder.join("/")), graph);
    }
    graphs
}

/// Every circle of a folder's graph, named file by file (`a → b → a`), once per edge on it.
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let mut found = BTreeSet::new();
    for (a, targets) in graph {
        for b in targets {
            // The shortest way back from b to a, breadth first.
            let mut back: BTreeMap<String, String> = BTreeMap::new();
            let mut todo = std::collections::VecDeque::from([b.clone()]);
            let mut seen = BTreeSet::from([b.clone()]);
            while let Some(m) = todo.pop_front() {
                if m == *a {
                    let mut way = vec![a.clone()];
                    while let Some(p) = back.get(way.last().unwrap()) {
                        way.push(p.clone());
                    }
                    way.reverse();
                    // Named from its smallest file, so each circle appears once.
                    let mut ring: Vec<String> = std::iter::once(a.clone()).chain(way).collect();
                    ring.pop();
                    let start = (0..ring.len()).min_by_key(|&i| &ring[i]).unwrap();
                    ring.rotate_left(start);
                    ring.push(ring[0].clone());
                    found.insert(ring.join(" → "));
                    break;
                }
                for n in graph.get(&m).into_iter().flatten() {
                    if seen.insert(n.clone()) {
                        back.insert(n.clone(), m.clone());
                        todo.push_back(n.clone());
                    }
                }
            }
        }
    }
    found.into_iter().collect()
}

/// The circles of every folder, as `folder/: a → b → a`.
fn file_circles(src: &Path) -> Vec<String> {
    folder_graphs(src)
        .iter()
        .flat_map(|(folder, graph)| {
            circles(graph)
                .into_iter()
                .map(move |c| format!("{folder}: {c}"))
        })
        .collect()
}

#[test]
fn no_two_files_of_a_folder_import_each_other_in_a_circle() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graphs = folder_graphs(&src);
    assert!(
        graphs.contains_key("pets/") && graphs.contains_key("nn/"),
        "folders found: {:?}",
        graphs.keys()
    );
    let found = file_circles(&src);
    assert!(found.is_empty(), "file import circles: {found:#?}");
}

#[test]
fn the_file_checker_finds_and_names_a_circle() {
    // A temporary folder with a circle of three files (one through a grouped `super::{…}`),
    // a file that only mentions one in a comment, and a unit test that may reach anywhere.
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("fleet");
    std::fs::create_dir(&f).unwrap();
    std::fs::write(f.join("mod.rs"), "mod a; mod b; mod c; mod d;\n").unwrap();
    std::fs::write(f.join("a.rs"), "use super::b::X;\n").unwrap();
    std::fs::write(f.join("b.rs"), "use super::{c::Y, d};\n").unwrap();
    std::fs::write(f.join("c.rs"), "fn g() { crate::fleet::a::h() }\n").unwrap();
    std::fs::write(
        f.join("d.rs"),
        "// super::a in a comment\n#[cfg(test)]\nmod tests {\n    use super::super::a;\n}\n",
    )
    .unwrap();
    assert_eq!(
        file_circles(dir.path()),
        vec!["fleet/: a → b → c → a".to_string()]
    );
    // Without the edge back, no circle.
    std::fs::write(f.join("c.rs"), "fn g() {}\n").unwrap();
    assert!(file_circles(dir.path()).is_empty());
}

#[test]
fn no_file_is_too_long_and_no_folder_is_one_file() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found = Vec::new();
    let mut stack = vec![src.clone()];
    while let Some(dir) = stack.pop() {
        let mut sizes = Vec::new();
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let lines = std::fs::read_to_string(&path).unwrap().lines().count();
                let name = path.strip_prefix(&src).unwrap().display().to_string();
                if lines > 900 {
                    found.push(format!("{name}: {lines} lines > 900"));
                }
                sizes.push((lines, name));
            }
        }
        let total: usize = sizes.iter().map(|s| s.0).sum();
        if let Some((largest, name)) = sizes.iter().max() {
            if sizes.len() > 2 && total >= 1500 && 2 * largest > total {
                found.push(format!(
                    "{name} holds {largest} of its folder's {total} lines"
                ));
            }
        }
    }
    assert!(found.is_empty(), "{found:#?}");
}
