//! The tile's large files reach the output folder through blobs: the G-code streamed into
//! the store is the program `write_gcode` writes into memory, the drop-cutter's streamed
//! lines are the toolpath computed in memory, and a damaged blob in the cache is rebuilt,
//! never handed on.

use super::*;
use crate::engine::blob::copy_blob;
use crate::engine::InFlight;
use std::path::PathBuf;

struct Events(Mutex<Vec<Event>>);
impl Sink for Events {
    fn event(&self, e: &Event) {
        self.0.lock().unwrap().push(e.clone());
    }
}

fn tiny() -> Project {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tiny.toml");
    crate::project::load(&path).expect("the tiny project loads")
}

fn read(store: &Store, blob: &Blob) -> Vec<u8> {
    let mut bytes = Vec::new();
    copy_blob(store, blob, &mut bytes).expect("blob is intact");
    bytes
}

/// Change one byte of `blob`'s object in the store's folder (`cache`) with `flip`, in
/// place, as a failing disk would; returns the object's path.
fn damage(cache: &Path, blob: &Blob, at: fn(usize) -> usize, flip: fn(u8) -> u8) -> PathBuf {
    let hex = blob.digest().to_hex();
    let object = cache.join("cas").join(&hex[..2]).join(hex.as_str());
    let mut bytes = std::fs::read(&object).unwrap();
    let i = at(bytes.len());
    bytes[i] = flip(bytes[i]);
    std::fs::write(&object, &bytes).unwrap();
    object
}

/// The engine reported `blob` of `stage` as corrupt, and its last event is `stage` built.
fn assert_corrupt_then_rebuilt(events: &Events, stage_name: &str, blob: &Blob) {
    let hex = blob.digest().to_hex().to_string();
    let seen = events.0.lock().unwrap();
    assert!(seen.iter().any(|e| matches!(e,
        Event::CacheCorrupt { stage, object, .. } if stage == stage_name && *object == hex)));
    assert!(
        matches!(seen.last(), Some(Event::Stage { stage, status: Status::Built, .. })
        if stage == stage_name)
    );
}

/// The tile's stages up to the drop-cutter.
fn drop_cutter_chain(w: &Wire) -> (Artifact<IntegrateStage>, Artifact<DropCutterStage>) {
    let target = w.eval::<TargetStage>(()).unwrap();
    let deconvolve = w
        .eval::<DeconvolveStage>(DeconvolveIn { target: &target })
        .unwrap();
    let recenter = w
        .eval::<RecenterStage>(RecenterIn {
            deconvolve: &deconvolve,
        })
        .unwrap();
    let sample = w
        .eval::<SampleStage>(SampleIn {
            recenter: &recenter,
        })
        .unwrap();
    let arrange = w
        .eval::<ArrangeStage>(ArrangeIn { sample: &sample })
        .unwrap();
    let integrate = w
        .eval::<IntegrateStage>(IntegrateIn { arrange: &arrange })
        .unwrap();
    let dropcutter = w
        .eval::<DropCutterStage>(DropCutterIn {
            integrate: &integrate,
        })
        .unwrap();
    (integrate, dropcutter)
}

/// An engine over `store` that records its events in `events`.
fn engine<'a>(store: &Store, events: &'a Events) -> Engine<'a> {
    Engine {
        store: store.clone(),
        project: "tiny".into(),
        sink: events,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: false,
        remote: None,
        inflight: InFlight::default(),
    }
}

#[test]
fn the_streamed_program_is_write_gcode_into_memory_and_a_damaged_one_is_rebuilt() {
    let project = tiny();
    let cx = TileContext::new(&project, &project.tiles[0]).unwrap();
    let cache = tempfile::tempdir().unwrap();
    let store = Store::open(cache.path()).unwrap();
    let events = Events(Mutex::new(Vec::new()));
    let engine = engine(&store, &events);
    let w = Wire {
        engine: &engine,
        cx: &cx,
        label: "t",
    };
    let (integrate, dropcutter) = drop_cutter_chain(&w);
    let toolpath_in = ToolpathIn {
        dropcutter: &dropcutter,
        integrate: &integrate,
    };
    let toolpath = w.eval::<ToolpathStage>(toolpath_in).unwrap();
    let program = toolpath.value().unwrap().gcode;

    let p = ToolpathParams::from_tile(&cx);
    let mut in_memory = Vec::new();
    let stats = crate::machining::write_gcode(
        &artifacts::mapped_toolpath(&dropcutter).unwrap().view(),
        &integrate.value().unwrap().facets,
        &p.tool.to_tool(p.units.mm()),
        &p.gcode_params(),
        &p.limits(),
        &mut in_memory,
    )
    .unwrap();
    assert!(stats.lines_total > 100, "a real program");
    assert_eq!(read(&store, &program), in_memory);
    assert_eq!(program.len(), in_memory.len() as u64);
    assert_eq!(program.digest(), blake3::hash(&in_memory));
    assert_eq!(toolpath.value().unwrap().stats, stats);

    // Damage the program in the cache: the next evaluation rebuilds it.
    damage(
        cache.path(),
        &program,
        |n| n / 2,
        |b| if b == b'1' { b'2' } else { b'1' },
    );
    let again = w.eval::<ToolpathStage>(toolpath_in).unwrap();
    assert_eq!(again.digest, toolpath.digest);
    assert_eq!(read(&store, &program), in_memory);
    assert_corrupt_then_rebuilt(&events, "toolpath", &program);
}

