//! The drop surface *between* raster positions, so that no move of a scan line passes
//! under it (paper §4's drop-cutter, held along the whole move rather than at its ends).
//!
//! A scan line samples the drop surface Z (the lowest tip height that does not cut the
//! design) at the machine step, and the machine moves straight between samples. Where a
//! cone's flank meets a plateau at a wall top, Z has a ridge between two samples and the
//! straight move cuts under it (by up to Δslope·step/4: 18 µm for the paper's 38° cone
//! at 0.001 in). This module finds, for each step, how far Z rises above the chord, and
//! inserts a vertex on Z where it rises more than [`INSERT_MM`].
//!
//! **Why it is exact.** Per facet F, the touch height G_F(c) = max over x in F and in reach
//! of h(x) − f(|x − c|) is *concave* in the tool position c: h − f(|x − c|) is jointly
//! concave in (x, c) (h is linear, f∘|·| convex) over a convex set, and maximising out x
//! keeps concavity. Z = max_F G_F, and along a step G_F − chord is a concave function of
//! one variable, so each facet's largest rise is found by golden-section search to
//! ~10⁻⁷ of the step. Cheap tests skip most facets: a facet whose highest corner, lowered
//! by the profile at its distance from the step, cannot reach the lower end of the chord;
//! a facet whose unclipped plane, touched at the tool's best offset (a linear upper bound of
//! G_F), stays within [`INSERT_MM`] of the chord at both ends; and, during the search, as
//! soon as concavity bounds the rise below [`INSERT_MM`].

use super::dropcutter::Dropper;
use super::Axis;

/// A step whose chord lies more than this below the drop surface gets a vertex on it.
pub const INSERT_MM: f64 = 0.05e-3;

/// Golden-section iterations at most: the bracket shrinks to 0.618³² ≈ 2·10⁻⁷ of the step.
const GOLDEN_ITERATIONS: usize = 32;

/// Deepest vertex insertion per raster step (each level at least halves nothing in
/// particular, but in practice one or two levels close every ridge).
const MAX_DEPTH: usize = 24;

/// A scan line: its axis and across coordinate; positions are along coordinates.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Line {
    pub axis: Axis,
    pub across: f64,
}

impl Line {
    #[inline]
    fn xy(&self, along: f64) -> (f64, f64) {
        match self.axis {
            Axis::X => (along, self.across),
            Axis::Y => (self.across, along),
        }
    }
}

