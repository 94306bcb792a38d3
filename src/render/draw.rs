//! Plain-data descriptions of what to draw, filled in by callers and consumed by the renderers.

use glam::{Affine3A, Vec3};

use super::gpu_mesh::GpuMesh;

/// One uploaded mesh placed in the world.
#[derive(Clone, Copy, Debug)]
pub struct MeshDraw<'a> {
    pub mesh: &'a GpuMesh,
    /// Where the mesh's own coordinates sit in the world.
    pub world_from_object: Affine3A,
}

impl<'a> MeshDraw<'a> {
    /// `mesh` at the world origin, unrotated.
    pub fn new(mesh: &'a GpuMesh) -> Self {
        Self { mesh, world_from_object: Affine3A::IDENTITY }
    }
}

/// Lights fixed to the camera, so that whatever the camera looks at is lit.
///
/// The shaded colour is `albedo · (ambient + key · max(n·l, 0) + headlight · max(n·v, 0))`,
/// with `n` the unit normal turned towards the camera (both sides of a surface are lit), `l`
/// the direction to the key light and `v` the direction to the eye.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lighting {
    /// Light reaching every surface, 0..1.
    pub ambient: f32,
    /// Strength of the directional key light.
    pub key: f32,
    /// Direction from the surface towards the key light, camera space (normalised on use).
    pub to_key_light_in_camera: Vec3,
    /// Strength of the light at the eye, shining along the viewing direction.
    pub headlight: f32,
}

impl Default for Lighting {
    /// A key light from above left of the camera, a weaker headlight, a little ambient.
    fn default() -> Self {
        Self {
            ambient: 0.2,
            key: 0.6,
            // Camera space: −x is left, −y is up, −z is towards the viewer.
            to_key_light_in_camera: Vec3::new(-0.4, -0.6, -1.0),
            headlight: 0.3,
        }
    }
}
