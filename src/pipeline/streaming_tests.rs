//! The tile's large files reach the output folder through blobs: the G-code streamed into
//! the store is the program `write_gcode` writes into memory, and a damaged program in the
//! cache is rebuilt, never handed on.

use super::*;
use crate::engine::blob::copy_blob;
use crate::engine::InFlight;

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

#[test]
fn the_streamed_program_is_write_gcode_into_memory_and_a_damaged_one_is_rebuilt() {
    let project = tiny();
    let cx = TileContext::new(&project, &project.tiles[0]).unwrap();
    let cache = tempfile::tempdir().unwrap();
    let store = Store::open(cache.path()).unwrap();
    let events = Events(Mutex::new(Vec::new()));
    let engine = Engine {
        store: store.clone(),
        project: "tiny".into(),
        sink: &events,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: false,
        remote: None,
        inflight: InFlight::default(),
    };
    let w = Wire {
        engine: &engine,
        cx: &cx,
        label: "t",
    };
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
    let toolpath_in = ToolpathIn {
        dropcutter: &dropcutter,
        integrate: &integrate,
    };
    let toolpath = w.eval::<ToolpathStage>(toolpath_in).unwrap();
    let program = toolpath.value().unwrap().gcode;

    let p = ToolpathParams::from_tile(&cx);
    let mut in_memory = Vec::new();
    let stats = crate::machining::write_gcode(
        &dropcutter.value().unwrap(),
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
    let hex = program.digest().to_hex();
    let object = cache.path().join("cas").join(&hex[..2]).join(hex.as_str());
    let mut bytes = std::fs::read(&object).unwrap();
    let at = bytes.len() / 2;
    bytes[at] = if bytes[at] == b'1' { b'2' } else { b'1' };
    std::fs::write(&object, &bytes).unwrap();
    let again = w.eval::<ToolpathStage>(toolpath_in).unwrap();
    assert_eq!(again.digest, toolpath.digest);
    assert_eq!(read(&store, &program), in_memory);
    let seen = events.0.lock().unwrap();
    assert!(seen.iter().any(|e| matches!(e,
        Event::CacheCorrupt { stage, object, .. }
            if stage == "toolpath" && *object == hex.to_string())));
    assert!(
        matches!(seen.last(), Some(Event::Stage { stage, status: Status::Built, .. })
        if stage == "toolpath")
    );
}
