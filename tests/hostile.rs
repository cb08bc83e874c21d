//! Hostile input: a generated corpus of bad project files and bad images, a seeded mutation
//! test of the loader, and odd-but-valid images that must work.
//!
//! Every bad case must end in exit 2 with a message that names the key (and the file, where
//! one is involved), without a panic, and without writing an output or cache folder.

mod common;

use common::*;

/// One hostile case: how to make it from the spiral, and what the message must name.
struct Case {
    name: &'static str,
    /// (from, to) replacements in projects/spiral.toml; `to` may append text.
    edits: Vec<(&'static str, String)>,
    /// Files to write into the workspace (relative path, bytes).
    files: Vec<(&'static str, Vec<u8>)>,
    /// Substrings the diagnostic must contain.
    expect: Vec<&'static str>,
}

fn case(name: &'static str, from: &'static str, to: &str, expect: &[&'static str]) -> Case {
    Case {
        name,
        edits: vec![(from, to.to_string())],
        files: vec![],
        expect: expect.to_vec(),
    }
}

const FEED: &str = "feed = 228.6                  # 9 in/min";
const FACET_SIZE: &str = "facet_size = 1.016";
const FACETS: &str = "facets = [30, 30]";
const SEED: &str = "seed = 2009";
const LOBE: &str =
    "lobe_width_deg = 0.24         # σ of the half vector; the paper measured 0.02 rad FWHM of reflection (§4)";
const RADIUS: &str = "radius_deg = 36.0             # outer end, degrees of reflection angle";
const TARGET_SPIRAL: &str =
    "[targets.spiral]\nkind = \"spiral\"\nturns = 1.5\nradius_deg = 36.0             # outer end, degrees of reflection angle\ninner_radius_deg = 8.0\nwidth_deg = 2.0";

/// A spiral project whose target is the image at `path` (relative to the project file).
fn image_target(path: &str) -> (&'static str, String) {
    (
        TARGET_SPIRAL,
        format!("[targets.spiral]\nkind = \"image\"\npath = \"{path}\"\nmapping = \"parabolic-half\"\nextent_deg = 40.0"),
    )
}

fn image_case(
    name: &'static str,
    file: &'static str,
    bytes: Vec<u8>,
    expect: &[&'static str],
) -> Case {
    let rel: &'static str = Box::leak(format!("targets/{file}").into_boxed_str());
    Case {
        name,
        edits: vec![image_target(rel)],
        files: vec![(
            Box::leak(format!("projects/targets/{file}").into_boxed_str()),
            bytes,
        )],
        expect: expect.to_vec(),
    }
}

/// CRC-32 (IEEE) for building PNG chunks by hand.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn png(w: u32, h: u32, ct: png::ColorType, depth: png::BitDepth, palette: bool) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(ct);
        e.set_depth(depth);
        if palette {
            e.set_palette((0..=255u8).flat_map(|v| [v, v, v]).collect::<Vec<_>>());
        }
        let mut wr = e.write_header().unwrap();
        let samples = match ct {
            png::ColorType::Grayscale | png::ColorType::Indexed => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
        };
        let bps = if depth == png::BitDepth::Sixteen {
            2
        } else {
            1
        };
        let mut data = vec![0u8; (w * h) as usize * samples * bps];
        // A round highlight off the centre: mass in the upper right.
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x as f64 - 0.65 * w as f64, y as f64 - 0.35 * h as f64);
                let v = (-(dx * dx + dy * dy) / (0.01 * (w * w) as f64)).exp();
                let i = ((y * w + x) as usize) * samples * bps;
                for s in 0..samples {
                    let val = if samples == 2 && s == 1 { 1.0 } else { v };
                    if bps == 2 {
                        let u = (val * 65535.0) as u16;
                        data[i + 2 * s..i + 2 * s + 2].copy_from_slice(&u.to_be_bytes());
                    } else {
                        data[i + s] = (val * 255.0) as u8;
                    }
                }
            }
        }
        wr.write_image_data(&data).unwrap();
    }
    out
}

