use super::*;
use crate::types::{no_progress, HeightRaster, Lobe};
use crate::verify::bench::{bench_random_tile, bench_throughput, rasterize_facets};
use crate::verify::optics::conductor_fresnel;

const AL: [f64; 2] = [1.2, 7.0];
const UP: [f64; 3] = [0.0, 0.0, 1.0];

fn material(width_deg: f64) -> Material {
    Material {
        lobe: Lobe { width_deg },
        ior: AL,
    }
}

fn params(rays: u64, seed: u64) -> SimParams {
    SimParams {
        rays,
        seed,
        block: 1024,
        wall_pixels: 64,
        ..SimParams::default()
    }
}

fn run_sim(s: SimSurface, m: &Material, p: &SimParams, g: &SlopeGrid) -> SimResult {
    no_progress(|pr| simulate(s, m, p, g, pr)).unwrap()
}

fn field(w: usize, h: usize, s: f64, p: &[f64], q: &[f64], z: &[f64]) -> FacetField {
    FacetField {
        w,
        h,
        facet_size_mm: s,
        p: p.to_vec(),
        q: q.to_vec(),
        z_mm: z.to_vec(),
    }
}

/// The base lobe's exit distribution under vertical light on a flat surface, binned like
/// `grid`: micro-slopes N(0, σ²) per axis send the light to slope cell = micro-slope
/// (DESIGN.md §1), weighted by F(cos θ_m). Midpoint rule, independent of the tracer.
fn lobe_on_grid(sigma_deg: f64, grid: &SlopeGrid) -> SlopeGrid {
    let s = sigma_deg.to_radians();
    let dens = |p: f64, q: f64| {
        (-(p * p + q * q) / (2.0 * s * s)).exp() / (std::f64::consts::TAU * s * s)
            * conductor_fresnel(1.0 / (1.0 + p * p + q * q).sqrt(), AL)
    };
    let mut want = SlopeGrid::zeros(grid.n, grid.extent);
    let sub = 16;
    let hc = want.cell() / sub as f64;
    for cj in 0..grid.n {
        for ci in 0..grid.n {
            let (pc, qc) = want.center(ci, cj);
            let mut m = 0.0;
            for v in 0..sub {
                for u in 0..sub {
                    let pp = pc - want.cell() / 2.0 + (u as f64 + 0.5) * hc;
                    let qq = qc - want.cell() / 2.0 + (v as f64 + 0.5) * hc;
                    m += dens(pp, qq);
                }
            }
            want.mass[cj * grid.n + ci] = m * hc * hc;
        }
    }
    want
}

fn l1(x: &SlopeGrid, y: &SlopeGrid) -> f64 {
    let (tx, ty) = (x.total(), y.total());
    x.mass
        .iter()
        .zip(&y.mass)
        .map(|(u, v)| (u / tx - v / ty).abs())
        .sum()
}

#[test]
fn flat_tile_reproduces_the_base_lobe() {
    // L1 noise of the histogram falls as 1/√N (≈ 0.02 at 200k rays on 16² cells).
    let nr = 200_000u64;
    let sigma = 3.0f64;
    let f = field(2, 1, 1.0, &[0.0, 0.0], &[0.0, 0.0], &[0.0, 0.0]);
    let grid = SlopeGrid::zeros(16, 0.2);
    let sim = run_sim(
        SimSurface::Facets(&f),
        &material(sigma),
        &params(nr, 5),
        &grid,
    );
    assert_eq!(sim.bounce_counts[1], nr);
    let want = lobe_on_grid(sigma, &grid);
    // E[F] over the Rayleigh-distributed micro-slope magnitude.
    let s = sigma.to_radians();
    let (mut mean_f, k) = (0.0, 20_000);
    for i in 0..k {
        let r = (i as f64 + 0.5) * 10.0 * s / k as f64;
        mean_f += conductor_fresnel(1.0 / (1.0 + r * r).sqrt(), AL) * r / (s * s)
            * (-(r * r) / (2.0 * s * s)).exp();
    }
    mean_f *= 10.0 * s / k as f64;
    assert!(
        (sim.reflected - mean_f).abs() < 1e-3,
        "{} vs {mean_f}",
        sim.reflected
    );
    assert!((sim.absorbed - (1.0 - mean_f)).abs() < 1e-3);
    assert!(sim.masked.abs() < 1e-6, "{}", sim.masked);
    let d = l1(&sim.exit, &want);
    assert!(
        d < 0.03,
        "flat-tile exit distribution differs from the lobe: L1 {d}"
    );
    assert_eq!(sim.multi_bounce_fraction, 0.0);
    // Beyond the grid (|slope| > 0.2 ≈ 3.8σ): the lobe's tail e^{-0.2²/2σ²}-ish, in the rim.
    let outside = sim.rim.total() / sim.reflected;
    assert!(outside > 0.0 && outside < 2e-3, "{outside}");
}

