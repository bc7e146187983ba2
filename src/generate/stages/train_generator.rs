//! Stage kind `train_generator`: the diffusion model trained on a trainset, written as a
//! `generator_model` table (its checkpoint) and a `training_log`; one shard, resumable from
//! the checkpoints (weights, their moving average, the optimiser state) it keeps in
//! staging.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{ArrayRef, Float32Array, StringArray, UInt64Array};
use serde::{Deserialize, Serialize};

use super::common::{GeneratorError, PosedClouds, check_splits, model_batch, read_model_table};
use crate::generate::data::{Example, Normalisation, Output, condition};
use crate::generate::model::NetConfig;
use crate::generate::train::{Diffusion, ModelConfig, TrainOptions, TrainSet, Trainer};
use crate::math::mix_seed;
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError, TensorMap, column,
    f32_vectors,
};
use crate::store::SchemaSet;

/// A checkpoint file's model table (`table` in errors): configuration, step, tensors.
fn read_checkpoint(
    file: &std::path::Path,
    table: &str,
) -> Result<(ModelConfig, usize, TensorMap), StageError> {
    let batches = crate::store::read_parquet_files(&[(file.to_path_buf(), u64::MAX / 4)], None)?;
    read_model_table(&batches, table)
}

/// Writes `tensors` of `step` to a checkpoint file as a model table.
fn write_checkpoint(
    file: &std::path::Path,
    table: &str,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    step: usize,
    config: &str,
) -> Result<(), StageError> {
    let mut w = crate::store::TableWriter::new(
        file,
        table,
        SchemaSet::builtin()
            .get("generator_model")
            .expect("shipped")
            .clone(),
        BTreeMap::new(),
    );
    w.write(&model_batch(tensors, step, config)?)?;
    w.finish()?;
    Ok(())
}

/// Parameters of `train_generator`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainGeneratorParams {
    /// What the network denoises: `"keypoints"` (the paper) or `"joints"` (Table IIa).
    pub output: Output,
    /// The network.
    #[serde(flatten)]
    pub net: NetConfig,
    /// The diffusion schedule.
    #[serde(flatten)]
    pub diffusion: Diffusion,
    /// The optimisation.
    #[serde(flatten)]
    pub train: TrainOptions,
    /// Trainset rows of these splits.
    pub splits: Vec<String>,
    /// Mixed with the pipeline seed for the initial weights and the batches.
    pub seed: u64,
    /// A `training_log` row (and a progress update) every this many steps.
    pub log_every: usize,
    /// A resumable checkpoint in staging every this many steps.
    pub checkpoint_every: usize,
    /// Placements of the trainset held out of training (chosen by a hash of their ids, so
    /// the same set whatever the table's order): their grasps' loss is measured at every
    /// log row (`val_loss`, over `validation_batches` fixed batches), a held-out curve
    /// beside the training one. 0: none, and left out of the stage key.
    #[serde(skip_serializing_if = "is_zero_usize")]
    pub validation: usize,
    /// Batches the held-out loss is averaged over (with `validation`).
    #[serde(skip_serializing_if = "is_default_batches")]
    pub validation_batches: usize,
}

fn is_zero_usize(n: &usize) -> bool {
    *n == 0
}

const DEFAULT_VALIDATION_BATCHES: usize = 8;

fn is_default_batches(n: &usize) -> bool {
    *n == DEFAULT_VALIDATION_BATCHES
}

impl Default for TrainGeneratorParams {
    fn default() -> Self {
        TrainGeneratorParams {
            output: Output::Keypoints,
            net: NetConfig::default(),
            diffusion: Diffusion::default(),
            train: TrainOptions::default(),
            splits: vec!["train".into()],
            seed: 0,
            log_every: 25,
            checkpoint_every: 250,
            validation: 0,
            validation_batches: DEFAULT_VALIDATION_BATCHES,
        }
    }
}

/// Stage kind `train_generator`.
pub struct TrainGeneratorStage;

