//! Simulated upstream errors, seeded, per preset.
//!
//! | quantity | `none` | `paper` | `hard` |
//! | --- | --- | --- | --- |
//! | object mesh scale factor (the mesh arrives at the wrong size) | 1 | uniform in [0.8, 1.25] | uniform in [0.64, 1.5625] |
//! | object pose init (FoundationPose-like) | the true pose | given, rotated 10° about a random axis and moved 3 cm in a random direction | given, 20° and 6 cm |
//! | depth: per-pixel multiplicative noise (σ) | 0 | 1 % | 2 % |
//! | depth: global bias factor | 1 | uniform in [0.9, 1.1] | uniform in [0.8, 1.2] |
//! | 2D keypoints: Gaussian noise per coordinate (σ, px) | 0 | 3 | 6 |
//! | finger rotations: blend toward the open hand | 0 | halfway | all the way |
//! | finger rotations: extra rotation per joint about a random axis | 0° | 15° | 30° |
//! | arm joints (shoulder, elbow, wrist): rotation noise per joint | 0° | 5° | 10° |
//! | amodal mask (the inpainter's S_a): boundary grown or shrunk (seeded coin) by | 0 px | 0 px | 1 px |
//!
//! "hard" doubles every `paper` magnitude (the amodal boundary error is 1 px); scale factors
//! double in log space (0.8² = 0.64, 1.25² = 1.5625) and the open-hand blend is capped at all the
//! way.

use glam::{Quat, Vec3};

use crate::math::Rng;

/// The named presets of `grasphoi synth --noise`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoisePreset {
    None,
    Paper,
    Hard,
}

/// The magnitudes of one preset (see the module table).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct NoiseLevels {
    /// The object mesh's scale factor is drawn uniformly in `[scale_lo, scale_hi]`.
    pub scale_lo: f64,
    pub scale_hi: f64,
    pub pose_rotation_deg: f64,
    pub pose_translation_m: f64,
    pub depth_pixel_sigma: f64,
    pub depth_bias: f64,
    pub keypoint_sigma_px: f64,
    pub finger_open_blend: f64,
    pub finger_noise_deg: f64,
    pub arm_noise_deg: f64,
    /// The amodal mask estimate's boundary moves out or in by this many pixels.
    pub amodal_boundary_px: f64,
}

impl NoisePreset {
    pub fn levels(self) -> NoiseLevels {
        let paper = NoiseLevels {
            scale_lo: 0.8,
            scale_hi: 1.25,
            pose_rotation_deg: 10.0,
            pose_translation_m: 0.03,
            depth_pixel_sigma: 0.01,
            depth_bias: 0.1,
            keypoint_sigma_px: 3.0,
            finger_open_blend: 0.5,
            finger_noise_deg: 15.0,
            arm_noise_deg: 5.0,
            amodal_boundary_px: 0.0,
        };
        match self {
            Self::None => NoiseLevels {
                scale_lo: 1.0,
                scale_hi: 1.0,
                pose_rotation_deg: 0.0,
                pose_translation_m: 0.0,
                depth_pixel_sigma: 0.0,
                depth_bias: 0.0,
                keypoint_sigma_px: 0.0,
                finger_open_blend: 0.0,
                finger_noise_deg: 0.0,
                arm_noise_deg: 0.0,
                amodal_boundary_px: 0.0,
            },
            Self::Paper => paper,
            Self::Hard => NoiseLevels {
                scale_lo: paper.scale_lo * paper.scale_lo,
                scale_hi: paper.scale_hi * paper.scale_hi,
                pose_rotation_deg: 2.0 * paper.pose_rotation_deg,
                pose_translation_m: 2.0 * paper.pose_translation_m,
                depth_pixel_sigma: 2.0 * paper.depth_pixel_sigma,
                depth_bias: 2.0 * paper.depth_bias,
                keypoint_sigma_px: 2.0 * paper.keypoint_sigma_px,
                finger_open_blend: (2.0 * paper.finger_open_blend).min(1.0),
                finger_noise_deg: 2.0 * paper.finger_noise_deg,
                arm_noise_deg: 2.0 * paper.arm_noise_deg,
                // A pixel of boundary error is 10 % of a small object's size at 2 m.
                amodal_boundary_px: 1.0,
            },
        }
    }
}

/// A unit vector uniformly distributed on the sphere.
pub fn random_direction(rng: &mut Rng) -> Vec3 {
    let z = rng.uniform(-1.0, 1.0);
    let phi = rng.uniform(0.0, std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32)
}

/// A rotation by exactly `degrees` about a uniformly random axis.
pub fn random_rotation(rng: &mut Rng, degrees: f64) -> Quat {
    Quat::from_axis_angle(random_direction(rng), degrees.to_radians() as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hard_doubles_paper_and_none_is_exact() {
        let (p, h, n) = (NoisePreset::Paper.levels(), NoisePreset::Hard.levels(), NoisePreset::None.levels());
        assert_eq!(h.keypoint_sigma_px, 2.0 * p.keypoint_sigma_px);
        assert_eq!(h.arm_noise_deg, 2.0 * p.arm_noise_deg);
        assert!((h.scale_hi.ln() - 2.0 * p.scale_hi.ln()).abs() < 1e-12);
        assert_eq!((n.scale_lo, n.scale_hi, n.depth_bias, n.finger_noise_deg), (1.0, 1.0, 0.0, 0.0));
        let mut rng = Rng::new(3);
        let q = random_rotation(&mut rng, 10.0);
        assert!((q.angle_between(Quat::IDENTITY).to_degrees() - 10.0).abs() < 1e-3);
        let mean = (0..4000).map(|_| random_direction(&mut rng)).sum::<Vec3>() / 4000.0;
        assert!(mean.length() < 0.05, "directions are uniform: mean {mean}");
    }
}
