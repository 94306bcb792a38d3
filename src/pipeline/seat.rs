//! Stage 9, occlusion-aware seating (paper Eq. 6, S2.5 "Occlusion-aware seating").
//!
//! The object is scaled by `N > 0` about the camera origin, `V ← N V`: every vertex slides along
//! its own camera ray, so the projection (and the silhouette fit of stage 6) is unchanged while
//! metric size and depth change together.
//!
//! **Pairs** (stage 8, every hand with at least `min_pairs` pairs), the paper's Eq. 6:
//! `E(N) = mean over pairs (N z(o_j) − z(h_i))² + λ L_pen(N)`.
//! 1. `c` = median of `z(h_i) / z(o_j)`.
//! 2. First pass, `λ = 0`: a four-level coarse-to-fine grid over `N ∈ [0.2 c, 5 c]`.
//! 3. The hand-region vertices of every contacting hand are checked against the seated object:
//!    `S_N(p) = N S_1(p / N)` (paper Eq. S5) from the caller's [`SdfGrid`] of the unscaled object,
//!    so nothing is rebuilt per sample. If the deepest vertex is more than 2 mm inside, a second
//!    four-level pass over `[0.5 N₁, 1.6 N₁]` minimises `E` with `λ = 20` and
//!    `L_pen(N) = mean of S_N(p)² over the hand-region vertices p inside the object` (m², zero
//!    when none is inside) — the supplement's "mean squared depth of hand vertices inside the
//!    object", read literally. The alternative reading, a mean over *all* hand vertices (outside
//!    ones counting zero), is continuous in `N` but diluted by the ~1600 vertices of a MakeHuman
//!    hand, so at `λ = 20` it hardly pushes the object out: on ten noise-free synthetic scenes
//!    (stage 8's pairs of the true grasp) it seats 0.5–1.9 % short of the truth, the literal
//!    reading 0.1–1.9 % (nine of ten within 0.3 %). The literal penalty jumps as vertices enter
//!    and leave the object, which a grid search tolerates.
//! 4. **Our addition, the trimmed pass.** The pairs whose two points lie within
//!    [`SeatConfig::contact_gate_mm`] (5 mm) of each other at the `N` so found are kept, and with at
//!    least three of them a four-level grid over `[0.97 N, 1.03 N]` minimises their mean squared
//!    depth residual alone. Stage 8 pairs every palmar hand vertex over the object, touching or
//!    not, and the hovering ones (most of them: a palm around a can touches along a line) bias
//!    Eq. 6 toward the camera; the penetration term of the second pass then stops the object a
//!    few millimetres inside the hand. The pairs that touch at that `N` are the grasp's contacts,
//!    and their residual is zero at the true depth. On six noise-free synthetic scenes (can,
//!    lemon, ball, milk, gelatin box, mug) the paper's passes seat 0.12–0.27 % short (2–5 mm at
//!    2 m), the trimmed pass 0.0–0.24 % short (the mug, whose handle's pairs pull it 2.4 % short,
//!    stays there). The same distance gates the refinement's contact term (`pipeline::contact_gate`).
//! 5. **Our addition, the size anchor.** Every pass (first, second, trimmed) minimises
//!    `E(N) + λ_s z̄² (ln N)²` ([`SeatConfig::size_anchor`], `z̄` the mean object depth of the
//!    pairs, or of the palm vertices), so that a relative change of size costs what the same
//!    relative depth change of every pair would, times `λ_s`. Why: the silhouette stage already
//!    gives the object its metric size (the depth map gauged to the body, Eq. S3–S4) within about
//!    1 %, and seating only has contact as evidence, which is one-sided. The fingers of an
//!    estimated hand are open (WiLoR's, or the noise presets' half-open blend and twist), so the
//!    pairs of the fingers wrapped over the object's near side hover in front of it; Eq. 6 then
//!    pulls the object toward the camera (smaller, `N < 1`), and the penetration pass can only
//!    push it further from the fingers (smaller or nearer again). Measured on the tuning scenes of
//!    `tests/it/accuracy.rs` (`paper` preset, 8 objects × 2 seeds): without the anchor, seating
//!    changes the silhouette stage's size by a median −3.5 % (to −10 %) and the object's centre
//!    relative to the wrist is 55 mm off the truth; with `λ_s = 4`, by −0.8 % and 14 mm. The
//!    contact the anchor no longer forces is made by the refinement moving the hand
//!    (`pipeline::contact_gate`: fingers and palm closed onto the surface).
//!
//! **Nearest surface** (no hand has enough pairs): the palm vertices `p_k` of the fallback hands
//! stand in for the pairs, with the data term `mean_k S_N(p_k)²`, the squared distance from each
//! palm vertex to the seated surface (signed; zero when the palm touches). `c` is the median of
//! `z(p_k) / z(q_k)` with `q_k = p_k − S_1(p_k) ∇S_1 / |∇S_1|` the nearest surface point at `N = 1`.
//! (The depth component of that distance alone would be flat in `N` for a palm touching the
//! object's side, where the nearest point is beside it rather than behind it.) The
//! penetration check and second pass are the same. When some hands have pairs and others do not,
//! the pairs decide `N` and the fallback hands' vertices enter only the penetration term.
//!
//! **Grid search.** Each level evaluates [`GRID_SAMPLES`] = 21 samples evenly spaced in `log N`
//! over its interval; the next level spans ±1 sample step around the best sample (clamped to the
//! first level's interval). Over `[0.2c, 5c]` the steps are 16 %, 1.6 %, 0.16 % and 0.016 % of
//! `N`; over `[0.5N₁, 1.6N₁]` they are a third of that. Each pass costs 84 evaluations; the
//! penetration pass's evaluations are one trilinear lookup per hand-region vertex.

