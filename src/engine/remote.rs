//! A shared cache over HTTP, in the shape of Bazel's HTTP caching protocol:
//! `GET`/`PUT <base>/ac/<key>` and `<base>/cas/<digest>` (served by nginx with WebDAV
//! `PUT`, bazel-remote without validation, or any S3-style proxy in front of them).
//!
//! The remote is a second tier behind the local [`Store`]; the engine asks it only after a
//! local miss. Invariants (ARCHITECTURE.md, "REAPI"):
//! - an action entry is the output's hex digest and a newline, then one line per blob the
//!   output names, as in the local store;
//! - a download is streamed into the local store, re-hashed on the way, and stored only if
//!   it hashes to the name the action entry gave; nothing is used before it is stored;
//! - an upload streams the local objects (the blobs, then the output), re-hashed as they are
//!   read, and an action entry is uploaded only after every object it names was accepted;
//!   an entry any of whose objects the remote lacks is a miss;
//! - a fault (refused connection, timeout, 5xx, a refused `PUT`, a short body) never fails a
//!   build: the first one is reported once and the remote is not used again in this build.
//!   A `404` is an ordinary miss.
//! - the authentication header's value is never printed, logged or put in an error.

use std::io::Read;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use super::store::{ActionEntry, Digest, Incoming, Store, StoreError};

/// Where the shared cache is and how to talk to it. Comes from the command line and the
/// environment only: a project file must not choose where a build uploads.
#[derive(Clone)]
pub struct RemoteConfig {
    /// `http://host:port/optional/prefix`.
    pub url: String,
    /// Download only; never `PUT`.
    pub read_only: bool,
    /// An extra request header (`GLINT_REMOTE_CACHE_HEADER`), e.g. for authentication.
    pub header: Option<(String, String)>,
    /// Bound on one request from connect to the last byte.
    pub timeout: Duration,
}

impl std::fmt::Debug for RemoteConfig {
    /// Never shows the header's value (it is usually a secret).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RemoteConfig")
            .field("url", &display_url(&self.url))
            .field("read_only", &self.read_only)
            .field("header", &self.header.as_ref().map(|(n, _)| (n, "…")))
            .field("timeout", &self.timeout)
            .finish()
    }
}

/// A remote-cache setting that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(
        "remote cache URL `{0}`: only http:// URLs are supported (put a TLS proxy in front \
         of the server for https)"
    )]
    Scheme(String),
    #[error(
        "GLINT_REMOTE_CACHE_HEADER must be `Name: value` with a valid header name and value \
         (the value is not shown)"
    )]
    Header,
}

/// Default bound on one request (connect to last byte).
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);
/// Bound on connecting, whatever the total.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// An action entry is a line of 64 hex digits per object (the output and its blobs: the
/// images stage names about twenty); anything this long is not one.
const MAX_ACTION_BYTES: u64 = 64 * 1024;

impl RemoteConfig {
    /// Check the URL and parse the header (`Name: value`).
    pub fn new(
        url: &str,
        read_only: bool,
        header: Option<&str>,
        timeout: Duration,
    ) -> Result<RemoteConfig, ConfigError> {
        let url = url.trim().trim_end_matches('/').to_string();
        if !url.starts_with("http://") || url.len() <= "http://".len() {
            return Err(ConfigError::Scheme(display_url(&url)));
        }
        let header = match header {
            None => None,
            Some(h) => {
                let (name, value) = h.split_once(':').ok_or(ConfigError::Header)?;
                let (name, value) = (name.trim(), value.trim());
                let valid = ureq::http::HeaderName::from_bytes(name.as_bytes()).is_ok()
                    && ureq::http::HeaderValue::from_str(value).is_ok();
                if !valid || name.is_empty() {
                    return Err(ConfigError::Header);
                }
                Some((name.to_string(), value.to_string()))
            }
        };
        Ok(RemoteConfig {
            url,
            read_only,
            header,
            timeout,
        })
    }
}

