//! Body parameters from an `.npz`, in the two layouts users have.
//!
//! - SMPL-X / SMPL-H parameters, as SMPLify-X, MHR's SMPL conversion (`tools/mhr_smpl_conversion/`)
//!   and `grasphoi run`'s `result_params.npz` write them: `global_orient (1,3)`, `body_pose (1,63)`
//!   (21 joints: SMPL-X's body joints 1–21 are SMPL-H's, so they are copied as they are),
//!   `transl (1,3)`, optional `betas (1,B)`, optional `left_hand_pose`/`right_hand_pose (1,45)`.
//!   Leading batch dimensions of 1 may be left out (`(3,)`, `(63,)`), and `body_pose` may be
//!   `(1,21,3)`. Hand poses are not used (the fingers come from the hand estimator, `--hands`) and
//!   are reported; so is every other key (`jaw_pose`, `expression`, an object's keys).
//! - AMASS (eth-ait/aitviewer `examples/load_AMASS.py`): `poses (N,156)` — root 0–2, 21 body joints
//!   3–65, the two hands after — `trans (N,3)`, `betas (B,)`, one frame chosen by `--frame K`
//!   (required when `N > 1`).
//!
//! Arrays may be float32 or float64; any other dtype, a wrong shape, a missing key or a non-finite
//! value is an error naming the file and the key.

use std::path::Path;

use ndarray::ArrayD;

use crate::input::npy::{NpyError, NpzArchive};

/// The body parameters read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct BodyParams {
    pub global_orient: [f64; 3],
    /// The 21 body joints after the pelvis.
    pub body_pose: Vec<[f64; 3]>,
    pub transl: [f64; 3],
    pub betas: Vec<f64>,
    /// `"smplx"` (parameter keys) or `"amass"` (a sequence), and the frame used.
    pub layout: &'static str,
    pub frame: Option<usize>,
    /// Keys present but not used, for the import's notes.
    pub ignored_keys: Vec<String>,
}

/// A problem with one key of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyError {
    pub key: String,
    pub problem: String,
}

fn key_err(key: &str, problem: impl Into<String>) -> KeyError {
    KeyError { key: key.to_owned(), problem: problem.into() }
}

/// Reads array `key` as f64, from float32 or float64.
fn array<R: std::io::Read + std::io::Seek>(
    npz: &mut NpzArchive<R>,
    key: &str,
) -> Result<ArrayD<f64>, KeyError> {
    match npz.by_name::<ArrayD<f64>>(key) {
        Ok(a) => Ok(a),
        Err(NpyError::Read(_)) => match npz.by_name::<ArrayD<f32>>(key) {
            Ok(a) => Ok(a.mapv(f64::from)),
            Err(NpyError::Read(e)) => Err(key_err(key, format!("must be a float32 or float64 array: {e}"))),
            Err(e) => Err(key_err(key, e.to_string())),
        },
        Err(e) => Err(key_err(key, e.to_string())),
    }
}

/// The shape without leading 1s, so `(1,63)` and `(63,)` compare equal.
fn squeezed(shape: &[usize]) -> &[usize] {
    let first = shape.iter().position(|&d| d != 1).unwrap_or(shape.len());
    &shape[first..]
}

/// The values of `a` after checking its shape is `want` (up to leading 1s) and each is finite.
fn values(key: &str, a: &ArrayD<f64>, want: &[&[usize]], described: &str) -> Result<Vec<f64>, KeyError> {
    let shape = squeezed(a.shape());
    if !want.iter().any(|w| squeezed(w) == shape) {
        return Err(key_err(key, format!("must have shape {described}, got {:?}", a.shape())));
    }
    let v: Vec<f64> = a.iter().copied().collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(key_err(key, format!("must be finite, got {} at flat index {i}", v[i])));
    }
    Ok(v)
}