use glam::Vec3;

use super::config::SeatConfig;
use super::pairs::PairsOutput;
use super::{StageError, StageId, Warning};
use crate::body::BodyModel;
use crate::body::BodyPose;
use crate::geometry::{SdfGrid, TriMesh};

/// Samples per level of the coarse-to-fine grid.
pub const GRID_SAMPLES: usize = 21;

/// What seating works on: the placed object, its signed distance and the pairs of stage 8.
#[derive(Clone, Copy, Debug)]
pub struct SeatInputs<'a> {
    pub model: &'a BodyModel,
    /// The body pose after hand assembly (stage 2).
    pub pose: &'a BodyPose,
    /// The placed object in the camera frame (`N = 1`).
    pub object_camera: &'a TriMesh,
    /// The signed distance of `object_camera` itself, built once by the caller
    /// (`SdfGrid::build(object_camera, …)`) and shared with the refinement.
    pub sdf: &'a SdfGrid,
    pub pairs: &'a PairsOutput,
}

/// What seating decided.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SeatOutput {
    /// The scale about the camera origin the object is seated at (`N*`): the search's choice, or
    /// the caller's fixed N. Every diagnostic below is computed at this N.
    pub n: f64,
    /// What the grid search found, recorded when the caller fixed `n` instead (an editor's edit);
    /// `None` when `n` is the search's own choice. See [`SeatOutput::searched_n`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub n_searched: Option<f64>,
    /// True when `n` was fixed by the caller rather than searched.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub n_from_edit: bool,
    /// The depth-ratio centre of the first pass's range.
    pub c: f64,
    /// The first pass's solution `N₁`.
    pub n_first: f64,
    /// True when the first pass penetrated deeper than the threshold and the second pass ran.
    pub second_pass: bool,
    /// True when the palm vertices' nearest-surface distance replaced the pairs.
    pub nearest_surface: bool,
    pub pairs_used: usize,
    /// Pairs the trimmed pass kept (0 when it did not run); with a fixed N, the pairs whose two
    /// points lie within [`SeatConfig::contact_gate_mm`] of each other at that N.
    pub trimmed_pairs: usize,
    pub palm_vertices_used: usize,
    /// Hand-region vertices checked for penetration.
    pub hand_vertices: usize,
    /// RMS of the data term's residual (pair depth residual, or palm–surface distance), m: at
    /// `N = 1` (the placement before seating), at `N₁`, and at `N*`.
    pub residual_rms_m_initial: f64,
    pub residual_rms_m_first: f64,
    pub residual_rms_m: f64,
    /// Deepest hand-region vertex inside the object (mm, 0 when none is inside): at `N = 1`,
    /// at `N₁`, and at `N*`.
    pub max_penetration_mm_initial: f64,
    pub max_penetration_mm_first: f64,
    pub max_penetration_mm: f64,
    /// The object at `N*`, camera frame.
    #[serde(skip)]
    pub seated: TriMesh,
}

impl SeatOutput {
    /// The N the grid search found (the one used unless the caller fixed another).
    pub fn searched_n(&self) -> f64 {
        self.n_searched.unwrap_or(self.n)
    }
}

/// `mesh` scaled by `n` about the camera origin: every vertex slides along its own camera ray
/// (`V ← N V`). The one implementation of the seating (and of `s_o`'s) scaling, so every place
/// that shows a seated or refined object agrees with the pipeline bit for bit.
pub fn scaled_about_camera(mesh: &TriMesh, n: f64) -> TriMesh {
    mesh.transformed(&glam::Affine3A::from_scale(Vec3::splat(n as f32)))
}

/// Coarse-to-fine search of `f` over `[lo, hi]` (`0 < lo ≤ hi`), evenly spaced in `log N`.
/// Returns the best `N` and its value.
pub fn grid_search(lo: f64, hi: f64, levels: u32, mut f: impl FnMut(f64) -> f64) -> (f64, f64) {
    let (x, v) = coarse_to_fine(lo.ln(), hi.ln(), levels, |x| f(x.exp()));
    if v.is_finite() { (x.exp(), v) } else { (lo.max(hi.min(1.0)), v) }
}

/// [`grid_search`] evenly spaced in `x` itself (`lo ≤ hi`, any sign): the same levels and
/// samples, for a search over an offset rather than a scale (`pipeline::keyframe_fix`'s seating
/// along a direction). On an objective that is nowhere finite it returns the point of
/// `[lo, hi]` nearest 0.
pub fn grid_search_linear(lo: f64, hi: f64, levels: u32, f: impl FnMut(f64) -> f64) -> (f64, f64) {
    let (x, v) = coarse_to_fine(lo, hi, levels, f);
    if v.is_finite() { (x, v) } else { (lo.max(hi.min(0.0)), v) }
}

