//! A result as a glTF 2.0 scene an artist keeps editing (`result.glb`, the editor's File →
//! Export): the body as a skinned mesh on its skeleton, the object as its own node, the photo's
//! camera, and one keyframe per state ([`crate::io::params`]: input, seated, refined). Written
//! with the `gltf-json` document types and the `gltf` crate's GLB writer.
//!
//! **Frame.** glTF is Y-up, right-handed, metres; the camera frame is OpenCV's (+y down, +z
//! forward). One root node, `camera_frame`, turns the one into the other: rotation π about x,
//! `(x, y, z) ↦ (x, −y, −z)` (quaternion `[1, 0, 0, 0]`). Everything else sits below it in camera
//! coordinates, so the body stands upright (head toward +Y) in a glTF viewer and toward +Z in
//! Blender, which turns glTF's +Y into its +Z on import.
//!
//! **Skeleton.** One node per model joint, named as the model names it (MakeHuman's `Root`,
//! `pelvis`, `upperarm_r`, …; SMPL-H's `pelvis`, `left_hip`, … for an `.npz`), parented as the
//! model's joint tree. The body's rest frames are world-aligned (`body::pose`), so joint `j`'s
//! local transform is `T(J_j − J_p) R_j` (a root: `T(J_j + t) R_j`), with `J` the shaped rest
//! joints and `R_j = exp(θ_j)`; the node's world transform is then exactly the forward
//! kinematics' `world_from_joint` (below `camera_frame`). The inverse bind matrices are
//! `T(−J_j)` and the mesh holds the shaped rest vertices, so skinning reproduces
//! `Σ w_j G_j (v − J_j) + g_j`, the body model's own blend. **Skin**: the model's four influences
//! per vertex (`JOINTS_0` u16, `WEIGHTS_0` f32, renormalised in f32 so each sum is 1 to rounding,
//! unused slots on joint 0 with weight 0). The skinned mesh node is a scene root without a
//! transform, as glTF asks (its joints carry `camera_frame`). Pose-corrective blend shapes (an
//! SMPL-H `.npz` with `posedirs`) become one morph target per keyframe, its weight keyed with the
//! frame, so the skinned mesh is the body model's in every frame.
//!
//! **Object.** The bundle's mesh in its own frame and units; the placement `camera_from_object`
//! (rotation, translation, uniform scale) is the node's TRS.
//!
//! **Camera.** A perspective camera with `yfov = 2 atan(H / 2 f_y)` and `aspectRatio = W / H`; glTF
//! has no principal point or separate `f_x`, so `extras` keeps `fx, fy, cx, cy, width, height` and
//! the principal point's offset from the image centre (`cx − W/2`, `cy − H/2`, pixels). A glTF
//! camera looks down its local −Z with +Y up, which in the camera frame is `(x, −y, −z)`: the
//! camera node is `camera_frame`'s child with the same rotation, so it sits at the origin looking
//! along the photo's optical axis, and "view through camera" matches the photo (for a centred
//! principal point).
//!
//! **Animation.** Keyframe `k` at `k / 24` s (24 frames a second: Blender's default, so the keys
//! land on frames 0, 1, 2), STEP interpolation so scrubbing shows each state as it is; channels on
//! every joint whose rotation (the root: translation) differs between the frames and on the
//! object node (translation, rotation, scale). The nodes' own TRS is the first frame.
//! [`Keyframes::Last`] writes the last state alone as the rest pose, without an animation.
//!
//! **Photo** (optional): a textured quad on the camera's frustum, behind the scene (at
//! [`PHOTO_DEPTH_FACTOR`] times the farthest depth of body and object), so the camera sees it
//! exactly behind the meshes.

use glam::{DAffine3, Mat4, Quat, Vec3};
use gltf_json as json;
use json::validation::{Checked, USize64};

use crate::body::{BodyModel, BodyPose};
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::io::params::{ObjectPlacement, ResultState};

