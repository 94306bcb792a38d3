//! The mask-centred crop the object refinement (paper Eq. 2–5) runs in: the continuous pixel box
//! of the target mask, the crop's pinhole camera, and the target mask resampled into the crop.
//!
//! # Crop camera
//! The refinement runs in a square crop centred on the target mask box `[x0, x1] × [y0, y1]`
//! (full-image pixels, edges of the outermost mask pixels), resized to `N × N`:
//! side `a = margin · max(x1 − x0, y1 − y0)`, origin `o = (bx − a/2, by − a/2)` with
//! `(bx, by)` the box centre, and scale `k = N / a`. A full-image point `u` lands at
//! `u' = k (u − o)`, so the crop intrinsics are `fx' = k fx`, `fy' = k fy`, `cx' = k (cx − ox)`,
//! `cy' = k (cy − oy)`, and projection stays `u' = fx' x/z + cx'`, `v' = fy' y/z + cy'` (OpenCV
//! camera, pixel `(i, j)` centred at `(i + ½, j + ½)`).
//! The way back is `u = u'/k + o`: [`CropCamera::to_full`] maps crop points to the full image and
//! [`CropCamera::from_full`] full-image points into the crop.

use std::ops::Deref;

use glam::DVec2;

use crate::camera::CameraIntrinsics;
use crate::raster::Mask;

/// An axis-aligned box in continuous pixel coordinates (`x0 ≤ x1`, `y0 ≤ y1`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelBox {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl PixelBox {
    /// The box around every set pixel of `mask`, from the left/top edge of the first pixel to the
    /// right/bottom edge of the last; `None` for an empty mask.
    pub fn of_mask(mask: &Mask) -> Option<Self> {
        let w = mask.width as usize;
        if w == 0 || mask.data.len() != w * mask.height as usize {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for (k, _) in mask.data.iter().enumerate().filter(|&(_, &b)| b) {
            let (i, j) = (k % w, k / w);
            x0 = x0.min(i);
            y0 = y0.min(j);
            x1 = x1.max(i + 1);
            y1 = y1.max(j + 1);
        }
        (x0 != usize::MAX).then_some(Self { x0: x0 as f64, y0: y0 as f64, x1: x1 as f64, y1: y1 as f64 })
    }

    pub fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> f64 {
        self.y1 - self.y0
    }

    pub fn center(&self) -> DVec2 {
        DVec2::new(0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }

    pub fn diagonal(&self) -> f64 {
        self.width().hypot(self.height())
    }
}

/// The pinhole camera of a crop (see the module docs): [`CameraIntrinsics`] in the crop's own
/// pixels, which it dereferences to (`crop.fx`, `crop.project_f64(p)`, `crop.num_pixels()`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropCamera {
    intrinsics: CameraIntrinsics,
}

impl From<CameraIntrinsics> for CropCamera {
    /// `intrinsics` as a crop in their own pixels (the crop that is the whole image).
    fn from(intrinsics: CameraIntrinsics) -> Self {
        Self { intrinsics }
    }
}

impl Deref for CropCamera {
    type Target = CameraIntrinsics;

    fn deref(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }
}

impl CropCamera {
    /// The square `size × size` crop centred on `target_box` with side
    /// `margin · max(box width, box height)` full-image pixels. `None` when the intrinsics or the
    /// box are not finite, the box is empty, `margin` is not positive or `size` is 0.
    pub fn around_box(
        full: &CameraIntrinsics,
        target_box: &PixelBox,
        margin: f64,
        size: u32,
    ) -> Option<Self> {
        let finite = [full.fx, full.fy, full.cx, full.cy, target_box.x0, target_box.x1, target_box.y0]
            .iter()
            .chain([&target_box.y1, &margin])
            .all(|v| v.is_finite());
        let side = margin * target_box.width().max(target_box.height());
        if !finite
            || size == 0
            || margin <= 0.0
            || side.is_nan()
            || side <= 0.0
            || full.fx == 0.0
            || full.fy == 0.0
        {
            return None;
        }
        let k = f64::from(size) / side;
        let c = target_box.center();
        let (ox, oy) = (c.x - 0.5 * side, c.y - 0.5 * side);
        Some(Self {
            intrinsics: CameraIntrinsics {
                fx: k * full.fx,
                fy: k * full.fy,
                cx: k * (full.cx - ox),
                cy: k * (full.cy - oy),
                width: size,
                height: size,
            },
        })
    }

    /// The crop as plain intrinsics (e.g. for the exact rasterizer).
    pub fn intrinsics(&self) -> CameraIntrinsics {
        self.intrinsics
    }

    /// Where the crop point `p` lies in the image of `full`, the intrinsics this crop was made from:
    /// `u = (u' − cx') fx / fx' + cx`.
    pub fn to_full(&self, full: &CameraIntrinsics, p: DVec2) -> DVec2 {
        DVec2::new(
            (p.x - self.cx) * full.fx / self.fx + full.cx,
            (p.y - self.cy) * full.fy / self.fy + full.cy,
        )
    }

