//! N slope samples from a microfacet distribution (paper §3.3 "Sampling"; DESIGN.md
//! "sample").
//!
//! The paper stipples the MFD with Secord-style weighted Lloyd relaxation. Plain Lloyd puts
//! points with density ∝ ρ^½ in 2-D (DESIGN.md pitfall), so the default here is
//! capacity-constrained Voronoi tessellation (Balzer, Schlömer, Deussen 2009): the density is
//! discretised into M = N·m equal-weight points, every site owns exactly m of them (so each
//! site stands for exactly 1/N of the mass), pairs of neighbouring sites exchange points
//! whenever that lowers the summed squared distance, and sites move to their centroids.
//! Counts per region are then ∝ mass by construction while the sites stay evenly spread.

use crate::types::{Samples, SlopeGrid};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use std::num::NonZeroUsize;

/// Sampling algorithm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SampleMethod {
    /// Capacity-constrained Voronoi (Balzer et al. 2009): counts ∝ mass, low discrepancy.
    #[default]
    Ccvt,
    /// Baseline: cells drawn ∝ mass, uniform within the cell.
    Importance,
    /// Plain weighted Lloyd (the paper's CVT); density ∝ ρ^½. For comparison only.
    Lloyd,
}

/// Parameters of [`sample`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleParams {
    pub method: SampleMethod,
    /// Maximum relaxation iterations (CCVT stops early once fewer than 0.05 % of the points
    /// change site in an iteration).
    pub iterations: u32,
}

impl Default for SampleParams {
    fn default() -> Self {
        SampleParams {
            method: SampleMethod::Ccvt,
            iterations: 60,
        }
    }
}

/// Result of [`sample`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SampleOutput {
    /// Zero-mean samples (Σp = Σq = 0 up to rounding, DESIGN.md "recenter").
    pub samples: Samples,
    /// The raw sample mean that was subtracted.
    pub mean_correction: [f64; 2],
    /// Sliced W1 between the (corrected) samples and the MFD, slope units.
    pub w1_to_mfd: f64,
}

/// Bad input to [`sample`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("the slope grid is empty or its mass vector has the wrong length")]
    BadGrid,
    #[error("the slope grid extent must be finite and positive, got {0}")]
    BadExtent(f64),
    #[error("mass of cell {0} is negative or not finite")]
    BadMass(usize),
    #[error("the slope grid has no mass")]
    ZeroMass,
    #[error("cannot draw zero samples")]
    NoSamples,
}

/// Number of projection directions for the sliced W1 figure.
const W1_DIRECTIONS: usize = 48;

/// Draw `n` slope samples from `mfd`, deterministic from `seed`.
pub fn sample(
    mfd: &SlopeGrid,
    n: usize,
    params: &SampleParams,
    seed: u64,
) -> Result<SampleOutput, SampleError> {
    validate(mfd)?;
    if n == 0 {
        return Err(SampleError::NoSamples);
    }
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut pts = match params.method {
        SampleMethod::Importance => importance(mfd, n, &mut rng),
        SampleMethod::Lloyd => lloyd(mfd, n, params.iterations, &mut rng),
        SampleMethod::Ccvt => ccvt(mfd, n, params.iterations, &mut rng),
    };
    let mean_correction = remove_mean(&mut pts);
    let samples = Samples { slopes: pts };
    let w1_to_mfd = sample_w1(&samples, mfd);
    Ok(SampleOutput {
        samples,
        mean_correction,
        w1_to_mfd,
    })
}

/// Sliced W1 (slope units) between `samples` (weight 1 each) and the MFD's cell centres
/// weighted by mass.
pub fn sample_w1(samples: &Samples, mfd: &SlopeGrid) -> f64 {
    let mut grid = Vec::new();
    for j in 0..mfd.n {
        for i in 0..mfd.n {
            let m = mfd.mass.get(j * mfd.n + i).copied().unwrap_or(0.0);
            if m > 0.0 {
                let (p, q) = mfd.center(i, j);
                grid.push(([p, q], m));
            }
        }
    }
    let s: Vec<_> = samples.slopes.iter().map(|&x| (x, 1.0)).collect();
    crate::transport::sliced_w1(&s, &grid, W1_DIRECTIONS)
}