/// Seconds per keyframe: 24 frames a second.
pub const FRAME_SECONDS: f32 = 1.0 / 24.0;

/// The photo plane's depth over the farthest point of the scene.
pub const PHOTO_DEPTH_FACTOR: f32 = 1.25;

/// Which states become keyframes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Keyframes {
    /// One keyframe per state (input, seated, refined).
    #[default]
    All,
    /// The last state alone (the refined one when refinement ran), as the rest pose.
    Last,
}

impl Keyframes {
    /// `all` or `refined`, as `--keyframes` takes them.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "all" => Some(Self::All),
            "refined" => Some(Self::Last),
            _ => None,
        }
    }
}

/// What goes into the scene.
#[derive(Clone, Copy, Debug)]
pub struct SceneExport<'a> {
    pub model: &'a BodyModel,
    pub camera: CameraIntrinsics,
    /// The states, in keyframe order; at least one.
    pub states: &'a [ResultState],
    /// The bundle's object mesh in its own frame (placed by each state's `camera_from_object`).
    pub object_mesh: Option<&'a TriMesh>,
    pub keyframes: Keyframes,
    /// The photo, for the image plane.
    pub photo: Option<&'a image::RgbImage>,
}

/// Why a scene cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum GltfSceneError {
    #[error("there is no state to export")]
    NoState,
    #[error("the {state} state would hold a non-finite number ({what}), which is a bug")]
    NonFinite { state: String, what: &'static str },
    #[error("cannot encode the glTF: {0}")]
    Encode(String),
}

/// The node indices of a written scene, in order: `camera_frame`, one per model joint (joint `j`
/// is node `JOINT_NODES_START + j`), then the object, the camera, the photo plane and the body.
pub const JOINT_NODES_START: u32 = 1;

/// The bytes and their views and accessors, built up as the scene is.
struct Builder {
    root: json::Root,
    bin: Vec<u8>,
}

/// A buffer view's use.
#[derive(Clone, Copy)]
enum ViewKind {
    Vertices,
    Indices,
    Other,
}

