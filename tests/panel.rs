//! `[panel]` (issue 14): validation at file:line:key, identical tiles computed once, and
//! the panel program checked against every tile's design with the independent oracle.

mod common;

use common::oracle::{check_move, parse_gcode, Design, Oracle, Profile};
use common::*;
use serde_json::Value;

/// The small spiral with a second tile `b` of different settings, and `[panel]` appended.
fn panel_project(name: &str, panel: &str) -> String {
    let mut t = small_project(name);
    t.push_str("\n[[tile]]\nname = \"b\"\ntarget = \"spiral\"\nfacets = [10, 12]\nseed = 7\n");
    t.push_str("arrangement = { sweeps = 100, restarts = 1 }\n");
    t.push_str(panel);
    t
}

/// `glint check` fails with exit 2 naming `key` at the line holding `needle`.
fn assert_refused(text: &str, needle: &str, key: &str, says: &str) {
    let ws = Workspace::new();
    let p = ws.write("projects/bad.toml", text);
    let out = glint().arg("check").arg(&p).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    let line = text
        .lines()
        .position(|l| l.contains(needle))
        .expect("needle")
        + 1;
    assert!(
        stderr.contains(&format!("bad.toml:{line}:")),
        "no bad.toml:{line} in\n{stderr}"
    );
    assert!(stderr.contains(key), "key {key} not named in\n{stderr}");
    assert!(stderr.contains(says), "`{says}` not said in\n{stderr}");
}

#[test]
fn panel_mistakes_are_diagnostics_at_their_keys() {
    let p = |s: &str| panel_project("bad", s);
    assert_refused(
        &p("\n[panel]\ngrid = [[\"spiral\", \"nope\"]]\n"),
        "grid = [[",
        "panel.grid[0][1]",
        "no tile named `nope`",
    );
    assert_refused(
        &p("\n[panel]\ngrid = [[\"\", \"\"], [\"\"]]\n"),
        "grid = [[",
        "panel.grid",
        "places no tile",
    );
    assert_refused(
        &p("\n[panel]\ngrid = [[\"spiral\"]]\ngap = -1.0\n"),
        "gap = -1",
        "panel.gap",
        "",
    );
    // b (10 facets of 1.016 mm wide) at x = 5 overlaps the spiral at x = 0.
    assert_refused(
        &p("\n[panel]\npositions = [{ tile = \"spiral\", at = [0, 0] },\n  { tile = \"b\", at = [5, 3] }]\n"),
        "tile = \"b\"",
        "panel.positions[1].at",
        "overlaps",
    );
    // Apart, but closer than the gap asked for.
    assert_refused(
        &p("\n[panel]\ngap = 2.0\npositions = [{ tile = \"spiral\", at = [0, 0] },\n  { tile = \"b\", at = [13.0, 0] }]\n"),
        "tile = \"b\"",
        "panel.positions[1].at",
        "from tile `spiral`",
    );
    assert_refused(
        &p("\n[panel]\ngrid = [[\"spiral\"]]\npositions = [{ tile = \"b\", at = [0, 0] }]\n"),
        "[panel]",
        "panel",
        "not both",
    );
    // 20 copies of a 12.192 mm tile do not fit the 228.6 mm envelope.
    let row = vec!["\"spiral\""; 20].join(", ");
    assert_refused(
        &p(&format!("\n[panel]\ngrid = [[{row}]]\n")),
        "[panel]",
        "panel",
        "envelope",
    );
    assert_refused(
        &p("\n[panel]\ngrid = [[\"spiral\"]]\norigin = [-1.0, 0]\n"),
        "origin = [-1",
        "panel.origin[0]",
        "negative",
    );
    // Hostile shapes never panic: a huge grid is refused by count.
    let big = format!(
        "\n[panel]\ngrid = [{}]\n",
        vec![format!("[{}]", vec!["\"b\""; 100].join(",")); 64].join(",")
    );
    assert_refused(&p(&big), "grid = [[", "panel.grid", "cells");
}

