//! The project file as written: the serde/schemars types of `glint.toml`-style projects.
//!
//! These types are the single source of truth for three things: deserialisation, the JSON
//! Schema in `schemas/project.schema.json` (editors complete keys from it), and range
//! validation (the loader validates the file against that same schema, so an allowed range
//! is written exactly once, in a `#[schemars(range(...))]` attribute here).
//!
//! Every length is in the project's `units`; feeds are units per minute.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::design::target_spec::{BeyondLimit, TargetSpec};

/// A glint project: materials, targets, a machine and one or more tiles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
#[schemars(title = "glint project")]
pub struct ProjectFile {
    pub project: ProjectSection,
    /// Base materials by name.
    #[serde(default)]
    pub materials: BTreeMap<String, MaterialDef>,
    /// Desired highlights by name.
    pub targets: BTreeMap<String, TargetSpec>,
    /// Design-pipeline settings shared by all tiles.
    #[serde(default)]
    pub design: DesignSection,
    pub machine: MachineSection,
    /// A tool library; `machine.tool` names the one to use.
    #[serde(default)]
    pub tools: BTreeMap<String, ToolDef>,
    /// Defaults for every `[[tile]]`; each tile may override any of them.
    #[serde(default)]
    pub defaults: TileSettings,
    /// The tiles to build (at least one).
    #[schemars(length(min = 1, max = 256))]
    pub tile: Vec<TileSettings>,
    /// Lay tiles out on one stock, milled by one program (issue 14).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub panel: Option<PanelDef>,
}

/// A panel: tiles laid out on one stock and milled by one program, `panel.gcode`, that
/// retracts to safe Z, rapids and re-approaches between tiles. Give `grid` or `positions`.
/// Lengths are in the project's units, in the machine's XY frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PanelDef {
    /// Rows of tile names, read as on a page: the first row is the back of the panel
    /// (largest y), the last row sits on the origin; names run along +x. A tile may appear
    /// many times; `""` leaves a cell empty. Columns are as wide as their widest tile and
    /// rows as deep as their deepest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(length(min = 1, max = 64))]
    pub grid: Option<Vec<Vec<String>>>,
    /// Tiles placed by hand: each tile's corner (lowest x and y) relative to the origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(length(min = 1, max = 4096))]
    pub positions: Option<Vec<PlacementDef>>,
    /// Uncut stock between neighbouring tiles (grid), or the least allowed (positions). It
    /// must be at least the tool's cutting radius at the deepest cut, or milling one tile's
    /// edge would cut into its neighbour.
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 10000.0))]
    pub gap: f64,
    /// Corner (lowest x and y) of the panel in the machine's work frame.
    #[serde(default)]
    pub origin: [f64; 2],
}

/// One tile of a panel placed by hand.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlacementDef {
    /// Name of a `[[tile]]`.
    pub tile: String,
    /// Its corner (lowest x and y), relative to the panel's origin.
    pub at: [f64; 2],
}

/// Length unit of the project file.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Units {
    #[default]
    Mm,
    Inch,
}

