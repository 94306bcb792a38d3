//! What the user asked for in a frame, as [`Action`]s: the panels read the app and push them
//! while they are laid out, the keyboard shortcuts are read into them before, and
//! [`EditorApp::apply`] carries them out in order, so no panel changes the app mid-layout.
//!
//! An action that depends on state another action of the same frame may change says so rather
//! than carrying a value read during layout: [`Action::NextStage`] steps from the stage selected
//! when it is applied, [`Action::DragObject`] uses the drag mode set by an
//! [`Action::SetDragMode`] of the same drag, [`Action::PickPair`], [`Action::ClickOrbit`],
//! [`Action::BeginOrbitDrag`] and [`Action::PanOrbit`] use the camera the view was painted with in
//! this frame.

use glam::{Vec2, Vec3};

use super::fingers::FingerSelection;
use super::gizmo::JointId;
use crate::body::{Finger, Side};

use super::edits::Gesture;
use super::view_cache::View;
use super::viewport::OrbitControl;
use super::{DragMode, EditorApp};
use crate::pipeline::StageId;
use crate::scene_view as sv;

/// One thing the user asked for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    /// "Open bundle…": a folder dialog.
    OpenDialog,
    SaveEdits,
    /// A file dialog, then the export.
    Export(Export),
    RunAll,
    /// "Run to here".
    RunTo(StageId),
    /// "Re-run from here".
    RerunFrom(StageId),
    /// Sets N (`None`: the seating search decides) as part of a gesture.
    SetSeatN(Option<f64>, Gesture),
    /// How the object drag that starts moves the object.
    SetDragMode(DragMode),
    /// Moves the object by an image-view drag of this many photo pixels.
    DragObject(Vec2),
    /// A drag or slider gesture ended: the next change is a new undo step.
    EndGesture,
    Undo,
    Redo,
    ResetEdits,
    SelectStage(StageId),
    /// A/B: back to the stage selected before the current one (again: forth).
    SwapStages,
    PreviousStage,
    NextStage,
    SelectPair(Option<usize>),
    /// A click on a view at this position (points): selects the pair line under it, if any.
    PickPair(View, egui::Pos2),
    /// Shows the warnings of this stage in the stage list (`None`: of none).
    ExpandWarnings(Option<StageId>),
    SetLayers(View, sv::Layers),
    /// The 3D view frames the hands and the object (else the whole body).
    SetFocusHands(bool),
    /// Orbits the 3D view by a drag of this many points (not while the drag bends a joint).
    RotateOrbit(egui::Vec2),
    /// A click on the 3D view at this position (points): selects the finger joint under it, else
    /// the pair line under it.
    ClickOrbit(egui::Pos2),
    /// A primary drag of the 3D view starts, pressed here (points): on a ring of the selected
    /// joint's gizmo it bends the joint instead of orbiting.
    BeginOrbitDrag(egui::Pos2),
    /// The 3D view's drag has its pointer here (points): bends the joint of a gizmo drag.
    DragGizmo(egui::Pos2),
    /// The 3D view's primary drag ended.
    EndOrbitDrag,
    /// Pans the 3D view by a drag of this many points.
    PanOrbit(egui::Vec2),
    /// Zooms the 3D view by this scroll.
    ZoomOrbit(f32),
    /// Back to the default 3D view, keeping the close-up setting or not.
    ResetOrbit {
        keep_focus_hands: bool,
    },
    /// Zooms the image view by this factor about this point (points).
    ZoomImage(egui::Pos2, f32),
    /// Pans the image view by a drag of this many points.
    PanImage(egui::Vec2),
    /// The image view shows the whole photo.
    ResetImageZoom,
    /// The image view frames the hands (`true`) or the object.
    FrameInImage {
        hands: bool,
    },
    ShowHelp(bool),
    ToggleHelp,
    /// What the finger tools act on (`None`: nothing).
    SelectFingers(Option<FingerSelection>),
    /// Selects a finger joint (its hand and finger in the finger tools), or no joint.
    SelectJoint(Option<JointId>),
    /// The finger tools were opened for a joint picked in the 3D view.
    FingerToolsRevealed,
    /// The per-finger table is open: measure its contact columns (on a thread).
    MeasureFingerContacts,
    /// A finger's rotations (`None`: back to hand assembly's) as part of a gesture.
    SetFingerRotations {
        side: Side,
        finger: Finger,
        rotations: Option<[Vec3; 3]>,
        gesture: Gesture,
    },
    SetFingerLocked(Side, Finger, bool),
    /// Locks or unlocks a hand's fingers and wrist.
    SetHandLocked(Side, bool),
    /// The finger sliders go past the joint limits.
    SetPastLimits(bool),
    /// Closes the selected fingers onto the object.
    CloseFingers,
    /// Opens the selected fingers back to the input pose.
    OpenFingers,
}

