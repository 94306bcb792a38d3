//! Small skinned rigs written as GLB in tests: the SMPL-H tree at the built-in body's rest joint
//! positions, named by a caller's function, with optional extra (unmapped) joints and tip nodes,
//! and optionally the rig's own joint orientations (non-identity bind rotations).

use glam::{Mat4, Quat, Vec3};
use gltf_json as json;
use json::validation::{Checked, USize64};

use super::layout::{Finger, Joint, Side};
use super::model::BodyModel;

/// What the rig holds besides the 52 SMPL-H joints.
#[derive(Clone, Debug, Default)]
pub struct RigSpec {
    /// Extra skin joints `(name, SMPL-H parent, SMPL-H child re-parented below it)`: a twist bone
    /// between the two.
    pub extra: Vec<(String, Joint, Option<Joint>)>,
    /// Tip nodes (not skin joints) below each finger's third joint.
    pub tips: Vec<(String, Side, Finger)>,
    /// Give every joint its own bind orientation (the rig's joint frames are not world-aligned).
    pub oriented: bool,
}

/// A deterministic non-trivial rotation for joint slot `k`.
pub fn slot_rotation(k: usize) -> Quat {
    let a = k as f32 * 0.7 + 0.3;
    Quat::from_axis_angle(Vec3::new(a.sin(), a.cos(), 0.5).normalize(), 0.4 + 0.05 * (k % 7) as f32)
}

/// The joints of a built rig, in node order: `(name, parent node, world position)`.
pub fn rig_joints(name: &dyn Fn(Joint) -> String, spec: &RigSpec) -> Vec<(String, Option<usize>, Vec3)> {
    let body = BodyModel::builtin_makehuman().expect("the built-in body loads");
    let pos = |j: Joint| body.rest_joints[body.joint(j)];
    let mut nodes: Vec<(String, Option<usize>, Vec3)> = Vec::new();
    let mut node_of = std::collections::HashMap::new();
    for joint in Joint::all() {
        // Parents come first in SMPL-H order.
        let mut parent = joint.parent().map(|p| node_of[&p]);
        if let Some((n, _, _)) = spec.extra.iter().find(|(_, _, child)| *child == Some(joint)) {
            parent = Some(nodes.iter().position(|(m, _, _)| m == n).expect("extra joint placed before"));
        }
        node_of.insert(joint, nodes.len());
        nodes.push((name(joint), parent, pos(joint)));
        for (n, at, child) in &spec.extra {
            if *at == joint {
                let p = child.map_or(pos(joint) + Vec3::splat(0.01), |c| 0.5 * (pos(joint) + pos(c)));
                nodes.push((n.clone(), Some(node_of[&joint]), p));
            }
        }
    }
    nodes
}