/// Rewrite the IHDR chunk (width, height, interlace) and fix its CRC.
fn patch_ihdr(
    mut bytes: Vec<u8>,
    w: Option<u32>,
    h: Option<u32>,
    interlace: Option<u8>,
) -> Vec<u8> {
    // Signature (8) + length (4) + "IHDR" (4): data starts at 16.
    if let Some(w) = w {
        bytes[16..20].copy_from_slice(&w.to_be_bytes());
    }
    if let Some(h) = h {
        bytes[20..24].copy_from_slice(&h.to_be_bytes());
    }
    if let Some(i) = interlace {
        bytes[28] = i;
    }
    let crc = crc32(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    bytes
}

fn corpus() -> Vec<Case> {
    use png::{BitDepth as D, ColorType as C};
    let gray = || png(16, 16, C::Grayscale, D::Eight, false);
    let mut v = vec![
        // Syntax.
        case(
            "unclosed-array",
            FACETS,
            "facets = [30, 30",
            &["TOML syntax"],
        ),
        case(
            "unclosed-string",
            "name = \"spiral\"\nunits",
            "name = \"spiral\nunits",
            &["TOML syntax"],
        ),
        case(
            "duplicate-key",
            FEED,
            &format!("{FEED}\nfeed = 300.0"),
            &["TOML syntax"],
        ),
        case(
            "duplicate-table",
            "[machine]",
            "[design.simulation]\n[machine]",
            &["TOML syntax"],
        ),
        case(
            "bare-garbage",
            "[machine]",
            "@@@ !!\n[machine]",
            &["TOML syntax"],
        ),
        case(
            "seed-beyond-i64",
            SEED,
            "seed = 99999999999999999999",
            &["TOML syntax"],
        ),
        // Types.
        case("feed-string", FEED, "feed = \"fast\"", &["machine.feed"]),
        case(
            "facets-string",
            FACETS,
            "facets = \"30x30\"",
            &["tile[0].facets"],
        ),
        case("seed-float", SEED, "seed = 1.5", &["tile[0].seed"]),
        case(
            "passes-number",
            "passes = \"both\"",
            "passes = 3",
            &["machine.passes"],
        ),
        case(
            "tool-array",
            "tool = \"dremel-125\"",
            "tool = [1, 2]",
            &["machine.tool"],
        ),
        case(
            "units-unknown",
            "units = \"inch\"",
            "units = \"furlong\"",
            &["machine.units"],
        ),
        case(
            "coolant-string",
            "coolant = true",
            "coolant = \"yes\"",
            &["machine.coolant"],
        ),
        // Ranges.
        case("feed-negative", FEED, "feed = -1.0", &["machine.feed"]),
        case("feed-zero", FEED, "feed = 0.0", &["machine.feed"]),
        case(
            "slope-limit-high",
            "slope_limit_deg = 65.0",
            "slope_limit_deg = 100.0",
            &["design.slope_limit_deg"],
        ),
        case("grid-small", "grid = 256", "grid = 5", &["design.grid"]),
        case(
            "facets-one",
            FACETS,
            "facets = [1, 30]",
            &["tile[0].facets[0]"],
        ),
        case(
            "step-zero",
            "step_along = 0.0254",
            "step_along = 0.0",
            &["machine.step_along"],
        ),
        case(
            "lobe-negative",
            LOBE,
            "lobe_width_deg = -1.0",
            &["materials.aluminium.lobe_width_deg"],
        ),
        case(
            "tolerance-huge",
            "tolerance = 0.00254",
            "tolerance = 2.0",
            &["machine.tolerance"],
        ),
        case(
            "envelope-zero",
            "envelope = [228.6, 146.05, 152.4]",
            "envelope = [0.0, 146.05, 152.4]",
            &["machine.envelope[0]"],
        ),
        case(
            "roughness-high",
            "roughness = 0.15",
            "roughness = 3.0",
            &["materials.aluminium.roughness"],
        ),
        // NaN and infinities (the schema cannot see these).
        case(
            "facet-size-nan",
            FACET_SIZE,
            "facet_size = nan",
            &["defaults.facet_size", "finite"],
        ),
        case(
            "facet-size-inf",
            FACET_SIZE,
            "facet_size = inf",
            &["defaults.facet_size", "finite"],
        ),
        case("feed-nan", FEED, "feed = nan", &["machine.feed", "finite"]),
        case(
            "feed-neg-inf",
            FEED,
            "feed = -inf",
            &["machine.feed", "finite"],
        ),
        case(
            "lobe-nan",
            LOBE,
            "lobe_width_deg = nan",
            &["materials.aluminium.lobe_width_deg", "finite"],
        ),
        case(
            "envelope-nan",
            "envelope = [228.6, 146.05, 152.4]",
            "envelope = [228.6, nan, 152.4]",
            &["machine.envelope[1]", "finite"],
        ),
        case(
            "radius-inf",
            RADIUS,
            "radius_deg = +inf",
            &["targets.spiral.radius_deg", "finite"],
        ),
        case(
            "ior-nan",
            "ior = [1.2, 7.0]",
            "ior = [nan, 7.0]",
            &["materials.aluminium.ior[0]", "finite"],
        ),
        case(
            "stock-inf",
            "stock = { thickness = 6.35 }",
            "stock = { thickness = inf }",
            &["machine.stock.thickness", "finite"],
        ),
        case(
            "tool-angle-nan",
            "included_angle_deg = 38.0",
            "included_angle_deg = nan",
            &["tools.dremel-125.included_angle_deg", "finite"],
        ),
        case(
            "light-nan",
            "seed = 1\n",
            "seed = 1\nlight_deg = [0.0, nan]\n",
            &["design.simulation.light_deg[1]", "finite"],
        ),
        case(
            "t-start-nan",
            SEED,
            "seed = 2009\narrangement = { t_start = nan }",
            &["tile[0].arrangement.t_start", "finite"],
        ),
        // Huge counts, bounded before anything is allocated.
        case(
            "raster-too-large",
            FACETS,
            "facets = [1000, 1000]",
            &["machine.step_along", "tool positions"],
        ),
        case(
            "facets-overflow-u32",
            FACETS,
            "facets = [4294967296, 30]",
            &["tile[0].facets"],
        ),
        case(
            "facets-huge",
            FACETS,
            "facets = [100000, 30]",
            &["tile[0].facets[0]"],
        ),
        case(
            "rays-huge",
            "rays = 200000",
            "rays = 1000000000000",
            &["design.simulation.rays"],
        ),
        case(
            "grid-huge",
            "grid = 256",
            "grid = 1000000",
            &["design.grid"],
        ),
        case(
            "repeat-huge",
            SEED,
            "seed = 2009\nrepeat = [1000, 1000]",
            &["tile[0].repeat"],
        ),
        case(
            "restarts-huge",
            SEED,
            "seed = 2009\narrangement = { restarts = 100000 }",
            &["tile[0].arrangement.restarts"],
        ),
        // Unknown keys.
        case(
            "unknown-machine-key",
            FEED,
            "feeed = 228.6",
            &["machine.feeed"],
        ),
        case(
            "unknown-section",
            "[machine]",
            "[machinery]\nx = 1\n[machine]",
            &["machinery"],
        ),
        case("unknown-tile-key", SEED, "sed = 2009", &["tile[0].sed"]),
        case(
            "unknown-tool-key",
            "included_angle_deg = 38.0",
            "included_angle_deg = 38.0\nangle = 3",
            &["tools.dremel-125.angle"],
        ),
        case(
            "unknown-simulation-key",
            "rays = 200000",
            "rayz = 200000",
            &["design.simulation.rayz"],
        ),
        // Bad references.
        case(
            "target-missing",
            "target = \"spiral\"\nfacets",
            "target = \"nope\"\nfacets",
            &["tile[0].target", "nope"],
        ),
        case(
            "material-missing",
            "material = \"aluminium\"",
            "material = \"unobtainium\"",
            &["defaults.material"],
        ),
        case(
            "tool-missing",
            "tool = \"dremel-125\"",
            "tool = \"nope\"",
            &["machine.tool"],
        ),
        case(
            "defaults-name",
            "[defaults]",
            "[defaults]\nname = \"x\"",
            &["defaults.name"],
        ),
        case(
            "two-tiles-one-name",
            "seed = 2009",
            "seed = 2009\n\n[[tile]]\nname = \"spiral\"\ntarget = \"spiral\"",
            &["tile[1].name"],
        ),
        // Confinement: files outside the project folder, and folders a build may not write.
        Case {
            name: "path-absolute",
            edits: vec![image_target("/etc/passwd")],
            files: vec![],
            expect: vec!["targets.spiral.path", "/etc/passwd", "outside"],
        },
        Case {
            name: "path-dotdot",
            edits: vec![image_target("../../../../etc/passwd")],
            files: vec![],
            expect: vec!["targets.spiral.path", "etc/passwd", "outside"],
        },
        Case {
            name: "path-missing",
            edits: vec![image_target("targets/none.png")],
            files: vec![],
            expect: vec!["targets.spiral.path", "targets/none.png", "does not exist"],
        },
        Case {
            name: "path-directory",
            edits: vec![image_target("targets")],
            files: vec![],
            expect: vec!["targets.spiral.path", "not a regular file"],
        },
        Case {
            name: "path-sibling",
            edits: vec![image_target("../outside.png")],
            files: vec![("outside.png", gray())],
            expect: vec!["targets.spiral.path", "outside.png", "outside"],
        },
        case(
            "output-project-folder",
            "units = \"mm\"",
            "units = \"mm\"\noutput = \".\"",
            &["project.output", "project's own folder"],
        ),
        case(
            "output-parent",
            "units = \"mm\"",
            "units = \"mm\"\noutput = \"..\"",
            &["project.output", "ancestor"],
        ),
        case(
            "output-root",
            "units = \"mm\"",
            "units = \"mm\"\noutput = \"/\"",
            &["project.output"],
        ),
        // Broken, huge or odd images.
        image_case(
            "image-not-png",
            "a.png",
            b"GIF89a not a png at all".to_vec(),
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-empty",
            "a.png",
            Vec::new(),
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-truncated",
            "a.png",
            gray()[..40].to_vec(),
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-huge-header",
            "a.png",
            patch_ihdr(
                png(4, 4, C::Grayscale, D::Eight, false),
                Some(100_000),
                Some(100_000),
                None,
            ),
            &["targets.spiral.path", "targets/a.png", "100000"],
        ),
        image_case(
            "image-wide-header",
            "a.png",
            patch_ihdr(
                png(4, 4, C::Grayscale, D::Eight, false),
                Some(1 << 30),
                Some(1),
                None,
            ),
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-bad-crc",
            "a.png",
            {
                let mut b = gray();
                b[30] ^= 0xff;
                b
            },
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-bad-ihdr",
            "a.png",
            patch_ihdr(gray(), None, None, Some(7)),
            &["targets.spiral.path", "targets/a.png"],
        ),
        image_case(
            "image-zero-bytes",
            "a.png",
            vec![0u8; 64],
            &["targets.spiral.path", "targets/a.png"],
        ),
    ];
    // A symlink that points outside the project folder (made in `run_case`).
    v.push(Case {
        name: "path-symlink-out",
        edits: vec![image_target("targets/link.png")],
        files: vec![("outside.png", gray())],
        expect: vec!["targets.spiral.path", "targets/link.png", "outside"],
    });
    // Measured data that is not a MERL file.
    for (name, bytes) in [
        ("merl-short", vec![1u8, 2, 3]),
        (
            "merl-bad-dims",
            [0i32, 90, 180]
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .collect::<Vec<_>>(),
        ),
        (
            "merl-wrong-size",
            [90i32, 90, 180]
                .iter()
                .flat_map(|d| d.to_le_bytes())
                .chain([0u8; 64])
                .collect::<Vec<_>>(),
        ),
    ] {
        v.push(Case {
            name,
            edits: vec![(
                TARGET_SPIRAL,
                "[targets.spiral]\nkind = \"measured\"\npath = \"targets/m.binary\"".to_string(),
            )],
            files: vec![("projects/targets/m.binary", bytes)],
            expect: vec!["targets.spiral.path", "targets/m.binary"],
        });
    }
    v
}

fn run_case(c: &Case) {
    let ws = Workspace::new();
    let project = ws.copy_example("spiral");
    for (rel, bytes) in &c.files {
        let p = ws.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, bytes).unwrap();
    }
    if c.name == "path-symlink-out" {
        std::os::unix::fs::symlink(
            ws.path().join("outside.png"),
            ws.path().join("projects/targets/link.png"),
        )
        .unwrap();
    }
    for (from, to) in &c.edits {
        edit(&project, from, to);
    }
    let out = glint()
        .arg("build")
        .arg(&project)
        .output()
        .expect("run glint");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let name = c.name;
    assert!(!stderr.contains("panicked"), "{name}: panic\n{stderr}");
    assert_eq!(
        out.status.code(),
        Some(2),
        "{name}: expected exit 2\n{stderr}"
    );
    assert!(
        stderr.contains("spiral.toml"),
        "{name}: the project file is not named\n{stderr}"
    );
    for e in &c.expect {
        assert!(
            stderr.contains(e),
            "{name}: message does not name `{e}`\n{stderr}"
        );
    }
    for dir in ["out", "cache"] {
        assert!(
            !ws.path().join(dir).exists(),
            "{name}: `{dir}/` was written"
        );
    }
}