fn validate(mfd: &SlopeGrid) -> Result<(), SampleError> {
    if mfd.n == 0 || mfd.mass.len() != mfd.n * mfd.n {
        return Err(SampleError::BadGrid);
    }
    if !(mfd.extent.is_finite() && mfd.extent > 0.0) {
        return Err(SampleError::BadExtent(mfd.extent));
    }
    if let Some(i) = mfd.mass.iter().position(|m| !(m.is_finite() && *m >= 0.0)) {
        return Err(SampleError::BadMass(i));
    }
    if mfd.total() <= 0.0 {
        return Err(SampleError::ZeroMass);
    }
    Ok(())
}

/// Subtract the mean so Σp = Σq = 0 (a second pass removes the rounding residue of the
/// first); returns the total shift.
fn remove_mean(pts: &mut [[f64; 2]]) -> [f64; 2] {
    let n = pts.len() as f64;
    let mut total = [0.0, 0.0];
    for _ in 0..2 {
        let (mut sp, mut sq) = (0.0, 0.0);
        for x in pts.iter() {
            sp += x[0];
            sq += x[1];
        }
        let (mp, mq) = (sp / n, sq / n);
        for x in pts.iter_mut() {
            x[0] -= mp;
            x[1] -= mq;
        }
        total[0] += mp;
        total[1] += mq;
    }
    total
}

/// Uniform point in cell (i, j).
fn jitter(mfd: &SlopeGrid, i: usize, j: usize, rng: &mut Pcg64) -> [f64; 2] {
    let c = mfd.cell();
    [
        -mfd.extent + (i as f64 + rng.gen::<f64>()) * c,
        -mfd.extent + (j as f64 + rng.gen::<f64>()) * c,
    ]
}

/// Baseline importance sampling: cell ∝ mass by inverse CDF, uniform within the cell.
fn importance(mfd: &SlopeGrid, n: usize, rng: &mut Pcg64) -> Vec<[f64; 2]> {
    let mut cdf = Vec::with_capacity(mfd.mass.len());
    let mut acc = 0.0;
    for m in &mfd.mass {
        acc += m;
        cdf.push(acc);
    }
    (0..n)
        .map(|_| {
            let u = rng.gen::<f64>() * acc;
            let k = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
            // Skip to a cell with mass (rounding at the top end).
            let k = (k..cdf.len())
                .find(|&k| mfd.mass[k] > 0.0)
                .or_else(|| (0..k).rev().find(|&k| mfd.mass[k] > 0.0))
                .unwrap_or(k);
            jitter(mfd, k % mfd.n, k / mfd.n, rng)
        })
        .collect()
}

/// Plain weighted Lloyd on the cell centres. Started uniformly over the support (cells with
/// mass): Lloyd's result is set by its fixed point (density ∝ ρ^½), and from an importance
/// start it only hides that bias because sites migrate across a density edge very slowly.
fn lloyd(mfd: &SlopeGrid, n: usize, iterations: u32, rng: &mut Pcg64) -> Vec<[f64; 2]> {
    let support = SlopeGrid {
        n: mfd.n,
        extent: mfd.extent,
        mass: mfd
            .mass
            .iter()
            .map(|&m| if m > 0.0 { 1.0 } else { 0.0 })
            .collect(),
    };
    let mut sites = importance(&support, n, rng);
    let cells: Vec<([f64; 2], f64)> = (0..mfd.n * mfd.n)
        .filter(|&k| mfd.mass[k] > 0.0)
        .map(|k| {
            let (p, q) = mfd.center(k % mfd.n, k / mfd.n);
            ([p, q], mfd.mass[k])
        })
        .collect();
    for _ in 0..iterations {
        let tree: ImmutableKdTree<f64, 2> = ImmutableKdTree::new_from_slice(&sites);
        let mut acc = vec![[0.0f64; 3]; n];
        for (x, m) in &cells {
            let s = tree.nearest_one::<SquaredEuclidean>(x).item as usize;
            acc[s][0] += m * x[0];
            acc[s][1] += m * x[1];
            acc[s][2] += m;
        }
        for (s, a) in sites.iter_mut().zip(&acc) {
            if a[2] > 0.0 {
                *s = [a[0] / a[2], a[1] / a[2]];
            }
        }
    }
    sites
}

