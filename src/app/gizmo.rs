//! Picking a finger joint in the 3D view and the rotate gizmo drawn over it, as plain maths on
//! the camera the view was painted with (pixels of its target): which joint a click is on
//! ([`pick_joint`]), the gizmo's rings ([`joint_rings`]: the flexion ring, and for a finger's
//! first joint the spread ring, each in the plane perpendicular to its anatomical axis), which
//! ring a press grabs ([`grab_ring`]) and the angle a drag turns ([`drag_angle`]).
//!
//! The angles themselves stay the finger tools' ([`super::fingers`]): a drag sets the joint's
//! flexion or the finger's spread through `with_flexion` / `with_spread`, so the gizmo and the
//! sliders agree and both are bounded by [`crate::body::limits`].

use glam::{DQuat, DVec3, Mat3, Vec2, Vec3};

use crate::body::{BodyModel, Finger, JointLimit, PosedSkeleton, Side};
use crate::geometry::TriMesh;
use crate::render::Camera;

/// One finger joint of one hand: `level` 1 (MCP; the thumb's CMC) to 3 (DIP; the thumb's IP).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct JointId {
    pub side: Side,
    pub finger: Finger,
    pub level: u8,
}

impl JointId {
    /// The joint's anatomical name.
    pub fn name(&self) -> &'static str {
        match (self.finger, self.level) {
            (Finger::Thumb, 1) => "CMC",
            (Finger::Thumb, 2) | (_, 1) => "MCP",
            (Finger::Thumb, _) => "IP",
            (_, 2) => "PIP",
            _ => "DIP",
        }
    }

    /// The label the view draws beside the joint, e.g. "right index PIP".
    pub fn label(&self) -> String {
        format!("{} {} {}", self.side.name(), self.finger.name(), self.name())
    }
}

/// What a ring of the gizmo turns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handle {
    /// The joint's flexion.
    Flexion,
    /// The finger's spread (abduction of its first joint).
    Spread,
}

/// The finger joints of the hands `sides` of `skel` with their positions (world = the views'
/// camera frame).
pub fn finger_joints(model: &BodyModel, skel: &PosedSkeleton, sides: &[Side]) -> Vec<(JointId, Vec3)> {
    let mut out = Vec::with_capacity(15 * sides.len());
    for &side in sides {
        for finger in Finger::OPENPOSE_ORDER {
            for level in 1..=3u8 {
                let j = model.hand_joint(side, finger, level);
                out.push((JointId { side, finger, level }, skel.joint_position(j)));
            }
        }
    }
    out
}

/// Depth slack behind the first surface hit by a click's ray within which a joint still counts
/// as seen, metres: joints sit inside the finger, a finger's thickness below its skin.
pub const OCCLUSION_SLACK_M: f32 = 0.02;

/// Screen distances closer than this are a tie the nearer joint wins, pixels.
const TIE_PX: f32 = 1.0;

/// The joint of `joints` (world positions) under a click at `click_px` (target pixels) of a view
/// seen by `camera`: the one whose projection is nearest, within `radius_px`, among those not
/// behind the camera nor hidden behind `occluders` (a joint more than [`OCCLUSION_SLACK_M`]
/// behind the first surface the click's ray meets is hidden); on a tie the nearest in depth.
pub fn pick_joint(
    camera: &Camera,
    joints: &[(JointId, Vec3)],
    click_px: Vec2,
    radius_px: f32,
    occluders: &[&TriMesh],
) -> Option<JointId> {
    let near: Vec<(JointId, Vec3, f32, f32)> = joints
        .iter()
        .filter_map(|&(id, p)| {
            let depth = camera.camera_from_world.transform_point3(p).z;
            let d = camera.pixel_from_world(p)?.distance(click_px);
            (d <= radius_px && depth > 0.0).then_some((id, p, d, depth))
        })
        .collect();
    if near.is_empty() {
        // Most of a view is far from every joint: no ray cast for a hover there.
        return None;
    }
    let (eye, dir) = ray_through(camera, click_px);
    let surface = occluders.iter().filter_map(|m| first_hit(m, eye, dir)).min_by(f32::total_cmp);
    let candidates: Vec<(JointId, f32, f32)> = near
        .into_iter()
        .filter(|&(_, p, _, _)| surface.is_none_or(|s| (p - eye).dot(dir) <= s + OCCLUSION_SLACK_M))
        .map(|(id, _, d, depth)| (id, d, depth))
        .collect();
    let nearest = candidates.iter().map(|c| c.1).min_by(f32::total_cmp)?;
    candidates.iter().filter(|c| c.1 <= nearest + TIE_PX).min_by(|a, b| a.2.total_cmp(&b.2)).map(|c| c.0)
}

