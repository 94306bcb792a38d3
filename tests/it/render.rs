//! The offscreen renderer on a real adapter (lavapipe on machines without a GPU): golden image
//! of a lit hand, plus checks that fail independently of any golden (projection convention,
//! row padding, background, coverage).

use std::sync::OnceLock;
use std::time::Instant;

use glam::{Affine3A, Vec3};
use grasphoi::geometry::{LoadOptions, TriMesh, load_mesh};
use grasphoi::render::{
    Camera, CpuMesh, DEFAULT_CLEAR_COLOUR, GpuMesh, Lighting, MeshDraw, OffscreenTarget, Orbit,
    RenderContext, RenderError, Rgba8, render_mesh_to_image,
};
use image::RgbaImage;

use crate::snapshot::{Tolerance, assert_image_matches};

const NO_ADAPTER_HELP: &str = "no wgpu adapter: these tests need a GPU or Mesa's lavapipe CPU driver; \
     install it with `apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1` (lavapipe)";

const SKIN: Rgba8 = [224, 172, 150, 255];

/// One device for all render tests in this binary.
fn ctx() -> &'static RenderContext {
    static CTX: OnceLock<RenderContext> = OnceLock::new();
    CTX.get_or_init(|| RenderContext::new_headless().expect(NO_ADAPTER_HELP))
}

fn asset(relative: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets").join(relative)
}

/// Pixels that differ from the background colour.
fn covered_pixels(image: &RgbaImage) -> impl Iterator<Item = (u32, u32)> + '_ {
    image.enumerate_pixels().filter(|(_, _, p)| p.0 != DEFAULT_CLEAR_COLOUR).map(|(x, y, _)| (x, y))
}

/// Mean pixel centre of the covered pixels, `None` if nothing was drawn.
fn covered_centroid(image: &RgbaImage) -> Option<(f32, f32)> {
    let (mut n, mut sx, mut sy) = (0u32, 0f64, 0f64);
    for (x, y) in covered_pixels(image) {
        n += 1;
        sx += f64::from(x) + 0.5;
        sy += f64::from(y) + 0.5;
    }
    (n > 0).then(|| ((sx / f64::from(n)) as f32, (sy / f64::from(n)) as f32))
}

#[test]
fn headless_context_finds_an_adapter() {
    let start = Instant::now();
    let ctx = RenderContext::new_headless().expect(NO_ADAPTER_HELP);
    eprintln!("adapter: {} (device init {:.0?})", ctx.adapter_summary(), start.elapsed());
    assert!(!ctx.adapter_info().name.is_empty(), "the adapter has no name");
}

#[test]
fn hand_lit_matches_golden() {
    let hand = load_mesh(asset("makehuman_cc0/makehuman_hand_right.glb"), LoadOptions::default())
        .expect("load hand");
    let (width, height) = (240, 180);
    // Fingers hang along −y in the asset; this yaw looks at the back of the hand.
    let orbit = Orbit { yaw: 1.6, ..Orbit::default() };
    let camera = Camera::framing_aabb(&hand.aabb().expect("hand has vertices"), width, height, &orbit);
    let ctx = ctx();
    let start = Instant::now();
    ctx.offscreen_mesh_renderer();
    let pipeline_time = start.elapsed();
    let start = Instant::now();
    let image = render_mesh_to_image(ctx, &hand, SKIN, &camera).expect("render the hand");
    eprintln!(
        "hand: {} triangles, {width}x{height}, pipeline {pipeline_time:.0?} (0 if built already), \
         upload + render + readback {:.0?} on {}",
        hand.num_triangles(),
        start.elapsed(),
        ctx.adapter_summary()
    );

    // Checks that hold whatever the golden says.
    assert_eq!(image.dimensions(), (width, height));
    for (x, y) in [(0, 0), (width - 1, 0), (0, height - 1), (width - 1, height - 1)] {
        assert_eq!(image.get_pixel(x, y).0, DEFAULT_CLEAR_COLOUR, "corner ({x}, {y}) is not background");
    }
    let coverage = covered_pixels(&image).count() as f64 / f64::from(width * height);
    assert!((0.08..0.7).contains(&coverage), "the hand covers {:.1} % of the image", 100.0 * coverage);
    // The box centre projects to the image centre; a 3×3 block there hits the palm.
    let lit = (-1..=1)
        .flat_map(|dy| (-1..=1).map(move |dx| (dx, dy)))
        .map(|(dx, dy)| {
            *image.get_pixel((width / 2).saturating_add_signed(dx), (height / 2).saturating_add_signed(dy))
        })
        .filter(|p| p.0 != DEFAULT_CLEAR_COLOUR)
        .max_by_key(|p| p.0[0]);
    let lit = lit.expect("the centre of the image shows the hand, not background");
    // Ambient alone gives 0.2 × albedo; direct light must add visibly to it.
    assert!(f32::from(lit.0[0]) > 0.4 * f32::from(SKIN[0]), "the centre is too dark to be lit: {:?}", lit.0);

    assert_image_matches("render_hand_lit", &image, &Tolerance::RENDER_3D);
}

