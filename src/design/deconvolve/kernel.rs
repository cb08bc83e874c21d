//! The forward operator K of deconvolution: the base lobe rotated to each microfacet
//! normal and integrated over each destination cell's solid angle (paper §3.1, Han et al.
//! 2007), as an exact gather ([`forward_convolve`]) and as a sparse matrix for
//! Lucy–Richardson.

use glam::DVec3;
use rayon::prelude::*;

use crate::types::{Lobe, SlopeGrid};

/// Lobes are truncated at γ = this many σ from the normal (and at 90°).
pub(super) const LOBE_SIGMAS: f64 = 4.0;
/// Fixed number of scatter chunks, so sums do not depend on the thread count.
const CHUNKS: usize = 16;
/// Entries of the tabulated lobe.
const TABLE: usize = 4096;

/// Cell layout shared by the target grid and coarsened working grids:
/// cell (i, j) spans `[origin + i·cell, origin + (i+1)·cell]` in p (same in q).
#[derive(Clone, Copy, Debug)]
pub(super) struct Geom {
    pub n: usize,
    pub origin: f64,
    pub cell: f64,
}

impl Geom {
    pub(super) fn of(g: &SlopeGrid) -> Geom {
        Geom {
            n: g.n,
            origin: -g.extent,
            cell: g.cell(),
        }
    }

    pub(super) fn center(&self, i: usize) -> f64 {
        self.origin + (i as f64 + 0.5) * self.cell
    }
}

/// Unit normal of a facet with slopes (p, q) (DESIGN.md §1); also the half vector of
/// slope-space cell (p, q).
pub(super) fn normal(p: f64, q: f64) -> DVec3 {
    let c = 1.0 / (1.0 + p * p + q * q).sqrt();
    DVec3::new(-p * c, -q * c, c)
}

/// The lobe, truncated at γ_max and normalised over the sphere so a source far from the grid
/// edge keeps its mass (DESIGN.md: mass is lost only where it falls off the grid).
pub(super) struct Kernel {
    cos_max: f64,
    pub gamma_max: f64,
    inv_z: f64,
    /// Sub-samples per destination cell axis.
    pub sub: usize,
    /// exp(−γ²/2σ²) tabulated in u = 1 − cos γ ∈ [0, 1 − cos γ_max] (smooth in u, so linear
    /// interpolation over 4096 entries is accurate to ~1e−6 relative; avoids acos + exp).
    table: Vec<f64>,
    u_scale: f64,
}

/// The base lobe's density per solid angle at angle γ from the facet normal (unnormalised):
/// the simulator's lobe (`verify::optics`), micro-slopes N(0, σ²) per axis — a Beckmann
/// distribution, α = √2σ — so exp(−tan²γ/2σ²) per unit slope area, ÷ cos³γ per steradian.
/// For narrow lobes this is the angle Gaussian exp(−γ²/2σ²); for wide ones the two differ,
/// and the deconvolution must undo the lobe the surface will actually have.
pub(crate) fn lobe_density(gamma: f64, sigma: f64) -> f64 {
    if gamma >= std::f64::consts::FRAC_PI_2 {
        return 0.0;
    }
    let c = gamma.cos();
    (-(gamma.tan().powi(2)) / (2.0 * sigma * sigma)).exp() / (c * c * c)
}

impl Kernel {
    pub(super) fn new(sigma: f64, cell: f64) -> Kernel {
        let gamma_max = (LOBE_SIGMAS * sigma).min(std::f64::consts::FRAC_PI_2);
        // Z = 2π ∫₀^γmax L(γ) sin γ dγ (midpoint rule, smooth integrand).
        let steps = 4000;
        let h = gamma_max / steps as f64;
        let z: f64 = (0..steps)
            .map(|k| {
                let g = (k as f64 + 0.5) * h;
                lobe_density(g, sigma) * g.sin()
            })
            .sum::<f64>()
            * h
            * 2.0
            * std::f64::consts::PI;
        // Sub-sample spacing ≤ σ/3 in angle (a slope cell at the centre spans `cell` radians).
        let sub = ((3.0 * cell / sigma).ceil() as usize).clamp(1, 8);
        Kernel {
            cos_max: gamma_max.cos(),
            gamma_max,
            inv_z: 1.0 / z,
            sub,
            table: (0..TABLE)
                .map(|k| {
                    let u = k as f64 / (TABLE - 1) as f64 * (1.0 - gamma_max.cos());
                    let g = (1.0 - u).clamp(-1.0, 1.0).acos();
                    lobe_density(g, sigma)
                })
                .collect(),
            u_scale: (TABLE - 1) as f64 / (1.0 - gamma_max.cos()).max(1e-300),
        }
    }

    /// Lobe density (unnormalised) at cos γ = `dot`; 0 beyond γ_max.
    pub(super) fn lobe(&self, dot: f64) -> f64 {
        if dot < self.cos_max {
            return 0.0;
        }
        let x = ((1.0 - dot).max(0.0) * self.u_scale).min((TABLE - 1) as f64);
        let i = (x as usize).min(TABLE - 2);
        let f = x - i as f64;
        self.table[i] * (1.0 - f) + self.table[i + 1] * f
    }

