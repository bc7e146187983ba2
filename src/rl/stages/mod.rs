//! Stage kind `train_policy` (the lifting policy of the paper's Sec. III-A, trained with PPO
//! over parallel MuJoCo environments), and the policy loader the `rollout` stage runs with
//! `controller = "policy"`.
//!
//! Tasks: each selected grasp (the train split by default) is reached `variants` times by
//! the rollout stage's scripted reach, each with a rollout-style perturbation of its own
//! seed; the `envs` environments draw a task at every reset. The policy is written as a
//! table of schema `policy` (tensors + configuration with the hand's model hash and the
//! observation layout), the progress as `policy_log`. A checkpoint (weights, normalisers,
//! log) is kept in the stage's scratch folder every `checkpoint_every` iterations; a killed
//! run resumes from it (the optimiser's moments and the environments restart).

mod decision;
mod student;

pub use decision::{TrainDecisionParams, TrainDecisionStage, read_decision};
pub use student::{DistillParams, DistillStage, read_student};

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use arrow_array::RecordBatch;
use arrow_array::{ArrayRef, Float32Array, Int32Array, Int64Array};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::curriculum::{Curriculum, TaskDraw};
use super::env::Envs;
use super::layout::{LAYOUT, LiftConfig, act_len, obs_len};
use super::lift::{LiftEnv, LiftTask, policy_attempt};
use super::policy::{Policy, PolicyConfig, PolicyError};
use super::ppo::{Ppo, PpoConfig, Restore};
use crate::hand::HandModel;
use crate::math::content_id;
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError,
    read_tensor_table, tensor_batch,
};
use crate::scene::{HandSetup, PlacedBody, Scene, grasp_scene_inputs};
use crate::sim::{
    LiftPolicy, Outcome, Plan, PlanOptions, Protocol, RolloutInputs, RolloutParams, SimOptions,
    World, perturbed, rollout_inputs, rollout_inputs_of, rollout_setup,
};
use crate::store::{SchemaSet, TableWriter, read_parquet_files, write_atomic};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(TrainPolicyStage);
    registry.register(BinsStage);
    registry.register(TrainDecisionStage);
    registry.register(DistillStage);
}

/// Parameters of `train_policy`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainPolicyParams {
    /// The hand (as in `synthesize` and `rollout`).
    pub hand: String,
    /// Grasps of placements in these splits.
    pub splits: Vec<String>,
    /// Only grasps the filter accepted (when the input has the column).
    pub accepted_only: bool,
    /// At most this many grasps (the first ones), when given.
    pub max_grasps: Option<usize>,
    /// A specialist: only grasps in these bins (input `bins`, as in `rollout`). Empty: a
    /// generalist over every bin, and left out of the stage key.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bins: Vec<i32>,
    /// Only grasps of placements of these combinations (as `generate`'s `combos`, e.g.
    /// `"cube+cylinder"`): a specialist per combination. Empty: all, and left out of the
    /// stage key.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub combos: Vec<String>,
    /// Only a sample of the grasps, as `rollout`'s `sample`: each kept with this
    /// probability by a hash of its grasp id, before `max_grasps`. Left out: every grasp.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sample: Option<f64>,
    /// Perturbed reaches per grasp (each one task).
    pub variants: usize,
    /// Environments stepped in parallel.
    pub envs: usize,
    /// PPO iterations (each `envs * ppo.horizon` control steps).
    pub iterations: usize,
    /// Keep a checkpoint every this many iterations.
    pub checkpoint_every: usize,
    /// Seed of the environments' task draws (PPO's own is `ppo.seed`).
    pub seed: u64,
    /// PPO's hyper-parameters.
    pub ppo: PpoConfig,
    /// The environment: control rate, residual ranges, reward weights.
    pub env: LiftConfig,
    /// Start and pre-grasp perturbation of the tasks (as `rollout`), mm.
    pub perturb_mm: f64,
    /// Pre-grasp joint perturbation (rad).
    pub perturb_rad: f64,
    /// Base rotation perturbation (rad).
    pub perturb_rot_rad: f64,
    /// Physics (as `rollout`).
    pub sim: SimOptions,
    /// Reaching and squeezing (as `rollout`).
    pub plan: PlanOptions,
    /// Timing and success threshold (as `rollout`).
    pub protocol: Protocol,
    /// The curriculum of Table IIc (module [`crate::rl::curriculum`]): periods on exact
    /// synthetic pre-grasps, imprecise poses, then mostly generated grasps (input
    /// `generated`). Left out: every task a perturbed synthetic reach, and left out of the
    /// stage key.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub curriculum: Option<Curriculum>,
}

