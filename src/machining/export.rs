//! Exports of the designed surface: a closed binary STL (for CAM packages and slicers) and a
//! 16-bit gray PNG height map (for image-to-gcode style tools).

use std::io::Write;

use glam::DVec3;

use super::{invalid, MachiningError};
use crate::types::{FacetField, HeightRaster};

type V3 = [f64; 3];

/// Triangle emitter that orients each triangle towards a wanted outward direction and
/// hands it on (to a counter or a writer: the triangles are never collected).
struct Mesh<'a> {
    emit: &'a mut dyn FnMut([V3; 3]),
}

impl Mesh<'_> {
    fn tri(&mut self, a: V3, b: V3, c: V3, out: V3) {
        let (a3, b3, c3) = (DVec3::from(a), DVec3::from(b), DVec3::from(c));
        let d = (b3 - a3).cross(c3 - a3).dot(DVec3::from(out));
        if d > 0.0 {
            (self.emit)([a, b, c]);
        } else if d < 0.0 {
            (self.emit)([a, c, b]);
        }
    }

    /// Fan a polygon ring around an apex that is not on it.
    fn fan(&mut self, apex: V3, ring: &[V3], closed: bool, out: V3) {
        let n = ring.len();
        let m = if closed { n } else { n.saturating_sub(1) };
        for k in 0..m {
            self.tri(apex, ring[k], ring[(k + 1) % n], out);
        }
    }

    /// Triangulate the region between two vertical chains (bottom → top) on two parallel
    /// vertical lines by zipping them.
    fn ladder(&mut self, p: &[V3], q: &[V3], out: V3) {
        let (mut i, mut j) = (0, 0);
        while i + 1 < p.len() || j + 1 < q.len() {
            let adv_p = if i + 1 >= p.len() {
                false
            } else if j + 1 >= q.len() {
                true
            } else {
                p[i + 1][2] <= q[j + 1][2]
            };
            if adv_p {
                self.tri(p[i], p[i + 1], q[j], out);
                i += 1;
            } else {
                self.tri(p[i], q[j], q[j + 1], out);
                j += 1;
            }
        }
    }
}

/// Closed binary STL of one tile: the facet planes, the vertical walls between them, four
/// sides and a flat bottom 10 % of the depth (at least 0.5 mm) below the lowest point.
/// Watertight: vertices on the vertical line through each facet corner are shared by all
/// faces meeting there, and walls whose two edges cross are split at the crossing, which
/// also becomes a vertex of both facets. Facets are fanned from their centres, so no
/// triangle is degenerate. Deterministic bytes.
pub fn stl(facets: &FacetField) -> Result<Vec<u8>, MachiningError> {
    let mut out = Vec::new();
    write_stl(facets, &mut out)?;
    Ok(out)
}

/// [`stl`] streamed to `out`. The header holds the triangle count, so the mesh is generated
/// twice, once to count and once to write; neither pass keeps the triangles, so memory is
/// the facets' corner lists, not the file. Returns the number of triangles.
pub fn write_stl(facets: &FacetField, out: &mut dyn Write) -> Result<u32, MachiningError> {
    let mut count: u64 = 0;
    stl_triangles(facets, &mut |_| count += 1)?;
    let n =
        u32::try_from(count).map_err(|_| invalid("facet field", "too many triangles for STL"))?;
    let mut head = [b' '; 80];
    let title = b"glint facet tile (mm)";
    head[..title.len()].copy_from_slice(title);
    let io = |e: std::io::Error| MachiningError::Io(e.to_string());
    out.write_all(&head).map_err(io)?;
    out.write_all(&n.to_le_bytes()).map_err(io)?;
    let mut failed = None;
    let mut record = Vec::with_capacity(50);
    stl_triangles(facets, &mut |t| {
        if failed.is_none() {
            record.clear();
            stl_record(&t, &mut record);
            failed = out.write_all(&record).err();
        }
    })?;
    match failed {
        Some(e) => Err(io(e)),
        None => Ok(n),
    }
}

