//! Pipeline state → what to draw: the scene after any stage as CPU meshes in the camera frame
//! ([`StageState`]), the penetration heatmap over it ([`Heat`]), the camera of the image and
//! orbit views ([`view_camera`]) and the whole frame as plain draw data ([`scene_draw`]) for
//! [`crate::render`]. Shared by `grasphoi render` and the editor.
//!
//! The world of every draw is the bundle's camera frame (OpenCV: +x right, +y down, +z forward,
//! metres), so the image view's camera is the bundle camera itself (`camera_from_world` the
//! identity) and everything drawn through it lands on the photo's pixels. An orbit camera looks
//! at the same world; [`default_orbit`] gives one with the camera frame's up (−y) and the eye on
//! the camera's side of the scene.
//!
//! ```text
//! SceneBundle + BodyModel + PipelineRun ─stage_state(S)─► StageState ─penetration_heat─► Heat
//! StageState + Layers + ViewKind (+ Heat, selected pair) ─scene_draw─► render::SceneDraw
//! StageState + ViewKind + size ─view_camera─► render::Camera ─► render_scene_to_image / editor
//! ```

use glam::{Affine3A, Vec2, Vec3};

use crate::body::{BodyModel, Side};
use crate::geometry::{Aabb, TriMesh};
use crate::io::SceneBundle;
use crate::metrics::SignedDistanceToMesh;
use crate::pipeline::StageId;
use crate::pipeline::run::{PipelineRun, bundle_body_pose};
use crate::raster::Mask;
use crate::render::{
    Camera, CpuMesh, DEFAULT_CLEAR_COLOUR, LineDraw, Orbit, PointDraw, Rgba8, SceneDraw, SceneMesh,
};
use crate::viz::{SIGNED_DISTANCE_RANGE_MM, signed_distance_colour};

/// Body colour.
pub const SKIN_COLOUR: Rgba8 = [224, 172, 150, 255];
/// Hand-region colour: the skin, slightly darker.
pub const HAND_COLOUR: Rgba8 = [196, 138, 116, 255];
/// Object colour.
pub const OBJECT_COLOUR: Rgba8 = [90, 140, 210, 255];
/// Contact-pair lines of the right hand.
pub const PAIR_COLOUR_RIGHT: Rgba8 = [0, 230, 140, 255];
/// Contact-pair lines of the left hand.
pub const PAIR_COLOUR_LEFT: Rgba8 = [190, 120, 255, 255];
/// The selected pair: drawn over everything, thicker.
pub const SELECTED_PAIR_COLOUR: Rgba8 = [255, 225, 0, 255];
/// The bundle's (detector's) 2D hand keypoints.
pub const BUNDLE_KEYPOINT_COLOUR: Rgba8 = [60, 225, 90, 255];
/// The model's hand keypoints at the stage's pose, projected.
pub const MODEL_KEYPOINT_COLOUR: Rgba8 = [245, 60, 200, 255];
/// Mask tints over the photo, blended with [`MASK_ALPHA`].
pub const S_VIS_TINT: [u8; 3] = [40, 220, 60];
pub const S_OCC_TINT: [u8; 3] = [255, 150, 20];
pub const S_A_TINT: [u8; 3] = [50, 110, 255];
/// Opacity of the mask tints.
pub const MASK_ALPHA: f32 = 0.4;
/// Background of views without the photo.
pub const CLEAR_COLOUR: Rgba8 = DEFAULT_CLEAR_COLOUR;

/// Pixel sizes of the overlays, in pixels of the camera's image.
const PAIR_WIDTH_PX: f32 = 2.0;
/// Opacity of the faint copy of every pair line drawn over everything, so that pairs hidden
/// behind a hand or the object still show through.
const HIDDEN_PAIR_ALPHA: u8 = 80;
const SELECTED_PAIR_WIDTH_PX: f32 = 4.0;
const SELECTED_END_RADIUS_PX: f32 = 4.0;
const KEYPOINT_RADIUS_PX: f32 = 3.0;
const SKELETON_WIDTH_PX: f32 = 1.5;

/// The OpenPose hand skeleton: (parent, child) over the 21 keypoints.
pub const HAND_BONES: [(usize, usize); 20] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (0, 9),
    (9, 10),
    (10, 11),
    (11, 12),
    (0, 13),
    (13, 14),
    (14, 15),
    (15, 16),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
];

