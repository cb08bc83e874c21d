//! The build engine: content-addressed, incremental evaluation of pure stages.
//!
//! The engine knows a stage only through the [`Stage`] trait: its name, version and input
//! stages are associated constants, its settings one typed [`Stage::Params`] value, its
//! inputs one [`InputSet`] of typed [`Artifact`]s, and [`Stage::run`] receives exactly those
//! two and nothing else. What `run` can read is therefore what the key holds.
//!
//! **Key** = blake3(stage name, stage version, [`store::CACHE_FORMAT`], the canonical JSON of
//! the stage's flattened parameters, the named input digests) — DESIGN.md §3. The same
//! flattened parameters are kept for `--explain`, so the reason given for a rerun is always
//! a change of something the key holds. **Early cutoff**: inputs are identified by their
//! *output* digest, so a rerun that reproduces the same bytes stops the wave there.
//!
//! On a hit the output object is re-hashed (a flipped byte is a miss, reported and repaired)
//! but decoded only if a later stage actually needs the value ([`Artifact::value`]).

pub mod blob;
mod inflight;
pub mod remote;
pub mod store;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Instant;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use blob::Blob;
pub use inflight::InFlight;
pub use store::{ActionEntry, Digest, Store};

/// Parameters flattened to `dotted.key → canonical JSON value`: the form keys and
/// `--explain` use. BTreeMap: sorted, so canonical.
pub type FlatParams = BTreeMap<String, serde_json::Value>;

/// Flatten a stage's parameters. Nested objects become dotted keys, so an explain line
/// names the leaf that changed.
pub fn flatten_params<P: Serialize>(params: &P) -> FlatParams {
    let value = serde_json::to_value(params).expect("stage parameters serialise to JSON");
    let mut out = FlatParams::new();
    flatten("", &value, &mut out);
    out
}

fn flatten(prefix: &str, value: &serde_json::Value, out: &mut FlatParams) {
    match value {
        serde_json::Value::Object(m) => {
            for (k, v) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.clone());
        }
    }
}

/// Why a stage could not produce its output.
#[derive(Debug, Clone, thiserror::Error)]
pub enum StageError {
    /// The stage's own failure (bad target image, unsafe machine settings, …).
    #[error("{0}")]
    Failed(String),
    /// A project setting the design cannot meet (`key` is its project key, such as
    /// `design.max_depth`): the project is at fault, so the CLI exits 2 pointing at it.
    #[error("`{key}`: {message}")]
    Setting { key: String, message: String },
    #[error("cancelled")]
    Cancelled,
    /// Dry run: the stage would have to run.
    #[error("stale")]
    Stale,
}

impl From<crate::types::Cancelled> for StageError {
    fn from(_: crate::types::Cancelled) -> Self {
        StageError::Cancelled
    }
}

/// What a running stage may use besides its parameters and inputs: cancellation and
/// progress, and a writer for its large files (blobs). The stage does no I/O itself: it
/// writes to the `impl Write` it is given.
pub struct StageCtx<'a> {
    pub progress: &'a crate::types::Progress<'a>,
    pub blobs: &'a blob::BlobSink<'a>,
}

impl StageCtx<'_> {
    /// Stream a large file into the store (see [`blob`]): `write` writes it to the writer
    /// it is given and may return a value besides; the output keeps the [`Blob`].
    pub fn blob<T>(
        &self,
        write: impl FnOnce(&mut dyn std::io::Write) -> Result<T, StageError>,
    ) -> Result<(Blob, T), StageError> {
        self.blobs.write(write)
    }
}

