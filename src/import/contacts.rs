//! Hand–object contact detections, in two layouts.
//!
//! - **100DOH** (ddshan/hand_object_detector, `demo.py` and `lib/model/utils/matching.py`): a JSON
//!   object `{"hand_dets": [[…], …], "obj_dets": [[…], …]}` holding the detector's arrays. A hand
//!   row is `[x1, y1, x2, y2, score, state, magnitude, dx, dy, lr]`: `state` 0 no contact, 1 self,
//!   2 other person, 3 portable object, 4 stationary object; `lr` 0 left, 1 right. An object row
//!   starts `[x1, y1, x2, y2, score]`. `filter_object` links a contacting hand (`state > 0`) to the
//!   object box whose centre is nearest the hand centre moved by `10000 · magnitude · (dx, dy)`.
//!   Here a hand is in contact with *the* object when its state is 3 or 4 (touching an object,
//!   not a person), and its linked box is that nearest box.
//! - **HOI-DETR style** (the HICO-DET evaluation format of QPIC/CDN-like detectors): a JSON object
//!   (or a one-element list of them) `{"boxes": [[x1, y1, x2, y2], …], "h_idx": […], "o_idx": […],
//!   "hoi_score": […]}` (optional `hoi_class`): human–object pairs, not hand–object ones. A hand
//!   is in contact with a pair when its box overlaps both the pair's human box and its object box;
//!   the pair of highest score wins, and its object box is the link.
//!
//! A bundle hand (from the hand estimator) takes the detection whose hand box overlaps it most
//! (intersection over union of at least [`MIN_MATCH_IOU`]); a hand no detection matches falls back
//! to the mask rule, and the import says so.

use serde_json::Value;

use super::wilor::{FieldError, nested};

/// Least box IoU for a detection to describe a bundle hand.
pub const MIN_MATCH_IOU: f64 = 0.3;

/// One hand's contact as a detector reports it.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactDetection {
    /// The hand box the detection is about (100DOH: the hand's; HOI-DETR: none, see `human_box`).
    pub hand_box: Option<[f64; 4]>,
    /// HOI-DETR: the human box of the pair.
    pub human_box: Option<[f64; 4]>,
    pub contact: bool,
    pub object_box: Option<[f64; 4]>,
    pub score: f64,
    /// 100DOH's state (0–4), for the notes.
    pub state: Option<u8>,
}

/// The detector's format, for the notes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ContactFormat {
    Doh100,
    HoiDetr,
}

fn field_err(field: &str, problem: impl Into<String>) -> FieldError {
    FieldError { field: field.to_owned(), problem: problem.into() }
}

fn rows(field: &str, v: &Value, min_cols: usize) -> Result<Vec<Vec<f64>>, FieldError> {
    if v.is_null() {
        return Ok(Vec::new());
    }
    let (shape, values) = nested(field, v)?;
    match shape[..] {
        [0] | [] if values.is_empty() => Ok(Vec::new()),
        [n, c] if c >= min_cols => {
            if let Some(i) = values.iter().position(|x| !x.is_finite()) {
                return Err(field_err(field, format!("row {}: must be finite", i / c)));
            }
            Ok(values.chunks_exact(c).take(n).map(<[f64]>::to_vec).collect())
        }
        _ => Err(field_err(
            field,
            format!("must be an N×{min_cols} (or wider) array of rows, got shape {shape:?}"),
        )),
    }
}

fn centre(b: &[f64]) -> [f64; 2] {
    [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0]
}

fn boxed(r: &[f64]) -> [f64; 4] {
    [r[0], r[1], r[2], r[3]]
}

