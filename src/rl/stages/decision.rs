//! Stage kind `train_decision`: the one-step lifting decision of [`crate::rl::decide`], learnt
//! from branches of the grasps' attempts. Writes the model as a table of schema
//! `policy` (its tensors, and its configuration with the hand's model hash and the feature
//! layout), the branches as `decision_data` and the fitting as `decision_log`. The rollout
//! stage runs it with `controller = "decision"` and input `policy`.

use std::sync::Arc;

use arrow_array::{
    ArrayRef, BooleanArray, Float32Array, Int32Array, Int64Array, RecordBatch, UInt64Array,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError, tensor_batch,
};
use crate::rl::decide::{
    Branches, DECISION_LAYOUT, DecideConfig, DecisionConfig, DecisionModel, FEATURES, FitOptions,
    branch, fit, grasp_arms,
};
use crate::sim::{
    Plan, PlanOptions, Protocol, RolloutInputs, RolloutParams, SimOptions, attempt_seed, perturbed,
    rollout_inputs, rollout_setup,
};
use crate::store::{SchemaSet, vector_column};

/// Parameters of `train_decision`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainDecisionParams {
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
    /// Attempts per grasp, each a perturbed reach as `rollout` draws it.
    pub attempts: usize,
    /// The name the perturbations are drawn from, as `rollout`'s `seeds`: a rollout stage
    /// of that id (or with those seeds) starts its attempts exactly where these start, so
    /// the scripted rows pair with the branches' arm 0. Left out: this stage's id.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seeds: Option<String>,
    /// When the decision is taken and among which arms.
    pub decide: DecideConfig,
    /// How the per-arm models are fitted.
    pub fit: FitOptions,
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

impl Default for TrainDecisionParams {
    fn default() -> Self {
        let r = RolloutParams::default();
        TrainDecisionParams {
            hand: r.hand,
            splits: vec!["train".into()],
            accepted_only: true,
            max_grasps: None,
            bins: Vec::new(),
            combos: Vec::new(),
            sample: None,
            attempts: r.attempts,
            seeds: None,
            decide: DecideConfig::default(),
            fit: FitOptions::default(),
            perturb_mm: r.perturb_mm,
            perturb_rad: r.perturb_rad,
            perturb_rot_rad: r.perturb_rot_rad,
            sim: r.sim,
            plan: r.plan,
            protocol: r.protocol,
        }
    }
}

impl TrainDecisionParams {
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

/// What `train_decision` refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrainDecisionError {
    /// No grasp to learn from.
    #[error(
        "no grasps to learn from: the grasps input has none in splits {splits:?}{accepted} (check the split names and the filter)"
    )]
    NoGrasps {
        /// The splits asked for.
        splits: Vec<String>,
        /// ", accepted" when only accepted grasps were used.
        accepted: String,
    },
    /// Every attempt diverged before the decision.
    #[error(
        "none of the {0} attempts of the selected grasps reached the decision: nothing to learn from"
    )]
    NoTasks(usize),
    /// A pooled `decision_data` table that does not fit this stage's arms and features, or
    /// `attempts = 0` with nothing pooled.
    #[error("{0}")]
    Pooled(String),
}

/// Input slots of earlier stages' branches (`decision_data`) that the fit pools with this
/// stage's own: draws of the same grasps, arms and decision instant made once.
const POOLED: [&str; 4] = ["pooled_1", "pooled_2", "pooled_3", "pooled_4"];

/// Stage kind `train_decision`.
pub struct TrainDecisionStage;

impl Stage for TrainDecisionStage {
    type Params = TrainDecisionParams;
    const KIND: &'static str = "train_decision";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str = "learns a one-step lifting decision (an extra squeeze per object, chosen once the lift has started) from branched rollouts";

    fn inputs(&self) -> Vec<InputSlot> {
        let mut slots = super::learning_inputs();
        slots.extend(
            POOLED
                .iter()
                .map(|s| InputSlot::optional(s, "decision_data")),
        );
        slots
    }

