//! `grasphoi run BUNDLE [--out DIR] [--to STAGE] [--json] [--force]`.
//!
//! The result folder is claimed (checked and locked) before the pipeline runs and written as a
//! whole after it (`io::results`); `result.json` lists every other file with its size and
//! SHA-256 and never holds a non-finite number.

use std::io::{IsTerminal as _, Write as _};
use std::path::Path;

use anyhow::Context as _;

use crate::geometry::TriMesh;
use crate::geometry::save::obj_bytes;
use crate::io::SceneBundle;
use crate::io::finite::{NonFinite, check_finite, find_non_finite};
use crate::io::gltf_scene::{Keyframes, SceneExport, scene_glb};
use crate::io::params::{PARAMS_FILE, ParametersSection, params_npz_bytes};
use crate::io::results::{GENERATOR, RESULT_FILE, ResultFile, ResultFolder, files_section};
use crate::phase::{PhaseTime, time};
use crate::pipeline::run::{load_body_model, run_stages};
use crate::pipeline::{PipelineConfig, PipelineRun, Progress, StageId};

/// What `grasphoi run` was asked for, as typed.
#[derive(Debug)]
pub struct RunRequest<'a> {
    pub bundle: &'a Path,
    pub out: Option<&'a Path>,
    pub to: &'a str,
    pub json: bool,
    /// Replace files in the output folder that grasphoi did not write.
    pub force: bool,
    /// `all` or `refined` ([`Keyframes::from_name`]).
    pub keyframes: &'a str,
    /// The photo as an image plane in `result.glb`.
    pub with_photo: bool,
    /// Print where the time went: per stage, per phase, and the loading and writing around them.
    pub profile: bool,
}

/// The ground-truth errors of the placed object, when the bundle has them.
#[derive(Debug, serde::Serialize)]
pub(super) struct TruthErrors {
    pub object_centre_error_m: f64,
    pub object_size_ratio: f64,
}

/// The stage named `name`, or an error listing the stages.
pub(super) fn stage_named(name: &str) -> anyhow::Result<StageId> {
    StageId::from_name(name).ok_or_else(|| {
        anyhow::anyhow!("unknown stage {name:?}: one of {}", StageId::ALL.map(StageId::name).join(", "))
    })
}

pub fn run(req: &RunRequest<'_>) -> anyhow::Result<()> {
    let json = req.json;
    let to = stage_named(req.to)?;
    let keyframes = Keyframes::from_name(req.keyframes)
        .ok_or_else(|| anyhow::anyhow!("unknown --keyframes {:?}: all or refined", req.keyframes))?;
    let start = std::time::Instant::now();
    let last = StageId::ALL.iter().position(|s| *s == to).map_or(0, |i| i + 1);
    // Inside a long stage the percentage done is rewritten in place, on a terminal only.
    let terminal = std::io::stderr().is_terminal();
    let mut shown_percent: Option<u32> = None;
    let produce_req = ProduceRequest {
        bundle: req.bundle,
        out: req.out,
        to,
        force: req.force,
        config: None,
        keyframes,
        with_photo: req.with_photo,
    };
    let mut say = |line: String| {
        if !json || line.starts_with("note:") {
            eprintln!("{line}");
        }
    };
    let produced = produce(&produce_req, &mut say, |p| {
        if json {
            return;
        }
        match p {
            Progress::Started(stage) => {
                shown_percent = None;
                eprint!("[{}/{last}] {stage}… ", stage.index() + 1);
                std::io::stderr().flush().ok();
            }
            Progress::Step { stage, fraction } => {
                let percent = (fraction.clamp(0.0, 1.0) * 100.0).floor() as u32;
                if terminal && shown_percent != Some(percent) {
                    shown_percent = Some(percent);
                    eprint!("\r[{}/{last}] {stage}… {percent}%\x1b[K", stage.index() + 1);
                    std::io::stderr().flush().ok();
                }
            }
            Progress::Finished(r) => {
                if shown_percent.take().is_some() {
                    eprint!("\r[{}/{last}] {}… \x1b[K", r.stage.index() + 1, r.stage);
                }
                eprintln!("{:.2} s", r.seconds);
            }
        }
    })?;
    let total_seconds = start.elapsed().as_secs_f64();
    if !json {
        eprintln!("done in {total_seconds:.2} s");
    }
    let Produced { text, run, truth, written, out_dir, phases } = produced;
    let profile = req.profile.then(|| profile_table(&phases, &run, total_seconds));
    if json {
        // stdout is result.json alone.
        eprint!("{}", profile.unwrap_or_default());
        print!("{text}");
        return Ok(());
    }
    for r in &run.records {
        println!("{:<11} {:>7.3} s  {}", r.stage.name(), r.seconds, r.summary);
        for w in &r.warnings {
            println!("{:<11}          warning: {w}", "");
        }
    }
    if let Some(t) = &truth {
        println!("ground truth: object_centre_error_m = {}", t.object_centre_error_m);
        println!("ground truth: object_size_ratio = {}", t.object_size_ratio);
    }
    let written = if written.is_empty() { String::new() } else { format!(" and {}", written.join(", ")) };
    println!("wrote {RESULT_FILE}{written} in {}", out_dir.display());
    print!("{}", profile.unwrap_or_default());
    Ok(())
}

