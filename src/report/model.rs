//! `report.json` as a type: [`TileReport`] is what the report stage serialises and what
//! `report.html` renders from, and its JSON Schema is `schemas/report.schema.json`
//! (`glint schema report`), so outside tools can rely on the report's shape. The keys of
//! DESIGN.md §4 are a contract: rename nothing here without the README and DESIGN.md.
//!
//! Serialisation goes through `serde_json::Value`, whose maps are sorted, so the file has
//! sorted keys whatever the field order here.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::design::target_spec::TargetSpec;
use crate::project::model::{DialectDef, SampleMethodDef};

/// One tile's report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "glint tile report")]
pub struct TileReport {
    pub glint_version: String,
    pub project: String,
    pub tile: String,
    /// Facets along x and y, `[w, h]`.
    pub facets: [usize; 2],
    pub facet_size_mm: f64,
    pub tile_size_mm: [f64; 2],
    pub arrangement: Arrangement,
    /// Facet centre heights, row-major `[y][x]`, mm.
    pub heights_mm: Vec<Vec<f64>>,
    pub metrics: Metrics,
    pub target: Target,
    pub deconvolution: Deconvolution,
    pub recenter: Recenter,
    pub sampling: Sampling,
    pub annealing: Annealing,
    pub toolpath: Toolpath,
    pub fidelity: FidelityPair,
    /// Tool-aware against tool-blind arrangement of the same samples (issue 12).
    pub tool_aware: ToolAware,
    /// The compensation loop (issue 12): the as-milled figures of every iteration it ran;
    /// `null` when it did not run (`tool_aware = false`, `compensation.iterations = 0` or
    /// no simulation).
    #[schemars(required, extend("type" = ["object", "null"]))]
    pub compensation: Option<Compensation>,
    /// The report's figures, beside report.json.
    pub images: Vec<Image>,
    /// The output digest of every stage the report was built from.
    pub stages: Vec<StageOutput>,
}

/// The annealed arrangement's slopes, row-major `[y][x]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Arrangement {
    pub p: Vec<Vec<f64>>,
    pub q: Vec<Vec<f64>>,
}

/// The arrangement's energy terms (paper eq. 1–4) and surface figures (paper Fig. 4), for
/// the annealed arrangement and, with `_random`, a random arrangement of the same samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Metrics {
    /// Slope mismatch along shared edges.
    #[serde(rename = "C")]
    pub c: f64,
    /// Row and column closure error.
    #[serde(rename = "I")]
    pub i: f64,
    /// Concave (valley) neighbour pairs.
    #[serde(rename = "V_count")]
    pub v_count: u64,
    /// Annealing energy (C + V)/(w·h)² + I/(w+h)⁴.
    #[serde(rename = "E")]
    pub e: f64,
    /// Valley weight.
    #[serde(rename = "w_V")]
    pub w_v: f64,
    /// Vertical wall area per unit tile area, facet units.
    #[serde(rename = "A_v")]
    pub a_v: f64,
    #[serde(rename = "A_v_random")]
    pub a_v_random: f64,
    #[serde(rename = "V_count_random")]
    pub v_count_random: u64,
    #[serde(rename = "C_random")]
    pub c_random: f64,
    #[serde(rename = "I_random")]
    pub i_random: f64,
    #[serde(rename = "E_random")]
    pub e_random: f64,
    /// Mean (p, q) over the facets.
    pub mean_slope: [f64; 2],
    pub max_slope_deg: f64,
    /// Highest to lowest point of the designed surface, mm.
    pub depth_mm: f64,
    /// Largest height jump at an edge, mm.
    pub max_step_mm: f64,
    /// Edges where the cross-section has a local minimum (pits the tip cannot enter).
    pub valley_edges: u64,
    pub valley_depth_mm: f64,
}

/// The target as built (paper §3.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub name: String,
    /// The `[targets.NAME]` table.
    pub spec: TargetSpec,
    pub grid: TargetGrid,
    /// Fraction of the target's mass beyond the slope limit that was dropped.
    pub clipped_fraction: f64,
    pub max_slope_deg: f64,
    /// For a measured (MERL) target: the diffuse floor and tail left out of its specular
    /// part (`null` for other targets).
    pub measured: Option<crate::design::target::MeasuredSplit>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetGrid {
    /// Cells per side.
    pub n: usize,
    /// The grid covers slopes `[-extent, extent]²`.
    pub extent_slope: f64,
}

/// Lucy–Richardson deconvolution with the base lobe (paper §3.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Deconvolution {
    pub lobe_width_deg: f64,
    /// The lobe was narrower than a grid cell, so the MFD is the target.
    pub identity: bool,
    pub iterations_run: u32,
    pub residual_l1: f64,
}

