//! Synthetic grasp-like tables: stage kinds that exercise the store and the engine without
//! any geometry. `multigrasp bench store` measures with them, the engine's tests run
//! them (sharded, killed, resumed), and a new installation can smoke-test itself with
//! `pipelines/smoke.toml`.
//!
//! - `synthetic_grasps`: N rows shaped like a grasps table (ids, a 31-number hand state,
//!   93 keypoint coordinates, ten scalar columns), pseudo-random but deterministic per
//!   (pipeline seed, stage id, row).
//! - `table_summary`: row count, accepted count and mean energy per split of such a table.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    ArrayRef, BooleanArray, Float32Array, Float64Array, Int32Array, StringArray, UInt64Array,
};
use serde::{Deserialize, Serialize};

use crate::math::Rng;
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, column,
};
use crate::store::{SchemaSet, vector_column};

/// Adds this module's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(SyntheticGrasps).register(TableSummary);
}

/// Rows per record batch written.
const BATCH_ROWS: u64 = 16 * 1024;

/// Hand state length: position 3, 6-D rotation 6, 22 joints.
pub const STATE_LEN: usize = 31;
/// Keypoint coordinates: 31 keypoints x 3.
pub const KEYPOINTS_LEN: usize = 93;

use crate::object::SPLITS;
/// Objects per placement, drawn uniformly from this list (mostly pairs, as in Grasp'Em).
const N_OBJECTS: [i32; 8] = [1, 2, 2, 2, 2, 3, 4, 5];

/// Stage kind `synthetic_grasps`.
pub struct SyntheticGrasps;

/// Parameters of `synthetic_grasps`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticGraspsParams {
    /// Rows over all shards.
    pub rows: u64,
    /// Grasps per placement (placement ids are row / this).
    pub per_placement: u64,
    /// Energy below which a row is marked accepted.
    pub accept_below: f32,
    /// A pause per shard, in milliseconds: makes a stage slow enough to interrupt in tests.
    pub delay_ms: u64,
}

impl Default for SyntheticGraspsParams {
    fn default() -> Self {
        SyntheticGraspsParams {
            rows: 1000,
            per_placement: 64,
            accept_below: 0.5,
            delay_ms: 0,
        }
    }
}

impl Stage for SyntheticGrasps {
    type Params = SyntheticGraspsParams;
    const KIND: &'static str = "synthetic_grasps";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "grasp-like rows with pseudo-random values (benchmarks, smoke tests)";

    fn inputs(&self) -> Vec<InputSlot> {
        Vec::new()
    }

    fn outputs(&self, _params: &Self::Params) -> Vec<OutputDecl> {
        vec![OutputDecl::new("grasps", "synthetic_grasps")]
    }

    fn check(&self, p: &Self::Params) -> Result<(), ParamError> {
        if p.per_placement == 0 {
            return Err(ParamError::new("per_placement", "must be at least 1"));
        }
        if !p.accept_below.is_finite() {
            return Err(ParamError::new("accept_below", "must be a finite number"));
        }
        if p.delay_ms > 600_000 {
            return Err(ParamError::new(
                "delay_ms",
                format!("must be at most 600000 (10 minutes), got {}", p.delay_ms),
            ));
        }
        Ok(())
    }

    fn run_shard(&self, p: &Self::Params, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        if p.delay_ms > 0 {
            std::thread::sleep(std::time::Duration::from_millis(p.delay_ms));
        }
        let range = ctx.shard.split(p.rows);
        let mut start = range.start;
        while start < range.end {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let end = (start + BATCH_ROWS).min(range.end);
            let batch = synthetic_batch(ctx, p, start..end)?;
            ctx.write("grasps", &batch)?;
            start = end;
        }
        Ok(())
    }
}

