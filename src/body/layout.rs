//! The SMPL-H joint layout as typed names, shared by every body model.
//!
//! SMPL-H has 52 joints: the 22 SMPL body joints in SMPL order, then 15 finger joints for the
//! left hand and 15 for the right, each hand in MANO order (index1-3, middle1-3, pinky1-3,
//! ring1-3, thumb1-3). Stages name joints with [`Joint`] (`Joint::Elbow(Side::Left)`,
//! `Joint::Hand(HandJoint { side, finger: Finger::Index, level: 2 })`), and every model maps these
//! names onto its own joint indices.
//!
//! Hand keypoints follow the OpenPose / WiLoR order of 21 points per hand: wrist, then thumb,
//! index, middle, ring and pinky, each as three joints followed by the fingertip.

use std::fmt;

/// Number of SMPL-H joints: 22 body joints and 15 per hand.
pub const NUM_SMPLH_JOINTS: usize = 52;
/// Number of SMPL body joints (pelvis through the wrists).
pub const NUM_BODY_JOINTS: usize = 22;
/// Number of articulated finger joints per hand (MANO).
pub const NUM_HAND_JOINTS: usize = 15;
/// Number of hand keypoints per side (OpenPose / WiLoR).
pub const NUM_HAND_KEYPOINTS: usize = 21;

/// The SMPL-H joint names in SMPL-H order, as the SMPL-H model files name them.
pub const SMPLH_JOINT_NAMES: [&str; NUM_SMPLH_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_index1",
    "left_index2",
    "left_index3",
    "left_middle1",
    "left_middle2",
    "left_middle3",
    "left_pinky1",
    "left_pinky2",
    "left_pinky3",
    "left_ring1",
    "left_ring2",
    "left_ring3",
    "left_thumb1",
    "left_thumb2",
    "left_thumb3",
    "right_index1",
    "right_index2",
    "right_index3",
    "right_middle1",
    "right_middle2",
    "right_middle3",
    "right_pinky1",
    "right_pinky2",
    "right_pinky3",
    "right_ring1",
    "right_ring2",
    "right_ring3",
    "right_thumb1",
    "right_thumb2",
    "right_thumb3",
];

/// SMPL-H kinematic tree: the parent of each joint in SMPL-H order (`-1` for the pelvis).
pub const SMPLH_PARENTS: [i8; NUM_SMPLH_JOINTS] = [
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, // body
    20, 22, 23, 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, // left hand
    21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, // right hand
];

/// MANO-16 (wrist, 15 finger joints) plus the five tips appended in thumb, index, middle, ring,
/// pinky order, re-indexed to the OpenPose-21 order: `openpose[i] = mano21[MANO_TO_OPENPOSE[i]]`.
pub const MANO_TO_OPENPOSE: [usize; NUM_HAND_KEYPOINTS] =
    [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20];

/// OpenPose indices of the 15 finger joints (the wrist and the five tips left out).
pub const FINGER_JOINT_KEYPOINTS: [usize; 15] = [1, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17, 18, 19];

/// Left or right, from the person's own point of view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// 0 for left, 1 for right (the order of SMPL-H's hand blocks).
    pub const fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    pub const fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }
}

/// A finger, listed in MANO order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Finger {
    Index,
    Middle,
    Pinky,
    Ring,
    Thumb,
}

impl Finger {
    /// All fingers in MANO order.
    pub const MANO_ORDER: [Finger; 5] =
        [Finger::Index, Finger::Middle, Finger::Pinky, Finger::Ring, Finger::Thumb];
    /// All fingers in OpenPose order (thumb first, pinky last).
    pub const OPENPOSE_ORDER: [Finger; 5] =
        [Finger::Thumb, Finger::Index, Finger::Middle, Finger::Ring, Finger::Pinky];

    /// Position in MANO order (index 0 … thumb 4).
    pub const fn mano_index(self) -> usize {
        match self {
            Finger::Index => 0,
            Finger::Middle => 1,
            Finger::Pinky => 2,
            Finger::Ring => 3,
            Finger::Thumb => 4,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Finger::Index => "index",
            Finger::Middle => "middle",
            Finger::Pinky => "pinky",
            Finger::Ring => "ring",
            Finger::Thumb => "thumb",
        }
    }
}

/// One articulated finger joint. `level` is 1 (the joint nearest the palm), 2 or 3, as in
/// MANO's `index1`, `index2`, `index3`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct HandJoint {
    pub side: Side,
    pub finger: Finger,
    pub level: u8,
}

impl HandJoint {
    /// `None` unless `level` is 1, 2 or 3.
    pub const fn new(side: Side, finger: Finger, level: u8) -> Option<Self> {
        if level >= 1 && level <= 3 { Some(Self { side, finger, level }) } else { None }
    }

