//! Synthetic scenes: plausible ground-truth grasps for every shipped object, bundles that load
//! back and validate, estimates whose errors follow the documented presets.

use std::process::Command;

use grasphoi::body::BodyModel;
use grasphoi::io::SceneBundle;
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{BUILTIN_OBJECTS, HandsChoice, SynthOptions, generate};

fn model() -> BodyModel {
    BodyModel::builtin_makehuman().unwrap()
}

fn options(object: &str, seed: u64, hands: HandsChoice, noise: NoisePreset) -> SynthOptions {
    SynthOptions { object: object.into(), seed, hands, noise, pose_init: true, amodal: true }
}

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("grasphoi-synth-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

#[test]
fn ground_truth_grasps_touch_without_sinking_in_for_every_object() {
    let model = model();
    for object in BUILTIN_OBJECTS {
        for seed in [1, 2] {
            let scene = generate(&model, &options(object.name, seed, HandsChoice::Right, NoisePreset::Paper))
                .unwrap();
            let hand = &scene.hands[0];
            let what = format!("{} seed {seed}", object.name);
            assert!(hand.contact.cpp_percent >= 80.0, "{what}: CPP {}", hand.contact.cpp_percent);
            assert!(hand.iv_cm3 <= 2.0, "{what}: IV {}", hand.iv_cm3);
            assert!(hand.contact.pd_max_mm <= 2.05, "{what}: deepest vertex {} mm", hand.contact.pd_max_mm);
            assert!(hand.contact.contact, "{what}: the hand touches the object");
            assert!(scene.object_mask.count() > 0, "{what}: the object is visible");
            // The hand occludes part of the object: the visible mask is inside the amodal one.
            let inside =
                scene.object_mask.data.iter().zip(&scene.object_amodal_mask.data).all(|(&v, &a)| !v || a);
            assert!(inside, "{what}: S_vis ⊆ S_amodal");
        }
    }
}

#[test]
fn left_and_two_handed_grasps_are_plausible_too() {
    let model = model();
    for (hands, n) in [(HandsChoice::Left, 1), (HandsChoice::Both, 2)] {
        let scene = generate(&model, &options("can", 3, hands, NoisePreset::Paper)).unwrap();
        assert_eq!(scene.hands.len(), n);
        for h in &scene.hands {
            assert!(
                h.contact.cpp_percent >= 80.0 && h.iv_cm3 <= 2.0,
                "{hands:?} {:?}: {:?}",
                h.side,
                h.contact.cpp_percent
            );
            assert!(h.contact.contact);
        }
    }
}

#[test]
fn noise_none_estimates_are_the_truth_and_paper_errors_stay_in_their_bounds() {
    let model = model();
    let exact = generate(&model, &options("mug", 4, HandsChoice::Right, NoisePreset::None)).unwrap();
    assert_eq!(exact.depth_estimate, exact.depth_true);
    assert_eq!(exact.object_scale_factor, 1.0);
    let h = &exact.hands[0];
    assert_eq!(h.est_keypoints, h.true_keypoints);
    for (a, b) in h.est_hand_pose.iter().zip(&h.true_hand_pose) {
        assert!((*a - *b).length() < 1e-5, "finger pose {a} vs {b}");
    }
    let (r, t) = exact.pose_init.unwrap();
    assert!(r.angle_between(exact.object_rotation) < 1e-4 && (t - exact.object_translation).length() < 1e-6);

    for seed in 1..=4 {
        let s = generate(&model, &options("can", seed, HandsChoice::Right, NoisePreset::Paper)).unwrap();
        assert!((0.8..=1.25).contains(&s.object_scale_factor), "scale {}", s.object_scale_factor);
        assert!(s.depth_bias.abs() <= 0.1, "bias {}", s.depth_bias);
        // The bias is recoverable: the median ratio of estimated to true depth is 1 + bias.
        let mut ratios: Vec<f64> = s
            .depth_true
            .values_m
            .iter()
            .zip(&s.depth_estimate.values_m)
            .filter(|(t, _)| **t > 0.0)
            .map(|(t, e)| f64::from(*e) / f64::from(*t))
            .collect();
        ratios.sort_by(f64::total_cmp);
        let median = ratios[ratios.len() / 2];
        assert!(
            (median - (1.0 + s.depth_bias)).abs() < 0.002,
            "median ratio {median} vs bias {}",
            s.depth_bias
        );
        let (r, t) = s.pose_init.unwrap();
        assert!((r.angle_between(s.object_rotation).to_degrees() - 10.0).abs() < 0.01);
        assert!(((t - s.object_translation).length() - 0.03).abs() < 1e-5);
        let h = &s.hands[0];
        let kp_err: f32 =
            h.est_keypoints.iter().zip(&h.true_keypoints).map(|(a, b)| (*a - *b).length()).sum::<f32>()
                / 21.0;
        assert!(kp_err > 0.5 && kp_err < 10.0, "keypoint noise of σ = 3 px per axis: mean error {kp_err}");
    }
}

#[test]
fn grasphoi_synth_writes_a_bundle_that_loads_back_and_is_deterministic() {
    let (a, b) = (temp_dir("a"), temp_dir("b"));
    for out in [&a, &b] {
        let status = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
            .args(["synth", "--seed", "1", "--out"])
            .arg(out)
            .output()
            .unwrap();
        assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    }
    let bundle = SceneBundle::load(&a).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(bundle.image.dimensions(), (640, 480));
    assert!(bundle.object_mask.count() > 100);
    assert_eq!(bundle.manifest.hands.len(), 1);
    assert!(bundle.manifest.ground_truth.is_some());
    for f in ["gt/object.obj", "gt/hand_right.obj", "gt/object_model.obj", "gt/depth.npy", "gt/synth.json"] {
        assert!(a.join(f).is_file(), "missing {f}");
    }
    for f in ["scene.json", "image.png", "mask.png", "depth.npy", "object.obj", "gt/hand_right.obj"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between runs"
        );
    }
    // Never overwrites: a second run into the same folder fails and leaves it as it was.
    let before = std::fs::read(a.join("scene.json")).unwrap();
    let again = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
        .args(["synth", "--seed", "2", "--out"])
        .arg(&a)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("nothing is overwritten"));
    assert_eq!(std::fs::read(a.join("scene.json")).unwrap(), before);
    // An unknown object names the choices.
    let bad = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
        .args(["synth", "--object", "teapot", "--out"])
        .arg(temp_dir("c"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(bad.status.code() == Some(1) && err.contains("teapot") && err.contains("lemon"), "{err}");
    std::fs::remove_dir_all(&a).ok();
    std::fs::remove_dir_all(&b).ok();
}
