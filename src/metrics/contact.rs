//! Penetration depth (PD), contact–penetration plausibility (CPP) and sample-level contact
//! (paper supplement, "Hand and Contact Metrics"; peers' conventions beside them).
//!
//! Every definition starts from `d(v)`, the signed distance of a hand-region vertex `v` to the
//! object, positive outside: the distance to the object's original surface, with the sign of the
//! generalized winding number of the boundary-capped object (inside when > 0.5).

use glam::Vec3;

use super::volume::CappedWinding;
use crate::geometry::{MeshBvh, MeshError, TriMesh};

/// The band of CPP, in mm: `−2 ≤ d ≤ 10` counts as plausible contact.
pub const CPP_INNER_MM: f64 = -2.0;
pub const CPP_OUTER_MM: f64 = 10.0;
/// Sample-level contact (obman/GraspTTA convention): any hand vertex inside or within 5 mm.
pub const CONTACT_TOLERANCE_MM: f64 = 5.0;

/// Signed distance from points to one mesh: unsigned distance to its surface, negative where the
/// winding number of its capped version exceeds one half.
pub struct SignedDistanceToMesh {
    surface: MeshBvh,
    inside: CappedWinding,
}

impl SignedDistanceToMesh {
    pub fn new(mesh: &TriMesh) -> Result<Self, MeshError> {
        Ok(Self { surface: MeshBvh::new(mesh)?, inside: CappedWinding::new(mesh) })
    }

    /// Signed distance of `p` in metres, positive outside.
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        let d = self.surface.closest_point(p).distance;
        if self.inside.is_inside(p) { -d } else { d }
    }

    /// The capped mesh's winding number (the sign), for the IV of the same object
    /// ([`super::volume::intersection_volume_cm3_with`]).
    pub fn capped_winding(&self) -> &CappedWinding {
        &self.inside
    }
}

/// The contact metrics of one hand region against one object.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ContactMetrics {
    /// Mean depth (mm) of the penetrating vertices (d < 0); 0 when none penetrate (paper's PD).
    pub pd_mean_mm: f64,
    /// Deepest penetration (mm) over the vertices; 0 when none (the per-sample maximum that
    /// GraspTTA and obman report).
    pub pd_max_mm: f64,
    /// 100·|{−2 ≤ d ≤ 10 mm}| / |{d ≤ 10 mm}|, 0 when the denominator is empty.
    pub cpp_percent: f64,
    /// Any vertex inside or within 5 mm of the object.
    pub contact: bool,
    /// Number of vertices inside the object.
    pub penetrating_vertices: usize,
    /// Number of vertices with −2 ≤ d ≤ 10 mm.
    pub band_vertices: usize,
    /// Number of vertices with d ≤ 10 mm.
    pub near_vertices: usize,
    /// Signed distance of every vertex, mm, in input order.
    #[serde(skip)]
    pub signed_distances_mm: Vec<f64>,
}

/// PD, CPP and sample-level contact of `hand_vertices` (the hand region, original vertices)
/// against the object that `object` measures distance to.
pub fn contact_metrics(hand_vertices: &[Vec3], object: &SignedDistanceToMesh) -> ContactMetrics {
    let d: Vec<f64> = hand_vertices.iter().map(|&v| 1000.0 * f64::from(object.signed_distance(v))).collect();
    contact_metrics_from_distances(d)
}

