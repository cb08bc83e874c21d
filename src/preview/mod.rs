//! Previews: a glTF binary of the designed tile (DESIGN.md §2 "preview") and the
//! deterministic PNG figures the report embeds (DESIGN.md §2 "report", §4).
//!
//! Everything here is pure: data in, bytes out. Byte-identical output for identical input
//! is part of the contract, because the build engine keys downstream stages on output
//! digests (DESIGN.md §3, early cutoff).

pub mod colormap;
pub mod draw;
pub mod glb;
pub mod images;

pub use glb::{glb, GlbOptions};
pub use images::{
    arrangement_png, difference_png, distribution_png, heights_png, raster_png, trace_png,
    wall_png, ScaledPng,
};

/// Why a preview could not be made. Bad input is reported, never panicked on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PreviewError {
    /// A dimension (grid size, facet count, pixel size, …) is zero or absurdly large.
    #[error("{what}: size {value} is out of range")]
    BadSize { what: &'static str, value: usize },
    /// An array's length does not match the dimensions that describe it.
    #[error("{what}: expected {expected} values, got {got}")]
    LengthMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A value that must be finite (and sometimes positive) is not.
    #[error("{what}: value {value} is not allowed")]
    BadValue { what: &'static str, value: f64 },
    /// Two grids that must share a layout do not.
    #[error("grids differ: {0}")]
    GridMismatch(String),
    /// The PNG encoder failed (cannot happen for in-memory output of valid sizes).
    #[error("png encoding failed: {0}")]
    Png(String),
    /// The glTF document could not be built or serialised.
    #[error("glTF encoding failed: {0}")]
    Gltf(String),
    /// The writer a file was streamed to failed (a full disk).
    #[error("writing failed: {0}")]
    Io(String),
}

/// Largest image side we agree to draw: keeps a typo in a pixel size from allocating GiBs.
pub const MAX_SIDE: usize = 16384;

pub(crate) fn check_finite(what: &'static str, v: f64) -> Result<(), PreviewError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(PreviewError::BadValue { what, value: v })
    }
}

pub(crate) fn check_side(what: &'static str, v: usize) -> Result<(), PreviewError> {
    if v == 0 || v > MAX_SIDE {
        Err(PreviewError::BadSize { what, value: v })
    } else {
        Ok(())
    }
}
