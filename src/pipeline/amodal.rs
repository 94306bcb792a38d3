//! Stage 3, occlusion-localized amodal conditioning (paper S2.2, Eq. S2).
//!
//! - The visible box grows by δ = 25 % of its diagonal, clamped to [8, 60] px.
//! - z_far is the 90th percentile of the valid depths inside S_vis. When none is valid (the
//!   sensor dropped out over the object), z_far falls back to the farthest valid depth of the
//!   whole map, with a warning: nothing is known to be behind the object, so every pixel of the
//!   grown box with a valid depth counts as a possible occluder, and pixels without one do not
//!   (Eq. S2's `0 < D`). A depth map without any valid pixel is an error.
//! - S_occ = (B_δ(S_vis) \ S_vis) ∩ {0 < D ≤ z_far}: only pixels in front of the object's far
//!   side can hide part of it.
//! - The inpainting mask is S_occ, widened by a narrow dilation that stays within that band of the
//!   object, plus a 2-pixel object-side rim where the object meets the occluder.
//! - The export is the square crop around S_vis ∪ S_occ with every non-object pixel replaced by a
//!   fixed grey, and the inpainting mask over the same crop: what an inpainter takes.
//! - S_a = alpha ∪ S_vis when the bundle has an amodal cutout (mask or RGBA image), else S_vis with
//!   a warning.

use super::config::AmodalConfig;
use super::{StageError, StageId, Warning};
use crate::raster::{DepthMap, Mask, PixelBox};

/// The grey that replaces non-object pixels in the inpainting crop.
pub const CROP_GREY: [u8; 3] = [128, 128, 128];

#[derive(Clone, Debug, PartialEq)]
pub struct AmodalOutput {
    /// The occluder region S_occ (Eq. S2).
    pub occluder: Mask,
    /// What the inpainter may repaint: S_occ, its narrow dilation and the object-side rim.
    pub inpaint: Mask,
    /// The amodal silhouette S_a used by every later stage.
    pub amodal: Mask,
    /// True when S_a came from the bundle's cutout; false when it fell back to S_vis.
    pub from_cutout: bool,
    pub z_far_m: f64,
    /// δ in pixels and the grown box B_δ.
    pub grow_px: f64,
    pub grown_box: PixelBox,
    /// The square crop for the inpainter, in image pixels.
    pub crop_box: PixelBox,
    pub crop_image: image::RgbImage,
    pub crop_mask: image::GrayImage,
}

