//! Metric object placement by silhouette and contour alignment (the paper's Eq. 2–5).
//!
//! # Parameters
//! The object's camera-space vertices are `V_o = s R(q) Ṽ + t`: `Ṽ` the sphere-scaled mesh in its
//! own frame, `q` an axis-angle vector (`R = exp([q]×)`), `t` a translation in metres, `s > 0` the
//! residual scale. Derivatives: `∂L/∂t = Σ g_v`, `∂L/∂s = Σ g_v · R ṽ` and, with
//! `∂R/∂q_c = [J_l(q) e_c]× R` ([`crate::body::so3`]; its Taylor branch covers `q = 0`),
//! `∂L/∂q = J_l(q)ᵀ Σ (s R ṽ) × g_v`, where `g_v = ∂L/∂V_o` of vertex `v`.
//!
//! # Losses, on the crop
//! With the target `S_a` (the mask resampled into the crop, values in `[0, 1]`) and the soft
//! rendering `Ŝ`, `C_m` of [`super::soft_silhouette`]:
//! - barriers (Eq. 2) `L_sc = [‖b_s(Ŝ) − b_s(S_a)‖² − ε_s²]₊`, `L_pos = [‖b_c(Ŝ) − b_c(S_a)‖² − ε_p²]₊`
//!   in crop pixels, `b_s` and `b_c` the size and centre of a box. The target box is the mask's
//!   pixel box, the prediction's the box of the projected vertices (the extreme vertices carry the
//!   gradient, which exists almost everywhere). `ε_s` and `ε_p` are 5 % and 3 % of the target
//!   box diagonal.
//! - silhouette (Eq. 3) `L_sil = [100 (Σ S_a(1 − Ŝ)/Σ S_a + Σ Ŝ(1 − S_a)/Σ Ŝ)]²`.
//! - contour (Eq. 4) `L_cnt = ⟨C_m, D_a²⟩/‖C_m‖₁ + η/|C_a| Σ_{x ∈ C_a} (1 − C̃_m(x))²`, `η = 400`,
//!   `C̃_m = C_m / max C_m` (the maximum's gradient goes to its first arg-max), `C_a` the pixels of
//!   the binary target `S_a ≥ ½` with a 4-neighbour outside (outside the crop counts as outside),
//!   `D_a` the exact Euclidean distance (pixels, between pixel centres) to the nearest pixel of
//!   `C_a`.
//! - total (Eq. 5) `L = 10 (L_sc + L_pos) + L_sil + w_c L_cnt`.
//!
//! # The fit
//! [`fit_object`] crops around the target mask, corrects the initial scale, runs Adam and keeps the
//! iterate with the lowest `L_sil + L_cnt`. It can run coarse to fine (see [`FitOptions`]): most
//! steps on 96² and 192² crops of the same image region, where an iteration costs a sixteenth and
//! a quarter of one at 384², then at full resolution until the best loss stops falling; the
//! [`StopReason`] says which ended it. The default is the paper's single 384² run. The losses and their gradients are in `(q, t, s)`;
//! Adam runs on coordinates in which one learning rate suits everything, each unit step moving the
//! outline by about the same number of pixels, and in which depth and apparent size separate:
//! - `ω`, radians: a rotation increment about the mesh centre in the camera frame,
//!   `R = exp([ω]×) R₀` (the mesh centre stays put);
//! - `α, β`: the mesh centre's viewing direction, `c = z (a₀ + α u, b₀ + β u, 1)`, in steps of
//!   `u = 5 r / z₀` ([`LATERAL_UNIT_RADII`] object radii at the initial depth: a 3·10⁻³ step moves
//!   the centre by 1.5 % of `r`, about 2.5 px at 384²);
//! - `ζ`: depth `z = z₀ exp(ζ r / z₀)`, in object radii along the ray, at fixed apparent size
//!   (`s` follows `z`), so only perspective drives it: the silhouette cannot tell depth from scale;
//! - `μ`: apparent size, `s = s₀ (z / z₀) e^μ`.
//!
//! Here `r` is the metric radius of the mesh about its centre `c̃` (the centre of `Ṽ`'s bounding
//! box) and `t = c − s R c̃`. The chain rule goes through `∂L/∂φ` of the left rotation perturbation
//! (so `∂L/∂q = J_l(q)ᵀ ∂L/∂φ`), `∂t/∂φ = s [R c̃]×`, `∂t/∂s = −R c̃`.
//!
//! Initial scale: with the rendered box `w_r × h_r` at the initial pose and the target box
//! `w_t × h_t`, `s₀ = s_init √((w_t/w_r)(h_t/h_r))` (geometric mean of the two ratios), and
//! `t₀ = t_init + (s_init − s₀) R c̃` keeps the mesh centre where it was in the camera, hence also
//! its projection.

use glam::{DMat3, DQuat, DVec2, DVec3};

use super::adam::Adam;
use super::crop::{CropCamera, PixelBox, resample_mask};
use super::soft_silhouette::{PixelRect, Real, SoftRasterError, SoftRasterParams, SoftRasterizer};
use crate::body::so3;
use crate::camera::CameraIntrinsics;
use crate::geometry::{MeshError, TriMesh};
use crate::raster::Mask;

/// Why the object fit could not run (no input makes it panic or return NaN).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("the target mask is empty")]
    EmptyMask,
    #[error("the target mask is {mask_width}×{mask_height} but the camera image is {width}×{height}")]
    MaskSize { mask_width: u32, mask_height: u32, width: u32, height: u32 },
    #[error("the camera intrinsics are not usable (zero or non-finite focal length or principal point)")]
    BadCamera,
    #[error("invalid object mesh: {0}")]
    BadMesh(#[from] MeshError),
    #[error("invalid fit options: {0}")]
    BadOptions(&'static str),
    #[error("the initial pose is not finite or its scale is not positive")]
    BadPose,
    #[error("no vertex of the object lies in front of the camera")]
    MeshBehindCamera,
    #[error("the object's projection has no area (a zero-size box)")]
    DegenerateProjection,
    #[error("the object renders nothing into the crop")]
    EmptyRender,
    #[error("the loss or its gradient is not finite")]
    NonFinite,
    #[error(transparent)]
    Raster(#[from] SoftRasterError),
}

/// The object transform `V_o = s R(q) Ṽ + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectPose {
    /// Axis-angle rotation, radians.
    pub q: DVec3,
    /// Translation, metres.
    pub t: DVec3,
    /// Residual scale (positive).
    pub s: f64,
}

/// A gradient with respect to [`ObjectPose`]'s parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PoseGradient {
    pub q: DVec3,
    pub t: DVec3,
    pub s: f64,
}

impl ObjectPose {
    pub fn identity() -> Self {
        Self { q: DVec3::ZERO, t: DVec3::ZERO, s: 1.0 }
    }

    /// `R(q) = exp([q]×)`.
    pub fn rotation(&self) -> DMat3 {
        DMat3::from_quat(DQuat::from_scaled_axis(self.q))
    }

    /// `s R ṽ + t`.
    pub fn apply(&self, v: DVec3) -> DVec3 {
        self.s * (self.rotation() * v) + self.t
    }

    fn is_valid(&self) -> bool {
        self.q.is_finite() && self.t.is_finite() && self.s.is_finite() && self.s > 0.0
    }
}

/// `out = s R(q) Ṽ + t` for every vertex of `local`.
pub fn transform_vertices(local: &[DVec3], pose: &ObjectPose, out: &mut Vec<DVec3>) {
    let sr = pose.rotation() * pose.s;
    out.clear();
    out.extend(local.iter().map(|&v| sr * v + pose.t));
}

