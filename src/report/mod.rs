//! report.html: one self-contained page per tile and an index page per project.
//!
//! Self-contained means no fonts or requests beyond the PNGs beside the page, and one
//! hand-written script embedded in it (the relightable view, [`view3d`]); the page is a
//! pure function of the typed report ([`model::TileReport`], the same value that
//! is report.json), the figure list and the project excerpt, so it is byte-identical from
//! build to build. It reads the report's fields, not JSON keys: a renamed field fails to
//! compile instead of rendering as a blank.

pub mod figure;
pub mod model;
pub mod panel;
pub mod view3d;

use std::collections::BTreeMap;

use model::TileReport;

/// A figure of the report: file name beside the page and its caption.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Figure {
    pub file: String,
    pub title: String,
    pub caption: String,
    /// The axes and colour bar the page numbers the image with; `None` for a figure that
    /// carries its own (an SVG plot).
    #[serde(default)]
    pub scale: Option<figure::Scale>,
}

/// Escape text for HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

const STYLE: &str = "body{font:15px/1.45 system-ui,-apple-system,'Segoe UI',sans-serif;margin:2em auto;max-width:1180px;padding:0 1em;color:#1d1d1f;background:#fafafa}\
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.2em;margin-top:2em;border-bottom:1px solid #ddd}\
.sub{color:#666}.figs{display:grid;grid-template-columns:repeat(auto-fill,minmax(340px,1fr));gap:1.2em}\
figure{margin:0;background:#fff;border:1px solid #e3e3e3;border-radius:6px;padding:.6em}\
figure img,figure svg.fig{width:100%;height:auto;image-rendering:pixelated;display:block}\
figcaption{font-size:.9em;color:#333;margin-top:.4em}figcaption b{display:block}\
table{border-collapse:collapse;background:#fff}td,th{border:1px solid #e3e3e3;padding:.25em .6em;text-align:left}\
td.n{text-align:right;font-variant-numeric:tabular-nums}pre{background:#fff;border:1px solid #e3e3e3;padding:.8em;overflow:auto}\
.good{color:#0a7d27}.bad{color:#b00020}\
.view3d{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}.view3d canvas{touch-action:none;display:block;max-width:100%}\
#glint-far{width:280px;height:280px;image-rendering:pixelated}.view3d figure{flex:0 1 auto}";

/// A number as the report shows it: integers without decimals, others with `digits`;
/// "—" for a value that is not finite (report.json would hold `null`).
fn num(x: f64, digits: usize) -> String {
    if !x.is_finite() {
        "—".into()
    } else if x.fract() == 0.0 && x.abs() < 1e12 {
        format!("{x:.0}")
    } else {
        format!("{x:.digits$}")
    }
}

/// The recentring paragraph: a tile closes only with zero mean slope, so the surface
/// reflects the target moved rigidly; say by how much and how to see it as painted.
fn recentring_html(rc: &model::Recenter) -> String {
    let mut h = String::from("<h2>Recentring</h2>\n<p>");
    h.push_str(&format!(
        "A tile closes only if its mean slope is zero, so the surface reflects the target moved as a whole by the slope correction ({}, {}): the highlight appears tilted by {}°; tilt the panel by {}° (its normal leaning towards azimuth {}° from +x) to see it as painted. ",
        num(rc.correction[0], 4),
        num(rc.correction[1], 4),
        num(rc.highlight_shift_deg, 2),
        num(rc.panel_tilt_deg, 2),
        num(rc.panel_tilt_azimuth_deg, 0),
    ));
    if rc.dropped_fraction > 0.0 {
        h.push_str(&format!(
            "<span class=\"bad\">{} % of the mass was moved past the slope limit and dropped</span> (the moved target reaches {}° facet tilt).",
            num(rc.dropped_fraction * 100.0, 3),
            num(rc.max_slope_deg, 1)
        ));
    } else {
        h.push_str(&format!(
            "No mass was lost: the moved target reaches {}° facet tilt, inside the slope limit.",
            num(rc.max_slope_deg, 1)
        ));
    }
    h.push_str("</p>\n");
    h
}