/// The shared search: [`GRID_SAMPLES`] samples per level over `[la, lb]`, the next level ±1
/// step around the best (clamped to the first level's interval). Returns the best `x` and its
/// value (infinite when no sample was finite).
fn coarse_to_fine(la: f64, lb: f64, levels: u32, mut f: impl FnMut(f64) -> f64) -> (f64, f64) {
    let (mut a, mut b) = (la, lb);
    let mut best = (la, f64::INFINITY);
    for _ in 0..levels.max(1) {
        let step = (b - a) / (GRID_SAMPLES - 1) as f64;
        let mut level_best = (a, f64::INFINITY);
        for i in 0..GRID_SAMPLES {
            let x = a + step * i as f64;
            let v = f(x);
            // NaN never wins; ties keep the earlier (smaller) sample.
            if v < level_best.1 {
                level_best = (x, v);
            }
        }
        if level_best.1 < best.1 {
            best = level_best;
        }
        if step <= 0.0 || !level_best.1.is_finite() {
            break;
        }
        a = (level_best.0 - step).max(la);
        b = (level_best.0 + step).min(lb);
    }
    best
}

/// Deepest penetration (m, ≥ 0) and the mean of `S_N(p)²` over the points of `points` inside
/// the object scaled by `n` (0 when none is).
fn penetration(sdf: &SdfGrid, points: &[Vec3], n: f64) -> (f64, f64) {
    let s = n as f32;
    penetration_by(points, |p| sdf.scaled_value(p, s))
}

/// Deepest penetration (m, ≥ 0) and the mean squared depth over the points of `points` inside
/// the object whose signed distance is `value` (0 when none is): the `L_pen` of Eq. 6 for any
/// placement of the object.
pub fn penetration_by(points: &[Vec3], value: impl Fn(Vec3) -> f32) -> (f64, f64) {
    if points.is_empty() {
        return (0.0, 0.0);
    }
    let (mut max, mut sum, mut inside) = (0.0_f64, 0.0_f64, 0usize);
    for &p in points {
        let d = f64::from(-value(p)).max(0.0);
        max = max.max(d);
        sum += d * d;
        inside += usize::from(d > 0.0);
    }
    (max, if inside > 0 { sum / inside as f64 } else { 0.0 })
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 { v[m] } else { 0.5 * (v[m - 1] + v[m]) })
}

