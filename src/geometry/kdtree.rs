//! A static 3-D kd-tree for nearest-neighbour distances between point sets.
//!
//! Written here because the tool needs only two queries (distance to the nearest point of a
//! fixed set, and the k nearest distances) and a balanced implicit tree over a sorted array does
//! them in a few dozen lines, where a kd-tree crate would add several dependencies to a build
//! that runs on two cores.

use glam::Vec3;

/// Ranges of at most this many points are scanned by [`KdTree::nearest_from`] instead of split.
const LEAF_SCAN: usize = 8;

/// Stack entries of [`KdTree::nearest_from`]: one per level of the balanced tree.
const NEAREST_STACK: usize = 64;

pub struct KdTree {
    /// Points arranged as an implicit balanced tree: the median of each range is its node.
    points: Vec<Vec3>,
    /// The box of all points (the root node's box).
    lo: Vec3,
    hi: Vec3,
    /// For each point, the tight box of the points of the subtree it is the root of (the
    /// range it is the median of): far tighter than the splitting planes' cells around a
    /// sampled surface, so [`Self::nearest_from`] prunes most of the tree.
    tight: Vec<(Vec3, Vec3)>,
}

impl KdTree {
    pub fn new(mut points: Vec<Vec3>) -> Self {
        build(&mut points, 0);
        let (lo, hi) =
            points.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let mut tight = vec![(Vec3::ZERO, Vec3::ZERO); points.len()];
        tight_boxes(&points, 0, points.len(), &mut tight);
        Self { points, lo, hi, tight }
    }

    /// Distance from `q` to the nearest point of the set; infinite for an empty set.
    pub fn nearest_distance(&self, q: Vec3) -> f32 {
        let mut best = Vec::with_capacity(2);
        self.k_nearest_squared(q, 1, &mut best);
        best.first().map_or(f32::INFINITY, |d2| d2.sqrt())
    }

