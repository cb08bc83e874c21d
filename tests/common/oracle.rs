//! An independent oracle for "does a move cut below the design?": the exact drop-cutter
//! height of a cone, ball or flat tool over the designed facets, computed by enumerating
//! candidate contact points, and a dense check of straight moves against it.
//!
//! It shares no code with `src/machining` (the CI checker compiles this file on its own,
//! next to nothing but serde_json) and is written the other way round: where the
//! production drop-cutter computes each facet's maximiser and clamps it, the oracle lists
//! *every* point where a maximum can sit and evaluates the tool there:
//!
//! For a tool axis c, the tip height that touches facet F (a plane h over its closed square
//! S) is max { h(x) − f(|x − c|) : x ∈ S, |x − c| ≤ R }, f the tool profile. f∘|·| is
//! convex, so the function is concave and its maximum over the convex set S ∩ D(c, R) is
//! one of: the unconstrained maximiser on the uphill ray from c (if it lies in S); a
//! stationary point, kink or end of an edge of S clipped to the disk; or the uphill point
//! of the disk's rim. All of those are feasible points, so the largest value among them
//! is the exact maximum, never more. Points beyond the radius where f exceeds the
//! design's whole depth cannot win (the tip over c already stands at h(c) ≥ the design's
//! bottom), which bounds the facets visited.
#![allow(dead_code)]

/// The design as report.json states it: facet slopes and centre heights, row-major
/// `[y][x]` flattened, periodic (DESIGN.md §4).
#[derive(Clone, Debug)]
pub struct Design {
    pub w: usize,
    pub h: usize,
    pub s: f64,
    pub p: Vec<f64>,
    pub q: Vec<f64>,
    pub z: Vec<f64>,
}

impl Design {
    /// Highest corner of any facet: G-code Z = 0.
    pub fn top(&self) -> f64 {
        (0..self.z.len())
            .map(|i| self.z[i] + (self.p[i].abs() + self.q[i].abs()) * self.s / 2.0)
            .fold(f64::MIN, f64::max)
    }

    /// Lowest corner of any facet.
    pub fn bottom(&self) -> f64 {
        (0..self.z.len())
            .map(|i| self.z[i] - (self.p[i].abs() + self.q[i].abs()) * self.s / 2.0)
            .fold(f64::MAX, f64::min)
    }

    /// Read `facets`, `facet_size_mm`, `arrangement.{p,q}` and `heights_mm` of a report.
    pub fn from_report(r: &serde_json::Value) -> Design {
        let grid = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .expect("rows")
                .iter()
                .flat_map(|row| row.as_array().expect("row").iter())
                .map(|x| x.as_f64().expect("number"))
                .collect()
        };
        let f = r["facets"].as_array().expect("facets");
        Design {
            w: f[0].as_u64().expect("w") as usize,
            h: f[1].as_u64().expect("h") as usize,
            s: r["facet_size_mm"].as_f64().expect("facet size"),
            p: grid(&r["arrangement"]["p"]),
            q: grid(&r["arrangement"]["q"]),
            z: grid(&r["heights_mm"]),
        }
    }
}

/// The tool's profile f(r), the height of its cutting surface above the tip at radius r.
#[derive(Clone, Copy, Debug)]
pub enum Profile {
    /// f = max(0, r − a)·k with k = cot(half angle); nothing beyond `reach`.
    Cone { a: f64, k: f64, reach: f64 },
    /// f = R − √(R² − r²) for r ≤ R.
    Ball { radius: f64 },
    /// f = 0 for r ≤ R.
    Flat { radius: f64 },
}

impl Profile {
    pub fn cone(included_angle_deg: f64, tip_diameter_mm: f64, reach: f64) -> Profile {
        Profile::Cone {
            a: tip_diameter_mm / 2.0,
            k: 1.0 / (included_angle_deg / 2.0).to_radians().tan(),
            reach,
        }
    }

    /// From report.json's `toolpath.tool`. The report does not state a cone's shank
    /// radius, so its flank is taken as unbounded: that can only raise the oracle's
    /// surface, never lower it (a stricter check).
    pub fn from_report(tool: &serde_json::Value) -> Profile {
        let num = |k: &str| tool[k].as_f64().unwrap_or_else(|| panic!("tool.{k}"));
        match tool["kind"].as_str().expect("tool kind") {
            "cone" => Profile::cone(
                num("included_angle_deg"),
                num("tip_diameter_mm"),
                f64::INFINITY,
            ),
            "ball" => Profile::Ball {
                radius: num("diameter_mm") / 2.0,
            },
            "flat" => Profile::Flat {
                radius: num("diameter_mm") / 2.0,
            },
            other => panic!("unknown tool kind {other}"),
        }
    }

