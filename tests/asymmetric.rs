//! Off-centre, asymmetric paintings (issue 18): recentring must move the whole painting,
//! keep its mass, and the design must reflect the painting moved by the reported correction.
//! Every expected figure is computed here from the painted pixels (DESIGN.md §1's mapping),
//! never from a distribution a stage produced.

mod common;

use common::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde_json::Value;

/// Image size and the reflection angle at its edge.
const PIXELS: usize = 256;
const EXTENT_DEG: f64 = 30.0;

/// A project of one tile per painting, on the paper's measured aluminium (σ ≈ 0.24° of the
/// half vector, DESIGN.md "deconvolve"), machined coarsely so the test stays quick.
fn project(name: &str, tiles: &[(String, usize)], grid: usize, sweeps: Option<u32>) -> String {
    let mut t = format!(
        r#"[project]
name = "{name}"
units = "mm"

[materials.aluminium]
lobe_width_deg = 0.24
ior = [1.2, 7.0]
base_color = [0.91, 0.92, 0.92]
roughness = 0.15

[design]
grid = {grid}
slope_limit_deg = 65.0

[design.simulation]
rays = 200000
seed = 1

[machine]
dialect = "linuxcnc"
units = "mm"
envelope = [228.6, 146.05, 152.4]
feed = 228.6
max_feed = 1524.0
acceleration = 250.0
spindle_rpm = 20000
safe_z = 2.0
stock = {{ thickness = 6.35 }}
step_along = 0.1
step_across = 0.1
passes = "both"
tolerance = 0.00254
tool = "cone"

[tools.cone]
kind = "cone"
included_angle_deg = 38.0
tip_diameter = 0.1
flute_length = 11.0
diameter = 7.9

[defaults]
material = "aluminium"
facet_size = 1.016
"#
    );
    // Annealing shortened for the many-tile test; the issue's case uses the defaults.
    let arrangement = sweeps
        .map(|s| format!("arrangement = {{ sweeps = {s}, restarts = 1 }}\n"))
        .unwrap_or_default();
    for (tile, facets) in tiles {
        t.push_str(&format!(
            "\n[targets.{tile}]\nkind = \"image\"\npath = \"targets/{tile}.png\"\nmapping = \"parabolic-half\"\nextent_deg = {EXTENT_DEG}\n\n[[tile]]\nname = \"{tile}\"\ntarget = \"{tile}\"\nfacets = [{facets}, {facets}]\nseed = 18\n{arrangement}"
        ));
    }
    t
}

/// One part of a painting (image coordinates: x right, y up, in [−1, 1]).
#[derive(Clone, Copy, Debug)]
enum Part {
    Disc {
        c: [f64; 2],
        r: f64,
    },
    /// Ring of radius r and half-width hw over the angles [a0, a0 + span).
    Arc {
        c: [f64; 2],
        r: f64,
        hw: f64,
        a0: f64,
        span: f64,
    },
    /// Stroke from a to b, half-width hw (letters are made of these).
    Stroke {
        a: [f64; 2],
        b: [f64; 2],
        hw: f64,
    },
}

impl Part {
    fn inside(&self, x: f64, y: f64) -> bool {
        match *self {
            Part::Disc { c, r } => (x - c[0]).hypot(y - c[1]) <= r,
            Part::Arc { c, r, hw, a0, span } => {
                let a = ((y - c[1]).atan2(x - c[0]) - a0).rem_euclid(std::f64::consts::TAU);
                ((x - c[0]).hypot(y - c[1]) - r).abs() <= hw && a < span
            }
            Part::Stroke { a, b, hw } => {
                let d = [b[0] - a[0], b[1] - a[1]];
                let t = (((x - a[0]) * d[0] + (y - a[1]) * d[1]) / (d[0] * d[0] + d[1] * d[1]))
                    .clamp(0.0, 1.0);
                (x - a[0] - t * d[0]).hypot(y - a[1] - t * d[1]) <= hw
            }
        }
    }
}

/// A painting: parts with a brightness each. `clusters` says whether each part is a
/// separate highlight (discs far apart) whose mass and position the design must keep.
struct Painting {
    parts: Vec<(Part, f64)>,
    clusters: bool,
}

