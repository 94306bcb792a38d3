//! An exact, deterministic CPU rasterizer for synthetic ground truth.
//!
//! Meshes are given in camera space (OpenCV: +x right, +y down, +z forward, metres) and projected
//! with pinhole intrinsics, `u = fx·x/z + cx`, `v = fy·y/z + cy`. Coverage, labels and depth are
//! sampled only at pixel centres: pixel `(i, j)` belongs to a triangle when its centre
//! `(i + 0.5, j + 0.5)` lies inside, and a centre exactly on an edge goes to the triangle for which
//! that edge is a top or left edge (the top-left fill rule). Edge functions are evaluated in f64
//! from the edge's endpoints in a canonical order, so two triangles sharing an edge see the very
//! same number with opposite signs: across a shared edge no pixel is drawn twice or missed. The
//! depth of a pixel is the camera-space `z` of the surface point seen through its centre, exact for
//! planar triangles (1/z is interpolated linearly in screen space, then inverted); nearest wins,
//! and on equal depth the triangle drawn first stays. Triangles are not back-face culled.
//! Triangles crossing the near plane `z = near_m` are clipped against it (the intersection points
//! are computed from the in-front endpoint, so neighbours agree on them) and only the part in front
//! is drawn; triangles wholly behind it or with a non-finite corner are skipped. Everything runs
//! single-threaded in a fixed order: the same scene gives identical outputs every run.

use image::{Rgb, RgbImage};

use crate::camera::{CameraIntrinsics, pixel_centre};
use crate::geometry::TriMesh;
use crate::math::{DVec3, Rng, Vec3};
use crate::raster::{DepthMap, Mask};

/// The near plane used by [`RasterScene::new`], metres.
pub const DEFAULT_NEAR_M: f64 = 0.05;

/// Label of pixels where no mesh is visible.
pub const BACKGROUND_ID: u16 = 0;

/// Per-pixel sentinel of the coverage buffer: no triangle.
const NO_TRIANGLE: u32 = u32::MAX;

/// Albedo of a mesh's surface, RGB in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub enum VertexColours {
    /// One colour for the whole mesh.
    Uniform(Vec3),
    /// One colour per vertex, interpolated perspective-correctly across each triangle.
    PerVertex(Vec<Vec3>),
}

/// A labelled mesh in camera space.
#[derive(Clone, Debug, PartialEq)]
pub struct RasterMesh {
    /// Camera-space positions, metres; triangles must index valid vertices.
    pub mesh: TriMesh,
    pub colours: VertexColours,
    /// Label written to [`RasterOutput::id`]. Several meshes may share a label (their masks are then
    /// one); label [`BACKGROUND_ID`] makes an unlabelled occluder.
    pub id: u16,
}

impl RasterMesh {
    pub fn uniform(mesh: TriMesh, colour: Vec3, id: u16) -> Self {
        Self { mesh, colours: VertexColours::Uniform(colour), id }
    }

    /// # Panics
    /// When `colours` does not have one entry per vertex.
    pub fn per_vertex(mesh: TriMesh, colours: Vec<Vec3>, id: u16) -> Self {
        assert_eq!(colours.len(), mesh.positions.len(), "per-vertex colours need one entry per vertex");
        Self { mesh, colours: VertexColours::PerVertex(colours), id }
    }
}

/// What to rasterize: labelled camera-space meshes seen by a pinhole camera.
#[derive(Clone, Debug, PartialEq)]
pub struct RasterScene {
    pub camera: CameraIntrinsics,
    /// Near clipping plane, metres (positive).
    pub near_m: f64,
    /// Drawn in order; on equal depth the earlier mesh stays visible.
    pub meshes: Vec<RasterMesh>,
}

impl RasterScene {
    /// An empty scene with the [`DEFAULT_NEAR_M`] near plane.
    pub fn new(camera: CameraIntrinsics) -> Self {
        Self { camera, near_m: DEFAULT_NEAR_M, meshes: Vec::new() }
    }

    pub fn with_near(mut self, near_m: f64) -> Self {
        self.near_m = near_m;
        self
    }

    pub fn with_mesh(mut self, mesh: RasterMesh) -> Self {
        self.meshes.push(mesh);
        self
    }

    pub fn push(&mut self, mesh: RasterMesh) {
        self.meshes.push(mesh);
    }

    /// # Panics
    /// On a non-positive or non-finite near plane, non-finite or zero focal lengths, non-finite
    /// principal point, or per-vertex colours not matching their mesh.
    fn validate(&self) {
        let c = &self.camera;
        assert!(self.near_m.is_finite() && self.near_m > 0.0, "near plane must be positive: {}", self.near_m);
        assert!(
            c.fx.is_finite() && c.fy.is_finite() && c.fx != 0.0 && c.fy != 0.0,
            "focal lengths must be finite and non-zero: {} {}",
            c.fx,
            c.fy
        );
        assert!(c.cx.is_finite() && c.cy.is_finite(), "principal point must be finite: {} {}", c.cx, c.cy);
        for (k, m) in self.meshes.iter().enumerate() {
            if let VertexColours::PerVertex(colours) = &m.colours {
                assert_eq!(
                    colours.len(),
                    m.mesh.positions.len(),
                    "mesh {k}: per-vertex colours need one entry per vertex"
                );
            }
        }
    }
}

/// Per-pixel results, row-major from the top-left, `width × height` entries each.
#[derive(Clone, Debug, PartialEq)]
pub struct RasterOutput {
    pub width: u32,
    pub height: u32,
    /// Camera-space z of the visible surface, metres; 0 where nothing is visible.
    pub depth_m: Vec<f32>,
    /// Label of the visible mesh; [`BACKGROUND_ID`] where nothing is visible.
    pub id: Vec<u16>,
    /// Unit camera-space normal of the visible surface (interpolated vertex normals, turned to face
    /// the camera); zero where nothing is visible.
    pub normal: Vec<Vec3>,
    /// Interpolated albedo of the visible surface; zero where nothing is visible.
    pub albedo: Vec<Vec3>,
}

impl RasterOutput {
    /// Whether any surface is visible at pixel index `k` (row-major).
    pub fn is_covered(&self, k: usize) -> bool {
        self.depth_m[k] > 0.0
    }
}

