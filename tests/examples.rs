//! Every shipped example, built once, checked against the issues' "done when" figures:
//! the report contract (DESIGN.md §4), the paper comparison for the spiral, fidelity of the
//! simulated reflection, the glTF read back with the `gltf` crate, and an independent
//! brute-force gouge check of the G-code the build wrote.

mod common;

use std::path::PathBuf;
use std::sync::OnceLock;

use common::*;
use rayon::prelude::*;
use serde_json::Value;

const EXAMPLES: &[&str] = &[
    "spiral", "star", "bat", "teapot", "letter", "brushed", "panel", "merl",
];

/// Build every example once per test binary; returns the workspace holding `out/`.
///
/// `GLINT_TEST_SHARED_CACHE=<dir>` makes these builds use that store instead of the
/// workspace's own, so that `.ci/run`'s later "build every example" step, which uses the
/// same store, finds every stage fresh instead of designing each example a second time.
/// The outputs do not depend on the store (content-addressed keys), only the time does.
fn built() -> &'static Workspace {
    static WS: OnceLock<Workspace> = OnceLock::new();
    WS.get_or_init(|| {
        let ws = Workspace::new();
        let shared = std::env::var_os("GLINT_TEST_SHARED_CACHE").map(PathBuf::from);
        let args: Vec<&str> = match &shared {
            Some(dir) => vec![
                "--cache",
                dir.to_str().expect("GLINT_TEST_SHARED_CACHE is UTF-8"),
            ],
            None => vec![],
        };
        for name in EXAMPLES {
            let p = ws.copy_example(name);
            let r = build_json(&p, &args, &[]);
            assert_eq!(r.code, 0, "{name}: {}\n{}", r.stderr, r.stdout);
        }
        ws
    })
}

fn tiles() -> Vec<(String, PathBuf)> {
    let ws = built();
    let mut out = Vec::new();
    for name in EXAMPLES {
        for e in std::fs::read_dir(ws.out(name)).unwrap().flatten() {
            if e.path().is_dir() {
                out.push((
                    format!("{name}/{}", e.file_name().to_string_lossy()),
                    e.path(),
                ));
            }
        }
    }
    out.sort();
    out
}

fn report(dir: &std::path::Path) -> Value {
    serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap()
}

/// The designed facets as report.json states them (DESIGN.md §4).
struct Surface {
    p: Vec<Vec<f64>>,
    q: Vec<Vec<f64>>,
    z: Vec<Vec<f64>>,
    w: usize,
    h: usize,
    s: f64,
}

impl Surface {
    fn of(r: &Value) -> Surface {
        let p = grid(&r["arrangement"]["p"]);
        let (h, w) = (p.len(), p[0].len());
        Surface {
            q: grid(&r["arrangement"]["q"]),
            z: grid(&r["heights_mm"]),
            p,
            w,
            h,
            s: r["facet_size_mm"].as_f64().unwrap(),
        }
    }
}

