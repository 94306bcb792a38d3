//! A bounding-volume hierarchy over a mesh's triangles, used by the hierarchical winding number
//! and by the SDF grid builder.
//!
//! Built top-down, splitting each node's triangles by centroid: at the median, or by the binned
//! surface-area heuristic (see [`Split`]); deterministic for a given mesh. Nodes are stored depth
//! first: an inner node's first child directly follows it, its second child is at `Node::index`.
//! Triangles are copied into leaf order (slots) so a leaf's triangles are contiguous in memory.

use glam::{Vec3, Vec4};

use super::mesh::TriMesh;

/// One node of a [`Bvh`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct Node {
    pub(crate) min: Vec3,
    pub(crate) max: Vec3,
    /// Leaf: first triangle slot. Inner node: index of the second child.
    pub(crate) index: u32,
    /// Leaf: number of triangles (at least one). Inner node: zero.
    pub(crate) count: u32,
}

impl Node {
    #[inline]
    pub(crate) fn is_leaf(&self) -> bool {
        self.count > 0
    }

    /// The triangle slots of a leaf.
    #[inline]
    pub(crate) fn slots(&self) -> std::ops::Range<usize> {
        self.index as usize..(self.index + self.count) as usize
    }

    /// Squared distance from `p` to this node's box (zero inside).
    #[inline]
    pub(crate) fn box_distance_squared(&self, p: Vec3) -> f32 {
        let d = (self.min - p).max(p - self.max).max(Vec3::ZERO);
        d.dot(d)
    }
}

/// The hierarchy: nodes, and the triangles in leaf order.
#[derive(Clone, Debug)]
pub(crate) struct Bvh {
    pub(crate) nodes: Vec<Node>,
    /// Corners of each triangle slot.
    pub(crate) corners: Vec<[Vec3; 3]>,
    /// Plane of each triangle slot: unit normal and offset (`n·x = w` on the plane); zero for
    /// degenerate triangles. `|n·p - w|` is a cheap lower bound of the distance to the triangle.
    pub(crate) planes: Vec<Vec4>,
}

/// How [`Bvh::build`] splits a node's triangles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Split {
    /// At the median centroid along the longest axis of the centroid bounds: balanced, compact
    /// clusters (what the winding-number expansions want).
    Median,
    /// By the binned surface-area heuristic: tighter boxes (what distance queries want).
    SurfaceArea,
}

impl Bvh {
    /// Builds the hierarchy with at most `leaf_size` triangles per leaf (more only when
    /// centroids coincide). An empty mesh gives an empty hierarchy.
    pub(crate) fn build(mesh: &TriMesh, leaf_size: usize, how: Split) -> Self {
        let n = mesh.num_triangles();
        let mut faces: Vec<u32> = (0..n as u32).collect();
        let tris: Vec<[Vec3; 3]> = (0..n).map(|t| mesh.corners(t)).collect();
        let centroids: Vec<Vec3> = tris.iter().map(|[a, b, c]| (*a + *b + *c) / 3.0).collect();
        let bounds: Vec<(Vec3, Vec3)> =
            tris.iter().map(|[a, b, c]| (a.min(*b).min(*c), a.max(*b).max(*c))).collect();
        let mut nodes = Vec::with_capacity(if n == 0 { 0 } else { 2 * n.div_ceil(leaf_size.max(1)) });
        if n > 0 {
            split(&mut nodes, &mut faces, 0, &bounds, &centroids, leaf_size.max(1), how, 0);
        }
        let corners: Vec<[Vec3; 3]> = faces.iter().map(|&f| tris[f as usize]).collect();
        let planes = corners
            .iter()
            .map(|&[a, b, c]| {
                let n = (b - a).cross(c - a).normalize_or_zero();
                n.extend(n.dot(a))
            })
            .collect();
        Self { nodes, corners, planes }
    }