/// `∂L/∂(q, t, s)` from `∂L/∂V_o` (`grad_vertices`, one per vertex of `local`).
pub fn pose_gradient(local: &[DVec3], pose: &ObjectPose, grad_vertices: &[DVec3]) -> PoseGradient {
    let (g, _) = pose_gradient_with_left(local, pose, grad_vertices);
    g
}

/// [`pose_gradient`] and `∂L/∂φ` for the left perturbation `R → exp([φ]×) R` (at `φ = 0`),
/// `Σ (s R ṽ) × g_v`, of which `∂L/∂q = J_l(q)ᵀ ∂L/∂φ`.
fn pose_gradient_with_left(
    local: &[DVec3],
    pose: &ObjectPose,
    grad_vertices: &[DVec3],
) -> (PoseGradient, DVec3) {
    let r = pose.rotation();
    let (mut gt, mut gs, mut cross) = (DVec3::ZERO, 0.0, DVec3::ZERO);
    for (&v, &g) in local.iter().zip(grad_vertices) {
        let rv = r * v;
        gt += g;
        gs += g.dot(rv);
        cross += (pose.s * rv).cross(g);
    }
    let jl = left_jacobian(pose.q);
    (PoseGradient { q: jl.transpose() * cross, t: gt, s: gs }, cross)
}

/// [`so3::left_jacobian`] in f64.
fn left_jacobian(q: DVec3) -> DMat3 {
    let jl = so3::left_jacobian(q.as_vec3());
    DMat3::from_cols(jl.x_axis.as_dvec3(), jl.y_axis.as_dvec3(), jl.z_axis.as_dvec3())
}

/// The target in the crop: `S_a`, its binary version, box, contour pixels and distance map.
#[derive(Clone, Debug)]
pub struct CropTarget {
    pub camera: CropCamera,
    /// `S_a` per crop pixel, in `[0, 1]`.
    pub silhouette: Vec<f64>,
    /// `S_a ≥ ½`.
    pub binary: Vec<bool>,
    /// The target mask's pixel box, in crop pixels.
    pub target_box: PixelBox,
    /// `C_a`: indices of the binary target's pixels with a 4-neighbour outside.
    pub contour: Vec<u32>,
    /// `D_a²`: squared distance of each pixel centre to the nearest pixel centre of `C_a`.
    pub distance2: Vec<f64>,
    silhouette_sum: f64,
    /// The pixels with `S_a > 0`: outside them and outside the rendering's rectangle every
    /// term of the losses is zero.
    support: PixelRect,
}

impl CropTarget {
    /// Crops `mask` (an image of `camera`) to a `size × size` square around its box, the side
    /// being `margin` times the box's larger side.
    pub fn new(camera: &CameraIntrinsics, mask: &Mask, size: u32, margin: f64) -> Result<Self, FitError> {
        check_camera(camera)?;
        if (mask.width, mask.height) != (camera.width, camera.height)
            || mask.data.len() != mask.width as usize * mask.height as usize
        {
            return Err(FitError::MaskSize {
                mask_width: mask.width,
                mask_height: mask.height,
                width: camera.width,
                height: camera.height,
            });
        }
        if !(margin.is_finite() && margin > 0.0 && (8..=8192).contains(&size)) {
            return Err(FitError::BadOptions("the crop needs a positive margin and a size in 8..=8192"));
        }
        let full_box = PixelBox::of_mask(mask).ok_or(FitError::EmptyMask)?;
        let crop = CropCamera::around_box(camera, &full_box, margin, size).ok_or(FitError::BadCamera)?;
        let silhouette = resample_mask(mask, camera, &crop);
        let binary: Vec<bool> = silhouette.iter().map(|&v| v >= 0.5).collect();
        let silhouette_sum: f64 = silhouette.iter().sum();
        if silhouette_sum.is_nan() || silhouette_sum <= 0.0 || !binary.iter().any(|&b| b) {
            return Err(FitError::EmptyMask);
        }
        let lo = crop.from_full(camera, DVec2::new(full_box.x0, full_box.y0));
        let hi = crop.from_full(camera, DVec2::new(full_box.x1, full_box.y1));
        let target_box = PixelBox { x0: lo.x, y0: lo.y, x1: hi.x, y1: hi.y };
        let (w, h) = (size as usize, size as usize);
        let mut contour = Vec::new();
        for j in 0..h {
            for i in 0..w {
                let k = j * w + i;
                if !binary[k] {
                    continue;
                }
                let edge = i == 0
                    || j == 0
                    || i + 1 == w
                    || j + 1 == h
                    || !binary[k - 1]
                    || !binary[k + 1]
                    || !binary[k - w]
                    || !binary[k + w];
                if edge {
                    contour.push(k as u32);
                }
            }
        }
        let mut seeds = vec![false; w * h];
        for &k in &contour {
            seeds[k as usize] = true;
        }
        let distance2 = squared_distance_transform(w, h, &seeds);
        let mut support: Option<PixelRect> = None;
        for (k, _) in silhouette.iter().enumerate().filter(|(_, v)| **v > 0.0) {
            let (i, j) = (k % w, k / w);
            let r = PixelRect { i0: i, i1: i, j0: j, j1: j };
            support = Some(support.map_or(r, |s| s.union(r)));
        }
        let support = support.ok_or(FitError::EmptyMask)?;
        Ok(Self { camera: crop, silhouette, binary, target_box, contour, distance2, silhouette_sum, support })
    }
}

/// Exact squared Euclidean distance transform (Felzenszwalb & Huttenlocher's lower envelope of
/// parabolas, by columns then rows): for every pixel the squared distance between pixel centres
/// to the nearest seed. Without any seed every value is about 10²⁰.
pub fn squared_distance_transform(width: usize, height: usize, seeds: &[bool]) -> Vec<f64> {
    const FAR: f64 = 1e20;
    let mut g: Vec<f64> = seeds.iter().map(|&s| if s { 0.0 } else { FAR }).collect();
    let n = width.max(height);
    let (mut f, mut d, mut v, mut z) = (vec![0.0; n], vec![0.0; n], vec![0usize; n], vec![0.0; n + 1]);
    // Columns.
    for i in 0..width {
        for j in 0..height {
            f[j] = g[j * width + i];
        }
        envelope(&f[..height], &mut d[..height], &mut v, &mut z);
        for j in 0..height {
            g[j * width + i] = d[j];
        }
    }
    // Rows.
    for j in 0..height {
        f[..width].copy_from_slice(&g[j * width..(j + 1) * width]);
        envelope(&f[..width], &mut d[..width], &mut v, &mut z);
        g[j * width..(j + 1) * width].copy_from_slice(&d[..width]);
    }
    g
}

/// One-dimensional squared distance transform `d(p) = min_q (p − q)² + f(q)`: the lower
/// envelope of the parabolas rooted at `(q, f(q))`, `v` their roots and `z` the boundaries between
/// them.
fn envelope(f: &[f64], d: &mut [f64], v: &mut [usize], z: &mut [f64]) {
    let n = f.len();
    if n == 0 {
        return;
    }
    let meet = |q: usize, p: usize| {
        let (qf, pf) = (q as f64, p as f64);
        ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf))
    };
    let mut k = 0usize;
    v[0] = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        let mut s = meet(q, v[k]);
        // z[0] = −∞ ends the loop at k = 0.
        while s <= z[k] {
            k -= 1;
            s = meet(q, v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    let mut k = 0usize;
    for (q, dq) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let dx = q as f64 - v[k] as f64;
        *dq = dx * dx + f[v[k]];
    }
}

/// The constants of the object losses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossParams {
    /// `η` of the contour coverage term.
    pub eta: f64,
    /// `ε_s` as a fraction of the target box diagonal.
    pub scale_tolerance: f64,
    /// `ε_p` as a fraction of the target box diagonal.
    pub position_tolerance: f64,
}

