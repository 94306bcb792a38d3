//! A body model from any glTF skin, mapped onto the SMPL-H layout by joint names.
//!
//! The first mesh node with a skin is used; all of its triangle primitives are joined. The model's
//! rest pose is the skin's node pose: each vertex is skinned once with the node transforms and
//! the inverse bind matrices (for a file whose bind pose is its node pose, as usual, that is the
//! mesh itself), and each joint sits at its node's world origin. Joint frames are then taken
//! aligned with the world axes, as in SMPL: pose rotations act about the rest joint positions in
//! model axes, and the file's own joint orientations are not kept.
//!
//! The file is read under the geometry loader's rules ([`crate::geometry::load`]): buffers only
//! from the GLB chunk, `data:` URIs or files inside the glTF's folder, a node forest checked for
//! cycles and depth, and every accessor checked before it is read.
//!
//! Joints keep the skin's order when parents already come first; otherwise they are reordered.
//! Skin joints that are ancestors of the mapped pelvis (an armature `Root`) stay in the tree, but
//! their skinning weight is moved to the pelvis, so the SMPL global orientation (on the pelvis)
//! turns the whole body. Skin joints with no SMPL-H name stay in the tree at zero rotation.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{Affine3A, Mat4, Quat, Vec3};
use gltf::Semantic;
use gltf::accessor::{DataType, Dimensions};

use super::error::BodyError;
use super::layout::{Finger, Joint, NUM_SMPLH_JOINTS, Side};
use super::mano::rest_hand_alignment;
use super::model::{BodyModel, Influences, SkinnedPoint, SmplhMap};
use super::name_map::{MapChoice, RigCheck, RigNames, check_rig};
use crate::geometry::load::{self, accessor_types as types};

/// One JOINTS_n / WEIGHTS_n attribute pair.
type JointsAndWeights = (Vec<[u16; 4]>, Vec<[f32; 4]>);

/// Largest accepted deviation of a vertex's file weights from a sum of 1.
pub const WEIGHT_SUM_TOLERANCE: f32 = 0.02;

/// How the nodes of a glTF skin map onto SMPL-H.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkinNameMap {
    /// Skin joint name → SMPL-H joint. All 52 SMPL-H joints must be present in the file.
    pub joints: HashMap<String, Joint>,
    /// Node name → fingertip. Tip nodes need not be skin joints; each is carried rigidly by its
    /// finger's third joint. A fingertip without a node falls back to the vertex farthest from
    /// that joint among the vertices it dominates.
    pub fingertips: HashMap<String, (Side, Finger)>,
}

/// What the loader found besides the model, for logging.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkinReport {
    /// Skin joint names in model order.
    pub joint_names: Vec<String>,
    /// The glTF node of each model joint, in model order.
    pub joint_nodes: Vec<usize>,
    /// Skin joints without a SMPL-H name.
    pub unmapped_joints: Vec<String>,
    /// Largest weight mass dropped from one vertex by keeping its four strongest joints.
    pub max_dropped_weight: f32,
    /// Weight moved from ancestors of the pelvis onto the pelvis, summed over vertices.
    pub folded_root_weight: f32,
}

/// Loads a body model from a `.glb` / `.gltf` file.
pub fn load_gltf_skin(
    path: impl AsRef<Path>,
    map: &SkinNameMap,
) -> Result<(BodyModel, SkinReport), BodyError> {
    let path = path.as_ref();
    let bytes = crate::input::regular_file(path)
        .and_then(|_| std::fs::read(path))
        .map_err(|source| BodyError::Io { path: path.to_owned(), source })?;
    gltf_skin_from_slice(&bytes, path, path.parent(), map)
}

/// The names of the first skinned mesh's skin joints and of every node, for [`super::name_map`].
pub fn rig_names_from_slice(bytes: &[u8], path: &Path) -> Result<RigNames, BodyError> {
    let gerr = |message: String| BodyError::Gltf { path: path.to_owned(), message };
    let gltf = load::parse_gltf(bytes).map_err(gerr)?;
    let doc = &gltf.document;
    let node_name =
        |n: gltf::Node<'_>| n.name().map(str::to_owned).unwrap_or_else(|| format!("node{}", n.index()));
    let Some(skin) = doc.nodes().find_map(|n| {
        n.mesh()?;
        n.skin()
    }) else {
        return Err(BodyError::MissingSkin { path: path.to_owned() });
    };
    Ok(RigNames {
        skin_joints: skin.joints().map(node_name).collect(),
        nodes: doc.nodes().map(node_name).collect(),
    })
}

