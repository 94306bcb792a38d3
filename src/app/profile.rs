//! `--profile`: per-frame timings of the editor while a script drives it the way a user would,
//! and a summary on stdout when the window closes.
//!
//! The script starts once the scene's first run is shown and repeats three phases of
//! [`PHASE_FRAMES`] frames, through pointer events injected before each frame
//! ([`Profiler::begin_frame`], from `eframe::App::raw_input_hook`), so every egui code path runs
//! as for a real mouse:
//! 1. `orbit`: a left-button drag across the 3D view, back and forth (it re-renders every frame);
//! 2. `drag object`: a left-button drag of the object in the image view, in a small circle: every
//!    frame is an edit, the worker re-runs contact → metrics in the background, newest edit wins;
//! 3. `orbit, refining`: orbiting again while the last edit's re-run finishes.
//!
//! Each frame records the CPU time of `ui`, the part of it spent on the two views (scene upload
//! when it changed, prepare, encode, submit), eframe's own CPU time for the frame (`ui` plus
//! tessellation and egui's paint, without the waits in acquire, submit and present) and the wall
//! time since the previous frame began; over the whole run, the CPU time of each thread of the
//! process (Linux), which shows what a CPU rasterizer such as lavapipe spends. With
//! `--profile-frames N` the editor closes itself after N scripted frames (for unattended runs
//! under `xvfb-run`).

use std::fmt::Write as _;
use std::time::Instant;

use super::EditorApp;

impl EditorApp {
    /// Turns on `--profile` (see the module doc); `surface` describes the window surface for
    /// the summary.
    pub fn enable_profile(&mut self, options: ProfileOptions, surface: String) {
        let adapter = self.views.adapter_summary().unwrap_or_else(|| "none".to_owned());
        self.profiler = Some(Profiler::new(options, adapter, surface));
    }

    /// The `--profile` summary so far (`None` without `--profile`).
    pub fn profile_summary(&mut self) -> Option<String> {
        let latencies = self.timings.edit_latency_seconds.clone();
        let grasp = self.timings.edit_grasp_latency_seconds.clone();
        let profiler = self.profiler.as_mut()?;
        profiler.set_edit_latencies(latencies, grasp);
        Some(profiler.summary())
    }

    /// What `--profile` needs to know about the app at a frame boundary.
    pub(super) fn profile_state(&self) -> AppState {
        let busy = self.is_busy();
        let views = match self.view_rects {
            [Some(image), Some(orbit)] => Some(Views { image, orbit }),
            _ => None,
        };
        AppState { ready: self.scene.is_some() && !busy, busy, counters: self.view_counters(), views }
    }
}

/// Frames per script phase.
pub const PHASE_FRAMES: usize = 100;

/// What `--profile` asks for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProfileOptions {
    /// Close the window after this many scripted frames; `None`: when the user closes it.
    pub frames: Option<usize>,
}

/// The script's phases, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Orbit,
    DragObject,
    OrbitRefining,
}

impl Phase {
    const ALL: [Self; 3] = [Self::Orbit, Self::DragObject, Self::OrbitRefining];

    fn name(self) -> &'static str {
        match self {
            Self::Orbit => "orbit",
            Self::DragObject => "drag object",
            Self::OrbitRefining => "orbit, refining",
        }
    }

    fn of_frame(frame: usize) -> (Self, usize) {
        let cycle = frame % (3 * PHASE_FRAMES);
        (Self::ALL[cycle / PHASE_FRAMES], cycle % PHASE_FRAMES)
    }
}

/// One scripted frame.
#[derive(Clone, Copy, Debug)]
struct Sample {
    phase: Phase,
    /// Wall time from this frame's start to the next one's.
    interval_seconds: f64,
    /// `App::ui` on the CPU, summed over the frame's passes.
    ui_seconds: f64,
    /// The part of `ui` spent rendering the views.
    views_seconds: f64,
    /// eframe's CPU time of the frame (reported during the next frame).
    frame_cpu_seconds: Option<f64>,
    /// The worker was running a job at the end of the frame.
    busy: bool,
}

/// Where the views are, for the script (points).
#[derive(Clone, Copy, Debug)]
pub struct Views {
    pub image: egui::Rect,
    pub orbit: egui::Rect,
}

