//! Compensation for what the tool leaves (issue 12, item 2): correct the microfacet
//! distribution that is sampled so that the *as-milled* surface reflects the target.
//!
//! The deconvolution (paper §3.2) pre-compensates the one blur the design knows in closed
//! form, the base lobe, by Lucy–Richardson: D ← D · Kᵀ(T / K D). The tool's effect (the
//! flat strips its tip leaves in valleys, the slopes it flattens across a pass) has no
//! such operator, but the pipeline can *measure* it: `simulate-milled` traces the
//! as-milled surface. So the same multiplicative step is taken with the measured forward
//! result in place of K D:
//!
//! ```text
//! q_{k+1}(s) = q_k(s) · clamp( (T̃(s) / M̃_k(s))^β , 1/c, c ),   then zero mean, mass of q_k
//! ```
//!
//! with T̃ and M̃_k the reference and the as-milled exit distribution, both normalised and
//! smoothed by a small Gaussian (the tracer's Monte-Carlo noise would otherwise be
//! amplified), β < 1 the damping (the measured operator is not linear, so a full step
//! overshoots) and c the clamp. The step is the Lucy–Richardson step with K taken as the
//! identity at the cell (a facet's as-milled light lands mostly near its own slope): it
//! moves mass away from where the as-milled surface reflects too much and towards where it
//! reflects too little, within the support the design already has (a cell without mass
//! stays empty, so the update cannot grow light where none was asked for).
//!
//! A tile closes only with zero mean slope (§3.3), so the result is tilted back to mean
//! zero by the smallest exponential tilt q·e^(a·p + b·q) (Newton on the log-partition
//! function), which keeps every mass positive and the support as it was.
//!
//! Pure and deterministic: fixed reduction orders, no randomness.

use crate::types::SlopeGrid;

/// Settings of one compensation step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompensationParams {
    /// Damping exponent β ∈ (0, 1]: the fraction of the log-ratio applied per step.
    pub damping: f64,
    /// Clamp c ≥ 1 of the per-cell factor: a step changes a cell's mass by at most c×.
    pub max_ratio: f64,
    /// σ of the Gaussian both distributions are smoothed with, in cells of their grids.
    pub smooth_cells: f64,
    /// Densities below this fraction of the reference's peak count as this floor, so two
    /// empty regions give a ratio of 1, not 0/0.
    pub floor: f64,
}

impl Default for CompensationParams {
    fn default() -> Self {
        CompensationParams {
            damping: 0.7,
            max_ratio: 3.0,
            smooth_cells: 1.5,
            floor: 1e-3,
        }
    }
}

/// `grid` normalised to mass 1 and smoothed by a separable Gaussian of σ `sigma` cells
/// (truncated at 3σ, renormalised at the grid's edge), as a density per unit slope area.
pub fn smoothed_density(grid: &SlopeGrid, sigma: f64) -> Vec<f64> {
    let n = grid.n;
    let total = grid.total();
    let area = grid.cell() * grid.cell();
    let scale = if total > 0.0 {
        1.0 / (total * area)
    } else {
        0.0
    };
    let mut d: Vec<f64> = grid.mass.iter().map(|m| m * scale).collect();
    if sigma <= 0.0 || n == 0 {
        return d;
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let weights: Vec<f64> = (-radius..=radius)
        .map(|k| (-0.5 * (k as f64 / sigma).powi(2)).exp())
        .collect();
    // Rows (along i), then columns (along j); each output is a weighted mean over the taps
    // that fall inside the grid, in tap order.
    let pass = |src: &[f64], along_i: bool| -> Vec<f64> {
        let mut out = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                let (mut s, mut wsum) = (0.0, 0.0);
                for (t, wt) in weights.iter().enumerate() {
                    let k = t as isize - radius;
                    let (ii, jj) = if along_i {
                        (i as isize + k, j as isize)
                    } else {
                        (i as isize, j as isize + k)
                    };
                    if ii < 0 || jj < 0 || ii >= n as isize || jj >= n as isize {
                        continue;
                    }
                    s += wt * src[jj as usize * n + ii as usize];
                    wsum += wt;
                }
                out[j * n + i] = s / wsum;
            }
        }
        out
    };
    d = pass(&d, true);
    pass(&d, false)
}

/// The density `d` (on `grid`'s cells) at slope (p, q); 0 outside the grid.
fn density_at(grid: &SlopeGrid, d: &[f64], p: f64, q: f64) -> f64 {
    grid.cell_of(p, q).map_or(0.0, |(i, j)| d[j * grid.n + i])
}

