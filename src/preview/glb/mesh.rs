//! The preview's triangle meshes, in glint's frame (mm, z-up): the designed tile as a closed
//! solid (facet planes, the walls between them, sides and floor) and the as-milled raster.

use glam::DVec3;

use super::MILLED_MAX_GRID;
use crate::preview::{check_finite, PreviewError};
use crate::types::{FacetField, HeightView};

/// Height differences below this (mm) are treated as "the planes meet": no wall.
const WALL_EPS_MM: f64 = 1e-6;

/// Triangle soup with per-vertex normals, in glint's frame (mm, z-up).
#[derive(Default)]
pub(super) struct MeshBuf {
    pub pos: Vec<[f64; 3]>,
    pub nrm: Vec<[f64; 3]>,
    pub idx: Vec<u32>,
}

/// `a` scaled to length 1. Divides by the length (glam's `normalize` multiplies by its
/// reciprocal, which rounds differently and would change the preview's bytes).
fn unit(a: DVec3) -> DVec3 {
    a / a.length()
}

impl MeshBuf {
    /// Adds a planar convex polygon with one (flat-shading) normal. The fan triangles are
    /// wound so that their geometric normal agrees with `normal` (counter-clockwise seen
    /// from the side the normal points to), and slivers below `min_area2` (twice the area,
    /// mm²) are dropped so the validator never sees degenerate triangles.
    fn polygon(&mut self, verts: &[[f64; 3]], normal: [f64; 3], min_area2: f64) {
        let n = unit(DVec3::from(normal));
        let base = self.pos.len() as u32;
        let mut tris = Vec::new();
        let v0 = DVec3::from(verts[0]);
        for k in 1..verts.len().saturating_sub(1) {
            let c = (DVec3::from(verts[k]) - v0).cross(DVec3::from(verts[k + 1]) - v0);
            let d = c.dot(n);
            if d.abs() <= min_area2 {
                continue;
            }
            let (a, b) = if d > 0.0 { (k, k + 1) } else { (k + 1, k) };
            tris.extend_from_slice(&[base, base + a as u32, base + b as u32]);
        }
        if tris.is_empty() {
            return;
        }
        for v in verts {
            self.pos.push(*v);
            self.nrm.push(n.to_array());
        }
        self.idx.extend_from_slice(&tris);
    }
}

/// Wall between two facet planes along a shared edge P0→P1 (x, y in mm); `a` and `b` are
/// the heights of the two planes at P0 and P1, `toward_b` the horizontal unit vector from
/// facet A to facet B. Where A is higher the exposed wall faces B, and vice versa; if the
/// planes cross inside the edge the wall is two triangles meeting at the crossing.
pub(super) fn edge_wall(
    m: &mut MeshBuf,
    p0: [f64; 2],
    p1: [f64; 2],
    a: [f64; 2],
    b: [f64; 2],
    toward_b: [f64; 3],
    min_area2: f64,
) {
    let d0 = a[0] - b[0];
    let d1 = a[1] - b[1];
    let z0 = d0.abs() <= WALL_EPS_MM;
    let z1 = d1.abs() <= WALL_EPS_MM;
    if z0 && z1 {
        return;
    }
    let v = |p: [f64; 2], z: f64| [p[0], p[1], z];
    let facing = |d: f64| {
        if d > 0.0 {
            toward_b
        } else {
            [-toward_b[0], -toward_b[1], -toward_b[2]]
        }
    };
    if z0 || z1 || (d0 > 0.0) == (d1 > 0.0) {
        let mut poly = Vec::with_capacity(4);
        poly.push(v(p0, a[0].max(b[0])));
        poly.push(v(p1, a[1].max(b[1])));
        if !z1 {
            poly.push(v(p1, a[1].min(b[1])));
        }
        if !z0 {
            poly.push(v(p0, a[0].min(b[0])));
        }
        let d = if z0 { d1 } else { d0 };
        m.polygon(&poly, facing(d), min_area2);
    } else {
        let t = d0 / (d0 - d1);
        let c = [p0[0] + t * (p1[0] - p0[0]), p0[1] + t * (p1[1] - p0[1])];
        let zc = a[0] + t * (a[1] - a[0]);
        m.polygon(
            &[v(p0, a[0].max(b[0])), v(c, zc), v(p0, a[0].min(b[0]))],
            facing(d0),
            min_area2,
        );
        m.polygon(
            &[v(c, zc), v(p1, a[1].max(b[1])), v(p1, a[1].min(b[1]))],
            facing(d1),
            min_area2,
        );
    }
}

