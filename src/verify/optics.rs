//! What happens at one bounce: the conductor's Fresnel term and the base BRDF's lobe
//! (paper §3.1), sampled so that the estimator stays unbiased at grazing angles.
//!
//! **The lobe.** `Lobe::width_deg` = σ is the per-axis standard deviation of the half
//! vector's tilt away from the surface normal (see `types::Lobe`). glint models it as a
//! Beckmann microfacet distribution whose micro-slopes are N(0, σ²) per axis, i.e.
//! Beckmann α = √2·σ (σ in radians). For the narrow lobes of milled metal (σ ≲ 1°) slope and
//! angle agree to O(σ³), so this is also the angle Gaussian the deconvolution kernel uses.
//!
//! **Sampling by weight.** A micro-normal m is drawn from D(m)·(m·n) (its slopes from the
//! Gaussian, once); the ray carries on in the mirror direction ω_o of ω_i about m with the
//! weight
//!
//! ```text
//!   w = G₁(ω_i)·G₁(ω_o)·(ω_i·m)⁺ / ((ω_i·n)·(m·n))
//! ```
//!
//! (Walter et al. 2007, eq. 38–41, with the separable Smith G of Beckmann). Near grazing
//! incidence or exit `w` falls below 1: that energy is shadowed or masked by the
//! micro-geometry, and the simulator books it as `masked`. The old scheme redrew m until the
//! reflection was valid, which renormalised the lobe to the valid part and pushed grazing
//! energy into the wrong directions. At normal incidence on a flat facet w = G₁(ω_o) ≈ 1.

use glam::DVec3;
use num_complex::Complex64;
use rand::Rng;
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;

/// Unpolarised Fresnel reflectance of a conductor with complex IOR η = n + ik, from air,
/// at incidence cosine `cos_i` (exact: r_s = (c − t)/(c + t), r_p = (η²c − t)/(η²c + t),
/// t = √(η² − sin²θ), F = (|r_s|² + |r_p|²)/2). Aluminium ≈ (1.2, 7.0) in the visible.
pub fn conductor_fresnel(cos_i: f64, ior: [f64; 2]) -> f64 {
    let c = cos_i.clamp(0.0, 1.0);
    let eta2 = Complex64::new(ior[0], ior[1]).powi(2);
    let t = (eta2 - (1.0 - c * c)).sqrt();
    let rs = ((c - t) / (c + t)).norm_sqr();
    let e2c = eta2 * c;
    let rp = ((e2c - t) / (e2c + t)).norm_sqr();
    if !(rs.is_finite() && rp.is_finite()) {
        return 1.0; // grazing incidence on a perfect conductor
    }
    0.5 * (rs + rp)
}

/// [`conductor_fresnel`] for one material, tabulated: the tracer evaluates it at every
/// bounce, and the exact form (three dependent square roots and two complex divisions) was
/// a tenth of its time. Linear interpolation between [`FRESNEL_TABLE`] + 1 exact values is
/// checked against the exact F at every interval's midpoint when the table is built, and
/// used only if it is within [`FRESNEL_TABLE_TOL`] everywhere (aluminium: 4e-9), far below
/// the tracer's Monte-Carlo noise. A material whose F has a kink (n < 1 with small k, at its
/// critical angle) keeps the exact form, as does grazing incidence.
#[derive(Clone, Debug)]
pub(crate) struct Conductor {
    eta2: Complex64,
    /// F at cos θᵢ = k / FRESNEL_TABLE, k = 0..=FRESNEL_TABLE; empty: exact F only.
    table: Vec<f64>,
}

/// Intervals of the Fresnel table over cos θᵢ ∈ [0, 1].
const FRESNEL_TABLE: usize = 16384;

/// Largest interpolation error the table may have at an interval's midpoint.
const FRESNEL_TABLE_TOL: f64 = 1e-8;

/// Incidence cosines below this are computed exactly: near grazing incidence F rises to 1
/// steeply (a 4096-interval table of aluminium erred by 1e-7 at cos θᵢ = 0.003).
const FRESNEL_EXACT_BELOW: f64 = 0.125;