/// The seam (issue 11): a milled raster used to repeat x = 0 at x = size, so the tracer saw
/// one step of flat surface per period. A flat design milled and a tilted periodic design
/// milled must give the lobe and the tilt, and nothing in the centre that was not asked for.
#[test]
fn milled_rasters_have_no_seam() {
    use crate::machining::{drop_cutter, milled_surface, PathParams};
    use crate::types::{Tool, ToolShape};
    let tool = Tool {
        shape: ToolShape::Cone {
            included_angle_deg: 38.0,
            tip_diameter_mm: 0.0,
        },
        flute_length_mm: 5.0,
        max_radius_mm: 1.0,
    };
    let path = PathParams {
        step_along_mm: 0.04,
        step_across_mm: 0.04,
        ..PathParams::default()
    };
    let mill = |f: &FacetField| {
        let tp = no_progress(|p| drop_cutter(f, &tool, &path, p)).unwrap();
        milled_surface(&tp.view(), &tool, 0.04).unwrap()
    };
    let sigma = 1.0;
    let m = material(sigma);
    // Flat: the as-milled raster is one period of a flat surface: exactly the lobe.
    let flat = field(2, 2, 1.0, &[0.0; 4], &[0.0; 4], &[0.0; 4]);
    let r = mill(&flat);
    assert_eq!((r.nx, r.ny), (50, 50), "one period: x = 2 mm is x = 0");
    let grid = SlopeGrid::zeros(24, 0.08);
    let sim = run_sim(SimSurface::Raster(r.view()), &m, &params(100_000, 3), &grid);
    let d = l1(&sim.exit, &lobe_on_grid(sigma, &grid));
    assert!(d < 0.05, "L1 to the lobe {d}");
    let view = lobe_on_grid(sigma, &grid);
    let f = crate::verify::fidelity(&sim, &view, UP, 1.0).unwrap();
    assert!(f.central_excess.abs() < 0.01, "{f:?}");
    // Tilted periodic saw-tooth (slope 0.2 along x, a wall per facet), sharp cone: the
    // light goes to the tilt's cell; a one-step flat seam would send ≥ 1/nx = 1 % of it
    // straight back into the centre.
    let saw = field(3, 2, 1.0, &[0.2; 6], &[0.0; 6], &[0.0; 6]);
    let r = mill(&saw);
    assert_eq!((r.nx, r.ny), (75, 50));
    let grid = SlopeGrid::zeros(32, 0.4);
    let sim = run_sim(SimSurface::Raster(r.view()), &m, &params(100_000, 4), &grid);
    let central = crate::verify::detector::cone_fraction(&sim.specular_hist, 2.0);
    assert!(central < 1e-3, "central energy {central}");
    let (i, j) = grid.cell_of(0.2, 0.0).unwrap();
    let mut near = 0.0;
    // ±2.5 cells = ±3.6σ of the 1° lobe around the tilt.
    for jj in j - 2..=j + 2 {
        for ii in i - 2..=i + 2 {
            near += sim.exit.mass[jj * 32 + ii];
        }
    }
    let single = sim.reflected * (1.0 - sim.multi_bounce_fraction);
    // The rest is the cone's fillet at the foot of each wall (real, ~2 raster steps a
    // facet) and its second bounces.
    assert!(near > 0.85 * single, "{near} of {single} at the tilt");
}

