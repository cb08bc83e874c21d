//! Exact drop-cutter against planar facets (paper §4: a conical bit cannot follow a
//! valley, so each tool position is the lowest tip z at which the tool does not cut below
//! the design anywhere under it — DESIGN.md "surface, toolpath").
//!
//! For a tool position c and a facet F (a plane h clipped to its square S), the tool touches
//! F at z = max over S ∩ D(c, reach) of g(x) = h(x) − f(|x − c|), f the tool profile. f is
//! convex and radially increasing for cone, ball and flat tools, so g is concave: its
//! maximum over the disk lies on the gradient ray of h at a closed-form radius (cone: the
//! uphill edge of the flat tip; ball: R·m/√(1+m²); flat: the rim). If that point is in S it
//! is the answer; otherwise the maximum is on the boundary of S ∩ D, i.e. on one of the four
//! square edges clipped to the disk (1-D concave maximisation, closed form per tool) or on
//! the disk's rim. No sampling: the result is exact up to rounding (≪ 0.1 µm).
//!
//! The tile is treated as **periodic** even for `repeat = [1, 1]`: near an edge the tool sees
//! the neighbouring copy's facets, because a panel is the tile repeated and a single tile
//! is cut from larger stock whose neighbourhood is what the tool would see in a panel.

use super::cutter::Cutter;
use super::MachiningError;
use crate::types::{FacetField, Tool};

mod blocks;
pub(super) use blocks::MARGIN_MM as BLOCK_MARGIN_MM;

/// Per-facet data precomputed once: the plane, its bounds and the tool's best offset.
#[derive(Debug, Clone, Copy)]
pub(super) struct FacetData {
    pub x0: f64,
    pub y0: f64,
    /// Plane z = z0 + p·x + q·y in tile coordinates.
    z0: f64,
    p: f64,
    q: f64,
    /// Highest corner.
    pub hmax: f64,
    /// Offset of the unconstrained maximiser from the tool axis, and f at it.
    pub offx: f64,
    pub offy: f64,
    f_off: f64,
    /// Offset of the reach disk's uphill rim point from the tool axis (`None` on a level
    /// facet): a constant per facet, computed once rather than with a `hypot` per touch.
    rim: Option<(f64, f64)>,
}

/// Drop-cutter engine for one field and one tool (precomputed, shareable across threads).
pub(crate) struct Dropper {
    facets: Vec<FacetData>,
    blocks: blocks::BlockMax,
    coarse: blocks::BlockMax,
    w: usize,
    h: usize,
    pub(super) s: f64,
    pub cutter: Cutter,
    pub top: f64,
}

impl FacetData {
    /// The highest the tool at axis (cx, cy) (facet's tile copy) could touch this facet's
    /// plane anywhere in its reach, the square ignored: h(c + offset) − f(offset), the
    /// unconstrained maximum. Linear in the tool position, and never below
    /// [`Dropper::touch`], which maximises the same concave g over less.
    #[inline]
    pub(super) fn plane_bound(&self, cx: f64, cy: f64) -> f64 {
        self.z0 + self.p * (cx + self.offx) + self.q * (cy + self.offy) - self.f_off
    }
}

impl Dropper {
    pub fn new(field: &FacetField, tool: &Tool) -> Result<Dropper, MachiningError> {
        super::check_facets(field)?;
        let cutter = Cutter::from_tool(tool)?;
        let s = field.facet_size_mm;
        let facets = (0..field.w * field.h)
            .map(|i| {
                let (fx, fy) = ((i % field.w) as f64, (i / field.w) as f64);
                let (p, q) = (field.p[i], field.q[i]);
                let (x0, y0) = (fx * s, fy * s);
                let z0 = field.z_mm[i] - p * (x0 + 0.5 * s) - q * (y0 + 0.5 * s);
                let m = p.hypot(q);
                let d = cutter.best_offset(m);
                let (offx, offy) = if m > 0.0 {
                    (d * p / m, d * q / m)
                } else {
                    (0.0, 0.0)
                };
                FacetData {
                    x0,
                    y0,
                    z0,
                    p,
                    q,
                    hmax: field.z_mm[i] + (p.abs() + q.abs()) * 0.5 * s,
                    offx,
                    offy,
                    f_off: cutter.f(d),
                    rim: (m > 0.0).then(|| (cutter.reach * p / m, cutter.reach * q / m)),
                }
            })
            .collect::<Vec<_>>();
        Ok(Dropper {
            blocks: blocks::BlockMax::new(&facets, field.w, field.h, blocks::BLOCK),
            coarse: blocks::BlockMax::new(&facets, field.w, field.h, blocks::COARSE),
            facets,
            w: field.w,
            h: field.h,
            s,
            cutter,
            top: field.top_mm(),
        })
    }

