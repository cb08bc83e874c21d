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
//! opposite edge. Heights are in the **design's z** (G-code z + `ToolpathMeta::top_mm`), so they
//! compare directly with [`super::surface_raster`]. Uncut stock stays at the stock top (the
//! design's top, G-code Z = 0).

use super::cutter::Cutter;
use super::stream::{PassView, ToolpathView};
use super::{grid_spacing, invalid, Axis, MachiningError};
use crate::types::{HeightRaster, Tool};
use rayon::prelude::*;

/// Width of the along-line buckets whose lowest z lets a far line be skipped.
const BUCKET_MM: f64 = 0.1;

/// One scan line as the machine moves along it: its points, borrowed from the toolpath's
/// stream (never copied: issue 14), read as vertices (along coordinate, tip z) in
/// increasing along order, and the lowest z of the moves over each bucket of along
/// coordinate [k·BUCKET_MM, (k+1)·BUCKET_MM].
struct SweptLine<'a> {
    across: f64,
    line: &'a [[f64; 3]],
    /// The line is cut towards decreasing along: read it backwards.
    reversed: bool,
    /// Index of the along coordinate in a point (0 for x lines, 1 for y lines).
    k_along: usize,
    buckets: Vec<f64>,
}

impl SweptLine<'_> {
    fn len(&self) -> usize {
        self.line.len()
    }

    /// Vertex `k` in increasing along order: (along, z).
    #[inline]
    fn pt(&self, k: usize) -> (f64, f64) {
        let p = if self.reversed {
            &self.line[self.line.len() - 1 - k]
        } else {
            &self.line[k]
        };
        (p[self.k_along], p[2])
    }

    /// How many vertices lie before along coordinate `t` (they are sorted).
    fn before(&self, t: f64) -> usize {
        let (mut lo, mut hi) = (0, self.len());
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.pt(mid).0 < t {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo
    }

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
struct SweptPass<'a> {
    axis: Axis,
    lines: Vec<SweptLine<'a>>,
    zmin: f64,
    floor: FloorPyramid,
}

/// Side of a [`FloorPyramid`] cell (mm), along and across the lines: coarse enough that a
/// 300×300-facet pass is a few million cells, fine against the tool's reach.
const FLOOR_CELL_MM: f64 = 0.2;

/// Lowest move z over cells of one pass (lines × along), and its 2×2 minima level by level,
/// so that the lowest z within any window comes from at most four cells. A window's floor
/// lets [`envelope_at`] stop at `radius_for_depth(best − local floor)` instead of the whole
/// pass's lowest z: on a 4 mm deep relief the local floor is a fraction of a millimetre
/// below the surface, and the lines visited per sample drop accordingly. Values are a
/// superset's minimum, so never above the true floor of the window (the pruning stays
/// exact).
struct FloorPyramid {
    /// Across coordinate of cell row 0's lower edge.
    across0: f64,
    /// Levels from the finest: (columns along, rows across, minima row-major).
    levels: Vec<(usize, usize, Vec<f32>)>,
}

