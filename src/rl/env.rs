//! Environments for the PPO trainer: the [`Env`] trait, a batch of environments stepped in
//! parallel on rayon ([`Envs`]), and a toy task ([`PointReach`]) that tests the trainer.
//!
//! Each environment owns its random stream, derived from (seed, index), and is reset from it,
//! so a batch gives the same episodes on any number of threads.

use rayon::prelude::*;

use crate::math::{Rng, mix_seed};

/// What one step of an environment gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// The reward of the step.
    pub reward: f32,
    /// The episode ended with this step (the environment is reset after it).
    pub done: bool,
    /// When `done`: whether the episode succeeded.
    pub success: bool,
}

/// A task a policy acts in: fixed observation and action sizes, actions in [-1, 1].
pub trait Env: Send {
    /// Observation length.
    fn obs_len(&self) -> usize;
    /// Action length.
    fn act_len(&self) -> usize;
    /// Starts an episode, drawing what it needs from `rng`; writes the first observation.
    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]);
    /// Applies an action (each value in [-1, 1]) and writes the next observation.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Outcome;
}

/// Episodes that ended during some steps: their returns and successes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Episodes {
    /// Undiscounted return of each finished episode.
    pub returns: Vec<f32>,
    /// Success of each finished episode.
    pub successes: Vec<bool>,
}

impl Episodes {
    /// Finished episodes.
    pub fn len(&self) -> usize {
        self.returns.len()
    }

    /// Whether none finished.
    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }

    /// Fraction of successes (0 when none finished).
    pub fn success_rate(&self) -> f64 {
        if self.successes.is_empty() {
            return 0.0;
        }
        self.successes.iter().filter(|&&s| s).count() as f64 / self.successes.len() as f64
    }

    /// Mean return (0 when none finished).
    pub fn mean_return(&self) -> f64 {
        if self.returns.is_empty() {
            return 0.0;
        }
        self.returns.iter().map(|&r| f64::from(r)).sum::<f64>() / self.returns.len() as f64
    }
}

/// A batch of environments of one kind with their streams and current observations.
pub struct Envs<E: Env> {
    envs: Vec<E>,
    rngs: Vec<Rng>,
    /// Current observations, `len * obs_len`.
    obs: Vec<f32>,
    returns: Vec<f32>,
    obs_len: usize,
    act_len: usize,
}

impl<E: Env> Envs<E> {
    /// Resets every environment; environment `i` draws from the stream (seed, i).
    pub fn new(mut envs: Vec<E>, seed: u64) -> Envs<E> {
        assert!(!envs.is_empty(), "at least one environment");
        let (obs_len, act_len) = (envs[0].obs_len(), envs[0].act_len());
        let mut rngs: Vec<Rng> = (0..envs.len())
            .map(|i| Rng::new(mix_seed(seed ^ 0x656e_7673, i as u64)))
            .collect();
        let mut obs = vec![0.0; envs.len() * obs_len];
        envs.par_iter_mut()
            .zip(rngs.par_iter_mut())
            .zip(obs.par_chunks_mut(obs_len))
            .for_each(|((e, r), o)| e.reset(r, o));
        let returns = vec![0.0; envs.len()];
        Envs {
            envs,
            rngs,
            obs,
            returns,
            obs_len,
            act_len,
        }
    }

    /// Number of environments.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are none (never: [`Envs::new`] needs one).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Observation length.
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// Action length.
    pub fn act_len(&self) -> usize {
        self.act_len
    }

    /// Current observations, `len * obs_len`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Steps every environment with its action (`len * act_len`, clipped to [-1, 1]);
    /// environments whose episode ended are reset (their observation is the new episode's
    /// first). Returns each step's outcome and the episodes that ended.
    pub fn step(&mut self, actions: &[f32]) -> (Vec<Outcome>, Episodes) {
        assert_eq!(actions.len(), self.envs.len() * self.act_len);
        let (ol, al) = (self.obs_len, self.act_len);
        let outcomes: Vec<Outcome> = self
            .envs
            .par_iter_mut()
            .zip(self.rngs.par_iter_mut())
            .zip(self.obs.par_chunks_mut(ol))
            .zip(actions.par_chunks(al))
            .map(|(((e, r), o), a)| {
                let clipped: Vec<f32> = a.iter().map(|v| v.clamp(-1.0, 1.0)).collect();
                let out = e.step(&clipped, o);
                if out.done {
                    e.reset(r, o);
                }
                out
            })
            .collect();
        let mut episodes = Episodes::default();
        for (ret, out) in self.returns.iter_mut().zip(&outcomes) {
            *ret += out.reward;
            if out.done {
                episodes.returns.push(*ret);
                episodes.successes.push(out.success);
                *ret = 0.0;
            }
        }
        (outcomes, episodes)
    }
}

/// The toy task the trainer is tested on: a point on a line must stop within `tolerance`
/// of a goal. Observation: position, goal, time left (fraction); action: a velocity in
/// [-1, 1] (times `speed` per step). Reward: minus the distance each step, plus 1 at the end
/// when within tolerance (success). A random policy succeeds in about 5% of episodes.
#[derive(Debug, Clone)]
pub struct PointReach {
    x: f32,
    goal: f32,
    t: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Distance per step at full action.
    pub speed: f32,
    /// Success radius.
    pub tolerance: f32,
}

impl Default for PointReach {
    fn default() -> Self {
        PointReach {
            x: 0.0,
            goal: 0.0,
            t: 0,
            steps: 20,
            speed: 0.15,
            tolerance: 0.05,
        }
    }
}

impl PointReach {
    fn observe(&self, obs: &mut [f32]) {
        obs[0] = self.x;
        obs[1] = self.goal;
        obs[2] = 1.0 - self.t as f32 / self.steps as f32;
    }
}

impl Env for PointReach {
    fn obs_len(&self) -> usize {
        3
    }

    fn act_len(&self) -> usize {
        1
    }

    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]) {
        self.x = rng.range(-1.0, 1.0) as f32;
        self.goal = rng.range(-1.0, 1.0) as f32;
        self.t = 0;
        self.observe(obs);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Outcome {
        self.x = (self.x + self.speed * action[0]).clamp(-1.5, 1.5);
        self.t += 1;
        let d = (self.x - self.goal).abs();
        let done = self.t >= self.steps;
        let success = done && d < self.tolerance;
        self.observe(obs);
        Outcome {
            reward: -d + if success { 1.0 } else { 0.0 },
            done,
            success,
        }
    }
}