/// Parses a contact file's JSON text.
pub fn parse_contacts(text: &str) -> Result<(ContactFormat, Vec<ContactDetection>), FieldError> {
    let quoted = crate::io::bundle::quote_non_finite_literals(text);
    let v: Value =
        serde_json::from_str(&quoted).map_err(|e| field_err("", format!("not valid JSON: {e}")))?;
    let v = match &v {
        Value::Array(list) if list.len() == 1 => &list[0],
        _ => &v,
    };
    let Some(obj) = v.as_object() else {
        return Err(field_err(
            "",
            "must be a JSON object: 100DOH {hand_dets, obj_dets} or HOI-DETR {boxes, h_idx, o_idx}",
        ));
    };
    if obj.contains_key("hand_dets") {
        let hands = rows("hand_dets", &obj["hand_dets"], 10)?;
        let objects = rows("obj_dets", obj.get("obj_dets").unwrap_or(&Value::Null), 4)?;
        let mut out = Vec::with_capacity(hands.len());
        for (i, h) in hands.iter().enumerate() {
            let state = h[5];
            if !(0.0..=4.0).contains(&state) || state.fract() != 0.0 {
                return Err(field_err(
                    &format!("hand_dets[{i}][5]"),
                    format!("a contact state must be 0 to 4, got {state}"),
                ));
            }
            let state = state as u8;
            // matching.py's filter_object: the object centre nearest the offset point.
            let object_box = (state > 0).then(|| {
                let c = centre(h);
                let p = [c[0] + h[6] * 10000.0 * h[7], c[1] + h[6] * 10000.0 * h[8]];
                objects
                    .iter()
                    .map(|o| {
                        let oc = centre(o);
                        ((oc[0] - p[0]).powi(2) + (oc[1] - p[1]).powi(2), boxed(o))
                    })
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, b)| b)
            });
            out.push(ContactDetection {
                hand_box: Some(boxed(h)),
                human_box: None,
                contact: matches!(state, 3 | 4),
                object_box: object_box.flatten(),
                score: h[4],
                state: Some(state),
            });
        }
        return Ok((ContactFormat::Doh100, out));
    }
    if obj.contains_key("boxes") {
        let boxes = rows("boxes", &obj["boxes"], 4)?;
        let index = |key: &str| -> Result<Vec<usize>, FieldError> {
            let (shape, values) = nested(
                key,
                obj.get(key)
                    .ok_or_else(|| field_err(key, "missing (HOI-DETR pairs need h_idx and o_idx)"))?,
            )?;
            if shape.len() > 1 {
                return Err(field_err(key, format!("must be a list of box indices, got shape {shape:?}")));
            }
            values
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    if x >= 0.0 && x.fract() == 0.0 && (x as usize) < boxes.len() {
                        Ok(x as usize)
                    } else {
                        Err(field_err(
                            &format!("{key}[{i}]"),
                            format!("must index one of the {} boxes, got {x}", boxes.len()),
                        ))
                    }
                })
                .collect()
        };
        let (h_idx, o_idx) = (index("h_idx")?, index("o_idx")?);
        if h_idx.len() != o_idx.len() {
            return Err(field_err(
                "o_idx",
                format!("has {} pairs but h_idx has {}", o_idx.len(), h_idx.len()),
            ));
        }
        let scores = match obj.get("hoi_score") {
            Some(v) => {
                let (_, s) = nested("hoi_score", v)?;
                if s.len() != h_idx.len() {
                    return Err(field_err(
                        "hoi_score",
                        format!("has {} scores for {} pairs", s.len(), h_idx.len()),
                    ));
                }
                s
            }
            None => vec![1.0; h_idx.len()],
        };
        let out = h_idx
            .iter()
            .zip(&o_idx)
            .zip(&scores)
            .map(|((&h, &o), &score)| ContactDetection {
                hand_box: None,
                human_box: Some(boxed(&boxes[h])),
                contact: true,
                object_box: Some(boxed(&boxes[o])),
                score,
                state: None,
            })
            .collect();
        return Ok((ContactFormat::HoiDetr, out));
    }
    let keys: Vec<&String> = obj.keys().collect();
    Err(field_err(
        "",
        format!(
            "neither 100DOH (hand_dets, obj_dets) nor HOI-DETR (boxes, h_idx, o_idx): the object has {keys:?}"
        ),
    ))
}

