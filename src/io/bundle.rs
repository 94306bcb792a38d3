//! Loading, validating and saving a scene bundle: a folder with `scene.json` and the files it
//! names. Validation collects every problem, each naming the file and the field, and never panics.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::DMat3;

use super::manifest::{BUILTIN_MAKEHUMAN, BodyEntry, FORMAT_V1, HandEntry, RigidPose, SceneManifest};
use crate::geometry::{LoadOptions, TriMesh, load_mesh};
use crate::raster::{DepthMap, Mask};

/// The manifest's file name inside a bundle folder.
pub const MANIFEST_FILE: &str = "scene.json";

/// One problem with a bundle: where (file, field) and what.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BundleIssue {
    /// The file the problem is in or about.
    pub file: PathBuf,
    /// The manifest field, dotted (`hands[0].mano.hand_pose[3]`); empty for the whole file.
    pub field: String,
    pub problem: String,
}

impl fmt::Display for BundleIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(f, "{}: {}", self.file.display(), self.problem)
        } else {
            write!(f, "{}: field `{}`: {}", self.file.display(), self.field, self.problem)
        }
    }
}

/// Why a bundle could not be loaded or saved.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// Every problem found, in manifest order.
    #[error("invalid scene bundle:\n{}", .0.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Invalid(Vec<BundleIssue>),
    #[error("cannot save the bundle to {path}: {message}")]
    Save { path: PathBuf, message: String },
}

impl BundleError {
    /// The problems of an invalid bundle (empty for save errors).
    pub fn issues(&self) -> &[BundleIssue] {
        match self {
            Self::Invalid(issues) => issues,
            Self::Save { .. } => &[],
        }
    }
}

/// A loaded, validated bundle: the manifest and the data its files hold.
#[derive(Clone, Debug)]
pub struct SceneBundle {
    /// The bundle folder; the manifest's paths are relative to it.
    pub root: PathBuf,
    pub manifest: SceneManifest,
    pub image: image::RgbImage,
    /// S_vis.
    pub object_mask: Mask,
    pub depth: DepthMap,
    /// The object mesh in its own frame, welded.
    pub object_mesh: TriMesh,
    pub amodal_mask: Option<Mask>,
    pub amodal_image: Option<image::RgbaImage>,
}

/// Collects issues against one file.
struct Issues {
    manifest_path: PathBuf,
    list: Vec<BundleIssue>,
}

impl Issues {
    fn manifest(&mut self, field: impl Into<String>, problem: impl Into<String>) {
        self.list.push(BundleIssue {
            file: self.manifest_path.clone(),
            field: field.into(),
            problem: problem.into(),
        });
    }

    fn file(&mut self, file: &Path, field: impl Into<String>, problem: impl Into<String>) {
        self.list.push(BundleIssue { file: file.to_owned(), field: field.into(), problem: problem.into() });
    }

    fn finite(&mut self, field: &str, values: &[f64]) -> bool {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            let at = if values.len() > 1 { format!("{field}[{i}]") } else { field.to_owned() };
            self.manifest(at, format!("must be a finite number, got {}", values[i]));
            false
        } else {
            true
        }
    }
}

