//! `glint watch --serve`: the output folder over HTTP, with a page that follows the builds.
//!
//! - Loopback only, unless the user names `0.0.0.0:PORT` explicitly ([`parse_addr`]).
//! - Files come from the output folder and nowhere else: `..`, `.` and hidden segments and
//!   symlinks anywhere under the folder are refused, an unknown path is a 404
//!   ([`resolve`]). The check runs on the raw request target, before anything could
//!   normalise it.
//! - Every HTML page is served with a small live panel appended: the build id it shows, the
//!   stage running, the last failure's diagnostic. Its script polls `/_glint/status` and
//!   reloads the page when the build id changes. The files on disk stay the pure,
//!   byte-identical pages `build` writes; only the served copy carries the panel.
//! - A failed build changes nothing on disk (outputs are replaced atomically, and only by
//!   a good build), so the page keeps showing the last good outputs under the diagnostic.
//!
//! The HTTP itself is `tiny_http`'s; this module decides what may be served.

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::build::BuildSummary;
use crate::report::esc;

/// The address `--serve` uses when given without one.
pub const DEFAULT_ADDR: &str = "127.0.0.1:7878";

/// The status endpoint the page polls.
pub const STATUS_PATH: &str = "/_glint/status";

/// Why an address or a request was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ServeError {
    #[error("`{0}` is not an address: expected HOST:PORT, e.g. 127.0.0.1:7878 or localhost:7878")]
    BadAddr(String),
    #[error("refusing to serve on `{0}`: only a loopback address (127.0.0.1, ::1, localhost) or, to open it to the network on purpose, 0.0.0.0:PORT")]
    NotLoopback(String),
    #[error("cannot listen on {addr}: {message}")]
    Listen { addr: String, message: String },
}

/// Parse `--serve`'s value. Loopback addresses and `localhost` are allowed; `0.0.0.0:PORT`
/// only when spelled out, so that no typo or default exposes the folder to the network.
pub fn parse_addr(text: &str) -> Result<SocketAddr, ServeError> {
    let text = text.trim();
    let addr = if let Some(port) = text.strip_prefix("localhost:") {
        let port: u16 = port.parse().map_err(|_| ServeError::BadAddr(text.into()))?;
        SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port)
    } else {
        text.parse::<SocketAddr>()
            .map_err(|_| ServeError::BadAddr(text.into()))?
    };
    let explicit_any =
        addr.ip() == IpAddr::V4(Ipv4Addr::UNSPECIFIED) && text.starts_with("0.0.0.0:");
    if addr.ip().is_loopback() || explicit_any {
        Ok(addr)
    } else {
        Err(ServeError::NotLoopback(text.into()))
    }
}

/// Why a request path gets no file.
#[derive(Debug, PartialEq, Eq)]
pub enum Refusal {
    /// `..`, `.`, a hidden segment, a backslash or NUL, a symlink, or a path that escapes.
    Forbidden,
    /// Nothing there.
    NotFound,
}

/// The file under `root` that a raw request target names, or why there is none.
///
/// Segments are percent-decoded one by one (so `%2e%2e` is `..` and `%2f` cannot smuggle
/// a separator), every prefix is checked with `symlink_metadata` so no symlink is followed,
/// and the canonical result must still lie under the canonical root. A folder serves its
/// `index.html`, and `/` serves the project's index page.
pub fn resolve(root: &Path, target: &str) -> Result<PathBuf, Refusal> {
    let path = target.split(['?', '#']).next().unwrap_or("");
    let Some(path) = path.strip_prefix('/') else {
        return Err(Refusal::Forbidden);
    };
    let root = root.canonicalize().map_err(|_| Refusal::NotFound)?;
    let mut file = root.clone();
    for raw in path.split('/').filter(|s| !s.is_empty()) {
        let seg = percent_encoding::percent_decode_str(raw)
            .decode_utf8()
            .map_err(|_| Refusal::Forbidden)?;
        if seg.starts_with('.') || seg.contains(['/', '\\', '\0']) {
            return Err(Refusal::Forbidden);
        }
        file.push(&*seg);
        no_symlink(&file)?;
    }
    if std::fs::symlink_metadata(&file)
        .map_err(|_| Refusal::NotFound)?
        .is_dir()
    {
        file.push("index.html");
        no_symlink(&file)?;
    }
    let meta = std::fs::symlink_metadata(&file).map_err(|_| Refusal::NotFound)?;
    if !meta.is_file() {
        return Err(Refusal::NotFound);
    }
    // Belt and braces: whatever the checks above missed, the file must be under the root.
    match file.canonicalize() {
        Ok(c) if c.starts_with(&root) => Ok(file),
        Ok(_) => Err(Refusal::Forbidden),
        Err(_) => Err(Refusal::NotFound),
    }
}

