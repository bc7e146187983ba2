//! The posed world of one placement: a hand prepared for it (point sets, self-collision
//! pairs, link bounds) and the placement's objects posed on the table with their surface
//! samples. Synthesis, metrics, rollouts and the learned stages all take a [`Scene`] and a
//! [`HandSetup`]; the tables they are built from are read by the `stages` adapter.
//!
//! - `hand`: [`HandSetup`] and the one place a hand reference (`"shadow"` or a URDF path)
//!   becomes a model ([`synthesis_hand`], [`hand_files`]);
//! - `body`: [`PlacedBody`], one object posed in the world;
//! - `contacts`: the point of each link nearest an object ([`nearest_per_link`]);
//! - `stages`: scenes from placement rows and hand states from grasps tables.

pub mod bins;
mod body;
mod contacts;
mod hand;
mod stages;

pub use body::{Buckets, PlacedBody};
pub use contacts::{LinkNearest, NearestPoints, Within, nearest_per_link};
pub use hand::{
    DEFAULT_CONTACTS_PER_LINK, DEFAULT_OBJECT_POINTS, DEFAULT_PEN_POINTS, HandSetup, hand_files,
    synthesis_hand,
};
pub use stages::{
    GraspsError, decode_grasp_states, grasp_scene_inputs, grasp_scenes, placement_scene,
};

use std::sync::Arc;

use nalgebra::Vector3;

use crate::object::{ObjectModel, PlacedObject};

/// The objects of one placement.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The posed objects.
    pub bodies: Vec<PlacedBody>,
}

impl Scene {
    /// The scene of a layout from [`crate::object::place`]: `models` is the object list its
    /// indices refer to; `object_points` surface samples per object.
    pub fn from_placed(
        models: &[Arc<ObjectModel>],
        placed: &[PlacedObject],
        object_points: usize,
    ) -> Scene {
        Scene {
            bodies: placed
                .iter()
                .map(|p| {
                    PlacedBody::new(
                        models[p.object].clone(),
                        p.rotation,
                        p.position,
                        object_points,
                    )
                })
                .collect(),
        }
    }

    /// The mean of the objects' centres of mass (in the world, above the table).
    pub fn mean_centre(&self) -> Vector3<f64> {
        self.bodies.iter().map(|b| b.centre).sum::<Vector3<f64>>() / self.bodies.len() as f64
    }

    /// The centre of the placement: [`Scene::mean_centre`] dropped onto the table.
    pub fn centre(&self) -> Vector3<f64> {
        let c = self.mean_centre();
        Vector3::new(c.x, c.y, 0.0)
    }

    /// The top of the objects (highest point of any surface sample).
    pub fn top(&self) -> f64 {
        self.bodies
            .iter()
            .flat_map(|b| b.surface.iter().map(|p| p[2]))
            .fold(0.0, f64::max)
    }
}
