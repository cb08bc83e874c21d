//! Test helpers shared by the machining modules: random facet fields and tools, and a
//! sampling brute-force drop-cutter that shares no code with [`super::dropcutter`].

use crate::types::{FacetField, Tool, ToolShape};
use rand::Rng;
use rand_pcg::Pcg64;

pub fn random_field(rng: &mut Pcg64, w: usize, h: usize, s: f64, smax: f64) -> FacetField {
    let n = w * h;
    FacetField {
        w,
        h,
        facet_size_mm: s,
        p: (0..n).map(|_| rng.gen_range(-smax..smax)).collect(),
        q: (0..n).map(|_| rng.gen_range(-smax..smax)).collect(),
        z_mm: (0..n).map(|_| rng.gen_range(0.0..0.5)).collect(),
    }
}

pub fn random_tool(rng: &mut Pcg64, kind: usize) -> Tool {
    match kind {
        0 => Tool {
            shape: ToolShape::Cone {
                included_angle_deg: rng.gen_range(30.0..120.0),
                tip_diameter_mm: if rng.gen_bool(0.2) {
                    0.0
                } else {
                    rng.gen_range(0.0..0.3)
                },
            },
            flute_length_mm: 5.0,
            max_radius_mm: rng.gen_range(0.4..1.2),
        },
        1 => {
            let d = rng.gen_range(0.3..1.5);
            Tool {
                shape: ToolShape::Ball { diameter_mm: d },
                flute_length_mm: 5.0,
                max_radius_mm: d / 2.0,
            }
        }
        _ => {
            let d = rng.gen_range(0.2..1.0);
            Tool {
                shape: ToolShape::Flat { diameter_mm: d },
                flute_length_mm: 5.0,
                max_radius_mm: d / 2.0,
            }
        }
    }
}

/// Reach used by the brute force, from the tool definition alone.
pub fn brute_reach(tool: &Tool) -> f64 {
    match tool.shape {
        ToolShape::Cone { .. } => tool.max_radius_mm,
        ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
            tool.max_radius_mm.min(diameter_mm / 2.0)
        }
    }
}

/// Brute force: per facet copy within reach, sample the closed square on a 21×21 grid
/// (spacing s/20 ≤ step/4), then, for facets whose coarse maximum is close to the best,
/// refine: 17×17 grids around the best sample over a window starting at ±6 coarse cells
/// and shrinking 3× per round (coarse-to-fine on the concave per-facet problem).
/// Returns (max over the coarse samples, refined max); both are design points, so the
/// refined max is a lower bound of the exact touch height.
pub fn brute_drop(field: &FacetField, tool: &Tool, cx: f64, cy: f64) -> (f64, f64) {
    let s = field.facet_size_mm;
    let reach = brute_reach(tool);
    let g = |i: usize, x: f64, y: f64, ox: f64, oy: f64| {
        let r = (x - cx).hypot(y - cy);
        if r > reach {
            f64::NEG_INFINITY
        } else {
            field.plane_height(i, x - ox, y - oy) - tool.profile(r)
        }
    };
    let k = 20;
    // (facet, offset, square origin, best sample, value)
    let mut cands = Vec::new();
    let mut coarse = f64::NEG_INFINITY;
    for iy in ((cy - reach) / s).floor() as i64..=((cy + reach) / s).floor() as i64 {
        for ix in ((cx - reach) / s).floor() as i64..=((cx + reach) / s).floor() as i64 {
            let jx = ix.rem_euclid(field.w as i64);
            let jy = iy.rem_euclid(field.h as i64);
            let i = (jy as usize) * field.w + jx as usize;
            let (ox, oy) = ((ix - jx) as f64 * s, (iy - jy) as f64 * s);
            let (x0, y0) = (ix as f64 * s, iy as f64 * s);
            let (mut bx, mut by, mut bv) = (x0, y0, f64::NEG_INFINITY);
            for b in 0..=k {
                for a in 0..=k {
                    let (x, y) = (x0 + a as f64 * s / k as f64, y0 + b as f64 * s / k as f64);
                    let v = g(i, x, y, ox, oy);
                    if v > bv {
                        (bx, by, bv) = (x, y, v);
                    }
                }
            }
            coarse = coarse.max(bv);
            if bv > f64::NEG_INFINITY {
                cands.push((i, ox, oy, x0, y0, bx, by, bv));
            }
        }
    }
    let mut fine = coarse;
    for &(i, ox, oy, x0, y0, mut bx, mut by, mut bv) in &cands {
        if bv < coarse - 0.25 {
            continue;
        }
        let mut h = 6.0 * s / k as f64;
        for _ in 0..10 {
            let (cx0, cy0) = (bx, by);
            for b in -8..=8 {
                for a in -8..=8 {
                    let x = (cx0 + a as f64 * h / 8.0).clamp(x0, x0 + s);
                    let y = (cy0 + b as f64 * h / 8.0).clamp(y0, y0 + s);
                    let v = g(i, x, y, ox, oy);
                    if v > bv {
                        (bx, by, bv) = (x, y, v);
                    }
                }
            }
            h /= 3.0;
        }
        fine = fine.max(bv);
    }
    // Circles where g has a ridge and grid search converges badly: the rim of the reach
    // disk (flat and steep-cone maxima) and, for a cone, the edge of the tip flat.
    // 4000 angles each, then a refinement around the best angle.
    let mut radii = vec![reach];
    if let ToolShape::Cone {
        tip_diameter_mm, ..
    } = tool.shape
    {
        radii.push((tip_diameter_mm / 2.0).min(reach));
    }
    for rad in radii {
        let ring = |th: f64| {
            let (x, y) = (cx + rad * th.cos(), cy + rad * th.sin());
            field.height_at(x, y) - tool.profile(rad)
        };
        let n = 2000;
        let dth = std::f64::consts::TAU / n as f64;
        let (mut bt, mut bv) = (0.0, f64::NEG_INFINITY);
        for a in 0..n {
            let v = ring(a as f64 * dth);
            if v > bv {
                (bt, bv) = (a as f64 * dth, v);
            }
        }
        for a in -200..=200 {
            bv = bv.max(ring(bt + a as f64 * dth / 100.0));
        }
        fine = fine.max(bv);
    }
    (coarse, fine)
}
