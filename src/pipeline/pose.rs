//! Stage 5, the initial object pose (paper S2.4).
//!
//! The pose places the sphere-scaled mesh `Ṽ = s_sph V` (the bundle's mesh in its own frame) in
//! the camera: `V_o = R Ṽ + t`.
//! 1. The bundle's `object.pose_init` when present (a FoundationPose-like estimate).
//! 2. Otherwise the tool's own registration of `Ṽ` to the back-projected cloud: the 24 rotations
//!    that map the mesh's axes onto the camera's, each started at the cloud's median pushed back by
//!    the mesh radius along the viewing ray, refined by point-to-surface ICP (rigid Procrustes on
//!    closest points), scored by silhouette IoU against S_a minus the mean cloud residual over the
//!    mesh radius; the best hypothesis wins.
//! 3. Last: the paper's mask-centred initialisation — the mask centroid back-projected at the
//!    interacting hand's depth (or the mask's median depth), identity rotation, the mesh rescaled
//!    so its projected size matches the mask's.

use glam::{Mat3, Quat, Vec3};

use super::{StageError, StageId, Warning};
use crate::camera::CameraIntrinsics;
use crate::geometry::{MeshBvh, TriMesh};
use crate::io::manifest::RigidPose;
use crate::metrics::mask_iou;
use crate::metrics::pose::similarity_procrustes;
use crate::raster::Mask;
use crate::synth::raster::{RasterMesh, RasterScene, full_mask};

/// Where the pose came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    Bundle,
    Registration,
    MaskCentred,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PoseOutput {
    pub source: PoseSource,
    /// `V_o = scale · R Ṽ + t`; `scale` is 1 except for the mask-centred fallback and a bundle
    /// pose that carries one.
    #[serde(with = "quat_serde")]
    pub rotation: Quat,
    pub translation: [f32; 3],
    pub scale: f32,
    /// Silhouette IoU of the placed mesh against S_a.
    pub iou: f64,
    /// Mean distance (m) from the cloud to the placed mesh, when there is a cloud.
    pub cloud_residual_m: Option<f64>,
}

mod quat_serde {
    pub fn serialize<S: serde::Serializer>(q: &glam::Quat, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&q.to_array(), s)
    }
}

impl PoseOutput {
    /// The placed mesh.
    pub fn place(&self, sphere_scaled: &TriMesh) -> TriMesh {
        sphere_scaled.transformed(&glam::Affine3A::from_scale_rotation_translation(
            Vec3::splat(self.scale),
            self.rotation,
            Vec3::from_array(self.translation),
        ))
    }
}

fn silhouette_iou(mesh: &TriMesh, camera: &CameraIntrinsics, target: &Mask) -> f64 {
    let scene = RasterScene::new(*camera).with_mesh(RasterMesh::uniform(mesh.clone(), Vec3::ONE, 1));
    mask_iou(&full_mask(&scene, 1), target).unwrap_or(0.0)
}

/// The 24 proper rotations that permute and flip the coordinate axes.
fn axis_rotations() -> Vec<Quat> {
    let axes = [Vec3::X, Vec3::Y, Vec3::Z, Vec3::NEG_X, Vec3::NEG_Y, Vec3::NEG_Z];
    let mut out = Vec::new();
    for a in axes {
        for b in axes {
            if a.dot(b).abs() < 0.5 {
                out.push(Quat::from_mat3(&Mat3::from_cols(a, b, a.cross(b))).normalize());
            }
        }
    }
    out
}

/// Point-to-surface ICP of `cloud` (camera) onto `mesh` (own frame) from `(r, t)`.
fn icp(bvh: &MeshBvh, cloud: &[Vec3], mut r: Quat, mut t: Vec3, iterations: usize) -> (Quat, Vec3, f64) {
    let mut residual = f64::INFINITY;
    for _ in 0..iterations {
        let inv = r.inverse();
        let mut src = Vec::with_capacity(cloud.len());
        let mut sum = 0.0;
        for &p in cloud {
            let c = bvh.closest_point(inv * (p - t));
            sum += f64::from(c.distance);
            src.push(c.point);
        }
        residual = sum / cloud.len() as f64;
        let Some(fit) = similarity_procrustes(&src, cloud) else { break };
        // Rigid: keep Horn's rotation, recentre the translation with scale 1.
        let rot = Quat::from_mat3(&fit.rotation.as_mat3()).normalize();
        let cs = src.iter().copied().sum::<Vec3>() / src.len() as f32;
        let ct = cloud.iter().copied().sum::<Vec3>() / cloud.len() as f32;
        (r, t) = (rot, ct - rot * cs);
    }
    (r, t, residual)
}

