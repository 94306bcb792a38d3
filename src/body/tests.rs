//! Tests of the body models on the built-in MakeHuman body and on synthetic SMPL-H-like models.

use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec3, Mat3, Quat, Vec3};

use super::layout::{NUM_HAND_KEYPOINTS, NUM_SMPLH_JOINTS, SMPLH_PARENTS};
use super::so3;
use super::*;
use crate::math::Rng;

fn makehuman() -> BodyModel {
    BodyModel::builtin_makehuman().expect("the built-in body loads")
}

fn asset(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets").join(rel)
}

fn random_vec(rng: &mut Rng, scale: f64) -> Vec3 {
    Vec3::new(
        rng.uniform(-scale, scale) as f32,
        rng.uniform(-scale, scale) as f32,
        rng.uniform(-scale, scale) as f32,
    )
}

fn random_pose(model: &BodyModel, rng: &mut Rng, scale: f64) -> BodyPose {
    let mut pose = BodyPose::rest(model);
    for r in &mut pose.rotations {
        *r = random_vec(rng, scale);
    }
    pose.translation = random_vec(rng, 1.0);
    pose
}

/// A small model with SMPL-H's joints in SMPL-H order, a few vertices per joint, and random shape
/// and pose blend shapes.
fn synthetic_smplh(seed: u64, with_blends: bool) -> BodyModel {
    let mut rng = Rng::new(seed);
    let nj = NUM_SMPLH_JOINTS;
    let parents: Vec<Option<usize>> = SMPLH_PARENTS.iter().map(|&p| usize::try_from(p).ok()).collect();
    let mut rest_joints = vec![Vec3::ZERO; nj];
    for j in 1..nj {
        let p = parents[j].unwrap();
        rest_joints[j] = rest_joints[p] + random_vec(&mut rng, 0.1);
    }
    let mut children = vec![Vec::new(); nj];
    for j in 1..nj {
        children[parents[j].unwrap()].push(j);
    }
    let mut rest_vertices = Vec::new();
    let mut weights = Vec::new();
    for j in 0..nj {
        for _ in 0..4 {
            rest_vertices.push(rest_joints[j] + random_vec(&mut rng, 0.03));
            let mut pairs = vec![(j as u16, 0.5 + rng.next_f64() as f32)];
            if let Some(p) = parents[j] {
                pairs.push((p as u16, rng.next_f64() as f32));
            }
            for &c in children[j].iter().take(2) {
                pairs.push((c as u16, rng.next_f64() as f32));
            }
            weights.push(Influences::top_k(pairs).unwrap().0);
        }
    }
    let nv = rest_vertices.len();
    let triangles = (0..nv as u32 - 2).map(|i| [i, i + 1, i + 2]).collect();
    let (shape_blend, pose_blend) = if with_blends {
        let nb = 3;
        let mut r = |n: usize, s: f64| (0..n).map(|_| rng.uniform(-s, s) as f32).collect::<Vec<f32>>();
        (
            Some(ShapeBlend {
                num_betas: nb,
                vertex_dirs: r(nv * 3 * nb, 0.02),
                joint_dirs: r(nj * 3 * nb, 0.02),
            }),
            Some(PoseBlend { dirs: r(nv * 3 * 9 * (nj - 1), 0.01) }),
        )
    } else {
        (None, None)
    };
    let mut fingertips = [[SkinnedPoint::Joint(0); 5]; 2];
    let smplh = SmplhMap::identity();
    for side in Side::BOTH {
        for finger in Finger::MANO_ORDER {
            let joint = smplh.get(Joint::Hand(HandJoint { side, finger, level: 3 }));
            let rest = rest_joints[joint] + Vec3::new(0.0, -0.02, 0.0);
            fingertips[side.index()][finger.mano_index()] = SkinnedPoint::Rigid { joint, rest };
        }
    }
    let model = BodyModel {
        name: "synthetic".into(),
        rest_vertices,
        triangles,
        joint_names: Joint::all().map(|j| j.name().to_string()).collect(),
        parents,
        rest_joints,
        weights,
        shape_blend,
        pose_blend,
        smplh,
        fingertips,
        mano_from_rest_hand: [Quat::IDENTITY; 2],
    };
    model.sanity_check().unwrap();
    model
}

// ---------------------------------------------------------------------------------------------
// An independent f64 forward pass, for finite differences.

