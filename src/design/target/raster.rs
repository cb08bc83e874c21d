//! Rasterising a source onto the slope-space target grid: support, extent, clipping at the
//! slope limit, and the per-cell integral of the density (midpoint sub-sampling).

use super::mapping::{Plane, K_DEG};
use super::merl::{merl_lookup, parse_merl, split_specular, MASS_STEPS};
use super::png::{decode_png, Image};
use super::shapes::{build_shape, finite, positive, Shape};
use super::{GridSpec, TargetError, TargetGrid, CLIP_TOLERANCE, MASS_EPS};
use crate::design::target_spec::{BeyondLimit, TargetSpec};
use crate::types::SlopeGrid;
use rayon::prelude::*;

/// A source density on slope space (Jacobian included).
pub(crate) enum Source {
    Image {
        img: Image,
        plane: Plane,
        scale: f64,
    },
    Shape(Shape),
    /// MERL: isotropic slope density D̃(θ_h)·cos⁶θ_h (see [`build_target`]).
    Radial(Vec<f64>),
}

impl Source {
    fn density(&self, p: f64, q: f64) -> f64 {
        match self {
            Source::Image { img, plane, scale } => {
                let m = plane.to_plane(p, q);
                img.at(m[0] / scale, m[1] / scale) * plane.jacobian(p, q) * plane.picture_weight(m)
            }
            Source::Shape(s) => {
                s.density(Plane::AngleDeg.to_plane(p, q)) * Plane::AngleDeg.jacobian(p, q)
            }
            Source::Radial(t) => {
                let c2 = 1.0 / (1.0 + p * p + q * q);
                merl_lookup(t, (p * p + q * q).sqrt().atan()) * c2 * c2 * c2
            }
        }
    }
}

/// Support and mass bookkeeping of a source, measured in its own plane.
struct Extent {
    /// max(|p|, |q|) over the support, support points beyond the limit projected onto it.
    bound: f64,
    /// Mass beyond the limit / total mass, when computed in the source plane.
    clipped: Option<f64>,
    /// The source has no mass at all.
    empty: bool,
}

fn limited(p: f64, q: f64, tan_lim: f64) -> f64 {
    let rho = (p * p + q * q).sqrt();
    let k = if rho > tan_lim { tan_lim / rho } else { 1.0 };
    (p.abs().max(q.abs())) * k
}

