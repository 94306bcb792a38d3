//! The command line: `grasphoi <command>`. Every command is a thin layer over the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod batch;
mod bench;
mod fix;
mod import;
mod metrics;
mod render;
mod rig;
mod run;
mod synth;

/// grasphoi: full-body human–object reconstruction with finger-level grasps, the geometric core.
#[derive(Debug, Parser)]
#[command(
    name = "grasphoi",
    version,
    about,
    after_help = "With no command, grasphoi opens the editor on the built-in demo scene.",
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    #[command(subcommand)]
    /// What to do; none opens the editor on the built-in demo scene.
    pub command: Option<Command>,
    #[command(flatten)]
    pub profile: ProfileArgs,
}

/// The editor's `--profile` flags.
#[derive(Debug, Args)]
pub struct ProfileArgs {
    /// Drive the editor with a script (orbit the 3D view, drag the object so the stages re-run)
    /// and print frame timings to stdout when the window closes.
    #[arg(long)]
    pub profile: bool,
    /// With --profile: close the window after N scripted frames.
    #[arg(long, value_name = "N", requires = "profile")]
    pub profile_frames: Option<usize>,
}

impl ProfileArgs {
    fn options(&self) -> Option<crate::app::profile::ProfileOptions> {
        self.profile.then_some(crate::app::profile::ProfileOptions { frames: self.profile_frames })
    }
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Hand–object metrics of two meshes: IV, PD, CPP, contact, Chamfer and F-score.
    ///
    /// The whole HAND mesh is the hand region. Both meshes are read in metres, in one frame.
    Metrics {
        /// Hand mesh (.glb, .gltf, .obj or .ply).
        hand_mesh: PathBuf,
        /// Object mesh (.glb, .gltf, .obj or .ply).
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
        /// Overwrite the PNG if it exists (never one of the two meshes).
        #[arg(long, requires = "png")]
        force: bool,
    },
    /// Open the editor on a scene bundle: stage list, image and 3D views, live edits.
    ///
    /// Drag the object in the image view (Shift: depth, Ctrl: turn), set the seating depth N; the
    /// stages from contact (or seat) re-run on a background thread. Edits are saved to
    /// BUNDLE/edits.json (File → Save edits). Press H in the editor for every shortcut.
    ///
    /// On a results folder (a `grasphoi batch --out` folder, or one holding result folders) it
    /// opens the failure browser: the results table, sortable and filtered ("CPP < 80", "any
    /// warning"), with thumbnails; Up/Down walk it, Enter opens a row in the editor, Escape
    /// goes back.
    ///
    /// On an animated scene (`SCENE.glb`, a rigged character and a prop) it opens the keyframe
    /// editor: a timeline with the keys, the 3D view with the heat map, per-frame metrics, "Fix
    /// this frame" / "Fix all keyframes" (as `grasphoi fix`), prop moves (Shift+drag), undo,
    /// Save (SCENE-fixed.glb beside it) and Save As.
    View {
        /// The bundle folder (or its scene.json), a results folder, or an animated .glb/.gltf.
        bundle: PathBuf,
        /// An animated scene's joint names: a preset (makehuman, mixamo, rigify, smplh) or a
        /// JSON map file (default: detected).
        #[arg(long)]
        map: Option<String>,
        #[command(flatten)]
        profile: ProfileArgs,
    },
    /// Run the pipeline on a scene bundle and write result.json and the placed meshes.
    ///
    /// Stages run in order: depth, hands, amodal, scale, pose, silhouette, contact, pairs, seat,
    /// refine, metrics. Results go to OUT (default BUNDLE/results): result.json (with each
    /// state's parameters), result_params.npz (SMPL-H layout), result.glb (a skinned, Y-up scene
    /// with the photo's camera and a keyframe per state), object.obj and hand_{right,left}.obj in
    /// camera space (metres), and the inpainting crop.
    /// The folder is written as a whole (a temporary folder beside it, then one rename),
    /// replacing an earlier grasphoi result there; other files in it are kept. A second run on
    /// the same OUT at once is refused (OUT's lock file, `.OUT.lock`, beside it).
    Run {
        /// The bundle folder (or its scene.json).
        bundle: PathBuf,
        /// Output folder for result.json and the meshes; never the bundle's folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Stop after this stage.
        #[arg(long, default_value = "metrics")]
        to: String,
        /// Print result.json to stdout instead of a summary.
        #[arg(long)]
        json: bool,
        /// Replace files in OUT under the result's names (result.json, object.obj, …) that
        /// grasphoi did not write.
        #[arg(long)]
        force: bool,
        /// result.glb's keyframes: `all` (input, seated, refined at frames 0, 1, 2) or
        /// `refined` (the refined pose alone, as the rest pose).
        #[arg(long, default_value = "all")]
        keyframes: String,
        /// Put the photo in result.glb as an image plane behind the scene.
        #[arg(long)]
        with_photo: bool,
        /// Print where the time went: each stage and its phases (SDF grid, silhouette fit,
        /// grasp fit, scoring, …) and the loading and writing around them (to stderr with
        /// --json). result.json's stage records hold the same phases.
        #[arg(long)]
        profile: bool,
    },
    /// Render the scene after a stage to a PNG: the photo with the reconstruction overlaid
    /// (image view) or an orbit view of body, hands and object.
    ///
    /// Runs the pipeline up to STAGE, then renders headless (a GPU or Mesa's lavapipe). Layers:
    /// background, body, hands, object, heatmap, pairs, keypoints, skeleton, s_vis, s_occ, s_a.
    Render {
        /// The bundle folder (or its scene.json).
        bundle: PathBuf,
        /// Show the scene after this stage.
        #[arg(long, default_value = "metrics")]
        stage: String,
        /// `image` (the bundle camera over the photo) or `orbit` (a 3D view of the scene).
        #[arg(long, default_value = "image")]
        view: String,
        /// The PNG to write (default BUNDLE/results/render_STAGE_VIEW.png).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Comma-separated layers to draw (e.g. `body,hands,object,heatmap,pairs`), or changes to
        /// the default set (`+heatmap,-keypoints`). Default: background, body, hands, object,
        /// pairs, keypoints.
        #[arg(long, allow_hyphen_values = true)]
        layers: Option<String>,
        /// Image size WIDTHxHEIGHT (default: the photo's for the image view, 800x600 for orbit).
        #[arg(long)]
        size: Option<String>,
        /// Orbit view: turn about the vertical, degrees (0 looks from the camera; default 34).
        #[arg(long, allow_negative_numbers = true)]
        yaw: Option<f32>,
        /// Orbit view: elevation, degrees (default 17).
        #[arg(long, allow_negative_numbers = true)]
        pitch: Option<f32>,
        /// Orbit view: frame the object and the hands instead of the whole body.
        #[arg(long)]
        focus_hands: bool,
        /// Overwrite the PNG if it exists.
        #[arg(long)]
        force: bool,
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
    /// Print the JSON Schema of `scene.json` (draft 2020-12), for validating what an adapter
    /// writes (the same file as docs/scene-bundle.schema.json).
    Schema,
    /// Run the pipeline on many bundles, in parallel, into one result folder each.
    ///
    /// BUNDLES are bundle folders (or their scene.json), globs (`'data/*/'`) or text files listing
    /// bundles one a line. Each result goes to OUT/NAME-HASH (named from the bundle's path),
    /// written as `grasphoi run` writes it; a bundle that fails gets a result.json with its error
    /// and the batch goes on. OUT/table.csv and OUT/table.json hold the table when it ends. The
    /// exit code is the number of failed bundles (at most 100). See README: cluster runs.
    Batch {
        /// Bundle folders, globs or list files.
        #[arg(required = true)]
        bundles: Vec<PathBuf>,
        /// The folder of the result folders.
        #[arg(long)]
        out: PathBuf,
        /// Bundles at a time (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Run only shard I of N of the sorted list (I from 0), for cluster job arrays.
        #[arg(long, value_name = "I/N")]
        shard: Option<String>,
        /// Stop each run after this stage.
        #[arg(long, default_value = "metrics")]
        to: String,
        /// A JSON file of configuration overrides laid over each bundle's own `config`.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Skip bundles whose folder holds a finished result (ok or failed); run the rest.
        #[arg(long)]
        resume: bool,
        /// With --resume: run the failed bundles again too.
        #[arg(long, requires = "resume")]
        retry_failed: bool,
        /// No progress; print a JSON summary on stdout.
        #[arg(long)]
        json: bool,
    },
    /// The table of result folders: one row per result, every metric before and after.
    ///
    /// Each DIR is a result folder or a folder of them (a batch's OUT); several DIRs (the shards
    /// of a cluster run) merge into one table. Column names: docs/results-table.md.
    Table {
        /// Result folders, or folders holding result folders.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// md (the rows, mean and median, the paper-style table), csv or json (a list of rows).
        #[arg(long, default_value = "md")]
        format: String,
        /// Order worst first by this column (e.g. cpp_percent_after); default: by bundle.
        #[arg(long, value_name = "METRIC")]
        sort: Option<String>,
        /// Keep the K worst rows by --sort.
        #[arg(long, value_name = "K")]
        worst: Option<usize>,
        /// `object`: the paper-style table per object.
        #[arg(long, value_name = "KEY")]
        group_by: Option<String>,
        /// Keep rows matching, e.g. "CPP < 80", "any warning", "failed", joined by `and`.
        #[arg(long)]
        filter: Option<String>,
    },
    /// The synthetic benchmark: synthesise scenes, run them as a batch, print the paper's table.
    ///
    /// Scenes go to OUT/scenes (one already there is reused), results to OUT/results.
    Bench {
        /// Comma-separated built-in objects or mesh paths (default: every shipped object).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Comma-separated seeds.
        #[arg(long, value_delimiter = ',', default_value = "1")]
        seeds: Vec<u64>,
        #[arg(long, value_enum, default_value_t = crate::synth::noise::NoisePreset::Paper)]
        noise: crate::synth::noise::NoisePreset,
        /// Comma-separated: right, left, both.
        #[arg(long, value_enum, value_delimiter = ',', default_value = "right")]
        hands: Vec<crate::synth::scene::HandsChoice>,
        #[arg(long)]
        out: PathBuf,
        /// Scenes (and then bundles) at a time (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        #[arg(long, default_value = "metrics")]
        to: String,
        /// A JSON file of configuration overrides for every run.
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Skip scenes whose result is already in OUT/results.
        #[arg(long)]
        resume: bool,
        /// Print the rows as JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// Assemble a scene bundle from the upstream tools' own output files (MoGe-2, WiLoR-mini,
    /// SMPL-X parameters, FoundationPose, masks, a mesh) and print what was assumed.
    ///
    /// Writes a new folder (a temporary one beside it, then one rename) that `grasphoi run`
    /// accepts, copying every input; see docs/import.md.
    Import(Box<import::ImportArgs>),
    /// Refine the grasp of an animated character at chosen frames and write the keys back.
    ///
    /// Reads a .glb with a skinned character (joint names through --map or a detected preset)
    /// and a prop mesh node; at each frame the hands near the prop (or --hand) are refined
    /// against the prop's surface, without keypoints, regularised to the animated pose. The
    /// changed rotation keys go into the same animation of a copy of the file (OUT); nothing
    /// else in it changes. Prints CPP, PD and IV per frame and hand, before → after.
    Fix {
        /// The animated scene (.glb).
        scene: PathBuf,
        /// The fixed file to write (never the input).
        #[arg(long)]
        out: PathBuf,
        /// A frame (42) or an inclusive range (30..60).
        #[arg(long)]
        frames: Option<String>,
        /// Every frame that holds a key on the hands or the prop.
        #[arg(long)]
        keyframes: bool,
        /// right, left or both (default: the hands near the prop).
        #[arg(long)]
        hand: Option<String>,
        /// The prop node's name (default: the one mesh node without a skin).
        #[arg(long)]
        prop: Option<String>,
        /// A name-map preset or a JSON map file (see rig-check).
        #[arg(long)]
        map: Option<String>,
        /// Spread each correction over ±K frames.
        #[arg(long, default_value_t = 0)]
        blend: u32,
        /// Frames per second of the animation's timeline.
        #[arg(long, default_value_t = 24.0)]
        fps: f32,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Seat the prop against the hand(s) first: a 1-D search of its translation toward the
        /// palm (Eq. 6's pair distances with the penetration penalty); its size never changes.
        /// The move is written into the prop's translation keys.
        #[arg(long)]
        seat: bool,
        /// Replace OUT if it exists.
        #[arg(long)]
        force: bool,
        /// Write the corrected rotation channels as a new animation ("grasphoi fix"), leaving
        /// the file's own animation as it is.
        #[arg(long)]
        as_new_animation: bool,
    },
    /// Which SMPL-H joints a rigged glTF's joint names give: found, missing, ambiguous.
    ///
    /// Presets: makehuman (also ue4), mixamo, rigify, smplh; without --map the preset matching
    /// the most skin joints is used. A user map is a JSON object of SMPL-H joint name → rig
    /// joint name (see docs/artist-workflow.md).
    RigCheck {
        /// The rig (.glb or .gltf) with a skinned mesh.
        file: PathBuf,
        /// A preset name or a JSON map file.
        #[arg(long)]
        map: Option<String>,
        /// Print the check as JSON.
        #[arg(long)]
        json: bool,
    },
}

/// Every file a command reads from the bundle given as `arg` (its folder or manifest): the
/// manifest, each file it names and the editor's `edits.json`. No command writes over one.
fn bundle_inputs(arg: &std::path::Path, bundle: &crate::io::SceneBundle) -> Vec<PathBuf> {
    let manifest = if arg.is_dir() { arg.join(crate::io::MANIFEST_FILE) } else { arg.to_owned() };
    crate::io::results::bundle_inputs(&manifest, bundle, &[crate::app::edits::EDITS_FILE])
}

/// Refuses to write `out` over one of `inputs`, whatever `--force` says.
fn refuse_input(out: &std::path::Path, inputs: &[PathBuf]) -> anyhow::Result<()> {
    if let Some(input) = crate::io::results::same_file_as(out, inputs) {
        anyhow::bail!(
            "{} is an input of this command ({}): choose another output; nothing is written over an input",
            out.display(),
            input.display()
        );
    }
    Ok(())
}

/// Parses the process arguments and runs the command; errors are printed to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_text(&e));
            match e.downcast_ref::<batch::Failures>() {
                Some(f) => ExitCode::from(f.exit_code()),
                None => ExitCode::FAILURE,
            }
        }
    }
}

