//! The editor's panels: menu bar, stage list (left), edit / metrics / loss / pairs (right), the
//! two views (centre), the status bar and the help window.
//!
//! Layout only reads the app (`&EditorApp`): what the user asks for is pushed as an [`Action`]
//! for the app to apply once every panel is laid out, and the views are left as [`ViewSlot`]s
//! for the app to paint (see [`super::view_cache`]). Within a frame the panels show the state
//! the frame began with; the app repaints after applying actions.

use glam::Vec2;

use super::actions::{Action, Export};
use super::edits::Gesture;
use super::fingers::{self, FingerSelection};
use super::view_cache::{View, ViewSlot};
use super::{DragMode, EditorApp, StageStatus};
use crate::body::{Finger, Side};
use crate::io::gltf_scene::Keyframes;
use crate::pipeline::StageId;

/// Every keyboard shortcut, for the help window.
pub const SHORTCUTS: &[(&str, &str)] = &[
    ("Ctrl+Z", "undo the last edit"),
    ("Ctrl+Shift+Z, Ctrl+Y", "redo"),
    ("Ctrl+Backspace", "reset edits to the stages' output"),
    ("Ctrl+S", "save edits into the bundle (edits.json)"),
    ("Ctrl+O", "open a bundle folder (or drop one on the window)"),
    ("Space", "run all stages"),
    ("1 … 9, 0, -", "select stage 1 … 11"),
    ("Up, Down", "previous, next stage"),
    ("B", "A/B: swap with the previous stage (seat first)"),
    ("R", "reset the 3D view"),
    ("F1", "show or hide this help"),
    ("image view: H", "frame the hands"),
    ("image view: O", "frame the object"),
    ("image view: scroll", "zoom about the pointer"),
    ("image view: right or middle drag", "pan"),
    ("image view: double-click", "the whole photo again"),
    ("image view: drag", "move the object in the image plane"),
    ("image view: Shift+drag", "move the object in depth (up: away)"),
    ("image view: Ctrl+drag", "turn the object about its centre"),
    ("image view: Alt+drag", "turn the object about the viewing ray"),
    ("3D view: drag", "orbit"),
    ("3D view: right or middle drag", "pan"),
    ("3D view: scroll", "zoom"),
    ("3D view: click a joint", "select it (opens the finger tools)"),
    ("3D view: drag its ring", "bend it (flexion, spread)"),
    ("3D view: click a pair line", "select the pair"),
    ("scroll over the N slider", "fine steps of N"),
];

/// What the layout leaves to paint: the panels' fills (when the cheap pipeline paints them) and
/// the views (image, 3D) that were laid out.
pub struct Layout {
    pub fills: Vec<PanelFill>,
    pub views: [Option<ViewSlot>; 2],
}

/// Lays out the whole window, pushing what the user asked for onto `actions`.
pub fn ui(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) -> Layout {
    let side = egui::Frame::side_top_panel(ui.style());
    let central = egui::Frame::central_panel(ui.style());
    // With the GPU views, the panels' fills are painted by their cheap pipeline (see `viewport`):
    // the frames go unfilled and `on_fill` hands their shapes over. (Frames that are only a
    // fill, as the style's panel frames are: a stroke would be painted under it.)
    let plain = |f: &egui::Frame| f.stroke.is_empty() && f.shadow == egui::Shadow::NONE;
    let cheap = app.views.has_gpu() && plain(&side) && plain(&central);
    let unfilled = |frame: egui::Frame| if cheap { frame.fill(egui::Color32::TRANSPARENT) } else { frame };
    let mut fills = Vec::new();
    let r = egui::Panel::top("menu")
        .frame(unfilled(side))
        .show(ui, |ui| on_fill(ui, side, cheap, |ui| menu_bar(app, ui, actions)));
    fills.extend(r.inner);
    let r = egui::Panel::bottom("status")
        .frame(unfilled(side))
        .show(ui, |ui| on_fill(ui, side, cheap, |ui| status_bar(app, ui)));
    fills.extend(r.inner);
    let r = egui::Panel::left("stages")
        .frame(unfilled(side))
        .resizable(false)
        .exact_size(205.0)
        .show(ui, |ui| on_fill(ui, side, cheap, |ui| stage_list(app, ui, actions)));
    fills.extend(r.inner);
    let r = egui::Panel::right("inspector").frame(unfilled(side)).resizable(false).exact_size(250.0).show(
        ui,
        |ui| {
            on_fill(ui, side, cheap, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| inspector(app, ui, actions));
            })
        },
    );
    fills.extend(r.inner);
    let mut slots = [None, None];
    let r = egui::CentralPanel::default()
        .frame(unfilled(central))
        .show(ui, |ui| on_fill(ui, central, cheap, |ui| slots = views(app, ui, actions)));
    fills.extend(r.inner);
    let mut open = app.show_help;
    egui::Window::new("Help").open(&mut open).resizable(false).collapsible(false).show(ui.ctx(), help);
    if open != app.show_help {
        actions.push(Action::ShowHelp(open));
    }
    Layout { fills, views: slots }
}

/// A panel's fill, to be painted at `slot` of `painter`.
pub struct PanelFill {
    pub painter: egui::Painter,
    pub slot: egui::layers::ShapeIdx,
    pub shape: egui::Shape,
}

/// The contents of a panel whose `frame` is shown unfilled when `cheap`: `add` runs in a child of
/// `ui` that records the fill as its background in egui's Ui stack (scroll areas fade into it),
/// and the fill `frame` would have painted comes back, with its place in the paint order (just
/// after the frame's own, before the contents).
fn on_fill(
    ui: &mut egui::Ui,
    frame: egui::Frame,
    cheap: bool,
    add: impl FnOnce(&mut egui::Ui),
) -> Option<PanelFill> {
    if !cheap {
        add(ui);
        return None;
    }
    let slot = ui.painter().add(egui::Shape::Noop);
    let info = egui::UiStackInfo::default().with_frame(egui::Frame::NONE.fill(frame.fill));
    ui.scope_builder(egui::UiBuilder::new().ui_stack_info(info), add);
    // What `Frame::show` paints once the contents are laid out: the frame around `min_rect`.
    let shape = frame.paint(ui.min_rect());
    Some(PanelFill { painter: ui.painter().clone(), slot, shape })
}

