//! Math conventions and small numeric helpers shared by every layer.
//!
//! Spaces (named in variables as `p_in_camera`, transforms as `camera_from_object`):
//! - `object`: a mesh's own coordinates, metres.
//! - `camera`: OpenCV convention, metres: +x right, +y down, +z forward (into the scene).
//! - `image`: pixels, origin at the top-left corner of the top-left pixel, +x right, +y down;
//!   pixel `(i, j)` has its centre at `(i + 0.5, j + 0.5)`.
//!
//! Units are SI (metres, radians) unless a name says otherwise (`iv_cm3`, `pd_mm`).

pub use glam::{Affine3A, DVec3, Mat3, Quat, Vec2, Vec3};

/// A small, seeded, platform-independent random number generator (SplitMix64).
///
/// Written here rather than taken from a crate so that every seeded result (surface samples,
/// synthetic noise) stays bit-identical across dependency upgrades: the stream is defined by the
/// few lines below and nothing else.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x853c_49e6_748f_ea9b }
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)` with 53 bits of resolution.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Standard normal deviate (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.next_f64().max(f64::MIN_POSITIVE);
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::Rng;

    #[test]
    fn rng_is_seeded_and_uniform() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let mut c = Rng::new(8);
        assert_eq!(a.next_u64(), b.next_u64(), "same seed, same stream");
        assert_ne!(a.next_u64(), c.next_u64(), "different seeds differ");
        let n = 100_000;
        let mean: f64 = (0..n).map(|_| a.next_f64()).sum::<f64>() / f64::from(n);
        assert!((mean - 0.5).abs() < 0.01, "mean of uniform samples {mean}");
    }
}
