//! The triangle mesh every stage and metric works on.

use std::collections::HashMap;

use glam::{Affine3A, DVec3, Vec3};

/// What is wrong with a mesh, found by [`TriMesh::sanity_check`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    #[error("the mesh has no triangles")]
    NoTriangles,
    #[error("vertex {index} is not finite: {position:?}")]
    NonFiniteVertex { index: usize, position: [f32; 3] },
    #[error("triangle {triangle} refers to vertex {index}, but the mesh has {num_vertices} vertices")]
    IndexOutOfBounds { triangle: usize, index: u32, num_vertices: usize },
    #[error(
        "none of the {triangles} triangles has a positive area (all corners collinear or repeated): \
         the mesh has no surface"
    )]
    NoArea { triangles: usize },
    #[error(
        "vertex {index} at {position:?} is more than {limit} m from the origin: distances to the mesh \
         would overflow (is the object's scale absurd?)"
    )]
    OutOfRange { index: usize, position: [f32; 3], limit: f32 },
}

/// Largest coordinate of a vertex the distance and ray queries accept (m): far beyond any
/// object (a kilometre-sized one a thousand kilometres away), and far below where squared
/// distances and the winding number's products of three lengths overflow `f32`.
pub const MAX_QUERY_COORDINATE: f32 = 1e6;

/// An indexed triangle mesh in metres.
///
/// `triangles` index into `positions`, counter-clockwise seen from outside for closed meshes.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// One entry per vertex.
    pub positions: Vec<Vec3>,
    /// One entry per face: three indices into `positions`.
    pub triangles: Vec<[u32; 3]>,
}

/// An axis-aligned box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    /// The box around `points`, `None` when there are none.
    pub fn from_points(points: impl IntoIterator<Item = Vec3>) -> Option<Self> {
        let mut it = points.into_iter();
        let first = it.next()?;
        let (min, max) = it.fold((first, first), |(lo, hi), p| (lo.min(p), hi.max(p)));
        Some(Self { min, max })
    }

    pub fn extent(&self) -> Vec3 {
        self.max - self.min
    }

    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    pub fn union(&self, other: &Self) -> Self {
        Self { min: self.min.min(other.min), max: self.max.max(other.max) }
    }

    pub fn intersection(&self, other: &Self) -> Option<Self> {
        let min = self.min.max(other.min);
        let max = self.max.min(other.max);
        (min.cmple(max).all()).then_some(Self { min, max })
    }

    pub fn expanded(&self, margin: f32) -> Self {
        Self { min: self.min - Vec3::splat(margin), max: self.max + Vec3::splat(margin) }
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }
}

/// A point on a mesh's surface as a weighted mean of at most three of its vertices (the corners
/// of the face it lies on), so that it follows the mesh when its vertices move.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub vertices: [u32; 3],
    /// Non-negative, summing to 1.
    pub weights: [f32; 3],
}

impl SurfacePoint {
    /// Vertex `v` itself.
    pub fn vertex(v: u32) -> Self {
        Self { vertices: [v; 3], weights: [1.0, 0.0, 0.0] }
    }

    /// The point on `positions` (a mesh with at least this point's vertices).
    pub fn at(&self, positions: &[Vec3]) -> Option<Vec3> {
        let mut p = Vec3::ZERO;
        for (v, w) in self.vertices.iter().zip(self.weights) {
            p += w * *positions.get(*v as usize)?;
        }
        Some(p)
    }

    /// The vertex carrying the largest weight.
    pub fn nearest_vertex(&self) -> u32 {
        let k = (0..3).max_by(|&a, &b| self.weights[a].total_cmp(&self.weights[b])).unwrap_or(0);
        self.vertices[k]
    }

    /// Halfway between two points of one face (or edge). Should the two name more than three
    /// vertices between them, the three heaviest are kept and renormalised.
    pub fn midpoint(&self, other: &Self) -> Self {
        let mut acc: [(u32, f32); 6] = [(u32::MAX, 0.0); 6];
        let mut n = 0;
        for (v, w) in self.vertices.iter().zip(self.weights).chain(other.vertices.iter().zip(other.weights)) {
            if w == 0.0 {
                continue;
            }
            match acc[..n].iter_mut().find(|(u, _)| u == v) {
                Some(slot) => slot.1 += 0.5 * w,
                None => {
                    acc[n] = (*v, 0.5 * w);
                    n += 1;
                }
            }
        }
        acc[..n].sort_by(|a, b| b.1.total_cmp(&a.1));
        let kept = &acc[..n.min(3)];
        let total: f32 = kept.iter().map(|(_, w)| w).sum();
        let mut out = Self::vertex(kept.first().map_or(0, |k| k.0));
        for (k, (v, w)) in kept.iter().enumerate() {
            out.vertices[k] = *v;
            out.weights[k] = if total > 0.0 { w / total } else { 0.0 };
        }
        out
    }
}