/// Runs the stage. `cutout` is the bundle's amodal mask, or the alpha of its amodal image.
pub fn amodal_conditioning(
    image: &image::RgbImage,
    visible: &Mask,
    depth: &DepthMap,
    cutout: Option<&Mask>,
    config: &AmodalConfig,
    warnings: &mut Vec<Warning>,
) -> Result<AmodalOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Amodal, message);
    let (w, h) = (visible.width, visible.height);
    if (depth.width, depth.height) != (w, h) || image.dimensions() != (w, h) {
        return Err(err(format!(
            "image, mask and depth sizes differ: {:?}, {w}×{h}, {}×{}",
            image.dimensions(),
            depth.width,
            depth.height
        )));
    }
    let Some(vis_box) = visible.bounding_box() else {
        return Err(err("the visible-object mask is empty".into()));
    };
    let grow_px = (config.grow_fraction * vis_box.diagonal()).clamp(config.grow_min_px, config.grow_max_px);
    let grown_box = vis_box.grown(grow_px.round() as u32, w, h);
    let mut depths: Vec<f64> = (0..visible.data.len())
        .filter(|&k| visible.data[k])
        .filter_map(|k| depth.at(k as u32 % w, k as u32 / w))
        .map(f64::from)
        .collect();
    let z_far_m = if depths.is_empty() {
        let farthest = (0..depth.values_m.len())
            .filter_map(|k| depth.at(k as u32 % w, k as u32 / w))
            .map(f64::from)
            .max_by(f64::total_cmp)
            .ok_or_else(|| err("the depth map has no valid pixel".into()))?;
        warnings.push(Warning {
            stage: StageId::Amodal,
            message: format!(
                "no valid depth inside the visible mask: z_far falls back to the farthest valid depth in the image ({farthest:.3} m), so S_occ is every pixel of the grown box with a valid depth"
            ),
        });
        farthest
    } else {
        depths.sort_by(f64::total_cmp);
        percentile(&depths, config.far_percentile)
    };
    let occluder_data: Vec<bool> = (0..visible.data.len())
        .map(|k| {
            let (x, y) = (k as u32 % w, k as u32 / w);
            if visible.data[k] || !grown_box.contains(x, y) {
                return false;
            }
            let d = depth.values_m[k];
            d.is_finite() && d > 0.0 && f64::from(d) <= z_far_m
        })
        .collect();
    let occluder = Mask { width: w, height: h, data: occluder_data };
    // The narrow dilation stays in the band next to the object; the rim reaches into the object.
    let near_object = visible.dilated(config.dilation_px as f32);
    let widened = occluder.dilated(config.dilation_px as f32);
    let near_occluder = occluder.dilated(config.rim_px as f32);
    let inpaint_data: Vec<bool> = (0..visible.data.len())
        .map(|k| {
            occluder.data[k]
                || (widened.data[k]
                    && near_object.data[k]
                    && !visible.data[k]
                    && grown_box.contains(k as u32 % w, k as u32 / w))
                || (visible.data[k] && near_occluder.data[k])
        })
        .collect();
    let inpaint = Mask { width: w, height: h, data: inpaint_data };

    let (amodal, from_cutout) = match cutout {
        Some(c) if (c.width, c.height) == (w, h) => {
            (c.union(visible).map_err(|e| StageError::new(StageId::Amodal, e))?, true)
        }
        Some(c) => {
            return Err(err(format!(
                "the amodal cutout is {}×{} but the image is {w}×{h}",
                c.width, c.height
            )));
        }
        None => {
            warnings.push(Warning {
                stage: StageId::Amodal,
                message: "no amodal cutout in the bundle: S_a falls back to the visible mask S_vis (export the crop for an inpainter to complete it)".into(),
            });
            (visible.clone(), false)
        }
    };

    let support = visible.union(&occluder).map_err(|e| StageError::new(StageId::Amodal, e))?;
    let crop_box = square_box(support.bounding_box().unwrap_or(vis_box), w, h);
    let (cw, ch) = (crop_box.width(), crop_box.height());
    let crop_image = image::RgbImage::from_fn(cw, ch, |x, y| {
        let (ix, iy) = (x + crop_box.x0, y + crop_box.y0);
        if visible.get(ix, iy) { *image.get_pixel(ix, iy) } else { image::Rgb(CROP_GREY) }
    });
    let crop_mask = image::GrayImage::from_fn(cw, ch, |x, y| {
        image::Luma([if inpaint.get(x + crop_box.x0, y + crop_box.y0) { 255 } else { 0 }])
    });
    Ok(AmodalOutput {
        occluder,
        inpaint,
        amodal,
        from_cutout,
        z_far_m,
        grow_px,
        grown_box,
        crop_box,
        crop_image,
        crop_mask,
    })
}

/// The `p`-th percentile (0–100) of sorted values, by linear interpolation.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let pos = (p / 100.0).clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos.fract());
    let next = sorted[(i + 1).min(sorted.len() - 1)];
    sorted[i] + frac * (next - sorted[i])
}