impl Default for TrainPolicyParams {
    fn default() -> Self {
        let r = RolloutParams::default();
        TrainPolicyParams {
            hand: r.hand,
            splits: vec!["train".into()],
            accepted_only: true,
            max_grasps: None,
            bins: Vec::new(),
            combos: Vec::new(),
            sample: None,
            variants: 4,
            envs: 512,
            iterations: 100,
            checkpoint_every: 10,
            seed: 0,
            ppo: PpoConfig::default(),
            env: LiftConfig::default(),
            perturb_mm: r.perturb_mm,
            perturb_rad: r.perturb_rad,
            perturb_rot_rad: r.perturb_rot_rad,
            sim: r.sim,
            plan: r.plan,
            protocol: r.protocol,
            curriculum: None,
        }
    }
}

impl TrainPolicyParams {
    /// The rollout stage's parameters with the same hand, physics and perturbation.
    fn rollout(&self) -> RolloutParams {
        RolloutParams {
            hand: self.hand.clone(),
            accepted_only: self.accepted_only,
            max_grasps: self.max_grasps,
            splits: self.splits.clone(),
            bins: self.bins.clone(),
            combos: self.combos.clone(),
            sample: self.sample,
            perturb_mm: self.perturb_mm,
            perturb_rad: self.perturb_rad,
            perturb_rot_rad: self.perturb_rot_rad,
            sim: self.sim,
            plan: self.plan,
            protocol: self.protocol,
            ..RolloutParams::default()
        }
    }
}

/// What `train_policy` refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrainPolicyError {
    /// No grasp to learn on.
    #[error(
        "no grasps to train on: the grasps input has none in splits {splits:?}{accepted} (check the split names and the filter)"
    )]
    NoGrasps {
        /// The splits asked for.
        splits: Vec<String>,
        /// ", accepted" when only accepted grasps were used.
        accepted: String,
    },
    /// Every reach diverged.
    #[error("none of the {0} reaches of the selected grasps stayed stable: nothing to learn on")]
    NoTasks(usize),
    /// Input `generated` without a curriculum to use it, or with specialist bins.
    #[error("{0}")]
    Generated(String),
}

/// Stage kind `train_policy`.
pub struct TrainPolicyStage;

impl Stage for TrainPolicyStage {
    type Params = TrainPolicyParams;
    const KIND: &'static str = "train_policy";
    // 2: convex decompositions. 3: sparse constraint Jacobians.
    const CODE_VERSION: u32 = 3;
    const ABOUT: &'static str =
        "trains the lifting policy with PPO over parallel MuJoCo environments";

    fn inputs(&self) -> Vec<InputSlot> {
        let mut slots = learning_inputs();
        // The curriculum's generated grasps (of the same placements).
        slots.push(InputSlot::optional("generated", "grasps"));
        slots
    }