#[test]
fn the_l1_noise_floor_is_what_two_seeds_show() {
    let f = bench_random_tile(6, 6, 0.3, 1.0, 2);
    let grid = SlopeGrid::zeros(32, 0.5);
    let m = material(1.0);
    let a = run_sim(SimSurface::Facets(&f), &m, &params(120_000, 1), &grid);
    let b = run_sim(SimSurface::Facets(&f), &m, &params(120_000, 2), &grid);
    let two_seeds = a.exitant().l1(&b.exitant());
    let floor = crate::verify::fidelity(&a, &b.exit, UP, 2.0)
        .unwrap()
        .l1_noise_floor
        .unwrap();
    assert!(
        (floor - two_seeds).abs() < 0.15 * two_seeds,
        "floor {floor} vs two seeds {two_seeds}"
    );
    // One block: no independent halves, no floor.
    let one = run_sim(SimSurface::Facets(&f), &m, &params(1000, 1), &grid);
    assert!(crate::verify::fidelity(&one, &b.exit, UP, 2.0)
        .unwrap()
        .l1_noise_floor
        .is_none());
}

#[test]
fn oblique_light_on_a_flat_mirror_hits_the_predicted_wall_pixel() {
    let f = field(1, 1, 1.0, &[0.0], &[0.0], &[0.0]);
    let th = 30f64.to_radians();
    let mut pa = params(2_000, 1);
    pa.light.direction = [th.sin(), 0.0, th.cos()];
    let grid = SlopeGrid::zeros(40, 0.5);
    let sim = run_sim(SimSurface::Facets(&f), &material(0.0), &pa, &grid);
    let fr = conductor_fresnel(th.cos(), AL);
    // The tracer interpolates a table of F, within 2e-8 of it for aluminium.
    assert!((sim.reflected - fr).abs() < 2e-8);
    // Exit direction (−sin θ, 0, cos θ) lands at X = −D tan θ on the wall.
    let (d, hw, px) = (
        pa.light.wall_distance_mm,
        pa.wall_half_width_mm,
        pa.wall_pixels,
    );
    let col = ((-d * th.tan() + hw) / (2.0 * hw) * px as f64) as usize;
    let row = ((hw - 0.0) / (2.0 * hw) * px as f64) as usize;
    assert!((sim.wall[row * px + col] - fr).abs() < 2e-8);
    // ... and in slope cell p = tan(θ/2) (parabolic coordinate −tan(θ/2)).
    let (i, j) = grid.cell_of((th / 2.0).tan(), 0.0).unwrap();
    assert!((sim.exit.mass[j * 40 + i] - fr).abs() < 2e-8);
    assert!((sim.specular_hist[0] - fr).abs() < 2e-8);
}

