//! Generalized winding number (Jacobson et al. 2013), exact and hierarchical.
//!
//! [`winding_number_exact`] sums every triangle's signed solid angle and is the reference.
//! [`WindingNumber`] evaluates the same quantity with a treecode in the manner of Barill et al.
//! 2018 ("Fast winding numbers for soups and clouds").
//!
//! The winding number is the flux of a point source at `q` through the surface,
//! `w(q) = Σ_t ∫_t n·F(x) dA` with `F(x) = (x - q) / (4π |x - q|³)`. For a cluster of triangles
//! with area-weighted centroid `c`, Taylor-expanding `F` about `c` (write `r = c - q`,
//! `δ = x - c`) and integrating term by term gives
//!
//! ```text
//! w_cluster(q) ≈ Σ_i N_i F_i + Σ_ij M_ij ∂_j F_i + ½ Σ_ijk T_ijk ∂_j ∂_k F_i        (at x = c)
//!     N_i   = Σ_t A_t n_ti                     area-weighted normal (dipole)
//!     M_ij  = Σ_t A_t n_ti (g_t - c)_j          first moment, g_t the triangle centroid
//!     T_ijk = Σ_t A_t n_ti Q_tjk               second moment, Q_t = ∫_t δ δᵀ dA / A_t
//!                                              = (Σ_v (v - c)(v - c)ᵀ + 9 (g_t - c)(g_t - c)ᵀ) / 12
//! 4π F_i       = r_i / |r|³
//! 4π ∂_j F_i   = δ_ij / |r|³ - 3 r_i r_j / |r|⁵
//! 4π ∂_jk F_i  = -3 (δ_ij r_k + δ_ik r_j + δ_jk r_i) / |r|⁵ + 15 r_i r_j r_k / |r|⁷
//! ```
//!
//! (all three orders; Barill et al.'s "second order"). Contracted, this is
//! `4π w ≈ N·r/|r|³ + (tr M - 3 rᵀMr/|r|²)/|r|³ + ½ (-3 (2u + v)·r/|r|² + 15 T[r,r,r]/|r|⁴)/|r|³`
//! with `u_k = Σ_i T_iik`, `v_i = Σ_j T_ijj`; each node stores these as polynomial coefficients in
//! `r` (23 floats). The neglected remainder falls off as `(R/|r|)³` relative to the dipole term.
//!
//! The hierarchy is a bounding-volume hierarchy (median splits on triangle centroids, at most 4
//! triangles per leaf). Each node also stores the radius `R` of a ball about `c` holding its
//! triangles. A query descends from the root and uses a node's expansion as soon as
//! `|q - c| > β R`. In a leaf
//! that is too close, each triangle uses its own expansion (about its centroid, where `M`
//! vanishes) when `q` is beyond `β` times the triangle's radius, and the exact solid angle
//! ([`triangle_winding`], f64) otherwise. Values are accumulated in f64. Node data are stored
//! in f32, and the expansions are evaluated in f32, whose rounding lies far below their
//! truncation error.
//!
//! Measured accuracy: absolute error against the exact sum, at 1,500 random points in the
//! bounding box padded by a quarter of its size on each side:
//!
//! | mesh (faces)            | β = 2: mean / max | β = 2.5: mean / max | β = 3: mean / max |
//! |-------------------------|-------------------|---------------------|-------------------|
//! | YCB gelatin box (16k)   | 1.2e-3 / 8.7e-3   | 5.1e-4 / 2.8e-3     | 2.3e-4 / 9.9e-4   |
//! | soccer ball (9k)        | 8.1e-4 / 4.1e-3   | 2.9e-4 / 1.7e-3     | 1.1e-4 / 7.2e-4   |
//! | icosphere, level 5 (20k)| 8.6e-4 / 6.4e-3   | 3.0e-4 / 2.1e-3     | 1.2e-4 / 9.3e-4   |
//!
//! The largest errors come from big clusters seen from just beyond `β R`, often far from the
//! surface; being near the surface does not make it worse, because the near field is exact. So [`WindingNumber::DEFAULT_BETA`] is 3, which
//! keeps the error within 1e-3. Larger `β` is more accurate and slower, and `β = ∞` gives the
//! exact sum. Throughput is in `benches/geometry.rs`.

use glam::{DMat3, DVec3, Vec3};

use super::bvh::{Bvh, STACK, Split};
use super::mesh::TriMesh;

/// Solid angle of triangle `(a, b, c)` seen from `p`, divided by 4π (Van Oosterom & Strackee 1983).
#[inline]
pub fn triangle_winding(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let (a, b, c) = (a - p, b - p, c - p);
    let (la, lb, lc) = (a.length(), b.length(), c.length());
    let det = a.dot(b.cross(c));
    let div = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
    2.0 * det.atan2(div) / (4.0 * std::f64::consts::PI)
}