impl Default for LossParams {
    fn default() -> Self {
        Self { eta: 400.0, scale_tolerance: 0.05, position_tolerance: 0.03 }
    }
}

/// Weights of the four terms in the total.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub silhouette: f64,
    pub contour: f64,
    pub scale_barrier: f64,
    pub position_barrier: f64,
}

impl LossWeights {
    /// Eq. 5: `10 (L_sc + L_pos) + L_sil + w_c L_cnt`.
    pub fn paper(contour_weight: f64) -> Self {
        Self { silhouette: 1.0, contour: contour_weight, scale_barrier: 10.0, position_barrier: 10.0 }
    }
}

/// The loss terms at one pose (unweighted) and their weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossTerms {
    pub silhouette: f64,
    pub contour: f64,
    pub scale_barrier: f64,
    pub position_barrier: f64,
    pub total: f64,
}

impl LossTerms {
    /// `L_sil + L_cnt`, what selects the best iterate.
    pub fn selection(&self) -> f64 {
        self.silhouette + self.contour
    }
}

/// The object losses with their gradient, with buffers reused across evaluations; the soft
/// rasterizer's pixel kernels run in `T`.
#[derive(Clone, Debug)]
pub struct ObjectObjective<T: Real = f64> {
    target: CropTarget,
    local: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    raster: SoftRasterizer<T>,
    params: LossParams,
    vertices: Vec<DVec3>,
    d_sil: Vec<f64>,
    d_cnt: Vec<f64>,
    grad_screen: Vec<DVec2>,
    grad_vertices: Vec<DVec3>,
    last_box: Option<PixelBox>,
    /// `∂L/∂φ` (left rotation perturbation) of the last evaluation with a gradient.
    last_left_rotation_grad: DVec3,
}

impl<T: Real> ObjectObjective<T> {
    pub fn new(
        target: CropTarget,
        mesh: &TriMesh,
        raster: SoftRasterParams,
        params: LossParams,
    ) -> Result<Self, FitError> {
        mesh.sanity_check()?;
        if !(params.eta.is_finite()
            && params.eta >= 0.0
            && params.scale_tolerance.is_finite()
            && params.position_tolerance.is_finite())
        {
            return Err(FitError::BadOptions("loss constants must be finite (η ≥ 0)"));
        }
        let raster = SoftRasterizer::<T>::new(target.camera, raster)?;
        let n = target.camera.num_pixels();
        let nv = mesh.positions.len();
        Ok(Self {
            local: mesh.positions.iter().map(|p| p.as_dvec3()).collect(),
            triangles: mesh.triangles.clone(),
            raster,
            params,
            vertices: Vec::with_capacity(nv),
            d_sil: vec![0.0; n],
            d_cnt: vec![0.0; n],
            grad_screen: vec![DVec2::ZERO; nv],
            grad_vertices: vec![DVec3::ZERO; nv],
            last_box: None,
            last_left_rotation_grad: DVec3::ZERO,
            target,
        })
    }

    pub fn target(&self) -> &CropTarget {
        &self.target
    }

    /// The rasterizer, holding the last evaluation's rendering.
    pub fn raster(&self) -> &SoftRasterizer<T> {
        &self.raster
    }

    /// The box of the projected vertices at the last evaluation.
    pub fn rendered_box(&self) -> Option<PixelBox> {
        self.last_box
    }

    /// IoU of the last evaluation's hard silhouette `Ŝ > ½` with the binary target.
    pub fn hard_iou(&self) -> f64 {
        let (mut inter, mut union) = (0usize, 0usize);
        for (&s, &t) in self.raster.silhouette().iter().zip(&self.target.binary) {
            let p = s > 0.5;
            inter += usize::from(p && t);
            union += usize::from(p || t);
        }
        if union == 0 { 0.0 } else { inter as f64 / union as f64 }
    }

    /// Renders the object at `pose` and returns the loss terms, the total weighted by `weights`;
    /// with `grad`, also `∂(total)/∂(q, t, s)`.
    pub fn evaluate(
        &mut self,
        pose: &ObjectPose,
        weights: &LossWeights,
        grad: Option<&mut PoseGradient>,
    ) -> Result<LossTerms, FitError> {
        if !pose.is_valid() {
            return Err(FitError::BadPose);
        }
        transform_vertices(&self.local, pose, &mut self.vertices);
        self.raster.render(&self.vertices, &self.triangles)?;
        let (bx, arg) = projected_box(&self.raster, self.vertices.len()).ok_or(FitError::MeshBehindCamera)?;
        self.last_box = Some(bx);

        let s_hat = self.raster.silhouette();
        let s_a = &self.target.silhouette;
        let c_m = self.raster.contour();
        // One pass for the sums of Eq. 3 and 4 (each accumulated in pixel order). Every term is
        // zero where both Ŝ and S_a are (C_m is zero wherever Ŝ is), so the pass covers only the
        // rendering's rectangle and the target's support: the sums are the same to the bit.
        let w = self.target.camera.width as usize;
        let drawn = self.raster.drawn_rect();
        let rect = drawn.map_or(self.target.support, |r| r.union(self.target.support));
        let (mut pred_sum, mut miss, mut extra) = (-0.0, 0.0, 0.0);
        let (mut c_sum, mut c_d2, mut c_max, mut c_arg) = (0.0, 0.0, 0.0, 0usize);
        let d2_all = &self.target.distance2;
        for j in rect.j0..=rect.j1 {
            let row = rect.row(j, w);
            let row0 = row.start;
            for (x, (((&s, &t), &c), &d2)) in s_hat[row.clone()]
                .iter()
                .zip(&s_a[row.clone()])
                .zip(&c_m[row.clone()])
                .zip(&d2_all[row])
                .enumerate()
            {
                pred_sum += s;
                miss += t * (1.0 - s);
                extra += s * (1.0 - t);
                c_sum += c;
                c_d2 += c * d2;
                if c > c_max {
                    c_max = c;
                    c_arg = row0 + x;
                }
            }
        }
        if pred_sum.is_nan() || pred_sum <= 1e-9 {
            return Err(FitError::EmptyRender);
        }

        // Eq. 3.
        let a_sum = self.target.silhouette_sum;
        let (a, b) = (miss / a_sum, extra / pred_sum);
        let l_sil = (100.0 * (a + b)).powi(2);

        // Eq. 4.
        if !(c_sum > 1e-12 && c_max > 0.0) {
            return Err(FitError::EmptyRender);
        }
        let first = c_d2 / c_sum;
        let n_contour = self.target.contour.len() as f64;
        let eta_n = self.params.eta / n_contour;
        let mut coverage = 0.0;
        for &x in &self.target.contour {
            let r = 1.0 - c_m[x as usize] / c_max;
            coverage += r * r;
        }
        let l_cnt = first + eta_n * coverage;

        // Eq. 2.
        let tb = &self.target.target_box;
        let diag = tb.diagonal();
        let (eps_s, eps_p) = (self.params.scale_tolerance * diag, self.params.position_tolerance * diag);
        let ds = DVec2::new(bx.width() - tb.width(), bx.height() - tb.height());
        let dc = bx.center() - tb.center();
        let l_sc = (ds.length_squared() - eps_s * eps_s).max(0.0);
        let l_pos = (dc.length_squared() - eps_p * eps_p).max(0.0);

        let total = weights.silhouette * l_sil
            + weights.contour * l_cnt
            + weights.scale_barrier * l_sc
            + weights.position_barrier * l_pos;
        let terms = LossTerms {
            silhouette: l_sil,
            contour: l_cnt,
            scale_barrier: l_sc,
            position_barrier: l_pos,
            total,
        };
        if ![l_sil, l_cnt, l_sc, l_pos, total].iter().all(|v| v.is_finite()) {
            return Err(FitError::NonFinite);
        }
        let Some(grad) = grad else { return Ok(terms) };

        // ∂L_sil/∂Ŝ(p) = 2·100²(a + b) (−S_a(p)/ΣS_a + (1 − S_a(p) − b)/ΣŜ).
        // ∂L_cnt/∂C(p) = (D²(p) − first)/ΣC, plus the coverage term on C_a and at the arg-max.
        let k_sil = weights.silhouette * 2e4 * (a + b);
        let wc = weights.contour;
        // The backward pass reads these only inside the rendering's rectangle (it is `Some`: C_m
        // has a positive sum).
        let drawn = drawn.unwrap_or(rect);
        for j in drawn.j0..=drawn.j1 {
            let row = drawn.row(j, w);
            for (((ds, dc), &t), &d2) in self.d_sil[row.clone()]
                .iter_mut()
                .zip(self.d_cnt[row.clone()].iter_mut())
                .zip(&s_a[row.clone()])
                .zip(&self.target.distance2[row])
            {
                *ds = k_sil * (-t / a_sum + (1.0 - t - b) / pred_sum);
                *dc = wc * (d2 - first) / c_sum;
            }
        }
        let mut d_max = 0.0;
        for &x in &self.target.contour {
            let cx = c_m[x as usize];
            let r = 1.0 - cx / c_max;
            // (Outside the rendering's rectangle this entry is never read.)
            self.d_cnt[x as usize] -= wc * 2.0 * eta_n * r / c_max;
            d_max += 2.0 * eta_n * r * cx / (c_max * c_max);
        }
        self.d_cnt[c_arg] += wc * d_max;

        self.grad_screen.fill(DVec2::ZERO);
        self.raster.backward_screen(&self.d_sil, &self.d_cnt, &mut self.grad_screen)?;
        // Barriers through the extreme vertices: w = x_max − x_min, centre = (x_min + x_max)/2.
        let gs = if l_sc > 0.0 { 2.0 * weights.scale_barrier * ds } else { DVec2::ZERO };
        let gp = if l_pos > 0.0 { 2.0 * weights.position_barrier * dc } else { DVec2::ZERO };
        let [x_min, x_max, y_min, y_max] = arg;
        self.grad_screen[x_min].x += -gs.x + 0.5 * gp.x;
        self.grad_screen[x_max].x += gs.x + 0.5 * gp.x;
        self.grad_screen[y_min].y += -gs.y + 0.5 * gp.y;
        self.grad_screen[y_max].y += gs.y + 0.5 * gp.y;
        self.grad_vertices.fill(DVec3::ZERO);
        self.raster.screen_to_camera(&self.grad_screen, &mut self.grad_vertices)?;
        let (g, left) = pose_gradient_with_left(&self.local, pose, &self.grad_vertices);
        if !(g.q.is_finite() && g.t.is_finite() && g.s.is_finite() && left.is_finite()) {
            return Err(FitError::NonFinite);
        }
        self.last_left_rotation_grad = left;
        *grad = g;
        Ok(terms)
    }
}

