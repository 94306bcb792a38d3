//! The pixel kernels of the soft rasterizer ([`super::SoftRasterizer`]): the per-face setup and
//! the per-pixel work of the forward and backward passes, over chunks of [`CHUNK`] pixels, in the
//! float type [`Real`].
//!
//! The per-pixel work (squared distance to the nearest of the three segments, `D̃`, and in the
//! backward pass the gradient sums) is branch-free over chunks of pixels so that it vectorises, in
//! `f64` or `f32`; the row set-up is `f64`, and coordinates are local to the row span so that `f32`
//! stays accurate. The exponential is a short polynomial with exponent-bit scaling, accurate to
//! 10⁻¹⁴ in `f64` and 10⁻⁸ in `f32`.

use glam::DVec2;

use super::CUTOFF;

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
pub(super) struct FaceSetup {
    pub(super) v: [u32; 3],
    pub(super) a: [DVec2; 3],
    pub(super) n: [DVec2; 3],
    pub(super) t: [DVec2; 3],
    pub(super) len: [f64; 3],
    /// `1 / L_k`, 0 for a zero-length edge.
    pub(super) inv_len: [f64; 3],
    /// `1 / n_k.x` (unused where `n_k.x` is 0).
    pub(super) inv_nx: [f64; 3],
    /// No interior (zero area or a zero-length edge): every point counts as outside, and only the
    /// distances to its segments matter.
    pub(super) degenerate: bool,
    /// Every pixel the face touches lies in the saturated interior of the union (see
    /// [`super::SoftRasterizer::saturate_union`]): the pixel loops skip it.
    pub(super) interior: bool,
    /// Inclusive pixel row range and the dilated x extent.
    pub(super) j0: i32,
    pub(super) j1: i32,
    pub(super) x_lo: f64,
    pub(super) x_hi: f64,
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
pub(super) struct KernelConsts<T> {
    inv_sigma: T,
    u_max: T,
    cutoff: T,
    inv_one_minus_2cutoff: T,
}

impl<T: Real> KernelConsts<T> {
    pub(super) fn new(inv_sigma: f64, u_max: f64) -> Self {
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
pub(super) fn forward_face<T: Real>(
    f: &FaceSetup,
    kc: &KernelConsts<T>,
    r_c: f64,
    width: u32,
    buf: &mut [T],
) {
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
pub(super) const CHUNK: usize = 4;

/// Per-lane sums of the backward kernel: `[edge][term][lane]`.
pub(super) type LaneSums<T> = [[[T; CHUNK]; 4]; 3];

/// Accumulates, over a row span with per-pixel `G = ∂L/∂Ŝ · P`, the face's sums
/// `Σ c (e_k (1 − t), e_k t, σ_k (1 − t), σ_k t)` over the pixels whose nearest edge is `k`, where
/// `c = ∂L/∂(d²)` of the pair, `t = clamp(s_k, 0, L_k)/L_k` and `σ_k = s_k − clamp(s_k, 0, L_k)`
/// (so that `q − c_k = e_k n_k + σ_k t_k`). Chunks of [`CHUNK`] pixels with per-lane sums, so that
/// the loop vectorises without reassociating any sum.
/// The face's [`LaneSums`] over all its row spans, given `G` for the whole image.
#[inline(never)]
pub(super) fn backward_face<T: Real>(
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

/// The x interval of row centre `y` where `n_k · (q − a_k) ≥ depth` on all three edges of `f`
/// (points at least `depth` inside the triangle); `None` when an edge parallel to the row
/// excludes the whole row. The interval may be empty (`hi < lo`).
#[inline]
pub(super) fn depth_interval(f: &FaceSetup, y: f64, depth: f64) -> Option<(f64, f64)> {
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
pub(super) fn ceil_i32(x: f64) -> i32 {
    let t = x as i32;
    if f64::from(t) < x { t.saturating_add(1) } else { t }
}

/// `⌊x⌋` saturated to `i32`.
#[inline(always)]
pub(super) fn floor_i32(x: f64) -> i32 {
    let t = x as i32;
    if f64::from(t) > x { t.saturating_sub(1) } else { t }
}
