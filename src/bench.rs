//! `glint bench`: the speed and fidelity figures the issues ask for, measured on the shipped
//! spiral (and star) designs. Benchmarks, never timed assertions in tests.
//!
//! - `warm`: cold build vs. a second build with nothing changed (goal: < 2 %);
//! - `anneal`: proposals per second, and incremental ΔE vs full recomputation at 30×30;
//! - `sampling`: sliced W1 of CCVT vs importance sampling at N = 400, mean over 10 seeds;
//! - `dropcutter`: tool positions per second on the spiral tile (goal: > 1,000,000 on 2 cores);
//! - `raytrace`: rays per second on the spiral tile, up to 4 bounces;
//! - `watch`: time from saving a feed edit to updated G-code under `glint watch`;
//! - `scale` (only when named: it takes minutes): the spiral at 300×300 facets against the
//!   30×30 one, cold builds in child processes, with peak RSS and per-facet quality;
//! - `panel` (only when named: two cold builds, about a minute): the 16-tile panel
//!   against one of its tiles, cold builds in child processes, with the panel's CPU/wall;
//! - `peers` (only when named: it needs the peers' Python venv): the drop-cutter against
//!   OpenCAMLib, the ray tracer against Mitsuba 3, the integration against NumPy's FFT.

mod panel;
mod peers;
mod scale;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

use crate::design::{arrange, deconvolve, integrate, recenter, sample, target};
use crate::engine::{Event, Sink};
use crate::project::{self, Project};
use crate::types::{no_progress, Lobe};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

struct Quiet;
impl Sink for Quiet {
    fn event(&self, _: &Event) {}
}

fn spiral_path() -> PathBuf {
    PathBuf::from("projects/spiral.toml")
}

/// A copy of an example project in a temporary repository root (so `out/` and `cache/`
/// stay out of the real tree).
fn workspace(example: &str) -> Res<(tempfile::TempDir, PathBuf)> {
    let dir = tempfile::tempdir()?;
    std::fs::create_dir(dir.path().join(".git"))?;
    let dst = dir.path().join("projects");
    std::fs::create_dir_all(dst.join("targets"))?;
    for e in std::fs::read_dir("projects/targets")?.flatten() {
        std::fs::copy(e.path(), dst.join("targets").join(e.file_name()))?;
    }
    let p = dst.join(format!("{example}.toml"));
    std::fs::copy(format!("projects/{example}.toml"), &p)?;
    Ok((dir, p))
}

/// Run the selected benchmarks and print one block per benchmark.
pub fn run(quick: bool, only: &[String]) -> Res<()> {
    if !spiral_path().is_file() {
        return Err(
            "run `glint bench` from the repository root (it reads projects/spiral.toml)".into(),
        );
    }
    let want = |name: &str| only.is_empty() || only.iter().any(|o| o == name);
    println!(
        "glint bench ({} mode, {} threads)",
        if quick { "quick" } else { "full" },
        rayon::current_num_threads()
    );
    if want("warm") {
        bench_warm()?;
    }
    let project = project::load(&spiral_path()).map_err(|e| e.to_string())?;
    let peers = only.iter().any(|o| o == "peers");
    let needs_design = peers || ["anneal", "dropcutter", "raytrace"].iter().any(|b| want(b));
    let design = if needs_design {
        Some(Design::of(&project)?)
    } else {
        None
    };
    if want("anneal") {
        bench_anneal(design.as_ref().expect("computed above"), quick);
    }
    if want("sampling") {
        bench_sampling(quick)?;
    }
    if want("dropcutter") {
        bench_dropcutter(&project, design.as_ref().expect("computed above"), quick)?;
    }
    if want("raytrace") {
        bench_raytrace(design.as_ref().expect("computed above"), quick)?;
    }
    if want("watch") {
        bench_watch(quick)?;
    }
    if peers {
        peers::bench_peers(&project, design.as_ref().expect("computed above"), quick)?;
    }
    if only.iter().any(|o| o == "scale") {
        scale::bench_scale(quick)?;
    }
    if only.iter().any(|o| o == "panel") {
        panel::bench_panel()?;
    }
    Ok(())
}

