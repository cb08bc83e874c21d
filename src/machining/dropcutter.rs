//! Exact drop-cutter against planar facets (paper §4: a conical bit cannot follow a
//! valley, so each tool position is the lowest tip z at which the tool does not cut below
//! the design anywhere under it — DESIGN.md "surface, toolpath").
//!
//! For a tool position c and a facet F (a plane h clipped to its square S), the tool touches
//! F at z = max over S ∩ D(c, reach) of g(x) = h(x) − f(|x − c|), f the tool profile. f is
//! convex and radially increasing for cone, ball and flat tools, so g is concave: its
//! maximum over the disk lies on the gradient ray of h at a closed-form radius (cone: the
//! uphill edge of the flat tip; ball: R·m/√(1+m²); flat: the rim). If that point is in S it
//! is the answer; otherwise the maximum is on the boundary of S ∩ D, i.e. on one of the four
//! square edges clipped to the disk (1-D concave maximisation, closed form per tool) or on
//! the disk's rim. No sampling: the result is exact up to rounding (≪ 0.1 µm).
//!
//! The tile is treated as **periodic** even for `repeat = [1, 1]`: near an edge the tool sees
//! the neighbouring copy's facets, because a panel is the tile repeated and a single tile
//! is cut from larger stock whose neighbourhood is what the tool would see in a panel.

use super::{grid_spacing, invalid, Axis, Direction, MachiningError, Milling, PassSet, PathParams};
use crate::types::{FacetField, Progress, Tool, ToolShape};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicUsize, Ordering};

mod blocks;

/// What a pass is for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PassKind {
    /// Z-level roughing at the given level (G-code frame).
    Rough { level_mm: f64 },
    /// Finishing raster: tool on the drop-cutter surface.
    Finish,
}

/// One raster pass: scan lines in cutting order, each a polyline of tool-tip points
/// `[x, y, z]` in the G-code frame (already reversed for zig-zag / one-way direction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pass {
    pub axis: Axis,
    pub kind: PassKind,
    /// Actual spacing of positions along a line (≤ the requested step).
    pub step_along_mm: f64,
    /// Actual spacing of the lines.
    pub step_across_mm: f64,
    /// Positions per line before point reduction.
    pub n_along: usize,
    pub lines: Vec<Vec<[f64; 3]>>,
}

/// The drop-cutter result for a panel (tile × repeat).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Toolpath {
    pub passes: Vec<Pass>,
    /// Facets steeper than the flank can cut (index `y * w + x` in the tile); material is
    /// left on them.
    pub steep_facets: Vec<usize>,
    /// Design z of the G-code Z = 0 (the design's top): design z = G-code z + `top_mm`.
    pub top_mm: f64,
    /// Panel size in x and y (tile size × repeat).
    pub size_mm: [f64; 2],
    /// Tool positions computed (all passes), for throughput figures.
    pub positions: u64,
    /// `Some(tol)` when the lines were reduced with [`super::reduce_toolpath`].
    pub reduced_tolerance_mm: Option<f64>,
}

impl Toolpath {
    /// Lowest and highest tip z over all points (G-code frame).
    pub fn z_range(&self) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for pt in self.passes.iter().flat_map(|p| p.lines.iter().flatten()) {
            lo = lo.min(pt[2]);
            hi = hi.max(pt[2]);
        }
        (lo, hi)
    }
}

/// Radial tool profile in the form the closed forms need.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Prof {
    /// f(r) = max(0, r − a) / tan(half angle); `t` = tan(half angle).
    Cone { a: f64, t: f64 },
    /// f(r) = R − √(R² − r²).
    Ball { r: f64 },
    /// f(r) = 0.
    Flat,
}

/// A tool reduced to its profile and reach (the radius beyond which it cannot touch).
/// For ball and flat tools the reach is capped at D/2: the shank above the cutting part is
/// assumed no wider than the cutter, so nothing outside D/2 is touched.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cutter {
    pub prof: Prof,
    pub reach: f64,
}

