//! CI checker for a tile's G-code, independent of glint's machining code: it compiles the
//! test suite's oracle (`tests/common/oracle.rs`, an exact drop-cutter written the other
//! way round) and nothing of glint's library.
//!
//! ```text
//! check_moves PROJECT.toml TILE_DIR [CANON] [--sample FRACTION]
//! ```
//!
//! Reads `TILE_DIR/report.json` (the designed facets and the tool, DESIGN.md §4) and
//! `TILE_DIR/<tile>.gcode`. With `CANON`, the canonical machine calls LinuxCNC's
//! interpreter printed for that program (`rs274 -g`), it checks the interpreter's moves:
//!
//! - the interpreter made exactly the program's moves: one canonical call per move line,
//!   rapid for G0 and feed for G1, each end point equal to the program's within the print
//!   rounding (4 decimals in program units: ±1.27 µm in inch programs);
//! - rapids move in XY only above the part (Z > 0) and never descend into it;
//! - cuts stay inside the panel and no deeper than the design's lowest point;
//! - points at most a tenth of the machine step apart along every cutting move (or a
//!   seeded random `FRACTION` of them) lie at most 1 µm below the exact drop-cutter
//!   surface. This is checked twice: on the program's own numbers, which the interpreter
//!   was just shown to execute (1 µm exactly), and on the printed numbers themselves, where
//!   the print rounding is allowed explicitly: 1 µm + the Z rounding + the most the drop
//!   surface can rise over the X/Y rounding (k·√2·r for a cone of flank slope k).
//!
//! Without `CANON` it runs the dense check on the program's own moves. Exit status 1 on
//! any failure, with the reason.

#[path = "../tests/common/oracle.rs"]
mod oracle;

use oracle::{check_move, gcode_targets, parse_canon, parse_gcode, Design, Move, Oracle, Profile};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// What the project file says that report.json does not: units, the machine step, the
/// tile's repeat.
struct Machine {
    step_mm: f64,
    panel_mm: [f64; 2],
    /// Half a unit of the 4th decimal in program units, in mm.
    print_half_unit_mm: f64,
}

fn machine(project: &Path, tile: &str, report: &serde_json::Value) -> Result<Machine, String> {
    let text = std::fs::read_to_string(project).map_err(|e| format!("{project:?}: {e}"))?;
    let t: toml::Value = text.parse().map_err(|e| format!("{project:?}: {e}"))?;
    let inch = |v: Option<&toml::Value>| v.and_then(|u| u.as_str()) == Some("inch");
    let project_mm = if inch(t.get("project").and_then(|p| p.get("units"))) {
        25.4
    } else {
        1.0
    };
    let m = t.get("machine").ok_or("no [machine]")?;
    let program_inch = match m.get("units") {
        Some(u) => inch(Some(u)),
        None => project_mm == 25.4,
    };
    let num = |v: &toml::Value| v.as_float().or(v.as_integer().map(|i| i as f64));
    let step_along = m
        .get("step_along")
        .and_then(num)
        .ok_or("machine.step_along")?;
    let step_across = m
        .get("step_across")
        .and_then(num)
        .ok_or("machine.step_across")?;
    let repeat_of = |v: Option<&toml::Value>| {
        v.and_then(|r| r.as_array()).map(|a| {
            [
                a[0].as_integer().unwrap_or(1) as f64,
                a[1].as_integer().unwrap_or(1) as f64,
            ]
        })
    };
    let tile_table = t
        .get("tile")
        .and_then(|a| a.as_array())
        .and_then(|a| {
            a.iter()
                .find(|x| x.get("name").and_then(|n| n.as_str()) == Some(tile))
        })
        .ok_or_else(|| format!("no [[tile]] named {tile}"))?;
    let repeat = repeat_of(tile_table.get("repeat"))
        .or_else(|| repeat_of(t.get("defaults").and_then(|d| d.get("repeat"))))
        .unwrap_or([1.0, 1.0]);
    let size = report["tile_size_mm"].as_array().ok_or("tile_size_mm")?;
    let size = [size[0].as_f64().unwrap(), size[1].as_f64().unwrap()];
    Ok(Machine {
        step_mm: step_along.min(step_across) * project_mm,
        panel_mm: [size[0] * repeat[0], size[1] * repeat[1]],
        print_half_unit_mm: 0.5e-4 * if program_inch { 25.4 } else { 1.0 },
    })
}

/// Seeded choice of moves: every one when `fraction` ≥ 1.
fn sample(moves: &[Move], fraction: f64) -> Vec<usize> {
    let mut seed = 0x2009_0803_u64;
    (0..moves.len())
        .filter(|_| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            fraction >= 1.0 || ((seed >> 11) as f64 / (1u64 << 53) as f64) < fraction
        })
        .collect()
}

/// The dense check over the chosen cutting moves: (worst below, where, points, moves).
fn dense(
    oracle: &Oracle,
    moves: &[Move],
    chosen: &[usize],
    spacing: f64,
) -> (f64, [f64; 3], u64, usize) {
    let cuts: Vec<&Move> = chosen
        .iter()
        .map(|&i| &moves[i])
        .filter(|m| m.feed)
        .collect();
    let found: Vec<_> = cuts
        .par_iter()
        .map(|m| check_move(oracle, m, spacing))
        .collect();
    let points = found.iter().map(|f| f.points).sum();
    let worst = found
        .iter()
        .fold(None, |w: Option<&oracle::Finding>, f| match w {
            Some(w) if w.below_mm >= f.below_mm => Some(w),
            _ => Some(f),
        });
    match worst {
        Some(w) => (w.below_mm, w.at, points, cuts.len()),
        None => (f64::NEG_INFINITY, [0.0; 3], 0, 0),
    }
}