/// Index of (x, y) along a Hilbert curve filling a 2^order square.
pub(crate) fn hilbert_d(order: u32, mut x: u64, mut y: u64) -> u64 {
    let side = 1u64 << order;
    let mut d = 0u64;
    let mut s = side / 2;
    while s > 0 {
        let rx = u64::from(x & s > 0);
        let ry = u64::from(y & s > 0);
        d += s * s * ((3 * rx) ^ ry);
        if ry == 0 {
            if rx == 1 {
                x = side - 1 - x;
                y = side - 1 - y;
            }
            std::mem::swap(&mut x, &mut y);
        }
        s /= 2;
    }
    d
}

/// Points per site: ~64 (Balzer et al. use similar ratios), fewer for very large N so that
/// N = 90 000 stays within a few million points.
fn points_per_site(n: usize) -> usize {
    (4_000_000 / n).clamp(16, 64)
}

/// Capacity-constrained Voronoi sites (Balzer et al. 2009, Alg. 1 with neighbour pairs).
fn ccvt(mfd: &SlopeGrid, n: usize, iterations: u32, rng: &mut Pcg64) -> Vec<[f64; 2]> {
    let m = points_per_site(n);
    let total_pts = n * m;
    // Cells along a Hilbert curve, so that consecutive points are spatially coherent.
    let order = (mfd.n.max(1) as f64).log2().ceil() as u32;
    let mut cells: Vec<(u64, usize)> = (0..mfd.n * mfd.n)
        .filter(|&k| mfd.mass[k] > 0.0)
        .map(|k| (hilbert_d(order, (k % mfd.n) as u64, (k / mfd.n) as u64), k))
        .collect();
    cells.sort_unstable();
    // Systematic sampling along the Hilbert-ordered CDF: every cell gets its mass share of
    // the M points to within ±1, positions jittered uniformly inside the cell.
    let total: f64 = cells.iter().map(|&(_, k)| mfd.mass[k]).sum();
    let step = total / total_pts as f64;
    let mut next = rng.gen::<f64>() * step;
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(total_pts);
    let mut acc = 0.0;
    for &(_, k) in &cells {
        acc += mfd.mass[k];
        while next < acc && pts.len() < total_pts {
            pts.push(jitter(mfd, k % mfd.n, k / mfd.n, rng));
            next += step;
        }
    }
    let last = cells.last().map(|c| c.1).unwrap_or(0);
    while pts.len() < total_pts {
        pts.push(jitter(mfd, last % mfd.n, last / mfd.n, rng));
    }
    // Initial capacity-exact assignment: consecutive chunks of m along the curve.
    let mut owned: Vec<Vec<u32>> = (0..n)
        .map(|s| ((s * m) as u32..((s + 1) * m) as u32).collect())
        .collect();
    let centroid = |list: &[u32], pts: &[[f64; 2]]| {
        let (mut x, mut y) = (0.0, 0.0);
        for &i in list {
            x += pts[i as usize][0];
            y += pts[i as usize][1];
        }
        [x / list.len() as f64, y / list.len() as f64]
    };
    let mut sites: Vec<[f64; 2]> = owned.iter().map(|l| centroid(l, &pts)).collect();
    let k_nb = 8.min(n.saturating_sub(1));
    if k_nb == 0 {
        snap_to_support(&mut sites, &owned, &pts, mfd);
        return sites;
    }
    let mut changed = vec![true; n];
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let mut gi: Vec<(f64, usize)> = Vec::with_capacity(m);
    let mut gj: Vec<(f64, usize)> = Vec::with_capacity(m);
    for _ in 0..iterations {
        let tree: ImmutableKdTree<f64, 2> = ImmutableKdTree::new_from_slice(&sites);
        let qty = NonZeroUsize::new(k_nb + 1).expect("k_nb + 1 > 0");
        // The sites stay put until the end of the iteration, so every site's neighbours can
        // be found up front, in parallel (same lists, in the same order, as one by one).
        let neighbours: Vec<Vec<u32>> = sites
            .par_iter()
            .map(|s| {
                tree.nearest_n::<SquaredEuclidean>(s, qty)
                    .into_iter()
                    .map(|nn| nn.item as u32)
                    .collect()
            })
            .collect();
        let mut now_changed = vec![false; n];
        let mut swaps = 0usize;
        for i in 0..n {
            for &j in &neighbours[i] {
                let j = j as usize;
                if j == i || !(changed[i] || changed[j]) {
                    continue;
                }
                let (si, sj) = (sites[i], sites[j]);
                gi.clear();
                gj.clear();
                // Energy gain of moving a point from its site to the other one.
                for (pos, &p) in owned[i].iter().enumerate() {
                    let x = pts[p as usize];
                    gi.push((d2(x, si) - d2(x, sj), pos));
                }
                for (pos, &p) in owned[j].iter().enumerate() {
                    let x = pts[p as usize];
                    gj.push((d2(x, sj) - d2(x, si), pos));
                }
                // Most pairs have nothing to exchange once the sites settle: then even the
                // two best gains do not add up, and the sorts below would find no swap.
                let best = |g: &[(f64, usize)]| g.iter().map(|x| x.0).fold(f64::MIN, f64::max);
                if best(&gi) + best(&gj) <= 1e-15 {
                    continue;
                }
                let by_gain =
                    |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
                gi.sort_unstable_by(by_gain);
                gj.sort_unstable_by(by_gain);
                let mut t = 0;
                while t < gi.len() && t < gj.len() && gi[t].0 + gj[t].0 > 1e-15 {
                    let (a, b) = (gi[t].1, gj[t].1);
                    let tmp = owned[i][a];
                    owned[i][a] = owned[j][b];
                    owned[j][b] = tmp;
                    t += 1;
                }
                if t > 0 {
                    swaps += t;
                    now_changed[i] = true;
                    now_changed[j] = true;
                }
            }
        }
        for s in 0..n {
            if now_changed[s] {
                sites[s] = centroid(&owned[s], &pts);
            }
        }
        changed = now_changed;
        // Converged: (almost) no point changes site any more; the last few hundredths of a
        // percent of exchanges move sites by far less than their spacing.
        if swaps * 2000 <= total_pts {
            break;
        }
    }
    snap_to_support(&mut sites, &owned, &pts, mfd);
    sites
}

