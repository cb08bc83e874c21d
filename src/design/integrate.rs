//! Facet heights from an arranged slope field (paper §3.3 "Integration", eq. 5–6;
//! DESIGN.md "integrate"), and the discontinuity metrics of the resulting surface.
//!
//! All solvers work in facet units (facet size 1, heights in facet widths) on the cyclic
//! w×h grid and scale to mm at the end. The free constant is fixed by min centre height = 0.

use crate::types::{FacetField, SlopeField};
use rustfft::num_complex::Complex64;
use rustfft::FftPlanner;

mod depth;
pub use depth::{fit_depth, fit_depth_by, DepthError, EdgeCost, WallArea};

/// How facet centre heights are found from the slopes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum IntegrateMethod {
    /// Exact least squares of the edge-midpoint mismatch (DESIGN.md), solved by a 2-D FFT.
    LeastSquares,
    /// The paper's eq. 5–6: Poisson equation with the 1/4, 1/2, 1/4 smoothed gradient.
    Poisson,
    /// Minimise A_v itself (∫|Δz| over all edges) by iteratively reweighted least squares,
    /// starting from the least-squares heights. Never worse than `LeastSquares` in A_v
    /// (majorise–minimise descent), hence the default.
    #[default]
    L1,
}

/// Facet centre heights (mm) for `field`, lowest centre at 0.
///
/// Degenerate input (empty field, mismatched lengths) yields an empty/zero field rather
/// than a panic; callers validate shapes upstream.
pub fn integrate(field: &SlopeField, facet_size_mm: f64, method: IntegrateMethod) -> FacetField {
    let (w, h) = (field.w, field.h);
    let n = w * h;
    let ok = n > 0 && field.p.len() == n && field.q.len() == n;
    let mut z = if !ok {
        vec![0.0; n]
    } else {
        match method {
            IntegrateMethod::LeastSquares => least_squares(field),
            IntegrateMethod::Poisson => poisson(field),
            IntegrateMethod::L1 => l1_heights(field, 30),
        }
    };
    let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
    for v in &mut z {
        *v = if zmin.is_finite() {
            (*v - zmin) * facet_size_mm
        } else {
            0.0
        };
    }
    let (p, q) = if ok {
        (field.p.clone(), field.q.clone())
    } else {
        (vec![0.0; n], vec![0.0; n])
    };
    FacetField {
        w,
        h,
        facet_size_mm,
        p,
        q,
        z_mm: z,
    }
}

/// Solve the periodic equation (−Δ) z = rhs exactly (Σ rhs must be 0; mean z = 0).
/// −Δ is the 5-point negative Laplacian, eigenvalues 4 − 2cos(2πk/w) − 2cos(2πl/h).
///
/// The right-hand side is real, so its spectrum is Hermitian: only the columns
/// k = 0..=w/2 are transformed along y (forward and back); the others follow as
/// d[l][w − k] = conj d[l][k] before the inverse row transform. All rows (or columns) go
/// through rustfft in one call with one scratch buffer, columns transposed to be
/// contiguous (issue 14: at 300×300 this is what a NumPy rfft2 solve is measured against).
fn solve_neg_laplacian(rhs: &[f64], w: usize, h: usize) -> Vec<f64> {
    let zero = Complex64::new(0.0, 0.0);
    let mut planner = FftPlanner::<f64>::new();
    let (fx, ix) = (planner.plan_fft_forward(w), planner.plan_fft_inverse(w));
    let (fy, iy) = (planner.plan_fft_forward(h), planner.plan_fft_inverse(h));
    let scratch_len = [&fx, &ix, &fy, &iy]
        .iter()
        .map(|f| f.get_inplace_scratch_len())
        .max()
        .unwrap_or(0);
    let mut scratch = vec![zero; scratch_len];
    let mut d: Vec<Complex64> = rhs.iter().map(|&r| Complex64::new(r, 0.0)).collect();
    fx.process_with_scratch(&mut d, &mut scratch);
    // Columns 0..=w/2, transposed: t[k·h + l] = d[l·w + k].
    let kc = w / 2 + 1;
    let mut t = vec![zero; kc * h];
    for (l, row) in d.chunks_exact(w).enumerate() {
        for (k, &v) in row[..kc].iter().enumerate() {
            t[k * h + l] = v;
        }
    }
    fy.process_with_scratch(&mut t, &mut scratch);
    let tau = std::f64::consts::TAU;
    let ly: Vec<f64> = (0..h)
        .map(|l| 2.0 - 2.0 * (tau * l as f64 / h as f64).cos())
        .collect();
    for (k, col) in t.chunks_exact_mut(h).enumerate() {
        let lx = 2.0 - 2.0 * (tau * k as f64 / w as f64).cos();
        for (v, &lyl) in col.iter_mut().zip(&ly) {
            let lam = lx + lyl;
            *v = if lam > 1e-12 { *v / lam } else { zero };
        }
    }
    iy.process_with_scratch(&mut t, &mut scratch);
    for (l, row) in d.chunks_exact_mut(w).enumerate() {
        for k in 0..w {
            row[k] = if k < kc {
                t[k * h + l]
            } else {
                t[(w - k) * h + l].conj()
            };
        }
    }
    ix.process_with_scratch(&mut d, &mut scratch);
    let s = 1.0 / (w * h) as f64;
    d.iter().map(|c| c.re * s).collect()
}

