//! What the artist changed ([`Edit`]), its undo history ([`History`]), the object-drag maths (a
//! [`DragMode`] per drag) and the `edits.json` side file.
//!
//! An [`Edit`] is the whole state of the user's changes, not a delta: the rigid transform applied
//! to the placed object (camera frame, [`crate::pipeline::Overrides::object_edit`]) and the
//! seating depth N ([`crate::pipeline::Overrides::seat_n`]). Undo and redo swap whole edits, so
//! they can never drift.
//!
//! `edits.json` (written beside `scene.json` by "Save edits", read on open):
//!
//! ```json
//! { "generator": "grasphoi", "format": 1,
//!   "object_edit": { "rotation_xyzw": [0, 0, 0, 1], "translation_m": [0.01, 0, 0] },
//!   "seat_n": 1.02 }
//! ```
//!
//! `object_edit` is `object ← edit · object` in the camera frame (metres), applied to the object
//! as placement (`silhouette`) left it; `seat_n` replaces the seating stage's search (`null`: the
//! search decides).
//! Optional (files written before finger edits have neither, and load as before):
//! `"fingers": [{ "side": "right", "finger": "index", "rotations": [[x, y, z], [..], [..]],
//! "locked": true }]` — a finger's three joint rotations (axis-angle, radians, levels 1–3)
//! replacing hand assembly's, and/or its lock in the refinement — and `"locked_wrists":
//! ["left"]` (a locked hand is its five fingers and its wrist locked). Each finger at most once,
//! rotations finite and at most [`MAX_FINGER_ROTATION`]. The file is written atomically and only over an earlier `edits.json` this tool
//! wrote; no other file of the bundle is touched.
//!
//! Reading validates physically sensible values, reporting every problem with its field:
//! `rotation_xyzw` a finite quaternion of length 0.5–2 (normalised on load), `translation_m`
//! within [`MAX_EDIT_TRANSLATION_M`] of the camera, `seat_n` in `(0, MAX_SEAT_N]`. The file may
//! start with a UTF-8 byte-order mark and must be a regular file of at most
//! [`crate::input::MAX_JSON_BYTES`].

use std::path::Path;
use std::time::{Duration, Instant};

use glam::{Affine3A, Quat, Vec2, Vec3};

use crate::body::{Finger, Side};
use crate::pipeline::{HandEdits, Overrides, StageId};

/// The side file's name, in the bundle folder.
pub const EDITS_FILE: &str = "edits.json";
const GENERATOR: &str = "grasphoi";
const FORMAT: u32 = 1;

/// Largest accepted seating depth N in `edits.json`. N scales the object's distance from the camera;
/// the search covers `[0.2c, 5c]` about the depth ratio `c` (near 1 for a sound estimate), so 10 is
/// far beyond any real edit.
pub const MAX_SEAT_N: f64 = 10.0;

/// Largest accepted object translation in `edits.json`, metres (as `scene.json`'s translations).
pub const MAX_EDIT_TRANSLATION_M: f64 = 1000.0;

/// Everything the user changed, applied when the stages from `contact` on run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edit {
    /// Rigid transform of the placed object, camera frame; identity when not moved.
    pub object_edit: Affine3A,
    /// The seating depth N; `None` lets the seating search choose.
    pub seat_n: Option<f64>,
    /// Finger rotations and locks ([`crate::pipeline::Overrides::hands`]).
    pub hands: HandEdits,
}

impl Default for Edit {
    fn default() -> Self {
        Self { object_edit: Affine3A::IDENTITY, seat_n: None, hands: HandEdits::default() }
    }
}

impl Edit {
    /// The pipeline overrides of this edit (an identity transform is no override).
    pub fn overrides(&self) -> Overrides {
        let moved = !self.object_edit.abs_diff_eq(Affine3A::IDENTITY, 1e-9);
        Overrides { object_edit: moved.then_some(self.object_edit), seat_n: self.seat_n, hands: self.hands }
    }

