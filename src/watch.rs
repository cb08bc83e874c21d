//! `glint watch`: rebuild on every save (DESIGN.md §3 "watch").
//!
//! - Watches the *folders* of the project file and of every file it references (editors
//!   save by writing a new file and renaming it over the old one), and re-resolves that set
//!   after each load, so a newly referenced image is watched from then on.
//! - Events under the output or cache folders are ignored, whatever `.gitignore` says;
//!   so is every file the project does not read.
//! - Bursts are debounced (notify-debouncer-full). One build at a time: an edit during a
//!   build cancels it (long stages poll the flag) and a new build starts from the latest
//!   state once the old one has stopped.
//! - A bad edit prints its diagnostics and keeps the last good outputs; Ctrl-C cancels the
//!   running build and exits; outputs are only ever replaced atomically.
//! - In a terminal, long stages show the same progress bars as `build` ([`HumanSink`]).
//! - `--serve` serves the output folder with a page that follows the builds
//!   ([`crate::serve`]): the loop tells its [`Live`] state what runs and what failed.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use notify::RecursiveMode;
use notify_debouncer_full::new_debouncer;

use crate::build::{self, BuildOptions, BuildSummary};
use crate::engine::{Event, Sink, Status};
use crate::progress::HumanSink;
use crate::project;
use crate::serve::{Live, Server};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

fn install_sigint() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_sigint as *const () as libc::sighandler_t);
    }
}

/// Prints stage events as JSON lines or progress bars, collects the names of rebuilt
/// stages, and tells the served page which stage runs.
struct WatchSink {
    json: bool,
    explain: bool,
    built: std::sync::Mutex<Vec<String>>,
    bars: Option<HumanSink>,
    live: Option<Arc<Live>>,
}

impl Sink for WatchSink {
    fn progress(&self, tile: &str, stage: &str, fraction: f64) {
        if let Some(b) = &self.bars {
            b.progress(tile, stage, fraction);
        }
        if let Some(l) = &self.live {
            l.stage_progress(tile, stage, fraction);
        }
    }

    fn event(&self, e: &Event) {
        if let Some(b) = &self.bars {
            b.event(e);
        }
        if let Some(l) = &self.live {
            match e {
                Event::StageStarted { tile, stage } => l.stage_started(tile, stage),
                Event::Stage { tile, stage, .. } | Event::StageFailed { tile, stage, .. } => {
                    l.stage_done(tile, stage)
                }
                Event::CacheCorrupt { .. }
                | Event::RemoteCorrupt { .. }
                | Event::RemoteUnavailable { .. } => {}
            }
        }
        if let Event::Stage {
            tile,
            stage,
            status: Status::Built,
            explain,
            ..
        } = e
        {
            self.built
                .lock()
                .expect("built")
                .push(format!("{tile}/{stage}"));
            if self.explain && !self.json {
                for why in explain {
                    eprintln!("    {tile}/{stage}: {why}");
                }
            }
        }
        if self.json && !matches!(e, Event::StageStarted { .. }) {
            println_flush(&serde_json::to_string(e).unwrap_or_default());
        }
    }
}

fn println_flush(s: &str) {
    let mut o = std::io::stdout().lock();
    let _ = writeln!(o, "{s}");
    let _ = o.flush();
}

/// The build in progress: its thread (returning the summary and the rebuilt stages), its
/// cancellation flag and when it started.
struct Running {
    handle: std::thread::JoinHandle<Result<(BuildSummary, Vec<String>), String>>,
    cancel: Arc<AtomicBool>,
    started: Instant,
}

/// `--serve`: where to listen (checked by [`crate::serve::parse_addr`]) and whether to
/// open a browser on the page.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    pub addr: std::net::SocketAddr,
    pub open: bool,
}

