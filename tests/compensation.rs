//! Issue 12, item 2: the compensation loop. It keeps the iteration whose as-milled exact W1
//! to the reference is lowest among those whose designed A_v stays within 10 % of iteration
//! 0's (issues 12, 14), runs every step as a keyed stage (a second build is all
//! fresh) and is deterministic (a cold build elsewhere, on one thread, gives the same bytes).

mod common;

use common::*;

fn report(ws: &Workspace) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(ws.out("small").join("spiral/report.json")).unwrap())
        .unwrap()
}

fn with_iterations(n: u32) -> String {
    small_project("small").replace(
        "slope_limit_deg = 65.0",
        &format!("slope_limit_deg = 65.0\ncompensation = {{ iterations = {n} }}"),
    )
}

#[test]
fn the_loop_keeps_its_best_iteration_and_is_incremental_and_deterministic() {
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &with_iterations(3));
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.statuses("spiral")["compensate"], "built");
    let rep = report(&ws);
    let c = &rep["compensation"];
    let steps = c["as_milled"].as_array().unwrap();
    let run = c["iterations_run"].as_u64().unwrap() as usize;
    assert!((1..=3).contains(&run), "{c}");
    assert_eq!(steps.len(), run + 1);
    let w1: Vec<f64> = steps
        .iter()
        .map(|s| s["w1_exact_deg"].as_f64().unwrap())
        .collect();
    // An iteration may be kept only if its designed A_v is within 10 % of iteration 0's;
    // the kept one is the lowest W1 of those.
    let a_v = |k: usize| steps[k]["A_v"].as_f64().unwrap();
    let keeps = |k: usize| a_v(k) <= a_v(0) * 1.10;
    let chosen = c["chosen"].as_u64().unwrap() as usize;
    assert!(keeps(chosen), "{c}");
    assert!((0..=run).all(|k| !keeps(k) || w1[k] >= w1[chosen]), "{c}");
    // The tile's own figures are the kept iteration's.
    assert_eq!(
        rep["fidelity"]["milled"]["w1_exact_deg"].as_f64().unwrap(),
        w1[chosen]
    );
    assert_eq!(
        rep["fidelity"]["milled"]["central_excess"],
        steps[chosen]["central_excess"]
    );
    assert_eq!(rep["metrics"]["A_v"], steps[chosen]["A_v"]);
    assert_eq!(rep["metrics"]["V_count"], steps[chosen]["V_count"]);
    // It stopped at the budget or at the first iteration that did not improve or lost
    // design quality.
    if run < 3 {
        assert!(
            chosen < run && (w1[run] >= w1[chosen] || !keeps(run)),
            "{c}"
        );
    }
    // Every iteration is milled and simulated as milled; only the kept one is written as
    // G-code and simulated as designed (the others' would be thrown away).
    let runs = |stage: &str| {
        r.stage_events("spiral", stage)
            .filter(|e| e["status"] == "built")
            .count()
    };
    assert_eq!(runs("simulate-milled"), run + 1);
    assert_eq!((runs("toolpath"), runs("simulate")), (1, 1));

    // Incremental: every iteration's stages are keyed, so nothing reruns.
    let again = build_json(&p, &[], &[]);
    assert_eq!(again.code, 0, "{}", again.stderr);
    for tile in ["spiral", "spiral~tool-blind"] {
        assert!(
            again.built(tile).is_empty(),
            "{tile}: {:?}",
            again.built(tile)
        );
    }

    // Deterministic: a cold build in another workspace, on one thread, writes the same bytes.
    let other = Workspace::new();
    let q = other.write("projects/small.toml", &with_iterations(3));
    let r1 = build_json(&q, &[], &[("RAYON_NUM_THREADS", "1")]);
    assert_eq!(r1.code, 0, "{}", r1.stderr);
    assert_eq!(tree(&ws.out("small")), tree(&other.out("small")));

    // Iteration 0 is the design without compensation: `iterations = 0` builds exactly it.
    edit(
        &q,
        "compensation = { iterations = 3 }",
        "compensation = { iterations = 0 }",
    );
    let r0 = build_json(&q, &[], &[]);
    assert_eq!(r0.code, 0, "{}", r0.stderr);
    assert!(!r0.statuses("spiral").contains_key("compensate"));
    let off = report(&other);
    assert!(off["compensation"].is_null());
    assert_eq!(
        off["fidelity"]["milled"]["w1_exact_deg"].as_f64().unwrap(),
        w1[0]
    );
    assert_eq!(r0.statuses("spiral")["simulate-milled"], "fresh");
}

/// Tool-blind designs are never compensated: the loop corrects for the tool.
#[test]
fn tool_blind_designs_are_not_compensated() {
    let ws = Workspace::new();
    let p = ws.write(
        "projects/small.toml",
        &with_iterations(2).replace(
            "slope_limit_deg = 65.0",
            "slope_limit_deg = 65.0\ntool_aware = false",
        ),
    );
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(!r.statuses("spiral").contains_key("compensate"));
    assert!(report(&ws)["compensation"].is_null());
}
