//! WiLoR-mini's `predict()` output saved as JSON (or pickled, through [`super::pickle`]): a list
//! with one object per detected hand.
//!
//! What it holds is read off warmshao/WiLoR-mini
//! `wilor_mini/pipelines/wilor_hand_pose3d_estimation_pipeline.py` (`predict`):
//! - `hand_bbox`: `[x1, y1, x2, y2]`, full-image pixels (the YOLO detector's box);
//! - `is_right`: the detector's class as a float, `1.0` right and `0.0` left (a bool is taken too);
//! - `wilor_preds`: the network outputs with a batch dimension of 1 — `global_orient (1,1,3)` and
//!   `hand_pose (1,15,3)` axis-angle (`wilor_mini/models/wilor.py` converts WiLoR's rotation
//!   matrices with `roma.rotmat_to_rotvec`), `betas (1,10)`, `pred_cam (1,3)`, `pred_cam_t_full
//!   (1,3)`, `scaled_focal_length`, `pred_keypoints_2d (1,21,2)`, `pred_keypoints_3d`,
//!   `pred_vertices`.
//!
//! Conventions, and why each value goes into the bundle as it is:
//! - Left hands are predicted on a mirrored crop, and `predict` undoes the mirror before returning
//!   (`global_orient` and `hand_pose` get their y and z components negated, `pred_keypoints_3d`
//!   and `pred_vertices` their x), so a left hand's parameters are already those of a left MANO
//!   hand in the camera frame: copied, not mirrored again.
//! - `hand_pose` is relative to MANO's flat hand: the MANO layer is called with rotation matrices
//!   (`pose2rot=False`), which skips the mean-pose offset, as the bundle's finger rotations are.
//! - `global_orient` is in the camera frame of the full image (OpenCV axes), as the bundle's.
//! - `pred_keypoints_2d` are full-image pixels: `predict` projects `pred_keypoints_3d` with its
//!   own focal length (`scaled_focal_length = 5000 / 256 · max(W, H)`) about the image centre, in
//!   MANO's joint order remapped to OpenPose's (`mano_wrapper.py`, `mano_to_openpose`), the
//!   bundle's order. That focal length is WiLoR's, not the photo's camera, and is not used.
//! - WiLoR-mini gives no keypoint confidence: every keypoint gets [`KEYPOINT_CONFIDENCE`] (the
//!   wrist refit then weighs the 21 keypoints equally).
//!
//! Every key and shape is checked; an error names the hand (`[i]`) and the key
//! (`[0].wilor_preds.hand_pose`).

use serde_json::Value;

/// The confidence written for every keypoint (WiLoR-mini has none).
pub const KEYPOINT_CONFIDENCE: f64 = 1.0;

/// One hand as WiLoR-mini describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct WilorHand {
    pub is_right: bool,
    pub bbox: [f64; 4],
    pub global_orient: [f64; 3],
    pub hand_pose: Vec<[f64; 3]>,
    /// 21 `[x, y]`, OpenPose order, full-image pixels.
    pub keypoints_2d: Vec<[f64; 2]>,
}

/// A problem at one field (`[0].wilor_preds.hand_pose`).
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub problem: String,
}

fn field_err(field: &str, problem: impl Into<String>) -> FieldError {
    FieldError { field: field.to_owned(), problem: problem.into() }
}

