//! Training the denoiser (noise prediction, Ho et al.'s simple loss) and sampling from it.
//!
//! Training draws batches of placements of one object count and grasps of each (see
//! [`Sampler`]); each placement's objects are encoded once per batch. Every random number
//! (batches, timesteps, noise, initial weights) comes from seeded streams of this crate, a
//! function of (seed, step), so a run is reproducible for the same thread count and a resumed
//! run draws the batches the uninterrupted run would have drawn.

use std::collections::BTreeMap;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::data::{BatchPick, Condition, Example, Normalisation, Sampler, Shaping};
use super::ddpm::Schedule;
use super::model::{
    Denoiser, LoadError, NetConfig, ObjectInputs, Tensors, load_parameters,
    load_parameters_with_ids, parameter_ids, parameters,
};
use crate::math::{Rng, mix_seed};
use crate::nn::Parameter;

/// What the network outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prediction {
    /// The clean values x_0 (the default: see [`Diffusion`]), preconditioned as in Karras
    /// et al. 2022: x_0 = c_skip(t) x_t + c_out(t) F with c_skip the best linear guess of x_0
    /// from x_t and c_out the spread around it, so the network F has a unit-variance target
    /// at every t and near t = 0 only corrects its input.
    Sample,
    /// The noise (Ho et al.'s epsilon).
    Noise,
}

/// The covariance of the diffusion's noise.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Noise {
    /// Shaped like the training values' second moments (see [`super::data::Shaping`]).
    Data,
    /// Isotropic on the normalised values (Ho et al.).
    Isotropic,
}

/// The diffusion schedule's parameters (the paper: T = 100, beta 1e-4 .. 1e-2).
///
/// With the paper's schedule about 60% of the signal's variance survives at t = T
/// (alpha-bar_T = 0.60), so sampling from pure noise starts where training never was: a
/// noise predictor extrapolates there and its samples land tens of millimetres off; a sample
/// (x_0) predictor answers with what it learnt. Hence `prediction = "sample"` by default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Diffusion {
    /// Diffusion steps T.
    pub diffusion_steps: usize,
    /// beta_1.
    pub beta_start: f64,
    /// beta_T.
    pub beta_end: f64,
    /// What the network predicts.
    pub prediction: Prediction,
    /// The normalised values (unit variance per coordinate) are multiplied by this before
    /// noising, so that little of their structure survives at t = T and the sampler's
    /// starting distribution, N(0, alpha-bar_T scale^2 + 1 - alpha-bar_T), is nearly the
    /// forward process's.
    pub data_scale: f64,
    /// The noise's covariance.
    pub noise: Noise,
    /// With `noise = "data"`: the least variance the shaping assumes, as a fraction of the
    /// values' mean variance (in a direction the data does not vary in, the noise is
    /// sqrt(noise_floor) times the isotropic noise).
    pub noise_floor: f64,
}

impl Default for Diffusion {
    fn default() -> Self {
        Diffusion {
            diffusion_steps: 100,
            beta_start: 1e-4,
            beta_end: 1e-2,
            prediction: Prediction::Sample,
            data_scale: 0.25,
            noise: Noise::Data,
            noise_floor: 1e-4,
        }
    }
}

impl Diffusion {
    /// The schedule.
    pub fn schedule(&self) -> Schedule {
        Schedule::linear(self.diffusion_steps, self.beta_start, self.beta_end)
    }

    /// (c_skip, c_out) at timestep `t` (see [`Prediction::Sample`]).
    pub fn precondition(&self, schedule: &Schedule, t: usize) -> (f32, f32) {
        let (a, s) = schedule.noising(t);
        let (a, s, d) = (f64::from(a), f64::from(s), self.data_scale);
        let v = a * a * d * d + s * s;
        ((a * d * d / v) as f32, (d * s / v.sqrt()) as f32)
    }

    /// The standard deviation of the sampler's start (the forward marginal at t = T of
    /// centred values of variance `data_scale^2`).
    pub fn prior_std(&self, schedule: &Schedule) -> f32 {
        let ab = schedule.alpha_bar.last().copied().unwrap_or(0.0);
        (ab * self.data_scale * self.data_scale + 1.0 - ab).sqrt() as f32
    }
}

