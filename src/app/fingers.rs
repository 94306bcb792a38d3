//! The finger tools' maths: which fingers are selected ([`FingerSelection`]), a finger's
//! rotations as the sliders show them (curl, spread, each joint's flexion, in the anatomical
//! frames of [`crate::body::limits`]) and back, bounded by the joint limits unless the artist
//! goes past them.
//!
//! - **curl**: the mean flexion of the finger's three joints; setting it turns every joint by
//!   the same angle about its flexion axis. Its range is the mean of the joints' flexion ranges.
//! - **spread**: the abduction of the first joint (MCP, the thumb's CMC), in its range.
//! - **flexion of joint k**: that joint alone, in its range.
//!
//! Within the limits each joint's angle is clamped into its own range after the change; past
//! them nothing is clamped. The twist of every joint is kept.

use glam::{DVec3, Vec3};

use crate::body::{BodyModel, BodyPose, Finger, HandLimits, JointLimit, Side};
use crate::geometry::{MeshError, TriMesh};
use crate::metrics::contact::{SignedDistanceToMesh, contact_metrics};
use crate::pipeline::HandEdits;

/// What the finger tools act on: one finger of a hand, or the whole hand (`finger: None`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FingerSelection {
    pub side: Side,
    pub finger: Option<Finger>,
}

impl FingerSelection {
    /// The selected fingers (all five for the whole hand).
    pub fn fingers(&self) -> Vec<Finger> {
        match self.finger {
            Some(f) => vec![f],
            None => Finger::OPENPOSE_ORDER.to_vec(),
        }
    }
}

/// The limits of `finger`'s three joints (levels 1–3).
pub fn finger_limits(limits: &HandLimits, finger: Finger) -> [&JointLimit; 3] {
    let first = 3 * finger.mano_index();
    [&limits.joints[first], &limits.joints[first + 1], &limits.joints[first + 2]]
}

/// `finger`'s rotations now: edited, else those of `base` (hand assembly's pose).
pub fn current_rotations(
    hands: &HandEdits,
    model: &BodyModel,
    base: &BodyPose,
    side: Side,
    finger: Finger,
) -> [Vec3; 3] {
    hands.finger(side, finger).rotations.unwrap_or_else(|| {
        [1, 2, 3].map(|level| {
            base.rotations.get(model.hand_joint(side, finger, level)).copied().unwrap_or(Vec3::ZERO)
        })
    })
}

/// The anatomical angles (flexion, abduction, twist; radians) of each joint.
pub fn joint_angles(limits: &[&JointLimit; 3], rotations: &[Vec3; 3]) -> [DVec3; 3] {
    std::array::from_fn(|k| limits[k].angles(rotations[k].as_dvec3()))
}

/// The mean flexion of the three joints, radians.
pub fn curl(limits: &[&JointLimit; 3], rotations: &[Vec3; 3]) -> f64 {
    joint_angles(limits, rotations).iter().map(|a| a.x).sum::<f64>() / 3.0
}

/// The curl slider's range: the means of the joints' flexion bounds, radians.
pub fn curl_range(limits: &[&JointLimit; 3]) -> (f64, f64) {
    let lo = limits.iter().map(|l| l.range.flexion.0).sum::<f64>() / 3.0;
    let hi = limits.iter().map(|l| l.range.flexion.1).sum::<f64>() / 3.0;
    (lo, hi)
}

/// The first joint's abduction, radians.
pub fn spread(limits: &[&JointLimit; 3], rotations: &[Vec3; 3]) -> f64 {
    limits[0].angles(rotations[0].as_dvec3()).y
}

/// The rotations from anatomical angles, each joint clamped into its range when `clamp`.
fn compose(limits: &[&JointLimit; 3], angles: [DVec3; 3], clamp: bool) -> [Vec3; 3] {
    std::array::from_fn(|k| {
        let r = limits[k].rotation(angles[k]).as_vec3();
        if clamp { limits[k].clamp(r) } else { r }
    })
}

/// `rotations` with the curl set to `value` (radians): every joint's flexion moved by the same
/// angle.
pub fn with_curl(limits: &[&JointLimit; 3], rotations: &[Vec3; 3], value: f64, clamp: bool) -> [Vec3; 3] {
    let delta = value - curl(limits, rotations);
    let mut a = joint_angles(limits, rotations);
    for angles in &mut a {
        angles.x += delta;
    }
    compose(limits, a, clamp)
}

