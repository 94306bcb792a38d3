//! Intersection volume (IV) of a hand and an object, in cm³.
//!
//! Two conventions:
//! - [`intersection_volume_cm3`] (the paper's): the common occupied volume of the two meshes on a
//!   deterministic grid of pitch `h` (5 mm by default). Voxel centres sit at `(k + ½)·h` for
//!   integer `k` on each axis of the meshes' own coordinates (no alignment to either mesh), and a
//!   voxel counts when its centre is inside both meshes by winding number (> 0.5) of the
//!   boundary-capped meshes. IV = count · h³. Any tool can reproduce the number from this rule.
//! - [`intersection_volume_obman_cm3`] (obman, GraspTTA, EasyHOI): the object's *surface-shell*
//!   voxels — the mesh subdivided until every edge is shorter than `h`, its vertices rounded to
//!   the nearest lattice point `k·h` — counted when their centre is inside the hand. It counts a
//!   shell, not the solid, so it is smaller than the paper's IV for deep penetrations.

use std::collections::BTreeSet;

use glam::IVec3;

use crate::geometry::{Aabb, TriMesh, WindingNumber};

/// The paper's voxel pitch: 5 mm.
pub const VOXEL_PITCH_M: f64 = 0.005;

const M3_TO_CM3: f64 = 1e6;

/// Voxel-centre lattice indices `k` with `(k + ½)·h` inside `[lo, hi]` on one axis.
fn centre_range(lo: f32, hi: f32, h: f64) -> std::ops::RangeInclusive<i32> {
    let first = (f64::from(lo) / h - 0.5).ceil() as i32;
    let last = (f64::from(hi) / h - 0.5).floor() as i32;
    first..=last
}

/// The paper's IV (cm³) of two meshes on the `(k + ½)·h` grid; see the module docs.
/// Boundary loops are capped for the inside test, so an open hand (wrist) still encloses volume.
pub fn intersection_volume_cm3(hand: &TriMesh, object: &TriMesh, pitch_m: f64) -> f64 {
    let (Some(a), Some(b)) = (hand.aabb(), object.aabb()) else { return 0.0 };
    let Some(common) = a.intersection(&b) else { return 0.0 };
    let hand_wn = WindingNumber::new(&hand.capped());
    let object_wn = WindingNumber::new(&object.capped());
    let count = count_centres_inside(&common, pitch_m, &hand_wn, &object_wn);
    count as f64 * pitch_m.powi(3) * M3_TO_CM3
}

fn count_centres_inside(region: &Aabb, h: f64, first: &WindingNumber, second: &WindingNumber) -> usize {
    let mut count = 0;
    for k in centre_range(region.min.z, region.max.z, h) {
        for j in centre_range(region.min.y, region.max.y, h) {
            for i in centre_range(region.min.x, region.max.x, h) {
                let p = ((glam::DVec3::new(f64::from(i), f64::from(j), f64::from(k)) + 0.5) * h).as_vec3();
                if first.is_inside(p) && second.is_inside(p) {
                    count += 1;
                }
            }
        }
    }
    count
}

/// The lattice points `k·h` of the object's surface shell: every triangle subdivided into `n²`
/// parts with `n = ⌈longest edge / h⌉` (so every new edge is at most `h`), the vertices rounded to
/// the nearest lattice point. Sorted and without repeats.
pub fn surface_shell_voxels(mesh: &TriMesh, h: f64) -> Vec<IVec3> {
    let mut set = BTreeSet::new();
    for t in 0..mesh.num_triangles() {
        let [a, b, c] = mesh.corners(t);
        let longest = (b - a).length().max((c - b).length()).max((a - c).length());
        let n = ((f64::from(longest) / h).ceil() as u32).max(1);
        for i in 0..=n {
            for j in 0..=n - i {
                let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
                let p = a + u * (b - a) + v * (c - a);
                set.insert((p.as_dvec3() / h).round().as_ivec3().to_array());
            }
        }
    }
    set.into_iter().map(IVec3::from_array).collect()
}