/// A camera at the world origin looking along +z (OpenCV), off-centre principal point.
fn test_camera(width: u32, height: u32) -> Camera {
    Camera {
        fx: 150.0,
        fy: 140.0,
        cx: 70.0,
        cy: 65.0,
        width,
        height,
        near: 0.1,
        far: 10.0,
        camera_from_world: Affine3A::IDENTITY,
    }
}

fn render_meshes(camera: &Camera, meshes: &[TriMesh]) -> RgbaImage {
    let ctx = ctx();
    let gpu: Vec<GpuMesh> = meshes
        .iter()
        .map(|m| GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(m, SKIN)).expect("upload"))
        .collect();
    let draws: Vec<MeshDraw<'_>> = gpu.iter().map(MeshDraw::new).collect();
    let target =
        OffscreenTarget::new(ctx, camera.width, camera.height, DEFAULT_CLEAR_COLOUR).expect("target");
    target.render(ctx, ctx.offscreen_mesh_renderer(), camera, &Lighting::default(), &draws).expect("render");
    target.read_rgba(ctx).expect("readback")
}

#[test]
fn camera_space_left_and_down_appear_left_and_low_in_the_image() {
    let camera = test_camera(160, 120);
    let (mid_x, mid_y) = (0.5 * camera.width as f32, 0.5 * camera.height as f32);
    let left = Vec3::new(-0.15, 0.0, 1.0);
    let down = Vec3::new(0.0, 0.12, 1.0);
    for (name, centre) in [("left (−x)", left), ("down (+y)", down)] {
        let image = render_meshes(&camera, &[TriMesh::icosphere(centre, 0.04, 3)]);
        let (x, y) = covered_centroid(&image).unwrap_or_else(|| panic!("the {name} sphere is not visible"));
        // The conventions spelled out: −x is drawn in the left half, +y in the lower half.
        if centre == left {
            assert!(x < mid_x && (y - mid_y).abs() < 0.2 * mid_y, "{name} sphere drawn at ({x}, {y})");
        } else {
            assert!(y > mid_y && (x - mid_x).abs() < 0.2 * mid_x, "{name} sphere drawn at ({x}, {y})");
        }
        // And exactly where the pinhole model puts it, (fx·x/z + cx, fy·y/z + cy): a small sphere's
        // image is centred on its centre's projection to well under a pixel here.
        let expected = camera.pixel_from_camera(centre).expect("in front");
        assert!(
            (x - expected.x).abs() < 1.0 && (y - expected.y).abs() < 1.0,
            "{name}: sphere drawn at ({x}, {y}), the pinhole model says {expected}"
        );
    }
}

#[test]
fn nearer_mesh_hides_farther_one() {
    // A small near slab drawn before a large far one: only depth testing keeps it visible.
    let ctx = ctx();
    let camera = test_camera(160, 120);
    let slab = |half: f32, z: f32, colour: Rgba8| {
        let mesh = TriMesh::cuboid(Vec3::new(-half, -half, z), Vec3::new(half, half, z + 0.01));
        GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(&mesh, colour)).expect("upload")
    };
    let near_green = slab(0.05, 0.8, [40, 200, 40, 255]);
    let far_red = slab(0.5, 1.5, [200, 40, 40, 255]);
    let target = OffscreenTarget::new(ctx, camera.width, camera.height, DEFAULT_CLEAR_COLOUR).unwrap();
    let draws = [MeshDraw::new(&near_green), MeshDraw::new(&far_red)];
    target.render(ctx, ctx.offscreen_mesh_renderer(), &camera, &Lighting::default(), &draws).unwrap();
    let image = target.read_rgba(ctx).unwrap();
    let on_axis = camera.pixel_from_camera(Vec3::Z).unwrap();
    let p = image.get_pixel(on_axis.x as u32, on_axis.y as u32).0;
    assert!(p[1] > 2 * p[0], "the far red slab covers the near green one: {p:?}");
    let beside = camera.pixel_from_camera(Vec3::new(0.3, 0.3, 1.5)).unwrap();
    let p = image.get_pixel(beside.x as u32, beside.y as u32).0;
    assert!(p[0] > 2 * p[1], "the far red slab is missing around the near one: {p:?}");
}

