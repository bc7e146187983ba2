//! Small numeric building blocks shared by every layer: deterministic random numbers.
//!
//! Files: `rng` (SplitMix64 streams with uniform and normal draws).

mod rng;

pub use rng::{Rng, splitmix64};
