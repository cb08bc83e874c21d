//! The on-disk cache: an action cache and a content-addressed store (DESIGN.md §3).
//!
//! ```text
//! cache/
//!   FORMAT                 cache-format version; a different one means "start afresh"
//!   lock                   held (flock) for the whole of a build or gc
//!   ac/ab/<key>            action cache: stage key → hex digest of its output, then of
//!                          the blobs that output names (one per line)
//!   cas/ab/<digest>        content-addressed objects: digest → bytes
//!   explain/<p>/<t>/<s>    last parameters and inputs per stage, for `--explain`
//! ```
//!
//! Invariants:
//! - every file appears whole or not at all: written to a temporary file in the same folder,
//!   fsynced, then renamed into place;
//! - an object is trusted only after its bytes hash to its name; a mismatch is a miss, the
//!   bad object is deleted and the stage reruns (repair);
//! - nothing here hashes mtimes or absolute paths, so a cache can be moved or shared.
//!
//! Objects are touched on read so `gc` can evict least-recently-used first.

use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// Bumped when the meaning of keys or the encoding of artifacts changes (2: typed stage
/// parameters, the crate version in the keys of stages whose output prints it). Not for
/// the blob lines of action entries: a one-line entry reads as before, and only stage
/// versions bumped with blobs write more lines.
pub const CACHE_FORMAT: u32 = 2;

/// A blake3 digest (hex via `to_hex` / `from_hex`).
pub type Digest = blake3::Hash;

/// What reading an object found.
#[derive(Debug)]
pub enum Read_ {
    Hit(Vec<u8>),
    Missing,
    /// The bytes did not hash to the object's name; the object was removed.
    Corrupt,
}

/// What re-hashing an object in place found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    Intact {
        len: u64,
    },
    Missing,
    /// The bytes did not hash to the object's name; the object was removed.
    Corrupt,
}

/// What re-hashing an action entry's objects found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntryCheck {
    Intact,
    Missing,
    /// This object (the output or one of its blobs) was corrupt and has been removed.
    Corrupt(Digest),
}

/// An action-cache entry: the digest of a stage's output object and of the blobs that
/// output names (large files the stage streamed into the store, see `engine::blob`). A
/// hit needs every one of them intact. As text (locally and on the remote): one hex
/// digest per line, the output first, then the blobs sorted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ActionEntry {
    pub output: Digest,
    pub blobs: Vec<Digest>,
}

impl ActionEntry {
    /// An entry; the blobs are sorted and deduplicated (their order carries nothing).
    pub fn new(output: Digest, mut blobs: Vec<Digest>) -> Self {
        blobs.sort_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
        blobs.dedup();
        ActionEntry { output, blobs }
    }

    /// The blobs first, then the output: the order objects are uploaded in, so a reader
    /// that finds the output finds its blobs.
    pub fn objects(&self) -> impl Iterator<Item = &Digest> {
        self.blobs.iter().chain(std::iter::once(&self.output))
    }

    pub fn to_text(&self) -> String {
        let mut s = format!("{}\n", self.output.to_hex());
        for b in &self.blobs {
            s.push_str(&format!("{}\n", b.to_hex()));
        }
        s
    }

    /// Parse an entry; `None` unless every line is a digest (at least the output).
    pub fn parse(text: &str) -> Option<Self> {
        let mut lines = text.lines().map(|l| Digest::from_hex(l.trim()).ok());
        let output = lines.next()??;
        let blobs = lines.collect::<Option<Vec<_>>>()?;
        Some(ActionEntry::new(output, blobs))
    }
}

/// What storing a downloaded object did.
#[derive(Debug)]
pub enum Incoming {
    Stored {
        len: u64,
    },
    /// The bytes hashed to something else: nothing was stored.
    Mismatch {
        got: Digest,
        len: u64,
    },
    /// Reading the source failed (a dropped connection, a timeout): nothing was stored.
    SourceFailed(io::Error),
}

