//! Anatomical range of motion of the 15 finger joints of a hand, as box limits in each joint's
//! anatomical frame and a smooth prior that is zero inside them.
//!
//! # The frames
//! Every finger joint's rotation is an axis-angle vector `θ` in its parent's frame, which at the
//! rest pose is the model frame (the skeleton's rest frames are unrotated,
//! [`PosedSkeleton::world_rotation`] is relative to the rest frame). Each joint's anatomical frame
//! is therefore built once from the rest pose of the SMPL-H layout:
//! - `b`, the **bone axis**: from the joint to its child joint (level 3: to the fingertip point);
//! - `n`, the **palm normal** out of the palm: `(t × f_p)` for the right hand and its mirror for
//!   the left, `f_p` the wrist → middle-knuckle direction, `t` the pinky → index direction made
//!   orthogonal to it (the palm frame `synth::grasp` poses grasps in, from the hand keypoints);
//! - the **flexion axis** `e_f = normalise(b × n)`: a positive rotation about it curls the bone
//!   toward the palm (`e_f × b ∝ n − (n·b) b`);
//! - the **abduction axis** `e_a = ±normalise(b × e_f)`, signed so that a positive rotation turns
//!   the bone toward the thumb side (radial deviation) on either hand;
//! - the **twist axis** `e_t = b` (axial rotation, pronation/supination of the segment).
//!
//! The anatomical angles of `θ` are its components on these axes, `(θ·e_f, θ·e_a, θ·e_t)`: the
//! exponential coordinates of the rotation in the anatomical frame. For a rotation about one of
//! the axes they are the exact joint angle; for combined motions they are the first-order angles
//! (at 90° of flexion with 20° of abduction the Euler angles differ from them by under 2°). They
//! are linear in `θ`, so the prior's gradient is exact and cheap.
//!
//! # The ranges
//! Degrees, (lower, upper) per axis, positive = flexion / radial abduction; sources:
//! AAOS, *Joint Motion: Method of Measuring and Recording* (American Academy of Orthopaedic
//! Surgeons, 1965), the average ranges of its table (MCP flexion 90°, hyperextension up to 45°;
//! PIP 100°; DIP 90°, hyperextension 10°; thumb MCP flexion 50°; thumb IP flexion 80°,
//! hyperextension 20°; thumb CMC flexion 15°, extension 20°, palmar abduction 70°);
//! Hume, Gellman, McKellop, Brumfield, "Functional range of motion of the joints of the hand",
//! *J. Hand Surg.* 15A(2):240–243, 1990 (active maxima: MCP 100°, PIP 105°, DIP 85°, thumb MCP
//! 56°, thumb IP 73°); Kapandji, *The Physiology of the Joints*, vol. 1 (MCP lateral motion
//! about ±20–30° in extension, none at the interphalangeal hinges, a few degrees of passive
//! axial play).
//!
//! | joint | flexion | abduction | twist |
//! | --- | --- | --- | --- |
//! | finger MCP (level 1) | −30 … 100 | −25 … 25 | −10 … 10 |
//! | finger PIP (level 2) | −5 … 110 | −5 … 5 | −5 … 5 |
//! | finger DIP (level 3) | −10 … 100 | −5 … 5 | −5 … 5 |
//! | thumb CMC (level 1) | −25 … 60 | −40 … 70 | −30 … 30 |
//! | thumb MCP (level 2) | −10 … 60 | −10 … 10 | −10 … 10 |
//! | thumb IP (level 3) | −20 … 100 | −5 … 5 | −5 … 5 |
//!
//! Each upper flexion bound is the larger of the two tables' values (the functional maxima are
//! active motion; passive flexion goes further) rounded up, so that no real grasp is outside.
//! The distal joints' bounds (DIP, thumb IP: 90° and 80° in the tables) are raised to 100°, the
//! most `synth::grasp` flexes any joint (about `e_f` exactly); it flexes no joint past its upper
//! bound here, so no true synthetic grasp is pulled by the prior (a test checks every shipped
//! object's).
//! The thumb CMC is a saddle joint whose axes are not those of the fingers; its box is wide, in
//! the spirit of the tables' combined flexion–abduction arc, and only keeps it from twisting or
//! bending backward grossly. "No twist" at the hinges is a ±5° band rather than zero, so a pose
//! inside it costs nothing.
//!
//! # The prior
//! `P(θ) = Σ_axes ([x − hi]₊² + [lo − x]₊²)`, `x` the anatomical angle (radians): zero with a zero
//! gradient inside the box, continuously differentiable everywhere, quadratic outside.
//! [`HandLimits::prior`] returns it with `∇_θ P = Σ_axes P'(x) e`.
//!
//! [`PosedSkeleton::world_rotation`]: super::PosedSkeleton::world_rotation

