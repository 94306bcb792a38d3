//! `grasphoi rig-check`: which SMPL-H joints a rig's names give, under a preset, a user map or
//! detection (`body::name_map`).

use std::path::Path;

use anyhow::Context as _;

use crate::body::gltf_skin::check_rig_file;
use crate::body::name_map::{MapChoice, RigCheck};

/// Prints the check of `file` under `--map` (none: detect the preset).
pub fn run(file: &Path, map: Option<&str>, json: bool) -> anyhow::Result<()> {
    let choice = MapChoice::from_arg(map)?;
    let (rig, check) = check_rig_file(file, &choice)?;
    if json {
        let text = serde_json::to_string_pretty(&check).context("encoding the check")?;
        println!("{text}");
        return Ok(());
    }
    print!("{}", text_report(file, rig.skin_joints.len(), &check));
    Ok(())
}

/// The check as text.
pub fn text_report(file: &Path, skin_joints: usize, check: &RigCheck) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let how = if check.auto_detected { " (detected)" } else { "" };
    let _ = writeln!(s, "{}: {skin_joints} skin joints, map {}{how}", file.display(), check.map);
    let _ = writeln!(
        s,
        "SMPL-H joints: {} found, {} missing, {} ambiguous; fingertip nodes: {}",
        check.found.len(),
        check.missing.len(),
        check.ambiguous.len(),
        check.fingertips.len()
    );
    let hand = |ok: bool| if ok { "complete" } else { "incomplete" };
    let _ =
        writeln!(s, "hands: left {}, right {}", hand(check.hands_complete[0]), hand(check.hands_complete[1]));
    if !check.missing.is_empty() {
        let _ = writeln!(s, "missing: {}", check.missing.join(", "));
    }
    for (joint, names) in &check.ambiguous {
        let _ = writeln!(s, "ambiguous: {joint}: {}", names.join(", "));
    }
    if !check.unmapped.is_empty() {
        let _ = writeln!(
            s,
            "unmapped skin joints (kept at their animated rotation): {}",
            check.unmapped.join(", ")
        );
    }
    let verdict = if check.complete() {
        "the rig loads as a body"
    } else {
        "the rig does not load as a body: give --map FILE.json for the joints above"
    };
    let _ = writeln!(s, "{verdict}");
    s
}
