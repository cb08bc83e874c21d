//! The build engine's contract (issue 2; DESIGN.md §3–4), tested through the real binary.

mod common;

use common::*;

#[test]
fn cold_build_writes_the_contract_files_and_second_build_is_all_fresh() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    let dir = ws.out("small").join("spiral");
    for f in [
        "spiral.gcode",
        "spiral.glb",
        "report.json",
        "report.html",
        "spiral.stl",
        "spiral-height.png",
    ] {
        assert!(dir.join(f).is_file(), "missing {f}");
    }
    assert!(ws.out("small").join("index.html").is_file());
    assert!(r.statuses("spiral").values().all(|s| s == "built"));
    // The build runs exactly the stages of the one graph definition.
    let graph: Vec<&str> = glint::pipeline::GRAPH.iter().map(|n| n.name).collect();
    let mut ran: Vec<String> = r.statuses("spiral").into_keys().collect();
    let mut want: Vec<String> = graph.iter().map(|s| s.to_string()).collect();
    ran.sort();
    want.sort();
    assert_eq!(ran, want);
    assert_eq!(r.finished()["success"], true);

    let again = build_json(&p, &[], &[]);
    assert_eq!(again.code, 0);
    let st = again.statuses("spiral");
    assert!(
        !st.is_empty() && st.values().all(|s| s == "fresh"),
        "{st:?}"
    );
}

#[test]
fn edits_rerun_exactly_the_stages_that_read_them() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    assert_eq!(build_json(&p, &[], &[]).code, 0);

    // Feed: the G-code writer ("toolpath") and what reads it.
    edit(&p, "feed = 228.6", "feed = 300.0");
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        r.built("spiral"),
        vec![
            "report".to_string(),
            "tool-blind".to_string(),
            "toolpath".to_string()
        ]
    );
    let why = r.explain("spiral", "toolpath").join("\n");
    assert!(why.contains("machine.feed: 228.6 → 300.0"), "{why}");

    // Dialect: again only the writer, not the drop-cutter.
    edit(&p, "dialect = \"mach3\"", "dialect = \"linuxcnc\"");
    let r = build_json(&p, &[], &[]);
    assert_eq!(
        r.built("spiral"),
        vec![
            "report".to_string(),
            "tool-blind".to_string(),
            "toolpath".to_string()
        ]
    );
    assert!(r
        .explain("spiral", "toolpath")
        .join("\n")
        .contains("machine.dialect: mach3 → linuxcnc"));

    // Seed: sampling and everything after it, not target, deconvolution or recentring.
    edit(&p, "seed = 2009", "seed = 2010");
    let r = build_json(&p, &[], &[]);
    let st = r.statuses("spiral");
    for fresh in ["target", "deconvolve", "recenter", "reference"] {
        assert_eq!(st[fresh], "fresh", "{fresh} must not rerun on a seed edit");
    }
    for built in [
        "sample",
        "arrange",
        "integrate",
        "dropcutter",
        "toolpath",
        "report",
    ] {
        assert_eq!(st[built], "built", "{built} must rerun on a seed edit");
    }
    assert!(r
        .explain("spiral", "sample")
        .join("\n")
        .contains("tile[0].seed: 2009 → 2010"));

    // Comments and whitespace: nothing.
    let text = std::fs::read_to_string(&p).unwrap();
    std::fs::write(
        &p,
        format!(
            "# a new comment\n\n{}\n   \n",
            text.replace("feed = 300.0", "feed   =   300.0   # edited")
        ),
    )
    .unwrap();
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0);
    assert!(r.built("spiral").is_empty(), "{:?}", r.built("spiral"));
}

#[test]
fn a_preview_colour_or_roughness_edit_never_reruns_the_simulations() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let glb = || std::fs::read(ws.out("small").join("spiral/spiral.glb")).unwrap();
    let before = glb();
    for (from, to, key) in [
        (
            "base_color = [0.91, 0.92, 0.92]",
            "base_color = [0.5, 0.6, 0.7]",
            "materials.aluminium.base_color",
        ),
        (
            "roughness = 0.15",
            "roughness = 0.4",
            "materials.aluminium.roughness",
        ),
    ] {
        edit(&p, from, to);
        let r = build_json(&p, &[], &[]);
        assert_eq!(r.code, 0, "{}", r.stderr);
        let st = r.statuses("spiral");
        for fresh in ["simulate", "simulate-milled"] {
            assert_eq!(st[fresh], "fresh", "{key}: {fresh} must not rerun");
        }
        // The preview draws the finish; the report shows the project excerpt.
        assert_eq!(
            r.built("spiral"),
            vec!["preview".to_string(), "report".to_string()],
            "{key}"
        );
        let why = r.explain("spiral", "preview").join("\n");
        assert!(why.contains(key), "{why}");
    }
    assert_ne!(glb(), before, "the preview shows the new finish");
}

