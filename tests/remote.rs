//! The remote cache against a real server: nginx with WebDAV `PUT`, started by each test on
//! a temporary root (skipped, saying so, where nginx is not installed; `.ci/run` installs
//! it). Two separate local caches share the spiral; a server killed mid-build, a corrupted
//! object on the server and a read-only client never give a wrong build.

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};

/// `remote-unavailable` and `remote-corrupt` events of a run.
fn remote_warnings(run: &Run) -> Vec<&Value> {
    run.events
        .iter()
        .filter(|e| e["reason"] == "remote-unavailable" || e["reason"] == "remote-corrupt")
        .collect()
}

fn stage_events(run: &Run) -> Vec<&Value> {
    run.events
        .iter()
        .filter(|e| e["reason"] == "stage")
        .collect()
}

fn build_with(project: &Path, server: &str, extra: &[&str]) -> Run {
    let mut args = vec!["--remote-cache", server];
    args.extend_from_slice(extra);
    build_json(project, &args, &[])
}

#[test]
fn a_second_local_cache_downloads_every_stage_of_the_spiral_and_builds_none() {
    let Some(server) = Nginx::start("spiral over nginx") else {
        return;
    };
    let (a, b) = (Workspace::new(), Workspace::new());
    let pa = a.copy_example("spiral");
    let first = build_with(&pa, &server.url, &[]);
    assert_eq!(first.code, 0, "{}", first.stderr);
    assert!(remote_warnings(&first).is_empty(), "{}", first.stdout);
    let stages = stage_events(&first).len();
    assert!(stages >= 15, "every stage of the spiral: {stages}");
    assert_eq!(first.finished()["built"], stages);
    // Each built stage uploaded its object, the blobs it names and its action entry.
    assert_eq!(server.objects("ac").len(), stages);
    let blobs: usize = server
        .objects("ac")
        .values()
        .map(|entry| String::from_utf8_lossy(entry).lines().count() - 1)
        .sum();
    assert!(
        blobs >= 4,
        "G-code, STL, height PNG and .glb at least: {blobs}"
    );
    assert_eq!(server.requests("PUT"), 2 * stages + blobs);

    let pb = b.copy_example("spiral");
    let second = build_with(&pb, &server.url, &[]);
    assert_eq!(second.code, 0, "{}", second.stderr);
    assert!(remote_warnings(&second).is_empty(), "{}", second.stdout);
    let events = stage_events(&second);
    assert_eq!(events.len(), stages);
    for e in &events {
        assert_eq!(
            (e["status"].as_str(), e["source"].as_str()),
            (Some("fresh"), Some("remote")),
            "{e}"
        );
    }
    let done = second.finished();
    assert_eq!(
        (done["built"].as_u64(), done["remote"].as_u64()),
        (Some(0), Some(stages as u64))
    );
    assert_eq!(
        server.requests("PUT"),
        2 * stages + blobs,
        "a hit uploads nothing"
    );
    let (ta, tb) = (tree(&a.out("spiral")), tree(&b.out("spiral")));
    assert!(ta.len() > 5);
    assert!(
        ta == tb,
        "the downloaded build's outputs are byte-identical"
    );
    // The downloads were re-hashed into the second local cache, which is intact.
    let verify = glint()
        .args(["cache", "verify", "--cache"])
        .arg(b.path().join("cache"))
        .output()
        .unwrap();
    assert_eq!(verify.status.code(), Some(0));
}

