//! The code map's invariants that a compiler does not check (ARCHITECTURE.md): the stage
//! graph in the document is the one the code runs, modules import each other without
//! cycles, no source file outside the tests is over 900 lines, and glint's version reaches
//! outputs only through stage parameters.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use common::repo;

/// `a, b → c → d` lines of the ARCHITECTURE.md stage-graph block, as (input, stage) edges.
fn documented_edges(doc: &str) -> BTreeSet<(String, String)> {
    let marker = "<!-- stage graph: checked against pipeline::GRAPH by tests/architecture.rs -->";
    let after = doc
        .split_once(marker)
        .expect("ARCHITECTURE.md has the stage-graph marker")
        .1;
    let block = after
        .split_once("```text\n")
        .expect("a text block after the marker")
        .1
        .split_once("```")
        .expect("the block ends")
        .0;
    let mut edges = BTreeSet::new();
    for line in block.lines() {
        let line = line.split('#').next().unwrap().trim();
        if line.is_empty() {
            continue;
        }
        let groups: Vec<Vec<&str>> = line
            .split('→')
            .map(|g| g.split(',').map(str::trim).collect())
            .collect();
        assert!(groups.len() >= 2, "not a chain: `{line}`");
        for pair in groups.windows(2) {
            for from in &pair[0] {
                for to in &pair[1] {
                    edges.insert((from.to_string(), to.to_string()));
                }
            }
        }
    }
    edges
}

#[test]
fn the_documented_stage_graph_is_the_one_the_code_runs() {
    let doc = std::fs::read_to_string(repo().join("ARCHITECTURE.md")).unwrap();
    let documented = documented_edges(&doc);
    let graph = glint::pipeline::GRAPH;
    let code: BTreeSet<(String, String)> = graph
        .iter()
        .flat_map(|n| n.inputs.iter().map(|i| (i.to_string(), n.name.to_string())))
        .collect();
    let missing: Vec<_> = code.difference(&documented).collect();
    let extra: Vec<_> = documented.difference(&code).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "ARCHITECTURE.md's stage graph disagrees with pipeline::GRAPH: \
         missing edges {missing:?}, edges the code does not have {extra:?}"
    );
    // Every stage appears; names are unique; each stage comes after what it reads.
    let mut seen = BTreeSet::new();
    for n in graph {
        for i in n.inputs {
            assert!(
                seen.contains(i),
                "`{}` reads `{i}`, listed after it",
                n.name
            );
        }
        assert!(seen.insert(n.name), "`{}` twice in GRAPH", n.name);
        assert!(
            documented.iter().any(|(a, b)| a == n.name || b == n.name),
            "`{}` missing from ARCHITECTURE.md",
            n.name
        );
    }
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir).unwrap().flatten().collect();
    entries.sort_by_key(|e| e.path());
    for e in entries {
        let p = e.path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Source files by module path (`pipeline::stages::design`); the crate root is `[]`, the
/// binary `["main"]`.
fn modules() -> BTreeMap<Vec<String>, String> {
    let src = repo().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files
        .into_iter()
        .map(|p| {
            let rel = p.strip_prefix(&src).unwrap().with_extension("");
            let mut segs: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if segs.last().is_some_and(|s| s == "mod" || s == "lib") {
                segs.pop();
            }
            (segs, std::fs::read_to_string(&p).unwrap())
        })
        .collect()
}

fn ident(s: &str) -> String {
    s.chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
        .collect()
}

/// Paths written after `prefix` (`crate::`, `super::`, `glint::`), grouped imports expanded
/// one level: `crate::{a::b, c}` gives `a::b` and `c`.
fn paths_after(line: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    for (at, _) in line.match_indices(prefix) {
        let before = line[..at].chars().last();
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            continue;
        }
        let rest = &line[at + prefix.len()..];
        let read = |s: &str| -> Vec<String> {
            s.split("::")
                .map(ident)
                .take_while(|x| !x.is_empty())
                .collect()
        };
        if let Some(group) = rest.strip_prefix('{') {
            let inner = group.split('}').next().unwrap_or("");
            for item in inner.split(',') {
                let p = read(item.trim());
                if !p.is_empty() {
                    out.push(p);
                }
            }
        } else {
            let p = read(rest);
            if !p.is_empty() {
                out.push(p);
            }
        }
    }
    out
}

