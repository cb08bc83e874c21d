//! Streaming G-code writer for LinuxCNC, GRBL and Mach3 (paper §4 used Mach3), with time
//! estimates.
//!
//! The program is streamed line by line (a 300×300-facet tile gives hundreds of MB). The
//! header states line counts and times, which are only known after the body is generated, so
//! the body is generated twice: once into a counting sink, then for real after the header.
//!
//! Program shape: units (G20/G21), `G17 G90 G94`, path blending (`G64 P<tol>` on LinuxCNC,
//! `G64` on Mach3, none on GRBL), retract to safe Z, `M3 S…`, `G4 P2` spin-up dwell (P in
//! seconds on LinuxCNC and GRBL; Mach3 reads seconds unless "G04 dwell param in ms" is set
//! in its General Config — the header says so), optional `M8`, then the passes, `M9`, `M5`
//! and `M2` (`M30` on Mach3). Every rapid happens at safe Z; a line starts with a plunge
//! at the plunge feed. Between neighbouring zig-zag lines a cone links at cutting height
//! when that provably cannot gouge (see [`link_height`]); otherwise it retracts.
//! Numbers are fixed point (4 decimals in mm, 5 in inch, trailing zeros trimmed, never
//! "-0"); comments use parentheses (all three dialects accept them) and stay within GRBL's
//! 80-character line limit on every dialect.

use super::cutter::{Cutter, Prof};
use super::dropcutter::Dropper;
use super::stream::{PassKind, ToolpathView};
use super::toolpath::BELOW_MM;
use super::{check_safety, Axis, Dialect, GcodeParams, GcodeUnits, MachineLimits, MachiningError};
use crate::types::{FacetField, Tool, ToolShape};
use serde::{Deserialize, Serialize};
use std::io::Write;

/// What was written, and how long it should take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GcodeStats {
    /// Program lines per pass (moves, links, retracts and the pass comment).
    pub lines_per_pass: Vec<u64>,
    /// All lines, header and preamble included.
    pub lines_total: u64,
    /// Estimated minutes per pass (trapezoidal velocity profile per move).
    pub minutes_per_pass: Vec<f64>,
    /// All passes plus preamble (retract, spin-up dwell) and the final retract.
    pub minutes_total: f64,
    /// Length of all feed (G1) moves, mm.
    pub path_length_mm: f64,
    pub min_z_mm: f64,
    pub max_z_mm: f64,
    /// [min, max] corner of all programmed positions, mm (G-code frame).
    pub bounds: [[f64; 3]; 2],
}

/// Spindle spin-up dwell, seconds.
const SPINUP_S: f64 = 2.0;

/// Time of one move of length `len` (mm) at `v_mm_min`, starting and ending at rest with
/// acceleration `a` (trapezoid, or triangle when too short to reach full speed). An upper
/// bound for blended (G64) motion, exact for exact-stop motion.
pub fn move_time_s(len: f64, v_mm_min: f64, a: f64) -> f64 {
    if len <= 0.0 {
        return 0.0;
    }
    let v = v_mm_min / 60.0;
    if len >= v * v / a {
        len / v + v / a
    } else {
        2.0 * (len / a).sqrt()
    }
}

/// Safe link height (G-code frame) for moving straight from `a` to `b` at cutting height
/// with a cone, or `None` when a link cannot be proven safe (then the writer retracts).
///
/// The drop-cutter height z(c) = max over design points x of h(x) − f(|x − c|) is
/// Lipschitz with constant cot(half angle) when f is (a cone whose shank radius is wide
/// enough that the rim never touches: f(reach) ≥ the design's depth). Sampling z at spacing
/// δ along the link and adding cot(half)·δ/2 therefore bounds z on the whole segment.
pub(crate) fn link_height(
    dropper: &Dropper,
    depth: f64,
    a: [f64; 3],
    b: [f64; 3],
    delta: f64,
) -> Option<f64> {
    let Cutter { prof, reach } = dropper.cutter;
    let Prof::Cone { t, .. } = prof else {
        return None;
    };
    if dropper.cutter.f(reach) < depth {
        return None;
    }
    let len = (b[0] - a[0]).hypot(b[1] - a[1]);
    let n = ((len / delta).ceil() as usize).max(1);
    let step = len / n as f64;
    let mut z = a[2].max(b[2]);
    for k in 0..=n {
        let u = k as f64 / n as f64;
        let (x, y) = (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]));
        z = z.max(dropper.drop_at(x, y) - dropper.top + step / (2.0 * t));
    }
    Some(z)
}