impl Cutter {
    pub fn from_tool(tool: &Tool) -> Result<Cutter, MachiningError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(tool.max_radius_mm) {
            return Err(invalid(
                "tool",
                format!("max radius {} mm must be positive", tool.max_radius_mm),
            ));
        }
        match tool.shape {
            ToolShape::Cone {
                included_angle_deg,
                tip_diameter_mm,
            } => {
                if !(included_angle_deg.is_finite()
                    && included_angle_deg > 0.0
                    && included_angle_deg < 180.0)
                {
                    return Err(invalid(
                        "tool",
                        format!("cone angle {included_angle_deg}° must be in (0, 180)"),
                    ));
                }
                if !(tip_diameter_mm.is_finite()
                    && tip_diameter_mm >= 0.0
                    && tip_diameter_mm / 2.0 <= tool.max_radius_mm)
                {
                    return Err(invalid(
                        "tool",
                        format!(
                            "tip diameter {tip_diameter_mm} mm must be in [0, 2·max radius {} mm]",
                            tool.max_radius_mm
                        ),
                    ));
                }
                Ok(Cutter {
                    prof: Prof::Cone {
                        a: tip_diameter_mm / 2.0,
                        t: (included_angle_deg / 2.0).to_radians().tan(),
                    },
                    reach: tool.max_radius_mm,
                })
            }
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                if !pos(diameter_mm) {
                    return Err(invalid(
                        "tool",
                        format!("diameter {diameter_mm} mm must be positive"),
                    ));
                }
                let r = diameter_mm / 2.0;
                let prof = if matches!(tool.shape, ToolShape::Ball { .. }) {
                    Prof::Ball { r }
                } else {
                    Prof::Flat
                };
                Ok(Cutter {
                    prof,
                    reach: r.min(tool.max_radius_mm),
                })
            }
        }
    }

    /// Profile height at radius r ≤ reach (r is clamped to the reach against rounding).
    #[inline]
    pub fn f(&self, r: f64) -> f64 {
        let r = r.min(self.reach);
        match self.prof {
            Prof::Cone { a, t } => (r - a).max(0.0) / t,
            Prof::Ball { r: rb } => rb - (rb * rb - r * r).max(0.0).sqrt(),
            Prof::Flat => 0.0,
        }
    }

    /// Profile height, `INFINITY` beyond the reach.
    #[inline]
    pub fn f_or_inf(&self, r: f64) -> f64 {
        if r > self.reach {
            f64::INFINITY
        } else {
            self.f(r)
        }
    }

    /// Largest radius at which the profile is still below `d` (capped at the reach):
    /// points farther away are raised by ≥ d and cannot beat a candidate d lower than them.
    #[inline]
    pub fn radius_for_depth(&self, d: f64) -> f64 {
        let d = d.max(0.0);
        let r = match self.prof {
            Prof::Cone { a, t } => a + d * t,
            Prof::Ball { r } => {
                if d >= r {
                    r
                } else {
                    (2.0 * r * d - d * d).max(0.0).sqrt()
                }
            }
            Prof::Flat => self.reach,
        };
        r.min(self.reach)
    }

    /// Distance along the uphill direction of a plane with gradient magnitude m at which
    /// h − f is largest over the disk (the unconstrained maximiser of the concave g).
    #[inline]
    fn best_offset(&self, m: f64) -> f64 {
        if m <= 0.0 {
            return 0.0;
        }
        let r = match self.prof {
            Prof::Cone { a, t } => {
                if m * t > 1.0 {
                    self.reach
                } else {
                    a
                }
            }
            Prof::Ball { r } => r * m / (1.0 + m * m).sqrt(),
            Prof::Flat => self.reach,
        };
        r.min(self.reach)
    }

    /// Unconstrained maximiser u* (offset from the foot point) of s·u − f(√(e² + u²)) on a
    /// line at distance e from the axis, along which the plane rises with slope s.
    #[inline]
    fn edge_argmax(&self, s: f64, e: f64) -> f64 {
        if s == 0.0 {
            return 0.0;
        }
        let sign = s.signum();
        let sa = s.abs();
        match self.prof {
            Prof::Cone { a, t } => {
                let rho = sa * t; // s / k with k = 1/t
                if rho >= 1.0 {
                    return sign * f64::INFINITY;
                }
                let tau = e * rho / (1.0 - rho * rho).sqrt();
                let b = (a * a - e * e).max(0.0).sqrt();
                sign * tau.max(b)
            }
            Prof::Ball { r } => {
                let rho = (r * r - e * e).max(0.0).sqrt();
                sign * rho * sa / (1.0 + sa * sa).sqrt()
            }
            Prof::Flat => sign * f64::INFINITY,
        }
    }
}

/// Per-facet data precomputed once: the plane, its bounds and the tool's best offset.
#[derive(Debug, Clone, Copy)]
struct FacetData {
    x0: f64,
    y0: f64,
    /// Plane z = z0 + p·x + q·y in tile coordinates.
    z0: f64,
    p: f64,
    q: f64,
    /// Highest corner.
    hmax: f64,
    /// Offset of the unconstrained maximiser from the tool axis, and f at it.
    offx: f64,
    offy: f64,
    f_off: f64,
}

/// Drop-cutter engine for one field and one tool (precomputed, shareable across threads).
pub(crate) struct Dropper {
    facets: Vec<FacetData>,
    blocks: blocks::BlockMax,
    w: usize,
    h: usize,
    s: f64,
    pub cutter: Cutter,
    pub top: f64,
}