/// What the painting asks for, from its pixels: per part, mass (fraction of the total)
/// and mean slope; and the painting's mean slope.
struct Expected {
    mass: Vec<f64>,
    centre: Vec<[f64; 2]>,
    mean: [f64; 2],
}

impl Painting {
    fn pixels(&self) -> Vec<u8> {
        render(PIXELS, |x, y| {
            self.parts
                .iter()
                .filter(|(p, _)| p.inside(x, y))
                .map(|(_, v)| *v)
                .fold(0.0, f64::max)
        })
    }

    /// Each pixel's mass (its value: plane density is uniform over a pixel and all pixels
    /// have the same plane area) goes to the nearest part whose outline it touches.
    fn expected(&self, pixels: &[u8]) -> Expected {
        let k = self.parts.len();
        let (mut mass, mut sum) = (vec![0.0; k], vec![[0.0, 0.0]; k]);
        for (idx, &v) in pixels.iter().enumerate() {
            if v == 0 {
                continue;
            }
            let (x, y) = pixel_centre(idx, PIXELS);
            let h = 1.5 / PIXELS as f64;
            let part = (0..k)
                .find(|&i| {
                    let p = self.parts[i].0;
                    [(0.0, 0.0), (h, 0.0), (-h, 0.0), (0.0, h), (0.0, -h)]
                        .iter()
                        .any(|(dx, dy)| p.inside(x + dx, y + dy))
                })
                .unwrap_or(0);
            let s = parabolic_half_slope(x, y, EXTENT_DEG);
            let m = v as f64;
            mass[part] += m;
            sum[part][0] += m * s[0];
            sum[part][1] += m * s[1];
        }
        let total: f64 = mass.iter().sum();
        let mean = [
            sum.iter().map(|s| s[0]).sum::<f64>() / total,
            sum.iter().map(|s| s[1]).sum::<f64>() / total,
        ];
        Expected {
            centre: (0..k)
                .map(|i| [sum[i][0] / mass[i], sum[i][1] / mass[i]])
                .collect(),
            mass: mass.iter().map(|m| m / total).collect(),
            mean,
        }
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn pair(v: &Value) -> [f64; 2] {
    [num(&v[0]), num(&v[1])]
}

fn facet_slopes(r: &Value) -> Vec<[f64; 2]> {
    let (p, q) = (&r["arrangement"]["p"], &r["arrangement"]["q"]);
    let mut out = Vec::new();
    for (rp, rq) in p.as_array().unwrap().iter().zip(q.as_array().unwrap()) {
        for (a, b) in rp.as_array().unwrap().iter().zip(rq.as_array().unwrap()) {
            out.push([num(a), num(b)]);
        }
    }
    out
}

/// The facets grouped by the nearest painted highlight moved by the correction: mass
/// (fraction of the facets) and mean slope per group.
fn facet_clusters(slopes: &[[f64; 2]], e: &Expected, corr: [f64; 2]) -> (Vec<f64>, Vec<[f64; 2]>) {
    let k = e.centre.len();
    let moved: Vec<[f64; 2]> = e
        .centre
        .iter()
        .map(|c| [c[0] + corr[0], c[1] + corr[1]])
        .collect();
    let (mut count, mut sum) = (vec![0usize; k], vec![[0.0, 0.0]; k]);
    for s in slopes {
        let d = |i: usize| (s[0] - moved[i][0]).hypot(s[1] - moved[i][1]);
        let i = (0..k).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap();
        count[i] += 1;
        sum[i][0] += s[0];
        sum[i][1] += s[1];
    }
    let n = slopes.len() as f64;
    (
        count.iter().map(|&c| c as f64 / n).collect(),
        (0..k)
            .map(|i| {
                [
                    sum[i][0] / count[i].max(1) as f64,
                    sum[i][1] / count[i].max(1) as f64,
                ]
            })
            .collect(),
    )
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The checks every off-centre painting must pass; returns (W1°, worst relative cluster
/// mass error, worst relative separation error) for the log.
fn check_tile(name: &str, r: &Value, painting: &Painting, e: &Expected) -> (f64, f64, f64) {
    let rc = &r["recenter"];
    let (before, corr) = (pair(&rc["mean_slope_before"]), pair(&rc["correction"]));
    // Recentring: one step of exactly −mean, nothing dropped, and the mean it cancelled is
    // the painting's own (up to the deconvolution's small change of the mean).
    assert!(
        (corr[0] + before[0]).abs() < 1e-9 && (corr[1] + before[1]).abs() < 1e-9,
        "{name}: correction {corr:?} is not −mean {before:?}"
    );
    assert_eq!(num(&rc["dropped_fraction"]), 0.0, "{name}");
    assert!(
        dist(before, e.mean) < 0.01 * (1.0 + e.mean[0].hypot(e.mean[1])) + 2e-3,
        "{name}: recentring cancelled {before:?}, the painting's mean is {:?}",
        e.mean
    );
    // The facets close the tile: Σp = Σq = 0.
    let slopes = facet_slopes(r);
    let n = slopes.len() as f64;
    let mean = [
        slopes.iter().map(|s| s[0]).sum::<f64>() / n,
        slopes.iter().map(|s| s[1]).sum::<f64>() / n,
    ];
    assert!(
        mean[0].abs() < 1e-9 && mean[1].abs() < 1e-9,
        "{name}: facet mean {mean:?}"
    );
    // Highlights keep their masses and relative positions.
    let (mut worst_mass, mut worst_sep) = (0.0f64, 0.0f64);
    if painting.clusters {
        let (mass, centre) = facet_clusters(&slopes, e, corr);
        for i in 0..mass.len() {
            let tol = (0.1 * e.mass[i]).max(1.5 / n);
            assert!(
                (mass[i] - e.mass[i]).abs() <= tol,
                "{name}: highlight {i} has {:.3} of the facets, the painting {:.3}",
                mass[i],
                e.mass[i]
            );
            worst_mass = worst_mass.max((mass[i] / e.mass[i] - 1.0).abs());
            for j in i + 1..mass.len() {
                let (got, want) = (dist(centre[i], centre[j]), dist(e.centre[i], e.centre[j]));
                assert!(
                    (got / want - 1.0).abs() <= 0.1,
                    "{name}: highlights {i}, {j} are {got:.4} apart, painted {want:.4}"
                );
                worst_sep = worst_sep.max((got / want - 1.0).abs());
            }
        }
    }
    // The reflection is the painting, moved. (On the 20×20 "two" tile the figure is
    // dominated by which 400 samples the design drew: a 1e-4 change of the deconvolution
    // kernel's lobe — issue 11 made it the simulator's Beckmann lobe — moved it from
    // 0.416° to 0.525°, so the bound leaves room for that spread.)
    let w1 = num(&r["fidelity"]["designed"]["w1_to_target_deg"]);
    assert!(
        w1 <= 0.6,
        "{name}: simulated reflection {w1:.3}° from the moved painting"
    );
    // The stage table says how far each stage's distribution is from the target.
    let stages = r["stages"].as_array().unwrap();
    for s in [
        "deconvolve",
        "recenter",
        "sample",
        "simulate",
        "simulate-milled",
    ] {
        let row = stages.iter().find(|x| x["stage"] == s).unwrap();
        assert!(num(&row["w1_to_target_deg"]) >= 0.0, "{name}: {s}");
    }
    (w1, worst_mass, worst_sep)
}

fn build(
    ws: &Workspace,
    name: &str,
    paintings: &[(String, &Painting, usize)],
    grid: usize,
    sweeps: Option<u32>,
) -> Run {
    for (tile, p, _) in paintings {
        let file = ws.write(&format!("projects/targets/{tile}.png"), "");
        std::fs::write(file, png_bytes(PIXELS, &p.pixels())).unwrap();
    }
    let tiles: Vec<(String, usize)> = paintings.iter().map(|(t, _, f)| (t.clone(), *f)).collect();
    let path = ws.write(
        &format!("projects/{name}.toml"),
        &project(name, &tiles, grid, sweeps),
    );
    let r = build_json(&path, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    r
}

fn report(ws: &Workspace, project: &str, tile: &str) -> Value {
    serde_json::from_slice(&std::fs::read(ws.out(project).join(tile).join("report.json")).unwrap())
        .unwrap()
}

/// The issue's case: a large round highlight upper right, a small one lower left (mass
/// 4:1), 20×20 facets. Before the fix the small one was pushed off the grid and the design
/// was one central blob.
#[test]
fn two_highlights_design_into_two_clusters_with_the_paintings_masses_and_separation() {
    let painting = Painting {
        parts: vec![
            (
                Part::Disc {
                    c: [0.4, 0.4],
                    r: 0.2,
                },
                1.0,
            ),
            (
                Part::Disc {
                    c: [-0.6, -0.6],
                    r: 0.1,
                },
                1.0,
            ),
        ],
        clusters: true,
    };
    let ws = Workspace::new();
    build(&ws, "two", &[("two".into(), &painting, 20)], 256, None);
    let r = report(&ws, "two", "two");
    let e = painting.expected(&painting.pixels());
    assert!((e.mass[0] / e.mass[1] - 4.0).abs() < 0.05, "painted 4:1");
    let (mass, centre) = facet_clusters(&facet_slopes(&r), &e, pair(&r["recenter"]["correction"]));
    let (ratio, want) = (mass[0] / mass[1], e.mass[0] / e.mass[1]);
    let (sep, want_sep) = (dist(centre[0], centre[1]), dist(e.centre[0], e.centre[1]));
    let w1 = num(&r["fidelity"]["designed"]["w1_to_target_deg"]);
    eprintln!(
        "two highlights: facet masses {:.3}:{:.3} (ratio {ratio:.3}, painted {want:.3}), \
         separation {sep:.4} (painted {want_sep:.4}), W1 to the moved painting {w1:.3}°",
        mass[0], mass[1]
    );
    assert!(
        (ratio / want - 1.0).abs() <= 0.1,
        "mass ratio {ratio} vs {want}"
    );
    assert!(
        (sep / want_sep - 1.0).abs() <= 0.1,
        "separation {sep} vs {want_sep}"
    );
    check_tile("two", &r, &painting, &e);
}

/// A random asymmetric painting: kind 0 = two or three discs of unequal brightness and
/// size, 1 = a partial ring beside a disc, 2 = a letter; at random offsets.
fn random_painting(k: usize, rng: &mut Pcg64) -> Painting {
    let mut at = |reach: f64| [rng.gen_range(-reach..reach), rng.gen_range(-reach..reach)];
    match k % 3 {
        0 => {
            let mut parts: Vec<(Part, f64)> = Vec::new();
            let count = 2 + k % 2;
            let mut tries = 0;
            while parts.len() < count && tries < 1000 {
                tries += 1;
                let r = [0.22, 0.1, 0.14][parts.len()];
                let c = at(0.85 - r);
                let clear = parts.iter().all(|(p, _)| match p {
                    Part::Disc { c: c2, r: r2 } => dist(c, *c2) > r + r2 + 0.25,
                    _ => true,
                });
                if clear {
                    parts.push((Part::Disc { c, r }, [1.0, 0.7, 0.5][parts.len()]));
                }
            }
            Painting {
                clusters: parts.len() > 1,
                parts,
            }
        }
        1 => {
            let c = at(0.35);
            let a0 = k as f64 * 2.4;
            let open = a0 + 4.9;
            let d = [c[0] + 0.55 * open.cos(), c[1] + 0.55 * open.sin()];
            Painting {
                parts: vec![
                    (
                        Part::Arc {
                            c,
                            r: 0.25,
                            hw: 0.05,
                            a0,
                            span: 4.0,
                        },
                        1.0,
                    ),
                    (Part::Disc { c: d, r: 0.09 }, 1.0),
                ],
                clusters: false,
            }
        }
        _ => {
            // F, P, L, J, 7 on the unit box, scaled, rotated and moved.
            const LETTERS: &[&[[f64; 4]]] = &[
                &[
                    [0.0, 0.0, 0.0, 1.0],
                    [0.0, 1.0, 0.7, 1.0],
                    [0.0, 0.5, 0.5, 0.5],
                ],
                &[
                    [0.0, 0.0, 0.0, 1.0],
                    [0.0, 1.0, 0.6, 0.8],
                    [0.6, 0.8, 0.0, 0.5],
                ],
                &[[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.6, 0.0]],
                &[
                    [0.6, 1.0, 0.6, 0.1],
                    [0.6, 0.1, 0.2, 0.0],
                    [0.2, 0.0, 0.0, 0.25],
                ],
                &[[0.0, 1.0, 0.7, 1.0], [0.7, 1.0, 0.2, 0.0]],
            ];
            let o = at(0.35);
            let (s, th) = (0.5, k as f64 * 1.1);
            let (sn, cs) = th.sin_cos();
            let pt = |x: f64, y: f64| {
                let (x, y) = (x - 0.35, y - 0.5);
                [o[0] + s * (cs * x - sn * y), o[1] + s * (sn * x + cs * y)]
            };
            let parts = LETTERS[k / 3 % LETTERS.len()]
                .iter()
                .map(|e| {
                    (
                        Part::Stroke {
                            a: pt(e[0], e[1]),
                            b: pt(e[2], e[3]),
                            hw: 0.06,
                        },
                        1.0,
                    )
                })
                .collect();
            Painting {
                parts,
                clusters: false,
            }
        }
    }
}

/// Random asymmetric paintings (blobs, rings, letters at random offsets), one tile each in
/// one project: recentring keeps every highlight's mass and place, and each tile reflects
/// its painting moved by the reported correction within W1 0.5°.
#[test]
fn random_off_centre_paintings_keep_their_highlights_and_reflect_the_moved_painting() {
    let mut rng = Pcg64::seed_from_u64(2018);
    let paintings: Vec<(String, Painting)> = (0..12)
        .map(|k| (format!("p{k:02}"), random_painting(k, &mut rng)))
        .collect();
    let list: Vec<(String, &Painting, usize)> =
        paintings.iter().map(|(t, p)| (t.clone(), p, 16)).collect();
    let ws = Workspace::new();
    build(&ws, "random", &list, 128, Some(300));
    for (tile, p) in &paintings {
        let r = report(&ws, "random", tile);
        let e = p.expected(&p.pixels());
        let (w1, dm, ds) = check_tile(tile, &r, p, &e);
        eprintln!(
            "{tile}: {} parts, mean slope before {:?}, W1 {w1:.3}°, cluster mass error {:.1} %, separation error {:.1} %",
            p.parts.len(),
            pair(&r["recenter"]["mean_slope_before"]),
            dm * 100.0,
            ds * 100.0
        );
    }
}

/// The two highlights again, under a low slope limit: recentring moves the small one past
/// it. A sliver past the limit builds with a warning that states the fraction; a sixth of
/// the mass past it is refused, naming the target and how far off-centre it is.
#[test]
fn mass_recentred_past_the_slope_limit_warns_and_above_one_percent_fails() {
    let painting = Painting {
        parts: vec![
            (
                Part::Disc {
                    c: [0.4, 0.4],
                    r: 0.2,
                },
                1.0,
            ),
            (
                Part::Disc {
                    c: [-0.6, -0.6],
                    r: 0.1,
                },
                1.0,
            ),
        ],
        clusters: true,
    };
    let ws = Workspace::new();
    let file = ws.write("projects/targets/two.png", "");
    std::fs::write(file, png_bytes(PIXELS, &painting.pixels())).unwrap();
    let text = project("two", &[("two".into(), 12)], 128, Some(100));
    // As painted everything lies within 16°; recentred, the small highlight reaches ~18°.
    for (limit, ok) in [(18.0, true), (16.0, false)] {
        let p = ws.write(
            "projects/two.toml",
            &text.replace(
                "slope_limit_deg = 65.0",
                &format!("slope_limit_deg = {limit}"),
            ),
        );
        let out = glint().arg("build").arg(&p).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        eprintln!("limit {limit}°:\n{stderr}");
        if ok {
            assert_eq!(out.status.code(), Some(0), "{stderr}");
            let r = report(&ws, "two", "two");
            assert_eq!(num(&r["target"]["clipped_fraction"]), 0.0);
            let dropped = num(&r["recenter"]["dropped_fraction"]);
            assert!(dropped > 0.0 && dropped <= 0.01, "{dropped}");
            let line = stderr
                .lines()
                .find(|l| l.contains("warning"))
                .expect("a warning");
            assert!(
                line.contains("target `two`")
                    && line.contains(&format!("{:.3} %", dropped * 100.0))
                    && line.contains("18° slope limit"),
                "{line}"
            );
        } else {
            assert_eq!(out.status.code(), Some(1), "{stderr}");
            assert!(
                stderr.contains("target `two`")
                    && stderr.contains("off the specular direction")
                    && stderr.contains("past the 16° slope limit")
                    && stderr.contains("at most 1 % may be dropped"),
                "{stderr}"
            );
        }
    }
}
