//! `glint watch --serve` (issue 17): the page follows the builds, shows a failed build's
//! diagnostic over the last good outputs, and serves nothing outside the output folder.

mod common;

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

struct Served {
    child: Child,
    /// Kept so the reader thread keeps draining glint's stdout.
    _rx: Receiver<Value>,
    addr: String,
}

impl Served {
    /// Start `glint watch --serve 127.0.0.1:0` (the system picks a free port; glint says
    /// which) and wait for its first build.
    fn start(project: &Path) -> Served {
        let mut child = glint()
            .arg("watch")
            .arg(project)
            .args(["--message-format", "json", "--serve", "127.0.0.1:0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let out = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    if tx.send(v).is_err() {
                        break;
                    }
                }
            }
        });
        let mut addr = None;
        let end = Instant::now() + Duration::from_secs(180);
        while Instant::now() < end {
            let Ok(v) = rx.recv_timeout(Duration::from_millis(50)) else {
                continue;
            };
            if let Some(url) = v["message"]
                .as_str()
                .and_then(|m| m.strip_prefix("serving http://"))
            {
                addr = Some(url.trim_end_matches('/').to_string());
            }
            if v["reason"] == "build-finished" {
                assert_eq!(v["success"], true, "{v}");
                break;
            }
        }
        let addr = addr.expect("watch --serve says where it listens");
        Served {
            child,
            _rx: rx,
            addr,
        }
    }

    fn get(&self, target: &str) -> (u16, String) {
        http_get(&self.addr, target)
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        unsafe {
            libc_kill(self.child.id() as i32, 2);
        }
        let end = Instant::now() + Duration::from_secs(20);
        while Instant::now() < end {
            if self.child.try_wait().unwrap().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
    }
}

extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

fn save_by_rename(path: &Path, text: &str) {
    let tmp = path.with_extension("swp~");
    std::fs::write(&tmp, text).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

/// The build id the served page carries.
fn build_id(page: &str) -> String {
    let at = page
        .find("data-build=\"")
        .expect("the page carries a build id")
        + 12;
    page[at..].split('"').next().unwrap().to_string()
}

/// The page's "estimated time" row: what the feed rate changes.
fn estimated_time(page: &str) -> String {
    let at = page.find("estimated time").expect("machining table");
    page[at..].split("</tr>").next().unwrap().to_string()
}

#[test]
fn the_served_page_follows_edits_shows_diagnostics_and_stays_in_its_folder() {
    let ws = Workspace::new();
    let text = small_project("w");
    let p = ws.write("projects/w.toml", &text);
    let s = Served::start(&p);
    let page = "/spiral/report.html";

    let (code, index) = s.get("/");
    assert_eq!(code, 200);
    assert!(
        index.contains("spiral/report.html"),
        "the index links the tile"
    );
    let (code, before) = s.get(page);
    assert_eq!(code, 200);
    let first = build_id(&before);
    let (code, png) = s.get("/spiral/mfd.png");
    assert_eq!(code, 200);
    assert!(png.starts_with("\u{FFFD}PNG"), "a figure is served as is");

    // 1. A feed edit: the page's build id changes and the new outputs are served.
    save_by_rename(&p, &text.replace("feed = 228.6", "feed = 114.3"));
    let saved = Instant::now();
    let mut after;
    loop {
        after = s.get(page).1;
        if build_id(&after) != first {
            break;
        }
        assert!(saved.elapsed() < Duration::from_secs(60), "no rebuild seen");
        std::thread::sleep(Duration::from_millis(50));
    }
    // The latency the issue asks to stay under 2 s; printed, not asserted (speed goals are
    // glint bench's).
    eprintln!("build id changed {:?} after the save", saved.elapsed());
    assert_ne!(
        estimated_time(&after),
        estimated_time(&before),
        "half the feed must show a new time estimate"
    );
    let good = build_id(&after);

    // 2. An invalid save: the diagnostic is served, over the last good outputs.
    save_by_rename(&p, &text.replace("feed = 228.6", "feed = -5.0"));
    let end = Instant::now() + Duration::from_secs(60);
    let status = loop {
        let (code, body) = s.get("/_glint/status");
        assert_eq!(code, 200);
        let v: Value = serde_json::from_str(&body).unwrap();
        if v["diagnostic"].is_string() {
            break v;
        }
        assert!(Instant::now() < end, "no diagnostic served: {v}");
        std::thread::sleep(Duration::from_millis(50));
    };
    let diag = status["diagnostic"].as_str().unwrap();
    assert!(
        diag.contains("w.toml:") && diag.contains("machine.feed"),
        "{diag}"
    );
    assert_eq!(status["state"], "failed");
    let (_, failed) = s.get(page);
    assert_eq!(
        build_id(&failed),
        good,
        "a failed build replaces no outputs"
    );
    assert_eq!(estimated_time(&failed), estimated_time(&after));
    let shown = failed
        .split("id=\"glint-diagnostic\"")
        .nth(1)
        .expect("the page has a diagnostic panel");
    assert!(
        shown.contains("machine.feed"),
        "the page shows the diagnostic"
    );

    // 3. Nothing outside the output folder; unknown paths are 404.
    let secret = std::fs::read_to_string(&p).unwrap();
    std::os::unix::fs::symlink(&p, ws.out("w").join("spiral/link.toml")).unwrap();
    for target in [
        "/../Cargo.toml",
        "/../../projects/w.toml",
        "/spiral/../../../projects/w.toml",
        "/%2e%2e/%2e%2e/projects/w.toml",
        "/spiral/link.toml",
    ] {
        let (code, body) = s.get(target);
        assert!(code == 403 || code == 404, "{target}: {code}");
        assert!(
            !body.contains("[package]") && !body.contains(&secret[..40]),
            "{target} served a file outside the output folder"
        );
    }
    assert_eq!(s.get("/spiral/nothing.png").0, 404);
}
