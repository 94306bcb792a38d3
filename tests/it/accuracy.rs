//! Accuracy of the seat and refine stages against ground truth (issue 15), before → after
//! refinement, on synthetic scenes of the shipped objects:
//!
//! - hand PA-MPJPE (wrist + 15 finger joints, mm), CPP (%), mean PD (mm), IV (cm³), as stage 11
//!   scores them on the seated input (`before`) and the refined result (`after`);
//! - the object's signed size error (%): the RMS distance of its vertices from their centroid
//!   against the true object's (the same mesh at another scale), after the silhouette stage, after
//!   seating and after refinement;
//! - the object's centre error relative to the wrist (mm): `|(c − w) − (c* − w*)|`, `c` the
//!   object's vertex centroid and `w` the wrist of the contacting hand, starred for the truth, so
//!   that the body's own placement error is not counted.
//!
//! **Held-out set** (asserted, never tuned on): can, mug, lemon, milk, gelatin box, ball × seeds
//! 21, 22, 23, `paper` preset, right hand. **Tuning set** (what the defaults were chosen on):
//! the same six objects and bread, domino × seeds 1, 2; `GRASPHOI_ACCURACY_SET=tuning` prints it
//! instead (nothing asserted).
//!
//! One test, so the scenes are synthesised and run once for every assertion; scenes run on two
//! threads.

use std::path::PathBuf;

use grasphoi::body::{BodyModel, BodyPose, Joint, Side};
use grasphoi::geometry::TriMesh;
use grasphoi::io::SceneBundle;
use grasphoi::math::Vec3;
use grasphoi::pipeline::run::load_body_model;
use grasphoi::pipeline::{PipelineConfig, StageId, bundle_truth, run_pipeline};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::scene::{SynthOptions, generate};

const HELD_OUT_OBJECTS: [&str; 6] = ["can", "mug", "lemon", "milk", "gelatin_box", "ball"];
const HELD_OUT_SEEDS: [u64; 3] = [21, 22, 23];
const TUNING_OBJECTS: [&str; 8] = ["can", "mug", "lemon", "milk", "gelatin_box", "ball", "bread", "domino"];
const TUNING_SEEDS: [u64; 2] = [1, 2];

/// One scene's figures.
#[derive(Clone, Debug)]
struct Figures {
    name: String,
    /// Before and after refinement.
    pa_mpjpe_mm: [f64; 2],
    cpp: [f64; 2],
    pd_mm: [f64; 2],
    iv_cm3: [f64; 2],
    /// Signed size error, %: after the silhouette stage, after seating, after refinement.
    size_pct: [f64; 3],
    /// Centre error relative to the wrist, mm: seated (before) and refined (after).
    centre_mm: [f64; 2],
    /// Wrist position error, mm: seated (before) and refined (after).
    wrist_mm: [f64; 2],
    /// Largest joint displacement of the arm and hand, refined against seated input, mm.
    joints_moved_mm: f64,
    /// Every joint's displacement (shoulder, elbow, wrist, the finger joints), mm.
    joint_motions: Vec<(String, f64)>,
    /// The refinement's gated pairs, whether it fell back to nearest-surface contact, and the
    /// fingers it closed.
    contact: String,
    finite: bool,
}

fn centroid(mesh: &TriMesh) -> Vec3 {
    mesh.positions.iter().copied().sum::<Vec3>() / mesh.positions.len() as f32
}

fn rms_radius(mesh: &TriMesh) -> f64 {
    let c = centroid(mesh);
    let s: f64 = mesh.positions.iter().map(|&p| f64::from((p - c).length_squared())).sum();
    (s / mesh.positions.len() as f64).sqrt()
}

fn wrist(model: &BodyModel, pose: &BodyPose, side: Side) -> Vec3 {
    model.forward(pose).joint_position(model.joint(Joint::Wrist(side)))
}

