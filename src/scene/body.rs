//! One object of a placement, posed in the world (table) frame, with the surface samples
//! that penetration tests check against the hand.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};

use crate::object::{ObjectModel, object_point_cloud};

/// An object of a placement, posed in the world (table) frame.
#[derive(Debug, Clone)]
pub struct PlacedBody {
    /// The object.
    pub model: Arc<ObjectModel>,
    /// Rotation object -> world.
    pub rot: UnitQuaternion<f64>,
    /// Position of the object frame.
    pub pos: Vector3<f64>,
    /// Centre of mass in the world.
    pub centre: Vector3<f64>,
    /// Bounding radius about the centre of mass (the object's maximum radius).
    pub radius: f64,
    /// Surface samples in the world, for the object-inside-hand penetration.
    pub surface: Vec<[f64; 3]>,
}

impl PlacedBody {
    /// Places an object; `surface_points` of its samples (farthest-point subset) are kept.
    pub fn new(
        model: Arc<ObjectModel>,
        rot: UnitQuaternion<f64>,
        pos: Vector3<f64>,
        surface_points: usize,
    ) -> PlacedBody {
        let centre = rot * model.centre + pos;
        let pts = object_point_cloud(&model, surface_points, 0);
        let surface = pts
            .iter()
            .map(|(p, _)| {
                let w = rot * Vector3::from(*p) + pos;
                [w.x, w.y, w.z]
            })
            .collect();
        PlacedBody {
            radius: model.radius,
            model,
            rot,
            pos,
            centre,
            surface,
        }
    }

    /// Signed distance and gradient (world) at a world point.
    #[inline]
    pub fn sdf_world(&self, x: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let local = self.rot.inverse_transform_vector(&(x - self.pos));
        let (d, g) = self.model.sdf.eval(&local);
        (d, self.rot * g)
    }
}
