//! Analytic shapes with signed distances and their gradients, and composites of them.
//!
//! Exact: sphere, box, rounded box, cylinder, capsule, torus, cone (any capped cone).
//! Approximate: ellipsoid (Quilez's k0 (k0 - 1) / k1 bound, exact on the surface and in
//! sign), superquadric (radial distance to the surface, exact in sign and for spheres).
//! Composites: union (min), smooth union (polynomial smooth min of width k), rigid
//! transform and uniform scale, all with exact gradients of the value they return.
//! Every shape is centred on its own origin; the axis of revolution is z.

use std::sync::Arc;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::sdf::VoxelGrid;

/// A shape as written in pipeline files and stored in the objects table (metres, radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeSpec {
    /// A ball.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// A box.
    Box {
        /// Half side lengths.
        half_extents: [f64; 3],
    },
    /// A box with rounded edges; `half_extents` include the rounding.
    RoundedBox {
        /// Half side lengths.
        half_extents: [f64; 3],
        /// Edge radius.
        radius: f64,
    },
    /// A cylinder along z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Height.
        height: f64,
    },
    /// A capsule along z: `length` is the straight part.
    Capsule {
        /// Radius.
        radius: f64,
        /// Length of the segment.
        length: f64,
    },
    /// An ellipsoid.
    Ellipsoid {
        /// Semi-axes.
        radii: [f64; 3],
    },
    /// A torus about z.
    Torus {
        /// Distance from the centre to the tube's centre line.
        major: f64,
        /// Tube radius.
        minor: f64,
    },
    /// A capped cone along z: `radius` at z = -height/2, `top_radius` at +height/2.
    Cone {
        /// Base radius.
        radius: f64,
        /// Height.
        height: f64,
        /// Top radius (0 for a pointed cone).
        #[serde(default)]
        top_radius: f64,
    },
    /// A superquadric |x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1.
    Superquadric {
        /// Semi-axes.
        radii: [f64; 3],
        /// North-south exponent.
        e1: f64,
        /// East-west exponent.
        e2: f64,
    },
    /// Several shapes together.
    Union {
        /// The parts.
        parts: Vec<ShapeSpec>,
    },
    /// Several shapes blended with width `k`.
    SmoothUnion {
        /// The parts.
        parts: Vec<ShapeSpec>,
        /// Blend width (m).
        k: f64,
    },
    /// A shape moved: rotated by roll-pitch-yaw, then translated.
    Transform {
        /// Translation.
        #[serde(default)]
        xyz: [f64; 3],
        /// Roll, pitch, yaw (URDF convention).
        #[serde(default)]
        rpy: [f64; 3],
        /// The shape.
        shape: Box<ShapeSpec>,
    },
    /// A shape scaled uniformly.
    Scale {
        /// Factor.
        factor: f64,
        /// The shape.
        shape: Box<ShapeSpec>,
    },
    /// A triangle mesh (OBJ or STL), as a signed-distance grid.
    Mesh {
        /// The file.
        path: String,
        /// Scale applied to the file's coordinates.
        #[serde(default = "one")]
        scale: f64,
    },
}

fn one() -> f64 {
    1.0
}

/// A compiled shape: evaluates signed distance and gradient.
#[derive(Debug, Clone)]
pub enum Sdf {
    /// Ball.
    Sphere(f64),
    /// Box by half extents.
    Box([f64; 3]),
    /// Rounded box: inner half extents and radius.
    RoundedBox([f64; 3], f64),
    /// Cylinder: radius, half height.
    Cylinder(f64, f64),
    /// Capsule: radius, half length.
    Capsule(f64, f64),
    /// Ellipsoid radii.
    Ellipsoid([f64; 3]),
    /// Torus: major, minor.
    Torus(f64, f64),
    /// Capped cone: bottom radius, top radius, half height.
    Cone(f64, f64, f64),
    /// Superquadric: radii, e1, e2.
    Superquadric([f64; 3], f64, f64),
    /// Union of parts.
    Union(Vec<Sdf>),
    /// Smooth union of parts with width k.
    SmoothUnion(Vec<Sdf>, f64),
    /// Rigid transform (rotation shape->parent, translation).
    Transform(Matrix3<f64>, Vector3<f64>, Box<Sdf>),
    /// Uniform scale.
    Scale(f64, Box<Sdf>),
    /// A sampled grid.
    Grid(Arc<VoxelGrid>),
}

