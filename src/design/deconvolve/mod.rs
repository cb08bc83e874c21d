//! Deconvolve stage: target half-angle distribution → microfacet distribution (paper §3.2,
//! DESIGN.md §2 "deconvolve").
//!
//! The aggregate half-angle distribution is the *spherical* convolution of the MFD with the
//! base BRDF's half-angle lobe (paper §3.1, Han et al. 2007): a facet with normal n spreads
//! its mass over half vectors h with density L(∠(h, n)) per solid angle. K is built exactly
//! that way on the slope grid — each destination cell integrated over its solid angle
//! (dω = (1+ρ²)^−3/2 dp dq) by sub-sampling — not as a planar blur of the slope grid.
//! Lucy–Richardson then inverts K. The operator is built in [`kernel`]; this module runs
//! the iteration and chooses the grid it runs on.

mod kernel;

use crate::types::{Lobe, SlopeGrid};
use kernel::{build_sparse, effective_sigma, Geom, Kernel, Sparse, LOBE_SIGMAS};

pub use kernel::forward_convolve;

/// Largest sparse operator (non-zeros) built for Lucy–Richardson; beyond it the iteration
/// runs on a coarser grid (see [`deconvolve`]). ~16 M entries ≈ 200 MB.
const NNZ_BUDGET: f64 = 16.0e6;

/// Lucy–Richardson settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DeconvParams {
    /// Maximum iterations.
    pub iterations: u32,
    /// Stop when the relative L1 change of the estimate falls below this.
    pub tolerance: f64,
}

impl Default for DeconvParams {
    fn default() -> Self {
        DeconvParams {
            iterations: 30,
            tolerance: 1e-4,
        }
    }
}

/// Result of [`deconvolve`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Deconvolved {
    /// Normalised microfacet distribution on the target's grid.
    pub mfd: SlopeGrid,
    pub iterations_run: u32,
    /// L1(K·mfd, target) on the target's grid.
    pub residual_l1: f64,
    /// The lobe was narrower than a grid cell: `mfd` is the target.
    pub identity: bool,
    /// Block size of the grid Lucy–Richardson ran on (1 = the target's own grid).
    pub coarsening: usize,
}

/// Lucy–Richardson on one grid. Returns (estimate on the source list, iterations run).
fn richardson_lucy(target: &[f64], k: &Sparse, params: &DeconvParams) -> (Vec<f64>, u32) {
    let cells = target.len();
    let norm = k.backward(&vec![1.0; cells]);
    let mut d: Vec<f64> = k.sources.iter().map(|&c| target[c]).collect();
    let mut run = 0;
    for _ in 0..params.iterations {
        let b = k.forward(&d, cells);
        let ratio: Vec<f64> = target
            .iter()
            .zip(&b)
            .map(|(&t, &b)| if b > 0.0 { t / b } else { 0.0 })
            .collect();
        let corr = k.backward(&ratio);
        let (mut change, mut total) = (0.0, 0.0);
        for r in 0..d.len() {
            // D ← D · Kᵀ(T / KD) / Kᵀ1 (the Kᵀ1 term keeps the update unbiased where the
            // lobe falls off the grid).
            let new = if norm[r] > 0.0 {
                (d[r] * corr[r] / norm[r]).max(0.0)
            } else {
                d[r]
            };
            change += (new - d[r]).abs();
            total += d[r];
            d[r] = new;
        }
        run += 1;
        if total <= 0.0 || change / total < params.tolerance {
            break;
        }
    }
    (d, run)
}

/// Estimated non-zeros of K over the support: a cap of radius γ covers
/// π(γ/cell)²·(1+ρ²)^{3/2} cells at slope ρ (gnomonic area growth).
fn estimate_nnz(target: &SlopeGrid, sigma: f64, f: usize) -> f64 {
    let n = target.n;
    let cell = target.cell() * f as f64;
    let gamma = LOBE_SIGMAS * sigma;
    let mut sum = 0.0;
    let nc = n.div_ceil(f);
    let mut seen = vec![false; nc * nc];
    for j in 0..n {
        for i in 0..n {
            if target.mass[j * n + i] > 0.0 && !seen[(j / f) * nc + i / f] {
                seen[(j / f) * nc + i / f] = true;
                let (p, q) = target.center(i, j);
                let a = (gamma / cell + 1.5).powi(2) * std::f64::consts::PI;
                sum += a * (1.0 + p * p + q * q).powf(1.5);
            }
        }
    }
    sum
}