/// Rasterizes every mesh of `scene`: visible label, depth, normal and albedo per pixel.
///
/// # Panics
/// On an invalid scene: non-positive near plane, zero or non-finite intrinsics, per-vertex colours
/// not matching their mesh, triangle indices out of range.
pub fn rasterize(scene: &RasterScene) -> RasterOutput {
    scene.validate();
    let coverage = cover(scene, |_| true, None);
    let cam = &scene.camera;
    let (width, height) = (cam.width, cam.height);
    let n = width as usize * height as usize;

    let mut first_triangle = Vec::with_capacity(scene.meshes.len());
    let mut total = 0u64;
    for m in &scene.meshes {
        first_triangle.push(total as u32);
        total += m.mesh.triangles.len() as u64;
    }
    let mut vertex_normals: Vec<Option<Vec<Vec3>>> = vec![None; scene.meshes.len()];

    let mut out = RasterOutput {
        width,
        height,
        depth_m: vec![0.0; n],
        id: vec![BACKGROUND_ID; n],
        normal: vec![Vec3::ZERO; n],
        albedo: vec![Vec3::ZERO; n],
    };
    for (k, &prim) in coverage.triangle.iter().enumerate() {
        if prim == NO_TRIANGLE {
            continue;
        }
        // The last mesh starting at or before `prim` holds it (empty meshes share a start).
        let m = first_triangle.partition_point(|&s| s <= prim) - 1;
        let rm = &scene.meshes[m];
        let tri = rm.mesh.triangles[(prim - first_triangle[m]) as usize];
        let z = coverage.depth[k];
        let (i, j) = ((k % width as usize) as u32, (k / width as usize) as u32);
        let p = cam.unproject(pixel_centre(i, j), z);
        let [a, b, c] = tri.map(|v| rm.mesh.positions[v as usize].as_dvec3());
        let face = (b - a).cross(c - a);
        let lambda = barycentric(a, b, c, face, p);

        let normals = vertex_normals[m].get_or_insert_with(|| rm.mesh.vertex_normals());
        let mut normal = (lambda[0] * normals[tri[0] as usize].as_dvec3()
            + lambda[1] * normals[tri[1] as usize].as_dvec3()
            + lambda[2] * normals[tri[2] as usize].as_dvec3())
        .normalize_or_zero();
        if normal == DVec3::ZERO {
            normal = face.normalize_or_zero();
        }
        // `p` points from the camera to the surface: the side seen has its normal against it.
        if face.dot(p) > 0.0 {
            normal = -normal;
        }
        let albedo = match &rm.colours {
            VertexColours::Uniform(c) => *c,
            VertexColours::PerVertex(cs) => {
                let [ca, cb, cc] = tri.map(|v| cs[v as usize].as_dvec3());
                (lambda[0] * ca + lambda[1] * cb + lambda[2] * cc).as_vec3()
            }
        };
        out.depth_m[k] = z as f32;
        out.id[k] = rm.id;
        out.normal[k] = normal.as_vec3();
        out.albedo[k] = albedo;
    }
    out
}

/// Pixels whose visible label is `id`: the visible mask, occlusion included. For
/// [`BACKGROUND_ID`] this is the background (plus unlabelled occluders).
pub fn mask_of(output: &RasterOutput, id: u16) -> Mask {
    Mask { width: output.width, height: output.height, data: output.id.iter().map(|&l| l == id).collect() }
}

/// Silhouette of the meshes labelled `id` drawn alone, ignoring every other mesh: the amodal mask.
///
/// # Panics
/// On an invalid scene, as [`rasterize`].
pub fn full_mask(scene: &RasterScene, id: u16) -> Mask {
    scene.validate();
    let coverage = cover(scene, |m| m.id == id, None);
    Mask {
        width: scene.camera.width,
        height: scene.camera.height,
        data: coverage.triangle.iter().map(|&t| t != NO_TRIANGLE).collect(),
    }
}

/// Pixels where the nearest surface belongs to a mesh labelled `id`: the same mask as
/// [`mask_of`]`(&`[`rasterize`]`(scene), id)` (for [`BACKGROUND_ID`], the background and the
/// unlabelled occluders), from the depth pass alone (no normals or albedo).
///
/// # Panics
/// On an invalid scene, as [`rasterize`].
///
/// Only the other meshes' triangles whose pixel box meets the labelled meshes' (all their
/// triangles in front of the near plane) are drawn: a pixel the labelled meshes cover sees the
/// same triangles in the same order, so the same one wins there; the others are not in the mask.
pub fn visible_mask(scene: &RasterScene, id: u16) -> Mask {
    scene.validate();
    let window = (id != BACKGROUND_ID).then(|| labelled_window(scene, id)).flatten();
    let coverage = cover(scene, |_| true, window.map(|w| (id, w)));
    // The global triangle numbers of each mesh labelled `id`, as ranges.
    let mut ranges = Vec::new();
    let mut first = 0u32;
    for m in &scene.meshes {
        let count = m.mesh.triangles.len() as u32;
        if m.id == id && count > 0 {
            ranges.push(first..first + count);
        }
        first += count;
    }
    let data = coverage
        .triangle
        .iter()
        .map(|&t| if t == NO_TRIANGLE { id == BACKGROUND_ID } else { ranges.iter().any(|r| r.contains(&t)) })
        .collect();
    Mask { width: scene.camera.width, height: scene.camera.height, data }
}

/// The depth buffer as a metric [`DepthMap`] (0 where nothing is visible).
pub fn depth_map(output: &RasterOutput) -> DepthMap {
    DepthMap { width: output.width, height: output.height, values_m: output.depth_m.clone() }
}

/// A backdrop that is not flat: a vertical gradient plus seeded low-frequency value noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Background {
    /// Colour of the top row, RGB in `[0, 1]`.
    pub top: Vec3,
    /// Colour of the bottom row.
    pub bottom: Vec3,
    /// Peak amplitude of the noise added to each channel.
    pub pattern_amplitude: f32,
    /// Noise cells across the image width (the coarse octave; a second one has twice as many).
    pub pattern_cells: u32,
    pub seed: u64,
}

impl Default for Background {
    fn default() -> Self {
        Self {
            top: Vec3::new(0.62, 0.66, 0.72),
            bottom: Vec3::new(0.40, 0.36, 0.32),
            pattern_amplitude: 0.08,
            pattern_cells: 5,
            seed: 0,
        }
    }
}

/// Lambert shading: `albedo · (ambient + key · max(0, n·l))` over a [`Background`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// Direction from the surface towards the key light, camera space (normalised on use).
    pub light_dir: Vec3,
    pub key: f32,
    pub ambient: f32,
    pub background: Background,
}

impl Default for Shading {
    /// A key light above, left of and behind the camera.
    fn default() -> Self {
        Self {
            light_dir: Vec3::new(-0.3, -0.5, -0.8),
            key: 0.65,
            ambient: 0.35,
            background: Background::default(),
        }
    }
}

/// Shades `output` into an 8-bit RGB image (values are written as they are, no gamma curve).
pub fn shade(output: &RasterOutput, shading: &Shading) -> RgbImage {
    let (w, h) = (output.width, output.height);
    let backdrop = background(w, h, &shading.background);
    let light = shading.light_dir.normalize_or_zero();
    let mut img = RgbImage::new(w, h);
    for (k, px) in img.pixels_mut().enumerate() {
        let c = if output.is_covered(k) {
            output.albedo[k] * (shading.ambient + shading.key * output.normal[k].dot(light).max(0.0))
        } else {
            backdrop[k]
        };
        *px = to_rgb8(c);
    }
    img
}