/// Line writer: counts lines, tracks modal state, position, time and bounds.
pub(super) struct Emitter<'a> {
    out: &'a mut dyn Write,
    /// Added to every X and Y written (a panel's tile placement), mm.
    pub(super) offset: [f64; 2],
    pub(super) lines: u64,
    /// mm → program units.
    scale: f64,
    decimals: usize,
    accel: f64,
    rapid: f64,
    /// Current position (mm); `None` until the first full position is known.
    pos: [Option<f64>; 3],
    last_words: [String; 4],
    pub(super) time_s: f64,
    pub(super) length: f64,
    pub(super) lo: [f64; 3],
    pub(super) hi: [f64; 3],
}

impl Emitter<'_> {
    pub(super) fn line(&mut self, s: &str) -> std::io::Result<()> {
        self.lines += 1;
        self.out.write_all(s.as_bytes())?;
        self.out.write_all(b"\n")
    }

    pub(super) fn comment(&mut self, text: &str) -> std::io::Result<()> {
        // Parentheses cannot nest; keep ASCII; ≤ 80 characters with the parentheses.
        let clean: String = text
            .chars()
            .map(|c| match c {
                '(' => '[',
                ')' => ']',
                c if c.is_ascii_graphic() || c == ' ' => c,
                _ => '?',
            })
            .take(78)
            .collect();
        self.line(&format!("({clean})"))
    }

    /// Fixed-point number in program units: never an exponent, never "-0".
    fn num(&self, v_mm: f64) -> String {
        fmt_fixed(v_mm * self.scale, self.decimals)
    }

    /// As [`Self::num`], rounded towards +∞ at the last decimal.
    fn num_up(&self, v_mm: f64) -> String {
        let k = 10f64.powi(self.decimals as i32);
        fmt_fixed(((v_mm * self.scale * k) - 1e-6).ceil() / k, self.decimals)
    }

    /// A G0/G1 move to `target` (mm; `None` = axis unchanged); only changed axis words are
    /// written, F only when it changes. The motion word is written on every move line:
    /// modal continuation lines ("X1.2 Z-0.3") are legal, but some parsers and senders drop
    /// them, and an explicit G0/G1 costs three bytes a line.
    pub(super) fn mv(
        &mut self,
        g: u8,
        target: [Option<f64>; 3],
        feed: Option<f64>,
    ) -> std::io::Result<()> {
        let mut words: Vec<(usize, String)> = Vec::with_capacity(4);
        let mut new = self.pos;
        for (i, t) in target.iter().enumerate() {
            if let Some(v) = *t {
                let v = if i < 2 { v + self.offset[i] } else { v };
                // Z is rounded up to the program's resolution, so rounding never cuts
                // deeper than the drop-cutter asked for.
                let w = if i == 2 { self.num_up(v) } else { self.num(v) };
                if self.last_words[i] != w || self.pos[i].is_none() {
                    words.push((i, w));
                }
                new[i] = Some(v);
            }
        }
        if words.is_empty() {
            return Ok(());
        }
        if let Some(f) = feed {
            let w = self.num(f);
            if self.last_words[3] != w {
                words.push((3, w));
            }
        }
        let mut s = String::with_capacity(40);
        s.push_str(if g == 0 { "G0" } else { "G1" });
        for (i, w) in words {
            if !s.is_empty() {
                s.push(' ');
            }
            s.push_str(["X", "Y", "Z", "F"][i]);
            s.push_str(&w);
            self.last_words[i] = w;
        }
        // Distance and time (unknown start axes count as no motion).
        let mut d2 = 0.0;
        for (i, nb) in new.iter().enumerate() {
            if let (Some(a), Some(b)) = (self.pos[i], *nb) {
                d2 += (b - a) * (b - a);
            }
            if let Some(b) = *nb {
                self.lo[i] = self.lo[i].min(b);
                self.hi[i] = self.hi[i].max(b);
            }
        }
        let d = d2.sqrt();
        let v = if g == 0 {
            self.rapid
        } else {
            feed.unwrap_or(self.rapid)
        };
        self.time_s += move_time_s(d, v, self.accel);
        if g == 1 {
            self.length += d;
        }
        self.pos = new;
        self.line(&s)
    }
}

