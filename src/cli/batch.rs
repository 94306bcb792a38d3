//! `grasphoi batch BUNDLES... --out DIR [--jobs N] [--shard I/N] [--to STAGE] [--config FILE]
//! [--resume] [--json]` and `grasphoi table DIR...`.
//!
//! - **The list.** Each argument is a bundle folder (or its `scene.json`), a glob (`data/*/`,
//!   `data/**`-free: `*`, `?` and `[…]` within one path component, matched in sorted order) or a
//!   text file listing bundles, one a line (`#` starts a comment; relative paths are relative to
//!   the list's folder). The same bundle named twice runs once. The list is sorted by the
//!   bundles' real paths, so the order and the shards do not depend on how it was spelled.
//! - **Shards.** `--shard I/N` keeps the bundles at positions `I, I+N, I+2N, …` of the sorted
//!   list: N shards cover the list exactly once, whatever machine runs which.
//! - **One folder per bundle.** `DIR/NAME-HASH`: NAME is the bundle folder's name (characters
//!   outside `[A-Za-z0-9._-]` as `_`), HASH the first 8 hexadecimal digits of the SHA-256 of its
//!   real path, so two bundles called `scene_0` in different places get different folders and a
//!   bundle gets the same folder in every run. Each is written by `grasphoi run`'s own code
//!   ([`super::run::produce`]), through `io::results`: claimed and locked, then committed as a
//!   whole, so a killed batch leaves each folder with a complete result or none.
//! - **Failures.** A bundle that fails (does not load, a stage fails) gets a `result.json` with
//!   `"status": "failed"` and its `"error"` ([`crate::table::failed_result`]); the batch goes on.
//!   The exit code is the number of failed bundles (at most 100).
//! - **Resume.** `--resume` skips a bundle whose folder holds a `result.json` (ok or failed: a
//!   failure is deterministic; `--retry-failed` runs those again) and runs the rest. What a killed
//!   run left beside a folder (its lock, a partial folder) is put right by the claim.
//! - **Parallel.** `--jobs N` (default: the cores) bundles at a time on a rayon pool, one pipeline
//!   per job. Every stage's result is independent of the number of threads, so `--jobs` changes
//!   only the wall time: the loops sized by the core count (SDF grid, winding numbers) write
//!   disjoint outputs, and the fixed two-way splits (the soft silhouette's two halves of the
//!   faces, the two scored states) reduce in a fixed order. The pipeline is deliberately not made
//!   single-threaded inside a job: the soft silhouette's split is part of its floating-point
//!   result, and a batch row must equal the bundle's own `grasphoi run`.
//! - **Table.** When the batch ends, `DIR/table.csv` and `DIR/table.json` hold the table of every
//!   result folder in `DIR` (this shard's and any other's written there), sorted by bundle
//!   ([`crate::table`]). Each is replaced only when grasphoi wrote it (its header or shape is
//!   checked before anything runs).

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context as _;
use rayon::prelude::*;
use sha2::Digest as _;

use super::run::{ProduceRequest, produce, stage_named};
use crate::io::results::{RESULT_FILE, ResultFile, ResultFolder};
use crate::pipeline::StageId;
use crate::table::{self, Row};

/// The batch's table files in `DIR`.
pub const TABLE_CSV: &str = "table.csv";
pub const TABLE_JSON: &str = "table.json";

/// What `grasphoi batch` was asked for.
#[derive(Debug)]
pub struct BatchRequest<'a> {
    pub bundles: &'a [PathBuf],
    pub out: &'a Path,
    pub jobs: Option<usize>,
    pub shard: Option<&'a str>,
    pub to: &'a str,
    pub config: Option<&'a Path>,
    pub resume: bool,
    pub retry_failed: bool,
    /// No progress lines; the summary as JSON on stdout.
    pub json: bool,
    /// No summary on stdout (`bench` prints its own table).
    pub quiet: bool,
}

/// The batch ended with this many failed bundles: the process exits with that code (at most 100).
#[derive(Debug, thiserror::Error)]
#[error("{failed} of {total} bundles failed (their errors are in their result folders and {TABLE_CSV})")]
pub struct Failures {
    pub failed: usize,
    pub total: usize,
}