/// The ray (origin, unit direction; world) of `camera` through target pixel `px`.
pub fn ray_through(camera: &Camera, px: Vec2) -> (Vec3, Vec3) {
    let world_from_camera = camera.camera_from_world.inverse();
    let d_camera = Vec3::new((px.x - camera.cx) / camera.fx, (px.y - camera.cy) / camera.fy, 1.0);
    let eye = Vec3::from(world_from_camera.translation);
    (eye, world_from_camera.transform_vector3(d_camera).normalize())
}

/// The distance along the ray `(origin, unit dir)` to its first hit on `mesh`, if any
/// (Möller–Trumbore on every triangle: a click is rare, and a hand is a few thousand triangles).
fn first_hit(mesh: &TriMesh, origin: Vec3, dir: Vec3) -> Option<f32> {
    let mut best: Option<f32> = None;
    for t in &mesh.triangles {
        let [Some(&a), Some(&b), Some(&c)] = t.map(|i| mesh.positions.get(i as usize)) else { continue };
        let (e1, e2) = (b - a, c - a);
        let p = dir.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-12 {
            continue;
        }
        let inv = 1.0 / det;
        let s = origin - a;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            continue;
        }
        let q = s.cross(e1);
        let v = dir.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            continue;
        }
        let dist = e2.dot(q) * inv;
        if dist > 0.0 && best.is_none_or(|b| dist < b) {
            best = Some(dist);
        }
    }
    best
}

/// A ring of the gizmo: a circle about `centre` in the plane perpendicular to `axis`, whose
/// angle `φ` runs the way a positive turn about `axis` does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ring {
    pub handle: Handle,
    pub centre: Vec3,
    /// Unit axis, world.
    pub axis: Vec3,
    /// Unit vector in the ring's plane where `φ = 0`.
    pub start: Vec3,
    /// Metres.
    pub radius: f32,
}

impl Ring {
    /// The ring's point at angle `phi`.
    pub fn point(&self, phi: f32) -> Vec3 {
        let v = self.axis.cross(self.start);
        self.centre + self.radius * (phi.cos() * self.start + phi.sin() * v)
    }

    /// `n` points around the ring projected by `camera` (`None` behind it), from `φ = 0`.
    pub fn screen_points(&self, camera: &Camera, n: usize) -> Vec<Option<Vec2>> {
        (0..n)
            .map(|k| camera.pixel_from_world(self.point(std::f32::consts::TAU * k as f32 / n as f32)))
            .collect()
    }

    /// How fast the ring's point at `phi` moves on screen as the ring turns about its axis,
    /// pixels per radian (a central difference of the projection).
    pub fn screen_tangent(&self, camera: &Camera, phi: f32) -> Option<Vec2> {
        let h = 1e-3;
        let a = camera.pixel_from_world(self.point(phi - h))?;
        let b = camera.pixel_from_world(self.point(phi + h))?;
        Some((b - a) / (2.0 * h))
    }
}

/// Radius of the flexion ring on screen, points; the spread ring is [`SPREAD_RING_SCALE`] times
/// larger so that both can be grabbed.
pub const RING_RADIUS_PT: f32 = 34.0;
pub const SPREAD_RING_SCALE: f32 = 1.35;

/// The world axis about which increasing anatomical angle `k` of `limit` turns joint `j` of
/// `skel`: the change of the joint's rotation, `exp(θ + ε a_k) exp(θ)⁻¹`, in its parent's frame,
/// turned into the world by the parent's rotation.
fn world_axis(model: &BodyModel, skel: &PosedSkeleton, limit: &JointLimit, k: usize) -> Vec3 {
    let j = limit.model_joint;
    let theta = skel.axis_angles[j].as_dvec3();
    let eps = 1e-5;
    let q0 = DQuat::from_scaled_axis(theta);
    let q1 = DQuat::from_scaled_axis(theta + eps * limit.axes[k]);
    let local: DVec3 = (q1 * q0.inverse()).to_scaled_axis() / eps;
    let parent = model.parents[j].map_or(Mat3::IDENTITY, |p| skel.world_rotation(p));
    (parent * local.as_vec3()).normalize_or(Vec3::X)
}