/// The page of one tile.
pub fn tile_html(report: &TileReport, figures: &[Figure], excerpt: &str) -> String {
    let m = &report.metrics;
    let tp = &report.toolpath;
    let title = format!("{} / {}", report.project, report.tile);
    let mut h = String::new();
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    h.push_str(&format!(
        "<title>{}</title><style>{STYLE}</style></head><body>\n",
        esc(&title)
    ));
    h.push_str(&format!("<h1>{}</h1>\n", esc(&title)));
    h.push_str(&format!(
        "<p class=\"sub\">{}×{} facets of {} mm · target <code>{}</code> · glint {}</p>\n",
        num(report.facets[0] as f64, 0),
        num(report.facets[1] as f64, 0),
        num(report.facet_size_mm, 4),
        esc(&report.target.name),
        esc(&report.glint_version)
    ));

    h.push_str(&view3d::section(report));

    h.push_str("<h2>Key figures</h2>\n<table>\n<tr><th>figure</th><th>annealed</th><th>random arrangement</th><th>what it is</th></tr>\n");
    // A figure of the annealed arrangement beside the same figure of the random one.
    let pair = |a: f64, b: f64, digits: usize| (num(a, digits), num(b, digits));
    let row = |name, (a, b): (String, String), what| (name, a, b, what);
    let rows: [(&str, String, String, &str); 8] = [
        row(
            "A<sub>v</sub>",
            pair(m.a_v, m.a_v_random, 4),
            "vertical wall area per unit tile area (paper Fig. 4)",
        ),
        row(
            "valleys V",
            pair(m.v_count as f64, m.v_count_random as f64, 0),
            "concave neighbour pairs (paper eq. 3)",
        ),
        row(
            "C",
            pair(m.c, m.c_random, 4),
            "slope mismatch along shared edges",
        ),
        row("I", pair(m.i, m.i_random, 6), "row/column closure error"),
        row(
            "E",
            pair(m.e, m.e_random, 8),
            "annealing energy (C+V)/(wh)² + I/(w+h)⁴",
        ),
        (
            "max step",
            format!("{} mm", num(m.max_step_mm, 4)),
            "".into(),
            "largest height jump at an edge",
        ),
        (
            "depth",
            format!("{} mm", num(m.depth_mm, 4)),
            "".into(),
            "highest to lowest point",
        ),
        (
            "max slope",
            format!("{}°", num(m.max_slope_deg, 2)),
            "".into(),
            "steepest facet tilt",
        ),
    ];
    for (name, a, b, what) in rows {
        h.push_str(&format!("<tr><td>{name}</td><td class=\"n\">{a}</td><td class=\"n\">{b}</td><td>{what}</td></tr>\n"));
    }
    h.push_str("</table>\n");

    h.push_str(&recentring_html(&report.recenter));

    h.push_str("<h2>Machining</h2>\n<table>\n");
    let angle = match tp.tool {
        model::Tool::Cone {
            included_angle_deg, ..
        } => num(included_angle_deg, 1),
        _ => num(f64::NAN, 1),
    };
    h.push_str(&format!(
        "<tr><td>tool</td><td>{} {}° included, tip {} mm</td></tr>\n",
        esc(tp.tool.kind()),
        angle,
        num(tp.tool.tip_diameter_mm(), 3)
    ));
    h.push_str(&format!(
        "<tr><td>G-code lines per pass</td><td class=\"n\">{}</td></tr>\n",
        esc(&serde_json::to_string(&tp.lines_per_pass).expect("numbers serialise"))
    ));
    h.push_str(&format!(
        "<tr><td>estimated time</td><td class=\"n\">{} min ({} h)</td></tr>\n",
        num(tp.estimated_minutes, 1),
        num(tp.estimated_minutes / 60.0, 2)
    ));
    h.push_str(&format!(
        "<tr><td>facets steeper than the flank</td><td class=\"n\">{}</td></tr>\n",
        num(tp.steep_facet_count as f64, 0)
    ));
    h.push_str("</table>\n");

    h.push_str("<h2>Verification (virtual gonioreflectometer)</h2>\n<table>\n<tr><th>surface</th><th>W1 to target</th><th>L1</th><th>in target support</th><th>central highlight</th><th>multi-bounce</th></tr>\n");
    for (which, f) in [
        ("designed", &report.fidelity.designed),
        ("milled", &report.fidelity.milled),
    ] {
        if let Some(f) = f {
            h.push_str(&format!(
                "<tr><td>{which}</td><td class=\"n\">{}°</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>\n",
                num(f.w1_deg, 3), num(f.l1, 3), num(f.support_energy, 3), num(f.central_energy, 4), num(f.multi_bounce_fraction, 4)
            ));
        }
    }
    h.push_str("</table>\n");

    h.push_str(&tool_aware_html(&report.tool_aware));
    if let Some(c) = &report.compensation {
        h.push_str(&compensation_html(c));
    }

    h.push_str("<h2>Stages</h2>\n<div class=\"figs\">\n");
    for f in figures {
        let picture = match &f.scale {
            Some(s) => figure::framed(&f.file, &f.title, s),
            None => format!("<img src=\"{}\" alt=\"{}\">", esc(&f.file), esc(&f.title)),
        };
        h.push_str(&format!(
            "<figure>{picture}<figcaption><b>{}</b>{}</figcaption></figure>\n",
            esc(&f.title),
            esc(&f.caption)
        ));
    }
    h.push_str("</div>\n");

    h.push_str("<h2>Stage table</h2>\n<p class=\"sub\">The content digest of every stage output this report was built from, and for each stage that makes a distribution its W1 to the target (degrees of reflection angle): the deconvolved MFD against the target as painted (it is sharper than the target by the base lobe, so this row is a floor, not a loss), everything after recentring against the target moved by the recentring correction. A row that jumps is where fidelity was lost. Build times and built/fresh status are in the build's event stream (<code>--message-format json</code>) and the cache's build log, so that this page stays byte-identical from build to build.</p>\n<table><tr><th>stage</th><th>output digest</th><th>W1 to target</th></tr>\n");
    for s in &report.stages {
        let w1 = match s.w1_to_target_deg {
            Some(x) => format!("{}°", num(x, 3)),
            None => String::new(),
        };
        h.push_str(&format!(
            "<tr><td>{}</td><td><code>{}</code></td><td class=\"n\">{w1}</td></tr>\n",
            esc(&s.stage),
            esc(&s.output.chars().take(16).collect::<String>())
        ));
    }
    h.push_str("</table>\n");
    h.push_str("<h2>Project file</h2>\n<pre>");
    h.push_str(&esc(excerpt));
    h.push_str("</pre>\n</body></html>\n");
    h
}

