//! The generator's stage kinds:
//!
//! - `assemble`: the training set from a (filtered) grasps table, its placements and object
//!   points, and optionally the grasps' metrics. One shard: the near-duplicate removal, the
//!   balance per combination and the statistics see every grasp.
//! - `train_generator`: the diffusion model trained on a trainset, written as a
//!   `generator_model` table (its checkpoint) and a `training_log`; one shard, resumable.
//! - `generate`: grasps sampled from a model table per placement, through IK and
//!   (optionally) refinement, as a grasps-shaped `generated_grasps` table.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, StringArray, UInt64Array,
};
use arrow::record_batch::RecordBatch;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use super::assemble::{Candidate, keypoint_stats, select};
use super::data::{Example, Normalisation, Output, condition};
use super::model::NetConfig;
use super::train::{
    Diffusion, Generator, ModelConfig, SampleOptions, TrainError, TrainOptions, TrainSet, Trainer,
};
use crate::math::{content_id, mix_seed};
use crate::object::{MAX_OBJECTS, PlacementRow, load_placements};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, TensorMap,
    column, f32_vectors, read_tensor_table, tensor_batch,
};
use crate::refine::HandParams;
use crate::store::{SchemaSet, uint64_vector_column, vector_column};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry
        .register(AssembleStage)
        .register(TrainGeneratorStage)
        .register(GenerateStage);
}

/// Stage kind `assemble`.
pub struct AssembleStage;

/// The splits a placement can be in.
const SPLITS: [&str; 4] = [
    "train",
    "test_placement",
    "test_combination",
    "test_geometry",
];

/// Parameters of `assemble`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssembleParams {
    /// Placements of these splits only.
    pub splits: Vec<String>,
    /// Only grasps the filter accepted (when the input has a verdict).
    pub accepted_only: bool,
    /// Two grasps of one placement closer than this (mean keypoint distance, mm) are
    /// near-duplicates: the one of higher energy is dropped (0: keep both).
    pub dedup_mm: f64,
    /// At most this many grasps per combination (none: all).
    pub max_per_combo: Option<usize>,
    /// Surface points per object in `trainset_points`.
    pub points_per_object: usize,
}

impl Default for AssembleParams {
    fn default() -> Self {
        AssembleParams {
            splits: vec!["train".into()],
            accepted_only: true,
            dedup_mm: 1.0,
            max_per_combo: None,
            points_per_object: 512,
        }
    }
}

