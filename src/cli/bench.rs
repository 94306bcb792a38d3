//! `grasphoi bench [--objects …] [--seeds …] [--noise none|paper|hard] [--hands …] --out DIR`:
//! the spec's synthetic benchmark (SPEC §7). Every object × seed × hands choice is synthesised
//! into `DIR/scenes/OBJECT-HANDS-sSEED` by `grasphoi synth`'s own code
//! ([`super::synth::synthesize`]; a scene already there is reused, so a benchmark interrupted
//! while synthesising goes on where it stopped), the scenes run through `grasphoi batch` into
//! `DIR/results` (with its `table.csv` / `table.json`), and the paper-style table is printed:
//! one line per object and one for all, each hand–contact column before → after refinement.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::synth::noise::NoisePreset;
use crate::synth::scene::{HandsChoice, SynthOptions};

/// What `grasphoi bench` was asked for.
#[derive(Debug)]
pub struct BenchRequest<'a> {
    pub objects: &'a [String],
    pub seeds: &'a [u64],
    pub noise: NoisePreset,
    pub hands: &'a [HandsChoice],
    pub out: &'a Path,
    pub jobs: Option<usize>,
    pub to: &'a str,
    pub config: Option<&'a Path>,
    pub resume: bool,
    pub json: bool,
}

fn hands_name(h: HandsChoice) -> &'static str {
    match h {
        HandsChoice::Right => "right",
        HandsChoice::Left => "left",
        HandsChoice::Both => "both",
    }
}

/// Synthesises the scenes (in parallel) and runs the batch; returns the batch's failures.
pub fn run(req: &BenchRequest<'_>) -> anyhow::Result<()> {
    let scenes_dir = req.out.join("scenes");
    std::fs::create_dir_all(&scenes_dir)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", scenes_dir.display()))?;
    let mut wanted: Vec<(PathBuf, SynthOptions)> = Vec::new();
    for object in req.objects {
        for &hands in req.hands {
            for &seed in req.seeds {
                let name: String = object
                    .chars()
                    .map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' })
                    .collect();
                let dir = scenes_dir.join(format!("{name}-{}-s{seed}", hands_name(hands)));
                let options = SynthOptions {
                    object: object.clone(),
                    seed,
                    hands,
                    noise: req.noise,
                    pose_init: true,
                    amodal: true,
                };
                wanted.push((dir, options));
            }
        }
    }
    let model = crate::body::BodyModel::builtin_makehuman()?;
    let jobs = req.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build()?;
    let quiet = req.json;
    if !quiet {
        eprintln!("bench: {} scenes ({:?} noise) into {}", wanted.len(), req.noise, scenes_dir.display());
    }
    let made: Vec<Result<PathBuf, String>> = pool.install(|| {
        wanted
            .par_iter()
            .map(|(dir, options)| {
                if dir.join(crate::io::MANIFEST_FILE).is_file() {
                    return Ok(dir.clone());
                }
                let mut lines = Vec::new();
                super::synth::synthesize(dir, options, &model, &mut |l| lines.push(l))
                    .map(|_| dir.clone())
                    .map_err(|e| format!("{}: {}", dir.display(), super::error_text(&e)))
            })
            .collect()
    });
    let mut bundles = Vec::new();
    for m in made {
        match m {
            Ok(dir) => bundles.push(dir),
            // A scene no placement of which the pipeline accepts is left out, with its reason.
            Err(e) => eprintln!("bench: no scene: {e}"),
        }
    }
    if bundles.is_empty() {
        anyhow::bail!("bench: no scene could be synthesised");
    }
    let results = req.out.join("results");
    let outcomes = super::batch::batch(&super::batch::BatchRequest {
        bundles: &bundles,
        out: &results,
        jobs: req.jobs,
        shard: None,
        to: req.to,
        config: req.config,
        resume: req.resume,
        retry_failed: false,
        json: req.json,
        quiet: true,
    })?;
    let mut rows = crate::table::read_rows(std::slice::from_ref(&results))?;
    crate::table::sort_by_bundle(&mut rows);
    if req.json {
        print!("{}", crate::table::to_json(&rows));
    } else {
        println!("{}", crate::table::paper_table(&rows, true));
        println!("per-scene rows: {}", results.join(super::batch::TABLE_CSV).display());
    }
    let failed = outcomes.iter().filter(|o| o.status == "failed").count();
    if failed > 0 {
        return Err(super::batch::Failures { failed, total: outcomes.len() }.into());
    }
    Ok(())
}