impl SceneBundle {
    /// Loads and validates the bundle at `path`: a folder holding `scene.json`, or the manifest
    /// file itself. Every problem is reported at once.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, BundleError> {
        let path = path.as_ref();
        let manifest_path = if path.is_dir() { path.join(MANIFEST_FILE) } else { path.to_owned() };
        let root = manifest_path.parent().map_or_else(|| PathBuf::from("."), Path::to_owned);
        let mut issues = Issues { manifest_path: manifest_path.clone(), list: Vec::new() };
        let text = match std::fs::read_to_string(&manifest_path) {
            Ok(t) => t,
            Err(e) => {
                issues.manifest("", format!("cannot read the manifest: {e}"));
                return Err(BundleError::Invalid(issues.list));
            }
        };
        let quoted = quote_non_finite_literals(&text);
        let mut de = serde_json::Deserializer::from_str(&quoted);
        let manifest: SceneManifest = match serde_path_to_error::deserialize(&mut de) {
            Ok(m) => m,
            Err(e) => {
                let field = e.path().to_string();
                let field = if field == "." { String::new() } else { field };
                let inner = e.into_inner();
                let problem =
                    if inner.to_string().contains("\"NaN\"") || inner.to_string().contains("Infinity\"") {
                        format!("must be a finite number ({inner})")
                    } else {
                        format!("invalid manifest: {inner}")
                    };
                issues.manifest(field, problem);
                return Err(BundleError::Invalid(issues.list));
            }
        };
        let loaded = Self::load_parts(&root, &manifest, &mut issues);
        match loaded {
            Some((image, object_mask, depth, object_mesh, amodal_mask, amodal_image))
                if issues.list.is_empty() =>
            {
                Ok(Self { root, manifest, image, object_mask, depth, object_mesh, amodal_mask, amodal_image })
            }
            _ => Err(BundleError::Invalid(issues.list)),
        }
    }

    #[expect(clippy::type_complexity, reason = "private: the parts of Self in load order")]
    fn load_parts(
        root: &Path,
        m: &SceneManifest,
        issues: &mut Issues,
    ) -> Option<(image::RgbImage, Mask, DepthMap, TriMesh, Option<Mask>, Option<image::RgbaImage>)> {
        if m.format != FORMAT_V1 {
            issues.manifest("format", format!("unsupported format {:?}, expected {FORMAT_V1:?}", m.format));
        }
        validate_manifest_numbers(m, issues);
        validate_body_model(root, "body.model", &m.body.model, issues);
        let (w, h) = (m.camera.width, m.camera.height);

        let image = load_image(root, "image", &m.image, issues).map(|i| i.to_rgb8());
        if let Some(img) = &image
            && img.dimensions() != (w, h)
        {
            issues.file(
                &root.join(&m.image),
                "image",
                format!("image is {}×{} but camera.width×height is {w}×{h}", img.width(), img.height()),
            );
        }
        let mask = load_mask(root, "object.mask", &m.object.mask, (w, h), issues);
        let depth = load_depth(root, "depth", &m.depth, (w, h), issues);
        let mesh = match load_mesh(root.join(&m.object.mesh), LoadOptions::default()) {
            Ok(mesh) => Some(mesh),
            Err(e) => {
                issues.file(&root.join(&m.object.mesh), "object.mesh", e.to_string());
                None
            }
        };
        let amodal_mask =
            m.object.amodal_mask.as_ref().map(|p| load_mask(root, "object.amodal_mask", p, (w, h), issues));
        let amodal_image = m.object.amodal_image.as_ref().map(|p| {
            let img = load_image(root, "object.amodal_image", p, issues).map(|i| i.to_rgba8());
            if let Some(i) = &img
                && i.dimensions() != (w, h)
            {
                issues.file(
                    &root.join(p),
                    "object.amodal_image",
                    format!("image is {}×{} but the camera is {w}×{h}", i.width(), i.height()),
                );
            }
            img
        });
        if let Some(gt) = &m.ground_truth
            && let Some(obj) = &gt.object
        {
            let p = root.join(&obj.mesh);
            if !p.is_file() {
                issues.file(&p, "ground_truth.object.mesh", "file not found");
            }
        }
        Some((
            image?,
            mask?,
            depth?,
            mesh?,
            amodal_mask.map_or(Some(None), |x| x.map(Some))?,
            amodal_image.map_or(Some(None), |x| x.map(Some))?,
        ))
    }

    /// Saves this bundle as a new folder `out`: the manifest and a copy of every file it names.
    /// `out` must not exist yet (nothing is ever overwritten); the folder is written under a
    /// temporary name and renamed into place when complete.
    pub fn save_as(&self, out: impl AsRef<Path>) -> Result<(), BundleError> {
        let out = out.as_ref();
        let err = |message: String| BundleError::Save { path: out.to_owned(), message };
        if out.exists() {
            return Err(err("it already exists; choose a new folder (nothing is overwritten)".into()));
        }
        let name = out.file_name().ok_or_else(|| err("not a folder name".into()))?.to_string_lossy();
        let tmp = out.with_file_name(format!(".{name}.partial-{}", std::process::id()));
        let write = || -> Result<(), String> {
            std::fs::create_dir_all(&tmp).map_err(|e| format!("cannot create {}: {e}", tmp.display()))?;
            for rel in referenced_files(&self.manifest) {
                let (from, to) = (self.root.join(&rel), tmp.join(&rel));
                if let Some(parent) = to.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| format!("{}: {e}", parent.display()))?;
                }
                std::fs::copy(&from, &to).map_err(|e| format!("cannot copy {}: {e}", from.display()))?;
            }
            let json = serde_json::to_string_pretty(&self.manifest).map_err(|e| e.to_string())?;
            std::fs::write(tmp.join(MANIFEST_FILE), json + "\n").map_err(|e| e.to_string())?;
            std::fs::rename(&tmp, out).map_err(|e| format!("cannot move the finished folder into place: {e}"))
        };
        write().map_err(|message| {
            std::fs::remove_dir_all(&tmp).ok();
            err(message)
        })
    }
}

