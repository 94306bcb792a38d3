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
}

impl KdTree {
    pub fn new(mut points: Vec<Vec3>) -> Self {
        build(&mut points, 0);
        Self { points }
    }

    /// Distance from `q` to the nearest point of the set; infinite for an empty set.
    pub fn nearest_distance(&self, q: Vec3) -> f32 {
        let mut best = f32::INFINITY;
        self.search(q, 0, self.points.len(), 0, &mut best);
        best.sqrt()
    }

    /// Squared distances to the `k` nearest points of the set, ascending (fewer when the set is
    /// smaller). `out` is reused.
    pub fn k_nearest_squared(&self, q: Vec3, k: usize, out: &mut Vec<f32>) {
        out.clear();
        if k > 0 {
            self.search_k(q, 0, self.points.len(), 0, k, out);
        }
    }

    fn search_k(&self, q: Vec3, lo: usize, hi: usize, axis: usize, k: usize, best: &mut Vec<f32>) {
        if lo >= hi {
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let p = self.points[mid];
        let d2 = (p - q).length_squared();
        if best.len() < k || d2 < best[best.len() - 1] {
            let at = best.partition_point(|&b| b <= d2);
            best.insert(at, d2);
            best.truncate(k);
        }
        let delta = q[axis] - p[axis];
        let next = (axis + 1) % 3;
        let (near, far) = if delta < 0.0 { ((lo, mid), (mid + 1, hi)) } else { ((mid + 1, hi), (lo, mid)) };
        self.search_k(q, near.0, near.1, next, k, best);
        if best.len() < k || delta * delta < best[best.len() - 1] {
            self.search_k(q, far.0, far.1, next, k, best);
        }
    }

    /// `best` holds the squared distance.
    fn search(&self, q: Vec3, lo: usize, hi: usize, axis: usize, best: &mut f32) {
        if lo >= hi {
            return;
        }
        let mid = lo + (hi - lo) / 2;
        let p = self.points[mid];
        let d2 = (p - q).length_squared();
        if d2 < *best {
            *best = d2;
        }
        let delta = q[axis] - p[axis];
        let next = (axis + 1) % 3;
        let (near, far) = if delta < 0.0 { ((lo, mid), (mid + 1, hi)) } else { ((mid + 1, hi), (lo, mid)) };
        self.search(q, near.0, near.1, next, best);
        if delta * delta < *best {
            self.search(q, far.0, far.1, next, best);
        }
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
