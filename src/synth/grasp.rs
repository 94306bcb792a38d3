//! Posing the body to hold an object, and closing the fingers on it.
//!
//! 1. [`reach`]: shoulder, elbow and wrist rotations of one arm solved (damped Gauss–Newton on
//!    forward kinematics) so the wrist reaches a target in front of the torso with the fingers
//!    pointing forward and the thumb up — the pose of a hand holding a can.
//! 2. [`seat_object`]: the object turned so its longest axis runs along the thumb side and its
//!    shortest along the palm normal, then slid along the palm normal until it just touches the
//!    palm (bisection on the signed distance of the hand vertices).
//! 3. [`close_fingers`]: each finger's three joints flexed together in small steps about the axis
//!    that curls the bone toward the palm; a segment that touches the object freezes with its
//!    proximal joints while the distal ones go on; every step that would push any hand vertex
//!    deeper than [`MAX_DEPTH_M`] is halved until it does not; no joint flexes past its
//!    anatomical range ([`JointRange`], 60° at the thumb's MCP and CMC). The result touches the
//!    surface without sinking in, in a pose a hand can take.

use glam::{Mat3, Quat, Vec3};

use crate::body::limits::{HandLimits, JointRange};
use crate::body::{BodyModel, BodyPose, Finger, HandJoint, Joint, PosedSkeleton, Side, so3};
use crate::geometry::{MeshError, MeshSdf, TriMesh};

/// No ground-truth hand vertex may be deeper inside the object than this (2 mm).
pub const MAX_DEPTH_M: f32 = 0.002;
/// A segment counts as touching when one of its vertices is within this of the surface (1 mm).
pub const TOUCH_M: f32 = 0.001;
/// Largest flexion of one finger joint (radians): 100°, or the joint's anatomical upper bound
/// when lower ([`JointRange`]).
const MAX_FLEX: f32 = 1.745;

/// Palm frame of a posed hand, from its keypoints.
#[derive(Clone, Copy, Debug)]
pub struct PalmFrame {
    /// Between the wrist and the knuckles.
    pub centre: Vec3,
    /// Out of the palm (unit).
    pub normal: Vec3,
    /// From the wrist toward the middle knuckle (unit).
    pub fingers: Vec3,
    /// Across the palm from the pinky toward the index side (unit, orthogonal to `fingers`).
    pub thumb_side: Vec3,
}

pub fn palm_frame(model: &BodyModel, skel: &PosedSkeleton, side: Side) -> PalmFrame {
    let kp = model.hand_keypoints(skel, side);
    let (wrist, index1, middle1, ring1, pinky1) = (kp[0], kp[5], kp[9], kp[13], kp[17]);
    let fingers = (middle1 - wrist).normalize_or(Vec3::NEG_Y);
    let across = index1 - pinky1;
    let thumb_side = (across - across.dot(fingers) * fingers).normalize_or(Vec3::Z);
    // The back of the right hand is fingers × thumb side; the left hand is its mirror image.
    let back = fingers.cross(thumb_side);
    let normal = match side {
        Side::Right => -back,
        Side::Left => back,
    };
    let centre = 0.5 * wrist + 0.125 * (index1 + middle1 + ring1 + pinky1);
    PalmFrame { centre, normal, fingers, thumb_side }
}

/// Where one hand should be: wrist position, finger direction and thumb-side direction, in the
/// model's frame.
#[derive(Clone, Copy, Debug)]
pub struct ReachTarget {
    pub wrist: Vec3,
    pub fingers: Vec3,
    pub thumb_side: Vec3,
}

