//! Signed distance to a mesh: closest-point distance with the sign from the winding number, as
//! exact point queries ([`MeshSdf`]) and as the object SDF grid ([`SdfGrid`]).
//!
//! # The SDF grid
//!
//! [`SdfGrid::build`] samples the signed distance on the nodes of a regular grid of cubic cells
//! around the mesh, and [`SdfGrid::value`] interpolates it trilinearly. The grid is built once per
//! object and evaluated, for a uniformly scaled object, through the paper's Eq. S5
//! `S_s(p) = s S_0(p / s)` ([`SdfGrid::scaled_value_and_gradient`]) without being rebuilt.
//!
//! **Unsigned distance, exact at every node.** Each node's distance is the exact closest-point
//! distance to the mesh (f32 arithmetic). It comes from a branch-and-bound search of a triangle
//! hierarchy. The search starts with an upper bound, the distance to the triangle closest to the
//! previous node in the same row, which prunes nearly all of the tree. Nodes are processed in
//! z slices spread over the available cores. Every slice starts its rows from an unbounded
//! search, so the values do not depend on the number of threads.
//!
//! **Sign, from the winding number, exact for closed meshes.** When every edge of the welded
//! mesh is used as often in one direction as in the other (closed and consistently oriented,
//! overlapping shells allowed), the winding number is an integer that is constant on each
//! connected piece of space off the surface. The open ball of radius `d(p)` about a node holds
//! no surface. Two neighbouring nodes `p` and `q` with `d(p) + d(q) > |p - q|` have overlapping
//! balls, so the segment between them misses the surface and they share the winding number.
//! Nodes joined this way form components (union–find). The winding number is evaluated once per
//! component, at its node farthest from the surface ([`WindingNumber`], accurate to about 1e-3
//! there), and a node is inside when it exceeds one half. Typically this means a few thousand
//! evaluations (nodes right at the surface form their own small components) instead of one per
//! node. Meshes that are not closed have a winding number that varies smoothly off the surface,
//! so there it is evaluated at every node (slower; still multithreaded).
//!
//! **Interpolation error.** Node values are exact; between nodes the trilinear interpolant of a
//! 1-Lipschitz function is within `√3/2` cells of the true distance. Near a flat or gently
//! curved surface the error is of order `h²κ`, for cell size `h` and curvature `κ`. Near the
//! medial axis (creases of the distance field) it can reach a good fraction of a cell.
//!
//! **Outside the grid box**, a point is clamped to the box and the distance from the point to
//! the box is added: `S(p) = S(clamp(p)) + |p - clamp(p)|`. The true distance is 1-Lipschitz, so
//! this is an upper bound of the true distance (up to the interpolation error at the box face).
//! It keeps growing away from the object, and its gradient has the outward unit direction in the
//! clamped coordinates, so following `-∇S` leads back to the grid and the object. The box
//! extends at least two cells beyond the mesh, so the value there is positive.

use glam::Vec3;

use super::bvh::Bvh;
use super::mesh::{Aabb, MeshError, TriMesh};
use super::query::{ClosestPoint, MeshBvh};
use super::winding::WindingNumber;

/// Exact signed distance queries on one mesh: negative inside (winding number > 0.5), positive
/// outside. The magnitude is the unsigned distance to the surface, never scaled by the winding
/// number, so open meshes still get a sign and an honest distance.
pub struct MeshSdf {
    bvh: MeshBvh,
    winding: WindingNumber,
}

/// A signed-distance query's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SignedDistance {
    /// Negative inside (m).
    pub distance: f32,
    pub closest: ClosestPoint,
}

impl MeshSdf {
    pub fn new(mesh: &TriMesh) -> Result<Self, MeshError> {
        Ok(Self { bvh: MeshBvh::new(mesh)?, winding: WindingNumber::new(mesh) })
    }

    pub fn bvh(&self) -> &MeshBvh {
        &self.bvh
    }

    pub fn winding(&self) -> &WindingNumber {
        &self.winding
    }

    pub fn query(&self, p: Vec3) -> SignedDistance {
        let closest = self.bvh.closest_point(p);
        let sign = if self.winding.is_inside(p) { -1.0 } else { 1.0 };
        SignedDistance { distance: sign * closest.distance, closest }
    }

    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.query(p).distance
    }
}

/// How to lay out an [`SdfGrid`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SdfGridOptions {
    /// Number of cells along the longest axis of the padded box (at least 8).
    pub resolution: u32,
    /// Margin added on every side, as a fraction of the mesh's largest extent. The margin is
    /// never less than two cells.
    pub padding: f32,
}

impl Default for SdfGridOptions {
    fn default() -> Self {
        Self { resolution: 64, padding: 0.25 }
    }
}

