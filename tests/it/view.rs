//! `scene_view` (pipeline state → what to draw) and `grasphoi render`: the state after each
//! stage, the image view's registration with the photo (object footprint against the CPU
//! rasterizer, keypoints on their pixels), the penetration heatmap, golden images of the command
//! and its errors.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::Instant;

use glam::{Vec2, Vec3};
use grasphoi::body::BodyModel;
use grasphoi::geometry::TriMesh;
use grasphoi::io::SceneBundle;
use grasphoi::pipeline::run::{PipelineRun, bundle_body_pose, run_pipeline};
use grasphoi::pipeline::{PipelineConfig, StageId};
use grasphoi::render::{RenderContext, render_scene_to_image};
use grasphoi::scene_view::{
    BUNDLE_KEYPOINT_COLOUR, CLEAR_COLOUR, HAND_COLOUR, Layers, MODEL_KEYPOINT_COLOUR, StageState, ViewKind,
    default_orbit, penetration_heat, scene_draw, stage_state, view_camera,
};
use grasphoi::synth::noise::NoisePreset;
use grasphoi::synth::raster::{RasterMesh, RasterScene, rasterize};
use grasphoi::synth::scene::{SynthOptions, generate};
use grasphoi::viz::signed_distance_colour;
use image::RgbaImage;

use crate::snapshot::{Tolerance, assert_image_matches};

const NO_ADAPTER_HELP: &str = "no wgpu adapter: these tests need a GPU or Mesa's lavapipe CPU driver; \
     install it with `apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1` (lavapipe)";

fn ctx() -> &'static RenderContext {
    static CTX: OnceLock<RenderContext> = OnceLock::new();
    CTX.get_or_init(|| RenderContext::new_headless().expect(NO_ADAPTER_HELP))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("grasphoi-view-{}-{name}", std::process::id()));
    if dir.exists() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A synthetic scene without noise, written as a bundle, loaded and run through every stage.
struct Fixture {
    bundle: SceneBundle,
    model: BodyModel,
    run: PipelineRun,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let model = BodyModel::builtin_makehuman().unwrap();
        let scene =
            generate(&model, &SynthOptions { noise: NoisePreset::None, ..SynthOptions::default() }).unwrap();
        let dir = temp_dir("fixture").join("bundle");
        grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
        let bundle = SceneBundle::load(&dir).unwrap();
        let config = PipelineConfig::from_overrides(bundle.manifest.config.as_ref()).unwrap();
        let start = Instant::now();
        let run = run_pipeline(&bundle, &model, &config, StageId::Metrics, |_| {}).unwrap();
        eprintln!("fixture pipeline: {:.2} s", start.elapsed().as_secs_f64());
        Fixture { bundle, model, run }
    })
}

fn state(stage: StageId) -> StageState {
    let f = fixture();
    stage_state(&f.bundle, &f.model, &f.run, stage)
}

fn object(s: &StageState) -> &TriMesh {
    s.object.as_ref().unwrap_or_else(|| panic!("no object after {}", s.stage))
}

fn max_vertex_distance(a: &TriMesh, b: &TriMesh) -> f32 {
    assert_eq!(a.positions.len(), b.positions.len());
    a.positions.iter().zip(&b.positions).map(|(p, q)| (*p - *q).length()).fold(0.0, f32::max)
}