/// The exact generalized winding number of `mesh` at `p`: the sum of every triangle's signed
/// solid angle over 4π. 1 inside a closed outward-oriented mesh, 0 outside, fractional near holes.
pub fn winding_number_exact(mesh: &TriMesh, p: Vec3) -> f64 {
    let p = p.as_dvec3();
    (0..mesh.num_triangles())
        .map(|t| {
            let [a, b, c] = mesh.corners(t).map(Vec3::as_dvec3);
            triangle_winding(p, a, b, c)
        })
        .sum()
}

/// What a query needs to decide about a node: where it is, how far is far, and its children.
#[derive(Clone, Copy, Debug)]
struct Node {
    /// Expansion centre: the area-weighted centroid of the node's triangles.
    center: Vec3,
    /// `(β R)²`, with `R` the radius of a ball about `center` holding every triangle of the node:
    /// the expansion is used beyond this squared distance.
    far2: f32,
    /// Leaf: first triangle slot. Inner node: index of the second child (the first is next).
    index: u32,
    /// Leaf: number of triangles. Inner node: zero.
    count: u32,
}

/// The far-field expansion of one node about its centre, divided by 4π (see the module docs).
#[derive(Clone, Copy, Debug)]
struct Expansion {
    /// `Σ A_t n_t`.
    dipole: Vec3,
    /// `tr M`.
    trace_m: f32,
    /// `rᵀ M r` as a polynomial in `r`: coefficients of x², y², z², xy, xz, yz.
    quadratic: [f32; 6],
    /// `2u + v` with `u_k = Σ_i T_iik` and `v_i = Σ_j T_ijj`.
    linear3: Vec3,
    /// `Σ_ijk T_ijk r_i r_j r_k` as a polynomial in `r`: coefficients of x³, y³, z³, x²y, x²z,
    /// y²x, y²z, z²x, z²y, xyz.
    cubic: [f32; 10],
}

/// The accuracy parameter of [`WindingNumber::is_inside_coarse_first`]'s first, coarse query.
const COARSE_BETA: f32 = 1.5;

/// Maximum triangles per leaf of the winding-number hierarchy.
const LEAF_SIZE: usize = 4;

/// Hierarchical (fast) winding-number queries on one mesh; see the module docs for the scheme
/// and its accuracy. Works on any triangle soup: open, non-manifold or self-intersecting.
#[derive(Clone, Debug)]
pub struct WindingNumber {
    nodes: Vec<Node>,
    /// One per node.
    expansions: Vec<Expansion>,
    /// Triangle corners in leaf order.
    corners: Vec<[Vec3; 3]>,
    /// Squared accuracy parameter `β²`.
    beta2: f32,
}

impl WindingNumber {
    /// The default accuracy parameter `β`.
    pub const DEFAULT_BETA: f32 = 3.0;

    /// Builds the hierarchy with the default accuracy [`Self::DEFAULT_BETA`].
    pub fn new(mesh: &TriMesh) -> Self {
        Self::with_accuracy(mesh, Self::DEFAULT_BETA)
    }

    /// Builds the hierarchy with accuracy parameter `beta`: a node's expansion is used for
    /// points farther than `beta` times its radius from its centre. Values below 1 are raised to
    /// 1 (the expansion diverges inside the ball); `f32::INFINITY` gives the exact sum.
    pub fn with_accuracy(mesh: &TriMesh, beta: f32) -> Self {
        Self::from_bvh(&Bvh::build(mesh, LEAF_SIZE, Split::Median), beta)
    }

    /// Builds the expansions over an existing hierarchy of the mesh's triangles.
    pub(crate) fn from_bvh(bvh: &Bvh, beta: f32) -> Self {
        Self::from_bvh_with_threads(bvh, beta, 1)
    }

