//! The results folder (`grasphoi run --out DIR`, default `BUNDLE/results`): written whole or not
//! at all, never over a file grasphoi did not write, never over the bundle it came from.
//!
//! - **Claim** ([`ResultFolder::claim`]): `DIR` may not be, or hold, a file the bundle reads
//!   (its manifest and every file the manifest names), whatever `--force` says; it must be a
//!   folder without sub-folders (a result has none). A lock file `.DIR.lock` beside it, created
//!   with `create_new` and holding the process id, keeps a second run out until this one exits;
//!   the lock of a process that no longer runs is taken over, with a note, after putting back
//!   what that process left (below). The names a result uses ([`RESULT_NAMES`]) may only be
//!   replaced when an earlier run wrote them — listed in its `result.json`'s `files` section with
//!   the same size and SHA-256 (a `result.json` from before that section: any file of those
//!   names beside it) — or with `force`. Everything is checked before the pipeline runs, and
//!   again before the swap.
//! - **Commit** ([`ResultFolder::commit`]): every file is written into a temporary sibling
//!   `.DIR.partial-PID` and synced. When `DIR` does not exist, one rename puts the folder in
//!   place. Otherwise the old folder is renamed aside to `.DIR.old-PID`, the new one renamed to
//!   `DIR`, the files of the old folder that are not result files (a render, the user's notes)
//!   moved into the new one, and the rest of the old folder removed.
//! - **Recovery**: a process killed at any point leaves `DIR` with the old complete result or
//!   the new complete result; the one moment `DIR` is missing (between the two renames) the old
//!   folder sits aside complete. The next run that takes the dead process's lock puts an aside
//!   folder back (or moves the files it still holds into the new result) and removes a partial
//!   one.
//!
//! The `files` section ([`FileRecord`], one per file besides `result.json`, by name) lets anyone
//! check that a folder holds exactly the result it describes.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use sha2::Digest as _;

/// Marks a `result.json` as written by this tool.
pub const GENERATOR: &str = "grasphoi";

/// The result's own description; every other file is listed in its `files` section.
pub const RESULT_FILE: &str = "result.json";

/// Every name a result folder may hold a result file under. Any of them in `DIR` that an earlier
/// result did not write is a user's file, replaced only with `force`.
pub const RESULT_NAMES: [&str; 8] = [
    RESULT_FILE,
    "result.glb",
    super::params::PARAMS_FILE,
    "object.obj",
    "hand_right.obj",
    "hand_left.obj",
    "amodal_crop.png",
    "amodal_crop_mask.png",
];

/// Whether a result folder reserves `name` for a result file.
pub fn is_result_name(name: &str) -> bool {
    RESULT_NAMES.contains(&name)
}

/// One file of a result, as it will be written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ResultFile {
    /// The name inside the folder, one of [`RESULT_NAMES`].
    pub name: String,
    pub bytes: Vec<u8>,
}

/// An entry of `result.json`'s `files` section.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct FileRecord {
    /// Size in bytes.
    pub bytes: u64,
    /// SHA-256 of the content, lowercase hexadecimal.
    pub sha256: String,
}

impl FileRecord {
    /// The record of `bytes`.
    pub fn of(bytes: &[u8]) -> Self {
        let digest = sha2::Sha256::digest(bytes);
        let sha256 = digest.iter().map(|b| format!("{b:02x}")).collect();
        Self { bytes: bytes.len() as u64, sha256 }
    }
}

/// The `files` section of `result.json` for `files` (without `result.json` itself).
pub fn files_section(files: &[ResultFile]) -> BTreeMap<String, FileRecord> {
    files
        .iter()
        .filter(|f| f.name != RESULT_FILE)
        .map(|f| (f.name.clone(), FileRecord::of(&f.bytes)))
        .collect()
}

