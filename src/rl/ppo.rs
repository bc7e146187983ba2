//! Proximal policy optimisation (Schulman et al. 2017) in burn on the `flex` CPU backend:
//! a Gaussian actor and a value critic (two tanh MLPs), generalised advantage estimation,
//! the clipped surrogate, a value loss and an entropy bonus, running observation
//! normalisation, and minibatch epochs with AdamW.
//!
//! Shapes: `N` environments, `T` steps per iteration (the horizon), `O` observation and `A`
//! action values; a rollout is `N * T` transitions, split into `minibatches` of
//! `N * T / minibatches` for each of `epochs` passes.
//!
//! Determinism: environments draw from their own streams (see [`super::env`]); action noise
//! and minibatch order come from the trainer's stream, drawn on one thread; so the same seed
//! and the same thread count give the same policy (burn's CPU kernels may sum in another
//! order on another thread count).

use burn::grad_clipping::GradientClippingConfig;
use burn::module::{Module, ModuleMapper, Param};
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::tanh;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::env::{Env, Envs, Episodes};
use crate::math::{Rng, mix_seed};

/// PPO's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Steps per environment per iteration (the horizon T).
    pub horizon: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    /// Discount.
    pub gamma: f64,
    /// GAE lambda.
    pub lambda: f64,
    /// Clip range of the probability ratio.
    pub clip: f64,
    /// Weight of the value loss.
    pub value_coef: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// AdamW learning rate.
    pub lr: f64,
    /// Gradient norm clip (0: none).
    pub max_grad_norm: f64,
    /// Hidden width of both MLPs (two layers each).
    pub hidden: usize,
    /// Initial log standard deviation of the actions.
    pub init_log_std: f64,
    /// Divide rewards by the running standard deviation of the discounted return (so the
    /// value targets stay near unit scale whatever the reward weights; the actor's
    /// gradient is then not drowned by the critic's under the shared norm clip).
    pub scale_rewards: bool,
    /// Seed of the weights, the action noise and the minibatch order.
    pub seed: u64,
    /// Start the action mean's layer at zero (weights and biases; Residual Policy Learning):
    /// the untrained policy's mean action is 0, the scripted baseline exactly. Left out of
    /// the printed parameters when false.
    #[serde(skip_serializing_if = "is_false")]
    pub zero_init: bool,
    /// Critic burn-in: the first this many iterations update the critic alone (the actor's
    /// weights and log standard deviation stay as they are), so that the values are the
    /// base controller's before the actor follows their advantages. Left out when 0.
    #[serde(skip_serializing_if = "is_zero_usize")]
    pub burn_in: usize,
    /// KL-adaptive learning rate: after each iteration the rate is divided by 1.5 when the
    /// mean approximate KL exceeded twice this target and multiplied by 1.5 when it was under
    /// half of it, within [lr / 100, lr * 10] (`lr` the start). 0: a fixed rate, and left out.
    #[serde(skip_serializing_if = "is_zero_f64")]
    pub target_kl: f64,
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_zero_usize(v: &usize) -> bool {
    *v == 0
}

fn is_zero_f64(v: &f64) -> bool {
    *v == 0.0
}

impl Default for PpoConfig {
    fn default() -> Self {
        // The lifting task's settings (train_policy's defaults): short horizons over many
        // environments, exploration close to the scripted baseline (std e^-1.6 = 0.2 of the
        // residual ranges), scaled rewards.
        PpoConfig {
            horizon: 16,
            epochs: 4,
            minibatches: 4,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            lr: 3e-4,
            max_grad_norm: 0.5,
            hidden: 64,
            init_log_std: -1.6,
            scale_rewards: true,
            seed: 0,
            zero_init: false,
            burn_in: 0,
            target_kl: 0.0,
        }
    }
}

/// Running mean and variance of observations (Chan et al.'s parallel update), applied as
/// (o - mean) / sqrt(var + 1e-8), clipped to +-10.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNorm {
    /// Observations seen.
    pub count: f64,
    /// Per value.
    pub mean: Vec<f64>,
    /// Per value.
    pub var: Vec<f64>,
}

