//! Analytic targets: densities on the angle plane of reflected directions (degrees), each
//! normalised to total 1 over the plane (ARCHITECTURE.md: analytic targets are defined on
//! the azimuthal-equidistant angle plane, sizes in degrees of reflection angle).

use super::TargetError;
use super::CUTOFF_SIGMAS;
use crate::design::target_spec::TargetSpec;

/// Error function (W. J. Cody's rational approximations via erfc, |error| < 1.2e−7 —
/// Numerical Recipes `erfcc`), enough for the segment integrals of the analytic shapes.
pub(crate) fn erf(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let ans = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 {
        1.0 - ans
    } else {
        ans - 1.0
    }
}

/// A straight piece of curve on the angle plane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Seg {
    a: [f64; 2],
    dir: [f64; 2],
    len: f64,
}

/// Densities on the angle plane (degrees), each normalised to total 1 over the plane.
pub(crate) enum Shape {
    Gaussian {
        c: [f64; 2],
        cos: f64,
        sin: f64,
        sx: f64,
        sy: f64,
    },
    Ring {
        r0: f64,
        w: f64,
        z: f64,
    },
    /// Uniform arc-length measure on segments convolved with a 2-D Gaussian of width w:
    /// density(a) = 1/(L·2πw²) · Σ ∫ exp(−|a − c(s)|²/2w²) ds, exact per segment via erf.
    Curve {
        segs: Vec<Seg>,
        w: f64,
        norm: f64,
        buckets: Buckets,
    },
}

/// Uniform buckets over the curve's bounding box so a density evaluation only visits
/// segments within the cutoff.
pub(crate) struct Buckets {
    origin: [f64; 2],
    size: f64,
    nx: usize,
    ny: usize,
    start: Vec<usize>,
    items: Vec<u32>,
}

impl Buckets {
    fn new(segs: &[Seg], reach: f64) -> Buckets {
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for s in segs {
            let b = [s.a[0] + s.dir[0] * s.len, s.a[1] + s.dir[1] * s.len];
            for k in 0..2 {
                lo[k] = lo[k].min(s.a[k].min(b[k]) - reach);
                hi[k] = hi[k].max(s.a[k].max(b[k]) + reach);
            }
        }
        let span = (hi[0] - lo[0]).max(hi[1] - lo[1]);
        let size = reach.max(span / 200.0);
        let nx = ((hi[0] - lo[0]) / size).ceil().max(1.0) as usize;
        let ny = ((hi[1] - lo[1]) / size).ceil().max(1.0) as usize;
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (idx, s) in segs.iter().enumerate() {
            let b = [s.a[0] + s.dir[0] * s.len, s.a[1] + s.dir[1] * s.len];
            let i0 = (((s.a[0].min(b[0]) - reach - lo[0]) / size).floor().max(0.0)) as usize;
            let i1 = (((s.a[0].max(b[0]) + reach - lo[0]) / size) as usize).min(nx - 1);
            let j0 = (((s.a[1].min(b[1]) - reach - lo[1]) / size).floor().max(0.0)) as usize;
            let j1 = (((s.a[1].max(b[1]) + reach - lo[1]) / size) as usize).min(ny - 1);
            for j in j0..=j1 {
                for i in i0..=i1 {
                    lists[j * nx + i].push(idx as u32);
                }
            }
        }
        let mut start = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        start.push(0);
        for l in lists {
            items.extend(l);
            start.push(items.len());
        }
        Buckets {
            origin: lo,
            size,
            nx,
            ny,
            start,
            items,
        }
    }

    fn get(&self, a: [f64; 2]) -> &[u32] {
        let fi = (a[0] - self.origin[0]) / self.size;
        let fj = (a[1] - self.origin[1]) / self.size;
        if !(fi >= 0.0 && fj >= 0.0) {
            return &[];
        }
        let (i, j) = (fi as usize, fj as usize);
        if i >= self.nx || j >= self.ny {
            return &[];
        }
        let b = j * self.nx + i;
        &self.items[self.start[b]..self.start[b + 1]]
    }
}

