//! The ordered start of the annealing, and how many domes it needs to stay within a depth.
//!
//! A single "dome" (p falling along every row, q along every column) leaves valleys only at
//! the seams, but its height is the running sum of half the slopes across the whole tile:
//! on the spiral 3.2 mm, where the paper milled 1–3 mm (issue 12). Splitting the tile into
//! k×k blocks, each a smaller dome made of an even share of every slope, keeps the order
//! (and the rows' closure) and divides the depth by about k, at the price of k seams per row.

use crate::design::integrate::{integrate, IntegrateMethod};
use crate::types::{Samples, SlopeField};

/// `[start, end)` of part `k` of `n` cut into `parts` near-equal pieces.
fn part(n: usize, parts: usize, k: usize) -> (usize, usize) {
    (k * n / parts, (k + 1) * n / parts)
}

/// A Knothe–Rosenblatt-style ordered start in `domes`×`domes` blocks: sample identities
/// (indices into `base`) by position. Within a block, columns are slabs of decreasing p,
/// each column sorted by decreasing q, so p never rises along a block's row and q never
/// along its column (valleys only at the seams). Samples are dealt to the blocks in
/// decreasing p, each to the block furthest below its share, so every block holds an
/// even share of the slopes.
pub(super) fn sorted_start(base: &SlopeField, domes: u32) -> Vec<u32> {
    let (w, h) = (base.w, base.h);
    let k = (domes.max(1) as usize).min(w).min(h).max(1);
    let mut ids: Vec<u32> = (0..(w * h) as u32).collect();
    let by_p = |a: &u32, b: &u32| {
        base.p[*b as usize]
            .total_cmp(&base.p[*a as usize])
            .then(a.cmp(b))
    };
    let by_q = |a: &u32, b: &u32| {
        base.q[*b as usize]
            .total_cmp(&base.q[*a as usize])
            .then(a.cmp(b))
    };
    ids.sort_by(by_p);
    // Blocks (bx, by) with their extents and capacities.
    let blocks: Vec<[usize; 4]> = (0..k * k)
        .map(|b| {
            let (x0, x1) = part(w, k, b % k);
            let (y0, y1) = part(h, k, b / k);
            [x0, x1, y0, y1]
        })
        .collect();
    let cap: Vec<usize> = blocks
        .iter()
        .map(|b| (b[1] - b[0]) * (b[3] - b[2]))
        .collect();
    let mut dealt: Vec<Vec<u32>> = cap.iter().map(|&c| Vec::with_capacity(c)).collect();
    for &id in &ids {
        // The block with the largest unfilled fraction of its capacity (lowest index on ties).
        let mut best = 0;
        let mut best_gap = f64::NEG_INFINITY;
        for (b, d) in dealt.iter().enumerate() {
            if d.len() >= cap[b] {
                continue;
            }
            let gap = 1.0 - d.len() as f64 / cap[b] as f64;
            if gap > best_gap {
                best_gap = gap;
                best = b;
            }
        }
        dealt[best].push(id);
    }
    let mut id_at = vec![0u32; w * h];
    for (b, [x0, x1, y0, y1]) in blocks.iter().copied().enumerate() {
        let bh = y1 - y0;
        let list = &mut dealt[b];
        list.sort_by(by_p);
        for x in 0..(x1 - x0) {
            let slab = &mut list[x * bh..(x + 1) * bh];
            slab.sort_by(by_q);
            for (y, &id) in slab.iter().enumerate() {
                id_at[(y0 + y) * w + x0 + x] = id;
            }
        }
    }
    id_at
}

/// The ordered start as a slope field.
fn start_field(base: &SlopeField, domes: u32) -> SlopeField {
    let id_at = sorted_start(base, domes);
    SlopeField {
        w: base.w,
        h: base.h,
        p: id_at.iter().map(|&i| base.p[i as usize]).collect(),
        q: id_at.iter().map(|&i| base.q[i as usize]).collect(),
    }
}

/// The fewest domes per side whose ordered start, integrated, is at most `max_depth_mm`
/// deep, with that depth; `None` when even the most domes tried (a quarter of the shorter
/// side) are deeper — the integration then has to clamp. The annealing starts from that
/// order and keeps most of it, so the start's depth is a good guide (and deterministic).
pub fn domes_for_depth(
    samples: &Samples,
    w: usize,
    h: usize,
    facet_size_mm: f64,
    max_depth_mm: f64,
    method: IntegrateMethod,
) -> Option<(u32, f64)> {
    // The samples in their given order (the start depends only on their slopes; the order
    // breaks ties), padded with zero slopes like the annealing's.
    let n = w * h;
    let slope = |k: usize, axis: usize| samples.slopes.get(k).map_or(0.0, |s| s[axis]);
    let base = SlopeField {
        w,
        h,
        p: (0..n).map(|k| slope(k, 0)).collect(),
        q: (0..n).map(|k| slope(k, 1)).collect(),
    };
    let most = (w.min(h) / 4).max(1) as u32;
    (1..=most).find_map(|k| {
        let f = integrate(&start_field(&base, k), facet_size_mm, method);
        let depth = f.top_mm() - f.bottom_mm();
        (depth <= max_depth_mm).then_some((k, depth))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::arrange::random_arrangement;
    use crate::design::arrange::tests::random_samples;

    #[test]
    fn domes_keep_every_sample_and_their_order() {
        for (w, h, k) in [(7, 5, 1), (7, 5, 2), (9, 9, 3), (4, 6, 2)] {
            let s = random_samples(w * h, (w + 10 * h) as u64);
            let base = random_arrangement(&s, w, h, 1);
            let id_at = sorted_start(&base, k);
            let mut seen = id_at.clone();
            seen.sort();
            assert_eq!(seen, (0..(w * h) as u32).collect::<Vec<_>>());
            let f = start_field(&base, k);
            // Inside a block p never rises along a row and q never along a column.
            for b in 0..(k * k) as usize {
                let ku = k as usize;
                let (x0, x1) = part(w, ku, b % ku);
                let (y0, y1) = part(h, ku, b / ku);
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        if x + 1 < x1 {
                            assert!(f.p[i + 1] <= f.p[i], "{w}x{h}/{k}: p rises at {x},{y}");
                        }
                        if y + 1 < y1 {
                            assert!(f.q[i + w] <= f.q[i], "{w}x{h}/{k}: q rises at {x},{y}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn more_domes_are_shallower() {
        let (w, h) = (24, 24);
        let s = random_samples(w * h, 3);
        let base = random_arrangement(&s, w, h, 0);
        let depth = |k| {
            let f = integrate(&start_field(&base, k), 1.0, IntegrateMethod::LeastSquares);
            f.top_mm() - f.bottom_mm()
        };
        let (d1, d2, d3) = (depth(1), depth(2), depth(3));
        assert!(d2 < 0.7 * d1 && d3 < d2, "{d1} {d2} {d3}");
        let (k, d) = domes_for_depth(
            &s,
            w,
            h,
            1.0,
            0.5 * (d1 + d2),
            IntegrateMethod::LeastSquares,
        )
        .unwrap();
        assert_eq!(k, 2);
        assert!((d - d2).abs() < 1e-9);
        assert!(domes_for_depth(&s, w, h, 1.0, 1e-3, IntegrateMethod::LeastSquares).is_none());
    }
}
