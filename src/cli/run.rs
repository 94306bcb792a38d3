//! `grasphoi run BUNDLE [--out DIR] [--to STAGE] [--json]`.

use std::io::{IsTerminal as _, Write as _};
use std::path::Path;

use anyhow::Context as _;

use crate::geometry::save::{GlbPart, write_atomic, write_glb, write_obj};
use crate::io::SceneBundle;
use crate::pipeline::run::{load_body_model, run_stages};
use crate::pipeline::{PipelineConfig, PipelineRun, Progress, StageId};

/// Marks result files as written by this tool, so a later run may replace them.
const GENERATOR: &str = "grasphoi";

pub fn run(bundle_path: &Path, out: Option<&Path>, to: &str, json: bool) -> anyhow::Result<()> {
    let to = StageId::from_name(to).ok_or_else(|| {
        anyhow::anyhow!("unknown stage {to:?}: one of {}", StageId::ALL.map(StageId::name).join(", "))
    })?;
    let bundle = SceneBundle::load(bundle_path)?;
    let config = PipelineConfig::from_overrides(bundle.manifest.config.as_ref())
        .with_context(|| format!("in {}", bundle.root.join("scene.json").display()))?;
    let model = load_body_model(&bundle)?;
    let out_dir = out.map_or_else(|| bundle.root.join("results"), Path::to_owned);
    std::fs::create_dir_all(&out_dir).with_context(|| format!("cannot create {}", out_dir.display()))?;
    let result_path = out_dir.join("result.json");
    if result_path.exists() {
        let old = std::fs::read_to_string(&result_path).unwrap_or_default();
        let ours = serde_json::from_str::<serde_json::Value>(&old)
            .is_ok_and(|v| v.get("generator").and_then(|g| g.as_str()) == Some(GENERATOR));
        if !ours {
            anyhow::bail!(
                "{} exists and was not written by grasphoi: choose another --out",
                result_path.display()
            );
        }
    }
    let start = std::time::Instant::now();
    let last = StageId::ALL.iter().position(|s| *s == to).map_or(0, |i| i + 1);
    // Edits saved by the editor (`edits.json`) apply to the stages from `contact` on.
    let edit = crate::app::edits::load_edits(&bundle.root)?;
    let overrides = edit.map(|e| e.overrides()).unwrap_or_default();
    if edit.is_some() && !json {
        eprintln!(
            "applying the editor's edits from {}",
            bundle.root.join(crate::app::edits::EDITS_FILE).display()
        );
    }
    let mut run = PipelineRun::default();
    // Inside a long stage the percentage done is rewritten in place, on a terminal only.
    let terminal = std::io::stderr().is_terminal();
    let mut shown_percent: Option<u32> = None;
    run_stages(&bundle, &model, &config, &mut run, StageId::Depth, to, &overrides, |p| {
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
    if !json {
        eprintln!("done in {:.2} s", start.elapsed().as_secs_f64());
    }

    // Ground-truth errors of the placed object, when the bundle has them.
    let mut truth = serde_json::Map::new();
    if let Some(t) = crate::pipeline::bundle_truth(&bundle, &model)?
        && let (Some(true_object), Some(placed)) = (&t.object, &run.final_object())
        && let (Some(tb), Some(pb)) = (true_object.aabb(), placed.aabb())
    {
        truth.insert("object_centre_error_m".into(), f64::from((pb.center() - tb.center()).length()).into());
        truth.insert(
            "object_size_ratio".into(),
            f64::from(pb.extent().length() / tb.extent().length()).into(),
        );
    }
    let result = serde_json::json!({
        "generator": GENERATOR,
        "version": env!("CARGO_PKG_VERSION"),
        "bundle": bundle.root.display().to_string(),
        "to": to,
        "edits": edit.map(|e| serde_json::json!({
            "object_edit": e.object_edit.to_cols_array(),
            "seat_n": e.seat_n,
        })),
        "stages": run.records,
        "ground_truth_errors": truth,
    });
    let text = serde_json::to_string_pretty(&result)? + "\n";
    write_atomic(&result_path, text.as_bytes())
        .with_context(|| format!("cannot write {}", result_path.display()))?;
    let written = write_meshes(&run, &model, &out_dir)?;
    if let Some(a) = &run.amodal {
        // What an inpainter takes: the square grey-background crop and the region to fill.
        for (name, result) in [
            ("amodal_crop.png", a.crop_image.save(out_dir.join("amodal_crop.png"))),
            ("amodal_crop_mask.png", a.crop_mask.save(out_dir.join("amodal_crop_mask.png"))),
        ] {
            result.with_context(|| format!("cannot write {}", out_dir.join(name).display()))?;
        }
    }
    if json {
        print!("{text}");
        return Ok(());
    }
    for r in &run.records {
        println!("{:<11} {:>7.3} s  {}", r.stage.name(), r.seconds, r.summary);
        for w in &r.warnings {
            println!("{:<11}          warning: {w}", "");
        }
    }
    for (k, v) in &truth {
        println!("ground truth: {k} = {v}");
    }
    println!("wrote {} and {} in {}", result_path.display(), written.join(", "), out_dir.display());
    Ok(())
}

/// Writes `object.obj`, `hand_right.obj` / `hand_left.obj` (hand regions) and `result.glb`
/// (body, hands, object) in camera space, metres; returns the file names written.
fn write_meshes(
    run: &crate::pipeline::PipelineRun,
    model: &crate::body::BodyModel,
    out_dir: &Path,
) -> anyhow::Result<Vec<String>> {
    let mut written = Vec::new();
    let mut save_obj = |mesh: &crate::geometry::TriMesh, name: &str, what: &str| -> anyhow::Result<()> {
        let path = out_dir.join(name);
        write_obj(mesh, &path, &format!("grasphoi: {what}, camera space, metres"))
            .with_context(|| format!("cannot write {}", path.display()))?;
        written.push(name.to_owned());
        Ok(())
    };
    let object = run.final_object();
    let mut regions = Vec::new();
    if let (Some(hands), Some(body)) = (&run.hands, &run.body_mesh) {
        for h in &hands.hands {
            let name = match h.side {
                crate::body::Side::Right => "hand_right",
                crate::body::Side::Left => "hand_left",
            };
            let region = body.submesh(&model.hand_region(h.side));
            save_obj(&region, &format!("{name}.obj"), "hand region")?;
            regions.push((name, region));
        }
    }
    if let Some(obj) = &object {
        save_obj(obj, "object.obj", "placed object")?;
    }
    let mut parts = Vec::new();
    if let Some(body) = &run.body_mesh {
        parts.push(GlbPart { name: "body", mesh: body, colour: [0.8, 0.62, 0.52, 1.0] });
    }
    for (name, region) in &regions {
        parts.push(GlbPart { name, mesh: region, colour: [0.9, 0.55, 0.45, 1.0] });
    }
    if let Some(obj) = &object {
        parts.push(GlbPart { name: "object", mesh: obj, colour: [0.3, 0.55, 0.8, 1.0] });
    }
    if !parts.is_empty() {
        let path = out_dir.join("result.glb");
        write_glb(&parts, &path).with_context(|| format!("cannot write {}", path.display()))?;
        written.push("result.glb".to_owned());
    }
    Ok(written)
}