/// One row of the index page.
pub struct TileStatus<'a> {
    pub tile: &'a str,
    pub ok: bool,
    pub figures: &'a BTreeMap<String, f64>,
}

/// The project's index page: a row per tile.
pub fn index_html(name: &str, tiles: &[TileStatus]) -> String {
    let mut h = String::new();
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">");
    h.push_str(&format!(
        "<title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
        esc(name),
        esc(name)
    ));
    h.push_str("<table><tr><th>tile</th><th>status</th><th>key figures</th></tr>\n");
    for t in tiles {
        let figs: Vec<String> = t
            .figures
            .iter()
            .map(|(k, v)| format!("{} {}", esc(k), num(*v, 4)))
            .collect();
        let status = if t.ok {
            "<span class=\"good\">built</span>".to_string()
        } else {
            "<span class=\"bad\">failed</span>".to_string()
        };
        h.push_str(&format!(
            "<tr><td><a href=\"{0}/report.html\">{0}</a></td><td>{status}</td><td>{1}</td></tr>\n",
            esc(t.tile),
            figs.join(" · ")
        ));
    }
    h.push_str("</table>\n</body></html>\n");
    h
}

/// The compensation loop's iterations (issue 12): each one's as-milled figures, the kept
/// one marked.
fn compensation_html(c: &model::Compensation) -> String {
    let mut h = format!(
        "<h2>Compensation</h2>\n<p>{} corrected iteration(s) after the first; kept: iteration {} \
         (by {}).</p>\n<table>\n<tr><th>iteration</th><th>as-milled exact W1 (°)</th>\
         <th>as-milled central excess</th><th>designed A<sub>v</sub></th><th>designed V</th></tr>\n",
        c.iterations_run,
        c.chosen,
        esc(&c.criterion)
    );
    for (k, s) in c.as_milled.iter().enumerate() {
        let mark = if k as u32 == c.chosen { " (kept)" } else { "" };
        h.push_str(&format!(
            "<tr><td>{k}{mark}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
             <td class=\"n\">{}</td><td class=\"n\">{}</td></tr>\n",
            num(s.w1_exact_deg, 3),
            num(s.central_excess, 5),
            num(s.a_v, 4),
            s.v_count
        ));
    }
    h.push_str("</table>\n");
    h
}

