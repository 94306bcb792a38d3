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
//! **Thin objects get a finer grid in their own frame.** The default layout has
//! [`SdfGridOptions::resolution`] cells along the longest axis of the padded box, so a slab much
//! thinner than the object is long (a phone: 8.5 mm of 15 cm, under three 3.5 mm cells at 64³)
//! holds one or two nodes inside. Its trilinear interpolant then misses the inside between
//! them, and a finger pushed through looks outside. The rule:
//! 1. The object's thickness is estimated as its smallest extent along the principal axes of its
//!    vertices (eigenvectors of their covariance, by Jacobi rotations): a box's edges, a disc's
//!    normal, a bar's or a ring's cross-section. Local thinness of a thick object (a mug's
//!    handle) is not seen.
//! 2. When the thickness spans at least [`THIN_BELOW_CELLS`] = 4 default cells, the grid is the
//!    default one, bit for bit. The thinnest shipped object, the domino, spans about five.
//! 3. Otherwise the grid is laid out by the same rule in the principal frame (the mesh moved to
//!    its vertices' mean and turned by the rotation whose columns are the principal axes, the
//!    thinnest last) with enough cells
//!    along the longest axis for the thickness to span [`THIN_TARGET_CELLS`] = 8 cells, fewer if
//!    that exceeds [`MAX_REFINED_NODES`] = 4M nodes, never fewer than the default. It serves the
//!    mesh through [`SdfGrid::moved_by`] by that motion, so the box is tight around a thin
//!    object whatever its placement. The phone gets 1.06 mm cells (2.3M nodes); a 3 mm × 20 cm
//!    plate is capped at about 2.3 cells across, still with two nodes inside at every point.
//!
//! At 1–3 mm from the surface, inside and outside, the refined grid has the exact sign and
//! value to within 0.1 cell on the phone and ½ cell on the plate and on a ring (a 4 mm tube on
//! a 4.5 cm circle), the tolerances of the tests; measured, 1e-4 cells on the phone and plate
//! (faces along the grid axes) and 0.12 cells on the ring (1 mm cells).
//!
//! **Range.** [`SdfGrid::build`] and [`MeshSdf::new`] (through [`MeshBvh::new`]) reject, with
//! [`MeshError::OutOfRange`], a mesh with a vertex coordinate beyond [`MAX_QUERY_COORDINATE`] =
//! 1e6 m (an object scaled by 1e30, say): beyond it squared distances and the winding number's
//! triple products overflow `f32`. Look-ups never panic: a non-finite point gives a non-finite
//! value.
//!
//! **Unsigned distance**, exact near the surface and certified within half a cell elsewhere.
//! The node distances are computed in three stages (f32 arithmetic throughout):
//! 1. *Band* (within [`BAND_CELLS`] = 3 cells of the surface): these nodes hold the exact
//!    closest-triangle distance. The nodes within 3 cells of a leaf box of the triangle
//!    hierarchy are the candidates, and each searches the hierarchy for its closest triangle
//!    closer than 3 cells. The answer is, to the bit, what comparing every triangle with the
//!    nodes near it in slot order gives (how the band was first built, the test's reference):
//!    where triangles tie to within f32 rounding (a shared closest vertex or edge, coplanar
//!    neighbours) that scan's bounds decided which one wins, so the search keeps every triangle
//!    within a rounding margin of its best and replays the scan's arithmetic on them when there
//!    are several. On the 20k-face sphere that is a third fewer instructions for the band (about
//!    500 M → 330 M in a dev build).
//! 2. *Coarse lattice* (every fourth node on each axis): the remaining nodes are found by a
//!    branch-and-bound search of a triangle hierarchy (surface-area splits), warm-started from
//!    the previous node's closest triangle.
//! 3. *Refinement*, level by level down to the finest: a node halfway between done nodes gets an
//!    upper bound `u` from its neighbours' closest triangles (a real distance). It also gets a
//!    lower bound from semiconcavity. Where the distance to the surface is at least `δ`, it is a
//!    minimum of functions `|x - y|` whose Hessians are at most `I/δ`. So for a node `p` that is
//!    the centroid of done neighbours `q` at distance `r` from it,
//!    `d(p) ≥ mean(lower(q)) - r²/(2δ)`, with `δ` the neighbours' smallest lower bound minus
//!    `r`. If `u` exceeds this by at most [`CERTIFY_TOLERANCE`] = ½ cell, the node takes `u`.
//!    Otherwise it is searched, starting from the bound `u`.
//!
//! Searches beyond the band may stop within 0.1 cell of the exact distance, and within ½ cell in
//! the last pass, which nothing depends on. So every node value lies in `[d, d + ½ cell]`, and
//! it is exactly `d` when `d` is under 3 cells. Measured on a 20k-face sphere at 64³: 13% of the
//! nodes are in the band, 8% need a search, and the largest excess is 0.17 cells. The stages run in z slices over
//! the available cores, and no node depends on another node of the same pass. So the values do
//! not depend on the number of threads. The serial steps run beside one another: the closedness
//! test beside the hierarchy's build, and the winding number's expansions (split over the
//! cores by node runs) beside the components of the sign below.
//!
//! **Sign, from the winding number, exact for closed meshes.** When every edge of the welded
//! mesh is used as often in one direction as in the other (closed and consistently oriented,
//! overlapping shells allowed), the winding number is an integer that is constant on each
//! connected piece of space off the surface. The open ball of radius `d(p)` about a node holds
//! no surface. Two neighbouring nodes `p` and `q` with `d(p) + d(q) > |p - q|` (using lower
//! bounds of `d`) have overlapping balls, so the segment between them misses the surface and
//! they share the winding number. The test keeps a margin above f32 rounding, which grows with
//! the coordinates (1e-4 cell plus 16 ulps of the farthest node coordinate): two nodes across a
//! face square to their segment have distances summing exactly to the cell, and a phone 2 m
//! from the origin rounded that sum up past the old fixed margin, joining its inside to the
//! outside. Nodes joined this way form components (union–find). The
//! winding number is evaluated once per component, at its node farthest from the surface
//! ([`WindingNumber`], accurate to about 1e-3 there), and a node is inside when it exceeds one
//! half. That is about a thousand evaluations instead of one per node: nodes right at the
//! surface form their own small components.
//!
//! An open mesh's winding number varies smoothly off the surface, so it is not constant on
//! components. If capping its holes ([`TriMesh::capped`]) closes it, the open mesh's winding
//! number is the capped one (an integer found per component as above) minus that of the cap fans
//! alone. That difference only matters near a hole, where it is evaluated: see `inside_open`.
//! Failing that, the winding number is evaluated at every node (slow, but multithreaded).
//!
//! **Interpolation error.** Between nodes, the trilinear interpolant of the 1-Lipschitz distance is
//! within `√3/2` cells of it (plus the node error above). Near a flat or gently
//! curved surface the error is of order `h²κ`, for cell size `h` and curvature `κ`. Near the
//! medial axis (creases of the distance field) it can reach a good fraction of a cell.
//!
//! **Outside the grid box**, a point is clamped to the box and the distance from the point to
//! the box is added: `S(p) = S(clamp(p)) + |p - clamp(p)|`. The true distance is 1-Lipschitz, so
//! this is an upper bound of the true distance (up to the interpolation error at the box face).
//! It keeps growing away from the object, and its gradient has the outward unit direction in the
//! clamped coordinates, so following `-∇S` leads back to the grid and the object. The box
//! extends at least two cells beyond the mesh, so the value there is positive.