/// A nested JSON list of numbers as (shape, values); strings `"NaN"`/`"Infinity"` (Python's bare
/// literals, quoted before parsing) are reported as non-finite.
pub fn nested(field: &str, v: &Value) -> Result<(Vec<usize>, Vec<f64>), FieldError> {
    fn walk(
        field: &str,
        v: &Value,
        depth: usize,
        shape: &mut Vec<usize>,
        out: &mut Vec<f64>,
    ) -> Result<(), FieldError> {
        match v {
            Value::Number(n) => {
                if depth != shape.len() {
                    return Err(field_err(field, "is a ragged array (lists of different depths)"));
                }
                out.push(n.as_f64().ok_or_else(|| field_err(field, "holds a number out of range"))?);
                Ok(())
            }
            Value::String(s) if matches!(s.as_str(), "NaN" | "Infinity" | "-Infinity") => {
                Err(field_err(field, format!("must be finite, got {s}")))
            }
            Value::Array(items) => {
                if depth == shape.len() {
                    if !out.is_empty() {
                        return Err(field_err(field, "is a ragged array (lists of different depths)"));
                    }
                    shape.push(items.len());
                } else if shape.get(depth) != Some(&items.len()) {
                    return Err(field_err(field, "is a ragged array (lists of different lengths)"));
                }
                if depth > 8 {
                    return Err(field_err(field, "nests too deeply"));
                }
                items.iter().try_for_each(|item| walk(field, item, depth + 1, shape, out))
            }
            other => Err(field_err(field, format!("must be numbers, got {}", kind(other)))),
        }
    }
    let (mut shape, mut out) = (Vec::new(), Vec::new());
    walk(field, v, 0, &mut shape, &mut out)?;
    if out.len() != shape.iter().product::<usize>() {
        return Err(field_err(field, "is a ragged array"));
    }
    Ok((shape, out))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a bool",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

/// `shape` without leading 1s.
fn squeezed(shape: &[usize]) -> &[usize] {
    &shape[shape.iter().position(|&d| d != 1).unwrap_or(shape.len())..]
}

/// The values of `v` (a nested list) when its shape is `want` up to leading 1s.
fn shaped(field: &str, v: &Value, want: &[usize], described: &str) -> Result<Vec<f64>, FieldError> {
    let (shape, values) = nested(field, v)?;
    if squeezed(&shape) != squeezed(want) {
        let hint = if squeezed(&shape).ends_with(&[3, 3]) {
            " (these look like rotation matrices: official WiLoR/HaMeR output; convert them to axis-angle, \
             or use WiLoR-mini's predict())"
        } else {
            ""
        };
        return Err(field_err(field, format!("must have shape {described}, got {shape:?}{hint}")));
    }
    if let Some(i) = values.iter().position(|x| !x.is_finite()) {
        return Err(field_err(field, format!("must be finite, got {} at flat index {i}", values[i])));
    }
    Ok(values)
}

fn get<'a>(obj: &'a serde_json::Map<String, Value>, at: &str, key: &str) -> Result<&'a Value, FieldError> {
    obj.get(key).ok_or_else(|| {
        let keys: Vec<&String> = obj.keys().collect();
        field_err(&format!("{at}.{key}"), format!("missing (the object has {keys:?})"))
    })
}

/// Parses WiLoR-mini's list of hands from JSON text.
pub fn parse_wilor_json(text: &str) -> Result<Vec<WilorHand>, FieldError> {
    let quoted = crate::io::bundle::quote_non_finite_literals(text);
    let v: Value =
        serde_json::from_str(&quoted).map_err(|e| field_err("", format!("not valid JSON: {e}")))?;
    parse_wilor_value(&v)
}

/// Parses WiLoR-mini's list of hands from its JSON value (or a pickle's, [`super::pickle`]).
pub fn parse_wilor_value(v: &Value) -> Result<Vec<WilorHand>, FieldError> {
    let list = match v {
        Value::Array(list) => list,
        other => {
            return Err(field_err(
                "",
                format!(
                    "must be a list with one object per hand (WiLoR-mini's predict() output), got {}",
                    kind(other)
                ),
            ));
        }
    };
    let mut hands = Vec::with_capacity(list.len());
    for (i, h) in list.iter().enumerate() {
        let at = format!("[{i}]");
        let obj =
            h.as_object().ok_or_else(|| field_err(&at, format!("must be an object, got {}", kind(h))))?;
        let bbox = shaped(&format!("{at}.hand_bbox"), get(obj, &at, "hand_bbox")?, &[4], "(4,)")?;
        let is_right = match get(obj, &at, "is_right")? {
            Value::Bool(b) => *b,
            Value::Number(n) => match n.as_f64() {
                Some(0.0) => false,
                Some(1.0) => true,
                _ => {
                    return Err(field_err(
                        &format!("{at}.is_right"),
                        format!("must be 0 or 1 (or a bool), got {n}"),
                    ));
                }
            },
            other => {
                return Err(field_err(
                    &format!("{at}.is_right"),
                    format!("must be 0 or 1 (or a bool), got {}", kind(other)),
                ));
            }
        };
        let preds_at = format!("{at}.wilor_preds");
        let preds = get(obj, &at, "wilor_preds")?;
        let preds = preds.as_object().ok_or_else(|| {
            field_err(
                &preds_at,
                format!(
                    "must be an object, got {} (a hand the detector found but WiLoR did not fit?)",
                    kind(preds)
                ),
            )
        })?;
        let go = shaped(
            &format!("{preds_at}.global_orient"),
            get(preds, &preds_at, "global_orient")?,
            &[1, 1, 3],
            "(1,1,3)",
        )?;
        let hp = shaped(
            &format!("{preds_at}.hand_pose"),
            get(preds, &preds_at, "hand_pose")?,
            &[1, 15, 3],
            "(1,15,3)",
        )?;
        let kp = shaped(
            &format!("{preds_at}.pred_keypoints_2d"),
            get(preds, &preds_at, "pred_keypoints_2d")?,
            &[1, 21, 2],
            "(1,21,2)",
        )?;
        hands.push(WilorHand {
            is_right,
            bbox: [bbox[0], bbox[1], bbox[2], bbox[3]],
            global_orient: [go[0], go[1], go[2]],
            hand_pose: hp.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            keypoints_2d: kp.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
        });
    }
    Ok(hands)
}

