//! Learning to generate grasps (the paper's Sec. II-B): the training set first.
//!
//! - `assemble`: which synthesized grasps make the training set (near-duplicates removed,
//!   combinations balanced) and the keypoint normalisation statistics;
//! - `stages`: stage kind `assemble` (tables `trainset`, `trainset_points`, `keypoint_stats`).

mod assemble;
mod stages;

pub use assemble::{Candidate, KeypointStats, keypoint_stats, select};
pub use stages::{AssembleError, AssembleParams, AssembleStage, register};
