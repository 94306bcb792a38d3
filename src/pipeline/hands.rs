//! Stage 2, hand assembly (paper §3.1, S1.4, S2.3).
//!
//! For each hand of the bundle:
//! 1. Its box is assigned to the left or right body hand by overlap with the projected hand
//!    regions of the body estimate (a disagreement with the stated side is a warning; the overlap
//!    decides).
//! 2. The elbow rotation is fitted (Adam, 60 iterations, lr 1e-2) so the projected wrist joint
//!    meets the keypoint wrist: `L = ‖π(g_wrist) − k_0‖²` in pixels².
//! 3. The MANO finger rotations are copied into the hand joints and the wrist rotation is set from
//!    the MANO global orientation by Eq. 1 ([`crate::body::BodyModel::apply_mano`]).
//! 4. The wrist rotation is refitted (Adam, 100 iterations, lr 3e-2) on the reprojection of the 15
//!    finger joints: `L = Σ c_i ‖π(g_i) − k_i‖²`, `c_i` the keypoint confidences.
//!
//! Gradients are analytic: the projection's Jacobian times the body model's vector–Jacobian
//! product ([`crate::body::BodyModel::pose_vjp`]).

use glam::{Vec2, Vec3};

use super::config::HandsConfig;
use super::{StageError, StageId, Warning};
use crate::body::{BodyModel, BodyPose, Joint, PosedSkeleton, Side, SkinnedPoint};
use crate::camera::CameraIntrinsics;
use crate::io::manifest::HandEntry;
use crate::optim::adam::Adam;

pub use crate::body::layout::FINGER_JOINT_KEYPOINTS;

/// One assembled hand.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AssembledHand {
    /// Index of the hand in the bundle's `hands`.
    pub entry: usize,
    pub side: Side,
    /// Intersection over union of the hand box with the projected body hand it was assigned to.
    pub box_iou: f64,
    /// Wrist reprojection error (px) before and after the elbow fit.
    pub wrist_error_px: [f64; 2],
    /// RMS reprojection error (px) of the 15 finger joints before and after the wrist refit.
    pub finger_rms_px: [f64; 2],
}

#[derive(Clone, Debug, PartialEq)]
pub struct HandsOutput {
    /// The body with the assembled hands (elbows, wrists and fingers of the fitted sides).
    pub pose: BodyPose,
    pub hands: Vec<AssembledHand>,
}

/// `∂L/∂p` for `L = w ‖π(p) − k‖²`, and the loss; zero behind the camera.
fn reprojection_grad(camera: &CameraIntrinsics, p: Vec3, k: Vec2, w: f32) -> (f32, Vec3) {
    let Some(q) = camera.project(p) else { return (0.0, Vec3::ZERO) };
    let r = q - k;
    let (fx, fy, z) = (camera.fx as f32, camera.fy as f32, p.z);
    // ∂u/∂p = (fx/z, 0, −fx x/z²), ∂v/∂p = (0, fy/z, −fy y/z²).
    let du = Vec3::new(fx / z, 0.0, -fx * p.x / (z * z));
    let dv = Vec3::new(0.0, fy / z, -fy * p.y / (z * z));
    (w * r.length_squared(), 2.0 * w * (r.x * du + r.y * dv))
}

/// The reprojection loss of `points` against `targets` (with weights) and its gradient with
/// respect to the rotation of `joint`.
pub fn reprojection_loss_and_grad(
    model: &BodyModel,
    skel: &PosedSkeleton,
    camera: &CameraIntrinsics,
    points: &[SkinnedPoint],
    targets: &[(Vec2, f32)],
    joint: usize,
) -> (f64, Vec3) {
    let mut loss = 0.0;
    let mut d_points = Vec::with_capacity(points.len());
    for (&pt, &(k, w)) in points.iter().zip(targets) {
        let (l, g) = reprojection_grad(camera, model.point_position(skel, pt), k, w);
        loss += f64::from(l);
        d_points.push(g);
    }
    let grad = model.pose_vjp(skel, &[], &[], points, &d_points, &[joint]);
    (loss, grad.rotations[0])
}