/// Key of each stage of `tile`, from the build's events.
fn keys(r: &Run, tile: &str) -> std::collections::BTreeMap<String, String> {
    r.events
        .iter()
        .filter(|e| e["reason"] == "stage" && e["tile"] == tile)
        .map(|e| {
            (
                e["stage"].as_str().unwrap().to_string(),
                e["key"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

#[test]
fn tiles_with_the_same_settings_share_their_stages_whatever_their_name() {
    let ws = Workspace::new();
    // `twin` repeats the spiral's settings, written in its own `[[tile]]`.
    let mut text = small_project("twins");
    text.push_str(
        "\n[[tile]]\nname = \"twin\"\ntarget = \"spiral\"\nfacets = [12, 12]\nseed = 2009\n",
    );
    text.push_str("arrangement = { sweeps = 100, restarts = 1 }\n");
    let p = ws.write("projects/twins.toml", &text);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let (a, b) = (keys(&r, "spiral"), keys(&r, "twin"));
    for stage in [
        "target",
        "sample",
        "arrange",
        "integrate",
        "dropcutter",
        "simulate",
    ] {
        assert_eq!(a[stage], b[stage], "{stage}: equal settings, equal keys");
    }
    // The program's header and the report print the tile's name: those differ.
    assert_ne!(a["toolpath"], b["toolpath"]);
    assert_ne!(a["report"], b["report"]);
    // Computed once: of the two evaluations of each shared key, exactly one was built.
    let (sa, sb) = (r.statuses("spiral"), r.statuses("twin"));
    for stage in ["arrange", "dropcutter", "simulate"] {
        let built = [&sa[stage], &sb[stage]]
            .iter()
            .filter(|s| s.as_str() == "built")
            .count();
        assert_eq!(built, 1, "{stage}: {} and {}", sa[stage], sb[stage]);
    }
    // A different seed is a different design.
    let other = text.replacen(
        "name = \"twin\"\ntarget = \"spiral\"\nfacets = [12, 12]\nseed = 2009",
        "name = \"twin\"\ntarget = \"spiral\"\nfacets = [12, 12]\nseed = 2010",
        1,
    );
    let p2 = ws.write(
        "projects/twins2.toml",
        &other.replace("name = \"twins\"", "name = \"twins2\""),
    );
    let r2 = build_json(&p2, &[], &[]);
    assert_eq!(r2.code, 0, "{}", r2.stderr);
    assert_ne!(keys(&r2, "twin")["sample"], keys(&r2, "spiral")["sample"]);
}

/// `(name, corner)` of each placement, from the program's header.
fn placements(gcode: &str) -> Vec<(String, [f64; 2])> {
    gcode
        .lines()
        .take_while(|l| l.starts_with('('))
        .filter_map(|l| {
            let l = l.trim_start_matches('(').trim_end_matches(')');
            let rest = l.strip_prefix("tile ")?;
            let (_, rest) = rest.split_once(": ")?;
            let (name, rest) = rest.split_once(" at X")?;
            let (x, rest) = rest.split_once(" Y")?;
            let y = rest.split(',').next()?;
            Some((name.to_string(), [x.parse().ok()?, y.parse().ok()?]))
        })
        .collect()
}

#[test]
fn the_panel_program_stays_above_every_tile_and_at_safe_z_between_them() {
    let ws = Workspace::new();
    let text = panel_project(
        "pan",
        "\n[panel]\ngrid = [[\"spiral\", \"b\"], [\"b\", \"spiral\"]]\ngap = 2.0\norigin = [3.0, 4.0]\n",
    );
    let p = ws.write("projects/pan.toml", &text);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    let panel = &r.finished()["panel"];
    assert_eq!(panel["ok"], true, "{panel}");
    assert_eq!(panel["tiles"], 4);
    assert_eq!(panel["distinct"], 2);
    let out = ws.out("pan");
    let gcode = std::fs::read_to_string(out.join("panel.gcode")).unwrap();
    let places = placements(&gcode);
    // Rows as on a page: the first row is at the back (larger y).
    let (s, b) = (12.0 * 1.016, 10.0 * 1.016);
    let want = [
        ("spiral", [3.0, 4.0 + s + 2.0]),
        ("b", [3.0 + s + 2.0, 4.0 + s + 2.0]),
        ("b", [3.0, 4.0]),
        ("spiral", [3.0 + s + 2.0, 4.0]),
    ];
    assert_eq!(places.len(), 4, "{places:?}");
    for ((n, at), (wn, wat)) in places.iter().zip(want) {
        assert_eq!(n, wn);
        assert!(
            (at[0] - wat[0]).abs() < 1e-3 && (at[1] - wat[1]).abs() < 1e-3,
            "{at:?} {wat:?}"
        );
    }
    let report = |t: &str| -> Value {
        serde_json::from_slice(&std::fs::read(out.join(t).join("report.json")).unwrap()).unwrap()
    };
    let tool = Profile::from_report(&report("spiral")["toolpath"]["tool"]);
    let oracles: Vec<(Oracle, [f64; 2], [f64; 2])> = places
        .iter()
        .map(|(n, at)| {
            let d = Design::from_report(&report(n));
            let size = [d.w as f64 * d.s, d.h as f64 * d.s];
            (Oracle::new(d, tool), *at, size)
        })
        .collect();
    assert!((oracles[1].2[0] - b).abs() < 1e-9);
    let inside = |pt: [f64; 3], k: usize| {
        let (_, at, size) = &oracles[k];
        (0..2).all(|i| pt[i] >= at[i] - 1e-3 && pt[i] <= at[i] + size[i] + 1e-3)
    };
    let safe_z = 2.0;
    let moves = parse_gcode(&gcode);
    let mut cuts = 0;
    let mut between = 0;
    for m in &moves {
        let home = (0..4).find(|&k| inside(m.from, k) && inside(m.to, k));
        if !m.feed {
            // A rapid that moves in XY does so at safe Z.
            if (m.from[0], m.from[1]) != (m.to[0], m.to[1]) {
                assert!(
                    m.from[2] >= safe_z - 1e-9 && m.to[2] >= safe_z - 1e-9,
                    "{m:?}"
                );
                if home.is_none() {
                    between += 1;
                }
            }
            continue;
        }
        let k = home.unwrap_or_else(|| panic!("a cutting move leaves every tile: {m:?}"));
        cuts += 1;
        let (o, at, _) = &oracles[k];
        let local = common::oracle::Move {
            from: [m.from[0] - at[0], m.from[1] - at[1], m.from[2]],
            to: [m.to[0] - at[0], m.to[1] - at[1], m.to[2]],
            feed: true,
        };
        let f = check_move(o, &local, 0.01);
        assert!(
            f.below_mm <= 1e-3,
            "{:.4} µm under tile {k}'s surface at {:?}",
            f.below_mm * 1e3,
            f.at
        );
        // The other tiles: the tool's flank over their nearest point stays above their top
        // (Z = 0), so no neighbour is cut.
        for (j, (_, bt, bs)) in oracles.iter().enumerate().filter(|(j, _)| *j != k) {
            for pt in [m.from, m.to] {
                let dx = (bt[0] - pt[0]).max(pt[0] - (bt[0] + bs[0])).max(0.0);
                let dy = (bt[1] - pt[1]).max(pt[1] - (bt[1] + bs[1])).max(0.0);
                let flank = pt[2] + tool.f(dx.hypot(dy));
                assert!(flank >= -1e-6, "tile {j} cut by a move of tile {k}: {m:?}");
            }
        }
    }
    assert!(cuts > 1000, "{cuts} cutting moves");
    assert!(between >= 3, "{between} rapids between tiles");
    // The preview: one mesh per distinct tile, a node per placement.
    let glb = std::fs::read(out.join("panel.glb")).unwrap();
    let (doc, _, _) = gltf::import_slice(&glb).expect("valid panel.glb");
    assert_eq!(doc.meshes().count(), 2);
    assert_eq!(doc.nodes().filter(|n| n.mesh().is_some()).count(), 4);
    let page = std::fs::read_to_string(out.join("panel.html")).unwrap();
    assert!(page.contains("4 tiles, 2 distinct designs"), "{page}");
    let index = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(index.contains("href=\"panel.html\""));
}
