//! Depth as a constraint of the integration (issue 12: `[design] max_depth`).
//!
//! Every facet's corners must lie in one band `[L, L + max_depth]`. A facet with slopes
//! (p, q) spans `(|p| + |q|)·s` itself, so its centre height is boxed into
//! `[L + r, L + max_depth − r]` with `r = (|p| + |q|)·s/2`. A_v (the sum of
//! `∫|Δz|` over every edge, what `l1_heights` minimises) depends only on height
//! differences, so the band's floor can be fixed at 0 without loss: the best heights within
//! the depth are the minimiser of a convex function over a box.
//!
//! Two answers are computed and the better kept: the clamp (the free L1 heights clamped
//! into the band, its floor chosen to move them least) and, from it, the box-constrained
//! L1 heights (the same majorise–minimise IRLS as the free solve, each weighted
//! least-squares step replaced by projected SOR sweeps inside the box). Both steps only
//! ever lower A_v from a point inside the band, so the constrained answer is never worse
//! than the clamp.
//!
//! A tool-aware design (issue 12) asks for more: [`fit_depth_by`] then descends, inside the
//! same box and by the same projected steps, on another edge cost that is concave in the
//! squared jump (`ramp_walls::RampCost`, the as-milled raster's wall cost), from the
//! least-A_v heights. Without it the depth fit would undo what `ramp_walls` gathered:
//! on the spiral with `max_depth = 2.0` (tile seed 2009, w_wall 1), iteration 0's
//! as-milled W1 was 1.771° with the least-A_v fit alone and 1.483° with this one
//! (`ramp_walls::DEPTH_AREA_WEIGHT` has the other seeds).

use super::{descend, edge_l1_cost, edge_targets, reweight_edges};
use crate::types::{FacetField, SlopeField};

/// Why facet heights cannot fit within a depth.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "the design needs at least {needed_mm:.3} mm of depth (its steepest facet alone spans that), \
     more than the {max_depth_mm} mm allowed"
)]
pub struct DepthError {
    pub needed_mm: f64,
    pub max_depth_mm: f64,
}

/// An edge cost the depth fit descends on: concave in each edge's squared jump, so the
/// quadratic of weight `weight(m)` at the current jump m majorises it (`reweight_edges`).
pub trait EdgeCost {
    /// The whole cost of heights `z` (facet units) on `field`.
    fn cost(&self, field: &SlopeField, z: &[f64]) -> f64;
    /// φ'(m)/(2m) for the edge cost φ, at jump m (facet units).
    fn weight(&self, m: f64) -> f64;
}

/// A_v: every micron of jump costs the same (`integrate`'s L1 heights).
pub struct WallArea;

impl EdgeCost for WallArea {
    fn cost(&self, field: &SlopeField, z: &[f64]) -> f64 {
        edge_l1_cost(field, z)
    }
    fn weight(&self, m: f64) -> f64 {
        1.0 / (2.0 * m)
    }
}

/// Fit the facets within `max_depth_mm` (top − bottom over the facet corners, issue 12):
/// when deeper, the centre heights are re-solved for the least A_v with every corner inside
/// one band of that depth (see the module doc). The slopes never change; the walls the
/// band adds are the price of the depth. Returns whether anything moved; lowest centre at 0.
pub fn fit_depth(facets: &mut FacetField, max_depth_mm: f64) -> Result<bool, DepthError> {
    fit_depth_by(facets, max_depth_mm, None)
}

