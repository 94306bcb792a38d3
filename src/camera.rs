//! The pinhole camera: [`CameraIntrinsics`] (the `camera` object of `scene.json`, re-exported by
//! [`crate::io::manifest`]), its projection and the rays back through image points.
//!
//! # Model
//! Camera space is OpenCV's (+x right, +y down, +z forward) and image points are in pixels with
//! the origin at the top-left corner of the top-left pixel; pixel `(i, j)` has its centre at
//! `(i + ½, j + ½)` ([`pixel_centre`]). A camera-space point `p = (x, y, z)`, `z > 0`, lands at
//!
//! `u = fx x/z + cx`, `v = fy y/z + cy`  ([`CameraIntrinsics::project`]),
//!
//! and the points that land on `(u, v)` are the ray `z · r(u, v)` with
//!
//! `r(u, v) = K⁻¹ [u, v, 1]ᵀ = ((u − cx)/fx, (v − cy)/fy, 1)`  ([`CameraIntrinsics::ray_through`]),
//!
//! normalised to depth 1 (not to unit length): the point at depth `z` is `z r(u, v)`
//! ([`CameraIntrinsics::unproject`]).
//!
//! # Rounding
//! Results downstream are compared bit for bit, so each method is one fixed sequence of `f64`
//! operations, spelled out in its docs: `(fx · x) / z + cx` for a projection, `(u − cx) / fx` for a
//! ray, then `· z` for a point. Callers working in `f32` cast the `f64` result (and may scale it
//! in `f32` after the cast).

use glam::{DVec2, DVec3, Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels (OpenCV convention, origin at the top-left pixel corner).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

/// The centre `(i + ½, j + ½)` of pixel `(i, j)`, in image coordinates.
#[inline]
pub fn pixel_centre(i: u32, j: u32) -> DVec2 {
    DVec2::new(f64::from(i) + 0.5, f64::from(j) + 0.5)
}

impl CameraIntrinsics {
    /// The image point of a camera-space point, `None` behind (or on) the camera plane: the
    /// `f64` projection [`Self::project_f64`] of `p`, cast to `f32`.
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        (p.z > 1e-6).then(|| self.project_f64(p.as_dvec3()).as_vec2())
    }

    /// The pixel a camera-space point projects into, `None` outside the image or behind.
    pub fn pixel_of(&self, p: Vec3) -> Option<(u32, u32)> {
        let q = self.project(p)?;
        (q.x >= 0.0 && q.y >= 0.0 && q.x < self.width as f32 && q.y < self.height as f32)
            .then(|| (q.x.floor() as u32, q.y.floor() as u32))
    }

    /// `(fx x / z + cx, fy y / z + cy)` in `f64`, without any check of `z`.
    #[inline]
    pub fn project_f64(&self, p: DVec3) -> DVec2 {
        DVec2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// The ray through image point `pixel`, at depth 1: `((u − cx)/fx, (v − cy)/fy, 1)` (each
    /// coordinate one subtraction then one division, in `f64`). For a pixel centre pass
    /// [`pixel_centre`].
    #[inline]
    pub fn ray_through(&self, pixel: DVec2) -> DVec3 {
        DVec3::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy, 1.0)
    }

    /// The camera-space point at depth `depth` (camera z, not distance) that projects onto
    /// `pixel`: [`Self::ray_through`] times `depth`, i.e. `((u − cx)/fx · z, (v − cy)/fy · z, z)`.
    #[inline]
    pub fn unproject(&self, pixel: DVec2, depth: f64) -> DVec3 {
        let r = self.ray_through(pixel);
        DVec3::new(r.x * depth, r.y * depth, depth)
    }

    /// Number of pixels, `width · height`.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 610.0, cx: 320.5, cy: 239.25, width: 640, height: 480 }
    }

    #[test]
    fn camera_unproject_inverts_project() {
        let cam = camera();
        for p in [DVec3::new(0.1, -0.05, 0.8), DVec3::new(-0.3, 0.2, 2.5), DVec3::new(0.0, 0.0, 1.0)] {
            let q = cam.project_f64(p);
            let back = cam.unproject(q, p.z);
            assert!((back - p).length() < 1e-12, "{p} → {q} → {back}");
            let r = cam.ray_through(q);
            assert_eq!(r.z, 1.0);
            assert!((r * p.z - p).length() < 1e-12);
        }
        let c = cam.ray_through(DVec2::new(cam.cx, cam.cy));
        assert_eq!(c, DVec3::Z, "the principal point looks along +z");
    }

    #[test]
    fn camera_rays_round_like_the_written_out_formula() {
        // Bit for bit what call sites used to write inline.
        let cam = camera();
        for (i, j, z) in [(0u32, 0u32, 0.7f64), (17, 233, 1.3), (639, 479, 2.9)] {
            let px = pixel_centre(i, j);
            let r = cam.ray_through(px);
            assert_eq!(r.x.to_bits(), ((f64::from(i) + 0.5 - cam.cx) / cam.fx).to_bits());
            assert_eq!(r.y.to_bits(), ((f64::from(j) + 0.5 - cam.cy) / cam.fy).to_bits());
            let p = cam.unproject(px, z);
            assert_eq!(p.x.to_bits(), ((i as f64 + 0.5 - cam.cx) / cam.fx * z).to_bits());
            assert_eq!(p.y.to_bits(), ((j as f64 + 0.5 - cam.cy) / cam.fy * z).to_bits());
            assert_eq!(p.z, z);
        }
    }

    #[test]
    fn camera_projection_in_f32_and_pixel_lookup() {
        let cam = camera();
        let p = Vec3::new(0.1, -0.05, 0.8);
        let q = cam.project(p).unwrap();
        let expect = (
            (cam.fx * f64::from(p.x) / f64::from(p.z) + cam.cx) as f32,
            (cam.fy * f64::from(p.y) / f64::from(p.z) + cam.cy) as f32,
        );
        assert_eq!((q.x, q.y), expect);
        assert_eq!(cam.pixel_of(p), Some((q.x.floor() as u32, q.y.floor() as u32)));
        assert_eq!(cam.project(Vec3::new(0.0, 0.0, 0.0)), None);
        assert_eq!(cam.pixel_of(Vec3::new(10.0, 0.0, 1.0)), None, "far right of the image");
        assert_eq!(cam.num_pixels(), 640 * 480);
    }

    #[test]
    fn camera_json_shape_is_the_scene_format() {
        let cam = camera();
        let v = serde_json::to_value(cam).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        let mut sorted = keys.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, ["cx", "cy", "fx", "fy", "height", "width"]);
        assert_eq!(serde_json::from_value::<CameraIntrinsics>(v).unwrap(), cam);
    }
}
