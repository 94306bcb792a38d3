//! `grasphoi render BUNDLE --stage STAGE --view image|orbit [--out PNG] [--layers …] [--size WxH]`.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::geometry::save::write_atomic;
use crate::io::SceneBundle;
use crate::pipeline::run::{load_body_model, run_pipeline};
use crate::pipeline::{PipelineConfig, Progress, StageId};
use crate::render::{RenderContext, render_scene_to_image};
use crate::scene_view::{
    Layers, ViewKind, default_orbit, penetration_heat, scene_draw, stage_state, view_camera_focused,
};

/// Size of the orbit view when `--size` is not given.
const ORBIT_DEFAULT_SIZE: (u32, u32) = (800, 600);

/// What `grasphoi render` was asked for, as typed.
#[derive(Debug)]
pub struct RenderRequest<'a> {
    pub bundle: &'a Path,
    pub stage: &'a str,
    pub view: &'a str,
    pub out: Option<&'a Path>,
    pub layers: Option<&'a str>,
    pub size: Option<&'a str>,
    pub yaw_deg: Option<f32>,
    pub pitch_deg: Option<f32>,
    pub focus_hands: bool,
    pub force: bool,
}

/// `--layers`: a comma-separated list. Plain names give exactly the layers drawn; names that all
/// start with `+` or `-` switch layers of the default set on or off.
pub fn parse_layers(text: &str) -> anyhow::Result<Layers> {
    let items: Vec<&str> = text.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
    let relative = items.iter().filter(|s| s.starts_with(['+', '-'])).count();
    if relative != 0 && relative != items.len() {
        anyhow::bail!(
            "--layers {text:?}: either list the layers to draw, or change the defaults with +name/-name, not both"
        );
    }
    let mut layers = if relative > 0 { Layers::default() } else { Layers::none() };
    for item in items {
        let (on, name) = match item.as_bytes()[0] {
            b'+' => (true, &item[1..]),
            b'-' => (false, &item[1..]),
            _ => (true, item),
        };
        let slot = layers.get_mut(name).ok_or_else(|| {
            anyhow::anyhow!("unknown layer {name:?} in --layers: one of {}", Layers::NAMES.join(", "))
        })?;
        *slot = on;
    }
    Ok(layers)
}

/// `--size WxH`.
pub fn parse_size(text: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("--size {text:?}: expected WIDTHxHEIGHT in pixels, e.g. 320x240");
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?);
    if w == 0 || h == 0 || w > 8192 || h > 8192 {
        anyhow::bail!("--size {text:?}: each side must be 1 to 8192 pixels");
    }
    Ok((w, h))
}

pub fn run(req: &RenderRequest<'_>) -> anyhow::Result<()> {
    // Everything the user typed is checked before the pipeline runs.
    let stage = StageId::from_name(req.stage).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown stage {:?}: one of {}",
            req.stage,
            StageId::ALL.map(StageId::name).join(", ")
        )
    })?;
    let mut view = match req.view {
        "image" => ViewKind::Image,
        "orbit" => ViewKind::Orbit(default_orbit()),
        other => anyhow::bail!("unknown view {other:?}: one of image, orbit"),
    };
    if let ViewKind::Orbit(orbit) = &mut view {
        if let Some(yaw) = req.yaw_deg {
            orbit.yaw = std::f32::consts::PI - yaw.to_radians();
        }
        if let Some(pitch) = req.pitch_deg {
            orbit.pitch = pitch.to_radians();
        }
    }
    let layers = req.layers.map_or(Ok(Layers::default()), parse_layers)?;
    let size = req.size.map(parse_size).transpose()?;
    let out: PathBuf = req.out.map_or_else(
        || {
            let root =
                if req.bundle.is_file() { req.bundle.parent().unwrap_or(Path::new(".")) } else { req.bundle };
            root.join("results").join(format!("render_{}_{}.png", stage.name(), req.view))
        },
        Path::to_owned,
    );
    if out.exists() && !req.force {
        anyhow::bail!("{} exists: pass --force to overwrite it, or choose another --out", out.display());
    }

    let bundle = SceneBundle::load(req.bundle)?;
    // Never over a file of the bundle, --force or not.
    super::refuse_input(&out, &super::bundle_inputs(req.bundle, &bundle))?;
    let config = PipelineConfig::from_overrides(bundle.manifest.config.as_ref())
        .with_context(|| format!("in {}", bundle.root.join("scene.json").display()))?;
    let model = load_body_model(&bundle)?;
    let start = std::time::Instant::now();
    let last = stage.index() + 1;
    let run = run_pipeline(&bundle, &model, &config, stage, |p| match p {
        Progress::Started(s) => {
            eprint!("[{}/{last}] {s}… ", s.index() + 1);
            std::io::stderr().flush().ok();
        }
        Progress::Finished(r) => eprintln!("{:.2} s", r.seconds),
        Progress::Step { .. } => {}
    })?;
    eprintln!("pipeline done in {:.2} s", start.elapsed().as_secs_f64());

    let start = std::time::Instant::now();
    let state = stage_state(&bundle, &model, &run, stage);
    let heat = layers.heatmap.then(|| penetration_heat(&state));
    let (width, height) = size.unwrap_or(match view {
        ViewKind::Image => bundle.image.dimensions(),
        ViewKind::Orbit(_) => ORBIT_DEFAULT_SIZE,
    });
    let camera = view_camera_focused(&bundle, &state, &view, req.focus_hands, width, height);
    let draw = scene_draw(&bundle, &run, &state, &layers, &view, heat.as_ref(), None);
    let scene_seconds = start.elapsed().as_secs_f64();

    let start = std::time::Instant::now();
    let ctx =
        RenderContext::new_headless().context("cannot render: no GPU adapter (a GPU or Mesa's lavapipe)")?;
    let image = render_scene_to_image(&ctx, &camera, &draw).context("cannot render the scene")?;
    let mut png = Vec::new();
    image
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("cannot encode the PNG")?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    write_atomic(&out, &png).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!(
        "scene {:.0} ms, render {:.0} ms ({})",
        1e3 * scene_seconds,
        1e3 * start.elapsed().as_secs_f64(),
        ctx.adapter_summary()
    );
    let shown = if state.stage == stage { String::new() } else { format!(" (showing `{}`)", state.stage) };
    println!("wrote {} ({width}x{height}, {} view after `{stage}`{shown})", out.display(), req.view);
    Ok(())
}