fn menu_bar(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    egui::MenuBar::new().ui(ui, |ui| {
        ui.menu_button("File", |ui| {
            if ui.button("Open bundle…").clicked() {
                actions.push(Action::OpenDialog);
            }
            if ui.add_enabled(app.scene.is_some(), egui::Button::new("Save edits")).clicked() {
                actions.push(Action::SaveEdits);
            }
            ui.separator();
            let can_export = app.scene.is_some();
            for (label, what) in [
                ("Export glTF…", Export::Glb(Keyframes::All)),
                ("Export glTF, refined pose only…", Export::Glb(Keyframes::Last)),
                ("Export OBJ…", Export::Obj),
                ("Export 3D view PNG…", Export::Png(View::Orbit)),
                ("Export image view PNG…", Export::Png(View::Image)),
            ] {
                if ui.add_enabled(can_export, egui::Button::new(label)).clicked() {
                    actions.push(Action::Export(what));
                }
            }
        });
        ui.menu_button("Edit", |ui| {
            if ui.add_enabled(app.history.can_undo(), egui::Button::new("Undo")).clicked() {
                actions.push(Action::Undo);
            }
            if ui.add_enabled(app.history.can_redo(), egui::Button::new("Redo")).clicked() {
                actions.push(Action::Redo);
            }
            if ui.button("Reset edits").clicked() {
                actions.push(Action::ResetEdits);
            }
        });
        ui.menu_button("View", |ui| {
            if ui.button("Reset 3D view").clicked() {
                actions.push(Action::ResetOrbit { keep_focus_hands: false });
            }
            ui.separator();
            let enabled = app.scene.is_some();
            for (label, key, action) in [
                ("Image: frame the hands", "H", Action::FrameInImage { hands: true }),
                ("Image: frame the object", "O", Action::FrameInImage { hands: false }),
                ("Image: whole photo", "double-click", Action::ResetImageZoom),
            ] {
                if ui.add_enabled(enabled, egui::Button::new(label).shortcut_text(key)).clicked() {
                    actions.push(action);
                }
            }
            ui.separator();
            egui::global_theme_preference_buttons(ui);
        });
        if ui.button("Help").clicked() {
            actions.push(Action::ToggleHelp);
        }
    });
}

fn status_bar(app: &EditorApp, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        if app.is_busy() {
            ui.add(egui::Spinner::new());
        }
        ui.label(app.status.clone());
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            if let Some(latency) = app.timings.edit_latency_seconds.back()
                && !app.hide_timings
            {
                ui.weak(format!("edit to result {:.0} ms", 1e3 * latency));
            }
            if let Some(seconds) = app.jobs.last_job_seconds()
                && !app.hide_timings
            {
                ui.weak(format!("last run {seconds:.2} s"));
            }
        });
    });
}

fn status_text(status: &StageStatus, hide_timings: bool) -> String {
    match status {
        StageStatus::Done { .. } if hide_timings => "done".into(),
        StageStatus::NotRun => "not run".into(),
        StageStatus::Queued => "queued".into(),
        StageStatus::Running => "running".into(),
        StageStatus::Done { seconds, .. } if *seconds < 1.0 => format!("{:.0} ms", 1e3 * seconds),
        StageStatus::Done { seconds, .. } => format!("{seconds:.2} s"),
        StageStatus::Failed(_) => "failed".into(),
    }
}

fn stage_list(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    ui.heading("Stages");
    ui.horizontal(|ui| {
        let enabled = app.scene.is_some();
        if ui.add_enabled(enabled, egui::Button::new("Run all")).on_hover_text("Space").clicked() {
            actions.push(Action::RunAll);
        }
    });
    ui.separator();
    for stage in StageId::ALL {
        let status = app.stage_status(stage);
        ui.horizontal(|ui| {
            ui.weak(format!("{:>2}", stage.index() + 1));
            let selected = app.selected_stage == stage;
            if ui.selectable_label(selected, stage.name()).clicked() {
                actions.push(Action::SelectStage(stage));
            }
            ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| match &status {
                StageStatus::Running => {
                    ui.add(egui::Spinner::new().size(12.0));
                }
                StageStatus::Failed(_) => {
                    ui.colored_label(ui.visuals().error_fg_color, "failed");
                }
                StageStatus::Done { warnings, .. } if !warnings.is_empty() => {
                    let open = app.expanded_warnings == Some(stage);
                    let text = egui::RichText::new(format!("{} warn", warnings.len()))
                        .color(ui.visuals().warn_fg_color);
                    if ui.selectable_label(open, text).on_hover_text("show the warnings").clicked() {
                        actions.push(Action::ExpandWarnings(if open { None } else { Some(stage) }));
                    }
                    ui.weak(status_text(&status, app.hide_timings));
                }
                _ => {
                    ui.weak(status_text(&status, app.hide_timings));
                }
            });
        });
        match &status {
            StageStatus::Done { warnings, .. } if app.expanded_warnings == Some(stage) => {
                for w in warnings {
                    ui.label(egui::RichText::new(w).small().color(ui.visuals().warn_fg_color));
                }
            }
            StageStatus::Failed(message) => {
                ui.label(egui::RichText::new(message).small().color(ui.visuals().error_fg_color));
            }
            _ => {}
        }
    }
    ui.separator();
    let stage = app.selected_stage;
    ui.label(format!("selected: {}", stage.name()));
    ui.horizontal_wrapped(|ui| {
        let enabled = app.scene.is_some();
        if ui.add_enabled(enabled, egui::Button::new("Run to here")).clicked() {
            actions.push(Action::RunTo(stage));
        }
        if ui.add_enabled(enabled, egui::Button::new("Re-run from here")).clicked() {
            actions.push(Action::RerunFrom(stage));
        }
    });
}

