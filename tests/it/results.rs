//! What the commands write, checked on disk before and after: a result folder is written whole
//! or not at all, never over a file of the bundle or one grasphoi did not write, never with a
//! non-finite number; `metrics --png` and `render` never replace silently; `synth` only writes
//! scenes `run` accepts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use grasphoi::body::BodyModel;
use grasphoi::io::results::{FileRecord, RESULT_NAMES};
use grasphoi::synth::scene::{SynthOptions, generate};

use crate::geometry::asset;

fn grasphoi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grasphoi"))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("grasphoi-results-{}-{name}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A synthetic bundle (seed 2, the defaults otherwise) at `dir/bundle`, written by the library
/// (without `synth`'s pipeline check, to keep the tests fast).
fn bundle(dir: &Path) -> PathBuf {
    let model = BodyModel::builtin_makehuman().unwrap();
    let scene = generate(&model, &SynthOptions { seed: 2, ..SynthOptions::default() }).unwrap();
    let out = dir.join("bundle");
    grasphoi::synth::write::write_bundle(&scene, &model, &out).unwrap();
    out
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn run(bundle: &Path, out: &Path, to: &str, extra: &[&str]) -> Output {
    grasphoi().arg("run").arg(bundle).arg("--out").arg(out).args(["--to", to]).args(extra).output().unwrap()
}

/// Checks that `dir` holds exactly one complete result: `result.json` by grasphoi, every file its
/// `files` section lists with that size and SHA-256, and no other file under a result name.
/// Returns the `result.json`.
fn assert_complete(dir: &Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(v["generator"], "grasphoi");
    let files = v["files"].as_object().expect("a files section");
    for (name, record) in files {
        let record: FileRecord = serde_json::from_value(record.clone()).unwrap();
        let bytes = std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name} is listed: {e}"));
        assert_eq!(FileRecord::of(&bytes), record, "{name} is the file listed");
    }
    for name in names(dir) {
        if RESULT_NAMES.contains(&name.as_str()) {
            assert!(name == "result.json" || files.contains_key(&name), "{name} is not part of the result");
        }
    }
    v
}

