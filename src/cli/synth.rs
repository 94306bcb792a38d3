//! `grasphoi synth --out DIR [--object NAME|PATH] [--seed N] [--hands …] [--noise …]`.
//!
//! The output folder is checked before anything is computed. A scene is only written when the
//! pipeline accepts what was written: the bundle loads (`SceneBundle::load`, the rules `run`
//! starts with) and the placement stages, depth through silhouette — the ones that read what the
//! camera sees of the object — run on it. A placement that hides the object (two hands around a
//! domino can leave a handful of pixels, or none) is replaced by another seed-derived one
//! ([`retry_seed`]), up to [`MAX_PLACEMENTS`] in all, and then the command fails saying why.

use std::path::Path;
use std::time::Instant;

use crate::body::BodyModel;
use crate::io::SceneBundle;
use crate::pipeline::run::run_pipeline;
use crate::pipeline::{PipelineConfig, StageId};
use crate::synth::scene::{SynthError, SynthOptions, generate, retry_seed};
use crate::synth::write::{check_new_folder, write_bundle_checked};

/// Placements tried before giving up.
pub const MAX_PLACEMENTS: u32 = 8;

/// The stages a written scene must get through: every stage that reads the object's mask.
const CHECK_THROUGH: StageId = StageId::Silhouette;

pub fn run(out: &Path, options: &SynthOptions, json: bool) -> anyhow::Result<()> {
    let start = Instant::now();
    let model = BodyModel::builtin_makehuman()?;
    let (scene, rejected) = synthesize(out, options, &model, &mut |line| eprintln!("{line}"))?;
    let elapsed = start.elapsed();
    let seed = scene.options.seed;
    if json {
        let hands: Vec<_> = scene
            .hands
            .iter()
            .map(|h| {
                serde_json::json!({
                    "side": crate::synth::scene::hand_side(h.side),
                    "cpp_percent": h.contact.cpp_percent,
                    "pd_max_mm": h.contact.pd_max_mm,
                    "iv_cm3": h.iv_cm3,
                })
            })
            .collect();
        let v = serde_json::json!({
            "out": out.display().to_string(),
            "object": scene.object_name,
            "seed": seed,
            "requested_seed": options.seed,
            "placements_rejected": rejected.len(),
            "noise": options.noise,
            "object_mask_pixels": scene.object_mask.count(),
            "object_scale_factor": scene.object_scale_factor,
            "depth_bias": scene.depth_bias,
            "hands": hands,
            "seconds": elapsed.as_secs_f64(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let retried = if rejected.is_empty() {
        String::new()
    } else {
        format!(", after {} rejected placement(s) of seed {}", rejected.len(), options.seed)
    };
    println!(
        "wrote {} ({} held by the {} hand(s), seed {seed}{retried}, noise {:?}) in {:.2} s",
        out.display(),
        scene.object_name,
        scene.hands.len(),
        options.noise,
        elapsed.as_secs_f64()
    );
    println!(
        "object: {} visible pixels, mesh scale factor {:.3}, depth bias {:+.1} %",
        scene.object_mask.count(),
        scene.object_scale_factor,
        100.0 * scene.depth_bias
    );
    for h in &scene.hands {
        println!(
            "true grasp, {:?} hand: CPP {:.1} %, PD max {:.2} mm, IV {:.2} cm³",
            h.side, h.contact.cpp_percent, h.contact.pd_max_mm, h.iv_cm3
        );
    }
    Ok(())
}

/// A placement the pipeline rejected: its seed, its visible object pixels, why.
pub(super) type Rejected = (u64, usize, String);

/// Writes the scene of `options` at `out` (module docs: a placement the pipeline rejects is
/// replaced by the next seed's); returns it with the placements rejected before it (seed,
/// visible pixels, reason). `say` gets a line per rejection.
pub(super) fn synthesize(
    out: &Path,
    options: &SynthOptions,
    model: &BodyModel,
    say: &mut dyn FnMut(String),
) -> anyhow::Result<(crate::synth::scene::SynthScene, Vec<Rejected>)> {
    check_new_folder(out)?;
    let mut rejected: Vec<Rejected> = Vec::new();
    let mut accepted = None;
    let requested = options.seed;
    for attempt in 0..MAX_PLACEMENTS {
        let options = SynthOptions { seed: retry_seed(requested, attempt), ..options.clone() };
        let scene = generate(model, &options)?;
        match write_bundle_checked(&scene, model, out, |dir| pipeline_accepts(dir, model)) {
            Ok(()) => {
                accepted = Some(scene);
                break;
            }
            Err(SynthError::Rejected { reason, .. }) => {
                let next = retry_seed(requested, attempt + 1);
                if attempt + 1 < MAX_PLACEMENTS {
                    say(format!(
                        "seed {}: the pipeline rejects the scene ({} visible object pixels; {reason}): trying seed {next}",
                        options.seed,
                        scene.object_mask.count()
                    ));
                }
                rejected.push((options.seed, scene.object_mask.count(), reason));
            }
            Err(e) => return Err(e.into()),
        }
    }
    let Some(scene) = accepted else {
        let tried: Vec<String> =
            rejected.iter().map(|(seed, px, _)| format!("seed {seed}: {px} px")).collect();
        let last = rejected.last().map_or("", |(_, _, r)| r.as_str());
        anyhow::bail!(
            "no placement of {:?} held by {:?} hand(s) gives a scene the pipeline accepts ({}; the last: {last}): \
             try another --seed, other --hands or another --object; nothing was written to {}",
            options.object,
            options.hands,
            tried.join(", "),
            out.display()
        );
    };
    Ok((scene, rejected))
}

/// Whether `grasphoi run` would take the bundle written at `dir`: it loads, and the stages
/// through [`CHECK_THROUGH`] run on it with its configuration.
fn pipeline_accepts(dir: &Path, model: &BodyModel) -> Result<(), String> {
    let bundle = SceneBundle::load(dir).map_err(|e| e.to_string())?;
    let config =
        PipelineConfig::from_overrides(bundle.manifest.config.as_ref()).map_err(|e| e.to_string())?;
    run_pipeline(&bundle, model, &config, CHECK_THROUGH, |_| {}).map(|_| ()).map_err(|e| e.to_string())
}
