//! A hand prepared for scenes, and the one place where a hand reference — `"shadow"` (the
//! built-in Shadow Hand) or the path of a URDF with its `.toml` sidecar — becomes a model.
//!
//! Synthesis, metrics and rollouts all build the hand through [`synthesis_hand`] (rooted at
//! the palm, mimic joints independent) and prepare it once per process per settings with
//! [`HandSetup::shared`].

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::Vector3;

use crate::hand::{HandError, HandModel, HandOptions, PointSet};

/// Hand penetration points of a prepared hand, unless a stage says otherwise (synthesis and
/// the reaching planner use this many).
pub const DEFAULT_PEN_POINTS: usize = 1000;
/// Palmar contact candidates per link of a prepared hand, unless a stage says otherwise.
pub const DEFAULT_CONTACTS_PER_LINK: usize = 10;
/// Surface samples per placed object, unless a stage says otherwise.
pub const DEFAULT_OBJECT_POINTS: usize = 256;

/// The hand model for a reference, as synthesis and the metrics use it: rooted at the palm,
/// mimic joints independent.
pub fn synthesis_hand(reference: &str) -> Result<HandModel, HandError> {
    if reference == "shadow" {
        return Ok(HandModel::shadow_for_synthesis());
    }
    let path = PathBuf::from(reference);
    let plain = HandModel::load(&path, &HandOptions::default())?;
    let palm = plain
        .palm_link
        .map(|p| plain.links[p].name.clone())
        .unwrap_or_else(|| plain.links[0].name.clone());
    HandModel::load(&path, &HandOptions::synthesis(&palm))
}

/// The files a hand reference reads (none for the built-in hand): the URDF and, when it
/// exists, its sidecar. Stages list them as external files, so editing one reruns them.
pub fn hand_files(reference: &str) -> Vec<PathBuf> {
    if reference == "shadow" {
        return Vec::new();
    }
    let urdf = PathBuf::from(reference);
    let side = urdf.with_extension("toml");
    let mut v = vec![urdf];
    if side.is_file() {
        v.push(side);
    }
    v
}

/// A hand prepared for a scene: its point sets, self-collision pairs and link bounds.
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
    /// Per group of `pen_points` (one link's, in `pen_points.ranges` order): the centroid of
    /// its points in the link frame and their largest distance from it, so that a link far
    /// from every object is skipped without moving its points.
    pub pen_bounds: Vec<([f64; 3], f64)>,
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
        let pen_bounds = pen
            .ranges
            .iter()
            .map(|&(_, a, b)| {
                let pts = &pen.local[a..b];
                let c = pts.iter().map(|p| Vector3::from(*p)).sum::<Vector3<f64>>()
                    / (b - a).max(1) as f64;
                let r = pts
                    .iter()
                    .map(|p| (Vector3::from(*p) - c).norm())
                    .fold(0.0, f64::max);
                ([c.x, c.y, c.z], r)
            })
            .collect();
        HandSetup {
            link_bounds: model.link_bounds(),
            pen_bounds,
            model,
            pen_points: pen,
            contacts,
            keypoints,
            spen_pairs,
            palm_centre,
        }
    }
}

impl HandSetup {
    /// The mean distance between the keypoints of two hand states (m): how far a grasp moved.
    pub fn keypoint_shift(&self, a: &[f64], b: &[f64]) -> f64 {
        let mut ws = self.model.workspace();
        let mut xa = vec![[0.0; 3]; self.keypoints.len()];
        let mut xb = xa.clone();
        self.model.forward(a, &mut ws);
        ws.transform(&self.keypoints, &mut xa);
        self.model.forward(b, &mut ws);
        ws.transform(&self.keypoints, &mut xb);
        xa.iter()
            .zip(&xb)
            .map(|(p, q)| (Vector3::from(*p) - Vector3::from(*q)).norm())
            .sum::<f64>()
            / xa.len().max(1) as f64
    }

    /// The prepared hand for a reference, built once per process for the same settings.
    pub fn shared(
        reference: &str,
        pen_points: usize,
        per_link: usize,
    ) -> Result<Arc<HandSetup>, HandError> {
        static CACHE: OnceLock<Mutex<HashMap<String, Arc<HandSetup>>>> = OnceLock::new();
        let key = format!("{reference}|{pen_points}|{per_link}");
        let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
        if let Some(h) = cache.lock().expect("not poisoned").get(&key) {
            return Ok(h.clone());
        }
        let h = Arc::new(HandSetup::new(
            synthesis_hand(reference)?,
            pen_points,
            per_link,
        ));
        cache.lock().expect("not poisoned").insert(key, h.clone());
        Ok(h)
    }
}
