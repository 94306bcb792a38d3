//! `grasphoi import`: a scene bundle assembled from the upstream tools' own output files.
//!
//! [`ImportSpec`] names the files as the tools wrote them; [`import_bundle`] reads each with the
//! reader of its format, converts what the bundle cannot hold as it is, and writes a new bundle
//! folder that [`SceneBundle::load`] accepts, with the list of [`Decision`]s it took (where the
//! camera came from, each hand's side, box and contact, every default filled). The readers:
//!
//! | input | reader | what goes into the bundle |
//! |---|---|---|
//! | MoGe-2 `depth.exr` (or `--depth` `.exr`) | [`exr`] | `depth.npy` (float32 metres, invalid = 0) |
//! | `--depth` `.npy` (metres) / 16-bit `.png` (mm) | [`crate::io::read_depth`] | copied |
//! | MoGe-2 `fov.json` `{fov_x, fov_y}` (degrees) | here | `fx = W / (2 tan(fov_x/2))`, `fy` from `fov_y` likewise, principal point at the image centre (microsoft/MoGe `moge/scripts/infer.py` writes the two angles of `utils3d.numpy.intrinsics_to_fov`, whose intrinsics have the centre at `(½, ½)`) |
//! | `--cam-k`, FoundationPose `ob_in_cam/<id>.txt` | [`text`] | camera; `object.pose_init` |
//! | body `.npz` (SMPL-X parameters, AMASS) | [`body`] | `body` |
//! | WiLoR-mini `predict()` as JSON, or pickled | [`wilor`], [`pickle`] | `hands[]` (`side`, `box`, `mano`, `keypoints_2d`) |
//! | 100DOH / HOI-DETR detections | [`contacts`] | `hands[].contact`, `object_box` |
//! | mesh `.glb`/`.obj`/`.ply` (`.gltf`) | [`crate::geometry::load`] | copied (a `.gltf` is written as `object.obj`, its buffers being separate files) |
//! | masks, any bit depth, nonzero = in | [`crate::io::bundle::read_mask`] | copied; an amodal crop is pasted back ([`paste_crop`]) |
//!
//! Contact without `--contacts`: a hand is linked when its box overlaps the amodal mask (S_vis
//! when there is none) by at least the contact stage's `min_overlap_px` (25 px), counted by the
//! stage's own [`box_overlap_px`] — the rule stage 7 applies again to the bundle.
//!
//! Writing. The bundle is written into a temporary folder beside `--out`, loaded back with
//! [`SceneBundle::load`], and renamed into place only then; every input is copied, never moved.
//! An `--out` that exists and is not empty is refused unless `force`, and is never one of the
//! inputs or a folder holding one. On any error nothing is left behind.

pub mod body;
pub mod contacts;
pub mod exr;
pub mod pickle;
pub mod text;
pub mod wilor;

use std::path::{Path, PathBuf};

use crate::io::SceneBundle;
use crate::io::bundle::{BundleError, read_mask};
use crate::io::manifest::{
    BUILTIN_MAKEHUMAN, BodyEntry, CameraIntrinsics, FORMAT_V1, HandEntry, HandSide, ManoEntry, ObjectEntry,
    SceneManifest,
};
use crate::pipeline::config::ContactConfig;
use crate::pipeline::contact::box_overlap_px;
use crate::raster::{DepthMap, Mask};

/// The file `import` writes beside `scene.json` with its decisions.
pub const IMPORT_RECORD: &str = "import.json";

/// How the camera is given; none means MoGe-2's `fov.json`.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraArg {
    /// `fx, fy, cx, cy` in pixels.
    Intrinsics([f64; 4]),
    /// The horizontal field of view, degrees; square pixels, principal point at the centre.
    FovX(f64),
    /// A 3×3 intrinsics text file (FoundationPose's `cam_K.txt`).
    CamK(PathBuf),
}

/// The inputs of one import, as the upstream tools wrote them.
#[derive(Clone, Debug, Default)]
pub struct ImportSpec {
    pub out: PathBuf,
    pub image: PathBuf,
    /// MoGe-2's `infer --maps` folder (`depth.exr`, `fov.json`).
    pub moge: Option<PathBuf>,
    pub depth: Option<PathBuf>,
    pub camera: Option<CameraArg>,
    pub body: PathBuf,
    /// `builtin:makehuman` (default) or a model file (SMPL-H `.npz`, glTF skin `.glb`).
    pub body_model: Option<String>,
    /// The frame of an AMASS sequence.
    pub frame: Option<usize>,
    pub hands: PathBuf,
    pub object_mesh: PathBuf,
    pub object_mask: PathBuf,
    pub amodal_mask: Option<PathBuf>,
    /// The inpainted crop and its box `[x0, y0, x1, y1]` in image pixels.
    pub amodal_crop: Option<(PathBuf, [f64; 4])>,
    pub object_pose: Option<PathBuf>,
    pub contacts: Option<PathBuf>,
    pub object_name: Option<String>,
    /// Replace a non-empty `out`.
    pub force: bool,
}