#[test]
fn output_is_byte_identical_across_cold_builds_and_thread_counts() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    let mut trees = Vec::new();
    for (i, threads) in ["", "1", "2"].iter().enumerate() {
        let out = ws.path().join(format!("out{i}"));
        let cache = ws.path().join(format!("cache{i}"));
        let mut args = vec![
            "--out",
            out.to_str().unwrap(),
            "--cache",
            cache.to_str().unwrap(),
        ];
        args.retain(|a| !a.is_empty());
        let env: Vec<(&str, &str)> = if threads.is_empty() {
            vec![]
        } else {
            vec![("RAYON_NUM_THREADS", threads)]
        };
        let r = build_json(&p, &args, &env);
        assert_eq!(r.code, 0, "{}", r.stderr);
        trees.push(tree(&out));
    }
    assert!(trees[0].len() > 8);
    for t in &trees[1..] {
        assert_eq!(
            t.keys().collect::<Vec<_>>(),
            trees[0].keys().collect::<Vec<_>>()
        );
        for (k, v) in t {
            assert!(v == &trees[0][k], "{k} differs between builds");
        }
    }
}

#[test]
fn a_corrupted_cache_object_is_detected_rebuilt_and_the_output_is_unchanged() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let before = tree(&ws.out("small"));
    // Flip one byte in every 7th object, so several stages see corruption.
    let objects: Vec<_> = tree(&ws.path().join("cache/cas")).into_keys().collect();
    assert!(objects.len() > 10);
    let victims: Vec<_> = objects.iter().step_by(7).collect();
    for rel in &victims {
        let path = ws.path().join("cache/cas").join(rel);
        let mut b = std::fs::read(&path).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 0x40;
        std::fs::write(&path, b).unwrap();
    }
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let corrupt: Vec<_> = r
        .events
        .iter()
        .filter(|e| e["reason"] == "cache-corrupt")
        .collect();
    assert!(!corrupt.is_empty(), "corruption must be reported");
    assert_eq!(
        tree(&ws.out("small")),
        before,
        "output identical to the clean build"
    );
    // And repaired: the next build is all fresh with no corruption.
    let r = build_json(&p, &[], &[]);
    assert!(r.events.iter().all(|e| e["reason"] != "cache-corrupt"));
    assert!(r.built("spiral").is_empty());
}

fn assert_bad(text: &str, line: usize, key: &str) {
    let ws = Workspace::new();
    let p = ws.write("projects/bad.toml", text);
    let out = glint().arg("build").arg(&p).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("bad.toml:{line}:")),
        "no file:line {line} in\n{stderr}"
    );
    assert!(stderr.contains(key), "key {key} not named in\n{stderr}");
    assert!(
        !ws.path().join("out").exists(),
        "no output folder may be created"
    );
    // JSON diagnostics carry the same.
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 2);
    let d = r
        .events
        .iter()
        .find(|e| e["reason"] == "diagnostic")
        .expect("diagnostic event");
    assert_eq!(d["line"], line);
    assert!(d["key"].as_str().unwrap().contains(key));
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .expect("needle")
        + 1
}

