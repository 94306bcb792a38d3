//! Derivatives of posed vertices and joints with respect to joint rotations.
//!
//! With `R_j = exp([θ_j]×)` and `G_j = G_p R_j`, a change of `θ_j` along `e_c` turns the whole
//! subtree of `j` rigidly about the posed joint `g_j`, with world angular velocity
//! `Ω_c = G_p J_l(θ_j) e_c` (see [`super::so3`]). A posed point `x` carried by a joint of that
//! subtree therefore moves by `∂x/∂θ_jc = Ω_c × (x − g_j)`, and a skinned vertex by
//! `Ω_c × Σ_{k ∈ sub(j)} w_k (A_k v − g_j)`, `A_k` the skinning transform of joint `k`.
//!
//! For a loss `L` with upstream gradients `γ` on posed points, this gives
//! `∂L/∂θ_j = J_l(θ_j)ᵀ G_pᵀ Σ_{x ∈ sub(j)} (x − g_j) × γ_x`. The sums over a subtree are
//! gathered per joint in one pass over the points ("torques" `Σ x × γ` and "forces" `Σ γ`) and
//! accumulated up the tree, so the cost is one skinning pass plus O(joints), whatever the number
//! of joints differentiated. Pose blend shapes, when the model has them, add the term through
//! `∂R_j/∂θ_jc = [J_l e_c]× R_j`; shape blend shapes are constant here.

use glam::{Mat3, Mat3A, Vec3, Vec3A};

use super::model::{BodyModel, SkinnedPoint};
use super::pose::PosedSkeleton;
use super::so3;

/// Gradient of a loss with respect to the rotations of the chosen joints and the translation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseGradient {
    /// `∂L/∂θ_j` for each chosen joint, in the order they were given.
    pub rotations: Vec<Vec3>,
    pub translation: Vec3,
}

/// Reusable buffers for [`BodyModel::pose_vjp_with`].
#[derive(Clone, Debug, Default)]
pub struct VjpScratch {
    torque: Vec<Vec3A>,
    force: Vec<Vec3A>,
    pose_feature_grad: Vec<[f32; 9]>,
}

/// `∂x/∂θ` for a list of points and chosen joints.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseJacobian {
    /// One row per point: the vertices first, then the other points, in the order given.
    pub rows: usize,
    /// Three per chosen joint (the axis-angle components).
    pub cols: usize,
    /// `data[row * cols + 3 * p + c] = ∂x_row / ∂θ_{joint p, c}`.
    pub data: Vec<Vec3>,
}

impl PoseJacobian {
    pub fn get(&self, row: usize, col: usize) -> Vec3 {
        self.data[row * self.cols + col]
    }
}

/// What [`BodyModel::accumulate_vertex`] needs besides the vertex.
struct VertexContext<'a> {
    skel: &'a PosedSkeleton,
    centre: Vec3A,
    joints: &'a [usize],
    plain: bool,
    blend: Option<&'a super::model::PoseBlend>,
}

impl BodyModel {
    /// Vector-Jacobian product: given `∂L/∂x` for the posed vertices `vertices` (`d_vertices`)
    /// and for other posed points (`d_points`), returns `∂L/∂θ_j` for each joint in `joints`
    /// (model indices) and `∂L/∂t` for the translation.
    pub fn pose_vjp(
        &self,
        skel: &PosedSkeleton,
        vertices: &[u32],
        d_vertices: &[Vec3],
        points: &[SkinnedPoint],
        d_points: &[Vec3],
        joints: &[usize],
    ) -> PoseGradient {
        let mut out = PoseGradient::default();
        self.pose_vjp_with(
            skel,
            vertices,
            d_vertices,
            points,
            d_points,
            joints,
            &mut VjpScratch::default(),
            &mut out,
        );
        out
    }