#[test]
fn sawtooth_wall_shadowing_matches_analytic_fraction() {
    // One tilted facet per tile: a saw-tooth with a vertical wall of height p·s at each
    // tile edge. Under vertical light the mirror reflection leaves at θ_r = 2·atan p
    // toward −x; a ray hitting at x₀ meets the wall at x = 0 iff x₀ < p/(p + cot θ_r).
    let p = 0.2f64;
    let f = field(1, 1, 1.0, &[p], &[0.0], &[0.0]);
    let grid = SlopeGrid::zeros(9, 0.45); // cell centres at 0.2 and −0.2
    let n = 40_000u64;
    let sim = run_sim(SimSurface::Facets(&f), &material(0.0), &params(n, 9), &grid);
    let th_r = 2.0 * p.atan();
    let frac = p / (p + 1.0 / th_r.tan());
    let got = sim.bounce_counts[2] as f64 / n as f64;
    let tol = 4.0 * (frac * (1.0 - frac) / n as f64).sqrt();
    assert!(
        (got - frac).abs() < tol,
        "double-bounce fraction {got} vs {frac}"
    );
    assert_eq!(sim.bounce_counts[1] + sim.bounce_counts[2], n);
    // Energies: once at the mirror direction, twice (wall) at the mirrored one.
    let f1 = conductor_fresnel(p.atan().cos(), AL);
    let f2 = conductor_fresnel(th_r.sin(), AL);
    let cell = |pp: f64| {
        let (i, j) = grid.cell_of(pp, 0.0).unwrap();
        sim.exit.mass[j * 9 + i]
    };
    assert!((cell(0.2) - (1.0 - got) * f1).abs() < 1e-9);
    assert!((cell(-0.2) - got * f1 * f2).abs() < 1e-9);
    // With a 1° lobe the single-bounce energy stays in the mirror cell.
    let sim = run_sim(
        SimSurface::Facets(&f),
        &material(1.0),
        &params(20_000, 2),
        &grid,
    );
    let single = sim.reflected * (1.0 - sim.multi_bounce_fraction);
    let (i, j) = grid.cell_of(0.2, 0.0).unwrap();
    assert!(
        sim.exit.mass[j * 9 + i] > 0.97 * single,
        "{} vs {single}",
        sim.exit.mass[j * 9 + i]
    );
}

/// Symmetric periodic V-groove, facet tilt β from horizontal (groove half-angle
/// α = 90° − β). Under vertical light a ray on the left face leaves at 2β from vertical
/// and hits the opposite face iff x₀ > 2c/(t + c) (t = tan β, c = cot 2β), so the
/// double-bounce fraction is (t − c)/(t + c) = 1 − 2·cos 2β = 1 + 2·cos 2α for
/// 30° ≤ β ≤ 45°, and 0 for β < 30°; no ray bounces three times for β < 45°.
fn v_groove(beta_deg: f64) -> FacetField {
    let t = beta_deg.to_radians().tan();
    field(2, 1, 1.0, &[-t, t], &[0.0, 0.0], &[0.0, 0.0])
}

#[test]
fn v_groove_double_bounce_fraction_matches_closed_form() {
    let grid = SlopeGrid::zeros(32, 2.0);
    let n = 40_000u64;
    for &beta in &[40.0f64, 25.0] {
        let f = v_groove(beta);
        let want = (1.0 - 2.0 * (2.0 * beta).to_radians().cos()).max(0.0);
        let tol = 4.0 * (want * (1.0 - want) / n as f64).sqrt() + 1e-9;
        let sim = run_sim(SimSurface::Facets(&f), &material(0.0), &params(n, 4), &grid);
        let got = sim.bounce_counts[2] as f64 / n as f64;
        assert!((got - want).abs() < tol, "β {beta}: {got} vs {want}");
        assert_eq!(sim.bounce_counts[3], 0);
        // The same groove as a raster (the kink on a raster column) is exact too.
        let r = rasterize_facets(&f, 64, 4);
        let sim = run_sim(
            SimSurface::Raster(r.view()),
            &material(0.0),
            &params(n, 4),
            &grid,
        );
        let got = sim.bounce_counts[2] as f64 / n as f64;
        assert!((got - want).abs() < tol, "raster β {beta}: {got} vs {want}");
        // With one bounce allowed, exactly the double-bounce rays are truncated.
        let mut one = params(n, 4);
        one.max_bounces = 1;
        let sim = run_sim(SimSurface::Facets(&f), &material(0.0), &one, &grid);
        let got = sim.bounce_counts[2] as f64 / n as f64;
        assert!(
            (got - want).abs() < tol,
            "truncated β {beta}: {got} vs {want}"
        );
        let f1 = conductor_fresnel(beta.to_radians().cos(), AL);
        assert!((sim.truncated - got * f1).abs() < 1e-9);
    }
}