impl Shape {
    pub(crate) fn density(&self, a: [f64; 2]) -> f64 {
        match self {
            Shape::Gaussian {
                c,
                cos,
                sin,
                sx,
                sy,
            } => {
                let (dx, dy) = (a[0] - c[0], a[1] - c[1]);
                let x = (cos * dx + sin * dy) / sx;
                let y = (-sin * dx + cos * dy) / sy;
                let d2 = x * x + y * y;
                if d2 > CUTOFF_SIGMAS * CUTOFF_SIGMAS {
                    return 0.0;
                }
                (-0.5 * d2).exp() / (2.0 * std::f64::consts::PI * sx * sy)
            }
            Shape::Ring { r0, w, z } => {
                let d = (a[0] * a[0] + a[1] * a[1]).sqrt() - r0;
                if d.abs() > CUTOFF_SIGMAS * w {
                    return 0.0;
                }
                (-0.5 * d * d / (w * w)).exp() / z
            }
            Shape::Curve {
                segs,
                w,
                norm,
                buckets,
            } => {
                let reach2 = (CUTOFF_SIGMAS * w).powi(2);
                let s2 = std::f64::consts::SQRT_2 * w;
                let mut sum = 0.0;
                for &k in buckets.get(a) {
                    let s = &segs[k as usize];
                    let (dx, dy) = (a[0] - s.a[0], a[1] - s.a[1]);
                    let t = dx * s.dir[0] + dy * s.dir[1];
                    let perp2 = (dx * dx + dy * dy - t * t).max(0.0);
                    let tc = t.clamp(0.0, s.len);
                    let dist2 = perp2 + (t - tc) * (t - tc);
                    if dist2 > reach2 {
                        continue;
                    }
                    sum += (-0.5 * perp2 / (w * w)).exp() * (erf((s.len - t) / s2) + erf(t / s2));
                }
                // ∫ exp(−u²/2w²) du over the segment = w·√(π/2)·(erf(..) + erf(..)).
                sum * norm * w * (std::f64::consts::PI / 2.0).sqrt()
            }
        }
    }

    /// Points on the outline of the support (for the grid extent).
    pub(crate) fn outline(&self) -> Vec<[f64; 2]> {
        let ring = |c: [f64; 2], r: f64, k: usize| -> Vec<[f64; 2]> {
            (0..k)
                .map(|i| {
                    let t = 2.0 * std::f64::consts::PI * i as f64 / k as f64;
                    [c[0] + r * t.cos(), c[1] + r * t.sin()]
                })
                .collect()
        };
        match self {
            Shape::Gaussian {
                c,
                cos,
                sin,
                sx,
                sy,
            } => (0..512)
                .map(|i| {
                    let t = 2.0 * std::f64::consts::PI * i as f64 / 512.0;
                    let (x, y) = (CUTOFF_SIGMAS * sx * t.cos(), CUTOFF_SIGMAS * sy * t.sin());
                    [c[0] + cos * x - sin * y, c[1] + sin * x + cos * y]
                })
                .collect(),
            Shape::Ring { r0, w, .. } => ring([0.0, 0.0], r0 + CUTOFF_SIGMAS * w, 1024),
            Shape::Curve { segs, w, .. } => {
                let reach = CUTOFF_SIGMAS * w;
                let mut pts = Vec::new();
                for s in segs {
                    let steps = (s.len / reach).ceil().max(1.0) as usize;
                    for k in 0..=steps {
                        let t = s.len * k as f64 / steps as f64;
                        let c = [s.a[0] + s.dir[0] * t, s.a[1] + s.dir[1] * t];
                        pts.extend(ring(c, reach * 1.12, 16));
                    }
                }
                pts
            }
        }
    }

    /// Narrowest feature width (degrees), for the sub-sampling density.
    pub(crate) fn feature(&self) -> f64 {
        match self {
            Shape::Gaussian { sx, sy, .. } => sx.min(*sy),
            Shape::Ring { w, .. } | Shape::Curve { w, .. } => *w,
        }
    }
}

pub(crate) fn positive(name: &str, v: f64) -> Result<f64, TargetError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(TargetError::InvalidParameter(format!(
            "{name} must be a positive number, got {v}"
        )))
    }
}

