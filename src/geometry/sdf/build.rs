//! Building an [`super::SdfGrid`]: narrow-band and coarse-to-fine unsigned distances over the
//! triangle BVH, their certification, and the inside/outside decision (closed meshes by flood
//! fill from the border, open ones by the winding number); the method is in the parent module's
//! docs.

#[allow(unused_imports)]
use super::*;
use crate::geometry::bvh::STACK;

/// Levels of the coarse-to-fine distance pass above the finest (see [`unsigned_distances`]).
pub(super) const COARSE_LEVELS: u32 = 2;

/// Largest excess over the exact distance of any node value, in cells: the bound certified
/// nodes must meet, and the slack of the last pass's searches.
pub(crate) const CERTIFY_TOLERANCE: f32 = 0.5;

/// Slack of the other searches beyond the band, in cells (see [`Bvh::closest_slot`]).
pub(super) const SEARCH_SLACK: f32 = 0.1;

/// One node's unsigned distance: `d`, its closest (or certifying) triangle slot, and `err`, a
/// bound on how much `d` may exceed the exact distance (zero when exact).
#[derive(Clone, Copy, Debug)]
pub(super) struct NodeDistance {
    d: f32,
    slot: u32,
    err: f32,
}

/// Width of the band around the surface whose nodes get their exact distance by scanning
/// triangles (in cells), see [`band_distances`].
pub(super) const BAND_CELLS: f32 = 3.0;

/// Exact distances for the nodes within `band` of the surface. The candidates are the nodes
/// within `band` (per axis) of a leaf box of the hierarchy, which every node closer than `band`
/// to one of the leaf's triangles is. Each candidate then searches the hierarchy for its closest
/// triangle closer than `band` ([`band_closest`]), warm-started from the previous candidate's.
/// Returns per node the squared distance (or `band²` when farther) and the closest slot, the
/// smallest slot among equally close triangles. Threads split the z range, and every node's
/// answer is the same whatever the search order, so the result does not depend on the thread
/// count.
pub(super) fn band_distances(
    bvh: &Bvh,
    layout: &GridLayout,
    band: f32,
    threads: usize,
) -> (Vec<f32>, Vec<u32>) {
    let GridLayout { origin, cell, dims } = *layout;
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let mut d2 = vec![band * band; nx * ny * nz];
    let mut slot = vec![u32::MAX; nx * ny * nz];
    // Index range of nodes within [lo, hi] along one axis.
    let range = |lo: f32, hi: f32, o: f32, n: usize| {
        let a = ((lo - o) / cell).ceil().max(0.0);
        let b = ((hi - o) / cell).floor().min(n as f32 - 1.0);
        (a as usize, b as isize)
    };
    // The pruning of the searches keeps a margin above f32 rounding of the distances, which is
    // relative to the coordinates ([`GridLayout::rounding_margin`]; `components` uses it too).
    let margin = layout.rounding_margin(64.0);
    // Leaf boxes grown by the band, a little more for rounding at its edge.
    let grow = band + cell * 1e-3;
    let leaves: Vec<(Vec3, Vec3)> =
        bvh.nodes.iter().filter(|n| n.is_leaf()).map(|n| (n.min - grow, n.max + grow)).collect();
    let scan = |k_lo: usize, k_hi: usize, d2: &mut [f32], slot: &mut [u32]| {
        let mut candidate = vec![false; d2.len()];
        for &(lo, hi) in &leaves {
            let (k0, k1) = range(lo.z, hi.z, origin.z, nz);
            let (k0, k1) = (k0.max(k_lo), k1.min(k_hi as isize - 1));
            let (j0, j1) = range(lo.y, hi.y, origin.y, ny);
            let (i0, i1) = range(lo.x, hi.x, origin.x, nx);
            if k1 < k0 as isize || j1 < j0 as isize || i1 < i0 as isize {
                continue;
            }
            for k in k0..=k1 as usize {
                for j in j0..=j1 as usize {
                    let base = nx * (j + ny * (k - k_lo));
                    candidate[base + i0..=base + i1 as usize].fill(true);
                }
            }
        }
        let mut hint = u32::MAX;
        for (n, _) in candidate.iter().enumerate().filter(|c| *c.1) {
            let ijk = [n % nx, (n / nx) % ny, k_lo + n / (nx * ny)];
            let (e2, s) = band_closest(bvh, layout, band, ijk, hint, margin);
            if s != u32::MAX {
                d2[n] = e2;
                slot[n] = s;
                hint = s;
            }
        }
    };
    let threads = threads.clamp(1, nz);
    let per = nz.div_ceil(threads);
    let slab = nx * ny * per;
    std::thread::scope(|sc| {
        for (t, (d2, slot)) in d2.chunks_mut(slab).zip(slot.chunks_mut(slab)).enumerate() {
            let scan = &scan;
            let k_lo = t * per;
            let k_hi = (k_lo + per).min(nz);
            if threads == 1 {
                scan(k_lo, k_hi, d2, slot);
            } else {
                sc.spawn(move || scan(k_lo, k_hi, d2, slot));
            }
        }
    });
    (d2, slot)
}

