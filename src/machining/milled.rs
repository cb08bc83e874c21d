//! The as-milled surface: the lower envelope of the tool swept along every move of every
//! pass (DESIGN.md "surface, toolpath"), continuously along each straight move, not only
//! at its vertices or at the raster positions. It predicts the flat strips of tip width a
//! cone leaves in valleys — the paper's spurious central highlight (§5) — and the scallops
//! between scan lines.
//!
//! Frame: the raster is **one period** of the panel from the G-code origin: sample (i, j) at
//! (i·dx, j·dy) for i < nx, j < ny, with nx·dx = size_x (x = size_x is x = 0 again, as the
//! tracer's `SimSurface::Raster` reads it). The panel is periodic (the drop-cutter treats the
//! tile so), so the envelope near an edge also takes the cuts of the positions across the
//! opposite edge. Heights are in the **design's z** (G-code z + `Toolpath::top_mm`), so they
//! compare directly with [`super::surface_raster`]. Uncut stock stays at the stock top (the
//! design's top, G-code Z = 0).

use super::cutter::Cutter;
use super::{grid_spacing, invalid, Axis, MachiningError, Pass, Toolpath};
use crate::types::{HeightRaster, Tool};
use rayon::prelude::*;

/// Width of the along-line buckets whose lowest z lets a far line be skipped.
const BUCKET_MM: f64 = 0.1;

/// One scan line as the machine moves along it: vertices (along coordinate, tip z) in
/// increasing along order, and the lowest z of the moves over each bucket of along
/// coordinate [k·BUCKET_MM, (k+1)·BUCKET_MM].
struct SweptLine {
    across: f64,
    pts: Vec<(f64, f64)>,
    buckets: Vec<f64>,
}

impl SweptLine {
    /// Lowest z of the moves over along coordinates [lo, hi].
    fn low_over(&self, lo: f64, hi: f64) -> f64 {
        let n = self.buckets.len() as isize;
        let b0 = ((lo / BUCKET_MM).floor() as isize).clamp(0, n - 1) as usize;
        let b1 = ((hi / BUCKET_MM).floor() as isize).clamp(0, n - 1) as usize;
        self.buckets[b0..=b1]
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min)
    }
}

/// A pass's lines, sorted by their across coordinate.
struct SweptPass {
    axis: Axis,
    lines: Vec<SweptLine>,
    zmin: f64,
}

fn swept_pass(pass: &Pass) -> Option<SweptPass> {
    let (k_along, k_across) = match pass.axis {
        Axis::X => (0, 1),
        Axis::Y => (1, 0),
    };
    let mut lines: Vec<SweptLine> = pass
        .lines
        .iter()
        .filter(|l| !l.is_empty())
        .map(|l| {
            let mut pts: Vec<(f64, f64)> = l.iter().map(|p| (p[k_along], p[2])).collect();
            if pts.len() > 1 && pts[0].0 > pts[pts.len() - 1].0 {
                pts.reverse();
            }
            let end = pts.last().map_or(0.0, |p| p.0).max(0.0);
            let mut buckets = vec![f64::INFINITY; (end / BUCKET_MM) as usize + 1];
            let bucket = |t: f64| ((t.max(0.0) / BUCKET_MM) as usize).min(buckets.len() - 1);
            let spans: Vec<(usize, usize, f64)> = if pts.len() == 1 {
                vec![(bucket(pts[0].0), bucket(pts[0].0), pts[0].1)]
            } else {
                pts.windows(2)
                    .map(|w| (bucket(w[0].0), bucket(w[1].0), w[0].1.min(w[1].1)))
                    .collect()
            };
            for (b0, b1, z) in spans {
                for b in &mut buckets[b0..=b1] {
                    *b = b.min(z);
                }
            }
            SweptLine {
                across: l[0][k_across],
                pts,
                buckets,
            }
        })
        .collect();
    if lines.is_empty() {
        return None;
    }
    lines.sort_by(|a, b| a.across.total_cmp(&b.across));
    let zmin = lines
        .iter()
        .flat_map(|l| l.buckets.iter())
        .cloned()
        .fold(f64::INFINITY, f64::min);
    Some(SweptPass {
        axis: pass.axis,
        lines,
        zmin,
    })
}

