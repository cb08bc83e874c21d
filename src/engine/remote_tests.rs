//! The remote client against a tiny in-process HTTP server that misbehaves on purpose:
//! errors, short and wrong bodies, silence. (The real server, nginx, is in
//! `tests/remote.rs`.)

use super::*;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// One request as the server saw it.
#[derive(Debug, Clone)]
struct Seen {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
}

/// What the server does with a request: the raw response bytes, or `None` to stay silent
/// until the client gives up.
type Answer = dyn Fn(&Seen) -> Option<Vec<u8>> + Send + Sync;

/// Serve `answer` on a free loopback port; returns the base URL and the request log.
fn serve(answer: Arc<Answer>) -> (String, Arc<Mutex<Vec<Seen>>>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let log = Arc::new(Mutex::new(Vec::new()));
    let seen = log.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming().take(64) {
            let Ok(mut stream) = stream else { continue };
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut line = String::new();
            if reader.read_line(&mut line).is_err() {
                continue;
            }
            let mut parts = line.split_whitespace();
            let (method, path) = (
                parts.next().unwrap_or("").to_string(),
                parts.next().unwrap_or("").to_string(),
            );
            let mut headers = Vec::new();
            loop {
                let mut h = String::new();
                if reader.read_line(&mut h).unwrap_or(0) == 0 || h.trim().is_empty() {
                    break;
                }
                if let Some((n, v)) = h.split_once(':') {
                    headers.push((n.trim().to_ascii_lowercase(), v.trim().to_string()));
                }
            }
            let len: usize = headers
                .iter()
                .find(|(n, _)| n == "content-length")
                .and_then(|(_, v)| v.parse().ok())
                .unwrap_or(0);
            let mut body = vec![0u8; len];
            let complete = reader.read_exact(&mut body).is_ok();
            let req = Seen {
                method,
                path,
                headers,
                body,
            };
            if complete {
                seen.lock().unwrap().push(req.clone());
            }
            match answer(&req) {
                Some(bytes) => {
                    let _ = stream.write_all(&bytes);
                }
                None => std::thread::sleep(Duration::from_secs(3)),
            }
        }
    });
    (url, log)
}

fn response(status: &str, body: &[u8]) -> Vec<u8> {
    let mut r = format!(
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    r.extend_from_slice(body);
    r
}

fn client(url: &str, read_only: bool, header: Option<&str>) -> Remote {
    Remote::new(RemoteConfig::new(url, read_only, header, Duration::from_millis(800)).unwrap())
}

fn store() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path()).unwrap();
    (dir, store)
}

#[test]
fn a_404_is_a_miss_and_a_500_is_a_fault() {
    let (url, _) = serve(Arc::new(|r: &Seen| {
        Some(if r.path.starts_with("/ac/") {
            response("404 Not Found", b"")
        } else {
            response("500 Internal Server Error", b"oops")
        })
    }));
    let remote = client(&url, false, None);
    let key = blake3::hash(b"key");
    assert!(matches!(remote.action(&key), Ok(None)));
    let (_d, store) = store();
    assert!(matches!(
        remote.fetch(&store, &key),
        Err(Fault::Status(500))
    ));
}

#[test]
fn a_wrong_body_is_corrupt_and_a_short_one_broken_and_neither_is_stored() {
    let good = b"the facets of the spiral".to_vec();
    let digest = blake3::hash(&good);
    let wrong = format!("/cas/{}", blake3::hash(b"wrong").to_hex());
    let answer_good = good.clone();
    let (url, _) = serve(Arc::new(move |r: &Seen| {
        Some(if r.path == wrong {
            // Claims 100 bytes, sends a few and hangs up.
            b"HTTP/1.1 200 OK\r\nContent-Length: 100\r\nConnection: close\r\n\r\nshort".to_vec()
        } else {
            let mut bad = answer_good.clone();
            bad[3] ^= 0x20;
            response("200 OK", &bad)
        })
    }));
    let remote = client(&url, false, None);
    let (dir, store) = store();
    assert_eq!(remote.fetch(&store, &digest).unwrap(), Fetched::Corrupt);
    assert!(matches!(
        remote.fetch(&store, &blake3::hash(b"wrong")),
        Err(Fault::Broken(..))
    ));
    assert_eq!(
        store.check(&digest).unwrap(),
        crate::engine::store::Check::Missing
    );
    let stats = store.stats();
    assert_eq!(stats.cas_objects, 0, "nothing stored");
    // No temporary file left beside the objects either.
    let leftovers = std::fs::read_dir(dir.path().join("cas")).unwrap().count();
    assert_eq!(leftovers, 0);
}

