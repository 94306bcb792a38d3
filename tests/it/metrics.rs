//! Metrics on real asset pairs: a grasped object moved into and out of the hand.

use grasphoi::geometry::TriMesh;
use grasphoi::math::Vec3;
use grasphoi::metrics::{hand_object_report, intersection_volume_cm3};

use crate::geometry::load;

#[test]
fn moving_the_object_through_the_hand_changes_the_metrics_as_expected() {
    let hand = load("makehuman_cc0/makehuman_hand_right.glb");
    let lemon = load("robosuite_objects/lemon.obj");
    // Centre the lemon on the palm's bounding-box centre: deep penetration.
    let hb = hand.aabb().unwrap();
    let lb = lemon.aabb().unwrap();
    let inside = lemon.translated(hb.center() - lb.center());
    let deep = hand_object_report(&hand, &inside).unwrap();
    // Move it far away: nothing.
    let far = inside.translated(Vec3::new(1.0, 0.0, 0.0));
    let none = hand_object_report(&hand, &far).unwrap();
    assert_eq!((none.iv_cm3, none.iv_obman_cm3, none.pd_mean_mm, none.cpp_percent), (0.0, 0.0, 0.0, 0.0));
    assert!(!none.contact);
    assert!(none.chamfer_mm > 900.0, "a metre apart: {}", none.chamfer_mm);
    assert!(deep.contact);
    // IV can never exceed the smaller volume.
    let lemon_cm3 = lemon.signed_volume() * 1e6;
    assert!(deep.iv_cm3 <= lemon_cm3 * 1.05, "{} vs lemon {lemon_cm3}", deep.iv_cm3);
    assert_eq!(deep.hand_vertices, hand.num_vertices());
    assert_eq!(deep.object_faces, lemon.num_triangles());
    // PD max is at least PD mean.
    assert!(deep.pd_max_mm >= deep.pd_mean_mm);
}

#[test]
fn iv_of_nested_spheres_is_the_inner_volume() {
    // A 2 cm sphere entirely inside a 6 cm one: IV is the small sphere's volume (33.5 cm³).
    let big = TriMesh::icosphere(Vec3::new(0.003, -0.002, 0.001), 0.06, 5);
    let small = TriMesh::icosphere(Vec3::new(0.01, 0.0, 0.0), 0.02, 5);
    let exact = 4.0 / 3.0 * std::f64::consts::PI * 8.0;
    let iv = intersection_volume_cm3(&big, &small, 0.005).unwrap();
    assert!((iv - exact).abs() / exact < 0.05, "{iv} vs {exact}");
}
