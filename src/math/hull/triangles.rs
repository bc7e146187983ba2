//! 3-D convex hulls as outward triangles, for the faces objects rest on: parry's
//! quickhull, with its vertices mapped back to the input points (hull vertices are input
//! points exactly, so faces lie exactly on them).

use std::collections::HashMap;

use nalgebra::Vector3;
use parry3d_f64::math::Vector as PVector;

/// A triangulated convex hull: points and outward triangles.
#[derive(Debug, Clone)]
pub struct TriangleHull {
    /// The input points.
    pub points: Vec<Vector3<f64>>,
    /// Triangles (indices into `points`), counter-clockwise from outside.
    pub triangles: Vec<[usize; 3]>,
}

/// Hull vertices and the outward triangles that index them.
pub type HullMesh = (Vec<Vector3<f64>>, Vec<[u32; 3]>);

/// The convex hull of 3-D points (parry's quickhull): its vertices and outward triangles
/// indexing them. `None` for fewer than four points or when parry fails or returns no solid.
pub fn convex_hull_3d(points: &[Vector3<f64>]) -> Option<HullMesh> {
    if points.len() < 4 {
        return None;
    }
    let input: Vec<PVector> = points.iter().map(|p| PVector::new(p.x, p.y, p.z)).collect();
    let (verts, tris) = parry3d_f64::transformation::try_convex_hull(&input).ok()?;
    if tris.len() < 4 {
        return None;
    }
    Some((
        verts.iter().map(|v| Vector3::new(v.x, v.y, v.z)).collect(),
        tris,
    ))
}

/// The convex hull of 3-D points as outward triangles. `None` when the points are (nearly)
/// coplanar or fewer than four.
pub fn triangulated_hull(points: &[Vector3<f64>]) -> Option<TriangleHull> {
    let (verts, tris) = convex_hull_3d(points)?;
    // A flat set comes back as a two-sided polygon: no volume, no hull.
    let centre = verts.iter().sum::<Vector3<f64>>() / verts.len() as f64;
    let volume: f64 = tris
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| verts[i as usize] - centre);
            a.dot(&b.cross(&c)) / 6.0
        })
        .sum();
    let (lo, hi) = points.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    if volume <= 1e-12 * (hi - lo).norm().powi(3) {
        return None;
    }
    let index: HashMap<[u64; 3], usize> = points
        .iter()
        .enumerate()
        .rev()
        .map(|(i, p)| ([p.x.to_bits(), p.y.to_bits(), p.z.to_bits()], i))
        .collect();
    let back: Vec<usize> = verts
        .iter()
        .map(|v| {
            index
                .get(&[v.x.to_bits(), v.y.to_bits(), v.z.to_bits()])
                .copied()
        })
        .collect::<Option<_>>()?;
    Some(TriangleHull {
        points: points.to_vec(),
        triangles: tris.iter().map(|t| t.map(|i| back[i as usize])).collect(),
    })
}
