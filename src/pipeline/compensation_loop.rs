//! The compensation loop (issue 12, item 2): design, mill and simulate; correct what is
//! sampled by what the as-milled surface reflected ([`CompensateStage`]); design again.
//!
//! Every step is a keyed stage, so the loop is incremental: a rebuild finds each
//! iteration's `compensate`, `sample`, `arrange`, … `simulate-milled` in the cache and
//! takes the same decisions from the same figures. The criterion is fixed: the as-milled
//! exact W1 to the reference (the user's target moved rigidly by the recentring
//! correction, never a distribution the loop produced). The loop keeps the best
//! iteration and stops at the first one that does not improve on it, or after
//! `[design] compensation.iterations`.
//!
//! An iteration the loop only measures needs no G-code and no simulation of its designed
//! surface: `toolpath` and `simulate` run once, for the iteration it keeps.
//!
//! An iteration improves only if its designed surface keeps iteration 0's wall area too
//! ([`improves`]): a corrected MFD can be wider or bumpier than the recentred one, and on
//! small facets (0.254 mm, where the tool blurs most) its arrangement had more wall area,
//! which the as-milled W1 alone does not see (issue 14: A_v +14 % at 300×300 for a better
//! W1).

use super::{FromTile, TileFailure, Wire};
use crate::engine::Artifact;
use crate::pipeline::stages::*;
use crate::report::model as rm;

/// One iteration's artifacts: its samples (`None`: the recentred MFD's, which the caller
/// holds) and everything the tile's outputs take after them.
pub(super) struct Iteration {
    pub sample: Option<Artifact<SampleStage>>,
    pub arrange: Artifact<ArrangeStage>,
    pub integrate: Artifact<IntegrateStage>,
    pub dropcutter: Artifact<DropCutterStage>,
    pub toolpath: Artifact<ToolpathStage>,
    pub milled: Artifact<MilledStage>,
    pub simulate: Artifact<SimulateStage>,
    pub simulate_milled: Artifact<SimulateMilledStage>,
}

/// The kept iteration and the figures of every iteration that ran (`None` when the
/// loop did not run: compensation off, or nothing simulated).
pub(super) struct Compensated {
    pub best: Iteration,
    pub log: Option<rm::Compensation>,
}

/// What the loop decides on, for one candidate design: its arrangement taken through
/// integration, the drop-cutter, the as-milled surface and that surface's simulation. The
/// G-code and the designed surface's simulation are not part of it: the loop runs them
/// only for the iteration it keeps ([`Measured::finish`]).
pub(super) struct Measured {
    pub sample: Option<Artifact<SampleStage>>,
    pub arrange: Artifact<ArrangeStage>,
    pub integrate: Artifact<IntegrateStage>,
    pub dropcutter: Artifact<DropCutterStage>,
    pub milled: Artifact<MilledStage>,
    pub simulate_milled: Artifact<SimulateMilledStage>,
}

/// Arrange `sample` (`None`: `first`) with `params` and take it through integration,
/// the drop-cutter, the as-milled surface and its simulation.
fn measure(
    w: &Wire,
    params: &ArrangeParams,
    sample: Option<Artifact<SampleStage>>,
    first: &Artifact<SampleStage>,
    reference: &Artifact<ReferenceStage>,
) -> Result<Measured, TileFailure> {
    let arrange = w.eval_with::<ArrangeStage>(
        params,
        ArrangeIn {
            sample: sample.as_ref().unwrap_or(first),
        },
    )?;
    // Heights chosen for the as-milled walls belong to the tool-aware design only: the
    // tool-blind comparison integrates as it always has.
    let mut integrate_params = IntegrateParams::from_tile(w.cx);
    if params.tool.is_none() {
        integrate_params.ramp = None;
    }
    let integrate =
        w.eval_with::<IntegrateStage>(&integrate_params, IntegrateIn { arrange: &arrange })?;
    let dropcutter = w.eval::<DropCutterStage>(DropCutterIn {
        integrate: &integrate,
    })?;
    let milled = w.eval::<MilledStage>(MilledIn {
        dropcutter: &dropcutter,
    })?;
    let simulate_milled = w.eval::<SimulateMilledStage>(SimulateMilledIn {
        milled: &milled,
        reference,
    })?;
    Ok(Measured {
        sample,
        arrange,
        integrate,
        dropcutter,
        milled,
        simulate_milled,
    })
}

impl Measured {
    /// The kept design's G-code and its designed surface's simulation, side by side.
    fn finish(
        self,
        w: &Wire,
        reference: &Artifact<ReferenceStage>,
    ) -> Result<Iteration, TileFailure> {
        let (toolpath, simulate) = rayon::join(
            || {
                w.eval::<ToolpathStage>(ToolpathIn {
                    dropcutter: &self.dropcutter,
                    integrate: &self.integrate,
                })
            },
            || {
                w.eval::<SimulateStage>(SimulateIn {
                    integrate: &self.integrate,
                    reference,
                })
            },
        );
        Ok(Iteration {
            sample: self.sample,
            arrange: self.arrange,
            integrate: self.integrate,
            dropcutter: self.dropcutter,
            toolpath: toolpath?,
            milled: self.milled,
            simulate: simulate?,
            simulate_milled: self.simulate_milled,
        })
    }
}

/// Arrange `sample` (`None`: `first`) with `params` and take it through integration,
/// machining and both simulations. The tool-blind comparison's chain is this too.
pub(super) fn iteration(
    w: &Wire,
    params: &ArrangeParams,
    sample: Option<Artifact<SampleStage>>,
    first: &Artifact<SampleStage>,
    reference: &Artifact<ReferenceStage>,
) -> Result<Iteration, TileFailure> {
    measure(w, params, sample, first, reference)?.finish(w, reference)
}

