//! The synthetic scene generator: the built-in body holding an object in front of a pinhole
//! camera, its grasp closed on the surface, rendered, with ground truth and upstream-like
//! estimates carrying seeded, documented errors ([`super::noise`]).
//!
//! Frames: the body is posed in its own model frame (Y up, facing +Z, pelvis unrotated), then the
//! whole scene is carried into the OpenCV camera frame by the pelvis rotation (π about x: up
//! becomes −y, the body faces the camera) and a translation, exactly as the SMPL-H parameters
//! `global_orient` and `transl` written to the bundle describe.

use std::path::PathBuf;

use glam::{Affine3A, Quat, Vec2, Vec3};

use super::grasp::{self, ReachTarget};
use super::noise::{NoiseLevels, NoisePreset, random_direction, random_rotation};
use super::raster::{self, RasterMesh, RasterScene, Shading};
use crate::body::{BodyError, BodyModel, BodyPose, Joint, Side, so3};
use crate::camera::CameraIntrinsics;
use crate::geometry::{LoadError, LoadOptions, MeshError, MeshSdf, TriMesh, load_mesh, load_mesh_bytes};
use crate::io::manifest::HandSide;
use crate::math::Rng;
use crate::metrics::{ContactMetrics, SignedDistanceToMesh, contact_metrics, intersection_volume_cm3};
use crate::raster::{DepthMap, Mask};

/// An object that ships with the tool.
#[derive(Clone, Copy, Debug)]
pub struct BuiltinObject {
    /// The name `--object` takes.
    pub name: &'static str,
    /// Path inside `assets/`, for messages.
    pub asset: &'static str,
    pub bytes: &'static [u8],
    /// Applied to the asset to get metres (the football mesh is 1 m across).
    pub scale: f32,
    /// Albedo of the rendering, RGB in [0, 1].
    pub colour: [f32; 3],
    /// The object's own up axis when its longest axis is not the one to hold along (a mug's
    /// handle makes it longest across).
    pub up_axis: Option<Vec3>,
}

macro_rules! builtin {
    ($name:literal, $asset:literal, $scale:expr, $colour:expr) => {
        builtin!($name, $asset, $scale, $colour, None)
    };
    ($name:literal, $asset:literal, $scale:expr, $colour:expr, $up:expr) => {
        BuiltinObject {
            name: $name,
            asset: $asset,
            bytes: include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/", $asset)),
            scale: $scale,
            colour: $colour,
            up_axis: $up,
        }
    };
}

/// The everyday objects of `assets/`, each with its licence beside it there.
pub const BUILTIN_OBJECTS: [BuiltinObject; 8] = [
    builtin!("can", "robosuite_objects/can.obj", 1.0, [0.75, 0.12, 0.12]),
    builtin!("mug", "pybullet_objects/mug_capped.obj", 1.0, [0.85, 0.85, 0.8], Some(Vec3::Z)),
    builtin!("lemon", "robosuite_objects/lemon.obj", 1.0, [0.95, 0.85, 0.2]),
    builtin!("milk", "robosuite_objects/milk.obj", 1.0, [0.9, 0.92, 0.95]),
    builtin!("gelatin_box", "ycb_gelatin_box/009_gelatin_box.obj", 1.0, [0.8, 0.2, 0.3]),
    builtin!("domino", "pybullet_objects/domino.obj", 1.0, [0.95, 0.95, 0.9]),
    builtin!("ball", "pybullet_objects/soccerball.obj", 0.09, [0.9, 0.9, 0.9]),
    builtin!("bread", "robosuite_objects/bread.obj", 1.0, [0.8, 0.55, 0.3]),
];

/// Which hands hold the object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum HandsChoice {
    Right,
    Left,
    Both,
}

/// What to generate.
#[derive(Clone, Debug)]
pub struct SynthOptions {
    /// A built-in object name or a mesh path.
    pub object: String,
    pub seed: u64,
    pub hands: HandsChoice,
    pub noise: NoisePreset,
    /// Give the bundle an initial object pose (FoundationPose-like, with the preset's error).
    pub pose_init: bool,
    /// Give the bundle an amodal mask S_a (what an inpainter returns, with the preset's error);
    /// without it the pipeline falls back to S_vis.
    pub amodal: bool,
}

