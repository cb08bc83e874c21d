//! `glint watch` (issue 7): the edit loop, driven by a script of real file edits.

mod common;

use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use common::*;
use serde_json::Value;

struct Watcher {
    child: Child,
    rx: Receiver<Value>,
}

impl Watcher {
    fn start(project: &Path) -> Watcher {
        let mut child = glint()
            .arg("watch")
            .arg(project)
            .args(["--message-format", "json"])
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
        Watcher { child, rx }
    }

    /// Events up to and including the next `build-finished` (or a diagnostic, when
    /// `until_diagnostic`).
    fn next_build(&self, until_diagnostic: bool) -> Vec<Value> {
        let end = Instant::now() + Duration::from_secs(180);
        let mut events = Vec::new();
        while Instant::now() < end {
            if let Ok(v) = self.rx.recv_timeout(Duration::from_millis(50)) {
                let done = v["reason"] == "build-finished"
                    || (until_diagnostic && v["reason"] == "diagnostic");
                events.push(v);
                if done {
                    return events;
                }
            }
        }
        panic!("watch produced no build in time; got {events:?}");
    }

    /// Drain events until the watcher has been quiet for `quiet`; returns them.
    fn settle(&self, quiet: Duration) -> Vec<Value> {
        let mut events = Vec::new();
        let mut last = Instant::now();
        while last.elapsed() < quiet {
            if let Ok(v) = self.rx.recv_timeout(Duration::from_millis(50)) {
                events.push(v);
                last = Instant::now();
            }
        }
        events
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

impl Drop for Watcher {
    fn drop(&mut self) {
        // SIGINT, as Ctrl-C would: the watcher stops cleanly.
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

/// Save like an editor: write a new file beside it and rename it over the old one.
fn save_by_rename(path: &Path, text: &str) {
    let tmp = path.with_extension("swp~");
    std::fs::write(&tmp, text).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

fn built_stages(events: &[Value]) -> Vec<String> {
    let mut v: Vec<String> = events
        .iter()
        .filter(|e| e["reason"] == "stage" && e["status"] == "built")
        .map(|e| e["stage"].as_str().unwrap().to_string())
        .collect();
    v.sort();
    v.dedup();
    v
}

fn image_project(ws: &Workspace) -> std::path::PathBuf {
    std::fs::create_dir_all(ws.path().join("projects/targets")).unwrap();
    std::fs::copy(
        repo().join("projects/targets/bat.png"),
        ws.path().join("projects/targets/t.png"),
    )
    .unwrap();
    let text = small_project("w").replace(
        "[targets.spiral]\nkind = \"spiral\"",
        "[targets.spiral]\nkind = \"image\"\npath = \"targets/t.png\"\nextent_deg = 40.0\n[targets.unused]\nkind = \"spiral\"",
    );
    ws.write("projects/w.toml", &text)
}

fn clean_build_equals(final_text: &str, ws: &Workspace) {
    let fresh = Workspace::new();
    std::fs::create_dir_all(fresh.path().join("projects/targets")).unwrap();
    std::fs::copy(
        ws.path().join("projects/targets/t.png"),
        fresh.path().join("projects/targets/t.png"),
    )
    .unwrap();
    let p = fresh.write("projects/w.toml", final_text);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(
        tree(&ws.out("w")),
        tree(&fresh.out("w")),
        "watch outputs must equal a clean build of the final state"
    );
}

#[test]
fn watch_follows_edits_survives_bad_ones_and_ends_equal_to_a_clean_build() {
    let ws = Workspace::new();
    let p = image_project(&ws);
    let mut w = Watcher::start(&p);
    let first = w.next_build(false);
    assert_eq!(first.last().unwrap()["success"], true, "{first:?}");

    // 1. The feed: only the G-code writer (and the report that quotes it, and the
    // tool-blind comparison that quotes its minutes; issue 12).
    let text = std::fs::read_to_string(&p)
        .unwrap()
        .replace("feed = 228.6", "feed = 250.0");
    save_by_rename(&p, &text);
    let ev = w.next_build(false);
    assert_eq!(
        built_stages(&ev),
        vec!["report", "tool-blind", "toolpath"],
        "{ev:?}"
    );

    // 2. An invalid save: a diagnostic, outputs untouched, watcher alive.
    let before = tree(&ws.out("w"));
    save_by_rename(&p, &text.replace("feed = 250.0", "feed = = 250.0"));
    let ev = w.next_build(true);
    let d = ev.last().unwrap();
    assert_eq!(d["reason"], "diagnostic");
    assert!(d["file"].as_str().unwrap().ends_with("w.toml"));
    std::thread::sleep(Duration::from_millis(500));
    assert!(w.alive());
    assert_eq!(tree(&ws.out("w")), before);

    // 3. Fixed again: builds (nothing but what differs from the last good state).
    save_by_rename(&p, &text.replace("feed = 250.0", "feed = 260.0"));
    let ev = w.next_build(false);
    assert_eq!(ev.last().unwrap()["success"], true);

    // 4. Replace the target image by rename: the target reruns.
    let img = ws.path().join("projects/targets/t.png");
    let tmp = ws.path().join("projects/targets/.t.png.new");
    std::fs::copy(repo().join("projects/targets/teapot.png"), &tmp).unwrap();
    std::fs::rename(&tmp, &img).unwrap();
    let ev = w.next_build(false);
    assert!(
        built_stages(&ev).contains(&"target".to_string()),
        "{:?}",
        built_stages(&ev)
    );
    w.settle(Duration::from_millis(800));
    assert!(w.alive());

    let final_text = std::fs::read_to_string(&p).unwrap();
    drop(w);
    clean_build_equals(&final_text, &ws);
}

#[test]
fn two_hundred_scripted_edits_in_bursts_leave_the_watcher_running_and_outputs_right() {
    let ws = Workspace::new();
    let p = image_project(&ws);
    let base = std::fs::read_to_string(&p).unwrap();
    let mut w = Watcher::start(&p);
    w.next_build(false);
    for burst in 0..20 {
        for k in 0..10 {
            let i = burst * 10 + k;
            let text = match i % 5 {
                0 => base.replace("feed = 228.6", &format!("feed = {}.0", 200 + i)),
                1 => base.replace("feed = 228.6", "feed = = oops"),
                2 => base.replace("seed = 2009", &format!("seed = {}", 2000 + i % 3)),
                3 => base.replace("facets = [12, 12]", "facets = [12, 0]"),
                _ => base.replace(
                    "dialect = \"mach3\"",
                    if i % 2 == 0 {
                        "dialect = \"grbl\""
                    } else {
                        "dialect = \"linuxcnc\""
                    },
                ),
            };
            if i % 2 == 0 {
                save_by_rename(&p, &text);
            } else {
                std::fs::write(&p, &text).unwrap();
            }
            std::thread::sleep(Duration::from_millis(if k == 9 { 400 } else { 15 }));
        }
        assert!(w.alive(), "watcher died in burst {burst}");
    }
    // End on a known good state and let the watcher finish.
    let final_text = base.replace("feed = 228.6", "feed = 231.0");
    save_by_rename(&p, &final_text);
    // Drain until the watcher has been quiet for 3 s; the last build must be the final
    // state's, successful and not cancelled.
    let end = Instant::now() + Duration::from_secs(300);
    let mut last = None;
    loop {
        let events = w.settle(Duration::from_secs(3));
        if let Some(f) = events
            .iter()
            .rev()
            .find(|e| e["reason"] == "build-finished")
        {
            last = Some(f.clone());
        }
        if events.is_empty() && last.is_some() {
            break;
        }
        assert!(Instant::now() < end, "the watcher never settled");
    }
    let last = last.unwrap();
    assert_eq!(last["success"], true, "{last}");
    assert_ne!(last["cancelled"], true, "{last}");
    assert!(w.alive());
    drop(w);
    clean_build_equals(&final_text, &ws);
}
