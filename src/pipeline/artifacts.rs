//! The artifacts the pipeline adds around the core's results: what a stage stores when it
//! keeps more than one core value, or output files.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::design::{arrange, integrate};
use crate::engine::Blob;
use crate::machining;
use crate::types::{FacetField, SlopeField};
use crate::verify;

/// The annealed arrangement and, as the paper's reference, a random one of the same samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Arranged {
    pub annealed: arrange::Annealed,
    pub random: SlopeField,
    pub random_energies: arrange::Energies,
    pub weights: arrange::Weights,
    /// Domes per side of the ordered start (more than 1 to meet `max_depth`).
    pub domes: u32,
}

/// Heights of the annealed arrangement, plus the random arrangement's for reference.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Integrated {
    pub facets: FacetField,
    pub metrics: integrate::SurfaceMetrics,
    pub random_metrics: integrate::SurfaceMetrics,
}

/// Exports of the designed surface for other CAM tools (the files are blobs in the store).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SurfaceOut {
    pub nx: usize,
    pub ny: usize,
    pub step_mm: [f64; 2],
    pub stl: Blob,
    pub height_png16: Blob,
}

/// The G-code program (a blob in the store, streamed as it was written) and its
/// statistics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GcodeOut {
    pub gcode: Blob,
    pub stats: machining::gcode::GcodeStats,
    /// Facets steeper than the tool's flank can cut.
    pub steep_facets: usize,
}

/// A simulation and its comparison with the reference (`None` when `rays = 0`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimOut {
    pub result: Option<verify::raytrace::SimResult>,
    pub fidelity: Option<verify::fidelity::Fidelity>,
}

/// Named files for the output folder (blobs in the store), with the report's figure list.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Files {
    pub files: Vec<(String, Blob)>,
    pub figures: Vec<crate::report::Figure>,
    /// Value ranges of the images (for captions), by file name.
    pub ranges: BTreeMap<String, [f64; 2]>,
}

/// report.json, report.html, the figures for status lines and the warnings for the
/// human output (stored with the report, so a fresh build warns again).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReportOut {
    /// report.json, report.html and the tool-blind figure, as blobs in the store.
    pub files: Vec<(String, Blob)>,
    pub figures: BTreeMap<String, f64>,
    pub warnings: Vec<String>,
}
