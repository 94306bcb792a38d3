//! Pose parameters, forward kinematics and linear blend skinning.
//!
//! Every joint frame is aligned with the model axes at rest (as in SMPL), so with local rotations
//! `R_j = exp([θ_j]×)` the world rotation and position of joint `j` (parent `p`) are
//! `G_j = G_p R_j` and `g_j = G_p (J_j − J_p) + g_p`, and a root has `G = R`, `g = J + t`. The
//! skinning transform of joint `j` maps a rest point `v` to `G_j (v − J_j) + g_j`, and a posed
//! vertex is the weighted sum of its joints' skinning transforms applied to the (shape- and
//! pose-corrected) rest vertex.

use glam::{Affine3A, Mat3, Mat3A, Vec3, Vec3A};

use super::layout::{HandKeypoint, Joint, NUM_HAND_KEYPOINTS, NUM_SMPLH_JOINTS, Side};
use super::model::{BodyModel, SkinnedPoint};
use super::so3;
use crate::geometry::TriMesh;

/// Pose and shape parameters of one body.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BodyPose {
    /// Axis-angle rotation of each model joint relative to its rest pose, in the joint's rest
    /// frame. Joints past the end of the list stay at rest.
    pub rotations: Vec<Vec3>,
    /// Added to every posed point, metres.
    pub translation: Vec3,
    /// Shape coefficients; ignored by models without shape blend shapes, and past the model's
    /// number of shape directions.
    pub betas: Vec<f32>,
}

impl BodyPose {
    /// The rest pose of `model`.
    pub fn rest(model: &BodyModel) -> Self {
        Self { rotations: vec![Vec3::ZERO; model.num_joints()], translation: Vec3::ZERO, betas: Vec::new() }
    }

    /// The rotation of a SMPL-H joint.
    pub fn get(&self, model: &BodyModel, joint: Joint) -> Vec3 {
        self.rotations.get(model.joint(joint)).copied().unwrap_or(Vec3::ZERO)
    }

    /// Sets the rotation of a SMPL-H joint.
    pub fn set(&mut self, model: &BodyModel, joint: Joint, axis_angle: Vec3) {
        self.set_model_joint(model.joint(joint), axis_angle);
    }

    /// Sets the rotation of a model joint, growing the list if needed.
    pub fn set_model_joint(&mut self, joint: usize, axis_angle: Vec3) {
        if self.rotations.len() <= joint {
            self.rotations.resize(joint + 1, Vec3::ZERO);
        }
        self.rotations[joint] = axis_angle;
    }

    /// A pose from SMPL-H parameters: `global_orient` on the pelvis, `body_pose` on SMPL-H joints
    /// 1..=21, the hands' 15 rotations each in MANO order. Missing entries stay at rest, extra
    /// entries are ignored.
    pub fn from_smplh(
        model: &BodyModel,
        global_orient: Vec3,
        body_pose: &[Vec3],
        left_hand: &[Vec3],
        right_hand: &[Vec3],
        translation: Vec3,
        betas: &[f32],
    ) -> Self {
        let mut pose = Self::rest(model);
        pose.translation = translation;
        pose.betas = betas.to_vec();
        pose.set(model, Joint::Pelvis, global_orient);
        for (i, r) in body_pose.iter().take(21).enumerate() {
            if let Some(j) = Joint::from_smplh_index(i + 1) {
                pose.set(model, j, *r);
            }
        }
        for (side, hand) in [(Side::Left, left_hand), (Side::Right, right_hand)] {
            for (j, r) in Joint::hand(side).zip(hand) {
                pose.set(model, j, *r);
            }
        }
        pose
    }

    /// The 52 SMPL-H rotations of this pose, in SMPL-H order.
    pub fn smplh_rotations(&self, model: &BodyModel) -> [Vec3; NUM_SMPLH_JOINTS] {
        std::array::from_fn(|i| Joint::from_smplh_index(i).map_or(Vec3::ZERO, |j| self.get(model, j)))
    }
}

