//! The built-in body: MakeHuman's hm08 base mesh with the MPFB2 "game_engine" rig (CC0).
//!
//! 13,380 vertices, 26,756 triangles, 53 skin joints, A-pose, +Y up, +Z front, metres, feet at
//! y = −0.817. Its joints map onto SMPL-H by name:
//!
//! | MakeHuman | SMPL-H |
//! |---|---|
//! | `pelvis` | pelvis |
//! | `spine_01`, `spine_02`, `spine_03` | spine1, spine2, spine3 |
//! | `neck_01`, `head` | neck, head |
//! | `thigh_{l,r}`, `calf_{l,r}`, `foot_{l,r}`, `ball_{l,r}` | {left,right}_hip, _knee, _ankle, _foot |
//! | `clavicle_{l,r}`, `upperarm_{l,r}`, `lowerarm_{l,r}`, `hand_{l,r}` | {left,right}_collar, _shoulder, _elbow, _wrist |
//! | `{index,middle,pinky,ring,thumb}_0{1,2,3}_{l,r}` | {left,right}_{finger}{1,2,3} |
//! | `Root` (at the floor, parent of `pelvis`) | none: kept as the kinematic root at zero rotation, its weight moved to the pelvis |
//!
//! The ten non-skin nodes `{finger}_tip_{l,r}` are the fingertips, carried rigidly by the
//! finger's third joint. Rest joint rotations are identity (world-aligned, as in MANO and SMPL),
//! and each inverse bind matrix is a pure translation, so the rest mesh is the file's mesh.

use std::collections::HashMap;

use super::error::BodyError;
use super::gltf_skin::{SkinNameMap, SkinReport, builtin_path, gltf_skin_from_slice};
use super::layout::{Finger, HandJoint, Joint, Side};
use super::model::BodyModel;

/// The shipped GLB, compiled into the binary.
pub const MAKEHUMAN_BODY_GLB: &[u8] =
    include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/makehuman_cc0/makehuman_body.glb"));

/// Vertex count of the MakeHuman hm08 base mesh.
pub const MAKEHUMAN_NUM_VERTICES: usize = 13_380;

/// The MakeHuman game-engine rig's names for the SMPL-H joints and fingertips.
pub fn makehuman_name_map() -> SkinNameMap {
    let mut joints = HashMap::new();
    let mut put = |name: String, joint: Joint| {
        joints.insert(name, joint);
    };
    put("pelvis".into(), Joint::Pelvis);
    put("spine_01".into(), Joint::Spine1);
    put("spine_02".into(), Joint::Spine2);
    put("spine_03".into(), Joint::Spine3);
    put("neck_01".into(), Joint::Neck);
    put("head".into(), Joint::Head);
    let mut fingertips = HashMap::new();
    for side in Side::BOTH {
        let s = match side {
            Side::Left => "l",
            Side::Right => "r",
        };
        put(format!("thigh_{s}"), Joint::Hip(side));
        put(format!("calf_{s}"), Joint::Knee(side));
        put(format!("foot_{s}"), Joint::Ankle(side));
        put(format!("ball_{s}"), Joint::Foot(side));
        put(format!("clavicle_{s}"), Joint::Collar(side));
        put(format!("upperarm_{s}"), Joint::Shoulder(side));
        put(format!("lowerarm_{s}"), Joint::Elbow(side));
        put(format!("hand_{s}"), Joint::Wrist(side));
        for finger in Finger::MANO_ORDER {
            for level in 1..=3u8 {
                put(
                    format!("{}_0{level}_{s}", finger.name()),
                    Joint::Hand(HandJoint { side, finger, level }),
                );
            }
            fingertips.insert(format!("{}_tip_{s}", finger.name()), (side, finger));
        }
    }
    SkinNameMap { joints, fingertips }
}

impl BodyModel {
    /// The built-in MakeHuman body (CC0), mapped onto SMPL-H.
    pub fn builtin_makehuman() -> Result<BodyModel, BodyError> {
        Self::builtin_makehuman_with_report().map(|(m, _)| m)
    }

    /// [`Self::builtin_makehuman`] with the loader's report.
    pub fn builtin_makehuman_with_report() -> Result<(BodyModel, SkinReport), BodyError> {
        let path = builtin_path("makehuman");
        let (mut model, report) =
            gltf_skin_from_slice(MAKEHUMAN_BODY_GLB, &path, None, &makehuman_name_map())?;
        if model.num_vertices() != MAKEHUMAN_NUM_VERTICES {
            return Err(BodyError::VertexCount {
                found: model.num_vertices(),
                expected: MAKEHUMAN_NUM_VERTICES,
                path,
            });
        }
        model.name = "builtin:makehuman".into();
        Ok((model, report))
    }
}
