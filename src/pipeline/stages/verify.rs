//! The virtual gonioreflectometer's stages (paper §3.4): the designed and the as-milled
//! surface, each traced and compared with the reference.

use serde::Serialize;

use super::failed;
use crate::engine::{Stage, StageCtx, StageError};
use crate::inputs;
use crate::pipeline::artifacts::{milled_heights, SimOut};
use crate::pipeline::context::{FromTile, TileContext};
use crate::pipeline::stages::design::{IntegrateStage, ReferenceStage};
use crate::pipeline::stages::machining::MilledStage;
use crate::project::model::Units;
use crate::project::Sourced;
use crate::types::{LightSetup, Lobe, Material, SlopeGrid};
use crate::verify::fidelity;
use crate::verify::raytrace::{self, SimSurface};

/// What both simulations read: the light, the detector and the base material's optics —
/// not its preview colour or roughness.
#[derive(Serialize)]
pub struct SimulateParams {
    #[serde(flatten)]
    pub rays: Sourced<u64>,
    #[serde(flatten)]
    pub seed: Sourced<u64>,
    #[serde(flatten)]
    pub max_bounces: Sourced<u32>,
    /// Direction towards the light, (azimuth, elevation) in degrees.
    #[serde(flatten)]
    pub light_deg: Sourced<[f64; 2]>,
    #[serde(flatten)]
    pub wall_distance: Sourced<f64>,
    #[serde(flatten)]
    pub central_cone_deg: Sourced<f64>,
    #[serde(flatten)]
    pub lobe_width_deg: Sourced<f64>,
    #[serde(flatten)]
    pub ior: Sourced<[f64; 2]>,
    #[serde(flatten)]
    pub units: Sourced<Units>,
}

impl FromTile for SimulateParams {
    fn from_tile(cx: &TileContext) -> Self {
        SimulateParams {
            rays: cx.design_key("simulation.rays", |d| &d.simulation.rays),
            seed: cx.design_key("simulation.seed", |d| &d.simulation.seed),
            max_bounces: cx.design_key("simulation.max_bounces", |d| &d.simulation.max_bounces),
            light_deg: cx.design_key("simulation.light_deg", |d| &d.simulation.light_deg),
            wall_distance: cx
                .design_key("simulation.wall_distance", |d| &d.simulation.wall_distance),
            central_cone_deg: cx.design_key("simulation.central_cone_deg", |d| {
                &d.simulation.central_cone_deg
            }),
            lobe_width_deg: cx.material_key("lobe_width_deg", |m| &m.lobe_width_deg),
            ior: cx.material_key("ior", |m| &m.ior),
            units: cx.units(),
        }
    }
}

impl SimulateParams {
    fn sim_params(&self) -> raytrace::SimParams {
        let [az, el] = self.light_deg.map(f64::to_radians);
        let direction = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
        let wall = *self.wall_distance * self.units.mm();
        raytrace::SimParams {
            rays: *self.rays,
            seed: *self.seed,
            max_bounces: *self.max_bounces,
            light: LightSetup {
                direction,
                wall_distance_mm: wall,
            },
            wall_half_width_mm: wall,
            ..Default::default()
        }
    }

    fn material(&self) -> Material {
        Material {
            lobe: Lobe {
                width_deg: *self.lobe_width_deg,
            },
            ior: *self.ior,
        }
    }
}

/// `rays = 0` skips the simulations.
const SKIPPED: SimOut = SimOut {
    result: None,
    fidelity: None,
};

/// Trace `surface` and compare it with the reference.
fn simulate(
    p: &SimulateParams,
    surface: SimSurface,
    reference: &SlopeGrid,
    ctx: &StageCtx,
) -> Result<SimOut, StageError> {
    let params = p.sim_params();
    let result = raytrace::simulate(surface, &p.material(), &params, reference, ctx.progress)
        .map_err(|e| match e {
            raytrace::SimError::Cancelled => StageError::Cancelled,
            e => failed(e),
        })?;
    // A tilted light is compared with the reference as that light shows it.
    let fidelity = fidelity::fidelity(
        &result,
        reference,
        params.light.direction,
        *p.central_cone_deg,
    )
    .map_err(failed)?;
    Ok(SimOut {
        result: Some(result),
        fidelity: Some(fidelity),
    })
}

/// The designed surface's reflection: facets and walls, exactly.
pub struct SimulateStage;

inputs! {
    pub struct SimulateIn { integrate: IntegrateStage, reference: ReferenceStage }
}

impl Stage for SimulateStage {
    const NAME: &'static str = "simulate";
    // 2: weighted lobe, rim bins, noise floor, tilted-light reference (issue 11).
    // 3: faster tracer (issue 14): Ziggurat normals for the lobe, closed-form Fresnel root,
    //    one division for the lobe weight: the same estimator, other random numbers.
    // 4: tabulated Fresnel (within 1e-8 of the exact F), angle bins without acos.
    const VERSION: u32 = 4;
    const LONG: bool = true;
    type Params = SimulateParams;
    type Inputs<'a> = SimulateIn<'a>;
    type Output = SimOut;
    fn run(p: &SimulateParams, i: &SimulateIn, ctx: &StageCtx) -> Result<SimOut, StageError> {
        if *p.rays == 0 {
            return Ok(SKIPPED);
        }
        let integrated = i.integrate.value()?;
        let reference = i.reference.value()?;
        simulate(p, SimSurface::Facets(&integrated.facets), &reference, ctx)
    }
}

/// The as-milled surface's reflection, where the tool could not follow the design.
pub struct SimulateMilledStage;

inputs! {
    pub struct SimulateMilledIn { milled: MilledStage, reference: ReferenceStage }
}

impl Stage for SimulateMilledStage {
    const NAME: &'static str = "simulate-milled";
    // 2: as `simulate` (issue 11). 3, 4: as `simulate` (issue 14).
    const VERSION: u32 = 4;
    const LONG: bool = true;
    type Params = SimulateParams;
    type Inputs<'a> = SimulateMilledIn<'a>;
    type Output = SimOut;
    fn run(p: &SimulateParams, i: &SimulateMilledIn, ctx: &StageCtx) -> Result<SimOut, StageError> {
        if *p.rays == 0 {
            return Ok(SKIPPED);
        }
        let milled = milled_heights(i.milled)?;
        let reference = i.reference.value()?;
        simulate(p, SimSurface::Raster(milled.view()), &reference, ctx)
    }
}
