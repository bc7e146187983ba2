//! Stable resting poses on a table. Single primitives have closed forms
//! ([`analytic_rest_poses`]); composites and meshes use quasi-static stability on the faces
//! of the convex hull:
//!
//! With the centre of mass c, the height of c above the table when the object rests with
//! "down" direction u is the support function h(u) = max over hull points of (v - c) . u.
//! A face of the hull is a resting pose exactly when its outward normal is a local minimum
//! of h, which is when c projects inside the face. Resting poses are found by dropping the
//! object from 400 evenly spread directions and descending h over the sphere in steps from
//! 4 degrees down to 0.25 degree, so that the tiny spurious basins of a faceted curved
//! surface are stepped over; each pose is weighted by the share of drops that end in it
//! (poses under 1% are dropped). A pose whose support face contains the projected centre is
//! snapped to that face's normal, so flat faces rest exactly flat.
//!
//! The hull is [`crate::math::triangulated_hull`] (parry's quickhull, vertices mapped back to
//! the input points). It replaced a hand-written incremental hull; against the poses that one
//! gave (recorded in `tests/data/rest_poses_before_parry.csv`, every catalog object), the
//! rotations, weights and margins agree to the stored float32 bit and the heights of
//! composites (refined on the signed distance) within 1.6e-7 m.

use std::collections::HashMap;

use nalgebra::{Unit, UnitQuaternion, Vector2, Vector3};

use super::shapes::Sdf;
use crate::math::{TriangleHull, planar_hull, triangulated_hull};

/// One way an object rests on a table.
#[derive(Debug, Clone, PartialEq)]
pub struct RestPose {
    /// Rotation from the object frame to the table frame (before a yaw about z).
    pub rotation: UnitQuaternion<f64>,
    /// Height of the object frame's origin above the table in this pose.
    pub height: f64,
    /// Share of random drops that end in this pose; sums to 1 over an object's poses.
    pub weight: f64,
    /// How far the centre of mass projects inside the resting face (m), 0 for a curved rest.
    pub margin: f64,
}

/// Resting poses from hull points, the dense surface samples (for the exact lowest point)
/// and the centre of mass. Sorted by weight, at most 64.
pub fn rest_poses(
    hull_points: &[Vector3<f64>],
    surface: &[(Vector3<f64>, Vector3<f64>)],
    centre: &Vector3<f64>,
    sdf: Option<&Sdf>,
) -> Vec<RestPose> {
    let Some(hull) = triangulated_hull(hull_points) else {
        return Vec::new();
    };
    let faces = merge_faces(&hull, 1.0f64.to_radians());
    // Only hull vertices matter for the support function.
    let mut used: Vec<usize> = hull.triangles.iter().flatten().copied().collect();
    used.sort_unstable();
    used.dedup();
    let verts: Vec<Vector3<f64>> = used.iter().map(|&i| hull.points[i] - centre).collect();
    let h = |u: &Vector3<f64>| {
        verts
            .iter()
            .map(|v| v.dot(u))
            .fold(f64::NEG_INFINITY, f64::max)
    };

    // Drops: descend h from evenly spread directions.
    let starts = crate::hand::fibonacci_sphere(400);
    let mut ends: Vec<(Vector3<f64>, usize)> = Vec::new(); // direction, count
    let cos_same = 3.0f64.to_radians().cos();
    for u0 in starts {
        let u = descend(&h, u0);
        match ends.iter_mut().find(|e| e.0.dot(&u) > cos_same) {
            Some(e) => e.1 += 1,
            None => ends.push((u, 1)),
        }
    }
    let total = ends.iter().map(|e| e.1).sum::<usize>() as f64;
    // Snap to a face when the projected centre is inside it; merge what snaps alike.
    let mut poses: Vec<(Vector3<f64>, f64, f64)> = Vec::new(); // down, weight, margin
    for (u, count) in ends {
        let face = faces
            .iter()
            .max_by(|a, b| a.normal.dot(&u).total_cmp(&b.normal.dot(&u)))
            .expect("a hull has faces");
        let margin = face_margin(&hull, face, centre);
        let (down, margin) = if margin > 0.0 && face.normal.dot(&u) > 5.0f64.to_radians().cos() {
            (face.normal, margin)
        } else {
            (u, 0.0)
        };
        let w = count as f64 / total;
        match poses.iter_mut().find(|p| p.0.dot(&down) > cos_same) {
            Some(p) => p.1 += w,
            None => poses.push((down, w, margin)),
        }
    }
    poses.sort_by(|a, b| b.1.total_cmp(&a.1));
    // Rare ends are spurious basins of the faceted hull; a sphere has nothing but rare ends.
    if poses.iter().filter(|p| p.1 >= 0.01).count() >= 1 {
        poses.retain(|p| p.1 >= 0.01);
    } else {
        poses.truncate(8);
    }
    poses.truncate(64);
    let kept: f64 = poses.iter().map(|p| p.1).sum();
    poses
        .into_iter()
        .map(|(down, weight, margin)| {
            let rotation =
                UnitQuaternion::rotation_between(&down, &-Vector3::z()).unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                });
            let r = rotation.to_rotation_matrix();
            // The lowest point of the true surface, not just of the samples.
            let mut lowest = surface
                .iter()
                .map(|(p, _)| (r * p).z)
                .chain(hull_points.iter().map(|p| (r * p).z))
                .fold(f64::INFINITY, f64::min);
            if let Some(sdf) = sdf {
                lowest = lowest.min(refine_lowest(sdf, &r, surface));
            }
            RestPose {
                rotation,
                height: -lowest,
                weight: weight / kept,
                margin,
            }
        })
        .collect()
}

