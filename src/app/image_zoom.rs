//! The image view's zoom and pan: [`ImageZoom`], the one mapping between photo pixels and the
//! view's screen points (and the camera and photo window the view is rendered with).
//!
//! The image view's rectangle is the photo fitted into the space it has (its aspect ratio), so
//! at zoom 1 the whole photo fills it. A zoom of `z` shows `1/z` of the photo's width and height
//! around [`ImageZoom::centre`], the photo point at the rectangle's centre. Pure maths: no egui
//! state besides the rectangle, no GPU.

use glam::Vec2;

/// The least zoom: the whole photo in the view.
pub const MIN_ZOOM: f32 = 1.0;
/// The most zoom: one photo pixel over 64 of the fitted view's (a hand of a full-body photo is
/// a few dozen pixels; a fingertip then fills the view).
pub const MAX_ZOOM: f32 = 64.0;

/// How much of the photo the image view shows: `zoom` (≥ 1, relative to the whole photo fitted
/// into the view) about `centre` (photo pixels, kept inside the photo).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageZoom {
    pub zoom: f32,
    /// The photo point (pixels, origin at the top-left corner) at the view's centre.
    pub centre: Vec2,
}

impl ImageZoom {
    /// The whole photo of `photo` pixels (width, height).
    pub fn whole(photo: Vec2) -> Self {
        Self { zoom: 1.0, centre: 0.5 * photo }
    }

    /// Whether this is the whole photo.
    pub fn is_whole(&self, photo: Vec2) -> bool {
        *self == Self::whole(photo)
    }

    /// Screen points per photo pixel in `rect`.
    pub fn points_per_pixel(&self, rect: egui::Rect, photo: Vec2) -> f32 {
        fit_scale(rect, photo) * self.zoom
    }

    /// Where photo point `p` (pixels) is on the screen.
    pub fn screen_from_image(&self, rect: egui::Rect, photo: Vec2, p: Vec2) -> egui::Pos2 {
        let d = (p - self.centre) * self.points_per_pixel(rect, photo);
        rect.center() + egui::vec2(d.x, d.y)
    }

    /// The photo point (pixels) under screen point `pos`.
    pub fn image_from_screen(&self, rect: egui::Rect, photo: Vec2, pos: egui::Pos2) -> Vec2 {
        let d = pos - rect.center();
        self.centre + Vec2::new(d.x, d.y) / self.points_per_pixel(rect, photo)
    }

    /// Zoomed by `factor` about screen point `pos`: the photo point under `pos` stays there
    /// (unless the zoom or the centre is clamped: zooming out near the photo's edge).
    pub fn zoomed_about(self, rect: egui::Rect, photo: Vec2, pos: egui::Pos2, factor: f32) -> Self {
        let anchor = self.image_from_screen(rect, photo, pos);
        let zoom = clamp_zoom(self.zoom * factor);
        // The centre moves so that `anchor` keeps its offset from the centre in points.
        let centre = anchor + (self.centre - anchor) * (self.zoom / zoom);
        Self { zoom, centre }.clamped(photo)
    }

    /// Moved with a drag of `delta` screen points: the photo follows the pointer.
    pub fn panned_by(self, rect: egui::Rect, photo: Vec2, delta: egui::Vec2) -> Self {
        let d = Vec2::new(delta.x, delta.y) / self.points_per_pixel(rect, photo);
        Self { centre: self.centre - d, ..self }.clamped(photo)
    }

    /// The zoom that shows the box `min`–`max` (photo pixels) centred, with `margin` (a
    /// fraction of the box's size) on each side, as large as fits in `rect` (clamped to
    /// [`MIN_ZOOM`]…[`MAX_ZOOM`]; a degenerate box is taken as at least one pixel).
    pub fn framing(rect: egui::Rect, photo: Vec2, min: Vec2, max: Vec2, margin: f32) -> Self {
        let size = ((max - min) * (1.0 + 2.0 * margin)).max(Vec2::ONE);
        let fit = fit_scale(rect, photo);
        let zoom = (rect.width() / (size.x * fit)).min(rect.height() / (size.y * fit));
        Self { zoom: clamp_zoom(zoom), centre: 0.5 * (min + max) }.clamped(photo)
    }

    /// The centre kept inside the photo (so some of it is always in view).
    fn clamped(self, photo: Vec2) -> Self {
        Self { zoom: clamp_zoom(self.zoom), centre: self.centre.clamp(Vec2::ZERO, photo) }
    }