#[test]
fn the_milled_raster_is_read_mapped_as_computed_and_a_damaged_one_is_rebuilt() {
    let project = tiny();
    let cx = TileContext::new(&project, &project.tiles[0]).unwrap();
    let cache = tempfile::tempdir().unwrap();
    let store = Store::open(cache.path()).unwrap();
    let events = Events(Mutex::new(Vec::new()));
    let engine = engine(&store, &events);
    let w = Wire {
        engine: &engine,
        cx: &cx,
        label: "t",
    };
    let (_, dropcutter) = drop_cutter_chain(&w);
    let milled_in = MilledIn {
        dropcutter: &dropcutter,
    };
    let milled = w.eval::<MilledStage>(milled_in).unwrap();

    // The raster the core computes whole in memory, with the stage's parameters.
    let p = <MilledStage as Stage>::Params::from_tile(&cx);
    let r = &p.raster;
    let step = if *r.milled_step > 0.0 {
        *r.milled_step
    } else {
        r.step_along.max(*r.step_across)
    };
    let mm = r.units.mm();
    let whole = crate::machining::milled_surface(
        &artifacts::mapped_toolpath(&dropcutter).unwrap().view(),
        &p.tool.to_tool(mm),
        step * mm,
    )
    .unwrap();
    assert!(whole.nx * whole.ny > 1000, "a real raster");
    let heights = artifacts::milled_heights(&milled).unwrap();
    assert!(cfg!(not(unix)) || heights.is_mapped(), "read through a map");
    assert_eq!(heights.view(), whole.view());
    let le: Vec<u8> = whole.z_mm.iter().flat_map(|z| z.to_le_bytes()).collect();
    assert_eq!(heights.bytes(), &le[..]);
    drop(heights);

    // Damage the raster in the cache: reading it fails, and the next evaluation rebuilds it.
    let blob = milled.value().unwrap().heights;
    let object = damage(cache.path(), &blob, |n| n / 2 + 1, |b| b ^ 0x40);
    let err = artifacts::milled_heights(&milled)
        .err()
        .expect("a damaged raster is no view");
    assert!(err.to_string().contains("damaged"), "{err}");
    let again = w.eval::<MilledStage>(milled_in).unwrap();
    assert_eq!(again.digest, milled.digest);
    assert_eq!(
        artifacts::milled_heights(&again).unwrap().view(),
        whole.view()
    );
    assert_corrupt_then_rebuilt(&events, "milled", &blob);

    // A missing raster: an error to read, rebuilt by the next evaluation.
    std::fs::remove_file(&object).unwrap();
    assert!(artifacts::milled_heights(&again).is_err());
    let third = w.eval::<MilledStage>(milled_in).unwrap();
    assert_eq!(third.digest, milled.digest);
    assert_eq!(
        artifacts::milled_heights(&third).unwrap().view(),
        whole.view()
    );
}

#[test]
fn the_toolpath_is_read_mapped_as_computed_and_a_damaged_one_is_rebuilt() {
    let project = tiny();
    let cx = TileContext::new(&project, &project.tiles[0]).unwrap();
    let cache = tempfile::tempdir().unwrap();
    let store = Store::open(cache.path()).unwrap();
    let events = Events(Mutex::new(Vec::new()));
    let engine = engine(&store, &events);
    let w = Wire {
        engine: &engine,
        cx: &cx,
        label: "t",
    };
    let (integrate, dropcutter) = drop_cutter_chain(&w);

    // The toolpath the core computes whole in memory, with the stage's parameters.
    let p = <DropCutterStage as Stage>::Params::from_tile(&cx);
    let mm = p.units.mm();
    let whole = crate::types::no_progress(|pr| {
        crate::machining::drop_cutter_reduced(
            &integrate.value().unwrap().facets,
            &p.tool.to_tool(mm),
            &p.path_params(),
            *p.tolerance * mm,
            pr,
        )
    })
    .unwrap();
    assert!(whole.view().point_count() > 1000, "a real toolpath");
    let out = dropcutter.value().unwrap();
    assert_eq!(out.meta, whole.meta);
    assert_eq!(read(&store, &out.lines), whole.bytes());
    let mapped = artifacts::mapped_toolpath(&dropcutter).unwrap();
    assert!(cfg!(not(unix)) || mapped.is_mapped(), "read through a map");
    let lines = |v: crate::machining::ToolpathView| -> Vec<Vec<[f64; 3]>> {
        v.passes()
            .flat_map(|p| p.lines())
            .map(<[_]>::to_vec)
            .collect()
    };
    assert_eq!(lines(mapped.view()), lines(whole.view()));
    drop(mapped);

    // Damage the lines in the cache: reading them fails, the next evaluation rebuilds them.
    let object = damage(cache.path(), &out.lines, |n| n / 2 + 3, |b| b ^ 0x10);
    let err = artifacts::mapped_toolpath(&dropcutter)
        .err()
        .expect("a damaged toolpath is no view");
    assert!(err.to_string().contains("damaged"), "{err}");
    let dropcutter_in = DropCutterIn {
        integrate: &integrate,
    };
    let again = w.eval::<DropCutterStage>(dropcutter_in).unwrap();
    assert_eq!(again.digest, dropcutter.digest);
    let view = artifacts::mapped_toolpath(&again).unwrap();
    assert_eq!(lines(view.view()), lines(whole.view()));
    drop(view);
    assert_corrupt_then_rebuilt(&events, "dropcutter", &out.lines);

    // Missing lines: an error to read, rebuilt by the next evaluation.
    std::fs::remove_file(&object).unwrap();
    assert!(artifacts::mapped_toolpath(&again).is_err());
    let third = w.eval::<DropCutterStage>(dropcutter_in).unwrap();
    assert_eq!(third.digest, dropcutter.digest);
    assert_eq!(read(&store, &third.value().unwrap().lines), whole.bytes());
}