    /// Per-cell half vector and solid angle (centre rule), used when `sub == 1`.
    pub(super) fn cell_table(&self, g: &Geom) -> Vec<(DVec3, f64)> {
        let mut v = Vec::with_capacity(g.n * g.n);
        for j in 0..g.n {
            for i in 0..g.n {
                let (p, q) = (g.center(i), g.center(j));
                let h = normal(p, q);
                v.push((h, h.z * h.z * h.z * g.cell * g.cell));
            }
        }
        v
    }

    /// [`Kernel::weight`] from a precomputed cell table (only valid for `sub == 1`).
    pub(super) fn weight_pre(&self, n: DVec3, (h, domega): &(DVec3, f64)) -> f64 {
        self.lobe(n.dot(*h)) * domega * self.inv_z
    }

    /// Mass that a unit point mass with normal `n` puts into cell (i, j): the lobe density
    /// integrated over the cell's solid angle.
    pub(super) fn weight(&self, g: &Geom, n: DVec3, i: usize, j: usize) -> f64 {
        let s = self.sub;
        let h = g.cell / s as f64;
        let p0 = g.origin + i as f64 * g.cell;
        let q0 = g.origin + j as f64 * g.cell;
        let mut acc = 0.0;
        for b in 0..s {
            let q = q0 + (b as f64 + 0.5) * h;
            for a in 0..s {
                let p = p0 + (a as f64 + 0.5) * h;
                let r2 = 1.0 + p * p + q * q;
                let c = 1.0 / r2.sqrt();
                let dot = (-p * n.x - q * n.y + n.z) * c;
                acc += self.lobe(dot) * c * c * c;
            }
        }
        acc * h * h * self.inv_z
    }

    /// Cells (inclusive index box) that can receive mass from normal `n`, for a cap of
    /// `gamma` around it.
    pub(super) fn window(&self, g: &Geom, n: DVec3, gamma: f64) -> (usize, usize, usize, usize) {
        let full = (0, g.n - 1, 0, g.n - 1);
        // Orthonormal frame around n. (`v / |v|`, not `normalize`, which multiplies by the
        // reciprocal and rounds differently.)
        let t = if n.z.abs() < 0.9 { DVec3::Z } else { DVec3::X };
        let e1 = {
            let v = n.cross(t);
            v / v.length()
        };
        let e2 = n.cross(e1);
        let (cg, sg) = (gamma.cos(), gamma.sin());
        let p_c = -n.x / n.z;
        let q_c = -n.y / n.z;
        let (mut lo_p, mut hi_p, mut lo_q, mut hi_q) = (p_c, p_c, q_c, q_c);
        for k in 0..48 {
            let phi = 2.0 * std::f64::consts::PI * k as f64 / 48.0;
            let (s, c) = phi.sin_cos();
            let b = cg * n + sg * (c * e1 + s * e2);
            if b.z < 0.05 {
                return full;
            }
            let (p, q) = (-b.x / b.z, -b.y / b.z);
            lo_p = lo_p.min(p);
            hi_p = hi_p.max(p);
            lo_q = lo_q.min(q);
            hi_q = hi_q.max(q);
        }
        // The 48-gon lies inside the (convex) gnomonic image of the cap: widen by the
        // polygon's sagitta bound and one cell.
        let mp = 0.01 * (hi_p - lo_p) + g.cell;
        let mq = 0.01 * (hi_q - lo_q) + g.cell;
        let idx = |x: f64| ((x - g.origin) / g.cell).floor();
        let clamp = |x: f64| x.clamp(0.0, (g.n - 1) as f64) as usize;
        let (i0, i1) = (idx(lo_p - mp), idx(hi_p + mp));
        let (j0, j1) = (idx(lo_q - mq), idx(hi_q + mq));
        if i1 < 0.0 || j1 < 0.0 || i0 > (g.n - 1) as f64 || j0 > (g.n - 1) as f64 {
            return (1, 0, 1, 0); // empty
        }
        (clamp(i0), clamp(i1), clamp(j0), clamp(j1))
    }
}

/// The lobe width in radians when it makes K non-trivial on this grid, else `None`
/// (identity: the lobe is narrower than a centre cell, whose angular size is ≈ `cell` rad
/// and the largest on the grid; DESIGN.md "deconvolve").
pub(super) fn effective_sigma(g: &SlopeGrid, lobe: Lobe) -> Option<f64> {
    let s = lobe.width_deg.to_radians();
    (s.is_finite() && s >= g.cell() && g.n > 0 && g.mass.len() == g.n * g.n).then_some(s)
}

