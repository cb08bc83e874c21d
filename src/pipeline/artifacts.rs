//! The artifacts the pipeline adds around the core's results: what a stage stores when it
//! keeps more than one core value, or output files.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::design::{arrange, integrate};
use crate::engine::blob::BlobBytes;
use crate::engine::{Artifact, Blob, Stage, StageError};
use crate::machining;
use crate::types::{FacetField, HeightView, SlopeField};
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
    /// Under `max_depth`: the depth-bounded candidate kept (domes or blocks).
    pub depth_candidate: Option<arrange::Candidate>,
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

/// The drop-cutter's toolpath: the metadata, and the lines as a blob in the layout of
/// [`machining::stream`] (versioned, little-endian), written a band of lines at a time.
/// Readers map it ([`MappedToolpath`]), so no stage holds the toolpath whole (issue 14).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToolpathOut {
    pub meta: machining::ToolpathMeta,
    pub lines: Blob,
}

/// The lines of a [`ToolpathOut`] read in place: the mapped blob viewed as words, or a
/// decoded copy where the bytes cannot be viewed so (not mapped and misaligned, or a
/// big-endian machine), indexed once.
pub struct MappedToolpath {
    out: std::sync::Arc<ToolpathOut>,
    bytes: BlobBytes,
    decoded: Option<Vec<u64>>,
    index: machining::stream::LineIndex,
}

impl MappedToolpath {
    /// Index the blob's lines; an error when they are not the stream `out.meta` describes.
    pub fn new(out: std::sync::Arc<ToolpathOut>, bytes: BlobBytes) -> Result<Self, String> {
        let words = machining::stream::stream_words(bytes.bytes())
            .ok_or_else(|| "the toolpath blob is not whole words".to_string())?;
        let decoded = match words {
            std::borrow::Cow::Borrowed(_) => None,
            std::borrow::Cow::Owned(v) => Some(v),
        };
        let index = {
            let words = match &decoded {
                Some(v) => &v[..],
                None => bytemuck::cast_slice(bytes.bytes()),
            };
            machining::stream::LineIndex::new(&out.meta, words).map_err(|e| e.to_string())?
        };
        Ok(MappedToolpath {
            out,
            bytes,
            decoded,
            index,
        })
    }

    /// The toolpath as the core reads it.
    pub fn view(&self) -> machining::ToolpathView<'_> {
        let words: &[u64] = match &self.decoded {
            Some(v) => v,
            None => bytemuck::cast_slice(self.bytes.bytes()),
        };
        machining::ToolpathView::new(&self.out.meta, words, &self.index)
    }

    /// Whether the lines are read through a memory map (not a copy).
    pub fn is_mapped(&self) -> bool {
        self.bytes.is_mapped() && self.decoded.is_none()
    }
}

/// Read a `dropcutter` artifact's toolpath in place.
pub fn mapped_toolpath<S: Stage<Output = ToolpathOut>>(
    a: &Artifact<S>,
) -> Result<MappedToolpath, StageError> {
    let out = a.value()?;
    let bytes = a.blob(&out.lines)?;
    MappedToolpath::new(out, bytes).map_err(StageError::Failed)
}

/// The as-milled raster (one period, DESIGN.md "surface, toolpath"): its grid, and its
/// samples as a blob of little-endian f32, row-major (`z[j·nx + i]` at (i·dx, j·dy)), the
/// bytes of `export-sim`'s `milled.f32`. The stage writes it a band of rows at a time and
/// readers map it ([`MilledHeights`]), so no stage holds the raster whole (issue 14).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MilledOut {
    pub nx: usize,
    pub ny: usize,
    pub dx_mm: f64,
    pub dy_mm: f64,
    pub heights: Blob,
}

/// The samples of a [`MilledOut`] read in place: the mapped blob viewed as `f32`s, or a
/// decoded copy where the bytes cannot be viewed so (not mapped and misaligned, or a
/// big-endian machine).
pub struct MilledHeights {
    grid: (usize, usize, f64, f64),
    bytes: BlobBytes,
    decoded: Option<Vec<f32>>,
}

impl MilledHeights {
    /// Wrap the blob's bytes; an error when their length is not nx·ny samples.
    pub fn new(out: &MilledOut, bytes: BlobBytes) -> Result<Self, String> {
        let n = out.nx.checked_mul(out.ny).and_then(|n| n.checked_mul(4));
        if n != Some(bytes.bytes().len()) {
            return Err(format!(
                "the as-milled raster holds {} bytes, not {}×{} samples",
                bytes.bytes().len(),
                out.nx,
                out.ny
            ));
        }
        let viewable = cfg!(target_endian = "little")
            && bytemuck::try_cast_slice::<u8, f32>(bytes.bytes()).is_ok();
        let decoded = (!viewable).then(|| {
            bytes
                .bytes()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect()
        });
        Ok(MilledHeights {
            grid: (out.nx, out.ny, out.dx_mm, out.dy_mm),
            bytes,
            decoded,
        })
    }

    /// The raster as the core reads it.
    pub fn view(&self) -> HeightView<'_> {
        let z_mm: &[f32] = match &self.decoded {
            Some(v) => v,
            None => bytemuck::cast_slice(self.bytes.bytes()),
        };
        let (nx, ny, dx_mm, dy_mm) = self.grid;
        HeightView {
            nx,
            ny,
            dx_mm,
            dy_mm,
            z_mm,
        }
    }

    /// Whether the samples are read through a memory map (not a copy).
    pub fn is_mapped(&self) -> bool {
        self.bytes.is_mapped() && self.decoded.is_none()
    }

    /// The blob's bytes (little-endian f32, row-major).
    pub fn bytes(&self) -> &[u8] {
        self.bytes.bytes()
    }
}

/// Read a `milled` artifact's raster in place: its grid and its mapped samples.
pub fn milled_heights<S: Stage<Output = MilledOut>>(
    a: &Artifact<S>,
) -> Result<MilledHeights, StageError> {
    let out = a.value()?;
    MilledHeights::new(&out, a.blob(&out.heights)?).map_err(StageError::Failed)
}
