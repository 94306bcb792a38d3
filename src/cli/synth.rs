//! `grasphoi synth --out DIR [--object NAME|PATH] [--seed N] [--hands …] [--noise …]`.

use std::path::Path;
use std::time::Instant;

use crate::body::BodyModel;
use crate::synth::scene::{SynthOptions, generate};
use crate::synth::write::write_bundle;

pub fn run(out: &Path, options: &SynthOptions, json: bool) -> anyhow::Result<()> {
    let start = Instant::now();
    let model = BodyModel::builtin_makehuman()?;
    let scene = generate(&model, options)?;
    write_bundle(&scene, &model, out)?;
    let elapsed = start.elapsed();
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
            "seed": options.seed,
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
    println!(
        "wrote {} ({} held by the {} hand(s), seed {}, noise {:?}) in {:.2} s",
        out.display(),
        scene.object_name,
        scene.hands.len(),
        options.seed,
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
