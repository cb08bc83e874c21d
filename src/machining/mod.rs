//! Machining: from the designed facets to a millable program (paper §4; DESIGN.md
//! "surface, toolpath" and §4 "G-code frame").
//!
//! - [`surface`]: the designed surface as a height raster at the machine step;
//! - [`along`]: the drop surface between raster positions: vertices where a chord would
//!   pass under it;
//! - [`cutter`]: the tool's radial profile and the closed forms the drop and the sweep need;
//! - [`dropcutter`]: exact drop-cutter of cone / ball / flat tools against the planar facets;
//! - [`raster`]: the raster passes: every scan line dropped and handed to the reduction,
//!   written a band of lines at a time;
//! - [`stream`]: the toolpath's lines as a versioned little-endian stream, read in place;
//! - [`toolpath`]: collinear point reduction of scan lines;
//! - [`gcode`]: streaming G-code writer (LinuxCNC, GRBL, Mach3) and time estimates;
//! - [`safety`]: machine-limit checks run before any G-code byte is written;
//! - [`panel`]: one program for a panel of tiles, safe moves between them;
//! - [`milled`]: the as-milled surface (lower envelope of the swept tool);
//! - [`export`]: binary STL and 16-bit PNG height map;
//! - [`bench`]: stand-in fields and parameters for `glint bench`.
//!
//! **G-code frame** (contract, DESIGN.md §4): X/Y origin at the tile's corner (facet (0, 0)
//! covers [0, s]×[0, s]), Z = 0 at the highest point of the designed surface
//! ([`FacetField::top_mm`](crate::types::FacetField::top_mm)), negative into the stock.
//! Toolpath points are tool-tip positions in that frame.

pub mod along;
pub mod bench;
pub mod cutter;
pub mod dropcutter;
pub mod export;
pub mod gcode;
pub mod milled;
pub mod panel;
pub mod raster;
pub mod safety;
pub mod stream;
pub mod surface;
#[cfg(test)]
pub(crate) mod testutil;
pub mod toolpath;

use serde::{Deserialize, Serialize};

pub use export::{heightmap_png16, stl};
pub use gcode::{write_gcode, GcodeStats};
pub use milled::milled_surface;
pub use raster::{drop_cutter, drop_cutter_reduced, reduce_toolpath, DropPlan};
pub use safety::check_safety;
pub use stream::{PassInfo, PassKind, Toolpath, ToolpathMeta, ToolpathView};
pub use surface::surface_raster;
pub use toolpath::reduce_line;

/// Direction of the scan lines of one pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Axis {
    /// Lines run along x; successive lines step in +y.
    X,
    /// Lines run along y; successive lines step in +x.
    Y,
}

/// Which raster passes to cut. The paper mills x then y so the tool marks do not make the
/// base BRDF anisotropic (§4: one pass gave a 2:1 elongated highlight).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PassSet {
    X,
    Y,
    /// x lines, then y lines (the paper).
    #[default]
    Both,
}

/// How successive scan lines are linked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Direction {
    /// Alternate the cutting direction line by line (shortest links).
    #[default]
    ZigZag,
    /// Cut every line the same way (see [`Milling`]); retract and return between lines.
    OneWay,
}

/// Cutting sense for [`Direction::OneWay`], assuming a clockwise spindle (M3) and lines
/// stepping towards +y (x passes) or +x (y passes), i.e. uncut material on that side:
/// climb = cut towards +x on x passes and towards −y on y passes; conventional = opposite.
/// Ignored by zig-zag, which alternates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Milling {
    #[default]
    Climb,
    Conventional,
}

/// G-code dialect of the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dialect {
    #[default]
    Linuxcnc,
    Grbl,
    /// The paper's controller (§4).
    Mach3,
}

/// Units of the written program (G20 inch / G21 mm); glint works in mm internally.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GcodeUnits {
    #[default]
    Mm,
    Inch,
}

/// Raster toolpath parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PathParams {
    /// Spacing of tool positions along a scan line (paper: 0.001 in). The actual spacing is
    /// the largest value ≤ this that divides the panel exactly, so both edges are cut.
    pub step_along_mm: f64,
    /// Spacing of scan lines (paper: 0.001 in), same rounding.
    pub step_across_mm: f64,
    pub passes: PassSet,
    pub direction: Direction,
    pub milling: Milling,
    /// Tile the tile n×m times for a panel (the tile is periodic).
    pub repeat: [usize; 2],
    /// Optional z-level roughing before the finishing passes.
    pub roughing: Option<Roughing>,
}

