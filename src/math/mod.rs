//! Small numeric building blocks shared by every layer: deterministic random numbers, seeds,
//! content-derived ids and convex hulls.
//!
//! Files: `rng` (SplitMix64 streams with uniform and normal draws), `seed` (stage seeds,
//! item seeds and content ids, all functions of names and numbers only), `hull` (convex
//! hulls: D-dimensional for the 6-D wrench space of Q1, 3-D and 2-D for resting faces).

mod hull;
mod rng;
mod seed;

pub use hull::{
    Hull, HullFailure, HullMesh, TriangleHull, convex_hull, convex_hull_3d, convex_hull_unjoggled,
    inscribed_radius, planar_hull, triangulated_hull, try_inscribed_radius,
};
pub use rng::{Rng, splitmix64};
pub use seed::{content_id, derive_seed, mix_seed, stage_seed};