    /// The part of the photo in view, in its texture coordinates (0 at the top-left corner, 1
    /// at the bottom-right): `[u_min, v_min, u_max, v_max]`; beyond 0…1 is off the photo.
    pub fn photo_window(&self, photo: Vec2) -> [f32; 4] {
        let c = self.centre / photo.max(Vec2::ONE);
        let half = 0.5 / self.zoom;
        [c.x - half, c.y - half, c.x + half, c.y + half]
    }

    /// `camera` (the bundle camera scaled to the view's target, whole photo) zoomed: a point
    /// lands where [`Self::screen_from_image`] puts its photo pixel, and the photo drawn
    /// through [`Self::photo_window`] stays registered with it.
    pub fn camera(&self, camera: crate::render::Camera, photo: Vec2) -> crate::render::Camera {
        let (w, h) = (camera.width as f32, camera.height as f32);
        // Target pixels per photo pixel at zoom 1, per axis.
        let s = Vec2::new(w, h) / photo.max(Vec2::ONE);
        crate::render::Camera {
            fx: camera.fx * self.zoom,
            fy: camera.fy * self.zoom,
            cx: (camera.cx - self.centre.x * s.x) * self.zoom + 0.5 * w,
            cy: (camera.cy - self.centre.y * s.y) * self.zoom + 0.5 * h,
            ..camera
        }
    }
}

/// Screen points per photo pixel with the whole photo fitted into `rect`.
fn fit_scale(rect: egui::Rect, photo: Vec2) -> f32 {
    (rect.width() / photo.x.max(1.0)).min(rect.height() / photo.y.max(1.0)).max(1e-6)
}

fn clamp_zoom(zoom: f32) -> f32 {
    if zoom.is_finite() { zoom.clamp(MIN_ZOOM, MAX_ZOOM) } else { MIN_ZOOM }
}