/// What a rotation fit moves and where to: `joint` turns so that the skinned `points` project onto
/// `targets` (pixels, with weights).
struct RotationFit<'a> {
    joint: usize,
    points: &'a [SkinnedPoint],
    targets: &'a [(Vec2, f32)],
}

/// Adam on the rotation of `fit.joint` for `iterations` steps of rate `lr`, keeping the best
/// iterate; the loss before and at the best iterate.
fn fit_rotation(
    model: &BodyModel,
    pose: &mut BodyPose,
    camera: &CameraIntrinsics,
    fit: &RotationFit<'_>,
    iterations: u32,
    lr: f64,
) -> [f64; 2] {
    let RotationFit { joint, points, targets } = *fit;
    let mut theta: Vec<f64> = pose.rotations[joint].to_array().map(f64::from).to_vec();
    let mut adam = Adam::new(3, lr);
    let mut first = None;
    let mut best = (f64::INFINITY, theta.clone());
    for _ in 0..=iterations {
        pose.set_model_joint(joint, Vec3::new(theta[0] as f32, theta[1] as f32, theta[2] as f32));
        let skel = model.forward(pose);
        let (loss, g) = reprojection_loss_and_grad(model, &skel, camera, points, targets, joint);
        first.get_or_insert(loss);
        if loss < best.0 {
            best = (loss, theta.clone());
        }
        adam.step(&mut theta, &g.to_array().map(f64::from));
    }
    pose.set_model_joint(joint, Vec3::new(best.1[0] as f32, best.1[1] as f32, best.1[2] as f32));
    [first.unwrap_or(f64::NAN), best.0]
}