/// `v` with `decimals` digits, trailing zeros and a bare "-0" removed.
pub(crate) fn fmt_fixed(v: f64, decimals: usize) -> String {
    fmt_fixed_integer(v, decimals).unwrap_or_else(|| fmt_fixed_exact(v, decimals))
}

/// [`fmt_fixed`] through an integer: `v·10^decimals` rounded, when the rounding is certain.
/// The float product is within 2^-53 of the exact one, so away from a half (by far more
/// than that error) it rounds as the exact decimal expansion does, which is what `format!`
/// rounds; near a half, `None` leaves the tie to `format!`. Same bytes, without `format!`'s
/// exact float-to-decimal conversion, which was most of writing a program.
fn fmt_fixed_integer(v: f64, decimals: usize) -> Option<String> {
    use std::fmt::Write as _;
    if decimals > 9 {
        return None;
    }
    let x = v * 10f64.powi(decimals as i32);
    // |x| < 1e12: the product's error is below 2e-4, well inside the 1e-3 margin (a NaN
    // or an infinity fails this test too).
    if !x.is_finite() || x.abs() >= 1e12 {
        return None;
    }
    let rounded = x.round();
    if ((x - rounded).abs() - 0.5).abs() < 1e-3 {
        return None;
    }
    let n = rounded as i64;
    let (magnitude, unit) = (n.unsigned_abs(), 10u64.pow(decimals as u32));
    let mut s = String::with_capacity(24);
    if n < 0 {
        s.push('-');
    }
    let (int, mut frac, mut digits) = (magnitude / unit, magnitude % unit, decimals);
    let _ = write!(s, "{int}");
    if frac != 0 {
        while frac % 10 == 0 {
            frac /= 10;
            digits -= 1;
        }
        let _ = write!(s, ".{frac:0digits$}");
    }
    Some(s)
}

fn fmt_fixed_exact(v: f64, decimals: usize) -> String {
    let mut s = format!("{v:.decimals$}");
    if s.contains('.') {
        while s.ends_with('0') {
            s.pop();
        }
        if s.ends_with('.') {
            s.pop();
        }
    }
    if s == "-0" {
        s = "0".to_string();
    }
    s
}

pub(super) struct Ctx<'a> {
    pub(super) tp: &'a ToolpathView<'a>,
    /// Reduce each line with this tolerance as it is written (a toolpath not reduced yet).
    pub(super) reduce: Option<f64>,
    pub(super) gp: &'a GcodeParams,
    pub(super) dropper: &'a Dropper,
    pub(super) depth: f64,
}

/// Per pass: (lines, seconds).
pub(super) type PassFigures = Vec<(u64, f64)>;

