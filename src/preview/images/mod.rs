//! Deterministic PNG figures for the report (DESIGN.md §2 "report"). No text is drawn:
//! the HTML captions state ranges, which the functions that scale colours return.
//!
//! Slope-space distributions are drawn on the **parabolic map of reflected directions**,
//! as in the paper's figures (§3.2, Fig. 2–3): pixel (u, v), u right and v up, is the
//! reflected direction with parabolic coordinates (u, v), and slope cell (p, q) lands at
//! (u, v) = (−p, −q) (DESIGN.md §1). Reflection angle θ_r has parabolic radius
//! tan(θ_r / 2), so iso-angle lines are circles.

mod fields;
mod maps;
mod plots;
mod trace_svg;

pub use fields::{arrangement_png, heights_png, raster_png};
pub use maps::{difference_png, distribution_png};
pub use plots::{trace_png, wall_png};
pub use trace_svg::{nice_ticks, tick_label, trace_svg};

/// A PNG whose colours encode values in `[min, max]` (for the HTML caption).
#[derive(Clone, Debug, PartialEq)]
pub struct ScaledPng {
    pub png: Vec<u8>,
    pub min: f64,
    pub max: f64,
}

const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
/// Sample dots: cyan stands out on every inferno shade.
const DOT: [u8; 3] = [0, 230, 255];

#[cfg(test)]
mod tests {
    use super::fields::hillshade;
    use super::*;
    use crate::preview::colormap::{diverging, hsv, inferno, shade};
    use crate::preview::draw::tests::decode;
    use crate::preview::draw::Canvas;
    use crate::preview::PreviewError;
    use crate::types::{FacetField, HeightRaster, SlopeField, SlopeGrid, TracePoint};

    fn point_mass(n: usize, extent: f64, p: f64, q: f64) -> SlopeGrid {
        let mut g = SlopeGrid::zeros(n, extent);
        let (i, j) = g.cell_of(p, q).unwrap();
        g.mass[j * n + i] = 1.0;
        g
    }

    /// Pixel of parabolic coordinates (u, v) in a px image over [−e, e]² (v up).
    fn pixel_of(u: f64, v: f64, px: usize, e: f64) -> (usize, usize) {
        let du = 2.0 * e / px as f64;
        (((u + e) / du) as usize, ((e - v) / du) as usize)
    }

    fn distinct_colours(c: &Canvas) -> usize {
        let mut v: Vec<[u8; 3]> = (0..c.w * c.h).map(|k| c.get(k % c.w, k / c.w)).collect();
        v.sort();
        v.dedup();
        v.len()
    }

    #[test]
    fn point_mass_lights_the_mirrored_pixel() {
        let (n, e, px) = (32usize, 1.0, 256usize);
        let g = point_mass(n, e, 0.22, 0.03);
        let (i, j) = g.cell_of(0.22, 0.03).unwrap();
        let (pc, qc) = g.center(i, j);
        let out = distribution_png(&g, None, px).unwrap();
        assert_eq!(out.max, 1.0);
        let c = decode(&out.png);
        assert_eq!((c.w, c.h), (px, px));
        let (col, row) = pixel_of(-pc, -qc, px, e);
        assert_eq!(c.get(col, row), inferno(1.0));
        // The unmirrored position and the opposite point are dark.
        let (col2, row2) = pixel_of(pc, qc, px, e);
        assert_eq!(c.get(col2, row2), inferno(0.0));
        // Brute force: exactly the pixels whose centre falls in the cell are bright.
        let du = 2.0 * e / px as f64;
        let cell = g.cell();
        for row in 0..px {
            for col in 0..px {
                let u = -e + (col as f64 + 0.5) * du;
                let v = e - (row as f64 + 0.5) * du;
                let inside = (-u - pc).abs() < cell / 2.0 && (-v - qc).abs() < cell / 2.0;
                let bright = c.get(col, row) == inferno(1.0);
                if bright {
                    assert!(inside, "stray bright pixel ({col},{row})");
                }
            }
        }
        assert!(distinct_colours(&c) > 2);
    }

    #[test]
    fn iso_lines_sit_on_reflection_angle_circles() {
        let (e, px) = (1.0, 200usize);
        let g = SlopeGrid::zeros(16, e);
        let c = decode(&distribution_png(&g, None, px).unwrap().png);
        // 30° reflection: parabolic radius tan 15°.
        let r30 = 15f64.to_radians().tan();
        let (col, row) = pixel_of(r30, 0.0, px, e);
        let lit = (col.saturating_sub(1)..=col + 1).any(|x| c.get(x, row) != inferno(0.0));
        assert!(lit, "no iso line at 30°");
        // Between 30° and 40° (radius tan 17.5°) there is none.
        let (col, row) = pixel_of(17.5f64.to_radians().tan(), 0.0, px, e);
        assert_eq!(c.get(col, row), inferno(0.0));
    }