/// A pure build step.
pub trait Stage: Sized + 'static {
    /// Stable name, as shown to users and in `--message-format json`.
    const NAME: &'static str;
    /// Bump when the stage's code changes what it computes (the version-bump guard,
    /// `tests/stage_versions.rs`, fails until you do).
    const VERSION: u32;
    /// Long enough to deserve a progress bar.
    const LONG: bool = false;
    /// Every setting `run` reads. Serialised canonically (flattened) into the key.
    type Params: Serialize + Sync;
    /// The artifacts `run` reads; their producing stages are the stage's graph edges.
    type Inputs<'a>: InputSet + Sync;
    type Output: Serialize + DeserializeOwned + Send + Sync + 'static;
    /// Compute the output: a pure function of `params` and `inputs`.
    fn run(
        params: &Self::Params,
        inputs: &Self::Inputs<'_>,
        ctx: &StageCtx,
    ) -> Result<Self::Output, StageError>;
}

/// The typed inputs of a stage: artifacts of named stages, in a fixed order.
pub trait InputSet {
    /// Names of the producing stages, in key order.
    const STAGES: &'static [&'static str];
    /// Their output digests, in the order of [`InputSet::STAGES`].
    fn digests(&self) -> Vec<Digest>;
    /// `(stage, digest)` pairs.
    fn named(&self) -> Vec<(&'static str, Digest)> {
        Self::STAGES.iter().copied().zip(self.digests()).collect()
    }
}

impl InputSet for () {
    const STAGES: &'static [&'static str] = &[];
    fn digests(&self) -> Vec<Digest> {
        Vec::new()
    }
}

/// Declare the input set of a stage: a struct of artifact references, one field per input
/// stage, whose [`InputSet`] (stage names and digests, in field order) is generated from
/// the same list, so the names cannot drift from what `run` reads.
///
/// ```ignore
/// inputs! {
///     /// What `sample` reads.
///     pub struct SampleIn { recenter: RecenterStage }
/// }
/// ```
#[macro_export]
macro_rules! inputs {
    ($(#[$m:meta])* $vis:vis struct $name:ident { $($field:ident : $stage:ty),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy)]
        $vis struct $name<'a> {
            $(pub $field: &'a $crate::engine::Artifact<$stage>,)*
        }

        impl $crate::engine::InputSet for $name<'_> {
            const STAGES: &'static [&'static str] =
                &[$(<$stage as $crate::engine::Stage>::NAME),*];
            fn digests(&self) -> Vec<$crate::engine::Digest> {
                vec![$(self.$field.digest),*]
            }
        }
    };
}

/// One stage of a graph: name, version and the stages it reads, all taken from the
/// [`Stage`] impl, so a graph listing cannot disagree with the code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node {
    pub name: &'static str,
    pub version: u32,
    pub inputs: &'static [&'static str],
}

impl Node {
    pub const fn of<S: Stage>() -> Node {
        Node {
            name: S::NAME,
            version: S::VERSION,
            inputs: <S::Inputs<'static> as InputSet>::STAGES,
        }
    }
}

/// An artifact of stage `S`: its output digest and, on demand, the decoded value. A hit
/// holds no bytes: the object was re-hashed in place and is read only when decoded.
pub struct Artifact<S: Stage> {
    pub digest: Digest,
    value: OnceLock<Result<Arc<S::Output>, String>>,
    store: Store,
}

impl<S: Stage> Artifact<S> {
    /// The decoded value (decoding the stored bytes the first time).
    pub fn value(&self) -> Result<Arc<S::Output>, StageError> {
        self.value
            .get_or_init(|| {
                let bytes = match self.store.get(&self.digest) {
                    Ok(store::Read_::Hit(b)) => b,
                    Ok(_) => return Err("cache object vanished during the build".into()),
                    Err(e) => return Err(e.to_string()),
                };
                postcard::from_bytes(&bytes)
                    .map(Arc::new)
                    .map_err(|e| format!("cannot decode cached artifact: {e}"))
            })
            .clone()
            .map_err(StageError::Failed)
    }

    /// A blob the output names, read in place ([`blob::map_blob`]); a missing or damaged
    /// one is an error, as a vanished output object is.
    pub fn blob(&self, blob: &Blob) -> Result<blob::BlobBytes, StageError> {
        blob::map_blob(&self.store, blob).map_err(|e| StageError::Failed(e.to_string()))
    }

