//! The user's own SMPL-H model file (`.npz`) as a [`BodyModel`].
//!
//! The model is licensed to the user and never shipped; this module only reads it. The file holds
//! the standard arrays, each of them required:
//!
//! | array | shape | dtype |
//! |---|---|---|
//! | `v_template` | `V × 3` | f64 or f32 |
//! | `f` | `F × 3` | any integer type |
//! | `J_regressor` | `52 × V`, dense | f64 or f32 |
//! | `kintree_table` | `2 × 52`: row 0 the parents, row 1 the joint ids `0..52` | any integer type |
//! | `weights` | `V × 52` | f64 or f32 |
//! | `shapedirs` | `V × 3 × B` | f64 or f32 |
//! | `posedirs` | `V × 3 × 459` (`9 · 51`) | f64 or f32 |
//!
//! The root's parent is `-1` or `2³² − 1` (files written from an unsigned table), whatever the
//! integer type. The tree must be SMPL-H's, so the joints map onto SMPL-H by identity and take
//! SMPL-H's names. The rest joints are `J_regressor · v_template`, and the shape directions of the
//! joints are `J_regressor` applied to `shapedirs`, so that `J(β) = J_regressor (v_template +
//! shapedirs β)` exactly. Each vertex keeps its four strongest skinning weights, renormalised.
//!
//! Fingertips. SMPL-H has no tip joints. On the 6890-vertex SMPL-H mesh the tips are the
//! fingertip vertices SMPL-H shares with MANO ([`SMPLH_FINGERTIP_VERTICES`]), skinned with the
//! mesh. On any other mesh (or when such a vertex is not skinned to its finger) each tip is
//! estimated: among the vertices of the hand region of that side whose strongest joint is the
//! finger's third joint (failing that, any joint of the finger; failing that, the whole hand
//! region), the one farthest along the finger's last bone (second → third joint), measured from
//! the third joint. That point is then carried rigidly by the third joint
//! ([`SkinnedPoint::Rigid`]), so it ignores the blend shapes and the vertex's other weights.
//!
//! SMPL-H's hands are MANO's, so [`BodyModel::mano_from_rest_hand`] is the identity.

use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek};
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use ndarray::{ArrayD, IxDyn, OwnedRepr};
use ndarray_npy::{NpzReader, ReadNpyError, ReadNpzError, ReadableElement};

use super::error::BodyError;
use super::gltf_skin::WEIGHT_SUM_TOLERANCE;
use super::layout::{Finger, NUM_SMPLH_JOINTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, Side};
use super::model::{BodyModel, Influences, PoseBlend, ShapeBlend, SkinnedPoint, SmplhMap};

/// The arrays a SMPL-H `.npz` file must hold.
pub const SMPLH_NPZ_ARRAYS: [&str; 7] =
    ["v_template", "f", "J_regressor", "kintree_table", "weights", "shapedirs", "posedirs"];

/// Vertex count of the SMPL-H mesh.
pub const SMPLH_NUM_VERTICES: usize = 6890;

/// The fingertip vertices of the SMPL-H mesh, `[side][finger in MANO order]` (index, middle,
/// pinky, ring, thumb): the vertices SMPL-H shares with MANO's fingertips.
pub const SMPLH_FINGERTIP_VERTICES: [[u32; 5]; 2] =
    [[2319, 2445, 2673, 2556, 2746], [5782, 5905, 6133, 6016, 6191]];

/// Number of pose-feature entries of SMPL-H: `R − I` for each joint but the root.
const NUM_POSE_FEATURES: usize = 9 * (NUM_SMPLH_JOINTS - 1);