#[test]
fn bad_project_files_exit_2_naming_file_line_and_key() {
    let good = small_project("bad");
    // Syntax error.
    let t = good.replace("feed = 228.6", "feed = = 228.6");
    assert_bad(&t, line_of(&t, "feed = ="), "");
    // Unknown key.
    let t = good.replace("feed = 228.6", "feed = 228.6\nfeeed = 3");
    assert_bad(&t, line_of(&t, "feeed"), "machine.feeed");
    // Wrong type.
    let t = good.replace("feed = 228.6", "feed = \"fast\"");
    assert_bad(&t, line_of(&t, "feed = \"fast\""), "machine.feed");
    // Out of range, top level and inside a tagged target.
    let t = good.replace("feed = 228.6", "feed = -5.0");
    assert_bad(&t, line_of(&t, "feed = -5.0"), "machine.feed");
    let t = good.replacen("width_deg = 2.0", "width_deg = -2.0", 1);
    assert!(
        t.contains("width_deg = -2.0"),
        "the spiral target has width_deg = 2.0"
    );
    assert_bad(
        &t,
        line_of(&t, "width_deg = -2.0"),
        "targets.spiral.width_deg",
    );
    // Hostile: a raster that would not fit in memory is refused at the step it comes from.
    let t = good
        .replace("facets = [12, 12]", "facets = [1000, 1000]")
        .replace("step_along = 0.1", "step_along = 0.01");
    assert_bad(&t, line_of(&t, "step_along = 0.01"), "machine.step_along");
    let t = good.replace("facets = [12, 12]", "facets = [12, 0]");
    assert_bad(&t, line_of(&t, "facets = [12, 0]"), "tile[0].facets[1]");
}

#[test]
fn a_bad_edit_leaves_previous_outputs_untouched() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let before = tree(&ws.out("small"));
    edit(&p, "feed = 228.6", "feed = -1");
    assert_eq!(build_json(&p, &[], &[]).code, 2);
    assert_eq!(tree(&ws.out("small")), before);
    // A target image that is not a PNG is a problem with the project: exit 2 at its key,
    // naming the file.
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("feed = -1", "feed = 228.6");
    let image = text.replace(
        "[targets.spiral]\nkind = \"spiral\"",
        "[targets.spiral]\nkind = \"image\"\npath = \"notpng.png\"\n[targets.unused]\nkind = \"spiral\"",
    );
    std::fs::write(&p, image).unwrap();
    std::fs::write(ws.path().join("projects/notpng.png"), b"this is not a png").unwrap();
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 2, "{}", r.stdout);
    assert!(
        r.stdout.contains("targets.spiral.path") && r.stdout.contains("notpng.png"),
        "names the key and the file: {}",
        r.stdout
    );
    assert_eq!(tree(&ws.out("small")), before);
    // A build failure (not a parse error): a feed the machine cannot run.
    std::fs::write(
        &p,
        text.replace("feed = 228.6", "feed = 1500.0")
            .replace("max_feed = 1524.0", "max_feed = 1000.0"),
    )
    .unwrap();
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 1, "{}", r.stdout);
    let failed = r
        .events
        .iter()
        .find(|e| e["reason"] == "stage-failed")
        .expect("stage-failed");
    assert_eq!(failed["stage"], "toolpath");
    assert!(
        failed["message"].as_str().unwrap().contains("max_feed"),
        "names the limit: {failed}"
    );
    assert_eq!(tree(&ws.out("small")), before);
}

#[test]
fn schema_command_matches_the_committed_schema_and_examples_validate() {
    let out = glint().arg("schema").output().unwrap();
    assert!(out.status.success());
    let committed = std::fs::read_to_string(repo().join("schemas/project.schema.json")).unwrap();
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        committed,
        "schemas/project.schema.json is stale: run `glint schema > schemas/project.schema.json`"
    );
    let schema: serde_json::Value = serde_json::from_str(&committed).unwrap();
    assert_eq!(
        schema["$schema"], "http://json-schema.org/draft-07/schema#",
        "editors (Taplo) understand draft-07"
    );
    let validator = jsonschema::draft7::new(&schema).unwrap();
    let mut n = 0;
    for e in std::fs::read_dir(repo().join("projects"))
        .unwrap()
        .flatten()
    {
        if e.path().extension().is_some_and(|x| x == "toml") {
            let text = std::fs::read_to_string(e.path()).unwrap();
            assert!(
                text.starts_with("#:schema ../schemas/project.schema.json"),
                "{} lacks the #:schema line",
                e.path().display()
            );
            let v: toml::Value = toml::from_str(&text).unwrap();
            let j = serde_json::to_value(v).unwrap();
            let errors: Vec<String> = validator
                .iter_errors(&j)
                .map(|e| format!("{} at {}", e, e.instance_path))
                .collect();
            assert!(errors.is_empty(), "{}: {errors:?}", e.path().display());
            n += 1;
        }
    }
    assert!(n >= 6, "expected the example projects, found {n}");
}