impl Stage for TrainGeneratorStage {
    type Params = TrainGeneratorParams;
    const KIND: &'static str = "train_generator";
    const CODE_VERSION: u32 = 2;
    const ABOUT: &'static str =
        "trains the diffusion grasp generator (PointNet++ + cross-attention, DDPM) on a trainset";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("trainset", "trainset"),
            InputSlot::required("trainset_points", "trainset_points"),
            InputSlot::required("keypoint_stats", "keypoint_stats"),
        ]
    }

    fn outputs(&self, _: &TrainGeneratorParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("model", "generator_model"),
            OutputDecl::new("training_log", "training_log"),
        ]
    }

    fn check(&self, p: &TrainGeneratorParams) -> Result<(), ParamError> {
        check_splits(&p.splits)?;
        let n = &p.net;
        ParamError::check_count("width", n.width, 8, 1024)?;
        ParamError::check_count("layers", n.layers, 1, 32)?;
        ParamError::check_count("heads", n.heads, 1, 64)?;
        if !n.width.is_multiple_of(n.heads) {
            return Err(ParamError::new(
                "heads",
                format!(
                    "must divide width ({} is not a multiple of {})",
                    n.width, n.heads
                ),
            ));
        }
        ParamError::check_count("point_width", n.point_width, 4, 1024)?;
        let g = n.grouping();
        ParamError::check_count("c1", g.c1, 1, 4096)?;
        ParamError::check_count("n1", g.n1, 1, 256)?;
        ParamError::check_count("c2", g.c2, 1, g.c1.max(1))?;
        ParamError::check_count("n2", g.n2, 1, 256)?;
        ParamError::check_above("r1_m", f64::from(g.r1_m), 0.0, 1.0)?;
        ParamError::check_above("r2_m", f64::from(g.r2_m), 0.0, 1.0)?;
        let d = &p.diffusion;
        ParamError::check_count("diffusion_steps", d.diffusion_steps, 1, 10_000)?;
        ParamError::check_above("beta_start", d.beta_start, 0.0, 0.5)?;
        ParamError::check_above("beta_end", d.beta_end, 0.0, 0.999)?;
        ParamError::check_above("noise_floor", d.noise_floor, 0.0, 1.0)?;
        if d.beta_end < d.beta_start {
            return Err(ParamError::new("beta_end", "must be at least beta_start"));
        }
        let t = &p.train;
        ParamError::check_count("steps", t.steps, 1, 10_000_000)?;
        ParamError::check_count("placements_per_batch", t.placements_per_batch, 1, 4096)?;
        ParamError::check_count("grasps_per_placement", t.grasps_per_placement, 1, 4096)?;
        ParamError::check_above("lr", t.lr, 0.0, 1.0)?;
        ParamError::check_closed("warmup", t.warmup, 0.0, 1.0)?;
        ParamError::check_closed("lr_floor", t.lr_floor, 0.0, 1.0)?;
        ParamError::check_closed("weight_decay", t.weight_decay, 0.0, 1.0)?;
        ParamError::check_closed("clip_norm", t.clip_norm, 0.0, 1e6)?;
        ParamError::check_below("ema", t.ema, 0.0, 1.0)?;
        ParamError::check_count("log_every", p.log_every, 1, 10_000_000)?;
        ParamError::check_count("checkpoint_every", p.checkpoint_every, 1, 10_000_000)?;
        ParamError::check_count("validation", p.validation, 0, 1_000_000)?;
        ParamError::check_count("validation_batches", p.validation_batches, 1, 10_000)
    }

    fn run_shard(
        &self,
        p: &TrainGeneratorParams,
        ctx: &mut ShardContext<'_>,
    ) -> Result<(), StageError> {
        let (mean, std) = read_stats(ctx)?;
        let (rows, hand, hand_hash) = read_trainset(ctx, &p.splits)?;
        if let Some(r) = rows.first()
            && r.keypoints.len() != mean.len()
        {
            return Err(StageError::area(GeneratorError::KeypointCount {
                trainset: r.keypoints.len(),
                stats: mean.len(),
            }));
        }
        let norm = match p.output {
            Output::Keypoints => Normalisation::keypoints(&mean, &std),
            Output::Joints => {
                let states: Vec<Vec<f64>> = rows.iter().map(|r| r.state.clone()).collect();
                Normalisation::joints(&states, &mean, &std)
            }
        };
        let clouds = read_trainset_points(ctx)?;
        let points_per_object = clouds
            .values()
            .flat_map(|c| c.iter().map(|(_, p)| p.len()))
            .next()
            .unwrap_or(0);
        // The held-out placements: the `validation` ones whose ids hash lowest.
        let mut ids: Vec<u64> = rows.iter().map(|r| r.placement).collect();
        ids.sort_unstable();
        ids.dedup();
        if p.validation > 0 && p.validation >= ids.len() {
            return Err(ParamError::new(
                "validation",
                format!(
                    "{} held-out placements leave none to train on (the trainset has {})",
                    p.validation,
                    ids.len()
                ),
            )
            .into());
        }
        ids.sort_by_key(|id| {
            (
                blake3::hash(&id.to_le_bytes()).as_bytes()[..8].to_vec(),
                *id,
            )
        });
        let held: std::collections::BTreeSet<u64> = ids.into_iter().take(p.validation).collect();
        let (val_rows, train_rows): (Vec<&TrainRow>, Vec<&TrainRow>) =
            rows.iter().partition(|r| held.contains(&r.placement));
        let build = |rows: &[&TrainRow]| train_set(rows, &clouds, &norm, p);
        let set = build(&train_rows)?;
        let validation = if val_rows.is_empty() {
            None
        } else {
            Some(build(&val_rows)?)
        };
        let cfg = ModelConfig {
            net: p.net,
            diffusion: p.diffusion,
            norm,
            points_per_object,
            hand,
            hand_hash,
            seed: mix_seed(ctx.item_seed(0), p.seed),
        }
        .fitted(&set);
        let config = serde_json::to_string(&cfg).expect("json");
        // Resume from the last checkpoint of an interrupted run of this same stage key. A
        // checkpoint is `checkpoint.parquet` (the weights and their step), written last, and
        // the files named by its step beside it: the optimiser state, the weights' average
        // and the log. A kill at any moment of a checkpoint leaves the previous one whole.
        let scratch = ctx.scratch_dir()?.to_path_buf();
        let ckpt = scratch.join("checkpoint.parquet");
        let resumed = if ckpt.is_file() {
            let (stored_cfg, step, tensors) = read_checkpoint(&ckpt, "checkpoint")?;
            (stored_cfg == cfg).then_some((step, tensors))
        } else {
            None
        };
        let at =
            |name: &str, step: usize, ext: &str| scratch.join(format!("{name}-{step:09}.{ext}"));
        // The optimiser state of the same step, when there is one: an exact continuation.
        let state: Option<OptimizerState> = resumed.as_ref().and_then(|(s, _)| {
            std::fs::read_to_string(at("optimizer", *s, "json"))
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
                .filter(|st: &OptimizerState| st.step == *s && scratch.join(&st.file).is_file())
        });
        let mut log = LogRows::default();
        if resumed.is_some() {
            let log_file = scratch.join("training_log.parquet");
            if log_file.is_file() {
                log = LogRows::read(&crate::store::read_parquet_files(
                    &[(log_file, u64::MAX / 4)],
                    None,
                )?)?;
            }
        }
        let state_file = state.as_ref().map(|st| scratch.join(&st.file));
        let mut trainer = Trainer::resume(
            &set,
            cfg.clone(),
            p.train,
            resumed.as_ref().map(|(s, t)| {
                (
                    *s,
                    t,
                    state
                        .as_ref()
                        .zip(state_file.as_deref())
                        .map(|(st, f)| (&st.ids, f)),
                )
            }),
        )
        .map_err(|e| StageError::area(GeneratorError::from(e)))?;
        log.rows.retain(|r| r.step <= trainer.step_count() as i64);
        // The weights' moving average of the checkpoint's step (without one, the average
        // restarts from the checkpoint's weights).
        if let Some((s, _)) = &resumed
            && trainer.average().is_some()
            && at("checkpoint_average", *s, "parquet").is_file()
        {
            let (stored_cfg, step, tensors) = read_checkpoint(
                &at("checkpoint_average", *s, "parquet"),
                "checkpoint_average",
            )?;
            if stored_cfg == cfg && step == *s {
                trainer
                    .set_average(&tensors)
                    .map_err(|e| StageError::area(GeneratorError::from(e)))?;
            }
        }
        if let Some((s, _)) = &resumed {
            ctx.progress(
                *s as u64,
                p.train.steps as u64,
                format!(
                    "resumed from the checkpoint of step {s} ({})",
                    if state.is_some() {
                        "with the optimiser state"
                    } else {
                        "the optimiser's moments restart"
                    }
                ),
            );
        }
        let (mut sum, mut count, mut samples) =
            state.as_ref().map_or((0f64, 0, 0), |st| st.interval);
        let mut interval = std::time::Instant::now();
        while !trainer.done() {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let r = trainer
                .step()
                .map_err(|e| StageError::area(GeneratorError::from(e)))?;
            sum += f64::from(r.loss);
            count += 1;
            samples += r.samples;
            if r.step % p.log_every == 0 || trainer.done() {
                let secs = interval.elapsed().as_secs_f64();
                let loss = (sum / count as f64) as f32;
                let val = validation
                    .as_ref()
                    .map(|v| trainer.loss_on(v, p.validation_batches));
                log.rows.push(LogRow {
                    step: r.step as i64,
                    loss,
                    lr: r.lr as f32,
                    seconds: secs as f32,
                    samples_per_s: (samples as f64 / secs.max(1e-9)) as f32,
                    val_loss: val,
                });
                ctx.progress(
                    r.step as u64,
                    p.train.steps as u64,
                    format!(
                        "loss {loss:.4}{}, {:.0} samples/s",
                        val.map_or(String::new(), |v| format!(", held out {v:.4}")),
                        samples as f64 / secs.max(1e-9)
                    ),
                );
                (sum, count, samples) = (0.0, 0, 0);
                interval = std::time::Instant::now();
            }
            if r.step % p.checkpoint_every == 0 && !trainer.done() {
                // The step's companions first, the weights last: `checkpoint.parquet` is
                // what a resume starts from, so until it is replaced the previous checkpoint
                // and its companions stay whole (the log may run ahead: it is cut back).
                let file = format!("optimizer-{:09}.bpk", r.step);
                let ids = trainer
                    .save_optimizer(&scratch.join(&file))
                    .map_err(|e| StageError::area(GeneratorError::from(e)))?;
                let st = OptimizerState {
                    step: r.step,
                    file,
                    ids,
                    interval: (sum, count, samples),
                };
                crate::store::write_atomic(
                    &at("optimizer", r.step, "json"),
                    serde_json::to_string(&st).expect("json").as_bytes(),
                )?;
                if let Some(avg) = trainer.average() {
                    write_checkpoint(
                        &at("checkpoint_average", r.step, "parquet"),
                        "checkpoint_average",
                        avg,
                        r.step,
                        &config,
                    )?;
                }
                let mut w = crate::store::TableWriter::new(
                    &scratch.join("training_log.parquet"),
                    "training_log",
                    SchemaSet::builtin()
                        .get("training_log")
                        .expect("shipped")
                        .clone(),
                    BTreeMap::new(),
                );
                w.write(&log.batch()?)?;
                w.finish()?;
                write_checkpoint(&ckpt, "checkpoint", &trainer.parameters(), r.step, &config)?;
                // The companions of older steps are no longer named by anything.
                let keep = format!("{:09}.", r.step);
                if let Ok(rd) = std::fs::read_dir(&scratch) {
                    for e in rd.flatten() {
                        let n = e.file_name().to_string_lossy().into_owned();
                        let companion = ["optimizer-", "checkpoint_average-"]
                            .iter()
                            .any(|p| n.starts_with(p));
                        if companion && !n.contains(&keep) {
                            let _ = std::fs::remove_file(e.path());
                        }
                    }
                }
            }
        }
        let step = trainer.step_count();
        ctx.write(
            "model",
            &model_batch(&trainer.trained_parameters(), step, &config)?,
        )?;
        ctx.write("training_log", &log.batch()?)
    }
}

