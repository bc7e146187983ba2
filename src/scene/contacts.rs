//! The point of each hand link nearest an object: what the metrics call a link's contact
//! and what the reaching planner squeezes toward the object.
//!
//! A link is near object j when one of its points lies within `threshold` of the object's
//! surface (or inside it); points outside the object's bounding sphere grown by the
//! threshold are skipped without evaluating the distance.

use nalgebra::Vector3;

use super::PlacedBody;
use crate::hand::PointSet;

/// The nearest point of one link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkNearest {
    /// Signed distance of the point to the object's surface (m; negative inside).
    pub distance: f64,
    /// Index of the point in the point set.
    pub index: usize,
    /// Gradient of the object's signed distance there (world; the outward normal direction).
    pub gradient: Vector3<f64>,
}

/// The nearest point of every link, and the deepest penetration seen on the way.
#[derive(Debug, Clone, Default)]
pub struct NearestPoints {
    /// Per link (by link index): its point nearest the object within the threshold.
    pub per_link: Vec<Option<LinkNearest>>,
    /// Deepest penetration of any point into the object (m, zero when none).
    pub deepest: f64,
    /// Every point within the threshold, in point order (only when asked for with
    /// [`Within::All`]; empty otherwise).
    pub all: Vec<LinkNearest>,
}

/// Which points within the threshold [`nearest_per_link`] returns besides each link's nearest.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Within {
    /// Only the nearest point of each link.
    NearestPerLink,
    /// Also every point within the threshold (`NearestPoints::all`).
    All,
}

/// For the points of `points` posed at `world` (one world position per point), the nearest
/// point of each of `n_links` links within `threshold` of `body` (and, with
/// [`Within::All`], every point within it).
pub fn nearest_per_link(
    points: &PointSet,
    world: &[[f64; 3]],
    body: &PlacedBody,
    threshold: f64,
    n_links: usize,
    within: Within,
) -> NearestPoints {
    let mut out = NearestPoints {
        per_link: vec![None; n_links],
        deepest: 0.0,
        all: Vec::new(),
    };
    for (i, x) in world.iter().enumerate() {
        let xw = Vector3::from(*x);
        if (xw - body.centre).norm() > body.radius + threshold {
            continue;
        }
        let (d, g) = body.sdf_world(&xw);
        if d < 0.0 {
            out.deepest = out.deepest.max(-d);
        }
        if d < threshold {
            let l = points.link[i];
            let near = LinkNearest {
                distance: d,
                index: i,
                gradient: g,
            };
            if out.per_link[l].is_none_or(|b| d < b.distance) {
                out.per_link[l] = Some(near);
            }
            if within == Within::All {
                out.all.push(near);
            }
        }
    }
    out
}