/// The scaled object SDF `S_s(p) = s S_0(p / s)` (paper Eq. S5) and its derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScaledSdf {
    /// `S_s(p)` (m).
    pub value: f32,
    /// `∂S_s/∂p = ∇S_0(p / s)`.
    pub grad_p: Vec3,
    /// `∂S_s/∂s = S_0(p / s) - ∇S_0(p / s) · p / s`.
    pub d_ds: f32,
}

/// Signed distance to a mesh sampled on a regular grid and interpolated trilinearly: negative
/// inside. See the module docs for how it is built and how accurate it is.
#[derive(Clone, Debug, PartialEq)]
pub struct SdfGrid {
    /// Position of node (0, 0, 0).
    origin: Vec3,
    /// Edge length of the cubic cells (m).
    cell: f32,
    /// Nodes along x, y and z.
    dims: [u32; 3],
    /// Node values, x fastest: index `i + nx (j + ny k)`.
    values: Vec<f32>,
}

impl SdfGrid {
    /// Samples the signed distance to `mesh` on a grid laid out by `options`.
    pub fn build(mesh: &TriMesh, options: SdfGridOptions) -> Result<Self, MeshError> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = std::env::var("SDF_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(threads);
        Self::build_with_threads(mesh, options, threads)
    }

    pub(crate) fn build_with_threads(
        mesh: &TriMesh,
        options: SdfGridOptions,
        threads: usize,
    ) -> Result<Self, MeshError> {
        mesh.sanity_check()?;
        let (origin, cell, dims) = layout(mesh, options);
        let t0 = std::time::Instant::now();
        let bvh = Bvh::build(mesh, 4);
        let t1 = t0.elapsed();
        let (mut values, errors) = unsigned_distances(&bvh, origin, cell, dims, threads.max(1));
        let t2 = t0.elapsed();
        let closed = is_closed(mesh);
        let t3 = t0.elapsed();
        let inside = if closed {
            let r = inside_closed(mesh, &values, &errors, origin, cell, dims);
            if std::env::var("SDF_T").is_ok() { eprintln!("bvh {t1:?} dist {t2:?} closed {t3:?} sign {:?}", t0.elapsed()); }
            r
        } else {
            let wn = WindingNumber::new(mesh);
            let points: Vec<Vec3> = (0..values.len()).map(|n| node_position(origin, cell, dims, n)).collect();
            wn.query_many_with_threads(&points, threads).into_iter().map(|w| w > 0.5).collect()
        };
        for (v, inside) in values.iter_mut().zip(inside) {
            if inside {
                *v = -*v;
            }
        }
        Ok(Self { origin, cell, dims, values })
    }

    /// The box spanned by the grid nodes.
    pub fn bounds(&self) -> Aabb {
        let span = Vec3::new(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        ) * self.cell;
        Aabb { min: self.origin, max: self.origin + span }
    }

