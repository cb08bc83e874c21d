//! The as-milled surface: the lower envelope of the swept tool over all tool positions of
//! all passes (DESIGN.md "surface, toolpath"). It predicts the flat strips of tip width a
//! cone leaves in valleys — the paper's spurious central highlight (§5) — and the scallops
//! between scan lines.
//!
//! Frame: the raster covers the panel [0, size_x]×[0, size_y] from the G-code origin, and its
//! heights are in the **design's z** (G-code z + `Toolpath::top_mm`), so it compares
//! directly with [`super::surface_raster`]. Uncut stock stays at the stock top (the design's
//! top, G-code Z = 0).

use super::cutter::Cutter;
use super::{grid_spacing, invalid, Axis, MachiningError, Pass, Toolpath};
use crate::types::{HeightRaster, Tool};
use rayon::prelude::*;

const BLOCK: usize = 4;

/// Tool positions of one pass on their regular grid (world orientation), with block minima.
struct PosGrid {
    nx: usize,
    ny: usize,
    dx: f64,
    dy: f64,
    z: Vec<f64>,
    nbx: usize,
    nby: usize,
    bmin: Vec<f64>,
    /// Lowest block minimum within the largest useful search radius of each block.
    near: Vec<f64>,
}

/// z of a polyline at along-coordinate a (linear between kept points, so a reduced line is
/// evaluated where the machine actually moves).
fn interp(line: &[[f64; 3]], axis: Axis, a: f64) -> f64 {
    let k = match axis {
        Axis::X => 0,
        Axis::Y => 1,
    };
    let forward = line.len() < 2 || line[0][k] <= line[line.len() - 1][k];
    let key = |i: usize| {
        let j = if forward { i } else { line.len() - 1 - i };
        line[j]
    };
    // Binary search for the segment containing a.
    let n = line.len();
    let (mut lo, mut hi) = (0usize, n - 1);
    if a <= key(0)[k] {
        return key(0)[2];
    }
    if a >= key(n - 1)[k] {
        return key(n - 1)[2];
    }
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if key(mid)[k] <= a {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let (p, q) = (key(lo), key(hi));
    let span = q[k] - p[k];
    if span <= 0.0 {
        return p[2].min(q[2]);
    }
    p[2] + (q[2] - p[2]) * (a - p[k]) / span
}

fn pos_grid(pass: &Pass, cutter: &Cutter) -> Option<PosGrid> {
    let nl = pass.lines.len();
    let na = pass.n_along;
    if nl == 0 || na == 0 || pass.lines.iter().any(|l| l.is_empty()) {
        return None;
    }
    let (nx, ny, dx, dy) = match pass.axis {
        Axis::X => (na, nl, pass.step_along_mm, pass.step_across_mm),
        Axis::Y => (nl, na, pass.step_across_mm, pass.step_along_mm),
    };
    let mut z = vec![0.0; nx * ny];
    // Lines are stored in cutting order; place each by its across coordinate.
    for line in &pass.lines {
        let across = match pass.axis {
            Axis::X => line[0][1],
            Axis::Y => line[0][0],
        };
        let j = ((across / pass.step_across_mm).round() as usize).min(nl - 1);
        for i in 0..na {
            let v = if line.len() == na {
                // Full resolution: positions are exact (possibly reversed).
                let forward = match pass.axis {
                    Axis::X => line[0][0] <= line[na - 1][0],
                    Axis::Y => line[0][1] <= line[na - 1][1],
                };
                line[if forward { i } else { na - 1 - i }][2]
            } else {
                interp(line, pass.axis, i as f64 * pass.step_along_mm)
            };
            match pass.axis {
                Axis::X => z[j * nx + i] = v,
                Axis::Y => z[i * nx + j] = v,
            }
        }
    }
    let (nbx, nby) = (nx.div_ceil(BLOCK), ny.div_ceil(BLOCK));
    let mut bmin = vec![f64::INFINITY; nbx * nby];
    for j in 0..ny {
        for i in 0..nx {
            let b = (j / BLOCK) * nbx + i / BLOCK;
            bmin[b] = bmin[b].min(z[j * nx + i]);
        }
    }
    let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
    // Sliding minimum of the block minima over ±k blocks, k covering the largest radius a
    // candidate can win from (best ≤ 0, the stock top): separable, rows then columns.
    let rs_max = cutter.radius_for_depth(-zmin);
    let k = (rs_max / (BLOCK as f64 * dx.min(dy))).ceil() as usize + 1;
    let mut tmp = vec![f64::INFINITY; nbx * nby];
    for bj in 0..nby {
        for bi in 0..nbx {
            let (a, b) = (bi.saturating_sub(k), (bi + k).min(nbx - 1));
            tmp[bj * nbx + bi] = bmin[bj * nbx + a..=bj * nbx + b]
                .iter()
                .cloned()
                .fold(f64::INFINITY, f64::min);
        }
    }
    let mut near = vec![f64::INFINITY; nbx * nby];
    for bj in 0..nby {
        let (a, b) = (bj.saturating_sub(k), (bj + k).min(nby - 1));
        for bi in 0..nbx {
            near[bj * nbx + bi] = (a..=b)
                .map(|r| tmp[r * nbx + bi])
                .fold(f64::INFINITY, f64::min);
        }
    }
    Some(PosGrid {
        nx,
        ny,
        dx,
        dy,
        z,
        nbx,
        nby,
        bmin,
        near,
    })
}

/// Lowest tool surface over (x, y) from one pass, starting from `best` (G-code frame).
/// Candidates farther than radius_for_depth(best − min z) cannot win (the profile alone
/// lifts them above best), and a block is skipped when its lowest position, raised by the
/// profile at the block's nearest point, cannot beat best.
fn envelope_at(g: &PosGrid, c: &Cutter, x: f64, y: f64, mut best: f64) -> f64 {
    let i0 = ((x / g.dx).round().max(0.0) as usize).min(g.nx - 1);
    let j0 = ((y / g.dy).round().max(0.0) as usize).min(g.ny - 1);
    let r0 = (i0 as f64 * g.dx - x).hypot(j0 as f64 * g.dy - y);
    best = best.min(g.z[j0 * g.nx + i0] + c.f_or_inf(r0));
    let bw = BLOCK as f64 * g.dx;
    let bh = BLOCK as f64 * g.dy;
    let window = |rs: f64| {
        (
            ((x - rs) / bw).floor().max(0.0) as usize,
            (((x + rs) / bw).floor().max(0.0) as usize).min(g.nbx - 1),
            ((y - rs) / bh).floor().max(0.0) as usize,
            (((y + rs) / bh).floor().max(0.0) as usize).min(g.nby - 1),
        )
    };
    // The lowest position within the largest search radius around this block (`near`)
    // bounds how far a winning candidate can be.
    let bx = ((x / bw) as usize).min(g.nbx - 1);
    let by = ((y / bh) as usize).min(g.nby - 1);
    let local = g.near[by * g.nbx + bx];
    let rs = c.radius_for_depth(best - local) + 1e-12;
    let (bi0, bi1, bj0, bj1) = window(rs);
    for bj in bj0..=bj1 {
        for bi in bi0..=bi1 {
            let (xa, ya) = (bi as f64 * bw, bj as f64 * bh);
            let (xb, yb) = (
                xa + (BLOCK - 1) as f64 * g.dx,
                ya + (BLOCK - 1) as f64 * g.dy,
            );
            let ddx = (xa - x).max(x - xb).max(0.0);
            let ddy = (ya - y).max(y - yb).max(0.0);
            let d = ddx.hypot(ddy);
            if d > rs || g.bmin[bj * g.nbx + bi] + c.f(d) >= best {
                continue;
            }
            for j in bj * BLOCK..((bj + 1) * BLOCK).min(g.ny) {
                let py = j as f64 * g.dy - y;
                let row = &g.z[j * g.nx..(j + 1) * g.nx];
                for (i, &zc) in row
                    .iter()
                    .enumerate()
                    .take(((bi + 1) * BLOCK).min(g.nx))
                    .skip(bi * BLOCK)
                {
                    if zc >= best {
                        continue;
                    }
                    // Cheap squared-distance test against the radius within which this
                    // position could still beat best; the exact value only then.
                    let px = i as f64 * g.dx - x;
                    let r2 = px * px + py * py;
                    let rc = c.radius_for_depth(best - zc);
                    if r2 <= rc * rc {
                        let v = zc + c.f(r2.sqrt());
                        if v < best {
                            best = v;
                        }
                    }
                }
            }
        }
    }
    best
}

/// The as-milled surface on a raster of spacing ≤ `step_mm` over the panel (edges
/// included), heights in the design's z. Raster rows run in parallel, each independently, so
/// the result does not depend on the thread count.
pub fn milled_surface(
    toolpath: &Toolpath,
    tool: &Tool,
    step_mm: f64,
) -> Result<HeightRaster, MachiningError> {
    if !(step_mm.is_finite() && step_mm > 0.0) {
        return Err(invalid("raster step", format!("{step_mm} mm must be > 0")));
    }
    let c = Cutter::from_tool(tool)?;
    let [sx, sy] = toolpath.size_mm;
    if !(sx > 0.0 && sy > 0.0) {
        return Err(invalid("toolpath", "empty panel"));
    }
    let (ix, dx) = grid_spacing(sx, step_mm);
    let (iy, dy) = grid_spacing(sy, step_mm);
    let (nx, ny) = (ix + 1, iy + 1);
    if (nx as f64) * (ny as f64) > 2.0e9 {
        return Err(invalid(
            "raster step",
            format!("{nx}×{ny} points is too many"),
        ));
    }
    let grids: Vec<PosGrid> = toolpath
        .passes
        .iter()
        .filter_map(|p| pos_grid(p, &c))
        .collect();
    let top = toolpath.top_mm;
    let mut z = vec![0f32; nx * ny];
    z.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
        let y = j as f64 * dy;
        for (i, out) in row.iter_mut().enumerate() {
            let x = i as f64 * dx;
            let mut best = 0.0; // uncut stock top
            for g in &grids {
                best = envelope_at(g, &c, x, y, best);
            }
            *out = (best + top) as f32;
        }
    });
    Ok(HeightRaster {
        nx,
        ny,
        dx_mm: dx,
        dy_mm: dy,
        z_mm: z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::{random_field, random_tool};
    use crate::machining::{drop_cutter, reduce_toolpath, PassSet, PathParams};
    use crate::types::{no_progress, FacetField, ToolShape};
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    /// Brute force: min over every position of every pass of z + profile(r).
    fn brute(tp: &Toolpath, tool: &Tool, x: f64, y: f64) -> f64 {
        let reach = match tool.shape {
            ToolShape::Cone { .. } => tool.max_radius_mm,
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                tool.max_radius_mm.min(diameter_mm / 2.0)
            }
        };
        let mut best = 0.0f64;
        for pt in tp.passes.iter().flat_map(|p| p.lines.iter().flatten()) {
            let r = (pt[0] - x).hypot(pt[1] - y);
            if r <= reach {
                best = best.min(pt[2] + tool.profile(r));
            }
        }
        best + tp.top_mm
    }

    #[test]
    fn envelope_matches_brute_force_and_stays_above_design() {
        let mut rng = Pcg64::seed_from_u64(11);
        for case in 0..9 {
            let field = random_field(&mut rng, 3, 3, 1.0, 0.6);
            let tool = random_tool(&mut rng, case % 3);
            let params = PathParams {
                step_along_mm: 0.1,
                step_across_mm: 0.15,
                ..PathParams::default()
            };
            let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
            let m = milled_surface(&tp, &tool, 0.13).unwrap();
            for j in 0..m.ny {
                for i in 0..m.nx {
                    let (x, y) = (i as f64 * m.dx_mm, j as f64 * m.dy_mm);
                    let b = brute(&tp, &tool, x, y);
                    let v = m.z_mm[j * m.nx + i] as f64;
                    assert!(
                        (v - b).abs() < 1e-5,
                        "case {case} at ({x}, {y}): {v} vs {b}"
                    );
                    // No tool position gouges, so the envelope never dips below the design.
                    assert!(v >= field.height_at(x, y) - 1e-5, "gouge at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn reduced_path_gives_nearly_the_same_surface() {
        let mut rng = Pcg64::seed_from_u64(12);
        let field = random_field(&mut rng, 3, 3, 1.0, 0.4);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.05,
            step_across_mm: 0.1,
            passes: PassSet::X,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let red = reduce_toolpath(&tp, 1e-4).unwrap();
        let a = milled_surface(&tp, &tool, 0.07).unwrap();
        let b = milled_surface(&red, &tool, 0.07).unwrap();
        let d = a
            .z_mm
            .iter()
            .zip(&b.z_mm)
            .map(|(u, v)| (u - v).abs())
            .fold(0.0f32, f32::max);
        assert!(d < 1.5e-4, "max difference {d}");
    }

    #[test]
    fn valley_leaves_flat_strip_of_tip_width() {
        // A long V valley along y at x = 1: the cone's tip flat leaves a horizontal strip
        // of width = tip diameter at the bottom.
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![-0.5, 0.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.25, 0.25],
        };
        let tip = 0.2;
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 60.0,
                tip_diameter_mm: tip,
            },
            flute_length_mm: 3.0,
            max_radius_mm: 1.0,
        };
        let params = PathParams {
            step_along_mm: 0.01,
            step_across_mm: 0.05,
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let m = milled_surface(&tp, &tool, 0.01).unwrap();
        let j = m.ny / 2;
        let bottom = 0.5 * tip / 2.0; // tip touches both flanks at ±tip/2
        let flat: Vec<f64> = (0..m.nx)
            .filter(|&i| ((m.z_mm[j * m.nx + i] as f64) - bottom).abs() < 1e-5)
            .map(|i| i as f64 * m.dx_mm)
            .collect();
        let width = flat.last().unwrap() - flat[0];
        assert!(
            (width - tip).abs() <= 0.011,
            "flat strip {width} mm, tip {tip} mm"
        );
        assert!((flat[0] + width / 2.0 - 1.0).abs() < 0.011);
    }
}