use glam::{Affine3A, Mat3A, Vec3};

use super::bvh::{Bvh, Split, closest_point_on_triangle};
#[cfg(doc)]
use super::mesh::MAX_QUERY_COORDINATE;
use super::mesh::{Aabb, MeshError, TriMesh};
use super::query::{ClosestPoint, MeshBvh};
use super::winding::WindingNumber;

mod build;
mod thin;

use build::*;
use thin::*;
pub use thin::{MAX_REFINED_NODES, THIN_BELOW_CELLS, THIN_TARGET_CELLS};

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
    /// Fails on a mesh [`TriMesh::sanity_check`] rejects and on one with a vertex farther than
    /// [`MAX_QUERY_COORDINATE`] from the origin (the range [`MeshBvh::new`] checks).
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

/// Where the nodes of a regular grid of cubic cells are: node `(i, j, k)` sits at
/// `origin + cell (i, j, k)` and is stored at index `i + nx (j + ny k)` (x fastest).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridLayout {
    /// Position of node (0, 0, 0).
    pub origin: Vec3,
    /// Edge length of the cubic cells (m).
    pub cell: f32,
    /// Nodes along x, y and z (at least 2 each).
    pub dims: [u32; 3],
}

impl GridLayout {
    /// The layout [`SdfGrid::build`] uses for `mesh` (a mesh with vertices): the padded box with
    /// `options.resolution` cells along its longest axis.
    fn around(mesh: &TriMesh, options: SdfGridOptions) -> Self {
        let bounds = mesh.aabb().unwrap_or(Aabb { min: Vec3::ZERO, max: Vec3::ZERO });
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
        Self { origin, cell, dims }
    }

    /// The layout of a refined grid for `mesh` (in its principal frame) whose thinnest
    /// dimension is `thickness`: the [`Self::around`] layout with the fewest cells along the
    /// longest axis that give `thickness` [`THIN_TARGET_CELLS`] cells, or the most that keep the
    /// nodes within [`MAX_REFINED_NODES`]; never coarser than `options` asks.
    fn refined(mesh: &TriMesh, options: SdfGridOptions, thickness: f32) -> Self {
        let base = options.resolution.max(8);
        let size = mesh.aabb().map_or(0.0, |b| b.extent().max_element()).max(1e-6);
        let padding = if options.padding.is_finite() { options.padding.max(0.0) } else { 0.0 };
        let target = thickness / THIN_TARGET_CELLS;
        let wanted = f64::from(size) * (1.0 + 2.0 * f64::from(padding)) / f64::from(target);
        // NaN (a flat mesh: zero thickness) and huge counts go to the largest, then the cap.
        let mut res = if wanted.is_finite() {
            wanted.ceil().min(MAX_REFINED_RESOLUTION as f64) as u32
        } else {
            MAX_REFINED_RESOLUTION
        };
        res = res.max(base);
        loop {
            let layout = Self::around(mesh, SdfGridOptions { resolution: res, padding });
            let nodes: u64 = layout.dims.iter().map(|&d| u64::from(d)).product();
            if nodes <= MAX_REFINED_NODES || res <= base {
                return layout;
            }
            // Nodes scale as the cube of the resolution; shrink at least one cell per step.
            let shrink = (MAX_REFINED_NODES as f64 / nodes as f64).cbrt();
            res = ((f64::from(res) * shrink).floor() as u32).min(res - 1).max(base);
        }
    }