/// What a triangle-by-triangle scan in slot order finds for node `ijk` (at `p`): the closest
/// triangle closer than `band`, found by a search of the hierarchy. The scan, like the old
/// triangle-major band pass whose values this keeps to the bit, skips a triangle when its plane
/// or bounding sphere says it cannot beat the best so far, and f32 rounding of those bounds
/// decides between triangles equally close to within rounding (those sharing the closest vertex
/// or edge, coplanar neighbours). So the search also gathers every triangle within `2 margin`
/// of its best, and when there are several (or the band's edge is that close), the scan's
/// arithmetic is replayed on them in slot order ([`replay_scan`]): the other triangles are
/// farther by more than rounding, so they cannot change its outcome. Returns the squared
/// distance and the slot, or `(band², u32::MAX)` for a node farther than `band`.
pub(super) fn band_closest(
    bvh: &Bvh,
    layout: &GridLayout,
    band: f32,
    ijk: [usize; 3],
    hint: u32,
    margin: f32,
) -> (f32, u32) {
    let GridLayout { origin, cell, .. } = *layout;
    let p = origin + cell * Vec3::new(ijk[0] as f32, ijk[1] as f32, ijk[2] as f32);
    let band2 = band * band;
    let (mut best2, mut best) = (band2, u32::MAX);
    if hint != u32::MAX {
        let e2 = bvh.slot_distance_squared(p, hint);
        if e2 < best2 {
            (best2, best) = (e2, hint);
        }
    }
    if bvh.nodes.is_empty() {
        return (best2, best);
    }
    let widen = |b2: f32| {
        let r = b2.sqrt() + 2.0 * margin;
        r * r
    };
    let mut limit = widen(best2);
    // Triangles within `limit` when they were measured (a superset of those within it at the
    // end); past the buffer, `overflow` asks for a second search that keeps them all.
    let mut near = [(0u32, 0.0f32); 16];
    let (mut n_near, mut overflow) = (0usize, false);
    let mut stack = [(0u32, 0.0f32); STACK];
    let mut top = 1usize;
    stack[0] = (0, bvh.nodes[0].box_distance_squared(p));
    while top > 0 {
        top -= 1;
        let (i, box2) = stack[top];
        if box2 > limit {
            continue;
        }
        let node = &bvh.nodes[i as usize];
        if node.is_leaf() {
            for s in node.slots() {
                let plane = bvh.planes[s];
                let h = plane.truncate().dot(p) - plane.w;
                if h * h > limit {
                    continue;
                }
                let [a, b, c] = bvh.corners[s];
                let e2 = (closest_point_on_triangle(p, a, b, c) - p).length_squared();
                let s = s as u32;
                if e2 < best2 || (e2 == best2 && best != u32::MAX && s < best) {
                    (best2, best) = (e2, s);
                    limit = widen(best2);
                }
                if e2 <= limit {
                    if n_near < near.len() {
                        near[n_near] = (s, e2);
                        n_near += 1;
                    } else {
                        overflow = true;
                    }
                }
            }
        } else {
            let (l, r) = (i + 1, node.index);
            let dl = bvh.nodes[l as usize].box_distance_squared(p);
            let dr = bvh.nodes[r as usize].box_distance_squared(p);
            // The nearer child on top, searched first.
            let (near, far) = if dl <= dr { ((l, dl), (r, dr)) } else { ((r, dr), (l, dl)) };
            if far.1 <= limit {
                stack[top] = far;
                top += 1;
            }
            if near.1 <= limit {
                stack[top] = near;
                top += 1;
            }
        }
    }
    let mut near: Vec<u32> = if overflow {
        triangles_within(bvh, p, limit)
    } else {
        near[..n_near].iter().filter(|t| t.1 <= limit).map(|t| t.0).collect()
    };
    if near.len() <= 1 && limit < band2 {
        return (best2, best);
    }
    near.sort_unstable();
    near.dedup();
    replay_scan(bvh, layout, band, ijk, &near)
}