/// Move every site that ended in a cell without mass back onto the distribution.
///
/// A site owns exactly m points, so where a separate highlight's mass is not a multiple of
/// 1/N one site owns points of two highlights, and its centroid lies in the empty space
/// between them: a facet reflecting where nothing was asked for (issue 18). Such a site
/// joins the larger of its two groups (split by one 2-means step from its two farthest
/// points) and moves to that group's centroid, or to its owned point nearest the centroid
/// when even that lies off the support. Counts per highlight stay within one of N·mass.
fn snap_to_support(sites: &mut [[f64; 2]], owned: &[Vec<u32>], pts: &[[f64; 2]], mfd: &SlopeGrid) {
    let on_support = |x: [f64; 2]| {
        mfd.cell_of(x[0], x[1])
            .is_some_and(|(i, j)| mfd.mass[j * mfd.n + i] > 0.0)
    };
    let d2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let farthest = |from: [f64; 2], list: &[u32]| {
        list.iter()
            .map(|&i| pts[i as usize])
            .max_by(|a, b| d2(*a, from).total_cmp(&d2(*b, from)))
    };
    for (site, list) in sites.iter_mut().zip(owned) {
        if on_support(*site) || list.is_empty() {
            continue;
        }
        let Some(a) = farthest(*site, list) else {
            continue;
        };
        let b = farthest(a, list).unwrap_or(a);
        let (mut ga, mut gb) = ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
        for &i in list {
            let x = pts[i as usize];
            let g = if d2(x, a) <= d2(x, b) {
                &mut ga
            } else {
                &mut gb
            };
            g[0] += x[0];
            g[1] += x[1];
            g[2] += 1.0;
        }
        let g = if ga[2] >= gb[2] { ga } else { gb };
        let centre = [g[0] / g[2], g[1] / g[2]];
        *site = if on_support(centre) {
            centre
        } else {
            list.iter()
                .map(|&i| pts[i as usize])
                .min_by(|x, y| d2(*x, centre).total_cmp(&d2(*y, centre)))
                .unwrap_or(centre)
        };
    }
}

