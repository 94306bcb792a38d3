//! The animated-scene editor's timeline: a strip over the animation's frames with the keys of
//! the hands and the prop as ticks, the fixed and the prop-edited frames marked, and the current
//! frame; a click or a drag on it scrubs.

/// What the strip shows.
#[derive(Clone, Copy, Debug)]
pub struct Timeline<'a> {
    pub first: i64,
    pub last: i64,
    pub frame: i64,
    /// Frames holding a key on the hands' joints or the prop.
    pub keys: &'a [i64],
    /// Frames the fix runs on.
    pub fixed: &'a [i64],
    /// Frames where the prop was moved.
    pub edited: &'a [i64],
}

/// Tick colours.
const KEY_COLOUR: egui::Color32 = egui::Color32::from_rgb(230, 190, 60);
const FIXED_COLOUR: egui::Color32 = egui::Color32::from_rgb(80, 200, 110);
const EDITED_COLOUR: egui::Color32 = egui::Color32::from_rgb(90, 150, 240);
const CURRENT_COLOUR: egui::Color32 = egui::Color32::from_rgb(235, 80, 70);

/// The frame under `x` on a strip from `left` to `right` over `first..=last` (nearest, clamped).
pub fn frame_at(x: f32, left: f32, right: f32, first: i64, last: i64) -> i64 {
    if last <= first || right <= left {
        return first;
    }
    let s = ((x - left) / (right - left)).clamp(0.0, 1.0);
    first + (s * (last - first) as f32).round() as i64
}

/// Where frame `frame` sits on the strip (the inverse of [`frame_at`] at frames).
pub fn x_of(frame: i64, left: f32, right: f32, first: i64, last: i64) -> f32 {
    if last <= first {
        return 0.5 * (left + right);
    }
    left + (right - left) * (frame - first) as f32 / (last - first) as f32
}

impl Timeline<'_> {
    /// Draws the strip on the full width of `ui`; returns the frame scrubbed to, if any.
    pub fn show(&self, ui: &mut egui::Ui) -> Option<i64> {
        let size = egui::vec2(ui.available_width().max(60.0), 34.0);
        let (rect, response) = ui.allocate_exact_size(size, egui::Sense::click_and_drag());
        let keys = self.keys.iter().map(i64::to_string).collect::<Vec<_>>().join(", ");
        let label = format!("timeline: frames {} to {}, keys at {keys}", self.first, self.last);
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, &label));
        let inner = rect.shrink2(egui::vec2(8.0, 4.0));
        let (left, right) = (inner.left(), inner.right());
        let x = |f: i64| x_of(f, left, right, self.first, self.last);
        let painter = ui.painter_at(rect);
        let visuals = ui.visuals();
        painter.rect_filled(rect, 3.0, visuals.extreme_bg_color);
        painter.line_segment(
            [egui::pos2(left, inner.center().y), egui::pos2(right, inner.center().y)],
            visuals.widgets.noninteractive.fg_stroke,
        );
        // A faint tick per frame when they are far enough apart.
        let spacing = (right - left) / (self.last - self.first).max(1) as f32;
        if spacing >= 4.0 {
            for f in self.first..=self.last {
                let px = x(f);
                painter.line_segment(
                    [egui::pos2(px, inner.center().y - 3.0), egui::pos2(px, inner.center().y + 3.0)],
                    visuals.widgets.noninteractive.bg_stroke,
                );
            }
        }
        for &f in self.edited {
            painter.rect_filled(
                egui::Rect::from_center_size(egui::pos2(x(f), inner.bottom() - 2.0), egui::vec2(8.0, 4.0)),
                1.0,
                EDITED_COLOUR,
            );
        }
        for &f in self.fixed {
            painter.rect_filled(
                egui::Rect::from_center_size(egui::pos2(x(f), inner.top() + 2.0), egui::vec2(8.0, 4.0)),
                1.0,
                FIXED_COLOUR,
            );
        }
        for &f in self.keys {
            let px = x(f);
            painter.line_segment(
                [egui::pos2(px, inner.top() + 5.0), egui::pos2(px, inner.bottom() - 5.0)],
                egui::Stroke::new(2.0, KEY_COLOUR),
            );
        }
        let px = x(self.frame);
        painter
            .line_segment([egui::pos2(px, rect.top()), egui::pos2(px, rect.bottom())], (2.0, CURRENT_COLOUR));
        let pointer =
            if response.dragged() || response.clicked() { response.interact_pointer_pos() } else { None };
        pointer.map(|p| frame_at(p.x, left, right, self.first, self.last)).filter(|&f| f != self.frame)
    }
}

/// The colours of the strip's marks, for the legend: (keys, fixed, prop moved, current).
pub fn legend_colours() -> [egui::Color32; 4] {
    [KEY_COLOUR, FIXED_COLOUR, EDITED_COLOUR, CURRENT_COLOUR]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_positions_are_inverse_at_frames() {
        for f in 3..=40 {
            let x = x_of(f, 10.0, 410.0, 3, 40);
            assert_eq!(frame_at(x, 10.0, 410.0, 3, 40), f);
            // Half a frame's width either side still names it.
            let half = 0.49 * 400.0 / 37.0;
            assert_eq!(frame_at(x + half, 10.0, 410.0, 3, 40), f);
            assert_eq!(frame_at(x - half, 10.0, 410.0, 3, 40), f);
        }
        assert_eq!(frame_at(-100.0, 10.0, 410.0, 3, 40), 3);
        assert_eq!(frame_at(1e4, 10.0, 410.0, 3, 40), 40);
        // One frame: every x is it.
        assert_eq!(frame_at(200.0, 10.0, 410.0, 7, 7), 7);
    }
}
