//! Unit tests of the soft rasterizer, on analytic cases.

use super::*;
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::math::Vec3;
use crate::synth::raster::{RasterMesh, RasterScene, full_mask};

fn camera(size: u32, f: f64) -> CropCamera {
    let c = f64::from(size) / 2.0;
    CropCamera::from(CameraIntrinsics { fx: f, fy: f, cx: c, cy: c, width: size, height: size })
}

fn dverts(mesh: &TriMesh) -> Vec<DVec3> {
    mesh.positions.iter().map(|p| p.as_dvec3()).collect()
}

#[test]
fn sphere_silhouette_area_is_pi_r_squared() {
    let size = 384;
    let cam = camera(size, 1000.0);
    let (r, z) = (0.05, 0.35);
    let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, z), r, 4);
    let mut ras = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
    ras.render(&dverts(&mesh), &mesh.triangles).unwrap();
    let hard = ras.silhouette().iter().filter(|&&s| s > 0.5).count() as f64;
    let soft: f64 = ras.silhouette().iter().sum();
    // The silhouette of a sphere seen on axis is a circle of radius f r / √(z² − r²).
    let r_px = cam.fx * f64::from(r) / (f64::from(z * z - r * r)).sqrt();
    let expect = std::f64::consts::PI * r_px * r_px;
    assert!((hard - expect).abs() < 0.02 * expect, "hard area {hard} vs {expect}");
    assert!((soft - expect).abs() < 0.02 * expect, "soft area {soft} vs {expect}");
    assert!(ras.silhouette().iter().all(|s| s.is_finite() && (0.0..=1.0).contains(s)));
    // The contour lives on the outline: its mass is about the perimeter, and the interior
    // (seams between faces) carries next to none of it.
    let (w, c) = (size as usize, f64::from(size) / 2.0);
    let mut interior = 0.0;
    let mut total = 0.0;
    for (k, &v) in ras.contour().iter().enumerate() {
        let (x, y) = ((k % w) as f64 + 0.5 - c, (k / w) as f64 + 0.5 - c);
        total += v;
        if x.hypot(y) < r_px - 3.0 {
            interior += v;
        }
    }
    let perimeter = std::f64::consts::TAU * r_px;
    assert!(
        total > 0.5 * perimeter && total < 2.0 * perimeter,
        "contour mass {total}, perimeter {perimeter}"
    );
    assert!(interior == 0.0, "interior contour mass {interior} of {total}");
}

#[test]
fn small_sigma_gives_the_exact_hard_rasterisation() {
    let size = 64;
    let cam = camera(size, 120.0);
    let mesh = TriMesh::cuboid(Vec3::new(-0.05, -0.04, -0.03), Vec3::new(0.06, 0.05, 0.04));
    let rot = glam::Affine3A::from_rotation_translation(
        glam::Quat::from_scaled_axis(Vec3::new(0.4, -0.7, 0.3)),
        Vec3::new(0.01, -0.02, 0.5),
    );
    let mesh = mesh.transformed(&rot);
    let params = SoftRasterParams { sigma_px2: 1e-8, ..Default::default() };
    let mut ras = SoftRasterizer::<f64>::new(cam, params).unwrap();
    ras.render(&dverts(&mesh), &mesh.triangles).unwrap();
    let scene = RasterScene::new(cam.intrinsics()).with_near(0.01).with_mesh(RasterMesh::uniform(
        mesh.clone(),
        Vec3::ONE,
        1,
    ));
    let hard = full_mask(&scene, 1);
    assert!(hard.count() > 500);
    let differ = hard.data.iter().zip(ras.silhouette()).filter(|&(&h, &s)| h != (s > 0.5)).count();
    assert_eq!(differ, 0, "soft (σ → 0) and exact rasterisations differ in {differ} pixels");
    // And away from edges the values are exactly 0 or 1.
    let fuzzy = ras.silhouette().iter().filter(|&&s| s > 1e-9 && s < 1.0 - 1e-9).count();
    assert!(fuzzy < 8, "{fuzzy} pixels neither 0 nor 1");
}