/// The gizmo's rings for `joint` of `skel` (the shown pose), whose limits are `limit`, sized for
/// `camera`: its flexion ring, `radius_px` on screen, and the spread ring for a finger's first
/// joint. Each ring starts (`φ = 0`) where the bone to the next joint crosses it.
pub fn joint_rings(
    model: &BodyModel,
    skel: &PosedSkeleton,
    joint: JointId,
    limit: &JointLimit,
    camera: &Camera,
    radius_px: f32,
) -> Vec<Ring> {
    let j = limit.model_joint;
    let centre = skel.joint_position(j);
    let depth = camera.camera_from_world.transform_point3(centre).z.max(camera.near);
    let radius = radius_px * depth / camera.fy;
    let child = model.parents.iter().position(|&p| p == Some(j));
    let bone = child.map_or_else(
        || model.point_position(skel, model.fingertip(joint.side, joint.finger)) - centre,
        |c| skel.joint_position(c) - centre,
    );
    let ring = |handle, k: usize, radius: f32| {
        let axis = world_axis(model, skel, limit, k);
        let start = (bone - bone.dot(axis) * axis).normalize_or(axis.any_orthonormal_vector());
        Ring { handle, centre, axis, start, radius }
    };
    let mut rings = vec![ring(Handle::Flexion, 0, radius)];
    if joint.level == 1 {
        rings.push(ring(Handle::Spread, 1, SPREAD_RING_SCALE * radius));
    }
    rings
}

/// Where a press grabbed a ring.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grab {
    pub handle: Handle,
    /// The grabbed point on the ring, target pixels.
    pub at_px: Vec2,
    /// [`Ring::screen_tangent`] there, pixels per radian.
    pub tangent_px: Vec2,
}

/// Segments per ring, drawn and hit-tested.
pub const RING_SEGMENTS: usize = 72;

/// The ring of `rings` nearest to a press at `press_px` (target pixels), within `tolerance_px`
/// of its projected outline, and where on it.
pub fn grab_ring(camera: &Camera, rings: &[Ring], press_px: Vec2, tolerance_px: f32) -> Option<Grab> {
    let n = RING_SEGMENTS;
    let mut best: Option<(f32, Grab)> = None;
    for ring in rings {
        let points = ring.screen_points(camera, n);
        for k in 0..n {
            let (Some(a), Some(b)) = (points[k], points[(k + 1) % n]) else { continue };
            let ab = b - a;
            let t = ((press_px - a).dot(ab) / ab.length_squared().max(1e-9)).clamp(0.0, 1.0);
            let d = (a + t * ab).distance(press_px);
            if d > tolerance_px || best.is_some_and(|(bd, _)| bd <= d) {
                continue;
            }
            let phi = std::f32::consts::TAU * (k as f32 + t) / n as f32;
            let Some(tangent_px) = ring.screen_tangent(camera, phi) else { continue };
            let at_px = camera.pixel_from_world(ring.point(phi)).unwrap_or(a + t * ab);
            best = Some((d, Grab { handle: ring.handle, at_px, tangent_px }));
        }
    }
    best.map(|(_, g)| g)
}

/// The smallest screen speed of a grabbed ring point the drag is divided by, pixels per radian:
/// a ring seen edge on barely moves where it is grabbed, and a short drag must not spin it.
pub const MIN_TANGENT_PX: f32 = 8.0;

/// The angle (radians) a drag of `drag` (from the press, same units as the tangent) turns a ring
/// grabbed where it moves by `tangent` per radian: the drag's component along the tangent over
/// the tangent's length, so dragging along the ring by the arc length `r θ` of a ring of screen
/// radius `r` turns it by `θ`, and dragging the other way by `−θ`.
pub fn drag_angle(drag: Vec2, tangent: Vec2) -> f64 {
    let len = tangent.length().max(MIN_TANGENT_PX);
    f64::from(drag.dot(tangent)) / f64::from(len * len)
}

#[cfg(test)]
mod tests {
    use glam::Affine3A;

    use super::*;

