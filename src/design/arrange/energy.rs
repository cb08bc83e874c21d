//! The arrangement energy of paper eq. 1–4 (DESIGN.md "arrange"): from scratch, and its
//! change under a swap in O(1) (or O(w) for a whole row or column), from row and column
//! sums kept current in [`ArrangeState`].

use super::tool_energy::ToolTerm;
use crate::types::SlopeField;

/// Energy weights (paper eq. 3–4).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Weights {
    /// Valley penalty per concave neighbour pair; the paper's 1/2000 halves the valleys
    /// "without noticeable increase in C and I".
    pub w_v: f64,
    /// What the tool leaves at each edge (issue 12; `None`: tool-blind, the paper's E).
    pub tool: Option<ToolTerm>,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            w_v: 1.0 / 2000.0,
            tool: None,
        }
    }
}

impl Weights {
    /// The weighted tool cost of one edge (0 when tool-blind).
    #[inline]
    fn tool_edge(&self, s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64) -> f64 {
        match &self.tool {
            Some(t) => t.edge(s_lo, s_hi, t_lo, t_hi),
            None => 0.0,
        }
    }
}
/// The energy terms of one arrangement.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Energies {
    pub c: f64,
    pub i: f64,
    /// Raw valley count (V = w_V · v_count).
    pub v_count: u64,
    /// Mis-cut width summed over the edges, facet units, the wall foot counted
    /// `wall_weight` times (0 when tool-blind; see `tool_energy`): T, entering E as
    /// `weight · T`.
    pub t: f64,
    pub e: f64,
}

/// Energies of `field` from scratch (DESIGN.md formulas, cyclic indices).
pub fn energies(field: &SlopeField, weights: &Weights) -> Energies {
    let (w, h) = (field.w, field.h);
    let (p, q) = (&field.p, &field.q);
    let mut c = 0.0;
    let mut v_count = 0u64;
    let mut t = 0.0;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let r = y * w + (x + 1) % w;
            let u = ((y + 1) % h) * w + x;
            c += 0.25 * (q[r] - q[i]).powi(2) + 0.25 * (p[u] - p[i]).powi(2);
            v_count += u64::from(p[r] > p[i]) + u64::from(q[u] > q[i]);
            if let Some(tool) = &weights.tool {
                t += tool.weighted_width(p[i], p[r], q[i], q[r])
                    + tool.weighted_width(q[i], q[u], p[i], p[u]);
            }
        }
    }
    let mut isum = 0.0;
    for y in 0..h {
        let s: f64 = p[y * w..(y + 1) * w].iter().sum();
        isum += s * s;
    }
    for x in 0..w {
        let s: f64 = (0..h).map(|y| q[y * w + x]).sum();
        isum += s * s;
    }
    Energies {
        c,
        i: isum,
        v_count,
        t,
        e: total_energy(c, isum, v_count, t, w, h, weights),
    }
}

/// E = (C + w_V·V + w_T·T)/(w·h)² + I/(w+h)⁴.
pub(super) fn total_energy(
    c: f64,
    i: f64,
    v: u64,
    t: f64,
    w: usize,
    h: usize,
    weights: &Weights,
) -> f64 {
    let wh = (w * h) as f64;
    let s = (w + h) as f64;
    let wt = weights.tool.map_or(0.0, |x| x.weight);
    (c + weights.w_v * v as f64 + wt * t) / (wh * wh) + i / s.powi(4)
}
/// An arrangement with the row sums of p and column sums of q kept current, so that
/// [`delta_energy`] is O(1).
#[derive(Clone, Debug)]
pub struct ArrangeState {
    pub field: SlopeField,
    row_p: Vec<f64>,
    col_q: Vec<f64>,
    pub(super) inv_wh2: f64,
    pub(super) inv_s4: f64,
}

