//! Convex decomposition of an object for the simulator, which collides convex geometry only.
//!
//! An object whose single convex hull is within the error bound of its surface is one piece.
//! Any other (a torus, a mug, a smooth union with a waist) is decomposed by VHACD (parry's
//! implementation) into at most `max_pieces` parts: the object's inside, taken from its
//! signed distance, is given to VHACD as the closed boundary of its occupied grid cells, and
//! VHACD cuts that volume along the planes that reduce concavity most. Each part's piece is
//! the convex hull of the object's own points nearest that part (its surface samples and
//! interior grid points, with a margin of 1.5 voxels so that neighbouring pieces overlap and
//! leave no cracks), so pieces lie on the true surface, not on voxels.
//!
//! parry's VHACD cuts along axis-aligned planes and has no merge step, so its parts are
//! post-processed: split into connected components, a part still reaching more than the
//! error bound outside the object bisected across its longest principal axis (VHACD can leave
//! a half ring whole when its tree depth runs out), and the pieces merged greedily down to the
//! budget (the merge whose hull reaches least outside first).
//!
//! The error of a decomposition is one-sided Hausdorff: how far the union of the pieces
//! reaches outside the object (measured at each hull's vertices, edge midpoints and face
//! centroids). VHACD runs at a loose and a tight concavity threshold; if neither meets
//! `max_error`, bisection alone from the whole object (worst piece first, within the budget)
//! is tried too, and the decomposition with the smallest error is kept.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::transformation::vhacd::{VHACD, VHACDParameters};
use parry3d_f64::transformation::voxelization::FillMode;

use super::ObjectModel;
use super::shapes::Sdf;
use crate::math::convex_hull_3d;

/// Cells of the interior grid along the longest side.
const GRID: usize = 32;
/// VHACD voxels along the longest side.
const VHACD_RESOLUTION: u32 = 64;
/// VHACD splits into up to this many times the piece budget before merging.
const OVERSPLIT: usize = 4;
/// VHACD concavity thresholds tried, loosest first.
const CONCAVITY: [f64; 2] = [0.02, 0.005];

/// A convex decomposition: pieces as hull vertices (object frame), and its error.
#[derive(Debug, Clone, PartialEq)]
pub struct Decomposition {
    /// Each piece's convex-hull vertices.
    pub pieces: Vec<Vec<Vector3<f64>>>,
    /// How far the pieces reach outside the object (m): one-sided Hausdorff error.
    pub error: f64,
}

/// Decompositions already computed for an object, by (pieces, error bits).
pub(crate) type PiecesCache = Arc<Mutex<HashMap<(usize, u64), Arc<Decomposition>>>>;

fn pv(p: &Vector3<f64>) -> PVector {
    PVector::new(p.x, p.y, p.z)
}

fn nv(p: &PVector) -> Vector3<f64> {
    Vector3::new(p.x, p.y, p.z)
}

/// Volume of a closed triangulated hull.
fn hull_volume(v: &[Vector3<f64>], t: &[[u32; 3]]) -> f64 {
    let c = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
    t.iter()
        .map(|f| {
            let [a, b, d] = f.map(|i| v[i as usize] - c);
            a.dot(&b.cross(&d)) / 6.0
        })
        .sum::<f64>()
        .abs()
}

/// How far the hull (vertices, edge midpoints, face centroids) reaches outside `sdf`.
fn hull_error(sdf: &Sdf, v: &[Vector3<f64>], t: &[[u32; 3]]) -> f64 {
    let mut worst = 0.0f64;
    let mut at = |p: Vector3<f64>| worst = worst.max(sdf.distance(&p));
    for f in t {
        let [a, b, c] = f.map(|i| v[i as usize]);
        at(a);
        at((a + b) / 2.0);
        at((a + b + c) / 3.0);
    }
    worst
}

impl ObjectModel {
    /// Vertex sets (object frame) whose convex hulls together approximate the object: one
    /// when it is nearly convex or `k` is 1, up to `k` otherwise (error bound 2 mm).
    pub fn convex_pieces(&self, k: usize) -> Vec<Vec<Vector3<f64>>> {
        self.convex_decomposition(k, 0.002).pieces.clone()
    }

    /// The convex decomposition with at most `max_pieces` pieces that reaches at most
    /// `max_error` (m) outside the object where the budget allows (computed once per object
    /// and parameters).
    pub fn convex_decomposition(&self, max_pieces: usize, max_error: f64) -> Arc<Decomposition> {
        let key = (max_pieces, max_error.to_bits());
        if let Some(d) = self.pieces_cache.lock().expect("not poisoned").get(&key) {
            return d.clone();
        }
        let d = Arc::new(self.decompose(max_pieces, max_error));
        self.pieces_cache
            .lock()
            .expect("not poisoned")
            .insert(key, d.clone());
        d
    }