#[test]
fn a_server_killed_mid_build_or_down_degrades_to_a_correct_local_build() {
    let Some(mut server) = Nginx::start("nginx killed mid-build") else {
        return;
    };
    let text = small_project("small");
    let reference = Workspace::new();
    let p = reference.write("projects/small.toml", &text);
    let t0 = Instant::now();
    assert_eq!(build_json(&p, &[], &[]).code, 0);
    let cold = t0.elapsed();
    let want = tree(&reference.out("small"));

    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &text);
    let child = glint()
        .arg("build")
        .arg(&p)
        .args(["--message-format", "json", "--remote-cache", &server.url])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the build has talked to the server, then kill the server.
    let t0 = Instant::now();
    while server.requests("PUT") < 4 && t0.elapsed() < cold * 4 {
        std::thread::sleep(Duration::from_millis(5));
    }
    server.kill();
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(0), "{stdout}");
    let warnings = stdout.matches("\"remote-unavailable\"").count();
    assert!(warnings <= 1, "at most one warning: {stdout}");
    assert!(
        tree(&ws.out("small")) == want,
        "byte-identical to a local build"
    );

    // Down from the start (nothing listens): exactly one warning, a correct build.
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &text);
    let run = build_with(&p, &server.url, &["--remote-cache-timeout", "2"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let w = remote_warnings(&run);
    assert_eq!(w.len(), 1, "{}", run.stdout);
    assert!(w[0]["message"]
        .as_str()
        .unwrap()
        .contains("building locally"));
    assert!(tree(&ws.out("small")) == want);
}

#[test]
fn a_corrupt_object_on_the_server_is_detected_rebuilt_locally_and_not_reused() {
    let Some(server) = Nginx::start("corrupt object on nginx") else {
        return;
    };
    let text = small_project("small");
    let a = Workspace::new();
    let pa = a.write("projects/small.toml", &text);
    let first = build_with(&pa, &server.url, &[]);
    assert_eq!(first.code, 0, "{}", first.stderr);
    let stages = stage_events(&first).len();
    let integrate = stage_events(&first)
        .into_iter()
        .find(|e| e["stage"] == "integrate")
        .unwrap()["output"]
        .as_str()
        .unwrap()
        .to_string();
    let object = server.root.join("cas").join(&integrate);
    let mut bytes = std::fs::read(&object).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x01;
    std::fs::write(&object, &bytes).unwrap();

    let b = Workspace::new();
    let pb = b.write("projects/small.toml", &text);
    let second = build_with(&pb, &server.url, &[]);
    assert_eq!(second.code, 0, "{}", second.stderr);
    let w = remote_warnings(&second);
    assert_eq!(w.len(), 1, "{}", second.stdout);
    assert_eq!(
        (w[0]["reason"].as_str(), w[0]["stage"].as_str()),
        (Some("remote-corrupt"), Some("integrate"))
    );
    let built: Vec<_> = stage_events(&second)
        .into_iter()
        .filter(|e| e["status"] == "built")
        .map(|e| e["stage"].as_str().unwrap())
        .collect();
    assert_eq!(built, ["integrate"]);
    assert_eq!(second.finished()["remote"], stages - 1);
    assert!(tree(&b.out("small")) == tree(&a.out("small")));
    // The bad bytes were never stored locally …
    let verify = glint()
        .args(["cache", "verify", "--cache"])
        .arg(b.path().join("cache"))
        .output()
        .unwrap();
    assert_eq!(verify.status.code(), Some(0));
    // … and the good object went up over them: a third cache downloads everything.
    let fixed = std::fs::read(&object).unwrap();
    assert_eq!(blake3::hash(&fixed).to_hex().as_str(), integrate);
    let c = Workspace::new();
    let pc = c.write("projects/small.toml", &text);
    let third = build_with(&pc, &server.url, &[]);
    assert_eq!(third.code, 0);
    assert!(remote_warnings(&third).is_empty(), "{}", third.stdout);
    assert_eq!(third.finished()["built"], 0);
}

#[test]
fn read_only_downloads_but_never_puts_and_the_header_is_never_shown() {
    let Some(server) = Nginx::start("read-only against nginx") else {
        return;
    };
    let text = small_project("small");
    let secret = "Bearer do-not-print-me";
    let header = format!("Authorization: {secret}");
    // Read-only on an empty server: everything is built here, nothing is sent.
    let ws = Workspace::new();
    let p = ws.write("projects/small.toml", &text);
    let run = build_json(
        &p,
        &["--remote-cache-read-only"],
        &[
            ("GLINT_REMOTE_CACHE", &server.url),
            ("GLINT_REMOTE_CACHE_HEADER", &header),
        ],
    );
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(
        server.requests("GET") > 0,
        "the environment variable was used"
    );
    assert_eq!(server.requests("PUT"), 0, "{}", server.access_log());
    assert!(server.objects("cas").is_empty() && server.objects("ac").is_empty());

    // Fill the server from another machine, then read only (human output): all remote.
    let a = Workspace::new();
    let pa = a.write("projects/small.toml", &text);
    assert_eq!(build_with(&pa, &server.url, &[]).code, 0);
    let puts = server.requests("PUT");
    assert!(puts > 0);
    let c = Workspace::new();
    let pc = c.write("projects/small.toml", &text);
    let out = glint()
        .arg("build")
        .arg(&pc)
        .args(["--remote-cache", &server.url, "--remote-cache-read-only"])
        .env("GLINT_REMOTE_CACHE_HEADER", &header)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("fresh from the remote cache"), "{stderr}");
    assert!(stderr.contains("0 stages built"), "{stderr}");
    assert!(
        stderr.contains("downloaded from the remote cache"),
        "{stderr}"
    );
    assert_eq!(server.requests("PUT"), puts, "read-only sent no PUT");
    let stdout = String::from_utf8_lossy(&out.stdout);
    for text in [&*stderr, &*stdout, &run.stdout, &run.stderr] {
        assert!(!text.contains("do-not-print-me"));
    }
    let log = std::fs::read_to_string(c.path().join("cache/logs/small.json")).unwrap();
    assert!(!log.contains("do-not-print-me"));
    assert!(tree(&c.out("small")) == tree(&a.out("small")));
}

#[test]
fn a_project_file_cannot_choose_the_remote_cache() {
    let ws = Workspace::new();
    let text = small_project("small").replacen(
        "name = \"small\"",
        "name = \"small\"\nremote_cache = \"http://127.0.0.1:9\"",
        1,
    );
    assert!(text.contains("remote_cache"));
    let p = ws.write("projects/small.toml", &text);
    let run = build_json(&p, &[], &[]);
    assert_eq!(
        run.code, 2,
        "an unknown project key is refused: {}",
        run.stdout
    );
}
