//! Measured targets: MERL `.binary` BRDFs (Matusik et al. 2003), reduced to the half-angle
//! slice near θ_d = 0 and then to its **specular part**.
//!
//! A measured BRDF has a value at every θ_h: its diffuse floor would become facet mass all
//! the way out to the slope limit (a tile of steep facets that reflects nothing like the
//! material). [`split_specular`] removes the floor — the median of the slice over
//! θ_h ≥ 45°, where a specular lobe has died out — and cuts the rest where it falls below
//! [`SPECULAR_CUTOFF`] of its peak; [`MeasuredSplit`] says what that dropped.

use super::TargetError;
use serde::{Deserialize, Serialize};

/// The specular part ends where it falls below this fraction of its peak.
pub const SPECULAR_CUTOFF: f64 = 1e-3;
/// θ_h from which the slice is taken to be the diffuse floor.
const FLOOR_FROM_DEG: f64 = 45.0;
/// Quadrature steps over θ_h ∈ [0°, 90°] for masses.
pub(crate) const MASS_STEPS: usize = 20_000;

/// The MERL scales of the R, G, B planes.
const MERL_SCALE: [f64; 3] = [1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0];

/// Header dims of a MERL file (θ_h, θ_d, φ_d) and their sample angles (radians):
/// θ_h = (i/n)²·90° (MERL's non-linear index), θ_d = i·90°/n, φ_d = i·180°/n.
fn merl_angles(dims: [usize; 3], i: usize, axis: usize) -> f64 {
    let half = std::f64::consts::FRAC_PI_2;
    let x = i as f64 / dims[axis] as f64;
    match axis {
        0 => x * x * half,
        1 => x * half,
        _ => x * std::f64::consts::PI,
    }
}

/// Parse a MERL `.binary` and return D̃(θ_h) per θ_h index: the BRDF averaged over the
/// θ_d slices ≤ `theta_d_max_deg`, over φ_d and over the scaled channels; negative values
/// (MERL's "missing") count as 0.
pub(crate) fn parse_merl(bytes: &[u8], theta_d_max_deg: f64) -> Result<Vec<f64>, TargetError> {
    if bytes.len() < 12 {
        return Err(TargetError::MerlWrongSize {
            got: bytes.len(),
            expected: 12 + 8 * 3 * 90 * 90 * 180,
        });
    }
    let mut dims = [0usize; 3];
    for (k, d) in dims.iter_mut().enumerate() {
        let v = i32::from_le_bytes(bytes[4 * k..4 * k + 4].try_into().unwrap());
        if !(1..=4096).contains(&v) {
            return Err(TargetError::MerlHeader(format!(
                "dimension {k} is {v}, expected 1..4096 (a MERL file has 90, 90, 180)"
            )));
        }
        *d = v as usize;
    }
    let count = dims[0] * dims[1] * dims[2];
    let expected = 12 + 8 * 3 * count;
    if bytes.len() != expected {
        return Err(TargetError::MerlWrongSize {
            got: bytes.len(),
            expected,
        });
    }
    let value = |idx: usize| -> f64 {
        let off = 12 + 8 * idx;
        let v = f64::from_le_bytes(bytes[off..off + 8].try_into().unwrap());
        if v.is_finite() && v > 0.0 {
            v
        } else {
            0.0
        }
    };
    let td_max = theta_d_max_deg.to_radians();
    let n_td = (0..dims[1])
        .take_while(|&i| i == 0 || merl_angles(dims, i, 1) <= td_max + 1e-12)
        .count();
    let mut table = Vec::with_capacity(dims[0]);
    for th in 0..dims[0] {
        let mut sum = 0.0;
        for td in 0..n_td {
            for pd in 0..dims[2] {
                let idx = (th * dims[1] + td) * dims[2] + pd;
                for (c, s) in MERL_SCALE.iter().enumerate() {
                    sum += value(idx + c * count) * s;
                }
            }
        }
        table.push(sum / (3 * n_td * dims[2]) as f64);
    }
    Ok(table)
}

