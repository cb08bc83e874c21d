//! Monte-Carlo ray tracer over one periodic tile (paper §3.4, DESIGN.md "simulate").
//!
//! A collimated beam falls on the tile. Each ray is walked through the tile's cells and
//! intersected exactly with the surface ([`super::surfaces`]); at every bounce the base lobe
//! is sampled and weighted ([`super::optics`]: Beckmann micro-slopes of σ = `lobe.width_deg`
//! per axis, Smith shadowing-masking, exact conductor Fresnel F(ω_i·m) for the complex IOR
//! (n, k)). Energy 1 − F is absorbed; energy the micro-geometry shadows or masks is booked
//! as `masked`. Exiting rays are binned by [`super::detector`].
//!
//! Analytic checks (see the tests), perfect mirror, vertical light, facet size s:
//! - saw-tooth (one facet of slope p per tile, a wall of height p·s at each tile edge): the
//!   reflection leaves at θ_r = 2·atan p; a ray hitting at x₀ (from the low edge) reaches
//!   the wall iff x₀/s < p/(p + cot θ_r): that fraction bounces twice.
//! - symmetric V-groove, faces tilted β from horizontal (half-angle α = 90° − β): the
//!   double-bounce fraction is 1 − 2·cos 2β = 1 + 2·cos 2α for 30° ≤ β ≤ 45°, 0 below 30°,
//!   and no ray bounces three times for β < 45°.
//!
//! Determinism: rays come in blocks of `block`; block b uses its own Pcg64 seeded from
//! (seed, b); blocks run on rayon in fixed waves and are merged in block order, so the
//! result is byte-identical for any thread count (one wave's merge runs while the next wave
//! is traced, still in block order). Odd-numbered blocks are also tallied on
//! their own ([`SimResult::odd`]): two independently seeded halves of the same run, whose
//! difference is the Monte-Carlo noise.

use super::detector::{Detectors, Event, Exitant, Rim, Tally};
use super::optics::{sample_lobe, Conductor};
use super::surfaces::{trace_segment, FacetTile, RasterTile, Ray, Segment, Tile};
use crate::types::{Cancelled, FacetField, HeightView, LightSetup, Material, Progress, SlopeGrid};
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU64, Ordering};

pub use super::detector::SPECULAR_BIN_DEG;

/// Blocks run in parallel per wave; waves bound the memory of unmerged block results.
const WAVE: usize = 32;

/// The surface to simulate. Both are one period of an endless tiling.
#[derive(Clone, Copy, Debug)]
pub enum SimSurface<'a> {
    Facets(&'a FacetField),
    /// One period: sample (i, j) at (i·dx, j·dy), i < nx, j < ny (see `surfaces`).
    Raster(HeightView<'a>),
}

/// Parameters of one simulation.
#[derive(Clone, Debug, PartialEq)]
pub struct SimParams {
    /// Number of rays (each carries energy 1 at the start).
    pub rays: u64,
    pub seed: u64,
    /// Bounces per ray; a ray that would bounce once more is counted as `truncated`.
    pub max_bounces: u32,
    pub light: LightSetup,
    /// Rays per RNG block (the unit of determinism and of cancellation checks).
    pub block: u64,
    /// The wall image is `wall_pixels × wall_pixels`.
    pub wall_pixels: usize,
    /// The wall image covers `[-w, w]²` mm on the wall.
    pub wall_half_width_mm: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            rays: 200_000,
            seed: 0,
            max_bounces: 4,
            light: LightSetup {
                direction: [0.0, 0.0, 1.0],
                wall_distance_mm: 1000.0,
            },
            block: 4096,
            wall_pixels: 256,
            wall_half_width_mm: 1000.0,
        }
    }
}

/// What the virtual gonioreflectometer measured. All energies are per ray (divided by
/// `rays`), so `reflected + absorbed + masked + truncated = 1` up to rounding.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimResult {
    /// Energy by exit direction, binned like the grid template: cell (p, q) holds energy
    /// leaving toward parabolic coordinates (−p, −q) (see `types::SlopeGrid`). Not
    /// normalised; directions beyond the grid are in `rim`.
    pub exit: SlopeGrid,
    /// Energy that left beyond the grid, in polar bins (see `detector`).
    pub rim: Rim,
    /// `exit` and `rim` tallied over the odd-numbered ray blocks only (about half the rays,
    /// seeded independently of the even half).
    pub odd: Exitant,
    /// Wall image (paper Fig. 5–6), `wall_pixels²`, row-major, row 0 at +y, column 0 at −x.
    /// The tile is treated as a point at the wall's origin (it is tiny next to the wall
    /// distance), so a ray with direction ω lands at `D·(ω_x, ω_y)/ω_z`.
    pub wall: Vec<f64>,
    pub wall_pixels: usize,
    /// Energy that left the surface.
    pub reflected: f64,
    /// Fraction of `reflected` carried by rays that bounced at least twice.
    pub multi_bounce_fraction: f64,
    /// Energy absorbed by the conductor (Σ (1 − F) over bounces).
    pub absorbed: f64,
    /// Energy shadowed or masked by the base lobe's micro-geometry (grazing bounces).
    pub masked: f64,
    /// Energy of rays still trapped after `max_bounces` bounces (or lost grazing rays).
    pub truncated: f64,
    /// `bounce_counts[k]`: rays that left after exactly k bounces (k ≤ max_bounces); the
    /// last entry (index max_bounces + 1) counts trapped, lost or fully masked rays.
    pub bounce_counts: Vec<u64>,
    /// Reflected energy by angle from the macro surface's specular direction, bins of
    /// [`SPECULAR_BIN_DEG`] over [0°, 180°).
    pub specular_hist: Vec<f64>,
    /// Reflected energy by angle from the direction towards the light (retro-reflection:
    /// what a camera beside the light sees), same bins.
    pub retro_hist: Vec<f64>,
    pub rays: u64,
}