    fn decompose(&self, max_pieces: usize, max_error: f64) -> Decomposition {
        let surface: Vec<Vector3<f64>> = self.surface.iter().map(|(p, _)| *p).collect();
        let whole = match convex_hull_3d(&surface) {
            Some((v, t)) => {
                let error = hull_error(&self.sdf, &v, &t);
                Decomposition {
                    pieces: vec![v],
                    error,
                }
            }
            None => Decomposition {
                pieces: vec![surface.clone()],
                error: 0.0,
            },
        };
        if max_pieces <= 1 || whole.error <= max_error {
            return whole;
        }
        // The inside: grid points with negative distance; its cell boundary for VHACD.
        let (lo, hi) = self.sdf.bounds();
        let h = (hi - lo).max() / GRID as f64;
        let n = ((hi - lo) / h).map(|e| e.ceil() as usize + 1);
        let index = |i: usize, j: usize, l: usize| i + n.x * (j + n.y * l);
        let mut inside = vec![false; n.x * n.y * n.z];
        let mut interior = Vec::new();
        for l in 0..n.z {
            for j in 0..n.y {
                for i in 0..n.x {
                    let p = lo + Vector3::new(i as f64, j as f64, l as f64) * h;
                    if self.sdf.distance(&p) < 0.0 {
                        inside[index(i, j, l)] = true;
                        interior.push(p);
                    }
                }
            }
        }
        if interior.len() < 8 {
            return whole;
        }
        let (verts, tris) = cell_boundary(&inside, [n.x, n.y, n.z], lo, h);
        let points: Vec<Vector3<f64>> = surface.iter().chain(&interior).copied().collect();
        let mut best = whole;
        for concavity in CONCAVITY {
            let params = VHACDParameters {
                resolution: VHACD_RESOLUTION,
                concavity,
                // VHACD cuts along axis-aligned planes only and may leave a ring whole at
                // a shallow depth: it splits into up to 4x the budget, merged down after.
                max_convex_hulls: (OVERSPLIT * max_pieces) as u32,
                alpha: 0.0,
                beta: 0.0,
                fill_mode: FillMode::FloodFill {
                    detect_cavities: false,
                },
                ..VHACDParameters::default()
            };
            let vhacd = VHACD::decompose(&params, &verts, &tris, false);
            let parts = vhacd.voxel_parts();
            let Some(d) = pieces_of(&self.sdf, parts, &points, max_pieces, max_error) else {
                continue;
            };
            if d.error < best.error {
                best = d;
            }
            if best.error <= max_error {
                return best;
            }
        }
        // Still over the bound: bisection alone, from the whole object, within the budget.
        if let Some(all) = piece(&self.sdf, points) {
            let pieces = refined(&self.sdf, vec![all], max_error, max_pieces, 0.75 * h);
            let error = pieces.iter().map(|p| p.error).fold(0.0, f64::max);
            if error < best.error {
                best = Decomposition {
                    pieces: pieces.into_iter().map(|p| p.hull).collect(),
                    error,
                };
            }
        }
        best
    }
}

/// The closed, outward boundary of the occupied cells of a node grid (each node a cube of
/// side `h` centred on it), as VHACD input.
fn cell_boundary(
    inside: &[bool],
    n: [usize; 3],
    lo: Vector3<f64>,
    h: f64,
) -> (Vec<PVector>, Vec<[u32; 3]>) {
    let at = |i: isize, j: isize, l: isize| -> bool {
        i >= 0
            && j >= 0
            && l >= 0
            && (i as usize) < n[0]
            && (j as usize) < n[1]
            && (l as usize) < n[2]
            && inside[i as usize + n[0] * (j as usize + n[1] * l as usize)]
    };
    let mut corner: HashMap<[isize; 3], u32> = HashMap::new();
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    let mut vertex = |c: [isize; 3], verts: &mut Vec<PVector>| -> u32 {
        *corner.entry(c).or_insert_with(|| {
            let p = lo
                + (Vector3::new(c[0] as f64, c[1] as f64, c[2] as f64) - Vector3::repeat(0.5)) * h;
            verts.push(pv(&p));
            (verts.len() - 1) as u32
        })
    };
    for l in 0..n[2] as isize {
        for j in 0..n[1] as isize {
            for i in 0..n[0] as isize {
                if !at(i, j, l) {
                    continue;
                }
                for axis in 0..3 {
                    for side in [-1isize, 1] {
                        let mut q = [i, j, l];
                        q[axis] += side;
                        if at(q[0], q[1], q[2]) {
                            continue;
                        }
                        // The face of cell (i, j, l) towards `side` along `axis`: its four
                        // corners, counter-clockwise seen from outside.
                        let (u, w) = ((axis + 1) % 3, (axis + 2) % 3);
                        let mut base = [i, j, l];
                        if side > 0 {
                            base[axis] += 1;
                        }
                        let mut c = [base; 4];
                        c[1][u] += 1;
                        c[2][u] += 1;
                        c[2][w] += 1;
                        c[3][w] += 1;
                        let ids = c.map(|k| vertex(k, &mut verts));
                        if side > 0 {
                            tris.push([ids[0], ids[1], ids[2]]);
                            tris.push([ids[0], ids[2], ids[3]]);
                        } else {
                            tris.push([ids[0], ids[2], ids[1]]);
                            tris.push([ids[0], ids[3], ids[2]]);
                        }
                    }
                }
            }
        }
    }
    (verts, tris)
}

