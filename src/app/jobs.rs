//! Job tracking: the editor's commands and edits as [`Job`]s for the background [`Worker`], and
//! which of its answers the editor shows.
//!
//! Every job takes the next generation of one counter, and three numbers decide what is shown:
//! - the shown job: the generation whose run the views show (0: a run given at start);
//! - the first accepted job: results of older jobs are dropped. A pipeline command
//!   ([`JobKind::Command`]: "run all", "run to here", opening a bundle) moves it to its own
//!   generation, so edits asked for before it never replace its result; a new bundle and an edit
//!   back to the shown one (an undo to it) move it past every job sent
//!   ([`Jobs::forget_in_flight`]);
//! - the pending job: the newest asked for, whose stages the stage list follows (queued, running,
//!   done) until it is over.
//!
//! A job through `metrics` answers twice (see [`super::worker`]): a partial run through `refine`
//! (the refined grasp, its metrics still the previous run's) and the final one. A partial result
//! is shown when it is newer than the shown run (`>`); a final one also when it is the shown
//! partial's own job (`>=`). Since the worker runs only the newest queued job, while dragging the
//! newest edit wins and results of skipped edits never arrive.
//!
//! Edit jobs ([`JobKind::Edit`]) also keep when they were sent (the last 64): the time from an
//! edit to its shown refined grasp and to its shown metrics goes into [`Timings`].

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use super::Timings;
use super::edits::Edit;
use super::worker::{Job, Scene, Worker, WorkerEvent};
use crate::pipeline::{PipelineRun, StageError, StageId};

/// Where a stage stands, for the stage list.
#[derive(Clone, Debug, PartialEq)]
pub enum StageStatus {
    NotRun,
    /// In the running job, not started yet.
    Queued,
    Running,
    Done {
        seconds: f64,
        warnings: Vec<String>,
    },
    Failed(String),
}

/// What a job is for, which decides how its results compete with other jobs'.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JobKind {
    /// A pipeline command: results of jobs asked for before it are dropped.
    Command,
    /// An edit's re-run: a newer edit's result replaces it; its latency is timed.
    Edit,
}

/// What to run: `from..=to` with `edit`'s overrides.
#[derive(Clone, Copy, Debug)]
pub struct Request {
    pub from: StageId,
    pub to: StageId,
    pub edit: Edit,
    /// Why it runs, for the status bar ("edit", "run all", …).
    pub reason: &'static str,
    pub kind: JobKind,
}

/// The worker thread has stopped: nothing can run any more.
#[derive(Debug, thiserror::Error)]
#[error("the pipeline thread has stopped; restart the editor")]
pub struct WorkerStopped;

/// A change of what the editor shows, from [`Jobs::poll`], in the order of the worker's events.
#[derive(Debug)]
pub enum JobUpdate {
    /// A new status-bar line.
    Status(String),
    /// Show `run`, made with `edit` (boxed: an edit with finger poses is large).
    Show { run: Arc<PipelineRun>, edit: Box<Edit> },
    /// The shown job is over: the stage that failed, if one did.
    Finished { error: Option<StageError> },
}

/// The job the UI waits for.
#[derive(Clone, Copy, Debug)]
struct Pending {
    generation: u64,
    to: StageId,
    reason: &'static str,
}

/// The worker and what the editor asked of it.
#[derive(Debug)]
pub struct Jobs {
    worker: Worker,
    next_job: u64,
    /// Results of jobs before this generation are dropped.
    min_accepted_job: u64,
    /// The job generation whose run is shown.
    shown_job: u64,
    pending: Option<Pending>,
    /// When each edit job still in flight was sent.
    edit_jobs: VecDeque<(u64, Instant)>,
    /// The pending job's stages.
    live_status: Vec<(StageId, StageStatus)>,
    /// The shown run is a partial result: its metrics are the previous run's until the job is done.
    metrics_updating: bool,
    /// Wall time of the last accepted job.
    last_job_seconds: Option<f64>,
}

impl Jobs {
    /// Starts the worker thread; `wake` is called after each of its events.
    pub fn spawn(wake: impl Fn() + Send + 'static) -> Self {
        Self {
            worker: Worker::spawn(wake),
            next_job: 1,
            min_accepted_job: 0,
            shown_job: 0,
            pending: None,
            edit_jobs: VecDeque::new(),
            live_status: Vec::new(),
            metrics_updating: false,
            last_job_seconds: None,
        }
    }