impl Failures {
    pub fn exit_code(&self) -> u8 {
        self.failed.min(100) as u8
    }
}

/// One bundle of the list.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BatchItem {
    /// The bundle as given (a folder or a `scene.json`; from a list, joined to the list's folder).
    pub given: PathBuf,
    /// Its real path (the folder), the key of sorting, sharding and naming.
    pub real: PathBuf,
    /// The result folder's name under `DIR`.
    pub folder: String,
}

/// `I/N` → `(I, N)` with `I < N`.
pub fn parse_shard(text: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--shard {text:?}: expected I/N with 0 <= I < N (e.g. 0/4)");
    let (i, n) = text.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// The stable folder name of a bundle at real path `real`.
pub fn folder_name(real: &Path) -> String {
    let base = real.file_name().map_or_else(|| "bundle".to_owned(), |n| n.to_string_lossy().into_owned());
    let mut name: String = base
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '_' })
        .collect();
    if name.starts_with('.') {
        name.replace_range(..1, "_");
    }
    name.truncate(80);
    let digest = sha2::Sha256::digest(real.as_os_str().as_encoded_bytes());
    let hash: String = digest.iter().take(4).map(|b| format!("{b:02x}")).collect();
    format!("{name}-{hash}")
}

/// Whether `text` holds a wildcard of [`wildcard_match`].
fn has_wildcard(text: &str) -> bool {
    text.contains(['*', '?', '['])
}

/// Shell-style matching of one path component: `*` any run, `?` one character, `[abc]`, `[a-z]`,
/// `[!a]` one of (or none of) a set. A name starting with `.` matches only a pattern that does.
pub fn wildcard_match(pattern: &str, name: &str) -> bool {
    if name.starts_with('.') && !pattern.starts_with('.') {
        return false;
    }
    fn go(p: &[char], n: &[char]) -> bool {
        match p.first() {
            None => n.is_empty(),
            Some('*') => (0..=n.len()).any(|k| go(&p[1..], &n[k..])),
            Some('?') => !n.is_empty() && go(&p[1..], &n[1..]),
            Some('[') => {
                let Some(close) = p.iter().skip(2).position(|&c| c == ']').map(|i| i + 2) else {
                    return n.first() == Some(&'[') && go(&p[1..], &n[1..]);
                };
                let Some(&c) = n.first() else { return false };
                let (negate, set) = match p[1] {
                    '!' | '^' => (true, &p[2..close]),
                    _ => (false, &p[1..close]),
                };
                let mut hit = false;
                let mut i = 0;
                while i < set.len() {
                    if i + 2 < set.len() && set[i + 1] == '-' {
                        hit |= set[i] <= c && c <= set[i + 2];
                        i += 3;
                    } else {
                        hit |= set[i] == c;
                        i += 1;
                    }
                }
                hit != negate && go(&p[close + 1..], &n[1..])
            }
            Some(&c) => n.first() == Some(&c) && go(&p[1..], &n[1..]),
        }
    }
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    go(&p, &n)
}

/// The paths a glob matches, sorted; wildcards only within components.
pub fn glob(pattern: &Path) -> Vec<PathBuf> {
    let mut found = vec![PathBuf::new()];
    for part in pattern.components() {
        let text = part.as_os_str().to_string_lossy();
        if !has_wildcard(&text) {
            for f in &mut found {
                f.push(part);
            }
            found.retain(|f| f.exists());
            continue;
        }
        let mut next = Vec::new();
        for base in &found {
            let dir = if base.as_os_str().is_empty() { Path::new(".") } else { base.as_path() };
            let Ok(entries) = std::fs::read_dir(dir) else { continue };
            let mut names: Vec<String> =
                entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
            names.sort();
            next.extend(names.into_iter().filter(|n| wildcard_match(&text, n)).map(|n| base.join(n)));
        }
        found = next;
    }
    found.sort();
    found
}

