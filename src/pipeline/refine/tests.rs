//! The refinement stage end to end on synthetic grasps: what it does to opened, true and
//! impossible grasps, one and two hands, and its errors and warnings.

use glam::Vec3;

use super::*;
use crate::body::BodyModel;
use crate::body::{Joint, Side};
use crate::geometry::{SdfGrid, SdfGridOptions, SurfacePoint, TriMesh};
use crate::metrics::{SignedDistanceToMesh, contact_metrics};
use crate::optim::grasp_fit::tests::{both, inputs, opened, pose_is_finite, right, scaled_about_centre};

fn hand_vertices(model: &BodyModel, pose: &BodyPose, side: Side) -> Vec<Vec3> {
    let mut v = Vec::new();
    model.posed_vertices_of(&model.forward(pose), &model.hand_region(side), &mut v);
    v
}

/// Fingers with a vertex within 2 mm of the object (or inside).
fn fingers_in_contact(
    model: &BodyModel,
    pose: &BodyPose,
    side: Side,
    object: &SignedDistanceToMesh,
) -> usize {
    let skel = model.forward(pose);
    let region = model.hand_region(side);
    crate::body::Finger::MANO_ORDER
        .iter()
        .filter(|&&finger| {
            let joints: Vec<usize> = (1..=3).map(|l| model.hand_joint(side, finger, l)).collect();
            region.iter().any(|&v| {
                let inf = &model.weights[v as usize];
                let on: f32 = inf.iter().filter(|(j, _)| joints.contains(j)).map(|(_, w)| w).sum();
                on > 0.5 && object.signed_distance(model.posed_vertex(&skel, v as usize)) < 0.002
            })
        })
        .count()
}

/// Largest displacement of the refined arm joints and hand keypoints.
fn max_joint_motion_mm(model: &BodyModel, a: &BodyPose, b: &BodyPose, sides: &[Side]) -> f64 {
    let (sa, sb) = (model.forward(a), model.forward(b));
    let mut m = 0.0f64;
    for &side in sides {
        for j in [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)] {
            let j = model.joint(j);
            m = m.max(f64::from((sa.joint_position(j) - sb.joint_position(j)).length()));
        }
        for (p, q) in model.hand_keypoints(&sa, side).iter().zip(model.hand_keypoints(&sb, side)) {
            m = m.max(f64::from((*p - q).length()));
        }
    }
    1e3 * m
}

#[test]
fn opened_fingers_close_back_onto_the_object() {
    let f = right();
    let side = Side::Right;
    let pose0 = opened(&f.model, &f.scene.body_pose, side, 12.0);
    let object = SignedDistanceToMesh::new(&f.scene.object_camera).unwrap();
    let before = contact_metrics(&hand_vertices(&f.model, &pose0, side), &object);
    let fingers_before = fingers_in_contact(&f.model, &pose0, side, &object);
    let mut warnings = Vec::new();
    let out = refine_grasp(
        &inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &f.hands),
        &RefineConfig::default(),
        &mut warnings,
    )
    .unwrap();
    assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
    assert!(out.coarse.is_none());
    assert_eq!(out.fine.total.len(), 501);
    assert_eq!(out.iterations, 500);
    let scaled = TriMesh::new(
        f.scene.object_camera.positions.iter().map(|&p| out.object_scale as f32 * p).collect(),
        f.scene.object_camera.triangles.clone(),
    );
    let object_after = SignedDistanceToMesh::new(&scaled).unwrap();
    let after = contact_metrics(&hand_vertices(&f.model, &out.pose, side), &object_after);
    let fingers_after = fingers_in_contact(&f.model, &out.pose, side, &object_after);
    let h = &out.hands[0];
    eprintln!(
        "opened: contact {:?} mm, loss {:.4e} -> {:.4e}, pd mean {:.2} -> {:.2} mm, max {:.2} -> {:.2}, \
         cpp {:.1} -> {:.1} %, fingers {fingers_before} -> {fingers_after}, s_o {:.4}, rot finger {:.1}° arm \
         {:.1}°, best it {}, warnings {warnings:?}",
        h.contact_mean_mm,
        out.fine.start.cont,
        out.fine.best.cont,
        before.pd_mean_mm,
        after.pd_mean_mm,
        before.pd_max_mm,
        after.pd_max_mm,
        before.cpp_percent,
        after.cpp_percent,
        out.object_scale,
        h.max_finger_rotation_deg,
        h.max_arm_rotation_deg,
        out.fine.best_iteration
    );
    assert!(out.fine.best.cont < 0.7 * out.fine.start.cont, "{:?}", out.fine);
    assert!(h.contact_mean_mm[1] < h.contact_mean_mm[0]);
    assert!(out.fine.best.total <= out.fine.start.total && out.fine.best.total <= out.fine.end.total);
    assert!(after.pd_mean_mm <= 3.0, "mean penetration {} mm", after.pd_mean_mm);
    assert!(fingers_after >= fingers_before, "{fingers_before} -> {fingers_after}");
    assert!(h.max_finger_rotation_deg > 1.0, "fingers did not move");
}

