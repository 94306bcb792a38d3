//! Signed distance to a mesh: closest-point distance with the sign from the winding number.
//!
//! INTERFACE FIRST: [`MeshSdf`] is final; the object SDF grid is to be added here.

use glam::Vec3;

use super::mesh::{MeshError, TriMesh};
use super::query::{ClosestPoint, MeshBvh};
use super::winding::WindingNumber;

/// Exact signed distance queries on one mesh: negative inside (winding number > 0.5), positive
/// outside. The magnitude is the unsigned distance to the surface, never scaled by the winding
/// number, so open meshes still get a sign and an honest distance.
pub struct MeshSdf {
    bvh: MeshBvh,
    winding: WindingNumber,
}

/// A signed-distance query's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignedDistance {
    /// Negative inside (m).
    pub distance: f32,
    pub closest: ClosestPoint,
}

impl MeshSdf {
    pub fn new(mesh: &TriMesh) -> Result<Self, MeshError> {
        Ok(Self { bvh: MeshBvh::new(mesh)?, winding: WindingNumber::new(mesh) })
    }

    pub fn bvh(&self) -> &MeshBvh {
        &self.bvh
    }

    pub fn winding(&self) -> &WindingNumber {
        &self.winding
    }

    pub fn query(&self, p: Vec3) -> SignedDistance {
        let closest = self.bvh.closest_point(p);
        let sign = if self.winding.is_inside(p) { -1.0 } else { 1.0 };
        SignedDistance { distance: sign * closest.distance, closest }
    }

    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.query(p).distance
    }
}