/// The box of the projected vertices and the indices of the vertices at `[x_min, x_max, y_min,
/// y_max]` (first one on ties); `None` when no vertex is in front of the near plane.
fn projected_box<T: Real>(raster: &SoftRasterizer<T>, nv: usize) -> Option<(PixelBox, [usize; 4])> {
    let screen = raster.screen_positions();
    let mut arg = [usize::MAX; 4];
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (v, p) in screen.iter().enumerate().take(nv) {
        if !raster.is_projected(v) {
            continue;
        }
        if p.x < x0 {
            (x0, arg[0]) = (p.x, v);
        }
        if p.x > x1 {
            (x1, arg[1]) = (p.x, v);
        }
        if p.y < y0 {
            (y0, arg[2]) = (p.y, v);
        }
        if p.y > y1 {
            (y1, arg[3]) = (p.y, v);
        }
    }
    (arg[0] != usize::MAX).then_some((PixelBox { x0, y0, x1, y1 }, arg))
}

fn check_camera(c: &CameraIntrinsics) -> Result<(), FitError> {
    let ok = [c.fx, c.fy, c.cx, c.cy].iter().all(|v| v.is_finite()) && c.fx != 0.0 && c.fy != 0.0;
    if ok && c.width > 0 && c.height > 0 { Ok(()) } else { Err(FitError::BadCamera) }
}

/// Unit of the lateral optimiser coordinates, in object radii.
pub const LATERAL_UNIT_RADII: f64 = 5.0;

/// The axis-angle vector of a rotation matrix, angle in `[0, π]`.
fn rotation_vector(r: DMat3) -> DVec3 {
    let q = DQuat::from_mat3(&r).normalize();
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}

/// Floating-point type of the soft rasterizer's pixel kernels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum KernelPrecision {
    /// Twice as fast; the rendering agrees with `F64` to about 10⁻⁶.
    #[default]
    F32,
    F64,
}

/// The smallest crop side a coarse level of [`FitOptions`] uses, pixels: a level that would be
/// smaller is left out.
pub const MIN_LEVEL_CROP: u32 = 64;

/// Settings of [`fit_object`]; the defaults are the paper's losses and step, run coarse to fine.
///
/// Coarse to fine: the fit first runs `coarse_iterations` Adam steps on each of `coarse_levels`
/// smaller crops of the same image region (each half the side of the next, down from
/// `crop_size`), then polishes at `crop_size`. The optimiser coordinates do not depend on the
/// crop's resolution (see the module docs), so each level starts where the previous one's best
/// iterate was, with a fresh Adam. The contour weight ramps from its first to its last value over
/// the coarse levels (over the whole fit without them); the full-resolution level runs at the
/// last weight, the one its best iterate is judged at, and stops when its best `L_sil + L_cnt`
/// has converged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    /// Adam steps over all levels at most: the coarse levels' share, the rest (at least one) at
    /// full resolution.
    pub iterations: usize,
    pub learning_rate: f64,
    /// Side of the square crop, pixels.
    pub crop_size: u32,
    /// Crop side over the target box's larger side.
    pub crop_margin: f64,
    /// `w_c` at the first iteration and at the end of the ramp (linear in between; see above).
    pub contour_weight: (f64, f64),
    pub loss: LossParams,
    pub raster: SoftRasterParams,
    pub precision: KernelPrecision,
    /// Correct the initial scale from the rendered-to-target box ratio (see the module docs).
    pub box_scale_init: bool,
    /// Coarse levels before the full-resolution crop (levels under [`MIN_LEVEL_CROP`] pixels are
    /// left out); 0 fits at `crop_size` alone.
    pub coarse_levels: u32,
    /// Adam steps at each coarse level.
    pub coarse_iterations: usize,
    /// The full-resolution level stops once its best `L_sil + L_cnt` has not dropped by more than
    /// `converge_tolerance` of itself over the last `converge_window` iterations; 0 turns this
    /// off (every iteration runs).
    pub converge_window: usize,
    pub converge_tolerance: f64,
    /// The full-resolution level's learning rate as a fraction of `learning_rate`, after coarse
    /// levels (a single level always runs at `learning_rate`). It starts near the optimum, where
    /// the full rate overshoots: on the shipped objects' scenes a fresh Adam at 3e-3 found no
    /// better iterate at 384² for 20 steps, while a tenth of it gained 0.2–1 % IoU.
    pub fine_learning_rate_scale: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            iterations: 300,
            learning_rate: 3e-3,
            crop_size: 384,
            crop_margin: 1.2,
            contour_weight: (0.3, 1.0),
            loss: LossParams::default(),
            raster: SoftRasterParams::default(),
            precision: KernelPrecision::F32,
            box_scale_init: true,
            coarse_levels: 0,
            coarse_iterations: 120,
            converge_window: 0,
            converge_tolerance: 1e-3,
            fine_learning_rate_scale: 1.0,
        }
    }
}

