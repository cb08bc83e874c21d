//! `glint bench peers`: glint against its peers on this machine, the same inputs, one run
//! (issue 14): the drop-cutter against OpenCAMLib's `BatchDropCutter` on the spiral's STL
//! with the spiral's cone, the ray tracer against Mitsuba 3 (`llvm_ad_rgb`, CPU) on the
//! same periodic facet mesh, and the Poisson / least-squares integration against NumPy's
//! FFT at 300×300.
//!
//! The peers run in Python from the venv CI installs (`.ci/run`: `target/ci-venv`, or
//! `GLINT_PEERS_PYTHON`), through `.ci/peers.py`; nothing is downloaded here. glint is
//! measured first, then the peers, never at the same time. Each side also returns its
//! values (drop heights, reflected energy, heights), and they are compared, so a ratio
//! is between two programs that computed the same thing.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde_json::{json, Value};

use super::{Design, Res};
use crate::design::integrate::{integrate, IntegrateMethod};
use crate::machining::dropcutter::Dropper;
use crate::project::Project;
use crate::types::{no_progress, SlopeField, ToolShape};

/// Side of the square slope field the integration is timed on (issue 14: 300×300).
const INTEGRATE_N: usize = 300;

/// The Python that has opencamlib, mitsuba and numpy.
fn python() -> Res<PathBuf> {
    let p = std::env::var_os("GLINT_PEERS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("target/ci-venv/bin/python"));
    if p.is_file() {
        Ok(p)
    } else {
        Err(format!(
            "`glint bench peers` runs the peers from a Python venv with opencamlib, mitsuba and \
             numpy, looked for at {} (set GLINT_PEERS_PYTHON to use another); create it as \
             .ci/run does: python3 -m venv target/ci-venv && target/ci-venv/bin/pip install \
             mitsuba==3.9.1 opencamlib==2023.1.11 numpy",
            p.display()
        )
        .into())
    }
}

/// Dr.Jit's LLVM backend needs a libLLVM newer than Debian's default (.ci/run): use the
/// caller's DRJIT_LIBLLVM_PATH, else Debian's libllvm19 if it is installed.
fn libllvm() -> Option<std::ffi::OsString> {
    if let Some(p) = std::env::var_os("DRJIT_LIBLLVM_PATH") {
        return Some(p);
    }
    let dir = Path::new("/usr/lib/x86_64-linux-gnu");
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libLLVM.so.19") || n == "libLLVM-19.so")
        })
        .collect();
    found.sort();
    found.pop().map(PathBuf::into_os_string)
}

/// Timed runs of each ray tracer (glint's and Mitsuba's, `.ci/peers.py`) per round; the
/// fastest over all rounds counts.
const TRACE_RUNS: usize = 3;

/// Alternating rounds of glint's and Mitsuba's tracer runs.
const TRACE_ROUNDS: usize = 3;

/// Fastest of repeated runs of `f` (at least 3, and until `min_s` seconds have passed).
fn best_time<T>(min_s: f64, mut f: impl FnMut() -> T) -> (f64, T) {
    let (mut best, mut total, mut reps) = (f64::INFINITY, 0.0, 0);
    loop {
        let t = Instant::now();
        let out = f();
        let dt = t.elapsed().as_secs_f64();
        best = best.min(dt);
        total += dt;
        reps += 1;
        if reps >= 3 && total >= min_s {
            return (best, out);
        }
    }
}

/// CPU seconds this process has used, all threads: a rate per CPU-second does not depend
/// on what else the machine runs at the time (this machine is often shared).
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn write_f64(path: &Path, v: impl IntoIterator<Item = f64>) -> Res<()> {
    let bytes: Vec<u8> = v.into_iter().flat_map(f64::to_le_bytes).collect();
    std::fs::write(path, bytes)?;
    Ok(())
}

