//! Pipeline stages on synthetic scenes with known ground truth.

use grasphoi::body::BodyModel;
use grasphoi::math::Vec3;
use grasphoi::pipeline::{StageId, apply_gauge, depth_gauge};
use grasphoi::raster::{DepthMap, Mask};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

#[test]
fn depth_gauge_recovers_an_injected_bias() {
    let model = BodyModel::builtin_makehuman().unwrap();
    for (seed, noise) in
        [(1, NoisePreset::Paper), (2, NoisePreset::Paper), (3, NoisePreset::Hard), (4, NoisePreset::None)]
    {
        let opts = SynthOptions {
            object: "can".into(),
            seed,
            hands: HandsChoice::Right,
            noise,
            pose_init: true,
            amodal: true,
        };
        let s = generate(&model, &opts).unwrap();
        let g = depth_gauge(&s.body_mesh, &s.camera, &s.depth_estimate).unwrap();
        let recovered = g.gamma * (1.0 + s.depth_bias);
        assert!(
            (recovered - 1.0).abs() < 0.02,
            "seed {seed} {noise:?}: γ {} for bias {} → {recovered}",
            g.gamma,
            s.depth_bias
        );
        assert!(g.samples > 1000, "front-facing body vertices with depth: {}", g.samples);
        let aligned = apply_gauge(&s.depth_estimate, g.gamma);
        let (k, d) = s.depth_true.values_m.iter().enumerate().find(|(_, d)| **d > 0.0).unwrap();
        assert!((f64::from(aligned.values_m[k]) / f64::from(*d) - 1.0).abs() < 0.1);
    }
}

#[test]
fn depth_gauge_rejects_unusable_input_with_a_clear_error() {
    let model = BodyModel::builtin_makehuman().unwrap();
    let s = generate(&model, &SynthOptions::default()).unwrap();
    let empty = DepthMap { values_m: vec![0.0; s.depth_true.values_m.len()], ..s.depth_true.clone() };
    let e = depth_gauge(&s.body_mesh, &s.camera, &empty).unwrap_err();
    assert_eq!(e.stage, StageId::Depth);
    assert!(e.to_string().contains("valid depth"), "{e}");
    let small = DepthMap { width: 10, height: 10, values_m: vec![1.0; 100] };
    assert!(depth_gauge(&s.body_mesh, &s.camera, &small).unwrap_err().to_string().contains("10×10"));
    let behind = s.body_mesh.translated(grasphoi::math::Vec3::new(0.0, 0.0, -10.0));
    assert!(depth_gauge(&behind, &s.camera, &s.depth_true).is_err());
}

