//! The 3D view's joint tools on the app: a click picks a finger joint of the shown pose (the
//! finger tools' selection), a press on a ring of the selected joint's gizmo starts a drag that
//! bends it (one undo step per drag, re-run on the worker as the sliders' edits are), and the
//! markers and rings are painted over the view with the camera it was drawn with.

use glam::{Vec2, Vec3};

use super::EditorApp;
use super::edits::Gesture;
use super::fingers::{self, FingerSelection};
use super::gizmo::{self, Handle, JointId, Ring};
use super::view_cache::{Drawn, View, ViewSlot};
use crate::body::PosedSkeleton;
use crate::pipeline::StageId;

/// How near a click must be to a joint's projection to pick it, points.
pub const PICK_RADIUS_PT: f32 = 12.0;
/// How near a press must be to a ring's outline to grab it, points.
pub const GRAB_TOLERANCE_PT: f32 = 6.0;

/// A gizmo ring being dragged: what it turns, where it was grabbed, the finger as it was.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GizmoDrag {
    pub joint: JointId,
    pub handle: Handle,
    /// The press, points.
    pub press: egui::Pos2,
    /// The grabbed ring point's screen speed, points per radian.
    pub tangent: Vec2,
    /// The finger's rotations (edited or hand assembly's) when the drag started.
    pub start: [Vec3; 3],
    /// The angle the handle sets when the drag started, radians.
    pub start_value: f64,
}

/// A point (points) of a view as a pixel of its target.
fn to_px(drawn: &Drawn, pos: egui::Pos2) -> Vec2 {
    let v = (pos - drawn.rect.min) * drawn.pixels_per_point;
    Vec2::new(v.x, v.y)
}

/// A pixel of a view's target as a point of the window.
fn to_pos(drawn: &Drawn, px: Vec2) -> egui::Pos2 {
    drawn.rect.min + egui::vec2(px.x, px.y) / drawn.pixels_per_point
}

impl EditorApp {
    /// The finger joint selected in the 3D view, while the finger tools have its finger selected.
    pub fn selected_joint(&self) -> Option<JointId> {
        let joint = self.picked_joint?;
        let sel = self.finger_selection?;
        (sel.side == joint.side && sel.finger == Some(joint.finger)).then_some(joint)
    }

    /// Selects `joint` (its hand and finger in the finger tools), or no joint.
    pub fn select_joint(&mut self, joint: Option<JointId>) {
        self.picked_joint = joint;
        if let Some(j) = joint {
            self.finger_selection = Some(FingerSelection { side: j.side, finger: Some(j.finger) });
        }
    }

    /// The skeleton of the pose the views show (the shown stage's), once hands are assembled
    /// (before, the views show the bundle's body, which the finger tools do not edit).
    fn shown_skeleton(&self) -> Option<PosedSkeleton> {
        let scene = self.scene.as_ref()?;
        self.run.hands.as_ref()?;
        let stage = self.views.state(self.selected_stage).map_or(self.selected_stage, |s| s.stage);
        if stage < StageId::Hands {
            return None;
        }
        Some(scene.model.forward(&self.run.body_pose_after(stage, &scene.bundle, &scene.model)))
    }

    /// The assembled hands' sides.
    fn hand_sides(&self) -> Vec<crate::body::Side> {
        self.run.hands.as_ref().map_or_else(Vec::new, |h| h.hands.iter().map(|h| h.side).collect())
    }

    /// Whether the 3D view draws the hands (the joint tools work on what is seen).
    fn orbit_shows_hands(&self) -> bool {
        self.orbit_layers.hands || self.orbit_layers.body
    }

