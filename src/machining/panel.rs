//! One G-code program for a panel: every placed tile's passes, translated to where the tile
//! sits on the stock, one after the other (issue 14).
//!
//! Choice: one program with safe moves rather than one per tile with G54… work offsets.
//! G54–G59 are six offsets on GRBL and Mach3 (nine on LinuxCNC), fewer than a panel may
//! place, and a single program in one frame is what the CI checks (gcodeparser, LinuxCNC's
//! `rs274`, the envelope, the gouge oracle) read without knowing any offset table.
//!
//! Between tiles the tool is already at safe Z (each tile's passes end with a retract); it
//! rapids at safe Z to the next tile's first line and plunges at the plunge feed, exactly
//! as between two passes of one tile. Every tile's moves are the tile program's moves (same
//! drop-cutter, same links, same Z rounding) shifted in X and Y only.
//!
//! Milling one tile's edge, a cone or ball reaches beyond the tile by its cutting radius at
//! that depth; a neighbour closer than that would be cut. So the gap between placed tiles
//! must be at least the tool's cutting radius at the panel's deepest cut, checked before a
//! byte is written, as the machine envelope (which must hold the whole panel) is.

use std::io::Write;

use super::dropcutter::Dropper;
use super::gcode::{
    blending_lines, body, fmt_fixed, header_names, new_emitter, postamble, preamble, tool_text,
    Ctx, Emitter, Null,
};
use super::{check_safety, Dialect, GcodeParams, MachineLimits, MachiningError};
use super::{safety::cutting_width_mm, ToolpathView};
use crate::types::{FacetField, Tool};

/// A distinct tile of the panel: its toolpath (tile frame, read in place) and the facets it
/// was dropped on.
pub struct PanelPiece<'a> {
    pub name: &'a str,
    pub toolpath: ToolpathView<'a>,
    pub facets: &'a FacetField,
}

/// Where a piece is milled: corner (lowest x and y) in the program's frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PanelPlacement {
    pub piece: usize,
    pub at_mm: [f64; 2],
}

/// What was written, and how long it should take.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PanelStats {
    pub lines_total: u64,
    /// Estimated minutes per placement, in milling order.
    pub minutes_per_tile: Vec<f64>,
    /// Everything: preamble, tiles, moves between them, final retract.
    pub minutes_total: f64,
    pub path_length_mm: f64,
    /// [min, max] corner of all programmed positions, mm.
    pub bounds: [[f64; 3]; 2],
    /// Least gap the tool's reach allows between placed tiles, mm.
    pub tool_reach_mm: f64,
}

fn fail(limit: &str, message: String) -> MachiningError {
    MachiningError::Safety {
        limit: limit.to_string(),
        message,
    }
}

/// Write the panel's program. `gap_mm` is the least clearance between any two placed
/// tiles (the layout guarantees it). Every piece passes [`check_safety`], the panel must
/// fit the envelope, and the gap must clear the tool's reach, before any byte is written.
pub fn write_panel_gcode(
    pieces: &[PanelPiece],
    placements: &[PanelPlacement],
    gap_mm: f64,
    tool: &Tool,
    gp: &GcodeParams,
    limits: &MachineLimits,
    out: &mut impl Write,
) -> Result<PanelStats, MachiningError> {
    if placements.is_empty() {
        return Err(fail("panel", "the panel places no tile".into()));
    }
    let mut droppers = Vec::with_capacity(pieces.len());
    let mut deepest = 0.0f64;
    for piece in pieces {
        check_safety(&piece.toolpath, tool, gp, limits).map_err(|e| match e {
            MachiningError::Safety { limit, message } => MachiningError::Safety {
                limit,
                message: format!("tile `{}`: {message}", piece.name),
            },
            other => other,
        })?;
        if piece.toolpath.meta.reduced_tolerance_mm.is_none() && gp.tolerance_mm > 0.0 {
            return Err(MachiningError::Invalid {
                what: "panel toolpath".into(),
                detail: format!("tile `{}` is not reduced", piece.name),
            });
        }
        deepest = deepest.max(-piece.toolpath.z_range().0);
        droppers.push(Dropper::new(piece.facets, tool)?);
    }
    let env = limits.envelope_mm;
    for pl in placements {
        let Some(piece) = pieces.get(pl.piece) else {
            return Err(MachiningError::Invalid {
                what: "panel placement".into(),
                detail: format!("piece {} of {}", pl.piece, pieces.len()),
            });
        };
        let size = piece.toolpath.meta.size_mm;
        for (k, axis) in ["x", "y"].iter().enumerate() {
            let (lo, hi) = (pl.at_mm[k], pl.at_mm[k] + size[k]);
            if !(lo.is_finite() && lo >= 0.0 && hi <= env[k] + 1e-9) {
                return Err(fail(
                    "envelope",
                    format!(
                        "tile `{}` spans {axis} = {lo:.4} .. {hi:.4} mm but the machine's envelope \
                         is 0 .. {:.4} mm: the whole panel must fit",
                        piece.name, env[k]
                    ),
                ));
            }
        }
    }
    let reach = cutting_width_mm(tool, deepest) / 2.0;
    if placements.len() > 1 && gap_mm + 1e-9 < reach {
        return Err(fail(
            "panel gap",
            format!(
                "the gap between tiles is {gap_mm:.4} mm but the tool reaches {reach:.4} mm \
                 beyond a tile's edge at the deepest cut ({deepest:.4} mm): neighbours would be cut"
            ),
        ));
    }
    let io = |e: std::io::Error| MachiningError::Io(e.to_string());
    let ctxs: Vec<Ctx> = pieces
        .iter()
        .zip(&droppers)
        .map(|(p, d)| Ctx {
            tp: &p.toolpath,
            reduce: None,
            gp,
            dropper: d,
            depth: p.facets.top_mm() - p.facets.bottom_mm(),
        })
        .collect();

    // Dry run for the figures the header states.
    let mut null = Null;
    let mut e = new_emitter(&mut null, gp);
    let per_tile = program(&mut e, &ctxs, pieces, placements, gp).map_err(io)?;
    let mut stats = PanelStats {
        lines_total: e.lines,
        minutes_per_tile: per_tile,
        minutes_total: e.time_s / 60.0,
        path_length_mm: e.length,
        bounds: [e.lo, e.hi],
        tool_reach_mm: reach,
    };
    let n_header = header_lines(pieces, placements, tool, gp, limits, &stats).len() as u64;
    stats.lines_total += n_header;
    let header = header_lines(pieces, placements, tool, gp, limits, &stats);

    let mut w = std::io::BufWriter::with_capacity(1 << 16, out);
    let mut e = new_emitter(&mut w, gp);
    for h in &header {
        e.comment(h).map_err(io)?;
    }
    program(&mut e, &ctxs, pieces, placements, gp).map_err(io)?;
    debug_assert_eq!(e.lines, stats.lines_total);
    drop(e);
    w.flush().map_err(io)?;
    Ok(stats)
}