impl TriMesh {
    pub fn new(positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Self {
        Self { positions, triangles }
    }

    pub fn num_vertices(&self) -> usize {
        self.positions.len()
    }

    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// Checks what every query relies on: at least one triangle, finite vertices, indices in
    /// range, and at least one triangle of positive area (a mesh of only degenerate triangles has
    /// no surface to measure, sample or be inside of).
    pub fn sanity_check(&self) -> Result<(), MeshError> {
        let Self { positions, triangles } = self;
        if triangles.is_empty() {
            return Err(MeshError::NoTriangles);
        }
        if let Some((index, p)) = positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(MeshError::NonFiniteVertex { index, position: p.to_array() });
        }
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(MeshError::IndexOutOfBounds {
                    triangle: t,
                    index,
                    num_vertices: positions.len(),
                });
            }
        }
        // In f64, so that a small but real triangle does not underflow to zero area.
        let has_area = triangles.iter().any(|t| {
            let [a, b, c] = t.map(|i| positions[i as usize].as_dvec3());
            (b - a).cross(c - a).length_squared() > 0.0
        });
        if !has_area {
            return Err(MeshError::NoArea { triangles: triangles.len() });
        }
        Ok(())
    }

    /// Whether every edge is shared by exactly two triangles that run it in opposite directions:
    /// a closed surface whose faces are consistently oriented (all outward or all inward).
    pub fn is_closed_and_consistently_oriented(&self) -> bool {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        !directed.is_empty()
            && directed.iter().all(|(&(a, b), &n)| n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    /// The same surface with every face's orientation reversed (`[a, b, c]` → `[a, c, b]`).
    pub fn flipped(&self) -> Self {
        Self {
            positions: self.positions.clone(),
            triangles: self.triangles.iter().map(|&[a, b, c]| [a, c, b]).collect(),
        }
    }

    /// [`Self::sanity_check`], and every vertex within [`MAX_QUERY_COORDINATE`] of the origin on
    /// each axis: the check of the distance and ray queries (`MeshBvh`, `MeshSdf`, `SdfGrid`).
    pub fn check_query_range(&self) -> Result<(), MeshError> {
        self.sanity_check()?;
        let far =
            self.positions.iter().enumerate().find(|(_, p)| p.abs().max_element() > MAX_QUERY_COORDINATE);
        match far {
            Some((index, p)) => {
                Err(MeshError::OutOfRange { index, position: p.to_array(), limit: MAX_QUERY_COORDINATE })
            }
            None => Ok(()),
        }
    }

    /// The three corners of triangle `t`.
    #[inline]
    pub fn corners(&self, t: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[t];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    pub fn aabb(&self) -> Option<Aabb> {
        Aabb::from_points(self.positions.iter().copied())
    }

    /// Area of each triangle, one entry per face.
    pub fn face_areas(&self) -> Vec<f32> {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.corners(t);
                0.5 * (b - a).cross(c - a).length()
            })
            .collect()
    }

    pub fn surface_area(&self) -> f64 {
        self.face_areas().iter().map(|&a| f64::from(a)).sum()
    }

    /// Unit normal of each triangle (zero for degenerate ones), one entry per face.
    pub fn face_normals(&self) -> Vec<Vec3> {
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, c] = self.corners(t);
                (b - a).cross(c - a).normalize_or_zero()
            })
            .collect()
    }

    /// Unit normal of each vertex: the angle-weighted mean of its faces' normals
    /// (Thürmer & Wüthrich 1998), one entry per vertex; zero for vertices in no face.
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        self.angle_weighted_normals(|_| true)
    }

    /// [`Self::vertex_normals`] of the vertices `ids` alone (bit for bit: the same faces summed
    /// in the same order), zero for every other vertex: only the faces touching them are visited.
    pub fn vertex_normals_of(&self, ids: &[u32]) -> Vec<Vec3> {
        let mut wanted = vec![false; self.positions.len()];
        for &v in ids {
            if let Some(w) = wanted.get_mut(v as usize) {
                *w = true;
            }
        }
        let mut normals = self.angle_weighted_normals(|tri| tri.iter().any(|&v| wanted[v as usize]));
        for (n, w) in normals.iter_mut().zip(&wanted) {
            if !w {
                *n = Vec3::ZERO;
            }
        }
        normals
    }

    /// The angle-weighted vertex normals summed over the faces `visit` accepts.
    fn angle_weighted_normals(&self, visit: impl Fn(&[u32; 3]) -> bool) -> Vec<Vec3> {
        let mut acc = vec![Vec3::ZERO; self.positions.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            if !visit(tri) {
                continue;
            }
            let p = self.corners(t);
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or_zero();
            for k in 0..3 {
                let e1 = (p[(k + 1) % 3] - p[k]).normalize_or_zero();
                let e2 = (p[(k + 2) % 3] - p[k]).normalize_or_zero();
                let angle = e1.dot(e2).clamp(-1.0, 1.0).acos();
                acc[tri[k] as usize] += angle * n;
            }
        }
        acc.into_iter().map(Vec3::normalize_or_zero).collect()
    }

    /// Unit normal of each vertex for shading: the angle-weighted mean of its faces' normals, as
    /// [`Self::vertex_normals`], with each edge normalised once and the corner angles from a
    /// polynomial arccosine ([`acos_approx`], within 7e-5 rad), the third angle of each triangle
    /// being π minus the other two. Several times cheaper, for the renderer, which makes these for
    /// every mesh it is given; within 0.01° of [`Self::vertex_normals`], which the pipeline's
    /// geometry keeps using (its results are reproducible to the bit).
    pub fn shading_normals(&self) -> Vec<Vec3> {
        let mut acc = vec![Vec3::ZERO; self.positions.len()];
        for tri in &self.triangles {
            let [a, b, c] = tri.map(|v| self.positions[v as usize]);
            // Edges a→b, b→c, c→a, unit length.
            let (ab, bc, ca) =
                ((b - a).normalize_or_zero(), (c - b).normalize_or_zero(), (a - c).normalize_or_zero());
            let n = ab.cross(-ca).normalize_or_zero();
            let angle_a = acos_approx(-ca.dot(ab));
            let angle_b = acos_approx(-ab.dot(bc));
            let angle_c = (std::f32::consts::PI - angle_a - angle_b).max(0.0);
            acc[tri[0] as usize] += angle_a * n;
            acc[tri[1] as usize] += angle_b * n;
            acc[tri[2] as usize] += angle_c * n;
        }
        for n in &mut acc {
            *n = n.normalize_or_zero();
        }
        acc
    }

    /// Signed enclosed volume by the divergence theorem (m³); positive for a closed,
    /// outward-oriented mesh. Computed in f64 about the bounding-box centre.
    pub fn signed_volume(&self) -> f64 {
        let c = self.aabb().map_or(DVec3::ZERO, |b| b.center().as_dvec3());
        (0..self.triangles.len())
            .map(|t| {
                let [a, b, d] = self.corners(t).map(|p| p.as_dvec3() - c);
                a.dot(b.cross(d)) / 6.0
            })
            .sum()
    }

    /// The faces whose three corners are all in `vertices`, on those vertices in the given order
    /// (vertex `k` of the result is `vertices[k]` of this mesh). Indices out of range are left
    /// out. This is how a hand region becomes a mesh of its own.
    pub fn submesh(&self, vertices: &[u32]) -> Self {
        let mut index = vec![u32::MAX; self.num_vertices()];
        let mut positions = Vec::with_capacity(vertices.len());
        for &v in vertices {
            if let Some(slot) = index.get_mut(v as usize)
                && *slot == u32::MAX
            {
                *slot = positions.len() as u32;
                positions.push(self.positions[v as usize]);
            }
        }
        let triangles = self
            .triangles
            .iter()
            .filter_map(|t| {
                let m = t.map(|v| index.get(v as usize).copied().unwrap_or(u32::MAX));
                m.iter().all(|&i| i != u32::MAX).then_some(m)
            })
            .collect();
        Self { positions, triangles }
    }

    /// This mesh with every vertex mapped by `a_from_self`.
    pub fn transformed(&self, a_from_self: &Affine3A) -> Self {
        Self {
            positions: self.positions.iter().map(|&p| a_from_self.transform_point3(p)).collect(),
            triangles: self.triangles.clone(),
        }
    }

    pub fn translated(&self, offset: Vec3) -> Self {
        Self {
            positions: self.positions.iter().map(|&p| p + offset).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Merges vertices with bit-identical positions (glTF and OBJ split vertices at UV and normal
    /// seams) and drops triangles that become degenerate. Returns the welded mesh and, for each
    /// old vertex, its new index.
    pub fn welded(&self) -> (Self, Vec<u32>) {
        let mut index_of: HashMap<[u32; 3], u32> = HashMap::with_capacity(self.positions.len());
        let mut positions = Vec::new();
        let remap: Vec<u32> = self
            .positions
            .iter()
            .map(|p| {
                // +0.0 and -0.0 are the same position.
                let key = (*p + Vec3::ZERO).to_array().map(f32::to_bits);
                *index_of.entry(key).or_insert_with(|| {
                    positions.push(*p);
                    (positions.len() - 1) as u32
                })
            })
            .collect();
        let triangles = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|[a, b, c]| a != b && b != c && a != c)
            .collect();
        (Self { positions, triangles }, remap)
    }

    /// A coarse proxy of this mesh with at most `max_faces` triangles, by vertex clustering
    /// (Rossignac and Borrel 1993): every vertex falls into a cubic cell of side `h` on a grid
    /// anchored at the box's minimum corner, each occupied cell becomes one vertex at the mean of
    /// its vertices, and a triangle survives when its three corners land in three different cells
    /// (once per set of cells, the first in face order keeping its orientation).
    ///
    /// A vertex moves at most one cell diagonal, so the outline, and the box per axis, stay within
    /// `h` of the original (a mean of points in a cell lies in that cell). Surviving triangles
    /// number about `2 A / h²` for a surface of area `A`, so the first `h` tried is
    /// `√(2 A / max_faces)`, grown by 5/4 until the budget holds. Deterministic: the vertices are
    /// visited in order and a hash map only looks cells up.
    ///
    /// Returns the proxy and `h`; a mesh already within the budget comes back as it is with
    /// `h = 0`. Vertices no triangle uses are dropped; the proxy may be empty for a tiny budget.
    pub fn decimated(&self, max_faces: usize) -> (Self, f32) {
        let Some(bb) = self.aabb().filter(|_| self.num_triangles() > max_faces) else {
            return (self.clone(), 0.0);
        };
        let area = self.surface_area().max(f64::MIN_POSITIVE);
        let diagonal = f64::from(bb.extent().length()).max(f64::MIN_POSITIVE);
        let mut cell = (2.0 * area / max_faces.max(1) as f64).sqrt().max(diagonal * 1e-6);
        let min = bb.min.as_dvec3();
        loop {
            let proxy = self.clustered(min, cell);
            if proxy.num_triangles() <= max_faces || cell > 2.0 * diagonal {
                return (proxy, cell as f32);
            }
            cell *= 1.25;
        }
    }

    /// [`Self::decimated`]'s one pass: the clusters of the grid of side `cell` from `min`.
    fn clustered(&self, min: DVec3, cell: f64) -> Self {
        let mut cell_index: HashMap<[i64; 3], u32> = HashMap::new();
        let mut sums: Vec<(DVec3, u32)> = Vec::new();
        let cluster: Vec<u32> = self
            .positions
            .iter()
            .map(|p| {
                let d = (p.as_dvec3() - min) / cell;
                let key = [d.x.floor() as i64, d.y.floor() as i64, d.z.floor() as i64];
                let c = *cell_index.entry(key).or_insert_with(|| {
                    sums.push((DVec3::ZERO, 0));
                    (sums.len() - 1) as u32
                });
                sums[c as usize].0 += p.as_dvec3();
                sums[c as usize].1 += 1;
                c
            })
            .collect();
        let mut seen: std::collections::HashSet<[u32; 3]> = std::collections::HashSet::new();
        let mut new_index = vec![u32::MAX; sums.len()];
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| cluster.get(i as usize).copied().unwrap_or(u32::MAX));
            if a == u32::MAX || b == u32::MAX || c == u32::MAX || a == b || b == c || a == c {
                continue;
            }
            let mut key = [a, b, c];
            key.sort_unstable();
            if !seen.insert(key) {
                continue;
            }
            triangles.push([a, b, c].map(|k| {
                if new_index[k as usize] == u32::MAX {
                    let (sum, n) = sums[k as usize];
                    positions.push((sum / f64::from(n)).as_vec3());
                    new_index[k as usize] = (positions.len() - 1) as u32;
                }
                new_index[k as usize]
            }));
        }
        Self { positions, triangles }
    }

    /// The same surface with every edge at most `max_edge` long: each pass splits all longer
    /// edges at their midpoints and re-triangulates every face by how many of its edges split
    /// (one: two faces; two: three; three: four), so neighbouring faces stay conforming and no
    /// vertex leaves the original surface. The original vertices keep their indices and the new
    /// ones follow. Stops early once the mesh has `max_triangles` faces (a bound for degenerate
    /// input), so an edge may then stay longer than asked.
    ///
    /// Also returns every vertex of the result as a [`SurfacePoint`] of this mesh, so a point
    /// found on the dense mesh can be followed on any mesh with this one's vertices (moved,
    /// scaled or refined).
    pub fn with_short_edges(&self, max_edge: f32, max_triangles: usize) -> (Self, Vec<SurfacePoint>) {
        let mut mesh = self.clone();
        let mut points: Vec<SurfacePoint> =
            (0..self.num_vertices() as u32).map(SurfacePoint::vertex).collect();
        if !(max_edge.is_finite() && max_edge > 0.0) {
            return (mesh, points);
        }
        let limit = max_edge * max_edge;
        loop {
            let mut mid: EdgeMap = EdgeMap::default();
            for t in &mesh.triangles {
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    let key = (a.min(b), a.max(b));
                    let (pa, pb) = (mesh.positions[a as usize], mesh.positions[b as usize]);
                    if (pa - pb).length_squared() > limit
                        && let std::collections::hash_map::Entry::Vacant(slot) = mid.entry(key)
                    {
                        slot.insert(mesh.positions.len() as u32);
                        mesh.positions.push(0.5 * (pa + pb));
                        points.push(points[a as usize].midpoint(&points[b as usize]));
                    }
                }
            }
            if mid.is_empty() {
                return (mesh, points);
            }
            let split = |a: u32, b: u32| mid.get(&(a.min(b), a.max(b))).copied();
            let mut triangles = Vec::with_capacity(mesh.triangles.len() * 3);
            for &[a, b, c] in &mesh.triangles {
                let s = [split(a, b), split(b, c), split(c, a)];
                // Rotate so that a split edge comes first: (a b) splits whenever any edge does,
                // and with two split edges they are (a b) and (b c).
                let rot = match s.map(|m| m.is_some()) {
                    [false, true, false] | [false, true, true] => 1,
                    [false, false, true] | [true, false, true] => 2,
                    _ => 0,
                };
                let v = [a, b, c];
                let (a, b, c) = (v[rot], v[(rot + 1) % 3], v[(rot + 2) % 3]);
                match (s[rot], s[(rot + 1) % 3], s[(rot + 2) % 3]) {
                    (Some(x), None, None) => triangles.extend([[a, x, c], [x, b, c]]),
                    (Some(x), Some(y), None) => {
                        triangles.push([x, b, y]);
                        // The quad a x y c, cut along its shorter diagonal.
                        let p = |i: u32| mesh.positions[i as usize];
                        if (p(a) - p(y)).length_squared() <= (p(x) - p(c)).length_squared() {
                            triangles.extend([[a, x, y], [a, y, c]]);
                        } else {
                            triangles.extend([[a, x, c], [x, y, c]]);
                        }
                    }
                    (Some(x), Some(y), Some(z)) => {
                        triangles.extend([[a, x, z], [x, b, y], [z, y, c], [x, y, z]]);
                    }
                    // No edge splits (the rotation puts any split edge first).
                    _ => triangles.push([a, b, c]),
                }
            }
            mesh.triangles = triangles;
            if mesh.triangles.len() >= max_triangles {
                return (mesh, points);
            }
        }
    }

    /// Appends `other` to this mesh.
    pub fn append(&mut self, other: &Self) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The closed loops of boundary edges (edges used by one triangle), each as a vertex cycle
    /// ordered as the edges run in their triangles. Empty for a closed mesh.
    pub fn boundary_loops(&self) -> Vec<Vec<u32>> {
        // Undirected edges as sorted keys: an edge is a boundary edge when its key occurs once.
        let key = |a: u32, b: u32| (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
        let mut keys: Vec<u64> =
            self.triangles.iter().flat_map(|t| (0..3).map(move |k| key(t[k], t[(k + 1) % 3]))).collect();
        keys.sort_unstable();
        let once = |k: u64| {
            let first = keys.partition_point(|&x| x < k);
            keys.get(first + 1) != Some(&k)
        };
        // Directed boundary edges a -> b as they run in their triangle, grouped by `a` (a stable
        // sort keeps each group in triangle order).
        let mut next: Vec<(u32, u32)> = Vec::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if once(key(a, b)) {
                    next.push((a, b));
                }
            }
        }
        next.sort_by_key(|&(a, _)| a);
        // Each group's start vertex and the end of its edges not yet used (taken from the back).
        let mut groups: Vec<(u32, usize, usize)> = Vec::new();
        for (i, &(a, _)) in next.iter().enumerate() {
            match groups.last_mut() {
                Some(g) if g.0 == a => g.2 = i + 1,
                _ => groups.push((a, i, i + 1)),
            }
        }
        let mut pop = |v: u32| -> Option<u32> {
            let g = groups.binary_search_by_key(&v, |g| g.0).ok()?;
            let (_, begin, end) = &mut groups[g];
            (*end > *begin).then(|| {
                *end -= 1;
                next[*end].1
            })
        };
        let starts: Vec<u32> = next.iter().map(|e| e.0).collect();
        let mut loops = Vec::new();
        let mut last = None;
        for start in starts {
            if last == Some(start) {
                continue;
            }
            last = Some(start);
            while let Some(b) = pop(start) {
                let mut cycle = vec![start];
                let mut cur = b;
                while cur != start {
                    cycle.push(cur);
                    match pop(cur) {
                        Some(n) => cur = n,
                        None => break, // A non-manifold boundary that does not close: keep the chain.
                    }
                }
                loops.push(cycle);
            }
        }
        loops
    }

    /// This mesh with every boundary loop closed by a fan around the loop's centroid, oriented
    /// consistently with the surrounding triangles. The paper caps the wrist opening of the hand
    /// (and any hole of an object) this way for inside/outside and volume queries only.
    pub fn capped(&self) -> Self {
        let mut out = self.clone();
        for cycle in self.boundary_loops() {
            if cycle.len() < 3 {
                continue;
            }
            let centroid =
                cycle.iter().map(|&i| self.positions[i as usize]).sum::<Vec3>() / cycle.len() as f32;
            let c = out.positions.len() as u32;
            out.positions.push(centroid);
            for k in 0..cycle.len() {
                let (a, b) = (cycle[k], cycle[(k + 1) % cycle.len()]);
                // The boundary edge runs a -> b in its triangle; the cap must run b -> a.
                out.triangles.push([b, a, c]);
            }
        }
        out
    }

    /// A UV sphere of `radius` about `center`, `rings` latitude bands and `segments` longitudes;
    /// closed and outward-oriented. Used by tests and benchmarks with analytic answers.
    pub fn uv_sphere(center: Vec3, radius: f32, rings: u32, segments: u32) -> Self {
        let rings = rings.max(2);
        let segments = segments.max(3);
        let mut positions = vec![center + Vec3::new(0.0, 0.0, radius)];
        for r in 1..rings {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segments {
                let phi = std::f32::consts::TAU * s as f32 / segments as f32;
                positions.push(
                    center
                        + radius * Vec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()),
                );
            }
        }
        positions.push(center - Vec3::new(0.0, 0.0, radius));
        let south = positions.len() as u32 - 1;
        let ring = |r: u32, s: u32| 1 + (r - 1) * segments + (s % segments);
        let mut triangles = Vec::new();
        for s in 0..segments {
            triangles.push([0, ring(1, s), ring(1, s + 1)]);
            triangles.push([south, ring(rings - 1, s + 1), ring(rings - 1, s)]);
        }
        for r in 1..rings - 1 {
            for s in 0..segments {
                let (a, b, c, d) = (ring(r, s), ring(r, s + 1), ring(r + 1, s), ring(r + 1, s + 1));
                triangles.push([a, c, d]);
                triangles.push([a, d, b]);
            }
        }
        Self { positions, triangles }
    }

    /// An icosphere: the icosahedron subdivided `levels` times and projected onto the sphere.
    /// Nearly uniform triangles, closed and outward-oriented.
    pub fn icosphere(center: Vec3, radius: f32, levels: u32) -> Self {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut positions: Vec<Vec3> = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .iter()
        .map(|&p| Vec3::from_array(p).normalize())
        .collect();
        let mut triangles: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
            let mut midpoint = |a: u32, b: u32, positions: &mut Vec<Vec3>| {
                *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    positions.push((positions[a as usize] + positions[b as usize]).normalize());
                    positions.len() as u32 - 1
                })
            };
            let mut next = Vec::with_capacity(triangles.len() * 4);
            for [a, b, c] in triangles {
                let ab = midpoint(a, b, &mut positions);
                let bc = midpoint(b, c, &mut positions);
                let ca = midpoint(c, a, &mut positions);
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            triangles = next;
        }
        for p in &mut positions {
            *p = center + radius * *p;
        }
        Self { positions, triangles }
    }

    /// An axis-aligned box from `min` to `max`, closed and outward-oriented (12 triangles).
    pub fn cuboid(min: Vec3, max: Vec3) -> Self {
        let positions = (0..8)
            .map(|i| {
                Vec3::new(
                    if i & 1 == 0 { min.x } else { max.x },
                    if i & 2 == 0 { min.y } else { max.y },
                    if i & 4 == 0 { min.z } else { max.z },
                )
            })
            .collect();
        let triangles = vec![
            [0, 2, 3],
            [0, 3, 1], // -z
            [4, 5, 7],
            [4, 7, 6], // +z
            [0, 1, 5],
            [0, 5, 4], // -y
            [2, 6, 7],
            [2, 7, 3], // +y
            [0, 4, 6],
            [0, 6, 2], // -x
            [1, 3, 7],
            [1, 7, 5], // +x
        ];
        Self { positions, triangles }
    }
}