/// The obman-convention IV (cm³): object surface-shell voxels (see [`surface_shell_voxels`])
/// whose centre is inside the (capped) hand, times `h³`.
pub fn intersection_volume_obman_cm3(hand: &TriMesh, object: &TriMesh, pitch_m: f64) -> f64 {
    let Some(hand_box) = hand.aabb() else { return 0.0 };
    let hand_wn = WindingNumber::new(&hand.capped());
    let count = surface_shell_voxels(object, pitch_m)
        .into_iter()
        .map(|k| (k.as_dvec3() * pitch_m).as_vec3())
        .filter(|&p| hand_box.contains(p) && hand_wn.is_inside(p))
        .count();
    count as f64 * pitch_m.powi(3) * M3_TO_CM3
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use std::f64::consts::PI;

    #[test]
    fn lens_of_two_spheres() {
        // Two spheres of radius r = 5 cm with centres d = 5 cm apart share a lens of volume
        // π (4r + d)(2r − d)² / 12 = 163.6 cm³.
        let (r, d) = (5.0_f64, 5.0_f64);
        let lens = PI * (4.0 * r + d) * (2.0 * r - d).powi(2) / 12.0;
        assert!((lens - 163.62).abs() < 0.01);
        let a = TriMesh::icosphere(Vec3::new(0.011, 0.023, -0.007), 0.05, 5);
        let b = a.translated(Vec3::new(0.05, 0.0, 0.0));
        let iv = intersection_volume_cm3(&a, &b, VOXEL_PITCH_M);
        assert!((iv - lens).abs() / lens < 0.015, "IV {iv} vs lens {lens}");
        // Symmetric in its arguments.
        assert_eq!(iv, intersection_volume_cm3(&b, &a, VOXEL_PITCH_M));
        // Apart: nothing in common.
        assert_eq!(intersection_volume_cm3(&a, &a.translated(Vec3::new(0.11, 0.0, 0.0)), VOXEL_PITCH_M), 0.0);
    }

    #[test]
    fn cube_corner_in_a_sphere_is_an_octant() {
        // A sphere of radius 5 cm centred on a corner of a 10 cm cube fills one octant of itself
        // inside the cube: π r³ / 6 = 65.45 cm³.
        let r = 0.05_f32;
        let sphere = TriMesh::icosphere(Vec3::ZERO, r, 5);
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.1));
        let iv = intersection_volume_cm3(&cube, &sphere, VOXEL_PITCH_M);
        let exact = PI * 5.0_f64.powi(3) / 6.0;
        assert!((iv - exact).abs() / exact < 0.02, "IV {iv} vs {exact}");
    }

    #[test]
    fn obman_counts_surface_shell_lattice_points() {
        // A 4 cm cube with faces on lattice planes: its shell is the 9³ − 7³ = 386 lattice points
        // on its surface, exactly.
        let h = VOXEL_PITCH_M;
        let object = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.04));
        assert_eq!(surface_shell_voxels(&object, h).len(), 386);
        // A hand box containing it all (faces off the lattice): all 386 voxels count.
        let big = TriMesh::cuboid(Vec3::splat(-0.0101), Vec3::splat(0.0523));
        let iv = intersection_volume_obman_cm3(&big, &object, h);
        assert!((iv - 386.0 * 0.125).abs() < 1e-9, "{iv}");
        // A hand box covering x ≤ 2.25 cm: the face x = 0 (81 points) and four 32-point rings.
        let half = TriMesh::cuboid(Vec3::splat(-0.0101), Vec3::new(0.0225, 0.0523, 0.0523));
        let iv = intersection_volume_obman_cm3(&half, &object, h);
        assert!((iv - 209.0 * 0.125).abs() < 1e-9, "{iv}");
        // The paper's solid IV of the same pair is the full 4 cm cube's 64 cm³ (voxel centres at
        // (k + ½)h tile it exactly).
        assert!((intersection_volume_cm3(&big, &object, h) - 64.0).abs() < 1e-9);
    }

    #[test]
    fn an_open_hand_is_capped_for_volume() {
        // A cube with one face removed still encloses its volume once capped.
        let mut open = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.04));
        open.triangles.drain(2..4);
        let object = TriMesh::cuboid(Vec3::splat(0.02), Vec3::splat(0.06));
        // Common part: a 2 cm cube = 8 cm³.
        assert!((intersection_volume_cm3(&open, &object, VOXEL_PITCH_M) - 8.0).abs() < 1e-9);
    }
}