impl Conductor {
    pub fn new(ior: [f64; 2]) -> Conductor {
        let mut conductor = Conductor {
            eta2: Complex64::new(ior[0], ior[1]).powi(2),
            table: Vec::new(),
        };
        // Points below FRESNEL_EXACT_BELOW are never read.
        let at = |k: f64| conductor.exact(k / FRESNEL_TABLE as f64);
        let first = (FRESNEL_EXACT_BELOW * FRESNEL_TABLE as f64) as usize;
        let table: Vec<f64> = (0..=FRESNEL_TABLE)
            .map(|k| if k < first { f64::NAN } else { at(k as f64) })
            .collect();
        let smooth = (first..FRESNEL_TABLE).all(|k| {
            (0.5 * (table[k] + table[k + 1]) - at(k as f64 + 0.5)).abs() <= FRESNEL_TABLE_TOL
        });
        if smooth {
            conductor.table = table;
        }
        conductor
    }

    /// F(c), c ∈ [0, 1]: the same formula as [`conductor_fresnel`], with η² computed once
    /// and the complex square root in closed form (√z = (√((|z| + a)/2),
    /// sign(b)·√((|z| − a)/2)) for z = a + ib), |r|² as |numerator|² / |denominator|².
    fn exact(&self, c: f64) -> f64 {
        let z = self.eta2 - (1.0 - c * c);
        // |z| is near |η|² (≈ 50 for aluminium): no overflow to guard against, so no hypot.
        let r = (z.re * z.re + z.im * z.im).sqrt();
        let t = Complex64::new(
            (0.5 * (r + z.re)).max(0.0).sqrt(),
            (0.5 * (r - z.re)).max(0.0).sqrt().copysign(z.im),
        );
        let rs = ((c - t).norm_sqr()) / (c + t).norm_sqr();
        let e2c = self.eta2 * c;
        let rp = (e2c - t).norm_sqr() / (e2c + t).norm_sqr();
        if !(rs.is_finite() && rp.is_finite()) {
            return 1.0; // grazing incidence on a perfect conductor
        }
        0.5 * (rs + rp)
    }

    /// F(cos_i), unpolarised, cos_i clamped to [0, 1].
    #[inline]
    pub fn reflectance(&self, cos_i: f64) -> f64 {
        let c = cos_i.clamp(0.0, 1.0);
        if c < FRESNEL_EXACT_BELOW || self.table.is_empty() {
            return self.exact(c);
        }
        let x = c * FRESNEL_TABLE as f64;
        let k = (x as usize).min(FRESNEL_TABLE - 1);
        let (a, b) = (self.table[k], self.table[k + 1]);
        a + (b - a) * (x - k as f64)
    }
}

/// Orthonormal tangent frame of a unit vector (Duff et al. 2017, branchless ONB).
pub(crate) fn frame(n: DVec3) -> (DVec3, DVec3) {
    let s = 1f64.copysign(n.z);
    let a = -1.0 / (s + n.z);
    let b = n.x * n.y * a;
    (
        DVec3::new(1.0 + s * n.x * n.x * a, s * b, -s * n.x),
        DVec3::new(b, s + n.y * n.y * a, -n.y),
    )
}

/// Smith shadowing-masking G₁ of a Beckmann distribution of roughness α for direction ω
/// seen from a surface of normal n through micro-normal m: 0 when ω is behind n or m,
/// else the rational fit of Walter et al. 2007 (eq. 27; the one Mitsuba 3 uses),
/// a = 1/(α·tan θ), G₁ = (3.535a + 2.181a²)/(1 + 2.276a + 2.577a²) for a < 1.6, else 1.
#[cfg(test)]
pub(crate) fn smith_g1(alpha: f64, w: DVec3, n: DVec3, m: DVec3) -> f64 {
    let c = w.dot(n);
    if c <= 0.0 || w.dot(m) <= 0.0 {
        return 0.0;
    }
    let s = (1.0 - c * c).max(0.0).sqrt();
    if s == 0.0 || alpha == 0.0 {
        return 1.0;
    }
    let a = c / (alpha * s);
    if a >= 1.6 {
        1.0
    } else {
        (3.535 * a + 2.181 * a * a) / (1.0 + 2.276 * a + 2.577 * a * a)
    }
}

/// One sampled reflection off the base lobe.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Scatter {
    /// The micro-normal the ray reflected about (for the Fresnel term).
    pub m: DVec3,
    /// Outgoing direction (unit).
    pub wo: DVec3,
    /// Shadowing-masking weight (without Fresnel); 0 ends the ray.
    pub weight: f64,
}