    fn outputs(&self, _: &TrainDecisionParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("policy", "policy"),
            OutputDecl::new("decision_log", "decision_log"),
            OutputDecl::new("decision_data", "decision_data"),
        ]
    }

    fn check(&self, p: &TrainDecisionParams) -> Result<(), ParamError> {
        crate::object::check_splits("splits", &p.splits, false)?;
        super::check_max_grasps(p.max_grasps)?;
        ParamError::check_count("attempts", p.attempts, 0, 1000)?;
        if let Some((field, message)) = p.decide.problem(&p.protocol) {
            return Err(ParamError::new(field, message));
        }
        ParamError::check_count("fit.iterations", p.fit.iterations, 1, 1_000_000)?;
        ParamError::check_above("fit.lr", p.fit.lr, 0.0, 100.0)?;
        ParamError::check_closed("fit.l2", p.fit.l2, 0.0, 1e6)?;
        // Grasps, physics, reach and protocol as the rollout stage checks them (attempts
        // may be 0 here, where the fit pools other stages' branches).
        let rp = RolloutParams {
            attempts: p.attempts.max(1),
            ..p.rollout()
        };
        crate::sim::RolloutStage { policy: None }.check(&rp)
    }

    fn external_files(&self, p: &TrainDecisionParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand)
    }

    fn run_shard(
        &self,
        p: &TrainDecisionParams,
        ctx: &mut ShardContext<'_>,
    ) -> Result<(), StageError> {
        let rp = p.rollout();
        let syn = rp.planning_hand()?;
        let exec = rp.execution_hand(&syn.model)?;
        let RolloutInputs { grasps, scenes, .. } = rollout_inputs(ctx, &rp, &syn)?;
        if grasps.is_empty() {
            return Err(StageError::area(TrainDecisionError::NoGrasps {
                splits: p.splits.clone(),
                accepted: if p.accepted_only { ", accepted" } else { "" }.into(),
            }));
        }
        // The configuration as the model table will give it back (parsed from its JSON),
        // so that the branches are taken exactly where the read-back model decides.
        let config = DecisionConfig {
            layout: DECISION_LAYOUT.into(),
            hand: exec.name.clone(),
            hand_hash: exec.content_hash(),
            dofs: exec.dofs.len(),
            decide: p.decide.clone(),
            attempts: 0,
            iterations: p.fit.iterations,
            grasp_arms: Vec::new(),
        };
        let mut config: DecisionConfig =
            serde_json::from_str(&serde_json::to_string(&config).expect("json")).expect("json");
        let cfg = config.decide.clone();
        let arms = cfg.arms().len();
        ctx.progress(
            0,
            grasps.len() as u64,
            format!(
                "{} grasps x {} attempts, {arms} arms each from the decision at {} s into the lift",
                grasps.len(),
                p.attempts,
                cfg.probe_s
            ),
        );
        let seeds: Vec<Vec<u64>> = grasps
            .iter()
            .map(|(gid, _, _)| {
                (0..p.attempts)
                    .map(|a| attempt_seed(ctx, p.seeds.as_deref(), *gid, a))
                    .collect()
            })
            .collect();
        let branch_grasp =
            |(g, seeds): (&(u64, u64, Vec<f64>), &Vec<u64>)| -> Vec<(u64, Branches)> {
                let (_, pid, state) = g;
                match rollout_setup(&exec, &syn, &scenes[pid], state, &rp) {
                    Ok((world, base)) => seeds
                        .iter()
                        .map(|&seed| {
                            let (start, controller) = perturbed(&base, &rp, seed);
                            let plan = Plan {
                                start,
                                controller,
                                rotation: base.rotation,
                                contact_links: base.contact_links,
                                object_squeeze: base.object_squeeze.clone(),
                            };
                            (seed, branch(&world, &plan, &rp.protocol, &cfg))
                        })
                        .collect(),
                    Err(_) => seeds
                        .iter()
                        .map(|&s| {
                            (
                                s,
                                Branches {
                                    features: None,
                                    outcomes: Vec::new(),
                                },
                            )
                        })
                        .collect(),
                }
            };
        // In blocks, so that progress shows and a cancel is heard between them.
        let mut branched: Vec<Vec<(u64, Branches)>> = Vec::with_capacity(grasps.len());
        for (gs, ss) in grasps.chunks(32).zip(seeds.chunks(32)) {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let block: Vec<Vec<(u64, Branches)>> = gs
                .par_iter()
                .zip(ss.par_iter())
                .with_max_len(1)
                .map(branch_grasp)
                .collect();
            branched.extend(block);
            ctx.progress(
                branched.len() as u64,
                grasps.len() as u64,
                "grasps branched".to_string(),
            );
        }
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        let mut ids = Vec::new();
        for ((gid, _, _), rows) in grasps.iter().zip(&branched) {
            for (_, b) in rows {
                if let Some(x) = b.features {
                    xs.push(x);
                    ys.push(b.outcomes.iter().map(|o| o.success).collect::<Vec<bool>>());
                    ids.push(*gid);
                }
            }
        }
        let own = xs.len();
        let pooled = pooled_data(ctx, arms, &mut xs, &mut ys, &mut ids)?;
        if p.attempts == 0 && pooled.is_empty() {
            return Err(StageError::area(TrainDecisionError::Pooled(
                "attempts = 0 branches nothing: connect pooled_1 .. pooled_4 to earlier train_decision stages' decision_data, or set attempts".into(),
            )));
        }
        if !pooled.is_empty() {
            ctx.progress(
                grasps.len() as u64,
                grasps.len() as u64,
                format!(
                    "{own} attempts of this stage and {} pooled ({})",
                    xs.len() - own,
                    pooled.join(", ")
                ),
            );
        }
        if xs.is_empty() {
            return Err(StageError::area(TrainDecisionError::NoTasks(
                grasps.len() * p.attempts,
            )));
        }
        config.attempts = xs.len();
        // Per arm, and the hindsight bound: an attempt that some arm lifts.
        let rate = |a: usize| ys.iter().filter(|y| y[a]).count() as f64 / ys.len() as f64;
        let best = (0..arms)
            .max_by(|&a, &b| rate(a).total_cmp(&rate(b)))
            .unwrap_or(0);
        let any = ys.iter().filter(|y| y.iter().any(|v| *v)).count() as f64 / ys.len() as f64;
        ctx.progress(
            grasps.len() as u64,
            grasps.len() as u64,
            format!(
                "{} attempts reached the decision: arm 0 (scripted) lifts {:.1}%, the best single arm ({best}) {:.1}%, the best arm per attempt in hindsight {:.1}%",
                xs.len(),
                100.0 * rate(0),
                100.0 * rate(best),
                100.0 * any
            ),
        );
        let (mut model, log) = fit(config, &xs, &ys, &p.fit);
        if p.fit.per_grasp {
            model.config.grasp_arms = grasp_arms(&ids, &ys);
            let picked = ids
                .iter()
                .zip(&xs)
                .zip(&ys)
                .filter(|((g, x), y)| y[model.choose_for(**g, x)])
                .count();
            let moved = model
                .config
                .grasp_arms
                .iter()
                .filter(|(_, a)| *a != 0)
                .count();
            ctx.progress(
                grasps.len() as u64,
                grasps.len() as u64,
                format!(
                    "per grasp: {} grasps, {moved} of them off the scripted arm; their arms lift {:.1}% of these attempts (in sample)",
                    model.config.grasp_arms.len(),
                    100.0 * picked as f64 / xs.len() as f64
                ),
            );
        }
        let last = log.last().copied();
        if let Some(r) = last {
            ctx.progress(
                grasps.len() as u64,
                grasps.len() as u64,
                format!(
                    "fitted{}: loss {:.4} (from {:.4}), the picked arms lift {:.1}% of the training attempts",
                    if p.fit.per_grasp {
                        " the feature model (for grasps not listed)"
                    } else {
                        ""
                    },
                    r.loss,
                    log[0].loss,
                    100.0 * r.picked
                ),
            );
        }
        let json = serde_json::to_string(&model.config).expect("json");
        ctx.write(
            "policy",
            &tensor_batch("policy", &model.tensors(), p.fit.iterations, &json)?,
        )?;
        let lb = RecordBatch::try_new(
            SchemaSet::shipped_arrow("decision_log", &[]),
            vec![
                Arc::new(Int64Array::from(
                    log.iter().map(|r| r.iteration as i64).collect::<Vec<_>>(),
                )) as ArrayRef,
                Arc::new(Float32Array::from(
                    log.iter().map(|r| r.loss as f32).collect::<Vec<_>>(),
                )),
                Arc::new(Float32Array::from(
                    log.iter().map(|r| r.picked as f32).collect::<Vec<_>>(),
                )),
            ],
        )
        .map_err(StageError::batch("decision_log"))?;
        ctx.write("decision_log", &lb)?;
        ctx.write(
            "decision_data",
            &data_batch(&grasps, &branched, &model, arms)?,
        )
    }
}