/// Each arm and hand joint's displacement from `a` to `b`, mm.
fn joint_motions(model: &BodyModel, a: &BodyPose, b: &BodyPose, side: Side) -> Vec<(String, f64)> {
    let (sa, sb) = (model.forward(a), model.forward(b));
    [Joint::Shoulder(side), Joint::Elbow(side), Joint::Wrist(side)]
        .into_iter()
        .chain(Joint::hand(side))
        .map(|j| {
            let d = (sa.joint_position(model.joint(j)) - sb.joint_position(model.joint(j))).length();
            (format!("{j:?}"), 1e3 * f64::from(d))
        })
        .collect()
}

/// The defaults, or with `GRASPHOI_ACCURACY_CONFIG` (a `config` section as JSON) over them, for
/// tuning runs.
fn config() -> PipelineConfig {
    match std::env::var("GRASPHOI_ACCURACY_CONFIG") {
        Ok(json) => PipelineConfig::from_overrides(Some(&serde_json::from_str(&json).unwrap())).unwrap(),
        Err(_) => PipelineConfig::default(),
    }
}

/// Synthesises, writes, loads and runs one right-hand scene; `None` if the run failed.
fn measure(object: &str, seed: u64, noise: NoisePreset) -> Figures {
    let name = format!("{object}/{seed}");
    let model = BodyModel::builtin_makehuman().unwrap();
    let dir: PathBuf = std::env::temp_dir()
        .join(format!("grasphoi-accuracy-{object}-{seed}-{noise:?}-{}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    let options = SynthOptions { object: object.into(), seed, noise, ..SynthOptions::default() };
    let s = generate(&model, &options).unwrap();
    grasphoi::synth::write::write_bundle(&s, &model, &dir).unwrap();
    let bundle = SceneBundle::load(&dir).unwrap();
    let model = load_body_model(&bundle).unwrap();
    let run = run_pipeline(&bundle, &model, &config(), StageId::Metrics, |_| {}).unwrap();
    let truth = bundle_truth(&bundle, &model).unwrap().unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let true_object = truth.object.as_ref().unwrap();
    let side = Side::Right;
    let m = run.metrics.as_ref().unwrap();
    let (b, a) = (&m.before, &m.after);
    let size = |mesh: &TriMesh| {
        assert_eq!(mesh.positions.len(), true_object.positions.len(), "{name}: the same mesh");
        100.0 * (rms_radius(mesh) / rms_radius(true_object) - 1.0)
    };
    let placed = run.object_after(StageId::Silhouette).unwrap();
    let seated = run.object_after(StageId::Seat).unwrap();
    let refined = run.final_object().unwrap();
    let seated_pose = &run.hands.as_ref().unwrap().pose;
    let refined_pose = run.body_pose.as_ref().unwrap();
    let true_rel = centroid(true_object) - wrist(&model, &truth.pose, side);
    let centre = |mesh: &TriMesh, pose: &BodyPose| {
        1e3 * f64::from((centroid(mesh) - wrist(&model, pose, side) - true_rel).length())
    };
    let pa = |h: &[grasphoi::pipeline::evaluate::HandScore]| {
        h.iter().find(|h| h.side == side).and_then(|h| h.pa_mpjpe_mm).unwrap_or(f64::NAN)
    };
    let motions = joint_motions(&model, seated_pose, refined_pose, side);
    let finite = refined.positions.iter().all(|p| p.is_finite())
        && run.body_mesh.as_ref().unwrap().positions.iter().all(|p| p.is_finite());
    Figures {
        name: name.clone(),
        pa_mpjpe_mm: [pa(&b.hands), pa(&a.hands)],
        cpp: [b.cpp_percent, a.cpp_percent],
        pd_mm: [b.pd_mean_mm, a.pd_mean_mm],
        iv_cm3: [b.iv_cm3, a.iv_cm3],
        size_pct: [size(&placed), size(&seated), size(&refined)],
        centre_mm: [centre(&seated, seated_pose), centre(&refined, refined_pose)],
        wrist_mm: [
            1e3 * f64::from((wrist(&model, seated_pose, side) - wrist(&model, &truth.pose, side)).length()),
            1e3 * f64::from((wrist(&model, refined_pose, side) - wrist(&model, &truth.pose, side)).length()),
        ],
        joints_moved_mm: motions.iter().map(|m| m.1).fold(0.0, f64::max),
        joint_motions: motions,
        contact: run.refine.as_ref().map_or(String::new(), |r| {
            let h = &r.hands[0];
            format!(
                "{}{} {} e:{}{}",
                h.pairs,
                if h.nearest_surface {
                    "ns"
                } else if h.closing_palm {
                    "p"
                } else {
                    ""
                },
                h.closing_fingers.iter().map(|f| &f.name()[..1]).collect::<String>(),
                h.evidence_fingers.iter().map(|f| &f.name()[..1]).collect::<String>(),
                if r.fine.guard_rejected > 0 {
                    format!(" g{}", r.fine.guard_rejected)
                } else {
                    String::new()
                },
            )
        }),
        finite,
    }
}

/// Every (object, seed) of `scenes` measured on two threads, in the order given.
fn measure_all(scenes: &[(&'static str, u64)], noise: NoisePreset) -> Vec<Figures> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(vec![None; scenes.len()]);
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                loop {
                    let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&(object, seed)) = scenes.get(k) else { break };
                    let f = measure(object, seed, noise);
                    results.lock().unwrap()[k] = Some(f);
                }
            });
        }
    });
    results.into_inner().unwrap().into_iter().map(|f| f.unwrap()).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) }
}