    /// The first stage whose output differs between a run made with `self` and one with `next`:
    /// `contact` for a pose change, `pairs` for a finger bend, `seat` for an N change, `refine`
    /// for a lock, `None` when they are equal.
    pub fn first_affected_stage(&self, next: &Self) -> Option<StageId> {
        let (a, b) = (self.overrides(), next.overrides());
        if a.object_edit != b.object_edit {
            Some(StageId::Contact)
        } else if a.hands.bends() != b.hands.bends() {
            Some(StageId::Pairs)
        } else if a.seat_n != b.seat_n {
            Some(StageId::Seat)
        } else if a.hands != b.hands {
            Some(StageId::Refine)
        } else {
            None
        }
    }

    /// Whether this is no change at all.
    pub fn is_identity(&self) -> bool {
        self.overrides() == Overrides::default()
    }
}

/// Which gesture an undo step belongs to: consecutive changes of one gesture are one step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gesture {
    /// A mouse drag of the object (from press to release).
    ObjectDrag,
    /// Dragging the N slider.
    SeatSlider,
    /// Dragging one of a finger's sliders (curl, spread, a joint's flexion).
    FingerSlider,
    /// Dragging a ring of the 3D view's rotate gizmo (from press to release).
    FingerGizmo,
    /// Scroll ticks over the N slider; ticks less than [`SCROLL_COALESCE`] apart merge.
    SeatScroll,
    /// Anything done in one go (typed value, reset, loaded file).
    Single,
}

/// Scroll ticks closer together than this are one undo step.
pub const SCROLL_COALESCE: Duration = Duration::from_millis(600);

/// Undo and redo stacks of whole [`Edit`]s.
#[derive(Debug, Default)]
pub struct History {
    current: Edit,
    undo: Vec<Edit>,
    redo: Vec<Edit>,
    /// The open gesture and when it last changed the edit.
    open: Option<(Gesture, Instant)>,
}

impl History {
    pub fn new(current: Edit) -> Self {
        Self { current, ..Self::default() }
    }

    pub fn current(&self) -> Edit {
        self.current
    }

    pub fn can_undo(&self) -> bool {
        !self.undo.is_empty()
    }

    pub fn can_redo(&self) -> bool {
        !self.redo.is_empty()
    }

    pub fn undo_len(&self) -> usize {
        self.undo.len()
    }

    /// Sets the edit as part of `gesture`. The first change of a gesture saves the edit before it
    /// as one undo step; later changes of the same open gesture do not. Returns whether the edit
    /// changed.
    pub fn apply(&mut self, edit: Edit, gesture: Gesture, now: Instant) -> bool {
        if edit == self.current {
            return false;
        }
        let continues = match self.open {
            Some((g, _)) if g != gesture => false,
            Some((Gesture::SeatScroll, last)) => now.duration_since(last) < SCROLL_COALESCE,
            Some((Gesture::Single, _)) | None => false,
            Some(_) => true,
        };
        if !continues {
            self.undo.push(self.current);
        }
        self.redo.clear();
        self.current = edit;
        self.open = (gesture != Gesture::Single).then_some((gesture, now));
        true
    }

    /// Ends the open gesture (mouse released): the next change starts a new undo step.
    pub fn end_gesture(&mut self) {
        if !matches!(self.open, Some((Gesture::SeatScroll, _))) {
            self.open = None;
        }
    }

    /// Goes back one step; returns the restored edit.
    pub fn undo(&mut self) -> Option<Edit> {
        let previous = self.undo.pop()?;
        self.redo.push(self.current);
        self.current = previous;
        self.open = None;
        Some(previous)
    }

    /// Re-applies the last undone step; returns it.
    pub fn redo(&mut self) -> Option<Edit> {
        let next = self.redo.pop()?;
        self.undo.push(self.current);
        self.current = next;
        self.open = None;
        Some(next)
    }
}