/// A URL as it may be shown: without `user:password@`.
pub fn display_url(url: &str) -> String {
    match url.split_once("://") {
        Some((scheme, rest)) => {
            let (authority, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
            let host = authority.rsplit_once('@').map_or(authority, |(_, h)| h);
            format!("{scheme}://{host}{path}")
        }
        None => url.to_string(),
    }
}

/// Why the remote could not be used (shown once, then the build goes on locally).
#[derive(Debug, thiserror::Error)]
pub enum Fault {
    #[error("{0}")]
    Http(String),
    #[error("answered {0}")]
    Status(u16),
    #[error("the action entry for {0}… is not a digest")]
    BadAction(String),
    #[error("the download of {0}… broke off: {1}")]
    Broken(String, String),
    #[error(transparent)]
    Local(#[from] StoreError),
}

impl From<ureq::Error> for Fault {
    fn from(e: ureq::Error) -> Self {
        match e {
            ureq::Error::StatusCode(code) => Fault::Status(code),
            // ureq's messages name the host and the kind of failure, never request headers.
            other => Fault::Http(other.to_string()),
        }
    }
}

/// What fetching an object found.
#[derive(Debug, PartialEq, Eq)]
pub enum Fetched {
    Stored {
        len: u64,
    },
    Missing,
    /// The server's bytes did not hash to the name: nothing was stored.
    Corrupt,
}

/// A client for one remote cache during one build.
pub struct Remote {
    config: RemoteConfig,
    agent: ureq::Agent,
    /// Set at the first fault: the rest of the build does not use the remote.
    off: AtomicBool,
}

impl Remote {
    pub fn new(config: RemoteConfig) -> Remote {
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(config.timeout))
            .timeout_connect(Some(CONNECT_TIMEOUT.min(config.timeout)))
            // A redirect could carry the header to another host.
            .max_redirects(0)
            .http_status_as_error(true)
            .build()
            .new_agent();
        Remote {
            config,
            agent,
            off: AtomicBool::new(false),
        }
    }

    pub fn config(&self) -> &RemoteConfig {
        &self.config
    }

    /// False after a fault.
    pub fn usable(&self) -> bool {
        !self.off.load(Ordering::Relaxed)
    }

    /// Whether this build may upload.
    pub fn writable(&self) -> bool {
        self.usable() && !self.config.read_only
    }

    /// Stop using the remote; true only for the first caller (who reports it).
    pub fn switch_off(&self) -> bool {
        !self.off.swap(true, Ordering::Relaxed)
    }

    fn url(&self, kind: &str, digest: &Digest) -> String {
        format!("{}/{kind}/{}", self.config.url, digest.to_hex())
    }

    fn get(&self, url: &str) -> Result<Option<ureq::Body>, Fault> {
        let mut req = self.agent.get(url);
        if let Some((name, value)) = &self.config.header {
            req = req.header(name, value);
        }
        match req.call() {
            Ok(resp) if resp.status().as_u16() == 200 => Ok(Some(resp.into_body())),
            Ok(resp) => Err(Fault::Status(resp.status().as_u16())),
            Err(ureq::Error::StatusCode(404)) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    fn put(&self, url: &str, body: &mut dyn Read, len: u64) -> Result<(), Fault> {
        let mut req = self
            .agent
            .put(url)
            .header("Content-Length", len.to_string())
            .header("Content-Type", "application/octet-stream");
        if let Some((name, value)) = &self.config.header {
            req = req.header(name, value);
        }
        match req.send(ureq::SendBody::from_reader(body)) {
            Ok(resp) if resp.status().is_success() => Ok(()),
            Ok(resp) => Err(Fault::Status(resp.status().as_u16())),
            Err(e) => Err(e.into()),
        }
    }

    /// The action entry the remote holds for `key` (the output's digest and its blobs');
    /// `None` on a miss.
    pub fn action(&self, key: &Digest) -> Result<Option<ActionEntry>, Fault> {
        let Some(body) = self.get(&self.url("ac", key))? else {
            return Ok(None);
        };
        let text = body
            .into_with_config()
            .limit(MAX_ACTION_BYTES)
            .read_to_string()
            .map_err(Fault::from)?;
        ActionEntry::parse(&text)
            .map(Some)
            .ok_or_else(|| Fault::BadAction(key.to_hex()[..12].to_string()))
    }

    /// Download an object straight into the local store, re-hashed on the way.
    pub fn fetch(&self, store: &Store, digest: &Digest) -> Result<Fetched, Fault> {
        let Some(body) = self.get(&self.url("cas", digest))? else {
            return Ok(Fetched::Missing);
        };
        let mut reader = body.into_with_config().reader();
        match store.put_verified(&mut reader, digest)? {
            Incoming::Stored { len } => Ok(Fetched::Stored { len }),
            Incoming::Mismatch { .. } => Ok(Fetched::Corrupt),
            Incoming::SourceFailed(e) => Err(Fault::Broken(
                digest.to_hex()[..12].to_string(),
                e.to_string(),
            )),
        }
    }

    /// Upload an entry's objects (its blobs, then the output) and then the entry that
    /// names them.
    pub fn upload(&self, store: &Store, key: &Digest, entry: &ActionEntry) -> Result<(), Fault> {
        for digest in entry.objects() {
            let Some(mut object) = store.open_object(digest)? else {
                return Ok(()); // removed by a concurrent gc: nothing to share
            };
            let len = object.len();
            self.put(&self.url("cas", digest), &mut object, len)?;
        }
        let entry = entry.to_text();
        self.put(
            &self.url("ac", key),
            &mut entry.as_bytes(),
            entry.len() as u64,
        )
    }
}

#[cfg(test)]
#[path = "remote_tests.rs"]
mod tests;