/// Runs the stage. With `fixed_n` (an editor's edit) the search still runs, so its choice is
/// recorded in [`SeatOutput::n_searched`], but the object is seated at `fixed_n` and every
/// diagnostic describes that N.
pub fn seat_object(
    inputs: &SeatInputs<'_>,
    fixed_n: Option<f64>,
    config: &SeatConfig,
    warnings: &mut Vec<Warning>,
) -> Result<SeatOutput, StageError> {
    let SeatInputs { model, pose, object_camera, sdf, pairs } = *inputs;
    let err = |message: String| StageError::input(StageId::Seat, message);
    if let Some(n) = fixed_n
        && !(n.is_finite() && n > 0.0)
    {
        return Err(err(format!("the seating depth N must be > 0, got {n}")));
    }
    let mut warn = |message: String| warnings.push(Warning { stage: StageId::Seat, message });
    object_camera.sanity_check().map_err(|e| StageError::mesh(StageId::Seat, "object mesh", e))?;
    let valid_range = |lo: f64, hi: f64| lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi;
    if !valid_range(config.range_lo, config.range_hi) || !valid_range(config.second_lo, config.second_hi) {
        return Err(err(format!(
            "search ranges must be positive and ordered: [{}, {}] and [{}, {}]",
            config.range_lo, config.range_hi, config.second_lo, config.second_hi
        )));
    }
    if let (Some(obj), grid) = (object_camera.aabb(), sdf.bounds())
        && !(grid.contains(obj.min) && grid.contains(obj.max))
    {
        warn("the object SDF grid does not cover the object mesh: was it built from another mesh?".into());
    }
    let levels = config.grid_levels.max(1);

    let skel = model.forward(pose);
    let mut pair_points: Vec<(Vec3, Vec3)> = Vec::new(); // (o_j, h_i)
    let mut palm: Vec<Vec3> = Vec::new();
    let mut hand: Vec<Vec3> = Vec::new();
    let mut dropped = 0usize;
    let mut buffer = Vec::new();
    for h in &pairs.hands {
        model.posed_vertices_of(&skel, &model.hand_region(h.side), &mut buffer);
        hand.extend(buffer.iter().copied().filter(|p| p.is_finite()));
        for &(hv, o) in &h.pairs {
            let (Some(o), true) = (o.at(&object_camera.positions), (hv as usize) < model.num_vertices())
            else {
                return Err(err(format!(
                    "hand {} ({}): pair ({hv}, object vertices {:?}) names a vertex that does not exist",
                    h.entry,
                    h.side.name(),
                    o.vertices
                )));
            };
            let h = model.posed_vertex(&skel, hv as usize);
            if o.z > 1e-6 && h.z > 1e-6 && h.is_finite() {
                pair_points.push((o, h));
            } else {
                dropped += 1;
            }
        }
        if h.nearest_surface {
            for &v in &h.palm_vertices {
                if (v as usize) < model.num_vertices() {
                    let p = model.posed_vertex(&skel, v as usize);
                    if p.is_finite() && p.z > 1e-6 {
                        palm.push(p);
                    }
                }
            }
        }
    }
    if dropped > 0 {
        warn(format!("{dropped} pair(s) with a vertex at or behind the camera plane were ignored"));
    }
    // (z(o_j), z(h_i)) of each pair: what Eq. 6 compares.
    let pair_depths: Vec<(f64, f64)> =
        pair_points.iter().map(|(o, h)| (f64::from(o.z), f64::from(h.z))).collect();
    let nearest_surface = pair_depths.is_empty();
    let unseated = |warn: &mut dyn FnMut(String), why: &str| {
        let n = fixed_n.unwrap_or(1.0);
        if fixed_n.is_none() {
            warn(format!("{why}: the object stays at N = 1"));
        } else {
            warn(format!("{why}: nothing to search, the object is seated at the given N"));
        }
        let (pen_initial, _) = penetration(sdf, &hand, 1.0);
        let (pen, _) = penetration(sdf, &hand, n);
        SeatOutput {
            n,
            n_searched: fixed_n.map(|_| 1.0),
            n_from_edit: fixed_n.is_some(),
            c: 1.0,
            n_first: 1.0,
            second_pass: false,
            nearest_surface: false,
            pairs_used: 0,
            trimmed_pairs: 0,
            palm_vertices_used: 0,
            hand_vertices: hand.len(),
            residual_rms_m_initial: 0.0,
            residual_rms_m_first: 0.0,
            residual_rms_m: 0.0,
            max_penetration_mm_initial: 1e3 * pen_initial,
            max_penetration_mm_first: 1e3 * pen_initial,
            max_penetration_mm: 1e3 * pen,
            seated: if fixed_n.is_some() {
                scaled_about_camera(object_camera, n)
            } else {
                object_camera.clone()
            },
        }
    };
    if pairs.hands.is_empty() {
        return Ok(unseated(&mut warn, "no contacting hand"));
    }
    if nearest_surface && palm.is_empty() {
        return Ok(unseated(&mut warn, "no usable pair and no palm vertex in front of the camera"));
    }

    // The data term and c.
    let data = |n: f64| -> f64 {
        if nearest_surface {
            let s = n as f32;
            palm.iter().map(|&p| f64::from(sdf.scaled_value_and_gradient(p, s).value).powi(2)).sum::<f64>()
                / palm.len() as f64
        } else {
            pair_depths.iter().map(|&(zo, zh)| (n * zo - zh).powi(2)).sum::<f64>() / pair_depths.len() as f64
        }
    };
    let ratios: Vec<f64> = if nearest_surface {
        palm.iter()
            .filter_map(|&p| {
                let (v, g) = sdf.value_and_gradient(p);
                let q = p - v * g.normalize_or_zero();
                (q.z > 1e-6 && q.is_finite()).then(|| f64::from(p.z) / f64::from(q.z))
            })
            .collect()
    } else {
        pair_depths.iter().map(|&(zo, zh)| zh / zo).collect()
    };
    let c = median(ratios).filter(|c| c.is_finite() && *c > 0.0).unwrap_or_else(|| {
        warn("no finite depth ratio: the search is centred on N = 1".into());
        1.0
    });

    // Our size anchor, λ_s z̄² (ln N)²: in the data term's units (m²), a relative size change
    // costs what the same relative depth change of every pair would.
    let z_mean = if nearest_surface {
        palm.iter().map(|p| f64::from(p.z)).sum::<f64>() / palm.len().max(1) as f64
    } else {
        pair_depths.iter().map(|&(zo, _)| zo).sum::<f64>() / pair_depths.len() as f64
    };
    let anchor_weight = config.size_anchor * z_mean * z_mean;
    let anchor = |n: f64| if anchor_weight > 0.0 { anchor_weight * n.ln().powi(2) } else { 0.0 };
    let objective = |n: f64| data(n) + anchor(n);

    // First pass.
    let (n_first, _) = grid_search(config.range_lo * c, config.range_hi * c, levels, &objective);
    let (pen_first, _) = penetration(sdf, &hand, n_first);
    let mut n = n_first;
    let second_pass = 1e3 * pen_first > config.penetration_mm;
    if second_pass {
        let w = config.penetration_weight;
        (n, _) = grid_search(config.second_lo * n_first, config.second_hi * n_first, levels, |n| {
            objective(n) + w * penetration(sdf, &hand, n).1
        });
    }
    // Our trimmed pass: the pairs that touch at the paper's N decide it again.
    let gate = (config.contact_gate_mm * 1e-3) as f32;
    let touching = |n: f64| -> Vec<(f64, f64)> {
        let s = n as f32;
        pair_points
            .iter()
            .zip(&pair_depths)
            .filter(|((o, h), _)| (s * *o - *h).length() <= gate)
            .map(|(_, d)| *d)
            .collect()
    };
    let mut trimmed_pairs = 0;
    if config.contact_gate_mm > 0.0 && !nearest_surface {
        let kept = touching(n);
        if kept.len() >= config.trim_min_pairs.max(1) as usize {
            let r = config.trim_range.clamp(0.0, 0.5);
            let trimmed = |n: f64| {
                kept.iter().map(|&(zo, zh)| (n * zo - zh).powi(2)).sum::<f64>() / kept.len() as f64
                    + anchor(n)
            };
            (n, _) = grid_search((1.0 - r) * n, (1.0 + r) * n, levels, trimmed);
            trimmed_pairs = kept.len();
        }
    }
    if !n.is_finite() || n <= 0.0 {
        return Err(err(format!("the search ended at a non-positive or non-finite N = {n}")));
    }
    let n_searched = fixed_n.map(|_| n);
    if let Some(fixed) = fixed_n {
        n = fixed;
        if config.contact_gate_mm > 0.0 && !nearest_surface {
            trimmed_pairs = touching(n).len();
        }
    }
    let (pen_initial, _) = penetration(sdf, &hand, 1.0);
    let (pen_final, _) = penetration(sdf, &hand, n);
    Ok(SeatOutput {
        n,
        n_searched,
        n_from_edit: fixed_n.is_some(),
        c,
        n_first,
        second_pass,
        nearest_surface,
        pairs_used: pair_depths.len(),
        trimmed_pairs,
        palm_vertices_used: if nearest_surface { palm.len() } else { 0 },
        hand_vertices: hand.len(),
        residual_rms_m_initial: data(1.0).sqrt(),
        residual_rms_m_first: data(n_first).sqrt(),
        residual_rms_m: data(n).sqrt(),
        max_penetration_mm_initial: 1e3 * pen_initial,
        max_penetration_mm_first: 1e3 * pen_first,
        max_penetration_mm: 1e3 * pen_final,
        seated: scaled_about_camera(object_camera, n),
    })
}

