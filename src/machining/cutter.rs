//! The tool as the drop-cutter and the as-milled sweep see it: a radial profile f(r) (height
//! of the cutting surface above the tip at radius r) and a reach, with the closed forms of
//! the one-dimensional maximisations both need (DESIGN.md "surface, toolpath").
//!
//! f is convex and radially increasing for cone, ball and flat tools, which is what makes
//! every maximisation below concave and its maximiser closed-form.

use super::{invalid, MachiningError};
use crate::types::{Tool, ToolShape};

/// Radial tool profile in the form the closed forms need.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Prof {
    /// f(r) = max(0, r − a) / tan(half angle); `t` = tan(half angle).
    Cone { a: f64, t: f64 },
    /// f(r) = R − √(R² − r²).
    Ball { r: f64 },
    /// f(r) = 0.
    Flat,
}

/// A tool reduced to its profile and reach (the radius beyond which it cannot touch).
/// For ball and flat tools the reach is capped at D/2: the shank above the cutting part is
/// assumed no wider than the cutter, so nothing outside D/2 is touched.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cutter {
    pub prof: Prof,
    pub reach: f64,
}

impl Cutter {
    pub fn from_tool(tool: &Tool) -> Result<Cutter, MachiningError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(tool.max_radius_mm) {
            return Err(invalid(
                "tool",
                format!("max radius {} mm must be positive", tool.max_radius_mm),
            ));
        }
        match tool.shape {
            ToolShape::Cone {
                included_angle_deg,
                tip_diameter_mm,
            } => {
                if !(included_angle_deg.is_finite()
                    && included_angle_deg > 0.0
                    && included_angle_deg < 180.0)
                {
                    return Err(invalid(
                        "tool",
                        format!("cone angle {included_angle_deg}° must be in (0, 180)"),
                    ));
                }
                if !(tip_diameter_mm.is_finite()
                    && tip_diameter_mm >= 0.0
                    && tip_diameter_mm / 2.0 <= tool.max_radius_mm)
                {
                    return Err(invalid(
                        "tool",
                        format!(
                            "tip diameter {tip_diameter_mm} mm must be in [0, 2·max radius {} mm]",
                            tool.max_radius_mm
                        ),
                    ));
                }
                Ok(Cutter {
                    prof: Prof::Cone {
                        a: tip_diameter_mm / 2.0,
                        t: (included_angle_deg / 2.0).to_radians().tan(),
                    },
                    reach: tool.max_radius_mm,
                })
            }
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                if !pos(diameter_mm) {
                    return Err(invalid(
                        "tool",
                        format!("diameter {diameter_mm} mm must be positive"),
                    ));
                }
                let r = diameter_mm / 2.0;
                let prof = if matches!(tool.shape, ToolShape::Ball { .. }) {
                    Prof::Ball { r }
                } else {
                    Prof::Flat
                };
                Ok(Cutter {
                    prof,
                    reach: r.min(tool.max_radius_mm),
                })
            }
        }
    }

    /// Profile height at radius r ≤ reach (r is clamped to the reach against rounding).
    #[inline]
    pub fn f(&self, r: f64) -> f64 {
        let r = r.min(self.reach);
        match self.prof {
            Prof::Cone { a, t } => (r - a).max(0.0) / t,
            Prof::Ball { r: rb } => rb - (rb * rb - r * r).max(0.0).sqrt(),
            Prof::Flat => 0.0,
        }
    }

    /// Largest radius at which the profile is still below `d` (capped at the reach):
    /// points farther away are raised by ≥ d and cannot beat a candidate d lower than them.
    #[inline]
    pub fn radius_for_depth(&self, d: f64) -> f64 {
        let d = d.max(0.0);
        let r = match self.prof {
            Prof::Cone { a, t } => a + d * t,
            Prof::Ball { r } => {
                if d >= r {
                    r
                } else {
                    (2.0 * r * d - d * d).max(0.0).sqrt()
                }
            }
            Prof::Flat => self.reach,
        };
        r.min(self.reach)
    }

    /// Distance along the uphill direction of a plane with gradient magnitude m at which
    /// h − f is largest over the disk (the unconstrained maximiser of the concave g).
    #[inline]
    pub fn best_offset(&self, m: f64) -> f64 {
        if m <= 0.0 {
            return 0.0;
        }
        let r = match self.prof {
            Prof::Cone { a, t } => {
                if m * t > 1.0 {
                    self.reach
                } else {
                    a
                }
            }
            Prof::Ball { r } => r * m / (1.0 + m * m).sqrt(),
            Prof::Flat => self.reach,
        };
        r.min(self.reach)
    }

    /// Unconstrained maximiser u* (offset from the foot point) of s·u − f(√(e² + u²)) on a
    /// line at distance e from the axis, along which the plane rises with slope s.
    #[inline]
    pub fn edge_argmax(&self, s: f64, e: f64) -> f64 {
        if s == 0.0 {
            return 0.0;
        }
        let sign = s.signum();
        let sa = s.abs();
        match self.prof {
            Prof::Cone { a, t } => {
                let rho = sa * t; // s / k with k = 1/t
                if rho >= 1.0 {
                    return sign * f64::INFINITY;
                }
                let tau = e * rho / (1.0 - rho * rho).sqrt();
                let b = (a * a - e * e).max(0.0).sqrt();
                sign * tau.max(b)
            }
            Prof::Ball { r } => {
                let rho = (r * r - e * e).max(0.0).sqrt();
                sign * rho * sa / (1.0 + sa * sa).sqrt()
            }
            Prof::Flat => sign * f64::INFINITY,
        }
    }
}
