//! The machining stages (paper §4): the designed surface as exports, the drop-cutter
//! toolpath, the G-code program and the as-milled surface.

use serde::Serialize;

use super::failed;
use crate::engine::blob::write_failed;
use crate::engine::{Stage, StageCtx, StageError};
use crate::inputs;
use crate::machining::{self, MachiningError};
use crate::pipeline::artifacts::{mapped_toolpath, GcodeOut, MilledOut, SurfaceOut, ToolpathOut};
use crate::pipeline::context::{FromTile, MilledRaster, TileContext};
use crate::pipeline::stages::design::IntegrateStage;
use crate::project::model::{
    DialectDef, DirectionDef, MillingDef, PassesDef, RoughingDef, StockDef, ToolDef, Units,
};
use crate::project::Sourced;

fn machining_failed(e: MachiningError) -> StageError {
    match e {
        MachiningError::Cancelled => StageError::Cancelled,
        e => failed(e),
    }
}

/// Samples of the as-milled raster computed and written per band (1 M samples, 4 MiB):
/// enough rows for both cores, a bounded buffer whatever the raster's size.
const MILLED_BAND_SAMPLES: usize = 1 << 20;

/// Tool positions of the drop-cutter computed and written per band (1 M positions: a few
/// hundred scan lines at 300×300, both cores busy, a bounded buffer of reduced lines).
const DROP_BAND_POSITIONS: usize = 1 << 20;

/// The designed surface as a binary STL and a 16-bit height PNG at the machine step.
pub struct SurfaceStage;

#[derive(Serialize)]
pub struct SurfaceParams {
    #[serde(flatten)]
    pub step_along: Sourced<f64>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
    #[serde(flatten)]
    pub repeat: Sourced<[usize; 2]>,
}

impl FromTile for SurfaceParams {
    fn from_tile(cx: &TileContext) -> Self {
        SurfaceParams {
            step_along: cx.machine_key("step_along", |m| &m.step_along),
            units: cx.units(),
            repeat: cx.tile.repeat.clone(),
        }
    }
}

inputs! {
    pub struct SurfaceIn { integrate: IntegrateStage }
}

impl Stage for SurfaceStage {
    const NAME: &'static str = "surface";
    // 2: the STL and PNG are blobs streamed into the store (issue 14), same bytes.
    // 3: the PNG is encoded row by row from the facets, in IDAT chunks of 1 MiB instead of
    //    one (issue 14): same image, same zlib stream, other chunking.
    const VERSION: u32 = 3;
    type Params = SurfaceParams;
    type Inputs<'a> = SurfaceIn<'a>;
    type Output = SurfaceOut;
    fn run(p: &SurfaceParams, i: &SurfaceIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        let f = &i.integrate.value()?.facets;
        let step = *p.step_along * p.units.mm();
        // The raster is never whole: the PNG encoder asks the facets for one row at a time.
        let grid = machining::surface::surface_grid(f, step, *p.repeat).map_err(failed)?;
        let (stl, _) = ctx.blob(|w| machining::export::write_stl(f, w).map_err(failed))?;
        let (height_png16, ()) = ctx.blob(|w| {
            machining::export::write_heightmap_png16_rows(
                grid.nx,
                grid.ny,
                |j, row| grid.row(j, row),
                w,
            )
            .map_err(failed)
        })?;
        Ok(SurfaceOut {
            nx: grid.nx,
            ny: grid.ny,
            step_mm: [grid.dx_mm, grid.dy_mm],
            stl,
            height_png16,
        })
    }
}

/// Tool positions by exact drop-cutter against the facets, reduced to the moves that
/// matter (paper §4).
pub struct DropCutterStage;

