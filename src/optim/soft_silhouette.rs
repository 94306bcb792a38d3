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
//! `τ`. Each face only touches, row by row, the pixels between its three edge lines moved out by
//! `r_c` (a superset of the triangle dilated by `r_c`, inside its dilated bounding box). A first,
//! exponential-free pass sets `P = 0` at pixels deeper than `r_c` inside any face; the pixel
//! kernels skip chunks of such pixels (exactly: there the factor is 0 anyway).
//! A second pass does the same over the union's interior (pixels whose whole window of
//! `⌈r_c⌉ + 2` pixels all round is covered by pixel centres inside faces), which also removes the
//! small dips of `Ŝ` along interior seams, and faces lying wholly in it are skipped; see
//! `SoftRasterizer::saturate_union`. Only the soft band along the outline is computed face by face.
//!
//! The face loops of a rendering and of its backward pass split the faces over two threads once
//! there are [`PARALLEL_MIN_FACES`] of them (the factors of `P` commute; each thread keeps its own
//! copy of `P` or of the vertex gradients, merged after), so results do not depend on timing.
//!
//! Kernels: the per-pixel work (squared distance to the nearest of the three segments, `D̃`, and in
//! the backward pass the gradient sums) is branch-free over chunks of pixels so that it vectorises,
//! in `f64` or `f32` ([`Real`]); everything else is `f64`. The exponential is a short polynomial
//! with exponent-bit scaling, accurate to 10⁻¹⁴ in `f64`.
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

use crate::io::manifest::CameraIntrinsics;
use crate::raster::Mask;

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
    pub fn around_box(
        full: &CameraIntrinsics,
        target_box: &PixelBox,
        margin: f64,
        size: u32,
    ) -> Option<Self> {
        let finite = [full.fx, full.fy, full.cx, full.cy, target_box.x0, target_box.x1, target_box.y0]
            .iter()
            .chain([&target_box.y1, &margin])
            .all(|v| v.is_finite());
        let side = margin * target_box.width().max(target_box.height());
        if !finite
            || size == 0
            || margin <= 0.0
            || side.is_nan()
            || side <= 0.0
            || full.fx == 0.0
            || full.fy == 0.0
        {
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
        CameraIntrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            width: self.width,
            height: self.height,
        }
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
        DVec2::new(
            (p.x - self.cx) * full.fx / self.fx + full.cx,
            (p.y - self.cy) * full.fy / self.fy + full.cy,
        )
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

/// The floating-point type of the pixel kernels: `f64` (exact to rounding, what the gradient
/// tests check) or `f32` (twice the lanes per vector instruction, for speed). Everything outside
/// the per-pixel loops is `f64` either way.
pub trait Real:
    Copy
    + PartialOrd
    + std::fmt::Debug
    + Default
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::Neg<Output = Self>
    + sealed::Sealed
    + Send
    + Sync
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn from_i32(v: i32) -> Self;
    /// `eᵘ` for moderate `|u|`, branch-free.
    fn exp_small(self) -> Self;
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn from_i32(v: i32) -> Self {
        f64::from(v)
    }
    /// `u = k ln 2 + r`, `k` the nearest integer to `u / ln 2`, `|r| ≤ ln 2 / 2`; `eʳ` by its
    /// Taylor polynomial of degree 11 (relative error below 10⁻¹⁴) in Estrin's scheme (a short
    /// dependency chain), `2ᵏ` built in the exponent bits. Valid for `|u| < 700`.
    #[inline(always)]
    fn exp_small(self) -> Self {
        // Adding 1.5·2⁵² rounds to an integer and leaves it in the low mantissa bits.
        const ROUND: f64 = 6_755_399_441_055_744.0;
        const LN2_HI: f64 = 0.693_147_180_369_123_8;
        const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
        let shifted = self * std::f64::consts::LOG2_E + ROUND;
        let k = shifted - ROUND;
        let r = (self - k * LN2_HI) - k * LN2_LO;
        const C: [f64; 12] = [
            1.0,
            1.0,
            1.0 / 2.0,
            1.0 / 6.0,
            1.0 / 24.0,
            1.0 / 120.0,
            1.0 / 720.0,
            1.0 / 5_040.0,
            1.0 / 40_320.0,
            1.0 / 362_880.0,
            1.0 / 3_628_800.0,
            1.0 / 39_916_800.0,
        ];
        let r2 = r * r;
        let r4 = r2 * r2;
        let r8 = r4 * r4;
        let q0 = (C[0] + C[1] * r) + r2 * (C[2] + C[3] * r);
        let q1 = (C[4] + C[5] * r) + r2 * (C[6] + C[7] * r);
        let q2 = (C[8] + C[9] * r) + r2 * (C[10] + C[11] * r);
        let p = (q0 + r4 * q1) + r8 * q2;
        let bits = shifted.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(1023) << 52;
        p * f64::from_bits(bits)
    }
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn from_i32(v: i32) -> Self {
        v as f32
    }
    /// As for `f64` with a degree-7 polynomial (relative error below 10⁻⁸). Valid for `|u| < 80`.
    #[inline(always)]
    fn exp_small(self) -> Self {
        const ROUND: f32 = 12_582_912.0;
        const LN2_HI: f32 = 0.693_145_75;
        const LN2_LO: f32 = 1.428_606_8e-6;
        let shifted = self * std::f32::consts::LOG2_E + ROUND;
        let k = shifted - ROUND;
        let r = (self - k * LN2_HI) - k * LN2_LO;
        const C: [f32; 8] = [1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0, 1.0 / 720.0, 1.0 / 5_040.0];
        let r2 = r * r;
        let r4 = r2 * r2;
        let p =
            ((C[0] + C[1] * r) + r2 * (C[2] + C[3] * r)) + r4 * ((C[4] + C[5] * r) + r2 * (C[6] + C[7] * r));
        let bits = shifted.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127) << 23;
        p * f32::from_bits(bits)
    }
}

