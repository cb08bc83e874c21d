//! A panel's products (issue 14): one G-code program for every placed tile, an instanced
//! preview, and the page that lists the layout. Made from the placed tiles' own artifacts
//! (the reduced toolpath, the facets) once every tile has built, so a panel adds no design
//! work: identical tiles were computed once by the engine, and the panel program repeats
//! each tile's moves where it is placed.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::Arc;

use super::artifacts::{Integrated, MappedToolpath};
use super::context::{FromTile, TileContext};
use super::stages::ToolpathParams;
use crate::machining::panel::{write_panel_gcode, PanelPiece, PanelPlacement, PanelStats};
use crate::preview::glb::{panel_glb, Finish, PanelTile};
use crate::project::Project;
use crate::report::panel::{PanelPage, PanelRow};

/// What the panel takes from one built tile.
#[derive(Clone)]
pub struct PanelPieceData {
    /// The drop-cutter's reduced toolpath, in the tile's frame, read in place from its blob.
    pub toolpath: Arc<MappedToolpath>,
    pub integrated: Arc<Integrated>,
    /// The tile program's estimated minutes.
    pub minutes: f64,
    /// The toolpath's digest: tiles with equal digests are the same design.
    pub design: crate::engine::Digest,
    /// The facets' digest (with `design` and `minutes`, what makes two pieces the same).
    pub integrated_digest: crate::engine::Digest,
}

impl PanelPieceData {
    /// Whether `other` gives the panel the same bytes as this piece.
    pub fn same_as(&self, other: &PanelPieceData) -> bool {
        self.design == other.design
            && self.integrated_digest == other.integrated_digest
            && self.minutes.to_bits() == other.minutes.to_bits()
    }
}

/// The panel's preview and page; the program went to the writer.
pub struct PanelProducts {
    /// Distinct designs among the placed tiles (equal toolpaths).
    pub designs: usize,
    pub glb: Vec<u8>,
    pub html: String,
    pub stats: PanelStats,
}

/// Write the panel's program into `gcode` and make its preview and page. `pieces` holds
/// every placed tile by name; a missing one (its build failed) is an error.
pub fn panel_products(
    project: &Project,
    pieces: &BTreeMap<String, PanelPieceData>,
    gcode: &mut impl Write,
) -> Result<PanelProducts, String> {
    let panel = project.panel.as_ref().ok_or("the project has no [panel]")?;
    let distinct = panel.distinct_tiles();
    let first = distinct.first().ok_or("the panel places no tile")?;
    let cx = TileContext::settings_only(project, &project.tiles[*first]);
    let params = ToolpathParams::from_tile(&cx);
    let mut gp = params.gcode_params();
    gp.header.tile = "panel".to_string();
    let limits = params.limits();
    let tool = params.tool.to_tool(params.units.mm());

    let mut data = Vec::with_capacity(distinct.len());
    for &t in &distinct {
        let name = &project.tiles[t].name;
        let d = pieces
            .get(name)
            .ok_or_else(|| format!("tile `{name}` did not build"))?;
        data.push((name.as_str(), d));
    }
    let machining: Vec<PanelPiece> = data
        .iter()
        .map(|(name, d)| PanelPiece {
            name,
            toolpath: d.toolpath.view(),
            facets: &d.integrated.facets,
        })
        .collect();
    let piece_of = |tile: usize| distinct.iter().position(|&t| t == tile).unwrap_or(0);
    let placements: Vec<PanelPlacement> = panel
        .placements
        .iter()
        .map(|p| PanelPlacement {
            piece: piece_of(p.tile),
            at_mm: p.at_mm,
        })
        .collect();
    let stats = write_panel_gcode(
        &machining,
        &placements,
        panel.gap_mm,
        &tool,
        &gp,
        &limits,
        gcode,
    )
    .map_err(|e| format!("panel program: {e} (no G-code written)"))?;

    let views: Vec<PanelTile> = distinct
        .iter()
        .zip(&data)
        .map(|(&t, (name, d))| {
            let tile = &project.tiles[t];
            PanelTile {
                name,
                facets: &d.integrated.facets,
                finish: Finish {
                    base_color: tile.material.base_color,
                    roughness: tile.material.roughness,
                },
                repeat: tile.repeat.value,
            }
        })
        .collect();
    let glb_places: Vec<(usize, [f64; 2])> =
        placements.iter().map(|p| (p.piece, p.at_mm)).collect();
    let glb = panel_glb(
        &views,
        &glb_places,
        1.0,
        &format!("glint {}", cx.glint_version),
    )
    .map_err(|e| format!("panel preview: {e}"))?;

    let mut designs: Vec<_> = data.iter().map(|(_, d)| *d.design.as_bytes()).collect();
    designs.sort();
    designs.dedup();
    let page = PanelPage {
        project: &project.file.project.name,
        designs: designs.len(),
        size_mm: panel.size_mm,
        origin_mm: panel.origin_mm,
        gap_mm: panel.gap_mm,
        rows: panel
            .placements
            .iter()
            .zip(&stats.minutes_per_tile)
            .map(|(p, m)| PanelRow {
                tile: &p.name,
                at_mm: p.at_mm,
                size_mm: p.size_mm,
                minutes: *m,
            })
            .collect(),
        distinct: data
            .iter()
            .map(|(name, d)| {
                let copies = panel.placements.iter().filter(|p| p.name == *name).count();
                (*name, copies, d.minutes)
            })
            .collect(),
        stats: &stats,
    };
    Ok(PanelProducts {
        designs: designs.len(),
        glb,
        html: page.html(),
        stats,
    })
}
