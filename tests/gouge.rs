//! No move cuts below the design, anywhere along it: glint's drop-cutter, point reduction
//! and G-code writer checked against the independent oracle of `tests/common/oracle.rs`
//! (an exact drop written the other way round), at ten points per machine step along every
//! cutting move, on random facet fields with walls and valleys, for cone, ball and flat
//! tools.

mod common;

use common::oracle::{check_move, parse_gcode, Design, Oracle, Profile};
use glint::machining::toolpath::BELOW_MM;
use glint::machining::{
    drop_cutter, drop_cutter_reduced, write_gcode, Dialect, GcodeParams, GcodeUnits, Header,
    MachineLimits, PassSet, PathParams,
};
use glint::types::{no_progress, FacetField, Tool, ToolShape};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A random w×h field of facets: slopes up to `smax`, heights with walls (jumps between
/// neighbours) and valleys (neighbours sloping towards each other) in it.
fn field(rng: &mut Pcg64, w: usize, h: usize, smax: f64) -> FacetField {
    let n = w * h;
    let mut p: Vec<f64> = (0..n).map(|_| rng.gen_range(-smax..smax)).collect();
    let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-smax..smax)).collect();
    // A V valley along a row: a facet sloping down to +x next to one sloping up.
    let i = rng.gen_range(0..n - 1);
    p[i] = -smax * 0.8;
    p[i + 1] = smax * 0.8;
    let z_mm = (0..n)
        .map(|_| {
            if rng.gen_bool(0.25) {
                rng.gen_range(0.3..0.6) // a wall
            } else {
                rng.gen_range(0.0..0.2)
            }
        })
        .collect();
    FacetField {
        w,
        h,
        facet_size_mm: 1.0,
        p,
        q,
        z_mm,
    }
}

fn tool(rng: &mut Pcg64, kind: usize) -> Tool {
    match kind {
        0 => Tool {
            shape: ToolShape::Cone {
                included_angle_deg: rng.gen_range(30.0..120.0),
                tip_diameter_mm: rng.gen_range(0.0..0.2),
            },
            flute_length_mm: 5.0,
            max_radius_mm: 3.0,
        },
        1 => {
            let d = rng.gen_range(0.3..1.5);
            Tool {
                shape: ToolShape::Ball { diameter_mm: d },
                flute_length_mm: 5.0,
                max_radius_mm: d / 2.0,
            }
        }
        _ => {
            let d = rng.gen_range(0.2..1.0);
            Tool {
                shape: ToolShape::Flat { diameter_mm: d },
                flute_length_mm: 5.0,
                max_radius_mm: d / 2.0,
            }
        }
    }
}

fn oracle(f: &FacetField, t: &Tool) -> Oracle {
    let design = Design {
        w: f.w,
        h: f.h,
        s: f.facet_size_mm,
        p: f.p.clone(),
        q: f.q.clone(),
        z: f.z_mm.clone(),
    };
    let profile = match t.shape {
        ToolShape::Cone {
            included_angle_deg,
            tip_diameter_mm,
        } => Profile::cone(included_angle_deg, tip_diameter_mm, t.max_radius_mm),
        ToolShape::Ball { diameter_mm } => Profile::Ball {
            radius: diameter_mm / 2.0,
        },
        ToolShape::Flat { diameter_mm } => Profile::Flat {
            radius: diameter_mm / 2.0,
        },
    };
    Oracle::new(design, profile)
}

fn gcode_params() -> GcodeParams {
    GcodeParams {
        dialect: Dialect::Linuxcnc,
        units: GcodeUnits::Mm,
        feed_mm_min: 600.0,
        plunge_feed_mm_min: 200.0,
        rapid_mm_min: 3000.0,
        accel_mm_s2: 200.0,
        spindle_rpm: 12000.0,
        coolant: false,
        safe_z_mm: 2.0,
        tolerance_mm: 0.0025,
        exact_stop: false,
        header: Header::default(),
    }
}

fn limits() -> MachineLimits {
    MachineLimits {
        envelope_mm: [100.0, 100.0, 50.0],
        max_feed_mm_min: 3000.0,
        floor_mm: -10.0,
        stock_thickness_mm: 10.0,
    }
}