/// The GLB of a rig: joint nodes, tip nodes, a mesh with one small triangle per joint weighted
/// wholly to it, the skin and its inverse bind matrices (the node pose is the bind pose).
pub fn rig_glb(name: &dyn Fn(Joint) -> String, spec: &RigSpec) -> Vec<u8> {
    let joints = rig_joints(name, spec);
    let body = BodyModel::builtin_makehuman().expect("the built-in body loads");
    let nj = joints.len();
    let rotation = |k: usize| if spec.oriented { slot_rotation(k) } else { Quat::IDENTITY };
    let mut world: Vec<Mat4> = Vec::with_capacity(nj);
    let mut root = json::Root::default();
    let mut children: Vec<Vec<json::Index<json::Node>>> = vec![Vec::new(); nj];
    for (k, (n, parent, p)) in joints.iter().enumerate() {
        let w = Mat4::from_rotation_translation(rotation(k), *p);
        let local = match parent {
            Some(q) => world[*q].inverse() * w,
            None => w,
        };
        world.push(w);
        let (_, r, t) = local.to_scale_rotation_translation();
        if let Some(q) = parent {
            children[*q].push(json::Index::new(k as u32));
        }
        root.nodes.push(json::Node {
            name: Some(n.clone()),
            translation: Some(t.to_array()),
            rotation: Some(json::scene::UnitQuaternion(r.normalize().to_array())),
            ..Default::default()
        });
    }
    for (n, side, finger) in &spec.tips {
        let j = joints.iter().position(|(m, _, _)| {
            *m == name(Joint::Hand(super::HandJoint { side: *side, finger: *finger, level: 3 }))
        });
        let j = j.expect("tip's joint");
        let tip_world = match body.fingertips[side.index()][finger.mano_index()] {
            super::model::SkinnedPoint::Rigid { rest, .. } => rest,
            super::model::SkinnedPoint::Vertex(v) => body.rest_vertices[v as usize],
            super::model::SkinnedPoint::Joint(j) => body.rest_joints[j],
        };
        let local = world[j].inverse() * Mat4::from_translation(tip_world);
        children[j].push(json::Index::new(root.nodes.len() as u32));
        root.nodes.push(json::Node {
            name: Some(n.clone()),
            translation: Some(local.w_axis.truncate().to_array()),
            ..Default::default()
        });
    }
    for (k, kids) in children.into_iter().enumerate() {
        if !kids.is_empty() {
            root.nodes[k].children = Some(kids);
        }
    }
    // Mesh: one triangle per joint.
    let mut positions: Vec<Vec3> = Vec::new();
    let mut jw: Vec<[u16; 4]> = Vec::new();
    let mut ww: Vec<[f32; 4]> = Vec::new();
    for (k, (_, _, p)) in joints.iter().enumerate() {
        for d in [Vec3::ZERO, Vec3::new(0.004, 0.0, 0.0), Vec3::new(0.0, 0.004, 0.001)] {
            positions.push(*p + d);
            jw.push([k as u16, 0, 0, 0]);
            ww.push([1.0, 0.0, 0.0, 0.0]);
        }
    }
    let ibm: Vec<[f32; 16]> = world.iter().map(|w| w.inverse().to_cols_array()).collect();
    let mut bin: Vec<u8> = Vec::new();
    let mut accessor = |root: &mut json::Root,
                        bytes: &[u8],
                        count: usize,
                        ct: json::accessor::ComponentType,
                        ty: json::accessor::Type,
                        bounds: Option<(Vec3, Vec3)>| {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        let view = root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(bin.len() as u64)),
            byte_stride: None,
            name: None,
            target: None,
            extensions: None,
            extras: None,
        });
        bin.extend_from_slice(bytes);
        root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Checked::Valid(json::accessor::GenericComponentType(ct)),
            extensions: None,
            extras: None,
            type_: Checked::Valid(ty),
            min: bounds.map(|b| serde_json::json!(b.0.to_array())),
            max: bounds.map(|b| serde_json::json!(b.1.to_array())),
            name: None,
            normalized: false,
            sparse: None,
        })
    };
    use json::accessor::{ComponentType as C, Type as T};
    let lo = positions.iter().fold(Vec3::splat(f32::INFINITY), |a, p| a.min(*p));
    let hi = positions.iter().fold(Vec3::splat(f32::NEG_INFINITY), |a, p| a.max(*p));
    let pos = accessor(
        &mut root,
        bytemuck::cast_slice(&positions),
        positions.len(),
        C::F32,
        T::Vec3,
        Some((lo, hi)),
    );
    let j0 = accessor(&mut root, bytemuck::cast_slice(&jw), jw.len(), C::U16, T::Vec4, None);
    let w0 = accessor(&mut root, bytemuck::cast_slice(&ww), ww.len(), C::F32, T::Vec4, None);
    let ibm = accessor(&mut root, bytemuck::cast_slice(&ibm), nj, C::F32, T::Mat4, None);
    let mesh = root.push(json::Mesh {
        name: Some("rig".into()),
        primitives: vec![json::mesh::Primitive {
            attributes: [
                (Checked::Valid(json::mesh::Semantic::Positions), pos),
                (Checked::Valid(json::mesh::Semantic::Joints(0)), j0),
                (Checked::Valid(json::mesh::Semantic::Weights(0)), w0),
            ]
            .into_iter()
            .collect(),
            extensions: None,
            extras: None,
            indices: None,
            material: None,
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets: None,
        }],
        extensions: None,
        extras: None,
        weights: None,
    });
    let skin = root.push(json::Skin {
        extensions: None,
        extras: None,
        inverse_bind_matrices: Some(ibm),
        joints: (0..nj).map(|k| json::Index::new(k as u32)).collect(),
        name: Some("rig".into()),
        skeleton: Some(json::Index::new(0)),
    });
    let mesh_node = root.push(json::Node {
        name: Some("rig_mesh".into()),
        mesh: Some(mesh),
        skin: Some(skin),
        ..Default::default()
    });
    let scene = root.push(json::Scene {
        extensions: None,
        extras: None,
        name: None,
        nodes: vec![json::Index::new(0), mesh_node],
    });
    root.scene = Some(scene);
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    root.buffers.push(json::Buffer {
        byte_length: USize64(bin.len() as u64),
        name: None,
        uri: None,
        extensions: None,
        extras: None,
    });
    let text = root.to_vec().expect("the rig's JSON");
    gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: text.into(),
        bin: Some(bin.into()),
    }
    .to_vec()
    .expect("the rig's GLB")
}
