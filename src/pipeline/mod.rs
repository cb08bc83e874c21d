//! One tile's stage graph (DESIGN.md §2), wired onto the engine.
//!
//! The graph is written once: each stage's [`InputSet`](crate::engine::InputSet) names the
//! stages it reads, as types. [`GRAPH`] lists the stages and takes every edge from those
//! types; the wiring below can only pass each stage the artifacts its inputs type asks for;
//! `glint graph` prints [`GRAPH`]; a test checks the diagram in ARCHITECTURE.md against it.
//!
//! Each stage reads only its typed parameters (built from the project by
//! [`context::FromTile`]), so an edit reruns exactly the stages downstream of what it
//! touched. Independent branches run in parallel (`rayon::join`); each stage is
//! deterministic, so thread count never changes bytes.

pub mod artifacts;
mod compensation_loop;
pub mod context;
pub mod crosscheck;
pub mod panel;
pub mod stages;
#[cfg(test)]
mod streaming_tests;

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};

use crate::engine::{Artifact, Blob, Engine, Event, Node, Sink, Stage, Status, Store, TileFailure};
use crate::project::{Project, Tile};

pub use context::{FromTile, TileContext};
pub use crosscheck::export_sim;
pub use stages::*;

/// A built tile: the files of its output folder (blobs in the store, copied out by
/// `build::materialise`), figures for status lines and warnings for the human output.
pub struct TileProducts {
    pub files: Vec<(String, Blob)>,
    pub figures: BTreeMap<String, f64>,
    pub warnings: Vec<String>,
    /// What the panel's program and preview take from the tile, when `[panel]` places it.
    pub panel_piece: Option<panel::PanelPieceData>,
}

/// Every stage of a tile, in an order where each comes after the stages it reads. Names,
/// versions and edges come from the [`Stage`] impls.
pub const GRAPH: &[Node] = &[
    Node::of::<TargetStage>(),
    Node::of::<DeconvolveStage>(),
    Node::of::<RecenterStage>(),
    Node::of::<ReferenceStage>(),
    Node::of::<SampleStage>(),
    Node::of::<ArrangeStage>(),
    Node::of::<IntegrateStage>(),
    Node::of::<SurfaceStage>(),
    Node::of::<DropCutterStage>(),
    Node::of::<ToolpathStage>(),
    Node::of::<MilledStage>(),
    Node::of::<PreviewStage>(),
    Node::of::<SimulateStage>(),
    Node::of::<SimulateMilledStage>(),
    Node::of::<CompensateStage>(),
    Node::of::<W1ToTargetStage>(),
    Node::of::<ToolBlindStage>(),
    Node::of::<ImagesStage>(),
    Node::of::<ReportStage>(),
];

/// The [`TileFailure`] of stage `S` of `tile` failing with an error.
fn failed_in<S: Stage>(tile: &str) -> impl FnOnce(crate::engine::StageError) -> TileFailure + '_ {
    move |error| TileFailure {
        tile: tile.to_string(),
        stage: S::NAME.to_string(),
        error,
    }
}

fn value<S: Stage>(tile: &str, a: &Artifact<S>) -> Result<Arc<S::Output>, TileFailure> {
    a.value().map_err(failed_in::<S>(tile))
}

/// [`artifacts::milled_heights`], failing as [`value`] does.
fn milled_heights(
    tile: &str,
    a: &Artifact<MilledStage>,
) -> Result<artifacts::MilledHeights, TileFailure> {
    artifacts::milled_heights(a).map_err(failed_in::<MilledStage>(tile))
}

/// [`artifacts::mapped_toolpath`], failing as [`value`] does.
fn mapped_toolpath(
    tile: &str,
    a: &Artifact<DropCutterStage>,
) -> Result<artifacts::MappedToolpath, TileFailure> {
    artifacts::mapped_toolpath(a).map_err(failed_in::<DropCutterStage>(tile))
}