impl Stage for AssembleStage {
    type Params = AssembleParams;
    const KIND: &'static str = "assemble";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "the generator's training set: kept grasps, object clouds per placement, keypoint stats";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("grasps", "grasps"),
            InputSlot::required("placements", "placements"),
            InputSlot::required("object_points", "object_points"),
            InputSlot::optional("metrics", "metrics"),
        ]
    }

    fn outputs(&self, _: &AssembleParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("trainset", "trainset"),
            OutputDecl::new("trainset_points", "trainset_points"),
            OutputDecl::new("keypoint_stats", "keypoint_stats"),
        ]
    }

    fn check(&self, p: &AssembleParams) -> Result<(), ParamError> {
        check_splits(&p.splits)?;
        ParamError::check_closed("dedup_mm", p.dedup_mm, 0.0, 100.0)?;
        if p.max_per_combo == Some(0) {
            return Err(ParamError::new(
                "max_per_combo",
                "must be at least 1 (leave it out for no cap)",
            ));
        }
        ParamError::check_count("points_per_object", p.points_per_object, 1, 65_536)
    }

    fn run_shard(&self, p: &AssembleParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let placements = load_placements(ctx, "placements")?;
        let metrics = match ctx.input("metrics") {
            Ok(_) => metrics_by_grasp(ctx)?,
            Err(_) => HashMap::new(),
        };
        let input = ctx.input("grasps")?;
        let table = input.table.clone();
        let batches = input.read_all()?;
        // Candidates: (batch, row) of every grasp of the chosen splits (accepted ones).
        let mut at: Vec<(usize, usize)> = Vec::new();
        let mut cands: Vec<Candidate> = Vec::new();
        let mut kp_len = None;
        for (bi, b) in batches.iter().enumerate() {
            let ids = column::<UInt64Array>(b, "grasp_id")?;
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let combos = column::<StringArray>(b, "combo_id")?;
            let splits = column::<StringArray>(b, "split")?;
            let energy = column::<Float32Array>(b, "energy")?;
            let (kps, n) = f32_vectors(b, &table, "keypoints")?;
            if *kp_len.get_or_insert(n) != n {
                return Err(StageError::column("grasps", "keypoints", "one length"));
            }
            let accepted = b
                .column_by_name("accepted")
                .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
                .filter(|_| p.accepted_only);
            for i in 0..b.num_rows() {
                if accepted.is_some_and(|a| !(a.is_valid(i) && a.value(i)))
                    || !p.splits.iter().any(|s| s == splits.value(i))
                {
                    continue;
                }
                at.push((bi, i));
                cands.push(Candidate {
                    id: ids.value(i),
                    placement: pids.value(i),
                    combo: combos.value(i).to_string(),
                    energy: f64::from(energy.value(i)),
                    keypoints: kps[n * i..n * (i + 1)].to_vec(),
                });
            }
        }
        let kept = select(&cands, p.dedup_mm / 1000.0, p.max_per_combo);
        let n_kp = kp_len.unwrap_or(0).max(1);
        let stats = keypoint_stats(kept.iter().map(|&k| cands[k].keypoints.as_slice()));
        let stats_batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("keypoint_stats", &[("mean", n_kp), ("std", n_kp)]),
            vec![
                Arc::new(UInt64Array::from(vec![stats.count as u64])),
                Arc::new(vector_column(pad(&stats.mean, n_kp), n_kp)),
                Arc::new(vector_column(pad(&stats.std, n_kp), n_kp)),
            ],
        )
        .map_err(StageError::batch("keypoint_stats"))?;
        {
            let w = ctx.writer("keypoint_stats")?;
            w.set_vector_len("mean", n_kp);
            w.set_vector_len("std", n_kp);
        }
        ctx.write("keypoint_stats", &stats_batch)?;

        // The trainset, batch by batch in input order.
        let mut used_placements = BTreeSet::new();
        let mut rows_of: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for &k in &kept {
            let (bi, i) = at[k];
            rows_of.entry(bi).or_default().push(i);
            used_placements.insert(cands[k].placement);
        }
        for (bi, rows) in rows_of {
            let b = &batches[bi];
            let idx =
                arrow::array::UInt32Array::from(rows.iter().map(|&i| i as u32).collect::<Vec<_>>());
            let take = |name: &str| -> Result<ArrayRef, StageError> {
                let c = b
                    .column_by_name(name)
                    .ok_or_else(|| StageError::column("grasps", name, "its schema's type"))?;
                arrow::compute::take(c, &idx, None).map_err(StageError::batch("trainset"))
            };
            let ids = column::<UInt64Array>(b, "grasp_id")?;
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let mut object_ids = Vec::with_capacity(rows.len() * MAX_OBJECTS);
            for &i in &rows {
                let pl = placements
                    .get(&pids.value(i))
                    .ok_or_else(|| StageError::MissingRow {
                        referrer: format!("grasp {}", ids.value(i)),
                        what: "placement",
                        id: pids.value(i),
                        table: "placements",
                    })?;
                let mut slots = [0u64; MAX_OBJECTS];
                for (s, body) in pl.bodies.iter().enumerate() {
                    slots[s] = body.0;
                }
                object_ids.extend(slots);
            }
            let metric = |f: fn(&(Option<f32>, f32)) -> Option<f32>| -> ArrayRef {
                Arc::new(Float32Array::from(
                    rows.iter()
                        .map(|&i| metrics.get(&ids.value(i)).and_then(f))
                        .collect::<Vec<_>>(),
                ))
            };
            let n_dof = column::<FixedSizeListArray>(b, "q")?.value_length() as usize;
            let mut columns: Vec<ArrayRef> = Vec::new();
            for name in ["grasp_id", "placement_id", "combo_id", "n_objects", "split"] {
                columns.push(take(name)?);
            }
            columns.push(Arc::new(uint64_vector_column(object_ids, MAX_OBJECTS)));
            for name in [
                "hand",
                "hand_hash",
                "wrist_pos",
                "wrist_rot",
                "q",
                "keypoints",
                "energy",
                "e_fc",
                "e_pen",
                "pen_mm",
                "contact_mm",
            ] {
                columns.push(take(name)?);
            }
            columns.push(metric(|m| m.0));
            columns.push(metric(|m| Some(m.1)));
            let schema =
                SchemaSet::shipped_arrow("trainset", &[("q", n_dof.max(1)), ("keypoints", n_kp)]);
            let batch =
                RecordBatch::try_new(schema, columns).map_err(StageError::batch("trainset"))?;
            {
                let w = ctx.writer("trainset")?;
                w.set_vector_len("q", n_dof.max(1));
                w.set_vector_len("keypoints", n_kp);
            }
            ctx.write("trainset", &batch)?;
        }

        // The object clouds of the training placements, posed.
        let clouds = object_clouds(ctx, p.points_per_object)?;
        let k = p.points_per_object;
        let (mut pid, mut slot, mut oid, mut name, mut pts, mut nrm) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        for id in &used_placements {
            let pl = &placements[id];
            for (s, (o, rot, pos)) in pl.bodies.iter().enumerate() {
                let (n, p_obj, n_obj) = clouds.get(o).ok_or_else(|| StageError::MissingRow {
                    referrer: format!("placement {id}"),
                    what: "object",
                    id: *o,
                    table: "object_points",
                })?;
                pid.push(*id);
                slot.push(s as i32);
                oid.push(*o);
                name.push(n.clone());
                for (x, g) in p_obj.iter().zip(n_obj) {
                    let w = rot * x + pos;
                    let nw = rot * g;
                    pts.extend([w.x as f32, w.y as f32, w.z as f32]);
                    nrm.extend([nw.x as f32, nw.y as f32, nw.z as f32]);
                }
            }
        }
        let batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("trainset_points", &[("points", 3 * k), ("normals", 3 * k)]),
            vec![
                Arc::new(UInt64Array::from(pid)),
                Arc::new(arrow::array::Int32Array::from(slot)),
                Arc::new(UInt64Array::from(oid)),
                Arc::new(StringArray::from(name)),
                Arc::new(vector_column(pts, 3 * k)),
                Arc::new(vector_column(nrm, 3 * k)),
            ],
        )
        .map_err(StageError::batch("trainset_points"))?;
        {
            let w = ctx.writer("trainset_points")?;
            w.set_vector_len("points", 3 * k);
            w.set_vector_len("normals", 3 * k);
        }
        ctx.write("trainset_points", &batch)
    }
}