/// The lowest z of the rotated surface, refined around the lowest samples by dense local
/// sampling on the exact zero level set (sharp rims fall between sparse samples).
fn refine_lowest(
    sdf: &Sdf,
    r: &nalgebra::Rotation3<f64>,
    surface: &[(Vector3<f64>, Vector3<f64>)],
) -> f64 {
    let mut order: Vec<(f64, Vector3<f64>)> =
        surface.iter().map(|(p, _)| ((r * p).z, *p)).collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rng = crate::math::Rng::new(17);
    let mut best = order.first().map_or(f64::INFINITY, |o| o.0);
    for &(_, start) in order.iter().take(6) {
        let mut centre = start;
        for radius in [0.006, 0.002, 0.0006] {
            for _ in 0..150 {
                let mut x = centre
                    + Vector3::new(
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                    ) * radius;
                for _ in 0..8 {
                    let (d, g) = sdf.eval(&x);
                    let gn2 = g.norm_squared();
                    if gn2 < 1e-20 || d.abs() < 1e-10 {
                        break;
                    }
                    x -= g * (d / gn2);
                }
                if sdf.distance(&x).abs() > 1e-7 {
                    continue;
                }
                let z = (r * x).z;
                if z < best {
                    best = z;
                    centre = x;
                }
            }
        }
    }
    best
}

/// Steepest descent of `h` over unit vectors, by trial steps in six tangent directions.
fn descend(h: &dyn Fn(&Vector3<f64>) -> f64, mut u: Vector3<f64>) -> Vector3<f64> {
    let mut step = 4.0f64.to_radians();
    let mut best = h(&u);
    let mut iters = 0;
    while step > 0.25f64.to_radians() && iters < 500 {
        iters += 1;
        let (a, b) = plane_basis(&u);
        let mut moved = false;
        let mut cand = (best, u);
        for k in 0..6 {
            let ang = k as f64 * std::f64::consts::PI / 3.0;
            let t = a * ang.cos() + b * ang.sin();
            let v = (u * step.cos() + t * step.sin()).normalize();
            let hv = h(&v);
            if hv < cand.0 - 1e-12 {
                cand = (hv, v);
                moved = true;
            }
        }
        if moved {
            best = cand.0;
            u = cand.1;
        } else {
            step *= 0.5;
        }
    }
    u
}