/// One thing the import decided or assumed, for the user to check.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Decision {
    /// What it is about: `camera`, `depth`, `body`, `hands[0]`, `object`, `contact`, …
    pub subject: String,
    pub decision: String,
    /// A warning: information was dropped or a default may be wrong.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub warning: bool,
}

/// What an import wrote.
#[derive(Clone, Debug)]
pub struct ImportReport {
    pub out: PathBuf,
    pub manifest: SceneManifest,
    pub decisions: Vec<Decision>,
}

/// Why an import failed; nothing was written.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A problem with one input: the file, the field (key, channel, row) and what is wrong.
    #[error("{}", input_message(file, field, problem))]
    Input { file: PathBuf, field: String, problem: String },
    /// Flags that do not fit together.
    #[error("{0}")]
    Usage(String),
    #[error("cannot write the bundle {path}: {message} (nothing was written)")]
    Output { path: PathBuf, message: String },
    /// The assembled bundle does not validate.
    #[error("the imported bundle does not validate, so nothing was written: {0}")]
    Invalid(#[source] BundleError),
}

fn input_message(file: &Path, field: &str, problem: &str) -> String {
    if field.is_empty() {
        format!("{}: {problem}", file.display())
    } else {
        format!("{}: field `{field}`: {problem}", file.display())
    }
}

fn input(file: &Path, field: impl Into<String>, problem: impl Into<String>) -> ImportError {
    ImportError::Input { file: file.to_owned(), field: field.into(), problem: problem.into() }
}

/// Collects decisions.
#[derive(Default)]
struct Notes(Vec<Decision>);

impl Notes {
    fn note(&mut self, subject: impl Into<String>, decision: impl Into<String>) {
        self.0.push(Decision { subject: subject.into(), decision: decision.into(), warning: false });
    }

    fn warn(&mut self, subject: impl Into<String>, decision: impl Into<String>) {
        self.0.push(Decision { subject: subject.into(), decision: decision.into(), warning: true });
    }
}

/// A file the bundle will hold: its name there and where its bytes come from.
enum BundleFile {
    Copy(PathBuf),
    Bytes(Vec<u8>),
}

/// The lower-case extension of `path`.
fn extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or_default().to_ascii_lowercase()
}