#[test]
fn vertex_gradients_match_finite_differences() {
    let size = 40;
    let cam = camera(size, 90.0);
    let mesh = TriMesh::icosphere(Vec3::ZERO, 0.06, 1);
    let rot = glam::Quat::from_scaled_axis(Vec3::new(0.3, 0.2, -0.4));
    let verts: Vec<DVec3> =
        mesh.positions.iter().map(|&p| (rot * p).as_dvec3() + DVec3::new(0.01, 0.005, 0.3)).collect();
    let params = SoftRasterParams { sigma_px2: 1.5, ..Default::default() };
    let mut ras = SoftRasterizer::<f64>::new(cam, params).unwrap();
    // L = Σ w_S Ŝ + Σ w_C C with fixed pseudo-random weights.
    let n = cam.num_pixels();
    let ws: Vec<f64> = (0..n).map(|k| ((k * 7919) % 101) as f64 / 101.0 - 0.3).collect();
    let wc: Vec<f64> = (0..n).map(|k| ((k * 104_729) % 97) as f64 / 97.0 - 0.5).collect();
    let loss = |ras: &mut SoftRasterizer<f64>, v: &[DVec3]| -> f64 {
        ras.render(v, &mesh.triangles).unwrap();
        ras.silhouette().iter().zip(&ws).map(|(a, b)| a * b).sum::<f64>()
            + ras.contour().iter().zip(&wc).map(|(a, b)| a * b).sum::<f64>()
    };
    loss(&mut ras, &verts);
    let mut grad = vec![DVec3::ZERO; verts.len()];
    ras.backward(&ws, &wc, &mut grad).unwrap();
    let h = 1e-7;
    let mut worst: f64 = 0.0;
    let scale = grad.iter().map(|g| g.abs().max_element()).fold(0.0, f64::max);
    for v in 0..verts.len() {
        for c in 0..3 {
            let mut vp = verts.clone();
            vp[v][c] += h;
            let lp = loss(&mut ras, &vp);
            vp[v][c] -= 2.0 * h;
            let lm = loss(&mut ras, &vp);
            let fd = (lp - lm) / (2.0 * h);
            worst = worst.max((fd - grad[v][c]).abs() / scale);
        }
    }
    assert!(scale > 0.0);
    assert!(worst < 1e-4, "worst error relative to the largest component {worst:e}");
}

#[test]
fn vertices_behind_the_camera_are_skipped_without_nan() {
    let cam = camera(32, 50.0);
    let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.0), 0.3, 1);
    let verts = dverts(&mesh);
    let mut ras = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
    ras.render(&verts, &mesh.triangles).unwrap();
    assert!(ras.silhouette().iter().all(|s| s.is_finite()));
    let ones = vec![1.0; cam.num_pixels()];
    let mut grad = vec![DVec3::ZERO; verts.len()];
    ras.backward(&ones, &ones, &mut grad).unwrap();
    assert!(grad.iter().all(|g| g.is_finite()));
    let bad = [[0, 1, 99]];
    assert!(matches!(
        ras.render(&verts, &bad),
        Err(SoftRasterError::IndexOutOfRange { face: 0, index: 99, .. })
    ));
    // Zero-area projection: a triangle seen edge-on.
    let edge_on = [DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 0.0, 2.0), DVec3::new(0.1, 0.0, 1.0)];
    ras.render(&edge_on, &[[0, 1, 2]]).unwrap();
    let mut grad = vec![DVec3::ZERO; 3];
    ras.backward(&ones, &ones, &mut grad).unwrap();
    assert!(ras.silhouette().iter().all(|s| s.is_finite()) && grad.iter().all(|g| g.is_finite()));
}

/// Render plus backward of a 5120-face icosphere filling a 384² crop; run with
/// `cargo test --release --lib soft_render_timing -- --ignored --nocapture`.
#[test]
#[ignore = "timing, run in release"]
fn soft_render_timing() {
    fn run<T: Real>() {
        let cam = camera(384, 1000.0);
        let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.35), 0.05, 4);
        let verts = dverts(&mesh);
        let mut ras = SoftRasterizer::<T>::new(cam, SoftRasterParams::default()).unwrap();
        let ds: Vec<f64> = (0..cam.num_pixels()).map(|k| (k % 7) as f64 - 3.0).collect();
        let mut grad = vec![DVec3::ZERO; verts.len()];
        let n = 100;
        let (mut t_fwd, mut t_bwd) = (0.0, 0.0);
        for _ in 0..n {
            let t0 = thread_cpu_seconds();
            ras.render(&verts, &mesh.triangles).unwrap();
            let t1 = thread_cpu_seconds();
            ras.backward(&ds, &ds, &mut grad).unwrap();
            t_fwd += t1 - t0;
            t_bwd += thread_cpu_seconds() - t1;
        }
        eprintln!(
            "{}: 5120 faces at 384²: render {:.3} ms, backward {:.3} ms (thread CPU time)",
            std::any::type_name::<T>(),
            1e3 * t_fwd / f64::from(n),
            1e3 * t_bwd / f64::from(n)
        );
    }
    run::<f64>();
    run::<f32>();
}