/// Every triangle slot whose squared distance to `p` is at most `limit`.
fn triangles_within(bvh: &Bvh, p: Vec3, limit: f32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut stack = vec![0u32];
    while let Some(i) = stack.pop() {
        let node = &bvh.nodes[i as usize];
        if node.box_distance_squared(p) > limit {
            continue;
        }
        if node.is_leaf() {
            for s in node.slots() {
                if bvh.slot_distance_squared(p, s as u32) <= limit {
                    out.push(s as u32);
                }
            }
        } else {
            stack.push(node.index);
            stack.push(i + 1);
        }
    }
    out
}

/// The triangle-major band scan's answer at node `ijk` over the triangle slots `slots`
/// (ascending), with its arithmetic to the bit: each triangle covers the nodes within its
/// bounding sphere grown by `band` and within `band` of its plane along the row, and is skipped
/// when its plane distance or bounding sphere cannot beat the best so far.
fn replay_scan(bvh: &Bvh, layout: &GridLayout, band: f32, ijk: [usize; 3], slots: &[u32]) -> (f32, u32) {
    let GridLayout { origin, cell, dims } = *layout;
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let [i, j, k] = ijk;
    let range = |lo: f32, hi: f32, o: f32, n: usize| {
        let a = ((lo - o) / cell).ceil().max(0.0);
        let b = ((hi - o) / cell).floor().min(n as f32 - 1.0);
        (a as usize, b as isize)
    };
    let (mut best, mut dist, mut slot) = (band * band, band, u32::MAX);
    for &s in slots {
        let [a, b, c] = bvh.corners[s as usize];
        let plane = bvh.planes[s as usize];
        let g = (a + b + c) / 3.0;
        let rho = (a - g).length().max((b - g).length()).max((c - g).length());
        let reach = band + rho;
        let (k0, k1) = range(g.z - reach, g.z + reach, origin.z, nz);
        let (j0, j1) = range(g.y - reach, g.y + reach, origin.y, ny);
        if k < k0 || k as isize > k1 || j < j0 || j as isize > j1 {
            continue;
        }
        let n = plane.truncate();
        let dh = n.x * cell;
        let dz = origin.z + cell * k as f32 - g.z;
        let dy = origin.y + cell * j as f32 - g.y;
        let rem = reach * reach - dy * dy - dz * dz;
        if rem <= 0.0 {
            continue;
        }
        let half = rem.sqrt();
        let (i0, i1) = range(g.x - half, g.x + half, origin.x, nx);
        let row = origin + cell * Vec3::new(0.0, j as f32, k as f32);
        let h0 = n.dot(row) - plane.w;
        let (mut a0, mut a1) = (i0 as isize, i1);
        if dh.abs() > 1e-12 {
            let (t0, t1) = ((-band - h0) / dh, (band - h0) / dh);
            a0 = a0.max(t0.min(t1).floor() as isize);
            a1 = a1.min(t0.max(t1).ceil() as isize);
        } else if h0.abs() >= band {
            continue;
        }
        if (i as isize) < a0.max(0) || i as isize > a1 {
            continue;
        }
        let h = h0 + dh * i as f32;
        if h * h >= best {
            continue;
        }
        let p = row + Vec3::new(cell * i as f32, 0.0, 0.0);
        let t = dist + rho;
        if (p - g).length_squared() >= t * t {
            continue;
        }
        let e2 = (closest_point_on_triangle(p, a, b, c) - p).length_squared();
        if e2 < best {
            (best, dist, slot) = (e2, e2.sqrt(), s);
        }
    }
    (best, slot)
}

