//! Writing meshes, atomically: Wavefront OBJ (positions and triangles, metres) and binary glTF
//! (several named, coloured meshes in one scene), as bytes or as files.

use std::io::Write as _;
use std::path::Path;

use super::mesh::TriMesh;

/// The OBJ text of `mesh`: `header` lines as `#` comments, then positions (Rust's shortest
/// round-trip formatting, so they read back bit-exactly) and 1-based triangles.
pub fn obj_bytes(mesh: &TriMesh, header: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(mesh.num_vertices() * 40 + mesh.num_triangles() * 24);
    // Writing into a Vec cannot fail.
    for line in header.lines() {
        writeln!(out, "# {line}").ok();
    }
    for p in &mesh.positions {
        writeln!(out, "v {} {} {}", p.x, p.y, p.z).ok();
    }
    for [a, b, c] in &mesh.triangles {
        writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1).ok();
    }
    out
}

/// Writes [`obj_bytes`] of `mesh` to `path`: written to a temporary file beside it and renamed
/// into place, so a reader never sees half a file.
pub fn write_obj(mesh: &TriMesh, path: &Path, header: &str) -> std::io::Result<()> {
    write_atomic(path, &obj_bytes(mesh, header))
}

/// One mesh of a [`write_glb`] scene.
#[derive(Clone, Copy, Debug)]
pub struct GlbPart<'a> {
    /// Node and mesh name (`body`, `hand_right`, `object`, …).
    pub name: &'a str,
    pub mesh: &'a TriMesh,
    /// Linear RGBA base colour of the part's material.
    pub colour: [f32; 4],
}

