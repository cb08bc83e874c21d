//! Stages cannot drift from their keys (issue 16).
//!
//! - **The version-bump guard.** `tests/data/stage-digests.txt` records, for the tiny
//!   project `tests/data/tiny.toml`, every stage's version, cache key and output digest. A
//!   stage whose output changed while its key (its version, parameters and input digests)
//!   did not has had its code changed without a version bump: the test fails and names it.
//!   When the key changed too (a bump, a new parameter, an upstream change), the table is
//!   merely out of date: re-bless it with
//!   `GLINT_BLESS=1 cargo test --release --test stage_versions`, which refuses to record
//!   an unbumped change.
//! - **The crate version is keyed wherever it is printed.**

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use common::*;
use glint::engine::{store::Read_, Digest, Engine, Event, Sink, Status, Store};
use glint::pipeline::{build_tile_in, TileContext, GRAPH};

const TABLE: &str = "tests/data/stage-digests.txt";
const BLESS: &str = "GLINT_BLESS=1 cargo test --release --test stage_versions";

/// One stage of one build: what the guard compares.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Row {
    stage: String,
    version: u32,
    key: String,
    output: String,
}

#[derive(Debug, PartialEq, Eq)]
enum Finding {
    /// Same key, different output: the stage's code changed without a version bump.
    Unbumped { stage: String, version: u32 },
    /// The key changed (or the stage is new or gone): the table needs re-blessing.
    Stale { stage: String, why: String },
}

fn parse(text: &str) -> Vec<Row> {
    text.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            assert_eq!(f.len(), 4, "{TABLE}: bad line `{l}`");
            Row {
                stage: f[0].to_string(),
                version: f[1].parse().expect("version"),
                key: f[2].to_string(),
                output: f[3].to_string(),
            }
        })
        .collect()
}

fn render(rows: &[Row]) -> String {
    let mut s = format!(
        "# stage version key output — the tiny project's stage outputs (tests/stage_versions.rs).\n\
         # Generated; re-bless with `{BLESS}` after bumping a stage's VERSION.\n"
    );
    for r in rows {
        s.push_str(&format!(
            "{} {} {} {}\n",
            r.stage, r.version, r.key, r.output
        ));
    }
    s
}

/// Compare a build with the committed table.
fn check(table: &[Row], now: &[Row]) -> Vec<Finding> {
    let old: BTreeMap<&str, &Row> = table.iter().map(|r| (r.stage.as_str(), r)).collect();
    let mut findings = Vec::new();
    for r in now {
        let stale = |why: String| Finding::Stale {
            stage: r.stage.clone(),
            why,
        };
        match old.get(r.stage.as_str()) {
            None => findings.push(stale("new stage".into())),
            Some(t) if t.key == r.key && t.version == r.version && t.output != r.output => findings
                .push(Finding::Unbumped {
                    stage: r.stage.clone(),
                    version: r.version,
                }),
            Some(t) if t.version != r.version => {
                findings.push(stale(format!("version {} → {}", t.version, r.version)))
            }
            Some(t) if t.key != r.key => {
                findings.push(stale("parameters or inputs changed".into()))
            }
            Some(_) => {}
        }
    }
    for t in table {
        if !now.iter().any(|r| r.stage == t.stage) {
            findings.push(Finding::Stale {
                stage: t.stage.clone(),
                why: "no longer in the graph".into(),
            });
        }
    }
    findings
}

fn tiny_project(ws: &Workspace) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo().join("tests/data/tiny.toml")).unwrap();
    ws.write("tests/data/tiny.toml", &text)
}

#[test]
fn no_stage_changes_its_output_without_a_version_bump() {
    let ws = Workspace::new();
    let p = tiny_project(&ws);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    let now: Vec<Row> = GRAPH
        .iter()
        .map(|node| {
            // The tile's own chain (tiny.toml's one tile, `t`), not the tool-blind
            // comparison's beside it.
            let e = r
                .stage_events("t", node.name)
                .next()
                .unwrap_or_else(|| panic!("no event for stage `{}`", node.name));
            Row {
                stage: node.name.to_string(),
                version: node.version,
                key: e["key"].as_str().unwrap().to_string(),
                output: e["output"].as_str().unwrap().to_string(),
            }
        })
        .collect();
    let path = repo().join(TABLE);
    let table = parse(&std::fs::read_to_string(&path).unwrap_or_default());
    let findings = check(&table, &now);
    let unbumped: Vec<String> = findings
        .iter()
        .filter_map(|f| match f {
            Finding::Unbumped { stage, version } => Some(format!(
                "stage `{stage}` (version {version}) now produces different output from the same \
                 parameters and inputs: its code changed what it computes. Bump its VERSION \
                 (src/pipeline/stages/), then re-bless with `{BLESS}`."
            )),
            _ => None,
        })
        .collect();
    assert!(unbumped.is_empty(), "{}", unbumped.join("\n"));
    if std::env::var_os("GLINT_BLESS").is_some() {
        std::fs::write(&path, render(&now)).unwrap();
        eprintln!("blessed {TABLE} ({} stages)", now.len());
        return;
    }
    let stale: Vec<String> = findings
        .iter()
        .map(|f| match f {
            Finding::Stale { stage, why } => format!("`{stage}`: {why}"),
            Finding::Unbumped { .. } => unreachable!(),
        })
        .collect();
    assert!(
        stale.is_empty(),
        "{TABLE} is out of date ({}); if you meant these changes, re-bless it with `{BLESS}`",
        stale.join("; ")
    );
}