    /// Position among the 15 joints of one hand, in MANO order (index1 = 0 … thumb3 = 14).
    /// A level outside 1..=3 is clamped into it.
    pub const fn mano_index(self) -> usize {
        let level = if self.level < 1 {
            1
        } else if self.level > 3 {
            3
        } else {
            self.level
        };
        3 * self.finger.mano_index() + (level as usize - 1)
    }

    /// The hand joint at MANO position `i` (0..15) of `side`.
    pub const fn from_mano_index(side: Side, i: usize) -> Option<Self> {
        if i >= NUM_HAND_JOINTS {
            return None;
        }
        let finger = Finger::MANO_ORDER[i / 3];
        Some(Self { side, finger, level: (i % 3) as u8 + 1 })
    }
}

/// A joint of the SMPL-H layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Joint {
    Pelvis,
    Hip(Side),
    Spine1,
    Knee(Side),
    Spine2,
    Ankle(Side),
    Spine3,
    /// SMPL's `foot` is the toe joint (the ball of the foot), below the ankle.
    Foot(Side),
    Neck,
    Collar(Side),
    Head,
    Shoulder(Side),
    Elbow(Side),
    Wrist(Side),
    Hand(HandJoint),
}

impl Joint {
    /// Every SMPL-H joint in SMPL-H order.
    pub fn all() -> impl Iterator<Item = Joint> {
        (0..NUM_SMPLH_JOINTS).filter_map(Joint::from_smplh_index)
    }

    /// The 15 finger joints of one hand in MANO order.
    pub fn hand(side: Side) -> impl Iterator<Item = Joint> {
        (0..NUM_HAND_JOINTS).filter_map(move |i| HandJoint::from_mano_index(side, i).map(Joint::Hand))
    }

    /// Position in the SMPL-H layout (0..52).
    pub const fn smplh_index(self) -> usize {
        use Joint::*;
        const fn lr(side: Side, left: usize) -> usize {
            left + side.index()
        }
        match self {
            Pelvis => 0,
            Hip(s) => lr(s, 1),
            Spine1 => 3,
            Knee(s) => lr(s, 4),
            Spine2 => 6,
            Ankle(s) => lr(s, 7),
            Spine3 => 9,
            Foot(s) => lr(s, 10),
            Neck => 12,
            Collar(s) => lr(s, 13),
            Head => 15,
            Shoulder(s) => lr(s, 16),
            Elbow(s) => lr(s, 18),
            Wrist(s) => lr(s, 20),
            Hand(h) => NUM_BODY_JOINTS + NUM_HAND_JOINTS * h.side.index() + h.mano_index(),
        }
    }

    /// The joint at SMPL-H position `i`, `None` for `i >= 52`.
    pub const fn from_smplh_index(i: usize) -> Option<Joint> {
        use Joint::*;
        const fn side(left_index: usize, i: usize) -> Side {
            if i == left_index { Side::Left } else { Side::Right }
        }
        Some(match i {
            0 => Pelvis,
            1 | 2 => Hip(side(1, i)),
            3 => Spine1,
            4 | 5 => Knee(side(4, i)),
            6 => Spine2,
            7 | 8 => Ankle(side(7, i)),
            9 => Spine3,
            10 | 11 => Foot(side(10, i)),
            12 => Neck,
            13 | 14 => Collar(side(13, i)),
            15 => Head,
            16 | 17 => Shoulder(side(16, i)),
            18 | 19 => Elbow(side(18, i)),
            20 | 21 => Wrist(side(20, i)),
            _ if i < NUM_SMPLH_JOINTS => {
                let h = i - NUM_BODY_JOINTS;
                let s = if h < NUM_HAND_JOINTS { Side::Left } else { Side::Right };
                match HandJoint::from_mano_index(s, h % NUM_HAND_JOINTS) {
                    Some(hj) => Hand(hj),
                    None => return None,
                }
            }
            _ => return None,
        })
    }

