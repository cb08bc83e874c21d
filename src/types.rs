//! Data that crosses stage boundaries.
//!
//! Every artifact the build engine stores is one of these types (or a struct of them),
//! serialised with `postcard`. Conventions (DESIGN.md §1):
//! - heights z(x, y): x right, y away, z up; slopes p = dz/dx, q = dz/dy (dimensionless);
//! - a facet with slopes (p, q) has normal (-p, -q, 1)/sqrt(1 + p² + q²);
//! - under light from straight above, that facet mirrors light into the direction whose
//!   parabolic-map coordinates are (-p, -q): slope space *is* the parabolic map of reflected
//!   directions, mirrored;
//! - all lengths are millimetres.

use serde::{Deserialize, Serialize};

/// A distribution tabulated on a square grid in slope space, (p, q) ∈ [-extent, extent]².
///
/// `mass[j * n + i]` is the probability mass of cell (i, j): i runs along p, j along q, and
/// the cell centre is `(-extent + (i + ½)·cell, -extent + (j + ½)·cell)` with
/// `cell = 2·extent / n`. Masses, not densities: a normalised grid sums to 1.
///
/// The same type holds reflected-light distributions: there cell (p, q) holds the energy
/// leaving in the direction a mirror facet of slopes (p, q) would send vertical light to,
/// i.e. the direction with parabolic coordinates (-p, -q).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlopeGrid {
    pub n: usize,
    pub extent: f64,
    pub mass: Vec<f64>,
}

impl SlopeGrid {
    /// A grid of zeros.
    pub fn zeros(n: usize, extent: f64) -> Self {
        SlopeGrid {
            n,
            extent,
            mass: vec![0.0; n * n],
        }
    }

    /// Width of one cell in slope units.
    pub fn cell(&self) -> f64 {
        2.0 * self.extent / self.n as f64
    }

    /// Slope-space centre (p, q) of cell (i, j).
    pub fn center(&self, i: usize, j: usize) -> (f64, f64) {
        let c = self.cell();
        (
            -self.extent + (i as f64 + 0.5) * c,
            -self.extent + (j as f64 + 0.5) * c,
        )
    }

    /// The cell containing slope (p, q), or `None` outside the grid.
    pub fn cell_of(&self, p: f64, q: f64) -> Option<(usize, usize)> {
        let c = self.cell();
        let fi = (p + self.extent) / c;
        let fj = (q + self.extent) / c;
        if !(fi >= 0.0 && fj >= 0.0) {
            return None;
        }
        let (i, j) = (fi as usize, fj as usize);
        (i < self.n && j < self.n).then_some((i, j))
    }

    /// Sum of all masses (fixed order: row-major).
    pub fn total(&self) -> f64 {
        self.mass.iter().sum()
    }

    /// Scale so the masses sum to 1; returns the previous total.
    pub fn normalize(&mut self) -> f64 {
        let t = self.total();
        if t > 0.0 {
            for m in &mut self.mass {
                *m /= t;
            }
        }
        t
    }

    /// Mean slope (E[p], E[q]) of the distribution.
    pub fn mean_slope(&self) -> (f64, f64) {
        let (mut sp, mut sq, mut t) = (0.0, 0.0, 0.0);
        for j in 0..self.n {
            for i in 0..self.n {
                let m = self.mass[j * self.n + i];
                let (p, q) = self.center(i, j);
                sp += m * p;
                sq += m * q;
                t += m;
            }
        }
        if t > 0.0 {
            (sp / t, sq / t)
        } else {
            (0.0, 0.0)
        }
    }
}

/// N slope samples drawn from a microfacet distribution (paper §3.3, "Sampling").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Samples {
    /// `(p, q)` per sample.
    pub slopes: Vec<[f64; 2]>,
}

/// Slopes arranged on a cyclic w×h facet grid; index `y * w + x` (row-major, `[y][x]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SlopeField {
    pub w: usize,
    pub h: usize,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
}