/// Every file a run of `bundle` reads, which no output may replace: the manifest (`manifest`,
/// its path as given), each file it names, and the files named `beside` in the bundle folder
/// (the editor's `edits.json`).
pub fn bundle_inputs(manifest: &Path, bundle: &super::SceneBundle, beside: &[&str]) -> Vec<PathBuf> {
    let mut files = vec![manifest.to_owned()];
    files.extend(beside.iter().map(|name| bundle.root.join(name)));
    files.extend(super::bundle::referenced_files(&bundle.manifest).iter().map(|f| bundle.root.join(f)));
    files
}

/// The entry of `inputs` that `path` is (the same file once links are resolved), if any.
pub fn same_file_as<'a>(path: &Path, inputs: &'a [PathBuf]) -> Option<&'a PathBuf> {
    let real = path.canonicalize().ok()?;
    inputs.iter().find(|i| i.canonicalize().is_ok_and(|i| i == real))
}

/// Why a result folder cannot be claimed or written.
#[derive(Debug, thiserror::Error)]
pub enum ResultsError {
    #[error(
        "the result folder {dir} would hold {file}, which the bundle reads: a result folder is replaced as a whole, so it can be neither the bundle's folder nor one of its sub-folders (choose another --out; the default is BUNDLE/results)"
    )]
    HoldsBundleFile { file: PathBuf, dir: PathBuf },
    #[error("{path} cannot be a result folder: {problem}")]
    NotAFolder { problem: String, path: PathBuf },
    #[error(
        "{dir} is busy: grasphoi process {pid} is writing a result there; wait for it, or remove the lock {lock} if no such process runs"
    )]
    Busy { pid: String, lock: PathBuf, dir: PathBuf },
    #[error(
        "{dir} holds {} grasphoi did not write ({}): pass --force to replace {}, or choose another --out",
        if names.len() == 1 { "a file" } else { "files" },
        names.join(", "),
        if names.len() == 1 { "it" } else { "them" }
    )]
    NotOurs { names: Vec<String>, dir: PathBuf },
    #[error("{file:?} is not a result file name (one of {})", RESULT_NAMES.join(", "))]
    UnknownName { file: String },
    #[error("cannot {action} {path}: {source}")]
    Io {
        action: &'static str,
        #[source]
        source: std::io::Error,
        path: PathBuf,
    },
}