impl ObsNorm {
    /// Identity for `n` values.
    pub fn new(n: usize) -> ObsNorm {
        ObsNorm {
            count: 1e-4,
            mean: vec![0.0; n],
            var: vec![1.0; n],
        }
    }

    /// Folds in a batch of observations (rows of `mean.len()`).
    pub fn update(&mut self, batch: &[f32]) {
        let n = self.mean.len();
        let rows = batch.len() / n;
        if rows == 0 {
            return;
        }
        let m = rows as f64;
        for i in 0..n {
            let mean = batch
                .iter()
                .skip(i)
                .step_by(n)
                .map(|&v| f64::from(v))
                .sum::<f64>()
                / m;
            let var = batch
                .iter()
                .skip(i)
                .step_by(n)
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / m;
            let delta = mean - self.mean[i];
            let total = self.count + m;
            let new_mean = self.mean[i] + delta * m / total;
            let m2 = self.var[i] * self.count + var * m + delta * delta * self.count * m / total;
            self.mean[i] = new_mean;
            self.var[i] = m2 / total;
        }
        self.count += m;
    }

    /// The normalised observations.
    pub fn apply(&self, batch: &[f32]) -> Vec<f32> {
        let n = self.mean.len();
        batch
            .iter()
            .enumerate()
            .map(|(k, &v)| {
                let i = k % n;
                ((f64::from(v) - self.mean[i]) / (self.var[i] + 1e-8).sqrt()).clamp(-10.0, 10.0)
                    as f32
            })
            .collect()
    }
}

/// The actor (Gaussian mean and a state-independent log standard deviation) and the critic.
#[derive(Module, Debug)]
pub struct ActorCritic {
    actor1: Linear,
    actor2: Linear,
    mean: Linear,
    critic1: Linear,
    critic2: Linear,
    value: Linear,
    log_std: Param<Tensor<1>>,
}

impl ActorCritic {
    /// A network for `obs` inputs and `act` actions, its weights drawn from `seed`.
    pub fn new(obs: usize, act: usize, cfg: &PpoConfig, device: &Device) -> ActorCritic {
        let h = cfg.hidden;
        let net = ActorCritic {
            actor1: LinearConfig::new(obs, h).init(device),
            actor2: LinearConfig::new(h, h).init(device),
            mean: LinearConfig::new(h, act).init(device),
            critic1: LinearConfig::new(obs, h).init(device),
            critic2: LinearConfig::new(h, h).init(device),
            value: LinearConfig::new(h, 1).init(device),
            log_std: Param::from_tensor(Tensor::<1>::zeros([act], device)),
        };
        net.map(&mut Init {
            rng: Rng::new(mix_seed(cfg.seed, 0x0061_6374_6f72)),
            path: Vec::new(),
            log_std: cfg.init_log_std as f32,
            zero_mean: cfg.zero_init,
        })
    }

    /// Action means `[B, A]` and values `[B, 1]` of normalised observations `[B, O]`.
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let a = tanh(self.actor2.forward(tanh(self.actor1.forward(obs.clone()))));
        let c = tanh(self.critic2.forward(tanh(self.critic1.forward(obs))));
        (self.mean.forward(a), self.value.forward(c))
    }

    /// The log standard deviations `[A]`.
    pub fn log_std(&self) -> Tensor<1> {
        self.log_std.val()
    }
}

/// `m` with seeded weights ([`Init`]'s rule), `log_std` for parameters of that name.
pub(super) fn seeded<M: Module>(m: M, seed: u64, log_std: f32) -> M {
    m.map(&mut Init {
        rng: Rng::new(seed),
        path: Vec::new(),
        log_std,
        zero_mean: false,
    })
}

