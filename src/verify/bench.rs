//! Stand-in surfaces and the throughput figure of the tracer, for `glint bench` and tests.

use super::raytrace::{simulate, SimError, SimParams, SimSurface};
use crate::types::{FacetField, HeightRaster, Material, SlopeGrid};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// A w×h tile of random slopes, uniform in the disc |∇z| ≤ `max_slope`, all centre heights
/// 0 (so neighbouring facets meet in walls: a pessimistic case for the tracer).
pub fn bench_random_tile(
    w: usize,
    h: usize,
    max_slope: f64,
    facet_size_mm: f64,
    seed: u64,
) -> FacetField {
    let mut rng = Pcg64::seed_from_u64(seed);
    let n = w * h;
    let (mut p, mut q) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let r = max_slope * rng.gen::<f64>().sqrt();
        let a = std::f64::consts::TAU * rng.gen::<f64>();
        p.push(r * a.cos());
        q.push(r * a.sin());
    }
    FacetField {
        w,
        h,
        facet_size_mm,
        p,
        q,
        z_mm: vec![0.0; n],
    }
}

/// Sample a facet field's height at raster points `(i·dx, j·dy)`, i < nx, j < ny,
/// dx = tile width / nx: one period, as `SimSurface::Raster` wants it (x = nx·dx is x = 0).
pub fn rasterize_facets(f: &FacetField, nx: usize, ny: usize) -> HeightRaster {
    let (tw, th) = (f.w as f64 * f.facet_size_mm, f.h as f64 * f.facet_size_mm);
    let (dx, dy) = (tw / nx.max(1) as f64, th / ny.max(1) as f64);
    let mut z = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            z.push(f.height_at(i as f64 * dx, j as f64 * dy) as f32);
        }
    }
    HeightRaster {
        nx,
        ny,
        dx_mm: dx,
        dy_mm: dy,
        z_mm: z,
    }
}

/// Throughput of the tracer (rays per second of wall-clock time, current rayon pool).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchFigures {
    pub rays: u64,
    pub facets_rays_per_s: f64,
    pub raster_rays_per_s: f64,
    pub facets_multi_bounce_fraction: f64,
    pub raster_multi_bounce_fraction: f64,
}

/// Time `simulate` on a 30×30 random-slope tile (|slope| ≤ 0.3, up to 4 bounces, lobe 1°,
/// aluminium) and on its 1200×1200 raster.
pub fn bench_throughput(rays: u64, seed: u64) -> Result<BenchFigures, SimError> {
    let field = bench_random_tile(30, 30, 0.3, 1.0, seed);
    let raster = rasterize_facets(&field, 1200, 1200);
    let material = Material {
        lobe: crate::types::Lobe { width_deg: 1.0 },
        ior: [1.2, 7.0],
    };
    let params = SimParams {
        rays,
        seed,
        ..SimParams::default()
    };
    let grid = SlopeGrid::zeros(64, 1.0);
    let time = |s: SimSurface| -> Result<(f64, f64), SimError> {
        let t = std::time::Instant::now();
        let r = crate::types::no_progress(|pr| simulate(s, &material, &params, &grid, pr))?;
        Ok((
            rays as f64 / t.elapsed().as_secs_f64(),
            r.multi_bounce_fraction,
        ))
    };
    let (fr, fm) = time(SimSurface::Facets(&field))?;
    let (rr, rm) = time(SimSurface::Raster(raster.view()))?;
    Ok(BenchFigures {
        rays,
        facets_rays_per_s: fr,
        raster_rays_per_s: rr,
        facets_multi_bounce_fraction: fm,
        raster_multi_bounce_fraction: rm,
    })
}
