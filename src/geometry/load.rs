//! Mesh loaders: GLB/glTF (every triangle primitive of the default scene, node transforms applied)
//! and OBJ (all models; materials and textures ignored, so missing texture files do no harm).

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};

use super::mesh::{MeshError, TriMesh};

/// How to load a mesh.
#[derive(Clone, Copy, Debug)]
pub struct LoadOptions {
    /// Merge vertices that share a position (files split them at UV and normal seams), which
    /// restores the real topology for boundary, winding and per-vertex queries.
    pub weld: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        Self { weld: true }
    }
}

/// Why a mesh file could not be loaded. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("cannot read mesh file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("unsupported mesh format {extension:?} (expected .glb, .gltf or .obj): {path}")]
    UnsupportedFormat { path: PathBuf, extension: String },
    #[error("invalid glTF in {path}: {message}")]
    Gltf { path: PathBuf, message: String },
    #[error("invalid OBJ in {path}: {message}")]
    Obj { path: PathBuf, message: String },
    #[error("mesh in {path} has no triangles")]
    Empty { path: PathBuf },
    #[error("invalid mesh in {path}: {source}")]
    Invalid { path: PathBuf, source: MeshError },
}

/// Loads a triangle mesh from a `.glb`, `.gltf` or `.obj` file, then checks it.
pub fn load_mesh(path: impl AsRef<Path>, options: LoadOptions) -> Result<TriMesh, LoadError> {
    let path = path.as_ref();
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if !path.is_file() {
        let source = std::fs::metadata(path)
            .err()
            .unwrap_or_else(|| std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a regular file"));
        return Err(LoadError::Io { path: path.to_owned(), source });
    }
    let mesh = match extension.as_str() {
        "glb" | "gltf" => load_gltf(path)?,
        "obj" => load_obj(path)?,
        _ => return Err(LoadError::UnsupportedFormat { path: path.to_owned(), extension }),
    };
    finish(mesh, path, options)
}

/// Loads a mesh held in memory (a built-in asset); `path` is only used for its extension and in
/// error messages. GLB must be self-contained.
pub fn load_mesh_bytes(bytes: &[u8], path: &Path, options: LoadOptions) -> Result<TriMesh, LoadError> {
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    let mesh = match extension.as_str() {
        "glb" | "gltf" => gltf_from_bytes(bytes, path, None)?,
        "obj" => obj_from_reader(&mut std::io::Cursor::new(bytes), path)?,
        _ => return Err(LoadError::UnsupportedFormat { path: path.to_owned(), extension }),
    };
    finish(mesh, path, options)
}

fn finish(mesh: TriMesh, path: &Path, options: LoadOptions) -> Result<TriMesh, LoadError> {
    let mesh = if options.weld { mesh.welded().0 } else { mesh };
    if mesh.triangles.is_empty() {
        return Err(LoadError::Empty { path: path.to_owned() });
    }
    mesh.sanity_check().map_err(|source| LoadError::Invalid { path: path.to_owned(), source })?;
    Ok(mesh)
}

fn load_gltf(path: &Path) -> Result<TriMesh, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
    gltf_from_bytes(&bytes, path, path.parent())
}

fn gltf_from_bytes(bytes: &[u8], path: &Path, base: Option<&Path>) -> Result<TriMesh, LoadError> {
    let err = |message: String| LoadError::Gltf { path: path.to_owned(), message };
    let gltf = gltf::Gltf::from_slice(bytes).map_err(|e| err(e.to_string()))?;
    // Buffers only: images (textures) are not needed and may be missing.
    let buffers = gltf::import_buffers(&gltf.document, base, gltf.blob.clone())
        .map_err(|e| err(format!("buffers: {e}")))?;
    let mut mesh = TriMesh::default();
    let scene = gltf.document.default_scene().or_else(|| gltf.document.scenes().next());
    match scene {
        Some(scene) => {
            for node in scene.nodes() {
                append_node(&node, Mat4::IDENTITY, &buffers, &mut mesh).map_err(err)?;
            }
        }
        None => {
            // No scene: take every mesh as it is.
            for m in gltf.document.meshes() {
                append_primitives(&m, Mat4::IDENTITY, &buffers, &mut mesh).map_err(err)?;
            }
        }
    }
    Ok(mesh)
}

