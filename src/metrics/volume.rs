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
//!
//! Both are bounded by the hand, not the object: the solid IV visits only the common part of the
//! two bounding boxes, and the obman shell is built only where it can land in the hand's box
//! ([`surface_shell_voxels_near`]), so a kilometre mesh, or an object read in millimetres, costs
//! what the hand covers. Coordinates beyond [`MAX_COORDINATE_M`] and lattices beyond
//! [`MAX_GRID_POINTS`] (a hand in the wrong unit) are [`MetricsError`]s (see [`super::extent`]).

use glam::{DVec3, IVec3, Vec3};

use super::extent::{MAX_COORDINATE_M, MAX_GRID_POINTS, MetricsError, check_points};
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
///
/// Only the common part of the two bounding boxes is visited, so the cost is bounded by the
/// hand's box whatever the object's size. Coordinates beyond [`MAX_COORDINATE_M`], and a lattice
/// over that common box of more than [`MAX_GRID_POINTS`] points (a hand in millimetres), are
/// errors.
pub fn intersection_volume_cm3(hand: &TriMesh, object: &TriMesh, pitch_m: f64) -> Result<f64, MetricsError> {
    let Some(common) = common_region(hand, object, pitch_m)? else { return Ok(0.0) };
    let count = count_centres_inside(
        &common,
        pitch_m,
        &WindingNumber::new(&hand.capped()),
        &WindingNumber::new(&object.capped()),
    );
    Ok(count as f64 * pitch_m.powi(3) * M3_TO_CM3)
}

/// The winding number of a mesh's boundary-capped version: the inside test of both IVs and of
/// [`super::contact::SignedDistanceToMesh`], built once per mesh where several metrics of it
/// are taken (the `_with` variants).
pub struct CappedWinding(WindingNumber);

impl CappedWinding {
    pub fn new(mesh: &TriMesh) -> Self {
        Self(WindingNumber::new(&mesh.capped()))
    }

    pub fn winding(&self) -> &WindingNumber {
        &self.0
    }

    /// The inside test of the metrics: winding number above one half
    /// ([`WindingNumber::is_inside_coarse_first`]).
    pub fn is_inside(&self, p: Vec3) -> bool {
        self.0.is_inside_coarse_first(p)
    }
}

/// [`intersection_volume_cm3`] with the capped winding numbers already built (`hand_wn` of
/// `hand`, `object_wn` of `object`): the same number and errors.
pub fn intersection_volume_cm3_with(
    hand: &TriMesh,
    object: &TriMesh,
    hand_wn: &CappedWinding,
    object_wn: &CappedWinding,
    pitch_m: f64,
) -> Result<f64, MetricsError> {
    let Some(common) = common_region(hand, object, pitch_m)? else { return Ok(0.0) };
    let count = count_centres_inside(&common, pitch_m, &hand_wn.0, &object_wn.0);
    Ok(count as f64 * pitch_m.powi(3) * M3_TO_CM3)
}

/// The common part of the two boxes, checked (coordinates, lattice size); `None` when the boxes
/// do not meet.
fn common_region(hand: &TriMesh, object: &TriMesh, pitch_m: f64) -> Result<Option<Aabb>, MetricsError> {
    check_points("hand", &hand.positions, MAX_COORDINATE_M)?;
    check_points("object", &object.positions, MAX_COORDINATE_M)?;
    let (Some(a), Some(b)) = (hand.aabb(), object.aabb()) else { return Ok(None) };
    let Some(common) = a.intersection(&b) else { return Ok(None) };
    check_grid(&common, pitch_m)?;
    Ok(Some(common))
}

/// The number of voxel centres of `region` at pitch `h`, an error above [`MAX_GRID_POINTS`].
fn check_grid(region: &Aabb, h: f64) -> Result<(), MetricsError> {
    let count = |lo: f32, hi: f32| {
        let r = centre_range(lo, hi, h);
        u64::try_from(i64::from(*r.end()) - i64::from(*r.start()) + 1).unwrap_or(0)
    };
    let (min, max) = (region.min, region.max);
    let points = count(min.x, max.x) * count(min.y, max.y) * count(min.z, max.z);
    if points > MAX_GRID_POINTS {
        return Err(MetricsError::GridTooLarge {
            extent_m: region.extent().to_array(),
            pitch_m: h,
            points,
            limit: MAX_GRID_POINTS,
        });
    }
    Ok(())
}