use glam::{DVec3, Vec3};

use super::layout::{Finger, HandJoint, NUM_HAND_JOINTS, Side};
use super::{BodyModel, BodyPose};

/// Range of one joint along its three anatomical axes, radians, `(lower, upper)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointRange {
    pub flexion: (f64, f64),
    pub abduction: (f64, f64),
    pub twist: (f64, f64),
}

impl JointRange {
    const fn deg(f: (f64, f64), a: (f64, f64), t: (f64, f64)) -> Self {
        const K: f64 = std::f64::consts::PI / 180.0;
        Self { flexion: (f.0 * K, f.1 * K), abduction: (a.0 * K, a.1 * K), twist: (t.0 * K, t.1 * K) }
    }

    /// The three ranges in axis order (flexion, abduction, twist).
    pub fn axes(&self) -> [(f64, f64); 3] {
        [self.flexion, self.abduction, self.twist]
    }

    /// The published range of motion of `joint` (see the module table).
    pub const fn of(finger: Finger, level: u8) -> Self {
        match (finger, level) {
            (Finger::Thumb, 1) => Self::deg((-25.0, 60.0), (-40.0, 70.0), (-30.0, 30.0)),
            (Finger::Thumb, 2) => Self::deg((-10.0, 60.0), (-10.0, 10.0), (-10.0, 10.0)),
            (Finger::Thumb, _) => Self::deg((-20.0, 100.0), (-5.0, 5.0), (-5.0, 5.0)),
            (_, 1) => Self::deg((-30.0, 100.0), (-25.0, 25.0), (-10.0, 10.0)),
            (_, 2) => Self::deg((-5.0, 110.0), (-5.0, 5.0), (-5.0, 5.0)),
            (_, _) => Self::deg((-10.0, 100.0), (-5.0, 5.0), (-5.0, 5.0)),
        }
    }
}

/// The anatomical axes along which a joint has no active motion of its own (flexion,
/// abduction, twist): the interphalangeal joints (PIP, DIP, thumb IP) are hinges, neither
/// abducting nor twisting; the MCP joints (thumb MCP included) abduct but do not twist; the
/// thumb's CMC saddle joint has none (Kapandji, vol. 1). [`JointLimit::hinge`] pulls these axes
/// toward zero, inside the box of [`JointRange`] too.
pub const fn hinge_axes(finger: Finger, level: u8) -> [bool; 3] {
    match (finger, level) {
        (Finger::Thumb, 1) => [false, false, false],
        (_, 1) | (Finger::Thumb, 2) => [false, false, true],
        _ => [false, true, true],
    }
}

/// One joint's anatomical frame (unit axes in its parent's rest frame) and its range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimit {
    pub joint: HandJoint,
    /// Model joint index.
    pub model_joint: usize,
    /// Flexion, abduction and twist axes (orthonormal).
    pub axes: [DVec3; 3],
    pub range: JointRange,
}

impl JointLimit {
    /// The anatomical angles `(flexion, abduction, twist)` of the axis-angle rotation `theta`.
    pub fn angles(&self, theta: DVec3) -> DVec3 {
        DVec3::new(theta.dot(self.axes[0]), theta.dot(self.axes[1]), theta.dot(self.axes[2]))
    }

    /// The rotation with the given anatomical angles.
    pub fn rotation(&self, angles: DVec3) -> DVec3 {
        angles.x * self.axes[0] + angles.y * self.axes[1] + angles.z * self.axes[2]
    }

    /// `theta` with each anatomical angle clamped into its range (the nearest rotation inside the
    /// box in these coordinates).
    pub fn clamp(&self, theta: Vec3) -> Vec3 {
        let a = self.angles(theta.as_dvec3());
        let r = self.range.axes();
        let c = DVec3::new(a.x.clamp(r[0].0, r[0].1), a.y.clamp(r[1].0, r[1].1), a.z.clamp(r[2].0, r[2].1));
        self.rotation(c).as_vec3()
    }