pub(super) fn validate_facets(f: &FacetField) -> Result<(), PreviewError> {
    let n = f.w.checked_mul(f.h).unwrap_or(0);
    if f.w == 0 || f.h == 0 || n == 0 || n > 4_000_000 {
        return Err(PreviewError::BadSize {
            what: "facet grid",
            value: f.w.max(f.h),
        });
    }
    for (what, len) in [
        ("facet p", f.p.len()),
        ("facet q", f.q.len()),
        ("facet z_mm", f.z_mm.len()),
    ] {
        if len != n {
            return Err(PreviewError::LengthMismatch {
                what,
                expected: n,
                got: len,
            });
        }
    }
    if !(f.facet_size_mm.is_finite() && f.facet_size_mm > 0.0) {
        return Err(PreviewError::BadValue {
            what: "facet_size_mm",
            value: f.facet_size_mm,
        });
    }
    for i in 0..n {
        check_finite("facet p", f.p[i])?;
        check_finite("facet q", f.q[i])?;
        check_finite("facet z_mm", f.z_mm[i])?;
    }
    Ok(())
}

/// The designed tile as a closed solid (see the module docs), in glint's frame.
pub(super) fn tile_mesh(f: &FacetField, floor: f64) -> MeshBuf {
    let s = f.facet_size_mm;
    let min_area2 = 1e-9 * s * s;
    let mut m = MeshBuf::default();
    let (w, h) = (f.w, f.h);
    let corner = |i: usize, x: f64, y: f64| f.plane_height(i, x, y);
    // Top faces: one plane per facet, normal (−p, −q, 1) (DESIGN.md §1).
    for fy in 0..h {
        for fx in 0..w {
            let i = fy * w + fx;
            let (x0, x1) = (fx as f64 * s, (fx + 1) as f64 * s);
            let (y0, y1) = (fy as f64 * s, (fy + 1) as f64 * s);
            let verts = [
                [x0, y0, corner(i, x0, y0)],
                [x1, y0, corner(i, x1, y0)],
                [x1, y1, corner(i, x1, y1)],
                [x0, y1, corner(i, x0, y1)],
            ];
            m.polygon(&verts, [-f.p[i], -f.q[i], 1.0], 0.0);
        }
    }
    // Interior walls along x (between (fx, fy) and (fx+1, fy)) and along y.
    for fy in 0..h {
        for fx in 0..w {
            let i = fy * w + fx;
            let (y0, y1) = (fy as f64 * s, (fy + 1) as f64 * s);
            let (x0, x1) = (fx as f64 * s, (fx + 1) as f64 * s);
            if fx + 1 < w {
                let j = i + 1;
                edge_wall(
                    &mut m,
                    [x1, y0],
                    [x1, y1],
                    [corner(i, x1, y0), corner(i, x1, y1)],
                    [corner(j, x1, y0), corner(j, x1, y1)],
                    [1.0, 0.0, 0.0],
                    min_area2,
                );
            }
            if fy + 1 < h {
                let j = i + w;
                edge_wall(
                    &mut m,
                    [x0, y1],
                    [x1, y1],
                    [corner(i, x0, y1), corner(i, x1, y1)],
                    [corner(j, x0, y1), corner(j, x1, y1)],
                    [0.0, 1.0, 0.0],
                    min_area2,
                );
            }
        }
    }
    // Outer side walls from the surface down to the floor; the floor plays facet B.
    let (tw, th) = (w as f64 * s, h as f64 * s);
    for fy in 0..h {
        let (y0, y1) = (fy as f64 * s, (fy + 1) as f64 * s);
        let left = fy * w;
        let right = fy * w + w - 1;
        edge_wall(
            &mut m,
            [0.0, y0],
            [0.0, y1],
            [corner(left, 0.0, y0), corner(left, 0.0, y1)],
            [floor, floor],
            [-1.0, 0.0, 0.0],
            min_area2,
        );
        edge_wall(
            &mut m,
            [tw, y0],
            [tw, y1],
            [corner(right, tw, y0), corner(right, tw, y1)],
            [floor, floor],
            [1.0, 0.0, 0.0],
            min_area2,
        );
    }
    for fx in 0..w {
        let (x0, x1) = (fx as f64 * s, (fx + 1) as f64 * s);
        let front = fx;
        let back = (h - 1) * w + fx;
        edge_wall(
            &mut m,
            [x0, 0.0],
            [x1, 0.0],
            [corner(front, x0, 0.0), corner(front, x1, 0.0)],
            [floor, floor],
            [0.0, -1.0, 0.0],
            min_area2,
        );
        edge_wall(
            &mut m,
            [x0, th],
            [x1, th],
            [corner(back, x0, th), corner(back, x1, th)],
            [floor, floor],
            [0.0, 1.0, 0.0],
            min_area2,
        );
    }
    // Floor.
    m.polygon(
        &[
            [0.0, 0.0, floor],
            [tw, 0.0, floor],
            [tw, th, floor],
            [0.0, th, floor],
        ],
        [0.0, 0.0, -1.0],
        0.0,
    );
    m
}

