//! Safety checks run by [`super::write_gcode`] before any byte is written: a program that
//! breaks a machine or tool limit is refused with an error that names the limit and the
//! values, never written and left for the operator to discover.

use super::stream::{PassKind, ToolpathView};
use super::{GcodeParams, MachineLimits, MachiningError};
use crate::types::{Tool, ToolShape};

fn fail(limit: &str, message: String) -> MachiningError {
    MachiningError::Safety {
        limit: limit.to_string(),
        message,
    }
}

/// Cutting width of the tool at depth d below its tip: cone tip + 2·d·tan(half angle)
/// (capped by the shank), ball 2·√(R² − (R − d)²) (D beyond R), flat D.
pub fn cutting_width_mm(tool: &Tool, depth_mm: f64) -> f64 {
    let d = depth_mm.max(0.0);
    match tool.shape {
        ToolShape::Cone {
            included_angle_deg,
            tip_diameter_mm,
        } => (tip_diameter_mm + 2.0 * d * (included_angle_deg / 2.0).to_radians().tan())
            .min(2.0 * tool.max_radius_mm),
        ToolShape::Ball { diameter_mm } => {
            let r = diameter_mm / 2.0;
            if d >= r {
                diameter_mm
            } else {
                2.0 * (r * r - (r - d) * (r - d)).max(0.0).sqrt()
            }
        }
        ToolShape::Flat { diameter_mm } => diameter_mm,
    }
}