impl FitOptions {
    /// One level at `crop_size` for every iteration, no convergence test: the fit as the paper
    /// runs it (the default).
    pub fn single_level(self) -> Self {
        Self { coarse_levels: 0, converge_window: 0, ..self }
    }

    /// Two coarse levels of 120 iterations, then full resolution at a tenth of the learning rate
    /// until the best loss has not dropped by 10⁻³ of itself in 20 iterations.
    pub fn coarse_to_fine(self) -> Self {
        Self {
            coarse_levels: 2,
            coarse_iterations: 120,
            converge_window: 20,
            converge_tolerance: 1e-3,
            fine_learning_rate_scale: 0.1,
            ..self
        }
    }

    /// The crop side of each level, coarse to fine, with its most Adam steps.
    pub fn levels(&self) -> Vec<(u32, usize)> {
        let mut sizes: Vec<u32> = (1..=self.coarse_levels.min(16))
            .rev()
            .map(|k| self.crop_size >> k)
            .filter(|&s| s >= MIN_LEVEL_CROP)
            .collect();
        let coarse = sizes.len() * self.coarse_iterations;
        let fine = self.iterations.saturating_sub(coarse).max(1);
        let mut levels: Vec<(u32, usize)> = sizes.drain(..).map(|s| (s, self.coarse_iterations)).collect();
        levels.push((self.crop_size, fine));
        levels
    }
}

/// Why a fit (or its last level) ended.
#[derive(Clone, Debug, PartialEq)]
pub enum StopReason {
    /// Every iteration ran.
    IterationLimit,
    /// The best loss had converged (see [`FitOptions::converge_window`]) after this many steps of
    /// the full-resolution level.
    Converged { steps: usize },
    /// An evaluation failed part-way (e.g. the object left the crop): the best iterate so far was
    /// kept.
    Failed(FitError),
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::IterationLimit => write!(f, "iteration limit"),
            Self::Converged { steps } => write!(f, "converged after {steps} full-resolution steps"),
            Self::Failed(e) => write!(f, "stopped early: {e}"),
        }
    }
}

/// One level of a coarse-to-fine fit.
#[derive(Clone, Debug, PartialEq)]
pub struct LevelReport {
    /// Crop side, pixels.
    pub crop_size: u32,
    /// Adam steps taken.
    pub steps: usize,
    /// Index into [`FitResult::history`] of the level's best iterate.
    pub best_iteration: usize,
}

/// What [`fit_object`] found.
#[derive(Clone, Debug, PartialEq)]
pub struct FitResult {
    /// The full-resolution iterate with the lowest `L_sil + L_cnt`.
    pub pose: ObjectPose,
    /// The pose the optimisation started from (after the box scale correction).
    pub initial_pose: ObjectPose,
    /// IoU of the hard silhouette `Ŝ > ½` at `pose` with the binary target, in the
    /// full-resolution crop.
    pub iou: f64,
    /// Losses at `initial_pose` on the first level (total with the first contour weight).
    pub initial_loss: LossTerms,
    /// Losses at `pose` at full resolution (total with the last contour weight).
    pub final_loss: LossTerms,
    /// Index into `history` of `pose`.
    pub best_iteration: usize,
    /// Losses of every evaluated iterate, level after level (each level's steps plus one, the
    /// last after the final step), each total with that iteration's contour weight and in that
    /// level's pixels.
    pub history: Vec<LossTerms>,
    /// The levels, coarse to fine.
    pub levels: Vec<LevelReport>,
    /// The full-resolution crop camera the losses live in.
    pub crop: CropCamera,
    /// Set when an evaluation failed part-way (e.g. the object left the crop): the fit stopped
    /// there and kept the best iterate so far.
    pub stopped: Option<FitError>,
    /// Why the fit ended.
    pub stop: StopReason,
}

/// Refines the object pose against the target mask (paper §"Metric object placement", supplement
/// "Metric object reconstruction"): crop, box scale correction, Adam on `(ω, α, β, ζ, μ)` (see the
/// module docs) coarse to fine (see [`FitOptions`]), contour weight ramped linearly, best iterate
/// by `L_sil + L_cnt`.
pub fn fit_object(
    mesh: &TriMesh,
    camera: &CameraIntrinsics,
    target: &Mask,
    init: &ObjectPose,
    options: &FitOptions,
) -> Result<FitResult, FitError> {
    fit_object_with_progress(mesh, camera, target, init, options, &mut |_| {})
}

