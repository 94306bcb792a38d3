//! Stage 7, contact association (paper §3.3, S2.5 "Contact association").
//!
//! A hand of the bundle is in contact with the object when
//! 1. its HOI-DETR link says so (`HandEntry::contact`), and
//! 2. its box overlaps at least `min_overlap_px` pixels of the amodal mask S_a — the paper's
//!    geometric backstop against a hand manipulating another object. A pixel counts when its
//!    centre `(x + ½, y + ½)` lies in the box `[x0, x1) × [y0, y1)`.
//!
//! The side of each hand is the one hand assembly assigned it to (the projected SMPL-H hand it
//! overlaps), not the bundle's stated side. A hand hand assembly did not fit is never in contact.
//! No contacting hand at all is not an error: later stages then leave the object where the
//! silhouette stage put it, and a warning says so.

use super::config::ContactConfig;
use super::hands::HandsOutput;
use super::{StageId, Warning};
use crate::body::Side;
use crate::io::manifest::HandEntry;
use crate::raster::{Mask, PixelBox};

/// The contact decision for one hand of the bundle.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct HandContact {
    /// Index of the hand in the bundle's `hands`.
    pub entry: usize,
    /// The body hand it was assembled onto (the bundle's stated side when it was not assembled).
    pub side: Side,
    /// The detector's HOI link.
    pub link: bool,
    /// Pixels of S_a whose centres lie in the hand box.
    pub overlap_px: u32,
    pub in_contact: bool,
    /// Why a hand is not in contact (`None` when it is).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Stage 7's output: one decision per bundle hand, in bundle order.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ContactOutput {
    pub hands: Vec<HandContact>,
}

impl ContactOutput {
    /// The hands in contact, in bundle order.
    pub fn contacting(&self) -> impl Iterator<Item = &HandContact> {
        self.hands.iter().filter(|h| h.in_contact)
    }

    /// Number of hands in contact.
    pub fn num_contacting(&self) -> usize {
        self.contacting().count()
    }
}

/// The pixels whose centres lie in `bbox = [x0, y0, x1, y1]` (`x0 ≤ x + ½ < x1`, likewise y),
/// clipped to a `width × height` image; `None` when that is empty or the box is not finite.
pub fn box_pixels(bbox: [f64; 4], width: u32, height: u32) -> Option<PixelBox> {
    if bbox.iter().any(|v| !v.is_finite()) {
        return None;
    }
    // x + ½ ≥ x0 ⇔ x ≥ ⌈x0 − ½⌉; x + ½ < x1 ⇔ x < ⌈x1 − ½⌉.
    let lo = |v: f64, n: u32| (v - 0.5).ceil().clamp(0.0, f64::from(n)) as u32;
    let (x0, x1) = (lo(bbox[0], width), lo(bbox[2], width));
    let (y0, y1) = (lo(bbox[1], height), lo(bbox[3], height));
    (x0 < x1 && y0 < y1).then_some(PixelBox { x0, y0, x1, y1 })
}

/// Set pixels of `mask` whose centres lie in `bbox`.
pub fn box_overlap_px(mask: &Mask, bbox: [f64; 4]) -> u32 {
    let Some(b) = box_pixels(bbox, mask.width, mask.height) else { return 0 };
    let mut n = 0;
    for y in b.y0..b.y1 {
        for x in b.x0..b.x1 {
            n += u32::from(mask.get(x, y));
        }
    }
    n
}

