//! Physics rollouts in MuJoCo (3.17, through mujoco-rs): scenes built from the hand model and
//! the placed objects, reaching with a small trajectory optimisation, a controller that
//! squeezes and lifts, and the rollout protocol with its success criterion.
//!
//! - `mjcf`: the MJCF scene (hand, actuated base, objects, table);
//! - `world`: a compiled scene and the indices rollouts need;
//! - `plan`: reaching path and squeeze targets from a pre-grasp;
//! - `rollout`: the [`Controller`] trait, the scripted baseline, one simulated rollout;
//! - `stages`: stage kind `rollout`.

mod mjcf;
mod plan;
mod rollout;
mod stages;
mod world;

pub use mjcf::{SimOptions, collision_geometry, joint_name, scene_xml};
pub use plan::{Plan, PlanOptions, plan, to_execution};
pub use rollout::{
    Action, Controller, Ended, Observation, Outcome, Protocol, Run, Sample, Scripted, Start,
    divergence, judge, read_view, simulate, write_targets,
};
pub use stages::{
    AttemptRow, LiftPolicy, PolicyLoader, RolloutError, RolloutInputs, RolloutParams, RolloutStage,
    attempt_seed, check_bins, check_combos, check_sample, perturbed, register, rollout_grasp,
    rollout_inputs, rollout_inputs_of, rollout_setup, sampled,
};
pub use world::{SimError, World};
