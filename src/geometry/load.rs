//! Mesh loaders: GLB/glTF (every triangle primitive of the default scene, node transforms applied),
//! OBJ (all models; materials and textures ignored, so missing texture files do no harm) and PLY
//! (ASCII and binary, polygons fan-triangulated: [`super::ply`]).
//!
//! Files are untrusted, and read so that no file can crash, hang or reach outside what the user
//! named:
//! - Only regular files are opened ([`crate::input::regular_file`]); OBJ `mtllib` files are never
//!   opened at all (materials are not used).
//! - A glTF buffer is read from the GLB's binary chunk, a `data:` URI, or a file named by a
//!   relative URI inside the glTF's own folder ([`crate::input::relative_inside`]); absolute
//!   paths, `..`, `file:` and other schemes are refused. Image URIs are never read.
//! - The node hierarchy must be a forest ([`gltf_node_parents`]): no node its own ancestor, none
//!   with two parents, at most [`MAX_NODE_DEPTH`] levels; the scene walk is iterative and visits
//!   each node once.
//! - The document is validated without trusting it ([`parse_gltf`]).
//! - Every accessor is checked before `gltf`'s reader touches it ([`check_accessor`]): its
//!   element type, a non-zero count and a byte range inside its buffer view and buffer (the
//!   reader indexes and subtracts unchecked).
//! - Triangle indices are checked against their primitive's vertices before meshes are joined.
//!
//! A loaded mesh passes [`TriMesh::sanity_check`] (finite, in range, some triangle of positive
//! area) and has no coordinate beyond [`MAX_COORDINATE`]. A closed, consistently oriented mesh
//! whose faces all point inward (negative signed volume) is turned outside-out, with a
//! [`LoadWarning::FlippedInsideOut`], so that the winding-number inside test (`> ½` inside) holds.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};

use super::mesh::{MeshError, TriMesh};

/// Deepest glTF node hierarchy accepted (levels below a root).
pub const MAX_NODE_DEPTH: usize = 1024;

/// Largest accepted vertex coordinate in a mesh file, in the file's units (metres or millimetres
/// alike are far below it); anything farther is a broken or hostile file whose squared distances
/// would overflow `f32`.
pub const MAX_COORDINATE: f32 = super::mesh::MAX_QUERY_COORDINATE;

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
    #[error("unsupported mesh format {extension:?} (expected .glb, .gltf, .obj or .ply): {path}")]
    UnsupportedFormat { path: PathBuf, extension: String },
    #[error("invalid glTF in {path}: {message}")]
    Gltf { path: PathBuf, message: String },
    #[error("invalid OBJ in {path}: {message}")]
    Obj { path: PathBuf, message: String },
    #[error("invalid PLY in {path}: {message}")]
    Ply { path: PathBuf, message: String },
    #[error("mesh in {path} has no triangles")]
    Empty { path: PathBuf },
    #[error("invalid mesh in {path}: {source}")]
    Invalid { path: PathBuf, source: MeshError },
}

/// Something a loader changed or noticed in a mesh that still loaded.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LoadWarning {
    /// A closed, consistently oriented mesh had every face pointing inward; it was flipped.
    #[error(
        "the mesh in {path} is inside out (closed, signed volume {volume:.3e} < 0); its faces were \
         flipped to point outward"
    )]
    FlippedInsideOut { path: PathBuf, volume: f64 },
}

/// Loads a triangle mesh from a `.glb`, `.gltf`, `.obj` or `.ply` file, then checks it.
pub fn load_mesh(path: impl AsRef<Path>, options: LoadOptions) -> Result<TriMesh, LoadError> {
    load_mesh_with_warnings(path, options).map(|(mesh, _)| mesh)
}