fn bench_warm() -> Res<()> {
    let (_dir, p) = workspace("spiral")?;
    let project = project::load(&p).map_err(|e| e.to_string())?;
    let opts = crate::build::BuildOptions::default();
    let t0 = Instant::now();
    let cold = crate::build::build(&project, &opts, &Quiet, Arc::new(AtomicBool::new(false)))?;
    let cold_s = t0.elapsed().as_secs_f64();
    let mut warm_s = f64::INFINITY;
    let mut fresh = 0;
    for _ in 0..3 {
        let project = project::load(&p).map_err(|e| e.to_string())?;
        let t = Instant::now();
        let w = crate::build::build(&project, &opts, &Quiet, Arc::new(AtomicBool::new(false)))?;
        warm_s = warm_s.min(t.elapsed().as_secs_f64());
        fresh = w.fresh;
        assert_eq!(w.built, 0, "a second build must not rebuild anything");
    }
    println!("\n[warm] spiral: cold build {cold_s:.2} s ({} stages built); warm build {:.1} ms ({fresh} stages fresh) = {:.2} % of cold (goal < 2 %)", cold.built, warm_s * 1e3, 100.0 * warm_s / cold_s);
    Ok(())
}

/// The spiral's design-core results, computed directly.
struct Design {
    samples: crate::types::Samples,
    w: usize,
    h: usize,
    facets: crate::types::FacetField,
    mfd: crate::types::SlopeGrid,
    material: crate::types::Material,
    seed: u64,
}

impl Design {
    fn of(project: &Project) -> Res<Design> {
        let tile = &project.tiles[0];
        let (mfd, lobe) = recentred_mfd(project)?;
        let [w, h] = tile.facets.value;
        let seed = tile.seed.value;
        let s = sample::sample(&mfd, w * h, &Default::default(), seed)?;
        let a = no_progress(|p| {
            arrange::anneal(
                &s.samples,
                w,
                h,
                &Default::default(),
                &Default::default(),
                seed,
                p,
            )
        })?;
        let facets = integrate::integrate(&a.field, tile.facet_size_mm.value, Default::default());
        Ok(Design {
            samples: s.samples,
            w,
            h,
            facets,
            mfd,
            material: crate::types::Material {
                lobe,
                ior: tile.material.ior,
            },
            seed,
        })
    }
}

/// The first tile's recentred microfacet distribution, as the pipeline computes it.
pub(crate) fn recentred_mfd(project: &Project) -> Res<(crate::types::SlopeGrid, Lobe)> {
    let tile = &project.tiles[0];
    let design = &project.file.design;
    let grid = target::GridSpec {
        n: design.grid as usize,
        slope_limit_deg: design.slope_limit_deg,
    };
    let t = target::build_target(&tile.target, None, &grid, design.beyond_limit)?;
    let lobe = Lobe {
        width_deg: tile.material.lobe_width_deg,
    };
    let params = deconvolve::DeconvParams {
        iterations: design.deconvolution.iterations,
        tolerance: design.deconvolution.tolerance,
    };
    let d = deconvolve::deconvolve(&t.grid, lobe, &params);
    Ok((
        recenter::recenter(&d.mfd, design.slope_limit_deg)?.mfd,
        lobe,
    ))
}

fn bench_anneal(d: &Design, quick: bool) {
    let weights = arrange::Weights::default();
    let schedule = arrange::Schedule {
        restarts: 1,
        polish: false,
        sweeps: if quick { 300 } else { 1500 },
        ..Default::default()
    };
    let t = Instant::now();
    let a = no_progress(|p| arrange::anneal(&d.samples, d.w, d.h, &weights, &schedule, d.seed, p))
        .expect("not cancelled");
    let secs = t.elapsed().as_secs_f64();
    println!("\n[anneal] spiral {}×{}: {} proposals in {:.3} s = {:.2} M proposals/s (one restart, one core)", d.w, d.h, a.proposals, secs, a.proposals as f64 / secs / 1e6);

    // ΔE of one swap against recomputing E from scratch.
    let state = arrange::ArrangeState::new(a.field.clone());
    let n = d.w * d.h;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let pairs: Vec<(usize, usize)> = (0..200_000)
        .map(|_| (rng.gen_range(0..n), rng.gen_range(0..n)))
        .collect();
    let t = Instant::now();
    let mut acc = 0.0;
    for &(i, j) in &pairs {
        acc += arrange::delta_energy(&state, &weights, i, j);
    }
    let per_delta = t.elapsed().as_secs_f64() / pairs.len() as f64;
    let reps = 5_000;
    let t = Instant::now();
    for _ in 0..reps {
        acc += arrange::energies(&a.field, &weights).e;
    }
    let per_full = t.elapsed().as_secs_f64() / reps as f64;
    std::hint::black_box(acc);
    println!(
        "[anneal] ΔE per swap {:.1} ns, full recomputation {:.1} µs: incremental is {:.0}× faster (goal ≥ 50×)",
        per_delta * 1e9,
        per_full * 1e6,
        per_full / per_delta
    );
}

