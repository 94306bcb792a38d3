//! The parameters of a result's states: what `result.json`'s `parameters` section and
//! `result_params.npz` hold, so a fix can leave the tool and come back in.
//!
//! A result has up to three states: `input` (the bundle's body with the hands assembled from
//! WiLoR, the object as placement and the editor left it), `seated` (the object scaled about the
//! camera by the seating depth `N`) and `refined` (the refined arms and fingers, the object scaled
//! again by `s_o`). Each state is a [`ResultState`]: the body pose and the object's placement.
//!
//! **Body** (SMPL-H / SMPL-X layout, camera frame, axis-angle): `global_orient` (the pelvis),
//! `body_pose` (SMPL-H joints 1–21, the wrists included), `transl`, `betas`. **Hands**: per side
//! the MANO global orientation of the wrist (camera frame, as the bundle's
//! `hands[].mano.global_orient`) and the 15 finger rotations in MANO order (index, middle, pinky,
//! ring, thumb; joints 1–3), through [`crate::body::mano`]: relative to MANO's flat hand, as the
//! bundle's hands are (a MANO or SMPL-H layer reproduces them with `flat_hand_mean=True`). For a
//! model whose rest hand is not MANO's (MakeHuman), the finger rotations are turned into MANO's
//! rest hand frame (`C θ`, [`crate::body::BodyModel::mano_from_rest_hand`]);
//! [`StateParameters::body_pose`] turns them back.
//!
//! **Object**: `p_camera = R (s p_object) + t`, where `p_object` is a vertex of the bundle's
//! object mesh in its own frame and units. `camera_from_object` is the rigid 4×4 `[R t; 0 1]`
//! (FoundationPose's `ob_in_cam` for the mesh scaled by `s`), `object_from_camera` its inverse
//! `[Rᵀ −Rᵀt; 0 1]`, `object_scale` is `s` (the sphere scale `s_sph`, the placement's scale, `N`
//! and `s_o` together). `N` and `s_o` are also given alone (1 where the state has not applied
//! them).
//!
//! **`result_params.npz`** ([`params_npz_bytes`], the refined state, else the last one) uses the
//! key names and shapes a SMPL-H / SMPL-X loader reads and `grasphoi import --body` takes back:
//! `global_orient (1,3)`, `body_pose (1,63)`, `transl (1,3)`, `left_hand_pose (1,45)`,
//! `right_hand_pose (1,45)` (float32), `betas (1,B)` (float32, `B` may be 0),
//! `camera_from_object (4,4)`, `object_from_camera (4,4)` (float64, row-major as numpy reads
//! them), `object_scale (1,)`, `seat_n (1,)`, `object_scale_refine (1,)` (float64); the object
//! entries only when the state has an object.

use glam::{DAffine3, DMat4, DQuat, DVec3, Vec3};

use crate::body::layout::NUM_HAND_JOINTS;
use crate::body::{BodyModel, BodyPose, Joint, PosedSkeleton, Side};

/// The name of the parameter file in a result folder.
pub const PARAMS_FILE: &str = "result_params.npz";

/// One state of a result, as the pipeline left it.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultState {
    /// `input`, `seated` or `refined`.
    pub name: &'static str,
    pub pose: BodyPose,
    /// Camera from the bundle's object mesh (its own frame and units), scale included; `None`
    /// before the object is placed.
    pub camera_from_object: Option<DAffine3>,
    /// The seating depth `N` applied (1 before seating).
    pub seat_n: f64,
    /// The refinement's object scale `s_o` applied (1 before refinement).
    pub object_scale_refine: f64,
}

/// A placement split into its rigid part and its uniform scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectPlacement {
    pub rotation: DQuat,
    pub translation: DVec3,
    pub scale: f64,
}

impl ObjectPlacement {
    /// The rotation, translation and scale of `camera_from_object`, whose linear part is a
    /// positive multiple of a rotation (the scale is the cube root of its determinant). `None`
    /// for a degenerate or mirroring transform.
    pub fn of(camera_from_object: &DAffine3) -> Option<Self> {
        let m = camera_from_object.matrix3;
        let det = m.determinant();
        if !det.is_finite() || det <= 0.0 {
            return None;
        }
        let scale = det.cbrt();
        let rotation = DQuat::from_mat3(&(m * (1.0 / scale))).normalize();
        Some(Self { rotation, translation: camera_from_object.translation, scale })
    }

