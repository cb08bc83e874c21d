//! glTF 2.0 binary preview of one tile (DESIGN.md §2 "preview").
//!
//! The designed surface is drawn as what the mill is asked to make: one flat-shaded plane
//! per facet, the vertical walls where neighbouring planes do not meet (DESIGN.md §2
//! "integrate": the discontinuities whose area is A_v), the tile's outer side walls down to
//! a floor and the floor itself, so the tile is a closed solid. Tiling is done by instancing
//! (many nodes, one mesh) so a 3×3 preview costs only a few nodes more than a 1×1.
//!
//! Frames: glint is z-up in mm; glTF is y-up in metres. (x, y, z) ↦ (x, z, −y)·0.001 is a
//! proper rotation (det = +1), so counter-clockwise winding seen from outside is preserved.

mod mesh;
mod panel;

use super::{check_finite, PreviewError};
use crate::types::{FacetField, HeightView};
use gltf_json as json;
use json::validation::Checked::Valid;
use json::validation::USize64;
use mesh::{raster_mesh, tile_mesh, validate_facets, validate_raster, MeshBuf};
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::io::Write;

pub use panel::{panel_glb, PanelTile};

/// The preview's surface finish: a metallic PBR material.
#[derive(Clone, Debug, PartialEq)]
pub struct Finish {
    /// Linear RGB base colour.
    pub base_color: [f64; 3],
    /// PBR roughness.
    pub roughness: f64,
}

/// How the preview is laid out.
#[derive(Clone, Debug, PartialEq)]
pub struct GlbOptions {
    /// n × m instanced copies of the tile (node 1's children); `[1, 1]` means no tiling
    /// node at all.
    pub tiling: [usize; 2],
    /// Thickness of a base block below the lowest surface point, mm. `None` puts the floor
    /// at the lowest point (the solid is still closed).
    pub base_thickness_mm: Option<f64>,
    /// `asset.generator`, e.g. "glint 0.1.0".
    pub generator: String,
}

impl Default for GlbOptions {
    fn default() -> Self {
        GlbOptions {
            tiling: [1, 1],
            base_thickness_mm: None,
            generator: "glint 0.1.0".to_string(),
        }
    }
}

/// Largest number of instanced tiles accepted (a preview, not a production layout).
pub const MAX_TILES: usize = 10_000;
/// The as-milled raster is decimated to at most this many samples along each axis.
pub const MILLED_MAX_GRID: usize = 200;

/// glint (x, y, z) mm → glTF (x, z, −y) m.
fn to_gltf_pos(p: [f64; 3]) -> [f32; 3] {
    [
        (p[0] * 1e-3) as f32,
        (p[2] * 1e-3) as f32,
        (-p[1] * 1e-3) as f32,
    ]
}
fn to_gltf_dir(n: [f64; 3]) -> [f32; 3] {
    [n[0] as f32, n[2] as f32, (-n[1]) as f32]
}

/// Give the serialised document's nodes their names: gltf-json only has `name` fields with
/// its `names` feature (see [`from_json`]).
fn name_nodes(doc: &mut serde_json::Value, names: &[(usize, String)]) {
    if let Some(nodes) = doc.get_mut("nodes").and_then(|n| n.as_array_mut()) {
        for (i, name) in names {
            if let Some(obj) = nodes.get_mut(*i).and_then(|n| n.as_object_mut()) {
                obj.insert("name".to_string(), serde_json::Value::from(name.as_str()));
            }
        }
    }
}

/// Builds a gltf-json object from the fields it needs. Several gltf-json types have no
/// `Default` and a `name` field that exists only with the crate's `names` feature (which
/// the `gltf` dev-dependency switches on in tests), so a struct literal cannot compile in
/// both builds; deserialising the required fields does.
fn from_json<T: DeserializeOwned>(v: serde_json::Value) -> Result<T, PreviewError> {
    serde_json::from_value(v).map_err(|e| PreviewError::Gltf(e.to_string()))
}

