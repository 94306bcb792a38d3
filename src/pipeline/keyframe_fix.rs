//! `grasphoi fix`: the grasp of an animated character refined at chosen frames and written back
//! as rotation keys of the same animation ([`crate::io::gltf_anim`]).
//!
//! At each frame there is no photo, so the image stages do not apply: the prop's pose is the
//! animation's, and the body's pose is the rig's at that time ([`RigBinding::pose`]). The hands
//! refined are the ones named, or those with a hand-region vertex within
//! [`FixOptions::contact_distance_m`] of the prop. Contact is the nearest-surface rule of the
//! pipeline's pair fallback (palm vertices attracted to the surface, `nearest_surface`). The
//! refinement is the grasp fit
//! ([`crate::optim::grasp_fit`]) with the keypoint term off (weight 0: no keypoints, and the arm
//! projections are not anchored) and the object scale fixed at 1; its regulariser pulls every
//! refined joint towards the frame's animated pose (Eq. 10 with `R⁰` the animated rotations), so
//! the fix stays in character.
//!
//! The fit works in the scene's world frame moved by [`FIT_OFFSET_M`] along +z in front of a
//! nominal camera, so the (unweighted) projections stay finite; translations do not change the
//! rotations it finds.
//!
//! A prop parented below a joint of the rig (a hand bone) moves with it: then the chain from that
//! joint to the root keeps its animated rotations (the arms are held stiff in the fit, and the
//! carrier chain is reset to the animated pose afterwards), and only the fingers move.
//!
//! **Seating** ([`FixOptions::seat`], off by default: the artist placed the prop). Before the
//! refinement, the prop is moved by `t d` (its size never changes): a 1-D version of the seat
//! stage's Eq. 6 ([`crate::pipeline::seat`]). The direction `d` is the palm normal reversed
//! (`pipeline::pairs::palm_of`'s mean normal of the palmar vertices, out of the palm), summed
//! over the contacting hands and normalised, so `t > 0` moves the prop toward the palm(s). The
//! other candidate, the prop's outward normal at the palm centre (`∇S` of its signed distance
//! there), was 5° from it on the demo scene (its pipeline result at the last key), but the palm centre
//! is the centroid of the wrist and knuckle joints, inside the hand, and for a prop held in a
//! curled hand its nearest surface point can lie on the side the fingers wrap, so that
//! direction depends on the prop's shape near the fingers. The palm normal is the hand's own
//! statement of where it holds the prop, whatever the prop's shape. With two hands on opposite
//! sides the directions cancel; below
//! [`SEAT_MIN_DIRECTION`] there is no direction and the prop is not moved. The data term is the
//! squared signed distance of each paired hand vertex (the nearest-surface pairs, or the palm
//! vertices when there are none) to the moved prop, `mean S(h_i − t d)²`: a distance to the
//! surface rather than to a fixed surface point, so the pairs beside the prop (fingers along a
//! can) do not hold it back. As in the seat stage: a first pass with `λ = 0` over
//! `t ∈ [−SEAT_RANGE_M, SEAT_RANGE_M]`; if a hand-region vertex is then deeper than
//! `seat.penetration_mm`, a second pass with `λ = seat.penetration_weight` and `L_pen(t)` the
//! mean squared depth of the hand-region vertices inside; then the trimmed pass, the pairs
//! within `seat.contact_gate_mm` of the surface at that `t` re-deciding it over `t ±` the gate
//! (with the penetration term when the second pass ran). The searches are the seat stage's own
//! ([`crate::pipeline::seat::grid_search_linear`], [`crate::pipeline::seat::penetration_by`]).
//! The offset is reported per frame and written into the prop's translation keys (blended over
//! `±K` frames like the rotations); an editor may give it instead ([`FixOptions::seat_offsets_mm`]).
//!
//! `blend K` spreads each joint's correction `Δ = R'_f R_fᵀ` (node-local) over the frames
//! `f ± k`, `k ≤ K`, as `slerp(1, Δ, 1 − k/(K+1)) R_{f±k}`, so the fix does not pop.

use glam::{Affine3A, Quat, Vec2, Vec3};

use crate::body::{BodyModel, BodyPose, Side};
use crate::camera::CameraIntrinsics;
use crate::geometry::{MeshSdf, SdfGrid, SdfGridOptions, SurfacePoint, TriMesh};
use crate::io::gltf_anim::{AnimatedScene, RigBinding, TIME_EPSILON, TrsPath, slerp_shortest};
use crate::metrics::report::{HandObjectReport, hand_object_report};
use crate::optim::grasp_fit::{GraspFitInputs, GraspFitOptions, RefineHand, fit_grasp};
use crate::pipeline::config::SeatConfig;
use crate::pipeline::seat::{grid_search_linear, penetration_by};