    /// [`Self::pose_vjp`] into reused buffers (no allocation after the first call).
    #[allow(clippy::too_many_arguments)]
    pub fn pose_vjp_with(
        &self,
        skel: &PosedSkeleton,
        vertices: &[u32],
        d_vertices: &[Vec3],
        points: &[SkinnedPoint],
        d_points: &[Vec3],
        joints: &[usize],
        scratch: &mut VjpScratch,
        out: &mut PoseGradient,
    ) {
        let nj = self.num_joints();
        // Torques are taken about a point near the joints of interest, so that lever arms stay
        // small numbers in f32 even far from the origin.
        let centre = joints.first().map_or(Vec3A::ZERO, |&j| skel.world_from_joint[j].translation);
        scratch.torque.clear();
        scratch.torque.resize(nj, Vec3A::ZERO);
        scratch.force.clear();
        scratch.force.resize(nj, Vec3A::ZERO);
        let blend = self.pose_blend.as_ref().filter(|_| !skel.pose_feature.is_empty());
        if blend.is_some() {
            scratch.pose_feature_grad.clear();
            scratch.pose_feature_grad.resize(joints.len(), [0.0; 9]);
        }
        let plain = self.shape_blend.is_none() && self.pose_blend.is_none();
        let (torque, force) = (&mut scratch.torque, &mut scratch.force);

        let ctx = VertexContext { skel, centre, joints, plain, blend };
        for (&v, g) in vertices.iter().zip(d_vertices) {
            self.accumulate_vertex(
                &ctx,
                v as usize,
                Vec3A::from(*g),
                torque,
                force,
                &mut scratch.pose_feature_grad,
            );
        }
        for (p, g) in points.iter().zip(d_points) {
            let g = Vec3A::from(*g);
            let (k, x) = match *p {
                SkinnedPoint::Vertex(v) => {
                    self.accumulate_vertex(
                        &ctx,
                        v as usize,
                        g,
                        torque,
                        force,
                        &mut scratch.pose_feature_grad,
                    );
                    continue;
                }
                SkinnedPoint::Joint(j) => (j, skel.world_from_joint[j].translation),
                SkinnedPoint::Rigid { joint, rest } => {
                    (joint, skel.world_from_rest[joint].transform_point3a(rest.into()))
                }
            };
            torque[k] += (x - centre).cross(g);
            force[k] += g;
        }
        // Subtree sums: children come after their parents.
        for j in (0..nj).rev() {
            if let Some(p) = self.parents[j] {
                let (t, f) = (torque[j], force[j]);
                torque[p] += t;
                force[p] += f;
            }
        }
        out.translation = (0..nj).filter(|&j| self.parents[j].is_none()).map(|j| Vec3::from(force[j])).sum();
        out.rotations.clear();
        for (i, &j) in joints.iter().enumerate() {
            let lever = skel.world_from_joint[j].translation - centre;
            let m = torque[j] - lever.cross(force[j]);
            let parent_rot = self.parents[j].map_or(Mat3A::IDENTITY, |p| skel.world_from_joint[p].matrix3);
            let mut d_omega = parent_rot.transpose() * m;
            if blend.is_some() && j > 0 {
                let q = &scratch.pose_feature_grad[i];
                let q = Mat3A::from(Mat3::from_cols_array(q).transpose());
                let a = q * skel.local_rotations[j].transpose();
                d_omega +=
                    Vec3A::new(a.y_axis.z - a.z_axis.y, a.z_axis.x - a.x_axis.z, a.x_axis.y - a.y_axis.x);
            }
            out.rotations.push(Vec3::from(so3::left_jacobian(skel.axis_angles[j]).transpose() * d_omega));
        }
    }

    /// Adds one vertex's upstream gradient `g` to the per-joint torques and forces (and to the
    /// pose-feature gradients of the chosen joints when there are pose blend shapes).
    #[inline]
    fn accumulate_vertex(
        &self,
        ctx: &VertexContext<'_>,
        v: usize,
        g: Vec3A,
        torque: &mut [Vec3A],
        force: &mut [Vec3A],
        feature_grad: &mut [[f32; 9]],
    ) {
        let skel = ctx.skel;
        let rest =
            Vec3A::from(if ctx.plain { self.rest_vertices[v] } else { self.corrected_rest_vertex(skel, v) });
        let mut blend_m = Mat3A::ZERO;
        for (k, w) in self.weights[v].iter() {
            let a = &skel.world_from_rest[k];
            let x = a.transform_point3a(rest) - ctx.centre;
            torque[k] += w * x.cross(g);
            force[k] += w * g;
            if ctx.blend.is_some() {
                blend_m += a.matrix3 * w;
            }
        }
        if let Some(pb) = ctx.blend {
            let h = blend_m.transpose() * g;
            let nf = skel.pose_feature.len();
            for (slot, &j) in feature_grad.iter_mut().zip(ctx.joints) {
                if j == 0 {
                    continue;
                }
                let off = 9 * (j - 1);
                for d in 0..3 {
                    let row = &pb.dirs[(3 * v + d) * nf + off..][..9];
                    for (s, r) in slot.iter_mut().zip(row) {
                        *s += h[d] * r;
                    }
                }
            }
        }
    }

