//! A trained lifting policy as the rollout stage runs it: the actor of [`super::ppo`]'s
//! actor-critic evaluated in plain Rust (two tanh layers and the linear mean; the mean
//! action, no noise), with the observation normaliser it was trained with, and the
//! configuration a policy table carries so that a policy for another hand or another
//! observation layout is refused by name.

use serde::{Deserialize, Serialize};

use super::layout::{LAYOUT, LiftConfig, act_len, obs_len};
use super::ppo::{ObsNorm, PpoConfig};
use crate::nn::Tensors;

/// What a policy table's `config` column holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Observation/action layout ([`LAYOUT`] when trained by this build).
    pub layout: String,
    /// The execution hand's name.
    pub hand: String,
    /// Its model hash (`HandModel::content_hash`).
    pub hand_hash: String,
    /// Its degrees of freedom.
    pub dofs: usize,
    /// Observation length.
    pub obs_len: usize,
    /// Action length.
    pub act_len: usize,
    /// The environment it was trained in (control rate, residual ranges, reward weights).
    pub lift: LiftConfig,
    /// PPO's settings.
    pub ppo: PpoConfig,
    /// The observation normaliser.
    pub obs_norm: ObsNorm,
    /// The return statistics (to resume `scale_rewards`).
    pub return_norm: ObsNorm,
    /// Iterations done.
    pub iteration: usize,
    /// Control steps taken by all environments.
    pub env_steps: u64,
}

/// Why a policy table does not fit the hand or the environment it is asked to drive.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// Trained for another hand.
    #[error(
        "policy table {table} was trained for hand {policy_hand} (model hash {policy_hash}) but this stage drives {hand} (hash {hash})"
    )]
    OtherHand {
        /// Table name.
        table: String,
        /// The policy's hand.
        policy_hand: String,
        /// Its hash.
        policy_hash: String,
        /// Ours.
        hand: String,
        /// Our hash.
        hash: String,
    },
    /// Another observation layout.
    #[error(
        "policy table {table} observes {policy_obs} values in layout {policy_layout:?} and acts with {policy_act}, but this build's lifting environment gives {obs} values in layout {layout:?} and takes {act}"
    )]
    OtherLayout {
        /// Table name.
        table: String,
        /// The policy's layout.
        policy_layout: String,
        /// Its observation length.
        policy_obs: usize,
        /// Its action length.
        policy_act: usize,
        /// Ours.
        layout: String,
        /// Our observation length.
        obs: usize,
        /// Our action length.
        act: usize,
    },
    /// The tensors do not form the actor.
    #[error("policy table {table}: {message}")]
    Tensors {
        /// Table name.
        table: String,
        /// What is wrong (names the tensor).
        message: String,
    },
}

impl PolicyConfig {
    /// Refuses a policy that was not trained for this hand (`hand`, its hash and dofs) and
    /// this build's observation layout; `table` names the table in the error.
    pub fn check_fits(
        &self,
        table: &str,
        hand: &str,
        hash: &str,
        dofs: usize,
    ) -> Result<(), PolicyError> {
        if self.hand != hand || self.hand_hash != hash {
            return Err(PolicyError::OtherHand {
                table: table.into(),
                policy_hand: self.hand.clone(),
                policy_hash: self.hand_hash.clone(),
                hand: hand.into(),
                hash: hash.into(),
            });
        }
        let (obs, act) = (obs_len(dofs, &self.lift), act_len(dofs, &self.lift));
        if self.layout != LAYOUT || self.obs_len != obs || self.act_len != act {
            return Err(PolicyError::OtherLayout {
                table: table.into(),
                policy_layout: self.layout.clone(),
                policy_obs: self.obs_len,
                policy_act: self.act_len,
                layout: LAYOUT.into(),
                obs,
                act,
            });
        }
        Ok(())
    }
}

/// One dense layer: `y = x W + b`, `W` stored `[inputs, outputs]` row-major (burn's layout).
#[derive(Debug, Clone)]
pub(super) struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
    /// Output width.
    pub(super) outputs: usize,
}

impl Dense {
    /// Tensors `{name}.weight` and `{name}.bias` of `tensors`, for `inputs` inputs.
    pub(super) fn of(tensors: &Tensors, name: &str, inputs: usize) -> Result<Dense, String> {
        let get = |t: &str| {
            tensors
                .get(&format!("{name}.{t}"))
                .ok_or_else(|| format!("no tensor {name}.{t}"))
        };
        let (ws, w) = get("weight")?;
        let (bs, b) = get("bias")?;
        if ws.len() != 2 || ws[0] != inputs || bs.as_slice() != [ws[1]] {
            return Err(format!(
                "tensor {name}.weight has shape {ws:?} and {name}.bias {bs:?}; expected [{inputs}, n] and [n]"
            ));
        }
        Ok(Dense {
            w: w.clone(),
            b: b.clone(),
            inputs,
            outputs: ws[1],
        })
    }

    /// Its tensors `{name}.weight` and `{name}.bias`: (path, shape, values).
    pub(super) fn tensors(&self, name: &str) -> [(String, Vec<usize>, Vec<f32>); 2] {
        [
            (
                format!("{name}.weight"),
                vec![self.inputs, self.outputs],
                self.w.clone(),
            ),
            (format!("{name}.bias"), vec![self.outputs], self.b.clone()),
        ]
    }

    /// `y = x W + b`.
    pub(super) fn apply(&self, x: &[f32], y: &mut Vec<f32>) {
        y.clear();
        y.extend_from_slice(&self.b);
        for (i, &xi) in x.iter().enumerate().take(self.inputs) {
            let row = &self.w[i * self.outputs..(i + 1) * self.outputs];
            for (yo, w) in y.iter_mut().zip(row) {
                *yo += xi * w;
            }
        }
    }
}

/// The actor of a policy table, ready to act.
#[derive(Debug, Clone)]
pub struct Policy {
    /// What the table says of it.
    pub config: PolicyConfig,
    layers: [Dense; 3],
}

impl Policy {
    /// The actor of `tensors` (paths as [`super::ActorCritic`] names them).
    pub fn new(config: PolicyConfig, tensors: &Tensors) -> Result<Policy, String> {
        let l1 = Dense::of(tensors, "actor1", config.obs_len)?;
        let l2 = Dense::of(tensors, "actor2", l1.outputs)?;
        let l3 = Dense::of(tensors, "mean", l2.outputs)?;
        if l3.outputs != config.act_len {
            return Err(format!(
                "tensor mean.weight gives {} actions, the config says {}",
                l3.outputs, config.act_len
            ));
        }
        if config.obs_norm.mean.len() != config.obs_len {
            return Err(format!(
                "the observation normaliser has {} values, the config says {}",
                config.obs_norm.mean.len(),
                config.obs_len
            ));
        }
        Ok(Policy {
            config,
            layers: [l1, l2, l3],
        })
    }

    /// The mean action (clipped to [-1, 1]) for a raw observation.
    pub fn act(&self, obs: &[f32], action: &mut [f32]) {
        let x = self.config.obs_norm.apply(obs);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        self.layers[0].apply(&x, &mut a);
        a.iter_mut().for_each(|v| *v = v.tanh());
        self.layers[1].apply(&a, &mut b);
        b.iter_mut().for_each(|v| *v = v.tanh());
        self.layers[2].apply(&b, &mut a);
        for (o, v) in action.iter_mut().zip(&a) {
            *o = v.clamp(-1.0, 1.0);
        }
    }
}