fn reference_points(
    model: &BodyModel,
    rotations: &[DVec3],
    translation: DVec3,
    betas: &[f64],
    vertices: &[u32],
    points: &[SkinnedPoint],
) -> Vec<DVec3> {
    let nj = model.num_joints();
    let d = |v: Vec3| v.as_dvec3();
    let mut joints: Vec<DVec3> = model.rest_joints.iter().map(|&j| d(j)).collect();
    if let Some(s) = &model.shape_blend {
        for (j, p) in joints.iter_mut().enumerate() {
            for c in 0..3 {
                for (b, beta) in betas.iter().enumerate().take(s.num_betas) {
                    p[c] += f64::from(s.joint_dirs[(3 * j + c) * s.num_betas + b]) * beta;
                }
            }
        }
    }
    let local: Vec<DMat3> = rotations.iter().map(|r| DMat3::from_quat(DQuat::from_scaled_axis(*r))).collect();
    let mut rot = vec![DMat3::IDENTITY; nj];
    let mut pos = vec![DVec3::ZERO; nj];
    for j in 0..nj {
        match model.parents[j] {
            Some(p) => {
                rot[j] = rot[p] * local[j];
                pos[j] = rot[p] * (joints[j] - joints[p]) + pos[p];
            }
            None => {
                rot[j] = local[j];
                pos[j] = joints[j] + translation;
            }
        }
    }
    let skin = |k: usize, x: DVec3| rot[k] * (x - joints[k]) + pos[k];
    let vertex = |v: usize| -> DVec3 {
        let mut x = d(model.rest_vertices[v]);
        if let Some(s) = &model.shape_blend {
            for c in 0..3 {
                for (b, beta) in betas.iter().enumerate().take(s.num_betas) {
                    x[c] += f64::from(s.vertex_dirs[(3 * v + c) * s.num_betas + b]) * beta;
                }
            }
        }
        if let Some(pb) = &model.pose_blend {
            let nf = 9 * (nj - 1);
            for (j, r) in local.iter().enumerate().skip(1) {
                let m = *r - DMat3::IDENTITY;
                for a in 0..3 {
                    for b in 0..3 {
                        let f = m.col(b)[a];
                        for c in 0..3 {
                            x[c] += f64::from(pb.dirs[(3 * v + c) * nf + 9 * (j - 1) + 3 * a + b]) * f;
                        }
                    }
                }
            }
        }
        model.weights[v].iter().map(|(k, w)| f64::from(w) * skin(k, x)).sum()
    };
    let mut out: Vec<DVec3> = vertices.iter().map(|&v| vertex(v as usize)).collect();
    for p in points {
        out.push(match *p {
            SkinnedPoint::Joint(j) => pos[j],
            SkinnedPoint::Vertex(v) => vertex(v as usize),
            SkinnedPoint::Rigid { joint, rest } => skin(joint, d(rest)),
        });
    }
    out
}

fn to_f64(pose: &BodyPose) -> (Vec<DVec3>, DVec3, Vec<f64>) {
    (
        pose.rotations.iter().map(|r| r.as_dvec3()).collect(),
        pose.translation.as_dvec3(),
        pose.betas.iter().map(|&b| f64::from(b)).collect(),
    )
}

