//! `glint bench scale`: the shipped 30×30 spiral against the same design at 300×300 facets
//! of 0.254 mm (same machine step), both built cold in this run, each in a child process
//! so that its peak resident memory is its own (issue 14).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::{workspace, Res};

/// What one cold build of one tile measured.
struct Measured {
    wall_s: f64,
    cpu_s: f64,
    peak_rss_bytes: u64,
    a_v: f64,
    v_per_edge: f64,
}

/// Facets of the large tile and their edge (mm): 300 × 0.254 mm, a 76.2 mm tile.
const LARGE: (usize, f64) = (300, 0.254);

pub(super) fn bench_scale(quick: bool) -> Res<()> {
    let (dir, small) = workspace("spiral")?;
    let (n, size) = if quick { (90, 0.254) } else { LARGE };
    let large = small.with_file_name(format!("spiral{n}.toml"));
    std::fs::write(&large, resized(&std::fs::read_to_string(&small)?, n, size)?)?;
    let a = cold_build(&small, dir.path())?;
    let b = cold_build(&large, dir.path())?;
    let gib = 1024.0 * 1024.0 * 1024.0;
    println!(
        "\n[scale] spiral 30×30 × 1.016 mm: cold {:.1} s (CPU {:.1} s), peak RSS {:.0} MiB, A_v {:.4}, V per edge {:.4}",
        a.wall_s,
        a.cpu_s,
        a.peak_rss_bytes as f64 / 1048576.0,
        a.a_v,
        a.v_per_edge
    );
    println!(
        "[scale] spiral {n}×{n} × {size} mm: cold {:.1} s (CPU {:.1} s, CPU/wall {:.2}), peak RSS {:.2} GiB (goal < 2), A_v {:.4}, V per edge {:.4}",
        b.wall_s,
        b.cpu_s,
        b.cpu_s / b.wall_s,
        b.peak_rss_bytes as f64 / gib,
        b.a_v,
        b.v_per_edge
    );
    println!(
        "[scale] cold-build ratio {:.1}× (goal ≤ 150 at 300×300); A_v {:+.1} %, V per edge {:+.1} % (goal within ±10 %)",
        b.wall_s / a.wall_s,
        100.0 * (b.a_v / a.a_v - 1.0),
        100.0 * (b.v_per_edge / a.v_per_edge - 1.0)
    );
    Ok(())
}

/// The spiral project with its one tile resized to n×n facets of `size` mm.
fn resized(text: &str, n: usize, size: f64) -> Res<String> {
    let mut doc: toml_edit::DocumentMut = text.parse()?;
    doc["defaults"]["facet_size"] = toml_edit::value(size);
    // The relief deepens with the tile's width (a 76.2 mm tile against 30.5 mm), and the
    // spiral's 1/4 in stock is too thin for it: give the large tile a 1 in block.
    doc["machine"]["stock"]["thickness"] = toml_edit::value(25.4);
    let tile = doc["tile"]
        .as_array_of_tables_mut()
        .and_then(|t| t.get_mut(0))
        .ok_or("projects/spiral.toml has no [[tile]]")?;
    let mut facets = toml_edit::Array::new();
    facets.push(n as i64);
    facets.push(n as i64);
    tile["facets"] = toml_edit::value(facets);
    Ok(doc.to_string())
}

/// What a cold child build took.
pub(super) struct ChildBuild {
    /// Its output folder.
    pub out: PathBuf,
    pub wall_s: f64,
    /// User + system time, of this child only.
    pub cpu_s: f64,
    pub peak_rss_bytes: u64,
}

/// Build `project` cold (fresh output and cache folders under `root`) in a child
/// `glint build` with the `extra` arguments and the given stdout and stderr. `watch(pid,
/// stop)` runs beside the wait, until `stop` is set, and its result comes back with the
/// build's (`bench panel` samples the child's threads with it).
pub(super) fn cold_child_build<T: Send>(
    project: &Path,
    root: &Path,
    extra: &[&str],
    (stdout, stderr): (Stdio, Stdio),
    watch: impl FnOnce(u32, &AtomicBool) -> T + Send,
) -> Res<(ChildBuild, T)> {
    let stem = project.file_stem().and_then(|s| s.to_str()).unwrap_or("p");
    let (out, cache) = (
        root.join(format!("out-{stem}")),
        root.join(format!("cache-{stem}")),
    );
    let start = Instant::now();
    let child = Command::new(std::env::current_exe()?)
        .arg("build")
        .arg(project)
        .arg("--out")
        .arg(&out)
        .arg("--cache")
        .arg(&cache)
        .args(extra)
        .stdout(stdout)
        .stderr(stderr)
        .spawn()?;
    let pid = child.id();
    let stop = AtomicBool::new(false);
    let (waited, watched) = std::thread::scope(|s| {
        let watcher = s.spawn(|| watch(pid, &stop));
        let waited = wait_with_usage(pid as libc::pid_t);
        stop.store(true, Ordering::Relaxed);
        (waited, watcher.join())
    });
    let (status, usage) = waited?;
    let watched = watched.map_err(|_| "the build's watcher panicked")?;
    let wall_s = start.elapsed().as_secs_f64();
    if status != 0 {
        return Err(format!(
            "`glint build {}` failed (status {status})",
            project.display()
        )
        .into());
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    let run = ChildBuild {
        out,
        wall_s,
        cpu_s: tv(usage.ru_utime) + tv(usage.ru_stime),
        // Linux reports ru_maxrss in KiB.
        peak_rss_bytes: usage.ru_maxrss.max(0) as u64 * 1024,
    };
    Ok((run, watched))
}

/// Build `project` cold in a child `glint build`, and read the tile's figures from its
/// report.json.
fn cold_build(project: &Path, root: &Path) -> Res<Measured> {
    let (run, ()) = cold_child_build(
        project,
        root,
        &[],
        (Stdio::null(), Stdio::inherit()),
        |_, _| (),
    )?;
    let out = &run.out;
    let report_path = std::fs::read_dir(out)?
        .flatten()
        .map(|e| e.path().join("report.json"))
        .find(|p| p.is_file())
        .ok_or("the build wrote no report.json")?;
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(report_path)?)?;
    let m = &report["metrics"];
    let facets = &report["facets"];
    let edges = 2.0
        * facets[0].as_f64().ok_or("report.json: facets")?
        * facets[1].as_f64().ok_or("report.json: facets")?;
    Ok(Measured {
        wall_s: run.wall_s,
        cpu_s: run.cpu_s,
        peak_rss_bytes: run.peak_rss_bytes,
        a_v: m["A_v"].as_f64().ok_or("report.json: metrics.A_v")?,
        v_per_edge: m["V_count"]
            .as_f64()
            .ok_or("report.json: metrics.V_count")?
            / edges,
    })
}

/// Reap the child and return its exit status and resource usage (its own peak RSS, which
/// `getrusage(RUSAGE_CHILDREN)` would mix with earlier children).
fn wait_with_usage(pid: libc::pid_t) -> Res<(i32, libc::rusage)> {
    let mut status = 0;
    // SAFETY: rusage is plain old data; wait4 fills it for the child we spawned.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    if r != pid {
        return Err(std::io::Error::last_os_error().into());
    }
    let code = if libc::WIFEXITED(status) {
        libc::WEXITSTATUS(status)
    } else {
        -1
    };
    Ok((code, usage))
}