fn count_centres_inside(region: &Aabb, h: f64, first: &WindingNumber, second: &WindingNumber) -> usize {
    let mut count = 0;
    for k in centre_range(region.min.z, region.max.z, h) {
        for j in centre_range(region.min.y, region.max.y, h) {
            for i in centre_range(region.min.x, region.max.x, h) {
                let p = ((glam::DVec3::new(f64::from(i), f64::from(j), f64::from(k)) + 0.5) * h).as_vec3();
                if first.is_inside_coarse_first(p) && second.is_inside_coarse_first(p) {
                    count += 1;
                }
            }
        }
    }
    count
}

/// The lattice points `k·h` of the object's surface shell: every triangle subdivided into `n²`
/// parts with `n = ⌈longest edge / h⌉` (so every new edge is at most `h`), the vertices rounded to
/// the nearest lattice point. Sorted and without repeats. Its size grows with the object's area
/// over `h²`; the IV uses [`surface_shell_voxels_near`], bounded by the hand.
pub fn surface_shell_voxels(mesh: &TriMesh, h: f64) -> Vec<IVec3> {
    shell_voxels(mesh, h, None)
}

/// The part of [`surface_shell_voxels`] near `region`: every shell lattice point whose position
/// `k·h` lies in `region` is in it (with perhaps a few just outside), and the work is bounded by
/// the part of each triangle within `region` padded by `h`, not by the triangle.
///
/// A subdivision vertex `p` rounds to a lattice point within `h/2` of it on each axis, so only the
/// vertices within `h` of `region` (the pad also covers `f32` rounding) can land inside. They are
/// those with barycentric indices `(i, j)` (`p = a + (i/n)(b − a) + (j/n)(c − a)`) in the
/// triangle's preimage of the padded box: its `u = i/n` range is that of the triangle
/// `{u, v ≥ 0, u + v ≤ 1}` clipped by the box's six half-planes (Sutherland–Hodgman on `(u, v)`),
/// and for each `i` the `j` range is where the line `v ↦ p` crosses the box on all three axes.
/// Both ranges are widened by one index; the vertices visited are computed exactly as in the full
/// shell, so the points inside `region` are the same.
pub fn surface_shell_voxels_near(mesh: &TriMesh, h: f64, region: &Aabb) -> Vec<IVec3> {
    shell_voxels(mesh, h, Some(region))
}

fn shell_voxels(mesh: &TriMesh, h: f64, region: Option<&Aabb>) -> Vec<IVec3> {
    // Every visited lattice point, then sorted without repeats.
    let mut set = Vec::new();
    for t in 0..mesh.num_triangles() {
        let [a, b, c] = mesh.corners(t);
        let longest = (b - a).length().max((c - b).length()).max((a - c).length());
        let n = ((f64::from(longest) / h).ceil() as u32).max(1);
        let mut add = |i: u32, j: u32| {
            let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
            let p = a + u * (b - a) + v * (c - a);
            set.push((p.as_dvec3() / h).round().as_ivec3().to_array());
        };
        let Some(region) = region else {
            for i in 0..=n {
                for j in 0..=n - i {
                    add(i, j);
                }
            }
            continue;
        };
        let Some(window) = TriangleWindow::new([a, b, c], n, h, region) else { continue };
        let Some(rows) = window.i_range() else { continue };
        for i in rows {
            if let Some(js) = window.j_range(i) {
                for j in js {
                    add(i, j);
                }
            }
        }
    }
    set.sort_unstable();
    set.dedup();
    set.into_iter().map(IVec3::from_array).collect()
}

/// The barycentric index window of one subdivided triangle inside a padded box (f64).
struct TriangleWindow {
    a: DVec3,
    e1: DVec3,
    e2: DVec3,
    lo: DVec3,
    hi: DVec3,
    n: u32,
}

