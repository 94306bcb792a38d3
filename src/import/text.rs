//! Matrices as `np.savetxt` writes them: one row a line, numbers separated by whitespace (the
//! default `delimiter=' '`, `fmt='%.18e'`), `#` comment lines (its `header=`); commas are taken
//! as separators too. FoundationPose writes its per-frame object pose `ob_in_cam/<id>.txt` (a 4×4
//! object-to-camera matrix) and reads its intrinsics `cam_K.txt` (3×3) this way (NVlabs/FoundationPose
//! `run_demo.py`: `np.savetxt(f'{debug_dir}/ob_in_cam/{reader.id_strs[i]}.txt', pose.reshape(4,4))`;
//! `datareader.py` loads `cam_K.txt` with `np.loadtxt(…).reshape(3,3)`).
//!
//! `ob_in_cam` maps object coordinates to OpenCV camera coordinates, `p_cam = R p_obj + t`, the
//! convention of the bundle's `object.pose_init`; FoundationPose estimates it for the mesh it was
//! given, which the bundle's `pose_init` rule (`p = scale · R (s_sph p_object) + t`) reproduces when
//! the registration ran on the sphere-scaled mesh (docs/scene-bundle.md).

use std::path::Path;

use crate::io::manifest::RigidPose;

/// Largest matrix text file read (a 4×4 in `%.18e` is about 400 bytes).
pub const MAX_MATRIX_TEXT_BYTES: u64 = 1 << 20;

/// Reads a `rows × cols` matrix of finite numbers; the error names the row (1-based, as an editor
/// shows lines) and column.
pub fn read_matrix(path: &Path, rows: usize, cols: usize) -> Result<Vec<Vec<f64>>, String> {
    let text =
        crate::input::read_json_text(path, MAX_MATRIX_TEXT_BYTES).map_err(|e| format!("cannot read: {e}"))?;
    let mut out = Vec::with_capacity(rows);
    for line in text.lines() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let r = out.len() + 1;
        if out.len() == rows {
            return Err(format!("expected a {rows}×{cols} matrix, found a row {r}: {line:?}"));
        }
        let mut row = Vec::with_capacity(cols);
        for (c, token) in
            line.split(|ch: char| ch.is_whitespace() || ch == ',').filter(|t| !t.is_empty()).enumerate()
        {
            let v: f64 =
                token.parse().map_err(|_| format!("row {r}, column {}: {token:?} is not a number", c + 1))?;
            if !v.is_finite() {
                return Err(format!("row {r}, column {}: must be a finite number, got {token}", c + 1));
            }
            row.push(v);
        }
        if row.len() != cols {
            return Err(format!("row {r} has {} numbers; a {rows}×{cols} matrix needs {cols}", row.len()));
        }
        out.push(row);
    }
    if out.len() != rows {
        return Err(format!("expected a {rows}×{cols} matrix, found {} row(s)", out.len()));
    }
    Ok(out)
}

/// FoundationPose's `ob_in_cam/<id>.txt`: a 4×4 rigid transform, last row `0 0 0 1`, rotation
/// orthonormal with determinant +1 (within 1e-3, the bundle's own tolerance).
pub fn read_ob_in_cam(path: &Path) -> Result<RigidPose, String> {
    let m = read_matrix(path, 4, 4)?;
    let last = [0.0, 0.0, 0.0, 1.0];
    if m[3].iter().zip(last).any(|(a, b)| (a - b).abs() > 1e-6) {
        return Err(format!("row 4 must be 0 0 0 1 (a rigid transform), got {:?}", m[3]));
    }
    let rotation = [[m[0][0], m[0][1], m[0][2]], [m[1][0], m[1][1], m[1][2]], [m[2][0], m[2][1], m[2][2]]];
    let pose = RigidPose { rotation, translation: [m[0][3], m[1][3], m[2][3]], scale: 1.0 };
    let r = pose.rotation_matrix();
    let err = (r.transpose() * r - glam::DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0.0_f64, |a, &b| a.max(b.abs()));
    if err > 1e-3 || r.determinant() < 0.0 {
        return Err(format!(
            "rows 1–3, columns 1–3 must be a rotation (orthonormal, det +1): |RᵀR − I| = {err:.2e}, det = {:.3}",
            r.determinant()
        ));
    }
    Ok(pose)
}

/// A 3×3 pinhole intrinsics matrix `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` as `[fx, fy, cx, cy]`;
/// skew and a last row other than `0 0 1` are errors (the bundle's camera has neither).
pub fn read_cam_k(path: &Path) -> Result<[f64; 4], String> {
    let k = read_matrix(path, 3, 3)?;
    if k[2].iter().zip([0.0, 0.0, 1.0]).any(|(a, b)| (a - b).abs() > 1e-9) {
        return Err(format!("row 3 must be 0 0 1, got {:?}", k[2]));
    }
    if k[1][0].abs() > 1e-9 {
        return Err(format!("row 2, column 1 must be 0, got {}", k[1][0]));
    }
    if k[0][1].abs() > 1e-6 * k[0][0].abs() {
        return Err(format!("row 1, column 2 is a skew of {}: the bundle's camera has none", k[0][1]));
    }
    if !(k[0][0] > 0.0 && k[1][1] > 0.0) {
        return Err(format!(
            "fx (row 1, column 1) and fy (row 2, column 2) must be > 0, got {} and {}",
            k[0][0], k[1][1]
        ));
    }
    Ok([k[0][0], k[1][1], k[0][2], k[1][2]])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("grasphoi-text-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn savetxt_matrices_read_and_bad_ones_name_the_row() {
        // np.savetxt's default format, with a header comment.
        let pose = file(
            "pose.txt",
            "# ob_in_cam\n0.000000000000000000e+00 -1.000000000000000000e+00 0.000000000000000000e+00 1.0e-01\n\
             1.000000000000000000e+00 0.000000000000000000e+00 0.000000000000000000e+00 -2.0e-02\n\
             0 0 1 1.5\n0 0 0 1\n",
        );
        let p = read_ob_in_cam(&pose).unwrap();
        assert_eq!(p.translation, [0.1, -0.02, 1.5]);
        assert_eq!(p.rotation[0], [0.0, -1.0, 0.0]);
        let scaled = file("scaled.txt", "2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n");
        assert!(read_ob_in_cam(&scaled).unwrap_err().contains("rotation"));
        let short = file("short.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n");
        assert!(read_ob_in_cam(&short).unwrap_err().contains("3 row"));
        let nan = file("nan.txt", "1 0 0 0\n0 1 nan 0\n0 0 1 0\n0 0 0 1\n");
        assert!(read_ob_in_cam(&nan).unwrap_err().contains("row 2, column 3"));
        let k = file("cam_K.txt", "700 0 320\n0 710 240\n0 0 1\n");
        assert_eq!(read_cam_k(&k).unwrap(), [700.0, 710.0, 320.0, 240.0]);
        let wide = file("wide.txt", "700 0 320 1\n0 710 240\n0 0 1\n");
        assert!(read_cam_k(&wide).unwrap_err().contains("row 1 has 4"));
    }
}