/// Two independent standard normals. Ziggurat (rand_distr's `StandardNormal`): one
/// uniform draw per normal, no log or trigonometry in the common case (the tracer draws a
/// pair at every bounce).
fn gauss2(rng: &mut Pcg64) -> (f64, f64) {
    (rng.sample(StandardNormal), rng.sample(StandardNormal))
}

/// Sample the base lobe (slope σ per axis, radians) around the geometric normal `n` for
/// light arriving from `wi` (unit, pointing away from the surface). One draw, no redraws.
pub(crate) fn sample_lobe(n: DVec3, wi: DVec3, sigma: f64, rng: &mut Pcg64) -> Scatter {
    let reflect = |m: DVec3| (2.0 * wi.dot(m) * m - wi).normalize();
    if sigma <= 0.0 {
        return Scatter {
            m: n,
            wo: reflect(n),
            weight: 1.0,
        };
    }
    let (t1, t2) = frame(n);
    let (a, b) = gauss2(rng);
    // Micro-slopes (a, b)·σ: the micro-normal is (−a, −b, 1)/‖·‖ in the frame (t1, t2, n),
    // so m·n = 1/‖·‖.
    let v = n - sigma * (a * t1 + b * t2);
    let mn = 1.0 / v.length();
    let m = v * mn;
    let cm = wi.dot(m);
    let cn = wi.dot(n);
    if cm <= 0.0 || cn <= 0.0 {
        return Scatter {
            m,
            wo: reflect(n),
            weight: 0.0,
        };
    }
    // Mirror of the unit wi about the unit m: unit up to rounding.
    let wo = 2.0 * cm * m - wi;
    let alpha = std::f64::consts::SQRT_2 * sigma;
    let (gi_num, gi_den) = smith_g1_ratio(alpha, cn);
    let (go_num, go_den) = smith_g1_ratio(alpha, wo.dot(n));
    // w = G₁(ω_i)·G₁(ω_o)·(ω_i·m)/((ω_i·n)·(m·n)), with one division.
    let weight = if go_num <= 0.0 || wo.dot(m) <= 0.0 {
        0.0
    } else {
        gi_num * go_num * cm / (gi_den * go_den * cn * mn)
    };
    Scatter { m, wo, weight }
}