#[test]
fn report_schema_is_current_and_a_report_validates_against_it() {
    let out = glint().args(["schema", "report"]).output().unwrap();
    assert!(out.status.success());
    let committed = std::fs::read_to_string(repo().join("schemas/report.schema.json")).unwrap();
    assert_eq!(
        String::from_utf8(out.stdout).unwrap(),
        committed,
        "schemas/report.schema.json is stale: run `glint schema report > schemas/report.schema.json`"
    );
    let schema: serde_json::Value = serde_json::from_str(&committed).unwrap();
    let validator = jsonschema::draft7::new(&schema).unwrap();
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ws.out("small").join("spiral/report.json")).unwrap())
            .unwrap();
    let errors: Vec<String> = validator
        .iter_errors(&report)
        .map(|e| format!("{e} at {}", e.instance_path))
        .collect();
    assert!(errors.is_empty(), "{errors:?}");
    // The schema is strict: an unknown key or a missing contract key fails.
    let mut extra = report.clone();
    extra["metrics"]["A_v_typo"] = serde_json::json!(1.0);
    assert!(!validator.is_valid(&extra));
    let mut missing = report;
    missing["fidelity"]
        .as_object_mut()
        .unwrap()
        .remove("milled");
    assert!(!validator.is_valid(&missing));
}

#[test]
fn graph_marks_fresh_and_stale_stages() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    let dot = |p: &std::path::Path| {
        String::from_utf8(glint().arg("graph").arg(p).output().unwrap().stdout).unwrap()
    };
    let before = dot(&p);
    assert!(before.starts_with("digraph glint"));
    assert!(before.contains("\"spiral/target\" [label=\"target\\nstale\""));
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let after = dot(&p);
    assert!(!after.contains("stale"), "{after}");
    assert!(after.contains("\"spiral/dropcutter\" -> \"spiral/toolpath\""));
}

#[test]
fn init_check_cache_stats_and_gc() {
    let ws = Workspace::new();
    let out = glint()
        .args(["init", "demo", "--dir"])
        .arg(ws.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = ws.path().join("demo.toml");
    let out = glint().arg("check").arg(&p).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cache = ws.path().join("c");
    let r = build_json(&p, &["--cache", cache.to_str().unwrap()], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let stats = glint()
        .args(["cache", "stats", "--cache"])
        .arg(&cache)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&stats.stdout);
    assert!(s.contains("objects:"), "{s}");
    let gc = glint()
        .args(["cache", "gc", "--max-size", "0", "--cache"])
        .arg(&cache)
        .output()
        .unwrap();
    assert!(gc.status.success());
    assert!(String::from_utf8_lossy(&gc.stdout).contains("0 B remain"));
    // A gc'd cache simply rebuilds.
    let r = build_json(&p, &["--cache", cache.to_str().unwrap()], &[]);
    assert_eq!(r.code, 0);
    assert!(!r.built("ring").is_empty());
}

#[test]
fn unsafe_machine_settings_fail_the_tile_and_write_no_gcode() {
    let cases = [
        (
            "envelope = [228.6, 146.05, 152.4]",
            "envelope = [10.0, 146.05, 152.4]",
            "envelope",
        ),
        ("feed = 228.6", "feed = 2000.0", "max_feed"),
        ("flute_length = 11.0", "flute_length = 0.5", "flute"),
    ];
    for (from, to, limit) in cases {
        let ws = Workspace::new();
        let p = ws.write(
            "projects/small.toml",
            &small_project("small").replace(from, to),
        );
        let r = build_json(&p, &[], &[]);
        assert_eq!(r.code, 1, "{to}: {}", r.stdout);
        // The tool-blind comparison's chain runs beside the tile's own and fails as well,
        // in either order; the tile's own failure is the one that must name the limit.
        let failures: Vec<_> = r
            .events
            .iter()
            .filter(|e| e["reason"] == "stage-failed")
            .collect();
        assert!(
            failures
                .iter()
                .all(|e| e["tile"] == "spiral" || e["tile"] == "spiral~tool-blind"),
            "{to}: {failures:?}"
        );
        let failed = failures
            .iter()
            .find(|e| e["tile"] == "spiral")
            .expect("the tile's own stage-failed");
        let msg = failed["message"].as_str().unwrap();
        assert!(
            msg.contains(limit),
            "{to}: message must name the limit: {msg}"
        );
        assert!(
            !ws.out("small").join("spiral").exists(),
            "{to}: no output folder, no G-code"
        );
    }
}

#[test]
fn roughing_passes_come_before_the_finish_and_stay_above_it() {
    let ws = Workspace::new();
    let text = small_project("small").replace(
        "tool = \"dremel-125\"",
        "tool = \"dremel-125\"\nroughing = { stepdown = 0.5, stock_to_leave = 0.2, stepover = 0.3 }",
    );
    let p = ws.write("projects/small.toml", &text);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    let gcode = std::fs::read_to_string(ws.out("small").join("spiral/spiral.gcode")).unwrap();
    let rough = gcode.find("rough").expect("a roughing pass");
    let finish = gcode.find("finish").expect("a finishing pass");
    assert!(rough < finish, "roughing comes first");
    // Turning roughing off reruns the drop-cutter (it changes the path), not the design.
    std::fs::write(&p, small_project("small")).unwrap();
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.statuses("spiral")["arrange"], "fresh");
    assert_eq!(r.statuses("spiral")["dropcutter"], "built");
    assert!(r
        .explain("spiral", "dropcutter")
        .iter()
        .any(|l| l.starts_with("machine.roughing")));
}