fn io_err(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> ResultsError {
    let path = path.to_owned();
    move |source| ResultsError::Io { action, source, path }
}

/// A result folder claimed for one run: the lock is held until [`Self::commit`] or drop.
#[derive(Debug)]
pub struct ResultFolder {
    dir: PathBuf,
    lock: PathBuf,
    force: bool,
    notes: Vec<String>,
}

/// What an existing folder holds besides an earlier result's files (which go with it).
#[derive(Debug, Default)]
struct Existing {
    /// Files under result names that no earlier result wrote.
    foreign: Vec<String>,
    /// Other files, kept: moved into the new folder.
    kept: Vec<OsString>,
    /// Sub-folders and other entries a result folder cannot hold.
    folders: Vec<String>,
}

impl ResultFolder {
    /// Claims `dir` for a new result: checks that no file of `bundle_files` is in it, takes the
    /// lock (taking over a dead process's, after recovering what it left), and checks that
    /// every file under a result name is an earlier result's (or `force`). Nothing is written
    /// besides the lock.
    pub fn claim(dir: &Path, bundle_files: &[PathBuf], force: bool) -> Result<Self, ResultsError> {
        let not_folder =
            |problem: &str| ResultsError::NotAFolder { problem: problem.into(), path: dir.to_owned() };
        if dir.exists() && !dir.is_dir() {
            return Err(not_folder("it is a file"));
        }
        // Work on the real location: a link to a folder is followed once, here.
        let dir = real_path(dir).map_err(io_err("resolve the folder", dir))?;
        let (Some(parent), Some(name)) = (dir.parent(), dir.file_name()) else {
            return Err(not_folder("it has no parent folder"));
        };
        let name = name.to_string_lossy().into_owned();
        let lock = parent.join(format!(".{name}.lock"));
        // The lock, partial and aside folders are `.NAME.*` beside the folder.
        let ours_beside = format!(".{name}.");
        for file in bundle_files {
            let Ok(file) = real_path(file) else { continue };
            let beside = file.parent() == Some(parent)
                && file.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&ours_beside));
            if file.starts_with(&dir) || beside {
                return Err(ResultsError::HoldsBundleFile { file, dir });
            }
        }
        std::fs::create_dir_all(parent).map_err(io_err("create the folder", parent))?;
        let mut folder = Self { dir, lock, force, notes: Vec::new() };
        folder.take_lock()?;
        folder.recover_leftovers()?;
        let existing = folder.existing()?;
        folder.check(&existing)?;
        Ok(folder)
    }

    /// The folder the result goes to (links resolved).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// What the claim had to say: a stale lock taken over, leftovers put back, files replaced
    /// under `force`.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// Writes `files` as the result folder, as a whole (module docs), and releases the lock.
    /// Returns notes on what happened beyond the plain write.
    pub fn commit(mut self, files: &[ResultFile]) -> Result<Vec<String>, ResultsError> {
        if let Some(bad) = files.iter().find(|f| !is_result_name(&f.name)) {
            return Err(ResultsError::UnknownName { file: bad.name.clone() });
        }
        let mut notes = Vec::new();
        let tmp = sibling(&self.dir, "partial", std::process::id());
        let write = || -> Result<(), ResultsError> {
            if tmp.exists() {
                std::fs::remove_dir_all(&tmp).map_err(io_err("remove an old partial folder", &tmp))?;
            }
            std::fs::create_dir(&tmp).map_err(io_err("create the folder", &tmp))?;
            for f in files {
                let path = tmp.join(&f.name);
                let mut file = std::fs::File::create_new(&path).map_err(io_err("create", &path))?;
                file.write_all(&f.bytes).map_err(io_err("write", &path))?;
                file.sync_all().map_err(io_err("write", &path))?;
            }
            Ok(())
        };
        if let Err(e) = write() {
            std::fs::remove_dir_all(&tmp).ok();
            return Err(e);
        }
        let installed = self.install(&tmp, &mut notes);
        if installed.is_err() {
            std::fs::remove_dir_all(&tmp).ok();
        }
        installed?;
        self.release();
        notes.append(&mut self.notes);
        Ok(notes)
    }

    /// Puts the finished folder `tmp` in place of `dir`.
    fn install(&self, tmp: &Path, notes: &mut Vec<String>) -> Result<(), ResultsError> {
        if !self.dir.exists() {
            return std::fs::rename(tmp, &self.dir).map_err(io_err("move the result into place", &self.dir));
        }
        // Checked again: the folder may have changed while the pipeline ran.
        let existing = self.existing()?;
        self.check(&existing)?;
        if !existing.foreign.is_empty() {
            notes.push(format!(
                "replaced (--force) {} grasphoi did not write: {}",
                if existing.foreign.len() == 1 { "a file" } else { "files" },
                existing.foreign.join(", ")
            ));
        }
        let old = sibling(&self.dir, "old", std::process::id());
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io_err("remove an old folder", &old))?;
        }
        std::fs::rename(&self.dir, &old).map_err(io_err("move the earlier result aside", &self.dir))?;
        if let Err(e) = std::fs::rename(tmp, &self.dir) {
            std::fs::rename(&old, &self.dir).ok();
            return Err(ResultsError::Io {
                action: "move the result into place",
                source: e,
                path: self.dir.clone(),
            });
        }
        move_kept(&old, &self.dir, &existing.kept)?;
        std::fs::remove_dir_all(&old).map_err(io_err("remove the earlier result", &old))
    }

    fn check(&self, existing: &Existing) -> Result<(), ResultsError> {
        if !existing.folders.is_empty() {
            return Err(ResultsError::NotAFolder {
                problem: format!(
                    "it holds {} and a result folder holds none",
                    existing.folders.iter().map(|f| format!("{f}/")).collect::<Vec<_>>().join(", ")
                ),
                path: self.dir.clone(),
            });
        }
        if !existing.foreign.is_empty() && !self.force {
            return Err(ResultsError::NotOurs { names: existing.foreign.clone(), dir: self.dir.clone() });
        }
        Ok(())
    }

    fn existing(&self) -> Result<Existing, ResultsError> {
        if self.dir.exists() { classify(&self.dir) } else { Ok(Existing::default()) }
    }

    /// Creates the lock (`create_new`), taking over one whose process no longer runs.
    fn take_lock(&mut self) -> Result<(), ResultsError> {
        let me = LockOwner::current();
        for _ in 0..3 {
            match std::fs::File::create_new(&self.lock) {
                Ok(mut file) => {
                    file.write_all(me.text().as_bytes()).map_err(io_err("write the lock", &self.lock))?;
                    return Ok(());
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => {
                    return Err(ResultsError::Io {
                        action: "create the lock",
                        source: e,
                        path: self.lock.clone(),
                    });
                }
            }
            let text = std::fs::read_to_string(&self.lock).unwrap_or_default();
            let owner = LockOwner::parse(&text);
            match owner {
                Some(o) if !o.is_running() => {
                    // Re-read just before removing, so a lock another process took over in the
                    // meantime is left alone.
                    if std::fs::read_to_string(&self.lock).unwrap_or_default() == text {
                        std::fs::remove_file(&self.lock)
                            .map_err(io_err("remove a stale lock", &self.lock))?;
                        self.notes.push(format!(
                            "took over the lock of grasphoi process {}, which no longer runs: {}",
                            o.pid,
                            self.lock.display()
                        ));
                    }
                }
                _ => {
                    let pid = owner.map_or_else(|| "(unknown)".to_owned(), |o| o.pid.to_string());
                    return Err(ResultsError::Busy { pid, lock: self.lock.clone(), dir: self.dir.clone() });
                }
            }
        }
        Err(ResultsError::Busy { pid: "(changing)".into(), lock: self.lock.clone(), dir: self.dir.clone() })
    }

    /// Puts back what dead processes left beside the folder: an earlier result moved aside goes
    /// back when the folder is missing (else its kept files join the folder and the rest goes),
    /// a partial folder is removed.
    fn recover_leftovers(&mut self) -> Result<(), ResultsError> {
        let (Some(parent), Some(name)) = (self.dir.parent(), self.dir.file_name()) else { return Ok(()) };
        let name = name.to_string_lossy().into_owned();
        let Ok(entries) = std::fs::read_dir(parent) else { return Ok(()) };
        let mut leftovers: Vec<(String, u32, PathBuf)> = Vec::new();
        for entry in entries.flatten() {
            let file_name = entry.file_name().to_string_lossy().into_owned();
            for kind in ["old", "partial"] {
                let prefix = format!(".{name}.{kind}-");
                if let Some(pid) = file_name.strip_prefix(&prefix).and_then(|p| p.parse::<u32>().ok())
                    && pid != std::process::id()
                    && !(LockOwner { pid, start: None }).is_running()
                {
                    leftovers.push((kind.to_owned(), pid, entry.path()));
                }
            }
        }
        // Aside folders first: a missing result comes back before partial folders go.
        leftovers.sort_by_key(|(kind, ..)| kind != "old");
        for (kind, pid, path) in leftovers {
            if kind == "partial" {
                std::fs::remove_dir_all(&path).map_err(io_err("remove a partial result", &path))?;
                self.notes
                    .push(format!("removed the unfinished result of process {pid}: {}", path.display()));
            } else if !self.dir.exists() {
                std::fs::rename(&path, &self.dir).map_err(io_err("put the earlier result back", &path))?;
                self.notes.push(format!(
                    "put back the earlier result that process {pid} had moved aside: {}",
                    self.dir.display()
                ));
            } else {
                let existing = classify(&path)?;
                move_kept(&path, &self.dir, &existing.kept)?;
                std::fs::remove_dir_all(&path).map_err(io_err("remove an earlier result", &path))?;
                self.notes.push(format!(
                    "finished replacing the earlier result that process {pid} had moved aside: {}",
                    path.display()
                ));
            }
        }
        Ok(())
    }

    fn release(&self) {
        let mine = LockOwner::current().text();
        if std::fs::read_to_string(&self.lock).is_ok_and(|t| t == mine) {
            std::fs::remove_file(&self.lock).ok();
        }
    }
}