    /// The full Jacobian `∂x/∂θ` of the posed `vertices` and `points` with respect to the
    /// rotations of `joints`. Meant for checks and small problems; [`Self::pose_vjp`] is the fast
    /// path for gradients.
    pub fn pose_jacobian(
        &self,
        skel: &PosedSkeleton,
        vertices: &[u32],
        points: &[SkinnedPoint],
        joints: &[usize],
    ) -> PoseJacobian {
        let nj = self.num_joints();
        let rows = vertices.len() + points.len();
        let cols = 3 * joints.len();
        let mut data = vec![Vec3::ZERO; rows * cols];
        let in_subtree: Vec<Vec<bool>> =
            joints.iter().map(|&j| (0..nj).map(|k| self.is_ancestor_or_self(j, k)).collect()).collect();
        // World angular velocities Ω_c and local ones ω_c per chosen joint.
        let axes: Vec<([Vec3A; 3], [Vec3A; 3])> = joints
            .iter()
            .map(|&j| {
                let jl = so3::left_jacobian(skel.axis_angles[j]);
                let parent_rot =
                    self.parents[j].map_or(Mat3A::IDENTITY, |p| skel.world_from_joint[p].matrix3);
                let local = [jl.x_axis, jl.y_axis, jl.z_axis];
                (local.map(|w| parent_rot * w), local)
            })
            .collect();
        let blend = self.pose_blend.as_ref().filter(|_| !skel.pose_feature.is_empty());
        let plain = self.shape_blend.is_none() && self.pose_blend.is_none();
        let mut row = 0;
        for &v in vertices {
            let v = v as usize;
            let rest =
                Vec3A::from(if plain { self.rest_vertices[v] } else { self.corrected_rest_vertex(skel, v) });
            let inf = &self.weights[v];
            let blend_m: Mat3A =
                inf.iter().map(|(k, w)| skel.world_from_rest[k].matrix3 * w).fold(Mat3A::ZERO, |a, b| a + b);
            for (p, &j) in joints.iter().enumerate() {
                let gj = skel.world_from_joint[j].translation;
                let mut r = Vec3A::ZERO;
                for (k, w) in inf.iter() {
                    if in_subtree[p][k] {
                        r += w * (skel.world_from_rest[k].transform_point3a(rest) - gj);
                    }
                }
                for c in 0..3 {
                    let mut d = axes[p].0[c].cross(r);
                    if let Some(pb) = blend
                        && j > 0
                    {
                        let nf = skel.pose_feature.len();
                        let dr = Mat3::from(so3::skew(axes[p].1[c]) * skel.local_rotations[j]);
                        // Row-major entries of ∂R_j/∂θ_c against the feature rows.
                        let drm = dr.transpose().to_cols_array();
                        let mut offset = Vec3A::ZERO;
                        for dd in 0..3 {
                            let dirs = &pb.dirs[(3 * v + dd) * nf + 9 * (j - 1)..][..9];
                            offset[dd] = dirs.iter().zip(&drm).map(|(a, b)| a * b).sum();
                        }
                        d += blend_m * offset;
                    }
                    data[row * cols + 3 * p + c] = d.into();
                }
            }
            row += 1;
        }
        for point in points {
            let (k, x) = match *point {
                SkinnedPoint::Vertex(v) => {
                    let sub = self.pose_jacobian(skel, &[v], &[], joints);
                    data[row * cols..(row + 1) * cols].copy_from_slice(&sub.data);
                    row += 1;
                    continue;
                }
                SkinnedPoint::Joint(j) => (j, skel.world_from_joint[j].translation),
                SkinnedPoint::Rigid { joint, rest } => {
                    (joint, skel.world_from_rest[joint].transform_point3a(rest.into()))
                }
            };
            for (p, &j) in joints.iter().enumerate() {
                if !in_subtree[p][k] {
                    continue;
                }
                let r = x - skel.world_from_joint[j].translation;
                for c in 0..3 {
                    data[row * cols + 3 * p + c] = axes[p].0[c].cross(r).into();
                }
            }
            row += 1;
        }
        PoseJacobian { rows, cols, data }
    }
}