/// D̃ at θ_h (radians), linear in MERL's index coordinate i = √(θ_h/90°)·n.
pub(crate) fn merl_lookup(table: &[f64], theta_h: f64) -> f64 {
    let n = table.len();
    let u = (theta_h / std::f64::consts::FRAC_PI_2).max(0.0).sqrt() * n as f64;
    let i0 = (u.floor() as usize).min(n - 1);
    let i1 = (i0 + 1).min(n - 1);
    let f = (u - i0 as f64).clamp(0.0, 1.0);
    table[i0] * (1.0 - f) + table[i1] * f
}

/// Write a MERL `.binary` of the standard dims (90, 90, 180) whose BRDF, read back with the
/// MERL channel scales, is `f(θ_h, θ_d, φ_d)` in every channel. For tests (33 MB).
pub fn write_merl_for_tests(f: impl Fn(f64, f64, f64) -> f64) -> Vec<u8> {
    write_merl_dims_for_tests([90, 90, 180], f)
}

/// As [`write_merl_for_tests`] with other dims (small files for fast tests).
pub fn write_merl_dims_for_tests(dims: [usize; 3], f: impl Fn(f64, f64, f64) -> f64) -> Vec<u8> {
    let count = dims[0] * dims[1] * dims[2];
    let mut out = Vec::with_capacity(12 + 24 * count);
    for d in dims {
        out.extend_from_slice(&(d as i32).to_le_bytes());
    }
    let mut vals = Vec::with_capacity(count);
    for th in 0..dims[0] {
        for td in 0..dims[1] {
            for pd in 0..dims[2] {
                vals.push(f(
                    merl_angles(dims, th, 0),
                    merl_angles(dims, td, 1),
                    merl_angles(dims, pd, 2),
                ));
            }
        }
    }
    for s in MERL_SCALE {
        for v in &vals {
            out.extend_from_slice(&(v / s).to_le_bytes());
        }
    }
    out
}

/// What separating the specular part of a measured slice dropped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct MeasuredSplit {
    /// The diffuse floor subtracted (slice-averaged BRDF, MERL units): the median of the
    /// slice over θ_h ≥ 45°.
    pub diffuse_floor: f64,
    /// θ_h (degrees) beyond which the specular part is below [`SPECULAR_CUTOFF`] of its peak
    /// and was dropped.
    pub cutoff_deg: f64,
    /// Fraction of the slice's facet mass (∫ D̃·cos³θ·sin θ dθ, the measure the target
    /// grid uses) that was dropped: the floor everywhere plus the specular tail.
    pub dropped_fraction: f64,
}

/// Facet mass of a θ_h table: 2π ∫ D̃(θ) cos³θ sinθ dθ (slope density D̃·cos⁶θ, dp dq =
/// tanθ sec²θ dθ dφ), midpoint rule.
pub(crate) fn table_mass(t: &[f64], upto: f64) -> f64 {
    let h = std::f64::consts::FRAC_PI_2 / MASS_STEPS as f64;
    (0..MASS_STEPS)
        .map(|k| (k as f64 + 0.5) * h)
        .take_while(|&th| th <= upto)
        .map(|th| merl_lookup(t, th) * th.cos().powi(3) * th.sin())
        .sum::<f64>()
        * h
}

