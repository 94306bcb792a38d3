//! The editor's finger edits and locks ([`HandEdits`]), part of [`super::Overrides`].
//!
//! A finger edit replaces the three joint rotations of one finger (axis-angle, each in its
//! parent's frame, as [`BodyPose`] keeps them) in the pose hand assembly left; the edited pose is
//! what `pairs`, `seat` and `refine` start from ([`super::PipelineRun::edited_pose`]). A lock pins
//! a finger's joints (and, for a locked hand, its wrist) in the refinement's problem
//! ([`crate::optim::grasp_fit::FixedJoints`]): they get no update, so a re-run leaves them
//! bit-identical.

use glam::Vec3;

use crate::body::{BodyModel, BodyPose, Finger, Side};
use crate::optim::grasp_fit::FixedJoints;

/// One finger: its three joint rotations (levels 1–3) when edited, and whether it is locked.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FingerEdit {
    pub rotations: Option<[Vec3; 3]>,
    pub locked: bool,
}

/// One hand: its fingers in MANO order ([`Finger::mano_index`]) and whether the wrist is locked
/// (a locked hand: every finger and the wrist).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandEdit {
    pub fingers: [FingerEdit; 5],
    pub wrist_locked: bool,
}

impl HandEdit {
    /// Every finger and the wrist locked.
    pub fn fully_locked(&self) -> bool {
        self.wrist_locked && self.fingers.iter().all(|f| f.locked)
    }

    /// Locks (or unlocks) every finger and the wrist.
    pub fn set_all_locked(&mut self, locked: bool) {
        self.wrist_locked = locked;
        for f in &mut self.fingers {
            f.locked = locked;
        }
    }
}

/// Both hands' finger edits and locks; the default changes nothing.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandEdits {
    /// Left, right.
    pub hands: [HandEdit; 2],
}

fn slot(side: Side) -> usize {
    match side {
        Side::Left => 0,
        Side::Right => 1,
    }
}

impl HandEdits {
    pub fn hand(&self, side: Side) -> &HandEdit {
        &self.hands[slot(side)]
    }

    pub fn hand_mut(&mut self, side: Side) -> &mut HandEdit {
        &mut self.hands[slot(side)]
    }

    pub fn finger(&self, side: Side, finger: Finger) -> &FingerEdit {
        &self.hand(side).fingers[finger.mano_index()]
    }

    pub fn finger_mut(&mut self, side: Side, finger: Finger) -> &mut FingerEdit {
        &mut self.hand_mut(side).fingers[finger.mano_index()]
    }

    /// Whether no finger is edited and nothing is locked.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// The rotations alone (locks dropped): what changes the start of `pairs`.
    pub fn bends(&self) -> Self {
        let mut out = *self;
        for hand in &mut out.hands {
            hand.wrist_locked = false;
            for f in &mut hand.fingers {
                f.locked = false;
            }
        }
        out
    }

    /// Whether any finger's rotations are edited.
    pub fn bends_any(&self) -> bool {
        self.hands.iter().any(|h| h.fingers.iter().any(|f| f.rotations.is_some()))
    }

    /// `pose` with the edited fingers' rotations.
    pub fn applied(&self, model: &BodyModel, pose: &BodyPose) -> BodyPose {
        let mut out = pose.clone();
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                if let Some(r) = self.finger(side, finger).rotations {
                    for (level, rotation) in (1..=3).zip(r) {
                        out.set_model_joint(model.hand_joint(side, finger, level), rotation);
                    }
                }
            }
        }
        out
    }

    /// The refinement's mask of pinned joints.
    pub fn fixed_joints(&self) -> FixedJoints {
        let mut fixed = FixedJoints::NONE;
        for side in Side::BOTH {
            let hand = self.hand(side);
            if hand.wrist_locked {
                fixed.fix_wrist(side);
            }
            for finger in Finger::MANO_ORDER {
                if hand.fingers[finger.mano_index()].locked {
                    fixed.fix_finger(side, finger);
                }
            }
        }
        fixed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_replace_only_their_fingers_and_locks_become_the_fit_mask() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let pose = BodyPose::rest(&model);
        let mut e = HandEdits::default();
        assert!(e.is_empty() && !e.bends_any() && e.fixed_joints().is_empty());
        let r = [Vec3::new(0.1, 0.0, 0.0), Vec3::new(0.0, 0.2, 0.0), Vec3::new(0.0, 0.0, 0.3)];
        e.finger_mut(Side::Right, Finger::Ring).rotations = Some(r);
        e.finger_mut(Side::Left, Finger::Thumb).locked = true;
        let out = e.applied(&model, &pose);
        for (level, want) in (1..=3).zip(r) {
            assert_eq!(out.rotations[model.hand_joint(Side::Right, Finger::Ring, level)], want);
        }
        let changed = out.rotations.iter().zip(&pose.rotations).filter(|(a, b)| a != b).count();
        assert_eq!(changed, 3);
        let fixed = e.fixed_joints();
        // Thumb is MANO finger 4: hand-list joints 15, 16, 17.
        assert!((15..18).all(|k| fixed.is_fixed(Side::Left, k)));
        assert!(!fixed.is_fixed(Side::Left, 14) && !fixed.is_fixed(Side::Right, 15));
        assert!(!e.bends().finger(Side::Left, Finger::Thumb).locked);
        e.hand_mut(Side::Right).set_all_locked(true);
        assert!(e.hand(Side::Right).fully_locked());
        assert!((2..18).all(|k| e.fixed_joints().is_fixed(Side::Right, k)));
    }
}