impl Dropper {
    /// The largest rise of the drop surface above the chord from (a, za) to (b, zb) on
    /// `line` (design frame), and the along coordinate where it is. Exact whenever the rise
    /// exceeds [`INSERT_MM`]; otherwise only a value ≤ [`INSERT_MM`] (facets proven to
    /// stay that close to the chord are not searched).
    pub(crate) fn chord_rise(&self, line: Line, a: f64, za: f64, b: f64, zb: f64) -> (f64, f64) {
        let (lo, hi) = (a.min(b), a.max(b));
        let len = b - a;
        let chord = |t: f64| {
            if len == 0.0 {
                za.max(zb)
            } else {
                za + (zb - za) * (t - a) / len
            }
        };
        let zmin = za.min(zb);
        let c = &self.cutter;
        // Beyond this distance the profile alone lifts any facet below the chord's low end:
        // first from the tile's top, then from the highest corner near the step.
        let s = self.s;
        let margin = super::dropcutter::BLOCK_MARGIN_MM;
        let window = |depth: f64| {
            let rs = c.radius_for_depth(depth) + margin;
            match line.axis {
                Axis::X => (lo - rs, hi + rs, line.across - rs, line.across + rs),
                Axis::Y => (line.across - rs, line.across + rs, lo - rs, hi + rs),
            }
        };
        let cells = |v: f64| (v / s).floor() as i64;
        let (x_lo, x_hi, y_lo, y_hi) = window(self.top - zmin);
        let near_top = self.window_top(cells(x_lo), cells(x_hi), cells(y_lo), cells(y_hi));
        let (x_lo, x_hi, y_lo, y_hi) = window(near_top - zmin);
        let mut best = (f64::NEG_INFINITY, a);
        // Distance from the step (the segment lo..hi on the line) to a world rectangle.
        let gap_to = |x0: f64, x1: f64, y0: f64, y1: f64| {
            let ((al0, al1), (ac0, ac1)) = match line.axis {
                Axis::X => ((x0, x1), (y0, y1)),
                Axis::Y => ((y0, y1), (x0, x1)),
            };
            let gap_along = (al0 - hi).max(lo - al1).max(0.0);
            let gap_across = (ac0 - line.across).max(line.across - ac1).max(0.0);
            // √(a² + b²), not `hypot`: only a bound (culls at rounding ties lose only
            // rises ≤ 0), and libm's hypot was a third of the stage's time (perf).
            (
                (gap_along * gap_along + gap_across * gap_across).sqrt(),
                gap_across,
            )
        };
        self.runs(cells(x_lo), cells(x_hi), cells(y_lo), cells(y_hi), |run| {
            let (x0, x1, y0, y1) = run.rect(s);
            let (gap, _) = gap_to(x0, x1, y0, y1);
            // A block too low to reach the chord's low end is skipped whole: the same bound
            // as per facet below, with the block's nearest point and highest corner, less
            // the rounding margin of `drop_at`.
            let gap = (gap - super::dropcutter::BLOCK_MARGIN_MM).max(0.0);
            if gap > c.reach || run.max - c.f(gap) <= zmin {
                return;
            }
            for iy in run.iy0..=run.iy1 {
                for ix in run.ix0..=run.ix1 {
                    let (fd, ox, oy) = self.cell(ix, iy);
                    let (wx0, wy0) = (fd.x0 + ox, fd.y0 + oy);
                    let (gap, gap_across) = gap_to(wx0, wx0 + s, wy0, wy0 + s);
                    if gap > c.reach || fd.hmax - c.f(gap) <= zmin {
                        continue;
                    }
                    // The facet's unclipped plane bounds its touch by a linear function of
                    // the position, so that bound's rise above the chord is largest at an
                    // end. It settles a facet touched in its interior at both ends (where
                    // the bound is the touch, at or below the drop surface) and one beyond a
                    // convex edge, whose plane runs under the tool.
                    let bound_rise = |t: f64| {
                        let (x, y) = line.xy(t);
                        fd.plane_bound(x - ox, y - oy) - chord(t)
                    };
                    if bound_rise(lo) <= INSERT_MM && bound_rise(hi) <= INSERT_MM {
                        continue;
                    }
                    // Where the facet is within reach at all.
                    let al0 = match line.axis {
                        Axis::X => wx0,
                        Axis::Y => wy0,
                    };
                    let w = (c.reach * c.reach - gap_across * gap_across)
                        .max(0.0)
                        .sqrt();
                    let (t0, t1) = (lo.max(al0 - w), hi.min(al0 + s + w));
                    if t0 > t1 {
                        continue;
                    }
                    let rise = |t: f64| {
                        let (x, y) = line.xy(t);
                        self.touch(fd, x - ox, y - oy, f64::NEG_INFINITY) - chord(t)
                    };
                    let found = golden_max(rise, t0, t1, INSERT_MM);
                    if found.0 > best.0 {
                        best = found;
                    }
                }
            }
        });
        best
    }

    /// The polyline through `samples` (along coordinate, design-frame drop height, in
    /// cutting order) with vertices on the drop surface inserted wherever a step's chord
    /// passes more than [`INSERT_MM`] under it.
    pub(crate) fn follow(&self, line: Line, samples: &[(f64, f64)]) -> Vec<(f64, f64)> {
        let mut out = Vec::with_capacity(samples.len() + samples.len() / 8);
        if let Some(&first) = samples.first() {
            out.push(first);
        }
        for pair in samples.windows(2) {
            self.refine(line, pair[0], pair[1], 0, &mut out);
        }
        out
    }

    fn refine(
        &self,
        line: Line,
        a: (f64, f64),
        b: (f64, f64),
        depth: usize,
        out: &mut Vec<(f64, f64)>,
    ) {
        if depth < MAX_DEPTH {
            let (rise, t) = self.chord_rise(line, a.0, a.1, b.0, b.1);
            if rise > INSERT_MM && t != a.0 && t != b.0 {
                let (x, y) = line.xy(t);
                let mid = (t, self.drop_at(x, y));
                self.refine(line, a, mid, depth + 1, out);
                self.refine(line, mid, b, depth + 1, out);
                return;
            }
        }
        out.push(b);
    }
}