/// The specular part of a slice table (per MERL θ_h index) and what was dropped.
pub fn split_specular(table: &[f64]) -> Result<(Vec<f64>, MeasuredSplit), TargetError> {
    let n = table.len();
    let theta_deg = |i: usize| (i as f64 / n as f64).powi(2) * 90.0;
    let mut outer: Vec<f64> = (0..n)
        .filter(|&i| theta_deg(i) >= FLOOR_FROM_DEG)
        .map(|i| table[i])
        .collect();
    outer.sort_by(f64::total_cmp);
    let floor = match outer.len() {
        0 => 0.0,
        k if k % 2 == 1 => outer[k / 2],
        k => 0.5 * (outer[k / 2 - 1] + outer[k / 2]),
    };
    let mut spec: Vec<f64> = table.iter().map(|&v| (v - floor).max(0.0)).collect();
    let (peak_i, peak) = spec
        .iter()
        .cloned()
        .enumerate()
        .fold((0, 0.0), |a, (i, v)| if v > a.1 { (i, v) } else { a });
    if peak <= 0.0 {
        return Err(TargetError::MerlNoSpecular { floor });
    }
    let cut = (peak_i..n)
        .find(|&i| spec[i] < SPECULAR_CUTOFF * peak)
        .unwrap_or(n);
    spec[cut..].iter_mut().for_each(|v| *v = 0.0);
    let all = table_mass(table, std::f64::consts::FRAC_PI_2);
    let kept = table_mass(&spec, std::f64::consts::FRAC_PI_2);
    Ok((
        spec,
        MeasuredSplit {
            diffuse_floor: floor,
            cutoff_deg: theta_deg(cut.min(n)),
            dropped_fraction: if all > 0.0 {
                (1.0 - kept / all).clamp(0.0, 1.0)
            } else {
                0.0
            },
        },
    ))
}