/// The fit's frame: the world moved this far along +z, in front of the nominal camera.
pub const FIT_OFFSET_M: f32 = 10.0;

/// The arms' regulariser weight when the prop is carried by a joint (the fit's default is 0.5).
pub const CARRIED_REG_ARMS: f64 = 1e4;

/// Node-local rotations closer than this (quaternion components) are unchanged.
pub const KEY_EPSILON: f32 = 1e-6;

/// Seating searches the prop's offset over `±` this (metres).
pub const SEAT_RANGE_M: f64 = 0.02;

/// Below this length the summed palm directions are taken to cancel: no seating direction.
pub const SEAT_MIN_DIRECTION: f32 = 0.25;

/// Which frames to fix.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameChoice {
    /// These frames.
    Frames(Vec<i64>),
    /// Every frame with a key on the hands' joints or on the prop.
    Keyframes,
}

impl FrameChoice {
    /// `42`, `30..60` (both ends included) or `keyframes`.
    pub fn parse(text: &str) -> Option<Self> {
        if text == "keyframes" {
            return Some(Self::Keyframes);
        }
        if let Some((a, b)) = text.split_once("..") {
            let (a, b) = (a.trim().parse::<i64>().ok()?, b.trim().parse::<i64>().ok()?);
            return (a <= b && b - a <= 100_000).then(|| Self::Frames((a..=b).collect()));
        }
        text.trim().parse::<i64>().ok().map(|f| Self::Frames(vec![f]))
    }
}

/// Which hands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HandChoice {
    Right,
    Left,
    Both,
    /// The hands near the prop at each frame.
    Near,
}

/// How to fix.
#[derive(Clone, Debug)]
pub struct FixOptions {
    pub frames: FrameChoice,
    pub hands: HandChoice,
    /// The prop node's name; `None`: the scene's one unskinned mesh node.
    pub prop: Option<String>,
    pub blend: u32,
    pub fps: f32,
    /// A hand is near the prop when a hand-region vertex is this close (metres).
    pub contact_distance_m: f32,
    /// Hand vertices within this distance of the prop (or inside it) are paired with their
    /// nearest surface point (metres).
    pub pair_distance_m: f32,
    pub fit: GraspFitOptions,
    /// Write the corrected channels as a new animation of this name, the file's own untouched.
    pub new_animation: Option<String>,
    /// Seat the prop against the hands before the refinement (module docs). Off by default.
    pub seat: bool,
    /// With `seat`: the offset (mm, toward the palm) to use at these frames instead of the
    /// search's, sorted by frame (an editor's edit).
    pub seat_offsets_mm: Vec<(i64, f64)>,
    /// The seat stage's settings seating uses (penetration threshold and weight, contact gate,
    /// grid levels, trimmed pass's minimum pairs).
    pub seat_config: SeatConfig,
}

impl Default for FixOptions {
    fn default() -> Self {
        let mut fit = GraspFitOptions::default();
        fit.fine.weights.kp = 0.0;
        fit.coarse.weights.kp = 0.0;
        fit.object_scale = (1.0, 1.0);
        // The artist's tolerance is tighter than a photo's: 0.5 mm of compliance, and the
        // pipeline's stronger penetration weights (`RefineConfig`: 3e4 → 1.5e6 instead of the
        // paper's 3e3 → 1.5e4), so no vertex is left more than 2 mm deep.
        fit.penetration_epsilon_mm = 0.5;
        let refine = super::config::RefineConfig::default();
        fit.fine.weights.pen = refine.w_penetration;
        fit.fine.late_penetration = refine.w_penetration_late;
        Self {
            frames: FrameChoice::Keyframes,
            hands: HandChoice::Near,
            prop: None,
            blend: 0,
            fps: 24.0,
            contact_distance_m: 0.02,
            pair_distance_m: 0.005,
            fit,
            new_animation: None,
            seat: false,
            seat_offsets_mm: Vec::new(),
            // The penetration pass engages at the fit's compliance, not a photo's 2 mm.
            seat_config: SeatConfig { penetration_mm: 0.5, ..SeatConfig::default() },
        }
    }
}

/// The frames within `blend` of a fixed `frame` (inside `first..=last`, not fixed themselves)
/// with the weight of the fix's correction there, falling linearly to zero past the last.
fn blend_weights(frame: i64, blend: u32, (first, last): (i64, i64), fixed: &[i64]) -> Vec<(i64, f32)> {
    let mut out = Vec::new();
    for k in 1..=i64::from(blend) {
        let w = 1.0 - k as f32 / (blend as f32 + 1.0);
        for f in [frame - k, frame + k] {
            if f >= first && f <= last && !fixed.contains(&f) {
                out.push((f, w));
            }
        }
    }
    out
}

