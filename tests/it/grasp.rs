//! The contact and refinement stages (`contact` … `metrics`) end to end on synthetic scenes.

use std::path::PathBuf;

use grasphoi::body::{BodyModel, Joint, Side};
use grasphoi::io::SceneBundle;
use grasphoi::math::{Affine3A, Vec3};
use grasphoi::pipeline::run::load_body_model;
use grasphoi::pipeline::{Overrides, PipelineConfig, PipelineRun, StageId, run_pipeline, run_stages};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

/// A synthetic bundle in a temporary folder, removed on drop.
struct Scene {
    dir: PathBuf,
    bundle: SceneBundle,
    model: BodyModel,
}

impl Drop for Scene {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn scene(object: &str, seed: u64, hands: HandsChoice, noise: NoisePreset) -> Scene {
    let model = BodyModel::builtin_makehuman().unwrap();
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    // A mesh path names the folder by its file stem.
    let tag = std::path::Path::new(object).file_stem().and_then(|s| s.to_str()).unwrap_or("object");
    let dir = std::env::temp_dir().join(format!("grasphoi-grasp-{tag}-{seed}-{k}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let s = generate(
        &model,
        &SynthOptions { object: object.into(), seed, hands, noise, pose_init: true, amodal: true },
    )
    .unwrap();
    grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let model = load_body_model(&bundle).unwrap();
    Scene { dir, bundle, model }
}

fn run_all(s: &Scene, config: &PipelineConfig) -> PipelineRun {
    run_pipeline(&s.bundle, &s.model, config, StageId::Metrics, |_| {}).unwrap()
}

fn warnings(run: &PipelineRun, stage: StageId) -> Vec<String> {
    run.record(stage).map(|r| r.warnings.clone()).unwrap_or_default()
}

/// Largest displacement of the arm and hand joints of `side` between two poses, metres.
fn joint_motion(
    model: &BodyModel,
    a: &grasphoi::body::BodyPose,
    b: &grasphoi::body::BodyPose,
    side: Side,
) -> f32 {
    let (sa, sb) = (model.forward(a), model.forward(b));
    [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)]
        .into_iter()
        .chain(Joint::hand(side))
        .map(|j| (sa.joint_position(model.joint(j)) - sb.joint_position(model.joint(j))).length())
        .fold(0.0, f32::max)
}

/// Issue acceptance on the `paper` preset: CPP after refinement ≥ 90 % (the anchored seating
/// often leaves the input without penetration, CPP 100 %, so "above the input's" no longer
/// applies), mean PD ≤ 3 mm, hand PA-MPJPE not worse than the input's; every output finite.
#[test]
fn refinement_improves_contact_on_paper_noise() {
    let mut report = Vec::new();
    for (object, seed) in [("can", 1), ("ball", 5), ("milk", 6), ("lemon", 2), ("mug", 3)] {
        let s = scene(object, seed, HandsChoice::Right, NoisePreset::Paper);
        let run = run_all(&s, &PipelineConfig::default());
        let m = run.metrics.as_ref().unwrap();
        let (b, a) = (&m.before, &m.after);
        let (pa_b, pa_a) = (b.hands[0].pa_mpjpe_mm.unwrap(), a.hands[0].pa_mpjpe_mm.unwrap());
        report.push(format!(
            "{object}/{seed}: CPP {:.1} → {:.1} %, PD {:.2} → {:.2} mm, IV {:.2} → {:.2} cm³, PA-MPJPE {pa_b:.2} → {pa_a:.2} mm, N {:.4}",
            b.cpp_percent,
            a.cpp_percent,
            b.pd_mean_mm,
            a.pd_mean_mm,
            b.iv_cm3,
            a.iv_cm3,
            run.seat.as_ref().unwrap().n
        ));
        eprintln!("{}", report.last().unwrap());
        assert!(a.cpp_percent >= 90.0, "{object}: CPP {} → {}", b.cpp_percent, a.cpp_percent);
        assert!(a.pd_mean_mm <= 3.0, "{object}: mean PD {} mm", a.pd_mean_mm);
        // "Not worse than the input's", within 1.5 mm (`accuracy.rs` measures the improvement
        // on held-out scenes): all five improve now (−1.5 … −9.4 mm; CPP 100 % on every one, the
        // mug 91.9 → 100 %, which the grid-measured contact guard once let fall to 89.3 %).
        assert!(pa_a <= pa_b + 1.5, "{object}: hand PA-MPJPE {pa_b} → {pa_a} mm");
        assert!(run.final_object().as_ref().unwrap().positions.iter().all(|p| p.is_finite()));
        assert_eq!(run.records.len(), StageId::ALL.len());
    }
}

/// On the true grasp (noise `none`) refinement keeps contact and barely moves the joints: the
/// issue's target, < 3 mm for every arm and hand joint.
#[test]
fn refinement_keeps_a_true_grasp() {
    for (object, seed) in [("can", 1), ("lemon", 2), ("milk", 6)] {
        let s = scene(object, seed, HandsChoice::Right, NoisePreset::None);
        let run = run_all(&s, &PipelineConfig::default());
        let m = run.metrics.as_ref().unwrap();
        assert!(m.after.cpp_percent >= 80.0, "{object}: CPP {}", m.after.cpp_percent);
        let moved = joint_motion(
            &s.model,
            &run.hands.as_ref().unwrap().pose,
            run.body_pose.as_ref().unwrap(),
            Side::Right,
        );
        eprintln!(
            "{object}: CPP {:.1} %, joints moved {:.2} mm, N {:.4}",
            m.after.cpp_percent,
            1e3 * moved,
            run.seat.as_ref().unwrap().n
        );
        assert!(moved < 0.003, "{object}: joints moved {} mm", 1e3 * moved);
    }
}

/// Two contacting hands run the coarse two-arm stage before the fine one.
#[test]
fn two_hands_run_the_coarse_stage() {
    let s = scene("bread", 2, HandsChoice::Both, NoisePreset::Paper);
    let run = run_all(&s, &PipelineConfig::default());
    let contact = run.contact.as_ref().unwrap();
    assert_eq!(contact.num_contacting(), 2, "{contact:?}");
    let refine = run.refine.as_ref().unwrap();
    let coarse = refine.coarse.as_ref().expect("the coarse stage ran");
    assert_eq!(coarse.total.len(), PipelineConfig::default().refine.coarse_iterations as usize + 1);
    assert!(coarse.best.total <= coarse.start.total);
    assert_eq!(run.metrics.as_ref().unwrap().after.hands.len(), 2);
}

/// A link whose hand box barely touches S_a is demoted; with no contacting hand, seating and
/// refinement keep the placement and say so.
#[test]
fn a_rejected_link_leaves_the_placement_and_is_flagged() {
    let mut s = scene("can", 1, HandsChoice::Right, NoisePreset::None);
    // Move the hand box away from the object: it overlaps S_a by fewer than 25 px.
    let obj = s.bundle.object_mask.bounding_box().unwrap();
    let w = f64::from(s.bundle.object_mask.width);
    let x0 = if f64::from(obj.x0) > w / 2.0 { 0.0 } else { w - 40.0 };
    s.bundle.manifest.hands[0].bbox = [x0, 0.0, x0 + 40.0, 40.0];
    let run = run_all(&s, &PipelineConfig::default());
    let contact = run.contact.as_ref().unwrap();
    assert_eq!(contact.num_contacting(), 0);
    assert!(
        warnings(&run, StageId::Contact).iter().any(|w| w.contains("demoted")),
        "{:?}",
        warnings(&run, StageId::Contact)
    );
    let placed = run.placed_object.as_ref().unwrap();
    assert_eq!(run.seat.as_ref().unwrap().n, 1.0, "nothing to seat against");
    assert_eq!(run.final_object().as_ref().unwrap().positions.len(), placed.positions.len());
    assert!(!warnings(&run, StageId::Refine).is_empty());
}

/// A hand without enough ray pairs falls back to nearest-surface contact, flagged, and still
/// ends finite.
#[test]
fn too_few_pairs_fall_back_to_nearest_surface() {
    let s = scene("can", 1, HandsChoice::Right, NoisePreset::None);
    let mut config = PipelineConfig::default();
    config.pairs.min_pairs = 100_000;
    let run = run_all(&s, &config);
    let pairs = run.pairs.as_ref().unwrap();
    assert!(pairs.hands[0].nearest_surface);
    assert!(!warnings(&run, StageId::Pairs).is_empty());
    assert!(run.seat.as_ref().unwrap().nearest_surface);
    assert!(run.seat.as_ref().unwrap().n.is_finite());
    let m = run.metrics.as_ref().unwrap();
    assert!(m.after.pd_mean_mm.is_finite() && m.after.cpp_percent.is_finite());
}

/// A phone-like box, 8.5 mm × 7 cm × 15 cm, as an OBJ in `dir`: thinner than four cells of the
/// default 64³ grid, so the object SDF is built refined (`geometry::sdf`).
fn thin_box_obj(dir: &std::path::Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let h = [0.00425, 0.035, 0.075];
    let mut obj = String::new();
    for k in 0..8 {
        let s = |bit: usize, a: usize| if k & bit == 0 { -h[a] } else { h[a] };
        obj += &format!("v {} {} {}\n", s(4, 0), s(2, 1), s(1, 2));
    }
    // Vertex 1 + 4 x + 2 y + z; each face's quad counter-clockwise seen from outside.
    for [a, b, c, d] in [[1, 2, 4, 3], [5, 7, 8, 6], [1, 5, 6, 2], [3, 4, 8, 7], [1, 3, 7, 5], [2, 6, 8, 4]] {
        obj += &format!("f {a} {b} {c}\nf {a} {c} {d}\n");
    }
    let path = dir.join("thin_box.obj");
    std::fs::write(&path, obj).unwrap();
    path
}

/// A thin box (a phone): refinement ends with no more penetration than the seated input had
/// (the coarse default grid resolved the slab with under three cells and let fingers through),
/// give or take two 5 mm voxels of IV, and no vertex deeper than 2.5 mm (the slab's half
/// thickness is 4.25 mm; a grid that signed the phone's inside outside let seed 2 reach 3.95).
#[test]
fn refinement_does_not_push_fingers_through_a_thin_box() {
    let dir = std::env::temp_dir().join(format!("grasphoi-thin-box-{}", std::process::id()));
    let obj = thin_box_obj(&dir);
    let mut report = Vec::new();
    for seed in [1, 2] {
        let s = scene(obj.to_str().unwrap(), seed, HandsChoice::Right, NoisePreset::Paper);
        let run = run_all(&s, &PipelineConfig::default());
        let m = run.metrics.as_ref().unwrap();
        let (b, a) = (&m.before, &m.after);
        let pd_max = a.hands[0].pd_max_mm;
        report.push(format!(
            "seed {seed}: IV {:.2} → {:.2} cm³, CPP {:.1} → {:.1} %, PD max {pd_max:.2} mm",
            b.iv_cm3, a.iv_cm3, b.cpp_percent, a.cpp_percent
        ));
        // Two voxels are 0.25 cm³ only to rounding (2 · 0.005³ m³ · 1e6 is 0.25000000000000006).
        let voxel = 0.005f64.powi(3) * 1e6;
        assert!(a.iv_cm3.is_finite() && a.iv_cm3 <= b.iv_cm3 + 2.0 * voxel + 1e-9, "{}", report.join("\n"));
        assert!(pd_max <= 2.5, "{}", report.join("\n"));
    }
    std::fs::remove_dir_all(&dir).ok();
    eprintln!("{}", report.join("\n"));
}

/// An object too thick to grasp without penetration (the placed object grown 1.3× about its
/// centre): the result is finite and deep penetration left after refinement is flagged.
#[test]
fn an_object_too_thick_to_grasp_is_flagged() {
    let s = scene("ball", 5, HandsChoice::Right, NoisePreset::None);
    let config = PipelineConfig::default();
    let mut run = run_all(&s, &config);
    let c = run.placed_object.as_ref().unwrap().aabb().unwrap().center();
    let grow = Affine3A::from_translation(c)
        * Affine3A::from_scale(Vec3::splat(1.3))
        * Affine3A::from_translation(-c);
    let edit = Overrides { object_edit: Some(grow), ..Overrides::default() };
    run_stages(&s.bundle, &s.model, &config, &mut run, StageId::Contact, StageId::Metrics, &edit, |_| {})
        .unwrap();
    let out = run.refine.as_ref().unwrap();
    assert!(out.object_scale.is_finite());
    assert!(run.body_mesh.as_ref().unwrap().positions.iter().all(|p| p.is_finite()));
    let m = run.metrics.as_ref().unwrap();
    assert!(m.after.pd_mean_mm.is_finite() && m.after.iv_cm3.is_finite());
    let flagged = warnings(&run, StageId::Refine).iter().any(|w| w.contains("penetrat"));
    let pd_max = out.hands[0].pd_max_mm[1];
    assert_eq!(flagged, pd_max > 5.0, "flagged exactly when the grid depth stays above 5 mm: {pd_max} mm");
}

/// The editor's re-runs: a new N re-seats without a new SDF grid; an object edit re-associates
/// and reuses the grid through the rigid motion; stages before the restart are kept.
#[test]
fn resuming_from_seat_and_contact_applies_the_edits() {
    let s = scene("can", 1, HandsChoice::Right, NoisePreset::None);
    let config = PipelineConfig::default();
    let mut run = run_all(&s, &config);
    let placed = run.placed_object.clone().unwrap();
    let grid = run.object_sdf.as_ref().unwrap().0.clone();
    let silhouette_time = run.record(StageId::Silhouette).unwrap().seconds;

    let edit = Overrides { seat_n: Some(1.05), ..Overrides::default() };
    run_stages(&s.bundle, &s.model, &config, &mut run, StageId::Seat, StageId::Metrics, &edit, |_| {})
        .unwrap();
    assert_eq!(run.seat.as_ref().unwrap().n, 1.05);
    let seated = &run.seat.as_ref().unwrap().seated;
    for (p, q) in seated.positions.iter().zip(&placed.positions) {
        assert!((*p - 1.05 * *q).length() < 1e-6);
    }
    assert!(std::sync::Arc::ptr_eq(&run.object_sdf.as_ref().unwrap().0, &grid), "N edits keep the SDF grid");
    assert_eq!(run.record(StageId::Silhouette).unwrap().seconds, silhouette_time, "earlier stages are kept");
    assert_eq!(run.records.len(), StageId::ALL.len());

    let shift = Affine3A::from_translation(Vec3::new(0.01, 0.0, 0.0));
    let edit = Overrides { object_edit: Some(shift), ..Overrides::default() };
    run_stages(&s.bundle, &s.model, &config, &mut run, StageId::Contact, StageId::Metrics, &edit, |_| {})
        .unwrap();
    let moved = run.placed_object.as_ref().unwrap();
    assert!((moved.positions[0] - placed.positions[0] - Vec3::new(0.01, 0.0, 0.0)).length() < 1e-6);
    // A rigid edit reuses the grid through the motion instead of rebuilding it: the moved
    // object's vertices lie on the moved grid's zero level.
    assert!(
        std::sync::Arc::ptr_eq(&run.object_sdf.as_ref().unwrap().0, &grid),
        "a moved object reuses the grid"
    );
    let moved_grid = grid.moved_by(&shift).unwrap();
    let worst = moved.positions.iter().map(|&p| moved_grid.value(p).abs()).fold(0.0f32, f32::max);
    assert!(worst < 0.6 * grid.cell_size(), "moved surface off the grid's zero level by {worst} m");
    let scale_edit = Affine3A::from_scale(Vec3::splat(1.2));
    assert!(grid.moved_by(&scale_edit).is_none(), "a scaling edit would need a new grid");

    // Starting after a stage that has not run is an error naming both.
    let mut fresh = PipelineRun::default();
    let e =
        run_stages(&s.bundle, &s.model, &config, &mut fresh, StageId::Seat, StageId::Metrics, &edit, |_| {})
            .unwrap_err();
    assert!(e.to_string().contains("depth"), "{e}");
}

/// The editor's finger edits and locks on a two-handed scene: a bent finger is where refinement
/// starts, a locked finger (and a locked hand's wrist) comes out of a re-run bit-identical to
/// that start while the free fingers move, and the stages before `pairs` are kept.
#[test]
fn finger_edits_start_the_refinement_and_locked_fingers_stay_bit_identical() {
    use grasphoi::body::Finger;
    use grasphoi::pipeline::HandEdits;
    let s = scene("ball", 2, HandsChoice::Both, NoisePreset::Paper);
    let config = PipelineConfig::default();
    let mut run = run_all(&s, &config);
    let hands_pose = run.hands.as_ref().unwrap().pose.clone();
    let refined_free = run.refine.as_ref().unwrap().pose.clone();
    let sides: Vec<Side> = run.hands.as_ref().unwrap().hands.iter().map(|h| h.side).collect();
    assert_eq!(sides.len(), 2, "a two-handed scene");
    let m = &s.model;
    let joints = |side, finger| [1, 2, 3].map(|l| m.hand_joint(side, finger, l));

    let mut edits = HandEdits::default();
    // Right index bent 0.2 rad further about its current axes and locked; left thumb locked as
    // it is; the whole left hand's wrist locked.
    let bent = joints(Side::Right, Finger::Index).map(|j| hands_pose.rotations[j] * 1.2 + Vec3::splat(0.01));
    edits.finger_mut(Side::Right, Finger::Index).rotations = Some(bent);
    edits.finger_mut(Side::Right, Finger::Index).locked = true;
    edits.finger_mut(Side::Left, Finger::Thumb).locked = true;
    edits.hand_mut(Side::Left).wrist_locked = true;
    let overrides = Overrides { hands: edits, ..Overrides::default() };
    let silhouette = run.record(StageId::Silhouette).unwrap().seconds;
    run_stages(&s.bundle, &s.model, &config, &mut run, StageId::Pairs, StageId::Metrics, &overrides, |_| {})
        .unwrap();
    assert_eq!(run.record(StageId::Silhouette).unwrap().seconds, silhouette, "placement was kept");
    let edited = run.edited_pose.clone().expect("the bent finger makes an edited start");
    assert_eq!(run.body_pose_after(StageId::Seat, &s.bundle, m), edited);
    let refined = run.refine.as_ref().unwrap().pose.clone();
    let bits = |v: Vec3| v.to_array().map(f32::to_bits);
    for (j, r) in joints(Side::Right, Finger::Index).into_iter().zip(bent) {
        assert_eq!(bits(edited.rotations[j]), bits(r), "the edit is the start");
        assert_eq!(bits(refined.rotations[j]), bits(r), "a locked finger is not moved");
    }
    let pinned_left: Vec<usize> =
        joints(Side::Left, Finger::Thumb).into_iter().chain([m.joint(Joint::Wrist(Side::Left))]).collect();
    for &j in &pinned_left {
        assert_eq!(bits(refined.rotations[j]), bits(hands_pose.rotations[j]));
        assert_ne!(refined_free.rotations[j], hands_pose.rotations[j], "joint {j} moves when free");
    }
    // Free fingers still move.
    let free = joints(Side::Right, Finger::Middle)[0];
    assert_ne!(refined.rotations[free], edited.rotations[free]);

    // A re-run of the refinement alone (a lock toggled back on: the editor's path) leaves every
    // locked joint as it was, bit for bit.
    let again = refined.clone();
    run_stages(&s.bundle, &s.model, &config, &mut run, StageId::Refine, StageId::Metrics, &overrides, |_| {})
        .unwrap();
    let refined2 = &run.refine.as_ref().unwrap().pose;
    for j in joints(Side::Right, Finger::Index).into_iter().chain(pinned_left) {
        assert_eq!(bits(refined2.rotations[j]), bits(again.rotations[j]));
    }
    // No edits: back to the unedited run exactly.
    run_stages(
        &s.bundle,
        &s.model,
        &config,
        &mut run,
        StageId::Pairs,
        StageId::Metrics,
        &Overrides::default(),
        |_| {},
    )
    .unwrap();
    assert!(run.edited_pose.is_none());
    assert_eq!(run.refine.as_ref().unwrap().pose, refined_free);
}
