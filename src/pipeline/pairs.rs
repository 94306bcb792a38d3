//! Stage 8, palmar correspondences (paper §3.3, S2.5 "Contact association").
//!
//! For each contacting hand (stage 7):
//! 1. **Rays.** Camera rays from the origin through the pixel centres of (hand box ∩ S_a). Every
//!    such pixel casts a ray while there are at most [`MAX_RAYS`] of them; beyond that a regular
//!    pixel stride `s` (the smallest with `⌈count / s²⌉ ≤ MAX_RAYS`) keeps every `s`-th pixel on
//!    each axis. At 1–2 m a pixel of the synthetic camera is 1.5–3 mm, finer than the hand mesh,
//!    so 4096 rays (64² px) lose nothing and bound the cost of a hand that fills the image.
//! 2. **Hits.** Every intersection of each ray with the hand-region submesh (the faces whose three
//!    corners are in [`BodyModel::hand_region`]) is snapped to the corner of the hit triangle
//!    nearest the hit point. Rays pass through the whole hand, so a palm facing away from the
//!    camera is still found behind the back of the hand.
//! 3. **Dorsal removal.** A snapped vertex is kept when its vertex normal (of the whole posed
//!    body mesh) has a positive dot product with the mean palm normal ([`palm_of`]).
//! 4. **Object vertices on the ray.** For each remaining (deduplicated) palmar vertex `h`, the
//!    object vertices projecting within `ray_radius_px` of `h`'s projection are candidates. If
//!    `h`'s pixel is in S_vis the object is visible in front of the hand there, so the hand
//!    touches the **far** surface: the candidates within a depth band `τ` of the deepest one. If
//!    it is not (the hand occludes the object), the **near** surface: within `τ` of the
//!    shallowest. `τ` is 10 % of the object's bounding-box diagonal, so it follows the object's
//!    current (unseated) scale, as the depth layers do.
//!
//!    **Addition to the paper:** a candidate must also face the hand vertex: the angle between
//!    the hand vertex normal and the (outward) object vertex normal must exceed 120°
//!    ([`OPPOSED_COS`]); two surfaces that touch face each other. Without it, fingers that
//!    hover in front of the object (palmar by the palm normal, but with pads facing sideways)
//!    are paired with its near surface and pull the seated object toward the camera. Measured on
//!    ten noise-free synthetic scenes (can, mug, milk, box, ball, lemon, bread; one and two hands)
//!    with the true grasp: the literal pairing's paired hand vertices are on average 8–31 mm from
//!    the object and its least-squares `N` is 1.1–3.3 % short; with the normal test, 7–24 mm and
//!    0.7–1.9 % short (one left hand then falls back to nearest surface), and stage 9 seats
//!    every scene within 2 % (mostly within 0.3 %). (Those figures were measured with the
//!    object's own vertices as candidates; with the densified candidates below, on the can of
//!    the unit test, the mean gap is 32.5 mm literal and 24.7 mm with the normal test.) Normals
//!    are unchanged by the seating scale, so the test does not depend on the object's current
//!    depth.
//!
//!    **Addition to the paper:** the candidates are the vertices of the object with its long
//!    edges split until none spans more than [`PairsConfig::object_edge_px`] (2 px) at the
//!    object's nearest depth ([`TriMesh::with_short_edges`]; the surface is unchanged). Meshes
//!    from an image-to-3D network are dense, but the shipped objects are not: the can's side is
//!    faces 12 cm long, so a ray's nearest can vertex was centimetres from where the ray meets
//!    the can, and fingers touching the can were paired with points 1–3 cm away. A pair's object
//!    end is therefore a [`SurfacePoint`] of the given mesh (a weighted mean of one face's
//!    corners), which follows the object through seating and refinement. The densified mesh
//!    lives only inside this stage.
//! 5. **One-to-one.** All (hand vertex, surface candidate) proposals of all hands are matched
//!    greedily by increasing image distance: a proposal is taken when neither its hand vertex nor
//!    its object vertex is taken yet. Each hand vertex thus gets its nearest free object vertex on
//!    the right surface, and each object vertex serves at most one hand vertex.
//!
//! A hand left with fewer than `min_pairs` pairs takes the paper's nearest-surface fallback: its
//! `pairs` are emptied, `nearest_surface` is set and its palm vertices stand in for them (with a
//! warning). Stage 9 and the refinement then use nearest-surface distance for that hand.

use std::collections::HashMap;

use glam::{Vec2, Vec3};
use serde::Serializer;

use super::config::PairsConfig;
use super::contact::{ContactOutput, box_pixels};
use super::{StageError, StageId, Warning};
use crate::body::{BodyModel, BodyPose, PosedSkeleton, Side};
use crate::camera::CameraIntrinsics;
use crate::geometry::{MeshBvh, SurfacePoint, TriMesh};
use crate::io::manifest::HandEntry;
use crate::raster::Mask;