/// What [`produce`] is asked for: `grasphoi run`'s request, or one bundle of `grasphoi batch`.
pub(super) struct ProduceRequest<'a> {
    pub bundle: &'a Path,
    pub out: Option<&'a Path>,
    pub to: StageId,
    pub force: bool,
    /// Configuration overrides laid over the bundle's own `config` section (`batch --config`),
    /// with the file they came from.
    pub config: Option<(&'a Path, &'a serde_json::Value)>,
    /// Which states `result.glb` animates.
    pub keyframes: Keyframes,
    /// The photo as an image plane in `result.glb`.
    pub with_photo: bool,
}

/// A result written to its folder.
pub(super) struct Produced {
    /// The `result.json` written.
    pub text: String,
    pub run: PipelineRun,
    pub truth: Option<TruthErrors>,
    /// The files written besides `result.json`.
    pub written: Vec<String>,
    pub out_dir: std::path::PathBuf,
    /// The time spent outside the stages (loading, writing) and in them, in the order it was spent;
    /// the stages' own phases are in their records.
    pub phases: Vec<PhaseTime>,
}

/// `grasphoi run --profile`'s table: every phase of `produce` with the stages (and their phases)
/// under `stages`, in milliseconds and as a share of the whole command.
fn profile_table(phases: &[PhaseTime], run: &PipelineRun, total_seconds: f64) -> String {
    let mut s = format!("profile (wall time; share of {:.1} ms):\n", 1e3 * total_seconds);
    for p in phases {
        s.push_str(&crate::phase::table(std::slice::from_ref(p), total_seconds, 2));
        if p.name == STAGES_PHASE {
            for r in &run.records {
                let stage = PhaseTime { name: r.stage.name().into(), depth: 1, seconds: r.seconds };
                s.push_str(&crate::phase::table(std::slice::from_ref(&stage), total_seconds, 2));
                s.push_str(&crate::phase::table(&r.phases, total_seconds, 6));
                let covered: f64 = r.phases.iter().filter(|q| q.depth == 0).map(|q| q.seconds).sum();
                if !r.phases.is_empty() && r.seconds - covered > 0.05 * r.seconds {
                    let rest = PhaseTime { name: "(other)".into(), depth: 0, seconds: r.seconds - covered };
                    s.push_str(&crate::phase::table(std::slice::from_ref(&rest), total_seconds, 6));
                }
            }
        }
    }
    let covered: f64 = phases.iter().map(|p| p.seconds).sum();
    let rest = PhaseTime { name: "(other)".into(), depth: 0, seconds: (total_seconds - covered).max(0.0) };
    s.push_str(&crate::phase::table(std::slice::from_ref(&rest), total_seconds, 2));
    s
}

/// The phase of [`produce`] that runs the stages.
const STAGES_PHASE: &str = "stages";

/// `config` laid over `base`: objects merged key by key, anything else replaced.
pub(super) fn merged_config(base: Option<&serde_json::Value>, over: &serde_json::Value) -> serde_json::Value {
    match (base, over) {
        (Some(serde_json::Value::Object(b)), serde_json::Value::Object(o)) => {
            let mut out = b.clone();
            for (k, v) in o {
                let merged = merged_config(out.get(k), v);
                out.insert(k.clone(), merged);
            }
            serde_json::Value::Object(out)
        }
        _ => over.clone(),
    }
}