    /// Nodes along x, y and z.
    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }

    /// Edge length of the cubic cells (m).
    pub fn cell_size(&self) -> f32 {
        self.cell
    }

    /// Node values, x fastest: node `(i, j, k)` is at `i + nx (j + ny k)` and sits at
    /// `bounds().min + (i, j, k) * cell_size()`.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The value stored at node `(i, j, k)`.
    pub fn node_value(&self, i: u32, j: u32, k: u32) -> f32 {
        let [nx, ny, _] = self.dims;
        self.values[(i + nx * (j + ny * k)) as usize]
    }

    /// The signed distance at `p`: trilinear inside the grid box; outside, the value at the
    /// clamped point plus the distance to the box.
    pub fn value(&self, p: Vec3) -> f32 {
        let b = self.bounds();
        let q = p.clamp(b.min, b.max);
        let (cell, t) = self.locate(q);
        let c = self.corners(cell);
        let x00 = c[0] + t.x * (c[1] - c[0]);
        let x10 = c[2] + t.x * (c[3] - c[2]);
        let x01 = c[4] + t.x * (c[5] - c[4]);
        let x11 = c[6] + t.x * (c[7] - c[6]);
        let y0 = x00 + t.y * (x10 - x00);
        let y1 = x01 + t.y * (x11 - x01);
        let v = y0 + t.z * (y1 - y0);
        if q == p { v } else { v + (p - q).length() }
    }

    /// [`Self::value`] and its gradient with respect to `p`: the exact gradient of the trilinear
    /// interpolant inside the box (on a face between cells, that of the cell with the larger
    /// index, except at the upper box face); outside, along clamped axes, the outward direction
    /// from the box.
    pub fn value_and_gradient(&self, p: Vec3) -> (f32, Vec3) {
        let b = self.bounds();
        let q = p.clamp(b.min, b.max);
        let (cell, t) = self.locate(q);
        let c = self.corners(cell);
        let (u, v, w) = (t.x, t.y, t.z);
        let x00 = c[0] + u * (c[1] - c[0]);
        let x10 = c[2] + u * (c[3] - c[2]);
        let x01 = c[4] + u * (c[5] - c[4]);
        let x11 = c[6] + u * (c[7] - c[6]);
        let y0 = x00 + v * (x10 - x00);
        let y1 = x01 + v * (x11 - x01);
        let value = y0 + w * (y1 - y0);
        // d/du of the interpolant, bilinear in (v, w), and likewise for v and w.
        let dx0 = (c[1] - c[0]) + v * ((c[3] - c[2]) - (c[1] - c[0]));
        let dx1 = (c[5] - c[4]) + v * ((c[7] - c[6]) - (c[5] - c[4]));
        let du = dx0 + w * (dx1 - dx0);
        let dv = (x10 - x00) + w * ((x11 - x01) - (x10 - x00));
        let dw = y1 - y0;
        let grad = Vec3::new(du, dv, dw) / self.cell;
        if q == p {
            return (value, grad);
        }
        let d = p - q;
        let len = d.length();
        let dir = d / len;
        let pick = |outside: bool, out: f32, inside: f32| if outside { out } else { inside };
        let grad = Vec3::new(
            pick(d.x != 0.0, dir.x, grad.x),
            pick(d.y != 0.0, dir.y, grad.y),
            pick(d.z != 0.0, dir.z, grad.z),
        );
        (value + len, grad)
    }

    /// The SDF of the object scaled by `s` about the origin, `S_s(p) = s S_0(p / s)` (paper
    /// Eq. S5), with its gradient in `p` and its derivative in `s`, from the unscaled grid.
    /// `s` must be positive.
    pub fn scaled_value_and_gradient(&self, p: Vec3, s: f32) -> ScaledSdf {
        debug_assert!(s > 0.0, "scale must be positive, got {s}");
        let q = p / s;
        let (v, g) = self.value_and_gradient(q);
        ScaledSdf { value: s * v, grad_p: g, d_ds: v - g.dot(q) }
    }

    /// The cell holding `q` (a point in the box) and the position of `q` in it, in `[0, 1]³`.
    #[inline]
    fn locate(&self, q: Vec3) -> ([u32; 3], Vec3) {
        let u = (q - self.origin) / self.cell;
        let mut cell = [0u32; 3];
        let mut t = Vec3::ZERO;
        for a in 0..3 {
            let i = (u[a].floor().max(0.0) as u32).min(self.dims[a] - 2);
            cell[a] = i;
            t[a] = (u[a] - i as f32).clamp(0.0, 1.0);
        }
        (cell, t)
    }

    /// The values at the eight corners of `cell`, x fastest then y then z.
    #[inline]
    fn corners(&self, [i, j, k]: [u32; 3]) -> [f32; 8] {
        let [nx, ny, _] = self.dims.map(|d| d as usize);
        let base = i as usize + nx * (j as usize + ny * k as usize);
        let (dy, dz) = (nx, nx * ny);
        let v = &self.values;
        [
            v[base],
            v[base + 1],
            v[base + dy],
            v[base + dy + 1],
            v[base + dz],
            v[base + dz + 1],
            v[base + dz + dy],
            v[base + dz + dy + 1],
        ]
    }
}

/// Grid origin, cell size and node counts for `mesh`.
fn layout(mesh: &TriMesh, options: SdfGridOptions) -> (Vec3, f32, [u32; 3]) {
    let bounds = mesh.aabb().expect("checked mesh has vertices");
    let res = options.resolution.max(8);
    let extent = bounds.extent();
    let size = extent.max_element().max(1e-6);
    let padding = if options.padding.is_finite() { options.padding.max(0.0) } else { 0.0 };
    // At least two cells: pad >= 2 (size + 2 pad) / res  <=>  pad >= 2 size / (res - 4).
    let pad = (padding * size).max(2.0 * size / (res - 4) as f32);
    let cell = (size + 2.0 * pad) / res as f32;
    let mut dims = [0u32; 3];
    let mut origin = Vec3::ZERO;
    for a in 0..3 {
        // The longest axis gets exactly `res` cells; shorter ones what their padded extent needs.
        let cells = (((extent[a] + 2.0 * pad) / cell) - 1e-3).ceil().max(1.0) as u32;
        let cells = if extent[a] == extent.max_element() { res } else { cells.min(res) };
        dims[a] = cells + 1;
        origin[a] = bounds.center()[a] - 0.5 * cells as f32 * cell;
    }
    (origin, cell, dims)
}

