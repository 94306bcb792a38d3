//! Writing meshes: Wavefront OBJ (positions and triangles, metres), atomically.

use std::io::Write as _;
use std::path::Path;

use super::mesh::TriMesh;

/// Writes `mesh` as OBJ text to `path`: written to a temporary file beside it and renamed into
/// place, so a reader never sees half a file. `header` lines become `#` comments.
pub fn write_obj(mesh: &TriMesh, path: &Path, header: &str) -> std::io::Result<()> {
    let mut out = Vec::with_capacity(mesh.num_vertices() * 40 + mesh.num_triangles() * 24);
    for line in header.lines() {
        writeln!(out, "# {line}")?;
    }
    for p in &mesh.positions {
        writeln!(out, "v {} {} {}", p.x, p.y, p.z)?;
    }
    for [a, b, c] in &mesh.triangles {
        writeln!(out, "f {} {} {}", a + 1, b + 1, c + 1)?;
    }
    write_atomic(path, &out)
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
}
