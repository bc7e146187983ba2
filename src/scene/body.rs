//! One object of a placement, posed in the world (table) frame, with the surface samples
//! that penetration tests check against the hand.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};

use crate::object::{ObjectModel, object_point_cloud};

/// Cell size of the surface samples' grid (m): about a finger link's bounding radius.
const SURFACE_CELL: f64 = 0.01;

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
    /// The surface samples by cell of a world grid, for finding those near a hand link.
    pub buckets: Buckets,
}

/// Points binned into the cells of a regular grid (compressed rows: cell -> indices), so
/// that the points within a sphere are found among a few cells' points.
#[derive(Debug, Clone)]
pub struct Buckets {
    origin: Vector3<f64>,
    inv_cell: f64,
    n: [usize; 3],
    /// Cell c's points are `index[start[c]..start[c + 1]]`, in point order.
    start: Vec<u32>,
    index: Vec<u32>,
}

impl Buckets {
    /// The points binned into cubic cells of side `cell`.
    pub fn new(points: &[[f64; 3]], cell: f64) -> Buckets {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            let p = Vector3::from(*p);
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        if points.is_empty() {
            lo = Vector3::zeros();
            hi = Vector3::zeros();
        }
        let n = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / cell).floor() as usize + 1);
        let inv_cell = 1.0 / cell;
        let cell_of = |p: &[f64; 3]| -> usize {
            let c = [0, 1, 2].map(|a| (((p[a] - lo[a]) * inv_cell) as usize).min(n[a] - 1));
            c[0] + n[0] * (c[1] + n[1] * c[2])
        };
        let cells = n[0] * n[1] * n[2];
        let mut count = vec![0u32; cells + 1];
        for p in points {
            count[cell_of(p) + 1] += 1;
        }
        for c in 0..cells {
            count[c + 1] += count[c];
        }
        let start = count.clone();
        let mut fill = count;
        let mut index = vec![0u32; points.len()];
        for (i, p) in points.iter().enumerate() {
            let c = cell_of(p);
            index[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Buckets {
            origin: lo,
            inv_cell,
            n,
            start,
            index,
        }
    }

    /// Calls `f` with the index of every point in a cell that meets the box around the
    /// sphere of `centre` and `radius` (a superset of the points within the sphere).
    #[inline]
    pub fn near(&self, centre: &Vector3<f64>, radius: f64, mut f: impl FnMut(usize)) {
        // A nanometre more, so that no point a float sphere test would take is left out.
        let radius = radius + 1e-9;
        let range = |a: usize| -> Option<(usize, usize)> {
            let lo = ((centre[a] - radius - self.origin[a]) * self.inv_cell).floor();
            let hi = ((centre[a] + radius - self.origin[a]) * self.inv_cell).floor();
            if hi < 0.0 || lo >= self.n[a] as f64 {
                return None;
            }
            Some((lo.max(0.0) as usize, (hi as usize).min(self.n[a] - 1)))
        };
        let (Some(x), Some(y), Some(z)) = (range(0), range(1), range(2)) else {
            return;
        };
        for k in z.0..=z.1 {
            for j in y.0..=y.1 {
                let row = self.n[0] * (j + self.n[1] * k);
                let (a, b) = (self.start[row + x.0], self.start[row + x.1 + 1]);
                for &i in &self.index[a as usize..b as usize] {
                    f(i as usize);
                }
            }
        }
    }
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
        let surface: Vec<[f64; 3]> = pts
            .iter()
            .map(|(p, _)| {
                let w = rot * Vector3::from(*p) + pos;
                [w.x, w.y, w.z]
            })
            .collect();
        PlacedBody {
            radius: model.radius,
            buckets: Buckets::new(&surface, SURFACE_CELL),
            model,
            rot,
            pos,
            centre,
            surface,
        }
    }

    /// Signed distance and gradient (world) at a world point when the point may be inside
    /// the object; `None` when it is surely outside ([`crate::object::OutsideBound`]), the
    /// exact value unchanged otherwise.
    #[inline]
    pub fn sdf_world_unless_outside(&self, x: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
        let local = self.rot.inverse_transform_vector(&(x - self.pos));
        if self.model.outside_bound().surely_outside(&local) {
            return None;
        }
        let (d, g) = self.model.sdf.eval(&local);
        Some((d, self.rot * g))
    }

    /// Signed distance and gradient (world) at a world point.
    #[inline]
    pub fn sdf_world(&self, x: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let local = self.rot.inverse_transform_vector(&(x - self.pos));
        let (d, g) = self.model.sdf.eval(&local);
        (d, self.rot * g)
    }
}