#[test]
fn stage_state_follows_the_stages() {
    let f = fixture();
    let start = Instant::now();
    let states: Vec<StageState> = StageId::ALL.into_iter().map(state).collect();
    eprintln!(
        "stage_state: {:.1} ms per stage",
        1e3 * start.elapsed().as_secs_f64() / StageId::ALL.len() as f64
    );
    let at = |s: StageId| &states[s.index()];
    for s in StageId::ALL {
        assert_eq!(at(s).stage, s, "every stage ran");
    }

    // Object: none before pose; pose ≠ silhouette placement; seat = N × placed, exactly.
    for s in [StageId::Depth, StageId::Hands, StageId::Amodal, StageId::Scale] {
        assert!(at(s).object.is_none(), "no object after {s}");
    }
    let d = max_vertex_distance(object(at(StageId::Pose)), object(at(StageId::Silhouette)));
    assert!(d > 1e-4, "the silhouette stage moved the object: {d} m");
    assert_eq!(object(at(StageId::Contact)), f.run.placed_object.as_ref().unwrap());
    assert_eq!(object(at(StageId::Pairs)), object(at(StageId::Contact)));
    let n = f.run.seat.as_ref().unwrap().n as f32;
    let scaled: Vec<Vec3> = object(at(StageId::Contact)).positions.iter().map(|&p| n * p).collect();
    assert_eq!(object(at(StageId::Seat)).positions, scaled, "seated = N × placed (N = {n})");
    assert_ne!(n, 1.0);
    // From refine on: the run's final object (seated × s_o).
    assert_eq!(object(at(StageId::Refine)), &f.run.final_object().unwrap());
    assert_eq!(object(at(StageId::Metrics)), object(at(StageId::Refine)));

    // Body: the bundle's pose, then the assembled hands', then the refined one.
    let bundle_body = f.model.pose_mesh(&bundle_body_pose(&f.bundle, &f.model));
    assert_eq!(at(StageId::Depth).body.as_ref(), Some(&bundle_body));
    let hands_body = at(StageId::Hands).body.as_ref().unwrap();
    assert_eq!(hands_body, &f.model.pose_mesh(&f.run.hands.as_ref().unwrap().pose));
    assert_eq!(at(StageId::Seat).body.as_ref(), Some(hands_body));
    let refined_body = at(StageId::Refine).body.as_ref().unwrap();
    let d = max_vertex_distance(hands_body, refined_body);
    assert!(d > 1e-4, "refinement moved the body: {d} m");
    assert_eq!(refined_body, f.run.body_mesh.as_ref().unwrap());

    // Hand regions are submeshes of the body at the same stage.
    for s in [StageId::Hands, StageId::Refine] {
        let st = at(s);
        assert!(!st.hand_regions.is_empty());
        for (side, mesh, ids) in &st.hand_regions {
            assert_eq!(ids, &f.model.hand_region(*side));
            assert_eq!(mesh.positions.len(), ids.len());
            let body = st.body.as_ref().unwrap();
            assert!(ids.iter().zip(&mesh.positions).all(|(&v, p)| body.positions[v as usize] == *p));
        }
    }

    // Pairs appear from `pairs` on: hand ends on the stage's body, object ends on its object.
    for s in [StageId::Silhouette, StageId::Contact] {
        assert!(at(s).pairs.is_empty(), "no pairs after {s}");
    }
    let num_pairs = f.run.pairs.as_ref().unwrap().all_pairs().count();
    assert!(num_pairs >= 3, "the scene has pairs: {num_pairs}");
    for s in [StageId::Pairs, StageId::Seat, StageId::Refine, StageId::Metrics] {
        assert_eq!(at(s).pairs.len(), num_pairs, "after {s}");
    }
    let (p_pairs, p_seat) = (&at(StageId::Pairs).pairs, &at(StageId::Seat).pairs);
    for (a, b) in p_pairs.iter().zip(p_seat) {
        assert_eq!(b.hand, a.hand, "seating moves only the object");
        assert!((b.object - n * a.object).length() < 1e-6, "seating scales the object end by N");
        assert!((b.distance_mm - 1e3 * (b.hand - b.object).length()).abs() < 1e-3);
    }
    let pairs: Vec<_> = f.run.pairs.as_ref().unwrap().all_pairs().collect();
    let refined = at(StageId::Refine);
    for (line, (h, o)) in refined.pairs.iter().zip(&pairs) {
        assert_eq!(line.hand, refined.body.as_ref().unwrap().positions[*h as usize]);
        assert_eq!(Some(line.object), o.at(&object(refined).positions));
    }

    // Keypoints: the bundle's per hand; the model's, projected, follow the stage's pose (the
    // hands stage fits them to the bundle's on this noise-free scene).
    let hands = &f.bundle.manifest.hands;
    assert_eq!(at(StageId::Depth).keypoints.len(), hands.len());
    let (side, bundle_kp) = at(StageId::Hands).keypoints[0];
    assert_eq!(
        bundle_kp[5],
        Vec2::new(hands[0].keypoints_2d[5][0] as f32, hands[0].keypoints_2d[5][1] as f32)
    );
    let mean_px = |stage: StageId| {
        let (model_side, kp) = at(stage).projected_keypoints[0];
        assert_eq!(model_side, side);
        bundle_kp.iter().zip(&kp).map(|(a, b)| a.distance(*b)).sum::<f32>() / 21.0
    };
    assert!(mean_px(StageId::Hands) < 0.5, "fitted keypoints: {:.2} px", mean_px(StageId::Hands));
    assert!(mean_px(StageId::Depth) > 1.0, "the bundle body's: {:.2} px", mean_px(StageId::Depth));
    assert_ne!(at(StageId::Refine).projected_keypoints, at(StageId::Seat).projected_keypoints);
    let model_3d = at(StageId::Refine).model_keypoints[0].1;
    let projected = at(StageId::Refine).projected_keypoints[0].1;
    for (p, q) in model_3d.iter().zip(&projected) {
        assert!(f.bundle.manifest.camera.project(*p).unwrap().distance(*q) < 1e-3);
    }
}