/// Which parts are drawn. Default: body, hands, object, heatmap off, pairs, keypoints on; masks
/// off; background on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Layers {
    /// The photo (image view only), with the enabled masks tinted in.
    pub background: bool,
    /// The body without its hand regions when `hands` is on, else the whole body.
    pub body: bool,
    /// The hand regions (the paper's hand vertices), slightly darker than the body.
    pub hands: bool,
    pub object: bool,
    /// Hand regions and object coloured by signed distance to each other (needs a [`Heat`]).
    pub heatmap: bool,
    /// Contact pairs as lines from hand vertex to object vertex.
    pub pairs: bool,
    /// Hand keypoints as points, image view only: the bundle's and the model's, projected.
    pub keypoints: bool,
    /// Hand skeleton lines: in the image view over both keypoint sets, in the orbit view the
    /// model's 3D hand skeleton.
    pub skeleton: bool,
    /// Visible-object mask tint (image view, with the background).
    pub s_vis: bool,
    /// Occluder-region tint (image view, with the background; after `amodal`).
    pub s_occ: bool,
    /// Amodal-mask tint (image view, with the background; after `amodal`).
    pub s_a: bool,
    /// Ghosts of the input (upstream) hands and, from `refine` on, the seated hands: translucent
    /// wireframes over the shown ones.
    pub ghost: bool,
    /// The ground truth's hands and object as translucent wireframes, when the bundle has it.
    pub truth: bool,
}

impl Default for Layers {
    fn default() -> Self {
        Self {
            background: true,
            body: true,
            hands: true,
            object: true,
            heatmap: false,
            pairs: true,
            keypoints: true,
            skeleton: false,
            s_vis: false,
            s_occ: false,
            s_a: false,
            ghost: false,
            truth: false,
        }
    }
}

impl Layers {
    /// The layer names, as `grasphoi render --layers` takes them.
    pub const NAMES: [&'static str; 13] = [
        "background",
        "body",
        "hands",
        "object",
        "heatmap",
        "pairs",
        "keypoints",
        "skeleton",
        "s_vis",
        "s_occ",
        "s_a",
        "ghost",
        "truth",
    ];

    /// Every layer off.
    pub fn none() -> Self {
        Self {
            background: false,
            body: false,
            hands: false,
            object: false,
            heatmap: false,
            pairs: false,
            keypoints: false,
            skeleton: false,
            s_vis: false,
            s_occ: false,
            s_a: false,
            ghost: false,
            truth: false,
        }
    }

    /// The switch of the layer called `name` (one of [`Self::NAMES`]).
    pub fn get_mut(&mut self, name: &str) -> Option<&mut bool> {
        Some(match name {
            "background" => &mut self.background,
            "body" => &mut self.body,
            "hands" => &mut self.hands,
            "object" => &mut self.object,
            "heatmap" => &mut self.heatmap,
            "pairs" => &mut self.pairs,
            "keypoints" => &mut self.keypoints,
            "skeleton" => &mut self.skeleton,
            "s_vis" => &mut self.s_vis,
            "s_occ" => &mut self.s_occ,
            "s_a" => &mut self.s_a,
            "ghost" => &mut self.ghost,
            "truth" => &mut self.truth,
            _ => return None,
        })
    }
}

/// One contact pair at a stage: a hand vertex and its object vertex, camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairLine {
    pub side: Side,
    pub hand: Vec3,
    pub object: Vec3,
    /// `|hand − object|`, mm.
    pub distance_mm: f32,
}