    /// The same object, passed where an output of `T` (of the same type) is read: how an
    /// iterated stage feeds its result back (the compensation loop's MFD is sampled like
    /// the recentred one). Keys hash digests, so the reader's key still names this object.
    pub fn standing_for<T: Stage<Output = S::Output>>(&self) -> Artifact<T> {
        let value = OnceLock::new();
        if let Some(v) = self.value.get() {
            let _ = value.set(v.clone());
        }
        Artifact {
            digest: self.digest,
            value,
            store: self.store.clone(),
        }
    }
}

/// Encode an artifact value canonically.
pub fn encode<T: Serialize>(v: &T) -> Vec<u8> {
    postcard::to_stdvec(v).expect("artifacts serialise")
}

/// Status of one stage in one build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    Built,
    Fresh,
}

/// Where a fresh stage's output came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Source {
    /// This machine: built now, or found in the local cache.
    Local,
    /// Downloaded from the remote cache (and stored locally) in this build.
    Remote,
}

/// Events the engine emits; the CLI renders them (human or JSON lines).
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum Event {
    /// A stage finished (built or fresh).
    Stage {
        tile: String,
        stage: String,
        status: Status,
        source: Source,
        ms: f64,
        key: String,
        output: String,
        #[serde(skip_serializing_if = "Vec::is_empty")]
        explain: Vec<String>,
    },
    /// A cache object failed its hash check; the stage was rebuilt.
    CacheCorrupt {
        tile: String,
        stage: String,
        object: String,
    },
    /// An object from the remote cache failed its hash check: nothing was stored, the
    /// stage was built here (and its good output uploaded over the bad one).
    RemoteCorrupt {
        tile: String,
        stage: String,
        object: String,
    },
    /// The remote cache failed (down, slow, an error status, a refused upload); the build
    /// goes on without it. Emitted once per build.
    RemoteUnavailable { message: String },
    /// A stage failed; its tile fails.
    StageFailed {
        tile: String,
        stage: String,
        message: String,
    },
    /// A long stage started (for progress bars).
    StageStarted { tile: String, stage: String },
}

/// Receives events and progress; must be cheap and thread-safe.
pub trait Sink: Sync {
    fn event(&self, e: &Event);
    fn progress(&self, _tile: &str, _stage: &str, _fraction: f64) {}
}

/// The last parameters and inputs of a stage, kept for `--explain`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct ExplainRecord {
    params: FlatParams,
    inputs: Vec<(String, String)>,
}
/// Evaluates stages against a store.
pub struct Engine<'s> {
    pub store: Store,
    pub project: String,
    pub sink: &'s dyn Sink,
    pub cancel: Arc<AtomicBool>,
    /// Answer from the cache only: a stage without a cached output fails with
    /// [`StageError::Stale`] instead of running (`glint graph`).
    pub dry_run: bool,
    /// The shared cache behind the local one, if any (never in a dry run).
    pub remote: Option<&'s remote::Remote>,
    /// Stage runs in progress by key: an equal key waits for the first run's output
    /// instead of computing it again (a panel's identical tiles).
    pub inflight: InFlight,
}

/// A failure that fails a tile: which stage, and why.
#[derive(Debug, Clone, thiserror::Error)]
#[error("tile `{tile}`, stage `{stage}`: {error}")]
pub struct TileFailure {
    pub tile: String,
    pub stage: String,
    pub error: StageError,
}

