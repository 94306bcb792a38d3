//! Geometry benchmarks: hierarchical winding-number queries and the object SDF grid build, on
//! the bundled object assets and on a 20k-face icosphere.
//!
//! `cargo bench --bench geometry`; sample sizes are small so the whole file runs in about a minute.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;
use grasphoi::geometry::{LoadOptions, SdfGrid, SdfGridOptions, TriMesh, WindingNumber, load_mesh};
use grasphoi::math::Rng;

fn asset(rel: &str) -> TriMesh {
    let path = format!("{}/assets/{rel}", env!("CARGO_MANIFEST_DIR"));
    load_mesh(&path, LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

/// The meshes benchmarked: two real assets and the level-5 icosphere (20,480 faces).
fn meshes() -> Vec<(&'static str, TriMesh)> {
    vec![
        ("gelatin_box", asset("ycb_gelatin_box/009_gelatin_box.obj")),
        ("soccerball", asset("pybullet_objects/soccerball.obj")),
        ("icosphere20k", TriMesh::icosphere(Vec3::ZERO, 0.05, 5)),
    ]
}

/// `n` seeded points uniform in the mesh's bounding box padded by a quarter of its size.
fn query_points(mesh: &TriMesh, n: usize) -> Vec<Vec3> {
    let b = mesh.aabb().expect("non-empty mesh");
    let pad = 0.25 * b.extent().max_element();
    let (lo, hi) = (b.min - pad, b.max + pad);
    let mut rng = Rng::new(7);
    (0..n)
        .map(|_| {
            Vec3::new(
                rng.uniform(f64::from(lo.x), f64::from(hi.x)) as f32,
                rng.uniform(f64::from(lo.y), f64::from(hi.y)) as f32,
                rng.uniform(f64::from(lo.z), f64::from(hi.z)) as f32,
            )
        })
        .collect()
}

fn winding(c: &mut Criterion) {
    const N: usize = 20_000;
    let mut g = c.benchmark_group("winding_query");
    g.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    g.throughput(Throughput::Elements(N as u64));
    for (name, mesh) in meshes() {
        let points = query_points(&mesh, N);
        for beta in [2.0f32, 2.5, 3.0] {
            let wn = WindingNumber::with_accuracy(&mesh, beta);
            g.bench_with_input(
                BenchmarkId::new(format!("{name}/beta{beta}"), mesh.num_triangles()),
                &points,
                |b, pts| b.iter(|| pts.iter().map(|&p| wn.query(black_box(p))).sum::<f64>()),
            );
        }
    }
    g.finish();
    // All cores, at the default accuracy.
    let mut g = c.benchmark_group("winding_query_many");
    g.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(2));
    let mesh = TriMesh::icosphere(Vec3::ZERO, 0.05, 5);
    let points = query_points(&mesh, 100_000);
    g.throughput(Throughput::Elements(points.len() as u64));
    let wn = WindingNumber::new(&mesh);
    g.bench_function("icosphere20k", |b| b.iter(|| wn.query_many(black_box(&points))));
    g.finish();
}

fn sdf_grid(c: &mut Criterion) {
    let mut g = c.benchmark_group("sdf_grid_build_64");
    g.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    let mut all = meshes();
    // An open mesh: its signs take a winding number at every node.
    all.push(("mug_open", asset("pybullet_objects/mug.obj")));
    for (name, mesh) in all {
        g.bench_with_input(BenchmarkId::new(name, mesh.num_triangles()), &mesh, |b, m| {
            b.iter(|| SdfGrid::build(black_box(m), SdfGridOptions::default()).expect("valid mesh"))
        });
    }
    g.finish();
}

criterion_group!(benches, winding, sdf_grid);
criterion_main!(benches);