/// Run the watch loop until Ctrl-C. Exit code 0 on a clean stop, 2 when the project file
/// cannot be watched at all or the server cannot listen.
pub fn watch(
    project_path: &Path,
    opts: &BuildOptions,
    json: bool,
    explain: bool,
    serve: Option<ServeOptions>,
) -> ExitCode {
    install_sigint();
    let project_path =
        std::path::absolute(project_path).unwrap_or_else(|_| project_path.to_path_buf());
    let (tx, rx) = mpsc::channel();
    let mut debouncer = match new_debouncer(Duration::from_millis(150), None, tx) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("error: cannot start the file watcher: {e}");
            return ExitCode::from(2);
        }
    };
    let mut watched_dirs: BTreeSet<PathBuf> = BTreeSet::new();
    let mut relevant: BTreeSet<PathBuf> = BTreeSet::new();
    let mut ignored: Vec<PathBuf> = Vec::new();
    let mut last_figures: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    let mut pending = true; // build once at start
    let mut running: Option<Running> = None;

    let status = |msg: &str| {
        if json {
            println_flush(
                &serde_json::json!({"reason": "watch-status", "message": msg}).to_string(),
            );
        } else {
            eprintln!("{msg}");
        }
    };
    status(&format!(
        "watching {} (Ctrl-C to stop)",
        project_path.display()
    ));
    let live = serve.as_ref().map(|_| Arc::new(Live::new()));
    // Kept alive for the whole loop; dropping it stops the server.
    let _server = match (&serve, &live) {
        (Some(s), Some(live)) => match Server::start(s.addr, live.clone()) {
            Ok(server) => {
                let url = format!("http://{}/", server.addr);
                if !server.addr.ip().is_loopback() {
                    status(&format!(
                        "warning: serving on {} is reachable from the network",
                        server.addr
                    ));
                }
                status(&format!("serving {url}"));
                if s.open {
                    open_browser(&url, &status);
                }
                Some(server)
            }
            Err(e) => {
                status(&format!("error: {e}"));
                return ExitCode::from(2);
            }
        },
        _ => None,
    };

    loop {
        if INTERRUPTED.load(Ordering::SeqCst) {
            if let Some(Running { handle, cancel, .. }) = running.take() {
                cancel.store(true, Ordering::SeqCst);
                let _ = handle.join();
            }
            status("stopped");
            return ExitCode::SUCCESS;
        }
        // Finish a build that ended.
        if running.as_ref().is_some_and(|r| r.handle.is_finished()) {
            let Running {
                handle, started, ..
            } = running.take().expect("running");
            match handle.join() {
                Ok(Ok((summary, built))) => {
                    if let Some(l) = &live {
                        l.finished(&summary);
                    }
                    report(&summary, &built, started, json, &mut last_figures);
                }
                Ok(Err(e)) => {
                    if let Some(l) = &live {
                        l.build_error(e);
                    }
                }
                Err(_) => {}
            }
        }
        // Start the next build when nothing runs.
        if pending && running.is_none() {
            pending = false;
            match project::load(&project_path) {
                Ok(p) => {
                    // (Re-)resolve what to watch from the project as it is now.
                    let (out, cache) = build::default_dirs(&p);
                    ignored = vec![
                        opts.out.clone().unwrap_or(out),
                        opts.cache.clone().unwrap_or(cache),
                    ];
                    ignored = ignored
                        .into_iter()
                        .map(|d| std::path::absolute(&d).unwrap_or(d))
                        .collect();
                    relevant = std::iter::once(project_path.clone())
                        .chain(
                            p.referenced_files()
                                .into_iter()
                                .map(|f| std::path::absolute(&f).unwrap_or(f)),
                        )
                        .collect();
                    for f in &relevant {
                        if let Some(dir) = f.parent() {
                            if watched_dirs.insert(dir.to_path_buf()) {
                                if let Err(e) = debouncer.watch(dir, RecursiveMode::NonRecursive) {
                                    status(&format!(
                                        "warning: cannot watch {}: {e}",
                                        dir.display()
                                    ));
                                }
                            }
                        }
                    }
                    if let Some(l) = &live {
                        l.building(&ignored[0]);
                    }
                    let cancel = Arc::new(AtomicBool::new(false));
                    let opts = opts.clone();
                    let c2 = cancel.clone();
                    let live = live.clone();
                    let handle = std::thread::spawn(move || {
                        let sink = WatchSink {
                            json,
                            explain,
                            built: std::sync::Mutex::new(Vec::new()),
                            bars: (!json).then(|| HumanSink::new(false, false)),
                            live,
                        };
                        match build::build(&p, &opts, &sink, c2) {
                            Ok(s) => Ok((s, sink.built.into_inner().unwrap_or_default())),
                            Err(e) => {
                                eprintln!("error: {e}");
                                Err(e.to_string())
                            }
                        }
                    });
                    running = Some(Running {
                        handle,
                        cancel,
                        started: Instant::now(),
                    });
                }
                Err(e) => {
                    if let Some(l) = &live {
                        l.diagnostic(e.to_string());
                    }
                    if json {
                        for d in &e.0 {
                            println_flush(&d.to_json().to_string());
                        }
                    } else {
                        eprint!("{e}");
                    }
                    status("keeping the last good outputs; waiting for the next save");
                    if watched_dirs.is_empty() {
                        if let Some(dir) = project_path.parent() {
                            watched_dirs.insert(dir.to_path_buf());
                            let _ = debouncer.watch(dir, RecursiveMode::NonRecursive);
                        }
                        relevant.insert(project_path.clone());
                    }
                }
            }
        }
        // Wait for file events.
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Ok(events)) => {
                // Reading a file (as every build does) raises access events: only changes count.
                let touched = events
                    .iter()
                    .filter(|e| !matches!(e.kind, notify::EventKind::Access(_)))
                    .flat_map(|e| e.paths.iter())
                    .any(|p| {
                        let p = std::path::absolute(p).unwrap_or_else(|_| p.clone());
                        !ignored.iter().any(|d| p.starts_with(d)) && relevant.contains(&p)
                    });
                if touched {
                    pending = true;
                    if let Some(Running { cancel, .. }) = &running {
                        cancel.store(true, Ordering::SeqCst);
                    }
                }
            }
            Ok(Err(errors)) => {
                for e in errors {
                    status(&format!("warning: watcher: {e}"));
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                status("error: the file watcher stopped");
                return ExitCode::from(1);
            }
        }
    }
}