/// How far the centre projects inside a face (negative: outside).
fn face_margin(hull: &TriangleHull, f: &Face, centre: &Vector3<f64>) -> f64 {
    let (u, v) = plane_basis(&f.normal);
    let pts: Vec<Vector2<f64>> = f
        .vertices
        .iter()
        .map(|&i| {
            let p = hull.points[i];
            Vector2::new(p.dot(&u), p.dot(&v))
        })
        .collect();
    let poly = planar_hull(&pts);
    if poly.len() < 3 {
        return -1.0;
    }
    inside_margin(&poly, &Vector2::new(centre.dot(&u), centre.dot(&v)))
}

fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = (a - n * n.dot(&a)).normalize();
    (u, n.cross(&u))
}

/// Signed distance of `c` inside a counter-clockwise convex polygon (negative: outside).
fn inside_margin(poly: &[Vector2<f64>], c: &Vector2<f64>) -> f64 {
    let mut m = f64::INFINITY;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let e = b - a;
        let len = e.norm();
        if len < 1e-15 {
            continue;
        }
        // Left of a counter-clockwise edge is inside.
        let d = (e.x * (c.y - a.y) - e.y * (c.x - a.x)) / len;
        m = m.min(d);
    }
    m
}

struct Face {
    vertices: Vec<usize>,
    normal: Vector3<f64>,
    #[allow(dead_code)]
    area: f64,
}

/// Groups hull triangles into planar faces (normals within `tol` of the face's largest
/// triangle, connected through shared edges).
fn merge_faces(hull: &TriangleHull, tol: f64) -> Vec<Face> {
    let tri_n: Vec<(Vector3<f64>, f64)> = hull
        .triangles
        .iter()
        .map(|t| {
            let c = (hull.points[t[1]] - hull.points[t[0]])
                .cross(&(hull.points[t[2]] - hull.points[t[0]]));
            let a = 0.5 * c.norm();
            (if a > 0.0 { c / (2.0 * a) } else { Vector3::z() }, a)
        })
        .collect();
    let mut by_edge: HashMap<(usize, usize), Vec<usize>> = HashMap::new();
    for (i, t) in hull.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let mut order: Vec<usize> = (0..hull.triangles.len()).collect();
    order.sort_by(|&a, &b| tri_n[b].1.total_cmp(&tri_n[a].1));
    let mut taken = vec![false; hull.triangles.len()];
    let cos_tol = tol.cos();
    let mut faces = Vec::new();
    for seed in order {
        if taken[seed] {
            continue;
        }
        let n0 = tri_n[seed].0;
        let mut stack = vec![seed];
        taken[seed] = true;
        let mut verts = Vec::new();
        let mut area = 0.0;
        let mut nsum = Vector3::zeros();
        while let Some(t) = stack.pop() {
            area += tri_n[t].1;
            nsum += tri_n[t].0 * tri_n[t].1;
            let tri = hull.triangles[t];
            verts.extend_from_slice(&tri);
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                for &o in &by_edge[&(a.min(b), a.max(b))] {
                    if !taken[o] && tri_n[o].0.dot(&n0) > cos_tol {
                        taken[o] = true;
                        stack.push(o);
                    }
                }
            }
        }
        verts.sort_unstable();
        verts.dedup();
        let normal = Unit::new_normalize(if nsum.norm() > 0.0 { nsum } else { n0 }).into_inner();
        faces.push(Face {
            vertices: verts,
            normal,
            area,
        });
    }
    faces
}