#[test]
fn a_stage_that_has_not_run_shows_the_latest_one_that_has() {
    let f = fixture();
    let mut run = f.run.clone();
    run.truncate(StageId::Contact, &f.model);
    let s = stage_state(&f.bundle, &f.model, &run, StageId::Metrics);
    assert_eq!(s.stage, StageId::Silhouette);
    assert_eq!(s.object, state(StageId::Silhouette).object);
    assert_eq!(s.body, state(StageId::Hands).body);
    assert!(s.pairs.is_empty());
    let nothing = stage_state(&f.bundle, &f.model, &PipelineRun::default(), StageId::Seat);
    assert!(nothing.object.is_none() && nothing.pairs.is_empty() && nothing.body.is_some());
}

/// Pixels that differ from the clear colour.
fn footprint(image: &RgbaImage) -> Vec<bool> {
    image.pixels().map(|p| p.0 != CLEAR_COLOUR).collect()
}

#[test]
fn image_view_registers_with_the_photo() {
    let f = fixture();
    let s = state(StageId::Metrics);
    let (w, h) = f.bundle.image.dimensions();
    let view = ViewKind::Image;
    let camera = view_camera(&f.bundle, &s, &view, w, h);
    assert_eq!((camera.width, camera.height), (w, h));
    let only_object = Layers { object: true, ..Layers::none() };
    let draw = scene_draw(&f.bundle, &f.run, &s, &only_object, &view, None, None);
    assert!(draw.background.is_none() && draw.lines.is_empty() && draw.points.is_empty());
    let start = Instant::now();
    let image = render_scene_to_image(ctx(), &camera, &draw).unwrap();
    eprintln!("render {w}x{h} (object only): {:.0} ms", 1e3 * start.elapsed().as_secs_f64());

    let raster = rasterize(&RasterScene::new(f.bundle.manifest.camera).with_mesh(RasterMesh::uniform(
        object(&s).clone(),
        Vec3::ONE,
        2,
    )));
    let gpu = footprint(&image);
    let cpu: Vec<bool> = (0..gpu.len()).map(|k| raster.is_covered(k)).collect();
    let inter = gpu.iter().zip(&cpu).filter(|(a, b)| **a && **b).count();
    let union = gpu.iter().zip(&cpu).filter(|(a, b)| **a || **b).count();
    let iou = inter as f64 / union as f64;
    assert!(inter > 500, "the object covers the image: {inter} px");
    eprintln!("object footprint IoU {iou:.4} ({inter}/{union} px)");
    assert!(iou >= 0.97, "GPU vs CPU footprint IoU {iou:.4} ({inter}/{union})");

    // Keypoints: each set alone, every keypoint's pixel in its colour.
    let only_keypoints = Layers { keypoints: true, ..Layers::none() };
    for (bundle_set, colour) in [(true, BUNDLE_KEYPOINT_COLOUR), (false, MODEL_KEYPOINT_COLOUR)] {
        let mut one = s.clone();
        if bundle_set {
            one.projected_keypoints.clear();
        } else {
            one.keypoints.clear();
        }
        let kp: Vec<Vec2> = if bundle_set { &one.keypoints } else { &one.projected_keypoints }
            .iter()
            .flat_map(|(_, k)| *k)
            .collect();
        assert!(kp.len() >= 21);
        let draw = scene_draw(&f.bundle, &f.run, &one, &only_keypoints, &view, None, None);
        assert_eq!(draw.points.len(), kp.len());
        for (p, k) in draw.points.iter().zip(&kp) {
            let px = camera.pixel_from_world(p.position).unwrap();
            assert!(px.distance(*k) < 1e-3, "point drawn at {px}, keypoint at {k}");
        }
        let image = render_scene_to_image(ctx(), &camera, &draw).unwrap();
        for k in kp.iter().filter(|k| k.x >= 0.0 && k.y >= 0.0 && k.x < w as f32 && k.y < h as f32) {
            let got = image.get_pixel(k.x as u32, k.y as u32).0;
            assert_eq!(got, colour, "keypoint at {k}");
        }
    }

    // A downscaled image view stays registered: the same points at half the pixel coordinates.
    let half = view_camera(&f.bundle, &s, &view, w / 2, h / 2);
    let p = object(&s).positions[0];
    let (full_px, half_px) = (camera.pixel_from_world(p).unwrap(), half.pixel_from_world(p).unwrap());
    assert!((0.5 * full_px).distance(half_px) < 1e-3, "{full_px} vs {half_px}");
}