/// Imports the files of `spec` into a new bundle folder `spec.out`.
pub fn import_bundle(spec: &ImportSpec) -> Result<ImportReport, ImportError> {
    let mut notes = Notes::default();
    check_out(spec)?;
    let mut files: Vec<(String, BundleFile)> = Vec::new();

    // The photo fixes the size everything else must have.
    let (w, h) = crate::io::bundle::image_size(&spec.image).map_err(|p| input(&spec.image, "", p))?;
    let image_ext = match extension(&spec.image).as_str() {
        "jpg" | "jpeg" => "jpg",
        _ => "png",
    };
    let image_name = format!("image.{image_ext}");
    files.push((image_name.clone(), BundleFile::Copy(spec.image.clone())));

    let camera = camera(spec, (w, h), &mut notes)?;
    let (depth_name, depth_file) = depth(spec, (w, h), &mut notes)?;
    files.push((depth_name.clone(), depth_file));

    // Masks.
    let mask = read_mask(&spec.object_mask, (w, h)).map_err(|p| input(&spec.object_mask, "", p))?;
    if mask.count() == 0 {
        return Err(input(&spec.object_mask, "", "the object mask is empty (no nonzero pixel)"));
    }
    let mask_name = format!("mask.{}", if extension(&spec.object_mask) == "jpg" { "jpg" } else { "png" });
    files.push((mask_name.clone(), BundleFile::Copy(spec.object_mask.clone())));
    notes.note(
        "object.mask",
        format!("S_vis from {}: {} pixels (nonzero = object)", spec.object_mask.display(), mask.count()),
    );
    let amodal = match (&spec.amodal_mask, &spec.amodal_crop) {
        (Some(_), Some(_)) => {
            return Err(ImportError::Usage("give --amodal-mask or --amodal-crop, not both".into()));
        }
        (Some(path), None) => {
            let m = read_mask(path, (w, h)).map_err(|p| input(path, "", p))?;
            files.push(("amodal_mask.png".into(), BundleFile::Copy(path.clone())));
            notes.note("object.amodal_mask", format!("S_a from {}: {} pixels", path.display(), m.count()));
            Some(m)
        }
        (None, Some((path, crop_box))) => {
            let m = paste_crop(path, *crop_box, (w, h))?;
            files.push((
                "amodal_mask.png".into(),
                BundleFile::Bytes(mask_png(&m).map_err(|e| input(path, "", e))?),
            ));
            notes.note(
                "object.amodal_mask",
                format!(
                    "S_a pasted back from the crop {} into the box {crop_box:?} and thresholded ({} pixels)",
                    path.display(),
                    m.count()
                ),
            );
            Some(m)
        }
        (None, None) => {
            notes.note("object.amodal_mask", "none given: the amodal stage will fall back to S_vis");
            None
        }
    };

    // The object mesh, checked by the loader the pipeline uses.
    let mesh_ext = extension(&spec.object_mesh);
    let (mesh, mesh_warnings) =
        crate::geometry::load_mesh_with_warnings(&spec.object_mesh, crate::geometry::LoadOptions::default())
            .map_err(|e| input(&spec.object_mesh, "", e.to_string()))?;
    for w in mesh_warnings {
        notes.warn("object.mesh", w.to_string());
    }
    let mesh_name = if mesh_ext == "gltf" {
        notes.note("object.mesh", "a .gltf names its buffers as separate files: written as object.obj");
        files.push((
            "object.obj".into(),
            BundleFile::Bytes(crate::geometry::save::obj_bytes(&mesh, "grasphoi import of a glTF mesh")),
        ));
        "object.obj".to_owned()
    } else {
        let name = format!("object.{mesh_ext}");
        files.push((name.clone(), BundleFile::Copy(spec.object_mesh.clone())));
        name
    };
    notes.note(
        "object.mesh",
        format!(
            "{} ({} vertices, {} triangles) in its own frame and scale: the scale stage sets its size",
            spec.object_mesh.display(),
            mesh.positions.len(),
            mesh.triangles.len()
        ),
    );
    let object_name = spec.object_name.clone().unwrap_or_else(|| {
        let name = "object".to_owned();
        notes.note("object.name", "no --object-name: \"object\" (the noun of the inpainting prompt)");
        name
    });
    let pose_init = match &spec.object_pose {
        Some(path) => {
            let pose = text::read_ob_in_cam(path).map_err(|p| input(path, "", p))?;
            notes.note(
                "object.pose_init",
                format!(
                    "FoundationPose's ob_in_cam from {}: translation {:.3?} m (for the sphere-scaled mesh)",
                    path.display(),
                    pose.translation
                ),
            );
            Some(pose)
        }
        None => {
            notes.note("object.pose_init", "none given: the pose stage registers the object itself");
            None
        }
    };

    let (body_entry, body_model_file) = body(spec, &mut notes)?;
    if let Some((name, path)) = body_model_file {
        files.push((name, BundleFile::Copy(path)));
    }

    let hands = hands(spec, amodal.as_ref().unwrap_or(&mask), &mut notes)?;

    let manifest = SceneManifest {
        format: FORMAT_V1.to_owned(),
        image: image_name,
        camera,
        depth: depth_name,
        object: ObjectEntry {
            name: object_name,
            mesh: mesh_name,
            mask: mask_name,
            amodal_image: None,
            amodal_mask: amodal.as_ref().map(|_| "amodal_mask.png".to_owned()),
            pose_init,
        },
        body: body_entry,
        hands,
        ground_truth: None,
        config: None,
    };
    write_bundle(spec, &manifest, files, &notes.0)?;
    Ok(ImportReport { out: spec.out.clone(), manifest, decisions: notes.0 })
}

/// Refuses an `out` that is not empty (without `force`), is not a folder, or is or holds an input.
fn check_out(spec: &ImportSpec) -> Result<(), ImportError> {
    let out = &spec.out;
    let err = |message: String| ImportError::Output { path: out.clone(), message };
    if out.file_name().is_none() {
        return Err(err("not a folder name".into()));
    }
    let mut inputs: Vec<&Path> =
        vec![&spec.image, &spec.body, &spec.hands, &spec.object_mesh, &spec.object_mask];
    inputs.extend(spec.moge.as_deref());
    inputs.extend(spec.depth.as_deref());
    inputs.extend(spec.amodal_mask.as_deref());
    inputs.extend(spec.amodal_crop.as_ref().map(|(p, _)| p.as_path()));
    inputs.extend(spec.object_pose.as_deref());
    inputs.extend(spec.contacts.as_deref());
    if let Some(CameraArg::CamK(p)) = &spec.camera {
        inputs.push(p);
    }
    if let Some(m) = &spec.body_model
        && m != BUILTIN_MAKEHUMAN
    {
        inputs.push(Path::new(m));
    }
    // `out` as it will be: its parent resolved (it may not exist yet).
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    let out_real = parent.canonicalize().map(|p| p.join(out.file_name().unwrap_or_default()));
    if let Ok(out_real) = &out_real {
        for i in &inputs {
            if let Ok(real) = i.canonicalize()
                && (real == *out_real || real.starts_with(out_real))
            {
                return Err(err(format!(
                    "it is or holds the input {}: the bundle is written as a new folder, never into or over an input",
                    i.display()
                )));
            }
        }
    }
    match std::fs::symlink_metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(err(e.to_string())),
        Ok(meta) if !meta.is_dir() => Err(err("it exists and is not a folder".into())),
        Ok(_) => {
            let empty = std::fs::read_dir(out).map_err(|e| err(e.to_string()))?.next().is_none();
            if empty || spec.force {
                Ok(())
            } else {
                Err(err("it exists and is not empty: choose a new folder, or --force to replace it".into()))
            }
        }
    }
}