fn grid(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn spiral_beats_both_of_the_papers_fig4_results_at_once() {
    let r = report(&built().out("spiral").join("spiral"));
    let m = &r["metrics"];
    assert_eq!(r["facets"], serde_json::json!([30, 30]));
    assert!((r["facet_size_mm"].as_f64().unwrap() - 1.016).abs() < 1e-12);
    let (a_v, v) = (m["A_v"].as_f64().unwrap(), m["V_count"].as_u64().unwrap());
    let (a_v_r, v_r) = (
        m["A_v_random"].as_f64().unwrap(),
        m["V_count_random"].as_u64().unwrap(),
    );
    eprintln!("spiral: A_v {a_v:.4} V {v}; random A_v {a_v_r:.4} V {v_r}");
    assert!(
        (0.15..=0.21).contains(&a_v_r),
        "random A_v {a_v_r} must be within the paper's 0.1782 ± 15 %"
    );
    assert!(a_v < 0.0806, "A_v {a_v} must beat the paper's 0.0806");
    assert!(v < 418, "V_count {v} must beat the paper's 418");
    for k in ["C", "I", "E", "mean_slope", "max_slope_deg", "depth_mm"] {
        assert!(!m[k].is_null(), "metrics.{k} missing");
    }
    let tp = &r["toolpath"];
    assert_eq!(tp["tool"]["kind"], "cone");
    assert_eq!(tp["tool"]["included_angle_deg"], 38.0);
    assert!(tp["estimated_minutes"].as_f64().unwrap() > 0.0);
    assert_eq!(tp["lines_per_pass"].as_array().unwrap().len(), 2);
}

/// E, C, I and V from scratch, written independently of `design::arrange`.
#[allow(clippy::needless_range_loop)] // index form mirrors DESIGN.md's formulas
fn energies(p: &[Vec<f64>], q: &[Vec<f64>], w_v: f64) -> (f64, f64, u64, f64) {
    let (h, w) = (p.len(), p[0].len());
    let (mut c, mut i, mut v) = (0.0, 0.0, 0u64);
    for y in 0..h {
        for x in 0..w {
            let (xn, yn) = ((x + 1) % w, (y + 1) % h);
            c += 0.25 * (q[y][xn] - q[y][x]).powi(2) + 0.25 * (p[yn][x] - p[y][x]).powi(2);
            v += (p[y][xn] > p[y][x]) as u64 + (q[yn][x] > q[y][x]) as u64;
        }
    }
    for row in p {
        i += row.iter().sum::<f64>().powi(2);
    }
    for x in 0..w {
        i += q.iter().map(|row| row[x]).sum::<f64>().powi(2);
    }
    let e = (c + w_v * v as f64) / ((w * h) as f64).powi(2) + i / ((w + h) as f64).powi(4);
    (c, i, v, e)
}

#[test]
fn reported_energies_equal_a_recomputation_from_the_arrangement() {
    for (name, dir) in tiles() {
        let r = report(&dir);
        let m = &r["metrics"];
        let (c, i, v, e) = energies(
            &grid(&r["arrangement"]["p"]),
            &grid(&r["arrangement"]["q"]),
            m["w_V"].as_f64().unwrap(),
        );
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-300);
        assert!(
            close(c, m["C"].as_f64().unwrap()),
            "{name}: C {c} vs {}",
            m["C"]
        );
        assert!(
            close(i, m["I"].as_f64().unwrap()) || (i - m["I"].as_f64().unwrap()).abs() < 1e-12,
            "{name}: I {i} vs {}",
            m["I"]
        );
        assert_eq!(v, m["V_count"].as_u64().unwrap(), "{name}: V");
        // Tool-aware (the default): E also holds w_tool · T / (w·h)², T the mis-cut width
        // the report measures with the tool, its wall feet counted w_wall times (issue 12);
        // no example sets w_tool (0.3) or w_wall (1.5).
        let n = r["arrangement"]["p"].as_array().unwrap();
        let wh = (n.len() * n[0].as_array().unwrap().len()) as f64;
        let tool_part = match &r["tool_aware"]["on"] {
            Value::Null => 0.0,
            on => {
                let (all, feet) = (
                    on["tool_miscut"].as_f64().unwrap(),
                    on["tool_wall_foot"].as_f64().unwrap(),
                );
                assert!(feet >= 0.0 && feet <= all, "{name}: feet {feet} of {all}");
                0.3 * (all - feet + 1.5 * feet) / (wh * wh)
            }
        };
        assert!(
            close(e + tool_part, m["E"].as_f64().unwrap()),
            "{name}: E {e} + tool {tool_part} vs {}",
            m["E"]
        );
        assert!(r["annealing"]["max_rel_drift"].as_f64().unwrap() <= 1e-9);
    }
}