fn bench_sampling(quick: bool) -> Res<()> {
    let seeds = if quick { 3 } else { 10 };
    for name in ["spiral", "star"] {
        let p = project::load(Path::new(&format!("projects/{name}.toml")))
            .map_err(|e| e.to_string())?;
        let (mfd, _) = recentred_mfd(&p)?;
        let mut line = format!("\n[sampling] {name}, N = 400, {seeds} seeds:");
        let mut means = Vec::new();
        for method in [
            sample::SampleMethod::Ccvt,
            sample::SampleMethod::Importance,
            sample::SampleMethod::Lloyd,
        ] {
            let t = Instant::now();
            let mut sum = 0.0;
            for seed in 0..seeds {
                let s = sample::sample(
                    &mfd,
                    400,
                    &sample::SampleParams {
                        method,
                        ..Default::default()
                    },
                    seed,
                )?;
                sum += sample::sample_w1(&s.samples, &mfd);
            }
            let mean = sum / seeds as f64;
            means.push(mean);
            line.push_str(&format!(
                " {method:?} W1 {mean:.5} ({:.0} ms/run);",
                t.elapsed().as_secs_f64() * 1e3 / seeds as f64
            ));
        }
        println!("{line}");
        println!(
            "[sampling] {name}: CCVT / importance = {:.3} (goal ≤ 0.5)",
            means[0] / means[1]
        );
    }
    Ok(())
}

fn bench_dropcutter(project: &Project, d: &Design, quick: bool) -> Res<()> {
    let tool = project.tool.to_tool(project.mm);
    let params = cx_path_params(project);
    let reps = if quick { 1 } else { 3 };
    let mut best = f64::INFINITY;
    let mut positions = 0;
    for _ in 0..reps {
        let t = Instant::now();
        let tp = no_progress(|p| crate::machining::drop_cutter(&d.facets, &tool, &params, p))?;
        best = best.min(t.elapsed().as_secs_f64());
        positions = tp.meta.positions;
    }
    println!(
        "\n[dropcutter] spiral, {} cone, step {:.4} mm, x and y passes: {} positions in {:.3} s = {:.2} M positions/s on {} threads (goal > 1 M/s on 2 cores; OpenCAMLib BatchDropCutter ≈ 4,300/s)",
        match tool.shape {
            crate::types::ToolShape::Cone { included_angle_deg, .. } => format!("{included_angle_deg}°"),
            _ => "non-conical".into(),
        },
        params.step_along_mm,
        positions,
        best,
        positions as f64 / best / 1e6,
        rayon::current_num_threads()
    );
    // The large tile's facet size (issue 14): 0.254 mm facets under a 9.2 mm dome, where
    // the spiral's tool reaches over ~26 facets each way; a strip of it, with the same
    // tool and steps, so the stage's cost per position is that of a 300×300 tile.
    let rows = if quick { 12 } else { 40 };
    let field = crate::machining::bench::large_tile_field(300, 300, rows, 9.2);
    let t = Instant::now();
    let tp = no_progress(|p| crate::machining::drop_cutter(&field, &tool, &params, p))?;
    let secs = t.elapsed().as_secs_f64();
    println!(
        "[dropcutter] 300×{rows} facets of 0.254 mm under a 9.2 mm dome (a 300×300 tile's strip), same tool and steps: {} positions in {:.3} s = {:.2} M positions/s; a whole 300×300 tile at this rate: {:.0} s",
        tp.meta.positions,
        secs,
        tp.meta.positions as f64 / secs / 1e6,
        secs * 300.0 / rows as f64
    );
    Ok(())
}

