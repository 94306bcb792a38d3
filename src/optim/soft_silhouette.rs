//! A soft silhouette and soft contour of a triangle mesh in a mask-centred crop camera, with the
//! backward pass to the camera-space vertices.
//!
//! # Crop camera
//! The refinement runs in a square crop centred on the target mask box `[x0, x1] × [y0, y1]`
//! (full-image pixels, edges of the outermost mask pixels), resized to `N × N`:
//! side `a = margin · max(x1 − x0, y1 − y0)`, origin `o = (bx − a/2, by − a/2)` with
//! `(bx, by)` the box centre, and scale `k = N / a`. A full-image point `u` lands at
//! `u' = k (u − o)`, so the crop intrinsics are `fx' = k fx`, `fy' = k fy`, `cx' = k (cx − ox)`,
//! `cy' = k (cy − oy)`, and projection stays `u' = fx' x/z + cx'`, `v' = fy' y/z + cy'` (OpenCV
//! camera, pixel `(i, j)` centred at `(i + ½, j + ½)`).
//!
//! # Soft silhouette
//! For each pixel centre `p` and projected triangle `f`, `d_f(p)` is the 2D distance from `p` to
//! the triangle's boundary, `δ_f = +1` inside and `−1` outside, and (SoftRas)
//! `D_f(p) = sigmoid(δ_f d_f(p)² / σ)`, `Ŝ(p) = 1 − Π_f (1 − D_f(p))`.
//! `σ` is in squared pixels; the default `σ = 0.5 px²` makes `D` fall from 0.5 on the edge to
//! 0.12 one pixel outside (0.88 one pixel inside): an edge blur of about one pixel at 384².
//! Every face counts, front or back (the silhouette of a closed mesh is the union of its projected
//! triangles), so nothing is culled.
//!
//! Locality: `D_f` is cut off where it drops below `τ = 10⁻⁴`, i.e. beyond the distance
//! `r_c = √(σ ln((1 − τ)/τ))` (2.15 px at the default `σ`), and symmetrically saturates to 1 deeper
//! than `r_c` inside. To keep the rendering continuous at both cut-offs the aggregated value is the
//! rescaled and clamped `D̃_f = clamp((D_f − τ)/(1 − 2τ), 0, 1)`, which differs from `D_f` by at most
//! `τ`. Each face therefore only touches the pixels of its row spans dilated by `r_c`, and a pixel
//! deep inside any face is exactly 1 with zero gradient.
//!
//! # Soft contour
//! The soft analogue of the target's contour pixels (mask pixels with a 4-neighbour outside):
//! `C_m(p) = H(p) · max_{q ∈ N₄(p)} (1 − H(q))`, with `H = h(Ŝ)` a sharpened silhouette, `h` the
//! smoothstep rising from 0 at `Ŝ = 0.1` to 1 at `Ŝ = 0.9` ([`CONTOUR_WINDOW`]) and neighbours
//! outside the crop counting as `H = 0`. For a hard silhouette this is exactly the inner-boundary
//! indicator; it is continuous, and differentiable except where the minimising neighbour changes
//! (the argmin carries the gradient). The window matters: where two front faces share an edge each
//! gives `D = ½` on it, so `Ŝ` dips along interior edges (to ≥ 0.94 on a closed mesh, whose back
//! faces cover the dip); `4Ŝ(1 − Ŝ)` would light those seams up over the whole interior, while
//! `h` maps them to exactly 1 and the interior carries no contour at all.
//!
//! # Backward
//! With `P(p) = Π_f (1 − D̃_f(p))` kept from the forward pass, `∂Ŝ/∂D̃_f = P / (1 − D̃_f)` (never
//! divided where a factor is clamped: there the derivative is zero). `∂d_f²/∂a = −2 (p − c)(1 − t)`
//! and `∂d_f²/∂b = −2 (p − c) t` for the closest point `c = a + t (b − a)` on the nearest edge `ab`
//! (envelope theorem; `t` is clamped to `[0, 1]` outside, unclamped inside where `d_f` is the
//! distance to the edge's line), then through the pinhole projection to camera space. Vertices at
//! or behind the near plane are not projected: faces using them are skipped and they get zero
//! gradient.

use glam::{DVec2, DVec3};

use crate::io::manifest::CameraIntrinsics;
use crate::raster::Mask;

/// Cut-off of a face's soft coverage: pixels where `D_f < τ` are not touched.
pub const CUTOFF: f64 = 1e-4;

/// Default `σ` of [`SoftRasterParams`], squared pixels.
pub const DEFAULT_SIGMA_PX2: f64 = 0.5;

/// Default near plane of [`SoftRasterParams`], metres.
pub const DEFAULT_NEAR_M: f64 = 0.01;

/// The window `[lo, hi]` of `Ŝ` over which the contour's sharpened silhouette `H` rises from 0 to 1.
pub const CONTOUR_WINDOW: (f64, f64) = (0.1, 0.9);

/// An axis-aligned box in continuous pixel coordinates (`x0 ≤ x1`, `y0 ≤ y1`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelBox {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
}