    /// The finger joint under `pos` (points) in the 3D view as painted in this frame.
    fn joint_at(&self, skel: &PosedSkeleton, drawn: &Drawn, pos: egui::Pos2) -> Option<JointId> {
        let scene = self.scene.as_ref()?;
        let state = self.views.state(self.selected_stage)?;
        let l = &self.orbit_layers;
        let mut occluders = Vec::new();
        if l.body {
            occluders.extend(state.body.as_ref());
        } else if l.hands {
            occluders.extend(state.hand_regions.iter().map(|(_, mesh, _)| mesh));
        }
        if l.object {
            occluders.extend(state.object.as_ref());
        }
        let joints = gizmo::finger_joints(&scene.model, skel, &self.hand_sides());
        let radius = PICK_RADIUS_PT * drawn.pixels_per_point;
        gizmo::pick_joint(&drawn.camera, &joints, to_px(drawn, pos), radius, &occluders)
    }

    /// The selected joint's gizmo rings in the 3D view as painted in this frame.
    fn selected_rings(&self, skel: &PosedSkeleton, drawn: &Drawn) -> Option<(JointId, Vec<Ring>)> {
        let joint = self.selected_joint()?;
        let scene = self.scene.as_ref()?;
        let limits = self.hand_limits(joint.side)?;
        let limit = fingers::finger_limits(limits, joint.finger)[usize::from(joint.level) - 1];
        let radius = gizmo::RING_RADIUS_PT * drawn.pixels_per_point;
        Some((joint, gizmo::joint_rings(&scene.model, skel, joint, limit, &drawn.camera, radius)))
    }

    /// A click in the 3D view at `pos` (points): picks the finger joint there, else the contact
    /// pair line.
    pub fn click_orbit(&mut self, pos: egui::Pos2) {
        let Some(drawn) = self.views.drawn(View::Orbit) else { return };
        if self.orbit_shows_hands()
            && let Some(skel) = self.shown_skeleton()
            && let Some(joint) = self.joint_at(&skel, &drawn, pos)
        {
            self.select_joint(Some(joint));
            self.reveal_finger_tools = true;
            self.status = format!("selected {}", joint.label());
            return;
        }
        self.selected_pair = self.views.pick_pair(&drawn, pos);
    }

    /// A drag in the 3D view starts at `press` (points): on a ring of the selected joint's
    /// gizmo it bends the joint (until [`Self::end_orbit_drag`]), else it orbits.
    pub fn begin_orbit_drag(&mut self, press: egui::Pos2) {
        self.gizmo_drag = None;
        let (Some(drawn), Some(skel)) = (self.views.drawn(View::Orbit), self.shown_skeleton()) else {
            return;
        };
        if !self.orbit_shows_hands() {
            return;
        }
        let Some((joint, rings)) = self.selected_rings(&skel, &drawn) else { return };
        let tolerance = GRAB_TOLERANCE_PT * drawn.pixels_per_point;
        let Some(grab) = gizmo::grab_ring(&drawn.camera, &rings, to_px(&drawn, press), tolerance) else {
            return;
        };
        let (Some(scene), Some(hands), Some(limits)) =
            (&self.scene, &self.run.hands, self.hand_limits(joint.side))
        else {
            return;
        };
        let l = fingers::finger_limits(limits, joint.finger);
        let edit = self.history.current();
        let start =
            fingers::current_rotations(&edit.hands, &scene.model, &hands.pose, joint.side, joint.finger);
        let angles = fingers::joint_angles(&l, &start);
        let start_value = match grab.handle {
            Handle::Flexion => angles[usize::from(joint.level) - 1].x,
            Handle::Spread => angles[0].y,
        };
        self.end_gesture();
        self.gizmo_drag = Some(GizmoDrag {
            joint,
            handle: grab.handle,
            press,
            tangent: grab.tangent_px / drawn.pixels_per_point,
            start,
            start_value,
        });
    }

    /// Whether a drag of the 3D view is bending a joint (then it does not orbit).
    pub fn gizmo_dragging(&self) -> bool {
        self.gizmo_drag.is_some()
    }