/// Why a fix cannot be made; nothing is written then.
#[derive(Debug, thiserror::Error)]
pub enum FixError {
    #[error("{0}")]
    Anim(#[from] crate::io::gltf_anim::AnimError),
    #[error("{0}")]
    Body(#[from] crate::body::BodyError),
    #[error(
        "{path}: the rig has no complete {side} hand (wrist and 15 finger joints); see grasphoi rig-check"
    )]
    NoHand { path: String, side: &'static str },
    #[error("{path}: no prop: no mesh node named {name:?} (mesh nodes without a skin: {candidates})")]
    NoProp { path: String, name: String, candidates: String },
    #[error("{path}: {count} mesh nodes could be the prop ({candidates}): name one with --prop")]
    ManyProps { path: String, count: usize, candidates: String },
    #[error("{path}: frame {frame} is outside the animation (frames {first} to {last} at {fps} fps)")]
    FrameOutside { path: String, frame: i64, first: i64, last: i64, fps: f32 },
    #[error("{path}: no frame to fix (the hands and the prop hold no keys)")]
    NoFrames { path: String },
    #[error("frame {frame}: {message}")]
    Fit { frame: i64, message: String },
    #[error(
        "seating writes the prop's translation keys into the file's animation: it cannot be combined with a new animation"
    )]
    SeatNewAnimation,
}

/// Hand–prop metrics of one hand at one frame, before and after.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct HandFix {
    pub side: Side,
    pub before: HandObjectReport,
    pub after: HandObjectReport,
}

impl HandFix {
    /// "CPP a → b %, PD … mm (max …), IV … cm³": the metrics before → after, in ASCII
    /// (`->`, `cm3`) when the font at hand has no arrows.
    pub fn before_after(&self, ascii: bool) -> String {
        let (a, b) = (&self.before, &self.after);
        let (to, cm3) = if ascii { ("->", "cm3") } else { ("→", "cm³") };
        format!(
            "CPP {:.1} {to} {:.1} %, PD {:.2} {to} {:.2} mm (max {:.2} {to} {:.2}), IV {:.2} {to} {:.2} {cm3}",
            a.cpp_percent,
            b.cpp_percent,
            a.pd_mean_mm,
            b.pd_mean_mm,
            a.pd_max_mm,
            b.pd_max_mm,
            a.iv_cm3,
            b.iv_cm3
        )
    }
}

/// One fixed frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FrameFix {
    pub frame: i64,
    pub time_s: f32,
    pub hands: Vec<HandFix>,
    /// Joints whose keys changed at this frame.
    pub changed_joints: Vec<String>,
    /// How the prop was seated (with seating on and a hand near the prop).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seat: Option<SeatMove>,
}

/// The seating of one frame: the prop moved by `offset_mm` along `direction`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SeatMove {
    /// The prop's move toward the palm(s), mm (negative: away from them).
    pub offset_mm: f64,
    /// What the search found, when the offset was given instead (an editor's edit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub searched_mm: Option<f64>,
    /// Unit direction (world) of a positive offset: the prop's outward normal at the palm(s).
    pub direction: [f32; 3],
    /// Hand vertices in the data term (the pairs, or the palm vertices when no hand has pairs).
    pub points_used: usize,
    /// True when the palm vertices stood in for pairs.
    pub nearest_surface: bool,
    pub second_pass: bool,
    /// Points the trimmed pass kept (0 when it did not run).
    pub trimmed_points: usize,
    /// Deepest hand-region vertex inside the prop, mm: before and after the move.
    pub max_penetration_mm_before: f64,
    pub max_penetration_mm: f64,
}

impl SeatMove {
    /// "moved 3.2 mm toward the palm".
    pub fn describe(&self) -> String {
        let given = if self.searched_mm.is_some() { " (given)" } else { "" };
        if self.offset_mm >= 0.0 {
            format!("moved {:.1} mm toward the palm{given}", self.offset_mm)
        } else {
            format!("moved {:.1} mm away from the palm{given}", -self.offset_mm)
        }
    }
}

/// What seating searches over at one frame (the fit's frame).
struct SeatProblem<'a> {
    sdf: &'a SdfGrid,
    /// Paired hand vertices (or palm vertices when there are none).
    points: Vec<Vec3>,
    nearest_surface: bool,
    /// Every hand-region vertex of the contacting hands.
    region: Vec<Vec3>,
    /// Each contacting hand's palm normal (unit, out of the palm).
    palm_normals: Vec<Vec3>,
}

