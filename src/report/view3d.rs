//! The relightable 3D view of report.html (issue 17): the designed tile drawn in WebGL with
//! its per-facet normals under a light the user drags, and beside it what a far camera sees
//! of a tiled panel. The script is hand-written (`view3d.js`, embedded in the page, no
//! library, no request, so it works from `file://`); the shading model is described there.
//!
//! The mesh is built in the browser from the facet field the `.glb` is built from (the
//! report's `heights_mm` and `arrangement`, i.e. the integrate stage's planes), embedded as
//! base64 little-endian Float32 arrays: 12 bytes a facet before base64, a fraction of what
//! the triangles themselves would take.

use base64::Engine;

use super::model::TileReport;

/// The page's script, embedded verbatim.
pub const SCRIPT: &str = include_str!("view3d.js");

/// base64 of the values as little-endian f32, row-major as the report holds them.
fn f32_base64(rows: &[Vec<f64>]) -> String {
    let bytes: Vec<u8> = rows
        .iter()
        .flatten()
        .flat_map(|&x| (x as f32).to_le_bytes())
        .collect();
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// The view's data as the JSON the script reads (`w`, `h` facets, `s` facet size in mm,
/// `sigma_deg` the base lobe's width, `z`/`p`/`q` the facets' centre heights and slopes).
pub fn data_json(report: &TileReport) -> String {
    serde_json::json!({
        "w": report.facets[0],
        "h": report.facets[1],
        "s": report.facet_size_mm,
        "sigma_deg": report.deconvolution.lobe_width_deg,
        "z": f32_base64(&report.heights_mm),
        "p": f32_base64(&report.arrangement.p),
        "q": f32_base64(&report.arrangement.q),
    })
    .to_string()
}

/// The view's section: the two canvases, the light pad and controls, the data and the script.
pub fn section(report: &TileReport) -> String {
    format!(
        "<h2>Relightable view</h2>\n<div class=\"view3d\">\
<figure style=\"max-width:520px\"><canvas id=\"glint-gl\" width=\"520\" height=\"420\"></canvas><figcaption><b>the tile, lit by its base lobe</b>Drag to orbit, wheel or pinch to zoom. Each facet is a plane with its own normal, shaded by the material's lobe (σ = {sigma}° of the half vector; raise “lobe ×” to widen it on screen and see more facets glint).</figcaption></figure>\
<figure style=\"max-width:280px\"><canvas id=\"glint-far\" width=\"200\" height=\"200\"></canvas><figcaption><b>a far camera's view of a tiled panel</b>A camera above the centre of a large panel of repeated tiles, seeing out to 45° from its normal: a facet is far below a pixel, so each pixel shows the tile's reflection of the light toward the camera from that point of the panel.</figcaption></figure>\
<figure style=\"max-width:170px\"><canvas id=\"glint-light\" width=\"140\" height=\"140\"></canvas><figcaption><b>light</b>Drag the light over the hemisphere (centre: overhead).<br><label><input type=\"checkbox\" id=\"glint-repeat\"> 3×3 repeat</label><br><label>lobe × <span id=\"glint-lobe-k\">1</span> <input type=\"range\" id=\"glint-lobe\" min=\"1\" max=\"20\" step=\"1\" value=\"1\"></label></figcaption></figure>\
</div><p class=\"sub\" id=\"glint-view-msg\"></p>\n\
<script type=\"application/json\" id=\"glint-view-data\">{data}</script>\n<script>{SCRIPT}</script>\n",
        sigma = super::num(report.deconvolution.lobe_width_deg, 3),
        data = data_json(report),
    )
}