/// What the app reports at a frame boundary.
#[derive(Clone, Copy, Debug)]
pub struct AppState {
    /// The scene is loaded and no job runs: the script may start.
    pub ready: bool,
    pub busy: bool,
    /// (renders, uploads) of (image view, 3D view).
    pub counters: [(u64, u64); 2],
    pub views: Option<Views>,
}

/// Records frames and drives the script.
///
/// A frame is one eframe frame (one `raw_input_hook`), which may run `ui` more than once (egui's
/// discarded passes); [`Self::begin_frame`] is called from the hook, [`Self::add_ui`] from every
/// `ui`.
#[derive(Debug)]
pub struct Profiler {
    options: ProfileOptions,
    /// Set when the script starts (the scene shown, the views laid out).
    views: Option<Views>,
    /// The running frame: when it began and whether it is scripted.
    current: Option<(Instant, bool)>,
    ui_seconds: f64,
    views_seconds: f64,
    samples: Vec<Sample>,
    close_sent: bool,
    counters_at_start: [(u64, u64); 2],
    counters_at_end: [(u64, u64); 2],
    /// CPU time per thread when the script started and at the last recorded frame.
    threads_at_start: Vec<ThreadCpu>,
    threads_at_end: Vec<ThreadCpu>,
    edit_latencies: Vec<f64>,
    grasp_latencies: Vec<f64>,
    adapter: String,
    surface: String,
}

impl Profiler {
    pub fn new(options: ProfileOptions, adapter: String, surface: String) -> Self {
        Self {
            options,
            views: None,
            current: None,
            ui_seconds: 0.0,
            views_seconds: 0.0,
            samples: Vec::new(),
            close_sent: false,
            counters_at_start: [(0, 0); 2],
            counters_at_end: [(0, 0); 2],
            threads_at_start: Vec::new(),
            threads_at_end: Vec::new(),
            edit_latencies: Vec::new(),
            grasp_latencies: Vec::new(),
            adapter,
            surface,
        }
    }

    /// Whether the script runs.
    pub fn started(&self) -> bool {
        self.views.is_some()
    }

    /// A new frame begins at `now` (from `raw_input_hook`): records the one that ended, starts the
    /// script when `app` is ready, and adds the new frame's scripted events to `raw`. Returns
    /// whether the window should close (the requested frames are recorded).
    pub fn begin_frame(&mut self, now: Instant, app: &AppState, raw: &mut egui::RawInput) -> bool {
        if let Some((start, true)) = self.current {
            let (phase, _) = Phase::of_frame(self.samples.len());
            self.samples.push(Sample {
                phase,
                interval_seconds: now.duration_since(start).as_secs_f64(),
                ui_seconds: self.ui_seconds,
                views_seconds: self.views_seconds,
                frame_cpu_seconds: None,
                busy: app.busy,
            });
            self.counters_at_end = app.counters;
            if self.is_done() {
                self.threads_at_end = thread_cpu();
            }
        }
        (self.ui_seconds, self.views_seconds) = (0.0, 0.0);
        if self.views.is_none()
            && app.ready
            && let Some(views) = app.views
        {
            self.views = Some(views);
            self.counters_at_start = app.counters;
            self.counters_at_end = app.counters;
            self.threads_at_start = thread_cpu();
        }
        let scripted = self.views.is_some() && !self.is_done();
        self.current = Some((now, scripted));
        if scripted {
            self.inject(raw);
        }
        let close = self.is_done() && !self.close_sent;
        self.close_sent |= close;
        close
    }

    /// Adds one `ui` pass's CPU time, and eframe's CPU time of the previous frame.
    pub fn add_ui(&mut self, ui_seconds: f64, views_seconds: f64, previous_frame_cpu: Option<f32>) {
        self.ui_seconds += ui_seconds;
        self.views_seconds += views_seconds;
        if let (Some(cpu), Some(last)) = (previous_frame_cpu, self.samples.last_mut())
            && last.frame_cpu_seconds.is_none()
        {
            last.frame_cpu_seconds = Some(f64::from(cpu));
        }
    }