fn read_f64(path: &Path) -> Res<Vec<f64>> {
    let b = std::fs::read(path)?;
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

fn num(v: &Value, path: &[&str]) -> Res<f64> {
    let mut v = v;
    for k in path {
        v = &v[*k];
    }
    v.as_f64()
        .ok_or_else(|| format!("peers.py output has no number at {}", path.join(".")).into())
}

pub(super) fn bench_peers(project: &Project, d: &Design, quick: bool) -> Res<()> {
    let py = python()?;
    let threads = rayon::current_num_threads();
    let work = tempfile::tempdir()?;
    let wd = work.path();
    println!("\n[peers] glint and its peers on the same inputs, {threads} threads each (NumPy's FFT and glint's integration: 1)");

    // Drop-cutter: raster positions at the machine step along a few scan lines.
    let tool = project.tool.to_tool(project.mm);
    let ToolShape::Cone {
        included_angle_deg,
        tip_diameter_mm,
    } = tool.shape
    else {
        return Err("bench peers compares the spiral's cone with OpenCAMLib's".into());
    };
    let f = &d.facets;
    let (tw, th) = (f.w as f64 * f.facet_size_mm, f.h as f64 * f.facet_size_mm);
    let step = project.file.machine.step_along * project.mm;
    let (nx, dx) = crate::machining::grid_spacing(tw, step);
    let (ny, dy) = crate::machining::grid_spacing(th, step);
    let lines = if quick { 2 } else { 4 };
    let positions: Vec<(f64, f64)> = (1..=lines)
        .flat_map(|k| {
            let y = (k * ny / (lines + 1)) as f64 * dy;
            (0..=nx).map(move |i| (i as f64 * dx, y))
        })
        .collect();
    std::fs::write(wd.join("tile.stl"), crate::machining::stl(f)?)?;
    write_f64(
        &wd.join("positions.f64"),
        positions.iter().flat_map(|&(x, y)| [x, y]),
    )?;
    let dropper = Dropper::new(f, &tool)?;
    let (drop_s, glint_z) = best_time(0.5, || {
        positions
            .par_iter()
            .map(|&(x, y)| dropper.drop_at(x, y))
            .collect::<Vec<f64>>()
    });

    // Ray tracer: the spiral's facets, a normal beam, ≤ 4 bounces.
    let rays: u64 = if quick { 500_000 } else { 2_000_000 };
    let designed = json!({
        "w": f.w, "h": f.h, "facet_size_mm": f.facet_size_mm,
        "p": f.p, "q": f.q, "z_mm": f.z_mm,
    });
    std::fs::write(wd.join("designed.json"), serde_json::to_vec(&designed)?)?;
    let sim = crate::verify::raytrace::SimParams {
        rays,
        seed: 7,
        max_bounces: 4,
        ..Default::default()
    };
    // The fastest of TRACE_RUNS runs per round, with that run's CPU time: a single 0.2 s
    // run moved the ratio by ±20 % between CI runs, and the peer is timed the same way.
    let mut fastest: Option<(f64, f64, crate::verify::raytrace::SimResult)> = None;
    let mut trace_round = || -> Res<()> {
        for _ in 0..TRACE_RUNS {
            let (t, cpu0) = (Instant::now(), cpu_seconds());
            let traced = no_progress(|p| {
                crate::verify::raytrace::simulate(
                    crate::verify::raytrace::SimSurface::Facets(f),
                    &d.material,
                    &sim,
                    &d.mfd,
                    p,
                )
            })?;
            let (s, cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - cpu0);
            if fastest.as_ref().is_none_or(|b| s < b.0) {
                fastest = Some((s, cpu, traced));
            }
        }
        Ok(())
    };
    trace_round()?;

    // Integration: a seeded random 300×300 slope field.
    let n = INTEGRATE_N;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(14);
    let slopes = SlopeField {
        w: n,
        h: n,
        p: (0..n * n).map(|_| rng.gen_range(-0.6..0.6)).collect(),
        q: (0..n * n).map(|_| rng.gen_range(-0.6..0.6)).collect(),
    };
    write_f64(
        &wd.join("slopes.f64"),
        slopes.p.iter().chain(&slopes.q).copied(),
    )?;
    let methods = [
        ("poisson", "Poisson (eq. 5–6)", IntegrateMethod::Poisson),
        (
            "least_squares",
            "least squares",
            IntegrateMethod::LeastSquares,
        ),
    ];
    let solved: Vec<(f64, Vec<f64>)> = methods
        .iter()
        .map(|&(_, _, m)| {
            let (s, ff) = best_time(0.3, || integrate(&slopes, 1.0, m));
            (s, ff.z_mm)
        })
        .collect();

    // The peers.
    let sigma = d.material.lobe.width_deg;
    let cfg = json!({
        "threads": threads,
        "dropcutter": {
            "stl": "tile.stl", "positions": "positions.f64",
            "included_angle_deg": included_angle_deg, "tip_diameter_mm": tip_diameter_mm,
            "diameter_mm": 2.0 * tool.max_radius_mm, "flute_length_mm": tool.flute_length_mm,
        },
        "raytrace": {
            "designed": "designed.json", "rays": rays, "max_bounces": sim.max_bounces,
            "seed": 7, "runs": TRACE_RUNS, "beckmann_alpha": std::f64::consts::SQRT_2 * sigma.to_radians(),
            "ior": d.material.ior,
        },
        "integrate": { "w": n, "h": n, "slopes": "slopes.f64" },
    });
    std::fs::write(wd.join("peers.json"), serde_json::to_vec(&cfg)?)?;
    // `.ci/peers.py WORK [SECTION…]`: every section when none is named.
    let run_peers = |sections: &[&str]| -> Res<Value> {
        let mut cmd = Command::new(&py);
        cmd.arg(".ci/peers.py").arg(wd).args(sections);
        if let Some(l) = libllvm() {
            cmd.env("DRJIT_LIBLLVM_PATH", l);
        }
        let status = cmd.status()?;
        if !status.success() {
            return Err(format!("{} .ci/peers.py failed: {status}", py.display()).into());
        }
        Ok(serde_json::from_slice(&std::fs::read(
            wd.join("peers-out.json"),
        )?)?)
    };
    let t = Instant::now();
    let out = run_peers(&[])?;
    let peers_s = t.elapsed().as_secs_f64();
    // More rounds of the two tracers, alternating, so that a slow spell of this (often
    // shared) machine falls on both sides: each side's fastest run over all rounds counts.
    let mut mitsuba = vec![out["raytrace"].clone()];
    for _ in 1..TRACE_ROUNDS {
        trace_round()?;
        mitsuba.push(run_peers(&["raytrace"])?["raytrace"].clone());
    }
    let (trace_s, trace_cpu_s, traced) = fastest.expect("TRACE_RUNS > 0");

    // Drop-cutter: rates, and agreement where the tool stays inside the tile (outside it
    // glint sees the periodic neighbours, OpenCAMLib the STL's side walls).
    let glint_rate = positions.len() as f64 / drop_s;
    let reach = tool.max_radius_mm;
    let inside =
        |&(x, y): &(f64, f64)| x >= reach && x <= tw - reach && y >= reach && y <= th - reach;
    let ocl_tri = num(&out, &["dropcutter", "triangles"])?;
    for (key, label) in [
        (
            "cylcone",
            "CylConeCutter (the same tool: flat tip, then the cone)",
        ),
        ("cone", "ConeCutter (sharp tip, for reference)"),
    ] {
        let rate = num(&out, &["dropcutter", key, "positions_per_s"])?;
        let oz = read_f64(&wd.join(format!("ocl_{key}_z.f64")))?;
        let (mut worst, mut compared) = (0.0f64, 0);
        for ((pos, g), o) in positions.iter().zip(&glint_z).zip(&oz) {
            if inside(pos) {
                worst = worst.max((g - o).abs());
                compared += 1;
            }
        }
        println!(
            "[peers] drop-cutter, spiral STL ({ocl_tri} triangles), {included_angle_deg}° cone, {} positions on {lines} scan lines: glint {:.0} positions/s, OpenCAMLib BatchDropCutter {label} {:.0}/s: {:.0}× (goal ≥ 1000×); max |Δz| {:.2} µm over {compared} positions inside the tile",
            positions.len(),
            glint_rate,
            rate,
            glint_rate / rate,
            worst * 1e3
        );
    }

    // Ray tracer.
    let glint_pps = traced.rays as f64 / trace_s;
    let best = |k: &str| -> Res<(f64, f64, f64)> {
        let mut b = (0.0, f64::NAN, f64::NAN);
        for round in &mitsuba {
            let pps = num(round, &[k, "paths_per_s"])?;
            if pps > b.0 {
                b = (
                    pps,
                    num(round, &[k, "cpu_seconds"])?,
                    num(round, &[k, "reflected"])?,
                );
            }
        }
        Ok(b)
    };
    let (wave, fused) = (best("wavefront")?, best("fused")?);
    let m = if fused.0 >= wave.0 { fused } else { wave };
    let glint_per_cpu = traced.rays as f64 / trace_cpu_s;
    let mitsuba_per_cpu = rays as f64 / m.1;
    println!(
        "[peers] ray tracer, spiral facets ({} triangles in Mitsuba's 3×3 mesh), normal beam, ≤ {} bounces, {rays} paths, the fastest of {TRACE_ROUNDS} alternating rounds of {TRACE_RUNS} runs each: glint {:.2} M paths/s, Mitsuba 3 llvm_ad_rgb {:.2} M/s (wavefront {:.2}, fused {:.2}): {:.2}× (goal ≥ 1×); per CPU-second glint {:.2} M, Mitsuba {:.2} M: {:.2}×; reflected glint {:.4}, Mitsuba {:.4}",
        num(&out, &["raytrace", "triangles"])?,
        sim.max_bounces,
        glint_pps / 1e6,
        m.0 / 1e6,
        wave.0 / 1e6,
        fused.0 / 1e6,
        glint_pps / m.0,
        glint_per_cpu / 1e6,
        mitsuba_per_cpu / 1e6,
        glint_per_cpu / mitsuba_per_cpu,
        traced.reflected,
        m.2,
    );

    // Integration.
    for ((key, label, _), (s, z)) in methods.iter().zip(&solved) {
        let np_s = num(&out, &["integrate", key, "seconds"])?;
        let nz = read_f64(&wd.join(format!("numpy_{key}.f64")))?;
        let worst = z
            .iter()
            .zip(&nz)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        println!(
            "[peers] {label} integration at {n}×{n}: glint {:.2} ms, NumPy rfft2 {:.2} ms: {:.2}× (goal ≥ 1×); max |Δz| {worst:.1e} facet widths",
            s * 1e3,
            np_s * 1e3,
            np_s / s
        );
    }
    println!("[peers] the peers' side (.ci/peers.py) took {peers_s:.1} s");
    Ok(())
}