/// The module a path names: its longest prefix that is a module, seen through the
/// `pub use child::…` re-exports of that module.
fn resolve(mods: &BTreeMap<Vec<String>, String>, path: &[String]) -> Vec<String> {
    let mut m: Vec<String> = Vec::new();
    for seg in path {
        let mut next = m.clone();
        next.push(seg.clone());
        if mods.contains_key(&next) {
            m = next;
        } else {
            // An item of `m`: defined in a child that `m` re-exports?
            let text = &mods[&m];
            for (child, _) in mods
                .iter()
                .filter(|(k, _)| k.len() == m.len() + 1 && k.starts_with(&m))
            {
                let name = child.last().unwrap();
                let reexports = text.lines().any(|l| {
                    let l = l.trim();
                    (l.starts_with(&format!("pub use {name}::"))
                        || l.starts_with(&format!("pub use self::{name}::")))
                        && (l.contains('*') || l.contains(seg.as_str()))
                });
                let defines = mods[child].lines().any(|l| {
                    let l = l.trim_start();
                    ["struct", "enum", "fn", "trait", "type", "const", "mod"]
                        .iter()
                        .any(|kw| {
                            l.strip_prefix(&format!("pub {kw} "))
                                .is_some_and(|r| ident(r) == *seg)
                        })
                });
                if reexports && defines {
                    return child.clone();
                }
            }
            break;
        }
    }
    m
}

/// Every (from, to) module dependency of the crate, from its source text.
fn dependencies(mods: &BTreeMap<Vec<String>, String>) -> BTreeSet<(Vec<String>, Vec<String>)> {
    let mut deps = BTreeSet::new();
    for (m, text) in mods {
        let is_dir_module =
            m.is_empty() || mods.keys().any(|k| k.len() > m.len() && k.starts_with(m));
        // Test modules (at the end of a file, after `#[cfg(test)]`) may use anything.
        for line in text.lines().take_while(|l| *l != "#[cfg(test)]") {
            if line.trim_start().starts_with("//") {
                continue;
            }
            let mut targets = Vec::new();
            for prefix in ["$crate::", "crate::"] {
                targets.extend(paths_after(line, prefix));
            }
            if m.first().is_some_and(|s| s == "main") {
                targets.extend(paths_after(line, "glint::"));
            }
            // `super` of a file module is its parent; of a folder module, the folder's parent.
            let parent: Vec<String> = if is_dir_module && !m.is_empty() {
                m[..m.len() - 1].to_vec()
            } else {
                m[..m.len().saturating_sub(1)].to_vec()
            };
            for p in paths_after(line, "super::") {
                let mut full = parent.clone();
                full.extend(p);
                targets.push(full);
            }
            for t in targets {
                let to = resolve(mods, &t);
                if &to != m {
                    deps.insert((m.clone(), to));
                }
            }
        }
    }
    deps
}

/// A cycle in `edges`, if there is one.
fn find_cycle(edges: &BTreeSet<(String, String)>) -> Option<Vec<String>> {
    let mut next: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (a, b) in edges {
        next.entry(a).or_default().push(b);
    }
    fn visit<'a>(
        n: &'a str,
        next: &BTreeMap<&'a str, Vec<&'a str>>,
        stack: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
    ) -> Option<Vec<String>> {
        if let Some(i) = stack.iter().position(|s| *s == n) {
            let mut c: Vec<String> = stack[i..].iter().map(|s| s.to_string()).collect();
            c.push(n.to_string());
            return Some(c);
        }
        if !done.insert(n) {
            return None;
        }
        stack.push(n);
        for m in next.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, next, stack, done) {
                return Some(c);
            }
        }
        stack.pop();
        None
    }
    let mut done = BTreeSet::new();
    for n in next.keys() {
        if let Some(c) = visit(n, &next, &mut Vec::new(), &mut done) {
            return Some(c);
        }
    }
    None
}