/// Evaluates stages of one tile: parameters from the tile's context, inputs as given.
struct Wire<'a> {
    engine: &'a Engine<'a>,
    cx: &'a TileContext<'a>,
    /// The tile as events and explain records name it (`<tile>~tool-blind` for the
    /// comparison's second chain).
    label: &'a str,
}

impl Wire<'_> {
    fn eval<S: Stage>(&self, inputs: S::Inputs<'_>) -> Result<Artifact<S>, TileFailure>
    where
        S::Params: FromTile,
    {
        debug_assert!(
            GRAPH.iter().any(|n| n.name == S::NAME),
            "stage `{}` is wired but not in pipeline::GRAPH",
            S::NAME
        );
        let params = S::Params::from_tile(self.cx);
        self.eval_with::<S>(&params, inputs)
    }

    fn eval_with<S: Stage>(
        &self,
        params: &S::Params,
        inputs: S::Inputs<'_>,
    ) -> Result<Artifact<S>, TileFailure> {
        self.engine
            .eval::<S>(self.label, params, &inputs)
            .map_err(|f| TileFailure {
                tile: self.cx.tile.name.clone(),
                ..f
            })
    }
}

/// What one arrangement becomes: heights, the G-code and both simulations.
struct Variant {
    arrange: Artifact<ArrangeStage>,
    integrate: Artifact<IntegrateStage>,
    toolpath: Artifact<ToolpathStage>,
    simulate: Artifact<SimulateStage>,
    simulate_milled: Artifact<SimulateMilledStage>,
    w1_to_target: Artifact<W1ToTargetStage>,
}

/// The comparison's tool-blind chain (issue 12): `arrange` with the tool-blind parameters
/// on the same samples, and the stages the report's figures need after it.
fn tool_blind_chain(
    w: &Wire,
    design: (
        &Artifact<TargetStage>,
        &Artifact<DeconvolveStage>,
        &Artifact<RecenterStage>,
        &Artifact<SampleStage>,
    ),
    reference: &Artifact<ReferenceStage>,
) -> Result<Variant, TileFailure> {
    let (target, deconvolve, recenter, sample) = design;
    let params = ArrangeParams::from_tile(w.cx).tool_blind();
    let blind = compensation_loop::iteration(w, &params, None, sample, reference)?;
    let compensation_loop::Iteration {
        arrange,
        integrate,
        toolpath,
        simulate,
        simulate_milled,
        ..
    } = blind;
    let w1_to_target = w.eval::<W1ToTargetStage>(W1ToTargetIn {
        target,
        deconvolve,
        recenter,
        sample,
        simulate: &simulate,
        simulate_milled: &simulate_milled,
    })?;
    Ok(Variant {
        arrange,
        integrate,
        toolpath,
        simulate,
        simulate_milled,
        w1_to_target,
    })
}

/// Build every stage of one tile.
pub fn build_tile(
    engine: &Engine,
    project: &Project,
    tile: &Tile,
) -> Result<TileProducts, TileFailure> {
    build_tile_in(engine, &tile_context(project, tile)?)
}

/// The tile's context; a failure to resolve it is the `target` stage's.
fn tile_context<'a>(project: &'a Project, tile: &'a Tile) -> Result<TileContext<'a>, TileFailure> {
    TileContext::new(project, tile).map_err(|error| TileFailure {
        tile: tile.name.clone(),
        stage: TargetStage::NAME.into(),
        error,
    })
}

/// A tile's design before any arrangement: what both the tile's own chain and the
/// comparison's tool-blind chain start from.
struct Front {
    target: Artifact<TargetStage>,
    deconvolve: Artifact<DeconvolveStage>,
    recenter: Artifact<RecenterStage>,
    reference: Artifact<ReferenceStage>,
    /// The recentred MFD's samples (the tool-blind comparison's, and iteration 0's).
    first_sample: Artifact<SampleStage>,
}

