//! Differentiable pieces of the metric object placement (the paper's silhouette and contour
//! refinement, Eq. 2–5) and of the grasp refinement (Eq. 7–11), on the CPU, with analytic
//! gradients.
//!
//! - [`adam`]: a plain, deterministic Adam optimiser over a flat parameter vector.
//! - [`crop`]: the mask-centred crop camera (a [`crate::camera::CameraIntrinsics`] in crop
//!   pixels), the target's continuous pixel box, and target-mask resampling.
//! - [`soft_silhouette`]: a soft (SoftRas-style) silhouette and contour of a camera-space triangle
//!   mesh in the crop camera, with its backward pass to the vertices; its pixel kernels in `f32` or
//!   `f64`.
//! - [`object_fit`]: the object transform `V_o = s R(q) Ṽ + t` and its derivatives, the losses
//!   (barriers, symmetric silhouette, contour), and [`object_fit::fit_object`], the 300-iteration
//!   refinement that keeps the best iterate.
//! - [`grasp_fit`]: the contact-aware joint refinement of arms, fingers and the object scale
//!   (Eq. 7–11) with analytic gradients through the body model, and [`grasp_fit::fit_grasp`], its
//!   coarse and fine Adam stages.

pub mod adam;
pub mod crop;
pub mod grasp_fit;
pub mod object_fit;
pub mod soft_silhouette;