impl Drop for ResultFolder {
    fn drop(&mut self) {
        self.release();
    }
}

/// `.NAME.KIND-PID` beside `dir`.
fn sibling(dir: &Path, kind: &str, pid: u32) -> PathBuf {
    let name = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    dir.with_file_name(format!(".{name}.{kind}-{pid}"))
}

/// `path` with links and `..` resolved; a path that does not exist yet is resolved as far as it
/// exists.
fn real_path(path: &Path) -> std::io::Result<PathBuf> {
    let absolute = std::path::absolute(path)?;
    let mut rest = Vec::new();
    let mut base = absolute.as_path();
    loop {
        match base.canonicalize() {
            Ok(real) => {
                let mut out = real;
                for part in rest.iter().rev() {
                    out.push(part);
                }
                return Ok(out);
            }
            Err(e) => {
                let (Some(parent), Some(name)) = (base.parent(), base.file_name()) else { return Err(e) };
                rest.push(name.to_owned());
                base = parent;
            }
        }
    }
}

/// Sorts the entries of an existing folder by who wrote them.
fn classify(dir: &Path) -> Result<Existing, ResultsError> {
    let mut out = Existing::default();
    let listed = earlier_result_files(dir);
    let entries = std::fs::read_dir(dir).map_err(io_err("read the folder", dir))?;
    let mut names: Vec<(OsString, bool)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(io_err("read the folder", dir))?;
        let is_dir = entry.file_type().is_ok_and(|t| t.is_dir());
        names.push((entry.file_name(), is_dir));
    }
    names.sort();
    for (raw, is_dir) in names {
        let name = raw.to_string_lossy().into_owned();
        if is_dir {
            out.folders.push(name);
        } else if listed.as_ref().is_some_and(|l| l.contains(&name)) {
            // An earlier result's file: removed with it.
        } else if is_result_name(&name) {
            out.foreign.push(name);
        } else {
            out.kept.push(raw);
        }
    }
    Ok(out)
}

