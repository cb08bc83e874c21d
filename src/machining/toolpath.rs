//! Collinear point reduction of scan lines (DESIGN.md "surface, toolpath": each facet is
//! planar, so a line through 30 facets needs a few moves per facet, not 1200 points).
//!
//! Greedy with an exact, **one-sided** guarantee: from the last kept point, a move to point
//! j is accepted only if every dropped point k in between lies at most `tolerance` below
//! it (material left) and at most [`DROPPED_BELOW_MM`] above it (the move passing under
//! the drop surface). Points are parameterised by their distance t along the line; each
//! dropped point bounds the move's slope dz/dt to a window, so checking all dropped points
//! is the intersection of windows, O(1) per point.
//!
//! **Along the whole move.** The input polyline follows the drop surface Z to within
//! [`super::along::INSERT_MM`] between its vertices (see [`super::along`]). On each of its
//! steps, a straight move that is at least Z_k − (BELOW − INSERT) at both ends stays at
//! least Z − BELOW in between (the step's chord is linear, and Z rises at most INSERT above
//! it). So no reduced move passes more than [`BELOW_MM`] under the drop surface anywhere.

use super::along::INSERT_MM;

/// The most a reduced move may pass below the exact drop surface anywhere along it.
pub const BELOW_MM: f64 = 0.25e-3;

/// How far below a dropped vertex a move may pass (the rest of [`BELOW_MM`] is the room
/// the input polyline takes between its vertices).
pub const DROPPED_BELOW_MM: f64 = BELOW_MM - INSERT_MM;

