//! Block maxima that let the drop-cutter skip whole groups of facets (issue 14).
//!
//! The search window of a tool position (or of a raster step) comes from the depth of the
//! whole tile below the candidate, capped at the tool's reach: on a 300×300 tile of
//! 0.254 mm facets and a 1/8 in shank that is ~13×13 facets per position, almost all too
//! low to touch. Facets are grouped in [`BLOCK`]×[`BLOCK`] blocks with their highest
//! corner. A *run* is the part of one block (in one periodic tile copy) that falls in the
//! window; callers skip a run whose maximum, lowered by the tool profile at the run's
//! nearest point, cannot beat their candidate. That is the bound [`Dropper::touch`] applies
//! facet by facet (every facet's touch is at most its highest corner lowered by the profile
//! at its own nearest point, which is no nearer than the run's), so the maximum found is the
//! same value, bit for bit; only fewer facets are visited.

use super::{Dropper, FacetData};

/// Facets per block side: 4 facets of 0.254 mm are one 1 mm block, a few per tool reach.
pub(super) const BLOCK: usize = 4;

/// Facets per side of the coarse blocks that bound the window: the highest corner near
/// the tool, not the tile's, sets how far the tool can be lifted from (16 × 0.254 mm ≈ 4 mm).
pub(super) const COARSE: usize = 16;

/// Slack taken off a run's distance before it is compared with the reach and the profile,
/// so that rounding can never skip a run the per-facet test would keep (1 nm, against
/// distances of tenths of a millimetre).
pub(crate) const MARGIN_MM: f64 = 1e-6;

/// Highest facet corner of each block of `side`×`side` facets (the last row and column
/// of blocks may be narrower).
#[derive(Debug, Clone)]
pub(super) struct BlockMax {
    side: usize,
    bw: usize,
    max: Vec<f64>,
}

impl BlockMax {
    pub(super) fn new(facets: &[FacetData], w: usize, h: usize, side: usize) -> BlockMax {
        let (bw, bh) = (w.div_ceil(side), h.div_ceil(side));
        let mut max = vec![f64::NEG_INFINITY; bw * bh];
        for (i, f) in facets.iter().enumerate() {
            let b = (i / w / side) * bw + (i % w) / side;
            max[b] = max[b].max(f.hmax);
        }
        BlockMax { side, bw, max }
    }
}

/// The part of one block that lies in a search window: unwrapped cell indices (inclusive)
/// and the highest facet corner of the whole block.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Run {
    pub ix0: i64,
    pub ix1: i64,
    pub iy0: i64,
    pub iy1: i64,
    pub max: f64,
}

impl Run {
    /// The run's square in world coordinates: (x0, x1, y0, y1).
    #[inline]
    pub fn rect(&self, s: f64) -> (f64, f64, f64, f64) {
        (
            self.ix0 as f64 * s,
            (self.ix1 + 1) as f64 * s,
            self.iy0 as f64 * s,
            (self.iy1 + 1) as f64 * s,
        )
    }
}

/// Split the unwrapped index range `i0..=i1` (period `n`) into pieces that stay in one
/// block of one tile copy: `(first, last, block)`.
fn split(i0: i64, i1: i64, n: usize, side: usize, mut each: impl FnMut(i64, i64, usize)) {
    let mut a = i0;
    while a <= i1 {
        let j = a.rem_euclid(n as i64) as usize;
        let block = j / side;
        let block_end = ((block + 1) * side).min(n) - 1;
        let b = i1.min(a + (block_end - j) as i64);
        each(a, b, block);
        a = b + 1;
    }
}

impl Dropper {
    /// Every run of the window of cells `ix0..=ix1` × `iy0..=iy1` (unwrapped, so it may
    /// cross the tile's edges and cover several copies), row of blocks by row of blocks.
    pub(crate) fn runs(&self, ix0: i64, ix1: i64, iy0: i64, iy1: i64, each: impl FnMut(Run)) {
        runs_of(&self.blocks, self.w, self.h, (ix0, ix1, iy0, iy1), each)
    }

    /// The highest facet corner in the window (unwrapped cells, inclusive), from the
    /// coarse blocks: an upper bound, not the exact maximum.
    pub(crate) fn window_top(&self, ix0: i64, ix1: i64, iy0: i64, iy1: i64) -> f64 {
        let mut top = f64::NEG_INFINITY;
        runs_of(&self.coarse, self.w, self.h, (ix0, ix1, iy0, iy1), |run| {
            top = top.max(run.max)
        });
        top
    }
}

fn runs_of(
    blocks: &BlockMax,
    w: usize,
    h: usize,
    (ix0, ix1, iy0, iy1): (i64, i64, i64, i64),
    mut each: impl FnMut(Run),
) {
    split(iy0, iy1, h, blocks.side, |ya, yb, by| {
        split(ix0, ix1, w, blocks.side, |xa, xb, bx| {
            each(Run {
                ix0: xa,
                ix1: xb,
                iy0: ya,
                iy1: yb,
                max: blocks.max[by * blocks.bw + bx],
            })
        })
    })
}

