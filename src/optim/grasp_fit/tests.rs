//! Unit tests of the grasp fit on synthetic grasps (the built-in body and the ball), and the
//! shared fixtures of the refinement stage's tests (`pipeline::refine`).

use std::sync::OnceLock;

use glam::{DQuat, Vec2, Vec3};

use super::problem::{ARM_JOINTS, JOINTS_PER_HAND, PARAMS_PER_HAND, Problem, Workspace, joint_param_f64};
use super::schedule::Schedule;
use super::*;
use crate::body::{BodyModel, BodyPose, Joint, Side, so3};
use crate::geometry::{MeshSdf, SdfGrid, SdfGridOptions, SurfacePoint, TriMesh};
use crate::synth::noise::NoisePreset;
use crate::synth::scene::{HandsChoice, SynthOptions, SynthScene, generate};

pub(crate) struct Fixture {
    pub(crate) model: BodyModel,
    pub(crate) scene: SynthScene,
    pub(crate) sdf: SdfGrid,
    pub(crate) hands: Vec<RefineHand>,
}

/// Hand-region vertices within 5 mm of the surface, each paired with its nearest object vertex
/// not taken yet (closest first), when that is within 6 mm.
fn true_pairs(model: &BodyModel, pose: &BodyPose, side: Side, object: &TriMesh) -> Vec<(u32, SurfacePoint)> {
    let sdf = MeshSdf::new(object).unwrap();
    let region = model.hand_region(side);
    let mut posed = Vec::new();
    model.posed_vertices_of(&model.forward(pose), &region, &mut posed);
    let nearest = |p: Vec3, taken: &[bool]| {
        object
            .positions
            .iter()
            .enumerate()
            .filter(|(j, _)| !taken[*j])
            .map(|(j, o)| (j, (*o - p).length()))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    };
    let none = vec![false; object.positions.len()];
    let mut cands: Vec<(f32, usize)> = posed
        .iter()
        .enumerate()
        .filter(|(_, p)| sdf.signed_distance(**p).abs() <= 0.005)
        .filter_map(|(i, p)| nearest(*p, &none).map(|(_, d)| (d, i)))
        .collect();
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut taken = none;
    let mut pairs = Vec::new();
    for (_, i) in cands {
        if let Some((j, d)) = nearest(posed[i], &taken)
            && d <= 0.006
        {
            taken[j] = true;
            pairs.push((region[i], SurfacePoint::vertex(j as u32)));
        }
    }
    pairs
}

fn build(choice: HandsChoice) -> Fixture {
    let model = BodyModel::builtin_makehuman().unwrap();
    let opts = SynthOptions {
        object: "ball".into(),
        seed: 3,
        hands: choice,
        noise: NoisePreset::None,
        pose_init: false,
        amodal: true,
    };
    let scene = generate(&model, &opts).unwrap();
    let sdf = SdfGrid::build(&scene.object_camera, SdfGridOptions::default()).unwrap();
    let hands = scene
        .hands
        .iter()
        .map(|h| RefineHand {
            side: h.side,
            keypoints: h.true_keypoints,
            confidences: [1.0; 21],
            pairs: true_pairs(&model, &scene.body_pose, h.side, &scene.object_camera),
            nearest_surface: false,
            palm_vertices: Vec::new(),
            closing_fingers: Vec::new(),
            closing_palm: false,
        })
        .collect();
    Fixture { model, scene, sdf, hands }
}

pub(crate) fn right() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| build(HandsChoice::Right))
}

pub(crate) fn both() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| build(HandsChoice::Both))
}

/// `mesh` scaled by `k` about its box centre.
pub(crate) fn scaled_about_centre(mesh: &TriMesh, k: f32) -> TriMesh {
    let c = mesh.aabb().unwrap().center();
    TriMesh::new(mesh.positions.iter().map(|&p| c + k * (p - c)).collect(), mesh.triangles.clone())
}

/// Every finger joint of `side` rotated `deg` degrees back towards rest (not past it).
pub(crate) fn opened(model: &BodyModel, pose: &BodyPose, side: Side, deg: f32) -> BodyPose {
    let mut p = pose.clone();
    for j in Joint::hand(side) {
        let t = p.get(model, j);
        let a = t.length();
        let k = if a > 0.0 { (a - deg.to_radians()).max(0.0) / a } else { 0.0 };
        p.set(model, j, t * k);
    }
    p
}

pub(crate) fn pose_is_finite(p: &BodyPose) -> bool {
    p.rotations.iter().all(|r| r.is_finite()) && p.translation.is_finite()
}

