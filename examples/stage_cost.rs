//! A fixed amount of work for instruction counting (`valgrind --tool=callgrind`): the object SDF
//! grid of the 20k-face icosphere, the metrics stage's scoring of a scene bundle's true
//! state against its ground truth, or the editor's re-runs on the synthetic can of
//! `benches/pipeline.rs` (`drag`: the object dragged 2 mm, `contact` … `refine`, as
//! `run/rerun/drag_to_refine`; `refine`: the refinement alone, as `run/rerun/refine_one_hand`),
//! repeated `N` times.
//!
//! ```sh
//! cargo build --example stage_cost
//! valgrind --tool=callgrind target/debug/examples/stage_cost sdf 1
//! valgrind --tool=callgrind target/debug/examples/stage_cost metrics BUNDLE 1
//! valgrind --tool=callgrind target/debug/examples/stage_cost metrics-rerun BUNDLE 1
//! valgrind --tool=callgrind target/debug/examples/stage_cost drag 1
//! ```
//!
//! `metrics` scores afresh each time (a first run); `metrics-rerun` keeps the stage's
//! [`MetricsCache`] between repetitions, after one that fills it, as the editor's re-runs do.
//!
//! The re-runs' setup (synthesis and the first run, its silhouette fit cut to 20 iterations so
//! that it is quick under callgrind; the re-runs start after it) cancels in the difference below.
//! `rerun-json drag|refine` prints the re-run's records and a hash of its refined pose's bits,
//! to compare two builds.
//!
//! The work is deterministic, so the instructions of one repetition are the difference between
//! the counts of `N = 2` and `N = 1` (setup cancels; spawned threads are counted too).

use glam::{Affine3A, Vec3};
use grasphoi::body::BodyModel;
use grasphoi::geometry::{SdfGrid, SdfGridOptions, TriMesh};
use grasphoi::io::SceneBundle;
use grasphoi::pipeline::evaluate::{
    MetricsCache, SceneState, Truth, bundle_truth, score_result, score_result_cached,
};
use grasphoi::pipeline::run::{PipelineRun, load_body_model, run_pipeline};
use grasphoi::pipeline::{Overrides, PipelineConfig, StageId, run_stages};
use grasphoi::synth::scene::{SynthOptions, generate};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let count = |s: Option<&String>| -> anyhow::Result<usize> {
        Ok(s.ok_or_else(|| anyhow::anyhow!("missing repetition count"))?.parse()?)
    };
    match args.first().map(String::as_str) {
        Some("sdf") => {
            let n = count(args.get(1))?;
            let mesh = TriMesh::icosphere(Vec3::ZERO, 0.05, 5);
            for _ in 0..n {
                std::hint::black_box(SdfGrid::build(&mesh, SdfGridOptions::default())?);
            }
        }
        Some("metrics") => {
            let (bundle, model, truth, object) = true_scene(args.get(1))?;
            let n = count(args.get(2))?;
            let camera = bundle.manifest.camera;
            let state = SceneState { pose: &truth.pose, object: &object };
            for _ in 0..n {
                std::hint::black_box(score_result(
                    &model,
                    &camera,
                    &bundle.object_mask,
                    &[],
                    state,
                    state,
                    Some(&truth),
                )?);
            }
        }
        Some("sdf-values") => {
            // Every node value of the shipped objects' grids and the icosphere's, as bits: two
            // builds agree exactly when these lines do.
            for rel in
                ["robosuite_objects/can.obj", "pybullet_objects/mug.obj", "pybullet_objects/domino.obj"]
            {
                let path = format!("{}/assets/{rel}", env!("CARGO_MANIFEST_DIR"));
                let mesh = grasphoi::geometry::load_mesh(path, Default::default())?;
                print_grid(rel, &SdfGrid::build(&mesh, SdfGridOptions::default())?);
            }
            print_grid(
                "icosphere",
                &SdfGrid::build(&TriMesh::icosphere(Vec3::ZERO, 0.05, 5), SdfGridOptions::default())?,
            );
        }
        Some("metrics-rerun") => {
            // The stage as the editor re-runs it: what it derives from the truth alone kept
            // between repetitions (the first fills it).
            let (bundle, model, truth, object) = true_scene(args.get(1))?;
            let n = count(args.get(2))?;
            let state = SceneState { pose: &truth.pose, object: &object };
            let cache = MetricsCache::default();
            for _ in 0..n + 1 {
                std::hint::black_box(score_result_cached(
                    &model,
                    &bundle.manifest.camera,
                    &bundle.object_mask,
                    &[],
                    state,
                    state,
                    Some(&truth),
                    &cache,
                )?);
            }
        }
        Some("metrics-json") => {
            let (bundle, model, truth, object) = true_scene(args.get(1))?;
            let state = SceneState { pose: &truth.pose, object: &object };
            let out = score_result(
                &model,
                &bundle.manifest.camera,
                &bundle.object_mask,
                &[],
                state,
                state,
                Some(&truth),
            )?;
            println!("{}", serde_json::to_string(&out)?);
        }
        Some(kind @ ("drag" | "refine")) => {
            let n = count(args.get(1))?;
            let scene = Rerun::new()?;
            for _ in 0..n {
                std::hint::black_box(scene.rerun(kind)?);
            }
        }
        Some("rerun-json") => {
            let kind = args.get(1).map(String::as_str).unwrap_or("drag");
            let scene = Rerun::new()?;
            let run = scene.rerun(kind)?;
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            let pose = run.body_pose.as_ref().ok_or_else(|| anyhow::anyhow!("no pose"))?;
            pose.rotations.iter().for_each(|r| r.to_array().map(f32::to_bits).hash(&mut h));
            for r in &run.records {
                println!("{:?}: {}", r.stage, serde_json::to_string(&r.output)?);
            }
            println!("pose hash {:016x}", h.finish());
        }
        _ => anyhow::bail!(
            "usage: stage_cost sdf N | stage_cost metrics BUNDLE N | stage_cost metrics-rerun BUNDLE N | \
             drag N | refine N | sdf-values | metrics-json BUNDLE | rerun-json drag|refine"
        ),
    }
    Ok(())
}

