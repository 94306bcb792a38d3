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
//!
//! The archive is read through [`crate::input::npy::NpzArchive`]: each entry's sizes and `.npy`
//! header are checked against each other before its array is allocated, so a small file cannot
//! claim a huge array.

use std::io::{BufReader, Cursor, Read, Seek};
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use ndarray::ArrayD;
use ndarray_npy::{ReadNpyError, ReadableElement};

use super::error::BodyError;
use super::gltf_skin::WEIGHT_SUM_TOLERANCE;
use super::layout::{Finger, NUM_SMPLH_JOINTS, SMPLH_JOINT_NAMES, SMPLH_PARENTS, Side};
use super::model::{BodyModel, Influences, PoseBlend, ShapeBlend, SkinnedPoint, SmplhMap};
use crate::input::npy::{NpyError, NpzArchive};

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
        let file = crate::input::open_regular(path)
            .map_err(|source| BodyError::Io { path: path.to_owned(), source })?;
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
        let rest_vertices: Vec<Vec3> = v_template
            .data
            .chunks_exact(3)
            .map(|p| Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32))
            .collect();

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
                return Err(archive
                    .value_error("weights", format!("the weights of vertex {vertex} sum to {sum}, not 1")));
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
            c.iter().map(|&v| model.rest_vertices[v as usize]).max_by(|a, b| score(*a).total_cmp(&score(*b)))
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
    zip: NpzArchive<R>,
    names: Vec<String>,
    path: PathBuf,
}