fn measure(src: &Source, tan_lim: f64) -> Extent {
    match src {
        Source::Image { img, plane, scale } => {
            // Sub-sample every pixel in its plane: total mass, mass beyond the limit and
            // the support bound come from one quadrature, so they agree exactly.
            const S: usize = 4;
            let n = img.n;
            let px = 2.0 / n as f64;
            let (mut total, mut clipped, mut bound) = (0.0, 0.0, 0.0f64);
            for row in 0..n {
                for col in 0..n {
                    let value = img.v[row * n + col];
                    if value <= 0.0 {
                        continue;
                    }
                    let u0 = -1.0 + col as f64 * px;
                    let v0 = 1.0 - (row + 1) as f64 * px;
                    for b in 0..=S {
                        for a in 0..=S {
                            let m = [
                                (u0 + px * a as f64 / S as f64) * scale,
                                (v0 + px * b as f64 / S as f64) * scale,
                            ];
                            let Some((p, q)) = plane.from_plane(m) else {
                                continue;
                            };
                            bound = bound.max(limited(p, q, tan_lim));
                            if a < S && b < S {
                                let mm = [
                                    (u0 + px * (a as f64 + 0.5) / S as f64) * scale,
                                    (v0 + px * (b as f64 + 0.5) / S as f64) * scale,
                                ];
                                if let Some((p, q)) = plane.from_plane(mm) {
                                    let v = value * plane.picture_weight(mm);
                                    total += v;
                                    if p * p + q * q > tan_lim * tan_lim {
                                        clipped += v;
                                    }
                                }
                            }
                        }
                    }
                }
            }
            Extent {
                bound,
                clipped: (total > 0.0).then(|| clipped / total),
                empty: total <= 0.0,
            }
        }
        Source::Shape(s) => {
            let mut bound = 0.0f64;
            let mut inside = true;
            for a in s.outline() {
                let r = (a[0] * a[0] + a[1] * a[1]).sqrt();
                let r_lim = 2.0 * tan_lim.atan() * K_DEG;
                if r > r_lim {
                    inside = false;
                }
                let (p, q) = Plane::AngleDeg
                    .from_plane(if r >= r_lim {
                        [a[0] / r * r_lim, a[1] / r * r_lim]
                    } else {
                        a
                    })
                    .unwrap_or((tan_lim, tan_lim));
                bound = bound.max(limited(p, q, tan_lim));
            }
            Extent {
                bound,
                // Inside the limit nothing is clipped; otherwise 1 − kept mass (each shape
                // has total mass 1 on the angle plane).
                clipped: inside.then_some(0.0),
                empty: false,
            }
        }
        Source::Radial(t) => {
            // Mass = 2π ∫ D̃(θ) cos³θ sinθ dθ (slope density D̃cos⁶θ, dp dq = tanθ sec²θ dθ dφ).
            const STEPS: usize = MASS_STEPS;
            let lim = tan_lim.atan();
            let (mut total, mut clipped, mut top) = (0.0, 0.0, 0.0f64);
            for k in 0..STEPS {
                let th = (k as f64 + 0.5) / STEPS as f64 * std::f64::consts::FRAC_PI_2;
                let d = merl_lookup(t, th);
                let m = d * th.cos().powi(3) * th.sin();
                total += m;
                if th > lim {
                    clipped += m;
                }
                if d > 0.0 {
                    top = top.max(th + std::f64::consts::FRAC_PI_2 / STEPS as f64);
                }
            }
            Extent {
                bound: top.min(lim).tan(),
                clipped: (total > 0.0).then(|| clipped / total),
                empty: total <= 0.0,
            }
        }
    }
}

