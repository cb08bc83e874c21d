//! The surfaces the tracer walks: one period of a tiling, as cells on a regular grid, and
//! the exact ray–surface intersection inside a cell.
//!
//! A ray is walked through the cells with a 2-D grid walk (Amanatides–Woo DDA) in x/y,
//! wrapping cell indices periodically, and intersected exactly with the surface of each cell
//! it crosses. Shadowing, masking and interreflection therefore come out of the geometry.
//!
//! - [`FacetTile`]: each facet cell is its plane; where neighbouring planes do not meet, the
//!   gap is a vertical wall. A ray that enters a cell *below* that cell's plane has hit the
//!   wall on the shared edge (it was above the previous cell's plane all the way).
//! - [`RasterTile`]: a height raster **is one period**: sample (i, j) sits at (i·dx, j·dy)
//!   for i < nx, j < ny, and x = nx·dx is x = 0 again. Each cell `[i, i+1]×[j, j+1]`
//!   (indices wrap) is split into two triangles along the (i, j)–(i+1, j+1) diagonal. The
//!   triangulated surface is continuous, so it has no walls; it reproduces any surface that
//!   is piecewise planar on the raster exactly. No allocation per ray.

use crate::types::{FacetField, HeightView};
use glam::DVec3;

/// Cell steps per ray segment before a ray is declared lost (grazing rays only).
const MAX_STEPS: usize = 2_000_000;

pub(crate) struct Ray {
    pub o: DVec3,
    pub d: DVec3,
}

pub(crate) enum Step {
    Continue,
    Hit { t: f64, n: DVec3 },
}

pub(crate) enum Segment {
    Exit,
    Hit { t: f64, n: DVec3 },
    Lost,
}

/// One period of a surface, as cells on a regular grid.
pub(crate) trait Tile: Sync {
    /// Cell size (x, y) in mm.
    fn cell(&self) -> (f64, f64);
    /// Cells per period (x, y).
    fn dims(&self) -> (usize, usize);
    /// Highest surface point, mm.
    fn top(&self) -> f64;
    /// Intersect the surface of cell (ix, iy) (unwrapped indices; `wrapped` is the same
    /// cell's index inside the period) with the ray on [t0, t1]. `entered` is the axis and
    /// step direction through which the ray entered the cell, `None` for the cell the
    /// segment starts in.
    #[allow(clippy::too_many_arguments)]
    fn visit(
        &self,
        ix: i64,
        iy: i64,
        wrapped: (usize, usize),
        ray: &Ray,
        t0: f64,
        t1: f64,
        entered: Option<(usize, i64)>,
    ) -> Step;
}

pub(crate) struct FacetTile<'a> {
    pub f: &'a FacetField,
    pub top: f64,
    pub tol: f64,
    /// Unit normal of each facet's plane, computed once (one per bounce otherwise).
    normals: Vec<DVec3>,
}

impl<'a> FacetTile<'a> {
    pub fn new(f: &'a FacetField, top: f64, tol: f64) -> FacetTile<'a> {
        let normals =
            f.p.iter()
                .zip(&f.q)
                .map(|(&p, &q)| DVec3::new(-p, -q, 1.0).normalize())
                .collect();
        FacetTile {
            f,
            top,
            tol,
            normals,
        }
    }
}

impl Tile for FacetTile<'_> {
    fn cell(&self) -> (f64, f64) {
        (self.f.facet_size_mm, self.f.facet_size_mm)
    }
    fn dims(&self) -> (usize, usize) {
        (self.f.w, self.f.h)
    }
    fn top(&self) -> f64 {
        self.top
    }
    fn visit(
        &self,
        ix: i64,
        iy: i64,
        (wx, wy): (usize, usize),
        ray: &Ray,
        t0: f64,
        t1: f64,
        entered: Option<(usize, i64)>,
    ) -> Step {
        let f = self.f;
        let s = f.facet_size_mm;
        let i = wy * f.w + wx;
        let (p, q) = (f.p[i], f.q[i]);
        let (cx, cy) = ((ix as f64 + 0.5) * s, (iy as f64 + 0.5) * s);
        let at = ray.o + t0 * ray.d;
        let f0 = at.z - (f.z_mm[i] + p * (at.x - cx) + q * (at.y - cy));
        // Rate of change of (ray height − plane height) along the ray.
        let g = ray.d.z - p * ray.d.x - q * ray.d.y;
        let nf = || self.normals[i];
        if f0 < -self.tol {
            return match entered {
                // Below this cell's plane on entry: the vertical wall on the shared edge,
                // facing back toward the cell the ray came from.
                Some((axis, step)) => {
                    let mut n = DVec3::ZERO;
                    n[axis] = -(step as f64);
                    Step::Hit { t: t0, n }
                }
                None if g < 0.0 => Step::Hit { t: t0, n: nf() },
                None => Step::Continue,
            };
        }
        if g < 0.0 {
            let t = t0 - f0.max(0.0) / g;
            if t <= t1 {
                return Step::Hit { t, n: nf() };
            }
        }
        Step::Continue
    }
}

