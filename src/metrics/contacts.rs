//! Contacts, penetration and per-object contact counts of a posed hand.
//!
//! A link touches object j when one of its surface points lies within `threshold` of the
//! object's surface (or inside it); the link's contact is its point nearest the surface,
//! projected onto it, with the object's normal there (the one-contact-per-link convention
//! of Q1). The all-points convention keeps every hand point within the threshold, each
//! projected the same way. PN is the deepest penetration in both directions: hand surface
//! points inside objects and object surface points inside the hand's collision geometry.

use nalgebra::Vector3;

use super::q1::Contact;
use crate::hand::Workspace;
use crate::scene::{HandSetup, LinkNearest, Scene, Within, nearest_per_link};

/// One link's contact with one object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkContact {
    /// The link (index into the hand model's links).
    pub link: usize,
    /// Signed distance of the link's nearest point to the surface before projection (m;
    /// negative inside).
    pub distance: f64,
    /// The contact, projected onto the object's surface.
    pub contact: Contact,
}

/// What the geometry of one grasp says.
#[derive(Debug, Clone, Default)]
pub struct GraspGeometry {
    /// Contacts per object, one per touching link, in link order.
    pub links: Vec<Vec<LinkContact>>,
    /// Contacts per object, every hand point within the threshold (empty unless asked for).
    pub all_points: Vec<Vec<Contact>>,
    /// Deepest penetration, both directions (m).
    pub pen: f64,
}

impl GraspGeometry {
    /// The one-per-link contacts on object `j`.
    pub fn contacts(&self, j: usize) -> Vec<Contact> {
        self.links[j].iter().map(|c| c.contact).collect()
    }

    /// Whether each of the first `objects` objects has at least `min_links` links touching
    /// it without sinking in deeper than `max_depth` (m): contacts a penetration cannot fake.
    pub fn holds_touching(&self, objects: usize, min_links: usize, max_depth: f64) -> bool {
        self.links
            .iter()
            .take(objects)
            .all(|l| l.iter().filter(|c| c.distance >= -max_depth).count() >= min_links)
    }
}

/// A hand point near an object, projected onto the object's surface.
fn project(world: &[[f64; 3]], p: &LinkNearest) -> Contact {
    let n = p.gradient / p.gradient.norm().max(1e-12);
    Contact {
        pos: Vector3::from(world[p.index]) - n * p.distance,
        normal: n,
    }
}

/// Contacts and penetration of the hand posed in `ws` with the objects of `scene`;
/// `within` says whether the all-points contacts are collected too.
pub fn grasp_geometry(
    hand: &HandSetup,
    scene: &Scene,
    ws: &Workspace,
    threshold: f64,
    within: Within,
) -> GraspGeometry {
    let n_links = hand.model.links.len();
    let mut world = vec![[0.0; 3]; hand.pen_points.len()];
    ws.transform(&hand.pen_points, &mut world);
    let mut out = GraspGeometry {
        links: Vec::with_capacity(scene.bodies.len()),
        all_points: Vec::with_capacity(scene.bodies.len()),
        pen: 0.0,
    };
    for b in &scene.bodies {
        let near = nearest_per_link(&hand.pen_points, &world, b, threshold, n_links, within);
        out.pen = out.pen.max(near.deepest);
        out.links.push(
            near.per_link
                .iter()
                .enumerate()
                .filter_map(|(link, p)| {
                    p.map(|p| LinkContact {
                        link,
                        distance: p.distance,
                        contact: project(&world, &p),
                    })
                })
                .collect(),
        );
        out.all_points
            .push(near.all.iter().map(|p| project(&world, p)).collect());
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
