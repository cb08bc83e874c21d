//! glint: compiles a reflectance design into a millable microfacet surface.
//!
//! See ARCHITECTURE.md for the map. The pipeline, in order: [`design`] (targets →
//! facet heights), [`machining`] (toolpaths, G-code, as-milled surface), [`preview`] (glTF,
//! images), [`verify`] (virtual gonioreflectometer), [`report`]. [`engine`] runs them as
//! content-addressed stages wired in [`pipeline`]; [`project`] reads the project file;
//! [`build`] and [`watch`] are the I/O edge the CLI calls.

pub mod bench;
pub mod build;
pub mod design;
pub mod engine;
pub mod machining;
pub mod pipeline;
pub mod preview;
pub mod progress;
pub mod project;
pub mod report;
pub mod serve;
pub mod target_w1;
pub mod template;
pub mod transport;
pub mod types;
pub mod verify;
pub mod watch;

/// glint's version, written into G-code headers and glTF assets.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