/// The state of the scene after one stage, reconstructed from a run (CPU meshes, camera frame).
#[derive(Clone, Debug, PartialEq)]
pub struct StageState {
    /// The stage whose outputs are shown: the latest stage at or before the one asked for that
    /// has run (the one asked for when none has; then only the bundle's body is shown).
    pub stage: StageId,
    /// The posed body: the bundle's pose before `hands`, the assembled hands' pose until
    /// `refine`, the refined pose from `refine` on.
    pub body: Option<TriMesh>,
    /// One entry per hand of the bundle (first occurrence of each side): the hand-region
    /// submesh of `body` on the region's vertices in region order, and those body vertex ids.
    pub hand_regions: Vec<(Side, TriMesh, Vec<u32>)>,
    /// The object: none before `pose`; the pose placement after `pose`, the silhouette placement
    /// after `silhouette`, the placed object (edit applied) after `contact` and `pairs`, seated
    /// (× N) after `seat`, seated × s_o from `refine` on.
    pub object: Option<TriMesh>,
    /// The fixed pairs from `pairs` on, hand ends on `body`, object ends on `object`.
    pub pairs: Vec<PairLine>,
    /// The bundle's 2D hand keypoints, pixels (OpenPose order).
    pub keypoints: Vec<(Side, [Vec2; 21])>,
    /// The model's hand keypoints at the stage's pose projected through the bundle camera,
    /// pixels (NaN behind the camera), same hands as `keypoints`.
    pub projected_keypoints: Vec<(Side, [Vec2; 21])>,
    /// The model's hand keypoints at the stage's pose, camera frame, same hands as `keypoints`.
    pub model_keypoints: Vec<(Side, [Vec3; 21])>,
    /// What the `ghost` and `truth` layers draw over the state.
    pub ghosts: Vec<Ghost>,
}

/// Which earlier (or true) state a ghost shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GhostKind {
    /// A hand region at the bundle's (upstream) body pose.
    Input,
    /// A hand region as seating left it (hand assembly's pose with the editor's finger edits):
    /// the refinement's start.
    Seated,
    /// A hand region of the ground truth.
    TrueHand,
    /// The ground truth's object.
    TrueObject,
}

/// A translucent mesh drawn over a stage state, camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Ghost {
    pub kind: GhostKind,
    pub mesh: TriMesh,
}

/// Ghost wireframe colours (straight alpha).
pub const GHOST_INPUT_COLOUR: Rgba8 = [255, 255, 255, 70];
pub const GHOST_SEATED_COLOUR: Rgba8 = [255, 170, 40, 80];
pub const GHOST_TRUTH_COLOUR: Rgba8 = [60, 255, 120, 90];
const GHOST_WIDTH_PX: f32 = 1.0;

/// The hand regions of `sides` posed at `pose`, with the triangles of `regions` (the state's
/// hand-region submeshes, region order).
fn posed_regions(
    model: &BodyModel,
    pose: &crate::body::BodyPose,
    regions: &[(Side, TriMesh, Vec<u32>)],
    kind: GhostKind,
) -> Vec<Ghost> {
    let skel = model.forward(pose);
    regions
        .iter()
        .map(|(_, mesh, ids)| {
            let mut positions = Vec::new();
            model.posed_vertices_of(&skel, ids, &mut positions);
            Ghost { kind, mesh: TriMesh::new(positions, mesh.triangles.clone()) }
        })
        .collect()
}

/// The ghosts of a state shown at `shown`: the input hands (from `hands` on), the seated hands
/// (from `refine` on) and the truth (hands and object) when the bundle has one.
fn ghosts_of(
    bundle: &SceneBundle,
    model: &BodyModel,
    truth: Option<&crate::pipeline::Truth>,
    run: &PipelineRun,
    shown: Option<StageId>,
    regions: &[(Side, TriMesh, Vec<u32>)],
) -> Vec<Ghost> {
    let mut out = Vec::new();
    let Some(shown) = shown else { return out };
    if shown >= StageId::Hands {
        out.extend(posed_regions(model, &bundle_body_pose(bundle, model), regions, GhostKind::Input));
    }
    if shown >= StageId::Refine {
        let seated = run.body_pose_after(StageId::Seat, bundle, model);
        out.extend(posed_regions(model, &seated, regions, GhostKind::Seated));
    }
    if let Some(truth) = truth {
        out.extend(posed_regions(model, &truth.pose, regions, GhostKind::TrueHand));
        if let Some(object) = &truth.object {
            out.push(Ghost { kind: GhostKind::TrueObject, mesh: object.clone() });
        }
    }
    out
}

/// Each edge of `mesh` once, as a line of `colour` drawn on top.
fn push_wireframe(draw: &mut SceneDraw, mesh: &TriMesh, colour: Rgba8) {
    let mut edges: Vec<(u32, u32)> = mesh
        .triangles
        .iter()
        .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
        .map(|(a, b)| (a.min(b), a.max(b)))
        .collect();
    edges.sort_unstable();
    edges.dedup();
    for (a, b) in edges {
        if let (Some(&p), Some(&q)) = (mesh.positions.get(a as usize), mesh.positions.get(b as usize)) {
            draw.lines.push(LineDraw::new(p, q, colour, GHOST_WIDTH_PX).on_top());
        }
    }
}