impl Builder {
    fn view(&mut self, bytes: &[u8], kind: ViewKind) -> json::Index<json::buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        let target = match kind {
            ViewKind::Vertices => Some(Checked::Valid(json::buffer::Target::ArrayBuffer)),
            ViewKind::Indices => Some(Checked::Valid(json::buffer::Target::ElementArrayBuffer)),
            ViewKind::Other => None,
        };
        self.root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target,
            extensions: None,
            extras: None,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn accessor(
        &mut self,
        bytes: &[u8],
        kind: ViewKind,
        count: usize,
        component: json::accessor::ComponentType,
        type_: json::accessor::Type,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> json::Index<json::Accessor> {
        let view = self.view(bytes, kind);
        let (min, max) = match bounds {
            Some((lo, hi)) => (Some(serde_json::json!(lo)), Some(serde_json::json!(hi))),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Checked::Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: None,
            type_: Checked::Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    fn vec3s(&mut self, v: &[Vec3], kind: ViewKind, bounds: bool) -> json::Index<json::Accessor> {
        let b = bounds.then(|| {
            let lo = v.iter().fold(Vec3::splat(f32::INFINITY), |a, p| a.min(*p));
            let hi = v.iter().fold(Vec3::splat(f32::NEG_INFINITY), |a, p| a.max(*p));
            (lo.to_array().to_vec(), hi.to_array().to_vec())
        });
        use json::accessor::{ComponentType, Type};
        self.accessor(bytemuck::cast_slice(v), kind, v.len(), ComponentType::F32, Type::Vec3, b)
    }

    fn vec4s(&mut self, v: &[[f32; 4]]) -> json::Index<json::Accessor> {
        use json::accessor::{ComponentType, Type};
        self.accessor(bytemuck::cast_slice(v), ViewKind::Other, v.len(), ComponentType::F32, Type::Vec4, None)
    }

    fn scalars(&mut self, v: &[f32], bounds: bool) -> json::Index<json::Accessor> {
        use json::accessor::{ComponentType, Type};
        let b = bounds.then(|| {
            let lo = v.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            (vec![lo], vec![hi])
        });
        self.accessor(bytemuck::cast_slice(v), ViewKind::Other, v.len(), ComponentType::F32, Type::Scalar, b)
    }

    fn indices(&mut self, triangles: &[[u32; 3]]) -> json::Index<json::Accessor> {
        use json::accessor::{ComponentType, Type};
        self.accessor(
            bytemuck::cast_slice(triangles),
            ViewKind::Indices,
            3 * triangles.len(),
            ComponentType::U32,
            Type::Scalar,
            None,
        )
    }

    fn material(&mut self, name: &str, colour: [f32; 4]) -> json::Index<json::Material> {
        self.root.push(json::Material {
            name: Some(name.to_owned()),
            double_sided: true,
            pbr_metallic_roughness: json::material::PbrMetallicRoughness {
                base_color_factor: json::material::PbrBaseColorFactor(colour),
                metallic_factor: json::material::StrengthFactor(0.0),
                roughness_factor: json::material::StrengthFactor(0.8),
                ..Default::default()
            },
            ..Default::default()
        })
    }
}

/// Unit normals of `mesh`; a vertex without one (no triangle of positive area) gets +Y, which
/// glTF accepts where a zero vector is invalid.
fn unit_normals(mesh: &TriMesh) -> Vec<Vec3> {
    mesh.vertex_normals().into_iter().map(|n| n.try_normalize().unwrap_or(Vec3::Y)).collect()
}

/// A mesh of one triangle primitive: the accessors of `attributes`, `indices`, `material`, and
/// morph `targets` when it has them.
fn triangle_mesh(
    name: &str,
    attributes: Vec<(json::mesh::Semantic, json::Index<json::Accessor>)>,
    indices: json::Index<json::Accessor>,
    material: json::Index<json::Material>,
    targets: Option<Vec<json::mesh::MorphTarget>>,
) -> json::Mesh {
    json::Mesh {
        name: Some(name.to_owned()),
        primitives: vec![json::mesh::Primitive {
            attributes: attributes.into_iter().map(|(s, a)| (Checked::Valid(s), a)).collect(),
            extensions: None,
            extras: None,
            indices: Some(indices),
            material: Some(material),
            mode: Checked::Valid(json::mesh::Mode::Triangles),
            targets,
        }],
        extensions: None,
        extras: None,
        weights: None,
    }
}

fn node(name: &str) -> json::Node {
    json::Node { name: Some(name.to_owned()), ..Default::default() }
}

/// The quaternion turning the camera frame into glTF's (π about x).
pub const CAMERA_FRAME_ROTATION: [f32; 4] = [1.0, 0.0, 0.0, 0.0];

/// The matrix of [`CAMERA_FRAME_ROTATION`]: `(x, y, z) ↦ (x, −y, −z)`.
pub fn gltf_from_camera() -> Mat4 {
    Mat4::from_quat(Quat::from_array(CAMERA_FRAME_ROTATION))
}

/// One joint's local rotation and translation in a pose (module docs).
fn joint_trs(model: &BodyModel, rest: &[Vec3], pose: &BodyPose, j: usize) -> (Vec3, Quat) {
    let theta = pose.rotations.get(j).copied().unwrap_or(Vec3::ZERO);
    let rotation = Quat::from_scaled_axis(theta).normalize();
    let translation = match model.parents[j] {
        Some(p) => rest[j] - rest[p],
        None => rest[j] + pose.translation,
    };
    (translation, rotation)
}

/// The placement of a state as TRS (f32), `None` without an object or for a degenerate one.
fn object_trs(state: &ResultState) -> Option<(Vec3, Quat, f32)> {
    let p = ObjectPlacement::of(state.camera_from_object.as_ref()?)?;
    Some((p.translation.as_vec3(), p.rotation.as_quat().normalize(), p.scale as f32))
}

/// The binary glTF of `scene` (module docs).
pub fn scene_glb(scene: &SceneExport<'_>) -> Result<Vec<u8>, GltfSceneError> {
    use json::accessor::{ComponentType, Type};
    let frames: Vec<&ResultState> = match scene.keyframes {
        Keyframes::All => scene.states.iter().collect(),
        Keyframes::Last => scene.states.last().into_iter().collect(),
    };
    let first = *frames.first().ok_or(GltfSceneError::NoState)?;
    for s in &frames {
        let finite = s.pose.rotations.iter().all(|r| r.is_finite()) && s.pose.translation.is_finite();
        if !finite {
            return Err(GltfSceneError::NonFinite { state: s.name.into(), what: "body pose" });
        }
        if s.camera_from_object.is_some_and(|a| !a.is_finite()) {
            return Err(GltfSceneError::NonFinite { state: s.name.into(), what: "object placement" });
        }
    }
    let model = scene.model;
    let nj = model.num_joints();
    let mut b = Builder {
        root: json::Root {
            asset: json::Asset {
                generator: Some(format!("grasphoi {}", env!("CARGO_PKG_VERSION"))),
                ..Default::default()
            },
            ..Default::default()
        },
        bin: Vec::new(),
    };

    // The shaped rest pose: joints and vertices the skin binds to.
    let shaped = BodyPose { betas: first.pose.betas.clone(), ..BodyPose::rest(model) };
    let rest_skel = model.forward(&shaped);
    let rest_joints = rest_skel.rest_joints.clone();
    let rest_mesh = TriMesh::new(
        (0..model.num_vertices()).map(|v| model.corrected_rest_vertex(&rest_skel, v)).collect(),
        model.triangles.clone(),
    );

    // Nodes: camera_frame, the joints, then the rest.
    let mut frame_node = node("camera_frame");
    frame_node.rotation = Some(json::scene::UnitQuaternion(CAMERA_FRAME_ROTATION));
    b.root.push(frame_node);
    let mut children: Vec<Vec<json::Index<json::Node>>> = vec![Vec::new(); nj];
    let mut frame_children = Vec::new();
    for j in 0..nj {
        let index = json::Index::new(JOINT_NODES_START + j as u32);
        match model.parents[j] {
            Some(p) => children[p].push(index),
            None => frame_children.push(index),
        }
    }
    for (j, kids) in children.into_iter().enumerate() {
        let (t, r) = joint_trs(model, &rest_joints, &first.pose, j);
        let mut n = node(&model.joint_names[j]);
        n.translation = Some(t.to_array());
        n.rotation = Some(json::scene::UnitQuaternion(r.to_array()));
        n.children = (!kids.is_empty()).then_some(kids);
        b.root.push(n);
    }

    // The object node.
    // Placed in the first frame that has a placement (frames before placement reuse it).
    let object = scene.object_mesh.zip(frames.iter().find_map(|s| object_trs(s)));
    let object_node = if let Some((mesh, (t, r, s))) = object {
        let material = b.material("object", [0.3, 0.55, 0.8, 1.0]);
        let positions = b.vec3s(&mesh.positions, ViewKind::Vertices, true);
        let normals = b.vec3s(&unit_normals(mesh), ViewKind::Vertices, false);
        let indices = b.indices(&mesh.triangles);
        let m = b.root.push(triangle_mesh(
            "object",
            vec![(json::mesh::Semantic::Positions, positions), (json::mesh::Semantic::Normals, normals)],
            indices,
            material,
            None,
        ));
        let mut n = node("object");
        n.mesh = Some(m);
        n.translation = Some(t.to_array());
        n.rotation = Some(json::scene::UnitQuaternion(r.to_array()));
        n.scale = Some([s; 3]);
        let index = b.root.push(n);
        frame_children.push(index);
        Some(index)
    } else {
        None
    };

    // The camera.
    let c = scene.camera;
    let (w, h) = (f64::from(c.width), f64::from(c.height));
    let extras = serde_json::json!({
        "fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "width": c.width, "height": c.height,
        "principal_point_offset_px": [c.cx - w / 2.0, c.cy - h / 2.0],
        "frame": "OpenCV camera frame below camera_frame: +x right, +y down, +z forward",
    });
    let camera = b.root.push(json::Camera {
        name: Some("photo".into()),
        orthographic: None,
        perspective: Some(json::camera::Perspective {
            aspect_ratio: Some((w / h) as f32),
            yfov: (2.0 * (h / (2.0 * c.fy)).atan()) as f32,
            zfar: Some(1000.0),
            znear: 0.01,
            extensions: None,
            extras: None,
        }),
        type_: Checked::Valid(json::camera::Type::Perspective),
        extensions: None,
        extras: serde_json::value::to_raw_value(&extras).ok(),
    });
    let mut camera_node = node("photo_camera");
    camera_node.camera = Some(camera);
    camera_node.rotation = Some(json::scene::UnitQuaternion(CAMERA_FRAME_ROTATION));
    frame_children.push(b.root.push(camera_node));

    // The photo plane.
    if let Some(photo) = scene.photo {
        let far = frames
            .iter()
            .flat_map(|s| {
                let body = model.pose_mesh(&s.pose);
                let object = scene.object_mesh.zip(s.camera_from_object).map(|(m, a)| {
                    let a = DAffine3 { matrix3: a.matrix3, translation: a.translation };
                    m.positions.iter().map(|p| a.transform_point3(p.as_dvec3()).z as f32).fold(0.0, f32::max)
                });
                [body.positions.iter().map(|p| p.z).fold(0.0, f32::max), object.unwrap_or(0.0)]
            })
            .fold(0.0, f32::max);
        if let Some(index) = photo_plane(&mut b, photo, &c, PHOTO_DEPTH_FACTOR * far.max(0.1))? {
            frame_children.push(index);
        }
    }
    b.root.nodes[0].children = Some(frame_children);

    // The skinned body.
    let body_material = b.material("body", [0.8, 0.62, 0.52, 1.0]);
    let positions = b.vec3s(&rest_mesh.positions, ViewKind::Vertices, true);
    let normals = b.vec3s(&unit_normals(&rest_mesh), ViewKind::Vertices, false);
    let (joints, weights) = skin_attributes(model);
    let joints = b.accessor(
        bytemuck::cast_slice(&joints),
        ViewKind::Vertices,
        joints.len(),
        ComponentType::U16,
        Type::Vec4,
        None,
    );
    let weights = b.accessor(
        bytemuck::cast_slice(&weights),
        ViewKind::Vertices,
        weights.len(),
        ComponentType::F32,
        Type::Vec4,
        None,
    );
    let indices = b.indices(&rest_mesh.triangles);
    // Pose correctives: one morph target per frame.
    let targets = model.pose_blend.as_ref().map(|_| {
        frames
            .iter()
            .map(|s| {
                let skel = model.forward(&BodyPose { betas: first.pose.betas.clone(), ..s.pose.clone() });
                let delta: Vec<Vec3> = (0..model.num_vertices())
                    .map(|v| model.corrected_rest_vertex(&skel, v) - rest_mesh.positions[v])
                    .collect();
                json::mesh::MorphTarget {
                    positions: Some(b.vec3s(&delta, ViewKind::Vertices, true)),
                    normals: None,
                    tangents: None,
                }
            })
            .collect::<Vec<_>>()
    });
    let num_targets = targets.as_ref().map_or(0, Vec::len);
    let mut body_mesh = triangle_mesh(
        "body",
        vec![
            (json::mesh::Semantic::Positions, positions),
            (json::mesh::Semantic::Normals, normals),
            (json::mesh::Semantic::Joints(0), joints),
            (json::mesh::Semantic::Weights(0), weights),
        ],
        indices,
        body_material,
        targets,
    );
    body_mesh.weights = (num_targets > 0).then(|| one_hot(num_targets, 0));
    let body_mesh = b.root.push(body_mesh);
    let ibm: Vec<[f32; 16]> =
        rest_joints.iter().map(|j| Mat4::from_translation(-*j).to_cols_array()).collect();
    let ibm =
        b.accessor(bytemuck::cast_slice(&ibm), ViewKind::Other, nj, ComponentType::F32, Type::Mat4, None);
    let roots: Vec<usize> = (0..nj).filter(|j| model.parents[*j].is_none()).collect();
    let skin = b.root.push(json::Skin {
        extensions: None,
        extras: None,
        inverse_bind_matrices: Some(ibm),
        joints: (0..nj).map(|j| json::Index::new(JOINT_NODES_START + j as u32)).collect(),
        name: Some("body".into()),
        skeleton: match roots.as_slice() {
            [root] => Some(json::Index::new(JOINT_NODES_START + *root as u32)),
            _ => Some(json::Index::new(0)),
        },
    });
    let mut body_node = node("body");
    body_node.mesh = Some(body_mesh);
    body_node.skin = Some(skin);
    let body_node = b.root.push(body_node);

    // The animation.
    if frames.len() > 1 {
        animate(&mut b, model, &rest_joints, &frames, object_node, (num_targets > 0).then_some(body_node));
    }

    let scene_index = b.root.push(json::Scene {
        extensions: None,
        extras: None,
        name: Some("grasphoi result".into()),
        nodes: vec![json::Index::new(0), body_node],
    });
    b.root.scene = Some(scene_index);
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    b.root.buffers.push(json::Buffer {
        byte_length: USize64(b.bin.len() as u64),
        name: None,
        uri: None,
        extensions: None,
        extras: None,
    });
    let text = b.root.to_vec().map_err(|e| GltfSceneError::Encode(e.to_string()))?;
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: text.into(),
        bin: Some(b.bin.into()),
    };
    glb.to_vec().map_err(|e| GltfSceneError::Encode(e.to_string()))
}

fn one_hot(n: usize, k: usize) -> Vec<f32> {
    (0..n).map(|i| if i == k { 1.0 } else { 0.0 }).collect()
}

/// `JOINTS_0` and `WEIGHTS_0` of every vertex: the model's influences, unused slots on joint 0,
/// the weights renormalised in f32 with the largest taking the rounding.
fn skin_attributes(model: &BodyModel) -> (Vec<[u16; 4]>, Vec<[f32; 4]>) {
    model
        .weights
        .iter()
        .map(|inf| {
            let mut joints = [0u16; 4];
            let mut weights = [0f32; 4];
            let sum: f64 = inf.weights.iter().filter(|w| **w > 0.0).map(|w| f64::from(*w)).sum();
            for k in 0..4 {
                if inf.weights[k] > 0.0 && sum > 0.0 {
                    joints[k] = inf.joints[k];
                    weights[k] = (f64::from(inf.weights[k]) / sum) as f32;
                }
            }
            if let Some(big) = (0..4).max_by(|a, b| weights[*a].total_cmp(&weights[*b])) {
                let others: f32 = (0..4).filter(|k| *k != big).map(|k| weights[k]).sum();
                weights[big] = 1.0 - others;
            }
            (joints, weights)
        })
        .unzip()
}

/// The keyframes' channels (module docs).
fn animate(
    b: &mut Builder,
    model: &BodyModel,
    rest_joints: &[Vec3],
    frames: &[&ResultState],
    object_node: Option<json::Index<json::Node>>,
    morph_node: Option<json::Index<json::Node>>,
) {
    use json::animation::{Channel, Interpolation, Property, Sampler, Target};
    let times: Vec<f32> = (0..frames.len()).map(|k| k as f32 * FRAME_SECONDS).collect();
    let input = b.scalars(&times, true);
    let mut channels = Vec::new();
    let mut samplers = Vec::new();
    let mut add = |node: json::Index<json::Node>, path: Property, output| {
        let sampler = json::Index::new(samplers.len() as u32);
        samplers.push(Sampler {
            extensions: None,
            extras: None,
            input,
            interpolation: Checked::Valid(Interpolation::Step),
            output,
        });
        channels.push(Channel {
            sampler,
            target: Target { extensions: None, extras: None, node, path: Checked::Valid(path) },
            extensions: None,
            extras: None,
        });
    };
    for j in 0..model.num_joints() {
        let trs: Vec<(Vec3, Quat)> =
            frames.iter().map(|s| joint_trs(model, rest_joints, &s.pose, j)).collect();
        let node = json::Index::new(JOINT_NODES_START + j as u32);
        let rotations: Vec<[f32; 4]> = trs.iter().map(|(_, r)| r.to_array()).collect();
        if rotations.iter().any(|r| *r != rotations[0]) {
            let output = b.vec4s(&rotations);
            add(node, Property::Rotation, output);
        }
        let translations: Vec<Vec3> = trs.iter().map(|(t, _)| *t).collect();
        if translations.iter().any(|t| *t != translations[0]) {
            let output = b.vec3s(&translations, ViewKind::Other, false);
            add(node, Property::Translation, output);
        }
    }
    if let Some(node) = object_node {
        let fallback = frames.iter().find_map(|s| object_trs(s)).unwrap_or((Vec3::ZERO, Quat::IDENTITY, 1.0));
        let trs: Vec<(Vec3, Quat, f32)> = frames.iter().map(|s| object_trs(s).unwrap_or(fallback)).collect();
        let t: Vec<Vec3> = trs.iter().map(|x| x.0).collect();
        let r: Vec<[f32; 4]> = trs.iter().map(|x| x.1.to_array()).collect();
        let s: Vec<Vec3> = trs.iter().map(|x| Vec3::splat(x.2)).collect();
        let output = b.vec3s(&t, ViewKind::Other, false);
        add(node, Property::Translation, output);
        let output = b.vec4s(&r);
        add(node, Property::Rotation, output);
        let output = b.vec3s(&s, ViewKind::Other, false);
        add(node, Property::Scale, output);
    }
    if let Some(node) = morph_node {
        let n = frames.len();
        let w: Vec<f32> = (0..n).flat_map(|k| one_hot(n, k)).collect();
        let output = b.scalars(&w, false);
        add(node, Property::MorphTargetWeights, output);
    }
    if !channels.is_empty() {
        b.root.push(json::Animation {
            extensions: None,
            extras: None,
            channels,
            name: Some("states".into()),
            samplers,
        });
    }
}

/// The photo as a textured quad on the camera's frustum at `depth` (camera frame).
fn photo_plane(
    b: &mut Builder,
    photo: &image::RgbImage,
    c: &CameraIntrinsics,
    depth: f32,
) -> Result<Option<json::Index<json::Node>>, GltfSceneError> {
    use json::accessor::{ComponentType, Type};
    let mut png = Vec::new();
    photo
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| GltfSceneError::Encode(e.to_string()))?;
    let (w, h) = (c.width as f32, c.height as f32);
    let corner = |u: f32, v: f32| {
        let d = f64::from(depth);
        Vec3::new(((f64::from(u) - c.cx) / c.fx * d) as f32, ((f64::from(v) - c.cy) / c.fy * d) as f32, depth)
    };
    let positions = [corner(0.0, 0.0), corner(w, 0.0), corner(w, h), corner(0.0, h)];
    // Facing the camera (−z in the camera frame).
    let normals = [Vec3::NEG_Z; 4];
    let uvs: [[f32; 2]; 4] = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    let positions = b.vec3s(&positions, ViewKind::Vertices, true);
    let normals = b.vec3s(&normals, ViewKind::Vertices, false);
    let uvs =
        b.accessor(bytemuck::cast_slice(&uvs), ViewKind::Vertices, 4, ComponentType::F32, Type::Vec2, None);
    // Counter-clockwise seen from the camera (looking down +z, y down).
    let indices = b.indices(&[[0, 3, 2], [0, 2, 1]]);
    let view = b.view(&png, ViewKind::Other);
    let image = b.root.push(json::Image {
        buffer_view: Some(view),
        mime_type: Some(json::image::MimeType("image/png".into())),
        name: Some("photo".into()),
        uri: None,
        extensions: None,
        extras: None,
    });
    let sampler = b.root.push(json::texture::Sampler {
        mag_filter: Some(Checked::Valid(json::texture::MagFilter::Linear)),
        min_filter: Some(Checked::Valid(json::texture::MinFilter::Linear)),
        wrap_s: Checked::Valid(json::texture::WrappingMode::ClampToEdge),
        wrap_t: Checked::Valid(json::texture::WrappingMode::ClampToEdge),
        ..Default::default()
    });
    let texture = b.root.push(json::Texture {
        name: None,
        sampler: Some(sampler),
        source: image,
        extensions: None,
        extras: None,
    });
    let material = b.root.push(json::Material {
        name: Some("photo".into()),
        double_sided: true,
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor([0.0, 0.0, 0.0, 1.0]),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(1.0),
            ..Default::default()
        },
        // The photo lights itself: emissive, black base colour.
        emissive_texture: Some(json::texture::Info {
            index: texture,
            tex_coord: 0,
            extensions: None,
            extras: None,
        }),
        emissive_factor: json::material::EmissiveFactor([1.0, 1.0, 1.0]),
        ..Default::default()
    });
    let mesh = b.root.push(triangle_mesh(
        "photo",
        vec![
            (json::mesh::Semantic::Positions, positions),
            (json::mesh::Semantic::Normals, normals),
            (json::mesh::Semantic::TexCoords(0), uvs),
        ],
        indices,
        material,
        None,
    ));
    let mut n = node("photo");
    n.mesh = Some(mesh);
    Ok(Some(b.root.push(n)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skin_weights_sum_to_one_and_unused_slots_name_joint_zero() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let (joints, weights) = skin_attributes(&model);
        assert_eq!(joints.len(), model.num_vertices());
        for (v, (j, w)) in joints.iter().zip(&weights).enumerate() {
            let sum: f32 = w.iter().sum();
            assert!((sum - 1.0).abs() <= 2.0 * f32::EPSILON, "vertex {v}: {sum}");
            for k in 0..4 {
                if w[k] == 0.0 {
                    assert_eq!(j[k], 0, "vertex {v} slot {k}");
                } else {
                    assert_eq!(j[k], model.weights[v].joints[k]);
                }
            }
        }
    }

    #[test]
    fn the_camera_frame_turns_y_down_z_forward_into_y_up() {
        let c = gltf_from_camera();
        // Up in the photo (−y) is up in glTF (+Y); the camera's view (+z) is glTF's −Z.
        assert!(c.transform_point3(Vec3::NEG_Y).abs_diff_eq(Vec3::Y, 1e-6));
        assert!(c.transform_point3(Vec3::Z).abs_diff_eq(Vec3::NEG_Z, 1e-6));
        assert!(c.transform_point3(Vec3::X).abs_diff_eq(Vec3::X, 1e-6));
        assert_eq!(Keyframes::from_name("refined"), Some(Keyframes::Last));
        assert_eq!(Keyframes::from_name("all"), Some(Keyframes::All));
        assert_eq!(Keyframes::from_name("frame2"), None);
    }
}
