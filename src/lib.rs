//! multigrasp: synthesize, store, learn, generate and physically evaluate grasps in which
//! one dexterous hand holds several objects at once, after the MultiGrasp paper.
//!
//! The crate is a dataflow pipeline over an on-disk Parquet dataset with lineage:
//!
//! - [`cli`]: the `multigrasp` command line; [`bench`]: the benchmarks of `multigrasp bench`;
//! - [`stages`]: the registry of every shipped stage kind, assembled from the areas;
//! - areas, each with one `stages` adapter to the engine and the store (`stages.rs`, or
//!   `stages/` with a file per stage kind):
//!   [`synth`] (multi-object grasp synthesis: annealed Langevin over the augmented DFC energy),
//!   [`metrics`] (Q1 through an exact 6-D hull, penetration, diversity),
//!   [`sim`] (physics rollouts in MuJoCo: reach, squeeze, lift, success),
//!   [`refine`] (grasp refinement, Eq. 3, and the perturbations it is tested on),
//!   [`generate`] (the generator: training set, diffusion model, training, sampling),
//!   [`rl`] (environments and PPO for the lifting policy),
//!   [`synthetic`] (grasp-like tables for benchmarks and smoke tests);
//! - [`energy`]: the energy of a posed hand in a scene (Eq. 1's terms and gradients, the
//!   contact pull of Eq. 3), shared by synthesis, refinement, reaching and generation;
//! - [`scene`]: the posed world of one placement (prepared hand, placed objects);
//! - [`hand`]: URDF hands, batched forward kinematics with analytic gradients, surface points;
//!   [`ik`]: keypoint inverse kinematics (Levenberg-Marquardt on the keypoint Jacobian);
//! - [`object`]: objects with signed distances, resting poses and tabletop placements;
//! - [`pipeline`]: the engine: pipeline files, the stage trait, stage keys, freshness and
//!   execution (it knows no stage kind);
//! - [`store`]: the dataset directory, Parquet tables checked against `schemas/`,
//!   snapshots, the writer lock, crash recovery, verification and SQL queries;
//! - [`viz`]: pictures (rasterised grasps, contact sheets, rollout strips, glTF, plots);
//! - [`math`], [`text`]: shared building blocks (random streams, seeds, ids; line numbers).
//!
//! Modules depend downward only: `cli -> stages -> areas -> energy -> scene -> hand, object
//! -> math`, and `areas' stages -> pipeline -> store`; geometry and kinematics know no
//! tables, and no file or module imports one that imports it back.
#![warn(missing_docs)]
// Numeric kernels index several arrays by one loop variable; iterator chains read worse there.
#![allow(clippy::needless_range_loop)]

pub mod bench;
pub mod cli;
pub mod energy;
pub mod generate;
pub mod hand;
pub mod ik;
pub mod math;
pub mod metrics;
pub mod nn;
pub mod object;
pub mod pipeline;
pub mod refine;
pub mod rl;
pub mod scene;
pub mod sim;
pub mod stages;
pub mod store;
pub mod synth;
pub mod synthetic;
pub mod text;
pub mod viz;