#[derive(Serialize)]
pub struct DropCutterParams {
    #[serde(flatten)]
    pub tool: Sourced<ToolDef>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
    #[serde(flatten)]
    pub step_along: Sourced<f64>,
    #[serde(flatten)]
    pub step_across: Sourced<f64>,
    #[serde(flatten)]
    pub passes: Sourced<PassesDef>,
    #[serde(flatten)]
    pub direction: Sourced<DirectionDef>,
    #[serde(flatten)]
    pub milling: Sourced<MillingDef>,
    #[serde(flatten)]
    pub tolerance: Sourced<f64>,
    #[serde(flatten)]
    pub roughing: Sourced<Option<RoughingDef>>,
    #[serde(flatten)]
    pub repeat: Sourced<[usize; 2]>,
}

impl FromTile for DropCutterParams {
    fn from_tile(cx: &TileContext) -> Self {
        DropCutterParams {
            tool: cx.tool(),
            units: cx.units(),
            step_along: cx.machine_key("step_along", |m| &m.step_along),
            step_across: cx.machine_key("step_across", |m| &m.step_across),
            passes: cx.machine_key("passes", |m| &m.passes),
            direction: cx.machine_key("direction", |m| &m.direction),
            milling: cx.machine_key("milling", |m| &m.milling),
            tolerance: cx.machine_key("tolerance", |m| &m.tolerance),
            roughing: cx.machine_key("roughing", |m| &m.roughing),
            repeat: cx.tile.repeat.clone(),
        }
    }
}

impl DropCutterParams {
    pub(crate) fn path_params(&self) -> machining::PathParams {
        let mm = self.units.mm();
        machining::PathParams {
            step_along_mm: *self.step_along * mm,
            step_across_mm: *self.step_across * mm,
            passes: (*self.passes).into(),
            direction: (*self.direction).into(),
            milling: (*self.milling).into(),
            repeat: *self.repeat,
            roughing: self.roughing.as_ref().map(|r| r.to_roughing(mm)),
        }
    }
}

inputs! {
    pub struct DropCutterIn { integrate: IntegrateStage }
}

impl Stage for DropCutterStage {
    const NAME: &'static str = "dropcutter";
    // 3: the lines are a blob (`machining::stream`, layout 1) written a band of lines at a
    //    time, the output only their metadata (issue 14); same lines.
    // 4: edge distances by √(u² + e²) instead of `hypot` (speed): the same lines to an ulp.
    const VERSION: u32 = 4;
    const LONG: bool = true;
    type Params = DropCutterParams;
    type Inputs<'a> = DropCutterIn<'a>;
    type Output = ToolpathOut;
    fn run(
        p: &DropCutterParams,
        i: &DropCutterIn,
        ctx: &StageCtx,
    ) -> Result<Self::Output, StageError> {
        let f = &i.integrate.value()?.facets;
        let mm = p.units.mm();
        let tool = p.tool.to_tool(mm);
        let plan = machining::DropPlan::new(f, &tool, &p.path_params(), Some(*p.tolerance * mm))
            .map_err(machining_failed)?;
        // Streamed into the store a band at a time: the toolpath never exists whole here.
        let band = plan.band_lines(DROP_BAND_POSITIONS);
        let (lines, ()) =
            ctx.blob(|w| plan.write(band, ctx.progress, w).map_err(machining_failed))?;
        Ok(ToolpathOut {
            meta: plan.meta().clone(),
            lines,
        })
    }
}

/// The G-code program: the machine's drive settings and limits applied to the toolpath.
/// It reads neither the raster steps nor the passes: those reach it through the toolpath.
pub struct ToolpathStage;