/// Rows `rows` of a synthetic grasps table.
fn synthetic_batch(
    ctx: &ShardContext<'_>,
    p: &SyntheticGraspsParams,
    rows: std::ops::Range<u64>,
) -> Result<RecordBatch, StageError> {
    let n = (rows.end - rows.start) as usize;
    let mut grasp_id = Vec::with_capacity(n);
    let mut placement_id = Vec::with_capacity(n);
    let mut split = Vec::with_capacity(n);
    let mut n_objects = Vec::with_capacity(n);
    let mut accepted = Vec::with_capacity(n);
    let mut terms: [Vec<f32>; 7] = std::array::from_fn(|_| Vec::with_capacity(n));
    let mut state = Vec::with_capacity(n * STATE_LEN);
    let mut keypoints = Vec::with_capacity(n * KEYPOINTS_LEN);
    for row in rows {
        let seed = ctx.item_seed(row);
        let mut rng = Rng::new(seed);
        let placement = row / p.per_placement;
        let mut prng = Rng::new(ctx.item_seed(u64::MAX - placement));
        grasp_id.push(seed);
        placement_id.push(placement);
        let s = prng.below(10);
        split.push(
            SPLITS[match s {
                0..=6 => 0,
                7 => 1,
                8 => 2,
                _ => 3,
            }],
        );
        n_objects.push(N_OBJECTS[prng.below(N_OBJECTS.len() as u64) as usize]);
        let e_fc = (rng.uniform_f32() * rng.uniform_f32()) * 1.5;
        let e_dis = rng.uniform_f32() * 0.01;
        let e_pen = rng.uniform_f32() * rng.uniform_f32() * 0.008;
        let e_spen = rng.uniform_f32() * 0.002;
        let e_joints = rng.uniform_f32() * rng.uniform_f32() * 0.2;
        let energy = e_fc + 10.0 * e_dis + 100.0 * e_pen + 10.0 * e_spen + e_joints;
        accepted.push(energy < p.accept_below);
        for (t, v) in
            terms
                .iter_mut()
                .zip([energy, e_fc, e_dis, e_pen, e_spen, e_joints, e_pen * 1000.0])
        {
            t.push(v);
        }
        let base = state.len();
        for _ in 0..STATE_LEN {
            state.push(rng.uniform_f32() * 0.2 - 0.1);
        }
        let (px, py, pz) = (state[base], state[base + 1], state[base + 2] + 0.15);
        for _ in 0..KEYPOINTS_LEN / 3 {
            keypoints.push(px + rng.uniform_f32() * 0.1 - 0.05);
            keypoints.push(py + rng.uniform_f32() * 0.1 - 0.05);
            keypoints.push(pz + rng.uniform_f32() * 0.1 - 0.05);
        }
    }
    let [energy, e_fc, e_dis, e_pen, e_spen, e_joints, pen_mm] = terms;
    let f32col = |v: Vec<f32>| Arc::new(Float32Array::from(v)) as ArrayRef;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(grasp_id)),
        Arc::new(UInt64Array::from(placement_id)),
        Arc::new(StringArray::from(split)),
        Arc::new(Int32Array::from(n_objects)),
        Arc::new(BooleanArray::from(accepted)),
        f32col(energy),
        f32col(e_fc),
        f32col(e_dis),
        f32col(e_pen),
        f32col(e_spen),
        f32col(e_joints),
        f32col(pen_mm),
        Arc::new(vector_column(state, STATE_LEN)),
        Arc::new(vector_column(keypoints, KEYPOINTS_LEN)),
    ];
    RecordBatch::try_new(SchemaSet::shipped_arrow("synthetic_grasps", &[]), columns)
        .map_err(StageError::batch("synthetic_grasps"))
}

/// Stage kind `table_summary`.
pub struct TableSummary;

/// Parameters of `table_summary`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TableSummaryParams {
    /// Only rows with energy below this count (`None`: all rows).
    pub max_energy: Option<f64>,
}

impl Stage for TableSummary {
    type Params = TableSummaryParams;
    const KIND: &'static str = "table_summary";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "rows, accepted rows and mean energy per split of a grasp-like table";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![InputSlot {
            name: "rows",
            schema: Some("synthetic_grasps"),
            required: true,
        }]
    }

    fn outputs(&self, _params: &Self::Params) -> Vec<OutputDecl> {
        vec![OutputDecl::new("summary", "table_summary")]
    }

    fn check(&self, p: &Self::Params) -> Result<(), ParamError> {
        match p.max_energy {
            Some(e) if e.is_nan() => {
                Err(ParamError::new("max_energy", "must be a number, got NaN"))
            }
            _ => Ok(()),
        }
    }

    fn run_shard(&self, p: &Self::Params, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let input = ctx.input("rows")?;
        let range = ctx.shard.split(input.rows);
        let batches = input.read_rows(range)?;
        // split -> (rows, accepted, energy sum)
        let mut acc: BTreeMap<String, (u64, u64, f64)> = BTreeMap::new();
        for b in &batches {
            let split = column::<StringArray>(b, "split")?.clone();
            let accepted = column::<BooleanArray>(b, "accepted")?.clone();
            let energy = column::<Float32Array>(b, "energy")?.clone();
            for i in 0..b.num_rows() {
                let e = f64::from(energy.value(i));
                if p.max_energy.is_some_and(|m| e >= m) {
                    continue;
                }
                let a = acc.entry(split.value(i).to_string()).or_default();
                a.0 += 1;
                a.1 += u64::from(accepted.value(i));
                a.2 += e;
            }
        }
        let batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("table_summary", &[]),
            vec![
                Arc::new(StringArray::from(acc.keys().cloned().collect::<Vec<_>>())),
                Arc::new(UInt64Array::from(
                    acc.values().map(|a| a.0).collect::<Vec<_>>(),
                )),
                Arc::new(UInt64Array::from(
                    acc.values().map(|a| a.1).collect::<Vec<_>>(),
                )),
                Arc::new(Float64Array::from(
                    acc.values()
                        .map(|a| a.2 / a.0.max(1) as f64)
                        .collect::<Vec<_>>(),
                )),
            ],
        )
        .map_err(StageError::batch("summary"))?;
        ctx.write("summary", &batch)
    }
}