/// [`load_mesh`], also returning what the loader changed (an inside-out mesh flipped).
pub fn load_mesh_with_warnings(
    path: impl AsRef<Path>,
    options: LoadOptions,
) -> Result<(TriMesh, Vec<LoadWarning>), LoadError> {
    let path = path.as_ref();
    let extension = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    crate::input::regular_file(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
    let mesh = match extension.as_str() {
        "glb" | "gltf" => load_gltf(path)?,
        "obj" => load_obj(path)?,
        "ply" => super::ply::ply_from_file(path)
            .map_err(|message| LoadError::Ply { path: path.to_owned(), message })?,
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
        "ply" => super::ply::ply_from_reader(bytes, bytes.len() as u64)
            .map_err(|message| LoadError::Ply { path: path.to_owned(), message })?,
        _ => return Err(LoadError::UnsupportedFormat { path: path.to_owned(), extension }),
    };
    finish(mesh, path, options).map(|(mesh, _)| mesh)
}

fn finish(
    mesh: TriMesh,
    path: &Path,
    options: LoadOptions,
) -> Result<(TriMesh, Vec<LoadWarning>), LoadError> {
    let mesh = if options.weld { mesh.welded().0 } else { mesh };
    if mesh.triangles.is_empty() {
        return Err(LoadError::Empty { path: path.to_owned() });
    }
    let invalid = |source: MeshError| LoadError::Invalid { path: path.to_owned(), source };
    mesh.sanity_check().map_err(invalid)?;
    if let Some((index, p)) =
        mesh.positions.iter().enumerate().find(|(_, p)| p.abs().max_element() > MAX_COORDINATE)
    {
        return Err(invalid(MeshError::OutOfRange { index, position: p.to_array(), limit: MAX_COORDINATE }));
    }
    let mut warnings = Vec::new();
    let volume = mesh.signed_volume();
    if volume < 0.0 && mesh.is_closed_and_consistently_oriented() {
        warnings.push(LoadWarning::FlippedInsideOut { path: path.to_owned(), volume });
        return Ok((mesh.flipped(), warnings));
    }
    Ok((mesh, warnings))
}

fn load_gltf(path: &Path) -> Result<TriMesh, LoadError> {
    let bytes = std::fs::read(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
    gltf_from_bytes(&bytes, path, path.parent())
}

/// Percent-decodes a URI path (`%20` → space); `None` when the bytes so decoded are not UTF-8.
fn percent_decode(uri: &str) -> Option<String> {
    let hex = |b: u8| char::from(b).to_digit(16);
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        match (bytes[i], bytes.get(i + 1).copied().and_then(hex), bytes.get(i + 2).copied().and_then(hex)) {
            (b'%', Some(hi), Some(lo)) => {
                out.push((hi * 16 + lo) as u8);
                i += 3;
            }
            (b, _, _) => {
                out.push(b);
                i += 1;
            }
        }
    }
    String::from_utf8(out).ok()
}

/// The data of every buffer of a glTF document, read under the rules of the module docs: the
/// GLB binary chunk (`blob`), `data:` URIs, and relative URIs resolved inside `base` (the glTF's
/// own folder; `None` for a glTF held in memory, which may not refer to files).
pub fn gltf_buffers(
    document: &gltf::Document,
    base: Option<&Path>,
    mut blob: Option<Vec<u8>>,
) -> Result<Vec<gltf::buffer::Data>, String> {
    let mut buffers = Vec::with_capacity(document.buffers().len());
    for buffer in document.buffers() {
        let i = buffer.index();
        let mut data = match buffer.source() {
            gltf::buffer::Source::Bin => {
                blob.take().ok_or_else(|| format!("buffer {i} refers to a GLB binary chunk there is not"))?
            }
            source @ gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
                gltf::buffer::Data::from_source(source, None).map_err(|e| format!("buffer {i}: {e}"))?.0
            }
            gltf::buffer::Source::Uri(uri) => {
                if uri.contains(':') {
                    return Err(format!(
                        "buffer {i} has the URI {uri:?}: only data: URIs and paths relative to the \
                         glTF's folder are read"
                    ));
                }
                let Some(base) = base else {
                    return Err(format!(
                        "buffer {i} refers to the file {uri:?}, but this glTF is not in a folder"
                    ));
                };
                let decoded = percent_decode(uri)
                    .ok_or_else(|| format!("buffer {i}: the URI {uri:?} does not decode to UTF-8"))?;
                let rel = crate::input::relative_inside(&decoded).map_err(|e| format!("buffer {i}: {e}"))?;
                let file = base.join(rel);
                crate::input::regular_file(&file)
                    .and_then(|_| std::fs::read(&file))
                    .map_err(|e| format!("buffer {i}: cannot read {}: {e}", file.display()))?
            }
        };
        // As gltf's importer does: buffer data is padded to a multiple of four bytes.
        while !data.len().is_multiple_of(4) {
            data.push(0);
        }
        if data.len() < buffer.length() {
            return Err(format!("buffer {i} holds {} bytes but declares {}", data.len(), buffer.length()));
        }
        buffers.push(gltf::buffer::Data(data));
    }
    Ok(buffers)
}