    /// The hinge prior `H(θ) = Σ x_k²` over the joint's [`hinge_axes`] (its angles that no
    /// muscle drives), and `∇_θ H = Σ 2 x_k e_k`. Unlike [`JointLimit::prior`] it has no dead
    /// band: a twist of 3° at a PIP joint costs `(3°)²`.
    pub fn hinge(&self, theta: DVec3) -> (f64, DVec3) {
        let a = self.angles(theta);
        let mask = hinge_axes(self.joint.finger, self.joint.level);
        let mut value = 0.0;
        let mut grad = DVec3::ZERO;
        for k in 0..3 {
            if mask[k] {
                value += a[k] * a[k];
                grad += (2.0 * a[k]) * self.axes[k];
            }
        }
        (value, grad)
    }

    /// `P(θ)` and `∇_θ P` (see the module docs).
    pub fn prior(&self, theta: DVec3) -> (f64, DVec3) {
        let a = self.angles(theta);
        let mut value = 0.0;
        let mut grad = DVec3::ZERO;
        for (k, (lo, hi)) in self.range.axes().into_iter().enumerate() {
            let x = a[k];
            let excess = if x > hi {
                x - hi
            } else if x < lo {
                x - lo
            } else {
                continue;
            };
            value += excess * excess;
            grad += (2.0 * excess) * self.axes[k];
        }
        (value, grad)
    }
}

/// The 15 finger joints' limits of one hand of a body model, in MANO order.
#[derive(Clone, Debug, PartialEq)]
pub struct HandLimits {
    pub side: Side,
    pub joints: [JointLimit; NUM_HAND_JOINTS],
}

impl HandLimits {
    /// The frames of `side`'s finger joints from `model`'s rest pose (see the module docs).
    pub fn new(model: &BodyModel, side: Side) -> Self {
        let skel = model.forward(&BodyPose::rest(model));
        let kp = model.hand_keypoints(&skel, side);
        let (wrist, index1, middle1, pinky1) = (kp[0], kp[5], kp[9], kp[17]);
        let fingers = (middle1 - wrist).normalize_or(Vec3::NEG_Y).as_dvec3();
        let across = (index1 - pinky1).as_dvec3();
        let thumb_side = (across - across.dot(fingers) * fingers).normalize_or(DVec3::Z);
        let back = fingers.cross(thumb_side);
        let normal = match side {
            Side::Right => -back,
            Side::Left => back,
        };
        let joints = std::array::from_fn(|i| {
            let joint = HandJoint::from_mano_index(side, i).expect("i < 15");
            let j = model.hand_joint(side, joint.finger, joint.level);
            let child = model.parents.iter().position(|&p| p == Some(j));
            let end = child.map_or_else(
                || model.point_position(&skel, model.fingertip(side, joint.finger)),
                |c| skel.joint_position(c),
            );
            let bone = (end - skel.joint_position(j)).as_dvec3().normalize_or(fingers);
            let flexion = bone.cross(normal).normalize_or(thumb_side);
            let mut abduction = bone.cross(flexion).normalize_or(normal);
            // Positive abduction turns the bone toward the thumb side.
            if abduction.cross(bone).dot(thumb_side) < 0.0 {
                abduction = -abduction;
            }
            JointLimit {
                joint,
                model_joint: j,
                axes: [flexion, abduction, bone],
                range: JointRange::of(joint.finger, joint.level),
            }
        });
        Self { side, joints }
    }

    /// The prior summed over the hand's finger joints of `pose`, with the gradient per joint (MANO
    /// order) with respect to its axis-angle vector.
    pub fn prior(&self, pose: &BodyPose) -> (f64, [DVec3; NUM_HAND_JOINTS]) {
        let mut total = 0.0;
        let grads = std::array::from_fn(|i| {
            let l = &self.joints[i];
            let theta = pose.rotations.get(l.model_joint).copied().unwrap_or(Vec3::ZERO).as_dvec3();
            let (v, g) = l.prior(theta);
            total += v;
            g
        });
        (total, grads)
    }