impl Units {
    /// Millimetres per project unit.
    pub fn mm(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::Inch => 25.4,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ProjectSection {
    /// Project name: letters, digits, `-` and `_`; names the output folder.
    #[schemars(regex(pattern = r"^[A-Za-z0-9_-]{1,64}$"))]
    pub name: String,
    #[serde(default)]
    pub units: Units,
    /// Output folder, relative to the project file (default: `out/<name>` at the repository root).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output: Option<String>,
}

/// Base material (paper §3.1): its half-angle lobe drives deconvolution and simulation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MaterialDef {
    /// Width σ of the base BRDF's half-angle lobe, degrees: the standard deviation, per
    /// axis, of the half vector's tilt from the facet normal (a Beckmann distribution of
    /// micro-slopes with α = √2·σ). The reflected direction spreads by 2σ per axis, so a
    /// reflected spot's full width at half maximum is 2·2.355·σ. The paper's milled
    /// aluminium (§4): a laser spot 2 in wide at half maximum at 96 in, 0.02 rad of
    /// reflected direction, is σ ≈ 0.24° (the default). 0 = perfect mirror.
    #[serde(default = "d_lobe")]
    #[schemars(range(min = 0.0, max = 30.0))]
    pub lobe_width_deg: f64,
    /// Complex index of refraction (n, k) for the Fresnel term; aluminium by default.
    #[serde(default = "d_ior")]
    pub ior: [f64; 2],
    /// Linear RGB colour for previews.
    #[serde(default = "d_color")]
    pub base_color: [f64; 3],
    /// PBR roughness for previews.
    #[serde(default = "d_roughness")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub roughness: f64,
}

fn d_lobe() -> f64 {
    0.24
}
fn d_ior() -> [f64; 2] {
    [1.2, 7.0]
}
fn d_color() -> [f64; 3] {
    [0.91, 0.92, 0.92]
}
fn d_roughness() -> f64 {
    0.15
}

impl Default for MaterialDef {
    fn default() -> Self {
        MaterialDef {
            lobe_width_deg: d_lobe(),
            ior: d_ior(),
            base_color: d_color(),
            roughness: d_roughness(),
        }
    }
}

/// Settings of the design pipeline (DESIGN.md §2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DesignSection {
    /// Cells per side of the slope-space grid.
    #[serde(default = "d_grid")]
    #[schemars(range(min = 16, max = 1024))]
    pub grid: u32,
    /// Steepest facet tilt the tool can cut, degrees (paper: 65°).
    #[serde(default = "d_slope_limit")]
    #[schemars(range(min = 5.0, max = 80.0))]
    pub slope_limit_deg: f64,
    /// Target mass beyond the slope limit: `clip` (report the lost fraction) or `error`.
    #[serde(default)]
    pub beyond_limit: BeyondLimit,
    #[serde(default)]
    pub deconvolution: DeconvolutionDef,
    #[serde(default)]
    pub integration: IntegrationDef,
    #[serde(default)]
    pub simulation: SimulationDef,
    /// Deepest the designed surface may be, in mm whatever `project.units` says (issue 12;
    /// the paper milled 1–3 mm). The arrangement starts from as many smaller domes as it
    /// needs and the integration fits the heights within it exactly; a design whose
    /// steepest facet alone spans more fails here, saying the depth it needs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.001, max = 1000.0))]
    pub max_depth: Option<f64>,
    /// Arrange the facets knowing what the tool leaves at each edge (the flat strip its tip
    /// leaves in a V, the uncut foot of a wall). The report then compares with a tool-blind
    /// arrangement of the same samples, milled and simulated alike (`tool_aware.{on,off}`).
    #[serde(default = "d_true")]
    pub tool_aware: bool,
    /// The outer loop that corrects what is sampled by what the as-milled surface reflects
    /// (with `tool_aware` only).
    #[serde(default)]
    pub compensation: CompensationDef,
}

/// Compensation for what the tool leaves (issue 12): after the arrangement, the as-milled
/// surface is simulated, the distribution that was sampled is corrected by the ratio of
/// the target to what it reflected (a damped Lucy–Richardson step), and the design is
/// sampled, arranged, integrated, milled and simulated again. The iteration whose
/// as-milled exact W1 to the target is lowest is kept; the loop stops when an iteration
/// does not improve on the best or after `iterations`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CompensationDef {
    /// Corrected designs tried after the first (0 turns compensation off). Each costs an
    /// arrangement, a drop-cutter run, an as-milled surface and its simulation.
    #[serde(default = "d_compensation_iterations")]
    #[schemars(range(min = 0, max = 20))]
    pub iterations: u32,
}

fn d_compensation_iterations() -> u32 {
    1
}

impl Default for CompensationDef {
    fn default() -> Self {
        CompensationDef {
            iterations: d_compensation_iterations(),
        }
    }
}

fn d_true() -> bool {
    true
}

fn d_grid() -> u32 {
    256
}