/// `v` as f32, padded with zeros to `n` (an empty trainset has empty statistics).
fn pad(v: &[f64], n: usize) -> Vec<f32> {
    let mut out: Vec<f32> = v.iter().map(|x| *x as f32).collect();
    out.resize(n, 0.0);
    out
}

/// Q1 (null where unknown) and contact ratio by grasp id, from the metrics input.
fn metrics_by_grasp(
    ctx: &ShardContext<'_>,
) -> Result<HashMap<u64, (Option<f32>, f32)>, StageError> {
    let mut out = HashMap::new();
    for b in ctx.input("metrics")?.read_all()? {
        let ids = column::<UInt64Array>(&b, "grasp_id")?;
        let q1 = column::<Float32Array>(&b, "q1")?;
        let ratio = column::<Float32Array>(&b, "contact_ratio")?;
        for i in 0..b.num_rows() {
            let q = q1.is_valid(i).then(|| q1.value(i));
            out.insert(ids.value(i), (q, ratio.value(i)));
        }
    }
    Ok(out)
}

/// What `assemble` refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AssembleError {
    /// More points per object than the objects stage stored.
    #[error(
        "points_per_object is {wanted} but the object_points table stores {stored} per object (lower points_per_object or raise the objects stage's points)"
    )]
    TooFewPoints {
        /// Asked for.
        wanted: usize,
        /// Stored.
        stored: usize,
    },
}

/// An object's name, surface points and normals (object frame).
type Cloud = (String, Vec<Vector3<f64>>, Vec<Vector3<f64>>);

