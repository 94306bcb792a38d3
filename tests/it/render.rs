//! The offscreen renderer on a real adapter (lavapipe on machines without a GPU): golden images
//! of a lit hand and of a scene with photo, mesh, lines and points, plus checks that fail
//! independently of any golden (projection convention, row padding, background, coverage; the
//! photo's pixel-exact round trip, overlays registered on their projections to half a pixel,
//! pixel widths and radii, depth testing of overlays).

use std::sync::OnceLock;
use std::time::Instant;

use glam::{Affine3A, Vec2, Vec3};
use grasphoi::geometry::{LoadOptions, TriMesh, load_mesh};
use grasphoi::render::{
    BackgroundDraw, Camera, CpuMesh, DEFAULT_CLEAR_COLOUR, GpuImage, GpuMesh, ImageFilter, Lighting,
    LineDraw, MeshDraw, Occlusion, OffscreenTarget, Orbit, PointDraw, RenderContext, RenderError, Rgba8,
    SceneDraw, SceneFrame, SceneMesh, render_mesh_to_image, render_scene_to_image,
};
use image::{Rgb, RgbImage, RgbaImage};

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

// The scene renderer: the photo behind, meshes, lines and points, through one camera.

const MESH_GREY: Rgba8 = [150, 150, 150, 255];
const RED: Rgba8 = [250, 20, 20, 255];
const GREEN: Rgba8 = [20, 240, 40, 255];
const BLUE: Rgba8 = [30, 60, 250, 255];

/// A camera whose intrinsics are those of a `width × height` photo.
fn photo_camera(width: u32, height: u32) -> Camera {
    let f = 0.9 * width as f32;
    Camera {
        fx: f,
        fy: f,
        cx: 0.5 * width as f32,
        cy: 0.5 * height as f32,
        width,
        height,
        near: 0.1,
        far: 10.0,
        camera_from_world: Affine3A::IDENTITY,
    }
}

/// A deterministic photo in which every kind of misregistration shows: red grows to the right
/// and green downwards (a flip, a transposition or a wrong row stride), and blue is a one-pixel
/// checkerboard (a half-pixel offset blends neighbours 200 apart).
fn test_photo(width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        let checker = if (x + y) % 2 == 0 { 25 } else { 225 };
        Rgb([
            (x * 255 / (width - 1)) as u8,
            (y * 255 / (height - 1)) as u8,
            checker + ((x * 7 + y * 3) % 5) as u8,
        ])
    })
}

/// Largest per-channel difference between the photo and the rendered image, and where.
fn largest_difference(photo: &RgbImage, image: &RgbaImage) -> (u8, (u32, u32)) {
    let mut worst = (0, (0, 0));
    for (x, y, p) in photo.enumerate_pixels() {
        let q = image.get_pixel(x, y);
        let difference = (0..3).map(|c| p[c].abs_diff(q[c])).max().unwrap_or(0).max(255 - q[3]);
        if difference > worst.0 {
            worst = (difference, (x, y));
        }
    }
    worst
}

#[test]
fn background_photo_reads_back_unchanged() {
    // 64 × 4 = 256 bytes per row needs no copy padding; 67 × 41 needs it, and an odd size catches
    // half-pixel errors in the covering triangle.
    for (width, height) in [(64, 48), (67, 41)] {
        let photo = test_photo(width, height);
        let scene = SceneDraw { background: Some(photo.clone()), ..SceneDraw::default() };
        let image = render_scene_to_image(ctx(), &photo_camera(width, height), &scene).expect("render");
        assert_eq!(image.dimensions(), (width, height));
        let (difference, (x, y)) = largest_difference(&photo, &image);
        assert!(
            difference <= 2,
            "{width}x{height}: pixel ({x}, {y}) is {:?}, the photo has {:?}",
            image.get_pixel(x, y).0,
            photo.get_pixel(x, y).0
        );
    }
}

