//! Surface metrics: Chamfer distance and F-score between two point sets, and the paper's
//! variants over meshes (paper supplement, "Surface and alignment metrics").
//!
//! Both meshes are sampled with 10,000 area-uniform seeded points ([`SAMPLES`]). The Chamfer
//! distance is the mean of the two directed mean nearest-neighbour distances (not squared);
//! the F-score is the harmonic mean of precision (share of predicted samples within the threshold
//! of a true sample) and recall (share of true samples within the threshold of a predicted one).

use glam::Vec3;

use super::extent::{MetricsError, check_points};
use crate::geometry::TriMesh;
use crate::geometry::kdtree::KdTree;
use crate::geometry::sample::sample_surface_points;

/// Surface samples per mesh, as in the paper.
pub const SAMPLES: usize = 10_000;
/// Seeds of the prediction's and the truth's samples (fixed, so every run gives the same number).
pub const SEED_PREDICTED: u64 = 0x5eed_0001;
pub const SEED_TRUTH: u64 = 0x5eed_0002;
/// The largest coordinate magnitude [`chamfer_fscore`] accepts: differences stay below `2·10¹⁸`
/// and their squares, summed over three axes, below `1.2·10³⁷`, inside `f32` (`3.4·10³⁸`), so
/// every nearest-neighbour distance is finite, however far apart the two sets are.
pub const MAX_POINT_COORDINATE: f32 = 1e18;

/// Chamfer distance and F-score of one comparison, in the units of the input.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ShapeScores {
    /// Mean of the two directed mean nearest-neighbour distances.
    pub chamfer: f64,
    /// Mean distance from predicted samples to the nearest true sample.
    pub chamfer_predicted_to_truth: f64,
    /// Mean distance from true samples to the nearest predicted sample.
    pub chamfer_truth_to_predicted: f64,
    pub precision: f64,
    pub recall: f64,
    /// Harmonic mean of precision and recall at `threshold`; 0 when both are 0.
    pub fscore: f64,
    pub threshold: f64,
}

/// Chamfer distance and F-score at `threshold` between two point sets. An error if either is
/// empty, or has a point that is not finite or beyond [`MAX_POINT_COORDINATE`] (whose squared
/// distances would overflow `f32` into an infinite, unreportable Chamfer distance).
pub fn chamfer_fscore(
    predicted: &[Vec3],
    truth: &[Vec3],
    threshold: f64,
) -> Result<ShapeScores, MetricsError> {
    for (what, points) in [("predicted points", predicted), ("true points", truth)] {
        if points.is_empty() {
            return Err(MetricsError::NoPoints { what });
        }
        check_points(what, points, MAX_POINT_COORDINATE)?;
    }
    // One tree per set serves both directions (as the searched set and as the query order); the
    // two trees are built, and the two directions run, on two threads.
    let (predicted_tree, truth_tree) = std::thread::scope(|scope| {
        let back = scope.spawn(|| KdTree::new(truth.to_vec()));
        let forward = KdTree::new(predicted.to_vec());
        (forward, back.join().unwrap_or_else(|_| KdTree::new(truth.to_vec())))
    });
    let (forward, back) = std::thread::scope(|scope| {
        let back = scope.spawn(|| directed(&truth_tree, &predicted_tree, threshold));
        let forward = directed(&predicted_tree, &truth_tree, threshold);
        (forward, back.join().unwrap_or((f64::NAN, f64::NAN)))
    });
    Ok(scores_of(forward, back, threshold))
}

/// Mean nearest distance and share within `threshold` from every point of `order` (in the tree's
/// order: each query is seeded with the previous query's answer, so far-apart clouds cost ~10×
/// less than in sample order) to the set of `tree`.
fn directed(order: &KdTree, tree: &KdTree, threshold: f64) -> (f64, f64) {
    let mut sum = 0.0_f64;
    let mut within = 0usize;
    let mut hint = None;
    for &p in order.points() {
        let Some((d2, i)) = tree.nearest_from(p, hint) else { continue };
        hint = Some(i);
        let d = f64::from(d2.sqrt());
        sum += d;
        within += usize::from(d < threshold);
    }
    let n = order.points().len() as f64;
    (sum / n, within as f64 / n)
}

fn scores_of(
    (to_truth, precision): (f64, f64),
    (to_predicted, recall): (f64, f64),
    threshold: f64,
) -> ShapeScores {
    let fscore = if precision + recall > 0.0 { 2.0 * precision * recall / (precision + recall) } else { 0.0 };
    ShapeScores {
        chamfer: 0.5 * (to_truth + to_predicted),
        chamfer_predicted_to_truth: to_truth,
        chamfer_truth_to_predicted: to_predicted,
        precision,
        recall,
        fscore,
        threshold,
    }
}