#[cfg(test)]
mod tests {
    use std::time::Instant;

    use super::*;
    use crate::geometry::{SdfGridOptions, SurfacePoint};
    use crate::pipeline::config::PairsConfig;
    use crate::pipeline::pairs::tests::{fixture, pairs_of};
    use crate::pipeline::pairs::{HandPairs, PairsOutput};

    /// The stage with its own search, on the fixture's body pose.
    fn seat_searched(
        fx: &crate::pipeline::pairs::tests::Fixture,
        object: &TriMesh,
        sdf: &SdfGrid,
        pairs: &PairsOutput,
        config: &SeatConfig,
        warnings: &mut Vec<Warning>,
    ) -> Result<SeatOutput, StageError> {
        let inputs =
            SeatInputs { model: &fx.model, pose: &fx.scene.body_pose, object_camera: object, sdf, pairs };
        seat_object(&inputs, None, config, warnings)
    }

    /// The paper's seating with our trimmed pass, without the size anchor: what recovers a
    /// wrongly scaled object from contact alone.
    fn paper() -> SeatConfig {
        SeatConfig { size_anchor: 0.0, ..SeatConfig::default() }
    }

    fn scaled(mesh: &TriMesh, f: f32) -> TriMesh {
        TriMesh { positions: mesh.positions.iter().map(|&p| f * p).collect(), ..mesh.clone() }
    }

    #[test]
    fn grid_search_finds_a_minimum_to_grid_precision() {
        let mut calls = 0;
        let (n, v) = grid_search(0.2, 5.0, 4, |n| {
            calls += 1;
            (n - 1.37).powi(2)
        });
        assert_eq!(calls, 4 * GRID_SAMPLES);
        assert!((n / 1.37 - 1.0).abs() < 2e-4, "{n}");
        assert!(v < 1e-7);
        // At the range's edge, and on a flat or NaN objective: stays in range, finite.
        let (n, _) = grid_search(0.5, 2.0, 4, |n| -n);
        assert!((n - 2.0).abs() < 1e-9, "{n}");
        let (n, _) = grid_search(0.5, 2.0, 4, |_| f64::NAN);
        assert!((0.5..=2.0).contains(&n));
        let (n, _) = grid_search(3.0, 3.0, 4, |n| n);
        assert!((n - 3.0).abs() < 1e-9);
    }

