//! Loading, validating and saving a scene bundle: a folder with `scene.json` and the files it
//! names. Validation collects every problem, each naming the file and the field, and never panics.
//!
//! Every input is untrusted, and read so that none can crash, hang, exhaust memory or reach
//! outside the bundle (the rules are listed in `docs/scene-bundle.md`):
//! - every path the manifest names must stay inside the bundle folder
//!   ([`crate::input::relative_inside`]) and be a regular file ([`crate::input::regular_file`]);
//! - the manifest is at most [`crate::input::MAX_JSON_BYTES`] and may start with a UTF-8 BOM;
//! - numbers must be physically sensible, not merely finite ([`MAX_IMAGE_SIDE`],
//!   [`MAX_IMAGE_PIXELS`], [`FOCAL_RANGE`], [`MAX_TRANSLATION_M`], [`SCALE_RANGE`],
//!   [`MAX_ROTATION_RAD`], [`MAX_ABS_BETA`], [`MAX_BETAS`], pixel positions within one image size
//!   of the image), so absurd values fail here with their field and not stages later;
//! - an image's size is read from its header and checked against the camera before it is decoded,
//!   and decoding is bounded by `image::Limits`; a depth `.npy` header is checked against the file
//!   length and the camera before its array is allocated;
//! - a mask is read at its own bit depth: a pixel is set when any grey or colour sample (not
//!   alpha) is nonzero, for 8- and 16-bit grey, grey-alpha, RGB and RGBA alike.

use std::fmt;
use std::path::{Path, PathBuf};

use glam::DMat3;

use image::ImageDecoder as _;

use super::manifest::{BUILTIN_MAKEHUMAN, BodyEntry, FORMAT_V1, HandEntry, RigidPose, SceneManifest};
use crate::geometry::{LoadOptions, TriMesh, load_mesh_with_warnings};
use crate::input::npy::NpyFile;
use crate::raster::{DepthMap, Mask};

/// The manifest's file name inside a bundle folder.
pub const MANIFEST_FILE: &str = "scene.json";

/// Largest accepted image side (camera, image, masks, depth), pixels.
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// Largest accepted image, pixels (50 megapixels: 150 MB as RGB).
pub const MAX_IMAGE_PIXELS: u64 = 50_000_000;

/// Accepted focal lengths `fx`, `fy` as multiples of the image's larger side: fields of view from
/// about 169° down to 0.6°.
pub const FOCAL_RANGE: [f64; 2] = [0.05, 100.0];

/// Farthest accepted translation (object, body) from the camera, metres.
pub const MAX_TRANSLATION_M: f64 = 1000.0;

/// Accepted object scales (`pose.scale`).
pub const SCALE_RANGE: [f64; 2] = [1e-3, 1e3];

/// Largest accepted axis-angle rotation, radians (about 16 turns; every rotation needs at most π).
pub const MAX_ROTATION_RAD: f64 = 100.0;

/// Largest accepted shape coefficient magnitude `|β_k|` (SMPL's are a few standard deviations).
pub const MAX_ABS_BETA: f64 = 100.0;