/// The tree of a point set [`chamfer_fscore`] accepts, or its error.
fn checked_tree(what: &'static str, points: Vec<Vec3>) -> Result<KdTree, MetricsError> {
    if points.is_empty() {
        return Err(MetricsError::NoPoints { what });
    }
    check_points(what, &points, MAX_POINT_COORDINATE)?;
    Ok(KdTree::new(points))
}

/// The true side of the raw and the diameter-normalised scores ([`raw_scores_of`],
/// [`normalized_scores_of`]), prepared once: the true samples' trees in both variants (or the
/// errors those would give). It depends on the true mesh and the true origin alone, so a caller
/// scoring many predictions against one truth (the editor's re-runs) builds it once;
/// [`TrueShape::scores`] gives the same numbers and errors as the two functions, to the bit.
pub struct TrueShape {
    raw: Result<KdTree, MetricsError>,
    /// Outer: the normalisation; inner: the check of the normalised points.
    normalized: Result<Result<KdTree, MetricsError>, MetricsError>,
}

impl TrueShape {
    /// From the true samples ([`sample_pair`]'s second set) and the truth's origin.
    pub fn new(true_samples: &[Vec3], truth_origin: Vec3) -> Self {
        let raw = checked_tree("true points", true_samples.iter().map(|&x| x - truth_origin).collect());
        let normalized =
            normalize("true points", true_samples.to_vec()).map(|n| checked_tree("true points", n));
        Self { raw, normalized }
    }

    /// The raw scores at `threshold` ([`raw_scores_of`]) and the diameter-normalised ones
    /// ([`normalized_scores_of`]) of `predicted` samples against this truth; the two variants
    /// run on two threads.
    pub fn scores(
        &self,
        predicted: &[Vec3],
        predicted_origin: Vec3,
        threshold: f64,
    ) -> (Result<ShapeScores, MetricsError>, Result<ShapeScores, MetricsError>) {
        let raw = || {
            let p =
                checked_tree("predicted points", predicted.iter().map(|&x| x - predicted_origin).collect())?;
            let t = self.raw.as_ref().map_err(Clone::clone)?;
            Ok(scores_of(directed(&p, t, threshold), directed(t, &p, threshold), threshold))
        };
        let normalized = || {
            let p = normalize("predicted points", predicted.to_vec())?;
            let t = self.normalized.as_ref().map_err(Clone::clone)?;
            let p = checked_tree("predicted points", p)?;
            let t = t.as_ref().map_err(Clone::clone)?;
            Ok(scores_of(
                directed(&p, t, NORMALIZED_THRESHOLD),
                directed(t, &p, NORMALIZED_THRESHOLD),
                NORMALIZED_THRESHOLD,
            ))
        };
        std::thread::scope(|scope| {
            let n = scope.spawn(normalized);
            let r = raw();
            (r, n.join().unwrap_or_else(|_| normalized()))
        })
    }
}

/// Seeded surface samples of a predicted and a true mesh ([`SAMPLES`] each).
pub fn sample_pair(predicted: &TriMesh, truth: &TriMesh) -> (Vec<Vec3>, Vec<Vec3>) {
    (
        sample_surface_points(predicted, SAMPLES, SEED_PREDICTED),
        sample_surface_points(truth, SAMPLES, SEED_TRUTH),
    )
}

/// The raw variant: each scene is translated by its own origin (the paper uses each scene's
/// pelvis; the same translation applies to every part of that scene, so relative placement stays
/// in the metric). The paper's threshold is 5 cm.
pub fn raw_scores(
    predicted: &TriMesh,
    predicted_origin: Vec3,
    truth: &TriMesh,
    truth_origin: Vec3,
    threshold: f64,
) -> Result<ShapeScores, MetricsError> {
    raw_scores_of(&sample_pair(predicted, truth), predicted_origin, truth_origin, threshold)
}

/// [`raw_scores`] of the samples [`sample_pair`] gave.
pub fn raw_scores_of(
    (p, t): &(Vec<Vec3>, Vec<Vec3>),
    predicted_origin: Vec3,
    truth_origin: Vec3,
    threshold: f64,
) -> Result<ShapeScores, MetricsError> {
    let p: Vec<Vec3> = p.iter().map(|&x| x - predicted_origin).collect();
    let t: Vec<Vec3> = t.iter().map(|&x| x - truth_origin).collect();
    chamfer_fscore(&p, &t, threshold)
}