#[test]
fn metric_scale_is_near_the_true_size_and_falls_back_when_depth_is_missing() {
    use grasphoi::pipeline::{PipelineConfig, metric_scale};
    let model = BodyModel::builtin_makehuman().unwrap();
    let config = PipelineConfig::default();
    let mut ratios = Vec::new();
    // (object, seed, noise, accepted range of s_sph × the estimate's wrong scale factor)
    let cases = [
        ("can", 1, NoisePreset::None, 0.45..=1.45),
        ("milk", 2, NoisePreset::None, 0.45..=1.45),
        ("ball", 5, NoisePreset::None, 0.45..=1.45),
        ("mug", 3, NoisePreset::Paper, 0.5..=1.7),
        ("gelatin_box", 4, NoisePreset::Paper, 0.5..=1.7),
        ("ball", 5, NoisePreset::Paper, 0.5..=1.7),
    ];
    for (object, seed, noise, range) in cases {
        let opts = SynthOptions { object: object.into(), seed, noise, ..SynthOptions::default() };
        let s = generate(&model, &opts).unwrap();
        let g = depth_gauge(&s.body_mesh, &s.camera, &s.depth_estimate).unwrap();
        let depth = apply_gauge(&s.depth_estimate, g.gamma);
        let mut warnings = Vec::new();
        let out = metric_scale(
            &s.object_estimate,
            &s.camera,
            &depth,
            &s.object_mask,
            &s.object_mask,
            None,
            &config.scale,
            &mut warnings,
        )
        .unwrap();
        assert!(!out.fallback && warnings.is_empty(), "{object}: {warnings:?}");
        // The right answer undoes the estimate's wrong scale factor.
        let ratio = out.s_sph * s.object_scale_factor;
        ratios.push((object, ratio));
        // Without noise only the visible front is seen, so the sphere statistic can under-read
        // (occluded parts) or over-read (a visible cap's median lies on its surface, √2 R from
        // the rim);
        // 1 % per-pixel depth noise (≈ 17 mm at 1.7 m) spreads the cloud and over-reads small
        // objects. Either way it must land where the silhouette stage can finish the job.
        assert!(
            range.contains(&ratio),
            "{object} {noise:?}: s_sph × factor = {ratio}, {} points",
            out.cloud.len()
        );
        assert!(out.cloud.len() >= 30);
    }
    eprintln!("s_sph × scale factor: {ratios:?}");

    // No valid depth in S_vis: the mask-extent fallback, flagged; no depth anywhere: an error.
    let s = generate(&model, &SynthOptions::default()).unwrap();
    let mut holed = s.depth_true.clone();
    for (k, on) in s.object_mask.data.iter().enumerate() {
        if *on {
            holed.values_m[k] = 0.0;
        }
    }
    let amodal = s.object_amodal_mask.clone();
    let mut warnings = Vec::new();
    let out = metric_scale(
        &s.object_estimate,
        &s.camera,
        &holed,
        &s.object_mask,
        &amodal,
        None,
        &config.scale,
        &mut warnings,
    )
    .unwrap();
    assert!(out.fallback && warnings.iter().any(|w| w.message.contains("amodal mask")));
    let ratio = out.s_sph * s.object_scale_factor;
    assert!((0.5..=1.5).contains(&ratio), "fallback scale ratio {ratio}");
    let none = DepthMap { values_m: vec![0.0; holed.values_m.len()], ..holed };
    let e = metric_scale(
        &s.object_estimate,
        &s.camera,
        &none,
        &s.object_mask,
        &amodal,
        None,
        &config.scale,
        &mut Vec::new(),
    );
    assert!(e.unwrap_err().to_string().contains("cannot be estimated"));
}

#[test]
fn hand_assembly_gradient_matches_finite_differences() {
    use grasphoi::body::{Joint, Side, SkinnedPoint};
    use grasphoi::math::{Vec2, Vec3};
    use grasphoi::pipeline::hands::{FINGER_JOINT_KEYPOINTS, reprojection_loss_and_grad};
    let model = BodyModel::builtin_makehuman().unwrap();
    let s = generate(&model, &SynthOptions::default()).unwrap();
    let mut pose = s.body_estimate.clone();
    let all = model.hand_keypoint_points(Side::Right);
    let points: Vec<SkinnedPoint> = FINGER_JOINT_KEYPOINTS.iter().map(|&i| all[i]).collect();
    let targets: Vec<(Vec2, f32)> = FINGER_JOINT_KEYPOINTS
        .iter()
        .map(|&i| (s.hands[0].est_keypoints[i] + Vec2::new(4.0, -3.0), 0.8))
        .collect();
    for joint in [Joint::Elbow(Side::Right), Joint::Wrist(Side::Right), Joint::Shoulder(Side::Right)] {
        let j = model.joint(joint);
        let skel = model.forward(&pose);
        let (_, grad) = reprojection_loss_and_grad(&model, &skel, &s.camera, &points, &targets, j);
        let base = pose.rotations[j];
        let h = 1e-3_f32;
        for c in 0..3 {
            let mut e = Vec3::ZERO;
            e[c] = h;
            let mut eval = |theta: Vec3| {
                pose.set_model_joint(j, theta);
                reprojection_loss_and_grad(&model, &model.forward(&pose), &s.camera, &points, &targets, j).0
            };
            let fd = (eval(base + e) - eval(base - e)) / (2.0 * f64::from(h));
            pose.set_model_joint(j, base);
            let an = f64::from(grad[c]);
            assert!(
                (an - fd).abs() <= 2e-3 * fd.abs().max(an.abs()) + 1e-2,
                "{joint:?}[{c}]: analytic {an} vs finite difference {fd}"
            );
        }
    }
}

