//! The raster passes (DESIGN.md "surface, toolpath"; paper §4: x lines then y lines at the
//! machine step): plan the passes, drop the cutter at every position of every scan line,
//! and hand each line to the point reduction.

use super::along::Line;
use super::dropcutter::{steep_facets, Dropper};
use super::{grid_spacing, invalid, Axis, Direction, MachiningError, Milling, PassSet, PathParams};
use crate::types::{FacetField, Progress, Tool};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};

/// What a pass is for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PassKind {
    /// Z-level roughing at the given level (G-code frame).
    Rough { level_mm: f64 },
    /// Finishing raster: tool on the drop-cutter surface.
    Finish,
}

/// One raster pass: scan lines in cutting order, each a polyline of tool-tip points
/// `[x, y, z]` in the G-code frame (already reversed for zig-zag / one-way direction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pass {
    pub axis: Axis,
    pub kind: PassKind,
    /// Actual spacing of positions along a line (≤ the requested step).
    pub step_along_mm: f64,
    /// Actual spacing of the lines.
    pub step_across_mm: f64,
    /// Positions per line before point reduction.
    pub n_along: usize,
    pub lines: Vec<Vec<[f64; 3]>>,
}

/// The drop-cutter result for a panel (tile × repeat).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Toolpath {
    pub passes: Vec<Pass>,
    /// Facets steeper than the flank can cut (index `y * w + x` in the tile); material is
    /// left on them.
    pub steep_facets: Vec<usize>,
    /// Design z of the G-code Z = 0 (the design's top): design z = G-code z + `top_mm`.
    pub top_mm: f64,
    /// Panel size in x and y (tile size × repeat).
    pub size_mm: [f64; 2],
    /// Tool positions computed (all passes), for throughput figures.
    pub positions: u64,
    /// `Some(tol)` when the lines were reduced with [`super::reduce_toolpath`].
    pub reduced_tolerance_mm: Option<f64>,
}

impl Toolpath {
    /// Lowest and highest tip z over all points (G-code frame).
    pub fn z_range(&self) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for pt in self.passes.iter().flat_map(|p| p.lines.iter().flatten()) {
            lo = lo.min(pt[2]);
            hi = hi.max(pt[2]);
        }
        (lo, hi)
    }
}
/// One scan line to compute: pass axis, line index, and whether it is cut backwards.
struct LineJob {
    pass: usize,
    across: f64,
    reverse: bool,
}

struct PassPlan {
    axis: Axis,
    kind: PassKind,
    n_along: usize,
    along: f64,
    across: f64,
    /// For roughing: (stock to leave, level).
    rough: Option<(f64, f64)>,
}

fn line_xy(axis: Axis, across: f64, along: f64) -> (f64, f64) {
    match axis {
        Axis::X => (along, across),
        Axis::Y => (across, along),
    }
}

fn check_params(p: &PathParams) -> Result<(), MachiningError> {
    for (name, v) in [
        ("step_along_mm", p.step_along_mm),
        ("step_across_mm", p.step_across_mm),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                "path parameter",
                format!("{name} = {v} must be > 0"),
            ));
        }
    }
    if p.repeat[0] == 0 || p.repeat[1] == 0 {
        return Err(invalid(
            "path parameter",
            format!("repeat {:?} must be at least [1, 1]", p.repeat),
        ));
    }
    if let Some(r) = &p.roughing {
        for (name, v) in [
            ("roughing.stepdown_mm", r.stepdown_mm),
            ("roughing.stepover_mm", r.stepover_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    "path parameter",
                    format!("{name} = {v} must be > 0"),
                ));
            }
        }
        if !(r.stock_to_leave_mm.is_finite() && r.stock_to_leave_mm >= 0.0) {
            return Err(invalid(
                "path parameter",
                format!(
                    "roughing.stock_to_leave_mm = {} must be ≥ 0",
                    r.stock_to_leave_mm
                ),
            ));
        }
    }
    Ok(())
}

/// Upper bound on tool positions, so a typo in a step cannot exhaust memory.
const MAX_POSITIONS: f64 = 4.0e9;