pub(super) fn body(e: &mut Emitter, c: &Ctx) -> std::io::Result<PassFigures> {
    let gp = c.gp;
    let safe = gp.safe_z_mm;
    let mut figs = Vec::new();
    for (k, pass) in c.tp.passes().enumerate() {
        let info = pass.info;
        let (l0, t0) = (e.lines, e.time_s);
        let what = match info.kind {
            PassKind::Finish => "finish".to_string(),
            PassKind::Rough { level_mm } => format!("rough to Z{}", fmt_fixed(level_mm, 4)),
        };
        let axis = match info.axis {
            Axis::X => "x",
            Axis::Y => "y",
        };
        e.comment(&format!("pass {}: {axis} lines, {what}", k + 1))?;
        let mut prev: Option<[f64; 3]> = None;
        let mut reduced: Vec<[f64; 3]>;
        for line in pass.lines() {
            // One line at a time, read in place (or reduced into one line's buffer).
            let line: &[[f64; 3]] = match c.reduce {
                Some(t) => {
                    reduced = super::reduce_line(line, t);
                    &reduced
                }
                None => line,
            };
            let Some(&start) = line.first() else { continue };
            let link = prev.and_then(|p| {
                let dist = (start[0] - p[0]).hypot(start[1] - p[1]);
                if dist <= 2.0 * info.step_across_mm + 1e-9 {
                    link_height(c.dropper, c.depth, p, start, info.step_along_mm)
                        .filter(|&z| z < safe)
                } else {
                    None
                }
            });
            match (prev, link) {
                (Some(p), Some(zl)) => {
                    if zl > p[2] {
                        e.mv(1, [None, None, Some(zl)], Some(gp.feed_mm_min))?;
                    }
                    e.mv(
                        1,
                        [Some(start[0]), Some(start[1]), None],
                        Some(gp.feed_mm_min),
                    )?;
                    e.mv(1, [None, None, Some(start[2])], Some(gp.plunge_feed_mm_min))?;
                }
                _ => {
                    if prev.is_some() {
                        e.mv(0, [None, None, Some(safe)], None)?;
                    }
                    e.mv(0, [Some(start[0]), Some(start[1]), None], None)?;
                    e.mv(1, [None, None, Some(start[2])], Some(gp.plunge_feed_mm_min))?;
                }
            }
            for pt in &line[1..] {
                e.mv(
                    1,
                    [Some(pt[0]), Some(pt[1]), Some(pt[2])],
                    Some(gp.feed_mm_min),
                )?;
            }
            prev = line.last().copied();
        }
        e.mv(0, [None, None, Some(safe)], None)?;
        figs.push((e.lines - l0, e.time_s - t0));
    }
    Ok(figs)
}

pub(super) fn preamble(e: &mut Emitter, gp: &GcodeParams) -> std::io::Result<()> {
    e.line(match gp.units {
        GcodeUnits::Mm => "G21",
        GcodeUnits::Inch => "G20",
    })?;
    e.line("G17 G90 G94")?;
    match (gp.exact_stop, gp.dialect) {
        (true, _) => e.line("G61")?,
        (false, Dialect::Linuxcnc) => e.line(&format!("G64 P{}", blend_p(e, gp)))?,
        (false, Dialect::Mach3) => e.line("G64")?,
        (false, Dialect::Grbl) => {}
    }
    e.mv(0, [None, None, Some(gp.safe_z_mm)], None)?;
    e.line(&format!("M3 S{}", fmt_fixed(gp.spindle_rpm, 0)))?;
    e.line(&format!("G4 P{}", fmt_fixed(SPINUP_S, 1)))?;
    e.time_s += SPINUP_S;
    if gp.coolant {
        e.line("M8")?;
    }
    Ok(())
}

/// LinuxCNC's blending tolerance in program units: the merge tolerance, never "P0" (at
/// least one unit of the program's resolution).
fn blend_p(e: &Emitter, gp: &GcodeParams) -> String {
    let res_mm = 10f64.powi(-(e.decimals as i32)) / e.scale;
    e.num(gp.tolerance_mm.max(res_mm))
}