/// Appends the branches of the connected `pooled_*` inputs (their attempts that reached the
/// decision; features as stored, at f32) to `xs` and `ys`; returns "table: attempts" per
/// input. A table of other arms or features is refused, naming it.
fn pooled_data(
    ctx: &ShardContext<'_>,
    arms: usize,
    xs: &mut Vec<[f64; FEATURES]>,
    ys: &mut Vec<Vec<bool>>,
    ids: &mut Vec<u64>,
) -> Result<Vec<String>, StageError> {
    use arrow_array::{Array, FixedSizeListArray};
    let mut out = Vec::new();
    for slot in POOLED {
        let Ok(input) = ctx.input(slot) else {
            continue;
        };
        let table = input.table.clone();
        let refuse = |m: String| {
            StageError::area(TrainDecisionError::Pooled(format!(
                "input {slot} (table {table:?}): {m}"
            )))
        };
        let mut n = 0usize;
        for b in input.read_all()? {
            let reached = crate::pipeline::column::<BooleanArray>(&b, "reached")?;
            let gid = crate::pipeline::column::<UInt64Array>(&b, "grasp_id")?;
            let feats = crate::pipeline::column::<FixedSizeListArray>(&b, "features")?;
            let lifted = crate::pipeline::column::<FixedSizeListArray>(&b, "lifted")?;
            if feats.value_length() as usize != FEATURES {
                return Err(refuse(format!(
                    "{} features per attempt, this build's layout {DECISION_LAYOUT:?} has {FEATURES}",
                    feats.value_length()
                )));
            }
            if lifted.value_length() as usize != arms {
                return Err(refuse(format!(
                    "{} arms per attempt, this stage's decide settings have {arms} (pool draws with the same decide settings)",
                    lifted.value_length()
                )));
            }
            let row = |list: &FixedSizeListArray, i: usize| -> Result<Vec<f32>, StageError> {
                let v = list.value(i);
                v.as_any()
                    .downcast_ref::<Float32Array>()
                    .map(|a| a.values().to_vec())
                    .ok_or_else(|| refuse("its lists are not f32 values".into()))
            };
            for i in 0..b.num_rows() {
                if !reached.value(i) {
                    continue;
                }
                let (f, l) = (row(feats, i)?, row(lifted, i)?);
                let mut x = [0.0; FEATURES];
                for (v, s) in x.iter_mut().zip(&f) {
                    *v = f64::from(*s);
                }
                xs.push(x);
                ys.push(l.iter().map(|v| *v > 0.5).collect());
                ids.push(gid.value(i));
                n += 1;
            }
        }
        out.push(format!("{table}: {n}"));
    }
    Ok(out)
}