/// One binary STL record: the unit normal from the f32 vertices, the vertices, no
/// attributes.
fn stl_record(t: &[V3; 3], out: &mut Vec<u8>) {
    let v: Vec<[f32; 3]> = t
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    let e1 = [v[1][0] - v[0][0], v[1][1] - v[0][1], v[1][2] - v[0][2]];
    let e2 = [v[2][0] - v[0][0], v[2][1] - v[0][1], v[2][2] - v[0][2]];
    let nn = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let l = (nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]).sqrt();
    for c in nn {
        let c = if l > 0.0 { c / l } else { 0.0 };
        out.extend_from_slice(&c.to_le_bytes());
    }
    for p in &v {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    out.extend_from_slice(&0u16.to_le_bytes());
}

/// Every triangle of the closed tile solid, in file order.
fn stl_triangles(facets: &FacetField, emit: &mut dyn FnMut([V3; 3])) -> Result<(), MachiningError> {
    super::check_facets(facets)?;
    let (w, h, s) = (facets.w, facets.h, facets.facet_size_mm);
    let top = facets.top_mm();
    let bottom = facets.bottom_mm();
    let zb = bottom - (0.1 * (top - bottom)).max(0.5);
    let fid = |x: usize, y: usize| y * w + x;
    // Height of facet (x, y) at corner (a, b).
    let ch = |x: usize, y: usize, a: usize, b: usize| {
        facets.plane_height(fid(x, y), a as f64 * s, b as f64 * s)
    };
    // Sorted distinct heights on the vertical line through each corner.
    let mut corner: Vec<Vec<f64>> = vec![Vec::new(); (w + 1) * (h + 1)];
    for b in 0..=h {
        for a in 0..=w {
            let v = &mut corner[b * (w + 1) + a];
            for (dx, dy) in [(0usize, 0usize), (1, 0), (0, 1), (1, 1)] {
                if a >= dx && b >= dy && a - dx < w && b - dy < h {
                    v.push(ch(a - dx, b - dy, a, b));
                }
            }
            if a == 0 || b == 0 || a == w || b == h {
                v.push(zb);
            }
            v.sort_by(f64::total_cmp);
            v.dedup();
        }
    }
    let pt = |a: usize, b: usize, z: f64| [a as f64 * s, b as f64 * s, z];
    let chain = |a: usize, b: usize, z0: f64, z1: f64| -> Vec<V3> {
        let (lo, hi) = (z0.min(z1), z0.max(z1));
        corner[b * (w + 1) + a]
            .iter()
            .filter(|&&z| z >= lo && z <= hi)
            .map(|&z| pt(a, b, z))
            .collect()
    };
    let mut mesh = Mesh { emit };
    // Walls: edge from corner P to corner Q; facet A on the low side (−x / −y), B on the
    // high side; `n` is the unit normal pointing from A to B. Returns the crossing point.
    let wall = |mesh: &mut Mesh,
                p: (usize, usize),
                q: (usize, usize),
                a: [f64; 2],
                b: [f64; 2],
                n: V3|
     -> Option<V3> {
        let (d0, d1) = (a[0] - b[0], a[1] - b[1]);
        let dir = |d: f64| if d > 0.0 { n } else { [-n[0], -n[1], -n[2]] };
        let cp = chain(p.0, p.1, a[0], b[0]);
        let cq = chain(q.0, q.1, a[1], b[1]);
        if d0 * d1 < 0.0 {
            let t = d0 / (d0 - d1);
            let (pp, qq) = (pt(p.0, p.1, 0.0), pt(q.0, q.1, 0.0));
            let x = [
                pp[0] + t * (qq[0] - pp[0]),
                pp[1] + t * (qq[1] - pp[1]),
                a[0] + t * (a[1] - a[0]),
            ];
            mesh.fan(x, &cp, false, dir(d0));
            mesh.fan(x, &cq, false, dir(d1));
            Some(x)
        } else {
            if d0 != 0.0 || d1 != 0.0 {
                mesh.ladder(&cp, &cq, dir(if d0 != 0.0 { d0 } else { d1 }));
            }
            None
        }
    };
    // Crossings on the edge east of facet (x, y) and north of it.
    let mut east: Vec<Option<V3>> = vec![None; w * h];
    let mut north: Vec<Option<V3>> = vec![None; w * h];
    for y in 0..h {
        for x in 0..w {
            if x + 1 < w {
                let a = [ch(x, y, x + 1, y), ch(x, y, x + 1, y + 1)];
                let b = [ch(x + 1, y, x + 1, y), ch(x + 1, y, x + 1, y + 1)];
                east[fid(x, y)] =
                    wall(&mut mesh, (x + 1, y), (x + 1, y + 1), a, b, [1.0, 0.0, 0.0]);
            }
            if y + 1 < h {
                let a = [ch(x, y, x, y + 1), ch(x, y, x + 1, y + 1)];
                let b = [ch(x, y + 1, x, y + 1), ch(x, y + 1, x + 1, y + 1)];
                north[fid(x, y)] =
                    wall(&mut mesh, (x, y + 1), (x + 1, y + 1), a, b, [0.0, 1.0, 0.0]);
            }
        }
    }
    // Sides: walls against a virtual facet at the bottom height.
    for x in 0..w {
        let a = [ch(x, 0, x, 0), ch(x, 0, x + 1, 0)];
        wall(&mut mesh, (x, 0), (x + 1, 0), [zb, zb], a, [0.0, 1.0, 0.0]);
        let a = [ch(x, h - 1, x, h), ch(x, h - 1, x + 1, h)];
        wall(&mut mesh, (x, h), (x + 1, h), a, [zb, zb], [0.0, 1.0, 0.0]);
    }
    for y in 0..h {
        let a = [ch(0, y, 0, y), ch(0, y, 0, y + 1)];
        wall(&mut mesh, (0, y), (0, y + 1), [zb, zb], a, [1.0, 0.0, 0.0]);
        let a = [ch(w - 1, y, w, y), ch(w - 1, y, w, y + 1)];
        wall(&mut mesh, (w, y), (w, y + 1), a, [zb, zb], [1.0, 0.0, 0.0]);
    }
    // Facet tops: CCW ring of corners plus crossings on the shared edges, fanned from the
    // centre.
    for y in 0..h {
        for x in 0..w {
            let i = fid(x, y);
            let mut ring = vec![pt(x, y, ch(x, y, x, y))];
            if y > 0 {
                ring.extend(north[fid(x, y - 1)]);
            }
            ring.push(pt(x + 1, y, ch(x, y, x + 1, y)));
            ring.extend(east[i]);
            ring.push(pt(x + 1, y + 1, ch(x, y, x + 1, y + 1)));
            ring.extend(north[i]);
            ring.push(pt(x, y + 1, ch(x, y, x, y + 1)));
            if x > 0 {
                ring.extend(east[fid(x - 1, y)]);
            }
            let c = [(x as f64 + 0.5) * s, (y as f64 + 0.5) * s, facets.z_mm[i]];
            mesh.fan(c, &ring, true, [0.0, 0.0, 1.0]);
        }
    }
    // Bottom: ring of all boundary corners at zb.
    let mut ring = Vec::new();
    for a in 0..w {
        ring.push(pt(a, 0, zb));
    }
    for b in 0..h {
        ring.push(pt(w, b, zb));
    }
    for a in (1..=w).rev() {
        ring.push(pt(a, h, zb));
    }
    for b in (1..=h).rev() {
        ring.push(pt(0, b, zb));
    }
    let c = [w as f64 * s / 2.0, h as f64 * s / 2.0, zb];
    mesh.fan(c, &ring, true, [0.0, 0.0, -1.0]);
    Ok(())
}