/// What the controller does at the corners between moves, and what bounds it (a blended
/// corner is cut inside the programmed one, so it can gouge as far as the blending goes).
pub(super) fn blending_lines(e: &Emitter, gp: &GcodeParams, units: &str) -> Vec<String> {
    if gp.exact_stop {
        return vec![match gp.dialect {
            Dialect::Linuxcnc => "blending: none, G61 exact path (machine.exact_stop)".to_string(),
            Dialect::Grbl => "blending: none, G61 exact path (machine.exact_stop)".to_string(),
            Dialect::Mach3 => "blending: none, G61 exact stop (machine.exact_stop)".to_string(),
        }];
    }
    let tol = blend_p(e, gp);
    match gp.dialect {
        Dialect::Linuxcnc => vec![
            format!("blending: G64 P{tol}: LinuxCNC keeps the path within {tol} {units}"),
            "of the moves (naive-CAM merging too: Q defaults to P)".to_string(),
        ],
        Dialect::Grbl => vec![
            "blending: none: GRBL follows the moves exactly; its junction".to_string(),
            "deviation $11 only sets how fast it may pass a corner".to_string(),
        ],
        Dialect::Mach3 => vec![
            "blending: Mach3 constant velocity (G64, takes no P): corners are".to_string(),
            format!("rounded within General Config's CV Dist Tolerance: set it <= {tol}"),
            format!("{units}, or set machine.exact_stop = true for G61"),
        ],
    }
}

pub(super) fn postamble(e: &mut Emitter, gp: &GcodeParams) -> std::io::Result<()> {
    e.mv(0, [None, None, Some(gp.safe_z_mm)], None)?;
    if gp.coolant {
        e.line("M9")?;
    }
    e.line("M5")?;
    e.line(match gp.dialect {
        Dialect::Mach3 => "M30",
        _ => "M2",
    })
}

pub(super) fn tool_text(tool: &Tool) -> String {
    match tool.shape {
        ToolShape::Cone {
            included_angle_deg,
            tip_diameter_mm,
        } => format!(
            "tool: cone {} deg included, tip {} mm, flute {} mm",
            fmt_fixed(included_angle_deg, 2),
            fmt_fixed(tip_diameter_mm, 4),
            fmt_fixed(tool.flute_length_mm, 3)
        ),
        ToolShape::Ball { diameter_mm } => format!(
            "tool: ball {} mm, flute {} mm",
            fmt_fixed(diameter_mm, 4),
            fmt_fixed(tool.flute_length_mm, 3)
        ),
        ToolShape::Flat { diameter_mm } => format!(
            "tool: flat {} mm, flute {} mm",
            fmt_fixed(diameter_mm, 4),
            fmt_fixed(tool.flute_length_mm, 3)
        ),
    }
}

/// The dialect and units as the header names them (shared with the panel program).
pub(super) fn header_names(gp: &GcodeParams) -> (&'static str, &'static str) {
    let dialect = match gp.dialect {
        Dialect::Linuxcnc => "linuxcnc",
        Dialect::Grbl => "grbl",
        Dialect::Mach3 => "mach3",
    };
    let units = match gp.units {
        GcodeUnits::Mm => "mm",
        GcodeUnits::Inch => "inch",
    };
    (dialect, units)
}

fn header_lines(
    tp: &ToolpathView,
    tool: &Tool,
    gp: &GcodeParams,
    limits: &MachineLimits,
    stats: &GcodeStats,
) -> Vec<String> {
    let f2 = |v: f64| fmt_fixed(v, 2);
    let f4 = |v: f64| fmt_fixed(v, 4);
    let (dialect, units) = header_names(gp);
    let mut h = vec![
        format!("glint {}", gp.header.glint_version),
        format!("project: {}", gp.header.project),
        format!("tile: {}", gp.header.tile),
        format!("dialect: {dialect}, units: {units}"),
        tool_text(tool),
        format!(
            "stock: {} x {} mm panel, thickness {} mm",
            f4(tp.meta.size_mm[0]),
            f4(tp.meta.size_mm[1]),
            f4(limits.stock_thickness_mm)
        ),
        "frame: XY origin at tile corner, Z0 = top of design, -Z into stock".to_string(),
        format!(
            "Z range: {} .. {} mm, safe Z {} mm",
            f4(stats.min_z_mm),
            f4(stats.max_z_mm),
            f4(gp.safe_z_mm)
        ),
        format!(
            "steep facets left with material: {}",
            tp.meta.steep_facets.len()
        ),
        format!(
            "moves: at most {} um under the drop-cutter surface, plus X/Y rounding",
            fmt_fixed(BELOW_MM * 1e3, 2)
        ),
    ];
    h.extend(blending_lines(&new_emitter(&mut Null, gp), gp, units));
    for (k, pass) in tp.meta.passes.iter().enumerate() {
        let axis = match pass.axis {
            Axis::X => "x",
            Axis::Y => "y",
        };
        h.push(format!(
            "pass {} ({axis}): {} lines, est {} min",
            k + 1,
            stats.lines_per_pass[k],
            f2(stats.minutes_per_pass[k])
        ));
    }
    h.push(format!(
        "total: {} lines, est {} min, feed path {} mm",
        stats.lines_total,
        f2(stats.minutes_total),
        f2(stats.path_length_mm)
    ));
    if gp.dialect == Dialect::Mach3 {
        h.push("dwell P is in seconds: keep Mach3's 'dwell param in ms' setting off".to_string());
    }
    h
}