    /// A 640×480 camera at the world origin looking down +z (the world is its frame).
    fn camera() -> Camera {
        Camera {
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            width: 640,
            height: 480,
            near: 0.05,
            far: 10.0,
            camera_from_world: Affine3A::IDENTITY,
        }
    }

    fn id(finger: Finger, level: u8) -> JointId {
        JointId { side: Side::Right, finger, level }
    }

    /// A square of side `half`·2 at depth `z` facing the camera, centred on `(x, y)`.
    fn plate(x: f32, y: f32, z: f32, half: f32) -> TriMesh {
        let p = |dx: f32, dy: f32| Vec3::new(x + dx, y + dy, z);
        TriMesh::new(
            vec![p(-half, -half), p(half, -half), p(half, half), p(-half, half)],
            vec![[0, 1, 2], [0, 2, 3]],
        )
    }

    #[test]
    fn a_click_on_a_joints_projection_picks_it_and_far_away_picks_nothing() {
        let cam = camera();
        let joints = [
            (id(Finger::Index, 1), Vec3::new(0.0, 0.0, 0.5)),
            (id(Finger::Index, 2), Vec3::new(0.03, 0.0, 0.5)),
            (id(Finger::Middle, 1), Vec3::new(-0.02, 0.02, 0.6)),
            // Behind the camera, right on the optical axis: never picked.
            (id(Finger::Pinky, 3), Vec3::new(0.0, 0.0, -0.5)),
        ];
        for &(joint, p) in &joints[..3] {
            let px = cam.pixel_from_world(p).unwrap();
            assert_eq!(pick_joint(&cam, &joints, px, 12.0, &[]), Some(joint));
            // 8 px off is still that joint; 20 px off in an empty direction is nothing.
            assert_eq!(pick_joint(&cam, &joints, px + Vec2::new(0.0, -8.0), 12.0, &[]), Some(joint));
        }
        // Index MCP at (320, 240), PIP at (350, 240): 20 px above either is nothing.
        assert_eq!(pick_joint(&cam, &joints, Vec2::new(335.0, 215.0), 12.0, &[]), None);
        assert_eq!(pick_joint(&cam, &joints, Vec2::new(600.0, 50.0), 12.0, &[]), None);
        // Between two joints the nearer on screen wins.
        assert_eq!(pick_joint(&cam, &joints, Vec2::new(338.0, 240.0), 20.0, &[]), Some(id(Finger::Index, 2)));
    }

    #[test]
    fn ties_go_to_the_nearer_joint_and_hidden_joints_are_not_picked() {
        let cam = camera();
        // Two joints on one line of sight: the nearer one is picked.
        let near = (id(Finger::Ring, 2), Vec3::new(0.0, 0.0, 0.4));
        let far = (id(Finger::Ring, 3), Vec3::new(0.0, 0.0, 0.55));
        let click = Vec2::new(320.0, 240.0);
        assert_eq!(pick_joint(&cam, &[far, near], click, 12.0, &[]), Some(near.0));
        assert_eq!(pick_joint(&cam, &[near, far], click, 12.0, &[]), Some(near.0));
        // A joint behind a surface (10 cm in front of it) is hidden; one just below the surface
        // (as a joint sits under the skin) is not.
        let wall = plate(0.0, 0.0, 0.45, 0.05);
        assert_eq!(pick_joint(&cam, &[far], click, 12.0, &[&wall]), None);
        let under_skin = (far.0, Vec3::new(0.0, 0.0, 0.46));
        assert_eq!(pick_joint(&cam, &[under_skin], click, 12.0, &[&wall]), Some(far.0));
        // The surface only hides what is behind it along the click's ray: clicking next to it
        // (the ray misses the plate) sees the far joint.
        let beside = (far.0, Vec3::new(0.2, 0.0, 0.55));
        let px = cam.pixel_from_world(beside.1).unwrap();
        assert_eq!(pick_joint(&cam, &[beside], px, 12.0, &[&wall]), Some(far.0));
    }