    /// Height of the periodic design surface at (x, y).
    #[inline]
    fn design_height(&self, x: f64, y: f64) -> f64 {
        let ix = (x / self.s).floor() as i64;
        let iy = (y / self.s).floor() as i64;
        let (jx, jy) = (ix.rem_euclid(self.w as i64), iy.rem_euclid(self.h as i64));
        let fd = &self.facets[jy as usize * self.w + jx as usize];
        let lx = x - (ix - jx) as f64 * self.s;
        let ly = y - (iy - jy) as f64 * self.s;
        fd.z0 + fd.p * lx + fd.q * ly
    }

    /// Exact touch height of the tool at axis (cx, cy) against one facet, if it can beat
    /// `best`. Coordinates are already shifted into the facet's tile copy.
    #[inline]
    pub(super) fn touch(&self, fd: &FacetData, cx: f64, cy: f64, best: f64) -> f64 {
        let c = &self.cutter;
        let (x1, y1) = (fd.x0 + self.s, fd.y0 + self.s);
        let ddx = (fd.x0 - cx).max(cx - x1).max(0.0);
        let ddy = (fd.y0 - cy).max(cy - y1).max(0.0);
        let dist2 = ddx * ddx + ddy * ddy;
        if dist2 > c.reach * c.reach {
            return f64::NEG_INFINITY;
        }
        // Early out: the facet's highest corner, lowered by the profile at the nearest
        // point of the square, cannot beat the current best.
        if fd.hmax - c.f(dist2.sqrt()) <= best {
            return f64::NEG_INFINITY;
        }
        let plane = |x: f64, y: f64| fd.z0 + fd.p * x + fd.q * y;
        let (sx, sy) = (cx + fd.offx, cy + fd.offy);
        if sx >= fd.x0 && sx <= x1 && sy >= fd.y0 && sy <= y1 {
            return plane(sx, sy) - fd.f_off;
        }
        let mut out = f64::NEG_INFINITY;
        let r2 = c.reach * c.reach;
        // Edges along x (y = y0, y1): slope p; foot point at x = cx, distance e = |y − cy|.
        // Distances by √(u² + e²), not `hypot`: both are below a millimetre or so, far from
        // overflow, and libm's hypot was a fifth of the drop-cutter's time (perf).
        for ye in [fd.y0, y1] {
            let e = (ye - cy).abs();
            if e > c.reach {
                continue;
            }
            let half = (r2 - e * e).max(0.0).sqrt();
            let (lo, hi) = ((cx - half).max(fd.x0), (cx + half).min(x1));
            if lo > hi {
                continue;
            }
            let x = (cx + c.edge_argmax(fd.p, e)).clamp(lo, hi);
            let r = ((x - cx) * (x - cx) + e * e).sqrt();
            out = out.max(plane(x, ye) - c.f(r));
        }
        // Edges along y (x = x0, x1): slope q.
        for xe in [fd.x0, x1] {
            let e = (xe - cx).abs();
            if e > c.reach {
                continue;
            }
            let half = (r2 - e * e).max(0.0).sqrt();
            let (lo, hi) = ((cy - half).max(fd.y0), (cy + half).min(y1));
            if lo > hi {
                continue;
            }
            let y = (cy + c.edge_argmax(fd.q, e)).clamp(lo, hi);
            let r = ((y - cy) * (y - cy) + e * e).sqrt();
            out = out.max(plane(xe, y) - c.f(r));
        }
        // The rim of the reach disk, in the uphill direction.
        if let Some((dx, dy)) = fd.rim {
            let (rx, ry) = (cx + dx, cy + dy);
            if rx >= fd.x0 && rx <= x1 && ry >= fd.y0 && ry <= y1 {
                out = out.max(plane(rx, ry) - c.f(c.reach));
            }
        }
        out
    }

    /// The facet of grid cell (ix, iy) of the periodic tiling, and the offset that shifts
    /// world coordinates into its tile copy (subtract it).
    #[inline]
    pub(super) fn cell(&self, ix: i64, iy: i64) -> (&FacetData, f64, f64) {
        let (jx, jy) = (ix.rem_euclid(self.w as i64), iy.rem_euclid(self.h as i64));
        let fd = &self.facets[jy as usize * self.w + jx as usize];
        (fd, (ix - jx) as f64 * self.s, (iy - jy) as f64 * self.s)
    }