    /// Where the point `p` of the image of `full` (the intrinsics this crop was made from) lies in
    /// the crop: `u' = (u − cx) (fx' / fx) + cx'`, the ratio taken first.
    pub fn from_full(&self, full: &CameraIntrinsics, p: DVec2) -> DVec2 {
        let k = DVec2::new(self.fx / full.fx, self.fy / full.fy);
        DVec2::new((p.x - full.cx) * k.x + self.cx, (p.y - full.cy) * k.y + self.cy)
    }
}

/// `mask` (an image of `full`) seen by the crop: per crop pixel the mean of bilinear samples of the
/// 0/1 mask on an `m × m` grid over the pixel's footprint, `m = ⌈footprint width⌉` full pixels (1
/// when the crop magnifies). Values in `[0, 1]`, row-major, 0 outside the image. An empty vector
/// when `mask` does not have `full`'s size.
pub fn resample_mask(mask: &Mask, full: &CameraIntrinsics, crop: &CropCamera) -> Vec<f64> {
    let (w, h) = (mask.width as usize, mask.height as usize);
    if (mask.width, mask.height) != (full.width, full.height) || mask.data.len() != w * h {
        return Vec::new();
    }
    let at = |i: isize, j: isize| -> f64 {
        if i < 0 || j < 0 || i >= w as isize || j >= h as isize {
            0.0
        } else if mask.data[j as usize * w + i as usize] {
            1.0
        } else {
            0.0
        }
    };
    // Bilinear between pixel centres: the value at (x, y) of pixel centres (i + ½, j + ½).
    let bilinear = |x: f64, y: f64| -> f64 {
        let (xs, ys) = (x - 0.5, y - 0.5);
        let (fx, fy) = (xs.floor(), ys.floor());
        let (ax, ay) = (xs - fx, ys - fy);
        let (i, j) = (fx as isize, fy as isize);
        (1.0 - ay) * ((1.0 - ax) * at(i, j) + ax * at(i + 1, j))
            + ay * ((1.0 - ax) * at(i, j + 1) + ax * at(i + 1, j + 1))
    };
    let footprint = DVec2::new(full.fx / crop.fx, full.fy / crop.fy).abs();
    let m = footprint.x.max(footprint.y).ceil().clamp(1.0, 64.0) as usize;
    let inv_m = 1.0 / m as f64;
    let mut out = Vec::with_capacity(crop.num_pixels());
    for j in 0..crop.height {
        for i in 0..crop.width {
            let mut acc = 0.0;
            for b in 0..m {
                for a in 0..m {
                    let p = DVec2::new(
                        f64::from(i) + (a as f64 + 0.5) * inv_m,
                        f64::from(j) + (b as f64 + 0.5) * inv_m,
                    );
                    let q = crop.to_full(full, p);
                    acc += bilinear(q.x, q.y);
                }
            }
            out.push(acc * inv_m * inv_m);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use glam::DVec3;

    use super::*;

    #[test]
    fn crop_camera_maps_the_box_onto_the_centred_square() {
        let full = CameraIntrinsics { fx: 600.0, fy: 610.0, cx: 320.0, cy: 240.0, width: 640, height: 480 };
        let b = PixelBox { x0: 100.0, y0: 200.0, x1: 180.0, y1: 240.0 };
        let crop = CropCamera::around_box(&full, &b, 1.25, 384).unwrap();
        // Side 100 px centred on (140, 220): the box corners land at 384·(0.1, 0.3) and 384·(0.9, 0.7).
        let p = DVec3::new(0.1, -0.05, 0.8);
        let uf = DVec2::new(full.fx * p.x / p.z + full.cx, full.fy * p.y / p.z + full.cy);
        let uc = crop.project_f64(p);
        let k = 384.0 / 100.0;
        assert!((uc - (uf - DVec2::new(90.0, 170.0)) * k).length() < 1e-9);
        assert!((crop.to_full(&full, uc) - uf).length() < 1e-9);
        assert!((crop.from_full(&full, uf) - uc).length() < 1e-9);
        assert!(CropCamera::around_box(&full, &b, 0.0, 384).is_none());
        assert!(CropCamera::around_box(&full, &PixelBox { x1: 100.0, y1: 200.0, ..b }, 1.2, 384).is_none());
    }

    #[test]
    fn resampled_mask_matches_the_box() {
        let full = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 32.0, cy: 24.0, width: 64, height: 48 };
        let mut mask = Mask::empty(64, 48);
        for j in 10..30 {
            for i in 20..36 {
                mask.data[j * 64 + i] = true;
            }
        }
        let b = PixelBox::of_mask(&mask).unwrap();
        assert_eq!(b, PixelBox { x0: 20.0, y0: 10.0, x1: 36.0, y1: 30.0 });
        for size in [48, 16] {
            let crop = CropCamera::around_box(&full, &b, 1.0, size).unwrap();
            let s = resample_mask(&mask, &full, &crop);
            let area: f64 = s.iter().sum();
            let k = f64::from(size) / 20.0;
            let expect = 16.0 * 20.0 * k * k;
            assert!((area - expect).abs() < 0.06 * expect, "size {size}: area {area} vs {expect}");
            assert!(s.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }
}
