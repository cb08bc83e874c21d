//! Fidelity of a simulated reflection against a reference (DESIGN.md "simulate": normalised
//! L1 and a transport distance between simulated and target distributions).
//!
//! Every figure here is a function of the simulation and of **the reference grid it is
//! given**, whatever that reference is (the pipeline's `reference` stage decides). The
//! reference is a slope-space distribution of the surface as it should reflect *vertical*
//! light; [`reference_view`] turns it into what the detectors should see under the
//! simulation's actual light (the identity for vertical light).
//!
//! Distances in degrees are measured in the *angle plane* of exit directions (see
//! `detector`): for vertical light, slope-space cell (p, q) holds light reflected by a mirror
//! facet (p, q), whose direction has polar angle θ_r = 2·atan|(p, q)| and the azimuth of
//! (−p, −q); it maps to θ_r·(cos φ, sin φ). Light that left beyond the fidelity grid is in
//! the rim bins and counts in L1 and W1 where it really went.

use super::detector::{angle_bin, cone_fraction, Exitant, HIST_BINS};
use super::exact_w1::exact_w1;
use super::raytrace::SimResult;
use crate::transport::{sliced_w1, Weighted};
use crate::types::SlopeGrid;
use glam::DVec3;

/// Projection directions of the sliced W1 (a lower bound of the exact W1).
pub const W1_DIRECTIONS: usize = 128;
/// Coarse grid size for the exact W1 ([`Fidelity::w1_exact_deg`]).
pub const COARSE_N: usize = 16;
/// Rim bins merged per side for the exact W1 (2 × 2 rim bins: 10° sectors, 4° rings).
const COARSE_RIM: usize = 2;
/// Sub-samples per cell side when the reference is mapped to exit directions.
const VIEW_SUB: usize = 4;

/// How close a simulated reflection is to the reference.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Fidelity {
    /// Sliced Wasserstein-1 distance in degrees of reflection angle between the simulated
    /// exit distribution (grid and rim) and the reference, each normalised to mass 1. A
    /// lower bound: for a pure shift it reads 2/π ≈ 0.64 of the shift.
    pub w1_deg: f64,
    /// Exact W1 (degrees) between the two distributions coarsened to at most
    /// [`COARSE_N`]² grid blocks plus merged rim bins (each a point mass at its
    /// mass-weighted angle-plane centroid), by min-cost flow. Reads a pure shift as the
    /// shift; its resolution is the coarse block (not a bound on the fine W1).
    pub w1_exact_deg: f64,
    /// Σ |a/Σa − b/Σb| over the grid cells and the rim bins (0 = identical, 2 = disjoint);
    /// light that left the grid counts against the reference.
    pub l1: f64,
    /// The L1 two runs of the same surface with different seeds show: the L1 between the
    /// odd and even ray blocks (two independently seeded halves), ÷ √2 for the full ray
    /// count (Monte-Carlo noise ∝ N^−½). A perfect simulation's L1 to the reference is
    /// about this ÷ √2. `None` with fewer than two ray blocks.
    pub l1_noise_floor: Option<f64>,
    /// Fraction of the reflected energy that left beyond the fidelity grid (in the rim).
    pub outside_fraction: f64,
    /// Fraction of reflected energy that lands in the reference's support (cells above
    /// 1e-3·max, dilated by one cell).
    pub support_energy: f64,
    /// Fraction of reflected energy within the central cone around the macro specular
    /// direction (the paper's spurious central highlight shows up here).
    pub central_energy: f64,
    /// The reference's fraction in the same cone.
    pub reference_central_energy: f64,
    /// `central_energy − reference_central_energy`: the highlight the design did not ask
    /// for (negative when the cone is darker than asked).
    pub central_excess: f64,
    /// Fraction of the reference the light cannot show (tilted light only: facets facing
    /// away from it, reflections below the horizon).
    pub reference_dropped: f64,
    /// Fraction of reflected energy that bounced at least twice.
    pub multi_bounce_fraction: f64,
}