/// Parses glTF or GLB bytes and validates the document. `gltf::Gltf::from_slice` would do both,
/// but one of its validation hooks indexes the accessor list with a primitive's `POSITION` index
/// before the index itself is checked (a panic on a file naming accessor 99 of 3); that index is
/// checked here first.
pub fn parse_gltf(bytes: &[u8]) -> Result<gltf::Gltf, String> {
    let raw = gltf::Gltf::from_slice_without_validation(bytes).map_err(|e| e.to_string())?;
    let json = raw.document.as_json();
    let position = gltf::json::validation::Checked::Valid(gltf::json::mesh::Semantic::Positions);
    for (m, mesh) in json.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            if let Some(a) = prim.attributes.get(&position)
                && a.value() >= json.accessors.len()
            {
                return Err(format!(
                    "mesh {m} primitive {p}: POSITION is accessor {}, but there are {}",
                    a.value(),
                    json.accessors.len()
                ));
            }
        }
    }
    let document = gltf::Document::from_json(raw.document.into_json()).map_err(|e| e.to_string())?;
    Ok(gltf::Gltf { document, blob: raw.blob })
}

/// Each node's parent, after checking that the node hierarchy is a forest of at most
/// [`MAX_NODE_DEPTH`] levels: no node its own ancestor (a cycle), none the child of two nodes.
pub fn gltf_node_parents(document: &gltf::Document) -> Result<Vec<Option<usize>>, String> {
    let n = document.nodes().len();
    let mut parent: Vec<Option<usize>> = vec![None; n];
    for node in document.nodes() {
        for child in node.children() {
            let c = child.index();
            if c == node.index() {
                return Err(format!("node {c} lists itself as a child (the node hierarchy has a cycle)"));
            }
            if let Some(p) = parent[c] {
                return Err(format!(
                    "node {c} is a child of both node {p} and node {} (glTF node hierarchies are trees)",
                    node.index()
                ));
            }
            parent[c] = Some(node.index());
        }
    }
    // Depth of every node, following parents up; each node is resolved once (O(n) in all).
    const UNKNOWN: usize = usize::MAX;
    let mut depth = vec![UNKNOWN; n];
    let mut on_path = vec![false; n];
    let mut path = Vec::new();
    for start in 0..n {
        let mut k = start;
        while depth[k] == UNKNOWN {
            if on_path[k] {
                return Err(format!("node {k} is its own ancestor (the node hierarchy has a cycle)"));
            }
            on_path[k] = true;
            path.push(k);
            match parent[k] {
                Some(p) => k = p,
                None => {
                    depth[k] = 0;
                    break;
                }
            }
        }
        let mut d = depth[k];
        while let Some(j) = path.pop() {
            on_path[j] = false;
            if j != k {
                d += 1;
                depth[j] = d;
            }
            if d > MAX_NODE_DEPTH {
                return Err(format!("the node hierarchy is deeper than {MAX_NODE_DEPTH} levels"));
            }
        }
    }
    Ok(parent)
}