/// Seats the prop along the palms' direction (module docs); `None` when there is no direction
/// or nothing to seat on. `given_m`: the offset to use instead of the search's.
fn seat_along(problem: &SeatProblem<'_>, given_m: Option<f64>, config: &SeatConfig) -> Option<SeatMove> {
    let sdf = problem.sdf;
    // Toward the palms: against their normals.
    let sum: Vec3 = problem.palm_normals.iter().map(|&n| -n).sum();
    let count = problem.palm_normals.len().max(1) as f32;
    if problem.points.is_empty() || sum.length() / count < SEAT_MIN_DIRECTION {
        return None;
    }
    let d = sum.normalize();
    let at = |p: Vec3, t: f64| sdf.value(p - t as f32 * d);
    let data = |points: &[Vec3], t: f64| {
        points.iter().map(|&p| f64::from(at(p, t)).powi(2)).sum::<f64>() / points.len().max(1) as f64
    };
    let pen = |t: f64| penetration_by(&problem.region, |p| at(p, t));
    let levels = config.grid_levels.max(1);
    let (t_first, _) = grid_search_linear(-SEAT_RANGE_M, SEAT_RANGE_M, levels, |t| data(&problem.points, t));
    let mut t = t_first;
    let second_pass = 1e3 * pen(t_first).0 > config.penetration_mm;
    let w = if second_pass { config.penetration_weight } else { 0.0 };
    let penalised = |points: &[Vec3], t: f64| data(points, t) + if w > 0.0 { w * pen(t).1 } else { 0.0 };
    if second_pass {
        (t, _) = grid_search_linear(-SEAT_RANGE_M, SEAT_RANGE_M, levels, |t| penalised(&problem.points, t));
    }
    let gate = config.contact_gate_mm * 1e-3;
    let mut trimmed_points = 0;
    if gate > 0.0 && !problem.nearest_surface {
        let kept: Vec<Vec3> =
            problem.points.iter().copied().filter(|&p| f64::from(at(p, t)).abs() <= gate).collect();
        if kept.len() >= config.trim_min_pairs.max(1) as usize {
            (t, _) = grid_search_linear(t - gate, t + gate, levels, |t| penalised(&kept, t));
            trimmed_points = kept.len();
        }
    }
    let searched = t;
    let t = given_m.unwrap_or(searched);
    Some(SeatMove {
        offset_mm: 1e3 * t,
        searched_mm: given_m.map(|_| 1e3 * searched),
        direction: d.to_array(),
        points_used: problem.points.len(),
        nearest_surface: problem.nearest_surface,
        second_pass,
        trimmed_points,
        max_penetration_mm_before: 1e3 * pen(0.0).0,
        max_penetration_mm: 1e3 * pen(t).0,
    })
}

/// What [`fix_scene`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FixReport {
    pub prop: String,
    pub map: String,
    pub animation: String,
    pub frames: Vec<FrameFix>,
    /// Rotation keys written (blended frames included).
    pub keys_written: usize,
    /// The prop's translation keys written by seating (blended frames included).
    #[serde(skip_serializing_if = "is_zero")]
    pub translation_keys_written: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The prop node: the named one, or the only mesh node without a skin.
pub fn prop_node(scene: &AnimatedScene, name: Option<&str>) -> Result<usize, FixError> {
    let skinned: Vec<bool> = {
        let skins = scene.json["nodes"].as_array().cloned().unwrap_or_default();
        skins.iter().map(|n| n.get("skin").is_some()).collect()
    };
    let candidates: Vec<usize> = (0..scene.nodes.len())
        .filter(|&n| scene.meshes[n].is_some() && !skinned.get(n).copied().unwrap_or(false))
        .collect();
    let list = || candidates.iter().map(|&n| format!("{:?}", scene.names[n])).collect::<Vec<_>>().join(", ");
    let path = scene.path.display().to_string();
    match name {
        Some(name) => scene
            .names
            .iter()
            .position(|n| n == name)
            .filter(|&n| scene.meshes[n].is_some())
            .ok_or_else(|| FixError::NoProp { path, name: name.to_owned(), candidates: list() }),
        None => match candidates.as_slice() {
            [one] => Ok(*one),
            [] => Err(FixError::NoProp { path, name: String::new(), candidates: "none".into() }),
            many => Err(FixError::ManyProps { path, count: many.len(), candidates: list() }),
        },
    }
}

/// The nearest-surface pairs of a hand: each region vertex inside the prop or within
/// `max_distance` of it whose normal faces the surface (inside: any), paired with its closest
/// surface point, so penetrating vertices are pulled out to the surface and hovering ones onto
/// it.
fn surface_pairs(
    region: &[u32],
    positions: &[Vec3],
    normals: &[Vec3],
    prop: &TriMesh,
    sdf: &MeshSdf,
    max_distance: f32,
) -> Vec<(u32, SurfacePoint)> {
    region
        .iter()
        .filter_map(|&v| {
            let p = positions[v as usize];
            let q = sdf.query(p);
            if q.distance > max_distance {
                return None;
            }
            if q.distance > 0.0 && normals[v as usize].dot(q.closest.point - p) <= 0.0 {
                return None;
            }
            Some((v, surface_point(prop, q.closest.face, q.closest.point)))
        })
        .collect()
}