/// The camera, from the flags or MoGe-2's `fov.json`.
fn camera(spec: &ImportSpec, (w, h): (u32, u32), notes: &mut Notes) -> Result<CameraIntrinsics, ImportError> {
    let (wf, hf) = (f64::from(w), f64::from(h));
    let focal = |fov_deg: f64, side: f64| side / (2.0 * (fov_deg.to_radians() / 2.0).tan());
    let intrinsics = |fx, fy, cx, cy| CameraIntrinsics { fx, fy, cx, cy, width: w, height: h };
    let fov_ok = |fov: f64| fov.is_finite() && fov > 0.0 && fov < 180.0;
    let cam = match &spec.camera {
        Some(CameraArg::Intrinsics([fx, fy, cx, cy])) => {
            notes.note("camera", format!("from --camera: fx {fx}, fy {fy}, cx {cx}, cy {cy} px"));
            intrinsics(*fx, *fy, *cx, *cy)
        }
        Some(CameraArg::FovX(deg)) => {
            if !fov_ok(*deg) {
                return Err(ImportError::Usage(format!("--fov-x must be in (0, 180) degrees, got {deg}")));
            }
            let fx = focal(*deg, wf);
            notes.note(
                "camera",
                format!(
                    "from --fov-x {deg}°: fx = fy = W / (2 tan(fov_x/2)) = {fx:.2} px (square pixels), principal point at \
                     the image centre ({}, {})",
                    wf / 2.0,
                    hf / 2.0
                ),
            );
            intrinsics(fx, fx, wf / 2.0, hf / 2.0)
        }
        Some(CameraArg::CamK(path)) => {
            let [fx, fy, cx, cy] = text::read_cam_k(path).map_err(|p| input(path, "", p))?;
            notes.note("camera", format!("from {}: fx {fx}, fy {fy}, cx {cx}, cy {cy} px", path.display()));
            intrinsics(fx, fy, cx, cy)
        }
        None => {
            let Some(moge) = &spec.moge else {
                return Err(ImportError::Usage(
                    "no camera: give --moge DIR (its fov.json), --camera fx,fy,cx,cy, --fov-x DEG or --cam-k FILE".into(),
                ));
            };
            let path = moge.join("fov.json");
            let text = crate::input::read_json_text(&path, 1 << 20)
                .map_err(|e| input(&path, "", format!("cannot read: {e}")))?;
            let v: serde_json::Value =
                serde_json::from_str(&crate::io::bundle::quote_non_finite_literals(&text))
                    .map_err(|e| input(&path, "", format!("not valid JSON: {e}")))?;
            let angle = |key: &str| -> Result<Option<f64>, ImportError> {
                match v.get(key) {
                    None => Ok(None),
                    Some(x) => match x.as_f64() {
                        Some(d) if fov_ok(d) => Ok(Some(d)),
                        _ => Err(input(
                            &path,
                            key,
                            format!("must be a field of view in (0, 180) degrees, got {x}"),
                        )),
                    },
                }
            };
            let fov_x = angle("fov_x")?.ok_or_else(|| {
                input(&path, "fov_x", "missing (MoGe-2 writes {\"fov_x\", \"fov_y\"} in degrees)")
            })?;
            let fx = focal(fov_x, wf);
            let (fy, fy_from) = match angle("fov_y")? {
                Some(fov_y) => (
                    focal(fov_y, hf),
                    format!("fy = H / (2 tan(fov_y/2)) = {:.2} px from fov_y {fov_y:.3}°", focal(fov_y, hf)),
                ),
                None => (fx, "fy = fx (no fov_y)".to_owned()),
            };
            notes.note(
                "camera",
                format!(
                    "from MoGe-2's {}: fov_x {fov_x:.3}° → fx = W / (2 tan(fov_x/2)) = {fx:.2} px, {fy_from}; principal \
                     point at the image centre ({}, {})",
                    path.display(),
                    wf / 2.0,
                    hf / 2.0
                ),
            );
            intrinsics(fx, fy, wf / 2.0, hf / 2.0)
        }
    };
    Ok(cam)
}