/// arccos of `x` (clamped to [−1, 1]) within 7e-5 rad: Abramowitz & Stegun 4.4.45,
/// `acos(x) ≈ √(1 − x)·(a₀ + a₁x + a₂x² + a₃x³)` on [0, 1], and `π − acos(−x)` below 0.
fn acos_approx(x: f32) -> f32 {
    let ax = x.abs().min(1.0);
    let r = (1.0 - ax).sqrt() * (1.570_728_8 + ax * (-0.212_114_4 + ax * (0.074_261_0 - 0.018_729_3 * ax)));
    if x < 0.0 { std::f32::consts::PI - r } else { r }
}

/// The midpoints of one pass of [`TriMesh::with_short_edges`], keyed by edge (smaller index
/// first).
type EdgeMap = HashMap<(u32, u32), u32, std::hash::BuildHasherDefault<EdgeHasher>>;

/// A multiplicative hash (rustc's "Fx" mix) for [`EdgeMap`]'s keys: std's SipHash, built to
/// resist chosen keys, was most of the cost of densifying a mesh, and the map only answers
/// lookups (its iteration order is never used), so the hash changes nothing else.
#[derive(Default)]
struct EdgeHasher(u64);

impl EdgeHasher {
    fn mix(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

impl std::hash::Hasher for EdgeHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        bytes.iter().for_each(|&b| self.mix(u64::from(b)));
    }