    pub fn reach(&self) -> f64 {
        match *self {
            Profile::Cone { reach, .. } => reach,
            Profile::Ball { radius } | Profile::Flat { radius } => radius,
        }
    }

    pub fn f(&self, r: f64) -> f64 {
        match *self {
            Profile::Cone { a, k, .. } => (r - a).max(0.0) * k,
            Profile::Ball { radius } => radius - (radius * radius - r * r).max(0.0).sqrt(),
            Profile::Flat { .. } => 0.0,
        }
    }

    /// Smallest radius beyond which f exceeds `depth`, capped by the reach.
    fn radius_beyond(&self, depth: f64) -> f64 {
        let r = match *self {
            Profile::Cone { a, k, .. } => a + depth / k,
            Profile::Ball { radius } => {
                if depth >= radius {
                    radius
                } else {
                    (2.0 * radius * depth - depth * depth).sqrt()
                }
            }
            Profile::Flat { radius } => radius,
        };
        r.min(self.reach())
    }

    /// The tool's largest slope df/dr where it is finite (cone: k), used to bound how far
    /// the drop surface can move when X/Y are rounded; `None` for ball and flat, whose
    /// surfaces can jump.
    pub fn lipschitz(&self) -> Option<f64> {
        match *self {
            Profile::Cone { k, .. } => Some(k),
            _ => None,
        }
    }

    /// Radii on the uphill ray at which h(x) − f(|x − c|) can be largest, for a plane of
    /// gradient magnitude m, within a disk of radius `rd`.
    fn ray_candidates(&self, m: f64, rd: f64) -> [f64; 3] {
        match *self {
            Profile::Cone { a, .. } => [0.0, a.min(rd), rd],
            Profile::Ball { radius } => [0.0, (radius * m / (1.0 + m * m).sqrt()).min(rd), rd],
            Profile::Flat { .. } => [0.0, rd, rd],
        }
    }

    /// Offsets t along an edge line (from the foot point of the axis, at distance e)
    /// where σ·t − f(√(e² + t²)) can have an interior maximum: kinks and stationary points.
    fn edge_candidates(&self, sigma: f64, e: f64) -> [f64; 3] {
        match *self {
            Profile::Cone { a, k, .. } => {
                let kink = if e < a { (a * a - e * e).sqrt() } else { 0.0 };
                let stat = if sigma.abs() < k {
                    sigma.signum() * e * sigma.abs() / (k * k - sigma * sigma).sqrt()
                } else {
                    0.0
                };
                [kink, -kink, stat]
            }
            Profile::Ball { radius } => {
                let rho = (radius * radius - e * e).max(0.0).sqrt();
                [rho * sigma / (1.0 + sigma * sigma).sqrt(), 0.0, 0.0]
            }
            Profile::Flat { .. } => [0.0, 0.0, 0.0],
        }
    }
}

/// The exact drop-cutter over a design, in the G-code frame (Z = 0 at the design's top).
pub struct Oracle {
    pub design: Design,
    pub tool: Profile,
    top: f64,
    /// Farthest a contact can be from the axis (f beyond it exceeds the design's depth).
    radius: f64,
}

impl Oracle {
    pub fn new(design: Design, tool: Profile) -> Oracle {
        let top = design.top();
        let radius = tool.radius_beyond(top - design.bottom() + 1e-9);
        Oracle {
            design,
            tool,
            top,
            radius,
        }
    }

    /// Design height in the G-code frame at (x, y), periodic.
    pub fn surface(&self, x: f64, y: f64) -> f64 {
        let d = &self.design;
        let (ix, iy) = ((x / d.s).floor() as i64, (y / d.s).floor() as i64);
        let (jx, jy) = (ix.rem_euclid(d.w as i64), iy.rem_euclid(d.h as i64));
        let i = jy as usize * d.w + jx as usize;
        let (cx, cy) = ((ix as f64 + 0.5) * d.s, (iy as f64 + 0.5) * d.s);
        d.z[i] + d.p[i] * (x - cx) + d.q[i] * (y - cy) - self.top
    }

