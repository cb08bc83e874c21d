//! The report page's relightable view (issue 17): the page embeds its script and the facet
//! field the `.glb` is built from, and names nothing outside the output folder.

mod common;

use base64::Engine;
use common::*;
use serde_json::Value;

/// The embedded Float32 array `key` of the view's data.
fn floats(data: &Value, key: &str) -> Vec<f32> {
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data[key].as_str().expect("a base64 string"))
        .expect("valid base64");
    assert_eq!(bytes.len() % 4, 0, "{key}: not whole f32s");
    bytes
        .chunks(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The text between `open` and the next `close` after it.
fn between<'a>(page: &'a str, open: &str, close: &str) -> &'a str {
    let start = page
        .find(open)
        .unwrap_or_else(|| panic!("page has no {open}"))
        + open.len();
    let len = page[start..].find(close).expect("closed");
    &page[start..start + len]
}

#[test]
fn page_embeds_the_glb_facet_field_and_its_script_and_names_no_external_url() {
    let ws = Workspace::new();
    // A non-square tile, so that swapped width and height or a transposed field show.
    let text = small_project("view").replace("facets = [12, 12]", "facets = [11, 7]");
    let p = ws.write("projects/view.toml", &text);
    let r = build_json(&p, &[], &[]);
    assert_eq!(r.code, 0, "{}\n{}", r.stderr, r.stdout);
    let dir = ws.out("view").join("spiral");
    let page = std::fs::read_to_string(dir.join("report.html")).unwrap();
    let report: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();

    // The script is in the page, verbatim, and nothing else is loaded as a script.
    assert!(page.contains(glint::report::view3d::SCRIPT));
    assert!(glint::report::view3d::SCRIPT.contains("getContext(\"webgl\""));
    assert!(
        !page.contains("<script src"),
        "a script loaded from elsewhere"
    );
    for scheme in ["http:", "https:", "ftp:", "ws:", "wss:", "//"] {
        for attr in ["src=\"", "href=\"", "url("] {
            let probe = format!("{attr}{scheme}");
            assert!(!page.contains(&probe), "the page names {probe}…");
        }
    }
    assert!(!page.contains("http://") && !page.contains("https://"));
    // Every file the page names lies beside it.
    for attr in ["src=\"", "href=\""] {
        for part in page.split(attr).skip(1) {
            let name = &part[..part.find('"').unwrap()];
            if name.starts_with('#') {
                continue;
            }
            assert!(
                !name.contains('/') && !name.contains(':') && dir.join(name).is_file(),
                "the page names {name}, which is not a file beside it"
            );
        }
    }

    // The data: the report's facet field, which the .glb's facet planes are built from.
    let data: Value = serde_json::from_str(between(
        &page,
        "<script type=\"application/json\" id=\"glint-view-data\">",
        "</script>",
    ))
    .expect("the view's data is JSON");
    let (w, h) = (11usize, 7usize);
    assert_eq!(
        (data["w"].as_u64(), data["h"].as_u64()),
        (Some(11), Some(7))
    );
    let s = data["s"].as_f64().unwrap();
    assert_eq!(Some(s), report["facet_size_mm"].as_f64());
    assert_eq!(
        data["sigma_deg"].as_f64(),
        report["deconvolution"]["lobe_width_deg"].as_f64()
    );
    let (z, p, q) = (floats(&data, "z"), floats(&data, "p"), floats(&data, "q"));
    assert_eq!((z.len(), p.len(), q.len()), (w * h, w * h, w * h));
    let row_major = |key: &str, k: usize| report.pointer(&format!("{key}/{}/{}", k / w, k % w));
    for k in 0..w * h {
        assert_eq!(
            Some(z[k] as f64),
            row_major("/heights_mm", k)
                .and_then(Value::as_f64)
                .map(|v| v as f32 as f64)
        );
        assert_eq!(
            Some(p[k] as f64),
            row_major("/arrangement/p", k)
                .and_then(Value::as_f64)
                .map(|v| v as f32 as f64)
        );
        assert_eq!(
            Some(q[k] as f64),
            row_major("/arrangement/q", k)
                .and_then(Value::as_f64)
                .map(|v| v as f32 as f64)
        );
    }

    // Every facet's four corners, rebuilt from the embedded planes as the script does, are
    // vertices of the .glb with the facet's normal (glTF is y-up in metres).
    let (doc, buffers, _) = gltf::import(dir.join("spiral.glb")).unwrap();
    let prim = doc.meshes().next().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let pos: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let nor: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
    let mut missing = 0;
    for k in 0..w * h {
        let (fx, fy) = ((k % w) as f64, (k / w) as f64);
        let (pk, qk) = (p[k] as f64, q[k] as f64);
        let len = (pk * pk + qk * qk + 1.0).sqrt();
        let n = [-pk / len, 1.0 / len, qk / len];
        for (cx, cy) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
            let (x, y) = ((fx + cx) * s, (fy + cy) * s);
            let zc = z[k] as f64 + pk * (x - (fx + 0.5) * s) + qk * (y - (fy + 0.5) * s);
            let want = [x * 1e-3, zc * 1e-3, -y * 1e-3];
            let found = pos.iter().zip(&nor).any(|(v, m)| {
                (0..3).all(|a| {
                    (v[a] as f64 - want[a]).abs() < 1e-6 && (m[a] as f64 - n[a]).abs() < 1e-4
                })
            });
            missing += usize::from(!found);
        }
    }
    assert_eq!(
        missing, 0,
        "{missing} facet corners of the page's mesh are not in the .glb"
    );
}