    /// [`Self::from_bvh`] over up to `threads` threads, each taking a contiguous run of nodes
    /// with about the same number of triangles below them (a node's work is linear in them).
    /// Every node's expansion is computed alone, so the result is the same for any thread count.
    pub(crate) fn from_bvh_with_threads(bvh: &Bvh, beta: f32, threads: usize) -> Self {
        let beta = if beta.is_nan() { Self::DEFAULT_BETA } else { beta.max(1.0) };
        // Per slot: area vector A n (half the cross product) and centroid, in f64.
        let tri: Vec<(DVec3, DVec3, f64)> = bvh
            .corners
            .iter()
            .map(|&[a, b, c]| {
                let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
                let an = 0.5 * (b - a).cross(c - a);
                (an, (a + b + c) / 3.0, an.length())
            })
            .collect();
        // Every node's triangles are a contiguous run of slots: find each node's run.
        let mut ranges = vec![(0u32, 0u32); bvh.nodes.len()];
        for i in (0..bvh.nodes.len()).rev() {
            let n = &bvh.nodes[i];
            ranges[i] = if n.is_leaf() {
                (n.index, n.index + n.count)
            } else {
                (ranges[i + 1].0, ranges[n.index as usize].1)
            };
        }
        let inv4pi = 1.0 / (4.0 * std::f64::consts::PI);
        let beta2 = f64::from(beta).powi(2);
        let expand = |node: &super::bvh::Node, (lo, hi): (u32, u32)| {
            let run = &tri[lo as usize..hi as usize];
            let area: f64 = run.iter().map(|t| t.2).sum();
            let center = if area > 0.0 {
                run.iter().map(|t| t.2 * t.1).sum::<DVec3>() / area
            } else {
                run.iter().map(|t| t.1).sum::<DVec3>() / run.len() as f64
            };
            let dipole: DVec3 = run.iter().map(|t| t.0).sum();
            // M = Σ (A n) ⊗ (c_t - c): column j holds (A n) (c_t - c)_j.
            let mut cols = [DVec3::ZERO; 3];
            let mut third = [DMat3::ZERO; 3];
            for (&(an, ct, _), corners) in run.iter().zip(&bvh.corners[lo as usize..hi as usize]) {
                let d = ct - center;
                cols[0] += an * d.x;
                cols[1] += an * d.y;
                cols[2] += an * d.z;
                // Q = ∫ (x - c)(x - c)ᵀ dA / A = (Σ_v (v - c)(v - c)ᵀ + 9 (g - c)(g - c)ᵀ) / 12.
                let mut q = 9.0 * outer(d, d);
                for v in corners {
                    let e = v.as_dvec3() - center;
                    q += outer(e, e);
                }
                let q = q * (1.0 / 12.0);
                for (i, t) in third.iter_mut().enumerate() {
                    *t += q * an[i];
                }
            }
            // T_ijk = third[i].col(k)[j]; u_k = Σ_i T_iik, v_i = Σ_j T_ijj.
            let t = |i: usize, j: usize, k: usize| third[i].col(k)[j];
            let u = DVec3::from_array(std::array::from_fn(|k| (0..3).map(|i| t(i, i, k)).sum()));
            let v = DVec3::from_array(std::array::from_fn(|i| (0..3).map(|j| t(i, j, j)).sum()));
            // Fold the tensors into polynomial coefficients of r.
            let m = |i: usize, j: usize| cols[j][i];
            let quadratic = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]
                .map(|(i, j)| if i == j { m(i, i) } else { m(i, j) + m(j, i) });
            let mut cubic = [0.0_f64; 10];
            for i in 0..3 {
                for j in 0..3 {
                    for k in 0..3 {
                        cubic[cubic_slot(i, j, k)] += t(i, j, k);
                    }
                }
            }
            let radius2 = bvh.corners[lo as usize..hi as usize]
                .iter()
                .flatten()
                .map(|v| (v.as_dvec3() - center).length_squared())
                .fold(0.0, f64::max);
            let center32 = center.as_vec3();
            // The ball must hold the triangles about the stored (rounded) centre too.
            let slack = (center32.as_dvec3() - center).length();
            let radius = radius2.sqrt() + slack;
            let far2 = (beta2 * (radius * (1.0 + 1e-6)).powi(2)).min(f64::from(f32::MAX));
            let node = Node { center: center32, far2: far2 as f32, index: node.index, count: node.count };
            let expansion = Expansion {
                dipole: (dipole * inv4pi).as_vec3(),
                trace_m: ((cols[0].x + cols[1].y + cols[2].z) * inv4pi) as f32,
                quadratic: quadratic.map(|c| (c * inv4pi) as f32),
                linear3: ((2.0 * u + v) * inv4pi).as_vec3(),
                cubic: cubic.map(|c| (c * inv4pi) as f32),
            };
            (node, expansion)
        };
        let run = |from: usize, to: usize| -> Vec<(Node, Expansion)> {
            bvh.nodes[from..to].iter().zip(&ranges[from..to]).map(|(node, &r)| expand(node, r)).collect()
        };
        let n = bvh.nodes.len();
        let threads = threads.clamp(1, n.max(1));
        let (nodes, expansions): (Vec<Node>, Vec<Expansion>) = if threads == 1 {
            run(0, n).into_iter().unzip()
        } else {
            // Cut the nodes where the running count of triangles below them passes each share.
            let total: u64 = ranges.iter().map(|&(lo, hi)| u64::from(hi - lo)).sum();
            let mut cuts = vec![0usize];
            let mut acc = 0u64;
            for (i, &(lo, hi)) in ranges.iter().enumerate() {
                acc += u64::from(hi - lo);
                if cuts.len() < threads && acc * threads as u64 >= total * cuts.len() as u64 {
                    cuts.push(i + 1);
                }
            }
            cuts.push(n);
            std::thread::scope(|sc| {
                let handles: Vec<_> =
                    cuts.windows(2).map(|w| (w[0], w[1])).map(|(a, b)| sc.spawn(move || run(a, b))).collect();
                handles.into_iter().flat_map(|h| h.join().expect("expansion worker panicked")).unzip()
            })
        };
        Self { nodes, expansions, corners: bvh.corners.clone(), beta2: beta * beta }
    }

    /// The accuracy parameter `β` in use.
    pub fn beta(&self) -> f32 {
        self.beta2.sqrt()
    }

    /// The winding number at `p`.
    pub fn query(&self, p: Vec3) -> f64 {
        self.query_scaled(p, 1.0)
    }

    /// Inside means a winding number above one half, decided by a coarse query first: with
    /// `β = 1.5` instead of 3 (each expansion used from `1.5R` instead of `3R`, about a third of
    /// the work near the surface), whose error stays within 3e-2 (measured on closed, open and
    /// self-overlapping meshes by the tests), so a coarse value below 1/4 or above 3/4 decides;
    /// the values in between (at holes, or where the coarse error would matter) are decided by
    /// [`Self::is_inside`]'s full-accuracy query. On a closed mesh the winding number is 0 or 1
    /// off the surface, so the full query is rarely needed.
    /// A hierarchy built with `β ≤ 1.5`, or the exact `β = ∞`, has no coarser query and decides
    /// with its own.
    pub fn is_inside_coarse_first(&self, p: Vec3) -> bool {
        let coarse_beta2 = COARSE_BETA * COARSE_BETA;
        if !(self.beta2.is_finite() && self.beta2 > coarse_beta2) {
            return self.is_inside(p);
        }
        // (1.5/β)² scales every squared far-field radius (βR)² down to (1.5R)².
        let coarse = self.query_scaled(p, coarse_beta2 / self.beta2);
        if coarse > 0.75 {
            true
        } else if coarse < 0.25 {
            false
        } else {
            self.is_inside(p)
        }
    }

    /// The winding number at `p` with every squared far-field radius (`(βR)²`) times `scale`:
    /// `scale = 1` is [`Self::query`] to the bit.
    #[inline(always)]
    fn query_scaled(&self, p: Vec3, scale: f32) -> f64 {
        let Some(root) = self.nodes.first() else {
            return 0.0;
        };
        let q = p.as_dvec3();
        let mut w = 0.0_f64;
        if (root.center - p).length_squared() > root.far2 * scale {
            return f64::from(far_field(&self.expansions[0], root.center - p));
        }
        // Depth first over nodes already known to be near; the stack grows by at most one entry
        // per level.
        let mut stack = [0u32; STACK];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let i = stack[top];
            let node = &self.nodes[i as usize];
            if node.count > 0 {
                let start = node.index as usize;
                for &[a, b, c] in &self.corners[start..start + node.count as usize] {
                    w += self.triangle(q, p, a, b, c, scale);
                }
                continue;
            }
            for child in [i + 1, node.index] {
                let n = &self.nodes[child as usize];
                let r = n.center - p;
                if r.length_squared() > n.far2 * scale {
                    w += f64::from(far_field(&self.expansions[child as usize], r));
                } else {
                    stack[top] = child;
                    top += 1;
                }
            }
        }
        w
    }

    /// One triangle of a leaf the query is too close to: its own expansion (the same order,
    /// about its centroid, where the first moment vanishes) when `q` is beyond `β` times the
    /// triangle's radius, the exact solid angle otherwise.
    #[inline]
    fn triangle(&self, q: DVec3, p: Vec3, a: Vec3, b: Vec3, c: Vec3, scale: f32) -> f64 {
        let g = (a + b + c) * (1.0 / 3.0);
        let (ea, eb, ec) = (a - g, b - g, c - g);
        let rad2 = ea.length_squared().max(eb.length_squared()).max(ec.length_squared());
        let r = g - p;
        let r2 = r.length_squared();
        if r2 > self.beta2 * scale * rad2 {
            // With Q = Σ_v e_v e_vᵀ / 12 and e_v ⟂ A n: the second-order term and the u part of
            // the third vanish, leaving (A n·r)/|r|³ (1 + (-3/2 tr Q + 15/2 rᵀQr/|r|²)/|r|²).
            let an = (b - a).cross(c - a) * (0.5 / (4.0 * std::f32::consts::PI));
            let inv_r2 = 1.0 / r2;
            let tr_q = (ea.length_squared() + eb.length_squared() + ec.length_squared()) / 12.0;
            let rqr = (ea.dot(r).powi(2) + eb.dot(r).powi(2) + ec.dot(r).powi(2)) / 12.0;
            let w = an.dot(r) * inv_r2.sqrt() * inv_r2 * (1.0 + inv_r2 * (-1.5 * tr_q + 7.5 * rqr * inv_r2));
            f64::from(w)
        } else {
            triangle_winding(q, a.as_dvec3(), b.as_dvec3(), c.as_dvec3())
        }
    }

    /// Inside means a winding number above one half.
    pub fn is_inside(&self, p: Vec3) -> bool {
        self.query(p) > 0.5
    }

    /// The winding number at each of `points`, spread over the available cores. Every value is
    /// computed exactly as [`Self::query`] computes it, so the result does not depend on the
    /// number of threads.
    pub fn query_many(&self, points: &[Vec3]) -> Vec<f64> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.query_many_with_threads(points, threads)
    }

    pub(crate) fn query_many_with_threads(&self, points: &[Vec3], threads: usize) -> Vec<f64> {
        let mut out = vec![0.0; points.len()];
        // Below a few thousand points a thread costs more than it saves.
        const MIN_PER_THREAD: usize = 2048;
        let threads = threads.clamp(1, points.len().div_ceil(MIN_PER_THREAD).max(1));
        if threads == 1 {
            for (o, &p) in out.iter_mut().zip(points) {
                *o = self.query(p);
            }
            return out;
        }
        let chunk = points.len().div_ceil(threads);
        std::thread::scope(|s| {
            for (o, p) in out.chunks_mut(chunk).zip(points.chunks(chunk)) {
                s.spawn(move || {
                    for (o, &p) in o.iter_mut().zip(p) {
                        *o = self.query(p);
                    }
                });
            }
        });
        out
    }
}