/// An error and its causes on one line, `outer: cause: …`, each cause once: our errors spell
/// their source out in their own message (`cannot read mesh file F: No such file`) and also
/// return it as `source()`, so anyhow's `{:#}` would print it twice.
pub fn error_text(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

/// Runs one parsed command.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    let Some(command) = cli.command else {
        eprintln!("grasphoi: writing the built-in demo scene…");
        let dir = crate::app::write_demo_bundle()?;
        eprintln!("grasphoi: opening the editor on {} (grasphoi --help lists the commands)", dir.display());
        return crate::app::run_editor(crate::app::Startup::Bundle(dir), cli.profile.options());
    };
    match command {
        Command::Fix {
            scene,
            out,
            frames,
            keyframes,
            hand,
            prop,
            map,
            blend,
            fps,
            json,
            seat,
            force,
            as_new_animation,
        } => fix::run(&fix::FixRequest {
            scene: &scene,
            out: &out,
            frames: frames.as_deref(),
            keyframes,
            hand: hand.as_deref(),
            prop: prop.as_deref(),
            map: map.as_deref(),
            blend,
            fps,
            json,
            seat,
            force,
            as_new_animation,
        }),
        Command::RigCheck { file, map, json } => rig::run(&file, map.as_deref(), json),
        Command::Schema => {
            print!("{}", crate::io::manifest::SCENE_SCHEMA);
            Ok(())
        }
        Command::View { bundle, map, profile } => {
            if crate::app::anim_editor::is_animated_scene_path(&bundle) {
                let choice = crate::body::MapChoice::from_arg(map.as_deref())?;
                // Fail on the command line, not in a window, when the scene does not open.
                crate::app::anim_editor::AnimDoc::load(&bundle, &choice)?;
                return crate::app::anim_editor::run_anim_editor(bundle, choice);
            }
            if map.is_some() {
                anyhow::bail!("--map applies to an animated .glb/.gltf scene, not to {}", bundle.display());
            }
            if crate::app::browser::is_results_folder(&bundle) {
                return crate::app::run_editor(crate::app::Startup::Results(vec![bundle]), profile.options());
            }
            // Fail on the command line, not in a window, when the bundle does not load.
            for warning in crate::io::SceneBundle::load(&bundle)?.warnings {
                eprintln!("warning: {warning}");
            }
            crate::app::run_editor(crate::app::Startup::Bundle(bundle), profile.options())
        }
        Command::Metrics { hand_mesh, object_mesh, offset, json, png, yaw, pitch, force } => {
            let offset = offset.map_or(glam::Vec3::ZERO, |v| glam::Vec3::new(v[0], v[1], v[2]));
            let png = png.map(|path| metrics::PngRequest { path, yaw_deg: yaw, pitch_deg: pitch, force });
            metrics::run(&hand_mesh, &object_mesh, offset, json, png.as_ref())
        }
        Command::Run { bundle, out, to, json, force, keyframes, with_photo, profile } => {
            run::run(&run::RunRequest {
                bundle: &bundle,
                out: out.as_deref(),
                to: &to,
                json,
                force,
                keyframes: &keyframes,
                with_photo,
                profile,
            })
        }
        Command::Render { bundle, stage, view, out, layers, size, yaw, pitch, focus_hands, force } => {
            render::run(&render::RenderRequest {
                bundle: &bundle,
                stage: &stage,
                view: &view,
                out: out.as_deref(),
                layers: layers.as_deref(),
                size: size.as_deref(),
                yaw_deg: yaw,
                pitch_deg: pitch,
                focus_hands,
                force,
            })
        }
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
        Command::Batch { bundles, out, jobs, shard, to, config, resume, retry_failed, json } => {
            let outcomes = batch::batch(&batch::BatchRequest {
                bundles: &bundles,
                out: &out,
                jobs,
                shard: shard.as_deref(),
                to: &to,
                config: config.as_deref(),
                resume,
                retry_failed,
                json,
                quiet: false,
            })?;
            let failed = outcomes.iter().filter(|o| o.status == "failed").count();
            if failed > 0 {
                return Err(batch::Failures { failed, total: outcomes.len() }.into());
            }
            Ok(())
        }
        Command::Table { dirs, format, sort, worst, group_by, filter } => {
            batch::table_command(&batch::TableRequest {
                dirs: &dirs,
                format: &format,
                sort: sort.as_deref(),
                worst,
                group_by: group_by.as_deref(),
                filter: filter.as_deref(),
            })
        }
        Command::Bench { objects, seeds, noise, hands, out, jobs, to, config, resume, json } => {
            let objects = if objects.is_empty() {
                crate::synth::scene::BUILTIN_OBJECTS.iter().map(|o| o.name.to_owned()).collect()
            } else {
                objects
            };
            bench::run(&bench::BenchRequest {
                objects: &objects,
                seeds: &seeds,
                noise,
                hands: &hands,
                out: &out,
                jobs,
                to: &to,
                config: config.as_deref(),
                resume,
                json,
            })
        }
        Command::Import(args) => import::run(*args),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot read mesh file m.obj: {source}")]
    struct Outer {
        source: std::io::Error,
    }

    #[test]
    fn each_cause_prints_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory");
        let e = anyhow::Error::new(Outer { source: io }).context("in scene.json");
        assert_eq!(format!("{e:#}").matches("No such file").count(), 2, "anyhow alone repeats it");
        assert_eq!(error_text(&e), "in scene.json: cannot read mesh file m.obj: No such file or directory");
    }
}