/// Everything a stored model needs to be rebuilt: the network, the diffusion, the
/// normalisation, and what it was trained for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The network.
    pub net: NetConfig,
    /// The schedule.
    pub diffusion: Diffusion,
    /// Values <-> network values.
    pub norm: Normalisation,
    /// Points per object the condition is built from.
    pub points_per_object: usize,
    /// The hand (`hand` column of the trainset) and its model hash.
    pub hand: String,
    /// The hand model's hash.
    pub hand_hash: String,
    /// Network initialisation seed.
    pub seed: u64,
}

impl ModelConfig {
    /// This configuration with the noise shaping of `set`'s examples when the diffusion's
    /// noise is `data` (the stored model keeps it: sampling uses the same map).
    pub fn fitted(mut self, set: &TrainSet) -> ModelConfig {
        self.norm.shaping = match self.diffusion.noise {
            Noise::Data => Shaping::fit(&set.examples, self.norm.dim(), self.diffusion.noise_floor),
            Noise::Isotropic => None,
        };
        self
    }
}

/// Optimisation settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainOptions {
    /// Optimiser steps.
    pub steps: usize,
    /// Placements per batch.
    pub placements_per_batch: usize,
    /// Grasps per placement in a batch (batch size: the product).
    pub grasps_per_placement: usize,
    /// Peak learning rate (AdamW).
    pub lr: f64,
    /// Linear warm-up, as a fraction of the steps.
    pub warmup: f64,
    /// The cosine decay ends at this fraction of the peak.
    pub lr_floor: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Gradient norm clip (0: none).
    pub clip_norm: f64,
    /// Decay of an exponential moving average of the weights, which is then the trained
    /// model (Ho et al. 2020 sample from such an average); 0: none, the last step's weights.
    /// The decay of step s is min(ema, (1 + s) / (10 + s)), so early weights fade fast.
    #[serde(skip_serializing_if = "is_zero")]
    pub ema: f64,
}

/// Whether a decay is off (left out of a stage's canonical parameters, so that stage keys
/// made before the parameter existed stay valid).
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            steps: 2000,
            placements_per_batch: 8,
            grasps_per_placement: 8,
            lr: 1e-3,
            warmup: 0.05,
            lr_floor: 0.1,
            weight_decay: 1e-4,
            clip_norm: 1.0,
            ema: 0.0,
        }
    }
}

impl TrainOptions {
    /// The learning rate of step `s` (0-based): linear warm-up, then cosine to the floor.
    pub fn lr_at(&self, s: usize) -> f64 {
        let warm = ((self.steps as f64 * self.warmup).round() as usize).max(1);
        if s < warm {
            return self.lr * (s + 1) as f64 / warm as f64;
        }
        let span = (self.steps.saturating_sub(warm)).max(1) as f64;
        let f = ((s - warm) as f64 / span).min(1.0);
        let cos = 0.5 * (1.0 + (std::f64::consts::PI * f).cos());
        self.lr * (self.lr_floor + (1.0 - self.lr_floor) * cos)
    }
}

/// The training data: conditions per placement, examples, and the batch sampler.
#[derive(Debug, Clone)]
pub struct TrainSet {
    /// Per placement.
    pub conditions: Vec<Condition>,
    /// Per grasp.
    pub examples: Vec<Example>,
    sampler: Sampler,
}

impl TrainSet {
    /// A set over `examples` of the placements with `conditions`.
    pub fn new(conditions: Vec<Condition>, examples: Vec<Example>) -> TrainSet {
        let counts: Vec<usize> = conditions.iter().map(|c| c.groupings.len()).collect();
        let sampler = Sampler::new(&examples, &counts);
        TrainSet {
            conditions,
            examples,
            sampler,
        }
    }
}

/// What can stop training.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Nothing to learn from.
    #[error("the trainset has no grasps (nothing to train on)")]
    Empty,
    /// The loss is not a number.
    #[error(
        "the training loss is {loss} at step {step} (batch of grasps {grasps}); the last good checkpoint is kept"
    )]
    NotFinite {
        /// The step.
        step: usize,
        /// The loss.
        loss: f32,
        /// Grasp ids of the batch (first few).
        grasps: String,
    },
    /// A stored model does not fit.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The optimiser state could not be written or read back.
    #[error("the optimiser state: {0}")]
    Optimizer(String),
}

