//! The raster passes (DESIGN.md "surface, toolpath"; paper §4: x lines then y lines at the
//! machine step): plan the passes, drop the cutter at every position of every scan line,
//! and hand each line to the point reduction.

use super::along::Line;
use super::dropcutter::{steep_facets, Dropper};
use super::stream::{
    encode_line, write_header, PassInfo, PassKind, Toolpath, ToolpathMeta, ToolpathView,
};
use super::{grid_spacing, invalid, Axis, Direction, MachiningError, Milling, PassSet, PathParams};
use crate::types::{FacetField, Progress, Tool};
use rayon::prelude::*;
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Tool positions per band in the pure entry points (the stage chooses its own band).
const BAND_POSITIONS: usize = 1 << 20;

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
/// position), the stream in memory. Lines are computed in parallel but each
/// independently, so the result is identical for any thread count.
pub fn drop_cutter(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    DropPlan::new(field, tool, params, None)?.in_memory(progress)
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
    DropPlan::new(field, tool, params, Some(tolerance_mm))?.in_memory(progress)
}

/// The passes and scan lines of a drop-cutter run, planned but not computed, so that the
/// lines can be computed and written a band at a time (issue 14: a 300×300 tile's reduced
/// lines are millions of points; only a band of them is ever in memory).
pub struct DropPlan {
    dropper: Dropper,
    plans: Vec<PassPlan>,
    jobs: Vec<LineJob>,
    tol: Option<f64>,
    meta: ToolpathMeta,
}

impl DropPlan {
    /// Plan the passes over `field` (optional roughing levels, x lines; then x and/or y
    /// finishing); `tol` reduces every line with [`super::reduce_line`].
    pub fn new(
        field: &FacetField,
        tool: &Tool,
        params: &PathParams,
        tol: Option<f64>,
    ) -> Result<Self, MachiningError> {
        if let Some(t) = tol {
            if !(t.is_finite() && t >= 0.0) {
                return Err(invalid("tolerance", format!("{t} mm must be ≥ 0")));
            }
        }
        check_params(params)?;
        let dropper = Dropper::new(field, tool)?;
        let s = field.facet_size_mm;
        let size = [
            field.w as f64 * s * params.repeat[0] as f64,
            field.h as f64 * s * params.repeat[1] as f64,
        ];
        let top = dropper.top;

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
        let mut passes = Vec::with_capacity(plans.len());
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
            passes.push(PassInfo {
                axis: plan.axis,
                kind: plan.kind,
                step_along_mm: plan.along,
                step_across_mm: plan.across,
                n_along: plan.n_along,
                n_lines,
            });
        }
        if total_pos > MAX_POSITIONS {
            return Err(invalid(
                "path parameter",
                format!("{total_pos:.0} tool positions exceed the limit {MAX_POSITIONS:.0}"),
            ));
        }
        let meta = ToolpathMeta {
            passes,
            steep_facets: steep_facets(field, tool),
            top_mm: top,
            size_mm: size,
            positions: total_pos as u64,
            reduced_tolerance_mm: tol,
        };
        Ok(DropPlan {
            dropper,
            plans,
            jobs,
            tol,
            meta,
        })
    }

    /// What the stream's reader needs besides the lines.
    pub fn meta(&self) -> &ToolpathMeta {
        &self.meta
    }

    /// Scan lines of all passes.
    pub fn line_count(&self) -> usize {
        self.jobs.len()
    }

    /// Lines per band for bands of about `positions` tool positions.
    pub fn band_lines(&self, positions: usize) -> usize {
        let widest = self.plans.iter().map(|p| p.n_along).max().unwrap_or(1);
        (positions / widest.max(1)).max(1)
    }

    /// One scan line, computed on its own: drop, follow, lift for roughing, reduce.
    fn line(&self, job: &LineJob) -> Vec<[f64; 3]> {
        let (plan, top) = (&self.plans[job.pass], self.dropper.top);
        let line = Line {
            axis: plan.axis,
            across: job.across,
        };
        let samples: Vec<(f64, f64)> = (0..plan.n_along)
            .map(|k| {
                let kk = if job.reverse { plan.n_along - 1 - k } else { k };
                let a = kk as f64 * plan.along;
                let (x, y) = line_xy(plan.axis, job.across, a);
                (a, self.dropper.drop_at(x, y))
            })
            .collect();
        // Vertices on the drop surface wherever a step's chord would pass under it.
        // Roughing lifts the finishing surface by a convex map (max(z + leave, level)),
        // which keeps every chord above the lifted surface.
        let pts: Vec<[f64; 3]> = self
            .dropper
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
        match self.tol {
            Some(t) => super::toolpath::reduce_line(&pts, t),
            None => pts,
        }
    }

    /// Compute every line, `band_lines` at a time (the lines of a band in parallel, each
    /// independently), and write the stream (header, then each band in line order as soon
    /// as it is computed): the bytes depend neither on the band size nor on the threads.
    pub fn write(
        &self,
        band_lines: usize,
        progress: &Progress,
        out: &mut dyn Write,
    ) -> Result<(), MachiningError> {
        let io = |e: std::io::Error| MachiningError::Io(e.to_string());
        write_header(&self.meta, out).map_err(io)?;
        let band_lines = band_lines.max(1);
        let n_jobs = self.jobs.len().max(1);
        let done = AtomicUsize::new(0);
        let mut buf = Vec::new();
        for band in self.jobs.chunks(band_lines) {
            let lines: Option<Vec<Vec<[f64; 3]>>> = band
                .par_iter()
                .map(|job| {
                    if progress.cancelled() {
                        return None;
                    }
                    let pts = self.line(job);
                    let d = done.fetch_add(1, Ordering::Relaxed) + 1;
                    if d & 63 == 0 || d == n_jobs {
                        (progress.report)(d as f64 / n_jobs as f64);
                    }
                    Some(pts)
                })
                .collect();
            let lines = lines.ok_or(MachiningError::Cancelled)?;
            buf.clear();
            for line in &lines {
                encode_line(line, &mut buf);
            }
            out.write_all(&buf).map_err(io)?;
        }
        Ok(())
    }

    /// The whole stream in memory.
    pub fn in_memory(self, progress: &Progress) -> Result<Toolpath, MachiningError> {
        let mut bytes = Vec::new();
        self.write(self.band_lines(BAND_POSITIONS), progress, &mut bytes)?;
        Toolpath::from_bytes(self.meta, &bytes)
    }
}