/// `glint export-sim` writes the surfaces exactly as the tracer saw them and what it
/// measured (the Mitsuba cross-check in CI reads these), consistent with report.json.
#[test]
fn export_sim_writes_the_traced_surfaces_and_the_exit_distributions() {
    let ws = Workspace::new();
    // Tile seed 2: a design whose compensation loop keeps iteration 1 (as-milled W1 2.568°
    // then 2.533°), so the export's design can be told from the loop's first.
    let text = small_project("small").replacen("seed = 2009\n", "seed = 2\n", 1);
    let p = ws.write("projects/small.toml", &text);
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let out = ws.path().join("xchk");
    let r = glint()
        .args(["export-sim"])
        .arg(&p)
        .arg("--out")
        .arg(&out)
        .args(["--rays", "5000"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let dir = out.join("spiral");
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join(f)).unwrap()).unwrap()
    };
    let (designed, head, g) = (
        read("designed.json"),
        read("milled.json"),
        read("glint.json"),
    );
    let (w, h) = (
        designed["w"].as_u64().unwrap(),
        designed["h"].as_u64().unwrap(),
    );
    assert_eq!((w, h), (12, 12));
    assert_eq!(designed["p"].as_array().unwrap().len() as u64, w * h);
    // The as-milled raster is one period of the tile: nx·dx is the tile's width.
    let (nx, ny) = (head["nx"].as_u64().unwrap(), head["ny"].as_u64().unwrap());
    let size = w as f64 * designed["facet_size_mm"].as_f64().unwrap();
    assert!((nx as f64 * head["dx_mm"].as_f64().unwrap() - size).abs() < 1e-9);
    let z = std::fs::read(dir.join("milled.f32")).unwrap();
    assert_eq!(z.len() as u64, 4 * nx * ny);
    // Every reflected ray is somewhere: on the grid or on the rim.
    let n = g["grid"]["n"].as_u64().unwrap();
    for which in ["designed", "milled"] {
        let s = &g[which];
        assert_eq!(s["rays"], 5000);
        let sum = |k: &str| -> f64 {
            s[k].as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .sum()
        };
        assert_eq!(s["grid_mass"].as_array().unwrap().len() as u64, n * n);
        let total = sum("grid_mass") + sum("rim_mass");
        let refl = s["reflected"].as_f64().unwrap();
        assert!((total - refl).abs() < 1e-9, "{which}: {total} vs {refl}");
        let out_frac = s["fidelity"]["outside_fraction"].as_f64().unwrap();
        assert!((out_frac - sum("rim_mass") / refl).abs() < 1e-12);
    }
    let alpha = g["material"]["beckmann_alpha"].as_f64().unwrap();
    let sigma = g["material"]["sigma_deg"].as_f64().unwrap();
    assert!((alpha - 2f64.sqrt() * sigma.to_radians()).abs() < 1e-15);
    // The project's own results were not touched: its report still has its own ray count.
    let rep: serde_json::Value =
        serde_json::from_slice(&std::fs::read(ws.out("small").join("spiral/report.json")).unwrap())
            .unwrap();
    assert_eq!(rep["fidelity"]["designed"]["rays"], 20000);
    // The exported design is the one the build kept, not the compensation loop's first.
    assert!(
        rep["compensation"]["chosen"].as_u64().unwrap() >= 1,
        "this project should keep a compensated iteration (pick another tile seed)"
    );
    let flat = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .flat_map(|row| row.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
            .collect()
    };
    let as_f64 = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    for k in ["p", "q"] {
        assert_eq!(as_f64(&designed[k]), flat(&rep["arrangement"][k]), "{k}");
    }
}