fn row(f: &Figures) -> String {
    format!(
        "| {:<14} | {:5.2} → {:5.2} | {:5.1} → {:5.1} | {:4.2} → {:4.2} | {:5.2} → {:5.2} | {:+5.2} / {:+5.2} / {:+5.2} | {:5.1} → {:5.1} | {:5.1} → {:5.1} | {:4.1} | {} |",
        f.name,
        f.pa_mpjpe_mm[0],
        f.pa_mpjpe_mm[1],
        f.cpp[0],
        f.cpp[1],
        f.pd_mm[0],
        f.pd_mm[1],
        f.iv_cm3[0],
        f.iv_cm3[1],
        f.size_pct[0],
        f.size_pct[1],
        f.size_pct[2],
        f.centre_mm[0],
        f.centre_mm[1],
        f.wrist_mm[0],
        f.wrist_mm[1],
        f.joints_moved_mm,
        f.contact,
    )
}

/// The medians of a set, as one table row.
struct Medians {
    pa: [f64; 2],
    cpp: [f64; 2],
    pd: [f64; 2],
    iv: [f64; 2],
    size: [f64; 3],
    size_abs_max: f64,
    centre: [f64; 2],
    wrist: [f64; 2],
}

fn medians(fs: &[Figures]) -> Medians {
    let m = |g: &dyn Fn(&Figures) -> f64| median(fs.iter().map(g).collect());
    Medians {
        pa: [m(&|f| f.pa_mpjpe_mm[0]), m(&|f| f.pa_mpjpe_mm[1])],
        cpp: [m(&|f| f.cpp[0]), m(&|f| f.cpp[1])],
        pd: [m(&|f| f.pd_mm[0]), m(&|f| f.pd_mm[1])],
        iv: [m(&|f| f.iv_cm3[0]), m(&|f| f.iv_cm3[1])],
        size: [m(&|f| f.size_pct[0]), m(&|f| f.size_pct[1]), m(&|f| f.size_pct[2])],
        size_abs_max: fs.iter().map(|f| f.size_pct[2].abs()).fold(0.0, f64::max),
        centre: [m(&|f| f.centre_mm[0]), m(&|f| f.centre_mm[1])],
        wrist: [m(&|f| f.wrist_mm[0]), m(&|f| f.wrist_mm[1])],
    }
}

