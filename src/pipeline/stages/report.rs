//! The report stage: the typed [`TileReport`] from the stage outputs, written as
//! report.json and rendered as report.html.

use serde::Serialize;

use crate::design::target_spec::TargetSpec;
use crate::engine::{InputSet, Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::artifacts::ReportOut;
use crate::pipeline::context::{FromTile, TileContext};
use crate::pipeline::stages::design::{
    ArrangeStage, DeconvolveStage, IntegrateStage, RecenterStage, SampleStage, TargetStage,
};
use crate::pipeline::stages::machining::{SurfaceStage, ToolpathStage};
use crate::pipeline::stages::outputs::ImagesStage;
use crate::pipeline::stages::tool_blind::{self, fidelity, ToolBlindParams, ToolBlindStage};
use crate::pipeline::stages::verify::{SimulateMilledStage, SimulateStage};
use crate::pipeline::stages::w1_to_target::W1ToTargetStage;
use crate::project::model::{DialectDef, SampleMethodDef, ToolDef, Units};
use crate::project::Sourced;
use crate::report::model::{self as rm, TileReport};
use crate::target_w1::W1ToTarget;
use crate::types::ToolShape;

pub struct ReportStage;

/// What the report states besides the stage outputs.
#[derive(Serialize)]
pub struct ReportParams {
    #[serde(flatten)]
    pub project_name: Sourced<String>,
    #[serde(flatten)]
    pub tile_name: Sourced<String>,
    #[serde(flatten)]
    pub target_name: Sourced<String>,
    #[serde(flatten)]
    pub target: Sourced<TargetSpec>,
    #[serde(flatten)]
    pub lobe_width_deg: Sourced<f64>,
    #[serde(flatten)]
    pub sampling_method: Sourced<SampleMethodDef>,
    #[serde(flatten)]
    pub tool: Sourced<ToolDef>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
    #[serde(flatten)]
    pub dialect: Sourced<DialectDef>,
    /// The tile's settings as canonical TOML, shown on the page.
    #[serde(flatten)]
    pub excerpt: Sourced<String>,
    #[serde(flatten)]
    pub glint_version: Sourced<String>,
    /// Named in the warnings about mass lost at the slope limit.
    #[serde(flatten)]
    pub slope_limit_deg: Sourced<f64>,
    /// Whether the tile's own result is tool-aware (the comparison's "on").
    #[serde(flatten)]
    pub tool_aware: Sourced<bool>,
    /// What the compensation loop measured and kept: decided by the pipeline from the
    /// iterations' keyed `simulate-milled` figures (`pipeline::compensation_loop`), so the report
    /// is keyed by it like by a setting.
    #[serde(flatten)]
    pub compensation: Sourced<Option<rm::Compensation>>,
}

impl FromTile for ReportParams {
    fn from_tile(cx: &TileContext) -> Self {
        let t = cx.tile;
        ReportParams {
            project_name: cx.project_name(),
            tile_name: cx.tile_name(),
            target_name: Sourced::new(t.target_key.clone(), t.target_name.clone()),
            target: Sourced::new(format!("targets.{}", t.target_name), t.target.clone()),
            lobe_width_deg: cx.material_key("lobe_width_deg", |m| &m.lobe_width_deg),
            sampling_method: t.sampling_method.clone(),
            tool: cx.tool(),
            units: cx.units(),
            dialect: cx.machine_key("dialect", |m| &m.dialect),
            excerpt: Sourced::new("(project file excerpt)", cx.project.tile_excerpt(t.index)),
            glint_version: cx.glint_version(),
            slope_limit_deg: cx.design_key("slope_limit_deg", |d| &d.slope_limit_deg),
            tool_aware: cx.design_key("tool_aware", |d| &d.tool_aware),
            compensation: Sourced::new(COMPENSATION_KEY, None),
        }
    }
}

/// The report parameter's name for the compensation loop's log.
pub const COMPENSATION_KEY: &str = "design.compensation (as-milled figures per iteration)";

inputs! {
    pub struct ReportIn {
        target: TargetStage,
        deconvolve: DeconvolveStage,
        recenter: RecenterStage,
        sample: SampleStage,
        arrange: ArrangeStage,
        integrate: IntegrateStage,
        surface: SurfaceStage,
        toolpath: ToolpathStage,
        simulate: SimulateStage,
        simulate_milled: SimulateMilledStage,
        w1_to_target: W1ToTargetStage,
        images: ImagesStage,
        tool_blind: ToolBlindStage,
    }
}

impl Stage for ReportStage {
    const NAME: &'static str = "report";
    // 4: the tool-aware comparison (issue 12); 5: figures framed by numbered axes and
    // colour bars (issue 17); 6: the relightable WebGL view, with the facet field embedded
    // (issue 17); 7: the files are blobs in the store (issue 14), same bytes; 8: the
    // compensation loop's log (issue 12); 9: with each iteration's designed A_v and
    // V_count (issue 14).
    const VERSION: u32 = 9;
    type Params = ReportParams;
    type Inputs<'a> = ReportIn<'a>;
    type Output = ReportOut;
    fn run(p: &ReportParams, i: &ReportIn, ctx: &StageCtx) -> Result<Self::Output, StageError> {
        let report = tile_report(p, i)?;
        let images = i.images.value()?;
        let html = crate::report::tile_html(&report, &images.figures, &p.excerpt);
        let mut files = vec![
            (
                "report.json".into(),
                ctx.blobs.bytes(report.to_json().as_bytes())?,
            ),
            ("report.html".into(), ctx.blobs.bytes(html.as_bytes())?),
        ];
        if *p.tool_aware {
            if let Some(png) = &i.tool_blind.value()?.milled_png {
                // Its own copy: an output names only blobs its run wrote (`engine::blob`).
                let blob = ctx.blobs.bytes(png)?;
                files.push((tool_blind::BLIND_MILLED_PNG.to_string(), blob));
            }
        }
        Ok(ReportOut {
            files,
            figures: report.key_figures(),
            warnings: warnings(p, &report),
        })
    }
}

fn rows(v: &[f64], w: usize) -> Vec<Vec<f64>> {
    v.chunks(w).map(|r| r.to_vec()).collect()
}

fn tool(def: &ToolDef, mm: f64) -> rm::Tool {
    let t = def.to_tool(mm);
    let flute_length_mm = t.flute_length_mm;
    match t.shape {
        ToolShape::Cone {
            included_angle_deg,
            tip_diameter_mm,
        } => rm::Tool::Cone {
            included_angle_deg,
            tip_diameter_mm,
            flute_length_mm,
        },
        ToolShape::Ball { diameter_mm } => rm::Tool::Ball {
            diameter_mm,
            tip_diameter_mm: diameter_mm,
            flute_length_mm,
        },
        ToolShape::Flat { diameter_mm } => rm::Tool::Flat {
            diameter_mm,
            tip_diameter_mm: diameter_mm,
            flute_length_mm,
        },
    }
}

/// The report of one tile (DESIGN.md §4's keys and more).
fn tile_report(p: &ReportParams, i: &ReportIn) -> Result<TileReport, StageError> {
    let target = i.target.value()?;
    let deconv = i.deconvolve.value()?;
    let recentered = i.recenter.value()?;
    let samples = i.sample.value()?;
    let arranged = i.arrange.value()?;
    let integrated = i.integrate.value()?;
    let gcode = i.toolpath.value()?;
    let images = i.images.value()?;
    let w1 = i.w1_to_target.value()?;
    let blind = i.tool_blind.value()?;
    let simulated = i.simulate.value()?;
    let simulated_milled = i.simulate_milled.value()?;
    let on = p.tool_aware.then(|| {
        let tb = ToolBlindParams {
            tool: p.tool.clone(),
            units: p.units.clone(),
        };
        tool_blind::variant(
            &tb,
            &arranged,
            &integrated,
            &gcode,
            &simulated,
            &simulated_milled,
            &w1,
        )
    });
    let f = &integrated.facets;
    let a = &arranged.annealed;
    let (e, re) = (&a.energies, &arranged.random_energies);
    let (m, rmx) = (&integrated.metrics, &integrated.random_metrics);
    let (w, h) = (f.w, f.h);
    let n = (w * h) as f64;
    let mean_p = f.p.iter().sum::<f64>() / n;
    let mean_q = f.q.iter().sum::<f64>() / n;
    let max_slope_deg =
        f.p.iter()
            .zip(&f.q)
            .map(|(p, q)| (p * p + q * q).sqrt().atan().to_degrees())
            .fold(0.0f64, f64::max);
    let st = &gcode.stats;
    Ok(TileReport {
        glint_version: p.glint_version.value.clone(),
        project: p.project_name.value.clone(),
        tile: p.tile_name.value.clone(),
        facets: [w, h],
        facet_size_mm: f.facet_size_mm,
        tile_size_mm: [w as f64 * f.facet_size_mm, h as f64 * f.facet_size_mm],
        arrangement: rm::Arrangement {
            p: rows(&f.p, w),
            q: rows(&f.q, w),
        },
        heights_mm: rows(&f.z_mm, w),
        metrics: rm::Metrics {
            c: e.c,
            i: e.i,
            v_count: e.v_count,
            e: e.e,
            w_v: arranged.weights.w_v,
            a_v: m.a_v,
            a_v_random: rmx.a_v,
            v_count_random: re.v_count,
            c_random: re.c,
            i_random: re.i,
            e_random: re.e,
            mean_slope: [mean_p, mean_q],
            max_slope_deg,
            depth_mm: m.depth_mm,
            max_step_mm: m.max_step_mm,
            valley_edges: m.valley_count,
            valley_depth_mm: m.valley_depth_mm,
        },
        target: rm::Target {
            name: p.target_name.value.clone(),
            spec: p.target.value.clone(),
            grid: rm::TargetGrid {
                n: target.grid.n,
                extent_slope: target.grid.extent,
            },
            clipped_fraction: target.clipped_fraction,
            max_slope_deg: target.max_slope_deg,
            measured: target.measured.clone(),
        },
        deconvolution: rm::Deconvolution {
            lobe_width_deg: *p.lobe_width_deg,
            identity: deconv.identity,
            iterations_run: deconv.iterations_run,
            residual_l1: deconv.residual_l1,
        },
        recenter: rm::Recenter {
            mean_slope_before: recentered.mean_before,
            correction: recentered.correction,
            mean_slope_after: recentered.mean_after,
            dropped_fraction: recentered.dropped_fraction,
            max_slope_deg: recentered.reach_deg,
            panel_tilt_deg: recentered.panel_tilt_deg(),
            panel_tilt_azimuth_deg: recentered.panel_tilt_azimuth_deg(),
            highlight_shift_deg: recentered.highlight_shift_deg(),
            mean_normal_tilt_deg: recentered.mean_normal_tilt_deg,
            line_integral_deviation: recentered.line_integral_deviation,
        },
        sampling: rm::Sampling {
            method: *p.sampling_method,
            n: samples.samples.slopes.len(),
            mean_correction: samples.mean_correction,
            sliced_w1_to_mfd: samples.w1_to_mfd,
        },
        annealing: rm::Annealing {
            proposals: a.proposals,
            accepted: a.accepted,
            max_rel_drift: a.max_rel_drift,
            trace: a
                .trace
                .iter()
                .map(|t| (t.proposals, t.temperature, t.energy))
                .collect(),
        },
        toolpath: rm::Toolpath {
            tool: tool(&p.tool, p.units.mm()),
            dialect: *p.dialect,
            lines_per_pass: st.lines_per_pass.clone(),
            lines_total: st.lines_total,
            minutes_per_pass: st.minutes_per_pass.clone(),
            estimated_minutes: st.minutes_total,
            path_length_mm: st.path_length_mm,
            steep_facet_count: gcode.steep_facets,
        },
        fidelity: rm::FidelityPair {
            designed: fidelity(&simulated, w1.simulate_deg),
            milled: fidelity(&simulated_milled, w1.simulate_milled_deg),
        },
        tool_aware: rm::ToolAware {
            enabled: *p.tool_aware,
            on,
            off: Some(blind.variant.clone()),
        },
        compensation: p.compensation.value.clone(),
        images: images
            .figures
            .iter()
            .map(|f| rm::Image {
                file: f.file.clone(),
                title: f.title.clone(),
            })
            .collect(),
        stages: i
            .named()
            .into_iter()
            .map(|(stage, d)| rm::StageOutput {
                stage: stage.to_string(),
                output: d.to_hex().to_string(),
                w1_to_target_deg: stage_w1(&w1, stage),
            })
            .collect(),
    })
}

/// The stage table's W1 to the target, for the stages that make a distribution.
fn stage_w1(w1: &W1ToTarget, stage: &str) -> Option<f64> {
    match stage {
        DeconvolveStage::NAME => Some(w1.deconvolve_deg),
        RecenterStage::NAME => Some(w1.recenter_deg),
        SampleStage::NAME => Some(w1.sample_deg),
        SimulateStage::NAME => w1.simulate_deg,
        SimulateMilledStage::NAME => w1.simulate_milled_deg,
        _ => None,
    }
}

/// What the human output warns about: mass lost at the slope limit, as painted (target)
/// or after recentring (never silently, DESIGN.md §1).
fn warnings(p: &ReportParams, r: &TileReport) -> Vec<String> {
    let name = &*p.target_name;
    let limit = *p.slope_limit_deg;
    let mut out = Vec::new();
    if r.target.clipped_fraction > 0.0 {
        out.push(format!(
            "target `{name}`: {:.3} % of its mass lies beyond the {limit}° slope limit and was clipped",
            r.target.clipped_fraction * 100.0
        ));
    }
    let rc = &r.recenter;
    if rc.dropped_fraction > 0.0 {
        out.push(format!(
            "target `{name}`: recentring (the highlight moves by {:.1}°; tilt the panel by {:.1}° \
             to see it as painted) puts parts of it up to {:.1}° facet tilt, past the {limit}° \
             slope limit: {:.3} % of its mass was dropped",
            rc.highlight_shift_deg,
            rc.panel_tilt_deg,
            rc.max_slope_deg,
            rc.dropped_fraction * 100.0
        ));
    }
    out
}