/// Reduce every line of a full-resolution toolpath (in memory: tests). Reducing twice would
/// let errors add up, so an already reduced toolpath is an error.
pub fn reduce_toolpath(tp: &ToolpathView, tol_mm: f64) -> Result<Toolpath, MachiningError> {
    if !(tol_mm.is_finite() && tol_mm >= 0.0) {
        return Err(invalid("tolerance", format!("{tol_mm} mm must be ≥ 0")));
    }
    if let Some(t) = tp.meta.reduced_tolerance_mm {
        return Err(invalid(
            "toolpath",
            format!("already reduced with tolerance {t} mm"),
        ));
    }
    let lines: Vec<Vec<Vec<[f64; 3]>>> = tp
        .passes()
        .map(|p| {
            p.lines()
                .map(|l| super::toolpath::reduce_line(l, tol_mm))
                .collect()
        })
        .collect();
    let mut meta = tp.meta.clone();
    meta.reduced_tolerance_mm = Some(tol_mm);
    Toolpath::from_lines(meta, &lines)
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
        let v = tp.view();
        let passes: Vec<_> = v.passes().collect();
        assert_eq!(passes.len(), 2);
        let px = &passes[0];
        let n = px.info.n_lines;
        assert_eq!(px.info.axis, Axis::X);
        assert_eq!(px.line(0)[0][0], 0.0);
        assert!((px.line(0).last().unwrap()[0] - 6.0).abs() < 1e-12);
        assert!(
            (px.line(1)[0][0] - 6.0).abs() < 1e-12,
            "zig-zag reverses line 1"
        );
        assert!((px.line(n - 1)[0][1] - 2.0).abs() < 1e-12);
        assert_eq!(px.info.n_along, 25);
        let py = &passes[1];
        assert_eq!(py.info.axis, Axis::Y);
        assert!((py.line(py.info.n_lines - 1)[0][0] - 6.0).abs() < 1e-12);
        params.direction = Direction::OneWay;
        params.milling = Milling::Climb;
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let v = tp.view();
        let passes: Vec<_> = v.passes().collect();
        assert!(passes[0].lines().all(|l| l[0][0] == 0.0));
        assert!(passes[1].lines().all(|l| l[0][1] > 1.9));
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
        let (a, b) = (run_with(1), run_with(2));
        assert_eq!(a.bytes(), b.bytes());
        assert_eq!(a.meta, b.meta);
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
        let v = tp.view();
        let passes: Vec<_> = v.passes().collect();
        assert_eq!(passes.len(), levels + 2);
        for (k, pass) in passes[..levels].iter().enumerate() {
            let PassKind::Rough { level_mm } = pass.info.kind else {
                panic!("pass {k} should rough")
            };
            assert!((level_mm + 0.3 * (k + 1) as f64).abs() < 1e-12);
            assert!((pass.info.step_across_mm - 0.2).abs() < 1e-12);
            for pt in pass.lines().flatten() {
                let finish = d.drop_at(pt[0], pt[1]) - d.top;
                assert!(pt[2] >= level_mm - 1e-12);
                assert!(pt[2] >= finish + 0.05 - 1e-12);
                assert!(pt[2] == level_mm || (pt[2] - finish - 0.05).abs() < 1e-12);
            }
        }
        assert!(matches!(passes[levels].info.kind, PassKind::Finish));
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
        assert_eq!(red, reduce_toolpath(&full.view(), 1e-4).unwrap());
        let (kept, all) = (red.view().point_count(), full.view().point_count());
        assert!(kept * 3 < all, "reduction keeps {kept} of {all}");
        assert!(reduce_toolpath(&red.view(), 1e-4).is_err(), "reduced twice");
    }

    /// The stream written in bands of any size, by any number of threads, is the same
    /// bytes: each line is computed on its own and written in order.
    #[test]
    fn bands_of_any_size_and_threads_write_the_same_stream() {
        let mut rng = Pcg64::seed_from_u64(21);
        // Off-centre and non-square, with roughing: passes of different line counts.
        let field = random_field(&mut rng, 3, 2, 0.7, 0.5);
        let tool = random_tool(&mut rng, 1);
        let params = PathParams {
            step_along_mm: 0.09,
            step_across_mm: 0.13,
            roughing: Some(super::super::Roughing {
                stepdown_mm: 0.2,
                stock_to_leave_mm: 0.03,
                stepover_mm: 0.3,
            }),
            ..PathParams::default()
        };
        let plan = DropPlan::new(&field, &tool, &params, Some(1e-3)).unwrap();
        let n = plan.line_count();
        assert!(n > 10, "{n} lines");
        let written = |band: usize, threads: usize| {
            let mut out = Vec::new();
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| no_progress(|p| plan.write(band, p, &mut out)))
                .unwrap();
            out
        };
        let whole = no_progress(|p| drop_cutter_reduced(&field, &tool, &params, 1e-3, p)).unwrap();
        assert_eq!(&whole.meta, plan.meta());
        for band in [1, 2, 3, 7, n - 1, n, n + 1, 10 * n] {
            for threads in [1, 2] {
                assert_eq!(
                    written(band, threads),
                    whole.bytes(),
                    "bands of {band} lines"
                );
            }
        }
        // A sink that fails stops the run with its error, no panic.
        struct Full;
        impl Write for Full {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("disk full"))
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let e = no_progress(|p| plan.write(4, p, &mut Full)).unwrap_err();
        assert!(matches!(e, MachiningError::Io(_)), "{e}");
    }
}