impl PixelBox {
    /// The box around every set pixel of `mask`, from the left/top edge of the first pixel to the
    /// right/bottom edge of the last; `None` for an empty mask.
    pub fn of_mask(mask: &Mask) -> Option<Self> {
        let w = mask.width as usize;
        if w == 0 || mask.data.len() != w * mask.height as usize {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for (k, _) in mask.data.iter().enumerate().filter(|&(_, &b)| b) {
            let (i, j) = (k % w, k / w);
            x0 = x0.min(i);
            y0 = y0.min(j);
            x1 = x1.max(i + 1);
            y1 = y1.max(j + 1);
        }
        (x0 != usize::MAX).then_some(Self { x0: x0 as f64, y0: y0 as f64, x1: x1 as f64, y1: y1 as f64 })
    }

    pub fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> f64 {
        self.y1 - self.y0
    }

    pub fn center(&self) -> DVec2 {
        DVec2::new(0.5 * (self.x0 + self.x1), 0.5 * (self.y0 + self.y1))
    }

    pub fn diagonal(&self) -> f64 {
        self.width().hypot(self.height())
    }
}

/// Pinhole intrinsics of a crop (see the module docs), in the crop's own pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl CropCamera {
    /// The square `size × size` crop centred on `target_box` with side
    /// `margin · max(box width, box height)` full-image pixels. `None` when the intrinsics or the
    /// box are not finite, the box is empty, `margin` is not positive or `size` is 0.
    pub fn around_box(full: &CameraIntrinsics, target_box: &PixelBox, margin: f64, size: u32) -> Option<Self> {
        let finite = [full.fx, full.fy, full.cx, full.cy, target_box.x0, target_box.x1, target_box.y0]
            .iter()
            .chain([&target_box.y1, &margin])
            .all(|v| v.is_finite());
        let side = margin * target_box.width().max(target_box.height());
        if !finite || size == 0 || !(margin > 0.0) || !(side > 0.0) || full.fx == 0.0 || full.fy == 0.0 {
            return None;
        }
        let k = f64::from(size) / side;
        let c = target_box.center();
        let (ox, oy) = (c.x - 0.5 * side, c.y - 0.5 * side);
        Some(Self {
            fx: k * full.fx,
            fy: k * full.fy,
            cx: k * (full.cx - ox),
            cy: k * (full.cy - oy),
            width: size,
            height: size,
        })
    }

    /// The crop as plain intrinsics (e.g. for the exact rasterizer).
    pub fn intrinsics(&self) -> CameraIntrinsics {
        CameraIntrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width: self.width, height: self.height }
    }

    /// Pixel position of a camera-space point (no check of `z`).
    pub fn project(&self, p: DVec3) -> DVec2 {
        DVec2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy)
    }

    /// Number of pixels.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Where the crop point `p` lies in the image of `full`, the intrinsics this crop was made from.
    pub fn to_full(&self, full: &CameraIntrinsics, p: DVec2) -> DVec2 {
        DVec2::new((p.x - self.cx) * full.fx / self.fx + full.cx, (p.y - self.cy) * full.fy / self.fy + full.cy)
    }
}

/// `mask` (an image of `full`) seen by the crop: per crop pixel the mean of bilinear samples of the
/// 0/1 mask on an `m × m` grid over the pixel's footprint, `m = ⌈footprint width⌉` full pixels (1
/// when the crop magnifies). Values in `[0, 1]`, row-major, 0 outside the image. An empty vector
/// when `mask` does not have `full`'s size.
pub fn resample_mask(mask: &Mask, full: &CameraIntrinsics, crop: &CropCamera) -> Vec<f64> {
    let (w, h) = (mask.width as usize, mask.height as usize);
    if (mask.width, mask.height) != (full.width, full.height) || mask.data.len() != w * h {
        return Vec::new();
    }
    let at = |i: isize, j: isize| -> f64 {
        if i < 0 || j < 0 || i >= w as isize || j >= h as isize {
            0.0
        } else if mask.data[j as usize * w + i as usize] {
            1.0
        } else {
            0.0
        }
    };
    // Bilinear between pixel centres: the value at (x, y) of pixel centres (i + ½, j + ½).
    let bilinear = |x: f64, y: f64| -> f64 {
        let (xs, ys) = (x - 0.5, y - 0.5);
        let (fx, fy) = (xs.floor(), ys.floor());
        let (ax, ay) = (xs - fx, ys - fy);
        let (i, j) = (fx as isize, fy as isize);
        (1.0 - ay) * ((1.0 - ax) * at(i, j) + ax * at(i + 1, j))
            + ay * ((1.0 - ax) * at(i, j + 1) + ax * at(i + 1, j + 1))
    };
    let footprint = DVec2::new(full.fx / crop.fx, full.fy / crop.fy).abs();
    let m = footprint.x.max(footprint.y).ceil().clamp(1.0, 64.0) as usize;
    let inv_m = 1.0 / m as f64;
    let mut out = Vec::with_capacity(crop.num_pixels());
    for j in 0..crop.height {
        for i in 0..crop.width {
            let mut acc = 0.0;
            for b in 0..m {
                for a in 0..m {
                    let p = DVec2::new(
                        f64::from(i) + (a as f64 + 0.5) * inv_m,
                        f64::from(j) + (b as f64 + 0.5) * inv_m,
                    );
                    let q = crop.to_full(full, p);
                    acc += bilinear(q.x, q.y);
                }
            }
            out.push(acc * inv_m * inv_m);
        }
    }
    out
}

/// Settings of the soft rasterizer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftRasterParams {
    /// `σ` of `D_f = sigmoid(±d²/σ)`, squared pixels.
    pub sigma_px2: f64,
    /// Vertices with `z` at or below this (metres) are not projected.
    pub near_m: f64,
}

impl Default for SoftRasterParams {
    fn default() -> Self {
        Self { sigma_px2: DEFAULT_SIGMA_PX2, near_m: DEFAULT_NEAR_M }
    }
}