/// Runs the stage on the bundle's hands, the assembled hands and S_a.
pub fn associate_contacts(
    hands: &[HandEntry],
    assembled: &HandsOutput,
    amodal: &Mask,
    config: &ContactConfig,
    warnings: &mut Vec<Warning>,
) -> ContactOutput {
    let mut warn = |message: String| warnings.push(Warning { stage: StageId::Contact, message });
    if amodal.data.len() != amodal.width as usize * amodal.height as usize {
        warn(format!(
            "S_a holds {} pixels but claims {}×{}: no hand can be checked against it",
            amodal.data.len(),
            amodal.width,
            amodal.height
        ));
    }
    let mask_ok = amodal.data.len() == amodal.width as usize * amodal.height as usize;
    let mut out = Vec::with_capacity(hands.len());
    for (entry, hand) in hands.iter().enumerate() {
        let fitted = assembled.hands.iter().find(|a| a.entry == entry);
        let side = fitted.map_or(Side::from(hand.side), |a| a.side);
        let overlap_px = if mask_ok { box_overlap_px(amodal, hand.bbox) } else { 0 };
        let reason = if !hand.contact {
            Some("no HOI link".to_owned())
        } else if fitted.is_none() {
            let r = "linked, but hand assembly did not fit it onto a body hand".to_owned();
            warn(format!("hand {entry} ({}): {r}", side.name()));
            Some(r)
        } else if overlap_px < config.min_overlap_px {
            let r = format!(
                "link demoted, its box overlaps only {overlap_px} px of S_a (needs {})",
                config.min_overlap_px
            );
            warn(format!("hand {entry} ({}): {r}", side.name()));
            Some(r)
        } else {
            None
        };
        out.push(HandContact {
            entry,
            side,
            link: hand.contact,
            overlap_px,
            in_contact: reason.is_none(),
            reason,
        });
    }
    let output = ContactOutput { hands: out };
    if output.num_contacting() == 0 {
        warn(format!(
            "no hand is in contact ({} hand(s) in the bundle): the object will not be seated on a hand",
            hands.len()
        ));
    }
    output
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::body::BodyPose;
    use crate::io::manifest::{HandSide, ManoEntry};
    use crate::pipeline::AssembledHand;

    fn entry(side: HandSide, bbox: [f64; 4], contact: bool) -> HandEntry {
        HandEntry {
            side,
            bbox,
            contact,
            object_box: None,
            mano: ManoEntry { global_orient: [0.0; 3], hand_pose: vec![[0.0; 3]; 15] },
            keypoints_2d: vec![[0.0; 3]; 21],
        }
    }

    fn assembled(sides: &[Side]) -> HandsOutput {
        HandsOutput {
            pose: BodyPose::default(),
            hands: sides
                .iter()
                .enumerate()
                .map(|(entry, &side)| AssembledHand {
                    entry,
                    side,
                    box_iou: 0.5,
                    wrist_error_px: [0.0; 2],
                    finger_rms_px: [0.0; 2],
                })
                .collect(),
        }
    }

    /// A 100 × 80 mask with the block `[40, 60) × [30, 50)` set (400 px).
    fn block_mask() -> Mask {
        let mut m = Mask::empty(100, 80);
        for y in 30..50 {
            for x in 40..60 {
                m.data[y * 100 + x] = true;
            }
        }
        m
    }

    #[test]
    fn box_pixels_use_pixel_centres_and_clip() {
        assert_eq!(box_pixels([0.0, 0.0, 2.0, 1.0], 10, 10), Some(PixelBox { x0: 0, y0: 0, x1: 2, y1: 1 }));
        // Centres 0.5 and 1.5: a box [0.6, 1.5) holds none of them, [0.5, 1.6) holds both.
        assert_eq!(box_pixels([0.6, 0.0, 1.5, 1.0], 10, 10), None);
        assert_eq!(box_pixels([0.5, 0.0, 1.6, 1.0], 10, 10), Some(PixelBox { x0: 0, y0: 0, x1: 2, y1: 1 }));
        assert_eq!(
            box_pixels([-50.0, -5.0, 500.0, 3.0], 10, 10),
            Some(PixelBox { x0: 0, y0: 0, x1: 10, y1: 3 })
        );
        assert_eq!(box_pixels([20.0, 20.0, 30.0, 30.0], 10, 10), None, "outside the image");
        assert_eq!(box_pixels([f64::NAN, 0.0, 3.0, 3.0], 10, 10), None);
        assert_eq!(box_overlap_px(&block_mask(), [0.0, 0.0, 100.0, 80.0]), 400);
        assert_eq!(box_overlap_px(&block_mask(), [55.0, 45.0, 70.0, 70.0]), 25);
    }

    #[test]
    fn a_linked_box_over_the_mask_is_kept_and_a_marginal_one_demoted() {
        let mask = block_mask();
        let config = ContactConfig::default();
        let hands = [
            // Over the block: 20 × 10 = 200 px.
            entry(HandSide::Right, [40.0, 40.0, 60.0, 60.0], true),
            // A corner of 4 × 6 = 24 px < 25.
            entry(HandSide::Left, [56.0, 44.0, 70.0, 70.0], true),
        ];
        // Hand assembly swapped the sides: its decision is the one reported.
        let mut warnings = Vec::new();
        let out =
            associate_contacts(&hands, &assembled(&[Side::Left, Side::Right]), &mask, &config, &mut warnings);
        assert_eq!(out.hands.len(), 2);
        let (a, b) = (&out.hands[0], &out.hands[1]);
        assert_eq!((a.entry, a.side, a.link, a.overlap_px, a.in_contact), (0, Side::Left, true, 200, true));
        assert_eq!(a.reason, None);
        assert_eq!((b.entry, b.side, b.overlap_px, b.in_contact), (1, Side::Right, 24, false));
        assert!(b.reason.as_deref().unwrap().contains("demoted"), "{:?}", b.reason);
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert_eq!(warnings[0].stage, StageId::Contact);
        assert_eq!(
            warnings[0].message,
            "hand 1 (right): link demoted, its box overlaps only 24 px of S_a (needs 25)"
        );
        assert_eq!(out.num_contacting(), 1);
        assert_eq!(out.contacting().next().unwrap().entry, 0);
        // 25 px exactly is enough.
        let edge = [entry(HandSide::Right, [55.0, 45.0, 70.0, 70.0], true)];
        let out = associate_contacts(&edge, &assembled(&[Side::Right]), &mask, &config, &mut Vec::new());
        assert!(out.hands[0].in_contact && out.hands[0].overlap_px == 25);
        let json = serde_json::to_value(&out).unwrap();
        assert_eq!(json["hands"][0]["side"], "right");
        assert_eq!(json["hands"][0]["in_contact"], true);
    }

    #[test]
    fn an_unlinked_hand_is_never_in_contact_and_none_is_a_warning_not_an_error() {
        let mask = block_mask();
        let hands = [entry(HandSide::Right, [0.0, 0.0, 100.0, 80.0], false)];
        let mut warnings = Vec::new();
        let out = associate_contacts(
            &hands,
            &assembled(&[Side::Right]),
            &mask,
            &ContactConfig::default(),
            &mut warnings,
        );
        let h = &out.hands[0];
        assert_eq!((h.link, h.overlap_px, h.in_contact), (false, 400, false));
        assert_eq!(h.reason.as_deref(), Some("no HOI link"));
        assert_eq!(warnings.len(), 1);
        assert!(warnings[0].message.contains("no hand is in contact"), "{warnings:?}");
    }

    #[test]
    fn bad_input_does_not_panic() {
        let config = ContactConfig::default();
        let mut warnings = Vec::new();
        // Empty mask, a box outside the image, a non-finite box, a hand assembly skipped.
        let hands = [
            entry(HandSide::Right, [10.0, 10.0, 50.0, 50.0], true),
            entry(HandSide::Left, [500.0, 500.0, 900.0, 900.0], true),
            entry(HandSide::Left, [f64::NAN, 0.0, f64::INFINITY, 10.0], true),
        ];
        let out = associate_contacts(
            &hands,
            &assembled(&[Side::Right, Side::Left]),
            &Mask::empty(100, 80),
            &config,
            &mut warnings,
        );
        assert_eq!(out.num_contacting(), 0);
        assert!(out.hands.iter().all(|h| h.overlap_px == 0));
        assert!(out.hands[2].reason.as_deref().unwrap().contains("hand assembly"));
        assert_eq!(out.hands[2].side, Side::Left, "the stated side when not assembled");
        assert_eq!(warnings.len(), 4, "{warnings:?}");
        // A mask whose data does not match its size.
        let broken = Mask { width: 100, height: 80, data: vec![true; 10] };
        let mut warnings = Vec::new();
        let out =
            associate_contacts(&hands[..1], &assembled(&[Side::Right]), &broken, &config, &mut warnings);
        assert!(!out.hands[0].in_contact);
        assert!(warnings.iter().any(|w| w.message.contains("S_a holds 10 pixels")), "{warnings:?}");
        // No hands at all.
        let out = associate_contacts(&[], &assembled(&[]), &block_mask(), &config, &mut Vec::new());
        assert!(out.hands.is_empty());
    }
}