impl BodyModel {
    /// Loads the user's SMPL-H model from an `.npz` file (compressed or not).
    pub fn load_smplh_npz(path: impl AsRef<Path>) -> Result<BodyModel, BodyError> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|source| BodyError::Io { path: path.to_owned(), source })?;
        Self::smplh_npz_from_reader(BufReader::new(file), path)
    }

    /// Loads a SMPL-H model from `.npz` bytes; `path` names them in messages.
    pub fn smplh_npz_from_slice(bytes: &[u8], path: &Path) -> Result<BodyModel, BodyError> {
        Self::smplh_npz_from_reader(Cursor::new(bytes), path)
    }

    /// Loads a SMPL-H model from an `.npz` stream; `path` names it in messages.
    pub fn smplh_npz_from_reader<R: Read + Seek>(reader: R, path: &Path) -> Result<BodyModel, BodyError> {
        let mut archive = Archive::open(reader, path)?;
        for array in SMPLH_NPZ_ARRAYS {
            if !archive.names.iter().any(|n| n == array) {
                return Err(BodyError::MissingArray { array, path: path.to_owned() });
            }
        }
        let nj = NUM_SMPLH_JOINTS;

        // Rest mesh.
        let v_template = archive.floats("v_template")?;
        archive.check_shape("v_template", &v_template.shape, &[Dim::Any("V"), Dim::Is(3)])?;
        let nv = v_template.shape[0];
        if nv == 0 || u32::try_from(nv).is_err() {
            return Err(archive.value_error("v_template", format!("{nv} vertices")));
        }
        let rest_vertices: Vec<Vec3> =
            v_template.data.chunks_exact(3).map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32)).collect();

        let faces = archive.ints("f")?;
        archive.check_shape("f", &faces.shape, &[Dim::Any("F"), Dim::Is(3)])?;
        if faces.shape[0] == 0 {
            return Err(archive.value_error("f", "no triangles".into()));
        }
        let mut triangles = Vec::with_capacity(faces.shape[0]);
        for (t, tri) in faces.data.chunks_exact(3).enumerate() {
            let mut out = [0u32; 3];
            for (slot, &i) in out.iter_mut().zip(tri) {
                match usize::try_from(i) {
                    Ok(v) if v < nv => *slot = v as u32,
                    _ => {
                        return Err(archive.value_error(
                            "f",
                            format!("triangle {t} refers to vertex {i}, but `v_template` has {nv} vertices"),
                        ));
                    }
                }
            }
            triangles.push(out);
        }

        // Joint tree.
        let kintree = archive.ints("kintree_table")?;
        archive.check_shape("kintree_table", &kintree.shape, &[Dim::Is(2), Dim::Is(nj)])?;
        let mut parents = Vec::with_capacity(nj);
        for j in 0..nj {
            let (raw, id) = (kintree.data[j], kintree.data[nj + j]);
            if id != j as i128 {
                return Err(archive.value_error(
                    "kintree_table",
                    format!("row 1 (the joint ids) holds {id} in column {j}, expected {j}"),
                ));
            }
            let parent = if raw == -1 || raw == i128::from(u32::MAX) || raw == i128::from(u64::MAX) {
                None
            } else {
                match usize::try_from(raw) {
                    Ok(p) if p < nj => Some(p),
                    _ => {
                        return Err(archive.value_error(
                            "kintree_table",
                            format!("joint {j} has parent {raw}, outside 0..{nj} (and not a root marker)"),
                        ));
                    }
                }
            };
            if let Some(p) = parent
                && p >= j
            {
                return Err(archive.value_error(
                    "kintree_table",
                    format!("joint {j} has parent {p}, which does not come before it"),
                ));
            }
            let expected = usize::try_from(SMPLH_PARENTS[j]).ok();
            if parent != expected {
                let show = |p: Option<usize>| p.map_or("none (a root)".to_string(), |p| p.to_string());
                return Err(archive.value_error(
                    "kintree_table",
                    format!(
                        "joint {j} ({}) has parent {}, but the SMPL-H tree has {}",
                        SMPLH_JOINT_NAMES[j],
                        show(parent),
                        show(expected)
                    ),
                ));
            }
            parents.push(parent);
        }

        // Joint regressor and rest joints.
        let regressor = archive.floats("J_regressor")?;
        archive.check_shape("J_regressor", &regressor.shape, &[Dim::Is(nj), Dim::Is(nv)])?;
        let regress = |points: &[f64], stride: usize| -> Vec<f64> {
            // `points` is V × stride; the result J × stride.
            let mut out = vec![0.0f64; nj * stride];
            for j in 0..nj {
                let row = &regressor.data[j * nv..][..nv];
                let acc = &mut out[j * stride..][..stride];
                for (v, &r) in row.iter().enumerate() {
                    if r != 0.0 {
                        for (a, &p) in acc.iter_mut().zip(&points[v * stride..][..stride]) {
                            *a += r * p;
                        }
                    }
                }
            }
            out
        };
        let rest_joints: Vec<Vec3> = regress(&v_template.data, 3)
            .chunks_exact(3)
            .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();

        // Skinning weights.
        let weights_in = archive.floats("weights")?;
        archive.check_shape("weights", &weights_in.shape, &[Dim::Is(nv), Dim::Is(nj)])?;
        let mut weights = Vec::with_capacity(nv);
        for (vertex, row) in weights_in.data.chunks_exact(nj).enumerate() {
            let sum: f64 = row.iter().sum();
            if (sum - 1.0).abs() > f64::from(WEIGHT_SUM_TOLERANCE) {
                return Err(archive.value_error(
                    "weights",
                    format!("the weights of vertex {vertex} sum to {sum}, not 1"),
                ));
            }
            let pairs = row.iter().enumerate().map(|(j, &w)| (j as u16, w as f32));
            let Some((inf, _)) = Influences::top_k(pairs) else {
                return Err(archive.value_error("weights", format!("vertex {vertex} has no positive weight")));
            };
            weights.push(inf);
        }

        // Blend shapes.
        let shapedirs = archive.floats("shapedirs")?;
        archive.check_shape("shapedirs", &shapedirs.shape, &[Dim::Is(nv), Dim::Is(3), Dim::Any("B")])?;
        let num_betas = shapedirs.shape[2];
        let shape_blend = (num_betas > 0).then(|| ShapeBlend {
            num_betas,
            joint_dirs: regress(&shapedirs.data, 3 * num_betas).iter().map(|&d| d as f32).collect(),
            vertex_dirs: shapedirs.data.iter().map(|&d| d as f32).collect(),
        });
        drop(shapedirs);
        let posedirs = archive.floats("posedirs")?;
        archive.check_shape(
            "posedirs",
            &posedirs.shape,
            &[Dim::Is(nv), Dim::Is(3), Dim::Is(NUM_POSE_FEATURES)],
        )?;
        let pose_blend = PoseBlend { dirs: posedirs.data.iter().map(|&d| d as f32).collect() };
        drop(posedirs);

        let mut model = BodyModel {
            name: path.display().to_string(),
            rest_vertices,
            triangles,
            joint_names: SMPLH_JOINT_NAMES.iter().map(|n| n.to_string()).collect(),
            parents,
            rest_joints,
            weights,
            shape_blend,
            pose_blend: Some(pose_blend),
            smplh: SmplhMap::identity(),
            fingertips: [[SkinnedPoint::Joint(0); 5]; 2],
            mano_from_rest_hand: [Quat::IDENTITY; 2],
        };
        model.fingertips = smplh_fingertips(&model);
        model.sanity_check().map_err(|source| BodyError::Invalid { source, path: path.to_owned() })?;
        Ok(model)
    }
}