#[test]
fn readback_removes_row_padding() {
    // 37 px × 4 bytes = 148 bytes per row, padded to 256 for the copy.
    let (width, height) = (37, 23);
    let mut camera = test_camera(width, height);
    (camera.fx, camera.fy, camera.cx, camera.cy) = (40.0, 40.0, 18.5, 11.5);
    // A wall covering camera-space x > 0: columns right of cx are mesh, left are background.
    let wall = TriMesh::cuboid(Vec3::new(0.0, -5.0, 1.0), Vec3::new(5.0, 5.0, 1.1));
    let image = render_meshes(&camera, &[wall]);
    assert_eq!(image.dimensions(), (width, height));
    for y in 0..height {
        assert_eq!(image.get_pixel(5, y).0, DEFAULT_CLEAR_COLOUR, "row {y}: left is not background");
        assert_ne!(image.get_pixel(30, y).0, DEFAULT_CLEAR_COLOUR, "row {y}: right is background");
    }
    let empty = render_meshes(&camera, &[]);
    assert!(empty.pixels().all(|p| p.0 == DEFAULT_CLEAR_COLOUR), "an empty frame is not all background");
}

#[test]
fn clip_from_camera_follows_the_documented_formulas() {
    let camera = test_camera(160, 120);
    let clip_from_camera = camera.clip_from_camera();
    let ndc = |p: Vec3| clip_from_camera.project_point3(p);
    let close = |a: Vec3, b: Vec3| (a - b).abs().max_element() < 1e-5;
    // The camera-space point seen at pixel (u, v) with depth z.
    let at_pixel = |u: f32, v: f32, z: f32| {
        Vec3::new((u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z)
    };
    assert!(close(ndc(at_pixel(0.0, 0.0, camera.near)), Vec3::new(-1.0, 1.0, 0.0)), "top-left at near");
    assert!(close(ndc(at_pixel(160.0, 120.0, camera.far)), Vec3::new(1.0, -1.0, 1.0)), "bottom-right at far");
    let mid = ndc(at_pixel(40.0, 90.0, 2.0));
    assert!(close(
        mid.truncate().extend(0.0),
        Vec3::new(2.0 * 40.0 / 160.0 - 1.0, 1.0 - 2.0 * 90.0 / 120.0, 0.0)
    ));
}

#[test]
fn framed_box_is_entirely_in_view() {
    let hand = load_mesh(asset("makehuman_cc0/makehuman_hand_right.glb"), LoadOptions::default())
        .expect("load hand");
    let aabb = hand.aabb().unwrap();
    for orbit in [
        Orbit::default(),
        Orbit { yaw: 2.5, pitch: -0.8, ..Orbit::default() },
        Orbit { up: Vec3::Z, pitch: 1.5, ..Orbit::default() },
    ] {
        let camera = Camera::framing_aabb(&aabb, 200, 100, &orbit);
        camera.validate().unwrap();
        for i in 0..8 {
            let corner =
                Vec3::select(glam::BVec3::new(i & 1 != 0, i & 2 != 0, i & 4 != 0), aabb.max, aabb.min);
            let p_in_camera = camera.camera_from_world.transform_point3(corner);
            assert!(
                camera.near < p_in_camera.z && p_in_camera.z < camera.far,
                "{orbit:?}: corner {i} outside the depth range"
            );
            let px = camera.pixel_from_camera(p_in_camera).unwrap();
            assert!(
                (0.0..200.0).contains(&px.x) && (0.0..100.0).contains(&px.y),
                "{orbit:?}: corner {i} at {px}"
            );
        }
        // The world up direction points up (camera −y) in the image.
        let up_in_camera = camera.camera_from_world.transform_vector3(orbit.up);
        assert!(up_in_camera.y < 0.0 || orbit.pitch.abs() > 1.4, "{orbit:?}: up is drawn downwards");
    }
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let ctx = ctx();
    let tri = TriMesh::new(vec![Vec3::ZERO, Vec3::X, Vec3::Y], vec![[0, 1, 3]]);
    let result = GpuMesh::new(ctx.device(), &CpuMesh::from_tri_mesh(&tri, SKIN));
    assert!(matches!(result, Err(RenderError::IndexOutOfBounds { index: 3, .. })), "{result:?}");
    let empty = GpuMesh::new(ctx.device(), &CpuMesh::default());
    assert!(matches!(empty, Err(RenderError::EmptyMesh)), "{empty:?}");

    let target = OffscreenTarget::new(ctx, 32, 32, DEFAULT_CLEAR_COLOUR).unwrap();
    let camera = test_camera(64, 32);
    let mismatch = target.render(ctx, ctx.offscreen_mesh_renderer(), &camera, &Lighting::default(), &[]);
    assert!(matches!(mismatch, Err(RenderError::CameraTargetMismatch { .. })), "{mismatch:?}");
    let bad_camera = Camera { near: 0.0, ..test_camera(32, 32) };
    let invalid = target.render(ctx, ctx.offscreen_mesh_renderer(), &bad_camera, &Lighting::default(), &[]);
    assert!(matches!(invalid, Err(RenderError::InvalidCamera { .. })), "{invalid:?}");
    assert!(matches!(
        OffscreenTarget::new(ctx, 0, 8, DEFAULT_CLEAR_COLOUR),
        Err(RenderError::InvalidTargetSize { .. })
    ));
}
