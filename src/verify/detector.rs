//! Where the reflected light goes: the detectors of the virtual gonioreflectometer.
//!
//! Every exiting ray is binned into
//! - the **exit distribution** ([`Exitant`]): the fidelity grid in slope space (cell (p, q)
//!   holds light leaving toward parabolic coordinates (−p, −q), `types::SlopeGrid`), and a
//!   **rim** of polar bins for every direction beyond that grid. The rim keeps the light
//!   that used to vanish from L1 and W1 (wall bounces, stray light at wide angles): each rim
//!   bin remembers its mass and its mass-weighted angle-plane centroid, so transport
//!   distances move it from where it really went;
//! - the **wall** image of the paper's Fig. 5–6;
//! - histograms of the angle from the macro **specular** direction (the central highlight)
//!   and from the **light** itself (what a camera at the light sees: the lit-sphere
//!   picture, DESIGN.md "target").
//!
//! The angle plane: direction d ↦ θ·(d_x, d_y)/|d_xy| in degrees, θ = acos d_z: the
//! azimuthal-equidistant map of the hemisphere. For vertical light it is the reflection
//! angle plane of `fidelity` (cell (p, q) ↦ 2·atan|s|·(−p, −q)/|s|).

use crate::transport::Weighted;
use crate::types::SlopeGrid;
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Bin width of the angle histograms ([`HIST_BINS`] bins over [0°, 180°)).
pub const SPECULAR_BIN_DEG: f64 = 0.1;
pub const HIST_BINS: usize = 1800;
/// Rim bins: azimuth sectors × polar rings of [`RIM_RING_DEG`] over θ ∈ [0°, 90°].
pub const RIM_SECTORS: usize = 72;
pub const RIM_RING_DEG: f64 = 2.0;
pub const RIM_RINGS: usize = 45;

/// Angle-plane point (degrees) of a unit direction.
pub fn direction_angle_point(d: DVec3) -> [f64; 2] {
    let r = d.x.hypot(d.y);
    if r == 0.0 {
        return [0.0, 0.0];
    }
    let th = d.z.clamp(-1.0, 1.0).acos().to_degrees();
    [d.x / r * th, d.y / r * th]
}

/// Light beyond the fidelity grid, in polar bins of the angle plane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rim {
    /// Energy per bin, `ring · RIM_SECTORS + sector`.
    pub mass: Vec<f64>,
    /// Σ energy · angle-plane point per bin (centroid = moment / mass).
    pub moment: Vec<[f64; 2]>,
}

impl Default for Rim {
    fn default() -> Self {
        Rim {
            mass: vec![0.0; RIM_SECTORS * RIM_RINGS],
            moment: vec![[0.0; 2]; RIM_SECTORS * RIM_RINGS],
        }
    }
}

impl Rim {
    /// The rim bin of an angle-plane point.
    pub fn bin_of(x: [f64; 2]) -> usize {
        let th = x[0].hypot(x[1]);
        let ring = ((th / RIM_RING_DEG) as usize).min(RIM_RINGS - 1);
        let phi = x[1].atan2(x[0]).rem_euclid(std::f64::consts::TAU);
        let sector =
            ((phi / std::f64::consts::TAU * RIM_SECTORS as f64) as usize).min(RIM_SECTORS - 1);
        ring * RIM_SECTORS + sector
    }

    pub fn add(&mut self, bin: usize, x: [f64; 2], e: f64) {
        self.mass[bin] += e;
        self.moment[bin][0] += e * x[0];
        self.moment[bin][1] += e * x[1];
    }

    pub fn total(&self) -> f64 {
        self.mass.iter().sum()
    }