fn inspector(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    edit_panel(app, ui, actions);
    ui.separator();
    finger_panel(app, ui, actions);
    ui.separator();
    metrics_panel(app, ui);
    ui.separator();
    loss_panel(app, ui);
    ui.separator();
    pairs_panel(app, ui, actions);
    if app.orbit_layers.heatmap || app.image_layers.heatmap {
        ui.separator();
        heat_legend(app, ui);
    }
    finger_table(app, ui, actions);
}

fn edit_panel(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    ui.strong("Edit");
    let edit = app.edit();
    let Some(searched) = app.searched_n() else {
        ui.weak("seat the object to edit it (run through seat)");
        return;
    };
    let mut n = edit.seat_n.unwrap_or(searched);
    let (lo, hi) = (0.85 * searched, 1.15 * searched);
    let slider =
        egui::Slider::new(&mut n, lo..=hi).text("N").fixed_decimals(3).clamping(egui::SliderClamping::Never);
    let response = ui.add(slider).on_hover_text("seating depth N: drag, type, or scroll over it");
    if response.changed() {
        let gesture = if response.dragged() { Gesture::SeatSlider } else { Gesture::Single };
        actions.push(Action::SetSeatN(Some(n), gesture));
    }
    if response.drag_stopped() {
        actions.push(Action::EndGesture);
    }
    if response.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y + i.smooth_scroll_delta.x);
        if scroll != 0.0 {
            ui.input_mut(|i| i.smooth_scroll_delta = egui::Vec2::ZERO);
            let step = (1.0 + 2e-4 * f64::from(scroll)).max(0.5);
            actions.push(Action::SetSeatN(Some(n * step), Gesture::SeatScroll));
        }
    }
    ui.horizontal(|ui| {
        ui.weak(format!("search: {searched:.3}"));
        if ui.add_enabled(edit.seat_n.is_some(), egui::Button::new("Use search")).clicked() {
            actions.push(Action::SetSeatN(None, Gesture::Single));
        }
    });
    let (_, rotation, translation) = edit.object_edit.to_scale_rotation_translation();
    let (axis, angle) = rotation.to_axis_angle();
    ui.weak(format!(
        "object moved {:.1} mm, turned {:.1}°",
        1e3 * translation.length(),
        angle.to_degrees() * if axis.is_finite() { 1.0 } else { 0.0 }
    ));
    ui.horizontal(|ui| {
        if ui.add_enabled(app.history.can_undo(), egui::Button::new("Undo")).clicked() {
            actions.push(Action::Undo);
        }
        if ui.add_enabled(app.history.can_redo(), egui::Button::new("Redo")).clicked() {
            actions.push(Action::Redo);
        }
        if ui
            .add_enabled(!edit.is_identity(), egui::Button::new("Reset"))
            .on_hover_text("back to the stages' output")
            .clicked()
        {
            actions.push(Action::ResetEdits);
        }
    });
}

/// The finger tools: pick a hand and a finger, bend it (curl, spread, each joint's flexion, in the
/// joint limits unless "past the limits"), lock it or the hand, close or open the selection.
/// A joint picked in the 3D view opens the section once (the user may close it again).
fn finger_panel(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    let mut header = egui::CollapsingHeader::new("Fingers").default_open(false);
    if app.reveal_finger_tools {
        header = header.open(Some(true));
        actions.push(Action::FingerToolsRevealed);
    }
    header.show(ui, |ui| finger_tools(app, ui, actions));
}

