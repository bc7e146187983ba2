//! Convex pieces of an object for the simulator, which collides convex geometry only.
//!
//! An object whose convex hull is within 10% of its own volume is one piece: the hull of its
//! surface samples. A non-convex one (a torus, a mug) is split into up to `k` pieces: the
//! interior of its signed distance is sampled on a grid (24 cells along the longest side),
//! the interior points are clustered by k-means (deterministic farthest-point start), and
//! each piece is the set of interior points and surface samples nearest its cluster centre,
//! taken with a margin of 1.5 cells so that neighbouring pieces overlap and leave no cracks.
//! The simulator takes each piece's convex hull; a torus keeps its hole (minus the chord
//! of each piece's arc), a mug's handle opening stays open. This is a cheap approximation of a
//! convex decomposition (no Hausdorff bound), not VHACD.

use nalgebra::Vector3;

use super::ObjectModel;
use crate::math::triangulated_hull;

/// Cells of the interior grid along the longest side.
const GRID: usize = 24;
/// A hull this much larger than the object's volume makes the object non-convex.
const CONVEX_SLACK: f64 = 1.1;

/// Volume of the convex hull of `points` (0 when they are flat).
fn hull_volume(points: &[Vector3<f64>]) -> f64 {
    let Some(h) = triangulated_hull(points) else {
        return 0.0;
    };
    let c = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    h.triangles
        .iter()
        .map(|t| {
            let [a, b, d] = t.map(|i| h.points[i] - c);
            a.dot(&b.cross(&d)) / 6.0
        })
        .sum::<f64>()
        .abs()
}

impl ObjectModel {
    /// Vertex sets (object frame) whose convex hulls together approximate the object: one
    /// when it is nearly convex or `k` is 1, up to `k` otherwise.
    pub fn convex_pieces(&self, k: usize) -> Vec<Vec<Vector3<f64>>> {
        let surface: Vec<Vector3<f64>> = self.surface.iter().map(|(p, _)| *p).collect();
        if k <= 1 || hull_volume(&surface) <= CONVEX_SLACK * self.volume {
            return vec![surface];
        }
        let (lo, hi) = self.sdf.bounds();
        let h = (hi - lo).max() / GRID as f64;
        let counts = ((hi - lo) / h).map(|e| e.ceil() as usize + 1);
        let mut inside = Vec::new();
        for i in 0..counts.x {
            for j in 0..counts.y {
                for l in 0..counts.z {
                    let p = lo + Vector3::new(i as f64, j as f64, l as f64) * h;
                    if self.sdf.distance(&p) < 0.0 {
                        inside.push(p);
                    }
                }
            }
        }
        if inside.len() < 4 * k {
            return vec![surface];
        }
        let centres = kmeans(&inside, k);
        let margin = 1.5 * h;
        let nearest = |p: &Vector3<f64>| -> f64 {
            centres
                .iter()
                .map(|c| (p - c).norm())
                .fold(f64::INFINITY, f64::min)
        };
        let mut pieces: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); centres.len()];
        for p in inside.iter().chain(&surface) {
            let d = nearest(p);
            for (c, piece) in centres.iter().zip(pieces.iter_mut()) {
                if (p - c).norm() <= d + margin {
                    piece.push(*p);
                }
            }
        }
        pieces.retain(|p| p.len() >= 4 && hull_volume(p) > 0.0);
        if pieces.is_empty() {
            vec![surface]
        } else {
            pieces
        }
    }
}

/// `k` cluster centres of `points` by Lloyd's k-means from a farthest-point start (the first
/// centre is the point farthest from the mean): deterministic.
fn kmeans(points: &[Vector3<f64>], k: usize) -> Vec<Vector3<f64>> {
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let farthest_from = |cs: &[Vector3<f64>]| -> Vector3<f64> {
        *points
            .iter()
            .max_by(|a, b| {
                let da = cs
                    .iter()
                    .map(|c| (*a - c).norm())
                    .fold(f64::INFINITY, f64::min);
                let db = cs
                    .iter()
                    .map(|c| (*b - c).norm())
                    .fold(f64::INFINITY, f64::min);
                da.total_cmp(&db)
            })
            .expect("points")
    };
    let mut centres = vec![farthest_from(&[mean])];
    while centres.len() < k {
        centres.push(farthest_from(&centres));
    }
    for _ in 0..20 {
        let mut sums = vec![(Vector3::zeros(), 0usize); k];
        for p in points {
            let j = (0..k)
                .min_by(|&a, &b| (p - centres[a]).norm().total_cmp(&(p - centres[b]).norm()))
                .expect("k > 0");
            sums[j].0 += p;
            sums[j].1 += 1;
        }
        for (c, (s, n)) in centres.iter_mut().zip(sums) {
            if n > 0 {
                *c = s / n as f64;
            }
        }
    }
    centres
}