/// The fingertips of a SMPL-H model: the known tip vertices on the SMPL-H mesh, otherwise the
/// estimate described in the module documentation.
fn smplh_fingertips(model: &BodyModel) -> [[SkinnedPoint; 5]; 2] {
    let mut tips = [[SkinnedPoint::Joint(0); 5]; 2];
    for side in Side::BOTH {
        let region = model.hand_region(side);
        for finger in Finger::MANO_ORDER {
            let finger_joints = [1, 2, 3].map(|level| model.hand_joint(side, finger, level));
            let known = SMPLH_FINGERTIP_VERTICES[side.index()][finger.mano_index()];
            let on_finger = |v: u32| {
                let inf = &model.weights[v as usize];
                inf.weights[0] > 0.0 && finger_joints.contains(&(inf.joints[0] as usize))
            };
            tips[side.index()][finger.mano_index()] =
                if model.num_vertices() == SMPLH_NUM_VERTICES && on_finger(known) {
                    SkinnedPoint::Vertex(known)
                } else {
                    estimated_tip(model, &region, side, finger)
                };
        }
    }
    tips
}

/// The hand-region vertex farthest along the finger's last bone from its third joint, carried
/// rigidly by that joint; the joint itself when the hand region is empty.
fn estimated_tip(model: &BodyModel, region: &[u32], side: Side, finger: Finger) -> SkinnedPoint {
    let joint = model.hand_joint(side, finger, 3);
    let origin = model.rest_joints[joint];
    let bone = (origin - model.rest_joints[model.hand_joint(side, finger, 2)]).try_normalize();
    let finger_joints = [1, 2, 3].map(|level| model.hand_joint(side, finger, level));
    let strongest = |v: u32| {
        let inf = &model.weights[v as usize];
        (inf.weights[0] > 0.0).then_some(inf.joints[0] as usize)
    };
    let by_third: Vec<u32> = region.iter().copied().filter(|&v| strongest(v) == Some(joint)).collect();
    let by_finger: Vec<u32> = region
        .iter()
        .copied()
        .filter(|&v| strongest(v).is_some_and(|j| finger_joints.contains(&j)))
        .collect();
    let candidates = [&by_third[..], &by_finger[..], region].into_iter().find(|c| !c.is_empty());
    let score = |p: Vec3| bone.map_or(p.distance_squared(origin), |d| (p - origin).dot(d));
    candidates
        .and_then(|c| {
            c.iter()
                .map(|&v| model.rest_vertices[v as usize])
                .max_by(|a, b| score(*a).total_cmp(&score(*b)))
        })
        .map_or(SkinnedPoint::Joint(joint), |rest| SkinnedPoint::Rigid { joint, rest })
}

/// One array, row-major.
struct Dense<T> {
    shape: Vec<usize>,
    data: Vec<T>,
}