/// Why a fidelity could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FidelityError {
    #[error("binning mismatch: simulated grid {sim_n}×{sim_n} (extent {sim_extent}) vs reference {ref_n}×{ref_n} (extent {ref_extent})")]
    BinningMismatch {
        sim_n: usize,
        sim_extent: f64,
        ref_n: usize,
        ref_extent: f64,
    },
    #[error("{0} distribution has no positive mass")]
    Empty(&'static str),
    #[error("invalid input: {0}")]
    Invalid(&'static str),
}

/// Reflection-angle-plane point (degrees) of slope-space coordinates (p, q).
pub fn angle_plane_point(p: f64, q: f64) -> [f64; 2] {
    let r = p.hypot(q);
    if r == 0.0 {
        return [0.0, 0.0];
    }
    let th = 2.0 * r.atan().to_degrees();
    [-p / r * th, -q / r * th]
}

/// The grid's non-empty cells as weighted points in the reflection-angle plane.
pub fn angle_plane_points(g: &SlopeGrid) -> Vec<Weighted> {
    let mut pts = Vec::new();
    for j in 0..g.n {
        for i in 0..g.n {
            let m = g.mass[j * g.n + i];
            if m > 0.0 {
                let (p, q) = g.center(i, j);
                pts.push((angle_plane_point(p, q), m));
            }
        }
    }
    pts
}

/// Reference support: cells above 1e-3 of the maximum, dilated by one cell (8-neighbour).
pub fn support_mask(g: &SlopeGrid) -> Vec<bool> {
    let n = g.n;
    let max = g.mass.iter().cloned().fold(0.0, f64::max);
    let core: Vec<bool> = g
        .mass
        .iter()
        .map(|&m| max > 0.0 && m > 1e-3 * max)
        .collect();
    let mut out = vec![false; n * n];
    for j in 0..n {
        for i in 0..n {
            if !core[j * n + i] {
                continue;
            }
            for jj in j.saturating_sub(1)..(j + 2).min(n) {
                for ii in i.saturating_sub(1)..(i + 2).min(n) {
                    out[jj * n + ii] = true;
                }
            }
        }
    }
    out
}

/// The grid summed into at most `coarse`² blocks of cells; each non-empty block becomes a
/// point mass at the mass-weighted centroid of its cells' angle-plane points.
pub fn coarse_points(g: &SlopeGrid, coarse: usize) -> Vec<Weighted> {
    let c = coarse.clamp(1, g.n.max(1));
    let k = g.n.div_ceil(c); // fine cells per coarse block side
    let cn = g.n.div_ceil(k);
    let mut acc = vec![(0.0, 0.0, 0.0); cn * cn];
    for j in 0..g.n {
        for i in 0..g.n {
            let m = g.mass[j * g.n + i];
            if m > 0.0 {
                let (p, q) = g.center(i, j);
                let x = angle_plane_point(p, q);
                let e = &mut acc[(j / k) * cn + i / k];
                e.0 += m * x[0];
                e.1 += m * x[1];
                e.2 += m;
            }
        }
    }
    acc.into_iter()
        .filter(|e| e.2 > 0.0)
        .map(|(x, y, m)| ([x / m, y / m], m))
        .collect()
}

/// An exit distribution as weighted angle-plane points: every non-empty cell at its
/// centre and every rim bin at its centroid.
pub fn exitant_points(e: &Exitant) -> Vec<Weighted> {
    let mut pts = angle_plane_points(&e.grid);
    pts.extend(e.rim.points(1));
    pts
}

/// Exact W1 (degrees) between two exit distributions on the coarse grid (see
/// [`Fidelity::w1_exact_deg`]).
pub fn exact_w1_deg(a: &Exitant, b: &Exitant) -> f64 {
    let pts = |e: &Exitant| {
        let mut v = coarse_points(&e.grid, COARSE_N);
        v.extend(e.rim.points(COARSE_RIM));
        v
    };
    exact_w1(&pts(a), &pts(b))
}

/// What the detectors should see of a reference.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceView {
    /// The reference binned like the simulation's exit distribution.
    pub exit: Exitant,
    /// Its energy by angle from the macro specular direction (the simulation's bins).
    pub specular_hist: Vec<f64>,
    /// Fraction of the reference the light cannot show (see [`Fidelity::reference_dropped`]).
    pub dropped: f64,
}