impl Sdf {
    /// Signed distance (negative inside) and gradient at `p`.
    pub fn eval(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        match self {
            Sdf::Sphere(r) => {
                let n = p.norm();
                (n - r, unit_or(p, n, Vector3::z()))
            }
            Sdf::Box(h) => box_sdf(p, h),
            Sdf::RoundedBox(h, r) => {
                let (d, g) = box_sdf(p, h);
                (d - r, g)
            }
            Sdf::Cylinder(r, h) => revolved(p, |rho, z| cylinder_2d(rho, z, *r, *h)),
            Sdf::Capsule(r, h) => {
                let q = Vector3::new(p.x, p.y, p.z - p.z.clamp(-h, *h));
                let n = q.norm();
                (n - r, unit_or(&q, n, Vector3::x()))
            }
            Sdf::Ellipsoid(r) => ellipsoid(p, r),
            Sdf::Torus(major, minor) => revolved(p, |rho, z| {
                let (a, b) = (rho - major, z);
                let n = (a * a + b * b).sqrt();
                if n > 1e-15 {
                    (n - minor, a / n, b / n)
                } else {
                    (-minor, 1.0, 0.0)
                }
            }),
            Sdf::Cone(r1, r2, h) => revolved(p, |rho, z| cone_2d(rho, z, *r1, *r2, *h)),
            Sdf::Superquadric(r, e1, e2) => superquadric(p, r, *e1, *e2),
            Sdf::Union(parts) => {
                let mut best = (f64::INFINITY, Vector3::z());
                for s in parts {
                    let v = s.eval(p);
                    if v.0 < best.0 {
                        best = v;
                    }
                }
                best
            }
            Sdf::SmoothUnion(parts, k) => {
                let mut acc = parts[0].eval(p);
                for s in &parts[1..] {
                    let b = s.eval(p);
                    acc = smooth_min(acc, b, *k);
                }
                acc
            }
            Sdf::Transform(rot, pos, inner) => {
                let local = rot.transpose() * (p - pos);
                let (d, g) = inner.eval(&local);
                (d, rot * g)
            }
            Sdf::Scale(s, inner) => {
                let (d, g) = inner.eval(&(p / *s));
                (d * s, g)
            }
            Sdf::Grid(grid) => grid.eval(p),
        }
    }

    /// Signed distance only.
    #[inline]
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        self.eval(p).0
    }

    /// The step for derivatives of the gradient by central differences: tiny for analytic
    /// shapes, half a cell for grids (whose gradient jumps between cells).
    pub fn hvp_eps(&self) -> f64 {
        match self {
            Sdf::Grid(g) => 0.5 * g.cell,
            Sdf::Union(parts) | Sdf::SmoothUnion(parts, _) => {
                parts.iter().map(Sdf::hvp_eps).fold(1e-6, f64::max)
            }
            Sdf::Transform(_, _, inner) => inner.hvp_eps(),
            Sdf::Scale(s, inner) => s * inner.hvp_eps(),
            _ => 1e-6,
        }
    }

    /// An axis-aligned box (min, max) that contains the shape.
    pub fn bounds(&self) -> (Vector3<f64>, Vector3<f64>) {
        let cube = |h: f64| (Vector3::repeat(-h), Vector3::repeat(h));
        match self {
            Sdf::Sphere(r) => cube(*r),
            Sdf::Box(h) => (-Vector3::from(*h), Vector3::from(*h)),
            Sdf::RoundedBox(h, r) => {
                let e = Vector3::from(*h) + Vector3::repeat(*r);
                (-e, e)
            }
            Sdf::Cylinder(r, h) => (Vector3::new(-r, -r, -h), Vector3::new(*r, *r, *h)),
            Sdf::Capsule(r, h) => (Vector3::new(-r, -r, -h - r), Vector3::new(*r, *r, h + r)),
            Sdf::Ellipsoid(r) => (-Vector3::from(*r), Vector3::from(*r)),
            Sdf::Torus(a, b) => {
                let e = Vector3::new(a + b, a + b, *b);
                (-e, e)
            }
            Sdf::Cone(r1, r2, h) => {
                let r = r1.max(*r2);
                (Vector3::new(-r, -r, -h), Vector3::new(r, r, *h))
            }
            Sdf::Superquadric(r, ..) => (-Vector3::from(*r), Vector3::from(*r)),
            Sdf::Union(parts) | Sdf::SmoothUnion(parts, _) => {
                let mut lo = Vector3::repeat(f64::INFINITY);
                let mut hi = Vector3::repeat(f64::NEG_INFINITY);
                for s in parts {
                    let (a, b) = s.bounds();
                    lo = lo.inf(&a);
                    hi = hi.sup(&b);
                }
                if let Sdf::SmoothUnion(_, k) = self {
                    // The blend can only add material within k of the parts.
                    lo -= Vector3::repeat(*k);
                    hi += Vector3::repeat(*k);
                }
                (lo, hi)
            }
            Sdf::Transform(rot, pos, inner) => {
                let (a, b) = inner.bounds();
                let mut lo = Vector3::repeat(f64::INFINITY);
                let mut hi = Vector3::repeat(f64::NEG_INFINITY);
                for i in 0..8 {
                    let c = Vector3::new(
                        if i & 1 == 0 { a.x } else { b.x },
                        if i & 2 == 0 { a.y } else { b.y },
                        if i & 4 == 0 { a.z } else { b.z },
                    );
                    let w = rot * c + pos;
                    lo = lo.inf(&w);
                    hi = hi.sup(&w);
                }
                (lo, hi)
            }
            Sdf::Scale(s, inner) => {
                let (a, b) = inner.bounds();
                (a * *s, b * *s)
            }
            Sdf::Grid(g) => g.bounds(),
        }
    }
}