/// What to export.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Export {
    /// The skinned glTF scene with these keyframes.
    Glb(crate::io::gltf_scene::Keyframes),
    Obj,
    /// What one view shows.
    Png(View),
}

impl EditorApp {
    /// Carries out `action`.
    pub fn apply(&mut self, action: Action) {
        match action {
            Action::OpenDialog => self.open_dialog(),
            Action::SaveEdits => {
                if let Err(e) = self.save_edits() {
                    self.status = format!("cannot save: {e:#}");
                }
            }
            Action::Export(what) => self.export_dialog(what),
            Action::RunAll => self.run_all(),
            Action::RunTo(stage) => self.run_to(stage),
            Action::RerunFrom(stage) => self.rerun_from(stage),
            Action::SetSeatN(n, gesture) => self.set_seat_n(n, gesture),
            Action::SetDragMode(mode) => self.drag_mode = mode,
            Action::DragObject(delta_px) => self.drag_object(self.drag_mode, delta_px),
            Action::EndGesture => self.end_gesture(),
            Action::Undo => self.undo(),
            Action::Redo => self.redo(),
            Action::ResetEdits => self.reset_edits(),
            Action::SelectStage(stage) => {
                if stage != self.selected_stage {
                    self.ab_stage = self.selected_stage;
                }
                self.selected_stage = stage;
            }
            Action::SwapStages => std::mem::swap(&mut self.selected_stage, &mut self.ab_stage),
            Action::PreviousStage => {
                let i = self.selected_stage.index();
                if i > 0 {
                    self.selected_stage = StageId::ALL[i - 1];
                }
            }
            Action::NextStage => {
                let i = self.selected_stage.index();
                if i + 1 < StageId::ALL.len() {
                    self.selected_stage = StageId::ALL[i + 1];
                }
            }
            Action::SelectPair(pair) => self.selected_pair = pair,
            Action::PickPair(view, pos) => {
                if let Some(drawn) = self.views.drawn(view) {
                    self.selected_pair = self.views.pick_pair(&drawn, pos);
                }
            }
            Action::ExpandWarnings(stage) => self.expanded_warnings = stage,
            Action::SetLayers(View::Image, layers) => self.image_layers = layers,
            Action::SetLayers(View::Orbit, layers) => self.orbit_layers = layers,
            Action::SetFocusHands(on) => self.orbit.focus_hands = on,
            Action::RotateOrbit(delta) => {
                if !self.gizmo_dragging() {
                    self.orbit.rotate(delta);
                }
            }
            Action::ClickOrbit(pos) => self.click_orbit(pos),
            Action::BeginOrbitDrag(press) => self.begin_orbit_drag(press),
            Action::DragGizmo(pointer) => self.drag_gizmo(pointer),
            Action::EndOrbitDrag => self.end_orbit_drag(),
            Action::PanOrbit(delta) => {
                if let Some(drawn) = self.views.drawn(View::Orbit) {
                    let camera = &drawn.camera;
                    let focus = self.object_centre().unwrap_or(glam::Vec3::new(0.0, 0.0, 1.0));
                    let depth = camera.camera_from_world.transform_point3(focus).z.max(0.05);
                    self.orbit.pan_by(delta, depth * drawn.pixels_per_point / camera.fy);
                }
            }
            Action::ZoomOrbit(scroll) => self.orbit.zoom(scroll),
            Action::ResetOrbit { keep_focus_hands } => {
                let focus_hands = if keep_focus_hands {
                    self.orbit.focus_hands
                } else {
                    OrbitControl::default().focus_hands
                };
                self.orbit = OrbitControl { focus_hands, ..OrbitControl::default() };
            }
            Action::ZoomImage(pos, factor) => self.zoom_image(pos, factor),
            Action::PanImage(delta) => self.pan_image(delta),
            Action::ResetImageZoom => self.reset_image_zoom(),
            Action::FrameInImage { hands } => self.frame_in_image(hands),
            Action::ShowHelp(show) => self.show_help = show,
            Action::ToggleHelp => self.show_help = !self.show_help,
            Action::SelectFingers(selection) => {
                if selection != self.finger_selection {
                    self.select_joint(None);
                }
                self.finger_selection = selection;
            }
            Action::SelectJoint(joint) => self.select_joint(joint),
            Action::FingerToolsRevealed => self.reveal_finger_tools = false,
            Action::MeasureFingerContacts => self.measure_finger_contacts(),
            Action::SetFingerRotations { side, finger, rotations, gesture } => {
                self.set_finger_rotations(side, finger, rotations, gesture);
            }
            Action::SetFingerLocked(side, finger, locked) => self.set_finger_locked(side, finger, locked),
            Action::SetHandLocked(side, locked) => self.set_hand_locked(side, locked),
            Action::SetPastLimits(on) => self.past_limits = on,
            Action::CloseFingers => self.close_selected_fingers(),
            Action::OpenFingers => self.open_selected_fingers(),
        }
    }
}