#[derive(Serialize)]
pub struct ToolpathParams {
    #[serde(flatten)]
    pub dialect: Sourced<DialectDef>,
    /// Units of the program; the project's when unset.
    #[serde(flatten)]
    pub program_units: Sourced<Option<Units>>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
    #[serde(flatten)]
    pub envelope: Sourced<[f64; 3]>,
    #[serde(flatten)]
    pub feed: Sourced<f64>,
    #[serde(flatten)]
    pub plunge_feed: Sourced<Option<f64>>,
    #[serde(flatten)]
    pub max_feed: Sourced<f64>,
    #[serde(flatten)]
    pub rapid: Sourced<Option<f64>>,
    #[serde(flatten)]
    pub acceleration: Sourced<f64>,
    #[serde(flatten)]
    pub spindle_rpm: Sourced<f64>,
    #[serde(flatten)]
    pub coolant: Sourced<bool>,
    #[serde(flatten)]
    pub safe_z: Sourced<f64>,
    #[serde(flatten)]
    pub stock: Sourced<StockDef>,
    #[serde(flatten)]
    pub floor: Sourced<Option<f64>>,
    #[serde(flatten)]
    pub tolerance: Sourced<f64>,
    #[serde(flatten)]
    pub exact_stop: Sourced<bool>,
    #[serde(flatten)]
    pub tool: Sourced<ToolDef>,
    /// Project and tile names and glint's version go into the program's header.
    #[serde(flatten)]
    pub project_name: Sourced<String>,
    #[serde(flatten)]
    pub tile_name: Sourced<String>,
    #[serde(flatten)]
    pub glint_version: Sourced<String>,
}

impl FromTile for ToolpathParams {
    fn from_tile(cx: &TileContext) -> Self {
        ToolpathParams {
            dialect: cx.machine_key("dialect", |m| &m.dialect),
            program_units: cx.machine_key("units", |m| &m.units),
            units: cx.units(),
            envelope: cx.machine_key("envelope", |m| &m.envelope),
            feed: cx.machine_key("feed", |m| &m.feed),
            plunge_feed: cx.machine_key("plunge_feed", |m| &m.plunge_feed),
            max_feed: cx.machine_key("max_feed", |m| &m.max_feed),
            rapid: cx.machine_key("rapid", |m| &m.rapid),
            acceleration: cx.machine_key("acceleration", |m| &m.acceleration),
            spindle_rpm: cx.machine_key("spindle_rpm", |m| &m.spindle_rpm),
            coolant: cx.machine_key("coolant", |m| &m.coolant),
            safe_z: cx.machine_key("safe_z", |m| &m.safe_z),
            stock: cx.machine_key("stock", |m| &m.stock),
            floor: cx.machine_key("floor", |m| &m.floor),
            tolerance: cx.machine_key("tolerance", |m| &m.tolerance),
            exact_stop: cx.machine_key("exact_stop", |m| &m.exact_stop),
            tool: cx.tool(),
            project_name: cx.project_name(),
            tile_name: cx.tile_name(),
            glint_version: cx.glint_version(),
        }
    }
}

impl ToolpathParams {
    pub(crate) fn gcode_params(&self) -> machining::GcodeParams {
        let mm = self.units.mm();
        let feed = *self.feed;
        machining::GcodeParams {
            dialect: (*self.dialect).into(),
            units: self.program_units.unwrap_or(*self.units).into(),
            feed_mm_min: feed * mm,
            plunge_feed_mm_min: self.plunge_feed.unwrap_or(feed / 2.0) * mm,
            rapid_mm_min: self.rapid.unwrap_or(*self.max_feed) * mm,
            accel_mm_s2: *self.acceleration * mm,
            spindle_rpm: *self.spindle_rpm,
            coolant: *self.coolant,
            safe_z_mm: *self.safe_z * mm,
            tolerance_mm: *self.tolerance * mm,
            exact_stop: *self.exact_stop,
            header: machining::Header {
                project: self.project_name.value.clone(),
                tile: self.tile_name.value.clone(),
                glint_version: self.glint_version.value.clone(),
            },
        }
    }