impl Default for DesignSection {
    fn default() -> Self {
        DesignSection {
            grid: d_grid(),
            slope_limit_deg: d_slope_limit(),
            beyond_limit: BeyondLimit::default(),
            deconvolution: DeconvolutionDef::default(),
            integration: IntegrationDef::default(),
            simulation: SimulationDef::default(),
            max_depth: None,
            tool_aware: true,
            compensation: CompensationDef::default(),
        }
    }
}
fn d_slope_limit() -> f64 {
    65.0
}

/// Lucy–Richardson deconvolution (paper §3.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct DeconvolutionDef {
    #[serde(default = "d_deconv_iterations")]
    #[schemars(range(min = 0, max = 1000))]
    pub iterations: u32,
    /// Stop when the estimate changes by less than this (relative L1) in one iteration.
    #[serde(default = "d_deconv_tolerance")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tolerance: f64,
}

fn d_deconv_iterations() -> u32 {
    30
}
fn d_deconv_tolerance() -> f64 {
    1e-4
}

impl Default for DeconvolutionDef {
    fn default() -> Self {
        DeconvolutionDef {
            iterations: d_deconv_iterations(),
            tolerance: d_deconv_tolerance(),
        }
    }
}

/// How facet heights are solved (paper §3.3, eq. 5–6).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct IntegrationDef {
    #[serde(default)]
    pub method: IntegrateMethodDef,
}

/// The virtual gonioreflectometer (paper §3.4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulationDef {
    /// Rays traced per surface (designed and as-milled); 0 skips the simulation.
    #[serde(default = "d_rays")]
    #[schemars(range(min = 0, max = 1_000_000_000))]
    pub rays: u64,
    #[serde(default = "d_sim_seed")]
    pub seed: u64,
    #[serde(default = "d_bounces")]
    #[schemars(range(min = 1, max = 64))]
    pub max_bounces: u32,
    /// Direction towards the light as (azimuth, elevation) in degrees; (0, 90) = from above.
    #[serde(default = "d_light")]
    pub light_deg: [f64; 2],
    /// Distance of the wall the reflection is shown on (paper Fig. 5–6), project units.
    #[serde(default = "d_wall")]
    #[schemars(range(min = 1.0, max = 1.0e6))]
    pub wall_distance: f64,
    /// Half-angle of the cone around the specular direction counted as "central highlight".
    #[serde(default = "d_central")]
    #[schemars(range(min = 0.1, max = 20.0))]
    pub central_cone_deg: f64,
    /// Step of the as-milled surface raster, project units (0 = the machine's step along).
    #[serde(default)]
    #[schemars(range(min = 0.0, max = 10.0))]
    pub milled_step: f64,
}

fn d_rays() -> u64 {
    200_000
}
fn d_sim_seed() -> u64 {
    1
}
fn d_bounces() -> u32 {
    4
}
fn d_light() -> [f64; 2] {
    [0.0, 90.0]
}
fn d_wall() -> f64 {
    2438.4
}
fn d_central() -> f64 {
    2.0
}

impl Default for SimulationDef {
    fn default() -> Self {
        SimulationDef {
            rays: d_rays(),
            seed: d_sim_seed(),
            max_bounces: d_bounces(),
            light_deg: d_light(),
            wall_distance: d_wall(),
            central_cone_deg: d_central(),
            milled_step: 0.0,
        }
    }
}

/// G-code dialect.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum DialectDef {
    #[default]
    Linuxcnc,
    Grbl,
    Mach3,
}