/// Drop-cutter over every scan line of every pass, full resolution (one point per tool
/// position). Lines are computed in parallel but each independently, so the result is
/// identical for any thread count.
pub fn drop_cutter(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    run(field, tool, params, None, progress)
}

/// As [`drop_cutter`], but each line is reduced (see [`super::reduce_line`]) right after it
/// is computed, so memory stays proportional to the reduced program (big panels).
pub fn drop_cutter_reduced(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    tolerance_mm: f64,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    if !(tolerance_mm.is_finite() && tolerance_mm >= 0.0) {
        return Err(invalid(
            "tolerance",
            format!("{tolerance_mm} mm must be ≥ 0"),
        ));
    }
    run(field, tool, params, Some(tolerance_mm), progress)
}

fn run(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    tol: Option<f64>,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    check_params(params)?;
    let dropper = Dropper::new(field, tool)?;
    let s = field.facet_size_mm;
    let size = [
        field.w as f64 * s * params.repeat[0] as f64,
        field.h as f64 * s * params.repeat[1] as f64,
    ];
    let top = dropper.top;

    // Plan passes: optional roughing levels (x lines), then x and/or y finishing.
    let mut plans: Vec<PassPlan> = Vec::new();
    if let Some(r) = &params.roughing {
        let depth = top - field.bottom_mm() - r.stock_to_leave_mm;
        let levels = (depth / r.stepdown_mm - 1e-9).ceil().max(0.0) as usize;
        if levels > 10_000 {
            return Err(invalid(
                "path parameter",
                format!("roughing would need {levels} levels"),
            ));
        }
        let (na, da) = grid_spacing(size[0], params.step_along_mm);
        let (_, dc) = grid_spacing(size[1], r.stepover_mm);
        for l in 1..=levels {
            let level = -(l as f64 * r.stepdown_mm);
            plans.push(PassPlan {
                axis: Axis::X,
                kind: PassKind::Rough { level_mm: level },
                n_along: na + 1,
                along: da,
                across: dc,
                rough: Some((r.stock_to_leave_mm, level)),
            });
        }
    }
    let axes: &[Axis] = match params.passes {
        PassSet::X => &[Axis::X],
        PassSet::Y => &[Axis::Y],
        PassSet::Both => &[Axis::X, Axis::Y],
    };
    for &axis in axes {
        let (la, lc) = match axis {
            Axis::X => (size[0], size[1]),
            Axis::Y => (size[1], size[0]),
        };
        let (na, da) = grid_spacing(la, params.step_along_mm);
        let (_, dc) = grid_spacing(lc, params.step_across_mm);
        plans.push(PassPlan {
            axis,
            kind: PassKind::Finish,
            n_along: na + 1,
            along: da,
            across: dc,
            rough: None,
        });
    }

    let mut jobs = Vec::new();
    let mut total_pos = 0f64;
    for (pi, plan) in plans.iter().enumerate() {
        let lc = match plan.axis {
            Axis::X => size[1],
            Axis::Y => size[0],
        };
        let n_lines = (lc / plan.across).round() as usize + 1;
        total_pos += n_lines as f64 * plan.n_along as f64;
        for j in 0..n_lines {
            let reverse = match params.direction {
                Direction::ZigZag => j % 2 == 1,
                Direction::OneWay => match (plan.axis, params.milling) {
                    (Axis::X, Milling::Climb) | (Axis::Y, Milling::Conventional) => false,
                    (Axis::X, Milling::Conventional) | (Axis::Y, Milling::Climb) => true,
                },
            };
            jobs.push(LineJob {
                pass: pi,
                across: j as f64 * plan.across,
                reverse,
            });
        }
    }
    if total_pos > MAX_POSITIONS {
        return Err(invalid(
            "path parameter",
            format!("{total_pos:.0} tool positions exceed the limit {MAX_POSITIONS:.0}"),
        ));
    }

    // Roughing needs the finishing surface on its own (coarser) line set; compute it per
    // line like the rest.
    let done = AtomicUsize::new(0);
    let n_jobs = jobs.len().max(1);
    let lines: Option<Vec<Vec<[f64; 3]>>> = jobs
        .par_iter()
        .map(|job| {
            if progress.cancelled() {
                return None;
            }
            let plan = &plans[job.pass];
            let line = Line {
                axis: plan.axis,
                across: job.across,
            };
            let samples: Vec<(f64, f64)> = (0..plan.n_along)
                .map(|k| {
                    let kk = if job.reverse { plan.n_along - 1 - k } else { k };
                    let a = kk as f64 * plan.along;
                    let (x, y) = line_xy(plan.axis, job.across, a);
                    (a, dropper.drop_at(x, y))
                })
                .collect();
            // Vertices on the drop surface wherever a step's chord would pass under it.
            // Roughing lifts the finishing surface by a convex map (max(z + leave, level)),
            // which keeps every chord above the lifted surface.
            let pts: Vec<[f64; 3]> = dropper
                .follow(line, &samples)
                .into_iter()
                .map(|(a, zd)| {
                    let (x, y) = line_xy(plan.axis, job.across, a);
                    let mut z = zd - top;
                    if let Some((leave, level)) = plan.rough {
                        z = (z + leave).max(level);
                    }
                    [x, y, z]
                })
                .collect();
            let pts = match tol {
                Some(t) => super::toolpath::reduce_line(&pts, t),
                None => pts,
            };
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if d & 63 == 0 || d == n_jobs {
                (progress.report)(d as f64 / n_jobs as f64);
            }
            Some(pts)
        })
        .collect();
    let lines = lines.ok_or(MachiningError::Cancelled)?;

    let mut passes: Vec<Pass> = plans
        .iter()
        .map(|p| Pass {
            axis: p.axis,
            kind: p.kind,
            step_along_mm: p.along,
            step_across_mm: p.across,
            n_along: p.n_along,
            lines: Vec::new(),
        })
        .collect();
    for (job, line) in jobs.iter().zip(lines) {
        passes[job.pass].lines.push(line);
    }
    Ok(Toolpath {
        passes,
        steep_facets: steep_facets(field, tool),
        top_mm: top,
        size_mm: size,
        positions: total_pos as u64,
        reduced_tolerance_mm: tol,
    })
}