/// The diameter-normalised variant for object shape: each sample set is centred on its own
/// minimal enclosing sphere and divided by that sphere's diameter, then compared at a threshold
/// of 0.05 (of the diameter) as in the paper. Scores are in diameters.
pub fn normalized_scores(predicted: &TriMesh, truth: &TriMesh) -> Result<ShapeScores, MetricsError> {
    normalized_scores_of(sample_pair(predicted, truth))
}

/// [`normalized_scores`] of the samples [`sample_pair`] gave.
pub fn normalized_scores_of((p, t): (Vec<Vec3>, Vec<Vec3>)) -> Result<ShapeScores, MetricsError> {
    chamfer_fscore(&normalize("predicted points", p)?, &normalize("true points", t)?, NORMALIZED_THRESHOLD)
}

/// The threshold of the diameter-normalised F-score: 0.05 of the diameter.
const NORMALIZED_THRESHOLD: f64 = 0.05;

/// A sample set centred on its minimal enclosing sphere and divided by its diameter.
fn normalize(what: &'static str, pts: Vec<Vec3>) -> Result<Vec<Vec3>, MetricsError> {
    check_points(what, &pts, MAX_POINT_COORDINATE)?;
    let (c, r) = enclosing_sphere(&pts).ok_or(MetricsError::NoPoints { what })?;
    if r > 0.0 {
        Ok(pts.into_iter().map(|x| (x - c) / (2.0 * r)).collect())
    } else {
        Err(MetricsError::NoExtent { what })
    }
}

/// The centroid-aligned variant: each sample set loses its own centroid translation, keeping
/// rotation and scale (the paper's standalone comparison, threshold 2 cm).
pub fn centroid_aligned_scores(
    predicted: &TriMesh,
    truth: &TriMesh,
    threshold: f64,
) -> Result<ShapeScores, MetricsError> {
    let (p, t) = sample_pair(predicted, truth);
    let center = |pts: Vec<Vec3>| {
        let c = pts.iter().copied().sum::<Vec3>() / pts.len().max(1) as f32;
        pts.into_iter().map(|x| x - c).collect::<Vec<_>>()
    };
    chamfer_fscore(&center(p), &center(t), threshold)
}

/// The minimal enclosing sphere of a point set (centre, radius), by Welzl's algorithm in its
/// iterative move-to-front form over the points in a fixed shuffled order. `None` when empty.
pub fn enclosing_sphere(points: &[Vec3]) -> Option<(Vec3, f32)> {
    if points.is_empty() {
        return None;
    }
    let mut pts: Vec<glam::DVec3> = points.iter().map(|p| p.as_dvec3()).collect();
    let mut rng = crate::math::Rng::new(0xba11);
    for i in (1..pts.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        pts.swap(i, j);
    }
    // The sphere of a small core set, grown by the points it leaves out until it holds all of
    // them: the smallest sphere of a subset that holds every point is the smallest sphere of the
    // whole set. The plain incremental pass over all points restarts on nearly every point of a
    // round cloud (all near the boundary: ~85 ms for 10,000 samples of a ball); this one runs it
    // on a few hundred.
    let eps = 1e-9;
    let inside = |c: glam::DVec3, r: f64, p: glam::DVec3| (p - c).length() <= r * (1.0 + eps) + eps;
    const CORE: usize = 256;
    const ADD: usize = 64;
    let mut core: Vec<glam::DVec3> = pts[..pts.len().min(CORE)].to_vec();
    let (mut c, mut r) = (pts[0], 0.0);
    // A few rounds suffice (three or four on round clouds); the bound only guards against
    // rounding keeping a point a hair outside, which the final radius then covers.
    for _ in 0..64 {
        (c, r) = incremental_sphere(&core, inside);
        let mut outside: Vec<(f64, glam::DVec3)> =
            pts.iter().filter(|&&p| !inside(c, r, p)).map(|&p| ((p - c).length(), p)).collect();
        if outside.is_empty() {
            return Some((c.as_vec3(), r as f32));
        }
        outside.sort_by(|a, b| b.0.total_cmp(&a.0));
        core.splice(0..0, outside.into_iter().take(ADD).map(|(_, p)| p));
    }
    let r = pts.iter().map(|&p| (p - c).length()).fold(r, f64::max);
    Some((c.as_vec3(), r as f32))
}