/// Unsigned distance at every node (see the module docs); returns the distances and, per node,
/// a bound on how much the distance may exceed the exact one.
///
/// 1. Nodes within [`BAND_CELLS`] of the surface: exact, from [`band_distances`].
/// 2. The other nodes of the coarsest lattice (indices multiples of `2^COARSE_LEVELS`): a
///    hierarchy search, warm-started from the previous node in the row.
/// 3. Then, level by level to the finest, the nodes halfway between done ones: those with one,
///    then two, then three coordinates halfway (passes `m = 1, 2, 3`), so that each node's
///    neighbours one step `s` away along its halfway axes are done. [`certify`] bounds the node's
///    distance from those neighbours, and a search runs when the bounds are too far apart.
///
/// Searches beyond the band may stop within [`SEARCH_SLACK`] cells of the exact distance (the
/// last pass, which nothing depends on, within [`CERTIFY_TOLERANCE`]); the slack is carried in
/// the error bound. Within a pass, nodes depend only on earlier passes. They are processed in z
/// slices over `threads`, so the result does not depend on the thread count.
pub(super) fn unsigned_distances(bvh: &Bvh, layout: &GridLayout, threads: usize) -> (Vec<f32>, Vec<f32>) {
    let GridLayout { origin, cell, dims } = *layout;
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let band = BAND_CELLS * cell;
    let (band_d2, band_slot) = band_distances(bvh, layout, band, threads);
    let unknown = NodeDistance { d: f32::NAN, slot: u32::MAX, err: 0.0 };
    let mut nodes: Vec<NodeDistance> = band_d2
        .iter()
        .zip(&band_slot)
        .map(|(&d2, &slot)| {
            if slot != u32::MAX && d2 < band * band {
                NodeDistance { d: d2.sqrt(), slot, err: 0.0 }
            } else {
                unknown
            }
        })
        .collect();
    let tolerance = CERTIFY_TOLERANCE * cell;
    let mut passes = vec![(COARSE_LEVELS, 0usize)];
    for level in (0..COARSE_LEVELS).rev() {
        passes.extend((1..=3).map(|m| (level, m)));
    }
    for (level, m) in passes {
        let step = 1usize << level;
        let done = &nodes;
        let last = level == 0 && m == 3;
        let search = Search { slack: if last { tolerance } else { SEARCH_SLACK * cell }, band };
        // This pass's nodes in z slice k.
        let slice = |k: usize| -> Vec<(usize, NodeDistance)> {
            let mut out = Vec::new();
            let halfway = |x: usize| m > 0 && !x.is_multiple_of(2 * step);
            let k_half = halfway(k);
            for j in (0..ny).step_by(step) {
                let j_half = halfway(j);
                let mut prev: Option<u32> = None;
                for i in (0..nx).step_by(step) {
                    let split = [halfway(i), j_half, k_half];
                    if split.iter().filter(|&&h| h).count() != m {
                        continue;
                    }
                    let index = i + nx * (j + ny * k);
                    if done[index].slot != u32::MAX {
                        // In the band: exact already.
                        prev = Some(done[index].slot);
                        continue;
                    }
                    let p = origin + cell * Vec3::new(i as f32, j as f32, k as f32);
                    let node = if m == 0 {
                        let node = closest(bvh, p, prev, search);
                        prev = Some(node.slot);
                        node
                    } else {
                        certify(bvh, done, p, [i, j, k], split, step, layout, tolerance, search)
                    };
                    out.push((index, node));
                }
            }
            out
        };
        let ks: Vec<usize> = (0..nz).step_by(step).collect();
        let results: Vec<Vec<(usize, NodeDistance)>> = if threads <= 1 || ks.len() < 2 {
            ks.iter().map(|&k| slice(k)).collect()
        } else {
            let t = threads.min(ks.len());
            std::thread::scope(|sc| {
                let handles: Vec<_> = (0..t)
                    .map(|r| {
                        let (ks, slice) = (&ks, &slice);
                        // Slices dealt round-robin: neighbouring slices cost about the same.
                        sc.spawn(move || ks.iter().skip(r).step_by(t).map(|&k| slice(k)).collect::<Vec<_>>())
                    })
                    .collect();
                handles.into_iter().flat_map(|h| h.join().expect("distance worker panicked")).collect()
            })
        };
        for (index, node) in results.into_iter().flatten() {
            nodes[index] = node;
        }
    }
    nodes.into_iter().map(|n| (n.d, n.err)).unzip()
}

