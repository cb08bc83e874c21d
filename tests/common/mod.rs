//! The shared harness of glint's integration tests: run the real binary on projects copied
//! into temporary folders, read its JSON event stream, compare output trees.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

pub mod oracle;

/// The repository root (where `projects/` lives).
pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The glint binary under test.
pub fn glint() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_glint"));
    c.env_remove("RAYON_NUM_THREADS");
    c
}

/// A scratch workspace: a temp folder that is its own repository root (it has a `.git`
/// marker), so default `out/` and `cache/` land inside it.
pub struct Workspace {
    pub dir: tempfile::TempDir,
}

impl Workspace {
    pub fn new() -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir(dir.path().join(".git")).expect("marker");
        Workspace { dir }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Copy `projects/<name>.toml` (and the target images) into the workspace.
    pub fn copy_example(&self, name: &str) -> PathBuf {
        let src = repo().join("projects");
        let dst = self.path().join("projects");
        std::fs::create_dir_all(dst.join("targets")).unwrap();
        for e in std::fs::read_dir(src.join("targets")).unwrap().flatten() {
            std::fs::copy(e.path(), dst.join("targets").join(e.file_name())).unwrap();
        }
        let to = dst.join(format!("{name}.toml"));
        std::fs::copy(src.join(format!("{name}.toml")), &to).unwrap();
        to
    }

    /// Write a project file with the given text.
    pub fn write(&self, rel: &str, text: &str) -> PathBuf {
        let p = self.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    pub fn out(&self, project: &str) -> PathBuf {
        self.path().join("out").join(project)
    }
}

/// A fast variant of the spiral for tests: same method, fewer facets, coarser machining and
/// fewer rays, so a cold build takes about a second.
pub fn small_project(name: &str) -> String {
    let text = std::fs::read_to_string(repo().join("projects/spiral.toml")).unwrap();
    text.replace(
        "name = \"spiral\"\nunits",
        &format!("name = \"{name}\"\nunits"),
    )
    .replace("facets = [30, 30]", "facets = [12, 12]")
    .replace(
        "step_along = 0.0254           # 0.001 in",
        "step_along = 0.1",
    )
    .replace("step_across = 0.0254", "step_across = 0.1")
    .replace("rays = 200000", "rays = 20000")
    .replace("grid = 256", "grid = 96")
    .replace(
        "seed = 2009",
        "seed = 2009\narrangement = { sweeps = 100, restarts = 1 }",
    )
}

/// Result of a JSON-format run.
pub struct Run {
    pub code: i32,
    pub events: Vec<Value>,
    pub stderr: String,
    pub stdout: String,
}

impl Run {
    /// `stage → status` for one tile.
    pub fn statuses(&self, tile: &str) -> BTreeMap<String, String> {
        self.events
            .iter()
            .filter(|e| e["reason"] == "stage" && e["tile"] == tile)
            .map(|e| {
                (
                    e["stage"].as_str().unwrap().to_string(),
                    e["status"].as_str().unwrap().to_string(),
                )
            })
            .collect()
    }

    pub fn built(&self, tile: &str) -> Vec<String> {
        self.statuses(tile)
            .into_iter()
            .filter(|(_, s)| s == "built")
            .map(|(k, _)| k)
            .collect()
    }

    /// The events of one stage of one chain (`tile`, or `tile~tool-blind` for the
    /// comparison's chain, which runs beside the tile's own so their events interleave).
    pub fn stage_events<'a>(
        &'a self,
        tile: &'a str,
        stage: &'a str,
    ) -> impl Iterator<Item = &'a Value> + 'a {
        self.events
            .iter()
            .filter(move |e| e["reason"] == "stage" && e["tile"] == tile && e["stage"] == stage)
    }

    /// The explain lines of a stage.
    pub fn explain(&self, tile: &str, stage: &str) -> Vec<String> {
        self.stage_events(tile, stage)
            .flat_map(|e| e["explain"].as_array().cloned().unwrap_or_default())
            .map(|v| v.as_str().unwrap_or("").to_string())
            .collect()
    }

    pub fn finished(&self) -> &Value {
        self.events
            .iter()
            .rev()
            .find(|e| e["reason"] == "build-finished")
            .expect("build-finished event")
    }
}

