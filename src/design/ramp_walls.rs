//! Heights for the walls the as-milled surface renders (issue 12, tool-aware design).
//!
//! Integration (`integrate`, L1) minimises the wall area A_v = Σ_edges ∫|Δz|: every micron
//! of height jump costs the same. The as-milled surface does not see a jump that way. It
//! is a raster at spacing d (the machine step, or `[design.simulation] milled_step`), on
//! which a jump Δz between facets becomes a ramp one sample wide, tilted by atan(|Δz|/d):
//! light off a small jump lands near the facets' own, light off a tall one far away
//! whatever its height. Its cost therefore grows like |Δz| for small jumps and saturates
//! for tall ones, φ(Δz) = d·atan(|Δz|/d), and it pays to gather the jumps the slopes force
//! (their circulation around each corner is fixed) into fewer, taller walls.
//!
//! [`ramp_heights`] minimises Σ_edges ∫ φ(Δz) over the centre heights, slopes unchanged
//! (the designed reflectance is the same facets), by majorise–minimise from the L1
//! heights: φ(√u) is concave in u, so φ(|x|) ≤ φ(m) + φ'(m)/(2m)·(x² − m²), and every
//! weighted least-squares step with weight φ'(m)/(2m) at the current jump m does not
//! increase the cost (as `integrate`'s L1 steps, which are the limit d → ∞).
//!
//! Measured on `projects/spiral.toml` (as-milled exact W1, tool-aware, same arrangement):
//! 1.671° with L1 heights, 1.323° with these; at a raster of half the machine step
//! 2.442° and 2.132°. The wall area A_v grows (0.042 → 0.049): the price of fewer walls.

use super::integrate::{edge_targets, reweight_edges, weighted_cg, EdgeCost, WallArea};
use crate::types::{FacetField, SlopeField};

/// φ(x) = d·atan(|x|/d): the as-milled cost of a jump x rendered as a ramp d wide.
fn ramp_cost(x: f64, d: f64) -> f64 {
    d * (x.abs() / d).atan()
}

/// Quadrature points along an edge for ∫ φ(a + b t) dt, t ∈ [−½, ½] (midpoint rule).
const EDGE_POINTS: usize = 16;

/// ∫_{−½}^{½} φ(a + b t) dt by the midpoint rule.
fn edge_cost(a: f64, b: f64, d: f64) -> f64 {
    (0..EDGE_POINTS)
        .map(|k| ramp_cost(a + b * ((k as f64 + 0.5) / EDGE_POINTS as f64 - 0.5), d))
        .sum::<f64>()
        / EDGE_POINTS as f64
}

/// The cyclic grid's right and upper neighbours of facet i (n = w·h facets).
fn neighbours(i: usize, w: usize, n: usize) -> (usize, usize) {
    let r = if (i + 1).is_multiple_of(w) {
        i + 1 - w
    } else {
        i + 1
    };
    let u = if i + w >= n { i + w - n } else { i + w };
    (r, u)
}

/// Σ_edges ∫ φ(Δz) per facet, facet units (heights z, ramp width d in facet widths).
fn ramp_area(z: &[f64], p: &[f64], q: &[f64], w: usize, d: f64) -> f64 {
    let n = z.len();
    let mut s = 0.0;
    for i in 0..n {
        let (r, u) = neighbours(i, w, n);
        s += edge_cost(z[r] - z[i] - 0.5 * (p[i] + p[r]), q[r] - q[i], d);
        s += edge_cost(z[u] - z[i] - 0.5 * (q[i] + q[u]), p[u] - p[i], d);
    }
    s / n as f64
}

/// The as-milled wall cost of `facets` (per facet, facet units) for ramps `ramp_mm` wide.
pub fn ramp_wall_cost(facets: &FacetField, ramp_mm: f64) -> f64 {
    let s = facets.facet_size_mm;
    let z: Vec<f64> = facets.z_mm.iter().map(|v| v / s).collect();
    ramp_area(&z, &facets.p, &facets.q, facets.w, ramp_mm / s)
}