/// The binary glTF 2.0 bytes of `parts`: one node, mesh and material per part, positions and
/// smooth normals as `f32`, triangles as `u32` indices, in one buffer. Coordinates are written as
/// given (the caller's frame, metres); glTF viewers treat +y as up, so camera-space data shows
/// upside down in them unless the caller turns it.
///
/// The JSON is assembled with `serde_json` and wrapped by the `gltf` crate's GLB writer: the
/// format needs only a handful of fixed objects, so the full `gltf-json` type tree buys nothing.
pub fn glb_bytes(parts: &[GlbPart<'_>]) -> std::io::Result<Vec<u8>> {
    use serde_json::json;
    let mut bin: Vec<u8> = Vec::new();
    let (mut views, mut accessors, mut meshes, mut nodes, mut materials) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (k, part) in parts.iter().enumerate() {
        let m = part.mesh;
        let normals = m.vertex_normals();
        let aabb = m.aabb();
        let mut view = |bytes: &[u8], target: u32| {
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            let offset = bin.len();
            bin.extend_from_slice(bytes);
            views.push(
                json!({ "buffer": 0, "byteOffset": offset, "byteLength": bytes.len(), "target": target }),
            );
            views.len() - 1
        };
        let pos_view = view(bytemuck::cast_slice(&m.positions), 34962);
        let nrm_view = view(bytemuck::cast_slice(&normals), 34962);
        let idx_view = view(bytemuck::cast_slice(&m.triangles), 34963);
        let (lo, hi) = aabb.map_or(([0.0; 3], [0.0; 3]), |b| (b.min.to_array(), b.max.to_array()));
        let base = accessors.len();
        accessors.push(json!({ "bufferView": pos_view, "componentType": 5126, "count": m.num_vertices(),
            "type": "VEC3", "min": lo, "max": hi }));
        accessors.push(json!({ "bufferView": nrm_view, "componentType": 5126, "count": m.num_vertices(), "type": "VEC3" }));
        accessors.push(json!({ "bufferView": idx_view, "componentType": 5125, "count": 3 * m.num_triangles(), "type": "SCALAR" }));
        materials.push(json!({ "name": part.name, "doubleSided": true,
            "pbrMetallicRoughness": { "baseColorFactor": part.colour, "metallicFactor": 0.0, "roughnessFactor": 0.8 } }));
        meshes.push(json!({ "name": part.name, "primitives": [{
            "attributes": { "POSITION": base, "NORMAL": base + 1 }, "indices": base + 2, "material": k, "mode": 4 }] }));
        nodes.push(json!({ "name": part.name, "mesh": k }));
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut root = json!({
        "asset": { "version": "2.0", "generator": "grasphoi" },
        "scene": 0,
        "scenes": [{ "nodes": (0..parts.len()).collect::<Vec<_>>() }],
        "nodes": nodes, "meshes": meshes, "materials": materials,
        "accessors": accessors, "bufferViews": views,
    });
    if !bin.is_empty() {
        root["buffers"] = json!([{ "byteLength": bin.len() }]);
    }
    let json = serde_json::to_vec(&root).map_err(std::io::Error::other)?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: json.into(),
        bin: (!bin.is_empty()).then(|| bin.into()),
    };
    glb.to_vec().map_err(std::io::Error::other)
}

/// Writes [`glb_bytes`] of `parts` to `path` atomically.
pub fn write_glb(parts: &[GlbPart<'_>], path: &Path) -> std::io::Result<()> {
    write_atomic(path, &glb_bytes(parts)?)
}

/// Writes `bytes` to a temporary file beside `path`, then renames it over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        std::fs::remove_file(&tmp).ok();
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{LoadOptions, load_mesh};
    use glam::Vec3;

    #[test]
    fn obj_round_trip_is_exact() {
        let m = TriMesh::icosphere(Vec3::new(0.1, -0.2, 0.3), 0.05, 2);
        let dir = std::env::temp_dir().join(format!("grasphoi-save-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ball.obj");
        write_obj(&m, &path, "a test ball\nmetres").unwrap();
        let back = load_mesh(&path, LoadOptions { weld: false }).unwrap();
        // The reader renumbers vertices in order of use; every face keeps its corners, and Rust's
        // shortest round-trip float formatting reads back bit-exactly.
        assert_eq!(back.num_triangles(), m.num_triangles());
        assert!((0..m.num_triangles()).all(|t| back.corners(t) == m.corners(t)), "corners differ");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn glb_round_trip_keeps_every_part() {
        let ball = TriMesh::icosphere(Vec3::new(0.1, -0.2, 0.3), 0.05, 2);
        let cube = TriMesh::cuboid(Vec3::new(-0.1, 0.0, 0.5), Vec3::new(-0.08, 0.03, 0.52));
        let parts = [
            GlbPart { name: "ball", mesh: &ball, colour: [1.0, 0.0, 0.0, 1.0] },
            GlbPart { name: "cube", mesh: &cube, colour: [0.0, 0.0, 1.0, 1.0] },
        ];
        let bytes = glb_bytes(&parts).unwrap();
        let back =
            crate::geometry::load_mesh_bytes(&bytes, Path::new("scene.glb"), LoadOptions { weld: false })
                .unwrap();
        assert_eq!(back.num_triangles(), ball.num_triangles() + cube.num_triangles());
        assert_eq!(back.num_vertices(), ball.num_vertices() + cube.num_vertices());
        let n = ball.num_triangles();
        assert!((0..n).all(|t| back.corners(t) == ball.corners(t)), "ball corners differ");
        assert!(
            (0..cube.num_triangles()).all(|t| back.corners(n + t) == cube.corners(t)),
            "cube corners differ"
        );
        let doc = gltf::Gltf::from_slice(&bytes).unwrap();
        let names: Vec<_> = doc.nodes().map(|n| n.name().unwrap_or_default().to_owned()).collect();
        assert_eq!(names, ["ball", "cube"]);
        let colour = doc.materials().nth(1).unwrap().pbr_metallic_roughness().base_color_factor();
        assert_eq!(colour, [0.0, 0.0, 1.0, 1.0]);
    }
}