/// Why a soft rendering could not be made.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SoftRasterError {
    #[error("face {face} refers to vertex {index}, but there are {num_vertices} vertices")]
    IndexOutOfRange { face: usize, index: u32, num_vertices: usize },
    #[error("σ must be positive and finite, got {0}")]
    BadSigma(f64),
    #[error("the near plane must be positive and finite, got {0}")]
    BadNear(f64),
    #[error("the crop camera is not usable (zero or non-finite intrinsics, or no pixels)")]
    BadCamera,
    #[error("gradient buffers have {got} entries, expected {expected}")]
    BufferSize { got: usize, expected: usize },
}

/// One projected face, ready for the pixel loops (edge `k` runs from corner `k` to `k + 1`).
#[derive(Clone, Copy, Debug)]
struct FaceSetup {
    v: [u32; 3],
    /// Corner `k` and edge vector `e_k = p[k + 1] − p[k]`.
    ax: [f64; 3],
    ay: [f64; 3],
    ex: [f64; 3],
    ey: [f64; 3],
    /// `1 / |e_k|²`, 0 for a zero-length edge.
    il2: [f64; 3],
    /// Inward unit normal and offset: `n_k · q + c_k` is the signed distance of `q` to the line of
    /// edge `k`, positive inside. A face without interior (zero area or a zero-length edge) gets
    /// `n = 0, c = −1`: every point is outside it and only its segments count.
    nx: [f64; 3],
    ny: [f64; 3],
    nc: [f64; 3],
    /// Inclusive pixel row range and the dilated x extent.
    j0: i32,
    j1: i32,
    x_lo: f64,
    x_hi: f64,
}

/// A face's quantities that are constant along one pixel row `y`.
#[derive(Clone, Copy)]
struct RowSetup {
    ax: [f64; 3],
    ex: [f64; 3],
    ey: [f64; 3],
    il2: [f64; 3],
    /// `y − a_y` and `(y − a_y) e_y` per edge.
    wy: [f64; 3],
    dot_y: [f64; 3],
    nx: [f64; 3],
    /// `n_y y + c` per edge.
    e_row: [f64; 3],
}

impl RowSetup {
    #[inline(always)]
    fn new(f: &FaceSetup, y: f64) -> Self {
        let wy = [y - f.ay[0], y - f.ay[1], y - f.ay[2]];
        Self {
            ax: f.ax,
            ex: f.ex,
            ey: f.ey,
            il2: f.il2,
            wy,
            dot_y: [wy[0] * f.ey[0], wy[1] * f.ey[1], wy[2] * f.ey[2]],
            nx: f.nx,
            e_row: [f.ny[0] * y + f.nc[0], f.ny[1] * y + f.nc[1], f.ny[2] * y + f.nc[2]],
        }
    }

    /// At pixel centre `(x, y)`: `u = ±d²/σ` (clamped to the band just beyond the cut-offs), the
    /// nearest edge `k` (as 0, 1, 2 in an f64), the closest point's parameter `t` on it and
    /// `q − c`. Branch-free so that the pixel loops vectorise.
    #[inline(always)]
    fn eval(&self, x: f64, inv_sigma: f64, u_max: f64) -> (f64, f64, f64, f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0, 0.0, 0.0);
        let mut inside = f64::INFINITY;
        for k in 0..3 {
            let wx = x - self.ax[k];
            let t = ((wx * self.ex[k] + self.dot_y[k]) * self.il2[k]).clamp(0.0, 1.0);
            let rx = wx - t * self.ex[k];
            let ry = self.wy[k] - t * self.ey[k];
            let d2 = rx * rx + ry * ry;
            let closer = d2 < best.0;
            best = if closer { (d2, k as f64, t, rx, ry) } else { best };
            inside = inside.min(self.nx[k] * x + self.e_row[k]);
        }
        let u = if inside > 0.0 { best.0 * inv_sigma } else { -best.0 * inv_sigma };
        (u.clamp(-u_max, u_max), best.1, best.2, best.3, best.4)
    }
}

/// The soft rasterizer with its buffers (reused from one rendering to the next).
#[derive(Clone, Debug)]
pub struct SoftRasterizer {
    camera: CropCamera,
    params: SoftRasterParams,
    r_c: f64,
    inv_sigma: f64,
    /// `|u|` is clamped here, a little beyond the cut-off value `ln((1 − τ)/τ)`.
    u_max: f64,
    /// `P(p) = Π_f (1 − D̃_f(p))`.
    transmittance: Vec<f64>,
    silhouette: Vec<f64>,
    contour: Vec<f64>,
    /// `H(Ŝ)` and `H'(Ŝ)` per pixel.
    sharp: Vec<(f64, f64)>,
    /// The 4-neighbour of each pixel with the smallest `H` (the contour's argmax), `u32::MAX` for a
    /// neighbour outside the crop (`H = 0` there, a constant).
    contour_arg: Vec<u32>,
    /// Per-pixel `∂L/∂Ŝ` including the contour's chain rule (scratch of the backward pass).
    d_total: Vec<f64>,
    vertices: Vec<DVec3>,
    screen: Vec<DVec2>,
    valid: Vec<bool>,
    faces: Vec<FaceSetup>,
    /// Per-pixel gradient weights of one row (scratch of the backward pass).
    row_scratch: Vec<[f64; 6]>,
}