    fn outputs(&self, _: &TrainPolicyParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("policy", "policy"),
            OutputDecl::new("policy_log", "policy_log"),
        ]
    }

    fn check(&self, p: &TrainPolicyParams) -> Result<(), ParamError> {
        crate::object::check_splits("splits", &p.splits, false)?;
        crate::sim::check_bins(&p.bins)?;
        crate::sim::check_combos(&p.combos)?;
        crate::sim::check_sample(p.sample)?;
        check_max_grasps(p.max_grasps)?;
        ParamError::check_count("variants", p.variants, 1, 1000)?;
        ParamError::check_count("envs", p.envs, 1, 65_536)?;
        ParamError::check_count("iterations", p.iterations, 1, 10_000_000)?;
        ParamError::check_count("checkpoint_every", p.checkpoint_every, 1, 10_000_000)?;
        let q = &p.ppo;
        ParamError::check_count("ppo.horizon", q.horizon, 1, 10_000)?;
        ParamError::check_count("ppo.epochs", q.epochs, 1, 1000)?;
        ParamError::check_count("ppo.minibatches", q.minibatches, 1, 100_000)?;
        ParamError::check_count("ppo.hidden", q.hidden, 1, 4096)?;
        ParamError::check_above("ppo.gamma", q.gamma, 0.0, 1.0)?;
        ParamError::check_closed("ppo.lambda", q.lambda, 0.0, 1.0)?;
        ParamError::check_above("ppo.clip", q.clip, 0.0, 10.0)?;
        ParamError::check_closed("ppo.value_coef", q.value_coef, 0.0, 1e3)?;
        ParamError::check_closed("ppo.entropy_coef", q.entropy_coef, 0.0, 1e3)?;
        ParamError::check_above("ppo.lr", q.lr, 0.0, 1.0)?;
        ParamError::check_closed("ppo.max_grad_norm", q.max_grad_norm, 0.0, 1e6)?;
        ParamError::check_closed("ppo.init_log_std", q.init_log_std, -20.0, 5.0)?;
        ParamError::check_closed("ppo.target_kl", q.target_kl, 0.0, 10.0)?;
        ParamError::check_count("ppo.burn_in", q.burn_in, 0, 10_000_000)?;
        let e = &p.env;
        ParamError::check_above("env.control_hz", e.control_hz, 0.0, 1000.0)?;
        ParamError::check_closed("env.move_m", e.move_m, 0.0, 1.0)?;
        ParamError::check_closed("env.turn_rad", e.turn_rad, 0.0, 3.2)?;
        ParamError::check_closed("env.q_rad", e.q_rad, 0.0, 3.2)?;
        for (name, v) in [
            ("env.w_lift", e.w_lift),
            ("env.w_succ", e.w_succ),
            ("env.w_rot", e.w_rot),
            ("env.w_q", e.w_q),
            ("env.w_obj", e.w_obj),
        ] {
            ParamError::check_closed(name, v, 0.0, 1e6)?;
        }
        ParamError::check_closed("env.bonus_m", e.bonus_m, 0.0, 10.0)?;
        ParamError::check_below("env.smooth", e.smooth, 0.0, 1.0)?;
        ParamError::check_closed("env.squeeze_rad", e.squeeze_rad, 0.0, 1.0)?;
        if let Some(c) = &p.curriculum {
            ParamError::check_closed(
                "curriculum.generated_fraction",
                c.generated_fraction,
                0.0,
                1.0,
            )?;
            ParamError::check_count("curriculum.exact", c.exact, 0, 10_000_000)?;
            ParamError::check_count("curriculum.imprecise", c.imprecise, 0, 10_000_000)?;
        }
        // The physics, reach and protocol as the rollout stage checks them.
        crate::sim::RolloutStage { policy: None }.check(&p.rollout())
    }

    fn external_files(&self, p: &TrainPolicyParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand)
    }

    fn run_shard(
        &self,
        p: &TrainPolicyParams,
        ctx: &mut ShardContext<'_>,
    ) -> Result<(), StageError> {
        let rp = p.rollout();
        let syn = rp.planning_hand()?;
        let exec = rp.execution_hand(&syn.model)?;
        let RolloutInputs {
            grasps, mut scenes, ..
        } = rollout_inputs(ctx, &rp, &syn)?;
        if grasps.is_empty() {
            return Err(StageError::area(TrainPolicyError::NoGrasps {
                splits: p.splits.clone(),
                accepted: if p.accepted_only { ", accepted" } else { "" }.into(),
            }));
        }
        let generated = generated_grasps(ctx, p, &rp, &syn, &mut scenes)?;
        // Every grasp's perturbed reaches, in grasp and variant order, each seeded by its
        // key (`prefix` + grasp id / variant); unstable reaches dropped.
        let perturbed_tasks = |list: &[(u64, u64, Vec<f64>)], prefix: &str| -> Vec<LiftTask> {
            let jobs: Vec<(usize, u64)> = (0..list.len())
                .flat_map(|g| (0..p.variants).map(move |v| (g, v)))
                .map(|(g, v)| {
                    let key = format!("{prefix}{}/{v}", list[g].0);
                    (g, ctx.item_seed(content_id("train_policy", &key)))
                })
                .collect();
            jobs.par_iter()
                .with_max_len(1)
                .filter_map(|&(g, seed)| {
                    let (_, pid, state) = &list[g];
                    reached(&exec, &syn, &scenes[pid], state, &rp, seed).map(|(task, _)| task)
                })
                .collect()
        };
        let tasks = perturbed_tasks(&grasps, "");
        let reaches = grasps.len() * p.variants;
        if tasks.is_empty() {
            return Err(StageError::area(TrainPolicyError::NoTasks(reaches)));
        }
        let tasks_line = format!(
            "{} tasks ({} grasps x {} reaches, {} unstable dropped), {} environments",
            tasks.len(),
            grasps.len(),
            p.variants,
            reaches - tasks.len(),
            p.envs
        );
        // With a curriculum, the pools: exact synthetic reaches, the perturbed ones above,
        // perturbed reaches of the generated grasps.
        let (tasks, draw) = match &p.curriculum {
            None => {
                ctx.progress(0, p.iterations as u64, tasks_line);
                (tasks, None)
            }
            Some(c) => {
                let exact_rp = RolloutParams {
                    perturb_mm: 0.0,
                    perturb_rad: 0.0,
                    perturb_rot_rad: 0.0,
                    ..rp.clone()
                };
                let exact: Vec<LiftTask> = (0..grasps.len())
                    .into_par_iter()
                    .with_max_len(1)
                    .filter_map(|g| {
                        let (_, pid, state) = &grasps[g];
                        reached(&exec, &syn, &scenes[pid], state, &exact_rp, 0).map(|t| t.0)
                    })
                    .collect();
                let gen_tasks = perturbed_tasks(&generated, "generated ");
                let (ne, ns, ng) = (exact.len(), tasks.len(), gen_tasks.len());
                ctx.progress(
                    0,
                    p.iterations as u64,
                    format!(
                        "{tasks_line}; curriculum: {ne} exact synthetic, {ns} perturbed synthetic, {ng} generated tasks ({} generated grasps x {} reaches); {}",
                        generated.len(),
                        p.variants,
                        if c.mixed {
                            "all pools at once".to_string()
                        } else {
                            format!(
                                "periods of {} and {} iterations, then {:.0}% generated",
                                c.exact,
                                c.imprecise,
                                100.0 * c.generated_fraction
                            )
                        }
                    ),
                );
                let draw = Arc::new(TaskDraw::new([0..ne, ne..ne + ns, ne + ns..ne + ns + ng]));
                draw.set_weights(c.weights(0));
                let all: Vec<LiftTask> = exact.into_iter().chain(tasks).chain(gen_tasks).collect();
                (all, Some((draw, *c)))
            }
        };
        let dofs = exec.dofs.len();
        let tasks = Arc::new(tasks);
        let diverged = Arc::new(AtomicU64::new(0));
        let envs: Vec<LiftEnv> = (0..p.envs)
            .map(|_| {
                let env = LiftEnv::new(tasks.clone(), p.env, diverged.clone());
                match &draw {
                    Some((d, _)) => env.with_draw(d.clone()),
                    None => env,
                }
            })
            .collect();
        let ppo_cfg = PpoConfig {
            seed: crate::math::mix_seed(ctx.item_seed(1), p.ppo.seed),
            ..p.ppo
        };
        let mut ppo = Ppo::new(
            Envs::new(envs, crate::math::mix_seed(ctx.item_seed(2), p.seed)),
            ppo_cfg,
        );
        let config = |ppo: &Ppo<LiftEnv>| PolicyConfig {
            layout: LAYOUT.into(),
            hand: exec.name.clone(),
            hand_hash: exec.content_hash(),
            dofs,
            obs_len: obs_len(dofs, &p.env),
            act_len: act_len(dofs, &p.env),
            lift: p.env,
            ppo: *ppo.config(),
            obs_norm: ppo.obs_norm().clone(),
            return_norm: ppo.return_norm().clone(),
            iteration: ppo.iterations(),
            env_steps: ppo.env_steps(),
        };
        // Resume from the last checkpoint of an interrupted run of this same stage key.
        let scratch = ctx.scratch_dir()?.to_path_buf();
        let ckpt = scratch.join("checkpoint.parquet");
        let log_file = scratch.join("policy_log.parquet");
        let mut log = LogRows::default();
        if ckpt.is_file() {
            let batches = read_parquet_files(&[(ckpt.clone(), u64::MAX / 4)], None)?;
            let (cfg, tensors) = read_policy(&batches, "checkpoint")?;
            if cfg.iteration < p.iterations {
                ppo.restore(Restore {
                    tensors: &tensors,
                    obs_norm: &cfg.obs_norm,
                    return_norm: &cfg.return_norm,
                    iteration: cfg.iteration,
                    env_steps: cfg.env_steps,
                })
                .map_err(|e| policy_error("checkpoint", e.to_string()))?;
                if log_file.is_file() {
                    log = LogRows::read(&read_parquet_files(
                        &[(log_file.clone(), u64::MAX / 4)],
                        None,
                    )?)?;
                }
                log.rows.retain(|r| r.iteration <= cfg.iteration as i64);
                ctx.progress(
                    cfg.iteration as u64,
                    p.iterations as u64,
                    format!(
                        "resumed from the checkpoint of iteration {} ({} env steps; the optimiser's moments and the environments restart)",
                        cfg.iteration, cfg.env_steps
                    ),
                );
            }
        }
        while ppo.iterations() < p.iterations {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            if let Some((d, c)) = &draw {
                d.set_weights(c.weights(ppo.iterations()));
            }
            let started = std::time::Instant::now();
            let it = ppo.iterate();
            let secs = started.elapsed().as_secs_f64();
            let ended = !it.episodes.is_empty();
            let nan_if = |v: f64| if ended { v as f32 } else { f32::NAN };
            log.rows.push(LogRow {
                iteration: it.iteration as i64,
                env_steps: it.env_steps as i64,
                episodes: it.episodes.len() as i32,
                mean_return: nan_if(it.episodes.mean_return()),
                success_rate: nan_if(it.episodes.success_rate()),
                policy_loss: it.policy_loss as f32,
                value_loss: it.value_loss as f32,
                entropy: it.entropy as f32,
                approx_kl: it.approx_kl as f32,
                seconds: secs as f32,
            });
            // The success of the last episodes that ended (they end together in batches).
            let last = log.rows.iter().rev().find(|r| r.episodes > 0);
            ctx.progress(
                it.iteration as u64,
                p.iterations as u64,
                format!(
                    "success {}, return {}, {:.0} steps/s{}{}{}",
                    last.map_or("-".into(), |r| format!("{:.1}%", 100.0 * r.success_rate)),
                    last.map_or("-".into(), |r| format!("{:.2}", r.mean_return)),
                    (p.envs * p.ppo.horizon) as f64 / secs.max(1e-9),
                    if it.burn_in { ", critic burn-in" } else { "" },
                    if p.ppo.target_kl > 0.0 {
                        format!(", kl {:.4}, lr {:.2e}", it.approx_kl, it.lr)
                    } else {
                        String::new()
                    },
                    draw.as_ref().map_or(String::new(), |(d, c)| format!(
                        ", curriculum period {} (draws {:.2?} of exact, synthetic, generated)",
                        c.period(it.iteration - 1),
                        d.effective_weights()
                    ))
                ),
            );
            if it.iteration.is_multiple_of(p.checkpoint_every) && it.iteration < p.iterations {
                // The log first, the weights last: a kill between them leaves the previous
                // checkpoint, and a log that runs ahead of it is cut back on resume.
                let mut w = TableWriter::new(
                    &log_file,
                    "policy_log",
                    SchemaSet::builtin()
                        .get("policy_log")
                        .expect("shipped")
                        .clone(),
                    BTreeMap::new(),
                );
                w.write(&log.batch()?)?;
                w.finish()?;
                let mut w = TableWriter::new(
                    &ckpt,
                    "checkpoint",
                    SchemaSet::builtin().get("policy").expect("shipped").clone(),
                    BTreeMap::new(),
                );
                let cfg = config(&ppo);
                let json = serde_json::to_string(&cfg).expect("json");
                w.write(&tensor_batch(
                    "policy",
                    &ppo.parameters(),
                    cfg.iteration,
                    &json,
                )?)?;
                w.finish()?;
                write_atomic(
                    &scratch.join("checkpoint.json"),
                    format!("{{\"iteration\": {}}}", cfg.iteration).as_bytes(),
                )?;
            }
        }
        let diverged = diverged.load(Ordering::Relaxed);
        if diverged > 0 {
            ctx.progress(
                ppo.iterations() as u64,
                p.iterations as u64,
                format!(
                    "{diverged} episodes ended because the simulation diverged (reset and counted)"
                ),
            );
        }
        let cfg = config(&ppo);
        let json = serde_json::to_string(&cfg).expect("json");
        ctx.write(
            "policy",
            &tensor_batch("policy", &ppo.parameters(), cfg.iteration, &json)?,
        )?;
        ctx.write("policy_log", &log.batch()?)
    }
}

