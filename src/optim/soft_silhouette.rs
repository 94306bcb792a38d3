//! A soft silhouette and soft contour of a triangle mesh in a mask-centred crop camera, with the
//! backward pass to the camera-space vertices.
//!
//! # Crop camera
//! The camera, the target box and the resampled target mask are in [`super::crop`]; the
//! rasterizer works in the crop's own pixels.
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
//! `τ`. Each face only touches, row by row, the pixels between its three edge lines moved out by
//! `r_c` (a superset of the triangle dilated by `r_c`, inside its dilated bounding box). One
//! exponential-free scanline pass per face sets `P = 0` at pixels deeper than `r_c` inside it
//! (the pixel kernels skip chunks of such pixels; exactly: there the factor is 0 anyway) and
//! marks the pixel centres it covers. Then the same is done over the union's interior (pixels
//! whose whole window of `⌈r_c⌉ + 2` pixels all round is covered by pixel centres inside faces),
//! which also removes the small dips of `Ŝ` along interior seams, and faces lying wholly in it
//! are skipped; see `SoftRasterizer::saturate_union`. Only the soft band along the outline is
//! computed face by face, and every per-pixel pass runs inside the rectangle the drawn faces
//! reach ([`PixelRect`]), outside which nothing changes from one rendering to the next.
//!
//! The face loops of a rendering and of its backward pass split the faces over two threads once
//! there are [`PARALLEL_MIN_FACES`] of them (the factors of `P` commute; each thread keeps its own
//! copy of `P` or of the vertex gradients, merged after), so results do not depend on timing.
//!
//! Kernels (in `soft_silhouette/kernel.rs`): the per-pixel work (squared distance to the nearest of
//! the three segments, `D̃`, and in the backward pass the gradient sums) is branch-free over chunks
//! of pixels so that it vectorises, in `f64` or `f32` ([`Real`]); everything else is `f64`. The
//! exponential is a short polynomial with exponent-bit scaling, accurate to 10⁻¹⁴ in `f64`.
//!
//! # Soft contour
//! The soft analogue of the target's contour pixels (mask pixels with a 4-neighbour outside):
//! `C_m(p) = H(p) · max_{q ∈ N₄(p)} (1 − H(q))`, with `H = h(Ŝ)` a sharpened silhouette, `h` the
//! smoothstep rising from 0 at `Ŝ = 0.6` to 1 at `Ŝ = 0.9` ([`CONTOUR_WINDOW`]) and neighbours
//! outside the crop counting as `H = 0`. For a hard silhouette this is exactly the inner-boundary
//! indicator; it is continuous, and differentiable except where the minimising neighbour changes
//! (the argmin carries the gradient). The window is chosen for two reasons. Where two front faces
//! share an edge each gives `D = ½` on it, so `Ŝ` dips along interior edges near the outline (to
//! ≥ 0.94 on a closed mesh, whose back faces cover the dip; deeper inside the union is saturated): `4Ŝ(1 − Ŝ)` would light those seams up over the whole
//! interior, while `h` maps them to exactly 1. And on the outline itself at least two faces meet
//! (a front and a back one), so there `Ŝ ≈ 1 − ¼ = 0.75` rather than ½; a window centred near 0.75
//! puts `C_m`'s inner boundary on the pixels inside the true outline, like the target's `C_a`.
//!
//! # Backward
//! With `P(p) = Π_f (1 − D̃_f(p))` kept from the forward pass, `∂Ŝ/∂(1 − D̃_f) = −P / (1 − D̃_f)`
//! (never divided where a factor is clamped: there the derivative is zero). For the closest point
//! `c = a + t (b − a)` on the nearest edge `ab` (`t ∈ [0, 1]`), `∂d_f²/∂a = −2 (p − c)(1 − t)` and
//! `∂d_f²/∂b = −2 (p − c) t` (envelope theorem), with `p − c = e n + σ_t t̂` split along the edge's
//! inward normal `n` and direction `t̂`; per face the kernels sum `c (e (1 − t), e t, σ_t (1 − t),
//! σ_t t)` per edge, which the face's `n`, `t̂` turn into corner gradients. Then through the
//! pinhole projection to camera space. Vertices at or behind the near plane are not projected:
//! faces using them are skipped and they get zero gradient.