impl SoftRasterizer {
    pub fn new(camera: CropCamera, params: SoftRasterParams) -> Result<Self, SoftRasterError> {
        if !(params.sigma_px2.is_finite() && params.sigma_px2 > 0.0) {
            return Err(SoftRasterError::BadSigma(params.sigma_px2));
        }
        if !(params.near_m.is_finite() && params.near_m > 0.0) {
            return Err(SoftRasterError::BadNear(params.near_m));
        }
        let cam_ok = [camera.fx, camera.fy, camera.cx, camera.cy].iter().all(|v| v.is_finite())
            && camera.fx != 0.0
            && camera.fy != 0.0
            && camera.num_pixels() > 0
            && camera.width <= i32::MAX as u32
            && camera.height <= i32::MAX as u32;
        if !cam_ok {
            return Err(SoftRasterError::BadCamera);
        }
        let n = camera.num_pixels();
        let u_c = ((1.0 - CUTOFF) / CUTOFF).ln();
        Ok(Self {
            camera,
            params,
            r_c: (params.sigma_px2 * u_c).sqrt(),
            inv_sigma: 1.0 / params.sigma_px2,
            u_max: u_c + 1.0,
            transmittance: vec![1.0; n],
            silhouette: vec![0.0; n],
            contour: vec![0.0; n],
            sharp: vec![(0.0, 0.0); n],
            contour_arg: vec![u32::MAX; n],
            d_total: vec![0.0; n],
            vertices: Vec::new(),
            screen: Vec::new(),
            valid: Vec::new(),
            faces: Vec::new(),
            row_scratch: Vec::new(),
        })
    }

    pub fn camera(&self) -> &CropCamera {
        &self.camera
    }

    pub fn params(&self) -> &SoftRasterParams {
        &self.params
    }

    /// The cut-off distance `r_c` in pixels.
    pub fn cutoff_distance(&self) -> f64 {
        self.r_c
    }

    /// `Ŝ` of the last rendering, row-major.
    pub fn silhouette(&self) -> &[f64] {
        &self.silhouette
    }

    /// `C_m` of the last rendering, row-major.
    pub fn contour(&self) -> &[f64] {
        &self.contour
    }

    /// Pixel positions of the last rendering's vertices; meaningful where [`Self::is_projected`].
    pub fn screen_positions(&self) -> &[DVec2] {
        &self.screen
    }

    /// Whether vertex `v` of the last rendering was in front of the near plane (and finite).
    pub fn is_projected(&self, v: usize) -> bool {
        self.valid.get(v).copied().unwrap_or(false)
    }

    /// Number of faces the last rendering drew (all corners projected, footprint in the crop).
    pub fn num_drawn_faces(&self) -> usize {
        self.faces.len()
    }

    /// Renders `Ŝ` and `C_m` of the camera-space mesh `(vertices, triangles)`.
    pub fn render(&mut self, vertices: &[DVec3], triangles: &[[u32; 3]]) -> Result<(), SoftRasterError> {
        let nv = vertices.len();
        for (face, tri) in triangles.iter().enumerate() {
            if let Some(&index) = tri.iter().find(|&&i| i as usize >= nv) {
                return Err(SoftRasterError::IndexOutOfRange { face, index, num_vertices: nv });
            }
        }
        self.vertices.clear();
        self.vertices.extend_from_slice(vertices);
        self.screen.clear();
        self.valid.clear();
        for &p in vertices {
            let ok = p.is_finite() && p.z > self.params.near_m;
            self.valid.push(ok);
            self.screen.push(if ok { self.camera.project(p) } else { DVec2::ZERO });
        }
        self.faces.clear();
        for tri in triangles {
            if let Some(f) = self.setup_face(*tri) {
                self.faces.push(f);
            }
        }

        self.transmittance.fill(1.0);
        let w = self.camera.width as usize;
        let (inv_sigma, u_max) = (self.inv_sigma, self.u_max);
        for f in &self.faces {
            for j in f.j0..=f.j1 {
                let y = f64::from(j) + 0.5;
                let Some((i0, i1)) = row_span(f, y, self.r_c, self.camera.width) else { continue };
                let rs = RowSetup::new(f, y);
                let x0 = f64::from(i0) + 0.5;
                let start = j as usize * w + i0 as usize;
                let row = &mut self.transmittance[start..=start + (i1 - i0) as usize];
                for (n, p) in (0i32..).zip(row.iter_mut()) {
                    let (u, ..) = rs.eval(x0 + f64::from(n), inv_sigma, u_max);
                    *p *= one_minus_dtilde(u).0;
                }
            }
        }
        for ((s, h), &p) in self.silhouette.iter_mut().zip(&mut self.sharp).zip(&self.transmittance) {
            *s = 1.0 - p;
            *h = sharpen(*s);
        }
        self.inner_boundary();
        Ok(())
    }