/// Lowest point of the tool surface over a point at distance `e` from a straight move
/// and at along offset `ta`, over the move from (t0, z0) to (t1, z1): the minimum of the
/// convex z(t) + f(√(e² + (t − ta)²)), closed form ([`Cutter::edge_argmax`] of the negated
/// slope), within the tool's reach.
#[inline]
fn segment_low(c: &Cutter, e: f64, ta: f64, a: (f64, f64), b: (f64, f64)) -> f64 {
    let w = (c.reach * c.reach - e * e).max(0.0).sqrt();
    let (lo, hi) = (a.0.max(ta - w), b.0.min(ta + w));
    if lo > hi {
        return f64::INFINITY;
    }
    let span = b.0 - a.0;
    let slope = if span > 0.0 { (b.1 - a.1) / span } else { 0.0 };
    let z = |t: f64| {
        if span > 0.0 {
            a.1 + slope * (t - a.0)
        } else {
            a.1.min(b.1)
        }
    };
    let t = (ta + c.edge_argmax(-slope, e)).clamp(lo, hi);
    z(t) + c.f((t - ta).hypot(e))
}

/// Lowest tool surface over (x, y) swept by one pass, starting from `best` (G-code
/// frame). Lines are visited nearest first; a line or a move whose lowest z, raised by the
/// profile at its nearest distance, cannot beat `best` is skipped, and no candidate
/// farther than radius_for_depth(best − lowest z of the pass) can win.
fn envelope_at(g: &SweptPass, c: &Cutter, x: f64, y: f64, mut best: f64) -> f64 {
    let (ta, tc) = match g.axis {
        Axis::X => (x, y),
        Axis::Y => (y, x),
    };
    let n = g.lines.len();
    let start = g.lines.partition_point(|l| l.across < tc);
    // Walk outwards from the across coordinate, both sides interleaved.
    let (mut lo, mut hi) = (start as isize - 1, start);
    loop {
        let rs = c.radius_for_depth(best - g.zmin) + 1e-12;
        let dl = if lo >= 0 {
            tc - g.lines[lo as usize].across
        } else {
            f64::INFINITY
        };
        let dh = if hi < n {
            g.lines[hi].across - tc
        } else {
            f64::INFINITY
        };
        let (line, e) = if dl <= dh {
            if dl > rs {
                break;
            }
            lo -= 1;
            (&g.lines[(lo + 1) as usize], dl)
        } else {
            if dh > rs {
                break;
            }
            hi += 1;
            (&g.lines[hi - 1], dh)
        };
        if e > c.reach {
            continue;
        }
        let w = (rs * rs - e * e).max(0.0).sqrt();
        if line.low_over(ta - w, ta + w) + c.f(e) >= best {
            continue;
        }
        let pts = &line.pts;
        if pts.len() == 1 {
            best = best.min(segment_low(c, e, ta, pts[0], pts[0]));
            continue;
        }
        // Moves overlapping [ta − w, ta + w].
        let first = pts.partition_point(|p| p.0 < ta - w).saturating_sub(1);
        for k in first..pts.len() - 1 {
            let (a, b) = (pts[k], pts[k + 1]);
            if a.0 > ta + w {
                break;
            }
            let gap = (a.0 - ta).max(ta - b.0).max(0.0);
            if a.1.min(b.1) + c.f((gap * gap + e * e).sqrt()) >= best {
                continue;
            }
            best = best.min(segment_low(c, e, ta, a, b));
        }
    }
    best
}