fn box_iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |x: [f64; 4]| (x[2] - x[0]).max(0.0) * (x[3] - x[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn projected_hand_box(
    model: &BodyModel,
    skel: &PosedSkeleton,
    camera: &CameraIntrinsics,
    side: Side,
) -> Option<[f64; 4]> {
    let mut pts = Vec::new();
    model.posed_vertices_of(skel, &model.hand_region(side), &mut pts);
    let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
    for p in pts {
        let q = camera.project(p)?;
        (lo, hi) = (lo.min(q), hi.max(q));
    }
    lo.is_finite().then(|| [f64::from(lo.x), f64::from(lo.y), f64::from(hi.x), f64::from(hi.y)])
}

/// Runs the stage on the body estimate `pose` (camera frame) and the bundle's hands.
pub fn assemble_hands(
    model: &BodyModel,
    pose: &BodyPose,
    camera: &CameraIntrinsics,
    entries: &[HandEntry],
    config: &HandsConfig,
    warnings: &mut Vec<Warning>,
) -> Result<HandsOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Hands, message);
    let mut pose = pose.clone();
    let skel = model.forward(&pose);
    let body_boxes: Vec<(Side, Option<[f64; 4]>)> = [Side::Left, Side::Right]
        .into_iter()
        .map(|s| (s, projected_hand_box(model, &skel, camera, s)))
        .collect();
    if body_boxes.iter().all(|(_, b)| b.is_none()) {
        return Err(err("the body's hands are behind the camera".into()));
    }
    // Assignment by overlap: with at most two boxes, try both pairings and keep the better total.
    let iou = |e: usize, s: Side| -> f64 {
        body_boxes
            .iter()
            .find(|(bs, _)| *bs == s)
            .and_then(|(_, b)| *b)
            .map_or(0.0, |b| box_iou(entries[e].bbox, b))
    };
    let stated = |e: usize| Side::from(entries[e].side);
    let sides: Vec<Side> = match entries.len() {
        0 => Vec::new(),
        1 => {
            let s = if iou(0, Side::Left) > iou(0, Side::Right) { Side::Left } else { Side::Right };
            // No overlap at all: keep what the bundle says.
            vec![if iou(0, Side::Left).max(iou(0, Side::Right)) > 0.0 { s } else { stated(0) }]
        }
        2 => {
            let straight = iou(0, Side::Left) + iou(1, Side::Right);
            let crossed = iou(0, Side::Right) + iou(1, Side::Left);
            if straight >= crossed { vec![Side::Left, Side::Right] } else { vec![Side::Right, Side::Left] }
        }
        n => return Err(err(format!("{n} hands in the bundle; at most one per side"))),
    };
    let mut hands = Vec::new();
    for (e, (&side, entry)) in sides.iter().zip(entries).enumerate() {
        if iou(e, Side::Left).max(iou(e, Side::Right)) <= 0.0 {
            let [x0, y0, x1, y1] = entry.bbox;
            let (w, h) = (f64::from(camera.width), f64::from(camera.height));
            let outside = x1 <= 0.0 || y1 <= 0.0 || x0 >= w || y0 >= h;
            warnings.push(Warning {
                stage: StageId::Hands,
                message: format!(
                    "hands[{e}]: its box {:?} {} no projected body hand: kept as the stated {side:?} hand",
                    entry.bbox,
                    if outside { "lies outside the image and overlaps" } else { "overlaps" }
                ),
            });
        }
        if side != stated(e) {
            warnings.push(Warning {
                stage: StageId::Hands,
                message: format!(
                    "hands[{e}] says {:?} but its box overlaps the body's {side:?} hand: assigned by overlap",
                    entry.side
                ),
            });
        }
        if entry.keypoints_2d.len() != 21 || entry.mano.hand_pose.len() != 15 {
            return Err(err(format!("hands[{e}]: needs 21 keypoints and 15 MANO rotations")));
        }
        let kps: Vec<(Vec2, f32)> = entry
            .keypoints_2d
            .iter()
            .map(|k| (Vec2::new(k[0] as f32, k[1] as f32), (k[2] as f32).clamp(0.0, 1.0)))
            .collect();
        let elbow = model.joint(Joint::Elbow(side));
        let wrist = model.joint(Joint::Wrist(side));
        let elbow_fit =
            RotationFit { joint: elbow, points: &[SkinnedPoint::Joint(wrist)], targets: &[(kps[0].0, 1.0)] };
        let wrist_error_px =
            fit_rotation(model, &mut pose, camera, &elbow_fit, config.elbow_iterations, config.elbow_lr)
                .map(f64::sqrt);
        let to_vec3 = |a: [f64; 3]| Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32);
        let hand_pose: [Vec3; 15] = std::array::from_fn(|i| to_vec3(entry.mano.hand_pose[i]));
        model.apply_mano(&mut pose, side, to_vec3(entry.mano.global_orient), &hand_pose);
        let all = model.hand_keypoint_points(side);
        let points: Vec<SkinnedPoint> = FINGER_JOINT_KEYPOINTS.iter().map(|&i| all[i]).collect();
        let targets: Vec<(Vec2, f32)> = FINGER_JOINT_KEYPOINTS.iter().map(|&i| kps[i]).collect();
        let total_w: f64 = targets.iter().map(|t| f64::from(t.1)).sum::<f64>().max(1e-9);
        let wrist_fit = RotationFit { joint: wrist, points: &points, targets: &targets };
        let finger =
            fit_rotation(model, &mut pose, camera, &wrist_fit, config.wrist_iterations, config.wrist_lr);
        let skel = model.forward(&pose);
        let box_iou = projected_hand_box(model, &skel, camera, side).map_or(0.0, |b| box_iou(entry.bbox, b));
        hands.push(AssembledHand {
            entry: e,
            side,
            box_iou,
            wrist_error_px,
            finger_rms_px: finger.map(|l| (l / total_w).sqrt()),
        });
    }
    Ok(HandsOutput { pose, hands })
}
