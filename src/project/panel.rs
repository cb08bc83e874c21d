//! `[panel]`: tiles laid out on one stock (issue 14), resolved and checked after the tiles.
//!
//! Every problem is a diagnostic at its key: an unknown tile name, an empty grid, tiles
//! that overlap or stand closer than `gap`, a negative position, a panel larger than the
//! machine's envelope. Nothing here can panic on hostile input: counts are bounded by the
//! schema (and again here), and every number is finite before it arrives.

use super::model::{PanelDef, ProjectFile};
use super::Tile;

/// Most tiles one panel may place (grid cells or positions).
pub const MAX_PLACEMENTS: usize = 4096;

/// One tile of the panel where the program mills it.
#[derive(Clone, Debug, PartialEq)]
pub struct Placement {
    /// Index into [`super::Project::tiles`].
    pub tile: usize,
    pub name: String,
    /// Corner (lowest x and y) in the machine's work frame, mm.
    pub at_mm: [f64; 2],
    /// Footprint (the tile times its `repeat`), mm.
    pub size_mm: [f64; 2],
}

/// A resolved panel: placements in milling order (as listed: grid rows from the back row
/// to the front one, left to right; positions in the order given).
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub placements: Vec<Placement>,
    pub gap_mm: f64,
    pub origin_mm: [f64; 2],
    /// Extent of all footprints from the origin, mm.
    pub size_mm: [f64; 2],
}

impl Panel {
    /// Indices of the distinct tiles it places, in first-placed order.
    pub fn distinct_tiles(&self) -> Vec<usize> {
        let mut seen = Vec::new();
        for p in &self.placements {
            if !seen.contains(&p.tile) {
                seen.push(p.tile);
            }
        }
        seen
    }
}

/// A problem found: key, message, help.
pub(super) type Problem = (String, String, String);

/// A tile's footprint in mm: facets × facet size × repeat.
fn footprint(t: &Tile) -> [f64; 2] {
    let s = t.facet_size_mm.value;
    [
        (t.facets.value[0] * t.repeat.value[0]) as f64 * s,
        (t.facets.value[1] * t.repeat.value[1]) as f64 * s,
    ]
}