#[inline(always)]
fn min<T: Real>(a: T, b: T) -> T {
    if a < b { a } else { b }
}

#[inline(always)]
fn max<T: Real>(a: T, b: T) -> T {
    if a > b { a } else { b }
}

/// One projected face, ready for the pixel loops. Edge `k` runs from corner `a_k` to `a_{k+1}`
/// with unit direction `t_k`, length `L_k` and unit normal `n_k` pointing inside: a point `q` has
/// `e_k = n_k · (q − a_k)` (signed distance to the edge's line) and `s_k = t_k · (q − a_k)`
/// (position along it), and its squared distance to the segment is `e_k² + o_k²` with
/// `o_k = max(−s_k, s_k − L_k, 0)`.
#[derive(Clone, Copy, Debug)]
struct FaceSetup {
    v: [u32; 3],
    a: [DVec2; 3],
    n: [DVec2; 3],
    t: [DVec2; 3],
    len: [f64; 3],
    /// `1 / L_k`, 0 for a zero-length edge.
    inv_len: [f64; 3],
    /// `1 / n_k.x` (unused where `n_k.x` is 0).
    inv_nx: [f64; 3],
    /// No interior (zero area or a zero-length edge): every point counts as outside, and only the
    /// distances to its segments matter.
    degenerate: bool,
    /// Every pixel the face touches lies in the saturated interior of the union (see
    /// [`SoftRasterizer::saturate_union`]): the pixel loops skip it.
    interior: bool,
    /// Inclusive pixel row range and the dilated x extent.
    j0: i32,
    j1: i32,
    x_lo: f64,
    x_hi: f64,
}