/// `rotations` with the first joint's abduction set to `value` (radians).
pub fn with_spread(limits: &[&JointLimit; 3], rotations: &[Vec3; 3], value: f64, clamp: bool) -> [Vec3; 3] {
    let mut a = joint_angles(limits, rotations);
    a[0].y = value;
    compose(limits, a, clamp)
}

/// `rotations` with joint `k`'s (0-based level) flexion set to `value` (radians).
pub fn with_flexion(
    limits: &[&JointLimit; 3],
    rotations: &[Vec3; 3],
    k: usize,
    value: f64,
    clamp: bool,
) -> [Vec3; 3] {
    let mut a = joint_angles(limits, rotations);
    a[k].x = value;
    compose(limits, a, clamp)
}

/// The slider range of a bound pair `(lo, hi)` (radians): the limits, or past them with 90° more
/// on each side.
pub fn slider_range(range: (f64, f64), past_limits: bool) -> (f64, f64) {
    if past_limits {
        let more = std::f64::consts::FRAC_PI_2;
        (range.0 - more, range.1 + more)
    } else {
        range
    }
}

/// One row of the per-finger table: how far refinement turned each joint and, with ground
/// truth, how far each joint is from the true one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerRow {
    pub side: Side,
    pub finger: Finger,
    /// Rotation from the refinement's start to its result per joint (levels 1–3), degrees.
    pub change_deg: [f64; 3],
    /// Distance of each joint's centre to the truth's, mm.
    pub truth_error_mm: Option<[f64; 3]>,
}

/// The per-finger table of `sides` between the refinement's `start` and `refined` poses, with the
/// `truth` pose when the bundle has one.
pub fn finger_table(
    model: &BodyModel,
    sides: &[Side],
    start: &BodyPose,
    refined: &BodyPose,
    truth: Option<&BodyPose>,
) -> Vec<FingerRow> {
    let rotation = |p: &BodyPose, j: usize| {
        glam::Quat::from_scaled_axis(p.rotations.get(j).copied().unwrap_or(Vec3::ZERO))
    };
    let refined_skel = model.forward(refined);
    let truth_skel = truth.map(|t| model.forward(t));
    let mut rows = Vec::new();
    for &side in sides {
        for finger in Finger::OPENPOSE_ORDER {
            let joints = [1, 2, 3].map(|level| model.hand_joint(side, finger, level));
            let change_deg = joints
                .map(|j| f64::from(rotation(start, j).angle_between(rotation(refined, j))).to_degrees());
            let truth_error_mm = truth_skel.as_ref().map(|t| {
                joints
                    .map(|j| 1e3 * f64::from((refined_skel.joint_position(j) - t.joint_position(j)).length()))
            });
            rows.push(FingerRow { side, finger, change_deg, truth_error_mm });
        }
    }
    rows
}

/// One finger against the object, for the per-finger table's contact columns: the metrics'
/// own definitions ([`crate::metrics::contact`]) on the finger's vertices alone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerContact {
    pub side: Side,
    pub finger: Finger,
    /// In contact as the metrics count it: a vertex inside or within
    /// [`CONTACT_TOLERANCE_MM`](crate::metrics::contact::CONTACT_TOLERANCE_MM) of the object.
    pub contact: bool,
    /// The deepest penetration of its vertices, mm (0 when none is inside).
    pub pd_max_mm: f64,
    /// Signed distance of its vertex nearest the surface, mm: positive outside (the gap to
    /// close), negative inside (then minus `pd_max_mm`).
    pub surface_distance_mm: f64,
}

/// The finger's vertices among a hand region's body vertex ids `region`: those whose summed
/// skinning weight on the finger's three joints exceeds one half (the rule of
/// [`BodyModel::hand_region`], per finger). Returns positions into `region`.
pub fn finger_vertices(model: &BodyModel, region: &[u32], side: Side, finger: Finger) -> Vec<usize> {
    let joints = [1, 2, 3].map(|level| model.hand_joint(side, finger, level));
    region
        .iter()
        .enumerate()
        .filter(|(_, v)| {
            model.weights.get(**v as usize).is_some_and(|inf| {
                inf.iter().filter(|(j, _)| joints.contains(j)).map(|(_, w)| w).sum::<f32>() > 0.5
            })
        })
        .map(|(k, _)| k)
        .collect()
}

