//! `grasphoi run` on the demo scene and on every shipped object, compared byte for byte with the
//! stage outputs recorded in `tests/goldens/run/{object}.json` (timings left out).
//!
//! The pipeline is deterministic: seeded synthesis, no randomness in the stages, and every
//! multi-threaded loop writes disjoint outputs or reduces in a fixed order. So a change that was
//! meant to leave behaviour alone (a refactor) must reproduce these files exactly; a change that
//! is meant to alter results rewrites them with `UPDATE_SNAPSHOTS=1 cargo test golden_run` and
//! says why in its commit.
//!
//! The demo scene is `synth` with its defaults (the can), so the `can` golden is the demo's.

use std::path::PathBuf;
use std::process::Command;

use grasphoi::synth::scene::BUILTIN_OBJECTS;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/goldens/run")
}

/// The stage records of a `result.json` with each stage's wall time and phase times removed,
/// pretty-printed.
fn stage_outputs(result: &serde_json::Value) -> String {
    let mut stages = result["stages"].clone();
    for s in stages.as_array_mut().expect("result.json has a stages array") {
        let s = s.as_object_mut().expect("a stage record is an object");
        s.remove("seconds");
        s.remove("phases");
    }
    serde_json::to_string_pretty(&stages).unwrap() + "\n"
}

/// The first line where two texts differ, for a readable failure.
fn first_difference(a: &str, b: &str) -> String {
    match a.lines().zip(b.lines()).enumerate().find(|(_, (x, y))| x != y) {
        Some((i, (x, y))) => format!("line {}: golden `{x}`, now `{y}`", i + 1),
        None => {
            format!("one is a prefix of the other ({} vs {} lines)", a.lines().count(), b.lines().count())
        }
    }
}

fn run_object(object: &str) -> String {
    let dir = std::env::temp_dir().join(format!("grasphoi-golden-{object}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let bin = env!("CARGO_BIN_EXE_grasphoi");
    let synth =
        Command::new(bin).args(["synth", "--json", "--object", object, "--out"]).arg(&dir).output().unwrap();
    assert!(synth.status.success(), "synth {object}: {}", String::from_utf8_lossy(&synth.stderr));
    crate::schema::assert_valid_manifest(&dir.join("scene.json"));
    let out = dir.join("results");
    let run = Command::new(bin).arg("run").arg(&dir).arg("--json").arg("--out").arg(&out).output().unwrap();
    assert!(run.status.success(), "run {object}: {}", String::from_utf8_lossy(&run.stderr));
    let result: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    stage_outputs(&result)
}

#[test]
fn run_stage_outputs_match_the_goldens_on_every_shipped_object() {
    let update = std::env::var_os("UPDATE_SNAPSHOTS").is_some();
    let names: Vec<&str> = BUILTIN_OBJECTS.iter().map(|o| o.name).collect();
    // Two at a time: the machine has two cores and each run is single-threaded for most stages.
    let outputs: Vec<(String, String)> = std::thread::scope(|scope| {
        let chunks: Vec<_> = names
            .chunks(names.len().div_ceil(2))
            .map(|chunk| {
                scope.spawn(move || chunk.iter().map(|o| (o.to_string(), run_object(o))).collect::<Vec<_>>())
            })
            .collect();
        chunks.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    let mut failures = silhouette_within_reference(&outputs);
    for (object, now) in outputs {
        let path = golden_dir().join(format!("{object}.json"));
        match std::fs::read_to_string(&path) {
            Ok(golden) if golden == now => {}
            Ok(_) | Err(_) if update => {
                std::fs::create_dir_all(golden_dir()).unwrap();
                std::fs::write(&path, &now).unwrap();
                eprintln!("wrote {}", path.display());
            }
            Ok(golden) => failures.push(format!("{object}: {}", first_difference(&golden, &now))),
            Err(e) => failures.push(format!("{object}: no golden at {} ({e})", path.display())),
        }
    }
    assert!(failures.is_empty(), "stage outputs changed:\n{}", failures.join("\n"));
}

/// The silhouette stage's IoU and scale on each object against
/// `tests/goldens/silhouette_reference.json`: within ±0.005 IoU and ±0.5 % scale of the default
/// fit's recorded figures (`default`, what speed work must keep, whatever the goldens say now),
/// and an IoU no more than 0.005 below the paper's single-level fit (`single_level`, which the
/// default replaced: it must fit the mask at least as well).
fn silhouette_within_reference(outputs: &[(String, String)]) -> Vec<String> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/goldens/silhouette_reference.json");
    let reference: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut failures = Vec::new();
    for (object, now) in outputs {
        let stages: serde_json::Value = serde_json::from_str(now).unwrap();
        let out = &stages.as_array().unwrap().iter().find(|s| s["stage"] == "silhouette").unwrap()["output"];
        let figures = |set: &str| {
            let r = &reference[set][object.as_str()];
            (r["iou"].as_f64().unwrap(), r["scale"].as_f64().unwrap())
        };
        let ((iou_ref, scale_ref), (iou_single, _)) = (figures("default"), figures("single_level"));
        let (iou, scale) = (out["iou"].as_f64().unwrap(), out["scale"].as_f64().unwrap());
        eprintln!(
            "{object}: silhouette IoU {iou_ref:.4} → {iou:.4} (single level {iou_single:.4}), scale {scale_ref:.5} → \
             {scale:.5} ({:+.3} %), {}",
            100.0 * (scale / scale_ref - 1.0),
            out["stop_reason"]
        );
        if (iou - iou_ref).abs() > 0.005 || (scale / scale_ref - 1.0).abs() > 0.005 {
            failures.push(format!(
                "{object}: silhouette IoU {iou} (reference {iou_ref}) or scale {scale} (reference {scale_ref}) \
                 beyond ±0.005 / ±0.5 %"
            ));
        }
        if iou < iou_single - 0.005 {
            failures
                .push(format!("{object}: silhouette IoU {iou} below the single-level fit's {iou_single}"));
        }
    }
    failures
}