/// The rig check of a `.glb` / `.gltf` file under a map choice.
pub fn check_rig_file(path: &Path, choice: &MapChoice) -> Result<(RigNames, RigCheck), BodyError> {
    let bytes = crate::input::regular_file(path)
        .and_then(|_| std::fs::read(path))
        .map_err(|source| BodyError::Io { path: path.to_owned(), source })?;
    let rig = rig_names_from_slice(&bytes, path)?;
    let check =
        check_rig(&rig, choice).map_err(|source| BodyError::NameMap { source, path: path.to_owned() })?;
    Ok((rig, check))
}

/// Loads a body model from glTF bytes with a map choice (a preset, a user map or detection);
/// a rig the map does not cover whole is an error naming the missing and ambiguous joints.
pub fn gltf_skin_from_slice_mapped(
    bytes: &[u8],
    path: &Path,
    base: Option<&Path>,
    choice: &MapChoice,
) -> Result<(BodyModel, SkinReport, RigCheck), BodyError> {
    let rig = rig_names_from_slice(bytes, path)?;
    let check =
        check_rig(&rig, choice).map_err(|source| BodyError::NameMap { source, path: path.to_owned() })?;
    let Some(map) = check.skin_name_map() else {
        let list = |v: Vec<String>| if v.is_empty() { "none".to_owned() } else { v.join(", ") };
        return Err(BodyError::IncompleteRig {
            map: check.map.clone(),
            missing: list(check.missing.clone()),
            ambiguous: list(
                check.ambiguous.iter().map(|(j, names)| format!("{j} ({})", names.join(" / "))).collect(),
            ),
            path: path.to_owned(),
        });
    };
    let (model, report) = gltf_skin_from_slice(bytes, path, base, &map)?;
    Ok((model, report, check))
}