/// Pieces from VHACD's parts: each object point goes to the parts whose nearest voxel is
/// within 1.5 voxels of its nearest part's; each piece is the hull of its points, merged down
/// to `max_pieces`.
fn pieces_of(
    sdf: &Sdf,
    parts: &[parry3d_f64::transformation::voxelization::VoxelSet],
    points: &[Vector3<f64>],
    max_pieces: usize,
    max_error: f64,
) -> Option<Decomposition> {
    let first = parts.first()?;
    let (origin, scale) = (nv(&first.origin), first.scale);
    // VHACD's parts, split into their connected components (a plane cut can leave two arcs
    // of a ring on one side): each component is a part of its own.
    let mut owner: HashMap<[i64; 3], usize> = HashMap::new();
    let mut centres: Vec<Vector3<f64>> = Vec::new();
    for part in parts {
        let cells: HashMap<[i64; 3], Vector3<f64>> = part
            .voxels()
            .iter()
            .map(|v| {
                let p = nv(&part.get_voxel_point(v));
                let c = ((p - origin) / scale).map(|x| x.round() as i64);
                ([c.x, c.y, c.z], p)
            })
            .collect();
        let mut seen: HashMap<[i64; 3], ()> = HashMap::new();
        let mut keys: Vec<[i64; 3]> = cells.keys().copied().collect();
        keys.sort_unstable();
        for start in keys {
            if seen.contains_key(&start) {
                continue;
            }
            let k = centres.len();
            let (mut sum, mut count) = (Vector3::zeros(), 0usize);
            let mut stack = vec![start];
            seen.insert(start, ());
            while let Some(c) = stack.pop() {
                sum += cells[&c];
                count += 1;
                owner.insert(c, k);
                for axis in 0..3 {
                    for side in [-1, 1] {
                        let mut n = c;
                        n[axis] += side;
                        if cells.contains_key(&n) && !seen.contains_key(&n) {
                            seen.insert(n, ());
                            stack.push(n);
                        }
                    }
                }
            }
            centres.push(sum / count as f64);
        }
    }
    let parts_len = centres.len();
    let margin = 1.5;
    let reach = 3i64;
    let mut sets: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); parts_len];
    for p in points {
        let q = (p - origin) / scale;
        let c = q.map(|x| x.round() as i64);
        let mut near: Vec<(f64, usize)> = Vec::new();
        for dz in -reach..=reach {
            for dy in -reach..=reach {
                for dx in -reach..=reach {
                    let key = [c.x + dx, c.y + dy, c.z + dz];
                    if let Some(&k) = owner.get(&key) {
                        let d =
                            (Vector3::new(key[0] as f64, key[1] as f64, key[2] as f64) - q).norm();
                        near.push((d, k));
                    }
                }
            }
        }
        let Some(dmin) = near.iter().map(|(d, _)| *d).min_by(f64::total_cmp) else {
            // Farther than `reach` voxels from every part (a thin feature VHACD's voxels
            // missed): the part with the nearest centre takes it.
            let k = (0..parts_len)
                .min_by(|&a, &b| (p - centres[a]).norm().total_cmp(&(p - centres[b]).norm()))
                .expect("parts");
            sets[k].push(*p);
            continue;
        };
        let mut taken = vec![false; parts_len];
        for (d, k) in near {
            if d <= dmin + margin && !taken[k] {
                taken[k] = true;
                sets[k].push(*p);
            }
        }
    }
    let pieces: Vec<Piece> = sets.into_iter().filter_map(|s| piece(sdf, s)).collect();
    let pieces = refined(
        sdf,
        pieces,
        max_error,
        OVERSPLIT * max_pieces,
        margin * scale,
    );
    merged(sdf, pieces, max_pieces)
}