/// An expected array dimension.
#[derive(Clone, Copy)]
enum Dim {
    Is(usize),
    Any(&'static str),
}

/// A readable element converted to the loader's working type.
type Attempt<R, T> = fn(&mut Archive<R>, &'static str) -> Result<Result<Dense<T>, String>, BodyError>;

struct Archive<R: Read + Seek> {
    zip: NpzReader<R>,
    names: Vec<String>,
    path: PathBuf,
}

impl<R: Read + Seek> Archive<R> {
    fn open(reader: R, path: &Path) -> Result<Self, BodyError> {
        let npz = |e: ReadNpzError| BodyError::Npz { message: e.to_string(), path: path.to_owned() };
        let mut zip = NpzReader::new(reader).map_err(npz)?;
        let names = zip.names().map_err(npz)?;
        Ok(Self { zip, names, path: path.to_owned() })
    }

    fn value_error(&self, array: &'static str, message: String) -> BodyError {
        BodyError::ArrayValue { array, message, path: self.path.clone() }
    }

    fn check_shape(&self, array: &'static str, shape: &[usize], expected: &[Dim]) -> Result<(), BodyError> {
        let ok = shape.len() == expected.len()
            && shape.iter().zip(expected).all(|(&n, d)| match d {
                Dim::Is(m) => n == *m,
                Dim::Any(_) => true,
            });
        if ok {
            return Ok(());
        }
        let dims: Vec<String> = expected
            .iter()
            .map(|d| match d {
                Dim::Is(m) => m.to_string(),
                Dim::Any(name) => (*name).to_string(),
            })
            .collect();
        Err(BodyError::ArrayShape {
            array,
            expected: tuple(&dims),
            found: tuple(&shape.iter().map(usize::to_string).collect::<Vec<_>>()),
            path: self.path.clone(),
        })
    }

    /// Reads `array` as `T`: `Ok(Err(descriptor message))` when it holds another dtype.
    fn read_as<T, U>(&mut self, array: &'static str) -> Result<Result<Dense<U>, String>, BodyError>
    where
        T: ReadableElement + Copy + Into<U>,
    {
        match self.zip.by_name::<OwnedRepr<T>, IxDyn>(array) {
            Ok(a) => Ok(Ok(dense(a))),
            Err(ReadNpzError::Npy(e @ ReadNpyError::WrongDescriptor(_))) => Ok(Err(e.to_string())),
            Err(e) => Err(BodyError::ArrayType {
                array,
                expected: "a numeric array",
                message: e.to_string(),
                path: self.path.clone(),
            }),
        }
    }

    fn first_of<T>(
        &mut self,
        array: &'static str,
        expected: &'static str,
        attempts: &[Attempt<R, T>],
    ) -> Result<Dense<T>, BodyError> {
        let mut message = String::new();
        for attempt in attempts {
            match attempt(self, array)? {
                Ok(a) => return Ok(a),
                Err(m) => message = m,
            }
        }
        Err(BodyError::ArrayType { array, expected, message, path: self.path.clone() })
    }

    /// A float array (f64 or f32), every element finite.
    fn floats(&mut self, array: &'static str) -> Result<Dense<f64>, BodyError> {
        let a = self.first_of(array, "f64 or f32 numbers", &[Self::read_as::<f64, f64>, Self::read_as::<f32, f64>])?;
        if let Some(i) = a.data.iter().position(|x| !x.is_finite() || !(*x as f32).is_finite()) {
            let at = unravel(i, &a.shape);
            return Err(self.value_error(array, format!("element {at} is {}, not a finite f32", a.data[i])));
        }
        Ok(a)
    }

    /// An integer array of any integer dtype.
    fn ints(&mut self, array: &'static str) -> Result<Dense<i128>, BodyError> {
        self.first_of(
            array,
            "integers",
            &[
                Self::read_as::<i64, i128>,
                Self::read_as::<i32, i128>,
                Self::read_as::<u32, i128>,
                Self::read_as::<u64, i128>,
                Self::read_as::<i16, i128>,
                Self::read_as::<u16, i128>,
                Self::read_as::<i8, i128>,
                Self::read_as::<u8, i128>,
            ],
        )
    }
}

/// The elements of `a` in row-major order, whatever its memory layout.
fn dense<T: Copy + Into<U>, U>(a: ArrayD<T>) -> Dense<U> {
    Dense { shape: a.shape().to_vec(), data: a.iter().map(|&x| x.into()).collect() }
}

/// NumPy's way of writing a shape: `(3,)`, `(52, 6890)`.
fn tuple(dims: &[String]) -> String {
    match dims {
        [one] => format!("({one},)"),
        _ => format!("({})", dims.join(", ")),
    }
}

/// The multi-index of row-major element `i`, as `[a, b, c]`.
fn unravel(mut i: usize, shape: &[usize]) -> String {
    let mut index = vec![0usize; shape.len()];
    for (slot, &n) in index.iter_mut().zip(shape).rev() {
        if n > 0 {
            *slot = i % n;
            i /= n;
        }
    }
    format!("{index:?}")
}

