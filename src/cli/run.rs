//! `grasphoi run BUNDLE [--out DIR] [--to STAGE] [--json]`.

use std::io::Write as _;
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
    run_stages(&bundle, &model, &config, &mut run, StageId::Depth, to, &overrides, |p| {
        if json {
            return;
        }
        match p {
            Progress::Started(stage) => {
                eprint!("[{}/{last}] {stage}… ", stage.index() + 1);
                std::io::stderr().flush().ok();
            }
            Progress::Finished(r) => eprintln!("{:.2} s", r.seconds),
        }
    })?;
    if !json {
        eprintln!("done in {:.2} s", start.elapsed().as_secs_f64());
    }

    // Ground-truth errors of the placed object, when the bundle has them.
    let mut truth = serde_json::Map::new();
    if let Some(t) = crate::pipeline::bundle_truth(&bundle, &model)?
        && let (Some(true_object), Some(placed)) = (&t.object, &run.object_camera)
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
        println!("{:<11} {:>7.3} s  {}", r.stage.name(), r.seconds, summary(r.stage, &r.output));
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
    if let Some(obj) = &run.object_camera {
        save_obj(obj, "object.obj", "placed object")?;
    }
    let mut parts = Vec::new();
    if let Some(body) = &run.body_mesh {
        parts.push(GlbPart { name: "body", mesh: body, colour: [0.8, 0.62, 0.52, 1.0] });
    }
    for (name, region) in &regions {
        parts.push(GlbPart { name, mesh: region, colour: [0.9, 0.55, 0.45, 1.0] });
    }
    if let Some(obj) = &run.object_camera {
        parts.push(GlbPart { name: "object", mesh: obj, colour: [0.3, 0.55, 0.8, 1.0] });
    }
    if !parts.is_empty() {
        let path = out_dir.join("result.glb");
        write_glb(&parts, &path).with_context(|| format!("cannot write {}", path.display()))?;
        written.push("result.glb".to_owned());
    }
    Ok(written)
}

fn summary(stage: StageId, v: &serde_json::Value) -> String {
    let f = |k: &str| v.get(k).and_then(serde_json::Value::as_f64).unwrap_or(f64::NAN);
    match stage {
        StageId::Depth => format!("γ = {:.4} from {} vertices", f("gamma"), v["samples"]),
        StageId::Hands => v
            .as_array()
            .map(|hs| {
                hs.iter()
                    .map(|h| {
                        format!(
                            "{}: wrist {:.1} px, fingers {:.1} px",
                            h["side"].as_str().unwrap_or("?"),
                            h["wrist_error_px"][1].as_f64().unwrap_or(f64::NAN),
                            h["finger_rms_px"][1].as_f64().unwrap_or(f64::NAN)
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            })
            .unwrap_or_default(),
        StageId::Amodal => format!(
            "S_occ {} px, S_a {} px (cutout: {})",
            v["occluder_pixels"], v["amodal_pixels"], v["from_cutout"]
        ),
        StageId::Scale => format!(
            "s_sph = {:.4} from {} points (fallback: {})",
            f("s_sph"),
            v["points_backprojected"],
            v["fallback"]
        ),
        StageId::Pose => format!("{} pose, IoU {:.3}", v["source"].as_str().unwrap_or("?"), f("iou")),
        StageId::Silhouette => format!(
            "IoU {:.3} (reliable: {}), loss {:.1} → {:.1}, scale ×{:.3}",
            f("iou"),
            v["reliable"],
            f("loss_start"),
            f("loss_end"),
            f("scale")
        ),
        StageId::Contact => v["hands"]
            .as_array()
            .map(|hs| {
                hs.iter()
                    .map(|h| {
                        format!(
                            "{}: {} ({} px of S_a)",
                            h["side"].as_str().unwrap_or("?"),
                            if h["in_contact"].as_bool() == Some(true) { "contact" } else { "no contact" },
                            h["overlap_px"]
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            })
            .unwrap_or_default(),
        StageId::Pairs => v["hands"]
            .as_array()
            .map(|hs| {
                hs.iter()
                    .map(|h| {
                        format!(
                            "{}: {} pairs{}",
                            h["side"].as_str().unwrap_or("?"),
                            h["num_pairs"],
                            if h["nearest_surface"].as_bool() == Some(true) {
                                " (nearest surface)"
                            } else {
                                ""
                            }
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("; ")
            })
            .unwrap_or_default(),
        StageId::Seat => format!(
            "N = {:.4} (c = {:.3}, second pass: {}), max penetration {:.1} mm",
            f("n"),
            f("c"),
            v["second_pass"],
            f("max_penetration_mm")
        ),
        StageId::Refine => format!(
            "loss {:.3e} → {:.3e} in {} iterations, s_o = {:.4}",
            v["fine"]["start"]["total"].as_f64().unwrap_or(f64::NAN),
            v["fine"]["best"]["total"].as_f64().unwrap_or(f64::NAN),
            v["iterations"],
            f("object_scale")
        ),
        StageId::Metrics => {
            let a = &v["after"];
            let b = &v["before"];
            let g = |x: &serde_json::Value, k: &str| x[k].as_f64().unwrap_or(f64::NAN);
            let mut s = format!(
                "IV {:.2} → {:.2} cm³, PD {:.2} → {:.2} mm, CPP {:.1} → {:.1} %, 2D IoU {:.3}",
                g(b, "iv_cm3"),
                g(a, "iv_cm3"),
                g(b, "pd_mean_mm"),
                g(a, "pd_mean_mm"),
                g(b, "cpp_percent"),
                g(a, "cpp_percent"),
                f("visible_iou")
            );
            if let Some(m) = v["body_mpjpe_mm"].as_f64() {
                s += &format!(", body MPJPE {m:.1} mm");
            }
            if let Some(o) = v.get("object").filter(|o| o.is_object()) {
                s += &format!(", object sF raw {:.3} / norm {:.3}", g(o, "sf_raw"), g(o, "sf_norm"));
            }
            s
        }
    }
}