fn parse(out: Output) -> Run {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let events = stdout
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad JSON line {l}: {e}")))
        .collect();
    Run {
        code: out.status.code().unwrap_or(-1),
        events,
        stderr: String::from_utf8_lossy(&out.stderr).to_string(),
        stdout,
    }
}

/// `glint build --message-format json --explain PROJECT ARGS…`.
pub fn build_json(project: &Path, args: &[&str], env: &[(&str, &str)]) -> Run {
    let mut c = glint();
    c.arg("build")
        .arg(project)
        .args(["--message-format", "json", "--explain"])
        .args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    parse(c.output().expect("run glint"))
}

/// Every file below `dir`, relative path → bytes.
pub fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    fn walk(base: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(base).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    walk(dir, dir, &mut out);
    out
}

/// Replace the first occurrence of `from` in a file.
pub fn edit(path: &Path, from: &str, to: &str) {
    let s = std::fs::read_to_string(path).unwrap();
    assert!(
        s.contains(from),
        "{} does not contain {from:?}",
        path.display()
    );
    std::fs::write(path, s.replacen(from, to, 1)).unwrap();
}

/// An `n`×`n` 8-bit grayscale image, row 0 at the top: `value(x, y)` ∈ [0, 1] with x right
/// and y up, both in [−1, 1], averaged over 4×4 sub-pixels (as `projects/targets/draw.py`
/// paints).
pub fn render(n: usize, value: impl Fn(f64, f64) -> f64) -> Vec<u8> {
    let mut pixels = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let mut acc = 0.0;
            for sj in 0..4 {
                for si in 0..4 {
                    let x = -1.0 + 2.0 * (i as f64 + (si as f64 + 0.5) / 4.0) / n as f64;
                    let y = 1.0 - 2.0 * (j as f64 + (sj as f64 + 0.5) / 4.0) / n as f64;
                    acc += value(x, y).clamp(0.0, 1.0);
                }
            }
            pixels.push((255.0 * acc / 16.0).round() as u8);
        }
    }
    pixels
}

/// The PNG file of an `n`×`n` grayscale image from [`render`].
pub fn png_bytes(n: usize, pixels: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, n as u32, n as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().expect("png header");
    w.write_image_data(pixels).expect("png data");
    drop(w);
    out
}

/// Centre (x, y) ∈ [−1, 1]² of pixel `k` of an `n`×`n` image (x right, y up).
pub fn pixel_centre(k: usize, n: usize) -> (f64, f64) {
    let (i, j) = (k % n, k / n);
    (
        -1.0 + 2.0 * (i as f64 + 0.5) / n as f64,
        1.0 - 2.0 * (j as f64 + 0.5) / n as f64,
    )
}

/// Slope (p, q) of a pixel centre (x, y) ∈ [−1, 1]² of an image painted on the
/// `parabolic-half` mapping with `extent_deg` (DESIGN.md §1): the plane point is
/// (x, y)·tan(extent/4) (the parabolic map of the half vector at θ_h = extent/2), a half
/// vector at parabolic radius μ has tilt 2·atan μ, so |s| = 2μ/(1 − μ²), and the facet
/// tilted towards +x reflects towards −x (the map is mirrored).
pub fn parabolic_half_slope(x: f64, y: f64, extent_deg: f64) -> [f64; 2] {
    let k = (extent_deg.to_radians() / 4.0).tan();
    let (mx, my) = (x * k, y * k);
    let mu = mx.hypot(my);
    if mu == 0.0 {
        return [0.0, 0.0];
    }
    let rho = 2.0 * mu / (1.0 - mu * mu);
    [-rho / mu * mx, -rho / mu * my]
}

/// A real HTTP cache server for the remote-cache tests: Debian's nginx with WebDAV `PUT`
/// (`dav_methods PUT; create_full_put_path on;`) on a temporary root, on 127.0.0.1 at a free
/// port, in the foreground as one process, so killing it kills the server.
pub struct Nginx {
    /// `http://127.0.0.1:PORT`.
    pub url: String,
    /// What the server serves: `ac/<key>` and `cas/<digest>` files.
    pub root: PathBuf,
    dir: tempfile::TempDir,
    child: Option<std::process::Child>,
}

