//! glTF 2.0 binary preview of a panel (issue 14): one mesh per distinct tile, one node per
//! placed copy (a tile's `repeat` copies included), translated to where the program mills
//! it. All tiles' tops sit at the stock top (y = 0 in glTF), as in the panel's G-code.

use super::mesh::{tile_mesh, validate_facets};
use super::{from_json, push_mesh, to_gltf_pos, write_glb, Finish, MAX_TILES};
use crate::preview::{check_finite, PreviewError};
use crate::types::FacetField;
use gltf_json as json;

/// A distinct tile of the panel.
pub struct PanelTile<'a> {
    pub name: &'a str,
    pub facets: &'a FacetField,
    pub finish: Finish,
    /// Copies of the tile along x and y that one placement mills.
    pub repeat: [usize; 2],
}

/// The panel as a .glb: `placements` are (tile, corner in mm) in the program's frame.
/// Every tile stands on a common base block `base_thickness_mm` below the deepest design.
pub fn panel_glb(
    tiles: &[PanelTile],
    placements: &[(usize, [f64; 2])],
    base_thickness_mm: f64,
    generator: &str,
) -> Result<Vec<u8>, PreviewError> {
    check_finite("base_thickness_mm", base_thickness_mm)?;
    let copies: usize = placements
        .iter()
        .map(|(t, _)| tiles.get(*t).map_or(1, |t| t.repeat[0] * t.repeat[1]))
        .sum();
    if placements.is_empty() || copies > MAX_TILES {
        return Err(PreviewError::BadSize {
            what: "panel tiles",
            value: copies,
        });
    }
    let mut depth = 0.0f64;
    for t in tiles {
        validate_facets(t.facets)?;
        for c in t.finish.base_color {
            check_finite("material base_color", c)?;
        }
        check_finite("material roughness", t.finish.roughness)?;
        depth = depth.max(t.facets.top_mm() - t.facets.bottom_mm());
    }
    // Floor in the common frame (0 = stock top), shared so all blocks line up.
    let floor = -depth - base_thickness_mm.max(0.0);

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(generator.to_string()),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin = Vec::new();
    let mut meshes = Vec::with_capacity(tiles.len());
    for t in tiles {
        let mat = root.push(json::Material {
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor([
                    super::clamp01(t.finish.base_color[0]),
                    super::clamp01(t.finish.base_color[1]),
                    super::clamp01(t.finish.base_color[2]),
                    1.0,
                ]),
                metallic_factor: json::material::StrengthFactor(1.0),
                roughness_factor: json::material::StrengthFactor(super::clamp01(
                    t.finish.roughness,
                )),
                ..Default::default()
            },
            ..Default::default()
        });
        let top = t.facets.top_mm();
        let m = tile_mesh(t.facets, top + floor);
        meshes.push((push_mesh(&mut root, &mut bin, &m, mat)?, top));
    }
    let mut names: Vec<(usize, String)> = Vec::new();
    let mut children = Vec::with_capacity(copies);
    for (k, (ti, at)) in placements.iter().enumerate() {
        let Some(t) = tiles.get(*ti) else {
            return Err(PreviewError::BadSize {
                what: "panel tile index",
                value: *ti,
            });
        };
        check_finite("panel position", at[0])?;
        check_finite("panel position", at[1])?;
        let (mesh, top) = meshes[*ti];
        let s = t.facets.facet_size_mm;
        let (tw, th) = (t.facets.w as f64 * s, t.facets.h as f64 * s);
        for j in 0..t.repeat[1] {
            for i in 0..t.repeat[0] {
                let corner = [at[0] + i as f64 * tw, at[1] + j as f64 * th, -top];
                let node = root.push(json::Node {
                    mesh: Some(mesh),
                    translation: Some(to_gltf_pos(corner)),
                    ..Default::default()
                });
                let copy = if t.repeat == [1, 1] {
                    String::new()
                } else {
                    format!(" {i},{j}")
                };
                names.push((node.value(), format!("tile {}: {}{copy}", k + 1, t.name)));
                children.push(node);
            }
        }
    }
    let parent = root.push(json::Node {
        children: Some(children),
        ..Default::default()
    });
    names.push((parent.value(), "panel".to_string()));
    let mut scene: json::Scene = from_json(serde_json::json!({"nodes": []}))?;
    scene.nodes = vec![parent];
    let scene = root.push(scene);
    root.scene = Some(scene);
    let mut buffer: json::Buffer = from_json(serde_json::json!({"byteLength": bin.len()}))?;
    buffer.uri = None;
    root.push(buffer);

    // Names after serialisation, as in `glb` (gltf-json's `names` feature).
    let mut doc = serde_json::to_value(&root).map_err(|e| PreviewError::Gltf(e.to_string()))?;
    super::name_nodes(&mut doc, &names);
    if let Some(ms) = doc.get_mut("meshes").and_then(|n| n.as_array_mut()) {
        for (obj, t) in ms.iter_mut().zip(tiles) {
            if let Some(obj) = obj.as_object_mut() {
                obj.insert("name".to_string(), serde_json::Value::from(t.name));
            }
        }
    }
    let json_bytes = serde_json::to_vec(&doc).map_err(|e| PreviewError::Gltf(e.to_string()))?;
    write_glb(json_bytes, bin)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(w: usize, h: usize, tilt: f64) -> FacetField {
        let n = w * h;
        FacetField {
            w,
            h,
            facet_size_mm: 0.5,
            p: vec![tilt; n],
            q: vec![0.0; n],
            z_mm: vec![0.0; n],
        }
    }

    #[test]
    fn one_mesh_per_distinct_tile_and_one_node_per_copy() {
        let (a, b) = (field(4, 3, 0.2), field(2, 2, -0.1));
        let finish = Finish {
            base_color: [0.9, 0.9, 0.9],
            roughness: 0.2,
        };
        let tiles = [
            PanelTile {
                name: "a",
                facets: &a,
                finish: finish.clone(),
                repeat: [1, 1],
            },
            PanelTile {
                name: "b",
                facets: &b,
                finish,
                repeat: [2, 1],
            },
        ];
        let placements = [(0, [0.0, 0.0]), (1, [5.0, 0.0]), (0, [0.0, 4.0])];
        let bytes = panel_glb(&tiles, &placements, 1.0, "glint test").unwrap();
        let (doc, _, _) = gltf::import_slice(&bytes).expect("valid glb");
        assert_eq!(doc.meshes().count(), 2);
        let nodes: Vec<_> = doc.nodes().filter(|n| n.mesh().is_some()).collect();
        assert_eq!(nodes.len(), 4, "a, b twice (repeat 2×1), a");
        // glint (x, y) mm ↦ glTF (x, −z) m; the second copy of b is one tile further in x.
        let t = |i: usize| nodes[i].transform().decomposed().0;
        assert!((t(1)[0] - 0.005).abs() < 1e-7 && (t(2)[0] - 0.006).abs() < 1e-7);
        assert!((t(3)[2] + 0.004).abs() < 1e-7);
        assert!(panel_glb(&tiles, &[(2, [0.0, 0.0])], 1.0, "g").is_err());
        assert!(panel_glb(&tiles, &[], 1.0, "g").is_err());
    }
}