/// A node halfway between done nodes along its `split` axes, bounded from its done neighbours
/// (see [`unsigned_distances`]).
#[allow(clippy::too_many_arguments)]
pub(super) fn certify(
    bvh: &Bvh,
    done: &[NodeDistance],
    p: Vec3,
    ijk: [usize; 3],
    split: [bool; 3],
    step: usize,
    layout: &GridLayout,
    tolerance: f32,
    search: Search,
) -> NodeDistance {
    let GridLayout { cell, dims, .. } = *layout;
    let [nx, ny, _] = dims.map(|d| d as usize);
    // The split axes, ascending (fixed-size: this runs for most nodes of the grid).
    let mut axes_buf = [0usize; 3];
    let mut n_axes = 0;
    for (a, &halfway) in split.iter().enumerate() {
        if halfway {
            axes_buf[n_axes] = a;
            n_axes += 1;
        }
    }
    let axes = &axes_buf[..n_axes];
    if axes.iter().any(|&a| ijk[a] + step >= dims[a] as usize) {
        // At the upper boundary, without neighbours on both sides: search.
        let hint = axes.first().map(|&a| {
            let mut q = ijk;
            q[a] -= step;
            done[q[0] + nx * (q[1] + ny * q[2])].slot
        });
        return closest(bvh, p, hint, search);
    }
    let s = step as f32 * cell;
    let (mut best_slot, mut best_d2) = (u32::MAX, f32::INFINITY);
    // Triangles already measured (stencils share most of them).
    let mut seen = [u32::MAX; 8];
    let mut n_seen = 0;
    let mut lower = f32::NEG_INFINITY;
    // One stencil: the nodes p + s Σ_a o_a e_a for the given offset patterns, all at distance
    // r s from p, with p their centroid (equal weights), so Σλ|q - p|² = r² s².
    let mut stencil = |offsets: &[[i32; 3]], r: f32| {
        let (mut sum, mut lower_min) = (0.0_f32, f32::INFINITY);
        for o in offsets {
            let q: [usize; 3] =
                std::array::from_fn(|a| (ijk[a] as isize + o[a] as isize * step as isize) as usize);
            let c = done[q[0] + nx * (q[1] + ny * q[2])];
            // Lower bounds of the neighbours' true distances.
            let l = c.d - c.err;
            sum += l;
            lower_min = lower_min.min(l);
            if !seen[..n_seen].contains(&c.slot) {
                if n_seen < seen.len() {
                    seen[n_seen] = c.slot;
                    n_seen += 1;
                }
                let d2 = bvh.slot_distance_squared(p, c.slot);
                if d2 < best_d2 {
                    best_d2 = d2;
                    best_slot = c.slot;
                }
            }
        }
        let delta = lower_min - r * s;
        if delta > 0.0 {
            let mean = sum / offsets.len() as f32;
            lower = lower.max(mean - r * r * s * s / (2.0 * delta));
        }
    };
    let unit = |a: usize, sign: i32| {
        let mut o = [0; 3];
        o[a] = sign;
        o
    };
    // Along each split axis (distance s).
    let mut along = [[0i32; 3]; 6];
    for (x, &a) in axes.iter().enumerate() {
        along[2 * x] = unit(a, -1);
        along[2 * x + 1] = unit(a, 1);
    }
    stencil(&along[..2 * axes.len()], 1.0);
    // Diagonals within each pair of split axes (distance s √2).
    for (x, &a) in axes.iter().enumerate() {
        for &b in &axes[x + 1..] {
            let diag: [[i32; 3]; 4] = [(-1, -1), (-1, 1), (1, -1), (1, 1)].map(|(u, v)| {
                let mut o = [0; 3];
                o[a] = u;
                o[b] = v;
                o
            });
            stencil(&diag, std::f32::consts::SQRT_2);
        }
    }
    // The corners of the coarser cell, for a cell centre (distance s √3).
    if axes.len() == 3 {
        let corners: [[i32; 3]; 8] = std::array::from_fn(|c| {
            [
                if c & 1 == 0 { -1 } else { 1 },
                if c & 2 == 0 { -1 } else { 1 },
                if c & 4 == 0 { -1 } else { 1 },
            ]
        });
        stencil(&corners, 3f32.sqrt());
    }
    let upper = best_d2.sqrt();
    let gap = upper - lower;
    if gap <= tolerance {
        return NodeDistance { d: upper, slot: best_slot, err: gap.max(0.0) };
    }
    closest(bvh, p, Some(best_slot), search)
}