fn no_symlink(p: &Path) -> Result<(), Refusal> {
    match std::fs::symlink_metadata(p) {
        Ok(m) if m.file_type().is_symlink() => Err(Refusal::Forbidden),
        Ok(_) => Ok(()),
        Err(_) => Err(Refusal::NotFound),
    }
}

/// The content type of a file glint writes, by extension.
fn content_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "json" => "application/json",
        "png" => "image/png",
        "svg" => "image/svg+xml",
        "glb" => "model/gltf-binary",
        "stl" => "model/stl",
        "ngc" | "nc" | "gcode" | "tap" | "txt" | "toml" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// What the page shows about the watch loop; shared by the watch loop and the server.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LiveStatus {
    /// Changes each time a build replaces outputs; the page reloads when it does.
    pub build: String,
    /// `starting`, `building`, `ok` or `failed`.
    pub state: &'static str,
    /// The long stages running now (`tile/stage`) and how far each is, 0–1.
    pub running: BTreeMap<String, f64>,
    /// The last failure's diagnostic; `None` once a build succeeds again.
    pub diagnostic: Option<String>,
}

/// The watch loop's state as the server sees it.
pub struct Live {
    session: String,
    inner: Mutex<(LiveStatus, Option<PathBuf>, u64)>,
}

impl Default for Live {
    fn default() -> Self {
        Self::new()
    }
}

impl Live {
    pub fn new() -> Self {
        // The session part keeps ids from two watch runs apart (a page left open across a
        // restart still reloads).
        let session = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let session = format!("{session:x}");
        Live {
            inner: Mutex::new((
                LiveStatus {
                    build: format!("{session}-0"),
                    state: "starting",
                    running: BTreeMap::new(),
                    diagnostic: None,
                },
                None,
                0,
            )),
            session,
        }
    }

    fn with<R>(&self, f: impl FnOnce(&mut (LiveStatus, Option<PathBuf>, u64)) -> R) -> R {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        f(&mut g)
    }

    pub fn status(&self) -> LiveStatus {
        self.with(|s| s.0.clone())
    }

    fn root(&self) -> Option<PathBuf> {
        self.with(|s| s.1.clone())
    }

    /// A build of the project writing to `out` starts.
    pub fn building(&self, out: &Path) {
        self.with(|s| {
            s.1 = Some(out.to_path_buf());
            s.0.state = "building";
            s.0.running.clear();
        });
    }

    /// The project file did not load: show why; the outputs stay as they are.
    pub fn diagnostic(&self, text: String) {
        self.with(|s| {
            s.0.state = "failed";
            s.0.running.clear();
            s.0.diagnostic = Some(text);
        });
    }

    pub fn stage_started(&self, tile: &str, stage: &str) {
        self.with(|s| s.0.running.insert(format!("{tile}/{stage}"), 0.0));
    }

    pub fn stage_progress(&self, tile: &str, stage: &str, fraction: f64) {
        self.with(|s| {
            if let Some(f) = s.0.running.get_mut(&format!("{tile}/{stage}")) {
                *f = fraction.clamp(0.0, 1.0);
            }
        });
    }

    pub fn stage_done(&self, tile: &str, stage: &str) {
        self.with(|s| s.0.running.remove(&format!("{tile}/{stage}")));
    }

    /// A build ended. A cancelled one changes nothing; any other wrote the tiles that
    /// built (so the id changes) and reports the tiles that failed.
    pub fn finished(&self, summary: &BuildSummary) {
        if summary.cancelled {
            return;
        }
        let failures: Vec<String> = summary
            .tiles
            .iter()
            .filter(|t| !t.ok)
            .map(|t| {
                format!(
                    "tile `{}`: {}",
                    t.tile,
                    t.error.as_deref().unwrap_or("failed")
                )
            })
            .collect();
        self.with(|s| {
            s.2 += 1;
            s.0.build = format!("{}-{}", self.session, s.2);
            s.0.running.clear();
            if failures.is_empty() {
                s.0.state = "ok";
                s.0.diagnostic = None;
            } else {
                s.0.state = "failed";
                s.0.diagnostic = Some(failures.join("\n"));
            }
        });
    }

    /// The build could not run at all (an output folder that may not be written, …).
    pub fn build_error(&self, text: String) {
        self.diagnostic(text);
    }
}

