//! The generator's stage kinds, one file each:
//!
//! - `assemble`: the training set from a (filtered) grasps table, its placements and object
//!   points, and optionally the grasps' metrics;
//! - `train_generator`: the diffusion model trained on a trainset, written as a
//!   `generator_model` table (its checkpoint) and a `training_log`; resumable;
//! - `generate`: grasps sampled from a model table per placement, through IK and
//!   (optionally) refinement, as a grasps-shaped `generated_grasps` table;
//!
//! and `common`, what they share (the splits, the errors, object clouds, the model table).
//! Together they are the area's adapter: the only files of `generate` that reach the
//! engine and the store.

mod assemble;
mod common;
mod generate;
mod train_generator;

pub use assemble::{AssembleParams, AssembleStage};
pub use common::{AssembleError, GeneratorError, read_model_table};
pub use generate::{GenerateParams, GenerateStage};
pub use train_generator::{TrainGeneratorParams, TrainGeneratorStage};

use crate::pipeline::Registry;

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry
        .register(AssembleStage)
        .register(TrainGeneratorStage)
        .register(GenerateStage);
}