fn finger_tools(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    let (Some(scene), Some(hands)) = (app.scene(), &app.run().hands) else {
        ui.weak("assemble the hands to edit fingers (run through hands)");
        return;
    };
    let sides: Vec<Side> =
        Side::BOTH.into_iter().filter(|s| hands.hands.iter().any(|h| h.side == *s)).collect();
    let Some(&first) = sides.first() else {
        ui.weak("no hand was assembled");
        return;
    };
    let selection = app.finger_selection;
    let side = selection.map_or(first, |s| s.side);
    ui.horizontal(|ui| {
        for &s in &sides {
            let on = selection.is_some_and(|sel| sel.side == s);
            if ui.selectable_label(on, format!("{} hand", s.name())).clicked() {
                let finger = selection.and_then(|sel| sel.finger);
                actions.push(Action::SelectFingers(Some(FingerSelection { side: s, finger })));
            }
        }
    });
    ui.horizontal_wrapped(|ui| {
        for finger in Finger::OPENPOSE_ORDER {
            let on = selection == Some(FingerSelection { side, finger: Some(finger) });
            if ui.selectable_label(on, finger.name()).clicked() {
                let pick = (!on).then_some(FingerSelection { side, finger: Some(finger) });
                actions.push(Action::SelectFingers(pick));
            }
        }
        let on = selection == Some(FingerSelection { side, finger: None });
        if ui.selectable_label(on, "whole hand").clicked() {
            actions.push(Action::SelectFingers((!on).then_some(FingerSelection { side, finger: None })));
        }
    });
    let edit = app.edit();
    let Some(sel) = selection else {
        ui.weak("select a finger to bend, lock, close or open it");
        return;
    };
    if let (Some(finger), Some(limits)) = (sel.finger, app.hand_limits(sel.side)) {
        let l = fingers::finger_limits(limits, finger);
        let now = fingers::current_rotations(&edit.hands, &scene.model, &hands.pose, sel.side, finger);
        let past = app.past_limits;
        let clamp = !past;
        let slider = |ui: &mut egui::Ui, label: &str, value: f64, range: (f64, f64)| {
            let (lo, hi) = fingers::slider_range(range, past);
            let mut deg = value.to_degrees();
            let widget = egui::Slider::new(&mut deg, lo.to_degrees()..=hi.to_degrees())
                .text(label)
                .suffix("°")
                .fixed_decimals(1)
                // Never: a pose already outside the limits must not count as a change; the
                // finger maths clamps what the artist sets.
                .clamping(egui::SliderClamping::Never);
            let response = ui.add(widget);
            (response, deg.to_radians())
        };
        let mut push = |response: egui::Response, rotations: [glam::Vec3; 3]| {
            if response.changed() {
                let gesture = if response.dragged() { Gesture::FingerSlider } else { Gesture::Single };
                actions.push(Action::SetFingerRotations {
                    side: sel.side,
                    finger,
                    rotations: Some(rotations),
                    gesture,
                });
            }
            if response.drag_stopped() {
                actions.push(Action::EndGesture);
            }
        };
        let (r, v) = slider(ui, "curl", fingers::curl(&l, &now), fingers::curl_range(&l));
        push(r, fingers::with_curl(&l, &now, v, clamp));
        let (r, v) = slider(ui, "spread", fingers::spread(&l, &now), l[0].range.abduction);
        push(r, fingers::with_spread(&l, &now, v, clamp));
        let angles = fingers::joint_angles(&l, &now);
        for k in 0..3 {
            let (r, v) = slider(ui, &format!("joint {}", k + 1), angles[k].x, l[k].range.flexion);
            push(r, fingers::with_flexion(&l, &now, k, v, clamp));
        }
        let entry = edit.hands.finger(sel.side, finger);
        let mut locked = entry.locked;
        if ui.checkbox(&mut locked, format!("lock {}", finger.name())).changed() {
            actions.push(Action::SetFingerLocked(sel.side, finger, locked));
        }
    }
    let mut hand_locked = edit.hands.hand(sel.side).fully_locked();
    if ui
        .checkbox(&mut hand_locked, format!("lock {} hand", sel.side.name()))
        .on_hover_text("pin the hand's fingers and wrist in the refinement")
        .changed()
    {
        actions.push(Action::SetHandLocked(sel.side, hand_locked));
    }
    let mut past = app.past_limits;
    if ui
        .checkbox(&mut past, "past the limits")
        .on_hover_text("the sliders ignore the joint limits")
        .changed()
    {
        actions.push(Action::SetPastLimits(past));
    }
    ui.horizontal(|ui| {
        if ui
            .add_enabled(app.run().seat.is_some(), egui::Button::new("Close"))
            .on_hover_text("close the selected fingers onto the object, one by one")
            .clicked()
        {
            actions.push(Action::CloseFingers);
        }
        let edited = sel.fingers().iter().any(|&f| edit.hands.finger(sel.side, f).rotations.is_some());
        if ui
            .add_enabled(edited, egui::Button::new("Open"))
            .on_hover_text("the selected fingers back to the input pose")
            .clicked()
        {
            actions.push(Action::OpenFingers);
        }
    });
}

fn metrics_panel(app: &EditorApp, ui: &mut egui::Ui) {
    ui.horizontal(|ui| {
        ui.strong("Hand–object metrics");
        if app.metrics_updating() {
            ui.weak("updating…");
        }
    });
    let Some(m) = app.run.metrics.clone() else {
        ui.weak("run the metrics stage to see them");
        return;
    };
    let fmt = |v: f64| if v.is_finite() { format!("{v:.2}") } else { "–".into() };
    egui::Grid::new("metrics grid").num_columns(3).striped(true).show(ui, |ui| {
        ui.weak("");
        ui.weak("before");
        ui.weak("after");
        ui.end_row();
        for (name, before, after) in [
            ("IV cm³", m.before.iv_cm3, m.after.iv_cm3),
            ("PD mm", m.before.pd_mean_mm, m.after.pd_mean_mm),
            ("CPP %", m.before.cpp_percent, m.after.cpp_percent),
        ] {
            ui.label(name);
            ui.label(fmt(before));
            ui.label(fmt(after));
            ui.end_row();
        }
        for (b, a) in m.before.hands.iter().zip(&m.after.hands) {
            if let (Some(cb), Some(ca)) = (b.coverage, a.coverage) {
                ui.label(format!("coverage {:?}", b.side).to_lowercase());
                ui.label(fmt(cb));
                ui.label(fmt(ca));
                ui.end_row();
            }
        }
        ui.label("visible IoU");
        ui.label("");
        ui.label(fmt(m.visible_iou));
        ui.end_row();
    });
}