/// Index of the monomial `r_i r_j r_k` in [`Expansion::cubic`].
fn cubic_slot(i: usize, j: usize, k: usize) -> usize {
    let mut c = [0usize; 3];
    for a in [i, j, k] {
        c[a] += 1;
    }
    match c {
        [3, 0, 0] => 0,
        [0, 3, 0] => 1,
        [0, 0, 3] => 2,
        [2, 1, 0] => 3,
        [2, 0, 1] => 4,
        [1, 2, 0] => 5,
        [0, 2, 1] => 6,
        [1, 0, 2] => 7,
        [0, 1, 2] => 8,
        _ => 9,
    }
}

/// The cluster's expansion at offset `r = center - q` (see the module docs). In f32: the
/// expansion's own truncation error is orders of magnitude above f32 rounding.
#[inline]
fn far_field(node: &Expansion, r: Vec3) -> f32 {
    let (x, y, z) = (r.x, r.y, r.z);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let r2 = xx + yy + zz;
    let inv_r2 = 1.0 / r2;
    let inv_r3 = inv_r2.sqrt() * inv_r2;
    let q = &node.quadratic;
    let rmr = q[0] * xx + q[1] * yy + q[2] * zz + q[3] * (x * y) + q[4] * (x * z) + q[5] * (y * z);
    let c = &node.cubic;
    let cubic = xx * (c[0] * x + c[3] * y + c[4] * z)
        + yy * (c[1] * y + c[5] * x + c[6] * z)
        + zz * (c[2] * z + c[7] * x + c[8] * y)
        + c[9] * (x * y * z);
    let first = node.dipole.dot(r);
    // Second order: tr M/|r|³ - 3 rᵀ M r/|r|⁵.
    let second = node.trace_m - 3.0 * rmr * inv_r2;
    // Third order: ½ (-3 (2u + v)·r/|r|⁵ + 15 Σ T_ijk r_i r_j r_k/|r|⁷).
    let third = inv_r2 * (-1.5 * node.linear3.dot(r) + 7.5 * cubic * inv_r2);
    (first + second + third) * inv_r3
}

