//! Pipeline stages on synthetic scenes with known ground truth.

use grasphoi::body::BodyModel;
use grasphoi::pipeline::{StageId, apply_gauge, depth_gauge};
use grasphoi::raster::DepthMap;
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

#[test]
fn depth_gauge_recovers_an_injected_bias() {
    let model = BodyModel::builtin_makehuman().unwrap();
    for (seed, noise) in
        [(1, NoisePreset::Paper), (2, NoisePreset::Paper), (3, NoisePreset::Hard), (4, NoisePreset::None)]
    {
        let opts =
            SynthOptions { object: "can".into(), seed, hands: HandsChoice::Right, noise, pose_init: true };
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