impl Default for SynthOptions {
    fn default() -> Self {
        Self {
            object: "can".into(),
            seed: 1,
            hands: HandsChoice::Right,
            noise: NoisePreset::Paper,
            pose_init: true,
            amodal: true,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("unknown object {name:?}: use one of {} or a path to a .glb/.gltf/.obj mesh", builtin_names())]
    UnknownObject { name: String },
    #[error(transparent)]
    Load(#[from] LoadError),
    #[error(transparent)]
    Body(#[from] BodyError),
    #[error("invalid object mesh: {0}")]
    Mesh(#[from] MeshError),
    #[error("cannot score the true grasp: {0}")]
    Metrics(#[from] crate::metrics::MetricsError),
    #[error("cannot write the bundle to {path}: {message}")]
    Write { path: PathBuf, message: String },
    /// The finished bundle failed the writer's check (nothing was left behind).
    #[error("the bundle for {path} was rejected: {reason}")]
    Rejected { path: PathBuf, reason: String },
}

/// The seed of the `attempt`-th placement tried for `seed` (attempt 0 is `seed` itself): the
/// `attempt`-th output of a SplitMix64 stream seeded with it, so a retry is as reproducible as
/// the first try (`--seed` with the seed it reports gives the same scene).
pub fn retry_seed(seed: u64, attempt: u32) -> u64 {
    let mut rng = Rng::new(seed);
    (0..attempt).fold(seed, |_, _| rng.next_u64())
}

fn builtin_names() -> String {
    BUILTIN_OBJECTS.iter().map(|o| o.name).collect::<Vec<_>>().join(", ")
}

/// The camera of every synthetic scene: 640 × 480, f = 700 px (a 38° vertical field of view).
pub const CAMERA: CameraIntrinsics =
    CameraIntrinsics { fx: 700.0, fy: 700.0, cx: 320.0, cy: 240.0, width: 640, height: 480 };

/// Raster labels.
pub const ID_BODY: u16 = 1;
pub const ID_OBJECT: u16 = 2;
pub const ID_HAND_RIGHT: u16 = 3;
pub const ID_HAND_LEFT: u16 = 4;

pub fn hand_id(side: Side) -> u16 {
    match side {
        Side::Right => ID_HAND_RIGHT,
        Side::Left => ID_HAND_LEFT,
    }
}

pub fn hand_side(side: Side) -> HandSide {
    match side {
        Side::Right => HandSide::Right,
        Side::Left => HandSide::Left,
    }
}

/// One generated hand: ground truth and the upstream-like estimate.
#[derive(Clone, Debug)]
pub struct SynthHand {
    pub side: Side,
    /// Hand-region mesh of the true grasp, camera frame.
    pub region_mesh: TriMesh,
    /// Metrics of the true grasp against the true object.
    pub contact: ContactMetrics,
    pub iv_cm3: f64,
    /// MANO parameters of the true hand (global orientation in the camera frame).
    pub true_global_orient: Vec3,
    pub true_hand_pose: [Vec3; 15],
    /// The estimate (noisy).
    pub est_global_orient: Vec3,
    pub est_hand_pose: [Vec3; 15],
    /// 21 OpenPose keypoints: true projections and the noisy estimate (px).
    pub true_keypoints: [Vec2; 21],
    pub est_keypoints: [Vec2; 21],
    /// `[x0, y0, x1, y1]` of the projected hand region, px.
    pub bbox: [f64; 4],
    /// Visible pixels of this hand.
    pub mask: Mask,
}

/// A generated scene, everything in the camera frame.
#[derive(Clone, Debug)]
pub struct SynthScene {
    pub options: SynthOptions,
    pub camera: CameraIntrinsics,
    pub object_name: String,
    pub image: image::RgbImage,
    /// S_vis: visible object pixels (occlusion by the hands and body included).
    pub object_mask: Mask,
    /// The object's full silhouette, unoccluded (amodal ground truth).
    pub object_amodal_mask: Mask,
    /// The amodal mask estimate the bundle carries (see [`SynthOptions::amodal`]).
    pub object_amodal_estimate: Option<Mask>,
    pub object_box: [f64; 4],
    /// True metric depth (camera z), 0 where nothing was drawn.
    pub depth_true: DepthMap,
    /// The estimate: noise and a global bias.
    pub depth_estimate: DepthMap,
    pub depth_bias: f64,
    /// The true object mesh in its own (centred) frame, metres.
    pub object_model: TriMesh,
    /// `camera_from_object` of the true placement (rotation and translation).
    pub object_rotation: Quat,
    pub object_translation: Vec3,
    /// The object in camera space.
    pub object_camera: TriMesh,
    /// The estimate: the object mesh in its own frame at the wrong scale (factor below).
    pub object_estimate: TriMesh,
    pub object_scale_factor: f64,
    /// The estimated initial pose (maps `object_estimate` into the camera, up to its scale).
    pub pose_init: Option<(Quat, Vec3)>,
    /// True body pose (camera frame via the pelvis rotation and translation).
    pub body_pose: BodyPose,
    /// The body estimate: neutral fingers, noisy arms.
    pub body_estimate: BodyPose,
    pub body_mesh: TriMesh,
    pub hands: Vec<SynthHand>,
}

fn load_object(name_or_path: &str) -> Result<(String, TriMesh, [f32; 3], Option<Vec3>), SynthError> {
    if let Some(b) = BUILTIN_OBJECTS.iter().find(|o| o.name == name_or_path) {
        let mesh = load_mesh_bytes(b.bytes, &PathBuf::from("assets").join(b.asset), LoadOptions::default())?;
        let mesh = mesh.transformed(&Affine3A::from_scale(Vec3::splat(b.scale)));
        return Ok((b.name.to_owned(), mesh, b.colour, b.up_axis));
    }
    let path = PathBuf::from(name_or_path);
    let has_mesh_ext = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "obj" | "glb" | "gltf"));
    if !has_mesh_ext && !path.exists() {
        return Err(SynthError::UnknownObject { name: name_or_path.to_owned() });
    }
    let mesh = load_mesh(&path, LoadOptions::default())?;
    let name = path.file_stem().map_or_else(|| "object".to_owned(), |s| s.to_string_lossy().into_owned());
    Ok((name, mesh, [0.3, 0.55, 0.8], None))
}

/// The reach target of one hand holding an object in front of the torso, in the model frame
/// (person's right at −x, up +y, front +z), jittered by the seed.
fn reach_target(side: Side, rng: &mut Rng) -> ReachTarget {
    let mirror = match side {
        Side::Right => 1.0,
        Side::Left => -1.0,
    };
    let jitter = Vec3::new(
        rng.uniform(-0.02, 0.02) as f32,
        rng.uniform(-0.03, 0.03) as f32,
        rng.uniform(-0.02, 0.02) as f32,
    );
    let fingers = Vec3::new(mirror * 0.15, -0.15, 1.0).normalize();
    let tilt = Quat::from_axis_angle(Vec3::Y, rng.uniform(-0.15, 0.15) as f32);
    ReachTarget {
        wrist: Vec3::new(-mirror * 0.17, 0.17, 0.30) + jitter,
        fingers: tilt * fingers,
        thumb_side: Vec3::Y,
    }
}

/// The body mesh split into its hand regions and the rest, for per-hand labels.
fn split_body(body: &TriMesh, regions: &[(Side, Vec<u32>)]) -> Vec<(u16, TriMesh)> {
    let mut label = vec![ID_BODY; body.num_vertices()];
    for (side, region) in regions {
        for &v in region {
            label[v as usize] = hand_id(*side);
        }
    }
    let mut parts: Vec<(u16, TriMesh)> = Vec::new();
    for id in [ID_BODY, ID_HAND_RIGHT, ID_HAND_LEFT] {
        let triangles: Vec<[u32; 3]> = body
            .triangles
            .iter()
            .copied()
            // A face belongs to a hand when its first corner does: hand and arm meet without gaps.
            .filter(|t| label[t[0] as usize] == id)
            .collect();
        if !triangles.is_empty() {
            parts.push((id, TriMesh { positions: body.positions.clone(), triangles }));
        }
    }
    parts
}

fn mask_box(mask: &Mask) -> [f64; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for (k, &on) in mask.data.iter().enumerate() {
        if on {
            let (x, y) = (k as u32 % mask.width, k as u32 / mask.width);
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
    }
    if x0 == u32::MAX { [0.0; 4] } else { [f64::from(x0), f64::from(y0), f64::from(x1), f64::from(y1)] }
}

/// Generates a scene with `model` (the built-in body: [`BodyModel::builtin_makehuman`]).
/// Deterministic for the same options.
pub fn generate(model: &BodyModel, options: &SynthOptions) -> Result<SynthScene, SynthError> {
    let mut rng = Rng::new(options.seed);
    let levels: NoiseLevels = options.noise.levels();
    let (object_name, raw_object, colour, up_axis) = load_object(&options.object)?;
    raw_object.sanity_check()?;
    let centre = raw_object.aabb().map_or(Vec3::ZERO, |b| b.center());
    let object_model = raw_object.translated(-centre);

    // Pose the arm(s) and seat the object in the model frame.
    let sides: Vec<Side> = match options.hands {
        HandsChoice::Right => vec![Side::Right],
        HandsChoice::Left => vec![Side::Left],
        HandsChoice::Both => vec![Side::Right, Side::Left],
    };
    let mut pose = BodyPose::rest(model);
    // A free arm hangs relaxed at the side instead of the rest pose's A-pose.
    for free in [Side::Right, Side::Left].into_iter().filter(|s| !sides.contains(s)) {
        let x = match free {
            Side::Right => -0.24,
            Side::Left => 0.24,
        };
        let hang =
            ReachTarget { wrist: Vec3::new(x, -0.02, 0.06), fingers: Vec3::NEG_Y, thumb_side: Vec3::Z };
        grasp::reach(model, &mut pose, free, &hang);
    }
    let mut first = reach_target(sides[0], &mut rng);
    grasp::reach(model, &mut pose, sides[0], &first);
    let (mut object_body, mut rotation, mut translation) =
        grasp::seat_object(model, &pose, sides[0], &object_model, up_axis)?;
    if sides.len() == 2 {
        // Held by both hands: move the first hand until the object sits on the body's midline.
        for _ in 0..3 {
            let c = object_body.aabb().map_or(Vec3::ZERO, |b| b.center());
            first.wrist.x -= c.x;
            grasp::reach(model, &mut pose, sides[0], &first);
            (object_body, rotation, translation) =
                grasp::seat_object(model, &pose, sides[0], &object_model, up_axis)?;
        }
    }
    // A seeded roll about the object's long axis (the thumb side), within ±20°.
    let palm = grasp::palm_frame(model, &model.forward(&pose), sides[0]);
    let roll = Quat::from_axis_angle(palm.thumb_side, rng.uniform(-0.35, 0.35) as f32);
    let pivot = object_body.aabb().map_or(Vec3::ZERO, |b| b.center());
    let rolled =
        Affine3A::from_translation(pivot) * Affine3A::from_quat(roll) * Affine3A::from_translation(-pivot);
    if grasp_clear(model, &pose, sides[0], &object_body.transformed(&rolled))? {
        object_body = object_body.transformed(&rolled);
        rotation = roll * rotation;
        translation = rolled.transform_point3(translation);
    }
    if let Some(&second) = sides.get(1) {
        reach_second_hand(model, &mut pose, second, &first, &object_body)?;
    }
    let sdf = MeshSdf::new(&object_body)?;
    for &side in &sides {
        grasp::close_fingers(model, &mut pose, side, &sdf);
    }

    // Carry everything into the camera frame.
    let pelvis = model.rest_joints[model.joint(Joint::Pelvis)];
    let flip = Quat::from_rotation_x(std::f32::consts::PI);
    let anchor = Vec3::new(-0.08, 0.15, 0.25); // between hand and torso, model frame
    let anchor_in_camera = Vec3::new(
        rng.uniform(-0.08, 0.08) as f32,
        rng.uniform(-0.02, 0.06) as f32,
        rng.uniform(1.6, 2.0) as f32,
    );
    let transl = anchor_in_camera - pelvis - flip * (anchor - pelvis);
    let camera_from_model = Affine3A::from_translation(transl + pelvis)
        * Affine3A::from_quat(flip)
        * Affine3A::from_translation(-pelvis);
    pose.set(model, Joint::Pelvis, so3::log(glam::Mat3::from_quat(flip)));
    pose.translation = transl;
    let skel = model.forward(&pose);
    let body_mesh = model.posed_mesh(&skel);
    let object_camera = object_body.transformed(&camera_from_model);
    let object_rotation = (flip * rotation).normalize();
    let object_translation = camera_from_model.transform_point3(translation);

    // Render.
    let regions: Vec<(Side, Vec<u32>)> = sides.iter().map(|&s| (s, model.hand_region(s))).collect();
    let mut scene = RasterScene::new(CAMERA);
    let skin = Vec3::new(0.86, 0.66, 0.55);
    for (id, part) in split_body(&body_mesh, &regions) {
        scene.push(RasterMesh::uniform(part, skin, id));
    }
    scene.push(RasterMesh::uniform(object_camera.clone(), Vec3::from_array(colour), ID_OBJECT));
    let output = raster::rasterize(&scene);
    let shading = Shading {
        background: raster::Background { seed: options.seed, ..Default::default() },
        ..Default::default()
    };
    let image = raster::shade(&output, &shading);
    let object_mask = raster::mask_of(&output, ID_OBJECT);
    let object_amodal_mask = raster::full_mask(&scene, ID_OBJECT);
    let object_box = mask_box(&object_amodal_mask);
    let depth_true = raster::depth_map(&output);

    // Estimates.
    let depth_bias = rng.uniform(-levels.depth_bias, levels.depth_bias);
    let depth_estimate = DepthMap {
        values_m: depth_true
            .values_m
            .iter()
            .map(|&d| {
                if d > 0.0 {
                    (f64::from(d) * (1.0 + depth_bias) * (1.0 + levels.depth_pixel_sigma * rng.normal()))
                        as f32
                } else {
                    0.0
                }
            })
            .collect(),
        ..depth_true.clone()
    };
    let object_scale_factor = rng.uniform(levels.scale_lo, levels.scale_hi);
    let object_estimate =
        object_model.transformed(&Affine3A::from_scale(Vec3::splat(object_scale_factor as f32)));
    let pose_init = options.pose_init.then(|| {
        let r = random_rotation(&mut rng, levels.pose_rotation_deg) * object_rotation;
        let t = object_translation + levels.pose_translation_m as f32 * random_direction(&mut rng);
        (r.normalize(), t)
    });

    let mut body_estimate = pose.clone();
    let arm_noise = |rng: &mut Rng, theta: Vec3| {
        so3::log(
            glam::Mat3::from_quat(random_rotation(rng, levels.arm_noise_deg))
                * glam::Mat3::from(so3::exp(theta)),
        )
    };
    for side in [Side::Left, Side::Right] {
        for j in Joint::hand(side) {
            body_estimate.set(model, j, Vec3::ZERO);
        }
    }
    for &side in &sides {
        for j in [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)] {
            let noisy = arm_noise(&mut rng, body_estimate.get(model, j));
            body_estimate.set(model, j, noisy);
        }
    }

    let mut hands = Vec::new();
    for (side, region) in &regions {
        let side = *side;
        let region_mesh = body_mesh.submesh(region);
        let true_sdf = SignedDistanceToMesh::new(&object_camera)?;
        let contact = contact_metrics(&region_mesh.positions, &true_sdf);
        let iv_cm3 =
            intersection_volume_cm3(&region_mesh, &object_camera, crate::metrics::volume::VOXEL_PITCH_M)?;
        let true_global_orient = model.mano_global_orient(&skel, side);
        let true_hand_pose = model.mano_hand_pose(&pose, side);
        let est_global_orient = arm_noise(&mut rng, true_global_orient);
        let est_hand_pose = true_hand_pose.map(|theta| {
            let opened = (1.0 - levels.finger_open_blend as f32) * theta;
            so3::log(
                glam::Mat3::from_quat(random_rotation(&mut rng, levels.finger_noise_deg))
                    * glam::Mat3::from(so3::exp(opened)),
            )
        });
        let kp3 = model.hand_keypoints(&skel, side);
        let true_keypoints = kp3.map(|p| CAMERA.project(p).unwrap_or(Vec2::NAN));
        let est_keypoints = true_keypoints.map(|k| {
            k + levels.keypoint_sigma_px as f32 * Vec2::new(rng.normal() as f32, rng.normal() as f32)
        });
        let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
        for &p in &region_mesh.positions {
            let Some(q) = CAMERA.project(p) else { continue };
            (lo, hi) = (lo.min(q), hi.max(q));
        }
        let pad = 0.05 * (hi - lo);
        let bbox = [
            f64::from(lo.x - pad.x),
            f64::from(lo.y - pad.y),
            f64::from(hi.x + pad.x),
            f64::from(hi.y + pad.y),
        ];
        hands.push(SynthHand {
            side,
            mask: raster::mask_of(&output, hand_id(side)),
            region_mesh,
            contact,
            iv_cm3,
            true_global_orient,
            true_hand_pose,
            est_global_orient,
            est_hand_pose,
            true_keypoints,
            est_keypoints,
            bbox,
        });
    }

    // Drawn from its own stream, so the other errors of a seed do not depend on this option.
    let object_amodal_estimate = options.amodal.then(|| {
        let px = levels.amodal_boundary_px as f32;
        let mut coin = Rng::new(options.seed ^ 0x00A3_0DA1_u64);
        match px {
            0.0 => object_amodal_mask.clone(),
            _ if coin.uniform(0.0, 1.0) < 0.5 => object_amodal_mask.dilated(px),
            _ => eroded(&object_amodal_mask, px),
        }
    });

    Ok(SynthScene {
        options: options.clone(),
        camera: CAMERA,
        object_name,
        image,
        object_mask,
        object_amodal_mask,
        object_amodal_estimate,
        object_box,
        depth_true,
        depth_estimate,
        depth_bias,
        object_model,
        object_rotation,
        object_translation,
        object_camera,
        object_estimate,
        object_scale_factor,
        pose_init,
        body_pose: pose,
        body_estimate,
        body_mesh,
        hands,
    })
}

/// `mask` shrunk by `radius` pixels: the complement of the dilated complement.
fn eroded(mask: &Mask, radius: f32) -> Mask {
    let inverse = Mask { data: mask.data.iter().map(|b| !b).collect(), ..mask.clone() };
    let grown = inverse.dilated(radius);
    Mask { data: grown.data.iter().map(|b| !b).collect(), ..mask.clone() }
}

/// True when no hand vertex of `side` is deeper than the grasp's limit in `object`.
fn grasp_clear(model: &BodyModel, pose: &BodyPose, side: Side, object: &TriMesh) -> Result<bool, MeshError> {
    let sdf = MeshSdf::new(object)?;
    let mut hand = Vec::new();
    model.posed_vertices_of(&model.forward(pose), &model.hand_region(side), &mut hand);
    Ok(hand.iter().all(|&v| sdf.signed_distance(v) > -grasp::MAX_DEPTH_M))
}

/// Brings the second hand to the other side of the object: the first hand's target mirrored
/// about the object's centre plane, then slid along the palm normal until the palm just clears
/// the surface.
fn reach_second_hand(
    model: &BodyModel,
    pose: &mut BodyPose,
    side: Side,
    first: &ReachTarget,
    object: &TriMesh,
) -> Result<(), MeshError> {
    let c = object.aabb().map_or(Vec3::ZERO, |b| b.center());
    let mirror = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
    let base = ReachTarget {
        wrist: Vec3::new(2.0 * c.x - first.wrist.x, first.wrist.y, first.wrist.z),
        fingers: mirror(first.fingers),
        thumb_side: first.thumb_side,
    };
    let sdf = MeshSdf::new(object)?;
    let region = model.hand_region(side);
    let mut points = Vec::new();
    let mut clearance = |s: f32, pose: &mut BodyPose| {
        let mut t = base;
        // The left palm faces −x, the right +x: slide toward the object as s grows.
        let toward = if c.x > base.wrist.x { Vec3::X } else { Vec3::NEG_X };
        t.wrist += s * toward;
        grasp::reach(model, pose, side, &t);
        model.posed_vertices_of(&model.forward(pose), &region, &mut points);
        points.iter().map(|&v| sdf.signed_distance(v)).fold(f32::INFINITY, f32::min)
    };
    let (mut lo, mut hi) = (-0.1_f32, 0.1_f32);
    for _ in 0..20 {
        let mid = 0.5 * (lo + hi);
        if clearance(mid, pose) >= 0.0005 { lo = mid } else { hi = mid }
    }
    clearance(lo, pose);
    Ok(())
}