fn policy_error(table: &str, message: String) -> StageError {
    StageError::area(PolicyError::Tensors {
        table: table.to_string(),
        message,
    })
}

/// A policy table read back: its configuration and tensors.
pub fn read_policy(
    batches: &[RecordBatch],
    table: &str,
) -> Result<(PolicyConfig, crate::nn::Tensors), StageError> {
    let bad = |m: String| policy_error(table, m);
    let (config, _, tensors) = read_tensor_table(batches, table, bad)?;
    let cfg: PolicyConfig = serde_json::from_str(&config).map_err(|e| {
        bad(format!(
            "the config column is not a policy configuration: {e}"
        ))
    })?;
    Ok((cfg, tensors))
}

/// One row of `policy_log`.
#[derive(Debug, Clone, PartialEq)]
struct LogRow {
    iteration: i64,
    env_steps: i64,
    episodes: i32,
    mean_return: f32,
    success_rate: f32,
    policy_loss: f32,
    value_loss: f32,
    entropy: f32,
    approx_kl: f32,
    seconds: f32,
}

#[derive(Debug, Default)]
struct LogRows {
    rows: Vec<LogRow>,
}

impl LogRows {
    fn batch(&self) -> Result<RecordBatch, StageError> {
        let f = |g: fn(&LogRow) -> f32| -> ArrayRef {
            Arc::new(Float32Array::from(
                self.rows.iter().map(g).collect::<Vec<_>>(),
            ))
        };
        RecordBatch::try_new(
            SchemaSet::shipped_arrow("policy_log", &[]),
            vec![
                Arc::new(Int64Array::from(
                    self.rows.iter().map(|r| r.iteration).collect::<Vec<_>>(),
                )),
                Arc::new(Int64Array::from(
                    self.rows.iter().map(|r| r.env_steps).collect::<Vec<_>>(),
                )),
                Arc::new(Int32Array::from(
                    self.rows.iter().map(|r| r.episodes).collect::<Vec<_>>(),
                )),
                f(|r| r.mean_return),
                f(|r| r.success_rate),
                f(|r| r.policy_loss),
                f(|r| r.value_loss),
                f(|r| r.entropy),
                f(|r| r.approx_kl),
                f(|r| r.seconds),
            ],
        )
        .map_err(StageError::batch("policy_log"))
    }