/// Cyclic neighbours of index i on a ring of n (no division in the inner loops).
#[inline]
fn prev(i: usize, n: usize) -> usize {
    if i == 0 {
        n - 1
    } else {
        i - 1
    }
}

#[inline]
fn next(i: usize, n: usize) -> usize {
    if i + 1 == n {
        0
    } else {
        i + 1
    }
}

/// Edge target differences: x-edge (x,y)→(x+1,y) wants z(x+1) − z(x) = (p(x)+p(x+1))/2,
/// the value making the two planes meet at the edge midpoint; likewise in y.
pub(super) fn edge_targets(field: &SlopeField) -> (Vec<f64>, Vec<f64>) {
    let (w, h) = (field.w, field.h);
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let ix = y * w + next(x, w);
            let iy = next(y, h) * w + x;
            gx[i] = 0.5 * (field.p[i] + field.p[ix]);
            gy[i] = 0.5 * (field.q[i] + field.q[iy]);
        }
    }
    (gx, gy)
}

/// Negative divergence of edge targets: the normal-equation right-hand side
/// rhs(x) = g(x−1) − g(x) summed over both directions.
fn neg_div(gx: &[f64], gy: &[f64], w: usize, h: usize) -> Vec<f64> {
    let mut r = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let il = y * w + prev(x, w);
            let id = prev(y, h) * w + x;
            r[i] = gx[il] - gx[i] + gy[id] - gy[i];
        }
    }
    r
}

/// Least squares of the edge-midpoint mismatch: normal equations are a periodic Poisson
/// problem −Δz = −div g with edge gradients g, circulant, solved exactly by FFT.
fn least_squares(field: &SlopeField) -> Vec<f64> {
    let (gx, gy) = edge_targets(field);
    solve_neg_laplacian(&neg_div(&gx, &gy, field.w, field.h), field.w, field.h)
}