/// Solves the shoulder, elbow and wrist rotations of `side` in `pose` so the hand meets `target`.
/// Returns the remaining wrist position error (m).
pub fn reach(model: &BodyModel, pose: &mut BodyPose, side: Side, target: &ReachTarget) -> f32 {
    let joints = [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)].map(|j| model.joint(j));
    let residual = |pose: &BodyPose| -> [f32; 9] {
        let skel = model.forward(pose);
        let palm = palm_frame(model, &skel, side);
        let w = skel.joint_position(model.joint(Joint::Wrist(side)));
        let e =
            [10.0 * (w - target.wrist), palm.fingers - target.fingers, palm.thumb_side - target.thumb_side];
        [e[0].x, e[0].y, e[0].z, e[1].x, e[1].y, e[1].z, e[2].x, e[2].y, e[2].z]
    };
    let get = |pose: &BodyPose| -> [f32; 9] {
        let mut x = [0.0; 9];
        for (k, &j) in joints.iter().enumerate() {
            let r = pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO);
            x[3 * k..3 * k + 3].copy_from_slice(&r.to_array());
        }
        x
    };
    let put = |pose: &mut BodyPose, x: &[f32; 9]| {
        for (k, &j) in joints.iter().enumerate() {
            pose.set_model_joint(j, Vec3::from_slice(&x[3 * k..3 * k + 3]));
        }
    };
    let cost = |r: &[f32; 9], x: &[f32; 9], reg: f32| -> f32 {
        r.iter().map(|v| v * v).sum::<f32>() + reg * x.iter().map(|v| v * v).sum::<f32>()
    };
    let reg = 1e-3;
    let mut lambda = 1e-2_f32;
    let mut x = get(pose);
    let mut r = residual(pose);
    for _ in 0..60 {
        // Finite-difference Jacobian (9 × 9).
        let mut jac = [[0.0_f32; 9]; 9];
        let h = 1e-3;
        for c in 0..9 {
            let mut xp = x;
            xp[c] += h;
            let mut probe = pose.clone();
            put(&mut probe, &xp);
            let rp = residual(&probe);
            for (row, (a, b)) in jac.iter_mut().zip(rp.iter().zip(&r)) {
                row[c] = (a - b) / h;
            }
        }
        // (JᵀJ + (λ + reg) I) δ = −(Jᵀr + reg x)
        let mut a = [[0.0_f64; 9]; 9];
        let mut g = [0.0_f64; 9];
        for i in 0..9 {
            for j in 0..9 {
                a[i][j] = (0..9).map(|k| f64::from(jac[k][i]) * f64::from(jac[k][j])).sum();
            }
            a[i][i] += f64::from(lambda + reg);
            g[i] =
                -(0..9).map(|k| f64::from(jac[k][i]) * f64::from(r[k])).sum::<f64>() - f64::from(reg * x[i]);
        }
        let Some(delta) = solve9(a, g) else { break };
        let mut xn = x;
        for (v, d) in xn.iter_mut().zip(delta) {
            *v += d as f32;
        }
        let mut trial = pose.clone();
        put(&mut trial, &xn);
        let rn = residual(&trial);
        if cost(&rn, &xn, reg) < cost(&r, &x, reg) {
            (x, r) = (xn, rn);
            *pose = trial;
            lambda = (lambda * 0.3).max(1e-6);
        } else {
            lambda *= 10.0;
        }
    }
    Vec3::new(r[0], r[1], r[2]).length() / 10.0
}