/// Appends one mesh's vertex and index data to `bin` and its accessors / buffer views /
/// mesh to `root`; returns the mesh index.
fn push_mesh(
    root: &mut json::Root,
    bin: &mut Vec<u8>,
    m: &MeshBuf,
    material: json::Index<json::Material>,
) -> Result<json::Index<json::Mesh>, PreviewError> {
    let pos: Vec<[f32; 3]> = m.pos.iter().map(|&p| to_gltf_pos(p)).collect();
    let nrm: Vec<[f32; 3]> = m.nrm.iter().map(|&n| to_gltf_dir(n)).collect();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in &pos {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let view = |root: &mut json::Root,
                bin: &mut Vec<u8>,
                bytes: Vec<u8>,
                target: json::buffer::Target|
     -> Result<json::Index<json::buffer::View>, PreviewError> {
        let mut v: json::buffer::View =
            from_json(serde_json::json!({"buffer": 0, "byteLength": bytes.len()}))?;
        v.byte_offset = Some(USize64::from(bin.len()));
        v.target = Some(Valid(target));
        bin.extend_from_slice(&bytes);
        Ok(root.push(v))
    };
    let vec3_bytes = |a: &[[f32; 3]]| {
        let mut b = Vec::with_capacity(a.len() * 12);
        for v in a {
            for c in v {
                b.extend_from_slice(&c.to_le_bytes());
            }
        }
        b
    };
    let idx_bytes: Vec<u8> = m.idx.iter().flat_map(|i| i.to_le_bytes()).collect();
    let pos_view = view(
        root,
        bin,
        vec3_bytes(&pos),
        json::buffer::Target::ArrayBuffer,
    )?;
    let nrm_view = view(
        root,
        bin,
        vec3_bytes(&nrm),
        json::buffer::Target::ArrayBuffer,
    )?;
    let idx_view = view(
        root,
        bin,
        idx_bytes,
        json::buffer::Target::ElementArrayBuffer,
    )?;
    let accessor = |view: json::Index<json::buffer::View>,
                    count: usize,
                    ty: &str,
                    component: u32|
     -> Result<json::Accessor, PreviewError> {
        let mut a: json::Accessor = from_json(serde_json::json!({
            "componentType": component, "count": count, "type": ty
        }))?;
        a.buffer_view = Some(view);
        Ok(a)
    };
    const FLOAT: u32 = 5126;
    const UNSIGNED_INT: u32 = 5125;
    let mut pa = accessor(pos_view, pos.len(), "VEC3", FLOAT)?;
    pa.min = Some(serde_json::json!(lo));
    pa.max = Some(serde_json::json!(hi));
    let pa = root.push(pa);
    let na = root.push(accessor(nrm_view, nrm.len(), "VEC3", FLOAT)?);
    let ia = root.push(accessor(idx_view, m.idx.len(), "SCALAR", UNSIGNED_INT)?);
    let mut attributes = BTreeMap::new();
    attributes.insert(Valid(json::mesh::Semantic::Positions), pa);
    attributes.insert(Valid(json::mesh::Semantic::Normals), na);
    let primitive = json::mesh::Primitive {
        attributes,
        extensions: Default::default(),
        extras: Default::default(),
        indices: Some(ia),
        material: Some(material),
        mode: Valid(json::mesh::Mode::Triangles),
        targets: None,
    };
    let mut mesh: json::Mesh = from_json(serde_json::json!({"primitives": []}))?;
    mesh.primitives.push(primitive);
    Ok(root.push(mesh))
}

fn clamp01(v: f64) -> f32 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(0.0, 1.0) as f32
    }
}

/// The tile as a glTF 2.0 binary (.glb).
///
/// Node 0 is the tile (mesh 0). With tiling n × m ≠ 1 × 1, node 1 is the scene root: a
/// tiling parent whose n·m children (node 0 at offset (0, 0) among them) all reference
/// mesh 0, translated by whole tile sizes along glint +x and +y. With `milled`, a node
/// named "as-milled" holds a second mesh of the (decimated) as-milled raster, placed beside
/// the tiled block along +x, in the raster's own height frame. Material: metallic PBR with
/// the finish's base colour and roughness.
pub fn glb(
    facets: &FacetField,
    material: &Finish,
    milled: Option<HeightView<'_>>,
    opts: &GlbOptions,
) -> Result<Vec<u8>, PreviewError> {
    let mut out = Vec::new();
    glb_to(facets, material, milled, opts, &mut out)?;
    Ok(out)
}