/// Which scan-line passes to cut.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum PassesDef {
    X,
    Y,
    /// x scan lines, then y scan lines (the paper's two passes).
    #[default]
    Both,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum DirectionDef {
    #[default]
    ZigZag,
    OneWay,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum MillingDef {
    #[default]
    Climb,
    Conventional,
}

/// The milling machine and how to drive it (paper §4).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct MachineSection {
    #[serde(default)]
    pub dialect: DialectDef,
    /// Units of the G-code program (G20/G21); the project's units by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<Units>,
    /// Work envelope (x, y, z travel).
    pub envelope: [f64; 3],
    /// Cutting feed rate, units per minute.
    #[schemars(range(min = 0.001, max = 100000.0))]
    pub feed: f64,
    /// Plunge feed rate, units per minute (default: half the feed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.001, max = 100000.0))]
    pub plunge_feed: Option<f64>,
    /// Fastest feed the machine accepts, units per minute.
    #[serde(default = "d_max_feed")]
    #[schemars(range(min = 0.001, max = 100000.0))]
    pub max_feed: f64,
    /// Rapid traverse rate (for time estimates), units per minute (default: max_feed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.001, max = 100000.0))]
    pub rapid: Option<f64>,
    /// Axis acceleration, units per second² (for time estimates).
    #[serde(default = "d_accel")]
    #[schemars(range(min = 0.001, max = 100000.0))]
    pub acceleration: f64,
    #[serde(default = "d_spindle")]
    #[schemars(range(min = 0.0, max = 100000.0))]
    pub spindle_rpm: f64,
    #[serde(default)]
    pub coolant: bool,
    /// Retract height above the top of the surface.
    #[serde(default = "d_safe_z")]
    #[schemars(range(min = 0.0, max = 1000.0))]
    pub safe_z: f64,
    pub stock: StockDef,
    /// Lowest Z the tool may reach (negative, below the top of the surface).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(max = 0.0))]
    pub floor: Option<f64>,
    /// Distance between tool positions along a scan line.
    #[schemars(range(min = 0.0001, max = 100.0))]
    pub step_along: f64,
    /// Distance between scan lines.
    #[schemars(range(min = 0.0001, max = 100.0))]
    pub step_across: f64,
    #[serde(default)]
    pub passes: PassesDef,
    #[serde(default)]
    pub direction: DirectionDef,
    #[serde(default)]
    pub milling: MillingDef,
    /// Collinear moves are merged while every dropped point stays at most this far below
    /// the merged move (material left; a move never passes more than 0.25 µm under the
    /// drop-cutter surface). Also LinuxCNC's blending tolerance, `G64 P`.
    #[serde(default = "d_tolerance")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub tolerance: f64,
    /// Stop blending corners: the program says `G61` instead of the dialect's blending
    /// mode (LinuxCNC `G64 P<tolerance>`, Mach3's constant velocity `G64`).
    #[serde(default)]
    pub exact_stop: bool,
    /// The tool: a name in `[tools]`, or an inline table.
    pub tool: ToolRef,
    /// Optional z-level roughing before the finishing passes, for deep tiles.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughing: Option<RoughingDef>,
}

/// Z-level roughing: x scan lines at `stepover`, one level every `stepdown`, never closer
/// than `stock_to_leave` above the finished surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RoughingDef {
    #[schemars(range(min = 0.001, max = 100.0))]
    pub stepdown: f64,
    #[schemars(range(min = 0.0, max = 100.0))]
    pub stock_to_leave: f64,
    #[schemars(range(min = 0.001, max = 100.0))]
    pub stepover: f64,
}

fn d_max_feed() -> f64 {
    5000.0
}
fn d_accel() -> f64 {
    500.0
}
fn d_spindle() -> f64 {
    20000.0
}
fn d_safe_z() -> f64 {
    2.0
}
fn d_tolerance() -> f64 {
    0.0005
}

/// The stock block the tile is cut from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StockDef {
    /// Thickness of the stock below the top of the surface.
    #[schemars(range(min = 0.001, max = 10000.0))]
    pub thickness: f64,
}

/// A tool by library name or inline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum ToolRef {
    Named(String),
    Inline(ToolDef),
}