/// Paper eq. 5–6: g_x(x) = ¼p(x−1) + ½p(x) + ¼p(x+1) at facet centres, div g by central
/// differences, ∇²z by the 5-point stencil. (The paper leaves the stencils open; central
/// differences keep the scheme symmetric. In Fourier terms this is the least-squares
/// solution low-passed by (1 + cos θ)/2 per axis.)
fn poisson(field: &SlopeField) -> Vec<f64> {
    let (w, h) = (field.w, field.h);
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    for y in 0..h {
        let (yd, yu) = (prev(y, h) * w, next(y, h) * w);
        for x in 0..w {
            let i = y * w + x;
            let (xl, xr) = (y * w + prev(x, w), y * w + next(x, w));
            gx[i] = 0.25 * field.p[xl] + 0.5 * field.p[i] + 0.25 * field.p[xr];
            gy[i] = 0.25 * field.q[yd + x] + 0.5 * field.q[i] + 0.25 * field.q[yu + x];
        }
    }
    let mut rhs = vec![0.0; w * h];
    for y in 0..h {
        let (yd, yu) = (prev(y, h) * w, next(y, h) * w);
        for x in 0..w {
            let (xl, xr) = (y * w + prev(x, w), y * w + next(x, w));
            let div = 0.5 * (gx[xr] - gx[xl]) + 0.5 * (gy[yu + x] - gy[yd + x]);
            rhs[y * w + x] = -div;
        }
    }
    solve_neg_laplacian(&rhs, w, h)
}

/// ∫_{−½}^{½} |a + b t| dt, exactly: |a| when the line does not cross zero on the edge,
/// (a² + b²/4)/|b| when it does.
pub(crate) fn abs_linear_integral(a: f64, b: f64) -> f64 {
    let ab = b.abs();
    if a.abs() >= 0.5 * ab {
        a.abs()
    } else {
        (a * a + 0.25 * b * b) / ab
    }
}

/// L1 (A_v-minimising) heights by majorise–minimise IRLS. Each edge cost f(a) =
/// ∫|a + bt| is convex with f'(a)/a non-increasing in |a|, so the quadratic with weight
/// 1/(2·max(|a₀|, |b|/2)) majorises it at the current a₀; every weighted least-squares
/// step (preconditioned CG, warm-started) therefore does not increase A_v.
fn l1_heights(field: &SlopeField, outer: usize) -> Vec<f64> {
    let (w, h) = (field.w, field.h);
    let (gx, gy) = edge_targets(field);
    let (mut wx, mut wy) = (vec![0.0; w * h], vec![0.0; w * h]);
    descend(
        least_squares(field),
        outer,
        |z| edge_l1_cost(field, z),
        |z| {
            reweight_edges(field, z, &gx, &gy, &mut wx, &mut wy, |m| 1.0 / (2.0 * m));
            weighted_cg(z, &wx, &wy, &gx, &gy, w, h, 200)
        },
    )
}

/// A_v times the facet count (facet units): Σ over every edge of ∫|Δz| along it, exactly
/// as `surface_metrics` measures it. The cost the L1 solves (free and depth-bounded)
/// descend on.
pub(super) fn edge_l1_cost(field: &SlopeField, z: &[f64]) -> f64 {
    let (w, h) = (field.w, field.h);
    let (gx, gy) = edge_targets(field);
    let mut s = 0.0;
    for y in 0..h {
        let up_row = if y + 1 == h { 0 } else { (y + 1) * w };
        for x in 0..w {
            let i = y * w + x;
            let r = if x + 1 == w { y * w } else { i + 1 };
            let u = up_row + x;
            s += abs_linear_integral(z[r] - z[i] - gx[i], field.q[r] - field.q[i]);
            s += abs_linear_integral(z[u] - z[i] - gy[i], field.p[u] - field.p[i]);
        }
    }
    s
}

/// The weights of every edge's majorising quadratic at heights `z`: `wx[i]` (edge i → right)
/// and `wy[i]` (i → up) are `weight(m)` with m the edge's jump size, the larger of its
/// midpoint mismatch and half its change along the edge, floored at 1e-6 (a jump below it
/// weighs as if it were that tall). L1 takes 1/(2m); `ramp_walls` φ'(m)/(2m).
pub(super) fn reweight_edges(
    field: &SlopeField,
    z: &[f64],
    gx: &[f64],
    gy: &[f64],
    wx: &mut [f64],
    wy: &mut [f64],
    weight: impl Fn(f64) -> f64,
) {
    const FLOOR: f64 = 1e-6;
    let (w, n) = (field.w, field.w * field.h);
    for i in 0..n {
        let r = if (i + 1) % w == 0 { i + 1 - w } else { i + 1 };
        let u = if i + w >= n { i + w - n } else { i + w };
        let mx = (z[r] - z[i] - gx[i])
            .abs()
            .max(0.5 * (field.q[r] - field.q[i]).abs())
            .max(FLOOR);
        let my = (z[u] - z[i] - gy[i])
            .abs()
            .max(0.5 * (field.p[u] - field.p[i]).abs())
            .max(FLOOR);
        wx[i] = weight(mx);
        wy[i] = weight(my);
    }
}