    /// Accumulates into `grad_screen` (one entry per vertex, pixels) the gradient of a loss `L`
    /// with respect to the projected vertex positions, given `∂L/∂Ŝ` and `∂L/∂C_m` per pixel of
    /// the last rendering.
    pub fn backward_screen(
        &mut self,
        d_silhouette: &[f64],
        d_contour: &[f64],
        grad_screen: &mut [DVec2],
    ) -> Result<(), SoftRasterError> {
        let n = self.camera.num_pixels();
        for len in [d_silhouette.len(), d_contour.len()] {
            if len != n {
                return Err(SoftRasterError::BufferSize { got: len, expected: n });
            }
        }
        if grad_screen.len() != self.vertices.len() {
            return Err(SoftRasterError::BufferSize { got: grad_screen.len(), expected: self.vertices.len() });
        }
        // C(p) = H(p) (1 − H(q*)) with q* the argmax neighbour.
        self.d_total.copy_from_slice(d_silhouette);
        for (k, &dc) in d_contour.iter().enumerate() {
            if dc == 0.0 {
                continue;
            }
            let (h, dh) = self.sharp[k];
            let q = self.contour_arg[k];
            let (hq, dhq) = if q == u32::MAX { (0.0, 0.0) } else { self.sharp[q as usize] };
            self.d_total[k] += dc * dh * (1.0 - hq);
            if q != u32::MAX {
                self.d_total[q as usize] -= dc * h * dhq;
            }
        }
        // From here on `d_total` holds g(p) P(p): the factor every face's term shares.
        for (g, &p) in self.d_total.iter_mut().zip(&self.transmittance) {
            *g *= p;
        }
        let w = self.camera.width as usize;
        let (inv_sigma, u_max) = (self.inv_sigma, self.u_max);
        // −2/(1 − 2τ) · 1/σ: the constant part of ∂(1 − D̃)/∂(d²) up to the sign δ.
        let scale = -2.0 * inv_sigma / (1.0 - 2.0 * CUTOFF);
        let mut scratch = std::mem::take(&mut self.row_scratch);
        for f in &self.faces {
            let mut g = [0.0f64; 6];
            for j in f.j0..=f.j1 {
                let y = f64::from(j) + 0.5;
                let Some((i0, i1)) = row_span(f, y, self.r_c, self.camera.width) else { continue };
                let rs = RowSetup::new(f, y);
                let x0 = f64::from(i0) + 0.5;
                let start = j as usize * w + i0 as usize;
                let gp = &self.d_total[start..=start + (i1 - i0) as usize];
                scratch.clear();
                scratch.resize(gp.len(), [0.0; 6]);
                for ((n, &gpv), out) in (0i32..).zip(gp).zip(scratch.iter_mut()) {
                    let (u, k, t, rx, ry) = rs.eval(x0 + f64::from(n), inv_sigma, u_max);
                    let (fac, om) = one_minus_dtilde(u);
                    // ∂Ŝ/∂(d²) = P/(1 − D̃) · D(1 − D)/(1 − 2τ) · δ/σ, zero where D̃ is clamped.
                    let live = fac > 0.0 && fac < 1.0;
                    let sign = if u > 0.0 { 1.0 } else { -1.0 };
                    let coef = if live { gpv / fac * om * (1.0 - om) * scale * sign } else { 0.0 };
                    // ∂d²/∂a = −2 (q − c)(1 − t) and ∂d²/∂b = −2 (q − c) t for edge k = (a, b).
                    let (wa, wb) = (coef * (1.0 - t), coef * t);
                    let w0 = if k == 0.0 { wa } else if k == 2.0 { wb } else { 0.0 };
                    let w1 = if k == 1.0 { wa } else if k == 0.0 { wb } else { 0.0 };
                    let w2 = if k == 2.0 { wa } else if k == 1.0 { wb } else { 0.0 };
                    *out = [w0 * rx, w0 * ry, w1 * rx, w1 * ry, w2 * rx, w2 * ry];
                }
                for s in &scratch {
                    for c in 0..6 {
                        g[c] += s[c];
                    }
                }
            }
            for c in 0..3 {
                grad_screen[f.v[c] as usize] += DVec2::new(g[2 * c], g[2 * c + 1]);
            }
        }
        self.row_scratch = scratch;
        Ok(())
    }

    /// Chains screen-space vertex gradients through the projection: adds `Jᵀ g` to
    /// `grad_vertices` for every projected vertex (others get nothing).
    pub fn screen_to_camera(
        &self,
        grad_screen: &[DVec2],
        grad_vertices: &mut [DVec3],
    ) -> Result<(), SoftRasterError> {
        let nv = self.vertices.len();
        for len in [grad_screen.len(), grad_vertices.len()] {
            if len != nv {
                return Err(SoftRasterError::BufferSize { got: len, expected: nv });
            }
        }
        for v in 0..nv {
            if !self.valid[v] {
                continue;
            }
            let p = self.vertices[v];
            let g = grad_screen[v];
            let iz = 1.0 / p.z;
            let (gu, gv) = (g.x * self.camera.fx * iz, g.y * self.camera.fy * iz);
            grad_vertices[v] += DVec3::new(gu, gv, -(gu * p.x + gv * p.y) * iz);
        }
        Ok(())
    }

    /// [`Self::backward_screen`] then [`Self::screen_to_camera`]: adds `∂L/∂(vertex)` to
    /// `grad_vertices`.
    pub fn backward(
        &mut self,
        d_silhouette: &[f64],
        d_contour: &[f64],
        grad_vertices: &mut [DVec3],
    ) -> Result<(), SoftRasterError> {
        let mut gs = vec![DVec2::ZERO; self.vertices.len()];
        self.backward_screen(d_silhouette, d_contour, &mut gs)?;
        self.screen_to_camera(&gs, grad_vertices)
    }