    /// Non-empty bins as points at their centroids, merged into `group`×`group` blocks of
    /// (sector, ring) bins first (1 = as stored).
    pub fn points(&self, group: usize) -> Vec<Weighted> {
        let g = group.max(1);
        let (ns, nr) = (RIM_SECTORS.div_ceil(g), RIM_RINGS.div_ceil(g));
        let mut acc = vec![(0.0, [0.0; 2]); ns * nr];
        for (b, (&m, x)) in self.mass.iter().zip(&self.moment).enumerate() {
            if m > 0.0 {
                let (ring, sector) = (b / RIM_SECTORS, b % RIM_SECTORS);
                let a = &mut acc[(ring / g) * ns + sector / g];
                a.0 += m;
                a.1[0] += x[0];
                a.1[1] += x[1];
            }
        }
        acc.into_iter()
            .filter(|a| a.0 > 0.0)
            .map(|(m, x)| ([x[0] / m, x[1] / m], m))
            .collect()
    }
}

/// An exit distribution: the fidelity grid plus the rim beyond it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Exitant {
    pub grid: SlopeGrid,
    pub rim: Rim,
}

/// Where one direction lands in an [`Exitant`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ExitBin {
    Cell(usize),
    Rim(usize, [f64; 2]),
}

impl Exitant {
    pub fn zeros(n: usize, extent: f64) -> Exitant {
        Exitant {
            grid: SlopeGrid::zeros(n, extent),
            rim: Rim::default(),
        }
    }

    /// The bin of a unit direction (z up).
    pub fn bin_of(&self, d: DVec3) -> ExitBin {
        let k = 1.0 / (1.0 + d.z);
        match self.grid.cell_of(-d.x * k, -d.y * k) {
            Some((i, j)) if d.z > -1.0 => ExitBin::Cell(j * self.grid.n + i),
            _ => {
                let x = direction_angle_point(d);
                ExitBin::Rim(Rim::bin_of(x), x)
            }
        }
    }

    pub fn add(&mut self, bin: ExitBin, e: f64) {
        match bin {
            ExitBin::Cell(c) => self.grid.mass[c] += e,
            ExitBin::Rim(b, x) => self.rim.add(b, x, e),
        }
    }

    pub fn add_direction(&mut self, d: DVec3, e: f64) {
        self.add(self.bin_of(d), e);
    }

    /// Energy on the grid plus the rim.
    pub fn total(&self) -> f64 {
        self.grid.total() + self.rim.total()
    }

    /// Same binning (grid size and extent).
    pub fn same_binning(&self, o: &Exitant) -> bool {
        self.grid.n == o.grid.n
            && self.grid.extent == o.grid.extent
            && self.grid.mass.len() == o.grid.mass.len()
            && self.rim.mass.len() == o.rim.mass.len()
    }

    /// Σ |a/Σa − b/Σb| over the grid cells and the rim bins (0 = identical, 2 = disjoint).
    pub fn l1(&self, o: &Exitant) -> f64 {
        let (ta, tb) = (self.total(), o.total());
        if ta <= 0.0 || tb <= 0.0 {
            return 2.0;
        }
        let d = |a: &[f64], b: &[f64]| -> f64 {
            a.iter().zip(b).map(|(x, y)| (x / ta - y / tb).abs()).sum()
        };
        d(&self.grid.mass, &o.grid.mass) + d(&self.rim.mass, &o.rim.mass)
    }

    /// `self − o`, cell by cell (for the even half when `o` is the odd half).
    pub fn minus(&self, o: &Exitant) -> Exitant {
        let mut out = self.clone();
        for (a, b) in out.grid.mass.iter_mut().zip(&o.grid.mass) {
            *a -= b;
        }
        for (a, b) in out.rim.mass.iter_mut().zip(&o.rim.mass) {
            *a -= b;
        }
        for (a, b) in out.rim.moment.iter_mut().zip(&o.rim.moment) {
            a[0] -= b[0];
            a[1] -= b[1];
        }
        out
    }
}

/// Fraction of an angle histogram's energy within `cone_deg`, interpolating linearly inside
/// the partial bin.
pub fn cone_fraction(hist: &[f64], cone_deg: f64) -> f64 {
    let total: f64 = hist.iter().sum();
    if total <= 0.0 {
        return 0.0;
    }
    let x = (cone_deg / SPECULAR_BIN_DEG).max(0.0);
    let full = (x.floor() as usize).min(hist.len());
    let mut e: f64 = hist[..full].iter().sum();
    if full < hist.len() {
        e += hist[full] * (x - full as f64);
    }
    e / total
}

