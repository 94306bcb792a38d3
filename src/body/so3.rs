//! Rotations as axis-angle vectors: the exponential map, its inverse and its left Jacobian.
//!
//! An axis-angle vector `θ` stands for the rotation `exp([θ]×)` by `|θ|` radians about `θ/|θ|`.
//! Its derivative is `∂ exp([θ]×)/∂θ_c = [J_l(θ) e_c]× exp([θ]×)` with the left Jacobian
//! `J_l(θ) = I + (1 − cos t)/t² [θ]× + (t − sin t)/t³ [θ]×²`, `t = |θ|`.

use glam::{Mat3, Mat3A, Quat, Vec3, Vec3A};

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
}