#[test]
fn hand_assembly_fits_wrists_and_fingers_to_the_keypoints() {
    use grasphoi::pipeline::{PipelineConfig, assemble_hands};
    use grasphoi::synth::write::manifest;
    let model = BodyModel::builtin_makehuman().unwrap();
    for (seed, hands) in [(1, HandsChoice::Right), (2, HandsChoice::Both)] {
        let opts = SynthOptions {
            object: "can".into(),
            seed,
            hands,
            noise: NoisePreset::Paper,
            pose_init: true,
            amodal: true,
        };
        let s = generate(&model, &opts).unwrap();
        let m = manifest(&s, &model);
        let mut warnings = Vec::new();
        let out = assemble_hands(
            &model,
            &s.body_estimate,
            &s.camera,
            &m.hands,
            &PipelineConfig::default().hands,
            &mut warnings,
        )
        .unwrap();
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(out.hands.len(), m.hands.len());
        for h in &out.hands {
            eprintln!(
                "seed {seed} {:?}: wrist {:?} px, fingers RMS {:?} px, box IoU {:.2}",
                h.side, h.wrist_error_px, h.finger_rms_px, h.box_iou
            );
            assert_eq!(
                grasphoi::synth::scene::hand_side(h.side),
                m.hands[h.entry].side,
                "assigned by overlap"
            );
            assert!(
                h.wrist_error_px[1] <= h.wrist_error_px[0] && h.wrist_error_px[1] < 6.0,
                "seed {seed}: wrist {:?}",
                h.wrist_error_px
            );
            assert!(
                h.finger_rms_px[1] <= h.finger_rms_px[0] && h.finger_rms_px[1] < 12.0,
                "seed {seed}: fingers {:?}",
                h.finger_rms_px
            );
            assert!(h.box_iou > 0.3, "the assembled hand lands on its box: IoU {}", h.box_iou);
        }
    }
}

#[test]
fn initial_pose_uses_the_bundle_then_registration_then_the_mask() {
    use grasphoi::math::Vec3;
    use grasphoi::pipeline::{PipelineConfig, PoseSource, initial_pose, metric_scale};
    use grasphoi::synth::write::manifest;
    let model = BodyModel::builtin_makehuman().unwrap();
    let config = PipelineConfig::default();
    for (object, seed) in [("can", 1), ("gelatin_box", 2), ("milk", 3)] {
        let opts = SynthOptions {
            object: object.into(),
            seed,
            hands: HandsChoice::Right,
            noise: NoisePreset::None,
            pose_init: false,
            amodal: true,
        };
        let s = generate(&model, &opts).unwrap();
        let amodal = &s.object_amodal_mask;
        let mut w = Vec::new();
        let scale = metric_scale(
            &s.object_estimate,
            &s.camera,
            &s.depth_true,
            &s.object_mask,
            amodal,
            None,
            &config.scale,
            &mut w,
        )
        .unwrap();
        // Registration at the true size, so only the pose is under test.
        let true_size = s.object_estimate.transformed(&grasphoi::math::Affine3A::from_scale(Vec3::splat(
            (1.0 / s.object_scale_factor) as f32,
        )));
        let mut warnings = Vec::new();
        let out =
            initial_pose(&true_size, &s.camera, amodal, &scale.cloud, None, None, 30, &mut warnings).unwrap();
        assert_eq!(out.source, PoseSource::Registration);
        assert!(warnings.iter().any(|w| w.message.contains("registering")));
        let centre_error = (Vec3::from_array(out.translation) - s.object_translation).length();
        eprintln!(
            "{object}: registration IoU {:.3}, centre error {:.1} mm, residual {:?}",
            out.iou,
            1000.0 * centre_error,
            out.cloud_residual_m
        );
        assert!(out.iou > 0.7, "{object}: IoU {}", out.iou);
        assert!(centre_error < 0.03, "{object}: centre off by {centre_error} m");

        // The bundle's pose wins when present.
        let m =
            manifest(&generate(&model, &SynthOptions { pose_init: true, ..opts.clone() }).unwrap(), &model);
        let given = m.object.pose_init.unwrap();
        let out = initial_pose(
            &true_size,
            &s.camera,
            amodal,
            &scale.cloud,
            Some(&given),
            None,
            30,
            &mut Vec::new(),
        )
        .unwrap();
        assert_eq!(out.source, PoseSource::Bundle);
        assert!(out.iou > 0.9, "the true pose matches the silhouette: {}", out.iou);

        // No cloud and no pose: mask-centred at the hand's depth, flagged.
        let hand_z = s.object_translation.z;
        let mut warnings = Vec::new();
        let out =
            initial_pose(&true_size, &s.camera, amodal, &[], None, Some(hand_z), 30, &mut warnings).unwrap();
        assert_eq!(out.source, PoseSource::MaskCentred);
        assert!(warnings.iter().any(|w| w.message.contains("mask-centred")));
        assert!(out.iou > 0.2 && out.translation.iter().all(|v| v.is_finite()));
        assert!(initial_pose(&true_size, &s.camera, amodal, &[], None, None, 30, &mut Vec::new()).is_err());
    }
}

