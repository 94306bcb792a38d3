//! `grasphoi fix`: refine the grasp of an animated character at chosen frames and write the
//! keys back (`pipeline::keyframe_fix`).

use std::path::Path;

use anyhow::{Context as _, bail};

use crate::body::MapChoice;
use crate::io::gltf_anim::{AnimatedScene, RigBinding};
use crate::pipeline::keyframe_fix::{FixOptions, FixReport, FrameChoice, HandChoice, fix_scene};

/// The name of the animation `--as-new-animation` adds.
pub const AS_NEW_ANIMATION_NAME: &str = "grasphoi fix";

/// The command's arguments.
#[derive(Debug)]
pub struct FixRequest<'a> {
    pub scene: &'a Path,
    pub out: &'a Path,
    pub frames: Option<&'a str>,
    pub keyframes: bool,
    pub hand: Option<&'a str>,
    pub prop: Option<&'a str>,
    pub map: Option<&'a str>,
    pub blend: u32,
    pub fps: f32,
    pub json: bool,
    pub seat: bool,
    pub force: bool,
    pub as_new_animation: bool,
}

pub fn run(r: &FixRequest<'_>) -> anyhow::Result<()> {
    let frames = match (r.frames, r.keyframes) {
        (Some(_), true) => bail!("give --frames or --keyframes, not both"),
        (None, false) => bail!("give the frames to fix: --frames 42, --frames 30..60 or --keyframes"),
        (None, true) => FrameChoice::Keyframes,
        (Some(f), false) => FrameChoice::parse(f)
            .with_context(|| format!("--frames {f:?}: expected a frame (42) or a range (30..60)"))?,
    };
    let hands = match r.hand {
        None => HandChoice::Near,
        Some("right") => HandChoice::Right,
        Some("left") => HandChoice::Left,
        Some("both") => HandChoice::Both,
        Some(other) => bail!("--hand {other:?}: expected right, left or both"),
    };
    if !(r.fps.is_finite() && r.fps > 0.0) {
        bail!("--fps {}: expected a positive number", r.fps);
    }
    if crate::io::results::same_file_as(r.out, &[r.scene.to_owned()]).is_some() {
        bail!("{} is the input: choose another output; nothing is written over an input", r.out.display());
    }
    if r.out.exists() && !r.force {
        bail!("{} exists: give --force to replace it", r.out.display());
    }
    let choice = MapChoice::from_arg(r.map)?;
    let scene = AnimatedScene::load(r.scene, None)?;
    let rig = RigBinding::new(&scene, &choice)?;
    let options = FixOptions {
        frames,
        hands,
        prop: r.prop.map(str::to_owned),
        blend: r.blend,
        fps: r.fps,
        new_animation: r.as_new_animation.then(|| AS_NEW_ANIMATION_NAME.to_owned()),
        seat: r.seat,
        ..Default::default()
    };
    let (glb, report) = fix_scene(&scene, &rig, &options)?;
    crate::geometry::save::write_atomic(r.out, &glb)
        .with_context(|| format!("cannot write {}", r.out.display()))?;
    if r.json {
        println!("{}", serde_json::to_string_pretty(&report).context("encoding the report")?);
    } else {
        print!("{}", text_report(&report, r.out));
    }
    Ok(())
}

/// Per frame and hand: CPP, PD, IV before → after.
pub fn text_report(report: &FixReport, out: &Path) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "prop {:?}, map {}, animation {:?}", report.prop, report.map, report.animation);
    for f in &report.frames {
        if f.hands.is_empty() {
            let _ = writeln!(s, "frame {}: no hand near the prop, unchanged", f.frame);
        }
        if let Some(seat) = &f.seat {
            let _ = writeln!(
                s,
                "frame {} seat: {} (deepest hand vertex {:.2} → {:.2} mm)",
                f.frame,
                seat.describe(),
                seat.max_penetration_mm_before,
                seat.max_penetration_mm
            );
        }
        for h in &f.hands {
            let _ = writeln!(s, "frame {} {} hand: {}", f.frame, h.side.name(), h.before_after(false));
        }
    }
    if report.translation_keys_written > 0 {
        let _ = writeln!(s, "{} translation keys of the prop written", report.translation_keys_written);
    }
    let _ = writeln!(s, "{} rotation keys written to {}", report.keys_written, out.display());
    s
}
