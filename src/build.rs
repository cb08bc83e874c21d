//! A build: load → evaluate every tile's stages → materialise outputs.
//!
//! This is the edge between the pure pipeline and the file system. Invariants:
//! - outputs are written only after a tile's every stage succeeded;
//! - a tile folder is replaced as a whole: the new folder is assembled beside it and swapped
//!   in with one atomic `renameat2(RENAME_EXCHANGE)` (two renames where that is missing), so
//!   a reader sees the old folder or the new one, never a mixture or a half-written file;
//! - a failed or cancelled tile leaves its previous folder untouched;
//! - the files are blobs in the store (`engine::blob`), copied into the staging folder
//!   through a buffer and re-hashed on the way: a file is never held whole in memory, and a
//!   blob damaged since the stage's hit check fails the copy (the old folder stays);
//! - nothing in an output folder depends on timing or thread count (timings go to the event
//!   stream and the cache's build log, not into reports).

use std::collections::BTreeMap;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::Serialize;

use crate::engine::{
    remote::Remote, store, Blob, Digest, Engine, Event, Sink, Source, Status, Store, TileFailure,
};
use crate::pipeline::{self, panel::PanelPieceData, TileContext};
use crate::project::{self, Project, Tile};

/// Where a build reads and writes.
#[derive(Debug, Clone, Default)]
pub struct BuildOptions {
    /// Output folder of the project (default: `out/<name>` at the repository root, or
    /// `[project] output`).
    pub out: Option<PathBuf>,
    /// Cache folder (default: `cache/` at the repository root).
    pub cache: Option<PathBuf>,
    /// Build only these tiles (all when empty).
    pub tiles: Vec<String>,
    /// A shared cache behind the local one (command line and environment only).
    pub remote: Option<crate::engine::remote::RemoteConfig>,
}

/// The result of one tile.
#[derive(Debug, Clone, Serialize)]
pub struct TileResult {
    pub tile: String,
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Key figures for status lines (A_v, valleys, fidelity, …).
    pub figures: BTreeMap<String, f64>,
    /// Things the user must know although the tile built (mass lost at the slope limit).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<String>,
    pub out_dir: PathBuf,
    /// A setting the design could not meet, placed in the project file (exit 2).
    #[serde(skip)]
    pub setting_error: Option<crate::project::Diagnostic>,
}

/// What a build did.
#[derive(Debug, Clone, Serialize)]
pub struct BuildSummary {
    pub success: bool,
    pub cancelled: bool,
    pub built: usize,
    /// Fresh stages, whether found locally or downloaded.
    pub fresh: usize,
    /// Of the fresh stages, those downloaded from the remote cache.
    pub remote: usize,
    pub ms: f64,
    pub tiles: Vec<TileResult>,
    /// The panel's program, preview and page, when `[panel]` is set and its tiles built.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub panel: Option<PanelResult>,
}

/// What a build made of `[panel]`.
#[derive(Debug, Clone, Serialize)]
pub struct PanelResult {
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Tiles placed, and how many distinct designs (toolpaths) they are.
    pub tiles: usize,
    pub distinct: usize,
    /// The program's estimated minutes and lines (0 when it failed).
    pub minutes: f64,
    pub lines: u64,
    /// `panel.gcode`, `panel.glb` and `panel.html` are in this folder.
    pub out_dir: PathBuf,
}