impl Dropper {
    pub fn new(field: &FacetField, tool: &Tool) -> Result<Dropper, MachiningError> {
        super::check_facets(field)?;
        let cutter = Cutter::from_tool(tool)?;
        let s = field.facet_size_mm;
        let facets = (0..field.w * field.h)
            .map(|i| {
                let (fx, fy) = ((i % field.w) as f64, (i / field.w) as f64);
                let (p, q) = (field.p[i], field.q[i]);
                let (x0, y0) = (fx * s, fy * s);
                let z0 = field.z_mm[i] - p * (x0 + 0.5 * s) - q * (y0 + 0.5 * s);
                let m = p.hypot(q);
                let d = cutter.best_offset(m);
                let (offx, offy) = if m > 0.0 {
                    (d * p / m, d * q / m)
                } else {
                    (0.0, 0.0)
                };
                FacetData {
                    x0,
                    y0,
                    z0,
                    p,
                    q,
                    hmax: field.z_mm[i] + (p.abs() + q.abs()) * 0.5 * s,
                    offx,
                    offy,
                    f_off: cutter.f(d),
                }
            })
            .collect::<Vec<_>>();
        Ok(Dropper {
            blocks: blocks::BlockMax::new(&facets, field.w, field.h),
            facets,
            w: field.w,
            h: field.h,
            s,
            cutter,
            top: field.top_mm(),
        })
    }

    /// Height of the periodic design surface at (x, y).
    #[inline]
    fn design_height(&self, x: f64, y: f64) -> f64 {
        let ix = (x / self.s).floor() as i64;
        let iy = (y / self.s).floor() as i64;
        let (jx, jy) = (ix.rem_euclid(self.w as i64), iy.rem_euclid(self.h as i64));
        let fd = &self.facets[jy as usize * self.w + jx as usize];
        let lx = x - (ix - jx) as f64 * self.s;
        let ly = y - (iy - jy) as f64 * self.s;
        fd.z0 + fd.p * lx + fd.q * ly
    }

    /// Exact touch height of the tool at axis (cx, cy) against one facet, if it can beat
    /// `best`. Coordinates are already shifted into the facet's tile copy.
    #[inline]
    fn touch(&self, fd: &FacetData, cx: f64, cy: f64, best: f64) -> f64 {
        let c = &self.cutter;
        let (x1, y1) = (fd.x0 + self.s, fd.y0 + self.s);
        let ddx = (fd.x0 - cx).max(cx - x1).max(0.0);
        let ddy = (fd.y0 - cy).max(cy - y1).max(0.0);
        let dist2 = ddx * ddx + ddy * ddy;
        if dist2 > c.reach * c.reach {
            return f64::NEG_INFINITY;
        }
        // Early out: the facet's highest corner, lowered by the profile at the nearest
        // point of the square, cannot beat the current best.
        if fd.hmax - c.f(dist2.sqrt()) <= best {
            return f64::NEG_INFINITY;
        }
        let plane = |x: f64, y: f64| fd.z0 + fd.p * x + fd.q * y;
        let (sx, sy) = (cx + fd.offx, cy + fd.offy);
        if sx >= fd.x0 && sx <= x1 && sy >= fd.y0 && sy <= y1 {
            return plane(sx, sy) - fd.f_off;
        }
        let mut out = f64::NEG_INFINITY;
        let r2 = c.reach * c.reach;
        // Edges along x (y = y0, y1): slope p; foot point at x = cx, distance e = |y − cy|.
        for ye in [fd.y0, y1] {
            let e = (ye - cy).abs();
            if e > c.reach {
                continue;
            }
            let half = (r2 - e * e).max(0.0).sqrt();
            let (lo, hi) = ((cx - half).max(fd.x0), (cx + half).min(x1));
            if lo > hi {
                continue;
            }
            let x = (cx + c.edge_argmax(fd.p, e)).clamp(lo, hi);
            let r = (x - cx).hypot(e);
            out = out.max(plane(x, ye) - c.f(r));
        }
        // Edges along y (x = x0, x1): slope q.
        for xe in [fd.x0, x1] {
            let e = (xe - cx).abs();
            if e > c.reach {
                continue;
            }
            let half = (r2 - e * e).max(0.0).sqrt();
            let (lo, hi) = ((cy - half).max(fd.y0), (cy + half).min(y1));
            if lo > hi {
                continue;
            }
            let y = (cy + c.edge_argmax(fd.q, e)).clamp(lo, hi);
            let r = (y - cy).hypot(e);
            out = out.max(plane(xe, y) - c.f(r));
        }
        // The rim of the reach disk, in the uphill direction.
        let m = fd.p.hypot(fd.q);
        if m > 0.0 {
            let (rx, ry) = (cx + c.reach * fd.p / m, cy + c.reach * fd.q / m);
            if rx >= fd.x0 && rx <= x1 && ry >= fd.y0 && ry <= y1 {
                out = out.max(plane(rx, ry) - c.f(c.reach));
            }
        }
        out
    }
}