/// Objects are copied through a buffer of this size (never held whole).
const COPY_BUFFER: usize = 256 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cache {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// A cache folder.
#[derive(Debug, Clone)]
pub struct Store {
    root: PathBuf,
}

/// Held while a build or gc uses the cache: an exclusive `flock` on `cache/lock`.
pub struct StoreLock {
    _file: File,
}

impl Store {
    /// Open (creating if needed) the cache at `root`, without changing anything in it.
    /// A build uses [`Store::open_locked`], which also takes the lock and then makes the
    /// cache's format current.
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        fs::create_dir_all(root).map_err(io_err(root))?;
        Ok(Store {
            root: root.to_path_buf(),
        })
    }

    /// Open the cache, take its lock (waiting for another build; `on_wait` is called once
    /// if it must wait), and only then empty it if it has another format: a build that is
    /// still using the cache never sees its objects vanish.
    pub fn open_locked(
        root: &Path,
        on_wait: impl FnOnce(),
    ) -> Result<(Store, StoreLock), StoreError> {
        let store = Store::open(root)?;
        let lock = store.lock(on_wait)?;
        store.make_format_current()?;
        Ok((store, lock))
    }

    /// Whether the cache was written by this format (a read-only user such as `glint graph`
    /// treats a cache of another format as empty).
    pub fn format_is_current(&self) -> bool {
        fs::read_to_string(self.root.join("FORMAT"))
            .ok()
            .as_deref()
            .map(str::trim)
            == Some(&CACHE_FORMAT.to_string())
    }

    /// Empty a cache of another format and stamp it with this one. Call with the lock held.
    fn make_format_current(&self) -> Result<(), StoreError> {
        if self.format_is_current() {
            return Ok(());
        }
        for sub in ["ac", "cas", "explain"] {
            let p = self.root.join(sub);
            if p.exists() {
                fs::remove_dir_all(&p).map_err(io_err(&p))?;
            }
        }
        self.write_atomic(
            &self.root.join("FORMAT"),
            format!("{CACHE_FORMAT}\n").as_bytes(),
        )
    }

    /// Re-hash every object and check every action entry (`glint cache verify`). Changes
    /// nothing; the next build repairs what it reports.
    pub fn verify(&self) -> VerifyReport {
        let mut r = VerifyReport::default();
        walk(&self.root.join("cas"), &mut |p, _| {
            r.objects += 1;
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            // Streamed: a blob (a whole G-code program) is never read into memory.
            let ok = Digest::from_hex(name)
                .is_ok_and(|d| matches!(hash_file(p), Ok(Some((h, _))) if h == d));
            if !ok {
                r.corrupt_objects.push(p.display().to_string());
            }
        });
        walk(&self.root.join("ac"), &mut |p, _| {
            r.actions += 1;
            let key_ok = p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| Digest::from_hex(n).is_ok());
            match fs::read_to_string(p)
                .ok()
                .and_then(|s| ActionEntry::parse(&s))
            {
                Some(entry) if key_ok => {
                    if !entry
                        .objects()
                        .all(|d| self.sharded("cas", &d.to_hex()).exists())
                    {
                        // gc removes objects and leaves their entries: a miss, not damage.
                        r.dangling_actions += 1;
                    }
                }
                _ => r.malformed_actions.push(p.display().to_string()),
            }
        });
        r
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Take the cache lock, waiting for another build to finish; `on_wait` is called once if
    /// the lock is busy.
    pub fn lock(&self, on_wait: impl FnOnce()) -> Result<StoreLock, StoreError> {
        let path = self.root.join("lock");
        let file = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(io_err(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                on_wait();
                file.lock().map_err(io_err(&path))?;
            }
            Err(fs::TryLockError::Error(e)) => return Err(io_err(&path)(e)),
        }
        Ok(StoreLock { _file: file })
    }

    fn sharded(&self, kind: &str, name: &str) -> PathBuf {
        self.root.join(kind).join(&name[..2]).join(name)
    }

    /// Write `bytes` to `path` atomically: temp file in the same folder, fsync, rename.
    pub fn write_atomic(&self, path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
        write_atomic(path, bytes).map_err(io_err(path))
    }

    /// Store an object; returns its digest. Existing intact objects are left alone.
    pub fn put(&self, bytes: &[u8]) -> Result<Digest, StoreError> {
        self.put_with(|w| w.write_all(bytes))
    }

    /// Store the object that `write` writes, hashed while it is written: the bytes go
    /// through a buffer to a temporary file beside the objects and never exist whole in
    /// memory. Returns the digest; an intact object of that digest is left alone.
    pub fn put_with(
        &self,
        write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
    ) -> Result<Digest, StoreError> {
        let dir = self.root.join("cas");
        match self.put_stream(write)? {
            Ok((digest, _, ())) => Ok(digest),
            Err(e) => Err(io_err(&dir)(e)),
        }
    }

    /// [`Store::put_with`] for a writer that also returns a value or fails with its own
    /// error (a stage writing a blob): the digest, the length and the value. When `write`
    /// fails, its temporary file is deleted and nothing becomes visible under any name;
    /// a process killed mid-write leaves only a `.tmp-` file, which no reader looks at.
    pub fn put_stream<T, E>(
        &self,
        write: impl FnOnce(&mut dyn Write) -> Result<T, E>,
    ) -> Result<Result<(Digest, u64, T), E>, StoreError> {
        let (tmp, mut sink) = self.incoming()?;
        let dir = self.root.join("cas");
        let value = match write(&mut sink) {
            Ok(v) => v,
            Err(e) => return Ok(Err(e)),
        };
        let (digest, len) = finish(sink).map_err(io_err(&dir))?;
        self.commit(tmp, &digest)?;
        Ok(Ok((digest, len, value)))
    }

    /// Store the object read from `source` (a download) only if its bytes hash to
    /// `expected`. Nothing is stored when the source fails or the bytes are wrong.
    pub fn put_verified(
        &self,
        source: &mut dyn Read,
        expected: &Digest,
    ) -> Result<Incoming, StoreError> {
        let (tmp, mut sink) = self.incoming()?;
        let dir = self.root.join("cas");
        let mut buf = vec![0u8; COPY_BUFFER];
        loop {
            let n = match source.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Ok(Incoming::SourceFailed(e)),
            };
            sink.write_all(&buf[..n]).map_err(io_err(&dir))?;
        }
        let (digest, len) = finish(sink).map_err(io_err(&dir))?;
        if digest != *expected {
            return Ok(Incoming::Mismatch { got: digest, len });
        }
        self.commit(tmp, &digest)?;
        Ok(Incoming::Stored { len })
    }

    /// A temporary file in `cas/` (same file system as the objects, so the final rename is
    /// atomic) and a buffered, hashing writer into it.
    fn incoming(&self) -> Result<(tempfile::TempPath, Incomer), StoreError> {
        let dir = self.root.join("cas");
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let tmp = tempfile::Builder::new()
            .prefix(".tmp-")
            .tempfile_in(&dir)
            .map_err(io_err(&dir))?;
        let (file, path) = tmp.into_parts();
        let sink = io::BufWriter::with_capacity(COPY_BUFFER, Hashing::new(file));
        Ok((path, sink))
    }

    /// Move a written, fsynced temporary object to its name, unless an intact object is
    /// already there.
    fn commit(&self, tmp: tempfile::TempPath, digest: &Digest) -> Result<(), StoreError> {
        let path = self.sharded("cas", &digest.to_hex());
        if matches!(hash_file(&path), Ok(Some((d, _))) if d == *digest) {
            return Ok(());
        }
        let dir = path.parent().expect("sharded path has a parent");
        fs::create_dir_all(dir).map_err(io_err(dir))?;
        tmp.persist(&path).map_err(|e| io_err(&path)(e.error))?;
        Ok(())
    }

    /// Re-hash an object without holding it (a cache hit whose value may never be needed):
    /// its length when intact; a corrupt object is removed.
    pub fn check(&self, digest: &Digest) -> Result<Check, StoreError> {
        let path = self.sharded("cas", &digest.to_hex());
        match hash_file(&path).map_err(io_err(&path))? {
            None => Ok(Check::Missing),
            Some((d, len)) if d == *digest => {
                if let Ok(f) = File::open(&path) {
                    let _ = f.set_modified(SystemTime::now());
                }
                Ok(Check::Intact { len })
            }
            Some(_) => {
                let _ = fs::remove_file(&path);
                Ok(Check::Corrupt)
            }
        }
    }

    /// Open an object to stream it out (an upload). The reader re-hashes as it goes and
    /// fails before its last bytes if they do not match the name, so a damaged object is
    /// never sent whole. `None` when the object is missing.
    pub fn open_object(&self, digest: &Digest) -> Result<Option<ObjectReader>, StoreError> {
        let path = self.sharded("cas", &digest.to_hex());
        let file = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(io_err(&path)(e)),
        };
        let len = file.metadata().map_err(io_err(&path))?.len();
        Ok(Some(ObjectReader {
            file,
            hasher: blake3::Hasher::new(),
            expected: *digest,
            len,
            read: 0,
        }))
    }

    /// The file of an object, to map or read it in place (`None` when missing). The
    /// caller checks its hash: this only opens it.
    pub(crate) fn object_file(&self, digest: &Digest) -> Result<Option<File>, StoreError> {
        let path = self.sharded("cas", &digest.to_hex());
        match File::open(&path) {
            Ok(f) => Ok(Some(f)),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err(&path)(e)),
        }
    }

    /// Read an object and check its hash.
    pub fn get(&self, digest: &Digest) -> Result<Read_, StoreError> {
        let path = self.sharded("cas", &digest.to_hex());
        let mut bytes = Vec::new();
        match File::open(&path) {
            Ok(mut f) => {
                f.read_to_end(&mut bytes).map_err(io_err(&path))?;
                let _ = f.set_modified(SystemTime::now());
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Read_::Missing),
            Err(e) => return Err(io_err(&path)(e)),
        }
        if blake3::hash(&bytes) != *digest {
            let _ = fs::remove_file(&path);
            return Ok(Read_::Corrupt);
        }
        Ok(Read_::Hit(bytes))
    }

    /// The action entry recorded for a stage key (`None` when missing or malformed).
    pub fn action(&self, key: &Digest) -> Option<ActionEntry> {
        let path = self.sharded("ac", &key.to_hex());
        fs::read_to_string(path)
            .ok()
            .and_then(|s| ActionEntry::parse(&s))
    }

    pub fn set_action(&self, key: &Digest, entry: &ActionEntry) -> Result<(), StoreError> {
        let path = self.sharded("ac", &key.to_hex());
        self.write_atomic(&path, entry.to_text().as_bytes())
    }

    /// Re-hash an action entry's output object and every blob it names. The first object
    /// that is not intact decides: a corrupt one (removed) is reported, a missing one is
    /// a plain miss.
    pub fn check_entry(&self, entry: &ActionEntry) -> Result<EntryCheck, StoreError> {
        for d in entry.objects() {
            match self.check(d)? {
                Check::Intact { .. } => {}
                Check::Missing => return Ok(EntryCheck::Missing),
                Check::Corrupt => return Ok(EntryCheck::Corrupt(*d)),
            }
        }
        Ok(EntryCheck::Intact)
    }

    /// Path of the explain record of a stage.
    pub fn explain_path(&self, project: &str, tile: &str, stage: &str) -> PathBuf {
        self.root
            .join("explain")
            .join(project)
            .join(tile)
            .join(format!("{stage}.json"))
    }

    /// Sizes and counts.
    pub fn stats(&self) -> Stats {
        let (cas_objects, cas_bytes) = dir_usage(&self.root.join("cas"));
        let (ac_entries, ac_bytes) = dir_usage(&self.root.join("ac"));
        Stats {
            cas_objects,
            cas_bytes,
            ac_entries,
            ac_bytes,
        }
    }

    /// Delete least-recently-used objects until the store holds at most `max_bytes`.
    /// Action-cache entries whose object is gone become misses by themselves.
    pub fn gc(&self, max_bytes: u64) -> Result<GcReport, StoreError> {
        let mut objects = Vec::new();
        walk(&self.root.join("cas"), &mut |p, meta| {
            let t = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
            objects.push((t, p.to_path_buf(), meta.len()));
        });
        // Oldest first; ties broken by path so gc is deterministic.
        objects.sort();
        let mut total: u64 = objects.iter().map(|o| o.2).sum();
        let mut report = GcReport::default();
        for (_, path, len) in objects {
            if total <= max_bytes {
                break;
            }
            fs::remove_file(&path).map_err(io_err(&path))?;
            total -= len;
            report.removed_objects += 1;
            report.removed_bytes += len;
        }
        report.remaining_bytes = total;
        Ok(report)
    }
}