/// Resting poses of a single primitive in closed form: flat faces, the shortest axis of an
/// ellipsoid, the side of a cylinder or cone. Weights follow the resting face's area (the
/// two poles of an ellipsoid, the flat sides of a torus: equal halves). `None` for
/// composites and meshes.
pub fn analytic_rest_poses(shape: &super::shapes::ShapeSpec, scale: f64) -> Option<Vec<RestPose>> {
    use super::shapes::ShapeSpec as S;
    use std::f64::consts::PI;
    let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
    // (down direction, height, area weight, margin), object units.
    let mut raw: Vec<(Vector3<f64>, f64, f64, f64)> = Vec::new();
    let smallest = |r: &[f64; 3]| {
        (0..3)
            .min_by(|&a, &b| r[a].total_cmp(&r[b]))
            .expect("three")
    };
    match shape {
        S::Sphere { radius } => raw.push((-Vector3::z(), *radius, 1.0, 0.0)),
        S::Box { half_extents: h }
        | S::RoundedBox {
            half_extents: h, ..
        } => {
            let round = match shape {
                S::RoundedBox { radius, .. } => *radius,
                _ => 0.0,
            };
            for k in 0..3 {
                let (u, v) = ((k + 1) % 3, (k + 2) % 3);
                let area = 4.0 * (h[u] - round) * (h[v] - round);
                let margin = (h[u] - round).min(h[v] - round);
                for s in [1.0, -1.0] {
                    raw.push((axes[k] * s, h[k], area, margin));
                }
            }
        }
        S::Cylinder { radius, height } => {
            let end = PI * radius * radius;
            raw.push((-Vector3::z(), height / 2.0, end, *radius));
            raw.push((Vector3::z(), height / 2.0, end, *radius));
            raw.push((Vector3::x(), *radius, 2.0 * PI * radius * height, 0.0));
        }
        S::Capsule { radius, .. } => raw.push((Vector3::x(), *radius, 1.0, 0.0)),
        S::Ellipsoid { radii } => {
            let k = smallest(radii);
            raw.push((axes[k], radii[k], 1.0, 0.0));
            raw.push((-axes[k], radii[k], 1.0, 0.0));
        }
        S::Torus { major, minor } => {
            raw.push((-Vector3::z(), *minor, 1.0, *major));
            raw.push((Vector3::z(), *minor, 1.0, *major));
        }
        S::Cone {
            radius,
            height,
            top_radius,
        } => {
            let hh = height / 2.0;
            raw.push((-Vector3::z(), hh, PI * radius * radius, *radius));
            if *top_radius > 0.0 {
                raw.push((Vector3::z(), hh, PI * top_radius * top_radius, *top_radius));
            }
            // The side: outward normal of the slanted edge in (rho, z), at azimuth 0.
            let n = Vector3::new(2.0 * hh, 0.0, radius - top_radius).normalize();
            let h = radius * n.x - hh * n.z;
            let slant = ((radius - top_radius).powi(2) + height * height).sqrt();
            raw.push((n, h, PI * (radius + top_radius) * slant, 0.0));
        }
        S::Superquadric { radii, e1, e2 } => {
            if *e1 < 1.0 && *e2 < 1.0 {
                for k in 0..3 {
                    let (u, v) = ((k + 1) % 3, (k + 2) % 3);
                    for s in [1.0, -1.0] {
                        raw.push((axes[k] * s, radii[k], radii[u] * radii[v], 0.0));
                    }
                }
            } else {
                let k = smallest(radii);
                raw.push((axes[k], radii[k], 1.0, 0.0));
                raw.push((-axes[k], radii[k], 1.0, 0.0));
            }
        }
        S::Scale { factor, shape } => return analytic_rest_poses(shape, scale * factor),
        _ => return None,
    }
    let total: f64 = raw.iter().map(|r| r.2).sum();
    Some(
        raw.into_iter()
            .map(|(down, h, w, m)| RestPose {
                rotation: UnitQuaternion::rotation_between(&down, &-Vector3::z()).unwrap_or_else(
                    || UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
                ),
                height: h * scale,
                weight: w / total,
                margin: m * scale,
            })
            .collect(),
    )
}