/// Per finger: the refinement's turn of each joint (degrees), with ground truth the mean
/// distance of its joints to the true ones, and against the object at the selected stage:
/// contact, deepest penetration and the signed distance of its nearest vertex (mm).
fn finger_table(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    let Some(scene) = app.scene() else { return };
    let contacts = app.finger_contacts();
    let turns = match (&app.run().refine, &app.run().hands) {
        (Some(refine), Some(hands)) => {
            let model = &scene.model;
            let start = app.run().body_pose_after(StageId::Seat, &scene.bundle, model);
            let sides: Vec<Side> = hands.hands.iter().map(|h| h.side).collect();
            fingers::finger_table(model, &sides, &start, &refine.pose, app.truth_pose())
        }
        _ => Vec::new(),
    };
    if turns.is_empty() && app.run().hands.is_none() {
        return;
    }
    let errors: Vec<f64> = turns.iter().filter_map(|r| r.truth_error_mm).flatten().collect();
    if !errors.is_empty() {
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        ui.label(format!("finger joints to the truth: mean {mean:.1} mm, max {max:.1} mm"));
    }
    let contact_rows = contacts.and_then(|c| c.as_ref().ok());
    // The inspector is narrow: fingers by name under a line per hand, short headers.
    let hand_heading = |ui: &mut egui::Ui, side: Side, columns: usize| {
        ui.label(egui::RichText::new(format!("{} hand", side.name())).small().strong());
        for _ in 1..columns {
            ui.label("");
        }
        ui.end_row();
    };
    egui::CollapsingHeader::new("Per finger").default_open(false).show(ui, |ui| {
        if app.finger_contacts_missing() {
            actions.push(Action::MeasureFingerContacts);
        }
        if !turns.is_empty() {
            egui::Grid::new("finger table").num_columns(3).striped(true).show(ui, |ui| {
                ui.weak("finger");
                ui.weak("turned °").on_hover_text("the refinement's turn of joints 1, 2, 3");
                ui.weak("truth mm").on_hover_text("mean distance of its joints to the true ones");
                ui.end_row();
                for (k, r) in turns.iter().enumerate() {
                    if k == 0 || turns[k - 1].side != r.side {
                        hand_heading(ui, r.side, 3);
                    }
                    ui.label(r.finger.name());
                    let [a, b, c] = r.change_deg;
                    ui.label(format!("{a:.1}, {b:.1}, {c:.1}"));
                    ui.label(
                        r.truth_error_mm
                            .map_or("–".into(), |e| format!("{:.1}", e.iter().sum::<f64>() / 3.0)),
                    );
                    ui.end_row();
                }
            });
        }
        ui.add_space(4.0);
        ui.weak(format!("against the object at {}:", app.selected_stage.name())).on_hover_text(
            "contact: a vertex inside or within 5 mm (the metrics' rule) · PD: its deepest vertex · surface: \
             its nearest vertex's signed distance to the object (− inside)",
        );
        match contacts {
            Some(Ok(_)) => {
                egui::Grid::new("finger contact table").num_columns(4).striped(true).show(ui, |ui| {
                    for title in ["finger", "contact", "PD mm", "surface mm"] {
                        ui.weak(title);
                    }
                    ui.end_row();
                    let rows = contact_rows.map_or(&[][..], |r| &r[..]);
                    for (k, c) in rows.iter().enumerate() {
                        if k == 0 || rows[k - 1].side != c.side {
                            hand_heading(ui, c.side, 4);
                        }
                        ui.label(c.finger.name());
                        ui.label(if c.contact { "yes" } else { "no" });
                        ui.label(format!("{:.1}", c.pd_max_mm));
                        ui.label(format!("{:+.1}", c.surface_distance_mm));
                        ui.end_row();
                    }
                });
            }
            Some(Err(why)) => {
                ui.weak(why.as_str());
            }
            None => {
                ui.horizontal(|ui| {
                    ui.spinner();
                    ui.weak("measuring…");
                });
            }
        }
    });
}

/// The refinement's loss curves in an `egui_plot`: the fine stage's total and its four terms
/// (unweighted, as the fit records them) and, when it ran, the coarse stage's total before it,
/// against the Adam step. The y axis is log10 of the value (egui_plot has no log axis), its
/// ticks labelled 10^k; hovering a curve reads its step and value; the kept iterate is marked.
fn loss_panel(app: &EditorApp, ui: &mut egui::Ui) {
    ui.strong("Refinement loss");
    let Some(refine) = app.run.refine.clone() else {
        ui.weak("run the refine stage to see it");
        return;
    };
    let curves = loss_curves(refine.coarse.as_ref(), &refine.fine);
    if curves.iter().all(|c| c.points.is_empty()) {
        ui.weak("no finite positive loss to plot");
        return;
    }
    let coarse_steps = refine.coarse.as_ref().map_or(0, |c| c.total.len());
    let best = (coarse_steps + refine.fine.best_iteration) as f64;
    egui_plot::Plot::new("refinement loss")
        .height(150.0)
        // Small and see-through: the inspector is narrow, the legend sits over the curves.
        .legend(
            egui_plot::Legend::default()
                .position(egui_plot::Corner::RightTop)
                .text_style(egui::TextStyle::Small)
                .background_alpha(0.5)
                .follow_insertion_order(true),
        )
        .x_axis_label("step")
        .y_axis_label("loss")
        .y_axis_min_width(30.0)
        .allow_zoom(false)
        .allow_scroll(false)
        .allow_drag(false)
        .allow_boxed_zoom(false)
        // Whole decades only: a tick between them would be no power of ten.
        .y_grid_spacer(egui_plot::uniform_grid_spacer(|input| {
            let decades = (input.bounds.1 - input.bounds.0).abs();
            let step = (decades / 4.0).ceil().max(1.0);
            [step, 5.0 * step, 25.0 * step]
        }))
        .x_grid_spacer(egui_plot::uniform_grid_spacer(|input| {
            // About three labelled steps over the range: 1, 2 or 5 times a power of ten.
            let step = nice_step((input.bounds.1 - input.bounds.0).abs() / 3.0);
            [step / 5.0, step, 5.0 * step]
        }))
        .y_axis_formatter(|mark, _| decade_label(mark.value))
        .label_formatter(|hover| match hover {
            egui_plot::HoverPosition::NearDataPoint { plot_name, position, .. } => {
                Some(format!("{plot_name}\nstep {:.0}: {:.3e}", position.x, 10f64.powf(position.y)))
            }
            egui_plot::HoverPosition::Elsewhere { .. } => None,
        })
        .show(ui, |plot| {
            for c in curves {
                let line = egui_plot::Line::new(c.name, egui_plot::PlotPoints::from(c.points))
                    .color(c.colour)
                    .width(c.width);
                plot.line(line);
            }
            plot.vline(
                // Unnamed: no legend entry (the line under the plot says what it is).
                egui_plot::VLine::new("", best)
                    .color(egui::Color32::from_gray(140))
                    .style(egui_plot::LineStyle::dashed_loose()),
            );
        });
    ui.weak(format!("{} steps; dashed: the kept step ({best:.0})", refine.iterations));
}

/// One curve of the loss plot: its legend name, (step, log10 value) points and look.
struct LossCurve {
    name: &'static str,
    points: Vec<[f64; 2]>,
    colour: egui::Color32,
    width: f32,
}