/// One step's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepReport {
    /// Steps taken (after this one).
    pub step: usize,
    /// Batch loss.
    pub loss: f32,
    /// Learning rate used.
    pub lr: f64,
    /// Grasps in the batch.
    pub samples: usize,
}

/// A training run in progress.
pub struct Trainer<'a> {
    set: &'a TrainSet,
    cfg: ModelConfig,
    opts: TrainOptions,
    schedule: Schedule,
    device: Device,
    model: Option<Denoiser>,
    optim: ModuleOptimizer,
    step: usize,
    seed: u64,
    /// The moving average of the weights (with `ema > 0`), in [`parameters`] order.
    average: Option<Vec<Parameter>>,
}

impl<'a> Trainer<'a> {
    /// A run from fresh weights, or from `resume` (a stored model's tensors and its step;
    /// the AdamW moments restart: see [`Trainer::resume`] for an exact continuation).
    pub fn new(
        set: &'a TrainSet,
        cfg: ModelConfig,
        opts: TrainOptions,
        resume: Option<(usize, &Tensors)>,
    ) -> Result<Trainer<'a>, TrainError> {
        Trainer::resume(set, cfg, opts, resume.map(|(s, t)| (s, t, None)))
    }

    /// [`Trainer::new`] from a checkpoint with the optimiser state [`Trainer::save_optimizer`]
    /// wrote (its file and the parameter ids it returned): the run continues exactly as the
    /// uninterrupted one would have (same batches, same moments).
    #[allow(clippy::type_complexity)]
    pub fn resume(
        set: &'a TrainSet,
        cfg: ModelConfig,
        opts: TrainOptions,
        resume: Option<(
            usize,
            &BTreeMap<String, (Vec<usize>, Vec<f32>)>,
            Option<(&BTreeMap<String, u64>, &std::path::Path)>,
        )>,
    ) -> Result<Trainer<'a>, TrainError> {
        if set.sampler.is_empty() {
            return Err(TrainError::Empty);
        }
        let device = crate::nn::device().autodiff();
        let mut model = Denoiser::new(&cfg.net, cfg.norm.tokens(), cfg.seed, &device);
        let mut step = 0;
        let mut adam = AdamWConfig::new().with_weight_decay(opts.weight_decay as f32);
        if opts.clip_norm > 0.0 {
            adam =
                adam.with_grad_clipping(Some(GradientClippingConfig::Norm(opts.clip_norm as f32)));
        }
        let mut optim = adam.init();
        if let Some((s, tensors, state)) = resume {
            step = s;
            match state {
                Some((ids, file)) => {
                    model = load_parameters_with_ids(model, tensors, Some(ids))?;
                    optim = optim
                        .load(file)
                        .map_err(|e| TrainError::Optimizer(e.to_string()))?;
                }
                None => model = load_parameters(model, tensors)?,
            }
        }
        let average = (opts.ema > 0.0).then(|| parameters(&model));
        Ok(Trainer {
            average,
            set,
            schedule: cfg.diffusion.schedule(),
            seed: cfg.seed,
            cfg,
            opts,
            device,
            model: Some(model),
            optim,
            step,
        })
    }

    /// Steps taken.
    pub fn step_count(&self) -> usize {
        self.step
    }

    /// Whether every step is taken.
    pub fn done(&self) -> bool {
        self.step >= self.opts.steps
    }

    /// One optimiser step.
    pub fn step(&mut self) -> Result<StepReport, TrainError> {
        let mut rng = Rng::new(mix_seed(self.seed ^ 0x7472_6169_6e00, self.step as u64));
        let values = 3 * self.cfg.norm.tokens();
        let pick = self.set.sampler.draw(
            &mut rng,
            self.opts.placements_per_batch,
            self.opts.grasps_per_placement,
            self.schedule.len(),
            values,
        );
        let model = self.model.take().expect("a model between steps");
        let loss = self.batch_loss(&model, self.set, &pick);
        let value = loss.clone().into_data().try_into_vec::<f32>().expect("f32")[0];
        if !value.is_finite() {
            self.model = Some(model);
            let ids: Vec<String> = pick
                .examples
                .iter()
                .take(8)
                .map(|&e| self.set.examples[e].grasp_id.to_string())
                .collect();
            return Err(TrainError::NotFinite {
                step: self.step,
                loss: value,
                grasps: ids.join(", "),
            });
        }
        let lr = self.opts.lr_at(self.step);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let model = self.optim.step(lr, model, grads);
        self.step += 1;
        if let Some(avg) = &mut self.average {
            let s = self.step as f64;
            let d = self.opts.ema.min((1.0 + s) / (10.0 + s)) as f32;
            for (a, (_, _, v)) in avg.iter_mut().zip(parameters(&model)) {
                for (x, y) in a.2.iter_mut().zip(v) {
                    *x = d * *x + (1.0 - d) * y;
                }
            }
        }
        self.model = Some(model);
        Ok(StepReport {
            step: self.step,
            loss: value,
            lr,
            samples: pick.examples.len(),
        })
    }

    /// The mean loss of the current weights over `batches` batches of `set` (grasps the run
    /// does not train on, e.g. held-out placements), each drawn as a training batch is but
    /// from a fixed stream, so that every evaluation of a run sees the same batches, noise
    /// and diffusion steps. No gradient step.
    pub fn loss_on(&self, set: &TrainSet, batches: usize) -> f32 {
        let model = self.model.as_ref().expect("a model between steps");
        let values = 3 * self.cfg.norm.tokens();
        let mut sum = 0.0f64;
        for i in 0..batches {
            let mut rng = Rng::new(mix_seed(self.seed ^ 0x7661_6c69_6400, i as u64));
            let pick = set.sampler.draw(
                &mut rng,
                self.opts.placements_per_batch,
                self.opts.grasps_per_placement,
                self.schedule.len(),
                values,
            );
            let loss = self.batch_loss(model, set, &pick);
            sum += f64::from(loss.into_data().try_into_vec::<f32>().expect("f32")[0]);
        }
        (sum / batches.max(1) as f64) as f32
    }

    /// The loss of `model` on one batch of `set`.
    fn batch_loss(&self, model: &Denoiser, set: &TrainSet, pick: &BatchPick) -> Tensor<1> {
        let k = self.cfg.diffusion.data_scale as f32;
        let (x, frame, z0) = noised(set, &self.cfg.norm, &self.schedule, pick, k);
        let values = 3 * self.cfg.norm.tokens();
        let target: Vec<f32> = match self.cfg.diffusion.prediction {
            Prediction::Noise => pick.noise.clone(),
            Prediction::Sample => {
                let mut out = Vec::with_capacity(x.len());
                for (j, &t) in pick.t.iter().enumerate() {
                    let (skip, scale) = self.cfg.diffusion.precondition(&self.schedule, t);
                    for i in 0..values {
                        let at = j * values + i;
                        out.push((k * z0[at] - skip * x[at]) / scale);
                    }
                }
                out
            }
        };
        let b = pick.examples.len();
        let n = self.cfg.norm.tokens();
        let conds: Vec<&Condition> = pick
            .placements
            .iter()
            .map(|&p| &set.conditions[p])
            .collect();
        let objects = model.encode(&object_inputs(&conds, &self.device));
        let tensor =
            |v: Vec<f32>| Tensor::<3>::from_data(TensorData::new(v, [b, n, 3]), &self.device);
        let pred = model.forward(tensor(x), tensor(frame), &pick.t, objects);
        (pred - tensor(target)).powi_scalar(2).mean()
    }

    /// Writes the optimiser state to `file` (burn's burnpack format) and returns the
    /// parameter ids it is keyed by, for [`Trainer::resume`].
    pub fn save_optimizer(
        &self,
        file: &std::path::Path,
    ) -> Result<BTreeMap<String, u64>, TrainError> {
        self.optim
            .save(file)
            .map_err(|e| TrainError::Optimizer(e.to_string()))?;
        Ok(parameter_ids(
            self.model.as_ref().expect("a model between steps"),
        ))
    }

    /// The current weights: (path, shape, values).
    pub fn parameters(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        parameters(self.model.as_ref().expect("a model between steps"))
    }

    /// The moving average of the weights (with `ema > 0`): (path, shape, values).
    pub fn average(&self) -> Option<&[Parameter]> {
        self.average.as_deref()
    }

    /// Replaces the moving average with a stored one (a checkpoint's); refused as a model's
    /// tensors are ([`load_parameters`]: a missing, mis-shaped or extra tensor by name).
    pub fn set_average(&mut self, stored: &Tensors) -> Result<(), TrainError> {
        if self.average.is_some() {
            let model = self.model.as_ref().expect("a model between steps").valid();
            self.average = Some(parameters(&load_parameters(model, stored)?));
        }
        Ok(())
    }

    /// The trained weights: the moving average with `ema > 0`, else the current ones.
    pub fn trained_parameters(&self) -> Vec<Parameter> {
        match &self.average {
            Some(avg) => avg.clone(),
            None => self.parameters(),
        }
    }

    /// The model for inference (the trained weights, see [`Trainer::trained_parameters`]).
    pub fn into_model(mut self) -> Denoiser {
        let model = self.model.take().expect("a model").valid();
        match &self.average {
            Some(avg) => {
                let stored: Tensors = avg
                    .iter()
                    .map(|(n, d, v)| (n.clone(), (d.clone(), v.clone())))
                    .collect();
                load_parameters(model, &stored).expect("the average has the model's tensors")
            }
            None => model,
        }
    }
}

