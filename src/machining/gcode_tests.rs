//! Tests of the G-code writer (a child module of `gcode`).
use super::*;
use crate::machining::bench::{
    bench_field, paper_gcode_params, paper_machine, paper_path_params, paper_tool,
};
use crate::machining::testutil::random_field;
use crate::machining::{drop_cutter, Direction, Header, PathParams, Toolpath};
use crate::types::no_progress;
use rand::SeedableRng;
use rand_pcg::Pcg64;

fn params(dialect: Dialect, units: GcodeUnits) -> GcodeParams {
    GcodeParams {
        dialect,
        units,
        feed_mm_min: 600.0,
        plunge_feed_mm_min: 200.0,
        rapid_mm_min: 3000.0,
        accel_mm_s2: 200.0,
        spindle_rpm: 12000.0,
        coolant: true,
        safe_z_mm: 2.0,
        tolerance_mm: 0.0005,
        exact_stop: false,
        header: Header {
            project: "test (with parens) ünïcode".into(),
            tile: "t1".into(),
            glint_version: "0.1.0".into(),
        },
    }
}

fn limits() -> MachineLimits {
    MachineLimits {
        envelope_mm: [200.0, 200.0, 50.0],
        max_feed_mm_min: 3000.0,
        floor_mm: -10.0,
        stock_thickness_mm: 6.0,
    }
}

fn setup(direction: Direction) -> (FacetField, Tool, Toolpath) {
    let mut rng = Pcg64::seed_from_u64(5);
    let field = random_field(&mut rng, 4, 3, 1.0, 0.5);
    let tool = paper_tool();
    let pp = PathParams {
        step_along_mm: 0.05,
        step_across_mm: 0.1,
        direction,
        ..PathParams::default()
    };
    let tp = no_progress(|p| drop_cutter(&field, &tool, &pp, p)).unwrap();
    (field, tool, tp)
}

/// Parser-free check of a program: words per dialect, number format, lengths, floor.
fn check_program(text: &str, gp: &GcodeParams, floor_mm: f64, stats: &GcodeStats) {
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() as u64, stats.lines_total);
    assert!(
        lines[0].starts_with("(glint "),
        "header first: {}",
        lines[0]
    );
    assert!(text.contains("(project: test [with parens]"));
    assert!(text.contains("(tool: cone 38 deg included"));
    assert!(text.contains("est "));
    let allowed_codes: &[&str] = match gp.dialect {
        Dialect::Grbl => &[
            "G0", "G1", "G4", "G17", "G20", "G21", "G61", "G90", "G94", "M2", "M3", "M5", "M8",
            "M9",
        ],
        Dialect::Linuxcnc => &[
            "G0", "G1", "G4", "G17", "G20", "G21", "G61", "G64", "G90", "G94", "M2", "M3", "M5",
            "M8", "M9",
        ],
        Dialect::Mach3 => &[
            "G0", "G1", "G4", "G17", "G20", "G21", "G61", "G64", "G90", "G94", "M30", "M3", "M5",
            "M8", "M9",
        ],
    };
    let (scale, dec) = match gp.units {
        GcodeUnits::Mm => (1.0, 4),
        GcodeUnits::Inch => (25.4, 5),
    };
    let mut min_z = f64::INFINITY;
    for l in &lines {
        assert!(l.len() <= 80, "line longer than 80: {l}");
        assert!(l.is_ascii());
        if l.starts_with('(') {
            assert!(l.ends_with(')') && l[1..l.len() - 1].chars().all(|c| c != '(' && c != ')'));
            continue;
        }
        for w in l.split(' ') {
            let (letter, num) = w.split_at(1);
            assert!("GMXYZFSP".contains(letter), "word {w} in {l}");
            if gp.dialect == Dialect::Grbl {
                assert_ne!(letter, "O");
            }
            assert!(!num.contains(['e', 'E']), "exponent in {l}");
            assert!(
                num != "-0" && !num.starts_with("-0.")
                    || num
                        .trim_start_matches(['-', '0', '.'])
                        .chars()
                        .any(|c| c != '0'),
                "negative zero in {l}"
            );
            let v: f64 = num
                .parse()
                .unwrap_or_else(|_| panic!("number {num} in {l}"));
            if let Some(frac) = num.split('.').nth(1) {
                assert!(frac.len() <= dec && !frac.ends_with('0'), "format of {num}");
            }
            if letter == "G" || letter == "M" {
                assert!(
                    allowed_codes.contains(&w),
                    "{w} not allowed on {:?}",
                    gp.dialect
                );
            }
            if letter == "Z" {
                min_z = min_z.min(v * scale);
            }
        }
    }
    assert!(min_z >= floor_mm);
    assert!((min_z - stats.min_z_mm).abs() < 1e-3);
    assert_eq!(
        *lines.last().unwrap(),
        if gp.dialect == Dialect::Mach3 {
            "M30"
        } else {
            "M2"
        }
    );
    assert!(lines.contains(&"M5") && lines.contains(&"M8") && lines.contains(&"M9"));
}

