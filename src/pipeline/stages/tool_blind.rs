//! The tool-aware comparison (issue 12): the figures of one arrangement variant — the
//! tool-blind arrangement of the same samples, integrated, milled and simulated exactly like
//! the tool-aware one — and its as-milled reflection image, for the report's side-by-side.
//!
//! With `[design] tool_aware = true` the pipeline runs `arrange` a second time with the
//! tool-blind parameters and every stage after it on that result (events name the tile
//! `<tile>~tool-blind`); their keys differ from the tool-aware ones, so both are cached.
//! With `tool_aware = false` the tile's own stages are the tool-blind ones and feed this.

use serde::{Deserialize, Serialize};

use super::failed;
use crate::design::arrange::{Candidate, ToolSection, ToolTerm, Weights};
use crate::engine::{Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::artifacts::{Arranged, GcodeOut, Integrated, SimOut};
use crate::pipeline::context::{FromTile, TileContext};
use crate::pipeline::stages::design::{ArrangeStage, IntegrateStage};
use crate::pipeline::stages::machining::ToolpathStage;
use crate::pipeline::stages::verify::{SimulateMilledStage, SimulateStage};
use crate::pipeline::stages::w1_to_target::W1ToTargetStage;
use crate::preview::images as im;
use crate::project::model::{ToolDef, Units};
use crate::project::Sourced;
use crate::report::model as rm;
use crate::target_w1::W1ToTarget;

/// The as-milled reflection of the tool-blind arrangement, beside the tile's `sim-milled.png`.
pub const BLIND_MILLED_PNG: &str = "sim-milled-tool-blind.png";

pub struct ToolBlindStage;

/// The tool its mis-cut figure is measured with.
#[derive(Serialize)]
pub struct ToolBlindParams {
    #[serde(flatten)]
    pub tool: Sourced<ToolDef>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
}

impl FromTile for ToolBlindParams {
    fn from_tile(cx: &TileContext) -> Self {
        ToolBlindParams {
            tool: cx.tool(),
            units: cx.units(),
        }
    }
}

inputs! {
    pub struct ToolBlindIn {
        arrange: ArrangeStage,
        integrate: IntegrateStage,
        toolpath: ToolpathStage,
        simulate: SimulateStage,
        simulate_milled: SimulateMilledStage,
        w1_to_target: W1ToTargetStage,
    }
}

/// The variant's figures and its as-milled reflection (PNG, when simulated).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlindOut {
    pub variant: rm::Variant,
    pub milled_png: Option<Vec<u8>>,
}

/// One variant's figures; `tool_miscut` measured with the tool whatever the weights were.
pub fn variant(
    params: &ToolBlindParams,
    arranged: &Arranged,
    integrated: &Integrated,
    gcode: &GcodeOut,
    simulate: &SimOut,
    simulate_milled: &SimOut,
    w1: &W1ToTarget,
) -> rm::Variant {
    let tool = params.tool.to_tool(params.units.mm());
    let weights = Weights {
        tool: Some(ToolTerm {
            weight: 1.0,
            wall_weight: 1.0,
            section: ToolSection::of(&tool, integrated.facets.facet_size_mm),
        }),
        ..Weights::default()
    };
    let measured = crate::design::arrange::energies(&arranged.annealed.field, &weights);
    let strips_only = Weights {
        tool: weights.tool.map(|t| ToolTerm {
            wall_weight: 0.0,
            ..t
        }),
        ..weights
    };
    let strips = crate::design::arrange::energies(&arranged.annealed.field, &strips_only);
    rm::Variant {
        designed: fidelity(simulate, w1.simulate_deg),
        milled: fidelity(simulate_milled, w1.simulate_milled_deg),
        depth_mm: integrated.metrics.depth_mm,
        minutes: gcode.stats.minutes_total,
        a_v: integrated.metrics.a_v,
        v_count: integrated.metrics.v_count,
        tool_miscut: measured.t,
        tool_wall_foot: measured.t - strips.t,
        domes: arranged.domes,
        depth_start: arranged.depth_candidate.map(|c| match c {
            Candidate::Domes(_) => rm::DepthStart::Domes,
            Candidate::Blocks(_) => rm::DepthStart::Blocks,
        }),
    }
}

/// A simulation's figures as the report states them (`fidelity.*` and `tool_aware.*.*`).
pub(crate) fn fidelity(s: &SimOut, w1_to_target_deg: Option<f64>) -> Option<rm::Fidelity> {
    let (fd, res) = (s.fidelity.as_ref()?, s.result.as_ref()?);
    Some(rm::Fidelity {
        w1_deg: fd.w1_deg,
        w1_to_target_deg,
        w1_exact_deg: fd.w1_exact_deg,
        l1: fd.l1,
        l1_noise_floor: fd.l1_noise_floor,
        outside_fraction: fd.outside_fraction,
        central_energy: fd.central_energy,
        reference_central_energy: fd.reference_central_energy,
        central_excess: fd.central_excess,
        reference_dropped: fd.reference_dropped,
        masked: res.masked,
        truncated: res.truncated,
        support_energy: fd.support_energy,
        multi_bounce_fraction: fd.multi_bounce_fraction,
        reflected: res.reflected,
        absorbed: res.absorbed,
        rays: res.rays,
    })
}

impl Stage for ToolBlindStage {
    const NAME: &'static str = "tool-blind";
    // 2: each variant also reports the wall feet's part of the mis-cut (issue 12).
    // 3: and, under max_depth, whether domes or blocks were kept (issue 12).
    const VERSION: u32 = 3;
    type Params = ToolBlindParams;
    // (w1-to-target of the same chain, so the fidelity fields match `fidelity`'s.)
    type Inputs<'a> = ToolBlindIn<'a>;
    type Output = BlindOut;
    fn run(p: &ToolBlindParams, i: &ToolBlindIn, _: &StageCtx) -> Result<BlindOut, StageError> {
        let milled = i.simulate_milled.value()?;
        let variant = variant(
            p,
            &*i.arrange.value()?,
            &*i.integrate.value()?,
            &*i.toolpath.value()?,
            &*i.simulate.value()?,
            &milled,
            &*i.w1_to_target.value()?,
        );
        let milled_png = match &milled.result {
            Some(r) => Some(
                im::distribution_png(&r.exit, None, 384)
                    .map_err(failed)?
                    .png,
            ),
            None => None,
        };
        Ok(BlindOut {
            variant,
            milled_png,
        })
    }
}