/// Seeded weights: linear weights uniform in +-gain * sqrt(3 / fan-in) (unit variance
/// outputs for unit inputs), gain 0.01 for the action mean (actions start near zero), biases
/// zero, the log standard deviation constant. With `zero_mean` (`zero_init`) the action
/// mean's weights are zero too, drawn and then dropped so that every other weight is the
/// same as without.
struct Init {
    rng: Rng,
    path: Vec<String>,
    log_std: f32,
    zero_mean: bool,
}

impl ModuleMapper for Init {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let last = self.path.last().cloned().unwrap_or_default();
        let parent = self.path.iter().rev().nth(1).cloned().unwrap_or_default();
        let (rng, log_std, zero_mean) = (&mut self.rng, self.log_std, self.zero_mean);
        param.map(|t| {
            let dims: Vec<usize> = t.shape().iter().copied().collect();
            let n: usize = dims.iter().product();
            let values: Vec<f32> = if last == "log_std" {
                vec![log_std; n]
            } else if last == "weight" && D == 2 {
                let gain = if parent == "mean" { 0.01 } else { 1.0 };
                let bound = gain * (3.0 / dims[0] as f64).sqrt();
                let drawn: Vec<f32> = (0..n).map(|_| rng.range(-bound, bound) as f32).collect();
                if zero_mean && parent == "mean" {
                    vec![0.0; n]
                } else {
                    drawn
                }
            } else {
                vec![0.0; n]
            };
            let device = t.device();
            let grad = t.is_require_grad();
            Tensor::<D>::from_data(TensorData::new(values, dims.clone()), &device)
                .set_require_grad(grad)
        })
    }
}

/// What a checkpoint holds for [`Ppo::restore`].
pub struct Restore<'a> {
    /// The network's tensors by path.
    pub tensors: &'a crate::nn::Tensors,
    /// The observation normaliser.
    pub obs_norm: &'a ObsNorm,
    /// The return statistics.
    pub return_norm: &'a ObsNorm,
    /// Iterations done.
    pub iteration: usize,
    /// Environment steps taken.
    pub env_steps: u64,
}

/// What one iteration did.
#[derive(Debug, Clone, PartialEq)]
pub struct Iteration {
    /// Iterations done (from 1).
    pub iteration: usize,
    /// Environment steps so far.
    pub env_steps: u64,
    /// Episodes that ended during this iteration's rollout.
    pub episodes: Episodes,
    /// Mean clipped-surrogate loss over the updates.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Entropy of the action distribution (per action vector) after the updates.
    pub entropy: f64,
    /// Mean approximate KL divergence old -> new over the updates.
    pub approx_kl: f64,
    /// The learning rate of this iteration's updates (`target_kl` adapts it).
    pub lr: f64,
    /// Whether this iteration was a critic burn-in (the actor unchanged).
    pub burn_in: bool,
    /// Seconds collecting the rollout (environments and policy inference).
    pub rollout_s: f64,
    /// Seconds of the minibatch updates.
    pub update_s: f64,
}

/// PPO over a batch of environments.
pub struct Ppo<E: Env> {
    envs: Envs<E>,
    cfg: PpoConfig,
    device: Device,
    model: Option<ActorCritic>,
    optim: ModuleOptimizer,
    norm: ObsNorm,
    /// Running statistics of the discounted return (for `scale_rewards`).
    ret_norm: ObsNorm,
    /// Each environment's discounted return so far.
    ret_acc: Vec<f64>,
    rng: Rng,
    iteration: usize,
    env_steps: u64,
    /// The current learning rate (`cfg.lr` unless `target_kl` adapts it).
    lr: f64,
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

impl<E: Env> Ppo<E> {
    /// A trainer with fresh weights over `envs` (already reset).
    pub fn new(envs: Envs<E>, cfg: PpoConfig) -> Ppo<E> {
        let device = Device::flex().autodiff();
        let model = ActorCritic::new(envs.obs_len(), envs.act_len(), &cfg, &device);
        let mut adam = AdamWConfig::new().with_weight_decay(0.0);
        if cfg.max_grad_norm > 0.0 {
            adam = adam
                .with_grad_clipping(Some(GradientClippingConfig::Norm(cfg.max_grad_norm as f32)));
        }
        let norm = ObsNorm::new(envs.obs_len());
        let ret_acc = vec![0.0; envs.len()];
        Ppo {
            envs,
            cfg,
            device,
            model: Some(model),
            optim: adam.init(),
            norm,
            ret_norm: ObsNorm::new(1),
            ret_acc,
            rng: Rng::new(mix_seed(cfg.seed, 0x0070_706f)),
            iteration: 0,
            env_steps: 0,
            lr: cfg.lr,
        }
    }