/// The latest stage at or before `stage` that has a record in `run`.
fn shown_stage(run: &PipelineRun, stage: StageId) -> Option<StageId> {
    StageId::ALL.into_iter().filter(|s| *s <= stage).rev().find(|s| run.record(*s).is_some())
}

/// The scene after `stage` of `run` on `bundle`, with `model` the bundle's body model.
///
/// When `stage` has not run, the latest stage before it that has is shown (and named in
/// [`StageState::stage`]). Never panics on a partial run: what a stage's output lacks is left
/// out.
pub fn stage_state(bundle: &SceneBundle, model: &BodyModel, run: &PipelineRun, stage: StageId) -> StageState {
    // An unreadable truth is the metrics stage's error to report; here it is just not drawn.
    let truth = crate::pipeline::bundle_truth(bundle, model).ok().flatten();
    stage_state_with_truth(bundle, model, truth.as_ref(), run, stage)
}

/// [`stage_state`] with the bundle's ground truth loaded already (the editor loads it once per
/// bundle, not once per result).
pub fn stage_state_with_truth(
    bundle: &SceneBundle,
    model: &BodyModel,
    truth: Option<&crate::pipeline::Truth>,
    run: &PipelineRun,
    stage: StageId,
) -> StageState {
    let shown = shown_stage(run, stage);
    let pose = match shown {
        Some(s) => run.body_pose_after(s, bundle, model),
        None => bundle_body_pose(bundle, model),
    };
    let skel = model.forward(&pose);
    let body = match (&run.body_mesh, &run.body_pose) {
        (Some(mesh), Some(p)) if *p == pose => mesh.clone(),
        _ => model.posed_mesh(&skel),
    };
    let object = shown.and_then(|s| run.object_after(s));

    let camera = bundle.manifest.camera;
    let mut sides: Vec<Side> = Vec::new();
    let mut keypoints = Vec::new();
    for entry in &bundle.manifest.hands {
        let side = Side::from(entry.side);
        if sides.contains(&side) {
            continue;
        }
        sides.push(side);
        let mut kp = [Vec2::NAN; 21];
        for (slot, k) in kp.iter_mut().zip(&entry.keypoints_2d) {
            *slot = Vec2::new(k[0] as f32, k[1] as f32);
        }
        keypoints.push((side, kp));
    }
    let model_keypoints: Vec<(Side, [Vec3; 21])> =
        sides.iter().map(|&side| (side, model.hand_keypoints(&skel, side))).collect();
    let projected_keypoints = model_keypoints
        .iter()
        .map(|(side, kp)| (*side, kp.map(|p| camera.project(p).unwrap_or(Vec2::NAN))))
        .collect();
    let hand_regions = sides
        .iter()
        .map(|&side| {
            let region = model.hand_region(side);
            (side, body.submesh(&region), region)
        })
        .collect::<Vec<_>>();
    let ghosts = ghosts_of(bundle, model, truth, run, shown, &hand_regions);

    let mut pairs = Vec::new();
    if shown.is_some_and(|s| s >= StageId::Pairs)
        && let (Some(out), Some(obj)) = (&run.pairs, &object)
    {
        for hand in &out.hands {
            for &(h, o) in &hand.pairs {
                let (Some(&hand_p), Some(&object_p)) =
                    (body.positions.get(h as usize), o.at(&obj.positions).as_ref())
                else {
                    continue;
                };
                let distance_mm = 1e3 * (hand_p - object_p).length();
                pairs.push(PairLine { side: hand.side, hand: hand_p, object: object_p, distance_mm });
            }
        }
    }

    StageState {
        stage: shown.unwrap_or(stage),
        body: Some(body),
        hand_regions,
        object,
        pairs,
        keypoints,
        projected_keypoints,
        model_keypoints,
        ghosts,
    }
}

/// Signed distances for the penetration heatmap, mm, negative inside.
#[derive(Clone, Debug, PartialEq)]
pub struct Heat {
    /// Per hand region of the [`StageState`] (same order), per region vertex: the signed
    /// distance to the object. Empty inner vectors when there is no object.
    pub hand_mm: Vec<Vec<f32>>,
    /// Per object vertex: the signed distance to the nearest hand region (the smallest over
    /// hands). Empty when there is no object.
    pub object_mm: Vec<f32>,
    /// Where the colour map saturates, mm ([`SIGNED_DISTANCE_RANGE_MM`]).
    pub range_mm: f32,
}