/// x_t, its Cartesian frame and the clean values x_0, in the diffusion's coordinates, for a
/// batch (`B * N * 3` each).
fn noised(
    set: &TrainSet,
    norm: &Normalisation,
    schedule: &Schedule,
    pick: &BatchPick,
    k: f32,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let values = 3 * norm.tokens();
    let mut x = Vec::with_capacity(pick.examples.len() * values);
    let mut frame = Vec::with_capacity(x.capacity());
    let mut clean = Vec::with_capacity(x.capacity());
    for (j, &e) in pick.examples.iter().enumerate() {
        let (a, s) = schedule.noising(pick.t[j]);
        let z0 = norm.whiten(&set.examples[e].x0);
        let zt: Vec<f32> = (0..values)
            .map(|i| a * k * z0[i] + s * pick.noise[j * values + i])
            .collect();
        frame.extend(norm.hand_frame(&norm.unshaped(&zt, k)));
        x.extend(zt);
        clean.extend(z0);
    }
    (x, frame, clean)
}

/// The encoder's inputs for placements with the same object count.
pub fn object_inputs(conds: &[&Condition], device: &Device) -> ObjectInputs {
    let p = conds.len();
    let k = conds.first().map_or(0, |c| c.groupings.len());
    let (mut rel1, mut idx2, mut rel2, mut c2s, mut inst) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut c1 = 0;
    for c in conds {
        for (g, &i) in c.groupings.iter().zip(&c.instance) {
            rel1.extend_from_slice(&g.rel1);
            idx2.extend(g.idx2.iter().map(|j| (c1 + j) as i64));
            rel2.extend_from_slice(&g.rel2);
            c2s.extend_from_slice(&g.centres2);
            inst.push(i as i64);
            c1 += g.c1;
        }
    }
    let rows = |v: &Vec<f32>| v.len() / 3;
    ObjectInputs {
        placements: p,
        objects: k,
        rel1: Tensor::<2>::from_data(TensorData::new(rel1.clone(), [rows(&rel1), 3]), device),
        idx2: Tensor::<1, Int>::from_data(TensorData::new(idx2.clone(), [idx2.len()]), device),
        rel2: Tensor::<2>::from_data(TensorData::new(rel2.clone(), [rows(&rel2), 3]), device),
        centres2: Tensor::<2>::from_data(TensorData::new(c2s.clone(), [rows(&c2s), 3]), device),
        instance: Tensor::<2, Int>::from_data(
            TensorData::new(inst.clone(), [inst.len(), 1]),
            device,
        ),
    }
}