/// Preamble, every placement's passes, postamble; minutes per placement.
fn program(
    e: &mut Emitter,
    ctxs: &[Ctx],
    pieces: &[PanelPiece],
    placements: &[PanelPlacement],
    gp: &GcodeParams,
) -> std::io::Result<Vec<f64>> {
    preamble(e, gp)?;
    let mut minutes = Vec::with_capacity(placements.len());
    for (k, pl) in placements.iter().enumerate() {
        let t0 = e.time_s;
        e.offset = [0.0; 2];
        e.comment(&format!(
            "tile {} of {}: {} at X{} Y{} mm",
            k + 1,
            placements.len(),
            pieces[pl.piece].name,
            fmt_fixed(pl.at_mm[0], 4),
            fmt_fixed(pl.at_mm[1], 4)
        ))?;
        // The previous tile ended at safe Z; the first pass rapids there and plunges.
        e.mv(0, [None, None, Some(gp.safe_z_mm)], None)?;
        e.offset = pl.at_mm;
        body(e, &ctxs[pl.piece])?;
        minutes.push((e.time_s - t0) / 60.0);
    }
    e.offset = [0.0; 2];
    postamble(e, gp)?;
    Ok(minutes)
}

fn header_lines(
    pieces: &[PanelPiece],
    placements: &[PanelPlacement],
    tool: &Tool,
    gp: &GcodeParams,
    limits: &MachineLimits,
    stats: &PanelStats,
) -> Vec<String> {
    let f2 = |v: f64| fmt_fixed(v, 2);
    let f4 = |v: f64| fmt_fixed(v, 4);
    let (dialect, units) = header_names(gp);
    let [lo, hi] = stats.bounds;
    let mut h = vec![
        format!("glint {}", gp.header.glint_version),
        format!("project: {}", gp.header.project),
        format!(
            "panel: {} tiles, {} distinct, one program",
            placements.len(),
            pieces.len()
        ),
        format!("dialect: {dialect}, units: {units}"),
        tool_text(tool),
        format!(
            "stock thickness {} mm; moves span X {} .. {}, Y {} .. {} mm",
            f4(limits.stock_thickness_mm),
            f4(lo[0]),
            f4(hi[0]),
            f4(lo[1]),
            f4(hi[1])
        ),
        "frame: XY = work zero, each tile at its corner below; Z0 = top of".to_string(),
        "the designs = stock top, -Z into stock".to_string(),
        format!(
            "between tiles: retract to safe Z {} mm, rapid, plunge at plunge feed",
            f4(gp.safe_z_mm)
        ),
        format!(
            "Z range: {} .. {} mm; tool reach at deepest cut {} mm",
            f4(lo[2]),
            f4(hi[2]),
            f4(stats.tool_reach_mm)
        ),
    ];
    h.extend(blending_lines(&new_emitter(&mut Null, gp), gp, units));
    for (k, pl) in placements.iter().enumerate() {
        h.push(format!(
            "tile {}: {} at X{} Y{}, est {} min",
            k + 1,
            pieces[pl.piece].name,
            f4(pl.at_mm[0]),
            f4(pl.at_mm[1]),
            f2(stats.minutes_per_tile[k])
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