/// Build the target's slope-space mass grid.
///
/// The grid extent is the smallest square holding the support with a 10 % + 3-cell margin,
/// capped at tan(slope limit). Mass on facets steeper than the limit is clipped (reported)
/// or refused per `beyond`; all mass beyond the limit is always an error.
///
/// Images: pixel (u, v) ∈ [−1, 1]² (x right, y up) is plane point (u, v)·M(tan(extent/2));
/// image area outside the plane's domain (beyond the hemisphere for `parabolic-half` and
/// `lit-sphere`) is ignored, not counted as clipped.
///
/// Lit-sphere images are pictures: the density is the pixel value × cos θ_h
/// ([`Plane::picture_weight`]).
///
/// MERL: D̃(θ_h) is the slice-averaged BRDF's specular part (`merl::split_specular`: the
/// diffuse floor and the tail below 1e-3 of the peak are dropped and reported in
/// [`TargetGrid::measured`]); at θ_d ≈ 0, BRDF ≈ D·F·G/(4cos²θ_h), so the microfacet
/// D ∝ BRDF·cos²θ_h (F, G taken as constant), and the slope density is the standard
/// P₂₂ = D·cos⁴θ_h ∝ BRDF·cos⁶θ_h.
pub fn build_target(
    spec: &TargetSpec,
    file_bytes: Option<&[u8]>,
    grid: &GridSpec,
    beyond: BeyondLimit,
) -> Result<TargetGrid, TargetError> {
    if grid.n < 8 || grid.n > 8192 {
        return Err(TargetError::InvalidParameter(format!(
            "grid size must be 8..=8192 cells, got {}",
            grid.n
        )));
    }
    let lim_deg = grid.slope_limit_deg;
    if !(lim_deg > 0.0 && lim_deg < 89.9) {
        return Err(TargetError::InvalidParameter(format!(
            "slope limit must be in (0°, 89.9°), got {lim_deg}"
        )));
    }
    let tan_lim = lim_deg.to_radians().tan();
    let bytes = || {
        file_bytes.ok_or_else(|| TargetError::MissingFile(spec.file().unwrap_or("").to_string()))
    };

    let mut measured = None;
    // Source and the sub-sample count per cell axis (so sub-sample spacing is at most about
    // the finest feature: pixel size or kernel width).
    let (src, feature_per_slope): (Source, f64) = match spec {
        TargetSpec::Image {
            mapping,
            extent_deg,
            invert,
            ..
        } => {
            let ext = finite("extent_deg", *extent_deg)?;
            if !(ext > 0.0 && ext <= 180.0) {
                return Err(TargetError::InvalidParameter(format!(
                    "extent_deg must be in (0, 180], got {ext}"
                )));
            }
            let plane = Plane::for_mapping(*mapping);
            let scale = plane.radial((0.5 * ext.to_radians()).tan());
            if !(scale.is_finite() && scale > 0.0)
                || (plane == Plane::ParabolicReflect && ext >= 179.0)
            {
                return Err(TargetError::InvalidParameter(format!(
                    "extent_deg {ext} is too wide for the {mapping:?} mapping (max 179)"
                )));
            }
            let img = decode_png(bytes()?, *invert)?;
            let pixel = 2.0 * scale / img.n as f64;
            let g0 = plane.radial_deriv(0.0);
            (Source::Image { img, plane, scale }, pixel / g0)
        }
        TargetSpec::Measured {
            theta_d_max_deg, ..
        } => {
            let td = positive("theta_d_max_deg", *theta_d_max_deg)?;
            let (specular, split) = split_specular(&parse_merl(bytes()?, td)?)?;
            measured = Some(split);
            (Source::Radial(specular), f64::INFINITY)
        }
        _ => {
            let shape = build_shape(spec)?.expect("analytic shape");
            let f = shape.feature() / Plane::AngleDeg.radial_deriv(0.0);
            (Source::Shape(shape), f)
        }
    };
    let ext_info = measure(&src, tan_lim);
    let n = grid.n;
    if ext_info.empty || ext_info.bound <= 0.0 {
        return Err(TargetError::ZeroMass);
    }
    if ext_info.clipped.is_some_and(|c| c >= 1.0 - 1e-12) {
        return Err(TargetError::AllBeyondLimit { limit_deg: lim_deg });
    }
    let extent = (ext_info.bound * 1.1 / (1.0 - 6.0 / n as f64)).min(tan_lim);
    let mut out = SlopeGrid::zeros(n, extent);
    let cell = out.cell();
    let sub = ((1.5 * cell / feature_per_slope).ceil() as usize).clamp(3, 12);
    let h = cell / sub as f64;
    let w = h * h;
    let lim2 = tan_lim * tan_lim;
    out.mass.par_chunks_mut(n).enumerate().for_each(|(j, row)| {
        for (i, m) in row.iter_mut().enumerate() {
            let p0 = -extent + i as f64 * cell;
            let q0 = -extent + j as f64 * cell;
            let mut acc = 0.0;
            for b in 0..sub {
                let q = q0 + (b as f64 + 0.5) * h;
                for a in 0..sub {
                    let p = p0 + (a as f64 + 0.5) * h;
                    if p * p + q * q <= lim2 {
                        acc += src.density(p, q);
                    }
                }
            }
            *m = acc * w;
        }
    });
    let kept = out.total();
    let clipped_fraction = match (&src, ext_info.clipped) {
        (Source::Shape(_), None) => (1.0 - kept).clamp(0.0, 1.0),
        (_, c) => c.unwrap_or(0.0),
    };
    if !(kept > 0.0 && kept.is_finite()) || clipped_fraction >= 1.0 - 1e-12 {
        return Err(if clipped_fraction > 0.0 {
            TargetError::AllBeyondLimit { limit_deg: lim_deg }
        } else {
            TargetError::ZeroMass
        });
    }
    if beyond == BeyondLimit::Error && clipped_fraction > CLIP_TOLERANCE {
        return Err(TargetError::BeyondLimit {
            fraction: clipped_fraction,
            limit_deg: lim_deg,
        });
    }
    out.normalize();
    let mut max_slope: f64 = 0.0;
    for j in 0..n {
        for i in 0..n {
            if out.mass[j * n + i] > MASS_EPS {
                let (p, q) = out.center(i, j);
                max_slope = max_slope.max((p * p + q * q).sqrt());
            }
        }
    }
    Ok(TargetGrid {
        grid: out,
        clipped_fraction,
        max_slope_deg: max_slope.atan().to_degrees().min(lim_deg),
        measured,
    })
}