/// Facets steeper than the flank can cut (`Tool::max_cuttable_slope_deg`).
pub fn steep_facets(field: &FacetField, tool: &Tool) -> Vec<usize> {
    let lim = tool.max_cuttable_slope_deg();
    (0..field.p.len().min(field.q.len()))
        .filter(|&i| field.p[i].hypot(field.q[i]).atan().to_degrees() > lim)
        .collect()
}

/// One scan line to compute: pass axis, line index, and whether it is cut backwards.
struct LineJob {
    pass: usize,
    across: f64,
    reverse: bool,
}

struct PassPlan {
    axis: Axis,
    kind: super::PassKind,
    n_along: usize,
    along: f64,
    across: f64,
    /// For roughing: (stock to leave, level).
    rough: Option<(f64, f64)>,
}

fn check_params(p: &PathParams) -> Result<(), MachiningError> {
    for (name, v) in [
        ("step_along_mm", p.step_along_mm),
        ("step_across_mm", p.step_across_mm),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(invalid(
                "path parameter",
                format!("{name} = {v} must be > 0"),
            ));
        }
    }
    if p.repeat[0] == 0 || p.repeat[1] == 0 {
        return Err(invalid(
            "path parameter",
            format!("repeat {:?} must be at least [1, 1]", p.repeat),
        ));
    }
    if let Some(r) = &p.roughing {
        for (name, v) in [
            ("roughing.stepdown_mm", r.stepdown_mm),
            ("roughing.stepover_mm", r.stepover_mm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    "path parameter",
                    format!("{name} = {v} must be > 0"),
                ));
            }
        }
        if !(r.stock_to_leave_mm.is_finite() && r.stock_to_leave_mm >= 0.0) {
            return Err(invalid(
                "path parameter",
                format!(
                    "roughing.stock_to_leave_mm = {} must be ≥ 0",
                    r.stock_to_leave_mm
                ),
            ));
        }
    }
    Ok(())
}

/// Upper bound on tool positions, so a typo in a step cannot exhaust memory.
const MAX_POSITIONS: f64 = 4.0e9;

/// Drop-cutter over every scan line of every pass, full resolution (one point per tool
/// position). Lines are computed in parallel but each independently, so the result is
/// identical for any thread count.
pub fn drop_cutter(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    run(field, tool, params, None, progress)
}

/// As [`drop_cutter`], but each line is reduced (see [`super::reduce_line`]) right after it
/// is computed, so memory stays proportional to the reduced program (big panels).
pub fn drop_cutter_reduced(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    tolerance_mm: f64,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    if !(tolerance_mm.is_finite() && tolerance_mm >= 0.0) {
        return Err(invalid(
            "tolerance",
            format!("{tolerance_mm} mm must be ≥ 0"),
        ));
    }
    run(field, tool, params, Some(tolerance_mm), progress)
}