/// The fit's inputs for `f`'s model and camera (the grid of `object` itself); also the refine
/// stage's (`RefineInputs` is the same type).
pub(crate) fn inputs<'a>(
    f: &'a Fixture,
    pose: &'a BodyPose,
    object: &'a TriMesh,
    sdf: &'a SdfGrid,
    hands: &'a [RefineHand],
) -> GraspFitInputs<'a> {
    GraspFitInputs { model: &f.model, pose, camera: &f.scene.camera, object, sdf, sdf_scale: 1.0, hands }
}

#[test]
fn incremental_kinematics_matches_forward() {
    let f = right();
    let pose0 = &f.scene.body_pose;
    let problem = Problem::new(
        &inputs(f, pose0, &f.scene.object_camera, &f.sdf, &f.hands),
        &GraspFitOptions::default(),
    )
    .unwrap();
    let mut ws = Workspace::new(&f.model, pose0, &problem);
    let mut params = problem.params_from_pose(pose0);
    for (i, p) in params.iter_mut().enumerate().take(PARAMS_PER_HAND) {
        *p += 0.05 * ((i * 7 % 11) as f64 - 5.0) / 5.0;
    }
    problem.set_skeleton(&params, &mut ws);
    let full = f.model.forward(&problem.pose_from_params(pose0, &params));
    for j in 0..f.model.num_joints() {
        assert!(
            ws.skel.world_from_rest[j].abs_diff_eq(full.world_from_rest[j], 1e-6),
            "joint {j}: {:?} vs {:?}",
            ws.skel.world_from_rest[j],
            full.world_from_rest[j]
        );
    }
    assert!(problem.dirty.len() >= JOINTS_PER_HAND && problem.dirty.len() < f.model.num_joints());
}

/// Central differences of the weighted total, with the step actually seen after rounding
/// the rotation to f32.
fn fd(
    problem: &Problem<'_>,
    params: &[f64],
    w: LossWeights,
    squared: bool,
    ws: &mut Workspace,
    i: usize,
    h: f64,
) -> f64 {
    let mut p = params.to_vec();
    let is_rot = i != problem.scale_index();
    let (plus, minus) = if is_rot {
        (f64::from((params[i] + h) as f32), f64::from((params[i] - h) as f32))
    } else {
        (params[i] + h, params[i] - h)
    };
    p[i] = plus;
    let lp = problem.evaluate(&p, w, squared, ws, false).total;
    p[i] = minus;
    let lm = problem.evaluate(&p, w, squared, ws, false).total;
    (lp - lm) / (plus - minus)
}

/// Checks the gradient blocks of the arm joints, two finger joints and s_o.
fn check_gradient(
    problem: &Problem<'_>,
    params: &[f64],
    w: LossWeights,
    squared: bool,
    ws: &mut Workspace,
    label: &str,
) {
    problem.evaluate(params, w, squared, ws, true);
    let grad = ws.grad.clone();
    // (label, first parameter, count, step)
    let groups = [
        ("shoulder", 0, 3, 1e-4),
        ("elbow", 3, 3, 1e-4),
        ("wrist", 6, 3, 2e-4),
        ("index1", 9, 3, 5e-4),
        ("thumb2", 9 + 3 * 13, 3, 5e-4),
        ("s_o", problem.scale_index(), 1, 2e-3),
    ];
    for (name, first, count, h) in groups {
        let a: Vec<f64> = grad[first..first + count].to_vec();
        let n: Vec<f64> = (first..first + count).map(|i| fd(problem, params, w, squared, ws, i, h)).collect();
        let err = a.iter().zip(&n).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
        let norm = n.iter().map(|y| y * y).sum::<f64>().sqrt();
        assert!(norm > 1e-9, "{label} {name}: zero gradient {n:?}");
        eprintln!("{label} {name}: relative error {:.2e}", err / norm);
        assert!(err <= 1e-2 * norm, "{label} {name}: analytic {a:?} vs numeric {n:?} (rel {})", err / norm);
    }
}