/// Python's `json` module writes non-finite floats as bare `NaN`, `Infinity` and `-Infinity`,
/// which JSON does not allow. Quoting them (outside strings) lets the parser report the exact
/// field that holds one instead of failing on the whole file.
fn quote_non_finite_literals(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.contains("NaN") && !text.contains("Infinity") {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 16);
    let (mut in_string, mut escaped) = (false, false);
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if let Some(token) = ["-Infinity", "Infinity", "NaN"].into_iter().find(|t| rest.starts_with(t)) {
            out.push('"');
            out.push_str(token);
            out.push('"');
            rest = &rest[token.len()..];
            continue;
        }
        in_string = c == '"';
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    std::borrow::Cow::Owned(out)
}

/// Every relative path the manifest names, in manifest order, without repeats.
pub fn referenced_files(m: &SceneManifest) -> Vec<String> {
    let mut files = vec![m.image.clone(), m.depth.clone(), m.object.mesh.clone(), m.object.mask.clone()];
    files.extend(m.object.amodal_image.iter().cloned());
    files.extend(m.object.amodal_mask.iter().cloned());
    if m.body.model != BUILTIN_MAKEHUMAN {
        files.push(m.body.model.clone());
    }
    if let Some(gt) = &m.ground_truth {
        files.extend(gt.object.iter().map(|o| o.mesh.clone()));
        if let Some(b) = &gt.body
            && b.model != BUILTIN_MAKEHUMAN
        {
            files.push(b.model.clone());
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    files.retain(|f| seen.insert(f.clone()));
    files
}

fn validate_manifest_numbers(m: &SceneManifest, issues: &mut Issues) {
    let c = &m.camera;
    for (field, v) in [("camera.fx", c.fx), ("camera.fy", c.fy)] {
        if !(v.is_finite() && v > 0.0) {
            issues.manifest(field, format!("must be a finite focal length > 0, got {v}"));
        }
    }
    issues.finite("camera.cx", &[c.cx]);
    issues.finite("camera.cy", &[c.cy]);
    if c.width == 0 || c.height == 0 {
        issues.manifest("camera.width", format!("image size must be positive, got {}×{}", c.width, c.height));
    }
    if let Some(p) = &m.object.pose_init {
        validate_pose("object.pose_init", p, issues);
    }
    validate_body("body", &m.body, issues);
    let mut sides = std::collections::BTreeSet::new();
    for (i, hand) in m.hands.iter().enumerate() {
        validate_hand(&format!("hands[{i}]"), hand, issues);
        validate_keypoint_range(&format!("hands[{i}].keypoints_2d"), &hand.keypoints_2d, c, issues);
        if !sides.insert(hand.side) {
            issues.manifest(format!("hands[{i}].side"), format!("a second {:?} hand", hand.side));
        }
    }
    if let Some(gt) = &m.ground_truth {
        if let Some(b) = &gt.body {
            validate_body("ground_truth.body", b, issues);
        }
        if let Some(o) = &gt.object {
            validate_pose("ground_truth.object.pose", &o.pose, issues);
        }
        for (i, h) in gt.hands.iter().enumerate() {
            validate_rotations(
                &format!("ground_truth.hands[{i}].mano.hand_pose"),
                &h.mano.hand_pose,
                15,
                issues,
            );
            issues.finite(&format!("ground_truth.hands[{i}].mano.global_orient"), &h.mano.global_orient);
        }
    }
}

fn validate_rotations(field: &str, rotations: &[[f64; 3]], expected: usize, issues: &mut Issues) {
    if rotations.len() != expected {
        issues.manifest(field, format!("needs {expected} axis-angle rotations, got {}", rotations.len()));
    }
    for (j, r) in rotations.iter().enumerate() {
        if let Some(k) = r.iter().position(|v| !v.is_finite()) {
            issues.manifest(format!("{field}[{j}][{k}]"), format!("must be finite, got {}", r[k]));
        }
    }
}

fn validate_body(field: &str, b: &BodyEntry, issues: &mut Issues) {
    issues.finite(&format!("{field}.global_orient"), &b.global_orient);
    issues.finite(&format!("{field}.transl"), &b.transl);
    issues.finite(&format!("{field}.betas"), &b.betas);
    validate_rotations(&format!("{field}.body_pose"), &b.body_pose, 21, issues);
}

fn validate_hand(field: &str, h: &HandEntry, issues: &mut Issues) {
    validate_box(&format!("{field}.box"), &h.bbox, issues);
    if let Some(b) = &h.object_box {
        validate_box(&format!("{field}.object_box"), b, issues);
    }
    issues.finite(&format!("{field}.mano.global_orient"), &h.mano.global_orient);
    validate_rotations(&format!("{field}.mano.hand_pose"), &h.mano.hand_pose, 15, issues);
    if h.keypoints_2d.len() != 21 {
        issues.manifest(
            format!("{field}.keypoints_2d"),
            format!("needs 21 keypoints [x, y, confidence], got {}", h.keypoints_2d.len()),
        );
    }
    for (j, k) in h.keypoints_2d.iter().enumerate() {
        issues.finite(&format!("{field}.keypoints_2d[{j}]"), k);
    }
}

/// How far outside the image a keypoint may lie, in image sizes: a hand partly out of the frame
/// has keypoints a little beyond its border, a detector's garbage (−1e30) lies far beyond this.
pub const KEYPOINT_RANGE_IMAGE_SIZES: f64 = 10.0;

/// Keypoints must lie within [`KEYPOINT_RANGE_IMAGE_SIZES`] times the image size of its origin:
/// `|x| ≤ 10 W`, `|y| ≤ 10 H`. (Non-finite ones are reported by `validate_hand`.)
fn validate_keypoint_range(
    field: &str,
    keypoints: &[[f64; 3]],
    c: &crate::camera::CameraIntrinsics,
    issues: &mut Issues,
) {
    let limit = [f64::from(c.width), f64::from(c.height)].map(|s| KEYPOINT_RANGE_IMAGE_SIZES * s);
    for (j, k) in keypoints.iter().enumerate() {
        if (0..2).any(|a| k[a].is_finite() && k[a].abs() > limit[a]) {
            issues.manifest(
                format!("{field}[{j}]"),
                format!(
                    "keypoint ({}, {}) lies far outside the {}×{} image (|x| ≤ {}, |y| ≤ {} px)",
                    k[0], k[1], c.width, c.height, limit[0], limit[1]
                ),
            );
        }
    }
}

fn validate_box(field: &str, b: &[f64; 4], issues: &mut Issues) {
    if issues.finite(field, b) && !(b[0] < b[2] && b[1] < b[3]) {
        issues.manifest(field, format!("must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1, got {b:?}"));
    }
}

fn validate_pose(field: &str, p: &RigidPose, issues: &mut Issues) {
    let flat: Vec<f64> = p.rotation.iter().flatten().copied().collect();
    let ok = issues.finite(&format!("{field}.rotation"), &flat)
        & issues.finite(&format!("{field}.translation"), &p.translation);
    if !(p.scale.is_finite() && p.scale > 0.0) {
        issues.manifest(format!("{field}.scale"), format!("must be finite and > 0, got {}", p.scale));
    }
    if ok {
        let r = p.rotation_matrix();
        let err = (r.transpose() * r - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0_f64, |a, &b| a.max(b.abs()));
        if err > 1e-3 || r.determinant() < 0.0 {
            issues.manifest(
                format!("{field}.rotation"),
                format!(
                    "must be a rotation matrix (orthonormal, det +1); |RᵀR − I| = {err:.2e}, det = {:.3}",
                    r.determinant()
                ),
            );
        }
    }
}

fn validate_body_model(root: &Path, field: &str, model: &str, issues: &mut Issues) {
    if model == BUILTIN_MAKEHUMAN {
        return;
    }
    let ext = Path::new(model).extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    if !matches!(ext.as_str(), "npz" | "glb" | "gltf") {
        issues.manifest(
            field,
            format!("unknown body model {model:?}: use {BUILTIN_MAKEHUMAN:?}, an SMPL-H .npz or a glTF skin"),
        );
    } else if !root.join(model).is_file() {
        issues.file(&root.join(model), field, "body model file not found");
    }
}

fn load_image(root: &Path, field: &str, rel: &str, issues: &mut Issues) -> Option<image::DynamicImage> {
    let path = root.join(rel);
    match image::open(&path) {
        Ok(img) => Some(img),
        Err(e) => {
            let problem = match e {
                image::ImageError::IoError(io) => format!("cannot read: {io}"),
                other => format!("not a readable PNG/JPEG image: {other}"),
            };
            issues.file(&path, field, problem);
            None
        }
    }
}

fn load_mask(root: &Path, field: &str, rel: &str, size: (u32, u32), issues: &mut Issues) -> Option<Mask> {
    let img = load_image(root, field, rel, issues)?.to_luma8();
    if img.dimensions() != size {
        issues.file(
            &root.join(rel),
            field,
            format!("mask is {}×{} but the image is {}×{}", img.width(), img.height(), size.0, size.1),
        );
        return None;
    }
    let (w, h) = img.dimensions();
    Mask::new(w, h, img.into_raw().into_iter().map(|v| v != 0).collect()).ok()
}

/// Reads a depth map: `.npy` float32/float64 (metres) or 16-bit PNG (millimetres).
pub fn read_depth(path: &Path) -> Result<DepthMap, String> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    match ext.as_str() {
        "npy" => {
            let read = |path: &Path| -> Result<ndarray::Array2<f32>, String> {
                let f32_err = match ndarray_npy::read_npy::<_, ndarray::Array2<f32>>(path) {
                    Ok(a) => return Ok(a),
                    Err(e) => e.to_string(),
                };
                ndarray_npy::read_npy::<_, ndarray::Array2<f64>>(path)
                    .map(|a| a.mapv(|v| v as f32))
                    .map_err(|_| format!("expected an H×W float32 or float64 array: {f32_err}"))
            };
            let a = read(path)?;
            let (h, w) = a.dim();
            Ok(DepthMap { width: w as u32, height: h as u32, values_m: a.iter().copied().collect() })
        }
        "png" => {
            let img = image::open(path).map_err(|e| format!("not a readable PNG: {e}"))?;
            let image::DynamicImage::ImageLuma16(img) = img else {
                return Err("a PNG depth map must be 16-bit grayscale (millimetres)".into());
            };
            let (w, h) = img.dimensions();
            Ok(DepthMap {
                width: w,
                height: h,
                values_m: img.into_raw().into_iter().map(|mm| f32::from(mm) / 1000.0).collect(),
            })
        }
        _ => Err(format!("unsupported depth format {ext:?}: use .npy (metres) or 16-bit .png (millimetres)")),
    }
}

fn load_depth(
    root: &Path,
    field: &str,
    rel: &str,
    size: (u32, u32),
    issues: &mut Issues,
) -> Option<DepthMap> {
    let path = root.join(rel);
    if !path.is_file() {
        issues.file(&path, field, "file not found");
        return None;
    }
    match read_depth(&path) {
        Ok(d) if (d.width, d.height) != size => {
            issues.file(
                &path,
                field,
                format!("depth is {}×{} (W×H) but the image is {}×{}", d.width, d.height, size.0, size.1),
            );
            None
        }
        Ok(d) if d.valid_count() == 0 => {
            issues.file(&path, field, "no valid depth pixel (all are 0 or non-finite)");
            None
        }
        Ok(d) => Some(d),
        Err(problem) => {
            issues.file(&path, field, problem);
            None
        }
    }
}