#[inline]
fn unit_or(v: &Vector3<f64>, n: f64, fallback: Vector3<f64>) -> Vector3<f64> {
    if n > 1e-15 { v / n } else { fallback }
}

fn box_sdf(p: &Vector3<f64>, h: &[f64; 3]) -> (f64, Vector3<f64>) {
    let q = [p.x.abs() - h[0], p.y.abs() - h[1], p.z.abs() - h[2]];
    let s = [sign(p.x), sign(p.y), sign(p.z)];
    let o = Vector3::new(q[0].max(0.0), q[1].max(0.0), q[2].max(0.0));
    let n = o.norm();
    if n > 0.0 {
        (n, Vector3::new(o.x * s[0], o.y * s[1], o.z * s[2]) / n)
    } else {
        let k = if q[0] >= q[1] && q[0] >= q[2] {
            0
        } else if q[1] >= q[2] {
            1
        } else {
            2
        };
        let mut g = Vector3::zeros();
        g[k] = s[k];
        (q[k], g)
    }
}

#[inline]
fn sign(x: f64) -> f64 {
    if x >= 0.0 { 1.0 } else { -1.0 }
}

/// A shape of revolution about z from its 2-D distance in (rho, z), rho >= 0; `f` returns
/// (distance, d/drho, d/dz).
#[inline]
fn revolved(p: &Vector3<f64>, f: impl Fn(f64, f64) -> (f64, f64, f64)) -> (f64, Vector3<f64>) {
    let rho = (p.x * p.x + p.y * p.y).sqrt();
    let (d, gr, gz) = f(rho, p.z);
    let (cx, cy) = if rho > 1e-15 {
        (p.x / rho, p.y / rho)
    } else {
        (1.0, 0.0)
    };
    (d, Vector3::new(gr * cx, gr * cy, gz))
}

fn cylinder_2d(rho: f64, z: f64, r: f64, h: f64) -> (f64, f64, f64) {
    let dr = rho - r;
    let dz = z.abs() - h;
    let sz = sign(z);
    if dr > 0.0 && dz > 0.0 {
        let n = (dr * dr + dz * dz).sqrt();
        (n, dr / n, sz * dz / n)
    } else if dr > dz {
        (dr, 1.0, 0.0)
    } else {
        (dz, 0.0, sz)
    }
}