/// The as-milled figures of one iteration and its designed A_v and valley count (`None`
/// without a simulation).
fn figures(w: &Wire, it: &Measured) -> Result<Option<rm::CompensationStep>, TileFailure> {
    let name = &w.cx.tile.name;
    let sim = super::value(name, &it.simulate_milled)?;
    let Some(f) = sim.fidelity.as_ref() else {
        return Ok(None);
    };
    Ok(Some(rm::CompensationStep {
        w1_exact_deg: f.w1_exact_deg,
        central_excess: f.central_excess,
        a_v: super::value(name, &it.integrate)?.metrics.a_v,
        v_count: super::value(name, &it.arrange)?.annealed.energies.v_count,
    }))
}

/// How much more wall area (A_v) than iteration 0's a kept iteration's designed surface
/// may have, relative: the 10 % issue 14 allows the 300×300 tile against the 30×30 one.
/// `brushed` keeps its iteration 1 (A_v −12 %, as-milled W1 −22 %). The 300×300 spiral of
/// `glint bench scale` did not at 3 % (A_v +14 % at arrange version 8); at 10 % it keeps
/// its iteration 1, A_v 0.0393 against the 30×30 spiral's 0.0365 (+7.8 %, valleys per
/// edge −6.6 %), inside issue 14's bound.
///
/// It was 3 % until the depth-bounded arrangement tried blocks (issue 12). The spiral's
/// iteration 1 then lowered the as-milled W1 by 12–17 % for 5–9 % more A_v, and was
/// dropped: with `max_depth = 2.0`, tile seeds 2009 and 10, 1.482° → 1.303° (A_v 0.0382 →
/// 0.0410) and 1.409° → 1.163° (0.0367 → 0.0401); free, seed 100, 1.261° → 1.020° (0.0384
/// → 0.0404). Seed 3's free iteration 1 (1.142° → 1.027° for A_v 0.0324 → 0.0438, +35 %)
/// is still dropped.
///
/// The valley count is not held to iteration 0's (it was, to 3 %, before issue 12's last
/// step): a valley costs light through the tip's flat strip, which the as-milled W1 already
/// sees, and a 30×30 tile's few hundred valleys move by several per cent between samplings.
/// The spiral's iteration 1 (arrange version 9) has 230 valleys against 221 (+4.1 %), for
/// as-milled W1 1.071° against 1.212° and A_v 0.0388 against 0.0402. The as-milled central
/// excess is no guard either: at the spiral's 200,000 rays its noise is about 1e-4
/// (√(0.0021/200000)), the size of the difference between iterations (0.00138 and 0.00148).
const DESIGN_TOLERANCE: f64 = 0.10;

/// Whether `next` improves on the best as-milled W1 so far while its designed A_v stays
/// within [`DESIGN_TOLERANCE`] of `start`'s (iteration 0's).
fn improves(next: &rm::CompensationStep, best_w1: f64, start: &rm::CompensationStep) -> bool {
    next.w1_exact_deg < best_w1 && next.a_v <= start.a_v * (1.0 + DESIGN_TOLERANCE)
}

/// Design from `first`, the recentred MFD's samples, and compensate up to `iterations`
/// times.
pub(super) fn design_loop(
    w: &Wire,
    recenter: &Artifact<RecenterStage>,
    first: &Artifact<SampleStage>,
    reference: &Artifact<ReferenceStage>,
    iterations: u32,
) -> Result<Compensated, TileFailure> {
    let params = ArrangeParams::from_tile(w.cx);
    if iterations == 0 {
        let best = iteration(w, &params, None, first, reference)?;
        return Ok(Compensated { best, log: None });
    }
    let mut best = measure(w, &params, None, first, reference)?;
    let Some(start) = figures(w, &best)? else {
        let best = best.finish(w, reference)?;
        return Ok(Compensated { best, log: None });
    };
    // Under `max_depth`, later iterations anneal the start iteration 0 kept: the loop then
    // compares what was sampled, not which of the depth candidates won on new samples (a
    // new draw of ±0.15° as-milled W1, and four anneals instead of one).
    let params = ArrangeParams {
        depth_candidate: super::value(&w.cx.tile.name, &best.arrange)?.depth_candidate,
        ..params
    };
    let mut best_w1 = start.w1_exact_deg;
    let mut log = rm::Compensation {
        criterion: format!(
            "as-milled w1_exact_deg to the reference, the designed A_v within {:.0} % of \
             iteration 0's",
            DESIGN_TOLERANCE * 100.0
        ),
        iterations_run: 0,
        chosen: 0,
        as_milled: vec![start],
    };
    // The distribution the kept iteration sampled.
    let mut sampled: Artifact<RecenterStage> = recenter.standing_for();
    for k in 1..=iterations {
        let corrected = w.eval::<CompensateStage>(CompensateIn {
            recenter: &sampled,
            reference,
            simulate_milled: &best.simulate_milled,
        })?;
        let corrected = corrected.standing_for::<RecenterStage>();
        let sample = w.eval::<SampleStage>(SampleIn {
            recenter: &corrected,
        })?;
        let next = measure(w, &params, Some(sample), first, reference)?;
        let Some(f) = figures(w, &next)? else { break };
        log.iterations_run = k;
        let improved = improves(&f, best_w1, &log.as_milled[0]);
        log.as_milled.push(f);
        if !improved {
            break;
        }
        best_w1 = log.as_milled[k as usize].w1_exact_deg;
        log.chosen = k;
        best = next;
        sampled = corrected;
    }
    Ok(Compensated {
        best: best.finish(w, reference)?,
        log: Some(log),
    })
}