impl SlopeField {
    /// Index of facet (x, y) with cyclic wrap-around.
    pub fn idx(&self, x: isize, y: isize) -> usize {
        let w = self.w as isize;
        let h = self.h as isize;
        (y.rem_euclid(h) * w + x.rem_euclid(w)) as usize
    }
}

/// Facets with slopes and centre heights: the designed surface.
///
/// Facet (x, y) covers `[x·s, (x+1)·s] × [y·s, (y+1)·s]` (s = `facet_size_mm`) and is the
/// plane `z = z_mm[i] + p[i]·(X − (x+½)s) + q[i]·(Y − (y+½)s)`. Neighbouring planes need not
/// meet: the gaps are vertical walls. Heights are shifted so the lowest centre is 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FacetField {
    pub w: usize,
    pub h: usize,
    pub facet_size_mm: f64,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
    /// Centre heights in mm, row-major `[y][x]`.
    pub z_mm: Vec<f64>,
}

impl FacetField {
    /// Height of facet i's plane at (X, Y) in mm (X, Y need not lie on the facet).
    pub fn plane_height(&self, i: usize, x_mm: f64, y_mm: f64) -> f64 {
        let s = self.facet_size_mm;
        let fx = (i % self.w) as f64;
        let fy = (i / self.w) as f64;
        self.z_mm[i] + self.p[i] * (x_mm - (fx + 0.5) * s) + self.q[i] * (y_mm - (fy + 0.5) * s)
    }

    /// Height of the designed surface at (X, Y), wrapping periodically.
    pub fn height_at(&self, x_mm: f64, y_mm: f64) -> f64 {
        let s = self.facet_size_mm;
        let (tw, th) = (self.w as f64 * s, self.h as f64 * s);
        let xw = x_mm.rem_euclid(tw);
        let yw = y_mm.rem_euclid(th);
        let fx = ((xw / s) as usize).min(self.w - 1);
        let fy = ((yw / s) as usize).min(self.h - 1);
        let i = fy * self.w + fx;
        self.plane_height(i, xw, yw)
    }

    /// Highest point of the surface (the maximum over facet corners), mm.
    pub fn top_mm(&self) -> f64 {
        let h = self.facet_size_mm / 2.0;
        (0..self.z_mm.len())
            .map(|i| self.z_mm[i] + (self.p[i].abs() + self.q[i].abs()) * h)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Lowest point of the surface (the minimum over facet corners), mm.
    pub fn bottom_mm(&self) -> f64 {
        let h = self.facet_size_mm / 2.0;
        (0..self.z_mm.len())
            .map(|i| self.z_mm[i] - (self.p[i].abs() + self.q[i].abs()) * h)
            .fold(f64::INFINITY, f64::min)
    }
}

/// A height raster: `z_mm[j * nx + i]` is the height at `(i·dx_mm, j·dy_mm)`.
/// Used for the designed surface at machine resolution and for the as-milled surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeightRaster {
    pub nx: usize,
    pub ny: usize,
    pub dx_mm: f64,
    pub dy_mm: f64,
    pub z_mm: Vec<f32>,
}

impl HeightRaster {
    /// The raster as a borrowed view, what the tracer and the previews read.
    pub fn view(&self) -> HeightView<'_> {
        HeightView {
            nx: self.nx,
            ny: self.ny,
            dx_mm: self.dx_mm,
            dy_mm: self.dy_mm,
            z_mm: &self.z_mm,
        }
    }
}

/// A height raster whose samples live elsewhere: in a [`HeightRaster`] or in a memory map
/// of the as-milled raster's blob (issue 14: a 300×300 tile's raster is not copied into
/// the stage that reads it). Same layout: `z_mm[j * nx + i]` at `(i·dx_mm, j·dy_mm)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeightView<'a> {
    pub nx: usize,
    pub ny: usize,
    pub dx_mm: f64,
    pub dy_mm: f64,
    pub z_mm: &'a [f32],
}