/// Modules depend on each other without cycles (test modules aside), at every level of the module tree: for
/// each folder, the dependencies among the modules directly inside it (an import between
/// two files counts for the children of their deepest common folder) form no cycle. A
/// module may use its own ancestors (the items a folder's `mod.rs` defines).
#[test]
fn modules_import_each_other_without_cycles() {
    let mods = modules();
    let deps = dependencies(&mods);
    assert!(
        deps.iter()
            .any(|(a, b)| a == &["build".to_string()] && b == &["pipeline".to_string()]),
        "the dependency scan finds nothing: {deps:?}"
    );
    let mut levels: BTreeMap<Vec<String>, BTreeSet<(String, String)>> = BTreeMap::new();
    for (a, b) in &deps {
        let common = a.iter().zip(b).take_while(|(x, y)| x == y).count();
        if common == a.len() || common == b.len() {
            continue; // an ancestor and its descendant
        }
        levels
            .entry(a[..common].to_vec())
            .or_default()
            .insert((a[common].clone(), b[common].clone()));
    }
    let mut pending_seen = BTreeSet::new();
    for (folder, edges) in &levels {
        let mut edges = edges.clone();
        let folder = folder.join("::");
        // A known cycle in files another issue is rewriting: cut it, then check the rest.
        for (f, a, b, why) in PENDING_CYCLES {
            if *f == folder && edges.contains(&(a.to_string(), b.to_string())) {
                let back = find_cycle(&edges).is_some_and(|c| c.contains(&a.to_string()));
                assert!(
                    back,
                    "`{a} → {b}` in `crate::{f}` no longer closes a cycle: remove it from PENDING_CYCLES"
                );
                edges.remove(&(a.to_string(), b.to_string()));
                pending_seen.insert((*f, *a, *b));
                eprintln!("known cycle in crate::{f}: {a} ↔ {b} ({why})");
            }
        }
        if let Some(cycle) = find_cycle(&edges) {
            panic!(
                "import cycle inside `crate::{folder}`: {}",
                cycle.join(" → ")
            );
        }
    }
    for (f, a, b, _) in PENDING_CYCLES {
        assert!(
            pending_seen.contains(&(*f, *a, *b)),
            "`{a} → {b}` in `crate::{f}` is gone: remove it from PENDING_CYCLES"
        );
    }
}

/// Cycles in files that another issue owns and is rewriting: (folder, from, to, why). Each
/// entry must still be a cycle (the test fails once it is fixed, so the list only shrinks).
const PENDING_CYCLES: &[(&str, &str, &str, &str)] = &[];

/// Files over the limit that another issue owns and is splitting. Each entry must still
/// be over it (the test fails once it is split, so the list only shrinks).
const PENDING_SPLITS: &[(&str, &str)] = &[];

#[test]
fn the_cycle_finder_finds_cycles() {
    let e = |v: &[(&str, &str)]| -> BTreeSet<(String, String)> {
        v.iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect()
    };
    assert_eq!(find_cycle(&e(&[("a", "b"), ("b", "c")])), None);
    let c = find_cycle(&e(&[("a", "b"), ("b", "c"), ("c", "b")])).unwrap();
    assert_eq!(c, ["b", "c", "b"]);
    assert_eq!(
        paths_after("use crate::{engine::Stage, pipeline};", "crate::"),
        [
            vec!["engine".to_string(), "Stage".to_string()],
            vec!["pipeline".to_string()]
        ]
    );
}

#[test]
fn no_source_file_outside_the_tests_is_over_900_lines() {
    let mut files = Vec::new();
    rust_files(&repo().join("src"), &mut files);
    let root = repo();
    let mut long = Vec::new();
    for p in &files {
        let n = std::fs::read_to_string(p).unwrap().lines().count();
        let rel = p.strip_prefix(&root).unwrap().display().to_string();
        let pending = PENDING_SPLITS.iter().find(|(f, _)| *f == rel);
        match pending {
            Some((f, who)) => {
                assert!(
                    n > 900,
                    "{f} is split ({n} lines): remove it from PENDING_SPLITS"
                );
                eprintln!("{f}: {n} lines, being split by {who}");
            }
            None if n > 900 => long.push(format!("{rel} ({n} lines)")),
            None => {}
        }
    }
    assert!(long.is_empty(), "split along concerns: {long:?}");
    for (f, _) in PENDING_SPLITS {
        assert!(
            root.join(f).is_file(),
            "{f} is gone: remove it from PENDING_SPLITS"
        );
    }
}

/// Outputs print glint's version only through stage parameters (`TileContext`), so every
/// output that prints it keys it (see tests/stage_versions.rs).
#[test]
fn only_the_tile_context_reads_the_crate_version() {
    let mods = modules();
    for (m, text) in &mods {
        let path = m.join("::");
        for needle in ["crate::VERSION", "CARGO_PKG_VERSION"] {
            let uses = text
                .lines()
                .filter(|l| !l.trim_start().starts_with("//") && l.contains(needle))
                .count();
            let allowed = match (path.as_str(), needle) {
                ("", "CARGO_PKG_VERSION") => 1, // its definition in lib.rs
                ("pipeline::context", "crate::VERSION") => 1,
                _ => 0,
            };
            assert!(
                uses <= allowed,
                "`{path}` reads {needle}: take the version from the stage's parameters"
            );
        }
    }
}
