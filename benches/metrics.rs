//! Metrics on one hand–object pair: the MakeHuman right hand (3,166 faces) against a lemon
//! (528 faces) and the gelatin box scan (16,376 faces), each pushed halfway into the palm.
//! SPEC §10 target: all metrics of one pair ≤ 100 ms. And the pipeline's `metrics` stage as it
//! runs on the demo scene (the synthetic can, both states and the ground-truth scores), re-run
//! on a finished run as the editor re-runs it; issue 17's target: ≤ 40 ms.

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use grasphoi::geometry::{LoadOptions, TriMesh, load_mesh};
use grasphoi::metrics::contact::{SignedDistanceToMesh, contact_metrics};
use grasphoi::metrics::shape::raw_scores;
use grasphoi::metrics::{hand_object_report, intersection_volume_cm3, intersection_volume_obman_cm3};

fn asset(rel: &str) -> TriMesh {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets").join(rel);
    load_mesh(&path, LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn pair(object: &str) -> (TriMesh, TriMesh) {
    let hand = asset("makehuman_cc0/makehuman_hand_right.glb");
    let object = asset(object);
    let hb = hand.aabb().unwrap();
    let ob = object.aabb().unwrap();
    // The back of the right hand faces +X, the palm -X: put the object's centre on the palm side.
    let target = glam::Vec3::new(hb.min.x, hb.center().y, hb.center().z);
    (hand, object.translated(target - ob.center()))
}

fn metrics(c: &mut Criterion) {
    let mut g = c.benchmark_group("metrics");
    g.sample_size(10);
    for (name, file) in
        [("lemon", "robosuite_objects/lemon.obj"), ("gelatin_box", "ycb_gelatin_box/009_gelatin_box.obj")]
    {
        let (hand, object) = pair(file);
        g.bench_function(format!("all/{name}"), |b| {
            b.iter(|| hand_object_report(black_box(&hand), black_box(&object)))
        });
        g.bench_function(format!("iv/{name}"), |b| b.iter(|| intersection_volume_cm3(&hand, &object, 0.005)));
        g.bench_function(format!("iv_obman/{name}"), |b| {
            b.iter(|| intersection_volume_obman_cm3(&hand, &object, 0.005))
        });
        g.bench_function(format!("pd_cpp/{name}"), |b| {
            b.iter(|| {
                let sdf = SignedDistanceToMesh::new(&object).unwrap();
                contact_metrics(&hand.positions, &sdf)
            })
        });
        g.bench_function(format!("chamfer_fscore/{name}"), |b| {
            b.iter(|| raw_scores(&hand, glam::Vec3::ZERO, &object, glam::Vec3::ZERO, 0.005))
        });
    }
    g.finish();
}

fn metrics_stage(c: &mut Criterion) {
    use grasphoi::body::BodyModel;
    use grasphoi::io::SceneBundle;
    use grasphoi::pipeline::run::{load_body_model, run_pipeline};
    use grasphoi::pipeline::{Overrides, PipelineConfig, StageId, run_stages};
    use grasphoi::synth::scene::{SynthOptions, generate};

    let model = BodyModel::builtin_makehuman().unwrap();
    let dir = std::env::temp_dir().join(format!("grasphoi-bench-metrics-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = generate(&model, &SynthOptions::default()).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&bundle).unwrap();
    let config = PipelineConfig::default();
    let done = run_pipeline(&bundle, &body, &config, StageId::Metrics, |_| {}).unwrap();
    let mut g = c.benchmark_group("metrics");
    g.sample_size(20);
    g.bench_function("stage/demo", |b| {
        b.iter_batched(
            || done.clone(),
            |mut run| {
                run_stages(
                    &bundle,
                    &body,
                    &config,
                    &mut run,
                    StageId::Metrics,
                    StageId::Metrics,
                    &Overrides::default(),
                    |_| {},
                )
                .unwrap();
                run
            },
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
    std::fs::remove_dir_all(&dir).ok();
}

criterion_group!(benches, metrics, metrics_stage);
criterion_main!(benches);