/// `write_atomic` for any path (also used for output folders).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir)?;
    let mut tmp = tempfile::Builder::new().prefix(".tmp-").tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// A writer that hashes (blake3) and counts what passes through it.
pub struct Hashing<W> {
    inner: W,
    hasher: blake3::Hasher,
    len: u64,
}

impl<W: Write> Hashing<W> {
    pub fn new(inner: W) -> Self {
        Hashing {
            inner,
            hasher: blake3::Hasher::new(),
            len: 0,
        }
    }
}

impl<W: Write> Write for Hashing<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.len += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

type Incomer = io::BufWriter<Hashing<File>>;

/// Flush and fsync an incoming object; its digest and length.
fn finish(sink: Incomer) -> io::Result<(Digest, u64)> {
    let hashing = sink.into_inner().map_err(|e| e.into_error())?;
    hashing.inner.sync_all()?;
    Ok((hashing.hasher.finalize(), hashing.len))
}

/// The blake3 digest and length of a file, read through a buffer; `None` when missing.
fn hash_file(path: &Path) -> io::Result<Option<(Digest, u64)>> {
    let mut file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let mut hashing = Hashing::new(io::sink());
    io::copy(
        &mut io::BufReader::with_capacity(COPY_BUFFER, &mut file),
        &mut hashing,
    )?;
    Ok(Some((hashing.hasher.finalize(), hashing.len)))
}