#[test]
fn programs_are_well_formed_for_every_dialect() {
    let (field, tool, tp) = setup(Direction::ZigZag);
    for dialect in [Dialect::Linuxcnc, Dialect::Grbl, Dialect::Mach3] {
        for units in [GcodeUnits::Mm, GcodeUnits::Inch] {
            for exact_stop in [false, true] {
                let mut gp = params(dialect, units);
                gp.exact_stop = exact_stop;
                let mut out = Vec::new();
                let stats =
                    write_gcode(&tp.view(), &field, &tool, &gp, &limits(), &mut out).unwrap();
                let text = String::from_utf8(out).unwrap();
                check_program(&text, &gp, limits().floor_mm, &stats);
                assert_eq!(stats.lines_per_pass.len(), 2);
                assert!(stats.minutes_total > stats.minutes_per_pass.iter().sum::<f64>());
                assert!(text.contains(match units {
                    GcodeUnits::Mm => "G21",
                    GcodeUnits::Inch => "G20",
                }));
                // Blending: G61 when asked; otherwise LinuxCNC bounds it by P, Mach3's CV
                // mode takes no P, GRBL has none; the header says which and what bounds it.
                let codes: Vec<&str> = text.lines().filter(|l| !l.starts_with('(')).collect();
                let p = match units {
                    GcodeUnits::Mm => "G64 P0.0005",
                    GcodeUnits::Inch => "G64 P0.00002",
                };
                match (exact_stop, dialect) {
                    (true, _) => {
                        assert!(codes.contains(&"G61") && !text.contains("G64"));
                        assert!(text.contains("(blending: none, G61 exact"));
                    }
                    (false, Dialect::Linuxcnc) => {
                        assert!(codes.contains(&p), "{p}");
                        assert!(text.contains("(blending: G64 P"));
                    }
                    (false, Dialect::Mach3) => {
                        assert!(codes.contains(&"G64"));
                        assert!(text.contains("CV Dist Tolerance: set it <= "));
                    }
                    (false, Dialect::Grbl) => {
                        assert!(!codes.iter().any(|l| l.starts_with("G6")));
                        assert!(text.contains("junction"));
                        assert!(text.contains("deviation $11 only sets"));
                    }
                }
                assert!(text.contains("(moves: at most 0.25 um under the drop-cutter"));
            }
        }
    }
}

