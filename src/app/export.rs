//! The editor's exports: the shown run as the skinned, Y-up glTF scene `grasphoi run` writes
//! (`io::gltf_scene`: a keyframe per state, or the refined pose alone), the selected stage's
//! meshes as OBJ files (camera frame, metres), and what a view shows as a PNG. The files go where the user points a dialog;
//! an export never replaces an existing OBJ file.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use super::EditorApp;
use super::actions::Export;
use super::view_cache::View;
use crate::io::gltf_scene::{Keyframes, SceneExport, scene_glb};

impl EditorApp {
    /// Asks for a file (or folder, for OBJ) with a dialog and exports into it (never used by
    /// tests).
    pub fn export_dialog(&mut self, what: Export) {
        let result = match what {
            Export::Glb(keyframes) => rfd::FileDialog::new()
                .add_filter("glTF binary", &["glb"])
                .set_file_name("result.glb")
                .save_file()
                .map(|path| self.export_glb_keyframes(&path, keyframes)),
            Export::Obj => rfd::FileDialog::new()
                .set_title("Folder for the OBJ files")
                .pick_folder()
                .map(|dir| self.export_obj(&dir).map(drop)),
            Export::Png(view) => rfd::FileDialog::new()
                .add_filter("PNG", &["png"])
                .set_file_name("view.png")
                .save_file()
                .map(|path| self.export_png(view == View::Image, &path)),
        };
        if let Some(Err(e)) = result {
            self.status = format!("cannot export: {e:#}");
        }
    }

    /// The shown run's meshes at the selected stage: body, hand regions, object (camera frame).
    fn export_parts(&mut self) -> anyhow::Result<Vec<(String, crate::geometry::TriMesh, [f32; 4])>> {
        let state = self.stage_state().context("nothing to export yet")?;
        let mut parts = Vec::new();
        if let Some(body) = &state.body {
            parts.push(("body".to_owned(), body.clone(), [0.8, 0.62, 0.52, 1.0]));
        }
        for (side, region, _) in &state.hand_regions {
            let name = match side {
                crate::body::Side::Left => "hand_left",
                crate::body::Side::Right => "hand_right",
            };
            parts.push((name.to_owned(), region.clone(), [0.9, 0.55, 0.45, 1.0]));
        }
        if let Some(object) = &state.object {
            parts.push(("object".to_owned(), object.clone(), [0.3, 0.55, 0.8, 1.0]));
        }
        anyhow::ensure!(!parts.is_empty(), "the selected stage has no meshes");
        Ok(parts)
    }

    /// Writes the shown run as `grasphoi run`'s `result.glb` does, a keyframe per state.
    pub fn export_glb(&mut self, path: &Path) -> anyhow::Result<()> {
        self.export_glb_keyframes(path, Keyframes::All)
    }

    /// Writes the shown run as a skinned glTF scene with the chosen keyframes (`Keyframes::Last`:
    /// the refined pose alone, as `grasphoi run --keyframes refined`).
    pub fn export_glb_keyframes(&mut self, path: &Path, keyframes: Keyframes) -> anyhow::Result<()> {
        self.refuse_bundle_file(path)?;
        let scene = self.scene.as_ref().context("nothing to export yet")?;
        let states = self.run.result_states(&scene.bundle, &scene.model);
        anyhow::ensure!(!states.is_empty(), "nothing to export yet");
        let bytes = scene_glb(&SceneExport {
            model: &scene.model,
            camera: scene.bundle.manifest.camera,
            states: &states,
            object_mesh: Some(&scene.bundle.object_mesh),
            keyframes,
            photo: None,
        })?;
        crate::geometry::save::write_atomic(path, &bytes)
            .with_context(|| format!("cannot write {}", path.display()))?;
        self.status = format!("exported {}", path.display());
        Ok(())
    }

    /// Writes `body.obj`, `hand_*.obj` and `object.obj` of the selected stage into `dir`,
    /// refusing to replace files that exist.
    pub fn export_obj(&mut self, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
        let parts = self.export_parts()?;
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let paths: Vec<PathBuf> = parts.iter().map(|(name, _, _)| dir.join(format!("{name}.obj"))).collect();
        if let Some(existing) = paths.iter().find(|p| p.exists()) {
            anyhow::bail!("{} exists; choose an empty folder", existing.display());
        }
        for ((name, mesh, _), path) in parts.iter().zip(&paths) {
            crate::geometry::save::write_obj(
                mesh,
                path,
                &format!("grasphoi editor: {name}, camera space, metres"),
            )
            .with_context(|| format!("cannot write {}", path.display()))?;
        }
        self.status = format!("exported {} OBJ files to {}", paths.len(), dir.display());
        Ok(paths)
    }

    /// Saves what the 3D view (`image_view == false`) or the image view shows as a PNG.
    pub fn export_png(&mut self, image_view: bool, path: &Path) -> anyhow::Result<()> {
        self.refuse_bundle_file(path)?;
        let image = self.views.read_image(if image_view { View::Image } else { View::Orbit })?;
        let mut png = Vec::new();
        image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        crate::geometry::save::write_atomic(path, &png)
            .with_context(|| format!("cannot write {}", path.display()))?;
        self.status = format!("exported {}", path.display());
        Ok(())
    }

    /// Exports never replace a file the open bundle reads (the save dialog's "replace?" covers
    /// every other file).
    fn refuse_bundle_file(&self, path: &Path) -> anyhow::Result<()> {
        let Some(scene) = &self.scene else { return Ok(()) };
        let manifest = scene.bundle.root.join(crate::io::MANIFEST_FILE);
        let inputs = crate::io::results::bundle_inputs(&manifest, &scene.bundle, &[super::edits::EDITS_FILE]);
        match crate::io::results::same_file_as(path, &inputs) {
            Some(input) => {
                anyhow::bail!("{} is a file of the open bundle: export somewhere else", input.display())
            }
            None => Ok(()),
        }
    }
}