impl ArrangeState {
    pub fn new(field: SlopeField) -> Self {
        let (w, h) = (field.w, field.h);
        let row_p = (0..h)
            .map(|y| field.p[y * w..(y + 1) * w].iter().sum())
            .collect();
        let col_q = (0..w)
            .map(|x| (0..h).map(|y| field.q[y * w + x]).sum())
            .collect();
        let wh = (w * h) as f64;
        ArrangeState {
            field,
            row_p,
            col_q,
            inv_wh2: 1.0 / (wh * wh),
            inv_s4: 1.0 / ((w + h) as f64).powi(4),
        }
    }

    /// Swap facets a and b, updating the row/column sums.
    pub fn swap(&mut self, a: usize, b: usize) {
        if a == b {
            return;
        }
        let w = self.field.w;
        let (ya, yb) = (a / w, b / w);
        let (xa, xb) = (a % w, b % w);
        let f = &mut self.field;
        if ya != yb {
            let d = f.p[b] - f.p[a];
            self.row_p[ya] += d;
            self.row_p[yb] -= d;
        }
        if xa != xb {
            let e = f.q[b] - f.q[a];
            self.col_q[xa] += e;
            self.col_q[xb] -= e;
        }
        f.p.swap(a, b);
        f.q.swap(a, b);
    }
}

impl ArrangeState {
    /// Swap whole columns xa and xb (a non-local move: it keeps C_y, V_y and I, and only
    /// reorders the x-neighbourhoods, so V_x can be traded against C_x directly).
    pub fn swap_cols(&mut self, xa: usize, xb: usize) {
        let w = self.field.w;
        for y in 0..self.field.h {
            self.field.p.swap(y * w + xa, y * w + xb);
            self.field.q.swap(y * w + xa, y * w + xb);
        }
        self.col_q.swap(xa, xb);
    }

    /// Swap whole rows ya and yb (keeps C_x, V_x and I).
    pub fn swap_rows(&mut self, ya: usize, yb: usize) {
        let w = self.field.w;
        for x in 0..w {
            self.field.p.swap(ya * w + x, yb * w + x);
            self.field.q.swap(ya * w + x, yb * w + x);
        }
        self.row_p.swap(ya, yb);
    }
}

/// ΔE of swapping columns (`rows == false`) or rows `a` and `b`: O(h) resp. O(w). Only the
/// edges crossing the ≤ 4 affected line boundaries change; I is invariant (sums permute).
pub fn delta_energy_lines(
    state: &ArrangeState,
    weights: &Weights,
    rows: bool,
    a: usize,
    b: usize,
) -> f64 {
    let (dcv, _) = delta_lines(state, weights, rows, a, b);
    dcv * state.inv_wh2
}

pub(super) fn delta_lines(
    state: &ArrangeState,
    weights: &Weights,
    rows: bool,
    a: usize,
    b: usize,
) -> (f64, i64) {
    let f = &state.field;
    let (w, h) = (f.w, f.h);
    if a == b {
        return (0.0, 0);
    }
    // Work in "line" coordinates: lines of length len, count m, across-slope s, along t.
    let (m, len) = if rows { (h, w) } else { (w, h) };
    let map = |l: usize| {
        if l == a {
            b
        } else if l == b {
            a
        } else {
            l
        }
    };
    let at = |line: usize, k: usize| if rows { line * w + k } else { k * w + line };
    // Across the boundary between line l and l+1: columns → x-edges (q: C, p: V);
    // rows → y-edges (p: C, q: V).
    let (cs, vs) = if rows { (&f.p, &f.q) } else { (&f.q, &f.p) };
    let cand = [(a + m - 1) % m, a, (b + m - 1) % m, b];
    let mut dc = 0.0;
    let mut dv = 0i64;
    for k in 0..4 {
        let l = cand[k];
        if cand[..k].contains(&l) {
            continue;
        }
        let l1 = (l + 1) % m;
        let (nl, nl1) = (map(l), map(l1));
        for t in 0..len {
            let (o0, o1) = (at(l, t), at(l1, t));
            let (n0, n1) = (at(nl, t), at(nl1, t));
            let od = cs[o1] - cs[o0];
            let nd = cs[n1] - cs[n0];
            dc += 0.25 * (nd * nd - od * od);
            dv += i64::from(vs[n1] > vs[n0]) - i64::from(vs[o1] > vs[o0]);
            if weights.tool.is_some() {
                dc += weights.tool_edge(vs[n0], vs[n1], cs[n0], cs[n1])
                    - weights.tool_edge(vs[o0], vs[o1], cs[o0], cs[o1]);
            }
        }
    }
    (dc + weights.w_v * dv as f64, dv)
}