/// [`glb`] written to `out`: the container's header needs both chunks' lengths, so the
/// JSON and the binary chunk are built first (the binary chunk is bounded: one tile's
/// facets and the as-milled raster decimated to [`MILLED_MAX_GRID`] a side), then
/// written out without being copied into one whole file.
pub fn glb_to(
    facets: &FacetField,
    material: &Finish,
    milled: Option<HeightView<'_>>,
    opts: &GlbOptions,
    out: &mut dyn Write,
) -> Result<(), PreviewError> {
    validate_facets(facets)?;
    let [tn, tm] = opts.tiling;
    let tiles = tn.checked_mul(tm).unwrap_or(0);
    if tn == 0 || tm == 0 || tiles > MAX_TILES {
        return Err(PreviewError::BadSize {
            what: "tiling",
            value: tn.max(tm),
        });
    }
    let base = opts.base_thickness_mm.unwrap_or(0.0);
    if !(base.is_finite() && base >= 0.0) {
        return Err(PreviewError::BadValue {
            what: "base_thickness_mm",
            value: base,
        });
    }
    for c in material.base_color {
        check_finite("material base_color", c)?;
    }
    check_finite("material roughness", material.roughness)?;
    if let Some(r) = milled {
        validate_raster(&r)?;
    }

    let floor = facets.bottom_mm() - base;
    let tile = tile_mesh(facets, floor);

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(opts.generator.clone()),
            ..Default::default()
        },
        ..Default::default()
    };
    let mat = root.push(json::Material {
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([
                clamp01(material.base_color[0]),
                clamp01(material.base_color[1]),
                clamp01(material.base_color[2]),
                1.0,
            ]),
            metallic_factor: json::material::StrengthFactor(1.0),
            roughness_factor: json::material::StrengthFactor(clamp01(material.roughness)),
            ..Default::default()
        },
        ..Default::default()
    });
    let mut bin = Vec::new();
    let tile_mesh_idx = push_mesh(&mut root, &mut bin, &tile, mat)?;

    let mut names: Vec<(usize, String)> = Vec::new();
    let tile_node = root.push(json::Node {
        mesh: Some(tile_mesh_idx),
        ..Default::default()
    });
    names.push((tile_node.value(), "tile".to_string()));
    let (tw_m, th_m) = (
        facets.w as f64 * facets.facet_size_mm * 1e-3,
        facets.h as f64 * facets.facet_size_mm * 1e-3,
    );
    let mut scene_nodes = vec![tile_node];
    if tiles > 1 {
        let parent = root.push(json::Node::default());
        let mut children = Vec::with_capacity(tiles);
        for j in 0..tm {
            for i in 0..tn {
                if i == 0 && j == 0 {
                    children.push(tile_node);
                    continue;
                }
                // glint (+x, +y) ↦ glTF (+x, −z).
                let c = root.push(json::Node {
                    mesh: Some(tile_mesh_idx),
                    translation: Some([(i as f64 * tw_m) as f32, 0.0, (-(j as f64) * th_m) as f32]),
                    ..Default::default()
                });
                names.push((c.value(), format!("tile {i},{j}")));
                children.push(c);
            }
        }
        root.nodes[parent.value()].children = Some(children);
        names.push((parent.value(), "tiling".to_string()));
        scene_nodes = vec![parent];
    }
    if let Some(r) = milled {
        let rm = raster_mesh(&r);
        let mi = push_mesh(&mut root, &mut bin, &rm, mat)?;
        let gap = 0.1 * tw_m;
        let node = root.push(json::Node {
            mesh: Some(mi),
            translation: Some([(tn as f64 * tw_m + gap) as f32, 0.0, 0.0]),
            ..Default::default()
        });
        names.push((node.value(), "as-milled".to_string()));
        scene_nodes.push(node);
    }
    let mut scene: json::Scene = from_json(serde_json::json!({"nodes": []}))?;
    scene.nodes = scene_nodes;
    let scene = root.push(scene);
    root.scene = Some(scene);
    let mut buffer: json::Buffer = from_json(serde_json::json!({"byteLength": bin.len()}))?;
    buffer.uri = None;
    root.push(buffer);

    // Names go in after serialisation: gltf-json only has `name` fields with its `names`
    // feature (see `from_json`). serde_json's map keeps a fixed key order, so the text is
    // a pure function of the document.
    let mut doc = serde_json::to_value(&root).map_err(|e| PreviewError::Gltf(e.to_string()))?;
    name_nodes(&mut doc, &names);
    if let Some(meshes) = doc.get_mut("meshes").and_then(|n| n.as_array_mut()) {
        for (i, name) in ["tile", "as-milled"].iter().enumerate() {
            if let Some(obj) = meshes.get_mut(i).and_then(|n| n.as_object_mut()) {
                obj.insert("name".to_string(), serde_json::Value::from(*name));
            }
        }
    }
    let json_bytes = serde_json::to_vec(&doc).map_err(|e| PreviewError::Gltf(e.to_string()))?;
    write_glb_to(json_bytes, bin, out)
}

