//! Scene bundle IO: `scene.json` (format `grasphoi-scene/1`, documented in
//! `docs/scene-bundle.md`) plus the files it names.
//!
//! - [`manifest`]: the serde types of `scene.json`.
//! - [`bundle`]: [`SceneBundle::load`] (validates everything, reports every problem with its file
//!   and field) and [`SceneBundle::save_as`] (a new folder, written atomically).
//! - [`results`]: the results folder of `grasphoi run`, written whole (temporary sibling, one
//!   rename), locked, never over a file grasphoi did not write; `result.json`'s `files` section.
//! - [`gltf_anim`]: an animated glTF scene: channels sampled as glTF defines, rotation keys
//!   written back into the same animation.
//! - [`finite`]: the non-finite numbers of a typed value, by JSON path, before it is written.

pub mod bundle;
pub mod finite;
pub mod gltf_anim;
pub mod gltf_scene;
pub mod manifest;
pub mod params;
pub mod results;

pub use bundle::{BundleError, BundleIssue, MANIFEST_FILE, SceneBundle, read_depth};
pub use manifest::{FORMAT_V1, SceneManifest};