/// Most shape coefficients accepted (SMPL-X has 300).
pub const MAX_BETAS: usize = 300;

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
    /// What loading changed or noticed without refusing the bundle (an inside-out object mesh
    /// flipped), each with its file and field.
    pub warnings: Vec<BundleIssue>,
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

    /// Finite and each within `[lo, hi]` (`what` says what the range is).
    fn within(&mut self, field: &str, values: &[f64], lo: f64, hi: f64, what: &str) -> bool {
        if !self.finite(field, values) {
            return false;
        }
        match values.iter().position(|v| !(lo..=hi).contains(v)) {
            Some(i) => {
                let at = if values.len() > 1 { format!("{field}[{i}]") } else { field.to_owned() };
                self.manifest(at, format!("must be {what} ({lo} to {hi}), got {}", number(values[i])));
                false
            }
            None => true,
        }
    }

    /// A translation: finite and within [`MAX_TRANSLATION_M`] of the camera.
    fn translation(&mut self, field: &str, t: &[f64; 3]) {
        if self.finite(field, t) {
            let norm = t.iter().fold(0.0_f64, |a, v| a.hypot(*v));
            if norm > MAX_TRANSLATION_M {
                self.manifest(
                    field,
                    format!("must be within {MAX_TRANSLATION_M} m of the camera, got |t| = {norm:.3e} m"),
                );
            }
        }
    }

    /// An axis-angle rotation: finite and at most [`MAX_ROTATION_RAD`].
    fn axis_angle(&mut self, field: &str, r: &[f64; 3]) {
        if self.finite(field, r) {
            let angle = r.iter().fold(0.0_f64, |a, v| a.hypot(*v));
            if angle > MAX_ROTATION_RAD {
                self.manifest(
                    field,
                    format!(
                        "must be an axis-angle rotation of at most {MAX_ROTATION_RAD} rad, got {angle:.3e}"
                    ),
                );
            }
        }
    }

    /// A path the manifest names: inside the bundle folder, as a path under `root`.
    fn inside(&mut self, root: &Path, field: &str, rel: &str) -> Option<PathBuf> {
        match crate::input::relative_inside(rel) {
            Ok(p) => Some(root.join(p)),
            Err(problem) => {
                self.manifest(field, format!("must be a path inside the bundle folder: {problem}"));
                None
            }
        }
    }
}

