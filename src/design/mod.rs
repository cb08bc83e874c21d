//! The reflectance design core (paper §3): from a desired highlight to facet heights.
//! Pure: data in, data out; no file or terminal I/O.
//!
//! target → deconvolve → recenter → sample → arrange → integrate, and `compensate`: the
//! sampled distribution corrected by what the as-milled surface reflected (issue 12)

pub mod arrange;
#[cfg(test)]
mod asymmetric;
pub mod compensate;
pub mod deconvolve;
pub mod integrate;
pub mod ramp_walls;
pub mod recenter;
pub mod sample;
pub mod target;
pub mod target_spec;
