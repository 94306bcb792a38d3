//! The objective of the grasp fit, one function per term, and the evaluation loop that sums them
//! and carries their gradients to the parameters.
//!
//! Each term function returns one hand's unweighted term and adds its *weighted* gradient to the
//! hand's upstream gradients ([`Upstream`]: posed vertices and `s_o`; keypoint-like points), or,
//! for the regulariser, writes it straight into the hand's block of the parameter gradient. The
//! evaluation loop then takes the vertex and point gradients through one vector–Jacobian product
//! per hand. Which sums are f32 and which f64, and the order of every sum, are part of the result
//! (the pipeline's outputs are compared byte for byte with recorded ones).

use glam::{DQuat, Vec2, Vec3};

use super::problem::{
    ARM_JOINTS, HandProblem, JOINTS_PER_HAND, PARAMS_PER_HAND, POINTS_PER_HAND, Problem, Workspace,
    joint_param_f64,
};
use super::{ContactTerm, LossTerms, LossWeights};
use crate::body::{PosedSkeleton, so3};
use crate::camera::CameraIntrinsics;

/// Slack (m) for rounding in the bound that skips SDF look-ups of vertices far from the object.
const CULL_SLACK_M: f32 = 1e-6;

impl LossWeights {
    /// Eq. 11, the total `L = w_kp L_kp + w_cont L_cont + w_pen L_pen + w_reg L_reg`.
    pub(super) fn total(&self, t: &LossTerms) -> f64 {
        self.kp * t.kp + self.cont * t.cont + self.pen * t.pen + self.reg * t.reg
    }
}

/// The object scale at one iterate.
#[derive(Clone, Copy, Debug)]
struct ObjectScale {
    /// `s_o`, which scales the pairs' object points.
    s: f64,
    /// The scale the SDF grid is looked up with, `sdf_base · s_o`.
    grid: f32,
    /// `sdf_base`: `∂/∂s_o = sdf_base · ∂/∂(grid scale)`.
    base: f64,
}

/// Where the penetration and contact terms put their weighted gradients.
struct Upstream<'w> {
    /// `∂L/∂v` per vertex of [`HandProblem::vertices`].
    d_vertices: &'w mut [Vec3],
    /// `∂L/∂s_o`, over all hands.
    d_s: &'w mut f64,
}

/// The image point of `p` and the rows `∂u/∂p`, `∂v/∂p`; `None` behind the camera.
fn project_with_jacobian(camera: &CameraIntrinsics, p: Vec3) -> Option<(Vec2, Vec3, Vec3)> {
    let q = camera.project(p)?;
    let (fx, fy, z) = (camera.fx as f32, camera.fy as f32, p.z);
    let du = Vec3::new(fx / z, 0.0, -fx * p.x / (z * z));
    let dv = Vec3::new(0.0, fy / z, -fy * p.y / (z * z));
    Some((q, du, dv))
}