/// Recentring to zero mean slope (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Recenter {
    pub mean_slope_before: [f64; 2],
    /// The slope shift applied to the whole distribution: −mean_slope_before, in one step.
    pub correction: [f64; 2],
    pub mean_slope_after: [f64; 2],
    /// Fraction of the mass moved past the slope limit by the correction and dropped.
    pub dropped_fraction: f64,
    /// Steepest facet tilt the moved distribution reaches, degrees.
    pub max_slope_deg: f64,
    /// Tilt the panel by this to see the highlight as painted, degrees.
    pub panel_tilt_deg: f64,
    /// Azimuth (from +x) the tilted panel's normal leans towards, degrees.
    pub panel_tilt_azimuth_deg: f64,
    /// How far the highlight appears moved from where it was painted, degrees.
    pub highlight_shift_deg: f64,
    /// The paper's measure: tilt of the mass-weighted mean normal, before.
    pub mean_normal_tilt_deg: f64,
    /// Deviation from the paper's line-integral condition, after.
    pub line_integral_deviation: f64,
}

/// Sampling of the MFD (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Sampling {
    pub method: SampleMethodDef,
    pub n: usize,
    pub mean_correction: [f64; 2],
    /// Sliced W1 between the samples and the MFD, slope units.
    pub sliced_w1_to_mfd: f64,
}

/// Simulated annealing of the arrangement (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Annealing {
    pub proposals: u64,
    pub accepted: u64,
    /// Largest relative drift of the incremental energy from a full recomputation.
    pub max_rel_drift: f64,
    /// `[proposals, temperature, energy]` points of the winning run.
    pub trace: Vec<(u64, f64, f64)>,
}

/// The G-code program (paper §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Toolpath {
    pub tool: Tool,
    pub dialect: DialectDef,
    pub lines_per_pass: Vec<u64>,
    pub lines_total: u64,
    pub minutes_per_pass: Vec<f64>,
    pub estimated_minutes: f64,
    pub path_length_mm: f64,
    /// Facets steeper than the tool's flank can cut.
    pub steep_facet_count: usize,
}

/// The cutting tool, in mm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Tool {
    Cone {
        included_angle_deg: f64,
        tip_diameter_mm: f64,
        flute_length_mm: f64,
    },
    /// `tip_diameter_mm` is the diameter (the tip is the whole ball).
    Ball {
        diameter_mm: f64,
        tip_diameter_mm: f64,
        flute_length_mm: f64,
    },
    /// `tip_diameter_mm` is the diameter.
    Flat {
        diameter_mm: f64,
        tip_diameter_mm: f64,
        flute_length_mm: f64,
    },
}

impl Tool {
    pub fn kind(&self) -> &'static str {
        match self {
            Tool::Cone { .. } => "cone",
            Tool::Ball { .. } => "ball",
            Tool::Flat { .. } => "flat",
        }
    }

    pub fn tip_diameter_mm(&self) -> f64 {
        match *self {
            Tool::Cone {
                tip_diameter_mm, ..
            }
            | Tool::Ball {
                tip_diameter_mm, ..
            }
            | Tool::Flat {
                tip_diameter_mm, ..
            } => tip_diameter_mm,
        }
    }
}

/// The simulated reflection of the designed and of the as-milled surface (`null` when the
/// simulation was skipped, `rays = 0`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FidelityPair {
    #[schemars(required)]
    pub designed: Option<Fidelity>,
    #[schemars(required)]
    pub milled: Option<Fidelity>,
}

/// The same samples arranged with (`on`) and without (`off`) the tool term, each
/// integrated, milled and simulated alike (`on` is `null` when `[design] tool_aware =
/// false`: the tile's own result is then the tool-blind one, `off`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ToolAware {
    /// `[design] tool_aware`.
    pub enabled: bool,
    // schemars inlines `Variant` here as `"type": "object"` without the `null` that
    // `tool_aware = false` writes for `on`: name both types.
    #[schemars(required, extend("type" = ["object", "null"]))]
    pub on: Option<Variant>,
    #[schemars(required, extend("type" = ["object", "null"]))]
    pub off: Option<Variant>,
}

/// What the compensation loop did: iteration 0 is the design before any correction, each
/// later one sampled the previous kept iteration's distribution corrected by what its
/// as-milled surface reflected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Compensation {
    /// What the iterations are compared by (lower is better).
    pub criterion: String,
    /// Corrected iterations run after iteration 0.
    pub iterations_run: u32,
    /// The iteration the tile's outputs come from.
    pub chosen: u32,
    /// Per iteration, from 0: its as-milled figures against the reference.
    pub as_milled: Vec<CompensationStep>,
}

/// One compensation iteration's as-milled figures (the fields of `fidelity.milled`), and
/// its designed surface's quality per facet, which a kept iteration may not lose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CompensationStep {
    pub w1_exact_deg: f64,
    pub central_excess: f64,
    /// The designed surface's `metrics.A_v`.
    #[serde(rename = "A_v")]
    pub a_v: f64,
    /// The designed arrangement's `metrics.V_count`.
    #[serde(rename = "V_count")]
    pub v_count: u64,
}