#[cfg(test)]
mod tests {
    use super::super::merl::write_merl_dims_for_tests;
    use super::super::test_util::*;
    use super::*;
    use crate::design::target_spec::Mapping;

    /// A uniform image on each mapping: total 1, nothing clipped, and the mass in the slope
    /// disk |s| ≤ ρ0 equals the area of its image disk in the plane over the image's area
    /// (areas weighted by the lit sphere's cos θ_h: its pixels are radiance).
    #[test]
    fn uniform_images_normalise_and_give_area_weighted_mass() {
        let img = png_bytes(
            64,
            64,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &[200; 64 * 64],
        );
        let cases = [
            (Mapping::ParabolicHalf, 120.0, 85.0, 1.0),
            (Mapping::LitSphere, 80.0, 80.0, 0.5),
            (Mapping::ParabolicReflect, 90.0, 80.0, 0.5),
            (Mapping::Slope, 90.0, 80.0, 0.5),
        ];
        for (mapping, ext, lim, rho0) in cases {
            let t = build_target(
                &image_spec(mapping, ext),
                Some(&img),
                &grid(160, lim),
                BeyondLimit::Error,
            )
            .unwrap();
            assert!((t.grid.total() - 1.0).abs() < 1e-12);
            assert_eq!(t.clipped_fraction, 0.0);
            let plane = Plane::for_mapping(mapping);
            let scale = plane.radial((0.5 * ext.to_radians()).tan());
            // Area of the slope disk's image in the plane over the image's area, each
            // weighted by what a pixel measures (the lit sphere's cos θ_h), brute force.
            let k = 800;
            let (mut disk, mut all) = (0.0, 0.0);
            let r2 = plane.radial(rho0).powi(2);
            for b in 0..k {
                for a in 0..k {
                    let m = [
                        scale * (-1.0 + (a as f64 + 0.5) * 2.0 / k as f64),
                        scale * (-1.0 + (b as f64 + 0.5) * 2.0 / k as f64),
                    ];
                    let w = plane.picture_weight(m);
                    all += w;
                    if m[0] * m[0] + m[1] * m[1] <= r2 {
                        disk += w;
                    }
                }
            }
            let expect = disk / all;
            let mut got = 0.0;
            for j in 0..t.grid.n {
                for i in 0..t.grid.n {
                    let (p, q) = t.grid.center(i, j);
                    if p * p + q * q <= rho0 * rho0 {
                        got += t.grid.mass[j * t.grid.n + i];
                    }
                }
            }
            assert!(
                (got - expect).abs() < 0.015 * expect,
                "{mapping:?}: {got} vs {expect}"
            );
        }
    }

    #[test]
    fn image_orientation_is_y_up_and_mirrored_into_slope() {
        // A bright pixel block in the top-right quadrant of the image (u > 0, v > 0) is a
        // half vector tilted towards +x,+y: slopes p < 0, q < 0.
        let n = 32;
        let mut data = vec![0u8; n * n];
        for row in 4..8 {
            for col in 24..28 {
                data[row * n + col] = 255;
            }
        }
        let img = png_bytes(
            n as u32,
            n as u32,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &data,
        );
        let t = build_target(
            &image_spec(Mapping::ParabolicHalf, 90.0),
            Some(&img),
            &grid(64, 65.0),
            BeyondLimit::Clip,
        )
        .unwrap();
        let (mp, mq) = t.grid.mean_slope();
        assert!(mp < 0.0 && mq < 0.0, "{mp} {mq}");
    }