    fn read(batches: &[RecordBatch]) -> Result<LogRows, StageError> {
        use crate::pipeline::column;
        let mut rows = Vec::new();
        for b in batches {
            let i64s = |n: &str| column::<Int64Array>(b, n);
            let f = |n: &str| column::<Float32Array>(b, n);
            let (it, st, ep) = (
                i64s("iteration")?,
                i64s("env_steps")?,
                column::<Int32Array>(b, "episodes")?,
            );
            let (mr, sr, pl, vl, en, kl, se) = (
                f("mean_return")?,
                f("success_rate")?,
                f("policy_loss")?,
                f("value_loss")?,
                f("entropy")?,
                f("approx_kl")?,
                f("seconds")?,
            );
            for i in 0..b.num_rows() {
                rows.push(LogRow {
                    iteration: it.value(i),
                    env_steps: st.value(i),
                    episodes: ep.value(i),
                    mean_return: mr.value(i),
                    success_rate: sr.value(i),
                    policy_loss: pl.value(i),
                    value_loss: vl.value(i),
                    entropy: en.value(i),
                    approx_kl: kl.value(i),
                    seconds: se.value(i),
                });
            }
        }
        Ok(LogRows { rows })
    }
}

/// The curriculum's generated grasps (input `generated`, with the same splits, filter and
/// combinations as the synthetic ones; every row, neither bins nor a sample), their scenes
/// added to `scenes`; none when the input is not connected.
fn generated_grasps(
    ctx: &ShardContext<'_>,
    p: &TrainPolicyParams,
    rp: &RolloutParams,
    syn: &HandSetup,
    scenes: &mut std::collections::HashMap<u64, Scene>,
) -> Result<Vec<(u64, u64, Vec<f64>)>, StageError> {
    if ctx.input("generated").is_err() {
        return Ok(Vec::new());
    }
    let refuse = |m: &str| Err(StageError::area(TrainPolicyError::Generated(m.into())));
    if p.curriculum.is_none() {
        return refuse(
            "input `generated`: only the curriculum draws generated grasps; set params.curriculum (or disconnect the input)",
        );
    }
    if !p.bins.is_empty() {
        return refuse(
            "input `generated` with params.bins: the generated grasps have no bins here; train the curriculum without bins (a generalist)",
        );
    }
    let gp = RolloutParams {
        bins: Vec::new(),
        sample: None,
        max_grasps: None,
        ..rp.clone()
    };
    let g = rollout_inputs_of(ctx, &gp, syn, "generated")?;
    scenes.extend(g.scenes);
    Ok(g.grasps)
}