/// The depth map: read, checked against the photo's size, and the file the bundle gets.
fn depth(
    spec: &ImportSpec,
    size: (u32, u32),
    notes: &mut Notes,
) -> Result<(String, BundleFile), ImportError> {
    let path = match (&spec.depth, &spec.moge) {
        (Some(d), _) => d.clone(),
        (None, Some(m)) => m.join("depth.exr"),
        (None, None) => {
            return Err(ImportError::Usage(
                "no depth: give --moge DIR (its depth.exr) or --depth FILE".into(),
            ));
        }
    };
    let ext = extension(&path);
    let map: DepthMap = match ext.as_str() {
        "exr" => exr::read_exr_depth(&path).map_err(|p| input(&path, "", p))?,
        "npy" | "png" => crate::io::read_depth(&path).map_err(|p| input(&path, "", p))?,
        _ => {
            return Err(input(
                &path,
                "",
                format!(
                    "unsupported depth format {ext:?}: use .exr or .npy (metres) or 16-bit .png (millimetres)"
                ),
            ));
        }
    };
    if (map.width, map.height) != size {
        return Err(input(
            &path,
            "",
            format!("depth is {}×{} but the image is {}×{}", map.width, map.height, size.0, size.1),
        ));
    }
    let valid = map.valid_count();
    if valid == 0 {
        return Err(input(&path, "", "no valid depth pixel (all are inf, NaN or 0)"));
    }
    let share = 100.0 * valid as f64 / (map.width as f64 * map.height as f64);
    if ext == "exr" {
        let array = ndarray::Array2::from_shape_vec((map.height as usize, map.width as usize), map.values_m)
            .map_err(|e| input(&path, "", e.to_string()))?;
        let mut bytes = Vec::new();
        ndarray_npy::WriteNpyExt::write_npy(&array, &mut bytes)
            .map_err(|e| input(&path, "", e.to_string()))?;
        notes.note(
            "depth",
            format!("{} converted to depth.npy (float32 metres; inf, NaN and 0 → 0 = invalid): {share:.1} % valid", path.display()),
        );
        Ok(("depth.npy".into(), BundleFile::Bytes(bytes)))
    } else {
        notes.note("depth", format!("{} copied ({share:.1} % valid)", path.display()));
        Ok((format!("depth.{ext}"), BundleFile::Copy(path)))
    }
}

/// The body entry and the model file to copy (its name in the bundle and its path).
fn body(spec: &ImportSpec, notes: &mut Notes) -> Result<(BodyEntry, Option<(String, PathBuf)>), ImportError> {
    let params =
        body::read_body_npz(&spec.body, spec.frame).map_err(|e| input(&spec.body, e.key, e.problem))?;
    let model_arg = spec.body_model.clone().unwrap_or_else(|| BUILTIN_MAKEHUMAN.to_owned());
    let (model_name, model_file, model) = if model_arg == BUILTIN_MAKEHUMAN {
        if spec.body_model.is_none() {
            notes.note("body.model", "no --body-model: the built-in MakeHuman body (builtin:makehuman)");
        }
        let m = crate::body::BodyModel::builtin_makehuman().map_err(|e| ImportError::Usage(e.to_string()))?;
        (BUILTIN_MAKEHUMAN.to_owned(), None, m)
    } else {
        let path = PathBuf::from(&model_arg);
        let ext = extension(&path);
        let model = match ext.as_str() {
            "npz" => crate::body::BodyModel::load_smplh_npz(&path),
            "glb" => crate::body::load_gltf_skin(&path, &crate::body::makehuman_name_map()).map(|(m, _)| m),
            _ => {
                return Err(input(
                    &path,
                    "",
                    "a body model is an SMPL-H .npz or a glTF skin .glb (or builtin:makehuman)",
                ));
            }
        }
        .map_err(|e| input(&path, "", e.to_string()))?;
        let name = format!("body_model.{ext}");
        notes.note("body.model", format!("{} copied as {name}", path.display()));
        (name.clone(), Some((name, path)), model)
    };
    let usable = model.shape_blend.as_ref().map_or(0, |s| s.num_betas);
    let mut betas = params.betas.clone();
    if betas.len() > usable {
        let dropped = betas.split_off(usable);
        let nonzero = dropped.iter().filter(|b| **b != 0.0).count();
        let text = format!(
            "{} shape coefficient(s) given, the model uses {usable}: {} dropped ({nonzero} of them nonzero)",
            params.betas.len(),
            dropped.len()
        );
        if nonzero > 0 {
            notes.warn("body.betas", format!("{text}; the body's shape will differ from the estimate's"));
        } else {
            notes.note("body.betas", text);
        }
    }
    let layout = match (params.layout, params.frame) {
        ("amass", Some(k)) => format!("AMASS sequence, frame {k}"),
        _ => "SMPL-X/SMPL-H parameters".to_owned(),
    };
    notes.note(
        "body",
        format!(
            "{layout} from {}: global_orient, 21 body joints (SMPL-X body joints 1–21 are SMPL-H's), transl {:.3?} m",
            spec.body.display(),
            params.transl
        ),
    );
    if !params.ignored_keys.is_empty() {
        notes.note(
            "body",
            format!(
                "keys not used: {:?} (hand poses come from --hands; the bundle has no face, expression or object keys)",
                params.ignored_keys
            ),
        );
    }
    let entry = BodyEntry {
        model: model_name,
        global_orient: params.global_orient,
        body_pose: params.body_pose,
        betas,
        transl: params.transl,
    };
    Ok((entry, model_file))
}