/// Majorise–minimise driver of the L1 solves: from `z`, at most `outer` times take
/// `step` (reweight, then lower the weighted least squares) and keep the best heights by
/// `cost`; stop at the first step that does not lower it, or lowers it by less than 1e-9
/// relative.
pub(super) fn descend(
    mut z: Vec<f64>,
    outer: usize,
    cost: impl Fn(&[f64]) -> f64,
    mut step: impl FnMut(&[f64]) -> Vec<f64>,
) -> Vec<f64> {
    let mut best = cost(&z);
    let mut best_z = z.clone();
    for _ in 0..outer {
        z = step(&z);
        let c = cost(&z);
        if c < best {
            let gain = best - c;
            best = c;
            best_z.clone_from(&z);
            if gain < 1e-9 * best.max(1e-300) {
                break;
            }
        } else {
            break;
        }
    }
    best_z
}

/// Minimise Σ wx(zr − z − gx)² + Σ wy(zu − z − gy)² by Jacobi-preconditioned CG on the
/// (singular, consistent) normal equations, warm-started at `z0`, keeping the mean fixed.
#[allow(clippy::too_many_arguments)]
pub(super) fn weighted_cg(
    z0: &[f64],
    wx: &[f64],
    wy: &[f64],
    gx: &[f64],
    gy: &[f64],
    w: usize,
    h: usize,
    iters: usize,
) -> Vec<f64> {
    let n = w * h;
    let right = |i: usize| (i / w) * w + (i % w + 1) % w;
    let up = |i: usize| (i + w) % n;
    // Normal equations A z = b: each edge (i → j, weight ω, target g) adds ω(z_j − z_i) to
    // (Az)_j and subtracts it from (Az)_i; b gets +ωg at j and −ωg at i. A is PSD.
    // Row by row with the wrap taken out of the inner loop (no division per edge): the
    // same edges in the same order as `for i in 0..n`, so the same sums to the last bit.
    let apply = |v: &[f64], out: &mut [f64]| {
        out.iter_mut().for_each(|o| *o = 0.0);
        for y in 0..h {
            let row = y * w;
            let up_row = if y + 1 == h { 0 } else { row + w };
            for x in 0..w {
                let i = row + x;
                let r = if x + 1 == w { row } else { i + 1 };
                let u = up_row + x;
                let dx = wx[i] * (v[r] - v[i]);
                out[r] += dx;
                out[i] -= dx;
                let dy = wy[i] * (v[u] - v[i]);
                out[u] += dy;
                out[i] -= dy;
            }
        }
    };
    let mut b = vec![0.0; n];
    let mut diag = vec![0.0; n];
    for i in 0..n {
        let (r, u) = (right(i), up(i));
        b[r] += wx[i] * gx[i];
        b[i] -= wx[i] * gx[i];
        b[u] += wy[i] * gy[i];
        b[i] -= wy[i] * gy[i];
        diag[i] += wx[i] + wy[i];
        diag[r] += wx[i];
        diag[u] += wy[i];
    }
    let mut z = z0.to_vec();
    let mut az = vec![0.0; n];
    apply(&z, &mut az);
    let mut r: Vec<f64> = (0..n).map(|i| b[i] - az[i]).collect();
    let bnorm = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
    let mut zr: Vec<f64> = (0..n).map(|i| r[i] / diag[i].max(1e-300)).collect();
    let mut d = zr.clone();
    let mut rz: f64 = (0..n).map(|i| r[i] * zr[i]).sum();
    let mut ad = vec![0.0; n];
    for _ in 0..iters {
        let rn = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if rn <= 1e-12 * bnorm {
            break;
        }
        apply(&d, &mut ad);
        let dad: f64 = (0..n).map(|i| d[i] * ad[i]).sum();
        if dad <= 0.0 || !dad.is_finite() {
            break;
        }
        let alpha = rz / dad;
        for i in 0..n {
            z[i] += alpha * d[i];
            r[i] -= alpha * ad[i];
        }
        for i in 0..n {
            zr[i] = r[i] / diag[i].max(1e-300);
        }
        let rz_new: f64 = (0..n).map(|i| r[i] * zr[i]).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            d[i] = zr[i] + beta * d[i];
        }
    }
    z
}

