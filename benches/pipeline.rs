//! The pipeline's long stages and a whole run on a synthetic scene.
//! Targets (issue "Object placement", then issue 17): `silhouette` ≤ 0.4 s for a 5k-face mesh
//! (`stage_defaults`: the stage as a run calls it; the fit on the full mesh, single level and
//! coarse to fine, beside it); the run through
//! `silhouette` ≤ 2 s. (Issue "Contact, seating and refinement"): seating ≤ 20 ms, fine
//! refinement of one hand ≤ 50 ms, two hands with the coarse stage ≤ 150 ms, the whole run ≤ 3 s.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use glam::{Affine3A, DVec3, Vec3};
use grasphoi::body::BodyModel;
use grasphoi::camera::CameraIntrinsics;
use grasphoi::geometry::TriMesh;
use grasphoi::io::SceneBundle;
use grasphoi::optim::object_fit::{FitOptions, ObjectPose, fit_object};
use grasphoi::pipeline::pose::{PoseOutput, PoseSource};
use grasphoi::pipeline::run::{load_body_model, run_pipeline};
use grasphoi::pipeline::silhouette::refine_silhouette;
use grasphoi::pipeline::{Overrides, PipelineConfig, StageId, run_stages};
use grasphoi::raster::Mask;
use grasphoi::synth::raster::{RasterMesh, RasterScene, rasterize};
use grasphoi::synth::scene::{HandsChoice, SynthOptions, generate};

fn camera() -> CameraIntrinsics {
    grasphoi::synth::scene::CAMERA
}

/// The hard silhouette of `mesh` placed by `pose`.
fn target(mesh: &TriMesh, pose: &ObjectPose, cam: &CameraIntrinsics) -> Mask {
    let placed = TriMesh::new(
        mesh.positions.iter().map(|p| pose.apply(p.as_dvec3()).as_vec3()).collect(),
        mesh.triangles.clone(),
    );
    let out = rasterize(&RasterScene::new(*cam).with_mesh(RasterMesh::uniform(placed, Vec3::ONE, 1)));
    Mask::new(cam.width, cam.height, (0..out.depth_m.len()).map(|k| out.is_covered(k)).collect()).unwrap()
}

fn silhouette(c: &mut Criterion) {
    let mut g = c.benchmark_group("silhouette");
    g.sample_size(10);
    let mesh = TriMesh::icosphere(Vec3::ZERO, 0.05, 4);
    assert_eq!(mesh.num_triangles(), 5120);
    let cam = camera();
    let truth = ObjectPose { q: DVec3::new(0.1, 0.2, 0.3), t: DVec3::new(0.01, 0.0, 0.4), s: 1.0 };
    let mask = target(&mesh, &truth, &cam);
    let init = ObjectPose { t: truth.t + DVec3::new(0.01, -0.005, 0.0), s: 1.1, ..truth };
    let opts = FitOptions::default();
    g.bench_function("fit_300_iterations/icosphere_5k_384px", |b| {
        b.iter(|| fit_object(black_box(&mesh), &cam, &mask, &init, &opts).unwrap())
    });
    // Coarse to fine (96², 192², then 384² until converged), beside the single level above.
    let pyramid = opts.coarse_to_fine();
    g.bench_function("fit_coarse_to_fine/icosphere_5k_384px", |b| {
        b.iter(|| fit_object(black_box(&mesh), &cam, &mask, &init, &pyramid).unwrap())
    });
    // The stage as a run calls it, with its defaults: coarse to fine on the mesh's 2,000-face
    // proxy, the full mesh placed (issue 17's target, ≤ 0.4 s).
    let pose = PoseOutput {
        source: PoseSource::Bundle,
        rotation: glam::DQuat::from_scaled_axis(init.q).as_quat(),
        translation: init.t.as_vec3().to_array(),
        scale: init.s as f32,
        iou: 0.0,
        cloud_residual_m: None,
    };
    let config = PipelineConfig::default().silhouette;
    g.bench_function("stage_defaults/icosphere_5k_384px", |b| {
        b.iter(|| refine_silhouette(black_box(&mesh), &cam, &mask, &pose, &config, &mut Vec::new()).unwrap())
    });
    g.finish();
}