    /// The learning rate of the next iteration.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// The observation normaliser.
    pub fn obs_norm(&self) -> &ObsNorm {
        &self.norm
    }

    /// The running statistics of the discounted return (`scale_rewards`).
    pub fn return_norm(&self) -> &ObsNorm {
        &self.ret_norm
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// Iterations done.
    pub fn iterations(&self) -> usize {
        self.iteration
    }

    /// Environment (control) steps taken.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Every tensor of the network: (path, shape, values).
    pub fn parameters(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        crate::nn::parameters(self.model())
    }

    /// Continues from a checkpoint: its weights (bit-exact), normalisers and counters. The
    /// optimiser's moments and the environments start afresh, so a resumed run is not the
    /// bit-for-bit continuation of the interrupted one.
    pub fn restore(&mut self, from: Restore<'_>) -> Result<(), crate::nn::LoadError> {
        let model = self.model.take().expect("a model between iterations");
        match crate::nn::load_parameters(model, from.tensors) {
            Ok(m) => self.model = Some(m),
            Err(e) => {
                // Keep a model in place (fresh weights) so the trainer stays usable.
                self.model = Some(ActorCritic::new(
                    self.envs.obs_len(),
                    self.envs.act_len(),
                    &self.cfg,
                    &self.device,
                ));
                return Err(e);
            }
        }
        self.norm = from.obs_norm.clone();
        self.ret_norm = from.return_norm.clone();
        self.iteration = from.iteration;
        self.env_steps = from.env_steps;
        self.rng = Rng::new(mix_seed(self.cfg.seed ^ from.iteration as u64, 0x0070_706f));
        Ok(())
    }

    /// The network (for inference: `.valid()`).
    pub fn model(&self) -> &ActorCritic {
        self.model.as_ref().expect("a model between iterations")
    }

    fn tensor2(&self, v: Vec<f32>, rows: usize, cols: usize) -> Tensor<2> {
        Tensor::<2>::from_data(TensorData::new(v, [rows, cols]), &self.device)
    }

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().expect("f32")
    }

