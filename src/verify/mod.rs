//! The virtual gonioreflectometer (paper §3.4, DESIGN.md "simulate").
//!
//! [`raytrace`] shoots a collimated beam at one periodic tile of the surface — the designed
//! facets or a height raster (designed or as-milled) — walking [`surfaces`] exactly, with
//! shadowing, masking and interreflection coming out of the geometry, and the base BRDF
//! sampled at every bounce by [`optics`]. [`detector`] bins the exiting light (the fidelity
//! grid and a rim beyond it, the wall, angle histograms). [`fidelity`] compares it with a
//! reference grid; [`sphere`] pictures a material in the target mappings (the lit sphere by simulation). [`bench`] has
//! stand-in surfaces. Pure: data in, data out.

pub mod bench;
pub mod detector;
pub mod exact_w1;
pub mod fidelity;
pub mod optics;
pub mod raytrace;
pub mod sphere;
pub mod surfaces;

pub use bench::{bench_random_tile, bench_throughput, rasterize_facets, BenchFigures};
pub use detector::{Exitant, Rim, SPECULAR_BIN_DEG};
pub use fidelity::{angle_plane_point, fidelity, reference_view, Fidelity, FidelityError};
pub use optics::conductor_fresnel;
pub use raytrace::{simulate, SimError, SimParams, SimResult, SimSurface};