#[test]
fn background_is_stretched_over_a_scaled_camera() {
    // The photo's camera with every intrinsic doubled sees the photo at twice the size.
    let ctx = ctx();
    let photo = test_photo(32, 24);
    let small = photo_camera(32, 24);
    let camera = Camera {
        fx: 2.0 * small.fx,
        fy: 2.0 * small.fy,
        cx: 2.0 * small.cx,
        cy: 2.0 * small.cy,
        width: 64,
        height: 48,
        ..small
    };
    let gpu_photo = GpuImage::from_rgb(ctx.device(), ctx.queue(), &photo).expect("upload");
    assert_eq!((gpu_photo.width(), gpu_photo.height(), gpu_photo.source_size()), (32, 24, (32, 24)));
    let frame = SceneFrame {
        background: Some(BackgroundDraw {
            image: &gpu_photo,
            filter: ImageFilter::Nearest,
            window: BackgroundDraw::WHOLE,
        }),
        ..SceneFrame::default()
    };
    let target = OffscreenTarget::new(ctx, 64, 48, DEFAULT_CLEAR_COLOUR).unwrap();
    target.render_scene(ctx, ctx.offscreen_scene_renderer(), &camera, &frame).expect("render");
    let image = target.read_rgba(ctx).unwrap();
    for (x, y, p) in image.enumerate_pixels() {
        let expected = photo.get_pixel(x / 2, y / 2).0;
        let difference = (0..3).map(|c| expected[c].abs_diff(p[c])).max().unwrap();
        assert!(
            difference <= 2,
            "pixel ({x}, {y}) is {:?}, photo pixel ({}, {}) {expected:?}",
            p.0,
            x / 2,
            y / 2
        );
    }
}

#[test]
fn a_background_window_shows_that_part_of_the_photo_and_nothing_off_it() {
    // A zoomed view: the window starting at photo pixel (8, 6), 16 × 12 pixels, over a 32 × 24
    // target, so target pixel (x, y) shows photo pixel (8 + x / 2, 6 + y / 2); then a window
    // hanging off the photo's right edge, whose part beyond it keeps the clear colour.
    let ctx = ctx();
    let photo = test_photo(32, 24);
    let gpu_photo = GpuImage::from_rgb(ctx.device(), ctx.queue(), &photo).expect("upload");
    let camera = photo_camera(32, 24);
    let render = |window: [f32; 4]| {
        let frame = SceneFrame {
            background: Some(BackgroundDraw {
                filter: ImageFilter::Nearest,
                ..BackgroundDraw::window(&gpu_photo, window)
            }),
            ..SceneFrame::default()
        };
        let target = OffscreenTarget::new(ctx, 32, 24, DEFAULT_CLEAR_COLOUR).unwrap();
        target.render_scene(ctx, ctx.offscreen_scene_renderer(), &camera, &frame).expect("render");
        target.read_rgba(ctx).unwrap()
    };
    let zoomed = render([0.25, 0.25, 0.75, 0.75]);
    for (x, y, p) in zoomed.enumerate_pixels() {
        let expected = photo.get_pixel(8 + x / 2, 6 + y / 2).0;
        let difference = (0..3).map(|c| expected[c].abs_diff(p[c])).max().unwrap();
        assert!(difference <= 2, "pixel ({x}, {y}) is {:?}, want {expected:?}", p.0);
    }
    let off = render([0.5, 0.0, 1.5, 1.0]);
    let clear = render_scene(&camera, SceneDraw::default()).get_pixel(0, 0).0;
    for (x, y, p) in off.enumerate_pixels() {
        if x < 16 {
            let expected = photo.get_pixel(16 + x, y).0;
            let difference = (0..3).map(|c| expected[c].abs_diff(p[c])).max().unwrap();
            assert!(difference <= 2, "pixel ({x}, {y}) is {:?}, want {expected:?}", p.0);
        } else {
            assert_eq!(p.0, clear, "pixel ({x}, {y}) is off the photo");
        }
    }
}

/// Mean pixel centre of the pixels of exactly `colour`, and how many there are.
fn colour_centroid(image: &RgbaImage, colour: Rgba8) -> (Option<Vec2>, usize) {
    let centres: Vec<Vec2> = image
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 == colour)
        .map(|(x, y, _)| Vec2::new(x as f32 + 0.5, y as f32 + 0.5))
        .collect();
    let n = centres.len();
    ((n > 0).then(|| centres.iter().sum::<Vec2>() / n as f32), n)
}