/// A field's path as the bundle's messages spell it: `hands[0].mano.extra`.
fn dotted_path(path: &serde_ignored::Path<'_>) -> String {
    use serde_ignored::Path;
    match path {
        Path::Root => String::new(),
        Path::Seq { parent, index } => format!("{}[{index}]", dotted_path(parent)),
        Path::Map { parent, key } => {
            let parent = dotted_path(parent);
            if parent.is_empty() { key.clone() } else { format!("{parent}.{key}") }
        }
        Path::Some { parent } | Path::NewtypeStruct { parent } | Path::NewtypeVariant { parent } => {
            dotted_path(parent)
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
        let text = match crate::input::read_json_text(&manifest_path, crate::input::MAX_JSON_BYTES) {
            Ok(t) => t,
            Err(e) => {
                issues.manifest("", format!("cannot read the manifest: {e}"));
                return Err(BundleError::Invalid(issues.list));
            }
        };
        let quoted = quote_non_finite_literals(&text);
        let mut de = serde_json::Deserializer::from_str(&quoted);
        // Unknown fields are ignored (a newer writer's extra fields must not break this reader)
        // but each is named in a warning, so a misspelt optional field is not silently lost.
        let mut unknown = Vec::new();
        let mut note = |path: serde_ignored::Path<'_>| unknown.push(dotted_path(&path));
        let tracked = serde_ignored::Deserializer::new(&mut de, &mut note);
        let manifest: SceneManifest = match serde_path_to_error::deserialize(tracked) {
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
        let mut warnings: Vec<BundleIssue> = unknown
            .into_iter()
            .map(|field| BundleIssue {
                file: manifest_path.clone(),
                field,
                problem: "unknown field, ignored (see docs/scene-bundle.schema.json)".into(),
            })
            .collect();
        let loaded = Self::load_parts(&root, &manifest, &mut issues, &mut warnings);
        match loaded {
            Some((image, object_mask, depth, object_mesh, amodal_mask, amodal_image))
                if issues.list.is_empty() =>
            {
                Ok(Self {
                    root,
                    manifest,
                    image,
                    object_mask,
                    depth,
                    object_mesh,
                    amodal_mask,
                    amodal_image,
                    warnings,
                })
            }
            _ => Err(BundleError::Invalid(issues.list)),
        }
    }

    #[expect(clippy::type_complexity, reason = "private: the parts of Self in load order")]
    fn load_parts(
        root: &Path,
        m: &SceneManifest,
        issues: &mut Issues,
        warnings: &mut Vec<BundleIssue>,
    ) -> Option<(image::RgbImage, Mask, DepthMap, TriMesh, Option<Mask>, Option<image::RgbaImage>)> {
        if m.format != FORMAT_V1 {
            issues.manifest("format", format!("unsupported format {:?}, expected {FORMAT_V1:?}", m.format));
        }
        validate_manifest_numbers(m, issues);
        validate_body_model(root, "body.model", &m.body.model, issues);
        let (w, h) = (m.camera.width, m.camera.height);

        let image = issues.inside(root, "image", &m.image).and_then(|path| {
            let mismatch = |iw, ih| format!("image is {iw}×{ih} but camera.width×height is {w}×{h}");
            load_image(&path, "image", (w, h), mismatch, issues).map(|i| i.to_rgb8())
        });
        let mask = issues
            .inside(root, "object.mask", &m.object.mask)
            .and_then(|path| load_mask(&path, "object.mask", (w, h), issues));
        let depth = issues
            .inside(root, "depth", &m.depth)
            .and_then(|path| load_depth(&path, "depth", (w, h), issues));
        let mesh =
            issues.inside(root, "object.mesh", &m.object.mesh).and_then(
                |path| match load_mesh_with_warnings(&path, LoadOptions::default()) {
                    Ok((mesh, noticed)) => {
                        warnings.extend(noticed.into_iter().map(|warning| BundleIssue {
                            file: path.clone(),
                            field: "object.mesh".into(),
                            problem: warning.to_string(),
                        }));
                        Some(mesh)
                    }
                    Err(e) => {
                        issues.file(&path, "object.mesh", e.to_string());
                        None
                    }
                },
            );
        let amodal_mask = m.object.amodal_mask.as_ref().map(|p| {
            issues
                .inside(root, "object.amodal_mask", p)
                .and_then(|path| load_mask(&path, "object.amodal_mask", (w, h), issues))
        });
        let amodal_image = m.object.amodal_image.as_ref().map(|p| {
            issues.inside(root, "object.amodal_image", p).and_then(|path| {
                let mismatch = |iw, ih| format!("image is {iw}×{ih} but the camera is {w}×{h}");
                load_image(&path, "object.amodal_image", (w, h), mismatch, issues).map(|i| i.to_rgba8())
            })
        });
        if let Some(gt) = &m.ground_truth {
            if let Some(obj) = &gt.object
                && let Some(p) = issues.inside(root, "ground_truth.object.mesh", &obj.mesh)
                && let Err(e) = crate::input::regular_file(&p)
            {
                issues.file(&p, "ground_truth.object.mesh", file_problem(&e));
            }
            if let Some(b) = &gt.body {
                validate_body_model(root, "ground_truth.body.model", &b.model, issues);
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
                // The manifest is a public field: check its paths again, never copy from or to
                // outside the two folders, and never wait on a FIFO.
                let inside = crate::input::relative_inside(&rel)?;
                let (from, to) = (self.root.join(&inside), tmp.join(&inside));
                crate::input::regular_file(&from)
                    .map_err(|e| format!("cannot copy {}: {e}", from.display()))?;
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
pub(crate) fn quote_non_finite_literals(text: &str) -> std::borrow::Cow<'_, str> {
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

/// `v` for a message: plain for everyday magnitudes, in exponent form for absurd ones (Rust's
/// `Display` writes `1e300` as 301 digits).
fn number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() || (1e-4..1e7).contains(&v.abs()) {
        v.to_string()
    } else {
        format!("{v:e}")
    }
}

/// The image size in pixels, for the pixel-position checks: within one image size of the image.
#[derive(Clone, Copy)]
struct PixelFrame {
    width: f64,
    height: f64,
}

impl PixelFrame {
    fn x(&self, issues: &mut Issues, field: &str, v: f64) -> bool {
        issues.within(
            field,
            &[v],
            -self.width,
            2.0 * self.width,
            "a pixel x within one image width of the image",
        )
    }

    fn y(&self, issues: &mut Issues, field: &str, v: f64) -> bool {
        issues.within(
            field,
            &[v],
            -self.height,
            2.0 * self.height,
            "a pixel y within one image height of the image",
        )
    }
}

fn validate_manifest_numbers(m: &SceneManifest, issues: &mut Issues) {
    let c = &m.camera;
    let side = f64::from(c.width.max(c.height));
    for (field, v) in [("camera.fx", c.fx), ("camera.fy", c.fy)] {
        if !(v.is_finite() && v > 0.0) {
            issues.manifest(field, format!("must be a finite focal length > 0, got {v}"));
        } else if side > 0.0 && !(FOCAL_RANGE[0] * side..=FOCAL_RANGE[1] * side).contains(&v) {
            issues.manifest(
                field,
                format!(
                    "must be a focal length of {} to {} times the image's larger side ({side} px), \
                     i.e. {} to {} px, got {}",
                    FOCAL_RANGE[0],
                    FOCAL_RANGE[1],
                    FOCAL_RANGE[0] * side,
                    FOCAL_RANGE[1] * side,
                    number(v)
                ),
            );
        }
    }
    let frame = PixelFrame { width: f64::from(c.width), height: f64::from(c.height) };
    if c.width == 0 || c.height == 0 {
        issues.manifest("camera.width", format!("image size must be positive, got {}×{}", c.width, c.height));
        issues.finite("camera.cx", &[c.cx]);
        issues.finite("camera.cy", &[c.cy]);
    } else {
        if c.width > MAX_IMAGE_SIDE
            || c.height > MAX_IMAGE_SIDE
            || u64::from(c.width) * u64::from(c.height) > MAX_IMAGE_PIXELS
        {
            issues.manifest(
                "camera.width",
                format!(
                    "image size {}×{} is more than the {MAX_IMAGE_SIDE} px per side and \
                     {MAX_IMAGE_PIXELS} pixels accepted",
                    c.width, c.height
                ),
            );
        }
        frame.x(issues, "camera.cx", c.cx);
        frame.y(issues, "camera.cy", c.cy);
    }
    if let Some(p) = &m.object.pose_init {
        validate_pose("object.pose_init", p, issues);
    }
    validate_body("body", &m.body, issues);
    let mut sides = std::collections::BTreeSet::new();
    for (i, hand) in m.hands.iter().enumerate() {
        validate_hand(&format!("hands[{i}]"), hand, frame, issues);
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
            issues.axis_angle(&format!("ground_truth.hands[{i}].mano.global_orient"), &h.mano.global_orient);
        }
    }
}

fn validate_rotations(field: &str, rotations: &[[f64; 3]], expected: usize, issues: &mut Issues) {
    if rotations.len() != expected {
        issues.manifest(field, format!("needs {expected} axis-angle rotations, got {}", rotations.len()));
    }
    // A list far too long is one problem, not one per entry.
    for (j, r) in rotations.iter().enumerate().take(expected.max(1) * 4) {
        if let Some(k) = r.iter().position(|v| !v.is_finite()) {
            issues.manifest(format!("{field}[{j}][{k}]"), format!("must be finite, got {}", r[k]));
        } else {
            issues.axis_angle(&format!("{field}[{j}]"), r);
        }
    }
}

fn validate_body(field: &str, b: &BodyEntry, issues: &mut Issues) {
    issues.axis_angle(&format!("{field}.global_orient"), &b.global_orient);
    issues.translation(&format!("{field}.transl"), &b.transl);
    if b.betas.len() > MAX_BETAS {
        issues.manifest(
            format!("{field}.betas"),
            format!("at most {MAX_BETAS} shape coefficients, got {}", b.betas.len()),
        );
    } else {
        issues.within(
            &format!("{field}.betas"),
            &b.betas,
            -MAX_ABS_BETA,
            MAX_ABS_BETA,
            "a shape coefficient",
        );
    }
    validate_rotations(&format!("{field}.body_pose"), &b.body_pose, 21, issues);
}

fn validate_hand(field: &str, h: &HandEntry, frame: PixelFrame, issues: &mut Issues) {
    validate_box(&format!("{field}.box"), &h.bbox, frame, issues);
    if let Some(b) = &h.object_box {
        validate_box(&format!("{field}.object_box"), b, frame, issues);
    }
    issues.axis_angle(&format!("{field}.mano.global_orient"), &h.mano.global_orient);
    validate_rotations(&format!("{field}.mano.hand_pose"), &h.mano.hand_pose, 15, issues);
    if h.keypoints_2d.len() != 21 {
        issues.manifest(
            format!("{field}.keypoints_2d"),
            format!("needs 21 keypoints [x, y, confidence], got {}", h.keypoints_2d.len()),
        );
    }
    for (j, k) in h.keypoints_2d.iter().enumerate().take(4 * 21) {
        let at = format!("{field}.keypoints_2d[{j}]");
        if issues.finite(&at, k) && frame.width > 0.0 && frame.height > 0.0 {
            frame.x(issues, &format!("{at}[0]"), k[0]);
            frame.y(issues, &format!("{at}[1]"), k[1]);
            issues.within(&format!("{at}[2]"), &[k[2]], 0.0, 1.0, "a confidence");
        }
    }
}

fn validate_box(field: &str, b: &[f64; 4], frame: PixelFrame, issues: &mut Issues) {
    if !issues.finite(field, b) {
        return;
    }
    if !(b[0] < b[2] && b[1] < b[3]) {
        issues.manifest(field, format!("must be [x0, y0, x1, y1] with x0 < x1 and y0 < y1, got {b:?}"));
    } else if frame.width > 0.0 && frame.height > 0.0 {
        for (k, &v) in b.iter().enumerate() {
            let at = format!("{field}[{k}]");
            if k % 2 == 0 {
                frame.x(issues, &at, v)
            } else {
                frame.y(issues, &at, v)
            };
        }
    }
}

fn validate_pose(field: &str, p: &RigidPose, issues: &mut Issues) {
    let flat: Vec<f64> = p.rotation.iter().flatten().copied().collect();
    let ok = issues.finite(&format!("{field}.rotation"), &flat);
    issues.translation(&format!("{field}.translation"), &p.translation);
    if !(p.scale.is_finite() && p.scale > 0.0) {
        issues.manifest(format!("{field}.scale"), format!("must be finite and > 0, got {}", p.scale));
    } else {
        issues.within(
            &format!("{field}.scale"),
            &[p.scale],
            SCALE_RANGE[0],
            SCALE_RANGE[1],
            "an object scale",
        );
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
    } else if let Some(path) = issues.inside(root, field, model) {
        match crate::input::regular_file(&path) {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                issues.file(&path, field, "body model file not found");
            }
            Err(e) => issues.file(&path, field, format!("cannot read: {e}")),
        }
    }
}

/// "file not found" or "cannot read: …" for an error opening an input file.
fn file_problem(e: &std::io::Error) -> String {
    if e.kind() == std::io::ErrorKind::NotFound {
        "file not found".into()
    } else {
        format!("cannot read: {e}")
    }
}

/// The decoding limits for an image of `size`: exactly that size, and the allocation of its pixels
/// at the widest sample layout (16-bit RGBA, 8 bytes a pixel) plus 16 MiB for the decoder.
fn image_limits(size: (u32, u32)) -> image::Limits {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(size.0);
    limits.max_image_height = Some(size.1);
    limits.max_alloc = Some(8 * u64::from(size.0) * u64::from(size.1) + (16 << 20));
    limits
}

/// An image file's decoder, its dimensions known from the header and nothing decoded yet. Only a
/// regular file is opened; the format comes from the content (the extension when unrecognised).
fn image_decoder(path: &Path) -> Result<impl image::ImageDecoder, String> {
    crate::input::regular_file(path).map_err(|e| format!("cannot read: {e}"))?;
    let reader = image::ImageReader::open(path)
        .and_then(image::ImageReader::with_guessed_format)
        .map_err(|e| format!("cannot read: {e}"))?;
    reader.into_decoder().map_err(|e| match e {
        image::ImageError::IoError(io) => format!("cannot read: {io}"),
        other => format!("not a readable PNG/JPEG image: {other}"),
    })
}

/// Decodes an image whose header said `size`, within [`image_limits`].
fn decode_image(
    mut decoder: impl image::ImageDecoder,
    size: (u32, u32),
) -> Result<image::DynamicImage, String> {
    let limits = image_limits(size);
    if limits.max_alloc.is_some_and(|max| decoder.total_bytes() > max) {
        return Err(format!("its {} bytes of pixels are more than its size allows", decoder.total_bytes()));
    }
    decoder.set_limits(limits).map_err(|e| format!("not a readable PNG/JPEG image: {e}"))?;
    image::DynamicImage::from_decoder(decoder).map_err(|e| match e {
        image::ImageError::IoError(io) => format!("cannot read: {io}"),
        other => format!("not a readable PNG/JPEG image: {other}"),
    })
}

/// Whether an image of `size` is more than [`MAX_IMAGE_SIDE`] or [`MAX_IMAGE_PIXELS`] allow.
fn too_large(size: (u32, u32)) -> bool {
    size.0 > MAX_IMAGE_SIDE
        || size.1 > MAX_IMAGE_SIDE
        || u64::from(size.0) * u64::from(size.1) > MAX_IMAGE_PIXELS
}

fn too_large_problem(what: &str, size: (u32, u32)) -> String {
    format!(
        "{what} is {}×{}, more than the {MAX_IMAGE_SIDE} px per side and {MAX_IMAGE_PIXELS} pixels accepted",
        size.0, size.1
    )
}

/// Loads the image at `path`, which must be `size` (else `mismatch(width, height)` is the
/// problem): its header is read and checked first, then it is decoded within [`image_limits`].
fn load_image(
    path: &Path,
    field: &str,
    size: (u32, u32),
    mismatch: impl Fn(u32, u32) -> String,
    issues: &mut Issues,
) -> Option<image::DynamicImage> {
    let decoded = image_decoder(path).and_then(|decoder| {
        let found = decoder.dimensions();
        if found != size {
            Err(mismatch(found.0, found.1))
        } else if too_large(found) {
            Err(too_large_problem("the image", found))
        } else {
            decode_image(decoder, found)
        }
    });
    decoded.map_err(|problem| issues.file(path, field, problem)).ok()
}

/// The set pixels of a mask image at its own bit depth: any nonzero grey or colour sample (alpha
/// is not looked at), for 8- and 16-bit grey, grey-alpha, RGB and RGBA.
pub fn mask_pixels(img: &image::DynamicImage) -> Vec<bool> {
    use image::DynamicImage as D;
    fn any<T: image::Primitive>(samples: &[T], channels: usize, colour: usize) -> Vec<bool> {
        samples
            .chunks_exact(channels)
            .map(|p| p[..colour].iter().any(|&v| v != T::DEFAULT_MIN_VALUE))
            .collect()
    }
    match img {
        D::ImageLuma8(i) => any(i.as_raw(), 1, 1),
        D::ImageLumaA8(i) => any(i.as_raw(), 2, 1),
        D::ImageRgb8(i) => any(i.as_raw(), 3, 3),
        D::ImageRgba8(i) => any(i.as_raw(), 4, 3),
        D::ImageLuma16(i) => any(i.as_raw(), 1, 1),
        D::ImageLumaA16(i) => any(i.as_raw(), 2, 1),
        D::ImageRgb16(i) => any(i.as_raw(), 3, 3),
        D::ImageRgba16(i) => any(i.as_raw(), 4, 3),
        other => any(other.to_rgba16().as_raw(), 4, 3),
    }
}

/// The size (W×H) of the PNG or JPEG image at `path`, from its header alone.
pub fn image_size(path: &Path) -> Result<(u32, u32), String> {
    image_decoder(path).map(|d| d.dimensions())
}

/// Reads a mask under the bundle's rules ([`mask_pixels`]); it must be `size` (W×H), and the
/// problem names both sizes when it is not.
pub fn read_mask(path: &Path, size: (u32, u32)) -> Result<Mask, String> {
    let mut issues = Issues { manifest_path: path.to_owned(), list: Vec::new() };
    match load_mask(path, "", size, &mut issues) {
        Some(mask) => Ok(mask),
        None => Err(issues.list.pop().map_or_else(|| "not a readable mask".to_owned(), |i| i.problem)),
    }
}

/// Reads an image (PNG or JPEG) of at most [`MAX_IMAGE_SIDE`] and [`MAX_IMAGE_PIXELS`], its size
/// checked from the header before it is decoded.
pub fn read_image(path: &Path) -> Result<image::DynamicImage, String> {
    let decoder = image_decoder(path)?;
    let size = decoder.dimensions();
    if too_large(size) {
        return Err(too_large_problem("the image", size));
    }
    decode_image(decoder, size)
}

fn load_mask(path: &Path, field: &str, size: (u32, u32), issues: &mut Issues) -> Option<Mask> {
    let mismatch = |w, h| format!("mask is {w}×{h} but the image is {}×{}", size.0, size.1);
    let img = load_image(path, field, size, mismatch, issues)?;
    Mask::new(img.width(), img.height(), mask_pixels(&img)).ok()
}

/// Reads a depth map: `.npy` float32/float64 (metres) or 16-bit PNG (millimetres), at most
/// [`MAX_IMAGE_SIDE`] and [`MAX_IMAGE_PIXELS`]; its size is read from the header first.
pub fn read_depth(path: &Path) -> Result<DepthMap, String> {
    read_depth_sized(path, None)
}

/// [`read_depth`], refusing from the header alone a map that is not `expected` (W×H) in size.
fn read_depth_sized(path: &Path, expected: Option<(u32, u32)>) -> Result<DepthMap, String> {
    let check = |w: u64, h: u64| -> Result<(), String> {
        if let Some((ew, eh)) = expected
            && (w, h) != (u64::from(ew), u64::from(eh))
        {
            return Err(format!("depth is {w}×{h} (W×H) but the image is {ew}×{eh}"));
        }
        match (u32::try_from(w), u32::try_from(h)) {
            (Ok(w), Ok(h)) if !too_large((w, h)) => Ok(()),
            _ => Err(format!(
                "depth is {w}×{h}, more than the {MAX_IMAGE_SIDE} px per side and {MAX_IMAGE_PIXELS} pixels \
                 accepted"
            )),
        }
    };
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase();
    match ext.as_str() {
        "npy" => {
            let npy = NpyFile::open(path).map_err(|e| e.to_string())?;
            if let [h, w] = npy.layout.header.shape[..] {
                check(w as u64, h as u64)?;
            }
            let read = || -> Result<ndarray::Array2<f32>, String> {
                let f32_err = match npy.read::<ndarray::Array2<f32>>() {
                    Ok(a) => return Ok(a),
                    Err(e) => e.to_string(),
                };
                npy.read::<ndarray::Array2<f64>>()
                    .map(|a| a.mapv(|v| v as f32))
                    .map_err(|_| format!("expected an H×W float32 or float64 array: {f32_err}"))
            };
            let a = read()?;
            let (h, w) = a.dim();
            Ok(DepthMap { width: w as u32, height: h as u32, values_m: a.iter().copied().collect() })
        }
        "png" => {
            let decoder = image_decoder(path).map_err(|e| e.replace("PNG/JPEG image", "PNG"))?;
            let (w, h) = decoder.dimensions();
            check(u64::from(w), u64::from(h))?;
            if decoder.color_type() != image::ColorType::L16 {
                return Err("a PNG depth map must be 16-bit grayscale (millimetres)".into());
            }
            let image::DynamicImage::ImageLuma16(img) = decode_image(decoder, (w, h))? else {
                return Err("a PNG depth map must be 16-bit grayscale (millimetres)".into());
            };
            Ok(DepthMap {
                width: w,
                height: h,
                values_m: img.into_raw().into_iter().map(|mm| f32::from(mm) / 1000.0).collect(),
            })
        }
        _ => Err(format!("unsupported depth format {ext:?}: use .npy (metres) or 16-bit .png (millimetres)")),
    }
}

fn load_depth(path: &Path, field: &str, size: (u32, u32), issues: &mut Issues) -> Option<DepthMap> {
    if let Err(e) = crate::input::regular_file(path) {
        issues.file(path, field, file_problem(&e));
        return None;
    }
    match read_depth_sized(path, Some(size)) {
        Ok(d) if (d.width, d.height) != size => {
            issues.file(
                path,
                field,
                format!("depth is {}×{} (W×H) but the image is {}×{}", d.width, d.height, size.0, size.1),
            );
            None
        }
        Ok(d) if d.valid_count() == 0 => {
            issues.file(path, field, "no valid depth pixel (all are 0 or non-finite)");
            None
        }
        Ok(d) => Some(d),
        Err(problem) => {
            issues.file(path, field, problem);
            None
        }
    }
}