#[inline]
fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::sample::sample_surface;
    use crate::math::Rng;

    fn random_point(rng: &mut Rng, lo: Vec3, hi: Vec3) -> Vec3 {
        Vec3::new(
            rng.uniform(f64::from(lo.x), f64::from(hi.x)) as f32,
            rng.uniform(f64::from(lo.y), f64::from(hi.y)) as f32,
            rng.uniform(f64::from(lo.z), f64::from(hi.z)) as f32,
        )
    }

    /// Random points in the padded box plus points just off the surface on both sides.
    fn probe_points(mesh: &TriMesh, n_box: usize, n_surface: usize, seed: u64) -> Vec<Vec3> {
        let b = mesh.aabb().unwrap();
        let pad = 0.5 * b.extent().max_element();
        let mut rng = Rng::new(seed);
        let mut pts: Vec<Vec3> =
            (0..n_box).map(|_| random_point(&mut rng, b.min - pad, b.max + pad)).collect();
        let normals = mesh.face_normals();
        let scale = b.extent().max_element();
        for (k, s) in sample_surface(mesh, n_surface, seed + 1).into_iter().enumerate() {
            // Offsets from 1e-4 to 1e-2 of the size, on alternating sides.
            let off = scale * [1e-4, 1e-3, 1e-2][k % 3] * if k % 2 == 0 { 1.0 } else { -1.0 };
            pts.push(s.point + off * normals[s.face as usize]);
        }
        pts
    }

    /// The largest fast-versus-exact error we accept at the default β: the measured worst case is
    /// about 1e-3 (see the module docs), so this leaves a margin for unlucky samples.
    const TOL: f64 = 1.5e-3;

    /// Largest and mean |fast - exact| over `points`.
    fn errors(mesh: &TriMesh, wn: &WindingNumber, points: &[Vec3]) -> (f64, f64) {
        let e: Vec<f64> =
            points.iter().map(|&p| (wn.query(p) - winding_number_exact(mesh, p)).abs()).collect();
        (e.iter().copied().fold(0.0, f64::max), e.iter().sum::<f64>() / e.len() as f64)
    }

    fn max_error(mesh: &TriMesh, wn: &WindingNumber, points: &[Vec3]) -> f64 {
        errors(mesh, wn, points).0
    }

    #[test]
    fn fast_matches_exact_on_an_icosphere_and_a_cube() {
        // Level 4: 5120 faces, so the tree is deep enough for the expansion to matter.
        let sphere = TriMesh::icosphere(Vec3::new(0.01, -0.02, 0.03), 0.05, 4);
        let wn = WindingNumber::new(&sphere);
        let pts = probe_points(&sphere, 600, 600, 11);
        let (max, mean) = errors(&sphere, &wn, &pts);
        eprintln!("icosphere: max error {max:.1e}, mean {mean:.1e}");
        assert!(max < TOL && mean < 4e-4, "icosphere: max error {max}, mean {mean}");

        // The 12-triangle cube: flat faces, sharp edges and points right next to them; with so
        // few triangles nearly everything is summed exactly.
        let cube = TriMesh::cuboid(Vec3::splat(-0.5), Vec3::new(0.5, 0.7, 0.2));
        let wn = WindingNumber::new(&cube);
        let (max, _) = errors(&cube, &wn, &probe_points(&cube, 1000, 1000, 12));
        eprintln!("cube: max error {max:.1e}");
        assert!(max < TOL, "cube: max error {max}");

        // A cube whose faces are tiled by 24 × 24 squares (6,912 triangles): a deep tree whose
        // clusters fold around the cube's edges and corners.
        let tiled = tiled_cube(24);
        let wn = WindingNumber::new(&tiled);
        let (max, mean) = errors(&tiled, &wn, &probe_points(&tiled, 500, 500, 13));
        eprintln!("tiled cube: max error {max:.1e}, mean {mean:.1e}");
        assert!(max < TOL && mean < 4e-4, "tiled cube: max error {max}, mean {mean}");
    }

    /// The coarse first query (β = 1.5) stays far inside its margin (1/4 from the decision), so
    /// the coarse-first inside test decides every point as the full-accuracy one does: on closed
    /// meshes, an open one (the fractional values of a hole), a self-overlapping union (values
    /// of 2) and points just off the surfaces on both sides.
    #[test]
    fn coarse_first_inside_test_decides_as_the_full_query() {
        let sphere = TriMesh::icosphere(Vec3::new(0.01, -0.02, 0.03), 0.05, 4);
        let mut dome = sphere.clone();
        dome.triangles.retain(|t| t.iter().map(|&v| sphere.positions[v as usize].z).sum::<f32>() > 0.09);
        let mut overlap = sphere.clone();
        overlap.append(&TriMesh::icosphere(Vec3::new(0.04, -0.02, 0.03), 0.04, 3));
        for (name, mesh) in
            [("sphere", &sphere), ("tiled cube", &tiled_cube(24)), ("dome", &dome), ("overlap", &overlap)]
        {
            let wn = WindingNumber::new(mesh);
            let pts = probe_points(mesh, 1500, 1500, 31);
            let mut worst = 0.0_f64;
            for &p in &pts {
                let exact = winding_number_exact(mesh, p);
                let coarse = wn.query_scaled(p, (COARSE_BETA / WindingNumber::DEFAULT_BETA).powi(2));
                worst = worst.max((coarse - exact).abs());
                assert_eq!(wn.is_inside_coarse_first(p), wn.is_inside(p), "{name} {p}: {exact}");
            }
            eprintln!("{name}: coarse max error {worst:.1e}");
            assert!(worst < 0.05, "{name}: coarse error {worst}");
        }
        // No coarser query below β = 1.5 or for the exact sum: the full query decides.
        let exact = WindingNumber::with_accuracy(&sphere, f32::INFINITY);
        let near = Vec3::new(0.01, -0.02, 0.0799);
        assert_eq!(exact.is_inside_coarse_first(near), exact.is_inside(near));
    }

    /// The unit cube `[0, 1]³` with each face split into `n × n` squares (two triangles each),
    /// outward-oriented; vertices are not shared between faces (a soup of six grids).
    fn tiled_cube(n: u32) -> TriMesh {
        let mut mesh = TriMesh::default();
        // Each face: origin, two in-plane axes whose cross product points outwards.
        let faces = [
            (Vec3::ZERO, Vec3::Y, Vec3::X),
            (Vec3::Z, Vec3::X, Vec3::Y),
            (Vec3::ZERO, Vec3::X, Vec3::Z),
            (Vec3::Y, Vec3::Z, Vec3::X),
            (Vec3::ZERO, Vec3::Z, Vec3::Y),
            (Vec3::X, Vec3::Y, Vec3::Z),
        ];
        for (o, u, v) in faces {
            let base = mesh.positions.len() as u32;
            for j in 0..=n {
                for i in 0..=n {
                    mesh.positions.push(o + (i as f32 / n as f32) * u + (j as f32 / n as f32) * v);
                }
            }
            let id = |i: u32, j: u32| base + j * (n + 1) + i;
            for j in 0..n {
                for i in 0..n {
                    mesh.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                    mesh.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
                }
            }
        }
        mesh
    }

    #[test]
    fn closed_meshes_are_one_inside_and_zero_outside() {
        let tiled = tiled_cube(8);
        assert!((tiled.signed_volume() - 1.0).abs() < 1e-5, "tiled cube is outward-oriented");
        let sphere = TriMesh::icosphere(Vec3::ZERO, 1.0, 5);
        assert_eq!(sphere.num_triangles(), 20480);
        for (mesh, inside, outside) in [
            (&tiled, Vec3::splat(0.5), Vec3::new(1.5, 0.5, 0.5)),
            (&sphere, Vec3::new(0.3, -0.2, 0.1), Vec3::new(0.0, 1.2, 0.3)),
        ] {
            let wn = WindingNumber::new(mesh);
            let (wi, wo) = (wn.query(inside), wn.query(outside));
            assert!((wi - 1.0).abs() < TOL && wn.is_inside(inside), "inside: {wi}");
            assert!(wo.abs() < TOL && !wn.is_inside(outside), "outside: {wo}");
        }
        // Many points at once on the 20k-face sphere: exactly inside or outside by radius.
        let wn = WindingNumber::new(&sphere);
        let mut rng = Rng::new(3);
        let pts: Vec<Vec3> =
            (0..4000).map(|_| random_point(&mut rng, Vec3::splat(-1.5), Vec3::splat(1.5))).collect();
        let w = wn.query_many(&pts);
        for (p, w) in pts.iter().zip(&w) {
            let r = p.length();
            // The inscribed level-5 icosphere is within 1.2e-3 of the unit sphere.
            if (r - 1.0).abs() > 2e-3 {
                let expected = if r < 1.0 { 1.0 } else { 0.0 };
                assert!((w - expected).abs() < TOL, "{p} (r = {r}): {w}");
            }
        }
    }

    #[test]
    fn query_many_is_independent_of_the_thread_count() {
        let sphere = TriMesh::icosphere(Vec3::ZERO, 1.0, 3);
        let wn = WindingNumber::new(&sphere);
        let pts = probe_points(&sphere, 5000, 3000, 4);
        let one = wn.query_many_with_threads(&pts, 1);
        for threads in [2, 3, 7] {
            let many = wn.query_many_with_threads(&pts, threads);
            assert!(one.iter().zip(&many).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
        assert_eq!(one[17].to_bits(), wn.query(pts[17]).to_bits());
        assert!(WindingNumber::new(&TriMesh::default()).query(Vec3::ZERO) == 0.0);
    }

    /// The part of `mesh` whose face centroids have z >= 0.
    fn upper_half(mesh: &TriMesh) -> TriMesh {
        let triangles = (0..mesh.num_triangles())
            .filter(|&t| mesh.corners(t).iter().map(|p| p.z).sum::<f32>() >= 0.0)
            .map(|t| mesh.triangles[t])
            .collect();
        TriMesh::new(mesh.positions.clone(), triangles)
    }

    /// Winding number of the outward-oriented unit hemisphere `z >= 0` (no base) at `(0, 0, h)`:
    /// the closed half-ball minus its base disk (normal -z). The disk of radius 1 seen from
    /// distance |h| on its axis subtends 2π(1 - |h|/√(1+h²)), with the sign of h for the -z
    /// normal, so w = 1[0<h<1] - ½ sign(h) (1 - |h|/√(1+h²)) = ½ (1 + h/√(1+h²)) - 1[h>1].
    fn hemisphere_on_axis(h: f64) -> f64 {
        0.5 * (1.0 + h / (1.0 + h * h).sqrt()) - if h > 1.0 { 1.0 } else { 0.0 }
    }

    #[test]
    fn open_hemisphere_on_its_axis() {
        // The formula itself: exactly 1/2 at the centre, a unit jump through the dome.
        assert_eq!(hemisphere_on_axis(0.0), 0.5);
        assert!((hemisphere_on_axis(1.0 - 1e-9) - hemisphere_on_axis(1.0 + 1e-9) - 1.0).abs() < 1e-6);

        // An icosphere cut by face centroid has a zig-zag rim around the equator, so it only
        // approximates the ideal hemisphere; brute force is the reference for the fast values.
        let ico = upper_half(&TriMesh::icosphere(Vec3::ZERO, 1.0, 5));
        assert!(!ico.boundary_loops().is_empty());
        let wn = WindingNumber::new(&ico);
        for h in [-3.0, -1.0, -0.4, -0.05, 0.0, 0.05, 0.3, 0.7, 0.95, 1.05, 1.5, 4.0] {
            let p = Vec3::new(0.0, 0.0, h as f32);
            let (fast, exact) = (wn.query(p), winding_number_exact(&ico, p));
            assert!((fast - exact).abs() < TOL, "h = {h}: fast {fast} vs exact {exact}");
            // Tessellation (rim within ~0.02 of z = 0, dome inscribed) moves the value by < 0.01.
            let ideal = hemisphere_on_axis(h);
            assert!((exact - ideal).abs() < 1e-2, "h = {h}: exact {exact} vs ideal {ideal}");
        }

        // A UV sphere with an even number of rings has its equator exactly in z = 0. Its upper
        // half seen from the centre (a point in the rim's plane) is exactly half of the closed
        // sphere: w = 1/2 up to rounding.
        let uv = upper_half(&TriMesh::uv_sphere(Vec3::ZERO, 1.0, 32, 48));
        let exact = winding_number_exact(&uv, Vec3::ZERO);
        assert!((exact - 0.5).abs() < 1e-6, "uv hemisphere at its centre: {exact}");
        let fast = WindingNumber::new(&uv).query(Vec3::ZERO);
        assert!((fast - 0.5).abs() < TOL, "fast: {fast}");
    }

    #[test]
    fn reversed_orientation_is_minus_one_inside() {
        let mut sphere = TriMesh::icosphere(Vec3::ZERO, 1.0, 4);
        for t in &mut sphere.triangles {
            t.swap(1, 2);
        }
        let wn = WindingNumber::new(&sphere);
        let w = wn.query(Vec3::new(0.2, 0.1, -0.3));
        assert!((w + 1.0).abs() < TOL, "{w}");
        assert!(!wn.is_inside(Vec3::new(0.2, 0.1, -0.3)));
        assert!(wn.query(Vec3::new(2.0, 0.0, 0.0)).abs() < TOL);
    }

    #[test]
    fn accuracy_improves_with_beta() {
        let sphere = TriMesh::icosphere(Vec3::ZERO, 1.0, 4);
        let pts = probe_points(&sphere, 400, 200, 21);
        let coarse = max_error(&sphere, &WindingNumber::with_accuracy(&sphere, 1.2), &pts);
        let fine = max_error(&sphere, &WindingNumber::with_accuracy(&sphere, 4.0), &pts);
        let exact = max_error(&sphere, &WindingNumber::with_accuracy(&sphere, f32::INFINITY), &pts);
        assert!(fine < coarse, "beta 4: {fine}, beta 1.2: {coarse}");
        assert!(exact < 1e-9, "beta = infinity is the exact sum: {exact}");
        assert_eq!(WindingNumber::with_accuracy(&sphere, 0.3).beta(), 1.0);
    }
}
