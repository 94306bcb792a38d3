//! The linear-blend-skinning body model type every body goes through.

use glam::{Quat, Vec3};

use super::layout::{Finger, HandJoint, Joint, NUM_SMPLH_JOINTS, Side};

/// Most joints one vertex is skinned to.
pub const MAX_INFLUENCES: usize = 4;

/// The skinning weights of one vertex: up to four (joint, weight) pairs summing to one.
/// Unused slots have weight 0 (their joint index is then irrelevant, by convention 0).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Influences {
    pub joints: [u16; MAX_INFLUENCES],
    pub weights: [f32; MAX_INFLUENCES],
}

impl Influences {
    /// The strongest four of `pairs` (joint, weight), renormalised to sum to one; pairs with
    /// non-positive weight are ignored. Also returns the weight mass that was dropped (before
    /// renormalising). `None` when no pair has positive weight.
    pub fn top_k(pairs: impl IntoIterator<Item = (u16, f32)>) -> Option<(Self, f32)> {
        let mut best: [(u16, f32); MAX_INFLUENCES] = [(0, 0.0); MAX_INFLUENCES];
        let mut total = 0.0f32;
        for (j, w) in pairs {
            if w.is_nan() || w <= 0.0 {
                continue;
            }
            total += w;
            // Merge repeated joints.
            if let Some(slot) = best.iter_mut().find(|(bj, bw)| *bj == j && *bw > 0.0) {
                slot.1 += w;
            } else if let Some(slot) = best.iter_mut().min_by(|a, b| a.1.total_cmp(&b.1))
                && w > slot.1
            {
                *slot = (j, w);
            }
            best.sort_by(|a, b| b.1.total_cmp(&a.1));
        }
        let kept: f32 = best.iter().map(|p| p.1).sum();
        if kept.is_nan() || kept <= 0.0 {
            return None;
        }
        let mut out = Influences::default();
        for (i, (j, w)) in best.iter().enumerate() {
            if *w > 0.0 {
                out.joints[i] = *j;
                out.weights[i] = *w / kept;
            }
        }
        Some((out, total - kept))
    }

    /// One joint with weight one.
    pub fn rigid(joint: u16) -> Self {
        let mut out = Self::default();
        out.joints[0] = joint;
        out.weights[0] = 1.0;
        out
    }

    /// The used (joint, weight) pairs.
    pub fn iter(&self) -> impl Iterator<Item = (usize, f32)> + '_ {
        self.joints.iter().zip(&self.weights).filter(|(_, w)| **w > 0.0).map(|(j, w)| (*j as usize, *w))
    }

    pub fn sum(&self) -> f32 {
        self.weights.iter().sum()
    }
}

/// Shape blend shapes (SMPL's `shapedirs`), with the matching joint offsets.
///
/// `vertex_dirs` is `V × 3 × num_betas` in that (row-major) order, exactly the `(V, 3, B)` array
/// of an SMPL file. `joint_dirs` is `J × 3 × num_betas`: the joint regressor applied to the
/// shape directions, so that `J(β) = rest_joints + joint_dirs · β` exactly.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShapeBlend {
    pub num_betas: usize,
    pub vertex_dirs: Vec<f32>,
    pub joint_dirs: Vec<f32>,
}

/// Pose-corrective blend shapes (SMPL's `posedirs`): `V × 3 × 9(J − 1)` row-major.
///
/// The pose feature is `R_j − I` (row-major 3×3) for every model joint `j ≥ 1` in model order,
/// joint `j` filling features `9(j − 1) .. 9j`; the root's rotation does not enter.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseBlend {
    pub dirs: Vec<f32>,
}

/// A point skinned with the body: a model joint, a mesh vertex, or a point carried rigidly by
/// one joint (given at its rest position).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SkinnedPoint {
    Joint(usize),
    Vertex(u32),
    Rigid { joint: usize, rest: Vec3 },
}

/// Semantic joint → model joint index, for all 52 SMPL-H joints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SmplhMap(pub [usize; NUM_SMPLH_JOINTS]);