/// [`write_glb_to`] into a new buffer.
fn write_glb(json_bytes: Vec<u8>, bin: Vec<u8>) -> Result<Vec<u8>, PreviewError> {
    let mut out = Vec::new();
    write_glb_to(json_bytes, bin, &mut out)?;
    Ok(out)
}

/// GLB container (glTF 2.0 spec §4.4): 12-byte header, JSON chunk padded with spaces, BIN
/// chunk padded with zeros, every chunk 4-byte aligned.
fn write_glb_to(
    mut json_bytes: Vec<u8>,
    mut bin: Vec<u8>,
    out: &mut dyn Write,
) -> Result<(), PreviewError> {
    while json_bytes.len() & 3 != 0 {
        json_bytes.push(b' ');
    }
    while bin.len() & 3 != 0 {
        bin.push(0);
    }
    let total = 12 + 8 + json_bytes.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let total32 = u32::try_from(total)
        .map_err(|_| PreviewError::Gltf(format!("{total} bytes exceed the GLB limit")))?;
    let mut head = Vec::with_capacity(20);
    head.extend_from_slice(b"glTF");
    head.extend_from_slice(&2u32.to_le_bytes());
    head.extend_from_slice(&total32.to_le_bytes());
    head.extend_from_slice(&(json_bytes.len() as u32).to_le_bytes());
    head.extend_from_slice(&0x4E4F_534Au32.to_le_bytes());
    let write = |out: &mut dyn Write| -> std::io::Result<()> {
        out.write_all(&head)?;
        out.write_all(&json_bytes)?;
        if !bin.is_empty() {
            out.write_all(&(bin.len() as u32).to_le_bytes())?;
            out.write_all(&0x004E_4942u32.to_le_bytes())?;
            out.write_all(&bin)?;
        }
        Ok(())
    };
    write(out).map_err(|e| PreviewError::Io(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::mesh::decimate;
    use super::*;
    use crate::types::HeightRaster;
    use glam::DVec3;
    use rand::{Rng, SeedableRng};

    fn random_field(w: usize, h: usize, seed: u64) -> FacetField {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let n = w * h;
        let p: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.5..1.5)).collect();
        let q: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.5..1.5)).collect();
        let mut z: Vec<f64> = (0..n).map(|_| rng.gen_range(0.0..0.4)).collect();
        let lo = z.iter().cloned().fold(f64::INFINITY, f64::min);
        z.iter_mut().for_each(|v| *v -= lo);
        FacetField {
            w,
            h,
            facet_size_mm: 0.5,
            p,
            q,
            z_mm: z,
        }
    }

    fn material() -> Finish {
        Finish {
            base_color: [0.91, 0.92, 0.92],
            roughness: 0.15,
        }
    }

    struct Read {
        doc: gltf::Document,
        buffers: Vec<gltf::buffer::Data>,
    }

    fn read(bytes: &[u8]) -> Read {
        let (doc, buffers, _) = gltf::import_slice(bytes).expect("valid glb");
        Read { doc, buffers }
    }

    /// (positions, normals, indices) of mesh `m`'s only primitive.
    fn geometry(r: &Read, m: usize) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, Vec<u32>) {
        let mesh = r.doc.meshes().nth(m).unwrap();
        let prim = mesh.primitives().next().unwrap();
        let rd = prim.reader(|b| Some(&r.buffers[b.index()]));
        (
            rd.read_positions().unwrap().collect(),
            rd.read_normals().unwrap().collect(),
            rd.read_indices().unwrap().into_u32().collect(),
        )
    }

    /// Signed volume by the divergence theorem; positive iff the closed mesh is wound
    /// counter-clockwise seen from outside.
    fn signed_volume(pos: &[[f32; 3]], idx: &[u32]) -> f64 {
        let v = |i: u32| pos[i as usize].map(|c| c as f64);
        idx.chunks(3)
            .map(|t| {
                DVec3::from(v(t[0])).dot(DVec3::from(v(t[1])).cross(DVec3::from(v(t[2])))) / 6.0
            })
            .sum()
    }

    #[test]
    fn closed_solid_volume_matches_brute_force_integral() {
        for (seed, base) in [(1u64, None), (2, Some(0.7))] {
            let f = random_field(7, 5, seed);
            let opts = GlbOptions {
                base_thickness_mm: base,
                ..Default::default()
            };
            let bytes = glb(&f, &material(), None, &opts).unwrap();
            let r = read(&bytes);
            let (pos, _, idx) = geometry(&r, 0);
            // ∫ (z − floor) dA: a plane's mean over a facet is its centre height.
            let floor = f.bottom_mm() - base.unwrap_or(0.0);
            let s = f.facet_size_mm;
            let brute: f64 = f.z_mm.iter().map(|z| (z - floor) * s * s).sum::<f64>() * 1e-9;
            let vol = signed_volume(&pos, &idx);
            assert!(
                (vol - brute).abs() < 1e-5 * brute,
                "seed {seed}: mesh volume {vol} vs integral {brute}"
            );
        }
    }

    #[test]
    fn vertex_count_bounds_and_facet_normals() {
        // Flat facets at distinct heights: every interior edge and every outer edge has a
        // full quad wall (base > 0 keeps the lowest facet's outer walls non-degenerate).
        let (w, h) = (4usize, 3usize);
        let mut f = random_field(w, h, 3);
        f.p.iter_mut().for_each(|v| *v = 0.0);
        f.q.iter_mut().for_each(|v| *v = 0.0);
        let opts = GlbOptions {
            base_thickness_mm: Some(0.25),
            ..Default::default()
        };
        let r = read(&glb(&f, &material(), None, &opts).unwrap());
        let (pos, _, idx) = geometry(&r, 0);
        let interior = (w - 1) * h + w * (h - 1);
        let outer = 2 * (w + h);
        assert_eq!(pos.len(), 4 * w * h + 4 * interior + 4 * outer + 4);
        assert_eq!(idx.len(), 6 * (w * h + interior + outer + 1));

        // Sloped random field: bounds and normals of the top faces.
        let f = random_field(6, 4, 4);
        let bytes = glb(&f, &material(), None, &GlbOptions::default()).unwrap();
        let r = read(&bytes);
        let (pos, nrm, idx) = geometry(&r, 0);
        assert!(idx.iter().all(|&i| (i as usize) < pos.len()));
        let prim = r.doc.meshes().next().unwrap().primitives().next().unwrap();
        let bb = prim.bounding_box();
        let s = f.facet_size_mm * 1e-3;
        let expect_min = [0.0, f.bottom_mm() * 1e-3, -(f.h as f64) * s];
        let expect_max = [f.w as f64 * s, f.top_mm() * 1e-3, 0.0];
        for k in 0..3 {
            assert!((bb.min[k] as f64 - expect_min[k]).abs() < 1e-7, "min {k}");
            assert!((bb.max[k] as f64 - expect_max[k]).abs() < 1e-7, "max {k}");
        }
        for i in 0..f.w * f.h {
            let l = (1.0 + f.p[i] * f.p[i] + f.q[i] * f.q[i]).sqrt();
            let want = [-f.p[i] / l, 1.0 / l, f.q[i] / l];
            let (fx, fy) = ((i % f.w) as f64, (i / f.w) as f64);
            for c in 0..4 {
                let v = 4 * i + c;
                for k in 0..3 {
                    assert!((nrm[v][k] as f64 - want[k]).abs() < 1e-6, "normal {i}");
                }
                // The vertex lies on facet i's plane, inside its square.
                let (x, y) = (pos[v][0] as f64 * 1e3, -pos[v][2] as f64 * 1e3);
                let zs = f.plane_height(i, x, y);
                assert!((pos[v][1] as f64 * 1e3 - zs).abs() < 1e-4, "vertex {v}");
                let (u, w_) = (x / f.facet_size_mm - fx, y / f.facet_size_mm - fy);
                assert!((-1e-4..=1.0001).contains(&u) && (-1e-4..=1.0001).contains(&w_));
            }
        }
        for n in &nrm {
            let l2: f32 = n.iter().map(|c| c * c).sum();
            assert!((l2 - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn tiling_instances_one_mesh_and_stays_small() {
        let f = random_field(8, 8, 5);
        let one = glb(&f, &material(), None, &GlbOptions::default()).unwrap();
        let opts = GlbOptions {
            tiling: [3, 3],
            ..Default::default()
        };
        let nine = glb(&f, &material(), None, &opts).unwrap();
        assert!(
            (nine.len() as f64) < 1.2 * one.len() as f64,
            "{} vs {}",
            nine.len(),
            one.len()
        );
        let r = read(&nine);
        assert_eq!(r.doc.meshes().count(), 1);
        let nodes: Vec<_> = r.doc.nodes().collect();
        assert_eq!(nodes[0].mesh().unwrap().index(), 0);
        let children: Vec<_> = nodes[1].children().collect();
        assert_eq!(children.len(), 9);
        let mut offsets = Vec::new();
        for c in &children {
            assert_eq!(c.mesh().unwrap().index(), 0);
            let t = c.transform().decomposed().0;
            offsets.push([(t[0] * 1e4).round() as i64, (t[2] * 1e4).round() as i64]);
        }
        offsets.sort();
        offsets.dedup();
        assert_eq!(offsets.len(), 9, "distinct translations");
        let scene = r.doc.default_scene().unwrap();
        assert_eq!(
            scene.nodes().map(|n| n.index()).collect::<Vec<_>>(),
            vec![1]
        );
        assert_eq!(
            r.doc.as_json().asset.generator.as_deref(),
            Some("glint 0.1.0")
        );
    }

    #[test]
    fn as_milled_mesh_is_decimated_and_named() {
        let f = random_field(5, 5, 6);
        let (nx, ny) = (450usize, 230usize);
        let raster = HeightRaster {
            nx,
            ny,
            dx_mm: 2.5 / (nx - 1) as f64,
            dy_mm: 2.5 / (ny - 1) as f64,
            z_mm: (0..nx * ny)
                .map(|k| f.height_at((k % nx) as f64 * 2.5 / (nx - 1) as f64, 0.0) as f32)
                .collect(),
        };
        let bytes = glb(&f, &material(), Some(raster.view()), &GlbOptions::default()).unwrap();
        let r = read(&bytes);
        let node = r
            .doc
            .nodes()
            .find(|n| n.name() == Some("as-milled"))
            .expect("as-milled node");
        let m = node.mesh().unwrap().index();
        assert_ne!(m, 0);
        let (pos, nrm, idx) = geometry(&r, m);
        assert!(pos.len() <= (MILLED_MAX_GRID + 1) * (MILLED_MAX_GRID + 1));
        assert_eq!(pos.len(), decimate(nx, 200).len() * decimate(ny, 200).len());
        assert_eq!(idx.len() % 6, 0);
        // The decimated sheet spans the whole raster.
        let xmax = pos.iter().map(|p| p[0]).fold(f32::MIN, f32::max) as f64;
        assert!((xmax - 2.5e-3).abs() < 1e-8);
        // Normals point up (y in glTF) and are unit.
        for n in &nrm {
            assert!(n[1] > 0.0);
            assert!((n.iter().map(|c| c * c).sum::<f32>() - 1.0).abs() < 1e-5);
        }
        // Counter-clockwise from above: each triangle's geometric normal points up.
        for t in idx.chunks(3) {
            let v = |i: u32| DVec3::from(pos[i as usize].map(|c| c as f64));
            let c = (v(t[1]) - v(t[0])).cross(v(t[2]) - v(t[0]));
            assert!(c.y > 0.0);
        }
    }

    #[test]
    fn deterministic_bytes_and_glb_layout() {
        let f = random_field(6, 6, 7);
        let opts = GlbOptions {
            tiling: [2, 3],
            base_thickness_mm: Some(0.5),
            generator: "glint test".into(),
        };
        let a = glb(&f, &material(), None, &opts).unwrap();
        let b = glb(&f.clone(), &material(), None, &opts).unwrap();
        assert_eq!(a, b);
        assert_eq!(&a[0..4], b"glTF");
        assert_eq!(
            u32::from_le_bytes(a[8..12].try_into().unwrap()) as usize,
            a.len()
        );
        assert_eq!(a.len() % 4, 0);
        let jlen = u32::from_le_bytes(a[12..16].try_into().unwrap()) as usize;
        assert_eq!(jlen % 4, 0);
        // A different seed gives different bytes (the test can fail).
        let c = glb(&random_field(6, 6, 8), &material(), None, &opts).unwrap();
        assert_ne!(a, c);
    }

    #[test]
    fn bad_input_is_an_error() {
        let f = random_field(3, 3, 9);
        let mat = material();
        let o = GlbOptions::default();
        let mut g = f.clone();
        g.p.pop();
        assert!(matches!(
            glb(&g, &mat, None, &o),
            Err(PreviewError::LengthMismatch { .. })
        ));
        let mut g = f.clone();
        g.z_mm[4] = f64::NAN;
        assert!(glb(&g, &mat, None, &o).is_err());
        let mut g = f.clone();
        g.facet_size_mm = 0.0;
        assert!(glb(&g, &mat, None, &o).is_err());
        let bad = GlbOptions {
            tiling: [0, 2],
            ..Default::default()
        };
        assert!(glb(&f, &mat, None, &bad).is_err());
        let bad = GlbOptions {
            base_thickness_mm: Some(-1.0),
            ..Default::default()
        };
        assert!(glb(&f, &mat, None, &bad).is_err());
        let r = HeightRaster {
            nx: 3,
            ny: 3,
            dx_mm: 0.1,
            dy_mm: 0.1,
            z_mm: vec![0.0; 8],
        };
        assert!(glb(&f, &mat, Some(r.view()), &o).is_err());
        let empty = FacetField {
            w: 0,
            h: 0,
            facet_size_mm: 1.0,
            p: vec![],
            q: vec![],
            z_mm: vec![],
        };
        assert!(glb(&empty, &mat, None, &o).is_err());
    }

    /// Writes sample files for the Khronos validator (run with --ignored; see report).
    #[test]
    #[ignore]
    fn write_samples_for_validator() {
        let dir = std::env::temp_dir().join("glint_glb_samples");
        std::fs::create_dir_all(&dir).unwrap();
        let f = random_field(30, 30, 11);
        let raster = HeightRaster {
            nx: 301,
            ny: 301,
            dx_mm: 0.05,
            dy_mm: 0.05,
            z_mm: (0..301 * 301)
                .map(|k| f.height_at((k % 301) as f64 * 0.05, (k / 301) as f64 * 0.05) as f32)
                .collect(),
        };
        let t0 = std::time::Instant::now();
        let cases = [
            ("plain", [1, 1], None, None),
            ("tiled_base", [3, 3], Some(1.0), None),
            ("milled", [2, 2], Some(0.5), Some(raster.view())),
        ];
        for (name, tiling, base, milled) in cases {
            let opts = GlbOptions {
                tiling,
                base_thickness_mm: base,
                ..Default::default()
            };
            let b = glb(&f, &material(), milled, &opts).unwrap();
            println!("{name}: {} bytes", b.len());
            std::fs::write(dir.join(format!("{name}.glb")), b).unwrap();
        }
        println!("3 files in {:?} ({:?})", dir, t0.elapsed());
    }
}