#[test]
fn a_silent_server_is_given_up_on_within_the_timeout() {
    let (url, _) = serve(Arc::new(|_: &Seen| None));
    let remote = client(&url, false, None);
    let t0 = Instant::now();
    assert!(remote.action(&blake3::hash(b"k")).is_err());
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
}

#[test]
fn upload_sends_the_blobs_and_object_then_the_action_entry_with_the_header() {
    let (url, log) = serve(Arc::new(|_: &Seen| Some(response("201 Created", b""))));
    let remote = client(
        &format!("{url}/team/"),
        false,
        Some("Authorization: Bearer s3cret"),
    );
    let (_d, store) = store();
    let blob = store.put(b"a long program").unwrap();
    let out = store.put(b"an output naming the program").unwrap();
    let key = blake3::hash(b"a key");
    let entry = ActionEntry::new(out, vec![blob]);
    remote.upload(&store, &key, &entry).unwrap();
    let seen = log.lock().unwrap().clone();
    let paths: Vec<_> = seen
        .iter()
        .map(|s| format!("{} {}", s.method, s.path))
        .collect();
    assert_eq!(
        paths,
        [
            format!("PUT /team/cas/{}", blob.to_hex()),
            format!("PUT /team/cas/{}", out.to_hex()),
            format!("PUT /team/ac/{}", key.to_hex())
        ]
    );
    assert_eq!(seen[0].body, b"a long program");
    assert_eq!(seen[1].body, b"an output naming the program");
    assert_eq!(
        seen[2].body,
        format!("{}\n{}\n", out.to_hex(), blob.to_hex()).as_bytes()
    );
    assert_eq!(
        ActionEntry::parse(&String::from_utf8_lossy(&seen[2].body)),
        Some(entry)
    );
    for s in &seen {
        assert!(s
            .headers
            .contains(&("authorization".into(), "Bearer s3cret".into())));
    }
}

#[test]
fn a_damaged_local_object_is_never_sent_whole_and_its_entry_never_sent() {
    let (url, log) = serve(Arc::new(|_: &Seen| Some(response("201 Created", b""))));
    let remote = client(&url, false, None);
    let (dir, store) = store();
    let out = store.put(b"an output that will rot").unwrap();
    let hex = out.to_hex();
    let path = dir.path().join("cas").join(&hex[..2]).join(hex.as_str());
    std::fs::write(&path, b"an output that will roT").unwrap();
    assert!(remote
        .upload(
            &store,
            &blake3::hash(b"k"),
            &ActionEntry::new(out, Vec::new())
        )
        .is_err());
    assert!(
        log.lock().unwrap().is_empty(),
        "no complete request arrived"
    );
}

#[test]
fn a_refused_put_is_a_fault() {
    let (url, log) = serve(Arc::new(|_: &Seen| Some(response("403 Forbidden", b""))));
    let remote = client(&url, false, None);
    let (_d, store) = store();
    let out = store.put(b"x").unwrap();
    assert!(matches!(
        remote.upload(
            &store,
            &blake3::hash(b"k"),
            &ActionEntry::new(out, Vec::new())
        ),
        Err(Fault::Status(403))
    ));
    let seen = log.lock().unwrap();
    assert_eq!(
        seen.len(),
        1,
        "the action entry is not sent after a refused object"
    );
}

#[test]
fn settings_are_checked_and_the_header_value_never_shown() {
    assert!(RemoteConfig::new("https://cache", false, None, DEFAULT_TIMEOUT).is_err());
    assert!(RemoteConfig::new("cache:8080", false, None, DEFAULT_TIMEOUT).is_err());
    for bad in ["hush no colon", ": hush", "Bad Name: hush", "X: hush\nhush"] {
        let e = RemoteConfig::new("http://h", false, Some(bad), DEFAULT_TIMEOUT).unwrap_err();
        assert!(!e.to_string().contains("hush"), "{e}");
    }
    let c = RemoteConfig::new(
        "http://u:pw@h:1/x/",
        true,
        Some("X-Token: topsecret"),
        DEFAULT_TIMEOUT,
    )
    .unwrap();
    assert_eq!(c.url, "http://u:pw@h:1/x");
    let shown = format!("{c:?}");
    assert!(
        !shown.contains("topsecret") && !shown.contains("pw"),
        "{shown}"
    );
    assert_eq!(display_url(&c.url), "http://h:1/x");
}