#[test]
fn hostile_project_files_exit_2_naming_key_and_file_and_write_nothing() {
    let cases = corpus();
    assert!(cases.len() >= 60, "the corpus has {} cases", cases.len());
    let mut names = std::collections::BTreeSet::new();
    for c in &cases {
        assert!(names.insert(c.name), "duplicate case name {}", c.name);
        run_case(c);
    }
}

/// 16-bit, palette, interlaced and gray+alpha PNGs are valid targets and must build.
#[test]
fn odd_but_valid_images_build() {
    use png::{BitDepth as D, ColorType as C};
    let images = [
        ("gray16.png", png(24, 24, C::Grayscale, D::Sixteen, false)),
        ("palette.png", png(24, 24, C::Indexed, D::Eight, true)),
        (
            "gray-alpha.png",
            png(24, 24, C::GrayscaleAlpha, D::Eight, false),
        ),
        ("rgba16.png", png(24, 24, C::Rgba, D::Sixteen, false)),
        ("interlaced.png", interlaced_png()),
    ];
    for (file, bytes) in images {
        let ws = Workspace::new();
        let text = small_project("odd").replace(
            TARGET_SPIRAL,
            &format!(
                "[targets.spiral]\nkind = \"image\"\npath = \"targets/{file}\"\nextent_deg = 40.0"
            ),
        );
        assert!(
            text.contains(&format!("targets/{file}")),
            "the target was not replaced"
        );
        let project = ws.write("projects/odd.toml", &text);
        ws.write("projects/targets/.keep", "");
        std::fs::write(ws.path().join("projects/targets").join(file), &bytes).unwrap();
        let out = glint().arg("build").arg(&project).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(0), "{file}: {stderr}");
        let report: serde_json::Value = serde_json::from_slice(
            &std::fs::read(ws.out("odd").join("spiral/report.json")).unwrap(),
        )
        .unwrap();
        // The painted highlight is upper right of centre: a real decode puts mass there.
        let before = &report["recenter"]["mean_slope_before"];
        assert!(
            before[0].as_f64().unwrap().abs() > 1e-3,
            "{file}: no off-centre mass: {before}"
        );
    }
}