/// A drag of the object in the image view: how it moves the object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DragMode {
    /// Plain drag: in the image plane.
    Plane,
    /// Shift-drag: along the viewing ray (up: away from the camera).
    Depth,
    /// Ctrl-drag: turn about the object's centre (horizontal motion: about image y; vertical:
    /// about image x).
    Rotate,
    /// Alt-drag: turn about the viewing ray.
    Roll,
}

impl DragMode {
    pub fn from_modifiers(m: egui::Modifiers) -> Self {
        if m.shift {
            Self::Depth
        } else if m.command || m.ctrl {
            Self::Rotate
        } else if m.alt {
            Self::Roll
        } else {
            Self::Plane
        }
    }
}

/// Camera intrinsics the drag maths needs, pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    pub fx: f32,
    pub fy: f32,
}

/// Moves the object so that its centre (`centre`, camera frame, as edited) follows an image-plane
/// mouse motion of `delta_px` photo pixels, keeping its depth.
pub fn drag_in_image_plane(edit: Affine3A, centre: Vec3, delta_px: Vec2, camera: Pinhole) -> Affine3A {
    let z = centre.z.max(1e-3);
    let shift = Vec3::new(delta_px.x * z / camera.fx, delta_px.y * z / camera.fy, 0.0);
    Affine3A::from_translation(shift) * edit
}

/// Moves the object along the viewing ray through its centre (its image position stays) by
/// `metres` (positive: away from the camera).
pub fn drag_in_depth(edit: Affine3A, centre: Vec3, metres: f32) -> Affine3A {
    let ray = centre.normalize_or(Vec3::Z);
    Affine3A::from_translation(ray * metres) * edit
}

/// Turns the object about its centre: `yaw` about the camera's vertical (image y) axis, `pitch`
/// about its horizontal (image x) axis, radians.
pub fn rotate_about_centre(edit: Affine3A, centre: Vec3, yaw: f32, pitch: f32) -> Affine3A {
    let rotation = Quat::from_rotation_y(yaw) * Quat::from_rotation_x(-pitch);
    Affine3A::from_translation(centre)
        * Affine3A::from_quat(rotation)
        * Affine3A::from_translation(-centre)
        * edit
}

/// Turns the object about the viewing ray through its centre (in the image plane) by `angle`
/// radians, clockwise on screen.
pub fn roll_about_centre(edit: Affine3A, centre: Vec3, angle: f32) -> Affine3A {
    let axis = centre.normalize_or(Vec3::Z);
    Affine3A::from_translation(centre)
        * Affine3A::from_axis_angle(axis, angle)
        * Affine3A::from_translation(-centre)
        * edit
}

#[derive(serde::Serialize, serde::Deserialize)]
struct RigidJson {
    rotation_xyzw: [f64; 4],
    translation_m: [f64; 3],
}

#[derive(serde::Serialize, serde::Deserialize)]
struct EditsJson {
    generator: String,
    format: u32,
    object_edit: RigidJson,
    seat_n: Option<f64>,
    /// Edited or locked fingers (absent in files from before finger edits).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    fingers: Vec<FingerJson>,
    /// Hands whose wrist is locked (`"left"`, `"right"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    locked_wrists: Vec<String>,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct FingerJson {
    /// `"left"` or `"right"`.
    side: String,
    /// `"thumb"`, `"index"`, `"middle"`, `"ring"` or `"pinky"`.
    finger: String,
    /// Axis-angle rotations (radians) of the finger's joints, levels 1–3; absent: not bent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rotations: Option<[[f64; 3]; 3]>,
    #[serde(default)]
    locked: bool,
}

/// Largest accepted finger joint rotation in `edits.json`, radians (a full turn).
pub const MAX_FINGER_ROTATION: f64 = std::f64::consts::TAU;

fn side_of(name: &str) -> Option<Side> {
    Side::BOTH.into_iter().find(|s| s.name() == name)
}

fn finger_of(name: &str) -> Option<Finger> {
    Finger::MANO_ORDER.into_iter().find(|f| f.name() == name)
}