/// Pieces that still reach more than `max_error` outside the object are bisected, worst
/// first, by the plane through their centroid across their longest principal axis (points
/// within `overlap` of the plane go to both halves), until `limit` pieces: VHACD can leave a
/// part that wraps around a hole (a half ring) when its tree depth runs out.
fn refined(
    sdf: &Sdf,
    mut pieces: Vec<Piece>,
    max_error: f64,
    limit: usize,
    overlap: f64,
) -> Vec<Piece> {
    let mut whole = vec![false; pieces.len()];
    while pieces.len() < limit {
        let Some(w) = (0..pieces.len())
            .filter(|&i| !whole[i] && pieces[i].error > max_error)
            .max_by(|&a, &b| pieces[a].error.total_cmp(&pieces[b].error))
        else {
            break;
        };
        let pts = &pieces[w].points;
        let c = pts.iter().sum::<Vector3<f64>>() / pts.len() as f64;
        let cov = pts
            .iter()
            .map(|p| (p - c) * (p - c).transpose())
            .sum::<nalgebra::Matrix3<f64>>();
        let eig = cov.symmetric_eigen();
        let axis = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
        let side = |p: &Vector3<f64>| (p - c).dot(&axis);
        let a: Vec<_> = pts.iter().filter(|p| side(p) <= overlap).copied().collect();
        let b: Vec<_> = pts
            .iter()
            .filter(|p| side(p) >= -overlap)
            .copied()
            .collect();
        match (piece(sdf, a), piece(sdf, b)) {
            (Some(a), Some(b)) if a.points.len() < pts.len() && b.points.len() < pts.len() => {
                pieces.swap_remove(w);
                whole.swap_remove(w);
                pieces.extend([a, b]);
                whole.extend([false, false]);
            }
            _ => whole[w] = true,
        }
    }
    pieces
}

/// One piece while merging: its points, hull vertices and error.
struct Piece {
    points: Vec<Vector3<f64>>,
    hull: Vec<Vector3<f64>>,
    error: f64,
}

fn piece(sdf: &Sdf, points: Vec<Vector3<f64>>) -> Option<Piece> {
    let (v, t) = convex_hull_3d(&points)?;
    if hull_volume(&v, &t) <= 0.0 {
        return None;
    }
    let error = hull_error(sdf, &v, &t);
    Some(Piece {
        points,
        hull: v,
        error,
    })
}

/// The pieces of the point sets, merged greedily (the pair whose merged hull reaches least
/// outside the object first) until at most `max_pieces` remain: VHACD splits a binary tree
/// one level deeper than the budget needs and leaves the merging to its caller.
fn merged(sdf: &Sdf, mut pieces: Vec<Piece>, max_pieces: usize) -> Option<Decomposition> {
    // Merge costs, cached by pair: the merged piece's error.
    let mut cost: HashMap<(usize, usize), Option<f64>> = HashMap::new();
    let mut ids: Vec<usize> = (0..pieces.len()).collect();
    let mut next = pieces.len();
    while pieces.len() > max_pieces.max(1) {
        let mut best: Option<(f64, usize, usize)> = None;
        for a in 0..pieces.len() {
            for b in a + 1..pieces.len() {
                let key = (ids[a], ids[b]);
                let c = *cost.entry(key).or_insert_with(|| {
                    let mut hull = pieces[a].hull.clone();
                    hull.extend_from_slice(&pieces[b].hull);
                    convex_hull_3d(&hull).map(|(v, t)| hull_error(sdf, &v, &t))
                });
                if let Some(c) = c
                    && best.is_none_or(|(bc, _, _)| c < bc)
                {
                    best = Some((c, a, b));
                }
            }
        }
        let (_, a, b) = best?;
        let pb = pieces.remove(b);
        ids.remove(b);
        let pa = pieces.remove(a);
        ids.remove(a);
        let mut points = pa.points;
        points.extend(pb.points);
        pieces.push(piece(sdf, points)?);
        ids.push(next);
        next += 1;
    }
    let error = pieces.iter().map(|p| p.error).fold(0.0, f64::max);
    (!pieces.is_empty()).then(|| Decomposition {
        pieces: pieces.into_iter().map(|p| p.hull).collect(),
        error,
    })
}
