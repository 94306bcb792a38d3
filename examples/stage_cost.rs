//! A fixed amount of work for instruction counting (`valgrind --tool=callgrind`): the object SDF
//! grid of the 20k-face icosphere, or the metrics stage's scoring of a scene bundle's true
//! state against its ground truth, repeated `N` times.
//!
//! ```sh
//! cargo build --example stage_cost
//! valgrind --tool=callgrind target/debug/examples/stage_cost sdf 1
//! valgrind --tool=callgrind target/debug/examples/stage_cost metrics BUNDLE 1
//! valgrind --tool=callgrind target/debug/examples/stage_cost metrics-rerun BUNDLE 1
//! ```
//!
//! `metrics` scores afresh each time (a first run); `metrics-rerun` keeps the stage's
//! [`MetricsCache`] between repetitions, after one that fills it, as the editor's re-runs do.
//!
//! The work is deterministic, so the instructions of one repetition are the difference between
//! the counts of `N = 2` and `N = 1` (setup cancels; spawned threads are counted too).

use glam::Vec3;
use grasphoi::geometry::{SdfGrid, SdfGridOptions, TriMesh};
use grasphoi::io::SceneBundle;
use grasphoi::pipeline::evaluate::{
    MetricsCache, SceneState, bundle_truth, score_result, score_result_cached,
};
use grasphoi::pipeline::run::load_body_model;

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
            let dir = args.get(1).ok_or_else(|| anyhow::anyhow!("missing bundle folder"))?;
            let n = count(args.get(2))?;
            let bundle = SceneBundle::load(dir)?;
            let model = load_body_model(&bundle)?;
            let truth = bundle_truth(&bundle, &model)?.ok_or_else(|| anyhow::anyhow!("no ground truth"))?;
            let object = truth.object.clone().ok_or_else(|| anyhow::anyhow!("no true object"))?;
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
            let dir = args.get(1).ok_or_else(|| anyhow::anyhow!("missing bundle folder"))?;
            let n = count(args.get(2))?;
            let bundle = SceneBundle::load(dir)?;
            let model = load_body_model(&bundle)?;
            let truth = bundle_truth(&bundle, &model)?.ok_or_else(|| anyhow::anyhow!("no ground truth"))?;
            let object = truth.object.clone().ok_or_else(|| anyhow::anyhow!("no true object"))?;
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
            let dir = args.get(1).ok_or_else(|| anyhow::anyhow!("missing bundle folder"))?;
            let bundle = SceneBundle::load(dir)?;
            let model = load_body_model(&bundle)?;
            let truth = bundle_truth(&bundle, &model)?.ok_or_else(|| anyhow::anyhow!("no ground truth"))?;
            let object = truth.object.clone().ok_or_else(|| anyhow::anyhow!("no true object"))?;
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
        _ => anyhow::bail!(
            "usage: stage_cost sdf N | stage_cost metrics BUNDLE N | stage_cost metrics-rerun BUNDLE N | \
             sdf-values | metrics-json BUNDLE"
        ),
    }
    Ok(())
}

/// One line per grid: its name, node count and a hash of every value's bits.
fn print_grid(name: &str, grid: &SdfGrid) {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    grid.values().iter().for_each(|v| v.to_bits().hash(&mut h));
    println!("{name}: {} nodes, hash {:016x}", grid.values().len(), h.finish());
}