/// `point` on face `face` of `mesh` as barycentric weights of its corners.
fn surface_point(mesh: &TriMesh, face: u32, point: Vec3) -> SurfacePoint {
    let t = mesh.triangles[face as usize];
    let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
    let (v0, v1, v2) = (b - a, c - a, point - a);
    let (d00, d01, d11, d20, d21) = (v0.dot(v0), v0.dot(v1), v1.dot(v1), v2.dot(v0), v2.dot(v1));
    let den = d00 * d11 - d01 * d01;
    let (v, w) = if den.abs() > f32::EPSILON * d00.max(d11).max(1e-12) {
        ((d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den)
    } else {
        (0.0, 0.0)
    };
    let mut wts = [1.0 - v - w, v, w].map(|x| x.max(0.0));
    let sum: f32 = wts.iter().sum();
    if sum > 0.0 {
        wts = wts.map(|x| x / sum);
    } else {
        wts = [1.0, 0.0, 0.0];
    }
    SurfacePoint { vertices: t, weights: wts }
}

/// The hand-region submesh of a posed body.
fn hand_mesh(model: &BodyModel, body: &TriMesh, side: Side) -> TriMesh {
    body.submesh(&model.hand_region(side))
}

/// The frame nearest time `t` (seconds).
pub fn frame_of(t: f32, fps: f32) -> i64 {
    (t * fps).round() as i64
}

/// Refines the chosen frames of `scene` and returns the fixed GLB and the report.
pub fn fix_scene(
    scene: &AnimatedScene,
    rig: &RigBinding,
    options: &FixOptions,
) -> Result<(Vec<u8>, FixReport), FixError> {
    let path = scene.path.display().to_string();
    let model = &rig.model;
    let sides: Vec<Side> = match options.hands {
        HandChoice::Right => vec![Side::Right],
        HandChoice::Left => vec![Side::Left],
        HandChoice::Both | HandChoice::Near => vec![Side::Left, Side::Right],
    };
    for &side in &sides {
        if options.hands != HandChoice::Near && !rig.check.hands_complete[side.index()] {
            return Err(FixError::NoHand { path: path.clone(), side: side.name() });
        }
    }
    if !rig.check.hands_complete.iter().any(|c| *c) {
        return Err(FixError::NoHand { path: path.clone(), side: "left or right" });
    }
    if options.seat && options.new_animation.is_some() {
        return Err(FixError::SeatNewAnimation);
    }
    let prop = prop_node(scene, options.prop.as_deref())?;
    let prop_local = scene.node_mesh(prop)?;
    let fps = options.fps;
    let (t0, t1) = scene.time_range();
    let (first, last) = (frame_of(t0, fps), frame_of(t1, fps));
    let frames: Vec<i64> = match &options.frames {
        FrameChoice::Frames(f) => f.clone(),
        FrameChoice::Keyframes => {
            let mut nodes = vec![prop];
            for &side in &sides {
                for j in model.hand_joints(side) {
                    nodes.push(rig.joint_nodes[j]);
                }
            }
            let mut f: Vec<i64> = scene.key_times(&nodes).into_iter().map(|t| frame_of(t, fps)).collect();
            f.dedup();
            f
        }
    };
    if frames.is_empty() {
        return Err(FixError::NoFrames { path });
    }
    if let Some(&frame) = frames.iter().find(|&&f| f < first || f > last) {
        return Err(FixError::FrameOutside { path, frame, first, last, fps });
    }

    // A prop carried by a joint (parented to a hand bone) moves with that joint's chain: the
    // chain from the carrier to the root keeps its rotations, and the arms are held stiff.
    let mut joint_of_node = vec![None; scene.nodes.len()];
    for (m, &n) in rig.joint_nodes.iter().enumerate() {
        joint_of_node[n] = Some(m);
    }
    let mut carrier = None;
    let mut up = scene.parents[prop];
    while let Some(n) = up {
        if let Some(m) = joint_of_node[n] {
            carrier = Some(m);
            break;
        }
        up = scene.parents[n];
    }
    let mut locked = Vec::new();
    let mut j = carrier;
    while let Some(m) = j {
        locked.push(m);
        j = model.parents[m];
    }
    let mut fit_options = options.fit;
    if carrier.is_some() {
        fit_options.reg_arms = fit_options.reg_arms.max(CARRIED_REG_ARMS);
    }
    let camera = CameraIntrinsics { fx: 1000.0, fy: 1000.0, cx: 500.0, cy: 500.0, width: 1000, height: 1000 };
    let offset = Vec3::new(0.0, 0.0, FIT_OFFSET_M);
    let mut keys: Vec<(usize, Vec<(f32, Quat)>)> = Vec::new();
    let mut add_key = |node: usize, t: f32, q: Quat| {
        let slot = match keys.iter().position(|(n, _)| *n == node) {
            Some(i) => i,
            None => {
                keys.push((node, Vec::new()));
                keys.len() - 1
            }
        };
        let list = &mut keys[slot].1;
        list.retain(|(u, _)| (u - t).abs() >= TIME_EPSILON);
        list.push((t, q));
    };
    let mut translation_keys: Vec<(f32, Vec3)> = Vec::new();
    let mut add_translation = |t: f32, v: Vec3| {
        translation_keys.retain(|(u, _)| (u - t).abs() >= TIME_EPSILON);
        translation_keys.push((t, v));
    };
    let mut report_frames = Vec::new();
    for &frame in &frames {
        let t = frame as f32 / fps;
        let trs = scene.trs_at(t);
        let pose = rig.pose(scene, &trs);
        let world = scene.world(&trs);
        let prop_world = Affine3A::from_mat4(world[prop]);
        let prop_mesh = TriMesh::new(
            prop_local.positions.iter().map(|p| prop_world.transform_point3(*p)).collect(),
            prop_local.triangles.clone(),
        );
        let body = model.pose_mesh(&pose);
        let near = |side: Side| -> bool {
            let Ok(sdf) = MeshSdf::new(&prop_mesh) else { return false };
            model
                .hand_region(side)
                .iter()
                .any(|&v| sdf.signed_distance(body.positions[v as usize]) <= options.contact_distance_m)
        };
        let hands: Vec<Side> = sides
            .iter()
            .copied()
            .filter(|&s| rig.check.hands_complete[s.index()])
            .filter(|&s| options.hands != HandChoice::Near || near(s))
            .collect();
        let before: Vec<HandObjectReport> = hands
            .iter()
            .map(|&s| hand_object_report(&hand_mesh(model, &body, s), &prop_mesh))
            .collect::<Result<_, _>>()
            .map_err(|e| FixError::Fit { frame, message: e.to_string() })?;
        if hands.is_empty() {
            report_frames.push(FrameFix {
                frame,
                time_s: t,
                hands: Vec::new(),
                changed_joints: Vec::new(),
                seat: None,
            });
            continue;
        }
        // The fit's frame.
        let shifted = BodyPose { translation: pose.translation + offset, ..pose.clone() };
        let fit_skel = model.forward(&shifted);
        let fit_body = model.posed_mesh(&fit_skel);
        let normals = fit_body.vertex_normals();
        let fit_error = |what: &str, e: crate::geometry::MeshError| FixError::Fit {
            frame,
            message: format!("the prop's {what}: {e}"),
        };
        // The prop in the fit's frame moved by `shift`, its distance fields, and the hands'
        // pairs and palms against it.
        let prepare = |shift: Vec3| -> Result<_, FixError> {
            let fit_object = TriMesh::new(
                prop_mesh.positions.iter().map(|p| *p + offset + shift).collect(),
                prop_mesh.triangles.clone(),
            );
            let sdf = SdfGrid::build(&fit_object, SdfGridOptions::default())
                .map_err(|e| fit_error("distance field", e))?;
            let fit_sdf = MeshSdf::new(&fit_object).map_err(|e| fit_error("mesh", e))?;
            let refine_hands: Vec<(RefineHand, Option<Vec3>)> = hands
                .iter()
                .map(|&side| {
                    let region = model.hand_region(side);
                    let pairs = surface_pairs(
                        &region,
                        &fit_body.positions,
                        &normals,
                        &fit_object,
                        &fit_sdf,
                        options.pair_distance_m,
                    );
                    let palm =
                        super::pairs::palm_of(model, &fit_skel, side, &region, &fit_body.positions, &normals);
                    let normal = palm.as_ref().map(|p| p.normal);
                    let hand = RefineHand {
                        side,
                        keypoints: [Vec2::ZERO; 21],
                        confidences: [0.0; 21],
                        nearest_surface: pairs.is_empty(),
                        pairs,
                        palm_vertices: palm.map(|p| p.vertices).unwrap_or_default(),
                        // An animated frame has no keypoints to tell an open finger that should
                        // touch from one the artist left open: nothing is closed.
                        closing_fingers: Vec::new(),
                        closing_palm: false,
                    };
                    (hand, normal)
                })
                .collect();
            Ok((fit_object, sdf, refine_hands))
        };
        let (mut fit_object, mut sdf, mut prepared) = prepare(Vec3::ZERO)?;
        let mut seat = None;
        let mut shift = Vec3::ZERO;
        if options.seat {
            let at = |v: &u32| fit_body.positions[*v as usize];
            let mut points: Vec<Vec3> =
                prepared.iter().flat_map(|(h, _)| h.pairs.iter().map(|(v, _)| at(v))).collect();
            let nearest_surface = points.is_empty();
            if nearest_surface {
                points = prepared.iter().flat_map(|(h, _)| h.palm_vertices.iter().map(at)).collect();
            }
            let problem = SeatProblem {
                sdf: &sdf,
                points,
                nearest_surface,
                region: hands.iter().flat_map(|&s| model.hand_region(s)).map(|v| at(&v)).collect(),
                palm_normals: prepared.iter().filter_map(|(_, n)| *n).collect(),
            };
            let given = options.seat_offsets_mm.iter().find(|(f, _)| *f == frame).map(|(_, mm)| 1e-3 * mm);
            seat = seat_along(&problem, given, &options.seat_config);
            if let Some(m) = &seat
                && m.offset_mm != 0.0
            {
                shift = Vec3::from(m.direction) * (1e-3 * m.offset_mm) as f32;
                (fit_object, sdf, prepared) = prepare(shift)?;
            }
        }
        let seated_prop = TriMesh::new(
            prop_mesh.positions.iter().map(|p| *p + shift).collect(),
            prop_mesh.triangles.clone(),
        );
        let refine_hands: Vec<RefineHand> = prepared.into_iter().map(|(h, _)| h).collect();
        let inputs = GraspFitInputs {
            model,
            pose: &shifted,
            camera: &camera,
            object: &fit_object,
            sdf: &sdf,
            sdf_scale: 1.0,
            hands: &refine_hands,
        };
        let fit =
            fit_grasp(&inputs, &fit_options).map_err(|e| FixError::Fit { frame, message: e.to_string() })?;
        let mut fixed = BodyPose { translation: pose.translation, ..fit.pose };
        for &m in &locked {
            fixed.rotations[m] = pose.rotations[m];
        }
        let fixed_body = model.pose_mesh(&fixed);
        let after: Vec<HandObjectReport> = hands
            .iter()
            .map(|&s| hand_object_report(&hand_mesh(model, &fixed_body, s), &seated_prop))
            .collect::<Result<_, _>>()
            .map_err(|e| FixError::Fit { frame, message: e.to_string() })?;
        let old_local: Vec<Quat> = rig.joint_nodes.iter().map(|&n| trs[n].rotation).collect();
        let new_local = rig.node_rotations(scene, &trs, &fixed);
        let mut changed = Vec::new();
        for (m, &n) in rig.joint_nodes.iter().enumerate() {
            let (a, b) = (old_local[m], new_local[m]);
            if (glam::Vec4::from(a) - glam::Vec4::from(b)).abs().max_element() <= KEY_EPSILON {
                continue;
            }
            changed.push(model.joint_names[m].clone());
            // A key added between keys would move the frames up to its neighbours; keys one
            // frame either side hold them where they were.
            if scene.rotation_channel(n).is_some_and(|c| c.key_at(t).is_none()) {
                for f in [frame - 1, frame + 1] {
                    let tf = f as f32 / fps;
                    let keyed = scene.rotation_channel(n).is_some_and(|c| c.key_at(tf).is_some());
                    if f >= first && f <= last && !frames.contains(&f) && !keyed {
                        add_key(n, tf, scene.trs_at(tf)[n].rotation);
                    }
                }
            }
            add_key(n, t, b);
            let delta = (b * a.inverse()).normalize();
            for (f, w) in blend_weights(frame, options.blend, (first, last), &frames) {
                let tf = f as f32 / fps;
                let old = scene.trs_at(tf)[n].rotation;
                let q = (slerp_shortest(Quat::IDENTITY, delta, w) * old).normalize();
                add_key(n, tf, if q.dot(old) < 0.0 { -q } else { q });
            }
        }
        if shift != Vec3::ZERO {
            // The prop's move, in its parent's frame, keyed at the frame and blended over ±K.
            let local_move = |trs: &[crate::io::gltf_anim::Trs], w: f32| {
                let parent = scene.parents[prop].map_or(glam::Mat4::IDENTITY, |p| scene.world(trs)[p]);
                trs[prop].translation + parent.inverse().transform_vector3(w * shift)
            };
            add_translation(t, local_move(&trs, 1.0));
            let channel = scene.channel_of(prop, TrsPath::Translation);
            let keyed = |tf: f32| channel.is_some_and(|c| c.key_at(tf).is_some());
            if channel.is_some() && !keyed(t) {
                for f in [frame - 1, frame + 1] {
                    let tf = f as f32 / fps;
                    if f >= first && f <= last && !frames.contains(&f) && !keyed(tf) {
                        add_translation(tf, scene.trs_at(tf)[prop].translation);
                    }
                }
            }
            for (f, w) in blend_weights(frame, options.blend, (first, last), &frames) {
                let tf = f as f32 / fps;
                add_translation(tf, local_move(&scene.trs_at(tf), w));
            }
        }
        report_frames.push(FrameFix {
            frame,
            time_s: t,
            seat,
            hands: hands
                .iter()
                .zip(before.into_iter().zip(after))
                .map(|(&side, (before, after))| HandFix { side, before, after })
                .collect(),
            changed_joints: changed,
        });
    }
    let keys_written = keys.iter().map(|(_, k)| k.len()).sum();
    for (_, k) in &mut keys {
        k.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let mut glb = scene.write_rotation_keys(&keys, 1.0 / fps, options.new_animation.as_deref())?;
    let translation_written = translation_keys.len();
    if !translation_keys.is_empty() {
        translation_keys.sort_by(|a, b| a.0.total_cmp(&b.0));
        let rotated = AnimatedScene::from_bytes(glb, &scene.path, None)?;
        glb = rotated.write_translation_keys(&[(prop, translation_keys)], 1.0 / fps)?;
    }
    Ok((
        glb,
        FixReport {
            prop: scene.names[prop].clone(),
            map: rig.check.map.clone(),
            animation: scene.animation_name.clone(),
            frames: report_frames,
            keys_written,
            translation_keys_written: translation_written,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_parse_as_one_a_range_or_the_keyframes() {
        assert_eq!(FrameChoice::parse("42"), Some(FrameChoice::Frames(vec![42])));
        assert_eq!(FrameChoice::parse("3..5"), Some(FrameChoice::Frames(vec![3, 4, 5])));
        assert_eq!(FrameChoice::parse("keyframes"), Some(FrameChoice::Keyframes));
        assert_eq!(FrameChoice::parse("5..3"), None);
        assert_eq!(FrameChoice::parse("0..9999999"), None);
        assert_eq!(FrameChoice::parse("x"), None);
    }

    #[test]
    fn a_surface_point_is_its_barycentric_mean() {
        let mesh = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 2]]);
        let p = Vec3::new(0.2, 0.3, 0.0);
        let s = surface_point(&mesh, 0, p);
        assert!((s.weights.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let back: Vec3 = s.vertices.iter().zip(s.weights).map(|(&v, w)| w * mesh.positions[v as usize]).sum();
        assert!(back.abs_diff_eq(p, 1e-6), "{back}");
    }

    #[test]
    fn pairs_take_inside_and_facing_vertices_near_the_surface() {
        // A unit cube's face at z = 0.5; vertices inside, hovering facing it, hovering facing
        // away, and far.
        let cube = TriMesh::new(
            vec![
                Vec3::new(-0.5, -0.5, -0.5),
                Vec3::new(0.5, -0.5, -0.5),
                Vec3::new(0.5, 0.5, -0.5),
                Vec3::new(-0.5, 0.5, -0.5),
                Vec3::new(-0.5, -0.5, 0.5),
                Vec3::new(0.5, -0.5, 0.5),
                Vec3::new(0.5, 0.5, 0.5),
                Vec3::new(-0.5, 0.5, 0.5),
            ],
            vec![
                [0, 2, 1],
                [0, 3, 2],
                [4, 5, 6],
                [4, 6, 7],
                [0, 1, 5],
                [0, 5, 4],
                [1, 2, 6],
                [1, 6, 5],
                [2, 3, 7],
                [2, 7, 6],
                [3, 0, 4],
                [3, 4, 7],
            ],
        );
        let sdf = MeshSdf::new(&cube).unwrap();
        let positions = [
            Vec3::new(0.0, 0.0, 0.498),
            Vec3::new(0.1, 0.0, 0.503),
            Vec3::new(-0.1, 0.0, 0.503),
            Vec3::new(0.0, 0.0, 0.6),
        ];
        let normals = [Vec3::Z, Vec3::NEG_Z, Vec3::Z, Vec3::NEG_Z];
        let pairs = surface_pairs(&[0, 1, 2, 3], &positions, &normals, &cube, &sdf, 0.005);
        let taken: Vec<u32> = pairs.iter().map(|p| p.0).collect();
        assert_eq!(taken, vec![0, 1]);
        for (v, s) in &pairs {
            let on = s.at(&cube.positions).unwrap();
            assert!((on.z - 0.5).abs() < 1e-5 && (on.x - positions[*v as usize].x).abs() < 1e-5, "{on}");
        }
    }
}