/// Maximum of a concave function on [lo, hi] (and where), by golden-section search, with
/// both ends as candidates. Stops early, returning a value ≤ `enough`, once concavity
/// proves the maximum is no more than `enough`.
fn golden_max(f: impl Fn(f64) -> f64, lo: f64, hi: f64, enough: f64) -> (f64, f64) {
    let (flo, fhi) = (f(lo), f(hi));
    let mut best = if fhi > flo { (fhi, hi) } else { (flo, lo) };
    if hi - lo <= 0.0 {
        return best;
    }
    const G: f64 = 0.618_033_988_749_894_8;
    let (mut a, mut b, mut fa, mut fb) = (lo, hi, flo, fhi);
    let mut x1 = b - G * (b - a);
    let mut x2 = a + G * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    for _ in 0..GOLDEN_ITERATIONS {
        if concave_bound([(a, fa), (x1, f1), (x2, f2), (b, fb)]) <= enough {
            break;
        }
        if f1 < f2 {
            (a, fa) = (x1, f1);
            (x1, f1) = (x2, f2);
            x2 = a + G * (b - a);
            f2 = f(x2);
        } else {
            (b, fb) = (x2, f2);
            (x2, f2) = (x1, f1);
            x1 = b - G * (b - a);
            f1 = f(x1);
        }
    }
    for (v, t) in [(f1, x1), (f2, x2)] {
        if v > best.0 {
            best = (v, t);
        }
    }
    best
}

