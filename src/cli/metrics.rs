//! `grasphoi metrics HAND_MESH OBJECT_MESH [--offset X Y Z] [--json]`.

use std::path::Path;

use anyhow::Context as _;
use glam::Vec3;

use crate::geometry::{LoadOptions, load_mesh};
use crate::metrics::hand_object_report;

pub fn run(hand_path: &Path, object_path: &Path, offset: Vec3, json: bool) -> anyhow::Result<()> {
    if !offset.is_finite() {
        anyhow::bail!("--offset must be three finite numbers (metres), got {offset}");
    }
    let hand = load_mesh(hand_path, LoadOptions::default())?;
    let object = load_mesh(object_path, LoadOptions::default())?.translated(offset);
    let report = hand_object_report(&hand, &object).with_context(|| {
        format!("cannot measure {} against {}", hand_path.display(), object_path.display())
    })?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let rows: [(&str, String, &str); 11] = [
        ("IV (5 mm grid, solid)", format!("{:.3}", report.iv_cm3), "cm³"),
        ("IV (obman shell)", format!("{:.3}", report.iv_obman_cm3), "cm³"),
        ("PD mean", format!("{:.3}", report.pd_mean_mm), "mm"),
        ("PD max", format!("{:.3}", report.pd_max_mm), "mm"),
        ("CPP", format!("{:.1}", report.cpp_percent), "%"),
        ("contact (≤ 5 mm)", if report.contact { "yes".into() } else { "no".into() }, ""),
        ("penetrating vertices", report.penetrating_vertices.to_string(), ""),
        ("Chamfer", format!("{:.3}", report.chamfer_mm), "mm"),
        ("F-score @ 5 mm", format!("{:.3}", report.fscore_5mm), ""),
        ("hand", format!("{} vertices, {} faces", report.hand_vertices, report.hand_faces), ""),
        ("object", format!("{} vertices, {} faces", report.object_vertices, report.object_faces), ""),
    ];
    println!("hand   {}\nobject {} (offset {} m)\n", hand_path.display(), object_path.display(), offset);
    for (name, value, unit) in rows {
        println!("{name:<22} {value:>12} {unit}");
    }
    Ok(())
}