fn triples(v: &[f64]) -> Vec<[f64; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Reads the body parameters of the `.npz` at `path`; `frame` picks an AMASS frame.
pub fn read_body_npz(path: &Path, frame: Option<usize>) -> Result<BodyParams, KeyError> {
    let file = crate::input::open_regular(path).map_err(|e| key_err("", format!("cannot read: {e}")))?;
    let mut npz = NpzArchive::new(std::io::BufReader::new(file))
        .map_err(|e| key_err("", format!("not an .npz archive: {e}")))?;
    let names = npz.names().map_err(|e| key_err("", e.to_string()))?;
    let has = |k: &str| names.iter().any(|n| n == k);
    if has("poses") && !has("body_pose") {
        return read_amass(&mut npz, &names, frame);
    }
    for key in ["global_orient", "body_pose", "transl"] {
        if !has(key) {
            return Err(key_err(
                key,
                format!(
                    "missing: a body .npz needs global_orient (1,3), body_pose (1,63) and transl (1,3) \
                     (SMPL-X parameters), or poses (N,156) and trans (N,3) (AMASS); it has {names:?}"
                ),
            ));
        }
    }
    if frame.is_some() {
        return Err(key_err("", "--frame is for AMASS sequences (poses (N,156)); this file holds one body"));
    }
    let go = values("global_orient", &array(&mut npz, "global_orient")?, &[&[3]], "(1,3)")?;
    let bp = values("body_pose", &array(&mut npz, "body_pose")?, &[&[63], &[21, 3]], "(1,63) or (1,21,3)")?;
    let tr = values("transl", &array(&mut npz, "transl")?, &[&[3]], "(1,3)")?;
    let betas = if has("betas") {
        let a = array(&mut npz, "betas")?;
        let n = squeezed(a.shape()).first().copied().unwrap_or(a.len().min(1));
        values("betas", &a, &[&[n]], "(1,B) or (B,)")?
    } else {
        Vec::new()
    };
    for key in ["left_hand_pose", "right_hand_pose"] {
        if has(key) {
            values(key, &array(&mut npz, key)?, &[&[45], &[15, 3]], "(1,45) or (1,15,3)")?;
        }
    }
    let used = ["global_orient", "body_pose", "transl", "betas"];
    Ok(BodyParams {
        global_orient: [go[0], go[1], go[2]],
        body_pose: triples(&bp),
        transl: [tr[0], tr[1], tr[2]],
        betas,
        layout: "smplx",
        frame: None,
        ignored_keys: names.into_iter().filter(|n| !used.contains(&n.as_str())).collect(),
    })
}

fn read_amass<R: std::io::Read + std::io::Seek>(
    npz: &mut NpzArchive<R>,
    names: &[String],
    frame: Option<usize>,
) -> Result<BodyParams, KeyError> {
    if !names.iter().any(|n| n == "trans") {
        return Err(key_err("trans", "missing: an AMASS .npz needs poses (N,156) and trans (N,3)"));
    }
    let poses = array(npz, "poses")?;
    let trans = array(npz, "trans")?;
    let (n, width) = match poses.shape() {
        [n, w] => (*n, *w),
        s => return Err(key_err("poses", format!("must have shape (N,156), got {s:?}"))),
    };
    if width < 66 {
        return Err(key_err(
            "poses",
            format!("must have shape (N,156) (root and 21 body joints first), got {:?}", poses.shape()),
        ));
    }
    if trans.shape() != [n, 3] {
        return Err(key_err(
            "trans",
            format!("must have shape ({n},3) to match poses, got {:?}", trans.shape()),
        ));
    }
    if n == 0 {
        return Err(key_err("poses", "the sequence has no frames"));
    }
    let k = match frame {
        Some(k) if k < n => k,
        Some(k) => {
            return Err(key_err("poses", format!("--frame {k} is past the last frame ({} of {n})", n - 1)));
        }
        None if n == 1 => 0,
        None => {
            return Err(key_err(
                "poses",
                format!("the sequence has {n} frames: choose one with --frame K (0 to {})", n - 1),
            ));
        }
    };
    let row: Vec<f64> = poses.index_axis(ndarray::Axis(0), k).iter().copied().collect();
    let t: Vec<f64> = trans.index_axis(ndarray::Axis(0), k).iter().copied().collect();
    for (key, v) in [("poses", &row), ("trans", &t)] {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(key_err(key, format!("frame {k}: must be finite, got {} at column {i}", v[i])));
        }
    }
    let betas = if names.iter().any(|n| n == "betas") {
        let a = array(npz, "betas")?;
        let len = squeezed(a.shape()).first().copied().unwrap_or(a.len().min(1));
        values("betas", &a, &[&[len]], "(B,)")?
    } else {
        Vec::new()
    };
    let used = ["poses", "trans", "betas"];
    Ok(BodyParams {
        global_orient: [row[0], row[1], row[2]],
        body_pose: triples(&row[3..66]),
        transl: [t[0], t[1], t[2]],
        betas,
        layout: "amass",
        frame: Some(k),
        ignored_keys: names.iter().filter(|n| !used.contains(&n.as_str())).cloned().collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array1, Array2, Array3};

    fn npz(path: &Path, write: impl FnOnce(&mut ndarray_npy::NpzWriter<std::fs::File>)) {
        let mut w = ndarray_npy::NpzWriter::new(std::fs::File::create(path).unwrap());
        write(&mut w);
        w.finish().unwrap();
    }

    fn dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("grasphoi-body-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn smplx_parameters_and_amass_frames_read() {
        let p = dir().join("smplx.npz");
        let body: Vec<f32> = (0..63).map(|i| i as f32 / 100.0).collect();
        npz(&p, |w| {
            w.add_array(
                "global_orient",
                &Array2::<f32>::from_shape_vec((1, 3), vec![3.1, 0.0, 0.0]).unwrap(),
            )
            .unwrap();
            w.add_array("body_pose", &Array2::from_shape_vec((1, 63), body.clone()).unwrap()).unwrap();
            w.add_array("transl", &Array1::<f64>::from(vec![0.0, 0.1, 2.0])).unwrap();
            w.add_array("betas", &Array2::<f32>::zeros((1, 10))).unwrap();
            w.add_array("jaw_pose", &Array2::<f32>::zeros((1, 3))).unwrap();
        });
        let b = read_body_npz(&p, None).unwrap();
        assert_eq!(b.body_pose.len(), 21);
        assert!((b.body_pose[20][2] - 0.62).abs() < 1e-6);
        assert_eq!(b.transl, [0.0, 0.1, 2.0]);
        assert_eq!((b.betas.len(), b.layout), (10, "smplx"));
        assert_eq!(b.ignored_keys, ["jaw_pose"]);

        let a = dir().join("amass.npz");
        let mut poses = Array2::<f64>::zeros((4, 156));
        poses[[2, 0]] = 1.5;
        poses[[2, 65]] = 0.25;
        npz(&a, |w| {
            w.add_array("poses", &poses).unwrap();
            w.add_array("trans", &Array2::<f64>::from_elem((4, 3), 0.5)).unwrap();
            w.add_array("betas", &Array1::<f64>::zeros(16)).unwrap();
            w.add_array("mocap_framerate", &ndarray::arr0(120.0)).unwrap();
        });
        let b = read_body_npz(&a, Some(2)).unwrap();
        assert_eq!((b.global_orient[0], b.body_pose[20][2], b.frame), (1.5, 0.25, Some(2)));
        assert_eq!(b.betas.len(), 16);
        assert!(read_body_npz(&a, None).unwrap_err().problem.contains("--frame"));
        assert!(read_body_npz(&a, Some(4)).unwrap_err().problem.contains("past the last"));
    }

    #[test]
    fn missing_keys_wrong_shapes_dtypes_and_nan_name_the_key() {
        let p = dir().join("bad.npz");
        npz(&p, |w| {
            w.add_array("global_orient", &Array1::<f32>::zeros(3)).unwrap();
            w.add_array("body_pose", &Array3::<f32>::zeros((1, 20, 3))).unwrap();
            w.add_array("transl", &Array1::<f32>::zeros(3)).unwrap();
        });
        let e = read_body_npz(&p, None).unwrap_err();
        assert_eq!(e.key, "body_pose");
        assert!(e.problem.contains("[1, 20, 3]"), "{e:?}");
        npz(&p, |w| {
            w.add_array("global_orient", &Array1::<f32>::zeros(3)).unwrap();
            w.add_array("body_pose", &Array1::<f32>::zeros(63)).unwrap();
        });
        assert_eq!(read_body_npz(&p, None).unwrap_err().key, "transl");
        npz(&p, |w| {
            w.add_array("global_orient", &Array1::<i64>::zeros(3)).unwrap();
            w.add_array("body_pose", &Array1::<f32>::zeros(63)).unwrap();
            w.add_array("transl", &Array1::<f32>::zeros(3)).unwrap();
        });
        let e = read_body_npz(&p, None).unwrap_err();
        assert!(e.key == "global_orient" && e.problem.contains("float32 or float64"), "{e:?}");
        npz(&p, |w| {
            w.add_array("global_orient", &Array1::<f32>::from(vec![0.0, f32::NAN, 0.0])).unwrap();
            w.add_array("body_pose", &Array1::<f32>::zeros(63)).unwrap();
            w.add_array("transl", &Array1::<f32>::zeros(3)).unwrap();
        });
        let e = read_body_npz(&p, None).unwrap_err();
        assert!(e.key == "global_orient" && e.problem.contains("finite"), "{e:?}");
    }
}