/// The angle-histogram bin of the angle between two unit vectors: bin k holds the angles
/// in [k, k + 1)·[`SPECULAR_BIN_DEG`], found by comparing cos θ with the bins' edge
/// cosines, so without an `acos` (the tracer bins every exiting ray, and `acos` was 7 % of
/// its time). The last bin also holds everything beyond it.
pub fn angle_bin(a: DVec3, b: DVec3) -> usize {
    static BINS: std::sync::LazyLock<AngleBins> = std::sync::LazyLock::new(AngleBins::new);
    BINS.bin(a.dot(b))
}

/// Cells of [`AngleBins`]' first guess, over the chord length s = √(2(1 − cos θ)) ∈ [0, 2].
const CHORD_CELLS: usize = 8192;

/// Edge cosines of the angle bins, and a first guess of the bin per chord-length cell.
struct AngleBins {
    /// cos(k·SPECULAR_BIN_DEG), k = 0..=HIST_BINS: decreasing.
    cos_edge: Vec<f64>,
    /// The bin at the start of each chord cell (a guess: `bin` corrects it either way).
    guess: Vec<u16>,
}

impl AngleBins {
    fn new() -> AngleBins {
        let cos_edge = (0..=HIST_BINS)
            .map(|k| (k as f64 * SPECULAR_BIN_DEG).to_radians().cos())
            .collect();
        let guess = (0..=CHORD_CELLS)
            .map(|j| {
                let chord = 2.0 * j as f64 / CHORD_CELLS as f64;
                let deg = (2.0 * (0.5 * chord).min(1.0).asin()).to_degrees();
                ((deg / SPECULAR_BIN_DEG) as usize).min(HIST_BINS - 1) as u16
            })
            .collect();
        AngleBins { cos_edge, guess }
    }

    /// The bin k with cos_edge[k + 1] < c ≤ cos_edge[k] (c clamped to [−1, 1]).
    #[inline]
    fn bin(&self, c: f64) -> usize {
        let c = c.clamp(-1.0, 1.0);
        let chord = (2.0 * (1.0 - c)).sqrt();
        let cell = ((chord * (0.5 * CHORD_CELLS as f64)) as usize).min(CHORD_CELLS);
        let mut k = self.guess[cell] as usize;
        while k > 0 && c > self.cos_edge[k] {
            k -= 1;
        }
        while k + 1 < HIST_BINS && c <= self.cos_edge[k + 1] {
            k += 1;
        }
        k
    }
}

/// The fixed detectors of one simulation.
pub(crate) struct Detectors {
    /// Binning template of the exit distribution.
    pub template: Exitant,
    /// Macro specular direction (−l_x, −l_y, l_z).
    pub specular: DVec3,
    /// Direction towards the light.
    pub light: DVec3,
    pub wall_d: f64,
    pub wall_hw: f64,
    pub wall_px: usize,
}

/// One exiting ray's detector hits, packed small: the tracer keeps one per exiting ray
/// until its wave is merged. `exit` is the grid cell, or [`Event::RIM`] | the rim bin, whose
/// angle-plane point is kept beside the events (rim exits are rare). `wall` = u32::MAX:
/// missed the wall.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Event {
    pub exit: u32,
    pub wall: u32,
    pub spec: u16,
    pub retro: u16,
    pub energy: f64,
}

impl Event {
    /// Flag bit of `exit` for a rim bin (grid cells are < 2³⁰: `SlopeGrid::n` ≤ 2¹⁵).
    pub const RIM: u32 = 1 << 31;

    pub fn is_rim(&self) -> bool {
        self.exit & Event::RIM != 0
    }
}

