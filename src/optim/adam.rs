//! Adam (Kingma & Ba) over a flat `f64` parameter vector.
//!
//! With gradient `g_t` at step `t = 1, 2, …`:
//! `m_t = β1 m_{t−1} + (1 − β1) g_t`, `v_t = β2 v_{t−1} + (1 − β2) g_t²`,
//! `m̂_t = m_t / (1 − β1^t)`, `v̂_t = v_t / (1 − β2^t)`, `θ_t = θ_{t−1} − lr · m̂_t / (√v̂_t + ε)`,
//! element by element. Plain arithmetic in a fixed order: the same gradients give bit-identical
//! parameters on every run.

/// Adam's state: the moment estimates and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Learning rate (step size).
    pub lr: f64,
    /// Decay of the first-moment estimate.
    pub beta1: f64,
    /// Decay of the second-moment estimate.
    pub beta2: f64,
    /// Added to `√v̂` to keep the step finite where the gradient vanishes.
    pub eps: f64,
    m: Vec<f64>,
    v: Vec<f64>,
    t: u32,
}

impl Adam {
    /// Adam for `num_params` parameters with the usual constants (β1 0.9, β2 0.999, ε 1e-8).
    pub fn new(num_params: usize, lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            m: vec![0.0; num_params],
            v: vec![0.0; num_params],
            t: 0,
        }
    }

    /// Number of parameters this optimiser was made for.
    pub fn num_params(&self) -> usize {
        self.m.len()
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.t
    }

    /// Forgets the moments and the step count.
    pub fn reset(&mut self) {
        self.m.fill(0.0);
        self.v.fill(0.0);
        self.t = 0;
    }

    /// One update of `params` against `grad`.
    ///
    /// # Panics
    /// When `params` or `grad` do not have [`Adam::num_params`] entries.
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        assert_eq!(params.len(), self.m.len(), "Adam: parameter count changed");
        assert_eq!(grad.len(), self.m.len(), "Adam: gradient length differs from the parameters");
        self.t = self.t.saturating_add(1);
        let t = self.t.min(i32::MAX as u32) as i32;
        let c1 = 1.0 - self.beta1.powi(t);
        let c2 = 1.0 - self.beta2.powi(t);
        for (((p, &g), m), v) in params.iter_mut().zip(grad).zip(&mut self.m).zip(&mut self.v) {
            *m = self.beta1 * *m + (1.0 - self.beta1) * g;
            *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
            let m_hat = *m / c1;
            let v_hat = *v / c2;
            *p -= self.lr * m_hat / (v_hat.sqrt() + self.eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Adam;

    #[test]
    fn first_step_moves_every_parameter_by_lr_against_the_gradient() {
        let mut adam = Adam::new(3, 0.01);
        let mut p = [1.0, -2.0, 0.5];
        adam.step(&mut p, &[3.0, -1e-3, 0.0]);
        // m̂ = g and v̂ = g² after one step, so the step is lr·g/(|g| + ε).
        assert!((p[0] - (1.0 - 0.01)).abs() < 1e-9, "{p:?}");
        assert!((p[1] - (-2.0 + 0.01)).abs() < 1e-7, "{p:?}");
        assert_eq!(p[2], 0.5, "a zero gradient leaves the parameter alone");
        assert_eq!(adam.steps(), 1);
    }

    #[test]
    fn minimises_an_ill_scaled_quadratic() {
        // f(x) = Σ a_i (x_i − c_i)² with curvatures four orders of magnitude apart.
        let a = [1e-2, 1.0, 1e2];
        let c = [0.3, -0.7, 0.2];
        let mut x = [0.0; 3];
        let mut adam = Adam::new(3, 0.01);
        for _ in 0..3000 {
            let g: Vec<f64> = (0..3).map(|i| 2.0 * a[i] * (x[i] - c[i])).collect();
            adam.step(&mut x, &g);
        }
        for i in 0..3 {
            assert!((x[i] - c[i]).abs() < 1e-2, "x {x:?}");
        }
    }

    #[test]
    fn is_deterministic_and_resets() {
        let run = |adam: &mut Adam| {
            let mut x = [0.4, -0.1];
            for k in 0..50 {
                let g = [x[0] * 1.5 + f64::from(k) * 1e-3, (x[1] - 0.2).powi(3)];
                adam.step(&mut x, &g);
            }
            x
        };
        let mut adam = Adam::new(2, 3e-3);
        let first = run(&mut adam);
        adam.reset();
        assert_eq!(adam.steps(), 0);
        let second = run(&mut adam);
        assert_eq!(first.map(f64::to_bits), second.map(f64::to_bits));
    }
}