/// The background alone, one colour per pixel, row-major.
pub fn background(width: u32, height: u32, bg: &Background) -> Vec<Vec3> {
    let mut rng = Rng::new(bg.seed);
    let cells = bg.pattern_cells.max(1);
    let rows = ((f64::from(cells) * f64::from(height) / f64::from(width.max(1))).round() as u32).max(1);
    let norm = bg.pattern_amplitude / 1.5;
    let octaves = [
        (ValueNoise::new(cells, rows, &mut rng), norm * random_tint(&mut rng)),
        (ValueNoise::new(2 * cells, 2 * rows, &mut rng), 0.5 * norm * random_tint(&mut rng)),
    ];
    // Cell and smoothstep weight of every column, per octave.
    let columns: Vec<Vec<(usize, f32)>> = octaves
        .iter()
        .map(|(noise, _)| {
            (0..width).map(|i| cell_of((f64::from(i) + 0.5) / f64::from(width), noise.cells_x)).collect()
        })
        .collect();
    let mut along_row: Vec<Vec<f32>> = octaves.iter().map(|(noise, _)| vec![0.0; noise.stride()]).collect();
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for j in 0..height {
        let y = (f64::from(j) + 0.5) / f64::from(height);
        let base = bg.top.lerp(bg.bottom, y as f32);
        for ((noise, _), row) in octaves.iter().zip(&mut along_row) {
            noise.row_at(y, row);
        }
        for i in 0..width as usize {
            let mut c = base;
            for (((_, tint), row), cols) in octaves.iter().zip(&along_row).zip(&columns) {
                let (cx, sx) = cols[i];
                c += (row[cx] + sx * (row[cx + 1] - row[cx])) * *tint;
            }
            out.push(c);
        }
    }
    out
}

/// The grid cell holding `t` in `[0, 1]` of `cells` cells, and the smoothstep weight within it.
fn cell_of(t: f64, cells: u32) -> (usize, f32) {
    let g = t * f64::from(cells);
    let c = (g.floor().max(0.0) as u32).min(cells - 1);
    let f = (g - f64::from(c)) as f32;
    (c as usize, f * f * (3.0 - 2.0 * f))
}

fn random_tint(rng: &mut Rng) -> Vec3 {
    Vec3::new(rng.uniform(0.5, 1.0) as f32, rng.uniform(0.5, 1.0) as f32, rng.uniform(0.5, 1.0) as f32)
}

fn to_rgb8(c: Vec3) -> Rgb<u8> {
    let q = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    Rgb([q(c.x), q(c.y), q(c.z)])
}

/// Seeded values in `[-1, 1]` on a coarse grid, interpolated bilinearly with smoothstep weights.
struct ValueNoise {
    cells_x: u32,
    cells_y: u32,
    values: Vec<f32>,
}

impl ValueNoise {
    fn new(cells_x: u32, cells_y: u32, rng: &mut Rng) -> Self {
        let n = (cells_x as usize + 1) * (cells_y as usize + 1);
        Self { cells_x, cells_y, values: (0..n).map(|_| rng.uniform(-1.0, 1.0) as f32).collect() }
    }

    fn stride(&self) -> usize {
        self.cells_x as usize + 1
    }

    /// The grid values interpolated to height `y` in `[0, 1]`, one per grid column, into `row`.
    fn row_at(&self, y: f64, row: &mut [f32]) {
        let (cy, sy) = cell_of(y, self.cells_y);
        let stride = self.stride();
        let (upper, lower) = (&self.values[cy * stride..], &self.values[(cy + 1) * stride..]);
        for (k, r) in row.iter_mut().enumerate() {
            *r = upper[k] + sy * (lower[k] - upper[k]);
        }
    }
}

/// Barycentric coordinates of `p` (on the plane of `a b c`) with respect to `a`, `b`, `c`,
/// clamped to the triangle; `face` is `(b − a) × (c − a)`.
fn barycentric(a: DVec3, b: DVec3, c: DVec3, face: DVec3, p: DVec3) -> [f64; 3] {
    let nn = face.length_squared();
    if nn.is_nan() || nn <= 0.0 {
        return [1.0 / 3.0; 3];
    }
    let la = ((b - p).cross(c - p).dot(face) / nn).max(0.0);
    let lb = ((c - p).cross(a - p).dot(face) / nn).max(0.0);
    let lc = ((a - p).cross(b - p).dot(face) / nn).max(0.0);
    let sum = la + lb + lc;
    if sum > 0.0 { [la / sum, lb / sum, lc / sum] } else { [1.0 / 3.0; 3] }
}

/// The z-buffer pass: nearest camera z and the global index of the triangle seen at each pixel
/// (triangles numbered through all meshes in order).
struct Coverage {
    depth: Vec<f64>,
    triangle: Vec<u32>,
}

/// A projected vertex: pixel coordinates and camera z.
#[derive(Clone, Copy, Debug)]
struct Screen {
    u: f64,
    v: f64,
    z: f64,
}

fn project(cam: &CameraIntrinsics, p: DVec3) -> Screen {
    let q = cam.project_f64(p);
    Screen { u: q.x, v: q.y, z: p.z }
}

/// Pixel-centre index bounds `[i0, i1] × [j0, j1]` (unclamped) inside a triangle's screen box,
/// as [`raster_triangle`] computes them; `None` when not finite.
fn pixel_box(p: [Screen; 3]) -> Option<[f64; 4]> {
    let (min_u, max_u) = (p[0].u.min(p[1].u).min(p[2].u), p[0].u.max(p[1].u).max(p[2].u));
    let (min_v, max_v) = (p[0].v.min(p[1].v).min(p[2].v), p[0].v.max(p[1].v).max(p[2].v));
    let b = [(min_u - 0.5).ceil(), (max_u - 0.5).floor(), (min_v - 0.5).ceil(), (max_v - 0.5).floor()];
    (b.iter().all(|x| x.is_finite()) && p.iter().all(|q| q.u.is_finite() && q.v.is_finite())).then_some(b)
}

/// The union of the pixel boxes of every triangle of the meshes labelled `id`; `None` (no
/// window) when one of them is not wholly in front of the near plane or not finite.
fn labelled_window(scene: &RasterScene, id: u16) -> Option<[f64; 4]> {
    let mut window = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    for rm in scene.meshes.iter().filter(|m| m.id == id) {
        for tri in &rm.mesh.triangles {
            let p = tri.map(|v| rm.mesh.positions[v as usize].as_dvec3());
            if !p.iter().all(|q| q.is_finite() && q.z >= scene.near_m) {
                return None;
            }
            let b = pixel_box(p.map(|q| project(&scene.camera, q)))?;
            window = [window[0].min(b[0]), window[1].max(b[1]), window[2].min(b[2]), window[3].max(b[3])];
        }
    }
    Some(window)
}