impl Nginx {
    /// The nginx binary, if installed (`.ci/run` installs Debian's `nginx`).
    pub fn binary() -> Option<PathBuf> {
        ["/usr/sbin/nginx", "/usr/bin/nginx", "/usr/local/sbin/nginx"]
            .iter()
            .map(PathBuf::from)
            .find(|p| p.exists())
    }

    /// Start a server, or `None` (with a message saying the test is skipped) when nginx is
    /// not installed.
    pub fn start(test: &str) -> Option<Nginx> {
        let Some(bin) = Self::binary() else {
            eprintln!("SKIPPED {test}: nginx is not installed (apt-get install nginx)");
            return None;
        };
        for _ in 0..5 {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .expect("a free port")
                .port();
            let dir = tempfile::tempdir().expect("tempdir");
            let p = dir.path();
            let root = p.join("root");
            std::fs::create_dir_all(&root).unwrap();
            let conf = format!(
                "daemon off;\nmaster_process off;\npid {p}/nginx.pid;\nerror_log {p}/error.log;\n\
                 events {{ worker_connections 64; }}\n\
                 http {{\n  access_log {p}/access.log;\n  client_body_temp_path {p}/body;\n  \
                 proxy_temp_path {p}/proxy;\n  fastcgi_temp_path {p}/fastcgi;\n  \
                 uwsgi_temp_path {p}/uwsgi;\n  scgi_temp_path {p}/scgi;\n  \
                 server {{\n    listen 127.0.0.1:{port};\n    root {root};\n    \
                 client_max_body_size 0;\n    location / {{\n      dav_methods PUT;\n      \
                 create_full_put_path on;\n      dav_access user:rw;\n    }}\n  }}\n}}\n",
                p = p.display(),
                root = root.display(),
            );
            std::fs::write(p.join("nginx.conf"), conf).unwrap();
            let child = Command::new(&bin)
                .arg("-p")
                .arg(p)
                .arg("-e")
                .arg(p.join("error.log"))
                .arg("-c")
                .arg(p.join("nginx.conf"))
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .expect("start nginx");
            let mut server = Nginx {
                url: format!("http://127.0.0.1:{port}"),
                root,
                dir,
                child: Some(child),
            };
            let t0 = std::time::Instant::now();
            while t0.elapsed() < std::time::Duration::from_secs(5) {
                if let Some(c) = server.child.as_mut() {
                    if c.try_wait().ok().flatten().is_some() {
                        break; // exited: port taken meanwhile, or a bad config
                    }
                }
                if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                    return Some(server);
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            eprintln!(
                "nginx did not come up: {}",
                std::fs::read_to_string(server.dir.path().join("error.log")).unwrap_or_default()
            );
        }
        panic!("nginx is installed but would not start");
    }

    /// Stop the server at once (SIGKILL).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// The access log: one line per request (`"PUT /cas/… HTTP/1.1" 201 …`).
    pub fn access_log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("access.log")).unwrap_or_default()
    }

    /// How many requests of `method` reached the server.
    pub fn requests(&self, method: &str) -> usize {
        let needle = format!("\"{method} ");
        self.access_log()
            .lines()
            .filter(|l| l.contains(&needle))
            .count()
    }

    /// Files the server holds below `kind` (`ac` or `cas`), name → bytes.
    pub fn objects(&self, kind: &str) -> BTreeMap<String, Vec<u8>> {
        tree(&self.root.join(kind))
    }
}

impl Drop for Nginx {
    fn drop(&mut self) {
        self.kill();
    }
}

/// One HTTP/1.1 GET over a plain socket, the request target sent byte for byte as given
/// (no client normalises `/../` away). Returns the status code and the body.
pub fn http_get(addr: &str, target: &str) -> (u16, String) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(std::time::Duration::from_secs(10)))
        .unwrap();
    write!(
        s,
        "GET {target} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).expect("read response");
    let text = String::from_utf8_lossy(&raw).into_owned();
    let code = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = match text.find("\r\n\r\n") {
        Some(i) => text[i + 4..].to_string(),
        None => String::new(),
    };
    (code, body)
}
