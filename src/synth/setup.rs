//! What synthesis precomputes: for a hand, its point sets and self-collision pairs; for a
//! placement, the posed objects with their world surface points and bounding spheres.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};

use crate::hand::{HandModel, PointSet};
use crate::object::{ObjectModel, PlacedObject};

/// A hand prepared for synthesis.
#[derive(Debug, Clone)]
pub struct HandSetup {
    /// The model (rooted at the palm, mimic joints independent, for synthesis).
    pub model: HandModel,
    /// Penetration points spread over the collision geometry.
    pub pen_points: PointSet,
    /// Contact candidates on the palmar side of each link.
    pub contacts: PointSet,
    /// Keypoints.
    pub keypoints: PointSet,
    /// Keypoint pairs from different fingers, for self-penetration.
    pub spen_pairs: Vec<(usize, usize)>,
    /// Bounding spheres of the links' geometry (link frame centre, radius).
    pub link_bounds: Vec<([f64; 3], f64)>,
    /// Palm centre in the palm frame (centroid of the palm's geometry).
    pub palm_centre: Vector3<f64>,
}

impl HandSetup {
    /// Prepares a hand with `pen_points` penetration points and `per_link` contact candidates.
    pub fn new(model: HandModel, pen_points: usize, per_link: usize) -> HandSetup {
        let pen = model.penetration_points(pen_points);
        let contacts = model.contact_candidates(per_link);
        let (keypoints, _) = model.keypoint_set();
        // Group keypoints by the child of the palm they hang from (palm points: their own).
        let palm = model.palm_link.unwrap_or(0);
        let group = |l: usize| -> usize {
            let mut cur = l;
            loop {
                match model.links[cur].parent {
                    Some(p) if p == palm => return cur,
                    Some(p) => cur = p,
                    None => return palm,
                }
            }
        };
        let groups: Vec<usize> = keypoints.link.iter().map(|&l| group(l)).collect();
        let mut spen_pairs = Vec::new();
        for a in 0..groups.len() {
            for b in a + 1..groups.len() {
                if groups[a] != groups[b] {
                    spen_pairs.push((a, b));
                }
            }
        }
        let palm_centre = {
            let g = &model.links[palm].geometry;
            if g.is_empty() {
                Vector3::zeros()
            } else {
                g.iter().map(|p| p.pos).sum::<Vector3<f64>>() / g.len() as f64
            }
        };
        HandSetup {
            link_bounds: model.link_bounds(),
            model,
            pen_points: pen,
            contacts,
            keypoints,
            spen_pairs,
            palm_centre,
        }
    }
}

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
        let pts = crate::object::object_point_cloud(&model, surface_points, 0);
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

    /// The centre of the placement (mean of the objects' centres of mass, on the table).
    pub fn centre(&self) -> Vector3<f64> {
        let c: Vector3<f64> =
            self.bodies.iter().map(|b| b.centre).sum::<Vector3<f64>>() / self.bodies.len() as f64;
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