    #[test]
    fn samples_are_dots_at_mirrored_positions_and_output_is_deterministic() {
        let (e, px) = (1.5, 300usize);
        let g = point_mass(24, e, -0.5, 0.5);
        let samples = [[0.6, -0.3], [-0.9, -0.2]];
        let a = distribution_png(&g, Some(&samples), px).unwrap();
        let b = distribution_png(&g, Some(&samples), px).unwrap();
        assert_eq!(a, b);
        let c = decode(&a.png);
        for s in samples {
            let (col, row) = pixel_of(-s[0], -s[1], px, e);
            assert_eq!(c.get(col, row), DOT);
        }
        let plain = distribution_png(&g, None, px).unwrap();
        assert_ne!(plain.png, a.png);
        assert!(distribution_png(&g, Some(&[[f64::NAN, 0.0]]), px).is_err());
    }

    #[test]
    fn difference_is_signed_and_checks_layout() {
        let (e, px) = (1.0, 128usize);
        let a = point_mass(16, e, 0.4, 0.4);
        let b = point_mass(16, e, -0.6, 0.2);
        let out = difference_png(&a, &b, px).unwrap();
        assert_eq!((out.min, out.max), (-1.0, 1.0));
        let c = decode(&out.png);
        let (ia, ja) = a.cell_of(0.4, 0.4).unwrap();
        let (pa, qa) = a.center(ia, ja);
        let (col, row) = pixel_of(-pa, -qa, px, e);
        assert_eq!(c.get(col, row), diverging(1.0));
        let (ib, jb) = b.cell_of(-0.6, 0.2).unwrap();
        let (pb, qb) = b.center(ib, jb);
        let (col, row) = pixel_of(-pb, -qb, px, e);
        assert_eq!(c.get(col, row), diverging(-1.0));
        let other = SlopeGrid::zeros(8, e);
        assert!(matches!(
            difference_png(&a, &other, px),
            Err(PreviewError::GridMismatch(_))
        ));
    }

    #[test]
    fn arrangement_colours_follow_slope_direction() {
        let field = SlopeField {
            w: 3,
            h: 2,
            // (0,0) slopes +x, (1,0) flat, (2,0) slopes +y; row 1: −x, −y, diagonal.
            p: vec![1.0, 0.0, 0.0, -1.0, 0.0, 0.5],
            q: vec![0.0, 0.0, 1.0, 0.0, -1.0, 0.5],
        };
        let k = 10;
        let out = arrangement_png(&field, k).unwrap();
        assert_eq!(out.max, 1.0);
        let c = decode(&out.png);
        assert_eq!((c.w, c.h), (3 * k, 2 * k));
        // Facet row y = 0 is the bottom block row.
        let at = |x: usize, y: usize| c.get(x * k + k / 2, (1 - y) * k + k / 2);
        assert_eq!(at(0, 0), hsv(0.0, 1.0, 1.0));
        assert_eq!(at(1, 0), [255, 255, 255]);
        assert_eq!(at(2, 0), hsv(0.25, 1.0, 1.0));
        assert_eq!(at(0, 1), hsv(0.5, 1.0, 1.0));
        assert_eq!(at(1, 1), hsv(0.75, 1.0, 1.0));
        assert_eq!(at(2, 1), hsv(0.125, 0.5f64.hypot(0.5), 1.0));
        // Grid lines darken the block edges.
        assert_ne!(c.get(k - 1, k / 2), at(0, 1));
        let bad = SlopeField {
            w: 3,
            h: 2,
            p: vec![0.0; 5],
            q: vec![0.0; 6],
        };
        assert!(arrangement_png(&bad, k).is_err());
    }