    fn setup_face(&self, v: [u32; 3]) -> Option<FaceSetup> {
        if v.iter().any(|&i| !self.valid[i as usize]) {
            return None;
        }
        let p = v.map(|i| self.screen[i as usize]);
        let r = self.r_c;
        let x_lo = p[0].x.min(p[1].x).min(p[2].x) - r;
        let x_hi = p[0].x.max(p[1].x).max(p[2].x) + r;
        let y_lo = p[0].y.min(p[1].y).min(p[2].y) - r;
        let y_hi = p[0].y.max(p[1].y).max(p[2].y) + r;
        let (w, h) = (f64::from(self.camera.width), f64::from(self.camera.height));
        if !(x_hi > 0.0 && y_hi > 0.0 && x_lo < w && y_lo < h) {
            return None;
        }
        // Pixel rows whose centre j + ½ lies in [y_lo, y_hi].
        let j0 = (y_lo - 0.5).ceil().max(0.0) as i32;
        let j1 = (y_hi - 0.5).floor().min(h - 1.0) as i32;
        if j1 < j0 {
            return None;
        }
        let area2 = (p[1] - p[0]).perp_dot(p[2] - p[0]);
        let mut f = FaceSetup {
            v,
            ax: [0.0; 3],
            ay: [0.0; 3],
            ex: [0.0; 3],
            ey: [0.0; 3],
            il2: [0.0; 3],
            nx: [0.0; 3],
            ny: [0.0; 3],
            nc: [-1.0; 3],
            j0,
            j1,
            x_lo,
            x_hi,
        };
        let mut degenerate = !(area2.abs() > 1e-12);
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            let e = b - a;
            let l2 = e.length_squared();
            (f.ax[k], f.ay[k], f.ex[k], f.ey[k]) = (a.x, a.y, e.x, e.y);
            if l2 > 1e-24 {
                f.il2[k] = 1.0 / l2;
                // The left normal of a → b points inside when the corners turn positively.
                let n = DVec2::new(-e.y, e.x) / l2.sqrt() * area2.signum();
                (f.nx[k], f.ny[k], f.nc[k]) = (n.x, n.y, -n.dot(a));
            } else {
                degenerate = true;
            }
        }
        if degenerate {
            (f.nx, f.ny, f.nc) = ([0.0; 3], [0.0; 3], [-1.0; 3]);
        }
        Some(f)
    }

    /// `C_m(p) = H(p) · max over the 4-neighbours q of (1 − H(q))`, a neighbour outside the crop
    /// counting as `H = 0`; the first neighbour (left, right, up, down) wins ties.
    fn inner_boundary(&mut self) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        for j in 0..h {
            for i in 0..w {
                let k = j * w + i;
                let hp = self.sharp[k].0;
                if hp == 0.0 {
                    self.contour[k] = 0.0;
                    self.contour_arg[k] = u32::MAX;
                    continue;
                }
                let (mut best, mut arg) = (f64::INFINITY, u32::MAX);
                if i == 0 || j == 0 || i + 1 == w || j + 1 == h {
                    best = 0.0;
                }
                let neighbours =
                    [(i > 0, k.wrapping_sub(1)), (i + 1 < w, k + 1), (j > 0, k.wrapping_sub(w)), (j + 1 < h, k + w)];
                for (ok, q) in neighbours {
                    if ok && self.sharp[q].0 < best {
                        best = self.sharp[q].0;
                        arg = q as u32;
                    }
                }
                self.contour[k] = hp * (1.0 - best);
                self.contour_arg[k] = arg;
            }
        }
    }
}

/// The inclusive pixel columns of row centre `y` that may lie within `r_c` of face `f`: the row
/// clipped by the three edge half-planes moved out by `r_c` (a superset of the triangle dilated
/// by `r_c`) and by the dilated bounding box.
fn row_span(f: &FaceSetup, y: f64, r_c: f64, width: u32) -> Option<(i32, i32)> {
    let (mut lo, mut hi) = (f.x_lo, f.x_hi);
    // n_x x + (n_y y + c) ≥ −r_c, with a little slack for rounding; a face without interior has
    // n = 0 and c = −1 and is clipped by its box only.
    let slack = r_c + 1e-9;
    for k in 0..3 {
        let nx = f.nx[k];
        let rhs = -slack - f.ny[k] * y - f.nc[k];
        if nx > 1e-12 {
            lo = lo.max(rhs / nx);
        } else if nx < -1e-12 {
            hi = hi.min(rhs / nx);
        } else if rhs > 0.0 && f.nc[k] != -1.0 {
            return None;
        }
    }
    let i0 = (lo - 0.5).ceil().max(0.0);
    let i1 = (hi - 0.5).floor().min(f64::from(width) - 1.0);
    (i1 >= i0).then_some((i0 as i32, i1 as i32))
}

/// `(H, H')` at `Ŝ = s`: the smoothstep `3y² − 2y³` of `y = (s − lo)/(hi − lo)` clamped to `[0, 1]`.
#[inline]
pub fn sharpen(s: f64) -> (f64, f64) {
    let (lo, hi) = CONTOUR_WINDOW;
    let y = (s - lo) / (hi - lo);
    if y <= 0.0 {
        (0.0, 0.0)
    } else if y >= 1.0 {
        (1.0, 0.0)
    } else {
        (y * y * (3.0 - 2.0 * y), 6.0 * y * (1.0 - y) / (hi - lo))
    }
}

/// `(1 − D̃, 1 − D)` for `u = ±d²/σ`: `1 − D = sigmoid(−u) = 1/(1 + eᵘ)` and
/// `1 − D̃ = clamp((1 − D − τ)/(1 − 2τ), 0, 1)`.
#[inline(always)]
fn one_minus_dtilde(u: f64) -> (f64, f64) {
    let one_minus_d = 1.0 / (1.0 + exp_small(u));
    (((one_minus_d - CUTOFF) / (1.0 - 2.0 * CUTOFF)).clamp(0.0, 1.0), one_minus_d)
}