pub(crate) struct RasterTile<'a> {
    pub r: HeightView<'a>,
    pub top: f64,
}

impl Tile for RasterTile<'_> {
    fn cell(&self) -> (f64, f64) {
        (self.r.dx_mm, self.r.dy_mm)
    }
    fn dims(&self) -> (usize, usize) {
        (self.r.nx, self.r.ny)
    }
    fn top(&self) -> f64 {
        self.top
    }
    fn visit(
        &self,
        ix: i64,
        iy: i64,
        (i0, j0): (usize, usize),
        ray: &Ray,
        t0: f64,
        t1: f64,
        _entered: Option<(usize, i64)>,
    ) -> Step {
        let r = self.r;
        let i1 = if i0 + 1 == r.nx { 0 } else { i0 + 1 };
        let j1 = if j0 + 1 == r.ny { 0 } else { j0 + 1 };
        let zat = |i: usize, j: usize| r.z_mm[j * r.nx + i] as f64;
        let (z00, z10, z01, z11) = (zat(i0, j0), zat(i1, j0), zat(i0, j1), zat(i1, j1));
        let (dx, dy) = (r.dx_mm, r.dy_mm);
        let (o, d) = (ray.o, ray.d);
        let (x0, y0) = (ix as f64 * dx, iy as f64 * dy);
        let u = |t: f64| (o.x + t * d.x - x0) / dx;
        let v = |t: f64| (o.y + t * d.y - y0) / dy;
        let (du, dv) = (d.x / dx, d.y / dy);
        // The diagonal u = v splits the cell's t-interval into at most two pieces.
        let mut cuts = [t0, t1, t1];
        let ds = du - dv;
        if ds != 0.0 {
            let td = t0 - (u(t0) - v(t0)) / ds;
            if td > t0 && td < t1 {
                cuts = [t0, td, t1];
            }
        }
        for k in 0..2 {
            let (ta, tb) = (cuts[k], cuts[k + 1]);
            if k == 1 && ta >= tb {
                break;
            }
            let tm = if tb.is_finite() {
                0.5 * (ta + tb)
            } else {
                ta + 1.0
            };
            // Lower triangle (u ≥ v): corners 00, 10, 11; upper: 00, 01, 11.
            let (a, b) = if u(tm) >= v(tm) {
                (z10 - z00, z11 - z10)
            } else {
                (z11 - z01, z01 - z00)
            };
            let fa = o.z + ta * d.z - (z00 + a * u(ta) + b * v(ta));
            let g = d.z - a * du - b * dv;
            if g < 0.0 {
                let t = ta - fa.max(0.0) / g;
                if t <= tb {
                    let n = DVec3::new(-a / dx, -b / dy, 1.0).normalize();
                    return Step::Hit { t, n };
                }
            }
        }
        Step::Continue
    }
}