#[cfg(test)]
mod tests {
    use crate::machining::bench::bench_field;
    use crate::machining::dropcutter::Dropper;
    use crate::machining::testutil::{random_field, random_tool};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// The block search returns exactly (bit for bit) what visiting every facet in the
    /// window returns, for cone, ball and flat tools, on ragged block grids (sides not
    /// multiples of the block) whose windows cross the periodic wrap, with walls.
    #[test]
    fn block_search_equals_exhaustive_search() {
        let mut rng = Pcg64::seed_from_u64(14);
        let mut positions = 0;
        for case in 0..90 {
            let (w, h) = (rng.gen_range(3..23), rng.gen_range(2..19));
            let facet_mm = rng.gen_range(0.2..1.2);
            let mut field = if case % 2 == 0 {
                random_field(&mut rng, w, h, facet_mm, 1.5)
            } else {
                bench_field(case, w, h, facet_mm, 0.6)
            };
            // Walls: a few facets lifted well above their neighbours.
            for _ in 0..(w * h / 6) {
                let i = rng.gen_range(0..w * h);
                field.z_mm[i] += rng.gen_range(0.2..1.5);
            }
            let tool = random_tool(&mut rng, case as usize % 3);
            let d = Dropper::new(&field, &tool).unwrap();
            let (tw, th) = (
                w as f64 * field.facet_size_mm,
                h as f64 * field.facet_size_mm,
            );
            let s = field.facet_size_mm;
            let reach = d.cutter.reach;
            for k in 0..300 {
                let (x, y) = if k % 2 == 0 {
                    (
                        rng.gen_range(-0.3 * tw..1.3 * tw),
                        rng.gen_range(-0.3 * th..1.3 * th),
                    )
                } else {
                    // Hostile: a facet corner (in any copy) exactly at the reach, where the
                    // rim of a flat tool touches a wall top and rounding decides.
                    let cx = rng.gen_range(-2..w as i64 + 2) as f64 * s;
                    let cy = rng.gen_range(-2..h as i64 + 2) as f64 * s;
                    let a = rng.gen_range(0.0..std::f64::consts::TAU);
                    (cx + reach * a.cos(), cy + reach * a.sin())
                };
                let fast = d.drop_at(x, y);
                let slow = d.drop_at_exhaustive(x, y);
                assert_eq!(
                    fast.to_bits(),
                    slow.to_bits(),
                    "case {case} {:?} {w}×{h} at ({x}, {y}): blocks {fast} vs all {slow}",
                    tool.shape
                );
                positions += 1;
            }
        }
        assert_eq!(positions, 90 * 300);
    }
}

#[cfg(test)]
mod speed {
    use crate::machining::bench::{large_tile_field, spiral_tool};
    use crate::machining::dropcutter::Dropper;
    use std::time::Instant;

    /// Drop queries on a 300×300 field of 0.254 mm facets (the large tile of issue 14)
    /// under a periodic dome 9.2 mm deep (what the 300×300 spiral came to) and the spiral
    /// example's 38° cone of 7.9 mm shank: block search against visiting every facet of
    /// the window, on the same positions. A measurement, not a test of speed: it asserts
    /// only that both agree.
    /// `cargo test --release --lib drop_query_speed -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn drop_query_speed_at_300() {
        let field = large_tile_field(300, 300, 300, 9.2);
        let d = Dropper::new(&field, &spiral_tool()).unwrap();
        let side = 300.0 * 0.254;
        let pts: Vec<(f64, f64)> = (0..400_000)
            .map(|k| {
                let line = (k / 4000) as f64;
                (
                    (k % 4000) as f64 * side / 4000.0,
                    line * side / 100.0 + 0.0127,
                )
            })
            .collect();
        let t = Instant::now();
        let fast: Vec<f64> = pts.iter().map(|&(x, y)| d.drop_at(x, y)).collect();
        let t_fast = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let slow: Vec<f64> = pts
            .iter()
            .map(|&(x, y)| d.drop_at_exhaustive(x, y))
            .collect();
        let t_slow = t.elapsed().as_secs_f64();
        assert_eq!(fast, slow);
        println!(
            "300×300 facets of 0.254 mm, 38° cone, {} drops on one thread: blocks {:.3} s \
             ({:.2} M/s), every facet {:.3} s ({:.2} M/s), {:.1}× faster; relief {:.2} mm deep",
            pts.len(),
            t_fast,
            pts.len() as f64 / t_fast / 1e6,
            t_slow,
            pts.len() as f64 / t_slow / 1e6,
            t_slow / t_fast,
            field.top_mm() - field.z_mm.iter().cloned().fold(f64::INFINITY, f64::min)
        );
    }
}

#[cfg(test)]
mod stage_speed {
    use crate::machining::bench::{large_tile_field, paper_path_params, spiral_tool};
    use crate::machining::drop_cutter;
    use crate::types::no_progress;

    /// The whole drop-cutter stage on a 300×8 strip of the large tile, for profiling:
    /// `cargo test --release --lib drop_stage_strip -- --ignored` under `perf record`.
    #[test]
    #[ignore]
    fn drop_stage_strip() {
        let field = large_tile_field(300, 300, 8, 9.2);
        let tp =
            no_progress(|p| drop_cutter(&field, &spiral_tool(), &paper_path_params(), p)).unwrap();
        assert!(tp.meta.positions > 0);
    }
}