fn render_scene(camera: &Camera, scene: SceneDraw) -> RgbaImage {
    render_scene_to_image(ctx(), camera, &scene).expect("render the scene")
}

#[test]
fn mesh_footprint_is_centred_on_its_projection() {
    let camera = test_camera(160, 120);
    for centre in [Vec3::new(0.06, -0.04, 1.0), Vec3::new(-0.11, 0.083, 1.3)] {
        let sphere = SceneMesh::from_tri_mesh(&TriMesh::icosphere(centre, 0.05, 4), MESH_GREY);
        let image = render_scene(&camera, SceneDraw { meshes: vec![sphere], ..SceneDraw::default() });
        let centroid = covered_centroid(&image).expect("the sphere is visible");
        let expected = camera.pixel_from_camera(centre).unwrap();
        let error = (Vec2::from(centroid) - expected).length();
        assert!(error < 0.5, "sphere at {centre}: footprint centred at {centroid:?}, projection {expected}");
    }
}

#[test]
fn points_are_discs_centred_on_their_projections() {
    let camera = test_camera(160, 120);
    // Sub-pixel projections in every quadrant, several radii and depths.
    let cases = [
        (Vec3::new(0.0, 0.0, 1.0), 3.0),
        (Vec3::new(0.1234, -0.0567, 1.1), 4.0),
        (Vec3::new(-0.2718, 0.1414, 1.7), 2.5),
        (Vec3::new(0.31, 0.27, 2.9), 6.0),
    ];
    for (position, radius_px) in cases {
        let point = PointDraw::new(position, RED, radius_px);
        let image = render_scene(&camera, SceneDraw { points: vec![point], ..SceneDraw::default() });
        let (centroid, count) = colour_centroid(&image, RED);
        let expected = camera.pixel_from_world(position).unwrap();
        let centroid = centroid.unwrap_or_else(|| panic!("the point at {position} is not drawn"));
        assert!(
            (centroid - expected).length() < 0.5,
            "point at {position}: disc centred at {centroid}, projection {expected}"
        );
        // Pixel centres within the radius: about π r².
        let area = std::f32::consts::PI * radius_px * radius_px;
        assert!(
            (count as f32 - area).abs() < 2.0 * std::f32::consts::PI * radius_px,
            "point at {position}: {count} pixels for radius {radius_px} (area {area:.1})"
        );
        // Everything else is background.
        assert_eq!(covered_pixels(&image).count(), count, "point at {position}: other pixels changed");
    }
}

/// For every column (`horizontal`) or row, the number of pixels of `colour` in it and their mean
/// pixel centre across the line.
fn line_profile(image: &RgbaImage, colour: Rgba8, horizontal: bool) -> Vec<(u32, f32)> {
    let (along, across) = if horizontal { image.dimensions() } else { (image.height(), image.width()) };
    (0..along)
        .map(|i| {
            let hits: Vec<f32> = (0..across)
                .filter(|&j| {
                    let (x, y) = if horizontal { (i, j) } else { (j, i) };
                    image.get_pixel(x, y).0 == colour
                })
                .map(|j| j as f32 + 0.5)
                .collect();
            let mean = if hits.is_empty() { f32::NAN } else { hits.iter().sum::<f32>() / hits.len() as f32 };
            (hits.len() as u32, mean)
        })
        .collect()
}