/// The finger entries of `edits.json` as [`HandEdits`], every problem pushed with its field.
fn hand_edits_of(fingers: &[FingerJson], wrists: &[String], problems: &mut Vec<String>) -> HandEdits {
    let mut out = HandEdits::default();
    let mut seen = Vec::new();
    for (i, f) in fingers.iter().enumerate() {
        let side = side_of(&f.side);
        let finger = finger_of(&f.finger);
        if side.is_none() {
            problems
                .push(format!("field `fingers[{i}].side`: must be \"left\" or \"right\", got {:?}", f.side));
        }
        if finger.is_none() {
            problems.push(format!(
                "field `fingers[{i}].finger`: must be thumb, index, middle, ring or pinky, got {:?}",
                f.finger
            ));
        }
        let (Some(side), Some(finger)) = (side, finger) else { continue };
        if seen.contains(&(side, finger)) {
            problems
                .push(format!("field `fingers[{i}]`: the {} {} finger is listed twice", f.side, f.finger));
            continue;
        }
        seen.push((side, finger));
        let entry = out.finger_mut(side, finger);
        entry.locked = f.locked;
        if let Some(r) = f.rotations {
            let ok = r.iter().flatten().all(|v| v.is_finite())
                && r.iter().all(|v| v.iter().fold(0.0_f64, |a, x| a.hypot(*x)) <= MAX_FINGER_ROTATION);
            if ok {
                entry.rotations = Some(r.map(|v| Vec3::from_array(v.map(|x| x as f32))));
            } else {
                problems.push(format!(
                    "field `fingers[{i}].rotations`: three finite axis-angle vectors of at most \
                     {MAX_FINGER_ROTATION:.4} rad each, got {r:?}"
                ));
            }
        }
    }
    for (i, w) in wrists.iter().enumerate() {
        match side_of(w) {
            Some(side) => out.hand_mut(side).wrist_locked = true,
            None => {
                problems.push(format!("field `locked_wrists[{i}]`: must be \"left\" or \"right\", got {w:?}"))
            }
        }
    }
    out
}

/// The finger entries and locked wrists of `edits.json` for `hands`.
fn hand_edits_json(hands: &HandEdits) -> (Vec<FingerJson>, Vec<String>) {
    let mut fingers = Vec::new();
    let mut wrists = Vec::new();
    for side in Side::BOTH {
        if hands.hand(side).wrist_locked {
            wrists.push(side.name().to_owned());
        }
        for finger in Finger::OPENPOSE_ORDER {
            let f = hands.finger(side, finger);
            if f.rotations.is_some() || f.locked {
                fingers.push(FingerJson {
                    side: side.name().to_owned(),
                    finger: finger.name().to_owned(),
                    rotations: f.rotations.map(|r| r.map(|v| v.to_array().map(f64::from))),
                    locked: f.locked,
                });
            }
        }
    }
    (fingers, wrists)
}

/// Why `edits.json` could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum EditsFileError {
    #[error("cannot read {path}: {source}")]
    Read { source: std::io::Error, path: std::path::PathBuf },
    #[error("{message}: {path}")]
    Invalid { message: String, path: std::path::PathBuf },
    #[error("{path} exists and was not written by grasphoi; move it away to save edits")]
    NotOurs { path: std::path::PathBuf },
    #[error("cannot write {path}: {source}")]
    Write { source: std::io::Error, path: std::path::PathBuf },
}

