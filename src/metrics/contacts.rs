//! Contacts, penetration and per-object contact counts of a posed hand.
//!
//! A link touches object j when one of its surface points lies within `threshold` of the
//! object's surface (or inside it); the link's contact is its point nearest the surface,
//! projected onto it, with the object's normal there. PN is the deepest penetration in
//! both directions: hand surface points inside objects and object surface points inside
//! the hand's collision geometry.

use super::q1::Contact;
use crate::hand::Workspace;
use crate::scene::{HandSetup, Scene, nearest_per_link};

/// What the geometry of one grasp says.
#[derive(Debug, Clone, Default)]
pub struct GraspGeometry {
    /// Contacts per object (one per touching link).
    pub contacts: Vec<Vec<Contact>>,
    /// Deepest penetration, both directions (m).
    pub pen: f64,
}

/// Contacts and penetration of the hand posed in `ws` with the objects of `scene`.
pub fn grasp_geometry(
    hand: &HandSetup,
    scene: &Scene,
    ws: &Workspace,
    threshold: f64,
) -> GraspGeometry {
    let n_links = hand.model.links.len();
    let mut world = vec![[0.0; 3]; hand.pen_points.len()];
    ws.transform(&hand.pen_points, &mut world);
    let mut out = GraspGeometry {
        contacts: Vec::with_capacity(scene.bodies.len()),
        pen: 0.0,
    };
    for b in &scene.bodies {
        let near = nearest_per_link(&hand.pen_points, &world, b, threshold, n_links);
        out.pen = out.pen.max(near.deepest);
        let contacts = near
            .per_link
            .into_iter()
            .flatten()
            .map(|p| {
                let n = p.gradient / p.gradient.norm().max(1e-12);
                Contact {
                    pos: nalgebra::Vector3::from(world[p.index]) - n * p.distance,
                    normal: n,
                }
            })
            .collect();
        out.contacts.push(contacts);
        // Object points inside the hand.
        for s in &b.surface {
            if let Some(hd) = hand.model.signed_distance(ws, &hand.link_bounds, s, 0.0)
                && hd.distance < 0.0
            {
                out.pen = out.pen.max(-hd.distance);
            }
        }
    }
    out
}