#[test]
fn energy_is_conserved_and_results_are_thread_count_independent() {
    let f = bench_random_tile(4, 4, 0.6, 1.0, 11);
    let grid = SlopeGrid::zeros(24, 1.0);
    let m = material(2.0);
    let p = params(12_000, 3);
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_sim(SimSurface::Facets(&f), &m, &p, &grid))
    };
    let (a, b) = (go(1), go(2));
    assert_eq!(
        postcard::to_allocvec(&a).unwrap(),
        postcard::to_allocvec(&b).unwrap()
    );
    let r = rasterize_facets(&f, 40, 40);
    let go_r = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_sim(SimSurface::Raster(r.view()), &m, &p, &grid))
    };
    let (ra, rb) = (go_r(1), go_r(2));
    assert_eq!(
        postcard::to_allocvec(&ra).unwrap(),
        postcard::to_allocvec(&rb).unwrap()
    );
    assert!((ra.reflected + ra.absorbed + ra.masked + ra.truncated - 1.0).abs() < 1e-12);
    assert!((a.reflected + a.absorbed + a.masked + a.truncated - 1.0).abs() < 1e-12);
    assert!(a.multi_bounce_fraction > 0.0);
    let sum: u64 = a.bounce_counts.iter().sum();
    assert_eq!(sum, p.rays);
    // A different seed gives a different (but statistically equal) result.
    let c = run_sim(SimSurface::Facets(&f), &m, &params(12_000, 4), &grid);
    assert_ne!(a.exit, c.exit);
    assert!((a.reflected - c.reflected).abs() < 0.01);
}

#[test]
fn raster_and_facets_of_the_same_surface_agree() {
    let f = bench_random_tile(4, 4, 0.3, 1.0, 5);
    let r = rasterize_facets(&f, 160, 160);
    let grid = SlopeGrid::zeros(24, 0.6);
    let m = material(2.0);
    let a = run_sim(SimSurface::Facets(&f), &m, &params(40_000, 1), &grid);
    let b = run_sim(SimSurface::Raster(r.view()), &m, &params(40_000, 2), &grid);
    let c = run_sim(SimSurface::Facets(&f), &m, &params(40_000, 3), &grid);
    let l1 = |x: &SlopeGrid, y: &SlopeGrid| -> f64 {
        let (tx, ty) = (x.total(), y.total());
        x.mass
            .iter()
            .zip(&y.mass)
            .map(|(u, v)| (u / tx - v / ty).abs())
            .sum()
    };
    let (noise, diff) = (l1(&a.exit, &c.exit), l1(&a.exit, &b.exit));
    assert!(
        diff < 0.12 && diff < 3.0 * noise + 0.05,
        "raster vs facets L1 {diff} (noise {noise})"
    );
    assert!((a.reflected - b.reflected).abs() < 0.01);
    // Fidelity of one against the other: small distances, far less than against a
    // reference pushed off to one side.
    let fa = crate::verify::fidelity(&a, &b.exit, UP, 2.0).unwrap();
    assert!(fa.w1_deg < 0.5 && fa.w1_exact_deg < 1.0, "{fa:?}");
    assert!(fa.support_energy > 0.95, "{fa:?}");
    let mut off = SlopeGrid::zeros(24, 0.6);
    off.mass[12 * 24 + 22] = 1.0;
    let fo = crate::verify::fidelity(&a, &off, UP, 2.0).unwrap();
    assert!(fo.w1_deg > 10.0 * fa.w1_deg && fo.w1_exact_deg > 10.0 * fa.w1_exact_deg);
}

