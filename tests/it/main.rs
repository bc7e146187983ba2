//! Integration tests: one binary, one module per area.
#![allow(clippy::needless_range_loop)]

mod common;
#[macro_use]
mod provision;

mod assemble;
mod bad_input;
mod bins;
mod cli;
mod cluster;
mod counts;
mod crash;
mod decide;
mod energy;
mod external;
mod faults;
mod generate;
mod hand;
mod ik;
mod incremental;
mod layers;
mod meshes;
mod metrics;
mod mutate;
mod objects;
mod paper;
mod policy;
mod readers;
mod readme;
mod refine;
mod rl;
mod sim;
mod store;
mod student;
mod synth;
mod target;
mod viz;

/// The library's per-thread allocation counter, so that tests can check allocation-free loops.
#[global_allocator]
static ALLOC: multigrasp::bench::alloc::CountingAlloc = multigrasp::bench::alloc::CountingAlloc;
