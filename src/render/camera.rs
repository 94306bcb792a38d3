//! [`Camera`]: pinhole intrinsics in the OpenCV convention plus a pose, and the single place where
//! they become a wgpu clip-space matrix ([`Camera::clip_from_camera`]).

use glam::{Affine3A, Mat3, Mat4, Vec2, Vec3, Vec4};

use super::error::RenderError;
use crate::geometry::Aabb;

/// A pinhole camera: OpenCV intrinsics, an image size, depth range and pose.
///
/// Camera space is the crate's (see [`crate::math`]): +x right, +y down, +z forward, metres.
/// Pixel coordinates have their origin at the top-left corner of the image; a camera-space point
/// `(x, y, z)` lands at pixel coordinates `(fx·x/z + cx, fy·y/z + cy)`. Skew is not modelled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels from the left edge.
    pub cx: f32,
    /// Principal point y, pixels from the top edge.
    pub cy: f32,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Nearest visible depth (camera z), metres, > 0.
    pub near: f32,
    /// Farthest visible depth (camera z), metres, > `near`.
    pub far: f32,
    /// Rigid transform from world to camera coordinates.
    pub camera_from_world: Affine3A,
}

impl Camera {
    /// Square pixels, the principal point at the image centre, and a vertical field of view
    /// `fov_y` (radians).
    pub fn from_fov_y(
        width: u32,
        height: u32,
        fov_y: f32,
        near: f32,
        far: f32,
        camera_from_world: Affine3A,
    ) -> Self {
        let f = 0.5 * height as f32 / (0.5 * fov_y).tan();
        Self {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            width,
            height,
            near,
            far,
            camera_from_world,
        }
    }

    /// A camera orbiting the box `aabb` so that all of it is in view: it looks at the box centre
    /// from the direction given by `orbit`, far enough back for the bounding sphere to fit.
    pub fn framing_aabb(aabb: &Aabb, width: u32, height: u32, orbit: &Orbit) -> Self {
        let target = aabb.center();
        let radius = (0.5 * aabb.extent().length()).max(1e-6);
        let aspect = width as f32 / height.max(1) as f32;
        let fov_x = 2.0 * (aspect * (0.5 * orbit.fov_y).tan()).atan();
        let half_fov = 0.5 * orbit.fov_y.min(fov_x);
        // The sphere of `radius` fits exactly in a cone of half-angle `half_fov` at this distance.
        let distance = orbit.margin * radius / half_fov.sin();
        let eye = target + distance * orbit.eye_direction();
        let camera_from_world = camera_from_world_looking_at(eye, target, orbit.up);
        // Halfway between the eye and the sphere: the whole sphere is always inside the range.
        let near = 0.5 * (distance - radius);
        let far = distance + 2.0 * radius;
        Self::from_fov_y(width, height, orbit.fov_y, near, far, camera_from_world)
    }

    /// Checks what [`Self::clip_from_camera`] relies on.
    pub fn validate(&self) -> Result<(), RenderError> {
        let Self { fx, fy, cx, cy, width, height, near, far, camera_from_world } = *self;
        let invalid = |reason: String| Err(RenderError::InvalidCamera { reason });
        if width == 0 || height == 0 {
            return invalid(format!("empty image size {width}x{height}"));
        }
        if !(fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0) {
            return invalid(format!("focal lengths must be positive, got fx={fx}, fy={fy}"));
        }
        if !(cx.is_finite() && cy.is_finite()) {
            return invalid(format!("principal point is not finite: ({cx}, {cy})"));
        }
        if !(near.is_finite() && far.is_finite() && 0.0 < near && near < far) {
            return invalid(format!("need 0 < near < far, got near={near}, far={far}"));
        }
        if !camera_from_world.is_finite() {
            return invalid("camera_from_world is not finite".to_owned());
        }
        Ok(())
    }