/// The loss plot's curves: the `coarse` stage's total first when it ran (its steps before the
/// fine stage's), then the `fine` stage's total and terms. Values that are not finite and
/// positive have no logarithm and are left out.
fn loss_curves(
    coarse: Option<&crate::pipeline::LossCurves>,
    fine: &crate::pipeline::LossCurves,
) -> Vec<LossCurve> {
    let points = |values: &[f32], offset: usize| -> Vec<[f64; 2]> {
        values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite() && **v > 0.0)
            .map(|(i, v)| [(offset + i) as f64, f64::from(*v).log10()])
            .collect()
    };
    let mut curves = Vec::new();
    let offset = coarse.map_or(0, |c| c.total.len());
    if let Some(coarse) = coarse {
        curves.push(LossCurve {
            name: "coarse total",
            points: points(&coarse.total, 0),
            colour: egui::Color32::from_rgb(150, 150, 150),
            width: 1.8,
        });
    }
    for (name, values, colour, width) in [
        ("total", &fine.total, egui::Color32::from_rgb(90, 170, 255), 1.8),
        ("kp", &fine.kp, egui::Color32::from_rgb(120, 200, 120), 1.0),
        ("cont", &fine.cont, egui::Color32::from_rgb(230, 190, 80), 1.0),
        ("pen", &fine.pen, egui::Color32::from_rgb(230, 90, 90), 1.0),
        ("reg", &fine.reg, egui::Color32::from_rgb(190, 130, 230), 1.0),
    ] {
        curves.push(LossCurve { name, points: points(values, offset), colour, width });
    }
    curves
}

/// The smallest of 1, 2, 5 × 10^k at least `at_least` (1 for nothing positive).
fn nice_step(at_least: f64) -> f64 {
    if !(at_least.is_finite() && at_least > 0.0) {
        return 1.0;
    }
    let decade = 10f64.powf(at_least.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * decade)
        .find(|s| *s >= at_least * (1.0 - 1e-9))
        .unwrap_or(10.0 * decade)
}

/// The label of a log10 axis tick at `value`: `10^k` on whole decades, nothing between them.
fn decade_label(value: f64) -> String {
    let k = value.round();
    if (value - k).abs() < 1e-6 { format!("10^{}", k as i64) } else { String::new() }
}

fn pairs_panel(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) {
    let Some(state) = app.views.state(app.selected_stage) else { return };
    ui.strong(format!("Contact pairs ({})", state.pairs.len()));
    if state.pairs.is_empty() {
        ui.weak("none at this stage");
        return;
    }
    if let Some(i) = app.selected_pair
        && let Some(p) = state.pairs.get(i)
    {
        ui.label(format!("pair {i}: {:.1} mm ({:?} hand)", p.distance_mm, p.side).to_lowercase());
    }
    egui::ScrollArea::vertical().id_salt("pairs").max_height(120.0).show(ui, |ui| {
        for (i, p) in state.pairs.iter().enumerate() {
            let selected = app.selected_pair == Some(i);
            let text = format!("#{i} {:?} {:.1} mm", p.side, p.distance_mm).to_lowercase();
            if ui.selectable_label(selected, text).clicked() {
                actions.push(Action::SelectPair(if selected { None } else { Some(i) }));
            }
        }
    });
}

fn heat_legend(app: &EditorApp, ui: &mut egui::Ui) {
    let heat = app.views.heat(app.selected_stage);
    let range = heat.map_or(crate::viz::SIGNED_DISTANCE_RANGE_MM as f32, |h| h.range_mm);
    ui.strong("Signed distance to the object");
    let (rect, _) = ui.allocate_exact_size(egui::vec2(ui.available_width(), 14.0), egui::Sense::hover());
    let steps = 48;
    for k in 0..steps {
        let t = k as f32 / (steps - 1) as f32;
        let d = (2.0 * t - 1.0) * crate::viz::SIGNED_DISTANCE_RANGE_MM as f32;
        let [r, g, b, _] = crate::viz::signed_distance_colour(f64::from(d));
        let x0 = rect.left() + rect.width() * k as f32 / steps as f32;
        let x1 = rect.left() + rect.width() * (k + 1) as f32 / steps as f32;
        let cell = egui::Rect::from_min_max(egui::pos2(x0, rect.top()), egui::pos2(x1, rect.bottom()));
        ui.painter().rect_filled(cell, 0.0, egui::Color32::from_rgb(r, g, b));
    }
    ui.horizontal(|ui| {
        ui.small(format!("−{range:.0} mm inside"));
        ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
            ui.small(format!("+{range:.0} mm"));
        });
    });
}

/// The help window's content: what edits do, then every shortcut, the keys on the left and the
/// views' mouse gestures (grouped by view) on the right.
fn help(ui: &mut egui::Ui) {
    ui.label("Edits re-run contact to metrics (object moves) or seat to metrics (N) on a background thread; the newest edit wins.");
    ui.label("Save edits writes edits.json beside scene.json; nothing else in the bundle is changed.");
    ui.separator();
    let views = ["image view: ", "3D view: "];
    let in_view = |keys: &str| views.iter().any(|v| keys.starts_with(v));
    let row = |ui: &mut egui::Ui, keys: &str, what: &str| {
        ui.monospace(keys);
        ui.label(what);
        ui.end_row();
    };
    ui.horizontal_top(|ui| {
        ui.vertical(|ui| {
            ui.strong("keys");
            egui::Grid::new("shortcuts").num_columns(2).striped(true).show(ui, |ui| {
                for &(keys, what) in SHORTCUTS.iter().filter(|(k, _)| !in_view(k)) {
                    row(ui, keys, what);
                }
            });
        });
        ui.separator();
        ui.vertical(|ui| {
            egui::Grid::new("gestures").num_columns(2).striped(true).show(ui, |ui| {
                for view in views {
                    ui.strong(view.trim_end_matches(": "));
                    ui.end_row();
                    for (keys, what) in
                        SHORTCUTS.iter().filter_map(|&(k, w)| Some((k.strip_prefix(view)?, w)))
                    {
                        row(ui, keys, what);
                    }
                }
            });
        });
    });
}