/// 16-bit grayscale PNG of a height raster: black = lowest, white = highest, linear in z;
/// image row 0 is the raster's highest y (images run top-down, y runs up). The z range is
/// not stored in the PNG; take it from the raster. Deterministic bytes (fixed encoder
/// settings).
pub fn heightmap_png16(raster: &HeightRaster) -> Result<Vec<u8>, MachiningError> {
    let mut out = Vec::new();
    write_heightmap_png16(raster, &mut out)?;
    Ok(out)
}

/// [`heightmap_png16`] written to `out`.
pub fn write_heightmap_png16(
    raster: &HeightRaster,
    out: &mut dyn Write,
) -> Result<(), MachiningError> {
    let (nx, ny) = (raster.nx, raster.ny);
    if nx == 0 || ny == 0 || raster.z_mm.len() != nx * ny {
        return Err(invalid(
            "height raster",
            format!(
                "{nx}×{ny} needs {} heights, got {}",
                nx * ny,
                raster.z_mm.len()
            ),
        ));
    }
    let rows = |j: usize, row: &mut [f32]| row.copy_from_slice(&raster.z_mm[j * nx..(j + 1) * nx]);
    write_heightmap_png16_rows(nx, ny, rows, out)
}

/// Bytes of IDAT data the PNG encoder buffers before it writes a chunk.
const PNG_CHUNK_BYTES: usize = 1 << 20;