/// The result of forward kinematics: every joint's transforms for one pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PosedSkeleton {
    /// The axis-angle parameters the skeleton was posed with (one per joint).
    pub axis_angles: Vec<Vec3>,
    /// `R_j` per joint.
    pub local_rotations: Vec<Mat3A>,
    /// Per joint: world from the joint's frame (rotation `G_j`, origin at the posed joint `g_j`,
    /// translation included). At rest the frame's axes are the model axes.
    pub world_from_joint: Vec<Affine3A>,
    /// Per joint: the skinning transform, posed world from rest model space:
    /// `v ↦ G_j (v − J_j) + g_j`.
    pub world_from_rest: Vec<Affine3A>,
    /// Rest joints after the shape blend shapes.
    pub rest_joints: Vec<Vec3>,
    /// The shape coefficients used (clipped to the model's count).
    pub betas: Vec<f32>,
    /// SMPL's pose feature (`R_j − I` for joints ≥ 1), empty without pose blend shapes.
    pub pose_feature: Vec<f32>,
}

impl PosedSkeleton {
    /// World position of joint `j`.
    pub fn joint_position(&self, j: usize) -> Vec3 {
        self.world_from_joint[j].translation.into()
    }

    /// World rotation `G_j` of joint `j` (relative to its rest frame).
    pub fn world_rotation(&self, j: usize) -> Mat3 {
        self.world_from_joint[j].matrix3.into()
    }

    /// All posed joint positions.
    pub fn joint_positions(&self) -> Vec<Vec3> {
        self.world_from_joint.iter().map(|a| Vec3::from(a.translation)).collect()
    }

    /// Sets joint `j`'s axis-angle rotation: its local rotation and pose feature, not the
    /// transforms (see [`Self::update_transforms`]).
    pub fn set_joint_rotation(&mut self, j: usize, theta: Vec3) {
        self.axis_angles[j] = theta;
        let r = so3::exp(theta);
        self.local_rotations[j] = r;
        if j >= 1 && self.pose_feature.len() >= 9 * j {
            let m = Mat3::from(r) - Mat3::IDENTITY;
            self.pose_feature[9 * (j - 1)..9 * j].copy_from_slice(&m.transpose().to_cols_array());
        }
    }

    /// Recomputes the transforms of the joints `dirty` of `model` (ascending, so parents come
    /// first) from their local rotations exactly as [`BodyModel::forward`] does: after
    /// [`Self::set_joint_rotation`] on some joints, `dirty` must hold them and every joint below
    /// them. A root keeps its translation.
    pub fn update_transforms(&mut self, model: &BodyModel, dirty: &[usize]) {
        for &j in dirty {
            let a = match model.parents[j] {
                Some(p) => {
                    let parent = self.world_from_joint[p];
                    Affine3A {
                        matrix3: parent.matrix3 * self.local_rotations[j],
                        translation: parent
                            .transform_point3a(Vec3A::from(self.rest_joints[j] - self.rest_joints[p])),
                    }
                }
                None => Affine3A {
                    matrix3: self.local_rotations[j],
                    translation: self.world_from_joint[j].translation,
                },
            };
            self.world_from_joint[j] = a;
            self.world_from_rest[j] = Affine3A {
                matrix3: a.matrix3,
                translation: a.translation - a.matrix3 * Vec3A::from(self.rest_joints[j]),
            };
        }
    }
}

/// Chosen vertices of a model without blend shapes, laid out for posing them again and again
/// (an optimiser's iterations): each vertex's rest position and its used influences, in the
/// order [`Influences::iter`] gives them. [`Self::pose`] is [`BodyModel::posed_vertices_of`] bit
/// for bit (the same products summed in the same order) without the per-vertex model look-ups.
///
/// [`Influences::iter`]: super::model::Influences::iter
#[derive(Clone, Debug, PartialEq)]
pub struct PackedSkin {
    vertices: Vec<PackedVertex>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct PackedVertex {
    rest: Vec3A,
    joints: [u32; 4],
    weights: [f32; 4],
    used: usize,
}

impl PackedSkin {
    /// The posed positions of the packed vertices under `skel`, written to `out` (cleared first).
    pub fn pose(&self, skel: &PosedSkeleton, out: &mut Vec<Vec3>) {
        out.clear();
        out.extend(self.vertices.iter().map(|p| {
            let mut x = Vec3A::ZERO;
            for k in 0..p.used {
                x += p.weights[k] * skel.world_from_rest[p.joints[k] as usize].transform_point3a(p.rest);
            }
            Vec3::from(x)
        }));
    }