    #[test]
    fn seating_recovers_the_true_depth_within_two_percent() {
        let fx = fixture();
        let s = &fx.scene;
        let config = paper();
        for f in [0.8_f32, 1.25] {
            let object = scaled(&s.object_camera, f);
            let mut warnings = Vec::new();
            let pairs = pairs_of(fx, &object, &s.object_mask, &mut warnings);
            assert!(!pairs.hands[0].nearest_surface && pairs.hands[0].pairs.len() >= 3);
            let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
            let t = Instant::now();
            let out = seat_searched(fx, &object, &sdf, &pairs, &config, &mut warnings).unwrap();
            let ms = 1e3 * t.elapsed().as_secs_f64();
            eprintln!(
                "f = {f}: seated in {ms:.1} ms (debug build): {out:?}",
                out = SeatOutput { seated: TriMesh::default(), ..out.clone() }
            );
            assert!(warnings.is_empty(), "{warnings:?}");
            let recovered = out.n * f64::from(f);
            assert!((recovered - 1.0).abs() < 0.02, "f = {f}: N = {} → N f = {recovered}", out.n);
            assert!(!out.nearest_surface && out.pairs_used == pairs.hands[0].pairs.len());
            // The first pass is the least-squares minimiser of Eq. 6 with λ = 0, to grid precision.
            let skel = fx.model.forward(&s.body_pose);
            let (mut num, mut den) = (0.0, 0.0);
            for &(h, o) in &pairs.hands[0].pairs {
                let (zh, zo) = (
                    f64::from(fx.model.posed_vertex(&skel, h as usize).z),
                    f64::from(o.at(&object.positions).unwrap().z),
                );
                (num, den) = (num + zo * zh, den + zo * zo);
            }
            assert!((out.n_first / (num / den) - 1.0).abs() < 1e-3, "{} vs {}", out.n_first, num / den);
            assert!((out.c * f64::from(f) - 1.0).abs() < 0.05, "c = {}", out.c);
            assert!(out.residual_rms_m < out.residual_rms_m_initial && out.residual_rms_m < 0.05);
            assert!(out.max_penetration_mm < 5.0, "{}", out.max_penetration_mm);
            let k = 7;
            assert!((out.seated.positions[k] - out.n as f32 * object.positions[k]).length() < 1e-6);
            // The projection is unchanged.
            let (a, b) = (
                s.camera.project(object.positions[k]).unwrap(),
                s.camera.project(out.seated.positions[k]).unwrap(),
            );
            assert!((a - b).length() < 1e-3);
        }
    }

    /// With the size anchor each pass minimises `E(N) + λ_s z̄² (ln N)²`: the answer is that
    /// objective's minimiser (checked against a dense scan), between the paper's N and 1, and
    /// nearer 1 the larger `λ_s`.
    #[test]
    fn the_size_anchor_holds_the_silhouette_size_by_its_weight() {
        let fx = fixture();
        let s = &fx.scene;
        let f = 1.25_f32;
        let object = scaled(&s.object_camera, f);
        let mut warnings = Vec::new();
        let pairs = pairs_of(fx, &object, &s.object_mask, &mut warnings);
        let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
        let free = seat_searched(fx, &object, &sdf, &pairs, &paper(), &mut warnings).unwrap();
        assert!((free.n * f64::from(f) - 1.0).abs() < 0.02, "{}", free.n);
        let skel = fx.model.forward(&s.body_pose);
        let depths: Vec<(f64, f64)> = pairs.hands[0]
            .pairs
            .iter()
            .map(|&(h, o)| {
                (
                    f64::from(o.at(&object.positions).unwrap().z),
                    f64::from(fx.model.posed_vertex(&skel, h as usize).z),
                )
            })
            .collect();
        let z_mean = depths.iter().map(|d| d.0).sum::<f64>() / depths.len() as f64;
        let mut last = free.n;
        for lambda in [1.0, 4.0, 16.0] {
            let config = SeatConfig { size_anchor: lambda, trim_range: 0.0, ..paper() };
            let out = seat_searched(fx, &object, &sdf, &pairs, &config, &mut warnings).unwrap();
            // The first pass's objective, scanned densely in log N.
            let objective = |n: f64| {
                depths.iter().map(|&(zo, zh)| (n * zo - zh).powi(2)).sum::<f64>() / depths.len() as f64
                    + lambda * z_mean * z_mean * n.ln().powi(2)
            };
            let best = (0..=20_000)
                .map(|i| (0.5f64.ln() + i as f64 * (2.0f64.ln() - 0.5f64.ln()) / 20_000.0).exp())
                .min_by(|a, b| objective(*a).total_cmp(&objective(*b)))
                .unwrap();
            assert!((out.n_first / best - 1.0).abs() < 1e-3, "λ {lambda}: {} vs {best}", out.n_first);
            assert!(out.n > last && out.n < 1.0, "λ {lambda}: N {} after {last}", out.n);
            last = out.n;
        }
    }