/// Check the program against the machine, the stock and the tool:
/// - feeds: 0 < plunge, feed ≤ `max_feed_mm_min`; rapid, acceleration, spindle speed > 0;
///   safe Z > 0; tolerance ≥ 0;
/// - envelope: the panel (tile × repeat) fits in envelope x/y, and the Z travel from safe Z
///   down to the deepest point fits in envelope z;
/// - depth: never below `floor_mm` nor below the stock bottom (−`stock_thickness_mm`);
///   the deepest cut below the stock top (Z = 0) is at most the flute length;
/// - stepover: each pass's line spacing is at most the tool's cutting width at the depth
///   that pass cuts (finishing: its deepest point below the stock top Z = 0; roughing: the
///   slab from the previous level down to this one), otherwise ridges of uncut stock remain.
///   For a cone this is tip + 2·depth·tan(half angle), not the tip alone: a stepover larger
///   than the tip is legal but leaves scallops of height (stepover − tip)/2·cot(half angle)
///   on flat regions, which the as-milled surface shows.
pub fn check_safety(
    toolpath: &ToolpathView,
    tool: &Tool,
    gp: &GcodeParams,
    limits: &MachineLimits,
) -> Result<(), MachiningError> {
    let max_feed = limits.max_feed_mm_min;
    if !(max_feed.is_finite() && max_feed > 0.0) {
        return Err(fail(
            "max_feed",
            format!("the machine's max_feed {max_feed} mm/min must be positive"),
        ));
    }
    for (name, v) in [
        ("feed", gp.feed_mm_min),
        ("plunge feed", gp.plunge_feed_mm_min),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(fail(name, format!("{name} {v} mm/min must be positive")));
        }
        if v > max_feed {
            return Err(fail(
                "max_feed",
                format!("{name} {v} mm/min exceeds the machine's max_feed {max_feed} mm/min"),
            ));
        }
    }
    for (name, v, unit) in [
        ("rapid rate", gp.rapid_mm_min, "mm/min"),
        ("acceleration", gp.accel_mm_s2, "mm/s²"),
        ("spindle speed", gp.spindle_rpm, "rpm"),
        ("safe Z", gp.safe_z_mm, "mm"),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(fail(name, format!("{name} {v} {unit} must be positive")));
        }
    }
    if !(gp.tolerance_mm.is_finite() && gp.tolerance_mm >= 0.0) {
        return Err(fail(
            "tolerance",
            format!("tolerance {} mm must be ≥ 0", gp.tolerance_mm),
        ));
    }
    let env = limits.envelope_mm;
    if env.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(fail(
            "envelope",
            format!("machine envelope {env:?} mm must be positive"),
        ));
    }
    let size = toolpath.meta.size_mm;
    for (axis, i) in [("x", 0), ("y", 1)] {
        if size[i] > env[i] {
            return Err(fail(
                "envelope",
                format!(
                    "the panel is {:.4} mm in {axis} but the machine envelope is {:.4} mm",
                    size[i], env[i]
                ),
            ));
        }
    }
    let mut min_z = f64::INFINITY;
    // One pass over the lines, read in place.
    for pt in toolpath.points() {
        if pt.iter().any(|v| !v.is_finite()) {
            return Err(fail("toolpath", format!("non-finite point {pt:?}")));
        }
        for (axis, i) in [("x", 0), ("y", 1)] {
            if pt[i] < -1e-9 || pt[i] > size[i] + 1e-9 {
                return Err(fail(
                    "envelope",
                    format!(
                        "point {axis} = {:.4} mm lies outside the panel [0, {:.4}] mm",
                        pt[i], size[i]
                    ),
                ));
            }
        }
        min_z = min_z.min(pt[2]);
    }
    if !min_z.is_finite() {
        return Err(fail("toolpath", "the toolpath has no points".to_string()));
    }
    let travel = gp.safe_z_mm - min_z;
    if travel > env[2] {
        return Err(fail(
            "envelope",
            format!(
                "Z travel {travel:.4} mm (safe Z {:.4} down to {min_z:.4}) exceeds the machine's z envelope {:.4} mm",
                gp.safe_z_mm, env[2]
            ),
        ));
    }
    if min_z < limits.floor_mm {
        return Err(fail(
            "floor",
            format!(
                "the deepest move Z {min_z:.4} mm is below the machine floor {:.4} mm",
                limits.floor_mm
            ),
        ));
    }
    if !(limits.stock_thickness_mm.is_finite() && limits.stock_thickness_mm > 0.0) {
        return Err(fail(
            "stock",
            format!(
                "stock thickness {} mm must be positive",
                limits.stock_thickness_mm
            ),
        ));
    }
    if min_z <= -limits.stock_thickness_mm {
        return Err(fail(
            "stock",
            format!(
                "the deepest move Z {min_z:.4} mm reaches the stock bottom at {:.4} mm",
                -limits.stock_thickness_mm
            ),
        ));
    }
    let depth = -min_z;
    if depth > tool.flute_length_mm {
        return Err(fail(
            "flute length",
            format!(
                "depth of cut {depth:.4} mm exceeds the tool's flute length {:.4} mm",
                tool.flute_length_mm
            ),
        ));
    }
    let mut prev_level = 0.0;
    for (k, pass) in toolpath.passes().enumerate() {
        let pass_min = pass
            .lines()
            .flatten()
            .map(|p| p[2])
            .fold(f64::INFINITY, f64::min);
        let pass = pass.info;
        let d = match pass.kind {
            // A roughing level removes the slab between it and the level above: its
            // stepover must suit that slab's depth. (Where the design rises into the slab the
            // cut is shallower and the ridges left are taken by the next level or the finish.)
            PassKind::Rough { level_mm } => {
                let d = prev_level - level_mm;
                prev_level = level_mm;
                d
            }
            PassKind::Finish => -pass_min,
        }
        .max(0.0);
        let width = cutting_width_mm(tool, d);
        if pass.step_across_mm > width + 1e-9 {
            return Err(fail(
                "stepover",
                format!(
                    "pass {}: stepover {:.4} mm is larger than the tool's cutting width {:.4} mm at the depth used {:.4} mm",
                    k + 1,
                    pass.step_across_mm,
                    width,
                    d
                ),
            ));
        }
    }
    Ok(())
}