/// Most rays cast per hand; see the module docs.
pub const MAX_RAYS: usize = 4096;

/// The most faces the densified candidate mesh may have (see [`PairsConfig::object_edge_px`]).
const MAX_DENSE_TRIANGLES: usize = 200_000;

/// The depth band of one object surface layer, as a fraction of the object's box diagonal.
const LAYER_BAND: f32 = 0.1;

/// A hand vertex and an object vertex can only touch when their normals face each other: the
/// cosine of the angle between them must be below this (angle above 120°).
pub const OPPOSED_COS: f32 = -0.5;

/// Palm vertices lie within this fraction of the wrist–middle-knuckle length of the palm centre.
const PALM_RADIUS: f32 = 0.6;

/// The correspondences of one contacting hand.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct HandPairs {
    /// Index of the hand in the bundle's `hands`.
    pub entry: usize,
    pub side: Side,
    /// Fixed one-to-one pairs `(body-model vertex index, point on the object)`; empty when
    /// `nearest_surface`. The object point is on the mesh stage 8 was given (its vertex indices),
    /// so it follows the seated and refined object. Serialised as their number.
    #[serde(rename = "num_pairs", serialize_with = "serialize_len")]
    pub pairs: Vec<(u32, SurfacePoint)>,
    /// True when the hand has fewer than `min_pairs` pairs and uses nearest-surface contact on
    /// its palm vertices instead.
    pub nearest_surface: bool,
    /// The representative palm vertices (body-model indices), palmar side only. Serialised as
    /// their number.
    #[serde(rename = "num_palm_vertices", serialize_with = "serialize_len")]
    pub palm_vertices: Vec<u32>,
    /// Unit mean palm normal, camera frame, pointing out of the palm (toward a held object).
    pub palm_normal: [f32; 3],
    /// Pixel stride of the rays (1: every pixel of box ∩ S_a).
    pub ray_stride: u32,
    pub rays_cast: usize,
    /// Ray–triangle intersections with the hand region.
    pub hits: usize,
    /// Distinct hand vertices the hits snapped to, and how many of them the palm normal removed.
    pub snapped_vertices: usize,
    pub dorsal_removed: usize,
    /// Palmar vertices with no object vertex on their ray (or whose candidates all went to
    /// another hand vertex).
    pub unmatched: usize,
    /// Pairs on the far object surface (hand behind the object, pixel in S_vis).
    pub far_surface_pairs: usize,
    /// Pairs found before the fallback decided (equals the number of pairs unless
    /// `nearest_surface`).
    pub pairs_found: usize,
    /// Mean of `z(o_j) − z(h_i)` over the pairs found (before any fallback emptied them), at the
    /// object's current placement (m): how far seating has to move the object.
    pub mean_depth_gap_m: Option<f64>,
}

/// Stage 8's output: the contacting hands in bundle order.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PairsOutput {
    pub hands: Vec<HandPairs>,
}

impl PairsOutput {
    /// Every fixed pair of every hand.
    pub fn all_pairs(&self) -> impl Iterator<Item = (u32, SurfacePoint)> + '_ {
        self.hands.iter().flat_map(|h| h.pairs.iter().copied())
    }
}

#[expect(clippy::ptr_arg, reason = "serde's serialize_with passes the field by reference")]
fn serialize_len<S: Serializer, T>(v: &Vec<T>, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_u64(v.len() as u64)
}

/// The palm of one posed hand.
#[derive(Clone, Debug, PartialEq)]
pub struct Palm {
    /// Centroid of the wrist and the four finger-base (MCP) joints.
    pub centre: Vec3,
    /// Unit mean normal of `vertices`, out of the palm.
    pub normal: Vec3,
    /// Palmar region vertices near the centre (body-model indices).
    pub vertices: Vec<u32>,
}