    /// Sends `request` on a copy of `base`; it becomes the pending job.
    pub fn submit(
        &mut self,
        scene: &Arc<Scene>,
        base: &Arc<PipelineRun>,
        request: Request,
    ) -> Result<(), WorkerStopped> {
        let Request { from, to, edit, reason, kind } = request;
        let generation = self.next_job;
        self.next_job += 1;
        let job = Job { generation, scene: scene.clone(), base: base.clone(), from, to, edit, reason };
        if !self.worker.send(job) {
            return Err(WorkerStopped);
        }
        self.pending = Some(Pending { generation, to, reason });
        self.live_status = StageId::ALL
            .into_iter()
            .filter(|s| (from..=to).contains(s))
            .map(|s| (s, StageStatus::Queued))
            .collect();
        match kind {
            JobKind::Command => {
                // Results of edits asked for before this command are dropped.
                self.min_accepted_job = generation;
                self.edit_jobs.clear();
            }
            JobKind::Edit => {
                if self.edit_jobs.len() == 64 {
                    self.edit_jobs.pop_front();
                }
                self.edit_jobs.push_back((generation, Instant::now()));
            }
        }
        Ok(())
    }

    /// Drops every job in flight: their results will not be shown.
    pub fn forget_in_flight(&mut self) {
        self.min_accepted_job = self.next_job;
        self.pending = None;
        self.live_status.clear();
        self.edit_jobs.clear();
    }

    /// A run given from outside (not by a job) is shown.
    pub fn show_given_run(&mut self) {
        self.shown_job = 0;
    }

    /// Reads what the worker sent: the stage list's progress, the edit latencies into `timings`,
    /// and what to show.
    pub fn poll(&mut self, timings: &mut Timings) -> Vec<JobUpdate> {
        let mut updates = Vec::new();
        while let Some(event) = self.worker.try_recv() {
            let current = self.pending.is_some_and(|p| p.generation == event.generation());
            match event {
                WorkerEvent::Started { stage, .. } if current => {
                    self.set_live(stage, StageStatus::Running);
                    if let Some(p) = self.pending {
                        updates.push(JobUpdate::Status(format!(
                            "{}: {stage} ({}/{})…",
                            p.reason,
                            stage.index() + 1,
                            p.to.index() + 1
                        )));
                    }
                }
                WorkerEvent::Finished { record, .. } if current => {
                    let status =
                        StageStatus::Done { seconds: record.seconds, warnings: record.warnings.clone() };
                    self.set_live(record.stage, status);
                }
                WorkerEvent::Partial { generation, run, edit }
                    if generation >= self.min_accepted_job && generation > self.shown_job =>
                {
                    if let Some(&(_, sent)) = self.edit_jobs.iter().find(|(g, _)| *g == generation) {
                        Timings::push(
                            &mut timings.edit_grasp_latency_seconds,
                            sent.elapsed().as_secs_f64(),
                            50,
                        );
                    }
                    self.shown_job = generation;
                    updates.push(JobUpdate::Show { run, edit: Box::new(edit) });
                    self.metrics_updating = true;
                }
                WorkerEvent::Done { generation, run, edit, error, seconds } => {
                    if let Some(i) = self.edit_jobs.iter().position(|(g, _)| *g == generation) {
                        let sent = self.edit_jobs[i].1;
                        self.edit_jobs.drain(..=i);
                        if generation >= self.min_accepted_job {
                            Timings::push(
                                &mut timings.edit_latency_seconds,
                                sent.elapsed().as_secs_f64(),
                                50,
                            );
                        }
                    }
                    // `>=`: the job's own partial result may already be shown.
                    if generation >= self.min_accepted_job && generation >= self.shown_job {
                        self.shown_job = generation;
                        updates.push(JobUpdate::Show { run, edit: Box::new(edit) });
                        self.metrics_updating = false;
                        let status = match &error {
                            Some(e) => format!("failed: {e}"),
                            None => format!("{} done", self.pending.map_or("run", |p| p.reason)),
                        };
                        updates.push(JobUpdate::Finished { error });
                        updates.push(JobUpdate::Status(status));
                        self.last_job_seconds = Some(seconds);
                    }
                    if current {
                        self.pending = None;
                        self.live_status.clear();
                    }
                }
                _ => {}
            }
        }
        updates
    }

    fn set_live(&mut self, stage: StageId, status: StageStatus) {
        if let Some(entry) = self.live_status.iter_mut().find(|(s, _)| *s == stage) {
            entry.1 = status;
        }
    }

    /// Whether a job is pending.
    pub fn is_busy(&self) -> bool {
        self.pending.is_some()
    }

    /// Generation of the newest job asked for, if it has not come back yet.
    pub fn pending_job(&self) -> Option<u64> {
        self.pending.map(|p| p.generation)
    }

    /// Generation of the job whose result is shown (0: a run given at start).
    pub fn shown_job(&self) -> u64 {
        self.shown_job
    }

    /// Whether the shown metrics are the previous run's, waiting for the running job's.
    pub fn metrics_updating(&self) -> bool {
        self.metrics_updating
    }

    /// Wall time of the last job whose final result was shown, seconds.
    pub fn last_job_seconds(&self) -> Option<f64> {
        self.last_job_seconds
    }

    /// Where `stage` stands in the pending job (`None`: no job pending, or not one of its stages).
    pub fn live_status(&self, stage: StageId) -> Option<&StageStatus> {
        self.pending.as_ref()?;
        self.live_status.iter().find(|(s, _)| *s == stage).map(|(_, status)| status)
    }
}
