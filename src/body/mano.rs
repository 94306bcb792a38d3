//! MANO hand pose → the body's hand joints (the paper's Eq. 1).
//!
//! WiLoR gives a MANO global orientation `R_h` (the hand's rotation from MANO's rest hand to the
//! camera frame) and 15 finger rotations in MANO order. The paper converts `R_h` into the local
//! SMPL-H wrist rotation `R_w = (R_g R_s R_e)ᵀ R_h` and copies the finger rotations. Here the
//! product in parentheses is the full world rotation of the wrist's parent, i.e. the product of
//! every local rotation from the root down to the elbow (pelvis/global, spine1-3, collar,
//! shoulder, elbow); it equals the paper's `R_g R_s R_e` when the spine and collar are at rest, and
//! makes the wrist's world rotation exactly `R_h` in every pose.
//!
//! Frames. MANO's joint frames are world-aligned at rest with the hand flat, and SMPL-H's hands
//! are MANO's, so for SMPL-H the transfer is direct. A model whose rest hand points elsewhere
//! (MakeHuman's A-pose hand points down and forward; its joints also have identity, world-aligned
//! rest rotations) carries a rotation `C` per side, [`BodyModel::mano_from_rest_hand`], that turns
//! its rest hand onto MANO's rest orientation. Then the wrist's world rotation is set to `R_h C`
//! and each MANO finger rotation `θ` becomes `Cᵀ θ` (the same rotation seen in the model's rest
//! hand frame), so the posed model hand matches the posed MANO hand up to the shapes of the two
//! rest hands. `C` for a glTF skin is estimated from its rest joints by
//! [`rest_hand_alignment`]: wrist → middle1 maps onto MANO's finger direction (−x right, +x left)
//! and pinky1 → index1 onto MANO's thumb side (+z), the palm of MANO's rest hand facing −y. That
//! is an approximation of MANO's template (its fingers are not exactly along x); with the
//! paper's wrist refinement against the keypoints it only sets the starting point.

use glam::{Mat3, Quat, Vec3};

use super::layout::{Finger, Joint, NUM_HAND_JOINTS, Side};
use super::model::BodyModel;
use super::pose::{BodyPose, PosedSkeleton};
use super::so3;

/// Finger direction (wrist → middle1) of MANO's rest hand.
pub fn mano_rest_finger_direction(side: Side) -> Vec3 {
    match side {
        Side::Left => Vec3::X,
        Side::Right => Vec3::NEG_X,
    }
}

/// Thumb-side direction (pinky1 → index1, across the palm) of MANO's rest hand.
pub const MANO_REST_THUMB_SIDE: Vec3 = Vec3::Z;

/// The rotation taking `model`'s rest hand of `side` onto MANO's rest hand orientation, from the
/// rest positions of the wrist, middle1, index1 and pinky1. Identity when they are degenerate.
pub fn rest_hand_alignment(model: &BodyModel, side: Side) -> Quat {
    let at = |j: Joint| model.rest_joints[model.joint(j)];
    let hand = |finger: Finger| at(Joint::Hand(super::layout::HandJoint { side, finger, level: 1 }));
    let f = hand(Finger::Middle) - at(Joint::Wrist(side));
    let s = hand(Finger::Index) - hand(Finger::Pinky);
    frame_alignment(f, s, mano_rest_finger_direction(side), MANO_REST_THUMB_SIDE).unwrap_or(Quat::IDENTITY)
}

/// The rotation taking direction `a` onto `to_a` and the plane of (`a`, `b`) onto that of
/// (`to_a`, `to_b`), `None` when either pair is degenerate.
fn frame_alignment(a: Vec3, b: Vec3, to_a: Vec3, to_b: Vec3) -> Option<Quat> {
    let frame = |a: Vec3, b: Vec3| -> Option<Mat3> {
        let x = a.try_normalize()?;
        let y = (b - b.dot(x) * x).try_normalize()?;
        Some(Mat3::from_cols(x, y, x.cross(y)))
    };
    let from = frame(a, b)?;
    let to = frame(to_a, to_b)?;
    Some(Quat::from_mat3(&(to * from.transpose())).normalize())
}

impl BodyModel {
    /// `C` of [`BodyModel::mano_from_rest_hand`] for `side`, as a matrix.
    pub fn mano_from_rest(&self, side: Side) -> Mat3 {
        Mat3::from_quat(self.mano_from_rest_hand[side.index()])
    }

    /// Writes a MANO hand into `pose`: the 15 finger rotations (MANO order) on that side's finger
    /// joints and the wrist rotation from Eq. 1, so that the hand's world orientation is
    /// `global_orient` (axis-angle, MANO's rest hand → the body's world frame). The rest of the
    /// pose is read, not changed.
    pub fn apply_mano(
        &self,
        pose: &mut BodyPose,
        side: Side,
        global_orient: Vec3,
        hand_pose: &[Vec3; NUM_HAND_JOINTS],
    ) {
        let c = self.mano_from_rest(side);
        for (joint, theta) in Joint::hand(side).zip(hand_pose) {
            pose.set(self, joint, c.transpose() * *theta);
        }
        let wrist = self.joint(Joint::Wrist(side));
        let mut world_from_parent = Mat3::IDENTITY;
        if let Some(parent) = self.parents[wrist] {
            for j in self.chain_to(parent) {
                let theta = pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO);
                world_from_parent *= Mat3::from(so3::exp(theta));
            }
        }
        let r_h = Mat3::from(so3::exp(global_orient));
        let r_w = world_from_parent.transpose() * r_h * c;
        pose.set(self, Joint::Wrist(side), so3::log(r_w));
    }

    /// The MANO global orientation of the posed hand of `side` (inverse of [`Self::apply_mano`]).
    pub fn mano_global_orient(&self, skel: &PosedSkeleton, side: Side) -> Vec3 {
        let g = skel.world_rotation(self.joint(Joint::Wrist(side)));
        so3::log(g * self.mano_from_rest(side).transpose())
    }

    /// The MANO finger rotations of `side` in `pose` (inverse of [`Self::apply_mano`]).
    pub fn mano_hand_pose(&self, pose: &BodyPose, side: Side) -> [Vec3; NUM_HAND_JOINTS] {
        let c = self.mano_from_rest(side);
        let mut out = [Vec3::ZERO; NUM_HAND_JOINTS];
        for (slot, joint) in out.iter_mut().zip(Joint::hand(side)) {
            *slot = c * pose.get(self, joint);
        }
        out
    }
}