/// The synthetic can of `benches/pipeline.rs`, run to the metrics and dragged once (the first
/// drag builds the SDF grid; later ones reuse it through the rigid edit).
struct Rerun {
    bundle: SceneBundle,
    body: grasphoi::body::BodyModel,
    config: PipelineConfig,
    done: PipelineRun,
    dragged: PipelineRun,
    _dir: TempDir,
}

/// A folder removed when dropped.
struct TempDir(std::path::PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

impl Rerun {
    fn new() -> anyhow::Result<Self> {
        let model = grasphoi::body::BodyModel::builtin_makehuman()?;
        let dir = TempDir(std::env::temp_dir().join(format!("grasphoi-stage-cost-{}", std::process::id())));
        std::fs::remove_dir_all(&dir.0).ok();
        let scene = generate(&model, &SynthOptions::default())?;
        grasphoi::synth::write::write_bundle(&scene, &model, &dir.0)?;
        let bundle = SceneBundle::load(&dir.0)?;
        let body = load_body_model(&bundle)?;
        let config = PipelineConfig::default();
        let mut quick = config.clone();
        quick.silhouette.iterations = 20;
        let done = run_pipeline(&bundle, &body, &quick, StageId::Metrics, |_| {})?;
        let mut dragged = done.clone();
        let first = Overrides {
            object_edit: Some(Affine3A::from_translation(Vec3::new(0.001, 0.0, 0.0))),
            ..Overrides::default()
        };
        run_stages(
            &bundle,
            &body,
            &config,
            &mut dragged,
            StageId::Contact,
            StageId::Metrics,
            &first,
            |_| {},
        )?;
        Ok(Self { bundle, body, config, done, dragged, _dir: dir })
    }

    /// One re-run as the bench times it: `drag` (contact … refine after a 2 mm drag) or
    /// `refine` (the refinement alone).
    fn rerun(&self, kind: &str) -> anyhow::Result<PipelineRun> {
        let (mut run, from, edit) = match kind {
            "refine" => {
                (self.done.clone(), StageId::Refine, Overrides { seat_n: Some(1.01), ..Overrides::default() })
            }
            _ => (
                self.dragged.clone(),
                StageId::Contact,
                Overrides {
                    object_edit: Some(Affine3A::from_translation(Vec3::new(0.002, 0.001, 0.0))),
                    ..Overrides::default()
                },
            ),
        };
        run_stages(&self.bundle, &self.body, &self.config, &mut run, from, StageId::Refine, &edit, |_| {})?;
        Ok(run)
    }
}

/// One line per grid: its name, node count and a hash of every value's bits.
/// The bundle in folder `dir`, its body model, its ground truth and the true object: what the
/// `metrics` modes score.
fn true_scene(dir: Option<&String>) -> anyhow::Result<(SceneBundle, BodyModel, Truth, TriMesh)> {
    let dir = dir.ok_or_else(|| anyhow::anyhow!("missing bundle folder"))?;
    let bundle = SceneBundle::load(dir)?;
    let model = load_body_model(&bundle)?;
    let truth = bundle_truth(&bundle, &model)?.ok_or_else(|| anyhow::anyhow!("no ground truth"))?;
    let object = truth.object.clone().ok_or_else(|| anyhow::anyhow!("no true object"))?;
    Ok((bundle, model, truth, object))
}

fn print_grid(name: &str, grid: &SdfGrid) {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    grid.values().iter().for_each(|v| v.to_bits().hash(&mut h));
    println!("{name}: {} nodes, hash {:016x}", grid.values().len(), h.finish());
}
