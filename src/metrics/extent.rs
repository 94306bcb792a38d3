//! The range of coordinates the metrics accept, their error type, and the wrong-unit warning.
//!
//! **Coordinate limit.** Every mesh vertex must be finite with `|x| ≤` [`MAX_COORDINATE_M`]
//! (10 km) on each axis. Positions are `f32`: at `|x| < 2¹⁴ m` the spacing of representable values
//! is at most `2¹⁴·2⁻²³ m ≈ 2 mm`, finer than the 5 mm voxel pitch of IV, so the lattice and
//! every distance still mean something; the lattice indices `x / h` stay far inside `i32`
//! (`2·10⁶`), and squared distances (`≤ 3·(2·10⁴)² m²`) far inside `f32`. Beyond it a result
//! would be rounding noise presented as a number (an object offset by 10²⁰ m "touches" the hand
//! because `f32` cannot tell the two apart), so it is an error instead.
//!
//! **Wrong unit.** A hand or an object whose bounding box is larger than [`LARGEST_PLAUSIBLE_M`]
//! (5 m) or smaller than [`SMALLEST_PLAUSIBLE_M`] (5 mm) along its longest side is almost always a
//! mesh in millimetres (a 10 cm can read as 100 m) or one scaled wrongly on export. The metrics are
//! still computed (their cost is bounded by the hand's size, see [`super::volume`]), and
//! [`unit_warning`] says so, for the caller to report with the file's name.

use glam::Vec3;

use crate::geometry::{MeshError, TriMesh};

/// The largest coordinate magnitude (metres) a metric accepts; see the module docs.
pub const MAX_COORDINATE_M: f32 = 1e4;
/// Meshes longer than this (metres, longest side of the bounding box) look like the wrong unit.
pub const LARGEST_PLAUSIBLE_M: f32 = 5.0;
/// Meshes shorter than this (metres, longest side of the bounding box) look like the wrong unit.
pub const SMALLEST_PLAUSIBLE_M: f32 = 0.005;
/// The most lattice points one IV evaluation visits: 2·10⁸ is a 2.9 m cube at 5 mm, beyond any
/// hand; only a hand in the wrong unit gets there.
pub const MAX_GRID_POINTS: u64 = 200_000_000;

/// Why a metric has no answer.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// The mesh itself is unusable (no triangles, a bad index, a non-finite vertex).
    #[error("{what}: {source}")]
    Mesh { what: &'static str, source: MeshError },
    /// A coordinate is not finite or beyond [`MAX_COORDINATE_M`].
    #[error(
        "{what}: point {index} is at {position:?}, beyond ±{limit} on an axis (not a scene in metres; \
         an offset or a scale that overflowed?)"
    )]
    OutOfRange { what: &'static str, index: usize, position: [f32; 3], limit: f32 },
    /// The IV lattice over the region that matters would be too large to visit.
    #[error(
        "the IV lattice over the hand's box ({extent_m:?} m at {pitch_m} m) has {points} points, more \
         than {limit}: is the hand in millimetres?"
    )]
    GridTooLarge { extent_m: [f32; 3], pitch_m: f64, points: u64, limit: u64 },
    /// A point set to compare is empty (a mesh without area samples).
    #[error("{what}: no points to compare")]
    NoPoints { what: &'static str },
    /// A point set has no extent to normalise by (all its points coincide).
    #[error("{what}: all points coincide, no diameter to normalise by")]
    NoExtent { what: &'static str },
}

/// Every point finite and within `±limit` on each axis, else the first one that is not.
pub fn check_points(what: &'static str, points: &[Vec3], limit: f32) -> Result<(), MetricsError> {
    match points.iter().position(|p| !(p.is_finite() && p.abs().max_element() <= limit)) {
        None => Ok(()),
        Some(index) => {
            Err(MetricsError::OutOfRange { what, index, position: points[index].to_array(), limit })
        }
    }
}

/// A mesh the metrics can work on: [`TriMesh::sanity_check`], then every vertex within
/// [`MAX_COORDINATE_M`].
pub fn check_mesh(what: &'static str, mesh: &TriMesh) -> Result<(), MetricsError> {
    mesh.sanity_check().map_err(|source| MetricsError::Mesh { what, source })?;
    check_points(what, &mesh.positions, MAX_COORDINATE_M)
}

/// The bounding-box extent (metres) of a mesh that looks like it is in the wrong unit (longest
/// side above [`LARGEST_PLAUSIBLE_M`] or below [`SMALLEST_PLAUSIBLE_M`]); `None` when it looks
/// right or has no vertices.
pub fn unit_warning(mesh: &TriMesh) -> Option<Vec3> {
    let extent = mesh.aabb()?.extent();
    let longest = extent.max_element();
    (!(SMALLEST_PLAUSIBLE_M..=LARGEST_PLAUSIBLE_M).contains(&longest)).then_some(extent)
}

/// The one-line wrong-unit message for a mesh of `extent` read from `name`.
pub fn unit_warning_message(name: &str, extent: Vec3) -> String {
    let hint = if extent.max_element() > LARGEST_PLAUSIBLE_M {
        "is it in millimetres? divide by 1000 (mm → m)"
    } else {
        "is it in kilometres, or scaled down on export? the metrics read metres"
    };
    format!(
        "warning: {name} spans {:.4} × {:.4} × {:.4} m, outside {SMALLEST_PLAUSIBLE_M}–{LARGEST_PLAUSIBLE_M} m \
         for a hand or a grasped object: {hint}",
        extent.x, extent.y, extent.z
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_beyond_the_limit_or_not_finite_are_named() {
        let ok = [Vec3::ZERO, Vec3::splat(MAX_COORDINATE_M), Vec3::splat(-MAX_COORDINATE_M)];
        assert_eq!(check_points("hand", &ok, MAX_COORDINATE_M), Ok(()));
        for bad in [Vec3::new(1e20, 0.0, 0.0), Vec3::new(0.0, f32::NAN, 0.0), Vec3::splat(f32::INFINITY)] {
            let err = check_points("object", &[Vec3::ZERO, bad], MAX_COORDINATE_M).unwrap_err();
            assert!(matches!(err, MetricsError::OutOfRange { what: "object", index: 1, .. }), "{err}");
        }
        let far = TriMesh::cuboid(Vec3::splat(2e4), Vec3::splat(2e4 + 0.1));
        assert!(matches!(check_mesh("object", &far), Err(MetricsError::OutOfRange { .. })));
        assert!(matches!(check_mesh("hand", &TriMesh::default()), Err(MetricsError::Mesh { .. })));
    }

    #[test]
    fn meshes_in_the_wrong_unit_are_flagged() {
        // A 10 cm can, in metres and in millimetres; a 1 km box; a 1 mm one.
        assert_eq!(unit_warning(&TriMesh::cuboid(Vec3::ZERO, Vec3::new(0.066, 0.066, 0.1))), None);
        let mm = TriMesh::cuboid(Vec3::ZERO, Vec3::new(66.0, 66.0, 100.0));
        assert_eq!(unit_warning(&mm), Some(Vec3::new(66.0, 66.0, 100.0)));
        assert!(unit_warning(&TriMesh::cuboid(Vec3::ZERO, Vec3::splat(1000.0))).is_some());
        assert!(unit_warning(&TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.001))).is_some());
        let message = unit_warning_message("can.obj", Vec3::new(66.0, 66.0, 100.0));
        assert!(message.contains("can.obj") && message.contains("mm → m"), "{message}");
    }
}