fn views(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) -> [Option<ViewSlot>; 2] {
    if app.scene.is_none() {
        ui.centered_and_justified(|ui| {
            ui.label("Open a scene bundle (File > Open bundle…, or drop its folder here)");
        });
        return [None, None];
    }
    let area = ui.available_rect_before_wrap();
    let side_by_side = area.width() > 1.6 * area.height();
    let (first, second) = if side_by_side {
        area.split_left_right_at_fraction(0.5)
    } else {
        area.split_top_bottom_at_fraction(0.5)
    };
    let mut first_ui = ui.new_child(egui::UiBuilder::new().max_rect(first.shrink(2.0)));
    let image = image_view(app, &mut first_ui, actions);
    let mut second_ui = ui.new_child(egui::UiBuilder::new().max_rect(second.shrink(2.0)));
    let orbit = orbit_view(app, &mut second_ui, actions);
    ui.allocate_rect(area, egui::Sense::hover());
    [image, orbit]
}

/// A placeholder for the view at `rect`, at this place in `ui`'s paint order.
/// The `ghost` and `truth` layer switches of a view's toolbar (truth only with a bundle that has
/// ground truth).
fn ghost_toggles(app: &EditorApp, ui: &mut egui::Ui, l: &mut crate::scene_view::Layers, labels: [&str; 2]) {
    ui.toggle_value(&mut l.ghost, labels[0])
        .on_hover_text("the input hands (white) and the seated hands (orange) over the shown ones");
    let has_truth = app.scene().is_some_and(|s| s.bundle.manifest.ground_truth.is_some());
    ui.add_enabled_ui(has_truth, |ui| {
        ui.toggle_value(&mut l.truth, labels[1]).on_hover_text("the true hands and object (green)");
    });
}

fn view_slot(ui: &egui::Ui, rect: egui::Rect) -> ViewSlot {
    let slot = ui.painter().add(egui::Shape::Noop);
    ViewSlot { painter: ui.painter().clone(), slot, rect, pixels_per_point: ui.ctx().pixels_per_point() }
}

fn image_view(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) -> Option<ViewSlot> {
    ui.horizontal_wrapped(|ui| {
        ui.strong("Image");
        let mut l = app.image_layers;
        ui.toggle_value(&mut l.background, "Photo");
        let mut meshes = l.body || l.hands || l.object;
        if ui.toggle_value(&mut meshes, "Mesh").changed() {
            (l.body, l.hands, l.object) = (meshes, meshes, meshes);
        }
        ui.toggle_value(&mut l.s_vis, "S_vis");
        ui.toggle_value(&mut l.s_occ, "S_occ");
        ui.toggle_value(&mut l.s_a, "S_a");
        ui.toggle_value(&mut l.keypoints, "Keypoints");
        ui.toggle_value(&mut l.skeleton, "Skeleton");
        ui.toggle_value(&mut l.pairs, "Pairs");
        ghost_toggles(app, ui, &mut l, ["Ghosts", "Truth"]);
        if l != app.image_layers {
            actions.push(Action::SetLayers(View::Image, l));
        }
    });
    let scene = app.scene.as_ref()?;
    let (pw, ph) = scene.bundle.image.dimensions();
    let avail = ui.available_rect_before_wrap();
    let scale = (avail.width() / pw as f32).min(avail.height() / ph as f32).max(1e-3);
    let size = egui::vec2(pw as f32 * scale, ph as f32 * scale);
    let rect = egui::Rect::from_center_size(avail.center(), size);
    let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "Image view"));
    let slot = view_slot(ui, rect);
    let zoom = app.image_zoom();
    // The object drag is the primary button's; the view pans with the others.
    if response.drag_started_by(egui::PointerButton::Primary) {
        actions.push(Action::SetDragMode(DragMode::from_modifiers(ui.input(|i| i.modifiers))));
    }
    if response.dragged_by(egui::PointerButton::Primary) {
        let delta = response.drag_delta();
        if delta != egui::Vec2::ZERO {
            // Photo pixels: the drag in points over the points per pixel at this zoom.
            let per_pixel = zoom.points_per_pixel(rect, glam::Vec2::new(pw as f32, ph as f32));
            actions.push(Action::DragObject(Vec2::new(delta.x, delta.y) / per_pixel));
        }
    }
    if response.drag_stopped_by(egui::PointerButton::Primary) {
        actions.push(Action::EndGesture);
    }
    if response.dragged_by(egui::PointerButton::Secondary) || response.dragged_by(egui::PointerButton::Middle)
    {
        let delta = response.drag_delta();
        if delta != egui::Vec2::ZERO {
            actions.push(Action::PanImage(delta));
        }
    }
    if response.hovered()
        && let Some(pos) = response.hover_pos()
    {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            // 100 points of wheel: ×1.5.
            actions.push(Action::ZoomImage(pos, (scroll * IMAGE_ZOOM_PER_POINT).exp()));
        }
    }
    if response.double_clicked() {
        actions.push(Action::ResetImageZoom);
    } else if response.clicked()
        && let Some(pos) = response.interact_pointer_pos()
    {
        actions.push(Action::PickPair(View::Image, pos));
    }
    if zoom.zoom > 1.0 {
        // Over the view, not in the layout: zooming moves nothing else.
        let text = format!("×{:.1}", zoom.zoom);
        let font = egui::FontId::proportional(12.0);
        let at = rect.left_top() + egui::vec2(6.0, 4.0);
        let galley = ui.painter().layout_no_wrap(text, font, egui::Color32::WHITE);
        let back = egui::Rect::from_min_size(at, galley.size()).expand(3.0);
        ui.painter().rect_filled(back, 3.0, egui::Color32::from_black_alpha(150));
        ui.painter().galley(at, galley, egui::Color32::WHITE);
    }
    response.on_hover_text(
        "drag: move the object · Shift: depth · Ctrl: turn · Alt: roll · click a pair line · scroll: zoom · \
         right drag: pan · double-click: whole photo · H, O: frame the hands, the object",
    );
    Some(slot)
}

