//! The diffusion schedule (Ho et al. 2020; the paper's Eq. 2): a linear beta schedule, the
//! forward noising used in training and the reverse step used in sampling, in plain f32 so
//! that sampling is bit-reproducible whatever the backend.
//!
//! The reverse step is DDIM's (Song et al. 2021) with its `eta`: with every timestep and
//! `eta = 1` it is exactly DDPM's ancestral step (posterior mean, variance beta-tilde); with a
//! stride it skips timesteps (fewer network evaluations), `eta = 0` making it deterministic.

/// A schedule of `T` steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// beta_t, t = 0 .. T-1 (the paper's t = 1 .. T).
    pub betas: Vec<f64>,
    /// The products of (1 - beta) up to and including t.
    pub alpha_bar: Vec<f64>,
}

impl Schedule {
    /// `steps` betas spaced linearly from `beta_start` to `beta_end`.
    pub fn linear(steps: usize, beta_start: f64, beta_end: f64) -> Schedule {
        let betas: Vec<f64> = (0..steps)
            .map(|i| {
                let f = if steps > 1 {
                    i as f64 / (steps - 1) as f64
                } else {
                    0.0
                };
                beta_start + f * (beta_end - beta_start)
            })
            .collect();
        let mut alpha_bar = Vec::with_capacity(steps);
        let mut prod = 1.0;
        for b in &betas {
            prod *= 1.0 - b;
            alpha_bar.push(prod);
        }
        Schedule { betas, alpha_bar }
    }

    /// T.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Whether the schedule has no steps.
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// (sqrt(alpha_bar_t), sqrt(1 - alpha_bar_t)): x_t = a x_0 + b eps.
    pub fn noising(&self, t: usize) -> (f32, f32) {
        let ab = self.alpha_bar[t];
        (ab.sqrt() as f32, (1.0 - ab).sqrt() as f32)
    }

    /// The timesteps a sampler with `steps` network evaluations visits, from T-1 down to 0
    /// (evenly strided; all of them when `steps >= T`).
    pub fn timesteps(&self, steps: usize) -> Vec<usize> {
        let t = self.len();
        let s = steps.clamp(1, t);
        let mut out: Vec<usize> = (0..s)
            .map(|i| ((t - 1) as f64 * (1.0 - i as f64 / s as f64)).round() as usize)
            .collect();
        out.dedup();
        if out.last() != Some(&0) {
            out.push(0);
        }
        out
    }

    /// One reverse step of `x` (in place) from timestep `t` to `prev` (`None`: to the data)
    /// given the predicted noise `eps`, with fresh standard normal `noise` (used when
    /// `eta > 0` and `prev` is some).
    pub fn step(
        &self,
        x: &mut [f32],
        eps: &[f32],
        t: usize,
        prev: Option<usize>,
        eta: f64,
        noise: &[f32],
    ) {
        let ab = self.alpha_bar[t];
        let ab_prev = prev.map_or(1.0, |p| self.alpha_bar[p]);
        let sigma = match prev {
            Some(_) => eta * ((1.0 - ab_prev) / (1.0 - ab) * (1.0 - ab / ab_prev)).sqrt(),
            None => 0.0,
        };
        let dir = (1.0 - ab_prev - sigma * sigma).max(0.0).sqrt();
        let (sa, s1a) = (ab.sqrt(), (1.0 - ab).sqrt());
        for i in 0..x.len() {
            let xi = f64::from(x[i]);
            let e = f64::from(eps[i]);
            let x0 = (xi - s1a * e) / sa;
            let z = if sigma > 0.0 {
                f64::from(noise[i])
            } else {
                0.0
            };
            x[i] = (ab_prev.sqrt() * x0 + dir * e + sigma * z) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_schedule_and_strides() {
        let s = Schedule::linear(100, 1e-4, 1e-2);
        assert!((s.betas[0] - 1e-4).abs() < 1e-12 && (s.betas[99] - 1e-2).abs() < 1e-12);
        // prod(1 - beta) over the paper's schedule: about exp(-0.505).
        assert!(
            (s.alpha_bar[99] - 0.6027).abs() < 1e-3,
            "{}",
            s.alpha_bar[99]
        );
        assert_eq!(s.timesteps(100), (0..100).rev().collect::<Vec<_>>());
        let t = s.timesteps(4);
        assert_eq!(t, vec![99, 74, 50, 25, 0]);
    }

    #[test]
    fn exact_noise_recovers_the_data() {
        // With the true noise as the prediction and eta 0, every step lands on the same
        // x_0: the deterministic sampler inverts the forward process.
        let s = Schedule::linear(100, 1e-4, 1e-2);
        let x0 = [0.3f32, -1.2, 0.7];
        let e = [0.5f32, 0.1, -0.9];
        let (a, b) = s.noising(99);
        let mut x: Vec<f32> = (0..3).map(|i| a * x0[i] + b * e[i]).collect();
        let ts = s.timesteps(10);
        for w in ts.windows(2) {
            s.step(&mut x, &e, w[0], Some(w[1]), 0.0, &[0.0; 3]);
        }
        s.step(&mut x, &e, 0, None, 0.0, &[0.0; 3]);
        for i in 0..3 {
            assert!((x[i] - x0[i]).abs() < 1e-5, "{x:?}");
        }
    }
}