/// ⌊x⌋ as a cell index (saturating, as `x.floor() as i64`), by truncation corrected for
/// negative x: `f64::floor` is a libm call on the baseline x86-64 target (no `roundsd`),
/// which LLVM hoists out of any branch around it, and this runs twice per segment.
#[inline]
fn cell_index(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `i.rem_euclid(n)` without the integer division when i is already in [0, n).
#[inline]
fn wrap_index(i: i64, n: usize) -> usize {
    if (0..n as i64).contains(&i) {
        i as usize
    } else {
        i.rem_euclid(n as i64) as usize
    }
}

/// Walk the ray through the cells until it hits the surface or leaves the height range.
pub(crate) fn trace_segment<T: Tile>(tile: &T, ray: &Ray) -> Segment {
    let (cx, cy) = tile.cell();
    let (o, d) = (ray.o, ray.d);
    let top = tile.top();
    let mut ix = cell_index(o.x / cx);
    let mut iy = cell_index(o.y / cy);
    // The cell's index inside the period, stepped with the walk (no division per cell).
    let (nx, ny) = tile.dims();
    let mut wx = wrap_index(ix, nx);
    let mut wy = wrap_index(iy, ny);
    let step = |w: usize, s: i64, n: usize| -> usize {
        if s > 0 {
            if w + 1 == n {
                0
            } else {
                w + 1
            }
        } else if w == 0 {
            n - 1
        } else {
            w - 1
        }
    };
    // One division per axis: t = (boundary − o)·(1/d).
    let axis_setup = |o: f64, d: f64, c: f64, i: i64| -> (i64, f64, f64) {
        if d > 0.0 {
            let inv = 1.0 / d;
            (1, ((((i + 1) as f64) * c - o) * inv).max(0.0), c * inv)
        } else if d < 0.0 {
            let inv = 1.0 / d;
            (-1, (((i as f64) * c - o) * inv).max(0.0), -c * inv)
        } else {
            (0, f64::INFINITY, f64::INFINITY)
        }
    };
    let (sx, mut tmx, tdx) = axis_setup(o.x, d.x, cx, ix);
    let (sy, mut tmy, tdy) = axis_setup(o.y, d.y, cy, iy);
    let mut t0 = 0.0;
    let mut entered = None;
    for _ in 0..MAX_STEPS {
        if d.z >= 0.0 && o.z + t0 * d.z > top {
            return Segment::Exit;
        }
        let t1 = tmx.min(tmy);
        if let Step::Hit { t, n } = tile.visit(ix, iy, (wx, wy), ray, t0, t1, entered) {
            return Segment::Hit { t, n };
        }
        if !t1.is_finite() {
            // Vertical ray that missed its cell's surface: it is going up.
            return if d.z > 0.0 {
                Segment::Exit
            } else {
                Segment::Lost
            };
        }
        if tmx < tmy {
            ix += sx;
            wx = step(wx, sx, nx);
            t0 = tmx;
            tmx += tdx;
            entered = Some((0, sx));
        } else {
            iy += sy;
            wy = step(wy, sy, ny);
            t0 = tmy;
            tmy += tdy;
            entered = Some((1, sy));
        }
    }
    if d.z > 0.0 {
        Segment::Exit
    } else {
        Segment::Lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::HeightRaster;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    fn field(w: usize, h: usize, s: f64, p: &[f64], q: &[f64], z: &[f64]) -> FacetField {
        FacetField {
            w,
            h,
            facet_size_mm: s,
            p: p.to_vec(),
            q: q.to_vec(),
            z_mm: z.to_vec(),
        }
    }

    /// Brute-force first hit: march along the ray against an independent height function,
    /// then bisect on the sign of (ray height − surface height).
    fn march(height: &dyn Fn(f64, f64) -> f64, o: DVec3, d: DVec3, dt: f64) -> f64 {
        let below = |t: f64| {
            let x = o + t * d;
            x.z < height(x.x, x.y)
        };
        let mut t = 0.0;
        while !below(t + dt) {
            t += dt;
        }
        let (mut lo, mut hi) = (t, t + dt);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if below(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        0.5 * (lo + hi)
    }

    fn random_rays(n: usize, top: f64, period: (f64, f64), seed: u64) -> Vec<Ray> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let d = DVec3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    -rng.gen_range(0.4..1.0),
                )
                .normalize();
                let o = DVec3::new(
                    rng.gen::<f64>() * period.0,
                    rng.gen::<f64>() * period.1,
                    top + 0.01,
                );
                Ray { o, d }
            })
            .collect()
    }

    #[test]
    fn cell_index_is_the_floor() {
        let mut rng = Pcg64::seed_from_u64(4);
        for x in [
            0.0,
            -0.0,
            1.0,
            -1.0,
            2.5,
            -2.5,
            1e-300,
            -1e-300,
            29.999999999,
            -7.0,
            -1e300,
            1e300,
            f64::NAN,
        ] {
            assert_eq!(cell_index(x), x.floor() as i64, "{x}");
        }
        for _ in 0..10_000 {
            let x = rng.gen_range(-100.0..100.0);
            assert_eq!(cell_index(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn facet_walk_matches_brute_force_march() {
        let mut rng = Pcg64::seed_from_u64(7);
        let n = 9;
        let p: Vec<f64> = (0..n).map(|_| rng.gen_range(-0.6..0.6)).collect();
        let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-0.6..0.6)).collect();
        let z: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..0.4)).collect();
        let f = field(3, 3, 1.0, &p, &q, &z);
        let tile = FacetTile::new(&f, f.top_mm(), 1e-12);
        let h = |x: f64, y: f64| f.height_at(x, y);
        let mut walls = 0;
        for ray in random_rays(300, f.top_mm(), (3.0, 3.0), 1) {
            let Segment::Hit { t, n } = trace_segment(&tile, &ray) else {
                panic!("downward ray must hit");
            };
            let tb = march(&h, ray.o, ray.d, 1e-3);
            assert!((t - tb).abs() < 1e-7, "dda {t} vs march {tb}");
            if n.z == 0.0 {
                walls += 1;
                assert!(n.dot(ray.d) < 0.0, "wall faces the ray");
            }
        }
        assert!(walls > 10, "the test must exercise walls ({walls})");
    }

    /// Independent height of the two-triangle raster surface at (x, y).
    fn tri_height(r: &HeightRaster, x: f64, y: f64) -> f64 {
        let fx = (x / r.dx_mm).floor();
        let fy = (y / r.dy_mm).floor();
        let (u, v) = (x / r.dx_mm - fx, y / r.dy_mm - fy);
        let i = (fx as i64).rem_euclid(r.nx as i64) as usize;
        let j = (fy as i64).rem_euclid(r.ny as i64) as usize;
        let z = |a: usize, b: usize| r.z_mm[(b % r.ny) * r.nx + a % r.nx] as f64;
        let (z00, z10, z01, z11) = (z(i, j), z(i + 1, j), z(i, j + 1), z(i + 1, j + 1));
        // Barycentric interpolation over the triangle containing (u, v).
        if u >= v {
            z00 * (1.0 - u) + z10 * (u - v) + z11 * v
        } else {
            z00 * (1.0 - v) + z01 * (v - u) + z11 * u
        }
    }

    #[test]
    fn raster_walk_matches_brute_force_march() {
        let mut rng = Pcg64::seed_from_u64(3);
        let (nx, ny) = (7, 5);
        let z: Vec<f32> = (0..nx * ny).map(|_| rng.gen_range(0.0..0.3)).collect();
        let r = HeightRaster {
            nx,
            ny,
            dx_mm: 0.2,
            dy_mm: 0.25,
            z_mm: z,
        };
        let top = r.z_mm.iter().cloned().fold(f32::MIN, f32::max) as f64;
        let tile = RasterTile { r: r.view(), top };
        let h = |x: f64, y: f64| tri_height(&r, x, y);
        for ray in random_rays(300, top, (1.4, 1.25), 2) {
            let Segment::Hit { t, n } = trace_segment(&tile, &ray) else {
                panic!("downward ray must hit");
            };
            let tb = march(&h, ray.o, ray.d, 2e-4);
            assert!((t - tb).abs() < 1e-7, "dda {t} vs march {tb}");
            assert!(n.z > 0.0);
        }
    }
}
