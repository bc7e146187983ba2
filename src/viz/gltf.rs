//! A picture as binary glTF 2.0 (`.glb`) for Blender and web viewers: one node and mesh per
//! part (table, objects, hand links) with positions, normals, 32-bit indices and a plain
//! material of the part's colour, under a root node that turns the project's z-up world
//! into glTF's y-up. Positions are in metres.

use serde_json::json;

use super::picture::Picture;

/// The root node's rotation (x, y, z, w): -90 degrees about x, so world z becomes glTF y.
pub const Z_UP_TO_Y_UP: [f64; 4] = [
    -std::f64::consts::FRAC_1_SQRT_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
];

/// The `.glb` bytes of `picture`.
pub fn glb(picture: &Picture) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut meshes = Vec::new();
    let mut materials = Vec::new();
    let mut nodes = vec![json!({})]; // the root, filled in below
    let mut children = Vec::new();
    let mut view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| -> usize {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        views.push(json!({
            "buffer": 0,
            "byteOffset": bin.len(),
            "byteLength": bytes.len(),
            "target": target,
        }));
        bin.extend_from_slice(bytes);
        views.len() - 1
    };
    for part in &picture.parts {
        let m = &part.mesh;
        if m.triangles.is_empty() {
            continue;
        }
        let floats = |v: &[[f32; 3]]| -> Vec<u8> {
            v.iter()
                .flat_map(|p| p.iter().flat_map(|x| x.to_le_bytes()))
                .collect()
        };
        let (lo, hi) = m.bounds();
        let pv = view(&mut bin, &floats(&m.positions), 34962);
        accessors.push(json!({
            "bufferView": pv, "componentType": 5126, "count": m.positions.len(),
            "type": "VEC3", "min": lo, "max": hi,
        }));
        let pa = accessors.len() - 1;
        let nv = view(&mut bin, &floats(&m.normals), 34962);
        accessors.push(json!({
            "bufferView": nv, "componentType": 5126, "count": m.normals.len(), "type": "VEC3",
        }));
        let na = accessors.len() - 1;
        let idx: Vec<u8> = m
            .triangles
            .iter()
            .flat_map(|t| t.iter().flat_map(|i| i.to_le_bytes()))
            .collect();
        let iv = view(&mut bin, &idx, 34963);
        accessors.push(json!({
            "bufferView": iv, "componentType": 5125, "count": 3 * m.triangles.len(),
            "type": "SCALAR",
        }));
        let ia = accessors.len() - 1;
        materials.push(json!({
            "name": part.name,
            "pbrMetallicRoughness": {
                "baseColorFactor": [part.color[0], part.color[1], part.color[2], 1.0],
                "metallicFactor": 0.0,
                "roughnessFactor": 1.0 - 0.6 * part.shine,
            },
            "doubleSided": true,
        }));
        meshes.push(json!({
            "name": part.name,
            "primitives": [{
                "attributes": {"POSITION": pa, "NORMAL": na},
                "indices": ia,
                "material": materials.len() - 1,
            }],
        }));
        nodes.push(json!({"name": part.name, "mesh": meshes.len() - 1}));
        children.push(nodes.len() - 1);
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    nodes[0] = json!({"name": "multigrasp", "rotation": Z_UP_TO_Y_UP, "children": children});
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": concat!("multigrasp ", env!("CARGO_PKG_VERSION"))},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
    });
    if !bin.is_empty() {
        doc["buffers"] = json!([{"byteLength": bin.len()}]);
    }
    let mut text = serde_json::to_vec(&doc).expect("json");
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    out
}
