//! The results table of `grasphoi table`, `grasphoi batch` (`table.csv`, `table.json`) and the
//! editor's failure browser: one row per result folder, read from its `result.json`.
//!
//! A row is flat: the bundle, its status (`ok` or `failed`) and error, every metric of the
//! `metrics` stage before and after refinement as `<metric>_before` / `<metric>_after`
//! (`cpp_percent_after`, `pd_mean_mm_after`, `iv_cm3_after`, `pa_mpjpe_mm_after`, …), the
//! metrics that exist once (`body_mpjpe_mm`, `visible_iou`, the object's shape scores), a few
//! decisions of the stages (γ, s_sph, N, …), the warnings, the fallbacks taken, the ground-truth
//! errors (`gt_<name>` for each entry of `ground_truth_errors`) and the stage times
//! (`time_<stage>_s`). [`COLUMNS`] fixes the order; docs/results-table.md describes each name.
//!
//! Per-hand numbers are reduced over the scored hands the way the `metrics` stage reduces its own
//! headline numbers (`iv_cm3`, `pd_mean_mm`, `cpp_percent` are its means): means, except
//! `pd_max_mm` (the maximum) and `contact_hands` (a count). A metric a result does not have (no
//! ground truth, a run stopped before `metrics`) is missing: empty in CSV, `null` in JSON, `–`
//! in Markdown, and left out of the summary rows.
//!
//! The summary rows are the mean and the median of each numeric column over the `ok` rows. The
//! paper-style summary ([`paper_table`]) follows the layout of the paper's Table 1: Human (body
//! MPJPE), Object (sCD and sF-score normalised, sF-score raw), H+O and Hands / contact (hand
//! PA-MPJPE, IV, PD, CPP), the hand columns as before → after. The H+O score (the F-score of body
//! and object together) is not computed by the `metrics` stage and is shown as `–`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::io::results::{GENERATOR, RESULT_FILE};
use crate::pipeline::StageId;

/// The columns of a row, in order (the `gt_*` columns of a result's ground-truth errors follow
/// `fallbacks`, then the stage times).
pub const COLUMNS: &[&str] = &[
    "bundle",
    "object",
    "status",
    "error",
    "to",
    "cpp_percent_before",
    "cpp_percent_after",
    "pd_mean_mm_before",
    "pd_mean_mm_after",
    "pd_max_mm_before",
    "pd_max_mm_after",
    "iv_cm3_before",
    "iv_cm3_after",
    "iv_obman_cm3_before",
    "iv_obman_cm3_after",
    "pa_mpjpe_mm_before",
    "pa_mpjpe_mm_after",
    "coverage_before",
    "coverage_after",
    "contact_hands_before",
    "contact_hands_after",
    "scored_hands",
    "body_mpjpe_mm",
    "visible_iou",
    "object_scd_raw_cm",
    "object_sf_raw",
    "object_scd_norm",
    "object_sf_norm",
    "depth_gamma",
    "scale_s_sph",
    "pose_source",
    "silhouette_iou",
    "seat_n",
    "refine_object_scale",
    "warnings",
    "warning_text",
    "fallbacks",
];

/// Columns where a larger value is better (for [`sort_worst_first`]); every other numeric column
/// is better smaller.
const HIGHER_IS_BETTER: &[&str] = &[
    "cpp_percent_before",
    "cpp_percent_after",
    "coverage_before",
    "coverage_after",
    "contact_hands_before",
    "contact_hands_after",
    "visible_iou",
    "object_sf_raw",
    "object_sf_norm",
    "silhouette_iou",
];

/// The folder a row was read from, kept beside it (not a column).
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The result folder.
    pub folder: PathBuf,
    /// `(column, value)` in column order; a missing value is absent or `null`.
    pub cells: Vec<(String, Value)>,
}

impl Row {
    /// The value of `column` (`Value::Null` when missing).
    pub fn get(&self, column: &str) -> &Value {
        self.cells.iter().find(|(c, _)| c == column).map_or(&Value::Null, |(_, v)| v)
    }

    /// The number in `column`, if it holds one.
    pub fn number(&self, column: &str) -> Option<f64> {
        self.get(column).as_f64()
    }

    pub fn text(&self, column: &str) -> &str {
        self.get(column).as_str().unwrap_or("")
    }

    pub fn failed(&self) -> bool {
        self.text("status") == "failed"
    }