impl Default for PathParams {
    fn default() -> Self {
        PathParams {
            step_along_mm: 0.0254,
            step_across_mm: 0.0254,
            passes: PassSet::Both,
            direction: Direction::ZigZag,
            milling: Milling::Climb,
            repeat: [1, 1],
            roughing: None,
        }
    }
}

/// Z-level roughing: x scan lines at `stepover_mm`, one level every `stepdown_mm`, never
/// closer than `stock_to_leave_mm` above the finishing drop-cutter surface.
#[derive(Debug, Clone, PartialEq)]
pub struct Roughing {
    pub stepdown_mm: f64,
    pub stock_to_leave_mm: f64,
    pub stepover_mm: f64,
}

/// What the machine and the stock allow; checked by [`check_safety`].
#[derive(Debug, Clone, PartialEq)]
pub struct MachineLimits {
    /// Travel in x, y, z (mm).
    pub envelope_mm: [f64; 3],
    pub max_feed_mm_min: f64,
    /// Lowest Z allowed, negative, in the G-code frame.
    pub floor_mm: f64,
    /// Stock thickness below Z = 0 (the stock top is at Z = 0, the design's highest point).
    pub stock_thickness_mm: f64,
}

/// G-code writer parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct GcodeParams {
    pub dialect: Dialect,
    pub units: GcodeUnits,
    pub feed_mm_min: f64,
    pub plunge_feed_mm_min: f64,
    /// Rapid rate, used only for time estimates.
    pub rapid_mm_min: f64,
    /// Axis acceleration for the trapezoidal time estimate.
    pub accel_mm_s2: f64,
    pub spindle_rpm: f64,
    pub coolant: bool,
    /// Retract height above Z = 0.
    pub safe_z_mm: f64,
    /// Collinear-merge tolerance (used when the toolpath is not reduced yet), and the path
    /// blending tolerance LinuxCNC is given (`G64 P`).
    pub tolerance_mm: f64,
    /// Write `G61` (no corner blending) instead of the dialect's blending mode.
    pub exact_stop: bool,
    pub header: Header,
}

/// Free text written into the program's header comment.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub project: String,
    pub tile: String,
    pub glint_version: String,
}

/// Errors of the machining stage.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MachiningError {
    #[error("cancelled")]
    Cancelled,
    /// A parameter or input is malformed (non-finite, non-positive, empty…).
    #[error("invalid {what}: {detail}")]
    Invalid { what: String, detail: String },
    /// A machine or tool limit would be violated; `limit` names it, the message has the values.
    #[error("{message}")]
    Safety { limit: String, message: String },
    #[error("writing failed: {0}")]
    Io(String),
    #[error("encoding failed: {0}")]
    Encode(String),
}

impl From<crate::types::Cancelled> for MachiningError {
    fn from(_: crate::types::Cancelled) -> Self {
        MachiningError::Cancelled
    }
}

pub(crate) fn invalid(what: &str, detail: impl Into<String>) -> MachiningError {
    MachiningError::Invalid {
        what: what.to_string(),
        detail: detail.into(),
    }
}

/// Number of intervals and the exact spacing (≤ `step`) that divides `len` so both ends are
/// sample points. Shared by the raster, the toolpath and the as-milled surface.
pub(crate) fn grid_spacing(len: f64, step: f64) -> (usize, f64) {
    let n = ((len / step) - 1e-9).ceil().max(1.0) as usize;
    (n, len / n as f64)
}

/// Basic validation of a facet field (sizes, finiteness).
pub(crate) fn check_facets(f: &crate::types::FacetField) -> Result<(), MachiningError> {
    let n = f.w.checked_mul(f.h).unwrap_or(0);
    if f.w == 0 || f.h == 0 || n == 0 {
        return Err(invalid("facet field", "it has no facets"));
    }
    if f.p.len() != n || f.q.len() != n || f.z_mm.len() != n {
        return Err(invalid(
            "facet field",
            format!(
                "{}×{} facets need {} slopes/heights, got p {}, q {}, z {}",
                f.w,
                f.h,
                n,
                f.p.len(),
                f.q.len(),
                f.z_mm.len()
            ),
        ));
    }
    if !(f.facet_size_mm.is_finite() && f.facet_size_mm > 0.0) {
        return Err(invalid(
            "facet field",
            format!("facet size {} mm must be positive", f.facet_size_mm),
        ));
    }
    if f.p
        .iter()
        .chain(&f.q)
        .chain(&f.z_mm)
        .any(|v| !v.is_finite())
    {
        return Err(invalid("facet field", "non-finite slope or height"));
    }
    Ok(())
}
