//! The round trip of issue 11: an asymmetric painting on each of the four mappings becomes
//! a target, a surface of facets drawn from it, and a simulated picture that must show the
//! painting — not the painting rotated by 180°, which is what the lit sphere's old sign did.

use super::*;
use crate::design::target::{build_target, BeyondLimit, GridSpec, Mapping, TargetSpec};
use crate::types::{no_progress, FacetField, Lobe};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const PAINT: usize = 32;
const PICTURE: usize = 16;
const EXTENT_DEG: f64 = 40.0;

/// Two blobs of different size and brightness at (0.45, 0.2) and (−0.15, −0.5) (u right,
/// v up): no symmetry maps it onto itself.
fn painting() -> Vec<f64> {
    let mut v = vec![0.0; PAINT * PAINT];
    for row in 0..PAINT {
        for col in 0..PAINT {
            let [u, w] = pixel_plane_point(col, row, PAINT, 1.0);
            let blob = |cu: f64, cw: f64, s: f64| {
                (-((u - cu).powi(2) + (w - cw).powi(2)) / (2.0 * s * s)).exp()
            };
            v[row * PAINT + col] = blob(0.45, 0.2, 0.14) + 0.6 * blob(-0.15, -0.5, 0.09);
        }
    }
    v
}

fn png_of(v: &[f64]) -> Vec<u8> {
    let max = v.iter().cloned().fold(0.0, f64::max);
    let data: Vec<u8> = v.iter().map(|x| (255.0 * x / max).round() as u8).collect();
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, PAINT as u32, PAINT as u32);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Eight);
        e.write_header().unwrap().write_image_data(&data).unwrap();
    }
    out
}

/// The painting averaged down to the picture's pixels (each picture pixel = 2×2 painted).
fn downsample(v: &[f64]) -> Vec<f64> {
    let k = PAINT / PICTURE;
    let mut out = vec![0.0; PICTURE * PICTURE];
    for row in 0..PAINT {
        for col in 0..PAINT {
            out[(row / k) * PICTURE + col / k] += v[row * PAINT + col];
        }
    }
    out
}

fn rotate_180(v: &[f64]) -> Vec<f64> {
    v.iter().rev().cloned().collect()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

/// A w×w tile whose facet slopes are drawn from the target's mass grid (inverse CDF,
/// uniform inside the cell), all centre heights 0: "the designed material" as far as its
/// slope distribution goes, without the rest of the pipeline.
fn tile_from(target: &SlopeGrid, w: usize, seed: u64) -> FacetField {
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut cdf = Vec::with_capacity(target.mass.len());
    let mut acc = 0.0;
    for m in &target.mass {
        acc += m;
        cdf.push(acc);
    }
    let (mut p, mut q) = (Vec::new(), Vec::new());
    for _ in 0..w * w {
        let x = rng.gen::<f64>() * acc;
        let k = cdf.partition_point(|&c| c < x).min(cdf.len() - 1);
        let (pc, qc) = target.center(k % target.n, k / target.n);
        let c = target.cell();
        p.push(pc + (rng.gen::<f64>() - 0.5) * c);
        q.push(qc + (rng.gen::<f64>() - 0.5) * c);
    }
    FacetField {
        w,
        h: w,
        facet_size_mm: 1.0,
        p,
        q,
        z_mm: vec![0.0; w * w],
    }
}

fn material() -> Material {
    Material {
        lobe: Lobe { width_deg: 0.24 },
        ior: [1.2, 7.0],
    }
}

/// Painting → target → tile → picture, for one mapping.
fn round_trip(mapping: Mapping) -> (Vec<f64>, Vec<f64>) {
    let paint = painting();
    let spec = TargetSpec::Image {
        path: "paint.png".into(),
        mapping,
        extent_deg: EXTENT_DEG,
        invert: false,
    };
    let grid = GridSpec {
        n: 96,
        slope_limit_deg: 65.0,
    };
    let t = build_target(&spec, Some(&png_of(&paint)), &grid, BeyondLimit::Error).unwrap();
    let tile = tile_from(&t.grid, 48, 7);
    let plane = Plane::for_mapping(mapping);
    let scale = plane.radial((0.5 * EXTENT_DEG.to_radians()).tan());
    let picture = if mapping == Mapping::LitSphere {
        let shot = SphereShot {
            pixels: PICTURE,
            scale,
            rays: 3000,
            cone_deg: 2.0,
            seed: 11,
            max_bounces: 4,
        };
        no_progress(|pr| {
            lit_sphere_picture(SimSurface::Facets(&tile), &material(), &shot, &t.grid, pr)
        })
        .unwrap()
    } else {
        let params = SimParams {
            rays: 300_000,
            seed: 5,
            ..SimParams::default()
        };
        let sim = no_progress(|pr| {
            simulate(SimSurface::Facets(&tile), &material(), &params, &t.grid, pr)
        })
        .unwrap();
        plane_picture(&sim.exit, plane, scale, PICTURE)
    };
    (picture, downsample(&paint))
}

#[test]
fn every_mapping_pictures_its_painting_the_right_way_round() {
    for mapping in [
        Mapping::ParabolicHalf,
        Mapping::ParabolicReflect,
        Mapping::Slope,
        Mapping::LitSphere,
    ] {
        let (picture, paint) = round_trip(mapping);
        let same = correlation(&picture, &paint);
        let turned = correlation(&picture, &rotate_180(&paint));
        assert!(
            same > 0.85 && turned < 0.3,
            "{mapping:?}: correlation {same:.3} with the painting, {turned:.3} with it turned 180°"
        );
    }
}

#[test]
fn bad_shots_are_errors() {
    let tile = crate::verify::bench_random_tile(2, 2, 0.1, 1.0, 1);
    let shot = SphereShot {
        pixels: 4,
        scale: 1.2,
        rays: 10,
        cone_deg: 2.0,
        seed: 1,
        max_bounces: 2,
    };
    let grid = SlopeGrid::zeros(8, 0.5);
    let r = no_progress(|pr| {
        lit_sphere_picture(SimSurface::Facets(&tile), &material(), &shot, &grid, pr)
    });
    assert!(matches!(r, Err(SimError::Invalid(_))));
}
