//! Signed distance from world points to the posed hand's collision geometry, with its
//! gradient. Links are culled by a bounding sphere: a link whose sphere is farther than the
//! best distance so far (or than the caller's limit) is not looked at.

use nalgebra::Vector3;

use super::kinematics::Workspace;
use super::model::HandModel;

/// The distance from a point to the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandDistance {
    /// Signed distance (negative inside the hand), metres.
    pub distance: f64,
    /// Its gradient with respect to the point (unit, world frame).
    pub gradient: [f64; 3],
    /// The link whose geometry is nearest.
    pub link: usize,
}

impl HandModel {
    /// Bounding spheres (centre in the link frame, radius) of each link's geometry; links
    /// without geometry get radius -1.
    pub fn link_bounds(&self) -> Vec<([f64; 3], f64)> {
        self.links
            .iter()
            .map(|l| {
                if l.geometry.is_empty() {
                    return ([0.0; 3], -1.0);
                }
                let c: Vector3<f64> = l.geometry.iter().map(|p| p.pos).sum::<Vector3<f64>>()
                    / l.geometry.len() as f64;
                let r = l
                    .geometry
                    .iter()
                    .map(|p| (p.pos - c).norm() + p.shape.bounding_radius())
                    .fold(0.0, f64::max);
                ([c.x, c.y, c.z], r)
            })
            .collect()
    }

    /// Signed distance from `x` (world) to the hand posed in `ws`, or `None` when the hand
    /// is farther than `limit`. `bounds` comes from [`HandModel::link_bounds`].
    pub fn signed_distance(
        &self,
        ws: &Workspace,
        bounds: &[([f64; 3], f64)],
        x: &[f64; 3],
        limit: f64,
    ) -> Option<HandDistance> {
        let xw = Vector3::from(*x);
        let mut best: Option<HandDistance> = None;
        for (l, link) in self.links.iter().enumerate() {
            let (c, r) = bounds[l];
            if r < 0.0 {
                continue;
            }
            let centre = ws.rot[l] * Vector3::from(c) + ws.pos[l];
            let lower = (xw - centre).norm() - r;
            let cut = best.map_or(limit, |b| b.distance.min(limit));
            if lower > cut {
                continue;
            }
            let local = ws.rot[l].transpose() * (xw - ws.pos[l]);
            for prim in &link.geometry {
                let (d, g) = prim.sdf_link(&local);
                if d <= limit && best.is_none_or(|b| d < b.distance) {
                    let gw = ws.rot[l] * g;
                    best = Some(HandDistance {
                        distance: d,
                        gradient: [gw.x, gw.y, gw.z],
                        link: l,
                    });
                }
            }
        }
        best
    }
}
