//! Signed-distance voxel grids: node values sampled from any exact distance (a mesh, a
//! composite), read back by trilinear interpolation with its exact gradient. Outside the
//! grid the value continues as the distance to the grid box plus the value at the nearest
//! point of the box (an upper bound that keeps pointing the right way).

use nalgebra::Vector3;
use rayon::prelude::*;

/// A regular grid of signed distances.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    /// Nodes per axis.
    pub n: [usize; 3],
    /// Position of node (0, 0, 0).
    pub origin: Vector3<f64>,
    /// Node spacing.
    pub cell: f64,
    values: Vec<f32>,
}

impl VoxelGrid {
    /// Samples `f` on a grid over the box `lo..hi` grown by `margin`, with `resolution`
    /// nodes along the longest side (cubic cells). Rows are computed in parallel.
    pub fn sample(
        lo: Vector3<f64>,
        hi: Vector3<f64>,
        margin: f64,
        resolution: usize,
        f: &(dyn Fn(&Vector3<f64>) -> f64 + Sync),
    ) -> VoxelGrid {
        let lo = lo - Vector3::repeat(margin);
        let hi = hi + Vector3::repeat(margin);
        let ext = hi - lo;
        let resolution = resolution.max(2);
        let cell = ext.max() / (resolution - 1) as f64;
        let n = [
            ((ext.x / cell).ceil() as usize + 1).max(2),
            ((ext.y / cell).ceil() as usize + 1).max(2),
            ((ext.z / cell).ceil() as usize + 1).max(2),
        ];
        let mut values = vec![0f32; n[0] * n[1] * n[2]];
        values
            .par_chunks_mut(n[0])
            .enumerate()
            .for_each(|(row, out)| {
                let (j, k) = (row % n[1], row / n[1]);
                for (i, v) in out.iter_mut().enumerate() {
                    let p = lo + Vector3::new(i as f64, j as f64, k as f64) * cell;
                    *v = f(&p) as f32;
                }
            });
        VoxelGrid {
            n,
            origin: lo,
            cell,
            values,
        }
    }

    /// The box the grid covers.
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        let ext = Vector3::new(
            (self.n[0] - 1) as f64,
            (self.n[1] - 1) as f64,
            (self.n[2] - 1) as f64,
        ) * self.cell;
        (self.origin, self.origin + ext)
    }

    #[inline]
    fn at(&self, i: usize, j: usize, k: usize) -> f64 {
        f64::from(self.values[i + self.n[0] * (j + self.n[1] * k)])
    }

    /// Trilinear value and its gradient at `p`.
    #[inline]
    pub fn eval(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let inv = 1.0 / self.cell;
        let rel = (p - self.origin) * inv;
        let max = [
            (self.n[0] - 1) as f64,
            (self.n[1] - 1) as f64,
            (self.n[2] - 1) as f64,
        ];
        let c = [
            rel.x.clamp(0.0, max[0]),
            rel.y.clamp(0.0, max[1]),
            rel.z.clamp(0.0, max[2]),
        ];
        let i = (c[0] as usize).min(self.n[0] - 2);
        let j = (c[1] as usize).min(self.n[1] - 2);
        let k = (c[2] as usize).min(self.n[2] - 2);
        let (fx, fy, fz) = (c[0] - i as f64, c[1] - j as f64, c[2] - k as f64);
        let v000 = self.at(i, j, k);
        let v100 = self.at(i + 1, j, k);
        let v010 = self.at(i, j + 1, k);
        let v110 = self.at(i + 1, j + 1, k);
        let v001 = self.at(i, j, k + 1);
        let v101 = self.at(i + 1, j, k + 1);
        let v011 = self.at(i, j + 1, k + 1);
        let v111 = self.at(i + 1, j + 1, k + 1);
        let x00 = v000 + (v100 - v000) * fx;
        let x10 = v010 + (v110 - v010) * fx;
        let x01 = v001 + (v101 - v001) * fx;
        let x11 = v011 + (v111 - v011) * fx;
        let y0 = x00 + (x10 - x00) * fy;
        let y1 = x01 + (x11 - x01) * fy;
        let value = y0 + (y1 - y0) * fz;
        let gx = ((v100 - v000) * (1.0 - fy) + (v110 - v010) * fy) * (1.0 - fz)
            + ((v101 - v001) * (1.0 - fy) + (v111 - v011) * fy) * fz;
        let gy = (x10 - x00) * (1.0 - fz) + (x11 - x01) * fz;
        let gz = y1 - y0;
        let mut g = Vector3::new(gx, gy, gz) * inv;
        // Outside the box: add the distance to it.
        let outside = Vector3::new(
            (rel.x - c[0]) * self.cell,
            (rel.y - c[1]) * self.cell,
            (rel.z - c[2]) * self.cell,
        );
        let o = outside.norm();
        if o > 0.0 {
            let dir = outside / o;
            for a in 0..3 {
                if outside[a] != 0.0 {
                    g[a] = 0.0;
                }
            }
            return (value + o, g + dir);
        }
        (value, g)
    }

    /// Memory used by the values.
    pub fn bytes(&self) -> usize {
        self.values.len() * 4
    }
}