/// The reference — a slope-space distribution of how the surface should reflect vertical
/// light — as seen under light from `light` (towards the light, z up).
///
/// Each cell is sub-sampled ([`VIEW_SUB`]² points, mass spread evenly); a mirror facet of
/// slopes s (normal n) sends the light to r = 2(n·l)n − l and intercepts a share
/// (n·l)/(n_z·l_z) of it (its projected area; the shares of a zero-mean distribution
/// average to 1). Facets facing away from the light and reflections below the horizon are
/// dropped: that is shadowing the reference cannot predict. For vertical light every
/// sub-sample lands in its own cell: the view is the reference itself.
pub fn reference_view(
    reference: &SlopeGrid,
    light: [f64; 3],
) -> Result<ReferenceView, FidelityError> {
    let l = DVec3::from_array(light);
    if !(l.is_finite() && l.length() > 0.0 && l.z > 0.0) {
        return Err(FidelityError::Invalid(
            "light must be a finite direction above the surface",
        ));
    }
    let l = l.normalize();
    let vertical = (l - DVec3::Z).length() < 1e-12;
    let spec_dir = DVec3::new(-l.x, -l.y, l.z);
    let g = reference;
    let mut exit = Exitant::zeros(g.n, g.extent);
    let mut hist = vec![0.0; HIST_BINS];
    let (mut kept, mut total) = (0.0, 0.0);
    let c = g.cell();
    let h = c / VIEW_SUB as f64;
    for j in 0..g.n {
        for i in 0..g.n {
            let m = g.mass[j * g.n + i];
            if m <= 0.0 {
                continue;
            }
            total += m;
            let (pc, qc) = g.center(i, j);
            let w = m / (VIEW_SUB * VIEW_SUB) as f64;
            for b in 0..VIEW_SUB {
                for a in 0..VIEW_SUB {
                    let p = pc - 0.5 * c + (a as f64 + 0.5) * h;
                    let q = qc - 0.5 * c + (b as f64 + 0.5) * h;
                    let n = DVec3::new(-p, -q, 1.0).normalize();
                    let nl = n.dot(l);
                    let r = 2.0 * nl * n - l;
                    if nl <= 0.0 || r.z <= 0.0 {
                        continue;
                    }
                    let e = w * nl / (n.z * l.z);
                    // Vertical light: the sub-sample's own cell, free of rounding at edges.
                    if vertical {
                        exit.grid.mass[j * g.n + i] += e;
                    } else {
                        exit.add_direction(r, e);
                    }
                    hist[angle_bin(r, spec_dir)] += e;
                    kept += e;
                }
            }
        }
    }
    Ok(ReferenceView {
        exit,
        specular_hist: hist,
        dropped: if total > 0.0 {
            (1.0 - kept / total).max(0.0)
        } else {
            0.0
        },
    })
}

/// Compare a simulation with the reference grid (same `n` and `extent` as `sim.exit`),
/// the simulation lit from `light` (direction towards the light).
pub fn fidelity(
    sim: &SimResult,
    reference: &SlopeGrid,
    light: [f64; 3],
    central_cone_deg: f64,
) -> Result<Fidelity, FidelityError> {
    let a = &sim.exit;
    if a.n != reference.n
        || a.extent != reference.extent
        || reference.mass.len() != reference.n * reference.n
        || a.mass.len() != a.n * a.n
    {
        return Err(FidelityError::BinningMismatch {
            sim_n: a.n,
            sim_extent: a.extent,
            ref_n: reference.n,
            ref_extent: reference.extent,
        });
    }
    if !(central_cone_deg.is_finite() && central_cone_deg >= 0.0) {
        return Err(FidelityError::Invalid(
            "central cone must be a finite angle ≥ 0",
        ));
    }
    if reference.mass.iter().any(|m| !m.is_finite() || *m < 0.0) {
        return Err(FidelityError::Invalid(
            "reference masses must be finite and ≥ 0",
        ));
    }
    let sim_exit = sim.exitant();
    let ta = sim_exit.total();
    if ta.is_nan() || ta <= 0.0 {
        return Err(FidelityError::Empty("simulated"));
    }
    let view = reference_view(reference, light)?;
    let tb = view.exit.total();
    if tb.is_nan() || tb <= 0.0 {
        return Err(FidelityError::Empty("reference"));
    }
    let l1 = sim_exit.l1(&view.exit);
    let w1_deg = sliced_w1(
        &exitant_points(&sim_exit),
        &exitant_points(&view.exit),
        W1_DIRECTIONS,
    );
    let w1_exact_deg = exact_w1_deg(&sim_exit, &view.exit);
    let even = sim_exit.minus(&sim.odd);
    let l1_noise_floor = (sim.odd.total() > 0.0 && even.total() > 0.0)
        .then(|| even.l1(&sim.odd) / std::f64::consts::SQRT_2);
    let mask = support_mask(&view.exit.grid);
    let inside: f64 = a
        .mass
        .iter()
        .zip(&mask)
        .filter(|(_, &k)| k)
        .map(|(m, _)| m)
        .sum();
    let frac = |x: f64| if ta > 0.0 { x / ta } else { 0.0 };
    let central_energy = cone_fraction(&sim.specular_hist, central_cone_deg);
    let reference_central_energy = cone_fraction(&view.specular_hist, central_cone_deg);
    Ok(Fidelity {
        w1_deg,
        w1_exact_deg,
        l1,
        l1_noise_floor,
        outside_fraction: frac(sim.rim.total()),
        support_energy: frac(inside),
        central_energy,
        reference_central_energy,
        central_excess: central_energy - reference_central_energy,
        reference_dropped: view.dropped,
        multi_bounce_fraction: sim.multi_bounce_fraction,
    })
}

#[cfg(test)]
#[path = "fidelity_tests.rs"]
mod tests;
