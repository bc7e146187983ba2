//! Seeds and content-derived ids: 64-bit words that depend only on names and numbers, so
//! that random streams and row ids are the same whatever the thread count, shard or run.
//!
//! A stage's seed is BLAKE3 of (pipeline seed, stage id); item `i` of a stage draws from
//! `mix_seed(stage seed, i)`; row ids are BLAKE3 of a tag and a text naming the row.

use super::rng::splitmix64;

/// A 64-bit seed from (pipeline seed, stage id, index), stable across versions.
pub fn derive_seed(pipeline_seed: u64, stage_id: &str, index: u64) -> u64 {
    mix_seed(stage_seed(pipeline_seed, stage_id), index)
}

/// The seed of a stage: BLAKE3 of (pipeline seed, stage id).
pub fn stage_seed(pipeline_seed: u64, stage_id: &str) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(b"multigrasp-seed-v1");
    h.update(&pipeline_seed.to_le_bytes());
    h.update(stage_id.as_bytes());
    let bytes = h.finalize();
    u64::from_le_bytes(bytes.as_bytes()[..8].try_into().expect("8 bytes"))
}

/// Item `index` of a stream seeded `seed` (SplitMix64's finaliser: cheap, well mixed).
pub fn mix_seed(seed: u64, index: u64) -> u64 {
    splitmix64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// A stable 64-bit id: BLAKE3 of `tag`, a zero byte and `text`.
pub fn content_id(tag: &str, text: &str) -> u64 {
    let mut h = blake3::Hasher::new();
    h.update(tag.as_bytes());
    h.update(&[0]);
    h.update(text.as_bytes());
    u64::from_le_bytes(h.finalize().as_bytes()[..8].try_into().expect("8 bytes"))
}