/// The bundle hands: WiLoR-mini's, at most one per side, with their contact.
fn hands(spec: &ImportSpec, s_a: &Mask, notes: &mut Notes) -> Result<Vec<HandEntry>, ImportError> {
    let path = &spec.hands;
    let found = if extension(path) == "pkl" {
        let meta =
            crate::input::regular_file(path).map_err(|e| input(path, "", format!("cannot read: {e}")))?;
        if meta.len() > crate::input::MAX_JSON_BYTES {
            return Err(input(
                path,
                "",
                format!(
                    "the pickle is {} bytes, more than the {} read",
                    meta.len(),
                    crate::input::MAX_JSON_BYTES
                ),
            ));
        }
        let bytes = std::fs::read(path).map_err(|e| input(path, "", format!("cannot read: {e}")))?;
        let value = pickle::pickle_to_json(&bytes).map_err(|p| {
            input(
                path,
                "",
                format!(
                    "{p}; save WiLoR-mini's predict() output as JSON instead, e.g.\n{}\nand pass the .json \
                     (docs/import.md)",
                    wilor::PICKLE_TO_JSON
                ),
            )
        })?;
        notes.note(
            "hands",
            format!(
                "{} read as a pickle of lists, dicts and numpy arrays (nothing in it run)",
                path.display()
            ),
        );
        wilor::parse_wilor_value(&value).map_err(|e| input(path, e.field, e.problem))?
    } else {
        let text = crate::input::read_json_text(path, crate::input::MAX_JSON_BYTES)
            .map_err(|e| input(path, "", format!("cannot read: {e}")))?;
        wilor::parse_wilor_json(&text).map_err(|e| input(path, e.field, e.problem))?
    };
    let detections = match &spec.contacts {
        Some(p) => {
            let text = crate::input::read_json_text(p, crate::input::MAX_JSON_BYTES)
                .map_err(|e| input(p, "", format!("cannot read: {e}")))?;
            Some(contacts::parse_contacts(&text).map_err(|e| input(p, e.field, e.problem))?)
        }
        None => None,
    };
    let min_overlap = ContactConfig::default().min_overlap_px;
    let mask_box =
        s_a.bounding_box().map(|b| [f64::from(b.x0), f64::from(b.y0), f64::from(b.x1), f64::from(b.y1)]);
    // At most one hand per side: the larger box of two.
    let area = |b: [f64; 4]| (b[2] - b[0]).max(0.0) * (b[3] - b[1]).max(0.0);
    let mut chosen: Vec<(usize, &wilor::WilorHand)> = Vec::new();
    for (i, hand) in found.iter().enumerate() {
        match chosen.iter_mut().find(|(_, c)| c.is_right == hand.is_right) {
            Some(slot) => {
                let (keep, drop) =
                    if area(hand.bbox) > area(slot.1.bbox) { (i, slot.0) } else { (slot.0, i) };
                notes.warn(
                    format!("hands[{drop}]"),
                    format!(
                        "a second {} hand in {}: hand {keep} (the larger box) is kept, hand {drop} dropped",
                        side_name(hand.is_right),
                        path.display()
                    ),
                );
                if keep == i {
                    *slot = (i, hand);
                }
            }
            None => chosen.push((i, hand)),
        }
    }
    chosen.sort_by_key(|(i, _)| *i);
    if found.is_empty() {
        notes.warn(
            "hands",
            format!("{} lists no hand: the bundle has none, and no grasp will be fitted", path.display()),
        );
    }
    let mut out = Vec::with_capacity(chosen.len());
    for (i, hand) in chosen {
        let subject = format!("hands[{i}]");
        let side = if hand.is_right { HandSide::Right } else { HandSide::Left };
        let overlap = box_overlap_px(s_a, hand.bbox);
        let (contact, object_box, how) = match &detections {
            Some((format, dets)) => match contacts::match_hand(*format, dets, hand.bbox) {
                Some(d) => {
                    let state = d.state.map_or_else(String::new, |s| format!(", state {s}"));
                    (
                        d.contact && d.object_box.is_some(),
                        d.object_box.filter(|_| d.contact),
                        format!(
                            "from {} ({format:?}{state}, score {:.2})",
                            spec.contacts.as_deref().unwrap_or(path).display(),
                            d.score
                        ),
                    )
                }
                None => {
                    notes.warn(
                        &subject,
                        "no contact detection matches this hand's box: the mask rule decides",
                    );
                    (
                        overlap >= min_overlap,
                        mask_box.filter(|_| overlap >= min_overlap),
                        format!(
                            "by the mask rule ({overlap} px of the mask in its box, needs {min_overlap})"
                        ),
                    )
                }
            },
            None => (
                overlap >= min_overlap,
                mask_box.filter(|_| overlap >= min_overlap),
                format!(
                    "by the mask rule: {overlap} px of the object mask in its box (stage 7 needs {min_overlap})"
                ),
            ),
        };
        notes.note(
            &subject,
            format!(
                "{} hand (is_right {}), box [{:.1}, {:.1}, {:.1}, {:.1}], {} {how}; keypoint confidence {} (WiLoR-mini gives none)",
                side_name(hand.is_right),
                u8::from(hand.is_right),
                hand.bbox[0],
                hand.bbox[1],
                hand.bbox[2],
                hand.bbox[3],
                if contact { "in contact" } else { "not in contact" },
                wilor::KEYPOINT_CONFIDENCE
            ),
        );
        out.push(HandEntry {
            side,
            bbox: hand.bbox,
            contact,
            object_box,
            mano: ManoEntry { global_orient: hand.global_orient, hand_pose: hand.hand_pose.clone() },
            keypoints_2d: hand
                .keypoints_2d
                .iter()
                .map(|k| [k[0], k[1], wilor::KEYPOINT_CONFIDENCE])
                .collect(),
        });
    }
    Ok(out)
}