    /// The storage index of node `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: u32, j: u32, k: u32) -> usize {
        let [nx, ny, _] = self.dims.map(|d| d as usize);
        i as usize + nx * (j as usize + ny * k as usize)
    }

    /// The position of the node stored at index `n`.
    #[inline]
    pub fn node_position(&self, n: usize) -> Vec3 {
        let [nx, ny, _] = self.dims.map(|d| d as usize);
        let (i, j, k) = (n % nx, (n / nx) % ny, n / (nx * ny));
        self.origin + self.cell * Vec3::new(i as f32, j as f32, k as f32)
    }

    /// The box spanned by the nodes.
    pub fn node_box(&self) -> Aabb {
        let span = Vec3::new((self.dims[0] - 1) as f32, (self.dims[1] - 1) as f32, (self.dims[2] - 1) as f32)
            * self.cell;
        Aabb { min: self.origin, max: self.origin + span }
    }

    /// A margin above f32 rounding of distances between nodes and the surface: 1e-4 cell plus
    /// `ulps` ulps of the largest node coordinate, since that rounding is relative to the
    /// coordinates, not to the cell (a phone 1.9 m from the origin has positions rounded to
    /// ~1e-7 m, 1e-4 of its 1 mm cells).
    pub(crate) fn rounding_margin(&self, ulps: f32) -> f32 {
        let node_box = self.node_box();
        let reach = node_box.min.abs().max(node_box.max.abs()).max_element();
        self.cell * 1e-4 + ulps * f32::EPSILON * reach
    }

    /// The cell holding `q` (a point in the box) and the position of `q` in it, in `[0, 1]³`.
    #[inline(always)]
    fn locate(&self, q: Vec3) -> ([u32; 3], Vec3) {
        let u = (q - self.origin) / self.cell;
        let mut cell = [0u32; 3];
        let mut t = Vec3::ZERO;
        for a in 0..3 {
            // `max(0.0) as u32` truncates: the floor for every `u ≥ 0` (and 0 below, as
            // `floor().max(0.0)` gives), without the libm call `floor` is on baseline x86-64.
            let i = (u[a].max(0.0) as u32).min(self.dims[a] - 2);
            cell[a] = i;
            t[a] = (u[a] - i as f32).clamp(0.0, 1.0);
        }
        (cell, t)
    }
}

/// Signed distance to a mesh sampled on a regular grid and interpolated trilinearly: negative
/// inside. See the module docs for how it is built and how accurate it is.
#[derive(Clone, Debug, PartialEq)]
pub struct SdfGrid {
    layout: GridLayout,
    /// Node values in [`GridLayout::index`] order.
    values: Vec<f32>,
    /// When the grid serves a rigidly moved copy of the mesh it was built for: `grid_from_world`
    /// (queries are mapped into the grid's frame) and the rotation `world_from_grid` (gradients
    /// are mapped back). `None`: the grid's frame is the world.
    frame: Option<(Affine3A, Mat3A)>,
    /// [`Self::lipschitz_bound`], computed once from the values (a moved grid keeps it).
    lipschitz: f32,
}

impl SdfGrid {
    /// Samples the signed distance to `mesh` on a grid laid out by `options`.
    pub fn build(mesh: &TriMesh, options: SdfGridOptions) -> Result<Self, MeshError> {
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        Self::build_with_threads(mesh, options, threads)
    }

    pub(crate) fn build_with_threads(
        mesh: &TriMesh,
        options: SdfGridOptions,
        threads: usize,
    ) -> Result<Self, MeshError> {
        mesh.check_query_range()?;
        let layout = GridLayout::around(mesh, options);
        match thin_object_frame(mesh, layout.cell) {
            None => Ok(Self::sample(mesh, layout, threads)),
            Some((mesh_from_frame, thickness)) => {
                // Built on the mesh moved into its principal frame, then served for the mesh
                // through the (rigid) motion back.
                let frame_from_mesh = mesh_from_frame.inverse();
                let turned = mesh.transformed(&frame_from_mesh);
                let fine = GridLayout::refined(&turned, options, thickness);
                let grid = Self::sample(&turned, fine, threads);
                // The turn is a rotation to f32 rounding, so `moved_by` takes the motion.
                Ok(grid.moved_by(&mesh_from_frame).unwrap_or_else(|| Self::sample(mesh, layout, threads)))
            }
        }
    }

    /// Samples the signed distance to `mesh` (checked) on the nodes of `layout`.
    fn sample(mesh: &TriMesh, layout: GridLayout, threads: usize) -> Self {
        // The closedness test (welding and an edge sort) beside the hierarchy's build.
        let (bvh, closed) = if threads > 1 {
            std::thread::scope(|sc| {
                let closed = sc.spawn(|| is_closed(mesh));
                let bvh = Bvh::build(mesh, 4, Split::SurfaceArea);
                (bvh, closed.join().expect("closedness worker panicked"))
            })
        } else {
            (Bvh::build(mesh, 4, Split::SurfaceArea), is_closed(mesh))
        };
        let (mut values, errors) = unsigned_distances(&bvh, &layout, threads.max(1));
        let inside = if closed {
            inside_closed(&bvh, &values, &errors, &layout, threads)
        } else {
            let capped = mesh.capped();
            if is_closed(&capped) {
                inside_open(mesh, &capped, &bvh, &values, &errors, &layout, threads)
            } else {
                // Not even closed by capping (inconsistent orientation, non-manifold rims): a
                // winding number at every node.
                let wn = WindingNumber::from_bvh(&bvh, WindingNumber::DEFAULT_BETA);
                let points: Vec<Vec3> = (0..values.len()).map(|n| layout.node_position(n)).collect();
                wn.query_many_with_threads(&points, threads).into_iter().map(|w| w > 0.5).collect()
            }
        };
        for (v, inside) in values.iter_mut().zip(inside) {
            if inside {
                *v = -*v;
            }
        }
        let lipschitz = lipschitz_of(&layout, &values);
        Self { layout, values, frame: None, lipschitz }
    }

    /// The grid of the same mesh moved by the rigid motion `world_from_mesh` (a rotation and a
    /// translation): signed distance is unchanged by rigid motions, so the values and their
    /// [`GridLayout`] are reused and only queries are mapped. `None` when the motion scales,
    /// shears or mirrors (beyond 1e-4). Costs a copy of the values (1 MB at 64³), not a rebuild.
    pub fn moved_by(&self, world_from_mesh: &Affine3A) -> Option<Self> {
        let r = world_from_mesh.matrix3;
        let gram = r.transpose() * r;
        let rigid = (gram - Mat3A::IDENTITY).to_cols_array().iter().all(|e| e.abs() < 1e-4)
            && (r.determinant() - 1.0).abs() < 1e-4
            && world_from_mesh.translation.is_finite();
        if !rigid {
            return None;
        }
        let old_grid_from_world = self.frame.map_or(Affine3A::IDENTITY, |(g, _)| g);
        let grid_from_world = old_grid_from_world * world_from_mesh.inverse();
        let world_from_grid = grid_from_world.matrix3.transpose();
        Some(Self { frame: Some((grid_from_world, world_from_grid)), ..self.clone() })
    }