/// Checks what `gltf`'s accessor reader assumes before it reads: the element type
/// (`dimensions` and one of `types`), a count of at least one, and every byte it will touch
/// inside its buffer view and the view inside its buffer; sparse substitutions likewise. An
/// accessor without a buffer view (and not sparse) is fine: the reader returns nothing for it.
pub fn check_accessor(
    accessor: &gltf::Accessor<'_>,
    buffers: &[gltf::buffer::Data],
    what: &str,
    dimensions: gltf::accessor::Dimensions,
    types: &[gltf::accessor::DataType],
) -> Result<(), String> {
    let name = format!("accessor {} ({what})", accessor.index());
    if accessor.dimensions() != dimensions || !types.contains(&accessor.data_type()) {
        return Err(format!(
            "{name} holds {:?} of {:?}, expected {dimensions:?} of {types:?}",
            accessor.dimensions(),
            accessor.data_type()
        ));
    }
    let element = accessor.size();
    let count = accessor.count();
    if count == 0 {
        return Err(format!("{name} has no elements"));
    }
    match (accessor.view(), accessor.sparse()) {
        (Some(view), _) => check_view_range(&view, accessor.offset(), count, element, buffers, &name)?,
        (None, Some(_)) => return Err(format!("{name} is sparse without a buffer view (not supported)")),
        (None, None) => {}
    }
    if let Some(sparse) = accessor.sparse() {
        let n = sparse.count();
        if n == 0 || n > count {
            return Err(format!("{name} substitutes {n} of its {count} elements"));
        }
        let indices = sparse.indices();
        let index_size = indices.index_type().size();
        check_view_range(&indices.view(), indices.offset(), n, index_size, buffers, &name)?;
        let values = sparse.values();
        check_view_range(&values.view(), values.offset(), n, element, buffers, &name)?;
    }
    Ok(())
}

fn check_view_range(
    view: &gltf::buffer::View<'_>,
    offset: usize,
    count: usize,
    element: usize,
    buffers: &[gltf::buffer::Data],
    name: &str,
) -> Result<(), String> {
    let stride = view.stride().unwrap_or(element);
    if stride < element {
        return Err(format!("{name}: stride {stride} is shorter than its {element}-byte elements"));
    }
    let end = stride
        .checked_mul(count - 1)
        .and_then(|b| b.checked_add(element))
        .and_then(|b| b.checked_add(offset));
    if end.is_none_or(|end| end > view.length()) {
        return Err(format!(
            "{name}: {count} elements from byte {offset} run past its {}-byte buffer view",
            view.length()
        ));
    }
    let buffer_len = buffers.get(view.buffer().index()).map_or(0, |d| d.0.len());
    if view.offset().checked_add(view.length()).is_none_or(|end| end > buffer_len) {
        return Err(format!(
            "{name}: buffer view {} runs past the {buffer_len} bytes of buffer {}",
            view.index(),
            view.buffer().index()
        ));
    }
    Ok(())
}

/// The accessor element types the mesh readers read.
pub(crate) mod accessor_types {
    use gltf::accessor::DataType::{self, F32, U8, U16, U32};

    pub const POSITION: &[DataType] = &[F32];
    pub const INDEX: &[DataType] = &[U8, U16, U32];
    pub const JOINTS: &[DataType] = &[U8, U16];
    pub const WEIGHTS: &[DataType] = &[F32, U8, U16];
    pub const MATRIX: &[DataType] = &[F32];
}