    /// The row as one JSON object (column order kept by the writer, not by the map).
    pub fn to_json(&self) -> serde_json::Map<String, Value> {
        self.cells.iter().map(|(c, v)| (c.clone(), v.clone())).collect()
    }
}

/// Why a table cannot be read or made.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("cannot read {path}: {source}")]
    Io {
        #[source]
        source: std::io::Error,
        path: PathBuf,
    },
    #[error("{path} is not a grasphoi result: {problem}")]
    NotAResult { problem: String, path: PathBuf },
    #[error("{path} holds no result folder (no {RESULT_FILE} in it or in its sub-folders)")]
    Empty { path: PathBuf },
    #[error("unknown column {name:?}: one of {}", known.join(", "))]
    UnknownColumn { name: String, known: Vec<String> },
    #[error("cannot read the filter {text:?}: {problem}")]
    Filter { text: String, problem: String },
}

/// The result folders under `dir`: `dir` itself when it holds a `result.json`, else each
/// sub-folder that holds one (a batch's output), by name.
pub fn result_folders(dir: &Path) -> Result<Vec<PathBuf>, TableError> {
    if dir.join(RESULT_FILE).is_file() {
        return Ok(vec![dir.to_owned()]);
    }
    let io = |source| TableError::Io { source, path: dir.to_owned() };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name();
        // `.NAME.partial-PID` and `.NAME.old-PID` are a result folder's own leftovers.
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let path = entry.path();
        if path.is_dir() && path.join(RESULT_FILE).is_file() {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

/// Reads a result folder's `result.json`: it must be a JSON object written by grasphoi.
pub fn read_result(folder: &Path) -> Result<Value, TableError> {
    let path = folder.join(RESULT_FILE);
    let text = crate::input::read_json_text(&path, 64 << 20)
        .map_err(|e| TableError::NotAResult { problem: e.to_string(), path: path.clone() })?;
    let value: Value = serde_json::from_str(&text)
        .map_err(|e| TableError::NotAResult { problem: e.to_string(), path: path.clone() })?;
    if value.get("generator").and_then(Value::as_str) != Some(GENERATOR) {
        return Err(TableError::NotAResult { problem: format!("no \"generator\": \"{GENERATOR}\""), path });
    }
    Ok(value)
}

/// Every row of the result folders under `dirs` (see [`result_folders`]), in the order of the
/// folders; shards written into several folders merge into one list.
pub fn read_rows(dirs: &[PathBuf]) -> Result<Vec<Row>, TableError> {
    let mut rows = Vec::new();
    for dir in dirs {
        let folders = result_folders(dir)?;
        if folders.is_empty() {
            return Err(TableError::Empty { path: dir.clone() });
        }
        for folder in folders {
            rows.push(row_of(&folder, &read_result(&folder)?));
        }
    }
    Ok(rows)
}

/// A `result.json` of a failed bundle (`grasphoi batch`): no stages, its error, the bundle as
/// given.
pub fn failed_result(bundle: &str, to: StageId, error: &str) -> Value {
    serde_json::json!({
        "generator": GENERATOR,
        "version": env!("CARGO_PKG_VERSION"),
        "bundle": bundle,
        "status": "failed",
        "error": error,
        "to": to,
        "stages": [],
        "files": {},
    })
}

/// The row of one `result.json` (`folder`: where it was read).
pub fn row_of(folder: &Path, result: &Value) -> Row {
    let mut cells: Vec<(String, Value)> = Vec::new();
    let mut put = |name: &str, v: Value| cells.push((name.to_owned(), v));
    let status = result.get("status").and_then(Value::as_str).unwrap_or("ok");
    put("bundle", result.get("bundle").cloned().unwrap_or(Value::Null));
    put("object", result.get("object").cloned().unwrap_or(Value::Null));
    put("status", Value::from(status));
    put("error", result.get("error").cloned().unwrap_or(Value::Null));
    put("to", result.get("to").cloned().unwrap_or(Value::Null));
    let stages: Vec<&Value> =
        result.get("stages").and_then(Value::as_array).map_or(Vec::new(), |a| a.iter().collect());
    let stage =
        |name: &str| stages.iter().find(|s| s.get("stage").and_then(Value::as_str) == Some(name)).copied();
    let output = |name: &str| stage(name).and_then(|s| s.get("output"));
    let metrics = output("metrics");
    for state in ["before", "after"] {
        let score = metrics.and_then(|m| m.get(state));
        let hands: Vec<&Value> = score
            .and_then(|s| s.get("hands"))
            .and_then(Value::as_array)
            .map_or(Vec::new(), |a| a.iter().collect());
        let numbers = |key: &str| -> Vec<f64> { hands.iter().filter_map(|h| h.get(key)?.as_f64()).collect() };
        let mean = |xs: Vec<f64>| -> Value {
            if xs.is_empty() { Value::Null } else { Value::from(xs.iter().sum::<f64>() / xs.len() as f64) }
        };
        let headline = |key: &str| score.and_then(|s| s.get(key)).cloned().unwrap_or(Value::Null);
        cells.push((format!("cpp_percent_{state}"), headline("cpp_percent")));
        cells.push((format!("pd_mean_mm_{state}"), headline("pd_mean_mm")));
        let pd_max = numbers("pd_max_mm").into_iter().reduce(f64::max).map_or(Value::Null, Value::from);
        cells.push((format!("pd_max_mm_{state}"), pd_max));
        cells.push((format!("iv_cm3_{state}"), headline("iv_cm3")));
        cells.push((format!("iv_obman_cm3_{state}"), mean(numbers("iv_obman_cm3"))));
        cells.push((format!("pa_mpjpe_mm_{state}"), mean(numbers("pa_mpjpe_mm"))));
        cells.push((format!("coverage_{state}"), mean(numbers("coverage"))));
        let contact =
            hands.iter().filter(|h| h.get("contact").and_then(Value::as_bool) == Some(true)).count();
        cells.push((
            format!("contact_hands_{state}"),
            if score.is_some() { Value::from(contact) } else { Value::Null },
        ));
    }
    // Column order: the before/after pairs side by side.
    let pair_start = cells.len() - 16;
    let (before, after): (Vec<_>, Vec<_>) = cells.drain(pair_start..).enumerate().partition(|(i, _)| *i < 8);
    for ((_, b), (_, a)) in before.into_iter().zip(after) {
        cells.push(b);
        cells.push(a);
    }
    let mut put =
        |name: &str, v: Option<&Value>| cells.push((name.to_owned(), v.cloned().unwrap_or(Value::Null)));
    let scored = metrics
        .and_then(|m| m.get("scored_hands"))
        .and_then(Value::as_array)
        .map(|a| Value::from(a.iter().filter_map(Value::as_str).collect::<Vec<_>>().join("+")));
    put("scored_hands", scored.as_ref());
    put("body_mpjpe_mm", metrics.and_then(|m| m.get("body_mpjpe_mm")));
    put("visible_iou", metrics.and_then(|m| m.get("visible_iou")));
    let object = metrics.and_then(|m| m.get("object"));
    for key in ["scd_raw_cm", "sf_raw", "scd_norm", "sf_norm"] {
        put(&format!("object_{key}"), object.and_then(|o| o.get(key)));
    }
    put("depth_gamma", output("depth").and_then(|o| o.get("gamma")));
    put("scale_s_sph", output("scale").and_then(|o| o.get("s_sph")));
    put("pose_source", output("pose").and_then(|o| o.get("source")));
    put("silhouette_iou", output("silhouette").and_then(|o| o.get("iou")));
    put("seat_n", output("seat").and_then(|o| o.get("n")));
    put("refine_object_scale", output("refine").and_then(|o| o.get("object_scale")));
    let mut warnings = Vec::new();
    for s in &stages {
        let name = s.get("stage").and_then(Value::as_str).unwrap_or("?");
        for w in s.get("warnings").and_then(Value::as_array).into_iter().flatten() {
            warnings.push(format!("{name}: {}", w.as_str().unwrap_or("")));
        }
    }
    let ok = status == "ok";
    put("warnings", ok.then(|| Value::from(warnings.len())).as_ref());
    put("warning_text", ok.then(|| Value::from(warnings.join("; "))).as_ref());
    put("fallbacks", ok.then(|| Value::from(fallbacks(&output).join(";"))).as_ref());
    let truth = result.get("ground_truth_errors").and_then(Value::as_object);
    for (key, v) in truth.into_iter().flatten() {
        put(&format!("gt_{key}"), Some(v));
    }
    let mut total = None::<f64>;
    for id in StageId::ALL {
        let seconds = stage(id.name()).and_then(|s| s.get("seconds"));
        if let Some(t) = seconds.and_then(Value::as_f64) {
            *total.get_or_insert(0.0) += t;
        }
        put(&format!("time_{}_s", id.name()), seconds);
    }
    put("time_total_s", total.map(Value::from).as_ref());
    Row { folder: folder.to_owned(), cells }
}

/// The fallbacks a result took, as `stage:what`: no inpainted cutout (`amodal:s_vis`), the scale
/// from the mask extent (`scale:mask_extent`), a pose not from the bundle (`pose:registration`,
/// `pose:mask_centred`), a placement below the reliable IoU (`silhouette:unreliable`), seating on
/// the nearest surface for lack of pairs (`seat:nearest_surface`).
fn fallbacks<'a>(output: &dyn Fn(&str) -> Option<&'a Value>) -> Vec<String> {
    let mut out = Vec::new();
    let field = |stage: &str, key: &str| output(stage).and_then(|o| o.get(key));
    if field("amodal", "from_cutout").and_then(Value::as_bool) == Some(false) {
        out.push("amodal:s_vis".to_owned());
    }
    if field("scale", "fallback").and_then(Value::as_bool) == Some(true) {
        out.push("scale:mask_extent".to_owned());
    }
    if let Some(source) = field("pose", "source").and_then(Value::as_str)
        && source != "bundle"
    {
        out.push(format!("pose:{source}"));
    }
    if field("silhouette", "reliable").and_then(Value::as_bool) == Some(false) {
        out.push("silhouette:unreliable".to_owned());
    }
    if field("seat", "nearest_surface").and_then(Value::as_bool) == Some(true) {
        out.push("seat:nearest_surface".to_owned());
    }
    out
}

/// Every column of `rows`, in [`COLUMNS`] order, then the `gt_*` and time columns as met.
pub fn columns(rows: &[Row]) -> Vec<String> {
    let mut out: Vec<String> = COLUMNS.iter().map(|c| (*c).to_owned()).collect();
    for row in rows {
        for (c, _) in &row.cells {
            if !out.contains(c) {
                out.push(c.clone());
            }
        }
    }
    if rows.is_empty() {
        out.extend(StageId::ALL.iter().map(|s| format!("time_{}_s", s.name())));
        out.push("time_total_s".to_owned());
    }
    out
}

/// Whether a larger value of `column` is better.
pub fn higher_is_better(column: &str) -> bool {
    HIGHER_IS_BETTER.contains(&column)
}

/// Orders `rows` worst first by `column`: failed rows first, then the column's worst values
/// ([`higher_is_better`] decides which end), rows without a value last; ties by bundle. A text
/// column sorts alphabetically.
pub fn sort_worst_first(rows: &mut [Row], column: &str) -> Result<(), TableError> {
    let known = columns(rows);
    if !known.iter().any(|c| c == column) {
        return Err(TableError::UnknownColumn { name: column.to_owned(), known });
    }
    let higher = higher_is_better(column);
    rows.sort_by(|a, b| {
        let key = |r: &Row| match r.get(column) {
            Value::Number(n) => {
                let x = n.as_f64().unwrap_or(0.0);
                (0, if higher { x } else { -x }, String::new())
            }
            Value::Null => (2, 0.0, String::new()),
            other => (1, 0.0, other.as_str().map_or_else(|| other.to_string(), str::to_owned)),
        };
        let (ka, kb) = (key(a), key(b));
        b.failed()
            .cmp(&a.failed())
            .then(ka.0.cmp(&kb.0))
            .then(ka.1.total_cmp(&kb.1))
            .then(ka.2.cmp(&kb.2))
            .then_with(|| a.text("bundle").cmp(b.text("bundle")))
    });
    Ok(())
}

/// Sorts by bundle path (the default order).
pub fn sort_by_bundle(rows: &mut [Row]) {
    rows.sort_by(|a, b| a.text("bundle").cmp(b.text("bundle")).then_with(|| a.folder.cmp(&b.folder)));
}

/// The mean and median of each numeric column over the rows that succeeded.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Summary {
    pub count: usize,
    pub failed: usize,
    pub mean: BTreeMap<String, f64>,
    pub median: BTreeMap<String, f64>,
}

