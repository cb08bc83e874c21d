//! The mappings a target can be painted on: radial maps from slope space to a source plane,
//! with their Jacobians (DESIGN.md §1: a distribution converted between mappings keeps its
//! mass only with the Jacobian).
//!
//! Every plane is a *radial* map `m(s) = ∓ŝ · M(|s|)`, whose Jacobian determinant is
//! `M'(ρ)·M(ρ)/ρ`. The parabolic maps and the angle plane show where the light goes and
//! are flipped (−): the facet normal is `n ∝ (−p, −q, 1)`, so a facet tilted towards +p
//! reflects towards −x. The lit sphere shows the facets themselves and is not (+).

use crate::design::target_spec::Mapping;

pub(crate) const K_DEG: f64 = 180.0 / std::f64::consts::PI;

/// A radial map from slope space onto a source plane: `m(s) = ∓ŝ·M(|s|)` (see
/// [`Plane::flips`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Plane {
    /// Parabolic map of the half vector (= facet normal): `M(ρ) = tan(atan ρ / 2)`, |m| < 1.
    ParabolicHalf,
    /// Lit sphere: `M(ρ) = sin(atan ρ) = ρ/√(1+ρ²)`, |m| < 1, **not flipped**. The image is
    /// a picture of a sphere of the material with the light at the camera. At the sphere
    /// point whose normal is N = (u, v, ·) the facets that light up have local normal
    /// R_N⁻¹·z, whose xy part is −(u, v): a spot at +u means facets tilted toward −x, that
    /// is slopes p > 0. (The parabolic maps show where light goes and are flipped.)
    LitSphere,
    /// Parabolic map of the reflected direction under vertical light: `M(ρ) = ρ`
    /// (DESIGN.md §1: slope space is this map, mirrored).
    ParabolicReflect,
    /// Azimuthal-equidistant angle plane of reflected directions in degrees:
    /// `M(ρ) = 2·atan ρ` (target_spec.rs).
    AngleDeg,
}

impl Plane {
    /// The plane an image painted on `mapping` lives on. `Slope` and `ParabolicReflect`
    /// coincide: slope space is the mirrored parabolic map of reflected directions.
    pub fn for_mapping(mapping: Mapping) -> Plane {
        match mapping {
            Mapping::ParabolicHalf => Plane::ParabolicHalf,
            Mapping::ParabolicReflect | Mapping::Slope => Plane::ParabolicReflect,
            Mapping::LitSphere => Plane::LitSphere,
        }
    }

    /// Radial function M(ρ).
    pub fn radial(self, rho: f64) -> f64 {
        rho * self.radial_over_rho(rho)
    }

    /// M(ρ)/ρ, finite at ρ = 0.
    fn radial_over_rho(self, rho: f64) -> f64 {
        let c = (1.0 + rho * rho).sqrt();
        match self {
            Plane::ParabolicHalf => 1.0 / (1.0 + c),
            Plane::LitSphere => 1.0 / c,
            Plane::ParabolicReflect => 1.0,
            Plane::AngleDeg => {
                if rho < 1e-6 {
                    2.0 * K_DEG * (1.0 - rho * rho / 3.0)
                } else {
                    2.0 * K_DEG * rho.atan() / rho
                }
            }
        }
    }

    /// dM/dρ.
    pub fn radial_deriv(self, rho: f64) -> f64 {
        let c2 = 1.0 + rho * rho;
        let c = c2.sqrt();
        match self {
            Plane::ParabolicHalf => 1.0 / (c * (1.0 + c)),
            Plane::LitSphere => 1.0 / (c2 * c),
            Plane::ParabolicReflect => 1.0,
            Plane::AngleDeg => 2.0 * K_DEG / c2,
        }
    }

    /// M⁻¹(μ), `None` where the plane has no slope (beyond the hemisphere).
    pub fn radial_inverse(self, mu: f64) -> Option<f64> {
        let r = match self {
            Plane::ParabolicHalf => {
                if mu >= 1.0 {
                    return None;
                }
                2.0 * mu / (1.0 - mu * mu)
            }
            Plane::LitSphere => {
                if mu >= 1.0 {
                    return None;
                }
                mu / (1.0 - mu * mu).sqrt()
            }
            Plane::ParabolicReflect => mu,
            Plane::AngleDeg => {
                if mu >= 180.0 {
                    return None;
                }
                (mu / (2.0 * K_DEG)).tan()
            }
        };
        (r.is_finite() && r >= 0.0).then_some(r)
    }

    /// Whether the map mirrors slope space (m ∝ −s). True for every plane but the lit
    /// sphere, whose pixels show facets at their own tilt's opposite side (see above).
    pub fn flips(self) -> bool {
        self != Plane::LitSphere
    }

    fn sign(self) -> f64 {
        if self.flips() {
            -1.0
        } else {
            1.0
        }
    }

    /// What a pixel value measures, relative to the facet density per plane area at the
    /// plane point m. The lit sphere is a picture: its brightness is radiance, and under a
    /// headlight a microfacet surface's radiance is D(h)·F·G/(4 cos θ_h) (F, G taken as
    /// constant), so the density is the pixel value × cos θ_h = √(1 − |m|²). The parabolic
    /// maps are painted densities (weight 1).
    pub fn picture_weight(self, m: [f64; 2]) -> f64 {
        match self {
            Plane::LitSphere => (1.0 - m[0] * m[0] - m[1] * m[1]).max(0.0).sqrt(),
            _ => 1.0,
        }
    }