/// The smallest square box holding `b` (centred on it), shifted to stay inside the image and
/// clipped when the image is smaller than the square.
fn square_box(b: PixelBox, w: u32, h: u32) -> PixelBox {
    let side = b.width().max(b.height()).min(w.min(h));
    let cx = (b.x0 + b.x1) / 2;
    let cy = (b.y0 + b.y1) / 2;
    let x0 = cx.saturating_sub(side / 2).min(w - side);
    let y0 = cy.saturating_sub(side / 2).min(h - side);
    PixelBox { x0, y0, x1: x0 + side, y1: y0 + side }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 100×80 scene: a 20×20 object at depth 2 m, a 6-px-wide occluder bar across its right
    /// part at 1.5 m, background at 5 m.
    fn scene() -> (image::RgbImage, Mask, DepthMap) {
        let (w, h) = (100u32, 80u32);
        let object = |x: u32, y: u32| (40..60).contains(&x) && (30..50).contains(&y);
        let bar = |x: u32, _y: u32| (52..58).contains(&x);
        let vis = Mask::new(w, h, (0..w * h).map(|k| object(k % w, k / w) && !bar(k % w, k / w)).collect())
            .unwrap();
        let depth = DepthMap {
            width: w,
            height: h,
            values_m: (0..w * h)
                .map(|k| {
                    let (x, y) = (k % w, k / w);
                    if bar(x, y) {
                        1.5
                    } else if object(x, y) {
                        2.0
                    } else {
                        5.0
                    }
                })
                .collect(),
        };
        (image::RgbImage::from_pixel(w, h, image::Rgb([200, 10, 10])), vis, depth)
    }

    #[test]
    fn occluder_region_is_the_near_pixels_of_the_grown_box() {
        let (img, vis, depth) = scene();
        let mut warnings = Vec::new();
        let out =
            amodal_conditioning(&img, &vis, &depth, None, &AmodalConfig::default(), &mut warnings).unwrap();
        // δ = 25 % of the visible box's diagonal (12 × 20 px → 5.8), clamped up to 8 px.
        assert_eq!(out.grow_px, 8.0);
        assert_eq!(out.z_far_m, 2.0);
        // S_occ: the bar inside the grown box (x 52..58, y 22..58); the far background is never in it.
        let expected = (0..vis.data.len()).filter(|&k| {
            let (x, y) = (k as u32 % 100, k as u32 / 100);
            (52..58).contains(&x) && (22..58).contains(&y)
        });
        let expected: Vec<usize> = expected.collect();
        assert_eq!(out.occluder.count(), expected.len());
        assert!(expected.iter().all(|&k| out.occluder.data[k]));
        // The rim reaches 2 px into the object next to the bar, no farther.
        assert!(out.inpaint.get(51, 40) && out.inpaint.get(50, 40) && !out.inpaint.get(49, 40));
        assert!(!out.inpaint.get(45, 40), "the visible interior stays fixed");
        assert!(!out.inpaint.get(30, 40), "background far from the object is never repainted");
        // No cutout: S_a is S_vis, with a warning.
        assert!(!out.from_cutout && out.amodal == vis);
        assert!(warnings.iter().any(|w| w.message.contains("falls back")));
        // The crop is square, holds S_vis ∪ S_occ, and is grey off the object.
        assert_eq!(out.crop_box.width(), out.crop_box.height());
        assert_eq!(out.crop_image.get_pixel(0, 0).0, CROP_GREY);
        assert_eq!(out.crop_mask.dimensions(), (out.crop_box.width(), out.crop_box.height()));
        // With a cutout, S_a = cutout ∪ S_vis.
        let full = Mask::new(
            100,
            80,
            (0..8000).map(|k| (40..60).contains(&(k % 100)) && (30..50).contains(&(k / 100))).collect(),
        )
        .unwrap();
        let out =
            amodal_conditioning(&img, &vis, &depth, Some(&full), &AmodalConfig::default(), &mut Vec::new())
                .unwrap();
        assert!(out.from_cutout && out.amodal.count() == 400);
    }

    #[test]
    fn bad_inputs_are_errors_or_flagged() {
        let (img, vis, depth) = scene();
        let e = amodal_conditioning(
            &img,
            &Mask::empty(100, 80),
            &depth,
            None,
            &AmodalConfig::default(),
            &mut Vec::new(),
        );
        assert!(e.unwrap_err().to_string().contains("empty"));
        // A sensor dropout over the object: z_far is the farthest valid depth (the 5 m
        // background), a finite number, and S_occ is every pixel of the grown box with a depth.
        let dropout = DepthMap {
            values_m: (0..8000).map(|k| if vis.data[k] { 0.0 } else { depth.values_m[k] }).collect(),
            ..depth.clone()
        };
        let mut warnings = Vec::new();
        let out =
            amodal_conditioning(&img, &vis, &dropout, None, &AmodalConfig::default(), &mut warnings).unwrap();
        assert!(
            warnings.iter().any(|w| w.message.contains("no valid depth") && w.message.contains("5.000 m"))
        );
        assert_eq!(out.z_far_m, 5.0);
        let ring =
            (0..8000).filter(|&k| !vis.data[k] && out.grown_box.contains(k as u32 % 100, k as u32 / 100));
        assert_eq!(out.occluder.count(), ring.count());
        let no_depth = DepthMap { values_m: vec![0.0; 8000], ..depth.clone() };
        let e = amodal_conditioning(&img, &vis, &no_depth, None, &AmodalConfig::default(), &mut Vec::new());
        assert!(e.unwrap_err().to_string().contains("no valid pixel"));
        let small = Mask::empty(10, 10);
        assert!(
            amodal_conditioning(&img, &vis, &depth, Some(&small), &AmodalConfig::default(), &mut Vec::new())
                .is_err()
        );
    }
}