/// The live panel appended to every served page: the build id as `data-build` (tests and
/// the script read it), the state, and the diagnostic, already filled in so the page says
/// it without script too.
pub fn live_panel(status: &LiveStatus) -> String {
    let diag = status.diagnostic.as_deref().unwrap_or("");
    format!(
        "<div id=\"glint-live\" data-build=\"{build}\" data-state=\"{state}\" style=\"position:fixed;right:1em;bottom:1em;max-width:44em;max-height:40vh;overflow:auto;background:#fff;border:1px solid #bbb;border-radius:6px;padding:.5em .8em;font:13px/1.4 system-ui,sans-serif;box-shadow:0 2px 8px #0002;z-index:9\">\
<b>glint watch</b> · <span id=\"glint-state\">{state}</span>\
<pre id=\"glint-diagnostic\" style=\"color:#b00020;white-space:pre-wrap;margin:.4em 0 0;{hide}\">{diag}</pre></div>\n\
<script>{LIVE_JS}</script>\n",
        build = esc(&status.build),
        state = esc(&state_text(status)),
        diag = esc(diag),
        hide = if diag.is_empty() { "display:none" } else { "" },
    )
}

fn state_text(s: &LiveStatus) -> String {
    if s.running.is_empty() {
        return match (s.state, &s.diagnostic) {
            ("failed", _) => "failed; showing the last good outputs".into(),
            (st, _) => st.into(),
        };
    }
    let running: Vec<String> = s
        .running
        .iter()
        .map(|(k, f)| format!("{k} {:.0} %", f * 100.0))
        .collect();
    format!("building: {}", running.join(", "))
}

/// Polls the status and reloads on a new build id; the same text as [`state_text`].
const LIVE_JS: &str = r#"(function(){var el=document.getElementById('glint-live'),b=el.getAttribute('data-build'),st=document.getElementById('glint-state'),dg=document.getElementById('glint-diagnostic');
function text(s){var r=Object.keys(s.running);if(r.length)return 'building: '+r.map(function(k){return k+' '+Math.round(s.running[k]*100)+' %'}).join(', ');return s.state==='failed'?'failed; showing the last good outputs':s.state;}
function tick(){fetch('/_glint/status',{cache:'no-store'}).then(function(r){return r.json()}).then(function(s){if(s.build!==b){location.reload();return;}st.textContent=text(s);dg.textContent=s.diagnostic||'';dg.style.display=s.diagnostic?'':'none';setTimeout(tick,300);}).catch(function(){st.textContent='watch stopped';setTimeout(tick,2000);});}
setTimeout(tick,300);})();"#;

/// The page served before the first build wrote anything, or when the project never loaded.
fn waiting_page(status: &LiveStatus) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>glint watch</title></head><body>\n<h1>glint watch</h1><p>No outputs yet; this page reloads when the first build finishes.</p>\n{}</body></html>\n",
        live_panel(status)
    )
}

/// An HTML page with the live panel inserted before `</body>`.
fn with_panel(html: &str, status: &LiveStatus) -> String {
    let panel = live_panel(status);
    match html.rfind("</body>") {
        Some(i) => format!("{}{panel}{}", &html[..i], &html[i..]),
        None => format!("{html}{panel}"),
    }
}

/// The running server; dropping it stops it.
pub struct Server {
    http: Arc<tiny_http::Server>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The address it listens on (the real port when 0 was asked for).
    pub addr: SocketAddr,
}

