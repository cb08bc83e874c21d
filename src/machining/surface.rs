//! The designed surface as a height raster at the machine step (paper §4: each facet is
//! upsampled to a plane at 0.001 in spacing).

use super::{grid_spacing, invalid, MachiningError};
use crate::types::{FacetField, HeightRaster};

/// The designed surface's raster without its heights: its size and spacing, and the facets
/// that give any row on demand. At 300×300 facets of 0.254 mm the raster is 3001² points
/// (36 MB of f32), so the exports read it row by row ([`SurfaceGrid::row`]) instead of
/// holding it (issue 14).
pub struct SurfaceGrid<'a> {
    facets: &'a FacetField,
    pub nx: usize,
    pub ny: usize,
    pub dx_mm: f64,
    pub dy_mm: f64,
}

impl SurfaceGrid<'_> {
    /// Heights of row `j` (y = j·dy) into `out` (`nx` long).
    pub fn row(&self, j: usize, out: &mut [f32]) {
        let y = j as f64 * self.dy_mm;
        for (i, z) in out.iter_mut().enumerate() {
            *z = self.facets.height_at(i as f64 * self.dx_mm, y) as f32;
        }
    }

    /// The whole raster, for callers that need random access to it.
    pub fn to_raster(&self) -> HeightRaster {
        let mut z = vec![0f32; self.nx * self.ny];
        for (j, row) in z.chunks_mut(self.nx).enumerate() {
            self.row(j, row);
        }
        HeightRaster {
            nx: self.nx,
            ny: self.ny,
            dx_mm: self.dx_mm,
            dy_mm: self.dy_mm,
            z_mm: z,
        }
    }
}

/// The raster of the designed (periodic) facets on the panel `repeat[0]·w·s × repeat[1]·h·s`,
/// at spacing ≤ `step_mm` with both edges sampled, in the design's z (lowest facet centre
/// 0). Points exactly on a facet edge take the facet whose square starts there
/// (`FacetField::height_at`).
pub fn surface_grid(
    facets: &FacetField,
    step_mm: f64,
    repeat: [usize; 2],
) -> Result<SurfaceGrid<'_>, MachiningError> {
    super::check_facets(facets)?;
    if !(step_mm.is_finite() && step_mm > 0.0) {
        return Err(invalid("raster step", format!("{step_mm} mm must be > 0")));
    }
    if repeat[0] == 0 || repeat[1] == 0 {
        return Err(invalid(
            "repeat",
            format!("{repeat:?} must be at least [1, 1]"),
        ));
    }
    let s = facets.facet_size_mm;
    let (ix, dx) = grid_spacing(facets.w as f64 * s * repeat[0] as f64, step_mm);
    let (iy, dy) = grid_spacing(facets.h as f64 * s * repeat[1] as f64, step_mm);
    let (nx, ny) = (ix + 1, iy + 1);
    if (nx as f64) * (ny as f64) > 2.0e9 {
        return Err(invalid(
            "raster step",
            format!("{nx}×{ny} points is too many"),
        ));
    }
    Ok(SurfaceGrid {
        facets,
        nx,
        ny,
        dx_mm: dx,
        dy_mm: dy,
    })
}

/// [`surface_grid`]'s heights, whole.
pub fn surface_raster(
    facets: &FacetField,
    step_mm: f64,
    repeat: [usize; 2],
) -> Result<HeightRaster, MachiningError> {
    Ok(surface_grid(facets, step_mm, repeat)?.to_raster())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::testutil::random_field;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    #[test]
    fn raster_samples_planes_and_repeats() {
        let mut rng = Pcg64::seed_from_u64(8);
        let f = random_field(&mut rng, 3, 2, 1.0, 0.5);
        let r = surface_raster(&f, 0.3, [2, 1]).unwrap();
        assert_eq!((r.nx, r.ny), (21, 8));
        assert!((r.dx_mm * 20.0 - 6.0).abs() < 1e-12);
        for j in 0..r.ny {
            for i in 0..r.nx {
                let (x, y) = (i as f64 * r.dx_mm, j as f64 * r.dy_mm);
                // Brute force: find the facet by scanning all squares of the 2×1 panel.
                let (xw, yw) = (x % 3.0, y.min(1.999_999_999));
                let xw = if i == r.nx - 1 { 0.0 } else { xw };
                let fi = (0..6)
                    .find(|&k| {
                        let (fx, fy) = ((k % 3) as f64, (k / 3) as f64);
                        xw >= fx && xw < fx + 1.0 && yw >= fy && yw < fy + 1.0
                    })
                    .unwrap();
                let yw = if j == r.ny - 1 { 0.0 } else { y };
                let fi = if j == r.ny - 1 { fi % 3 } else { fi };
                let want = f.plane_height(fi, xw, yw) as f32;
                assert!((r.z_mm[j * r.nx + i] - want).abs() < 1e-5, "({x}, {y})");
            }
        }
        assert!(surface_raster(&f, -1.0, [1, 1]).is_err());
    }
}
