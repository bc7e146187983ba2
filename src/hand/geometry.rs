//! Collision primitives of hand links: exact signed distances with gradients, surface
//! areas, and evenly spread surface samples (Fibonacci lattices and grids, deterministic).
//!
//! Every primitive has its own pose in its link's frame; capsules and cylinders run along
//! their local z axis, centred on the origin (URDF's convention).

use std::f64::consts::PI;

use nalgebra::{Matrix3, Vector3};

/// The shape of a primitive, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// A ball.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// Points within `radius` of the segment z in [-half_length, half_length].
    Capsule {
        /// Radius.
        radius: f64,
        /// Half the length of the segment.
        half_length: f64,
    },
    /// A solid cylinder along z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half the height.
        half_length: f64,
    },
    /// A box centred on the origin.
    Box {
        /// Half the side lengths.
        half: [f64; 3],
    },
}

/// A primitive placed in a link frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// Shape in the primitive's frame.
    pub shape: Shape,
    /// Rotation from the primitive frame to the link frame.
    pub rot: Matrix3<f64>,
    /// Position of the primitive frame in the link frame.
    pub pos: Vector3<f64>,
}

/// A surface sample: position and outward unit normal (link frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Position.
    pub pos: Vector3<f64>,
    /// Outward unit normal.
    pub normal: Vector3<f64>,
}

const GOLDEN_ANGLE: f64 = 2.399_963_229_728_653; // pi (3 - sqrt 5)

impl Shape {
    /// Signed distance (negative inside) and its gradient (unit, outward) at `p`.
    pub fn sdf(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        match *self {
            Shape::Sphere { radius } => {
                let n = p.norm();
                (n - radius, unit_or(p, n, Vector3::z()))
            }
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let q = Vector3::new(p.x, p.y, p.z - p.z.clamp(-half_length, half_length));
                let n = q.norm();
                let fallback = if p.z >= 0.0 {
                    Vector3::x()
                } else {
                    -Vector3::x()
                };
                (n - radius, unit_or(&q, n, fallback))
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                let radial = if rho > 1e-15 {
                    Vector3::new(p.x / rho, p.y / rho, 0.0)
                } else {
                    Vector3::x()
                };
                let axial = Vector3::new(0.0, 0.0, if p.z >= 0.0 { 1.0 } else { -1.0 });
                let dr = rho - radius;
                let dz = p.z.abs() - half_length;
                if dr > 0.0 && dz > 0.0 {
                    let n = (dr * dr + dz * dz).sqrt();
                    (n, (radial * dr + axial * dz) / n)
                } else if dr > dz {
                    (dr, radial)
                } else {
                    (dz, axial)
                }
            }
            Shape::Box { half } => {
                let q = [
                    p.x.abs() - half[0],
                    p.y.abs() - half[1],
                    p.z.abs() - half[2],
                ];
                let sign = [p.x.signum(), p.y.signum(), p.z.signum()];
                let outside = Vector3::new(q[0].max(0.0), q[1].max(0.0), q[2].max(0.0));
                let n = outside.norm();
                if n > 0.0 {
                    let g = Vector3::new(
                        outside.x * sign[0],
                        outside.y * sign[1],
                        outside.z * sign[2],
                    ) / n;
                    (n, g)
                } else {
                    // Inside: the nearest face.
                    let k = if q[0] >= q[1] && q[0] >= q[2] {
                        0
                    } else if q[1] >= q[2] {
                        1
                    } else {
                        2
                    };
                    let mut g = Vector3::zeros();
                    g[k] = if sign[k] == 0.0 { 1.0 } else { sign[k] };
                    (q[k], g)
                }
            }
        }
    }

    /// Surface area.
    pub fn area(&self) -> f64 {
        match *self {
            Shape::Sphere { radius } => 4.0 * PI * radius * radius,
            Shape::Capsule {
                radius,
                half_length,
            } => 4.0 * PI * radius * radius + 2.0 * PI * radius * 2.0 * half_length,
            Shape::Cylinder {
                radius,
                half_length,
            } => 2.0 * PI * radius * radius + 2.0 * PI * radius * 2.0 * half_length,
            Shape::Box { half } => {
                let [a, b, c] = half.map(|h| 2.0 * h);
                2.0 * (a * b + b * c + a * c)
            }
        }
    }

    /// Radius of a ball about the primitive origin that contains the shape.
    pub fn bounding_radius(&self) -> f64 {
        match *self {
            Shape::Sphere { radius } => radius,
            Shape::Capsule {
                radius,
                half_length,
            } => radius + half_length,
            Shape::Cylinder {
                radius,
                half_length,
            } => (radius * radius + half_length * half_length).sqrt(),
            Shape::Box { half } => {
                (half[0] * half[0] + half[1] * half[1] + half[2] * half[2]).sqrt()
            }
        }
    }

    /// `n` samples spread evenly over the surface, with outward normals.
    pub fn surface_samples(&self, n: usize) -> Vec<SurfacePoint> {
        let mut out = Vec::with_capacity(n);
        if n == 0 {
            return out;
        }
        match *self {
            Shape::Sphere { radius } => {
                for d in fibonacci_sphere(n) {
                    out.push(SurfacePoint {
                        pos: d * radius,
                        normal: d,
                    });
                }
            }
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let band = 2.0 * PI * radius * 2.0 * half_length;
                let caps = 4.0 * PI * radius * radius;
                let n_band = ((n as f64) * band / (band + caps)).round() as usize;
                let n_caps = n - n_band.min(n);
                for (i, z) in spaced(n_band, -half_length, half_length).enumerate() {
                    let (s, c) = (i as f64 * GOLDEN_ANGLE).sin_cos();
                    let normal = Vector3::new(c, s, 0.0);
                    out.push(SurfacePoint {
                        pos: normal * radius + Vector3::new(0.0, 0.0, z),
                        normal,
                    });
                }
                for d in fibonacci_sphere(n_caps) {
                    let z = if d.z >= 0.0 {
                        half_length
                    } else {
                        -half_length
                    };
                    out.push(SurfacePoint {
                        pos: d * radius + Vector3::new(0.0, 0.0, z),
                        normal: d,
                    });
                }
            }
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let side = 2.0 * PI * radius * 2.0 * half_length;
                let cap = PI * radius * radius;
                let n_side = ((n as f64) * side / (side + 2.0 * cap)).round() as usize;
                let n_side = n_side.min(n);
                let n_top = (n - n_side) / 2;
                let n_bottom = n - n_side - n_top;
                for (i, z) in spaced(n_side, -half_length, half_length).enumerate() {
                    let (s, c) = (i as f64 * GOLDEN_ANGLE).sin_cos();
                    let normal = Vector3::new(c, s, 0.0);
                    out.push(SurfacePoint {
                        pos: normal * radius + Vector3::new(0.0, 0.0, z),
                        normal,
                    });
                }
                for (count, z) in [(n_top, half_length), (n_bottom, -half_length)] {
                    let normal = Vector3::new(0.0, 0.0, z.signum());
                    for (x, y) in sunflower_disk(count, radius) {
                        out.push(SurfacePoint {
                            pos: Vector3::new(x, y, z),
                            normal,
                        });
                    }
                }
            }
            Shape::Box { half } => {
                // Faces in pairs (+x/-x, +y/-y, +z/-z), points in proportion to area.
                let faces: [(usize, f64); 6] = [
                    (0, 1.0),
                    (0, -1.0),
                    (1, 1.0),
                    (1, -1.0),
                    (2, 1.0),
                    (2, -1.0),
                ];
                let areas: Vec<f64> = faces
                    .iter()
                    .map(|(axis, _)| {
                        let (u, v) = other_axes(*axis);
                        4.0 * half[u] * half[v]
                    })
                    .collect();
                for ((axis, sign), count) in faces.iter().zip(apportion(n, &areas)) {
                    out.extend(box_face_grid(&half, *axis, *sign, count));
                }
            }
        }
        out
    }
}