    /// `pose` with every finger joint of the hand clamped into its range.
    pub fn clamp(&self, pose: &mut BodyPose) {
        for l in &self.joints {
            if let Some(r) = pose.rotations.get_mut(l.model_joint) {
                *r = l.clamp(*r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::Joint;

    fn model() -> BodyModel {
        BodyModel::builtin_makehuman().unwrap()
    }

    #[test]
    fn frames_are_orthonormal_and_flexion_curls_toward_the_palm() {
        let model = model();
        for side in Side::BOTH {
            let limits = HandLimits::new(&model, side);
            let skel = model.forward(&BodyPose::rest(&model));
            let kp = model.hand_keypoints(&skel, side);
            let palm_centre = (kp[0] + kp[5] + kp[9] + kp[13] + kp[17]) / 5.0;
            for l in &limits.joints {
                for a in 0..3 {
                    assert!((l.axes[a].length() - 1.0).abs() < 1e-9);
                    for b in a + 1..3 {
                        assert!(l.axes[a].dot(l.axes[b]).abs() < 1e-9, "{:?}", l.joint);
                    }
                }
                if l.joint.finger == Finger::Thumb {
                    continue;
                }
                // Flexing the MCP by 60° brings the fingertip nearer the palm's centre line on
                // the palmar side: the tip moves along the palm normal.
                let mut pose = BodyPose::rest(&model);
                let tip = |pose: &BodyPose| {
                    let s = model.forward(pose);
                    model.point_position(&s, model.fingertip(side, l.joint.finger))
                };
                let t0 = tip(&pose);
                pose.set_model_joint(l.model_joint, l.rotation(DVec3::new(1.0, 0.0, 0.0)).as_vec3());
                let t1 = tip(&pose);
                let normal = {
                    let f = (kp[9] - kp[0]).normalize();
                    let across = kp[5] - kp[17];
                    let t = (across - across.dot(f) * f).normalize();
                    match side {
                        Side::Right => t.cross(f),
                        Side::Left => f.cross(t),
                    }
                };
                assert!((t1 - t0).dot(normal) > 0.0, "{side:?} {:?}: flexion goes dorsal", l.joint);
                // Positive abduction moves the tip toward the thumb side (index side).
                let mut pose = BodyPose::rest(&model);
                pose.set_model_joint(l.model_joint, l.rotation(DVec3::new(0.0, 0.3, 0.0)).as_vec3());
                let t2 = tip(&pose);
                assert!((t2 - t0).dot(kp[5] - kp[17]) > 0.0, "{side:?} {:?}", l.joint);
                let _ = palm_centre;
            }
        }
        let _ = Joint::Pelvis;
    }

    #[test]
    fn inside_the_limits_the_prior_and_its_gradient_are_zero() {
        let limits = HandLimits::new(&model(), Side::Right);
        for l in &limits.joints {
            let r = l.range.axes();
            // The box's centre, and points just inside each face.
            let mid = DVec3::new(0.5 * (r[0].0 + r[0].1), 0.5 * (r[1].0 + r[1].1), 0.5 * (r[2].0 + r[2].1));
            let mut probes = vec![mid];
            for k in 0..3 {
                for end in [r[k].0, r[k].1] {
                    let mut a = mid;
                    a[k] = 0.999 * end + 0.001 * mid[k];
                    probes.push(a);
                }
            }
            for a in probes {
                let (v, g) = l.prior(l.rotation(a));
                assert_eq!((v, g), (0.0, DVec3::ZERO), "{:?} at {a}", l.joint);
                let theta = l.rotation(a).as_vec3();
                assert!((l.clamp(theta) - theta).length() < 1e-6);
            }
        }
        let (v, g) = limits.prior(&BodyPose::rest(&model()));
        assert_eq!(v, 0.0);
        assert!(g.iter().all(|g| *g == DVec3::ZERO));
    }

    #[test]
    fn each_limit_pulls_a_pose_pushed_past_it_back() {
        let limits = HandLimits::new(&model(), Side::Left);
        for l in &limits.joints {
            for k in 0..3 {
                for (end, dir) in [(l.range.axes()[k].0, -1.0), (l.range.axes()[k].1, 1.0)] {
                    let mut a = DVec3::ZERO;
                    a[k] = end + dir * 0.2;
                    let theta = l.rotation(a);
                    let (v, g) = l.prior(theta);
                    assert!((v - 0.04).abs() < 1e-9, "{:?} axis {k}: {v}", l.joint);
                    // A gradient step goes back toward the box along that axis only.
                    let step = l.angles(theta - 0.1 * g);
                    assert!((step[k] - end).abs() < (a[k] - end).abs(), "{:?} axis {k}", l.joint);
                    for o in (0..3).filter(|&o| o != k) {
                        assert!(step[o].abs() < 1e-9);
                    }
                    // The clamp lands on the bound.
                    let c = l.angles(l.clamp(theta.as_vec3()).as_dvec3());
                    assert!((c[k] - end).abs() < 1e-5, "{:?} axis {k}: {} vs {end}", l.joint, c[k]);
                }
            }
        }
    }

    /// The synthetic true grasps (`synth::grasp`, fingers closed about `e_f`) of every shipped
    /// object are inside the ranges: the prior never pulls a true grasp. (The lemon and the
    /// domino once closed the thumb's MCP to 100°, 40° past its range.)
    #[test]
    fn true_synthetic_grasps_are_inside_the_limits() {
        use crate::synth::noise::NoisePreset;
        use crate::synth::scene::{BUILTIN_OBJECTS, HandsChoice, SynthOptions, generate};
        let model = model();
        for (object, seed) in BUILTIN_OBJECTS.iter().zip(1..).map(|(o, s)| (o.name, s)) {
            let options = SynthOptions {
                object: object.into(),
                seed,
                hands: HandsChoice::Right,
                noise: NoisePreset::None,
                pose_init: true,
                amodal: true,
            };
            let s = generate(&model, &options).unwrap();
            let limits = HandLimits::new(&model, Side::Right);
            for l in &limits.joints {
                let theta = s.body_pose.rotations[l.model_joint].as_dvec3();
                let a = l.angles(theta);
                let (v, _) = l.prior(theta);
                eprintln!(
                    "{object} {:?} {}: angles {:.1?} deg, prior {v:.2e}",
                    l.joint.finger,
                    l.joint.level,
                    a * 57.2958
                );
                assert!(
                    v < 1e-4,
                    "{object}: {:?} level {} at {a} (prior {v})",
                    l.joint.finger,
                    l.joint.level
                );
            }
        }
    }

    #[test]
    fn the_hinge_prior_is_zero_for_flexion_and_pulls_twist_back() {
        let limits = HandLimits::new(&model(), Side::Right);
        let mut rng = crate::math::Rng::new(5);
        for l in &limits.joints {
            let mask = hinge_axes(l.joint.finger, l.joint.level);
            // Pure flexion (and abduction where the joint has its own) costs nothing.
            let free = l.rotation(DVec3::new(1.2, if mask[1] { 0.0 } else { 0.2 }, 0.0));
            let (v, g) = l.hinge(free);
            assert!(v.abs() < 1e-12 && g.length() < 1e-12, "{:?}: {v} {g}", l.joint);
            if mask[2] {
                let twisted = l.rotation(DVec3::new(1.2, 0.0, 0.1));
                let (v, g) = l.hinge(twisted);
                assert!((v - 0.01).abs() < 1e-9 && g.dot(l.axes[2]) > 0.0, "{:?}: {v} {g}", l.joint);
            }
            for _ in 0..4 {
                let theta =
                    DVec3::new(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0));
                let (_, g) = l.hinge(theta);
                for c in 0..3 {
                    let mut e = DVec3::ZERO;
                    e[c] = 1e-6;
                    let fd = (l.hinge(theta + e).0 - l.hinge(theta - e).0) / 2e-6;
                    assert!((fd - g[c]).abs() < 1e-6 * (1.0 + g[c].abs()), "{:?}: {fd} vs {}", l.joint, g[c]);
                }
            }
        }
    }

    #[test]
    fn the_gradient_matches_finite_differences() {
        let limits = HandLimits::new(&model(), Side::Right);
        let mut rng = crate::math::Rng::new(11);
        for l in &limits.joints {
            for _ in 0..8 {
                let theta =
                    DVec3::new(rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0));
                let (_, g) = l.prior(theta);
                let h = 1e-6;
                for c in 0..3 {
                    let mut e = DVec3::ZERO;
                    e[c] = h;
                    let fd = (l.prior(theta + e).0 - l.prior(theta - e).0) / (2.0 * h);
                    assert!((fd - g[c]).abs() < 1e-6 * (1.0 + g[c].abs()), "{:?}: {fd} vs {}", l.joint, g[c]);
                }
            }
        }
    }
}
