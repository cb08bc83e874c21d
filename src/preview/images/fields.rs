//! Fields over the tile: the arranged slopes and the designed and as-milled heights as
//! shaded relief.

use super::{ScaledPng, BLACK, WHITE};
use crate::preview::colormap::{hsv, inferno, shade};
use crate::preview::draw::Canvas;
use crate::preview::{check_finite, check_side, PreviewError, MAX_SIDE};
use crate::types::{FacetField, HeightView, SlopeField};

/// The arranged slope field (paper §3.3, Fig. 4): one px_per_facet block per facet, facet
/// row y = 0 at the bottom (y points away, as in the height figures). Hue = slope direction
/// atan2(q, p), saturation = |∇z| / max |∇z| (flat facets are white), thin grid lines
/// between blocks. The result's range is `[0, max |∇z|]`.
pub fn arrangement_png(field: &SlopeField, px_per_facet: usize) -> Result<ScaledPng, PreviewError> {
    check_side("arrangement w", field.w)?;
    check_side("arrangement h", field.h)?;
    check_side("arrangement px_per_facet", px_per_facet)?;
    let n = field.w * field.h;
    for (what, len) in [
        ("arrangement p", field.p.len()),
        ("arrangement q", field.q.len()),
    ] {
        if len != n {
            return Err(PreviewError::LengthMismatch {
                what,
                expected: n,
                got: len,
            });
        }
    }
    let (iw, ih) = (field.w * px_per_facet, field.h * px_per_facet);
    check_side("arrangement width", iw)?;
    check_side("arrangement height", ih)?;
    let mut gmax = 0.0f64;
    for i in 0..n {
        check_finite("arrangement p", field.p[i])?;
        check_finite("arrangement q", field.q[i])?;
        gmax = gmax.max(field.p[i].hypot(field.q[i]));
    }
    let mut c = Canvas::new(iw, ih, WHITE);
    let grid_lines = px_per_facet >= 4;
    for y in 0..field.h {
        for x in 0..field.w {
            let i = y * field.w + x;
            let (p, q) = (field.p[i], field.q[i]);
            let m = if gmax > 0.0 { p.hypot(q) / gmax } else { 0.0 };
            let hue = q.atan2(p) / std::f64::consts::TAU;
            let col = hsv(hue, m, 1.0);
            let x0 = (x * px_per_facet) as isize;
            let y0 = ((field.h - 1 - y) * px_per_facet) as isize;
            let k = px_per_facet as isize;
            c.fill_rect(x0, y0, x0 + k, y0 + k, col);
            if grid_lines {
                for t in 0..k {
                    c.blend(x0 + k - 1, y0 + t, BLACK, 0.3);
                    c.blend(x0 + t, y0 + k - 1, BLACK, 0.3);
                }
            }
        }
    }
    Ok(ScaledPng {
        png: c.encode_png()?,
        min: 0.0,
        max: gmax,
    })
}

/// Hillshade factor for a surface of slopes (p, q), light from the upper left of the image
/// (−x, +y) at 45° elevation; an ambient floor keeps shadowed facets readable.
pub(super) fn hillshade(p: f64, q: f64) -> f64 {
    let l = [-0.5, 0.5, std::f64::consts::FRAC_1_SQRT_2];
    let nz = 1.0 / (1.0 + p * p + q * q).sqrt();
    let d = (-p * l[0] - q * l[1] + l[2]) * nz;
    0.35 + 0.65 * d.max(0.0)
}

/// Shaded relief of a w_r × h_r region. `sample(x_frac, y_frac)` returns (z, p, q) at a
/// point given as fractions of the region's width and height (y up). The image is the
/// region alone, so the report can frame it with axes in mm and a numbered colour bar
/// (`report::figure`) over the same inferno ramp and the range the caller returns.
fn relief(
    w_r: usize,
    h_r: usize,
    zmin: f64,
    zmax: f64,
    sample: impl Fn(f64, f64) -> (f64, f64, f64),
) -> Result<Vec<u8>, PreviewError> {
    check_side("relief width", w_r)?;
    check_side("relief height", h_r)?;
    let span = zmax - zmin;
    let t_of = |z: f64| if span > 0.0 { (z - zmin) / span } else { 0.5 };
    let mut c = Canvas::new(w_r, h_r, WHITE);
    for row in 0..h_r {
        let yf = 1.0 - (row as f64 + 0.5) / h_r as f64;
        for col in 0..w_r {
            let xf = (col as f64 + 0.5) / w_r as f64;
            let (z, p, q) = sample(xf, yf);
            c.set(
                col as isize,
                row as isize,
                shade(inferno(t_of(z)), hillshade(p, q)),
            );
        }
    }
    c.encode_png()
}

