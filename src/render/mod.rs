//! The wgpu renderer: offscreen targets for the command line, the tests and the editor's views,
//! and meshes drawn into the editor window's own pass ([`CompositeRenderer`]).
//!
//! It knows meshes, photos, lines, points, cameras and lights as plain data and nothing of the
//! pipeline stages, the app or egui; callers turn their results into draws.
//!
//! Types, in the order data flows through them:
//! - [`RenderContext`] ([`context`]): the device and queue ([`RenderContext::new_headless`]
//!   prefers a CPU adapter, Mesa's lavapipe, so images match across machines) and the
//!   long-lived renderers for offscreen targets ([`RenderContext::offscreen_scene_renderer`]).
//! - [`CpuMesh`] → [`GpuMesh`] ([`gpu_mesh`]): positions, normals, [`Rgba8`] colours and
//!   triangles, checked and uploaded once.
//! - [`image::RgbImage`] → [`GpuImage`] ([`background`]): the input photo, uploaded once.
//! - [`Camera`] ([`camera`]): OpenCV intrinsics (fx, fy, cx, cy, image size, near/far) and
//!   `camera_from_world`. [`Camera::clip_from_camera`] is the only conversion to wgpu clip
//!   space; [`Camera::framing_aabb`] with an [`Orbit`] frames any mesh.
//! - What to draw, all plain data: [`MeshDraw`] and [`Lighting`] ([`draw`]); [`BackgroundDraw`]
//!   ([`background`]); [`LineDraw`] and [`PointDraw`] ([`overlay`]), world positions with
//!   pixel widths and radii, depth-tested or [`Occlusion::OnTop`]. [`SceneFrame`] ([`scene`])
//!   gathers one frame's worth.
//! - One renderer per kind, each built once per colour format with [`DEPTH_FORMAT`] depth, each
//!   split in two: `prepare` creates every buffer and bind group before a render pass, `paint`
//!   only records draws into one, so the same code serves an offscreen target and a pass inside
//!   an egui paint callback. Their pipelines are all built from one description
//!   (`pipeline_builder`), so each states only how it differs from the others.
//!   - [`BackgroundRenderer`] (`shaders/background.wgsl`): the photo stretched over the viewport,
//!     first, without depth. With the camera's image size equal to the photo's, photo pixel
//!     (u, v) is target pixel (u, v), so everything projected through the camera lines up with
//!     it pixel for pixel.
//!   - [`MeshRenderer`] (`shaders/mesh.wgsl`): lit, depth-tested triangles.
//!   - [`OverlayRenderer`] (`shaders/overlay.wgsl`): each segment or point is one instance that
//!     the vertex shader expands into a screen-aligned quad, sized in pixels of the camera's
//!     image; drawn after the meshes.
//!   - [`SceneRenderer`] ([`scene`]) holds all three and paints a [`PreparedScene`] in that
//!     order.
//! - [`OffscreenTarget`] ([`target`]): colour + depth textures; `render` (meshes) and
//!   `render_scene` clear, draw and submit, `encode_scene` records into a caller's encoder,
//!   `read_rgba` returns an [`image::RgbaImage`] through [`readback`].
//! - [`CompositeRenderer`] ([`composite`], `shaders/composite.wgsl`): meshes in egui's
//!   conventions ([`CompositeVertex`]) drawn into a window pass somebody else owns (the editor's
//!   egui pass, from paint callbacks: the views' images and the panels' fills) with a cheap
//!   fragment shader, giving egui's pixels.
//!
//! [`render_mesh_to_image`] strings all of it together for one mesh, [`render_scene_to_image`]
//! for a [`SceneDraw`] (the frame as CPU data: meshes, photo, lines, points).
//!
//! ```text
//! TriMesh ─► CpuMesh ─► GpuMesh ─► MeshDraw ──────┐
//! RgbImage (photo) ─► GpuImage ─► BackgroundDraw ─┤
//! LineDraw, PointDraw (world, px), Lighting ──────┴─► SceneFrame ─┐
//!                                              Camera ────────────┴─► SceneRenderer::prepare ─► PreparedScene
//! OffscreenTarget::render_scene: clear, then SceneRenderer::paint(PreparedScene):
//!     background (no depth) ─► meshes (depth-tested) ─► lines, points (depth-tested or on top)
//!     ─► read_rgba ─► RgbaImage
//! editor: OffscreenTarget::encode_scene (SceneRenderer::prepare + paint) when the view changed;
//!     egui paint callback ─► CompositeRenderer::paint_mesh: the target's texture on its image mesh
//! ```
//!
//! Colours: every colour, the photo's bytes included, is an 8-bit value that reaches a non-sRGB
//! target ([`OFFSCREEN_COLOUR_FORMAT`], and egui-wgpu's preferred window formats) unchanged; no
//! stage converts between sRGB and linear. A photo rendered alone reads back as itself.
//!
//! Files, each using (`use super::…`) only files on the lines above it, so their imports form no
//! circle (the test `render_files_use_only_the_files_above_them` below checks it):
//!
//! ```text
//! file              uses
//! formats           —
//! error             —
//! camera            error
//! gpu_mesh          error, formats
//! pipeline_builder  formats
//! draw              gpu_mesh
//! background        error, formats, pipeline_builder
//! mesh_renderer     camera, draw, error, gpu_mesh, pipeline_builder
//! overlay           camera, error, formats, pipeline_builder
//! composite         pipeline_builder
//! scene             background, camera, draw, error, formats, gpu_mesh, mesh_renderer, overlay
//! context           error, formats, mesh_renderer, scene
//! readback          context, error
//! target            camera, context, draw, error, formats, mesh_renderer, readback, scene
//! mod.rs            the files above: re-exports, render_mesh_to_image, render_scene_to_image
//! ```