/// A tile's design up to the iteration the compensation loop keeps: what the build's
/// outputs and `glint export-sim` both start from.
struct Designed {
    front: Front,
    compensated: compensation_loop::Compensated,
}

/// Target → deconvolve → recenter → reference, and the first samples.
fn front(w: &Wire) -> Result<Front, TileFailure> {
    let target = w.eval::<TargetStage>(())?;
    let deconvolve = w.eval::<DeconvolveStage>(DeconvolveIn { target: &target })?;
    let recenter = w.eval::<RecenterStage>(RecenterIn {
        deconvolve: &deconvolve,
    })?;
    let reference = w.eval::<ReferenceStage>(ReferenceIn {
        target: &target,
        deconvolve: &deconvolve,
        recenter: &recenter,
    })?;
    let first_sample = w.eval::<SampleStage>(SampleIn {
        recenter: &recenter,
    })?;
    Ok(Front {
        target,
        deconvolve,
        recenter,
        reference,
        first_sample,
    })
}

/// From the front: arrange → … → simulate-milled, compensated for the tool when the tile
/// is tool-aware.
fn compensated(w: &Wire, f: &Front) -> Result<compensation_loop::Compensated, TileFailure> {
    let d = w.cx.design();
    let iterations = if d.tool_aware {
        d.compensation.iterations
    } else {
        0
    };
    compensation_loop::design_loop(w, &f.recenter, &f.first_sample, &f.reference, iterations)
}

/// Target → … → samples, then arrange → … → simulate-milled, compensated for the tool
/// when the tile is tool-aware.
fn design(w: &Wire) -> Result<Designed, TileFailure> {
    let front = front(w)?;
    let compensated = compensated(w, &front)?;
    Ok(Designed { front, compensated })
}

/// Tiles up to this many facets design their own chain and the tool-blind comparison's
/// side by side: each chain's stages leave part of the second core idle (the arrangement's
/// restarts, the simulations' reductions), and the spiral's tool-aware build is three
/// chains' work against the tool-blind build's one (issue 12 asks for at most 3× its
/// time). A larger tile runs them one after the other, so its peak memory stays one
/// chain's (issue 14: a 300×300 tile within 2 GiB).
const SIDE_BY_SIDE_FACETS: usize = 100 * 100;