    /// The triangle slot closest to `p` and its squared distance, searching only for triangles
    /// closer than `bound` (a known upper bound, e.g. the distance to a neighbour's closest
    /// triangle; `f32::INFINITY` for none). `None` when no triangle is closer than `bound`.
    ///
    /// With `slack > 0`, subtrees that cannot improve the best distance found so far by more
    /// than `slack` are skipped while that distance exceeds `band`. The answer then exceeds the
    /// true distance `d` by at most `slack`, and is exact whenever it is at most `band`: every
    /// skipped subtree lies at least `max(best - slack, min(best, band))` away. `slack = 0`
    /// gives the exact closest triangle.
    pub(crate) fn closest_slot(&self, p: Vec3, bound: f32, slack: f32, band: f32) -> Option<(u32, f32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best: Option<(u32, f32)> = None;
        let mut best_d = bound;
        let threshold = |best_d: f32| {
            let t = (best_d - slack).max(best_d.min(band));
            if t > 0.0 { t * t } else { 0.0 }
        };
        let mut limit = if bound.is_finite() { threshold(best_d) } else { f32::INFINITY };
        let mut stack: [(u32, f32); STACK] = [(0, 0.0); STACK];
        let mut top = 1usize;
        stack[0] = (0, self.nodes[0].box_distance_squared(p));
        while top > 0 {
            top -= 1;
            let (i, d2) = stack[top];
            if d2 >= limit {
                continue;
            }
            let node = &self.nodes[i as usize];
            if node.is_leaf() {
                for s in node.slots() {
                    let plane = self.planes[s];
                    let h = plane.truncate().dot(p) - plane.w;
                    if h * h >= best_d * best_d {
                        continue;
                    }
                    let [a, b, c] = self.corners[s];
                    let q = closest_point_on_triangle(p, a, b, c);
                    let e2 = (q - p).length_squared();
                    if e2 < best_d * best_d {
                        best_d = e2.sqrt();
                        best = Some((s as u32, e2));
                        limit = threshold(best_d);
                    }
                }
            } else {
                let (l, r) = (i + 1, node.index);
                let dl = self.nodes[l as usize].box_distance_squared(p);
                let dr = self.nodes[r as usize].box_distance_squared(p);
                // Push the farther child first so the nearer one is searched first.
                let (near, far) = if dl <= dr { ((l, dl), (r, dr)) } else { ((r, dr), (l, dl)) };
                if far.1 < limit {
                    stack[top] = far;
                    top += 1;
                }
                if near.1 < limit {
                    stack[top] = near;
                    top += 1;
                }
            }
        }
        best
    }

    /// Squared distance from `p` to the triangle in `slot`.
    #[inline]
    pub(crate) fn slot_distance_squared(&self, p: Vec3, slot: u32) -> f32 {
        let [a, b, c] = self.corners[slot as usize];
        (closest_point_on_triangle(p, a, b, c) - p).length_squared()
    }
}

/// Deepest level at which surface-area splits are used; below it splits are at the median,
/// which bounds the depth by `MAX_SAH_DEPTH + log2(n)` (well within [`STACK`]).
const MAX_SAH_DEPTH: usize = 48;

/// Traversal stack size for the hierarchy's queries.
pub(crate) const STACK: usize = 128;

/// Number of centroid bins per axis for the surface-area split.
const BINS: usize = 16;

