//! Synthetic scenes with exact ground truth: a body holding an object in front of a pinhole
//! camera, rendered to an RGB image, visible and amodal masks, a metric depth map and per-hand
//! masks.
//!
//! - [`raster`]: an exact, deterministic CPU rasterizer over camera-space meshes (labels, depth,
//!   normals, Lambert shading on a seeded background).

pub mod grasp;
pub mod noise;
pub mod raster;
pub mod scene;
pub mod write;