/// [`fit_depth`], then, with `then`, the same box-constrained descent on that cost from
/// the least-A_v heights (kept only if it lowers it). The A_v fit first, because the
/// descent on a cost that saturates for tall jumps keeps the tall jumps it starts from:
/// from the clamp it kept more wall area on the spiral (A_v 0.0655 against 0.0633, for
/// the same as-milled W1).
pub fn fit_depth_by(
    facets: &mut FacetField,
    max_depth_mm: f64,
    then: Option<&dyn EdgeCost>,
) -> Result<bool, DepthError> {
    let half = facets.facet_size_mm / 2.0;
    let reach: Vec<f64> = (0..facets.z_mm.len())
        .map(|i| (facets.p[i].abs() + facets.q[i].abs()) * half)
        .collect();
    let needed = reach.iter().fold(0.0f64, |m, r| m.max(2.0 * r));
    if needed > max_depth_mm {
        return Err(DepthError {
            needed_mm: needed,
            max_depth_mm,
        });
    }
    if facets.top_mm() - facets.bottom_mm() <= max_depth_mm {
        return Ok(false);
    }
    // A hair inside the limit, so rounding never lands a corner outside it.
    let depth = max_depth_mm * (1.0 - 1e-9);
    let clamped = clamp_into_band(&facets.z_mm, &reach, depth);
    let s = facets.facet_size_mm;
    let field = SlopeField {
        w: facets.w,
        h: facets.h,
        p: facets.p.clone(),
        q: facets.q.clone(),
    };
    // Facet units, band floor at 0.
    let lo: Vec<f64> = reach.iter().map(|r| r / s).collect();
    let hi: Vec<f64> = reach.iter().map(|r| (depth - r) / s).collect();
    let start: Vec<f64> = clamped.iter().map(|z| z / s).collect();
    let descend_on = |cost: &dyn EdgeCost, from: Vec<f64>| -> Vec<f64> {
        let moved = boxed_heights(
            &field,
            &from,
            (&lo, &hi),
            (60, 400),
            |z| cost.cost(&field, z),
            |m| cost.weight(m),
        );
        if cost.cost(&field, &moved) < cost.cost(&field, &from) {
            moved
        } else {
            from
        }
    };
    let mut z = descend_on(&WallArea, start);
    if let Some(cost) = then {
        z = descend_on(cost, z);
    }
    let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
    for (out, v) in facets.z_mm.iter_mut().zip(&z) {
        *out = (v - zmin) * s;
    }
    Ok(true)
}