#[inline]
fn node_position(origin: Vec3, cell: f32, [nx, ny, _]: [u32; 3], n: usize) -> Vec3 {
    let (nx, ny) = (nx as usize, ny as usize);
    let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
    origin + cell * Vec3::new(i as f32, j as f32, k as f32)
}

/// Levels of the coarse-to-fine distance pass above the finest (see [`unsigned_distances`]).
const COARSE_LEVELS: u32 = 2;

/// Largest excess over the exact distance accepted for a certified node, in cells.
pub(crate) const CERTIFY_TOLERANCE: f32 = 0.5;

/// One node's unsigned distance: `d`, its closest (or certifying) triangle slot, and `err`, a
/// bound on how much `d` may exceed the exact distance (zero when exact).
#[derive(Clone, Copy, Debug)]
struct NodeDistance {
    d: f32,
    slot: u32,
    err: f32,
}

/// Unsigned distance at every node, coarse to fine (see the module docs); returns the distances
/// and their error bounds.
///
/// Level `L` holds the nodes whose indices are all multiples of `2^L` (and not all multiples of
/// `2^(L+1)`, except on the coarsest level). The coarsest level is searched exactly. A node on a
/// finer level sits at the centre of an edge, face or cell of the next coarser lattice. Its
/// `2^m` corners `q` are done, and they bound its distance from both sides:
/// - above, by the distance to each corner's closest triangle (`u`, a real distance);
/// - below, by semiconcavity: where the distance to the surface is at least `δ > 0`, it is the
///   minimum of functions `|x - y|` whose Hessians are at most `I / δ`. So `d - |x|²/(2δ)` is
///   concave there, and `d(p) ≥ mean(d(q)) - m s²/(2δ)` for the corners' centre `p` (spacing
///   `s`). Here `δ` is the smallest corner lower bound minus the distance `s √m` to the farthest
///   point of the box.
///
/// If `u` minus the lower bound is within the tolerance, the node takes `u` with that error
/// bound. Otherwise (near the surface or the medial axis) it is searched exactly, starting from
/// the bound `u`. Each level's nodes depend only on coarser levels and are processed in z slices
/// over `threads`, so the result does not depend on the thread count.
fn unsigned_distances(
    bvh: &Bvh,
    origin: Vec3,
    cell: f32,
    dims: [u32; 3],
    threads: usize,
) -> (Vec<f32>, Vec<f32>) {
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let n = nx * ny * nz;
    let mut nodes = vec![NodeDistance { d: f32::NAN, slot: u32::MAX, err: 0.0 }; n];
    let tolerance = CERTIFY_TOLERANCE * cell;
    for level in (0..=COARSE_LEVELS).rev() {
        let step = 1usize << level;
        let coarsest = level == COARSE_LEVELS;
        let done = &nodes;
        // The nodes of this level in z slice k, computed from coarser levels only.
        let slice = |k: usize| -> Vec<(usize, NodeDistance)> {
            let mut out = Vec::new();
            let k_split = !coarsest && k % (2 * step) != 0;
            for j in (0..ny).step_by(step) {
                let j_split = !coarsest && j % (2 * step) != 0;
                let mut prev: Option<u32> = None;
                for i in (0..nx).step_by(step) {
                    let i_split = !coarsest && i % (2 * step) != 0;
                    if !coarsest && !(i_split || j_split || k_split) {
                        continue; // A coarser level's node.
                    }
                    let index = i + nx * (j + ny * k);
                    let p = origin + cell * Vec3::new(i as f32, j as f32, k as f32);
                    let node = if coarsest {
                        let (slot, d) = closest(bvh, p, prev);
                        prev = Some(slot);
                        NodeDistance { d, slot, err: 0.0 }
                    } else {
                        certify(bvh, done, p, [i, j, k], [i_split, j_split, k_split], step, cell, dims, tolerance)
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
            let mut per_thread: Vec<Vec<Vec<(usize, NodeDistance)>>> = vec![Vec::new(); t];
            std::thread::scope(|s| {
                let handles: Vec<_> = (0..t)
                    .map(|r| {
                        let (ks, slice) = (&ks, &slice);
                        // Slices dealt round-robin: neighbouring slices cost about the same.
                        s.spawn(move || ks.iter().skip(r).step_by(t).map(|&k| slice(k)).collect::<Vec<_>>())
                    })
                    .collect();
                for (r, h) in handles.into_iter().enumerate() {
                    per_thread[r] = h.join().expect("distance worker panicked");
                }
            });
            per_thread.into_iter().flatten().collect()
        };
        if std::env::var("SDF_T").is_ok() {
            let all: usize = results.iter().map(|r| r.len()).sum();
            let exact: usize = results.iter().flatten().filter(|r| r.1.err == 0.0).count();
            eprintln!("level {level}: {all} nodes, {exact} exact");
        }
        for (index, node) in results.into_iter().flatten() {
            nodes[index] = node;
        }
    }
    nodes.into_iter().map(|n| (n.d, n.err)).unzip()
}

/// A finer-level node from the corners of its coarser cell (see [`unsigned_distances`]).
#[allow(clippy::too_many_arguments)]
fn certify(
    bvh: &Bvh,
    done: &[NodeDistance],
    p: Vec3,
    ijk: [usize; 3],
    split: [bool; 3],
    step: usize,
    cell: f32,
    dims: [u32; 3],
    tolerance: f32,
) -> NodeDistance {
    let [nx, ny, _] = dims.map(|d| d as usize);
    // Corner index ranges per axis: the node's own index, or one step either side.
    let mut lo = ijk;
    let mut hi = ijk;
    for a in 0..3 {
        if split[a] {
            if ijk[a] + step >= dims[a] as usize {
                // No coarser cell around it at the upper boundary: search.
                let (slot, d) = closest(bvh, p, None);
                return NodeDistance { d, slot, err: 0.0 };
            }
            lo[a] = ijk[a] - step;
            hi[a] = ijk[a] + step;
        }
    }
    let m = split.iter().filter(|&&s| s).count();
    let (mut sum, mut count, mut lower_min, mut err_max) = (0.0_f32, 0, f32::INFINITY, 0.0_f32);
    let (mut best_slot, mut best_d2) = (u32::MAX, f32::INFINITY);
    for k in [lo[2], hi[2]] {
        for j in [lo[1], hi[1]] {
            for i in [lo[0], hi[0]] {
                let c = done[i + nx * (j + ny * k)];
                sum += c.d;
                count += 1;
                lower_min = lower_min.min(c.d - c.err);
                err_max = err_max.max(c.err);
                if c.slot != best_slot {
                    let d2 = bvh.slot_distance_squared(p, c.slot);
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best_slot = c.slot;
                    }
                }
            }
        }
    }
    // Duplicate corners (unsplit axes) are counted alike, so the mean is still the equal-weight
    // mean over the 2^m distinct corners.
    let mean = sum / count as f32;
    let s = step as f32 * cell;
    let upper = best_d2.sqrt();
    let delta = lower_min - s * (m as f32).sqrt();
    if delta > 0.0 {
        let lower = mean - err_max - m as f32 * s * s / (2.0 * delta);
        let gap = upper - lower;
        if gap <= tolerance {
            return NodeDistance { d: upper, slot: best_slot, err: gap.max(0.0) };
        }
    }
    let (slot, d) = closest(bvh, p, Some(best_slot));
    NodeDistance { d, slot, err: 0.0 }
}

/// The closest triangle slot to `p` and its distance, starting from the bound that `hint`
/// (a nearby node's closest triangle) gives.
#[inline]
fn closest(bvh: &Bvh, p: Vec3, hint: Option<u32>) -> (u32, f32) {
    if let Some(h) = hint {
        let bound = bvh.slot_distance_squared(p, h).sqrt();
        match bvh.closest_slot(p, bound, 0.0, 0.0) {
            Some((s, d2)) => (s, d2.sqrt()),
            None => (h, bound),
        }
    } else {
        let (s, d2) = bvh.closest_slot(p, f32::INFINITY, 0.0, 0.0).expect("mesh has triangles");
        (s, d2.sqrt())
    }
}

/// True when every edge of the welded mesh is traversed as often in each direction, i.e. the
/// triangles form a closed, consistently oriented surface (possibly several, possibly
/// overlapping). Then the winding number is integer and locally constant off the surface.
fn is_closed(mesh: &TriMesh) -> bool {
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

/// Inside flags for a closed mesh by component propagation (see the module docs).
fn inside_closed(
    mesh: &TriMesh,
    dist: &[f32],
    err: &[f32],
    origin: Vec3,
    cell: f32,
    dims: [u32; 3],
) -> Vec<bool> {
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let n = dist.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut a: u32) -> u32 {
        while parent[a as usize] != a {
            let up = parent[parent[a as usize] as usize];
            parent[a as usize] = up;
            a = up;
        }
        a
    }
    // Overlapping balls (radii: lower bounds of the distances), with a margin far above f32
    // rounding of the distances.
    let joined = |a: usize, b: usize| (dist[a] - err[a]) + (dist[b] - err[b]) > cell * (1.0 + 1e-4);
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
    // One representative per component: its node farthest from the surface.
    let mut root_of = vec![0u32; n];
    let mut rep: Vec<u32> = vec![u32::MAX; n];
    for a in 0..n {
        let r = find(&mut parent, a as u32);
        root_of[a] = r;
        let best = &mut rep[r as usize];
        if *best == u32::MAX || dist[a] > dist[*best as usize] {
            *best = a as u32;
        }
    }
    let roots: Vec<u32> = (0..n as u32).filter(|&r| rep[r as usize] != u32::MAX).collect();
    let points: Vec<Vec3> =
        roots.iter().map(|&r| node_position(origin, cell, dims, rep[r as usize] as usize)).collect();
    let wn = WindingNumber::new(mesh);
    if std::env::var("SDF_T").is_ok() { eprintln!("components {}", points.len()); }
    let w = wn.query_many(&points);
    let mut inside_root = vec![false; n];
    for (&r, w) in roots.iter().zip(w) {
        inside_root[r as usize] = w > 0.5;
    }
    root_of.iter().map(|&r| inside_root[r as usize]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn random_in(rng: &mut Rng, b: &Aabb) -> Vec3 {
        Vec3::new(
            rng.uniform(f64::from(b.min.x), f64::from(b.max.x)) as f32,
            rng.uniform(f64::from(b.min.y), f64::from(b.max.y)) as f32,
            rng.uniform(f64::from(b.min.z), f64::from(b.max.z)) as f32,
        )
    }

    fn asset(rel: &str) -> TriMesh {
        let path = format!("{}/assets/{rel}", env!("CARGO_MANIFEST_DIR"));
        crate::geometry::load_mesh(path, Default::default()).unwrap()
    }

    #[test]
    fn layout_pads_and_uses_cubic_cells() {
        let m = TriMesh::cuboid(Vec3::ZERO, Vec3::new(0.1, 0.04, 0.02));
        let g = SdfGrid::build(&m, SdfGridOptions::default()).unwrap();
        let b = g.bounds();
        // Longest axis: 64 cells over 0.1 m plus 0.025 m each side.
        assert_eq!(g.dims()[0], 65);
        assert!((g.cell_size() - 0.15 / 64.0).abs() < 1e-7);
        assert!((b.min.x + 0.025).abs() < 1e-6 && (b.max.x - 0.125).abs() < 1e-6, "{b:?}");
        for a in 0..3 {
            let span = (g.dims()[a] - 1) as f32 * g.cell_size();
            assert!((b.max[a] - b.min[a] - span).abs() < 1e-6);
            // Every side has at least the padding (and two cells) around the mesh.
            assert!(b.min[a] <= -0.025 + 1e-6 && b.max[a] >= m.aabb().unwrap().max[a] + 0.025 - 1e-6);
        }
        // Tiny padding is raised to two cells.
        let g = SdfGrid::build(&m, SdfGridOptions { resolution: 16, padding: 0.0 }).unwrap();
        assert!(g.bounds().min.x <= -2.0 * g.cell_size() + 1e-7);
        assert!(SdfGrid::build(&TriMesh::default(), SdfGridOptions::default()).is_err());
    }

    #[test]
    fn sphere_grid_matches_the_analytic_distance() {
        let r = 0.05;
        let sphere = TriMesh::icosphere(Vec3::ZERO, r, 4);
        let g = SdfGrid::build(&sphere, SdfGridOptions::default()).unwrap();
        let h = g.cell_size();
        let mut rng = Rng::new(9);
        let mut worst = 0.0_f32;
        for _ in 0..5000 {
            let p = random_in(&mut rng, &g.bounds());
            let exact = p.length() - r;
            let err = (g.value(p) - exact).abs();
            // |p| - r has Hessian norm 1/|p|, so trilinear interpolation is within about
            // 3 h² / (8 |p|) of it; the level-4 icosphere is inscribed within 5e-5 of the
            // sphere. At the centre, where the distance has its cone-shaped kink, allow the
            // kink's √3/2 h instead.
            let tol = if p.length() > 2.0 * h { 3.0 * h * h / (8.0 * (p.length() - h)) + 6e-5 } else { h };
            assert!(err <= tol, "{p}: grid {} vs exact {exact} (tol {tol})", g.value(p));
            if p.length() > 2.0 * h {
                worst = worst.max(err);
            }
        }
        // Node values: the distance to the icosphere itself, exact near the surface and at most
        // CERTIFY_TOLERANCE cells too large farther out.
        let bvh = MeshBvh::new(&sphere).unwrap();
        for n in (0..g.values().len()).step_by(7) {
            let p = node_position(g.origin, g.cell, g.dims, n);
            let d = bvh.closest_point(p).distance;
            let v = g.values()[n];
            assert_eq!(v < 0.0, p.length() < r - 1e-4, "sign of node {n} at {p}");
            assert!(v.abs() >= d - 1e-6 && v.abs() <= d + CERTIFY_TOLERANCE * h + 1e-6, "node {n} at {p}: {v} vs {d}");
            if d < 2.0 * h {
                assert!((v.abs() - d).abs() < 1e-6, "exact near the surface: node {n} at {p}: {v} vs {d}");
            }
        }
        assert!(worst < 0.1 * h, "worst interpolation error {worst} vs cell {h}");
    }

    #[test]
    fn gradient_is_that_of_the_interpolant() {
        let g = SdfGrid::build(&asset("pybullet_objects/mug_capped.obj"), SdfGridOptions { resolution: 32, padding: 0.25 }).unwrap();
        let h = g.cell_size();
        let mut rng = Rng::new(2);
        for _ in 0..2000 {
            let p = random_in(&mut rng, &g.bounds());
            // Central differences within one cell: keep p ± e off the cell faces.
            let u = (p - g.bounds().min) / h;
            if (u - u.floor()).cmplt(Vec3::splat(0.01)).any() || (u - u.floor()).cmpgt(Vec3::splat(0.99)).any() {
                continue;
            }
            let e = 1e-3 * h;
            let (v, grad) = g.value_and_gradient(p);
            assert_eq!(v, g.value(p));
            let fd = Vec3::new(
                g.value(p + Vec3::X * e) - g.value(p - Vec3::X * e),
                g.value(p + Vec3::Y * e) - g.value(p - Vec3::Y * e),
                g.value(p + Vec3::Z * e) - g.value(p - Vec3::Z * e),
            ) / (2.0 * e);
            // f32 differences of values ~1 cm over 2e-3 cells: about 1e-3 relative noise.
            assert!((fd - grad).length() < 2e-2 * grad.length().max(1.0), "{p}: fd {fd} vs {grad}");
        }
    }

    #[test]
    fn scaled_sdf_derivatives_and_the_scaled_sphere() {
        let r = 0.05;
        let g = SdfGrid::build(&TriMesh::icosphere(Vec3::ZERO, r, 4), SdfGridOptions::default()).unwrap();
        let h = g.cell_size();
        let mut rng = Rng::new(4);
        let s = 1.1_f32;
        let mut checked = 0;
        while checked < 500 {
            let p = random_in(&mut rng, &g.bounds()) * 0.9;
            let q = p / s;
            let u = (q - g.bounds().min) / h;
            let frac = u - u.floor();
            if frac.cmplt(Vec3::splat(0.02)).any() || frac.cmpgt(Vec3::splat(0.98)).any() {
                continue;
            }
            checked += 1;
            let z = g.scaled_value_and_gradient(p, s);
            // The scaled sphere of radius s r, within the grid's tolerance scaled by s.
            if p.length() > 2.0 * s * h {
                let exact = p.length() - s * r;
                let tol = s * (3.0 * h * h / (8.0 * (q.length() - h)) + 6e-5);
                assert!((z.value - exact).abs() <= tol, "{p}: {} vs {exact}", z.value);
            }
            // Finite differences in p (staying in the same cell of the unscaled grid) and in s.
            let e = 1e-3 * h;
            let f = |p: Vec3, s: f32| g.scaled_value_and_gradient(p, s).value;
            let fd = Vec3::new(
                f(p + Vec3::X * e, s) - f(p - Vec3::X * e, s),
                f(p + Vec3::Y * e, s) - f(p - Vec3::Y * e, s),
                f(p + Vec3::Z * e, s) - f(p - Vec3::Z * e, s),
            ) / (2.0 * e);
            assert!((fd - z.grad_p).length() < 2e-2, "{p}: fd {fd} vs {}", z.grad_p);
            let es = 1e-4;
            let fds = (f(p, s + es) - f(p, s - es)) / (2.0 * es);
            assert!((fds - z.d_ds).abs() < 2e-3, "{p}: fd {fds} vs {}", z.d_ds);
        }
        // s = 1 is the grid itself.
        let p = Vec3::new(0.01, -0.02, 0.03);
        assert_eq!(g.scaled_value_and_gradient(p, 1.0).value, g.value(p));
    }

    #[test]
    fn outside_the_box_values_grow_and_point_back() {
        let g = SdfGrid::build(&TriMesh::icosphere(Vec3::ZERO, 0.05, 3), SdfGridOptions::default()).unwrap();
        let b = g.bounds();
        let mut last = g.value(b.max);
        assert!(last > 0.0);
        for k in 1..20 {
            let p = b.max + Vec3::new(0.01, 0.02, 0.005) * k as f32;
            let (v, grad) = g.value_and_gradient(p);
            assert!(v > last, "value grows with distance: {v} after {last}");
            last = v;
            assert!(v >= p.length() - 0.05 - 1e-3, "an upper bound of the true distance");
            // Descending the gradient leads back towards the object.
            assert!(grad.dot(p) > 0.0 && (grad.length() - 1.0).abs() < 1e-4, "{grad}");
        }
        // Off one face only: the in-face components still come from the grid.
        let p = Vec3::new(b.max.x + 0.1, 0.003, -0.004);
        let (v, grad) = g.value_and_gradient(p);
        assert!((v - (g.value(Vec3::new(b.max.x, 0.003, -0.004)) + 0.1)).abs() < 1e-6);
        assert_eq!(grad.x, 1.0);
    }

    #[test]
    fn signs_on_closed_open_and_overlapping_meshes_match_point_queries() {
        // Node values against MeshSdf at every node: closed (propagated signs), open (a winding
        // number at every node) and two overlapping closed shells (winding number 2 inside both).
        let mut hemi = TriMesh::icosphere(Vec3::ZERO, 0.05, 3);
        hemi.triangles.retain(|t| t.iter().map(|&i| hemi.positions[i as usize].z).sum::<f32>() >= 0.0);
        let meshes = [
            ("cube", TriMesh::cuboid(Vec3::splat(-0.02), Vec3::new(0.03, 0.02, 0.01))),
            ("mug (open)", asset("pybullet_objects/mug.obj")),
            ("mug capped (overlapping shells)", asset("pybullet_objects/mug_capped.obj")),
            ("hemisphere (open)", hemi),
        ];
        for (name, mesh) in meshes {
            assert_eq!(is_closed(&mesh), !name.contains("open"), "{name}");
            let g = SdfGrid::build(&mesh, SdfGridOptions { resolution: 24, padding: 0.25 }).unwrap();
            let exact = MeshSdf::new(&mesh).unwrap();
            let mut flips = 0;
            for (n, &v) in g.values().iter().enumerate() {
                let p = node_position(g.origin, g.cell, g.dims, n);
                let e = exact.query(p);
                let d = e.closest.distance;
                let tol = CERTIFY_TOLERANCE * g.cell + 1e-6;
                assert!(v.abs() >= d - 1e-6 && v.abs() <= d + tol, "{name}: node {p}: {v} vs {e:?}");
                if (v < 0.0) != (e.distance < 0.0) && e.closest.distance > 1e-6 {
                    flips += 1;
                }
            }
            assert_eq!(flips, 0, "{name}: sign disagreements with point queries");
        }
    }

    #[test]
    fn build_is_independent_of_the_thread_count() {
        let m = asset("pybullet_objects/mug_capped.obj");
        let o = SdfGridOptions { resolution: 40, padding: 0.25 };
        let one = SdfGrid::build_with_threads(&m, o, 1).unwrap();
        for t in [2, 3] {
            assert_eq!(one, SdfGrid::build_with_threads(&m, o, t).unwrap());
        }
    }

    #[test]
    fn open_hemisphere_signs_from_point_queries() {
        // Upper half (face centroids z >= 0) of a sphere of radius 5 cm, opening facing -z.
        let mut hemi = TriMesh::icosphere(Vec3::ZERO, 0.05, 4);
        hemi.triangles.retain(|t| t.iter().map(|&i| hemi.positions[i as usize].z).sum::<f32>() >= 0.0);
        let sdf = MeshSdf::new(&hemi).unwrap();
        // Under the dome near the centre the winding number is just above one half (it tends to
        // 1/2 at the rim's plane and grows towards the dome): inside, so negative, with the
        // magnitude the plain distance to the dome (about 5 cm), not the distance to the opening.
        for p in [Vec3::new(0.0, 0.0, 0.005), Vec3::new(0.01, -0.008, 0.004), Vec3::new(0.0, 0.0, 0.03)] {
            let w = sdf.winding().query(p);
            let d = sdf.query(p);
            assert!(w > 0.5 && d.distance < 0.0, "{p}: w = {w}, d = {}", d.distance);
            assert!((d.distance.abs() - d.closest.distance).abs() < 1e-7);
            assert!((d.closest.distance - (0.05 - p.length())).abs() < 2e-3);
        }
        // Below the opening the winding number is under one half: outside, positive.
        for p in [Vec3::new(0.0, 0.0, -0.005), Vec3::new(0.005, 0.0, -0.02)] {
            let w = sdf.winding().query(p);
            assert!(w < 0.5 && sdf.signed_distance(p) > 0.0, "{p}: w = {w}");
        }
        // Above the dome: outside.
        assert!(sdf.signed_distance(Vec3::new(0.0, 0.0, 0.06)) > 0.0);
    }
}
