//! 3-D convex hulls as outward triangles, for the faces objects rest on.
//!
//! Incremental: a starting tetrahedron of far-apart points, then each point removes the
//! triangles it sees (by more than 1e-10 of the set's size) and closes the hole with a fan
//! over the horizon. Points are used as given (no joggle), so faces lie exactly on them.

use std::collections::HashMap;

use nalgebra::Vector3;

/// A triangulated convex hull: points and outward triangles.
#[derive(Debug, Clone)]
pub struct TriangleHull {
    /// The input points.
    pub points: Vec<Vector3<f64>>,
    /// Triangles (indices into `points`), counter-clockwise from outside.
    pub triangles: Vec<[usize; 3]>,
}

/// The convex hull of 3-D points as outward triangles (incremental, with the horizon of
/// the faces each point sees). `None` when the points are (nearly) coplanar.
pub fn triangulated_hull(points: &[Vector3<f64>]) -> Option<TriangleHull> {
    let n = points.len();
    if n < 4 {
        return None;
    }
    let (lo, hi) = points.iter().fold(
        (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let scale = (hi - lo).norm();
    let eps = 1e-10 * scale;
    // Initial tetrahedron: two far points, the farthest from their line, the farthest
    // from their plane.
    let i0 = (0..n).min_by(|&a, &b| points[a].x.total_cmp(&points[b].x))?;
    let i1 = (0..n).max_by(|&a, &b| {
        (points[a] - points[i0])
            .norm_squared()
            .total_cmp(&(points[b] - points[i0]).norm_squared())
    })?;
    let line = (points[i1] - points[i0]).normalize();
    let i2 = (0..n).max_by(|&a, &b| {
        let da = (points[a] - points[i0]).cross(&line).norm_squared();
        let db = (points[b] - points[i0]).cross(&line).norm_squared();
        da.total_cmp(&db)
    })?;
    let plane_n = (points[i1] - points[i0]).cross(&(points[i2] - points[i0]));
    if plane_n.norm() < eps * scale {
        return None;
    }
    let i3 = (0..n).max_by(|&a, &b| {
        let da = (points[a] - points[i0]).dot(&plane_n).abs();
        let db = (points[b] - points[i0]).dot(&plane_n).abs();
        da.total_cmp(&db)
    })?;
    if (points[i3] - points[i0]).dot(&plane_n).abs() < eps * plane_n.norm() {
        return None;
    }
    let mut tris: Vec<[usize; 3]> = Vec::new();
    let mut alive: Vec<bool> = Vec::new();
    let inside = (points[i0] + points[i1] + points[i2] + points[i3]) / 4.0;
    let add = |t: [usize; 3], tris: &mut Vec<[usize; 3]>, alive: &mut Vec<bool>| {
        let nrm = (points[t[1]] - points[t[0]]).cross(&(points[t[2]] - points[t[0]]));
        let t = if nrm.dot(&(points[t[0]] - inside)) < 0.0 {
            [t[0], t[2], t[1]]
        } else {
            t
        };
        tris.push(t);
        alive.push(true);
    };
    for t in [[i0, i1, i2], [i0, i1, i3], [i0, i2, i3], [i1, i2, i3]] {
        add(t, &mut tris, &mut alive);
    }
    let normal = |t: &[usize; 3]| -> Vector3<f64> {
        (points[t[1]] - points[t[0]]).cross(&(points[t[2]] - points[t[0]]))
    };
    for p in 0..n {
        if [i0, i1, i2, i3].contains(&p) {
            continue;
        }
        let x = points[p];
        let visible: Vec<usize> = (0..tris.len())
            .filter(|&f| {
                if !alive[f] {
                    return false;
                }
                let nr = normal(&tris[f]);
                let l = nr.norm();
                l > 0.0 && nr.dot(&(x - points[tris[f][0]])) > eps * l
            })
            .collect();
        if visible.is_empty() {
            continue;
        }
        // Horizon: directed edges of visible faces whose reverse is not visible.
        let mut edges: HashMap<(usize, usize), ()> = HashMap::new();
        for &f in &visible {
            let t = tris[f];
            for k in 0..3 {
                edges.insert((t[k], t[(k + 1) % 3]), ());
            }
        }
        for &f in &visible {
            alive[f] = false;
        }
        let horizon: Vec<(usize, usize)> = edges
            .keys()
            .filter(|(a, b)| !edges.contains_key(&(*b, *a)))
            .copied()
            .collect();
        let mut horizon = horizon;
        horizon.sort_unstable();
        for (a, b) in horizon {
            tris.push([a, b, p]);
            alive.push(true);
        }
        // Drop dead triangles once they outnumber the live ones.
        let live = alive.iter().filter(|a| **a).count();
        if tris.len() > 2 * live + 64 {
            let kept: Vec<[usize; 3]> = tris
                .iter()
                .zip(&alive)
                .filter_map(|(t, a)| a.then_some(*t))
                .collect();
            tris = kept;
            alive = vec![true; tris.len()];
        }
    }
    let triangles = tris
        .into_iter()
        .zip(alive)
        .filter_map(|(t, a)| a.then_some(t))
        .collect();
    Some(TriangleHull {
        points: points.to_vec(),
        triangles,
    })
}