#[test]
fn loss_gradient_matches_finite_differences() {
    let f = right();
    let pose0 = &f.scene.body_pose;
    // A slightly bigger object: hand vertices sit inside by more than the margin.
    let object = scaled_about_centre(&f.scene.object_camera, 1.1);
    let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
    let mut hands = f.hands.clone();
    for (i, k) in hands[0].keypoints.iter_mut().enumerate() {
        *k += Vec2::new(3.0 * (i as f32 * 0.7).sin(), 2.5 * (i as f32 * 1.3).cos());
    }
    let options = GraspFitOptions::default();
    let mut problem = Problem::new(&inputs(f, pose0, &object, &sdf, &hands), &options).unwrap();
    let mut ws = Workspace::new(&f.model, pose0, &problem);
    let reference = problem.params_from_pose(pose0);
    problem.set_reference(&reference, &mut ws);
    // Away from the reference: arm by ~2°, fingers by ~6° (past the 3° barrier), s_o ≠ 1.
    let mut params = reference.clone();
    for k in 0..JOINTS_PER_HAND {
        let mag = if k < ARM_JOINTS { 0.035 } else { 0.1 };
        for c in 0..3 {
            params[3 * k + c] += mag * ((3 * k + c) as f64 * 2.1).sin() / 3f64.sqrt();
        }
    }
    params[problem.scale_index()] = 0.4;
    // The terms are all active.
    problem.set_skeleton(&params, &mut ws);
    let s = problem.scale.value(0.4) as f32;
    let hand = &problem.hands[0];
    f.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed);
    let inside = hand
        .region
        .iter()
        .filter(|&&li| sdf.scaled_value_and_gradient(ws.posed[li as usize], s).value < -problem.epsilon)
        .count();
    assert!(inside >= 5, "only {inside} vertices deeper than the margin");
    let beyond = (ARM_JOINTS..JOINTS_PER_HAND)
        .filter(|&k| {
            so3::log_f64(
                hand.reference[k].conjugate() * DQuat::from_scaled_axis(joint_param_f64(&params, 0, k)),
            )
            .length()
                > hand.barrier_tau[k]
        })
        .count();
    assert!(beyond >= 10, "only {beyond} finger joints past the barrier");

    let fine = Schedule::fine(&options.fine).weights(0);
    check_gradient(&problem, &params, fine, true, &mut ws, "fine");
    let coarse = Schedule::coarse(&options.coarse).final_weights();
    check_gradient(&problem, &params, coarse, false, &mut ws, "coarse");
    // Each term alone.
    let zero = LossWeights { kp: 0.0, cont: 0.0, pen: 0.0, reg: 0.0 };
    for (label, w) in [
        ("kp", LossWeights { kp: 1.0, ..zero }),
        ("cont", LossWeights { cont: 1.0, ..zero }),
        ("pen", LossWeights { pen: 1.0, ..zero }),
    ] {
        problem.evaluate(&params, w, true, &mut ws, true);
        let a = ws.grad[9..12].to_vec();
        let n: Vec<f64> = (9..12).map(|i| fd(&problem, &params, w, true, &mut ws, i, 5e-4)).collect();
        let err = a.iter().zip(&n).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
        let norm = n.iter().map(|y| y * y).sum::<f64>().sqrt();
        assert!(err <= 1e-2 * norm, "{label} alone: {a:?} vs {n:?}");
    }
    // Regularisation alone, arm (no barrier) and finger (barrier), and smooth at d = 0.
    let w = LossWeights { reg: 1.0, ..zero };
    problem.evaluate(&params, w, true, &mut ws, true);
    let a = ws.grad.clone();
    for i in [0, 1, 2, 4, 10, 20, 40, 53] {
        let n = fd(&problem, &params, w, true, &mut ws, i, 1e-4);
        assert!((a[i] - n).abs() <= 1e-3 * n.abs().max(1e-3), "reg param {i}: {} vs {n}", a[i]);
    }
    let mut at_ref = reference.clone();
    at_ref[problem.scale_index()] = 0.4;
    let t = problem.evaluate(&at_ref, w, true, &mut ws, true);
    assert!(t.reg.abs() < 1e-12 && ws.grad.iter().all(|g| g.is_finite() && g.abs() < 1e-9), "{t:?}");
}

#[test]
fn skipping_far_vertices_changes_nothing() {
    let f = right();
    let pose0 = &f.scene.body_pose;
    let object = scaled_about_centre(&f.scene.object_camera, 1.08);
    let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
    let options = GraspFitOptions::default();
    let mut problem = Problem::new(&inputs(f, pose0, &object, &sdf, &f.hands), &options).unwrap();
    assert!(problem.lipschitz.is_finite() && problem.lipschitz >= 2.0, "{}", problem.lipschitz);
    let mut ws = Workspace::new(&f.model, pose0, &problem);
    let mut params = problem.params_from_pose(pose0);
    problem.set_reference(&params, &mut ws);
    let w = Schedule::fine(&options.fine).weights(0);
    let mut skipped = 0;
    for step in 0..40 {
        let culled = problem.evaluate(&params, w, true, &mut ws, true);
        let culled_grad = ws.grad.clone();
        let mut fresh_ws = Workspace::new(&f.model, pose0, &problem);
        let fresh = problem.evaluate(&params, w, true, &mut fresh_ws, true);
        assert_eq!(culled, fresh, "step {step}");
        assert_eq!(culled_grad, fresh_ws.grad, "step {step}");
        // Vertices not looked up this time keep an older cached point.
        let s = problem.scale.value(params[problem.scale_index()]) as f32;
        skipped = problem.hands[0]
            .region
            .iter()
            .zip(&ws.pen_cache[0])
            .filter(|&(&li, &(q, _))| q != ws.posed[li as usize] * (1.0 / s))
            .count();
        // Drift every parameter by up to 0.005 per step (Adam's fine steps are ≤ lr = 0.003).
        for (i, p) in params.iter_mut().enumerate() {
            *p += 0.005 * ((i * 31 + step * 17) as f64).sin();
        }
    }
    let n = problem.hands[0].region.len();
    eprintln!("SDF look-ups skipped: {skipped} of {n}");
    assert!(skipped > n / 3, "only {skipped} of {n} skipped");
}

