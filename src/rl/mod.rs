//! Reinforcement learning for the lifting policy (the paper's Sec. III-A): environments
//! stepped in parallel ([`env`]) and a PPO trainer in burn ([`ppo`]). The MuJoCo lifting
//! environment ([`lift`]) and the `train_policy` stage build on these; the toy task
//! [`env::PointReach`] checks that the trainer learns. The environment's settings and its
//! observation and action layout ([`layout`]) are shared by the environment and the trained
//! policy ([`policy`]).

pub mod curriculum;
pub mod decide;
pub mod env;
pub mod layout;
pub mod lift;
pub mod policy;
pub mod ppo;
mod stages;
pub mod student;

pub use curriculum::{Curriculum, TaskDraw};
pub use decide::{DecideConfig, DecisionLift, DecisionModel, FitOptions};
pub use env::{Env, Envs, Episodes, Outcome, PointReach};
pub use layout::{LAYOUT, LiftConfig};
pub use lift::{LiftEnv, LiftTask, Snapshot, policy_attempt};
pub use policy::{Policy, PolicyConfig, PolicyError};
pub use ppo::{ActorCritic, Iteration, ObsNorm, Ppo, PpoConfig, Restore};
pub use stages::{
    BinsParams, BinsStage, DistillParams, DistillStage, TrainDecisionParams, TrainDecisionStage,
    TrainPolicyError, TrainPolicyParams, TrainPolicyStage, load_policy, read_decision, read_policy,
    read_student, register,
};