#[test]
fn every_example_reflects_its_target_within_two_degrees() {
    for (name, dir) in tiles() {
        let r = report(&dir);
        let d = &r["fidelity"]["designed"];
        let f = |k: &str| d[k].as_f64().unwrap_or(f64::NAN);
        let w1 = f("w1_exact_deg");
        eprintln!(
            "{name}: designed exact W1 {w1:.3}° (sliced {:.3}°), L1 {:.3} (floor {:.3}), outside {:.4}, central excess {:+.5}; milled exact W1 {:.3}°",
            f("w1_deg"),
            f("l1"),
            f("l1_noise_floor"),
            f("outside_fraction"),
            f("central_excess"),
            r["fidelity"]["milled"]["w1_exact_deg"]
                .as_f64()
                .unwrap_or(f64::NAN)
        );
        assert!(w1 <= 2.0, "{name}: exact W1 {w1}° > 2°");
        // The sliced W1 is a lower bound of the exact one.
        assert!(f("w1_deg") <= w1 + 1e-9, "{name}");
        for which in ["designed", "milled"] {
            let o = r["fidelity"][which]["outside_fraction"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&o), "{name} {which}: outside {o}");
            assert!(r["fidelity"][which]["l1_noise_floor"].as_f64().unwrap() > 0.0);
        }
    }
}

/// Issue 18: every example is recentred in one exact step of −mean without losing mass,
/// its facets close the tile, and it reflects its target (moved by that step) within 2°.
#[test]
fn every_example_is_recentred_exactly_and_reflects_its_moved_target() {
    for (name, dir) in tiles() {
        let r = report(&dir);
        let rc = &r["recenter"];
        let f = |v: &Value| v.as_f64().unwrap();
        let (before, corr) = (&rc["mean_slope_before"], &rc["correction"]);
        for k in 0..2 {
            assert!((f(&corr[k]) + f(&before[k])).abs() < 1e-9, "{name}: {rc}");
            assert!(f(&rc["mean_slope_after"][k]).abs() < 1e-9, "{name}: {rc}");
            assert!(f(&r["metrics"]["mean_slope"][k]).abs() < 1e-9, "{name}");
        }
        assert_eq!(f(&rc["dropped_fraction"]), 0.0, "{name}");
        let w1 = f(&r["fidelity"]["designed"]["w1_to_target_deg"]);
        eprintln!(
            "{name}: recentred by {:.2}° of reflection, W1 to the moved target {w1:.3}°",
            f(&rc["highlight_shift_deg"])
        );
        assert!(w1 <= 2.0, "{name}: W1 {w1}°");
    }
    // The off-centre example really is off-centre: its highlight moves by over 10°.
    let r = report(&built().out("letter").join("letter"));
    assert!(r["recenter"]["highlight_shift_deg"].as_f64().unwrap() > 10.0);
}

#[test]
fn the_measured_example_keeps_the_specular_part_and_says_what_it_dropped() {
    // projects/targets/synthetic.binary: a Beckmann lobe (α = 0.1) on a floor k_d/π whose
    // share of the slice's facet mass is k_d/(k_d + k_s/2) = 9.1 % (merl.rs tests).
    let r = report(&built().out("merl").join("lobe"));
    let m = &r["target"]["measured"];
    let dropped = m["dropped_fraction"].as_f64().unwrap();
    assert!((dropped - 0.0909).abs() < 0.01, "{m}");
    // No facet is steeper than where the lobe ended: the floor is not facet mass.
    let cut = m["cutoff_deg"].as_f64().unwrap();
    assert!(
        r["target"]["max_slope_deg"].as_f64().unwrap() <= cut + 0.5,
        "{m}"
    );
    assert!(r["target"]["measured"]["diffuse_floor"].as_f64().unwrap() > 0.0);
    for k in ["spiral/spiral", "star/star"] {
        let (p, t) = k.split_once('/').unwrap();
        assert!(report(&built().out(p).join(t))["target"]["measured"].is_null());
    }
}

