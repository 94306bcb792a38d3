//! The one integration-test binary: every integration test is a module here, so wgpu, egui and
//! gltf are linked once.

mod accuracy;
mod app;
mod bundle;
mod cli;
mod geometry;
mod golden_run;
mod grasp;
mod hostile;
mod metrics;
mod pipeline;
mod render;
mod results;
mod shaders;
mod snapshot;
mod synth;
mod view;