    /// The gizmo drag's pointer is at `pointer` (points): the joint's angle is the one at the
    /// press turned by the drag along the grabbed ring, clamped to the limits unless past them.
    pub fn drag_gizmo(&mut self, pointer: egui::Pos2) {
        let Some(drag) = self.gizmo_drag else { return };
        let Some(limits) = self.hand_limits(drag.joint.side) else { return };
        let l = fingers::finger_limits(limits, drag.joint.finger);
        let d = pointer - drag.press;
        let value = drag.start_value + gizmo::drag_angle(Vec2::new(d.x, d.y), drag.tangent);
        let clamp = !self.past_limits;
        let rotations = match drag.handle {
            Handle::Flexion => {
                fingers::with_flexion(&l, &drag.start, usize::from(drag.joint.level) - 1, value, clamp)
            }
            Handle::Spread => fingers::with_spread(&l, &drag.start, value, clamp),
        };
        self.set_finger_rotations(drag.joint.side, drag.joint.finger, Some(rotations), Gesture::FingerGizmo);
    }

    /// The 3D view's drag ended: a gizmo drag's edit is one undo step.
    pub fn end_orbit_drag(&mut self) {
        if self.gizmo_drag.take().is_some() {
            self.end_gesture();
        }
    }

    /// Where `joint` of the shown pose is in the 3D view as painted last (points), for tests
    /// and scripts.
    pub fn joint_in_orbit_view(&self, joint: JointId) -> Option<egui::Pos2> {
        let drawn = self.views.drawn(View::Orbit)?;
        let scene = self.scene.as_ref()?;
        let skel = self.shown_skeleton()?;
        let p = skel.joint_position(scene.model.hand_joint(joint.side, joint.finger, joint.level));
        Some(to_pos(&drawn, drawn.camera.pixel_from_world(p)?))
    }

    /// A point on the selected joint's `handle` ring in the 3D view as painted last (points),
    /// where it moves fastest on screen, and its screen speed there (points per radian).
    pub fn gizmo_handle_in_orbit_view(&self, handle: Handle) -> Option<(egui::Pos2, Vec2)> {
        let drawn = self.views.drawn(View::Orbit)?;
        let skel = self.shown_skeleton()?;
        let (_, rings) = self.selected_rings(&skel, &drawn)?;
        let ring = rings.iter().find(|r| r.handle == handle)?;
        let n = gizmo::RING_SEGMENTS;
        (0..n)
            .filter_map(|k| {
                let phi = std::f32::consts::TAU * k as f32 / n as f32;
                let at = drawn.camera.pixel_from_world(ring.point(phi))?;
                Some((at, ring.screen_tangent(&drawn.camera, phi)?))
            })
            .max_by(|a, b| a.1.length().total_cmp(&b.1.length()))
            .map(|(at, t)| (to_pos(&drawn, at), t / drawn.pixels_per_point))
    }

