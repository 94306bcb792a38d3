//! The one integration-test binary: every integration test is a module here, so wgpu, egui and
//! gltf are linked once.

mod accuracy;
mod anim_editor;
mod app;
mod artist;
mod batch;
mod browser;
mod bundle;
mod cli;
mod export;
mod geometry;
mod golden_run;
mod grasp;
mod hostile;
mod import;
mod metrics;
mod pipeline;
mod render;
mod results;
mod schema;
mod shaders;
mod snapshot;
mod synth;
mod view;
