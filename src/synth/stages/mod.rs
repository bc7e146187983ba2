//! The synthesis stage kinds, one file each, with what they share:
//!
//! - `synthesize`: proposals optimised per placement, written to a `grasps` table (and the
//!   `synthesis_log`); `target`: how many, when it aims at accepted grasps per combination;
//! - `params`: its parameters, defaults and checks;
//! - `filter`: the acceptance verdict of a grasps table.
//!
//! Together they are the area's adapter: the only files of `synth` that reach the engine
//! and the store.

mod filter;
mod params;
mod synthesize;
mod target;

pub use filter::FilterStage;
pub use params::SynthParams;
pub use synthesize::{SynthesizeStage, synthesize_one};

use crate::pipeline::Registry;

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(SynthesizeStage).register(FilterStage);
}