/// The designed surface (facet planes, DESIGN.md §2 "integrate") as shaded relief,
/// px wide, y up, colour = height (inferno) × hillshade. The range
/// is `[bottom_mm, top_mm]` of the facet field.
pub fn heights_png(facets: &FacetField, px: usize) -> Result<ScaledPng, PreviewError> {
    check_side("heights w", facets.w)?;
    check_side("heights h", facets.h)?;
    check_side("heights px", px)?;
    let n = facets.w * facets.h;
    for (what, len) in [
        ("heights p", facets.p.len()),
        ("heights q", facets.q.len()),
        ("heights z_mm", facets.z_mm.len()),
    ] {
        if len != n {
            return Err(PreviewError::LengthMismatch {
                what,
                expected: n,
                got: len,
            });
        }
    }
    let s = facets.facet_size_mm;
    if !(s.is_finite() && s > 0.0) {
        return Err(PreviewError::BadValue {
            what: "facet_size_mm",
            value: s,
        });
    }
    for i in 0..n {
        check_finite("heights p", facets.p[i])?;
        check_finite("heights q", facets.q[i])?;
        check_finite("heights z_mm", facets.z_mm[i])?;
    }
    let h_r = ((px as f64 * facets.h as f64 / facets.w as f64).round() as usize).max(1);
    if h_r > MAX_SIDE {
        return Err(PreviewError::BadSize {
            what: "heights image height",
            value: h_r,
        });
    }
    let (lo, hi) = (facets.bottom_mm(), facets.top_mm());
    let (tw, th) = (facets.w as f64 * s, facets.h as f64 * s);
    let png = relief(px, h_r, lo, hi, |xf, yf| {
        let (x, y) = (xf * tw, yf * th);
        let fx = ((x / s) as usize).min(facets.w - 1);
        let fy = ((y / s) as usize).min(facets.h - 1);
        let i = fy * facets.w + fx;
        (facets.plane_height(i, x, y), facets.p[i], facets.q[i])
    })?;
    Ok(ScaledPng {
        png,
        min: lo,
        max: hi,
    })
}

/// A height raster (e.g. the as-milled surface, DESIGN.md §2 "surface, toolpath") in the
/// same style as [`heights_png`]: nearest sample, slopes by central differences. The range
/// is the raster's min and max height.
pub fn raster_png(raster: &HeightView, px: usize) -> Result<ScaledPng, PreviewError> {
    check_side("raster nx", raster.nx)?;
    check_side("raster ny", raster.ny)?;
    check_side("raster px", px)?;
    let n = raster.nx * raster.ny;
    if raster.z_mm.len() != n {
        return Err(PreviewError::LengthMismatch {
            what: "raster z_mm",
            expected: n,
            got: raster.z_mm.len(),
        });
    }
    for (what, d) in [
        ("raster dx_mm", raster.dx_mm),
        ("raster dy_mm", raster.dy_mm),
    ] {
        if !(d.is_finite() && d > 0.0) {
            return Err(PreviewError::BadValue { what, value: d });
        }
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &z in raster.z_mm {
        check_finite("raster z_mm", z as f64)?;
        lo = lo.min(z as f64);
        hi = hi.max(z as f64);
    }
    let wx = (raster.nx.max(2) - 1) as f64 * raster.dx_mm;
    let wy = (raster.ny.max(2) - 1) as f64 * raster.dy_mm;
    let h_r = ((px as f64 * wy / wx).round() as usize).max(1);
    if h_r > MAX_SIDE {
        return Err(PreviewError::BadSize {
            what: "raster image height",
            value: h_r,
        });
    }
    let z = |i: usize, j: usize| raster.z_mm[j * raster.nx + i] as f64;
    let png = relief(px, h_r, lo, hi, |xf, yf| {
        let i = ((xf * (raster.nx - 1) as f64).round() as usize).min(raster.nx - 1);
        let j = ((yf * (raster.ny - 1) as f64).round() as usize).min(raster.ny - 1);
        let (ia, ib) = (i.saturating_sub(1), (i + 1).min(raster.nx - 1));
        let (ja, jb) = (j.saturating_sub(1), (j + 1).min(raster.ny - 1));
        let p = if ib > ia {
            (z(ib, j) - z(ia, j)) / ((ib - ia) as f64 * raster.dx_mm)
        } else {
            0.0
        };
        let q = if jb > ja {
            (z(i, jb) - z(i, ja)) / ((jb - ja) as f64 * raster.dy_mm)
        } else {
            0.0
        };
        (z(i, j), p, q)
    })?;
    Ok(ScaledPng {
        png,
        min: lo,
        max: hi,
    })
}