/// The palm of `side`: vertices, centre and mean normal.
///
/// The hand is a closed shell, so the mean normal of *all* region vertices around the palm
/// centre nearly cancels (palm and back of the hand face opposite ways). The palm is therefore
/// found in two steps:
/// 1. A reference normal from the joints alone: with `f` the unit direction from the wrist to the
///    middle MCP and `t` the direction across the knuckles from the pinky MCP to the index MCP
///    (made orthogonal to `f`), the back of a right hand faces `f × t` and its palm `−(f × t)`;
///    the left hand is the mirror image, palm `f × t`. This is the side the fingers flex toward
///    (the fingertip-closing side), whatever the finger pose, and it does not depend on the
///    mesh's triangle orientation.
/// 2. The palm vertices: hand-region vertices within `0.6 |middle MCP − wrist|` of the centre
///    (centroid of the wrist and the four MCPs) whose vertex normal leans toward the reference
///    (dot > 0.3). Their mean vertex normal is the palm normal; it replaces the reference
///    because it follows the actual palm surface (cupped, or not quite planar with the joints).
///
/// When no vertex qualifies (a degenerate hand), the reference normal and the region vertices
/// nearest the centre stand in. `None` when the joints do not define a palm (coincident joints).
pub fn palm_of(
    model: &BodyModel,
    skel: &PosedSkeleton,
    side: Side,
    region: &[u32],
    positions: &[Vec3],
    normals: &[Vec3],
) -> Option<Palm> {
    let kp = model.hand_keypoints(skel, side);
    let (wrist, index1, middle1, ring1, pinky1) = (kp[0], kp[5], kp[9], kp[13], kp[17]);
    let length = (middle1 - wrist).length();
    let fingers = (middle1 - wrist).try_normalize()?;
    let across = index1 - pinky1;
    let thumb_side = (across - across.dot(fingers) * fingers).try_normalize()?;
    let back = fingers.cross(thumb_side);
    let reference = match side {
        Side::Right => -back,
        Side::Left => back,
    };
    let centre = (wrist + index1 + middle1 + ring1 + pinky1) / 5.0;
    let radius = PALM_RADIUS * length;
    let mut vertices: Vec<u32> = region
        .iter()
        .copied()
        .filter(|&v| {
            let (p, n) = (positions[v as usize], normals[v as usize]);
            (p - centre).length() <= radius && n.dot(reference) > 0.3
        })
        .collect();
    let sum: Vec3 = vertices.iter().map(|&v| normals[v as usize]).sum();
    let normal = match sum.try_normalize() {
        Some(n) if !vertices.is_empty() => n,
        _ => {
            // A degenerate hand: the reference normal, on the eight vertices nearest the centre.
            let mut by_distance: Vec<u32> = region.to_vec();
            by_distance.sort_by(|&a, &b| {
                (positions[a as usize] - centre)
                    .length_squared()
                    .total_cmp(&(positions[b as usize] - centre).length_squared())
            });
            by_distance.truncate(8);
            vertices = by_distance;
            reference
        }
    };
    Some(Palm { centre, normal, vertices })
}

/// Unit direction of the camera ray through image point `q` (pixels).
fn ray_direction(camera: &CameraIntrinsics, q: Vec2) -> Vec3 {
    camera.ray_through(q.as_dvec2()).as_vec3().normalize()
}

/// Object vertices bucketed by their projection, on square image cells of `cell` pixels.
struct ProjectedObject {
    cell: f32,
    projected: Vec<Option<Vec2>>,
    buckets: HashMap<(i32, i32), Vec<u32>>,
}

impl ProjectedObject {
    fn new(camera: &CameraIntrinsics, object: &TriMesh, cell: f32) -> Self {
        let projected: Vec<Option<Vec2>> =
            object.positions.iter().map(|&p| camera.project(p).filter(|q| q.is_finite())).collect();
        let mut buckets: HashMap<(i32, i32), Vec<u32>> = HashMap::new();
        for (j, q) in projected.iter().enumerate() {
            if let Some(q) = q {
                // Far outside the image nothing can be near a hand vertex; skip to keep keys small.
                if q.abs().max_element() < 1e6 {
                    buckets.entry(Self::key(*q, cell)).or_default().push(j as u32);
                }
            }
        }
        Self { cell, projected, buckets }
    }

    fn key(q: Vec2, cell: f32) -> (i32, i32) {
        ((q.x / cell).floor() as i32, (q.y / cell).floor() as i32)
    }

    /// Object vertices projecting within `radius` of `q`, with their image distance.
    fn within(&self, q: Vec2, radius: f32, out: &mut Vec<(u32, f32)>) {
        out.clear();
        let (kx, ky) = Self::key(q, self.cell);
        let reach = (radius / self.cell).ceil() as i32;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let Some(bucket) = self.buckets.get(&(kx + dx, ky + dy)) else { continue };
                for &j in bucket {
                    if let Some(p) = self.projected[j as usize] {
                        let d = (p - q).length();
                        if d <= radius {
                            out.push((j, d));
                        }
                    }
                }
            }
        }
    }
}

/// One candidate pair before matching.
struct Proposal {
    hand: usize,
    vertex: u32,
    object: u32,
    distance: f32,
    far: bool,
}

/// What one hand found before the matching.
struct HandSearch {
    result: HandPairs,
    proposals: Vec<Proposal>,
    palmar: usize,
}

/// Runs the stage.
#[expect(clippy::too_many_arguments, reason = "the stage's inputs, as the pipeline holds them")]
pub fn palmar_pairs(
    model: &BodyModel,
    pose: &BodyPose,
    camera: &CameraIntrinsics,
    s_vis: &Mask,
    amodal: &Mask,
    object_camera: &TriMesh,
    contacts: &ContactOutput,
    hands: &[HandEntry],
    config: &PairsConfig,
    warnings: &mut Vec<Warning>,
) -> Result<PairsOutput, StageError> {
    pairs_with(
        model,
        pose,
        camera,
        s_vis,
        amodal,
        object_camera,
        contacts,
        hands,
        config,
        OPPOSED_COS,
        warnings,
    )
}

