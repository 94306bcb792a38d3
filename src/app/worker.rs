//! The pipeline on a background thread: the UI sends [`Job`]s, the worker answers with
//! [`WorkerEvent`]s, and the UI never waits.
//!
//! Every job carries a generation number from one counter. Before starting, the worker drains its
//! queue and runs only the newest job (the latest edit wins while dragging); the UI drops any
//! result older than the one it shows. A job holds its own starting run (shared, copied on the
//! worker), so results never depend on what the UI did meanwhile.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, TryRecvError, channel};
use std::thread::JoinHandle;
use std::time::Instant;

use super::edits::Edit;
use crate::body::BodyModel;
use crate::io::SceneBundle;
use crate::pipeline::{PipelineConfig, PipelineRun, Progress, StageError, StageId, StageRecord, run_stages};

/// What the pipeline runs on: loaded once per bundle, shared with the worker.
#[derive(Debug)]
pub struct Scene {
    pub bundle: SceneBundle,
    pub model: BodyModel,
    pub config: PipelineConfig,
    /// The bundle's ground truth, posed, when it has one it can read (for the ghosts and the
    /// per-joint distances; the metrics stage reads and checks it on its own).
    pub truth: Option<crate::pipeline::Truth>,
}

/// One request: run `from..=to` on a copy of `base` with `edit`'s overrides.
#[derive(Clone, Debug)]
pub struct Job {
    pub generation: u64,
    pub scene: Arc<Scene>,
    pub base: Arc<PipelineRun>,
    pub from: StageId,
    pub to: StageId,
    pub edit: Edit,
    /// Why it runs, for the status bar ("drag", "run all", …).
    pub reason: &'static str,
}

/// What the worker reports, in order, for one job.
#[derive(Debug)]
pub enum WorkerEvent {
    Started {
        generation: u64,
        stage: StageId,
    },
    Finished {
        generation: u64,
        record: StageRecord,
    },
    /// A job that ends with `metrics` first reports the run through `refine` (the refined grasp,
    /// what a drag waits for), with the previous metrics kept in it until the new ones arrive.
    Partial {
        generation: u64,
        run: Arc<PipelineRun>,
        edit: Edit,
    },
    /// The job is over: the new run (on an error, the stages before the failing one are in it),
    /// the edit it was made with and how long it took.
    Done {
        generation: u64,
        run: Arc<PipelineRun>,
        edit: Edit,
        error: Option<StageError>,
        seconds: f64,
    },
}

impl WorkerEvent {
    pub fn generation(&self) -> u64 {
        match self {
            Self::Started { generation, .. }
            | Self::Finished { generation, .. }
            | Self::Partial { generation, .. }
            | Self::Done { generation, .. } => *generation,
        }
    }
}

/// The worker thread and its two channels. Dropping it closes the job channel; the thread ends
/// after the job it is running.
#[derive(Debug)]
pub struct Worker {
    jobs: Option<Sender<Job>>,
    events: Receiver<WorkerEvent>,
    thread: Option<JoinHandle<()>>,
}

impl Worker {
    /// Starts the thread; `wake` is called after every event is sent (the UI requests a repaint).
    pub fn spawn(wake: impl Fn() + Send + 'static) -> Self {
        let (job_tx, job_rx) = channel::<Job>();
        let (event_tx, event_rx) = channel::<WorkerEvent>();
        let thread = std::thread::Builder::new()
            .name("grasphoi pipeline".into())
            .spawn(move || worker_loop(&job_rx, &event_tx, &wake))
            .ok();
        Self { jobs: Some(job_tx), events: event_rx, thread }
    }

    /// Queues `job`; false when the worker thread is gone.
    pub fn send(&self, job: Job) -> bool {
        self.jobs.as_ref().is_some_and(|tx| tx.send(job).is_ok())
    }

    /// The next event, if one is waiting.
    pub fn try_recv(&self) -> Option<WorkerEvent> {
        self.events.try_recv().ok()
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.jobs = None;
        // Detach: a long stage must not block closing the window.
        drop(self.thread.take());
    }
}

fn worker_loop(jobs: &Receiver<Job>, events: &Sender<WorkerEvent>, wake: &dyn Fn()) {
    let send = |event: WorkerEvent| {
        let ok = events.send(event).is_ok();
        wake();
        ok
    };
    let mut next: Option<Job> = None;
    loop {
        let mut job = match next.take() {
            Some(job) => job,
            None => match jobs.recv() {
                Ok(job) => job,
                Err(_) => return,
            },
        };
        // The newest queued job wins.
        loop {
            match jobs.try_recv() {
                Ok(newer) => job = newer,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return,
            }
        }
        let Job { generation, scene, base, from, to, edit, .. } = job;
        let start = Instant::now();
        let mut run = PipelineRun::clone(&base);
        let previous_metrics = base.metrics.clone();
        drop(base);
        let progress = |p: Progress<'_>| {
            let event = match p {
                Progress::Started(stage) => WorkerEvent::Started { generation, stage },
                Progress::Finished(record) => WorkerEvent::Finished { generation, record: record.clone() },
                Progress::Step { .. } => return,
            };
            send(event);
        };
        let overrides = edit.overrides();
        let split = to == StageId::Metrics && from < StageId::Metrics;
        let first_to = if split { StageId::Refine } else { to };
        let (bundle, model, config) = (&scene.bundle, &scene.model, &scene.config);
        let mut result = run_stages(bundle, model, config, &mut run, from, first_to, &overrides, progress);
        if split && result.is_ok() {
            let mut partial = run.clone();
            partial.metrics = previous_metrics;
            if !send(WorkerEvent::Partial { generation, run: Arc::new(partial), edit }) {
                return;
            }
            // A newer edit is waiting: its run supersedes this one's metrics.
            if let Ok(newer) = jobs.try_recv() {
                next = Some(newer);
                continue;
            }
            result = run_stages(bundle, model, config, &mut run, StageId::Metrics, to, &overrides, progress);
        }
        let done = WorkerEvent::Done {
            generation,
            run: Arc::new(run),
            edit,
            error: result.err(),
            seconds: start.elapsed().as_secs_f64(),
        };
        if !send(done) {
            return;
        }
    }
}