/// Test distributions shared by this module's tests and the arrangement tests.
#[cfg(test)]
pub(crate) mod fixtures {
    use crate::types::SlopeGrid;

    /// Slope of a point `a` (degrees of reflection angle) on the "angle plane":
    /// −tan(|a|/2)·a/|a|.
    fn slope_to_angle(p: f64, q: f64) -> ([f64; 2], f64) {
        // Inverse map and its Jacobian |da/ds| so masses integrate correctly.
        let rs = (p * p + q * q).sqrt();
        let ra = 2.0 * rs.atan().to_degrees();
        let dra = 2.0f64.to_degrees() / (1.0 + rs * rs);
        let jac = if rs > 1e-12 { dra * ra / rs } else { dra * dra };
        if rs <= 1e-12 {
            return ([0.0, 0.0], jac);
        }
        ([-p / rs * ra, -q / rs * ra], jac)
    }

    /// Tabulate, then rebuild shifted by the mean slope so the MFD is (nearly) zero-mean,
    /// as the recenter stage leaves it (DESIGN.md "recenter").
    fn grid_from(n: usize, extent: f64, density: impl Fn([f64; 2]) -> f64) -> SlopeGrid {
        let build = |shift: (f64, f64)| {
            let mut g = SlopeGrid::zeros(n, extent);
            for j in 0..n {
                for i in 0..n {
                    let (p, q) = g.center(i, j);
                    let (a, jac) = slope_to_angle(p + shift.0, q + shift.1);
                    g.mass[j * n + i] = density(a) * jac;
                }
            }
            g.normalize();
            g
        };
        let m = build((0.0, 0.0)).mean_slope();
        build(m)
    }

    /// Spiral r(t) = 2° + 23°·t, φ = 3π·t, Gaussian cross-section σ = 1.5°, uniform along
    /// arc length.
    pub(crate) fn spiral(n: usize) -> SlopeGrid {
        let curve = |t: f64| {
            let r = 2.0 + 23.0 * t;
            let phi = std::f64::consts::TAU * 1.5 * t;
            [r * phi.cos(), r * phi.sin()]
        };
        let fine = 20000;
        let mut len = vec![0.0; fine + 1];
        for k in 1..=fine {
            let (a, b) = (
                curve((k - 1) as f64 / fine as f64),
                curve(k as f64 / fine as f64),
            );
            len[k] = len[k - 1] + ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        }
        let total = len[fine];
        let m = 500;
        let pts: Vec<[f64; 2]> = (0..m)
            .map(|k| {
                let target = total * (k as f64 + 0.5) / m as f64;
                let idx = len.partition_point(|&l| l < target).min(fine);
                curve(idx as f64 / fine as f64)
            })
            .collect();
        let s2 = 2.0 * 1.5f64 * 1.5;
        grid_from(n, 0.3, |a| {
            pts.iter()
                .map(|c| (-((a[0] - c[0]).powi(2) + (a[1] - c[1]).powi(2)) / s2).exp())
                .sum()
        })
    }

