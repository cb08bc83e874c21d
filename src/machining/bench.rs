//! Stand-in inputs for throughput measurements (`glint bench` and the `#[ignore]` tests):
//! the paper's set-up (§4: 30×30 facets of 0.04 in, 38° cone, 0.001 in steps, 9 in/min)
//! on a crude spiral-like field.

use super::{Dialect, GcodeParams, GcodeUnits, Header, MachineLimits, PathParams};
use crate::types::{FacetField, Tool, ToolShape};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

/// A w×h facet field with random slopes |p|, |q| ≤ `max_slope` and heights from a crude
/// integration (running sums of the slopes along rows and columns, then shifted so the
/// lowest centre is 0), a stand-in for an annealed, Poisson-integrated tile.
pub fn bench_field(seed: u64, w: usize, h: usize, facet_mm: f64, max_slope: f64) -> FacetField {
    let mut rng = Pcg64::seed_from_u64(seed);
    let n = w * h;
    let p: Vec<f64> = (0..n)
        .map(|_| rng.gen_range(-max_slope..=max_slope))
        .collect();
    let q: Vec<f64> = (0..n)
        .map(|_| rng.gen_range(-max_slope..=max_slope))
        .collect();
    let mut z = vec![0.0; n];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let from_left = if x > 0 {
                z[i - 1] + 0.5 * (p[i - 1] + p[i]) * facet_mm
            } else {
                0.0
            };
            let from_below = if y > 0 {
                z[i - w] + 0.5 * (q[i - w] + q[i]) * facet_mm
            } else {
                0.0
            };
            z[i] = match (x > 0, y > 0) {
                (true, true) => 0.5 * (from_left + from_below),
                (true, false) => from_left,
                (false, true) => from_below,
                (false, false) => 0.0,
            };
        }
    }
    let lo = z.iter().cloned().fold(f64::INFINITY, f64::min);
    z.iter_mut().for_each(|v| *v -= lo);
    FacetField {
        w,
        h,
        facet_size_mm: facet_mm,
        p,
        q,
        z_mm: z,
    }
}

/// `bench_field` of 0.254 mm facets (the 300×300 tile of issue 14) under a periodic dome of
/// the given depth, slopes included: what the large spiral's relief came to (9.3 mm), so
/// that the tool's reach spans many facets as it does there.
pub fn large_tile_field(seed: u64, w: usize, h: usize, dome_depth_mm: f64) -> FacetField {
    use std::f64::consts::TAU;
    let s = 0.254;
    let mut field = bench_field(seed, w, h, s, 0.45);
    // Periods of the tile in x and y, so the field stays periodic.
    let (kx, ky) = (TAU / (w as f64 * s), TAU / (h as f64 * s));
    let amp = dome_depth_mm / 4.0;
    for i in 0..field.z_mm.len() {
        let x = ((i % w) as f64 + 0.5) * s;
        let y = ((i / w) as f64 + 0.5) * s;
        field.z_mm[i] += amp * ((kx * x).cos() + (ky * y).cos());
        field.p[i] -= amp * kx * (kx * x).sin();
        field.q[i] -= amp * ky * (ky * y).sin();
    }
    let lo = field.z_mm.iter().cloned().fold(f64::INFINITY, f64::min);
    field.z_mm.iter_mut().for_each(|v| *v -= lo);
    field
}

/// The spiral example's bit: a 38° cone, 0.1 mm tip flat, 7.9 mm shank (a Dremel 125).
pub fn spiral_tool() -> Tool {
    Tool {
        shape: ToolShape::Cone {
            included_angle_deg: 38.0,
            tip_diameter_mm: 0.1,
        },
        flute_length_mm: 11.0,
        max_radius_mm: 3.95,
    }
}

