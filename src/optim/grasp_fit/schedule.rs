//! One stage of the grasp fit: its weights over the iterations, what it may move, and the Adam
//! loop that keeps the best iterate under the stage's final weights.

use super::measure::ExactObject;
use super::problem::{ARM_JOINTS, PARAMS_PER_HAND, Problem, Workspace};
use super::{FitStage, GraspFitError, LossCurves, LossTerms, LossWeights, StageFit, StageOptions};
use crate::optim::adam::Adam;

/// One stage's schedule.
#[derive(Clone, Copy, Debug)]
pub(super) struct Schedule {
    pub(super) stage: FitStage,
    pub(super) options: StageOptions,
    /// Squared pair distances (fine) or plain ones (coarse).
    pub(super) squared: bool,
    pub(super) fingers: bool,
    pub(super) scale: bool,
}

impl Schedule {
    /// Arms, fingers and `s_o`, squared pair distances.
    pub(super) fn fine(options: &StageOptions) -> Self {
        Self { stage: FitStage::Fine, options: *options, squared: true, fingers: true, scale: true }
    }

    /// Arm chains only, plain pair distances.
    pub(super) fn coarse(options: &StageOptions) -> Self {
        Self { stage: FitStage::Coarse, options: *options, squared: false, fingers: false, scale: false }
    }

    /// The weights at iteration `t` (0-based: the paper's iterations 1–200 are `t < 200`).
    pub(super) fn weights(&self, t: u32) -> LossWeights {
        if t < self.options.penetration_switch { self.options.weights } else { self.final_weights() }
    }

    pub(super) fn final_weights(&self) -> LossWeights {
        LossWeights { pen: self.options.late_penetration, ..self.options.weights }
    }
}

impl Problem<'_> {
    /// Runs one stage from `params`, leaving its best iterate in `params`; `stepped` gets the
    /// number of Adam steps taken after each one.
    pub(super) fn run_stage(
        &self,
        schedule: &Schedule,
        params: &mut [f64],
        ws: &mut Workspace,
        stepped: &mut dyn FnMut(u32),
    ) -> StageFit {
        let n = params.len();
        let iterations = schedule.options.iterations;
        let cap = iterations as usize + 1;
        let mut curves = LossCurves {
            total: Vec::with_capacity(cap),
            kp: Vec::with_capacity(cap),
            cont: Vec::with_capacity(cap),
            pen: Vec::with_capacity(cap),
            reg: Vec::with_capacity(cap),
            ..LossCurves::default()
        };
        let mut stopped = None;
        let mut adam = Adam::new(n, schedule.options.lr);
        let mut best = params.to_vec();
        let mut best_value = f64::INFINITY;
        // The contact guard chooses among all iterates after the loop: every iterate and its
        // summary are kept (allocated up front).
        let guard = self.contact_guard && schedule.fingers;
        let mut history: Vec<f64> = Vec::with_capacity(if guard { cap * n } else { 0 });
        let mut summaries: Vec<LossTerms> = Vec::with_capacity(if guard { cap } else { 0 });
        let final_w = schedule.final_weights();
        let scale_index = self.scale_index();
        let frozen = |i: usize| {
            if i == scale_index {
                !schedule.scale
            } else {
                (!schedule.fingers && (i % PARAMS_PER_HAND) >= 3 * ARM_JOINTS) || self.is_fixed_param(i)
            }
        };
        for t in 0..=iterations {
            let w = schedule.weights(t);
            let want_grad = t < iterations;
            let terms = self.evaluate(params, w, schedule.squared, ws, want_grad);
            let finite =
                [terms.kp, terms.cont, terms.pen, terms.reg, terms.total].iter().all(|x| x.is_finite());
            if !finite {
                stopped = Some(GraspFitError::NonFiniteLoss { stage: schedule.stage, iteration: t, terms });
                curves.stopped_early = true;
                break;
            }
            curves.total.push(terms.total as f32);
            curves.kp.push(terms.kp as f32);
            curves.cont.push(terms.cont as f32);
            curves.pen.push(terms.pen as f32);
            curves.reg.push(terms.reg as f32);
            let summary = LossTerms { total: final_w.total(&terms), ..terms };
            if t == 0 {
                curves.start = summary;
            }
            curves.end = summary;
            if guard {
                history.extend_from_slice(params);
                summaries.push(summary);
            }
            if summary.total < best_value {
                best_value = summary.total;
                best.copy_from_slice(params);
                curves.best = summary;
                curves.best_iteration = t as usize;
            }
            if !want_grad {
                break;
            }
            for (i, g) in ws.grad.iter_mut().enumerate() {
                if frozen(i) {
                    *g = 0.0;
                }
            }
            if ws.grad.iter().any(|g| !g.is_finite()) {
                stopped = Some(GraspFitError::NonFiniteGradient { stage: schedule.stage, iteration: t });
                curves.stopped_early = true;
                break;
            }
            adam.step(params, &ws.grad);
            curves.steps += 1;
            stepped(t + 1);
        }
        // The start when nothing beat it (a non-finite selection objective included).
        params.copy_from_slice(&best);
        if guard && !summaries.is_empty() {
            self.guard_contact(&history, &summaries, params, ws, &mut curves);
        }
        StageFit { curves, stopped }
    }

    /// The contact guard: replaces the kept iterate in `params` (and `curves.best`) by the best
    /// iterate of `history`, under the selection objective, whose contact plausibility (measured
    /// as the evaluation does, [`Problem::plausibility`] with the exact object) is at least the
    /// start's (entry 0) for every hand; the start itself always qualifies.
    fn guard_contact(
        &self,
        history: &[f64],
        summaries: &[LossTerms],
        params: &mut [f64],
        ws: &mut Workspace,
        curves: &mut LossCurves,
    ) {
        let n = params.len();
        let exact = ExactObject::new(self.object);
        let exact = exact.as_ref();
        let start = self.plausibility(&history[..n], ws, exact);
        let passes = |p: &[f64], ws: &mut Workspace| {
            self.plausibility(p, ws, exact).iter().zip(&start).all(|(a, b)| a >= b)
        };
        if passes(params, ws) {
            return;
        }
        let mut order: Vec<usize> =
            (1..summaries.len()).filter(|&t| summaries[t].total.is_finite()).collect();
        order.sort_by(|&a, &b| summaries[a].total.total_cmp(&summaries[b].total));
        let mut chosen = 0;
        for t in order {
            if summaries[t].total >= summaries[0].total {
                break;
            }
            if passes(&history[t * n..(t + 1) * n], ws) {
                chosen = t;
                break;
            }
        }
        let kept = summaries[chosen].total;
        curves.guard_rejected = summaries.iter().filter(|s| s.total < kept).count() as u32;
        params.copy_from_slice(&history[chosen * n..(chosen + 1) * n]);
        curves.best = summaries[chosen];
        curves.best_iteration = chosen;
    }
}