/// Which optimiser state file belongs to the checkpoint of which step, and the parameter
/// ids it is keyed by.
#[derive(Debug, Serialize, Deserialize)]
struct OptimizerState {
    step: usize,
    file: String,
    ids: BTreeMap<String, u64>,
    /// The open log interval at the checkpoint (loss sum, steps, samples), so that a resumed
    /// run logs the interval's mean over all its steps, as an uninterrupted run does.
    #[serde(default)]
    interval: (f64, usize, usize),
}

/// One row of `training_log`.
#[derive(Debug, Clone, Copy)]
struct LogRow {
    step: i64,
    loss: f32,
    lr: f32,
    seconds: f32,
    samples_per_s: f32,
    /// The held-out loss, with `validation`.
    val_loss: Option<f32>,
}

/// Rows of `training_log`.
#[derive(Debug, Default)]
struct LogRows {
    rows: Vec<LogRow>,
}

impl LogRows {
    fn batch(&self) -> Result<RecordBatch, StageError> {
        let col = |f: fn(&LogRow) -> f32| -> ArrayRef {
            Arc::new(Float32Array::from(
                self.rows.iter().map(f).collect::<Vec<_>>(),
            ))
        };
        RecordBatch::try_new(
            SchemaSet::shipped_arrow("training_log", &[]),
            vec![
                Arc::new(arrow_array::Int64Array::from(
                    self.rows.iter().map(|r| r.step).collect::<Vec<_>>(),
                )),
                col(|r| r.loss),
                col(|r| r.lr),
                col(|r| r.seconds),
                col(|r| r.samples_per_s),
                Arc::new(Float32Array::from(
                    self.rows.iter().map(|r| r.val_loss).collect::<Vec<_>>(),
                )),
            ],
        )
        .map_err(StageError::batch("training_log"))
    }