/// Issue 12: the report compares the tool-aware arrangement with a tool-blind one of the same
/// samples; `tool_aware = false` is that tool-blind chain itself (so it is fresh); `max_depth`
/// is met exactly, and a depth no facet can fit in is exit 2 at its key.
#[test]
fn tool_aware_comparison_and_max_depth() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &small_project("small"));
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r
        .statuses("spiral~tool-blind")
        .contains_key("simulate-milled"));
    let report = |ws: &Workspace| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(ws.out("small").join("spiral/report.json")).unwrap())
            .unwrap()
    };
    let on = report(&ws);
    let t = &on["tool_aware"];
    assert_eq!(t["enabled"], true);
    for v in ["on", "off"] {
        for s in ["designed", "milled"] {
            assert!(t[v][s]["w1_exact_deg"].as_f64().unwrap() > 0.0, "{v}.{s}");
            assert!(t[v][s]["central_excess"].is_number(), "{v}.{s}");
        }
        assert!(t[v]["minutes"].as_f64().unwrap() > 0.0);
        assert!(t[v]["depth_start"].is_null(), "{v}: no max_depth");
    }
    // The tile's own figures are the "on" ones; the tool-blind arrangement is another.
    assert_eq!(t["on"]["milled"]["l1"], on["fidelity"]["milled"]["l1"]);
    assert_eq!(t["on"]["depth_mm"], on["metrics"]["depth_mm"]);
    assert_ne!(t["on"]["A_v"], t["off"]["A_v"]);
    assert!(ws
        .out("small")
        .join("spiral/sim-milled-tool-blind.png")
        .exists());

    edit(
        &p,
        "slope_limit_deg = 65.0",
        "slope_limit_deg = 65.0\ntool_aware = false",
    );
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        r.statuses("spiral")["arrange"],
        "fresh",
        "the comparison's chain is reused"
    );
    assert!(r.statuses("spiral~tool-blind").is_empty());
    let off = report(&ws);
    assert!(off["tool_aware"]["on"].is_null());
    assert_eq!(off["tool_aware"]["off"], t["off"]);
    assert_eq!(off["metrics"]["A_v"], t["off"]["A_v"]);

    // A depth below what either arrangement reaches by itself is met by both.
    let natural = t["on"]["depth_mm"]
        .as_f64()
        .unwrap()
        .min(t["off"]["depth_mm"].as_f64().unwrap());
    let limit = (0.8 * natural * 1000.0).round() / 1000.0;
    edit(
        &p,
        "tool_aware = false",
        &format!("tool_aware = true\nmax_depth = {limit}"),
    );
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let d = report(&ws);
    for v in ["on", "off"] {
        let depth = d["tool_aware"][v]["depth_mm"].as_f64().unwrap();
        assert!(depth <= limit && depth > 0.0, "{v}: {depth} vs {limit}");
        // Which depth-bounded arrangement was kept, and for how many domes a side.
        let start = d["tool_aware"][v]["depth_start"].as_str().unwrap();
        assert!(["domes", "blocks"].contains(&start), "{v}: {start}");
        assert!(d["tool_aware"][v]["domes"].as_u64().unwrap() >= 1);
    }

    // No arrangement fits a facet that alone spans more: exit 2 at the key, saying how much.
    edit(&p, &format!("max_depth = {limit}"), "max_depth = 0.01");
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 2, "{}", r.stdout);
    let diag = r
        .events
        .iter()
        .find(|e| e["reason"] == "diagnostic")
        .expect("a diagnostic");
    assert_eq!(diag["key"], "design.max_depth");
    assert!(diag["line"].as_u64().unwrap() > 0);
    assert!(diag["message"].as_str().unwrap().contains("needs at least"));
    assert_eq!(
        report(&ws),
        d,
        "a failed build leaves the outputs as they were"
    );
}