use glam::{DVec2, DVec3};

mod kernel;
#[cfg(test)]
mod tests;

pub use super::crop::{CropCamera, PixelBox, resample_mask};
pub use kernel::Real;
use kernel::{
    CHUNK, FaceSetup, KernelConsts, backward_face, ceil_i32, depth_interval, floor_i32, forward_face,
};

/// Cut-off of a face's soft coverage: pixels where `D_f < τ` are not touched.
pub const CUTOFF: f64 = 1e-4;

/// With at least this many faces to draw, the face loops of a rendering and of its backward pass
/// run on two threads (half of the faces each); below it a thread costs more than it saves.
pub const PARALLEL_MIN_FACES: usize = 256;

/// Default `σ` of [`SoftRasterParams`], squared pixels.
pub const DEFAULT_SIGMA_PX2: f64 = 0.5;

/// Default near plane of [`SoftRasterParams`], metres.
pub const DEFAULT_NEAR_M: f64 = 0.01;

/// The window `[lo, hi]` of `Ŝ` over which the contour's sharpened silhouette `H` rises from 0 to 1.
pub const CONTOUR_WINDOW: (f64, f64) = (0.6, 0.9);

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

/// The soft rasterizer with its buffers (reused from one rendering to the next), its pixel
/// kernels in `T` (see [`Real`]).
#[derive(Clone, Debug)]
pub struct SoftRasterizer<T: Real = f64> {
    camera: CropCamera,
    params: SoftRasterParams,
    r_c: f64,
    inv_sigma: f64,
    /// `|u|` is clamped here, a little beyond the cut-off value `ln((1 − τ)/τ)`.
    u_max: f64,
    /// `P(p) = Π_f (1 − D̃_f(p))`.
    transmittance: Vec<T>,
    /// The second thread's share of `P` (see [`PARALLEL_MIN_FACES`]).
    transmittance_b: Vec<T>,
    silhouette: Vec<f64>,
    contour: Vec<f64>,
    /// `H(Ŝ)` and `H'(Ŝ)` per pixel.
    sharp: Vec<(f64, f64)>,
    /// The 4-neighbour of each pixel with the smallest `H` (the contour's argmax), `u32::MAX` for a
    /// neighbour outside the crop (`H = 0` there, a constant).
    contour_arg: Vec<u32>,
    /// Per-pixel `∂L/∂Ŝ` including the contour's chain rule (scratch of the backward pass).
    d_total: Vec<f64>,
    /// `∂L/∂Ŝ · P` per pixel in the kernel type.
    d_kernel: Vec<T>,
    vertices: Vec<DVec3>,
    screen: Vec<DVec2>,
    valid: Vec<bool>,
    faces: Vec<FaceSetup>,
    /// Hard coverage of pixel centres by the union of faces, then the union's eroded interior
    /// (scratch of [`Self::saturate_union`]).
    covered: Vec<u8>,
    deep: Vec<u8>,
    /// Summed-area table of pixels outside the eroded interior, over [`Self::rect`] with a
    /// leading zero row and column.
    shallow_sum: Vec<u32>,
    /// The pixels the last rendering may have changed (see [`PixelRect`]); every buffer holds its
    /// untouched value (`P = 1`, `Ŝ = 0`, `C_m = 0`, …) outside it.
    rect: Option<PixelRect>,
}

/// An inclusive rectangle of pixels, columns `i0..=i1` and rows `j0..=j1`.
///
/// Every per-pixel pass of a rendering and of its backward pass is confined to the rectangle that
/// holds the dilated footprints of the drawn faces (with a margin for the kernels' chunk padding
/// and the contour's 4-neighbours): outside it nothing is drawn, so `P = 1`, `Ŝ = 0`, `C_m = 0`
/// and no gradient arises there. The results are the same as over the whole crop, bit for bit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelRect {
    pub i0: usize,
    pub i1: usize,
    pub j0: usize,
    pub j1: usize,
}