/// Reduce one scan line of tool-tip points (straight in XY, z on the drop surface).
/// Keeps the first and last points; every kept point is an original point; every dropped
/// point lies in [move − `tol_mm`, move + [`DROPPED_BELOW_MM`]]. A polyline that is not
/// straight in XY is returned as it is.
pub fn reduce_line(pts: &[[f64; 3]], tol_mm: f64) -> Vec<[f64; 3]> {
    let n = pts.len();
    if n <= 2 {
        return pts.to_vec();
    }
    let (x0, y0) = (pts[0][0], pts[0][1]);
    let (dx, dy) = (pts[n - 1][0] - x0, pts[n - 1][1] - y0);
    let len = dx.hypot(dy);
    if len <= 0.0 {
        return pts.to_vec();
    }
    let (ux, uy) = (dx / len, dy / len);
    let t_of = |p: &[f64; 3]| (p[0] - x0) * ux + (p[1] - y0) * uy;
    if pts
        .iter()
        .any(|p| (-(p[0] - x0) * uy + (p[1] - y0) * ux).abs() > 1e-12)
    {
        return pts.to_vec();
    }
    let (below, above) = (DROPPED_BELOW_MM, tol_mm);

    let mut out = Vec::with_capacity(16);
    out.push(pts[0]);
    let mut a = 0usize;
    let mut ta = t_of(&pts[0]);
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut j = 1;
    while j < n {
        let t = t_of(&pts[j]);
        let dt = t - ta;
        let za = pts[a][2];
        let ok = dt > 0.0 && {
            let sz = (pts[j][2] - za) / dt;
            sz >= lo && sz <= hi
        };
        if ok {
            // The move may pass at most `below` under and `above` over point j.
            lo = lo.max((pts[j][2] - below - za) / dt);
            hi = hi.min((pts[j][2] + above - za) / dt);
            j += 1;
        } else if a == j - 1 {
            // Not monotone in t (duplicate / backtracking point): keep it as is.
            out.push(pts[j]);
            a = j;
            ta = t;
            (lo, hi) = (f64::NEG_INFINITY, f64::INFINITY);
            j += 1;
        } else {
            a = j - 1;
            out.push(pts[a]);
            ta = t_of(&pts[a]);
            (lo, hi) = (f64::NEG_INFINITY, f64::INFINITY);
        }
    }
    if out.last() != Some(&pts[n - 1]) {
        out.push(pts[n - 1]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// z of the reduced polyline at along coordinate x (lines run along x here).
    fn z_at(red: &[[f64; 3]], x: f64) -> f64 {
        let w = red
            .windows(2)
            .find(|w| (w[0][0].min(w[1][0]) <= x) && (x <= w[0][0].max(w[1][0])))
            .expect("covered");
        let span = w[1][0] - w[0][0];
        if span == 0.0 {
            return w[0][2].max(w[1][2]);
        }
        w[0][2] + (w[1][2] - w[0][2]) * (x - w[0][0]) / span
    }

    /// (deepest the reduced line passes below a point, highest above one).
    fn deviations(orig: &[[f64; 3]], red: &[[f64; 3]]) -> (f64, f64) {
        orig.iter().fold((0.0f64, 0.0f64), |(b, a), p| {
            let d = z_at(red, p[0]) - p[2];
            (b.max(-d), a.max(d))
        })
    }

    #[test]
    fn every_point_within_the_one_sided_window_random_lines() {
        let mut rng = Pcg64::seed_from_u64(7);
        for case in 0..200 {
            let n = rng.gen_range(3..300);
            let tol: f64 = [0.0005, 0.001, 0.01, 0.0][case % 4];
            // Piecewise-linear profile with noise and jumps, possibly reversed.
            let mut z = 0.0;
            let mut slope = rng.gen_range(-1.0..1.0);
            let rev = rng.gen_bool(0.5);
            let pts: Vec<[f64; 3]> = (0..n)
                .map(|i| {
                    if rng.gen_bool(0.05) {
                        slope = rng.gen_range(-1.0..1.0);
                    }
                    if rng.gen_bool(0.02) {
                        z += rng.gen_range(-0.3..0.3);
                    }
                    z += slope * 0.0254 + rng.gen_range(-1.0..1.0) * tol.max(1e-4) * 0.3;
                    let x = if rev { (n - i) as f64 } else { i as f64 } * 0.0254;
                    [x, 1.0, z]
                })
                .collect();
            let red = reduce_line(&pts, tol);
            assert_eq!(red[0], pts[0]);
            assert_eq!(red.last(), pts.last());
            assert!(
                red.iter().all(|p| pts.contains(p)),
                "kept points are originals"
            );
            let (below, above) = deviations(&pts, &red);
            assert!(
                below <= DROPPED_BELOW_MM * (1.0 + 1e-9) + 1e-12,
                "case {case}: {below} below a dropped point"
            );
            assert!(
                above <= tol * (1.0 + 1e-9) + 1e-12,
                "case {case}: {above} above a dropped point, tolerance {tol}"
            );
        }
    }

    #[test]
    fn the_window_is_one_sided() {
        // A ridge one point high: a two-sided window of 0.1 would drop it and pass 0.1
        // under it; the one-sided window keeps it.
        let mut pts: Vec<[f64; 3]> = (0..11).map(|i| [i as f64, 0.0, 0.0]).collect();
        pts[3][2] = 0.05;
        let red = reduce_line(&pts, 0.1);
        assert!(red.contains(&pts[3]), "{red:?}");
        // A dip of the same size is within the tolerance above it: dropped (the greedy
        // keeps point 2, where the move from 0 towards the dip would pass under 1 and 2).
        pts[3][2] = -0.05;
        let red = reduce_line(&pts, 0.1);
        assert!(!red.contains(&pts[3]), "{red:?}");
        assert_eq!(red.len(), 3, "{red:?}");
    }

    #[test]
    fn planar_runs_collapse() {
        // Two linear pieces with a kink: 3 points suffice.
        let pts: Vec<[f64; 3]> = (0..=1200)
            .map(|i| {
                let x = i as f64 * 0.001;
                [
                    x,
                    0.0,
                    if x < 0.5 {
                        0.2 * x
                    } else {
                        0.1 - 0.3 * (x - 0.5)
                    },
                ]
            })
            .collect();
        let red = reduce_line(&pts, 1e-4);
        assert!(red.len() <= 4, "{} points", red.len());
        let (below, above) = deviations(&pts, &red);
        assert!(below <= DROPPED_BELOW_MM && above <= 1e-4);
    }

    #[test]
    fn middle_only_check_would_fail_here() {
        // A dip away from the middle: checking only the middle point would drop it.
        let mut pts: Vec<[f64; 3]> = (0..11).map(|i| [i as f64, 0.0, 0.0]).collect();
        pts[2][2] = -1.0;
        let red = reduce_line(&pts, 0.1);
        assert!(red.contains(&pts[2]));
        assert!(deviations(&pts, &red).1 <= 0.1);
    }

    #[test]
    fn lines_not_straight_in_xy_are_kept_whole() {
        let pts: Vec<[f64; 3]> = (0..5)
            .map(|i| [i as f64, (i % 2) as f64 * 1e-6, 0.0])
            .collect();
        assert_eq!(reduce_line(&pts, 0.1), pts);
    }
}