/// Gaussian elimination with partial pivoting on a 9 × 9 system.
fn solve9(mut a: [[f64; 9]; 9], mut b: [f64; 9]) -> Option<[f64; 9]> {
    for col in 0..9 {
        let pivot = (col..9).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..9 {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (x, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 9];
    for row in (0..9).rev() {
        let s: f64 = (row + 1..9).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// The rotation taking the object's bounding-box axes (longest, middle, shortest) onto
/// (`thumb_side`, `fingers`, `normal`) of the palm. With `up_axis` (an object axis, such as a
/// mug's), that axis goes along the thumb side instead of the longest one.
pub fn grasp_orientation(object: &TriMesh, palm: &PalmFrame, up_axis: Option<Vec3>) -> Quat {
    let ext = object.aabb().map_or(Vec3::ONE, |b| b.extent());
    let mut axes = [(ext.x, Vec3::X), (ext.y, Vec3::Y), (ext.z, Vec3::Z)];
    axes.sort_by(|a, b| b.0.total_cmp(&a.0));
    if let Some(up) = up_axis
        && let Some(k) = axes.iter().position(|a| a.1.dot(up).abs() > 0.99)
    {
        let up_entry = axes[k];
        let mut rest: Vec<(f32, Vec3)> = axes.iter().copied().filter(|a| a.1 != up_entry.1).collect();
        rest.sort_by(|a, b| b.0.total_cmp(&a.0));
        axes = [up_entry, rest[0], rest[1]];
    }
    let from = Mat3::from_cols(axes[0].1, axes[1].1, axes[0].1.cross(axes[1].1));
    let to = Mat3::from_cols(palm.thumb_side, palm.fingers, palm.thumb_side.cross(palm.fingers));
    Quat::from_mat3(&(to * from.transpose())).normalize()
}

/// The deepest penetration (m, ≥ 0) of `points` into the object, and whether any point is within
/// [`TOUCH_M`] of its surface or inside.
fn depth_and_touch(signed_distance: &dyn Fn(Vec3) -> f32, points: &[Vec3]) -> (f32, bool) {
    let mut deepest = 0.0_f32;
    let mut touch = false;
    for &p in points {
        let d = signed_distance(p);
        deepest = deepest.max(-d);
        touch |= d <= TOUCH_M;
    }
    (deepest, touch)
}

/// Places `object` (in its own frame, centred) against the palm of `side`: returns the posed object
/// mesh and its pose `(rotation, translation)` in the model's frame.
pub fn seat_object(
    model: &BodyModel,
    pose: &BodyPose,
    side: Side,
    object: &TriMesh,
    up_axis: Option<Vec3>,
) -> Result<(TriMesh, Quat, Vec3), MeshError> {
    let skel = model.forward(pose);
    let palm = palm_frame(model, &skel, side);
    let rotation = grasp_orientation(object, &palm, up_axis);
    let centre = object.aabb().map_or(Vec3::ZERO, |b| b.center());
    let oriented =
        object.transformed(&glam::Affine3A::from_rotation_translation(rotation, -(rotation * centre)));
    let hand_ids = model.hand_region(side);
    let mut hand = Vec::new();
    model.posed_vertices_of(&skel, &hand_ids, &mut hand);
    // Half-thickness of the object along the palm normal bounds the search from above.
    let reach = oriented.positions.iter().map(|p| p.dot(palm.normal).abs()).fold(0.0_f32, f32::max) + 0.05;
    let sdf = MeshSdf::new(&oriented)?;
    let clearance = |s: f32| {
        let t = palm.centre + s * palm.normal;
        hand.iter().map(|&v| sdf.signed_distance(v - t)).fold(f32::INFINITY, f32::min)
    };
    // Smallest offset with clearance ≥ 0.5 mm: bisection between touching and clear.
    let (mut lo, mut hi) = (0.0_f32, reach);
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if clearance(mid) >= 0.0005 { hi = mid } else { lo = mid }
    }
    let translation = palm.centre + hi * palm.normal - rotation * centre;
    let posed = object.transformed(&glam::Affine3A::from_rotation_translation(rotation, translation));
    Ok((posed, rotation, translation))
}

/// Closes the fingers of `side` on `object_sdf` (the posed object), starting from `pose`.
pub fn close_fingers(model: &BodyModel, pose: &mut BodyPose, side: Side, object_sdf: &MeshSdf) {
    let fingers = [Finger::Thumb, Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];
    close_fingers_on(model, pose, side, &fingers, &|p| object_sdf.signed_distance(p));
}

/// Closes `fingers` of `side` one after the other, starting from `pose`, on the object whose
/// signed distance (metres, negative inside) `signed_distance` gives: each finger's three joints
/// flex together in small steps about their flexion axes until a segment touches (it and the
/// joints before it stop) or a step would sink a vertex deeper than [`MAX_DEPTH_M`]. The
/// editor's "Close" tool.
pub fn close_fingers_on(
    model: &BodyModel,
    pose: &mut BodyPose,
    side: Side,
    fingers: &[Finger],
    signed_distance: &dyn Fn(Vec3) -> f32,
) {
    let object_sdf = signed_distance;
    let hand_ids = model.hand_region(side);
    let limits = HandLimits::new(model, side);
    for &finger in fingers {
        let joints: [usize; 3] = [1, 2, 3].map(|level| model.hand_joint(side, finger, level));
        // Vertices that move with this finger: those weighted on any of its joints.
        let segment_of = |v: u32| -> Option<usize> {
            let inf = &model.weights[v as usize];
            let mut best: Option<(usize, f32)> = None;
            for (j, w) in inf.iter() {
                if let Some(level) = joints.iter().position(|&fj| fj == j)
                    && best.is_none_or(|(_, bw)| w > bw)
                {
                    best = Some((level, w));
                }
            }
            best.map(|(l, _)| l)
        };
        let finger_ids: Vec<u32> = hand_ids.iter().copied().filter(|&v| segment_of(v).is_some()).collect();
        let segments: Vec<usize> = finger_ids.iter().map(|&v| segment_of(v).unwrap_or(0)).collect();
        // Flexion axes in each joint's local frame, from the pose we start in.
        let skel = model.forward(pose);
        let palm = palm_frame(model, &skel, side);
        let axes: Vec<Vec3> = joints
            .iter()
            .map(|&j| {
                let child = model.parents.iter().position(|&p| p == Some(j));
                let end = child.map_or_else(
                    || model.point_position(&skel, model.fingertip(side, finger)),
                    |c| skel.joint_position(c),
                );
                let bone = end - skel.joint_position(j);
                let axis_world = bone.cross(palm.normal).normalize_or(palm.thumb_side);
                let parent_rot = model.parents[j].map_or(Mat3::IDENTITY, |p| skel.world_rotation(p));
                parent_rot.transpose() * axis_world
            })
            .collect();
        let base: Vec<Vec3> =
            joints.iter().map(|&j| pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO)).collect();
        // How far each joint may still flex: to 100° or its anatomical upper bound, less the
        // flexion it starts with (its anatomical angle, [`HandLimits`]).
        let max_flex: [f32; 3] = std::array::from_fn(|k| {
            let joint = HandJoint { side, finger, level: k as u8 + 1 };
            let limit = &limits.joints[joint.mano_index()];
            let upper = (JointRange::of(finger, joint.level).flexion.1 as f32).min(MAX_FLEX);
            (upper - limit.angles(base[k].as_dvec3()).x as f32).max(0.0)
        });
        let mut angle = [0.0_f32; 3];
        let mut active = [true; 3];
        let apply = |pose: &mut BodyPose, angle: &[f32; 3]| {
            for k in 0..3 {
                let r = Mat3::from(so3::exp(axes[k] * angle[k])) * Mat3::from(so3::exp(base[k]));
                pose.set_model_joint(joints[k], so3::log(r));
            }
        };
        let mut points = Vec::new();
        let mut step = 3f32.to_radians();
        while active.iter().any(|&a| a) && step > 0.05f32.to_radians() {
            let mut trial = angle;
            for k in 0..3 {
                if active[k] {
                    trial[k] = (trial[k] + step).min(max_flex[k]);
                }
            }
            if trial == angle {
                break;
            }
            let mut probe = pose.clone();
            apply(&mut probe, &trial);
            let skel = model.forward(&probe);
            model.posed_vertices_of(&skel, &finger_ids, &mut points);
            let (deepest, _) = depth_and_touch(object_sdf, &points);
            if deepest > MAX_DEPTH_M {
                step *= 0.5;
                continue;
            }
            angle = trial;
            *pose = probe;
            // Freeze every segment that touches, with the joints proximal to it.
            for seg in (0..3).rev() {
                let seg_points: Vec<Vec3> =
                    points.iter().zip(&segments).filter(|(_, s)| **s == seg).map(|(p, _)| *p).collect();
                if depth_and_touch(object_sdf, &seg_points).1 {
                    for a in active.iter_mut().take(seg + 1) {
                        *a = false;
                    }
                    break;
                }
            }
            for k in 0..3 {
                if angle[k] >= max_flex[k] {
                    active[k] = false;
                }
            }
        }
    }
}