/// Discontinuity and valley figures of a designed surface (DESIGN.md "integrate").
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SurfaceMetrics {
    /// Vertical wall area ∫|Δz| over every edge, per unit tile area, facet units.
    pub a_v: f64,
    /// Raw valley count of DESIGN.md: #{p(x+1,y) > p(x,y)} + #{q(x,y+1) > q(x,y)}.
    pub v_count: u64,
    /// Largest |Δz| anywhere on an edge, mm.
    pub max_step_mm: f64,
    /// `top_mm − bottom_mm` of the facet field.
    pub depth_mm: f64,
    /// Edges where the cross-section through the edge midpoint has a local minimum at the
    /// edge: both facets rise above the edge's lower side (a pit the tool tip cannot
    /// enter sharply).
    pub valley_count: u64,
    /// Deepest such valley, measured from its lower rim down to the edge bottom, mm.
    pub valley_depth_mm: f64,
}

/// Metrics of `facets` (heights read in mm, converted to facet units internally).
pub fn surface_metrics(facets: &FacetField) -> SurfaceMetrics {
    let (w, h) = (facets.w, facets.h);
    let n = w * h;
    let s = facets.facet_size_mm;
    if n == 0 || facets.p.len() != n || facets.q.len() != n || facets.z_mm.len() != n || s <= 0.0 {
        return SurfaceMetrics {
            a_v: 0.0,
            v_count: 0,
            max_step_mm: 0.0,
            depth_mm: 0.0,
            valley_count: 0,
            valley_depth_mm: 0.0,
        };
    }
    let z: Vec<f64> = facets.z_mm.iter().map(|v| v / s).collect();
    let (p, q) = (&facets.p, &facets.q);
    let mut area = 0.0;
    let mut v_count = 0u64;
    let mut max_step = 0.0f64;
    let mut valley_count = 0u64;
    let mut valley_depth = 0.0f64;
    // One edge: `lo`/`hi` facet in the crossing direction, `s_lo`/`s_hi` their slopes across
    // the edge, `t_lo`/`t_hi` their slopes along it.
    let mut edge = |lo: usize, hi: usize, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64| {
        let a = (z[hi] - 0.5 * s_hi) - (z[lo] + 0.5 * s_lo);
        let b = t_hi - t_lo;
        area += abs_linear_integral(a, b);
        max_step = max_step.max((a - 0.5 * b).abs()).max((a + 0.5 * b).abs());
        if s_hi > s_lo {
            v_count += 1;
        }
        let l_edge = z[lo] + 0.5 * s_lo;
        let l_far = z[lo] - 0.5 * s_lo;
        let r_edge = z[hi] - 0.5 * s_hi;
        let r_far = z[hi] + 0.5 * s_hi;
        let bottom = l_edge.min(r_edge);
        let rim = l_edge.max(l_far).min(r_edge.max(r_far));
        if rim > bottom + 1e-12 && l_edge.max(l_far) > bottom + 1e-12 {
            valley_count += 1;
            valley_depth = valley_depth.max(rim - bottom);
        }
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let r = y * w + (x + 1) % w;
            let u = ((y + 1) % h) * w + x;
            edge(i, r, p[i], p[r], q[i], q[r]);
            edge(i, u, q[i], q[u], p[i], p[u]);
        }
    }
    SurfaceMetrics {
        a_v: area / n as f64,
        v_count,
        max_step_mm: max_step * s,
        depth_mm: facets.top_mm() - facets.bottom_mm(),
        valley_count,
        valley_depth_mm: valley_depth * s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    fn random_field(w: usize, h: usize, seed: u64) -> SlopeField {
        let mut rng = Pcg64::seed_from_u64(seed);
        let mut p: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-0.3..0.3)).collect();
        let mut q: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-0.3..0.3)).collect();
        let (mp, mq) = (
            p.iter().sum::<f64>() / p.len() as f64,
            q.iter().sum::<f64>() / q.len() as f64,
        );
        p.iter_mut().for_each(|v| *v -= mp);
        q.iter_mut().for_each(|v| *v -= mq);
        SlopeField { w, h, p, q }
    }

    /// Sum of squared edge-midpoint mismatches, written edge by edge from the definition.
    fn ls_cost(f: &SlopeField, z: &[f64]) -> f64 {
        let mut c = 0.0;
        for y in 0..f.h as isize {
            for x in 0..f.w as isize {
                let i = f.idx(x, y);
                let r = f.idx(x + 1, y);
                let u = f.idx(x, y + 1);
                let ex = (z[r] - f.p[r] / 2.0) - (z[i] + f.p[i] / 2.0);
                let ey = (z[u] - f.q[u] / 2.0) - (z[i] + f.q[i] / 2.0);
                c += ex * ex + ey * ey;
            }
        }
        c
    }

    /// Dense Gaussian elimination of the LS normal equations with z(0) pinned.
    fn dense_ls(f: &SlopeField) -> Vec<f64> {
        let n = f.w * f.h;
        let mut a = vec![vec![0.0; n + 1]; n];
        for y in 0..f.h as isize {
            for x in 0..f.w as isize {
                let i = f.idx(x, y);
                for (j, g) in [
                    (f.idx(x + 1, y), (f.p[i] + f.p[f.idx(x + 1, y)]) / 2.0),
                    (f.idx(x, y + 1), (f.q[i] + f.q[f.idx(x, y + 1)]) / 2.0),
                ] {
                    // residual z_j − z_i − g
                    a[i][i] += 1.0;
                    a[j][j] += 1.0;
                    a[i][j] -= 1.0;
                    a[j][i] -= 1.0;
                    a[j][n] += g;
                    a[i][n] -= g;
                }
            }
        }
        // pin z0 = 0
        a[0].iter_mut().for_each(|v| *v = 0.0);
        a[0][0] = 1.0;
        for col in 0..n {
            let piv = (col..n)
                .max_by(|&r1, &r2| a[r1][col].abs().total_cmp(&a[r2][col].abs()))
                .unwrap();
            a.swap(col, piv);
            for r in 0..n {
                if r != col {
                    let f = a[r][col] / a[col][col];
                    if f != 0.0 {
                        let pivot_row = a[col].clone();
                        for (v, pv) in a[r][col..].iter_mut().zip(&pivot_row[col..]) {
                            *v -= f * pv;
                        }
                    }
                }
            }
        }
        (0..n).map(|i| a[i][n] / a[i][i]).collect()
    }

    #[test]
    fn least_squares_matches_dense_solve() {
        for (w, h, seed) in [(5, 4, 1), (6, 6, 2), (3, 7, 3)] {
            let f = random_field(w, h, seed);
            let fft = least_squares(&f);
            let dense = dense_ls(&f);
            let d0 = fft[0] - dense[0];
            for i in 0..w * h {
                assert!((fft[i] - d0 - dense[i]).abs() < 1e-10, "{w}x{h} i={i}");
            }
            // And it is a minimum: perturbing any height raises the cost.
            let c = ls_cost(&f, &fft);
            let mut z = fft.clone();
            z[2] += 1e-3;
            assert!(ls_cost(&f, &z) > c);
        }
    }

    /// The half-spectrum FFT solve inverts the 5-point stencil exactly, on odd and even,
    /// non-square and degenerate (one-column, one-row) grids: −Δz = rhs − mean(rhs).
    #[test]
    fn neg_laplacian_solve_inverts_the_stencil() {
        let mut rng = Pcg64::seed_from_u64(14);
        for (w, h) in [(7, 4), (8, 9), (1, 5), (6, 1), (31, 18), (300, 7)] {
            let rhs: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let mean = rhs.iter().sum::<f64>() / (w * h) as f64;
            let z = solve_neg_laplacian(&rhs, w, h);
            let zmean = z.iter().sum::<f64>() / (w * h) as f64;
            assert!(zmean.abs() < 1e-12, "{w}×{h}: mean z {zmean}");
            for y in 0..h {
                for x in 0..w {
                    let at = |x: usize, y: usize| z[y * w + x];
                    let lap = 4.0 * at(x, y)
                        - at(prev(x, w), y)
                        - at(next(x, w), y)
                        - at(x, prev(y, h))
                        - at(x, next(y, h));
                    let want = rhs[y * w + x] - mean;
                    assert!(
                        (lap - want).abs() < 1e-9,
                        "{w}×{h} ({x}, {y}): {lap} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn integrable_field_is_reconstructed_exactly() {
        // Planes of a C0 surface with alternating slopes: LS cost 0, A_v 0.
        let (w, h) = (4, 2);
        let p = vec![0.2, -0.2, 0.2, -0.2, 0.2, -0.2, 0.2, -0.2];
        let q = vec![0.0; 8];
        let f = SlopeField { w, h, p, q };
        for m in [IntegrateMethod::LeastSquares, IntegrateMethod::L1] {
            let ff = integrate(&f, 2.0, m);
            let sm = surface_metrics(&ff);
            assert!(sm.a_v < 1e-9, "{m:?} {}", sm.a_v);
        }
    }

    #[test]
    fn abs_linear_integral_matches_quadrature() {
        let mut rng = Pcg64::seed_from_u64(7);
        for _ in 0..200 {
            let a: f64 = rng.gen_range(-1.0..1.0);
            let b: f64 = rng.gen_range(-3.0..3.0);
            let m = 20000;
            let num: f64 = (0..m)
                .map(|k| (a + b * (-0.5 + (k as f64 + 0.5) / m as f64)).abs())
                .sum::<f64>()
                / m as f64;
            assert!((abs_linear_integral(a, b) - num).abs() < 1e-6, "{a} {b}");
        }
    }

    #[test]
    fn a_v_matches_numeric_integration_of_the_surface() {
        let f = random_field(5, 4, 11);
        let ff = integrate(&f, 0.5, IntegrateMethod::LeastSquares);
        let sm = surface_metrics(&ff);
        // Numerically sample height jumps along every edge of the actual planes.
        let s = ff.facet_size_mm;
        let m = 4000;
        let mut area = 0.0;
        for y in 0..ff.h {
            for x in 0..ff.w {
                let i = y * ff.w + x;
                let r = y * ff.w + (x + 1) % ff.w;
                let u = ((y + 1) % ff.h) * ff.w + x;
                for k in 0..m {
                    let t = (k as f64 + 0.5) / m as f64;
                    let xe = (x + 1) as f64 * s;
                    let ye = (y as f64 + t) * s;
                    // facet r's plane evaluated at its own left edge (shift by tile for wrap)
                    let xr = if x + 1 == ff.w { 0.0 } else { xe };
                    let dz = ff.plane_height(r, xr, ye) - ff.plane_height(i, xe, ye);
                    area += dz.abs() * s / m as f64;
                    let yu_e = (y + 1) as f64 * s;
                    let xu = (x as f64 + t) * s;
                    let yu = if y + 1 == ff.h { 0.0 } else { yu_e };
                    let dz = ff.plane_height(u, xu, yu) - ff.plane_height(i, xu, yu_e);
                    area += dz.abs() * s / m as f64;
                }
            }
        }
        let tile = (ff.w * ff.h) as f64 * s * s;
        assert!(
            (sm.a_v - area / tile).abs() < 1e-6,
            "{} {}",
            sm.a_v,
            area / tile
        );
    }

    #[test]
    fn l1_never_worse_than_least_squares() {
        for seed in 0..4 {
            let f = random_field(8, 7, 100 + seed);
            let ls = surface_metrics(&integrate(&f, 1.0, IntegrateMethod::LeastSquares));
            let l1 = surface_metrics(&integrate(&f, 1.0, IntegrateMethod::L1));
            assert!(l1.a_v <= ls.a_v + 1e-12, "{} {}", l1.a_v, ls.a_v);
            // On random fields the L1 optimum is strictly better than least squares.
            assert!(l1.a_v < 0.99 * ls.a_v, "{} {}", l1.a_v, ls.a_v);
        }
    }

    #[test]
    fn weighted_cg_with_unit_weights_is_least_squares() {
        let f = random_field(6, 5, 31);
        let (gx, gy) = edge_targets(&f);
        let ones = vec![1.0; 30];
        let z = weighted_cg(&[0.0; 30], &ones, &ones, &gx, &gy, 6, 5, 500);
        let ls = least_squares(&f);
        let d0 = z[0] - ls[0];
        for i in 0..30 {
            assert!((z[i] - d0 - ls[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn poisson_is_smoothed_least_squares() {
        // In Fourier terms, Poisson = LS low-passed by (1+cosθx)/2 along x for p-only fields.
        let mut f = random_field(8, 1, 5);
        f.q.iter_mut().for_each(|v| *v = 0.0);
        let ls = least_squares(&f);
        let po = poisson(&f);
        // Apply ¼,½,¼ to ls heights, compare (both zero-mean).
        let w = f.w;
        for x in 0..w {
            let sm = 0.25 * ls[(x + w - 1) % w] + 0.5 * ls[x] + 0.25 * ls[(x + 1) % w];
            assert!((sm - po[x]).abs() < 1e-10);
        }
    }

    #[test]
    fn metrics_count_valleys_and_steps() {
        let f = random_field(6, 5, 21);
        let ff = integrate(&f, 2.0, IntegrateMethod::LeastSquares);
        let sm = surface_metrics(&ff);
        let mut v = 0;
        for y in 0..5isize {
            for x in 0..6isize {
                if f.p[f.idx(x + 1, y)] > f.p[f.idx(x, y)] {
                    v += 1;
                }
                if f.q[f.idx(x, y + 1)] > f.q[f.idx(x, y)] {
                    v += 1;
                }
            }
        }
        assert_eq!(sm.v_count, v);
        assert!(sm.max_step_mm > 0.0 && sm.depth_mm > 0.0);
        assert!(sm.valley_count <= 60);
        let zmin = ff.z_mm.iter().cloned().fold(f64::INFINITY, f64::min);
        assert_eq!(zmin, 0.0);
    }

    #[test]
    #[ignore]
    fn timing_integrate() {
        for n in [30usize, 100, 300] {
            let f = random_field(n, n, 3);
            for m in [
                IntegrateMethod::LeastSquares,
                IntegrateMethod::Poisson,
                IntegrateMethod::L1,
            ] {
                let t = std::time::Instant::now();
                let ff = integrate(&f, 1.0, m);
                let secs = t.elapsed().as_secs_f64();
                let sm = surface_metrics(&ff);
                println!("{n}x{n} {m:?}: {secs:.4} s, A_v {:.4}", sm.a_v);
            }
        }
    }
}