    fn write_u32(&mut self, x: u32) {
        self.mix(u64::from(x));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimated_meets_the_budget_keeps_the_box_within_a_cell_and_is_deterministic() {
        let fine = TriMesh::icosphere(Vec3::new(0.1, -0.2, 0.3), 0.05, 6);
        assert_eq!(fine.num_triangles(), 81_920);
        let (proxy, cell) = fine.decimated(5_000);
        assert!(proxy.num_triangles() <= 5_000 && proxy.num_triangles() > 1_000, "{}", proxy.num_triangles());
        assert!(cell > 0.0);
        assert_eq!(proxy.sanity_check(), Ok(()));
        let (a, b) = (fine.aabb().unwrap(), proxy.aabb().unwrap());
        assert!((a.min - b.min).abs().max_element() <= cell, "{a:?} {b:?} {cell}");
        assert!((a.max - b.max).abs().max_element() <= cell, "{a:?} {b:?} {cell}");
        assert!(b.min.cmpge(a.min).all() && b.max.cmple(a.max).all());
        assert_eq!(fine.decimated(5_000), (proxy, cell));
        // Within the budget: unchanged.
        assert_eq!(fine.decimated(100_000), (fine.clone(), 0.0));
    }

    #[test]
    fn submesh_keeps_the_faces_inside_in_the_given_vertex_order() {
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::ONE);
        // The four corners of the x = 0 side, listed in reverse, plus a repeat and a bad index.
        let side: Vec<u32> =
            (0..cube.num_vertices() as u32).rev().filter(|&v| cube.positions[v as usize].x == 0.0).collect();
        let mut asked = side.clone();
        asked.extend([side[0], 999]);
        let sub = cube.submesh(&asked);
        assert_eq!(sub.num_vertices(), side.len());
        assert!(sub.positions.iter().zip(&side).all(|(p, &v)| *p == cube.positions[v as usize]));
        let whole_faces = cube.triangles.iter().filter(|t| t.iter().all(|v| side.contains(v))).count();
        assert_eq!(sub.num_triangles(), whole_faces);
        assert!(whole_faces >= 2, "a cube side has two triangles");
        assert!(sub.triangles.iter().flatten().all(|&i| (i as usize) < sub.num_vertices()));
    }