/// Checks `pose_vjp` and `pose_jacobian` against central differences of the f64 reference.
fn check_derivatives(
    model: &BodyModel,
    pose: &BodyPose,
    vertices: &[u32],
    points: &[SkinnedPoint],
    joints: &[usize],
) {
    let skel = model.forward(pose);
    let (rot, trans, betas) = to_f64(pose);
    // The f32 forward agrees with the f64 reference.
    let f32_points: Vec<Vec3> = vertices
        .iter()
        .map(|&v| model.posed_vertex(&skel, v as usize))
        .chain(points.iter().map(|&p| model.point_position(&skel, p)))
        .collect();
    let reference = reference_points(model, &rot, trans, &betas, vertices, points);
    for (a, b) in f32_points.iter().zip(&reference) {
        assert!((a.as_dvec3() - *b).length() < 1e-5, "forward {a} vs reference {b}");
    }

    let mut rng = Rng::new(99);
    let n = vertices.len() + points.len();
    let upstream: Vec<Vec3> = (0..n).map(|_| random_vec(&mut rng, 1.0)).collect();
    let grad = model.pose_vjp(
        &skel,
        vertices,
        &upstream[..vertices.len()],
        points,
        &upstream[vertices.len()..],
        joints,
    );
    let jac = model.pose_jacobian(&skel, vertices, points, joints);
    assert_eq!((jac.rows, jac.cols), (n, 3 * joints.len()));

    let h = 1e-6;
    let mut fd_grad = Vec::new();
    let mut max_fd = 0.0f64;
    let mut fd_jac = vec![DVec3::ZERO; n * 3 * joints.len()];
    for (p, &j) in joints.iter().enumerate() {
        for c in 0..3 {
            let mut plus = rot.clone();
            let mut minus = rot.clone();
            plus[j][c] += h;
            minus[j][c] -= h;
            let xp = reference_points(model, &plus, trans, &betas, vertices, points);
            let xm = reference_points(model, &minus, trans, &betas, vertices, points);
            let mut dl = 0.0;
            for (i, (a, b)) in xp.iter().zip(&xm).enumerate() {
                let dx = (*a - *b) / (2.0 * h);
                fd_jac[i * 3 * joints.len() + 3 * p + c] = dx;
                dl += dx.dot(upstream[i].as_dvec3());
                max_fd = max_fd.max(dx.length());
            }
            fd_grad.push(dl);
        }
    }
    let analytic: Vec<f64> = grad.rotations.iter().flat_map(|g| g.to_array().map(f64::from)).collect();
    let norm = fd_grad.iter().map(|x| x * x).sum::<f64>().sqrt();
    let err = analytic.iter().zip(&fd_grad).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
    assert!(err <= 1e-3 * norm, "VJP relative error {} (|grad| {norm})", err / norm);
    for (i, (a, b)) in analytic.iter().zip(&fd_grad).enumerate() {
        assert!((a - b).abs() <= 1e-3 * (b.abs() + 0.01 * norm), "VJP entry {i}: {a} vs {b}");
    }
    let jac_err =
        jac.data.iter().zip(&fd_jac).map(|(a, b)| (a.as_dvec3() - *b).length()).fold(0.0f64, f64::max);
    assert!(jac_err <= 1e-3 * max_fd, "Jacobian error {jac_err} (largest entry {max_fd})");
    // Translation: every point moves with it.
    let total: Vec3 = upstream.iter().sum();
    assert!((grad.translation - total).length() < 1e-4);
}

// ---------------------------------------------------------------------------------------------

#[test]
fn makehuman_loads_with_every_smplh_joint_mapped() {
    let (model, report) = BodyModel::builtin_makehuman_with_report().unwrap();
    assert_eq!(model.num_vertices(), 13_380);
    assert_eq!(model.triangles.len(), 26_756);
    assert_eq!(model.num_joints(), 53);
    model.sanity_check().unwrap();
    println!("MakeHuman skin joints (model order): {:?}", report.joint_names);
    println!(
        "unmapped: {:?}; largest dropped weight {}; weight folded from the root onto the pelvis {}",
        report.unmapped_joints, report.max_dropped_weight, report.folded_root_weight
    );
    assert_eq!(report.unmapped_joints, ["Root"]);
    let map = makehuman_name_map();
    for joint in Joint::all() {
        let index = model.joint(joint);
        assert_eq!(map.joints[&model.joint_names[index]], joint, "{joint}");
    }
    assert_eq!(model.joint_names[model.joint(Joint::Elbow(Side::Left))], "lowerarm_l");
    assert_eq!(model.joint_names[model.joint(Joint::Foot(Side::Right))], "ball_r");
    assert_eq!(
        model.parents[model.joint(Joint::Pelvis)].map(|p| model.joint_names[p].as_str()),
        Some("Root")
    );
    // The tip nodes are carried by the third finger joints.
    for side in Side::BOTH {
        for finger in Finger::MANO_ORDER {
            match model.fingertip(side, finger) {
                SkinnedPoint::Rigid { joint, .. } => assert_eq!(joint, model.hand_joint(side, finger, 3)),
                other => panic!("{side:?} {finger:?} tip is {other:?}"),
            }
        }
    }
    // Left and right are where the person's left and right are (facing +z, so left is +x).
    assert!(model.rest_joints[model.joint(Joint::Wrist(Side::Left))].x > 0.3);
    assert!(model.rest_joints[model.joint(Joint::Wrist(Side::Right))].x < -0.3);
}

#[test]
fn weights_sum_to_one() {
    let model = makehuman();
    let root = model.joint_by_name("Root").unwrap();
    for (v, inf) in model.weights.iter().enumerate() {
        assert!((inf.sum() - 1.0).abs() < 1e-5, "vertex {v}: {}", inf.sum());
        assert!(inf.iter().all(|(j, _)| j != root), "vertex {v} still on Root");
    }
}