#[test]
fn f32_kernels_agree_with_f64() {
    let cam = camera(96, 250.0);
    let mesh = TriMesh::icosphere(Vec3::new(0.005, -0.01, 0.3), 0.05, 2);
    let verts = dverts(&mesh);
    let mut r64 = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
    let mut r32 = SoftRasterizer::<f32>::new(cam, SoftRasterParams::default()).unwrap();
    r64.render(&verts, &mesh.triangles).unwrap();
    r32.render(&verts, &mesh.triangles).unwrap();
    let worst = r64.silhouette().iter().zip(r32.silhouette()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-5, "silhouettes differ by {worst}");
    let ds: Vec<f64> = (0..cam.num_pixels()).map(|k| ((k * 31) % 17) as f64 / 17.0 - 0.4).collect();
    let (mut g64, mut g32) = (vec![DVec3::ZERO; verts.len()], vec![DVec3::ZERO; verts.len()]);
    r64.backward(&ds, &ds, &mut g64).unwrap();
    r32.backward(&ds, &ds, &mut g32).unwrap();
    let norm = g64.iter().map(|g| g.length_squared()).sum::<f64>().sqrt();
    let diff = g64.iter().zip(&g32).map(|(a, b)| (*a - *b).length_squared()).sum::<f64>().sqrt();
    assert!(norm > 0.0 && diff < 1e-4 * norm, "gradients differ by {diff} of {norm}");
}

/// Each rendering only touches the rectangle its faces reach and puts back the previous one's:
/// a rasterizer that drew a large mesh elsewhere first gives, bit for bit, what a fresh one
/// gives (silhouette, contour and vertex gradients), and nothing outside the new rectangle.
#[test]
fn a_reused_rasterizer_renders_like_a_fresh_one() {
    let cam = camera(160, 300.0);
    let big = TriMesh::icosphere(Vec3::new(-0.03, -0.02, 0.4), 0.06, 3);
    let small = TriMesh::icosphere(Vec3::new(0.07, 0.05, 0.45), 0.02, 3);
    let run = |ras: &mut SoftRasterizer<f32>, mesh: &TriMesh| {
        ras.render(&dverts(mesh), &mesh.triangles).unwrap();
        let n = ras.camera().num_pixels();
        // Some loss gradient everywhere, so that any stale pixel would show.
        let d_sil: Vec<f64> = (0..n).map(|k| ((k % 7) as f64 - 3.0) * 0.1).collect();
        let d_cnt: Vec<f64> = (0..n).map(|k| ((k % 5) as f64 - 2.0) * 0.2).collect();
        let mut g = vec![DVec3::ZERO; mesh.positions.len()];
        ras.backward(&d_sil, &d_cnt, &mut g).unwrap();
        (ras.silhouette().to_vec(), ras.contour().to_vec(), g)
    };
    let mut reused = SoftRasterizer::<f32>::new(cam, SoftRasterParams::default()).unwrap();
    let first = run(&mut reused, &big);
    let again = run(&mut reused, &small);
    let fresh = run(&mut SoftRasterizer::<f32>::new(cam, SoftRasterParams::default()).unwrap(), &small);
    assert!(first.0.iter().filter(|&&s| s > 0.5).count() > 1000, "the first mesh drew little");
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&again.0), bits(&fresh.0), "silhouette");
    assert_eq!(bits(&again.1), bits(&fresh.1), "contour");
    assert!(again.2.iter().any(|g| g.length() > 0.0));
    assert_eq!(again.2, fresh.2, "vertex gradients");
    // Outside the rectangle nothing was drawn.
    let rect = reused.drawn_rect().unwrap();
    let w = cam.width as usize;
    for (k, &s) in again.0.iter().enumerate() {
        let (i, j) = (k % w, k / w);
        if !(rect.i0..=rect.i1).contains(&i) || !(rect.j0..=rect.j1).contains(&j) {
            assert_eq!(s, 0.0, "pixel {i},{j} outside {rect:?}");
        }
    }
    assert!(rect.width() < w, "the small mesh's rectangle is the whole crop: {rect:?}");
}