#[test]
fn lines_cover_their_projections_with_the_requested_width() {
    let camera = test_camera(160, 120);
    // (start, end, width): horizontal on a row boundary and between, vertical, at two depths.
    let cases = [
        (Vec3::new(-0.2, 0.05, 1.0), Vec3::new(0.25, 0.05, 1.0), 5.0),
        (Vec3::new(0.3, -0.0732, 1.2), Vec3::new(-0.25, -0.0732, 1.2), 3.0),
        (Vec3::new(0.0813, -0.2, 1.4), Vec3::new(0.0813, 0.3, 1.4), 4.0),
    ];
    for (start, end, width_px) in cases {
        let line = LineDraw::new(start, end, GREEN, width_px);
        let image = render_scene(&camera, SceneDraw { lines: vec![line], ..SceneDraw::default() });
        let (a, b) = (camera.pixel_from_world(start).unwrap(), camera.pixel_from_world(end).unwrap());
        let horizontal = (a.y - b.y).abs() < 1e-3;
        let (from, to, across) =
            if horizontal { (a.x.min(b.x), a.x.max(b.x), a.y) } else { (a.y.min(b.y), a.y.max(b.y), a.x) };
        let profile = line_profile(&image, GREEN, horizontal);
        for (i, &(count, mean)) in profile.iter().enumerate() {
            let centre = i as f32 + 0.5;
            let name = if horizontal { "column" } else { "row" };
            if centre < from - 1.0 || centre > to + 1.0 {
                assert_eq!(count, 0, "{start} → {end}: {name} {i} is beyond the ends but drawn");
            } else if centre > from + 1.0 && centre < to - 1.0 {
                assert!(
                    count.abs_diff(width_px as u32) <= 1,
                    "{start} → {end}: {name} {i} has {count} pixels, the width is {width_px}"
                );
                // A line centred on a pixel boundary with an odd width (or on a pixel centre with
                // an even one) has its edges on pixel centres; the rasteriser's top-left rule
                // keeps one edge and drops the other, shifting the mean by half a pixel.
                assert!(
                    (mean - across).abs() <= 0.5 + 1e-3,
                    "{start} → {end}: {name} {i} is centred at {mean}, the projection at {across}"
                );
            }
        }
        assert_eq!(
            covered_pixels(&image).count() as u32,
            profile.iter().map(|&(count, _)| count).sum::<u32>(),
            "{start} → {end}: pixels other than the line changed"
        );
    }
}

#[test]
fn line_through_the_near_plane_keeps_its_visible_part() {
    let camera = test_camera(160, 120);
    // From behind the camera to well in front of it: only the part beyond `near` is drawn, along
    // the projection of the visible points.
    let (start, end) = (Vec3::new(0.1, 0.1, -1.0), Vec3::new(-0.2, 0.05, 2.0));
    let line = LineDraw::new(start, end, GREEN, 3.0);
    let image = render_scene(&camera, SceneDraw { lines: vec![line], ..SceneDraw::default() });
    let on_line = |t: f32| camera.pixel_from_world(start.lerp(end, t)).unwrap();
    let (p, q) = (on_line(0.9), on_line(1.0));
    let direction = (q - p).normalize();
    let (_, count) = colour_centroid(&image, GREEN);
    assert!(count > 20, "only {count} pixels of the line are drawn");
    for (x, y, pixel) in image.enumerate_pixels() {
        if pixel.0 == GREEN {
            let offset = Vec2::new(x as f32 + 0.5, y as f32 + 0.5) - p;
            let distance = (offset - offset.dot(direction) * direction).length();
            assert!(distance < 2.5, "pixel ({x}, {y}) is {distance} px from the projected line");
        }
    }
    let end_pixel = image.get_pixel(q.x as u32, q.y as u32).0;
    assert_eq!(end_pixel, GREEN, "the far end at {q} is not drawn");
}