/// The bundles the arguments name (module docs), deduplicated and sorted by real path. A name
/// that is none of a bundle, a glob matching one or a list is an error naming it.
pub fn expand_bundles(args: &[PathBuf]) -> anyhow::Result<Vec<BatchItem>> {
    let mut given: Vec<PathBuf> = Vec::new();
    for arg in args {
        let text = arg.to_string_lossy();
        if !arg.exists() && has_wildcard(&text) {
            let matched: Vec<PathBuf> = glob(arg).into_iter().filter(|p| is_bundle(p)).collect();
            if matched.is_empty() {
                anyhow::bail!("{text}: the pattern matches no bundle folder (a folder holding scene.json)");
            }
            given.extend(matched);
        } else if is_bundle(arg) {
            given.push(arg.clone());
        } else if arg.is_file() {
            let list = crate::input::read_json_text(arg, 64 << 20)
                .with_context(|| format!("cannot read the bundle list {}", arg.display()))?;
            let base = arg.parent().unwrap_or(Path::new("."));
            for (k, line) in list.lines().enumerate() {
                let line = line.split('#').next().unwrap_or("").trim();
                if line.is_empty() {
                    continue;
                }
                let path = base.join(line);
                if !is_bundle(&path) {
                    anyhow::bail!(
                        "{}:{}: {} is not a bundle (a folder holding scene.json, or its scene.json)",
                        arg.display(),
                        k + 1,
                        path.display()
                    );
                }
                given.push(path);
            }
        } else if arg.is_dir() {
            anyhow::bail!(
                "{} is not a bundle (no {} in it); for the bundles inside it pass {}/*/",
                arg.display(),
                crate::io::MANIFEST_FILE,
                arg.display()
            );
        } else {
            anyhow::bail!("{}: no such bundle, pattern or list", arg.display());
        }
    }
    let mut items = Vec::new();
    for g in given {
        let folder = if g.is_dir() {
            g.clone()
        } else {
            g.parent().map_or_else(|| PathBuf::from("."), Path::to_owned)
        };
        let real = folder.canonicalize().with_context(|| format!("cannot resolve {}", folder.display()))?;
        let name = folder_name(&real);
        items.push(BatchItem { given: g, real, folder: name });
    }
    items.sort_by(|a, b| a.real.cmp(&b.real));
    items.dedup_by(|a, b| a.real == b.real);
    Ok(items)
}

/// A bundle folder (holding `scene.json`) or a bundle's `scene.json`.
fn is_bundle(path: &Path) -> bool {
    if path.is_dir() {
        return path.join(crate::io::MANIFEST_FILE).is_file();
    }
    path.is_file() && path.file_name().is_some_and(|n| n == crate::io::MANIFEST_FILE)
}

/// The items of shard `i` of `n`.
pub fn shard(items: Vec<BatchItem>, (i, n): (usize, usize)) -> Vec<BatchItem> {
    items.into_iter().enumerate().filter(|(k, _)| k % n == i).map(|(_, item)| item).collect()
}

/// How one bundle of the batch ended.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ItemOutcome {
    pub bundle: String,
    pub folder: PathBuf,
    /// `ok`, `failed`, or `skipped` (`--resume`: its folder already held a result).
    pub status: &'static str,
    pub error: Option<String>,
    pub seconds: f64,
    /// What the result folder's claim had to say (a dead run's lock taken over, its partial
    /// folder removed).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

/// Whether a result folder holds a finished result, and whether it failed.
fn finished(folder: &Path) -> Option<bool> {
    let result = table::read_result(folder).ok()?;
    Some(result.get("status").and_then(|s| s.as_str()) == Some("failed"))
}

