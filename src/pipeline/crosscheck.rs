//! What an outside renderer needs to check glint's simulations (`glint export-sim`; used by
//! `.ci/mitsuba_check.py`): the two surfaces exactly as the tracer saw them and what glint's
//! virtual gonioreflectometer measured on each.
//!
//! Per tile:
//! - `designed.json` — the facet field (w, h, facet size, p, q, centre heights; walls where
//!   neighbouring planes do not meet);
//! - `milled.json` + `milled.f32` — the as-milled raster, one period (sample (i, j) at
//!   (i·dx, j·dy), i < nx, j < ny; little-endian f32 heights, row-major `[j][i]`), which the
//!   tracer triangulates along the (i, j)–(i+1, j+1) diagonal;
//! - `glint.json` — the material (σ, Beckmann α = √2σ, IOR), light, bounces, the fidelity
//!   grid's binning and, for `designed` and `milled`, the exit distribution (grid masses,
//!   rim masses and moments, per ray; the same over the odd ray blocks alone) and glint's
//!   fidelity figures.
//!
//! The stages are evaluated through the engine like a build (the same parameters, keys and
//! wiring), so after `glint build` this reads everything from the cache.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use serde_json::json;

use super::artifacts::SimOut;
use super::stages::*;
use super::{FromTile, TileContext, Wire};
use crate::engine::{Engine, Sink, Stage, Store, TileFailure};
use crate::project::Project;
use crate::verify::detector::{RIM_RINGS, RIM_RING_DEG, RIM_SECTORS};

fn sim_json(s: &SimOut) -> serde_json::Value {
    match (&s.result, &s.fidelity) {
        (Some(r), Some(f)) => json!({
            "grid_mass": r.exit.mass,
            "rim_mass": r.rim.mass,
            "rim_moment": r.rim.moment,
            "odd_grid_mass": r.odd.grid.mass,
            "odd_rim_mass": r.odd.rim.mass,
            "odd_rim_moment": r.odd.rim.moment,
            "reflected": r.reflected,
            "absorbed": r.absorbed,
            "masked": r.masked,
            "truncated": r.truncated,
            "rays": r.rays,
            "fidelity": f,
        }),
        _ => serde_json::Value::Null,
    }
}

/// Named files, (file name, bytes).
pub type NamedFiles = Vec<(String, Vec<u8>)>;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Store(#[from] crate::engine::store::StoreError),
    #[error(transparent)]
    Tile(#[from] TileFailure),
}

struct Quiet;

impl Sink for Quiet {
    fn event(&self, _: &crate::engine::Event) {}
}

/// The cross-check files of every tile, as (tile, [(file name, bytes)]), evaluated through
/// the cache at `cache` (holding its lock, like a build). `rays`, when given, replaces
/// `[design.simulation] rays` for the two exported simulations only: the design, the
/// compensation loop's choice among its iterations included, is the build's.
pub fn export_sim(
    project: &Project,
    rays: Option<u64>,
    cache: &Path,
) -> Result<Vec<(String, NamedFiles)>, ExportError> {
    let (store, _lock) = Store::open_locked(cache, || {
        eprintln!("glint: waiting for a build to release the cache lock")
    })?;
    let engine = Engine {
        store,
        project: project.file.project.name.clone(),
        sink: &Quiet,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: false,
        remote: None,
        inflight: Default::default(),
    };
    let mut traced = project.clone();
    if let Some(n) = rays {
        traced.file.design.simulation.rays = n;
    }
    let mut out = Vec::new();
    for (tile, traced_tile) in project.tiles.iter().zip(&traced.tiles) {
        let cx = super::tile_context(project, tile)?;
        let traced_cx = super::tile_context(&traced, traced_tile)?;
        out.push((tile.name.clone(), tile_files(&engine, &cx, &traced_cx)?));
    }
    Ok(out)
}

/// The cross-check files of one tile: the kept design of `cx`, simulated with the
/// parameters of `traced_cx`.
fn tile_files(
    engine: &Engine,
    cx: &TileContext,
    traced_cx: &TileContext,
) -> Result<NamedFiles, TileFailure> {
    let t = cx.tile.name.as_str();
    let w = Wire {
        engine,
        cx,
        label: t,
    };
    let designed = super::design(&w)?;
    let reference = &designed.front.reference;
    let kept = &designed.compensated.best;
    let (integrate, milled) = (&kept.integrate, &kept.milled);
    let traced = Wire {
        engine,
        cx: traced_cx,
        label: t,
    };
    let simulate = traced.eval::<SimulateStage>(SimulateIn {
        integrate,
        reference,
    })?;
    let simulate_milled =
        traced.eval::<SimulateMilledStage>(SimulateMilledIn { milled, reference })?;
    let f = &super::value(t, integrate)?.facets;
    let m = super::milled_heights(t, milled)?;
    let m_view = m.view();
    let grid = super::value(t, reference)?;
    let p = <SimulateStage as Stage>::Params::from_tile(traced_cx);
    let [az, el] = p.light_deg.value.map(f64::to_radians);
    let sigma = p.lobe_width_deg.value;
    let designed = json!({
        "w": f.w, "h": f.h, "facet_size_mm": f.facet_size_mm,
        "p": f.p, "q": f.q, "z_mm": f.z_mm,
    });
    let milled_head = json!({
        "nx": m_view.nx, "ny": m_view.ny, "dx_mm": m_view.dx_mm, "dy_mm": m_view.dy_mm,
    });
    // The blob is already milled.f32's bytes (little-endian f32, row-major).
    let heights = m.bytes().to_vec();
    let glint = json!({
        "project": cx.project.file.project.name,
        "tile": t,
        "material": {
            "sigma_deg": sigma,
            "beckmann_alpha": std::f64::consts::SQRT_2 * sigma.to_radians(),
            "ior": p.ior.value,
        },
        "light": [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()],
        "max_bounces": p.max_bounces.value,
        "central_cone_deg": p.central_cone_deg.value,
        "grid": { "n": grid.n, "extent": grid.extent },
        "rim": { "sectors": RIM_SECTORS, "rings": RIM_RINGS, "ring_deg": RIM_RING_DEG },
        "designed": sim_json(&*super::value(t, &simulate)?),
        "milled": sim_json(&*super::value(t, &simulate_milled)?),
    });
    let enc = |v: &serde_json::Value| serde_json::to_vec(v).expect("json");
    Ok(vec![
        ("designed.json".into(), enc(&designed)),
        ("milled.json".into(), enc(&milled_head)),
        ("milled.f32".into(), heights),
        ("glint.json".into(), enc(&glint)),
    ])
}
