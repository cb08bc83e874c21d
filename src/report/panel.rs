//! `panel.html`: the panel's layout (a plan and a table), its distinct tiles and the
//! program's estimated time (issue 14). Linked from the project's index page.

use super::{esc, num, STYLE};
use crate::machining::panel::PanelStats;

/// One placed tile.
pub struct PanelRow<'a> {
    pub tile: &'a str,
    /// Corner in the program's frame, mm.
    pub at_mm: [f64; 2],
    pub size_mm: [f64; 2],
    /// Its share of the program's estimated time.
    pub minutes: f64,
}

/// What the page shows.
pub struct PanelPage<'a> {
    pub project: &'a str,
    pub size_mm: [f64; 2],
    pub origin_mm: [f64; 2],
    pub gap_mm: f64,
    pub rows: Vec<PanelRow<'a>>,
    /// Distinct designs among the placed tiles (equal toolpaths, whatever the name).
    pub designs: usize,
    /// (tile, copies placed, minutes of its own program).
    pub distinct: Vec<(&'a str, usize, f64)>,
    pub stats: &'a PanelStats,
}

impl PanelPage<'_> {
    pub fn html(&self) -> String {
        let mut h = String::new();
        h.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
        h.push_str(&format!(
            "<title>{} panel</title><style>{STYLE}</style></head><body>\n<h1>{} — panel</h1>\n",
            esc(self.project),
            esc(self.project)
        ));
        h.push_str(&format!(
            "<p class=\"sub\">{} tiles, {} distinct designs, on {} × {} mm of stock from ({}, {}) mm, \
             {} mm apart. One program, <a href=\"panel.gcode\">panel.gcode</a>: {} lines, \
             estimated {} min; between tiles it retracts to safe Z, rapids and plunges again. \
             Preview: <a href=\"panel.glb\">panel.glb</a> (one mesh per distinct tile).</p>\n",
            self.rows.len(),
            self.designs,
            num(self.size_mm[0], 3),
            num(self.size_mm[1], 3),
            num(self.origin_mm[0], 3),
            num(self.origin_mm[1], 3),
            num(self.gap_mm, 3),
            self.stats.lines_total,
            num(self.stats.minutes_total, 2)
        ));
        h.push_str(&self.plan_svg());
        h.push_str("<h2>Tiles placed</h2>\n<table><tr><th>tile</th><th>copies</th><th>own program (min)</th></tr>\n");
        for (t, copies, minutes) in &self.distinct {
            h.push_str(&format!(
                "<tr><td><a href=\"{0}/report.html\">{0}</a></td><td class=\"n\">{copies}</td><td class=\"n\">{1}</td></tr>\n",
                esc(t),
                num(*minutes, 2)
            ));
        }
        h.push_str("</table>\n<h2>Layout, in milling order</h2>\n<table><tr><th>#</th><th>tile</th><th>corner x, y (mm)</th><th>size (mm)</th><th>est. min</th></tr>\n");
        for (k, r) in self.rows.iter().enumerate() {
            h.push_str(&format!(
                "<tr><td class=\"n\">{}</td><td>{}</td><td class=\"n\">{}, {}</td><td class=\"n\">{} × {}</td><td class=\"n\">{}</td></tr>\n",
                k + 1,
                esc(r.tile),
                num(r.at_mm[0], 4),
                num(r.at_mm[1], 4),
                num(r.size_mm[0], 4),
                num(r.size_mm[1], 4),
                num(r.minutes, 2)
            ));
        }
        h.push_str("</table>\n</body></html>\n");
        h
    }

    /// The layout seen from above (+y up), each tile labelled with its milling order.
    fn plan_svg(&self) -> String {
        let (lo_x, lo_y) = (self.origin_mm[0], self.origin_mm[1]);
        let (w, hgt) = (self.size_mm[0].max(1e-6), self.size_mm[1].max(1e-6));
        let scale = 560.0 / w.max(hgt);
        let (sw, sh) = (w * scale + 20.0, hgt * scale + 20.0);
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{sw:.0}\" height=\"{sh:.0}\" viewBox=\"0 0 {sw:.1} {sh:.1}\" role=\"img\" aria-label=\"panel layout\">\n"
        );
        for (k, r) in self.rows.iter().enumerate() {
            let x = 10.0 + (r.at_mm[0] - lo_x) * scale;
            let y = 10.0 + (hgt - (r.at_mm[1] - lo_y) - r.size_mm[1]) * scale;
            let (rw, rh) = (r.size_mm[0] * scale, r.size_mm[1] * scale);
            s.push_str(&format!(
                "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{rw:.1}\" height=\"{rh:.1}\" fill=\"#e8eaed\" stroke=\"#555\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"11\" text-anchor=\"middle\">{} {}</text>\n",
                x + rw / 2.0,
                y + rh / 2.0 + 4.0,
                k + 1,
                esc(r.tile)
            ));
        }
        s.push_str("</svg>\n");
        s
    }
}

/// The index page with a link to the panel page before its end.
pub fn link_in_index(index: &str, tiles: usize, minutes: f64) -> String {
    let link = format!(
        "<p>Panel: <a href=\"panel.html\">{tiles} tiles in one program</a>, estimated {} min.</p>\n",
        num(minutes, 2)
    );
    match index.rfind("</body>") {
        Some(i) => format!("{}{link}{}", &index[..i], &index[i..]),
        None => format!("{index}{link}"),
    }
}