#[test]
fn the_true_grasp_stays_put() {
    let f = right();
    let side = Side::Right;
    let pose0 = &f.scene.body_pose;
    let mut warnings = Vec::new();
    let out = refine_grasp(
        &inputs(f, pose0, &f.scene.object_camera, &f.sdf, &f.hands),
        &RefineConfig::default(),
        &mut warnings,
    )
    .unwrap();
    let moved = max_joint_motion_mm(&f.model, pose0, &out.pose, &[side]);
    let scaled = TriMesh::new(
        f.scene.object_camera.positions.iter().map(|&p| out.object_scale as f32 * p).collect(),
        f.scene.object_camera.triangles.clone(),
    );
    let after = contact_metrics(
        &hand_vertices(&f.model, &out.pose, side),
        &SignedDistanceToMesh::new(&scaled).unwrap(),
    );
    eprintln!(
        "true grasp: {} pairs, joints moved {moved:.2} mm, cpp {:.1} -> {:.1} %, pd max {:.2} mm, s_o {:.4}, {:?}",
        f.hands[0].pairs.len(),
        f.scene.hands[0].contact.cpp_percent,
        after.cpp_percent,
        after.pd_max_mm,
        out.object_scale,
        out.hands[0]
    );
    assert!(f.hands[0].pairs.len() >= 20);
    assert!(moved < 3.0, "joints moved {moved} mm");
    assert!(after.cpp_percent >= 80.0, "CPP {}", after.cpp_percent);
    assert!(warnings.is_empty(), "{warnings:?}");
}

#[test]
fn an_object_too_thick_to_hold_stays_finite_and_is_flagged() {
    let f = right();
    let object = scaled_about_centre(&f.scene.object_camera, 1.3);
    let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
    let mut warnings = Vec::new();
    let out = refine_grasp(
        &inputs(f, &f.scene.body_pose, &object, &sdf, &f.hands),
        &RefineConfig::default(),
        &mut warnings,
    )
    .unwrap();
    let h = &out.hands[0];
    eprintln!("thick: {h:?}, s_o {}, warnings {warnings:?}", out.object_scale);
    assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
    assert!(out.fine.total.iter().all(|x| x.is_finite()));
    assert!(h.pd_max_mm[0] > 10.0, "the thick object should start deep inside the hand");
    assert!(h.pd_max_mm[1] <= h.pd_max_mm[0]);
    let flagged = warnings.iter().any(|w| w.message.contains("penetrates"));
    assert_eq!(flagged, h.pd_max_mm[1] > PENETRATION_WARN_MARGINS * 2.0, "{warnings:?}");

    // No iterations to get out (refinement frees it within ten): flagged.
    let short = RefineConfig { iterations: 0, ..Default::default() };
    let mut warnings = Vec::new();
    let out =
        refine_grasp(&inputs(f, &f.scene.body_pose, &object, &sdf, &f.hands), &short, &mut warnings).unwrap();
    assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
    assert!(out.hands[0].pd_max_mm[1] > PENETRATION_WARN_MARGINS * 2.0, "{:?}", out.hands[0]);
    assert!(warnings.iter().any(|w| w.message.contains("penetrates")), "{warnings:?}");
}

#[test]
fn two_hands_run_the_coarse_stage_first() {
    let f = both();
    assert_eq!(f.hands.len(), 2);
    let mut pose0 = f.scene.body_pose.clone();
    for side in Side::BOTH {
        pose0 = opened(&f.model, &pose0, side, 10.0);
        // Nudge each elbow so the arms have something to fix.
        let j = Joint::Elbow(side);
        let e = pose0.get(&f.model, j);
        pose0.set(&f.model, j, e + Vec3::new(0.0, 0.04, 0.0));
    }
    let config = RefineConfig::default();
    let mut warnings = Vec::new();
    let out =
        refine_grasp(&inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &f.hands), &config, &mut warnings)
            .unwrap();
    let coarse = out.coarse.as_ref().expect("the coarse stage runs for two hands");
    eprintln!(
        "two hands: coarse cont {:.3e} -> {:.3e}, fine cont {:.3e} -> {:.3e}, hands {:?}, warnings {warnings:?}",
        coarse.start.cont, coarse.best.cont, out.fine.start.cont, out.fine.best.cont, out.hands
    );
    assert_eq!(coarse.total.len(), config.coarse_iterations as usize + 1);
    assert_eq!(out.fine.total.len(), config.iterations as usize + 1);
    assert_eq!(out.iterations, config.coarse_iterations + config.iterations);
    assert!(pose_is_finite(&out.pose));
    assert!(coarse.best.cont < coarse.start.cont);
    // Fingers are frozen in the coarse stage: its regularisation only sees the arms.
    for h in &out.hands {
        assert!(h.contact_mean_mm[1] < h.contact_mean_mm[0], "{h:?}");
        assert!(h.pd_mean_mm[1] <= 3.0, "{h:?}");
    }
}