/// The smallest sphere holding `pts` by the incremental (Welzl, iterative) construction; exact
/// for any order, fast for a shuffled one.
fn incremental_sphere(
    pts: &[glam::DVec3],
    inside: impl Fn(glam::DVec3, f64, glam::DVec3) -> bool,
) -> (glam::DVec3, f64) {
    let (mut c, mut r) = (pts[0], 0.0);
    for i in 1..pts.len() {
        if inside(c, r, pts[i]) {
            continue;
        }
        (c, r) = (pts[i], 0.0);
        for j in 0..i {
            if inside(c, r, pts[j]) {
                continue;
            }
            (c, r) = sphere2(pts[i], pts[j]);
            for k in 0..j {
                if inside(c, r, pts[k]) {
                    continue;
                }
                (c, r) = sphere3(pts[i], pts[j], pts[k]);
                for l in 0..k {
                    if !inside(c, r, pts[l]) {
                        (c, r) = sphere4(pts[i], pts[j], pts[k], pts[l]);
                    }
                }
            }
        }
    }
    (c, r)
}

fn sphere2(a: glam::DVec3, b: glam::DVec3) -> (glam::DVec3, f64) {
    let c = 0.5 * (a + b);
    (c, (a - c).length())
}

/// The smallest sphere through three points: their circumcircle (or the widest pair's sphere
/// when they are nearly collinear).
fn sphere3(a: glam::DVec3, b: glam::DVec3, c: glam::DVec3) -> (glam::DVec3, f64) {
    let (ab, ac) = (b - a, c - a);
    let n = ab.cross(ac);
    let denom = 2.0 * n.length_squared();
    if denom < 1e-24 {
        let cands = [sphere2(a, b), sphere2(a, c), sphere2(b, c)];
        return cands.into_iter().max_by(|x, y| x.1.total_cmp(&y.1)).unwrap_or((a, 0.0));
    }
    let center = a + (ac.length_squared() * n.cross(ab) + ab.length_squared() * ac.cross(n)) / denom;
    // If the circumcentre lies outside the triangle a pair's sphere may be smaller and still hold all three.
    for (p, q, o) in [(a, b, c), (a, c, b), (b, c, a)] {
        let (m, r) = sphere2(p, q);
        if (o - m).length() <= r * (1.0 + 1e-12) {
            return (m, r);
        }
    }
    (center, (a - center).length())
}

