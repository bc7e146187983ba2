//! Multi-object grasp synthesis: the augmented DFC energy of the paper's Eq. (1) and its
//! optimisation by annealed Langevin steps with Metropolis acceptance, batched over
//! proposals on rayon (the Grasp'Em generator).
//!
//! - `setup`: the hand's point sets and the posed objects of a placement;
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
mod setup;
mod stages;

pub use energy::{EnergyOptions, Evaluator, MAX_OBJECTS, Terms, Weights};
pub use filter::{Measures, Thresholds};
pub use force_closure::force_closure_error;
pub use init::{InitOptions, initial_proposal};
pub use mala::{Proposal, Schedule, optimize};
pub use setup::{HandSetup, PlacedBody, Scene};
pub use stages::{
    FilterStage, SynthParams, SynthesizeStage, decode_grasp_states, placement_scene, synthesize_one,
};

/// Adds this module's stage kinds.
pub fn register(registry: &mut crate::pipeline::Registry) {
    registry.register(SynthesizeStage).register(FilterStage);
}