impl SmplhMap {
    /// The identity map of a model whose joints are exactly SMPL-H's, in SMPL-H order.
    pub fn identity() -> Self {
        Self(std::array::from_fn(|i| i))
    }

    pub fn get(&self, joint: Joint) -> usize {
        self.0[joint.smplh_index()]
    }
}

/// A linear-blend-skinning body model (SMPL-style, rest joint frames aligned with the world).
///
/// Pose parameters are one axis-angle rotation per model joint, relative to the rest pose and
/// expressed in the joint's rest frame (whose axes are the model's world axes, as in SMPL), plus a
/// global translation; see [`super::pose`]. Joint `0`'s frame is the model origin.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyModel {
    /// Where the model came from, for messages (`"builtin:makehuman"`, a file path).
    pub name: String,
    /// Rest (template) vertices, metres.
    pub rest_vertices: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    /// The model's own joint names, one per joint.
    pub joint_names: Vec<String>,
    /// Parent of each joint, `None` for roots. Parents come before children.
    pub parents: Vec<Option<usize>>,
    /// Rest joint positions, metres.
    pub rest_joints: Vec<Vec3>,
    /// Skinning weights, one entry per vertex.
    pub weights: Vec<Influences>,
    pub shape_blend: Option<ShapeBlend>,
    pub pose_blend: Option<PoseBlend>,
    /// Where each SMPL-H joint lives in this model.
    pub smplh: SmplhMap,
    /// Fingertips, `[side][finger in MANO order]`.
    pub fingertips: [[SkinnedPoint; 5]; 2],
    /// Per side (`[left, right]`), the rotation taking this model's rest hand onto MANO's rest
    /// hand orientation (fingers along −x for the right hand and +x for the left, palm facing −y,
    /// thumb side +z). Identity for SMPL-H, whose hands are MANO's; see [`super::mano`].
    pub mano_from_rest_hand: [Quat; 2],
}