impl<R: Read + Seek> Archive<R> {
    fn open(reader: R, path: &Path) -> Result<Self, BodyError> {
        let npz = |e: NpyError| BodyError::Npz { message: e.to_string(), path: path.to_owned() };
        let mut zip = NpzArchive::new(reader).map_err(npz)?;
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
        match self.zip.by_name::<ArrayD<T>>(array) {
            Ok(a) => Ok(Ok(dense(a))),
            Err(NpyError::Read(e @ ReadNpyError::WrongDescriptor(_))) => Ok(Err(e.to_string())),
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
        let a = self.first_of(
            array,
            "f64 or f32 numbers",
            &[Self::read_as::<f64, f64>, Self::read_as::<f32, f64>],
        )?;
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

#[cfg(test)]
mod tests {
    use std::io::{Cursor, Seek, Write};
    use std::path::{Path, PathBuf};

    use glam::{DMat3, DVec3, Vec3};
    use ndarray::{Array, Array2, Array3, Dimension};
    use ndarray_npy::NpzWriter;

    use super::*;
    use crate::body::{BodyPose, Joint};
    use crate::math::Rng;

    /// Vertices per joint: the corners of a small box around it.
    const BOX: usize = 8;
    /// Number of shape directions of the synthetic model.
    const NB: usize = 4;
    /// The box faces as corner quads; corner `k` has bit `c` set on the + side of axis `c`.
    const CUBE_QUADS: [[i64; 4]; 6] =
        [[0, 2, 6, 4], [1, 5, 7, 3], [0, 4, 5, 1], [2, 3, 7, 6], [0, 1, 3, 2], [4, 6, 7, 5]];

    /// A small model in exactly the SMPL-H file layout, in f64.
    #[derive(Clone)]
    struct Synth {
        v_template: Array2<f64>,
        f: Array2<i64>,
        j_regressor: Array2<f64>,
        kintree_table: Array2<i64>,
        weights: Array2<f64>,
        shapedirs: Array3<f64>,
        posedirs: Array3<f64>,
    }

    impl Synth {
        /// SMPL-H's 52 joints, each inside a box of eight vertices (half of them blended 3:1 with
        /// the parent joint), a regressor averaging each box, random small blend shapes.
        fn new(seed: u64) -> Self {
            let mut rng = Rng::new(seed);
            let nj = NUM_SMPLH_JOINTS;
            let nv = nj * BOX;
            let mut joints = vec![[0.0f64; 3]; nj];
            for j in 1..nj {
                let parent = joints[SMPLH_PARENTS[j] as usize];
                joints[j] = parent.map(|x| x + rng.uniform(-0.1, 0.1));
            }
            let half = 0.01;
            let mut v_template = Array2::zeros((nv, 3));
            let mut weights = Array2::zeros((nv, nj));
            let mut j_regressor = Array2::zeros((nj, nv));
            let mut faces = Vec::new();
            for (j, joint) in joints.iter().enumerate() {
                for k in 0..BOX {
                    let v = BOX * j + k;
                    for c in 0..3 {
                        let sign = if (k >> c) & 1 == 1 { 1.0 } else { -1.0 };
                        v_template[[v, c]] = joint[c] + sign * half;
                    }
                    j_regressor[[j, v]] = 1.0 / BOX as f64;
                    match usize::try_from(SMPLH_PARENTS[j]) {
                        Ok(p) if k % 2 == 1 => {
                            weights[[v, j]] = 0.75;
                            weights[[v, p]] = 0.25;
                        }
                        _ => weights[[v, j]] = 1.0,
                    }
                }
                let b = (BOX * j) as i64;
                for [a, q1, q2, q3] in CUBE_QUADS {
                    faces.extend([b + a, b + q1, b + q2, b + a, b + q2, b + q3]);
                }
            }
            let f = Array2::from_shape_vec((faces.len() / 3, 3), faces).unwrap();
            let mut kintree_table = Array2::zeros((2, nj));
            for j in 0..nj {
                kintree_table[[0, j]] = i64::from(SMPLH_PARENTS[j]);
                kintree_table[[1, j]] = j as i64;
            }
            let shapedirs = Array3::from_shape_simple_fn((nv, 3, NB), || rng.uniform(-0.01, 0.01));
            let posedirs =
                Array3::from_shape_simple_fn((nv, 3, NUM_POSE_FEATURES), || rng.uniform(-0.005, 0.005));
            Self { v_template, f, j_regressor, kintree_table, weights, shapedirs, posedirs }
        }

        fn nv(&self) -> usize {
            self.v_template.nrows()
        }

        fn vertex(&self, v: usize) -> DVec3 {
            DVec3::new(self.v_template[[v, 0]], self.v_template[[v, 1]], self.v_template[[v, 2]])
        }

        /// `J_regressor · points` for `points` of shape V × 3.
        fn regress(&self, points: &Array2<f64>) -> Vec<DVec3> {
            let j = self.j_regressor.dot(points);
            j.rows().into_iter().map(|r| DVec3::new(r[0], r[1], r[2])).collect()
        }
    }

    #[derive(Clone, Copy, Debug)]
    enum Float {
        F32,
        F64,
    }

    #[derive(Clone, Copy, Debug)]
    enum Int {
        I32,
        I64,
        U32,
        U64,
    }

    /// How a [`Synth`] is written.
    #[derive(Clone, Copy, Debug)]
    struct Layout {
        floats: Float,
        faces: Int,
        kintree: Int,
        /// The root's parent, before conversion to the kintree dtype.
        root: i64,
        compressed: bool,
    }

    const PLAIN: Layout =
        Layout { floats: Float::F64, faces: Int::I64, kintree: Int::I64, root: -1, compressed: false };

    fn add_floats<W: Write + Seek, D: Dimension>(
        w: &mut NpzWriter<W>,
        name: &str,
        a: &Array<f64, D>,
        floats: Float,
    ) {
        match floats {
            Float::F64 => w.add_array(name, a),
            Float::F32 => w.add_array(name, &a.mapv(|x| x as f32)),
        }
        .unwrap();
    }

    fn add_ints<W: Write + Seek>(w: &mut NpzWriter<W>, name: &str, a: &Array2<i64>, ints: Int) {
        match ints {
            Int::I64 => w.add_array(name, a),
            Int::I32 => w.add_array(name, &a.mapv(|x| x as i32)),
            Int::U32 => w.add_array(name, &a.mapv(|x| x as u32)),
            Int::U64 => w.add_array(name, &a.mapv(|x| x as u64)),
        }
        .unwrap();
    }

    /// The `.npz` bytes of `s`, without the array `skip`.
    fn npz_bytes(s: &Synth, layout: Layout, skip: Option<&str>) -> Vec<u8> {
        let sink = Cursor::new(Vec::new());
        let mut w = if layout.compressed { NpzWriter::new_compressed(sink) } else { NpzWriter::new(sink) };
        let mut kintree = s.kintree_table.clone();
        kintree[[0, 0]] = layout.root;
        let keep = |name: &str| skip != Some(name);
        for (name, a) in
            [("v_template", &s.v_template), ("J_regressor", &s.j_regressor), ("weights", &s.weights)]
        {
            if keep(name) {
                add_floats(&mut w, name, a, layout.floats);
            }
        }
        for (name, a) in [("shapedirs", &s.shapedirs), ("posedirs", &s.posedirs)] {
            if keep(name) {
                add_floats(&mut w, name, a, layout.floats);
            }
        }
        if keep("f") {
            add_ints(&mut w, "f", &s.f, layout.faces);
        }
        if keep("kintree_table") {
            add_ints(&mut w, "kintree_table", &kintree, layout.kintree);
        }
        w.finish().unwrap().into_inner()
    }

    /// A directory of its own under the system temp dir, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir().join(format!("grasphoi-smplh-npz-{}-{tag}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }

        fn write(&self, name: &str, bytes: &[u8]) -> PathBuf {
            let path = self.0.join(name);
            std::fs::write(&path, bytes).unwrap();
            path
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn load(s: &Synth, layout: Layout, tag: &str) -> BodyModel {
        let dir = TempDir::new(tag);
        let path = dir.write("model.npz", &npz_bytes(s, layout, None));
        BodyModel::load_smplh_npz(&path).unwrap_or_else(|e| panic!("{layout:?}: {e}"))
    }

    /// The error message of loading `s` written with `skip` left out, checked to name the file.
    fn load_error(s: &Synth, skip: Option<&str>, tag: &str) -> String {
        let dir = TempDir::new(tag);
        let path = dir.write("broken.npz", &npz_bytes(s, PLAIN, skip));
        let message = BodyModel::load_smplh_npz(&path).expect_err("the file is rejected").to_string();
        assert!(message.contains(&path.display().to_string()), "{message}");
        message
    }

    fn dvec(v: Vec3) -> DVec3 {
        v.as_dvec3()
    }

    fn assert_close(a: DVec3, b: DVec3, tol: f64, what: &str) {
        assert!(a.distance(b) <= tol, "{what}: {a} vs {b}");
    }

    #[test]
    fn loads_counts_names_tree_and_rest_joints() {
        let s = Synth::new(1);
        let m = load(&s, PLAIN, "counts");
        assert_eq!(m.num_vertices(), s.nv());
        assert_eq!(m.triangles.len(), s.f.nrows());
        assert_eq!(m.triangles[1], [0, 6, 4]);
        assert_eq!(m.num_joints(), NUM_SMPLH_JOINTS);
        assert_eq!(m.joint_names, SMPLH_JOINT_NAMES);
        let parents: Vec<Option<usize>> = SMPLH_PARENTS.iter().map(|&p| usize::try_from(p).ok()).collect();
        assert_eq!(m.parents, parents);
        assert_eq!(m.smplh, SmplhMap::identity());
        assert_eq!(m.mano_from_rest_hand, [Quat::IDENTITY; 2]);
        for (j, expected) in s.regress(&s.v_template).into_iter().enumerate() {
            assert_close(dvec(m.rest_joints[j]), expected, 1e-6, "rest joint");
        }
        for v in 0..s.nv() {
            assert_close(dvec(m.rest_vertices[v]), s.vertex(v), 1e-7, "vertex");
            for (j, w) in m.weights[v].iter() {
                assert!((f64::from(w) - s.weights[[v, j]]).abs() < 1e-6);
            }
        }
        let shape = m.shape_blend.as_ref().unwrap();
        assert_eq!(shape.num_betas, NB);
        assert_eq!(m.pose_blend.as_ref().unwrap().dirs.len(), s.nv() * 3 * NUM_POSE_FEATURES);
        assert!(m.name.ends_with("model.npz"));
        assert!(!m.hand_region(Side::Left).is_empty());
    }

    #[test]
    fn rest_pose_reproduces_the_template() {
        let s = Synth::new(2);
        let m = load(&s, PLAIN, "rest");
        let skel = m.forward(&BodyPose::rest(&m));
        for (v, p) in m.posed_vertices(&skel).into_iter().enumerate() {
            assert_close(dvec(p), s.vertex(v), 1e-7, "rest vertex");
        }
        for (j, p) in skel.joint_positions().into_iter().enumerate() {
            assert_close(dvec(p), dvec(m.rest_joints[j]), 1e-7, "rest joint");
        }
    }

    #[test]
    fn betas_move_vertices_and_joints_by_the_shape_directions() {
        let s = Synth::new(3);
        let m = load(&s, PLAIN, "betas");
        let betas = [0.5, -1.0, 2.0, 0.3];
        let mut pose = BodyPose::rest(&m);
        pose.betas = betas.map(|b| b as f32).to_vec();
        let skel = m.forward(&pose);
        let mut shaped = s.v_template.clone();
        for v in 0..s.nv() {
            for c in 0..3 {
                shaped[[v, c]] += (0..NB).map(|b| s.shapedirs[[v, c, b]] * betas[b]).sum::<f64>();
            }
        }
        for (v, p) in m.posed_vertices(&skel).into_iter().enumerate() {
            let expected = DVec3::new(shaped[[v, 0]], shaped[[v, 1]], shaped[[v, 2]]);
            assert_close(dvec(p), expected, 1e-6, "shaped vertex");
        }
        let joints = s.regress(&shaped);
        for (j, expected) in joints.iter().enumerate() {
            assert_close(dvec(skel.rest_joints[j]), *expected, 1e-6, "shaped rest joint");
            assert_close(dvec(skel.joint_position(j)), *expected, 1e-6, "shaped joint");
        }
        let moved = joints.iter().zip(&m.rest_joints).map(|(a, b)| a.distance(dvec(*b))).fold(0.0, f64::max);
        assert!(moved > 1e-3, "the betas move the joints ({moved})");
    }

    #[test]
    fn pose_blend_shapes_match_a_direct_computation() {
        let s = Synth::new(4);
        let m = load(&s, PLAIN, "pose");
        let joint = Joint::Elbow(Side::Left).smplh_index();
        let theta = DVec3::new(0.3, -0.5, 0.8);
        let mut pose = BodyPose::rest(&m);
        pose.set_model_joint(joint, theta.as_vec3());
        let posed = m.posed_vertices(&m.forward(&pose));

        // SMPL by hand: the pose feature is R − I (row-major) in joint `joint`'s slot, the
        // corrected template is v_template + posedirs · feature, and the joints below `joint`
        // rotate about it.
        let r = DMat3::from_axis_angle(theta.normalize(), theta.length());
        let mut feature = vec![0.0f64; NUM_POSE_FEATURES];
        for row in 0..3 {
            for col in 0..3 {
                let identity = if row == col { 1.0 } else { 0.0 };
                feature[9 * (joint - 1) + 3 * row + col] = r.col(col)[row] - identity;
            }
        }
        let below = |mut j: usize| loop {
            if j == joint {
                break true;
            }
            match usize::try_from(SMPLH_PARENTS[j]) {
                Ok(p) => j = p,
                Err(_) => break false,
            }
        };
        let centre = s.regress(&s.v_template)[joint];
        let skin = |v: usize, p: DVec3| -> DVec3 {
            (0..NUM_SMPLH_JOINTS)
                .map(|j| s.weights[[v, j]] * if below(j) { r * (p - centre) + centre } else { p })
                .sum()
        };
        let mut blend_effect = 0.0f64;
        for (v, got) in posed.iter().enumerate() {
            let mut p = s.vertex(v);
            for c in 0..3 {
                p[c] += (0..NUM_POSE_FEATURES).map(|k| s.posedirs[[v, c, k]] * feature[k]).sum::<f64>();
            }
            let expected = skin(v, p);
            assert_close(dvec(*got), expected, 1e-5, "posed vertex");
            blend_effect = blend_effect.max(expected.distance(skin(v, s.vertex(v))));
        }
        assert!(blend_effect > 1e-3, "the pose blend shapes matter here ({blend_effect})");
    }

    #[test]
    fn float_and_integer_dtypes_compressed_or_not_load_alike() {
        let s = Synth::new(5);
        let reference = load(&s, PLAIN, "dtype-ref");
        let layouts = [
            Layout { floats: Float::F32, faces: Int::I32, kintree: Int::I32, root: -1, compressed: true },
            Layout { floats: Float::F32, faces: Int::U32, kintree: Int::U32, root: -1, compressed: false },
            Layout { floats: Float::F64, faces: Int::U64, kintree: Int::U64, root: -1, compressed: true },
            Layout {
                floats: Float::F64,
                faces: Int::I32,
                kintree: Int::I64,
                root: 4_294_967_295,
                compressed: true,
            },
        ];
        for (i, layout) in layouts.into_iter().enumerate() {
            let m = load(&s, layout, &format!("dtype-{i}"));
            assert_eq!(m.triangles, reference.triangles, "{layout:?}");
            assert_eq!(m.parents, reference.parents, "{layout:?}");
            for (a, b) in m.rest_vertices.iter().zip(&reference.rest_vertices) {
                assert!(a.distance(*b) < 1e-6, "{layout:?}");
            }
            for (a, b) in m.rest_joints.iter().zip(&reference.rest_joints) {
                assert!(a.distance(*b) < 1e-6, "{layout:?}");
            }
            let dirs = |m: &BodyModel| m.pose_blend.as_ref().unwrap().dirs.clone();
            assert!(dirs(&m).iter().zip(dirs(&reference)).all(|(a, b)| (a - b).abs() < 1e-7));
        }
        // And from memory.
        let bytes = npz_bytes(&s, Layout { compressed: true, ..PLAIN }, None);
        let m = BodyModel::smplh_npz_from_slice(&bytes, Path::new("memory.npz")).unwrap();
        assert_eq!(m.rest_vertices, reference.rest_vertices);
        assert_eq!(m.name, "memory.npz");
    }

    #[test]
    fn root_parent_minus_one_int64_and_u32_max_uint32() {
        let s = Synth::new(6);
        for (i, (kintree, root)) in [(Int::I64, -1), (Int::U32, 4_294_967_295)].into_iter().enumerate() {
            let m = load(&s, Layout { kintree, root, ..PLAIN }, &format!("root-{i}"));
            assert_eq!(m.parents[0], None);
            assert_eq!(m.parents[20], Some(18));
        }
    }

    #[test]
    fn missing_arrays_are_named() {
        let s = Synth::new(7);
        let message = load_error(&s, Some("weights"), "missing");
        assert!(message.contains("no array `weights`"), "{message}");
        for array in SMPLH_NPZ_ARRAYS {
            let bytes = npz_bytes(&s, PLAIN, Some(array));
            let err = BodyModel::smplh_npz_from_slice(&bytes, Path::new("user.npz")).unwrap_err();
            assert!(matches!(err, BodyError::MissingArray { array: a, .. } if a == array), "{err}");
        }
    }

    #[test]
    fn wrong_regressor_shape_names_the_array_and_both_shapes() {
        let mut s = Synth::new(8);
        let nv = s.nv();
        s.j_regressor = Array2::zeros((NUM_SMPLH_JOINTS, nv - 1));
        let message = load_error(&s, None, "regressor");
        assert!(message.contains("`J_regressor`"), "{message}");
        assert!(message.contains(&format!("shape (52, {}), expected (52, {nv})", nv - 1)), "{message}");
        s.j_regressor = Array2::zeros((51, nv));
        let message = load_error(&s, None, "regressor-rows");
        assert!(message.contains(&format!("shape (51, {nv}), expected (52, {nv})")), "{message}");
    }

    #[test]
    fn face_index_out_of_range_names_the_array() {
        let mut s = Synth::new(9);
        let nv = s.nv();
        s.f[[3, 1]] = nv as i64;
        let message = load_error(&s, None, "faces");
        assert!(message.contains("array `f`"), "{message}");
        assert!(message.contains(&format!("triangle 3 refers to vertex {nv}")), "{message}");
        s.f[[3, 1]] = -2;
        let message = load_error(&s, None, "faces-negative");
        assert!(message.contains("array `f`") && message.contains("vertex -2"), "{message}");
    }

    #[test]
    fn bad_kinematic_trees_are_rejected() {
        let base = Synth::new(10);
        let mut s = base.clone();
        s.kintree_table = base.kintree_table.slice(ndarray::s![.., ..51]).to_owned();
        let message = load_error(&s, None, "tree-count");
        assert!(message.contains("`kintree_table`") && message.contains("shape (2, 51), expected (2, 52)"));
        let mut s = base.clone();
        s.kintree_table[[0, 4]] = 10;
        let message = load_error(&s, None, "tree-order");
        assert!(
            message.contains("`kintree_table`") && message.contains("does not come before it"),
            "{message}"
        );
        let mut s = base.clone();
        s.kintree_table[[0, 4]] = 99;
        let message = load_error(&s, None, "tree-range");
        assert!(message.contains("`kintree_table`") && message.contains("parent 99"), "{message}");
        let mut s = base.clone();
        s.kintree_table[[0, 4]] = 2;
        let message = load_error(&s, None, "tree-smplh");
        assert!(message.contains("left_knee") && message.contains("SMPL-H tree has 1"), "{message}");
        let mut s = base;
        s.kintree_table[[1, 7]] = 8;
        let message = load_error(&s, None, "tree-ids");
        assert!(message.contains("`kintree_table`") && message.contains("row 1"), "{message}");
    }

    #[test]
    fn other_bad_arrays_name_the_array_and_the_shapes() {
        let base = Synth::new(11);
        let nv = base.nv();
        let mut s = base.clone();
        s.weights = Array2::zeros((nv, 51));
        let message = load_error(&s, None, "weights-shape");
        assert!(
            message.contains("`weights`")
                && message.contains(&format!("shape ({nv}, 51), expected ({nv}, 52)"))
        );
        let mut s = base.clone();
        s.weights[[5, 0]] += 0.5;
        let message = load_error(&s, None, "weights-sum");
        assert!(message.contains("`weights`") && message.contains("vertex 5"), "{message}");
        let mut s = base.clone();
        s.v_template = Array2::zeros((nv, 4));
        let message = load_error(&s, None, "template-shape");
        assert!(
            message.contains("`v_template`")
                && message.contains(&format!("shape ({nv}, 4), expected (V, 3)"))
        );
        let mut s = base.clone();
        s.v_template[[2, 1]] = f64::NAN;
        let message = load_error(&s, None, "template-nan");
        assert!(message.contains("`v_template`") && message.contains("[2, 1]"), "{message}");
        let mut s = base.clone();
        s.posedirs = Array3::zeros((nv, 3, 207));
        let message = load_error(&s, None, "posedirs");
        assert!(message.contains("`posedirs`") && message.contains(&format!("expected ({nv}, 3, 459)")));
        let mut s = base;
        s.shapedirs = Array3::zeros((nv - 1, 3, NB));
        let message = load_error(&s, None, "shapedirs");
        assert!(
            message.contains("`shapedirs`") && message.contains(&format!("expected ({nv}, 3, B)")),
            "{message}"
        );
    }

    #[test]
    fn unreadable_files_name_the_file() {
        let dir = TempDir::new("unreadable");
        let missing = dir.0.join("absent.npz");
        let err = BodyModel::load_smplh_npz(&missing).unwrap_err();
        assert!(matches!(err, BodyError::Io { .. }) && err.to_string().contains("absent.npz"), "{err}");
        let junk = dir.write("junk.npz", b"not a zip archive");
        let err = BodyModel::load_smplh_npz(&junk).unwrap_err();
        assert!(matches!(err, BodyError::Npz { .. }) && err.to_string().contains("junk.npz"), "{err}");
    }

    #[test]
    fn estimated_fingertips_are_the_farthest_vertices_along_the_last_bone() {
        let s = Synth::new(12);
        let m = load(&s, PLAIN, "tips");
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                let j3 = m.hand_joint(side, finger, 3);
                let bone = (m.rest_joints[j3] - m.rest_joints[m.hand_joint(side, finger, 2)]).normalize();
                let far = (BOX * j3..BOX * (j3 + 1))
                    .map(|v| m.rest_vertices[v])
                    .max_by(|a, b| {
                        (*a - m.rest_joints[j3]).dot(bone).total_cmp(&(*b - m.rest_joints[j3]).dot(bone))
                    })
                    .unwrap();
                assert_eq!(m.fingertip(side, finger), SkinnedPoint::Rigid { joint: j3, rest: far });
            }
        }
    }

    #[test]
    fn the_smplh_mesh_uses_the_known_fingertip_vertices() {
        let s = Synth::new(13);
        let mut m = load(&s, PLAIN, "known-tips");
        let extra = SMPLH_NUM_VERTICES - m.num_vertices();
        m.rest_vertices.extend(std::iter::repeat_n(Vec3::ZERO, extra));
        m.weights.extend(std::iter::repeat_n(Influences::rigid(0), extra));
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                let v = SMPLH_FINGERTIP_VERTICES[side.index()][finger.mano_index()] as usize;
                m.weights[v] = Influences::rigid(m.hand_joint(side, finger, 3) as u16);
            }
        }
        // One tip vertex not on its finger: that tip is estimated instead.
        m.weights[SMPLH_FINGERTIP_VERTICES[1][4] as usize] = Influences::rigid(0);
        let tips = smplh_fingertips(&m);
        for side in Side::BOTH {
            for finger in Finger::MANO_ORDER {
                let tip = tips[side.index()][finger.mano_index()];
                let known = SMPLH_FINGERTIP_VERTICES[side.index()][finger.mano_index()];
                if (side, finger) == (Side::Right, Finger::Thumb) {
                    assert!(matches!(tip, SkinnedPoint::Rigid { .. }), "{tip:?}");
                } else {
                    assert_eq!(tip, SkinnedPoint::Vertex(known));
                }
            }
        }
    }
}