/// Signed distance (mm) of each vertex to the other surface, for the heatmap: hand-region
/// vertices to the object, object vertices to the hand regions (winding-number sign, as
/// [`SignedDistanceToMesh`]). A surface that cannot be measured (degenerate mesh) gives NaN,
/// which the colour map shows in magenta.
pub fn penetration_heat(state: &StageState) -> Heat {
    let range_mm = SIGNED_DISTANCE_RANGE_MM as f32;
    let Some(object) = &state.object else {
        return Heat {
            hand_mm: state.hand_regions.iter().map(|_| Vec::new()).collect(),
            object_mm: Vec::new(),
            range_mm,
        };
    };
    let to_object = SignedDistanceToMesh::new(object).ok();
    let hand_mm = state
        .hand_regions
        .iter()
        .map(|(_, mesh, _)| {
            mesh.positions
                .iter()
                .map(|&p| to_object.as_ref().map_or(f32::NAN, |sd| 1e3 * sd.signed_distance(p)))
                .collect()
        })
        .collect();
    let to_hands: Vec<Option<SignedDistanceToMesh>> = state
        .hand_regions
        .iter()
        .map(|(_, mesh, _)| {
            (mesh.num_triangles() > 0).then(|| SignedDistanceToMesh::new(mesh).ok()).flatten()
        })
        .collect();
    let object_mm = object
        .positions
        .iter()
        .map(|&p| {
            let mut best = f32::INFINITY;
            for sd in &to_hands {
                best = best.min(sd.as_ref().map_or(f32::NAN, |sd| 1e3 * sd.signed_distance(p)));
            }
            best
        })
        .collect();
    Heat { hand_mm, object_mm, range_mm }
}

/// Which camera a view uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ViewKind {
    /// The bundle camera, the photo behind.
    Image,
    /// A camera orbiting the scene; the world is the camera frame, so use [`default_orbit`] (or
    /// an orbit with `up = −y`) for an upright view.
    Orbit(crate::render::Orbit),
}

/// An orbit for the camera-frame world: up is −y, the eye on the camera's side of the scene
/// (the body faces the camera), turned a little to the right and looking slightly down.
pub fn default_orbit() -> Orbit {
    Orbit { yaw: std::f32::consts::PI - 0.6, pitch: 0.3, up: Vec3::NEG_Y, ..Orbit::default() }
}

/// Camera depths (z) of every vertex of the state's meshes, as (min, max) over z > 0.
fn depth_range(state: &StageState) -> Option<(f32, f32)> {
    let (lo, hi) = state
        .body
        .iter()
        .chain(state.object.iter())
        .flat_map(|m| m.positions.iter())
        .map(|p| p.z)
        .filter(|z| z.is_finite() && *z > 0.0)
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), z| (lo.min(z), hi.max(z)));
    (lo <= hi).then_some((lo, hi))
}

/// Near and far planes of the image view: everything of the state is inside.
fn image_depth_planes(state: &StageState) -> (f32, f32) {
    match depth_range(state) {
        Some((lo, hi)) => {
            let near = (0.5 * lo).max(0.01);
            (near, (2.0 * hi).max(near * 10.0) + 0.1)
        }
        None => (0.05, 100.0),
    }
}

/// The camera depth at which image-view overlays given in pixels are placed (inside the image
/// view's depth range; they are drawn on top, so the depth only has to be visible).
fn overlay_depth(state: &StageState) -> f32 {
    depth_range(state).map_or(1.0, |(lo, hi)| 0.5 * (lo + hi))
}

/// Image view: the bundle camera at the photo's size (overlays line up pixel for pixel); orbit:
/// framing the body+object. Other sizes than the photo's scale the intrinsics per axis (the
/// photo is stretched with them, still registered).
pub fn view_camera(
    bundle: &SceneBundle,
    state: &StageState,
    view: &ViewKind,
    width: u32,
    height: u32,
) -> crate::render::Camera {
    view_camera_focused(bundle, state, view, false, width, height)
}