#[test]
fn nearest_surface_gradient_matches_finite_differences() {
    let f = right();
    let pose0 = opened(&f.model, &f.scene.body_pose, Side::Right, 8.0);
    let mut hands = f.hands.clone();
    // Palm stand-ins: the pair vertices of the true grasp.
    hands[0].palm_vertices = hands[0].pairs.iter().map(|p| p.0).collect();
    hands[0].pairs.clear();
    hands[0].nearest_surface = true;
    let options = GraspFitOptions::default();
    let mut problem =
        Problem::new(&inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &hands), &options).unwrap();
    assert_eq!(problem.hands[0].contact, ContactTerm::Surface);
    let mut ws = Workspace::new(&f.model, &pose0, &problem);
    let mut params = problem.params_from_pose(&pose0);
    problem.set_reference(&params, &mut ws);
    params[problem.scale_index()] = -0.3;
    let zero = LossWeights { kp: 0.0, cont: 0.0, pen: 0.0, reg: 0.0 };
    let t = problem.evaluate(&params, LossWeights { cont: 1.0, ..zero }, true, &mut ws, false);
    assert!(t.cont > 1e-7, "palm not off the surface: {t:?}");
    for squared in [true, false] {
        check_gradient(&problem, &params, LossWeights { cont: 1.0, ..zero }, squared, &mut ws, "surface");
    }
}

/// The closing part of the contact term, the joint-limit prior and the size anchor: analytic
/// gradients against central differences, each active.
#[test]
fn closing_limits_and_size_anchor_gradients_match_finite_differences() {
    let f = right();
    let pose0 = opened(&f.model, &f.scene.body_pose, Side::Right, 20.0);
    let mut hands = f.hands.clone();
    hands[0].closing_fingers = crate::body::Finger::MANO_ORDER.to_vec();
    let options = GraspFitOptions {
        joint_limits: 10.0,
        hinge_prior: 5.0,
        object_scale_anchor: 1000.0,
        ..Default::default()
    };
    let mut problem =
        Problem::new(&inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &hands), &options).unwrap();
    assert_eq!(problem.hands[0].closing.len(), 5);
    let mut ws = Workspace::new(&f.model, &pose0, &problem);
    let mut params = problem.params_from_pose(&pose0);
    problem.set_reference(&params, &mut ws);
    // Twist every joint past its limits a little, and s_o ≠ 1.
    for k in 0..JOINTS_PER_HAND {
        for c in 0..3 {
            params[3 * k + c] += 0.25 * ((3 * k + c) as f64 * 1.7).sin();
        }
    }
    params[problem.scale_index()] = -0.3;
    let zero = LossWeights { kp: 0.0, cont: 0.0, pen: 0.0, reg: 0.0 };
    let t = problem.evaluate(&params, LossWeights { cont: 1.0, ..zero }, true, &mut ws, false);
    assert!(t.cont > 1e-7, "no finger off the surface: {t:?}");
    for squared in [true, false] {
        check_gradient(&problem, &params, LossWeights { cont: 1.0, ..zero }, squared, &mut ws, "closing");
    }
    // The regulariser with the limits and the anchor: every finger joint's block, and s_o.
    let w = LossWeights { reg: 1.0, ..zero };
    let with = problem.evaluate(&params, w, true, &mut ws, true).reg;
    let a = ws.grad.clone();
    for i in (9..PARAMS_PER_HAND).chain([problem.scale_index()]) {
        let n = fd(&problem, &params, w, true, &mut ws, i, 1e-4);
        assert!((a[i] - n).abs() <= 2e-3 * n.abs().max(1e-2), "reg param {i}: {} vs {n}", a[i]);
    }
    problem.joint_limits = 0.0;
    problem.hinge = 0.0;
    problem.scale_anchor = 0.0;
    let without = problem.evaluate(&params, w, true, &mut ws, false).reg;
    assert!(with > without + 1e-3, "the limits and the anchor add to L_reg: {with} vs {without}");
}