/// The cutting shape of a tool. Heights of the tool surface are measured up from its lowest
/// point (the tip), as a function of the distance r from the tool axis.
#[derive(Clone, Debug, PartialEq)]
pub enum ToolShape {
    /// V-bit / engraving cone with a flat tip: `f(r) = max(0, r − tip/2) / tan(angle/2)`.
    Cone {
        included_angle_deg: f64,
        tip_diameter_mm: f64,
    },
    /// Ball end mill of the given diameter.
    Ball { diameter_mm: f64 },
    /// Flat end mill of the given diameter.
    Flat { diameter_mm: f64 },
}

/// A cutting tool: shape plus the length that can cut.
#[derive(Clone, Debug, PartialEq)]
pub struct Tool {
    pub shape: ToolShape,
    /// Length of the cutting part; the depth of cut may not exceed it.
    pub flute_length_mm: f64,
    /// Largest cutting radius the tool has (the shank radius for a cone).
    pub max_radius_mm: f64,
}

impl Tool {
    /// Height of the tool surface above its tip at radius r (mm); `f64::INFINITY` beyond the
    /// tool's radius.
    pub fn profile(&self, r: f64) -> f64 {
        if r > self.max_radius_mm {
            return f64::INFINITY;
        }
        match self.shape {
            ToolShape::Cone {
                included_angle_deg,
                tip_diameter_mm,
            } => {
                let half = (included_angle_deg / 2.0).to_radians();
                (r - tip_diameter_mm / 2.0).max(0.0) / half.tan()
            }
            ToolShape::Ball { diameter_mm } => {
                let rad = diameter_mm / 2.0;
                if r >= rad {
                    rad
                } else {
                    rad - (rad * rad - r * r).sqrt()
                }
            }
            ToolShape::Flat { .. } => 0.0,
        }
    }

    /// The steepest surface slope (dz/dr, as an angle from horizontal, degrees) the flank
    /// can cut; steeper facets will be left with material.
    pub fn max_cuttable_slope_deg(&self) -> f64 {
        match self.shape {
            ToolShape::Cone {
                included_angle_deg, ..
            } => 90.0 - included_angle_deg / 2.0,
            ToolShape::Ball { .. } => 90.0,
            ToolShape::Flat { .. } => 90.0,
        }
    }
}

/// Light set-up for the virtual gonioreflectometer.
#[derive(Clone, Debug, PartialEq)]
pub struct LightSetup {
    /// Direction *towards* the light (unit vector, z up). Default (0, 0, 1).
    pub direction: [f64; 3],
    /// Distance of the wall detector from the sample, mm (paper Fig. 5–6).
    pub wall_distance_mm: f64,
}

/// The base BRDF's half-angle lobe (paper §3.1): a rotationally symmetric lobe around the
/// microfacet normal. `width_deg` is the standard deviation of the angle between the
/// half vector and the facet normal; 0 means a perfect mirror.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    pub width_deg: f64,
}

/// The base material's optics, as the simulation sees it (its preview colour is
/// [`crate::preview::glb::Finish`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub lobe: Lobe,
    /// Complex index of refraction (n, k) for the conductor Fresnel term.
    pub ior: [f64; 2],
}

/// One point of the annealing energy trace.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    /// Proposals made so far.
    pub proposals: u64,
    pub temperature: f64,
    pub energy: f64,
}

/// Cooperative cancellation and progress for long pure computations (annealing,
/// simulation, drop-cutter). The core only *reads* the flag and *calls* the callback; it
/// never does I/O itself.
pub struct Progress<'a> {
    pub cancel: &'a std::sync::atomic::AtomicBool,
    /// Called with a fraction in [0, 1]; must be cheap.
    pub report: &'a (dyn Fn(f64) + Sync),
}

impl Progress<'_> {
    /// True when the build asked this computation to stop.
    pub fn cancelled(&self) -> bool {
        self.cancel.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// A computation stopped because the build was cancelled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;

/// A progress handle that never cancels and reports nowhere (tests, benches).
pub fn no_progress<R>(f: impl FnOnce(&Progress) -> R) -> R {
    let flag = std::sync::atomic::AtomicBool::new(false);
    let sink = |_f: f64| {};
    f(&Progress {
        cancel: &flag,
        report: &sink,
    })
}