    fn read(batches: &[RecordBatch]) -> Result<LogRows, StageError> {
        let mut rows = Vec::new();
        for b in batches {
            let s = column::<arrow_array::Int64Array>(b, "step")?;
            let f = |n: &str| column::<Float32Array>(b, n);
            let (l, r, t, x) = (f("loss")?, f("lr")?, f("seconds")?, f("samples_per_s")?);
            // A log written before `val_loss` existed has no such column.
            let v = b
                .column_by_name("val_loss")
                .and_then(|c| c.as_any().downcast_ref::<Float32Array>().cloned());
            for i in 0..b.num_rows() {
                rows.push(LogRow {
                    step: s.value(i),
                    loss: l.value(i),
                    lr: r.value(i),
                    seconds: t.value(i),
                    samples_per_s: x.value(i),
                    val_loss: v
                        .as_ref()
                        .filter(|v| arrow_array::Array::is_valid(*v, i))
                        .map(|v| v.value(i)),
                });
            }
        }
        Ok(LogRows { rows })
    }
}

/// The keypoint statistics (mean, std).
fn read_stats(ctx: &ShardContext<'_>) -> Result<(Vec<f32>, Vec<f32>), StageError> {
    for b in ctx.input("keypoint_stats")?.read_all()? {
        if b.num_rows() > 0 {
            let (mean, n) = f32_vectors(&b, "keypoint_stats", "mean")?;
            let (std, _) = f32_vectors(&b, "keypoint_stats", "std")?;
            return Ok((mean[..n].to_vec(), std[..n].to_vec()));
        }
    }
    Err(StageError::EmptyInput {
        slot: "keypoint_stats".into(),
        table: ctx.input("keypoint_stats")?.table.clone(),
        consequence: "there is no normalisation to train with",
    })
}

