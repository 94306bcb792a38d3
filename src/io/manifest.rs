//! `scene.json`, format `grasphoi-scene/1`: the serde types, exactly as documented in
//! `docs/scene-bundle.md`. Paths are relative to the bundle folder.

use serde::{Deserialize, Serialize};

use crate::body::Side;
/// The `camera` object: pinhole intrinsics, defined with the camera model in [`crate::camera`].
pub use crate::camera::CameraIntrinsics;

/// The format tag every v1 manifest carries.
pub const FORMAT_V1: &str = "grasphoi-scene/1";

/// The JSON Schema (draft 2020-12) of a v1 manifest, `docs/scene-bundle.schema.json`: strict
/// (only the fields below), with the ranges a schema can state; `grasphoi schema` prints it.
pub const SCENE_SCHEMA: &str = include_str!("../../docs/scene-bundle.schema.json");

/// Name of the built-in body model.
pub const BUILTIN_MAKEHUMAN: &str = "builtin:makehuman";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneManifest {
    /// Always [`FORMAT_V1`].
    pub format: String,
    /// RGB image (PNG or JPEG).
    pub image: String,
    pub camera: CameraIntrinsics,
    /// Metric depth: `.npy` (H×W float32/float64, metres) or 16-bit PNG (millimetres);
    /// 0 or non-finite is invalid.
    pub depth: String,
    pub object: ObjectEntry,
    pub body: BodyEntry,
    #[serde(default)]
    pub hands: Vec<HandEntry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<GroundTruth>,
    /// Overrides of the pipeline's defaults (documented with the pipeline).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<serde_json::Value>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectEntry {
    /// Noun for the object ("mug"), used in the inpainting prompt.
    pub name: String,
    /// Object mesh (GLB/glTF/OBJ) in its own canonical frame and scale.
    pub mesh: String,
    /// Visible-object mask S_vis (PNG, nonzero = object), image-sized.
    pub mask: String,
    /// Optional inpainted amodal cutout (RGBA PNG, image-sized).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amodal_image: Option<String>,
    /// Optional amodal mask S_a (PNG, image-sized).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amodal_mask: Option<String>,
    /// Optional initial pose of the object mesh in the camera frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_init: Option<RigidPose>,
}

/// `p_in_camera = rotation · p_in_object + translation`; `rotation` row by row, `translation` in
/// metres. Optional `scale` multiplies the object first (default 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigidPose {
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub scale: f64,
}

impl RigidPose {
    /// The rotation as a matrix (`rotation` holds its rows).
    pub fn rotation_matrix(&self) -> glam::DMat3 {
        glam::DMat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// `p ↦ scale · R p + t` applied to every vertex of `mesh`.
    pub fn place(&self, mesh: &crate::geometry::TriMesh) -> crate::geometry::TriMesh {
        let (r, t) = (self.rotation_matrix(), glam::DVec3::from_array(self.translation));
        let positions =
            mesh.positions.iter().map(|p| (self.scale * (r * p.as_dvec3()) + t).as_vec3()).collect();
        crate::geometry::TriMesh::new(positions, mesh.triangles.clone())
    }
}

fn one() -> f64 {
    1.0
}

#[expect(clippy::trivially_copy_pass_by_ref, reason = "serde's skip_serializing_if passes a reference")]
fn is_one(x: &f64) -> bool {
    *x == 1.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BodyEntry {
    /// [`BUILTIN_MAKEHUMAN`], or a path to an SMPL-H `.npz` or a glTF skin (`.glb`/`.gltf`).
    pub model: String,
    /// Root rotation, axis-angle (radians), camera frame.
    pub global_orient: [f64; 3],
    /// The 21 SMPL-H body joints after the pelvis, axis-angle each.
    pub body_pose: Vec<[f64; 3]>,
    /// Shape coefficients (may be empty).
    #[serde(default)]
    pub betas: Vec<f64>,
    /// Root translation, metres, camera frame.
    pub transl: [f64; 3],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandSide {
    Left,
    Right,
}

impl From<HandSide> for Side {
    fn from(side: HandSide) -> Self {
        match side {
            HandSide::Left => Side::Left,
            HandSide::Right => Side::Right,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandEntry {
    pub side: HandSide,
    /// Hand box `[x0, y0, x1, y1]` in pixels.
    #[serde(rename = "box")]
    pub bbox: [f64; 4],
    /// The detector's hand–object contact link.
    pub contact: bool,
    /// The linked object's box `[x0, y0, x1, y1]`, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_box: Option<[f64; 4]>,
    pub mano: ManoEntry,
    /// 21 keypoints in OpenPose order, `[x, y, confidence]`, pixels.
    pub keypoints_2d: Vec<[f64; 3]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ManoEntry {
    /// The hand's global orientation, axis-angle, camera frame.
    pub global_orient: [f64; 3],
    /// 15 finger joints (MANO order: index, middle, pinky, ring, thumb; 3 each), axis-angle.
    pub hand_pose: Vec<[f64; 3]>,
}

/// Ground truth for evaluation (synthetic scenes, benchmarks).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<BodyEntry>,
    /// Finger poses of the true grasp, per hand.
    #[serde(default)]
    pub hands: Vec<GroundTruthHand>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<GroundTruthObject>,
    /// The hands that truly touch the object.
    #[serde(default)]
    pub contact_hands: Vec<HandSide>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthHand {
    pub side: HandSide,
    pub mano: ManoEntry,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthObject {
    /// The true object mesh (in its own frame), relative path.
    pub mesh: String,
    /// Its true pose (and scale) in the camera frame.
    pub pose: RigidPose,
}