fn side_name(is_right: bool) -> &'static str {
    if is_right { "right" } else { "left" }
}

/// The amodal mask from an inpainted crop: the crop image is stretched over `crop_box`
/// (`[x0, y0, x1, y1]`, image pixels; nearest sample at each image pixel centre) and thresholded
/// at half range — its alpha when it has one (an RGBA cut-out), else its grey value (a mask image).
/// Pixels outside the box are outside.
pub fn paste_crop(path: &Path, crop_box: [f64; 4], (w, h): (u32, u32)) -> Result<Mask, ImportError> {
    let [x0, y0, x1, y1] = crop_box;
    if !(crop_box.iter().all(|v| v.is_finite()) && x0 < x1 && y0 < y1) {
        return Err(ImportError::Usage(format!(
            "--crop-box must be x0,y0,x1,y1 with x0 < x1 and y0 < y1, got {crop_box:?}"
        )));
    }
    if x1 <= 0.0 || y1 <= 0.0 || x0 >= f64::from(w) || y0 >= f64::from(h) {
        return Err(ImportError::Usage(format!("--crop-box {crop_box:?} lies outside the {w}×{h} image")));
    }
    let img = crate::io::bundle::read_image(path).map_err(|p| input(path, "", p))?;
    let on: Box<dyn Fn(u32, u32) -> bool> = if img.color().has_alpha() {
        let a = img.to_rgba16();
        Box::new(move |x, y| a.get_pixel(x, y)[3] >= 0x8000)
    } else {
        let g = img.to_luma16();
        Box::new(move |x, y| g.get_pixel(x, y)[0] >= 0x8000)
    };
    let (cw, ch) = (img.width(), img.height());
    let mut data = vec![false; w as usize * h as usize];
    for y in 0..h {
        let v = (f64::from(y) + 0.5 - y0) / (y1 - y0);
        if !(0.0..1.0).contains(&v) {
            continue;
        }
        let cy = ((v * f64::from(ch)) as u32).min(ch - 1);
        for x in 0..w {
            let u = (f64::from(x) + 0.5 - x0) / (x1 - x0);
            if (0.0..1.0).contains(&u) {
                let cx = ((u * f64::from(cw)) as u32).min(cw - 1);
                data[y as usize * w as usize + x as usize] = on(cx, cy);
            }
        }
    }
    let m = Mask::new(w, h, data).map_err(|e| input(path, "", e.to_string()))?;
    if m.count() == 0 {
        return Err(input(
            path,
            "",
            "the pasted-back amodal crop covers no pixel (alpha or grey all below half)",
        ));
    }
    Ok(m)
}

