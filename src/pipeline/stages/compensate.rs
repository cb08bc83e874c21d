//! The compensation step (issue 12, item 2): the distribution one iteration sampled,
//! corrected by what its as-milled surface reflected against the reference
//! ([`crate::design::compensate`]).
//!
//! Its output has the recenter stage's type, so the next iteration's `sample` reads it
//! where it reads the recentred MFD ([`crate::engine::Artifact::standing_for`]); the keys
//! of every stage after it hash its digest, so each iteration is cached apart and a
//! rebuild is all fresh. The loop that runs it is `pipeline::compensation_loop`.

use super::failed;
use crate::design::compensate::{self as core, CompensationParams};
use crate::design::recenter::Recentered;
use crate::engine::{Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::stages::design::{RecenterStage, ReferenceStage};
use crate::pipeline::stages::verify::SimulateMilledStage;

pub struct CompensateStage;

inputs! {
    /// `recenter`: the distribution the previous iteration sampled (the recentred MFD
    /// itself for the first step, an earlier step's output after that).
    pub struct CompensateIn {
        recenter: RecenterStage,
        reference: ReferenceStage,
        simulate_milled: SimulateMilledStage,
    }
}

impl Stage for CompensateStage {
    const NAME: &'static str = "compensate";
    const VERSION: u32 = 1;
    type Params = ();
    type Inputs<'a> = CompensateIn<'a>;
    type Output = Recentered;
    fn run(_: &(), i: &CompensateIn, _: &StageCtx) -> Result<Recentered, StageError> {
        let sampled = i.recenter.value()?;
        let reference = i.reference.value()?;
        let milled = i.simulate_milled.value()?;
        let exit = &milled
            .result
            .as_ref()
            .ok_or_else(|| failed("compensation needs the as-milled simulation (rays > 0)"))?
            .exit;
        let mfd = core::compensate(
            &sampled.mfd,
            &reference,
            exit,
            &CompensationParams::default(),
        );
        let (mx, my) = mfd.mean_slope();
        Ok(Recentered {
            mfd,
            mean_after: [mx, my],
            ..(*sampled).clone()
        })
    }
}
