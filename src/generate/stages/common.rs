//! What the generator's stage kinds share: the splits a placement can be in, their errors,
//! the object clouds of an `object_points` table (posed per placement), and the generator
//! model table (`train_generator` writes it, `generate` reads it).

use std::collections::HashMap;

use arrow_array::RecordBatch;
use arrow_array::{StringArray, UInt64Array};
use nalgebra::Vector3;

use crate::generate::train::{ModelConfig, TrainError};
use crate::object::PlacementRow;
use crate::pipeline::{
    ParamError, ShardContext, StageError, TensorMap, column, f32_vectors, read_tensor_table,
    tensor_batch,
};

/// Refuses an empty list of splits and any name that is not a split.
pub(super) fn check_splits(splits: &[String]) -> Result<(), ParamError> {
    crate::object::check_splits("splits", splits, false)
}

/// What `assemble` refuses (and `generate`, which takes its object clouds the same way).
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
pub(super) fn object_clouds(
    ctx: &ShardContext<'_>,
    k: usize,
) -> Result<HashMap<u64, Cloud>, StageError> {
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
pub(super) fn posed_clouds(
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
pub(super) type PosedClouds = Vec<(u64, Vec<[f32; 3]>)>;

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
pub(super) fn model_batch(
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    step: usize,
    config: &str,
) -> Result<RecordBatch, StageError> {
    tensor_batch("generator_model", tensors, step, config)
}
