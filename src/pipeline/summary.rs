//! Each stage output's one-line summary, as `grasphoi run` prints it beside the stage's time.
//!
//! Written against the typed outputs, not their JSON, so a renamed or removed field is a compile
//! error here rather than a silent `NaN` on the command line. [`super::run::run_stages`] stores
//! the summary in the stage's [`super::StageRecord`].

use super::amodal::AmodalOutput;
use super::contact::ContactOutput;
use super::depth::DepthGauge;
use super::evaluate::MetricsOutput;
use super::hands::HandsOutput;
use super::pairs::PairsOutput;
use super::pose::{PoseOutput, PoseSource};
use super::refine::RefineOutput;
use super::scale::ScaleOutput;
use super::seat::SeatOutput;
use super::silhouette::SilhouetteOutput;

/// A stage output that can say what it decided in one line.
pub trait StageSummary {
    fn summary(&self) -> String;
}

impl StageSummary for DepthGauge {
    fn summary(&self) -> String {
        format!("γ = {:.4} from {} vertices", self.gamma, self.samples)
    }
}

impl StageSummary for HandsOutput {
    fn summary(&self) -> String {
        self.hands
            .iter()
            .map(|h| {
                format!(
                    "{}: wrist {:.1} px, fingers {:.1} px",
                    h.side.name(),
                    h.wrist_error_px[1],
                    h.finger_rms_px[1]
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

impl StageSummary for AmodalOutput {
    fn summary(&self) -> String {
        format!(
            "S_occ {} px, S_a {} px (cutout: {})",
            self.occluder.count(),
            self.amodal.count(),
            self.from_cutout
        )
    }
}

impl StageSummary for ScaleOutput {
    fn summary(&self) -> String {
        format!(
            "s_sph = {:.4} from {} points (fallback: {})",
            self.s_sph, self.points_backprojected, self.fallback
        )
    }
}

impl StageSummary for PoseOutput {
    fn summary(&self) -> String {
        let source = match self.source {
            PoseSource::Bundle => "bundle",
            PoseSource::Registration => "registration",
            PoseSource::MaskCentred => "mask_centred",
        };
        format!("{source} pose, IoU {:.3}", self.iou)
    }
}

impl StageSummary for SilhouetteOutput {
    fn summary(&self) -> String {
        let proxy = self.proxy_faces.map_or(String::new(), |f| format!(", fitted on a {f}-face proxy"));
        format!(
            "IoU {:.3} (reliable: {}), loss {:.1} → {:.1}, scale ×{:.3}{proxy}",
            self.iou, self.reliable, self.loss_start, self.loss_end, self.scale
        )
    }
}

impl StageSummary for ContactOutput {
    fn summary(&self) -> String {
        self.hands
            .iter()
            .map(|h| {
                let state = if h.in_contact { "contact" } else { "no contact" };
                format!("{}: {state} ({} px of S_a)", h.side.name(), h.overlap_px)
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

impl StageSummary for PairsOutput {
    fn summary(&self) -> String {
        self.hands
            .iter()
            .map(|h| {
                let fallback = if h.nearest_surface { " (nearest surface)" } else { "" };
                format!("{}: {} pairs{fallback}", h.side.name(), h.pairs.len())
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

impl StageSummary for SeatOutput {
    fn summary(&self) -> String {
        let mut s = format!(
            "N = {:.4} (c = {:.3}, second pass: {}), max penetration {:.1} mm",
            self.n, self.c, self.second_pass, self.max_penetration_mm
        );
        if let Some(searched) = self.n_searched {
            s += &format!(", N from the edit (the search found {searched:.4})");
        }
        s
    }
}

impl StageSummary for RefineOutput {
    fn summary(&self) -> String {
        format!(
            "loss {:.3e} → {:.3e} in {} iterations, s_o = {:.4}",
            self.fine.start.total, self.fine.best.total, self.iterations, self.object_scale
        )
    }
}

impl StageSummary for MetricsOutput {
    fn summary(&self) -> String {
        let (b, a) = (&self.before, &self.after);
        let mut s = format!(
            "IV {:.2} → {:.2} cm³, PD {:.2} → {:.2} mm, CPP {:.1} → {:.1} %, 2D IoU {:.3}",
            b.iv_cm3, a.iv_cm3, b.pd_mean_mm, a.pd_mean_mm, b.cpp_percent, a.cpp_percent, self.visible_iou
        );
        if let Some(m) = self.body_mpjpe_mm {
            s += &format!(", body MPJPE {m:.1} mm");
        }
        if let Some(o) = &self.object {
            s += &format!(", object sF raw {:.3} / norm {:.3}", o.sf_raw, o.sf_norm);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summaries_state_the_decisions() {
        let g = DepthGauge { gamma: 1.23456, samples: 812, relative_spread: 0.01 };
        assert_eq!(g.summary(), "γ = 1.2346 from 812 vertices");
        let contact = ContactOutput {
            hands: vec![super::super::contact::HandContact {
                entry: 0,
                side: crate::body::Side::Right,
                link: true,
                overlap_px: 412,
                in_contact: true,
                reason: None,
            }],
        };
        assert_eq!(contact.summary(), "right: contact (412 px of S_a)");
    }
}