#[test]
fn identity_pose_reproduces_the_rest_mesh() {
    let model = makehuman();
    let mesh = model.pose_mesh(&BodyPose::rest(&model));
    let file = crate::geometry::load_mesh(
        asset("makehuman_cc0/makehuman_body.glb"),
        crate::geometry::LoadOptions { weld: false },
    )
    .unwrap();
    assert_eq!(mesh.triangles, file.triangles);
    for (a, b) in mesh.positions.iter().zip(&file.positions) {
        assert!((*a - *b).length() < 1e-6, "{a} vs {b}");
    }
    assert!(mesh.positions.iter().zip(&model.rest_vertices).all(|(a, b)| (*a - *b).length() < 1e-6));
    // A pure translation moves everything by it.
    let mut pose = BodyPose::rest(&model);
    pose.translation = Vec3::new(0.1, -0.2, 3.0);
    let moved = model.pose_mesh(&pose);
    for (a, b) in moved.positions.iter().zip(&model.rest_vertices) {
        assert!((*a - *b - pose.translation).length() < 1e-5);
    }
    // The rest joints are the joints of the rest skeleton.
    let skel = model.forward(&BodyPose::rest(&model));
    for (j, p) in skel.joint_positions().iter().enumerate() {
        assert!((*p - model.rest_joints[j]).length() < 1e-6);
    }
}

#[test]
fn rotating_the_elbow_moves_only_forearm_and_hand() {
    let model = makehuman();
    let elbow = model.joint(Joint::Elbow(Side::Left));
    let wrist = model.joint(Joint::Wrist(Side::Left));
    let mut pose = BodyPose::rest(&model);
    pose.set(&model, Joint::Elbow(Side::Left), Vec3::new(0.3, 0.9, -0.2));
    let skel = model.forward(&pose);
    let posed = model.posed_vertices(&skel);
    let mut moved = 0;
    for (v, (p, r)) in posed.iter().zip(&model.rest_vertices).enumerate() {
        let on_forearm: f32 = model.weights[v]
            .iter()
            .filter(|(j, _)| model.is_ancestor_or_self(elbow, *j))
            .map(|(_, w)| w)
            .sum();
        if on_forearm == 0.0 {
            assert!((*p - *r).length() < 1e-6, "vertex {v} is not on the forearm but moved");
        } else if (*p - *r).length() > 1e-3 {
            // (Vertex 1945, on the right index finger, carries a stray 0.0006 of left middle1
            // weight in the source data and moves by a fraction of a millimetre.)
            moved += 1;
            assert!(model.rest_vertices[v].x > 0.1, "moved vertex {v} is not on the left arm");
        }
    }
    assert!(moved > 500, "only {moved} vertices moved");
    assert!((skel.joint_position(elbow) - model.rest_joints[elbow]).length() < 1e-6, "the elbow stays");
    assert!((skel.joint_position(wrist) - model.rest_joints[wrist]).length() > 0.05, "the wrist moves");
    let forearm = (model.rest_joints[wrist] - model.rest_joints[elbow]).length();
    assert!(((skel.joint_position(wrist) - skel.joint_position(elbow)).length() - forearm).abs() < 1e-5);
}

#[test]
fn bending_the_right_index_finger_moves_its_tip_by_the_finger_length() {
    let model = makehuman();
    let side = Side::Right;
    let base = model.hand_joint(side, Finger::Index, 1);
    let tip_point = model.fingertip(side, Finger::Index);
    let rest = model.forward(&BodyPose::rest(&model));
    let tip0 = model.point_position(&rest, tip_point);
    let j0 = rest.joint_position(base);
    let finger = tip0 - j0;
    // Flexion axis: across the palm, perpendicular to the finger.
    let across = model.rest_joints[base] - model.rest_joints[model.hand_joint(side, Finger::Pinky, 1)];
    let axis = (across - across.dot(finger.normalize()) * finger.normalize()).normalize();
    let mut pose = BodyPose::rest(&model);
    pose.set(
        &model,
        Joint::Hand(HandJoint { side, finger: Finger::Index, level: 1 }),
        axis * std::f32::consts::FRAC_PI_2,
    );
    let skel = model.forward(&pose);
    let tip1 = model.point_position(&skel, tip_point);
    let chain_length: f32 = [2u8, 3]
        .iter()
        .map(|&l| {
            let (a, b) =
                (model.hand_joint(side, Finger::Index, l - 1), model.hand_joint(side, Finger::Index, l));
            (model.rest_joints[b] - model.rest_joints[a]).length()
        })
        .sum::<f32>()
        + (tip0 - model.rest_joints[model.hand_joint(side, Finger::Index, 3)]).length();
    let moved = (tip1 - tip0).length();
    println!("index finger: chain {chain_length} m, base to tip {} m, tip moved {moved} m", finger.length());
    assert!(
        (moved - std::f32::consts::SQRT_2 * finger.length()).abs() < 1e-5,
        "a 90° turn moves the tip by √2 L"
    );
    assert!((0.06..0.09).contains(&chain_length), "index finger length {chain_length}");
    assert!(moved > 1.3 * chain_length && moved < 1.45 * chain_length);
    assert!(((tip1 - j0).length() - finger.length()).abs() < 1e-6);
}