    /// 12 spokes from the centre to 25°, Gaussian cross-section σ = 1.2°.
    pub(crate) fn star(n: usize) -> SlopeGrid {
        let s2 = 2.0 * 1.2f64 * 1.2;
        grid_from(n, 0.3, |a| {
            (0..12)
                .map(|k| {
                    let th = std::f64::consts::TAU * k as f64 / 12.0;
                    let (dx, dy) = (th.cos(), th.sin());
                    let t = (a[0] * dx + a[1] * dy).clamp(0.0, 25.0);
                    let d2 = (a[0] - t * dx).powi(2) + (a[1] - t * dy).powi(2);
                    (-d2 / s2).exp()
                })
                .fold(0.0, f64::max)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::fixtures::{spiral, star};
    use super::*;

    fn params(method: SampleMethod) -> SampleParams {
        SampleParams {
            method,
            ..SampleParams::default()
        }
    }

    #[test]
    fn fixtures_are_normalised_and_centred() {
        for g in [spiral(96), star(96)] {
            assert!((g.total() - 1.0).abs() < 1e-12);
            // Nothing near the border of the grid (extent covers the shape).
            let n = g.n;
            let border: f64 = (0..n).map(|i| g.mass[i] + g.mass[(n - 1) * n + i]).sum();
            assert!(border < 1e-6, "{border}");
        }
        for g in [spiral(96), star(96)] {
            let (mx, my) = g.mean_slope();
            assert!(mx.abs() < 1e-3 && my.abs() < 1e-3, "{mx} {my}");
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut g = SlopeGrid::zeros(4, 1.0);
        assert_eq!(
            sample(&g, 10, &SampleParams::default(), 1),
            Err(SampleError::ZeroMass)
        );
        g.mass[3] = f64::NAN;
        assert_eq!(
            sample(&g, 10, &SampleParams::default(), 1),
            Err(SampleError::BadMass(3))
        );
        g.mass[3] = 1.0;
        assert_eq!(
            sample(&g, 0, &SampleParams::default(), 1),
            Err(SampleError::NoSamples)
        );
        g.mass.pop();
        assert_eq!(
            sample(&g, 5, &SampleParams::default(), 1),
            Err(SampleError::BadGrid)
        );
    }

    #[test]
    fn mean_is_removed_and_deterministic() {
        let g = spiral(64);
        for method in [
            SampleMethod::Ccvt,
            SampleMethod::Importance,
            SampleMethod::Lloyd,
        ] {
            let a = sample(&g, 100, &params(method), 42).unwrap();
            let b = sample(&g, 100, &params(method), 42).unwrap();
            assert_eq!(a, b);
            let c = sample(&g, 100, &params(method), 43).unwrap();
            assert_ne!(a.samples, c.samples);
            let sp: f64 = a.samples.slopes.iter().map(|x| x[0]).sum();
            let sq: f64 = a.samples.slopes.iter().map(|x| x[1]).sum();
            assert!(sp.abs() < 1e-13 && sq.abs() < 1e-13, "{sp} {sq}");
            assert_eq!(a.samples.slopes.len(), 100);
            // The correction is the raw mean: adding it back restores a mean near the MFD's.
            let (mx, my) = g.mean_slope();
            assert!((a.mean_correction[0] - mx).abs() < 0.02);
            assert!((a.mean_correction[1] - my).abs() < 0.02);
        }
    }

    #[test]
    fn hilbert_curve_visits_each_cell_once_with_unit_steps() {
        let order = 3;
        let side = 1u64 << order;
        let mut at = vec![(0u64, 0u64); (side * side) as usize];
        for y in 0..side {
            for x in 0..side {
                at[hilbert_d(order, x, y) as usize] = (x, y);
            }
        }
        for k in 1..at.len() {
            let (a, b) = (at[k - 1], at[k]);
            assert_eq!(a.0.abs_diff(b.0) + a.1.abs_diff(b.1), 1, "{k}");
        }
    }

    #[test]
    fn ccvt_halves_w1_of_importance_sampling() {
        // Fidelity requirement: N = 400, mean over 10 seeds, CCVT ≤ ½ importance.
        for (name, g) in [("spiral", spiral(128)), ("star", star(128))] {
            let (mut wc, mut wi) = (0.0, 0.0);
            for seed in 0..10 {
                wc += sample(&g, 400, &params(SampleMethod::Ccvt), seed)
                    .unwrap()
                    .w1_to_mfd;
                wi += sample(&g, 400, &params(SampleMethod::Importance), seed)
                    .unwrap()
                    .w1_to_mfd;
            }
            let ratio = wc / wi;
            println!(
                "{name}: mean W1 ccvt {:.5} importance {:.5} ratio {ratio:.3}",
                wc / 10.0,
                wi / 10.0
            );
            assert!(
                ratio <= 0.5,
                "{name}: ccvt {wc} importance {wi} ratio {ratio}"
            );
        }
    }

    /// Counts of samples in the b×b blocks of the grid vs N·mass.
    fn block_counts(g: &SlopeGrid, s: &Samples, b: usize) -> Vec<(f64, f64)> {
        let mut mass = vec![0.0; b * b];
        for j in 0..g.n {
            for i in 0..g.n {
                mass[(j * b / g.n) * b + i * b / g.n] += g.mass[j * g.n + i];
            }
        }
        let mut count = vec![0.0; b * b];
        for x in &s.slopes {
            let bi = (((x[0] + g.extent) / (2.0 * g.extent) * b as f64) as usize).min(b - 1);
            let bj = (((x[1] + g.extent) / (2.0 * g.extent) * b as f64) as usize).min(b - 1);
            count[bj * b + bi] += 1.0;
        }
        let n = s.slopes.len() as f64;
        mass.iter().zip(&count).map(|(m, c)| (n * m, *c)).collect()
    }

    #[test]
    fn ccvt_block_counts_follow_mass() {
        let g = star(96);
        let out = sample(&g, 400, &params(SampleMethod::Ccvt), 5).unwrap();
        // Undo the mean shift so samples fall in the blocks they were drawn in.
        let mut s = out.samples.clone();
        for x in &mut s.slopes {
            x[0] += out.mean_correction[0];
            x[1] += out.mean_correction[1];
        }
        for (expect, got) in block_counts(&g, &s, 4) {
            assert!(
                (got - expect).abs() <= expect.sqrt() + 1.0,
                "expected {expect} got {got}"
            );
        }
    }

    #[test]
    fn ccvt_counts_are_proportional_to_mass_where_lloyd_is_not() {
        // Uniform density with a 9:1 contrast between left and right halves.
        let n = 64;
        let mut g = SlopeGrid::zeros(n, 1.0);
        for j in 0..n {
            for i in 0..n {
                g.mass[j * n + i] = if i < n / 2 { 9.0 } else { 1.0 };
            }
        }
        g.normalize();
        let count_left = |m: SampleMethod| {
            let out = sample(&g, 400, &params(m), 9).unwrap();
            out.samples
                .slopes
                .iter()
                .filter(|x| x[0] + out.mean_correction[0] < 0.0)
                .count() as f64
        };
        let expect = 400.0 * 0.9;
        let ccvt = count_left(SampleMethod::Ccvt);
        let lloyd = {
            // Lloyd converges slowly across the contrast edge: run it to (near) convergence.
            let p = SampleParams {
                method: SampleMethod::Lloyd,
                iterations: 400,
            };
            let out = sample(&g, 400, &p, 9).unwrap();
            out.samples
                .slopes
                .iter()
                .filter(|x| x[0] + out.mean_correction[0] < 0.0)
                .count() as f64
        };
        println!("9:1 halves, left count of 400: expect {expect} ccvt {ccvt} lloyd {lloyd}");
        assert!((ccvt - expect).abs() <= expect.sqrt() * 0.5, "ccvt {ccvt}");
        // ρ^½ scaling would give 400·3/4 = 300: Lloyd is far off the ∝-mass target.
        assert!(
            (lloyd - expect).abs() > 3.0 * expect.sqrt(),
            "lloyd {lloyd}"
        );
    }

    #[test]
    #[ignore]
    fn timing_ccvt() {
        let g = spiral(256);
        for n in [900usize, 10_000, 90_000] {
            for it in [5, 20] {
                let t = std::time::Instant::now();
                let p = SampleParams {
                    iterations: it,
                    ..SampleParams::default()
                };
                let out = sample(&g, n, &p, 1).unwrap();
                println!(
                    "  ccvt N={n} iterations {it}: {:.3} s, w1 {:.5}",
                    t.elapsed().as_secs_f64(),
                    out.w1_to_mfd
                );
            }
            let t = std::time::Instant::now();
            let out = sample(&g, n, &SampleParams::default(), 1).unwrap();
            println!(
                "ccvt N={n}: {:.3} s, w1 {:.5}",
                t.elapsed().as_secs_f64(),
                out.w1_to_mfd
            );
        }
        for seed in 0..3 {
            let gs = spiral(128);
            let c = sample(&gs, 400, &SampleParams::default(), seed).unwrap();
            let i = sample(&gs, 400, &params(SampleMethod::Importance), seed).unwrap();
            let l = sample(&gs, 400, &params(SampleMethod::Lloyd), seed).unwrap();
            println!(
                "spiral N=400 seed {seed}: ccvt {:.5} importance {:.5} lloyd {:.5}",
                c.w1_to_mfd, i.w1_to_mfd, l.w1_to_mfd
            );
        }
    }
}