/// The files of `dir` that an earlier grasphoi result wrote, itself included: those its
/// `result.json` lists with the same size and SHA-256, or — for a `result.json` from before the
/// `files` section — every file under a result name. `None` when there is no grasphoi result.
fn earlier_result_files(dir: &Path) -> Option<Vec<String>> {
    let text = std::fs::read_to_string(dir.join(RESULT_FILE)).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    if v.get("generator").and_then(|g| g.as_str()) != Some(GENERATOR) {
        return None;
    }
    let mut ours = vec![RESULT_FILE.to_owned()];
    match v.get("files") {
        Some(files) => {
            let files: BTreeMap<String, FileRecord> = serde_json::from_value(files.clone()).ok()?;
            for (name, record) in files {
                if is_result_name(&name)
                    && name != RESULT_FILE
                    && std::fs::read(dir.join(&name)).is_ok_and(|b| FileRecord::of(&b) == record)
                {
                    ours.push(name);
                }
            }
        }
        None => ours.extend(
            RESULT_NAMES
                .iter()
                .filter(|n| **n != RESULT_FILE && dir.join(n).is_file())
                .map(|n| (*n).to_owned()),
        ),
    }
    Some(ours)
}

/// Moves the `kept` entries of `from` into `to`, leaving any whose name `to` already has.
fn move_kept(from: &Path, to: &Path, kept: &[OsString]) -> Result<(), ResultsError> {
    for name in kept {
        let (src, dst) = (from.join(name), to.join(name));
        if dst.exists() {
            continue;
        }
        std::fs::rename(&src, &dst).map_err(io_err("keep a file of the earlier folder", &src))?;
    }
    Ok(())
}

/// Who holds a lock: the process id and, on Linux, its start time (so a reused id is told
/// apart).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LockOwner {
    pid: u32,
    start: Option<u64>,
}

