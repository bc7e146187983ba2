//! Multi-object grasp synthesis: the augmented DFC energy of the paper's Eq. (1) (in
//! [`crate::energy`]) optimised by annealed Langevin steps with Metropolis acceptance,
//! batched over proposals on rayon (the Grasp'Em generator).
//!
//! - `init`: initial proposals around a placement;
//! - `mala`: the optimiser (schedules, gradient normalisation, contact switching, refinement);
//! - `filter`: the acceptance thresholds;
//! - `stages`: stage kinds `synthesize` and `filter`.

mod filter;
mod init;
mod mala;
mod stages;

pub use filter::{Criterion, Measures, Thresholds};
pub use init::{InitOptions, initial_proposal};
pub use mala::{Proposal, Schedule, optimize};
pub use stages::{FilterStage, SynthParams, SynthesizeStage, register, synthesize_one};