impl Server {
    /// Listen on `addr` (already checked by [`parse_addr`]) and serve `live`'s folder.
    pub fn start(addr: SocketAddr, live: Arc<Live>) -> Result<Server, ServeError> {
        let http = tiny_http::Server::http(addr).map_err(|e| ServeError::Listen {
            addr: addr.to_string(),
            message: e.to_string(),
        })?;
        let addr = http
            .server_addr()
            .to_ip()
            .ok_or_else(|| ServeError::Listen {
                addr: addr.to_string(),
                message: "not an IP listener".into(),
            })?;
        let http = Arc::new(http);
        let h2 = http.clone();
        let thread = std::thread::spawn(move || {
            for rq in h2.incoming_requests() {
                let live = live.clone();
                // One thread per request: a slow download of a large file must not stall
                // the page's status polls.
                std::thread::spawn(move || answer(rq, &live));
            }
        });
        Ok(Server {
            http,
            thread: Some(thread),
            addr,
        })
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.http.unblock();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn header(name: &str, value: &str) -> tiny_http::Header {
    tiny_http::Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("ASCII header")
}

fn answer(rq: tiny_http::Request, live: &Live) {
    let no_store = header("Cache-Control", "no-store");
    if !matches!(
        rq.method(),
        tiny_http::Method::Get | tiny_http::Method::Head
    ) {
        let _ = rq.respond(tiny_http::Response::from_string("GET only\n").with_status_code(405));
        return;
    }
    let url = rq.url().to_string();
    let status = live.status();
    if url.split('?').next() == Some(STATUS_PATH) {
        let body = serde_json::to_string(&status).unwrap_or_default();
        let _ = rq.respond(
            tiny_http::Response::from_string(body)
                .with_header(header("Content-Type", "application/json"))
                .with_header(no_store),
        );
        return;
    }
    let html = header("Content-Type", "text/html; charset=utf-8");
    let Some(root) = live.root() else {
        let _ = rq.respond(
            tiny_http::Response::from_string(waiting_page(&status))
                .with_status_code(503)
                .with_header(html)
                .with_header(no_store),
        );
        return;
    };
    match resolve(&root, &url) {
        Ok(file) if file.extension().is_some_and(|e| e == "html") => {
            match std::fs::read_to_string(&file) {
                Ok(text) => {
                    let _ = rq.respond(
                        tiny_http::Response::from_string(with_panel(&text, &status))
                            .with_header(html)
                            .with_header(no_store),
                    );
                }
                Err(_) => not_found(rq),
            }
        }
        Ok(file) => match std::fs::File::open(&file) {
            Ok(f) => {
                let _ = rq.respond(
                    tiny_http::Response::from_file(f)
                        .with_header(header("Content-Type", content_type(&file)))
                        .with_header(no_store),
                );
            }
            Err(_) => not_found(rq),
        },
        Err(Refusal::NotFound) if url == "/" || url.starts_with("/?") => {
            let _ = rq.respond(
                tiny_http::Response::from_string(waiting_page(&status))
                    .with_status_code(503)
                    .with_header(html)
                    .with_header(no_store),
            );
        }
        Err(Refusal::NotFound) => not_found(rq),
        Err(Refusal::Forbidden) => {
            let _ = rq.respond(
                tiny_http::Response::from_string("refused: outside the output folder\n")
                    .with_status_code(403),
            );
        }
    }
}

fn not_found(rq: tiny_http::Request) {
    let _ = rq.respond(tiny_http::Response::from_string("not found\n").with_status_code(404));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_or_an_explicit_any_address_is_accepted() {
        assert!(parse_addr("127.0.0.1:7878").is_ok());
        assert!(parse_addr("[::1]:80").is_ok());
        assert_eq!(
            parse_addr("localhost:9").unwrap(),
            "127.0.0.1:9".parse().unwrap()
        );
        assert!(parse_addr("0.0.0.0:7878").is_ok());
        assert!(matches!(
            parse_addr("192.168.1.5:7878"),
            Err(ServeError::NotLoopback(_))
        ));
        assert!(matches!(
            parse_addr("[::]:7878"),
            Err(ServeError::NotLoopback(_))
        ));
        assert!(matches!(parse_addr("7878"), Err(ServeError::BadAddr(_))));
        assert!(matches!(
            parse_addr("localhost:x"),
            Err(ServeError::BadAddr(_))
        ));
    }

    #[test]
    fn resolve_serves_inside_and_refuses_escapes_and_symlinks() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("out");
        std::fs::create_dir_all(root.join("tile")).unwrap();
        std::fs::write(root.join("index.html"), "i").unwrap();
        std::fs::write(root.join("tile/report.html"), "r").unwrap();
        std::fs::write(d.path().join("secret.toml"), "s").unwrap();
        std::os::unix::fs::symlink(d.path().join("secret.toml"), root.join("tile/link.toml"))
            .unwrap();
        std::os::unix::fs::symlink(d.path(), root.join("up")).unwrap();
        let ok = |t: &str| resolve(&root, t).unwrap();
        assert_eq!(ok("/"), root.canonicalize().unwrap().join("index.html"));
        assert!(ok("/tile/report.html?x=1").ends_with("tile/report.html"));
        for bad in [
            "/../secret.toml",
            "/tile/../../secret.toml",
            "/%2e%2e/secret.toml",
            "/tile%2f..%2f..%2fsecret.toml",
            "/tile/link.toml",
            "/up/secret.toml",
            "/.hidden",
            "../secret.toml",
            "/tile/..%5c..%5csecret.toml",
        ] {
            assert_eq!(resolve(&root, bad), Err(Refusal::Forbidden), "{bad}");
        }
        assert_eq!(resolve(&root, "/nothing.png"), Err(Refusal::NotFound));
        assert_eq!(resolve(&root, "/tile/"), Err(Refusal::NotFound));
    }

    #[test]
    fn the_panel_carries_the_build_id_and_an_escaped_diagnostic() {
        let live = Live::new();
        live.diagnostic("p.toml:3:9: `feed` <must> be > 0".into());
        let s = live.status();
        let page = with_panel("<html><body><p>x</p></body></html>", &s);
        assert!(page.contains(&format!("data-build=\"{}\"", s.build)));
        assert!(page.contains("`feed` &lt;must&gt; be &gt; 0"));
        assert!(page.find("glint-live").unwrap() < page.find("</body>").unwrap());
    }
}