    /// The rigid `camera_from_object` (without the scale).
    pub fn rigid(&self) -> DMat4 {
        DMat4::from_rotation_translation(self.rotation, self.translation)
    }

    /// The whole transform, scale included.
    pub fn affine(&self) -> DAffine3 {
        DAffine3::from_scale_rotation_translation(DVec3::splat(self.scale), self.rotation, self.translation)
    }
}

/// One hand's parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandParameters {
    /// MANO global orientation of the wrist, axis-angle, camera frame.
    pub global_orient: [f32; 3],
    /// The 15 finger rotations, MANO order, relative to MANO's flat hand.
    pub hand_pose: Vec<[f32; 3]>,
}

/// Both hands.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HandsParameters {
    pub left: HandParameters,
    pub right: HandParameters,
}

/// The object's parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObjectParameters {
    /// Rigid, row by row (module docs).
    pub camera_from_object: [[f64; 4]; 4],
    /// The inverse of `camera_from_object`, row by row.
    pub object_from_camera: [[f64; 4]; 4],
    /// `s` of `p_camera = R (s p_object) + t`.
    pub object_scale: f64,
}

/// One state's parameters, as `result.json` writes them.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StateParameters {
    pub global_orient: [f32; 3],
    /// SMPL-H joints 1–21.
    pub body_pose: Vec<[f32; 3]>,
    pub transl: [f32; 3],
    pub betas: Vec<f32>,
    pub hands: HandsParameters,
    pub object: Option<ObjectParameters>,
    pub seat_n: f64,
    pub object_scale_refine: f64,
}

fn rows(m: &DMat4) -> [[f64; 4]; 4] {
    let t = m.transpose().to_cols_array_2d();
    [t[0], t[1], t[2], t[3]]
}

fn from_rows(r: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(r).transpose()
}

impl StateParameters {
    /// The parameters of `state` of `model`.
    pub fn of(model: &BodyModel, state: &ResultState) -> Self {
        let pose = &state.pose;
        let skel = model.forward(pose);
        let smplh = pose.smplh_rotations(model);
        let hand = |side: Side| hand_parameters(model, pose, &skel, side);
        let object = state.camera_from_object.as_ref().and_then(ObjectPlacement::of).map(|p| {
            let rigid = p.rigid();
            ObjectParameters {
                camera_from_object: rows(&rigid),
                object_from_camera: rows(&rigid.inverse()),
                object_scale: p.scale,
            }
        });
        Self {
            global_orient: smplh[0].to_array(),
            body_pose: smplh[1..22].iter().map(|r| r.to_array()).collect(),
            transl: pose.translation.to_array(),
            betas: pose.betas.clone(),
            hands: HandsParameters { left: hand(Side::Left), right: hand(Side::Right) },
            object,
            seat_n: state.seat_n,
            object_scale_refine: state.object_scale_refine,
        }
    }

    /// The body pose of `model` these parameters describe (the inverse of [`Self::of`] for
    /// every SMPL-H joint; the model's other joints at rest).
    pub fn body_pose(&self, model: &BodyModel) -> BodyPose {
        let v = |a: &[f32; 3]| Vec3::from_array(*a);
        let body: Vec<Vec3> = self.body_pose.iter().map(v).collect();
        let mut pose = BodyPose::from_smplh(
            model,
            v(&self.global_orient),
            &body,
            &[],
            &[],
            v(&self.transl),
            &self.betas,
        );
        for (side, hand) in [(Side::Left, &self.hands.left), (Side::Right, &self.hands.right)] {
            let c = model.mano_from_rest(side);
            for (joint, theta) in Joint::hand(side).zip(&hand.hand_pose) {
                pose.set(model, joint, c.transpose() * v(theta));
            }
        }
        pose
    }

    /// The placement of the object, scale included (`None` without an object).
    pub fn camera_from_object(&self) -> Option<DAffine3> {
        let o = self.object.as_ref()?;
        let m = from_rows(&o.camera_from_object);
        let rigid = DAffine3::from_mat4(m);
        Some(rigid * DAffine3::from_scale(DVec3::splat(o.object_scale)))
    }
}