/// [`heightmap_png16`] of a raster given row by row: `row(j, out)` fills row j (y = j·dy,
/// `nx` heights). Rows are read twice (once for the z range, once to encode them) and never
/// held together; the `png` crate's stream writer filters and compresses each row as it
/// comes and writes IDAT chunks of [`PNG_CHUNK_BYTES`], so the image is never whole in
/// memory, neither raw nor compressed.
pub fn write_heightmap_png16_rows(
    nx: usize,
    ny: usize,
    row: impl FnMut(usize, &mut [f32]),
    out: &mut dyn Write,
) -> Result<(), MachiningError> {
    png16_rows_in_chunks(nx, ny, row, PNG_CHUNK_BYTES, out)
}

/// [`write_heightmap_png16_rows`] with IDAT chunks of `chunk_bytes`.
fn png16_rows_in_chunks(
    nx: usize,
    ny: usize,
    mut row: impl FnMut(usize, &mut [f32]),
    chunk_bytes: usize,
    out: &mut dyn Write,
) -> Result<(), MachiningError> {
    if nx == 0 || ny == 0 {
        return Err(invalid("height raster", format!("{nx}×{ny} is empty")));
    }
    let (w32, h32) = (
        u32::try_from(nx).map_err(|_| invalid("height raster", "too wide"))?,
        u32::try_from(ny).map_err(|_| invalid("height raster", "too tall"))?,
    );
    let mut z = vec![0f32; nx];
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for j in 0..ny {
        row(j, &mut z);
        if z.iter().any(|v| !v.is_finite()) {
            return Err(invalid("height raster", "non-finite height"));
        }
        lo = z.iter().cloned().fold(lo, f32::min);
        hi = z.iter().cloned().fold(hi, f32::max);
    }
    let (lo, hi) = (lo as f64, hi as f64);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let encode = |e: png::EncodingError| MachiningError::Encode(e.to_string());
    let mut enc = png::Encoder::new(out, w32, h32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Sixteen);
    enc.set_compression(png::Compression::Default);
    let mut wr = enc.write_header().map_err(encode)?;
    let mut stream = wr.stream_writer_with_size(chunk_bytes).map_err(encode)?;
    let mut bytes = vec![0u8; nx * 2];
    // Image row 0 is the highest y.
    for j in (0..ny).rev() {
        row(j, &mut z);
        for (b, &v) in bytes.chunks_exact_mut(2).zip(&z) {
            let v = ((v as f64 - lo) / span * 65535.0).round() as u16;
            b.copy_from_slice(&v.to_be_bytes());
        }
        stream
            .write_all(&bytes)
            .map_err(|e| MachiningError::Encode(e.to_string()))?;
    }
    stream.finish().map_err(encode)?;
    wr.finish().map_err(encode)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::random_field;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;
    use std::collections::HashMap;

    fn parse(bytes: &[u8]) -> Vec<[[f32; 3]; 3]> {
        let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as usize;
        assert_eq!(bytes.len(), 84 + 50 * n);
        (0..n)
            .map(|t| {
                let base = 84 + 50 * t + 12;
                let f = |k: usize| {
                    f32::from_le_bytes(bytes[base + 4 * k..base + 4 * k + 4].try_into().unwrap())
                };
                [[f(0), f(1), f(2)], [f(3), f(4), f(5)], [f(6), f(7), f(8)]]
            })
            .collect()
    }

    #[test]
    fn stl_is_closed_and_has_the_right_volume() {
        let mut rng = Pcg64::seed_from_u64(9);
        for case in 0..20 {
            let mut f = random_field(&mut rng, 1 + case % 4, 1 + case % 3, 0.8, 0.7);
            if case == 3 {
                // Exact ties: a flat, continuous field (no walls at all).
                f.p.iter_mut().for_each(|v| *v = 0.0);
                f.q.iter_mut().for_each(|v| *v = 0.0);
                f.z_mm.iter_mut().for_each(|v| *v = 0.25);
            }
            let tris = parse(&stl(&f).unwrap());
            // Closed and consistently oriented: each directed edge is matched by its reverse.
            let key = |p: [f32; 3]| p.map(f32::to_bits);
            let mut edges: HashMap<([u32; 3], [u32; 3]), i64> = HashMap::new();
            let mut vol = 0.0f64;
            for t in &tris {
                for k in 0..3 {
                    let (a, b) = (key(t[k]), key(t[(k + 1) % 3]));
                    *edges.entry((a, b)).or_default() += 1;
                    *edges.entry((b, a)).or_default() -= 1;
                }
                let v: Vec<[f64; 3]> = t.iter().map(|p| p.map(|c| c as f64)).collect();
                vol += (v[0][0] * (v[1][1] * v[2][2] - v[1][2] * v[2][1])
                    - v[0][1] * (v[1][0] * v[2][2] - v[1][2] * v[2][0])
                    + v[0][2] * (v[1][0] * v[2][1] - v[1][1] * v[2][0]))
                    / 6.0;
            }
            assert!(edges.values().all(|&c| c == 0), "case {case}: open edges");
            // Brute-force volume: each plane over its square averages its centre height.
            let top = f.top_mm();
            let bottom = f.bottom_mm();
            let zb = bottom - (0.1 * (top - bottom)).max(0.5);
            let want: f64 = f.z_mm.iter().map(|z| (z - zb) * 0.64).sum();
            assert!(
                (vol - want).abs() < 1e-4 * want,
                "case {case}: volume {vol} vs {want}"
            );
        }
    }

    #[test]
    fn png16_round_trips_and_is_deterministic() {
        let r = HeightRaster {
            nx: 5,
            ny: 3,
            dx_mm: 0.1,
            dy_mm: 0.1,
            z_mm: (0..15).map(|i| i as f32 * 0.5 - 2.0).collect(),
        };
        let a = heightmap_png16(&r).unwrap();
        assert_eq!(a, heightmap_png16(&r).unwrap());
        let dec = png::Decoder::new(std::io::Cursor::new(&a));
        let mut rd = dec.read_info().unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (5, 3));
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        let px = |row: usize, col: usize| {
            u16::from_be_bytes([buf[(row * 5 + col) * 2], buf[(row * 5 + col) * 2 + 1]])
        };
        assert_eq!(px(2, 0), 0, "lowest at bottom-left");
        assert_eq!(px(0, 4), 65535, "highest at top-right");
        let bad = HeightRaster {
            z_mm: vec![0.0; 3],
            ..r
        };
        assert!(heightmap_png16(&bad).is_err());
    }

    /// Decoded 16-bit pixels of a PNG, with its size and how many IDAT chunks it has.
    fn decode16(bytes: &[u8]) -> (u32, u32, Vec<u16>, usize) {
        let mut rd = png::Decoder::new(std::io::Cursor::new(bytes))
            .read_info()
            .unwrap();
        let mut buf = vec![0; rd.output_buffer_size()];
        let info = rd.next_frame(&mut buf).unwrap();
        let px = buf[..info.buffer_size()]
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .collect();
        // Walk the chunks: 8-byte signature, then length, type, data, CRC.
        let (mut at, mut idat) = (8, 0);
        while at < bytes.len() {
            let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
            idat += usize::from(&bytes[at + 4..at + 8] == b"IDAT");
            at += 12 + len;
        }
        (info.width, info.height, px, idat)
    }

    #[test]
    fn png16_from_rows_encodes_the_facets_own_heights() {
        // Against the user's facets, not the raster this module made: each pixel is the
        // facet plane's height at the point, quantised over the whole z range; odd sizes
        // and a repeat, and small IDAT chunks (of an odd size) whose boundaries fall
        // inside rows.
        let mut rng = Pcg64::seed_from_u64(21);
        for (w, h, step, repeat, chunk) in [
            (3, 2, 0.13, [2, 1], PNG_CHUNK_BYTES),
            (1, 1, 0.5, [1, 1], PNG_CHUNK_BYTES),
            (5, 7, 0.0061, [1, 1], 997),
        ] {
            let f = random_field(&mut rng, w, h, 1.0, 0.6);
            let grid = crate::machining::surface::surface_grid(&f, step, repeat).unwrap();
            let mut out = Vec::new();
            png16_rows_in_chunks(grid.nx, grid.ny, |j, r| grid.row(j, r), chunk, &mut out).unwrap();
            let (pw, ph, px, idat) = decode16(&out);
            assert_eq!((pw as usize, ph as usize), (grid.nx, grid.ny));
            if chunk < PNG_CHUNK_BYTES {
                assert!(idat > 10, "{idat} IDAT chunks");
            }
            let z = |i: usize, j: usize| f.height_at(i as f64 * grid.dx_mm, j as f64 * grid.dy_mm);
            let all: Vec<f64> = (0..grid.ny)
                .flat_map(|j| (0..grid.nx).map(move |i| (i, j)))
                .map(|(i, j)| z(i, j) as f32 as f64)
                .collect();
            let lo = all.iter().cloned().fold(f64::INFINITY, f64::min);
            let hi = all.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            for j in 0..grid.ny {
                for i in 0..grid.nx {
                    let want = ((z(i, j) as f32 as f64 - lo) / (hi - lo) * 65535.0).round();
                    let got = px[(grid.ny - 1 - j) * grid.nx + i];
                    assert_eq!(got as f64, want, "({i}, {j}) of {}×{}", grid.nx, grid.ny);
                }
            }
            // The whole raster's path gives the same bytes (at the same chunk size).
            if chunk == PNG_CHUNK_BYTES {
                assert_eq!(out, heightmap_png16(&grid.to_raster()).unwrap());
            }
        }
    }

    #[test]
    fn png16_from_rows_refuses_a_non_finite_row_before_writing() {
        let mut out = Vec::new();
        let rows = |j: usize, r: &mut [f32]| r.fill(if j == 2 { f32::NAN } else { 1.0 });
        assert!(write_heightmap_png16_rows(4, 3, rows, &mut out).is_err());
        assert!(out.is_empty(), "nothing written");
        assert!(write_heightmap_png16_rows(0, 3, rows, &mut out).is_err());
    }
}