#[expect(clippy::too_many_arguments, reason = "the stage's inputs and the normal test's threshold")]
pub(crate) fn pairs_with(
    model: &BodyModel,
    pose: &BodyPose,
    camera: &CameraIntrinsics,
    s_vis: &Mask,
    amodal: &Mask,
    object_camera: &TriMesh,
    contacts: &ContactOutput,
    hands: &[HandEntry],
    config: &PairsConfig,
    opposed_cos: f32,
    warnings: &mut Vec<Warning>,
) -> Result<PairsOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Pairs, message);
    object_camera.sanity_check().map_err(|e| StageError::mesh(StageId::Pairs, "object mesh", e))?;
    let (w, h) = (camera.width, camera.height);
    for (name, m) in [("S_vis", s_vis), ("S_a", amodal)] {
        if (m.width, m.height) != (w, h) || m.data.len() != w as usize * h as usize {
            return Err(err(format!(
                "{name} is {}×{} ({} pixels) but the camera image is {w}×{h}",
                m.width,
                m.height,
                m.data.len()
            )));
        }
    }
    if !(config.ray_radius_px.is_finite() && config.ray_radius_px > 0.0) {
        return Err(err(format!("ray_radius_px must be finite and > 0, got {}", config.ray_radius_px)));
    }
    let contacting: Vec<_> = contacts.contacting().collect();
    if contacting.is_empty() {
        return Ok(PairsOutput::default());
    }
    let skel = model.forward(pose);
    let body = model.posed_mesh(&skel);
    if body.positions.iter().any(|p| !p.is_finite()) {
        return Err(err("the posed body has non-finite vertices".into()));
    }
    // The normals of the contacting hands' regions, the only vertices whose normals are read.
    let regions: Vec<Vec<u32>> = contacting.iter().map(|c| model.hand_region(c.side)).collect();
    let normals = body.vertex_normals_of(&regions.concat());
    let radius = config.ray_radius_px as f32;
    // The candidates: the vertices of the object with its long edges split (same surface).
    let near =
        object_camera.positions.iter().map(|p| p.z).filter(|z| *z > 1e-3).fold(f32::INFINITY, f32::min);
    let max_edge = (config.object_edge_px * f64::from(near) / camera.fx.max(camera.fy)) as f32;
    let (dense, dense_points) = if config.object_edge_px > 0.0 && max_edge.is_finite() {
        object_camera.with_short_edges(max_edge, MAX_DENSE_TRIANGLES)
    } else {
        object_camera.with_short_edges(0.0, 0)
    };
    let object = ProjectedObject::new(camera, &dense, radius.max(1.0));
    let diagonal = object_camera.aabb().map_or(0.0, |b| b.extent().length());
    let band = LAYER_BAND * diagonal;

    let mut searches = Vec::with_capacity(contacting.len());
    for (k, contact) in contacting.iter().enumerate() {
        let entry = hands.get(contact.entry).ok_or_else(|| {
            err(format!("contact names hand {} but the bundle has {} hands", contact.entry, hands.len()))
        })?;
        let side = contact.side;
        let region = &regions[k];
        let sub = body.submesh(region);
        if sub.triangles.is_empty() {
            return Err(err(format!("the body model's {} hand region has no faces", side.name())));
        }
        let palm = palm_of(model, &skel, side, region, &body.positions, &normals).ok_or_else(|| {
            err(format!("the {} hand's wrist and knuckles coincide: no palm normal", side.name()))
        })?;

        // 1. Rays through box ∩ S_a, every pixel or every `stride`-th on each axis.
        let inside = box_pixels(entry.bbox, w, h);
        let count = inside.map_or(0, |b| {
            (b.y0..b.y1).map(|y| (b.x0..b.x1).filter(|&x| amodal.get(x, y)).count()).sum::<usize>()
        });
        let mut stride = 1u32;
        while count.div_ceil((stride * stride) as usize) > MAX_RAYS {
            stride += 1;
        }
        let mut pixels = Vec::new();
        if let Some(b) = inside {
            for y in (b.y0..b.y1).step_by(stride as usize) {
                for x in (b.x0..b.x1).step_by(stride as usize) {
                    if amodal.get(x, y) {
                        pixels.push((x, y));
                    }
                }
            }
        }

        // 2. Hits snapped to the nearest corner.
        let bvh = MeshBvh::new(&sub)
            .map_err(|e| StageError::mesh(StageId::Pairs, format!("{} hand region", side.name()), e))?;
        let mut snapped = vec![false; sub.num_vertices()];
        let mut hits = 0;
        for &(x, y) in &pixels {
            let dir = ray_direction(camera, Vec2::new(x as f32 + 0.5, y as f32 + 0.5));
            for hit in bvh.all_hits(Vec3::ZERO, dir, 1e4) {
                hits += 1;
                let tri = sub.triangles[hit.face as usize];
                let nearest = tri
                    .into_iter()
                    .min_by(|&a, &b| {
                        (sub.positions[a as usize] - hit.point)
                            .length_squared()
                            .total_cmp(&(sub.positions[b as usize] - hit.point).length_squared())
                    })
                    .unwrap_or(tri[0]);
                snapped[nearest as usize] = true;
            }
        }

        // 3. Dorsal removal.
        let snapped_ids: Vec<u32> =
            snapped.iter().enumerate().filter(|(_, s)| **s).map(|(i, _)| region[i]).collect();
        let palmar: Vec<u32> =
            snapped_ids.iter().copied().filter(|&v| normals[v as usize].dot(palm.normal) > 0.0).collect();

        // 4. Object vertices on the ray of each palmar vertex, on the surface the mask decides.
        let mut proposals = Vec::new();
        let mut near = Vec::new();
        for &v in &palmar {
            let p = body.positions[v as usize];
            let (Some(q), Some((px, py))) = (camera.project(p), camera.pixel_of(p)) else { continue };
            object.within(q, radius, &mut near);
            if near.is_empty() {
                continue;
            }
            let far = s_vis.get(px, py);
            let depth = |j: u32| dense.positions[j as usize].z;
            let (lo, hi) = near.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &(j, _)| {
                (lo.min(depth(j)), hi.max(depth(j)))
            });
            // On the layer here; facing the hand below, once the candidates' normals are known.
            for &(j, d) in &near {
                let on_layer = if far { depth(j) >= hi - band } else { depth(j) <= lo + band };
                if on_layer {
                    proposals.push(Proposal { hand: k, vertex: v, object: j, distance: d, far });
                }
            }
        }
        let result = HandPairs {
            entry: contact.entry,
            side,
            pairs: Vec::new(),
            nearest_surface: false,
            palm_vertices: palm.vertices,
            palm_normal: palm.normal.to_array(),
            ray_stride: stride,
            rays_cast: pixels.len(),
            hits,
            snapped_vertices: snapped_ids.len(),
            dorsal_removed: snapped_ids.len() - palmar.len(),
            unmatched: 0,
            far_surface_pairs: 0,
            pairs_found: 0,
            mean_depth_gap_m: None,
        };
        searches.push(HandSearch { result, proposals, palmar: palmar.len() });
    }

    // The facing test of step 4, with the outward normals (a mesh wound inside out has negative
    // volume) of the candidate object vertices only.
    let flip = if object_camera.signed_volume() < 0.0 { -1.0 } else { 1.0 };
    let candidates: Vec<u32> = searches.iter().flat_map(|s| s.proposals.iter().map(|p| p.object)).collect();
    let object_normals = dense.vertex_normals_of(&candidates);
    for search in &mut searches {
        search.proposals.retain(|p| {
            normals[p.vertex as usize].dot(flip * object_normals[p.object as usize]) < opposed_cos
        });
    }

    // 5. One-to-one over all hands, by increasing image distance (the key is unique: a hand
    // vertex proposes each object vertex once, so an unstable sort gives the same order).
    let mut all: Vec<Proposal> = searches.iter_mut().flat_map(|s| std::mem::take(&mut s.proposals)).collect();
    all.sort_unstable_by(|a, b| {
        a.distance.total_cmp(&b.distance).then(a.vertex.cmp(&b.vertex)).then(a.object.cmp(&b.object))
    });
    let mut object_used = vec![false; dense.num_vertices()];
    let mut hand_used = vec![false; body.num_vertices()];
    for p in all {
        if object_used[p.object as usize] || hand_used[p.vertex as usize] {
            continue;
        }
        object_used[p.object as usize] = true;
        hand_used[p.vertex as usize] = true;
        let r = &mut searches[p.hand].result;
        r.pairs.push((p.vertex, dense_points[p.object as usize]));
        r.far_surface_pairs += usize::from(p.far);
    }

    let mut out = PairsOutput::default();
    for s in searches {
        let mut r = s.result;
        r.pairs.sort_unstable_by_key(|p| p.0);
        r.pairs_found = r.pairs.len();
        r.unmatched = s.palmar - r.pairs.len();
        if !r.pairs.is_empty() {
            let gap: f64 = r
                .pairs
                .iter()
                .map(|&(hv, o)| {
                    f64::from(o.at(&object_camera.positions).map_or(0.0, |o| o.z))
                        - f64::from(body.positions[hv as usize].z)
                })
                .sum();
            r.mean_depth_gap_m = Some(gap / r.pairs.len() as f64);
        }
        if r.pairs.len() < config.min_pairs as usize {
            warnings.push(Warning {
                stage: StageId::Pairs,
                message: format!(
                    "hand {} ({}): only {} palmar ray pair(s) (needs {}; {} rays, {} hits, {} palmar vertices): \
                     nearest-surface contact on {} palm vertices",
                    r.entry,
                    r.side.name(),
                    r.pairs.len(),
                    config.min_pairs,
                    r.rays_cast,
                    r.hits,
                    s.palmar,
                    r.palm_vertices.len()
                ),
            });
            r.nearest_surface = true;
            r.pairs.clear();
            r.far_surface_pairs = 0;
        }
        out.hands.push(r);
    }
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::pipeline::contact::HandContact;
    use crate::synth::noise::NoisePreset;
    use crate::synth::scene::{HandsChoice, SynthOptions, SynthScene, generate};

    /// A noise-free can held in the right hand, with its bundle hands and a contact decision.
    pub(crate) struct Fixture {
        pub model: BodyModel,
        pub scene: SynthScene,
        pub hands: Vec<HandEntry>,
        pub contacts: ContactOutput,
    }

    pub(crate) fn fixture() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| {
            let model = BodyModel::builtin_makehuman().unwrap();
            let options = SynthOptions {
                object: "can".into(),
                seed: 1,
                hands: HandsChoice::Right,
                noise: NoisePreset::None,
                pose_init: true,
                amodal: true,
            };
            let scene = generate(&model, &options).unwrap();
            let hands = crate::synth::write::manifest(&scene, &model).hands;
            let contacts = ContactOutput {
                hands: vec![HandContact {
                    entry: 0,
                    side: Side::Right,
                    link: true,
                    overlap_px: 1000,
                    in_contact: true,
                    reason: None,
                }],
            };
            Fixture { model, scene, hands, contacts }
        })
    }

    pub(crate) fn pairs_of(
        f: &Fixture,
        object: &TriMesh,
        s_vis: &Mask,
        warnings: &mut Vec<Warning>,
    ) -> PairsOutput {
        let s = &f.scene;
        palmar_pairs(
            &f.model,
            &s.body_pose,
            &s.camera,
            s_vis,
            &s.object_amodal_mask,
            object,
            &f.contacts,
            &f.hands,
            &PairsConfig::default(),
            warnings,
        )
        .unwrap()
    }

    #[test]
    fn pairs_on_a_known_grasp_are_palmar_close_and_one_to_one() {
        let f = fixture();
        let s = &f.scene;
        let mut warnings = Vec::new();
        let t = std::time::Instant::now();
        let out = pairs_of(f, &s.object_camera, &s.object_mask, &mut warnings);
        eprintln!("pairs stage: {:.1} ms (debug build)", 1e3 * t.elapsed().as_secs_f64());
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(out.hands.len(), 1);
        let hp = &out.hands[0];
        assert_eq!((hp.entry, hp.side, hp.nearest_surface), (0, Side::Right, false));
        assert!(hp.pairs.len() >= 3, "{hp:?}");
        assert_eq!(hp.ray_stride, 1, "a hand at 1.7 m has fewer than 4096 pixels in S_a");
        assert!(hp.rays_cast > 50 && hp.hits >= hp.rays_cast / 2, "{hp:?}");
        assert!(hp.dorsal_removed > 0, "rays through the hand hit its back too: {hp:?}");

        let skel = f.model.forward(&s.body_pose);
        let body = f.model.posed_mesh(&skel);
        let normals = body.vertex_normals();
        let n = Vec3::from_array(hp.palm_normal);
        assert!((n.length() - 1.0).abs() < 1e-4);
        let region = f.model.hand_region(Side::Right);
        let mut hand_ids: Vec<u32> = hp.pairs.iter().map(|p| p.0).collect();
        let mut object_ids: Vec<([u32; 3], [u32; 3])> =
            hp.pairs.iter().map(|p| (p.1.vertices, p.1.weights.map(f32::to_bits))).collect();
        for &(h, _) in &hp.pairs {
            assert!(region.binary_search(&h).is_ok(), "hand vertex {h} is in the hand region");
            assert!(normals[h as usize].dot(n) > 0.0, "vertex {h} is palmar");
        }
        hand_ids.sort_unstable();
        hand_ids.dedup();
        object_ids.sort_unstable();
        object_ids.dedup();
        assert_eq!((hand_ids.len(), object_ids.len()), (hp.pairs.len(), hp.pairs.len()), "one-to-one");

        let gaps: Vec<f32> = hp
            .pairs
            .iter()
            .map(|&(h, o)| (body.positions[h as usize] - o.at(&s.object_camera.positions).unwrap()).length())
            .collect();
        let mean = gaps.iter().sum::<f32>() / gaps.len() as f32;
        let depth_gap = hp.mean_depth_gap_m.unwrap();
        eprintln!(
            "{} pairs ({} far), mean 3-D gap {:.1} mm, mean depth gap {:.1} mm, {hp:?}",
            hp.pairs.len(),
            hp.far_surface_pairs,
            1e3 * mean,
            1e3 * depth_gap
        );
        // The synthetic grasp is loose (21 hand vertices within 3 mm of the can): the fingers
        // hover up to 5 cm in front of it, and a few of them are still paired.
        assert!(mean < 0.03, "mean pair distance {mean} m");
        assert!(depth_gap.abs() < 0.03, "mean depth gap {depth_gap} m");
        // Object points are found on the densified surface, so a paired hand vertex that touches
        // the object (within 3 mm) mostly has its partner within 6 mm: the ray through it meets
        // the surface there. (With the can's own vertices, 12-cm-long faces on its side, partners
        // were centimetres away.)
        let sdf = crate::geometry::MeshSdf::new(&s.object_camera).unwrap();
        let touching: Vec<(f32, f32)> = hp
            .pairs
            .iter()
            .zip(&gaps)
            .map(|(&(h, _), &gap)| (sdf.signed_distance(body.positions[h as usize]), gap))
            .filter(|(d, _)| d.abs() <= 0.003)
            .collect();
        eprintln!("touching pairs (distance, gap): {touching:?}");
        assert!(touching.len() >= 5, "touching pairs: {touching:?}");
        // (A vertex touching at a grazing angle may still meet the surface far along its ray.)
        let close = touching.iter().filter(|&&(_, gap)| gap < 0.006).count();
        assert!(5 * close >= 4 * touching.len(), "touching pairs (distance, gap): {touching:?}");
        // The literal pairing (no normal test) pairs more hovering vertices: farther on average.
        let literal = pairs_with(
            &f.model,
            &s.body_pose,
            &s.camera,
            &s.object_mask,
            &s.object_amodal_mask,
            &s.object_camera,
            &f.contacts,
            &f.hands,
            &PairsConfig::default(),
            2.0,
            &mut Vec::new(),
        )
        .unwrap();
        let lp = &literal.hands[0].pairs;
        let literal_mean = lp
            .iter()
            .map(|&(h, o)| (body.positions[h as usize] - o.at(&s.object_camera.positions).unwrap()).length())
            .sum::<f32>()
            / lp.len() as f32;
        eprintln!("literal pairing: {} pairs, mean 3-D gap {:.1} mm", lp.len(), 1e3 * literal_mean);
        assert!(lp.len() > hp.pairs.len() && literal_mean > mean + 0.005, "{literal_mean} vs {mean}");

        // The palm faces the object, and the fingers close toward the palm side.
        let palm = palm_of(&f.model, &skel, Side::Right, &region, &body.positions, &normals).unwrap();
        assert_eq!(palm.vertices.len(), hp.palm_vertices.len());
        assert!(palm.vertices.len() >= 10, "{} palm vertices", palm.vertices.len());
        let centroid =
            s.object_camera.positions.iter().copied().sum::<Vec3>() / s.object_camera.num_vertices() as f32;
        let toward = (centroid - palm.centre).normalize();
        assert!(n.dot(toward) > 0.5, "palm normal {n} vs direction to the object {toward}");
        let kp = f.model.hand_keypoints(&skel, Side::Right);
        let tips = (kp[4] + kp[8] + kp[12] + kp[16] + kp[20]) / 5.0;
        assert!((tips - palm.centre).dot(n) > 0.0, "fingertips curl to the palm side");

        let json = serde_json::to_value(&out).unwrap();
        assert_eq!(json["hands"][0]["num_pairs"], hp.pairs.len());
        assert_eq!(json["hands"][0]["num_palm_vertices"], hp.palm_vertices.len());
        assert_eq!(out.all_pairs().count(), hp.pairs.len());
    }

    #[test]
    fn the_visible_mask_picks_the_far_or_the_near_surface() {
        let f = fixture();
        let s = &f.scene;
        let (w, h) = (s.camera.width, s.camera.height);
        let mean_object_depth = |out: &PairsOutput| {
            let p = &out.hands[0].pairs;
            p.iter().map(|&(_, o)| o.at(&s.object_camera.positions).unwrap().z).sum::<f32>() / p.len() as f32
        };
        // Everything visible: every pair on the far surface; nothing visible: all on the near one.
        let all = Mask { data: vec![true; (w * h) as usize], ..Mask::empty(w, h) };
        let far = pairs_of(f, &s.object_camera, &all, &mut Vec::new());
        let near = pairs_of(f, &s.object_camera, &Mask::empty(w, h), &mut Vec::new());
        let (hf, hn) = (&far.hands[0], &near.hands[0]);
        assert!(!hf.nearest_surface && !hn.nearest_surface);
        assert_eq!(hf.far_surface_pairs, hf.pairs.len());
        assert_eq!(hn.far_surface_pairs, 0);
        let (zf, zn) = (mean_object_depth(&far), mean_object_depth(&near));
        // The can is 6.6 cm across.
        assert!(zf > zn + 0.02, "far surface at {zf} m, near at {zn} m");
    }

    #[test]
    fn too_few_pairs_take_the_nearest_surface_fallback() {
        let f = fixture();
        let s = &f.scene;
        // A hand box in an image corner, far from S_a: no ray at all.
        let mut hands = f.hands.clone();
        hands[0].bbox = [0.0, 0.0, 5.0, 5.0];
        let mut warnings = Vec::new();
        let out = palmar_pairs(
            &f.model,
            &s.body_pose,
            &s.camera,
            &s.object_mask,
            &s.object_amodal_mask,
            &s.object_camera,
            &f.contacts,
            &hands,
            &PairsConfig::default(),
            &mut warnings,
        )
        .unwrap();
        let hp = &out.hands[0];
        assert!(hp.nearest_surface && hp.pairs.is_empty() && hp.rays_cast == 0);
        assert!(hp.palm_vertices.len() >= 10);
        assert!(
            warnings.iter().any(|w| w.stage == StageId::Pairs && w.message.contains("nearest-surface")),
            "{warnings:?}"
        );
        // A stricter minimum sends the real grasp to the fallback too.
        let strict = PairsConfig { min_pairs: 100_000, ..PairsConfig::default() };
        let mut warnings = Vec::new();
        let out = palmar_pairs(
            &f.model,
            &s.body_pose,
            &s.camera,
            &s.object_mask,
            &s.object_amodal_mask,
            &s.object_camera,
            &f.contacts,
            &f.hands,
            &strict,
            &mut warnings,
        )
        .unwrap();
        assert!(
            out.hands[0].nearest_surface && out.hands[0].pairs_found >= 3 && out.hands[0].pairs.is_empty()
        );
        assert_eq!(warnings.len(), 1);
    }

    #[test]
    fn bad_input_is_an_error_naming_the_stage_or_a_fallback() {
        let f = fixture();
        let s = &f.scene;
        let config = PairsConfig::default();
        let run = |s_vis: &Mask, object: &TriMesh, contacts: &ContactOutput, hands: &[HandEntry]| {
            palmar_pairs(
                &f.model,
                &s.body_pose,
                &s.camera,
                s_vis,
                &s.object_amodal_mask,
                object,
                contacts,
                hands,
                &config,
                &mut Vec::new(),
            )
        };
        let e = run(&Mask::empty(10, 10), &s.object_camera, &f.contacts, &f.hands).unwrap_err();
        assert_eq!(e.stage, StageId::Pairs);
        assert!(e.to_string().contains("S_vis is 10×10"), "{e}");
        let e = run(&s.object_mask, &TriMesh::default(), &f.contacts, &f.hands).unwrap_err();
        assert!(e.to_string().contains("stage `pairs`: object mesh"), "{e}");
        let e = run(&s.object_mask, &s.object_camera, &f.contacts, &[]).unwrap_err();
        assert!(e.to_string().contains("bundle has 0 hands"), "{e}");
        // No contacting hand: nothing to pair.
        let none =
            ContactOutput { hands: vec![HandContact { in_contact: false, ..f.contacts.hands[0].clone() }] };
        assert!(run(&s.object_mask, &s.object_camera, &none, &f.hands).unwrap().hands.is_empty());
        // A box outside the image and an empty S_a: the fallback, no panic.
        let mut hands = f.hands.clone();
        hands[0].bbox = [-900.0, 2000.0, -100.0, 3000.0];
        assert!(run(&s.object_mask, &s.object_camera, &f.contacts, &hands).unwrap().hands[0].nearest_surface);
        // An object behind the camera projects nowhere.
        let behind = s.object_camera.translated(Vec3::new(0.0, 0.0, -10.0));
        assert!(run(&s.object_mask, &behind, &f.contacts, &f.hands).unwrap().hands[0].nearest_surface);
    }

    #[test]
    fn many_pixels_are_strided_to_the_ray_budget() {
        let f = fixture();
        let s = &f.scene;
        let (w, h) = (s.camera.width, s.camera.height);
        let all = Mask { data: vec![true; (w * h) as usize], ..Mask::empty(w, h) };
        let mut hands = f.hands.clone();
        hands[0].bbox = [0.0, 0.0, f64::from(w), f64::from(h)];
        let out = palmar_pairs(
            &f.model,
            &s.body_pose,
            &s.camera,
            &s.object_mask,
            &all,
            &s.object_camera,
            &f.contacts,
            &hands,
            &PairsConfig::default(),
            &mut Vec::new(),
        )
        .unwrap();
        let hp = &out.hands[0];
        // 640 × 480 = 307 200 px: stride 9 gives 72 × 54 = 3888 rays.
        assert_eq!(hp.ray_stride, 9);
        assert!(hp.rays_cast <= MAX_RAYS && hp.rays_cast > MAX_RAYS / 2, "{}", hp.rays_cast);
        assert!(!hp.nearest_surface);
    }
}