    /// Slope (p, q) → plane coordinates.
    pub fn to_plane(self, p: f64, q: f64) -> [f64; 2] {
        let k = self.sign() * self.radial_over_rho((p * p + q * q).sqrt());
        [k * p, k * q]
    }

    /// Plane coordinates → slope, `None` outside the plane's valid domain.
    pub fn from_plane(self, m: [f64; 2]) -> Option<(f64, f64)> {
        let mu = (m[0] * m[0] + m[1] * m[1]).sqrt();
        let rho = self.radial_inverse(mu)?;
        if mu == 0.0 {
            return Some((0.0, 0.0));
        }
        let k = self.sign() * rho / mu;
        Some((k * m[0], k * m[1]))
    }

    /// |det ∂m/∂s| = M'(ρ)·M(ρ)/ρ: plane density × this = slope-space density.
    pub fn jacobian(self, p: f64, q: f64) -> f64 {
        let rho = (p * p + q * q).sqrt();
        self.radial_deriv(rho) * self.radial_over_rho(rho)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLANES: [Plane; 4] = [
        Plane::ParabolicHalf,
        Plane::LitSphere,
        Plane::ParabolicReflect,
        Plane::AngleDeg,
    ];

    fn slopes() -> Vec<(f64, f64)> {
        let mut v = vec![(0.0, 0.0), (1e-9, -2e-9)];
        for k in 0..40 {
            let t = k as f64 * 0.7;
            let r = 0.05 + 0.06 * k as f64;
            v.push((r * t.cos(), r * t.sin()));
        }
        v
    }

    #[test]
    fn planes_round_trip_and_jacobian_matches_finite_differences() {
        for plane in PLANES {
            for (p, q) in slopes() {
                let m = plane.to_plane(p, q);
                let (p2, q2) = plane.from_plane(m).unwrap();
                assert!(
                    (p - p2).abs() < 1e-9 && (q - q2).abs() < 1e-9,
                    "{plane:?} {p} {q}"
                );
                let e = 1e-6;
                let mp = plane.to_plane(p + e, q);
                let mm = plane.to_plane(p - e, q);
                let qp = plane.to_plane(p, q + e);
                let qm = plane.to_plane(p, q - e);
                let j = [
                    [(mp[0] - mm[0]) / (2.0 * e), (qp[0] - qm[0]) / (2.0 * e)],
                    [(mp[1] - mm[1]) / (2.0 * e), (qp[1] - qm[1]) / (2.0 * e)],
                ];
                let det = (j[0][0] * j[1][1] - j[0][1] * j[1][0]).abs();
                let ja = plane.jacobian(p, q);
                assert!(
                    (det - ja).abs() < 1e-5 * ja,
                    "{plane:?} {p} {q}: {det} vs {ja}"
                );
            }
        }
    }

    #[test]
    fn planes_match_their_geometric_definitions() {
        for (p, q) in slopes().into_iter().skip(2) {
            let c = (1.0 + p * p + q * q).sqrt();
            let nrm = [-p / c, -q / c, 1.0 / c];
            // Reflected direction under vertical light: r = 2(n·z)n − z.
            let r = [
                2.0 * nrm[2] * nrm[0],
                2.0 * nrm[2] * nrm[1],
                2.0 * nrm[2] * nrm[2] - 1.0,
            ];
            let par = |d: [f64; 3]| [d[0] / (1.0 + d[2]), d[1] / (1.0 + d[2])];
            let check = |a: [f64; 2], b: [f64; 2]| {
                assert!(
                    (a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12,
                    "{a:?} {b:?}"
                )
            };
            check(Plane::ParabolicHalf.to_plane(p, q), par(nrm));
            check(Plane::ParabolicReflect.to_plane(p, q), par(r));
            // The lit sphere: at the sphere point of normal N = (u, v, w), the facets that light
            // up under a headlight have local normal R_N⁻¹·z = (−u, −v, w) (R_N the minimal
            // rotation z → N). Pixel (u, v) therefore shows the facet of normal (−u, −v, w).
            let n_sphere = [-nrm[0], -nrm[1], nrm[2]];
            check(Plane::LitSphere.to_plane(p, q), [n_sphere[0], n_sphere[1]]);
            let axis = [-n_sphere[1], n_sphere[0], 0.0]; // z × N
            let s = (axis[0] * axis[0] + axis[1] * axis[1]).sqrt();
            let (k, c) = ([axis[0] / s, axis[1] / s, 0.0], n_sphere[2]);
            // Rodrigues: R_N⁻¹·z = z·c − (k × z)·sin + k(k·z)(1 − c), with k·z = 0.
            let kxz = [k[1], -k[0], 0.0];
            let local = [-kxz[0] * s, -kxz[1] * s, c];
            for a in 0..3 {
                assert!((local[a] - nrm[a]).abs() < 1e-12, "{local:?} vs {nrm:?}");
            }
            let th = r[2].acos().to_degrees();
            let phi = r[1].atan2(r[0]);
            let a = Plane::AngleDeg.to_plane(p, q);
            assert!((a[0] - th * phi.cos()).abs() < 1e-9 && (a[1] - th * phi.sin()).abs() < 1e-9);
        }
    }
}