    /// This frame's pointer events.
    fn inject(&self, raw: &mut egui::RawInput) {
        let Some(views) = self.views else { return };
        let (phase, k) = Phase::of_frame(self.samples.len());
        let button = |pos, pressed| egui::Event::PointerButton {
            pos,
            button: egui::PointerButton::Primary,
            pressed,
            modifiers: egui::Modifiers::NONE,
        };
        let t = k as f32 / PHASE_FRAMES as f32;
        let (start, pos) = match phase {
            Phase::Orbit | Phase::OrbitRefining => {
                let c = views.orbit.center();
                let amplitude = (0.3 * views.orbit.width()).min(150.0);
                (c, c + egui::vec2(amplitude * (std::f32::consts::TAU * t).sin(), 0.0))
            }
            Phase::DragObject => {
                let c = views.image.center();
                // Two turns of a circle of 8 points through `c`: the object comes back.
                let a = 2.0 * std::f32::consts::TAU * t;
                (c, c + 8.0 * egui::vec2(1.0 - a.cos(), a.sin()))
            }
        };
        if k == 0 {
            raw.events.push(egui::Event::PointerMoved(start));
            raw.events.push(button(start, true));
        } else {
            raw.events.push(egui::Event::PointerMoved(pos));
        }
        if k + 1 == PHASE_FRAMES {
            raw.events.push(button(pos, false));
        }
    }

    /// The edit → result latencies seen during the run.
    pub fn set_edit_latencies(
        &mut self,
        latencies: impl IntoIterator<Item = f64>,
        grasp: impl IntoIterator<Item = f64>,
    ) {
        self.edit_latencies = latencies.into_iter().collect();
        self.grasp_latencies = grasp.into_iter().collect();
    }

    fn is_done(&self) -> bool {
        self.options.frames.is_some_and(|n| self.samples.len() >= n)
    }