/// The paper's bit: a 38° cone; 0.1 mm tip flat (the brief's benchmark), 3.175 mm shank.
pub fn paper_tool() -> Tool {
    Tool {
        shape: ToolShape::Cone {
            included_angle_deg: 38.0,
            tip_diameter_mm: 0.1,
        },
        flute_length_mm: 6.0,
        max_radius_mm: 1.5875,
    }
}

/// 0.001 in steps along and across, x then y passes, zig-zag.
pub fn paper_path_params() -> PathParams {
    PathParams {
        step_along_mm: 0.0254,
        step_across_mm: 0.0254,
        ..PathParams::default()
    }
}

/// Mach3 in inches at 9 in/min (the paper's feed).
pub fn paper_gcode_params() -> GcodeParams {
    GcodeParams {
        dialect: Dialect::Mach3,
        units: GcodeUnits::Inch,
        feed_mm_min: 9.0 * 25.4,
        plunge_feed_mm_min: 3.0 * 25.4,
        rapid_mm_min: 60.0 * 25.4,
        accel_mm_s2: 250.0,
        spindle_rpm: 10000.0,
        coolant: true,
        safe_z_mm: 2.0,
        tolerance_mm: 0.0005,
        exact_stop: false,
        header: Header {
            project: "bench".into(),
            tile: "spiral-like".into(),
            glint_version: String::new(),
        },
    }
}

/// The paper's MicroMill 2000 (9 × 5.75 × 6 in travel).
pub fn paper_machine() -> MachineLimits {
    MachineLimits {
        envelope_mm: [9.0 * 25.4, 5.75 * 25.4, 6.0 * 25.4],
        max_feed_mm_min: 30.0 * 25.4,
        floor_mm: -20.0,
        stock_thickness_mm: 12.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::machining::drop_cutter;
    use crate::types::no_progress;

    #[test]
    #[ignore]
    fn bench_drop_cutter_throughput() {
        let field = bench_field(1, 30, 30, 1.016, 0.3);
        let tool = paper_tool();
        let params = paper_path_params();
        println!(
            "depth {:.3} mm, threads {}",
            field.top_mm() - field.bottom_mm(),
            rayon::current_num_threads()
        );
        for _ in 0..2 {
            let t = std::time::Instant::now();
            let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
            let dt = t.elapsed().as_secs_f64();
            println!(
                "drop-cutter: {} positions in {:.3} s = {:.0} positions/s",
                tp.meta.positions,
                dt,
                tp.meta.positions as f64 / dt
            );
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::machining::{drop_cutter_reduced, milled_surface, surface_raster};
    use crate::types::no_progress;

    #[test]
    #[ignore]
    fn bench_milled_surface_and_exports() {
        let field = bench_field(1, 30, 30, 1.016, 0.3);
        let tool = paper_tool();
        let t = std::time::Instant::now();
        let tp =
            no_progress(|p| drop_cutter_reduced(&field, &tool, &paper_path_params(), 0.0005, p))
                .unwrap();
        let moves = tp.view().point_count();
        println!(
            "drop-cutter reduced: {:.2} s, {moves} points kept",
            t.elapsed().as_secs_f64()
        );
        for step in [0.05, 0.0254] {
            let t = std::time::Instant::now();
            let m = milled_surface(&tp.view(), &tool, step).unwrap();
            let dt = t.elapsed().as_secs_f64();
            let d = surface_raster(&field, step, [1, 1]).unwrap();
            let above: f64 = m
                .z_mm
                .iter()
                .zip(&d.z_mm)
                .map(|(a, b)| (a - b) as f64)
                .sum::<f64>()
                / m.z_mm.len() as f64;
            println!(
                "milled surface at {step} mm: {}×{} in {dt:.2} s; mean material left {:.4} mm",
                m.nx, m.ny, above
            );
        }
        let t = std::time::Instant::now();
        let s = crate::machining::stl(&field).unwrap();
        println!(
            "stl: {} bytes in {:.3} s",
            s.len(),
            t.elapsed().as_secs_f64()
        );
    }
}