impl Primitive {
    /// Signed distance and gradient at a point given in the link frame.
    pub fn sdf_link(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let local = self.rot.transpose() * (p - self.pos);
        let (d, g) = self.shape.sdf(&local);
        (d, self.rot * g)
    }

    /// Surface samples in the link frame.
    pub fn surface_samples_link(&self, n: usize) -> Vec<SurfacePoint> {
        self.shape
            .surface_samples(n)
            .into_iter()
            .map(|s| SurfacePoint {
                pos: self.rot * s.pos + self.pos,
                normal: self.rot * s.normal,
            })
            .collect()
    }
}

fn unit_or(v: &Vector3<f64>, n: f64, fallback: Vector3<f64>) -> Vector3<f64> {
    if n > 1e-15 { v / n } else { fallback }
}

fn other_axes(axis: usize) -> (usize, usize) {
    match axis {
        0 => (1, 2),
        1 => (0, 2),
        _ => (0, 1),
    }
}

/// `n` values spread over [lo, hi], at cell centres.
fn spaced(n: usize, lo: f64, hi: f64) -> impl Iterator<Item = f64> {
    (0..n).map(move |i| lo + (hi - lo) * (i as f64 + 0.5) / n as f64)
}

/// `n` unit vectors spread evenly over the sphere (Fibonacci lattice).
pub fn fibonacci_sphere(n: usize) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let (s, c) = (i as f64 * GOLDEN_ANGLE).sin_cos();
            Vector3::new(r * c, r * s, z)
        })
        .collect()
}