#[test]
fn errors_and_stops_read_as_the_stage_always_wrote_them() {
    use GraspFitError as E;
    let terms = LossTerms { total: f64::NAN, kp: 1.5, cont: f64::NAN, pen: 0.0, reg: 2.0 };
    let cases = [
        (E::BadSdfScale(-1.0), "the SDF scale must be finite and > 0, got -1"),
        (
            E::BadObjectScaleRange { lo: 1.1, hi: 0.9 },
            "object scale range [1.1, 0.9] must be positive and ordered",
        ),
        (E::BadLearningRate { stage: FitStage::Fine, lr: 0.0 }, "lr must be positive, got 0"),
        (E::BadLearningRate { stage: FitStage::Coarse, lr: -1.0 }, "coarse_lr must be positive, got -1"),
        (E::BadPenetrationMargin(-2.0), "penetration_epsilon_mm must be non-negative, got -2"),
        (E::BadFingerBarrier(0.0), "finger_barrier_deg must be positive, got 0"),
        (E::PoseNotFinite, "the input pose is not finite"),
        (E::HandListedTwice(Side::Right), "the right hand is listed twice"),
        (
            E::PairOutOfRange {
                side: Side::Left,
                vertex: 3,
                object_vertices: [1, 2, 3],
                body_vertices: 10,
                object_len: 2,
            },
            "left hand: pair (3, object vertices [1, 2, 3]) out of range (10 body vertices, 2 object vertices)",
        ),
        (
            E::PalmVertexOutOfRange { side: Side::Right, vertex: 12, body_vertices: 10 },
            "right hand: palm vertex 12 out of range (10 body vertices)",
        ),
        (
            E::NonFiniteLoss { stage: FitStage::Fine, iteration: 30, terms },
            "fine stage: non-finite loss at iteration 30 (kp 1.5, cont NaN, pen 0, reg 2)",
        ),
        (
            E::NonFiniteGradient { stage: FitStage::Coarse, iteration: 4 },
            "coarse stage: non-finite gradient at iteration 4",
        ),
    ];
    for (e, text) in cases {
        assert_eq!(e.to_string(), text);
    }
}

#[test]
fn fixed_joints_keep_their_start_bit_for_bit_while_the_rest_moves() {
    // Two hands (coarse then fine stage), fingers opened so the fit has work to do; the right
    // index finger and the left wrist and thumb are pinned.
    let f = both();
    let mut pose0 = f.scene.body_pose.clone();
    for h in &f.hands {
        pose0 = opened(&f.model, &pose0, h.side, 10.0);
    }
    let mut fixed = FixedJoints::NONE;
    fixed.fix_finger(Side::Right, Finger::Index);
    fixed.fix_finger(Side::Left, Finger::Thumb);
    fixed.fix_wrist(Side::Left);
    let short = |fixed| GraspFitOptions {
        fine: StageOptions { iterations: 60, ..GraspFitOptions::default().fine },
        coarse: StageOptions { iterations: 30, ..GraspFitOptions::default().coarse },
        fixed,
        ..GraspFitOptions::default()
    };
    let inputs = inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &f.hands);
    let free = fit_grasp(&inputs, &short(FixedJoints::NONE)).unwrap();
    let pinned = fit_grasp(&inputs, &short(fixed)).unwrap();
    let pinned_joints: Vec<usize> = [(Side::Right, Finger::Index), (Side::Left, Finger::Thumb)]
        .into_iter()
        .flat_map(|(side, finger)| (1..=3).map(move |l| (side, finger, l)))
        .map(|(side, finger, l)| f.model.hand_joint(side, finger, l))
        .chain([f.model.joint(Joint::Wrist(Side::Left))])
        .collect();
    for &j in &pinned_joints {
        // Without the mask the fit turns these joints; with it they are the start, bit for bit.
        assert_ne!(free.pose.rotations[j], pose0.rotations[j], "joint {j} moves when free");
        assert_eq!(
            pinned.pose.rotations[j].to_array().map(f32::to_bits),
            pose0.rotations[j].to_array().map(f32::to_bits)
        );
    }
    // The other fingers of the right hand still move.
    let middle = f.model.hand_joint(Side::Right, Finger::Middle, 1);
    assert_ne!(pinned.pose.rotations[middle], pose0.rotations[middle]);
    assert!(fixed.is_fixed(Side::Left, 2) && !fixed.is_fixed(Side::Right, 2));
    assert!(!fixed.is_empty() && FixedJoints::NONE.is_empty());
}