/// The contact columns of every finger of `hand_regions` (a stage state's: side, the region's
/// posed submesh, its body vertex ids) against `object`.
pub fn finger_contacts(
    model: &BodyModel,
    hand_regions: &[(Side, TriMesh, Vec<u32>)],
    object: &TriMesh,
) -> Result<Vec<FingerContact>, MeshError> {
    let sdf = SignedDistanceToMesh::new(object)?;
    let mut rows = Vec::new();
    for (side, mesh, ids) in hand_regions {
        for finger in Finger::OPENPOSE_ORDER {
            let points: Vec<glam::Vec3> = finger_vertices(model, ids, *side, finger)
                .into_iter()
                .filter_map(|k| mesh.positions.get(k).copied())
                .collect();
            rows.push(finger_contact(*side, finger, &points, &sdf));
        }
    }
    Ok(rows)
}

/// The contact columns of one finger whose vertices are `points`.
pub fn finger_contact(
    side: Side,
    finger: Finger,
    points: &[glam::Vec3],
    sdf: &SignedDistanceToMesh,
) -> FingerContact {
    let m = contact_metrics(points, sdf);
    let surface_distance_mm = m.signed_distances_mm.iter().copied().fold(f64::INFINITY, f64::min);
    FingerContact { side, finger, contact: m.contact, pd_max_mm: m.pd_max_mm, surface_distance_mm }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_finger_table_reads_turns_and_distances_to_the_truth() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let start = BodyPose::rest(&model);
        let mut refined = start.clone();
        let j = model.hand_joint(Side::Right, Finger::Ring, 2);
        refined.set_model_joint(j, Vec3::new(0.0, 0.0, 10f32.to_radians()));
        let rows = finger_table(&model, &[Side::Right], &start, &refined, Some(&start));
        assert_eq!(rows.len(), 5);
        for row in &rows {
            for k in 0..3 {
                let turned = row.finger == Finger::Ring && k == 1;
                let want = if turned { 10.0 } else { 0.0 };
                assert!((row.change_deg[k] - want).abs() < 1e-3, "{row:?}");
                // Against the start as the truth only the joint below the turned one moved.
                let e = row.truth_error_mm.unwrap()[k];
                let moved = row.finger == Finger::Ring && k == 2;
                assert_eq!(e > 1e-3, moved, "{row:?}");
            }
        }
        // The refined pose as its own truth: no error; without truth, none given.
        let own = finger_table(&model, &[Side::Right], &start, &refined, Some(&refined));
        assert!(own.iter().all(|r| r.truth_error_mm.unwrap().iter().all(|&e| e < 1e-9)));
        assert!(finger_table(&model, &[Side::Right], &start, &refined, None)[0].truth_error_mm.is_none());
    }

    /// A finger of the rest body against a sphere placed at a known distance from its nearest
    /// vertex, then pushed in by a known depth: the columns match ρ − R per vertex.
    #[test]
    fn finger_contacts_read_the_distance_and_depth_of_a_sphere() {
        let model = BodyModel::builtin_makehuman().unwrap();
        let side = Side::Right;
        let region = model.hand_region(side);
        let rest = &model.rest_vertices;
        let mesh =
            TriMesh { positions: region.iter().map(|&v| rest[v as usize]).collect(), triangles: Vec::new() };
        let index = finger_vertices(&model, &region, side, Finger::Index);
        assert!(index.len() > 20, "the index finger has vertices: {}", index.len());
        // Every finger's vertices are its own: no vertex in two fingers.
        let mut seen = vec![false; region.len()];
        for f in Finger::OPENPOSE_ORDER {
            for k in finger_vertices(&model, &region, side, f) {
                assert!(!seen[k], "vertex {k} in two fingers");
                seen[k] = true;
            }
        }
        // The index fingertip: its vertex farthest along the finger from the wrist.
        let wrist = model.rest_joints[model.joint(crate::body::Joint::Wrist(side))];
        let tip = index
            .iter()
            .map(|&k| mesh.positions[k])
            .max_by(|a, b| (*a - wrist).length().total_cmp(&(*b - wrist).length()))
            .unwrap();
        let out = (tip - wrist).normalize();
        let radius = 0.03;
        for gap in [0.004f32, 0.012, -0.003] {
            // Centre beyond the tip so that the tip is `gap` from the sphere's surface.
            let centre = tip + out * (radius + gap);
            let object = TriMesh::icosphere(centre, radius, 5);
            let rows = finger_contacts(&model, &[(side, mesh.clone(), region.clone())], &object).unwrap();
            assert_eq!(rows.len(), 5);
            let analytic = |f: Finger| -> Vec<f64> {
                finger_vertices(&model, &region, side, f)
                    .iter()
                    .map(|&k| 1e3 * f64::from((mesh.positions[k] - centre).length() - radius))
                    .collect()
            };
            for row in &rows {
                let d = analytic(row.finger);
                let nearest = d.iter().copied().fold(f64::INFINITY, f64::min);
                let deepest = d.iter().copied().filter(|x| *x < 0.0).fold(0.0, |a: f64, x| a.max(-x));
                assert!((row.surface_distance_mm - nearest).abs() < 0.15, "{gap}: {row:?} vs {nearest}");
                assert!((row.pd_max_mm - deepest).abs() < 0.15, "{gap}: {row:?} vs {deepest}");
                if (nearest - 5.0).abs() > 0.15 {
                    assert_eq!(row.contact, nearest <= 5.0, "{gap}: {row:?}");
                }
            }
            let index_row = rows.iter().find(|r| r.finger == Finger::Index).unwrap();
            // The tip is the nearest vertex: the gap itself (within the icosphere's 0.1 mm).
            assert!((index_row.surface_distance_mm - 1e3 * f64::from(gap)).abs() < 0.15, "{index_row:?}");
            assert_eq!(index_row.contact, gap < 0.005);
            if gap < 0.0 {
                assert!((index_row.pd_max_mm + index_row.surface_distance_mm).abs() < 1e-9);
                assert!((index_row.pd_max_mm - 3.0).abs() < 0.15, "{index_row:?}");
            } else {
                assert_eq!(index_row.pd_max_mm, 0.0);
            }
        }
    }

    #[test]
    fn curl_spread_and_flexion_set_what_they_say_and_stay_in_the_limits() {
        let model = BodyModel::builtin_makehuman().unwrap();
        for side in Side::BOTH {
            let limits = HandLimits::new(&model, side);
            for finger in Finger::MANO_ORDER {
                let l = finger_limits(&limits, finger);
                let start = [Vec3::ZERO; 3];
                // Inside the limits the curl is exactly what was asked for, every joint turned
                // by the same angle, twist and spread kept.
                let r = with_curl(&l, &start, 0.4, true);
                assert!((curl(&l, &r) - 0.4).abs() < 1e-6, "{finger:?}");
                for a in joint_angles(&l, &r) {
                    assert!((a.x - 0.4).abs() < 1e-6 && a.y.abs() < 1e-6 && a.z.abs() < 1e-6);
                }
                let s = with_spread(&l, &r, 0.1, true);
                assert!((spread(&l, &s) - 0.1).abs() < 1e-6);
                assert!((curl(&l, &s) - 0.4).abs() < 1e-6);
                let f = with_flexion(&l, &s, 2, 0.7, true);
                assert!((joint_angles(&l, &f)[2].x - 0.7).abs() < 1e-6);
                assert!((joint_angles(&l, &f)[1].x - 0.4).abs() < 1e-6);
                // Beyond the range: clamped into each joint's own bound, or not when past them.
                let far = with_curl(&l, &start, 3.0, true);
                for k in 0..3 {
                    let x = joint_angles(&l, &far)[k].x;
                    assert!((x - l[k].range.flexion.1).abs() < 1e-6, "{finger:?} joint {k}: {x}");
                }
                let past = with_curl(&l, &start, 3.0, false);
                assert!((curl(&l, &past) - 3.0).abs() < 1e-5);
                let (lo, hi) = curl_range(&l);
                assert!(lo < 0.0 && hi > 1.0);
                let (plo, phi) = slider_range((lo, hi), true);
                assert!(plo < lo && phi > hi);
            }
        }
    }
}