    /// The wgpu clip-space matrix for camera-space points: the ONE place where OpenCV intrinsics
    /// are turned into a projection.
    ///
    /// With `(x, y, z)` a camera-space point and `w = z` its clip w, the matrix gives
    /// - `x_ndc = 2 (fx x/z + cx) / W - 1`: pixel column 0 maps to −1 and column W to +1;
    /// - `y_ndc = 1 - 2 (fy y/z + cy) / H`: pixel row 0 (top, +y is down) maps to +1 (wgpu's NDC
    ///   y points up) and row H to −1;
    /// - `z_ndc = far (z - near) / (z (far - near))`: depth 0 at `near`, 1 at `far`, wgpu's range.
    ///
    /// wgpu maps NDC (−1, +1) to the top-left corner of the framebuffer, so a point lands exactly
    /// on its OpenCV pixel coordinates, pixel centres at half-integers.
    /// The mapping keeps triangle winding as seen in the image, but the mesh pipeline does not
    /// cull, so this does not matter for drawing.
    pub fn clip_from_camera(&self) -> Mat4 {
        let Self { fx, fy, cx, cy, near, far, .. } = *self;
        let (w, h) = (self.width as f32, self.height as f32);
        let depth_scale = far / (far - near);
        Mat4::from_cols(
            Vec4::new(2.0 * fx / w, 0.0, 0.0, 0.0),
            Vec4::new(0.0, -2.0 * fy / h, 0.0, 0.0),
            Vec4::new(2.0 * cx / w - 1.0, 1.0 - 2.0 * cy / h, depth_scale, 1.0),
            Vec4::new(0.0, 0.0, -near * depth_scale, 0.0),
        )
    }

    /// Pixel coordinates of a camera-space point (the pinhole model the clip matrix encodes);
    /// `None` behind or on the camera plane.
    pub fn pixel_from_camera(&self, p_in_camera: Vec3) -> Option<Vec2> {
        (p_in_camera.z > 0.0).then(|| {
            Vec2::new(
                self.fx * p_in_camera.x / p_in_camera.z + self.cx,
                self.fy * p_in_camera.y / p_in_camera.z + self.cy,
            )
        })
    }

    /// Pixel coordinates of a world-space point, `None` behind the camera.
    pub fn pixel_from_world(&self, p_in_world: Vec3) -> Option<Vec2> {
        self.pixel_from_camera(self.camera_from_world.transform_point3(p_in_world))
    }

    /// Camera centre in world coordinates.
    pub fn eye_in_world(&self) -> Vec3 {
        self.camera_from_world.inverse().translation.into()
    }
}

/// Where an orbit camera sits around its target, for [`Camera::framing_aabb`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Orbit {
    /// Rotation about `up`, radians; 0 looks from the side of the world axis chosen as "front"
    /// (+z when `up` is not near z, else +x), positive turns the eye towards `up × front`.
    pub yaw: f32,
    /// Elevation above the plane normal to `up`, radians; positive looks down on the target.
    pub pitch: f32,
    /// World direction that appears upwards in the image (+y for glTF assets).
    pub up: Vec3,
    /// Vertical field of view, radians.
    pub fov_y: f32,
    /// Distance factor over the tight fit of the bounding sphere (1 touches the image border).
    pub margin: f32,
}

impl Default for Orbit {
    /// A three-quarter view from slightly above, Y up, 35° vertical field of view.
    fn default() -> Self {
        Self { yaw: 0.6, pitch: 0.35, up: Vec3::Y, fov_y: 35f32.to_radians(), margin: 1.05 }
    }
}

impl Orbit {
    /// Unit vector from the target towards the eye.
    pub fn eye_direction(&self) -> Vec3 {
        let up = self.up.normalize_or(Vec3::Y);
        let reference = if up.dot(Vec3::Z).abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let front = (reference - reference.dot(up) * up).normalize();
        let side = up.cross(front);
        let (sin_yaw, cos_yaw) = self.yaw.sin_cos();
        let (sin_pitch, cos_pitch) = self.pitch.sin_cos();
        cos_pitch * (cos_yaw * front + sin_yaw * side) + sin_pitch * up
    }
}

/// The OpenCV-convention camera pose of an eye at `eye` looking at `target`, with world
/// direction `up` appearing upwards in the image (that is, along camera −y).
///
/// Falls back to another up direction when `up` is parallel to the viewing direction.
pub fn camera_from_world_looking_at(eye: Vec3, target: Vec3, up: Vec3) -> Affine3A {
    let forward = (target - eye).normalize_or(Vec3::Z);
    let down = -up;
    // Right-handed camera frame: right = down × forward, down = forward × right.
    let mut right = down.cross(forward);
    if right.length_squared() < 1e-12 {
        let fallback = if forward.dot(Vec3::X).abs() < 0.9 { Vec3::X } else { Vec3::Y };
        right = fallback - fallback.dot(forward) * forward;
    }
    let right = right.normalize();
    let down = forward.cross(right);
    let world_from_camera = Affine3A::from_mat3_translation(Mat3::from_cols(right, down, forward), eye);
    world_from_camera.inverse()
}