fn table(title: &str, fs: &[Figures]) -> String {
    let mut t = format!(
        "{title}\n| scene | PA-MPJPE mm | CPP % | PD mm | IV cm³ | size % (silhouette / seat / refine) | centre mm | wrist mm | joints moved mm | pairs, closed |\n|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for f in fs {
        t += &row(f);
        t += "\n";
    }
    let m = medians(fs);
    t += &format!(
        "| median | {:5.2} → {:5.2} | {:5.1} → {:5.1} | {:4.2} → {:4.2} | {:5.2} → {:5.2} | {:+5.2} / {:+5.2} / {:+5.2} (max |·| {:.2}) | {:5.1} → {:5.1} | {:5.1} → {:5.1} | |\n",
        m.pa[0],
        m.pa[1],
        m.cpp[0],
        m.cpp[1],
        m.pd[0],
        m.pd[1],
        m.iv[0],
        m.iv[1],
        m.size[0],
        m.size[1],
        m.size[2],
        m.size_abs_max,
        m.centre[0],
        m.centre[1],
        m.wrist[0],
        m.wrist[1]
    );
    t
}

fn scenes(objects: &[&'static str], seeds: &[u64]) -> Vec<(&'static str, u64)> {
    objects.iter().flat_map(|&o| seeds.iter().map(move |&s| (o, s))).collect()
}

/// The acceptance figures on the held-out set (see the module docs), and the `none` and
/// `hard` presets on three of its scenes.
#[test]
fn refinement_accuracy_on_held_out_scenes() {
    // `GRASPHOI_ACCURACY_SCENES=lemon/22/none,can/21/hard` measures those scenes alone and prints
    // every joint's motion (nothing asserted).
    if let Ok(list) = std::env::var("GRASPHOI_ACCURACY_SCENES") {
        for item in list.split(',') {
            let parts: Vec<&str> = item.split('/').collect();
            let [object, seed, noise] = parts[..] else { panic!("object/seed/noise, got {item}") };
            let noise = match noise {
                "none" => NoisePreset::None,
                "paper" => NoisePreset::Paper,
                "hard" => NoisePreset::Hard,
                _ => panic!("noise none, paper or hard, got {noise}"),
            };
            let f = measure(object, seed.parse().unwrap(), noise);
            eprintln!("{}", table(item, std::slice::from_ref(&f)));
            for (j, d) in &f.joint_motions {
                eprintln!("  {j:<28} {d:6.2} mm");
            }
        }
        return;
    }
    if std::env::var("GRASPHOI_ACCURACY_SET").as_deref() == Ok("tuning") {
        let fs = measure_all(&scenes(&TUNING_OBJECTS, &TUNING_SEEDS), NoisePreset::Paper);
        eprintln!("{}", table("tuning set, paper preset", &fs));
        return;
    }
    let paper = measure_all(&scenes(&HELD_OUT_OBJECTS, &HELD_OUT_SEEDS), NoisePreset::Paper);
    eprintln!("{}", table("held-out set, paper preset", &paper));
    let few = [("can", 21), ("lemon", 22), ("milk", 23)];
    let none = measure_all(&few, NoisePreset::None);
    eprintln!("{}", table("noise none", &none));
    let hard = measure_all(&few, NoisePreset::Hard);
    eprintln!("{}", table("noise hard", &hard));

    for f in paper.iter().chain(&none).chain(&hard) {
        assert!(f.finite, "{}: non-finite result", f.name);
    }
    let m = medians(&paper);
    // Recorded before this work (the paper's seating and refinement, with the trimmed pass and
    // the pair gate): PA-MPJPE 12.32 → 12.52 mm, CPP 84.4 → 96.5 %, PD 1.58 mm, IV 1.13 cm³, size
    // −0.37 / −3.84 / −3.82 % (silhouette / seat / refine; down to −7.8 %), centre 60.5 → 49.5 mm.
    // Before the per-finger evidence barrier and the contact guard: PA-MPJPE 12.32 → 11.88 mm,
    // CPP 99.0 %, PD 1.15 mm, IV 0.06 cm³. With them and the paper's penetration weights:
    // PA-MPJPE 12.32 → 9.17 mm (−25.6 %), CPP 98.2 %, PD 1.40 mm, IV 0.19 cm³. Reached now (the
    // guard measuring CPP on the mesh, penetration weights 3e4 → 1.5e6, ε 1.5 mm): PA-MPJPE
    // 12.32 → 7.28 mm (−40.9 %), CPP 100 %, PD 0.87 mm, IV 0.06 cm³, size −0.64 %, centre
    // 20.5 mm; with the lemon's true thumb closed within its range (its three scenes changed):
    // the same PA-MPJPE, PD 0.85 mm, size −0.52 %, centre 17.0 mm (worst size −6.1 %, the gelatin
    // box). With the silhouette fit coarse to fine by default (its 384² level at a tenth of the
    // learning rate, the box and the ball on 2,000-face proxies): PA-MPJPE 12.32 → 6.98 mm
    // (−43.3 %), CPP 100 %, PD 0.86 mm, IV 0.00 cm³, size +0.19 / −0.09 / −0.17 % (worst 2.47 %),
    // centre 16.1 mm. Asserted: the targets.
    assert!(m.pa[1] <= 0.75 * m.pa[0], "median PA-MPJPE {:?}", m.pa);
    // And what is reached, with a little slack, so that a regression fails (0.59 now).
    assert!(m.pa[1] <= 0.65 * m.pa[0], "median PA-MPJPE {:?} (was 12.32 → 7.28 mm)", m.pa);
    assert!(m.cpp[1] >= 90.0, "median CPP {:?}", m.cpp);
    assert!(m.pd[1] <= 1.5, "median PD {:?}", m.pd);
    assert!(m.iv[1] <= 1.5, "median IV {:?}", m.iv);
    assert!(m.size[2].abs() <= 1.0, "median size error {:?}", m.size);
    // The "≤ 2 %": the median of the errors' magnitudes (0.74 % now).
    let size_abs = median(paper.iter().map(|f| f.size_pct[2].abs()).collect());
    assert!(size_abs <= 2.0, "median |size error| {size_abs:.2} %");
    assert!(m.centre[1] <= 25.0, "median centre error {:?}", m.centre);
    for f in &paper {
        // The target: within 5 % on every scene (2.47 % at most now, the gelatin box at
        // seed 21; the single-level silhouette fit left it −5.4 %). Seating and refinement add at
        // most 1.5 % to the silhouette stage's own error.
        assert!((f.size_pct[2] - f.size_pct[0]).abs() <= 1.5, "{}: size {:?}", f.name, f.size_pct);
        assert!(f.size_pct[2].abs() <= 5.0, "{}: size {:?}", f.name, f.size_pct);
    }
    for f in &none {
        // The target: < 3 mm. No finger's keypoints disagree here, so no barrier is
        // loosened. The lemon's thumb moved 3.1 mm while the synthetic grasp flexed its MCP to
        // 100°, 40° past its anatomical range, which the joint-limit prior pulled back; closed
        // within the range, the largest motion is 2.3 mm (the can); 2.9 mm (the milk) with the
        // silhouette fit coarse to fine.
        assert!(f.joints_moved_mm < 3.0, "{} (none): joints moved {} mm", f.name, f.joints_moved_mm);
        assert!(f.pa_mpjpe_mm[1] < 1.0, "{} (none): PA-MPJPE {:?}", f.name, f.pa_mpjpe_mm);
    }
    for f in &hard {
        // Never worse than its input on CPP: the contact guard keeps an iterate whose grid CPP
        // is the seated input's at least (all three stay at 100 %).
        assert!(f.cpp[1] >= f.cpp[0], "{} (hard): CPP {:?}", f.name, f.cpp);
        assert!(f.size_pct.iter().chain(&f.pa_mpjpe_mm).all(|x| x.is_finite()), "{}", f.name);
    }
}
