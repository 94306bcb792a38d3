//! Loaders and queries on the shipped assets, checked against the figures in `assets/README.md`.

use grasphoi::geometry::{LoadOptions, MeshBvh, TriMesh, load_mesh};
use grasphoi::math::Vec3;

pub(crate) fn asset(rel: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets").join(rel)
}

pub(crate) fn load(rel: &str) -> TriMesh {
    load_mesh(asset(rel), LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn obj_and_glb_assets_load_with_their_documented_topology() {
    // (file, faces, welded vertices, volume cm³ or None when open)
    let cases: [(&str, usize, Option<usize>, Option<f64>); 6] = [
        ("robosuite_objects/can.obj", 956, Some(480), Some(146.0)),
        ("robosuite_objects/milk.obj", 242, Some(123), Some(263.0)),
        ("robosuite_objects/lemon.obj", 528, Some(266), Some(35.0)),
        ("pybullet_objects/domino.obj", 48, Some(26), Some(8.2)),
        ("ycb_gelatin_box/009_gelatin_box.obj", 16376, None, Some(173.0)),
        ("makehuman_cc0/makehuman_hand_right.glb", 3166, Some(1596), None),
    ];
    for (file, faces, verts, volume) in cases {
        let m = load(file);
        assert_eq!(m.num_triangles(), faces, "{file} faces");
        if let Some(v) = verts {
            assert_eq!(m.num_vertices(), v, "{file} welded vertices");
        }
        match volume {
            Some(cm3) => {
                assert!(m.boundary_loops().is_empty(), "{file} should be closed");
                let got = m.signed_volume() * 1e6;
                assert!((got - cm3).abs() / cm3 < 0.02, "{file} volume {got} cm³ vs {cm3}");
            }
            None => {
                // The hand is open at the wrist: one loop of 24 edges, like MANO's.
                let loops = m.boundary_loops();
                assert_eq!(loops.len(), 1, "{file} loops");
                assert_eq!(loops[0].len(), 24, "{file} wrist loop");
                assert!(m.capped().signed_volume() > 0.0);
            }
        }
    }
    // Without welding the OBJ keeps its split seams.
    let raw = load_mesh(asset("robosuite_objects/can.obj"), LoadOptions { weld: false }).unwrap();
    assert!(raw.num_vertices() > 480);
}

#[test]
fn body_glb_applies_node_transforms_and_is_human_sized() {
    let body = load("makehuman_cc0/makehuman_body.glb");
    assert_eq!(body.num_vertices(), 13380);
    assert_eq!(body.num_triangles(), 26756);
    let ext = body.aabb().unwrap().extent();
    // 1.67 m tall, Y up.
    assert!((ext.y - 1.67).abs() < 0.02, "height {}", ext.y);
    assert!(body.boundary_loops().is_empty());
}

#[test]
fn closest_points_and_rays_on_a_real_mesh() {
    let can = load("robosuite_objects/can.obj");
    let bvh = MeshBvh::new(&can).unwrap();
    let b = can.aabb().unwrap();
    let c = b.center();
    // A ray across the can's middle, through its axis, enters and leaves through the side wall.
    let origin = Vec3::new(b.min.x - 0.1, c.y + 0.0013, c.z + 0.0021);
    let hits = bvh.all_hits(origin, Vec3::X, 1.0);
    assert_eq!(hits.len(), 2, "{hits:?}");
    assert!(hits[0].front_facing && !hits[1].front_facing);
    assert!(
        (hits[0].point.x - b.min.x).abs() < 1e-3 && (hits[1].point.x - b.max.x).abs() < 1e-3,
        "{hits:?} {b:?}"
    );
    // Closest points agree with brute force over all triangles' vertices bound.
    let p = Vec3::new(b.max.x + 0.03, c.y, c.z);
    let cp = bvh.closest_point(p);
    assert!((cp.distance - 0.03).abs() < 2e-3, "{}", cp.distance);
    let nearest_vertex = can.positions.iter().map(|v| (*v - p).length()).fold(f32::INFINITY, f32::min);
    assert!(cp.distance <= nearest_vertex + 1e-6);
}
