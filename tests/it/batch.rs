//! `grasphoi batch`, `table` and `bench` as a user runs them: shards merged by `table` give the
//! rows of the bundles' own `grasphoi run` results, a killed batch resumed redoes only what was
//! unfinished, `--jobs` changes nothing but the wall time, one broken bundle fails alone.
//!
//! Twelve bundles from two synthetic scenes, each copy with its own configuration in its
//! `scene.json` (fewer silhouette and refinement iterations, a different count per copy), so every
//! bundle gives its own result and a run takes about a second in the dev profile; a thirteenth
//! bundle has lost its object mesh.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

use serde_json::Value;

fn grasphoi() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grasphoi"))
}

fn ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what}: {:?}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

pub(crate) struct Bundles {
    pub root: PathBuf,
    /// The twelve good bundles.
    pub good: Vec<PathBuf>,
    pub broken: PathBuf,
}

/// The bundles, made once for every test of this file.
pub(crate) fn bundles() -> &'static Bundles {
    static B: OnceLock<Bundles> = OnceLock::new();
    B.get_or_init(|| {
        let root = std::env::temp_dir().join(format!("grasphoi-batch-{}", std::process::id()));
        std::fs::remove_dir_all(&root).ok();
        let scenes = root.join("scenes");
        let made: Vec<PathBuf> = std::thread::scope(|s| {
            let jobs: Vec<_> = [("lemon", "none", "1"), ("can", "paper", "2")]
                .map(|(object, noise, seed)| {
                    let dir = scenes.join(object);
                    s.spawn(move || {
                        let out = grasphoi()
                            .args([
                                "synth", "--json", "--object", object, "--noise", noise, "--seed", seed,
                                "--out",
                            ])
                            .arg(&dir)
                            .output()
                            .unwrap();
                        ok(&out, "synth");
                        dir
                    })
                })
                .into_iter()
                .collect();
            jobs.into_iter().map(|j| j.join().unwrap()).collect()
        });
        let dir = root.join("bundles");
        let mut good = Vec::new();
        for k in 0..12 {
            let scene = &made[k % 2];
            let bundle = dir.join(format!("b{k:02}"));
            copy_dir(scene, &bundle);
            let manifest = bundle.join("scene.json");
            let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
            v["config"] = serde_json::json!({
                "silhouette": { "iterations": 8 + k },
                "refine": { "iterations": 30 + 10 * k as u32, "coarse_iterations": 30 },
            });
            std::fs::write(&manifest, serde_json::to_string_pretty(&v).unwrap()).unwrap();
            good.push(bundle);
        }
        let broken = dir.join("b12_broken");
        copy_dir(&good[0], &broken);
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(broken.join("scene.json")).unwrap()).unwrap();
        std::fs::remove_file(broken.join(v["object"]["mesh"].as_str().unwrap())).unwrap();
        Bundles { root, good, broken }
    })
}

/// `grasphoi table DIRS --format json`, rows sorted by bundle, without the stage times.
fn table_rows(dirs: &[&Path]) -> Vec<serde_json::Map<String, Value>> {
    let out = grasphoi().arg("table").args(dirs).args(["--format", "json"]).output().unwrap();
    ok(&out, "table");
    let rows: Vec<serde_json::Map<String, Value>> = serde_json::from_slice(&out.stdout).unwrap();
    let mut rows: Vec<_> = rows
        .into_iter()
        .map(|mut r| {
            r.retain(|k, _| !k.starts_with("time_"));
            r
        })
        .collect();
    rows.sort_by(|a, b| a["bundle"].as_str().cmp(&b["bundle"].as_str()));
    rows
}

/// Every result file of every result folder in `dir` with the stage times taken out of
/// `result.json`, by folder name.
fn results_without_times(dir: &Path) -> Vec<(String, String, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let folder = entry.unwrap().path();
        if !folder.is_dir() || folder.file_name().unwrap().to_string_lossy().starts_with('.') {
            continue;
        }
        let name = folder.file_name().unwrap().to_string_lossy().into_owned();
        for file in std::fs::read_dir(&folder).unwrap() {
            let file = file.unwrap().path();
            let file_name = file.file_name().unwrap().to_string_lossy().into_owned();
            let mut bytes = std::fs::read(&file).unwrap();
            if file_name == "result.json" {
                let mut v: Value = serde_json::from_slice(&bytes).unwrap();
                for s in v["stages"].as_array_mut().unwrap() {
                    let s = s.as_object_mut().unwrap();
                    s.remove("seconds");
                    s.remove("phases");
                }
                bytes = serde_json::to_vec(&v).unwrap();
            }
            out.push((name.clone(), file_name, bytes));
        }
    }
    out.sort();
    out
}

fn batch_json(args: &[&std::ffi::OsStr]) -> (Output, Value) {
    let out = grasphoi().arg("batch").args(args).arg("--json").output().unwrap();
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("batch --json: {e}: {}", String::from_utf8_lossy(&out.stderr)));
    (out, v)
}