/// The closest triangle slot to `p` and its distance, starting from the bound that `hint`
/// (a nearby node's closest triangle) gives.
#[inline]
pub(super) fn closest(bvh: &Bvh, p: Vec3, hint: Option<u32>, search: Search) -> NodeDistance {
    let (slot, d) = if let Some(h) = hint {
        let bound = bvh.slot_distance_squared(p, h).sqrt();
        match bvh.closest_slot(p, bound, search.slack, search.band) {
            Some((s, d2)) => (s, d2.sqrt()),
            None => (h, bound),
        }
    } else {
        // `None` only when no triangle is at a finite distance, which the range check before the
        // build rules out; slot 0 then keeps the node's answer a real (if infinite) distance.
        let found = bvh.closest_slot(p, f32::INFINITY, search.slack, search.band);
        let (s, d2) = found.unwrap_or_else(|| (0, bvh.slot_distance_squared(p, 0)));
        (s, d2.sqrt())
    };
    NodeDistance { d, slot, err: if d > search.band { search.slack } else { 0.0 } }
}

/// How closely the distance searches work: exact up to `band`, within `slack` beyond it.
#[derive(Clone, Copy, Debug)]
pub(super) struct Search {
    slack: f32,
    band: f32,
}

/// True when every edge of the welded mesh is traversed as often in each direction, i.e. the
/// triangles form a closed, consistently oriented surface (possibly several, possibly
/// overlapping). Then the winding number is integer and locally constant off the surface.
pub(super) fn is_closed(mesh: &TriMesh) -> bool {
    let (welded, _) = mesh.welded();
    let mut edges: Vec<(u64, i32)> = Vec::with_capacity(3 * welded.num_triangles());
    for t in &welded.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
            edges.push((key, if a < b { 1 } else { -1 }));
        }
    }
    edges.sort_unstable_by_key(|e| e.0);
    edges.chunk_by(|a, b| a.0 == b.0).all(|run| run.iter().map(|e| e.1).sum::<i32>() == 0)
}