/// How samples are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SampleOptions {
    /// Network evaluations per sample: the diffusion steps (ancestral DDPM with `eta = 1`)
    /// or fewer (strided, DDIM-style).
    pub sampling_steps: usize,
    /// DDIM's eta: 1 adds the DDPM posterior noise at every step, 0 is deterministic.
    pub eta: f64,
    /// Grasps denoised together.
    pub sample_batch: usize,
}

impl Default for SampleOptions {
    fn default() -> Self {
        SampleOptions {
            sampling_steps: 25,
            eta: 1.0,
            sample_batch: 256,
        }
    }
}

/// A stored model ready to sample: the network on the inference device and its config.
pub struct Generator {
    /// The network.
    pub model: Denoiser,
    /// Its configuration.
    pub cfg: ModelConfig,
    device: Device,
}

impl Generator {
    /// The model of `cfg` with `tensors` (path -> shape, values).
    pub fn load(
        cfg: ModelConfig,
        tensors: &BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    ) -> Result<Generator, LoadError> {
        let device = crate::nn::device();
        let model = Denoiser::new(&cfg.net, cfg.norm.tokens(), cfg.seed, &device);
        let model = load_parameters(model, tensors)?;
        Ok(Generator { model, cfg, device })
    }

    /// A trained model as it is (for tests and the benchmark).
    pub fn from_trained(model: Denoiser, cfg: ModelConfig) -> Generator {
        Generator {
            model,
            cfg,
            device: crate::nn::device(),
        }
    }