#[test]
fn shards_merge_into_the_rows_of_individual_runs_and_jobs_change_nothing() {
    let b = bundles();
    let work = b.root.join("shards");
    let (a, bb, single, individual) = (work.join("a"), work.join("b"), work.join("jobs1"), work.join("runs"));
    let mut all: Vec<&std::ffi::OsStr> = b.good.iter().map(|p| p.as_os_str()).collect();
    all.push(b.broken.as_os_str());
    // The two shards, two jobs each, the bundles named one by one.
    let mut failed = 0;
    for (i, dir) in [(0, &a), (1, &bb)] {
        let shard = format!("{i}/2");
        let mut args = all.clone();
        args.extend([
            "--out".as_ref(),
            dir.as_os_str(),
            "--shard".as_ref(),
            shard.as_ref(),
            "--jobs".as_ref(),
            "2".as_ref(),
        ]);
        let (out, v) = batch_json(&args);
        let f = v["failed"].as_u64().unwrap() as i32;
        assert_eq!(out.status.code(), Some(f), "the exit code is the number of failures");
        assert_eq!(v["total"], if i == 0 { 7 } else { 6 }, "13 bundles in two shards");
        failed += f;
        assert!(dir.join("table.csv").is_file() && dir.join("table.json").is_file());
    }
    assert_eq!(failed, 1, "the broken bundle fails alone");
    // The same bundles from a list file (relative names), one job.
    let list = b.root.join("bundles").join("list.txt");
    let names: Vec<String> =
        b.good.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    std::fs::write(&list, format!("# the good ones\n{}\n", names.join("\n"))).unwrap();
    let (out, v) = batch_json(&[
        list.as_os_str(),
        "--out".as_ref(),
        single.as_os_str(),
        "--jobs".as_ref(),
        "1".as_ref(),
    ]);
    ok(&out, "batch --jobs 1");
    assert_eq!(v["total"], 12);

    // Each good bundle on its own.
    for (k, bundle) in b.good.iter().enumerate() {
        let out = grasphoi()
            .arg("run")
            .arg(bundle)
            .arg("--json")
            .arg("--out")
            .arg(individual.join(format!("r{k:02}")))
            .output()
            .unwrap();
        ok(&out, "run");
    }
    let merged = table_rows(&[&a, &bb]);
    assert_eq!(merged.len(), 13);
    let broken = merged.iter().find(|r| r["status"] == "failed").expect("a failed row");
    assert_eq!(broken["bundle"], b.broken.display().to_string());
    assert!(
        broken["error"].as_str().unwrap().contains(".obj"),
        "names the missing mesh: {}",
        broken["error"]
    );
    let good: Vec<_> = merged.iter().filter(|r| r["status"] == "ok").cloned().collect();
    let runs = table_rows(&[&individual]);
    assert_eq!(good, runs, "the shards' rows are the individual runs' rows");
    assert!(good.iter().all(|r| r["cpp_percent_after"].is_number() && r["pa_mpjpe_mm_after"].is_number()));
    let distinct: BTreeSet<String> = good.iter().map(|r| r["pd_mean_mm_after"].to_string()).collect();
    assert!(distinct.len() > 2, "the copies give different results: {distinct:?}");

    // --jobs 1 and --jobs 2 write the same files (stage times aside).
    let two: Vec<_> = [results_without_times(&a), results_without_times(&bb)]
        .concat()
        .into_iter()
        .filter(|(folder, ..)| !folder.starts_with("b12_broken"))
        .collect();
    let mut two = two;
    two.sort();
    assert_eq!(results_without_times(&single), two);
}