/// The per-cell factor of one step on `sampled`'s cells (1 where it has no mass): the
/// clamped, damped ratio of the smoothed reference to the smoothed as-milled density.
pub fn correction_factors(
    sampled: &SlopeGrid,
    reference: &SlopeGrid,
    as_milled: &SlopeGrid,
    params: &CompensationParams,
) -> Vec<f64> {
    let r = smoothed_density(reference, params.smooth_cells);
    let m = smoothed_density(as_milled, params.smooth_cells);
    let peak = r.iter().copied().fold(0.0, f64::max);
    let floor = (params.floor * peak).max(f64::MIN_POSITIVE);
    let c = params.max_ratio.max(1.0);
    (0..sampled.n * sampled.n)
        .map(|k| {
            if sampled.mass[k] <= 0.0 {
                return 1.0;
            }
            let (p, q) = sampled.center(k % sampled.n, k / sampled.n);
            let want = density_at(reference, &r, p, q).max(floor);
            let got = density_at(as_milled, &m, p, q).max(floor);
            (want / got).powf(params.damping).clamp(1.0 / c, c)
        })
        .collect()
}

/// One compensation step: the distribution to sample next, from the one that was sampled
/// (`sampled`), the reference the as-milled surface should reflect (`reference`) and what
/// it reflected (`as_milled`, the exit grid of `simulate-milled`, in the same slope
/// coordinates as the reference). See the module's doc for the update.
pub fn compensate(
    sampled: &SlopeGrid,
    reference: &SlopeGrid,
    as_milled: &SlopeGrid,
    params: &CompensationParams,
) -> SlopeGrid {
    let factors = correction_factors(sampled, reference, as_milled, params);
    let mut out = SlopeGrid {
        n: sampled.n,
        extent: sampled.extent,
        mass: sampled
            .mass
            .iter()
            .zip(&factors)
            .map(|(m, f)| m * f)
            .collect(),
    };
    zero_mean_tilt(&mut out);
    let (before, after) = (sampled.total(), out.total());
    if after > 0.0 {
        for v in &mut out.mass {
            *v *= before / after;
        }
    }
    out
}