impl FloorPyramid {
    fn new(lines: &[SweptLine<'_>]) -> FloorPyramid {
        let across0 = lines.first().map_or(0.0, |l| l.across);
        let last = lines.last().map_or(0.0, |l| l.across);
        let rows = ((last - across0) / FLOOR_CELL_MM) as usize + 1;
        let per_cell = (FLOOR_CELL_MM / BUCKET_MM).round().max(1.0) as usize;
        let cols = lines
            .iter()
            .map(|l| l.buckets.len().div_ceil(per_cell))
            .max()
            .unwrap_or(1)
            .max(1);
        let mut base = vec![f32::INFINITY; rows * cols];
        for l in lines {
            let r = (((l.across - across0) / FLOOR_CELL_MM) as usize).min(rows - 1);
            for (b, &z) in l.buckets.iter().enumerate() {
                let cell = &mut base[r * cols + b / per_cell];
                *cell = cell.min(f32_at_most(z));
            }
        }
        let mut levels = vec![(cols, rows, base)];
        while let Some((c, r, v)) = levels.last().filter(|(c, r, _)| *c > 1 || *r > 1) {
            let (c2, r2) = (c.div_ceil(2), r.div_ceil(2));
            let mut up = vec![f32::INFINITY; c2 * r2];
            for j in 0..*r {
                for i in 0..*c {
                    let u = &mut up[(j / 2) * c2 + i / 2];
                    *u = u.min(v[j * c + i]);
                }
            }
            levels.push((c2, r2, up));
        }
        FloorPyramid { across0, levels }
    }

    /// One cell holding `z` (tests: the pass-wide floor the pyramid refines).
    #[cfg(test)]
    fn flat(z: f64) -> FloorPyramid {
        FloorPyramid {
            across0: 0.0,
            levels: vec![(1, 1, vec![f32_at_most(z)])],
        }
    }

    /// A lower bound of every move's z within `radius` of (`ta` along, `tc` across).
    fn floor_near(&self, ta: f64, tc: f64, radius: f64) -> f64 {
        // A hair wider, so that a cell boundary's rounding cannot drop a move at the edge.
        let radius = radius + 1e-9;
        let (cols, rows, _) = self.levels[0];
        let cell = |v: f64, n: usize| ((v / FLOOR_CELL_MM).floor().max(0.0) as usize).min(n - 1);
        let (c0, c1) = (cell(ta - radius, cols), cell(ta + radius, cols));
        let (r0, r1) = (
            cell(tc - radius - self.across0, rows),
            cell(tc + radius - self.across0, rows),
        );
        // The coarsest level needed: at 2^k ≥ span the window straddles at most two cells.
        let span = (c1 - c0).max(r1 - r0);
        let k = (usize::BITS - span.saturating_sub(1).leading_zeros()) as usize;
        let (c, _, v) = &self.levels[k.min(self.levels.len() - 1)];
        let (c0, c1, r0, r1) = (c0 >> k, c1 >> k, r0 >> k, r1 >> k);
        let mut low = f32::INFINITY;
        for r in r0..=r1 {
            for i in c0..=c1 {
                low = low.min(v[r * c + i]);
            }
        }
        low as f64
    }
}

/// The largest f32 not above `z` (a floor must not round upwards).
fn f32_at_most(z: f64) -> f32 {
    let f = z as f32;
    if (f as f64) > z {
        f.next_down()
    } else {
        f
    }
}

fn swept_pass<'a>(pass: &PassView<'a>) -> Option<SweptPass<'a>> {
    let (k_along, k_across) = match pass.info.axis {
        Axis::X => (0, 1),
        Axis::Y => (1, 0),
    };
    let mut lines: Vec<SweptLine> = pass
        .lines()
        .filter(|l| !l.is_empty())
        .map(|l| {
            let reversed = l.len() > 1 && l[0][k_along] > l[l.len() - 1][k_along];
            let mut sl = SweptLine {
                across: l[0][k_across],
                line: l,
                reversed,
                k_along,
                buckets: Vec::new(),
            };
            let end = sl.pt(sl.len() - 1).0.max(0.0);
            let mut buckets = vec![f64::INFINITY; (end / BUCKET_MM) as usize + 1];
            let bucket = |t: f64| ((t.max(0.0) / BUCKET_MM) as usize).min(buckets.len() - 1);
            let spans: Vec<(usize, usize, f64)> = if sl.len() == 1 {
                let p = sl.pt(0);
                vec![(bucket(p.0), bucket(p.0), p.1)]
            } else {
                (0..sl.len() - 1)
                    .map(|k| {
                        let (a, b) = (sl.pt(k), sl.pt(k + 1));
                        (bucket(a.0), bucket(b.0), a.1.min(b.1))
                    })
                    .collect()
            };
            for (b0, b1, z) in spans {
                for b in &mut buckets[b0..=b1] {
                    *b = b.min(z);
                }
            }
            sl.buckets = buckets;
            sl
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
    let floor = FloorPyramid::new(&lines);
    Some(SweptPass {
        axis: pass.info.axis,
        lines,
        zmin,
        floor,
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
/// farther than radius_for_depth(best − lowest z near the point) can win (the floor is
/// [`FloorPyramid::floor_near`] within the radius the previous floor allowed).
fn envelope_at(g: &SweptPass<'_>, c: &Cutter, x: f64, y: f64, mut best: f64) -> f64 {
    let (ta, tc) = match g.axis {
        Axis::X => (x, y),
        Axis::Y => (y, x),
    };
    let n = g.lines.len();
    let start = g.lines.partition_point(|l| l.across < tc);
    // The floor under the reach: the pass's lowest z at first, then the lowest z within
    // the current radius, refined whenever the radius has halved since.
    let (mut floor, mut refined_at) = (g.zmin, f64::INFINITY);
    // Walk outwards from the across coordinate, both sides interleaved.
    let (mut lo, mut hi) = (start as isize - 1, start);
    loop {
        let mut rs = c.radius_for_depth(best - floor) + 1e-12;
        if rs < 0.5 * refined_at {
            refined_at = rs;
            floor = floor.max(g.floor.floor_near(ta, tc, rs));
            rs = c.radius_for_depth(best - floor) + 1e-12;
        }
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
        if line.len() == 1 {
            let p = line.pt(0);
            best = best.min(segment_low(c, e, ta, p, p));
            continue;
        }
        // Moves overlapping [ta − w, ta + w].
        let first = line.before(ta - w).saturating_sub(1);
        for k in first..line.len() - 1 {
            let (a, b) = (line.pt(k), line.pt(k + 1));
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
/// edge x = size is not repeated), heights in the design's z, whole in memory: the bands of
/// [`MilledPlan`] in one array (tests and benches; the `milled` stage streams the bands).
pub fn milled_surface(
    toolpath: &ToolpathView,
    tool: &Tool,
    step_mm: f64,
) -> Result<HeightRaster, MachiningError> {
    let plan = MilledPlan::new(toolpath, tool, step_mm)?;
    let mut z = vec![0f32; plan.nx * plan.ny];
    plan.rows(0, &mut z);
    Ok(HeightRaster {
        nx: plan.nx,
        ny: plan.ny,
        dx_mm: plan.dx_mm,
        dy_mm: plan.dy_mm,
        z_mm: z,
    })
}

/// The as-milled raster's grid and the swept passes it is computed from, so that rows
/// can be computed a band at a time (issue 14: at 300×300 the raster is 9 M samples per
/// period; a band is what the caller streams out before computing the next).
pub struct MilledPlan<'a> {
    pub nx: usize,
    pub ny: usize,
    pub dx_mm: f64,
    pub dy_mm: f64,
    cutter: Cutter,
    grids: Vec<SweptPass<'a>>,
    top: f64,
    size: [f64; 2],
    /// Widest radius a position can still cut from the stock top: periodic copies of the
    /// panel matter only within it.
    reach: f64,
}

impl<'a> MilledPlan<'a> {
    /// Plan the raster over `toolpath`'s lines, which it borrows (the pipeline's are a
    /// memory map of the drop-cutter's stream).
    pub fn new(
        toolpath: &ToolpathView<'a>,
        tool: &Tool,
        step_mm: f64,
    ) -> Result<Self, MachiningError> {
        if !(step_mm.is_finite() && step_mm > 0.0) {
            return Err(invalid("raster step", format!("{step_mm} mm must be > 0")));
        }
        let cutter = Cutter::from_tool(tool)?;
        let [sx, sy] = toolpath.meta.size_mm;
        if !(sx > 0.0 && sy > 0.0) {
            return Err(invalid("toolpath", "empty panel"));
        }
        let (nx, dx_mm) = grid_spacing(sx, step_mm);
        let (ny, dy_mm) = grid_spacing(sy, step_mm);
        if (nx as f64) * (ny as f64) > 2.0e9 {
            return Err(invalid(
                "raster step",
                format!("{nx}×{ny} points is too many"),
            ));
        }
        let grids: Vec<SweptPass> = toolpath.passes().filter_map(|p| swept_pass(&p)).collect();
        let reach = grids
            .iter()
            .map(|g| cutter.radius_for_depth(-g.zmin.min(0.0)))
            .fold(0.0, f64::max);
        Ok(MilledPlan {
            nx,
            ny,
            dx_mm,
            dy_mm,
            cutter,
            grids,
            top: toolpath.meta.top_mm,
            size: [sx, sy],
            reach,
        })
    }

    /// Rows `j0 ..` of the raster into `out` (whole rows: `out.len()` a multiple of `nx`,
    /// at most up to row `ny`). Rows run in parallel, each independently, so a row's
    /// values depend neither on the thread count nor on the band it is computed in.
    pub fn rows(&self, j0: usize, out: &mut [f32]) {
        let (nx, c, reach) = (self.nx, &self.cutter, self.reach);
        assert!(
            out.len().is_multiple_of(nx) && j0 + out.len() / nx <= self.ny,
            "whole rows inside the raster"
        );
        let shifts = |v: f64, size: f64| {
            [(-size, v >= size - reach), (0.0, true), (size, v <= reach)]
                .into_iter()
                .filter(|s| s.1)
                .map(move |s| v + s.0)
        };
        let [sx, sy] = self.size;
        out.par_chunks_mut(nx).enumerate().for_each(|(k, row)| {
            let y = (j0 + k) as f64 * self.dy_mm;
            for (i, out) in row.iter_mut().enumerate() {
                let x = i as f64 * self.dx_mm;
                let mut best = 0.0; // uncut stock top
                for g in &self.grids {
                    for yy in shifts(y, sy) {
                        for xx in shifts(x, sx) {
                            best = envelope_at(g, c, xx, yy, best);
                        }
                    }
                }
                *out = (best + self.top) as f32;
            }
        });
    }

    /// Every row, `band_rows` at a time (the last band may be shorter), each band handed
    /// to `sink` in order as soon as it is computed; one band's buffer is reused.
    pub fn bands<E>(
        &self,
        band_rows: usize,
        mut sink: impl FnMut(&[f32]) -> Result<(), E>,
    ) -> Result<(), E> {
        let band_rows = band_rows.clamp(1, self.ny);
        let mut buf = vec![0f32; band_rows * self.nx];
        for j0 in (0..self.ny).step_by(band_rows) {
            let rows = band_rows.min(self.ny - j0);
            let band = &mut buf[..rows * self.nx];
            self.rows(j0, band);
            sink(band)?;
        }
        Ok(())
    }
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
    fn brute(tp: &ToolpathView, tool: &Tool, x: f64, y: f64) -> f64 {
        let reach = match tool.shape {
            ToolShape::Cone { .. } => tool.max_radius_mm,
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                tool.max_radius_mm.min(diameter_mm / 2.0)
            }
        };
        let [sx, sy] = tp.meta.size_mm;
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
            for line in tp.passes().flat_map(|p| p.lines().collect::<Vec<_>>()) {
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
        best + tp.meta.top_mm
    }

    /// The drop-cutter's path over `field` at the given steps, reduced within 2 µm.
    fn reduced_path(
        field: &FacetField,
        tool: &Tool,
        along: f64,
        across: f64,
    ) -> crate::machining::Toolpath {
        let params = PathParams {
            step_along_mm: along,
            step_across_mm: across,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(field, tool, &params, p)).unwrap();
        reduce_toolpath(&tp.view(), 2e-3).unwrap()
    }

    #[test]
    fn envelope_matches_brute_force_and_stays_above_design() {
        let mut rng = Pcg64::seed_from_u64(11);
        for case in 0..9 {
            let field = random_field(&mut rng, 3, 3, 1.0, 0.6);
            let tool = random_tool(&mut rng, case % 3);
            let red = reduced_path(&field, &tool, 0.1, 0.15);
            let m = milled_surface(&red.view(), &tool, 0.13).unwrap();
            for j in (case % 3..m.ny).step_by(3) {
                for i in (case % 2..m.nx).step_by(3) {
                    let (x, y) = (i as f64 * m.dx_mm, j as f64 * m.dy_mm);
                    let b = brute(&red.view(), &tool, x, y);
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

    /// Deep random reliefs (up to ±1.2 slope on 0.8 mm facets, 6×5 facets) and their passes.
    fn deep_passes(seed: u64) -> Vec<(crate::machining::Toolpath, Tool)> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..6)
            .map(|case| {
                let field = random_field(&mut rng, 6, 5, 0.8, 1.2);
                let tool = random_tool(&mut rng, case % 3);
                (reduced_path(&field, &tool, 0.05, 0.07), tool)
            })
            .collect()
    }

    #[test]
    fn floor_is_never_above_a_move_in_the_window() {
        use rand::Rng;
        let mut rng = Pcg64::seed_from_u64(5);
        for (tp, _) in deep_passes(3) {
            for pass in tp.view().passes() {
                let g = swept_pass(&pass).unwrap();
                for _ in 0..300 {
                    let ta = rng.gen_range(-1.0..6.0);
                    let tc = rng.gen_range(-1.0..6.0);
                    let r = rng.gen_range(0.01..2.0);
                    let floor = g.floor.floor_near(ta, tc, r);
                    for l in g.lines.iter().filter(|l| (l.across - tc).abs() <= r) {
                        for k in 0..l.len().saturating_sub(1) {
                            let (a, b) = (l.pt(k), l.pt(k + 1));
                            // The part of the move within [ta − r, ta + r], if any.
                            let (lo, hi) = (a.0.max(ta - r), b.0.min(ta + r));
                            if lo > hi {
                                continue;
                            }
                            let z =
                                |t: f64| a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0).max(1e-300);
                            assert!(
                                floor <= z(lo).min(z(hi)),
                                "floor {floor} above a move at {lo}..{hi} (window {ta}, {tc}, {r})"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn local_floor_prunes_without_changing_a_bit() {
        for (tp, tool) in deep_passes(8) {
            let c = Cutter::from_tool(&tool).unwrap();
            let [sx, sy] = tp.meta.size_mm;
            for pass in tp.view().passes() {
                let local = swept_pass(&pass).unwrap();
                let mut flat = swept_pass(&pass).unwrap();
                flat.floor = FloorPyramid::flat(flat.zmin);
                for j in 0..37 {
                    for i in 0..41 {
                        let (x, y) = (i as f64 * sx / 41.0, j as f64 * sy / 37.0);
                        for start in [0.0, -0.3] {
                            let a = envelope_at(&local, &c, x, y, start);
                            let b = envelope_at(&flat, &c, x, y, start);
                            assert_eq!(a.to_bits(), b.to_bits(), "at ({x}, {y}) from {start}");
                        }
                    }
                }
            }
        }
    }

    /// The bands of `plan`, `band_rows` at a time, concatenated; each band is whole rows.
    fn banded(plan: &MilledPlan, band_rows: usize) -> (Vec<f32>, Vec<usize>) {
        let (mut z, mut sizes) = (Vec::new(), Vec::new());
        plan.bands(band_rows, |band| {
            assert_eq!(band.len() % plan.nx, 0, "a band is whole rows");
            sizes.push(band.len() / plan.nx);
            z.extend_from_slice(band);
            Ok::<(), ()>(())
        })
        .unwrap();
        (z, sizes)
    }

    #[test]
    fn bands_of_any_height_give_the_whole_raster() {
        let mut rng = Pcg64::seed_from_u64(13);
        // Off-centre, non-square: 3 × 2 facets of 0.7 mm, so nx ≠ ny and ny = 11 is prime.
        let field = random_field(&mut rng, 3, 2, 0.7, 0.5);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.12,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let red = reduce_toolpath(&tp.view(), 2e-3).unwrap();
        let whole = milled_surface(&red.view(), &tool, 0.13).unwrap();
        let plan = MilledPlan::new(&red.view(), &tool, 0.13).unwrap();
        assert_eq!((plan.nx, plan.ny), (whole.nx, whole.ny));
        assert_eq!(
            plan.ny, 11,
            "the test wants a row count no band size divides"
        );
        for rows in [1, 2, 3, 4, 10, 11, 12, 1000] {
            let (z, sizes) = banded(&plan, rows);
            assert_eq!(z, whole.z_mm, "bands of {rows} rows");
            // Full bands, then the remainder: no row lost or repeated at a boundary.
            let r = rows.min(plan.ny);
            assert_eq!(sizes.len(), plan.ny.div_ceil(r), "bands of {rows} rows");
            assert!(sizes[..sizes.len() - 1].iter().all(|&s| s == r));
            assert_eq!(sizes.iter().sum::<usize>(), plan.ny);
        }
        // A band starting at any row gives that row as the whole raster has it, and the
        // rows are the envelope itself (brute force), on both sides of a band boundary.
        for j in [0, 4, 5, 10] {
            let mut row = vec![0f32; plan.nx];
            plan.rows(j, &mut row);
            assert_eq!(row[..], whole.z_mm[j * plan.nx..(j + 1) * plan.nx]);
            for (i, &v) in row.iter().enumerate() {
                let (x, y) = (i as f64 * plan.dx_mm, j as f64 * plan.dy_mm);
                let b = brute(&red.view(), &tool, x, y);
                assert!((v as f64 - b).abs() < 1e-5, "({x}, {y}): {v} vs {b}");
            }
        }
    }

    #[test]
    fn a_one_row_raster_is_one_band() {
        let mut rng = Pcg64::seed_from_u64(14);
        let field = random_field(&mut rng, 3, 1, 1.0, 0.5);
        let tool = random_tool(&mut rng, 1);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.15,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        // The raster step is the panel's height: one row of samples.
        let plan = MilledPlan::new(&tp.view(), &tool, 1.0).unwrap();
        assert_eq!((plan.nx, plan.ny), (3, 1));
        for rows in [1, 5] {
            let (z, sizes) = banded(&plan, rows);
            assert_eq!(sizes, vec![1]);
            for (i, &v) in z.iter().enumerate() {
                let b = brute(&tp.view(), &tool, i as f64 * plan.dx_mm, 0.0);
                assert!((v as f64 - b).abs() < 1e-5, "sample {i}: {v} vs {b}");
            }
        }
    }

    #[test]
    fn a_failing_sink_stops_the_bands() {
        let mut rng = Pcg64::seed_from_u64(15);
        let field = random_field(&mut rng, 2, 2, 1.0, 0.4);
        let tool = random_tool(&mut rng, 2);
        let tp = no_progress(|p| drop_cutter(&field, &tool, &PathParams::default(), p)).unwrap();
        let plan = MilledPlan::new(&tp.view(), &tool, 0.2).unwrap();
        let mut calls = 0;
        let r = plan.bands(2, |_| {
            calls += 1;
            if calls == 2 {
                Err("disk full")
            } else {
                Ok(())
            }
        });
        assert_eq!(r, Err("disk full"));
        assert_eq!(calls, 2, "no band is computed after the sink fails");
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
        let red = reduce_toolpath(&tp.view(), 1e-4).unwrap();
        let a = milled_surface(&tp.view(), &tool, 0.07).unwrap();
        let b = milled_surface(&red.view(), &tool, 0.07).unwrap();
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
        let m = milled_surface(&tp.view(), &tool, 0.01).unwrap();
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