/// Gather form of K·mfd on the mfd's own grid, built on the fly: each destination cell sums
/// over the sources whose lobe can reach it, in a fixed order (deterministic for any thread
/// count). Mass falling off the grid is lost, so the total can be slightly below the input's.
pub(super) fn apply_exact(mfd: &[f64], g: &Geom, k: &Kernel) -> Vec<f64> {
    let n = g.n;
    // Sources reaching cell d lie within γ_max + (half a cell diagonal, in angle) of its centre.
    let reach = k.gamma_max + g.cell * std::f64::consts::FRAC_1_SQRT_2;
    let cells = k.cell_table(g);
    let mut out = vec![0.0; n * n];
    out.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
        for (i, o) in row.iter_mut().enumerate() {
            let hd = normal(g.center(i), g.center(j));
            let (i0, i1, j0, j1) = k.window(g, hd, reach);
            let mut acc = 0.0;
            for sj in j0..=j1.min(n - 1) {
                for si in i0..=i1.min(n - 1) {
                    let m = mfd[sj * n + si];
                    if m == 0.0 {
                        continue;
                    }
                    let nc = cells[sj * n + si].0;
                    acc += m * if k.sub == 1 {
                        k.weight_pre(nc, &cells[j * n + i])
                    } else {
                        k.weight(g, nc, i, j)
                    };
                }
            }
            *o = acc;
        }
    });
    out
}

/// The aggregate half-angle distribution K·mfd (paper §3.1) on the mfd's grid; the identity
/// when the lobe is narrower than a cell. Not renormalised: mass spread off the grid is lost.
pub fn forward_convolve(mfd: &SlopeGrid, lobe: Lobe) -> SlopeGrid {
    let Some(sigma) = effective_sigma(mfd, lobe) else {
        return mfd.clone();
    };
    let g = Geom::of(mfd);
    let k = Kernel::new(sigma, g.cell);
    SlopeGrid {
        n: mfd.n,
        extent: mfd.extent,
        mass: apply_exact(&mfd.mass, &g, &k),
    }
}

/// K stored by source rows (CSR), only for sources in the support.
pub(super) struct Sparse {
    /// Source cells with mass in the support, in order.
    pub sources: Vec<usize>,
    start: Vec<usize>,
    col: Vec<u32>,
    w: Vec<f64>,
}

pub(super) fn build_sparse(support: &[f64], g: &Geom, k: &Kernel) -> Sparse {
    let n = g.n;
    let sources: Vec<usize> = (0..n * n).filter(|&c| support[c] > 0.0).collect();
    let cells = k.cell_table(g);
    let rows: Vec<Vec<(u32, f64)>> = sources
        .par_iter()
        .map(|&c| {
            let nc = normal(g.center(c % n), g.center(c / n));
            let (i0, i1, j0, j1) = k.window(g, nc, k.gamma_max);
            let mut row = Vec::new();
            for j in j0..=j1.min(n - 1) {
                for i in i0..=i1.min(n - 1) {
                    let w = if k.sub == 1 {
                        k.weight_pre(nc, &cells[j * n + i])
                    } else {
                        k.weight(g, nc, i, j)
                    };
                    if w > 0.0 {
                        row.push(((j * n + i) as u32, w));
                    }
                }
            }
            row
        })
        .collect();
    let mut start = Vec::with_capacity(rows.len() + 1);
    start.push(0);
    let total: usize = rows.iter().map(Vec::len).sum();
    let (mut col, mut w) = (Vec::with_capacity(total), Vec::with_capacity(total));
    for r in rows {
        for (d, x) in r {
            col.push(d);
            w.push(x);
        }
        start.push(col.len());
    }
    Sparse {
        sources,
        start,
        col,
        w,
    }
}

impl Sparse {
    /// K·x for x given on the source list; fixed chunks merged in order.
    pub(super) fn forward(&self, x: &[f64], cells: usize) -> Vec<f64> {
        let per = self.sources.len().div_ceil(CHUNKS).max(1);
        let parts: Vec<Vec<f64>> = (0..self.sources.len().div_ceil(per))
            .into_par_iter()
            .map(|c| {
                let mut out = vec![0.0; cells];
                let end = ((c + 1) * per).min(self.sources.len());
                for (r, &xs) in x.iter().enumerate().take(end).skip(c * per) {
                    if xs == 0.0 {
                        continue;
                    }
                    for e in self.start[r]..self.start[r + 1] {
                        out[self.col[e] as usize] += self.w[e] * xs;
                    }
                }
                out
            })
            .collect();
        let mut out = vec![0.0; cells];
        for p in parts {
            for (o, v) in out.iter_mut().zip(p) {
                *o += v;
            }
        }
        out
    }

    /// (Kᵀ y) restricted to the source list.
    pub(super) fn backward(&self, y: &[f64]) -> Vec<f64> {
        (0..self.sources.len())
            .into_par_iter()
            .map(|r| {
                (self.start[r]..self.start[r + 1])
                    .map(|e| self.w[e] * y[self.col[e] as usize])
                    .sum()
            })
            .collect()
    }
}