    #[test]
    fn sanity_check_names_the_problem() {
        let mut m = TriMesh::cuboid(Vec3::ZERO, Vec3::ONE);
        assert_eq!(m.sanity_check(), Ok(()));
        m.triangles[3][1] = 99;
        assert_eq!(
            m.sanity_check(),
            Err(MeshError::IndexOutOfBounds { triangle: 3, index: 99, num_vertices: 8 })
        );
        m.positions[2].x = f32::NAN;
        m.triangles[3][1] = 0;
        assert!(matches!(m.sanity_check(), Err(MeshError::NonFiniteVertex { index: 2, .. })));
        assert_eq!(TriMesh::default().sanity_check(), Err(MeshError::NoTriangles));
        // Collinear and repeated corners only: no surface.
        let line = TriMesh::new(vec![Vec3::ZERO, Vec3::X, 2.0 * Vec3::X], vec![[0, 1, 2], [0, 0, 1]]);
        assert_eq!(line.sanity_check(), Err(MeshError::NoArea { triangles: 2 }));
        // One real triangle among degenerate ones is enough, however small.
        let mut tiny = line.clone();
        tiny.positions.push(Vec3::new(0.0, 1e-20, 0.0));
        tiny.triangles.push([0, 1, 3]);
        assert_eq!(tiny.sanity_check(), Ok(()));
    }