/// `n` points spread evenly over a disk of radius `r` (Vogel's sunflower).
fn sunflower_disk(n: usize, r: f64) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let rho = r * ((i as f64 + 0.5) / n as f64).sqrt();
            let (s, c) = (i as f64 * GOLDEN_ANGLE).sin_cos();
            (rho * c, rho * s)
        })
        .collect()
}

/// A near-square grid of `n` points on one face of a box.
pub(crate) fn box_face_grid(
    half: &[f64; 3],
    axis: usize,
    sign: f64,
    n: usize,
) -> Vec<SurfacePoint> {
    let (u, v) = other_axes(axis);
    let (wu, wv) = (2.0 * half[u], 2.0 * half[v]);
    let mut out = Vec::with_capacity(n);
    if n == 0 {
        return out;
    }
    // cols x rows >= n with cells close to square; the last row is centred if short.
    let cols = ((n as f64 * wu / wv).sqrt().round() as usize).clamp(1, n);
    let rows = n.div_ceil(cols);
    let mut normal = Vector3::zeros();
    normal[axis] = sign;
    for r in 0..rows {
        let in_row = if r + 1 == rows { n - cols * r } else { cols };
        for c in 0..in_row {
            let mut p = Vector3::zeros();
            p[axis] = sign * half[axis];
            p[u] = -half[u] + wu * (c as f64 + 0.5) / in_row as f64;
            p[v] = -half[v] + wv * (r as f64 + 0.5) / rows as f64;
            out.push(SurfacePoint { pos: p, normal });
        }
    }
    out
}

/// Splits `n` in proportion to `weights` (largest remainders), summing exactly to `n`.
pub fn apportion(n: usize, weights: &[f64]) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    if weights.is_empty() || total <= 0.0 {
        return vec![0; weights.len()];
    }
    let exact: Vec<f64> = weights.iter().map(|w| n as f64 * w / total).collect();
    let mut counts: Vec<usize> = exact.iter().map(|e| e.floor() as usize).collect();
    let mut left = n - counts.iter().sum::<usize>();
    let mut order: Vec<usize> = (0..weights.len()).collect();
    order.sort_by(|&a, &b| {
        let ra = exact[a] - exact[a].floor();
        let rb = exact[b] - exact[b].floor();
        rb.total_cmp(&ra).then(a.cmp(&b))
    });
    for &i in order.iter().cycle() {
        if left == 0 {
            break;
        }
        counts[i] += 1;
        left -= 1;
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shapes() -> Vec<Shape> {
        vec![
            Shape::Sphere { radius: 0.02 },
            Shape::Capsule {
                radius: 0.01,
                half_length: 0.02,
            },
            Shape::Cylinder {
                radius: 0.015,
                half_length: 0.03,
            },
            Shape::Box {
                half: [0.03, 0.01, 0.05],
            },
        ]
    }

    #[test]
    fn samples_lie_on_the_surface_with_outward_normals() {
        for s in shapes() {
            let pts = s.surface_samples(300);
            assert_eq!(pts.len(), 300, "{s:?}");
            for p in pts {
                let (d, g) = s.sdf(&p.pos);
                assert!(d.abs() < 1e-12, "{s:?}: {d}");
                let (out, _) = s.sdf(&(p.pos + p.normal * 1e-4));
                assert!((out - 1e-4).abs() < 1e-9, "{s:?}: normal points out");
                assert!((p.normal.norm() - 1.0).abs() < 1e-12);
                let _ = g;
            }
        }
    }

    #[test]
    fn sdf_gradients_match_finite_differences() {
        let mut rng = crate::math::Rng::new(3);
        for s in shapes() {
            for _ in 0..200 {
                let p = Vector3::new(
                    rng.range(-0.06, 0.06),
                    rng.range(-0.06, 0.06),
                    rng.range(-0.06, 0.06),
                );
                let (_, g) = s.sdf(&p);
                let h = 1e-7;
                for k in 0..3 {
                    let mut pp = p;
                    pp[k] += h;
                    let mut pm = p;
                    pm[k] -= h;
                    let fd = (s.sdf(&pp).0 - s.sdf(&pm).0) / (2.0 * h);
                    assert!((fd - g[k]).abs() < 1e-5, "{s:?} at {p:?}: {fd} vs {}", g[k]);
                }
            }
        }
    }

    #[test]
    fn apportion_sums_exactly() {
        assert_eq!(apportion(10, &[1.0, 1.0, 1.0]), [4, 3, 3]);
        assert_eq!(apportion(7, &[0.0, 2.0]), [0, 7]);
        assert_eq!(
            apportion(1500, &[0.3, 0.2, 0.5]).iter().sum::<usize>(),
            1500
        );
    }
}