/// ΔE of swapping facets `a` and `b` in O(1): the ≤ 8 edges around them (deduplicated, so
/// neighbours, same row/column and wrap-around are counted once) and ≤ 2 row / 2 column sums.
pub fn delta_energy(state: &ArrangeState, weights: &Weights, a: usize, b: usize) -> f64 {
    let (dcv, di, _) = delta_parts(state, weights, a, b);
    dcv * state.inv_wh2 + di * state.inv_s4
}

/// (Δ(C + V + T), ΔI, Δv_count) of a swap.
#[inline]
pub(super) fn delta_parts(
    state: &ArrangeState,
    weights: &Weights,
    a: usize,
    b: usize,
) -> (f64, f64, i64) {
    if a == b {
        return (0.0, 0.0, 0);
    }
    let f = &state.field;
    let w = f.w;
    let n = f.p.len();
    let (p, q) = (&f.p, &f.q);
    let (xa, ya) = (a % w, a / w);
    let (xb, yb) = (b % w, b / w);
    let left = |x: usize, y: usize| y * w + (x + w - 1) % w;
    let down = |i: usize| (i + n - w) % n;
    // x-edges named by their left facet, y-edges by their lower facet.
    let cand_x = [left(xa, ya), a, left(xb, yb), b];
    let cand_y = [down(a), a, down(b), b];
    let (pa, qa, pb, qb) = (p[a], q[a], p[b], q[b]);
    let pv = |i: usize| {
        if i == a {
            pb
        } else if i == b {
            pa
        } else {
            p[i]
        }
    };
    let qv = |i: usize| {
        if i == a {
            qb
        } else if i == b {
            qa
        } else {
            q[i]
        }
    };
    let mut dc = 0.0;
    let mut dv: i64 = 0;
    for k in 0..4 {
        let l = cand_x[k];
        if cand_x[..k].contains(&l) {
            continue;
        }
        let r = (l / w) * w + (l % w + 1) % w;
        let (old_q, new_q) = (q[r] - q[l], qv(r) - qv(l));
        dc += 0.25 * (new_q * new_q - old_q * old_q);
        dv += i64::from(pv(r) > pv(l)) - i64::from(p[r] > p[l]);
        if weights.tool.is_some() {
            dc += weights.tool_edge(pv(l), pv(r), qv(l), qv(r))
                - weights.tool_edge(p[l], p[r], q[l], q[r]);
        }
    }
    for k in 0..4 {
        let d = cand_y[k];
        if cand_y[..k].contains(&d) {
            continue;
        }
        let u = (d + w) % n;
        let (old_p, new_p) = (p[u] - p[d], pv(u) - pv(d));
        dc += 0.25 * (new_p * new_p - old_p * old_p);
        dv += i64::from(qv(u) > qv(d)) - i64::from(q[u] > q[d]);
        if weights.tool.is_some() {
            dc += weights.tool_edge(qv(d), qv(u), pv(d), pv(u))
                - weights.tool_edge(q[d], q[u], p[d], p[u]);
        }
    }
    let mut di = 0.0;
    if ya != yb {
        let d = pb - pa;
        di += 2.0 * d * (state.row_p[ya] - state.row_p[yb]) + 2.0 * d * d;
    }
    if xa != xb {
        let e = qb - qa;
        di += 2.0 * e * (state.col_q[xa] - state.col_q[xb]) + 2.0 * e * e;
    }
    (dc + weights.w_v * dv as f64, di, dv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::arrange::random_arrangement;
    use crate::design::arrange::tests::random_samples;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// SlopeField::idx (signed cyclic indices).
    fn brute(f: &SlopeField, wts: &Weights) -> (f64, f64, u64, f64) {
        let wv = wts.w_v;
        let (w, h) = (f.w as isize, f.h as isize);
        let mut t = 0.0;
        let mut cx = 0.0;
        let mut cy = 0.0;
        let mut vx = 0;
        let mut vy = 0;
        for y in 0..h {
            for x in 0..w {
                cx += (f.q[f.idx(x + 1, y)] - f.q[f.idx(x, y)]).powi(2);
                cy += (f.p[f.idx(x, y + 1)] - f.p[f.idx(x, y)]).powi(2);
                if f.p[f.idx(x + 1, y)] > f.p[f.idx(x, y)] {
                    vx += 1;
                }
                if f.q[f.idx(x, y + 1)] > f.q[f.idx(x, y)] {
                    vy += 1;
                }
                if let Some(tool) = &wts.tool {
                    let (o, r, u) = (f.idx(x, y), f.idx(x + 1, y), f.idx(x, y + 1));
                    // Strip across the edge, foot of the mean step along it, weighted.
                    let sec = &tool.section;
                    let width = |s_lo: f64, s_hi: f64, t_lo: f64, t_hi: f64| {
                        sec.v_strip_width(s_lo, s_hi)
                            + tool.wall_weight * sec.wall_foot_width((t_hi - t_lo) / 4.0)
                    };
                    t += tool.weight * width(f.p[o], f.p[r], f.q[o], f.q[r]);
                    t += tool.weight * width(f.q[o], f.q[u], f.p[o], f.p[u]);
                }
            }
        }
        let mut ix = 0.0;
        for y in 0..h {
            let mut s = 0.0;
            for x in 0..w {
                s += f.p[f.idx(x, y)];
            }
            ix += s * s;
        }
        let mut iy = 0.0;
        for x in 0..w {
            let mut s = 0.0;
            for y in 0..h {
                s += f.q[f.idx(x, y)];
            }
            iy += s * s;
        }
        let c = (cx + cy) / 4.0;
        let i = ix + iy;
        let v = vx + vy;
        let e = (c + wv * v as f64 + t) / ((w * h) as f64).powi(2) + i / ((w + h) as f64).powi(4);
        (c, i, v, e)
    }

    /// Weights with the valley weight `w_v` and tool `kind`: 0 blind, 1 a cone, 2 a ball.
    fn with_tool(w_v: f64, kind: u32) -> Weights {
        use crate::design::arrange::tool_energy::{ToolSection, ToolTerm};
        let section = match kind {
            0 => return Weights { w_v, tool: None },
            1 => ToolSection::Cone {
                tip_radius: 0.05,
                flank_slope: 2.9,
            },
            _ => ToolSection::Ball { radius: 0.2 },
        };
        Weights {
            w_v,
            tool: Some(ToolTerm {
                weight: 0.03,
                wall_weight: 2.5,
                section,
            }),
        }
    }

    #[test]
    fn energies_match_brute_force() {
        for (w, h) in [(5, 4), (1, 3), (2, 2), (7, 1), (6, 6)] {
            let s = random_samples(w * h, (w * 10 + h) as u64);
            let f = random_arrangement(&s, w, h, 3);
            let wts = with_tool(0.37, 1);
            let en = energies(&f, &wts);
            let (c, i, v, e) = brute(&f, &wts);
            assert!((en.c - c).abs() < 1e-12 * c.max(1.0));
            assert!((en.i - i).abs() < 1e-12 * i.max(1.0));
            assert_eq!(en.v_count, v);
            assert!((en.e - e).abs() < 1e-12 * e.abs().max(1e-12), "{w}x{h}");
        }
    }

    #[test]
    fn delta_matches_full_recomputation() {
        let mut rng = Pcg64::seed_from_u64(99);
        for ((w, h), kind) in [(6, 5), (2, 3), (3, 2), (1, 4), (4, 1), (2, 2), (9, 9)]
            .into_iter()
            .flat_map(|d| [(d, 0), (d, 1), (d, 2)])
        {
            let wts = with_tool(0.05, kind);
            let s = random_samples(w * h, (w * 7 + h) as u64);
            let mut st = ArrangeState::new(random_arrangement(&s, w, h, 1));
            let n = w * h;
            let mut cases: Vec<(usize, usize)> = Vec::new();
            // Explicit neighbour, same-row, same-column and wrap-around pairs.
            for a in 0..n {
                let (x, y) = (a % w, a / w);
                cases.push((a, y * w + (x + 1) % w));
                cases.push((a, ((y + 1) % h) * w + x));
                cases.push((a, y * w + (x + w - 1) % w));
                cases.push((a, ((y + h - 1) % h) * w + x));
                cases.push((a, y * w + (x + 2) % w));
            }
            for _ in 0..200 {
                cases.push((rng.gen_range(0..n), rng.gen_range(0..n)));
            }
            for (a, b) in cases {
                let before = brute(&st.field, &wts).3;
                let de = delta_energy(&st, &wts, a, b);
                let dv = delta_parts(&st, &wts, a, b).2;
                let v0 = brute(&st.field, &wts).2 as i64;
                st.swap(a, b);
                let after = brute(&st.field, &wts).3;
                assert_eq!(dv, brute(&st.field, &wts).2 as i64 - v0);
                let exact = after - before;
                assert!(
                    (de - exact).abs() <= 1e-12 * before.abs().max(after.abs()),
                    "{w}x{h} swap {a},{b}: {de} vs {exact}"
                );
                // Row/column sums stay consistent with the field.
                let fresh = ArrangeState::new(st.field.clone());
                for (r1, r2) in st.row_p.iter().zip(&fresh.row_p) {
                    assert!((r1 - r2).abs() < 1e-12);
                }
                for (c1, c2) in st.col_q.iter().zip(&fresh.col_q) {
                    assert!((c1 - c2).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn line_delta_matches_full_recomputation() {
        let mut rng = Pcg64::seed_from_u64(17);
        for ((w, h), kind) in [(6, 5), (2, 3), (3, 2), (1, 4), (4, 1), (2, 2)]
            .into_iter()
            .flat_map(|d| [(d, 0), (d, 1), (d, 2)])
        {
            let wts = with_tool(0.05, kind);
            let s = random_samples(w * h, (w * 3 + h) as u64);
            let mut st = ArrangeState::new(random_arrangement(&s, w, h, 2));
            for _ in 0..60 {
                let rows = rng.gen::<bool>();
                let m = if rows { h } else { w };
                let (a, b) = (rng.gen_range(0..m), rng.gen_range(0..m));
                let before = brute(&st.field, &wts);
                let de = delta_energy_lines(&st, &wts, rows, a, b);
                let dv = delta_lines(&st, &wts, rows, a, b).1;
                if rows {
                    st.swap_rows(a, b);
                } else {
                    st.swap_cols(a, b);
                }
                let after = brute(&st.field, &wts);
                let tol = 1e-12 * before.3.abs().max(after.3.abs());
                assert!(
                    (de - (after.3 - before.3)).abs() <= tol,
                    "{w}x{h} {rows} {a} {b}"
                );
                assert_eq!(dv, after.2 as i64 - before.2 as i64);
                let fresh = ArrangeState::new(st.field.clone());
                assert_eq!(st.row_p.len(), fresh.row_p.len());
                for (r1, r2) in st.row_p.iter().zip(&fresh.row_p) {
                    assert!((r1 - r2).abs() < 1e-12);
                }
                for (c1, c2) in st.col_q.iter().zip(&fresh.col_q) {
                    assert!((c1 - c2).abs() < 1e-12);
                }
            }
        }
    }
}