/// [`view_camera`], with the orbit view framing the object and the hand regions instead of the
/// body and object when `focus_hands` (the image view ignores it).
pub fn view_camera_focused(
    bundle: &SceneBundle,
    state: &StageState,
    view: &ViewKind,
    focus_hands: bool,
    width: u32,
    height: u32,
) -> crate::render::Camera {
    let (width, height) = (width.max(1), height.max(1));
    match view {
        ViewKind::Image => {
            let c = &bundle.manifest.camera;
            let sx = f64::from(width) / f64::from(c.width.max(1));
            let sy = f64::from(height) / f64::from(c.height.max(1));
            let (near, far) = image_depth_planes(state);
            Camera {
                fx: (c.fx * sx) as f32,
                fy: (c.fy * sy) as f32,
                cx: (c.cx * sx) as f32,
                cy: (c.cy * sy) as f32,
                width,
                height,
                near,
                far,
                camera_from_world: Affine3A::IDENTITY,
            }
        }
        ViewKind::Orbit(orbit) => {
            let boxes: Vec<Aabb> = if focus_hands {
                state
                    .object
                    .iter()
                    .chain(state.hand_regions.iter().map(|(_, m, _)| m))
                    .filter_map(TriMesh::aabb)
                    .collect()
            } else {
                state.body.iter().chain(state.object.iter()).filter_map(TriMesh::aabb).collect()
            };
            let aabb = boxes
                .iter()
                .copied()
                .reduce(|a, b| a.union(&b))
                .unwrap_or(Aabb { min: Vec3::new(-0.5, -0.5, 1.5), max: Vec3::new(0.5, 0.5, 2.5) });
            Camera::framing_aabb(&aabb, width, height, orbit)
        }
    }
}

/// The photo with the enabled masks blended in (S_a, then S_occ, then S_vis on top).
pub fn tinted_photo(bundle: &SceneBundle, run: &PipelineRun, layers: &Layers) -> image::RgbImage {
    let mut photo = bundle.image.clone();
    let amodal = run.amodal.as_ref();
    let masks: [(bool, Option<&Mask>, [u8; 3]); 3] = [
        (layers.s_a, amodal.map(|a| &a.amodal), S_A_TINT),
        (layers.s_occ, amodal.map(|a| &a.occluder), S_OCC_TINT),
        (layers.s_vis, Some(&bundle.object_mask), S_VIS_TINT),
    ];
    for (on, mask, tint) in masks {
        let Some(mask) = mask.filter(|m| on && (m.width, m.height) == photo.dimensions()) else {
            continue;
        };
        for (x, y, pixel) in photo.enumerate_pixels_mut() {
            if mask.data[(y * mask.width + x) as usize] {
                for (c, t) in pixel.0.iter_mut().zip(tint) {
                    *c = (f32::from(*c) * (1.0 - MASK_ALPHA) + f32::from(t) * MASK_ALPHA).round() as u8;
                }
            }
        }
    }
    photo
}

/// `mesh` coloured by the heat values (one per vertex), or in `flat` when they do not fit.
fn heat_or_flat(mesh: &TriMesh, heat: Option<&[f32]>, flat: Rgba8) -> SceneMesh {
    match heat.filter(|h| h.len() == mesh.num_vertices()) {
        Some(h) => SceneMesh::new(CpuMesh::from_tri_mesh_with_colours(
            mesh,
            h.iter().map(|&d| signed_distance_colour(f64::from(d))).collect(),
        )),
        None => SceneMesh::from_tri_mesh(mesh, flat),
    }
}

/// The body without the faces that lie wholly in the given vertex sets.
fn body_without(body: &TriMesh, regions: &[&[u32]]) -> TriMesh {
    let mut in_region = vec![false; body.num_vertices()];
    for region in regions {
        for &v in *region {
            if let Some(slot) = in_region.get_mut(v as usize) {
                *slot = true;
            }
        }
    }
    let triangles = body
        .triangles
        .iter()
        .filter(|t| !t.iter().all(|&v| in_region.get(v as usize).copied().unwrap_or(false)))
        .copied()
        .collect();
    TriMesh { positions: body.positions.clone(), triangles }
}

/// A camera-frame point that projects through the bundle camera onto pixel coordinates `px`, at
/// depth `z`; NaN for a non-finite `px`.
fn unproject(bundle: &SceneBundle, px: Vec2, z: f32) -> Vec3 {
    let ray = bundle.manifest.camera.ray_through(px.as_dvec2()).as_vec3();
    Vec3::new(ray.x * z, ray.y * z, z)
}