#[test]
fn heatmap_marks_a_hand_vertex_inside_the_object_red() {
    let mut s = state(StageId::Metrics);
    let centre = object(&s).aabb().unwrap().center();
    s.hand_regions[0].1.positions[0] = centre;
    let heat = penetration_heat(&s);
    assert_eq!(heat.hand_mm.len(), s.hand_regions.len());
    assert_eq!(heat.hand_mm[0].len(), s.hand_regions[0].1.num_vertices());
    assert_eq!(heat.object_mm.len(), object(&s).num_vertices());
    let d = heat.hand_mm[0][0];
    assert!(d < -10.0, "the pushed-in vertex is deep inside: {d} mm");
    assert!(heat.hand_mm[0][1..].iter().all(|v| v.is_finite()));

    let f = fixture();
    let layers = Layers { hands: true, heatmap: true, ..Layers::none() };
    let draw = scene_draw(&f.bundle, &f.run, &s, &layers, &ViewKind::Image, Some(&heat), None);
    let hand = &draw.meshes[0].mesh;
    assert_eq!(hand.colours[0], signed_distance_colour(f64::from(d)));
    assert_eq!(hand.colours[0], [178, 24, 43, 255], "the red end of the colour map");
    let off = Layers { heatmap: false, ..layers };
    let flat = scene_draw(&f.bundle, &f.run, &s, &off, &ViewKind::Image, Some(&heat), None);
    assert!(flat.meshes[0].mesh.colours.iter().all(|c| *c == HAND_COLOUR));
}

#[test]
fn selected_pair_is_drawn_on_top_and_thicker() {
    let f = fixture();
    let s = state(StageId::Seat);
    let layers = Layers { pairs: true, ..Layers::none() };
    let view = ViewKind::Orbit(default_orbit());
    let plain = scene_draw(&f.bundle, &f.run, &s, &layers, &view, None, None);
    let selected = scene_draw(&f.bundle, &f.run, &s, &layers, &view, None, Some(1));
    let last = selected.lines.last().unwrap();
    assert_eq!((last.start, last.end), (s.pairs[1].hand, s.pairs[1].object));
    assert_eq!(last.occlusion, grasphoi::render::Occlusion::OnTop);
    assert!(plain.lines.iter().all(|l| l.width_px < last.width_px));
    assert_eq!(selected.points.len(), 2, "the selected pair's ends");
    // An orbit camera of the scene sees the pairs in its image.
    let camera = view_camera(&f.bundle, &s, &view, 240, 180);
    for p in &s.pairs {
        let px = camera.pixel_from_world(p.hand).unwrap();
        assert!(px.x > 0.0 && px.y > 0.0 && px.x < 240.0 && px.y < 180.0, "{px}");
    }
}

// The command line.

fn grasphoi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grasphoi"))
}

/// The demo scene (the synthetic defaults) as a bundle, written once.
fn demo_bundle() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let model = BodyModel::builtin_makehuman().unwrap();
        let scene = generate(&model, &SynthOptions::default()).unwrap();
        let dir = temp_dir("demo").join("bundle");
        grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
        dir
    })
}

fn render_cli(name: &str, args: &[&str]) -> RgbaImage {
    let out = temp_dir(name).join("out.png");
    let start = Instant::now();
    let result =
        grasphoi().arg("render").arg(demo_bundle()).args(args).arg("--out").arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    eprintln!("grasphoi render {args:?}: {:.2} s\n{stderr}", start.elapsed().as_secs_f64());
    assert!(String::from_utf8_lossy(&result.stdout).contains("wrote"));
    image::open(&out).unwrap().to_rgba8()
}

#[test]
fn render_image_view_matches_its_golden() {
    let image = render_cli(
        "image",
        &[
            "--stage",
            "metrics",
            "--view",
            "image",
            "--size",
            "320x240",
            "--layers",
            "background,hands,object,pairs,skeleton,s_vis,s_occ,s_a",
        ],
    );
    assert_eq!(image.dimensions(), (320, 240));
    assert_image_matches("render_image_metrics", &image, &Tolerance::RENDER_3D);
}