/// The as-milled wall cost for ramps `d` wide (facet units) plus `area_weight` times the
/// wall area, as the depth fit descends on it (`integrate::fit_depth_by`).
pub struct RampCost {
    pub d: f64,
    pub area_weight: f64,
}

/// The share of wall area in [`RampCost`] under a binding depth. The band forces walls the
/// free design did not have, and the ramp cost alone, which saturates, lets them grow
/// tall. The spiral with `max_depth = 2.0` (w_wall 1), tile seeds 2009, 10 and 3,
/// iteration 0 of the compensation loop, as-milled W1 and A_v:
///
/// | fit | 2009 | 10 | 3 | mean W1 |
/// |---|---|---|---|---|
/// | least A_v only | 1.771°, 0.0546 | 1.551°, 0.0380 | 1.719°, 0.0519 | 1.680° |
/// | then ramp, share 0 | 1.486°, 0.0633 | 1.348°, 0.0445 | 1.410°, 0.0592 | 1.415° |
/// | then ramp, share 0.3 | 1.483°, 0.0576 | 1.318°, 0.0403 | 1.467°, 0.0545 | 1.423° |
/// | then ramp, share 1 | 1.541°, 0.0555 | 1.352°, 0.0388 | 1.535°, 0.0527 | 1.476° |
pub const DEPTH_AREA_WEIGHT: f64 = 0.3;

impl RampCost {
    /// The cost the depth fit descends on for ramps `d` wide (facet units).
    pub fn for_depth(d: f64) -> RampCost {
        RampCost {
            d,
            area_weight: DEPTH_AREA_WEIGHT,
        }
    }
}

impl EdgeCost for RampCost {
    fn cost(&self, field: &SlopeField, z: &[f64]) -> f64 {
        ramp_area(z, &field.p, &field.q, field.w, self.d) * field.p.len() as f64
            + self.area_weight * WallArea.cost(field, z)
    }
    fn weight(&self, m: f64) -> f64 {
        (1.0 / (1.0 + (m / self.d).powi(2)) + self.area_weight) / (2.0 * m)
    }
}

/// Reweighting rounds at most (the descent stops at the first that does not lower the
/// cost; the spiral's 30×30 tile takes about ten).
const ROUNDS: usize = 30;

