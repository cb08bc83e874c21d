//! The design core's stages (paper §3): target → deconvolve → recenter → sample → arrange
//! → integrate, and the reference the simulations are compared with.

use serde::Serialize;

use super::failed;
use crate::design::target_spec::{BeyondLimit, TargetSpec};
use crate::design::{arrange, deconvolve, integrate, ramp_walls, recenter, sample, target};
use crate::engine::{Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::artifacts::{Arranged, Integrated};
use crate::pipeline::context::{FileContents, FromTile, MilledRaster, TileContext};
use crate::project::model::{
    ArrangementDef, DeconvolutionDef, IntegrateMethodDef, SampleMethodDef, ToolDef, Units,
};
use crate::project::Sourced;
use crate::types::{Lobe, SlopeGrid};

/// The desired highlight as a slope-space mass grid (paper §3.2).
pub struct TargetStage;

#[derive(Serialize)]
pub struct TargetParams {
    /// The target's name, as the tile gives it (error messages name it).
    #[serde(flatten)]
    pub name: Sourced<String>,
    #[serde(flatten)]
    pub spec: Sourced<TargetSpec>,
    /// The contents of the target's image or measured file, if it has one.
    #[serde(flatten)]
    pub file: Option<Sourced<FileContents>>,
    #[serde(flatten)]
    pub grid: Sourced<u32>,
    #[serde(flatten)]
    pub slope_limit_deg: Sourced<f64>,
    #[serde(flatten)]
    pub beyond_limit: Sourced<BeyondLimit>,
}

impl FromTile for TargetParams {
    fn from_tile(cx: &TileContext) -> Self {
        let t = cx.tile;
        TargetParams {
            name: Sourced::new(t.target_key.clone(), t.target_name.clone()),
            spec: Sourced::new(format!("targets.{}", t.target_name), t.target.clone()),
            file: cx
                .target_file
                .clone()
                .map(|f| Sourced::new(format!("targets.{}.path (contents)", t.target_name), f)),
            grid: cx.design_key("grid", |d| &d.grid),
            slope_limit_deg: cx.design_key("slope_limit_deg", |d| &d.slope_limit_deg),
            beyond_limit: cx.design_key("beyond_limit", |d| &d.beyond_limit),
        }
    }
}

impl Stage for TargetStage {
    const NAME: &'static str = "target";
    // 2: lit-sphere sign and radiometry, MERL specular part (issue 11).
    const VERSION: u32 = 2;
    type Params = TargetParams;
    type Inputs<'a> = ();
    type Output = target::TargetGrid;
    fn run(p: &TargetParams, _: &(), _: &StageCtx) -> Result<Self::Output, StageError> {
        let grid = target::GridSpec {
            n: *p.grid as usize,
            slope_limit_deg: *p.slope_limit_deg,
        };
        let bytes = p.file.as_ref().map(|f| f.bytes.as_slice());
        target::build_target(&p.spec, bytes, &grid, *p.beyond_limit)
            .map_err(|e| failed(format!("target `{}`: {e}", *p.name)))
    }
}

/// The base lobe's width, which deconvolution, the reference and the simulations read.
fn lobe_width(cx: &TileContext) -> Sourced<f64> {
    cx.material_key("lobe_width_deg", |m| &m.lobe_width_deg)
}

fn lobe(width: &Sourced<f64>) -> Lobe {
    Lobe { width_deg: **width }
}

/// Target → microfacet distribution by Lucy–Richardson with the base lobe (paper §3.2).
pub struct DeconvolveStage;

#[derive(Serialize)]
pub struct DeconvolveParams {
    #[serde(flatten)]
    pub lobe_width_deg: Sourced<f64>,
    #[serde(flatten)]
    pub deconvolution: Sourced<DeconvolutionDef>,
}

impl FromTile for DeconvolveParams {
    fn from_tile(cx: &TileContext) -> Self {
        DeconvolveParams {
            lobe_width_deg: lobe_width(cx),
            deconvolution: cx.design_key("deconvolution", |d| &d.deconvolution),
        }
    }
}

inputs! {
    pub struct DeconvolveIn { target: TargetStage }
}

impl Stage for DeconvolveStage {
    const NAME: &'static str = "deconvolve";
    // 2: the kernel is the simulator's Beckmann lobe (issue 11).
    const VERSION: u32 = 2;
    type Params = DeconvolveParams;
    type Inputs<'a> = DeconvolveIn<'a>;
    type Output = deconvolve::Deconvolved;
    fn run(
        p: &DeconvolveParams,
        i: &DeconvolveIn,
        _: &StageCtx,
    ) -> Result<Self::Output, StageError> {
        let t = i.target.value()?;
        Ok(deconvolve::deconvolve(
            &t.grid,
            lobe(&p.lobe_width_deg),
            &(&*p.deconvolution).into(),
        ))
    }
}

/// Zero mean slope, so the tile closes (paper §3.3), on a grid grown to keep the mass up
/// to the slope limit (issue 18).
pub struct RecenterStage;

/// The target's name (the error names it) and the slope limit the grid may grow to.
#[derive(Serialize)]
pub struct RecenterParams {
    #[serde(flatten)]
    pub target_name: Sourced<String>,
    #[serde(flatten)]
    pub slope_limit_deg: Sourced<f64>,
}

impl FromTile for RecenterParams {
    fn from_tile(cx: &TileContext) -> Self {
        let t = cx.tile;
        RecenterParams {
            target_name: Sourced::new(t.target_key.clone(), t.target_name.clone()),
            slope_limit_deg: cx.design_key("slope_limit_deg", |d| &d.slope_limit_deg),
        }
    }
}

inputs! {
    pub struct RecenterIn { deconvolve: DeconvolveStage }
}

impl Stage for RecenterStage {
    const NAME: &'static str = "recenter";
    const VERSION: u32 = 2;
    type Params = RecenterParams;
    type Inputs<'a> = RecenterIn<'a>;
    type Output = recenter::Recentered;
    fn run(p: &RecenterParams, i: &RecenterIn, _: &StageCtx) -> Result<Self::Output, StageError> {
        recenter::recenter(&i.deconvolve.value()?.mfd, *p.slope_limit_deg)
            .map_err(|e| failed(format!("target `{}`: {e}", *p.target_name)))
    }
}

/// What the simulation is compared with: the user's target as the surface must reproduce it.
///
/// The surface can only reflect a zero-mean distribution (a cyclic tile closes only then,
/// §3.3), so the target is moved rigidly by the correction the recenter stage reports (the
/// whole painting shifted, never a distribution a design stage produced). When
/// deconvolution ran, the aggregate should *be* that; when the lobe is narrower than a
/// cell (deconvolution is the identity, as for the paper's aluminium), the aggregate is
/// the target seen through the base lobe. Comparing with the deconvolved or recentred MFD
/// instead would hide a poor deconvolution or mass lost in recentring.
pub struct ReferenceStage;

#[derive(Serialize)]
pub struct ReferenceParams {
    #[serde(flatten)]
    pub lobe_width_deg: Sourced<f64>,
    #[serde(flatten)]
    pub slope_limit_deg: Sourced<f64>,
}

impl FromTile for ReferenceParams {
    fn from_tile(cx: &TileContext) -> Self {
        ReferenceParams {
            lobe_width_deg: lobe_width(cx),
            slope_limit_deg: cx.design_key("slope_limit_deg", |d| &d.slope_limit_deg),
        }
    }
}

inputs! {
    pub struct ReferenceIn {
        target: TargetStage,
        deconvolve: DeconvolveStage,
        recenter: RecenterStage,
    }
}

impl Stage for ReferenceStage {
    const NAME: &'static str = "reference";
    const VERSION: u32 = 3;
    type Params = ReferenceParams;
    type Inputs<'a> = ReferenceIn<'a>;
    type Output = SlopeGrid;
    fn run(p: &ReferenceParams, i: &ReferenceIn, _: &StageCtx) -> Result<Self::Output, StageError> {
        let (target, rec) = (i.target.value()?, i.recenter.value()?);
        // Room for the light the lobe spreads beyond the target's support (4σ of the normal,
        // in slope units at the steepest facet), so the simulation bins all of it.
        let s = rec.reach_deg.to_radians().tan();
        let margin = 4.0 * p.lobe_width_deg.to_radians() * (1.0 + s * s);
        let target = recenter::moved_target(&target.grid, &rec, *p.slope_limit_deg, margin);
        if i.deconvolve.value()?.identity {
            Ok(deconvolve::forward_convolve(
                &target,
                lobe(&p.lobe_width_deg),
            ))
        } else {
            Ok(target)
        }
    }
}

/// N = w·h slope samples of the recentred MFD (paper §3.3).
pub struct SampleStage;

#[derive(Serialize)]
pub struct SampleParams {
    #[serde(flatten)]
    pub facets: Sourced<[usize; 2]>,
    #[serde(flatten)]
    pub seed: Sourced<u64>,
    #[serde(flatten)]
    pub method: Sourced<SampleMethodDef>,
    #[serde(flatten)]
    pub iterations: Sourced<Option<u32>>,
}

impl FromTile for SampleParams {
    fn from_tile(cx: &TileContext) -> Self {
        let t = cx.tile;
        SampleParams {
            facets: t.facets.clone(),
            seed: t.seed.clone(),
            method: t.sampling_method.clone(),
            iterations: t.sampling_iterations.clone(),
        }
    }
}

inputs! {
    pub struct SampleIn { recenter: RecenterStage }
}

impl Stage for SampleStage {
    const NAME: &'static str = "sample";
    const VERSION: u32 = 2;
    type Params = SampleParams;
    type Inputs<'a> = SampleIn<'a>;
    type Output = sample::SampleOutput;
    fn run(p: &SampleParams, i: &SampleIn, _: &StageCtx) -> Result<Self::Output, StageError> {
        let [w, h] = *p.facets;
        let mut sp = sample::SampleParams {
            method: (*p.method).into(),
            ..Default::default()
        };
        if let Some(n) = *p.iterations {
            sp.iterations = n;
        }
        sample::sample(&i.recenter.value()?.mfd, w * h, &sp, *p.seed).map_err(failed)
    }
}

/// The samples arranged on the facet grid by simulated annealing (paper §3.3), and a random
/// arrangement of the same samples as the paper's reference. Tool-aware (issue 12) when its
/// parameters carry the tool; the tool-blind variant is the same stage without it, so the
/// two are cached apart and a tool-blind project reuses the comparison's arrangement.
pub struct ArrangeStage;

#[derive(Clone, Serialize)]
pub struct ArrangeParams {
    #[serde(flatten)]
    pub facets: Sourced<[usize; 2]>,
    #[serde(flatten)]
    pub seed: Sourced<u64>,
    #[serde(flatten)]
    pub arrangement: Sourced<ArrangementDef>,
    /// Facet edge length, mm: the tool term's scale and the depth probe's.
    #[serde(flatten)]
    pub facet_size_mm: Sourced<f64>,
    /// Picks how many domes the ordered start needs.
    #[serde(flatten)]
    pub max_depth: Sourced<Option<f64>>,
    /// The tool whose mis-cut widths enter the energy (`None`: tool-blind).
    #[serde(flatten)]
    pub tool: Option<Sourced<ToolDef>>,
    #[serde(flatten)]
    pub units: Option<Sourced<Units>>,
    /// Under `max_depth`: anneal this candidate alone instead of searching (the
    /// compensation loop's later iterations reuse the one iteration 0 kept).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_candidate: Option<arrange::Candidate>,
}

impl ArrangeParams {
    /// The same arrangement, tool-blind (the comparison's "off").
    pub fn tool_blind(&self) -> ArrangeParams {
        let mut arrangement = self.arrangement.clone();
        arrangement.value.w_tool = None;
        ArrangeParams {
            arrangement,
            tool: None,
            units: None,
            ..self.clone()
        }
    }
}

impl FromTile for ArrangeParams {
    fn from_tile(cx: &TileContext) -> Self {
        let t = cx.tile;
        let aware = cx.design().tool_aware;
        ArrangeParams {
            facets: t.facets.clone(),
            seed: t.seed.clone(),
            arrangement: t.arrangement.clone(),
            facet_size_mm: t.facet_size_mm.clone(),
            max_depth: cx.design_key("max_depth", |d| &d.max_depth),
            tool: aware.then(|| cx.tool()),
            units: aware.then(|| cx.units()),
            depth_candidate: None,
        }
    }
}

inputs! {
    pub struct ArrangeIn { sample: SampleStage }
}

impl Stage for ArrangeStage {
    const NAME: &'static str = "arrange";
    // 2: row/column moves fall as 30/side on grids wider than 30 facets (issue 14).
    // 3: the tool term, domes for max_depth (issue 12); 4: tool weight 0.3 by default.
    // 5: tiles of two or more 30×30 blocks are arranged block by block (issue 14).
    // 6: the temperature scale probes the tool on 1.016 mm facets, whatever the facet size;
    // blocks get more of the sweeps (issue 14). 7: blocks anneal at 0.7× the temperatures
    // (issue 14). 8: with max_depth, the candidate (dome count, seed) whose depth-fitted
    // heights have the least A_v (issue 12). 9: the default schedule is 0.7× as hot
    // (0.007 → 0.0014), and blocks anneal at 0.7× of it (issue 12). 10: blocks price the
    // tool as on 1.016 mm facets, like the temperature probe (issue 14). 11: the tool
    // term's wall foot weighs `w_wall` (issue 12). 12: with max_depth on a whole tile, k×k cyclic
    // blocks are candidates too (issue 12). 13: and are polished by the whole tile's energy.
    // 14: the output names the depth candidate kept, which a parameter can fix (issue 12).
    const VERSION: u32 = 14;
    const LONG: bool = true;
    type Params = ArrangeParams;
    type Inputs<'a> = ArrangeIn<'a>;
    type Output = Arranged;
    fn run(p: &ArrangeParams, i: &ArrangeIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        let [w, h] = *p.facets;
        let samples = &i.sample.value()?.samples;
        let s = *p.facet_size_mm;
        let (weights, mut schedule) = match (&p.tool, &p.units) {
            (Some(tool), Some(units)) => {
                let tool = tool.to_tool(units.mm());
                (
                    p.arrangement.tool_aware_weights(&tool, s),
                    p.arrangement.tool_aware_schedule(&tool),
                )
            }
            _ => (p.arrangement.weights(), p.arrangement.schedule()),
        };
        if let Some(max_depth) = *p.max_depth {
            // A facet alone spans (|p| + |q|)·s: no arrangement fits a steeper sample.
            let needed = samples
                .slopes
                .iter()
                .map(|[sp, sq]| (sp.abs() + sq.abs()) * s)
                .fold(0.0, f64::max);
            if needed > max_depth {
                return Err(StageError::Setting {
                    key: p.max_depth.key.clone(),
                    message: integrate::DepthError {
                        needed_mm: needed,
                        max_depth_mm: max_depth,
                    }
                    .to_string(),
                });
            }
        }
        let seed = *p.seed;
        let (annealed, depth_candidate) = match *p.max_depth {
            Some(max_depth) => {
                let (a, c) = arrange::anneal_within_depth(
                    samples,
                    w,
                    h,
                    &weights,
                    &schedule,
                    seed,
                    s,
                    max_depth,
                    p.depth_candidate,
                    ctx.progress,
                )?;
                schedule.domes = c.domes();
                (a, Some(c))
            }
            None => (
                arrange::anneal(samples, w, h, &weights, &schedule, seed, ctx.progress)?,
                None,
            ),
        };
        let random = arrange::random_arrangement(samples, w, h, seed ^ 0x5eed_0f7a_4d0e);
        let random_energies = arrange::energies(&random, &weights);
        Ok(Arranged {
            annealed,
            random,
            random_energies,
            weights,
            domes: schedule.domes,
            depth_candidate,
        })
    }
}

/// Facet heights from the arranged slopes (paper §3.3, eq. 5–6).
pub struct IntegrateStage;

#[derive(Serialize)]
pub struct IntegrateParams {
    /// Facet edge length, mm.
    #[serde(flatten)]
    pub facet_size_mm: Sourced<f64>,
    #[serde(flatten)]
    pub method: Sourced<IntegrateMethodDef>,
    /// Heights are fitted within it (mm).
    #[serde(flatten)]
    pub max_depth: Sourced<Option<f64>>,
    /// With `tool_aware`: the as-milled raster the heights are chosen for
    /// (`design::ramp_walls`); `None` for the tool-blind design.
    #[serde(flatten)]
    pub ramp: Option<MilledRaster>,
}

impl FromTile for IntegrateParams {
    fn from_tile(cx: &TileContext) -> Self {
        IntegrateParams {
            facet_size_mm: cx.tile.facet_size_mm.clone(),
            method: cx.design_key("integration.method", |d| &d.integration.method),
            max_depth: cx.design_key("max_depth", |d| &d.max_depth),
            ramp: cx.design().tool_aware.then(|| MilledRaster::from_tile(cx)),
        }
    }
}

inputs! {
    pub struct IntegrateIn { arrange: ArrangeStage }
}

impl Stage for IntegrateStage {
    const NAME: &'static str = "integrate";
    // 2: heights fitted within max_depth (issue 12). 3: the FFT solve transforms only the
    // Hermitian half of the columns (issue 14): the same heights up to rounding (~1e-15).
    // 4: max_depth is a constraint of the L1 solve, not a clamp after it (issue 12).
    // 5: tool-aware heights minimise the as-milled wall cost (issue 12, `ramp_walls`).
    // 6: and again inside a binding max_depth, after the least-A_v fit (issue 12).
    const VERSION: u32 = 6;
    type Params = IntegrateParams;
    type Inputs<'a> = IntegrateIn<'a>;
    type Output = Integrated;
    fn run(p: &IntegrateParams, i: &IntegrateIn, _: &StageCtx) -> Result<Self::Output, StageError> {
        let a = i.arrange.value()?;
        let s = *p.facet_size_mm;
        let method = integrate::IntegrateMethod::from(*p.method);
        // Independent solves: side by side on two cores (each is deterministic alone).
        let (mut facets, random) = rayon::join(
            || integrate::integrate(&a.annealed.field, s, method),
            || integrate::integrate(&a.random, s, method),
        );
        if let Some(raster) = &p.ramp {
            facets = ramp_walls::ramp_heights(&facets, raster.step_mm());
        }
        if let Some(max_depth) = *p.max_depth {
            // Tool-aware: within the band, the heights for the as-milled raster again.
            let ramp = p
                .ramp
                .as_ref()
                .map(|r| ramp_walls::RampCost::for_depth(r.step_mm() / s));
            let fitted = integrate::fit_depth_by(
                &mut facets,
                max_depth,
                ramp.as_ref().map(|r| r as &dyn integrate::EdgeCost),
            );
            fitted.map_err(|e| StageError::Setting {
                key: p.max_depth.key.clone(),
                message: e.to_string(),
            })?;
        }
        Ok(Integrated {
            metrics: integrate::surface_metrics(&facets),
            random_metrics: integrate::surface_metrics(&random),
            facets,
        })
    }
}