    /// The SMPL-H name (`"left_elbow"`, `"right_index2"`).
    pub const fn name(self) -> &'static str {
        SMPLH_JOINT_NAMES[self.smplh_index()]
    }

    /// The joint with this SMPL-H name.
    pub fn from_name(name: &str) -> Option<Joint> {
        SMPLH_JOINT_NAMES.iter().position(|n| *n == name).and_then(Joint::from_smplh_index)
    }

    /// The SMPL-H parent, `None` for the pelvis.
    pub const fn parent(self) -> Option<Joint> {
        let p = SMPLH_PARENTS[self.smplh_index()];
        if p < 0 { None } else { Joint::from_smplh_index(p as usize) }
    }

    /// The side of a lateral joint, `None` on the midline.
    pub const fn side(self) -> Option<Side> {
        use Joint::*;
        match self {
            Hip(s) | Knee(s) | Ankle(s) | Foot(s) | Collar(s) | Shoulder(s) | Elbow(s) | Wrist(s) => Some(s),
            Hand(h) => Some(h.side),
            Pelvis | Spine1 | Spine2 | Spine3 | Neck | Head => None,
        }
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where one of the 21 OpenPose hand keypoints comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HandKeypoint {
    /// A posed joint: the wrist or a finger joint.
    Joint(Joint),
    /// The end of a finger, beyond its third joint.
    Tip(Side, Finger),
}

impl HandKeypoint {
    /// The 21 keypoints of one hand in OpenPose / WiLoR order: wrist, then thumb, index, middle,
    /// ring, pinky, each as joints 1-3 followed by the tip.
    pub fn openpose(side: Side) -> [HandKeypoint; NUM_HAND_KEYPOINTS] {
        let mut out = [HandKeypoint::Joint(Joint::Wrist(side)); NUM_HAND_KEYPOINTS];
        for (i, slot) in out.iter_mut().enumerate() {
            // MANO-16 + 5 tips (thumb, index, middle, ring, pinky) → OpenPose.
            let m = MANO_TO_OPENPOSE[i];
            *slot = match m {
                0 => HandKeypoint::Joint(Joint::Wrist(side)),
                1..=15 => match HandJoint::from_mano_index(side, m - 1) {
                    Some(h) => HandKeypoint::Joint(Joint::Hand(h)),
                    None => HandKeypoint::Joint(Joint::Wrist(side)),
                },
                _ => HandKeypoint::Tip(side, Finger::OPENPOSE_ORDER[m - 16]),
            };
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smplh_indices_round_trip_and_match_names() {
        for i in 0..NUM_SMPLH_JOINTS {
            let j = Joint::from_smplh_index(i).unwrap();
            assert_eq!(j.smplh_index(), i);
            assert_eq!(Joint::from_name(j.name()), Some(j));
        }
        assert_eq!(Joint::from_smplh_index(52), None);
        assert_eq!(Joint::all().count(), 52);
        assert_eq!(Joint::Elbow(Side::Left).name(), "left_elbow");
        assert_eq!(Joint::Wrist(Side::Right).smplh_index(), 21);
        let h = Joint::Hand(HandJoint { side: Side::Right, finger: Finger::Index, level: 2 });
        assert_eq!(h.name(), "right_index2");
        assert_eq!(Joint::Hand(HandJoint::new(Side::Left, Finger::Thumb, 3).unwrap()).smplh_index(), 36);
        assert_eq!(HandJoint::new(Side::Left, Finger::Thumb, 4), None);
    }

    #[test]
    fn parents_follow_the_names() {
        assert_eq!(Joint::Pelvis.parent(), None);
        assert_eq!(Joint::Wrist(Side::Left).parent(), Some(Joint::Elbow(Side::Left)));
        assert_eq!(Joint::Collar(Side::Right).parent(), Some(Joint::Spine3));
        assert_eq!(Joint::Head.parent(), Some(Joint::Neck));
        assert_eq!(Joint::Foot(Side::Right).parent(), Some(Joint::Ankle(Side::Right)));
        for side in Side::BOTH {
            for j in Joint::hand(side) {
                let Joint::Hand(h) = j else { unreachable!() };
                let expected = if h.level == 1 {
                    Joint::Wrist(side)
                } else {
                    Joint::Hand(HandJoint { level: h.level - 1, ..h })
                };
                assert_eq!(j.parent(), Some(expected), "{j}");
                assert_eq!(j.side(), Some(side));
            }
        }
        for j in Joint::all() {
            if let Some(p) = j.parent() {
                assert!(p.smplh_index() < j.smplh_index(), "parents come first");
            }
        }
    }

    #[test]
    fn openpose_order() {
        let kp = HandKeypoint::openpose(Side::Left);
        let name = |k: HandKeypoint| match k {
            HandKeypoint::Joint(j) => j.name().to_string(),
            HandKeypoint::Tip(s, f) => format!("{}_{}_tip", s.name(), f.name()),
        };
        let names: Vec<String> = kp.iter().map(|k| name(*k)).collect();
        assert_eq!(names[0], "left_wrist");
        assert_eq!(names[1..5], ["left_thumb1", "left_thumb2", "left_thumb3", "left_thumb_tip"]);
        assert_eq!(names[5..9], ["left_index1", "left_index2", "left_index3", "left_index_tip"]);
        assert_eq!(names[9..13], ["left_middle1", "left_middle2", "left_middle3", "left_middle_tip"]);
        assert_eq!(names[13..17], ["left_ring1", "left_ring2", "left_ring3", "left_ring_tip"]);
        assert_eq!(names[17..21], ["left_pinky1", "left_pinky2", "left_pinky3", "left_pinky_tip"]);
    }
}