/// The oracle's drop against a fine grid sample of each facet (a lower bound of the exact
/// drop, within slope × spacing of it).
#[test]
fn the_oracle_is_exact_against_a_fine_sampling() {
    let mut rng = Pcg64::seed_from_u64(31);
    for case in 0..30 {
        let f = field(&mut rng, 3, 3, 1.0);
        let t = tool(&mut rng, case % 3);
        let o = oracle(&f, &t);
        let top = o.design.top();
        let reach = o.tool.reach().min(1.5);
        for _ in 0..10 {
            let (cx, cy) = (rng.gen_range(0.0..3.0), rng.gen_range(0.0..3.0));
            let n = 300;
            let mut sampled = f64::NEG_INFINITY;
            for b in 0..=n {
                for a in 0..=n {
                    let (dx, dy) = (
                        -reach + 2.0 * reach * a as f64 / n as f64,
                        -reach + 2.0 * reach * b as f64 / n as f64,
                    );
                    let r = dx.hypot(dy);
                    if r <= reach {
                        let h = f.height_at(cx + dx, cy + dy) - top;
                        sampled = sampled.max(h - o.tool.f(r));
                    }
                }
            }
            let exact = o.cl(cx, cy);
            assert!(
                exact >= sampled - 1e-9,
                "case {case}: {exact} < sampled {sampled}"
            );
            // Sampling misses the maximum by at most the slope (plane ≤ 1.5, flank ≤ 3.8)
            // times the grid's half diagonal.
            let spacing = 2.0 * reach / n as f64;
            assert!(
                exact - sampled < 5.3 * spacing * std::f64::consts::FRAC_1_SQRT_2,
                "case {case}: exact {exact}, sampled {sampled}"
            );
        }
    }
}

/// Two exact drops written independently agree at every raster position.
#[test]
fn the_oracle_and_the_drop_cutter_agree_at_raster_positions() {
    let mut rng = Pcg64::seed_from_u64(32);
    let mut compared = 0;
    for case in 0..30 {
        let f = field(&mut rng, 3, 3, 1.2);
        let t = tool(&mut rng, case % 3);
        let o = oracle(&f, &t);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.3,
            passes: PassSet::X,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&f, &t, &params, p)).unwrap();
        // Raster positions only: vertices inserted between them sit exactly on the jumps
        // of a flat tool's surface, where "in reach" is decided by the last bit.
        let on_raster = |pt: &&[f64; 3]| {
            let k = pt[0] / 0.1;
            (k - k.round()).abs() < 1e-9
        };
        for pt in tp.view().points().filter(on_raster) {
            let d = o.cl(pt[0], pt[1]);
            assert!(
                (pt[2] - d).abs() < 1e-9,
                "case {case} {:?} at {pt:?}: drop-cutter {} vs oracle {d}",
                t.shape,
                pt[2]
            );
            compared += 1;
        }
    }
    assert!(compared > 10_000);
}

/// The property of issue 10: over 200 random fields with walls and valleys, for cone, ball
/// and flat tools, no reduced move passes more than `BELOW_MM` under the exact drop
/// surface anywhere along it, and for cones no cutting move of the written program (its
/// numbers rounded to 0.1 µm, links, plunges) more than 1 µm. (A ball or flat tool's
/// surface can be arbitrarily steep at a wall, where that rounding is not bounded.)
#[test]
fn no_move_passes_under_the_design_on_200_random_fields() {
    let mut rng = Pcg64::seed_from_u64(2010);
    let (mut worst_move, mut worst_program) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut points = 0u64;
    for case in 0..200 {
        let f = field(&mut rng, 3, 3, if case % 2 == 0 { 0.5 } else { 1.5 });
        let t = tool(&mut rng, case % 3);
        let o = oracle(&f, &t);
        let step = 0.06;
        let params = PathParams {
            step_along_mm: step,
            step_across_mm: 0.1,
            ..PathParams::default()
        };
        let gp = gcode_params();
        let tp = no_progress(|p| drop_cutter_reduced(&f, &t, &params, gp.tolerance_mm, p)).unwrap();
        // The reduced moves themselves.
        for line in tp.view().passes().flat_map(|p| p.lines()) {
            for w in line.windows(2) {
                let mv = common::oracle::Move {
                    from: w[0],
                    to: w[1],
                    feed: true,
                };
                let found = check_move(&o, &mv, step / 10.0);
                points += found.points;
                worst_move = worst_move.max(found.below_mm);
                assert!(
                    found.below_mm <= BELOW_MM + 1e-9,
                    "case {case} {:?}: a move passes {:.3} µm under the drop surface at {:?}",
                    t.shape,
                    found.below_mm * 1e3,
                    found.at
                );
            }
        }
        // The program as written: rounded numbers, links between lines, plunges.
        if !matches!(t.shape, ToolShape::Cone { .. }) {
            continue;
        }
        let mut out = Vec::new();
        write_gcode(&tp.view(), &f, &t, &gp, &limits(), &mut out).unwrap();
        let moves = parse_gcode(&String::from_utf8(out).unwrap());
        let mut cuts = 0;
        for mv in moves.iter().filter(|m| m.feed) {
            let found = check_move(&o, mv, step / 10.0);
            cuts += 1;
            worst_program = worst_program.max(found.below_mm);
            assert!(
                found.below_mm <= 1e-3,
                "case {case} {:?}: the program cuts {:.3} µm under the drop surface at {:?}",
                t.shape,
                found.below_mm * 1e3,
                found.at
            );
        }
        assert!(cuts > 100, "case {case}: {cuts} cutting moves");
    }
    eprintln!(
        "200 fields, {points} points on reduced moves: worst {:.4} µm under; programs: worst {:.4} µm",
        worst_move * 1e3,
        worst_program * 1e3
    );
}