#[test]
fn overlays_behind_a_mesh_are_hidden_unless_on_top() {
    let camera = test_camera(160, 120);
    // A wall whose front face is at z = 1.
    let wall = TriMesh::cuboid(Vec3::new(-0.15, -0.15, 1.0), Vec3::new(0.15, 0.15, 1.05));
    let behind = Vec3::new(0.02, -0.03, 1.3);
    let on_face = Vec3::new(-0.08, -0.07, 1.0);
    let scene = |occlusion: Occlusion| SceneDraw {
        meshes: vec![SceneMesh::from_tri_mesh(&wall, MESH_GREY)],
        points: vec![
            PointDraw { occlusion, ..PointDraw::new(behind, RED, 4.0) },
            PointDraw::new(on_face, BLUE, 4.0),
        ],
        lines: vec![LineDraw {
            occlusion,
            ..LineDraw::new(Vec3::new(-0.1, 0.08, 1.4), Vec3::new(0.1, 0.08, 1.4), GREEN, 3.0)
        }],
        ..SceneDraw::default()
    };
    let hidden = render_scene(&camera, scene(Occlusion::Hidden));
    let on_top = render_scene(&camera, scene(Occlusion::OnTop));
    let (_, hidden_red) = colour_centroid(&hidden, RED);
    let (_, hidden_green) = colour_centroid(&hidden, GREEN);
    assert_eq!((hidden_red, hidden_green), (0, 0), "the wall does not hide the point and line behind it");
    let (centroid, on_top_red) = colour_centroid(&on_top, RED);
    assert!(on_top_red > 30, "the point on top shows {on_top_red} pixels");
    let expected = camera.pixel_from_world(behind).unwrap();
    assert!((centroid.unwrap() - expected).length() < 0.5, "the point on top is not where it projects");
    let (_, on_top_green) = colour_centroid(&on_top, GREEN);
    // 0.2 m at 1.4 m with fx = 150 is 21 px long, 3 px wide.
    assert!(on_top_green >= 60, "the line on top shows {on_top_green} pixels");
    // A depth-tested point lying on the face is a ball for the test: entirely in front of it.
    let (_, hidden_blue) = colour_centroid(&hidden, BLUE);
    let (_, on_top_blue) = colour_centroid(&on_top, BLUE);
    assert!(
        hidden_blue > 30 && hidden_blue == on_top_blue,
        "the point on the face is cut: {hidden_blue} pixels, {on_top_blue} with everything else on top"
    );
    // The wall itself is drawn where no overlay is.
    let corner = camera.pixel_from_world(Vec3::new(0.12, 0.12, 1.0)).unwrap();
    assert_eq!(
        hidden.get_pixel(corner.x as u32, corner.y as u32).0[..3],
        on_top.get_pixel(corner.x as u32, corner.y as u32).0[..3]
    );
    assert_ne!(
        hidden.get_pixel(corner.x as u32, corner.y as u32).0,
        DEFAULT_CLEAR_COLOUR,
        "the wall is missing"
    );
}

/// The golden overlay scene: a soft photo, a sphere, contact-like lines and keypoint-like points.
fn overlay_scene(width: u32, height: u32) -> SceneDraw {
    let photo = RgbImage::from_fn(width, height, |x, y| {
        let tile = if (x / 16 + y / 16) % 2 == 0 { 0 } else { 24 };
        Rgb([(60 + x * 120 / width + tile) as u8, (90 + y * 100 / height) as u8, (150 - tile) as u8])
    });
    let sphere_centre = Vec3::new(0.02, 0.0, 1.0);
    let sphere = TriMesh::icosphere(sphere_centre, 0.12, 3);
    let yellow_translucent = [255, 230, 0, 128];
    let on_sphere = |d: Vec3| sphere_centre + 0.12 * d.normalize();
    SceneDraw {
        background: Some(photo),
        meshes: vec![SceneMesh::from_tri_mesh(&sphere, SKIN)],
        lines: vec![
            LineDraw::new(on_sphere(Vec3::new(-1.0, -0.5, -1.0)), Vec3::new(-0.3, -0.25, 1.0), GREEN, 2.0),
            LineDraw::new(on_sphere(Vec3::new(1.0, 0.3, -1.0)), Vec3::new(0.3, 0.2, 0.9), BLUE, 3.0),
            // Passes behind the sphere: cut by it, except the copy on top.
            LineDraw::new(Vec3::new(-0.3, 0.05, 1.3), Vec3::new(0.35, 0.05, 1.3), RED, 4.0),
            LineDraw::new(Vec3::new(-0.3, -0.1, 1.3), Vec3::new(0.35, -0.1, 1.3), yellow_translucent, 6.0)
                .on_top(),
        ],
        points: vec![
            PointDraw::new(on_sphere(Vec3::new(-1.0, -0.5, -1.0)), GREEN, 4.0),
            PointDraw::new(on_sphere(Vec3::new(1.0, 0.3, -1.0)), BLUE, 4.0),
            PointDraw::new(Vec3::new(0.02, 0.02, 1.4), RED, 5.0),
            PointDraw::new(Vec3::new(0.05, 0.05, 1.4), [255, 255, 255, 255], 3.0).on_top(),
            PointDraw::new(Vec3::new(-0.3, 0.25, 1.0), [20, 20, 20, 255], 2.0),
        ],
        ..SceneDraw::default()
    }
}