impl Detectors {
    /// The event of a ray leaving along `d`, and for a rim exit its angle-plane point.
    pub fn detect(&self, d: DVec3, energy: f64) -> (Event, Option<[f64; 2]>) {
        let mut wall = u32::MAX;
        if d.z > 0.0 {
            let k = self.wall_d / d.z;
            let (x, y) = (k * d.x, k * d.y);
            let px = self.wall_px as f64;
            let col = (x + self.wall_hw) / (2.0 * self.wall_hw) * px;
            let row = (self.wall_hw - y) / (2.0 * self.wall_hw) * px;
            if col >= 0.0 && row >= 0.0 && col < px && row < px {
                wall = (row as usize * self.wall_px + col as usize) as u32;
            }
        }
        let spec = angle_bin(d, self.specular) as u16;
        // Under vertical light the two directions coincide: one acos, not two.
        let retro = if self.light == self.specular {
            spec
        } else {
            angle_bin(d, self.light) as u16
        };
        let (exit, rim_at) = match self.template.bin_of(d) {
            ExitBin::Cell(c) => (c as u32, None),
            ExitBin::Rim(b, x) => (Event::RIM | b as u32, Some(x)),
        };
        let e = Event {
            exit,
            wall,
            spec,
            retro,
            energy,
        };
        (e, rim_at)
    }
}

/// Accumulated detector readings (merged in block order).
pub(crate) struct Tally {
    pub exit: Exitant,
    /// The same from odd-numbered ray blocks only: an independent half of the rays.
    pub odd: Exitant,
    pub wall: Vec<f64>,
    pub spec: Vec<f64>,
    pub retro: Vec<f64>,
}

impl Tally {
    pub fn new(det: &Detectors) -> Tally {
        Tally {
            exit: det.template.clone(),
            odd: det.template.clone(),
            wall: vec![0.0; det.wall_px * det.wall_px],
            spec: vec![0.0; HIST_BINS],
            retro: vec![0.0; HIST_BINS],
        }
    }

    /// Add one event; `rim_at` is its angle-plane point when it is a rim exit.
    pub fn add(&mut self, e: &Event, rim_at: [f64; 2], odd: bool) {
        let bin = if e.is_rim() {
            ExitBin::Rim((e.exit & !Event::RIM) as usize, rim_at)
        } else {
            ExitBin::Cell(e.exit as usize)
        };
        self.exit.add(bin, e.energy);
        if odd {
            self.odd.add(bin, e.energy);
        }
        if e.wall != u32::MAX {
            self.wall[e.wall as usize] += e.energy;
        }
        self.spec[e.spec as usize] += e.energy;
        self.retro[e.retro as usize] += e.energy;
    }