/// The object of `run` rasterized into the full image.
fn placed_mask(
    run: &grasphoi::pipeline::PipelineRun,
    camera: grasphoi::io::manifest::CameraIntrinsics,
) -> Mask {
    use grasphoi::synth::raster::{RasterMesh, RasterScene, rasterize};
    let mesh = run.final_object().expect("a placed object");
    let out = rasterize(&RasterScene::new(camera).with_mesh(RasterMesh::uniform(mesh, Vec3::ONE, 1)));
    Mask::new(camera.width, camera.height, (0..out.depth_m.len()).map(|k| out.is_covered(k)).collect())
        .unwrap()
}

/// Issue acceptance on the `paper` preset over several objects and seeds: after `silhouette`
/// the object's metric size is within 10 %, its centroid within 3 cm, and its IoU with the true
/// full-object silhouette at least 0.85.
#[test]
fn silhouette_placement_meets_size_centre_and_iou_targets_on_paper_noise() {
    use grasphoi::io::SceneBundle;
    use grasphoi::metrics::mask_iou;
    use grasphoi::pipeline::run::{load_body_model, run_pipeline};
    use grasphoi::pipeline::{PipelineConfig, StageId};
    let model = BodyModel::builtin_makehuman().unwrap();
    let mut report = Vec::new();
    for (object, seed) in [("can", 1), ("mug", 3), ("lemon", 2), ("gelatin_box", 4), ("milk", 6)] {
        let dir = std::env::temp_dir().join(format!("grasphoi-pipeline-iou-{object}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        let opts = SynthOptions { object: object.into(), seed, ..SynthOptions::default() };
        assert_eq!(opts.noise, NoisePreset::Paper);
        let s = generate(&model, &opts).unwrap();
        grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
        let bundle = SceneBundle::load(&dir).unwrap();
        let body = load_body_model(&bundle).unwrap();
        let run =
            run_pipeline(&bundle, &body, &PipelineConfig::default(), StageId::Silhouette, |_| {}).unwrap();
        let placed = run.final_object().as_ref().unwrap().aabb().unwrap();
        let truth = s.object_camera.aabb().unwrap();
        let size = placed.extent().length() / truth.extent().length();
        let centre = (placed.center() - truth.center()).length();
        let iou = mask_iou(&placed_mask(&run, s.camera), &s.object_amodal_mask).unwrap();
        report.push(format!("{object}/{seed}: size ×{size:.3}, centre {:.1} mm, IoU {iou:.3}", 1e3 * centre));
        assert!((size - 1.0).abs() < 0.1, "{object}: metric size within 10 %: {size}");
        assert!(centre < 0.03, "{object}: centroid within 3 cm: {centre} m");
        assert!(iou >= 0.85, "{object}: IoU with the true full silhouette {iou}");
        std::fs::remove_dir_all(&dir).ok();
    }
    eprintln!("{}", report.join("\n"));
}

/// Bad inputs end a stage with an error naming it, or with a flagged fallback; never a panic and
/// never a non-finite placement.
#[test]
fn bad_inputs_end_in_a_clear_error_or_a_flagged_fallback() {
    use grasphoi::geometry::TriMesh;
    use grasphoi::io::SceneBundle;
    use grasphoi::pipeline::run::{load_body_model, run_pipeline};
    use grasphoi::pipeline::{PipelineConfig, StageId};
    let model = BodyModel::builtin_makehuman().unwrap();
    let dir = std::env::temp_dir().join(format!("grasphoi-pipeline-bad-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let s = generate(&model, &SynthOptions { seed: 2, ..SynthOptions::default() }).unwrap();
    grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
    let good = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&good).unwrap();
    let config = PipelineConfig::default();
    let finite_placement = |run: &grasphoi::pipeline::PipelineRun| {
        run.final_object().as_ref().is_some_and(|m| m.positions.iter().all(|p| p.is_finite()))
    };
    let warnings = |run: &grasphoi::pipeline::PipelineRun| -> Vec<String> {
        run.records.iter().flat_map(|r| r.warnings.iter().cloned()).collect()
    };

    // All-invalid depth: the depth gauge cannot be taken.
    let mut b = good.clone();
    b.depth.values_m.fill(0.0);
    let e = run_pipeline(&b, &body, &config, StageId::Silhouette, |_| {}).unwrap_err();
    assert_eq!(e.stage, StageId::Depth, "{e}");

    // No depth on the object at all: the scale falls back to the mask's extent at the hand's
    // depth, flagged.
    let mut b = good.clone();
    let amodal = b.amodal_mask.clone().unwrap_or_else(|| b.object_mask.clone());
    for (k, d) in b.depth.values_m.iter_mut().enumerate() {
        if b.object_mask.data[k] || amodal.data[k] {
            *d = 0.0;
        }
    }
    let run = run_pipeline(&b, &body, &config, StageId::Silhouette, |_| {}).unwrap();
    assert!(run.scale.as_ref().unwrap().fallback);
    assert!(warnings(&run).iter().any(|w| w.contains("wrist depth")), "{:?}", warnings(&run));
    let ratio = run.scale.as_ref().unwrap().s_sph * s.object_scale_factor;
    assert!((0.4..=2.5).contains(&ratio), "the hand-depth fallback keeps a plausible size: ×{ratio}");
    assert!(finite_placement(&run));

    // No pose init: the tool registers the mesh itself, flagged.
    let mut b = good.clone();
    b.manifest.object.pose_init = None;
    let run = run_pipeline(&b, &body, &config, StageId::Pose, |_| {}).unwrap();
    assert_ne!(run.pose.as_ref().unwrap().source, grasphoi::pipeline::PoseSource::Bundle);
    assert!(!run.records[StageId::Pose.index()].warnings.is_empty());
    assert!(finite_placement(&run));

    // A hand box outside the image: assembly still runs on the keypoints, or says which hand.
    let mut b = good.clone();
    b.manifest.hands[0].bbox = [5000.0, 5000.0, 5100.0, 5100.0];
    match run_pipeline(&b, &body, &config, StageId::Silhouette, |_| {}) {
        Ok(run) => {
            assert!(!warnings(&run).is_empty(), "the box outside the image is flagged");
            assert!(finite_placement(&run));
        }
        Err(e) => assert!(e.to_string().contains("hand"), "{e}"),
    }

    // An empty object mask: no silhouette to place against.
    let mut b = good.clone();
    b.object_mask.data.fill(false);
    let e = run_pipeline(&b, &body, &config, StageId::Silhouette, |_| {}).unwrap_err();
    assert!(e.to_string().contains("mask"), "{e}");

    // A degenerate mesh (every triangle collapsed to a line).
    let mut b = good.clone();
    let n = b.object_mesh.positions.len();
    b.object_mesh = TriMesh::new(
        (0..n).map(|i| Vec3::new(i as f32 * 1e-3, 0.0, 0.0)).collect(),
        b.object_mesh.triangles.clone(),
    );
    match run_pipeline(&b, &body, &config, StageId::Silhouette, |_| {}) {
        Ok(run) => {
            assert!(finite_placement(&run));
            assert!(!warnings(&run).is_empty(), "a flat mesh is flagged");
        }
        Err(e) => assert!(matches!(e.stage, StageId::Scale | StageId::Pose | StageId::Silhouette), "{e}"),
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn silhouette_refinement_fixes_a_wrong_size_and_pose() {
    use grasphoi::io::SceneBundle;
    use grasphoi::pipeline::run::{load_body_model, run_pipeline};
    use grasphoi::pipeline::{PipelineConfig, StageId};
    let dir = std::env::temp_dir().join(format!("grasphoi-pipeline-sil-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let model = BodyModel::builtin_makehuman().unwrap();
    let s = generate(&model, &SynthOptions { seed: 1, ..SynthOptions::default() }).unwrap();
    grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&bundle).unwrap();
    let run = run_pipeline(&bundle, &body, &PipelineConfig::default(), StageId::Silhouette, |_| {}).unwrap();
    let pose = run.pose.as_ref().unwrap();
    let sil = run.silhouette.as_ref().unwrap();
    assert!(sil.iou > pose.iou + 0.3, "IoU {} → {}", pose.iou, sil.iou);
    assert!(sil.loss_end < sil.loss_start);
    assert!(sil.reliable);
    let placed = run.final_object().as_ref().unwrap().aabb().unwrap();
    let truth = s.object_camera.aabb().unwrap();
    let size = placed.extent().length() / truth.extent().length();
    let centre = (placed.center() - truth.center()).length();
    eprintln!(
        "silhouette: IoU {:.3} → {:.3}, size ratio {size:.3}, centre error {:.1} mm",
        pose.iou,
        sil.iou,
        1000.0 * centre
    );
    assert!((size - 1.0).abs() < 0.1, "metric size within 10 %: {size}");
    assert!(centre < 0.03, "centroid within 3 cm: {centre} m");
    assert!(run.records.iter().all(|r| r.output.is_object() || r.output.is_array()));
    std::fs::remove_dir_all(&dir).ok();
}

/// A mesh above the silhouette stage's face bound is fitted through a decimated proxy (the output
/// and its summary say so), and the full mesh lands where the same object at its normal resolution
/// does: the can split into ~100k faces (the same surface) against the shipped can.
#[test]
fn a_finely_subdivided_object_is_fitted_on_a_proxy_and_placed_in_full() {
    use grasphoi::io::SceneBundle;
    use grasphoi::metrics::mask_iou;
    use grasphoi::pipeline::run::{load_body_model, run_pipeline};
    use grasphoi::pipeline::silhouette::PROXY_MAX_FACES;
    use grasphoi::pipeline::{PipelineConfig, Progress, StageId};
    let dir = std::env::temp_dir().join(format!("grasphoi-pipeline-bigmesh-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let model = BodyModel::builtin_makehuman().unwrap();
    let s = generate(&model, &SynthOptions { seed: 1, ..SynthOptions::default() }).unwrap();
    grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&bundle).unwrap();
    let normal =
        run_pipeline(&bundle, &body, &PipelineConfig::default(), StageId::Silhouette, |_| {}).unwrap();
    assert_eq!(normal.silhouette.as_ref().unwrap().proxy_faces, None);

    let mut fine = bundle.clone();
    let diagonal = fine.object_mesh.aabb().unwrap().extent().length();
    fine.object_mesh = fine.object_mesh.with_short_edges(diagonal / 200.0, 60_000).0;
    let faces = fine.object_mesh.num_triangles();
    assert!(faces >= 3 * PROXY_MAX_FACES, "{faces} faces");
    let mut fractions = Vec::new();
    let run = run_pipeline(&fine, &body, &PipelineConfig::default(), StageId::Silhouette, |p| {
        if let Progress::Step { stage: StageId::Silhouette, fraction } = p {
            fractions.push(fraction);
        }
    })
    .unwrap();
    let sil = run.silhouette.as_ref().unwrap();
    let proxy = sil.proxy_faces.expect("fitted on a proxy");
    assert!(proxy <= PROXY_MAX_FACES && proxy > PROXY_MAX_FACES / 4, "{proxy} faces");
    let record = run.record(StageId::Silhouette).unwrap();
    assert_eq!(record.output["proxy_faces"], proxy);
    assert!(record.summary.contains(&format!("{proxy}-face proxy")), "{}", record.summary);
    // One report per Adam step over the levels, and a last one of 1 when the fit stopped early
    // (converged).
    let steps: usize = sil.levels.iter().map(|l| l.steps).sum();
    assert_eq!(fractions.len(), steps + usize::from(sil.stop_reason.is_some()), "{:?}", sil.stop_reason);
    assert!(steps <= 300, "{steps} steps");
    assert!(fractions.windows(2).all(|w| w[0] < w[1]) && fractions.last() == Some(&1.0));
    assert_eq!(run.final_object().unwrap().num_triangles(), faces, "the full mesh is placed");

    let iou_normal = mask_iou(&placed_mask(&normal, s.camera), &s.object_amodal_mask).unwrap();
    let iou_fine = mask_iou(&placed_mask(&run, s.camera), &s.object_amodal_mask).unwrap();
    eprintln!(
        "IoU with the true silhouette: normal {iou_normal:.4}, {faces} faces via a {proxy}-face proxy {iou_fine:.4}"
    );
    assert!((iou_fine - iou_normal).abs() <= 0.02, "{iou_normal} vs {iou_fine}");
    std::fs::remove_dir_all(&dir).ok();
}