pub mod background;
pub mod camera;
pub mod composite;
pub mod context;
pub mod draw;
pub mod error;
pub mod formats;
pub mod gpu_mesh;
pub mod mesh_renderer;
pub mod overlay;
mod pipeline_builder;
pub mod readback;
pub mod scene;
pub mod target;

pub use background::{BackgroundDraw, BackgroundRenderer, GpuImage, ImageFilter, PreparedBackground};
pub use camera::{Camera, Orbit, camera_from_world_looking_at};
pub use composite::{CompositeRenderer, CompositeVertex, PreparedMesh};
pub use context::RenderContext;
pub use draw::{Lighting, MeshDraw};
pub use error::RenderError;
pub use formats::{DEFAULT_CLEAR_COLOUR, DEPTH_FORMAT, IMAGE_FORMAT, OFFSCREEN_COLOUR_FORMAT, Rgba8};
pub use gpu_mesh::{CpuMesh, GpuMesh};
pub use mesh_renderer::{MeshRenderer, PreparedMeshes};
pub use overlay::{LineDraw, Occlusion, OverlayRenderer, PointDraw, PreparedOverlay};
pub use readback::read_rgba8_texture;
pub use scene::{PreparedScene, SceneDraw, SceneFrame, SceneMesh, SceneRenderer};
pub use target::OffscreenTarget;

use crate::geometry::TriMesh;

/// Renders `mesh` in one `colour`, at the world origin, seen by `camera`, with default lights,
/// on [`DEFAULT_CLEAR_COLOUR`], and reads the image back.
pub fn render_mesh_to_image(
    ctx: &RenderContext,
    mesh: &TriMesh,
    colour: Rgba8,
    camera: &Camera,
) -> Result<image::RgbaImage, RenderError> {
    let gpu_mesh = GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(mesh, colour))?;
    let target = OffscreenTarget::new(ctx, camera.width, camera.height, DEFAULT_CLEAR_COLOUR)?;
    target.render(
        ctx,
        ctx.offscreen_mesh_renderer(),
        camera,
        &Lighting::default(),
        &[MeshDraw::new(&gpu_mesh)],
    )?;
    target.read_rgba(ctx)
}