/// Intersection over union of two boxes `[x0, y0, x1, y1]`.
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let inter = intersection(a, b);
    let area = |x: [f64; 4]| (x[2] - x[0]).max(0.0) * (x[3] - x[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn intersection(a: [f64; 4], b: [f64; 4]) -> f64 {
    (a[2].min(b[2]) - a[0].max(b[0])).max(0.0) * (a[3].min(b[3]) - a[1].max(b[1])).max(0.0)
}

/// The detection that describes the hand of box `hand`: 100DOH's best-overlapping hand box (IoU
/// at least [`MIN_MATCH_IOU`]); for HOI-DETR pairs, the highest-scoring pair whose human box and
/// object box both overlap the hand box. `None` when nothing matches.
pub fn match_hand(
    format: ContactFormat,
    detections: &[ContactDetection],
    hand: [f64; 4],
) -> Option<&ContactDetection> {
    match format {
        ContactFormat::Doh100 => detections
            .iter()
            .filter_map(|d| d.hand_box.map(|b| (iou(b, hand), d)))
            .filter(|(o, _)| *o >= MIN_MATCH_IOU)
            .max_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, d)| d),
        ContactFormat::HoiDetr => detections
            .iter()
            .filter(|d| {
                d.human_box.is_some_and(|h| intersection(h, hand) > 0.0)
                    && d.object_box.is_some_and(|o| intersection(o, hand) > 0.0)
            })
            .max_by(|a, b| a.score.total_cmp(&b.score)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doh100_rows_link_the_object_the_offset_points_at() {
        // Hand at centre (50, 50); offset 10000 · 0.003 · (1, 0) = 30 px right: the box centred
        // at (80, 50) is nearer than the one at (20, 50).
        let text = r#"{"hand_dets": [[40, 40, 60, 60, 0.99, 3, 0.003, 1.0, 0.0, 1],
                                     [200, 200, 220, 220, 0.9, 0, 0, 0, 0, 0]],
                       "obj_dets": [[10, 40, 30, 60, 0.9], [70, 40, 90, 60, 0.8]]}"#;
        let (format, dets) = parse_contacts(text).unwrap();
        assert_eq!(format, ContactFormat::Doh100);
        assert!(dets[0].contact && !dets[1].contact);
        assert_eq!(dets[0].object_box, Some([70.0, 40.0, 90.0, 60.0]));
        assert_eq!(dets[1].object_box, None);
        let m = match_hand(format, &dets, [42.0, 41.0, 61.0, 62.0]).unwrap();
        assert_eq!(m.state, Some(3));
        assert!(match_hand(format, &dets, [500.0, 500.0, 510.0, 510.0]).is_none());
        // State 1 (self contact) is not contact with an object.
        let own = text.replace("0.99, 3,", "0.99, 1,");
        assert!(!parse_contacts(&own).unwrap().1[0].contact);
        let bad = text.replace("0.99, 3,", "0.99, 7,");
        assert_eq!(parse_contacts(&bad).unwrap_err().field, "hand_dets[0][5]");
    }

    #[test]
    fn hoi_detr_pairs_match_hands_inside_the_human_and_on_the_object() {
        let text = r#"[{"boxes": [[0, 0, 100, 200], [60, 50, 90, 80], [300, 300, 310, 310]],
                        "h_idx": [0, 0], "o_idx": [1, 2], "hoi_score": [0.7, 0.9], "hoi_class": [1, 2]}]"#;
        let (format, dets) = parse_contacts(text).unwrap();
        assert_eq!((format, dets.len()), (ContactFormat::HoiDetr, 2));
        let m = match_hand(format, &dets, [50.0, 40.0, 70.0, 60.0]).unwrap();
        assert_eq!(m.object_box, Some([60.0, 50.0, 90.0, 80.0]));
        let e = parse_contacts(&text.replace("\"o_idx\": [1, 2]", "\"o_idx\": [1, 5]")).unwrap_err();
        assert_eq!(e.field, "o_idx[1]");
    }
}
