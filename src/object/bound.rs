//! A cheap test that a point lies outside an object, to skip exact signed-distance
//! evaluations that could only say so: the hand's penetration points inside an object's
//! bounding sphere are mostly outside the object (about 290 tested per synthesis step, 3
//! inside), and a composite shape's exact distance costs far more than a grid lookup.
//!
//! The bound is a coarse grid of the exact signed distance at its nodes. For a point p with
//! nearest node n, |p - n| <= h sqrt(3) / 2 for cell size h, and a signed distance with
//! Lipschitz constant L satisfies d(p) >= d(n) - L |p - n|: when d(n) exceeds L h sqrt(3) / 2
//! (the slack), d(p) > 0. L is measured on the shape (the largest gradient norm at the nodes
//! and their cell centres, with 25% to spare, at least 1): exact distances have L = 1, the
//! smooth unions and the ellipsoid's approximation a little more. Points outside the grid
//! lie outside the shape's bounding box, so outside the shape. The test only ever answers
//! "surely outside"; anything else is evaluated exactly, so the penetration it guards is
//! computed as before.

use nalgebra::Vector3;
use rayon::prelude::*;

use super::shapes::Sdf;

/// Cell size of the bound grid (m).
pub const BOUND_CELL: f64 = 0.002;

/// The coarse lower bound of one shape's signed distance (object frame).
#[derive(Debug, Clone)]
pub struct OutsideBound {
    origin: Vector3<f64>,
    inv_cell: f64,
    n: [usize; 3],
    /// Exact signed distance at each node, minus the slack (float32, rounded down).
    values: Vec<f32>,
    /// L h sqrt(3) / 2 (m).
    pub slack: f64,
    /// The Lipschitz constant used (measured).
    pub lipschitz: f64,
}

impl OutsideBound {
    /// The bound of `sdf` on its bounding box grown by two cells, at cell size `cell`.
    pub fn new(sdf: &Sdf, cell: f64) -> OutsideBound {
        let (lo, hi) = sdf.bounds();
        let lo = lo - Vector3::repeat(2.0 * cell);
        let hi = hi + Vector3::repeat(2.0 * cell);
        let ext = hi - lo;
        let n = [
            (ext.x / cell).ceil() as usize + 1,
            (ext.y / cell).ceil() as usize + 1,
            (ext.z / cell).ceil() as usize + 1,
        ];
        let node =
            |i: usize, j: usize, k: usize| lo + Vector3::new(i as f64, j as f64, k as f64) * cell;
        // Exact values and gradient norms at the nodes, and gradient norms at the cell
        // centres (for L), a row at a time in parallel.
        let rows: Vec<(Vec<f64>, f64)> = (0..n[1] * n[2])
            .into_par_iter()
            .map(|row| {
                let (j, k) = (row % n[1], row / n[1]);
                let mut vals = Vec::with_capacity(n[0]);
                let mut lip: f64 = 0.0;
                for i in 0..n[0] {
                    let (d, g) = sdf.eval(&node(i, j, k));
                    vals.push(d);
                    lip = lip.max(g.norm());
                    let centre = node(i, j, k) + Vector3::repeat(0.5 * cell);
                    lip = lip.max(sdf.eval(&centre).1.norm());
                }
                (vals, lip)
            })
            .collect();
        let measured = rows.iter().map(|r| r.1).fold(0.0, f64::max);
        let lipschitz = (1.25 * measured).max(1.0);
        let slack = lipschitz * cell * 3f64.sqrt() / 2.0;
        let values = rows
            .into_iter()
            .flat_map(|(vals, _)| vals)
            .map(|d| {
                // Rounded toward -inf, so that the float32 never overstates the bound.
                let v = (d - slack) as f32;
                if f64::from(v) > d - slack {
                    v.next_down()
                } else {
                    v
                }
            })
            .collect();
        OutsideBound {
            origin: lo,
            inv_cell: 1.0 / cell,
            n,
            values,
            slack,
            lipschitz,
        }
    }

    /// Whether the shape's signed distance at `p` (object frame) is surely positive.
    #[inline]
    pub fn surely_outside(&self, p: &Vector3<f64>) -> bool {
        let rel = (p - self.origin) * self.inv_cell;
        let idx = |v: f64, n: usize| -> Option<usize> {
            let r = (v + 0.5).floor();
            (r >= 0.0 && r < n as f64).then_some(r as usize)
        };
        match (
            idx(rel.x, self.n[0]),
            idx(rel.y, self.n[1]),
            idx(rel.z, self.n[2]),
        ) {
            (Some(i), Some(j), Some(k)) => self.values[i + self.n[0] * (j + self.n[1] * k)] > 0.0,
            // Outside the grid: outside the shape's bounding box.
            _ => true,
        }
    }

    /// Memory used by the values.
    pub fn bytes(&self) -> usize {
        self.values.len() * 4
    }
}