/// Loads a body model from glTF bytes; `path` names them in messages and `base` is where
/// external buffers are looked up.
pub fn gltf_skin_from_slice(
    bytes: &[u8],
    path: &Path,
    base: Option<&Path>,
    map: &SkinNameMap,
) -> Result<(BodyModel, SkinReport), BodyError> {
    let gerr = |message: String| BodyError::Gltf { path: path.to_owned(), message };
    let gltf = load::parse_gltf(bytes).map_err(gerr)?;
    let doc = &gltf.document;
    let buffers =
        load::gltf_buffers(doc, base, gltf.blob.clone()).map_err(|e| gerr(format!("buffers: {e}")))?;
    let get = |b: gltf::Buffer<'_>| buffers.get(b.index()).map(|d| &d.0[..]);
    let check = |a: Option<gltf::Accessor<'_>>, what: &str, dims: Dimensions, types: &[DataType]| match a {
        Some(a) => load::check_accessor(&a, &buffers, what, dims, types).map_err(gerr),
        None => Ok(()),
    };

    // Node tree (a checked forest: no cycles, one parent each, bounded depth) and world transforms.
    let num_nodes = doc.nodes().len();
    let node_parent = load::gltf_node_parents(doc).map_err(gerr)?;
    let locals: Vec<Mat4> = doc.nodes().map(|n| Mat4::from_cols_array_2d(&n.transform().matrix())).collect();
    let world = |node: usize| -> Result<Mat4, BodyError> {
        let mut m = Mat4::IDENTITY;
        let mut n = Some(node);
        let mut steps = 0;
        while let Some(k) = n {
            m = locals[k] * m;
            n = node_parent[k];
            steps += 1;
            if steps > num_nodes {
                return Err(gerr("the node hierarchy has a cycle".into()));
            }
        }
        Ok(m)
    };
    let node_name = |i: usize| -> String {
        doc.nodes().nth(i).and_then(|n| n.name().map(str::to_owned)).unwrap_or_else(|| format!("node{i}"))
    };

    let Some((mesh, skin)) = doc.nodes().find_map(|n| Some((n.mesh()?, n.skin()?))) else {
        return Err(BodyError::MissingSkin { path: path.to_owned() });
    };
    let skin_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
    let nj = skin_nodes.len();
    if nj == 0 {
        return Err(BodyError::MissingSkin { path: path.to_owned() });
    }
    if nj > usize::from(u16::MAX) {
        return Err(gerr(format!("the skin has {nj} joints, more than {}", u16::MAX)));
    }
    check(skin.inverse_bind_matrices(), "inverse bind matrices", Dimensions::Mat4, types::MATRIX)?;
    let ibms: Vec<Mat4> = match skin.reader(get).read_inverse_bind_matrices() {
        Some(it) => it.map(|m| Mat4::from_cols_array_2d(&m)).collect(),
        None => vec![Mat4::IDENTITY; nj],
    };
    if ibms.len() != nj {
        return Err(BodyError::BindMatrixCount { joints: nj, matrices: ibms.len(), path: path.to_owned() });
    }

    // Joint tree: the parent of a joint is its nearest ancestor node that is also a skin joint.
    let mut skin_index_of_node: Vec<Option<usize>> = vec![None; num_nodes];
    for (i, &n) in skin_nodes.iter().enumerate() {
        skin_index_of_node[n] = Some(i);
    }
    let nearest_joint_ancestor = |node: usize| -> Option<usize> {
        let mut n = node_parent[node];
        let mut steps = 0;
        while let Some(k) = n {
            if let Some(j) = skin_index_of_node[k] {
                return Some(j);
            }
            n = node_parent[k];
            steps += 1;
            if steps > num_nodes {
                return None;
            }
        }
        None
    };
    let skin_parent: Vec<Option<usize>> = skin_nodes.iter().map(|&n| nearest_joint_ancestor(n)).collect();
    // Parents first, keeping the skin's order where it already allows.
    let mut order = Vec::with_capacity(nj);
    let mut placed = vec![false; nj];
    for start in 0..nj {
        let mut stack = vec![start];
        while let Some(&j) = stack.last() {
            if placed[j] {
                stack.pop();
                continue;
            }
            match skin_parent[j] {
                Some(p) if !placed[p] => {
                    if stack.len() > nj {
                        return Err(gerr("the skin's joint hierarchy has a cycle".into()));
                    }
                    stack.push(p);
                }
                _ => {
                    placed[j] = true;
                    order.push(j);
                    stack.pop();
                }
            }
        }
    }
    let mut model_of_skin = vec![0usize; nj];
    for (m, &s) in order.iter().enumerate() {
        model_of_skin[s] = m;
    }
    let parents: Vec<Option<usize>> =
        order.iter().map(|&s| skin_parent[s].map(|p| model_of_skin[p])).collect();
    let joint_names: Vec<String> = order.iter().map(|&s| node_name(skin_nodes[s])).collect();
    let joint_world: Vec<Mat4> = order.iter().map(|&s| world(skin_nodes[s])).collect::<Result<_, _>>()?;
    let rest_joints: Vec<Vec3> = joint_world.iter().map(|m| m.w_axis.truncate()).collect();
    let skinning: Vec<Affine3A> =
        order.iter().zip(&joint_world).map(|(&s, w)| Affine3A::from_mat4(*w * ibms[s])).collect();
    // The usual case: the bind pose is the node pose, and the mesh is kept bit for bit.
    let bind_is_rest = skinning.iter().all(|a| a.abs_diff_eq(Affine3A::IDENTITY, 1e-6));

    // Vertices, weights, triangles.
    let mesh_name = mesh.name().unwrap_or("").to_owned();
    let missing = |attribute: &'static str| BodyError::MissingAttribute {
        mesh: mesh_name.clone(),
        attribute,
        path: path.to_owned(),
    };
    let mut rest_vertices = Vec::new();
    let mut weights = Vec::new();
    let mut triangles = Vec::new();
    let mut max_dropped = 0.0f32;
    for prim in mesh.primitives() {
        if prim.mode() != gltf::mesh::Mode::Triangles {
            continue;
        }
        check(prim.get(&Semantic::Positions), "POSITION", Dimensions::Vec3, types::POSITION)?;
        check(prim.indices(), "indices", Dimensions::Scalar, types::INDEX)?;
        for set in 0..2 {
            check(prim.get(&Semantic::Joints(set)), "JOINTS", Dimensions::Vec4, types::JOINTS)?;
            check(prim.get(&Semantic::Weights(set)), "WEIGHTS", Dimensions::Vec4, types::WEIGHTS)?;
        }
        let reader = prim.reader(get);
        let base_vertex = rest_vertices.len();
        let positions: Vec<Vec3> =
            reader.read_positions().ok_or_else(|| missing("POSITION"))?.map(Vec3::from).collect();
        let mut sets: Vec<JointsAndWeights> = Vec::new();
        for set in 0..2 {
            match (reader.read_joints(set), reader.read_weights(set)) {
                (Some(j), Some(w)) => sets.push((j.into_u16().collect(), w.into_f32().collect())),
                (None, None) if set > 0 => {}
                (None, _) => return Err(missing(if set == 0 { "JOINTS_0" } else { "JOINTS_1" })),
                (_, None) => return Err(missing(if set == 0 { "WEIGHTS_0" } else { "WEIGHTS_1" })),
            }
        }
        if sets.iter().any(|(j, w)| j.len() != positions.len() || w.len() != positions.len()) {
            return Err(gerr(format!("mesh {mesh_name:?}: JOINTS/WEIGHTS and POSITION counts differ")));
        }
        for (i, p) in positions.iter().enumerate() {
            let vertex = base_vertex + i;
            let mut pairs = Vec::with_capacity(4 * sets.len());
            let mut sum = 0.0f32;
            for (js, ws) in &sets {
                for (&j, &w) in js[i].iter().zip(&ws[i]) {
                    if !w.is_finite() || w < 0.0 {
                        return Err(BodyError::WeightsNotNormalised {
                            vertex,
                            sum: w,
                            path: path.to_owned(),
                        });
                    }
                    if w == 0.0 {
                        continue;
                    }
                    if j as usize >= nj {
                        return Err(BodyError::JointOutOfRange {
                            vertex,
                            joint: j as usize,
                            num_joints: nj,
                            path: path.to_owned(),
                        });
                    }
                    sum += w;
                    pairs.push((model_of_skin[j as usize] as u16, w));
                }
            }
            if (sum - 1.0).abs() > WEIGHT_SUM_TOLERANCE {
                return Err(BodyError::WeightsNotNormalised { vertex, sum, path: path.to_owned() });
            }
            let Some((inf, dropped)) = Influences::top_k(pairs) else {
                return Err(BodyError::WeightsNotNormalised { vertex, sum, path: path.to_owned() });
            };
            max_dropped = max_dropped.max(dropped / sum);
            let rest = if bind_is_rest {
                *p
            } else {
                inf.iter().map(|(j, w)| w * skinning[j].transform_point3(*p)).sum::<Vec3>()
            };
            rest_vertices.push(rest);
            weights.push(inf);
        }
        let n = positions.len() as u32;
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..n).collect(),
        };
        if !indices.len().is_multiple_of(3) {
            return Err(gerr(format!(
                "mesh {mesh_name:?}: {} indices is not a multiple of 3",
                indices.len()
            )));
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(gerr(format!("mesh {mesh_name:?}: index {bad} is past its {n} vertices")));
        }
        let b = base_vertex as u32;
        triangles.extend(indices.chunks_exact(3).map(|t| [t[0] + b, t[1] + b, t[2] + b]));
    }
    if triangles.is_empty() {
        return Err(BodyError::NoTriangles { path: path.to_owned() });
    }

    // Semantic map.
    let mut semantic: [Option<usize>; NUM_SMPLH_JOINTS] = [None; NUM_SMPLH_JOINTS];
    let mut unmapped_joints = Vec::new();
    for (m, name) in joint_names.iter().enumerate() {
        match map.joints.get(name) {
            Some(joint) => {
                let slot = &mut semantic[joint.smplh_index()];
                if let Some(first) = *slot {
                    return Err(BodyError::DuplicateJoint {
                        joint: joint.name(),
                        first: joint_names[first].clone(),
                        second: name.clone(),
                        path: path.to_owned(),
                    });
                }
                *slot = Some(m);
            }
            None => unmapped_joints.push(name.clone()),
        }
    }
    let mut smplh = [0usize; NUM_SMPLH_JOINTS];
    for joint in Joint::all() {
        match semantic[joint.smplh_index()] {
            Some(m) => smplh[joint.smplh_index()] = m,
            None => return Err(BodyError::UnmappedJoint { joint: joint.name(), path: path.to_owned() }),
        }
    }
    let smplh = SmplhMap(smplh);

    // Weight on ancestors of the pelvis goes to the pelvis.
    let pelvis = smplh.get(Joint::Pelvis);
    let mut above_pelvis = vec![false; nj];
    let mut a = parents[pelvis];
    while let Some(k) = a {
        above_pelvis[k] = true;
        a = parents[k];
    }
    let mut folded = 0.0f32;
    for inf in &mut weights {
        if inf.iter().any(|(j, _)| above_pelvis[j]) {
            let pairs: Vec<(u16, f32)> = inf
                .iter()
                .map(|(j, w)| {
                    if above_pelvis[j] {
                        folded += w;
                        (pelvis as u16, w)
                    } else {
                        (j as u16, w)
                    }
                })
                .collect();
            if let Some((merged, _)) = Influences::top_k(pairs) {
                *inf = merged;
            }
        }
    }

    let mut model = BodyModel {
        name: path.display().to_string(),
        rest_vertices,
        triangles,
        joint_names: joint_names.clone(),
        parents,
        rest_joints,
        weights,
        shape_blend: None,
        pose_blend: None,
        smplh,
        fingertips: [[SkinnedPoint::Joint(0); 5]; 2],
        mano_from_rest_hand: [Quat::IDENTITY; 2],
    };

    // Fingertips: named nodes carried by the finger's third joint, else a far vertex.
    let mut tips: [[Option<SkinnedPoint>; 5]; 2] = [[None; 5]; 2];
    for n in doc.nodes() {
        let Some(name) = n.name() else { continue };
        if let Some(&(side, finger)) = map.fingertips.get(name) {
            let joint = model.hand_joint(side, finger, 3);
            let rest = world(n.index())?.w_axis.truncate();
            tips[side.index()][finger.mano_index()] = Some(SkinnedPoint::Rigid { joint, rest });
        }
    }
    for side in Side::BOTH {
        for finger in Finger::MANO_ORDER {
            model.fingertips[side.index()][finger.mano_index()] =
                match tips[side.index()][finger.mano_index()] {
                    Some(p) => p,
                    None => fallback_tip(&model, side, finger),
                };
        }
    }
    for side in Side::BOTH {
        model.mano_from_rest_hand[side.index()] = rest_hand_alignment(&model, side);
    }
    model.sanity_check().map_err(|source| BodyError::Invalid { source, path: path.to_owned() })?;
    let report = SkinReport {
        joint_names,
        joint_nodes: order.iter().map(|&s| skin_nodes[s]).collect(),
        unmapped_joints,
        max_dropped_weight: max_dropped,
        folded_root_weight: folded,
    };
    Ok((model, report))
}

/// The vertex farthest from the finger's third joint among those whose strongest joint it is;
/// the joint itself when it dominates no vertex.
fn fallback_tip(model: &BodyModel, side: Side, finger: Finger) -> SkinnedPoint {
    let joint = model.hand_joint(side, finger, 3);
    let origin = model.rest_joints[joint];
    model
        .weights
        .iter()
        .enumerate()
        .filter(|(_, inf)| inf.weights[0] > 0.0 && inf.joints[0] as usize == joint)
        .map(|(v, _)| (v, model.rest_vertices[v].distance_squared(origin)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(SkinnedPoint::Joint(joint), |(v, _)| SkinnedPoint::Vertex(v as u32))
}

/// The path used in messages for bytes that did not come from a file.
pub(crate) fn builtin_path(name: &str) -> PathBuf {
    PathBuf::from(format!("builtin:{name}"))
}