impl Engine<'_> {
    /// The cache key of a stage (DESIGN.md §3) from its flattened parameters and inputs.
    pub fn key<S: Stage>(params: &FlatParams, inputs: &[(&str, Digest)]) -> Digest {
        let mut h = blake3::Hasher::new();
        // Keyed by what a setting is, not by where it is written (see `key_name`): pairs
        // sorted stably by name, so two names that coincide are both kept, in map order.
        let mut named_params: Vec<(std::borrow::Cow<str>, &serde_json::Value)> =
            params.iter().map(|(k, v)| (key_name(k), v)).collect();
        named_params.sort_by(|a, b| a.0.cmp(&b.0));
        let params = serde_json::to_string(&named_params).expect("params serialise");
        for part in [
            S::NAME.as_bytes(),
            &S::VERSION.to_le_bytes(),
            &store::CACHE_FORMAT.to_le_bytes(),
            params.as_bytes(),
        ] {
            h.update(&(part.len() as u64).to_le_bytes());
            h.update(part);
        }
        for (name, d) in inputs {
            h.update(&(name.len() as u64).to_le_bytes());
            h.update(name.as_bytes());
            h.update(d.as_bytes());
        }
        h.finalize()
    }

    /// Evaluate stage `S` for a tile: reuse the cached output or run it.
    pub fn eval<S: Stage>(
        &self,
        tile: &str,
        params: &S::Params,
        inputs: &S::Inputs<'_>,
    ) -> Result<Artifact<S>, TileFailure> {
        let fail = |error| TileFailure {
            tile: tile.to_string(),
            stage: S::NAME.to_string(),
            error,
        };
        if self.cancel.load(Ordering::Relaxed) {
            return Err(fail(StageError::Cancelled));
        }
        let start = Instant::now();
        let flat = flatten_params(params);
        let named = inputs.named();
        let key = Self::key::<S>(&flat, &named);
        let explain_path = self.store.explain_path(&self.project, tile, S::NAME);
        let record = ExplainRecord {
            params: flat,
            inputs: named
                .iter()
                .map(|(n, d)| (n.to_string(), d.to_hex().to_string()))
                .collect(),
        };
        let stage_event = |status, source, out: &Digest, explain| Event::Stage {
            tile: tile.into(),
            stage: S::NAME.into(),
            status,
            source,
            ms: ms(start),
            key: key.to_hex().to_string(),
            output: out.to_hex().to_string(),
            explain,
        };
        let mut corrupt = false;
        let hit = |out: Digest, source| {
            if !self.dry_run {
                self.save_record(&explain_path, &record);
            }
            self.sink
                .event(&stage_event(Status::Fresh, source, &out, Vec::new()));
            Artifact {
                digest: out,
                value: OnceLock::new(),
                store: self.store.clone(),
            }
        };
        // A hit needs the output object and every blob it names intact.
        if let Some(entry) = self.store.action(&key) {
            match self.store.check_entry(&entry) {
                Ok(store::EntryCheck::Intact) => return Ok(hit(entry.output, Source::Local)),
                Ok(store::EntryCheck::Corrupt(object)) => {
                    corrupt = true;
                    self.sink.event(&Event::CacheCorrupt {
                        tile: tile.into(),
                        stage: S::NAME.into(),
                        object: object.to_hex().to_string(),
                    });
                }
                Ok(store::EntryCheck::Missing) => {}
                Err(e) => return Err(fail(StageError::Failed(e.to_string()))),
            }
        }
        if self.dry_run {
            return Err(fail(StageError::Stale));
        }
        // One run per key at a time: a second evaluation waits for the first and takes its
        // output from the store; if that run failed, it runs here.
        let _claim = loop {
            match self.inflight.claim(&key) {
                inflight::Claim::Owner(guard) => break Some(guard),
                inflight::Claim::Busy(flight) => {
                    if !inflight::may_wait() {
                        break None;
                    }
                    flight.wait();
                    if let Some(entry) = self.store.action(&key) {
                        if let Ok(store::EntryCheck::Intact) = self.store.check_entry(&entry) {
                            return Ok(hit(entry.output, Source::Local));
                        }
                    }
                }
            }
        };
        if let Some(entry) = self.fetch_remote(tile, S::NAME, &key) {
            self.store
                .set_action(&key, &entry)
                .map_err(|e| fail(StageError::Failed(e.to_string())))?;
            return Ok(hit(entry.output, Source::Remote));
        }
        let explain = self.explain(&explain_path, &record, corrupt);
        if S::LONG {
            self.sink.event(&Event::StageStarted {
                tile: tile.into(),
                stage: S::NAME.into(),
            });
        }
        let report = |f: f64| self.sink.progress(tile, S::NAME, f);
        let progress = crate::types::Progress {
            cancel: &self.cancel,
            report: &report,
        };
        let running = inflight::RunningHere::enter();
        let blobs = blob::BlobSink::new(&self.store);
        let result = S::run(
            params,
            inputs,
            &StageCtx {
                progress: &progress,
                blobs: &blobs,
            },
        );
        drop(running);
        let blobs = blobs.into_written();
        let value = match result {
            Ok(v) => v,
            Err(e) => {
                if !matches!(e, StageError::Cancelled | StageError::Stale) {
                    self.sink.event(&Event::StageFailed {
                        tile: tile.into(),
                        stage: S::NAME.into(),
                        message: e.to_string(),
                    });
                }
                return Err(fail(e));
            }
        };
        // Encoded straight into the store, hashed while written (never a whole Vec).
        let out = self
            .store
            .put_with(|w| {
                postcard::to_io(&value, w)
                    .map(|_| ())
                    .map_err(std::io::Error::other)
            })
            .map_err(|e| fail(StageError::Failed(e.to_string())))?;
        // The entry comes last: it names objects that are all already stored.
        let entry = ActionEntry::new(out, blobs);
        self.store
            .set_action(&key, &entry)
            .map_err(|e| fail(StageError::Failed(e.to_string())))?;
        self.share_remote(&key, &entry);
        self.save_record(&explain_path, &record);
        self.sink
            .event(&stage_event(Status::Built, Source::Local, &out, explain));
        let art = Artifact {
            digest: out,
            value: OnceLock::new(),
            store: self.store.clone(),
        };
        let _ = art.value.set(Ok(Arc::new(value)));
        Ok(art)
    }

    /// A local miss asks the remote: its action entry, then every object it names (the
    /// output and its blobs) that is not here already, downloaded into the local store and
    /// re-hashed there. `None` is a miss: so is an entry any of whose objects the remote
    /// lacks or serves wrong (a fault, reported once, is a miss too).
    fn fetch_remote(&self, tile: &str, stage: &str, key: &Digest) -> Option<ActionEntry> {
        let remote = self.remote.filter(|r| r.usable())?;
        let fetch_all = |entry: ActionEntry| -> Result<Option<ActionEntry>, remote::Fault> {
            for object in entry.objects() {
                // Already here (another project or tile made the same bytes)?
                if let store::Check::Intact { .. } = self.store.check(object)? {
                    continue;
                }
                match remote.fetch(&self.store, object)? {
                    remote::Fetched::Stored { .. } => {}
                    remote::Fetched::Missing => return Ok(None),
                    remote::Fetched::Corrupt => {
                        self.sink.event(&Event::RemoteCorrupt {
                            tile: tile.into(),
                            stage: stage.into(),
                            object: object.to_hex().to_string(),
                        });
                        return Ok(None);
                    }
                }
            }
            Ok(Some(entry))
        };
        let result = remote.action(key).and_then(|entry| match entry {
            None => Ok(None),
            Some(entry) => fetch_all(entry),
        });
        result.unwrap_or_else(|fault| {
            self.remote_fault(remote, &fault);
            None
        })
    }

    /// Share a built output: its blobs and object first, then the action entry naming them.
    fn share_remote(&self, key: &Digest, entry: &ActionEntry) {
        if let Some(remote) = self.remote.filter(|r| r.writable()) {
            if let Err(fault) = remote.upload(&self.store, key, entry) {
                self.remote_fault(remote, &fault);
            }
        }
    }

    fn remote_fault(&self, remote: &remote::Remote, fault: &remote::Fault) {
        if remote.switch_off() {
            self.sink.event(&Event::RemoteUnavailable {
                message: format!(
                    "remote cache {}: {fault}; building locally without it",
                    remote::display_url(&remote.config().url)
                ),
            });
        }
    }

    fn save_record(&self, path: &std::path::Path, record: &ExplainRecord) {
        let text = serde_json::to_vec_pretty(record).expect("record serialises");
        if std::fs::read(path).ok().as_deref() != Some(&text[..]) {
            // Explain records are advisory: failing to write one never fails a build.
            let _ = self.store.write_atomic(path, &text);
        }
    }

    /// Why a stage is being rebuilt: parameter changes (old → new), changed inputs.
    fn explain(&self, path: &std::path::Path, now: &ExplainRecord, corrupt: bool) -> Vec<String> {
        let mut why = Vec::new();
        if corrupt {
            why.push("cached output was corrupt (hash mismatch); rebuilding".to_string());
        }
        let Some(old) = std::fs::read(path)
            .ok()
            .and_then(|b| serde_json::from_slice::<ExplainRecord>(&b).ok())
        else {
            if !corrupt {
                why.push("no previous build of this stage".to_string());
            }
            return why;
        };
        for (k, v) in &now.params {
            match old.params.get(k) {
                Some(o) if o == v => {}
                Some(o) => why.push(format!("{k}: {} → {}", show(o), show(v))),
                None => why.push(format!("{k}: (unset) → {}", show(v))),
            }
        }
        for (k, o) in &old.params {
            if !now.params.contains_key(k) {
                why.push(format!("{k}: {} → (unset)", show(o)));
            }
        }
        let old_inputs: BTreeMap<_, _> = old.inputs.iter().cloned().collect();
        for (name, d) in &now.inputs {
            match old_inputs.get(name) {
                Some(o) if o == d => {}
                // Explain records are read back from disk: never slice them unchecked.
                Some(o) => why.push(format!(
                    "input `{name}` changed: {} → {}",
                    o.get(..12).unwrap_or(o),
                    d.get(..12).unwrap_or(d)
                )),
                None => why.push(format!("new input `{name}`")),
            }
        }
        if why.is_empty() {
            why.push(
                "same parameters and inputs as last time, but the cache entry is missing".into(),
            );
        }
        why
    }
}