#[test]
fn run_never_writes_over_the_bundle_it_reads() {
    let dir = temp_dir("bundle-out");
    let b = bundle(&dir);
    let before = snapshot(&b);
    let manifest = b.join("scene.json");
    for (arg, out, force) in [
        (&b, b.clone(), false),
        (&b, b.clone(), true),
        (&b, b.join("gt"), true),
        (&manifest, b.join("."), false),
        (&b, b.join("gt/../gt"), false),
    ] {
        let extra: &[&str] = if force { &["--force"] } else { &[] };
        let result = run(arg, &out, "pose", extra);
        let err = stderr(&result);
        assert_eq!(result.status.code(), Some(1), "--out {out:?}: {err}");
        assert!(err.contains("which the bundle reads"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    assert_eq!(snapshot(&b), before, "the bundle is as it was");
    assert_eq!(names(&dir), ["bundle"], "no lock or partial folder is left beside it");
    // The default, BUNDLE/results, is fine and the bundle still loads afterwards.
    let ok = grasphoi().arg("run").arg(&b).args(["--to", "pose"]).output().unwrap();
    assert!(ok.status.success(), "{}", stderr(&ok));
    assert_complete(&b.join("results"));
    grasphoi::io::SceneBundle::load(&b).unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_replaces_files_it_did_not_write_only_with_force_and_keeps_other_files() {
    let dir = temp_dir("foreign");
    let b = bundle(&dir);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let mine = ["object.obj", "result.glb", "hand_right.obj", "amodal_crop.png"];
    for name in mine {
        std::fs::write(out.join(name), format!("my own {name}")).unwrap();
    }
    std::fs::write(out.join("notes.txt"), "my notes").unwrap();
    let before = snapshot(&out);
    let refused = run(&b, &out, "pose", &[]);
    let err = stderr(&refused);
    assert_eq!(refused.status.code(), Some(1), "{err}");
    assert!(err.contains("--force") && mine.iter().all(|n| err.contains(n)), "names every file: {err}");
    assert_eq!(snapshot(&out), before, "nothing was touched");
    let forced = run(&b, &out, "pose", &["--force"]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert!(stderr(&forced).contains("replaced (--force)"), "{}", stderr(&forced));
    let v = assert_complete(&out);
    assert!(
        ["object.obj", "result.glb", "hand_right.obj", "amodal_crop.png"]
            .iter()
            .all(|n| v["files"][n].is_object())
    );
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"my notes", "other files are kept");
    // A folder with sub-folders is not a result folder, --force or not.
    std::fs::create_dir_all(out.join("photos")).unwrap();
    let refused = run(&b, &out, "pose", &["--force"]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(stderr(&refused).contains("photos/"), "{}", stderr(&refused));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn metrics_png_and_render_never_replace_a_file_silently_nor_an_input() {
    let dir = temp_dir("png");
    let png = dir.join("pair.png");
    std::fs::write(&png, b"not a png of ours").unwrap();
    let hand = dir.join("hand.glb");
    std::fs::copy(asset("makehuman_cc0/makehuman_hand_right.glb"), &hand).unwrap();
    let lemon = asset("robosuite_objects/lemon.obj");
    let metrics = |out: &Path, force: bool| {
        let mut c = grasphoi();
        c.args(["metrics", "--offset", "0", "-0.09", "0", "--png"]).arg(out).arg(&hand).arg(&lemon);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let refused = metrics(&png, false);
    assert_eq!(refused.status.code(), Some(1), "{}", stderr(&refused));
    assert!(stderr(&refused).contains("--force"), "{}", stderr(&refused));
    assert_eq!(std::fs::read(&png).unwrap(), b"not a png of ours");
    let hand_before = std::fs::read(&hand).unwrap();
    let input = metrics(&hand, true);
    assert_eq!(input.status.code(), Some(1));
    assert!(stderr(&input).contains("input"), "{}", stderr(&input));
    assert_eq!(std::fs::read(&hand).unwrap(), hand_before, "the input mesh is untouched");
    let forced = metrics(&png, true);
    assert!(forced.status.success(), "{}", stderr(&forced));
    assert_eq!(image::open(&png).unwrap().width(), 960);
    assert_eq!(names(&dir), ["hand.glb", "pair.png"], "no temporary file is left");
    // render --force replaces a PNG, never a file of the bundle.
    let b = bundle(&dir);
    let photo = std::fs::read(b.join("image.png")).unwrap();
    let r = grasphoi()
        .arg("render")
        .arg(&b)
        .arg("--out")
        .arg(b.join("image.png"))
        .arg("--force")
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(1), "{}", stderr(&r));
    assert!(stderr(&r).contains("input"), "{}", stderr(&r));
    assert_eq!(std::fs::read(b.join("image.png")).unwrap(), photo);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_second_run_replaces_the_first_result_as_a_whole() {
    let dir = temp_dir("whole");
    let b = bundle(&dir);
    let out = dir.join("out");
    let first = run(&b, &out, "pose", &[]);
    assert!(first.status.success(), "{}", stderr(&first));
    let v = assert_complete(&out);
    assert_eq!(v["to"], "pose");
    assert!(out.join("object.obj").is_file() && out.join("hand_right.obj").is_file());
    std::fs::write(out.join("render_metrics_image.png"), b"a render").unwrap();
    let second = run(&b, &out, "depth", &["--json"]);
    assert!(second.status.success(), "{}", stderr(&second));
    let v = assert_complete(&out);
    assert_eq!(v["to"], "depth");
    let printed: serde_json::Value = serde_json::from_slice(&second.stdout).unwrap();
    assert_eq!(printed, v, "--json prints the result.json written");
    assert_eq!(
        names(&out),
        ["render_metrics_image.png", "result.glb", "result.json", "result_params.npz"],
        "the first run's meshes went"
    );
    assert_eq!(names(&dir), ["bundle", "out"], "no lock, partial or aside folder is left");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_busy_output_folder_is_refused_and_a_dead_runs_lock_is_taken_over() {
    let dir = temp_dir("lock");
    let b = bundle(&dir);
    let out = dir.join("out");
    let lock = dir.join(".out.lock");
    // A live holder (this test process).
    std::fs::write(&lock, format!("pid {}\n", std::process::id())).unwrap();
    let busy = run(&b, &out, "depth", &[]);
    assert_eq!(busy.status.code(), Some(1));
    assert!(stderr(&busy).contains("busy") && stderr(&busy).contains(".out.lock"), "{}", stderr(&busy));
    assert!(!out.exists() && lock.is_file(), "a live lock is left alone");
    // A dead holder: its lock is taken over with a note, and released at the end.
    let mut gone = Command::new("true").spawn().unwrap();
    let dead = gone.id();
    gone.wait().unwrap();
    std::fs::write(&lock, format!("pid {dead}\n")).unwrap();
    let took = run(&b, &out, "depth", &[]);
    assert!(took.status.success(), "{}", stderr(&took));
    assert!(stderr(&took).contains("took over the lock"), "{}", stderr(&took));
    assert!(!lock.exists());
    assert_complete(&out);
    // Two runs at once: the second is refused while the first holds the lock.
    let mut first = grasphoi()
        .arg("run")
        .arg(&b)
        .arg("--out")
        .arg(&out)
        .args(["--to", "silhouette"])
        .stderr(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !lock.exists() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let second = run(&b, &out, "depth", &[]);
    assert!(first.wait().unwrap().success());
    assert_eq!(second.status.code(), Some(1), "{}", stderr(&second));
    assert!(stderr(&second).contains("busy"), "{}", stderr(&second));
    assert_eq!(assert_complete(&out)["to"], "silhouette", "the first run's result, whole");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_killed_run_leaves_the_old_or_the_new_result_never_a_mix() {
    let dir = temp_dir("kill");
    let b = bundle(&dir);
    let out = dir.join("out");
    assert!(run(&b, &out, "pose", &[]).status.success());
    for delay_ms in [0, 40, 80, 120, 160, 200, 250, 300, 400, 600, 900] {
        let mut child = grasphoi()
            .arg("run")
            .arg(&b)
            .arg("--out")
            .arg(&out)
            .args(["--to", "amodal"])
            .stderr(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        child.kill().ok();
        child.wait().unwrap();
        // The folder may be aside for an instant only; the next run puts it back.
        if out.exists() {
            let to = assert_complete(&out)["to"].as_str().unwrap().to_owned();
            assert!(to == "pose" || to == "amodal", "{to}");
        }
        let next = run(&b, &out, "pose", &[]);
        assert!(next.status.success(), "after a kill at {delay_ms} ms: {}", stderr(&next));
        assert_eq!(assert_complete(&out)["to"], "pose");
        assert_eq!(names(&dir), ["bundle", "out"], "after a kill at {delay_ms} ms, nothing is left over");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Rewrites the bundle's `scene.json` through `edit`.
fn edit_manifest(bundle: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = bundle.join("scene.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn non_finite_numbers_never_reach_result_json() {
    let dir = temp_dir("finite");
    // A sensor dropout over the object: z_far is a number, with a warning.
    let b = bundle(&dir);
    let mut depth = grasphoi::io::read_depth(&b.join("depth.npy")).unwrap();
    let mask = grasphoi::io::SceneBundle::load(&b).unwrap().object_mask;
    for (d, &on) in depth.values_m.iter_mut().zip(&mask.data) {
        if on {
            *d = 0.0;
        }
    }
    let a = ndarray::Array2::from_shape_vec((depth.height as usize, depth.width as usize), depth.values_m)
        .unwrap();
    ndarray_npy::write_npy(b.join("depth.npy"), &a).unwrap();
    let out = dir.join("dropout");
    let r = run(&b, &out, "amodal", &["--json"]);
    assert!(r.status.success(), "{}", stderr(&r));
    let v = assert_complete(&out);
    let amodal = &v["stages"][2];
    assert!(amodal["output"]["z_far_m"].as_f64().is_some_and(f64::is_finite), "{amodal}");
    assert!(amodal["warnings"][0].as_str().unwrap().contains("no valid depth inside the visible mask"));

    // A keypoint at −1e30: the bundle is rejected, naming it.
    let b2 = temp_dir("finite-keypoint");
    let b2 = bundle(&b2);
    edit_manifest(&b2, |v| v["hands"][0]["keypoints_2d"][3][0] = (-1e30).into());
    let out = dir.join("keypoint");
    let r = run(&b2, &out, "metrics", &[]);
    assert_eq!(r.status.code(), Some(1));
    assert!(
        stderr(&r).contains("hands[0].keypoints_2d[3]") && stderr(&r).contains("within one image width"),
        "{}",
        stderr(&r)
    );
    assert!(!out.exists());

    // An absurd loss weight: the configuration is rejected, naming it.
    edit_manifest(&b2, |v| {
        v["hands"][0]["keypoints_2d"][3][0] = 400.0.into();
        v["config"] = serde_json::json!({ "refine": { "w_contact": 1e300 } });
    });
    let r = run(&b2, &out, "metrics", &[]);
    assert_eq!(r.status.code(), Some(1));
    assert!(stderr(&r).contains(".refine.w_contact"), "{}", stderr(&r));
    assert!(!out.exists());

    // A NaN that a stage does produce (an absurd learning rate) is refused, and nothing written.
    edit_manifest(&b2, |v| {
        v["config"] = serde_json::json!({ "hands": { "elbow_lr": 1e300, "wrist_lr": 1e300 } })
    });
    let r = run(&b2, &out, "hands", &[]);
    assert_eq!(r.status.code(), Some(1));
    assert!(
        stderr(&r).contains("non-finite") && stderr(&r).contains("nothing was written"),
        "{}",
        stderr(&r)
    );
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(b2.parent().unwrap()).ok();
}

#[test]
fn synth_checks_its_folder_first_and_writes_only_scenes_run_accepts() {
    let dir = temp_dir("synth");
    // Two hands around a domino hide it in some placements: synth tries others.
    let out = dir.join("domino");
    let start = Instant::now();
    let made = grasphoi()
        .args([
            "synth", "--json", "--object", "domino", "--hands", "both", "--noise", "hard", "--seed", "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let made_seconds = start.elapsed().as_secs_f64();
    assert!(made.status.success(), "{}", stderr(&made));
    let v: serde_json::Value = serde_json::from_slice(&made.stdout).unwrap();
    assert_eq!(v["requested_seed"], 1);
    assert!(v["placements_rejected"].as_u64().unwrap() >= 1, "seed 1's placement is rejected: {v}");
    assert_ne!(v["seed"], 1);
    assert!(stderr(&made).contains("trying seed"), "{}", stderr(&made));
    let synth_json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("gt/synth.json")).unwrap()).unwrap();
    assert_eq!(synth_json["seed"], v["seed"], "the bundle records the seed that made it");
    let r = run(&out, &dir.join("result"), "silhouette", &[]);
    assert!(r.status.success(), "run accepts what synth wrote: {}", stderr(&r));
    assert_eq!(names(&dir), ["domino", "result"], "no partial bundle is left");
    // An existing folder is refused before any scene is computed.
    let before = snapshot(&out);
    let start = Instant::now();
    let refused = grasphoi().args(["synth", "--out"]).arg(&out).output().unwrap();
    let refused_seconds = start.elapsed().as_secs_f64();
    assert_eq!(refused.status.code(), Some(1));
    assert!(stderr(&refused).contains("nothing is overwritten"), "{}", stderr(&refused));
    assert!(
        refused_seconds < 0.25 * made_seconds,
        "refused in {refused_seconds:.3} s, a scene takes {made_seconds:.3} s"
    );
    assert_eq!(snapshot(&out), before);
    std::fs::remove_dir_all(&dir).ok();
}