/// Each centre height clamped into the band where its corners stay inside
/// `[L, L + depth]`, with the band's floor L chosen to move the heights least (Σ |Δz| is
/// convex in L: ternary search). Heights in mm, band floor at 0 in the result.
fn clamp_into_band(z_mm: &[f64], reach: &[f64], depth: f64) -> Vec<f64> {
    let top = z_mm
        .iter()
        .zip(reach)
        .map(|(z, r)| z + r)
        .fold(f64::NEG_INFINITY, f64::max);
    let bottom = z_mm
        .iter()
        .zip(reach)
        .map(|(z, r)| z - r)
        .fold(f64::INFINITY, f64::min);
    let clamp = |z: f64, r: f64, floor: f64| z.clamp(floor + r, floor + depth - r);
    let cost = |floor: f64| -> f64 {
        z_mm.iter()
            .zip(reach)
            .map(|(&z, &r)| (z - clamp(z, r, floor)).abs())
            .sum()
    };
    let (mut lo, mut hi) = (bottom, (top - depth).max(bottom));
    for _ in 0..100 {
        let (m1, m2) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
        if cost(m1) <= cost(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    let floor = 0.5 * (lo + hi);
    z_mm.iter()
        .zip(reach)
        .map(|(&z, &r)| clamp(z, r, floor) - floor)
        .collect()
}

/// The L1 (A_v) heights with every centre inside `[lo_i, hi_i]`, from the feasible `start`
/// (facet units). Majorise–minimise as `l1_heights`: at the current heights each edge's
/// cost is bounded above by a quadratic that touches it there, and the weighted
/// least-squares sum of those quadratics is lowered inside the box by projected SOR (a
/// coordinate step over-relaxed by ω ∈ (0, 2), then clamped, never raises a convex
/// quadratic from a feasible point). So no step raises A_v and every iterate stays in
/// the box. `outer` reweightings, at most `sweeps` sweeps each; fixed sweep order.
#[cfg(test)]
pub(crate) fn boxed_l1_heights(
    field: &SlopeField,
    start: &[f64],
    lo: &[f64],
    hi: &[f64],
    outer: usize,
    sweeps: usize,
) -> Vec<f64> {
    let cost = |z: &[f64]| WallArea.cost(field, z);
    boxed_heights(field, start, (lo, hi), (outer, sweeps), cost, |m| {
        WallArea.weight(m)
    })
}

/// [`boxed_l1_heights`] for any edge cost that is concave in the squared jump: `weight(m)`
/// is the majorising quadratic's weight at jump m (φ'(m)/(2m)), `cost` the whole cost.
pub(crate) fn boxed_heights(
    field: &SlopeField,
    start: &[f64],
    (lo, hi): (&[f64], &[f64]),
    (outer, sweeps): (usize, usize),
    cost: impl Fn(&[f64]) -> f64,
    weight: impl Fn(f64) -> f64,
) -> Vec<f64> {
    const OMEGA: f64 = 1.8;
    let (w, h) = (field.w, field.h);
    let n = w * h;
    let (gx, gy) = edge_targets(field);
    let z: Vec<f64> = (0..n).map(|i| start[i].clamp(lo[i], hi[i])).collect();
    let right = |i: usize| if i % w + 1 == w { i + 1 - w } else { i + 1 };
    let left = |i: usize| {
        if i.is_multiple_of(w) {
            i + w - 1
        } else {
            i - 1
        }
    };
    let up = |i: usize| if i + w >= n { i + w - n } else { i + w };
    let down = |i: usize| if i < w { i + n - w } else { i - w };
    let (mut wx, mut wy) = (vec![0.0; n], vec![0.0; n]);
    descend(z, outer, cost, |z| {
        reweight_edges(field, z, &gx, &gy, &mut wx, &mut wy, &weight);
        let mut z = z.to_vec();
        for _ in 0..sweeps {
            let mut moved = 0.0f64;
            for i in 0..n {
                let (r, l, u, d) = (right(i), left(i), up(i), down(i));
                // Edges i→r, l→i, i→u, d→i: each wants z_head − z_tail = g.
                let num = wx[i] * (z[r] - gx[i])
                    + wx[l] * (z[l] + gx[l])
                    + wy[i] * (z[u] - gy[i])
                    + wy[d] * (z[d] + gy[d]);
                let den = wx[i] + wx[l] + wy[i] + wy[d];
                let target = num / den;
                let new = (z[i] + OMEGA * (target - z[i])).clamp(lo[i], hi[i]);
                moved = moved.max((new - z[i]).abs());
                z[i] = new;
            }
            if moved < 1e-10 {
                break;
            }
        }
        z
    })
}

#[cfg(test)]
mod tests {
    use super::super::{integrate, surface_metrics, IntegrateMethod};
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn fit_depth_is_exact_and_refuses_what_cannot_fit() {
        let mut rng = Pcg64::seed_from_u64(12);
        let (w, h) = (9, 7);
        let field = SlopeField {
            w,
            h,
            p: (0..w * h).map(|_| rng.gen_range(-0.3..0.3)).collect(),
            q: (0..w * h).map(|_| rng.gen_range(-0.3..0.3)).collect(),
        };
        let free = integrate(&field, 1.3, IntegrateMethod::L1);
        let natural = free.top_mm() - free.bottom_mm();
        for limit in [0.9 * natural, 0.5 * natural] {
            let mut f = free.clone();
            let needed = (0..w * h)
                .map(|i| (f.p[i].abs() + f.q[i].abs()) * 1.3)
                .fold(0.0, f64::max);
            if needed > limit {
                assert_eq!(
                    fit_depth(&mut f, limit),
                    Err(DepthError {
                        needed_mm: needed,
                        max_depth_mm: limit
                    })
                );
                continue;
            }
            assert_eq!(fit_depth(&mut f, limit), Ok(true));
            let depth = f.top_mm() - f.bottom_mm();
            assert!(depth <= limit && depth > 0.99 * limit, "{depth} vs {limit}");
            assert_eq!((f.p.clone(), f.q.clone()), (free.p.clone(), free.q.clone()));
            // Every corner of every facet, sampled on the surface itself, is in range.
            let (lo, hi) = (f.bottom_mm(), f.top_mm());
            for y in 0..=(h * 8) {
                for x in 0..=(w * 8) {
                    let z = f.height_at(x as f64 * 1.3 / 8.0, y as f64 * 1.3 / 8.0);
                    assert!(z >= lo - 1e-12 && z <= hi + 1e-12);
                }
            }
        }
        let mut f = free.clone();
        assert_eq!(fit_depth(&mut f, natural * 1.01), Ok(false));
        assert_eq!(f, free);
        let mut f = free.clone();
        assert!(fit_depth(&mut f, 1e-3).is_err());
    }

    /// An off-centre, asymmetric relief on a non-square grid: the slopes of a periodic
    /// surface with a lopsided bump away from the tile's centre and a tilted ridge, plus
    /// noise (so it is not integrable), shifted to zero mean slope (a tile closes only then).
    fn skewed_field(w: usize, h: usize, seed: u64) -> SlopeField {
        let mut rng = Pcg64::seed_from_u64(seed);
        let tau = std::f64::consts::TAU;
        let (fw, fh) = (w as f64, h as f64);
        let z = |x: f64, y: f64| {
            let (u, v) = (tau * x / fw, tau * y / fh);
            0.35 * fw * (u + 0.7).sin().powi(3).max(-0.2) * (0.6 + 0.4 * (v - 1.1).cos())
                + 0.15 * fh * (u + 2.0 * v + 0.3).sin()
        };
        let dz = |x: f64, y: f64| {
            let e = 1e-5;
            (
                (z(x + e, y) - z(x - e, y)) / (2.0 * e),
                (z(x, y + e) - z(x, y - e)) / (2.0 * e),
            )
        };
        let (mut p, mut q) = (Vec::with_capacity(w * h), Vec::with_capacity(w * h));
        for y in 0..h {
            for x in 0..w {
                let (gp, gq) = dz(x as f64 + 0.5, y as f64 + 0.5);
                p.push(0.5 * gp / fw.max(fh) * 4.0 + rng.gen_range(-0.08..0.08));
                q.push(0.5 * gq / fw.max(fh) * 4.0 + rng.gen_range(-0.08..0.08));
            }
        }
        let (mp, mq) = (
            p.iter().sum::<f64>() / p.len() as f64,
            q.iter().sum::<f64>() / q.len() as f64,
        );
        p.iter_mut().for_each(|v| *v -= mp);
        q.iter_mut().for_each(|v| *v -= mq);
        SlopeField { w, h, p, q }
    }

    /// The lowest and highest corner over every facet, mm (corners, not centres).
    fn corner_range(f: &FacetField) -> (f64, f64) {
        let half = f.facet_size_mm / 2.0;
        let mut range = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..f.z_mm.len() {
            for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                let z = f.z_mm[i] + (sx * f.p[i] + sy * f.q[i]) * half;
                range = (range.0.min(z), range.1.max(z));
            }
        }
        range
    }

    /// The constrained heights keep every corner inside the depth and never have more
    /// wall than the clamp of the free heights, which they beat on these fields.
    #[test]
    fn constrained_heights_fit_and_beat_the_clamp() {
        let mut strictly_better = 0;
        let mut cases = 0;
        for (w, h, seed) in [(11, 6, 1), (7, 13, 2), (16, 9, 3), (5, 5, 4)] {
            let field = skewed_field(w, h, seed);
            let s = 0.8;
            let free = integrate(&field, s, IntegrateMethod::L1);
            let natural = free.top_mm() - free.bottom_mm();
            let needed = (0..w * h)
                .map(|i| (field.p[i].abs() + field.q[i].abs()) * s)
                .fold(0.0, f64::max);
            // Between what the steepest facet needs and the free depth.
            for frac in [0.9, 0.6, 0.3] {
                let limit = needed + frac * (natural - needed);
                cases += 1;
                let mut fitted = free.clone();
                assert_eq!(fit_depth(&mut fitted, limit), Ok(true));
                let (lo, hi) = corner_range(&fitted);
                assert!(hi - lo <= limit, "{w}×{h} {frac}: {} > {limit}", hi - lo);
                assert!(hi - lo > 0.99 * limit, "{w}×{h} {frac}: {}", hi - lo);
                let reach: Vec<f64> = (0..w * h)
                    .map(|i| (field.p[i].abs() + field.q[i].abs()) * s / 2.0)
                    .collect();
                let mut clamped = free.clone();
                clamped.z_mm = clamp_into_band(&free.z_mm, &reach, limit * (1.0 - 1e-9));
                let (a_fit, a_clamp) =
                    (surface_metrics(&fitted).a_v, surface_metrics(&clamped).a_v);
                assert!(
                    a_fit <= a_clamp + 1e-12,
                    "{w}×{h} {frac}: {a_fit} > {a_clamp}"
                );
                if a_fit < 0.999 * a_clamp {
                    strictly_better += 1;
                }
            }
        }
        assert!(strictly_better * 2 >= cases, "{strictly_better} of {cases}");
    }

    /// On a 3×2 tile the constrained L1 optimum is found by exhaustive search: a grid over
    /// the six boxed heights, refined around its best point. The solver is at least as good.
    #[test]
    fn constrained_heights_match_brute_force_on_a_tiny_tile() {
        let (w, h) = (3, 2);
        let n = w * h;
        let mut strictly_better = 0;
        for seed in 0..3 {
            let field = skewed_field(w, h, 40 + seed);
            let free = integrate(&field, 1.0, IntegrateMethod::L1);
            let natural = free.top_mm() - free.bottom_mm();
            let reach: Vec<f64> = (0..n)
                .map(|i| (field.p[i].abs() + field.q[i].abs()) / 2.0)
                .collect();
            let needed = 2.0 * reach.iter().cloned().fold(0.0, f64::max);
            let depth = needed + 0.4 * (natural - needed);
            let lo = reach.clone();
            let hi: Vec<f64> = reach.iter().map(|r| depth - r).collect();
            let start = clamp_into_band(&free.z_mm, &reach, depth);
            let ours = boxed_l1_heights(&field, &start, &lo, &hi, 200, 2000);
            for i in 0..n {
                assert!(ours[i] >= lo[i] && ours[i] <= hi[i]);
            }
            let ours_cost = edge_l1_cost(&field, &ours);
            // Exhaustive: 11⁶ points on the box, then rounds of 7⁶ around the best, each
            // over ±2 of the previous round's steps.
            let mut centre: Vec<f64> = (0..n).map(|i| 0.5 * (lo[i] + hi[i])).collect();
            let mut half: Vec<f64> = (0..n).map(|i| 0.5 * (hi[i] - lo[i])).collect();
            let mut best = f64::INFINITY;
            for m in [11usize, 7, 7, 7, 7, 7] {
                let mut best_z = centre.clone();
                let mut digits = vec![0usize; n];
                let mut z = vec![0.0; n];
                'grid: loop {
                    for i in 0..n {
                        let t = digits[i] as f64 / (m - 1) as f64;
                        z[i] = (centre[i] - half[i] + 2.0 * half[i] * t).clamp(lo[i], hi[i]);
                    }
                    let cost = edge_l1_cost(&field, &z);
                    if cost < best {
                        best = cost;
                        best_z.clone_from(&z);
                    }
                    for d in digits.iter_mut() {
                        *d += 1;
                        if *d < m {
                            continue 'grid;
                        }
                        *d = 0;
                    }
                    break;
                }
                centre = best_z;
                let step = 2.0 / (m - 1) as f64;
                half.iter_mut().for_each(|v| *v *= 2.0 * step);
            }
            assert!(
                ours_cost <= best + 1e-6,
                "seed {seed}: ours {ours_cost} vs exhaustive {best}"
            );
            let clamp_cost = edge_l1_cost(&field, &start);
            assert!(ours_cost <= clamp_cost + 1e-12);
            if ours_cost < clamp_cost - 1e-6 {
                strictly_better += 1;
            }
        }
        assert!(
            strictly_better > 0,
            "the clamp was optimal on every tiny tile"
        );
    }
}