/// Build every stage of the tile `cx` describes.
pub fn build_tile_in(engine: &Engine, cx: &TileContext) -> Result<TileProducts, TileFailure> {
    let t = cx.tile.name.as_str();
    let w = Wire {
        engine,
        cx,
        label: t,
    };
    let f = front(&w)?;
    let d = cx.design();
    // The tile's own chain: the compensation loop, then what its outputs need of it.
    let own = || -> Result<_, TileFailure> {
        let compensated = compensated(&w, &f)?;
        let best = &compensated.best;
        let (surface, preview) = rayon::join(
            || {
                w.eval::<SurfaceStage>(SurfaceIn {
                    integrate: &best.integrate,
                })
            },
            || {
                w.eval::<PreviewStage>(PreviewIn {
                    integrate: &best.integrate,
                    milled: &best.milled,
                })
            },
        );
        let (surface, preview) = (surface?, preview?);
        let w1_to_target = w.eval::<W1ToTargetStage>(W1ToTargetIn {
            target: &f.target,
            deconvolve: &f.deconvolve,
            recenter: &f.recenter,
            sample: best.sample.as_ref().unwrap_or(&f.first_sample),
            simulate: &best.simulate,
            simulate_milled: &best.simulate_milled,
        })?;
        Ok((compensated, surface, preview, w1_to_target))
    };
    // The comparison's tool-blind chain, from the first samples.
    let blind_label = format!("{t}~tool-blind");
    let blind = || -> Result<Option<Variant>, TileFailure> {
        if !d.tool_aware {
            return Ok(None);
        }
        let wb = Wire {
            engine,
            cx,
            label: &blind_label,
        };
        let design = (&f.target, &f.deconvolve, &f.recenter, &f.first_sample);
        tool_blind_chain(&wb, design, &f.reference).map(Some)
    };
    let [w_facets, h_facets] = *cx.tile.facets;
    // Either way a failure of the tile's own chain is the one reported.
    let (own, blind) = if d.tool_aware && w_facets * h_facets <= SIDE_BY_SIDE_FACETS {
        let (own, blind) = rayon::join(own, blind);
        (own?, blind?)
    } else {
        let own = own()?;
        (own, blind()?)
    };
    let (compensated, surface, preview, w1_to_target) = own;
    let Front {
        target,
        deconvolve,
        recenter,
        reference,
        first_sample,
    } = f;
    let compensation_loop::Iteration {
        sample: compensated_sample,
        arrange,
        integrate,
        dropcutter,
        toolpath,
        milled,
        simulate,
        simulate_milled,
    } = compensated.best;
    let sample = compensated_sample.as_ref().unwrap_or(&first_sample);
    let tool_blind = w.eval::<ToolBlindStage>(match &blind {
        Some(b) => ToolBlindIn {
            arrange: &b.arrange,
            integrate: &b.integrate,
            toolpath: &b.toolpath,
            simulate: &b.simulate,
            simulate_milled: &b.simulate_milled,
            w1_to_target: &b.w1_to_target,
        },
        None => ToolBlindIn {
            arrange: &arrange,
            integrate: &integrate,
            toolpath: &toolpath,
            simulate: &simulate,
            simulate_milled: &simulate_milled,
            w1_to_target: &w1_to_target,
        },
    })?;

    let images = w.eval::<ImagesStage>(ImagesIn {
        target: &target,
        deconvolve: &deconvolve,
        recenter: &recenter,
        sample,
        arrange: &arrange,
        integrate: &integrate,
        milled: &milled,
        reference: &reference,
        simulate: &simulate,
        simulate_milled: &simulate_milled,
    })?;
    let mut report_params = ReportParams::from_tile(cx);
    report_params.compensation.value = compensated.log;
    let report = w.eval_with::<ReportStage>(
        &report_params,
        ReportIn {
            target: &target,
            deconvolve: &deconvolve,
            recenter: &recenter,
            sample,
            arrange: &arrange,
            integrate: &integrate,
            surface: &surface,
            toolpath: &toolpath,
            simulate: &simulate,
            simulate_milled: &simulate_milled,
            w1_to_target: &w1_to_target,
            images: &images,
            tool_blind: &tool_blind,
        },
    )?;

    let surface_v = value(t, &surface)?;
    let report_v = value(t, &report)?;
    let mut files: Vec<(String, Blob)> = vec![
        (format!("{t}.gcode"), value(t, &toolpath)?.gcode),
        (format!("{t}.glb"), *value(t, &preview)?),
        (format!("{t}.stl"), surface_v.stl),
        (format!("{t}-height.png"), surface_v.height_png16),
    ];
    files.extend(value(t, &images)?.files.iter().cloned());
    files.extend(report_v.files.iter().cloned());
    files.sort_by(|a, b| a.0.cmp(&b.0));
    let placed = cx
        .project
        .panel
        .as_ref()
        .is_some_and(|p| p.placements.iter().any(|pl| pl.name == *t));
    let panel_piece = if placed {
        Some(panel::PanelPieceData {
            toolpath: Arc::new(mapped_toolpath(t, &dropcutter)?),
            integrated: value(t, &integrate)?,
            minutes: value(t, &toolpath)?.stats.minutes_total,
            design: dropcutter.digest,
            integrated_digest: integrate.digest,
        })
    } else {
        None
    };
    Ok(TileProducts {
        files,
        figures: report_v.figures.clone(),
        warnings: report_v.warnings.clone(),
        panel_piece,
    })
}