fn whole_run(c: &mut Criterion) {
    let mut g = c.benchmark_group("run");
    g.sample_size(10);
    let model = BodyModel::builtin_makehuman().unwrap();
    let dir = std::env::temp_dir().join(format!("grasphoi-bench-run-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = generate(&model, &SynthOptions::default()).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&bundle).unwrap();
    let config = PipelineConfig::default();
    g.bench_function("through_silhouette/synthetic_can", |b| {
        b.iter(|| run_pipeline(black_box(&bundle), &body, &config, StageId::Silhouette, |_| {}).unwrap())
    });
    g.bench_function("through_metrics/synthetic_can", |b| {
        b.iter(|| run_pipeline(black_box(&bundle), &body, &config, StageId::Metrics, |_| {}).unwrap())
    });
    // The editor's live re-runs: from `seat` (a new N) and from `refine`, on a finished run.
    let done = run_pipeline(&bundle, &body, &config, StageId::Metrics, |_| {}).unwrap();
    for (name, from, to) in [
        ("seat", StageId::Seat, StageId::Seat),
        ("refine_one_hand", StageId::Refine, StageId::Refine),
        ("seat_to_metrics", StageId::Seat, StageId::Metrics),
    ] {
        g.bench_function(format!("rerun/{name}/synthetic_can"), |b| {
            b.iter_batched(
                || done.clone(),
                |mut run| {
                    let edit = Overrides { seat_n: Some(1.01), ..Overrides::default() };
                    run_stages(&bundle, &body, &config, &mut run, from, to, &edit, |_| {}).unwrap();
                    run
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    // A drag: the object moved 2 mm in the image plane (the first drag step builds the SDF
    // grid; later ones reuse it through the rigid edit, as here), re-run from `contact` to the
    // refined grasp the editor shows first, and on to the metrics.
    let mut dragged = done.clone();
    let first = Overrides {
        object_edit: Some(Affine3A::from_translation(Vec3::new(0.001, 0.0, 0.0))),
        ..Overrides::default()
    };
    run_stages(&bundle, &body, &config, &mut dragged, StageId::Contact, StageId::Metrics, &first, |_| {})
        .unwrap();
    for (name, to) in [("drag_to_refine", StageId::Refine), ("drag_to_metrics", StageId::Metrics)] {
        g.bench_function(format!("rerun/{name}/synthetic_can"), |b| {
            b.iter_batched(
                || dragged.clone(),
                |mut run| {
                    let edit = Overrides {
                        object_edit: Some(Affine3A::from_translation(Vec3::new(0.002, 0.001, 0.0))),
                        ..Overrides::default()
                    };
                    run_stages(&bundle, &body, &config, &mut run, StageId::Contact, to, &edit, |_| {})
                        .unwrap();
                    run
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    g.finish();
    std::fs::remove_dir_all(&dir).ok();

    // Two hands: the coarse two-arm stage, then the fine stage.
    let dir = std::env::temp_dir().join(format!("grasphoi-bench-run2-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let opts =
        SynthOptions { object: "bread".into(), seed: 2, hands: HandsChoice::Both, ..SynthOptions::default() };
    let scene = generate(&model, &opts).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let done = run_pipeline(&bundle, &body, &config, StageId::Metrics, |_| {}).unwrap();
    let mut g = c.benchmark_group("run");
    g.sample_size(10);
    g.bench_function("rerun/refine_two_hands/synthetic_bread", |b| {
        b.iter_batched(
            || done.clone(),
            |mut run| {
                run_stages(
                    &bundle,
                    &body,
                    &config,
                    &mut run,
                    StageId::Refine,
                    StageId::Refine,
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

/// What the editor's UI thread does when a new result arrives (issue 17's target: ≤ 3 ms): the
/// state after the shown stage (`scene_view::stage_state`: the posed skeleton, hand regions,
/// ghosts, pair lines) and the meshes both views draw (`view_cache::view_meshes`: normals and
/// colours), with the default layers; the upload to the GPU is not counted. Also the per-finger
/// table's columns (`app::fingers::finger_contacts`), which the editor measures on a thread of
/// their own while the table is open, not on the UI thread.
fn editor_ui(c: &mut Criterion) {
    use grasphoi::app::view_cache::view_meshes;
    use grasphoi::scene_view as sv;
    let model = BodyModel::builtin_makehuman().unwrap();
    let dir = std::env::temp_dir().join(format!("grasphoi-bench-ui-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = generate(&model, &SynthOptions::default()).unwrap();
    grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let body = load_body_model(&bundle).unwrap();
    let done = run_pipeline(&bundle, &body, &PipelineConfig::default(), StageId::Metrics, |_| {}).unwrap();
    let layers = sv::Layers::default();
    let kind = sv::ViewKind::Orbit(sv::default_orbit());
    // The editor loads the ground truth once per bundle.
    let truth = grasphoi::pipeline::bundle_truth(&bundle, &body).unwrap();
    let truth = truth.as_ref();
    let mut g = c.benchmark_group("editor_ui");
    g.bench_function("new_result/synthetic_can", |b| {
        b.iter(|| {
            let state = sv::stage_state_with_truth(black_box(&bundle), &body, truth, &done, StageId::Refine);
            view_meshes(&bundle, &done, &state, &layers, &kind, None)
        })
    });
    g.bench_function("stage_state/synthetic_can", |b| {
        b.iter(|| sv::stage_state_with_truth(black_box(&bundle), &body, truth, &done, StageId::Refine))
    });
    let state = sv::stage_state_with_truth(&bundle, &body, truth, &done, StageId::Refine);
    g.bench_function("view_meshes/synthetic_can", |b| {
        b.iter(|| view_meshes(black_box(&bundle), &done, &state, &layers, &kind, None))
    });
    // The per-finger table's columns, once per result while the table is open.
    let object = state.object.as_ref().unwrap();
    g.bench_function("finger_contacts/synthetic_can", |b| {
        b.iter(|| grasphoi::app::fingers::finger_contacts(&body, black_box(&state.hand_regions), object))
    });
    g.finish();
    std::fs::remove_dir_all(&dir).ok();
}

criterion_group!(benches, silhouette, whole_run, editor_ui);
criterion_main!(benches);
