//! Pictures of a simulated material in the target mappings (DESIGN.md "target"): the other
//! half of the round trip painting → target → surface → picture.
//!
//! - The parabolic maps (`parabolic-half`, `parabolic-reflect`, `slope`) picture where
//!   vertical light goes: [`plane_picture`] bins a simulation's exit distribution into the
//!   painting's pixels.
//! - The lit sphere is a photograph of a sphere of the material with the light at the
//!   camera: [`lit_sphere_picture`] renders it by simulation. The sphere point shown at
//!   pixel (u, v) has normal N with N_xy = (u, v)·scale; there the tile is tilted by the
//!   minimal rotation R_N from z to N, so in the tile's frame the light (and the camera)
//!   sit at R_N⁻¹·z = (−N_x, −N_y, N_z). The pixel's brightness is the energy the tile sends
//!   back into a small cone around that direction, per unit of incident beam — radiance up
//!   to a constant.
//!
//! Pixels follow the painting's convention (`design::target`): `pixels × pixels`, row 0 at
//! the top, pixel centre (u, v) ∈ [−1, 1]², y up.

use super::detector::SPECULAR_BIN_DEG;
use super::raytrace::{simulate, SimError, SimParams, SimSurface};
use crate::design::target::Plane;
use crate::types::{LightSetup, Material, Progress, SlopeGrid};

/// Plane point (the mapping's coordinates) of pixel (col, row) of a `pixels²` picture
/// spanning `[−scale, scale]²`.
pub fn pixel_plane_point(col: usize, row: usize, pixels: usize, scale: f64) -> [f64; 2] {
    let n = pixels as f64;
    [
        scale * (-1.0 + (col as f64 + 0.5) * 2.0 / n),
        scale * (1.0 - (row as f64 + 0.5) * 2.0 / n),
    ]
}

/// The picture a parabolic mapping shows of an exit distribution under vertical light:
/// the energy of every exit cell summed into the pixel its centre maps to (`plane` is the
/// painting's mapping, `scale` its plane half-width, as `build_target` computes it). A
/// cell's energy is density × its plane area, so each pixel holds its plane density × the
/// pixel's area: the painting, up to a constant, where the surface reproduces it.
pub fn plane_picture(exit: &SlopeGrid, plane: Plane, scale: f64, pixels: usize) -> Vec<f64> {
    let mut out = vec![0.0; pixels * pixels];
    let n = pixels as f64;
    for j in 0..exit.n {
        for i in 0..exit.n {
            let m = exit.mass[j * exit.n + i];
            if m <= 0.0 {
                continue;
            }
            let (p, q) = exit.center(i, j);
            let x = plane.to_plane(p, q);
            let col = (x[0] / scale + 1.0) * 0.5 * n;
            let row = (1.0 - x[1] / scale) * 0.5 * n;
            if col >= 0.0 && row >= 0.0 && col < n && row < n {
                out[row as usize * pixels + col as usize] += m;
            }
        }
    }
    out
}

/// Energy (per ray) of an angle histogram within `cone_deg` of its axis.
fn cone_energy(hist: &[f64], cone_deg: f64) -> f64 {
    let x = (cone_deg / SPECULAR_BIN_DEG).max(0.0);
    let full = (x.floor() as usize).min(hist.len());
    let mut e: f64 = hist[..full].iter().sum();
    if full < hist.len() {
        e += hist[full] * (x - full as f64);
    }
    e
}

/// How to photograph a lit sphere.
#[derive(Clone, Debug, PartialEq)]
pub struct SphereShot {
    /// The picture is `pixels × pixels`.
    pub pixels: usize,
    /// Half-width of the picture in the lit-sphere plane: sin θ_h at the right edge's
    /// middle (`build_target`'s scale, sin(extent/2)); < 1.
    pub scale: f64,
    /// Rays per pixel.
    pub rays: u64,
    /// Half-angle of the camera's acceptance cone around the light, degrees.
    pub cone_deg: f64,
    pub seed: u64,
    pub max_bounces: u32,
}

/// Photograph a sphere of `material` made of `surface` with the light at the camera (see
/// the module notes). One simulation per pixel on the sphere (pixels off the sphere are 0),
/// each seeded from (seed, pixel).
pub fn lit_sphere_picture(
    surface: SimSurface,
    material: &Material,
    shot: &SphereShot,
    grid_template: &SlopeGrid,
    progress: &Progress,
) -> Result<Vec<f64>, SimError> {
    if !(shot.scale > 0.0 && shot.scale < 1.0) || shot.pixels == 0 {
        return Err(SimError::Invalid(
            "a lit-sphere picture needs 0 < scale < 1 and at least one pixel".into(),
        ));
    }
    let n = shot.pixels;
    let mut out = vec![0.0; n * n];
    for row in 0..n {
        for col in 0..n {
            if progress.cancelled() {
                return Err(SimError::Cancelled);
            }
            let m = pixel_plane_point(col, row, n, shot.scale);
            let r2 = m[0] * m[0] + m[1] * m[1];
            if r2 >= 1.0 {
                continue;
            }
            let light = [-m[0], -m[1], (1.0 - r2).sqrt()];
            let params = SimParams {
                rays: shot.rays,
                seed: shot.seed ^ ((row * n + col) as u64).wrapping_mul(0x9E37_79B9),
                max_bounces: shot.max_bounces,
                light: LightSetup {
                    direction: light,
                    wall_distance_mm: 1000.0,
                },
                wall_pixels: 1,
                ..SimParams::default()
            };
            let quiet = Progress {
                cancel: progress.cancel,
                report: &|_| {},
            };
            let sim = simulate(surface, material, &params, grid_template, &quiet)?;
            out[row * n + col] = cone_energy(&sim.retro_hist, shot.cone_deg);
        }
        (progress.report)((row + 1) as f64 / n as f64);
    }
    Ok(out)
}

#[cfg(test)]
#[path = "sphere_tests.rs"]
mod tests;