/// An object being streamed out of the store, re-hashed as it is read (see
/// [`Store::open_object`]).
pub struct ObjectReader {
    file: File,
    hasher: blake3::Hasher,
    expected: Digest,
    len: u64,
    read: u64,
}

impl ObjectReader {
    /// The object's length in bytes (for a `Content-Length`).
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Read for ObjectReader {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.file.read(buf)?;
        self.hasher.update(&buf[..n]);
        self.read += n as u64;
        let at_end = n == 0 || self.read >= self.len;
        if at_end && (self.read != self.len || self.hasher.finalize() != self.expected) {
            // Withhold the last bytes: the receiver sees a short body, never a whole wrong one.
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("cache object {} changed while it was read", self.expected),
            ));
        }
        Ok(n)
    }
}

/// What `glint cache verify` found.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct VerifyReport {
    pub objects: u64,
    pub actions: u64,
    /// Objects whose bytes do not hash to their name.
    pub corrupt_objects: Vec<String>,
    /// Action entries that are not a key → digest record.
    pub malformed_actions: Vec<String>,
    /// Action entries whose object is gone (after `gc`): harmless misses.
    pub dangling_actions: u64,
}

impl VerifyReport {
    /// True when nothing is damaged.
    pub fn is_clean(&self) -> bool {
        self.corrupt_objects.is_empty() && self.malformed_actions.is_empty()
    }
}

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Stats {
    pub cas_objects: u64,
    pub cas_bytes: u64,
    pub ac_entries: u64,
    pub ac_bytes: u64,
}

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct GcReport {
    pub removed_objects: u64,
    pub removed_bytes: u64,
    pub remaining_bytes: u64,
}