/// `facets` (heights from `integrate`'s L1 solve) with centre heights that minimise the
/// as-milled wall cost for ramps `ramp_mm` wide (module doc); slopes unchanged, lowest
/// centre at 0. Never raises that cost; a degenerate field or width comes back as given.
pub fn ramp_heights(facets: &FacetField, ramp_mm: f64) -> FacetField {
    let (w, h) = (facets.w, facets.h);
    let n = w * h;
    let s = facets.facet_size_mm;
    let ok = n > 0
        && s > 0.0
        && facets.p.len() == n
        && facets.q.len() == n
        && facets.z_mm.len() == n
        && ramp_mm.is_finite()
        && ramp_mm > 0.0;
    if !ok {
        return facets.clone();
    }
    let d = ramp_mm / s;
    let (p, q) = (&facets.p, &facets.q);
    let field = SlopeField {
        w,
        h,
        p: p.clone(),
        q: q.clone(),
    };
    let (gx, gy) = edge_targets(&field);
    let mut z: Vec<f64> = facets.z_mm.iter().map(|v| v / s).collect();
    let mut best = ramp_area(&z, p, q, w, d);
    let mut best_z = z.clone();
    let (mut wx, mut wy) = (vec![0.0; n], vec![0.0; n]);
    for _ in 0..ROUNDS {
        // φ'(m)/(2m) with φ'(m) = 1/(1 + (m/d)²), m the jump size as the L1 solve takes it.
        reweight_edges(&field, &z, &gx, &gy, &mut wx, &mut wy, |m| {
            1.0 / (2.0 * m * (1.0 + (m / d).powi(2)))
        });
        z = weighted_cg(&z, &wx, &wy, &gx, &gy, w, h, 200);
        let c = ramp_area(&z, p, q, w, d);
        if c < best && c.is_finite() {
            best = c;
            best_z.clone_from(&z);
        } else {
            break;
        }
    }
    let zmin = best_z.iter().cloned().fold(f64::INFINITY, f64::min);
    FacetField {
        z_mm: best_z.iter().map(|v| (v - zmin) * s).collect(),
        ..facets.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::integrate::{integrate, surface_metrics, IntegrateMethod};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// A zero-mean random slope field, wider than tall, with a bias in p so it is not
    /// symmetric under any flip.
    fn field(w: usize, h: usize, seed: u64) -> SlopeField {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut p: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-0.2..0.4)).collect();
        let mut q: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-0.3..0.3)).collect();
        let (mp, mq) = (
            p.iter().sum::<f64>() / (w * h) as f64,
            q.iter().sum::<f64>() / (w * h) as f64,
        );
        p.iter_mut().for_each(|v| *v -= mp);
        q.iter_mut().for_each(|v| *v -= mq);
        SlopeField { w, h, p, q }
    }

    /// The wall cost, written from the planes themselves: each facet's plane evaluated
    /// along its shared edges (wrapping), the jump's φ integrated by a fine midpoint rule.
    fn brute_cost(f: &FacetField, d_mm: f64) -> f64 {
        let s = f.facet_size_mm;
        let m = 2000;
        let mut sum = 0.0;
        for y in 0..f.h {
            for x in 0..f.w {
                let i = y * f.w + x;
                let r = y * f.w + (x + 1) % f.w;
                let u = ((y + 1) % f.h) * f.w + x;
                for k in 0..m {
                    let t = (k as f64 + 0.5) / m as f64;
                    let (xe, ye) = ((x + 1) as f64 * s, (y as f64 + t) * s);
                    let xr = if x + 1 == f.w { 0.0 } else { xe };
                    let dz = f.plane_height(r, xr, ye) - f.plane_height(i, xe, ye);
                    sum += d_mm * (dz.abs() / d_mm).atan() / m as f64;
                    let (xu, yu_e) = ((x as f64 + t) * s, (y + 1) as f64 * s);
                    let yu = if y + 1 == f.h { 0.0 } else { yu_e };
                    let dz = f.plane_height(u, xu, yu) - f.plane_height(i, xu, yu_e);
                    sum += d_mm * (dz.abs() / d_mm).atan() / m as f64;
                }
            }
        }
        // mm of cost per edge length s, per facet → facet units.
        sum / s / (f.w * f.h) as f64
    }

    #[test]
    fn wall_cost_matches_the_planes() {
        let f = integrate(&field(7, 5, 3), 0.8, IntegrateMethod::L1);
        for d in [0.004, 0.02, 0.3] {
            let (fast, brute) = (ramp_wall_cost(&f, d), brute_cost(&f, d));
            // The 16-point rule's error is at the kink where a jump changes sign.
            assert!(
                (fast - brute).abs() < 1e-3 * brute,
                "d {d}: {fast} vs {brute}"
            );
        }
    }

    #[test]
    fn lowers_the_wall_cost_and_keeps_the_slopes() {
        for seed in 0..4 {
            let (w, h) = (11, 6);
            let l1 = integrate(&field(w, h, 40 + seed), 1.016, IntegrateMethod::L1);
            let d = 0.0254;
            let ramp = ramp_heights(&l1, d);
            assert_eq!((&ramp.p, &ramp.q), (&l1.p, &l1.q));
            let (before, after) = (ramp_wall_cost(&l1, d), ramp_wall_cost(&ramp, d));
            // Random slopes force many jumps of a few ramp widths: gathering them pays.
            assert!(after < 0.97 * before, "seed {seed}: {after} vs {before}");
            // The price: more wall area than the L1 optimum, never less.
            assert!(surface_metrics(&ramp).a_v >= surface_metrics(&l1).a_v - 1e-12);
            let zmin = ramp.z_mm.iter().cloned().fold(f64::INFINITY, f64::min);
            assert_eq!(zmin, 0.0);
        }
    }

    /// For ramps much wider than every jump φ is |Δz| to first order: the heights stay at
    /// the L1 optimum (the descent may take it a hair further) and its wall area.
    #[test]
    fn wide_ramps_keep_the_l1_heights() {
        let l1 = integrate(&field(8, 9, 7), 1.0, IntegrateMethod::L1);
        let ramp = ramp_heights(&l1, 1e4);
        let (a0, a1) = (surface_metrics(&l1).a_v, surface_metrics(&ramp).a_v);
        assert!(
            a1 <= a0 * (1.0 + 1e-9) && a1 > a0 * (1.0 - 1e-5),
            "{a1} vs {a0}"
        );
    }

    #[test]
    fn integrable_fields_keep_no_walls() {
        // A C0 zig-zag (every jump 0): nothing to gather.
        let f = SlopeField {
            w: 4,
            h: 3,
            p: [0.2, -0.2, 0.2, -0.2].repeat(3),
            q: vec![0.0; 12],
        };
        let l1 = integrate(&f, 2.0, IntegrateMethod::L1);
        let ramp = ramp_heights(&l1, 0.05);
        assert!(surface_metrics(&ramp).a_v < 1e-9);
    }

    /// Under a binding depth the ramp fit stays inside the band (every corner), keeps the
    /// slopes, and lowers the as-milled wall cost (measured on the planes) below the
    /// least-A_v fit it starts from, on an asymmetric tile deeper than it is allowed.
    #[test]
    fn depth_fit_for_ramps_stays_in_the_band_and_lowers_their_cost() {
        use crate::design::integrate::{fit_depth, fit_depth_by};
        for seed in 0..3 {
            let (w, h, s, d) = (13, 7, 1.016, 0.0254);
            let l1 = integrate(&field(w, h, 70 + seed), s, IntegrateMethod::L1);
            let free = ramp_heights(&l1, d);
            let limit = 0.6 * (free.top_mm() - free.bottom_mm());
            let mut by_area = free.clone();
            assert_eq!(fit_depth(&mut by_area, limit), Ok(true));
            let mut by_ramp = free.clone();
            let cost = RampCost::for_depth(d / s);
            assert_eq!(fit_depth_by(&mut by_ramp, limit, Some(&cost)), Ok(true));
            assert_eq!((&by_ramp.p, &by_ramp.q), (&free.p, &free.q));
            let half = s / 2.0;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for i in 0..w * h {
                for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                    let z = by_ramp.z_mm[i] + (sx * by_ramp.p[i] + sy * by_ramp.q[i]) * half;
                    (lo, hi) = (lo.min(z), hi.max(z));
                }
            }
            assert!(hi - lo <= limit, "seed {seed}: {} > {limit}", hi - lo);
            let (area_fit, ramp_fit) = (brute_cost(&by_area, d), brute_cost(&by_ramp, d));
            assert!(
                ramp_fit < 0.97 * area_fit,
                "seed {seed}: {ramp_fit} vs {area_fit}"
            );
        }
    }

    #[test]
    fn degenerate_input_comes_back_as_given() {
        let l1 = integrate(&field(5, 4, 1), 1.0, IntegrateMethod::L1);
        for d in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(ramp_heights(&l1, d), l1);
        }
        let empty = FacetField {
            w: 0,
            h: 0,
            facet_size_mm: 1.0,
            p: vec![],
            q: vec![],
            z_mm: vec![],
        };
        assert_eq!(ramp_heights(&empty, 0.1), empty);
    }
}
