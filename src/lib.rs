//! grasphoi: the geometric core of GraspHOI.
//!
//! Upstream networks give a body, hands, an object mesh, depth and masks; grasphoi puts them in one
//! metric camera frame, seats the object against the grasping hand and refines arm and finger
//! articulation until the fingers touch the surface without sinking in.
//!
//! Layers, lowest first (see `ARCHITECTURE.md`):
//! - [`math`]: glam re-exports, a seeded random number generator, space conventions.
//! - [`geometry`]: triangle meshes, loaders, sampling, BVH queries, winding numbers, signed distance.
//! - [`metrics`]: the paper's hand–object and shape metrics, pure functions over meshes.
//! - [`viz`]: results to plain draw data (colour maps), no GPU types.
//! - [`render`]: the wgpu renderer, offscreen and (later) inside the editor; knows no pipeline types.
//! - [`cli`]: the command line, built on everything above.

pub mod cli;
pub mod geometry;
pub mod math;
pub mod metrics;
pub mod render;
pub mod viz;