fn append_node(
    node: &gltf::Node<'_>,
    parent_from_world: Mat4,
    buffers: &[gltf::buffer::Data],
    out: &mut TriMesh,
) -> Result<(), String> {
    let world_from_node = parent_from_world * Mat4::from_cols_array_2d(&node.transform().matrix());
    if let Some(m) = node.mesh() {
        append_primitives(&m, world_from_node, buffers, out)?;
    }
    for child in node.children() {
        append_node(&child, world_from_node, buffers, out)?;
    }
    Ok(())
}

fn append_primitives(
    mesh: &gltf::Mesh<'_>,
    world_from_mesh: Mat4,
    buffers: &[gltf::buffer::Data],
    out: &mut TriMesh,
) -> Result<(), String> {
    // A mirroring transform flips the winding; undo that so normals stay outward.
    let flip = world_from_mesh.determinant() < 0.0;
    for prim in mesh.primitives() {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            continue;
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let Some(positions) = reader.read_positions() else {
            return Err(format!("mesh {:?} has a primitive without POSITION", mesh.name()));
        };
        let positions: Vec<Vec3> =
            positions.map(|p| world_from_mesh.transform_point3(Vec3::from_array(p))).collect();
        let n = positions.len() as u32;
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..n).collect(),
        };
        if !indices.len().is_multiple_of(3) {
            return Err(format!("mesh {:?}: {} indices is not a multiple of 3", mesh.name(), indices.len()));
        }
        let part = TriMesh::new(
            positions,
            indices
                .chunks_exact(3)
                .map(|t| if flip { [t[0], t[2], t[1]] } else { [t[0], t[1], t[2]] })
                .collect(),
        );
        out.append(&part);
    }
    Ok(())
}

fn obj_options() -> tobj::LoadOptions {
    tobj::LoadOptions { triangulate: true, single_index: false, ignore_points: true, ignore_lines: true }
}

fn load_obj(path: &Path) -> Result<TriMesh, LoadError> {
    let options = obj_options();
    // Materials load separately and their errors (missing .mtl or textures) are ignored.
    let (models, _materials) = tobj::load_obj(path, &options)
        .map_err(|e| LoadError::Obj { path: path.to_owned(), message: e.to_string() })?;
    Ok(obj_models_to_mesh(models))
}

fn obj_from_reader(reader: &mut impl std::io::BufRead, path: &Path) -> Result<TriMesh, LoadError> {
    // Materials of in-memory OBJ files are not loaded at all.
    let (models, _materials) =
        tobj::load_obj_buf(reader, &obj_options(), |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| LoadError::Obj { path: path.to_owned(), message: e.to_string() })?;
    Ok(obj_models_to_mesh(models))
}

fn obj_models_to_mesh(models: Vec<tobj::Model>) -> TriMesh {
    let mut mesh = TriMesh::default();
    for model in models {
        let m = model.mesh;
        let positions = m.positions.chunks_exact(3).map(|p| Vec3::new(p[0], p[1], p[2])).collect();
        let triangles = m.indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        mesh.append(&TriMesh::new(positions, triangles));
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_paths_name_the_file() {
        let e = load_mesh("/nonexistent/hand.obj", LoadOptions::default()).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/hand.obj"), "{e}");
        let dir = std::env::temp_dir().join(format!("grasphoi-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let txt = dir.join("mesh.ply");
        std::fs::write(&txt, "ply").unwrap();
        let e = load_mesh(&txt, LoadOptions::default()).unwrap_err();
        assert!(matches!(e, LoadError::UnsupportedFormat { .. }) && e.to_string().contains("mesh.ply"));
        let bad = dir.join("broken.glb");
        std::fs::write(&bad, b"glTF\x02\x00\x00\x00garbage").unwrap();
        let e = load_mesh(&bad, LoadOptions::default()).unwrap_err();
        assert!(e.to_string().contains("broken.glb"), "{e}");
        let obj = dir.join("tri.obj");
        std::fs::write(&obj, "mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nf 1 2 3\nf 4 2 1\n")
            .unwrap();
        let m = load_mesh(&obj, LoadOptions::default()).unwrap();
        assert_eq!(m.num_triangles(), 1, "the degenerate face drops after welding");
        let m = load_mesh(&obj, LoadOptions { weld: false }).unwrap();
        assert_eq!(m.num_triangles(), 2);
        std::fs::remove_dir_all(&dir).ok();
    }
}