#[test]
fn the_as_milled_spiral_has_a_stronger_central_highlight() {
    // Measured as the excess over what the reference itself puts in the cone; with the
    // seam gone (issue 11) what remains is the cone's tip flats in the valleys (paper §5).
    let r = report(&built().out("spiral").join("spiral"));
    let excess = |w: &str| r["fidelity"][w]["central_excess"].as_f64().unwrap();
    let (designed, milled) = (excess("designed"), excess("milled"));
    eprintln!("central excess: designed {designed:+.5}, milled {milled:+.5}");
    assert!(
        designed.abs() < 5e-4 && milled - designed > 1e-3,
        "milled {milled} vs designed {designed}"
    );
    let html = std::fs::read_to_string(built().out("spiral").join("spiral/report.html")).unwrap();
    assert!(
        html.contains("sim-designed.png") && html.contains("sim-milled.png"),
        "both shown side by side"
    );
}

#[test]
fn every_report_validates_against_the_committed_report_schema() {
    let text = std::fs::read_to_string(repo().join("schemas/report.schema.json")).unwrap();
    let schema: Value = serde_json::from_str(&text).unwrap();
    let validator = jsonschema::draft7::new(&schema).unwrap();
    let all = tiles();
    assert!(all.len() >= EXAMPLES.len());
    for (name, dir) in all {
        let errors: Vec<String> = validator
            .iter_errors(&report(&dir))
            .map(|e| format!("{e} at {}", e.instance_path))
            .collect();
        assert!(errors.is_empty(), "{name}: {errors:?}");
    }
}

#[test]
fn report_pages_name_only_images_that_exist() {
    for (name, dir) in tiles() {
        let html = std::fs::read_to_string(dir.join("report.html")).unwrap();
        // The only scripts are the relightable view's (issue 17), embedded: its data and
        // its code; nothing is loaded from elsewhere.
        assert!(
            html.matches("<script").count() == 2
                && html.contains(glint::report::view3d::SCRIPT)
                && !html.contains("<script src")
                && !html.contains("http://")
                && !html.contains("https://"),
            "{name}: not self-contained"
        );
        let mut n = 0;
        // Figures are <img src> or, framed by their numbered axes, <svg><image href>.
        let named = html
            .split("src=\"")
            .skip(1)
            .chain(html.split("href=\"").skip(1));
        for part in named {
            let file = part.split('"').next().unwrap();
            if file.ends_with(".html") || file.starts_with('#') {
                continue;
            }
            assert!(
                dir.join(file).is_file(),
                "{name}: report names missing {file}"
            );
            n += 1;
        }
        assert!(n >= 8, "{name}: only {n} figures");
    }
}