/// A face along one pixel row, in coordinates local to the row span: pixel `m` of the span has
/// `e_k = nx_k m + e0_k` and `s_k = tx_k m + s0_k` (small numbers, so `f32` stays accurate).
#[derive(Clone, Copy)]
struct RowSetup<T> {
    nx: [T; 3],
    e0: [T; 3],
    tx: [T; 3],
    s0: [T; 3],
    len: [T; 3],
    inv_len: [T; 3],
    /// 0, or −∞ for a face without interior (so nothing is inside it).
    inside_bias: T,
}

impl<T: Real> RowSetup<T> {
    #[inline(always)]
    fn new(f: &FaceSetup, x_start: f64, y: f64) -> Self {
        let q = DVec2::new(x_start, y);
        let mut r = Self {
            nx: [T::ZERO; 3],
            e0: [T::ZERO; 3],
            tx: [T::ZERO; 3],
            s0: [T::ZERO; 3],
            len: [T::ZERO; 3],
            inv_len: [T::ZERO; 3],
            inside_bias: T::from_f64(if f.degenerate { f64::NEG_INFINITY } else { 0.0 }),
        };
        for k in 0..3 {
            let w = q - f.a[k];
            r.nx[k] = T::from_f64(f.n[k].x);
            r.e0[k] = T::from_f64(f.n[k].dot(w));
            r.tx[k] = T::from_f64(f.t[k].x);
            r.s0[k] = T::from_f64(f.t[k].dot(w));
            r.len[k] = T::from_f64(f.len[k]);
            r.inv_len[k] = T::from_f64(f.inv_len[k]);
        }
        r
    }

    /// `(e_k, s_k, o_k², d², inside)` at span pixel `m`: `d²` the squared distance to the boundary
    /// (the nearest segment), `inside` positive for points inside the triangle.
    #[inline(always)]
    fn geometry(&self, m: T) -> ([T; 3], [T; 3], [T; 3], T) {
        let mut e = [T::ZERO; 3];
        let mut s = [T::ZERO; 3];
        let mut d2 = [T::ZERO; 3];
        for k in 0..3 {
            e[k] = self.nx[k] * m + self.e0[k];
            s[k] = self.tx[k] * m + self.s0[k];
            let o = max(max(-s[k], s[k] - self.len[k]), T::ZERO);
            d2[k] = e[k] * e[k] + o * o;
        }
        let inside = min(min(e[0], e[1]), e[2]) + self.inside_bias;
        (e, s, d2, inside)
    }
}

/// Per-kernel constants.
#[derive(Clone, Copy)]
struct KernelConsts<T> {
    inv_sigma: T,
    u_max: T,
    cutoff: T,
    inv_one_minus_2cutoff: T,
}

impl<T: Real> KernelConsts<T> {
    fn new(inv_sigma: f64, u_max: f64) -> Self {
        Self {
            inv_sigma: T::from_f64(inv_sigma),
            u_max: T::from_f64(u_max),
            cutoff: T::from_f64(CUTOFF),
            inv_one_minus_2cutoff: T::from_f64(1.0 / (1.0 - 2.0 * CUTOFF)),
        }
    }

    /// `u = ±d²/σ` clamped to `[−u_max, u_max]` (beyond the cut-offs `D̃` is 0 or 1 anyway).
    #[inline(always)]
    fn u(&self, d2: T, inside: T) -> T {
        let u = if inside > T::ZERO { d2 * self.inv_sigma } else { -(d2 * self.inv_sigma) };
        min(max(u, -self.u_max), self.u_max)
    }

    /// `(1 − D̃, 1 − D)`: `1 − D = sigmoid(−u) = 1/(1 + eᵘ)`, `1 − D̃ = clamp((1 − D − τ)/(1 − 2τ))`.
    #[inline(always)]
    fn factor(&self, u: T) -> (T, T) {
        let om = T::ONE / (T::ONE + u.exp_small());
        (min(max((om - self.cutoff) * self.inv_one_minus_2cutoff, T::ZERO), T::ONE), om)
    }
}