#[test]
fn bad_inputs_are_errors_and_no_hand_is_a_no_op() {
    let f = right();
    let (pose, obj, sdf) = (&f.scene.body_pose, &f.scene.object_camera, &f.sdf);
    let config = RefineConfig::default();
    let mut w = Vec::new();
    let mut bad = f.hands.clone();
    bad[0].pairs.push((0, SurfacePoint::vertex(obj.positions.len() as u32)));
    let e = refine_grasp(&inputs(f, pose, obj, sdf, &bad), &config, &mut w).unwrap_err();
    assert_eq!(e.stage, StageId::Refine);
    assert!(e.kind.to_string().contains("out of range"), "{e}");
    let twice = vec![f.hands[0].clone(), f.hands[0].clone()];
    assert!(refine_grasp(&inputs(f, pose, obj, sdf, &twice), &config, &mut w).is_err());
    let swapped = RefineConfig { object_scale_lo: 1.1, object_scale_hi: 0.9, ..config.clone() };
    assert!(refine_grasp(&inputs(f, pose, obj, sdf, &f.hands), &swapped, &mut w).is_err());

    let out = refine_grasp(&inputs(f, pose, obj, sdf, &[]), &config, &mut w).unwrap();
    assert_eq!(&out.pose, pose);
    assert!(w.iter().any(|w| w.message.contains("nothing refined")));
}

#[test]
fn a_non_finite_loss_stops_and_keeps_a_finite_pose() {
    let f = right();
    let pose0 = opened(&f.model, &f.scene.body_pose, Side::Right, 6.0);
    // The late penetration weight is NaN: the iterations after the switch are non-finite.
    let config = RefineConfig {
        w_penetration_late: f64::NAN,
        iterations: 60,
        penetration_switch: 30,
        ..Default::default()
    };
    let mut warnings = Vec::new();
    let out =
        refine_grasp(&inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &f.hands), &config, &mut warnings)
            .unwrap();
    assert!(pose_is_finite(&out.pose) && out.object_scale.is_finite());
    assert!(out.fine.stopped_early);
    assert_eq!((out.fine.total.len(), out.fine.steps), (30, 30), "stops at the first NaN loss");
    assert!(warnings.iter().any(|w| w.message.contains("non-finite")), "{warnings:?}");
    // The selection objective is NaN throughout, so nothing beats the start.
    assert_eq!(out.pose, pose0);
}

#[test]
fn the_fit_defaults_are_the_configuration_defaults() {
    // The fit's defaults are the paper's; the stage's differ exactly in the documented additions.
    let c = RefineConfig::default();
    let paper = crate::optim::grasp_fit::GraspFitOptions::default();
    let ours = crate::optim::grasp_fit::GraspFitOptions {
        fine: StageOptions {
            weights: LossWeights { kp: c.w_keypoints, pen: c.w_penetration, ..paper.fine.weights },
            late_penetration: c.w_penetration_late,
            ..paper.fine
        },
        penetration_epsilon_mm: c.penetration_epsilon_mm,
        reg_arms: c.reg_arms,
        joint_limits: c.joint_limits,
        object_scale_anchor: c.object_scale_anchor,
        closing_barrier_deg: c.closing_barrier_deg,
        align_keypoints: c.align_keypoints,
        evidence: crate::optim::grasp_fit::EvidenceOptions {
            barrier_deg: c.evidence_barrier_deg,
            keypoint_gain: c.evidence_keypoint_gain,
            noise_factor: c.evidence_noise_factor,
            floor_px: c.evidence_floor_px,
        },
        contact_guard: c.contact_guard,
        ..paper
    };
    // Each addition is on in the stage and off (or the paper's value) in the fit.
    assert_ne!(ours.fine.late_penetration, paper.fine.late_penetration);
    assert!(ours.contact_guard && !paper.contact_guard && ours.align_keypoints && !paper.align_keypoints);
    assert_eq!(fit_options(&c), ours);
}