/// Uploads `scene`, renders it through `camera` into a target of the camera's image size and
/// reads the image back.
pub fn render_scene_to_image(
    ctx: &RenderContext,
    camera: &Camera,
    scene: &SceneDraw,
) -> Result<image::RgbaImage, RenderError> {
    camera.validate()?;
    let SceneDraw { background, meshes, lighting, lines, points, clear_colour } = scene;
    let device = ctx.device();
    let gpu_meshes = meshes
        .iter()
        .map(|m| Ok((GpuMesh::new(device, &m.mesh)?, m.world_from_object)))
        .collect::<Result<Vec<_>, RenderError>>()?;
    let mesh_draws: Vec<MeshDraw<'_>> = gpu_meshes
        .iter()
        .map(|(mesh, world_from_object)| MeshDraw { mesh, world_from_object: *world_from_object })
        .collect();
    let photo =
        background.as_ref().map(|image| GpuImage::from_rgb(device, ctx.queue(), image)).transpose()?;
    let frame = SceneFrame {
        background: photo.as_ref().map(BackgroundDraw::new),
        meshes: &mesh_draws,
        lighting: *lighting,
        lines,
        points,
    };
    let target = OffscreenTarget::new(ctx, camera.width, camera.height, *clear_colour)?;
    target.render_scene(ctx, ctx.offscreen_scene_renderer(), camera, &frame)?;
    target.read_rgba(ctx)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;
    use std::path::Path;

    /// The files of `render` in the order of the module doc: each may use only the ones before it.
    const FILE_ORDER: [&str; 15] = [
        "formats",
        "error",
        "camera",
        "gpu_mesh",
        "pipeline_builder",
        "draw",
        "background",
        "mesh_renderer",
        "overlay",
        "composite",
        "scene",
        "context",
        "readback",
        "target",
        "mod",
    ];

    /// The files of `render` that `source` reaches through `super::…` or `crate::render::…`
    /// paths, comments and its unit tests (where `super` is the file itself) left out. A path to
    /// an item of `mod.rs` (`super::Camera`, `super::*`) counts as a use of `mod`.
    fn used_files(source: &str) -> BTreeSet<&'static str> {
        let before_tests = source.split("#[cfg(test)]").next().unwrap_or_default();
        let code: String = before_tests
            .lines()
            .map(|line| line.split_once("//").map_or(line, |(code, _comment)| code))
            .collect::<Vec<_>>()
            .join(" ");
        let mut used = BTreeSet::new();
        for prefix in ["super::", "crate::render::"] {
            for (start, _) in code.match_indices(prefix) {
                let rest = &code[start + prefix.len()..];
                let names = match rest.strip_prefix('{') {
                    // `super::{a::X, b}`: the first segment of each top-level entry.
                    Some(group) => top_level_entries(group),
                    None => vec![rest],
                };
                for path in names {
                    let name: String =
                        path.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                    let file = FILE_ORDER.iter().find(|&&file| file == name && file != "mod");
                    used.insert(file.copied().unwrap_or("mod"));
                }
            }
        }
        used
    }

    /// The comma-separated entries of a `{…}` group up to its closing brace, nested groups kept
    /// whole.
    fn top_level_entries(group: &str) -> Vec<&str> {
        let (mut entries, mut depth, mut entry_start) = (Vec::new(), 0usize, 0);
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => {
                    entries.push(&group[entry_start..i]);
                    break;
                }
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    entries.push(&group[entry_start..i]);
                    entry_start = i + 1;
                }
                _ => {}
            }
        }
        entries.into_iter().filter(|entry| !entry.trim().is_empty()).collect()
    }

    #[test]
    fn render_files_use_only_the_files_above_them() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/render");
        let mut seen = Vec::new();
        for entry in std::fs::read_dir(&dir).expect("list src/render") {
            let path = entry.expect("read a src/render entry").path();
            let Some(name) = path.file_stem().and_then(|s| s.to_str()) else { continue };
            let position = FILE_ORDER
                .iter()
                .position(|&file| file == name)
                .unwrap_or_else(|| panic!("{name}.rs is not in FILE_ORDER (nor in the module doc's order)"));
            let source = std::fs::read_to_string(&path).expect("read a render file");
            for used in used_files(&source) {
                let used_position = FILE_ORDER.iter().position(|&file| file == used).expect("a known file");
                assert!(
                    used_position < position,
                    "{name}.rs uses {used}, which does not come before it in the module doc's order"
                );
            }
            seen.push(name.to_owned());
        }
        seen.sort();
        let mut expected: Vec<String> = FILE_ORDER.iter().map(|&file| file.to_owned()).collect();
        expected.sort();
        assert_eq!(seen, expected, "FILE_ORDER lists a file that does not exist");
    }

    #[test]
    fn paths_into_render_are_found() {
        let source = "//! [`super::camera::Camera`] in a comment\n\
                      use super::error::RenderError;\n\
                      use super::{draw::{Lighting, MeshDraw}, gpu_mesh::GpuMesh};\n\
                      fn f() { super::uniform_entry(); crate::render::scene::SceneDraw::default(); }\n\
                      #[cfg(test)]\nmod tests { use super::*; use super::target::OffscreenTarget; }";
        assert_eq!(used_files(source), BTreeSet::from(["draw", "error", "gpu_mesh", "mod", "scene"]));
    }
}