/// Lucy–Richardson deconvolution of the target by the lobe (paper §3.2):
/// D ← D · Kᵀ(T / KD) / Kᵀ1, starting from D = T, kept non-negative, normalised at the end.
///
/// When the exact operator on the target grid would exceed ~16 M non-zeros (a lobe many
/// cells wide), the iteration runs on a grid coarsened by f×f blocks; the fine result is the
/// target times the bilinearly interpolated coarse correction D/T — the correction is
/// smooth on the lobe's scale, the fine structure comes from the target. `coarsening`
/// reports f. The residual is always measured with the exact operator on the target grid.
/// An invalid (non-finite, negative) lobe width is treated as a mirror (identity).
pub fn deconvolve(target: &SlopeGrid, lobe: Lobe, params: &DeconvParams) -> Deconvolved {
    deconvolve_with_budget(target, lobe, params, NNZ_BUDGET)
}

fn deconvolve_with_budget(
    target: &SlopeGrid,
    lobe: Lobe,
    params: &DeconvParams,
    budget: f64,
) -> Deconvolved {
    let mut t = target.clone();
    if t.mass.len() != t.n * t.n {
        t = SlopeGrid::zeros(t.n, t.extent);
    }
    for m in &mut t.mass {
        if !(m.is_finite() && *m > 0.0) {
            *m = 0.0;
        }
    }
    t.normalize();
    let Some(sigma) = effective_sigma(&t, lobe) else {
        return Deconvolved {
            mfd: t,
            iterations_run: 0,
            residual_l1: 0.0,
            identity: true,
            coarsening: 1,
        };
    };
    let n = t.n;
    let mut f = 1;
    while f < n && estimate_nnz(&t, sigma, f) > budget {
        f += 1;
    }
    let mfd_mass = if f == 1 {
        let g = Geom::of(&t);
        let k = Kernel::new(sigma, g.cell);
        let sp = build_sparse(&t.mass, &g, &k);
        let (d, run) = richardson_lucy(&t.mass, &sp, params);
        let mut out = vec![0.0; n * n];
        for (r, &c) in sp.sources.iter().enumerate() {
            out[c] = d[r];
        }
        (out, run)
    } else {
        let nc = n.div_ceil(f);
        let lo = (nc * f - n) / 2;
        let g = Geom {
            n: nc,
            origin: -t.extent - lo as f64 * t.cell(),
            cell: t.cell() * f as f64,
        };
        let block = |i: usize| (i + lo) / f;
        let mut tc = vec![0.0; nc * nc];
        for j in 0..n {
            for i in 0..n {
                tc[block(j) * nc + block(i)] += t.mass[j * n + i];
            }
        }
        let k = Kernel::new(sigma, g.cell);
        let sp = build_sparse(&tc, &g, &k);
        let (d, run) = richardson_lucy(&tc, &sp, params);
        let mut ratio = vec![f64::NAN; nc * nc];
        for (r, &c) in sp.sources.iter().enumerate() {
            ratio[c] = d[r] / tc[c];
        }
        let mut out = vec![0.0; n * n];
        for j in 0..n {
            for i in 0..n {
                let m = t.mass[j * n + i];
                if m == 0.0 {
                    continue;
                }
                // Bilinear in coarse-centre coordinates over the valid neighbours.
                let x = (t.center(i, j).0 - g.origin) / g.cell - 0.5;
                let y = (t.center(i, j).1 - g.origin) / g.cell - 0.5;
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let (mut acc, mut wsum) = (0.0, 0.0);
                for (dx, dy, w) in [
                    (0, 0, (1.0 - fx) * (1.0 - fy)),
                    (1, 0, fx * (1.0 - fy)),
                    (0, 1, (1.0 - fx) * fy),
                    (1, 1, fx * fy),
                ] {
                    let (ci, cj) = (x0 as isize + dx, y0 as isize + dy);
                    if ci < 0 || cj < 0 || ci >= nc as isize || cj >= nc as isize {
                        continue;
                    }
                    let r = ratio[cj as usize * nc + ci as usize];
                    if r.is_finite() && w > 0.0 {
                        acc += w * r;
                        wsum += w;
                    }
                }
                let r = if wsum > 0.0 {
                    acc / wsum
                } else {
                    let own = ratio[block(j) * nc + block(i)];
                    if own.is_finite() {
                        own
                    } else {
                        1.0
                    }
                };
                out[j * n + i] = m * r.max(0.0);
            }
        }
        (out, run)
    };
    let (mass, iterations_run) = mfd_mass;
    let mut mfd = SlopeGrid {
        n,
        extent: t.extent,
        mass,
    };
    if mfd.normalize() <= 0.0 {
        mfd = t.clone();
    }
    let blurred = forward_convolve(&mfd, lobe);
    let residual_l1 = blurred
        .mass
        .iter()
        .zip(&t.mass)
        .map(|(a, b)| (a - b).abs())
        .sum();
    Deconvolved {
        mfd,
        iterations_run,
        residual_l1,
        identity: false,
        coarsening: f,
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::kernel::{apply_exact, normal};
    use super::*;
    use crate::design::target::{build_target, GridSpec};
    use crate::design::target_spec::{BeyondLimit, TargetSpec};

    fn gaussian_target(sigma: f64, center: [f64; 2], n: usize) -> SlopeGrid {
        let spec = TargetSpec::Gaussian {
            sigma_deg: sigma,
            sigma_y_deg: None,
            rotation_deg: 0.0,
            center_deg: center,
        };
        let g = GridSpec {
            n,
            slope_limit_deg: 65.0,
        };
        build_target(&spec, None, &g, BeyondLimit::Clip)
            .unwrap()
            .grid
    }

    /// Dense brute force: every source cell (as a point mass at its centre) against every
    /// destination cell, integrated with 12×12 sub-points; the lobe normalised by its own
    /// fine quadrature over the truncated cap; angles via atan2(|h×n|, h·n).
    fn brute_forward(mfd: &SlopeGrid, sigma_deg: f64) -> Vec<f64> {
        let s = sigma_deg.to_radians();
        let gmax = LOBE_SIGMAS * s;
        let steps = 20_000;
        let z: f64 = (0..steps)
            .map(|k| {
                let g = (k as f64 + 0.5) * gmax / steps as f64;
                // The lobe written out: Gaussian micro-slopes tan γ, per steradian.
                (-(g.tan().powi(2)) / (2.0 * s * s)).exp() / g.cos().powi(3) * g.sin()
            })
            .sum::<f64>()
            * gmax
            / steps as f64
            * 2.0
            * std::f64::consts::PI;
        let n = mfd.n;
        let sub = 12;
        let h = mfd.cell() / sub as f64;
        let mut out = vec![0.0; n * n];
        for sj in 0..n {
            for si in 0..n {
                let m = mfd.mass[sj * n + si];
                if m == 0.0 {
                    continue;
                }
                let (ps, qs) = mfd.center(si, sj);
                let nv = normal(ps, qs);
                for j in 0..n {
                    for i in 0..n {
                        let (pc, qc) = mfd.center(i, j);
                        let mut acc = 0.0;
                        for b in 0..sub {
                            for a in 0..sub {
                                let p = pc - mfd.cell() / 2.0 + (a as f64 + 0.5) * h;
                                let q = qc - mfd.cell() / 2.0 + (b as f64 + 0.5) * h;
                                let hv = normal(p, q);
                                let sn = hv.cross(nv).length();
                                let cs = hv.dot(nv);
                                let g = sn.atan2(cs);
                                if g <= gmax {
                                    let domega = (1.0 + p * p + q * q).powf(-1.5);
                                    acc += (-(g.tan().powi(2)) / (2.0 * s * s)).exp()
                                        / g.cos().powi(3)
                                        * domega;
                                }
                            }
                        }
                        out[j * n + i] += m * acc * h * h / z;
                    }
                }
            }
        }
        out
    }

    fn l1(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
    }

    #[test]
    fn forward_matches_dense_brute_force() {
        // A small off-centre grid so the spherical distortion matters (slopes up to ~0.9).
        let mut g = SlopeGrid::zeros(14, 0.9);
        for j in 0..14 {
            for i in 0..14 {
                g.mass[j * 14 + i] = ((i * 5 + j * 3) % 7) as f64 + if i > 9 { 3.0 } else { 0.0 };
            }
        }
        g.normalize();
        let lobe = Lobe { width_deg: 10.0 };
        let fast = forward_convolve(&g, lobe);
        let brute = brute_forward(&g, 10.0);
        let d = l1(&fast.mass, &brute);
        assert!(d < 5e-3, "L1 {d}");
        // And it is not a planar blur: the same kernel in slope units differs clearly.
        let sig = 10f64.to_radians();
        let mut planar = vec![0.0; 14 * 14];
        let mut norm = vec![0.0; 14 * 14];
        for s in 0..196 {
            let (ps, qs) = g.center(s % 14, s / 14);
            for d in 0..196 {
                let (p, q) = g.center(d % 14, d / 14);
                norm[s] += (-((p - ps).powi(2) + (q - qs).powi(2)) / (2.0 * sig * sig)).exp();
            }
        }
        for s in 0..196 {
            let (ps, qs) = g.center(s % 14, s / 14);
            for d in 0..196 {
                let (p, q) = g.center(d % 14, d / 14);
                planar[d] += g.mass[s]
                    * (-((p - ps).powi(2) + (q - qs).powi(2)) / (2.0 * sig * sig)).exp()
                    / norm[s];
            }
        }
        println!(
            "forward vs brute L1 {d:.2e}; planar blur vs brute L1 {:.3}",
            l1(&planar, &brute)
        );
        assert!(
            l1(&planar, &brute) > 10.0 * d,
            "{} vs {d}",
            l1(&planar, &brute)
        );
    }

    #[test]
    fn forward_conserves_mass_except_off_grid() {
        let mut g = SlopeGrid::zeros(41, 0.4);
        g.mass[20 * 41 + 20] = 1.0;
        let out = forward_convolve(&g, Lobe { width_deg: 2.0 });
        assert!((out.total() - 1.0).abs() < 2e-3, "{}", out.total());
        let mut e = SlopeGrid::zeros(41, 0.4);
        e.mass[20 * 41] = 1.0; // at the left edge: about half falls off
        let t = forward_convolve(&e, Lobe { width_deg: 2.0 }).total();
        assert!(t > 0.4 && t < 0.6, "{t}");
    }

    #[test]
    fn sparse_operator_equals_gather_operator() {
        let t = gaussian_target(5.0, [8.0, -3.0], 24);
        let g = Geom::of(&t);
        let k = Kernel::new(2f64.to_radians(), g.cell);
        let sp = build_sparse(&t.mass, &g, &k);
        let x: Vec<f64> = sp.sources.iter().map(|&c| t.mass[c]).collect();
        let a = sp.forward(&x, t.mass.len());
        let b = apply_exact(&t.mass, &g, &k);
        assert!(l1(&a, &b) < 1e-12, "{}", l1(&a, &b));
    }

    #[test]
    fn deconvolve_then_convolve_returns_the_target() {
        let t = gaussian_target(6.0, [0.0, 0.0], 64);
        let lobe = Lobe { width_deg: 2.0 };
        let d = deconvolve(&t, lobe, &DeconvParams::default());
        assert!(!d.identity);
        assert_eq!(d.coarsening, 1);
        assert!((d.mfd.total() - 1.0).abs() < 1e-12);
        let back = forward_convolve(&d.mfd, lobe);
        let r = l1(&back.mass, &t.mass);
        println!("round trip L1 {r:.2e} after {} its", d.iterations_run);
        assert!(r < 0.01, "round-trip L1 {r}");
        assert!((r - d.residual_l1).abs() < 1e-12);
        // The MFD is narrower than the target (variances roughly subtract).
        let var = |g: &SlopeGrid| {
            let mut v = 0.0;
            for j in 0..g.n {
                for i in 0..g.n {
                    let (p, _) = g.center(i, j);
                    v += g.mass[j * g.n + i] * p * p;
                }
            }
            v
        };
        let (vt, vm) = (var(&t), var(&d.mfd));
        assert!(vm < vt * 0.95, "{vm} vs {vt}");
        // Without deconvolution the blurred target is much further off.
        let naive = l1(&forward_convolve(&t, lobe).mass, &t.mass);
        println!("naive (no deconvolution) L1 {naive:.3e}");
        assert!(naive > 3.0 * r, "{naive} vs {r}");
    }

    #[test]
    fn narrow_lobe_is_the_identity() {
        let t = gaussian_target(6.0, [0.0, 0.0], 32);
        let d = deconvolve(&t, Lobe { width_deg: 0.05 }, &DeconvParams::default());
        assert!(d.identity && d.iterations_run == 0);
        assert!(l1(&d.mfd.mass, &t.mass) < 1e-12);
        assert!(forward_convolve(&t, Lobe { width_deg: 0.05 }) == t);
        let bad = deconvolve(
            &t,
            Lobe {
                width_deg: f64::NAN,
            },
            &DeconvParams::default(),
        );
        assert!(bad.identity);
    }

    #[test]
    fn coarsened_path_still_deconvolves() {
        let t = gaussian_target(6.0, [3.0, 0.0], 48);
        let lobe = Lobe { width_deg: 2.0 };
        let params = DeconvParams {
            iterations: 40,
            tolerance: 1e-6,
        };
        let d = deconvolve_with_budget(&t, lobe, &params, 2.0e5);
        assert!(d.coarsening > 1);
        assert!((d.mfd.total() - 1.0).abs() < 1e-12);
        let naive = l1(&forward_convolve(&t, lobe).mass, &t.mass);
        println!(
            "coarsened f={} residual {:.3e} naive {naive:.3e}",
            d.coarsening, d.residual_l1
        );
        assert!(d.residual_l1 < 0.5 * naive, "{} vs {naive}", d.residual_l1);
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        let z = SlopeGrid::zeros(16, 0.5);
        let d = deconvolve(&z, Lobe { width_deg: 5.0 }, &DeconvParams::default());
        assert_eq!(d.mfd.total(), 0.0);
        let bad = SlopeGrid {
            n: 4,
            extent: 0.5,
            mass: vec![1.0; 3],
        };
        assert!(deconvolve(&bad, Lobe { width_deg: 5.0 }, &DeconvParams::default()).identity);
        assert_eq!(forward_convolve(&bad, Lobe { width_deg: 5.0 }), bad);
    }

    #[test]
    fn results_do_not_depend_on_thread_count() {
        let t = gaussian_target(4.0, [5.0, 2.0], 32);
        let lobe = Lobe { width_deg: 1.5 };
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| deconvolve(&t, lobe, &DeconvParams::default()))
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    #[ignore]
    fn timing_deconvolve_spiral() {
        let spec = TargetSpec::Spiral {
            turns: 3.0,
            radius_deg: 30.0,
            inner_radius_deg: 0.0,
            width_deg: 1.5,
        };
        let t = build_target(&spec, None, &GridSpec::default(), BeyondLimit::Clip)
            .unwrap()
            .grid;
        for (lobe, budget) in [(1.0, NNZ_BUDGET), (1.0, 1e9), (2.0, NNZ_BUDGET)] {
            let t0 = std::time::Instant::now();
            let d = deconvolve_with_budget(
                &t,
                Lobe { width_deg: lobe },
                &DeconvParams::default(),
                budget,
            );
            let naive = l1(
                &forward_convolve(&t, Lobe { width_deg: lobe }).mass,
                &t.mass,
            );
            println!(
                "256² spiral, lobe {lobe}°: {:.2} s, {} its, coarsening {}, residual {:.4} (no deconvolution: {naive:.4})",
                t0.elapsed().as_secs_f64(),
                d.iterations_run,
                d.coarsening,
                d.residual_l1
            );
        }
    }

    #[test]
    #[ignore]
    fn timing_deconvolve() {
        for (sigma, lobe) in [(6.0, 2.0), (8.0, 1.0), (8.0, 0.5)] {
            let t = gaussian_target(sigma, [0.0, 0.0], 256);
            let t0 = std::time::Instant::now();
            let d = deconvolve(&t, Lobe { width_deg: lobe }, &DeconvParams::default());
            println!(
                "256² target σ={sigma}°, lobe {lobe}°: {:.2} s, {} its, coarsening {}, residual {:.4}",
                t0.elapsed().as_secs_f64(),
                d.iterations_run,
                d.coarsening,
                d.residual_l1
            );
            let t1 = std::time::Instant::now();
            forward_convolve(&t, Lobe { width_deg: lobe });
            println!(
                "  of which one exact forward_convolve: {:.2} s",
                t1.elapsed().as_secs_f64()
            );
        }
    }
}