/// The smallest sphere holding four points, with all four on it (the circumsphere) unless a
/// smaller sphere through three of them already holds the fourth.
fn sphere4(a: glam::DVec3, b: glam::DVec3, c: glam::DVec3, d: glam::DVec3) -> (glam::DVec3, f64) {
    let mut best: Option<(glam::DVec3, f64)> = None;
    for (p, q, r, o) in [(a, b, c, d), (a, b, d, c), (a, c, d, b), (b, c, d, a)] {
        let (m, rad) = sphere3(p, q, r);
        if (o - m).length() <= rad * (1.0 + 1e-12) && best.is_none_or(|(_, br)| rad < br) {
            best = Some((m, rad));
        }
    }
    if let Some(s) = best {
        return s;
    }
    let (ab, ac, ad) = (b - a, c - a, d - a);
    let det = ab.dot(ac.cross(ad));
    if det.abs() < 1e-24 {
        return sphere3(a, b, c);
    }
    let center = a
        + (ab.length_squared() * ac.cross(ad)
            + ac.length_squared() * ad.cross(ab)
            + ad.length_squared() * ab.cross(ac))
            / (2.0 * det);
    (center, (a - center).length())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enclosing_sphere_of_sphere_samples() {
        let s = TriMesh::icosphere(Vec3::new(1.0, -2.0, 0.5), 0.3, 3);
        let (c, r) = enclosing_sphere(&s.positions).unwrap();
        assert!((c - Vec3::new(1.0, -2.0, 0.5)).length() < 1e-4, "centre {c}");
        assert!((r - 0.3).abs() < 1e-4, "radius {r}");
        let tet = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z, Vec3::splat(0.2)];
        let (c, r) = enclosing_sphere(&tet).unwrap();
        for p in tet {
            assert!((p - c).length() <= r + 1e-5);
        }
        // Two far points: the sphere is their diameter sphere.
        let (c, r) =
            enclosing_sphere(&[Vec3::ZERO, Vec3::new(2.0, 0.0, 0.0), Vec3::new(1.0, 0.1, 0.0)]).unwrap();
        assert!((c - Vec3::X).length() < 1e-6 && (r - 1.0).abs() < 1e-6);
    }

    #[test]
    fn chamfer_of_concentric_spheres_is_the_radius_gap() {
        // Concentric spheres of radii 5 cm and 6 cm: every nearest-neighbour distance is about
        // 1 cm (a little more, by the sample spacing on the other surface).
        let a = TriMesh::icosphere(Vec3::ZERO, 0.05, 5);
        let b = TriMesh::icosphere(Vec3::ZERO, 0.06, 5);
        let s = raw_scores(&a, Vec3::ZERO, &b, Vec3::ZERO, 0.005).unwrap();
        assert!((s.chamfer - 0.01).abs() < 0.0006, "chamfer {}", s.chamfer);
        assert_eq!(s.fscore, 0.0, "nothing within 5 mm");
        let s = raw_scores(&a, Vec3::ZERO, &b, Vec3::ZERO, 0.012).unwrap();
        assert!(s.fscore > 0.99, "everything within 12 mm: {}", s.fscore);
        // Identical surfaces sampled with different seeds: for independent uniform samples of
        // density λ the mean nearest-neighbour distance is 1/(2√λ); here λ = 10⁴/(4π·25 cm²),
        // so 0.89 mm, and the share farther than 2 mm is exp(−λπ·0.04 cm²) ≈ 2 %.
        let s = raw_scores(&a, Vec3::ZERO, &a, Vec3::ZERO, 0.002).unwrap();
        assert!((s.chamfer - 0.000_89).abs() < 0.000_1 && s.fscore > 0.96, "{s:?}");
        // Normalisation removes scale and position: the two spheres become the same shape.
        let moved = b.translated(Vec3::new(0.3, 0.0, 0.0));
        // Same spacing argument in diameter units: 1/(2√(10⁴/π)) = 0.0089.
        let s = normalized_scores(&a, &moved).unwrap();
        assert!((s.chamfer - 0.0089).abs() < 0.001 && s.fscore > 0.99, "{s:?}");
        // Centroid alignment removes translation only: the radius gap remains.
        let s = centroid_aligned_scores(&a, &moved, 0.02).unwrap();
        assert!((s.chamfer - 0.01).abs() < 0.0006, "{s:?}");
    }

    #[test]
    fn far_apart_sets_give_a_large_finite_chamfer_and_bad_points_an_error() {
        // Two unit squares' corners 10¹⁷ apart: every distance is 10¹⁷ (to f32 precision), finite.
        let square = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(1.0, 1.0, 0.0)];
        let far: Vec<Vec3> = square.iter().map(|&p| p + Vec3::new(1e17, 0.0, 0.0)).collect();
        let s = chamfer_fscore(&square, &far, 0.005).unwrap();
        assert!(s.chamfer.is_finite() && (s.chamfer / 1e17 - 1.0).abs() < 1e-6, "{s:?}");
        assert_eq!((s.fscore, s.precision, s.recall), (0.0, 0.0, 0.0));
        // Beyond the limit, or not finite: an error naming the set, never a number.
        let beyond: Vec<Vec3> = square.iter().map(|&p| p + Vec3::new(1e20, 0.0, 0.0)).collect();
        let err = chamfer_fscore(&square, &beyond, 0.005).unwrap_err();
        assert!(matches!(err, MetricsError::OutOfRange { what: "true points", index: 0, .. }), "{err}");
        let nan = [Vec3::new(f32::NAN, 0.0, 0.0)];
        assert!(matches!(chamfer_fscore(&nan, &square, 0.005), Err(MetricsError::OutOfRange { .. })));
        assert!(matches!(chamfer_fscore(&[], &square, 0.005), Err(MetricsError::NoPoints { .. })));
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    #[test]
    #[ignore = "timing, run with --release --ignored --nocapture"]
    fn chamfer_timing() {
        let a = TriMesh::icosphere(Vec3::ZERO, 0.05, 4);
        let b = TriMesh::icosphere(Vec3::new(0.1, 0.0, 0.0), 0.02, 4);
        let t = std::time::Instant::now();
        let (p, q) = sample_pair(&a, &b);
        let sampled = t.elapsed();
        let t = std::time::Instant::now();
        let tree = KdTree::new(q.clone());
        let built = t.elapsed();
        let t = std::time::Instant::now();
        let s: f32 = p.iter().map(|&x| tree.nearest_distance(x)).sum();
        eprintln!("sample {sampled:?}, build {built:?}, 10k queries {:?} ({s})", t.elapsed());
    }
}