/// The name a parameter is keyed under. Where a tile's setting is written — its own
/// `[[tile]]` (`tile[3].seed`), `[defaults]` or glint's default (`(default) facet_size`) —
/// is not what the setting is, so all three key as `tile.<key>`: equal settings give equal
/// keys in whichever tile they sit, and identical tiles share their stages (issue 14).
/// `--explain` still names the key where the setting is written.
pub fn key_name(k: &str) -> std::borrow::Cow<'_, str> {
    let rest = if let Some(r) = k.strip_prefix("defaults.") {
        Some(r)
    } else if let Some(r) = k.strip_prefix("(default) ") {
        Some(r)
    } else {
        k.strip_prefix("tile[").and_then(|r| {
            let close = r.find("].")?;
            r[..close]
                .bytes()
                .all(|b| b.is_ascii_digit())
                .then(|| &r[close + 2..])
        })
    };
    match rest {
        Some(r) => format!("tile.{r}").into(),
        None => k.into(),
    }
}

/// A parameter value for an explain line; long or multi-line values are summarised.
fn show(v: &serde_json::Value) -> String {
    let s = match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    if s.contains('\n') {
        format!("({} lines, {} chars)", s.lines().count(), s.chars().count())
    } else if s.chars().count() > 60 {
        format!(
            "{}… ({} chars)",
            s.chars().take(16).collect::<String>(),
            s.chars().count()
        )
    } else {
        s
    }
}