/// Runs the pipeline on one bundle and writes its result folder (claimed before the pipeline
/// runs, committed as a whole after it): the whole of `grasphoi run` but its printing. `say`
/// gets the lines meant for the user (`note: …` for the result folder's notes), `progress` the
/// pipeline's progress.
pub(super) fn produce(
    req: &ProduceRequest<'_>,
    say: &mut dyn FnMut(String),
    progress: impl FnMut(Progress<'_>),
) -> anyhow::Result<Produced> {
    let recording = crate::phase::Recording::start();
    let to = req.to;
    let bundle = time("load bundle", || SceneBundle::load(req.bundle))?;
    let config = match req.config {
        None => PipelineConfig::from_overrides(bundle.manifest.config.as_ref())
            .with_context(|| format!("in {}", bundle.root.join("scene.json").display()))?,
        Some((file, over)) => {
            let merged = merged_config(bundle.manifest.config.as_ref(), over);
            PipelineConfig::from_overrides(Some(&merged)).with_context(|| {
                format!(
                    "in {} with the overrides of {}",
                    bundle.root.join("scene.json").display(),
                    file.display()
                )
            })?
        }
    };
    let model = time("load body model", || load_body_model(&bundle))?;
    // Edits saved by the editor (`edits.json`) apply to the stages from `contact` on.
    let edit = crate::app::edits::load_edits(&bundle.root)?;
    let out_dir = req.out.map_or_else(|| bundle.root.join("results"), Path::to_owned);
    // Everything about the output folder is checked (and the folder locked) before the pipeline
    // runs.
    let folder = time("claim output folder", || {
        ResultFolder::claim(&out_dir, &super::bundle_inputs(req.bundle, &bundle), req.force)
    })?;
    for note in folder.notes() {
        say(format!("note: {note}"));
    }
    let overrides = edit.map(|e| e.overrides()).unwrap_or_default();
    if edit.is_some() {
        say(format!(
            "applying the editor's edits from {}",
            bundle.root.join(crate::app::edits::EDITS_FILE).display()
        ));
    }
    let mut run = PipelineRun::default();
    time(STAGES_PHASE, || {
        run_stages(&bundle, &model, &config, &mut run, StageId::Depth, to, &overrides, progress)
    })?;

    let mut truth = None;
    if let Some(t) = crate::pipeline::bundle_truth(&bundle, &model)?
        && let (Some(true_object), Some(placed)) = (&t.object, &run.final_object())
        && let (Some(tb), Some(pb)) = (true_object.aabb(), placed.aabb())
    {
        truth = Some(TruthErrors {
            object_centre_error_m: f64::from((pb.center() - tb.center()).length()),
            object_size_ratio: f64::from(pb.extent().length() / tb.extent().length()),
        });
    }
    let edits = edit.map(|e| EditsRecord {
        object_edit: e.object_edit.to_cols_array(),
        seat_n: e.seat_n,
        fingers: finger_record(&e.hands),
    });
    let states = time("result states", || run.result_states(&bundle, &model));
    let parameters = ParametersSection::of(&model, &states);
    // serde_json writes a non-finite number as `null`: the typed values are checked first.
    let finite = check_stage_outputs(&run)
        .and_then(|()| check_finite("ground_truth_errors", &truth))
        .and_then(|()| check_finite("edits", &edits))
        .and_then(|()| check_finite("parameters", &parameters));
    if let Err(e) = finite {
        anyhow::bail!(
            "{RESULT_FILE} would hold a non-finite number, which is a bug; nothing was written to {}: {e}",
            folder.dir().display()
        );
    }

    let scene = SceneExport {
        model: &model,
        camera: bundle.manifest.camera,
        states: &states,
        object_mesh: Some(&bundle.object_mesh),
        keyframes: req.keyframes,
        photo: req.with_photo.then_some(&bundle.image),
    };
    let mut files = time("export meshes and glb", || result_files(&run, &model, &scene))
        .with_context(|| format!("nothing was written to {}", folder.dir().display()))?;
    // The parameters of the last state (the refined one when refinement ran).
    if let Some(last) = parameters.last() {
        let bytes = params_npz_bytes(last)
            .with_context(|| format!("nothing was written to {}", folder.dir().display()))?;
        files.push(ResultFile { name: PARAMS_FILE.into(), bytes });
    }
    let result = serde_json::json!({
        "generator": GENERATOR,
        "version": env!("CARGO_PKG_VERSION"),
        "bundle": bundle.root.display().to_string(),
        "object": bundle.manifest.object.name,
        "to": to,
        "edits": edits,
        "stages": run.records,
        "parameters": parameters,
        "ground_truth_errors": truth.as_ref().map_or_else(|| serde_json::json!({}), |t| serde_json::json!(t)),
        "files": files_section(&files),
    });
    let text = serde_json::to_string_pretty(&result)? + "\n";
    let written: Vec<String> = files.iter().map(|f| f.name.clone()).collect();
    files.push(ResultFile { name: RESULT_FILE.into(), bytes: text.clone().into_bytes() });
    let out_dir = folder.dir().to_owned();
    for note in time("write folder", || folder.commit(&files))? {
        say(format!("note: {note}"));
    }
    let phases = recording.finish();
    Ok(Produced { text, run, truth, written, out_dir, phases })
}

/// The editor's edit as `result.json` records it.
#[derive(Debug, serde::Serialize)]
struct EditsRecord {
    object_edit: [f32; 12],
    seat_n: Option<f64>,
    /// The edited fingers and locks, one entry each ("right index bent", "left wrist locked").
    #[serde(skip_serializing_if = "Vec::is_empty")]
    fingers: Vec<String>,
}

/// The finger edits of `hands` as [`EditsRecord::fingers`] lists them.
fn finger_record(hands: &crate::pipeline::HandEdits) -> Vec<String> {
    let mut out = Vec::new();
    for side in crate::body::Side::BOTH {
        if hands.hand(side).wrist_locked {
            out.push(format!("{} wrist locked", side.name()));
        }
        for finger in crate::body::Finger::OPENPOSE_ORDER {
            let f = hands.finger(side, finger);
            let what = match (f.rotations.is_some(), f.locked) {
                (true, true) => "bent, locked",
                (true, false) => "bent",
                (false, true) => "locked",
                (false, false) => continue,
            };
            out.push(format!("{} {} {what}", side.name(), finger.name()));
        }
    }
    out
}

/// The first non-finite number of the stage records, found on the typed outputs the records
/// were made from (the records themselves already hold `null` for one).
fn check_stage_outputs(run: &PipelineRun) -> Result<(), NonFinite> {
    /// The numbers of the amodal stage's record.
    #[derive(serde::Serialize)]
    struct AmodalNumbers {
        z_far_m: f64,
        grow_px: f64,
    }
    for (i, record) in run.records.iter().enumerate() {
        let root = format!("stages[{i}].output");
        let root = root.as_str();
        let found = match record.stage {
            StageId::Depth => run.depth.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Hands => run.hands.as_ref().and_then(|o| find_non_finite(root, &o.hands)),
            StageId::Amodal => run.amodal.as_ref().and_then(|o| {
                find_non_finite(root, &AmodalNumbers { z_far_m: o.z_far_m, grow_px: o.grow_px })
            }),
            StageId::Scale => run.scale.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Pose => run.pose.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Silhouette => run.silhouette.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Contact => run.contact.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Pairs => run.pairs.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Seat => run.seat.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Refine => run.refine.as_ref().and_then(|o| find_non_finite(root, o)),
            StageId::Metrics => run.metrics.as_ref().and_then(|o| find_non_finite(root, o)),
        };
        if let Some(f) = found {
            return Err(f);
        }
    }
    Ok(())
}

/// The result's files besides `result.json` and `result_params.npz`: `hand_right.obj` /
/// `hand_left.obj` (hand regions) and `object.obj` in camera space, metres, `result.glb` (the
/// skinned scene of `io::gltf_scene`), and the inpainting crop (`amodal_crop.png`,
/// `amodal_crop_mask.png`).
fn result_files(
    run: &PipelineRun,
    model: &crate::body::BodyModel,
    scene: &SceneExport<'_>,
) -> anyhow::Result<Vec<ResultFile>> {
    let mut files = Vec::new();
    let finite = |mesh: &TriMesh, name: &str| -> anyhow::Result<()> {
        if let Some(k) = mesh.positions.iter().position(|p| !p.is_finite()) {
            anyhow::bail!(
                "{name} would hold a non-finite vertex ({k}: {}), which is a bug",
                mesh.positions[k]
            );
        }
        Ok(())
    };
    let mut obj = |mesh: &TriMesh, name: &str, what: &str| -> anyhow::Result<()> {
        finite(mesh, name)?;
        let bytes = obj_bytes(mesh, &format!("grasphoi: {what}, camera space, metres"));
        files.push(ResultFile { name: name.to_owned(), bytes });
        Ok(())
    };
    let object = run.final_object();
    if let (Some(hands), Some(body)) = (&run.hands, &run.body_mesh) {
        for h in &hands.hands {
            let name = match h.side {
                crate::body::Side::Right => "hand_right",
                crate::body::Side::Left => "hand_left",
            };
            let region = body.submesh(&model.hand_region(h.side));
            obj(&region, &format!("{name}.obj"), "hand region")?;
        }
    }
    if let Some(o) = &object {
        obj(o, "object.obj", "placed object")?;
    }
    if !scene.states.is_empty() {
        let bytes = scene_glb(scene).context("cannot encode result.glb")?;
        files.push(ResultFile { name: "result.glb".into(), bytes });
    }
    if let Some(a) = &run.amodal {
        // What an inpainter takes: the square grey-background crop and the region to fill.
        files.push(ResultFile { name: "amodal_crop.png".into(), bytes: png_bytes(&a.crop_image)? });
        files.push(ResultFile { name: "amodal_crop_mask.png".into(), bytes: png_bytes(&a.crop_mask)? });
    }
    Ok(files)
}

fn png_bytes<P, C>(image: &image::ImageBuffer<P, C>) -> anyhow::Result<Vec<u8>>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut bytes = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .context("cannot encode a PNG")?;
    Ok(bytes)
}