    /// Lowest tip z (design frame) at tool axis (cx, cy): the highest touch of any facet
    /// in the search window, skipping blocks too low to beat the candidate (`blocks`).
    #[inline]
    pub fn drop_at(&self, cx: f64, cy: f64) -> f64 {
        let mut best = self.design_height(cx, cy);
        let (ix0, ix1, iy0, iy1) = self.window(cx, cy, best);
        let s = self.s;
        let reach = self.cutter.reach;
        // The window narrowed to what the highest facet corner near the tool allows (the
        // coarse blocks' maximum over the first window, not the tile's top).
        let near_top = self.window_top(ix0, ix1, iy0, iy1);
        let (ix0, ix1, iy0, iy1) = self.window_below(cx, cy, near_top - best);
        self.runs(ix0, ix1, iy0, iy1, |run| {
            let (x0, x1, y0, y1) = run.rect(s);
            let ddx = (x0 - cx).max(cx - x1).max(0.0);
            let ddy = (y0 - cy).max(cy - y1).max(0.0);
            // Less a margin: the facet test works in the facet's own tile copy, whose
            // rounding differs from these world coordinates where a corner sits exactly
            // on the reach (a flat tool's rim on a wall top, where vertices get inserted).
            let d = ((ddx * ddx + ddy * ddy).sqrt() - blocks::MARGIN_MM).max(0.0);
            if d > reach || run.max - self.cutter.f(d) <= best {
                return;
            }
            for iy in run.iy0..=run.iy1 {
                let jy = iy.rem_euclid(self.h as i64);
                let ly = cy - (iy - jy) as f64 * s;
                let row = jy as usize * self.w;
                for ix in run.ix0..=run.ix1 {
                    let jx = ix.rem_euclid(self.w as i64);
                    let lx = cx - (ix - jx) as f64 * s;
                    let t = self.touch(&self.facets[row + jx as usize], lx, ly, best);
                    if t > best {
                        best = t;
                    }
                }
            }
        });
        best
    }

    /// The cells (unwrapped, inclusive) that can hold a facet touching the tool at axis
    /// (cx, cy) above `best`: beyond `radius_for_depth(top − best)` the profile alone lifts
    /// every facet below the candidate.
    #[inline]
    fn window(&self, cx: f64, cy: f64, best: f64) -> (i64, i64, i64, i64) {
        self.window_below(cx, cy, self.top - best)
    }

    /// The cells within the radius at which the profile rises by `depth` (plus the
    /// rounding margin): every facet no higher than `depth` above the candidate and
    /// farther away is lifted below it.
    #[inline]
    fn window_below(&self, cx: f64, cy: f64, depth: f64) -> (i64, i64, i64, i64) {
        let rs = self.cutter.radius_for_depth(depth) + blocks::MARGIN_MM;
        let s = self.s;
        (
            ((cx - rs) / s).floor() as i64,
            ((cx + rs) / s).floor() as i64,
            ((cy - rs) / s).floor() as i64,
            ((cy + rs) / s).floor() as i64,
        )
    }

    /// [`Dropper::drop_at`] visiting every facet of the window: the reference the block
    /// search is tested against.
    #[cfg(test)]
    pub(crate) fn drop_at_exhaustive(&self, cx: f64, cy: f64) -> f64 {
        let mut best = self.design_height(cx, cy);
        let (ix0, ix1, iy0, iy1) = self.window(cx, cy, best);
        for iy in iy0..=iy1 {
            for ix in ix0..=ix1 {
                let (fd, ox, oy) = self.cell(ix, iy);
                let t = self.touch(fd, cx - ox, cy - oy, best);
                if t > best {
                    best = t;
                }
            }
        }
        best
    }
}