/// A mask as an 8-bit grey PNG (0 / 255).
fn mask_png(m: &Mask) -> Result<Vec<u8>, String> {
    let img = image::GrayImage::from_raw(
        m.width,
        m.height,
        m.data.iter().map(|&b| if b { 255 } else { 0 }).collect(),
    )
    .ok_or("mask size mismatch")?;
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    Ok(bytes)
}

/// Writes the bundle into a temporary sibling of `spec.out`, validates it, then puts it in place.
fn write_bundle(
    spec: &ImportSpec,
    manifest: &SceneManifest,
    files: Vec<(String, BundleFile)>,
    decisions: &[Decision],
) -> Result<(), ImportError> {
    let out = &spec.out;
    let err = |message: String| ImportError::Output { path: out.clone(), message };
    let name = out.file_name().ok_or_else(|| err("not a folder name".into()))?.to_string_lossy().into_owned();
    let pid = std::process::id();
    let tmp = out.with_file_name(format!(".{name}.import-{pid}"));
    let old = out.with_file_name(format!(".{name}.old-{pid}"));
    let write = || -> Result<(), ImportError> {
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(|e| err(format!("cannot clear {}: {e}", tmp.display())))?;
        }
        std::fs::create_dir_all(&tmp).map_err(|e| err(format!("cannot create {}: {e}", tmp.display())))?;
        for (rel, source) in &files {
            let to = tmp.join(rel);
            match source {
                BundleFile::Copy(from) => {
                    crate::input::regular_file(from)
                        .map_err(|e| input(from, "", format!("cannot read: {e}")))?;
                    std::fs::copy(from, &to).map_err(|e| input(from, "", format!("cannot copy: {e}")))?;
                }
                BundleFile::Bytes(bytes) => {
                    std::fs::write(&to, bytes).map_err(|e| err(format!("{}: {e}", to.display())))?;
                }
            }
        }
        let json = serde_json::to_string_pretty(manifest).map_err(|e| err(e.to_string()))?;
        std::fs::write(tmp.join(crate::io::MANIFEST_FILE), json + "\n").map_err(|e| err(e.to_string()))?;
        let record =
            serde_json::json!({ "generator": "grasphoi import", "format": 1, "decisions": decisions });
        let record = serde_json::to_string_pretty(&record).map_err(|e| err(e.to_string()))?;
        std::fs::write(tmp.join(IMPORT_RECORD), record + "\n").map_err(|e| err(e.to_string()))?;
        SceneBundle::load(&tmp).map_err(ImportError::Invalid)?;
        match std::fs::symlink_metadata(out) {
            Ok(_) => {
                std::fs::rename(out, &old)
                    .map_err(|e| err(format!("cannot move the old folder aside: {e}")))?;
                if let Err(e) = std::fs::rename(&tmp, out) {
                    std::fs::rename(&old, out).ok();
                    return Err(err(format!("cannot move the finished folder into place: {e}")));
                }
                std::fs::remove_dir_all(&old).ok();
            }
            Err(_) => std::fs::rename(&tmp, out)
                .map_err(|e| err(format!("cannot move the finished folder into place: {e}")))?,
        }
        Ok(())
    };
    write().inspect_err(|_| {
        std::fs::remove_dir_all(&tmp).ok();
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crop_is_stretched_over_its_box_and_thresholded_on_alpha() {
        let dir = std::env::temp_dir().join(format!("grasphoi-paste-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A 4×4 RGBA crop whose left half is opaque, pasted over the 8×8 box at (2, 2) of a 16×12 image.
        let crop =
            image::RgbaImage::from_fn(4, 4, |x, _| image::Rgba([9, 9, 9, if x < 2 { 255 } else { 0 }]));
        let p = dir.join("crop.png");
        crop.save(&p).unwrap();
        let m = paste_crop(&p, [2.0, 2.0, 10.0, 10.0], (16, 12)).unwrap();
        assert_eq!(m.count(), 4 * 8);
        assert!(m.get(2, 2) && m.get(5, 9) && !m.get(6, 2) && !m.get(1, 2) && !m.get(2, 10));
        // A grey crop without alpha: its grey value decides.
        let grey = image::GrayImage::from_fn(2, 2, |x, y| image::Luma([if x == y { 200 } else { 10 }]));
        let g = dir.join("grey.png");
        grey.save(&g).unwrap();
        assert_eq!(paste_crop(&g, [0.0, 0.0, 4.0, 4.0], (16, 12)).unwrap().count(), 8);
        assert!(matches!(paste_crop(&g, [5.0, 0.0, 4.0, 4.0], (16, 12)), Err(ImportError::Usage(_))));
        std::fs::remove_dir_all(&dir).ok();
    }
}