/// The z-buffer pass over the meshes `include` accepts. With `window = Some((id, w))`, a
/// triangle of a mesh not labelled `id`, wholly in front of the near plane, whose pixel box
/// misses `w` is skipped (see [`visible_mask`]).
fn cover(
    scene: &RasterScene,
    include: impl Fn(&RasterMesh) -> bool,
    window: Option<(u16, [f64; 4])>,
) -> Coverage {
    let cam = &scene.camera;
    let near = scene.near_m;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut buf = Coverage { depth: vec![f64::INFINITY; w * h], triangle: vec![NO_TRIANGLE; w * h] };
    let mut first: u32 = 0;
    let mut camera_space: Vec<DVec3> = Vec::new();
    let mut screen: Vec<Screen> = Vec::new();
    for rm in &scene.meshes {
        let count = u32::try_from(rm.mesh.triangles.len())
            .ok()
            .filter(|&c| first.checked_add(c).is_some_and(|end| end < NO_TRIANGLE))
            .expect("a scene holds fewer than u32::MAX triangles");
        if include(rm) && w > 0 && h > 0 {
            camera_space.clear();
            camera_space.extend(rm.mesh.positions.iter().map(|p| p.as_dvec3()));
            screen.clear();
            screen.extend(camera_space.iter().map(|&p| project(cam, p)));
            for (t, tri) in rm.mesh.triangles.iter().enumerate() {
                let prim = first + t as u32;
                let idx = tri.map(|v| v as usize);
                let p = idx.map(|v| camera_space[v]);
                if !p.iter().all(|q| q.is_finite()) {
                    continue;
                }
                let front = p.map(|q| q.z >= near);
                match front.iter().filter(|&&f| f).count() {
                    0 => {}
                    3 => {
                        let s = idx.map(|v| screen[v]);
                        if let Some((id, [i0, i1, j0, j1])) = window
                            && rm.id != id
                            && pixel_box(s).is_some_and(|b| b[1] < i0 || b[0] > i1 || b[3] < j0 || b[2] > j1)
                        {
                            continue;
                        }
                        raster_triangle(s, prim, &mut buf, w, h)
                    }
                    _ => {
                        // Sutherland–Hodgman against z = near: 3 or 4 vertices in order, then a fan.
                        let mut poly = [Screen { u: 0.0, v: 0.0, z: 0.0 }; 4];
                        let mut len = 0;
                        for k in 0..3 {
                            let k1 = (k + 1) % 3;
                            if front[k] {
                                poly[len] = screen[idx[k]];
                                len += 1;
                            }
                            if front[k] != front[k1] {
                                let (inside, outside) = if front[k] { (p[k], p[k1]) } else { (p[k1], p[k]) };
                                let s = (near - inside.z) / (outside.z - inside.z);
                                let mut q = inside + s * (outside - inside);
                                q.z = near;
                                poly[len] = project(cam, q);
                                len += 1;
                            }
                        }
                        for k in 1..len - 1 {
                            raster_triangle([poly[0], poly[k], poly[k + 1]], prim, &mut buf, w, h);
                        }
                    }
                }
            }
        }
        first += count;
    }
    buf
}

/// One edge `a → b` of a counter-clockwise-on-screen (positive area) triangle.
///
/// The edge function is evaluated from the endpoints in lexicographic order and its sign then
/// flipped when needed, so the edge `b → a` of a neighbour gives exactly the negated value.
struct Edge {
    lo_u: f64,
    lo_v: f64,
    du: f64,
    dv: f64,
    sign: f64,
    /// A top edge (horizontal, interior below) or a left edge (interior to its right) owns the
    /// centres lying exactly on it.
    owns_ties: bool,
}

impl Edge {
    fn new(a: Screen, b: Screen) -> Self {
        let (lo, hi, sign) = if (a.u, a.v) <= (b.u, b.v) { (a, b, 1.0) } else { (b, a, -1.0) };
        // Exact: IEEE subtraction is antisymmetric, so this is the oriented direction a → b.
        let (du_ab, dv_ab) = (b.u - a.u, b.v - a.v);
        Self {
            lo_u: lo.u,
            lo_v: lo.v,
            du: hi.u - lo.u,
            dv: hi.v - lo.v,
            sign,
            owns_ties: dv_ab < 0.0 || (dv_ab == 0.0 && du_ab > 0.0),
        }
    }

    /// The part of the edge function that depends only on the row.
    fn row(&self, v: f64) -> f64 {
        self.du * (v - self.lo_v)
    }

    /// Twice the signed area of `(a, b, p)`, positive on the interior side.
    fn eval(&self, row: f64, u: f64) -> f64 {
        self.sign * (row - self.dv * (u - self.lo_u))
    }

    fn covers(&self, e: f64) -> bool {
        e > 0.0 || (e == 0.0 && self.owns_ties)
    }
}