/// Appends the subtree over `faces` (whose first entry is slot `first`) to `nodes`.
///
/// Surface-area splits minimise `A_left N_left + A_right N_right` over 16 centroid bins on each
/// axis, so boxes stay tight around curved and folded patches.
#[allow(clippy::too_many_arguments)]
fn split(
    nodes: &mut Vec<Node>,
    faces: &mut [u32],
    first: usize,
    bounds: &[(Vec3, Vec3)],
    centroids: &[Vec3],
    leaf_size: usize,
    how: Split,
    depth: usize,
) {
    let (mut min, mut max) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
    let (mut cmin, mut cmax) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
    for &f in faces.iter() {
        let (lo, hi) = bounds[f as usize];
        min = min.min(lo);
        max = max.max(hi);
        let c = centroids[f as usize];
        cmin = cmin.min(c);
        cmax = cmax.max(c);
    }
    let me = nodes.len();
    let spread = cmax - cmin;
    if faces.len() <= leaf_size || spread.max_element().is_nan() || spread.max_element() <= 0.0 {
        nodes.push(Node { min, max, index: first as u32, count: faces.len() as u32 });
        return;
    }
    nodes.push(Node { min, max, index: 0, count: 0 });
    let bin_of = |c: Vec3, axis: usize| {
        let t = (c[axis] - cmin[axis]) / spread[axis] * BINS as f32;
        (t as usize).min(BINS - 1)
    };
    // Best (cost, axis, last bin on the left) over all axes.
    let mut best: Option<(f32, usize, usize)> = None;
    if how == Split::SurfaceArea && depth < MAX_SAH_DEPTH {
        for axis in 0..3 {
            if spread[axis].is_nan() || spread[axis] <= 0.0 {
                continue;
            }
            let mut bmin = [Vec3::INFINITY; BINS];
            let mut bmax = [Vec3::NEG_INFINITY; BINS];
            let mut count = [0usize; BINS];
            for &f in faces.iter() {
                let b = bin_of(centroids[f as usize], axis);
                count[b] += 1;
                let (lo, hi) = bounds[f as usize];
                bmin[b] = bmin[b].min(lo);
                bmax[b] = bmax[b].max(hi);
            }
            let area = |lo: Vec3, hi: Vec3| {
                let e = (hi - lo).max(Vec3::ZERO);
                e.x * e.y + e.y * e.z + e.z * e.x
            };
            // Right-hand sweep: area and count of bins b+1.. for every b.
            let mut right = [(0.0_f32, 0usize); BINS];
            let (mut lo, mut hi, mut n) = (Vec3::INFINITY, Vec3::NEG_INFINITY, 0);
            for b in (1..BINS).rev() {
                lo = lo.min(bmin[b]);
                hi = hi.max(bmax[b]);
                n += count[b];
                right[b - 1] = (area(lo, hi), n);
            }
            let (mut lo, mut hi, mut n) = (Vec3::INFINITY, Vec3::NEG_INFINITY, 0);
            for b in 0..BINS - 1 {
                lo = lo.min(bmin[b]);
                hi = hi.max(bmax[b]);
                n += count[b];
                let (ra, rn) = right[b];
                if n == 0 || rn == 0 {
                    continue;
                }
                let cost = area(lo, hi) * n as f32 + ra * rn as f32;
                if best.is_none_or(|(c, _, _)| cost < c) {
                    best = Some((cost, axis, b));
                }
            }
        }
    }
    let mid = match best {
        Some((_, axis, last)) => {
            // In-place partition: faces whose bin is at most `last` first, order kept otherwise
            // deterministic.
            let mut k = 0;
            for i in 0..faces.len() {
                if bin_of(centroids[faces[i] as usize], axis) <= last {
                    faces.swap(i, k);
                    k += 1;
                }
            }
            k
        }
        None => {
            let axis = if spread.x >= spread.y && spread.x >= spread.z {
                0
            } else if spread.y >= spread.z {
                1
            } else {
                2
            };
            let mid = faces.len() / 2;
            // Ties are broken by face index so the order, and so the tree, is fully determined.
            faces.select_nth_unstable_by(mid, |&a, &b| {
                centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis]).then(a.cmp(&b))
            });
            mid
        }
    };
    let (left, right) = faces.split_at_mut(mid);
    split(nodes, left, first, bounds, centroids, leaf_size, how, depth + 1);
    nodes[me].index = nodes.len() as u32;
    split(nodes, right, first + mid, bounds, centroids, leaf_size, how, depth + 1);
}