/// Runs the stage. `sphere_scaled` is `s_sph V` in the mesh's own frame; `cloud` the scale
/// stage's filtered cloud; `hand_depth_m` the interacting hand's depth when known.
#[expect(clippy::too_many_arguments, reason = "one input per upstream output the stage reads")]
pub fn initial_pose(
    sphere_scaled: &TriMesh,
    camera: &CameraIntrinsics,
    amodal: &Mask,
    cloud: &[Vec3],
    bundle_pose: Option<&RigidPose>,
    hand_depth_m: Option<f32>,
    min_points: usize,
    warnings: &mut Vec<Warning>,
) -> Result<PoseOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Pose, message);
    sphere_scaled.sanity_check().map_err(|e| StageError::mesh(StageId::Pose, "object mesh", e))?;
    if amodal.count() == 0 {
        return Err(err("the amodal mask is empty".into()));
    }
    let radius = sphere_scaled.positions.iter().map(|p| p.length()).fold(0.0_f32, f32::max);
    let bvh = MeshBvh::new(sphere_scaled).map_err(|e| StageError::mesh(StageId::Pose, "object mesh", e))?;
    let residual_of = |r: Quat, t: Vec3| -> Option<f64> {
        (!cloud.is_empty()).then(|| {
            let inv = r.inverse();
            cloud.iter().map(|&p| f64::from(bvh.closest_point(inv * (p - t)).distance)).sum::<f64>()
                / cloud.len() as f64
        })
    };
    if let Some(p) = bundle_pose {
        let m = p.rotation_matrix().as_mat3();
        let rotation = Quat::from_mat3(&m).normalize();
        let translation = Vec3::from_array(p.translation.map(|v| v as f32));
        let out = PoseOutput {
            source: PoseSource::Bundle,
            rotation,
            translation: translation.to_array(),
            scale: p.scale as f32,
            iou: 0.0,
            cloud_residual_m: residual_of(rotation, translation),
        };
        let iou = silhouette_iou(&out.place(sphere_scaled), camera, amodal);
        return Ok(PoseOutput { iou, ..out });
    }
    if cloud.len() >= min_points {
        warnings.push(Warning {
            stage: StageId::Pose,
            message: "no initial pose in the bundle: registering the sphere-scaled mesh to the depth cloud"
                .into(),
        });
        let mut centre = cloud.iter().copied().sum::<Vec3>() / cloud.len() as f32;
        // The cloud is the visible front: the object's centre lies about a radius behind it.
        centre += radius * 0.5 * centre.normalize_or(Vec3::Z);
        let mut best: Option<PoseOutput> = None;
        for r0 in axis_rotations() {
            let (r, t, residual) = icp(&bvh, cloud, r0, centre, 15);
            let candidate = PoseOutput {
                source: PoseSource::Registration,
                rotation: r,
                translation: t.to_array(),
                scale: 1.0,
                iou: 0.0,
                cloud_residual_m: Some(residual),
            };
            let iou = silhouette_iou(&candidate.place(sphere_scaled), camera, amodal);
            let score =
                |p: &PoseOutput| p.iou - p.cloud_residual_m.unwrap_or(0.0) / f64::from(radius.max(1e-6));
            let candidate = PoseOutput { iou, ..candidate };
            if best.as_ref().is_none_or(|b| score(&candidate) > score(b)) {
                best = Some(candidate);
            }
        }
        if let Some(b) = best {
            return Ok(b);
        }
    }
    warnings.push(Warning {
        stage: StageId::Pose,
        message: "no initial pose and too few depth points: mask-centred initialisation at the hand's depth"
            .into(),
    });
    let b = amodal.bounding_box().ok_or_else(|| err("the amodal mask is empty".into()))?;
    let (mut sx, mut sy, mut n) = (0.0_f64, 0.0_f64, 0.0_f64);
    for (k, _) in amodal.data.iter().enumerate().filter(|(_, on)| **on) {
        sx += f64::from(k as u32 % amodal.width) + 0.5;
        sy += f64::from(k as u32 / amodal.width) + 0.5;
        n += 1.0;
    }
    let z = f64::from(
        hand_depth_m
            .ok_or_else(|| err("no depth for the object: no cloud and no interacting hand".into()))?,
    );
    let t = Vec3::new(
        ((sx / n - camera.cx) * z / camera.fx) as f32,
        ((sy / n - camera.cy) * z / camera.fy) as f32,
        z as f32,
    );
    let extent = f64::from(sphere_scaled.aabb().map_or(1.0, |a| a.extent().length()));
    let f = 0.5 * (camera.fx + camera.fy);
    let scale = (b.diagonal() * z / f / extent.max(1e-9)) as f32;
    let out = PoseOutput {
        source: PoseSource::MaskCentred,
        rotation: Quat::IDENTITY,
        translation: t.to_array(),
        scale,
        iou: 0.0,
        cloud_residual_m: None,
    };
    let iou = silhouette_iou(&out.place(sphere_scaled), camera, amodal);
    Ok(PoseOutput { iou, ..out })
}
