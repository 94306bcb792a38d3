//! Scene bundle IO: `scene.json` (format `grasphoi-scene/1`, documented in
//! `docs/scene-bundle.md`) plus the files it names.
//!
//! - [`manifest`]: the serde types of `scene.json`.
//! - [`bundle`]: [`SceneBundle::load`] (validates everything, reports every problem with its file
//!   and field) and [`SceneBundle::save_as`] (a new folder, written atomically).

pub mod bundle;
pub mod manifest;

pub use bundle::{BundleError, BundleIssue, MANIFEST_FILE, SceneBundle, read_depth};
pub use manifest::{FORMAT_V1, SceneManifest};