/// Distance from (x, y) to the segment a-b, the closest point's offset (x - c).
#[inline]
fn segment_offset(x: f64, y: f64, ax: f64, ay: f64, bx: f64, by: f64) -> (f64, f64) {
    let (ex, ey) = (bx - ax, by - ay);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 {
        (((x - ax) * ex + (y - ay) * ey) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (x - (ax + t * ex), y - (ay + t * ey))
}

/// The capped cone in (rho, z): the trapezoid (0,-h) (r1,-h) (r2,h) (0,h) without its axis side.
fn cone_2d(rho: f64, z: f64, r1: f64, r2: f64, h: f64) -> (f64, f64, f64) {
    // The three boundary edges: bottom, side, top.
    let edges = [(0.0, -h, r1, -h), (r1, -h, r2, h), (r2, h, 0.0, h)];
    let mut best = (f64::INFINITY, 0.0, 0.0);
    for (ax, ay, bx, by) in edges {
        let (ox, oy) = segment_offset(rho, z, ax, ay, bx, by);
        let n2 = ox * ox + oy * oy;
        if n2 < best.0 {
            best = (n2, ox, oy);
        }
    }
    let n = best.0.sqrt();
    // Inside: between the caps and left of the side (rho below the side's radius at z).
    let side_r = r1 + (r2 - r1) * (z + h) / (2.0 * h);
    let inside = z.abs() <= h && rho <= side_r;
    if n < 1e-15 {
        // On the boundary: use the side's outward normal.
        let (nx, ny) = (2.0 * h, r1 - r2);
        let l = (nx * nx + ny * ny).sqrt();
        return (0.0, nx / l, ny / l);
    }
    let (gx, gy) = (best.1 / n, best.2 / n);
    if inside { (-n, -gx, -gy) } else { (n, gx, gy) }
}

/// Quilez's ellipsoid bound k0 (k0 - 1) / k1 with k0 = |p / r|, k1 = |p / r^2|, and its
/// exact derivative.
#[inline]
fn ellipsoid(p: &Vector3<f64>, r: &[f64; 3]) -> (f64, Vector3<f64>) {
    let inv = [1.0 / r[0], 1.0 / r[1], 1.0 / r[2]];
    let w = [p.x * inv[0], p.y * inv[1], p.z * inv[2]];
    let u = [w[0] * inv[0], w[1] * inv[1], w[2] * inv[2]];
    let k0 = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let k1 = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
    if k1 < 1e-12 {
        let m = r[0].min(r[1]).min(r[2]);
        let axis = if m == r[0] {
            Vector3::x()
        } else if m == r[1] {
            Vector3::y()
        } else {
            Vector3::z()
        };
        return (-m, axis);
    }
    let (ik0, ik1) = (1.0 / k0, 1.0 / k1);
    let d = k0 * (k0 - 1.0) * ik1;
    // dk0/dp_i = w_i / (k0 r_i), dk1/dp_i = u_i / (k1 r_i^2);
    // dd = ((2 k0 - 1) dk0 k1 - k0 (k0 - 1) dk1) / k1^2
    let a = (2.0 * k0 - 1.0) * ik0 * ik1;
    let b = k0 * (k0 - 1.0) * ik1 * ik1 * ik1;
    let g = Vector3::new(
        (a * w[0] - b * u[0] * inv[0]) * inv[0],
        (a * w[1] - b * u[1] * inv[1]) * inv[1],
        (a * w[2] - b * u[2] * inv[2]) * inv[2],
    );
    (d, g)
}

/// The superquadric inside-outside function F (F = 1 on the surface) and its gradient.
fn superquadric_f(p: &Vector3<f64>, r: &[f64; 3], e1: f64, e2: f64) -> (f64, Vector3<f64>) {
    let ax = (p.x / r[0]).abs().max(1e-300);
    let ay = (p.y / r[1]).abs().max(1e-300);
    let az = (p.z / r[2]).abs().max(1e-300);
    let (m, n) = (2.0 / e2, 2.0 / e1);
    let xy = ax.powf(m) + ay.powf(m);
    let a = xy.powf(e2 / e1);
    let f = a + az.powf(n);
    // dA/dx = (e2/e1) xy^(e2/e1 - 1) * m ax^(m-1) sign(x) / r0 = n xy^(e2/e1 - 1) ax^(m-1) ...
    let c = if xy > 0.0 {
        n * xy.powf(e2 / e1 - 1.0)
    } else {
        0.0
    };
    let g = Vector3::new(
        c * ax.powf(m - 1.0) * sign(p.x) / r[0],
        c * ay.powf(m - 1.0) * sign(p.y) / r[1],
        n * az.powf(n - 1.0) * sign(p.z) / r[2],
    );
    (f, g)
}

/// Radial distance to a superquadric: the surface point on the ray from the centre is
/// p F^(-e1/2), so d = |p| (1 - F^(-e1/2)).
fn superquadric(p: &Vector3<f64>, r: &[f64; 3], e1: f64, e2: f64) -> (f64, Vector3<f64>) {
    let n = p.norm();
    if n < 1e-12 {
        let m = r[0].min(r[1]).min(r[2]);
        return (-m, Vector3::z());
    }
    let (f, gf) = superquadric_f(p, r, e1, e2);
    let s = f.powf(-0.5 * e1);
    let d = n * (1.0 - s);
    // d(s)/dp = -e1/2 F^(-e1/2 - 1) dF/dp
    let ds = gf * (-0.5 * e1 * s / f);
    let g = p / n * (1.0 - s) - ds * n;
    (d, g)
}

/// Polynomial smooth minimum of two (value, gradient) pairs.
#[inline]
fn smooth_min(a: (f64, Vector3<f64>), b: (f64, Vector3<f64>), k: f64) -> (f64, Vector3<f64>) {
    let h = (0.5 + 0.5 * (b.0 - a.0) / k).clamp(0.0, 1.0);
    let d = b.0 * (1.0 - h) + a.0 * h - k * h * (1.0 - h);
    (d, a.1 * h + b.1 * (1.0 - h))
}