    /// The summary printed when the window closes.
    pub fn summary(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "grasphoi profile: {} scripted frames; adapter {}; {}",
            self.samples.len(),
            self.adapter,
            self.surface
        );
        if self.samples.is_empty() {
            let _ = writeln!(out, "no frame was recorded (the scene never finished loading?)");
            return out;
        }
        let _ = writeln!(
            out,
            "times in ms as mean / median / p95; interval: wall time from one frame's start to the next; \
             ui: App::ui on the CPU; views: the part of ui spent rendering the two views; \
             frame cpu: eframe's CPU time of the frame (ui, tessellation, egui paint; not the waits in \
             acquire, submit and present)"
        );
        let _ = writeln!(
            out,
            "{:<16} {:>6} {:>6} {:>20} {:>20} {:>20} {:>20}  worker busy",
            "phase", "frames", "fps", "interval", "ui", "views", "frame cpu"
        );
        let mut rows: Vec<(&str, Vec<&Sample>)> = Phase::ALL
            .iter()
            .map(|p| (p.name(), self.samples.iter().filter(|s| s.phase == *p).collect::<Vec<_>>()))
            .filter(|(_, s)| !s.is_empty())
            .collect();
        rows.push(("all", self.samples.iter().collect()));
        for (name, samples) in rows {
            let intervals: Vec<f64> = samples.iter().map(|s| s.interval_seconds).collect();
            let fps = if intervals.is_empty() {
                0.0
            } else {
                intervals.len() as f64 / intervals.iter().sum::<f64>()
            };
            let ui: Vec<f64> = samples.iter().map(|s| s.ui_seconds).collect();
            let views: Vec<f64> = samples.iter().map(|s| s.views_seconds).collect();
            let cpu: Vec<f64> = samples.iter().filter_map(|s| s.frame_cpu_seconds).collect();
            let busy = samples.iter().filter(|s| s.busy).count();
            let _ = writeln!(
                out,
                "{name:<16} {:>6} {fps:>6.1} {:>20} {:>20} {:>20} {:>20}  {busy} frames",
                samples.len(),
                Stats::of(&intervals),
                Stats::of(&ui),
                Stats::of(&views),
                Stats::of(&cpu),
            );
        }
        let [(ir0, iu0), (or0, ou0)] = self.counters_at_start;
        let [(ir1, iu1), (or1, ou1)] = self.counters_at_end;
        let _ = writeln!(
            out,
            "view renders / scene uploads: image view {} / {}, 3D view {} / {}",
            ir1 - ir0,
            iu1 - iu0,
            or1 - or0,
            ou1 - ou0
        );
        let threads_at_end =
            if self.threads_at_end.is_empty() { thread_cpu() } else { self.threads_at_end.clone() };
        if !threads_at_end.is_empty() {
            let wall: f64 = self.samples.iter().map(|s| s.interval_seconds).sum();
            let main_name =
                threads_at_end.iter().find(|t| t.tid == std::process::id()).map_or("", |t| t.name.as_str());
            let mut groups: Vec<(String, f64)> = Vec::new();
            for t in &threads_at_end {
                let before = self.threads_at_start.iter().find(|b| b.tid == t.tid).map_or(0.0, |b| b.seconds);
                let name = if t.tid == std::process::id() {
                    "main".to_owned()
                } else if t.name.len() >= 12 && "grasphoi pipeline".starts_with(&t.name) {
                    // The kernel keeps 15 bytes of a thread's name.
                    "pipeline worker".to_owned()
                } else if t.name == main_name {
                    "unnamed".to_owned()
                } else {
                    // Numbered pools (`llvmpipe-0`, `llvmpipe-1`) as one group.
                    t.name.trim_end_matches(|c: char| c.is_ascii_digit()).trim_end_matches('-').to_owned()
                };
                match groups.iter_mut().find(|(n, _)| *n == name) {
                    Some(g) => g.1 += t.seconds - before,
                    None => groups.push((name, t.seconds - before)),
                }
            }
            groups.sort_by(|a, b| b.1.total_cmp(&a.1));
            let frames = self.samples.len() as f64;
            let list: Vec<String> = groups
                .iter()
                .filter(|(_, s)| *s >= 0.005)
                .map(|(n, s)| format!("{n} {:.1}", 1e3 * s / frames))
                .collect();
            let total: f64 = groups.iter().map(|g| g.1).sum();
            let _ = writeln!(
                out,
                "CPU time per frame by thread, ms: {} (all threads {:.1} ms per frame, {:.0} % of one core \
                 over {:.1} s)",
                list.join(", "),
                1e3 * total / frames,
                1e2 * total / wall.max(1e-9),
                wall
            );
        }
        if !self.grasp_latencies.is_empty() {
            let _ = writeln!(
                out,
                "edit → shown refined grasp, ms: {} over {} re-runs",
                Stats::of(&self.grasp_latencies),
                self.grasp_latencies.len()
            );
        }
        if !self.edit_latencies.is_empty() {
            let _ = writeln!(
                out,
                "edit → shown result with metrics, ms: {} over {} re-runs",
                Stats::of(&self.edit_latencies),
                self.edit_latencies.len()
            );
        }
        out
    }
}

/// Mean, median and 95th percentile in milliseconds, for the summary (a dash when empty).
struct Stats(Option<(f64, f64, f64)>);

impl Stats {
    fn of(seconds: &[f64]) -> Self {
        if seconds.is_empty() {
            return Self(None);
        }
        let mut ms: Vec<f64> = seconds.iter().map(|s| 1e3 * s).collect();
        ms.sort_by(f64::total_cmp);
        // Nearest rank.
        let rank = |q: f64| ms[((q * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
        Self(Some((ms.iter().sum::<f64>() / ms.len() as f64, rank(0.5), rank(0.95))))
    }
}

impl std::fmt::Display for Stats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            Some((mean, median, p95)) => f.pad(&format!("{mean:.1} / {median:.1} / {p95:.1}")),
            None => f.pad("-"),
        }
    }
}

/// CPU time one thread of this process has run.
#[derive(Clone, Debug)]
struct ThreadCpu {
    tid: u32,
    name: String,
    seconds: f64,
}

/// Every thread's CPU time, from `/proc/self/task/*/schedstat` (Linux; empty elsewhere).
fn thread_cpu() -> Vec<ThreadCpu> {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return Vec::new() };
    tasks
        .filter_map(|entry| {
            let entry = entry.ok()?;
            let tid = entry.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(entry.path().join("schedstat")).ok()?;
            let nanos: f64 = stat.split_whitespace().next()?.parse().ok()?;
            let name = std::fs::read_to_string(entry.path().join("comm")).ok()?.trim().to_owned();
            Some(ThreadCpu { tid, name, seconds: 1e-9 * nanos })
        })
        .collect()
}