/// What is structurally wrong with a [`BodyModel`], found by [`BodyModel::sanity_check`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("the model has no vertices")]
    NoVertices,
    #[error("the model has no joints")]
    NoJoints,
    #[error("vertex {index} is not finite")]
    NonFiniteVertex { index: usize },
    #[error("triangle {triangle} refers to vertex {index}, but the model has {num_vertices} vertices")]
    TriangleOutOfBounds { triangle: usize, index: u32, num_vertices: usize },
    #[error("{what} has {found} entries, expected {expected}")]
    LengthMismatch { what: &'static str, found: usize, expected: usize },
    #[error("joint {joint} has parent {parent}, which does not come before it")]
    ParentOrder { joint: usize, parent: usize },
    #[error("rest joint {joint} is not finite")]
    NonFiniteJoint { joint: usize },
    #[error("vertex {vertex} is skinned to joint {joint}, but the model has {num_joints} joints")]
    WeightJointOutOfRange { vertex: usize, joint: usize, num_joints: usize },
    #[error("the skinning weights of vertex {vertex} sum to {sum}, not 1")]
    WeightsNotNormalised { vertex: usize, sum: f32 },
    #[error("vertex {vertex} has an invalid skinning weight {weight}")]
    BadWeight { vertex: usize, weight: f32 },
    #[error("SMPL-H joint {joint} maps to model joint {index}, but the model has {num_joints} joints")]
    SemanticOutOfRange { joint: &'static str, index: usize, num_joints: usize },
    #[error("SMPL-H joints {first} and {second} map to the same model joint {index}")]
    SemanticDuplicate { first: &'static str, second: &'static str, index: usize },
    #[error(
        "SMPL-H joint {parent} (model joint {parent_index}) is not an ancestor of {joint} (model joint {index})"
    )]
    SemanticTree { joint: &'static str, index: usize, parent: &'static str, parent_index: usize },
    #[error("the {side} {finger} fingertip refers to {what} {index}, which does not exist")]
    FingertipOutOfRange { side: &'static str, finger: &'static str, what: &'static str, index: usize },
    #[error("the {side} hand alignment rotation is not a unit quaternion")]
    BadHandAlignment { side: &'static str },
}

impl BodyModel {
    pub fn num_vertices(&self) -> usize {
        self.rest_vertices.len()
    }

    pub fn num_joints(&self) -> usize {
        self.parents.len()
    }

    /// The model joint index of a SMPL-H joint.
    pub fn joint(&self, joint: Joint) -> usize {
        self.smplh.get(joint)
    }

    /// The model joint index of a finger joint.
    pub fn hand_joint(&self, side: Side, finger: Finger, level: u8) -> usize {
        self.joint(Joint::Hand(HandJoint { side, finger, level }))
    }

    /// The model joint named `name` (the model's own names).
    pub fn joint_by_name(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    /// The fingertip of one finger.
    pub fn fingertip(&self, side: Side, finger: Finger) -> SkinnedPoint {
        self.fingertips[side.index()][finger.mano_index()]
    }

    /// Whether `ancestor` is `joint` or one of its ancestors.
    pub fn is_ancestor_or_self(&self, ancestor: usize, joint: usize) -> bool {
        let mut j = Some(joint);
        while let Some(k) = j {
            if k == ancestor {
                return true;
            }
            j = self.parents.get(k).copied().flatten();
        }
        false
    }

    /// The chain from the root down to `joint`, root first, `joint` last.
    pub fn chain_to(&self, joint: usize) -> Vec<usize> {
        let mut chain = Vec::new();
        let mut j = Some(joint);
        while let Some(k) = j {
            chain.push(k);
            j = self.parents.get(k).copied().flatten();
        }
        chain.reverse();
        chain
    }

    /// The model joints of one side's hand: the wrist and its 15 finger joints (MANO order).
    pub fn hand_joints(&self, side: Side) -> [usize; 16] {
        let mut out = [self.joint(Joint::Wrist(side)); 16];
        for (slot, j) in out[1..].iter_mut().zip(Joint::hand(side)) {
            *slot = self.joint(j);
        }
        out
    }

    /// The paper's hand region: vertices whose summed skinning weight on the wrist and the 15
    /// finger joints of `side` exceeds 0.5, in increasing order.
    pub fn hand_region(&self, side: Side) -> Vec<u32> {
        let hand = self.hand_joints(side);
        let mut on_hand = vec![false; self.num_joints()];
        for j in hand {
            on_hand[j] = true;
        }
        self.weights
            .iter()
            .enumerate()
            .filter(|(_, inf)| inf.iter().filter(|(j, _)| on_hand[*j]).map(|(_, w)| w).sum::<f32>() > 0.5)
            .map(|(v, _)| v as u32)
            .collect()
    }

    /// Checks array sizes, index ranges, joint order, weights and the semantic map.
    pub fn sanity_check(&self) -> Result<(), ModelError> {
        let nv = self.num_vertices();
        let nj = self.num_joints();
        if nv == 0 {
            return Err(ModelError::NoVertices);
        }
        if nj == 0 {
            return Err(ModelError::NoJoints);
        }
        if let Some(index) = self.rest_vertices.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFiniteVertex { index });
        }
        for (triangle, t) in self.triangles.iter().enumerate() {
            if let Some(&index) = t.iter().find(|&&i| i as usize >= nv) {
                return Err(ModelError::TriangleOutOfBounds { triangle, index, num_vertices: nv });
            }
        }
        let lengths = [
            ("joint_names", self.joint_names.len(), nj),
            ("rest_joints", self.rest_joints.len(), nj),
            ("weights", self.weights.len(), nv),
        ];
        for (what, found, expected) in lengths {
            if found != expected {
                return Err(ModelError::LengthMismatch { what, found, expected });
            }
        }
        for (joint, p) in self.parents.iter().enumerate() {
            if let Some(parent) = *p
                && parent >= joint
            {
                return Err(ModelError::ParentOrder { joint, parent });
            }
        }
        if let Some(joint) = self.rest_joints.iter().position(|j| !j.is_finite()) {
            return Err(ModelError::NonFiniteJoint { joint });
        }
        for (vertex, inf) in self.weights.iter().enumerate() {
            for (j, w) in inf.joints.iter().zip(&inf.weights) {
                if !w.is_finite() || *w < 0.0 {
                    return Err(ModelError::BadWeight { vertex, weight: *w });
                }
                if *w > 0.0 && *j as usize >= nj {
                    return Err(ModelError::WeightJointOutOfRange {
                        vertex,
                        joint: *j as usize,
                        num_joints: nj,
                    });
                }
            }
            let sum = inf.sum();
            if (sum - 1.0).abs() > 1e-4 {
                return Err(ModelError::WeightsNotNormalised { vertex, sum });
            }
        }
        if let Some(s) = &self.shape_blend {
            let checks = [
                ("shape_blend.vertex_dirs", s.vertex_dirs.len(), nv * 3 * s.num_betas),
                ("shape_blend.joint_dirs", s.joint_dirs.len(), nj * 3 * s.num_betas),
            ];
            for (what, found, expected) in checks {
                if found != expected {
                    return Err(ModelError::LengthMismatch { what, found, expected });
                }
            }
        }
        if let Some(p) = &self.pose_blend {
            let expected = nv * 3 * 9 * (nj - 1);
            if p.dirs.len() != expected {
                return Err(ModelError::LengthMismatch {
                    what: "pose_blend.dirs",
                    found: p.dirs.len(),
                    expected,
                });
            }
        }
        let mut owner: Vec<Option<Joint>> = vec![None; nj];
        for joint in Joint::all() {
            let index = self.joint(joint);
            if index >= nj {
                return Err(ModelError::SemanticOutOfRange { joint: joint.name(), index, num_joints: nj });
            }
            if let Some(first) = owner[index] {
                return Err(ModelError::SemanticDuplicate {
                    first: first.name(),
                    second: joint.name(),
                    index,
                });
            }
            owner[index] = Some(joint);
        }
        for joint in Joint::all() {
            if let Some(parent) = joint.parent() {
                let (index, parent_index) = (self.joint(joint), self.joint(parent));
                if index == parent_index || !self.is_ancestor_or_self(parent_index, index) {
                    return Err(ModelError::SemanticTree {
                        joint: joint.name(),
                        index,
                        parent: parent.name(),
                        parent_index,
                    });
                }
            }
        }
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                let bad = match self.fingertip(side, finger) {
                    SkinnedPoint::Joint(j) | SkinnedPoint::Rigid { joint: j, .. } => {
                        (j >= nj).then_some(("joint", j))
                    }
                    SkinnedPoint::Vertex(v) => (v as usize >= nv).then_some(("vertex", v as usize)),
                };
                if let Some((what, index)) = bad {
                    return Err(ModelError::FingertipOutOfRange {
                        side: side.name(),
                        finger: finger.name(),
                        what,
                        index,
                    });
                }
            }
            let q = self.mano_from_rest_hand[side.index()];
            if !q.is_finite() || (q.length() - 1.0).abs() > 1e-3 {
                return Err(ModelError::BadHandAlignment { side: side.name() });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top_k_keeps_the_heaviest_and_renormalises() {
        let pairs = [(3u16, 0.1f32), (1, 0.4), (7, 0.05), (2, 0.2), (5, 0.25)];
        let (inf, dropped) = Influences::top_k(pairs).unwrap();
        assert!((dropped - 0.05).abs() < 1e-6);
        assert!((inf.sum() - 1.0).abs() < 1e-6);
        assert_eq!(inf.joints, [1, 5, 2, 3]);
        assert!((inf.weights[0] - 0.4 / 0.95).abs() < 1e-6);
        assert!(Influences::top_k([(0u16, 0.0f32)]).is_none());
        let (merged, _) = Influences::top_k([(4u16, 0.5f32), (4, 0.5)]).unwrap();
        assert_eq!(merged.iter().collect::<Vec<_>>(), vec![(4, 1.0)]);
    }
}