/// An Adam7-interlaced 8-bit grayscale PNG, written by hand (the encoder writes none).
fn interlaced_png() -> Vec<u8> {
    let (w, h) = (24u32, 24u32);
    let v = |x: u32, y: u32| -> u8 {
        let (dx, dy) = (x as f64 - 15.6, y as f64 - 8.4);
        ((-(dx * dx + dy * dy) / 5.76).exp() * 255.0) as u8
    };
    // Adam7 passes: (x0, y0, dx, dy).
    let passes = [
        (0, 0, 8, 8),
        (4, 0, 8, 8),
        (0, 4, 4, 8),
        (2, 0, 4, 4),
        (0, 2, 2, 4),
        (1, 0, 2, 2),
        (0, 1, 1, 2),
    ];
    let mut raw = Vec::new();
    for (x0, y0, dx, dy) in passes {
        let cols: Vec<u32> = (x0..w).step_by(dx).collect();
        if cols.is_empty() {
            continue;
        }
        for y in (y0..h).step_by(dy) {
            raw.push(0u8); // filter: none
            raw.extend(cols.iter().map(|&x| v(x, y)));
        }
    }
    // zlib stream of stored blocks (no compression crate needed).
    let mut z = vec![0x78, 0x01];
    for (i, chunk) in raw.chunks(65535).enumerate() {
        let last = (i + 1) * 65535 >= raw.len();
        z.push(last as u8);
        z.extend((chunk.len() as u16).to_le_bytes());
        z.extend((!(chunk.len() as u16)).to_le_bytes());
        z.extend(chunk);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        b = (b + a) % 65521;
    }
    z.extend(((b << 16) | a).to_be_bytes());
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let mut chunk = |kind: &[u8], data: &[u8]| {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend(data);
        out.extend(&body);
        out.extend(crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend(w.to_be_bytes());
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 1]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &z);
    chunk(b"IEND", &[]);
    out
}

