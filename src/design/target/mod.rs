//! Target stage: a desired highlight → a probability-mass grid in slope space (paper §3.2,
//! DESIGN.md §1–2 "target").
//!
//! Every source (painted image, analytic shape on the angle plane, measured MERL BRDF) is a
//! density on its own plane. It is turned into a slope-space density by multiplying with the
//! Jacobian of the radial map slope → plane ([`Plane`], in [`mapping`]), then integrated
//! over each cell by midpoint sub-sampling ([`raster`]), so the grid holds masses, not point
//! samples (DESIGN.md §1). [`shapes`] are the analytic targets, [`png`] decodes painted ones
//! and [`merl`] reads measured ones and keeps their specular part.

pub mod mapping;
pub mod merl;
pub mod png;
pub mod raster;
pub mod shapes;
#[cfg(test)]
mod test_util;

pub use crate::design::target_spec::{BeyondLimit, Mapping, TargetSpec};
pub use crate::types::SlopeGrid;
pub use mapping::Plane;
pub use merl::{
    split_specular, synthetic_merl, write_merl_dims_for_tests, write_merl_for_tests, MeasuredSplit,
};
pub use png::{MAX_PNG_DECODED_BYTES, MAX_PNG_SIDE};
pub use raster::build_target;

/// Check that a target's file can be used, without building the target: the PNG decodes
/// (within the size limits) or the MERL file has a consistent header and size. The project
/// loader calls this so an unusable file is a project error naming its key and file.
pub fn check_file(spec: &TargetSpec, bytes: &[u8]) -> Result<(), TargetError> {
    match spec {
        TargetSpec::Image { invert, .. } => png::decode_png(bytes, *invert).map(|_| ()),
        TargetSpec::Measured { .. } => merl::parse_merl(bytes, 90.0).map(|_| ()),
        _ => Ok(()),
    }
}

/// Analytic kernels are truncated at this many standard deviations, so supports are compact
/// (the mass beyond 6σ of a 2-D Gaussian is e^−18 ≈ 1.5e−8).
pub(crate) const CUTOFF_SIGMAS: f64 = 6.0;
/// Clipped fractions below this are quadrature noise, not a refusal (`BeyondLimit::Error`).
pub(crate) const CLIP_TOLERANCE: f64 = 1e-6;
/// Cells with less mass than this (after normalising) do not count for `max_slope_deg`.
pub(crate) const MASS_EPS: f64 = 1e-9;

/// Size and slope limit of the target grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// Cells per side.
    pub n: usize,
    /// Facet tilt limit (degrees) set by the tool (paper §4: 65°).
    pub slope_limit_deg: f64,
}

impl Default for GridSpec {
    fn default() -> Self {
        GridSpec {
            n: 256,
            slope_limit_deg: 65.0,
        }
    }
}

/// The target as a normalised slope-space mass grid.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TargetGrid {
    /// Normalised mass (sums to 1).
    pub grid: SlopeGrid,
    /// Fraction of the target's mass beyond the slope limit that was dropped.
    pub clipped_fraction: f64,
    /// Steepest facet tilt (degrees) of a cell with non-negligible mass (> 1e−9).
    pub max_slope_deg: f64,
    /// For a measured (MERL) target: the diffuse floor and tail that were dropped.
    pub measured: Option<MeasuredSplit>,
}

/// Why a target could not be built. The caller prefixes the target's name.
#[derive(thiserror::Error, Debug, Clone, PartialEq)]
pub enum TargetError {
    #[error("the target needs the contents of its file `{0}`, but none were given")]
    MissingFile(String),
    #[error("not a PNG image: {0}")]
    NotPng(String),
    #[error("unsupported PNG: {0}")]
    UnsupportedPng(String),
    #[error("the target has no mass (the image is black/transparent or the shape is empty)")]
    ZeroMass,
    #[error("all of the target's mass lies beyond the slope limit of {limit_deg}°")]
    AllBeyondLimit { limit_deg: f64 },
    #[error(
        "{:.3} % of the target's mass lies beyond the slope limit of {limit_deg}° \
         (refused; choose clipping to drop it)", fraction * 100.0
    )]
    BeyondLimit { fraction: f64, limit_deg: f64 },
    #[error("MERL file has the wrong size: {got} bytes, expected {expected}")]
    MerlWrongSize { got: usize, expected: usize },
    #[error("bad MERL header: {0}")]
    MerlHeader(String),
    #[error("the measured BRDF has no specular part above its diffuse floor ({floor:.4})")]
    MerlNoSpecular { floor: f64 },
    #[error("invalid target parameter: {0}")]
    InvalidParameter(String),
}