/// Everything to draw: background = the photo with the enabled masks tinted in (S_vis green,
/// S_occ orange, S_a blue, 40 % alpha) in the image view only; meshes coloured (body skin, hands
/// slightly darker, object blue) or by the heatmap (viz::signed_distance_colour); pair lines
/// (selected pair highlighted: thicker, yellow, on top); keypoints as points (bundle keypoints
/// and projected model keypoints in two colours) in the image view.
///
/// The heatmap colours the hand regions and the object only when `heat` is given and fits the
/// state's meshes (else they keep their colours; compute it with [`penetration_heat`], once per
/// state). Pair lines are depth-tested, with a faint copy on top so that pairs behind a hand
/// show through; the selected pair (an index into [`StageState::pairs`]) is drawn on top in
/// full. Keypoints and the image view's skeleton
/// are drawn on top. Draw the result through [`view_camera`] of the same view.
pub fn scene_draw(
    bundle: &SceneBundle,
    run: &PipelineRun,
    state: &StageState,
    layers: &Layers,
    view: &ViewKind,
    heat: Option<&Heat>,
    selected_pair: Option<usize>,
) -> crate::render::SceneDraw {
    let image_view = matches!(view, ViewKind::Image);
    let mut draw = meshes_and_pairs_draw(state, layers, heat, selected_pair);
    if image_view && layers.background {
        draw.background = Some(tinted_photo(bundle, run, layers));
    }
    if image_view {
        let z = overlay_depth(state);
        let sets =
            [(&state.keypoints, BUNDLE_KEYPOINT_COLOUR), (&state.projected_keypoints, MODEL_KEYPOINT_COLOUR)];
        for (set, colour) in sets {
            for (_, kp) in set.iter() {
                let world = kp.map(|p| unproject(bundle, p, z));
                if layers.skeleton {
                    for (a, b) in HAND_BONES {
                        draw.lines
                            .push(LineDraw::new(world[a], world[b], colour, SKELETON_WIDTH_PX).on_top());
                    }
                }
                if layers.keypoints {
                    draw.points.extend(
                        world.iter().map(|&p| PointDraw::new(p, colour, KEYPOINT_RADIUS_PX).on_top()),
                    );
                }
            }
        }
    } else if layers.skeleton {
        for (_, kp) in &state.model_keypoints {
            for (a, b) in HAND_BONES {
                draw.lines
                    .push(LineDraw::new(kp[a], kp[b], MODEL_KEYPOINT_COLOUR, SKELETON_WIDTH_PX).on_top());
            }
            draw.points.extend(kp.iter().map(|&p| PointDraw::new(p, MODEL_KEYPOINT_COLOUR, 2.0).on_top()));
        }
    }
    draw
}