impl PixelRect {
    /// The smallest rectangle holding both.
    pub fn union(self, o: Self) -> Self {
        Self { i0: self.i0.min(o.i0), i1: self.i1.max(o.i1), j0: self.j0.min(o.j0), j1: self.j1.max(o.j1) }
    }

    pub fn width(&self) -> usize {
        self.i1 + 1 - self.i0
    }

    /// The index range of row `j` inside the rectangle, in an image `w` pixels wide.
    #[inline]
    pub fn row(&self, j: usize, w: usize) -> std::ops::Range<usize> {
        j * w + self.i0..j * w + self.i1 + 1
    }
}

impl<T: Real> SoftRasterizer<T> {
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
            transmittance: vec![T::ONE; n],
            transmittance_b: Vec::new(),
            silhouette: vec![0.0; n],
            contour: vec![0.0; n],
            sharp: vec![(0.0, 0.0); n],
            contour_arg: vec![u32::MAX; n],
            d_total: vec![0.0; n],
            d_kernel: vec![T::ZERO; n],
            vertices: Vec::new(),
            screen: Vec::new(),
            valid: Vec::new(),
            faces: Vec::new(),
            covered: vec![0; n],
            deep: vec![0; n],
            shallow_sum: vec![0; (camera.width as usize + 1) * (camera.height as usize + 1)],
            rect: None,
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

    /// The pixels the last rendering may have drawn; `None` when it drew nothing.
    pub fn drawn_rect(&self) -> Option<PixelRect> {
        self.rect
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
            self.screen.push(if ok { self.camera.project_f64(p) } else { DVec2::ZERO });
        }
        self.faces.clear();
        for tri in triangles {
            if let Some(f) = self.setup_face(*tri) {
                self.faces.push(f);
            }
        }

