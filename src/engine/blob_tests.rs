//! Blobs through the engine: a failed write leaves nothing visible, a damaged blob is a miss
//! that reruns the stage, and a hit gives back the very bytes.

use super::*;
use crate::engine::{Engine, Event, InFlight, Sink, Stage, StageCtx, Status};
use std::cell::Cell;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

thread_local! {
    /// Runs on this test's thread (stages run on the thread that evaluates them).
    static RUNS: Cell<u32> = const { Cell::new(0) };
}

#[derive(serde::Serialize)]
struct P {
    /// Lines to write; the stage fails after writing this many when `fail`.
    lines: usize,
    fail: bool,
}

/// A "program" of numbered lines, streamed as a blob (larger than the store's copy buffer).
struct Program;
impl Stage for Program {
    const NAME: &'static str = "program";
    const VERSION: u32 = 1;
    type Params = P;
    type Inputs<'a> = ();
    type Output = (Blob, u64);
    fn run(p: &P, _: &(), ctx: &StageCtx) -> Result<(Blob, u64), StageError> {
        RUNS.with(|r| r.set(r.get() + 1));
        let (blob, count) = ctx.blob(|w| {
            for i in 0..p.lines {
                writeln!(w, "G1 X{i}.000 Y{}.500", p.lines - i).map_err(write_failed)?;
            }
            if p.fail {
                return Err(StageError::Failed("unsafe move after the last line".into()));
            }
            Ok(p.lines as u64)
        })?;
        Ok((blob, count))
    }
}

fn expected(lines: usize) -> Vec<u8> {
    (0..lines)
        .flat_map(|i| format!("G1 X{i}.000 Y{}.500\n", lines - i).into_bytes())
        .collect()
}

struct Collect(std::sync::Mutex<Vec<Event>>);
impl Sink for Collect {
    fn event(&self, e: &Event) {
        self.0.lock().unwrap().push(e.clone());
    }
}

fn engine<'s>(store: &Store, sink: &'s Collect) -> Engine<'s> {
    Engine {
        store: store.clone(),
        project: "p".into(),
        sink,
        cancel: Arc::new(AtomicBool::new(false)),
        dry_run: false,
        remote: None,
        inflight: InFlight::default(),
    }
}

/// Every visible object file (temporary files excluded) under `cas/`.
fn objects(root: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    super::super::store::tests_walk(&root.join("cas"), &mut out);
    out
}

fn read(store: &Store, blob: &Blob) -> Vec<u8> {
    let mut bytes = Vec::new();
    copy_blob(store, blob, &mut bytes).unwrap();
    bytes
}

#[test]
fn a_failed_blob_write_leaves_no_object_and_no_entry() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let sink = Collect(Default::default());
    let e = engine(&store, &sink);
    let p = P {
        lines: 40_000,
        fail: true,
    };
    assert!(e.eval::<Program>("t", &p, &()).is_err());
    assert!(objects(dir.path()).is_empty(), "no object became visible");
    let leftovers = std::fs::read_dir(dir.path().join("cas"))
        .unwrap()
        .flatten()
        .filter(|f| f.file_name().to_string_lossy().starts_with(".tmp-"))
        .count();
    assert_eq!(leftovers, 0, "the temporary file was deleted");
    assert!(
        !dir.path().join("ac").exists(),
        "no action entry was written"
    );
}

#[test]
fn a_damaged_blob_is_a_miss_that_reruns_the_stage() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let sink = Collect(Default::default());
    let e = engine(&store, &sink);
    let p = P {
        lines: 40_000,
        fail: false,
    };
    let runs = || RUNS.with(Cell::get);
    let before = runs();
    let a = e.eval::<Program>("t", &p, &()).unwrap();
    let (blob, count) = *a.value().unwrap();
    assert_eq!(count, 40_000);
    assert_eq!(blob.len(), expected(40_000).len() as u64);
    assert_eq!(read(&store, &blob), expected(40_000));
    // A hit: the blob is re-hashed, not rewritten.
    let b = e.eval::<Program>("t", &p, &()).unwrap();
    assert_eq!((b.digest, runs() - before), (a.digest, 1));
    // One flipped byte in the blob (not in the output object, which stays intact).
    let hex = blob.digest().to_hex();
    let path = dir.path().join("cas").join(&hex[..2]).join(hex.as_str());
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[70_000] ^= 0x20;
    std::fs::write(&path, &bytes).unwrap();
    let mut copied = Vec::new();
    assert!(
        copy_blob(&store, &blob, &mut copied).is_err() && copied.len() < bytes.len(),
        "a damaged blob is never copied out whole"
    );
    let c = e.eval::<Program>("t", &p, &()).unwrap();
    assert_eq!(runs() - before, 2, "the damaged blob made the hit a miss");
    assert_eq!(c.digest, a.digest);
    assert_eq!(read(&store, &blob), expected(40_000), "rebuilt intact");
    let events = sink.0.lock().unwrap();
    assert!(events.iter().any(|e| matches!(e,
        Event::CacheCorrupt { object, .. } if *object == hex.to_string())));
    let statuses: Vec<_> = events
        .iter()
        .filter_map(|e| match e {
            Event::Stage { status, .. } => Some(*status),
            _ => None,
        })
        .collect();
    assert_eq!(statuses, [Status::Built, Status::Fresh, Status::Built]);
    // A missing blob is a plain miss too.
    std::fs::remove_file(&path).unwrap();
    drop(events);
    e.eval::<Program>("t", &p, &()).unwrap();
    assert_eq!(runs() - before, 3);
}

#[test]
fn a_mapped_blob_is_its_bytes_and_a_damaged_or_missing_one_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    let sink = BlobSink::new(&store);
    let bytes: Vec<u8> = (0..300_000u32)
        .flat_map(|i| (i as f32).to_le_bytes())
        .collect();
    let blob = sink.bytes(&bytes).unwrap();
    let mapped = map_blob(&store, &blob).unwrap();
    assert_eq!(mapped.bytes(), &bytes[..]);
    assert!(cfg!(not(unix)) || mapped.is_mapped());
    drop(mapped);
    // An empty blob is not mapped (a zero-length map fails) but reads as empty.
    let empty = sink.bytes(&[]).unwrap();
    assert!(map_blob(&store, &empty).unwrap().bytes().is_empty());

    let hex = blob.digest().to_hex();
    let object = dir.path().join("cas").join(&hex[..2]).join(hex.as_str());
    let mut damaged = bytes.clone();
    damaged[123_457] ^= 1;
    std::fs::write(&object, &damaged).unwrap();
    let e = map_blob(&store, &blob).err().expect("damaged");
    assert_eq!(e.kind(), io::ErrorKind::InvalidData);
    std::fs::write(&object, &bytes[..bytes.len() - 4]).unwrap();
    assert!(map_blob(&store, &blob).is_err(), "short");
    std::fs::remove_file(&object).unwrap();
    let e = map_blob(&store, &blob).err().expect("missing");
    assert_eq!(e.kind(), io::ErrorKind::NotFound);
}