pub(super) fn validate_raster(r: &HeightView) -> Result<(), PreviewError> {
    if r.nx < 2 || r.ny < 2 {
        return Err(PreviewError::BadSize {
            what: "milled raster",
            value: r.nx.min(r.ny),
        });
    }
    let n = r.nx.checked_mul(r.ny).ok_or(PreviewError::BadSize {
        what: "milled raster",
        value: r.nx.max(r.ny),
    })?;
    if r.z_mm.len() != n {
        return Err(PreviewError::LengthMismatch {
            what: "milled raster z_mm",
            expected: n,
            got: r.z_mm.len(),
        });
    }
    for (what, d) in [("raster dx_mm", r.dx_mm), ("raster dy_mm", r.dy_mm)] {
        if !(d.is_finite() && d > 0.0) {
            return Err(PreviewError::BadValue { what, value: d });
        }
    }
    if let Some(z) = r.z_mm.iter().find(|z| !z.is_finite()) {
        return Err(PreviewError::BadValue {
            what: "raster z_mm",
            value: *z as f64,
        });
    }
    Ok(())
}

/// Indices kept when decimating `n` samples to at most `max`: evenly strided, always
/// including the last so the decimated sheet spans the full raster.
pub(super) fn decimate(n: usize, max: usize) -> Vec<usize> {
    let stride = n.div_ceil(max.max(2) - 1).max(1);
    let mut v: Vec<usize> = (0..n).step_by(stride).collect();
    if *v.last().unwrap_or(&0) != n - 1 {
        v.push(n - 1);
    }
    v
}

/// The as-milled raster as a smooth-shaded height sheet (decimated), glint frame.
pub(super) fn raster_mesh(r: &HeightView) -> MeshBuf {
    let xs = decimate(r.nx, MILLED_MAX_GRID);
    let ys = decimate(r.ny, MILLED_MAX_GRID);
    let z = |i: usize, j: usize| r.z_mm[j * r.nx + i] as f64;
    let mut m = MeshBuf::default();
    for (b, &j) in ys.iter().enumerate() {
        for (a, &i) in xs.iter().enumerate() {
            // Central differences on the decimated grid (one-sided at the border).
            let (ia, ib) = (xs[a.saturating_sub(1)], xs[(a + 1).min(xs.len() - 1)]);
            let (ja, jb) = (ys[b.saturating_sub(1)], ys[(b + 1).min(ys.len() - 1)]);
            let p = (z(ib, j) - z(ia, j)) / ((ib - ia) as f64 * r.dx_mm);
            let q = (z(i, jb) - z(i, ja)) / ((jb - ja) as f64 * r.dy_mm);
            m.pos
                .push([i as f64 * r.dx_mm, j as f64 * r.dy_mm, z(i, j)]);
            m.nrm.push(unit(DVec3::new(-p, -q, 1.0)).to_array());
        }
    }
    let nx = xs.len() as u32;
    for b in 0..ys.len() as u32 - 1 {
        for a in 0..nx - 1 {
            let v00 = b * nx + a;
            let (v10, v01, v11) = (v00 + 1, v00 + nx, v00 + nx + 1);
            // Counter-clockwise seen from +z.
            m.idx.extend_from_slice(&[v00, v10, v11, v00, v11, v01]);
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimate_keeps_ends_and_limit() {
        for n in [2usize, 3, 199, 200, 201, 457, 1000] {
            let d = decimate(n, 200);
            assert_eq!(d[0], 0);
            assert_eq!(*d.last().unwrap(), n - 1);
            assert!(d.len() <= 201, "{n}: {}", d.len());
            assert!(d.windows(2).all(|w| w[1] > w[0]));
        }
    }

    #[test]
    fn crossing_planes_make_two_wall_triangles() {
        // Two facets whose planes cross in the middle of their shared edge.
        let f = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.0, 0.0],
            q: vec![0.5, -0.5],
            z_mm: vec![0.0, 0.0],
        };
        let mut m = MeshBuf::default();
        let s = 1.0;
        edge_wall(
            &mut m,
            [s, 0.0],
            [s, s],
            [f.plane_height(0, s, 0.0), f.plane_height(0, s, s)],
            [f.plane_height(1, s, 0.0), f.plane_height(1, s, s)],
            [1.0, 0.0, 0.0],
            1e-9,
        );
        assert_eq!(m.pos.len(), 6);
        assert_eq!(m.idx.len(), 6);
        // First piece: B higher → faces −x; second: A higher → faces +x.
        assert_eq!(m.nrm[0], [-1.0, 0.0, 0.0]);
        assert_eq!(m.nrm[3], [1.0, 0.0, 0.0]);
        for t in m.idx.chunks(3) {
            let (a, b, c) = (
                m.pos[t[0] as usize],
                m.pos[t[1] as usize],
                m.pos[t[2] as usize],
            );
            let (a, b, c) = (DVec3::from(a), DVec3::from(b), DVec3::from(c));
            let g = (b - a).cross(c - a);
            assert!(g.dot(DVec3::from(m.nrm[t[0] as usize])) > 0.0, "winding");
        }
    }
}