fn data_batch(
    grasps: &[(u64, u64, Vec<f64>)],
    branched: &[Vec<(u64, Branches)>],
    model: &DecisionModel,
    arms: usize,
) -> Result<RecordBatch, StageError> {
    let (mut gid, mut attempt, mut seed, mut reached, mut chosen) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut feats, mut lifted) = (Vec::new(), Vec::new());
    for ((g, _, _), rows) in grasps.iter().zip(branched) {
        for (a, (s, b)) in rows.iter().enumerate() {
            gid.push(*g);
            attempt.push(a as i32);
            seed.push(*s);
            reached.push(b.features.is_some());
            let x = b.features.unwrap_or([0.0; FEATURES]);
            feats.extend(x.iter().map(|v| *v as f32));
            chosen.push(b.features.map_or(0, |x| model.choose_for(*g, &x)) as i32);
            for k in 0..arms {
                lifted.push(
                    b.outcomes
                        .get(k)
                        .map_or(0.0, |o| f32::from(u8::from(o.success))),
                );
            }
        }
    }
    RecordBatch::try_new(
        SchemaSet::shipped_arrow("decision_data", &[("features", FEATURES), ("lifted", arms)]),
        vec![
            Arc::new(UInt64Array::from(gid)) as ArrayRef,
            Arc::new(Int32Array::from(attempt)),
            Arc::new(UInt64Array::from(seed)),
            Arc::new(BooleanArray::from(reached)),
            Arc::new(vector_column(feats, FEATURES)),
            Arc::new(vector_column(lifted, arms)),
            Arc::new(Int32Array::from(chosen)),
        ],
    )
    .map_err(StageError::batch("decision_data"))
}

/// Reads a decision model table (a `train_decision` stage's `policy`) for the execution
/// hand `exec`, refusing one of another hand or feature layout, or a PPO policy.
pub fn read_decision(
    batches: &[RecordBatch],
    table: &str,
    hand: &str,
    hash: &str,
    dofs: usize,
) -> Result<DecisionModel, StageError> {
    let bad = |m: String| {
        StageError::area(crate::rl::PolicyError::Tensors {
            table: table.to_string(),
            message: m,
        })
    };
    let (config, _, tensors) = crate::pipeline::read_tensor_table(batches, table, bad)?;
    let cfg: DecisionConfig = serde_json::from_str(&config).map_err(|e| {
        bad(format!(
            "the config column is not a one-step decision's configuration (controller = \"decision\" runs a train_decision stage's policy; a train_policy stage's needs controller = \"policy\"): {e}"
        ))
    })?;
    if cfg.hand != hand || cfg.hand_hash != hash || cfg.dofs != dofs {
        return Err(bad(format!(
            "the decision was trained for hand {:?} (model hash {}, {} dofs), not this rollout's {hand:?} (model hash {hash}, {dofs} dofs)",
            cfg.hand, cfg.hand_hash, cfg.dofs
        )));
    }
    if cfg.layout != DECISION_LAYOUT {
        return Err(bad(format!(
            "the decision's feature layout is {:?}, this build's {DECISION_LAYOUT:?}",
            cfg.layout
        )));
    }
    if let Some((field, message)) = cfg
        .decide
        .problem(&Protocol::default())
        .filter(|(f, _)| *f != "decide.probe_s")
    {
        return Err(bad(format!("its {field} {message}")));
    }
    DecisionModel::from_tensors(cfg, &tensors).map_err(bad)
}