/// Multiplies `P` by the face's `1 − D̃` over all its row spans (`buf` is the whole image).
#[inline(never)]
fn forward_face<T: Real>(f: &FaceSetup, kc: &KernelConsts<T>, r_c: f64, width: u32, buf: &mut [T]) {
    let w = width as usize;
    for j in f.j0..=f.j1 {
        let y = f64::from(j) + 0.5;
        let Some((i0, i1)) = row_span(f, y, r_c, width) else { continue };
        let rs = RowSetup::<T>::new(f, f64::from(i0) + 0.5, y);
        let start = j as usize * w + i0 as usize;
        let row = &mut buf[start..=start + (i1 - i0) as usize];
        let mut chunks = row.chunks_exact_mut(CHUNK);
        let mut base = 0i32;
        for chunk in &mut chunks {
            // Pixels already at P = 0 (deep inside some face) stay there: skip all-zero chunks.
            if chunk.iter().any(|&p| p != T::ZERO) {
                forward_chunk(&rs, kc, base, chunk.try_into().expect("chunk of CHUNK pixels"));
            }
            base += CHUNK as i32;
        }
        let rest = chunks.into_remainder();
        if !rest.is_empty() {
            let mut pad = [T::ONE; CHUNK];
            forward_chunk(&rs, kc, base, &mut pad);
            for (p, f) in rest.iter_mut().zip(pad) {
                *p = f * *p;
            }
        }
    }
}

#[inline(always)]
fn forward_chunk<T: Real>(rs: &RowSetup<T>, kc: &KernelConsts<T>, base: i32, chunk: &mut [T; CHUNK]) {
    for (l, p) in chunk.iter_mut().enumerate() {
        let (_, _, d2, inside) = rs.geometry(T::from_i32(base + l as i32));
        *p = *p * kc.factor(kc.u(min(min(d2[0], d2[1]), d2[2]), inside)).0;
    }
}

/// Pixels per chunk of the pixel kernels.
const CHUNK: usize = 4;

/// Per-lane sums of the backward kernel: `[edge][term][lane]`.
type LaneSums<T> = [[[T; CHUNK]; 4]; 3];

/// Accumulates, over a row span with per-pixel `G = ∂L/∂Ŝ · P`, the face's sums
/// `Σ c (e_k (1 − t), e_k t, σ_k (1 − t), σ_k t)` over the pixels whose nearest edge is `k`, where
/// `c = ∂L/∂(d²)` of the pair, `t = clamp(s_k, 0, L_k)/L_k` and `σ_k = s_k − clamp(s_k, 0, L_k)`
/// (so that `q − c_k = e_k n_k + σ_k t_k`). Chunks of [`CHUNK`] pixels with per-lane sums, so that
/// the loop vectorises without reassociating any sum.
/// The face's [`LaneSums`] over all its row spans, given `G` for the whole image.
#[inline(never)]
fn backward_face<T: Real>(
    f: &FaceSetup,
    kc: &KernelConsts<T>,
    scale: T,
    r_c: f64,
    width: u32,
    g_all: &[T],
) -> LaneSums<T> {
    let mut acc: LaneSums<T> = [[[T::ZERO; CHUNK]; 4]; 3];
    let w = width as usize;
    for j in f.j0..=f.j1 {
        let y = f64::from(j) + 0.5;
        let Some((i0, i1)) = row_span(f, y, r_c, width) else { continue };
        let rs = RowSetup::<T>::new(f, f64::from(i0) + 0.5, y);
        let start = j as usize * w + i0 as usize;
        let g_row = &g_all[start..=start + (i1 - i0) as usize];
        let mut chunks = g_row.chunks_exact(CHUNK);
        let mut base = 0i32;
        for chunk in &mut chunks {
            // G = 0 (P = 0 or ∂L/∂Ŝ = 0) contributes nothing.
            if chunk.iter().any(|&g| g != T::ZERO) {
                backward_chunk(
                    &rs,
                    kc,
                    scale,
                    base,
                    chunk.try_into().expect("chunk of CHUNK pixels"),
                    &mut acc,
                );
            }
            base += CHUNK as i32;
        }
        let rest = chunks.remainder();
        if !rest.is_empty() {
            // Padding lanes get G = 0 and so contribute nothing.
            let mut pad = [T::ZERO; CHUNK];
            pad[..rest.len()].copy_from_slice(rest);
            backward_chunk(&rs, kc, scale, base, &pad, &mut acc);
        }
    }
    acc
}