/// Open `url` in the desktop's browser; a failure is a warning, the server keeps running.
fn open_browser(url: &str, status: &dyn Fn(&str)) {
    let opener = if cfg!(target_os = "macos") {
        "open"
    } else if cfg!(windows) {
        "explorer"
    } else {
        "xdg-open"
    };
    let spawned = std::process::Command::new(opener)
        .arg(url)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn();
    if let Err(e) = spawned {
        status(&format!("warning: cannot open a browser ({opener}): {e}"));
    }
}

/// One status line per build: what rebuilt, how long, which key figures changed.
fn report(
    summary: &BuildSummary,
    built: &[String],
    started: Instant,
    json: bool,
    last: &mut BTreeMap<String, BTreeMap<String, f64>>,
) {
    if json {
        println_flush(&summary.finished_event().to_string());
        return;
    }
    if summary.cancelled {
        eprintln!("[watch] build cancelled by a newer edit");
        return;
    }
    for t in &summary.tiles {
        if !t.ok {
            eprintln!(
                "[watch] {}: FAILED: {}",
                t.tile,
                t.error.as_deref().unwrap_or("")
            );
            continue;
        }
        let prev = last.get(&t.tile);
        let figs: Vec<String> = t
            .figures
            .iter()
            .map(|(k, v)| match prev.and_then(|p| p.get(k)) {
                Some(old) if (old - v).abs() > 1e-12 => format!("{k} {old:.4} → {v:.4}"),
                _ => format!("{k} {v:.4}"),
            })
            .collect();
        let prefix = format!("{}/", t.tile);
        let stages: Vec<&str> = built
            .iter()
            .filter_map(|b| b.strip_prefix(&prefix))
            .collect();
        let stages = if stages.is_empty() {
            "nothing".to_string()
        } else {
            stages.join(", ")
        };
        eprintln!(
            "[watch] {}: rebuilt {stages} in {:.2} s — {}",
            t.tile,
            started.elapsed().as_secs_f64(),
            figs.join(", ")
        );
        last.insert(t.tile.clone(), t.figures.clone());
    }
}