fn run(
    field: &FacetField,
    tool: &Tool,
    params: &PathParams,
    tol: Option<f64>,
    progress: &Progress,
) -> Result<Toolpath, MachiningError> {
    check_params(params)?;
    let dropper = Dropper::new(field, tool)?;
    let s = field.facet_size_mm;
    let size = [
        field.w as f64 * s * params.repeat[0] as f64,
        field.h as f64 * s * params.repeat[1] as f64,
    ];
    let top = dropper.top;

    // Plan passes: optional roughing levels (x lines), then x and/or y finishing.
    let mut plans: Vec<PassPlan> = Vec::new();
    if let Some(r) = &params.roughing {
        let depth = top - field.bottom_mm() - r.stock_to_leave_mm;
        let levels = (depth / r.stepdown_mm - 1e-9).ceil().max(0.0) as usize;
        if levels > 10_000 {
            return Err(invalid(
                "path parameter",
                format!("roughing would need {levels} levels"),
            ));
        }
        let (na, da) = grid_spacing(size[0], params.step_along_mm);
        let (_, dc) = grid_spacing(size[1], r.stepover_mm);
        for l in 1..=levels {
            let level = -(l as f64 * r.stepdown_mm);
            plans.push(PassPlan {
                axis: Axis::X,
                kind: super::PassKind::Rough { level_mm: level },
                n_along: na + 1,
                along: da,
                across: dc,
                rough: Some((r.stock_to_leave_mm, level)),
            });
        }
    }
    let axes: &[Axis] = match params.passes {
        PassSet::X => &[Axis::X],
        PassSet::Y => &[Axis::Y],
        PassSet::Both => &[Axis::X, Axis::Y],
    };
    for &axis in axes {
        let (la, lc) = match axis {
            Axis::X => (size[0], size[1]),
            Axis::Y => (size[1], size[0]),
        };
        let (na, da) = grid_spacing(la, params.step_along_mm);
        let (_, dc) = grid_spacing(lc, params.step_across_mm);
        plans.push(PassPlan {
            axis,
            kind: super::PassKind::Finish,
            n_along: na + 1,
            along: da,
            across: dc,
            rough: None,
        });
    }

    let mut jobs = Vec::new();
    let mut total_pos = 0f64;
    for (pi, plan) in plans.iter().enumerate() {
        let lc = match plan.axis {
            Axis::X => size[1],
            Axis::Y => size[0],
        };
        let n_lines = (lc / plan.across).round() as usize + 1;
        total_pos += n_lines as f64 * plan.n_along as f64;
        for j in 0..n_lines {
            let reverse = match params.direction {
                Direction::ZigZag => j % 2 == 1,
                Direction::OneWay => match (plan.axis, params.milling) {
                    (Axis::X, Milling::Climb) | (Axis::Y, Milling::Conventional) => false,
                    (Axis::X, Milling::Conventional) | (Axis::Y, Milling::Climb) => true,
                },
            };
            jobs.push(LineJob {
                pass: pi,
                across: j as f64 * plan.across,
                reverse,
            });
        }
    }
    if total_pos > MAX_POSITIONS {
        return Err(invalid(
            "path parameter",
            format!("{total_pos:.0} tool positions exceed the limit {MAX_POSITIONS:.0}"),
        ));
    }

    // Roughing needs the finishing surface on its own (coarser) line set; compute it per
    // line like the rest.
    let done = AtomicUsize::new(0);
    let n_jobs = jobs.len().max(1);
    let lines: Option<Vec<Vec<[f64; 3]>>> = jobs
        .par_iter()
        .map(|job| {
            if progress.cancelled() {
                return None;
            }
            let plan = &plans[job.pass];
            let mut pts = Vec::with_capacity(plan.n_along);
            for k in 0..plan.n_along {
                let kk = if job.reverse { plan.n_along - 1 - k } else { k };
                let a = kk as f64 * plan.along;
                let (x, y) = match plan.axis {
                    Axis::X => (a, job.across),
                    Axis::Y => (job.across, a),
                };
                let mut z = dropper.drop_at(x, y) - top;
                if let Some((leave, level)) = plan.rough {
                    z = (z + leave).max(level);
                }
                pts.push([x, y, z]);
            }
            let pts = match tol {
                Some(t) => super::toolpath::reduce_line(&pts, t),
                None => pts,
            };
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if d & 63 == 0 || d == n_jobs {
                (progress.report)(d as f64 / n_jobs as f64);
            }
            Some(pts)
        })
        .collect();
    let lines = lines.ok_or(MachiningError::Cancelled)?;

    let mut passes: Vec<Pass> = plans
        .iter()
        .map(|p| Pass {
            axis: p.axis,
            kind: p.kind,
            step_along_mm: p.along,
            step_across_mm: p.across,
            n_along: p.n_along,
            lines: Vec::new(),
        })
        .collect();
    for (job, line) in jobs.iter().zip(lines) {
        passes[job.pass].lines.push(line);
    }
    Ok(Toolpath {
        passes,
        steep_facets: steep_facets(field, tool),
        top_mm: top,
        size_mm: size,
        positions: total_pos as u64,
        reduced_tolerance_mm: tol,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::types::no_progress;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    pub(crate) fn random_field(
        rng: &mut Pcg64,
        w: usize,
        h: usize,
        s: f64,
        smax: f64,
    ) -> FacetField {
        let n = w * h;
        FacetField {
            w,
            h,
            facet_size_mm: s,
            p: (0..n).map(|_| rng.gen_range(-smax..smax)).collect(),
            q: (0..n).map(|_| rng.gen_range(-smax..smax)).collect(),
            z_mm: (0..n).map(|_| rng.gen_range(0.0..0.5)).collect(),
        }
    }

    pub(crate) fn random_tool(rng: &mut Pcg64, kind: usize) -> Tool {
        match kind {
            0 => Tool {
                shape: ToolShape::Cone {
                    included_angle_deg: rng.gen_range(30.0..120.0),
                    tip_diameter_mm: if rng.gen_bool(0.2) {
                        0.0
                    } else {
                        rng.gen_range(0.0..0.3)
                    },
                },
                flute_length_mm: 5.0,
                max_radius_mm: rng.gen_range(0.4..1.2),
            },
            1 => {
                let d = rng.gen_range(0.3..1.5);
                Tool {
                    shape: ToolShape::Ball { diameter_mm: d },
                    flute_length_mm: 5.0,
                    max_radius_mm: d / 2.0,
                }
            }
            _ => {
                let d = rng.gen_range(0.2..1.0);
                Tool {
                    shape: ToolShape::Flat { diameter_mm: d },
                    flute_length_mm: 5.0,
                    max_radius_mm: d / 2.0,
                }
            }
        }
    }

    /// Reach used by the brute force, from the tool definition alone.
    fn brute_reach(tool: &Tool) -> f64 {
        match tool.shape {
            ToolShape::Cone { .. } => tool.max_radius_mm,
            ToolShape::Ball { diameter_mm } | ToolShape::Flat { diameter_mm } => {
                tool.max_radius_mm.min(diameter_mm / 2.0)
            }
        }
    }

    /// Brute force: per facet copy within reach, sample the closed square on a 21×21 grid
    /// (spacing s/20 ≤ step/4), then, for facets whose coarse maximum is close to the best,
    /// refine: 17×17 grids around the best sample over a window starting at ±6 coarse cells
    /// and shrinking 3× per round (coarse-to-fine on the concave per-facet problem).
    /// Returns (max over the coarse samples, refined max); both are design points, so the
    /// refined max is a lower bound of the exact touch height.
    fn brute_drop(field: &FacetField, tool: &Tool, cx: f64, cy: f64) -> (f64, f64) {
        let s = field.facet_size_mm;
        let reach = brute_reach(tool);
        let g = |i: usize, x: f64, y: f64, ox: f64, oy: f64| {
            let r = (x - cx).hypot(y - cy);
            if r > reach {
                f64::NEG_INFINITY
            } else {
                field.plane_height(i, x - ox, y - oy) - tool.profile(r)
            }
        };
        let k = 20;
        // (facet, offset, square origin, best sample, value)
        let mut cands = Vec::new();
        let mut coarse = f64::NEG_INFINITY;
        for iy in ((cy - reach) / s).floor() as i64..=((cy + reach) / s).floor() as i64 {
            for ix in ((cx - reach) / s).floor() as i64..=((cx + reach) / s).floor() as i64 {
                let jx = ix.rem_euclid(field.w as i64);
                let jy = iy.rem_euclid(field.h as i64);
                let i = (jy as usize) * field.w + jx as usize;
                let (ox, oy) = ((ix - jx) as f64 * s, (iy - jy) as f64 * s);
                let (x0, y0) = (ix as f64 * s, iy as f64 * s);
                let (mut bx, mut by, mut bv) = (x0, y0, f64::NEG_INFINITY);
                for b in 0..=k {
                    for a in 0..=k {
                        let (x, y) = (x0 + a as f64 * s / k as f64, y0 + b as f64 * s / k as f64);
                        let v = g(i, x, y, ox, oy);
                        if v > bv {
                            (bx, by, bv) = (x, y, v);
                        }
                    }
                }
                coarse = coarse.max(bv);
                if bv > f64::NEG_INFINITY {
                    cands.push((i, ox, oy, x0, y0, bx, by, bv));
                }
            }
        }
        let mut fine = coarse;
        for &(i, ox, oy, x0, y0, mut bx, mut by, mut bv) in &cands {
            if bv < coarse - 0.25 {
                continue;
            }
            let mut h = 6.0 * s / k as f64;
            for _ in 0..10 {
                let (cx0, cy0) = (bx, by);
                for b in -8..=8 {
                    for a in -8..=8 {
                        let x = (cx0 + a as f64 * h / 8.0).clamp(x0, x0 + s);
                        let y = (cy0 + b as f64 * h / 8.0).clamp(y0, y0 + s);
                        let v = g(i, x, y, ox, oy);
                        if v > bv {
                            (bx, by, bv) = (x, y, v);
                        }
                    }
                }
                h /= 3.0;
            }
            fine = fine.max(bv);
        }
        // Circles where g has a ridge and grid search converges badly: the rim of the reach
        // disk (flat and steep-cone maxima) and, for a cone, the edge of the tip flat.
        // 4000 angles each, then a refinement around the best angle.
        let mut radii = vec![reach];
        if let ToolShape::Cone {
            tip_diameter_mm, ..
        } = tool.shape
        {
            radii.push((tip_diameter_mm / 2.0).min(reach));
        }
        for rad in radii {
            let ring = |th: f64| {
                let (x, y) = (cx + rad * th.cos(), cy + rad * th.sin());
                field.height_at(x, y) - tool.profile(rad)
            };
            let n = 2000;
            let dth = std::f64::consts::TAU / n as f64;
            let (mut bt, mut bv) = (0.0, f64::NEG_INFINITY);
            for a in 0..n {
                let v = ring(a as f64 * dth);
                if v > bv {
                    (bt, bv) = (a as f64 * dth, v);
                }
            }
            for a in -200..=200 {
                bv = bv.max(ring(bt + a as f64 * dth / 100.0));
            }
            fine = fine.max(bv);
        }
        (coarse, fine)
    }

    #[test]
    fn matches_brute_force_on_random_fields() {
        let mut rng = Pcg64::seed_from_u64(2009);
        let mut worst_gap = 0.0f64;
        for case in 0..200 {
            let kind = case % 3;
            let field = random_field(&mut rng, 4, 4, 1.0, if case % 2 == 0 { 0.4 } else { 1.5 });
            let tool = random_tool(&mut rng, kind);
            let params = PathParams {
                step_along_mm: 0.3,
                step_across_mm: 0.3,
                passes: PassSet::X,
                ..PathParams::default()
            };
            let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
            let top = field.top_mm();
            let lines = &tp.passes[0].lines;
            assert_eq!(lines.len(), 15, "lines cover 0..=4 mm");
            for (li, line) in lines.iter().enumerate() {
                // Only every third line, to keep the debug run short.
                if (li + case) % 3 != 0 {
                    continue;
                }
                for pt in line {
                    let z = pt[2] + top;
                    let (coarse, fine) = brute_drop(&field, &tool, pt[0], pt[1]);
                    assert!(
                        z >= fine - 1e-9 && z >= coarse - 1e-9,
                        "case {case} {:?}: gouge: drop {z} < brute {fine} at {pt:?}",
                        tool.shape
                    );
                    let gap = z - fine;
                    worst_gap = worst_gap.max(gap);
                    assert!(
                        gap < 1e-4,
                        "case {case} {:?}: drop {z} does not touch (brute {fine}) at {pt:?}",
                        tool.shape
                    );
                }
            }
        }
        assert!(worst_gap >= 0.0);
    }

    #[test]
    fn cone_in_symmetric_valley_stops_at_flank() {
        // Two facets forming a V valley: p = -0.5 then +0.5; a 90° cone with a sharp tip
        // (flank slope 1) reaches the valley bottom; a 30° cone too. With tip flat a the
        // tool stands a·0.5 above the bottom.
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![-0.5, 0.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.25, 0.25],
        };
        for (angle, tip) in [(90.0, 0.0), (30.0, 0.0), (60.0, 0.2)] {
            let tool = Tool {
                shape: ToolShape::Cone {
                    included_angle_deg: angle,
                    tip_diameter_mm: tip,
                },
                flute_length_mm: 3.0,
                max_radius_mm: 2.0,
            };
            let d = Dropper::new(&field, &tool).unwrap();
            let z = d.drop_at(1.0, 0.5);
            assert!((z - 0.5 * tip / 2.0).abs() < 1e-12, "angle {angle}: {z}");
            // On the flank away from the valley the tip sits on the design.
            let z2 = d.drop_at(1.7, 0.5);
            assert!(z2 >= field.height_at(1.7, 0.5) - 1e-12);
        }
    }

    #[test]
    fn periodic_neighbour_is_seen_at_the_edge() {
        // A high facet at x = w−1 must lift the tool at x = 0 (periodic tile).
        let field = FacetField {
            w: 3,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.0; 3],
            q: vec![0.0; 3],
            z_mm: vec![0.0, 0.0, 1.0],
        };
        let tool = Tool {
            shape: ToolShape::Flat { diameter_mm: 0.5 },
            flute_length_mm: 3.0,
            max_radius_mm: 0.25,
        };
        let d = Dropper::new(&field, &tool).unwrap();
        assert_eq!(d.drop_at(0.1, 0.5), 1.0);
        assert_eq!(d.drop_at(0.3, 0.5), 0.0);
    }

    #[test]
    fn lines_cover_edges_zigzag_and_one_way() {
        let mut rng = Pcg64::seed_from_u64(1);
        let field = random_field(&mut rng, 3, 2, 1.0, 0.3);
        let tool = random_tool(&mut rng, 0);
        let mut params = PathParams {
            step_along_mm: 0.25,
            step_across_mm: 0.4,
            repeat: [2, 1],
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        assert_eq!(tp.passes.len(), 2);
        let px = &tp.passes[0];
        assert_eq!(px.axis, Axis::X);
        assert_eq!(px.lines[0][0][0], 0.0);
        assert!((px.lines[0].last().unwrap()[0] - 6.0).abs() < 1e-12);
        assert!(
            (px.lines[1][0][0] - 6.0).abs() < 1e-12,
            "zig-zag reverses line 1"
        );
        assert!((px.lines.last().unwrap()[0][1] - 2.0).abs() < 1e-12);
        assert_eq!(px.n_along, 25);
        let py = &tp.passes[1];
        assert_eq!(py.axis, Axis::Y);
        assert!((py.lines.last().unwrap()[0][0] - 6.0).abs() < 1e-12);
        params.direction = Direction::OneWay;
        params.milling = Milling::Climb;
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        assert!(tp.passes[0].lines.iter().all(|l| l[0][0] == 0.0));
        assert!(tp.passes[1].lines.iter().all(|l| l[0][1] > 1.9));
    }

    #[test]
    fn deterministic_across_thread_counts_and_cancellable() {
        let mut rng = Pcg64::seed_from_u64(3);
        let field = random_field(&mut rng, 5, 5, 1.0, 0.6);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.1,
            ..PathParams::default()
        };
        let run_with = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap())
        };
        let a = postcard::to_allocvec(&run_with(1)).unwrap();
        let b = postcard::to_allocvec(&run_with(2)).unwrap();
        assert_eq!(a, b);
        let flag = std::sync::atomic::AtomicBool::new(true);
        let sink = |_f: f64| {};
        let prog = Progress {
            cancel: &flag,
            report: &sink,
        };
        assert_eq!(
            drop_cutter(&field, &tool, &params, &prog),
            Err(MachiningError::Cancelled)
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut rng = Pcg64::seed_from_u64(4);
        let field = random_field(&mut rng, 2, 2, 1.0, 0.3);
        let tool = random_tool(&mut rng, 0);
        let bad = PathParams {
            step_along_mm: 0.0,
            ..PathParams::default()
        };
        assert!(no_progress(|p| drop_cutter(&field, &tool, &bad, p)).is_err());
        let mut f2 = field.clone();
        f2.p.pop();
        assert!(no_progress(|p| drop_cutter(&f2, &tool, &PathParams::default(), p)).is_err());
        let t2 = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 190.0,
                tip_diameter_mm: 0.1,
            },
            ..tool
        };
        assert!(no_progress(|p| drop_cutter(&field, &t2, &PathParams::default(), p)).is_err());
    }

    #[test]
    fn roughing_levels_stay_above_finish_plus_stock() {
        let mut rng = Pcg64::seed_from_u64(6);
        let field = random_field(&mut rng, 3, 3, 1.0, 0.5);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.1,
            step_across_mm: 0.1,
            roughing: Some(super::super::Roughing {
                stepdown_mm: 0.3,
                stock_to_leave_mm: 0.05,
                stepover_mm: 0.2,
            }),
            ..PathParams::default()
        };
        let tp = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let d = Dropper::new(&field, &tool).unwrap();
        let depth = field.top_mm() - field.bottom_mm() - 0.05;
        let levels = (depth / 0.3).ceil() as usize;
        assert_eq!(tp.passes.len(), levels + 2);
        for (k, pass) in tp.passes[..levels].iter().enumerate() {
            let PassKind::Rough { level_mm } = pass.kind else {
                panic!("pass {k} should rough")
            };
            assert!((level_mm + 0.3 * (k + 1) as f64).abs() < 1e-12);
            assert!((pass.step_across_mm - 0.2).abs() < 1e-12);
            for pt in pass.lines.iter().flatten() {
                let finish = d.drop_at(pt[0], pt[1]) - d.top;
                assert!(pt[2] >= level_mm - 1e-12);
                assert!(pt[2] >= finish + 0.05 - 1e-12);
                assert!(pt[2] == level_mm || (pt[2] - finish - 0.05).abs() < 1e-12);
            }
        }
        assert!(matches!(tp.passes[levels].kind, PassKind::Finish));
    }

    #[test]
    fn reduced_run_equals_reducing_the_full_run() {
        let mut rng = Pcg64::seed_from_u64(10);
        let field = random_field(&mut rng, 4, 4, 1.0, 0.4);
        let tool = random_tool(&mut rng, 0);
        let params = PathParams {
            step_along_mm: 0.05,
            step_across_mm: 0.2,
            ..PathParams::default()
        };
        let full = no_progress(|p| drop_cutter(&field, &tool, &params, p)).unwrap();
        let red = no_progress(|p| drop_cutter_reduced(&field, &tool, &params, 1e-4, p)).unwrap();
        assert_eq!(red, super::super::reduce_toolpath(&full, 1e-4).unwrap());
        let kept: usize = red
            .passes
            .iter()
            .flat_map(|p| &p.lines)
            .map(|l| l.len())
            .sum();
        let all: usize = full
            .passes
            .iter()
            .flat_map(|p| &p.lines)
            .map(|l| l.len())
            .sum();
        assert!(kept * 3 < all, "reduction keeps {kept} of {all}");
    }

    #[test]
    fn steep_facets_flagged() {
        let field = FacetField {
            w: 2,
            h: 1,
            facet_size_mm: 1.0,
            p: vec![0.2, 3.5],
            q: vec![0.0, 0.0],
            z_mm: vec![0.0, 0.0],
        };
        let tool = Tool {
            shape: ToolShape::Cone {
                included_angle_deg: 38.0,
                tip_diameter_mm: 0.1,
            },
            flute_length_mm: 3.0,
            max_radius_mm: 1.0,
        };
        assert_eq!(steep_facets(&field, &tool), vec![1]);
    }
}