/// One training task: the attempt of seed `seed` on a grasp (`state` in `scene`), reached
/// once by the rollout stage's scripted reach, with the attempt's plan; none when the scene
/// cannot be built or the reach diverges.
fn reached(
    exec: &HandModel,
    syn: &HandSetup,
    scene: &Scene,
    state: &[f64],
    rp: &RolloutParams,
    seed: u64,
) -> Option<(LiftTask, Plan)> {
    let (world, base) = rollout_setup(exec, syn, scene, state, rp).ok()?;
    let (start, controller) = perturbed(&base, rp, seed);
    let plan = Plan {
        start,
        controller,
        ..base
    };
    let task = LiftTask::new(Arc::new(world), &plan, &rp.protocol, &scene.bodies).ok()?;
    Some((task, plan))
}

/// The inputs of a stage that learns from grasps (`train_policy`, `train_decision`,
/// `distill_policy`): the grasps' scene, and the optional `bins`.
pub(super) fn learning_inputs() -> Vec<InputSlot> {
    let mut slots = grasp_scene_inputs();
    slots.push(InputSlot::optional("bins", "grasp_bins"));
    slots
}

/// A learning stage's `max_grasps`: at least 1 where given.
pub(super) fn check_max_grasps(max: Option<usize>) -> Result<(), ParamError> {
    if max == Some(0) {
        return Err(ParamError::new(
            "max_grasps",
            "must be at least 1 (leave it out for every grasp)",
        ));
    }
    Ok(())
}