/// One trainset row as training needs it.
struct TrainRow {
    grasp_id: u64,
    placement: u64,
    keypoints: Vec<f32>,
    state: Vec<f64>,
}

/// The training data of `rows`: the conditions of their placements (in placement id order)
/// and their examples in `p.output`'s values.
fn train_set(
    rows: &[&TrainRow],
    clouds: &BTreeMap<u64, PosedClouds>,
    norm: &Normalisation,
    p: &TrainGeneratorParams,
) -> Result<TrainSet, StageError> {
    let mut index: BTreeMap<u64, usize> = BTreeMap::new();
    for r in rows {
        let next = index.len();
        index.entry(r.placement).or_insert(next);
    }
    let mut conditions = vec![None; index.len()];
    for (pid, &i) in &index {
        let objs = clouds
            .get(pid)
            .ok_or_else(|| StageError::area(GeneratorError::NoClouds(*pid)))?;
        conditions[i] = Some(condition(objs, norm, &p.net.grouping()));
    }
    let conditions: Vec<_> = conditions.into_iter().map(|c| c.expect("filled")).collect();
    let examples: Vec<Example> = rows
        .iter()
        .map(|r| {
            let v: Vec<f32> = match p.output {
                Output::Keypoints => r.keypoints.clone(),
                Output::Joints => r.state.iter().map(|x| *x as f32).collect(),
            };
            Example {
                grasp_id: r.grasp_id,
                placement: index[&r.placement],
                x0: norm.encode(&v),
            }
        })
        .collect();
    Ok(TrainSet::new(conditions, examples))
}

