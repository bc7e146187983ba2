//! Tabletop placements: for a combination of objects, each in one of its resting poses
//! with a random yaw, centres of mass within +-span of a common centre (so one hand can
//! span them), and no two objects closer than a clearance. Every placement is drawn from
//! its own seed, so results do not depend on threads or shards.
//!
//! Combinations are multisets: for pairs of the eight default objects, C(8,1) same-object
//! pairs + C(8,2) distinct pairs = 36. Splits: `test_geometry` (any held-out object),
//! `test_combination` (contains a held-out pair), `test_placement` (the last placements of
//! a training combination), `train`.

use nalgebra::{UnitQuaternion, Vector3};

use super::model::{ObjectModel, ObjectSplit};
use crate::math::Rng;

/// The splits a placement can be in.
pub const SPLITS: [&str; 4] = [
    "train",
    "test_placement",
    "test_combination",
    "test_geometry",
];

/// One object of a placement.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedObject {
    /// Index into the object list.
    pub object: usize,
    /// Which resting pose.
    pub rest: usize,
    /// Rotation of the object frame (resting pose, then yaw).
    pub rotation: UnitQuaternion<f64>,
    /// Position of the object frame.
    pub position: Vector3<f64>,
}

/// All multisets of `size` object indices out of `n`, in lexicographic order.
pub fn multisets(n: usize, size: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut cur = Vec::with_capacity(size);
    fn rec(n: usize, size: usize, start: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if cur.len() == size {
            out.push(cur.clone());
            return;
        }
        for i in start..n {
            cur.push(i);
            rec(n, size, i, cur, out);
            cur.pop();
        }
    }
    if size > 0 {
        rec(n, size, 0, &mut cur, &mut out);
    }
    out
}

/// The split of placement `index` of a combination.
pub fn split_of(
    combo: &[usize],
    objects: &[&ObjectModel],
    held_out_pairs: &[[usize; 2]],
    index: usize,
    test_placements: usize,
    per_combo: usize,
) -> &'static str {
    if combo
        .iter()
        .any(|&o| objects[o].def.split == ObjectSplit::TestGeometry)
    {
        return "test_geometry";
    }
    if combo.len() >= 2 && held_out_pairs.iter().any(|p| contains_pair(combo, p)) {
        return "test_combination";
    }
    if index + test_placements >= per_combo {
        return "test_placement";
    }
    "train"
}

fn contains_pair(combo: &[usize], pair: &[usize; 2]) -> bool {
    if pair[0] == pair[1] {
        combo.iter().filter(|&&o| o == pair[0]).count() >= 2
    } else {
        combo.contains(&pair[0]) && combo.contains(&pair[1])
    }
}

/// Places a combination. `span` is the half-width of the square the centres of mass are
/// drawn from; two objects must stay `clearance` apart.
pub fn place(
    objects: &[&ObjectModel],
    combo: &[usize],
    span: f64,
    clearance: f64,
    seed: u64,
    max_attempts: usize,
) -> Option<Vec<PlacedObject>> {
    let mut rng = Rng::new(seed);
    for _ in 0..max_attempts {
        let mut placed: Vec<PlacedObject> = Vec::with_capacity(combo.len());
        let mut ok = true;
        for &o in combo {
            let m = objects[o];
            let u = rng.uniform();
            let mut acc = 0.0;
            let mut rest = m.rest.len() - 1;
            for (i, r) in m.rest.iter().enumerate() {
                acc += r.weight;
                if u < acc {
                    rest = i;
                    break;
                }
            }
            let yaw = UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                rng.range(0.0, std::f64::consts::TAU),
            );
            let rotation = yaw * m.rest[rest].rotation;
            let com_xy = (rng.range(-span, span), rng.range(-span, span));
            let c = rotation * m.centre;
            let position = Vector3::new(com_xy.0 - c.x, com_xy.1 - c.y, m.rest[rest].height);
            let cand = PlacedObject {
                object: o,
                rest,
                rotation,
                position,
            };
            if placed
                .iter()
                .any(|p| too_close(objects[p.object], p, m, &cand, clearance))
            {
                ok = false;
                break;
            }
            placed.push(cand);
        }
        if ok {
            return Some(placed);
        }
    }
    None
}

/// Whether two placed objects come within `clearance` of each other: bounding spheres
/// first, then each one's surface samples against the other's signed distance.
pub fn too_close(
    ma: &ObjectModel,
    a: &PlacedObject,
    mb: &ObjectModel,
    b: &PlacedObject,
    clearance: f64,
) -> bool {
    let ca = a.rotation * ma.centre + a.position;
    let cb = b.rotation * mb.centre + b.position;
    if (ca - cb).norm() > ma.radius + mb.radius + clearance {
        return false;
    }
    let check = |m1: &ObjectModel, p1: &PlacedObject, m2: &ObjectModel, p2: &PlacedObject| {
        let inv = p2.rotation.inverse();
        m1.surface.iter().any(|(s, _)| {
            let w = p1.rotation * s + p1.position;
            let local = inv * (w - p2.position);
            m2.sdf.distance(&local) < clearance
        })
    };
    check(ma, a, mb, b) || check(mb, b, ma, a)
}