fn raster_triangle(p: [Screen; 3], prim: u32, buf: &mut Coverage, w: usize, h: usize) {
    let e01 = Edge::new(p[0], p[1]);
    let area = e01.eval(e01.row(p[2].v), p[2].u);
    if !(area != 0.0 && area.is_finite()) {
        return;
    }
    let p = if area > 0.0 { p } else { [p[0], p[2], p[1]] };

    let (min_u, max_u) = (p[0].u.min(p[1].u).min(p[2].u), p[0].u.max(p[1].u).max(p[2].u));
    let (min_v, max_v) = (p[0].v.min(p[1].v).min(p[2].v), p[0].v.max(p[1].v).max(p[2].v));
    // Centres i + 0.5 within [min, max], clamped to the image.
    let i0 = (min_u - 0.5).ceil().max(0.0);
    let i1 = (max_u - 0.5).floor().min(w as f64 - 1.0);
    let j0 = (min_v - 0.5).ceil().max(0.0);
    let j1 = (max_v - 0.5).floor().min(h as f64 - 1.0);
    if !(i0 <= i1 && j0 <= j1) {
        return;
    }
    let (i0, i1, j0, j1) = (i0 as usize, i1 as usize, j0 as usize, j1 as usize);

    // Edge k runs from p[k] to p[k + 1]; its function is proportional to the barycentric
    // coordinate of the opposite vertex p[k + 2].
    let edges = [Edge::new(p[0], p[1]), Edge::new(p[1], p[2]), Edge::new(p[2], p[0])];
    let inv_z = [1.0 / p[2].z, 1.0 / p[0].z, 1.0 / p[1].z];
    for j in j0..=j1 {
        let v = j as f64 + 0.5;
        let rows = [edges[0].row(v), edges[1].row(v), edges[2].row(v)];
        let depth_row = &mut buf.depth[j * w..(j + 1) * w];
        let triangle_row = &mut buf.triangle[j * w..(j + 1) * w];
        for i in i0..=i1 {
            let u = i as f64 + 0.5;
            let e0 = edges[0].eval(rows[0], u);
            if !edges[0].covers(e0) {
                continue;
            }
            let e1 = edges[1].eval(rows[1], u);
            if !edges[1].covers(e1) {
                continue;
            }
            let e2 = edges[2].eval(rows[2], u);
            if !edges[2].covers(e2) {
                continue;
            }
            let z = (e0 + e1 + e2) / (e0 * inv_z[0] + e1 * inv_z[1] + e2 * inv_z[2]);
            if z < depth_row[i] {
                depth_row[i] = z;
                triangle_row[i] = prim;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Affine3A;

    fn camera(f: f64, cx: f64, cy: f64, width: u32, height: u32) -> CameraIntrinsics {
        CameraIntrinsics { fx: f, fy: f, cx, cy, width, height }
    }

    fn triangle(a: Vec3, b: Vec3, c: Vec3) -> TriMesh {
        TriMesh::new(vec![a, b, c], vec![[0, 1, 2]])
    }

    /// Two triangles `0 1 2` and `0 2 3` over the corners in order.
    fn quad(corners: [Vec3; 4]) -> TriMesh {
        TriMesh::new(corners.to_vec(), vec![[0, 1, 2], [0, 2, 3]])
    }

    const GREY: Vec3 = Vec3::splat(0.5);

    /// A camera with `f = 64` and the principal point at the image corner, so that a point at
    /// `z = 1` with dyadic `x, y` projects exactly to `(64 x, 64 y)`.
    fn pixel_camera(size: u32) -> CameraIntrinsics {
        camera(64.0, 0.0, 0.0, size, size)
    }

    fn at_pixel(u: f32, v: f32, z: f32) -> Vec3 {
        Vec3::new(u / 64.0 * z, v / 64.0 * z, z)
    }

    fn pixels(mask: &Mask) -> Vec<(u32, u32)> {
        let w = mask.width as usize;
        (0..mask.data.len()).filter(|&k| mask.data[k]).map(|k| ((k % w) as u32, (k / w) as u32)).collect()
    }

    /// Per-pixel count of the masks covering it.
    fn coverage_counts(masks: &[Mask]) -> Vec<u32> {
        let mut counts = vec![0u32; masks[0].data.len()];
        for m in masks {
            for (c, &b) in counts.iter_mut().zip(&m.data) {
                *c += u32::from(b);
            }
        }
        counts
    }

    #[test]
    fn right_triangle_covers_hand_counted_centres() {
        // Corners (0,0), (4,0), (0,4) in pixels. Centres (i+.5, j+.5) with i + j <= 2 are inside; the
        // four with i + j = 3 lie on the hypotenuse, a bottom-right edge, which does not own them.
        let tri = triangle(at_pixel(0.0, 0.0, 1.0), at_pixel(4.0, 0.0, 1.0), at_pixel(0.0, 4.0, 1.0));
        let scene = RasterScene::new(pixel_camera(8)).with_mesh(RasterMesh::uniform(tri, GREY, 1));
        let out = rasterize(&scene);
        let mut expected: Vec<(u32, u32)> =
            (0..3).flat_map(|j| (0..3 - j).map(move |i| (i, j))).collect::<Vec<_>>();
        expected.sort_by_key(|&(i, j)| (j, i));
        assert_eq!(pixels(&mask_of(&out, 1)), expected);
        assert_eq!(expected.len(), 6);
        assert!(out.depth_m.iter().zip(&out.id).all(|(&d, &l)| (l == 1) == (d == 1.0)));
    }

    #[test]
    fn shared_diagonal_covers_square_exactly_once() {
        let c = |u, v| at_pixel(u, v, 1.0);
        for flip_winding in [false, true] {
            let (lower, upper) = if flip_winding {
                (
                    triangle(c(0.0, 0.0), c(0.0, 4.0), c(4.0, 0.0)),
                    triangle(c(4.0, 0.0), c(0.0, 4.0), c(4.0, 4.0)),
                )
            } else {
                (
                    triangle(c(0.0, 0.0), c(4.0, 0.0), c(0.0, 4.0)),
                    triangle(c(4.0, 0.0), c(4.0, 4.0), c(0.0, 4.0)),
                )
            };
            let scene = RasterScene::new(pixel_camera(8))
                .with_mesh(RasterMesh::uniform(lower, GREY, 1))
                .with_mesh(RasterMesh::uniform(upper, GREY, 2));
            let (a, b) = (full_mask(&scene, 1), full_mask(&scene, 2));
            assert_eq!((a.count(), b.count()), (6, 10), "hypotenuse centres go to the upper-right triangle");
            let counts = coverage_counts(&[a, b]);
            for (k, &n) in counts.iter().enumerate() {
                let (i, j) = (k % 8, k / 8);
                assert_eq!(n, u32::from(i < 4 && j < 4), "pixel ({i}, {j})");
            }
            let out = rasterize(&scene);
            assert_eq!(mask_of(&out, 1).count() + mask_of(&out, 2).count(), 16);
        }
    }

    #[test]
    fn tessellated_square_covers_every_pixel_exactly_once() {
        // A 5×5 grid over the pixel square [2, 22]², interior vertices jittered: first onto half
        // pixels (vertices on centres and corners, edges through many centres), then off-grid with
        // random depths. Each triangle is its own mesh; half are wound the other way.
        let cells = 5usize;
        for exact_grid in [true, false] {
            let mut rng = Rng::new(if exact_grid { 11 } else { 12 });
            let mut verts = Vec::new();
            for gj in 0..=cells {
                for gi in 0..=cells {
                    let (mut u, mut v, mut z) = (2.0 + 4.0 * gi as f32, 2.0 + 4.0 * gj as f32, 1.0);
                    if gi > 0 && gi < cells && gj > 0 && gj < cells {
                        if exact_grid {
                            u += 0.5 * (rng.next_u64() % 3) as f32 - 0.5;
                            v += 0.5 * (rng.next_u64() % 3) as f32 - 0.5;
                        } else {
                            u += rng.uniform(-1.0, 1.0) as f32;
                            v += rng.uniform(-1.0, 1.0) as f32;
                            z = rng.uniform(0.5, 2.0) as f32;
                        }
                    }
                    verts.push(at_pixel(u, v, z));
                }
            }
            let vid = |gi: usize, gj: usize| verts[gj * (cells + 1) + gi];
            let mut scene = RasterScene::new(pixel_camera(24));
            let mut id = 0u16;
            for gj in 0..cells {
                for gi in 0..cells {
                    let [a, b, c, d] = [vid(gi, gj), vid(gi + 1, gj), vid(gi + 1, gj + 1), vid(gi, gj + 1)];
                    let tris =
                        if (gi + gj) % 2 == 0 { [[a, b, c], [a, c, d]] } else { [[a, b, d], [b, c, d]] };
                    for [p, q, r] in tris {
                        id += 1;
                        let t = if id.is_multiple_of(2) { triangle(p, q, r) } else { triangle(p, r, q) };
                        scene.push(RasterMesh::uniform(t, GREY, id));
                    }
                }
            }
            let masks: Vec<Mask> = (1..=id).map(|l| full_mask(&scene, l)).collect();
            let counts = coverage_counts(&masks);
            for (k, &n) in counts.iter().enumerate() {
                let (i, j) = (k % 24, k / 24);
                let inside = (2..22).contains(&i) && (2..22).contains(&j);
                assert_eq!(n, u32::from(inside), "pixel ({i}, {j}), exact grid {exact_grid}");
            }
            assert_eq!(counts.iter().sum::<u32>(), 400);
        }
    }

    #[test]
    fn tilted_plane_depth_and_colour_are_perspective_correct() {
        // The plane z = 2 + x/2 + y/4 (exact in f32 at the corners), colours affine in x and y.
        let plane_z = |x: f32, y: f32| 2.0 + 0.5 * x + 0.25 * y;
        let corners =
            [(-1.5, -1.5), (1.5, -1.5), (1.5, 1.5), (-1.5, 1.5)].map(|(x, y)| Vec3::new(x, y, plane_z(x, y)));
        let colours = corners.iter().map(|p| Vec3::new(0.5 + 0.25 * p.x, 0.5 + 0.25 * p.y, 0.3)).collect();
        let cam = camera(200.0, 32.0, 24.0, 64, 48);
        let scene = RasterScene::new(cam).with_mesh(RasterMesh::per_vertex(quad(corners), colours, 3));
        let out = rasterize(&scene);
        let facing = DVec3::new(0.5, 0.25, -1.0).normalize();
        for (k, &d) in out.depth_m.iter().enumerate() {
            let ray = cam.ray_through(pixel_centre(k as u32 % 64, k as u32 / 64));
            let (a, b) = (ray.x, ray.y);
            let z = 2.0 / (1.0 - 0.5 * a - 0.25 * b);
            assert_eq!(out.id[k], 3, "pixel {k} covered");
            assert!((f64::from(d) - z).abs() <= 1e-5 * z, "pixel {k}: depth {d}, plane {z}");
            let (x, y) = (a * z, b * z);
            let albedo = out.albedo[k].as_dvec3();
            assert!((albedo - DVec3::new(0.5 + 0.25 * x, 0.5 + 0.25 * y, 0.3)).length() < 1e-5, "pixel {k}");
            assert!(out.normal[k].as_dvec3().dot(facing) > 1.0 - 1e-6, "pixel {k}: {}", out.normal[k]);
        }
        let dm = depth_map(&out);
        assert_eq!(dm.valid_count(), 64 * 48);
        assert_eq!(dm.at(5, 7), Some(out.depth_m[7 * 64 + 5]));
    }

    #[test]
    fn sphere_silhouette_and_centre_depth_match_analytic() {
        let (f, z, r) = (500.0, 2.0f64, 0.25f64);
        let cam = camera(f, 160.0, 120.0, 320, 240);
        let sphere = TriMesh::icosphere(Vec3::new(0.0, 0.0, z as f32), r as f32, 4);
        let scene = RasterScene::new(cam).with_mesh(RasterMesh::uniform(sphere, GREY, 1));
        let out = rasterize(&scene);
        let r_px = f * r / (z * z - r * r).sqrt();
        let expected = std::f64::consts::PI * r_px * r_px;
        let count = mask_of(&out, 1).count() as f64;
        assert!((count - expected).abs() < 0.02 * expected, "silhouette {count} px, analytic {expected:.1}");
        assert_eq!(full_mask(&scene, 1).count() as f64, count);
        let centre = f64::from(out.depth_m[120 * 320 + 160]);
        assert!((centre - (z - r)).abs() < 1e-3, "centre depth {centre}");
        for (&d, &l) in out.depth_m.iter().zip(&out.id) {
            if l == 1 {
                assert!(f64::from(d) >= z - r - 1e-6 && f64::from(d) <= z, "depth {d}");
            }
        }
    }

    #[test]
    fn near_quad_occludes_far_quad_in_visible_mask_only() {
        let square = |h: f32, z: f32| {
            quad([Vec3::new(-h, -h, z), Vec3::new(h, -h, z), Vec3::new(h, h, z), Vec3::new(-h, h, z)])
        };
        let cam = camera(100.0, 32.0, 24.0, 64, 48);
        let far = RasterMesh::uniform(square(0.9, 3.0), GREY, 1);
        let near = RasterMesh::uniform(square(0.1, 1.0), GREY, 2);
        let a = RasterScene::new(cam).with_mesh(far.clone()).with_mesh(near.clone());
        let b = RasterScene::new(cam).with_mesh(near).with_mesh(far);
        let out = rasterize(&a);
        assert_eq!(out, rasterize(&b), "the z-buffer does not depend on the drawing order");

        let (visible_far, visible_near) = (mask_of(&out, 1), mask_of(&out, 2));
        let (full_far, full_near) = (full_mask(&a, 1), full_mask(&a, 2));
        assert_eq!(visible_near.count(), 20 * 20);
        assert_eq!(full_far.count(), 60 * 48);
        assert_eq!(visible_near, full_near, "nothing is in front of the near quad");
        assert_eq!(visible_far.overlap(&visible_near), 0);
        assert_eq!(
            full_far.overlap(&visible_near),
            visible_near.count(),
            "amodal mask includes the hidden part"
        );
        assert_eq!(visible_far.count() + visible_near.count(), full_far.count());
        // The depth pass alone gives the same visible masks, whatever the drawing order, and the
        // background as `mask_of` does.
        for scene in [&a, &b] {
            for id in [BACKGROUND_ID, 1, 2, 3] {
                assert_eq!(visible_mask(scene, id), mask_of(&out, id), "label {id}");
            }
        }
        assert_eq!(visible_mask(&a, BACKGROUND_ID).count(), 64 * 48 - 60 * 48);
        for k in 0..out.id.len() {
            let d = out.depth_m[k];
            match out.id[k] {
                1 => assert_eq!(d, 3.0),
                2 => assert_eq!(d, 1.0),
                _ => assert_eq!(d, 0.0),
            }
        }
    }

    /// The depth-pass-only visible mask, which skips the triangles whose pixel box misses the
    /// labelled meshes', equals the full raster's: random triangle soups of three labels
    /// (small, large, overlapping at equal depth, crossing the near plane, off screen).
    #[test]
    fn visible_mask_is_the_full_rasters_on_random_soups() {
        let cam = camera(80.0, 40.0, 30.0, 80, 60);
        let mut rng = Rng::new(17);
        for round in 0..12 {
            let mut scene = RasterScene::new(cam);
            for id in [1u16, 2, 3] {
                let mut mesh = TriMesh::default();
                // Label 3 is one small cluster: the window is then a small part of the image.
                let (centre, spread) = if id == 3 {
                    (Vec3::new(rng.uniform(-0.5, 0.5) as f32, rng.uniform(-0.4, 0.4) as f32, 2.0), 0.15)
                } else {
                    (Vec3::new(0.0, 0.0, 2.0), 1.6)
                };
                for _ in 0..40 {
                    let a = centre
                        + Vec3::new(
                            rng.uniform(-spread, spread) as f32,
                            rng.uniform(-spread, spread) as f32,
                            // Label 3 wholly in front of the near plane (it has a window), the
                            // others crossing it at times.
                            if id == 3 { rng.uniform(-0.5, 0.5) } else { rng.uniform(-1.9, 1.5) } as f32,
                        );
                    let size = if rng.next_f64() < 0.3 { 0.8 } else { 0.15 };
                    let mut corner = || {
                        a + Vec3::new(
                            rng.uniform(-size, size) as f32,
                            rng.uniform(-size, size) as f32,
                            rng.uniform(-0.2, 0.2) as f32,
                        )
                    };
                    let base = mesh.positions.len() as u32;
                    mesh.positions.extend([corner(), corner(), corner()]);
                    mesh.triangles.push([base, base + 1, base + 2]);
                }
                // A flat triangle at one depth, drawn again by the next label (equal-depth ties).
                if round % 2 == 0 {
                    let base = mesh.positions.len() as u32;
                    mesh.positions.extend([
                        Vec3::new(-0.3, -0.3, 1.5),
                        Vec3::new(0.3, -0.3, 1.5),
                        Vec3::new(0.0, 0.3, 1.5),
                    ]);
                    mesh.triangles.push([base, base + 1, base + 2]);
                }
                scene.push(RasterMesh::uniform(mesh, GREY, id));
            }
            let out = rasterize(&scene);
            for id in [BACKGROUND_ID, 1, 2, 3, 4] {
                assert_eq!(visible_mask(&scene, id), mask_of(&out, id), "round {round}, label {id}");
            }
            assert!(labelled_window(&scene, 3).is_some());
        }
    }

    /// Where the ray through the centre of pixel `(i, j)` meets the floor `y = floor_y`: `(x, z)`.
    fn floor_hit(cam: &CameraIntrinsics, i: usize, j: usize, floor_y: f64) -> Option<(f64, f64)> {
        let ray = cam.ray_through(pixel_centre(i as u32, j as u32));
        (ray.y > 0.0).then(|| {
            let z = floor_y / ray.y;
            (ray.x * z, z)
        })
    }

    #[test]
    fn triangle_crossing_near_plane_draws_only_front_part() {
        // A floor triangle at y = 0.1 reaching behind the camera; a wide field of view puts the
        // near-plane cut (z = 0.05, row 44) inside the image.
        let (near, floor_y) = (0.05, 0.1);
        let cam = camera(10.0, 32.0, 24.0, 64, 48);
        let (xa, za, xb, zb, xc, zc) = (-1.0, 2.0, 1.0, 2.0, 0.0, -2.0);
        let tri = triangle(
            Vec3::new(xa as f32, floor_y as f32, za as f32),
            Vec3::new(xb as f32, floor_y as f32, zb as f32),
            Vec3::new(xc as f32, floor_y as f32, zc as f32),
        );
        let behind = triangle(Vec3::new(0.0, 0.0, -1.0), Vec3::new(1.0, 0.0, -1.0), Vec3::new(0.0, 1.0, 0.0));
        let scene = RasterScene::new(cam)
            .with_near(near)
            .with_mesh(RasterMesh::uniform(tri, GREY, 1))
            .with_mesh(RasterMesh::uniform(behind, GREY, 2));
        let out = rasterize(&scene);
        assert_eq!(mask_of(&out, 2).count(), 0, "a triangle behind the camera draws nothing");

        // Signed distance of (x, z) inside the triangle (positive inside).
        let edge = |x0: f64, z0: f64, x1: f64, z1: f64, x: f64, z: f64| {
            ((x1 - x0) * (z - z0) - (z1 - z0) * (x - x0)) / (x1 - x0).hypot(z1 - z0)
        };
        let (mut covered, mut clipped_away) = (0, 0);
        for k in 0..out.id.len() {
            let (i, j) = (k % 64, k / 64);
            let drawn = out.id[k] == 1;
            let Some((x, z)) = floor_hit(&cam, i, j, floor_y) else {
                assert!(!drawn, "pixel ({i}, {j}) above the horizon");
                continue;
            };
            let orientation = edge(xa, za, xb, zb, xc, zc).signum();
            let inside = [edge(xa, za, xb, zb, x, z), edge(xb, zb, xc, zc, x, z), edge(xc, zc, xa, za, x, z)]
                .into_iter()
                .map(|e| orientation * e)
                .fold(f64::INFINITY, f64::min);
            if inside > 1e-6 && z > near * (1.0 + 1e-9) {
                assert!(drawn, "pixel ({i}, {j}) at z {z} is in front and inside");
                let d = f64::from(out.depth_m[k]);
                assert!((d - z).abs() < 1e-5 * z, "pixel ({i}, {j}): depth {d}, floor {z}");
                covered += 1;
            } else if inside < -1e-6 || z < near * (1.0 - 1e-9) {
                assert!(!drawn, "pixel ({i}, {j}) at z {z} is outside or behind the near plane");
                clipped_away += usize::from(inside > 1e-6);
            }
        }
        assert!(covered > 500, "{covered} pixels drawn");
        assert!(
            clipped_away >= 3 * 64,
            "{clipped_away} pixels of the triangle's plane lie behind the near plane"
        );
        assert!(out.depth_m.iter().all(|&d| d == 0.0 || f64::from(d) >= near * (1.0 - 1e-6)));
    }

    #[test]
    fn clipped_floor_grid_covers_each_pixel_once() {
        // An 8×8 floor grid at y = 0.1 over x in [-1, 1], z in [-1, 3], crossing the near plane and
        // z = 0; shared clipped edges must still cover every pixel exactly once.
        let (near, floor_y) = (0.05, 0.1);
        let cam = camera(10.0, 32.0, 24.0, 64, 48);
        let n = 8;
        let vertex = |gi: usize, gj: usize| {
            Vec3::new(-1.0 + 2.0 * gi as f32 / n as f32, floor_y as f32, -1.0 + 4.0 * gj as f32 / n as f32)
        };
        let mut scene = RasterScene::new(cam).with_near(near);
        let mut whole = TriMesh::default();
        let mut id = 0u16;
        for gj in 0..n {
            for gi in 0..n {
                let [a, b, c, d] =
                    [vertex(gi, gj), vertex(gi + 1, gj), vertex(gi + 1, gj + 1), vertex(gi, gj + 1)];
                for t in [triangle(a, b, c), triangle(a, c, d)] {
                    id += 1;
                    whole.append(&t);
                    scene.push(RasterMesh::uniform(t, GREY, id));
                }
            }
        }
        let masks: Vec<Mask> = (1..=id).map(|l| full_mask(&scene, l)).collect();
        let counts = coverage_counts(&masks);
        let single =
            rasterize(&RasterScene::new(cam).with_near(near).with_mesh(RasterMesh::uniform(whole, GREY, 1)));
        let mut covered = 0;
        for (k, &c) in counts.iter().enumerate() {
            let (i, j) = (k % 64, k / 64);
            assert!(c <= 1, "pixel ({i}, {j}) drawn {c} times");
            assert_eq!(single.id[k] == 1, c == 1, "pixel ({i}, {j})");
            if let Some((x, z)) = floor_hit(&cam, i, j, floor_y)
                && x.abs() < 1.0 - 1e-6
                && z > near * (1.0 + 1e-9)
                && z < 3.0 - 1e-6
            {
                assert_eq!(c, 1, "pixel ({i}, {j}) at ({x}, {z}) is a hole");
                covered += 1;
            }
        }
        assert!(covered > 500, "{covered}");
    }

    #[test]
    fn empty_scene_is_all_background() {
        let cam = camera(300.0, 80.0, 60.0, 160, 120);
        let out = rasterize(&RasterScene::new(cam));
        assert!(out.depth_m.iter().all(|&d| d == 0.0));
        assert!(out.id.iter().all(|&l| l == BACKGROUND_ID));
        assert_eq!(mask_of(&out, BACKGROUND_ID).count(), 160 * 120);
        assert_eq!(depth_map(&out).valid_count(), 0);
        assert_eq!(full_mask(&RasterScene::new(cam), 1).count(), 0);

        let shading = Shading::default();
        let img = shade(&out, &shading);
        let expected: Vec<u8> =
            background(160, 120, &shading.background).into_iter().flat_map(|c| to_rgb8(c).0).collect();
        assert_eq!(img.as_raw(), &expected);
        let mut distinct: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        distinct.sort_unstable();
        distinct.dedup();
        assert!(distinct.len() > 50, "background has only {} colours", distinct.len());
        // Along one row only the pattern varies: the background is not a pure gradient.
        assert_ne!(img.get_pixel(5, 60), img.get_pixel(150, 60));
        let other = Shading { background: Background { seed: 1, ..shading.background }, ..shading };
        assert_ne!(shade(&out, &other), img, "the pattern follows the seed");
    }

    #[test]
    fn shading_is_lambert_and_normals_face_camera() {
        let cam = camera(100.0, 16.0, 16.0, 32, 32);
        let c = [
            Vec3::new(-1.0, -1.0, 1.0),
            Vec3::new(1.0, -1.0, 1.0),
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(-1.0, 1.0, 1.0),
        ];
        let albedo = Vec3::new(0.8, 0.6, 0.4);
        // (b − a) × (c − a) of the first winding points to +z (away from the camera), the second to −z.
        for corners in [c, [c[0], c[3], c[2], c[1]]] {
            let scene = RasterScene::new(cam).with_mesh(RasterMesh::uniform(quad(corners), albedo, 1));
            let out = rasterize(&scene);
            assert!(out.normal.iter().all(|n| (*n - Vec3::NEG_Z).length() < 1e-6), "normals face the camera");
            let lit = Shading { light_dir: Vec3::NEG_Z, key: 0.7, ambient: 0.3, ..Shading::default() };
            assert!(shade(&out, &lit).pixels().all(|p| p.0 == [204, 153, 102]));
            let unlit = Shading { light_dir: Vec3::Z, ..lit };
            assert!(shade(&out, &unlit).pixels().all(|p| p.0 == [61, 46, 31]));
        }
    }

    fn test_scene() -> RasterScene {
        let cam = camera(250.0, 96.0, 64.0, 192, 128);
        let sphere = TriMesh::icosphere(Vec3::new(0.1, 0.0, 1.5), 0.3, 3);
        let mut rng = Rng::new(5);
        let colours = (0..sphere.positions.len())
            .map(|_| Vec3::new(rng.next_f64() as f32, rng.next_f64() as f32, rng.next_f64() as f32))
            .collect();
        let board = quad([
            Vec3::new(-1.0, -0.8, 2.0),
            Vec3::new(1.0, -0.8, 2.2),
            Vec3::new(1.0, 0.8, 2.4),
            Vec3::new(-1.0, 0.8, 2.2),
        ]);
        RasterScene::new(cam)
            .with_mesh(RasterMesh::per_vertex(sphere, colours, 7))
            .with_mesh(RasterMesh::uniform(board, Vec3::new(0.3, 0.5, 0.7), 9))
    }

    #[test]
    fn rasterize_is_deterministic() {
        let scene = test_scene();
        let (a, b) = (rasterize(&scene), rasterize(&scene.clone()));
        assert_eq!(a, b);
        assert!(mask_of(&a, 7).count() > 1000 && mask_of(&a, 9).count() > 1000);
        let shading = Shading::default();
        assert_eq!(shade(&a, &shading).as_raw(), shade(&b, &shading).as_raw());
        assert_eq!(full_mask(&scene, 9), full_mask(&scene, 9));
    }

    /// Timing of a body-sized scene: `cargo test --release --lib synth::raster -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, run in release"]
    fn timing_body_and_object_at_640x480() {
        let body = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 101, 130).transformed(
            &Affine3A::from_scale_rotation_translation(
                Vec3::new(0.3, 0.9, 0.2),
                crate::math::Quat::IDENTITY,
                Vec3::new(0.0, 0.1, 1.6),
            ),
        );
        let object = TriMesh::icosphere(Vec3::new(0.1, 0.0, 1.3), 0.08, 4);
        let (nb, no) = (body.num_triangles(), object.num_triangles());
        let scene = RasterScene::new(camera(600.0, 320.0, 240.0, 640, 480))
            .with_mesh(RasterMesh::uniform(body, Vec3::new(0.8, 0.6, 0.5), 1))
            .with_mesh(RasterMesh::uniform(object, Vec3::new(0.2, 0.4, 0.8), 2));
        let shading = Shading::default();
        let time = |f: &dyn Fn()| {
            f();
            let mut best = f64::INFINITY;
            for _ in 0..10 {
                let t = std::time::Instant::now();
                f();
                best = best.min(t.elapsed().as_secs_f64() * 1e3);
            }
            best
        };
        let raster_ms = time(&|| {
            std::hint::black_box(rasterize(&scene));
        });
        let out = rasterize(&scene);
        let shade_ms = time(&|| {
            std::hint::black_box(shade(&out, &shading));
        });
        let mask_ms = time(&|| {
            std::hint::black_box(full_mask(&scene, 2));
        });
        println!(
            "{nb} + {no} triangles, 640×480, {} + {} px: rasterize {raster_ms:.2} ms, shade {shade_ms:.2} ms, \
             full_mask {mask_ms:.2} ms (best of 10)",
            mask_of(&out, 1).count(),
            mask_of(&out, 2).count()
        );
    }
}