    /// Divide every reading by `r` (energies per ray).
    pub fn scale(&mut self, r: f64) {
        for ex in [&mut self.exit, &mut self.odd] {
            ex.grid.mass.iter_mut().for_each(|m| *m /= r);
            ex.rim.mass.iter_mut().for_each(|m| *m /= r);
            ex.rim.moment.iter_mut().for_each(|m| {
                m[0] /= r;
                m[1] /= r;
            });
        }
        for m in self
            .wall
            .iter_mut()
            .chain(self.spec.iter_mut())
            .chain(self.retro.iter_mut())
        {
            *m /= r;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_on_the_grid_land_in_their_mirror_cell_and_beyond_it_on_the_rim() {
        let ex = Exitant::zeros(16, 0.4);
        // A mirror facet of slopes (p, q) sends vertical light to 2(n·z)n − z.
        for &(p, q) in &[(0.11, -0.19), (-0.35, 0.05), (0.01, 0.01)] {
            let n = DVec3::new(-p, -q, 1.0).normalize();
            let d = 2.0 * n.z * n - DVec3::Z;
            let (i, j) = ex.grid.cell_of(p, q).unwrap();
            assert_eq!(ex.bin_of(d), ExitBin::Cell(j * 16 + i));
        }
        // Beyond the grid: 61° from vertical, azimuth 272°.
        let (th, ph) = (61f64.to_radians(), 272f64.to_radians());
        let d = DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
        let ExitBin::Rim(b, x) = ex.bin_of(d) else {
            panic!("must be on the rim");
        };
        assert!((x[0] - 61.0 * ph.cos()).abs() < 1e-9 && (x[1] - 61.0 * ph.sin()).abs() < 1e-9);
        assert_eq!(b / RIM_SECTORS, 30); // 2° rings
        assert_eq!(b % RIM_SECTORS, 54); // 5° sectors
    }

    #[test]
    fn rim_points_are_mass_weighted_centroids() {
        let mut r = Rim::default();
        let (a, b) = ([40.0, 1.0], [41.0, 1.5]);
        let bin = Rim::bin_of(a);
        assert_eq!(bin, Rim::bin_of(b));
        r.add(bin, a, 1.0);
        r.add(bin, b, 3.0);
        let pts = r.points(1);
        assert_eq!(pts.len(), 1);
        assert!((pts[0].0[0] - 40.75).abs() < 1e-12 && (pts[0].0[1] - 1.375).abs() < 1e-12);
        assert_eq!(pts[0].1, 4.0);
        assert_eq!(r.points(4).len(), 1);
    }

    #[test]
    fn l1_counts_the_rim() {
        let mut a = Exitant::zeros(8, 0.4);
        let mut b = a.clone();
        a.grid.mass[10] = 1.0;
        b.grid.mass[10] = 1.0;
        assert_eq!(a.l1(&b), 0.0);
        // A quarter of a's light went beyond the grid: it no longer matches b there.
        a.add_direction(DVec3::new(0.0, 0.8, 0.6), 1.0 / 3.0);
        assert!((a.l1(&b) - 0.5).abs() < 1e-12, "{}", a.l1(&b));
        assert!((a.minus(&a).total()).abs() < 1e-15);
    }

    #[test]
    fn angle_bins_match_acos() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        let b = DVec3::new(0.3, -0.2, 0.9).normalize();
        let mut checked = 0;
        for i in 0..200_000 {
            // Directions all over the sphere, and a third within 2° of `b` (small angles,
            // where the bins are narrowest in cos θ).
            let a = if i % 3 == 0 {
                (b + 0.035 * DVec3::new(rng.gen(), rng.gen(), rng.gen())).normalize()
            } else {
                DVec3::new(rng.gen(), rng.gen(), rng.gen()) * 2.0 - 1.0
            };
            let Some(a) = a.try_normalize() else { continue };
            let deg = a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
            let by_acos = ((deg / SPECULAR_BIN_DEG) as usize).min(HIST_BINS - 1);
            let edge = (deg / SPECULAR_BIN_DEG).round() * SPECULAR_BIN_DEG;
            if (deg - edge).abs() > 1e-9 {
                assert_eq!(angle_bin(a, b), by_acos, "{deg}°");
                checked += 1;
            }
        }
        assert!(checked > 190_000);
        assert_eq!(angle_bin(b, b), 0);
        assert_eq!(angle_bin(-b, b), HIST_BINS - 1);
        let at = |deg: f64| {
            let r = deg.to_radians();
            angle_bin(DVec3::new(r.sin(), 0.0, r.cos()), DVec3::Z)
        };
        assert_eq!(
            (at(0.05), at(0.15), at(89.95), at(179.99)),
            (0, 1, 899, 1799)
        );
    }

    #[test]
    fn cone_fraction_matches_brute_force() {
        let hist: Vec<f64> = (0..HIST_BINS).map(|k| ((k * 31) % 17) as f64).collect();
        let total: f64 = hist.iter().sum();
        for &cone in &[0.0f64, 0.1, 2.0, 2.05, 37.3, 500.0] {
            let mut brute = 0.0;
            for (k, h) in hist.iter().enumerate() {
                let (lo, hi) = (
                    k as f64 * SPECULAR_BIN_DEG,
                    (k + 1) as f64 * SPECULAR_BIN_DEG,
                );
                let covered = ((cone.min(hi) - lo) / SPECULAR_BIN_DEG).clamp(0.0, 1.0);
                brute += h * covered;
            }
            let got = cone_fraction(&hist, cone);
            assert!(
                (got - brute / total).abs() < 1e-12,
                "{cone}: {got} vs {}",
                brute / total
            );
        }
    }
}