/// `cargo test --release --lib optim::grasp_fit -- --ignored timing --nocapture`
#[test]
#[ignore]
fn timing() {
    for (label, f) in [("one hand", right()), ("two hands", both())] {
        let mut pose0 = f.scene.body_pose.clone();
        for h in &f.hands {
            pose0 = opened(&f.model, &pose0, h.side, 10.0);
        }
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let t = std::time::Instant::now();
            let out = fit_grasp(
                &inputs(f, &pose0, &f.scene.object_camera, &f.sdf, &f.hands),
                &GraspFitOptions::default(),
            )
            .unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            assert!(pose_is_finite(&out.pose));
        }
        let n: usize = f.hands.iter().map(|h| f.model.hand_region(h.side).len()).sum();
        eprintln!("{label}: {:.1} ms ({n} hand-region vertices)", 1e3 * best);
    }
    // Where one fine iteration of one hand goes.
    let f = right();
    let options = GraspFitOptions::default();
    let problem =
        Problem::new(&inputs(f, &f.scene.body_pose, &f.scene.object_camera, &f.sdf, &f.hands), &options)
            .unwrap();
    let mut ws = Workspace::new(&f.model, &f.scene.body_pose, &problem);
    let params = problem.params_from_pose(&f.scene.body_pose);
    let n = 2000;
    let time = |label: &str, ws: &mut Workspace, run: &mut dyn FnMut(&mut Workspace)| {
        let t = std::time::Instant::now();
        for _ in 0..n {
            run(ws);
        }
        eprintln!("{label}: {:.2} µs", 1e6 * t.elapsed().as_secs_f64() / n as f64);
    };
    let hand = &problem.hands[0];
    time("set_skeleton", &mut ws, &mut |ws| problem.set_skeleton(&params, ws));
    time("skin", &mut ws, &mut |ws| f.model.posed_vertices_of(&ws.skel, &hand.vertices, &mut ws.posed));
    time("sdf", &mut ws, &mut |ws| {
        let mut acc = 0.0;
        for &li in &hand.region {
            acc += f.sdf.scaled_value_and_gradient(ws.posed[li as usize], 1.0).value;
        }
        std::hint::black_box(acc);
    });
    let w = Schedule::fine(&options.fine).weights(0);
    time("evaluate", &mut ws, &mut |ws| {
        problem.evaluate(&params, w, true, ws, false);
    });
    time("evaluate + gradient", &mut ws, &mut |ws| {
        problem.evaluate(&params, w, true, ws, true);
    });
    eprintln!(
        "{} joints, {} dirty, {} vertices",
        f.model.num_joints(),
        problem.dirty.len(),
        hand.vertices.len()
    );
}

#[test]
fn palm_aligned_keypoints_undo_the_hands_placement() {
    // Keypoints of the true pose, then the hand moved in the image by a similarity (scaled by
    // 1.1, turned 8°, shifted): aligned on the palm, the finger targets are the projections again.
    let f = right();
    let pose0 = &f.scene.body_pose;
    let mut hands = f.hands.clone();
    let kp = f.model.hand_keypoints(&f.model.forward(pose0), Side::Right);
    let (c, r) = (glam::Vec2::new(300.0, 200.0), glam::Vec2::from_angle(8f32.to_radians()));
    for (k, p) in hands[0].keypoints.iter_mut().zip(kp) {
        let q = f.scene.camera.project(p).unwrap();
        *k = c + 1.1 * r.rotate(q - c) + glam::Vec2::new(7.0, -4.0);
    }
    hands[0].confidences = [1.0; 21];
    let options = GraspFitOptions::default();
    let mut problem =
        Problem::new(&inputs(f, pose0, &f.scene.object_camera, &f.sdf, &hands), &options).unwrap();
    let mut ws = Workspace::new(&f.model, pose0, &problem);
    let params = problem.params_from_pose(pose0);
    problem.set_reference(&params, &mut ws);
    let w = LossWeights { kp: 1.0, cont: 0.0, pen: 0.0, reg: 0.0 };
    let raw = problem.evaluate(&params, w, true, &mut ws, false).kp;
    problem.align_finger_targets(&params, &mut ws, true, &EvidenceOptions::OFF);
    let aligned = problem.evaluate(&params, w, true, &mut ws, false).kp;
    assert!(raw > 1.0, "the moved keypoints are off: {raw} px²");
    assert!(aligned < 1e-3, "aligned on the palm, the fingers fit: {aligned} px²");
}

/// The right hand's keypoints: the projections of `pose`'s hand keypoints moved by one image
/// similarity (as the hand's placement error would), then `offsets` added per OpenPose index.
fn moved_keypoints(f: &Fixture, pose: &BodyPose, offsets: &[(usize, Vec2)]) -> Vec<RefineHand> {
    let mut hands = f.hands.clone();
    let kp = f.model.hand_keypoints(&f.model.forward(pose), Side::Right);
    let (c, r) = (Vec2::new(300.0, 200.0), Vec2::from_angle(-5f32.to_radians()));
    for (k, p) in hands[0].keypoints.iter_mut().zip(kp) {
        let q = f.scene.camera.project(p).unwrap();
        *k = c + 0.95 * r.rotate(q - c) + Vec2::new(-6.0, 9.0);
    }
    for &(i, d) in offsets {
        hands[0].keypoints[i] += d;
    }
    hands
}

