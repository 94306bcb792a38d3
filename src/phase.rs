//! Where a stage spends its time: named phases, timed on the thread that runs them.
//!
//! A stage (or anything it calls) wraps a part of its work in [`time`]; the pipeline collects the
//! phases of each stage with [`collect`] and keeps them in the stage's record, so `grasphoi run
//! --profile` and `result.json` show per-phase time beside the stage's total. Phases nest: a
//! phase timed inside another is recorded at depth + 1, after its parent's start, in the order
//! they began.
//!
//! The record is per thread and only kept inside [`collect`]: outside one, [`time`] costs two
//! clock reads and a thread-local lookup, and records nothing. Work a phase hands to other
//! threads is counted in that phase's wall time, not as phases of its own.

use std::cell::RefCell;
use std::time::Instant;

/// One timed phase.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PhaseTime {
    /// What ran, e.g. `"sdf grid"`.
    pub name: String,
    /// Nesting depth: 0 for a phase of the stage itself.
    pub depth: u32,
    /// Wall time, seconds.
    pub seconds: f64,
}

#[derive(Default)]
struct Recorder {
    phases: Vec<PhaseTime>,
    depth: u32,
}

thread_local! {
    static RECORDER: RefCell<Option<Recorder>> = const { RefCell::new(None) };
}

/// Runs `f` as the phase `name` and records its wall time when a [`collect`] is open on this
/// thread.
pub fn time<T>(name: &str, f: impl FnOnce() -> T) -> T {
    let slot = RECORDER.with(|r| {
        r.borrow_mut().as_mut().map(|rec| {
            let index = rec.phases.len();
            rec.phases.push(PhaseTime { name: name.to_owned(), depth: rec.depth, seconds: 0.0 });
            rec.depth += 1;
            index
        })
    });
    let start = Instant::now();
    let out = f();
    let seconds = start.elapsed().as_secs_f64();
    if let Some(index) = slot {
        RECORDER.with(|r| {
            if let Some(rec) = r.borrow_mut().as_mut() {
                rec.depth = rec.depth.saturating_sub(1);
                if let Some(p) = rec.phases.get_mut(index) {
                    p.seconds = seconds;
                }
            }
        });
    }
    out
}

/// An open record of this thread's phases, from [`Recording::start`] to [`Recording::finish`].
/// Dropped without `finish` (an early return, an unwinding panic), it discards its phases and
/// gives the thread back the record that was open before it.
#[must_use = "a recording keeps phases only until it is finished or dropped"]
pub struct Recording {
    outer: Option<Option<Recorder>>,
}

impl Recording {
    /// Starts recording on this thread; a recording open already is set aside until this one ends.
    pub fn start() -> Self {
        Self { outer: Some(RECORDER.with(|r| r.borrow_mut().replace(Recorder::default()))) }
    }

    /// The phases recorded since [`Self::start`], in the order they began.
    pub fn finish(mut self) -> Vec<PhaseTime> {
        let phases = RECORDER.with(|r| r.borrow_mut().take()).map(|rec| rec.phases).unwrap_or_default();
        self.restore();
        phases
    }

    fn restore(&mut self) {
        if let Some(outer) = self.outer.take() {
            RECORDER.with(|r| *r.borrow_mut() = outer);
        }
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        self.restore();
    }
}

/// Runs `f` and returns what it returned with the phases [`time`] recorded inside it on this
/// thread. A `collect` inside another keeps its phases to itself.
pub fn collect<T>(f: impl FnOnce() -> T) -> (T, Vec<PhaseTime>) {
    let recording = Recording::start();
    let out = f();
    (out, recording.finish())
}

/// The phases as an indented table: name, seconds and share of `total_seconds`.
pub fn table(phases: &[PhaseTime], total_seconds: f64, indent: usize) -> String {
    let mut s = String::new();
    for p in phases {
        let pad = indent + 2 * p.depth as usize;
        let share = if total_seconds > 0.0 { 100.0 * p.seconds / total_seconds } else { 0.0 };
        let name_width = 28usize.saturating_sub(pad - indent);
        s.push_str(&format!(
            "{:pad$}{:<name_width$} {:>8.1} ms {:>5.1} %\n",
            "",
            p.name,
            1e3 * p.seconds,
            share,
            pad = pad,
            name_width = name_width
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spin(ms: u64) {
        let start = Instant::now();
        while start.elapsed().as_secs_f64() < ms as f64 * 1e-3 {
            std::hint::spin_loop();
        }
    }

    #[test]
    fn phases_nest_in_order_and_time_their_own_work() {
        let (value, phases) = collect(|| {
            time("outer", || {
                spin(4);
                time("inner a", || spin(2));
                time("inner b", || time("leaf", || spin(1)));
            });
            time("second", || 7)
        });
        assert_eq!(value, 7);
        let names: Vec<(&str, u32)> = phases.iter().map(|p| (p.name.as_str(), p.depth)).collect();
        assert_eq!(
            names,
            [("outer", 0), ("inner a", 1), ("inner b", 1), ("leaf", 2), ("second", 0)],
            "{phases:?}"
        );
        let t = |name: &str| phases.iter().find(|p| p.name == name).unwrap().seconds;
        assert!(t("outer") >= t("inner a") + t("inner b") + 0.004 - 1e-4, "{phases:?}");
        assert!(t("inner a") >= 0.002 && t("leaf") >= 0.001 && t("inner b") >= t("leaf"));
    }

    #[test]
    fn nothing_is_recorded_outside_a_collect_and_an_inner_collect_keeps_its_own() {
        assert_eq!(time("alone", || 3), 3);
        let ((), outer) = collect(|| {
            time("before", || ());
            let ((), inner) = collect(|| time("inside", || ()));
            assert_eq!(inner.len(), 1);
            assert_eq!(inner[0].name, "inside");
            time("after", || ());
        });
        let names: Vec<&str> = outer.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["before", "after"]);
        // The recorder is closed again: a later phase goes nowhere.
        let ((), later) = collect(|| ());
        assert!(later.is_empty());
    }

    #[test]
    fn a_panicking_collect_leaves_the_outer_record_intact() {
        let ((), outer) = collect(|| {
            time("kept", || ());
            let caught = std::panic::catch_unwind(|| {
                collect(|| {
                    time("lost", || ());
                    panic!("inner");
                })
            });
            assert!(caught.is_err());
            time("also kept", || ());
        });
        let names: Vec<&str> = outer.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["kept", "also kept"]);
    }

    #[test]
    fn the_table_indents_by_depth_and_gives_shares() {
        let phases = [
            PhaseTime { name: "a".into(), depth: 0, seconds: 0.5 },
            PhaseTime { name: "b".into(), depth: 1, seconds: 0.25 },
        ];
        let t = table(&phases, 1.0, 2);
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].starts_with("  a "), "{t}");
        assert!(lines[1].starts_with("    b "), "{t}");
        assert!(lines[0].contains("500.0 ms") && lines[0].contains("50.0 %"), "{t}");
        assert!(lines[1].contains("25.0 %"), "{t}");
    }
}
