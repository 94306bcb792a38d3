//! BVH queries on a triangle mesh through parry3d: closest point and all hits along a ray.

use glam::Vec3;
use parry3d::query::{PointQueryWithLocation as _, Ray, RayCast as _};
use parry3d::shape::{TriMesh as ParryTriMesh, TriMeshFlags};

use super::mesh::{MeshError, TriMesh};

/// The closest point of a mesh to a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    /// The closest surface point.
    pub point: Vec3,
    /// Unsigned distance from the query point to `point` (m).
    pub distance: f32,
    /// The triangle `point` lies on.
    pub face: u32,
}

/// One intersection of a ray with a mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Ray parameter: the hit is at `origin + t * direction`.
    pub t: f32,
    pub point: Vec3,
    pub face: u32,
    /// True when the ray enters through the front side (direction against the face normal).
    pub front_facing: bool,
}

/// A bounding-volume hierarchy over a mesh's triangles (parry3d's), for closest-point and ray
/// queries. Face indices in results are those of the mesh it was built from.
pub struct MeshBvh {
    shape: ParryTriMesh,
}

impl MeshBvh {
    /// Builds the hierarchy. Vertex indices are kept as they are so face ids match `mesh`.
    /// Fails on a mesh [`TriMesh::check_query_range`] rejects.
    pub fn new(mesh: &TriMesh) -> Result<Self, MeshError> {
        mesh.check_query_range()?;
        let shape =
            ParryTriMesh::with_flags(mesh.positions.clone(), mesh.triangles.clone(), TriMeshFlags::empty())
                .map_err(|_| MeshError::NoTriangles)?;
        Ok(Self { shape })
    }

    /// The closest surface point to `p`.
    pub fn closest_point(&self, p: Vec3) -> ClosestPoint {
        let (proj, (face, _)) = self.shape.project_local_point_and_get_location(p, false);
        ClosestPoint { point: proj.point, distance: (proj.point - p).length(), face }
    }

    /// The closest surface point to `p` if it is within `max_distance`; much faster than
    /// [`Self::closest_point`] when most queries are far from the surface.
    pub fn closest_point_within(&self, p: Vec3, max_distance: f32) -> Option<ClosestPoint> {
        let (proj, (face, _)) =
            self.shape.project_local_point_and_get_location_with_max_dist(p, false, max_distance)?;
        let distance = (proj.point - p).length();
        (distance <= max_distance).then_some(ClosestPoint { point: proj.point, distance, face })
    }

    /// The first hit along the ray `origin + t * direction`, `t` in `[0, max_t]`.
    pub fn first_hit(&self, origin: Vec3, direction: Vec3, max_t: f32) -> Option<RayHit> {
        let ray = Ray::new(origin, direction);
        let hit = self.shape.cast_local_ray_and_get_normal(&ray, max_t, false)?;
        Some(self.make_hit(origin, direction, hit.time_of_impact, hit.subshape))
    }

    /// Every intersection of the ray `origin + t * direction` with the mesh, `t` in `[0, max_t]`,
    /// sorted by `t`. A ray through a shared edge or vertex reports each touched triangle.
    pub fn all_hits(&self, origin: Vec3, direction: Vec3, max_t: f32) -> Vec<RayHit> {
        let ray = Ray::new(origin, direction);
        let mut hits: Vec<RayHit> = self
            .shape
            .bvh()
            .leaves(|node| node.aabb().intersects_local_ray(&ray, max_t))
            .filter_map(|face| {
                let tri = self.shape.triangle(face);
                let t = tri.cast_local_ray(&ray, max_t, false)?;
                Some(self.make_hit(origin, direction, t, face))
            })
            .collect();
        hits.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.face.cmp(&b.face)));
        hits
    }

    fn make_hit(&self, origin: Vec3, direction: Vec3, t: f32, face: u32) -> RayHit {
        let tri = self.shape.triangle(face);
        let normal = (tri.b - tri.a).cross(tri.c - tri.a);
        RayHit { t, point: origin + t * direction, face, front_facing: normal.dot(direction) < 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_point_on_a_sphere_is_radial() {
        let s = TriMesh::icosphere(Vec3::ZERO, 1.0, 4);
        let bvh = MeshBvh::new(&s).unwrap();
        for p in [Vec3::new(3.0, 0.5, -1.0), Vec3::new(0.1, 0.2, 0.3), Vec3::new(-0.7, 0.0, 0.0)] {
            let c = bvh.closest_point(p);
            let exact = (p.length() - 1.0).abs();
            // An inscribed level-4 icosphere deviates from the sphere by < 1e-3 in radius.
            assert!((c.distance - exact).abs() < 2e-3, "{p}: {} vs {exact}", c.distance);
            assert!((c.point - p).length() - c.distance < 1e-6);
            let [a, b, d] = s.corners(c.face as usize);
            let n = (b - a).cross(d - a).normalize();
            assert!((c.point - a).dot(n).abs() < 1e-5, "point lies on its face");
        }
        assert!(bvh.closest_point_within(Vec3::new(3.0, 0.0, 0.0), 1.0).is_none());
        assert!(bvh.closest_point_within(Vec3::new(1.5, 0.0, 0.0), 1.0).is_some());
    }

    #[test]
    fn all_hits_along_a_ray_through_a_sphere() {
        let s = TriMesh::icosphere(Vec3::ZERO, 1.0, 3);
        let bvh = MeshBvh::new(&s).unwrap();
        let o = Vec3::new(-5.0, 0.013, 0.021);
        let hits = bvh.all_hits(o, Vec3::X, 100.0);
        assert_eq!(hits.len(), 2, "{hits:?}");
        assert!((hits[0].t - 4.0).abs() < 0.02 && (hits[1].t - 6.0).abs() < 0.02);
        assert!(hits[0].front_facing && !hits[1].front_facing);
        let first = bvh.first_hit(o, Vec3::X, 100.0).unwrap();
        assert_eq!(first.face, hits[0].face);
        assert!(bvh.all_hits(o, Vec3::X, 3.0).is_empty(), "max_t bounds the ray");
        assert!(bvh.all_hits(o, -Vec3::X, 100.0).is_empty(), "nothing behind the origin");
    }
}