/// The as-milled surface on a raster of spacing ≤ `step_mm`, one period of the panel (the
/// edge x = size is not repeated), heights in the design's z. Raster rows run in parallel,
/// each independently, so the result does not depend on the thread count.
pub fn milled_surface(
    toolpath: &Toolpath,
    tool: &Tool,
    step_mm: f64,
) -> Result<HeightRaster, MachiningError> {
    if !(step_mm.is_finite() && step_mm > 0.0) {
        return Err(invalid("raster step", format!("{step_mm} mm must be > 0")));
    }
    let c = Cutter::from_tool(tool)?;
    let [sx, sy] = toolpath.size_mm;
    if !(sx > 0.0 && sy > 0.0) {
        return Err(invalid("toolpath", "empty panel"));
    }
    let (nx, dx) = grid_spacing(sx, step_mm);
    let (ny, dy) = grid_spacing(sy, step_mm);
    if (nx as f64) * (ny as f64) > 2.0e9 {
        return Err(invalid(
            "raster step",
            format!("{nx}×{ny} points is too many"),
        ));
    }
    let grids: Vec<SweptPass> = toolpath.passes.iter().filter_map(swept_pass).collect();
    let top = toolpath.top_mm;
    // Periodic copies of the panel matter only within the widest radius a position can
    // still cut from the stock top.
    let reach = grids
        .iter()
        .map(|g| c.radius_for_depth(-g.zmin.min(0.0)))
        .fold(0.0, f64::max);
    let shifts = |v: f64, size: f64| {
        [(-size, v >= size - reach), (0.0, true), (size, v <= reach)]
            .into_iter()
            .filter(|s| s.1)
            .map(move |s| v + s.0)
    };
    let mut z = vec![0f32; nx * ny];
    z.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        let y = j as f64 * dy;
        for (i, out) in row.iter_mut().enumerate() {
            let x = i as f64 * dx;
            let mut best = 0.0; // uncut stock top
            for g in &grids {
                for yy in shifts(y, sy) {
                    for xx in shifts(x, sx) {
                        best = envelope_at(g, &c, xx, yy, best);
                    }
                }
            }
            *out = (best + top) as f32;
        }
    });
    Ok(HeightRaster {
        nx,
        ny,
        dx_mm: dx,
        dy_mm: dy,
        z_mm: z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::{random_field, random_tool};
    use crate::machining::toolpath::BELOW_MM;
    use crate::machining::{drop_cutter, reduce_toolpath, PassSet, PathParams};
    use crate::types::{no_progress, FacetField, ToolShape};
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    /// Brute force: min over every move of every pass, and of its periodic copies, of the
    /// tool surface over (x, y), each move minimised by ternary search (the tool surface
    /// over a point is convex along a straight move) instead of the closed form.
    fn brute(tp: &Toolpath, tool: &Tool, x: f64, y: f64) -> f64 {
        let reach = match tool.shape {
            ToolShape::Cone { .. } => tool.max_radius_mm,
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                tool.max_radius_mm.min(diameter_mm / 2.0)
            }
        };
        let [sx, sy] = tp.size_mm;
        let at = |a: &[f64; 3], b: &[f64; 3], u: f64, x: f64, y: f64| {
            let p: Vec<f64> = (0..3).map(|i| a[i] + u * (b[i] - a[i])).collect();
            let r = (p[0] - x).hypot(p[1] - y);
            if r <= reach {
                p[2] + tool.profile(r)
            } else {
                // Outside the reach: a steep convex continuation, which never wins.
                p[2] + tool.profile(reach) + 1e6 * (r - reach)
            }
        };
        let mut best = 0.0f64;
        // The panel is periodic: every move also cuts at its copies.
        for (kx, ky) in (-1..=1).flat_map(|a| (-1..=1).map(move |b| (a, b))) {
            let (x, y) = (x - kx as f64 * sx, y - ky as f64 * sy);
            // A copy farther than the reach from every move cannot cut here.
            if x < -reach || x > sx + reach || y < -reach || y > sy + reach {
                continue;
            }
            for line in tp.passes.iter().flat_map(|p| p.lines.iter()) {
                for w in line.windows(2) {
                    let (mut lo, mut hi) = (0.0, 1.0);
                    for _ in 0..100 {
                        let (m1, m2) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
                        if at(&w[0], &w[1], m1, x, y) <= at(&w[0], &w[1], m2, x, y) {
                            hi = m2;
                        } else {
                            lo = m1;
                        }
                    }
                    for u in [0.0, lo, 1.0] {
                        best = best.min(at(&w[0], &w[1], u, x, y));
                    }
                }
            }
        }
        best + tp.top_mm
    }

    #[test]
    fn envelope_matches_brute_force_and_stays_above_design() {
        let mut rng = Pcg64::seed_from_u64(11);
        for case in 0..9 {
            let field = random_field(&mut rng, 3, 3, 1.0, 0.6);
            let tool = random_tool(&mut rng, case % 3);
            let params = PathParams {
                step_along_mm: 0.1,
                step_across_mm: 0.15,
                ..PathParams::default()
            };
            let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
            let red = reduce_toolpath(&tp, 2e-3).unwrap();
            let m = milled_surface(&red, &tool, 0.13).unwrap();
            for j in (case % 3..m.ny).step_by(3) {
                for i in (case % 2..m.nx).step_by(3) {
                    let (x, y) = (i as f64 * m.dx_mm, j as f64 * m.dy_mm);
                    let b = brute(&red, &tool, x, y);
                    let v = m.z_mm[j * m.nx + i] as f64;
                    assert!(
                        (v - b).abs() < 1e-5,
                        "case {case} at ({x}, {y}): {v} vs {b}"
                    );
                    // No move gouges, so the envelope never dips below the design by
                    // more than the reduction's guarantee.
                    assert!(
                        v >= field.height_at(x, y) - BELOW_MM - 1e-5,
                        "gouge at ({x}, {y})"
                    );
                }
            }
        }
    }

    #[test]
    fn reduced_path_gives_nearly_the_same_surface() {
        let mut rng = Pcg64::seed_from_u64(12);
        let field = random_field(&mut rng, 3, 3, 1.0, 0.4);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.05,
            step_across_mm: 0.1,
            passes: PassSet::X,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let red = reduce_toolpath(&tp, 1e-4).unwrap();
        let a = milled_surface(&tp, &tool, 0.07).unwrap();
        let b = milled_surface(&red, &tool, 0.07).unwrap();
        let d = a
            .z_mm
            .iter()
            .zip(&b.z_mm)
            .map(|(u, v)| (u - v).abs())
            .fold(0.0f32, f32::max);
        // The reduced moves lie within [−BELOW, +tolerance] of the drop surface.
        assert!(d as f64 <= 1e-4 + BELOW_MM + 1e-6, "max difference {d}");
    }

    #[test]
    fn valley_leaves_flat_strip_of_tip_width() {
        // A long V valley along y at x = 1: the cone's tip flat leaves a horizontal strip
        // of width = tip diameter at the bottom.
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![-0.5, 0.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.25, 0.25],
        };
        let tip = 0.2;
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 60.0,
                tip_diameter_mm: tip,
            },
            flute_length_mm: 3.0,
            max_radius_mm: 1.0,
        };
        let params = PathParams {
            step_along_mm: 0.01,
            step_across_mm: 0.05,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let m = milled_surface(&tp, &tool, 0.01).unwrap();
        let j = m.ny / 2;
        let bottom = 0.5 * tip / 2.0; // tip touches both flanks at ±tip/2
        let flat: Vec<f64> = (0..m.nx)
            .filter(|&i| ((m.z_mm[j * m.nx + i] as f64) - bottom).abs() < 1e-5)
            .map(|i| i as f64 * m.dx_mm)
            .collect();
        let width = flat.last().unwrap() - flat[0];
        assert!(
            (width - tip).abs() <= 0.011,
            "flat strip {width} mm, tip {tip} mm"
        );
        assert!((flat[0] + width / 2.0 - 1.0).abs() < 0.011);
    }
}