    /// Lowest tool-tip height (G-code frame) at axis (cx, cy) that touches no facet
    /// from below: the exact drop-cutter height.
    pub fn cl(&self, cx: f64, cy: f64) -> f64 {
        let d = &self.design;
        let (hx, hy) = ((cx / d.s).floor() as i64, (cy / d.s).floor() as i64);
        // The facet under the axis first: the tip stands at least on it, which bounds how
        // far a contact that beats it can be.
        let mut best = self.facet_max(hx, hy, cx, cy, self.radius);
        let rd = self.tool.radius_beyond(self.top - best).min(self.radius);
        let (ix0, ix1) = (
            ((cx - rd) / d.s).floor() as i64,
            ((cx + rd) / d.s).floor() as i64,
        );
        let (iy0, iy1) = (
            ((cy - rd) / d.s).floor() as i64,
            ((cy + rd) / d.s).floor() as i64,
        );
        for iy in iy0..=iy1 {
            for ix in ix0..=ix1 {
                if (ix, iy) == (hx, hy) {
                    continue;
                }
                // Skip a facet whose highest corner, lowered by the profile at the square's
                // nearest point, cannot beat the best so far.
                let (x0, y0) = (ix as f64 * d.s, iy as f64 * d.s);
                let ddx = (x0 - cx).max(cx - x0 - d.s).max(0.0);
                let ddy = (y0 - cy).max(cy - y0 - d.s).max(0.0);
                let i = self.index(ix, iy);
                let corner = d.z[i] + (d.p[i].abs() + d.q[i].abs()) * d.s / 2.0;
                if corner - self.tool.f((ddx * ddx + ddy * ddy).sqrt()) <= best {
                    continue;
                }
                best = best.max(self.facet_max(ix, iy, cx, cy, rd));
            }
        }
        best - self.top
    }

    fn index(&self, ix: i64, iy: i64) -> usize {
        let d = &self.design;
        let (jx, jy) = (ix.rem_euclid(d.w as i64), iy.rem_euclid(d.h as i64));
        jy as usize * d.w + jx as usize
    }

    /// Largest h(x) − f(|x − c|) over the copy of a facet in grid cell (ix, iy), within the
    /// disk of radius `rd` around c.
    fn facet_max(&self, ix: i64, iy: i64, cx: f64, cy: f64, rd: f64) -> f64 {
        let d = &self.design;
        let i = self.index(ix, iy);
        let s = d.s;
        let (x0, y0) = (ix as f64 * s, iy as f64 * s);
        let (x1, y1) = (x0 + s, y0 + s);
        let (p, q) = (d.p[i], d.q[i]);
        let (xc, yc) = (x0 + 0.5 * s, y0 + 0.5 * s);
        let inside = |x: f64, y: f64| x >= x0 && x <= x1 && y >= y0 && y <= y1;
        let value = |x: f64, y: f64| {
            let r = ((x - cx) * (x - cx) + (y - cy) * (y - cy)).sqrt();
            if r > rd * (1.0 + 1e-12) + 1e-15 {
                return f64::NEG_INFINITY;
            }
            d.z[i] + p * (x - xc) + q * (y - yc) - self.tool.f(r)
        };
        let mut best = f64::NEG_INFINITY;
        // On the uphill ray (and the rim's uphill point).
        let m = p.hypot(q);
        let (ux, uy) = if m > 0.0 { (p / m, q / m) } else { (0.0, 0.0) };
        for r in self.tool.ray_candidates(m, rd) {
            let (x, y) = (cx + r * ux, cy + r * uy);
            if inside(x, y) {
                best = best.max(value(x, y));
            }
        }
        // The four edges, clipped to the disk.
        // (fixed coordinate, along x?, slope along the edge, edge start, edge end)
        let edges = [
            (y0, true, p, x0, x1),
            (y1, true, p, x0, x1),
            (x0, false, q, y0, y1),
            (x1, false, q, y0, y1),
        ];
        for (fixed, along_x, sigma, lo, hi) in edges {
            let (foot, e) = if along_x {
                (cx, (fixed - cy).abs())
            } else {
                (cy, (fixed - cx).abs())
            };
            if e > rd {
                continue;
            }
            let half = (rd * rd - e * e).max(0.0).sqrt();
            let (tlo, thi) = ((lo - foot).max(-half), (hi - foot).min(half));
            if tlo > thi {
                continue;
            }
            let cands = self.tool.edge_candidates(sigma, e);
            for t in [tlo, thi, cands[0], cands[1], cands[2]] {
                if t < tlo || t > thi {
                    continue;
                }
                let v = if along_x {
                    value(foot + t, fixed)
                } else {
                    value(fixed, foot + t)
                };
                best = best.max(v);
            }
        }
        best
    }
}

/// A straight move as executed: from, to (mm, G-code frame), and whether it is a feed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Move {
    pub from: [f64; 3],
    pub to: [f64; 3],
    pub feed: bool,
}