    /// The box spanned by the grid nodes (for a moved grid, the box around the moved nodes).
    pub fn bounds(&self) -> Aabb {
        let b = self.layout.node_box();
        match self.frame {
            None => b,
            Some((grid_from_world, _)) => {
                let world_from_grid = grid_from_world.inverse();
                let corners = (0..8).map(|k| {
                    let pick = |bit: usize, lo: f32, hi: f32| if k & bit == 0 { lo } else { hi };
                    world_from_grid.transform_point3(Vec3::new(
                        pick(1, b.min.x, b.max.x),
                        pick(2, b.min.y, b.max.y),
                        pick(4, b.min.z, b.max.z),
                    ))
                });
                Aabb::from_points(corners).unwrap_or(b)
            }
        }
    }

    /// `p` in the grid's frame.
    #[inline]
    fn to_grid(&self, p: Vec3) -> Vec3 {
        match &self.frame {
            None => p,
            Some((grid_from_world, _)) => grid_from_world.transform_point3(p),
        }
    }

    /// Where the nodes are, in the grid's own frame (the frame of the mesh it was built for).
    pub fn layout(&self) -> &GridLayout {
        &self.layout
    }

    /// Nodes along x, y and z.
    pub fn dims(&self) -> [u32; 3] {
        self.layout.dims
    }

    /// Edge length of the cubic cells (m).
    pub fn cell_size(&self) -> f32 {
        self.layout.cell
    }

    /// Node values, x fastest: node `(i, j, k)` is at `i + nx (j + ny k)` and sits at
    /// `bounds().min + (i, j, k) * cell_size()`.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// The value stored at node `(i, j, k)`.
    pub fn node_value(&self, i: u32, j: u32, k: u32) -> f32 {
        self.values[self.layout.index(i, j, k)]
    }

    /// A Lipschitz constant of [`Self::value`] (and so of every scaled `S_s`) over all of space:
    /// inside the box the trilinear interpolant's gradient has components bounded by the largest
    /// node difference along each axis over a cell; outside, the distance to the box
    /// (1-Lipschitz) is added. A moved grid has the same constant (its frame is rigid). Never
    /// below 2; infinite when a node value is not finite. Computed once, when the grid is built.
    pub fn lipschitz_bound(&self) -> f32 {
        self.lipschitz
    }

    /// The signed distance at `p`: trilinear inside the grid box; outside, the value at the
    /// clamped point plus the distance to the box.
    pub fn value(&self, p: Vec3) -> f32 {
        let p = self.to_grid(p);
        let b = self.layout.node_box();
        let q = p.clamp(b.min, b.max);
        let (cell, t) = self.layout.locate(q);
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
        let (value, grad) = self.value_and_gradient_in_grid(self.to_grid(p));
        match &self.frame {
            None => (value, grad),
            Some((_, world_from_grid)) => (value, *world_from_grid * grad),
        }
    }

    /// [`Self::value_and_gradient`] of a point in the grid's own frame.
    fn value_and_gradient_in_grid(&self, p: Vec3) -> (f32, Vec3) {
        let b = self.layout.node_box();
        let q = p.clamp(b.min, b.max);
        let (cell, t) = self.layout.locate(q);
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
        let grad = Vec3::new(du, dv, dw) / self.layout.cell;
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
    /// `s` must be positive; any other `s` gives a meaningless (possibly non-finite) answer, not
    /// a panic.
    pub fn scaled_value_and_gradient(&self, p: Vec3, s: f32) -> ScaledSdf {
        let q = p / s;
        let (v, g) = self.value_and_gradient(q);
        ScaledSdf { value: s * v, grad_p: g, d_ds: v - g.dot(q) }
    }

    /// [`Self::scaled_value_and_gradient`]'s value alone, bit for bit (the same interpolation,
    /// without the gradient's arithmetic).
    pub fn scaled_value(&self, p: Vec3, s: f32) -> f32 {
        s * self.value(p / s)
    }

    /// The values at the eight corners of `cell`, x fastest then y then z.
    #[inline(always)]
    fn corners(&self, [i, j, k]: [u32; 3]) -> [f32; 8] {
        let [nx, ny, _] = self.layout.dims.map(|d| d as usize);
        let base = self.layout.index(i, j, k);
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

/// [`SdfGrid::lipschitz_bound`] of the node values `v` laid out by `layout`.
fn lipschitz_of(layout: &GridLayout, v: &[f32]) -> f32 {
    let [nx, ny, nz] = layout.dims.map(|d| d as usize);
    let mut m = [0f32; 3];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let n = i + nx * (j + ny * k);
                let c = v[n];
                if i + 1 < nx {
                    m[0] = m[0].max((v[n + 1] - c).abs());
                }
                if j + 1 < ny {
                    m[1] = m[1].max((v[n + nx] - c).abs());
                }
                if k + 1 < nz {
                    m[2] = m[2].max((v[n + nx * ny] - c).abs());
                }
            }
        }
    }
    let inside = Vec3::from_array(m).length() / layout.cell;
    // Never below the true SDF's 1 (√3 for a sampled one) plus the outside term, and finite.
    if inside.is_finite() { inside.max(1.0) * 1.01 + 1.0 } else { f32::INFINITY }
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