fn ms(start: Instant) -> f64 {
    (start.elapsed().as_secs_f64() * 1e6).round() / 1e3
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU32;
    use std::sync::Mutex;

    static RUNS: AtomicU32 = AtomicU32::new(0);

    #[derive(Serialize)]
    struct X {
        x: f64,
    }

    /// x², from nothing.
    struct Square;
    impl Stage for Square {
        const NAME: &'static str = "square";
        const VERSION: u32 = 1;
        type Params = X;
        type Inputs<'a> = ();
        type Output = f64;
        fn run(p: &X, _: &(), _: &StageCtx) -> Result<f64, StageError> {
            RUNS.fetch_add(1, Ordering::Relaxed);
            Ok(p.x * p.x)
        }
    }

    crate::inputs! {
        struct PlusIn { square: Square }
    }

    /// square + x².
    struct Plus;
    impl Stage for Plus {
        const NAME: &'static str = "plus";
        const VERSION: u32 = 1;
        type Params = X;
        type Inputs<'a> = PlusIn<'a>;
        type Output = f64;
        fn run(p: &X, i: &PlusIn, _: &StageCtx) -> Result<f64, StageError> {
            RUNS.fetch_add(1, Ordering::Relaxed);
            Ok(*i.square.value()? + p.x * p.x)
        }
    }

    struct Collect(Mutex<Vec<Event>>);
    impl Sink for Collect {
        fn event(&self, e: &Event) {
            self.0.lock().unwrap().push(e.clone());
        }
    }

    #[test]
    fn second_run_is_fresh_and_early_cutoff_stops_the_wave() {
        let dir = tempfile::tempdir().unwrap();
        let sink = Collect(Mutex::new(Vec::new()));
        let engine = Engine {
            store: Store::open(dir.path()).unwrap(),
            project: "p".into(),
            sink: &sink,
            cancel: Arc::new(AtomicBool::new(false)),
            dry_run: false,
            remote: None,
            inflight: InFlight::default(),
        };
        let runs = || RUNS.load(Ordering::Relaxed);
        let a = engine.eval::<Square>("t", &X { x: 2.0 }, &()).unwrap();
        assert_eq!(*a.value().unwrap(), 4.0);
        let a2 = engine.eval::<Square>("t", &X { x: 2.0 }, &()).unwrap();
        assert_eq!(runs(), 1, "second evaluation must be a hit");
        assert_eq!(a.digest, a2.digest);
        // x = −2 gives the same output bytes: a downstream stage keyed on it stays fresh.
        let b = engine
            .eval::<Plus>("t", &X { x: 1.0 }, &PlusIn { square: &a2 })
            .unwrap();
        let a3 = engine.eval::<Square>("t", &X { x: -2.0 }, &()).unwrap();
        assert_eq!(a3.digest, a.digest);
        let b2 = engine
            .eval::<Plus>("t", &X { x: 1.0 }, &PlusIn { square: &a3 })
            .unwrap();
        assert_eq!(b.digest, b2.digest);
        assert_eq!(*b2.value().unwrap(), 5.0);
        assert_eq!(runs(), 3);
        let events = sink.0.lock().unwrap();
        let explained = events.iter().find_map(|e| match e {
            Event::Stage {
                status: Status::Built,
                explain,
                ..
            } if explain.iter().any(|x| x.starts_with("x:")) => Some(explain.clone()),
            _ => None,
        });
        assert_eq!(explained.unwrap(), vec!["x: 2.0 → -2.0".to_string()]);
    }

    #[test]
    fn inputs_name_their_stages_in_field_order() {
        assert_eq!(Node::of::<Plus>().inputs, &["square"]);
        assert_eq!(Node::of::<Square>().inputs, &[] as &[&str]);
    }

    #[test]
    fn nested_parameters_flatten_to_dotted_keys() {
        #[derive(Serialize)]
        struct P {
            #[serde(rename = "machine")]
            m: serde_json::Value,
        }
        let flat = flatten_params(&P {
            m: serde_json::json!({"feed": 9.0, "stock": {"thickness": 6.35}}),
        });
        let keys: Vec<_> = flat.keys().cloned().collect();
        assert_eq!(keys, ["machine.feed", "machine.stock.thickness"]);
    }
}