        // Back to the untouched values where the previous rendering drew, then draw only inside
        // this one's rectangle.
        if let Some(old) = self.rect.take() {
            let w = self.camera.width as usize;
            for j in old.j0..=old.j1 {
                let row = old.row(j, w);
                self.transmittance[row.clone()].fill(T::ONE);
                self.silhouette[row.clone()].fill(0.0);
                self.sharp[row.clone()].fill((0.0, 0.0));
                self.contour[row.clone()].fill(0.0);
                self.contour_arg[row.clone()].fill(u32::MAX);
                self.covered[row].fill(0);
            }
        }
        self.rect = self.faces_rect();
        let Some(rect) = self.rect else { return Ok(()) };
        self.saturate_union(rect);
        let kc = KernelConsts::<T>::new(self.inv_sigma, self.u_max);
        let (r_c, width) = (self.r_c, self.camera.width);
        let w = width as usize;
        let active: Vec<&FaceSetup> = self.faces.iter().filter(|f| !f.interior).collect();
        if active.len() < PARALLEL_MIN_FACES {
            for f in &active {
                forward_face(f, &kc, r_c, width, &mut self.transmittance);
            }
        } else {
            // Two threads, each multiplying half of the faces into its own copy of P; the
            // factors commute, so the product of the two copies is the same rendering. Both
            // copies only differ from 1 inside the rectangle.
            let (first, second) = active.split_at(active.len() / 2);
            self.transmittance_b.resize(self.transmittance.len(), T::ONE);
            for j in rect.j0..=rect.j1 {
                let row = rect.row(j, w);
                self.transmittance_b[row.clone()].copy_from_slice(&self.transmittance[row]);
            }
            let (a, b) = (&mut self.transmittance, &mut self.transmittance_b);
            std::thread::scope(|scope| {
                scope.spawn(|| {
                    for f in second {
                        forward_face(f, &kc, r_c, width, b);
                    }
                });
                for f in first {
                    forward_face(f, &kc, r_c, width, a);
                }
            });
            for j in rect.j0..=rect.j1 {
                let row = rect.row(j, w);
                for (p, &q) in self.transmittance[row.clone()].iter_mut().zip(&self.transmittance_b[row]) {
                    *p = *p * q;
                }
            }
        }
        for j in rect.j0..=rect.j1 {
            let row = rect.row(j, w);
            for (((s, h), &p), c) in self.silhouette[row.clone()]
                .iter_mut()
                .zip(&mut self.sharp[row.clone()])
                .zip(&self.transmittance[row.clone()])
                .zip(&mut self.contour[row])
            {
                // Most pixels are saturated (P = 0) or untouched (P = 1).
                (*s, *h) = if p == T::ZERO {
                    (1.0, (1.0, 0.0))
                } else if p == T::ONE {
                    (0.0, (0.0, 0.0))
                } else {
                    let v = 1.0 - p.to_f64();
                    (v, sharpen(v))
                };
                *c = 0.0;
            }
        }
        self.inner_boundary(rect);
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
            return Err(SoftRasterError::BufferSize {
                got: grad_screen.len(),
                expected: self.vertices.len(),
            });
        }
        // Nothing was drawn outside the rectangle: no gradient arises there (H = H' = 0, and no
        // face reads G there).
        let Some(rect) = self.rect else { return Ok(()) };
        let w = self.camera.width as usize;
        // C(p) = H(p) (1 − H(q*)) with q* the argmax neighbour.
        for j in rect.j0..=rect.j1 {
            let row = rect.row(j, w);
            self.d_total[row.clone()].copy_from_slice(&d_silhouette[row]);
        }
        for j in rect.j0..=rect.j1 {
            for k in rect.row(j, w) {
                let dc = d_contour[k];
                let (h, dh) = self.sharp[k];
                let q = self.contour_arg[k];
                let (hq, dhq) = if q == u32::MAX { (0.0, 0.0) } else { self.sharp[q as usize] };
                // Outside the window (Ŝ ≤ 0.6 or ≥ 0.9 at p and at q*) C_m has no gradient.
                if dc == 0.0 || (dh == 0.0 && dhq == 0.0) {
                    continue;
                }
                self.d_total[k] += dc * dh * (1.0 - hq);
                if q != u32::MAX {
                    self.d_total[q as usize] -= dc * h * dhq;
                }
            }
        }
        // ∂Ŝ/∂(1 − D̃_f) = −P/(1 − D̃_f): the kernels get G = ∂L/∂Ŝ · P, shared by every face.
        for j in rect.j0..=rect.j1 {
            let row = rect.row(j, w);
            for ((g, &d), &p) in self.d_kernel[row.clone()]
                .iter_mut()
                .zip(&self.d_total[row.clone()])
                .zip(&self.transmittance[row])
            {
                *g = T::from_f64(d * p.to_f64());
            }
        }
        let kc = KernelConsts::<T>::new(self.inv_sigma, self.u_max);
        let scale = T::from_f64(-2.0 * self.inv_sigma / (1.0 - 2.0 * CUTOFF));
        let (r_c, width, g_all) = (self.r_c, self.camera.width, &self.d_kernel);
        let accumulate = |faces: &[&FaceSetup], grad: &mut [DVec2]| {
            for f in faces {
                let acc = backward_face(f, &kc, scale, r_c, width, g_all);
                // ∂L/∂a_k = Σ c (q − c_k)(1 − t), ∂L/∂a_{k+1} = Σ c (q − c_k) t, q − c_k = e n + σ t̂.
                for k in 0..3 {
                    let [a0, a1, a2, a3] = acc[k].map(|lanes| lanes.iter().map(|v| v.to_f64()).sum::<f64>());
                    grad[f.v[k] as usize] += f.n[k] * a0 + f.t[k] * a2;
                    grad[f.v[(k + 1) % 3] as usize] += f.n[k] * a1 + f.t[k] * a3;
                }
            }
        };
        let active: Vec<&FaceSetup> = self.faces.iter().filter(|f| !f.interior).collect();
        if active.len() < PARALLEL_MIN_FACES {
            accumulate(&active, grad_screen);
        } else {
            let (first, second) = active.split_at(active.len() / 2);
            let mut other = vec![DVec2::ZERO; grad_screen.len()];
            std::thread::scope(|scope| {
                scope.spawn(|| accumulate(second, &mut other));
                accumulate(first, grad_screen);
            });
            for (g, o) in grad_screen.iter_mut().zip(other) {
                *g += o;
            }
        }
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
        let j0 = ceil_i32(y_lo - 0.5).max(0);
        let j1 = floor_i32(y_hi - 0.5).min(self.camera.height as i32 - 1);
        if j1 < j0 {
            return None;
        }
        let area2 = (p[1] - p[0]).perp_dot(p[2] - p[0]);
        let mut f = FaceSetup {
            v,
            a: p,
            n: [DVec2::Y; 3],
            t: [DVec2::X; 3],
            len: [0.0; 3],
            inv_len: [0.0; 3],
            inv_nx: [0.0; 3],
            degenerate: area2.is_nan() || area2.abs() <= 1e-12,
            interior: false,
            j0,
            j1,
            x_lo,
            x_hi,
        };
        for k in 0..3 {
            let e = p[(k + 1) % 3] - p[k];
            let l = e.length();
            if l > 1e-12 {
                f.t[k] = e / l;
                // The left normal of a → b points inside when the corners turn positively; for a
                // face without interior its sign does not matter (only e² is used).
                f.n[k] = f.t[k].perp() * if area2 < 0.0 { -1.0 } else { 1.0 };
                f.len[k] = l;
                f.inv_len[k] = 1.0 / l;
                if f.n[k].x != 0.0 {
                    f.inv_nx[k] = 1.0 / f.n[k].x;
                }
            } else {
                // A point: e² + s² is the squared distance to it for any orthonormal (n, t).
                f.degenerate = true;
            }
        }
        Some(f)
    }

    /// Saturates the union's interior: pixels whose whole `(2h + 1)²` window, `h = ⌈r_c⌉ + 2`,
    /// has its pixel centres inside some face get `P = 0` (`Ŝ = 1`), and faces whose dilated
    /// footprint lies entirely in that region are skipped by the pixel loops.
    ///
    /// This is the one place the rendering departs from the plain product of the module docs:
    /// deep inside the union, `Π_f (1 − D̃_f)` is not exactly zero along the seams between
    /// adjacent faces (each gives `D = ½` on a shared edge, so `Ŝ` dips to ≥ 0.94 there), and
    /// those dips carry gradients that only jiggle interior edges. Forcing the interior to 1
    /// removes them and leaves the soft band along the outline, where the losses live, exact:
    /// every pixel within `h − 1` pixels of an uncovered centre is still computed face by face.
    /// With many small faces this removes most face–pixel pairs (each face otherwise touches a
    /// footprint dilated by `r_c` all around, mostly over its neighbours' interiors). The region is
    /// piecewise constant in the vertex positions, so the gradient of what is rendered stays exact
    /// away from the (measure-zero) configurations where a pixel centre crosses an edge.
    fn saturate_union(&mut self, rect: PixelRect) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        // `covered` is all 0 here (outside the last rectangle it always is, and that one was
        // cleared). One scanline pass per face fills both the coverage and, deeper than r_c
        // inside the face, `P = 0` (an exponential-free pass that pays off for large faces: the kernels skip chunks
        // of such pixels, whose factor is exactly 0 anyway).
        let depth = self.r_c + 1e-3;
        for f in self.faces.iter().filter(|f| !f.degenerate) {
            for j in f.j0..=f.j1 {
                let y = f64::from(j) + 0.5;
                let row = j as usize * w;
                if let Some((lo, hi)) = depth_interval(f, y, depth)
                    && hi > lo
                    && let Some((i0, i1)) = centre_columns(lo, hi, w as u32)
                {
                    self.transmittance[row + i0..=row + i1].fill(T::ZERO);
                }
                // Depth 0: the pixel centre is inside the triangle.
                let Some((lo, hi)) = depth_interval(f, y, 0.0) else { continue };
                if hi < lo {
                    continue;
                }
                if let Some((i0, i1)) = centre_columns(lo, hi, w as u32) {
                    self.covered[row + i0..=row + i1].fill(1);
                }
            }
        }
        // Erode by a (2r + 1)² square, separably: rows into `deep`, then columns back into
        // `covered`; outside the crop counts as uncovered (and so does everything outside the
        // rectangle, which no face covers).
        let r = self.r_c.ceil() as usize + 2;
        erode_rows(&self.covered, &mut self.deep, w, rect, r);
        erode_columns(&self.deep, &mut self.covered, w, h, rect, r);
        let eroded = &self.covered;
        // Summed-area table of the pixels outside the eroded interior, over the rectangle.
        let (rw, rh) = (rect.width(), rect.j1 + 1 - rect.j0);
        let sw = rw + 1;
        self.shallow_sum[..sw].fill(0);
        for jj in 0..rh {
            let mut run = 0u32;
            self.shallow_sum[(jj + 1) * sw] = 0;
            let src = &eroded[rect.row(rect.j0 + jj, w)];
            for (ii, &e) in src.iter().enumerate() {
                run += u32::from(e == 0);
                self.shallow_sum[(jj + 1) * sw + ii + 1] = self.shallow_sum[jj * sw + ii + 1] + run;
            }
        }
        for j in rect.j0..=rect.j1 {
            let row = rect.row(j, w);
            for (p, &e) in self.transmittance[row.clone()].iter_mut().zip(&eroded[row]) {
                if e != 0 {
                    *p = T::ZERO;
                }
            }
        }
        let (wf, hf) = (w as f64, h as f64);
        let sum = &self.shallow_sum;
        for f in &mut self.faces {
            // Pixel columns whose centres may lie within the face's dilated bounding box.
            let i0 = ceil_i32(f.x_lo.max(-1.0) - 0.5).max(0) as usize;
            let i1 = floor_i32(f.x_hi.min(wf + 1.0) - 0.5).min(w as i32 - 1);
            let (j0, j1) = (f.j0.max(0) as usize, f.j1.min(hf as i32 - 1));
            if i1 < i0 as i32 || j1 < j0 as i32 {
                continue;
            }
            // In the rectangle's coordinates (it holds every face's box, see `faces_rect`).
            let (i0, j0) = (i0 - rect.i0, j0 - rect.j0);
            let (i1, j1) = (i1 as usize + 1 - rect.i0, j1 as usize + 1 - rect.j0);
            let shallow = sum[j1 * sw + i1] + sum[j0 * sw + i0] - sum[j0 * sw + i1] - sum[j1 * sw + i0];
            f.interior = shallow == 0;
        }
    }

    /// The rectangle holding every pixel a drawn face may touch: its rows and dilated x extent
    /// (see [`FaceSetup`]), widened by the kernels' chunk padding and one pixel all round for the
    /// contour's neighbours; `None` without faces.
    fn faces_rect(&self) -> Option<PixelRect> {
        let (w, h) = (self.camera.width as i32, self.camera.height as i32);
        let pad = (CHUNK + 1) as i32;
        let mut rect: Option<PixelRect> = None;
        for f in &self.faces {
            let i0 = (floor_i32(f.x_lo.max(-1.0) - 0.5) - pad).clamp(0, w - 1) as usize;
            let i1 = (ceil_i32(f.x_hi.min(f64::from(w) + 1.0) - 0.5) + pad).clamp(0, w - 1) as usize;
            let j0 = (f.j0 - 1).clamp(0, h - 1) as usize;
            let j1 = (f.j1 + 1).clamp(0, h - 1) as usize;
            let r = PixelRect { i0, i1, j0, j1 };
            rect = Some(rect.map_or(r, |q| q.union(r)));
        }
        rect
    }

    /// `C_m(p) = H(p) · max over the 4-neighbours q of (1 − H(q))`, a neighbour outside the crop
    /// counting as `H = 0`; the first neighbour (left, right, up, down) wins ties.
    /// Only pixels inside `rect` can have `H > 0`; the others keep `C_m = 0` and no argmax.
    fn inner_boundary(&mut self, rect: PixelRect) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        for j in rect.j0..=rect.j1 {
            for i in rect.i0..=rect.i1 {
                let k = j * w + i;
                let hp = self.sharp[k].0;
                if hp == 0.0 {
                    self.contour[k] = 0.0;
                    self.contour_arg[k] = u32::MAX;
                    continue;
                }
                let border = i == 0 || j == 0 || i + 1 == w || j + 1 == h;
                if !border
                    && hp == 1.0
                    && self.sharp[k - 1].0 == 1.0
                    && self.sharp[k + 1].0 == 1.0
                    && self.sharp[k - w].0 == 1.0
                    && self.sharp[k + w].0 == 1.0
                {
                    // Deep inside: every neighbour ties at H = 1 and the first one (left) wins.
                    self.contour[k] = 0.0;
                    self.contour_arg[k] = (k - 1) as u32;
                    continue;
                }
                let (mut best, mut arg) = (f64::INFINITY, u32::MAX);
                if border {
                    best = 0.0;
                }
                let neighbours = [
                    (i > 0, k.wrapping_sub(1)),
                    (i + 1 < w, k + 1),
                    (j > 0, k.wrapping_sub(w)),
                    (j + 1 < h, k + w),
                ];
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

/// The inclusive pixel columns of a row whose centres `i + ½` lie in `[lo, hi]`, clipped to the
/// image width; `None` when there are none.
#[inline]
fn centre_columns(lo: f64, hi: f64, width: u32) -> Option<(usize, usize)> {
    let w = width as i32;
    let i0 = ceil_i32(lo.max(-1.0) - 0.5).max(0);
    let i1 = floor_i32(hi.min(f64::from(w) + 1.0) - 0.5).min(w - 1);
    (i1 >= i0).then_some((i0 as usize, i1 as usize))
}

/// `out[i] = 1` where every pixel of `src` within `r` columns of `i` (same row) is 1; pixels
/// beyond the row's ends count as 0. Over `rect` only, outside which `src` is 0 (so the runs
/// start at its edges as they would at the nearest 0 beyond them).
fn erode_rows(src: &[u8], out: &mut [u8], w: usize, rect: PixelRect, r: usize) {
    for j in rect.j0..=rect.j1 {
        let row = &src[rect.row(j, w)];
        let dst = &mut out[rect.row(j, w)];
        // Distance to the nearest 0 on the left (inclusive), then the same from the right.
        let mut run = 0usize;
        for (x, (&s, d)) in row.iter().zip(dst.iter_mut()).enumerate() {
            run = if s != 0 { run + 1 } else { 0 };
            *d = u8::from(run > r && rect.i0 + x + r < w);
        }
        let mut run = 0usize;
        for (&s, d) in row.iter().zip(dst.iter_mut()).rev() {
            run = if s != 0 { run + 1 } else { 0 };
            *d &= u8::from(run > r);
        }
    }
}

/// [`erode_rows`] along columns.
fn erode_columns(src: &[u8], out: &mut [u8], w: usize, h: usize, rect: PixelRect, r: usize) {
    let mut run = vec![0usize; rect.width()];
    for j in rect.j0..=rect.j1 {
        let row = rect.row(j, w);
        for ((run, &s), o) in run.iter_mut().zip(&src[row.clone()]).zip(&mut out[row]) {
            *run = if s != 0 { *run + 1 } else { 0 };
            *o = u8::from(*run > r && j + r < h);
        }
    }
    run.fill(0);
    for j in (rect.j0..=rect.j1).rev() {
        let row = rect.row(j, w);
        for ((run, &s), o) in run.iter_mut().zip(&src[row.clone()]).zip(&mut out[row]) {
            *run = if s != 0 { *run + 1 } else { 0 };
            *o &= u8::from(*run > r);
        }
    }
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

#[cfg(test)]
/// CPU time of the calling thread (Linux `schedstat`), falling back to wall time elsewhere.
pub(crate) fn thread_cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map(|ns| ns * 1e-9)
        .unwrap_or_else(|| {
            static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
            START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
        })
}