    /// The points in the tree's order: an in-order layout of the tree, so that neighbours in
    /// the slice are mostly neighbours in space (a good order to run queries in, see
    /// [`Self::nearest_from`]).
    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// The nearest point of the set to `q`: its squared distance and its index in
    /// [`Self::points`]; `None` for an empty set. `hint` (an index, typically the previous
    /// query's answer) seeds the search's bound, which prunes most of the tree at once when
    /// queries come in spatial order; the answer does not depend on it (ties aside).
    pub fn nearest_from(&self, q: Vec3, hint: Option<usize>) -> Option<(f32, usize)> {
        let n = self.points.len();
        if n == 0 {
            return None;
        }
        // The same squared distances as the k-nearest search computes, and an exact minimum:
        // a subtree is skipped only when the tight box of its points is at least the best
        // distance away, and a box's distance never exceeds the (f32) distance of a point in
        // it. So the distance returned is the one a brute-force scan finds.
        let (mut best_d2, mut best_i) = match hint.filter(|&i| i < n) {
            Some(i) => ((self.points[i] - q).length_squared(), i),
            None => (f32::INFINITY, usize::MAX),
        };
        let bound = |lo: usize, hi: usize| {
            let (bmin, bmax) = self.tight[lo + (hi - lo) / 2];
            Self::box_distance_squared(q, bmin, bmax)
        };
        // Depth-first over point ranges, nearer child first; the implicit tree is balanced, so
        // its depth (and the stack, one entry per level) is under 64.
        let mut stack = [(0usize, 0usize, 0f32); NEAREST_STACK];
        stack[0] = (0, n, bound(0, n));
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let (mut lo, mut hi, d) = stack[top];
            if best_i != usize::MAX && d >= best_d2 {
                continue;
            }
            while lo < hi {
                if hi - lo <= LEAF_SCAN {
                    for (i, p) in self.points[lo..hi].iter().enumerate() {
                        let d2 = (*p - q).length_squared();
                        if best_i == usize::MAX || d2 < best_d2 {
                            (best_d2, best_i) = (d2, lo + i);
                        }
                    }
                    break;
                }
                let mid = lo + (hi - lo) / 2;
                let d2 = (self.points[mid] - q).length_squared();
                if best_i == usize::MAX || d2 < best_d2 {
                    (best_d2, best_i) = (d2, mid);
                }
                // Both children are non-empty here (the range has more than LEAF_SCAN points).
                let (dl, dr) = (bound(lo, mid), bound(mid + 1, hi));
                let ((near_lo, near_hi, dn), far) = if dl <= dr {
                    ((lo, mid, dl), (mid + 1, hi, dr))
                } else {
                    ((mid + 1, hi, dr), (lo, mid, dl))
                };
                if far.2 < best_d2 && top < NEAREST_STACK {
                    stack[top] = far;
                    top += 1;
                }
                if dn >= best_d2 {
                    break;
                }
                (lo, hi) = (near_lo, near_hi);
            }
        }
        Some((best_d2, best_i))
    }

    /// Squared distances to the `k` nearest points of the set, ascending (fewer when the set is
    /// smaller). `out` is reused.
    pub fn k_nearest_squared(&self, q: Vec3, k: usize, out: &mut Vec<f32>) {
        out.clear();
        if k > 0 {
            let mut best = Vec::with_capacity(k + 1);
            self.search_k(q, 0, self.points.len(), 0, self.lo, self.hi, k, &mut best);
            out.extend(best.iter().map(|b| b.0));
        }
    }

    /// Squared distance from `q` to the box `[lo, hi]` (0 inside).
    #[inline]
    fn box_distance_squared(q: Vec3, lo: Vec3, hi: Vec3) -> f32 {
        (lo - q).max(q - hi).max(Vec3::ZERO).length_squared()
    }

    /// The two halves of the box of a node split at `at` on `axis`.
    #[inline]
    fn split(lo: Vec3, hi: Vec3, axis: usize, at: f32) -> ((Vec3, Vec3), (Vec3, Vec3)) {
        let (mut left_hi, mut right_lo) = (hi, lo);
        left_hi[axis] = at;
        right_lo[axis] = at;
        ((lo, left_hi), (right_lo, hi))
    }

    #[expect(clippy::too_many_arguments, reason = "the recursion carries the node's range and box")]
    fn search_k(
        &self,
        q: Vec3,
        lo: usize,
        hi: usize,
        axis: usize,
        bmin: Vec3,
        bmax: Vec3,
        k: usize,
        best: &mut Vec<(f32, usize)>,
    ) {
        if lo >= hi || (best.len() == k && Self::box_distance_squared(q, bmin, bmax) >= best[k - 1].0) {
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let p = self.points[mid];
        let d2 = (p - q).length_squared();
        if best.len() < k || d2 < best[best.len() - 1].0 {
            let at = best.partition_point(|b| b.0 <= d2);
            best.insert(at, (d2, mid));
            best.truncate(k);
        }
        let next = (axis + 1) % 3;
        let (left, right) = Self::split(bmin, bmax, axis, p[axis]);
        let ((n_lo, n_hi, n_box), (f_lo, f_hi, f_box)) = if q[axis] < p[axis] {
            ((lo, mid, left), (mid + 1, hi, right))
        } else {
            ((mid + 1, hi, right), (lo, mid, left))
        };
        self.search_k(q, n_lo, n_hi, next, n_box.0, n_box.1, k, best);
        self.search_k(q, f_lo, f_hi, next, f_box.0, f_box.1, k, best);
    }
}

/// Fills `tight[mid]` for the range `lo..hi` (median `mid`) and its subranges; returns the box.
fn tight_boxes(points: &[Vec3], lo: usize, hi: usize, tight: &mut [(Vec3, Vec3)]) -> (Vec3, Vec3) {
    if lo >= hi {
        return (Vec3::INFINITY, Vec3::NEG_INFINITY);
    }
    let mid = lo + (hi - lo) / 2;
    let (a_min, a_max) = tight_boxes(points, lo, mid, tight);
    let (b_min, b_max) = tight_boxes(points, mid + 1, hi, tight);
    let p = points[mid];
    let b = (a_min.min(b_min).min(p), a_max.max(b_max).max(p));
    tight[mid] = b;
    b
}

