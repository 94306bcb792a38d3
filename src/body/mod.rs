//! Skinned body models: one linear-blend-skinning type for every body, on the SMPL-H layout.
//!
//! - [`layout`]: SMPL-H's 52 joints as types ([`Joint`], [`Side`], [`Finger`], [`HandJoint`]),
//!   MANO and OpenPose hand orders.
//! - [`model`]: [`BodyModel`] (rest mesh, joint tree, top-4 skinning weights, optional shape and
//!   pose blend shapes, the SMPL-H map) with its sanity check and the hand region.
//! - [`pose`]: [`BodyPose`] (axis-angle per joint, translation, betas), forward kinematics
//!   ([`PosedSkeleton`]), skinning, posed meshes and hand keypoints.
//! - [`gltf_skin`]: any glTF skin mapped onto SMPL-H by names; [`makehuman`]: the built-in CC0
//!   body ([`BodyModel::builtin_makehuman`]).
//! - [`name_map`]: which rig joint is which SMPL-H joint: presets (MakeHuman/UE4, Mixamo,
//!   Rigify, SMPL-H), a user map in JSON, the rig check.
//! - [`smplh_npz`]: the user's own SMPL-H `.npz` model file ([`BodyModel::load_smplh_npz`]).
//! - [`mano`]: MANO hand pose onto the body (the paper's Eq. 1).
//! - [`derivatives`]: Jacobians and vector-Jacobian products of posed points with respect to
//!   joint rotations.
//! - [`so3`]: exponential map, logarithm and left Jacobian of rotations.

pub mod derivatives;
pub mod error;
pub mod gltf_skin;
pub mod layout;
pub mod limits;
pub mod makehuman;
pub mod mano;
pub mod model;
pub mod name_map;
pub mod pose;
pub mod smplh_npz;
pub mod so3;

#[cfg(test)]
pub(crate) mod test_rig;
#[cfg(test)]
mod tests;

pub use derivatives::{PoseGradient, PoseJacobian, VjpScratch};
pub use error::BodyError;
pub use gltf_skin::{SkinNameMap, SkinReport, gltf_skin_from_slice, load_gltf_skin};
pub use layout::{Finger, HandJoint, HandKeypoint, Joint, Side};
pub use limits::{HandLimits, JointLimit, JointRange};
pub use makehuman::makehuman_name_map;
pub use model::{BodyModel, Influences, ModelError, PoseBlend, ShapeBlend, SkinnedPoint, SmplhMap};
pub use name_map::{MapChoice, NamePreset, RigCheck, RigNames, UserMap};
pub use pose::{BodyPose, PackedSkin, PosedSkeleton};
pub use smplh_npz::{SMPLH_FINGERTIP_VERTICES, SMPLH_NPZ_ARRAYS, SMPLH_NUM_VERTICES};