    /// Collects one rollout and updates the policy on it.
    pub fn iterate(&mut self) -> Iteration {
        let (n, o, a, h) = (
            self.envs.len(),
            self.envs.obs_len(),
            self.envs.act_len(),
            self.cfg.horizon,
        );
        let started = std::time::Instant::now();
        let model = self.model.take().expect("a model between iterations");
        let infer = model.valid();
        let mut obs_buf = Vec::with_capacity(h * n * o);
        let mut act_buf = Vec::with_capacity(h * n * a);
        let mut logp_buf = Vec::with_capacity(h * n);
        let mut val_buf = Vec::with_capacity(h * n);
        let mut rew_buf = Vec::with_capacity(h * n);
        let mut done_buf = Vec::with_capacity(h * n);
        let mut episodes = Episodes::default();
        let log_std: Vec<f32> = infer
            .log_std()
            .into_data()
            .try_into_vec::<f32>()
            .expect("f32");
        let std: Vec<f32> = log_std.iter().map(|v| v.exp()).collect();
        let logp_const =
            log_std.iter().map(|&v| f64::from(v)).sum::<f64>() + 0.5 * a as f64 * LN_2PI;
        for _ in 0..h {
            let raw = self.envs.observations().to_vec();
            self.norm.update(&raw);
            let x = self.norm.apply(&raw);
            let (mu, v) = infer.forward(self.tensor2(x.clone(), n, o));
            let (mu, v) = (Self::values(mu), Self::values(v));
            let mut actions = vec![0.0f32; n * a];
            let mut logps = vec![0.0f32; n];
            for e in 0..n {
                let mut lp = 0.0f64;
                for j in 0..a {
                    let z = self.rng.normal() as f32;
                    actions[e * a + j] = mu[e * a + j] + std[j] * z;
                    lp += -0.5 * f64::from(z * z);
                }
                logps[e] = (lp - logp_const) as f32;
            }
            let (outcomes, ended) = self.envs.step(&actions);
            obs_buf.extend_from_slice(&x);
            act_buf.extend_from_slice(&actions);
            logp_buf.extend_from_slice(&logps);
            val_buf.extend_from_slice(&v);
            if self.cfg.scale_rewards {
                let gamma = self.cfg.gamma;
                let rets: Vec<f32> = self
                    .ret_acc
                    .iter_mut()
                    .zip(&outcomes)
                    .map(|(r, out)| {
                        *r = *r * gamma + f64::from(out.reward);
                        *r as f32
                    })
                    .collect();
                self.ret_norm.update(&rets);
                let scale = 1.0 / (self.ret_norm.var[0] + 1e-8).sqrt().max(1e-4);
                rew_buf.extend(
                    outcomes
                        .iter()
                        .map(|out| (f64::from(out.reward) * scale) as f32),
                );
                for (r, out) in self.ret_acc.iter_mut().zip(&outcomes) {
                    if out.done {
                        *r = 0.0;
                    }
                }
            } else {
                rew_buf.extend(outcomes.iter().map(|out| out.reward));
            }
            done_buf.extend(outcomes.iter().map(|out| out.done));
            episodes.returns.extend(ended.returns);
            episodes.successes.extend(ended.successes);
        }
        self.env_steps += (h * n) as u64;
        let last_v = {
            let x = self.norm.apply(self.envs.observations());
            let (_, v) = infer.forward(self.tensor2(x, n, o));
            Self::values(v)
        };

        let rollout_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        // Generalised advantage estimation, backwards over the horizon.
        let (gamma, lambda) = (self.cfg.gamma as f32, self.cfg.lambda as f32);
        let mut adv = vec![0.0f32; h * n];
        for e in 0..n {
            let mut gae = 0.0f32;
            for s in (0..h).rev() {
                let k = s * n + e;
                let next_v = if s + 1 < h { val_buf[k + n] } else { last_v[e] };
                let keep = if done_buf[k] { 0.0 } else { 1.0 };
                let delta = rew_buf[k] + gamma * next_v * keep - val_buf[k];
                gae = delta + gamma * lambda * keep * gae;
                adv[k] = gae;
            }
        }
        let ret: Vec<f32> = adv.iter().zip(&val_buf).map(|(a, v)| a + v).collect();

        // Minibatch epochs.
        let total = h * n;
        let mb = (total / self.cfg.minibatches.max(1)).max(1);
        let mut model = model;
        let (mut pl, mut vl, mut kl, mut updates) = (0.0f64, 0.0f64, 0.0f64, 0usize);
        // Critic burn-in: the loss is the value's alone, so the actor gets no gradient.
        let burn_in = self.iteration < self.cfg.burn_in;
        for _ in 0..self.cfg.epochs {
            let mut order: Vec<usize> = (0..total).collect();
            for i in (1..total).rev() {
                let j = (self.rng.next_u64() % (i as u64 + 1)) as usize;
                order.swap(i, j);
            }
            for chunk in order.chunks(mb) {
                let m = chunk.len();
                let pick = |src: &[f32], w: usize| -> Vec<f32> {
                    chunk
                        .iter()
                        .flat_map(|&k| src[k * w..(k + 1) * w].iter().copied())
                        .collect()
                };
                let mut a_mb = pick(&adv, 1);
                let mean = a_mb.iter().sum::<f32>() / m as f32;
                let sd = (a_mb.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / m as f32).sqrt();
                for v in &mut a_mb {
                    *v = (*v - mean) / (sd + 1e-8);
                }
                let obs_t = self.tensor2(pick(&obs_buf, o), m, o);
                let act_t = self.tensor2(pick(&act_buf, a), m, a);
                let old_t = self.tensor2(pick(&logp_buf, 1), m, 1);
                let adv_t = self.tensor2(a_mb, m, 1);
                let ret_t = self.tensor2(pick(&ret, 1), m, 1);

                let (mu, v) = model.forward(obs_t);
                let log_std = model.log_std().unsqueeze::<2>().repeat_dim(0, m);
                let z = (act_t - mu) / log_std.clone().exp();
                let logp = (z.powi_scalar(2) * (-0.5) - log_std)
                    .sum_dim(1)
                    .sub_scalar(0.5 * a as f64 * LN_2PI);
                let log_ratio = logp - old_t;
                let ratio = log_ratio.clone().exp();
                let clip = self.cfg.clip;
                let s1 = ratio.clone() * adv_t.clone();
                let s2 = ratio.clone().clamp(1.0 - clip, 1.0 + clip) * adv_t;
                let policy = s1.min_pair(s2).mean().neg();
                let value = (v - ret_t).powi_scalar(2).mean();
                let entropy = model
                    .log_std()
                    .sum()
                    .add_scalar(0.5 * a as f64 * (1.0 + LN_2PI));
                let loss = if burn_in {
                    value.clone().mul_scalar(self.cfg.value_coef)
                } else {
                    policy.clone() + value.clone().mul_scalar(self.cfg.value_coef)
                        - entropy.mul_scalar(self.cfg.entropy_coef)
                };
                // Approximate KL (Schulman's k3 estimator): mean((r - 1) - log r).
                let k3 = (ratio.sub_scalar(1.0) - log_ratio).mean();
                pl += f64::from(scalar(policy.clone()));
                vl += f64::from(scalar(value.clone()));
                kl += f64::from(scalar(k3));
                updates += 1;
                let grads = GradientsParams::from_grads(loss.backward(), &model);
                model = self.optim.step(self.lr, model, grads);
            }
        }
        let entropy = scalar(
            model
                .log_std()
                .sum()
                .add_scalar(0.5 * a as f64 * (1.0 + LN_2PI)),
        );
        self.model = Some(model);
        self.iteration += 1;
        let u = updates.max(1) as f64;
        let lr = self.lr;
        let target = self.cfg.target_kl;
        if target > 0.0 && !burn_in {
            let mean_kl = kl / u;
            if mean_kl > 2.0 * target {
                self.lr /= 1.5;
            } else if mean_kl < 0.5 * target {
                self.lr *= 1.5;
            }
            self.lr = self.lr.clamp(self.cfg.lr / 100.0, self.cfg.lr * 10.0);
        }
        Iteration {
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes,
            policy_loss: pl / u,
            value_loss: vl / u,
            entropy: f64::from(entropy),
            approx_kl: kl / u,
            lr,
            burn_in,
            rollout_s,
            update_s: started.elapsed().as_secs_f64(),
        }
    }

    /// Runs the current policy's mean action (no noise) for `steps` steps on every
    /// environment, with no learning; returns the episodes that ended.
    pub fn evaluate(&mut self, steps: usize) -> Episodes {
        let (n, o) = (self.envs.len(), self.envs.obs_len());
        let infer = self.model().valid();
        let mut episodes = Episodes::default();
        for _ in 0..steps {
            let x = self.norm.apply(self.envs.observations());
            let t = Tensor::<2>::from_data(TensorData::new(x, [n, o]), &self.device);
            let (mu, _) = infer.forward(t);
            let (_, ended) = self.envs.step(&Self::values(mu));
            episodes.returns.extend(ended.returns);
            episodes.successes.extend(ended.successes);
        }
        episodes
    }
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_into_vec::<f32>().expect("f32")[0]
}
