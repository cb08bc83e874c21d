//! Blobs: the large files of a stage's output (G-code, STL, the height PNG, the `.glb`,
//! the report's files), written by the stage as a stream straight into the store.
//!
//! A stage never holds such a file whole: [`StageCtx::blob`](super::StageCtx::blob) hands
//! it a writer into a temporary file beside the store's objects, hashed while written,
//! fsynced and renamed to its digest (as every object, [`Store::put_stream`]); the stage's
//! output carries only the small [`Blob`] handle. So:
//! - the handle's digest is part of the output's encoding: equal bytes give equal output
//!   digests, other bytes other ones, and keys downstream and early cutoff stay exact;
//! - the engine records the blobs a run wrote in the stage's action entry
//!   ([`ActionEntry`](super::store::ActionEntry)), after the output object; a hit needs the
//!   output *and* every blob intact (re-hashed), so a missing or damaged blob is a miss and
//!   the stage reruns — an output never names bytes the store cannot give back;
//! - a failed or cancelled write deletes its temporary file, a killed one leaves only a
//!   `.tmp-` file no reader looks at: no object appears under a name its bytes do not have;
//! - readers (the output folder, `glint serve` reads those files) copy a blob out through
//!   [`copy_blob`], which re-hashes as it reads and fails before the end on a mismatch.
//!
//! An output names only blobs its own run wrote (an input's handle is not re-listed, so a
//! stage must not pass one through: it writes its own copy instead).

use std::io::{self, Write};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use super::store::{Digest, Store};
use super::StageError;

/// A file in the store that a stage's output refers to: its blake3 digest and length.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Blob {
    digest: [u8; 32],
    len: u64,
}

impl Blob {
    pub fn digest(&self) -> Digest {
        Digest::from_bytes(self.digest)
    }

    /// Length in bytes.
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// Where a running stage's blobs go: the store, and the digests written so far (which
/// the engine puts in the stage's action entry).
pub struct BlobSink<'a> {
    store: &'a Store,
    written: Mutex<Vec<Digest>>,
}

impl<'a> BlobSink<'a> {
    pub(crate) fn new(store: &'a Store) -> Self {
        BlobSink {
            store,
            written: Mutex::new(Vec::new()),
        }
    }

    /// The digests of every blob written, in no particular order.
    pub(crate) fn into_written(self) -> Vec<Digest> {
        self.written.into_inner().unwrap_or_else(|e| e.into_inner())
    }

    /// Stream one blob: `write` gets a buffered, hashing writer into a temporary file of
    /// the store and may return a value besides (a program's statistics). On error nothing
    /// is stored.
    pub fn write<T>(
        &self,
        write: impl FnOnce(&mut dyn Write) -> Result<T, StageError>,
    ) -> Result<(Blob, T), StageError> {
        let (digest, len, value) = self
            .store
            .put_stream(write)
            .map_err(|e| StageError::Failed(e.to_string()))??;
        self.written
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(digest);
        let blob = Blob {
            digest: *digest.as_bytes(),
            len,
        };
        Ok((blob, value))
    }

    /// A blob of bytes the stage already has (a small figure).
    pub fn bytes(&self, bytes: &[u8]) -> Result<Blob, StageError> {
        self.write(|w| w.write_all(bytes).map_err(write_failed))
            .map(|(b, ())| b)
    }
}

/// A write into a blob failed (the disk is full, …).
pub fn write_failed(e: io::Error) -> StageError {
    StageError::Failed(format!("cannot write to the cache: {e}"))
}

/// Copy a blob out of the store into `out`, re-hashed on the way: an error (before the
/// last bytes) when it is missing, damaged or not the handle's length. Returns the length.
pub fn copy_blob(store: &Store, blob: &Blob, out: &mut dyn Write) -> io::Result<u64> {
    let digest = blob.digest();
    let Some(mut reader) = store
        .open_object(&digest)
        .map_err(|e| io::Error::other(e.to_string()))?
    else {
        return Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("cache object {digest} is missing"),
        ));
    };
    if reader.len() != blob.len() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("cache object {digest} has the wrong length"),
        ));
    }
    let mut buf = vec![0u8; 256 * 1024];
    let mut copied = 0;
    loop {
        match io::Read::read(&mut reader, &mut buf) {
            Ok(0) => return Ok(copied),
            Ok(n) => {
                out.write_all(&buf[..n])?;
                copied += n as u64;
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

/// A blob's bytes, read in place: a read-only memory map of the store's file, or the file
/// read into memory where it cannot be mapped. A stage reads a large input (the as-milled
/// raster) through it without holding a second copy; the pages are the kernel's, shared
/// and dropped under memory pressure.
pub struct BlobBytes {
    bytes: Bytes,
}

enum Bytes {
    Mapped(memmap2::Mmap),
    Read(Vec<u8>),
}

impl BlobBytes {
    pub fn bytes(&self) -> &[u8] {
        match &self.bytes {
            Bytes::Mapped(m) => m,
            Bytes::Read(v) => v,
        }
    }

    /// Whether the bytes are a memory map (not a copy).
    pub fn is_mapped(&self) -> bool {
        matches!(self.bytes, Bytes::Mapped(_))
    }
}

/// Open a blob to read it in place, re-hashed once: an error when it is missing, damaged
/// or not the handle's length (a damaged blob already makes its stage a miss when the
/// engine checks a hit; this is the same promise for a blob read later in the build).
pub fn map_blob(store: &Store, blob: &Blob) -> io::Result<BlobBytes> {
    let digest = blob.digest();
    let file = store
        .object_file(&digest)
        .map_err(|e| io::Error::other(e.to_string()))?
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::NotFound,
                format!("cache object {digest} is missing"),
            )
        })?;
    // SAFETY: store objects are immutable once renamed to their digest (every write goes
    // to a temporary file first) and removing one leaves an open map valid, so the mapped
    // bytes do not change under the reader; the hash check below catches a file damaged
    // before it was mapped.
    let bytes = match blob.len() {
        0 => Bytes::Read(Vec::new()),
        _ => match unsafe { memmap2::Mmap::map(&file) } {
            Ok(m) => Bytes::Mapped(m),
            Err(_) => {
                let mut v = Vec::new();
                io::Read::read_to_end(&mut &file, &mut v)?;
                Bytes::Read(v)
            }
        },
    };
    let out = BlobBytes { bytes };
    let b = out.bytes();
    if b.len() as u64 != blob.len() || blake3::hash(b) != digest {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("cache object {digest} is damaged"),
        ));
    }
    Ok(out)
}

#[cfg(test)]
#[path = "blob_tests.rs"]
mod tests;