fn row(stage: &str, version: u32, key: &str, output: &str) -> Row {
    Row {
        stage: stage.into(),
        version,
        key: key.into(),
        output: output.into(),
    }
}

/// The guard's own logic: it blames a stage only when its key stayed and its output moved.
#[test]
fn the_guard_blames_only_an_unbumped_output_change() {
    let table = vec![row("a", 1, "k1", "o1"), row("b", 1, "k2", "o2")];
    assert!(check(&table, &table).is_empty());
    // b's code changed what it computes, nothing else did.
    let now = vec![row("a", 1, "k1", "o1"), row("b", 1, "k2", "o3")];
    assert_eq!(
        check(&table, &now),
        vec![Finding::Unbumped {
            stage: "b".into(),
            version: 1
        }]
    );
    // a was bumped and its output changed; b's input changed with it: stale, no blame.
    let now = vec![row("a", 2, "k3", "o4"), row("b", 1, "k4", "o5")];
    let f = check(&table, &now);
    assert_eq!(f.len(), 2);
    assert!(
        f.iter().all(|f| matches!(f, Finding::Stale { .. })),
        "{f:?}"
    );
    // A new stage and a removed one are stale, not blamed.
    let now = vec![row("a", 1, "k1", "o1"), row("c", 1, "k5", "o6")];
    let f = check(&table, &now);
    assert_eq!(f.len(), 2, "{f:?}");
    assert_eq!(parse(&render(&table)), table);
}

#[derive(Default)]
struct Collect(Mutex<Vec<Event>>);

impl Sink for Collect {
    fn event(&self, e: &Event) {
        self.0.lock().unwrap().push(e.clone());
    }
}

fn contains(haystack: &[u8], needle: &str) -> bool {
    haystack
        .windows(needle.len())
        .any(|w| w == needle.as_bytes())
}

#[test]
fn a_crate_version_change_reruns_every_stage_whose_output_carries_it() {
    let ws = Workspace::new();
    let project = glint::project::load(&tiny_project(&ws)).unwrap();
    let store = Store::open(&ws.path().join("cache")).unwrap();
    let sink = Collect::default();
    let engine = Engine {
        store: store.clone(),
        project: "tiny".into(),
        sink: &sink,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: false,
        remote: None,
        inflight: Default::default(),
    };
    // stage → (status, key) of a build that prints `version`.
    let build = |version: &str| -> BTreeMap<String, (Status, Digest)> {
        sink.0.lock().unwrap().clear();
        let mut cx = TileContext::new(&project, &project.tiles[0]).unwrap();
        cx.glint_version = version.to_string();
        build_tile_in(&engine, &cx).unwrap_or_else(|e| panic!("{e}"));
        let events = sink.0.lock().unwrap();
        events
            .iter()
            .filter_map(|e| match e {
                Event::Stage {
                    stage, status, key, ..
                } => Some((stage.clone(), (*status, Digest::from_hex(key).unwrap()))),
                _ => None,
            })
            .collect()
    };
    // A stage's output object and the blobs it names (its large files), end to end.
    let bytes = |key: &Digest| -> Vec<u8> {
        let entry = store.action(key).expect("an action entry");
        let mut all = Vec::new();
        for d in entry.objects() {
            match store.get(d).unwrap() {
                Read_::Hit(b) => all.extend(b),
                other => panic!("object {d}: {other:?}"),
            }
        }
        all
    };
    let (a, b) = ("0.0.0-marker-a", "0.0.0-marker-b");
    let first = build(a);
    let second = build(b);
    // Which outputs carry the version is read from the outputs, not listed here.
    let carrying: BTreeSet<&String> = first
        .iter()
        .filter(|(_, (_, out))| contains(&bytes(out), a))
        .map(|(s, _)| s)
        .collect();
    assert!(
        carrying.len() >= 3,
        "G-code, glTF and report print the version: {carrying:?}"
    );
    for stage in &carrying {
        let (status, out) = &second[*stage];
        assert_eq!(*status, Status::Built, "`{stage}` prints the version");
        assert!(contains(&bytes(out), b), "`{stage}` prints the new version");
    }
    // Nothing prints a version it did not key: no output holds the crate's own.
    for (stage, (_, out)) in &first {
        assert!(
            !contains(&bytes(out), glint::VERSION),
            "`{stage}` prints glint {} without reading it from its parameters",
            glint::VERSION
        );
    }
    // And the expensive stages, which print no version, stay fresh.
    for stage in [
        "arrange",
        "dropcutter",
        "milled",
        "simulate",
        "simulate-milled",
    ] {
        assert_eq!(second[stage].0, Status::Fresh, "`{stage}` must not rerun");
    }
}