/// One arrangement's result: the fidelity fields of `fidelity`, and what milling it costs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    #[schemars(required)]
    pub designed: Option<Fidelity>,
    #[schemars(required)]
    pub milled: Option<Fidelity>,
    /// Top − bottom of the designed surface, mm.
    pub depth_mm: f64,
    /// Estimated milling time of the G-code, minutes.
    pub minutes: f64,
    #[serde(rename = "A_v")]
    pub a_v: f64,
    #[serde(rename = "V_count")]
    pub v_count: u64,
    /// Mis-cut width the tool leaves, summed over the edges (facet units; the energy's T,
    /// measured with the tool whether or not the arrangement knew it).
    pub tool_miscut: f64,
    /// The wall feet's part of `tool_miscut` (the rest is V strips); the tool-aware energy
    /// counts it `w_wall` times.
    pub tool_wall_foot: f64,
    /// Domes per side: of the ordered start, or, under `max_depth`, of the k×k blocks
    /// annealed as tiles of their own when those fitted with less wall (a block is one dome).
    pub domes: u32,
    /// Under `max_depth`, which depth-bounded arrangement was kept: the whole tile
    /// annealed from `domes`² ordered domes, or `domes`² blocks annealed as tiles of their
    /// own. `null` without `max_depth`.
    pub depth_start: Option<DepthStart>,
}

/// The kinds of depth-bounded arrangement (`tool_aware.*.depth_start`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum DepthStart {
    Domes,
    Blocks,
}

/// How close a simulated reflection is to the reference (paper §3.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Fidelity {
    /// Sliced Wasserstein-1 distance to the reference, degrees of reflection angle (a lower
    /// bound: a pure shift reads 2/π of itself).
    pub w1_deg: f64,
    /// Sliced W1 to the user's target moved by the recentring correction, degrees.
    #[schemars(required)]
    pub w1_to_target_deg: Option<f64>,
    /// Exact Wasserstein-1 distance to the reference, degrees, between the distributions
    /// coarsened to 16² blocks plus the rim (light beyond the grid), by min-cost flow.
    pub w1_exact_deg: f64,
    /// Σ |a − b| of the normalised distributions over the grid and the rim (0 = identical,
    /// 2 = disjoint); light that left the grid counts against the reference.
    pub l1: f64,
    /// The L1 two runs of the same surface with different seeds show (odd vs even ray
    /// blocks, scaled to the full ray count); `null` with fewer than two ray blocks.
    pub l1_noise_floor: Option<f64>,
    /// Fraction of the reflected energy that left beyond the fidelity grid.
    pub outside_fraction: f64,
    /// Fraction of reflected energy in the central cone around the specular direction.
    pub central_energy: f64,
    /// The reference's energy fraction in the same cone.
    pub reference_central_energy: f64,
    /// `central_energy − reference_central_energy`: the central highlight nobody asked for.
    pub central_excess: f64,
    /// Fraction of the reference a tilted light cannot show (0 for light from above).
    pub reference_dropped: f64,
    /// Energy per ray shadowed or masked by the base lobe's micro-geometry.
    pub masked: f64,
    /// Energy per ray still trapped after the last bounce.
    pub truncated: f64,
    /// Fraction of reflected energy inside the reference's support.
    pub support_energy: f64,
    pub multi_bounce_fraction: f64,
    pub reflected: f64,
    pub absorbed: f64,
    pub rays: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Image {
    pub file: String,
    pub title: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StageOutput {
    pub stage: String,
    /// blake3 of the stage's output, hex.
    pub output: String,
    /// For a stage that makes a distribution, its W1 to the target, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w1_to_target_deg: Option<f64>,
}

impl TileReport {
    /// The pretty-printed JSON of report.json: sorted keys, a final newline.
    pub fn to_json(&self) -> String {
        let value = serde_json::to_value(self).expect("the report serialises");
        let mut text = serde_json::to_string_pretty(&value).expect("the report serialises");
        text.push('\n');
        text
    }

    /// Key figures for status lines and the index page (also read back from an earlier
    /// build's report.json for tiles a build did not select).
    pub fn key_figures(&self) -> std::collections::BTreeMap<String, f64> {
        let mut f = std::collections::BTreeMap::new();
        f.insert("A_v".to_string(), self.metrics.a_v);
        f.insert("valleys".to_string(), self.metrics.v_count as f64);
        if let Some(d) = &self.fidelity.designed {
            f.insert("W1_deg".to_string(), d.w1_deg);
        }
        f.insert("minutes".to_string(), self.toolpath.estimated_minutes);
        f
    }
}

/// The JSON Schema of report.json (draft-07, like the project file's).
pub fn schema() -> serde_json::Value {
    let generator = schemars::generate::SchemaSettings::draft07().into_generator();
    let root = generator.into_root_schema_for::<TileReport>();
    serde_json::to_value(root).expect("schema serialises")
}

/// The schema as the text committed in `schemas/report.schema.json`.
pub fn schema_text() -> String {
    let mut s = serde_json::to_string_pretty(&schema()).expect("schema serialises");
    s.push('\n');
    s
}