    pub(crate) fn limits(&self) -> machining::MachineLimits {
        let mm = self.units.mm();
        let e = *self.envelope;
        machining::MachineLimits {
            envelope_mm: [e[0] * mm, e[1] * mm, e[2] * mm],
            max_feed_mm_min: *self.max_feed * mm,
            floor_mm: self
                .floor
                .map(|f| f * mm)
                .unwrap_or(-self.stock.thickness * mm),
            stock_thickness_mm: self.stock.thickness * mm,
        }
    }
}

inputs! {
    pub struct ToolpathIn { dropcutter: DropCutterStage, integrate: IntegrateStage }
}

impl Stage for ToolpathStage {
    const NAME: &'static str = "toolpath";
    // 4: the program is a blob streamed into the store (issue 14), same bytes.
    const VERSION: u32 = 4;
    type Params = ToolpathParams;
    type Inputs<'a> = ToolpathIn<'a>;
    type Output = GcodeOut;
    fn run(p: &ToolpathParams, i: &ToolpathIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        // The toolpath is read in place, a line at a time, from the mapped blob.
        let mapped = mapped_toolpath(i.dropcutter)?;
        let tp = mapped.view();
        let f = &i.integrate.value()?.facets;
        let tool = p.tool.to_tool(p.units.mm());
        // Streamed into the store as it is written: the program never exists whole here.
        let (gcode, stats) = ctx.blob(|mut w| {
            machining::gcode::write_gcode(&tp, f, &tool, &p.gcode_params(), &p.limits(), &mut w)
                .map_err(|e| failed(format!("{e} (no G-code written)")))
        })?;
        Ok(GcodeOut {
            gcode,
            stats,
            steep_facets: tp.meta.steep_facets.len(),
        })
    }
}

/// The as-milled surface: the lower envelope of the swept tool (paper §4).
pub struct MilledStage;

#[derive(Serialize)]
pub struct MilledParams {
    #[serde(flatten)]
    pub tool: Sourced<ToolDef>,
    #[serde(flatten)]
    pub raster: MilledRaster,
}

impl FromTile for MilledParams {
    fn from_tile(cx: &TileContext) -> Self {
        MilledParams {
            tool: cx.tool(),
            raster: MilledRaster::from_tile(cx),
        }
    }
}

inputs! {
    pub struct MilledIn { dropcutter: DropCutterStage }
}

impl Stage for MilledStage {
    const NAME: &'static str = "milled";
    // 2: follows the moves between kept vertices (issue 10).
    // 3: one period, no repeated edge; periodic envelope at the edges (issue 11).
    // 4: the raster is a blob of little-endian f32 written a band of rows at a time, the
    //    grid in the output (issue 14); same samples.
    const VERSION: u32 = 4;
    const LONG: bool = true;
    type Params = MilledParams;
    type Inputs<'a> = MilledIn<'a>;
    type Output = MilledOut;
    fn run(p: &MilledParams, i: &MilledIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        // The envelope sweeps the mapped lines in place: no copy of the points.
        let mapped = mapped_toolpath(i.dropcutter)?;
        let mm = p.raster.units.mm();
        let plan = machining::milled::MilledPlan::new(
            &mapped.view(),
            &p.tool.to_tool(mm),
            p.raster.step_mm(),
        )
        .map_err(machining_failed)?;
        let (heights, ()) = ctx.blob(|w| {
            let (mut bytes, mut done) = (Vec::new(), 0);
            plan.bands(MILLED_BAND_SAMPLES.div_ceil(plan.nx), |band| {
                if ctx.progress.cancelled() {
                    return Err(StageError::Cancelled);
                }
                done += band.len();
                (ctx.progress.report)(done as f64 / (plan.nx * plan.ny) as f64);
                bytes.clear();
                bytes.extend(band.iter().flat_map(|z| z.to_le_bytes()));
                w.write_all(&bytes).map_err(write_failed)
            })
        })?;
        Ok(MilledOut {
            nx: plan.nx,
            ny: plan.ny,
            dx_mm: plan.dx_mm,
            dy_mm: plan.dy_mm,
            heights,
        })
    }
}
