//! The command line, run as a user runs it.

use std::process::Command;

use crate::geometry::asset;

fn grasphoi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grasphoi"))
}

#[test]
fn metrics_json_has_the_documented_keys() {
    let out = grasphoi()
        .args(["metrics", "--json", "--offset", "0", "-0.05", "0"])
        .arg(asset("makehuman_cc0/makehuman_hand_right.glb"))
        .arg(asset("robosuite_objects/lemon.obj"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "iv_cm3",
        "iv_obman_cm3",
        "pd_mean_mm",
        "pd_max_mm",
        "cpp_percent",
        "contact",
        "chamfer_mm",
        "fscore_5mm",
        "hand_vertices",
        "object_faces",
    ] {
        assert!(v.get(key).is_some(), "missing key {key} in {v}");
    }
    assert_eq!(v["hand_vertices"], 1596);
    assert_eq!(v["object_faces"], 528);
}

#[test]
fn metrics_table_and_offset_move_the_object() {
    let run = |offset: &str| {
        let out = grasphoi()
            .args(["metrics", "--json", "--offset", offset, "0", "0"])
            .arg(asset("robosuite_objects/can.obj"))
            .arg(asset("robosuite_objects/can.obj"))
            .output()
            .unwrap();
        assert!(out.status.success());
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    // The can against itself overlaps fully; 20 cm away not at all.
    assert!(run("0")["iv_cm3"].as_f64().unwrap() > 100.0);
    assert_eq!(run("0.2")["iv_cm3"].as_f64().unwrap(), 0.0);
    let table = grasphoi()
        .arg("metrics")
        .arg(asset("robosuite_objects/can.obj"))
        .arg(asset("robosuite_objects/lemon.obj"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(table.status.success() && text.contains("CPP") && text.contains("cm³"), "{text}");
}

#[test]
fn bad_files_give_a_clear_error_naming_the_file() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let broken = dir.join("broken.obj");
    std::fs::write(&broken, "v 0 0 0\nf 1 2 3\n").unwrap();
    for bad in [dir.join("missing.glb"), broken.clone()] {
        let out =
            grasphoi().arg("metrics").arg(&bad).arg(asset("robosuite_objects/can.obj")).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert!(err.contains(bad.file_name().unwrap().to_str().unwrap()), "error names the file: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn metrics_png_shows_penetration_in_red_only_when_there_is_some() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-png-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let red_pixels = |offset_x: &str| {
        let png = dir.join(format!("pair{offset_x}.png"));
        let out = grasphoi()
            .args(["metrics", "--yaw", "-60", "--pitch", "10", "--offset", offset_x, "-0.09", "0", "--png"])
            .arg(&png)
            .arg(asset("makehuman_cc0/makehuman_hand_right.glb"))
            .arg(asset("robosuite_objects/lemon.obj"))
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let img = image::open(&png).unwrap().to_rgba8();
        assert_eq!(img.dimensions(), (960, 360), "two 480×360 panels");
        // Strongly red pixels in the left panel (hand alone): penetrating vertices.
        img.enumerate_pixels().filter(|&(x, _, p)| x < 480 && p[0] > 150 && p[1] < 90 && p[2] < 90).count()
    };
    assert!(red_pixels("-0.02") > 50, "the lemon pushed into the palm shows red");
    assert_eq!(red_pixels("-0.2"), 0, "a lemon 20 cm away shows no red");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_writes_result_json_with_every_stage_so_far_and_refuses_unknown_stages() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-run-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = dir.join("scene");
    let synth =
        grasphoi().args(["synth", "--seed", "3", "--no-amodal", "--out"]).arg(&scene).output().unwrap();
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    let out = grasphoi().args(["run", "--json", "--to", "pose"]).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stages: Vec<&str> =
        v["stages"].as_array().unwrap().iter().map(|s| s["stage"].as_str().unwrap()).collect();
    assert_eq!(stages, ["depth", "hands", "amodal", "scale", "pose"]);
    let gamma = v["stages"][0]["output"]["gamma"].as_f64().unwrap();
    assert!(gamma > 0.8 && gamma < 1.25, "γ {gamma}");
    assert!(
        v["stages"][2]["warnings"][0].as_str().unwrap().contains("falls back"),
        "the S_a fallback is flagged"
    );
    for f in [
        "result.json",
        "object.obj",
        "hand_right.obj",
        "result.glb",
        "amodal_crop.png",
        "amodal_crop_mask.png",
    ] {
        assert!(scene.join("results").join(f).is_file(), "missing {f}");
    }
    // result.glb is the skinned scene (tests/it/export.rs checks it closely): the body on its
    // skeleton, the camera and the object, whose mesh is object.obj's.
    let glb = std::fs::read(scene.join("results/result.glb")).unwrap();
    let doc = gltf::Gltf::from_slice(&glb).unwrap();
    let names: Vec<_> = doc.nodes().filter_map(|n| n.name().map(str::to_owned)).collect();
    for name in ["camera_frame", "pelvis", "hand_r", "object", "photo_camera", "body"] {
        assert!(names.iter().any(|n| n == name), "no node {name} in {names:?}");
    }
    assert_eq!(doc.skins().count(), 1);
    let obj = grasphoi::geometry::load_mesh(scene.join("results/object.obj"), Default::default()).unwrap();
    let object_mesh = doc.meshes().find(|m| m.name() == Some("object")).unwrap();
    let indices = object_mesh.primitives().next().unwrap().indices().unwrap().count();
    assert_eq!(indices, 3 * obj.num_triangles());
    assert!(scene.join("results/result_params.npz").is_file());
    let crop = image::open(scene.join("results/amodal_crop.png")).unwrap();
    assert_eq!(crop.width(), crop.height(), "the inpainting crop is square");
    // A second run replaces its own result; --to stops early.
    let early = grasphoi().args(["run", "--json", "--to", "amodal"]).arg(&scene).output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&early.stdout).unwrap();
    assert_eq!(v["stages"].as_array().unwrap().len(), 3);
    let bad = grasphoi().args(["run", "--to", "teleport"]).arg(&scene).output().unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown stage"));
    // A result.json that is not ours is never overwritten.
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("result.json"), "{\"mine\": true}").unwrap();
    let refused = grasphoi().args(["run", "--out"]).arg(&foreign).arg(&scene).output().unwrap();
    assert_eq!(refused.status.code(), Some(1));
    assert_eq!(std::fs::read_to_string(foreign.join("result.json")).unwrap(), "{\"mine\": true}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_profile_shows_where_each_stage_spends_its_time() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-profile-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = dir.join("scene");
    let synth = grasphoi().args(["synth", "--seed", "5", "--out"]).arg(&scene).output().unwrap();
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));

    // --json --profile: stdout stays result.json alone, the table goes to stderr, and the stage
    // records hold their phases, each inside its stage's time.
    let out = grasphoi().args(["run", "--json", "--profile"]).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("stdout is result.json alone");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("profile (wall time"), "{stderr}");
    let mut names = Vec::new();
    for record in v["stages"].as_array().unwrap() {
        let seconds = record["seconds"].as_f64().unwrap();
        let phases = record["phases"].as_array().map(Vec::as_slice).unwrap_or_default();
        let top: f64 =
            phases.iter().filter(|p| p["depth"] == 0).map(|p| p["seconds"].as_f64().unwrap()).sum();
        assert!(top <= seconds + 1e-6, "{}: phases {top} s in a stage of {seconds} s", record["stage"]);
        names.extend(
            phases
                .iter()
                .map(|p| format!("{}/{}", record["stage"].as_str().unwrap(), p["name"].as_str().unwrap())),
        );
    }
    for expected in ["silhouette/silhouette fit", "seat/object sdf", "refine/grasp fit", "metrics/score"] {
        assert!(names.iter().any(|n| n == expected), "no phase {expected} in {names:?}");
    }

    // Without --json: the table on stdout, after the summary, with the loading and writing
    // around the stages and every stage under `stages`.
    let out = grasphoi().args(["run", "--profile"]).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let table = &stdout[stdout.find("profile (wall time").expect("a profile table")..];
    for row in
        ["load bundle", "load body model", "stages", "silhouette", "grasp fit", "write folder", "(other)"]
    {
        assert!(table.lines().any(|l| l.trim_start().starts_with(row)), "no row {row} in\n{table}");
    }
    // The top-level rows are the whole command: their shares add up to 100 %.
    let share = |l: &str| {
        l.trim_end().trim_end_matches('%').split_whitespace().last().unwrap().parse::<f64>().unwrap()
    };
    let top: f64 =
        table.lines().skip(1).filter(|l| l.starts_with("  ") && !l.starts_with("   ")).map(share).sum();
    assert!((top - 100.0).abs() < 0.5, "top-level shares add up to {top} %\n{table}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_applies_the_editors_saved_edits() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-edits-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = dir.join("scene");
    let synth =
        grasphoi().args(["synth", "--seed", "2", "--noise", "none", "--out"]).arg(&scene).output().unwrap();
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    let edits = r#"{ "generator": "grasphoi", "format": 1,
        "object_edit": { "rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0] }, "seat_n": 1.03 }"#;
    std::fs::write(scene.join("edits.json"), edits).unwrap();
    let out = grasphoi().args(["run", "--json", "--to", "seat"]).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["edits"]["seat_n"].as_f64(), Some(1.03));
    let seat = v["stages"].as_array().unwrap().iter().find(|s| s["stage"] == "seat").unwrap();
    assert_eq!(seat["output"]["n"].as_f64(), Some(1.03));
    assert_eq!(seat["output"]["n_from_edit"].as_bool(), Some(true));
    // Finger edits and locks (written as the editor writes them) are applied and recorded.
    let fingers = r#"{ "generator": "grasphoi", "format": 1,
        "object_edit": { "rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0] }, "seat_n": null,
        "fingers": [ { "side": "right", "finger": "index", "locked": true,
                       "rotations": [[0.0, 0.0, 0.3], [0.0, 0.0, 0.3], [0.0, 0.0, 0.3]] },
                     { "side": "right", "finger": "thumb", "locked": true } ],
        "locked_wrists": ["right"] }"#;
    std::fs::write(scene.join("edits.json"), fingers).unwrap();
    let out = grasphoi().args(["run", "--json", "--to", "refine"]).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let listed: Vec<&str> =
        v["edits"]["fingers"].as_array().unwrap().iter().filter_map(|f| f.as_str()).collect();
    assert_eq!(listed, ["right wrist locked", "right thumb locked", "right index bent, locked"]);
    // A broken edits file is an error naming it, and nothing is written.
    std::fs::write(scene.join("edits.json"), "{ not json").unwrap();
    let bad = grasphoi().args(["run", "--out"]).arg(dir.join("other")).arg(&scene).output().unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("edits.json"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(!dir.join("other").join("result.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn metrics_refuses_an_offset_that_is_not_a_plausible_distance() {
    for bad in ["1e20", "2000", "inf", "NaN"] {
        let out = grasphoi()
            .args(["metrics", "--json", "--offset", bad, "0", "0"])
            .arg(asset("makehuman_cc0/makehuman_hand_right.glb"))
            .arg(asset("robosuite_objects/lemon.obj"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{bad}: {err}");
        assert!(err.contains("--offset") && !err.contains("panicked"), "{bad}: {err}");
        assert!(out.stdout.is_empty(), "{bad}: no numbers on a refused offset");
    }
    // A kilometre is accepted, and far apart means a large finite Chamfer distance, no contact.
    let out = grasphoi()
        .args(["metrics", "--json", "--offset", "1000", "0", "0"])
        .arg(asset("makehuman_cc0/makehuman_hand_right.glb"))
        .arg(asset("robosuite_objects/lemon.obj"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let chamfer = v["chamfer_mm"].as_f64().expect("a number, not null");
    assert!((chamfer - 1e6).abs() < 1e4, "{chamfer}");
    assert_eq!((v["contact"].as_bool(), v["cpp_percent"].as_f64()), (Some(false), Some(0.0)));
}

#[test]
fn metrics_of_a_mesh_in_millimetres_finishes_and_says_so() {
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-mm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The can in millimetres: 1000 times too large in metres.
    let can = std::fs::read_to_string(asset("robosuite_objects/can.obj")).unwrap();
    let scaled: String = can
        .lines()
        .map(|line| match line.strip_prefix("v ") {
            Some(rest) => {
                let xyz: Vec<String> = rest
                    .split_whitespace()
                    .map(|x| (1000.0 * x.parse::<f64>().unwrap()).to_string())
                    .collect();
                format!("v {}\n", xyz.join(" "))
            }
            None => format!("{line}\n"),
        })
        .collect();
    let mm = dir.join("can_mm.obj");
    std::fs::write(&mm, scaled).unwrap();
    let start = std::time::Instant::now();
    let out = grasphoi()
        .args(["metrics", "--json"])
        .arg(asset("makehuman_cc0/makehuman_hand_right.glb"))
        .arg(&mm)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(start.elapsed().as_secs() < 60, "bounded by the hand: {:?}", start.elapsed());
    assert!(err.contains("can_mm.obj") && err.contains("mm → m"), "{err}");
    assert!(!err.contains("makehuman_hand_right"), "the hand is in metres: {err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["object_extent_warning_m"].is_array() && v.get("hand_extent_warning_m").is_none(), "{v}");
    assert!(v["chamfer_mm"].as_f64().is_some_and(f64::is_finite), "{v}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn run_with_a_seating_depth_far_off_is_refused_or_finishes() {
    // N = 1000 (a thousand times larger and farther) is no seating: the edits file is refused at
    // once, naming the field. N = 10, the largest accepted, runs through a bounded metrics stage.
    let dir = std::env::temp_dir().join(format!("grasphoi-cli-far-n-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let scene = dir.join("scene");
    let synth =
        grasphoi().args(["synth", "--seed", "2", "--noise", "none", "--out"]).arg(&scene).output().unwrap();
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    let edits = |n: f64| {
        format!(
            r#"{{ "generator": "grasphoi", "format": 1,
            "object_edit": {{ "rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0] }}, "seat_n": {n} }}"#
        )
    };
    std::fs::write(scene.join("edits.json"), edits(1000.0)).unwrap();
    let start = std::time::Instant::now();
    let out = grasphoi().args(["run", "--json", "--out"]).arg(dir.join("out")).arg(&scene).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("edits.json") && err.contains("seat_n"), "{err}");
    assert!(start.elapsed().as_secs() < 60, "{:?}", start.elapsed());
    std::fs::write(scene.join("edits.json"), edits(10.0)).unwrap();
    let out = grasphoi().args(["run", "--json", "--out"]).arg(dir.join("out")).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let metrics = v["stages"].as_array().unwrap().iter().find(|s| s["stage"] == "metrics").unwrap();
    assert!(metrics["output"]["after"]["iv_cm3"].as_f64().is_some(), "{metrics}");
    let seat = v["stages"].as_array().unwrap().iter().find(|s| s["stage"] == "seat").unwrap();
    assert_eq!(seat["output"]["n"].as_f64(), Some(10.0), "{seat}");
    std::fs::remove_dir_all(&dir).ok();
}