/// Image-view zoom per point of scroll: `exp(100 × this)` = 1.5 for 100 points.
const IMAGE_ZOOM_PER_POINT: f32 = 0.004_054_65;

fn orbit_view(app: &EditorApp, ui: &mut egui::Ui, actions: &mut Vec<Action>) -> Option<ViewSlot> {
    ui.horizontal_wrapped(|ui| {
        ui.strong("3D");
        let mut l = app.orbit_layers;
        ui.toggle_value(&mut l.body, "Body");
        ui.toggle_value(&mut l.hands, "Hands");
        ui.toggle_value(&mut l.object, "Object");
        ui.toggle_value(&mut l.heatmap, "Heatmap");
        ui.toggle_value(&mut l.pairs, "Pair lines");
        ghost_toggles(app, ui, &mut l, ["Ghost", "True"]);
        if l != app.orbit_layers {
            actions.push(Action::SetLayers(View::Orbit, l));
        }
        let mut focus_hands = app.orbit.focus_hands;
        if ui
            .toggle_value(&mut focus_hands, "Close-up")
            .on_hover_text("frame the hands and the object")
            .changed()
        {
            actions.push(Action::SetFocusHands(focus_hands));
        }
        if ui.button("Reset view").on_hover_text("R").clicked() {
            actions.push(Action::ResetOrbit { keep_focus_hands: true });
        }
    });
    let rect = ui.available_rect_before_wrap();
    if rect.width() < 8.0 || rect.height() < 8.0 {
        return None;
    }
    let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Canvas, true, "3D view"));
    let slot = view_slot(ui, rect);
    // A drag that starts on a ring of the selected joint's gizmo bends the joint; the app decides
    // with the camera it paints this frame, so the press goes first and the orbit is ignored.
    if response.drag_started_by(egui::PointerButton::Primary)
        && let Some(press) = ui.input(|i| i.pointer.press_origin())
    {
        actions.push(Action::BeginOrbitDrag(press));
    }
    if response.dragged_by(egui::PointerButton::Primary) {
        actions.push(Action::RotateOrbit(response.drag_delta()));
        if let Some(pointer) = response.interact_pointer_pos() {
            actions.push(Action::DragGizmo(pointer));
        }
    }
    if response.drag_stopped_by(egui::PointerButton::Primary) {
        actions.push(Action::EndOrbitDrag);
    }
    if response.dragged_by(egui::PointerButton::Secondary) || response.dragged_by(egui::PointerButton::Middle)
    {
        actions.push(Action::PanOrbit(response.drag_delta()));
    }
    if response.hovered() {
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if scroll != 0.0 {
            actions.push(Action::ZoomOrbit(scroll));
        }
    }
    if response.double_clicked() {
        actions.push(Action::ResetOrbit { keep_focus_hands: false });
    } else if response.clicked()
        && let Some(pos) = response.interact_pointer_pos()
    {
        actions.push(Action::ClickOrbit(pos));
    }
    response.on_hover_text(
        "drag: orbit · right or middle drag: pan · scroll: zoom · click a finger joint to select it, \
         drag its rings to bend it",
    );
    Some(slot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::LossCurves;

    #[test]
    fn decade_ticks_are_powers_of_ten_and_nothing_between() {
        assert_eq!(decade_label(-3.0), "10^-3");
        assert_eq!(decade_label(2.0), "10^2");
        assert_eq!(decade_label(-0.0), "10^0");
        assert_eq!(decade_label(-2.5), "");
        assert_eq!(nice_step(166.7), 200.0);
        assert_eq!(nice_step(0.3), 0.5);
        assert_eq!(nice_step(5.0), 5.0);
        assert_eq!(nice_step(0.0), 1.0);
    }

    #[test]
    fn loss_curves_put_the_coarse_stage_first_and_skip_what_has_no_logarithm() {
        let curves = |total: Vec<f32>| LossCurves { total, ..LossCurves::default() };
        let coarse = curves(vec![100.0, 10.0, 1.0]);
        let fine = LossCurves { kp: vec![0.01, 0.0, f32::NAN, 1e-4], ..curves(vec![1.0, 0.1]) };
        let c = loss_curves(Some(&coarse), &fine);
        // (step, log10 value) within f32's rounding of the values.
        let close = |got: &[[f64; 2]], want: &[[f64; 2]]| {
            got.len() == want.len()
                && got.iter().zip(want).all(|(g, w)| g[0] == w[0] && (g[1] - w[1]).abs() < 1e-6)
        };
        assert_eq!(c[0].name, "coarse total");
        assert!(close(&c[0].points, &[[0.0, 2.0], [1.0, 1.0], [2.0, 0.0]]), "{:?}", c[0].points);
        assert_eq!(c[1].name, "total");
        assert!(close(&c[1].points, &[[3.0, 0.0], [4.0, -1.0]]), "{:?}", c[1].points);
        // Zero and NaN have no logarithm: skipped, the steps of the others kept.
        let kp = c.iter().find(|c| c.name == "kp").unwrap();
        assert!(close(&kp.points, &[[3.0, -2.0], [6.0, -4.0]]), "{:?}", kp.points);
        assert!(c.iter().any(|c| c.name == "reg" && c.points.is_empty()));
        assert!(loss_curves(None, &fine).iter().all(|c| c.name != "coarse total"));
        assert!(close(&loss_curves(None, &fine)[0].points, &[[0.0, 0.0], [1.0, -1.0]]));
    }
}
