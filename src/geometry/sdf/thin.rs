//! Thin objects: the principal frame and thickness that decide whether an [`super::SdfGrid`] is
//! refined (the rule is in the parent module's docs).

#[allow(unused_imports)]
use super::*;

/// A grid is refined when the object's thinnest dimension spans fewer default cells than this
/// (see the module docs). The thinnest shipped object, the domino (6.35 mm of 5 cm), spans
/// about five.
pub const THIN_BELOW_CELLS: f32 = 4.0;

/// Cells a refined grid gives the object's thinnest dimension (when [`MAX_REFINED_NODES`]
/// allows).
pub const THIN_TARGET_CELLS: f32 = 8.0;

/// Most nodes of a refined grid: 16 MB of values.
pub const MAX_REFINED_NODES: u64 = 1 << 22;

/// Most cells along the longest axis a refined grid starts from (the node cap then decides).
pub(super) const MAX_REFINED_RESOLUTION: u32 = 4096;

/// The principal frame of a thin object: `Some((mesh_from_frame, thickness))`, a rotation
/// whose columns are the principal axes of the vertices about their mean (the frame's origin) and the object's extent along the
/// thinnest of them, when that extent spans fewer than [`THIN_BELOW_CELLS`] cells of `cell`;
/// `None` otherwise. The principal axes of a box are its edges, of a disc its normal and two
/// radii, of a bar its axis and two across, so the smallest extent along them is the thickness.
pub(super) fn thin_object_frame(mesh: &TriMesh, cell: f32) -> Option<(Affine3A, f32)> {
    let n = mesh.positions.len() as f64;
    let mean = mesh.positions.iter().fold(glam::DVec3::ZERO, |m, p| m + p.as_dvec3()) / n;
    let mut cov = [[0.0f64; 3]; 3];
    for p in &mesh.positions {
        let d = p.as_dvec3() - mean;
        for (r, row) in cov.iter_mut().enumerate() {
            for (c, e) in row.iter_mut().enumerate() {
                *e += d[r] * d[c] / n;
            }
        }
    }
    let axes = symmetric_eigenvectors(cov);
    let extent = |a: glam::DVec3| {
        let (lo, hi) = mesh.positions.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let t = p.as_dvec3().dot(a);
            (lo.min(t), hi.max(t))
        });
        hi - lo
    };
    let extents = axes.map(extent);
    let thin = (0..3).min_by(|&a, &b| extents[a].total_cmp(&extents[b]))?;
    let thickness = extents[thin] as f32;
    if thickness.is_nan() || thickness >= THIN_BELOW_CELLS * cell {
        return None;
    }
    // A right-handed frame: x and y the other two axes, z the thinnest.
    let (x, y) = (axes[(thin + 1) % 3], axes[(thin + 2) % 3]);
    let z = x.cross(y);
    let rotation = Mat3A::from_cols(x.as_vec3().into(), y.as_vec3().into(), z.as_vec3().into());
    // Centred on the vertices' mean, so the grid is sampled near the origin, where f32 rounds
    // positions finest (an object 2 m away has ~1e-7 m steps, 1e-4 of a refined cell).
    Some((Affine3A::from_mat3_translation(rotation.into(), mean.as_vec3()), thickness))
}

/// Orthonormal eigenvectors of a symmetric 3×3 matrix, by cyclic Jacobi rotations.
pub(super) fn symmetric_eigenvectors(mut a: [[f64; 3]; 3]) -> [glam::DVec3; 3] {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..32 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let scale = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2);
        if off <= 1e-30 * scale || off == 0.0 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            // The rotation in the (p, q) plane that zeroes a[p][q] (Golub and Van Loan, §8.5).
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A J (columns p and q), then Jᵀ (A J) (rows p and q).
            for row in &mut a {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            let (rp, rq) = (a[p], a[q]);
            a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
            a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
            for row in &mut v {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    // Columns of v are the eigenvectors.
    std::array::from_fn(|c| glam::DVec3::new(v[0][c], v[1][c], v[2][c]))
}