/// The meshes (body, hand regions, object, coloured by `heat` when the heatmap layer is on) and
/// the pair lines of `state`, as [`scene_draw`] draws them in every view: all of a 3D view but
/// the skeleton, and no bundle needed (the animated-scene editor draws its frames with it).
pub fn meshes_and_pairs_draw(
    state: &StageState,
    layers: &Layers,
    heat: Option<&Heat>,
    selected_pair: Option<usize>,
) -> SceneDraw {
    let heat = heat.filter(|_| layers.heatmap);
    let mut draw = SceneDraw { clear_colour: CLEAR_COLOUR, ..SceneDraw::default() };
    if let Some(body) = state.body.as_ref().filter(|_| layers.body) {
        let body = if layers.hands && !state.hand_regions.is_empty() {
            let regions: Vec<&[u32]> = state.hand_regions.iter().map(|(_, _, ids)| &ids[..]).collect();
            body_without(body, &regions)
        } else {
            body.clone()
        };
        if !body.triangles.is_empty() {
            draw.meshes.push(SceneMesh::from_tri_mesh(&body, SKIN_COLOUR));
        }
    }
    if layers.hands {
        for (k, (_, mesh, _)) in state.hand_regions.iter().enumerate() {
            if mesh.triangles.is_empty() {
                continue;
            }
            let values = heat.and_then(|h| h.hand_mm.get(k)).map(Vec::as_slice);
            draw.meshes.push(heat_or_flat(mesh, values, HAND_COLOUR));
        }
    }
    if let Some(object) = state.object.as_ref().filter(|m| layers.object && !m.triangles.is_empty()) {
        draw.meshes.push(heat_or_flat(object, heat.map(|h| h.object_mm.as_slice()), OBJECT_COLOUR));
    }

    if layers.pairs {
        let mut ghosts = Vec::new();
        for (k, pair) in state.pairs.iter().enumerate() {
            if Some(k) == selected_pair {
                continue;
            }
            let colour = match pair.side {
                Side::Right => PAIR_COLOUR_RIGHT,
                Side::Left => PAIR_COLOUR_LEFT,
            };
            draw.lines.push(LineDraw::new(pair.hand, pair.object, colour, PAIR_WIDTH_PX));
            let [r, g, b, _] = colour;
            ghosts.push(
                LineDraw::new(pair.hand, pair.object, [r, g, b, HIDDEN_PAIR_ALPHA], PAIR_WIDTH_PX).on_top(),
            );
        }
        draw.lines.extend(ghosts);
        if let Some(pair) = selected_pair.and_then(|k| state.pairs.get(k)) {
            let c = SELECTED_PAIR_COLOUR;
            draw.lines.push(LineDraw::new(pair.hand, pair.object, c, SELECTED_PAIR_WIDTH_PX).on_top());
            for end in [pair.hand, pair.object] {
                draw.points.push(PointDraw::new(end, c, SELECTED_END_RADIUS_PX).on_top());
            }
        }
    }

    for ghost in &state.ghosts {
        let colour = match ghost.kind {
            GhostKind::Input if layers.ghost => GHOST_INPUT_COLOUR,
            GhostKind::Seated if layers.ghost => GHOST_SEATED_COLOUR,
            GhostKind::TrueHand | GhostKind::TrueObject if layers.truth => GHOST_TRUTH_COLOUR,
            _ => continue,
        };
        push_wireframe(&mut draw, &ghost.mesh, colour);
    }
    draw
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layers_default_and_names() {
        let d = Layers::default();
        assert!(d.background && d.body && d.hands && d.object && d.pairs && d.keypoints);
        assert!(!d.heatmap && !d.skeleton && !d.s_vis && !d.s_occ && !d.s_a);
        let mut all = Layers::none();
        for name in Layers::NAMES {
            *all.get_mut(name).unwrap() = true;
        }
        assert!(all.heatmap && all.s_a && all.background, "every name reaches its field: {all:?}");
        assert!(Layers::none().get_mut("nope").is_none());
    }

    #[test]
    fn body_without_drops_only_faces_wholly_inside() {
        let mesh = TriMesh::new(vec![Vec3::ZERO; 4], vec![[0, 1, 2], [1, 2, 3]]);
        let kept = body_without(&mesh, &[&[1, 2, 3]]);
        assert_eq!(kept.triangles, vec![[0, 1, 2]]);
        assert_eq!(kept.positions.len(), 4);
    }

    #[test]
    fn default_orbit_looks_from_the_camera_side_upright() {
        let dir = default_orbit().eye_direction();
        assert!(dir.z < -0.5, "eye on the camera's side (−z): {dir}");
        assert!(dir.y < 0.0, "looking slightly down (up is −y): {dir}");
    }

    #[test]
    fn heat_of_a_point_inside_a_cube_is_negative() {
        let cube = TriMesh::cuboid(Vec3::splat(-0.05), Vec3::splat(0.05));
        let hand = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.0), 0.01, 1);
        let n = hand.num_vertices() as u32;
        let state = StageState {
            stage: StageId::Seat,
            body: None,
            hand_regions: vec![(Side::Right, hand, (0..n).collect())],
            object: Some(cube),
            pairs: Vec::new(),
            keypoints: Vec::new(),
            projected_keypoints: Vec::new(),
            model_keypoints: Vec::new(),
            ghosts: Vec::new(),
        };
        let heat = penetration_heat(&state);
        // Hand vertices 1 cm from the centre: 4 to 4.5 cm inside the cube.
        for &d in &heat.hand_mm[0] {
            assert!((-45.0..=-39.5).contains(&d), "{d}");
        }
        // Cube corners are outside the small sphere: positive.
        assert!(heat.object_mm.iter().all(|&d| d > 0.0), "{:?}", heat.object_mm);
        assert_eq!(heat.range_mm, 10.0);
    }
}
