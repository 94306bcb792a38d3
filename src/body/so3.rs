//! Rotations as axis-angle vectors: the exponential map, its inverse and its left Jacobian.
//!
//! An axis-angle vector `θ` stands for the rotation `exp([θ]×)` by `|θ|` radians about `θ/|θ|`.
//! Its derivative is `∂ exp([θ]×)/∂θ_c = [J_l(θ) e_c]× exp([θ]×)` with the left Jacobian
//! `J_l(θ) = I + (1 − cos t)/t² [θ]× + (t − sin t)/t³ [θ]×²`, `t = |θ|`.
//!
//! The f32 functions serve skinning and its derivatives; [`log_f64`] and [`left_jacobian_f64`]
//! are the same maps in f64 for optimisers that keep their parameters in f64 (the grasp fit's
//! regulariser). The f64 logarithm takes a unit quaternion, `q = (sin(t/2) θ/t, cos(t/2))`, and
//! reads the angle as `t = 2 atan2(|v|, w)` from its vector and scalar parts, so it needs no
//! normalisation and is smooth at the identity (where `θ → 2 v / w`).

use glam::{DMat3, DQuat, DVec3, Mat3, Mat3A, Quat, Vec3, Vec3A};

/// `exp([θ]×)` as a rotation matrix.
pub fn exp(theta: Vec3) -> Mat3A {
    Mat3A::from_quat(Quat::from_scaled_axis(theta))
}

/// The axis-angle vector of a rotation matrix, angle in `[0, π]`.
pub fn log(r: Mat3) -> Vec3 {
    let q = Quat::from_mat3(&r).normalize();
    // Keep the angle in [0, π]: q and −q are the same rotation.
    let q = if q.w < 0.0 { -q } else { q };
    q.to_scaled_axis()
}

/// The left Jacobian of SO(3) at `θ`.
pub fn left_jacobian(theta: Vec3) -> Mat3A {
    let t2 = theta.length_squared();
    let (a, b) = if t2 < 1e-6 {
        // Taylor series: (1 − cos t)/t² = 1/2 − t²/24, (t − sin t)/t³ = 1/6 − t²/120.
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    let k = skew(Vec3A::from(theta));
    Mat3A::IDENTITY + k * a + (k * k) * b
}

/// The axis-angle vector of a unit quaternion in f64, angle in `[0, π]`, smooth at the identity.
pub fn log_f64(q: DQuat) -> DVec3 {
    let q = if q.w < 0.0 { -q } else { q };
    let v = DVec3::new(q.x, q.y, q.z);
    let n = v.length();
    if n < 1e-12 {
        return 2.0 * v / q.w.max(1e-300);
    }
    v * (2.0 * n.atan2(q.w) / n)
}

/// [`left_jacobian`] in f64 (its Taylor branch below `t² = 1e-8`).
pub fn left_jacobian_f64(theta: DVec3) -> DMat3 {
    let t2 = theta.length_squared();
    let (a, b) = if t2 < 1e-8 {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    let k = DMat3::from_cols(
        DVec3::new(0.0, theta.z, -theta.y),
        DVec3::new(-theta.z, 0.0, theta.x),
        DVec3::new(theta.y, -theta.x, 0.0),
    );
    DMat3::IDENTITY + k * a + (k * k) * b
}

/// `[v]×`, the matrix with `[v]× x = v × x`.
pub fn skew(v: Vec3A) -> Mat3A {
    Mat3A::from_cols(Vec3A::new(0.0, v.z, -v.y), Vec3A::new(-v.z, 0.0, v.x), Vec3A::new(v.y, -v.x, 0.0))
}

/// The angle between two rotations, radians.
pub fn angle_between(a: Mat3, b: Mat3) -> f32 {
    log(a.transpose() * b).length()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_log_invert_each_other() {
        for theta in
            [Vec3::ZERO, Vec3::new(0.3, -0.2, 0.9), Vec3::new(0.0, 3.0, 0.1), Vec3::new(1e-5, 0.0, 0.0)]
        {
            let r = exp(theta);
            let back = log(Mat3::from(r));
            assert!((back - theta).length() < 1e-5, "{theta} -> {back}");
            assert!(
                (Mat3::from(r) * Mat3::from(r).transpose() - Mat3::IDENTITY).abs_diff_eq(Mat3::ZERO, 1e-6)
            );
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        for theta in [Vec3::new(0.4, -0.7, 0.2), Vec3::new(1e-4, 2e-4, 0.0), Vec3::new(-2.0, 0.5, 1.0)] {
            let r = Mat3::from(exp(theta));
            let jl = left_jacobian(theta);
            for c in 0..3 {
                let h = 1e-3;
                let mut e = Vec3::ZERO;
                e[c] = h;
                let d = (Mat3::from(exp(theta + e)) - Mat3::from(exp(theta - e))) * (0.5 / h);
                let analytic = Mat3::from(skew(jl.col(c))) * r;
                assert!(d.abs_diff_eq(analytic, 2e-3), "θ {theta} c {c}: {d} vs {analytic}");
            }
        }
    }

    #[test]
    fn f64_log_and_left_jacobian_agree_with_the_f32_ones() {
        for theta in [
            DVec3::ZERO,
            DVec3::new(1e-7, -2e-7, 0.0),
            DVec3::new(0.3, -0.2, 0.9),
            DVec3::new(0.0, 3.0, 0.1),
            DVec3::new(-2.0, 0.5, 1.0),
        ] {
            let q = DQuat::from_scaled_axis(theta);
            assert!((log_f64(q) - theta).length() < 1e-12, "{theta} -> {}", log_f64(q));
            // −q is the same rotation.
            assert!((log_f64(-q) - theta).length() < 1e-12);
            let f32_log = log(Mat3::from_quat(q.as_quat())).as_dvec3();
            assert!((log_f64(q) - f32_log).length() < 1e-5, "{theta}: {f32_log}");
            let (j64, j32) = (left_jacobian_f64(theta), left_jacobian(theta.as_vec3()));
            for c in 0..3 {
                assert!((j64.col(c) - Vec3::from(j32.col(c)).as_dvec3()).length() < 1e-6, "{theta}");
            }
        }
    }
}