/// A cutting tool. Lengths in project units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ToolDef {
    /// V-bit / engraving cone with a small tip flat (paper: Dremel 125, ~38°).
    Cone {
        #[schemars(range(min = 5.0, max = 170.0))]
        included_angle_deg: f64,
        #[schemars(range(min = 0.0, max = 100.0))]
        tip_diameter: f64,
        #[schemars(range(min = 0.01, max = 1000.0))]
        flute_length: f64,
        /// Largest cutting diameter (the shank); default: the cone at its flute length.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        #[schemars(range(min = 0.01, max = 1000.0))]
        diameter: Option<f64>,
    },
    Ball {
        #[schemars(range(min = 0.01, max = 1000.0))]
        diameter: f64,
        #[schemars(range(min = 0.01, max = 1000.0))]
        flute_length: f64,
    },
    Flat {
        #[schemars(range(min = 0.01, max = 1000.0))]
        diameter: f64,
        #[schemars(range(min = 0.01, max = 1000.0))]
        flute_length: f64,
    },
}

/// Annealing weights and schedule (paper §3.3, eq. 2–4). Unset fields take glint's defaults.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArrangementDef {
    /// Valley weight w_V (paper: 1/2000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub w_v: Option<f64>,
    /// Weight w_T of the tool term with `[design] tool_aware`: the mis-cut width (facet
    /// units) the tool leaves at each edge, summed (default 0.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 10.0))]
    pub w_tool: Option<f64>,
    /// How much a unit of wall foot (the corner the tool cannot enter) weighs in the tool
    /// term against a unit of V strip (default 1.5: the foot's light lands far outside the
    /// target, the strip's in its centre).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 100.0))]
    pub w_wall: Option<f64>,
    /// Sweeps (w·h proposals each) per restart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1, max = 100000))]
    pub sweeps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0e6))]
    pub t_start: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0e6))]
    pub t_end: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0, max = 64))]
    pub restarts: Option<u32>,
    /// Finish with a greedy descent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polish: Option<bool>,
    /// Fraction of proposals that swap with a facet of similar slope.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.0, max = 1.0))]
    pub neighbour_bias: Option<f64>,
}

/// Sampling of the microfacet distribution (paper §3.3).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SamplingDef {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<SampleMethodDef>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0, max = 10000))]
    pub iterations: Option<u32>,
}

/// One `[[tile]]`, or the `[defaults]` every tile takes its unset keys from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TileSettings {
    /// Tile name (required in `[[tile]]`, not allowed in `[defaults]`): letters, digits, `-`
    /// and `_`; names the output folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(regex(pattern = r"^[A-Za-z0-9_-]{1,64}$"))]
    pub name: Option<String>,
    /// Name of a `[targets]` entry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
    /// Name of a `[materials]` entry (default: aluminium).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// Facets along x and y.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub facets: Option<[u32; 2]>,
    /// Edge length of one facet (give this or `tile_size`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.001, max = 1000.0))]
    pub facet_size: Option<f64>,
    /// Edge length of the tile along x; the facet size follows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 0.01, max = 10000.0))]
    pub tile_size: Option<f64>,
    /// Seed of sampling and annealing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampling: Option<SamplingDef>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arrangement: Option<ArrangementDef>,
    /// Mill the tile repeated n×m times as one panel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repeat: Option<[u32; 2]>,
    /// How many copies the glTF preview's tiling node shows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preview_tiling: Option<[u32; 2]>,
}

/// How facet heights are solved from the arranged slopes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum IntegrateMethodDef {
    /// Exact least squares of the edge-midpoint mismatch, by FFT.
    LeastSquares,
    /// The paper's Poisson equation (eq. 5–6).
    Poisson,
    /// Least squares refined to minimise the vertical wall area A_v directly (never worse
    /// than least squares in A_v).
    #[default]
    L1,
}

/// How the microfacet distribution is sampled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum SampleMethodDef {
    /// Capacity-constrained Voronoi: low-noise samples whose counts follow the mass.
    #[default]
    Ccvt,
    /// Independent draws from the distribution (the baseline).
    Importance,
    /// Plain weighted Lloyd relaxation (under-samples dense regions; for comparison).
    Lloyd,
}