/// Each object's name and `k` of its surface points and normals (object frame), evenly
/// strided through the stored ones (a random sample).
fn object_clouds(ctx: &ShardContext<'_>, k: usize) -> Result<HashMap<u64, Cloud>, StageError> {
    let mut out = HashMap::new();
    for b in ctx.input("object_points")?.read_all()? {
        let ids = column::<UInt64Array>(&b, "object_id")?;
        let names = column::<StringArray>(&b, "name")?;
        let (pts, n3) = f32_vectors(&b, "object_points", "points")?;
        let (nrm, _) = f32_vectors(&b, "object_points", "normals")?;
        let n = n3 / 3;
        if n < k {
            return Err(StageError::area(AssembleError::TooFewPoints {
                wanted: k,
                stored: n,
            }));
        }
        for i in 0..b.num_rows() {
            let at = |v: &[f32], j: usize| {
                let o = i * n3 + 3 * j;
                Vector3::new(f64::from(v[o]), f64::from(v[o + 1]), f64::from(v[o + 2]))
            };
            let pick: Vec<usize> = (0..k).map(|j| j * n / k).collect();
            out.insert(
                ids.value(i),
                (
                    names.value(i).to_string(),
                    pick.iter().map(|&j| at(&pts, j)).collect(),
                    pick.iter().map(|&j| at(&nrm, j)).collect(),
                ),
            );
        }
    }
    Ok(out)
}

/// Each object's id and `k` surface points in the placement frame (m), slot order: the
/// clouds `assemble` writes to `trainset_points` and `generate` conditions on.
fn posed_clouds(
    pl: &PlacementRow,
    clouds: &HashMap<u64, Cloud>,
) -> Result<PosedClouds, StageError> {
    pl.bodies
        .iter()
        .map(|(o, rot, pos)| {
            let (_, p_obj, _) = clouds.get(o).ok_or_else(|| StageError::MissingRow {
                referrer: format!("placement {}", pl.id),
                what: "object",
                id: *o,
                table: "object_points",
            })?;
            let pts = p_obj
                .iter()
                .map(|x| {
                    let w = rot * x + pos;
                    [w.x as f32, w.y as f32, w.z as f32]
                })
                .collect();
            Ok((*o, pts))
        })
        .collect()
}

/// Object id and points per slot.
type PosedClouds = Vec<(u64, Vec<[f32; 3]>)>;

/// What the generator stages refuse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum GeneratorError {
    /// Grasps of several hands in one trainset.
    #[error(
        "the trainset holds grasps of more than one hand model ({0} and {1}); assemble one hand's grasps"
    )]
    MixedHands(String, String),
    /// Keypoint counts disagree.
    #[error(
        "the trainset's keypoints have {trainset} values per grasp but keypoint_stats has {stats} (another hand or keypoint set: re-run assemble)"
    )]
    KeypointCount {
        /// In the trainset.
        trainset: usize,
        /// In the statistics.
        stats: usize,
    },
    /// A training placement has no clouds.
    #[error("placement {0} of the trainset has no rows in trainset_points")]
    NoClouds(u64),
    /// A model table that cannot be read back.
    #[error("model table {table}: {message}")]
    ModelTable {
        /// Table name.
        table: String,
        /// What is wrong (names the tensor).
        message: String,
    },
    /// The model was trained for another hand.
    #[error(
        "model table {table} was trained on hand {model_hand} (model hash {model_hash}) but this stage uses {hand} (hash {hash})"
    )]
    OtherHand {
        /// Table name.
        table: String,
        /// The model's hand.
        model_hand: String,
        /// Its hash.
        model_hash: String,
        /// Ours.
        hand: String,
        /// Our hash.
        hash: String,
    },
    /// Training stopped.
    #[error(transparent)]
    Train(#[from] TrainError),
}

/// A model table read back: its configuration, step and tensors; truncated or inconsistent
/// tensors are refused naming the tensor.
pub fn read_model_table(
    batches: &[RecordBatch],
    table: &str,
) -> Result<(ModelConfig, usize, TensorMap), StageError> {
    let bad = |message: String| {
        StageError::area(GeneratorError::ModelTable {
            table: table.to_string(),
            message,
        })
    };
    let (config, step, tensors) = read_tensor_table(batches, table, bad)?;
    let cfg: ModelConfig = serde_json::from_str(&config).map_err(|e| {
        bad(format!(
            "the config column is not a model configuration: {e}"
        ))
    })?;
    Ok((cfg, step, tensors))
}