/// [`smith_g1`] for cos θ = `c` (ω·n; ω·m > 0 checked by the caller) as numerator and
/// denominator, so the lobe weight divides once: with a = u/v, u = c, v = α·sin θ,
/// G₁ = (3.535uv + 2.181u²)/(v² + 2.276uv + 2.577u²) for u < 1.6v, else 1.
#[inline]
fn smith_g1_ratio(alpha: f64, c: f64) -> (f64, f64) {
    if c <= 0.0 {
        return (0.0, 1.0);
    }
    let s2 = (1.0 - c * c).max(0.0);
    let u = c;
    // u ≥ 1.6v, compared squared: nearly every bounce of a narrow lobe is here, and it
    // needs no square root.
    if u * u >= 2.56 * alpha * alpha * s2 {
        (1.0, 1.0)
    } else {
        let v = alpha * s2.sqrt();
        (
            3.535 * u * v + 2.181 * u * u,
            v * v + 2.276 * u * v + 2.577 * u * u,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Reference conductor Fresnel in real arithmetic (the a², b² form used by PBRT).
    fn fresnel_real(c: f64, n: f64, k: f64) -> f64 {
        let (c2, s2) = (c * c, 1.0 - c * c);
        let t0 = n * n - k * k - s2;
        let a2b2 = (t0 * t0 + 4.0 * n * n * k * k).sqrt();
        let t1 = a2b2 + c2;
        let a = (0.5 * (a2b2 + t0)).sqrt();
        let t2 = 2.0 * c * a;
        let rs = (t1 - t2) / (t1 + t2);
        let t3 = c2 * a2b2 + s2 * s2;
        let t4 = t2 * s2;
        let rp = rs * (t3 - t4) / (t3 + t4);
        0.5 * (rs + rp)
    }

    #[test]
    fn fresnel_matches_independent_formulas() {
        for &(n, k) in &[(1.2, 7.0), (0.2, 3.0), (2.5, 0.5), (1.5, 0.0)] {
            for i in 1..=20 {
                let c = i as f64 / 20.0;
                let (a, b) = (conductor_fresnel(c, [n, k]), fresnel_real(c, n, k));
                assert!((a - b).abs() < 1e-12, "({n},{k}) cos {c}: {a} vs {b}");
            }
            let f0 = ((n - 1.0) * (n - 1.0) + k * k) / ((n + 1.0) * (n + 1.0) + k * k);
            assert!((conductor_fresnel(1.0, [n, k]) - f0).abs() < 1e-12);
            assert!((conductor_fresnel(0.0, [n, k]) - 1.0).abs() < 1e-9);
        }
        // Dielectric (k = 0): Snell's law textbook form.
        let (n, c) = (1.5f64, 0.6f64);
        let ct = (1.0 - (1.0 - c * c) / (n * n)).sqrt();
        let rs = ((c - n * ct) / (c + n * ct)).powi(2);
        let rp = ((n * c - ct) / (n * c + ct)).powi(2);
        assert!((conductor_fresnel(c, [n, 0.0]) - 0.5 * (rs + rp)).abs() < 1e-12);
    }

    #[test]
    fn precomputed_conductor_matches_the_reference_fresnel() {
        for &(n, k) in &[(1.2, 7.0), (0.2, 3.0), (2.5, 0.5), (1.5, 0.0), (0.05, 0.01)] {
            let fast = Conductor::new([n, k]);
            // The table's midpoint check bounds the error between its points; the exact
            // form is used where it would not hold (here the n, k ≪ 1 material).
            let tol = 2.0 * FRESNEL_TABLE_TOL;
            for i in 0..=1000 {
                let c = i as f64 / 1000.0;
                let (a, b) = (fast.reflectance(c), conductor_fresnel(c, [n, k]));
                assert!((a - b).abs() < tol, "({n},{k}) cos {c}: {a} vs {b}");
                assert!((a - fresnel_real(c, n, k)).abs() < tol || c == 0.0);
            }
            // Between the table's points, where interpolation errs most.
            for i in 0..40_000 {
                let c = (i as f64 + 0.5) / 40_000.0;
                let (a, b) = (fast.reflectance(c), conductor_fresnel(c, [n, k]));
                assert!((a - b).abs() < tol, "({n},{k}) cos {c}: {a} vs {b}");
            }
            assert_eq!(fast.table.is_empty(), n < 1.0 && k < 1.0, "({n},{k})");
            assert_eq!(fast.reflectance(1.5), fast.reflectance(1.0));
            assert_eq!(fast.reflectance(-0.3), fast.reflectance(0.0));
        }
    }

    #[test]
    fn smith_ratio_matches_smith_g1() {
        for &alpha in &[0.01, 0.05, 0.3, 1.0] {
            for i in 0..=400 {
                let th = (i as f64 / 400.0 * 90.0).to_radians();
                let w = DVec3::new(th.sin(), 0.0, th.cos());
                let (num, den) = smith_g1_ratio(alpha, w.z);
                let want = smith_g1(alpha, w, DVec3::Z, DVec3::Z);
                assert!(
                    (num / den - want).abs() < 1e-12,
                    "α {alpha} θ {th}: {} vs {want}",
                    num / den
                );
            }
        }
        assert_eq!(smith_g1_ratio(0.1, -0.2).0, 0.0);
    }

    #[test]
    fn frame_is_orthonormal() {
        for n in [
            DVec3::Z,
            -DVec3::Z,
            DVec3::new(0.3, -0.8, 0.1).normalize(),
            DVec3::X,
        ] {
            let (a, b) = frame(n);
            for (x, y, want) in [
                (a, a, 1.0),
                (b, b, 1.0),
                (a, b, 0.0),
                (a, n, 0.0),
                (b, n, 0.0),
            ] {
                assert!((x.dot(y) - want).abs() < 1e-12);
            }
        }
    }

    /// Numerical Smith G₁ of the Beckmann slope Gaussian: Λ(ω) = ∫∫ max(0, s·t − cot θ)·P(s)
    /// ds / cot θ over slopes s along ω's azimuth (the other axis integrates out), G₁ = 1/(1+Λ).
    fn brute_g1(alpha: f64, theta: f64) -> f64 {
        let sigma = alpha / std::f64::consts::SQRT_2;
        let cot = 1.0 / theta.tan();
        let (steps, span) = (200_000, 12.0 * sigma);
        let h = span / steps as f64;
        let mut lambda = 0.0;
        for k in 0..steps {
            let s = (k as f64 + 0.5) * h;
            if s > cot {
                let pdf = (-(s * s) / (2.0 * sigma * sigma)).exp()
                    / (sigma * (std::f64::consts::TAU).sqrt());
                lambda += (s - cot) * pdf * h;
            }
        }
        1.0 / (1.0 + lambda / cot)
    }

    #[test]
    fn smith_g1_matches_numerical_integration() {
        for &alpha in &[0.05, 0.3] {
            for &deg in &[10.0f64, 60.0, 80.0, 87.0, 89.5] {
                let th = deg.to_radians();
                let w = DVec3::new(th.sin(), 0.0, th.cos());
                let got = smith_g1(alpha, w, DVec3::Z, DVec3::Z);
                let want = brute_g1(alpha, th);
                // The rational fit is good to ~0.2 % (Walter et al. 2007).
                assert!(
                    (got - want).abs() < 4e-3,
                    "α {alpha} θ {deg}: {got} vs {want}"
                );
            }
        }
        let below = DVec3::new(0.0, 0.6, -0.8);
        assert_eq!(smith_g1(0.1, below, DVec3::Z, DVec3::Z), 0.0);
    }

    #[test]
    fn lobe_slopes_are_gaussian_with_sigma_per_axis_at_normal_incidence() {
        // Under vertical light on a flat facet, the exit direction's parabolic coordinates
        // are (−a, −b)·σ exactly when the micro-slopes are (a, b)·σ (DESIGN.md §1), and the
        // weight is G₁(ω_o) ≈ 1.
        let sigma = 2f64.to_radians();
        let mut rng = Pcg64::seed_from_u64(3);
        let (mut s2, mut w_min, n) = (0.0, f64::INFINITY, 100_000);
        for _ in 0..n {
            let sc = sample_lobe(DVec3::Z, DVec3::Z, sigma, &mut rng);
            let par = -sc.wo.x / (1.0 + sc.wo.z);
            s2 += par * par;
            w_min = w_min.min(sc.weight);
        }
        let got = (s2 / n as f64).sqrt();
        assert!((got - sigma).abs() < 0.01 * sigma, "{got} vs {sigma}");
        assert!(w_min > 0.999, "{w_min}");
    }

    #[test]
    fn grazing_light_is_weighted_not_redrawn() {
        // Smith's normalisation ∫ D(m)(ω_i·m)⁺ dm = (ω_i·n)/G₁(ω_i) ties the sampled
        // distribution to G₁: the projected-area factor averages to 1/G₁(ω_i). The full
        // weight then averages to the unshadowed, unmasked fraction, ≤ 1 and falling at
        // grazing; a redraw scheme would return every ray (mean 1).
        let sigma = 5f64.to_radians();
        let alpha = std::f64::consts::SQRT_2 * sigma;
        let mut rng = Pcg64::seed_from_u64(9);
        for &deg in &[30.0f64, 85.0, 88.0] {
            let th = deg.to_radians();
            let wi = DVec3::new(th.sin(), 0.0, th.cos());
            let n = 400_000;
            let (mut full, mut proj) = (0.0, 0.0);
            for _ in 0..n {
                let sc = sample_lobe(DVec3::Z, wi, sigma, &mut rng);
                full += sc.weight;
                proj += wi.dot(sc.m).max(0.0) / (wi.z * sc.m.z);
            }
            let (full, proj) = (full / n as f64, proj / n as f64);
            let g1 = smith_g1(alpha, wi, DVec3::Z, DVec3::Z);
            assert!((proj * g1 - 1.0).abs() < 0.01, "{deg}°: {proj} · {g1}");
            assert!(full <= 1.0 + 2e-3, "{deg}°: {full}");
            if deg > 80.0 {
                assert!(full < 0.95, "{deg}°: {full}");
            } else {
                assert!(full > 0.998, "{deg}°: {full}");
            }
        }
    }
}
