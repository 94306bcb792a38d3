//! `grasphoi metrics HAND_MESH OBJECT_MESH [--offset X Y Z] [--json] [--png OUT [--force]]`.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use glam::Vec3;

use crate::geometry::{LoadOptions, TriMesh, load_mesh_with_warnings};
use crate::metrics::extent::unit_warning_message;
use crate::metrics::{hand_object_report, unit_warning};
use crate::render::{Camera, CpuMesh, GpuMesh, Lighting, MeshDraw, OffscreenTarget, Orbit, RenderContext};
use crate::viz::signed_distance_colour;

/// The largest `--offset` component (metres): a kilometre is beyond any grasp, and keeps the
/// moved object well inside the metrics' coordinate range.
pub const MAX_OFFSET_M: f32 = 1e3;

/// Where and how to render the picture of a pair.
pub struct PngRequest {
    pub path: PathBuf,
    pub yaw_deg: f32,
    pub pitch_deg: f32,
    /// Overwrite `path` if it exists.
    pub force: bool,
}

pub fn run(
    hand_path: &Path,
    object_path: &Path,
    offset: Vec3,
    json: bool,
    png: Option<&PngRequest>,
) -> anyhow::Result<()> {
    if !(offset.is_finite() && offset.abs().max_element() <= MAX_OFFSET_M) {
        anyhow::bail!(
            "--offset must be three finite numbers within ±{MAX_OFFSET_M} m, got {} {} {}",
            offset.x,
            offset.y,
            offset.z
        );
    }
    // The output is checked before anything is measured or rendered.
    if let Some(req) = png {
        super::refuse_input(&req.path, &[hand_path.to_owned(), object_path.to_owned()])?;
        if req.path.exists() && !req.force {
            anyhow::bail!(
                "{} exists: pass --force to overwrite it, or choose another --png",
                req.path.display()
            );
        }
    }
    let (hand, hand_warnings) = load_mesh_with_warnings(hand_path, LoadOptions::default())?;
    let (object, object_warnings) = load_mesh_with_warnings(object_path, LoadOptions::default())?;
    for warning in hand_warnings.iter().chain(&object_warnings) {
        eprintln!("warning: {warning}");
    }
    // The unit check is on the meshes as read, before the offset moves the object.
    for (path, mesh) in [(hand_path, &hand), (object_path, &object)] {
        if let Some(extent) = unit_warning(mesh) {
            eprintln!("{}", unit_warning_message(&path.display().to_string(), extent));
        }
    }
    let object = object.translated(offset);
    let report = hand_object_report(&hand, &object).with_context(|| {
        format!("cannot measure {} against {}", hand_path.display(), object_path.display())
    })?;
    if let Some(req) = png {
        let colours = report.contact_detail.signed_distances_mm.iter().map(|&d| signed_distance_colour(d));
        render_pair_png(&hand, colours.collect(), &object, req)
            .with_context(|| format!("cannot render {}", req.path.display()))?;
    }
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

/// Two views side by side from the same camera: the hand alone in its heat-map colours, and the
/// hand with the object. Written atomically (temporary file, then rename).
fn render_pair_png(
    hand: &TriMesh,
    hand_colours: Vec<[u8; 4]>,
    object: &TriMesh,
    req: &PngRequest,
) -> anyhow::Result<()> {
    const OBJECT_COLOUR: [u8; 4] = [196, 180, 120, 255];
    let (width, height) = (480, 360);
    let ctx = RenderContext::new_headless()?;
    let bounds = match (hand.aabb(), object.aabb()) {
        (Some(a), Some(b)) => a.union(&b),
        _ => anyhow::bail!("nothing to render"),
    };
    let orbit =
        Orbit { yaw: req.yaw_deg.to_radians(), pitch: req.pitch_deg.to_radians(), ..Orbit::default() };
    let camera = Camera::framing_aabb(&bounds, width, height, &orbit);
    let hand_gpu = GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh_with_colours(hand, hand_colours))?;
    let object_gpu = GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(object, OBJECT_COLOUR))?;
    let target = OffscreenTarget::new(&ctx, width, height, crate::render::DEFAULT_CLEAR_COLOUR)?;
    let mut out = image::RgbaImage::new(2 * width, height);
    for (panel, draws) in
        [vec![MeshDraw::new(&hand_gpu)], vec![MeshDraw::new(&hand_gpu), MeshDraw::new(&object_gpu)]]
            .into_iter()
            .enumerate()
    {
        target.render(&ctx, ctx.offscreen_mesh_renderer(), &camera, &Lighting::default(), &draws)?;
        let img = target.read_rgba(&ctx)?;
        image::imageops::replace(&mut out, &img, i64::from(width) * panel as i64, 0);
    }
    let mut png = Vec::new();
    out.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    crate::geometry::save::write_atomic(&req.path, &png)?;
    Ok(())
}