    fn flat_facets() -> FacetField {
        FacetField {
            w: 4,
            h: 2,
            facet_size_mm: 1.0,
            p: vec![0.0; 8],
            q: vec![0.0; 8],
            z_mm: vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8],
        }
    }

    #[test]
    fn heights_relief_matches_brute_force_colour() {
        let f = flat_facets();
        let px = 160;
        let out = heights_png(&f, px).unwrap();
        assert_eq!((out.min, out.max), (0.0, 0.8));
        let c = decode(&out.png);
        // The relief alone: the report frames it with axes and a numbered colour bar.
        assert_eq!((c.w, c.h), (px, 80));
        let hs = hillshade(0.0, 0.0);
        for i in 0..8 {
            let (fx, fy) = (i % 4, i / 4);
            let col = fx * 40 + 20;
            let row = (1 - fy) * 40 + 20;
            let want = shade(inferno(f.z_mm[i] / 0.8), hs);
            assert_eq!(c.get(col, row), want, "facet {i}");
        }
        assert_eq!(out, heights_png(&f, px).unwrap());
    }

    #[test]
    fn hillshade_prefers_slopes_facing_the_light() {
        // Light from (−x, +y): normal (−p, −q, 1) tilts toward the light for p > 0, q < 0.
        assert!(hillshade(1.0, -1.0) > hillshade(0.0, 0.0));
        assert!(hillshade(-1.0, 1.0) < hillshade(0.0, 0.0));
        let brute = |p: f64, q: f64| {
            let n = [-p, -q, 1.0];
            let l = [-0.5, 0.5, std::f64::consts::FRAC_1_SQRT_2];
            let d = (n[0] * l[0] + n[1] * l[1] + n[2] * l[2])
                / (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            0.35 + 0.65 * d.max(0.0)
        };
        for (p, q) in [(0.3, 0.7), (-2.0, 0.1), (5.0, -5.0)] {
            assert!((hillshade(p, q) - brute(p, q)).abs() < 1e-12);
        }
    }

    #[test]
    fn raster_relief_shows_heights() {
        let (nx, ny) = (50usize, 25usize);
        let raster = HeightRaster {
            nx,
            ny,
            dx_mm: 0.1,
            dy_mm: 0.1,
            z_mm: (0..nx * ny)
                .map(|k| if k % nx < 25 { 0.0 } else { 1.0 })
                .collect(),
        };
        let out = raster_png(&raster.view(), 98).unwrap();
        assert_eq!((out.min, out.max), (0.0, 1.0));
        let c = decode(&out.png);
        // The raster spans (n − 1)·d: 4.9 mm × 2.4 mm → 98 × 48 px.
        assert_eq!(c.h, 48);
        let hs = hillshade(0.0, 0.0);
        assert_eq!(c.get(10, 20), shade(inferno(0.0), hs));
        assert_eq!(c.get(90, 20), shade(inferno(1.0), hs));
        let bad = HeightRaster {
            z_mm: vec![0.0; 3],
            ..raster
        };
        assert!(raster_png(&bad.view(), 98).is_err());
    }

    #[test]
    fn trace_plots_log_energy() {
        let trace: Vec<TracePoint> = (0..=10)
            .map(|k| TracePoint {
                proposals: k * 100,
                temperature: 1.0,
                energy: 10f64.powf(3.0 - 0.3 * k as f64),
            })
            .collect();
        let (w, h) = (240usize, 120usize);
        let out = trace_png(&trace, w, h).unwrap();
        assert_eq!((out.min, out.max), (1.0, 1000.0));
        let c = decode(&out.png);
        assert_eq!((c.w, c.h), (w, h));
        // First point (E = 10³, the top decade) is at the plot's top-left corner, the last
        // (E = 10⁰) at its bottom-right: log scale spans exactly [10⁰, 10³].
        let (mx, my) = ((w / 12).max(6) as f64, (h / 12).max(6) as f64);
        let red = [186, 54, 85];
        assert_eq!(c.get(mx as usize, (my / 2.0).round() as usize), red);
        let x1 = (w as f64 - 1.0 - mx / 2.0).round() as usize;
        let y1 = (h as f64 - 1.0 - my).round() as usize;
        assert_eq!(c.get(x1, y1), red);
        // Halfway in log energy (k = 5, E = 10^1.5) is halfway up.
        let xm = (mx + 0.5 * (x1 as f64 - mx)).round() as usize;
        let ym = ((my / 2.0 + y1 as f64) / 2.0).round() as usize;
        assert!((ym - 1..=ym + 1).any(|y| c.get(xm, y) == red));
        assert!(trace_png(&[], w, h).is_ok());
        assert!(trace_png(&trace, 8, 8).is_err());
    }

    #[test]
    fn wall_image_scales_and_orients() {
        let n = 16usize;
        let mut wall = vec![0.0; n * 8];
        wall[2 * n + 5] = 4.0; // row 2 (from the top), column 5
        wall[7 * n + 1] = 1.0;
        let out = wall_png(&wall, n).unwrap();
        assert_eq!(out.max, 4.0);
        let c = decode(&out.png);
        let k = 16;
        assert_eq!((c.w, c.h), (n * k, 8 * k));
        assert_eq!(c.get(5 * k + 3, 2 * k + 3), inferno(1.0));
        assert_eq!(c.get(k + 3, 7 * k + 3), inferno(0.5));
        assert_eq!(c.get(0, 0), inferno(0.0));
        assert!(wall_png(&wall[..n * 8 - 1], n).is_err());
        assert!(wall_png(&wall, 0).is_err());
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::types::{FacetField, HeightRaster, SlopeField, SlopeGrid, TracePoint};
    use rand::{Rng, SeedableRng};

    /// Writes one of each figure to the temp dir and prints timings
    /// (`--release -- --ignored --nocapture`).
    #[test]
    #[ignore]
    fn figures_timing_and_samples() {
        let dir = std::env::temp_dir().join("glint_png_samples");
        std::fs::create_dir_all(&dir).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let n = 64;
        let e = 65f64.to_radians().tan();
        let mut g = SlopeGrid::zeros(n, e);
        for j in 0..n {
            for i in 0..n {
                let (p, q) = g.center(i, j);
                let r = (p * p + q * q).sqrt();
                g.mass[j * n + i] = (-(r - 0.6).powi(2) / 0.01).exp() * (1.0 + p.max(0.0));
            }
        }
        g.normalize();
        let samples: Vec<[f64; 2]> = (0..900)
            .map(|_| [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)])
            .collect();
        let (w, h) = (30, 30);
        let p: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let q: Vec<f64> = (0..w * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let z: Vec<f64> = (0..w * h)
            .map(|k| ((k % w) as f64 * 0.3).sin() * 0.2 + 0.2)
            .collect();
        let field = SlopeField {
            w,
            h,
            p: p.clone(),
            q: q.clone(),
        };
        let facets = FacetField {
            w,
            h,
            facet_size_mm: 1.0,
            p,
            q,
            z_mm: z,
        };
        let nr = 600;
        let raster = HeightRaster {
            nx: nr,
            ny: nr,
            dx_mm: 30.0 / (nr - 1) as f64,
            dy_mm: 30.0 / (nr - 1) as f64,
            z_mm: (0..nr * nr)
                .map(|k| {
                    let d = 30.0 / (nr - 1) as f64;
                    facets.height_at((k % nr) as f64 * d, (k / nr) as f64 * d) as f32
                })
                .collect(),
        };
        let trace: Vec<TracePoint> = (0..200)
            .map(|k| TracePoint {
                proposals: k * 1000,
                temperature: 1.0,
                energy: 0.5 * (-(k as f64) / 40.0).exp() + 1e-3,
            })
            .collect();
        let mut b = g.clone();
        b.mass
            .iter_mut()
            .enumerate()
            .for_each(|(k, m)| *m *= 1.0 + 0.3 * ((k % 7) as f64 - 3.0) / 3.0);
        let wall: Vec<f64> = (0..128 * 128)
            .map(|k| {
                let (x, y) = ((k % 128) as f64 - 64.0, (k / 128) as f64 - 64.0);
                (-((x * x + y * y).sqrt() - 30.0).powi(2) / 20.0).exp()
            })
            .collect();
        let time = |name: &str, f: &dyn Fn() -> ScaledPng| {
            let t0 = std::time::Instant::now();
            let out = f();
            let dt = t0.elapsed();
            println!(
                "{name}: {:?}, {} bytes, range [{:.4}, {:.4}]",
                dt,
                out.png.len(),
                out.min,
                out.max
            );
            std::fs::write(dir.join(format!("{name}.png")), &out.png).unwrap();
        };
        time("distribution_512", &|| {
            distribution_png(&g, Some(&samples), 512).unwrap()
        });
        time("difference_512", &|| difference_png(&g, &b, 512).unwrap());
        time("arrangement_30x30_k16", &|| {
            arrangement_png(&field, 16).unwrap()
        });
        time("heights_512", &|| heights_png(&facets, 512).unwrap());
        time("raster_600_512", &|| {
            raster_png(&raster.view(), 512).unwrap()
        });
        time("trace_640x320", &|| trace_png(&trace, 640, 320).unwrap());
        time("wall_128", &|| wall_png(&wall, 128).unwrap());
        println!("written to {dir:?}");
    }
}