#[inline(always)]
fn backward_chunk<T: Real>(
    rs: &RowSetup<T>,
    kc: &KernelConsts<T>,
    scale: T,
    base: i32,
    g: &[T; CHUNK],
    acc: &mut LaneSums<T>,
) {
    // Selections are written as 0/1 factors so that nothing branches and the lanes vectorise.
    let one_if = |c: bool| if c { T::ONE } else { T::ZERO };
    for l in 0..CHUNK {
        let (e, s, d2, inside) = rs.geometry(T::from_i32(base + l as i32));
        let m0 = one_if(d2[0] <= d2[1]) * one_if(d2[0] <= d2[2]);
        let m1 = (T::ONE - m0) * one_if(d2[1] <= d2[2]);
        let mask = [m0, m1, T::ONE - m0 - m1];
        let u = kc.u(min(min(d2[0], d2[1]), d2[2]), inside);
        let (fac, om) = kc.factor(u);
        // Zero where D̃ is clamped; there `safe` only keeps the division finite.
        let live = one_if(fac > T::ZERO) * one_if(fac < T::ONE);
        let safe = fac + (T::ONE - live);
        // ∂L/∂(d²) = G/(1 − D̃) · D(1 − D)/(1 − 2τ) · δ/σ · (−2), with −2/((1 − 2τ)σ) in `scale`.
        let signed = if inside > T::ZERO { scale } else { -scale };
        let c = g[l] / safe * om * (T::ONE - om) * signed * live;
        for k in 0..3 {
            let ck = c * mask[k];
            let sc = min(max(s[k], T::ZERO), rs.len[k]);
            let t = sc * rs.inv_len[k];
            let sig = s[k] - sc;
            let ce = ck * e[k];
            let cs = ck * sig;
            acc[k][0][l] = acc[k][0][l] + (ce - ce * t);
            acc[k][1][l] = acc[k][1][l] + ce * t;
            acc[k][2][l] = acc[k][2][l] + (cs - cs * t);
            acc[k][3][l] = acc[k][3][l] + cs * t;
        }
    }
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
    /// Summed-area table of pixels outside the eroded interior, `(w + 1) × (h + 1)`.
    shallow_sum: Vec<u32>,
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

        self.transmittance.fill(T::ONE);
        self.saturate_interiors();
        self.saturate_union();
        let kc = KernelConsts::<T>::new(self.inv_sigma, self.u_max);
        let (r_c, width) = (self.r_c, self.camera.width);
        let active: Vec<&FaceSetup> = self.faces.iter().filter(|f| !f.interior).collect();
        if active.len() < PARALLEL_MIN_FACES {
            for f in &active {
                forward_face(f, &kc, r_c, width, &mut self.transmittance);
            }
        } else {
            // Two threads, each multiplying half of the faces into its own copy of P; the
            // factors commute, so the product of the two copies is the same rendering.
            let (first, second) = active.split_at(active.len() / 2);
            self.transmittance_b.clone_from(&self.transmittance);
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
            for (p, &q) in self.transmittance.iter_mut().zip(&self.transmittance_b) {
                *p = *p * q;
            }
        }
        for (((s, h), &p), c) in
            self.silhouette.iter_mut().zip(&mut self.sharp).zip(&self.transmittance).zip(&mut self.contour)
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
            return Err(SoftRasterError::BufferSize {
                got: grad_screen.len(),
                expected: self.vertices.len(),
            });
        }
        // C(p) = H(p) (1 − H(q*)) with q* the argmax neighbour.
        self.d_total.copy_from_slice(d_silhouette);
        for (k, &dc) in d_contour.iter().enumerate() {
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
        // ∂Ŝ/∂(1 − D̃_f) = −P/(1 − D̃_f): the kernels get G = ∂L/∂Ŝ · P, shared by every face.
        for ((g, &d), &p) in self.d_kernel.iter_mut().zip(&self.d_total).zip(&self.transmittance) {
            *g = T::from_f64(d * p.to_f64());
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

    /// Sets `P = 0` at every pixel centre deeper than `r_c` (plus a rounding margin) inside some
    /// face: there that face's `1 − D̃` is exactly 0 anyway, and the kernels skip chunks of such
    /// pixels. A cheap scanline pass (no exponentials) that pays off for large faces.
    fn saturate_interiors(&mut self) {
        let w = self.camera.width;
        let depth = self.r_c + 1e-3;
        for f in self.faces.iter().filter(|f| !f.degenerate) {
            for j in f.j0..=f.j1 {
                let Some((lo, hi)) = depth_interval(f, f64::from(j) + 0.5, depth) else { continue };
                if hi <= lo {
                    continue;
                }
                if let Some((i0, i1)) = centre_columns(lo, hi, w) {
                    let row = j as usize * w as usize;
                    self.transmittance[row + i0..=row + i1].fill(T::ZERO);
                }
            }
        }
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
    fn saturate_union(&mut self) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        self.covered.fill(0);
        for f in self.faces.iter().filter(|f| !f.degenerate) {
            for j in f.j0..=f.j1 {
                // Depth 0: the pixel centre is inside the triangle.
                let Some((lo, hi)) = depth_interval(f, f64::from(j) + 0.5, 0.0) else { continue };
                if hi < lo {
                    continue;
                }
                if let Some((i0, i1)) = centre_columns(lo, hi, w as u32) {
                    let row = j as usize * w;
                    self.covered[row + i0..=row + i1].fill(1);
                }
            }
        }
        // Erode by a (2r + 1)² square, separably: rows into `deep`, then columns back into
        // `covered`; outside the crop counts as uncovered.
        let r = self.r_c.ceil() as usize + 2;
        erode_rows(&self.covered, &mut self.deep, w, h, r);
        erode_columns(&self.deep, &mut self.covered, w, h, r);
        let eroded = &self.covered;
        // Summed-area table of the pixels outside the eroded interior.
        let sw = w + 1;
        self.shallow_sum[..sw].fill(0);
        for j in 0..h {
            let mut run = 0u32;
            self.shallow_sum[(j + 1) * sw] = 0;
            for i in 0..w {
                run += u32::from(eroded[j * w + i] == 0);
                self.shallow_sum[(j + 1) * sw + i + 1] = self.shallow_sum[j * sw + i + 1] + run;
            }
        }
        for (p, &e) in self.transmittance.iter_mut().zip(eroded) {
            if e != 0 {
                *p = T::ZERO;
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
            let (i1, j1) = (i1 as usize + 1, j1 as usize + 1);
            let shallow = sum[j1 * sw + i1] + sum[j0 * sw + i0] - sum[j0 * sw + i1] - sum[j1 * sw + i0];
            f.interior = shallow == 0;
        }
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

/// The x interval of row centre `y` where `n_k · (q − a_k) ≥ depth` on all three edges of `f`
/// (points at least `depth` inside the triangle); `None` when an edge parallel to the row
/// excludes the whole row. The interval may be empty (`hi < lo`).
#[inline]
fn depth_interval(f: &FaceSetup, y: f64, depth: f64) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        let nx = f.n[k].x;
        let rhs = depth - f.n[k].y * (y - f.a[k].y) + nx * f.a[k].x;
        if nx > 1e-12 {
            lo = lo.max(rhs * f.inv_nx[k]);
        } else if nx < -1e-12 {
            hi = hi.min(rhs * f.inv_nx[k]);
        } else if rhs > 0.0 {
            return None;
        }
    }
    Some((lo, hi))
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
/// beyond the row's ends count as 0.
fn erode_rows(src: &[u8], out: &mut [u8], w: usize, h: usize, r: usize) {
    for j in 0..h {
        let row = &src[j * w..(j + 1) * w];
        let dst = &mut out[j * w..(j + 1) * w];
        // Distance to the nearest 0 on the left (inclusive), then the same from the right.
        let mut run = 0usize;
        for i in 0..w {
            run = if row[i] != 0 { run + 1 } else { 0 };
            dst[i] = u8::from(run > r && i + r < w);
        }
        let mut run = 0usize;
        for i in (0..w).rev() {
            run = if row[i] != 0 { run + 1 } else { 0 };
            dst[i] &= u8::from(run > r);
        }
    }
}

/// [`erode_rows`] along columns.
fn erode_columns(src: &[u8], out: &mut [u8], w: usize, h: usize, r: usize) {
    let mut up = vec![0usize; w];
    for j in 0..h {
        for (i, run) in up.iter_mut().enumerate() {
            let k = j * w + i;
            *run = if src[k] != 0 { *run + 1 } else { 0 };
            out[k] = u8::from(*run > r && j + r < h);
        }
    }
    let mut down = vec![0usize; w];
    for j in (0..h).rev() {
        for (i, run) in down.iter_mut().enumerate() {
            let k = j * w + i;
            *run = if src[k] != 0 { *run + 1 } else { 0 };
            out[k] &= u8::from(*run > r);
        }
    }
}

/// The inclusive pixel columns of row centre `y` that may lie within `r_c` of face `f`: the row
/// clipped by the three edge half-planes moved out by `r_c` (a superset of the triangle dilated
/// by `r_c`) and by the dilated bounding box, padded to whole [`CHUNK`]s where the row allows
/// (extra pixels are evaluated exactly like any other; beyond the cut-off their factor is 1).
#[inline]
fn row_span(f: &FaceSetup, y: f64, r_c: f64, width: u32) -> Option<(i32, i32)> {
    let (mut lo, mut hi) = (f.x_lo, f.x_hi);
    if !f.degenerate {
        // n · (q − a) ≥ −r_c, with a little slack for rounding.
        let (a, b) = depth_interval(f, y, -(r_c + 1e-9))?;
        (lo, hi) = (lo.max(a), hi.min(b));
    }
    // Pixel i has its centre at i + ½; lo and hi are finite (the corners are).
    let w = width as i32;
    let i0 = ceil_i32(lo - 0.5).max(0);
    let i1 = floor_i32(hi - 0.5).min(w - 1);
    if i1 < i0 {
        return None;
    }
    let len = ((i1 - i0 + 1) as u32).div_ceil(CHUNK as u32) as i32 * CHUNK as i32;
    let i1p = (i0 + len - 1).min(w - 1);
    let i0p = (i1p - len + 1).max(0);
    Some((i0p, i1p))
}

/// `⌈x⌉` saturated to `i32` (a cast and a compare: SSE2 has no rounding instruction).
#[inline(always)]
fn ceil_i32(x: f64) -> i32 {
    let t = x as i32;
    if f64::from(t) < x { t.saturating_add(1) } else { t }
}

/// `⌊x⌋` saturated to `i32`.
#[inline(always)]
fn floor_i32(x: f64) -> i32 {
    let t = x as i32;
    if f64::from(t) > x { t.saturating_sub(1) } else { t }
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
        let mut ras = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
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
        assert!(
            total > 0.5 * perimeter && total < 2.0 * perimeter,
            "contour mass {total}, perimeter {perimeter}"
        );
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
        let mut ras = SoftRasterizer::<f64>::new(cam, params).unwrap();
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
        let mut ras = SoftRasterizer::<f64>::new(cam, params).unwrap();
        // L = Σ w_S Ŝ + Σ w_C C with fixed pseudo-random weights.
        let n = cam.num_pixels();
        let ws: Vec<f64> = (0..n).map(|k| ((k * 7919) % 101) as f64 / 101.0 - 0.3).collect();
        let wc: Vec<f64> = (0..n).map(|k| ((k * 104_729) % 97) as f64 / 97.0 - 0.5).collect();
        let loss = |ras: &mut SoftRasterizer<f64>, v: &[DVec3]| -> f64 {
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
        let mut ras = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
        ras.render(&verts, &mesh.triangles).unwrap();
        assert!(ras.silhouette().iter().all(|s| s.is_finite()));
        let ones = vec![1.0; cam.num_pixels()];
        let mut grad = vec![DVec3::ZERO; verts.len()];
        ras.backward(&ones, &ones, &mut grad).unwrap();
        assert!(grad.iter().all(|g| g.is_finite()));
        let bad = [[0, 1, 99]];
        assert!(matches!(
            ras.render(&verts, &bad),
            Err(SoftRasterError::IndexOutOfRange { face: 0, index: 99, .. })
        ));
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
        fn run<T: Real>() {
            let cam = camera(384, 1000.0);
            let mesh = TriMesh::icosphere(Vec3::new(0.0, 0.0, 0.35), 0.05, 4);
            let verts = dverts(&mesh);
            let mut ras = SoftRasterizer::<T>::new(cam, SoftRasterParams::default()).unwrap();
            let ds: Vec<f64> = (0..cam.num_pixels()).map(|k| (k % 7) as f64 - 3.0).collect();
            let mut grad = vec![DVec3::ZERO; verts.len()];
            let n = 100;
            let (mut t_fwd, mut t_bwd) = (0.0, 0.0);
            for _ in 0..n {
                let t0 = thread_cpu_seconds();
                ras.render(&verts, &mesh.triangles).unwrap();
                let t1 = thread_cpu_seconds();
                ras.backward(&ds, &ds, &mut grad).unwrap();
                t_fwd += t1 - t0;
                t_bwd += thread_cpu_seconds() - t1;
            }
            eprintln!(
                "{}: 5120 faces at 384²: render {:.3} ms, backward {:.3} ms (thread CPU time)",
                std::any::type_name::<T>(),
                1e3 * t_fwd / f64::from(n),
                1e3 * t_bwd / f64::from(n)
            );
        }
        run::<f64>();
        run::<f32>();
    }

    #[test]
    fn f32_kernels_agree_with_f64() {
        let cam = camera(96, 250.0);
        let mesh = TriMesh::icosphere(Vec3::new(0.005, -0.01, 0.3), 0.05, 2);
        let verts = dverts(&mesh);
        let mut r64 = SoftRasterizer::<f64>::new(cam, SoftRasterParams::default()).unwrap();
        let mut r32 = SoftRasterizer::<f32>::new(cam, SoftRasterParams::default()).unwrap();
        r64.render(&verts, &mesh.triangles).unwrap();
        r32.render(&verts, &mesh.triangles).unwrap();
        let worst =
            r64.silhouette().iter().zip(r32.silhouette()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "silhouettes differ by {worst}");
        let ds: Vec<f64> = (0..cam.num_pixels()).map(|k| ((k * 31) % 17) as f64 / 17.0 - 0.4).collect();
        let (mut g64, mut g32) = (vec![DVec3::ZERO; verts.len()], vec![DVec3::ZERO; verts.len()]);
        r64.backward(&ds, &ds, &mut g64).unwrap();
        r32.backward(&ds, &ds, &mut g32).unwrap();
        let norm = g64.iter().map(|g| g.length_squared()).sum::<f64>().sqrt();
        let diff = g64.iter().zip(&g32).map(|(a, b)| (*a - *b).length_squared()).sum::<f64>().sqrt();
        assert!(norm > 0.0 && diff < 1e-4 * norm, "gradients differ by {diff} of {norm}");
    }
}
