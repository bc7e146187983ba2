//! Triangle meshes of what the project otherwise knows only as signed distances: hand
//! collision primitives (spheres, capsules, cylinders, boxes) tessellated directly, and any
//! object surface extracted from its distance field by surface nets (one vertex per cell
//! the surface crosses, one quad per crossed grid edge), with normals from the distance
//! gradient. The renderer and the glTF export both draw these.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};

use crate::hand::{Primitive, Shape};

/// An indexed triangle mesh with per-vertex normals.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals.
    pub normals: Vec<[f32; 3]>,
    /// Triangles, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    fn push(&mut self, p: Vector3<f64>, n: Vector3<f64>) -> u32 {
        let k = self.positions.len() as u32;
        self.positions.push([p.x as f32, p.y as f32, p.z as f32]);
        let n = n.try_normalize(1e-12).unwrap_or(Vector3::z());
        self.normals.push([n.x as f32, n.y as f32, n.z as f32]);
        k
    }

    /// Appends `other`.
    pub fn append(&mut self, other: &Mesh) {
        let base = self.positions.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.triangles
            .extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
    }

    /// The mesh moved by `rot`, then `pos`.
    pub fn transformed(&self, rot: &Matrix3<f64>, pos: &Vector3<f64>) -> Mesh {
        let f = |v: &[f32; 3]| Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]));
        let to = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        Mesh {
            positions: self
                .positions
                .iter()
                .map(|p| to(rot * f(p) + pos))
                .collect(),
            normals: self.normals.iter().map(|n| to(rot * f(n))).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Smallest and largest coordinates (zeros for an empty mesh).
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        if self.positions.is_empty() {
            return ([0.0; 3], [0.0; 3]);
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &self.positions {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        (lo, hi)
    }
}

/// Segments around a round primitive, and rings over a half sphere.
const SEGMENTS: usize = 20;
const RINGS: usize = 8;

/// A primitive tessellated in its link's frame.
pub fn primitive_mesh(p: &Primitive) -> Mesh {
    shape_mesh(&p.shape).transformed(&p.rot, &p.pos)
}

/// A shape tessellated in its own frame (round shapes along z, centred on the origin).
pub fn shape_mesh(shape: &Shape) -> Mesh {
    match *shape {
        Shape::Sphere { radius } => capsule(radius, 0.0),
        Shape::Capsule {
            radius,
            half_length,
        } => capsule(radius, half_length),
        Shape::Cylinder {
            radius,
            half_length,
        } => cylinder(radius, half_length),
        Shape::Box { half } => cuboid(half),
    }
}

/// Two half spheres joined by a tube of length `2 h` (a sphere for `h = 0`).
fn capsule(r: f64, h: f64) -> Mesh {
    let mut m = Mesh::default();
    // Rings from the south pole to the north pole; the equator ring is doubled (one for
    // each half) so the tube between them is a band of quads.
    let mut rings: Vec<(f64, f64)> = Vec::new(); // (polar angle, z offset)
    for i in 0..=RINGS {
        rings.push((PI - (i as f64) * PI / 2.0 / RINGS as f64, -h));
    }
    for i in 0..=RINGS {
        rings.push((PI / 2.0 - (i as f64) * PI / 2.0 / RINGS as f64, h));
    }
    let mut index = Vec::new();
    for (theta, dz) in &rings {
        let row: Vec<u32> = (0..SEGMENTS)
            .map(|s| {
                let phi = 2.0 * PI * s as f64 / SEGMENTS as f64;
                let n = Vector3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                m.push(n * r + Vector3::new(0.0, 0.0, *dz), n)
            })
            .collect();
        index.push(row);
    }
    for w in index.windows(2) {
        band(&mut m, &w[0], &w[1]);
    }
    m
}

/// Quads between two rings of equal size (`a` below `b`, counter-clockwise about +z).
fn band(m: &mut Mesh, a: &[u32], b: &[u32]) {
    let n = a.len();
    for s in 0..n {
        let t = (s + 1) % n;
        m.triangles.push([a[s], a[t], b[t]]);
        m.triangles.push([a[s], b[t], b[s]]);
    }
}

fn cylinder(r: f64, h: f64) -> Mesh {
    let mut m = Mesh::default();
    let ring = |m: &mut Mesh, z: f64, normal: Option<Vector3<f64>>| -> Vec<u32> {
        (0..SEGMENTS)
            .map(|s| {
                let phi = 2.0 * PI * s as f64 / SEGMENTS as f64;
                let radial = Vector3::new(phi.cos(), phi.sin(), 0.0);
                m.push(
                    radial * r + Vector3::new(0.0, 0.0, z),
                    normal.unwrap_or(radial),
                )
            })
            .collect()
    };
    let lo = ring(&mut m, -h, None);
    let hi = ring(&mut m, h, None);
    band(&mut m, &lo, &hi);
    for (z, sign) in [(-h, -1.0), (h, 1.0)] {
        let n = Vector3::new(0.0, 0.0, sign);
        let rim = ring(&mut m, z, Some(n));
        let c = m.push(Vector3::new(0.0, 0.0, z), n);
        for s in 0..SEGMENTS {
            let t = (s + 1) % SEGMENTS;
            if sign > 0.0 {
                m.triangles.push([c, rim[s], rim[t]]);
            } else {
                m.triangles.push([c, rim[t], rim[s]]);
            }
        }
    }
    m
}

fn cuboid(half: [f64; 3]) -> Mesh {
    let mut m = Mesh::default();
    for axis in 0..3 {
        for sign in [-1.0, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let mut n = Vector3::zeros();
            n[axis] = sign;
            let corner = |a: f64, b: f64| {
                let mut p = Vector3::zeros();
                p[axis] = sign * half[axis];
                p[u] = a * half[u];
                p[v] = b * half[v];
                p
            };
            let k = [
                m.push(corner(-1.0, -1.0), n),
                m.push(corner(1.0, -1.0), n),
                m.push(corner(1.0, 1.0), n),
                m.push(corner(-1.0, 1.0), n),
            ];
            // (u, v, axis) is right-handed, so this winding faces +axis; flip for -axis.
            if sign > 0.0 {
                m.triangles.push([k[0], k[1], k[2]]);
                m.triangles.push([k[0], k[2], k[3]]);
            } else {
                m.triangles.push([k[0], k[2], k[1]]);
                m.triangles.push([k[0], k[3], k[2]]);
            }
        }
    }
    m
}

/// A signed distance with its gradient at a point.
pub type DistanceFn<'a> = dyn Fn(&Vector3<f64>) -> (f64, Vector3<f64>) + Sync + 'a;

/// The zero level set of `sdf` (negative inside) over the box `lo..hi`, sampled with cubic
/// cells of side `cell`, by surface nets. `sdf` returns the distance and its gradient.
/// Triangles face the increasing distance (outwards).
pub fn sdf_mesh(sdf: &DistanceFn, lo: Vector3<f64>, hi: Vector3<f64>, cell: f64) -> Mesh {
    let n: [usize; 3] = std::array::from_fn(|a| ((hi[a] - lo[a]) / cell).ceil() as usize + 1);
    let node =
        |i: usize, j: usize, k: usize| lo + Vector3::new(i as f64, j as f64, k as f64) * cell;
    let at = |i: usize, j: usize, k: usize| i + n[0] * (j + n[1] * k);
    let values: Vec<f64> = {
        use rayon::prelude::*;
        (0..n[0] * n[1] * n[2])
            .into_par_iter()
            .map(|x| {
                let (i, j, k) = (x % n[0], (x / n[0]) % n[1], x / (n[0] * n[1]));
                sdf(&node(i, j, k)).0
            })
            .collect()
    };
    let mut m = Mesh::default();
    // One vertex per crossed cell: the mean of its edges' crossings, pulled onto the surface.
    let cells = [n[0] - 1, n[1] - 1, n[2] - 1];
    let cell_at = |i: usize, j: usize, k: usize| i + cells[0] * (j + cells[1] * k);
    let mut vertex = vec![u32::MAX; cells[0] * cells[1] * cells[2]];
    const EDGES: [([usize; 3], [usize; 3]); 12] = [
        ([0, 0, 0], [1, 0, 0]),
        ([0, 1, 0], [1, 1, 0]),
        ([0, 0, 1], [1, 0, 1]),
        ([0, 1, 1], [1, 1, 1]),
        ([0, 0, 0], [0, 1, 0]),
        ([1, 0, 0], [1, 1, 0]),
        ([0, 0, 1], [0, 1, 1]),
        ([1, 0, 1], [1, 1, 1]),
        ([0, 0, 0], [0, 0, 1]),
        ([1, 0, 0], [1, 0, 1]),
        ([0, 1, 0], [0, 1, 1]),
        ([1, 1, 0], [1, 1, 1]),
    ];
    for k in 0..cells[2] {
        for j in 0..cells[1] {
            for i in 0..cells[0] {
                let mut sum = Vector3::zeros();
                let mut count = 0;
                for (a, b) in EDGES {
                    let va = values[at(i + a[0], j + a[1], k + a[2])];
                    let vb = values[at(i + b[0], j + b[1], k + b[2])];
                    if (va < 0.0) != (vb < 0.0) {
                        let t = va / (va - vb);
                        let pa = node(i + a[0], j + a[1], k + a[2]);
                        let pb = node(i + b[0], j + b[1], k + b[2]);
                        sum += pa + (pb - pa) * t;
                        count += 1;
                    }
                }
                if count == 0 {
                    continue;
                }
                let mut p = sum / count as f64;
                let (d, g) = sdf(&p);
                if g.norm() > 0.5 && d.abs() < cell {
                    p -= g * (d / g.norm_squared());
                }
                let (_, g) = sdf(&p);
                vertex[cell_at(i, j, k)] = m.push(p, g);
            }
        }
    }
    // One quad per crossed grid edge, joining the four cells around it.
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let v0 = values[at(i, j, k)];
                for axis in 0..3 {
                    let mut e = [i, j, k];
                    e[axis] += 1;
                    if e[axis] >= n[axis] {
                        continue;
                    }
                    let v1 = values[at(e[0], e[1], e[2])];
                    if (v0 < 0.0) == (v1 < 0.0) {
                        continue;
                    }
                    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                    let c = [i, j, k];
                    if c[u] == 0 || c[v] == 0 || c[u] > cells[u] || c[v] > cells[v] {
                        continue;
                    }
                    let around = |du: usize, dv: usize| {
                        let mut x = c;
                        x[u] -= du;
                        x[v] -= dv;
                        if x[u] >= cells[u] || x[v] >= cells[v] || x[axis] >= cells[axis] {
                            return u32::MAX;
                        }
                        vertex[cell_at(x[0], x[1], x[2])]
                    };
                    let q = [around(1, 1), around(0, 1), around(0, 0), around(1, 0)];
                    if q.contains(&u32::MAX) {
                        continue;
                    }
                    // Counter-clockwise about +axis; outward is towards the positive end.
                    let quad = if v0 < 0.0 {
                        [q[0], q[1], q[2], q[3]]
                    } else {
                        [q[0], q[3], q[2], q[1]]
                    };
                    m.triangles.push([quad[0], quad[1], quad[2]]);
                    m.triangles.push([quad[0], quad[2], quad[3]]);
                }
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    fn volume(m: &Mesh) -> f64 {
        // Divergence theorem: closed, outward-facing meshes give their positive volume.
        m.triangles
            .iter()
            .map(|t| {
                let p = t.map(|i| {
                    let v = m.positions[i as usize];
                    Vector3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2]))
                });
                p[0].dot(&p[1].cross(&p[2])) / 6.0
            })
            .sum()
    }

    #[test]
    fn primitives_are_closed_and_face_outwards() {
        let cases = [
            (Shape::Sphere { radius: 0.01 }, 4.0 / 3.0 * PI * 1e-6),
            (
                Shape::Capsule {
                    radius: 0.01,
                    half_length: 0.02,
                },
                4.0 / 3.0 * PI * 1e-6 + PI * 1e-4 * 0.04,
            ),
            (
                Shape::Cylinder {
                    radius: 0.01,
                    half_length: 0.02,
                },
                PI * 1e-4 * 0.04,
            ),
            (
                Shape::Box {
                    half: [0.01, 0.02, 0.03],
                },
                0.02 * 0.04 * 0.06,
            ),
        ];
        for (shape, exact) in cases {
            let v = volume(&shape_mesh(&shape));
            assert!(
                (v - exact).abs() < 0.04 * exact,
                "{shape:?}: {v} vs {exact}"
            );
        }
    }

    #[test]
    fn surface_nets_of_a_ball_lie_on_it_and_enclose_its_volume() {
        let r = 0.05;
        let ball = |p: &Vector3<f64>| (p.norm() - r, p.normalize());
        let m = sdf_mesh(&ball, Vector3::repeat(-0.06), Vector3::repeat(0.06), 0.004);
        assert!(m.triangles.len() > 1000);
        for p in &m.positions {
            let d = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])).norm() - r;
            assert!(d.abs() < 2e-4, "vertex off the surface by {d}");
        }
        let exact = 4.0 / 3.0 * PI * r * r * r;
        let v = volume(&m);
        assert!((v - exact).abs() < 0.02 * exact, "{v} vs {exact}");
    }
}