/// Reduce every line of a full-resolution toolpath. Reducing twice would let errors add
/// up, so an already reduced toolpath is an error.
pub fn reduce_toolpath(tp: &Toolpath, tol_mm: f64) -> Result<Toolpath, MachiningError> {
    if !(tol_mm.is_finite() && tol_mm >= 0.0) {
        return Err(invalid("tolerance", format!("{tol_mm} mm must be ≥ 0")));
    }
    if let Some(t) = tp.reduced_tolerance_mm {
        return Err(invalid(
            "toolpath",
            format!("already reduced with tolerance {t} mm"),
        ));
    }
    let mut out = tp.clone();
    for pass in &mut out.passes {
        for line in &mut pass.lines {
            *line = super::toolpath::reduce_line(line, tol_mm);
        }
    }
    out.reduced_tolerance_mm = Some(tol_mm);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::{random_field, random_tool};
    use crate::types::{no_progress, ToolShape};
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    #[test]
    fn lines_cover_edges_zigzag_and_one_way() {
        let mut rng = Pcg64::seed_from_u64(1);
        let field = random_field(&mut rng, 3, 2, 1.0, 0.3);
        let tool = random_tool(&mut rng, 0);
        let mut params = PathParams {
            step_along_mm: 0.25,
            step_across_mm: 0.4,
            repeat: [2, 1],
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        assert_eq!(tp.passes.len(), 2);
        let px = &tp.passes[0];
        assert_eq!(px.axis, Axis::X);
        assert_eq!(px.lines[0][0][0], 0.0);
        assert!((px.lines[0].last().unwrap()[0] - 6.0).abs() < 1e-12);
        assert!(
            (px.lines[1][0][0] - 6.0).abs() < 1e-12,
            "zig-zag reverses line 1"
        );
        assert!((px.lines.last().unwrap()[0][1] - 2.0).abs() < 1e-12);
        assert_eq!(px.n_along, 25);
        let py = &tp.passes[1];
        assert_eq!(py.axis, Axis::Y);
        assert!((py.lines.last().unwrap()[0][0] - 6.0).abs() < 1e-12);
        params.direction = Direction::OneWay;
        params.milling = Milling::Climb;
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        assert!(tp.passes[0].lines.iter().all(|l| l[0][0] == 0.0));
        assert!(tp.passes[1].lines.iter().all(|l| l[0][1] > 1.9));
    }

    #[test]
    fn deterministic_across_thread_counts_and_cancellable() {
        let mut rng = Pcg64::seed_from_u64(3);
        let field = random_field(&mut rng, 5, 5, 1.0, 0.6);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.1,
            ..PathParams::default()
        };
        let run_with = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap())
        };
        let a = postcard::to_allocvec(&run_with(1)).unwrap();
        let b = postcard::to_allocvec(&run_with(2)).unwrap();
        assert_eq!(a, b);
        let flag = std::sync::atomic::AtomicBool::new(true);
        let sink = |_f: f64| {};
        let prog = Progress {
            cancel: &flag,
            report: &sink,
        };
        assert_eq!(
            drop_cutter(&field, &tool, &params, &prog),
            Err(MachiningError::Cancelled)
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut rng = Pcg64::seed_from_u64(4);
        let field = random_field(&mut rng, 2, 2, 1.0, 0.3);
        let tool = random_tool(&mut rng, 0);
        let bad = PathParams {
            step_along_mm: 0.0,
            ..PathParams::default()
        };
        assert!(no_progress(|p| drop_cutter(&field, &tool, &bad, p)).is_err());
        let mut f2 = field.clone();
        f2.p.pop();
        assert!(no_progress(|p| drop_cutter(&f2, &tool, &PathParams::default(), p)).is_err());
        let t2 = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 190.0,
                tip_diameter_mm: 0.1,
            },
            ..tool
        };
        assert!(no_progress(|p| drop_cutter(&field, &t2, &PathParams::default(), p)).is_err());
    }

    #[test]
    fn roughing_levels_stay_above_finish_plus_stock() {
        let mut rng = Pcg64::seed_from_u64(6);
        let field = random_field(&mut rng, 3, 3, 1.0, 0.5);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.1,
            roughing: Some(super::super::Roughing {
                stepdown_mm: 0.3,
                stock_to_leave_mm: 0.05,
                stepover_mm: 0.2,
            }),
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let d = Dropper::new(&field, &tool).unwrap();
        let depth = field.top_mm() - field.bottom_mm() - 0.05;
        let levels = (depth / 0.3).ceil() as usize;
        assert_eq!(tp.passes.len(), levels + 2);
        for (k, pass) in tp.passes[..levels].iter().enumerate() {
            let PassKind::Rough { level_mm } = pass.kind else {
                panic!("pass {k} should rough")
            };
            assert!((level_mm + 0.3 * (k + 1) as f64).abs() < 1e-12);
            assert!((pass.step_across_mm - 0.2).abs() < 1e-12);
            for pt in pass.lines.iter().flatten() {
                let finish = d.drop_at(pt[0], pt[1]) - d.top;
                assert!(pt[2] >= level_mm - 1e-12);
                assert!(pt[2] >= finish + 0.05 - 1e-12);
                assert!(pt[2] == level_mm || (pt[2] - finish - 0.05).abs() < 1e-12);
            }
        }
        assert!(matches!(tp.passes[levels].kind, PassKind::Finish));
    }

    #[test]
    fn reduced_run_equals_reducing_the_full_run() {
        let mut rng = Pcg64::seed_from_u64(10);
        let field = random_field(&mut rng, 4, 4, 1.0, 0.4);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.05,
            step_across_mm: 0.2,
            ..PathParams::default()
        };
        let full = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let red = no_progress(|p| drop_cutter_reduced(&field, &tool, &params, 1e-4, p)).unwrap();
        assert_eq!(red, reduce_toolpath(&full, 1e-4).unwrap());
        let kept: usize = red
            .passes
            .iter()
            .flat_map(|p| &p.lines)
            .map(|l| l.len())
            .sum();
        let all: usize = full
            .passes
            .iter()
            .flat_map(|p| &p.lines)
            .map(|l| l.len())
            .sum();
        assert!(kept * 3 < all, "reduction keeps {kept} of {all}");
    }
}