impl SimResult {
    /// The exit distribution: grid and rim.
    pub fn exitant(&self) -> Exitant {
        Exitant {
            grid: self.exit.clone(),
            rim: self.rim.clone(),
        }
    }
}

/// Why a simulation did not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("cancelled")]
    Cancelled,
    #[error("invalid simulation input: {0}")]
    Invalid(String),
}

impl From<Cancelled> for SimError {
    fn from(_: Cancelled) -> Self {
        SimError::Cancelled
    }
}

/// Everything the per-ray loop needs, precomputed once.
struct Setup {
    dir_in: DVec3,
    sigma_rad: f64,
    conductor: Conductor,
    max_bounces: u32,
    z_start: f64,
    eps: f64,
    period: (f64, f64),
    det: Detectors,
}

struct BlockOut {
    reflected: f64,
    multi: f64,
    absorbed: f64,
    masked: f64,
    truncated: f64,
    counts: Vec<u64>,
    events: Vec<Event>,
    /// Angle-plane points of the rim events, in event order.
    rim_at: Vec<[f64; 2]>,
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn block_rng(seed: u64, block: u64) -> Pcg64 {
    Pcg64::seed_from_u64(splitmix(seed ^ splitmix(block.wrapping_add(0x5EED))))
}

fn run_block<T: Tile>(tile: &T, su: &Setup, seed: u64, b: u64, count: u64) -> BlockOut {
    let mut rng = block_rng(seed, b);
    let nb = su.max_bounces as usize;
    let mut out = BlockOut {
        reflected: 0.0,
        multi: 0.0,
        absorbed: 0.0,
        masked: 0.0,
        truncated: 0.0,
        counts: vec![0; nb + 2],
        events: Vec::with_capacity(count as usize),
        rim_at: Vec::new(),
    };
    let (w, h) = su.period;
    // Jittered k×k strata for the first k² rays of the block, uniform for the rest.
    let k = (count as f64).sqrt().floor() as u64;
    // Stratum (j % k, j / k) of ray j, stepped without dividing.
    let (mut col, mut row) = (0u64, 0u64);
    for j in 0..count {
        let (ux, uy): (f64, f64) = (rng.gen(), rng.gen());
        let (x0, y0) = if j < k * k {
            let at = (
                (col as f64 + ux) / k as f64 * w,
                (row as f64 + uy) / k as f64 * h,
            );
            col += 1;
            if col == k {
                col = 0;
                row += 1;
            }
            at
        } else {
            (ux * w, uy * h)
        };
        let mut ray = Ray {
            o: DVec3::new(x0, y0, su.z_start),
            d: su.dir_in,
        };
        let mut energy = 1.0;
        let mut bounces = 0usize;
        loop {
            match trace_segment(tile, &ray) {
                Segment::Exit => {
                    out.reflected += energy;
                    if bounces >= 2 {
                        out.multi += energy;
                    }
                    out.counts[bounces] += 1;
                    let (e, rim_at) = su.det.detect(ray.d, energy);
                    out.events.push(e);
                    out.rim_at.extend(rim_at);
                    break;
                }
                Segment::Lost => {
                    out.truncated += energy;
                    out.counts[nb + 1] += 1;
                    break;
                }
                Segment::Hit { t, n } => {
                    if bounces == nb {
                        out.truncated += energy;
                        out.counts[nb + 1] += 1;
                        break;
                    }
                    let hit = ray.o + t * ray.d;
                    let wi = -ray.d;
                    let sc = sample_lobe(n, wi, su.sigma_rad, &mut rng);
                    let fr = su.conductor.reflectance(wi.dot(sc.m));
                    out.masked += energy * (1.0 - sc.weight);
                    out.absorbed += energy * sc.weight * (1.0 - fr);
                    energy *= sc.weight * fr;
                    bounces += 1;
                    if sc.weight <= 0.0 {
                        out.counts[nb + 1] += 1;
                        break;
                    }
                    // Step off the surface along its geometric normal, back into the tile.
                    let o = hit + su.eps * n;
                    let o = DVec3::new(wrap(o.x, w), wrap(o.y, h), o.z);
                    ray = Ray { o, d: sc.wo };
                }
            }
        }
    }
    out
}

/// `x.rem_euclid(p)`, without the division when x is already in [0, p) (nearly always).
#[inline]
fn wrap(x: f64, p: f64) -> f64 {
    if (0.0..p).contains(&x) {
        x
    } else {
        x.rem_euclid(p)
    }
}

fn finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

fn invalid<T>(msg: impl Into<String>) -> Result<T, SimError> {
    Err(SimError::Invalid(msg.into()))
}

fn check_facets(f: &FacetField) -> Result<(), SimError> {
    let n = f.w.checked_mul(f.h).unwrap_or(0);
    if n == 0 {
        return invalid("facet field is empty");
    }
    if f.p.len() != n || f.q.len() != n || f.z_mm.len() != n {
        return invalid("facet field arrays do not have w·h entries");
    }
    if !(f.facet_size_mm > 0.0 && f.facet_size_mm.is_finite()) {
        return invalid("facet size must be positive");
    }
    if !(finite(&f.p) && finite(&f.q) && finite(&f.z_mm)) {
        return invalid("facet field holds non-finite values");
    }
    Ok(())
}

fn check_raster(r: &HeightView) -> Result<(), SimError> {
    let n = r.nx.checked_mul(r.ny).unwrap_or(0);
    if n == 0 || r.z_mm.len() != n {
        return invalid("height raster is empty or its array does not have nx·ny entries");
    }
    if !(r.dx_mm > 0.0 && r.dy_mm > 0.0 && r.dx_mm.is_finite() && r.dy_mm.is_finite()) {
        return invalid("raster spacing must be positive");
    }
    if !r.z_mm.iter().all(|z| z.is_finite()) {
        return invalid("height raster holds non-finite values");
    }
    Ok(())
}

fn make_setup(
    material: &Material,
    params: &SimParams,
    grid: &SlopeGrid,
    period: (f64, f64),
    top: f64,
    scale: f64,
) -> Result<Setup, SimError> {
    let l = DVec3::from_array(params.light.direction);
    if !(l.is_finite() && l.length() > 0.0 && l.z / l.length() > 1e-6) {
        return invalid("light direction must point above the surface (z > 0)");
    }
    let l = l.normalize();
    let sigma = material.lobe.width_deg;
    if !(sigma.is_finite() && (0.0..45.0).contains(&sigma)) {
        return invalid("lobe width must be in [0°, 45°)");
    }
    if !(material.ior.iter().all(|x| x.is_finite())
        && material.ior[0] > 0.0
        && material.ior[1] >= 0.0)
    {
        return invalid("complex IOR must have n > 0 and k ≥ 0");
    }
    if params.rays == 0 || params.block == 0 || params.max_bounces == 0 {
        return invalid("rays, block and max_bounces must be at least 1");
    }
    if params.max_bounces > 1000 {
        return invalid("max_bounces must be at most 1000");
    }
    if params.wall_pixels == 0 || params.wall_pixels > 16384 {
        return invalid("wall_pixels must be in 1..=16384");
    }
    let (wd, hw) = (params.light.wall_distance_mm, params.wall_half_width_mm);
    if !(wd > 0.0 && wd.is_finite() && hw > 0.0 && hw.is_finite()) {
        return invalid("wall distance and half width must be positive");
    }
    if grid.n == 0 || grid.n > 1 << 15 || !(grid.extent > 0.0 && grid.extent.is_finite()) {
        return invalid("grid template needs n ≥ 1 and a positive extent");
    }
    Ok(Setup {
        dir_in: -l,
        sigma_rad: sigma.to_radians(),
        conductor: Conductor::new(material.ior),
        max_bounces: params.max_bounces,
        z_start: top + 1e-6 * scale,
        eps: 1e-9 * scale,
        period,
        det: Detectors {
            template: Exitant::zeros(grid.n, grid.extent),
            specular: DVec3::new(-l.x, -l.y, l.z),
            light: l,
            wall_d: wd,
            wall_hw: hw,
            wall_px: params.wall_pixels,
        },
    })
}

/// Shoot `params.rays` rays from the collimated light at the periodic tile and record
/// where their energy goes (paper §3.4). Byte-identical for any rayon thread count.
pub fn simulate(
    surface: SimSurface,
    material: &Material,
    params: &SimParams,
    grid_template: &SlopeGrid,
    progress: &Progress,
) -> Result<SimResult, SimError> {
    match surface {
        SimSurface::Facets(f) => {
            check_facets(f)?;
            let s = f.facet_size_mm;
            let (top, bottom) = (f.top_mm(), f.bottom_mm());
            let period = (f.w as f64 * s, f.h as f64 * s);
            let scale = period.0.max(period.1).max(top - bottom);
            let su = make_setup(material, params, grid_template, period, top, scale)?;
            let tile = FacetTile::new(f, top, 1e-12 * scale);
            run(&tile, &su, params, progress)
        }
        SimSurface::Raster(r) => {
            check_raster(&r)?;
            let top = r.z_mm.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
            let bottom = r.z_mm.iter().fold(f32::INFINITY, |a, &b| a.min(b)) as f64;
            let period = (r.nx as f64 * r.dx_mm, r.ny as f64 * r.dy_mm);
            let scale = period.0.max(period.1).max(top - bottom);
            let su = make_setup(material, params, grid_template, period, top, scale)?;
            let tile = RasterTile { r, top };
            run(&tile, &su, params, progress)
        }
    }
}

/// Sums over the blocks merged so far.
struct Totals {
    tally: Tally,
    counts: Vec<u64>,
    reflected: f64,
    multi: f64,
    absorbed: f64,
    masked: f64,
    truncated: f64,
}

impl Totals {
    /// Merge one wave's block results, in block order (`first` is the wave's first block):
    /// the sums do not depend on the thread count.
    fn merge(&mut self, first: u64, outs: Vec<Option<BlockOut>>) -> Result<(), SimError> {
        for (b, out) in (first..).zip(outs) {
            let out = out.ok_or(SimError::Cancelled)?;
            self.reflected += out.reflected;
            self.multi += out.multi;
            self.absorbed += out.absorbed;
            self.masked += out.masked;
            self.truncated += out.truncated;
            for (c, x) in self.counts.iter_mut().zip(&out.counts) {
                *c += x;
            }
            let mut rim_at = out.rim_at.iter();
            for e in &out.events {
                let x = if e.is_rim() {
                    *rim_at.next().expect("one point per rim event")
                } else {
                    [0.0; 2]
                };
                self.tally.add(e, x, b % 2 == 1);
            }
        }
        Ok(())
    }
}

fn run<T: Tile>(
    tile: &T,
    su: &Setup,
    params: &SimParams,
    progress: &Progress,
) -> Result<SimResult, SimError> {
    let blocks = params.rays.div_ceil(params.block);
    let nb = su.max_bounces as usize;
    let mut totals = Totals {
        tally: Tally::new(&su.det),
        counts: vec![0u64; nb + 2],
        reflected: 0.0,
        multi: 0.0,
        absorbed: 0.0,
        masked: 0.0,
        truncated: 0.0,
    };
    let done = AtomicU64::new(0);
    let trace_wave = |start: u64, end: u64| -> Vec<Option<BlockOut>> {
        (start..end)
            .into_par_iter()
            .map(|b| {
                if progress.cancelled() {
                    return None;
                }
                let first = b * params.block;
                let count = params.block.min(params.rays - first);
                let out = run_block(tile, su, params.seed, b, count);
                let k = done.fetch_add(1, Ordering::Relaxed) + 1;
                (progress.report)(k as f64 / blocks as f64);
                Some(out)
            })
            .collect()
    };
    // The serial merge of one wave runs while the next wave is traced.
    let mut pending: Option<(u64, Vec<Option<BlockOut>>)> = None;
    let mut start = 0u64;
    while start < blocks {
        let end = (start + WAVE as u64).min(blocks);
        let (merged, outs) = rayon::join(
            || match pending.take() {
                Some((first, outs)) => totals.merge(first, outs),
                None => Ok(()),
            },
            || trace_wave(start, end),
        );
        merged?;
        pending = Some((start, outs));
        start = end;
    }
    if let Some((first, outs)) = pending {
        totals.merge(first, outs)?;
    }
    let Totals {
        mut tally,
        counts,
        reflected,
        multi,
        absorbed,
        masked,
        truncated,
    } = totals;
    let r = params.rays as f64;
    tally.scale(r);
    let Tally {
        exit,
        odd,
        wall,
        spec,
        retro,
    } = tally;
    Ok(SimResult {
        exit: exit.grid,
        rim: exit.rim,
        odd,
        wall,
        wall_pixels: su.det.wall_px,
        reflected: reflected / r,
        multi_bounce_fraction: if reflected > 0.0 {
            multi / reflected
        } else {
            0.0
        },
        absorbed: absorbed / r,
        masked: masked / r,
        truncated: truncated / r,
        bounce_counts: counts,
        specular_hist: spec,
        retro_hist: retro,
        rays: params.rays,
    })
}

#[cfg(test)]
#[path = "raytrace_tests.rs"]
mod tests;