/// Upper bound on a concave function over [a, b] from its values at a < x1 < x2 < b: on
/// each piece it lies below the extensions of the secants of its neighbours.
fn concave_bound(p: [(f64, f64); 4]) -> f64 {
    let [(a, fa), (x1, f1), (x2, f2), (b, fb)] = p;
    if !(f1.is_finite() && f2.is_finite()) {
        return f64::INFINITY;
    }
    let mid = (f2 - f1) / (x2 - x1);
    // [a, x1] and [x2, b]: below the secant through x1, x2.
    let outer = (f1 + mid * (a - x1))
        .max(f1)
        .max(f2 + mid * (b - x2))
        .max(f2);
    // [x1, x2]: below the secant through a, x1 and the one through x2, b (an end that is
    // out of reach, −∞, gives no bound on its side).
    let left = |t: f64| {
        if fa.is_finite() && x1 > a {
            f1 + (f1 - fa) / (x1 - a) * (t - x1)
        } else {
            f64::INFINITY
        }
    };
    let right = |t: f64| {
        if fb.is_finite() && b > x2 {
            f2 + (fb - f2) / (b - x2) * (t - x2)
        } else {
            f64::INFINITY
        }
    };
    let (l1, l2, r1, r2) = (left(x1), left(x2), right(x1), right(x2));
    let inner = if (l1 - r1) * (l2 - r2) < 0.0 {
        // The two lines cross inside: the bound is their crossing.
        let u = (l1 - r1) / ((l1 - r1) - (l2 - r2));
        l1 + u * (l2 - l1)
    } else {
        l1.min(r1).max(l2.min(r2))
    };
    outer.max(inner)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::{random_field, random_tool};
    use crate::types::{FacetField, Tool, ToolShape};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Dense sampling of Z − chord along a step (a lower bound of the largest rise).
    fn sampled_rise(d: &Dropper, line: Line, a: (f64, f64), b: (f64, f64), n: usize) -> f64 {
        (0..=n)
            .map(|k| {
                let t = a.0 + (b.0 - a.0) * k as f64 / n as f64;
                let (x, y) = line.xy(t);
                d.drop_at(x, y) - (a.1 + (b.1 - a.1) * k as f64 / n as f64)
            })
            .fold(f64::NEG_INFINITY, f64::max)
    }

    #[test]
    fn chord_rise_is_the_maximum_over_the_step() {
        let mut rng = Pcg64::seed_from_u64(77);
        let mut checked = 0;
        for case in 0..60 {
            let field = random_field(&mut rng, 3, 3, 1.0, if case % 2 == 0 { 0.5 } else { 1.5 });
            let tool = random_tool(&mut rng, case % 3);
            let d = Dropper::new(&field, &tool).unwrap();
            for _ in 0..20 {
                let axis = if rng.gen_bool(0.5) { Axis::X } else { Axis::Y };
                let line = Line {
                    axis,
                    across: rng.gen_range(0.0..3.0),
                };
                let t0 = rng.gen_range(-0.5..3.0);
                let t1 = t0 + rng.gen_range(-0.2..0.2);
                let z = |t: f64| {
                    let (x, y) = line.xy(t);
                    d.drop_at(x, y)
                };
                let (a, b) = ((t0, z(t0)), (t1, z(t1)));
                let (rise, at) = d.chord_rise(line, a.0, a.1, b.0, b.1);
                let sampled = sampled_rise(&d, line, a, b, 4000);
                if sampled <= INSERT_MM {
                    // Only the claim that it needs no vertex.
                    assert!(rise <= INSERT_MM || rise >= sampled - 1e-12);
                    continue;
                }
                checked += 1;
                assert!(
                    rise >= sampled - 1e-12,
                    "case {case}: rise {rise} below a sampled {sampled}"
                );
                // The reported place really rises that much.
                let u = if t1 != t0 { (at - t0) / (t1 - t0) } else { 0.0 };
                assert!((z(at) - (a.1 + (b.1 - a.1) * u) - rise).abs() < 1e-9);
                // And no more than sampling finds between samples 1/4000 of a step apart
                // (the surface rises at most its slope times half that spacing).
                assert!(
                    rise - sampled < 5.0 * (t1 - t0).abs() / 4000.0 + 1e-9,
                    "case {case}: rise {rise}, sampled {sampled}"
                );
            }
        }
        assert!(checked > 100, "only {checked} steps rose above their chord");
    }

    #[test]
    fn concave_bound_is_a_bound() {
        let mut rng = Pcg64::seed_from_u64(5);
        for _ in 0..2000 {
            // A random concave piecewise-linear function: min of lines.
            let lines: Vec<(f64, f64)> = (0..4)
                .map(|_| (rng.gen_range(-3.0..3.0), rng.gen_range(-1.0..1.0)))
                .collect();
            let f = |t: f64| {
                lines
                    .iter()
                    .map(|(m, c)| m * t + c)
                    .fold(f64::INFINITY, f64::min)
            };
            let mut xs: Vec<f64> = (0..4).map(|_| rng.gen_range(0.0..1.0)).collect();
            xs.sort_by(f64::total_cmp);
            let bound = concave_bound([
                (xs[0], f(xs[0])),
                (xs[1], f(xs[1])),
                (xs[2], f(xs[2])),
                (xs[3], f(xs[3])),
            ]);
            let max = (0..=1000)
                .map(|k| f(xs[0] + (xs[3] - xs[0]) * k as f64 / 1000.0))
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(bound >= max - 1e-9, "{bound} < {max}");
        }
    }

    #[test]
    fn following_a_wall_top_leaves_no_step_under_the_surface() {
        // A plateau at z = 0.3 beside a low floor: the paper's cone at the paper's step
        // rides up the wall; between samples the plain chords cut under the ridge.
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.0, 0.0],
            q: vec![0.0, 0.0],
            z_mm: vec![0.0, 0.3],
        };
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 38.0,
                tip_diameter_mm: 0.1,
            },
            flute_length_mm: 3.0,
            max_radius_mm: 2.0,
        };
        let d = Dropper::new(&field, &tool).unwrap();
        let line = Line {
            axis: Axis::X,
            across: 0.5,
        };
        let step = 0.0254 * 1.37; // off the facet grid, so the ridge falls between samples
        let samples: Vec<(f64, f64)> = (0..=70)
            .map(|k| {
                let t = k as f64 * step;
                (t, d.drop_at(t, 0.5))
            })
            .collect();
        let worst = |poly: &[(f64, f64)]| {
            poly.windows(2)
                .map(|w| sampled_rise(&d, line, w[0], w[1], 400))
                .fold(f64::NEG_INFINITY, f64::max)
        };
        assert!(worst(&samples) > 1e-3, "plain chords cut under the ridge");
        let followed = d.follow(line, &samples);
        assert!(followed.len() > samples.len());
        assert!(
            worst(&followed) <= INSERT_MM + 1e-12,
            "{}",
            worst(&followed)
        );
    }
}
