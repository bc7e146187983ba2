//! Stage kind `distill_policy`: the point-cloud student of [`crate::rl::student`], distilled
//! from the scripted teacher by DAgger on the training grasps' attempts. Writes the student as
//! a table of schema `policy` (its tensors, and its configuration with the hand's model hash
//! and the observation layout) and the rounds as `distill_log`. The rollout stage runs it with
//! `controller = "student"` and input `policy`.

use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, Int64Array, RecordBatch, StringArray};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{TrainPolicyError, reached};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError, tensor_batch,
};
use crate::rl::ObsNorm;
use crate::rl::layout::proprio_len;
use crate::rl::lift::LiftTask;
use crate::rl::student::{
    Cancelled, DaggerOptions, STUDENT_LAYOUT, StudentConfig, StudentPolicy, StudentPolicyConfig,
    distill, noise_seed,
};
use crate::sim::{
    PlanOptions, Protocol, RolloutInputs, RolloutParams, SimOptions, attempt_seed, rollout_inputs,
};
use crate::store::SchemaSet;

/// Parameters of `distill_policy`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistillParams {
    /// The hand (as in `synthesize` and `rollout`).
    pub hand: String,
    /// Grasps of placements in these splits.
    pub splits: Vec<String>,
    /// Only grasps the filter accepted (when the input has the column).
    pub accepted_only: bool,
    /// At most this many grasps (the first ones), when given.
    pub max_grasps: Option<usize>,
    /// Only grasps in these bins (input `bins`, as in `rollout`); empty: all.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bins: Vec<i32>,
    /// Only grasps of placements of these combinations (as `generate`'s `combos`, e.g.
    /// `"cube+cylinder"`): a specialist per combination. Empty: all, and left out of the
    /// stage key.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub combos: Vec<String>,
    /// Only a sample of the grasps, as `rollout`'s `sample`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sample: Option<f64>,
    /// Attempts per grasp, each a perturbed reach as `rollout` draws it; every round runs
    /// each attempt once.
    pub attempts: usize,
    /// The name the perturbations are drawn from, as `rollout`'s `seeds`. Left out: this
    /// stage's id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seeds: Option<String>,
    /// Control, action ranges, camera and network of the student.
    pub student: StudentConfig,
    /// Rounds, passes and optimiser.
    pub dagger: DaggerOptions,
    /// Start and pre-grasp perturbation (as `rollout`), mm.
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
}

impl Default for DistillParams {
    fn default() -> Self {
        let r = RolloutParams::default();
        DistillParams {
            hand: r.hand,
            splits: vec!["train".into()],
            accepted_only: true,
            max_grasps: None,
            bins: Vec::new(),
            combos: Vec::new(),
            sample: None,
            attempts: r.attempts,
            seeds: None,
            student: StudentConfig::default(),
            dagger: DaggerOptions::default(),
            perturb_mm: r.perturb_mm,
            perturb_rad: r.perturb_rad,
            perturb_rot_rad: r.perturb_rot_rad,
            sim: r.sim,
            plan: r.plan,
            protocol: r.protocol,
        }
    }
}