    /// The band pass as a triangle-major scan in slot order (the band pass before it became a
    /// search per node), the reference [`band_distances`] keeps to the bit.
    fn band_scan(bvh: &Bvh, layout: &GridLayout, band: f32, threads: usize) -> (Vec<f32>, Vec<u32>) {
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
        let scan = |k_lo: usize, k_hi: usize, d2: &mut [f32], slot: &mut [u32]| {
            // Distances (not squared) alongside, for the bounding-sphere test.
            let mut dist = vec![band; d2.len()];
            for (s, (&[a, b, c], plane)) in bvh.corners.iter().zip(&bvh.planes).enumerate() {
                // Bounding sphere about the centroid; a node within `band` of the triangle is within
                // `band + rho` of `g`.
                let g = (a + b + c) / 3.0;
                let rho = (a - g).length().max((b - g).length()).max((c - g).length());
                let reach = band + rho;
                let (k0, k1) = range(g.z - reach, g.z + reach, origin.z, nz);
                let (k0, k1) = (k0.max(k_lo), k1.min(k_hi as isize - 1));
                let (j0, j1) = range(g.y - reach, g.y + reach, origin.y, ny);
                if k1 < k0 as isize || j1 < j0 as isize {
                    continue;
                }
                let n = plane.truncate();
                let dh = n.x * cell;
                for k in k0..=k1 as usize {
                    let dz = origin.z + cell * k as f32 - g.z;
                    for j in j0..=j1 as usize {
                        let dy = origin.y + cell * j as f32 - g.y;
                        let rem = reach * reach - dy * dy - dz * dz;
                        if rem <= 0.0 {
                            continue;
                        }
                        let half = rem.sqrt();
                        let (i0, i1) = range(g.x - half, g.x + half, origin.x, nx);
                        let row = origin + cell * Vec3::new(0.0, j as f32, k as f32);
                        // Signed plane distance along the row: h(i) = h0 + dh i; keep |h| < band.
                        let h0 = n.dot(row) - plane.w;
                        let (mut a0, mut a1) = (i0 as isize, i1);
                        if dh.abs() > 1e-12 {
                            let (t0, t1) = ((-band - h0) / dh, (band - h0) / dh);
                            a0 = a0.max(t0.min(t1).floor() as isize);
                            a1 = a1.min(t0.max(t1).ceil() as isize);
                        } else if h0.abs() >= band {
                            continue;
                        }
                        let base = nx * (j + ny * (k - k_lo));
                        for i in a0.max(0)..=a1 {
                            let i = i as usize;
                            let idx = base + i;
                            let h = h0 + dh * i as f32;
                            let best = d2[idx];
                            if h * h >= best {
                                continue;
                            }
                            let p = row + Vec3::new(cell * i as f32, 0.0, 0.0);
                            let t = dist[idx] + rho;
                            if (p - g).length_squared() >= t * t {
                                continue;
                            }
                            let e2 = (closest_point_on_triangle(p, a, b, c) - p).length_squared();
                            if e2 < best {
                                d2[idx] = e2;
                                dist[idx] = e2.sqrt();
                                slot[idx] = s as u32;
                            }
                        }
                    }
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

    #[test]
    fn band_distances_are_those_of_the_triangle_scan() {
        let mut hemi = TriMesh::icosphere(Vec3::ZERO, 0.05, 3);
        hemi.triangles.retain(|t| t.iter().map(|&i| hemi.positions[i as usize].z).sum::<f32>() >= 0.0);
        let meshes = [
            ("cube", TriMesh::cuboid(Vec3::splat(-0.02), Vec3::new(0.03, 0.02, 0.01))),
            ("can", asset("robosuite_objects/can.obj")),
            ("mug", asset("pybullet_objects/mug.obj")),
            ("domino", asset("pybullet_objects/domino.obj")),
            ("icosphere", TriMesh::icosphere(Vec3::ZERO, 0.05, 4)),
            ("hemisphere", hemi),
        ];
        for (name, mesh) in meshes {
            let bvh = Bvh::build(&mesh, 4, Split::SurfaceArea);
            let layout = GridLayout::around(&mesh, SdfGridOptions { resolution: 40, padding: 0.25 });
            let band = BAND_CELLS * layout.cell;
            let (d2, slot) = band_distances(&bvh, &layout, band, 2);
            let (want_d2, want_slot) = band_scan(&bvh, &layout, band, 1);
            let mut inside = 0;
            for (n, ((d2, slot), (want_d2, want_slot))) in
                d2.iter().zip(&slot).zip(want_d2.iter().zip(&want_slot)).enumerate()
            {
                assert_eq!(d2.to_bits(), want_d2.to_bits(), "{name}: node {n}");
                assert_eq!(slot, want_slot, "{name}: node {n}");
                inside += usize::from(*slot != u32::MAX);
            }
            assert!(inside > 0, "{name}: no node in the band");
        }
    }

    fn asset(rel: &str) -> TriMesh {
        let path = format!("{}/assets/{rel}", env!("CARGO_MANIFEST_DIR"));
        crate::geometry::load_mesh(path, Default::default()).unwrap()
    }

    /// A closed disc (cylinder) of `radius` and `thickness` about the origin, axis z.
    fn disc(radius: f32, thickness: f32, segments: u32) -> TriMesh {
        let h = 0.5 * thickness;
        let mut positions = vec![Vec3::new(0.0, 0.0, -h), Vec3::new(0.0, 0.0, h)];
        for k in 0..segments {
            let a = std::f32::consts::TAU * k as f32 / segments as f32;
            let (x, y) = (radius * a.cos(), radius * a.sin());
            positions.extend([Vec3::new(x, y, -h), Vec3::new(x, y, h)]);
        }
        let mut triangles = Vec::new();
        for k in 0..segments {
            let (b0, t0) = (2 + 2 * k, 3 + 2 * k);
            let (b1, t1) = (2 + 2 * ((k + 1) % segments), 3 + 2 * ((k + 1) % segments));
            triangles.extend([[0, b1, b0], [1, t0, t1], [b0, b1, t1], [b0, t1, t0]]);
        }
        TriMesh { positions, triangles }
    }

    /// A closed torus about the z axis: tube of radius `r` around a circle of radius `big_r`.
    fn torus(big_r: f32, r: f32, nu: u32, nv: u32) -> TriMesh {
        let at = |u: f32, v: f32| {
            Vec3::new((big_r + r * v.cos()) * u.cos(), (big_r + r * v.cos()) * u.sin(), r * v.sin())
        };
        let tau = std::f32::consts::TAU;
        let mut positions = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                positions.push(at(tau * i as f32 / nu as f32, tau * j as f32 / nv as f32));
            }
        }
        let id = |i: u32, j: u32| (i % nu) * nv + (j % nv);
        let mut triangles = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                triangles.extend([[a, b, c], [a, c, d]]);
            }
        }
        let mut m = TriMesh { positions, triangles };
        if m.signed_volume() < 0.0 {
            m.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        }
        m
    }