/// The fingers the evidence rule loosens for `hands` at the true pose, with each finger joint's
/// barrier threshold (degrees) and keypoint weight afterwards.
fn evidence_of(f: &Fixture, hands: &[RefineHand]) -> (Vec<crate::body::Finger>, Vec<f64>, Vec<f32>) {
    let pose0 = &f.scene.body_pose;
    let options = GraspFitOptions::default();
    let mut problem =
        Problem::new(&inputs(f, pose0, &f.scene.object_camera, &f.sdf, hands), &options).unwrap();
    let mut ws = Workspace::new(&f.model, pose0, &problem);
    let params = problem.params_from_pose(pose0);
    problem.set_reference(&params, &mut ws);
    let evidence =
        EvidenceOptions { barrier_deg: 30.0, keypoint_gain: 10.0, noise_factor: 3.0, floor_px: 4.0 };
    problem.align_finger_targets(&params, &mut ws, true, &evidence);
    let h = &problem.hands[0];
    let taus = h.barrier_tau[ARM_JOINTS..].iter().map(|t| t.to_degrees()).collect();
    (h.evidence_fingers.clone(), taus, h.point_weights[..15].to_vec())
}

#[test]
fn evidence_loosens_only_the_fingers_whose_keypoints_disagree() {
    use crate::body::Finger;
    let f = right();
    // Keypoints that agree with the pose up to the hand's placement: nothing is loosened.
    let (fingers, taus, base_weights) = evidence_of(f, &moved_keypoints(f, &f.scene.body_pose, &[]));
    assert!(fingers.is_empty(), "{fingers:?}");
    assert!(taus.iter().all(|&t| (t - 3.0).abs() < 1e-9), "{taus:?}");
    // The index finger's PIP and DIP keypoints (OpenPose 6, 7) 25 px off: the index alone,
    // its three joints (MANO 0–2) at the loosened threshold and its two moved keypoints (finger
    // points 4, 5) ten times the weight.
    let off = [(6, Vec2::new(25.0, 0.0)), (7, Vec2::new(18.0, 17.0))];
    let (fingers, taus, weights) = evidence_of(f, &moved_keypoints(f, &f.scene.body_pose, &off));
    assert_eq!(fingers, vec![Finger::Index]);
    for (j, t) in taus.iter().enumerate() {
        let want = if j < 3 { 30.0 } else { 3.0 };
        assert!((t - want).abs() < 1e-9, "joint {j}: {t}° (want {want}°)");
    }
    for k in 0..15 {
        let gain = if k == 4 || k == 5 { 10.0 } else { 1.0 };
        assert!(
            (weights[k] - gain * base_weights[k]).abs() <= 1e-7,
            "point {k}: {} vs {}",
            weights[k],
            base_weights[k]
        );
    }
    // The same disagreement when the palm's own keypoints scatter by 20 px: within the noise
    // that the palm's residual shows, nothing is loosened.
    let palm = [0usize, 5, 9, 13, 17].map(|i| (i, Vec2::new(if i % 2 == 0 { 20.0 } else { -20.0 }, 0.0)));
    let noisy: Vec<(usize, Vec2)> = off.iter().copied().chain(palm).collect();
    let (fingers, _, _) = evidence_of(f, &moved_keypoints(f, &f.scene.body_pose, &noisy));
    assert!(fingers.is_empty(), "{fingers:?}");
}

/// Every finger keypoint of the right hand dragged 60 px towards the object's centre in the
/// image, and no penetration term: options with which the fit pushes the fingers into the ball.
fn sinking_fit(f: &Fixture) -> (Vec<RefineHand>, GraspFitOptions) {
    let pose0 = &f.scene.body_pose;
    let centre = f.scene.camera.project(f.scene.object_camera.aabb().unwrap().center()).unwrap();
    let kp = f.model.hand_keypoints(&f.model.forward(pose0), Side::Right);
    let mut hands = f.hands.clone();
    for (k, p) in hands[0].keypoints.iter_mut().zip(kp) {
        let q = f.scene.camera.project(p).unwrap();
        *k = q + 60.0 * (centre - q).normalize_or_zero();
    }
    let mut options = GraspFitOptions::default();
    options.fine.iterations = 150;
    options.fine.weights.kp = 10.0;
    options.fine.weights.pen = 0.0;
    options.fine.late_penetration = 0.0;
    options.finger_barrier_deg = 45.0;
    (hands, options)
}

