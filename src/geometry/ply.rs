//! PLY meshes (Stanford polygon files), ASCII and binary little- or big-endian, through the
//! `ply-rs-bw` crate: the `vertex` element's `x`, `y`, `z` (any numeric type) and the `face`
//! element's vertex lists (`vertex_indices`, or `vertex_index` as some writers name it, any
//! integer type), polygons fan-triangulated (`a b c d` → `a b c`, `a c d`). Every other element
//! and property (normals, colours, texture coordinates, edges) is skipped. SAM 3D Body's notebook
//! and trimesh (`mesh.export('….ply')`, binary little-endian) write such files.
//!
//! Untrusted files, read under the rules of [`super::load`]: only a regular file, at most
//! [`MAX_PLY_BYTES`]; the header is read first and every element count is checked against the
//! bytes that follow it (an ASCII element takes a line, a binary one at least one byte) before
//! any element is read, so a 100-byte file cannot claim 10¹² vertices; a face index outside the
//! vertex list, a list of fewer than three indices, or a file with no `face` element (a point
//! cloud) is an error naming the file.

use std::io::{BufReader, Read};
use std::path::Path;

use glam::Vec3;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Encoding, Property, PropertyAccess, PropertyAccessResult, PropertyType};

use super::mesh::TriMesh;

/// Largest PLY file read: 2 GiB.
pub const MAX_PLY_BYTES: u64 = 2 << 30;

/// One vertex: the position properties, `NaN` until set.
#[derive(Debug)]
struct PlyVertex([f64; 3]);

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        Self([f64::NAN; 3])
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        let value = match property {
            Property::Char(v) => f64::from(v),
            Property::UChar(v) => f64::from(v),
            Property::Short(v) => f64::from(v),
            Property::UShort(v) => f64::from(v),
            Property::Int(v) => f64::from(v),
            Property::UInt(v) => f64::from(v),
            Property::Float(v) => f64::from(v),
            Property::Double(v) => v,
            _ => return PropertyAccessResult::Ignored,
        };
        self.0[axis] = value;
        PropertyAccessResult::Set
    }
}

/// One face: its vertex list, as signed 64-bit indices (a negative one is reported, not wrapped).
#[derive(Debug, Default)]
struct PlyFace(Vec<i64>);

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        self.0 = match property {
            Property::ListChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUChar(v) => v.into_iter().map(i64::from).collect(),
            Property::ListShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUShort(v) => v.into_iter().map(i64::from).collect(),
            Property::ListInt(v) => v.into_iter().map(i64::from).collect(),
            Property::ListUInt(v) => v.into_iter().map(i64::from).collect(),
            _ => return PropertyAccessResult::Ignored,
        };
        PropertyAccessResult::Set
    }
}

/// Reads a PLY mesh from `reader` (a stream of `len` bytes); `Err` is the problem, for a message
/// that names the file.
pub fn ply_from_reader(reader: impl Read, len: u64) -> Result<TriMesh, String> {
    let mut reader = Reader::new(BufReader::new(reader));
    let vertex_parser = Parser::<PlyVertex>::new();
    let face_parser = Parser::<PlyFace>::new();
    let header = vertex_parser.read_header(&mut reader).map_err(|e| format!("bad header: {e}"))?;
    let mut vertices: Option<Vec<PlyVertex>> = None;
    let mut faces: Option<Vec<PlyFace>> = None;
    let vertex = header.elements.get("vertex").ok_or("no `vertex` element")?;
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(_)) => {}
            Some(PropertyType::List(..)) => return Err(format!("vertex property `{axis}` is a list")),
            None => return Err(format!("the `vertex` element has no `{axis}` property")),
        }
    }
    let face = header
        .elements
        .get("face")
        .ok_or("no `face` element: this PLY holds points only (a point cloud), and a mesh needs triangles")?;
    if !face.properties.contains_key("vertex_indices") && !face.properties.contains_key("vertex_index") {
        return Err("the `face` element has no `vertex_indices` (or `vertex_index`) list".into());
    }
    for (name, element) in &header.elements {
        // An ASCII element is a line of at least two bytes, a binary one at least one byte (an
        // element with no properties would take none: it is refused as soon as it is counted).
        let bytes_each = match header.encoding {
            Encoding::Ascii => 2,
            _ => 1,
        };
        if element.properties.is_empty() && element.count > 0 {
            return Err(format!("element `{name}` has no properties but claims {} entries", element.count));
        }
        if (element.count as u64).saturating_mul(bytes_each) > len {
            return Err(format!(
                "element `{name}` claims {} entries, more than the file's {len} bytes can hold",
                element.count
            ));
        }
    }
    for (name, element) in &header.elements {
        let what = |e: ply_rs_bw::parser::ParseError| format!("element `{name}`: {e}");
        match name.as_str() {
            "vertex" => {
                vertices = Some(
                    vertex_parser.read_payload_for_element(&mut reader, element, &header).map_err(what)?,
                );
            }
            "face" => {
                faces =
                    Some(face_parser.read_payload_for_element(&mut reader, element, &header).map_err(what)?);
            }
            // Another element (edges, materials) is read and dropped to reach the next one.
            _ => {
                Parser::<ply_rs_bw::ply::DefaultElement>::new()
                    .read_payload_for_element(&mut reader, element, &header)
                    .map_err(what)?;
            }
        }
    }
    let vertices = vertices.unwrap_or_default();
    let faces = faces.unwrap_or_default();
    let mut positions = Vec::with_capacity(vertices.len());
    for (i, v) in vertices.iter().enumerate() {
        if v.0.iter().any(|c| !c.is_finite()) {
            return Err(format!("vertex {i} has a non-finite or missing coordinate {:?}", v.0));
        }
        positions.push(Vec3::new(v.0[0] as f32, v.0[1] as f32, v.0[2] as f32));
    }
    let n = positions.len() as i64;
    let mut triangles = Vec::with_capacity(faces.len());
    for (f, face) in faces.iter().enumerate() {
        if face.0.len() < 3 {
            return Err(format!("face {f} lists {} vertices; a face needs at least 3", face.0.len()));
        }
        if let Some(&bad) = face.0.iter().find(|&&i| !(0..n).contains(&i)) {
            return Err(format!("face {f} names vertex {bad}, but there are {n} vertices"));
        }
        // Fan triangulation about the first corner (exact for the convex polygons writers emit).
        for k in 1..face.0.len() - 1 {
            triangles.push([face.0[0] as u32, face.0[k] as u32, face.0[k + 1] as u32]);
        }
    }
    if triangles.is_empty() {
        return Err("no faces: this PLY holds points only, and a mesh needs triangles".into());
    }
    Ok(TriMesh::new(positions, triangles))
}