/// Facets steeper than the flank can cut (`Tool::max_cuttable_slope_deg`).
pub fn steep_facets(field: &FacetField, tool: &Tool) -> Vec<usize> {
    let lim = tool.max_cuttable_slope_deg();
    (0..field.p.len().min(field.q.len()))
        .filter(|&i| field.p[i].hypot(field.q[i]).atan().to_degrees() > lim)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::{brute_drop, random_field, random_tool};
    use crate::machining::{drop_cutter, PassSet, PathParams};
    use crate::types::{no_progress, ToolShape};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// The unclipped plane's bound (`along`'s cheap test) is never below the touch, for
    /// every tool kind, positions inside, beside and far from the facet, and slopes steeper
    /// than a cone's flank.
    #[test]
    fn plane_bound_is_never_below_the_touch() {
        let mut rng = Pcg64::seed_from_u64(17);
        let mut touched = 0;
        for case in 0..300 {
            let field = random_field(&mut rng, 3, 2, 0.7, if case % 2 == 0 { 0.5 } else { 4.0 });
            let tool = random_tool(&mut rng, case % 3);
            let d = Dropper::new(&field, &tool).unwrap();
            for fd in &d.facets {
                for _ in 0..20 {
                    let cx = fd.x0 + rng.gen_range(-1.5..2.5) * d.s;
                    let cy = fd.y0 + rng.gen_range(-1.5..2.5) * d.s;
                    let t = d.touch(fd, cx, cy, f64::NEG_INFINITY);
                    if t.is_finite() {
                        touched += 1;
                        let b = fd.plane_bound(cx, cy);
                        assert!(b >= t - 1e-12, "case {case}: bound {b} < touch {t}");
                    }
                }
            }
        }
        assert!(touched > 10_000, "{touched}");
    }

    #[test]
    fn matches_brute_force_on_random_fields() {
        let mut rng = Pcg64::seed_from_u64(2009);
        let mut worst_gap = 0.0f64;
        for case in 0..200 {
            let kind = case % 3;
            let field = random_field(&mut rng, 4, 4, 1.0, if case % 2 == 0 { 0.4 } else { 1.5 });
            let tool = random_tool(&mut rng, kind);
            let params = PathParams {
                step_along_mm: 0.3,
                step_across_mm: 0.3,
                passes: PassSet::X,
                ..PathParams::default()
            };
            let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
            let top = field.top_mm();
            let pass = tp.view().passes().next().expect("an x pass");
            assert_eq!(pass.info.n_lines, 15, "lines cover 0..=4 mm");
            for (li, line) in pass.lines().enumerate() {
                // Only every third line, to keep the debug run short.
                if (li + case) % 3 != 0 {
                    continue;
                }
                // The raster positions (vertices inserted between them sit on the drop
                // surface's ridges and jumps, where sampling converges badly).
                let on_raster = |pt: &&[f64; 3]| {
                    let k = pt[0] / 0.3;
                    (k - k.round()).abs() < 1e-9
                };
                for pt in line.iter().filter(on_raster) {
                    let z = pt[2] + top;
                    let (coarse, fine) = brute_drop(&field, &tool, pt[0], pt[1]);
                    assert!(
                        z >= fine - 1e-9 && z >= coarse - 1e-9,
                        "case {case} {:?}: gouge: drop {z} < brute {fine} at {pt:?}",
                        tool.shape
                    );
                    let gap = z - fine;
                    worst_gap = worst_gap.max(gap);
                    assert!(
                        gap < 1e-4,
                        "case {case} {:?}: drop {z} does not touch (brute {fine}) at {pt:?}",
                        tool.shape
                    );
                }
            }
        }
        assert!(worst_gap >= 0.0);
    }

    #[test]
    fn cone_in_symmetric_valley_stops_at_flank() {
        // Two facets forming a V valley: p = -0.5 then +0.5; a 90° cone with a sharp tip
        // (flank slope 1) reaches the valley bottom; a 30° cone too. With tip flat a the
        // tool stands a·0.5 above the bottom.
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![-0.5, 0.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.25, 0.25],
        };
        for (angle, tip) in [(90.0, 0.0), (30.0, 0.0), (60.0, 0.2)] {
            let tool = Tool {
                shape: ToolShape::Cone {
                    included_angle_deg: angle,
                    tip_diameter_mm: tip,
                },
                flute_length_mm: 3.0,
                max_radius_mm: 2.0,
            };
            let d = Dropper::new(&field, &tool).unwrap();
            let z = d.drop_at(1.0, 0.5);
            assert!((z - 0.5 * tip / 2.0).abs() < 1e-12, "angle {angle}: {z}");
            // On the flank away from the valley the tip sits on the design.
            let z2 = d.drop_at(1.7, 0.5);
            assert!(z2 >= field.height_at(1.7, 0.5) - 1e-12);
        }
    }

    #[test]
    fn periodic_neighbour_is_seen_at_the_edge() {
        // A high facet at x = w−1 must lift the tool at x = 0 (periodic tile).
        let field = FacetField {
            w: 3,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.0; 3],
            q: vec![0.0; 3],
            z_mm: vec![0.0, 0.0, 1.0],
        };
        let tool = Tool {
            shape: ToolShape::Flat { diameter_mm: 0.5 },
            flute_length_mm: 3.0,
            max_radius_mm: 0.25,
        };
        let d = Dropper::new(&field, &tool).unwrap();
        assert_eq!(d.drop_at(0.1, 0.5), 1.0);
        assert_eq!(d.drop_at(0.3, 0.5), 0.0);
    }

    #[test]
    fn steep_facets_flagged() {
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.2, 3.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.0, 0.0],
        };
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 38.0,
                tip_diameter_mm: 0.1,
            },
            flute_length_mm: 3.0,
            max_radius_mm: 1.0,
        };
        assert_eq!(steep_facets(&field, &tool), vec![1]);
    }
}