    /// A camera-like placement: a rotation about a skew axis and a translation.
    fn placement() -> Affine3A {
        Affine3A::from_rotation_translation(
            glam::Quat::from_axis_angle(Vec3::new(0.3, -0.8, 0.5).normalize(), 0.9),
            Vec3::new(0.05, -0.02, 0.6),
        )
    }

    /// Builds the default grid of `mesh` placed by [`placement`] and checks its value and sign
    /// at the points `(p, depth)` (local frame, `depth` > 0 outside) against the exact signed
    /// distance, within `tol_cells` of the grid's cell. Returns the cell (m).
    fn check_thin(name: &str, mesh: &TriMesh, points: &[(Vec3, f32)], tol_cells: f32) -> f32 {
        let world_from_local = placement();
        let placed = mesh.transformed(&world_from_local);
        let g = SdfGrid::build(&placed, SdfGridOptions::default()).unwrap();
        let coarse = GridLayout::around(&placed, SdfGridOptions::default());
        assert!(g.frame.is_some() && g.cell_size() < 0.5 * coarse.cell, "{name}: refined {}", g.cell_size());
        assert!(g.values.len() as u64 <= MAX_REFINED_NODES, "{name}");
        let exact = MeshSdf::new(&placed).unwrap();
        let mut worst = 0f32;
        for &(p, depth) in points {
            let p = world_from_local.transform_point3(p);
            let (v, e) = (g.value(p), exact.signed_distance(p));
            assert_eq!(v < 0.0, e < 0.0, "{name}: sign at {p} (depth {depth}): grid {v}, exact {e}");
            assert!((e - depth).abs() < 1e-4, "{name}: the test point at {p} is where it was meant");
            worst = worst.max((v - e).abs());
        }
        let h = g.cell_size();
        eprintln!("{name}: cell {h} m, {} nodes, worst error {worst} m", g.values.len());
        assert!(worst <= tol_cells * h, "{name}: worst error {worst} m, cell {h} m");
        h
    }

    /// Points `d` = 1..3 mm (or up to `inside_max`) inside and outside surface points given by
    /// `at(rng, d)`, returning the point and its signed depth.
    fn near_surface(
        rng: &mut Rng,
        inside_max: f32,
        mut at: impl FnMut(&mut Rng, f32) -> Vec3,
    ) -> Vec<(Vec3, f32)> {
        (0..400)
            .map(|k| {
                let d = if k % 2 == 0 {
                    rng.uniform(1e-3, 3e-3) as f32
                } else {
                    -(rng.uniform(0.5e-3, f64::from(inside_max)) as f32)
                };
                (at(rng, d), d)
            })
            .collect()
    }

    /// The phone where a synthetic scene placed it, 1.9 m from the camera: nodes a cell apart
    /// across its faces have distances summing to the cell within f32 rounding of those
    /// coordinates, and a fixed margin joined the inside to the outside, so every inside node
    /// came out positive (fingers pushed through were never seen).
    #[test]
    fn a_thin_object_far_from_the_origin_keeps_its_inside() {
        let positions = [
            [-0.109109044, 0.09170471, 1.947064],
            [-0.1052852, -0.058010865, 1.9365894],
            [-0.07456345, -0.05283576, 1.8738366],
            [-0.07838729, 0.09687981, 1.8843113],
            [-0.11675181, 0.0917709, 1.9433278],
            [-0.086030066, 0.096946016, 1.8805751],
            [-0.08220622, -0.05276956, 1.8701004],
            [-0.11292797, -0.057944667, 1.9328531],
        ]
        .map(Vec3::from_array)
        .to_vec();
        let triangles = vec![
            [0, 1, 2],
            [0, 2, 3],
            [4, 5, 6],
            [4, 6, 7],
            [0, 4, 7],
            [0, 7, 1],
            [3, 2, 6],
            [3, 6, 5],
            [0, 3, 5],
            [0, 5, 4],
            [1, 7, 6],
            [1, 6, 2],
        ];
        let phone = TriMesh { positions, triangles };
        let g = SdfGrid::build(&phone, SdfGridOptions::default()).unwrap();
        assert!(g.frame.is_some(), "the phone gets a refined grid");
        let exact = MeshSdf::new(&phone).unwrap();
        let centre = phone.positions.iter().fold(Vec3::ZERO, |a, &p| a + p) / 8.0;
        assert!(g.value(centre) < -3e-3, "the centre, 4.25 mm deep: {}", g.value(centre));
        let mut rng = Rng::new(3);
        let b = phone.aabb().unwrap();
        let (mut inside, mut wrong) = (0, 0);
        for _ in 0..20_000 {
            let p = random_in(&mut rng, &b);
            let e = exact.signed_distance(p);
            inside += usize::from(e < 0.0);
            if e.abs() > 2e-4 && (e < 0.0) != (g.value(p) < 0.0) {
                wrong += 1;
            }
        }
        assert!(inside > 1000, "{inside} of the samples inside");
        assert_eq!(wrong, 0, "{wrong} samples with the wrong sign ({inside} inside)");
    }