    pub fn len(&self) -> usize {
        self.vertices.len()
    }

    pub fn is_empty(&self) -> bool {
        self.vertices.is_empty()
    }
}

impl BodyModel {
    /// Forward kinematics for `pose`.
    pub fn forward(&self, pose: &BodyPose) -> PosedSkeleton {
        let nj = self.num_joints();
        let axis_angles: Vec<Vec3> =
            (0..nj).map(|j| pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO)).collect();
        let (betas, rest_joints) = match &self.shape_blend {
            Some(s) if s.num_betas > 0 && !pose.betas.is_empty() => {
                let nb = s.num_betas.min(pose.betas.len());
                let betas = pose.betas[..nb].to_vec();
                let joints = (0..nj)
                    .map(|j| {
                        let mut p = self.rest_joints[j];
                        for c in 0..3 {
                            let row = &s.joint_dirs[(3 * j + c) * s.num_betas..][..nb];
                            p[c] += row.iter().zip(&betas).map(|(d, b)| d * b).sum::<f32>();
                        }
                        p
                    })
                    .collect();
                (betas, joints)
            }
            _ => (Vec::new(), self.rest_joints.clone()),
        };
        let local_rotations: Vec<Mat3A> = axis_angles.iter().map(|t| so3::exp(*t)).collect();
        let mut world_from_joint = Vec::with_capacity(nj);
        for j in 0..nj {
            let a = match self.parents[j] {
                Some(p) => {
                    let parent: &Affine3A = &world_from_joint[p];
                    Affine3A {
                        matrix3: parent.matrix3 * local_rotations[j],
                        translation: parent.transform_point3a(Vec3A::from(rest_joints[j] - rest_joints[p])),
                    }
                }
                None => Affine3A {
                    matrix3: local_rotations[j],
                    translation: Vec3A::from(rest_joints[j] + pose.translation),
                },
            };
            world_from_joint.push(a);
        }
        let world_from_rest = world_from_joint
            .iter()
            .zip(&rest_joints)
            .map(|(a, r)| Affine3A {
                matrix3: a.matrix3,
                translation: a.translation - a.matrix3 * Vec3A::from(*r),
            })
            .collect();
        let pose_feature = if self.pose_blend.is_some() {
            let mut f = Vec::with_capacity(9 * nj.saturating_sub(1));
            for r in local_rotations.iter().skip(1) {
                let m = Mat3::from(*r) - Mat3::IDENTITY;
                // Row-major R − I.
                f.extend_from_slice(&m.transpose().to_cols_array());
            }
            f
        } else {
            Vec::new()
        };
        PosedSkeleton {
            axis_angles,
            local_rotations,
            world_from_joint,
            world_from_rest,
            rest_joints,
            betas,
            pose_feature,
        }
    }

    /// Rest vertex `v` after the shape and pose blend shapes of `skel`.
    pub fn corrected_rest_vertex(&self, skel: &PosedSkeleton, v: usize) -> Vec3 {
        let mut p = self.rest_vertices[v];
        if let Some(s) = &self.shape_blend
            && !skel.betas.is_empty()
        {
            let nb = skel.betas.len();
            for c in 0..3 {
                let row = &s.vertex_dirs[(3 * v + c) * s.num_betas..][..nb];
                p[c] += row.iter().zip(&skel.betas).map(|(d, b)| d * b).sum::<f32>();
            }
        }
        if let Some(pb) = &self.pose_blend
            && !skel.pose_feature.is_empty()
        {
            let nf = skel.pose_feature.len();
            for c in 0..3 {
                let row = &pb.dirs[(3 * v + c) * nf..][..nf];
                p[c] += row.iter().zip(&skel.pose_feature).map(|(d, f)| d * f).sum::<f32>();
            }
        }
        p
    }

    /// Posed position of vertex `v`.
    #[inline]
    pub fn posed_vertex(&self, skel: &PosedSkeleton, v: usize) -> Vec3 {
        let rest = Vec3A::from(if self.shape_blend.is_none() && self.pose_blend.is_none() {
            self.rest_vertices[v]
        } else {
            self.corrected_rest_vertex(skel, v)
        });
        let mut out = Vec3A::ZERO;
        for (j, w) in self.weights[v].iter() {
            out += w * skel.world_from_rest[j].transform_point3a(rest);
        }
        out.into()
    }

