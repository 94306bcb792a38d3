//! grasphoi: the geometric core of GraspHOI.
//!
//! Upstream networks give a body, hands, an object mesh, depth and masks; grasphoi puts them in one
//! metric camera frame, seats the object against the grasping hand and refines arm and finger
//! articulation until the fingers touch the surface without sinking in.
//!
//! Layers, lowest first (see `ARCHITECTURE.md`):
//! - [`math`]: glam re-exports, a seeded random number generator, space conventions.
//! - [`camera`]: the pinhole camera (`scene.json`'s intrinsics): projection, rays, back-projection.
//! - [`raster`]: binary masks and metric depth maps.
//! - [`phase`]: named phases of a stage, timed on the thread that runs them (`run --profile`).
//! - [`input`]: opening user files safely (regular files only, paths confined to their folder,
//!   bounded JSON, `.npy`/`.npz` headers checked before allocating).
//! - [`geometry`]: triangle meshes, loaders, sampling, BVH queries, winding numbers, signed distance.
//! - [`body`]: skinned body models on the SMPL-H layout (MakeHuman, glTF), MANO transfer, derivatives.
//! - [`io`]: the scene bundle (`scene.json` and its files): load, validate, save.
//! - [`metrics`]: the paper's hand–object and shape metrics, pure functions over meshes.
//! - [`synth`]: synthetic scenes with exact ground truth (CPU rasterizer: image, masks, depth).
//! - [`optim`]: Adam, the soft silhouette and contour with gradients, the object silhouette fit
//!   (Eq. 2–5) and the grasp fit (Eq. 7–11).
//! - [`pipeline`]: the eleven stages, each a thin function of the bundle, the configuration and
//!   earlier outputs; `run` orchestrates them and `PipelineRun` owns their state.
//! - [`viz`]: results to plain draw data (colour maps), no GPU types.
//! - [`render`]: the wgpu renderer, offscreen and inside the editor's window; knows no pipeline types.
//! - [`scene_view`]: pipeline state after any stage → what to draw (meshes, overlays, cameras).
//! - [`table`]: the results table (one row per `result.json`), its summaries and filters.
//! - [`app`]: the editor (eframe + egui): stage list, image and 3D views, live edits on a
//!   background thread, undo/redo.
//! - [`cli`]: the command line, built on everything above.

pub mod app;
pub mod body;
pub mod camera;
pub mod cli;
pub mod geometry;
pub mod import;
pub mod input;
pub mod io;
pub mod math;
pub mod metrics;
pub mod optim;
pub mod phase;
pub mod pipeline;
pub mod raster;
pub mod render;
pub mod scene_view;
pub mod synth;
pub mod table;
pub mod viz;
