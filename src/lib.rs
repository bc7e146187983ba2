//! multigrasp: synthesize, store, learn, generate and physically evaluate grasps in which
//! one dexterous hand holds several objects at once, after the MultiGrasp paper.
//!
//! The crate is a dataflow pipeline over an on-disk Parquet dataset with lineage:
//!
//! - [`hand`]: URDF hands, batched forward kinematics with analytic gradients, surface points;
//! - [`metrics`]: grasp metrics (Q1 through an exact 6-D hull, penetration, diversity);
//! - [`object`]: objects with signed distances, resting poses and tabletop placements;
//! - [`sim`]: physics rollouts in MuJoCo (reach, squeeze, lift, success);
//! - [`store`]: the dataset directory, Parquet tables checked against `schemas/`,
//!   snapshots, the writer lock, crash recovery, verification and SQL queries;
//! - [`pipeline`]: pipeline files, stage kinds, stage keys, freshness and execution;
//! - [`synth`]: multi-object grasp synthesis (augmented DFC energy, annealed Langevin);
//! - [`synthetic`]: grasp-like tables for benchmarks and smoke tests;
//! - [`math`]: shared numeric building blocks;
//! - [`bench`]: the benchmarks of `multigrasp bench`;
//! - [`cli`]: the `multigrasp` command line.
//!
//! Modules depend downward only: `cli -> pipeline -> stages -> store, math`.
#![warn(missing_docs)]
// Numeric kernels index several arrays by one loop variable; iterator chains read worse there.
#![allow(clippy::needless_range_loop)]

pub mod bench;
pub mod cli;
pub mod hand;
pub mod math;
pub mod metrics;
pub mod object;
pub mod pipeline;
pub mod sim;
pub mod store;
pub mod synth;
pub mod synthetic;