#[test]
fn a_killed_batch_resumed_redoes_only_the_unfinished_bundles() {
    let b = bundles();
    let out_dir = b.root.join("resume");
    let pattern = b.root.join("bundles").join("b[01]?");
    let mut child = grasphoi()
        .arg("batch")
        .arg(&pattern)
        .arg("--out")
        .arg(&out_dir)
        .args(["--jobs", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let finished = |dir: &Path| -> BTreeSet<String> {
        let Ok(entries) = std::fs::read_dir(dir) else { return BTreeSet::new() };
        entries
            .flatten()
            .filter(|e| {
                !e.file_name().to_string_lossy().starts_with('.') && e.path().join("result.json").is_file()
            })
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect()
    };
    let start = std::time::Instant::now();
    while finished(&out_dir).len() < 3 {
        assert!(child.try_wait().unwrap().is_none(), "the batch ended before it could be killed");
        assert!(start.elapsed().as_secs() < 300, "no result after 5 minutes");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let before = finished(&out_dir);
    assert!(before.len() < 12, "killed midway: {before:?}");
    // Every folder there is complete: each file its result.json lists has its size.
    for name in &before {
        let folder = out_dir.join(name);
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(folder.join("result.json")).unwrap()).unwrap();
        for (file, record) in v["files"].as_object().unwrap() {
            let len = std::fs::metadata(folder.join(file)).unwrap().len();
            assert_eq!(Some(len), record["bytes"].as_u64(), "{name}/{file}");
        }
    }
    let stamp =
        |name: &str| std::fs::metadata(out_dir.join(name).join("result.json")).unwrap().modified().unwrap();
    let stamps: Vec<_> = before.iter().map(|n| stamp(n)).collect();

    let (out, v) =
        batch_json(&[pattern.as_os_str(), "--out".as_ref(), out_dir.as_os_str(), "--resume".as_ref()]);
    ok(&out, "batch --resume");
    let skipped: BTreeSet<String> = v["bundles"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| o["status"] == "skipped")
        .map(|o| Path::new(o["folder"].as_str().unwrap()).file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(skipped, before, "exactly the finished bundles are skipped");
    assert_eq!(v["ran"].as_u64().unwrap() as usize, 12 - before.len());
    let after: Vec<_> = before.iter().map(|n| stamp(n)).collect();
    assert_eq!(stamps, after, "finished results are left alone");
    assert_eq!(finished(&out_dir).len(), 12);

    // The same rows as an uninterrupted batch of the same bundles.
    let whole = b.root.join("resume-whole");
    let (out, _) = batch_json(&[pattern.as_os_str(), "--out".as_ref(), whole.as_os_str()]);
    ok(&out, "batch");
    assert_eq!(table_rows(&[&out_dir]), table_rows(&[&whole]));
    let table: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("table.json")).unwrap()).unwrap();
    assert_eq!(table.len(), 12, "table.json covers the resumed and the earlier results");
    // Nothing a killed run leaves behind remains beside the folders.
    let leftovers: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn table_sorts_worst_first_and_refuses_what_is_not_a_result() {
    let b = bundles();
    let dir = b.root.join("sorted");
    let picked: Vec<&std::ffi::OsStr> = b.good[..4].iter().map(|p| p.as_os_str()).collect();
    let mut args = picked.clone();
    args.extend(["--out".as_ref(), dir.as_os_str(), "--to".as_ref(), "seat".as_ref()]);
    let (out, _) = batch_json(&args);
    ok(&out, "batch --to seat");
    let rows = table_rows(&[&dir]);
    assert!(
        rows.iter().all(|r| r["to"] == "seat" && r["cpp_percent_after"].is_null() && r["seat_n"].is_number())
    );
    let out = grasphoi()
        .arg("table")
        .arg(&dir)
        .args(["--format", "json", "--sort", "seat_n", "--worst", "2"])
        .output()
        .unwrap();
    ok(&out, "table --sort");
    let worst: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    let mut n: Vec<f64> = rows.iter().map(|r| r["seat_n"].as_f64().unwrap()).collect();
    n.sort_by(|a, b| b.total_cmp(a));
    assert_eq!(worst.iter().map(|r| r["seat_n"].as_f64().unwrap()).collect::<Vec<_>>(), n[..2]);
    let md = grasphoi().arg("table").arg(&dir).output().unwrap();
    ok(&md, "table");
    let text = String::from_utf8_lossy(&md.stdout);
    assert!(
        text.contains("**mean**") && text.contains("**median**") && text.contains("Hand PA-MPJPE"),
        "{text}"
    );
    // Not results: an empty folder, an unknown column.
    let empty = b.root.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = grasphoi().arg("table").arg(&empty).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no result folder"));
    let out = grasphoi().arg("table").arg(&dir).args(["--sort", "cpp"]).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown column \"cpp\""));
    // No result folder inside a bundle.
    let inside = b.good[1].join("runs");
    let out = grasphoi().arg("batch").arg(&b.good[1]).arg("--out").arg(&inside).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("inside the bundle"));
    assert!(!inside.exists(), "nothing is left in the bundle");
    // A table.csv a user wrote is not replaced.
    let mine = b.root.join("mine");
    std::fs::create_dir_all(&mine).unwrap();
    std::fs::write(mine.join("table.csv"), "my,own\n").unwrap();
    let out = grasphoi().arg("batch").arg(&b.good[0]).arg("--out").arg(&mine).output().unwrap();
    assert!(!out.status.success());
    assert_eq!(std::fs::read_to_string(mine.join("table.csv")).unwrap(), "my,own\n");
}

#[test]
fn bench_prints_the_paper_table() {
    let b = bundles();
    let dir = b.root.join("bench");
    let config = b.root.join("fast.json");
    std::fs::write(
        &config,
        r#"{ "silhouette": { "iterations": 8 }, "refine": { "iterations": 40, "coarse_iterations": 30 } }"#,
    )
    .unwrap();
    let out = grasphoi()
        .args(["bench", "--objects", "lemon", "--seeds", "3", "--noise", "none", "--out"])
        .arg(&dir)
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    ok(&out, "bench");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().find(|l| l.starts_with("| lemon | 1 |")).unwrap_or_else(|| panic!("{text}"));
    assert!(line.matches(" → ").count() == 4, "four hand columns before → after: {line}");
    assert!(text.lines().any(|l| l.starts_with("| all | 1 |")), "{text}");
    assert!(dir.join("results").join("table.csv").is_file());
}