/// The same metrics from precomputed signed distances (mm), one per hand-region vertex.
pub fn contact_metrics_from_distances(signed_distances_mm: Vec<f64>) -> ContactMetrics {
    let d = &signed_distances_mm;
    let depths: Vec<f64> = d.iter().filter(|&&x| x < 0.0).map(|&x| -x).collect();
    let pd_mean_mm = if depths.is_empty() { 0.0 } else { depths.iter().sum::<f64>() / depths.len() as f64 };
    let pd_max_mm = depths.iter().copied().fold(0.0, f64::max);
    let band_vertices = d.iter().filter(|&&x| (CPP_INNER_MM..=CPP_OUTER_MM).contains(&x)).count();
    let near_vertices = d.iter().filter(|&&x| x <= CPP_OUTER_MM).count();
    let cpp_percent =
        if near_vertices == 0 { 0.0 } else { 100.0 * band_vertices as f64 / near_vertices as f64 };
    ContactMetrics {
        pd_mean_mm,
        pd_max_mm,
        cpp_percent,
        contact: d.iter().any(|&x| x <= CONTACT_TOLERANCE_MM),
        penetrating_vertices: depths.len(),
        band_vertices,
        near_vertices,
        signed_distances_mm,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Per-vertex analytic answer for sphere pairs: a vertex at distance ρ from the centre of a
    /// sphere of radius R has signed distance ρ − R. The meshes are fine icospheres, whose
    /// surface lies within 0.1 mm of the true sphere at this size.
    #[test]
    fn pd_and_cpp_of_sphere_pairs_match_per_vertex_analytic_values() {
        let r_obj = 0.05_f32;
        let object = TriMesh::icosphere(Vec3::ZERO, r_obj, 5);
        let sdf = SignedDistanceToMesh::new(&object).unwrap();
        for (offset, r_hand) in [(0.07_f32, 0.03_f32), (0.06, 0.02), (0.09, 0.03), (0.2, 0.02)] {
            let hand = TriMesh::icosphere(Vec3::new(offset, 0.0, 0.0), r_hand, 3);
            let m = contact_metrics(&hand.positions, &sdf);
            let analytic: Vec<f64> =
                hand.positions.iter().map(|v| 1000.0 * f64::from(v.length() - r_obj)).collect();
            let expected = contact_metrics_from_distances(analytic.clone());
            for (got, want) in m.signed_distances_mm.iter().zip(&analytic) {
                assert!((got - want).abs() < 0.15, "vertex distance {got} vs analytic {want}");
            }
            assert!(
                (m.pd_mean_mm - expected.pd_mean_mm).abs() < 0.15,
                "{offset}: {} vs {}",
                m.pd_mean_mm,
                expected.pd_mean_mm
            );
            assert!((m.pd_max_mm - expected.pd_max_mm).abs() < 0.15);
            assert_eq!(m.contact, expected.contact);
            // Vertices within 0.15 mm of a band edge could flip: allow that many.
            let edge = analytic
                .iter()
                .filter(|x| (*x + 2.0).abs() < 0.15 || (*x - 10.0).abs() < 0.15 || x.abs() < 0.15)
                .count();
            assert!(m.band_vertices.abs_diff(expected.band_vertices) <= edge);
            assert!(m.near_vertices.abs_diff(expected.near_vertices) <= edge);
        }
        // The deepest point of a hand sphere of radius 3 cm centred 7 cm away is 1 cm deep.
        let hand = TriMesh::icosphere(Vec3::new(0.07, 0.0, 0.0), 0.03, 3);
        let m = contact_metrics(&hand.positions, &sdf);
        assert!((m.pd_max_mm - 10.0).abs() < 0.15, "max depth {}", m.pd_max_mm);
        // Far apart: no penetration, no contact, CPP 0 (empty denominator).
        let far = TriMesh::icosphere(Vec3::new(0.2, 0.0, 0.0), 0.02, 3);
        let m = contact_metrics(&far.positions, &sdf);
        assert_eq!((m.pd_mean_mm, m.pd_max_mm, m.cpp_percent, m.contact), (0.0, 0.0, 0.0, false));
    }

    #[test]
    fn cpp_counts_the_band_exactly() {
        let m = contact_metrics_from_distances(vec![-5.0, -2.0, 0.0, 4.0, 10.0, 10.5, 30.0]);
        // Band {-2, 0, 4, 10} of near {-5, -2, 0, 4, 10}.
        assert_eq!((m.band_vertices, m.near_vertices), (4, 5));
        assert!((m.cpp_percent - 80.0).abs() < 1e-12);
        assert!((m.pd_mean_mm - 3.5).abs() < 1e-12 && m.pd_max_mm == 5.0);
        assert!(m.contact);
        let touching = contact_metrics_from_distances(vec![5.0, 20.0]);
        assert!(touching.contact && touching.pd_mean_mm == 0.0 && touching.cpp_percent == 100.0);
        assert!(!contact_metrics_from_distances(vec![5.01]).contact);
    }

    #[test]
    fn sign_on_an_open_mesh_comes_from_the_capped_winding_number() {
        // A hemisphere (z ≥ 0 faces of a sphere), open at the equator: points under the dome
        // are inside once capped, points above the dome and below the opening are outside.
        let sphere = TriMesh::icosphere(Vec3::ZERO, 0.05, 4);
        let mut dome = sphere.clone();
        dome.triangles.retain(|&[a, b, c]| {
            (sphere.positions[a as usize].z + sphere.positions[b as usize].z + sphere.positions[c as usize].z)
                > 0.0
        });
        assert!(!dome.boundary_loops().is_empty());
        let sdf = SignedDistanceToMesh::new(&dome).unwrap();
        let d = sdf.signed_distance(Vec3::new(0.0, 0.0, 0.02));
        assert!((d - (-0.03)).abs() < 5e-4, "under the dome: {d}");
        let d = sdf.signed_distance(Vec3::new(0.0, 0.0, 0.07));
        assert!((d - 0.02).abs() < 5e-4, "above the dome: {d}");
        let d = sdf.signed_distance(Vec3::new(0.0, 0.0, -0.02));
        assert!(d > 0.0, "below the opening: {d}");
        // The distance is to the dome itself, not to the virtual cap: 2 cm below the centre
        // the nearest dome point is on the rim, √(5² + 2²) cm away.
        assert!((d - 0.053_85).abs() < 1e-3, "to the rim: {d}");
    }
}