fn cx_path_params(project: &Project) -> crate::machining::PathParams {
    let m = &project.file.machine;
    crate::machining::PathParams {
        step_along_mm: m.step_along * project.mm,
        step_across_mm: m.step_across * project.mm,
        ..Default::default()
    }
}

fn bench_raytrace(d: &Design, quick: bool) -> Res<()> {
    use crate::verify::raytrace;
    let rays = if quick { 200_000 } else { 2_000_000 };
    let params = raytrace::SimParams {
        rays,
        seed: 1,
        max_bounces: 4,
        ..Default::default()
    };
    let t = Instant::now();
    let r = no_progress(|p| {
        raytrace::simulate(
            raytrace::SimSurface::Facets(&d.facets),
            &d.material,
            &params,
            &d.mfd,
            p,
        )
    })?;
    let s = t.elapsed().as_secs_f64();
    println!(
        "\n[raytrace] spiral facets (DDA over facets + walls), ≤ 4 bounces: {} rays in {:.3} s = {:.2} M rays/s on {} threads; multi-bounce fraction {:.4}",
        r.rays,
        s,
        r.rays as f64 / s / 1e6,
        rayon::current_num_threads(),
        r.multi_bounce_fraction
    );
    let raster = crate::verify::rasterize_facets(&d.facets, 1200, 1200);
    let t = Instant::now();
    let r = no_progress(|p| {
        raytrace::simulate(
            raytrace::SimSurface::Raster(raster.view()),
            &d.material,
            &params,
            &d.mfd,
            p,
        )
    })?;
    let s = t.elapsed().as_secs_f64();
    println!(
        "[raytrace] spiral as a 1200×1200 height raster: {} rays in {:.3} s = {:.2} M rays/s",
        r.rays,
        s,
        r.rays as f64 / s / 1e6
    );
    Ok(())
}

fn bench_watch(quick: bool) -> Res<()> {
    let (dir, p) = workspace("spiral")?;
    let exe = std::env::current_exe()?;
    let mut child = std::process::Command::new(exe)
        .arg("watch")
        .arg(&p)
        .arg("--message-format")
        .arg("json")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()?;
    let stdout = child.stdout.take().ok_or("no stdout")?;
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let wait_finished = |rx: &std::sync::mpsc::Receiver<String>, limit: Duration| -> Res<()> {
        let end = Instant::now() + limit;
        while Instant::now() < end {
            if let Ok(l) = rx.recv_timeout(Duration::from_millis(20)) {
                if l.contains("\"build-finished\"") {
                    return Ok(());
                }
            }
        }
        Err("watch did not finish a build in time".into())
    };
    wait_finished(&rx, Duration::from_secs(600))?;
    let gcode = dir.path().join("out/spiral/spiral/spiral.gcode");
    let mut times = Vec::new();
    let edits = if quick { 2 } else { 5 };
    for k in 0..edits {
        let feed = format!("feed = {:.1}", 230.0 + k as f64);
        let before = std::fs::read(&gcode)?;
        let text = std::fs::read_to_string(&p)?;
        let start_text = text
            .lines()
            .find(|l| l.starts_with("feed = "))
            .ok_or("no feed line")?
            .to_string();
        let t = Instant::now();
        crate::engine::store::write_atomic(&p, text.replacen(&start_text, &feed, 1).as_bytes())?;
        loop {
            if std::fs::read(&gcode).map(|b| b != before).unwrap_or(false) {
                break;
            }
            if t.elapsed() > Duration::from_secs(60) {
                return Err("G-code did not change within 60 s".into());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        times.push(t.elapsed().as_secs_f64());
        wait_finished(&rx, Duration::from_secs(60))?;
    }
    let _ = child.kill();
    let _ = child.wait();
    times.sort_by(f64::total_cmp);
    println!(
        "\n[watch] spiral: save of a feed edit → updated G-code: median {:.0} ms, min {:.0} ms, max {:.0} ms over {} edits (includes the 150 ms debounce)",
        times[times.len() / 2] * 1e3,
        times[0] * 1e3,
        times[times.len() - 1] * 1e3,
        times.len()
    );
    Ok(())
}