/// The learned controller of a policy table, as the rollout stage runs it.
struct LearnedLift(Policy);

impl LiftPolicy for LearnedLift {
    fn attempt(
        &self,
        world: &Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        bodies: &[PlacedBody],
        _: u64,
    ) -> Outcome {
        policy_attempt(world, plan, protocol, bodies, &self.0)
    }
}

/// Reads the `policy` input of a rollout shard for the execution hand `exec`; refuses a
/// policy of another hand (model hash) or observation layout, naming the mismatch.
pub fn load_policy(
    ctx: &ShardContext<'_>,
    exec: &HandModel,
    p: &RolloutParams,
) -> Result<Arc<dyn LiftPolicy>, StageError> {
    let input = ctx.input("policy")?;
    let table = input.table.clone();
    let batches = input.read_all()?;
    if p.controller == "decision" {
        let model = read_decision(
            &batches,
            &table,
            &exec.name,
            &exec.content_hash(),
            exec.dofs.len(),
        )?;
        return Ok(Arc::new(crate::rl::decide::DecisionLift(model)));
    }
    if p.controller == "student" {
        let student = read_student(
            &batches,
            &table,
            &exec.name,
            &exec.content_hash(),
            exec.dofs.len(),
        )?;
        return Ok(Arc::new(crate::rl::student::StudentLift(student)));
    }
    let (cfg, tensors) = read_policy(&batches, &table)?;
    cfg.check_fits(&table, &exec.name, &exec.content_hash(), exec.dofs.len())
        .map_err(StageError::area)?;
    let policy = Policy::new(cfg, &tensors).map_err(|m| policy_error(&table, m))?;
    Ok(Arc::new(LearnedLift(policy)))
}