    #[test]
    fn a_fixed_n_is_used_and_every_diagnostic_describes_it() {
        let fx = fixture();
        let s = &fx.scene;
        let object = &s.object_camera;
        let mut warnings = Vec::new();
        let pairs = pairs_of(fx, object, &s.object_mask, &mut warnings);
        let sdf = SdfGrid::build(object, SdfGridOptions::default()).unwrap();
        let inputs = SeatInputs {
            model: &fx.model,
            pose: &s.body_pose,
            object_camera: object,
            sdf: &sdf,
            pairs: &pairs,
        };
        let config = paper();
        let searched = seat_object(&inputs, None, &config, &mut warnings).unwrap();
        assert_eq!(
            (searched.n_searched, searched.n_from_edit, searched.searched_n()),
            (None, false, searched.n)
        );
        // 4 % nearer the camera: the can moves into the hand in front of it, and the record
        // must say so.
        let fixed = 0.96 * searched.n;
        let out = seat_object(&inputs, Some(fixed), &config, &mut warnings).unwrap();
        assert_eq!((out.n, out.n_searched, out.n_from_edit), (fixed, Some(searched.n), true));
        assert_eq!(out.searched_n(), searched.n);
        assert_eq!(out.seated, scaled_about_camera(object, fixed));
        assert!(
            out.residual_rms_m > searched.residual_rms_m,
            "{} vs {}",
            out.residual_rms_m,
            searched.residual_rms_m
        );
        assert!(
            out.max_penetration_mm > searched.max_penetration_mm + 1.0,
            "{} vs {}",
            out.max_penetration_mm,
            searched.max_penetration_mm
        );
        // The penetration is that of the hand against the object seated at the fixed N.
        let skel = fx.model.forward(&s.body_pose);
        let mut hand = Vec::new();
        fx.model.posed_vertices_of(&skel, &fx.model.hand_region(pairs.hands[0].side), &mut hand);
        let deepest = hand
            .iter()
            .map(|&p| -sdf.scaled_value_and_gradient(p, fixed as f32).value)
            .fold(0.0f32, f32::max);
        assert!((out.max_penetration_mm - 1e3 * f64::from(deepest)).abs() < 1e-6);
        // Fewer pairs touch at the wrong depth than at the searched one.
        assert!(
            out.trimmed_pairs < searched.trimmed_pairs,
            "{} vs {}",
            out.trimmed_pairs,
            searched.trimmed_pairs
        );
        // The search's own answer given as the fixed N reproduces the search's record but for the flag.
        let same = seat_object(&inputs, Some(searched.n), &config, &mut warnings).unwrap();
        assert_eq!(
            SeatOutput {
                n_searched: None,
                n_from_edit: false,
                trimmed_pairs: searched.trimmed_pairs,
                ..same
            },
            searched
        );
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = seat_object(&inputs, Some(bad), &config, &mut warnings).unwrap_err();
            assert!(e.to_string().contains("seating depth N"), "{e}");
        }
    }

    #[test]
    fn a_penetrating_first_pass_runs_the_second_pass_and_reduces_penetration() {
        let fx = fixture();
        let s = &fx.scene;
        let object = &s.object_camera;
        let mut warnings = Vec::new();
        let good = pairs_of(fx, object, &s.object_mask, &mut warnings);
        // Wrong pairs: every palmar hand vertex paired with the object's deepest vertex, so the
        // first pass pulls the whole can toward the camera until its back reaches the hand.
        let deepest = (0..object.num_vertices() as u32)
            .max_by(|&a, &b| object.positions[a as usize].z.total_cmp(&object.positions[b as usize].z))
            .unwrap();
        let bad = PairsOutput {
            hands: vec![HandPairs {
                pairs: good.hands[0].pairs.iter().map(|&(h, _)| (h, SurfacePoint::vertex(deepest))).collect(),
                ..good.hands[0].clone()
            }],
        };
        let sdf = SdfGrid::build(object, SdfGridOptions::default()).unwrap();
        let t = Instant::now();
        let out = seat_searched(fx, object, &sdf, &bad, &paper(), &mut warnings).unwrap();
        let ms = 1e3 * t.elapsed().as_secs_f64();
        eprintln!(
            "second pass: {ms:.1} ms (debug build): {:?}",
            SeatOutput { seated: TriMesh::default(), ..out.clone() }
        );
        assert!(
            out.max_penetration_mm_first > 2.0,
            "the constructed case penetrates: {}",
            out.max_penetration_mm_first
        );
        assert!(out.second_pass);
        assert!(
            out.max_penetration_mm < out.max_penetration_mm_first,
            "{} → {} mm",
            out.max_penetration_mm_first,
            out.max_penetration_mm
        );
        assert!(out.n >= 0.5 * out.n_first && out.n <= 1.6 * out.n_first);
        // The true seating does not run it (the synthetic grasp sinks at most 2 mm; the grid's
        // interpolation may add a little).
        let out = seat_searched(fx, object, &sdf, &good, &paper(), &mut warnings).unwrap();
        assert!(
            (out.n - 1.0).abs() < 0.02 && out.max_penetration_mm_initial < 3.0,
            "{}",
            out.max_penetration_mm_initial
        );
        // A threshold above any penetration never runs the second pass.
        let lax = SeatConfig { penetration_mm: 1e6, ..paper() };
        let out = seat_searched(fx, object, &sdf, &bad, &lax, &mut warnings).unwrap();
        assert!(!out.second_pass && out.n == out.n_first);
    }

    #[test]
    fn the_nearest_surface_fallback_runs_is_flagged_and_finite() {
        let fx = fixture();
        let s = &fx.scene;
        let f = 1.25_f32;
        let object = scaled(&s.object_camera, f);
        let sdf = SdfGrid::build(&object, SdfGridOptions::default()).unwrap();
        let mut warnings = Vec::new();
        let good = pairs_of(fx, &object, &s.object_mask, &mut warnings);
        let fallback = PairsOutput {
            hands: vec![HandPairs { pairs: Vec::new(), nearest_surface: true, ..good.hands[0].clone() }],
        };
        let t = Instant::now();
        let out = seat_searched(fx, &object, &sdf, &fallback, &paper(), &mut warnings).unwrap();
        let ms = 1e3 * t.elapsed().as_secs_f64();
        eprintln!(
            "fallback: {ms:.1} ms (debug build): {:?}",
            SeatOutput { seated: TriMesh::default(), ..out.clone() }
        );
        assert!(out.nearest_surface && out.pairs_used == 0);
        assert_eq!(out.palm_vertices_used, good.hands[0].palm_vertices.len());
        assert!(out.n.is_finite() && out.n > 0.0 && out.residual_rms_m.is_finite());
        assert!(out.residual_rms_m <= out.residual_rms_m_initial);
        let recovered = out.n * f64::from(f);
        assert!((recovered - 1.0).abs() < 0.1, "nearest-surface N f = {recovered}");

        // Nothing at all to seat on: N = 1, with a warning.
        let mut warnings = Vec::new();
        let empty = PairsOutput {
            hands: vec![HandPairs {
                pairs: Vec::new(),
                palm_vertices: Vec::new(),
                nearest_surface: true,
                ..good.hands[0].clone()
            }],
        };
        let out = seat_searched(fx, &object, &sdf, &empty, &paper(), &mut warnings).unwrap();
        assert_eq!(out.n, 1.0);
        assert!(
            warnings.iter().any(|w| w.stage == StageId::Seat && w.message.contains("N = 1")),
            "{warnings:?}"
        );
        let out = seat_searched(fx, &object, &sdf, &PairsOutput::default(), &paper(), &mut warnings).unwrap();
        assert_eq!((out.n, out.hand_vertices), (1.0, 0));
    }

    #[test]
    fn seating_other_noise_free_scenes_lands_within_two_percent() {
        use crate::pipeline::contact::{ContactOutput, HandContact};
        use crate::pipeline::pairs::palmar_pairs;
        use crate::synth::noise::NoisePreset;
        use crate::synth::scene::{HandsChoice, SynthOptions, generate};
        let model = &fixture().model;
        // A tight grasp, two hands, and a left hand.
        let cases = [
            ("milk", 2, HandsChoice::Right, 0.9),
            ("bread", 6, HandsChoice::Both, 1.2),
            ("can", 3, HandsChoice::Left, 1.1),
        ];
        let mut fallbacks = 0;
        for (object, seed, hands, f) in cases {
            let options = SynthOptions {
                object: object.into(),
                seed,
                hands,
                noise: NoisePreset::None,
                pose_init: true,
                amodal: true,
            };
            let s = generate(model, &options).unwrap();
            let entries = crate::synth::write::manifest(&s, model).hands;
            let contacts = ContactOutput {
                hands: s
                    .hands
                    .iter()
                    .enumerate()
                    .map(|(entry, h)| HandContact {
                        entry,
                        side: h.side,
                        link: true,
                        overlap_px: 100,
                        in_contact: true,
                        reason: None,
                    })
                    .collect(),
            };
            let object_f = scaled(&s.object_camera, f);
            let mut warnings = Vec::new();
            let pairs = palmar_pairs(
                model,
                &s.body_pose,
                &s.camera,
                &s.object_mask,
                &s.object_amodal_mask,
                &object_f,
                &contacts,
                &entries,
                &PairsConfig::default(),
                &mut warnings,
            )
            .unwrap();
            let sdf = SdfGrid::build(&object_f, SdfGridOptions::default()).unwrap();
            let inputs =
                SeatInputs { model, pose: &s.body_pose, object_camera: &object_f, sdf: &sdf, pairs: &pairs };
            let out = seat_object(&inputs, None, &paper(), &mut warnings).unwrap();
            fallbacks += usize::from(out.nearest_surface);
            let recovered = out.n * f64::from(f);
            eprintln!(
                "{object} {seed} {hands:?}: N f = {recovered:.4}, {} pairs, nearest surface {}, second pass {}",
                out.pairs_used, out.nearest_surface, out.second_pass
            );
            assert!((recovered - 1.0).abs() < 0.02, "{object} {seed}: N f = {recovered}");
        }
        // The fallback has its own test; with the densified candidates of stage 8 none of these
        // scenes needs it.
        eprintln!("{fallbacks} scene(s) took the nearest-surface fallback");
    }

    #[test]
    fn bad_input_is_an_error_naming_the_stage() {
        let fx = fixture();
        let s = &fx.scene;
        let sdf = SdfGrid::build(
            &TriMesh::cuboid(Vec3::splat(-0.05), Vec3::splat(0.05)),
            SdfGridOptions { resolution: 16, padding: 0.25 },
        )
        .unwrap();
        let good = pairs_of(fx, &s.object_camera, &s.object_mask, &mut Vec::new());
        let mut warnings = Vec::new();
        let e = seat_searched(fx, &TriMesh::default(), &sdf, &good, &paper(), &mut warnings).unwrap_err();
        assert_eq!(e.stage, StageId::Seat);
        assert!(e.to_string().starts_with("stage `seat`: object mesh"), "{e}");
        let broken = PairsOutput {
            hands: vec![HandPairs {
                pairs: vec![(0, SurfacePoint::vertex(u32::MAX))],
                ..good.hands[0].clone()
            }],
        };
        let e = seat_searched(fx, &s.object_camera, &sdf, &broken, &paper(), &mut warnings).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        let bad_range = SeatConfig { range_lo: 0.0, ..paper() };
        assert!(seat_searched(fx, &s.object_camera, &sdf, &good, &bad_range, &mut warnings).is_err());
        // An SDF of some other mesh: a warning, still a finite answer.
        let out = seat_searched(fx, &s.object_camera, &sdf, &good, &paper(), &mut warnings).unwrap();
        assert!(out.n.is_finite());
        assert!(warnings.iter().any(|w| w.message.contains("does not cover")), "{warnings:?}");
    }
}