/// The keyboard shortcuts pressed in this frame (none while a text field has the keyboard); see
/// [`super::panels::SHORTCUTS`].
pub fn shortcuts(ctx: &egui::Context) -> Vec<Action> {
    let mut actions = Vec::new();
    if ctx.egui_wants_keyboard_input() {
        return actions;
    }
    use egui::{Key, KeyboardShortcut, Modifiers};
    let redo_shift = KeyboardShortcut::new(Modifiers::COMMAND | Modifiers::SHIFT, Key::Z);
    let redo_y = KeyboardShortcut::new(Modifiers::COMMAND, Key::Y);
    let undo = KeyboardShortcut::new(Modifiers::COMMAND, Key::Z);
    let save = KeyboardShortcut::new(Modifiers::COMMAND, Key::S);
    let open = KeyboardShortcut::new(Modifiers::COMMAND, Key::O);
    let reset_edits = KeyboardShortcut::new(Modifiers::COMMAND, Key::Backspace);
    // Longest combination first: Ctrl+Shift+Z must not also count as Ctrl+Z.
    let consumed = |shortcut: &KeyboardShortcut| ctx.input_mut(|i| i.consume_shortcut(shortcut));
    if consumed(&redo_shift) || consumed(&redo_y) {
        actions.push(Action::Redo);
    }
    for (shortcut, action) in [
        (undo, Action::Undo),
        (save, Action::SaveEdits),
        (open, Action::OpenDialog),
        (reset_edits, Action::ResetEdits),
    ] {
        if consumed(&shortcut) {
            actions.push(action);
        }
    }
    let pressed = |key: Key| ctx.input(|i| i.modifiers.is_none() && i.key_pressed(key));
    if pressed(Key::R) {
        actions.push(Action::ResetOrbit { keep_focus_hands: false });
    }
    if pressed(Key::F1) {
        actions.push(Action::ToggleHelp);
    }
    if pressed(Key::H) {
        actions.push(Action::FrameInImage { hands: true });
    }
    if pressed(Key::O) {
        actions.push(Action::FrameInImage { hands: false });
    }
    if pressed(Key::Space) {
        actions.push(Action::RunAll);
    }
    if pressed(Key::B) {
        actions.push(Action::SwapStages);
    }
    let digits = [
        Key::Num1,
        Key::Num2,
        Key::Num3,
        Key::Num4,
        Key::Num5,
        Key::Num6,
        Key::Num7,
        Key::Num8,
        Key::Num9,
        Key::Num0,
        Key::Minus,
    ];
    for (key, stage) in digits.into_iter().zip(StageId::ALL) {
        if pressed(key) {
            actions.push(Action::SelectStage(stage));
        }
    }
    if pressed(Key::ArrowDown) {
        actions.push(Action::NextStage);
    }
    if pressed(Key::ArrowUp) {
        actions.push(Action::PreviousStage);
    }
    actions
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shortcut actions of one frame whose input is `events`, with `modifiers` held.
    fn shortcuts_of(mut events: Vec<egui::Event>, modifiers: egui::Modifiers) -> Vec<Action> {
        let ctx = egui::Context::default();
        let mut actions = Vec::new();
        events.insert(0, egui::Event::ModifiersChanged(modifiers));
        let input = egui::RawInput { events, ..Default::default() };
        let mut output = ctx.run_ui(input, |ui| actions = shortcuts(ui.ctx()));
        // Nothing paints the frame (egui insists its font texture is taken care of).
        output.textures_delta.clear();
        actions
    }

    fn press(key: egui::Key, modifiers: egui::Modifiers) -> Vec<Action> {
        let event = egui::Event::Key { key, physical_key: None, pressed: true, repeat: false, modifiers };
        shortcuts_of(vec![event], modifiers)
    }

    #[test]
    fn undo_and_redo_shortcuts_do_not_overlap() {
        use egui::{Key, Modifiers};
        assert_eq!(press(Key::Z, Modifiers::COMMAND), [Action::Undo]);
        assert_eq!(press(Key::Z, Modifiers::COMMAND | Modifiers::SHIFT), [Action::Redo]);
        assert_eq!(press(Key::Y, Modifiers::COMMAND), [Action::Redo]);
        assert_eq!(press(Key::S, Modifiers::COMMAND), [Action::SaveEdits]);
        assert_eq!(press(Key::Backspace, Modifiers::COMMAND), [Action::ResetEdits]);
    }

    #[test]
    fn plain_keys_select_stages_and_toggle_help() {
        use egui::{Key, Modifiers};
        assert_eq!(press(Key::Num1, Modifiers::NONE), [Action::SelectStage(StageId::ALL[0])]);
        assert_eq!(press(Key::Num0, Modifiers::NONE), [Action::SelectStage(StageId::ALL[9])]);
        assert_eq!(press(Key::Minus, Modifiers::NONE), [Action::SelectStage(StageId::Metrics)]);
        assert_eq!(press(Key::ArrowDown, Modifiers::NONE), [Action::NextStage]);
        assert_eq!(press(Key::ArrowUp, Modifiers::NONE), [Action::PreviousStage]);
        assert_eq!(press(Key::F1, Modifiers::NONE), [Action::ToggleHelp]);
        assert_eq!(press(Key::H, Modifiers::NONE), [Action::FrameInImage { hands: true }]);
        assert_eq!(press(Key::O, Modifiers::NONE), [Action::FrameInImage { hands: false }]);
        // Ctrl+O opens a bundle and frames nothing.
        assert_eq!(press(Key::O, Modifiers::COMMAND), [Action::OpenDialog]);
        assert_eq!(press(Key::Space, Modifiers::NONE), [Action::RunAll]);
        assert_eq!(press(Key::B, Modifiers::NONE), [Action::SwapStages]);
        assert_eq!(press(Key::R, Modifiers::NONE), [Action::ResetOrbit { keep_focus_hands: false }]);
        // A held modifier makes them no shortcut.
        assert_eq!(press(Key::Num1, Modifiers::SHIFT), []);
        assert_eq!(shortcuts_of(Vec::new(), Modifiers::NONE), []);
    }
}
