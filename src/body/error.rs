//! Why a body model could not be loaded. Every variant names the file (or built-in asset).

use std::path::PathBuf;

use super::model::ModelError;

#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    #[error("cannot read body model file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("invalid glTF in {path}: {message}")]
    Gltf { path: PathBuf, message: String },
    #[error("no skinned mesh in {path}: a body model needs a mesh node with a skin")]
    MissingSkin { path: PathBuf },
    #[error("the skinned mesh {mesh:?} has a primitive without {attribute} in {path}")]
    MissingAttribute { mesh: String, attribute: &'static str, path: PathBuf },
    #[error("the skinned mesh has no triangles in {path}")]
    NoTriangles { path: PathBuf },
    #[error("the skin has {joints} joints but {matrices} inverse bind matrices in {path}")]
    BindMatrixCount { joints: usize, matrices: usize, path: PathBuf },
    #[error("vertex {vertex} is skinned to joint {joint}, but the skin has {num_joints} joints, in {path}")]
    JointOutOfRange { vertex: usize, joint: usize, num_joints: usize, path: PathBuf },
    #[error("the skinning weights of vertex {vertex} sum to {sum} instead of 1 in {path}")]
    WeightsNotNormalised { vertex: usize, sum: f32, path: PathBuf },
    #[error("{source}, in {path}")]
    NameMap { source: super::name_map::NameMapError, path: PathBuf },
    #[error(
        "the rig in {path} does not map onto SMPL-H with the {map} names: missing {missing}; ambiguous {ambiguous} (see grasphoi rig-check)"
    )]
    IncompleteRig { map: String, missing: String, ambiguous: String, path: PathBuf },
    #[error("SMPL-H joint {joint} is not mapped to any joint of the skin in {path}")]
    UnmappedJoint { joint: &'static str, path: PathBuf },
    #[error("SMPL-H joint {joint} is mapped to two skin joints, {first:?} and {second:?}, in {path}")]
    DuplicateJoint { joint: &'static str, first: String, second: String, path: PathBuf },
    #[error("the body has {found} vertices, expected {expected}, in {path}")]
    VertexCount { found: usize, expected: usize, path: PathBuf },
    #[error("invalid body model in {path}: {source}")]
    Invalid { source: ModelError, path: PathBuf },
    #[error("cannot read the .npz archive {path}: {message}")]
    Npz { message: String, path: PathBuf },
    #[error("the model file {path} has no array `{array}`")]
    MissingArray { array: &'static str, path: PathBuf },
    #[error("array `{array}` in {path} cannot be read as {expected}: {message}")]
    ArrayType { array: &'static str, expected: &'static str, message: String, path: PathBuf },
    #[error("array `{array}` in {path} has shape {found}, expected {expected}")]
    ArrayShape { array: &'static str, expected: String, found: String, path: PathBuf },
    #[error("array `{array}` in {path} is invalid: {message}")]
    ArrayValue { array: &'static str, message: String, path: PathBuf },
}