/// A digest of every setting the design chain reads, `target` through `dropcutter`: tiles
/// with equal signatures reach equal keys for all those stages whatever their names (the
/// keys hash exactly these parameters and the chain's own outputs), so they are one design.
/// The build uses it only to schedule (each design first, its copies after) and to start
/// the panel early, which it checks against the built tiles: it never changes a byte.
pub fn design_signature(cx: &TileContext) -> crate::engine::Digest {
    fn add<S: Stage>(h: &mut blake3::Hasher, cx: &TileContext)
    where
        S::Params: FromTile,
    {
        let params = crate::engine::flatten_params(&S::Params::from_tile(cx));
        h.update(S::NAME.as_bytes());
        h.update(&[0]);
        h.update(
            serde_json::to_string(&params)
                .expect("params serialise")
                .as_bytes(),
        );
        h.update(&[0]);
    }
    let mut h = blake3::Hasher::new();
    add::<TargetStage>(&mut h, cx);
    add::<DeconvolveStage>(&mut h, cx);
    add::<RecenterStage>(&mut h, cx);
    add::<SampleStage>(&mut h, cx);
    add::<ArrangeStage>(&mut h, cx);
    add::<IntegrateStage>(&mut h, cx);
    add::<DropCutterStage>(&mut h, cx);
    h.finalize()
}

/// Collects which stages are fresh, for `glint graph`.
struct FreshSink(Mutex<BTreeMap<(String, String), Status>>);

impl Sink for FreshSink {
    fn event(&self, e: &Event) {
        if let Event::Stage {
            tile,
            stage,
            status,
            ..
        } = e
        {
            self.0
                .lock()
                .expect("fresh")
                .insert((tile.clone(), stage.clone()), *status);
        }
    }
}

/// The stage graph as Graphviz DOT: one cluster per tile, stages marked fresh (green) or
/// stale (grey, dashed). Staleness is found without running anything: a dry run walks the
/// graph while the cache has every answer.
pub fn graph_dot(
    project: &Project,
    cache: &Path,
) -> Result<String, crate::engine::store::StoreError> {
    // The dry run reads objects (and touches them for gc), so it holds the lock like a build.
    let (store, _lock) = Store::open_locked(cache, || {
        eprintln!("glint: waiting for a build to release the cache lock")
    })?;
    let sink = FreshSink(Mutex::new(BTreeMap::new()));
    let engine = Engine {
        store,
        project: project.file.project.name.clone(),
        sink: &sink,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: true,
        remote: None,
        inflight: Default::default(),
    };
    for tile in &project.tiles {
        // A dry run stops each branch at its first stage without a cached answer.
        let _ = build_tile(&engine, project, tile);
    }
    let fresh = sink.0.into_inner().expect("fresh");
    let mut dot = String::from("digraph glint {\n  rankdir=LR;\n  node [shape=box, style=\"rounded,filled\", fontname=\"Helvetica\"];\n");
    for tile in &project.tiles {
        let id = |s: &str| format!("\"{}/{}\"", tile.name, s);
        dot.push_str(&format!(
            "  subgraph \"cluster_{0}\" {{\n    label=\"tile {0}\";\n",
            tile.name
        ));
        for Node { name: stage, .. } in GRAPH {
            let is_fresh = fresh.contains_key(&(tile.name.clone(), stage.to_string()));
            let (mark, attrs) = if is_fresh {
                ("fresh", "fillcolor=\"#c8f0c8\"")
            } else {
                (
                    "stale",
                    "fillcolor=\"#eeeeee\", style=\"rounded,filled,dashed\"",
                )
            };
            dot.push_str(&format!(
                "    {} [label=\"{stage}\\n{mark}\", {attrs}];\n",
                id(stage)
            ));
        }
        for node in GRAPH {
            for input in node.inputs {
                dot.push_str(&format!("    {} -> {};\n", id(input), id(node.name)));
            }
        }
        dot.push_str("  }\n");
    }
    dot.push_str("}\n");
    Ok(dot)
}