impl LockOwner {
    fn current() -> Self {
        let pid = std::process::id();
        Self { pid, start: process_start(pid) }
    }

    fn text(self) -> String {
        match self.start {
            Some(s) => format!("pid {}\nstart {s}\n", self.pid),
            None => format!("pid {}\n", self.pid),
        }
    }

    fn parse(text: &str) -> Option<Self> {
        let mut pid = None;
        let mut start = None;
        for line in text.lines() {
            match line.split_once(' ') {
                Some(("pid", v)) => pid = v.trim().parse().ok(),
                Some(("start", v)) => start = v.trim().parse().ok(),
                _ => {}
            }
        }
        Some(Self { pid: pid?, start })
    }

    /// Whether the process still runs. Where that cannot be told (not Linux), it is assumed to.
    fn is_running(self) -> bool {
        if cfg!(target_os = "linux") {
            match process_start(self.pid) {
                None => false,
                Some(now) => self.start.is_none_or(|s| s == now),
            }
        } else {
            true
        }
    }
}

/// The start time of a running (not zombie) process, from `/proc/PID/stat` (field 22, clock
/// ticks since boot); `None` when there is no such process.
fn process_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: split after it.
    let after = &stat[stat.rfind(')')? + 1..];
    let mut fields = after.split_whitespace();
    let state = fields.next()?;
    if state == "Z" || state == "X" {
        return None;
    }
    // Fields 4..=21 come before the start time.
    fields.nth(18)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("grasphoi-results-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&d).ok();
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn result(to: &str, files: &[(&str, &[u8])]) -> Vec<ResultFile> {
        let mut out: Vec<ResultFile> =
            files.iter().map(|(n, b)| ResultFile { name: (*n).into(), bytes: b.to_vec() }).collect();
        let json = serde_json::json!({ "generator": GENERATOR, "to": to, "files": files_section(&out) });
        out.push(ResultFile { name: RESULT_FILE.into(), bytes: json.to_string().into_bytes() });
        out
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_second_result_replaces_the_first_as_a_whole_and_keeps_other_files() {
        let root = temp("replace");
        let dir = root.join("out");
        let first = result("metrics", &[("object.obj", b"v 0 0 0\n"), ("result.glb", b"glb")]);
        ResultFolder::claim(&dir, &[], false).unwrap().commit(&first).unwrap();
        assert_eq!(names(&dir), ["object.obj", "result.glb", "result.json"]);
        std::fs::write(dir.join("render_metrics_image.png"), b"a render").unwrap();
        let second = result("depth", &[("result.glb", b"glb 2")]);
        ResultFolder::claim(&dir, &[], false).unwrap().commit(&second).unwrap();
        assert_eq!(names(&dir), ["render_metrics_image.png", "result.glb", "result.json"]);
        assert_eq!(std::fs::read(dir.join("result.glb")).unwrap(), b"glb 2");
        assert_eq!(names(&root), ["out"], "no lock, partial or aside folder is left");
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_file_grasphoi_did_not_write_is_replaced_only_with_force() {
        let root = temp("foreign");
        let dir = root.join("out");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("object.obj"), b"mine").unwrap();
        let e = ResultFolder::claim(&dir, &[], false).unwrap_err();
        assert!(matches!(&e, ResultsError::NotOurs { names, .. } if names == &["object.obj"]), "{e}");
        assert_eq!(std::fs::read(dir.join("object.obj")).unwrap(), b"mine");
        // A result whose listed file was edited since: that file is the user's now.
        std::fs::remove_file(dir.join("object.obj")).unwrap();
        ResultFolder::claim(&dir, &[], false).unwrap().commit(&result("m", &[("object.obj", b"v")])).unwrap();
        std::fs::write(dir.join("object.obj"), b"edited").unwrap();
        assert!(matches!(ResultFolder::claim(&dir, &[], false), Err(ResultsError::NotOurs { .. })));
        let notes = ResultFolder::claim(&dir, &[], true).unwrap().commit(&result("m", &[])).unwrap();
        assert!(notes.iter().any(|n| n.contains("--force") && n.contains("object.obj")), "{notes:?}");
        assert_eq!(names(&dir), ["result.json"]);
        // Sub-folders mean this is not a result folder, force or not.
        std::fs::create_dir_all(dir.join("photos")).unwrap();
        assert!(matches!(ResultFolder::claim(&dir, &[], true), Err(ResultsError::NotAFolder { .. })));
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_result_from_before_the_files_section_is_replaced_too() {
        let root = temp("legacy");
        let dir = root.join("out");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(RESULT_FILE), r#"{ "generator": "grasphoi", "stages": [] }"#).unwrap();
        std::fs::write(dir.join("object.obj"), b"v 0 0 0\n").unwrap();
        std::fs::write(dir.join("notes.txt"), b"mine").unwrap();
        ResultFolder::claim(&dir, &[], false).unwrap().commit(&result("depth", &[])).unwrap();
        assert_eq!(names(&dir), ["notes.txt", "result.json"]);
        // A result.json another tool wrote is not grasphoi's, and neither is anything beside it.
        std::fs::write(dir.join(RESULT_FILE), r#"{ "mine": true }"#).unwrap();
        let e = ResultFolder::claim(&dir, &[], false).unwrap_err();
        assert!(matches!(&e, ResultsError::NotOurs { names, .. } if names == &[RESULT_FILE]), "{e}");
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn the_bundle_files_are_never_in_the_result_folder() {
        let root = temp("bundle");
        std::fs::write(root.join("scene.json"), b"{}").unwrap();
        std::fs::create_dir_all(root.join("gt")).unwrap();
        std::fs::write(root.join("gt/object_model.obj"), b"v").unwrap();
        let files = [root.join("scene.json"), root.join("gt/object_model.obj")];
        for out in [root.clone(), root.join("gt"), root.join("gt/../gt")] {
            let e = ResultFolder::claim(&out, &files, true).unwrap_err();
            assert!(matches!(e, ResultsError::HoldsBundleFile { .. }), "{out:?}: {e}");
        }
        assert!(ResultFolder::claim(&root.join("results"), &files, false).is_ok());
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_live_lock_refuses_and_a_dead_ones_is_taken_over_after_recovery() {
        let root = temp("lock");
        let dir = root.join("out");
        let held = ResultFolder::claim(&dir, &[], false).unwrap();
        assert!(matches!(ResultFolder::claim(&dir, &[], false), Err(ResultsError::Busy { .. })));
        drop(held);
        ResultFolder::claim(&dir, &[], false)
            .unwrap()
            .commit(&result("a", &[("object.obj", b"old")]))
            .unwrap();
        // A process that died between moving the old result aside and putting the new one in.
        let dead = 0x7fff_fff0_u32;
        std::fs::write(root.join(".out.lock"), format!("pid {dead}\n")).unwrap();
        std::fs::rename(&dir, root.join(format!(".out.old-{dead}"))).unwrap();
        std::fs::create_dir_all(root.join(format!(".out.partial-{dead}"))).unwrap();
        let claim = ResultFolder::claim(&dir, &[], false).unwrap();
        assert!(claim.notes().iter().any(|n| n.contains("took over")), "{:?}", claim.notes());
        assert_eq!(std::fs::read(dir.join("object.obj")).unwrap(), b"old", "the old result is back");
        drop(claim);
        assert_eq!(names(&root), ["out"]);
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn lock_owners_round_trip_and_this_process_runs() {
        let me = LockOwner::current();
        assert_eq!(LockOwner::parse(&me.text()), Some(me));
        assert!(me.is_running());
        assert_eq!(LockOwner::parse("garbage"), None);
        if cfg!(target_os = "linux") {
            assert!(!LockOwner { pid: 0x7fff_fff0, start: None }.is_running());
            assert!(!LockOwner { pid: me.pid, start: me.start.map(|s| s + 1) }.is_running(), "a reused id");
        }
    }

    #[test]
    fn file_records_are_size_and_sha256() {
        let r = FileRecord::of(b"abc");
        assert_eq!(r.bytes, 3);
        assert_eq!(r.sha256, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