#[test]
fn render_orbit_view_matches_its_golden() {
    let image = render_cli(
        "orbit",
        &[
            "--stage",
            "metrics",
            "--view",
            "orbit",
            "--size",
            "240x180",
            "--focus-hands",
            "--yaw=-150",
            "--pitch",
            "25",
            "--layers",
            "+heatmap,+skeleton",
        ],
    );
    assert_eq!(image.dimensions(), (240, 180));
    assert_image_matches("render_orbit_metrics", &image, &Tolerance::RENDER_3D);
}

/// `--layers ghost,truth`: the input and seated hands and the truth as translucent wireframes
/// over the refined hands and object.
#[test]
fn render_ghost_and_truth_layers_match_their_golden() {
    let image = render_cli(
        "ghost",
        &[
            "--stage",
            "metrics",
            "--view",
            "orbit",
            "--size",
            "320x240",
            "--focus-hands",
            "--yaw=-150",
            "--pitch",
            "25",
            "--layers",
            "hands,object,ghost,truth",
        ],
    );
    assert_eq!(image.dimensions(), (320, 240));
    assert_image_matches("render_ghost_truth", &image, &Tolerance::RENDER_3D);
}

/// The ghosts are there from the right stages, drawn only with their layers, as lines on top.
#[test]
fn ghosts_follow_the_stages_and_their_layers() {
    use grasphoi::scene_view::GhostKind;
    let f = fixture();
    let kinds = |s: &StageState| s.ghosts.iter().map(|g| g.kind).collect::<Vec<_>>();
    let hands = state(StageId::Hands);
    assert!(kinds(&hands).contains(&GhostKind::Input) && !kinds(&hands).contains(&GhostKind::Seated));
    let done = state(StageId::Metrics);
    for kind in [GhostKind::Input, GhostKind::Seated, GhostKind::TrueHand, GhostKind::TrueObject] {
        assert!(kinds(&done).contains(&kind), "{kind:?} in {:?}", kinds(&done));
    }
    // The seated ghost is the refinement's start: the refined hand moved away from it.
    let seated = done.ghosts.iter().find(|g| g.kind == GhostKind::Seated).unwrap();
    assert_eq!(seated.mesh.triangles, done.hand_regions[0].1.triangles);
    assert!(max_vertex_distance(&seated.mesh, &done.hand_regions[0].1) > 1e-4);
    let view = ViewKind::Orbit(grasphoi::scene_view::default_orbit());
    let none = scene_draw(&f.bundle, &f.run, &done, &Layers::none(), &view, None, None);
    assert!(none.lines.is_empty());
    let ghost =
        scene_draw(&f.bundle, &f.run, &done, &Layers { ghost: true, ..Layers::none() }, &view, None, None);
    let truth =
        scene_draw(&f.bundle, &f.run, &done, &Layers { truth: true, ..Layers::none() }, &view, None, None);
    assert!(!ghost.lines.is_empty() && !truth.lines.is_empty());
    assert!(ghost.lines.iter().chain(&truth.lines).all(|l| l.colour[3] < 255), "translucent");
    assert!(ghost.meshes.is_empty() && truth.meshes.is_empty());
}

#[test]
fn render_errors_are_clear_and_exit_1() {
    let dir = temp_dir("errors");
    let existing = dir.join("existing.png");
    std::fs::write(&existing, b"not ours").unwrap();
    let missing = dir.join("no-such-bundle");
    let bundle = demo_bundle().to_str().unwrap().to_owned();
    let out = dir.join("out.png");
    let out = out.to_str().unwrap();
    let cases: [(Vec<&str>, &str); 6] = [
        (vec![&bundle, "--stage", "seating", "--out", out], "unknown stage \"seating\""),
        (vec![&bundle, "--view", "side", "--out", out], "unknown view \"side\""),
        (vec![&bundle, "--out", existing.to_str().unwrap()], "--force"),
        (vec![&bundle, "--layers", "body,fog", "--out", out], "unknown layer \"fog\""),
        (vec![&bundle, "--size", "12by4", "--out", out], "--size"),
        (vec![missing.to_str().unwrap(), "--out", out], "no-such-bundle"),
    ];
    for (args, expected) in cases {
        let result = grasphoi().arg("render").args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert_eq!(result.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: expected {expected:?} in {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    let stderr = String::from_utf8_lossy(
        &grasphoi().arg("render").arg(&bundle).arg("--out").arg(&existing).output().unwrap().stderr,
    )
    .into_owned();
    assert!(stderr.contains(existing.to_str().unwrap()), "names the file: {stderr}");
    assert_eq!(std::fs::read(&existing).unwrap(), b"not ours", "left untouched");
    assert!(!Path::new(out).exists(), "nothing written on an error");
}