impl TriangleWindow {
    /// `None` when the triangle's box misses the box `region` padded by `h` (and rounding).
    fn new([a, b, c]: [Vec3; 3], n: u32, h: f64, region: &Aabb) -> Option<Self> {
        let scale =
            [a, b, c, region.min, region.max].iter().map(|p| p.abs().max_element()).fold(0.0, f32::max);
        let pad = h + 64.0 * f64::from(f32::EPSILON) * f64::from(scale);
        let (lo, hi) = (region.min.as_dvec3() - pad, region.max.as_dvec3() + pad);
        let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
        let (tri_lo, tri_hi) = (a.min(b).min(c), a.max(b).max(c));
        if tri_hi.cmplt(lo).any() || tri_lo.cmpgt(hi).any() {
            return None;
        }
        Some(Self { a, e1: b - a, e2: c - a, lo, hi, n })
    }

    /// The `i` (u = i/n) of the triangle's part inside the padded box, widened by one; `None`
    /// when the triangle misses the box.
    fn i_range(&self) -> Option<std::ops::RangeInclusive<u32>> {
        let mut poly = vec![(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)];
        for axis in 0..3 {
            let (a, e1, e2) = (self.a[axis], self.e1[axis], self.e2[axis]);
            // a + u e1 + v e2 ≥ lo and ≤ hi, as f(u, v) ≥ 0.
            poly = clip(&poly, |(u, v)| a + u * e1 + v * e2 - self.lo[axis]);
            poly = clip(&poly, |(u, v)| self.hi[axis] - (a + u * e1 + v * e2));
        }
        if poly.is_empty() {
            return None;
        }
        let (u_min, u_max) =
            poly.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(u, _)| (lo.min(u), hi.max(u)));
        let n = f64::from(self.n);
        let first = ((u_min * n).floor() - 1.0).clamp(0.0, n) as u32;
        let last = ((u_max * n).ceil() + 1.0).clamp(0.0, n) as u32;
        Some(first..=last)
    }

    /// The `j` of row `i` inside the padded box, widened by one; `None` when there are none.
    fn j_range(&self, i: u32) -> Option<std::ops::RangeInclusive<u32>> {
        let n = f64::from(self.n);
        let last_j = f64::from(self.n - i);
        let u = f64::from(i as f32 / self.n as f32);
        let (mut from, mut to) = (0.0_f64, last_j);
        for axis in 0..3 {
            let start = self.a[axis] + u * self.e1[axis];
            let step = self.e2[axis] / n;
            let (lo, hi) = (self.lo[axis], self.hi[axis]);
            if step == 0.0 {
                if start < lo || start > hi {
                    return None;
                }
                continue;
            }
            let (x, y) = ((lo - start) / step, (hi - start) / step);
            from = from.max(x.min(y).floor() - 1.0);
            to = to.min(x.max(y).ceil() + 1.0);
        }
        (from <= to).then(|| from.clamp(0.0, last_j) as u32..=to.clamp(0.0, last_j) as u32)
    }
}

/// One Sutherland–Hodgman step: the part of the convex polygon `poly` where `f ≥ 0` (`f` affine).
fn clip(poly: &[(f64, f64)], f: impl Fn((f64, f64)) -> f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(poly.len() + 1);
    for (k, &p) in poly.iter().enumerate() {
        let q = poly[(k + 1) % poly.len()];
        let (fp, fq) = (f(p), f(q));
        if fp >= 0.0 {
            out.push(p);
        }
        if (fp >= 0.0) != (fq >= 0.0) {
            let t = fp / (fp - fq);
            out.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
        }
    }
    out
}

/// The obman-convention IV (cm³): object surface-shell voxels (see [`surface_shell_voxels`])
/// whose centre is inside the (capped) hand, times `h³`. Only the shell near the hand's box is
/// built ([`surface_shell_voxels_near`]), so the cost is bounded by the hand; the same errors as
/// [`intersection_volume_cm3`], the lattice limit applying to the hand's box.
pub fn intersection_volume_obman_cm3(
    hand: &TriMesh,
    object: &TriMesh,
    pitch_m: f64,
) -> Result<f64, MetricsError> {
    let Some(hand_box) = shell_region(hand, object, pitch_m)? else { return Ok(0.0) };
    Ok(count_shell_inside(object, pitch_m, &hand_box, &WindingNumber::new(&hand.capped())))
}