/// Reads `edits.json` from `bundle_root`; `Ok(None)` when there is none.
pub fn load_edits(bundle_root: &Path) -> Result<Option<Edit>, EditsFileError> {
    let path = bundle_root.join(EDITS_FILE);
    let text = match crate::input::read_json_text(&path, crate::input::MAX_JSON_BYTES) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(EditsFileError::Read { source, path }),
    };
    let invalid = |message: String| EditsFileError::Invalid { message, path: path.clone() };
    let file: EditsJson =
        serde_json::from_str(&text).map_err(|e| invalid(format!("not an edits file ({e})")))?;
    let mut problems = Vec::new();
    if file.format != FORMAT {
        problems.push(format!("field `format`: unknown edits format {}", file.format));
    }
    let [x, y, z, w] = file.object_edit.rotation_xyzw.map(|v| v as f32);
    let rotation = Quat::from_xyzw(x, y, z, w);
    let translation = Vec3::from_array(file.object_edit.translation_m.map(|v| v as f32));
    if !(rotation.is_finite() && (0.5..=2.0).contains(&rotation.length())) {
        problems.push(format!(
            "field `object_edit.rotation_xyzw`: must be a rotation quaternion (finite, length about 1), got {:?}",
            file.object_edit.rotation_xyzw
        ));
    }
    let t = file.object_edit.translation_m;
    let distance = t.iter().fold(0.0_f64, |a, v| a.hypot(*v));
    if !(translation.is_finite() && distance <= MAX_EDIT_TRANSLATION_M) {
        problems.push(format!(
            "field `object_edit.translation_m`: must be finite and within {MAX_EDIT_TRANSLATION_M} m, got {t:?}"
        ));
    }
    if let Some(n) = file.seat_n
        && !(n.is_finite() && n > 0.0 && n <= MAX_SEAT_N)
    {
        problems.push(format!(
            "field `seat_n`: must be in (0, {MAX_SEAT_N}] (`null` lets the seating search decide), got {}",
            if n.is_finite() && n.abs() >= 1e7 { format!("{n:e}") } else { n.to_string() }
        ));
    }
    let hands = hand_edits_of(&file.fingers, &file.locked_wrists, &mut problems);
    if !problems.is_empty() {
        return Err(invalid(format!("invalid edits file: {}", problems.join("; "))));
    }
    Ok(Some(Edit {
        object_edit: Affine3A::from_rotation_translation(rotation.normalize(), translation),
        seat_n: file.seat_n,
        hands,
    }))
}