/// Seeded mutation test: random byte and token mutations of every example never make the
/// loader panic (they may load, or fail with diagnostics).
#[test]
fn random_mutations_of_every_example_never_panic_the_loader() {
    use rand::{Rng, SeedableRng};
    const PER_EXAMPLE: usize = 5000;
    let tokens = [
        "nan",
        "inf",
        "-inf",
        "[",
        "]",
        "{",
        "}",
        "=",
        "\"",
        "'''",
        "0",
        "-1",
        "1e308",
        "99999999999999999999",
        "[[tile]]",
        "[machine]",
        ".",
        ",",
        "\n",
        "#",
        "true",
        "\u{0}",
        "ü",
        "\\u0000",
        "1979-05-27",
    ];
    let examples: Vec<_> = std::fs::read_dir(repo().join("projects"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    assert!(examples.len() >= 5);
    // Examples in parallel (one seeded generator each), so the result does not depend on
    // the thread count.
    use rayon::prelude::*;
    let loaded: usize = examples
        .par_iter()
        .enumerate()
        .map(|(k, path)| {
            let mut rng = rand_pcg::Pcg64::seed_from_u64(13 + k as u64);
            let text = std::fs::read(path).unwrap();
            let mut loaded = 0;
            for i in 0..PER_EXAMPLE {
                let mut bytes = text.clone();
                for _ in 0..rng.gen_range(1..4) {
                    let at = rng.gen_range(0..bytes.len());
                    match rng.gen_range(0..4) {
                        0 => bytes[at] = rng.gen(),
                        1 => {
                            bytes.remove(at);
                        }
                        2 => {
                            let t = tokens[rng.gen_range(0..tokens.len())];
                            bytes.splice(at..at, t.bytes());
                        }
                        _ => {
                            // Replace a few bytes with a hostile token.
                            let end = (at + rng.gen_range(1..8)).min(bytes.len());
                            let t = tokens[rng.gen_range(0..tokens.len())];
                            bytes.splice(at..end, t.bytes());
                        }
                    }
                }
                let source = String::from_utf8_lossy(&bytes).to_string();
                let r = std::panic::catch_unwind(|| glint::project::load_str(path, source.clone()));
                match r {
                    Ok(Ok(_)) => loaded += 1,
                    Ok(Err(e)) => assert!(!e.0.is_empty(), "an error with no diagnostic"),
                    Err(_) => panic!(
                        "mutation {i} of {} panicked the loader:\n{source}",
                        path.display()
                    ),
                }
            }
            loaded
        })
        .sum();
    // Some mutations hit comments and must still load: the test exercises both paths.
    assert!(loaded > 0);
}
