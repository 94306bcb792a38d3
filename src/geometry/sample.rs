//! Area-uniform, seeded sampling of points on a mesh surface.

use glam::Vec3;

use super::mesh::TriMesh;
use crate::math::Rng;

/// One sampled surface point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSample {
    pub point: Vec3,
    pub face: u32,
}

/// `count` points distributed uniformly by area over `mesh`'s surface, the same for the same
/// `seed` on every platform. Faces are chosen by inverse-CDF on cumulative area (f64), points
/// inside a face by the square-root barycentric map (Osada et al. 2002).
/// Empty when the mesh has no area.
pub fn sample_surface(mesh: &TriMesh, count: usize, seed: u64) -> Vec<SurfaceSample> {
    let mut cumulative = Vec::with_capacity(mesh.num_triangles());
    let mut total = 0.0_f64;
    for a in mesh.face_areas() {
        total += f64::from(a);
        cumulative.push(total);
    }
    if total.is_nan() || total <= 0.0 {
        return Vec::new();
    }
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| {
            let target = rng.next_f64() * total;
            let face = cumulative.partition_point(|&c| c <= target).min(cumulative.len() - 1);
            let [a, b, c] = mesh.corners(face);
            let r1 = rng.next_f64().sqrt() as f32;
            let r2 = rng.next_f64() as f32;
            let point = (1.0 - r1) * a + r1 * (1.0 - r2) * b + r1 * r2 * c;
            SurfaceSample { point, face: face as u32 }
        })
        .collect()
}

/// Only the points of [`sample_surface`].
pub fn sample_surface_points(mesh: &TriMesh, count: usize, seed: u64) -> Vec<Vec3> {
    sample_surface(mesh, count, seed).into_iter().map(|s| s.point).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_are_seeded_on_the_surface_and_area_uniform() {
        // A 1 x 1 x 3 box: the four long sides hold 12 of the 14 area units.
        let m = TriMesh::cuboid(Vec3::ZERO, Vec3::new(1.0, 1.0, 3.0));
        let a = sample_surface(&m, 20_000, 3);
        assert_eq!(a, sample_surface(&m, 20_000, 3), "same seed, same samples");
        assert_ne!(a, sample_surface(&m, 20_000, 4));
        let on_ends = a.iter().filter(|s| s.point.z < 1e-6 || s.point.z > 3.0 - 1e-6).count();
        let frac = on_ends as f64 / a.len() as f64;
        assert!((frac - 2.0 / 14.0).abs() < 0.01, "end-cap fraction {frac}");
        // Within a face: the mean of samples on a triangle is its centroid.
        let t = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]);
        let s = sample_surface_points(&t, 50_000, 1);
        let mean = s.iter().copied().sum::<Vec3>() / s.len() as f32;
        assert!((mean - Vec3::new(1.0 / 3.0, 1.0 / 3.0, 0.0)).length() < 0.01, "mean {mean}");
        assert!(sample_surface(&TriMesh::default(), 10, 0).is_empty());
    }
}