#[test]
fn hand_keypoints_are_21_per_side_in_openpose_order() {
    let model = makehuman();
    let mut rng = Rng::new(3);
    let pose = random_pose(&model, &mut rng, 0.3);
    let skel = model.forward(&pose);
    for side in Side::BOTH {
        let kp = model.hand_keypoints(&skel, side);
        assert_eq!(kp.len(), NUM_HAND_KEYPOINTS);
        assert_eq!(kp[0], skel.joint_position(model.joint(Joint::Wrist(side))));
        assert_eq!(kp[1], skel.joint_position(model.hand_joint(side, Finger::Thumb, 1)));
        assert_eq!(kp[8], model.point_position(&skel, model.fingertip(side, Finger::Index)));
        assert_eq!(kp[17], skel.joint_position(model.hand_joint(side, Finger::Pinky, 1)));
        // Each tip lies beyond its third joint, 1.5-3 cm from it.
        for (tip, joint3) in [(4, 3), (8, 7), (12, 11), (16, 15), (20, 19)] {
            let d = (kp[tip] - kp[joint3]).length();
            assert!((0.01..0.03).contains(&d), "{side:?} keypoint {tip}: {d} m from its joint");
        }
        // The hand is about 18 cm from wrist to middle tip.
        let span = (kp[12] - kp[0]).length();
        assert!((0.15..0.2).contains(&span), "wrist to middle tip {span}");
    }
}