impl Problem<'_> {
    /// The loss terms at `params` under `w`; with `want_grad`, `∂(weighted total)/∂params` into
    /// `ws.grad` (all parameters, frozen ones included).
    pub(super) fn evaluate(
        &self,
        params: &[f64],
        w: LossWeights,
        squared: bool,
        ws: &mut Workspace,
        want_grad: bool,
    ) -> LossTerms {
        self.set_skeleton(params, ws);
        let u = params[self.scale_index()];
        let s = self.scale.value(u);
        let scale = ObjectScale { s, grid: s as f32 * self.sdf_base, base: f64::from(self.sdf_base) };
        let mut terms = LossTerms::default();
        let mut d_s = 0.0f64;
        let w_cont_hand = if self.contact_hands > 0 { w.cont / self.contact_hands as f64 } else { 0.0 };
        for (h, hand) in self.hands.iter().enumerate() {
            self.pose_vertices(hand, ws);
            ws.d_vertices.clear();
            ws.d_vertices.resize(hand.vertices.len(), Vec3::ZERO);
            let mut up = Upstream { d_vertices: &mut ws.d_vertices, d_s: &mut d_s };
            terms.pen += self.penetration(hand, &ws.posed, &mut ws.pen_cache[h], scale, w.pen, &mut up);
            let cont = self.contact(hand, &ws.posed, scale, squared, w_cont_hand, &mut up);
            if hand.contact != ContactTerm::None || !hand.closing.is_empty() {
                terms.cont += cont / self.contact_hands as f64;
            }
            terms.kp += self.keypoints(hand, &ws.skel, w.kp, &mut ws.d_points);
            let block = PARAMS_PER_HAND * h;
            let d_rotations =
                if want_grad { Some(&mut ws.grad[block..block + PARAMS_PER_HAND]) } else { None };
            terms.reg += self.regulariser(hand, params, h, w.reg, d_rotations);
            if want_grad {
                self.backpropagate(hand, block, ws);
            }
        }
        // The size anchor λ_s (ln s_o)², part of the regulariser.
        if self.scale_anchor > 0.0 {
            let l = s.ln();
            terms.reg += self.scale_anchor * l * l;
            d_s += w.reg * self.scale_anchor * 2.0 * l / s;
        }
        terms.total = w.total(&terms);
        if want_grad {
            let i = self.scale_index();
            ws.grad[i] = d_s * self.scale.derivative(u);
        }
        terms
    }

    /// Eq. 9 for one hand: `Σ_v [−S_{s_o}(v) − ε]₊²` over its region vertices.
    ///
    /// `S_s(v) = s S_0(v/s) ≥ s (S_0(q₀) − L ‖v/s − q₀‖)`, `q₀` the vertex's last look-up in
    /// `cache`: a vertex whose bound clears the margin contributes nothing and is not looked up
    /// (exact, only faster).
    fn penetration(
        &self,
        hand: &HandProblem,
        posed: &[Vec3],
        cache: &mut [(Vec3, f32)],
        scale: ObjectScale,
        w_pen: f64,
        up: &mut Upstream<'_>,
    ) -> f64 {
        let (sf, w_pen32) = (scale.grid, w_pen as f32);
        let mut pen = 0.0f64;
        let inv_s = 1.0 / sf;
        for (slot, &li) in cache.iter_mut().zip(&hand.region) {
            let v = posed[li as usize];
            let q = v * inv_s;
            let (q0, d0) = *slot;
            if sf * (d0 - self.lipschitz * (q - q0).length() - CULL_SLACK_M) >= -self.epsilon {
                continue;
            }
            // The value first; the gradient only for a vertex past the margin.
            let value = self.sdf.scaled_value(v, sf);
            *slot = (q, value * inv_s);
            let depth = -value - self.epsilon;
            if depth > 0.0 {
                let sd = self.sdf.scaled_value_and_gradient(v, sf);
                pen += f64::from(depth * depth);
                let g = -2.0 * depth;
                up.d_vertices[li as usize] += (w_pen32 * g) * sd.grad_p;
                *up.d_s += w_pen * scale.base * f64::from(g * sd.d_ds);
            }
        }
        pen
    }

    /// Eq. 8 for one hand: `ℓ_g`, the mean of `‖h_i − s_o o_j‖²` over its pairs (`squared`;
    /// otherwise of `‖h_i − s_o o_j‖`), or of `[S_{s_o}(v)]₊²` (`[S]₊`) over its palm vertices
    /// for nearest-surface contact. `w_hand` is `w_cont / |H|`.
    fn contact(
        &self,
        hand: &HandProblem,
        posed: &[Vec3],
        scale: ObjectScale,
        squared: bool,
        w_hand: f64,
        up: &mut Upstream<'_>,
    ) -> f64 {
        let (s, sf) = (scale.s, scale.grid);
        let wc = w_hand as f32;
        let mut cont = 0.0f64;
        match hand.contact {
            ContactTerm::Pairs => {
                let inv_n = 1.0 / hand.pairs.len() as f32;
                for &(li, o) in &hand.pairs {
                    // The pairs' object vertices are of the seated mesh itself: s_o alone.
                    let diff = posed[li as usize] - s as f32 * o;
                    if squared {
                        cont += f64::from(diff.length_squared() * inv_n);
                        let g = (2.0 * inv_n) * diff;
                        up.d_vertices[li as usize] += wc * g;
                        *up.d_s -= w_hand * f64::from(g.dot(o));
                    } else {
                        let r = diff.length();
                        cont += f64::from(r * inv_n);
                        if r > 1e-12 {
                            let g = (inv_n / r) * diff;
                            up.d_vertices[li as usize] += wc * g;
                            *up.d_s -= w_hand * f64::from(g.dot(o));
                        }
                    }
                }
            }
            ContactTerm::Surface => {
                let inv_n = 1.0 / hand.palm.len() as f32;
                for &li in &hand.palm {
                    let sd = self.sdf.scaled_value_and_gradient(posed[li as usize], sf);
                    if sd.value > 0.0 {
                        let (term, g) = outside_pull(sd.value, inv_n, squared);
                        cont += f64::from(term);
                        up.d_vertices[li as usize] += (wc * g) * sd.grad_p;
                        *up.d_s += w_hand * scale.base * f64::from(g * sd.d_ds);
                    }
                }
            }
            ContactTerm::None => {}
        }
        // Closing: each closing finger's candidate nearest the surface is drawn onto it,
        // `[min_v S(v)]₊²` (coarse stage: `[·]₊`), averaged over the closing fingers.
        if !hand.closing.is_empty() {
            let inv_f = 1.0 / hand.closing.len() as f32;
            for candidates in &hand.closing {
                let mut best: Option<(u32, f32)> = None;
                for &li in candidates {
                    let value = self.sdf.scaled_value(posed[li as usize], sf);
                    if best.is_none_or(|(_, b)| value < b) {
                        best = Some((li, value));
                    }
                }
                let Some((li, value)) = best else { continue };
                if value > 0.0 {
                    let sd = self.sdf.scaled_value_and_gradient(posed[li as usize], sf);
                    let (term, g) = outside_pull(sd.value, inv_f, squared);
                    cont += f64::from(term);
                    up.d_vertices[li as usize] += (wc * g) * sd.grad_p;
                    *up.d_s += w_hand * scale.base * f64::from(g * sd.d_ds);
                }
            }
        }
        cont
    }

    /// Eq. 7 for one hand: the confidence-weighted MSE of the projected finger joints against
    /// the WiLoR keypoints plus the MSE of the projected arm joints against their starting
    /// projections, with `∂(w_kp L_kp)/∂point` into `d_points`.
    fn keypoints(
        &self,
        hand: &HandProblem,
        skel: &PosedSkeleton,
        w_kp: f64,
        d_points: &mut [Vec3; POINTS_PER_HAND],
    ) -> f64 {
        let w_kp = w_kp as f32;
        let mut kp = 0.0f64;
        for (k, d_point) in d_points.iter_mut().enumerate() {
            *d_point = Vec3::ZERO;
            let wk = hand.point_weights[k];
            if wk <= 0.0 {
                continue;
            }
            let x = self.model.point_position(skel, hand.points[k]);
            let Some((q, du, dv)) = project_with_jacobian(self.camera, x) else { continue };
            let r = q - hand.targets[k];
            kp += f64::from(wk * r.length_squared());
            *d_point = (w_kp * 2.0 * wk) * (r.x * du + r.y * dv);
        }
        kp
    }

    /// Eq. 10 for hand `h` (f64): `λ/n Σ_k [d_k² + α B(d_k)]` over its arm group (no barrier)
    /// and its finger group, `d_k` the angle of `R⁰_kᵀ R_k`. With `d_rotations` (the hand's block
    /// of the parameter gradient) the weighted gradient `w_reg ∇_θ` is written there.
    fn regulariser(
        &self,
        hand: &HandProblem,
        params: &[f64],
        h: usize,
        w_reg: f64,
        mut d_rotations: Option<&mut [f64]>,
    ) -> f64 {
        let mut reg = 0.0f64;
        for k in 0..JOINTS_PER_HAND {
            let finger = k >= ARM_JOINTS;
            let (lambda, n) = if finger {
                (self.reg_fingers, (JOINTS_PER_HAND - ARM_JOINTS) as f64)
            } else {
                (self.reg_arms, ARM_JOINTS as f64)
            };
            let scale = lambda / n;
            if scale == 0.0 {
                if let Some(d) = d_rotations.as_deref_mut() {
                    d[3 * k..3 * k + 3].fill(0.0);
                }
                continue;
            }
            let theta = joint_param_f64(params, h, k);
            let r0 = hand.reference[k];
            let phi = so3::log_f64(r0.conjugate() * DQuat::from_scaled_axis(theta));
            let d = phi.length();
            let mut value = d * d;
            // ∂value/∂φ direction: 2φ for d², α B'(d) φ/d for the barrier.
            let mut coef = 2.0;
            let tau = hand.barrier_tau[k];
            if finger && self.barrier_alpha != 0.0 && d > tau {
                let x = (d - tau) / tau;
                value += self.barrier_alpha * x.powf(self.barrier_power);
                let db = self.barrier_power / tau * x.powf(self.barrier_power - 1.0);
                coef += self.barrier_alpha * db / d;
            }
            reg += scale * value;
            // The anatomical joint-limit prior of the finger joints (`body::limits`).
            let (mut lim, mut lim_grad) = if finger && self.joint_limits > 0.0 {
                let (v, g) = hand.limits.joints[k - ARM_JOINTS].prior(theta);
                (self.joint_limits * v, self.joint_limits * g)
            } else {
                (0.0, glam::DVec3::ZERO)
            };
            // The hinge prior: no abduction or twist where the joint has none of its own.
            if finger && self.hinge > 0.0 {
                let (v, g) = hand.limits.joints[k - ARM_JOINTS].hinge(theta);
                lim += self.hinge * v;
                lim_grad += self.hinge * g;
            }
            reg += lim;
            if let Some(d) = d_rotations.as_deref_mut() {
                let g = so3::left_jacobian_f64(theta).transpose() * (r0 * (coef * phi)) * (w_reg * scale)
                    + lim_grad * w_reg;
                d[3 * k..3 * k + 3].copy_from_slice(&g.to_array());
            }
        }
        reg
    }

    /// Adds `ws.d_vertices` and `ws.d_points` of `hand`, taken to its joint rotations by one
    /// vector–Jacobian product, to the hand's block of `ws.grad` (from `block`).
    fn backpropagate(&self, hand: &HandProblem, block: usize, ws: &mut Workspace) {
        ws.active_ids.clear();
        ws.active_grads.clear();
        for (&v, &g) in hand.vertices.iter().zip(&ws.d_vertices) {
            if g != Vec3::ZERO {
                ws.active_ids.push(v);
                ws.active_grads.push(g);
            }
        }
        self.model.pose_vjp_with(
            &ws.skel,
            &ws.active_ids,
            &ws.active_grads,
            &hand.points,
            &ws.d_points,
            &hand.joints,
            &mut ws.scratch,
            &mut ws.vjp,
        );
        for (k, r) in ws.vjp.rotations.iter().enumerate() {
            for c in 0..3 {
                ws.grad[block + 3 * k + c] += f64::from(r[c]);
            }
        }
    }
}

/// The one-sided pull of a point at signed distance `value > 0` outside the object, weighted by
/// `weight`: `w·s²` (or `w·s` in the coarse stage), and its derivative in `s`.
fn outside_pull(value: f32, weight: f32, squared: bool) -> (f32, f32) {
    if squared { (value * value * weight, 2.0 * value * weight) } else { (value * weight, weight) }
}