    #[test]
    fn bad_targets_give_errors() {
        let g = grid(32, 65.0);
        let spec = image_spec(Mapping::ParabolicHalf, 60.0);
        assert!(matches!(
            build_target(&spec, None, &g, BeyondLimit::Clip),
            Err(TargetError::MissingFile(_))
        ));
        assert!(matches!(
            build_target(&spec, Some(b"hello"), &g, BeyondLimit::Clip),
            Err(TargetError::NotPng(_))
        ));
        let mut broken = png_bytes(
            8,
            8,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &[9; 64],
        );
        broken.truncate(30);
        assert!(matches!(
            build_target(&spec, Some(&broken), &g, BeyondLimit::Clip),
            Err(TargetError::NotPng(_))
        ));
        let black = png_bytes(
            8,
            8,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &[0; 64],
        );
        assert_eq!(
            build_target(&spec, Some(&black), &g, BeyondLimit::Clip),
            Err(TargetError::ZeroMass)
        );
        let far = gauss(2.0, [150.0, 0.0]);
        for b in [BeyondLimit::Clip, BeyondLimit::Error] {
            assert!(matches!(
                build_target(&far, None, &g, b),
                Err(TargetError::AllBeyondLimit { .. })
            ));
        }
        // An image whose only bright pixels are steeper than the limit.
        let mut edge = vec![0u8; 64];
        edge[4 * 8 + 7] = 255;
        let img = png_bytes(8, 8, png::ColorType::Grayscale, png::BitDepth::Eight, &edge);
        assert!(matches!(
            build_target(
                &image_spec(Mapping::ParabolicHalf, 170.0),
                Some(&img),
                &g,
                BeyondLimit::Clip
            ),
            Err(TargetError::AllBeyondLimit { .. })
        ));
        let merl = TargetSpec::Measured {
            path: "x.binary".into(),
            theta_d_max_deg: 3.0,
        };
        let small = write_merl_dims_for_tests([4, 2, 2], |_, _, _| 1.0);
        let e = build_target(
            &merl,
            Some(&small[..small.len() - 8]),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap_err();
        assert_eq!(
            e,
            TargetError::MerlWrongSize {
                got: 12 + 24 * 16 - 8,
                expected: 12 + 24 * 16
            }
        );
        assert!(e.to_string().contains("wrong size"));
        assert!(matches!(
            build_target(&gauss(-1.0, [0.0, 0.0]), None, &g, BeyondLimit::Clip),
            Err(TargetError::InvalidParameter(_))
        ));
    }

    #[test]
    #[ignore]
    fn timing_targets() {
        let g = GridSpec::default();
        for spec in [
            gauss(8.0, [0.0, 0.0]),
            TargetSpec::Spiral {
                turns: 3.0,
                radius_deg: 30.0,
                inner_radius_deg: 0.0,
                width_deg: 1.0,
            },
            TargetSpec::Star {
                points: 6,
                radius_deg: 25.0,
                width_deg: 1.0,
                rotation_deg: 0.0,
            },
        ] {
            let t0 = std::time::Instant::now();
            let t = build_target(&spec, None, &g, BeyondLimit::Clip).unwrap();
            println!(
                "{:?}: {:.1} ms, extent {:.4}, max slope {:.2}°",
                spec,
                t0.elapsed().as_secs_f64() * 1e3,
                t.grid.extent,
                t.max_slope_deg
            );
        }
        let img = png_bytes(
            512,
            512,
            png::ColorType::Grayscale,
            png::BitDepth::Eight,
            &vec![128; 512 * 512],
        );
        let t0 = std::time::Instant::now();
        build_target(
            &image_spec(Mapping::ParabolicHalf, 60.0),
            Some(&img),
            &g,
            BeyondLimit::Clip,
        )
        .unwrap();
        println!(
            "512² image on 256² grid: {:.1} ms",
            t0.elapsed().as_secs_f64() * 1e3
        );
    }
}