fn hand_parameters(model: &BodyModel, pose: &BodyPose, skel: &PosedSkeleton, side: Side) -> HandParameters {
    let fingers: [Vec3; NUM_HAND_JOINTS] = model.mano_hand_pose(pose, side);
    HandParameters {
        global_orient: model.mano_global_orient(skel, side).to_array(),
        hand_pose: fingers.iter().map(|r| r.to_array()).collect(),
    }
}

/// `result.json`'s `parameters` section: each state that ran, by name, in order.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ParametersSection {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input: Option<StateParameters>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seated: Option<StateParameters>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub refined: Option<StateParameters>,
}

impl ParametersSection {
    /// The section of `states` of `model`.
    pub fn of(model: &BodyModel, states: &[ResultState]) -> Self {
        let mut out = Self::default();
        for s in states {
            let p = Some(StateParameters::of(model, s));
            match s.name {
                "seated" => out.seated = p,
                "refined" => out.refined = p,
                _ => out.input = p,
            }
        }
        out
    }

    /// The last state's parameters (refined, else seated, else input).
    pub fn last(&self) -> Option<&StateParameters> {
        self.refined.as_ref().or(self.seated.as_ref()).or(self.input.as_ref())
    }
}

/// Why a parameter file cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("cannot encode {PARAMS_FILE}: {0}")]
    Write(#[from] ndarray_npy::WriteNpzError),
    #[error("{PARAMS_FILE}: entry `{key}`: {problem}")]
    Entry { key: &'static str, problem: String },
}

/// The bytes of `result_params.npz` for `p` (module docs).
pub fn params_npz_bytes(p: &StateParameters) -> Result<Vec<u8>, ParamsError> {
    use ndarray::{Array1, Array2};
    let flat32 = |rows: &[[f32; 3]]| rows.iter().flatten().copied().collect::<Vec<f32>>();
    let row32 = |v: Vec<f32>| {
        let n = v.len();
        Array2::from_shape_vec((1, n), v).expect("one row holds every value")
    };
    let mut npz = ndarray_npy::NpzWriter::new(std::io::Cursor::new(Vec::new()));
    npz.add_array("global_orient", &row32(p.global_orient.to_vec()))?;
    npz.add_array("body_pose", &row32(flat32(&p.body_pose)))?;
    npz.add_array("transl", &row32(p.transl.to_vec()))?;
    npz.add_array("betas", &row32(p.betas.clone()))?;
    npz.add_array("left_hand_pose", &row32(flat32(&p.hands.left.hand_pose)))?;
    npz.add_array("right_hand_pose", &row32(flat32(&p.hands.right.hand_pose)))?;
    if let Some(o) = &p.object {
        let mat = |r: &[[f64; 4]; 4]| {
            Array2::from_shape_vec((4, 4), r.iter().flatten().copied().collect()).expect("4×4")
        };
        npz.add_array("camera_from_object", &mat(&o.camera_from_object))?;
        npz.add_array("object_from_camera", &mat(&o.object_from_camera))?;
        npz.add_array("object_scale", &Array1::from_vec(vec![o.object_scale]))?;
    }
    npz.add_array("seat_n", &Array1::from_vec(vec![p.seat_n]))?;
    npz.add_array("object_scale_refine", &Array1::from_vec(vec![p.object_scale_refine]))?;
    Ok(npz.finish()?.into_inner())
}

/// Reads back what [`params_npz_bytes`] wrote (the hands' MANO global orientations, which the
/// file does not carry, are zero; the body pose holds the wrists).
pub fn params_from_npz_bytes(bytes: &[u8]) -> Result<StateParameters, ParamsError> {
    use ndarray::ArrayD;
    let mut npz = ndarray_npy::NpzReader::new(std::io::Cursor::new(bytes))
        .map_err(|e| ParamsError::Entry { key: "(archive)", problem: e.to_string() })?;
    let names = npz.names().map_err(|e| ParamsError::Entry { key: "(archive)", problem: e.to_string() })?;
    let mut f32s = |key: &'static str, shape: &[usize]| -> Result<Vec<f32>, ParamsError> {
        let a: ArrayD<f32> =
            npz.by_name(key).map_err(|e| ParamsError::Entry { key, problem: e.to_string() })?;
        if a.shape() != shape && !(shape == [1, 0] && a.shape().first() == Some(&1)) {
            return Err(ParamsError::Entry {
                key,
                problem: format!("shape {:?}, expected {shape:?}", a.shape()),
            });
        }
        Ok(a.iter().copied().collect())
    };
    let three = |v: Vec<f32>| v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect::<Vec<_>>();
    let go = f32s("global_orient", &[1, 3])?;
    let body = f32s("body_pose", &[1, 63])?;
    let transl = f32s("transl", &[1, 3])?;
    let betas = f32s("betas", &[1, 0])?;
    let left = f32s("left_hand_pose", &[1, 45])?;
    let right = f32s("right_hand_pose", &[1, 45])?;
    let mut f64s = |key: &'static str, shape: &[usize]| -> Result<Vec<f64>, ParamsError> {
        let a: ArrayD<f64> =
            npz.by_name(key).map_err(|e| ParamsError::Entry { key, problem: e.to_string() })?;
        if a.shape() != shape {
            return Err(ParamsError::Entry {
                key,
                problem: format!("shape {:?}, expected {shape:?}", a.shape()),
            });
        }
        Ok(a.iter().copied().collect())
    };
    let object = if names.iter().any(|n| n.trim_end_matches(".npy") == "camera_from_object") {
        let mat =
            |v: Vec<f64>| -> [[f64; 4]; 4] { std::array::from_fn(|i| std::array::from_fn(|j| v[4 * i + j])) };
        Some(ObjectParameters {
            camera_from_object: mat(f64s("camera_from_object", &[4, 4])?),
            object_from_camera: mat(f64s("object_from_camera", &[4, 4])?),
            object_scale: f64s("object_scale", &[1])?[0],
        })
    } else {
        None
    };
    let hand = |v: Vec<f32>| HandParameters { global_orient: [0.0; 3], hand_pose: three(v) };
    Ok(StateParameters {
        global_orient: [go[0], go[1], go[2]],
        body_pose: three(body),
        transl: [transl[0], transl[1], transl[2]],
        betas,
        hands: HandsParameters { left: hand(left), right: hand(right) },
        object,
        seat_n: f64s("seat_n", &[1])?[0],
        object_scale_refine: f64s("object_scale_refine", &[1])?[0],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Finger;
    use crate::math::Rng;

    fn model() -> BodyModel {
        BodyModel::builtin_makehuman().unwrap()
    }

    /// A pose with every SMPL-H joint turned, as a refined result has.
    fn posed(model: &BodyModel, seed: u64) -> BodyPose {
        let mut rng = Rng::new(seed);
        let mut pose = BodyPose::rest(model);
        for joint in Joint::all() {
            let mut a = || rng.uniform(-0.4, 0.4) as f32;
            let r = Vec3::new(a(), a(), a());
            pose.set(model, joint, r);
        }
        pose.set(model, Joint::Pelvis, Vec3::new(3.0, 0.1, -0.2));
        pose.translation = Vec3::new(0.1, -0.2, 2.4);
        pose
    }

    fn state(model: &BodyModel) -> ResultState {
        let placement = DAffine3::from_scale_rotation_translation(
            DVec3::splat(0.0731),
            DQuat::from_scaled_axis(DVec3::new(0.3, -1.2, 0.5)),
            DVec3::new(0.05, 0.1, 1.2),
        );
        ResultState {
            name: "refined",
            pose: posed(model, 7),
            camera_from_object: Some(placement),
            seat_n: 0.97,
            object_scale_refine: 1.02,
        }
    }

    #[test]
    fn the_parameters_pose_the_same_body_and_place_the_same_object() {
        let model = model();
        let s = state(&model);
        let p = StateParameters::of(&model, &s);
        assert_eq!(p.body_pose.len(), 21);
        assert_eq!(p.hands.right.hand_pose.len(), 15);
        let back = model.pose_mesh(&p.body_pose(&model));
        let want = model.pose_mesh(&s.pose);
        let worst =
            back.positions.iter().zip(&want.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
        assert!(worst < 1e-5, "{worst} m");
        // The hand's MANO orientation is the wrist's world orientation turned into MANO's hand.
        let skel = model.forward(&s.pose);
        let g = crate::body::so3::exp(Vec3::from_array(p.hands.left.global_orient));
        let wrist = skel.world_rotation(model.joint(Joint::Wrist(Side::Left)));
        let want = wrist * model.mano_from_rest(Side::Left).transpose();
        assert!((glam::Mat3::from(g) - want).abs_diff_eq(glam::Mat3::ZERO, 1e-5));
        // A finger rotation seen in MANO's hand frame.
        let index1 = s.pose.get(
            &model,
            Joint::Hand(crate::body::HandJoint { side: Side::Right, finger: Finger::Index, level: 1 }),
        );
        let want = model.mano_from_rest(Side::Right) * index1;
        assert!((Vec3::from_array(p.hands.right.hand_pose[0]) - want).length() < 1e-6);
        // The object: rigid part, inverse and scale.
        let o = p.object.as_ref().unwrap();
        assert!((o.object_scale - 0.0731).abs() < 1e-12);
        let m = from_rows(&o.camera_from_object) * from_rows(&o.object_from_camera);
        assert!(m.abs_diff_eq(DMat4::IDENTITY, 1e-12), "{m}");
        assert_eq!(o.camera_from_object[3], [0.0, 0.0, 0.0, 1.0], "row by row: the last row is 0 0 0 1");
        assert!((o.camera_from_object[2][3] - 1.2).abs() < 1e-12, "translation in the last column");
        let placed = p.camera_from_object().unwrap();
        let q = DVec3::new(0.3, -0.2, 0.9);
        assert!(
            (placed.transform_point3(q) - s.camera_from_object.unwrap().transform_point3(q)).length() < 1e-12
        );
    }

    #[test]
    fn the_npz_reads_back_as_written() {
        let model = model();
        let p = StateParameters::of(&model, &state(&model));
        let bytes = params_npz_bytes(&p).unwrap();
        let back = params_from_npz_bytes(&bytes).unwrap();
        assert_eq!(back.body_pose, p.body_pose);
        assert_eq!(back.global_orient, p.global_orient);
        assert_eq!(back.transl, p.transl);
        assert_eq!(back.betas, p.betas);
        assert_eq!(back.hands.left.hand_pose, p.hands.left.hand_pose);
        assert_eq!(back.hands.right.hand_pose, p.hands.right.hand_pose);
        assert_eq!(back.object, p.object);
        assert_eq!((back.seat_n, back.object_scale_refine), (0.97, 1.02));
        // The wrists travel in the body pose, so the file alone poses the same body.
        let a = model.pose_mesh(&back.body_pose(&model));
        let b = model.pose_mesh(&p.body_pose(&model));
        assert_eq!(a.positions, b.positions);
        // The shapes a SMPL-H loader expects.
        let mut npz = ndarray_npy::NpzReader::new(std::io::Cursor::new(&bytes)).unwrap();
        for (key, shape) in [
            ("global_orient", &[1usize, 3][..]),
            ("body_pose", &[1, 63]),
            ("transl", &[1, 3]),
            ("left_hand_pose", &[1, 45]),
            ("right_hand_pose", &[1, 45]),
        ] {
            let a: ndarray::ArrayD<f32> = npz.by_name(key).unwrap();
            assert_eq!(a.shape(), shape, "{key}");
        }
        let m: ndarray::ArrayD<f64> = npz.by_name("object_from_camera").unwrap();
        assert_eq!(m.shape(), [4, 4]);
    }

    #[test]
    fn a_mirroring_or_degenerate_placement_has_no_parameters() {
        assert!(ObjectPlacement::of(&DAffine3::from_scale(DVec3::new(1.0, 1.0, -1.0))).is_none());
        assert!(ObjectPlacement::of(&DAffine3::from_scale(DVec3::ZERO)).is_none());
        let p = ObjectPlacement::of(&DAffine3::from_scale(DVec3::splat(2.0))).unwrap();
        assert!((p.scale - 2.0).abs() < 1e-12 && p.rotation.abs_diff_eq(DQuat::IDENTITY, 1e-12));
    }
}