#[cfg(test)]
mod harness {
    use super::super::{integrate, surface_metrics, IntegrateMethod};
    use super::*;

    /// `GLINT_DEPTH_REPORT=…/report.json GLINT_DEPTH=2.0 cargo test --release --lib
    /// depth_harness -- --ignored --nocapture`: the clamp against the constrained solve on
    /// a built design's arrangement.
    #[test]
    #[ignore]
    fn depth_harness() {
        let path = std::env::var("GLINT_DEPTH_REPORT").unwrap();
        let depth: f64 = std::env::var("GLINT_DEPTH").map_or(2.0, |v| v.parse().unwrap());
        let r: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        let grid = |k: &str| -> Vec<f64> {
            r["arrangement"][k]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(|row| row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
                .collect()
        };
        let (p, q) = (grid("p"), grid("q"));
        let w = r["facets"][0].as_u64().unwrap() as usize;
        let h = r["facets"][1].as_u64().unwrap() as usize;
        let s = r["facet_size_mm"].as_f64().unwrap();
        let field = SlopeField { w, h, p, q };
        let free = integrate(&field, s, IntegrateMethod::L1);
        let m = surface_metrics(&free);
        println!("free L1: A_v {:.4} depth {:.4}", m.a_v, m.depth_mm);
        let half = s / 2.0;
        let reach: Vec<f64> = (0..w * h)
            .map(|i| (field.p[i].abs() + field.q[i].abs()) * half)
            .collect();
        let d = depth * (1.0 - 1e-9);
        let clamped = clamp_into_band(&free.z_mm, &reach, d);
        let mut c = free.clone();
        c.z_mm = clamped.clone();
        let mc = surface_metrics(&c);
        println!("clamp:   A_v {:.4} depth {:.4}", mc.a_v, mc.depth_mm);
        let lo: Vec<f64> = reach.iter().map(|r| r / s).collect();
        let hi: Vec<f64> = reach.iter().map(|r| (d - r) / s).collect();
        let start: Vec<f64> = clamped.iter().map(|z| z / s).collect();
        for (outer, sweeps) in [(10, 100), (60, 400), (200, 2000)] {
            let t = std::time::Instant::now();
            let z = boxed_l1_heights(&field, &start, &lo, &hi, outer, sweeps);
            let mut b = free.clone();
            b.z_mm = z.iter().map(|v| v * s).collect();
            let mb = surface_metrics(&b);
            println!(
                "boxed {outer}/{sweeps}: A_v {:.4} depth {:.4} ({:.3} s)",
                mb.a_v,
                mb.depth_mm,
                t.elapsed().as_secs_f64()
            );
        }
    }
}