/// Resolve `[panel]` against the tiles (`mm` per project unit).
pub(super) fn resolve(
    pf: &ProjectFile,
    def: &PanelDef,
    tiles: &[Tile],
    mm: f64,
) -> Result<Panel, Vec<Problem>> {
    let mut errs: Vec<Problem> = Vec::new();
    let known = || {
        let names: Vec<_> = tiles.iter().map(|t| format!("`{}`", t.name)).collect();
        format!("known tiles: {}", names.join(", "))
    };
    let find = |name: &str| tiles.iter().position(|t| t.name == name);
    let gap = def.gap * mm;
    for (i, o) in def.origin.iter().enumerate() {
        if *o < 0.0 {
            errs.push((
                format!("panel.origin[{i}]"),
                format!("origin {o} is negative"),
                "the panel's corner must lie in the machine's work area: origin ≥ 0".into(),
            ));
        }
    }
    let origin = [def.origin[0].max(0.0) * mm, def.origin[1].max(0.0) * mm];
    let mut placements = Vec::new();
    match (&def.grid, &def.positions) {
        (Some(_), Some(_)) | (None, None) => errs.push((
            "panel".into(),
            "give `grid` or `positions`, not both and not neither".into(),
            "grid = [[\"a\", \"b\"], [\"c\", \"d\"]] lays tiles out in rows; positions = \
             [{ tile = \"a\", at = [0, 0] }, …] places each by hand"
                .into(),
        )),
        (Some(grid), None) => {
            let cells: usize = grid.iter().map(Vec::len).sum();
            if cells > MAX_PLACEMENTS {
                errs.push((
                    "panel.grid".into(),
                    format!("the grid has {cells} cells"),
                    format!("at most {MAX_PLACEMENTS}"),
                ));
                return Err(errs);
            }
            // Resolve names first; a cell is None when empty or unknown.
            let mut rows: Vec<Vec<Option<usize>>> = Vec::new();
            for (r, row) in grid.iter().enumerate() {
                let mut out = Vec::new();
                for (c, name) in row.iter().enumerate() {
                    if name.is_empty() {
                        out.push(None);
                        continue;
                    }
                    match find(name) {
                        Some(t) => out.push(Some(t)),
                        None => {
                            errs.push((
                                format!("panel.grid[{r}][{c}]"),
                                format!("no tile named `{name}`"),
                                known(),
                            ));
                            out.push(None);
                        }
                    }
                }
                rows.push(out);
            }
            if errs.is_empty() && rows.iter().flatten().all(Option::is_none) {
                errs.push((
                    "panel.grid".into(),
                    "the grid places no tile".into(),
                    "name at least one `[[tile]]` in it (`\"\"` is an empty cell)".into(),
                ));
            }
            let ncols = rows.iter().map(Vec::len).max().unwrap_or(0);
            let mut col_w = vec![0.0f64; ncols];
            let mut row_h = vec![0.0f64; rows.len()];
            for (r, row) in rows.iter().enumerate() {
                for (c, cell) in row.iter().enumerate() {
                    if let Some(t) = cell {
                        let f = footprint(&tiles[*t]);
                        col_w[c] = col_w[c].max(f[0]);
                        row_h[r] = row_h[r].max(f[1]);
                    }
                }
            }
            // Column c starts after the columns before it and a gap after each; the last
            // row sits on the origin and earlier rows stack towards +y.
            let col_x: Vec<f64> = (0..ncols)
                .map(|c| col_w[..c].iter().map(|w| w + gap).sum())
                .collect();
            let row_y: Vec<f64> = (0..rows.len())
                .map(|r| row_h[r + 1..].iter().map(|h| h + gap).sum())
                .collect();
            for (r, row) in rows.iter().enumerate() {
                for (c, cell) in row.iter().enumerate() {
                    if let Some(t) = cell {
                        placements.push(Placement {
                            tile: *t,
                            name: tiles[*t].name.clone(),
                            at_mm: [origin[0] + col_x[c], origin[1] + row_y[r]],
                            size_mm: footprint(&tiles[*t]),
                        });
                    }
                }
            }
        }
        (None, Some(positions)) => {
            for (i, p) in positions.iter().take(MAX_PLACEMENTS).enumerate() {
                let Some(t) = find(&p.tile) else {
                    errs.push((
                        format!("panel.positions[{i}].tile"),
                        format!("no tile named `{}`", p.tile),
                        known(),
                    ));
                    continue;
                };
                if p.at.iter().any(|v| *v < 0.0) {
                    errs.push((
                        format!("panel.positions[{i}].at"),
                        format!("position [{}, {}] is negative", p.at[0], p.at[1]),
                        "positions are measured from the panel's origin: each ≥ 0".into(),
                    ));
                    continue;
                }
                placements.push(Placement {
                    tile: t,
                    name: p.tile.clone(),
                    at_mm: [origin[0] + p.at[0] * mm, origin[1] + p.at[1] * mm],
                    size_mm: footprint(&tiles[t]),
                });
            }
            if errs.is_empty() {
                overlaps(&placements, gap, def.gap, &mut errs);
            }
        }
    }
    if !errs.is_empty() {
        return Err(errs);
    }
    let mut size = [0.0f64; 2];
    for p in &placements {
        for k in 0..2 {
            size[k] = size[k].max(p.at_mm[k] + p.size_mm[k] - origin[k]);
        }
    }
    let env = pf.machine.envelope;
    for (k, axis) in ["x", "y"].iter().enumerate() {
        let reach = origin[k] + size[k];
        if reach > env[k] * mm + 1e-9 {
            errs.push((
                "panel".into(),
                format!(
                    "the panel reaches {axis} = {:.4} mm (origin {:.4} + {:.4} mm of tiles) but the \
                     machine's envelope is {:.4} mm in {axis}",
                    reach,
                    origin[k],
                    size[k],
                    env[k] * mm
                ),
                "use a smaller gap or origin, fewer tiles, or a larger machine.envelope".into(),
            ));
        }
    }
    if !errs.is_empty() {
        return Err(errs);
    }
    Ok(Panel {
        placements,
        gap_mm: gap,
        origin_mm: origin,
        size_mm: size,
    })
}

/// Placed tiles must keep `gap` apart (and so never overlap).
fn overlaps(placements: &[Placement], gap_mm: f64, gap: f64, errs: &mut Vec<Problem>) {
    for (j, b) in placements.iter().enumerate() {
        for (i, a) in placements[..j].iter().enumerate() {
            // Clearance along each axis (negative: the projections overlap).
            let dx = (b.at_mm[0] - (a.at_mm[0] + a.size_mm[0]))
                .max(a.at_mm[0] - (b.at_mm[0] + b.size_mm[0]));
            let dy = (b.at_mm[1] - (a.at_mm[1] + a.size_mm[1]))
                .max(a.at_mm[1] - (b.at_mm[1] + b.size_mm[1]));
            let clearance = dx.max(dy);
            if clearance < gap_mm - 1e-9 {
                let what = if clearance < -1e-9 {
                    "overlaps".to_string()
                } else {
                    format!("stands {clearance:.4} mm from")
                };
                errs.push((
                    format!("panel.positions[{j}].at"),
                    format!(
                        "tile `{}` at position {j} {what} tile `{}` at position {i}",
                        b.name, a.name
                    ),
                    format!("placed tiles must keep at least `gap` = {gap} apart"),
                ));
                if errs.len() >= 20 {
                    return;
                }
            }
        }
    }
}