impl DistillParams {
    /// The rollout stage's parameters with the same grasps, hand, physics and perturbation.
    pub fn rollout(&self) -> RolloutParams {
        RolloutParams {
            hand: self.hand.clone(),
            attempts: self.attempts,
            accepted_only: self.accepted_only,
            max_grasps: self.max_grasps,
            splits: self.splits.clone(),
            bins: self.bins.clone(),
            combos: self.combos.clone(),
            sample: self.sample,
            seeds: self.seeds.clone(),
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

/// Stage kind `distill_policy`.
pub struct DistillStage;

impl Stage for DistillStage {
    type Params = DistillParams;
    const KIND: &'static str = "distill_policy";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str = "distils a point-cloud student (depth-camera points + proprioception, a PointNet) from the scripted teacher by DAgger";

    fn inputs(&self) -> Vec<InputSlot> {
        super::learning_inputs()
    }

    fn outputs(&self, _: &DistillParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("policy", "policy"),
            OutputDecl::new("distill_log", "distill_log"),
        ]
    }

    fn check(&self, p: &DistillParams) -> Result<(), ParamError> {
        crate::object::check_splits("splits", &p.splits, false)?;
        super::check_max_grasps(p.max_grasps)?;
        ParamError::check_count("attempts", p.attempts, 1, 1000)?;
        if let Some((field, message)) = p.student.problem().or_else(|| p.dagger.problem()) {
            return Err(ParamError::new(field, message));
        }
        crate::sim::RolloutStage { policy: None }.check(&p.rollout())
    }

    fn external_files(&self, p: &DistillParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand)
    }

    fn run_shard(&self, p: &DistillParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let rp = p.rollout();
        let syn = rp.planning_hand()?;
        let exec = rp.execution_hand(&syn.model)?;
        let RolloutInputs { grasps, scenes, .. } = rollout_inputs(ctx, &rp, &syn)?;
        if grasps.is_empty() {
            return Err(StageError::area(TrainPolicyError::NoGrasps {
                splits: p.splits.clone(),
                accepted: if p.accepted_only { ", accepted" } else { "" }.into(),
            }));
        }
        // The tasks: every grasp's attempts, each reached once by the scripted reach.
        let jobs: Vec<(usize, u64)> = (0..grasps.len())
            .flat_map(|g| (0..p.attempts).map(move |a| (g, a)))
            .map(|(g, a)| (g, attempt_seed(ctx, p.seeds.as_deref(), grasps[g].0, a)))
            .collect();
        let tasks: Vec<(LiftTask, u64)> = jobs
            .par_iter()
            .with_max_len(1)
            .filter_map(|&(g, seed)| {
                let (_, pid, state) = &grasps[g];
                reached(&exec, &syn, &scenes[pid], state, &rp, seed)
                    .map(|(task, plan)| (task, noise_seed(&plan)))
            })
            .collect();
        if tasks.is_empty() {
            return Err(StageError::area(TrainPolicyError::NoTasks(jobs.len())));
        }
        let dofs = exec.dofs.len();
        let rounds = p.dagger.rounds as u64 + 2;
        ctx.progress(
            0,
            rounds,
            format!(
                "{} attempts ({} grasps x {}, {} unstable dropped); the teacher's round, {} {} round{}, an evaluation",
                tasks.len(),
                grasps.len(),
                p.attempts,
                jobs.len() - tasks.len(),
                p.dagger.rounds,
                match p.dagger.mode {
                    crate::rl::student::Mode::Dagger => "DAgger",
                    crate::rl::student::Mode::Bc => "behaviour-cloning",
                },
                if p.dagger.rounds == 1 { "" } else { "s" }
            ),
        );
        // The configuration as the table will give it back (parsed from its JSON), so that
        // the student read back acts exactly as the one trained.
        let config = StudentPolicyConfig {
            layout: STUDENT_LAYOUT.into(),
            controller: "student".into(),
            hand: exec.name.clone(),
            hand_hash: exec.content_hash(),
            dofs,
            proprio_len: proprio_len(dofs),
            act_len: StudentConfig::act_len(dofs),
            student: p.student,
            obs_norm: ObsNorm::new(proprio_len(dofs)),
            rounds: 0,
            samples: 0,
        };
        let config: StudentPolicyConfig =
            serde_json::from_str(&serde_json::to_string(&config).expect("json")).expect("json");
        let (student, log) = {
            let ctx_ref: &ShardContext<'_> = ctx;
            distill(
                &tasks,
                config,
                &p.dagger,
                |r| {
                    ctx_ref.progress(
                        r.round as u64 + 1,
                        rounds,
                        format!(
                            "round {} ({}): {:.1}% of {} attempts lifted; {} labelled states, loss {:.4}, {:.0} s",
                            r.round,
                            r.actor,
                            100.0 * r.success,
                            r.episodes,
                            r.samples,
                            r.loss,
                            r.seconds
                        ),
                    )
                },
                || ctx_ref.cancelled(),
            )
            .map_err(|Cancelled| StageError::Cancelled)?
        };
        let tensors = student.tensors();
        let json = serde_json::to_string(&student.config).expect("json");
        ctx.write(
            "policy",
            &tensor_batch("policy", &tensors, student.config.samples, &json)?,
        )?;
        let lb = RecordBatch::try_new(
            SchemaSet::shipped_arrow("distill_log", &[]),
            vec![
                Arc::new(Int64Array::from(
                    log.iter().map(|r| r.round as i64).collect::<Vec<_>>(),
                )) as ArrayRef,
                Arc::new(StringArray::from(
                    log.iter().map(|r| r.actor).collect::<Vec<_>>(),
                )),
                Arc::new(Int64Array::from(
                    log.iter().map(|r| r.episodes as i64).collect::<Vec<_>>(),
                )),
                Arc::new(Float32Array::from(
                    log.iter().map(|r| r.success as f32).collect::<Vec<_>>(),
                )),
                Arc::new(Int64Array::from(
                    log.iter().map(|r| r.samples as i64).collect::<Vec<_>>(),
                )),
                Arc::new(Float32Array::from(
                    log.iter().map(|r| r.loss as f32).collect::<Vec<_>>(),
                )),
                Arc::new(Float32Array::from(
                    log.iter().map(|r| r.seconds as f32).collect::<Vec<_>>(),
                )),
            ],
        )
        .map_err(StageError::batch("distill_log"))?;
        ctx.write("distill_log", &lb)
    }
}

/// Reads a student's policy table (a `distill_policy` stage's `policy`) for the execution
/// hand `exec`, refusing one of another hand or layout, or another controller's table.
pub fn read_student(
    batches: &[RecordBatch],
    table: &str,
    hand: &str,
    hash: &str,
    dofs: usize,
) -> Result<StudentPolicy, StageError> {
    let bad = |m: String| {
        StageError::area(crate::rl::PolicyError::Tensors {
            table: table.to_string(),
            message: m,
        })
    };
    let (config, _, tensors) = crate::pipeline::read_tensor_table(batches, table, bad)?;
    let cfg: StudentPolicyConfig = serde_json::from_str(&config).map_err(|e| {
        bad(format!(
            "the config column is not a student's configuration (controller = \"student\" runs a distill_policy stage's policy): {e}"
        ))
    })?;
    if cfg.hand != hand || cfg.hand_hash != hash || cfg.dofs != dofs {
        return Err(bad(format!(
            "the student was trained for hand {:?} (model hash {}, {} dofs), not this rollout's {hand:?} (model hash {hash}, {dofs} dofs)",
            cfg.hand, cfg.hand_hash, cfg.dofs
        )));
    }
    if cfg.layout != STUDENT_LAYOUT
        || cfg.proprio_len != proprio_len(dofs)
        || cfg.act_len != StudentConfig::act_len(dofs)
    {
        return Err(bad(format!(
            "the student's layout is {:?} ({} proprioception values, {} actions), this build's {STUDENT_LAYOUT:?} ({}, {})",
            cfg.layout,
            cfg.proprio_len,
            cfg.act_len,
            proprio_len(dofs),
            StudentConfig::act_len(dofs)
        )));
    }
    if let Some((field, message)) = cfg.student.problem() {
        return Err(bad(format!("its {field} {message}")));
    }
    StudentPolicy::new(cfg, &tensors).map_err(bad)
}