/// `eᵘ` for `|u| ≤ 700`, branch-free (so that it vectorises): `u = k ln 2 + r` with `k` the
/// nearest integer to `u / ln 2` and `|r| ≤ ln 2 / 2`, `eʳ` by its Taylor polynomial of degree 11
/// (relative error below 10⁻¹⁴), `2ᵏ` assembled in the exponent bits.
#[inline(always)]
fn exp_small(u: f64) -> f64 {
    // Adding 1.5·2⁵² rounds to an integer and leaves it in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    const LN2_HI: f64 = 6.931_471_803_691_238_164_9e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
    let shifted = u * std::f64::consts::LOG2_E + ROUND;
    let k = shifted - ROUND;
    let r = (u - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 39_916_800.0;
    for c in [3_628_800.0, 362_880.0, 40_320.0, 5_040.0, 720.0, 120.0, 24.0, 6.0, 2.0, 1.0, 1.0] {
        p = p * r + 1.0 / c;
    }
    let bits = shifted.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(1023) << 52;
    p * f64::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::TriMesh;
    use crate::math::Vec3;
    use crate::synth::raster::{RasterMesh, RasterScene, full_mask};

    fn camera(size: u32, f: f64) -> CropCamera {
        let c = f64::from(size) / 2.0;
        CropCamera { fx: f, fy: f, cx: c, cy: c, width: size, height: size }
    }

    fn dverts(mesh: &TriMesh) -> Vec<DVec3> {
        mesh.positions.iter().map(|p| p.as_dvec3()).collect()
    }

    #[test]
    fn crop_camera_maps_the_box_onto_the_centred_square() {
        let full = CameraIntrinsics { fx: 600.0, fy: 610.0, cx: 320.0, cy: 240.0, width: 640, height: 480 };
        let b = PixelBox { x0: 100.0, y0: 200.0, x1: 180.0, y1: 240.0 };
        let crop = CropCamera::around_box(&full, &b, 1.25, 384).unwrap();
        // Side 100 px centred on (140, 220): the box corners land at 384·(0.1, 0.3) and 384·(0.9, 0.7).
        let p = DVec3::new(0.1, -0.05, 0.8);
        let uf = DVec2::new(full.fx * p.x / p.z + full.cx, full.fy * p.y / p.z + full.cy);
        let uc = crop.project(p);
        let k = 384.0 / 100.0;
        assert!((uc - (uf - DVec2::new(90.0, 170.0)) * k).length() < 1e-9);
        assert!((crop.to_full(&full, uc) - uf).length() < 1e-9);
        assert!(CropCamera::around_box(&full, &b, 0.0, 384).is_none());
        assert!(CropCamera::around_box(&full, &PixelBox { x1: 100.0, y1: 200.0, ..b }, 1.2, 384).is_none());
    }

    #[test]
    fn resampled_mask_matches_the_box() {
        let full = CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 32.0, cy: 24.0, width: 64, height: 48 };
        let mut mask = Mask::empty(64, 48);
        for j in 10..30 {
            for i in 20..36 {
                mask.data[j * 64 + i] = true;
            }
        }
        let b = PixelBox::of_mask(&mask).unwrap();
        assert_eq!(b, PixelBox { x0: 20.0, y0: 10.0, x1: 36.0, y1: 30.0 });
        for size in [48, 16] {
            let crop = CropCamera::around_box(&full, &b, 1.0, size).unwrap();
            let s = resample_mask(&mask, &full, &crop);
            let area: f64 = s.iter().sum();
            let k = f64::from(size) / 20.0;
            let expect = 16.0 * 20.0 * k * k;
            assert!((area - expect).abs() < 0.06 * expect, "size {size}: area {area} vs {expect}");
            assert!(s.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }

    #[test]
    fn sphere_silhouette_area_is_pi_r_squared() {
        let size = 384;
        let cam = camera(size, 1000.0);
        let (r, z) = (0.05, 0.35);
        let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, z), r, 4);
        let mut ras = SoftRasterizer::new(cam, SoftRasterParams::default()).unwrap();
        ras.render(&dverts(&mesh), &mesh.triangles).unwrap();
        let hard = ras.silhouette().iter().filter(|&&s| s > 0.5).count() as f64;
        let soft: f64 = ras.silhouette().iter().sum();
        // The silhouette of a sphere seen on axis is a circle of radius f r / √(z² − r²).
        let r_px = cam.fx * f64::from(r) / (f64::from(z * z - r * r)).sqrt();
        let expect = std::f64::consts::PI * r_px * r_px;
        assert!((hard - expect).abs() < 0.02 * expect, "hard area {hard} vs {expect}");
        assert!((soft - expect).abs() < 0.02 * expect, "soft area {soft} vs {expect}");
        assert!(ras.silhouette().iter().all(|s| s.is_finite() && (0.0..=1.0).contains(s)));
        // The contour lives on the outline: its mass is about the perimeter, and the interior
        // (seams between faces) carries next to none of it.
        let (w, c) = (size as usize, f64::from(size) / 2.0);
        let mut interior = 0.0;
        let mut total = 0.0;
        for (k, &v) in ras.contour().iter().enumerate() {
            let (x, y) = ((k % w) as f64 + 0.5 - c, (k / w) as f64 + 0.5 - c);
            total += v;
            if x.hypot(y) < r_px - 3.0 {
                interior += v;
            }
        }
        let perimeter = std::f64::consts::TAU * r_px;
        assert!(total > 0.5 * perimeter && total < 2.0 * perimeter, "contour mass {total}, perimeter {perimeter}");
        assert!(interior == 0.0, "interior contour mass {interior} of {total}");
    }

    #[test]
    fn small_sigma_gives_the_exact_hard_rasterisation() {
        let size = 64;
        let cam = camera(size, 120.0);
        let mesh = TriMesh::cuboid(Vec3::new(-0.05, -0.04, -0.03), Vec3::new(0.06, 0.05, 0.04));
        let rot = glam::Affine3A::from_rotation_translation(
            glam::Quat::from_scaled_axis(Vec3::new(0.4, -0.7, 0.3)),
            Vec3::new(0.01, -0.02, 0.5),
        );
        let mesh = mesh.transformed(&rot);
        let params = SoftRasterParams { sigma_px2: 1e-8, ..Default::default() };
        let mut ras = SoftRasterizer::new(cam, params).unwrap();
        ras.render(&dverts(&mesh), &mesh.triangles).unwrap();
        let scene = RasterScene::new(cam.intrinsics()).with_near(0.01).with_mesh(RasterMesh::uniform(
            mesh.clone(),
            Vec3::ONE,
            1,
        ));
        let hard = full_mask(&scene, 1);
        assert!(hard.count() > 500);
        let differ = hard.data.iter().zip(ras.silhouette()).filter(|&(&h, &s)| h != (s > 0.5)).count();
        assert_eq!(differ, 0, "soft (σ → 0) and exact rasterisations differ in {differ} pixels");
        // And away from edges the values are exactly 0 or 1.
        let fuzzy = ras.silhouette().iter().filter(|&&s| s > 1e-9 && s < 1.0 - 1e-9).count();
        assert!(fuzzy < 8, "{fuzzy} pixels neither 0 nor 1");
    }

    #[test]
    fn vertex_gradients_match_finite_differences() {
        let size = 40;
        let cam = camera(size, 90.0);
        let mesh = TriMesh::icosphere(Vec3::ZERO, 0.06, 1);
        let rot = glam::Quat::from_scaled_axis(Vec3::new(0.3, 0.2, -0.4));
        let verts: Vec<DVec3> =
            mesh.positions.iter().map(|&p| (rot * p).as_dvec3() + DVec3::new(0.01, 0.005, 0.3)).collect();
        let params = SoftRasterParams { sigma_px2: 1.5, ..Default::default() };
        let mut ras = SoftRasterizer::new(cam, params).unwrap();
        // L = Σ w_S Ŝ + Σ w_C C with fixed pseudo-random weights.
        let n = cam.num_pixels();
        let ws: Vec<f64> = (0..n).map(|k| ((k * 7919) % 101) as f64 / 101.0 - 0.3).collect();
        let wc: Vec<f64> = (0..n).map(|k| ((k * 104_729) % 97) as f64 / 97.0 - 0.5).collect();
        let loss = |ras: &mut SoftRasterizer, v: &[DVec3]| -> f64 {
            ras.render(v, &mesh.triangles).unwrap();
            ras.silhouette().iter().zip(&ws).map(|(a, b)| a * b).sum::<f64>()
                + ras.contour().iter().zip(&wc).map(|(a, b)| a * b).sum::<f64>()
        };
        loss(&mut ras, &verts);
        let mut grad = vec![DVec3::ZERO; verts.len()];
        ras.backward(&ws, &wc, &mut grad).unwrap();
        let h = 1e-7;
        let mut worst: f64 = 0.0;
        let scale = grad.iter().map(|g| g.abs().max_element()).fold(0.0, f64::max);
        for v in 0..verts.len() {
            for c in 0..3 {
                let mut vp = verts.clone();
                vp[v][c] += h;
                let lp = loss(&mut ras, &vp);
                vp[v][c] -= 2.0 * h;
                let lm = loss(&mut ras, &vp);
                let fd = (lp - lm) / (2.0 * h);
                worst = worst.max((fd - grad[v][c]).abs() / scale);
            }
        }
        assert!(scale > 0.0);
        assert!(worst < 1e-4, "worst error relative to the largest component {worst:e}");
    }

    #[test]
    fn vertices_behind_the_camera_are_skipped_without_nan() {
        let cam = camera(32, 50.0);
        let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.0), 0.3, 1);
        let verts = dverts(&mesh);
        let mut ras = SoftRasterizer::new(cam, SoftRasterParams::default()).unwrap();
        ras.render(&verts, &mesh.triangles).unwrap();
        assert!(ras.silhouette().iter().all(|s| s.is_finite()));
        let ones = vec![1.0; cam.num_pixels()];
        let mut grad = vec![DVec3::ZERO; verts.len()];
        ras.backward(&ones, &ones, &mut grad).unwrap();
        assert!(grad.iter().all(|g| g.is_finite()));
        let bad = [[0, 1, 99]];
        assert!(matches!(ras.render(&verts, &bad), Err(SoftRasterError::IndexOutOfRange { face: 0, index: 99, .. })));
        // Zero-area projection: a triangle seen edge-on.
        let edge_on = [DVec3::new(0.0, 0.0, 1.0), DVec3::new(0.0, 0.0, 2.0), DVec3::new(0.1, 0.0, 1.0)];
        ras.render(&edge_on, &[[0, 1, 2]]).unwrap();
        let mut grad = vec![DVec3::ZERO; 3];
        ras.backward(&ones, &ones, &mut grad).unwrap();
        assert!(ras.silhouette().iter().all(|s| s.is_finite()) && grad.iter().all(|g| g.is_finite()));
    }

    /// Render plus backward of a 5120-face icosphere filling a 384² crop; run with
    /// `cargo test --release --lib soft_render_timing -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, run in release"]
    fn soft_render_timing() {
        let cam = camera(384, 1000.0);
        let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.35), 0.05, 4);
        let verts = dverts(&mesh);
        let mut ras = SoftRasterizer::new(cam, SoftRasterParams::default()).unwrap();
        let ds: Vec<f64> = (0..cam.num_pixels()).map(|k| (k % 7) as f64 - 3.0).collect();
        let mut grad = vec![DVec3::ZERO; verts.len()];
        let n = 100;
        let (mut t_fwd, mut t_bwd) = (0.0, 0.0);
        for _ in 0..n {
            let t0 = std::time::Instant::now();
            ras.render(&verts, &mesh.triangles).unwrap();
            let t1 = std::time::Instant::now();
            ras.backward(&ds, &ds, &mut grad).unwrap();
            t_fwd += (t1 - t0).as_secs_f64();
            t_bwd += t1.elapsed().as_secs_f64();
        }
        eprintln!("render {:.3} ms, backward {:.3} ms", 1e3 * t_fwd / n as f64, 1e3 * t_bwd / n as f64);
    }
}