/// A table file in `out` may be replaced only when grasphoi wrote it.
fn check_table_files(out: &Path) -> anyhow::Result<()> {
    let csv = out.join(TABLE_CSV);
    if csv.exists() {
        let text = std::fs::read_to_string(&csv).unwrap_or_default();
        if !text.starts_with(&table::COLUMNS[..3].join(",")) {
            anyhow::bail!(
                "{} is not a table grasphoi wrote (its header is not {}…): move it, or choose another --out",
                csv.display(),
                table::COLUMNS[..3].join(",")
            );
        }
    }
    let json = out.join(TABLE_JSON);
    if json.exists() {
        let ours = std::fs::read_to_string(&json)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| {
                v.as_array().map(|a| a.iter().all(|r| r.get("bundle").is_some() && r.get("status").is_some()))
            })
            .unwrap_or(false);
        if !ours {
            anyhow::bail!(
                "{} is not a table grasphoi wrote (not a list of rows with bundle and status): move it, or choose another --out",
                json.display()
            );
        }
    }
    Ok(())
}

/// Runs one bundle into `out/item.folder`: the result, or the failure's `result.json`.
fn run_item(
    item: &BatchItem,
    out: &Path,
    to: StageId,
    config: Option<(&Path, &serde_json::Value)>,
) -> ItemOutcome {
    let start = Instant::now();
    let dir = out.join(&item.folder);
    let bundle = item.given.display().to_string();
    let req = ProduceRequest {
        bundle: &item.given,
        out: Some(&dir),
        to,
        force: false,
        config,
        keyframes: crate::io::gltf_scene::Keyframes::All,
        with_photo: false,
    };
    let mut notes = Vec::new();
    let produced = produce(&req, &mut |line| notes.push(line), |_| {});
    let error = match produced {
        Ok(_) => None,
        Err(e) => {
            let text = super::error_text(&e);
            // The failure is recorded in the bundle's folder, through the same claim and commit.
            let manifest = if item.given.is_dir() {
                item.given.join(crate::io::MANIFEST_FILE)
            } else {
                item.given.clone()
            };
            // The bundle as `grasphoi run` records it: the folder as given.
            let given = if item.given.is_dir() {
                item.given.as_path()
            } else {
                item.given.parent().unwrap_or(Path::new("."))
            };
            let record = table::failed_result(&given.display().to_string(), to, &text);
            let written = ResultFolder::claim(&dir, &[manifest], false).and_then(|folder| {
                let bytes = (serde_json::to_string_pretty(&record).unwrap_or_default() + "\n").into_bytes();
                folder.commit(&[ResultFile { name: RESULT_FILE.into(), bytes }])
            });
            match written {
                Ok(_) => Some(text),
                Err(w) => Some(format!("{text} (and its failure could not be recorded: {w})")),
            }
        }
    };
    ItemOutcome {
        bundle,
        folder: dir,
        status: if error.is_some() { "failed" } else { "ok" },
        error,
        seconds: start.elapsed().as_secs_f64(),
        notes,
    }
}