fn build(points: &mut [Vec3], axis: usize) {
    if points.len() <= 1 {
        return;
    }
    let mid = points.len() / 2;
    points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
    let (left, right) = points.split_at_mut(mid);
    build(left, (axis + 1) % 3);
    build(&mut right[1..], (axis + 1) % 3);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    #[test]
    fn nearest_matches_brute_force() {
        let mut rng = Rng::new(5);
        let mut pt = || Vec3::new(rng.next_f64() as f32, rng.next_f64() as f32, rng.next_f64() as f32);
        let set: Vec<Vec3> = (0..2000).map(|_| pt()).collect();
        let tree = KdTree::new(set.clone());
        for _ in 0..500 {
            let q = pt() * 1.4 - Vec3::splat(0.2);
            let brute = set.iter().map(|p| (*p - q).length()).fold(f32::INFINITY, f32::min);
            assert_eq!(tree.nearest_distance(q), brute);
        }
        assert!(KdTree::new(Vec::new()).nearest_distance(Vec3::ZERO).is_infinite());
        // The hinted search finds the same distance from any hint, and its index is that point.
        let mut hint = None;
        for k in 0..500 {
            let q = pt() * 1.4 - Vec3::splat(0.2);
            let brute = set.iter().map(|p| (*p - q).length_squared()).fold(f32::INFINITY, f32::min);
            let (d2, i) = tree.nearest_from(q, hint).unwrap();
            assert_eq!(d2, brute);
            assert_eq!((tree.points()[i] - q).length_squared(), d2);
            hint = if k % 7 == 0 { Some(k * 3) } else { Some(i) };
        }
        assert_eq!(KdTree::new(Vec::new()).nearest_from(Vec3::ZERO, Some(0)), None);
        // Points on a sphere (a sampled surface, whose subtrees' tight boxes are flat) queried
        // from another sphere beside it, in the tree order of the queries as Chamfer runs them.
        let mut on_sphere = |c: Vec3, r: f32| (pt() - Vec3::splat(0.5)).normalize_or(Vec3::X) * r + c;
        let shell: Vec<Vec3> = (0..3000).map(|_| on_sphere(Vec3::ZERO, 1.0)).collect();
        let queries = KdTree::new((0..500).map(|_| on_sphere(Vec3::new(2.5, 0.3, 0.0), 0.7)).collect());
        let shell_tree = KdTree::new(shell.clone());
        let mut hint = None;
        for &q in queries.points() {
            let brute = shell.iter().map(|p| (*p - q).length_squared()).fold(f32::INFINITY, f32::min);
            let (d2, i) = shell_tree.nearest_from(q, hint).unwrap();
            assert_eq!(d2, brute);
            hint = Some(i);
        }
        // Far from the set (where pruning by splitting planes alone degrades to a full scan).
        let far = Vec3::new(40.0, -25.0, 13.0);
        let brute = set.iter().map(|p| (*p - far).length()).fold(f32::INFINITY, f32::min);
        assert_eq!(tree.nearest_distance(far), brute);
        let mut knn = Vec::new();
        for _ in 0..100 {
            let q = pt();
            let mut brute: Vec<f32> = set.iter().map(|p| (*p - q).length_squared()).collect();
            brute.sort_by(f32::total_cmp);
            tree.k_nearest_squared(q, 8, &mut knn);
            assert_eq!(knn, brute[..8].to_vec());
        }
        KdTree::new(set[..3].to_vec()).k_nearest_squared(Vec3::ZERO, 8, &mut knn);
        assert_eq!(knn.len(), 3, "a set smaller than k gives all its points");
    }
}