/// Tilt `grid` by q·e^(a·p + b·q) with the (a, b) that makes its mean slope zero: the
/// minimiser of the convex log Σ m·e^(a·p + b·q), found by Newton's method (its gradient
/// is the tilted mean, its Hessian the tilted covariance). Leaves the grid as it is when
/// the zero mean lies outside the support's hull (no tilt can reach it).
pub fn zero_mean_tilt(grid: &mut SlopeGrid) {
    let cells: Vec<(usize, f64, f64)> = (0..grid.n * grid.n)
        .filter(|&k| grid.mass[k] > 0.0)
        .map(|k| {
            let (p, q) = grid.center(k % grid.n, k / grid.n);
            (k, p, q)
        })
        .collect();
    let (mut a, mut b) = (0.0f64, 0.0f64);
    for _ in 0..50 {
        // Tilted moments, with the exponent shifted by its maximum for range.
        let top = cells
            .iter()
            .map(|&(_, p, q)| a * p + b * q)
            .fold(f64::NEG_INFINITY, f64::max);
        let (mut s, mut sp, mut sq, mut spp, mut spq, mut sqq) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for &(k, p, q) in &cells {
            let w = grid.mass[k] * (a * p + b * q - top).exp();
            s += w;
            sp += w * p;
            sq += w * q;
            spp += w * p * p;
            spq += w * p * q;
            sqq += w * q * q;
        }
        if s <= 0.0 {
            return;
        }
        let (mp, mq) = (sp / s, sq / s);
        if mp.hypot(mq) < 1e-13 {
            break;
        }
        let (cpp, cpq, cqq) = (spp / s - mp * mp, spq / s - mp * mq, sqq / s - mq * mq);
        let det = cpp * cqq - cpq * cpq;
        if det.is_nan() || det <= 1e-18 {
            return;
        }
        a -= (cqq * mp - cpq * mq) / det;
        b -= (cpp * mq - cpq * mp) / det;
        if !(a.is_finite() && b.is_finite()) {
            return;
        }
    }
    let top = cells
        .iter()
        .map(|&(_, p, q)| a * p + b * q)
        .fold(f64::NEG_INFINITY, f64::max);
    for &(k, p, q) in &cells {
        grid.mass[k] *= (a * p + b * q - top).exp();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An asymmetric target: two off-centre anisotropic Gaussians of unequal mass, tilted
    /// to zero mean as every distribution the pipeline samples is.
    fn target(n: usize, extent: f64) -> SlopeGrid {
        let mut g = raw_target(n, extent);
        zero_mean_tilt(&mut g);
        g.normalize();
        g
    }

    fn raw_target(n: usize, extent: f64) -> SlopeGrid {
        let mut g = SlopeGrid::zeros(n, extent);
        for j in 0..n {
            for i in 0..n {
                let (p, q) = g.center(i, j);
                let a = (-((p - 0.3) / 0.08).powi(2) - ((q + 0.1) / 0.15).powi(2)).exp();
                let b = 0.6 * (-((p + 0.25) / 0.12).powi(2) - ((q - 0.35) / 0.06).powi(2)).exp();
                g.mass[j * n + i] = a + b;
            }
        }
        g.normalize();
        g
    }

    /// A stand-in for the tool, applied by brute force: every facet's light spread over a
    /// Gaussian of σ `blur` slope units (the flattened slopes) plus a fraction `excess` sent
    /// to the centre (the flat strips).
    fn mill(q: &SlopeGrid, blur: f64, excess: f64) -> SlopeGrid {
        let n = q.n;
        let mut out = SlopeGrid::zeros(n, q.extent);
        for src in 0..n * n {
            let m = q.mass[src];
            if m == 0.0 {
                continue;
            }
            let (sp, sq) = q.center(src % n, src / n);
            let mut row = vec![0.0; n * n];
            for (dst, r) in row.iter_mut().enumerate() {
                let (dp, dq) = q.center(dst % n, dst / n);
                *r = (-((dp - sp).powi(2) + (dq - sq).powi(2)) / (2.0 * blur * blur)).exp();
            }
            let t: f64 = row.iter().sum();
            for (dst, r) in row.iter().enumerate() {
                out.mass[dst] += (1.0 - excess) * m * r / t;
            }
            let c = out.cell_of(0.0, 0.0).unwrap();
            out.mass[c.1 * n + c.0] += excess * m;
        }
        out
    }

    fn l1(a: &SlopeGrid, b: &SlopeGrid) -> f64 {
        let (ta, tb) = (a.total(), b.total());
        a.mass
            .iter()
            .zip(&b.mass)
            .map(|(x, y)| (x / ta - y / tb).abs())
            .sum()
    }

    #[test]
    fn steps_move_the_milled_result_towards_the_target() {
        let (n, extent) = (40, 1.0);
        let t = target(n, extent);
        let params = CompensationParams::default();
        let mut q = t.clone();
        let mut errors = vec![l1(&mill(&q, 0.07, 0.1), &t)];
        for _ in 0..4 {
            let milled = mill(&q, 0.07, 0.1);
            q = compensate(&q, &t, &milled, &params);
            errors.push(l1(&mill(&q, 0.07, 0.1), &t));
            // Mass kept, mean slope zero, nothing where the target had nothing.
            assert!((q.total() - t.total()).abs() < 1e-12);
            let (mp, mq) = q.mean_slope();
            assert!(mp.hypot(mq) < 1e-9, "mean {mp} {mq}");
            assert!(q
                .mass
                .iter()
                .zip(&t.mass)
                .all(|(a, b)| *b > 0.0 || *a == 0.0));
        }
        // Each step brings the milled result closer; the centre's excess (0.2 of the L1) is
        // out of reach of any reweighting, the blur is not.
        assert!(errors.windows(2).all(|e| e[1] < e[0]), "{errors:?}");
        assert!(errors[4] - 0.2 < 0.85 * (errors[0] - 0.2), "{errors:?}");
    }

    #[test]
    fn a_perfect_mill_changes_nothing_but_the_mean() {
        // A zero-mean target milled perfectly: the step is the identity.
        let t = target(32, 1.0);
        let q = compensate(&t, &t, &t, &CompensationParams::default());
        let worst = q
            .mass
            .iter()
            .zip(&t.mass)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-12, "{worst}");
    }

    #[test]
    fn the_step_is_clamped_and_deterministic() {
        let t = target(32, 1.0);
        // The as-milled light is all at the centre: the ratio is huge on the target's
        // support and tiny at the centre, so every factor hits the clamp.
        let mut milled = SlopeGrid::zeros(32, 1.0);
        milled.mass[16 * 32 + 16] = 1.0;
        let params = CompensationParams {
            max_ratio: 2.0,
            ..Default::default()
        };
        let a = compensate(&t, &t, &milled, &params);
        assert_eq!(a, compensate(&t, &t, &milled, &params));
        let f = correction_factors(&t, &t, &milled, &params);
        assert!(f.iter().all(|x| (0.5..=2.0).contains(x)), "{f:?}");
        // Both ends are reached: the centre (too bright) and the far support (too dark).
        assert!(f.contains(&0.5) && f.contains(&2.0));
        let (mp, mq) = a.mean_slope();
        assert!(mp.hypot(mq) < 1e-9);
    }

    #[test]
    fn the_tilt_zeroes_an_off_centre_mean() {
        let mut t = raw_target(32, 1.0);
        let (mp, mq) = t.mean_slope();
        assert!(mp.hypot(mq) > 0.01);
        zero_mean_tilt(&mut t);
        let (mp, mq) = t.mean_slope();
        assert!(mp.hypot(mq) < 1e-12, "{mp} {mq}");
    }

    #[test]
    fn smoothing_keeps_the_mass() {
        let t = target(32, 1.0);
        let d = smoothed_density(&t, 1.5);
        let area = t.cell() * t.cell();
        let mass: f64 = d.iter().sum::<f64>() * area;
        // Truncation at the edge loses a little of the mass spread beyond the grid.
        assert!((mass - 1.0).abs() < 1e-3, "{mass}");
    }
}