/// Components of nodes joined by overlapping surface-free balls (see the module docs): for
/// every node its component's root, and for every root its node with the largest radius.
/// `radius` holds lower bounds of each node's distance to the surface.
pub(super) fn components(radius: &[f32], layout: &GridLayout) -> (Vec<u32>, Vec<(u32, u32)>) {
    let GridLayout { cell, dims, .. } = *layout;
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let n = radius.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut a: u32) -> u32 {
        while parent[a as usize] != a {
            let up = parent[parent[a as usize] as usize];
            parent[a as usize] = up;
            a = up;
        }
        a
    }
    // Overlapping balls, with a margin far above f32 rounding of the distances (relative to the
    // coordinates). Two nodes a cell apart across a face square to their segment have exact
    // distances that sum to the cell; a fixed 1e-4-cell margin let rounding join a phone's
    // inside to the outside 1.9 m from the origin (every inside node was then signed outside).
    let margin = layout.rounding_margin(16.0);
    let joined = |a: usize, b: usize| radius[a] + radius[b] > cell + margin;
    let union = |parent: &mut Vec<u32>, a: usize, b: usize| {
        let (ra, rb) = (find(parent, a as u32), find(parent, b as u32));
        if ra != rb {
            // The smaller index becomes the root: deterministic.
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            parent[hi as usize] = lo;
        }
    };
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let a = i + nx * (j + ny * k);
                if i + 1 < nx && joined(a, a + 1) {
                    union(&mut parent, a, a + 1);
                }
                if j + 1 < ny && joined(a, a + nx) {
                    union(&mut parent, a, a + nx);
                }
                if k + 1 < nz && joined(a, a + nx * ny) {
                    union(&mut parent, a, a + nx * ny);
                }
            }
        }
    }
    let mut root_of = vec![0u32; n];
    let mut rep: Vec<u32> = vec![u32::MAX; n];
    for a in 0..n {
        let r = find(&mut parent, a as u32);
        root_of[a] = r;
        let best = &mut rep[r as usize];
        if *best == u32::MAX || radius[a] > radius[*best as usize] {
            *best = a as u32;
        }
    }
    let reps = (0..n as u32).filter(|&r| rep[r as usize] != u32::MAX).map(|r| (r, rep[r as usize])).collect();
    (root_of, reps)
}

/// Inside flags for a closed mesh: one winding number per component, at its representative.
/// The winding number's expansions over `bvh` are built while the components are found.
pub(super) fn inside_closed(
    bvh: &Bvh,
    dist: &[f32],
    err: &[f32],
    layout: &GridLayout,
    threads: usize,
) -> Vec<bool> {
    let radius: Vec<f32> = dist.iter().zip(err).map(|(d, e)| d - e).collect();
    let beta = WindingNumber::DEFAULT_BETA;
    let (wn, (root_of, reps)) = if threads > 1 {
        std::thread::scope(|sc| {
            let wn = sc.spawn(|| WindingNumber::from_bvh_with_threads(bvh, beta, threads));
            let found = components(&radius, layout);
            (wn.join().expect("expansion worker panicked"), found)
        })
    } else {
        (WindingNumber::from_bvh(bvh, beta), components(&radius, layout))
    };
    let points: Vec<Vec3> = reps.iter().map(|&(_, r)| layout.node_position(r as usize)).collect();
    let w = wn.query_many_with_threads(&points, threads);
    let mut inside_root = vec![false; dist.len()];
    for (&(root, _), w) in reps.iter().zip(w) {
        inside_root[root as usize] = w > 0.5;
    }
    root_of.iter().map(|&r| inside_root[r as usize]).collect()
}