impl BuildSummary {
    /// The `{"reason":"build-finished",…}` event of `--message-format json`.
    pub fn finished_event(&self) -> serde_json::Value {
        serde_json::json!({
            "reason": "build-finished", "success": self.success, "cancelled": self.cancelled,
            "built": self.built, "fresh": self.fresh, "remote": self.remote, "ms": self.ms, "tiles": self.tiles,
            "panel": self.panel,
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(transparent)]
    Store(#[from] store::StoreError),
    #[error("output folder {path}: {source}")]
    Output { path: PathBuf, source: io::Error },
    #[error(transparent)]
    UnsafeFolder(project::files::UnsafeFolder),
}

/// Default output and cache folders for a project (DESIGN.md §4).
pub fn default_dirs(project: &Project) -> (PathBuf, PathBuf) {
    let root = project::repository_root(&project.dir);
    let out = match &project.file.project.output {
        Some(o) => project.dir.join(o),
        None => root.join("out").join(&project.file.project.name),
    };
    (out, default_cache(&project.dir))
}

/// The default cache for work in `dir`: `cache/` at its repository root. Every subcommand
/// uses this one rule (`glint cache` from a subfolder finds the same cache as `build`).
pub fn default_cache(dir: &Path) -> PathBuf {
    project::repository_root(dir).join("cache")
}

/// Counts stage statuses while forwarding events.
struct Counting<'a> {
    inner: &'a dyn Sink,
    /// (built, fresh, of which remote).
    counts: Mutex<(usize, usize, usize)>,
    log: Mutex<Vec<Event>>,
}

impl Sink for Counting<'_> {
    fn event(&self, e: &Event) {
        if let Event::Stage { status, source, .. } = e {
            let mut c = self.counts.lock().expect("counts");
            match status {
                Status::Built => c.0 += 1,
                Status::Fresh => c.1 += 1,
            }
            if *source == Source::Remote {
                c.2 += 1;
            }
        }
        self.log.lock().expect("log").push(e.clone());
        self.inner.event(e);
    }
    fn progress(&self, tile: &str, stage: &str, f: f64) {
        self.inner.progress(tile, stage, f);
    }
}

/// Build a loaded project.
pub fn build(
    project: &Project,
    opts: &BuildOptions,
    sink: &dyn Sink,
    cancel: Arc<AtomicBool>,
) -> Result<BuildSummary, BuildError> {
    let start = Instant::now();
    let (default_out, default_cache) = default_dirs(project);
    let out_dir = opts.out.clone().unwrap_or(default_out);
    let cache_dir = opts.cache.clone().unwrap_or(default_cache);
    for (what, dir) in [("output", &out_dir), ("cache", &cache_dir)] {
        project::files::check_write_folder(what, dir, &project.dir)
            .map_err(BuildError::UnsafeFolder)?;
    }
    let (store, _lock) = Store::open_locked(&cache_dir, || {
        eprintln!("glint: waiting for another build to release the cache lock")
    })?;
    let counting = Counting {
        inner: sink,
        counts: Mutex::new((0, 0, 0)),
        log: Mutex::new(Vec::new()),
    };
    let remote = opts.remote.clone().map(Remote::new);
    let engine = Engine {
        store: store.clone(),
        project: project.file.project.name.clone(),
        sink: &counting,
        cancel: cancel.clone(),
        dry_run: false,
        remote: remote.as_ref(),
        inflight: Default::default(),
    };
    let selected: Vec<_> = project
        .tiles
        .iter()
        .filter(|t| opts.tiles.is_empty() || opts.tiles.contains(&t.name))
        .collect();
    let panel_wanted = project.panel.as_ref().filter(|p| {
        // Written when every tile it places was built now (`--tile` may select others).
        p.placements
            .iter()
            .all(|pl| selected.iter().any(|t| t.name == pl.name))
    });
    // Staging leftovers of a killed build go before anything is written (tiles and the
    // panel's temporary program are written while others still build).
    remove_leftovers(&out_dir);
    let plan = Schedule::of(project, &selected);
    let slots: Vec<Mutex<Option<Done>>> = selected.iter().map(|_| Mutex::new(None)).collect();
    let firsts_left = AtomicUsize::new(plan.firsts);
    let early_panel: Mutex<Option<EarlyPanel>> = Mutex::new(None);
    // Every design first, its copies after (FIFO, so both threads take the distinct designs
    // before any copy that would wait on one); each tile writes its folder as it finishes.
    // Once every design is built, the panel's program is made from them while the copies
    // (which only add their named program and report) still build.
    rayon::scope_fifo(|s| {
        for &i in &plan.order {
            let (engine, slots, plan, out_dir) = (&engine, &slots, &plan, &out_dir);
            let (firsts_left, early_panel, selected) = (&firsts_left, &early_panel, &selected);
            s.spawn_fifo(move |_| {
                let tile = selected[i];
                let done = match pipeline::build_tile(engine, project, tile) {
                    Ok(mut products) => Done {
                        piece: products.panel_piece.take(),
                        written: materialise(&engine.store, out_dir, &tile.name, &products.files),
                        result: Ok((products.figures, products.warnings)),
                    },
                    Err(f) => Done {
                        piece: None,
                        written: Ok(()),
                        result: Err(f),
                    },
                };
                *slots[i].lock().expect("slot") = Some(done);
                let last_first =
                    plan.first_of[i] == i && firsts_left.fetch_sub(1, Ordering::AcqRel) == 1;
                if let (true, Some(panel)) = (last_first, panel_wanted) {
                    *early_panel.lock().expect("panel") =
                        EarlyPanel::make(project, out_dir, panel, selected, plan, slots);
                }
            });
        }
    });

    let mut tiles = Vec::new();
    let mut cancelled = false;
    let mut pieces = BTreeMap::new();
    for (tile, slot) in selected.iter().zip(slots) {
        let dir = out_dir.join(&tile.name);
        let done = slot
            .into_inner()
            .expect("slot")
            .expect("every tile's job ran");
        match done.result {
            Ok((figures, warnings)) => {
                if let Some(piece) = done.piece {
                    pieces.insert(tile.name.clone(), piece);
                }
                done.written.map_err(|source| BuildError::Output {
                    path: dir.clone(),
                    source,
                })?;
                tiles.push(TileResult {
                    tile: tile.name.clone(),
                    ok: true,
                    error: None,
                    figures,
                    warnings,
                    out_dir: dir,
                    setting_error: None,
                });
            }
            Err(f) => {
                cancelled |= matches!(f.error, crate::engine::StageError::Cancelled);
                tiles.push(TileResult {
                    tile: tile.name.clone(),
                    ok: false,
                    error: Some(f.to_string()),
                    figures: BTreeMap::new(),
                    warnings: Vec::new(),
                    out_dir: dir,
                    setting_error: match &f.error {
                        crate::engine::StageError::Setting { key, message } => {
                            Some(project.diagnostic_at(key, message.clone()))
                        }
                        _ => None,
                    },
                });
            }
        }
    }
    let panel = panel_wanted.map(|p| {
        let early = early_panel.into_inner().expect("panel");
        write_panel(project, &out_dir, &pieces, p, early)
    });
    if tiles.iter().any(|t| t.ok) {
        // `--tile` builds some tiles; the index still lists every tile of the project, the
        // others as their last build left them.
        let index_rows: Vec<TileResult> = project
            .tiles
            .iter()
            .map(|t| match tiles.iter().find(|r| r.tile == t.name) {
                Some(r) => r.clone(),
                None => earlier_result(&out_dir, &t.name),
            })
            .collect();
        let panel_link = panel
            .as_ref()
            .filter(|p| p.ok)
            .map(|p| (p.tiles, p.minutes));
        write_index(project, &out_dir, &index_rows, panel_link).map_err(|source| {
            BuildError::Output {
                path: out_dir.clone(),
                source,
            }
        })?;
    }
    let (built, fresh, from_remote) = *counting.counts.lock().expect("counts");
    let summary = BuildSummary {
        success: tiles.iter().all(|t| t.ok) && panel.as_ref().is_none_or(|p| p.ok),
        cancelled,
        built,
        fresh,
        remote: from_remote,
        ms: (start.elapsed().as_secs_f64() * 1e6).round() / 1e3,
        tiles,
        panel,
    };
    // The build log (with timings) lives in the cache, not beside the outputs, so output
    // folders stay byte-identical from build to build.
    let log = serde_json::json!({
        "summary": summary,
        "events": *counting.log.lock().expect("log"),
    });
    let log_path = store
        .root()
        .join("logs")
        .join(format!("{}.json", project.file.project.name));
    let _ = store::write_atomic(
        &log_path,
        &serde_json::to_vec_pretty(&log).unwrap_or_default(),
    );
    Ok(summary)
}

/// A tile this build did not select, as its output folder shows it: built, with the status
/// figures of its report.json (the same figures the report stage gives), or not built yet.
fn earlier_result(out_dir: &Path, tile: &str) -> TileResult {
    let dir = out_dir.join(tile);
    let report: Option<crate::report::model::TileReport> = fs::read(dir.join("report.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    TileResult {
        tile: tile.to_string(),
        ok: report.is_some(),
        error: report
            .is_none()
            .then(|| "not built yet (not selected by --tile)".to_string()),
        figures: report.map(|r| r.key_figures()).unwrap_or_default(),
        warnings: Vec::new(),
        out_dir: dir,
        setting_error: None,
    }
}

/// Replace `out/<tile>/` by exactly `files`, copied out of `store`, atomically (see the
/// module invariants).
pub fn materialise(
    store: &Store,
    out_dir: &Path,
    tile: &str,
    files: &[(String, Blob)],
) -> io::Result<()> {
    fs::create_dir_all(out_dir)?;
    let dest = out_dir.join(tile);
    let manifest = manifest(files);
    if fs::read_to_string(dest.join(".glint-manifest"))
        .ok()
        .as_deref()
        == Some(&manifest)
        && files
            .iter()
            .all(|(name, blob)| fs::metadata(dest.join(name)).is_ok_and(|m| m.len() == blob.len()))
    {
        return Ok(());
    }
    let staging = tempfile::Builder::new()
        .prefix(&format!(".{tile}.new-"))
        .tempdir_in(out_dir)?;
    for (name, blob) in files {
        let mut file = fs::File::create(staging.path().join(name))?;
        crate::engine::blob::copy_blob(store, blob, &mut file)?;
        file.sync_all()?;
    }
    fs::write(staging.path().join(".glint-manifest"), &manifest)?;
    let staged = staging.keep();
    if dest.exists() {
        if exchange(&staged, &dest).is_ok() {
            fs::remove_dir_all(&staged)?;
        } else {
            let old = out_dir.join(format!(".{tile}.old-{}", std::process::id()));
            fs::rename(&dest, &old)?;
            fs::rename(&staged, &dest)?;
            fs::remove_dir_all(&old)?;
        }
    } else {
        fs::rename(&staged, &dest)?;
    }
    if let Ok(d) = fs::File::open(out_dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// A build killed while it wrote its outputs leaves a staging folder (`.<tile>.new-…`), a
/// swapped-out old folder (`.<tile>.old-…`) or a temporary file (`.tmp-…`) behind. They are
/// never the visible output; the next build removes them before it writes.
fn remove_leftovers(out_dir: &Path) {
    let Ok(rd) = fs::read_dir(out_dir) else {
        return;
    };
    for e in rd.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        let staging = name.starts_with('.') && (name.contains(".new-") || name.contains(".old-"));
        if staging {
            let _ = fs::remove_dir_all(e.path());
        } else if name.starts_with(".tmp-") {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// One line per file: its blake3 digest (the blob's name) and its name.
fn manifest(files: &[(String, Blob)]) -> String {
    let mut s = String::new();
    for (name, blob) in files {
        s.push_str(&format!("{} {name}\n", blob.digest().to_hex()));
    }
    s
}

#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    let ca = CString::new(a.as_os_str().as_bytes())?;
    let cb = CString::new(b.as_os_str().as_bytes())?;
    // SAFETY: two valid NUL-terminated paths; renameat2 does not retain them.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> io::Result<()> {
    Err(io::Error::other("no atomic exchange on this platform"))
}

/// What one tile's job leaves for the summary: its figures and warnings (or failure), its
/// panel piece, and whether its folder was written.
struct Done {
    result: Result<(BTreeMap<String, f64>, Vec<String>), TileFailure>,
    piece: Option<PanelPieceData>,
    written: io::Result<()>,
}

/// The order tiles build in: the first tile of each design, then the copies (which find
/// every design stage in the cache instead of waiting on a run in flight).
struct Schedule {
    /// Indices into the selected tiles, in the order their jobs are queued.
    order: Vec<usize>,
    /// For each selected tile, the index of the first selected tile of its design.
    first_of: Vec<usize>,
    /// How many designs (first tiles) there are.
    firsts: usize,
}

impl Schedule {
    fn of(project: &Project, selected: &[&Tile]) -> Self {
        let mut seen: Vec<(Digest, usize)> = Vec::new();
        let mut first_of = Vec::with_capacity(selected.len());
        for (i, tile) in selected.iter().enumerate() {
            // A tile whose context fails is its own design (its build reports the error).
            let signature = TileContext::new(project, tile)
                .ok()
                .map(|cx| pipeline::design_signature(&cx));
            let first = signature.and_then(|d| seen.iter().find(|s| s.0 == d).map(|s| s.1));
            match (first, signature) {
                (Some(f), _) => first_of.push(f),
                (None, d) => {
                    if let Some(d) = d {
                        seen.push((d, i));
                    }
                    first_of.push(i);
                }
            }
        }
        let (mut order, copies): (Vec<usize>, Vec<usize>) =
            (0..selected.len()).partition(|&i| first_of[i] == i);
        let firsts = order.len();
        order.extend(copies);
        Schedule {
            order,
            first_of,
            firsts,
        }
    }
}

/// The panel's program (in a temporary file beside its destination), preview and page.
struct MadePanel {
    products: pipeline::panel::PanelProducts,
    gcode: tempfile::NamedTempFile,
}

/// The panel made from each design's first tile while the copies still built, with the
/// pieces it took for every placed tile (checked against the copies' own afterwards).
struct EarlyPanel {
    used: BTreeMap<String, PanelPieceData>,
    made: Result<MadePanel, String>,
}

impl EarlyPanel {
    /// `None` when a design's first tile has no piece (it failed): the panel is then made,
    /// or refused, from the tiles as built.
    fn make(
        project: &Project,
        out_dir: &Path,
        panel: &project::panel::Panel,
        selected: &[&Tile],
        plan: &Schedule,
        slots: &[Mutex<Option<Done>>],
    ) -> Option<Self> {
        let mut used = BTreeMap::new();
        for pl in &panel.placements {
            let i = selected.iter().position(|t| t.name == pl.name)?;
            let slot = slots[plan.first_of[i]].lock().expect("slot");
            used.insert(pl.name.clone(), slot.as_ref()?.piece.clone()?);
        }
        let made = make_panel(project, out_dir, &used);
        Some(EarlyPanel { used, made })
    }
}

/// Stream the panel's program to a temporary file in `out_dir` (fsynced) and make its
/// preview and page.
fn make_panel(
    project: &Project,
    out_dir: &Path,
    pieces: &BTreeMap<String, PanelPieceData>,
) -> Result<MadePanel, String> {
    fs::create_dir_all(out_dir).map_err(|e| e.to_string())?;
    let tmp = tempfile::Builder::new()
        .prefix(".tmp-panel-")
        .tempfile_in(out_dir)
        .map_err(|e| e.to_string())?;
    let mut file = io::BufWriter::new(tmp);
    let products = pipeline::panel::panel_products(project, pieces, &mut file)?;
    let gcode = file.into_inner().map_err(|e| e.to_string())?;
    gcode.as_file().sync_all().map_err(|e| e.to_string())?;
    Ok(MadePanel { products, gcode })
}

/// `panel.gcode`, `panel.glb` and `panel.html` beside the tile folders; each replaced
/// atomically. Nothing is replaced when the program cannot be written (a placed tile
/// failed, the gap or envelope is too small). The early panel is used when every piece it
/// took is the one its tile built (always, unless the design signature missed a setting);
/// otherwise the panel is made again here from the tiles as built.
fn write_panel(
    project: &Project,
    out_dir: &Path,
    pieces: &BTreeMap<String, PanelPieceData>,
    panel: &project::panel::Panel,
    early: Option<EarlyPanel>,
) -> PanelResult {
    let mut result = PanelResult {
        ok: false,
        error: None,
        tiles: panel.placements.len(),
        distinct: panel.distinct_tiles().len(),
        minutes: 0.0,
        lines: 0,
        out_dir: out_dir.to_path_buf(),
    };
    let early = early.filter(|e| {
        e.used
            .iter()
            .all(|(name, used)| pieces.get(name).is_some_and(|p| p.same_as(used)))
    });
    let made = match early {
        Some(e) => e.made,
        None => make_panel(project, out_dir, pieces),
    };
    let written = made.and_then(|m| {
        store::write_atomic(&out_dir.join("panel.glb"), &m.products.glb)
            .map_err(|e| e.to_string())?;
        store::write_atomic(&out_dir.join("panel.html"), m.products.html.as_bytes())
            .map_err(|e| e.to_string())?;
        m.gcode
            .persist(out_dir.join("panel.gcode"))
            .map_err(|e| e.to_string())?;
        Ok(m.products)
    });
    match written {
        Ok(p) => {
            result.ok = true;
            result.distinct = p.designs;
            result.minutes = p.stats.minutes_total;
            result.lines = p.stats.lines_total;
        }
        Err(e) => result.error = Some(e),
    }
    result
}

/// The project's panel index page: one line per tile with its key figures, and a link to
/// the panel's page when there is one.
fn write_index(
    project: &Project,
    out_dir: &Path,
    tiles: &[TileResult],
    panel: Option<(usize, f64)>,
) -> io::Result<()> {
    let rows: Vec<_> = tiles
        .iter()
        .map(|t| crate::report::TileStatus {
            tile: &t.tile,
            ok: t.ok,
            figures: &t.figures,
        })
        .collect();
    let mut html = crate::report::index_html(&project.file.project.name, &rows);
    if let Some((n, minutes)) = panel {
        html = crate::report::panel::link_in_index(&html, n, minutes);
    }
    store::write_atomic(&out_dir.join("index.html"), html.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Files as blobs in a fresh store.
    fn blobs(store: &Store, files: &[(&str, &[u8])]) -> Vec<(String, Blob)> {
        let sink = crate::engine::blob::BlobSink::new(store);
        files
            .iter()
            .map(|(name, bytes)| (name.to_string(), sink.bytes(bytes).unwrap()))
            .collect()
    }

    #[test]
    fn materialise_replaces_the_folder_whole() {
        let dir = tempfile::tempdir().unwrap();
        let cache = tempfile::tempdir().unwrap();
        let store = Store::open(cache.path()).unwrap();
        let a = blobs(&store, &[("x.txt", b"one"), ("y.txt", b"two")]);
        materialise(&store, dir.path(), "t", &a).unwrap();
        assert_eq!(fs::read(dir.path().join("t/x.txt")).unwrap(), b"one");
        let b = blobs(&store, &[("x.txt", b"three")]);
        materialise(&store, dir.path(), "t", &b).unwrap();
        assert_eq!(fs::read(dir.path().join("t/x.txt")).unwrap(), b"three");
        assert!(
            !dir.path().join("t/y.txt").exists(),
            "stale files go with the old folder"
        );
        let leftovers: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name() != "t")
            .collect();
        assert!(leftovers.is_empty(), "no staging folders left behind");
    }

    #[test]
    fn a_damaged_blob_is_never_copied_out_and_the_old_folder_stays() {
        let dir = tempfile::tempdir().unwrap();
        let cache = tempfile::tempdir().unwrap();
        let store = Store::open(cache.path()).unwrap();
        let old = blobs(&store, &[("t.gcode", b"G0 Z5\n")]);
        materialise(&store, dir.path(), "t", &old).unwrap();
        let program: Vec<u8> = (0..300_000u32).flat_map(|i| i.to_le_bytes()).collect();
        let new = blobs(&store, &[("a.txt", b"fine"), ("t.gcode", &program)]);
        let hex = new[1].1.digest().to_hex();
        let object = cache.path().join("cas").join(&hex[..2]).join(hex.as_str());
        let mut bytes = fs::read(&object).unwrap();
        bytes[1_000_000] ^= 1;
        fs::write(&object, &bytes).unwrap();
        assert!(materialise(&store, dir.path(), "t", &new).is_err());
        assert_eq!(fs::read(dir.path().join("t/t.gcode")).unwrap(), b"G0 Z5\n");
        assert!(!dir.path().join("t/a.txt").exists());
        // A missing blob fails the same way.
        fs::remove_file(&object).unwrap();
        assert!(materialise(&store, dir.path(), "t", &new).is_err());
        assert_eq!(fs::read(dir.path().join("t/t.gcode")).unwrap(), b"G0 Z5\n");
    }
}