/// A sink that only counts.
pub(super) struct Null;
impl Write for Null {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

pub(super) fn new_emitter<'a>(out: &'a mut dyn Write, gp: &GcodeParams) -> Emitter<'a> {
    let (scale, decimals) = match gp.units {
        GcodeUnits::Mm => (1.0, 4),
        GcodeUnits::Inch => (1.0 / 25.4, 5),
    };
    Emitter {
        out,
        offset: [0.0; 2],
        lines: 0,
        scale,
        decimals,
        accel: gp.accel_mm_s2,
        rapid: gp.rapid_mm_min,
        pos: [None; 3],
        last_words: Default::default(),
        time_s: 0.0,
        length: 0.0,
        lo: [f64::INFINITY; 3],
        hi: [f64::NEG_INFINITY; 3],
    }
}

/// Write the program for `toolpath`, read a line at a time (reducing each with
/// `gp.tolerance_mm` as it is written when the toolpath is not reduced yet).
/// [`check_safety`] runs before any byte is written.
pub fn write_gcode(
    toolpath: &ToolpathView,
    facets: &FacetField,
    tool: &Tool,
    gp: &GcodeParams,
    limits: &MachineLimits,
    out: &mut impl Write,
) -> Result<GcodeStats, MachiningError> {
    check_safety(toolpath, tool, gp, limits)?;
    let tp = toolpath;
    let dropper = Dropper::new(facets, tool)?;
    let ctx = Ctx {
        tp,
        reduce: (tp.meta.reduced_tolerance_mm.is_none() && gp.tolerance_mm > 0.0)
            .then_some(gp.tolerance_mm),
        gp,
        dropper: &dropper,
        depth: facets.top_mm() - facets.bottom_mm(),
    };
    let io = |e: std::io::Error| MachiningError::Io(e.to_string());

    // Dry run for the figures the header states.
    let mut null = Null;
    let mut e = new_emitter(&mut null, gp);
    preamble(&mut e, gp).map_err(io)?;
    let figs = body(&mut e, &ctx).map_err(io)?;
    postamble(&mut e, gp).map_err(io)?;
    let mut stats = GcodeStats {
        lines_per_pass: figs.iter().map(|f| f.0).collect(),
        lines_total: e.lines,
        minutes_per_pass: figs.iter().map(|f| f.1 / 60.0).collect(),
        minutes_total: e.time_s / 60.0,
        path_length_mm: e.length,
        min_z_mm: e.lo[2],
        max_z_mm: e.hi[2],
        bounds: [e.lo, e.hi],
    };
    let n_header = header_lines(tp, tool, gp, limits, &stats).len() as u64;
    stats.lines_total += n_header;
    let header = header_lines(tp, tool, gp, limits, &stats);

    let mut w = std::io::BufWriter::with_capacity(1 << 16, out);
    let mut e = new_emitter(&mut w, gp);
    for h in &header {
        e.comment(h).map_err(io)?;
    }
    preamble(&mut e, gp).map_err(io)?;
    body(&mut e, &ctx).map_err(io)?;
    postamble(&mut e, gp).map_err(io)?;
    debug_assert_eq!(e.lines, stats.lines_total);
    drop(e);
    w.flush().map_err(io)?;
    Ok(stats)
}

#[cfg(test)]
#[path = "gcode_tests.rs"]
mod tests;