pub(crate) fn finite(name: &str, v: f64) -> Result<f64, TargetError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(TargetError::InvalidParameter(format!(
            "{name} must be finite, got {v}"
        )))
    }
}

fn curve(segs: Vec<Seg>, w: f64) -> Result<Shape, TargetError> {
    let total: f64 = segs.iter().map(|s| s.len).sum();
    if segs.is_empty() || total <= 0.0 {
        return Err(TargetError::InvalidParameter(
            "the curve has zero length".into(),
        ));
    }
    let buckets = Buckets::new(&segs, CUTOFF_SIGMAS * w);
    Ok(Shape::Curve {
        segs,
        w,
        norm: 1.0 / (total * 2.0 * std::f64::consts::PI * w * w),
        buckets,
    })
}

fn seg(a: [f64; 2], b: [f64; 2]) -> Option<Seg> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = (dx * dx + dy * dy).sqrt();
    (len > 0.0).then(|| Seg {
        a,
        dir: [dx / len, dy / len],
        len,
    })
}

pub(crate) fn build_shape(spec: &TargetSpec) -> Result<Option<Shape>, TargetError> {
    Ok(Some(match *spec {
        TargetSpec::Gaussian {
            sigma_deg,
            sigma_y_deg,
            rotation_deg,
            center_deg,
        } => {
            let sx = positive("sigma_deg", sigma_deg)?;
            let sy = positive("sigma_y_deg", sigma_y_deg.unwrap_or(sigma_deg))?;
            let r = finite("rotation_deg", rotation_deg)?.to_radians();
            let c = [
                finite("center_deg", center_deg[0])?,
                finite("center_deg", center_deg[1])?,
            ];
            Shape::Gaussian {
                c,
                cos: r.cos(),
                sin: r.sin(),
                sx,
                sy,
            }
        }
        TargetSpec::Ring {
            radius_deg,
            width_deg,
        } => {
            let w = positive("width_deg", width_deg)?;
            let r0 = finite("radius_deg", radius_deg)?;
            if r0 < 0.0 {
                return Err(TargetError::InvalidParameter(
                    "radius_deg must not be negative".into(),
                ));
            }
            // Z = ∫ exp(−(r−R)²/2w²) r dr dφ over r ≥ 0, in closed form.
            let z = 2.0
                * std::f64::consts::PI
                * (w * w * (-0.5 * r0 * r0 / (w * w)).exp()
                    + r0 * w
                        * (std::f64::consts::PI / 2.0).sqrt()
                        * (1.0 + erf(r0 / (std::f64::consts::SQRT_2 * w))));
            Shape::Ring { r0, w, z }
        }
        TargetSpec::Star {
            points,
            radius_deg,
            width_deg,
            rotation_deg,
        } => {
            let w = positive("width_deg", width_deg)?;
            let r = positive("radius_deg", radius_deg)?;
            let rot = finite("rotation_deg", rotation_deg)?.to_radians();
            if points == 0 {
                return Err(TargetError::InvalidParameter(
                    "a star needs at least one point".into(),
                ));
            }
            let segs = (0..points)
                .filter_map(|k| {
                    let t = rot + 2.0 * std::f64::consts::PI * k as f64 / points as f64;
                    seg([0.0, 0.0], [r * t.cos(), r * t.sin()])
                })
                .collect();
            curve(segs, w)?
        }
        TargetSpec::Spiral {
            turns,
            radius_deg,
            inner_radius_deg,
            width_deg,
        } => {
            let w = positive("width_deg", width_deg)?;
            let r1 = positive("radius_deg", radius_deg)?;
            let turns = positive("turns", turns)?;
            let r0 = finite("inner_radius_deg", inner_radius_deg)?;
            if r0 < 0.0 {
                return Err(TargetError::InvalidParameter(
                    "inner_radius_deg must not be negative".into(),
                ));
            }
            let at = |t: f64| {
                let r = r0 + (r1 - r0) * t;
                let phi = 2.0 * std::f64::consts::PI * turns * t;
                [r * phi.cos(), r * phi.sin()]
            };
            // Length estimate, then a polyline with chords ≤ w/2 and ≤ 2° of turn, so the
            // chord error is far below the width.
            let mut len = 0.0;
            let mut prev = at(0.0);
            for k in 1..=4096 {
                let c = at(k as f64 / 4096.0);
                len += ((c[0] - prev[0]).powi(2) + (c[1] - prev[1]).powi(2)).sqrt();
                prev = c;
            }
            let n =
                ((len / (0.5 * w)).ceil().max((turns * 180.0).ceil()) as usize).clamp(16, 200_000);
            let segs = (0..n)
                .filter_map(|k| seg(at(k as f64 / n as f64), at((k + 1) as f64 / n as f64)))
                .collect();
            curve(segs, w)?
        }
        _ => return Ok(None),
    }))
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{build_target, BeyondLimit};
    use super::*;

    /// Brute-force ∫ density over the angle plane on a fine grid.
    fn plane_integral(s: &Shape, half: f64, n: usize) -> f64 {
        let h = 2.0 * half / n as f64;
        let mut sum = 0.0;
        for j in 0..n {
            for i in 0..n {
                sum += s.density([-half + (i as f64 + 0.5) * h, -half + (j as f64 + 0.5) * h]);
            }
        }
        sum * h * h
    }

    #[test]
    fn shape_densities_integrate_to_one_on_the_angle_plane() {
        let specs = [
            TargetSpec::Gaussian {
                sigma_deg: 3.0,
                sigma_y_deg: Some(1.5),
                rotation_deg: 30.0,
                center_deg: [4.0, -2.0],
            },
            TargetSpec::Ring {
                radius_deg: 10.0,
                width_deg: 2.0,
            },
            TargetSpec::Ring {
                radius_deg: 1.0,
                width_deg: 2.0,
            },
            TargetSpec::Star {
                points: 5,
                radius_deg: 15.0,
                width_deg: 1.5,
                rotation_deg: 10.0,
            },
            TargetSpec::Spiral {
                turns: 2.0,
                radius_deg: 15.0,
                inner_radius_deg: 2.0,
                width_deg: 1.5,
            },
        ];
        for spec in specs {
            let s = build_shape(&spec).unwrap().unwrap();
            let total = plane_integral(&s, 30.0, 600);
            assert!((total - 1.0).abs() < 1e-4, "{spec:?}: {total}");
        }
    }

    #[test]
    fn segment_density_matches_brute_force_line_integral() {
        let w = 1.3;
        let s = seg([1.0, 2.0], [6.0, -1.0]).unwrap();
        let shape = curve(vec![s], w).unwrap();
        for a in [[1.0, 2.0], [3.0, 1.0], [7.0, -1.5], [0.0, 0.0], [4.0, 3.0]] {
            let steps = 20_000;
            let mut sum = 0.0;
            for k in 0..steps {
                let t = (k as f64 + 0.5) / steps as f64 * s.len;
                let c = [s.a[0] + s.dir[0] * t, s.a[1] + s.dir[1] * t];
                let d2 = (a[0] - c[0]).powi(2) + (a[1] - c[1]).powi(2);
                if d2 <= (CUTOFF_SIGMAS * w).powi(2) {
                    sum += (-0.5 * d2 / (w * w)).exp();
                }
            }
            let brute = sum * s.len / steps as f64 / (s.len * 2.0 * std::f64::consts::PI * w * w);
            let got = shape.density(a);
            assert!(
                (got - brute).abs() < 1e-5 * brute.max(1e-3),
                "{a:?}: {got} vs {brute}"
            );
        }
    }

    #[test]
    fn erf_matches_series() {
        for x in [-2.5, -1.0, -0.3, 0.0, 0.2, 0.9, 1.7, 3.0] {
            // Maclaurin series, converges for these x.
            let mut term = x;
            let mut sum = x;
            for k in 1..200 {
                term *= -x * x / k as f64;
                sum += term / (2 * k + 1) as f64;
            }
            let series = sum * 2.0 / std::f64::consts::PI.sqrt();
            assert!((erf(x) - series).abs() < 2e-7, "{x}");
        }
    }

    #[test]
    fn gaussian_peak_and_symmetry() {
        let t = build_target(
            &gauss(2.0, [10.0, 0.0]),
            None,
            &grid(96, 65.0),
            BeyondLimit::Error,
        )
        .unwrap();
        let g = &t.grid;
        let (mut best, mut at) = (0.0, (0.0, 0.0));
        for j in 0..g.n {
            for i in 0..g.n {
                let (p, q) = g.center(i, j);
                // Peak of the *density* (mass / cell area; cells are equal).
                if g.mass[j * g.n + i] > best {
                    best = g.mass[j * g.n + i];
                    at = (p, q);
                }
            }
        }
        let expect = -(5f64.to_radians()).tan();
        assert!(
            (at.0 - expect).abs() <= g.cell() && at.1.abs() <= g.cell(),
            "{at:?}"
        );
        let (mp, mq) = g.mean_slope();
        assert!(
            mq.abs() < 1e-12 && (mp - expect).abs() < 0.01 * expect.abs(),
            "{mp} {mq}"
        );
        // Mirror symmetry in q.
        for j in 0..g.n {
            for i in 0..g.n {
                let a = g.mass[j * g.n + i];
                let b = g.mass[(g.n - 1 - j) * g.n + i];
                assert!((a - b).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn ring_and_star_have_zero_mean_and_spiral_follows_its_curve() {
        let ring = build_target(
            &TargetSpec::Ring {
                radius_deg: 12.0,
                width_deg: 1.0,
            },
            None,
            &grid(96, 65.0),
            BeyondLimit::Error,
        )
        .unwrap();
        let (mp, mq) = ring.grid.mean_slope();
        assert!(mp.abs() < 1e-12 && mq.abs() < 1e-12);
        let star = build_target(
            &TargetSpec::Star {
                points: 4,
                radius_deg: 12.0,
                width_deg: 1.0,
                rotation_deg: 0.0,
            },
            None,
            &grid(96, 65.0),
            BeyondLimit::Error,
        )
        .unwrap();
        let (mp, mq) = star.grid.mean_slope();
        assert!(mp.abs() < 1e-9 && mq.abs() < 1e-9);
        let s3 = build_target(
            &TargetSpec::Star {
                points: 1,
                radius_deg: 12.0,
                width_deg: 1.0,
                rotation_deg: 0.0,
            },
            None,
            &grid(96, 65.0),
            BeyondLimit::Error,
        )
        .unwrap();
        // One spoke along +x in the angle plane → negative p.
        assert!(s3.grid.mean_slope().0 < -0.01);
        let spiral = TargetSpec::Spiral {
            turns: 2.0,
            radius_deg: 20.0,
            inner_radius_deg: 0.0,
            width_deg: 1.0,
        };
        let s = build_shape(&spiral).unwrap().unwrap();
        // On the curve (t = 0.5: r = 10, φ = 2π) vs half-way between the arms at r = 10 and 20.
        assert!(s.density([10.0, 0.0]) > 1e4 * s.density([15.0, 0.0]));
        let t = build_target(&spiral, None, &grid(96, 65.0), BeyondLimit::Error).unwrap();
        assert!((t.grid.total() - 1.0).abs() < 1e-12);
        assert!(
            t.max_slope_deg < 14.0 && t.max_slope_deg > 10.0,
            "{}",
            t.max_slope_deg
        );
    }

    #[test]
    fn wide_gaussian_is_clipped_by_the_right_fraction() {
        // Rayleigh tail: mass beyond reflection angle 2·20° of σ = 20° is e^−2.
        let spec = gauss(20.0, [0.0, 0.0]);
        let t = build_target(&spec, None, &grid(128, 20.0), BeyondLimit::Clip).unwrap();
        let expect = (-2.0f64).exp();
        assert!(
            (t.clipped_fraction - expect).abs() < 2e-3,
            "{}",
            t.clipped_fraction
        );
        assert!(t.max_slope_deg <= 20.0 + 1e-9);
        assert!((t.grid.extent - 20f64.to_radians().tan()).abs() < 1e-12);
        let e = build_target(&spec, None, &grid(128, 20.0), BeyondLimit::Error).unwrap_err();
        assert!(matches!(e, TargetError::BeyondLimit { .. }), "{e}");
    }
}