#[test]
fn hand_region_counts() {
    let model = makehuman();
    let left = model.hand_region(Side::Left);
    let right = model.hand_region(Side::Right);
    println!("MakeHuman hand region (> 0.5): left {} vertices, right {}", left.len(), right.len());
    assert_eq!(left.len(), right.len(), "the body is symmetric");
    assert!((1400..1800).contains(&right.len()));
    // Compare with the cut-out hand, which used ≥ 0.5 and its largest connected piece.
    let ids = glb_extras(&asset("makehuman_cc0/makehuman_hand_right.glb"))["source_vertex_ids_in_hm08_body"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect::<std::collections::BTreeSet<u32>>();
    let mine: std::collections::BTreeSet<u32> = right.iter().copied().collect();
    let only_mine = mine.difference(&ids).count();
    let only_glb = ids.difference(&mine).count();
    println!(
        "hand GLB: {} vertices; only in the > 0.5 region {only_mine}, only in the GLB {only_glb}",
        ids.len()
    );
    assert_eq!(ids.len(), 1596);
    assert!(only_mine + only_glb < 100);
    // Every region vertex is on that side of the body.
    assert!(right.iter().all(|&v| model.rest_vertices[v as usize].x < -0.2));
}

/// The `asset.extras` object of a GLB file.
fn glb_extras(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap();
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let json: serde_json::Value = serde_json::from_slice(&bytes[20..20 + len]).unwrap();
    json["asset"]["extras"].clone()
}

#[test]
fn rest_hand_alignment_agrees_with_the_recorded_hand_frame() {
    let model = makehuman();
    for side in Side::BOTH {
        let file = match side {
            Side::Left => "makehuman_cc0/makehuman_hand_left.glb",
            Side::Right => "makehuman_cc0/makehuman_hand_right.glb",
        };
        let rows = glb_extras(&asset(file))["rotation_body_to_hand_frame"].clone();
        let r: Vec<Vec<f32>> = serde_json::from_value(rows).unwrap();
        let hand_from_body = Mat3::from_cols_array_2d(&[
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ]);
        // The recorded frame: fingers −Y, thumb −Z, back of the hand +X (right) or −X (left).
        // MANO's: fingers −X (right) / +X (left), thumb side +Z, back of the hand +Y.
        let mano_from_hand = match side {
            Side::Right => Mat3::from_cols(Vec3::Y, Vec3::X, Vec3::NEG_Z),
            Side::Left => Mat3::from_cols(Vec3::NEG_Y, Vec3::NEG_X, Vec3::NEG_Z),
        };
        assert!((mano_from_hand.determinant() - 1.0).abs() < 1e-6);
        let expected = mano_from_hand * hand_from_body;
        let angle = so3::angle_between(expected, model.mano_from_rest(side)).to_degrees();
        println!("{side:?}: estimated MANO alignment differs from the recorded hand frame by {angle:.1}°");
        assert!(angle < 20.0, "{side:?}: {angle}°");
        let f = model.rest_joints[model.hand_joint(side, Finger::Middle, 1)]
            - model.rest_joints[model.joint(Joint::Wrist(side))];
        assert!(
            (model.mano_from_rest(side) * f.normalize()).dot(mano::mano_rest_finger_direction(side)) > 0.999
        );
    }
}

/// Poses `b` with the hands of `a` and checks the hands agree.
fn check_mano_round_trip(model: &BodyModel, seed: u64) {
    let mut rng = Rng::new(seed);
    let pose_a = random_pose(model, &mut rng, 0.6);
    let pose_b = random_pose(model, &mut rng, 0.6);
    let skel_a = model.forward(&pose_a);
    for side in Side::BOTH {
        let global = model.mano_global_orient(&skel_a, side);
        let fingers = model.mano_hand_pose(&pose_a, side);
        let mut pose = pose_b.clone();
        model.apply_mano(&mut pose, side, global, &fingers);
        let skel = model.forward(&pose);
        for j in model.hand_joints(side) {
            let angle = so3::angle_between(skel.world_rotation(j), skel_a.world_rotation(j));
            assert!(angle <= 1e-5, "{side:?} joint {}: {angle} rad", model.joint_names[j]);
        }
        // Only that hand changed.
        for joint in [Joint::Elbow(side), Joint::Wrist(side.other()), Joint::Head] {
            assert_eq!(pose.get(model, joint), pose_b.get(model, joint));
        }
        let (ka, kb) = (model.hand_keypoints(&skel_a, side), model.hand_keypoints(&skel, side));
        for i in 1..NUM_HAND_KEYPOINTS {
            assert!(((ka[i] - ka[0]) - (kb[i] - kb[0])).length() < 1e-5, "keypoint {i}");
        }
        assert!((model.mano_global_orient(&skel, side) - global).length() < 1e-5);
    }
}

#[test]
fn mano_round_trip() {
    // SMPL-H layout, MANO-aligned hands: the wrist's world rotation is the MANO orientation.
    let synthetic = synthetic_smplh(5, false);
    check_mano_round_trip(&synthetic, 11);
    let mut rng = Rng::new(12);
    let skel_a = synthetic.forward(&random_pose(&synthetic, &mut rng, 0.6));
    let wrist = synthetic.joint(Joint::Wrist(Side::Right));
    let r_h = so3::log(skel_a.world_rotation(wrist));
    let mut pose = random_pose(&synthetic, &mut rng, 0.6);
    synthetic.apply_mano(&mut pose, Side::Right, r_h, &[Vec3::ZERO; 15]);
    let angle =
        so3::angle_between(synthetic.forward(&pose).world_rotation(wrist), skel_a.world_rotation(wrist));
    assert!(angle <= 1e-5, "{angle}");
    // MakeHuman, with its rest-hand alignment.
    let model = makehuman();
    check_mano_round_trip(&model, 21);
}

#[test]
fn apply_mano_is_the_papers_equation_with_spine_and_collar_at_rest() {
    let model = synthetic_smplh(6, false);
    let mut rng = Rng::new(8);
    let side = Side::Left;
    let mut pose = BodyPose::rest(&model);
    let (g, s, e) = (random_vec(&mut rng, 1.0), random_vec(&mut rng, 1.0), random_vec(&mut rng, 1.0));
    pose.set(&model, Joint::Pelvis, g);
    pose.set(&model, Joint::Shoulder(side), s);
    pose.set(&model, Joint::Elbow(side), e);
    let r_h = random_vec(&mut rng, 2.0);
    let fingers: [Vec3; 15] = std::array::from_fn(|_| random_vec(&mut rng, 0.5));
    model.apply_mano(&mut pose, side, r_h, &fingers);
    let m = |v: Vec3| Mat3::from(so3::exp(v));
    let r_w = (m(g) * m(s) * m(e)).transpose() * m(r_h);
    assert!(so3::angle_between(m(pose.get(&model, Joint::Wrist(side))), r_w) < 1e-5);
    for (j, f) in Joint::hand(side).zip(&fingers) {
        assert_eq!(pose.get(&model, j), *f, "SMPL-H fingers are copied as they are");
    }
}

#[test]
fn derivatives_match_finite_differences_on_makehuman() {
    let model = makehuman();
    let mut rng = Rng::new(17);
    let pose = random_pose(&model, &mut rng, 0.4);
    let side = Side::Right;
    let mut joints = vec![model.joint(Joint::Shoulder(side)), model.joint(Joint::Elbow(side))];
    joints.extend(model.hand_joints(side));
    let region = model.hand_region(side);
    let vertices: Vec<u32> = region.iter().step_by(7).copied().collect();
    let mut points: Vec<SkinnedPoint> = model.hand_keypoint_points(side).to_vec();
    points.push(SkinnedPoint::Joint(model.joint(Joint::Elbow(side))));
    points.push(SkinnedPoint::Vertex(region[3]));
    check_derivatives(&model, &pose, &vertices, &points, &joints);
}

#[test]
fn derivatives_match_finite_differences_with_blend_shapes() {
    let model = synthetic_smplh(9, true);
    let mut rng = Rng::new(4);
    let mut pose = random_pose(&model, &mut rng, 0.7);
    pose.betas = vec![0.5, -1.0, 2.0];
    let side = Side::Left;
    let mut joints = vec![0, model.joint(Joint::Spine2), model.joint(Joint::Shoulder(side))];
    joints.extend(model.hand_joints(side));
    let vertices: Vec<u32> = (0..model.num_vertices() as u32).step_by(3).collect();
    let points = model.hand_keypoint_points(side).to_vec();
    check_derivatives(&model, &pose, &vertices, &points, &joints);
}

#[test]
fn sanity_check_reports_structural_errors() {
    let good = synthetic_smplh(1, true);
    let mut m = good.clone();
    m.weights[3].weights[0] += 0.5;
    assert!(matches!(m.sanity_check(), Err(ModelError::WeightsNotNormalised { vertex: 3, .. })));
    let mut m = good.clone();
    m.parents[4] = Some(10);
    assert!(matches!(m.sanity_check(), Err(ModelError::ParentOrder { joint: 4, parent: 10 })));
    let mut m = good.clone();
    m.smplh.0[5] = 4;
    assert!(matches!(m.sanity_check(), Err(ModelError::SemanticDuplicate { .. })));
    let mut m = good.clone();
    m.triangles.push([0, 1, 100_000]);
    assert!(matches!(m.sanity_check(), Err(ModelError::TriangleOutOfBounds { .. })));
    let mut m = good.clone();
    m.pose_blend.as_mut().unwrap().dirs.pop();
    assert!(matches!(m.sanity_check(), Err(ModelError::LengthMismatch { what: "pose_blend.dirs", .. })));
    let mut m = good;
    m.smplh.0.swap(1, 4);
    assert!(matches!(m.sanity_check(), Err(ModelError::SemanticTree { .. })));
}

fn temp_file(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("grasphoi-body-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn bad_gltf_input_gives_an_error_naming_the_file() {
    let map = makehuman_name_map();
    let garbage = temp_file("not_a_body.glb", b"glTF this is not a real file");
    let err = load_gltf_skin(&garbage, &map).unwrap_err();
    assert!(matches!(err, BodyError::Gltf { .. }), "{err}");
    assert!(err.to_string().contains("not_a_body.glb"), "{err}");

    let missing = Path::new("/nonexistent/body.glb");
    let err = load_gltf_skin(missing, &map).unwrap_err();
    assert!(
        matches!(err, BodyError::Io { .. }) && err.to_string().contains("/nonexistent/body.glb"),
        "{err}"
    );

    let unskinned = asset("webxr_generic_hand/fixed_left.glb");
    let err = load_gltf_skin(&unskinned, &map).unwrap_err();
    assert!(
        matches!(err, BodyError::MissingSkin { .. }) && err.to_string().contains("fixed_left.glb"),
        "{err}"
    );

    // A skin without the body's joints.
    let hand = asset("webxr_generic_hand/left.glb");
    let err = load_gltf_skin(&hand, &map).unwrap_err();
    assert!(
        matches!(err, BodyError::UnmappedJoint { joint: "pelvis", .. })
            && err.to_string().contains("left.glb"),
        "{err}"
    );

    // The body with one joint name missing from the map.
    let body = temp_file("body.glb", makehuman::MAKEHUMAN_BODY_GLB);
    let mut partial = makehuman_name_map();
    partial.joints.remove("middle_02_r");
    let err = load_gltf_skin(&body, &partial).unwrap_err();
    assert!(matches!(err, BodyError::UnmappedJoint { joint: "right_middle2", .. }), "{err}");
    assert!(err.to_string().contains("body.glb"), "{err}");
    let mut doubled = makehuman_name_map();
    doubled.joints.insert("Root".into(), Joint::Pelvis);
    let err = load_gltf_skin(&body, &doubled).unwrap_err();
    assert!(matches!(err, BodyError::DuplicateJoint { joint: "pelvis", .. }), "{err}");
    // The file itself loads like the built-in copy.
    let (from_file, _) = load_gltf_skin(&body, &map).unwrap();
    assert_eq!(from_file.rest_vertices, makehuman().rest_vertices);

    // A truncated copy.
    let cut = temp_file("truncated.glb", &makehuman::MAKEHUMAN_BODY_GLB[..5000]);
    let err = load_gltf_skin(&cut, &map).unwrap_err();
    assert!(err.to_string().contains("truncated.glb"), "{err}");
}

#[test]
#[ignore = "timing; run with --release --ignored --nocapture"]
fn vjp_timing_for_the_hand_chain() {
    let model = makehuman();
    let mut rng = Rng::new(1);
    let pose = random_pose(&model, &mut rng, 0.3);
    let side = Side::Right;
    let mut joints = vec![model.joint(Joint::Shoulder(side)), model.joint(Joint::Elbow(side))];
    joints.extend(model.hand_joints(side));
    let region = model.hand_region(side);
    let upstream: Vec<Vec3> = region.iter().map(|_| random_vec(&mut rng, 1.0)).collect();
    let keypoints = model.hand_keypoint_points(side);
    let d_keypoints: Vec<Vec3> = keypoints.iter().map(|_| random_vec(&mut rng, 1.0)).collect();
    let mut scratch = VjpScratch::default();
    let mut grad = PoseGradient::default();
    let mut posed = Vec::new();
    let iterations = 2000;
    let skel = model.forward(&pose);
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        let skel = model.forward(std::hint::black_box(&pose));
        std::hint::black_box(&skel);
    }
    let fk = start.elapsed().as_secs_f64() / f64::from(iterations) * 1e6;
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        model.posed_vertices_of(&skel, &region, &mut posed);
        std::hint::black_box(&posed);
    }
    let skin = start.elapsed().as_secs_f64() / f64::from(iterations) * 1e6;
    let start = std::time::Instant::now();
    for _ in 0..iterations {
        model.pose_vjp_with(
            &skel,
            &region,
            &upstream,
            &keypoints,
            &d_keypoints,
            &joints,
            &mut scratch,
            &mut grad,
        );
        std::hint::black_box(&grad);
    }
    let vjp = start.elapsed().as_secs_f64() / f64::from(iterations) * 1e6;
    println!(
        "{} hand vertices + 21 keypoints, {} joints: forward kinematics {fk:.1} µs, skinning {skin:.1} µs, VJP {vjp:.1} µs",
        region.len(),
        joints.len()
    );
}

#[test]
fn packed_skin_poses_the_vertices_bit_for_bit() {
    let model = makehuman();
    let mut rng = Rng::new(21);
    let ids: Vec<u32> = model.hand_region(Side::Right).into_iter().chain([0, 7, 5000]).collect();
    let skin = model.packed_skin(&ids).expect("no blend shapes");
    assert_eq!(skin.len(), ids.len());
    let (mut packed, mut plain) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let skel = model.forward(&random_pose(&model, &mut rng, 0.8));
        skin.pose(&skel, &mut packed);
        model.posed_vertices_of(&skel, &ids, &mut plain);
        let bits = |v: &[Vec3]| v.iter().map(|p| p.to_array().map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(bits(&packed), bits(&plain));
    }
    assert!(model.packed_skin(&[model.num_vertices() as u32]).is_none(), "an index out of range");
    assert!(synthetic_smplh(3, true).packed_skin(&[0]).is_none(), "blend shapes: pose-dependent rest");
}
