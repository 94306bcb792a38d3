//! The command line: `grasphoi <command>`. Every command is a thin layer over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod metrics;
mod run;
mod synth;

/// grasphoi: full-body human–object reconstruction with finger-level grasps, the geometric core.
#[derive(Debug, Parser)]
#[command(name = "grasphoi", version, about, arg_required_else_help = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Hand–object metrics of two meshes: IV, PD, CPP, contact, Chamfer and F-score.
    ///
    /// The whole HAND mesh is the hand region. Both meshes are read in metres, in one frame.
    Metrics {
        /// Hand mesh (.glb, .gltf or .obj).
        hand_mesh: PathBuf,
        /// Object mesh (.glb, .gltf or .obj).
        object_mesh: PathBuf,
        /// Translate the object by X Y Z metres before measuring.
        #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
        offset: Option<Vec<f32>>,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Also render a PNG: the hand coloured by signed distance to the object (red inside,
        /// white at the surface, blue up to 10 mm away, grey beyond) alone and with the object.
        #[arg(long, value_name = "PNG")]
        png: Option<PathBuf>,
        /// View direction of the PNG: rotation about the up axis (+Y), degrees.
        #[arg(long, default_value_t = 35.0, allow_negative_numbers = true)]
        yaw: f32,
        /// View direction of the PNG: elevation, degrees.
        #[arg(long, default_value_t = 20.0, allow_negative_numbers = true)]
        pitch: f32,
    },
    /// Run the pipeline on a scene bundle and write result.json and the placed meshes.
    ///
    /// Stages run in order: depth, hands, amodal, scale, pose, silhouette, contact, pairs, seat,
    /// refine, metrics. Results go to OUT (default BUNDLE/results): result.json, result.glb,
    /// object.obj and hand_{right,left}.obj in camera space (metres), and the inpainting crop.
    Run {
        /// The bundle folder (or its scene.json).
        bundle: PathBuf,
        /// Output folder for result.json and the meshes.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Stop after this stage.
        #[arg(long, default_value = "metrics")]
        to: String,
        /// Print result.json to stdout instead of a summary.
        #[arg(long)]
        json: bool,
    },
    /// Write a synthetic scene bundle with ground truth: the built-in body holding an object.
    ///
    /// The grasp is closed finger by finger until it touches the surface (no vertex deeper than
    /// 2 mm); the estimates carry the preset's seeded upstream errors (see docs/synthetic-scenes.md).
    Synth {
        /// Output folder; must not exist yet (or be empty).
        #[arg(long)]
        out: PathBuf,
        /// A built-in object (can, mug, lemon, milk, gelatin_box, domino, ball, bread) or a mesh path.
        #[arg(long, default_value = "can")]
        object: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value_t = crate::synth::scene::HandsChoice::Right)]
        hands: crate::synth::scene::HandsChoice,
        #[arg(long, value_enum, default_value_t = crate::synth::noise::NoisePreset::Paper)]
        noise: crate::synth::noise::NoisePreset,
        /// Leave out the initial object pose, so the pipeline registers the object itself.
        #[arg(long)]
        no_pose_init: bool,
        /// Leave out the amodal mask (the inpainter's output), so the pipeline falls back to S_vis.
        #[arg(long)]
        no_amodal: bool,
        /// Print a JSON summary.
        #[arg(long)]
        json: bool,
    },
}

/// Parses the process arguments and runs the command; errors are printed to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs one parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Metrics { hand_mesh, object_mesh, offset, json, png, yaw, pitch } => {
            let offset = offset.map_or(glam::Vec3::ZERO, |v| glam::Vec3::new(v[0], v[1], v[2]));
            let png = png.map(|path| metrics::PngRequest { path, yaw_deg: yaw, pitch_deg: pitch });
            metrics::run(&hand_mesh, &object_mesh, offset, json, png.as_ref())
        }
        Command::Run { bundle, out, to, json } => run::run(&bundle, out.as_deref(), &to, json),
        Command::Synth { out, object, seed, hands, noise, no_pose_init, no_amodal, json } => {
            let options = crate::synth::scene::SynthOptions {
                object,
                seed,
                hands,
                noise,
                pose_init: !no_pose_init,
                amodal: !no_amodal,
            };
            synth::run(&out, &options, json)
        }
    }
}