#[test]
fn glb_reads_back_with_the_right_mesh_bounds_and_normals() {
    for (name, dir) in tiles() {
        let tile = dir.file_name().unwrap().to_string_lossy().to_string();
        let r = report(&dir);
        let Surface { p, q, z, w, h, s } = Surface::of(&r);
        let (doc, buffers, _) = gltf::import(dir.join(format!("{tile}.glb"))).unwrap();
        let mesh = doc.meshes().next().expect("a mesh");
        let prim = mesh.primitives().next().unwrap();
        let reader = prim.reader(|b| Some(&buffers[b.index()]));
        let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
        let nor: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
        assert!(
            pos.len() >= 4 * w * h,
            "{name}: {} vertices for {w}×{h} facets",
            pos.len()
        );
        // Bounds: x and glTF −z span the tile (metres); y spans at least the depth.
        let b = prim.bounding_box();
        assert!(
            ((b.max[0] - b.min[0]) as f64 - w as f64 * s * 1e-3).abs() < 1e-6,
            "{name}: x extent"
        );
        assert!(
            ((b.max[2] - b.min[2]) as f64 - h as f64 * s * 1e-3).abs() < 1e-6,
            "{name}: z extent"
        );
        let depth = r["metrics"]["depth_mm"].as_f64().unwrap() * 1e-3;
        assert!(
            (b.max[1] - b.min[1]) as f64 >= depth - 1e-6,
            "{name}: y extent covers the depth"
        );
        // Every facet's normal matches its slopes: find the vertex at each facet centre's
        // corner (x0, y0) with an up-facing normal.
        let mut matched = 0;
        for y in 0..h {
            for x in 0..w {
                let want = {
                    let n = (1.0 + p[y][x].powi(2) + q[y][x].powi(2)).sqrt();
                    [-p[y][x] / n, 1.0 / n, q[y][x] / n]
                };
                let corner_z = z[y][x] - p[y][x] * s / 2.0 - q[y][x] * s / 2.0;
                let target = [x as f64 * s * 1e-3, corner_z * 1e-3, -(y as f64) * s * 1e-3];
                let found = pos.iter().zip(&nor).any(|(v, n)| {
                    (0..3).all(|k| (v[k] as f64 - target[k]).abs() < 2e-6)
                        && (0..3).all(|k| (n[k] as f64 - want[k]).abs() < 1e-4)
                });
                matched += found as usize;
            }
        }
        assert_eq!(
            matched,
            w * h,
            "{name}: facets whose normal matches their slopes"
        );
        // The tiling node instances the same mesh.
        let users = doc
            .nodes()
            .filter(|n| n.mesh().is_some_and(|m| m.index() == mesh.index()))
            .count();
        let [tx, ty] = [3usize, 3usize];
        assert!(
            users >= tx * ty,
            "{name}: the {tx}×{ty} tiling must reuse mesh 0 ({users} users)"
        );
    }
}

/// Along every cutting move of the spiral, and a seeded sample of the moves of the other
/// examples, at ten points per machine step (every example steps 0.001 in): nothing lies
/// more than 1 µm under the exact drop-cutter surface over the designed facets, computed
/// by the independent oracle (`tests/common/oracle.rs`).
#[test]
fn no_cutting_move_passes_under_the_design_surface() {
    use common::oracle::{check_move, parse_gcode, Design, Oracle, Profile};
    let step = 0.0254;
    for (name, dir) in tiles() {
        let tile = dir.file_name().unwrap().to_string_lossy().to_string();
        let r = report(&dir);
        let o = Oracle::new(
            Design::from_report(&r),
            Profile::from_report(&r["toolpath"]["tool"]),
        );
        let text = std::fs::read_to_string(dir.join(format!("{tile}.gcode"))).unwrap();
        let moves = parse_gcode(&text);
        let every = name.starts_with("spiral/");
        // One move in 50, or more on small programs (the panel's 20×20 tiles at a 0.002 in
        // step), so that every tile still has over 1000 moves checked.
        let feeds = moves.iter().filter(|m| m.feed).count() as u64;
        let stride = (feeds / 2000).clamp(1, 50);
        let mut seed = 0x1010_u64;
        let cuts: Vec<_> = moves
            .iter()
            .filter(|m| m.feed)
            .filter(|_| {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                every || seed.is_multiple_of(stride)
            })
            .collect();
        assert!(cuts.len() > 1000, "{name}: {} cutting moves", cuts.len());
        let found: Vec<_> = cuts
            .par_iter()
            .map(|m| check_move(&o, m, step / 10.0))
            .collect();
        let points: u64 = found.iter().map(|f| f.points).sum();
        let worst = found
            .iter()
            .max_by(|a, b| a.below_mm.total_cmp(&b.below_mm))
            .unwrap();
        eprintln!(
            "{name}: {} cutting moves, {points} points: worst {:.3} µm under the drop surface",
            cuts.len(),
            worst.below_mm * 1e3
        );
        assert!(
            worst.below_mm <= 1e-3,
            "{name}: a move passes {:.3} µm under the drop surface at {:?}",
            worst.below_mm * 1e3,
            worst.at
        );
    }
}