    #[test]
    fn orientation_is_recognised_and_flipping_reverses_the_volume() {
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::ONE);
        assert!(cube.is_closed_and_consistently_oriented());
        let inside_out = cube.flipped();
        assert!(inside_out.is_closed_and_consistently_oriented());
        assert!((inside_out.signed_volume() + 1.0).abs() < 1e-9);
        assert_eq!(inside_out.flipped(), cube);
        // One face turned the other way, or a face missing: not consistent, not closed.
        let mut mixed = cube.clone();
        mixed.triangles[0] = [mixed.triangles[0][0], mixed.triangles[0][2], mixed.triangles[0][1]];
        assert!(!mixed.is_closed_and_consistently_oriented());
        let mut open = cube;
        open.triangles.pop();
        assert!(!open.is_closed_and_consistently_oriented());
    }

    #[test]
    fn closed_primitives_have_analytic_volume_and_no_boundary() {
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0));
        assert!((cube.signed_volume() - 6.0).abs() < 1e-9);
        assert!((cube.surface_area() - 22.0).abs() < 1e-6);
        assert!(cube.boundary_loops().is_empty());
        let r = 0.05_f64;
        let ico = TriMesh::icosphere(Vec3::ZERO, r as f32, 4);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        // A level-4 icosphere is inscribed in the sphere: its volume is a bit smaller.
        let rel = ico.signed_volume() / exact;
        assert!(rel < 1.0 && rel > 0.995, "icosphere volume ratio {rel}");
        assert!(ico.boundary_loops().is_empty());
        let uv = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 16, 32);
        assert!(uv.signed_volume() > 0.0 && uv.boundary_loops().is_empty());
    }

    #[test]
    fn short_edges_keep_the_surface_closed_and_every_edge_short() {
        // A long thin box, like the side of a can: faces 0.3 long and 0.01 wide.
        let bar = TriMesh::cuboid(Vec3::ZERO, Vec3::new(0.3, 0.01, 0.02));
        let (dense, points) = bar.with_short_edges(0.004, 1_000_000);
        let longest = |m: &TriMesh| {
            m.triangles
                .iter()
                .flat_map(|t| (0..3).map(move |k| (t[k], t[(k + 1) % 3])))
                .map(|(a, b)| (m.positions[a as usize] - m.positions[b as usize]).length())
                .fold(0.0f32, f32::max)
        };
        assert!(longest(&bar) > 0.29);
        assert!(longest(&dense) <= 0.004 + 1e-6, "longest edge {}", longest(&dense));
        assert!(dense.num_triangles() > 100 * bar.num_triangles());
        // The same surface: area and volume unchanged, still closed, every vertex on the box.
        assert!(
            (dense.surface_area() - bar.surface_area()).abs() < 1e-9 * bar.surface_area().max(1.0) + 1e-9
        );
        assert!((dense.signed_volume() - bar.signed_volume()).abs() < 1e-6 * bar.signed_volume().abs());
        assert!(dense.boundary_loops().is_empty(), "conforming: no cracks between split faces");
        assert_eq!(&dense.positions[..bar.num_vertices()], &bar.positions[..]);
        // Each vertex is a surface point of the original mesh that follows it when it moves.
        assert_eq!(points.len(), dense.num_vertices());
        let moved = bar.transformed(&Affine3A::from_scale_rotation_translation(
            Vec3::splat(1.7),
            glam::Quat::from_rotation_y(0.4),
            Vec3::new(0.1, -0.2, 2.0),
        ));
        let moved_dense = dense.transformed(&Affine3A::from_scale_rotation_translation(
            Vec3::splat(1.7),
            glam::Quat::from_rotation_y(0.4),
            Vec3::new(0.1, -0.2, 2.0),
        ));
        for (k, sp) in points.iter().enumerate() {
            assert!(
                (sp.weights.iter().sum::<f32>() - 1.0).abs() < 1e-5 && sp.weights.iter().all(|w| *w >= 0.0)
            );
            let p = sp.at(&moved.positions).unwrap();
            assert!((p - moved_dense.positions[k]).length() < 1e-5, "vertex {k}");
        }
        // Nothing to split, or a face bound: returned as is, or stopped early.
        assert_eq!(bar.with_short_edges(1.0, 10).0, bar);
        assert!(bar.with_short_edges(0.004, 50).0.num_triangles() < dense.num_triangles());
        assert_eq!(SurfacePoint::vertex(3).at(&bar.positions), Some(bar.positions[3]));
        assert_eq!(SurfacePoint::vertex(99).at(&bar.positions), None);
    }

    #[test]
    fn the_approximate_arccosine_is_within_its_bound() {
        let worst = (-1000..=1000)
            .map(|k| k as f32 / 1000.0)
            .map(|x| (acos_approx(x) - x.acos()).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 7e-5, "worst error {worst} rad");
        assert_eq!(acos_approx(2.0), acos_approx(1.0), "clamped");
    }

    #[test]
    fn shading_normals_are_the_angle_weighted_normals_within_a_hundredth_of_a_degree() {
        // An uneven mesh, where area and angle weighting differ: a cuboid's corners and a sphere
        // with a few vertices dragged, plus a vertex in no face (zero either way).
        let mut sphere = TriMesh::icosphere(Vec3::ZERO, 0.05, 3);
        for (k, p) in sphere.positions.iter_mut().enumerate().step_by(7) {
            *p *= 1.0 + 0.2 * ((k % 5) as f32 / 5.0);
        }
        sphere.positions.push(Vec3::splat(1.0));
        for mesh in [sphere, TriMesh::cuboid(Vec3::ZERO, Vec3::new(0.1, 0.02, 0.05))] {
            let exact = mesh.vertex_normals();
            let fast = mesh.shading_normals();
            for (k, (e, f)) in exact.iter().zip(&fast).enumerate() {
                if *e == Vec3::ZERO {
                    assert_eq!(*f, Vec3::ZERO, "vertex {k}");
                    continue;
                }
                // The chord between unit vectors is the angle between them to first order.
                let degrees = (*e - *f).length().to_degrees();
                assert!(degrees < 0.01, "vertex {k}: {e} vs {f}, {degrees}°");
            }
        }
    }

    #[test]
    fn normals_of_chosen_vertices_are_the_whole_meshs_bit_for_bit() {
        let mut sphere = TriMesh::icosphere(Vec3::ZERO, 0.05, 3);
        for (k, p) in sphere.positions.iter_mut().enumerate().step_by(7) {
            *p *= 1.0 + 0.2 * ((k % 5) as f32 / 5.0);
        }
        let all = sphere.vertex_normals();
        let ids: Vec<u32> =
            (0..sphere.num_vertices() as u32).filter(|v| v % 3 == 1).chain([u32::MAX]).collect();
        let some = sphere.vertex_normals_of(&ids);
        assert_eq!(some.len(), all.len());
        for (v, (a, s)) in all.iter().zip(&some).enumerate() {
            let want = if v % 3 == 1 { *a } else { Vec3::ZERO };
            assert_eq!(s.to_array().map(f32::to_bits), want.to_array().map(f32::to_bits), "vertex {v}");
        }
    }

    #[test]
    fn vertex_normals_of_a_sphere_point_outwards() {
        let s = TriMesh::icosphere(Vec3::new(1.0, 2.0, 3.0), 0.5, 3);
        for (p, n) in s.positions.iter().zip(s.vertex_normals()) {
            let radial = (*p - Vec3::new(1.0, 2.0, 3.0)).normalize();
            assert!(n.dot(radial) > 0.999, "normal {n} vs radial {radial}");
        }
    }

    /// The boundary walk as first written, over hash maps: the reference the sorted version must
    /// reproduce loop for loop, vertex for vertex.
    fn boundary_loops_reference(mesh: &TriMesh) -> Vec<Vec<u32>> {
        let mut count: HashMap<(u32, u32), i32> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *count.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        let mut next: HashMap<u32, Vec<u32>> = HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                if count[&(a.min(b), a.max(b))] == 1 {
                    next.entry(a).or_default().push(b);
                }
            }
        }
        let mut starts: Vec<u32> = next.keys().copied().collect();
        starts.sort_unstable();
        let mut loops = Vec::new();
        for start in starts {
            while let Some(b) = next.get_mut(&start).and_then(Vec::pop) {
                let mut cycle = vec![start];
                let mut cur = b;
                while cur != start {
                    cycle.push(cur);
                    match next.get_mut(&cur).and_then(Vec::pop) {
                        Some(n) => cur = n,
                        None => break,
                    }
                }
                loops.push(cycle);
            }
        }
        loops
    }

    #[test]
    fn boundary_loops_match_the_reference_walk() {
        let sphere = TriMesh::icosphere(Vec3::ZERO, 1.0, 3);
        let mut holes = sphere.clone();
        // Several holes, two of them touching at a vertex (a non-manifold boundary vertex).
        let drop = [0usize, 1, 2, 40, 41, 77, 200, 201, 202, 203, 500, 1000];
        holes.triangles =
            (0..sphere.triangles.len()).filter(|t| !drop.contains(t)).map(|t| sphere.triangles[t]).collect();
        let mut dome = sphere.clone();
        dome.triangles.retain(|t| t.iter().map(|&v| sphere.positions[v as usize].z).sum::<f32>() > 0.0);
        // Two fans sharing one vertex and a dangling triangle: chains that do not close.
        let fans = TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::Y, -Vec3::X, -Vec3::Y, Vec3::Z, Vec3::ONE],
            vec![[0, 1, 2], [0, 3, 4], [0, 5, 6], [0, 1, 2]],
        );
        for (name, mesh) in [("holes", &holes), ("dome", &dome), ("fans", &fans), ("closed", &sphere)] {
            let loops = mesh.boundary_loops();
            assert_eq!(loops, boundary_loops_reference(mesh), "{name}");
            assert_eq!(loops.is_empty(), name == "closed", "{name}");
        }
    }

    #[test]
    fn welding_merges_seams_and_capping_closes_holes() {
        // Two triangles of a square that share an edge but not vertex indices.
        let m = TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y],
            vec![[0, 1, 2], [3, 4, 5]],
        );
        let (w, remap) = m.welded();
        assert_eq!(w.num_vertices(), 4);
        assert_eq!(remap, vec![0, 1, 2, 1, 3, 2]);
        assert_eq!(w.boundary_loops().len(), 1);
        assert_eq!(w.boundary_loops()[0].len(), 4);

        // A cube with its top removed: one 4-vertex boundary loop; capping restores the volume.
        let mut open = TriMesh::cuboid(Vec3::ZERO, Vec3::ONE);
        open.triangles.drain(2..4);
        assert_eq!(open.boundary_loops().len(), 1);
        let capped = open.capped();
        assert!(capped.boundary_loops().is_empty());
        assert!((capped.signed_volume() - 1.0).abs() < 1e-6, "capped volume {}", capped.signed_volume());
    }
}