fn gltf_from_bytes(bytes: &[u8], path: &Path, base: Option<&Path>) -> Result<TriMesh, LoadError> {
    let err = |message: String| LoadError::Gltf { path: path.to_owned(), message };
    let gltf = parse_gltf(bytes).map_err(err)?;
    // Buffers only: images (textures) are not needed and may be missing.
    let buffers =
        gltf_buffers(&gltf.document, base, gltf.blob.clone()).map_err(|e| err(format!("buffers: {e}")))?;
    gltf_node_parents(&gltf.document).map_err(err)?;
    let mut mesh = TriMesh::default();
    let scene = gltf.document.default_scene().or_else(|| gltf.document.scenes().next());
    match scene {
        Some(scene) => {
            // Depth first, each node before its children and children in order, iteratively
            // (the hierarchy is a checked forest, so each node is reached once).
            let mut visited = vec![false; gltf.document.nodes().len()];
            let mut stack: Vec<(gltf::Node<'_>, Mat4)> =
                scene.nodes().map(|node| (node, Mat4::IDENTITY)).collect::<Vec<_>>();
            stack.reverse();
            while let Some((node, parent_from_world)) = stack.pop() {
                if std::mem::replace(&mut visited[node.index()], true) {
                    return Err(err(format!(
                        "node {} is reached twice from the scene (glTF node hierarchies are trees)",
                        node.index()
                    )));
                }
                let world_from_node =
                    parent_from_world * Mat4::from_cols_array_2d(&node.transform().matrix());
                if let Some(m) = node.mesh() {
                    append_primitives(&m, world_from_node, &buffers, &mut mesh).map_err(err)?;
                }
                let first_child = stack.len();
                stack.extend(node.children().map(|child| (child, world_from_node)));
                stack[first_child..].reverse();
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
        let what = |attribute: &str| format!("{attribute} of mesh {:?}", mesh.name().unwrap_or_default());
        if let Some(a) = prim.get(&gltf::Semantic::Positions) {
            check_accessor(
                &a,
                buffers,
                &what("POSITION"),
                gltf::accessor::Dimensions::Vec3,
                accessor_types::POSITION,
            )?;
        }
        if let Some(a) = prim.indices() {
            check_accessor(
                &a,
                buffers,
                &what("indices"),
                gltf::accessor::Dimensions::Scalar,
                accessor_types::INDEX,
            )?;
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let Some(positions) = reader.read_positions() else {
            return Err(format!("mesh {:?} has a primitive without POSITION", mesh.name()));
        };
        let positions: Vec<Vec3> =
            positions.map(|p| world_from_mesh.transform_point3(Vec3::from_array(p))).collect();
        let n = u32::try_from(positions.len())
            .map_err(|_| format!("mesh {:?} has more than 2³² vertices", mesh.name()))?;
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..n).collect(),
        };
        if !indices.len().is_multiple_of(3) {
            return Err(format!("mesh {:?}: {} indices is not a multiple of 3", mesh.name(), indices.len()));
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(format!("mesh {:?}: index {bad} is past its {n} vertices", mesh.name()));
        }
        if u32::try_from(out.positions.len() + positions.len()).is_err() {
            return Err("the meshes have more than 2³² vertices in all".into());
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
    let file = std::fs::File::open(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
    obj_from_reader(&mut std::io::BufReader::new(file), path)
}

fn obj_from_reader(reader: &mut impl std::io::BufRead, path: &Path) -> Result<TriMesh, LoadError> {
    // Materials are not used, so their files (`mtllib`, which may name any path) are never opened.
    let (models, _materials) =
        tobj::load_obj_buf(reader, &obj_options(), |_| Err(tobj::LoadError::OpenFileFailed))
            .map_err(|e| LoadError::Obj { path: path.to_owned(), message: e.to_string() })?;
    obj_models_to_mesh(models).map_err(|message| LoadError::Obj { path: path.to_owned(), message })
}

fn obj_models_to_mesh(models: Vec<tobj::Model>) -> Result<TriMesh, String> {
    let mut mesh = TriMesh::default();
    for model in models {
        let m = model.mesh;
        let positions: Vec<Vec3> = m.positions.chunks_exact(3).map(|p| Vec3::new(p[0], p[1], p[2])).collect();
        if let Some(&bad) = m.indices.iter().find(|&&i| i as usize >= positions.len()) {
            return Err(format!(
                "object {:?}: a face refers to vertex {} of its {}",
                model.name,
                u64::from(bad) + 1,
                positions.len()
            ));
        }
        if u32::try_from(mesh.positions.len() + positions.len()).is_err() {
            return Err("more than 2³² vertices".into());
        }
        let triangles = m.indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        mesh.append(&TriMesh::new(positions, triangles));
    }
    Ok(mesh)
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
        let txt = dir.join("mesh.stl");
        std::fs::write(&txt, "solid").unwrap();
        let e = load_mesh(&txt, LoadOptions::default()).unwrap_err();
        assert!(matches!(e, LoadError::UnsupportedFormat { .. }) && e.to_string().contains("mesh.stl"));
        let ply = dir.join("mesh.ply");
        std::fs::write(&ply, "ply").unwrap();
        let e = load_mesh(&ply, LoadOptions::default()).unwrap_err();
        assert!(matches!(e, LoadError::Ply { .. }) && e.to_string().contains("mesh.ply"), "{e}");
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