/// Runs the batch; returns the outcomes in list order.
pub fn batch(req: &BatchRequest<'_>) -> anyhow::Result<Vec<ItemOutcome>> {
    let to = stage_named(req.to)?;
    let config = match req.config {
        None => None,
        Some(path) => {
            let text = crate::input::read_json_text(path, 1 << 20)
                .with_context(|| format!("cannot read the configuration {}", path.display()))?;
            let v: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
            // Checked once here, over the defaults, so a typo fails before anything runs.
            crate::pipeline::PipelineConfig::from_overrides(Some(&v))
                .with_context(|| format!("in {}", path.display()))?;
            Some((path.to_owned(), v))
        }
    };
    let mut items = expand_bundles(req.bundles)?;
    let total_listed = items.len();
    if let Some(s) = req.shard {
        items = shard(items, parse_shard(s)?);
    }
    if req.out.exists() && !req.out.is_dir() {
        anyhow::bail!("--out {} is a file, not a folder", req.out.display());
    }
    let created = !req.out.exists();
    std::fs::create_dir_all(req.out).with_context(|| format!("cannot create {}", req.out.display()))?;
    let real_out = req.out.canonicalize().with_context(|| format!("cannot resolve {}", req.out.display()))?;
    if let Some(item) = items.iter().find(|item| real_out.starts_with(&item.real)) {
        if created {
            std::fs::remove_dir(req.out).ok();
        }
        anyhow::bail!(
            "--out {} is inside the bundle {}: choose a folder outside every bundle",
            req.out.display(),
            item.real.display()
        );
    }
    check_table_files(req.out)?;
    let jobs = req.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let pool =
        rayon::ThreadPoolBuilder::new().num_threads(jobs).build().context("cannot start the job threads")?;

    let terminal = std::io::stderr().is_terminal() && !req.json;
    let bar = if terminal {
        let bar = indicatif::ProgressBar::new(items.len() as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30.cyan/blue} {pos}/{len} bundles, {per_sec}, ETA {eta}, {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_message("0 failed");
        bar
    } else {
        indicatif::ProgressBar::hidden()
    };
    if !req.json {
        let shard = req.shard.map_or_else(String::new, |s| format!(" (shard {s} of {total_listed})"));
        bar.println(format!(
            "batch: {} bundles{shard}, {jobs} jobs, into {}",
            items.len(),
            req.out.display()
        ));
    }
    let done = AtomicUsize::new(0);
    let failed = AtomicUsize::new(0);
    let start = Instant::now();
    let n = items.len();
    let config_ref = config.as_ref().map(|(p, v)| (p.as_path(), v));
    let outcomes: Vec<ItemOutcome> = pool.install(|| {
        items
            .par_iter()
            .map(|item| {
                let dir = req.out.join(&item.folder);
                let previous = if req.resume { finished(&dir) } else { None };
                let outcome = match previous {
                    Some(was_failure) if !(was_failure && req.retry_failed) => ItemOutcome {
                        bundle: item.given.display().to_string(),
                        folder: dir,
                        status: "skipped",
                        error: None,
                        seconds: 0.0,
                        notes: Vec::new(),
                    },
                    _ => run_item(item, req.out, to, config_ref),
                };
                let k = done.fetch_add(1, Ordering::SeqCst) + 1;
                if outcome.status == "failed" {
                    failed.fetch_add(1, Ordering::SeqCst);
                }
                let f = failed.load(Ordering::SeqCst);
                for note in &outcome.notes {
                    if terminal {
                        bar.println(format!("{}: {note}", outcome.bundle));
                    } else if !req.json {
                        eprintln!("{}: {note}", outcome.bundle);
                    }
                }
                if terminal {
                    bar.set_message(format!("{f} failed"));
                    bar.inc(1);
                    if let Some(e) = &outcome.error {
                        bar.println(format!("failed: {}: {e}", outcome.bundle));
                    }
                } else if !req.json {
                    let what = match &outcome.error {
                        Some(e) => format!("failed: {e}"),
                        None => outcome.status.to_owned(),
                    };
                    eprintln!("[{k}/{n}] {}: {what} ({:.1} s)", outcome.bundle, outcome.seconds);
                }
                outcome
            })
            .collect()
    });
    bar.finish_and_clear();
    write_tables(req.out)?;
    let failed = outcomes.iter().filter(|o| o.status == "failed").count();
    let skipped = outcomes.iter().filter(|o| o.status == "skipped").count();
    let elapsed = start.elapsed().as_secs_f64();
    if req.json && !req.quiet {
        let v = serde_json::json!({
            "out": req.out.display().to_string(),
            "total": outcomes.len(),
            "ran": outcomes.len() - skipped,
            "skipped": skipped,
            "failed": failed,
            "jobs": jobs,
            "seconds": elapsed,
            "bundles": outcomes,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else if !req.json {
        eprintln!(
            "batch: {} bundles in {elapsed:.1} s: {} ran, {skipped} skipped, {failed} failed; table in {}",
            outcomes.len(),
            outcomes.len() - skipped,
            req.out.join(TABLE_CSV).display()
        );
    }
    Ok(outcomes)
}

/// Writes `table.csv` and `table.json` of every result folder in `out`, sorted by bundle.
pub fn write_tables(out: &Path) -> anyhow::Result<Vec<Row>> {
    let folders = table::result_folders(out)?;
    let mut rows = Vec::new();
    for folder in folders {
        // A folder another process is replacing right now is read on the next table.
        if let Ok(result) = table::read_result(&folder) {
            rows.push(table::row_of(&folder, &result));
        }
    }
    table::sort_by_bundle(&mut rows);
    crate::geometry::save::write_atomic(&out.join(TABLE_CSV), table::to_csv(&rows).as_bytes())
        .with_context(|| format!("cannot write {}", out.join(TABLE_CSV).display()))?;
    crate::geometry::save::write_atomic(&out.join(TABLE_JSON), table::to_json(&rows).as_bytes())
        .with_context(|| format!("cannot write {}", out.join(TABLE_JSON).display()))?;
    Ok(rows)
}

/// What `grasphoi table` was asked for.
#[derive(Debug)]
pub struct TableRequest<'a> {
    pub dirs: &'a [PathBuf],
    pub format: &'a str,
    pub sort: Option<&'a str>,
    pub worst: Option<usize>,
    pub group_by: Option<&'a str>,
    pub filter: Option<&'a str>,
}

pub fn table_command(req: &TableRequest<'_>) -> anyhow::Result<()> {
    let mut rows = table::read_rows(req.dirs)?;
    let group_by_object = match req.group_by {
        None => false,
        Some("object") => true,
        Some(other) => anyhow::bail!("--group-by {other:?}: only `object` is known"),
    };
    if let Some(f) = req.filter {
        let filter = table::Filter::parse(f)?;
        let unknown = filter.unknown_columns(&table::columns(&rows));
        if !unknown.is_empty() {
            anyhow::bail!("--filter {f:?}: unknown column {}", unknown.join(", "));
        }
        rows.retain(|r| filter.keeps(r));
    }
    match req.sort {
        Some(metric) => table::sort_worst_first(&mut rows, metric)?,
        None if req.worst.is_some() => {
            anyhow::bail!("--worst needs --sort METRIC (the metric that says worst)")
        }
        None => table::sort_by_bundle(&mut rows),
    }
    if let Some(k) = req.worst {
        rows.truncate(k);
    }
    let text = match req.format {
        "md" | "markdown" => table::to_markdown(&rows, group_by_object),
        "csv" => table::to_csv(&rows),
        "json" => table::to_json(&rows),
        other => anyhow::bail!("--format {other:?}: one of md, csv, json"),
    };
    print!("{text}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wildcards_match_like_a_shell() {
        assert!(wildcard_match("scene_*", "scene_12"));
        assert!(wildcard_match("s?ene", "scene"));
        assert!(wildcard_match("[a-c]x", "bx") && !wildcard_match("[a-c]x", "dx"));
        assert!(wildcard_match("[!a]x", "bx") && !wildcard_match("[!a]x", "ax"));
        assert!(!wildcard_match("*", ".hidden"), "dot files only by an explicit dot");
        assert!(!wildcard_match("scene_*", "scene"));
    }

    #[test]
    fn shards_cover_the_list_once() {
        let items: Vec<BatchItem> = (0..7)
            .map(|k| BatchItem {
                given: format!("b{k}").into(),
                real: format!("/b{k}").into(),
                folder: format!("b{k}"),
            })
            .collect();
        let mut seen: Vec<String> =
            (0..3).flat_map(|i| shard(items.clone(), (i, 3))).map(|it| it.folder).collect();
        seen.sort();
        let mut all: Vec<String> = items.iter().map(|it| it.folder.clone()).collect();
        all.sort();
        assert_eq!(seen, all);
        assert_eq!(parse_shard("1/4").unwrap(), (1, 4));
        for bad in ["4/4", "1", "a/2", "0/0"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn folder_names_are_stable_distinct_and_safe() {
        let a = folder_name(Path::new("/data/x/scene 0"));
        assert_eq!(a, folder_name(Path::new("/data/x/scene 0")));
        assert!(a.starts_with("scene_0-") && a.len() == "scene_0-".len() + 8, "{a}");
        assert_ne!(a, folder_name(Path::new("/data/y/scene 0")));
        assert!(!folder_name(Path::new("/d/.hidden")).starts_with('.'));
    }
}
