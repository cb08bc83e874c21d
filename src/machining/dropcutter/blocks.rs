//! Block maxima that let the drop-cutter skip whole groups of facets.
//!
//! The search radius of a tool position comes from the depth of the whole tile below the
//! current candidate (`radius_for_depth(top − best)`). On a 300×300 tile of 0.254 mm facets
//! that radius spans ~30 facets each way, ~1000 facets per position, almost all of them too
//! low to touch (issue 14). Facets are grouped in 8×8 blocks with their highest corner; a
//! block whose maximum, lowered by the tool profile at the block's nearest point, cannot
//! beat the candidate is skipped whole. The same bound is what [`Dropper::touch`] applies
//! facet by facet, so the result is the same maximum, only found with fewer facets.

use super::{Dropper, FacetData};

/// Facets per block side.
const BLOCK: usize = 8;

/// Highest facet corner of each block of `BLOCK`×`BLOCK` facets (the last row and column
/// of blocks may be narrower).
pub(super) struct BlockMax {
    bw: usize,
    max: Vec<f64>,
}

impl BlockMax {
    pub(super) fn new(facets: &[FacetData], w: usize, h: usize) -> BlockMax {
        let (bw, bh) = (w.div_ceil(BLOCK), h.div_ceil(BLOCK));
        let mut max = vec![f64::NEG_INFINITY; bw * bh];
        for (i, f) in facets.iter().enumerate() {
            let b = (i / w / BLOCK) * bw + (i % w) / BLOCK;
            max[b] = max[b].max(f.hmax);
        }
        BlockMax { bw, max }
    }
}

/// Split the unwrapped facet index range `i0..=i1` (periodic with period n) into runs that
/// stay in one block of one tile copy: `(first, last, block)`.
fn runs(i0: i64, i1: i64, n: usize, mut each: impl FnMut(i64, i64, usize)) {
    let mut a = i0;
    while a <= i1 {
        let j = a.rem_euclid(n as i64) as usize;
        let block = j / BLOCK;
        let block_end = ((block + 1) * BLOCK).min(n) - 1;
        let b = i1.min(a + (block_end - j) as i64);
        each(a, b, block);
        a = b + 1;
    }
}

impl Dropper {
    /// Lowest tip z (design frame) at tool axis (cx, cy).
    #[inline]
    pub fn drop_at(&self, cx: f64, cy: f64) -> f64 {
        let mut best = self.design_height(cx, cy);
        let rs = self.cutter.radius_for_depth(self.top - best) + 1e-9;
        let s = self.s;
        let reach = self.cutter.reach;
        let ix0 = ((cx - rs) / s).floor() as i64;
        let ix1 = ((cx + rs) / s).floor() as i64;
        let iy0 = ((cy - rs) / s).floor() as i64;
        let iy1 = ((cy + rs) / s).floor() as i64;
        runs(iy0, iy1, self.h, |ya, yb, by| {
            let ddy = (ya as f64 * s - cy).max(cy - (yb + 1) as f64 * s).max(0.0);
            runs(ix0, ix1, self.w, |xa, xb, bx| {
                let ddx = (xa as f64 * s - cx).max(cx - (xb + 1) as f64 * s).max(0.0);
                let d = ddx.hypot(ddy);
                if d > reach || self.blocks.max[by * self.blocks.bw + bx] - self.cutter.f(d) <= best
                {
                    return;
                }
                for iy in ya..=yb {
                    let jy = iy.rem_euclid(self.h as i64);
                    let ly = cy - (iy - jy) as f64 * s;
                    let row = jy as usize * self.w;
                    for ix in xa..=xb {
                        let jx = ix.rem_euclid(self.w as i64);
                        let lx = cx - (ix - jx) as f64 * s;
                        let fd = &self.facets[row + jx as usize];
                        let t = self.touch(fd, lx, ly, best);
                        if t > best {
                            best = t;
                        }
                    }
                }
            });
        });
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::{FacetField, Tool, ToolShape};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Every facet of every periodic copy within the reach, with no early out at all.
    fn exhaustive(d: &Dropper, cx: f64, cy: f64) -> f64 {
        let mut best = d.design_height(cx, cy);
        let (s, reach) = (d.s, d.cutter.reach);
        let ix0 = ((cx - reach) / s).floor() as i64 - 1;
        let ix1 = ((cx + reach) / s).floor() as i64 + 1;
        let iy0 = ((cy - reach) / s).floor() as i64 - 1;
        let iy1 = ((cy + reach) / s).floor() as i64 + 1;
        for iy in iy0..=iy1 {
            let jy = iy.rem_euclid(d.h as i64);
            for ix in ix0..=ix1 {
                let jx = ix.rem_euclid(d.w as i64);
                let fd = &d.facets[jy as usize * d.w + jx as usize];
                let lx = cx - (ix - jx) as f64 * s;
                let ly = cy - (iy - jy) as f64 * s;
                best = best.max(d.touch(fd, lx, ly, f64::NEG_INFINITY));
            }
        }
        best
    }

    /// On a rough 21×13 field (neither side a multiple of the block, so the last blocks are
    /// narrow and runs cross the wrap) with a cone reaching several blocks: the block search
    /// finds exactly the exhaustive maximum, at random off-grid positions and at the edges.
    #[test]
    fn block_search_equals_exhaustive_search() {
        let mut rng = Pcg64::seed_from_u64(14);
        let (w, h) = (21usize, 13usize);
        let n = w * h;
        let field = FacetField {
            w,
            h,
            facet_size_mm: 0.25,
            p: (0..n).map(|_| rng.gen_range(-0.6..0.6)).collect(),
            q: (0..n).map(|_| rng.gen_range(-0.6..0.6)).collect(),
            z_mm: (0..n).map(|_| rng.gen_range(0.0..1.5)).collect(),
        };
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 38.0,
                tip_diameter_mm: 0.1,
            },
            flute_length_mm: 11.0,
            max_radius_mm: 3.95,
        };
        let d = Dropper::new(&field, &tool).unwrap();
        let (tw, th) = (w as f64 * 0.25, h as f64 * 0.25);
        let mut points: Vec<(f64, f64)> = (0..400)
            .map(|_| (rng.gen_range(-1.0..tw + 1.0), rng.gen_range(-1.0..th + 1.0)))
            .collect();
        points.extend([(0.0, 0.0), (tw, th), (2.0, 0.0), (0.0, 1.75)]);
        for (x, y) in points {
            assert_eq!(d.drop_at(x, y), exhaustive(&d, x, y), "at ({x}, {y})");
        }
    }
}