fn run(args: &[String]) -> Result<(), String> {
    let mut fraction = 1.0;
    let mut pos = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--sample" {
            fraction = it
                .next()
                .and_then(|v| v.parse().ok())
                .ok_or("--sample needs a fraction")?;
        } else {
            pos.push(PathBuf::from(a));
        }
    }
    let (project, dir) = match pos.as_slice() {
        [p, d] | [p, d, _] => (p, d),
        _ => return Err("usage: check_moves PROJECT.toml TILE_DIR [CANON] [--sample F]".into()),
    };
    let tile = dir
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or("tile folder name")?
        .to_string();
    let read = |p: &Path| std::fs::read_to_string(p).map_err(|e| format!("{p:?}: {e}"));
    let report: serde_json::Value =
        serde_json::from_str(&read(&dir.join("report.json"))?).map_err(|e| e.to_string())?;
    let m = machine(project, &tile, &report)?;
    let design = Design::from_report(&report);
    let depth = design.top() - design.bottom();
    let tool = Profile::from_report(&report["toolpath"]["tool"]);
    let oracle = Oracle::new(design, tool);
    let program_text = read(&dir.join(format!("{tile}.gcode")))?;
    let program = parse_gcode(&program_text);
    let spacing = m.step_mm / 10.0;
    let chosen = sample(&program, fraction);
    let label = format!("{}/{tile}", project.file_stem().unwrap().to_string_lossy());
    let mut failures = Vec::new();

    let (worst, at, points, n) = dense(&oracle, &program, &chosen, spacing);
    println!(
        "{label}: {n} cutting moves, {points} points at ≤ {:.5} mm: worst {:.3} µm below the drop surface at {at:.5?}",
        spacing,
        worst * 1e3
    );
    if worst > 1e-3 {
        failures.push(format!(
            "a cutting move passes {:.3} µm below the drop surface at {at:?}",
            worst * 1e3
        ));
    }

    if let Some(canon_path) = pos.get(2) {
        let canon = parse_canon(&read(canon_path)?)?;
        // One canonical call per move line, same kind, same end point within the print
        // rounding (axes the program has not set yet are the interpreter's to choose).
        let tol = m.print_half_unit_mm + 1e-9;
        let targets = gcode_targets(&program_text);
        if canon.len() != targets.len() {
            failures.push(format!(
                "the interpreter made {} moves, the program has {} move lines",
                canon.len(),
                targets.len()
            ));
        } else if let Some((k, (c, (g, _)))) =
            canon
                .iter()
                .zip(&targets)
                .enumerate()
                .find(|(_, (c, (g, gf)))| {
                    c.feed != *gf
                        || (0..3).any(|i| g[i].is_finite() && (c.to[i] - g[i]).abs() > tol)
                })
        {
            failures.push(format!("move {k}: interpreter {c:?}, program {g:?}"));
        }
        for mv in &canon {
            let moves_xy =
                (mv.to[0] - mv.from[0]).abs() > 1e-9 || (mv.to[1] - mv.from[1]).abs() > 1e-9;
            if !mv.feed && moves_xy && (mv.from[2] <= 0.0 || mv.to[2] <= 0.0) {
                failures.push(format!(
                    "a rapid moves in XY at or below the part top: {mv:?}"
                ));
                break;
            }
            if !mv.feed && mv.to[2] < mv.from[2] && mv.to[2] <= 0.0 {
                failures.push(format!("a rapid descends into the part: {mv:?}"));
                break;
            }
            if mv.feed {
                let out = (0..2).any(|i| mv.to[i] < -tol || mv.to[i] > m.panel_mm[i] + tol);
                if out || mv.to[2] < -depth - tol {
                    failures.push(format!(
                        "a cut leaves the {:?} mm panel or goes deeper than the design ({depth} mm): {mv:?}",
                        m.panel_mm
                    ));
                    break;
                }
            }
        }
        let feeds = canon.iter().filter(|mv| mv.feed).count();
        println!(
            "{label}: the interpreter made {} moves ({feeds} feeds), the program's within ±{:.2} µm",
            canon.len(),
            tol * 1e3
        );
        // The dense check on the printed numbers, the rounding allowed explicitly.
        if let Some(k) = oracle.tool.lipschitz() {
            let allowance =
                1e-3 + m.print_half_unit_mm + k * std::f64::consts::SQRT_2 * m.print_half_unit_mm;
            let chosen = sample(&canon, fraction);
            let (worst, at, points, n) = dense(&oracle, &canon, &chosen, spacing);
            println!(
                "{label}: printed moves: {n} cutting moves, {points} points: worst {:.3} µm below (allowed {:.3} µm: 1 µm + print rounding)",
                worst * 1e3,
                allowance * 1e3
            );
            if worst > allowance {
                failures.push(format!(
                    "a printed cutting move passes {:.3} µm below the drop surface at {at:?}",
                    worst * 1e3
                ));
            }
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(format!("{label}: {}", failures.join("; ")))
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Err(e) = run(&args) {
        eprintln!("FAILED {e}");
        std::process::exit(1);
    }
}