/// The synthetic MERL file shipped with the examples (`projects/targets/synthetic.binary`,
/// 90 × 2 × 2 samples): a Beckmann lobe of α = 0.1 (micro-slopes σ = α/√2 ≈ 0.071 per
/// axis) on a diffuse floor, f = k_d/π + k_s·D(θ_h)/(4 cos²θ_h) with k_d = 0.05, k_s = 1,
/// D = exp(−tan²θ_h/α²)/(πα² cos⁴θ_h); θ_d > 60° is marked missing (−1), as MERL does
/// beyond its measured range. `projects/targets/synthetic_merl.py` writes the same bytes.
pub fn synthetic_merl() -> Vec<u8> {
    let alpha: f64 = 0.1;
    write_merl_dims_for_tests([90, 2, 2], |th, td, _| {
        if td > 60f64.to_radians() {
            return -1.0;
        }
        let c2 = th.cos().powi(2);
        let d = (-(th.tan().powi(2)) / (alpha * alpha)).exp()
            / (std::f64::consts::PI * alpha * alpha * c2 * c2);
        0.05 / std::f64::consts::PI + d / (4.0 * c2)
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_util::*;
    use super::super::{build_target, BeyondLimit};
    use super::*;
    use crate::design::target_spec::TargetSpec;

    #[test]
    fn merl_beckmann_slice_gives_gaussian_slopes() {
        // BRDF = exp(−tan²θ_h/2α²)/cos⁶θ_h makes the slope density a Gaussian of σ = α per
        // axis; missing (−1) entries outside the θ_d slice must be ignored.
        let alpha: f64 = 0.15;
        let f = |th: f64, td: f64, _pd: f64| {
            if td > 5f64.to_radians() {
                -1.0
            } else {
                (-(th.tan().powi(2)) / (2.0 * alpha * alpha)).exp() / th.cos().powi(6)
            }
        };
        let bytes = write_merl_dims_for_tests([90, 8, 4], f);
        let spec = TargetSpec::Measured {
            path: "m.binary".into(),
            theta_d_max_deg: 3.0,
        };
        let t = build_target(&spec, Some(&bytes), &grid(96, 65.0), BeyondLimit::Clip).unwrap();
        let g = &t.grid;
        let mut var = 0.0;
        for j in 0..g.n {
            for i in 0..g.n {
                let (p, _) = g.center(i, j);
                var += g.mass[j * g.n + i] * p * p;
            }
        }
        assert!((var.sqrt() - alpha).abs() < 0.02 * alpha, "{}", var.sqrt());
        assert!(t.clipped_fraction < 1e-6);
    }

    #[test]
    fn merl_full_size_file_parses_and_size_is_checked() {
        let bytes = write_merl_for_tests(|th, _, _| (-(th / 0.1).powi(2)).exp());
        assert_eq!(bytes.len(), 12 + 8 * 3 * 90 * 90 * 180);
        let spec = TargetSpec::Measured {
            path: "m.binary".into(),
            theta_d_max_deg: 3.0,
        };
        let t = build_target(&spec, Some(&bytes), &grid(32, 65.0), BeyondLimit::Clip).unwrap();
        assert!((t.grid.total() - 1.0).abs() < 1e-12);
        let e = build_target(
            &spec,
            Some(&bytes[..bytes.len() - 1]),
            &grid(32, 65.0),
            BeyondLimit::Clip,
        )
        .unwrap_err();
        assert_eq!(
            e,
            TargetError::MerlWrongSize {
                got: bytes.len() - 1,
                expected: bytes.len()
            }
        );
    }

    /// The shipped file is the analytic lobe (byte for byte what [`synthetic_merl`] writes),
    /// and the target made from it is the specular lobe alone: Gaussian slopes of σ = α/√2,
    /// with the diffuse floor's share of the facet mass reported as dropped.
    #[test]
    fn the_shipped_synthetic_merl_file_gives_its_lobe_and_reports_the_floor() {
        let shipped = include_bytes!("../../../projects/targets/synthetic.binary");
        assert_eq!(&shipped[..], &synthetic_merl()[..]);
        let spec = TargetSpec::Measured {
            path: "synthetic.binary".into(),
            theta_d_max_deg: 3.0,
        };
        let t = build_target(&spec, Some(shipped), &grid(128, 65.0), BeyondLimit::Error).unwrap();
        let g = &t.grid;
        let mut var = 0.0;
        for j in 0..g.n {
            for i in 0..g.n {
                let (p, _) = g.center(i, j);
                var += g.mass[j * g.n + i] * p * p;
            }
        }
        let sigma = 0.1 / std::f64::consts::SQRT_2;
        assert!(
            (var.sqrt() - sigma).abs() < 0.03 * sigma,
            "{} vs {sigma}",
            var.sqrt()
        );
        // The facet mass of the floor k_d/π is 2π(k_d/π)/4, the lobe's k_s/4 (see
        // `table_mass`): the floor is k_d/(k_d + k_s/2) ≈ 9.1 % of the slice.
        let m = t.measured.as_ref().unwrap();
        let want = 0.05 / (0.05 + 0.5);
        assert!((m.dropped_fraction - want).abs() < 0.01, "{m:?} vs {want}");
        assert!(
            (m.diffuse_floor - 0.05 / std::f64::consts::PI).abs() < 1e-3,
            "{m:?}"
        );
        // The lobe falls to 1e-3 of its peak at tan²θ/α² = ln 1000: θ ≈ 15°.
        let want_cut = (0.1 * 1000f64.ln().sqrt()).atan().to_degrees();
        assert!((m.cutoff_deg - want_cut).abs() < 1.0, "{m:?} vs {want_cut}");
        // Nothing steeper than the cutoff is asked of the tile.
        assert!(t.max_slope_deg <= m.cutoff_deg + 0.5, "{}", t.max_slope_deg);
    }

    #[test]
    fn a_purely_diffuse_brdf_has_no_specular_part() {
        let bytes = write_merl_dims_for_tests([90, 2, 2], |_, _, _| 0.3);
        let spec = TargetSpec::Measured {
            path: "d.binary".into(),
            theta_d_max_deg: 3.0,
        };
        let e = build_target(&spec, Some(&bytes), &grid(32, 65.0), BeyondLimit::Clip).unwrap_err();
        assert!(matches!(e, TargetError::MerlNoSpecular { .. }), "{e}");
    }
}