/// [`intersection_volume_obman_cm3`] with the hand's capped winding number already built: the
/// same number and errors.
pub fn intersection_volume_obman_cm3_with(
    hand: &TriMesh,
    object: &TriMesh,
    hand_wn: &CappedWinding,
    pitch_m: f64,
) -> Result<f64, MetricsError> {
    let Some(hand_box) = shell_region(hand, object, pitch_m)? else { return Ok(0.0) };
    Ok(count_shell_inside(object, pitch_m, &hand_box, &hand_wn.0))
}

/// The hand's box, checked; `None` when the object's box is farther than a pitch from it.
fn shell_region(hand: &TriMesh, object: &TriMesh, pitch_m: f64) -> Result<Option<Aabb>, MetricsError> {
    check_points("hand", &hand.positions, MAX_COORDINATE_M)?;
    check_points("object", &object.positions, MAX_COORDINATE_M)?;
    let Some(hand_box) = hand.aabb() else { return Ok(None) };
    let Some(object_box) = object.aabb() else { return Ok(None) };
    if hand_box.expanded(pitch_m as f32).intersection(&object_box).is_none() {
        return Ok(None);
    }
    check_grid(&hand_box, pitch_m)?;
    Ok(Some(hand_box))
}

fn count_shell_inside(object: &TriMesh, pitch_m: f64, hand_box: &Aabb, hand_wn: &WindingNumber) -> f64 {
    let count = surface_shell_voxels_near(object, pitch_m, hand_box)
        .into_iter()
        .map(|k| (k.as_dvec3() * pitch_m).as_vec3())
        .filter(|&p| hand_box.contains(p) && hand_wn.is_inside_coarse_first(p))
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
        let iv = intersection_volume_cm3(&a, &b, VOXEL_PITCH_M).unwrap();
        assert!((iv - lens).abs() / lens < 0.015, "IV {iv} vs lens {lens}");
        // Symmetric in its arguments.
        assert_eq!(iv, intersection_volume_cm3(&b, &a, VOXEL_PITCH_M).unwrap());
        // Apart: nothing in common.
        assert_eq!(
            intersection_volume_cm3(&a, &a.translated(Vec3::new(0.11, 0.0, 0.0)), VOXEL_PITCH_M).unwrap(),
            0.0
        );
    }

    #[test]
    fn cube_corner_in_a_sphere_is_an_octant() {
        // A sphere of radius 5 cm centred on a corner of a 10 cm cube fills one octant of itself
        // inside the cube: π r³ / 6 = 65.45 cm³.
        let r = 0.05_f32;
        let sphere = TriMesh::icosphere(Vec3::ZERO, r, 5);
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.1));
        let iv = intersection_volume_cm3(&cube, &sphere, VOXEL_PITCH_M).unwrap();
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
        let iv = intersection_volume_obman_cm3(&big, &object, h).unwrap();
        assert!((iv - 386.0 * 0.125).abs() < 1e-9, "{iv}");
        // A hand box covering x ≤ 2.25 cm: the face x = 0 (81 points) and four 32-point rings.
        let half = TriMesh::cuboid(Vec3::splat(-0.0101), Vec3::new(0.0225, 0.0523, 0.0523));
        let iv = intersection_volume_obman_cm3(&half, &object, h).unwrap();
        assert!((iv - 209.0 * 0.125).abs() < 1e-9, "{iv}");
        // The paper's solid IV of the same pair is the full 4 cm cube's 64 cm³ (voxel centres at
        // (k + ½)h tile it exactly).
        assert!((intersection_volume_cm3(&big, &object, h).unwrap() - 64.0).abs() < 1e-9);
    }

    #[test]
    fn an_open_hand_is_capped_for_volume() {
        // A cube with one face removed still encloses its volume once capped.
        let mut open = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(0.04));
        open.triangles.drain(2..4);
        let object = TriMesh::cuboid(Vec3::splat(0.02), Vec3::splat(0.06));
        // Common part: a 2 cm cube = 8 cm³.
        assert!((intersection_volume_cm3(&open, &object, VOXEL_PITCH_M).unwrap() - 8.0).abs() < 1e-9);
    }

    #[test]
    fn the_shell_near_a_box_is_the_full_shell_there() {
        // Triangles of many sizes and slants against boxes that cut them anywhere: the lattice
        // points inside each box are the same from the bounded and the full shell.
        let h = VOXEL_PITCH_M;
        let objects = [
            TriMesh::icosphere(Vec3::new(0.0031, -0.0117, 0.0213), 0.047, 2),
            TriMesh::cuboid(Vec3::new(-0.0213, 0.0017, -0.0391), Vec3::new(0.0787, 0.0431, 0.0123)),
            TriMesh::icosphere(Vec3::ZERO, 0.3, 0),
        ];
        let boxes = [
            Aabb { min: Vec3::new(-0.01, -0.02, 0.0), max: Vec3::new(0.03, 0.01, 0.05) },
            Aabb { min: Vec3::new(0.04, -0.1, -0.1), max: Vec3::new(0.2, 0.1, 0.1) },
            Aabb { min: Vec3::splat(-0.0013), max: Vec3::splat(0.0012) },
            Aabb { min: Vec3::new(0.2, 0.15, -0.05), max: Vec3::new(0.31, 0.25, 0.07) },
        ];
        for object in &objects {
            let full = surface_shell_voxels(object, h);
            for region in &boxes {
                let inside = |v: &Vec<IVec3>| -> Vec<IVec3> {
                    v.iter().copied().filter(|k| region.contains((k.as_dvec3() * h).as_vec3())).collect()
                };
                let near = surface_shell_voxels_near(object, h, region);
                assert!(near.len() <= full.len());
                assert_eq!(inside(&near), inside(&full), "{region:?}");
            }
        }
    }

    #[test]
    fn a_kilometre_object_costs_what_the_hand_covers() {
        // A 1 km cube (12 triangles of n ≈ 2.8·10⁵ each: ~10¹¹ shell vertices in all) against a
        // hand box around its corner: only the shell near the hand is built. The corner's shell
        // lattice points inside the hand: the 11³ − 10³ = 331 points of [0, 10]³ with a zero
        // coordinate, as in the 4 cm cube test.
        let h = VOXEL_PITCH_M;
        let object = TriMesh::cuboid(Vec3::ZERO, Vec3::splat(1000.0));
        let hand = TriMesh::cuboid(Vec3::splat(-0.0101), Vec3::splat(0.0523));
        let t = std::time::Instant::now();
        let iv = intersection_volume_obman_cm3(&hand, &object, h).unwrap();
        assert!((iv - 331.0 * 0.125).abs() < 1e-9, "{iv}");
        // The solid IV visits only the common box: the hand's part inside, a 5.23 cm cube.
        let solid = intersection_volume_cm3(&hand, &object, h).unwrap();
        assert!((solid - 10.0_f64.powi(3) * 0.125).abs() < 1e-9, "{solid}");
        assert!(t.elapsed().as_secs() < 30, "{:?}", t.elapsed());
    }

    #[test]
    fn out_of_range_coordinates_and_huge_hands_are_errors() {
        let h = VOXEL_PITCH_M;
        let hand = TriMesh::icosphere(Vec3::ZERO, 0.05, 2);
        let far = hand.translated(Vec3::new(1e20, 0.0, 0.0));
        for iv in [intersection_volume_cm3(&hand, &far, h), intersection_volume_obman_cm3(&hand, &far, h)] {
            assert!(matches!(iv, Err(MetricsError::OutOfRange { what: "object", .. })), "{iv:?}");
        }
        // A hand and an object in millimetres (a 10 cm ball read as 100 m): too many voxels.
        let mm = TriMesh::icosphere(Vec3::ZERO, 50.0, 2);
        assert!(matches!(intersection_volume_cm3(&mm, &mm, h), Err(MetricsError::GridTooLarge { .. })));
        assert!(matches!(intersection_volume_obman_cm3(&mm, &mm, h), Err(MetricsError::GridTooLarge { .. })));
    }
}