/// The rows of a generator model table.
fn model_batch(
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    step: usize,
    config: &str,
) -> Result<RecordBatch, StageError> {
    tensor_batch("generator_model", tensors, step, config)
}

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
        ParamError::check_count("checkpoint_every", p.checkpoint_every, 1, 10_000_000)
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
        // Conditions of the placements the examples use, in placement id order.
        let mut index: BTreeMap<u64, usize> = BTreeMap::new();
        for r in &rows {
            let next = index.len();
            index.entry(r.placement).or_insert(next);
        }
        let mut conditions = vec![None; index.len()];
        for (pid, &i) in &index {
            let objs = clouds
                .get(pid)
                .ok_or_else(|| StageError::area(GeneratorError::NoClouds(*pid)))?;
            conditions[i] = Some(condition(objs, &norm, &p.net.grouping()));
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
        let set = TrainSet::new(conditions, examples);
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
        // Resume from the last checkpoint of an interrupted run of this same stage key.
        let scratch = ctx.scratch_dir()?.to_path_buf();
        let ckpt = scratch.join("checkpoint.parquet");
        let ckpt_average = scratch.join("checkpoint_average.parquet");
        let resumed = if ckpt.is_file() {
            let (stored_cfg, step, tensors) = read_checkpoint(&ckpt, "checkpoint")?;
            (stored_cfg == cfg).then_some((step, tensors))
        } else {
            None
        };
        // The optimiser state of the same step, when there is one: an exact continuation.
        let state: Option<OptimizerState> = std::fs::read_to_string(scratch.join("optimizer.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .filter(|st: &OptimizerState| {
                resumed.as_ref().is_some_and(|(s, _)| *s == st.step)
                    && scratch.join(&st.file).is_file()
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
        log.rows.retain(|r| r.0 <= trainer.step_count() as i64);
        // The weights' moving average of the checkpoint's step (without one, the average
        // restarts from the checkpoint's weights).
        if let Some((s, _)) = &resumed
            && trainer.average().is_some()
            && ckpt_average.is_file()
        {
            let (stored_cfg, step, tensors) = read_checkpoint(&ckpt_average, "checkpoint_average")?;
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
        let (mut sum, mut count, mut samples) = (0f64, 0usize, 0usize);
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
                log.rows.push((
                    r.step as i64,
                    loss,
                    r.lr as f32,
                    secs as f32,
                    (samples as f64 / secs.max(1e-9)) as f32,
                ));
                ctx.progress(
                    r.step as u64,
                    p.train.steps as u64,
                    format!(
                        "loss {loss:.4}, {:.0} samples/s",
                        samples as f64 / secs.max(1e-9)
                    ),
                );
                (sum, count, samples) = (0.0, 0, 0);
                interval = std::time::Instant::now();
            }
            if r.step % p.checkpoint_every == 0 && !trainer.done() {
                let file = format!("optimizer-{:09}.bpk", r.step);
                let ids = trainer
                    .save_optimizer(&scratch.join(&file))
                    .map_err(|e| StageError::area(GeneratorError::from(e)))?;
                write_checkpoint(&ckpt, "checkpoint", &trainer.parameters(), r.step, &config)?;
                if let Some(avg) = trainer.average() {
                    write_checkpoint(&ckpt_average, "checkpoint_average", avg, r.step, &config)?;
                }
                let st = OptimizerState {
                    step: r.step,
                    file: file.clone(),
                    ids,
                };
                crate::store::write_atomic(
                    &scratch.join("optimizer.json"),
                    serde_json::to_string(&st).expect("json").as_bytes(),
                )?;
                // Older optimiser states are no longer named by anything.
                if let Ok(rd) = std::fs::read_dir(&scratch) {
                    for e in rd.flatten() {
                        let n = e.file_name().to_string_lossy().into_owned();
                        if n.starts_with("optimizer-") && n != file {
                            let _ = std::fs::remove_file(e.path());
                        }
                    }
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
}

/// Rows of `training_log`: step, loss, lr, seconds, samples/s.
#[derive(Debug, Default)]
struct LogRows {
    rows: Vec<(i64, f32, f32, f32, f32)>,
}

impl LogRows {
    fn batch(&self) -> Result<RecordBatch, StageError> {
        let col = |f: fn(&(i64, f32, f32, f32, f32)) -> f32| -> ArrayRef {
            Arc::new(Float32Array::from(
                self.rows.iter().map(f).collect::<Vec<_>>(),
            ))
        };
        RecordBatch::try_new(
            SchemaSet::shipped_arrow("training_log", &[]),
            vec![
                Arc::new(arrow::array::Int64Array::from(
                    self.rows.iter().map(|r| r.0).collect::<Vec<_>>(),
                )),
                col(|r| r.1),
                col(|r| r.2),
                col(|r| r.3),
                col(|r| r.4),
            ],
        )
        .map_err(StageError::batch("training_log"))
    }

    fn read(batches: &[RecordBatch]) -> Result<LogRows, StageError> {
        let mut rows = Vec::new();
        for b in batches {
            let s = column::<arrow::array::Int64Array>(b, "step")?;
            let f = |n: &str| column::<Float32Array>(b, n);
            let (l, r, t, x) = (f("loss")?, f("lr")?, f("seconds")?, f("samples_per_s")?);
            for i in 0..b.num_rows() {
                rows.push((s.value(i), l.value(i), r.value(i), t.value(i), x.value(i)));
            }
        }
        Ok(LogRows { rows })
    }
}

fn check_splits(splits: &[String]) -> Result<(), ParamError> {
    if splits.is_empty() {
        return Err(ParamError::new(
            "splits",
            format!("name at least one split ({})", SPLITS.join(", ")),
        ));
    }
    if let Some(bad) = splits.iter().find(|s| !SPLITS.contains(&s.as_str())) {
        return Err(ParamError::new(
            "splits",
            format!("unknown split {bad:?} (splits: {})", SPLITS.join(", ")),
        ));
    }
    Ok(())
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
        let slots = column::<arrow::array::Int32Array>(&b, "slot")?;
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

/// Parameters of `generate`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GenerateParams {
    /// The hand and its point sets (must be the hand the model was trained on).
    #[serde(flatten)]
    pub hand: HandParams,
    /// Placements of these splits.
    pub splits: Vec<String>,
    /// Only these combinations (object names joined by '+'), when given.
    pub combos: Option<Vec<String>>,
    /// At most this many placements per combination (in placement order), when given.
    pub max_per_combo: Option<usize>,
    /// Grasps sampled per placement.
    pub per_placement: usize,
    /// The sampler.
    #[serde(flatten)]
    pub sample: SampleOptions,
    /// Refine each grasp after IK (Eq. 3); false is Table IIa's "w/o refinement".
    pub refine: bool,
    /// The refinement's settings (a table, the `refine` stage's parameters; its defaults,
    /// the paper's tau 2 -> 1 mm over 30 iterations, when left out). The paper's schedule
    /// assumes a generator within 1 mm of a grasp; one a few millimetres off needs a wider
    /// start (see `pipelines/generator.toml`).
    pub refinement: crate::refine::RefineOptions,
    /// The `source` column.
    pub source: String,
}

impl Default for GenerateParams {
    fn default() -> Self {
        GenerateParams {
            hand: HandParams::default(),
            splits: vec!["test_placement".into()],
            combos: None,
            max_per_combo: None,
            per_placement: 16,
            sample: SampleOptions::default(),
            refine: true,
            refinement: crate::refine::RefineOptions::default(),
            source: "generated".into(),
        }
    }
}

/// Stage kind `generate`.
pub struct GenerateStage;

impl Stage for GenerateStage {
    type Params = GenerateParams;
    const KIND: &'static str = "generate";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "grasps sampled from a trained generator per placement: denoise, IK, refine (Eq. 3)";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("model", "generator_model"),
            InputSlot::required("placements", "placements"),
            InputSlot::required("objects", "objects"),
            InputSlot::required("object_points", "object_points"),
        ]
    }

    fn outputs(&self, _: &GenerateParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("generated", "generated_grasps")]
    }

    fn check(&self, p: &GenerateParams) -> Result<(), ParamError> {
        p.hand.check()?;
        check_splits(&p.splits)?;
        if p.max_per_combo == Some(0) {
            return Err(ParamError::new(
                "max_per_combo",
                "must be at least 1 (leave it out for every placement)",
            ));
        }
        ParamError::check_count("per_placement", p.per_placement, 1, 1_000_000)?;
        ParamError::check_count("sampling_steps", p.sample.sampling_steps, 1, 10_000)?;
        ParamError::check_closed("eta", p.sample.eta, 0.0, 1.0)?;
        ParamError::check_count("sample_batch", p.sample.sample_batch, 1, 65_536)?;
        crate::refine::check_refine_options(&p.refinement, "refinement.")?;
        if p.source.trim().is_empty() {
            return Err(ParamError::new("source", "must not be empty"));
        }
        Ok(())
    }

    fn external_files(&self, p: &GenerateParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand.hand)
    }

    fn run_shard(&self, p: &GenerateParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let model_input = ctx.input("model")?;
        let model_table = model_input.table.clone();
        let (cfg, _, tensors) = read_model_table(&model_input.read_all()?, &model_table)?;
        let hand = crate::scene::HandSetup::shared(
            &p.hand.hand,
            p.hand.pen_points,
            p.hand.contacts_per_link,
        )?;
        let hash = hand.model.content_hash();
        if cfg.hand != hand.model.name || cfg.hand_hash != hash {
            return Err(StageError::area(GeneratorError::OtherHand {
                table: model_table,
                model_hand: cfg.hand.clone(),
                model_hash: cfg.hand_hash.clone(),
                hand: hand.model.name.clone(),
                hash: hash.clone(),
            }));
        }
        let norm_dim = match cfg.norm.output {
            Output::Keypoints => 3 * hand.keypoints.len(),
            Output::Joints => 9 + hand.model.dofs.len(),
        };
        if cfg.norm.dim() != norm_dim {
            return Err(StageError::area(GeneratorError::ModelTable {
                table: model_table,
                message: format!(
                    "the model generates {} values per grasp, the hand needs {norm_dim}",
                    cfg.norm.dim()
                ),
            }));
        }
        let generator = Generator::load(cfg, &tensors).map_err(|e| {
            StageError::area(GeneratorError::ModelTable {
                table: model_table.clone(),
                message: e.to_string(),
            })
        })?;
        let placements = load_placements(ctx, "placements")?;
        let objects: BTreeMap<u64, crate::object::StoredObject> =
            crate::object::load_object_defs(ctx, "objects")?
                .into_iter()
                .collect();
        let clouds = object_clouds(ctx, generator.cfg.points_per_object)?;
        let chosen = choose_placements(&placements, p);
        let range = ctx.shard.split(chosen.len() as u64);
        let stage_id = ctx.stage_id.to_string();
        let per_slot = crate::energy::DEFAULT_CONTACTS_PER_OBJECT;
        let rescore = crate::energy::EnergyOptions::default();
        let solver = crate::ik::Solver::new(&hand.model, &hand.keypoints, Default::default());
        let refine_opts = p.refinement;
        let done_total = range.end - range.start;
        for (done, &pid) in chosen[range.start as usize..range.end as usize]
            .iter()
            .enumerate()
        {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let pl = &placements[&pid];
            let posed = posed_clouds(pl, &clouds)?;
            let cond = condition(&posed, &generator.cfg.norm, &generator.cfg.net.grouping());
            let seed = ctx.item_seed(pid);
            let samples = generator.sample(&cond, p.per_placement, seed, &p.sample);
            let scene =
                crate::scene::placement_scene(pid, &pl.bodies, &objects, p.hand.object_points)?;
            // Hand states: IK on generated keypoints, or the generated state itself.
            let (states, ik): (Vec<Vec<f64>>, Vec<(f32, f32)>) = match generator.cfg.norm.output {
                Output::Keypoints => {
                    let targets: Vec<Vec<f64>> = samples
                        .iter()
                        .map(|s| s.iter().map(|v| f64::from(*v)).collect())
                        .collect();
                    solver
                        .solve_batch(&targets)
                        .into_iter()
                        .map(|s| {
                            (
                                s.state,
                                ((s.mean_error_m * 1e3) as f32, (s.max_error_m * 1e3) as f32),
                            )
                        })
                        .unzip()
                }
                Output::Joints => samples
                    .iter()
                    .map(|s| (joint_state(&hand.model, s), (0.0, 0.0)))
                    .unzip(),
            };
            let k = scene.bodies.len();
            let unset = vec![-1i32; per_slot * MAX_OBJECTS];
            let rows: Vec<crate::refine::Derived> = states
                .into_par_iter()
                .with_max_len(1)
                .map(|s| {
                    let state = if p.refine {
                        crate::refine::refine(&hand, &scene, &s, &refine_opts).state
                    } else {
                        s
                    };
                    let (terms, keypoints, contacts) = crate::refine::score(
                        &hand,
                        &scene,
                        &state,
                        &unset,
                        per_slot,
                        hand.contacts.len(),
                        k,
                        rescore,
                    );
                    crate::refine::Derived {
                        state,
                        keypoints,
                        terms,
                        contacts,
                        n_objects: k,
                    }
                })
                .collect();
            let n = rows.len();
            let mut out =
                crate::refine::state_columns(&hand, &rows, per_slot, p.sample.sampling_steps);
            let ids: Vec<u64> = (0..n)
                .map(|i| content_id("grasp", &format!("{stage_id}/{pid}/{i}")))
                .collect();
            out.insert("grasp_id", Arc::new(UInt64Array::from(ids)));
            out.insert("placement_id", Arc::new(UInt64Array::from(vec![pid; n])));
            out.insert(
                "combo_id",
                Arc::new(StringArray::from(vec![pl.combo.as_str(); n])),
            );
            out.insert(
                "n_objects",
                Arc::new(arrow::array::Int32Array::from(vec![k as i32; n])),
            );
            out.insert(
                "split",
                Arc::new(StringArray::from(vec![pl.split.as_str(); n])),
            );
            out.insert(
                "proposal",
                Arc::new(arrow::array::Int32Array::from(
                    (0..n as i32).collect::<Vec<_>>(),
                )),
            );
            out.insert(
                "hand",
                Arc::new(StringArray::from(vec![hand.model.name.as_str(); n])),
            );
            out.insert(
                "hand_hash",
                Arc::new(StringArray::from(vec![hash.as_str(); n])),
            );
            out.insert("seed", Arc::new(UInt64Array::from(vec![seed; n])));
            out.insert(
                "source",
                Arc::new(StringArray::from(vec![p.source.as_str(); n])),
            );
            out.insert(
                "ik_mean_mm",
                Arc::new(Float32Array::from(
                    ik.iter().map(|e| e.0).collect::<Vec<_>>(),
                )),
            );
            out.insert(
                "ik_max_mm",
                Arc::new(Float32Array::from(
                    ik.iter().map(|e| e.1).collect::<Vec<_>>(),
                )),
            );
            out.insert("refined", Arc::new(BooleanArray::from(vec![p.refine; n])));
            let n_dof = hand.model.dofs.len();
            let lens = [
                ("q", n_dof.max(1)),
                ("keypoints", (3 * hand.keypoints.len()).max(1)),
                ("contacts", per_slot * MAX_OBJECTS),
            ];
            let schema = SchemaSet::shipped_arrow("generated_grasps", &lens);
            let columns = schema
                .fields()
                .iter()
                .map(|f| {
                    out.remove(f.name().as_str())
                        .ok_or_else(|| StageError::column("generated", f.name(), "a value"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let batch =
                RecordBatch::try_new(schema, columns).map_err(StageError::batch("generated"))?;
            {
                let w = ctx.writer("generated")?;
                for (name, len) in lens {
                    w.set_vector_len(name, len);
                }
            }
            ctx.write("generated", &batch)?;
            ctx.progress(done as u64 + 1, done_total, format!("placement {pid}"));
        }
        Ok(())
    }
}

/// The placements `generate` samples for, in id order.
fn choose_placements(placements: &HashMap<u64, PlacementRow>, p: &GenerateParams) -> Vec<u64> {
    let mut ids: Vec<&PlacementRow> = placements
        .values()
        .filter(|pl| p.splits.contains(&pl.split))
        .filter(|pl| p.combos.as_ref().is_none_or(|c| c.contains(&pl.combo)))
        .collect();
    ids.sort_by_key(|pl| (pl.combo.clone(), pl.index, pl.id));
    let mut per: HashMap<&str, usize> = HashMap::new();
    let mut out: Vec<u64> = ids
        .into_iter()
        .filter(|pl| {
            let c = per.entry(pl.combo.as_str()).or_default();
            *c += 1;
            p.max_per_combo.is_none_or(|m| *c <= m)
        })
        .map(|pl| pl.id)
        .collect();
    out.sort_unstable();
    out
}

/// A generated hand state: the rotation's two columns as generated (the kinematics
/// orthonormalises them), joints clamped to their limits.
fn joint_state(model: &crate::hand::HandModel, v: &[f32]) -> Vec<f64> {
    let mut s: Vec<f64> = v.iter().map(|x| f64::from(*x)).collect();
    for (j, d) in model.dofs.iter().enumerate() {
        s[9 + j] = s[9 + j].clamp(d.lower, d.upper);
    }
    s
}