#[test]
fn overlay_scene_matches_golden() {
    let (width, height) = (160, 120);
    let camera = test_camera(width, height);
    let scene = overlay_scene(width, height);
    let image = render_scene(&camera, scene.clone());
    // Independently of the golden: the hidden red point does not show, the white one on top does.
    let (_, red_point) = colour_centroid(&image, RED);
    let hidden_point = camera.pixel_from_world(Vec3::new(0.02, 0.02, 1.4)).unwrap();
    assert_ne!(image.get_pixel(hidden_point.x as u32, hidden_point.y as u32).0, RED, "the red point shows");
    assert!(red_point > 0, "the red line beside the sphere is missing");
    let (_, white) = colour_centroid(&image, [255, 255, 255, 255]);
    assert!(white > 10, "the white point on top is missing");
    assert!(image.pixels().all(|p| p[3] == 255), "the frame is not opaque everywhere");

    // The editor's path: prepare, record into one's own encoder, submit; the same image.
    let ctx = ctx();
    let meshes: Vec<GpuMesh> =
        scene.meshes.iter().map(|m| GpuMesh::new(ctx.device(), &m.mesh).expect("upload")).collect();
    let draws: Vec<MeshDraw<'_>> = meshes.iter().map(MeshDraw::new).collect();
    let photo = GpuImage::from_rgb(ctx.device(), ctx.queue(), scene.background.as_ref().unwrap()).unwrap();
    let frame = SceneFrame {
        background: Some(BackgroundDraw::new(&photo)),
        meshes: &draws,
        lighting: scene.lighting,
        lines: &scene.lines,
        points: &scene.points,
    };
    let renderer = ctx.offscreen_scene_renderer();
    let prepared = renderer.prepare(ctx.device(), &camera, &frame).expect("prepare");
    assert_eq!((prepared.overlay().num_lines(), prepared.overlay().num_points()), (4, 5));
    let target = OffscreenTarget::new(ctx, width, height, scene.clear_colour).unwrap();
    let mut encoder = ctx.device().create_command_encoder(&Default::default());
    target.encode_scene(&mut encoder, renderer, &prepared).expect("encode");
    ctx.queue().submit([encoder.finish()]);
    assert!(target.read_rgba(ctx).unwrap() == image, "encode_scene draws another image than render_scene");

    assert_image_matches("render_overlay", &image, &Tolerance::RENDER_3D);
}

#[test]
fn scene_inputs_that_cannot_be_drawn_are_errors_or_skipped() {
    let ctx = ctx();
    let camera = test_camera(40, 30);
    // Undrawable overlays are skipped, not errors.
    let scene = SceneDraw {
        lines: vec![LineDraw::new(Vec3::NAN, Vec3::Z, RED, 2.0), LineDraw::new(Vec3::X, Vec3::Z, RED, -1.0)],
        points: vec![PointDraw::new(Vec3::Z, RED, f32::INFINITY), PointDraw::new(-Vec3::Z, RED, 3.0)],
        ..SceneDraw::default()
    };
    let image = render_scene_to_image(ctx, &camera, &scene).expect("undrawable overlays are skipped");
    assert_eq!(covered_pixels(&image).count(), 0, "something was drawn");
    let empty_photo = GpuImage::from_rgb(ctx.device(), ctx.queue(), &RgbImage::new(0, 4));
    assert!(matches!(empty_photo, Err(RenderError::InvalidTargetSize { .. })), "{empty_photo:?}");
    let bad_camera = Camera { fx: -1.0, ..camera };
    let invalid = render_scene_to_image(ctx, &bad_camera, &SceneDraw::default());
    assert!(matches!(invalid, Err(RenderError::InvalidCamera { .. })), "{invalid:?}");
}