/// How to turn WiLoR-mini's pickled output into the JSON this reads: the message of a `.pkl`
/// the pickle reader cannot take.
pub const PICKLE_TO_JSON: &str = "import json, pickle, numpy as np\n\
    hands = pickle.load(open('wilor.pkl', 'rb'))\n\
    json.dump(hands, open('wilor.json', 'w'), default=lambda a: a.tolist() if isinstance(a, np.ndarray) else float(a))";

#[cfg(test)]
mod tests {
    use super::*;

    fn hand(is_right: &str, hand_pose: &str) -> String {
        let kp: Vec<String> = (0..21).map(|i| format!("[{}, {}]", 100 + i, 200 + i)).collect();
        format!(
            r#"{{"hand_bbox": [10.5, 20, 60, 80], "is_right": {is_right}, "wilor_preds": {{
                "global_orient": [[[0.1, 0.2, 0.3]]], "hand_pose": {hand_pose},
                "betas": [[0,0,0,0,0,0,0,0,0,0]], "scaled_focal_length": 12500.0,
                "pred_keypoints_2d": [[{}]]}}}}"#,
            kp.join(", ")
        )
    }

    fn pose15() -> String {
        let j: Vec<String> = (0..15).map(|i| format!("[0, 0, {}]", i as f64 / 10.0)).collect();
        format!("[[{}]]", j.join(", "))
    }

    #[test]
    fn hands_read_with_float_or_bool_sides() {
        let text = format!("[{}, {}]", hand("1.0", &pose15()), hand("false", &pose15()));
        let hands = parse_wilor_json(&text).unwrap();
        assert_eq!(hands.len(), 2);
        assert!(hands[0].is_right && !hands[1].is_right);
        assert_eq!(hands[0].bbox, [10.5, 20.0, 60.0, 80.0]);
        assert_eq!(hands[0].hand_pose[14], [0.0, 0.0, 1.4]);
        assert_eq!(hands[0].keypoints_2d[20], [120.0, 220.0]);
    }

    #[test]
    fn wrong_shapes_missing_keys_and_nan_name_the_field() {
        let short = pose15().replacen("[0, 0, 0], ", "", 1);
        let e = parse_wilor_json(&format!("[{}]", hand("1.0", &short))).unwrap_err();
        assert_eq!(e.field, "[0].wilor_preds.hand_pose");
        assert!(e.problem.contains("(1,15,3)") && e.problem.contains("[1, 14, 3]"), "{e:?}");
        let nan = pose15().replacen("[0, 0, 0]", "[NaN, 0, 0]", 1);
        let e = parse_wilor_json(&format!("[{}]", hand("1.0", &nan))).unwrap_err();
        assert!(e.field == "[0].wilor_preds.hand_pose" && e.problem.contains("finite"), "{e:?}");
        let e = parse_wilor_json(&format!("[{}]", hand("1.0", &pose15()).replace("\"is_right\": 1.0, ", "")))
            .unwrap_err();
        assert_eq!(e.field, "[0].is_right");
        let e = parse_wilor_json(&format!("[{}]", hand("0.5", &pose15()))).unwrap_err();
        assert_eq!(e.field, "[0].is_right");
        let rotmats = format!("[[{}]]", vec!["[[1,0,0],[0,1,0],[0,0,1]]"; 15].join(", "));
        let e = parse_wilor_json(&format!("[{}]", hand("1.0", &rotmats))).unwrap_err();
        assert!(e.problem.contains("rotation matrices"), "{e:?}");
        assert!(parse_wilor_json("{}").unwrap_err().problem.contains("list"));
    }
}
