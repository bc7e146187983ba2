//! Multi-object grasp synthesis: the augmented DFC energy of the paper's Eq. (1) and its
//! optimisation by annealed Langevin steps with Metropolis acceptance, batched over
//! proposals on rayon (the Grasp'Em generator).
//!
//! - `force_closure`: the DFC force-closure error and its gradients;
//! - `energy`: every term of Eq. (1) with its analytic gradient, reported separately;
//! - `init`: initial proposals around a placement;
//! - `mala`: the optimiser (schedules, gradient normalisation, contact switching, refinement);
//! - `filter`: the acceptance thresholds;
//! - `stages`: stage kinds `synthesize` and `filter`.

mod energy;
mod filter;
mod force_closure;
mod init;
mod mala;
mod stages;

pub use energy::{ContactPull, EnergyOptions, Evaluator, Terms, Weights};
pub use filter::{Criterion, Measures, Thresholds};
pub use force_closure::force_closure_error;
pub use init::{InitOptions, initial_proposal};
pub use mala::{Proposal, Schedule, optimize, select_contacts};
pub use stages::{
    FilterStage, SynthParams, SynthesizeStage, register, synthesize_one, term_columns,
};