/// Writes `edit` to `edits.json` in `bundle_root`, atomically, refusing to replace a file of that
/// name that this tool did not write. Returns the path written.
pub fn save_edits(bundle_root: &Path, edit: &Edit) -> Result<std::path::PathBuf, EditsFileError> {
    let path = bundle_root.join(EDITS_FILE);
    match crate::input::read_json_text(&path, crate::input::MAX_JSON_BYTES) {
        Ok(old) => {
            let ours = serde_json::from_str::<serde_json::Value>(&old)
                .is_ok_and(|v| v.get("generator").and_then(|g| g.as_str()) == Some(GENERATOR));
            if !ours {
                return Err(EditsFileError::NotOurs { path });
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(_) => return Err(EditsFileError::NotOurs { path }),
    }
    let (_, rotation, translation) = edit.object_edit.to_scale_rotation_translation();
    let (fingers, locked_wrists) = hand_edits_json(&edit.hands);
    let file = EditsJson {
        generator: GENERATOR.into(),
        format: FORMAT,
        object_edit: RigidJson {
            rotation_xyzw: rotation.to_array().map(f64::from),
            translation_m: translation.to_array().map(f64::from),
        },
        seat_n: edit.seat_n,
        fingers,
        locked_wrists,
    };
    let text = serde_json::to_string_pretty(&file).unwrap_or_default() + "\n";
    crate::geometry::save::write_atomic(&path, text.as_bytes())
        .map_err(|source| EditsFileError::Write { source, path: path.clone() })?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moved(x: f32) -> Edit {
        Edit { object_edit: Affine3A::from_translation(Vec3::new(x, 0.0, 0.0)), ..Edit::default() }
    }

    #[test]
    fn a_drag_is_one_undo_step_and_redo_reapplies_it() {
        let t0 = Instant::now();
        let mut h = History::new(Edit::default());
        for i in 1..=5usize {
            assert!(h.apply(moved([0.01, 0.02, 0.03, 0.04, 0.05][i - 1]), Gesture::ObjectDrag, t0));
        }
        h.end_gesture();
        assert_eq!(h.undo_len(), 1);
        assert!(h.apply(moved(0.2), Gesture::ObjectDrag, t0));
        h.end_gesture();
        assert_eq!(h.undo_len(), 2);
        assert_eq!(h.undo(), Some(moved(0.05)));
        assert_eq!(h.undo(), Some(Edit::default()));
        assert_eq!(h.undo(), None);
        assert_eq!(h.redo(), Some(moved(0.05)));
        assert_eq!(h.current(), moved(0.05));
        // A new change drops the redo stack.
        assert!(h.apply(moved(0.3), Gesture::Single, t0));
        assert!(!h.can_redo());
    }

    #[test]
    fn scroll_ticks_merge_only_when_close_in_time() {
        let t0 = Instant::now();
        let n = |n| Edit { seat_n: Some(n), ..Edit::default() };
        let mut h = History::new(Edit::default());
        h.apply(n(1.0), Gesture::SeatScroll, t0);
        h.apply(n(1.01), Gesture::SeatScroll, t0 + Duration::from_millis(100));
        h.end_gesture();
        h.apply(n(1.02), Gesture::SeatScroll, t0 + Duration::from_millis(200));
        assert_eq!(h.undo_len(), 1);
        h.apply(n(1.03), Gesture::SeatScroll, t0 + Duration::from_secs(2));
        assert_eq!(h.undo_len(), 2);
    }

    #[test]
    fn the_first_affected_stage_follows_what_changed() {
        let base = Edit::default();
        assert_eq!(base.first_affected_stage(&base), None);
        assert_eq!(base.first_affected_stage(&moved(0.01)), Some(StageId::Contact));
        let n = Edit { seat_n: Some(1.1), ..base };
        assert_eq!(base.first_affected_stage(&n), Some(StageId::Seat));
        assert!(base.overrides().object_edit.is_none());
        let mut bent = base;
        bent.hands.finger_mut(Side::Right, Finger::Index).rotations = Some([Vec3::X * 0.3; 3]);
        assert_eq!(base.first_affected_stage(&bent), Some(StageId::Pairs));
        let mut locked = bent;
        locked.hands.finger_mut(Side::Right, Finger::Index).locked = true;
        // A lock alone changes only the refinement; with N changed too, seating comes first.
        assert_eq!(bent.first_affected_stage(&locked), Some(StageId::Refine));
        assert_eq!(bent.first_affected_stage(&Edit { seat_n: Some(1.1), ..locked }), Some(StageId::Seat));
        assert_eq!(locked.overrides().hands, locked.hands);
    }

    #[test]
    fn image_plane_drag_moves_the_projection_by_the_mouse_motion() {
        let camera = Pinhole { fx: 700.0, fy: 700.0 };
        let centre = Vec3::new(0.1, 0.0, 0.7);
        let e = drag_in_image_plane(Affine3A::IDENTITY, centre, Vec2::new(35.0, -7.0), camera);
        let c = e.transform_point3(centre);
        let px = |p: Vec3| Vec2::new(700.0 * p.x / p.z, 700.0 * p.y / p.z);
        assert!((px(c) - px(centre) - Vec2::new(35.0, -7.0)).length() < 1e-3);
        let d = drag_in_depth(Affine3A::IDENTITY, centre, 0.05);
        let c = d.transform_point3(centre);
        assert!((px(c) - px(centre)).length() < 1e-3);
        assert!((c.length() - centre.length() - 0.05).abs() < 1e-5);
        let r = rotate_about_centre(Affine3A::IDENTITY, centre, 0.3, 0.2);
        assert!(r.transform_point3(centre).abs_diff_eq(centre, 1e-6));
        let r = roll_about_centre(Affine3A::IDENTITY, centre, 0.3);
        assert!(r.transform_point3(centre).abs_diff_eq(centre, 1e-6));
    }

    #[test]
    fn edits_file_round_trips_and_never_replaces_a_foreign_file() {
        let dir = std::env::temp_dir().join(format!("grasphoi-edits-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::remove_file(dir.join(EDITS_FILE)).ok();
        assert!(load_edits(&dir).unwrap().is_none());
        let edit = Edit {
            object_edit: Affine3A::from_rotation_translation(
                Quat::from_rotation_y(0.4),
                Vec3::new(0.01, -0.02, 0.03),
            ),
            seat_n: Some(1.05),
            ..Edit::default()
        };
        save_edits(&dir, &edit).unwrap();
        let back = load_edits(&dir).unwrap().unwrap();
        assert!(back.object_edit.abs_diff_eq(edit.object_edit, 1e-6));
        assert_eq!(back.seat_n, edit.seat_n);
        assert!(back.hands.is_empty());
        // Finger edits and locks survive the file exactly (f32 → f64 → f32).
        let mut fingers = edit;
        let r = [Vec3::new(0.1, -0.2, 0.3), Vec3::new(0.7, 0.0, 0.01), Vec3::new(-0.4, 0.5, 1.0e-7)];
        fingers.hands.finger_mut(Side::Left, Finger::Thumb).rotations = Some(r);
        fingers.hands.finger_mut(Side::Right, Finger::Pinky).locked = true;
        fingers.hands.hand_mut(Side::Right).wrist_locked = true;
        save_edits(&dir, &fingers).unwrap();
        let back = load_edits(&dir).unwrap().unwrap();
        assert_eq!(back.hands, fingers.hands);
        save_edits(&dir, &edit).unwrap();
        std::fs::write(dir.join(EDITS_FILE), "{\"mine\": true}").unwrap();
        assert!(matches!(save_edits(&dir, &edit), Err(EditsFileError::NotOurs { .. })));
        assert_eq!(std::fs::read_to_string(dir.join(EDITS_FILE)).unwrap(), "{\"mine\": true}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn absurd_edits_are_refused_with_every_field_and_a_bom_is_fine() {
        let dir = std::env::temp_dir().join(format!("grasphoi-edits-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let write = |text: &str| std::fs::write(dir.join(EDITS_FILE), text).unwrap();
        write(
            "\u{feff}{ \"generator\": \"grasphoi\", \"format\": 1, \"object_edit\": \
             { \"rotation_xyzw\": [0, 0, 0, 1], \"translation_m\": [0.01, 0, 0] }, \"seat_n\": 1.02 }",
        );
        assert_eq!(load_edits(&dir).unwrap().unwrap().seat_n, Some(1.02));
        write(
            "{ \"generator\": \"grasphoi\", \"format\": 1, \"object_edit\": \
             { \"rotation_xyzw\": [0, 0, 0, 1e30], \"translation_m\": [5000, 0, 0] }, \"seat_n\": 1e300 }",
        );
        let message = load_edits(&dir).unwrap_err().to_string();
        for field in ["seat_n", "object_edit.translation_m", "object_edit.rotation_xyzw", EDITS_FILE] {
            assert!(message.contains(field), "{field} in {message}");
        }
        write(
            "{ \"generator\": \"grasphoi\", \"format\": 1, \"object_edit\": \
             { \"rotation_xyzw\": [0, 0, 0, 1], \"translation_m\": [0, 0, 0] }, \"seat_n\": null, \
             \"fingers\": [ { \"side\": \"middle\", \"finger\": \"index\" }, \
             { \"side\": \"left\", \"finger\": \"toe\" }, \
             { \"side\": \"left\", \"finger\": \"ring\", \"rotations\": [[1e9, 0, 0], [0, 0, 0], [0, 0, 0]] }, \
             { \"side\": \"right\", \"finger\": \"thumb\", \"locked\": true }, \
             { \"side\": \"right\", \"finger\": \"thumb\" } ], \"locked_wrists\": [\"up\"] }",
        );
        let message = load_edits(&dir).unwrap_err().to_string();
        for field in
            ["fingers[0].side", "fingers[1].finger", "fingers[2].rotations", "fingers[4]", "locked_wrists[0]"]
        {
            assert!(message.contains(field), "{field} in {message}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