/// Reads the PLY file at `path` (a regular file of at most [`MAX_PLY_BYTES`]).
pub fn ply_from_file(path: &Path) -> Result<TriMesh, String> {
    let meta = crate::input::regular_file(path).map_err(|e| format!("cannot read: {e}"))?;
    if meta.len() > MAX_PLY_BYTES {
        return Err(format!("the file is {} bytes, more than the {MAX_PLY_BYTES} read", meta.len()));
    }
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    ply_from_reader(file, meta.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SQUARE_ASCII: &str = "ply\nformat ascii 1.0\ncomment a unit square and a triangle\n\
        element vertex 5\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\n\
        element face 2\nproperty list uchar int vertex_indices\nend_header\n\
        0 0 0 255\n1 0 0 0\n1 1 0 0\n0 1 0 0\n0 0 1 0\n4 0 1 2 3\n3 0 1 4\n";

    /// The binary form of [`SQUARE_ASCII`]'s geometry, `big` or little endian, with `double`
    /// positions and `uint` indices under the name `vertex_index`.
    fn square_binary(big: bool) -> Vec<u8> {
        let format = if big { "binary_big_endian" } else { "binary_little_endian" };
        let mut out = format!(
            "ply\nformat {format} 1.0\nelement vertex 5\nproperty double x\nproperty double y\n\
             property double z\nelement face 2\nproperty list uchar uint vertex_index\nend_header\n"
        )
        .into_bytes();
        let f64b = |v: f64| if big { v.to_be_bytes() } else { v.to_le_bytes() };
        let u32b = |v: u32| if big { v.to_be_bytes() } else { v.to_le_bytes() };
        for p in [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]] {
            for c in p {
                out.extend_from_slice(&f64b(c));
            }
        }
        for face in [&[0u32, 1, 2, 3][..], &[0, 1, 4]] {
            out.push(face.len() as u8);
            for &i in face {
                out.extend_from_slice(&u32b(i));
            }
        }
        out
    }

    fn read(bytes: &[u8]) -> Result<TriMesh, String> {
        ply_from_reader(bytes, bytes.len() as u64)
    }

    #[test]
    fn ascii_and_both_binary_orders_give_the_same_fan_triangulated_mesh() {
        let ascii = read(SQUARE_ASCII.as_bytes()).unwrap();
        assert_eq!(ascii.positions.len(), 5);
        // The quad becomes (0 1 2) and (0 2 3); the triangle stays.
        assert_eq!(ascii.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
        assert_eq!(ascii.positions[2], Vec3::new(1.0, 1.0, 0.0));
        for big in [false, true] {
            let binary = read(&square_binary(big)).unwrap();
            assert_eq!(binary.triangles, ascii.triangles, "big endian: {big}");
            assert_eq!(binary.positions, ascii.positions, "big endian: {big}");
        }
    }

    #[test]
    fn point_clouds_bad_indices_and_absurd_counts_are_errors() {
        let cloud = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nend_header\n0 0 0\n";
        assert!(read(cloud.as_bytes()).unwrap_err().contains("no `face` element"));
        let empty =
            SQUARE_ASCII.replace("element face 2", "element face 0").replace("4 0 1 2 3\n3 0 1 4\n", "");
        assert!(read(empty.as_bytes()).unwrap_err().contains("no faces"));
        let bad_index = SQUARE_ASCII.replace("3 0 1 4", "3 0 1 9");
        assert!(read(bad_index.as_bytes()).unwrap_err().contains("names vertex 9"));
        let huge = SQUARE_ASCII.replace("element vertex 5", "element vertex 1000000000000");
        assert!(read(huge.as_bytes()).unwrap_err().contains("more than the file"));
        let no_z = SQUARE_ASCII.replace("property float z\n", "");
        assert!(read(no_z.as_bytes()).unwrap_err().contains("no `z`"));
        let mut truncated = square_binary(false);
        truncated.truncate(truncated.len() - 3);
        assert!(read(&truncated).is_err());
    }
}