/// The trainset rows of `splits`, and their hand's name and model hash.
fn read_trainset(
    ctx: &ShardContext<'_>,
    splits: &[String],
) -> Result<(Vec<TrainRow>, String, String), StageError> {
    let input = ctx.input("trainset")?;
    let table = input.table.clone();
    let mut rows = Vec::new();
    let mut hand: Option<(String, String)> = None;
    for b in input.read_all()? {
        let ids = column::<UInt64Array>(&b, "grasp_id")?;
        let pids = column::<UInt64Array>(&b, "placement_id")?;
        let split = column::<StringArray>(&b, "split")?;
        let hands = column::<StringArray>(&b, "hand")?;
        let hashes = column::<StringArray>(&b, "hand_hash")?;
        let (kp, n) = f32_vectors(&b, &table, "keypoints")?;
        let (pos, _) = f32_vectors(&b, &table, "wrist_pos")?;
        let (rot, _) = f32_vectors(&b, &table, "wrist_rot")?;
        let (q, nq) = f32_vectors(&b, &table, "q")?;
        for i in 0..b.num_rows() {
            if !splits.iter().any(|s| s == split.value(i)) {
                continue;
            }
            let h = (hands.value(i).to_string(), hashes.value(i).to_string());
            match &hand {
                None => hand = Some(h),
                Some(k) if *k != h => {
                    return Err(StageError::area(GeneratorError::MixedHands(
                        format!("{} {}", k.0, k.1),
                        format!("{} {}", h.0, h.1),
                    )));
                }
                _ => {}
            }
            let mut state: Vec<f64> = pos[3 * i..3 * i + 3]
                .iter()
                .map(|v| f64::from(*v))
                .collect();
            state.extend(rot[6 * i..6 * i + 6].iter().map(|v| f64::from(*v)));
            state.extend(q[nq * i..nq * (i + 1)].iter().map(|v| f64::from(*v)));
            rows.push(TrainRow {
                grasp_id: ids.value(i),
                placement: pids.value(i),
                keypoints: kp[n * i..n * (i + 1)].to_vec(),
                state,
            });
        }
    }
    if rows.is_empty() {
        return Err(StageError::EmptyInput {
            slot: "trainset".into(),
            table,
            consequence: "there are no grasps of the chosen splits to train on",
        });
    }
    let (h, hash) = hand.expect("rows have a hand");
    Ok((rows, h, hash))
}

/// A slot, its object id and points.
type SlotCloud = (i32, u64, Vec<[f32; 3]>);

/// Object id and points per slot, by placement, from `trainset_points`.
fn read_trainset_points(ctx: &ShardContext<'_>) -> Result<BTreeMap<u64, PosedClouds>, StageError> {
    let mut by: BTreeMap<u64, Vec<SlotCloud>> = BTreeMap::new();
    for b in ctx.input("trainset_points")?.read_all()? {
        let pids = column::<UInt64Array>(&b, "placement_id")?;
        let slots = column::<arrow_array::Int32Array>(&b, "slot")?;
        let oids = column::<UInt64Array>(&b, "object_id")?;
        let (pts, n3) = f32_vectors(&b, "trainset_points", "points")?;
        for i in 0..b.num_rows() {
            let p: Vec<[f32; 3]> = pts[n3 * i..n3 * (i + 1)]
                .chunks(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect();
            by.entry(pids.value(i))
                .or_default()
                .push((slots.value(i), oids.value(i), p));
        }
    }
    Ok(by
        .into_iter()
        .map(|(pid, mut v)| {
            v.sort_by_key(|(s, ..)| *s);
            (pid, v.into_iter().map(|(_, o, p)| (o, p)).collect())
        })
        .collect())
}