/// Parameters of `bins`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BinsParams {
    /// The hand the grasps were made with (as in `synthesize`).
    pub hand: String,
}

impl Default for BinsParams {
    fn default() -> Self {
        BinsParams {
            hand: "shadow".into(),
        }
    }
}

/// Stage kind `bins`: every grasp's specialist bin (see [`crate::scene::bins`]).
pub struct BinsStage;

impl Stage for BinsStage {
    type Params = BinsParams;
    const KIND: &'static str = "bins";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str = "each grasp's specialist bin: the object centres' line in the palm plane, 4 bins of 45 degrees";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("grasps", "grasps"),
            InputSlot::required("placements", "placements"),
        ]
    }

    fn outputs(&self, _: &BinsParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("bins", "grasp_bins")]
    }

    fn check(&self, p: &BinsParams) -> Result<(), ParamError> {
        if p.hand.trim().is_empty() {
            return Err(ParamError::new(
                "hand",
                "must name a hand (\"shadow\" or a URDF path)",
            ));
        }
        Ok(())
    }

    fn external_files(&self, p: &BinsParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand)
    }

    fn run_shard(&self, p: &BinsParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let hand = crate::scene::synthesis_hand(&p.hand)?;
        let axes = crate::scene::bins::PalmAxes::of(&hand);
        let placements = crate::object::load_placements(ctx, "placements")?;
        let input = ctx.input("grasps")?;
        let table = input.table.clone();
        let range = ctx.shard.rows_of(input.rows);
        let (mut gid, mut pid, mut bin, mut az, mut el) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for b in input.read_rows(range)? {
            let states = crate::scene::decode_grasp_states(&b, &hand, &table)?;
            let grasps = crate::pipeline::column::<arrow_array::UInt64Array>(&b, "grasp_id")?;
            let pids = crate::pipeline::column::<arrow_array::UInt64Array>(&b, "placement_id")?;
            for (i, state) in states.iter().enumerate() {
                let pl = placements
                    .get(&pids.value(i))
                    .ok_or_else(|| StageError::MissingRow {
                        referrer: "a grasp".into(),
                        what: "placement",
                        id: pids.value(i),
                        table: "placements",
                    })?;
                let rot = crate::hand::rot6d_to_matrix(&state[3..9]);
                let line = match &pl.bodies[..] {
                    [a, b, ..] => crate::scene::bins::line_bin(&axes, &rot, &a.2, &b.2),
                    _ => crate::scene::bins::LineBin::NONE,
                };
                gid.push(grasps.value(i));
                pid.push(pids.value(i));
                bin.push(line.bin);
                az.push(line.azimuth_deg as f32);
                el.push(line.elevation_deg as f32);
            }
        }
        let batch = RecordBatch::try_from_iter([
            (
                "grasp_id",
                Arc::new(arrow_array::UInt64Array::from(gid)) as ArrayRef,
            ),
            (
                "placement_id",
                Arc::new(arrow_array::UInt64Array::from(pid)),
            ),
            ("bin", Arc::new(Int32Array::from(bin))),
            ("azimuth_deg", Arc::new(Float32Array::from(az))),
            ("elevation_deg", Arc::new(Float32Array::from(el))),
        ])
        .expect("columns of one length");
        ctx.write("bins", &batch)
    }
}