    #[test]
    fn thin_objects_get_a_refined_grid_that_matches_the_exact_distance() {
        let mut rng = Rng::new(7);
        // A phone: 8.5 mm × 7 cm × 15 cm.
        let h = Vec3::new(0.075, 0.035, 0.00425);
        let phone = TriMesh::cuboid(-h, h);
        let pts = near_surface(&mut rng, 3e-3, |rng, d| {
            let z = if rng.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            Vec3::new(rng.uniform(-0.06, 0.06) as f32, rng.uniform(-0.025, 0.025) as f32, z * (h.z + d))
        });
        let cell = check_thin("phone", &phone, &pts, 0.1);
        assert!(2.0 * h.z / cell >= THIN_TARGET_CELLS - 1e-3, "the phone spans {} cells", 2.0 * h.z / cell);
        // A plate: 3 mm × 20 cm.
        let plate = disc(0.1, 3e-3, 96);
        let pts = near_surface(&mut rng, 1.5e-3, |rng, d| {
            let (a, r) = (rng.uniform(0.0, std::f64::consts::TAU), rng.uniform(0.0, 0.08));
            let z = if rng.uniform(0.0, 1.0) < 0.5 { -1.0 } else { 1.0 };
            Vec3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z * (1.5e-3 + d))
        });
        check_thin("plate", &plate, &pts, 0.5);
        // A ring handle: a tube of 4 mm radius around a 4.5 cm circle.
        let (big_r, r) = (0.045, 0.004);
        let ring = torus(big_r, r, 256, 48);
        let pts = near_surface(&mut rng, 3e-3, |rng, d| {
            let (u, v) = (
                rng.uniform(0.0, std::f64::consts::TAU) as f32,
                rng.uniform(0.0, std::f64::consts::TAU) as f32,
            );
            let rr = r + d;
            Vec3::new((big_r + rr * v.cos()) * u.cos(), (big_r + rr * v.cos()) * u.sin(), rr * v.sin())
        });
        check_thin("ring", &ring, &pts, 0.5);
    }

    #[test]
    fn objects_thick_in_default_cells_keep_the_default_grid() {
        let motion = placement();
        for mesh in [TriMesh::icosphere(Vec3::ZERO, 0.05, 3), asset("pybullet_objects/domino.obj")] {
            for m in [mesh.clone(), mesh.transformed(&motion)] {
                let o = SdfGridOptions::default();
                let g = SdfGrid::build(&m, o).unwrap();
                assert!(g.frame.is_none());
                assert_eq!(g, SdfGrid::sample(&m, GridLayout::around(&m, o), 1));
            }
        }
    }

    #[test]
    fn absurd_extents_are_errors_and_tiny_ones_are_not() {
        let cube = TriMesh::cuboid(Vec3::splat(-0.05), Vec3::splat(0.05));
        let huge = cube.transformed(&Affine3A::from_scale(Vec3::splat(1e30)));
        let err = SdfGrid::build(&huge, SdfGridOptions::default()).unwrap_err();
        assert!(matches!(err, MeshError::OutOfRange { index: 0, .. }), "{err}");
        assert!(matches!(MeshSdf::new(&huge), Err(MeshError::OutOfRange { .. })));
        assert!(matches!(MeshBvh::new(&huge), Err(MeshError::OutOfRange { .. })));
        let far = cube.transformed(&Affine3A::from_translation(Vec3::new(0.0, 0.0, 2e6)));
        assert!(SdfGrid::build(&far, SdfGridOptions::default()).is_err());
        let mut nan = cube.clone();
        nan.positions[3].y = f32::INFINITY;
        assert!(matches!(
            SdfGrid::build(&nan, SdfGridOptions::default()),
            Err(MeshError::NonFiniteVertex { .. })
        ));
        // Far below any object but in range: a grid, with the sign right at the centre.
        let tiny = cube.transformed(&Affine3A::from_scale(Vec3::splat(1e-30)));
        let g = SdfGrid::build(&tiny, SdfGridOptions { resolution: 16, padding: 0.25 }).unwrap();
        assert!(g.value(Vec3::ZERO) <= 0.0);
        // Look-ups never panic, whatever the point or the scale.
        let g = SdfGrid::build(&cube, SdfGridOptions { resolution: 16, padding: 0.25 }).unwrap();
        for p in
            [Vec3::NAN, Vec3::INFINITY, Vec3::NEG_INFINITY, Vec3::splat(1e38), Vec3::new(f32::NAN, 0.0, 1.0)]
        {
            let _ = (g.value(p), g.value_and_gradient(p));
            for s in [0.0, -1.0, f32::NAN, 1e30, 1e-30] {
                let _ = g.scaled_value_and_gradient(p, s);
            }
        }
        assert!(g.value(Vec3::INFINITY).is_infinite());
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
        // Level 5: 20,480 faces, several per cell, so every stage of the build is exercised.
        let sphere = TriMesh::icosphere(Vec3::ZERO, r, 5);
        let g = SdfGrid::build(&sphere, SdfGridOptions::default()).unwrap();
        let h = g.cell_size();
        // Node values against exact point queries: the right sign, never below the distance,
        // exact within BAND_CELLS of the surface and at most CERTIFY_TOLERANCE cells above it
        // elsewhere. `excess` is the largest excess actually found.
        let bvh = MeshBvh::new(&sphere).unwrap();
        let mut excess = 0.0_f32;
        for n in 0..g.values().len() {
            let p = g.layout.node_position(n);
            let d = bvh.closest_point(p).distance;
            let v = g.values()[n];
            // The inscribed icosphere lies within 1.5e-5 below the sphere.
            if (p.length() - r).abs() > 2e-5 {
                assert_eq!(v < 0.0, p.length() < r, "sign of node {n} at {p}");
            }
            assert!(
                v.abs() >= d - 1e-6 && v.abs() <= d + CERTIFY_TOLERANCE * h + 1e-6,
                "node {n} at {p}: {v} vs {d}"
            );
            if d < BAND_CELLS * h {
                assert!((v.abs() - d).abs() < 1e-6, "exact near the surface: node {n} at {p}: {v} vs {d}");
            }
            excess = excess.max(v.abs() - d);
        }
        eprintln!("largest node excess: {:.3} cells", excess / h);
        let mut rng = Rng::new(9);
        let mut worst = 0.0_f32;
        for _ in 0..5000 {
            let p = random_in(&mut rng, &g.bounds());
            let exact = p.length() - r;
            let err = (g.value(p) - exact).abs();
            // |p| - r has Hessian norm 1/|p|, so trilinear interpolation is within about
            // 3 h² / (8 |p|) of it; the level-5 icosphere is inscribed within 1.5e-5 of the
            // sphere; node values may exceed the exact distance by `excess`. At the centre, where
            // the distance has its cone-shaped kink, allow the kink's √3/2 h instead.
            let tol =
                if p.length() > 2.0 * h { 3.0 * h * h / (8.0 * (p.length() - h)) + 2e-5 + excess } else { h };
            assert!(err <= tol, "{p}: grid {} vs exact {exact} (tol {tol})", g.value(p));
            if p.length() > 2.0 * h {
                worst = worst.max(err);
            }
        }
        eprintln!("worst interpolation error: {:.3} cells", worst / h);
        assert!(worst < 0.1 * h, "worst interpolation error {worst} vs cell {h}");
    }

    #[test]
    fn gradient_is_that_of_the_interpolant() {
        let g = SdfGrid::build(
            &asset("pybullet_objects/mug_capped.obj"),
            SdfGridOptions { resolution: 32, padding: 0.25 },
        )
        .unwrap();
        let h = g.cell_size();
        let mut rng = Rng::new(2);
        for _ in 0..2000 {
            let p = random_in(&mut rng, &g.bounds());
            // Central differences within one cell: keep p ± e off the cell faces.
            let u = (p - g.bounds().min) / h;
            if (u - u.floor()).cmplt(Vec3::splat(0.01)).any()
                || (u - u.floor()).cmpgt(Vec3::splat(0.99)).any()
            {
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
            // The scaled sphere of radius s r, within the grid's tolerance scaled by s (node
            // values beyond the band may exceed the distance by up to half a cell; measured a
            // few hundredths of a cell here).
            if p.length() > 2.0 * s * h {
                let exact = p.length() - s * r;
                let tol = s * (3.0 * h * h / (8.0 * (q.length() - h)) + 6e-5 + 0.05 * h);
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
    fn a_moved_grid_is_the_grid_of_the_moved_mesh() {
        // An off-centre box, so rotation and translation both matter.
        let mesh = TriMesh::cuboid(Vec3::new(-0.03, -0.01, -0.02), Vec3::new(0.05, 0.02, 0.01));
        let g = SdfGrid::build(&mesh, SdfGridOptions::default()).unwrap();
        let motion = Affine3A::from_rotation_translation(
            glam::Quat::from_euler(glam::EulerRot::XYZ, 0.4, -1.1, 2.0),
            Vec3::new(0.2, -0.1, 1.5),
        );
        let moved = g.moved_by(&motion).unwrap();
        let mut rng = Rng::new(9);
        let mut checked = 0;
        while checked < 500 {
            // A point in the grid box, in the mesh's frame, and the same point moved; not on a cell
            // face, where the gradient jumps and rounding in the motion picks either side.
            let q = random_in(&mut rng, &g.bounds()) * 0.95;
            let u = (q - g.bounds().min) / g.cell_size();
            let frac = u - u.floor();
            if frac.cmplt(Vec3::splat(0.01)).any() || frac.cmpgt(Vec3::splat(0.99)).any() {
                continue;
            }
            checked += 1;
            let p = motion.transform_point3(q);
            let (v0, g0) = g.value_and_gradient(q);
            let (v1, g1) = moved.value_and_gradient(p);
            assert!((v1 - v0).abs() < 1e-6, "value at {p}: {v1} vs {v0}");
            // (Rounding moves the query by ~2e-7 m at 1.5 m; the interpolant's gradient changes by
            // up to ~1e-4 over that where the distance bends.)
            assert!((g1 - motion.transform_vector3(g0)).length() < 1e-3, "gradient at {p}: {g1} vs {g0}");
            // Scaled queries (Eq. S5) follow: the moved object scaled about the origin by 0.9.
            let z = moved.scaled_value_and_gradient(0.9 * p, 0.9);
            assert!((z.value - 0.9 * v1).abs() < 1e-6);
        }
        // Against the exact signed distance of the moved mesh.
        let exact = MeshSdf::new(&mesh.transformed(&motion)).unwrap();
        for _ in 0..200 {
            let p = motion.transform_point3(random_in(&mut rng, &g.bounds()));
            let d = exact.signed_distance(p);
            assert!((moved.value(p) - d).abs() < 0.6 * g.cell_size(), "{p}: {} vs {d}", moved.value(p));
        }
        // Moving twice composes; the bounds follow the moved nodes.
        let back = moved.moved_by(&motion.inverse()).unwrap();
        let q = Vec3::new(0.01, 0.0, -0.005);
        assert!((back.value(q) - g.value(q)).abs() < 1e-5);
        let b = moved.bounds();
        assert!(b.contains(motion.transform_point3(g.bounds().center())));
        // Scaling or mirroring is not rigid.
        assert!(g.moved_by(&Affine3A::from_scale(Vec3::splat(1.1))).is_none());
        assert!(g.moved_by(&Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0))).is_none());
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
            // Open meshes here take the capped route (their caps close them).
            assert!(is_closed(&mesh.capped()), "{name}");
            let g = SdfGrid::build(&mesh, SdfGridOptions { resolution: 24, padding: 0.25 }).unwrap();
            let exact = MeshSdf::new(&mesh).unwrap();
            let mut flips = 0;
            for (n, &v) in g.values().iter().enumerate() {
                let p = g.layout.node_position(n);
                let e = exact.query(p);
                let d = e.closest.distance;
                let tol = CERTIFY_TOLERANCE * g.layout.cell + 1e-6;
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
        for m in [asset("pybullet_objects/mug_capped.obj"), asset("pybullet_objects/mug.obj")] {
            let o = SdfGridOptions { resolution: 40, padding: 0.25 };
            let one = SdfGrid::build_with_threads(&m, o, 1).unwrap();
            for t in [2, 3] {
                assert_eq!(one, SdfGrid::build_with_threads(&m, o, t).unwrap());
            }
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
