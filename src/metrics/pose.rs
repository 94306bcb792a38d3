//! Joint-position errors: MPJPE (root-relative) and PA-MPJPE (after similarity Procrustes).

use glam::{DMat3, DVec3, Vec3};

/// A similarity transform `x ↦ scale · rotation · x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Similarity {
    pub fn apply(&self, p: Vec3) -> Vec3 {
        (self.scale * (self.rotation * p.as_dvec3()) + self.translation).as_vec3()
    }
}

/// Mean per-joint position error (same units as the input), after subtracting each set's
/// `root` joint (the pelvis for bodies, the wrist for hands) when `root` is given.
/// `None` when the sets are empty or differ in length.
pub fn mpjpe(predicted: &[Vec3], truth: &[Vec3], root: Option<usize>) -> Option<f64> {
    if predicted.is_empty() || predicted.len() != truth.len() {
        return None;
    }
    let (po, to) = match root {
        Some(r) => (*predicted.get(r)?, *truth.get(r)?),
        None => (Vec3::ZERO, Vec3::ZERO),
    };
    let sum: f64 = predicted
        .iter()
        .zip(truth)
        .map(|(p, t)| ((*p - po).as_dvec3() - (*t - to).as_dvec3()).length())
        .sum();
    Some(sum / predicted.len() as f64)
}

/// Mean per-joint position error after the similarity transform that best maps `predicted` onto
/// `truth` in the least-squares sense (PA-MPJPE). `None` for fewer than 3 joints or mismatched
/// lengths.
pub fn pa_mpjpe(predicted: &[Vec3], truth: &[Vec3]) -> Option<f64> {
    let sim = similarity_procrustes(predicted, truth)?;
    let aligned: Vec<Vec3> = predicted.iter().map(|&p| sim.apply(p)).collect();
    mpjpe(&aligned, truth, None)
}

/// The similarity transform minimising `Σ |s R x_i + t − y_i|²` with a proper rotation
/// (det R = +1), by Horn's closed form (Horn 1987, "Closed-form solution of absolute orientation
/// using unit quaternions"): R from the top eigenvector of a 4×4 symmetric matrix built from the
/// cross-covariance, s = Σ y'·R x' / Σ |x'|² on centred points. `None` for fewer than 3 points,
/// mismatched lengths, or a degenerate (single-point) source.
pub fn similarity_procrustes(source: &[Vec3], target: &[Vec3]) -> Option<Similarity> {
    if source.len() < 3 || source.len() != target.len() {
        return None;
    }
    let n = source.len() as f64;
    let cs = source.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / n;
    let ct = target.iter().map(|p| p.as_dvec3()).sum::<DVec3>() / n;
    // Cross-covariance S[a][b] = Σ x'_a y'_b.
    let mut s = [[0.0_f64; 3]; 3];
    let mut source_var = 0.0;
    for (x, y) in source.iter().zip(target) {
        let x = x.as_dvec3() - cs;
        let y = y.as_dvec3() - ct;
        source_var += x.length_squared();
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += x[a] * y[b];
            }
        }
    }
    if source_var.is_nan() || source_var <= 0.0 {
        return None;
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let n4 = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = symmetric_eigen4(n4);
    let best = (0..4).max_by(|&a, &b| values[a].total_cmp(&values[b]))?;
    let q = glam::DQuat::from_xyzw(vectors[1][best], vectors[2][best], vectors[3][best], vectors[0][best])
        .normalize();
    let rotation = DMat3::from_quat(q);
    let mut cross = 0.0;
    for (x, y) in source.iter().zip(target) {
        cross += (y.as_dvec3() - ct).dot(rotation * (x.as_dvec3() - cs));
    }
    let scale = cross / source_var;
    let translation = ct - scale * (rotation * cs);
    Some(Similarity { scale, rotation, translation })
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi rotations. Returns the
/// eigenvalues and the matrix whose columns are the eigenvectors.
fn symmetric_eigen4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .filter(|(i, j)| i != j)
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in &mut a {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (row_p, row_q) = (a[p], a[q]);
                for k in 0..4 {
                    a[p][k] = c * row_p[k] - s * row_q[k];
                    a[q][k] = s * row_p[k] + c * row_q[k];
                }
                for row in &mut v {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn random_points(rng: &mut Rng, n: usize) -> Vec<Vec3> {
        (0..n)
            .map(|_| Vec3::new(rng.normal() as f32, rng.normal() as f32, rng.normal() as f32) * 0.1)
            .collect()
    }

    #[test]
    fn procrustes_recovers_a_known_similarity() {
        let mut rng = Rng::new(11);
        let x = random_points(&mut rng, 16);
        let r = DMat3::from_quat(glam::DQuat::from_axis_angle(DVec3::new(0.3, -0.5, 0.8).normalize(), 2.4));
        let truth = Similarity { scale: 1.7, rotation: r, translation: DVec3::new(0.2, -1.0, 3.0) };
        let y: Vec<Vec3> = x.iter().map(|&p| truth.apply(p)).collect();
        let fit = similarity_procrustes(&x, &y).unwrap();
        assert!((fit.scale - 1.7).abs() < 1e-5, "scale {}", fit.scale);
        assert!((fit.rotation - r).to_cols_array().iter().all(|e| e.abs() < 1e-5));
        assert!(pa_mpjpe(&x, &y).unwrap() < 1e-5);
        // A reflection cannot be undone by a proper rotation: PA-MPJPE stays positive.
        let mirrored: Vec<Vec3> = y.iter().map(|p| Vec3::new(-p.x, p.y, p.z)).collect();
        assert!(pa_mpjpe(&x, &mirrored).unwrap() > 0.01);
        assert!(fit.rotation.determinant() > 0.999);
    }

    #[test]
    fn mpjpe_is_root_relative() {
        let a = vec![Vec3::ZERO, Vec3::X, Vec3::Y];
        let shifted: Vec<Vec3> = a.iter().map(|&p| p + Vec3::new(5.0, 0.0, 0.0)).collect();
        assert!(mpjpe(&a, &shifted, Some(0)).unwrap() < 1e-9);
        assert!((mpjpe(&a, &shifted, None).unwrap() - 5.0).abs() < 1e-6);
        // One joint off by 3 of three joints: mean error 1.
        let mut b = a.clone();
        b[2].z += 3.0;
        assert!((mpjpe(&a, &b, Some(0)).unwrap() - 1.0).abs() < 1e-6);
        assert_eq!(mpjpe(&a, &b[..2], None), None);
        assert_eq!(pa_mpjpe(&a[..2], &b[..2]), None);
    }
}
