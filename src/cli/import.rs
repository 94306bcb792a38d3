//! `grasphoi import --out BUNDLE --image PHOTO …`: a scene bundle from the upstream tools' own
//! output files, through [`crate::import::import_bundle`]. Prints what it assumed (or, with
//! `--json`, the decisions as JSON).

use std::path::PathBuf;

use crate::import::{CameraArg, ImportSpec, import_bundle};

/// Parses `a,b,c,…` into exactly `n` numbers.
fn numbers<const N: usize>(flag: &str, text: &str) -> anyhow::Result<[f64; N]> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{flag} {text:?}: {e}"))?;
    let n = v.len();
    let out: [f64; N] =
        v.try_into().map_err(|_| anyhow::anyhow!("{flag} needs {N} comma-separated numbers, got {n}"))?;
    if out.iter().any(|x| !x.is_finite()) {
        anyhow::bail!("{flag} {text:?}: every number must be finite");
    }
    Ok(out)
}

/// The command's arguments, as clap parsed them.
#[derive(Debug, clap::Args)]
pub struct ImportArgs {
    /// The bundle folder to write; must not exist yet (or be empty), unless --force.
    #[arg(long)]
    pub out: PathBuf,
    /// The photo (PNG or JPEG); its size is the camera's.
    #[arg(long)]
    pub image: PathBuf,
    /// MoGe-2 `infer --maps` output folder: depth.exr and fov.json (the default depth and camera).
    #[arg(long, value_name = "DIR")]
    pub moge: Option<PathBuf>,
    /// Depth map: .exr (float32 metres), .npy (metres) or 16-bit .png (millimetres); inf, NaN, 0 invalid.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Camera intrinsics in pixels.
    #[arg(long, value_name = "FX,FY,CX,CY", conflicts_with_all = ["fov_x", "cam_k"])]
    pub camera: Option<String>,
    /// Horizontal field of view in degrees (square pixels, principal point at the centre).
    #[arg(long, value_name = "DEG", conflicts_with = "cam_k")]
    pub fov_x: Option<f64>,
    /// A 3×3 intrinsics text file (FoundationPose's cam_K.txt).
    #[arg(long, value_name = "FILE")]
    pub cam_k: Option<PathBuf>,
    /// Body parameters .npz: SMPL-X/SMPL-H keys (global_orient, body_pose, transl, betas…) or AMASS (poses, trans).
    #[arg(long)]
    pub body: PathBuf,
    /// The frame of an AMASS sequence.
    #[arg(long, value_name = "K")]
    pub frame: Option<usize>,
    /// `builtin:makehuman` (default) or a model file (SMPL-H .npz, glTF skin .glb), copied into the bundle.
    #[arg(long)]
    pub body_model: Option<String>,
    /// WiLoR-mini predict() output saved as JSON (or pickled, numpy arrays inside).
    #[arg(long)]
    pub hands: PathBuf,
    /// Object mesh: .glb/.gltf (Hunyuan3D's Y-up GLB as it is), .obj or .ply, any frame and scale.
    #[arg(long)]
    pub object_mesh: PathBuf,
    /// Visible object mask S_vis (PNG, nonzero = object), the photo's size.
    #[arg(long, value_name = "PNG")]
    pub object_mask: PathBuf,
    /// Amodal mask S_a (PNG, nonzero = object), the photo's size.
    #[arg(long, value_name = "PNG", conflicts_with = "amodal_crop")]
    pub amodal_mask: Option<PathBuf>,
    /// The inpainted amodal crop, pasted back over --crop-box and thresholded (alpha, else grey).
    #[arg(long, value_name = "PNG", requires = "crop_box")]
    pub amodal_crop: Option<PathBuf>,
    /// The crop's box in the photo, pixels.
    #[arg(long, value_name = "X0,Y0,X1,Y1", requires = "amodal_crop")]
    pub crop_box: Option<String>,
    /// FoundationPose ob_in_cam/<id>.txt: the 4×4 object-in-camera matrix.
    #[arg(long, value_name = "FILE")]
    pub object_pose: Option<PathBuf>,
    /// Hand–object contacts: 100DOH hand_dets/obj_dets or HOI-DETR-style JSON.
    #[arg(long, value_name = "FILE")]
    pub contacts: Option<PathBuf>,
    /// The object's noun (the inpainting prompt); default "object".
    #[arg(long, value_name = "NAME")]
    pub object_name: Option<String>,
    /// Print the decisions as JSON.
    #[arg(long)]
    pub json: bool,
    /// Replace a non-empty --out folder (never one holding an input).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: ImportArgs) -> anyhow::Result<()> {
    let camera = match (&args.camera, args.fov_x, &args.cam_k) {
        (Some(c), _, _) => Some(CameraArg::Intrinsics(numbers::<4>("--camera", c)?)),
        (None, Some(deg), _) => Some(CameraArg::FovX(deg)),
        (None, None, Some(k)) => Some(CameraArg::CamK(k.clone())),
        (None, None, None) => None,
    };
    let amodal_crop = match (&args.amodal_crop, &args.crop_box) {
        (Some(p), Some(b)) => Some((p.clone(), numbers::<4>("--crop-box", b)?)),
        _ => None,
    };
    let spec = ImportSpec {
        out: args.out,
        image: args.image,
        moge: args.moge,
        depth: args.depth,
        camera,
        body: args.body,
        body_model: args.body_model,
        frame: args.frame,
        hands: args.hands,
        object_mesh: args.object_mesh,
        object_mask: args.object_mask,
        amodal_mask: args.amodal_mask,
        amodal_crop,
        object_pose: args.object_pose,
        contacts: args.contacts,
        object_name: args.object_name,
        force: args.force,
    };
    let report = import_bundle(&spec)?;
    if args.json {
        let v = serde_json::json!({ "out": report.out.display().to_string(), "decisions": report.decisions });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let c = &report.manifest.camera;
    println!(
        "wrote {} ({}×{}, fx {:.2} fy {:.2}, {} hand(s)); what was assumed:",
        report.out.display(),
        c.width,
        c.height,
        c.fx,
        c.fy,
        report.manifest.hands.len()
    );
    for d in &report.decisions {
        let mark = if d.warning { "warning: " } else { "" };
        println!("  {}: {mark}{}", d.subject, d.decision);
    }
    Ok(())
}