    /// `n` samples for one placement's condition, as stored values (keypoints or hand
    /// states), from `seed`: the same seed, the same samples.
    pub fn sample(
        &self,
        cond: &Condition,
        n: usize,
        seed: u64,
        opts: &SampleOptions,
    ) -> Vec<Vec<f32>> {
        let schedule = self.cfg.diffusion.schedule();
        let norm = &self.cfg.norm;
        let tokens = norm.tokens();
        let values = 3 * tokens;
        let objects = self.model.encode(&object_inputs(&[cond], &self.device));
        let ts = schedule.timesteps(opts.sampling_steps);
        let mut out = Vec::with_capacity(n);
        let batch = opts.sample_batch.max(1);
        for (c, start) in (0..n).step_by(batch).enumerate() {
            let b = batch.min(n - start);
            let mut rng = Rng::new(mix_seed(seed, c as u64));
            let prior = self.cfg.diffusion.prior_std(&schedule);
            let k = self.cfg.diffusion.data_scale as f32;
            let mut x: Vec<f32> = (0..b * values)
                .map(|_| prior * rng.normal() as f32)
                .collect();
            for (i, &t) in ts.iter().enumerate() {
                let frame: Vec<f32> = x
                    .chunks(values)
                    .flat_map(|g| norm.hand_frame(&norm.unshaped(g, k)))
                    .collect();
                let tensor = |v: Vec<f32>| {
                    Tensor::<3>::from_data(TensorData::new(v, [b, tokens, 3]), &self.device)
                };
                let out = self
                    .model
                    .forward(
                        tensor(x.clone()),
                        tensor(frame),
                        &vec![t; b],
                        objects.clone(),
                    )
                    .into_data()
                    .try_into_vec::<f32>()
                    .expect("f32");
                let eps = match self.cfg.diffusion.prediction {
                    Prediction::Noise => out,
                    Prediction::Sample => {
                        let (a, s) = schedule.noising(t);
                        let (skip, scale) = self.cfg.diffusion.precondition(&schedule, t);
                        x.iter()
                            .zip(&out)
                            .map(|(xi, f)| (xi - a * (skip * xi + scale * f)) / s)
                            .collect()
                    }
                };
                let prev = ts.get(i + 1).copied().filter(|_| t > 0);
                let noise: Vec<f32> = if prev.is_some() && opts.eta > 0.0 {
                    (0..b * values).map(|_| rng.normal() as f32).collect()
                } else {
                    Vec::new()
                };
                schedule.step(&mut x, &eps, t, prev, opts.eta, &noise);
                if prev.is_none() {
                    break;
                }
            }
            out.extend(x.chunks(values).map(|g| norm.decode(&norm.unshaped(g, k))));
        }
        out
    }
}