/// The bounding box (min, max) of the finite points of `points`, or `None`.
pub fn bounding_box(points: impl IntoIterator<Item = Vec2>) -> Option<(Vec2, Vec2)> {
    points
        .into_iter()
        .filter(|p| p.is_finite())
        .fold(None, |b, p| Some(b.map_or((p, p), |(lo, hi): (Vec2, Vec2)| (lo.min(p), hi.max(p)))))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PHOTO: Vec2 = Vec2::new(640.0, 480.0);

    fn rect() -> egui::Rect {
        // The photo fitted at 0.75 points per pixel, away from the origin.
        egui::Rect::from_min_size(egui::pos2(100.0, 40.0), egui::vec2(480.0, 360.0))
    }

    #[test]
    fn the_whole_photo_fills_the_view_and_the_mappings_invert() {
        let z = ImageZoom::whole(PHOTO);
        assert_eq!(z.screen_from_image(rect(), PHOTO, Vec2::ZERO), rect().min);
        assert_eq!(z.screen_from_image(rect(), PHOTO, PHOTO), rect().max);
        assert_eq!(z.photo_window(PHOTO), [0.0, 0.0, 1.0, 1.0]);
        let z = ImageZoom { zoom: 3.5, centre: Vec2::new(200.0, 300.0) };
        for p in [Vec2::new(10.0, 20.0), Vec2::new(633.0, 5.0), Vec2::new(-40.0, 700.0)] {
            let back = z.image_from_screen(rect(), PHOTO, z.screen_from_image(rect(), PHOTO, p));
            assert!(back.abs_diff_eq(p, 1e-3), "{back} vs {p}");
        }
    }

    #[test]
    fn zooming_about_a_point_keeps_it_under_the_cursor() {
        let mut z = ImageZoom::whole(PHOTO);
        let cursor = egui::pos2(180.0, 300.0);
        let under = z.image_from_screen(rect(), PHOTO, cursor);
        for factor in [1.5, 2.0, 1.1, 3.0, 0.8] {
            z = z.zoomed_about(rect(), PHOTO, cursor, factor);
            let now = z.image_from_screen(rect(), PHOTO, cursor);
            assert!(now.abs_diff_eq(under, 1e-3), "{factor}: {now} vs {under}");
        }
        assert!((z.zoom - 1.5 * 2.0 * 1.1 * 3.0 * 0.8).abs() < 1e-4, "{}", z.zoom);
        // Clamped at both ends.
        let most = z.zoomed_about(rect(), PHOTO, cursor, 1e6);
        assert_eq!(most.zoom, MAX_ZOOM);
        let least = z.zoomed_about(rect(), PHOTO, cursor, 1e-6);
        assert_eq!(least.zoom, MIN_ZOOM);
        assert_eq!(z.zoomed_about(rect(), PHOTO, cursor, f32::NAN).zoom, MIN_ZOOM);
    }

    #[test]
    fn panning_follows_the_pointer_and_stays_on_the_photo() {
        let z = ImageZoom { zoom: 4.0, centre: Vec2::new(320.0, 240.0) };
        let grabbed = egui::pos2(300.0, 200.0);
        let p = z.image_from_screen(rect(), PHOTO, grabbed);
        let delta = egui::vec2(25.0, -13.0);
        let moved = z.panned_by(rect(), PHOTO, delta);
        let now = moved.screen_from_image(rect(), PHOTO, p);
        assert!((now - (grabbed + delta)).length() < 1e-3, "{now:?}");
        assert_eq!(moved.zoom, 4.0);
        // Far past the edge: the centre stops at the photo's corner.
        let far = z.panned_by(rect(), PHOTO, egui::vec2(1e5, 1e5));
        assert_eq!(far.centre, Vec2::ZERO);
    }

    #[test]
    fn framing_a_box_contains_and_centres_it() {
        let (lo, hi) = (Vec2::new(400.0, 100.0), Vec2::new(440.0, 180.0));
        let z = ImageZoom::framing(rect(), PHOTO, lo, hi, 0.2);
        let (a, b) = (z.screen_from_image(rect(), PHOTO, lo), z.screen_from_image(rect(), PHOTO, hi));
        let framed = egui::Rect::from_min_max(a, b);
        assert!(rect().contains_rect(framed), "{framed:?} in {:?}", rect());
        assert!((framed.center() - rect().center()).length() < 1e-3);
        // As large as fits: the tall box fills the height but for the margins.
        assert!((framed.height() * 1.4 - rect().height()).abs() < 1e-2, "{framed:?}");
        assert!(z.zoom > 2.0);
        // A box bigger than the photo: the whole photo; a point: the most zoom.
        assert_eq!(ImageZoom::framing(rect(), PHOTO, -PHOTO, 2.0 * PHOTO, 0.1).zoom, MIN_ZOOM);
        assert_eq!(ImageZoom::framing(rect(), PHOTO, lo, lo, 0.1).zoom, MAX_ZOOM);
    }

    #[test]
    fn the_zoomed_camera_projects_where_the_mapping_says() {
        // The bundle camera scaled to a 480 × 360 target (what the view renders at 1 pixel per
        // point): photo pixel u lands on target pixel 0.75 u.
        let base = crate::render::Camera {
            fx: 500.0 * 0.75,
            fy: 510.0 * 0.75,
            cx: 330.0 * 0.75,
            cy: 235.0 * 0.75,
            width: 480,
            height: 360,
            near: 0.1,
            far: 10.0,
            camera_from_world: glam::Affine3A::IDENTITY,
        };
        let z = ImageZoom { zoom: 5.0, centre: Vec2::new(410.0, 150.0) };
        let zoomed = z.camera(base, PHOTO);
        let p = glam::Vec3::new(0.12, -0.05, 1.3);
        // The photo pixel of p through the bundle camera, then the view mapping.
        let photo_px = Vec2::new(500.0 * p.x / p.z + 330.0, 510.0 * p.y / p.z + 235.0);
        let want = z.screen_from_image(rect(), PHOTO, photo_px) - rect().min;
        let got = zoomed.pixel_from_world(p).unwrap();
        assert!((got - Vec2::new(want.x, want.y)).length() < 1e-2, "{got} vs {want:?}");
        // The photo window spans what the target shows: its left edge is the photo pixel at
        // the view's left edge.
        let [u0, v0, u1, v1] = z.photo_window(PHOTO);
        let left = z.image_from_screen(rect(), PHOTO, rect().min);
        assert!((u0 * PHOTO.x - left.x).abs() < 1e-3 && (v0 * PHOTO.y - left.y).abs() < 1e-3);
        assert!(((u1 - u0) - 0.2).abs() < 1e-6 && ((v1 - v0) - 0.2).abs() < 1e-6);
    }

    #[test]
    fn the_bounding_box_skips_points_that_are_not_finite() {
        let b = bounding_box([Vec2::new(3.0, 9.0), Vec2::NAN, Vec2::new(-1.0, 4.0)]);
        assert_eq!(b, Some((Vec2::new(-1.0, 4.0), Vec2::new(3.0, 9.0))));
        assert_eq!(bounding_box([Vec2::NAN]), None);
    }
}