fn walk(dir: &Path, f: &mut dyn FnMut(&Path, &fs::Metadata)) {
    let Ok(rd) = fs::read_dir(dir) else { return };
    let mut entries: Vec<_> = rd.flatten().collect();
    entries.sort_by_key(|e| e.file_name());
    for e in entries {
        let p = e.path();
        let Ok(meta) = e.metadata() else { continue };
        if meta.is_dir() {
            walk(&p, f);
        } else if !e.file_name().to_string_lossy().starts_with(".tmp-") {
            f(&p, &meta);
        }
    }
}

/// Every object file under `dir` (temporary files excluded), for tests.
#[cfg(test)]
pub(crate) fn tests_walk(dir: &Path, out: &mut Vec<PathBuf>) {
    walk(dir, &mut |p, _| out.push(p.to_path_buf()));
}

fn dir_usage(dir: &Path) -> (u64, u64) {
    let (mut n, mut b) = (0, 0);
    walk(dir, &mut |_, m| {
        n += 1;
        b += m.len();
    });
    (n, b)
}

/// Parse sizes like `500M`, `2G`, `10k`, `12345`.
pub fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let split = s
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(s.len());
    let (num, unit) = s.split_at(split);
    let n: f64 = num.parse().ok()?;
    let mult = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kb" | "kib" => 1024.0,
        "m" | "mb" | "mib" => 1024.0 * 1024.0,
        "g" | "gb" | "gib" => 1024.0 * 1024.0 * 1024.0,
        _ => return None,
    };
    (n >= 0.0).then_some((n * mult) as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn put_get_roundtrip_and_corruption_is_a_miss() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let d = store.put(b"hello facets").unwrap();
        assert!(matches!(store.get(&d).unwrap(), Read_::Hit(b) if b == b"hello facets"));
        let path = store.sharded("cas", &d.to_hex());
        let mut bytes = fs::read(&path).unwrap();
        bytes[0] ^= 1;
        fs::write(&path, bytes).unwrap();
        assert!(matches!(store.get(&d).unwrap(), Read_::Corrupt));
        assert!(matches!(store.get(&d).unwrap(), Read_::Missing));
    }

    #[test]
    fn streamed_objects_are_hashed_while_written_and_checked_before_use() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        // Larger than the copy buffer, written in odd-sized pieces.
        let big: Vec<u8> = (0..COPY_BUFFER * 3 + 17)
            .map(|i| (i * 31 % 251) as u8)
            .collect();
        let d = store
            .put_with(|w| big.chunks(1000).try_for_each(|c| w.write_all(c)))
            .unwrap();
        assert_eq!(d, blake3::hash(&big));
        assert_eq!(
            store.check(&d).unwrap(),
            Check::Intact {
                len: big.len() as u64
            }
        );
        // A download is stored only under the name its bytes hash to.
        let other = blake3::hash(b"other");
        let r = store.put_verified(&mut &big[..], &other).unwrap();
        assert!(matches!(r, Incoming::Mismatch { got, .. } if got == d));
        assert_eq!(store.check(&other).unwrap(), Check::Missing);
        let r = store.put_verified(&mut &b"other"[..], &other).unwrap();
        assert!(matches!(r, Incoming::Stored { len: 5 }));
        // Streaming out re-hashes: a damaged object fails before its last bytes.
        let mut out = Vec::new();
        store
            .open_object(&d)
            .unwrap()
            .unwrap()
            .read_to_end(&mut out)
            .unwrap();
        assert_eq!(out, big);
        let path = store.sharded("cas", &d.to_hex());
        let mut bad = big.clone();
        bad[COPY_BUFFER + 5] ^= 1;
        fs::write(&path, &bad).unwrap();
        let mut sent = Vec::new();
        let err = store
            .open_object(&d)
            .unwrap()
            .unwrap()
            .read_to_end(&mut sent);
        assert!(err.is_err() && sent.len() < big.len());
        assert_eq!(store.check(&d).unwrap(), Check::Corrupt);
        assert_eq!(store.check(&d).unwrap(), Check::Missing);
        // No temporary files are left beside the objects.
        let tmp = fs::read_dir(dir.path().join("cas"))
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(".tmp-"))
            .count();
        assert_eq!(tmp, 0);
    }

    #[test]
    fn gc_evicts_least_recently_used_first() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let old = store.put(&[1u8; 1000]).unwrap();
        let new = store.put(&[2u8; 1000]).unwrap();
        let old_path = store.sharded("cas", &old.to_hex());
        File::options()
            .write(true)
            .open(&old_path)
            .unwrap()
            .set_modified(SystemTime::UNIX_EPOCH)
            .unwrap();
        let r = store.gc(1500).unwrap();
        assert_eq!(r.removed_objects, 1);
        assert!(matches!(store.get(&old).unwrap(), Read_::Missing));
        assert!(matches!(store.get(&new).unwrap(), Read_::Hit(_)));
    }

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("10k"), Some(10240));
        assert_eq!(parse_size("2M"), Some(2 * 1024 * 1024));
        assert_eq!(parse_size("7"), Some(7));
        assert_eq!(parse_size("x"), None);
    }

    #[test]
    fn verify_finds_corrupt_objects_and_malformed_actions() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _lock) = Store::open_locked(dir.path(), || {}).unwrap();
        let d = store.put(b"object").unwrap();
        store
            .set_action(
                &Digest::from_bytes([7u8; 32]),
                &ActionEntry::new(d, Vec::new()),
            )
            .unwrap();
        assert!(store.verify().is_clean());
        assert_eq!((store.verify().objects, store.verify().actions), (1, 1));
        let path = store.sharded("cas", &d.to_hex());
        fs::write(&path, b"objecT").unwrap();
        let bad = store.sharded("ac", &Digest::from_bytes([8u8; 32]).to_hex());
        fs::create_dir_all(bad.parent().unwrap()).unwrap();
        fs::write(bad, b"not a digest").unwrap();
        let r = store.verify();
        assert_eq!(r.corrupt_objects.len(), 1);
        assert_eq!(r.malformed_actions.len(), 1);
        assert!(!r.is_clean());
    }

    #[test]
    fn a_cache_of_another_format_is_emptied_only_under_the_lock() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let d = store.put(b"kept").unwrap();
        fs::write(dir.path().join("FORMAT"), "0\n").unwrap();
        // Opening without the lock (graph, stats) never wipes.
        let again = Store::open(dir.path()).unwrap();
        assert!(!again.format_is_current());
        assert!(matches!(again.get(&d).unwrap(), Read_::Hit(_)));
        let (locked, _lock) = Store::open_locked(dir.path(), || {}).unwrap();
        assert!(locked.format_is_current());
        assert!(matches!(locked.get(&d).unwrap(), Read_::Missing));
    }
}