/// The worst depth below the exact drop surface found along one move, and where.
#[derive(Clone, Copy, Debug)]
pub struct Finding {
    pub below_mm: f64,
    pub at: [f64; 3],
    pub points: u64,
}

/// Check `mv` at points spaced at most `spacing` apart in XY (both ends included):
/// returns the largest `cl − z` found (positive: the tool is below the drop surface).
pub fn check_move(oracle: &Oracle, mv: &Move, spacing: f64) -> Finding {
    let (a, b) = (mv.from, mv.to);
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = ((len / spacing).ceil() as u64).max(1);
    let mut worst = Finding {
        below_mm: f64::NEG_INFINITY,
        at: a,
        points: n + 1,
    };
    for k in 0..=n {
        let u = k as f64 / n as f64;
        let pt = [
            a[0] + u * (b[0] - a[0]),
            a[1] + u * (b[1] - a[1]),
            a[2] + u * (b[2] - a[2]),
        ];
        let below = oracle.cl(pt[0], pt[1]) - pt[2];
        if below > worst.below_mm {
            worst.below_mm = below;
            worst.at = pt;
        }
    }
    worst
}

/// Every move line of a G-code program as glint writes it (G0/G1 on every move line,
/// G20/G21, parenthesised comments): its target in mm, NaN on axes not yet known, and
/// whether it is a feed.
pub fn gcode_targets(text: &str) -> Vec<([f64; 3], bool)> {
    let mut unit = 1.0;
    let mut pos = [f64::NAN; 3];
    let mut out = Vec::new();
    for line in text.lines() {
        let code = line.split('(').next().unwrap_or("").trim();
        let mut motion = None;
        let mut to = pos;
        for w in code.split_whitespace() {
            let (c, n) = w.split_at(1);
            match (c, n) {
                ("G", "20") => unit = 25.4,
                ("G", "21") => unit = 1.0,
                ("G", "0") | ("G", "00") => motion = Some(false),
                ("G", "1") | ("G", "01") => motion = Some(true),
                ("X", _) | ("Y", _) | ("Z", _) => {
                    let v: f64 = n.parse().expect("coordinate");
                    to["XYZ".find(c).unwrap()] = v * unit;
                }
                _ => {}
            }
        }
        if let Some(feed) = motion {
            out.push((to, feed));
            pos = to;
        }
    }
    out
}

/// The moves of a program whose start is known (see [`gcode_targets`]).
pub fn parse_gcode(text: &str) -> Vec<Move> {
    let targets = gcode_targets(text);
    targets
        .windows(2)
        .filter(|w| w[0].0.iter().all(|v| v.is_finite()) && w[0].0 != w[1].0)
        .map(|w| Move {
            from: w[0].0,
            to: w[1].0,
            feed: w[1].1,
        })
        .collect()
}

/// Moves of LinuxCNC's canonical output (`rs274 -g`): `STRAIGHT_TRAVERSE` and
/// `STRAIGHT_FEED` in the units `USE_LENGTH_UNITS` last set, converted to mm. The first
/// move starts from the first position the interpreter states (the origin before any).
pub fn parse_canon(text: &str) -> Result<Vec<Move>, String> {
    let mut unit = 1.0;
    let mut pos = [0.0; 3];
    let mut out = Vec::new();
    for line in text.lines() {
        let Some(call) = line.split_whitespace().nth(2) else {
            continue;
        };
        let args = |l: &str| -> Result<Vec<f64>, String> {
            let inner = l
                .split_once('(')
                .and_then(|(_, r)| r.rsplit_once(')'))
                .map(|(a, _)| a)
                .ok_or_else(|| format!("no arguments in {l}"))?;
            inner
                .split(',')
                .map(|v| v.trim().parse().map_err(|e| format!("{e} in {l}")))
                .collect()
        };
        if call.starts_with("USE_LENGTH_UNITS(") {
            unit = if call.contains("INCHES") { 25.4 } else { 1.0 };
        } else if call.starts_with("STRAIGHT_TRAVERSE(") || call.starts_with("STRAIGHT_FEED(") {
            let rest = line.split_once("STRAIGHT_").map(|(_, r)| r).unwrap();
            let v = args(rest)?;
            if v.len() < 3 {
                return Err(format!("short move {line}"));
            }
            let to = [v[0] * unit, v[1] * unit, v[2] * unit];
            out.push(Move {
                from: pos,
                to,
                feed: call.starts_with("STRAIGHT_FEED"),
            });
            pos = to;
        }
    }
    Ok(out)
}
