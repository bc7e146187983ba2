//! The declarative pipeline engine: pipeline file (TOML) -> spec -> plan -> execution.
//!
//! - `spec`: parse a pipeline file and check its structure (ids, inputs, shards, cycles);
//! - `stage`: the [`Stage`] trait, the [`Registry`] of kinds, and the [`ShardContext`] a
//!   running shard sees;
//! - `plan`: resolve kinds and parameters, connect tables, compute stage keys and say which
//!   stages are fresh, stale (and why) or missing;
//! - `exec`: run what is stale, shards on rayon, resumable, one snapshot per stage; also
//!   `run-shard` (one shard per process, for clusters) and `commit`;
//! - `shards`: the markers `run-shard` leaves (running with a heartbeat, failed), read as
//!   each shard's state;
//! - `executor`: worker processes and Slurm job arrays over `run-shard` / `commit`;
//! - `events`: the event type, the NDJSON log and the progress lines.

mod events;
mod exec;
pub mod executor;
mod plan;
pub mod shards;
mod spec;
mod stage;
mod tensors;

pub use events::{Collect, Event, EventLog, Fanout, Observer, Progress};
pub use exec::{
    RunError, RunOptions, RunSummary, StageShards, commit, fragment_path, run, run_shard,
    shard_states,
};
pub use plan::{
    KeyError, Pipeline, PlannedStage, ResolvedInput, ResolvedOutput, StageKey, StageState,
    StageStatus, shard_key,
};
pub use spec::{InputSpec, PipelineSpec, Sharding, SpecError, StageSpec};
pub use stage::{
    DynStage, InputSlot, InputTable, OutputDecl, ParamError, ParamsError, Prepared, PreviousOutput,
    Registry, ShardContext, ShardInfo, Stage, StageError, column, f32_vectors,
};
pub use tensors::{TENSOR_CHUNK, TensorMap, read_tensor_table, tensor_batch};

use std::path::Path;

/// Loads a pipeline file and resolves it against a registry and the shipped schemas;
/// `dataset` overrides the file's dataset directory.
pub fn load(
    file: &Path,
    registry: &Registry,
    dataset: Option<&Path>,
) -> Result<Pipeline, SpecError> {
    let mut spec = PipelineSpec::load(file)?;
    if let Some(d) = dataset {
        spec.dataset = d.to_path_buf();
    }
    Pipeline::resolve(spec, registry, crate::store::SchemaSet::builtin())
}