pub fn summary(rows: &[Row]) -> Summary {
    let mut values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for row in rows.iter().filter(|r| !r.failed()) {
        for (c, v) in &row.cells {
            if let Some(x) = v.as_f64() {
                values.entry(c.clone()).or_default().push(x);
            }
        }
    }
    let mut s = Summary {
        count: rows.len(),
        failed: rows.iter().filter(|r| r.failed()).count(),
        ..Summary::default()
    };
    for (c, mut xs) in values {
        xs.sort_by(f64::total_cmp);
        let n = xs.len();
        let median = if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) };
        s.mean.insert(c.clone(), xs.iter().sum::<f64>() / n as f64);
        s.median.insert(c, median);
    }
    s
}

/// The table as CSV (RFC 4180 quoting), a header line then one line per row.
pub fn to_csv(rows: &[Row]) -> String {
    let cols = columns(rows);
    let quote = |s: &str| {
        if s.contains([',', '"', '\n', '\r']) {
            format!("\"{}\"", s.replace('"', "\"\""))
        } else {
            s.to_owned()
        }
    };
    let mut out = cols.iter().map(|c| quote(c)).collect::<Vec<_>>().join(",") + "\n";
    for row in rows {
        let line: Vec<String> = cols.iter().map(|c| quote(&plain(row.get(c)))).collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

/// The table as a JSON list, one object per row with every column (missing values `null`).
pub fn to_json(rows: &[Row]) -> String {
    let cols = columns(rows);
    let list: Vec<Value> = rows
        .iter()
        .map(|r| {
            let mut m = serde_json::Map::new();
            for c in &cols {
                m.insert(c.clone(), r.get(c).clone());
            }
            Value::Object(m)
        })
        .collect();
    serde_json::to_string_pretty(&list).unwrap_or_default() + "\n"
}

/// A cell as plain text: numbers in full, missing values empty.
fn plain(v: &Value) -> String {
    match v {
        Value::Null => String::new(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A number for a human: 3 significant-ish decimals.
pub fn short(x: f64) -> String {
    if x == 0.0 {
        "0".to_owned()
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else if x.abs() >= 1.0 {
        format!("{x:.2}")
    } else {
        format!("{x:.3}")
    }
}

/// The compact columns of the Markdown listing and the browser: `(header, before, after)`; an
/// `after` of `None` is a metric that exists once.
pub const SHOWN: &[(&str, &str, Option<&str>)] = &[
    ("CPP %", "cpp_percent_before", Some("cpp_percent_after")),
    ("PD mm", "pd_mean_mm_before", Some("pd_mean_mm_after")),
    ("IV cm³", "iv_cm3_before", Some("iv_cm3_after")),
    ("PA-MPJPE mm", "pa_mpjpe_mm_before", Some("pa_mpjpe_mm_after")),
    ("MPJPE mm", "body_mpjpe_mm", None),
    ("sF raw", "object_sf_raw", None),
    ("2D IoU", "visible_iou", None),
    ("warnings", "warnings", None),
];

/// A before → after cell (or one value), `–` for a missing value.
pub fn shown_cell(row: &Row, before: &str, after: Option<&str>) -> String {
    // A count (warnings, hands) stays a whole number.
    let one = |c: &str| match row.get(c) {
        Value::Number(n) if n.is_u64() => n.to_string(),
        v => v.as_f64().map_or_else(|| "–".to_owned(), short),
    };
    match after {
        None => one(before),
        Some(a) => format!("{} → {}", one(before), one(a)),
    }
}

/// The table as Markdown: one line per row with the [`SHOWN`] columns, the mean and median
/// rows, then the paper-style summary ([`paper_table`]).
pub fn to_markdown(rows: &[Row], group_by_object: bool) -> String {
    let mut out = String::from("| bundle | status |");
    for (h, ..) in SHOWN {
        out.push_str(&format!(" {h} |"));
    }
    out.push_str("\n| --- | --- |");
    out.push_str(&" --- |".repeat(SHOWN.len()));
    out.push('\n');
    for row in rows {
        let status = if row.failed() { format!("failed: {}", row.text("error")) } else { "ok".to_owned() };
        out.push_str(&format!("| {} | {} |", row.text("bundle"), status.replace('|', "\\|")));
        for (_, b, a) in SHOWN {
            out.push_str(&format!(" {} |", shown_cell(row, b, *a)));
        }
        out.push('\n');
    }
    let s = summary(rows);
    for (name, stats) in [("mean", &s.mean), ("median", &s.median)] {
        out.push_str(&format!("| **{name}** | {} ok |", s.count - s.failed));
        for (_, b, a) in SHOWN {
            let one = |c: &str| stats.get(c).map_or_else(|| "–".to_owned(), |x| short(*x));
            match a {
                None => out.push_str(&format!(" {} |", one(b))),
                Some(a) => out.push_str(&format!(" {} → {} |", one(b), one(a))),
            }
        }
        out.push('\n');
    }
    out.push('\n');
    out.push_str(&paper_table(rows, group_by_object));
    out
}

/// The paper's Table 1 layout over `rows` (means over the `ok` rows): one line for all of them,
/// or one per object and one for all with `group_by_object`.
pub fn paper_table(rows: &[Row], group_by_object: bool) -> String {
    let mut out = String::from(
        "| | n | Human MPJPE ↓ | Object sCD ↓ | Object sF norm ↑ | Object sF raw ↑ | H+O sF ↑ | \
         Hand PA-MPJPE ↓ | IV cm³ | PD mm | CPP % ↑ |\n\
         | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let mut groups: Vec<(String, Vec<Row>)> = Vec::new();
    if group_by_object {
        let mut by: BTreeMap<String, Vec<Row>> = BTreeMap::new();
        for r in rows {
            let name = if r.text("object").is_empty() { "(unnamed)" } else { r.text("object") };
            by.entry(name.to_owned()).or_default().push(r.clone());
        }
        groups.extend(by);
    }
    groups.push(("all".to_owned(), rows.to_vec()));
    for (name, group) in groups {
        let s = summary(&group);
        let one = |c: &str| s.mean.get(c).map_or_else(|| "–".to_owned(), |x| short(*x));
        let two = |c: &str| format!("{} → {}", one(&format!("{c}_before")), one(&format!("{c}_after")));
        let failed = if s.failed > 0 { format!(" ({} failed)", s.failed) } else { String::new() };
        out.push_str(&format!(
            "| {name} | {}{failed} | {} | {} | {} | {} | – | {} | {} | {} | {} |\n",
            s.count - s.failed,
            one("body_mpjpe_mm"),
            one("object_scd_norm"),
            one("object_sf_norm"),
            one("object_sf_raw"),
            two("pa_mpjpe_mm"),
            two("iv_cm3"),
            two("pd_mean_mm"),
            two("cpp_percent"),
        ));
    }
    out
}

/// A row filter of the browser (and `grasphoi table --filter`): `COLUMN OP NUMBER` with OP one
/// of `< <= > >= = !=` (COLUMN a column name or a short name: `CPP`, `PD`, `IV`, `PA-MPJPE`,
/// `MPJPE`, `IoU`, meaning their `_after` or single value), `any warning`, `any fallback`,
/// `failed`, `ok`; several joined by `and`. The empty filter keeps every row.
#[derive(Clone, Debug, PartialEq)]
pub enum Filter {
    All,
    Compare { column: String, op: Op, value: f64 },
    AnyWarning,
    AnyFallback,
    Failed,
    Ok,
    And(Vec<Filter>),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
}

/// The column a short name in a filter means.
fn column_alias(name: &str) -> String {
    match name.to_ascii_lowercase().as_str() {
        "cpp" => "cpp_percent_after".into(),
        "pd" => "pd_mean_mm_after".into(),
        "iv" => "iv_cm3_after".into(),
        "pa-mpjpe" | "pa_mpjpe" => "pa_mpjpe_mm_after".into(),
        "mpjpe" => "body_mpjpe_mm".into(),
        "iou" => "visible_iou".into(),
        _ => name.to_owned(),
    }
}

impl Filter {
    pub fn parse(text: &str) -> Result<Self, TableError> {
        let err = |problem: String| TableError::Filter { text: text.to_owned(), problem };
        let parts: Vec<&str> = text.split(" and ").map(str::trim).filter(|p| !p.is_empty()).collect();
        let mut out = Vec::new();
        for part in &parts {
            let lower = part.to_ascii_lowercase();
            let f = match lower.as_str() {
                "any warning" | "warning" | "warnings" => Self::AnyWarning,
                "any fallback" | "fallback" | "fallbacks" => Self::AnyFallback,
                "failed" => Self::Failed,
                "ok" => Self::Ok,
                _ => {
                    let ops = [
                        ("<=", Op::Le),
                        (">=", Op::Ge),
                        ("!=", Op::Ne),
                        ("<", Op::Lt),
                        (">", Op::Gt),
                        ("=", Op::Eq),
                    ];
                    let Some((at, sym, op)) = ops
                        .iter()
                        .filter_map(|(s, op)| part.find(s).map(|i| (i, *s, *op)))
                        .min_by_key(|(i, ..)| *i)
                    else {
                        return Err(err(format!(
                            "{part:?} is none of COLUMN < NUMBER (or <=, >, >=, =, !=), any warning, any fallback, failed, ok"
                        )));
                    };
                    let column = column_alias(part[..at].trim());
                    let number = part[at + sym.len()..].trim();
                    let value: f64 =
                        number.parse().map_err(|_| err(format!("{number:?} is not a number")))?;
                    if column.is_empty() {
                        return Err(err(format!("{part:?} names no column")));
                    }
                    Self::Compare { column, op, value }
                }
            };
            out.push(f);
        }
        Ok(match out.len() {
            0 => Self::All,
            1 => out.remove(0),
            _ => Self::And(out),
        })
    }

    /// The columns the filter reads that none of `rows` has (a typo), for a message.
    pub fn unknown_columns(&self, known: &[String]) -> Vec<String> {
        match self {
            Self::Compare { column, .. } if !known.contains(column) => vec![column.clone()],
            Self::And(fs) => fs.iter().flat_map(|f| f.unknown_columns(known)).collect(),
            _ => Vec::new(),
        }
    }

    pub fn keeps(&self, row: &Row) -> bool {
        match self {
            Self::All => true,
            Self::AnyWarning => row.number("warnings").is_some_and(|n| n > 0.0),
            Self::AnyFallback => !row.text("fallbacks").is_empty(),
            Self::Failed => row.failed(),
            Self::Ok => !row.failed(),
            Self::Compare { column, op, value } => row.number(column).is_some_and(|x| match op {
                Op::Lt => x < *value,
                Op::Le => x <= *value,
                Op::Gt => x > *value,
                Op::Ge => x >= *value,
                Op::Eq => x == *value,
                Op::Ne => x != *value,
            }),
            Self::And(fs) => fs.iter().all(|f| f.keeps(row)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(cpp_after: f64, pd_after: f64, warnings: &[&str]) -> Value {
        serde_json::json!({
            "generator": "grasphoi",
            "bundle": format!("b{cpp_after}"),
            "object": "can",
            "stages": [
                {"stage": "amodal", "seconds": 0.5, "warnings": [], "output": {"from_cutout": false}},
                {"stage": "refine", "seconds": 1.0, "warnings": warnings, "output": {"object_scale": 1.01}},
                {"stage": "metrics", "seconds": 0.25, "warnings": [], "output": {
                    "scored_hands": ["right", "left"],
                    "before": {"cpp_percent": 50.0, "pd_mean_mm": 3.0, "iv_cm3": 2.0, "hands": [
                        {"pd_max_mm": 4.0, "iv_obman_cm3": 1.0, "pa_mpjpe_mm": 10.0, "contact": true},
                        {"pd_max_mm": 6.0, "iv_obman_cm3": 3.0, "pa_mpjpe_mm": 20.0, "contact": false}]},
                    "after": {"cpp_percent": cpp_after, "pd_mean_mm": pd_after, "iv_cm3": 1.0, "hands": [
                        {"pd_max_mm": 1.0, "iv_obman_cm3": 0.5, "pa_mpjpe_mm": 8.0, "contact": true}]},
                    "visible_iou": 0.9, "body_mpjpe_mm": null, "object": null}}
            ],
            "ground_truth_errors": {"object_centre_error_m": 0.01},
        })
    }

    #[test]
    fn a_row_reduces_hands_like_the_metrics_stage_and_names_before_and_after() {
        let row = row_of(Path::new("r"), &result(90.0, 1.5, &["w1", "w2"]));
        assert_eq!(row.text("status"), "ok");
        assert_eq!(row.number("cpp_percent_before"), Some(50.0));
        assert_eq!(row.number("cpp_percent_after"), Some(90.0));
        assert_eq!(row.number("pd_max_mm_before"), Some(6.0), "the maximum over hands");
        assert_eq!(row.number("iv_obman_cm3_before"), Some(2.0), "the mean over hands");
        assert_eq!(row.number("pa_mpjpe_mm_before"), Some(15.0));
        assert_eq!(row.number("contact_hands_before"), Some(1.0));
        assert_eq!(row.text("scored_hands"), "right+left");
        assert_eq!(row.get("body_mpjpe_mm"), &Value::Null);
        assert_eq!(row.number("warnings"), Some(2.0));
        assert_eq!(row.text("warning_text"), "refine: w1; refine: w2");
        assert_eq!(row.text("fallbacks"), "amodal:s_vis");
        assert_eq!(row.number("gt_object_centre_error_m"), Some(0.01));
        assert_eq!(row.number("time_total_s"), Some(1.75));
        assert_eq!(row.get("time_depth_s"), &Value::Null);
        // The before/after pairs sit side by side, in COLUMNS order.
        let cols = columns(std::slice::from_ref(&row));
        let names: Vec<&str> = row.cells.iter().map(|(c, _)| c.as_str()).collect();
        assert_eq!(&names[..COLUMNS.len()], &cols[..COLUMNS.len()]);
    }

    #[test]
    fn failed_rows_sort_first_and_worst_follows_the_metric_direction() {
        let mut rows = vec![
            row_of(Path::new("a"), &result(90.0, 0.5, &[])),
            row_of(Path::new("b"), &result(60.0, 2.5, &[])),
            row_of(Path::new("c"), &failed_result("bad", StageId::Metrics, "no scene.json")),
            row_of(Path::new("d"), &result(75.0, 1.0, &[])),
        ];
        sort_worst_first(&mut rows, "cpp_percent_after").unwrap();
        let order: Vec<&str> = rows.iter().map(|r| r.text("bundle")).collect();
        assert_eq!(order, ["bad", "b60", "b75", "b90"], "CPP: lower is worse");
        sort_worst_first(&mut rows, "pd_mean_mm_after").unwrap();
        let order: Vec<&str> = rows.iter().map(|r| r.text("bundle")).collect();
        assert_eq!(order, ["bad", "b60", "b75", "b90"], "PD: higher is worse");
        assert!(matches!(sort_worst_first(&mut rows, "cpp"), Err(TableError::UnknownColumn { .. })));
    }

    #[test]
    fn summary_is_the_mean_and_median_of_the_ok_rows() {
        let rows = vec![
            row_of(Path::new("a"), &result(90.0, 0.5, &[])),
            row_of(Path::new("b"), &result(60.0, 2.5, &[])),
            row_of(Path::new("d"), &result(75.0, 1.0, &[])),
            row_of(Path::new("c"), &failed_result("bad", StageId::Metrics, "x")),
        ];
        let s = summary(&rows);
        assert_eq!((s.count, s.failed), (4, 1));
        assert_eq!(s.mean["cpp_percent_after"], 75.0);
        assert_eq!(s.median["pd_mean_mm_after"], 1.0);
        let md = to_markdown(&rows, true);
        assert!(md.contains("| can | 3 |"), "{md}");
        assert!(md.contains("50.00 → 75.00"), "the paper row's CPP before → after: {md}");
    }

    #[test]
    fn csv_quotes_and_json_keeps_every_column() {
        let rows = vec![row_of(Path::new("c"), &failed_result("b,1", StageId::Seat, "say \"no\""))];
        let csv = to_csv(&rows);
        let line = csv.lines().nth(1).unwrap();
        assert!(line.starts_with("\"b,1\",,failed,\"say \"\"no\"\"\",seat,"), "{line}");
        let v: Value = serde_json::from_str(&to_json(&rows)).unwrap();
        assert_eq!(v[0]["status"], "failed");
        assert_eq!(v[0]["cpp_percent_after"], Value::Null);
        assert_eq!(v[0].as_object().unwrap().len(), columns(&rows).len());
    }

    #[test]
    fn filters_read_the_documented_forms() {
        let good = row_of(Path::new("a"), &result(90.0, 0.5, &[]));
        let warned = row_of(Path::new("b"), &result(60.0, 2.5, &["w"]));
        let cpp = Filter::parse("CPP < 80").unwrap();
        assert_eq!(cpp, Filter::Compare { column: "cpp_percent_after".into(), op: Op::Lt, value: 80.0 });
        assert!(!cpp.keeps(&good) && cpp.keeps(&warned));
        let any = Filter::parse("any warning").unwrap();
        assert!(!any.keeps(&good) && any.keeps(&warned));
        let both = Filter::parse("pd_mean_mm_after >= 0.5 and ok").unwrap();
        assert!(both.keeps(&good) && both.keeps(&warned));
        assert!(Filter::parse("").unwrap().keeps(&good));
        assert!(Filter::parse("CPP << x").is_err());
        assert!(Filter::parse("CPP").is_err());
        assert_eq!(Filter::parse("cpx < 3").unwrap().unknown_columns(&columns(&[good])), ["cpx"]);
    }
}