/// The tool-aware and the tool-blind arrangement of the same samples, side by side
/// (issue 12): figures, and the as-milled reflections when both were simulated.
fn tool_aware_html(t: &model::ToolAware) -> String {
    let mut h = String::from("<h2>Tool-aware against tool-blind</h2>\n<table>\n<tr><th>figure</th><th>tool-aware</th><th>tool-blind</th></tr>\n");
    let cell = |v: Option<&model::Variant>, f: &dyn Fn(&model::Variant) -> String| {
        v.map_or_else(|| "—".to_string(), f)
    };
    let fid = |v: &model::Variant, milled: bool, f: &dyn Fn(&model::Fidelity) -> f64, d: usize| {
        let x = if milled { &v.milled } else { &v.designed };
        x.as_ref().map_or_else(|| "—".to_string(), |x| num(f(x), d))
    };
    type Row<'a> = (&'a str, Box<dyn Fn(&model::Variant) -> String + 'a>);
    let rows: Vec<Row> = vec![
        (
            "as-milled exact W1 (°)",
            Box::new(|v| fid(v, true, &|f| f.w1_exact_deg, 3)),
        ),
        (
            "as-milled central excess",
            Box::new(|v| fid(v, true, &|f| f.central_excess, 5)),
        ),
        (
            "designed exact W1 (°)",
            Box::new(|v| fid(v, false, &|f| f.w1_exact_deg, 3)),
        ),
        (
            "designed central excess",
            Box::new(|v| fid(v, false, &|f| f.central_excess, 5)),
        ),
        ("A<sub>v</sub>", Box::new(|v| num(v.a_v, 4))),
        ("valleys V", Box::new(|v| num(v.v_count as f64, 0))),
        (
            "tool mis-cut width (facets)",
            Box::new(|v| num(v.tool_miscut, 2)),
        ),
        ("depth (mm)", Box::new(|v| num(v.depth_mm, 3))),
        ("milling time (min)", Box::new(|v| num(v.minutes, 1))),
    ];
    for (name, f) in &rows {
        h.push_str(&format!(
            "<tr><td>{name}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>\n",
            cell(t.on.as_ref(), &**f),
            cell(t.off.as_ref(), &**f)
        ));
    }
    h.push_str("</table>\n");
    let milled = |v: &Option<model::Variant>| v.as_ref().is_some_and(|v| v.milled.is_some());
    if t.enabled && milled(&t.on) && milled(&t.off) {
        h.push_str("<div class=\"figs\">\n<figure><img src=\"sim-milled.png\" alt=\"tool-aware\"><figcaption><b>tool-aware, as milled</b></figcaption></figure>\n");
        h.push_str("<figure><img src=\"sim-milled-tool-blind.png\" alt=\"tool-blind\"><figcaption><b>tool-blind, as milled</b></figcaption></figure>\n</div>\n");
    }
    h
}