/// Replays a program's moves (mm programs) and checks that no feed move passes below
/// the drop-cutter surface anywhere along it (ten points per machine step): links,
/// the vertices between raster positions and the reduction hold it.
#[test]
fn replayed_moves_never_gouge() {
    for direction in [Direction::ZigZag, Direction::OneWay] {
        let (field, tool, tp) = setup(direction);
        let gp = params(Dialect::Linuxcnc, GcodeUnits::Mm);
        let mut out = Vec::new();
        write_gcode(&tp.view(), &field, &tool, &gp, &limits(), &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let d = Dropper::new(&field, &tool).unwrap();
        let drop = |x: f64, y: f64| d.drop_at(x, y) - d.top;
        // X/Y are rounded to 0.1 µm: on a flank of slope cot(19°) that moves the drop
        // surface by up to cot(19°)·0.05 µm·√2 under the programmed point.
        let xy_round = 0.5e-4 * std::f64::consts::SQRT_2 / 19f64.to_radians().tan() + 1e-9;
        let mut pos = [f64::NAN; 3];
        let mut g = 0;
        let mut links = 0;
        let mut pass: Option<usize> = None;
        for l in text.lines() {
            if let Some(rest) = l.strip_prefix("(pass ") {
                if let Some(k) = rest.split(':').next().and_then(|k| k.parse::<usize>().ok()) {
                    if rest.contains("lines") {
                        pass = Some(k - 1);
                    }
                }
                continue;
            }
            if l.starts_with('(') {
                continue;
            }
            let mut new = pos;
            for w in l.split(' ') {
                let (c, n) = w.split_at(1);
                match c {
                    "G" if n == "0" || n == "1" => g = n.parse().unwrap(),
                    "X" => new[0] = n.parse().unwrap(),
                    "Y" => new[1] = n.parse().unwrap(),
                    "Z" => new[2] = n.parse().unwrap(),
                    _ => {}
                }
            }
            if pos.iter().all(|v| v.is_finite()) && new != pos {
                if g == 0 {
                    assert!(
                        pos[2] >= gp.safe_z_mm - 1e-9 || new[2] > pos[2],
                        "rapid below safe Z: {l}"
                    );
                    assert!(new[2] >= pos[2].min(gp.safe_z_mm), "rapid down: {l}");
                } else {
                    let p = &tp.meta.passes[pass.unwrap()];
                    let (along, across) = match p.axis {
                        Axis::X => (0, 1),
                        Axis::Y => (1, 0),
                    };
                    // Ten points per machine step along the move, at least.
                    let len = (new[0] - pos[0]).hypot(new[1] - pos[1]);
                    let n = ((len / p.step_along_mm * 10.0).ceil() as usize).max(4);
                    for k in 0..=n {
                        let u = k as f64 / n as f64;
                        let q: Vec<f64> = (0..3).map(|i| pos[i] + u * (new[i] - pos[i])).collect();
                        if new[across] != pos[across] || new[along] == pos[along] {
                            // Links and plunges: never below the exact drop surface.
                            if new[across] != pos[across] {
                                links += usize::from(k == 0);
                            }
                            if new[along] == pos[along]
                                && new[across] == pos[across]
                                && new[2] > pos[2]
                            {
                                continue; // retract / lift
                            }
                            assert!(
                                q[2] >= drop(q[0], q[1]) - xy_round,
                                "link gouge at {q:?}: {l}"
                            );
                        } else {
                            // Cutting moves: anywhere along them, at most BELOW_MM
                            // under the exact drop surface (and the X/Y rounding).
                            assert!(
                                q[2] >= drop(q[0], q[1]) - BELOW_MM - xy_round,
                                "{:.6} below the drop surface at {q:?}: {l}",
                                drop(q[0], q[1]) - q[2]
                            );
                        }
                    }
                }
            }
            pos = new;
        }
        if direction == Direction::ZigZag {
            assert!(links > 0, "zig-zag links at cutting height");
        }
    }
}

#[test]
fn safety_errors_name_the_limit_and_write_nothing() {
    let (field, tool, tp) = setup(Direction::ZigZag);
    let ok = params(Dialect::Grbl, GcodeUnits::Mm);
    let expect =
        |gp: &GcodeParams, lim: &MachineLimits, tool: &Tool, tp: &Toolpath, limit: &str| {
            let mut out = Vec::new();
            match write_gcode(&tp.view(), &field, tool, gp, lim, &mut out) {
                Err(MachiningError::Safety { limit: l, message }) => {
                    assert_eq!(l, limit, "{message}");
                    assert!(message.chars().any(|c| c.is_ascii_digit()), "{message}");
                }
                other => panic!("expected {limit} error, got {other:?}"),
            }
            assert!(out.is_empty());
        };
    let mut gp = ok.clone();
    gp.feed_mm_min = -5.0;
    expect(&gp, &limits(), &tool, &tp, "feed");
    gp.feed_mm_min = 5000.0;
    expect(&gp, &limits(), &tool, &tp, "max_feed");
    let mut lim = limits();
    lim.envelope_mm = [3.0, 200.0, 50.0];
    expect(&ok, &lim, &tool, &tp, "envelope");
    let mut lim = limits();
    lim.floor_mm = -0.1;
    expect(&ok, &lim, &tool, &tp, "floor");
    let mut short = tool.clone();
    short.flute_length_mm = 0.05;
    expect(&ok, &limits(), &short, &tp, "flute length");
    // A 0.05 mm flat end mill cannot clear 0.1 mm stepover.
    let flat = Tool {
        shape: ToolShape::Flat { diameter_mm: 0.05 },
        flute_length_mm: 5.0,
        max_radius_mm: 0.025,
    };
    let tpf = no_progress(|p| {
        drop_cutter(
            &field,
            &flat,
            &PathParams {
                step_along_mm: 0.05,
                step_across_mm: 0.1,
                ..PathParams::default()
            },
            p,
        )
    })
    .unwrap();
    expect(&ok, &limits(), &flat, &tpf, "stepover");
    let mut out = Vec::new();
    assert!(write_gcode(&tp.view(), &field, &tool, &ok, &limits(), &mut out).is_ok());
}

#[test]
fn move_time_matches_integration() {
    for (len, v, a) in [
        (10.0, 600.0, 100.0),
        (0.01, 600.0, 100.0),
        (1.0, 3000.0, 50.0),
    ] {
        // Step in time at the highest speed that can still stop at the end.
        let vmax = v / 60.0;
        let (mut x, mut vel, mut t) = (0.0f64, 0.0f64, 0.0f64);
        let dt = 1e-6;
        while len - x > 1e-9 && t < 100.0 {
            let next = (vel + a * dt).min(vmax).min((2.0 * a * (len - x)).sqrt());
            x += 0.5 * (vel + next) * dt;
            vel = next;
            t += dt;
        }
        let m = move_time_s(len, v, a);
        assert!(
            (m - t).abs() < 1e-3 * m.max(0.01),
            "{len} {v} {a}: {m} vs {t}"
        );
    }
}

#[test]
fn fixed_point_numbers() {
    assert_eq!(fmt_fixed(-0.00001, 4), "0");
    assert_eq!(fmt_fixed(1e-12, 4), "0");
    assert_eq!(fmt_fixed(1.5, 4), "1.5");
    assert_eq!(fmt_fixed(-2.0, 4), "-2");
    assert_eq!(fmt_fixed(123456789.123456, 5), "123456789.12346");
    assert!(!fmt_fixed(1e21, 4).contains('e'));
}

#[test]
#[ignore]
fn paper_estimate() {
    let field = bench_field(1, 30, 30, 1.016, 0.3);
    let tool = paper_tool();
    let t = std::time::Instant::now();
    let tp = no_progress(|p| drop_cutter(&field, &tool, &paper_path_params(), p)).unwrap();
    let t_dc = t.elapsed().as_secs_f64();
    for tol in [0.0005, 0.00254] {
        let mut gp = paper_gcode_params();
        gp.tolerance_mm = tol;
        let t = std::time::Instant::now();
        let mut out = Vec::new();
        let st = write_gcode(&tp.view(), &field, &tool, &gp, &paper_machine(), &mut out).unwrap();
        println!(
            "tol {tol} mm: drop-cutter {t_dc:.2} s, write {:.2} s, {} bytes; lines/pass {:?}, total {}; minutes/pass {:?}, total {:.1} min = {:.2} h; feed path {:.0} mm; pure-feed time {:.2} h",
            t.elapsed().as_secs_f64(),
            out.len(),
            st.lines_per_pass,
            st.lines_total,
            st.minutes_per_pass.iter().map(|m| (m * 10.0).round() / 10.0).collect::<Vec<_>>(),
            st.minutes_total,
            st.minutes_total / 60.0,
            st.path_length_mm,
            st.path_length_mm / gp.feed_mm_min / 60.0
        );
    }
}

/// The integer path gives `format!`'s bytes: random values at every scale, values on and
/// next to the ties of each decimal count, negatives and values rounding to zero.
#[test]
fn fmt_fixed_integer_path_matches_format() {
    use rand::Rng;
    let mut rng = Pcg64::seed_from_u64(14);
    let mut values: Vec<f64> = Vec::new();
    for _ in 0..200_000 {
        let scale = 10f64.powi(rng.gen_range(-7..9));
        values.push(rng.gen_range(-1.0..1.0) * scale);
    }
    for k in 0..20_000i64 {
        for d in 0..7 {
            // Halves at d decimals (ties, as binary floats near them) and their neighbours.
            let tie = (k as f64 + 0.5) / 10f64.powi(d);
            values.extend([tie, -tie, tie.next_up(), tie.next_down()]);
        }
    }
    values.extend([0.0, -0.0, 1e-12, -1e-12, 0.00005, -0.00005, 99999.99995]);
    for &v in &values {
        for d in 0..=6 {
            assert_eq!(
                fmt_fixed(v, d),
                fmt_fixed_exact(v, d),
                "fmt_fixed({v:e}, {d})"
            );
        }
    }
}

/// A toolpath not reduced yet is reduced line by line as it is written: the program is the
/// one written from the toolpath the drop-cutter reduced itself (both zig-zag and one-way
/// links), so reading lines one at a time changes no byte.
#[test]
fn an_unreduced_toolpath_writes_the_program_of_the_reduced_one() {
    for direction in [Direction::ZigZag, Direction::OneWay] {
        let (field, tool, full) = setup(direction);
        let gp = params(Dialect::Linuxcnc, GcodeUnits::Mm);
        let pp = PathParams {
            step_along_mm: 0.05,
            step_across_mm: 0.1,
            direction,
            ..PathParams::default()
        };
        let reduced = no_progress(|p| {
            crate::machining::drop_cutter_reduced(&field, &tool, &pp, gp.tolerance_mm, p)
        })
        .unwrap();
        assert!(reduced.view().point_count() * 2 < full.view().point_count());
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let sa = write_gcode(&full.view(), &field, &tool, &gp, &limits(), &mut a).unwrap();
        let sb = write_gcode(&reduced.view(), &field, &tool, &gp, &limits(), &mut b).unwrap();
        assert_eq!(sa, sb);
        assert!(a == b, "{direction:?}: the programs differ");
    }
}