/// The point of triangle `(a, b, c)` closest to `p`, found by locating `p` among the Voronoi
/// regions of the triangle's vertices, edges and face through barycentric sign tests.
/// Degenerate triangles fall back to their closest edge.
#[inline(always)]
pub(crate) fn closest_point_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> Vec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    // Scaled barycentric coordinates of the projection of p onto the triangle's plane.
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + (d1 / (d1 - d3)) * ab;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + (d2 / (d2 - d6)) * ac;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 >= d3 && d5 >= d6 {
        return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
    }
    let sum = va + vb + vc;
    if sum > 0.0 {
        let inv = 1.0 / sum;
        return a + (vb * inv) * ab + (vc * inv) * ac;
    }
    // Zero area: the closest point lies on one of the edges.
    [(a, b), (b, c), (c, a)]
        .into_iter()
        .map(|(s, e)| {
            let d = e - s;
            let len2 = d.length_squared();
            let t = if len2 > 0.0 { ((p - s).dot(d) / len2).clamp(0.0, 1.0) } else { 0.0 };
            s + t * d
        })
        .min_by(|x, y| (*x - p).length_squared().total_cmp(&(*y - p).length_squared()))
        .unwrap_or(a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn brute_closest(m: &TriMesh, p: Vec3) -> f32 {
        (0..m.num_triangles())
            .map(|t| {
                let [a, b, c] = m.corners(t);
                (closest_point_on_triangle(p, a, b, c) - p).length()
            })
            .fold(f32::INFINITY, f32::min)
    }

    #[test]
    fn closest_point_on_a_triangle_by_region() {
        let (a, b, c) = (Vec3::ZERO, Vec3::X, Vec3::Y);
        let cp = |p| closest_point_on_triangle(p, a, b, c);
        assert_eq!(cp(Vec3::new(0.2, 0.3, 5.0)), Vec3::new(0.2, 0.3, 0.0));
        assert_eq!(cp(Vec3::new(-1.0, -1.0, 0.0)), a);
        assert_eq!(cp(Vec3::new(2.0, -0.1, 0.0)), b);
        assert_eq!(cp(Vec3::new(-0.1, 3.0, 1.0)), c);
        assert_eq!(cp(Vec3::new(0.5, -2.0, 0.0)), Vec3::new(0.5, 0.0, 0.0));
        assert!((cp(Vec3::new(1.0, 1.0, 0.0)) - Vec3::new(0.5, 0.5, 0.0)).length() < 1e-6);
        // Degenerate triangle: a segment from 0 to 2x.
        let q = closest_point_on_triangle(Vec3::new(1.0, 1.0, 0.0), a, 2.0 * b, b);
        assert!((q - Vec3::X).length() < 1e-6, "{q}");
    }

    #[test]
    fn bvh_closest_matches_brute_force() {
        let m = TriMesh::icosphere(Vec3::new(0.1, 0.0, -0.2), 0.5, 3);
        let mut rng = Rng::new(5);
        for how in [Split::Median, Split::SurfaceArea] {
            let bvh = Bvh::build(&m, 4, how);
            assert_eq!(bvh.corners.len(), m.num_triangles());
            for _ in 0..300 {
                let p = Vec3::new(
                    rng.uniform(-1.0, 1.0) as f32,
                    rng.uniform(-1.0, 1.0) as f32,
                    rng.uniform(-1.0, 1.0) as f32,
                );
                let exact = brute_closest(&m, p);
                let (slot, d2) = bvh.closest_slot(p, f32::INFINITY, 0.0, 0.0).unwrap();
                assert!((d2.sqrt() - exact).abs() < 1e-6, "{p}: {} vs {exact}", d2.sqrt());
                assert!((bvh.slot_distance_squared(p, slot) - d2).abs() < 1e-9);
                // A bound just above the answer finds the same distance; one below finds nothing.
                let (_, d2b) = bvh.closest_slot(p, exact * 1.001 + 1e-6, 0.0, 0.0).unwrap();
                assert!((d2b.sqrt() - exact).abs() < 1e-6);
                assert!(bvh.closest_slot(p, exact * 0.999, 0.0, 0.0).is_none());
                // Slack loosens the answer by at most that much, and not at all within the band.
                let (_, d2t) = bvh.closest_slot(p, f32::INFINITY, 0.05, 0.0).unwrap();
                assert!(d2t.sqrt() >= exact - 1e-6 && d2t.sqrt() <= exact + 0.05 + 1e-6);
                let (_, d2b) = bvh.closest_slot(p, f32::INFINITY, 0.05, 0.3).unwrap();
                if d2b.sqrt() <= 0.3 {
                    assert!((d2b.sqrt() - exact).abs() < 1e-6, "exact within the band");
                }
                assert!(d2b.sqrt() <= exact + 0.05 + 1e-6);
            }
        }
    }
}
