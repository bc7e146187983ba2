//! The training curriculum of the paper's Sec. III-C (Table IIc): the lifting policy learns
//! first on synthetic pre-grasps reached exactly, then on imprecise poses (the states at the
//! end of perturbed reaches of synthetic and generated grasps, objects moved by the fingers
//! included), then mostly on generated grasps.
//!
//! The tasks of a training run are split into three pools ([`Pool`]); every environment
//! reset draws a pool by the current period's weights and then a task of that pool
//! uniformly ([`TaskDraw`]). The trainer sets the weights between iterations, so the draws
//! of an iteration depend only on the environment's own stream and the iteration number,
//! whatever the thread count.

use std::ops::Range;
use std::sync::RwLock;

use serde::{Deserialize, Serialize};

use crate::math::Rng;

/// The task pools of a curriculum, in the order of a task list.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pool {
    /// Synthetic grasps reached without perturbation (period 1).
    Exact = 0,
    /// Perturbed reaches of the synthetic grasps (the tasks of a run without curriculum).
    Synthetic = 1,
    /// Perturbed reaches of generated grasps (input `generated`).
    Generated = 2,
}

/// The curriculum's parameters (`train_policy`'s `curriculum`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Curriculum {
    /// Period 1: iterations on synthetic pre-grasps reached exactly.
    pub exact: usize,
    /// Period 2: iterations on imprecise poses, perturbed reaches of the synthetic and the
    /// generated grasps (half each where both exist).
    pub imprecise: usize,
    /// Period 3 (the rest of the run): the share of generated grasps' tasks; the others are
    /// perturbed synthetic ones.
    pub generated_fraction: f64,
    /// No periods (Table IIc's w/o Curr.): from the first iteration every reset draws each
    /// pool that has tasks with equal probability.
    pub mixed: bool,
}

impl Default for Curriculum {
    fn default() -> Self {
        Curriculum {
            exact: 20,
            imprecise: 40,
            generated_fraction: 0.75,
            mixed: false,
        }
    }
}

impl Curriculum {
    /// The pools' weights (exact, synthetic, generated) at `iteration` (0-based).
    pub fn weights(&self, iteration: usize) -> [f64; 3] {
        if self.mixed {
            [1.0, 1.0, 1.0]
        } else if iteration < self.exact {
            [1.0, 0.0, 0.0]
        } else if iteration < self.exact + self.imprecise {
            [0.0, 1.0, 1.0]
        } else {
            [0.0, 1.0 - self.generated_fraction, self.generated_fraction]
        }
    }

    /// The period `iteration` is in: 1, 2 or 3 (0 when mixed).
    pub fn period(&self, iteration: usize) -> u8 {
        if self.mixed {
            0
        } else if iteration < self.exact {
            1
        } else if iteration < self.exact + self.imprecise {
            2
        } else {
            3
        }
    }
}

/// Which task a reset starts: pools of a task list (index ranges) and their weights, set by
/// the trainer between iterations and read by every environment's reset.
#[derive(Debug)]
pub struct TaskDraw {
    pools: [Range<usize>; 3],
    weights: RwLock<[f64; 3]>,
}

impl TaskDraw {
    /// Pools `pools` (exact, synthetic, generated; at least one not empty), all weighted 1.
    pub fn new(pools: [Range<usize>; 3]) -> TaskDraw {
        assert!(pools.iter().any(|r| !r.is_empty()), "at least one task");
        TaskDraw {
            pools,
            weights: RwLock::new([1.0; 3]),
        }
    }

    /// The pools' index ranges.
    pub fn pools(&self) -> &[Range<usize>; 3] {
        &self.pools
    }

    /// Sets the weights of the pools (negative ones count as 0). A weight on an empty pool
    /// is ignored; where every pool with tasks has weight 0, they are drawn equally.
    pub fn set_weights(&self, w: [f64; 3]) {
        *self.weights.write().expect("weights lock") = w.map(|v| v.max(0.0));
    }

    /// The weights the next draws use, 0 on empty pools, summing to 1.
    pub fn effective_weights(&self) -> [f64; 3] {
        let w = *self.weights.read().expect("weights lock");
        let mut eff = [0.0; 3];
        for k in 0..3 {
            if !self.pools[k].is_empty() {
                eff[k] = w[k];
            }
        }
        let sum: f64 = eff.iter().sum();
        if sum > 0.0 {
            return eff.map(|v| v / sum);
        }
        let present = self.pools.iter().filter(|r| !r.is_empty()).count() as f64;
        let mut even = [0.0; 3];
        for k in 0..3 {
            if !self.pools[k].is_empty() {
                even[k] = 1.0 / present;
            }
        }
        even
    }

    /// A task index: a pool by the weights, then a task of it uniformly.
    pub fn pick(&self, rng: &mut Rng) -> usize {
        let w = self.effective_weights();
        let u = rng.uniform();
        let mut acc = 0.0;
        let mut pool = None;
        for k in 0..3 {
            if w[k] > 0.0 {
                acc += w[k];
                pool = Some(k);
                if u < acc {
                    break;
                }
            }
        }
        let r = &self.pools[pool.expect("a pool with tasks")];
        r.start + (rng.next_u64() % r.len() as u64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_follow_the_schedule() {
        let c = Curriculum {
            exact: 2,
            imprecise: 3,
            generated_fraction: 0.8,
            mixed: false,
        };
        let periods: Vec<u8> = (0..7).map(|i| c.period(i)).collect();
        assert_eq!(periods, [1, 1, 2, 2, 2, 3, 3]);
        assert_eq!(c.weights(0), [1.0, 0.0, 0.0]);
        assert_eq!(c.weights(4), [0.0, 1.0, 1.0]);
        let w = c.weights(9);
        assert_eq!(w[0], 0.0);
        assert!((w[1] - 0.2).abs() < 1e-12 && (w[2] - 0.8).abs() < 1e-12);
        let mixed = Curriculum { mixed: true, ..c };
        assert_eq!(mixed.weights(0), [1.0; 3]);
        assert_eq!(mixed.period(100), 0);
    }

    #[test]
    fn draws_follow_the_weights_and_skip_empty_pools() {
        let draw = TaskDraw::new([0..10, 10..30, 30..30]);
        let mut rng = Rng::new(7);
        draw.set_weights([0.0, 1.0, 1.0]);
        // The generated pool is empty: every draw is a synthetic task.
        assert_eq!(draw.effective_weights(), [0.0, 1.0, 0.0]);
        assert!((0..1000).all(|_| (10..30).contains(&draw.pick(&mut rng))));
        draw.set_weights([0.25, 0.75, 0.0]);
        let n = 20_000;
        let exact = (0..n).filter(|_| draw.pick(&mut rng) < 10).count();
        let share = exact as f64 / n as f64;
        assert!((share - 0.25).abs() < 0.015, "exact share {share}");
        // Weight only on the empty pool: the pools with tasks, equally.
        draw.set_weights([0.0, 0.0, 1.0]);
        assert_eq!(draw.effective_weights(), [0.5, 0.5, 0.0]);
    }
}