    /// Paints the hovered and selected joints and the selected joint's gizmo over the 3D view.
    pub(super) fn paint_joint_tools(&self, slot: &ViewSlot) {
        let Some(drawn) = self.views.drawn(View::Orbit) else { return };
        if !self.orbit_shows_hands() {
            return;
        }
        let Some(skel) = self.shown_skeleton() else { return };
        let Some(scene) = self.scene.as_ref() else { return };
        let painter = slot.painter.with_clip_rect(slot.rect);
        let hover = painter.ctx().pointer_hover_pos().filter(|p| slot.rect.contains(*p));
        let camera = &drawn.camera;
        let at = |p: Vec3| camera.pixel_from_world(p).map(|px| to_pos(&drawn, px));
        let joint_pos = |j: JointId| skel.joint_position(scene.model.hand_joint(j.side, j.finger, j.level));
        let edge = egui::Color32::from_black_alpha(150);
        let outline = egui::Stroke::new(4.0, edge);

        let rings = self.selected_rings(&skel, &drawn);
        let dragging = self.gizmo_drag.map(|d| d.handle);
        let hovered_ring = match (dragging, hover, &rings) {
            (None, Some(h), Some((_, rings))) => {
                let tolerance = GRAB_TOLERANCE_PT * drawn.pixels_per_point;
                gizmo::grab_ring(camera, rings, to_px(&drawn, h), tolerance).map(|g| g.handle)
            }
            _ => dragging,
        };
        if let Some((joint, rings)) = &rings {
            for ring in rings {
                let colour = match ring.handle {
                    Handle::Flexion => egui::Color32::from_rgb(240, 110, 60),
                    Handle::Spread => egui::Color32::from_rgb(80, 170, 255),
                };
                let width = if hovered_ring == Some(ring.handle) { 3.5 } else { 2.0 };
                let points: Vec<Option<egui::Pos2>> = ring
                    .screen_points(camera, gizmo::RING_SEGMENTS)
                    .into_iter()
                    .map(|p| p.map(|px| to_pos(&drawn, px)))
                    .collect();
                // Closed, and broken where a point is behind the camera; a dark edge under it
                // keeps it readable over the skin and the pair lines.
                let n = points.len();
                let mut runs = vec![Vec::new()];
                for k in 0..=n {
                    match points[k % n] {
                        Some(p) => runs.last_mut().expect("never empty").push(p),
                        None => runs.push(Vec::new()),
                    }
                }
                for run in runs.into_iter().filter(|r| r.len() > 1) {
                    painter.add(egui::Shape::line(run.clone(), egui::Stroke::new(width + 2.0, edge)));
                    painter.add(egui::Shape::line(run, egui::Stroke::new(width, colour)));
                }
            }
            if let Some(p) = at(joint_pos(*joint)) {
                painter.circle_stroke(p, 7.0, outline);
                painter.circle_stroke(p, 7.0, egui::Stroke::new(2.0, egui::Color32::WHITE));
                painter.circle_filled(p, 2.5, egui::Color32::WHITE);
                let text = self.joint_readout(*joint, dragging.or(hovered_ring));
                let font = egui::FontId::proportional(12.0);
                let galley = painter.layout_no_wrap(text, font, egui::Color32::WHITE);
                // Centred above the rings, kept inside the view.
                let above = gizmo::SPREAD_RING_SCALE * gizmo::RING_RADIUS_PT + 8.0 + galley.size().y;
                let mut anchor = p - egui::vec2(0.5 * galley.size().x, above);
                let inside = slot.rect.shrink(4.0);
                anchor.x = anchor.x.min(inside.right() - galley.size().x).max(inside.left());
                anchor.y = anchor.y.min(inside.bottom() - galley.size().y).max(inside.top());
                let bg = egui::Rect::from_min_size(anchor, galley.size()).expand(3.0);
                painter.rect_filled(bg, 3.0, egui::Color32::from_black_alpha(170));
                painter.galley(anchor, galley, egui::Color32::WHITE);
            }
        }
        if dragging.is_none()
            && hovered_ring.is_none()
            && let Some(h) = hover
            && let Some(joint) = self.joint_at(&skel, &drawn, h)
            && Some(joint) != self.selected_joint()
            && let Some(p) = at(joint_pos(joint))
        {
            painter.circle_stroke(p, 6.0, outline);
            painter.circle_stroke(p, 6.0, egui::Stroke::new(2.0, egui::Color32::from_rgb(255, 220, 80)));
        }
    }

    /// The selected joint's name and its edited angles (degrees), the handle's first.
    fn joint_readout(&self, joint: JointId, handle: Option<Handle>) -> String {
        let (Some(scene), Some(hands), Some(limits)) =
            (&self.scene, &self.run.hands, self.hand_limits(joint.side))
        else {
            return joint.label();
        };
        let l = fingers::finger_limits(limits, joint.finger);
        let edit = self.history.current();
        let now =
            fingers::current_rotations(&edit.hands, &scene.model, &hands.pose, joint.side, joint.finger);
        let angles = fingers::joint_angles(&l, &now);
        let flexion = format!("flexion {:.1}°", angles[usize::from(joint.level) - 1].x.to_degrees());
        if joint.level != 1 {
            return format!("{}: {flexion}", joint.label());
        }
        let spread = format!("spread {:.1}°", angles[0].y.to_degrees());
        match handle {
            Some(Handle::Spread) => format!("{}: {spread}, {flexion}", joint.label()),
            _ => format!("{}: {flexion}, {spread}", joint.label()),
        }
    }
}