#[test]
fn cancellation_and_bad_input_are_errors() {
    let f = field(1, 1, 1.0, &[0.0], &[0.0], &[0.0]);
    let grid = SlopeGrid::zeros(8, 1.0);
    let m = material(1.0);
    let flag = std::sync::atomic::AtomicBool::new(true);
    let sink = |_: f64| {};
    let pr = Progress {
        cancel: &flag,
        report: &sink,
    };
    let r = simulate(SimSurface::Facets(&f), &m, &params(5000, 1), &grid, &pr);
    assert_eq!(r.unwrap_err(), SimError::Cancelled);
    // Without cancellation, progress reaches 1 after the last block.
    flag.store(false, std::sync::atomic::Ordering::Relaxed);
    let last = std::sync::Mutex::new(0.0f64);
    let rec = |x: f64| {
        let mut l = last.lock().unwrap();
        *l = l.max(x);
    };
    let pr = Progress {
        cancel: &flag,
        report: &rec,
    };
    simulate(SimSurface::Facets(&f), &m, &params(5000, 1), &grid, &pr).unwrap();
    assert_eq!(*last.lock().unwrap(), 1.0);
    let bad = |s: SimSurface, m: &Material, p: &SimParams, g: &SlopeGrid| {
        matches!(
            no_progress(|pr| simulate(s, m, p, g, pr)),
            Err(SimError::Invalid(_))
        )
    };
    let p = params(100, 1);
    assert!(bad(
        SimSurface::Facets(&field(1, 1, 1.0, &[0.0], &[], &[0.0])),
        &m,
        &p,
        &grid
    ));
    assert!(bad(
        SimSurface::Facets(&field(0, 0, 1.0, &[], &[], &[])),
        &m,
        &p,
        &grid
    ));
    assert!(bad(
        SimSurface::Facets(&field(1, 1, 0.0, &[0.0], &[0.0], &[0.0])),
        &m,
        &p,
        &grid
    ));
    let mut below = p.clone();
    below.light.direction = [0.0, 0.3, -1.0];
    assert!(bad(SimSurface::Facets(&f), &m, &below, &grid));
    assert!(bad(SimSurface::Facets(&f), &m, &params(0, 1), &grid));
    assert!(bad(
        SimSurface::Facets(&f),
        &m,
        &p,
        &SlopeGrid::zeros(0, 1.0)
    ));
    assert!(bad(SimSurface::Facets(&f), &material(f64::NAN), &p, &grid));
    let r = HeightRaster {
        nx: 2,
        ny: 2,
        dx_mm: 0.1,
        dy_mm: 0.1,
        z_mm: vec![0.0, f32::NAN, 0.0, 0.0],
    };
    assert!(bad(SimSurface::Raster(r.view()), &m, &p, &grid));
}

#[test]
#[ignore]
fn bench_rays_per_second() {
    let b = bench_throughput(200_000, 1).unwrap();
    println!(
        "rays {}: facets 30x30 {:.0} rays/s (multi {:.4}), raster 1200x1200 {:.0} rays/s (multi {:.4}), threads {}",
        b.rays,
        b.facets_rays_per_s,
        b.facets_multi_bounce_fraction,
        b.raster_rays_per_s,
        b.raster_multi_bounce_fraction,
        rayon::current_num_threads()
    );
    // Fidelity cost on a 64×64 grid (exact W1 on 16×16 coarse cells).
    let f = bench_random_tile(30, 30, 0.3, 1.0, 1);
    let g = SlopeGrid::zeros(64, 0.8);
    let a = run_sim(
        SimSurface::Facets(&f),
        &material(1.0),
        &params(200_000, 1),
        &g,
    );
    let b = run_sim(
        SimSurface::Facets(&f),
        &material(1.5),
        &params(200_000, 2),
        &g,
    );
    let t = std::time::Instant::now();
    let fi = crate::verify::fidelity(&a, &b.exit, UP, 2.0).unwrap();
    println!(
        "fidelity 64x64: {:.1} ms, {fi:?}",
        t.elapsed().as_secs_f64() * 1e3
    );
}