/// [`fit_object`], calling `progress` with the fraction of the iteration budget done (after each
/// step, and 1 at the end).
pub fn fit_object_with_progress(
    mesh: &TriMesh,
    camera: &CameraIntrinsics,
    target: &Mask,
    init: &ObjectPose,
    options: &FitOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<FitResult, FitError> {
    if !(options.learning_rate.is_finite() && options.learning_rate > 0.0) {
        return Err(FitError::BadOptions("the learning rate must be positive"));
    }
    if !(options.fine_learning_rate_scale.is_finite() && options.fine_learning_rate_scale > 0.0) {
        return Err(FitError::BadOptions("the full-resolution learning-rate scale must be positive"));
    }
    if !(options.contour_weight.0.is_finite() && options.contour_weight.1.is_finite()) {
        return Err(FitError::BadOptions("contour weights must be finite"));
    }
    if !(options.converge_tolerance.is_finite() && options.converge_tolerance >= 0.0) {
        return Err(FitError::BadOptions("the convergence tolerance must be finite and not negative"));
    }
    if !init.is_valid() {
        return Err(FitError::BadPose);
    }
    mesh.sanity_check()?;
    match options.precision {
        KernelPrecision::F32 => run_fit::<f32>(mesh, camera, target, init, options, progress),
        KernelPrecision::F64 => run_fit::<f64>(mesh, camera, target, init, options, progress),
    }
}

fn run_fit<T: Real>(
    mesh: &TriMesh,
    camera: &CameraIntrinsics,
    target: &Mask,
    init: &ObjectPose,
    options: &FitOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<FitResult, FitError> {
    let levels = options.levels();
    let objective = |size: u32| -> Result<ObjectObjective<T>, FitError> {
        let crop = CropTarget::new(camera, target, size, options.crop_margin)?;
        ObjectObjective::<T>::new(crop, mesh, options.raster, options.loss)
    };
    let (w0, w1) = options.contour_weight;
    // The ramp runs over the coarse levels, or over the only level.
    let ramp = if levels.len() > 1 {
        levels[..levels.len() - 1].iter().map(|l| l.1).sum::<usize>()
    } else {
        levels[0].1
    };
    let weight_at = |global: usize| {
        let n = ramp.max(1) as f64;
        LossWeights::paper(w0 + (w1 - w0) * (global as f64 / n).min(1.0))
    };
    let budget: usize = levels.iter().map(|l| l.1).sum();

    // Initial scale from the box ratio, keeping the mesh centre in place.
    let mut obj = objective(levels[0].0)?;
    let local = obj.local.clone();
    let bb =
        crate::geometry::Aabb::from_points(local.iter().map(|v| v.as_vec3())).ok_or(FitError::EmptyRender)?;
    let centre = bb.center().as_dvec3();
    let radius = local.iter().map(|v| (*v - centre).length()).fold(0.0, f64::max);
    let mut start = *init;
    obj.evaluate(&start, &weight_at(0), None).or_else(|e| match e {
        // The box is what matters here; an empty crop is fine if the scale fix brings it in.
        FitError::EmptyRender => Ok(LossTerms::default()),
        e => Err(e),
    })?;
    let rendered = obj.rendered_box().ok_or(FitError::MeshBehindCamera)?;
    if options.box_scale_init {
        let tb = obj.target.target_box;
        if !(rendered.width() > 1e-9 && rendered.height() > 1e-9) {
            return Err(FitError::DegenerateProjection);
        }
        let factor = ((tb.width() / rendered.width()) * (tb.height() / rendered.height())).sqrt();
        if !(factor.is_finite() && factor > 0.0) {
            return Err(FitError::DegenerateProjection);
        }
        let s0 = init.s * factor;
        start = ObjectPose { q: init.q, t: init.t + (init.s - s0) * (init.rotation() * centre), s: s0 };
    } else if !(rendered.width() > 0.0 || rendered.height() > 0.0) {
        return Err(FitError::DegenerateProjection);
    }
    let r = (radius * start.s).max(1e-9);

    // Optimiser coordinates (see the module docs): x = (ω, α, β, ζ, μ) with
    // R = exp([ω]×) R₀, centre c = z (a, b, 1), a = a₀ + α r/z₀, b = b₀ + β r/z₀,
    // z = z₀ exp(ζ r/z₀), s = s₀ (z/z₀) e^μ, t = c − s R c̃.
    let r0 = start.rotation();
    let c0 = start.s * (r0 * centre) + start.t;
    if c0.z.is_nan() || c0.z <= obj.raster.params().near_m {
        return Err(FitError::MeshBehindCamera);
    }
    let (z0, a0, b0) = (c0.z, c0.x / c0.z, c0.y / c0.z);
    let unit = r / z0;
    let lateral = LATERAL_UNIT_RADII * unit;
    let pose_of = |x: &[f64; 7]| {
        let rot = DMat3::from_quat(DQuat::from_scaled_axis(DVec3::new(x[0], x[1], x[2]))) * r0;
        let z = z0 * (x[5] * unit).exp();
        let c = z * DVec3::new(a0 + x[3] * lateral, b0 + x[4] * lateral, 1.0);
        let s = start.s * (z / z0) * x[6].exp();
        let q = rotation_vector(rot);
        let pose = ObjectPose { q, t: c - s * (rot * centre), s };
        (pose, rot, c, z)
    };

    let mut x = [0.0; 7];
    let mut history = Vec::with_capacity(budget + levels.len());
    let mut reports = Vec::with_capacity(levels.len());
    let mut stopped = None;
    let mut stop = StopReason::IterationLimit;
    let mut done = 0usize;
    let mut best = (start, 0usize, [0.0; 7]);
    let mut g = PoseGradient::default();
    for (level, &(size, steps)) in levels.iter().enumerate() {
        let fine = level + 1 == levels.len();
        if level > 0 {
            obj = objective(size)?;
            x = best.2;
        }
        let rate = if fine && levels.len() > 1 {
            options.learning_rate * options.fine_learning_rate_scale
        } else {
            options.learning_rate
        };
        let mut adam = Adam::new(7, rate);
        let (mut level_best, mut level_best_i, mut best_value) =
            (pose_of(&x).0, history.len(), f64::INFINITY);
        let mut level_best_x = x;
        // Best value at each step of this level, for the convergence test.
        let mut best_trace: Vec<f64> = Vec::with_capacity(steps + 1);
        let mut taken = 0usize;
        for i in 0..=steps {
            let (pose, rot, c, z) = pose_of(&x);
            let last = i == steps;
            let weights = if fine && levels.len() > 1 { LossWeights::paper(w1) } else { weight_at(done) };
            let terms = match obj.evaluate(&pose, &weights, if last { None } else { Some(&mut g) }) {
                Ok(t) => t,
                Err(e) => {
                    if i == 0 && (level == 0 || fine) {
                        return Err(e);
                    }
                    stopped = Some(e.clone());
                    stop = StopReason::Failed(e);
                    break;
                }
            };
            history.push(terms);
            if terms.selection() < best_value {
                (level_best, level_best_i, best_value, level_best_x) =
                    (pose, history.len() - 1, terms.selection(), x);
            }
            best_trace.push(best_value);
            if last {
                break;
            }
            let window = options.converge_window;
            if fine && window > 0 && i >= window {
                let before = best_trace[i - window];
                if before - best_value <= options.converge_tolerance * best_value.abs() {
                    stop = StopReason::Converged { steps: i };
                    break;
                }
            }
            // Chain (∂L/∂φ, ∂L/∂t, ∂L/∂s) at fixed t to the centre parameterisation: t = c − s R c̃.
            let rc = rot * centre;
            let d_phi = obj.last_left_rotation_grad - pose.s * rc.cross(g.t);
            let d_s = g.s - rc.dot(g.t);
            let d_omega = left_jacobian(DVec3::new(x[0], x[1], x[2])).transpose() * d_phi;
            let ray = DVec3::new(c.x / z, c.y / z, 1.0);
            let grad = [
                d_omega.x,
                d_omega.y,
                d_omega.z,
                g.t.x * z * lateral,
                g.t.y * z * lateral,
                (g.t.dot(ray) * z + d_s * pose.s) * unit,
                d_s * pose.s,
            ];
            if !grad.iter().all(|v| v.is_finite()) {
                stopped = Some(FitError::NonFinite);
                stop = StopReason::Failed(FitError::NonFinite);
                break;
            }
            adam.step(&mut x, &grad);
            taken += 1;
            done += 1;
            progress(done as f64 / budget as f64);
        }
        reports.push(LevelReport { crop_size: size, steps: taken, best_iteration: level_best_i });
        best = (level_best, level_best_i, level_best_x);
    }
    if done < budget {
        // Stopped early (converged or failed): the stage is done all the same.
        progress(1.0);
    }
    let initial_loss = history[0];
    let final_loss = obj.evaluate(&best.0, &LossWeights::paper(w1), None)?;
    Ok(FitResult {
        pose: best.0,
        initial_pose: start,
        iou: obj.hard_iou(),
        initial_loss,
        final_loss,
        best_iteration: best.1,
        history,
        levels: reports,
        crop: obj.target.camera,
        stopped,
        stop,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Vec3;
    use crate::synth::raster::{RasterMesh, RasterScene, full_mask};

    fn full_camera() -> CameraIntrinsics {
        CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, width: 640, height: 480 }
    }

    /// The exact hard rasterisation of `mesh` at `pose`.
    fn target_mask(mesh: &TriMesh, pose: &ObjectPose, camera: &CameraIntrinsics) -> Mask {
        let local: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
        let mut v = Vec::new();
        transform_vertices(&local, pose, &mut v);
        let placed = TriMesh::new(v.iter().map(|p| p.as_vec3()).collect(), mesh.triangles.clone());
        let scene =
            RasterScene::new(*camera).with_near(0.01).with_mesh(RasterMesh::uniform(placed, Vec3::ONE, 1));
        full_mask(&scene, 1)
    }

    fn cube() -> TriMesh {
        TriMesh::cuboid(Vec3::splat(-0.04), Vec3::splat(0.04))
    }

    fn true_pose() -> ObjectPose {
        ObjectPose { q: DVec3::new(0.35, -0.6, 0.25), t: DVec3::new(0.02, -0.01, 0.45), s: 1.0 }
    }

    #[test]
    fn pose_gradient_matches_finite_differences() {
        let local = [DVec3::new(0.1, -0.2, 0.3), DVec3::new(-0.05, 0.07, 0.02), DVec3::new(0.0, 0.1, -0.2)];
        let w = [DVec3::new(0.3, -1.0, 0.5), DVec3::new(1.2, 0.4, -0.7), DVec3::new(-0.2, 0.9, 0.1)];
        // L = Σ w_v · V_v + ½ Σ |V_v|², so g_v = w_v + V_v.
        let loss = |p: &ObjectPose| {
            let mut v = Vec::new();
            transform_vertices(&local, p, &mut v);
            v.iter().zip(&w).map(|(a, b)| a.dot(*b) + 0.5 * a.length_squared()).sum::<f64>()
        };
        for q in [DVec3::new(0.4, -0.3, 1.1), DVec3::ZERO, DVec3::new(1e-7, 0.0, -2e-7)] {
            let pose = ObjectPose { q, t: DVec3::new(0.1, 0.0, 0.5), s: 1.3 };
            let mut v = Vec::new();
            transform_vertices(&local, &pose, &mut v);
            let g: Vec<DVec3> = v.iter().zip(&w).map(|(a, b)| *a + *b).collect();
            let an = pose_gradient(&local, &pose, &g);
            let h = 1e-6;
            for c in 0..7 {
                let mut pp = pose;
                let mut pm = pose;
                match c {
                    0..3 => {
                        pp.q[c] += h;
                        pm.q[c] -= h;
                    }
                    3..6 => {
                        pp.t[c - 3] += h;
                        pm.t[c - 3] -= h;
                    }
                    _ => {
                        pp.s += h;
                        pm.s -= h;
                    }
                }
                let fd = (loss(&pp) - loss(&pm)) / (2.0 * h);
                let a = match c {
                    0..3 => an.q[c],
                    3..6 => an.t[c - 3],
                    _ => an.s,
                };
                assert!((fd - a).abs() < 1e-6 * (1.0 + a.abs()), "q {q}: component {c}: {fd} vs {a}");
            }
        }
        // The rotation agrees with the body module's exponential map.
        let q = DVec3::new(0.3, -1.2, 0.8);
        let r = ObjectPose { q, t: DVec3::ZERO, s: 1.0 }.rotation();
        let r32 = so3::exp(q.as_vec3());
        for c in 0..3 {
            assert!((r.col(c) - glam::Vec3::from(r32.col(c)).as_dvec3()).length() < 1e-6);
        }
    }

    #[test]
    fn distance_transform_is_exact() {
        let (w, h) = (23, 17);
        let mut rng = crate::math::Rng::new(5);
        let seeds: Vec<bool> = (0..w * h).map(|_| rng.next_f64() < 0.03).collect();
        assert!(seeds.iter().any(|&s| s));
        let d = squared_distance_transform(w, h, &seeds);
        for j in 0..h {
            for i in 0..w {
                let mut best = f64::INFINITY;
                for (k, _) in seeds.iter().enumerate().filter(|(_, s)| **s) {
                    let (x, y) = ((k % w) as f64 - i as f64, (k / w) as f64 - j as f64);
                    best = best.min(x * x + y * y);
                }
                assert_eq!(d[j * w + i], best, "pixel ({i}, {j})");
            }
        }
    }

    /// Central differences of the total under `weights` against the analytic gradient, per
    /// parameter, relative to the largest gradient component.
    fn check_gradient(obj: &mut ObjectObjective<f64>, pose: &ObjectPose, weights: &LossWeights, what: &str) {
        let mut an = PoseGradient::default();
        let terms = obj.evaluate(pose, weights, Some(&mut an)).unwrap();
        let an_v = [an.q.x, an.q.y, an.q.z, an.t.x, an.t.y, an.t.z, an.s];
        // Steps: 10⁻⁶ rad, 10⁻⁷ m (about 10⁻⁴ crop pixels), 10⁻⁶ in scale.
        let steps = [1e-6, 1e-6, 1e-6, 1e-7, 1e-7, 1e-7, 1e-6];
        let scale = an_v.iter().map(|v| v.abs()).fold(0.0, f64::max);
        assert!(scale > 0.0 && terms.total > 0.0, "{what}: no gradient ({terms:?})");
        let mut worst: f64 = 0.0;
        for c in 0..7 {
            let h = steps[c];
            let shifted = |d: f64| {
                let mut p = *pose;
                match c {
                    0..3 => p.q[c] += d,
                    3..6 => p.t[c - 3] += d,
                    _ => p.s += d,
                }
                p
            };
            let lp = obj.evaluate(&shifted(h), weights, None).unwrap().total;
            let lm = obj.evaluate(&shifted(-h), weights, None).unwrap().total;
            let fd = (lp - lm) / (2.0 * h);
            let err = (fd - an_v[c]).abs() / scale;
            worst = worst.max(err);
            assert!(
                err < 1e-3,
                "{what}: parameter {c}: finite difference {fd}, analytic {}, error {err:e}",
                an_v[c]
            );
        }
        eprintln!("{what}: worst relative error {worst:.1e}");
    }

    fn objective(mesh: &TriMesh, target_pose: &ObjectPose, size: u32) -> ObjectObjective<f64> {
        let cam = full_camera();
        let mask = target_mask(mesh, target_pose, &cam);
        let target = CropTarget::new(&cam, &mask, size, 1.2).unwrap();
        ObjectObjective::<f64>::new(target, mesh, SoftRasterParams::default(), LossParams::default()).unwrap()
    }

    #[test]
    fn loss_gradients_match_finite_differences() {
        let at = ObjectPose { q: DVec3::new(0.45, -0.5, 0.3), t: DVec3::new(0.024, -0.006, 0.46), s: 1.07 };
        // Barriers need the box off by more than their tolerance.
        let far = ObjectPose { q: DVec3::new(0.5, -0.45, 0.2), t: DVec3::new(0.035, 0.004, 0.47), s: 1.35 };
        for (name, mesh) in [("cube", cube()), ("icosphere", TriMesh::icosphere(Vec3::ZERO, 0.05, 1))] {
            let mut obj = objective(&mesh, &true_pose(), 48);
            let only = |sil, cnt, sc, pos| LossWeights {
                silhouette: sil,
                contour: cnt,
                scale_barrier: sc,
                position_barrier: pos,
            };
            check_gradient(&mut obj, &at, &only(1.0, 0.0, 0.0, 0.0), &format!("{name} L_sil"));
            check_gradient(&mut obj, &at, &only(0.0, 1.0, 0.0, 0.0), &format!("{name} L_cnt"));
            let terms = obj.evaluate(&far, &LossWeights::paper(1.0), None).unwrap();
            assert!(terms.scale_barrier > 0.0 && terms.position_barrier > 0.0, "{name}: {terms:?}");
            check_gradient(&mut obj, &far, &only(0.0, 0.0, 1.0, 0.0), &format!("{name} L_sc"));
            check_gradient(&mut obj, &far, &only(0.0, 0.0, 0.0, 1.0), &format!("{name} L_pos"));
            check_gradient(&mut obj, &at, &LossWeights::paper(0.65), &format!("{name} total"));
            check_gradient(&mut obj, &far, &LossWeights::paper(0.65), &format!("{name} total, far"));
        }
    }

    #[test]
    fn recovers_a_perturbed_cube() {
        let mesh = cube();
        let cam = full_camera();
        let truth = true_pose();
        let mask = target_mask(&mesh, &truth, &cam);
        // 10° about a generic axis, 3 cm sideways (in the image plane: the silhouette cannot tell
        // depth from scale), scale ×1.2.
        let axis = DVec3::new(0.3, 0.8, -0.5).normalize();
        let r0 = DQuat::from_axis_angle(axis, 10f64.to_radians()) * DQuat::from_scaled_axis(truth.q);
        let init = ObjectPose {
            q: r0.to_scaled_axis(),
            t: truth.t + 0.03 * DVec3::new(0.6, -0.8, 0.0),
            s: 1.2 * truth.s,
        };
        let fit = fit_object(&mesh, &cam, &mask, &init, &FitOptions::default().coarse_to_fine()).unwrap();
        let centre_err = (fit.pose.t - truth.t).length();
        let scale_err = (fit.pose.s / truth.s - 1.0).abs();
        let angle = (DQuat::from_scaled_axis(fit.pose.q).inverse() * DQuat::from_scaled_axis(truth.q))
            .to_scaled_axis()
            .length()
            .to_degrees();
        eprintln!(
            "IoU {:.4}, centre error {:.2} mm, scale error {:.2} %, rotation error {angle:.2}°, best iteration {}, \
             loss {:.1} → {:.1}",
            fit.iou,
            1e3 * centre_err,
            1e2 * scale_err,
            fit.best_iteration,
            fit.initial_loss.total,
            fit.final_loss.total
        );
        assert!(fit.stopped.is_none());
        let sizes: Vec<u32> = fit.levels.iter().map(|l| l.crop_size).collect();
        assert_eq!(sizes, [96, 192, 384]);
        assert_eq!(fit.history.len(), fit.levels.iter().map(|l| l.steps + 1).sum::<usize>());
        assert_eq!(fit.best_iteration, fit.levels[2].best_iteration);
        assert!(fit.levels[2].steps <= 60, "{:?}", fit.stop);
        assert!(fit.iou >= 0.9, "IoU {}", fit.iou);
        assert!(centre_err < 5e-3, "centre off by {centre_err} m");
        assert!(scale_err < 0.03, "scale off by {scale_err}");
        assert!(fit.final_loss.selection() < fit.initial_loss.selection());
    }

    #[test]
    fn coarse_to_fine_lands_where_the_single_level_fit_does() {
        let mesh = TriMesh::icosphere(Vec3::ZERO, 0.05, 2);
        let cam = full_camera();
        let truth = ObjectPose { q: DVec3::new(0.3, -0.2, 0.1), t: DVec3::new(-0.02, 0.01, 0.42), s: 1.0 };
        // An ellipsoid, so that rotation matters.
        let mesh = TriMesh::new(
            mesh.positions.iter().map(|p| *p * Vec3::new(1.0, 0.6, 0.8)).collect(),
            mesh.triangles.clone(),
        );
        let mask = target_mask(&mesh, &truth, &cam);
        let init = ObjectPose {
            q: truth.q + DVec3::new(0.08, 0.05, -0.06),
            t: truth.t + DVec3::new(0.012, -0.008, 0.0),
            s: 0.85,
        };
        let single = fit_object(&mesh, &cam, &mask, &init, &FitOptions::default().single_level()).unwrap();
        assert_eq!(single.history.len(), 301);
        assert_eq!(single.stop, StopReason::IterationLimit);
        let pyramid = fit_object(&mesh, &cam, &mask, &init, &FitOptions::default().coarse_to_fine()).unwrap();
        assert_eq!(pyramid.levels.len(), 3, "{:?}", pyramid.levels);
        eprintln!(
            "single: IoU {:.4}, s {:.4}; coarse to fine: IoU {:.4}, s {:.4}, levels {:?}",
            single.iou, single.pose.s, pyramid.iou, pyramid.pose.s, pyramid.levels
        );
        assert!((pyramid.iou - single.iou).abs() <= 0.005, "{} vs {}", pyramid.iou, single.iou);
        assert!(
            (pyramid.pose.s / single.pose.s - 1.0).abs() <= 0.005,
            "{} vs {}",
            pyramid.pose.s,
            single.pose.s
        );
        assert!((pyramid.pose.s / truth.s - 1.0).abs() < 0.03);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let mesh = cube();
        let cam = full_camera();
        let mask = target_mask(&mesh, &true_pose(), &cam);
        let opts = FitOptions { iterations: 3, crop_size: 32, ..FitOptions::default() };
        let fit = |mesh: &TriMesh, mask: &Mask, pose: &ObjectPose| fit_object(mesh, &cam, mask, pose, &opts);

        assert_eq!(fit(&mesh, &Mask::empty(640, 480), &true_pose()), Err(FitError::EmptyMask));
        assert!(matches!(fit(&mesh, &Mask::empty(64, 48), &true_pose()), Err(FitError::MaskSize { .. })));
        let behind = ObjectPose { t: DVec3::new(0.0, 0.0, -1.0), ..true_pose() };
        assert_eq!(fit(&mesh, &mask, &behind), Err(FitError::MeshBehindCamera));
        // A square in the camera's x–z plane through the optical centre projects onto a line.
        let flat = TriMesh::new(
            vec![
                Vec3::new(-0.05, 0.0, -0.05),
                Vec3::new(0.05, 0.0, -0.05),
                Vec3::new(0.05, 0.0, 0.05),
                Vec3::new(-0.05, 0.0, 0.05),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        );
        let edge_on = ObjectPose { q: DVec3::ZERO, t: DVec3::new(0.0, 0.0, 0.5), s: 1.0 };
        assert_eq!(fit_object(&flat, &cam, &mask, &edge_on, &opts), Err(FitError::DegenerateProjection));
        let nan = ObjectPose { s: f64::NAN, ..true_pose() };
        assert_eq!(fit(&mesh, &mask, &nan), Err(FitError::BadPose));
        let empty = TriMesh::default();
        assert!(matches!(fit(&empty, &mask, &true_pose()), Err(FitError::BadMesh(_))));
        let bad_cam = CameraIntrinsics { fx: 0.0, ..cam };
        assert_eq!(fit_object(&mesh, &bad_cam, &mask, &true_pose(), &opts), Err(FitError::BadCamera));
        // Far outside the crop: nothing renders there.
        let away = ObjectPose { t: DVec3::new(2.0, 0.0, 0.45), ..true_pose() };
        let r = fit(&mesh, &mask, &away);
        assert!(matches!(r, Err(FitError::EmptyRender) | Err(FitError::DegenerateProjection)), "{r:?}");
        // A regular run on the same small settings is fine and finite.
        let ok = fit(&mesh, &mask, &true_pose()).unwrap();
        assert!(ok.history.iter().all(|t| t.total.is_finite()) && ok.iou.is_finite());
    }

    /// 300 iterations on a 5120-face icosphere at 384²; run with
    /// `cargo test --release --lib object_fit_timing -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, run in release"]
    fn object_fit_timing() {
        let mesh = TriMesh::icosphere(Vec3::ZERO, 0.05, 4);
        assert_eq!(mesh.triangles.len(), 5120);
        let cam = full_camera();
        let truth = ObjectPose { q: DVec3::new(0.1, 0.2, 0.3), t: DVec3::new(0.01, 0.0, 0.4), s: 1.0 };
        let mask = target_mask(&mesh, &truth, &cam);
        let init = ObjectPose { t: truth.t + DVec3::new(0.01, -0.005, 0.0), s: 1.1, ..truth };
        for precision in [KernelPrecision::F32, KernelPrecision::F64] {
            let opts = FitOptions { precision, ..FitOptions::default() };
            let t0 = crate::optim::soft_silhouette::thread_cpu_seconds();
            let fit = fit_object(&mesh, &cam, &mask, &init, &opts).unwrap();
            let dt = crate::optim::soft_silhouette::thread_cpu_seconds() - t0;
            eprintln!(
                "{precision:?}: 300 iterations, 5120 faces, 384²: {:.3} s thread CPU ({:.2} ms per iteration), IoU {:.4}",
                dt,
                1e3 * dt / 301.0,
                fit.iou
            );
        }
    }
}
