//! Learning to generate grasps (the paper's Sec. II-B, II-C).
//!
//! - `assemble`: which synthesized grasps make the training set (near-duplicates removed,
//!   combinations balanced) and the keypoint normalisation statistics;
//! - `cloud`: farthest-point sampling and ball query (PointNet++'s index work);
//! - `data`: normalisation, object conditions, training batches;
//! - `ddpm`: the diffusion schedule and the reverse step;
//! - `model`: the denoising network in burn (`flex` CPU backend);
//! - `train`: training and sampling;
//! - `stages`: stage kinds `assemble`, `train_generator`, `generate` (a file each).

mod assemble;
mod cloud;
mod data;
mod ddpm;
mod model;
mod stages;
mod train;

pub use assemble::{Candidate, KeypointStats, keypoint_stats, select};
pub use cloud::{Grouping, GroupingSpec, ball_query, farthest_points, group};
pub use data::{
    Condition, Example, GroupingMetres, Normalisation, Output, Sampler, Shaping, condition,
    scene_clouds,
};
pub use ddpm::Schedule;
pub use model::{
    Denoiser, LoadError, NetConfig, load_parameters, load_parameters_with_ids, parameter_ids,
    parameters,
};
pub use stages::{
    AssembleError, AssembleParams, AssembleStage, GenerateParams, GenerateStage, GeneratorError,
    TrainGeneratorParams, TrainGeneratorStage, read_model_table, register,
};
pub use train::{
    Diffusion, Generator, ModelConfig, Noise, Prediction, SampleOptions, StepReport, TrainError,
    TrainOptions, TrainSet, Trainer, object_inputs,
};
