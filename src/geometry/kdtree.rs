//! A static 3-D kd-tree for nearest-neighbour distances between point sets.
//!
//! Written here because the tool needs only two queries (distance to the nearest point of a
//! fixed set, and the k nearest distances) and a balanced implicit tree over a sorted array does
//! them in a few dozen lines, where a kd-tree crate would add several dependencies to a build
//! that runs on two cores.

use glam::Vec3;

pub struct KdTree {
    /// Points arranged as an implicit balanced tree: the median of each range is its node.
    points: Vec<Vec3>,
    /// The box of all points (the root node's box).
    lo: Vec3,
    hi: Vec3,
}

impl KdTree {
    pub fn new(mut points: Vec<Vec3>) -> Self {
        build(&mut points, 0);
        let (lo, hi) =
            points.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        Self { points, lo, hi }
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
        let mut best: Vec<(f32, usize)> = Vec::with_capacity(2);
        best.extend(
            hint.filter(|&i| i < self.points.len()).map(|i| ((self.points[i] - q).length_squared(), i)),
        );
        self.search_k(q, 0, self.points.len(), 0, self.lo, self.hi, 1, &mut best);
        best.first().copied()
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