    #[test]
    fn dragging_along_a_rings_tangent_by_its_arc_length_turns_it_by_that_angle() {
        let cam = camera();
        // A ring facing the camera (axis towards it), radius 50 px at 0.5 m.
        let ring = Ring {
            handle: Handle::Flexion,
            centre: Vec3::new(0.0, 0.0, 0.5),
            axis: Vec3::NEG_Z,
            start: Vec3::X,
            radius: 50.0 * 0.5 / 500.0,
        };
        let press = cam.pixel_from_world(ring.point(0.0)).unwrap();
        assert!((press - Vec2::new(370.0, 240.0)).length() < 1e-3);
        let grab = grab_ring(&cam, &[ring], press + Vec2::new(3.0, 0.0), 6.0).expect("grabbed");
        assert_eq!(grab.handle, Handle::Flexion);
        assert!((grab.tangent_px.length() - 50.0).abs() < 0.05, "{:?}", grab.tangent_px);
        // A positive turn about −z (towards the camera) is counter-clockwise as the camera sees
        // it: with +y down, the point at +x moves up on screen.
        assert!(grab.tangent_px.y < 0.0 && grab.tangent_px.x.abs() < 0.05);
        let unit = grab.tangent_px.normalize();
        for theta in [0.1f64, 0.4, -0.25] {
            let drag = unit * (50.0 * theta as f32);
            assert!((drag_angle(drag, grab.tangent_px) - theta).abs() < 1e-3, "{theta}");
            // Across the tangent nothing turns.
            let across = Vec2::new(-unit.y, unit.x) * 30.0;
            assert!((drag_angle(drag + across, grab.tangent_px) - theta).abs() < 1e-3);
        }
        // The turned ring's point lands where the drag went (to first order).
        let theta = 0.05;
        let moved = cam.pixel_from_world(ring.point(theta)).unwrap();
        assert!((drag_angle(moved - grab.at_px, grab.tangent_px) - f64::from(theta)).abs() < 1e-3);
        // Too far from the outline grabs nothing; near the other side grabs the far point.
        assert!(grab_ring(&cam, &[ring], Vec2::new(320.0, 240.0), 6.0).is_none());
        let other = grab_ring(&cam, &[ring], Vec2::new(270.0, 240.0), 6.0).unwrap();
        assert!(other.tangent_px.y > 0.0, "the opposite side moves the other way");
    }

    #[test]
    fn the_rings_turn_the_joint_the_way_its_angles_grow() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let pose = crate::body::BodyPose::rest(&model);
        let skel = model.forward(&pose);
        let side = Side::Right;
        let limits = crate::body::HandLimits::new(&model, side);
        let finger = Finger::Index;
        let l = super::super::fingers::finger_limits(&limits, finger);
        // A camera 40 cm in front of the hand, looking at it.
        let centre = skel.joint_position(l[0].model_joint);
        let eye = centre + Vec3::new(0.0, 0.0, -0.4);
        let cam = Camera { camera_from_world: Affine3A::from_translation(-eye), ..camera() };
        let joint = JointId { side, finger, level: 1 };
        let rings = joint_rings(&model, &skel, joint, l[0], &cam, 30.0);
        assert_eq!(rings.len(), 2, "a first joint has a flexion and a spread ring");
        let pip = JointId { level: 2, ..joint };
        assert_eq!(joint_rings(&model, &skel, pip, l[1], &cam, 30.0).len(), 1);
        for (ring, k) in rings.iter().zip([0usize, 1]) {
            // Turning the joint's angle k by a small angle moves the next joint as turning about
            // the ring's axis does.
            let child = skel.joint_position(l[1].model_joint);
            let mut bent = pose.clone();
            let mut angles = l[0].angles(skel.axis_angles[l[0].model_joint].as_dvec3());
            angles[k] += 0.01;
            bent.set_model_joint(l[0].model_joint, l[0].rotation(angles).as_vec3());
            let moved = model.forward(&bent).joint_position(l[1].model_joint) - child;
            let predicted = 0.01 * ring.axis.cross(child - ring.centre);
            assert!((moved - predicted).length() < 0.02 * predicted.length(), "{k}: {moved} vs {predicted}");
            assert!((ring.axis.length() - 1.0).abs() < 1e-5 && ring.start.dot(ring.axis).abs() < 1e-5);
        }
        // The flexion ring is 30 px on screen (its widest, as the camera sees it obliquely).
        let pts = rings[0].screen_points(&cam, RING_SEGMENTS);
        let c = cam.pixel_from_world(centre).unwrap();
        let r_max = pts.iter().map(|p| p.unwrap().distance(c)).fold(0.0, f32::max);
        assert!((r_max - 30.0).abs() < 3.0, "{r_max}");
    }
}