/// Inside flags for a mesh with holes whose capped version is closed.
///
/// Write the open mesh's winding number as `w = w_capped - w_cap`, with `w_cap` that of the cap
/// fans alone. `w_capped` is an integer, constant on components of space off the capped
/// surface, so it is found per component as for a closed mesh (balls now avoid the caps too,
/// using a bounding sphere of every cap triangle). A cap loop whose fan fits in a ball of radius
/// `R` about its apex subtends at most `2π (1 - √(1 - R²/D²))` from distance `D > R`. Where these
/// bounds sum to less than one half, `|w_cap| < 1/2`, so `w > 1/2` exactly when `w_capped ≥ 1`.
/// Elsewhere, near a hole, `w_cap` is evaluated. Nodes in components that hug the surface (no
/// ball as large as a cell) take the open mesh's winding number directly.
pub(super) fn inside_open(
    mesh: &TriMesh,
    capped: &TriMesh,
    bvh: &Bvh,
    dist: &[f32],
    err: &[f32],
    layout: &GridLayout,
    threads: usize,
) -> Vec<bool> {
    let cell = layout.cell;
    let n = dist.len();
    let caps = &capped.triangles[mesh.num_triangles()..];
    // Bounding spheres of the cap triangles, and of each loop's fan (about its apex, the third
    // corner that `TriMesh::capped` gives every fan triangle).
    let spheres: Vec<(Vec3, f32)> = caps
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| capped.positions[i as usize]);
            let g = (a + b + c) / 3.0;
            (g, (a - g).length().max((b - g).length()).max((c - g).length()))
        })
        .collect();
    let mut loops: Vec<(u32, f32)> = Vec::new();
    for t in caps {
        let apex = t[2];
        let reach = capped.positions[t[0] as usize]
            .distance(capped.positions[apex as usize])
            .max(capped.positions[t[1] as usize].distance(capped.positions[apex as usize]));
        match loops.iter_mut().find(|l| l.0 == apex) {
            Some(l) => l.1 = l.1.max(reach),
            None => loops.push((apex, reach)),
        }
    }
    let position = |a: usize| layout.node_position(a);
    let radius: Vec<f32> = (0..n)
        .map(|a| {
            let p = position(a);
            let to_caps = spheres.iter().map(|&(g, r)| (p - g).length() - r).fold(f32::INFINITY, f32::min);
            (dist[a] - err[a]).min(to_caps.max(0.0))
        })
        .collect();
    let (root_of, reps) = components(&radius, layout);
    // Components with a real ball: the capped winding number (an integer) at the representative.
    let big: Vec<(u32, u32)> = reps.iter().copied().filter(|&(_, r)| radius[r as usize] >= cell).collect();
    let wn_capped = WindingNumber::new(capped);
    let w_big = wn_capped.query_many_with_threads(
        &big.iter().map(|&(_, r)| position(r as usize)).collect::<Vec<_>>(),
        threads,
    );
    let mut capped_root = vec![None; n];
    for (&(root, _), w) in big.iter().zip(w_big) {
        capped_root[root as usize] = Some(w.round());
    }
    // Nodes that need a winding number of their own: near the surface, or near a hole.
    let near_hole = |p: Vec3| {
        let bound: f32 = loops
            .iter()
            .map(|&(apex, r)| {
                let d = p.distance(capped.positions[apex as usize]);
                if d <= r { 1.0 } else { 0.5 * (1.0 - (1.0 - (r / d).powi(2)).sqrt()) }
            })
            .sum();
        bound >= 0.5 - 1e-3
    };
    let mut inside = vec![false; n];
    let (mut direct, mut holes) = (Vec::new(), Vec::new());
    for a in 0..n {
        match capped_root[root_of[a] as usize] {
            None => direct.push(a),
            Some(k) if near_hole(position(a)) => holes.push((a, k)),
            Some(k) => inside[a] = k >= 1.0,
        }
    }
    let wn = WindingNumber::from_bvh(bvh, WindingNumber::DEFAULT_BETA);
    let w = wn.query_many_with_threads(&direct.iter().map(|&a| position(a)).collect::<Vec<_>>(), threads);
    for (&a, w) in direct.iter().zip(w) {
        inside[a] = w > 0.5;
    }
    let cap_mesh = TriMesh::new(capped.positions.clone(), caps.to_vec());
    let wn_cap = WindingNumber::new(&cap_mesh);
    let w =
        wn_cap.query_many_with_threads(&holes.iter().map(|&(a, _)| position(a)).collect::<Vec<_>>(), threads);
    for (&(a, k), w_cap) in holes.iter().zip(w) {
        inside[a] = k - w_cap > 0.5;
    }
    inside
}