    /// All posed vertices.
    pub fn posed_vertices(&self, skel: &PosedSkeleton) -> Vec<Vec3> {
        (0..self.num_vertices()).map(|v| self.posed_vertex(skel, v)).collect()
    }

    /// The vertices `ids` packed for repeated posing ([`PackedSkin`]); `None` for a model with
    /// shape or pose blend shapes (their rest positions depend on the pose) or an index out of
    /// range.
    pub fn packed_skin(&self, ids: &[u32]) -> Option<PackedSkin> {
        if self.shape_blend.is_some() || self.pose_blend.is_some() {
            return None;
        }
        let vertices = ids
            .iter()
            .map(|&v| {
                let (rest, inf) = (self.rest_vertices.get(v as usize)?, self.weights.get(v as usize)?);
                let mut p =
                    PackedVertex { rest: Vec3A::from(*rest), joints: [0; 4], weights: [0.0; 4], used: 0 };
                for (j, w) in inf.iter().take(4) {
                    p.joints[p.used] = j as u32;
                    p.weights[p.used] = w;
                    p.used += 1;
                }
                Some(p)
            })
            .collect::<Option<Vec<_>>>()?;
        Some(PackedSkin { vertices })
    }

    /// Posed positions of the vertices `ids`, written to `out` (cleared first).
    pub fn posed_vertices_of(&self, skel: &PosedSkeleton, ids: &[u32], out: &mut Vec<Vec3>) {
        out.clear();
        out.extend(ids.iter().map(|&v| self.posed_vertex(skel, v as usize)));
    }

    /// The posed mesh.
    pub fn posed_mesh(&self, skel: &PosedSkeleton) -> TriMesh {
        TriMesh::new(self.posed_vertices(skel), self.triangles.clone())
    }

    /// The rest mesh (no shape or pose blend shapes).
    pub fn rest_mesh(&self) -> TriMesh {
        TriMesh::new(self.rest_vertices.clone(), self.triangles.clone())
    }

    /// Poses the model and returns its mesh.
    pub fn pose_mesh(&self, pose: &BodyPose) -> TriMesh {
        self.posed_mesh(&self.forward(pose))
    }

    /// Posed position of a skinned point.
    pub fn point_position(&self, skel: &PosedSkeleton, point: SkinnedPoint) -> Vec3 {
        match point {
            SkinnedPoint::Joint(j) => skel.joint_position(j),
            SkinnedPoint::Vertex(v) => self.posed_vertex(skel, v as usize),
            SkinnedPoint::Rigid { joint, rest } => skel.world_from_rest[joint].transform_point3(rest),
        }
    }

    /// The skinned point behind a hand keypoint.
    pub fn keypoint_point(&self, keypoint: HandKeypoint) -> SkinnedPoint {
        match keypoint {
            HandKeypoint::Joint(j) => SkinnedPoint::Joint(self.joint(j)),
            HandKeypoint::Tip(side, finger) => self.fingertip(side, finger),
        }
    }

    /// The 21 hand keypoints of `side` as skinned points, OpenPose order.
    pub fn hand_keypoint_points(&self, side: Side) -> [SkinnedPoint; NUM_HAND_KEYPOINTS] {
        HandKeypoint::openpose(side).map(|k| self.keypoint_point(k))
    }

    /// The 21 posed hand keypoints of `side` (OpenPose / WiLoR order).
    pub fn hand_keypoints(&self, skel: &PosedSkeleton, side: Side) -> [Vec3; NUM_HAND_KEYPOINTS] {
        self.hand_keypoint_points(side).map(|p| self.point_position(skel, p))
    }

    /// The 52 posed SMPL-H joints in SMPL-H order.
    pub fn smplh_joint_positions(&self, skel: &PosedSkeleton) -> [Vec3; NUM_SMPLH_JOINTS] {
        std::array::from_fn(|i| {
            Joint::from_smplh_index(i).map_or(Vec3::ZERO, |j| skel.joint_position(self.joint(j)))
        })
    }
}