#[test]
fn the_contact_guard_keeps_an_iterate_no_less_plausible_than_the_start() {
    let f = right();
    let pose0 = &f.scene.body_pose;
    let (hands, options) = sinking_fit(f);
    let fit_inputs = inputs(f, pose0, &f.scene.object_camera, &f.sdf, &hands);
    let exact = super::measure::ExactObject::new(&f.scene.object_camera).unwrap();
    let plausibility = |pose: &BodyPose, s_o: f64| {
        let problem = Problem::new(&fit_inputs, &options).unwrap();
        let mut ws = Workspace::new(&f.model, pose, &problem);
        let mut params = problem.params_from_pose(pose);
        params[problem.scale_index()] = problem.scale.inverse(s_o);
        problem.plausibility(&params, &mut ws, Some(&exact))[0]
    };
    let start = plausibility(pose0, 1.0);
    let free = fit_grasp(&fit_inputs, &options).unwrap();
    let free_end = plausibility(&free.pose, free.object_scale);
    assert!(free_end < start - 0.05, "the unguarded fit sinks the fingers in: {start} → {free_end}");
    let guarded = fit_grasp(&fit_inputs, &GraspFitOptions { contact_guard: true, ..options }).unwrap();
    let guarded_end = plausibility(&guarded.pose, guarded.object_scale);
    assert!(guarded_end >= start, "guarded: {start} → {guarded_end}");
    assert!(guarded.fine.curves.guard_rejected > 0);
    assert!(guarded.fine.curves.best.total >= free.fine.curves.best.total);
}

/// The contact guard's plausibility is the evaluation's CPP (`metrics::contact` on the scaled
/// object mesh), at the start, at a fit that sinks the fingers in and at an opened hand: the guard
/// measures near the band's edges on the mesh, not on the grid.
#[test]
fn the_guards_plausibility_is_the_evaluations_cpp() {
    use crate::metrics::contact::{SignedDistanceToMesh, contact_metrics};
    let f = right();
    let pose0 = &f.scene.body_pose;
    let (hands, options) = sinking_fit(f);
    // A coarse grid (cells of about a centimetre), whose distances near the surface are off the
    // mesh's by millimetres.
    let coarse =
        SdfGrid::build(&f.scene.object_camera, SdfGridOptions { resolution: 16, ..Default::default() })
            .unwrap();
    let fit_inputs = inputs(f, pose0, &f.scene.object_camera, &coarse, &hands);
    let sunk = fit_grasp(&fit_inputs, &options).unwrap();
    let mut grid_off = 0usize;
    let exact = super::measure::ExactObject::new(&f.scene.object_camera).unwrap();
    let opened_pose = opened(&f.model, pose0, Side::Right, 10.0);
    let region_ids = f.model.hand_region(Side::Right);
    for (name, pose, s_o) in
        [("start", pose0, 1.0), ("sunk", &sunk.pose, sunk.object_scale), ("opened", &opened_pose, 1.0)]
    {
        let problem = Problem::new(&fit_inputs, &options).unwrap();
        let mut ws = Workspace::new(&f.model, pose, &problem);
        let mut params = problem.params_from_pose(pose);
        params[problem.scale_index()] = problem.scale.inverse(s_o);
        let s = problem.scale.value(params[problem.scale_index()]) as f32;
        let guard = problem.plausibility(&params, &mut ws, Some(&exact))[0];
        let grid = problem.plausibility(&params, &mut ws, None)[0];
        let object = TriMesh::new(
            f.scene.object_camera.positions.iter().map(|&p| s * p).collect(),
            f.scene.object_camera.triangles.clone(),
        );
        let body = f.model.pose_mesh(pose);
        let region: Vec<Vec3> = region_ids.iter().map(|&v| body.positions[v as usize]).collect();
        let c = contact_metrics(&region, &SignedDistanceToMesh::new(&object).unwrap());
        let cpp = c.cpp_percent / 100.0;
        eprintln!(
            "{name}: guard {guard:.4}, grid alone {grid:.4}, evaluation {cpp:.4} ({} near)",
            c.near_vertices
        );
        grid_off += usize::from((grid - cpp).abs() > 1.0 / c.near_vertices.max(1) as f64 + 1e-12);
        // Within one vertex (a vertex exactly at an edge may round either way).
        assert!(
            (guard - cpp).abs() <= 1.0 / c.near_vertices.max(1) as f64 + 1e-12,
            "{name}: guard {guard} vs the evaluation's CPP {cpp}"
        );
    }
    assert!(grid_off > 0, "the coarse grid alone agrees with the mesh everywhere: the test shows nothing");
    // A hand drawn off the object (the body 30 cm aside): no vertex within 10 mm, which the
    // evaluation counts as CPP 0, and so must the guard, or a fit that leaves the object passes it.
    let mut away = pose0.clone();
    away.translation += Vec3::new(0.3, 0.0, 0.0);
    let problem = Problem::new(&fit_inputs, &options).unwrap();
    let mut ws = Workspace::new(&f.model, &away, &problem);
    let params = problem.params_from_pose(&away);
    let body = f.model.pose_mesh(&away);
    let region: Vec<Vec3> = region_ids.iter().map(|&v| body.positions[v as usize]).collect();
    let c = contact_metrics(&region, &SignedDistanceToMesh::new(&f.scene.object_camera).unwrap());
    assert_eq!((c.near_vertices, c.cpp_percent), (0, 0.0));
    assert_eq!(problem.plausibility(&params, &mut ws, Some(&exact))[0], 0.0);
}
