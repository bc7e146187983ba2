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
//! The error of a decomposition is one-sided Hausdorff: how far the union of the pieces
//! reaches outside the object (measured at each hull's vertices, edge midpoints and face
//! centroids). VHACD's concavity threshold is lowered step by step until that error is at
//! most `max_error` or the piece budget is spent; the decomposition with the smallest error
//! seen is kept.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;
use parry3d_f64::math::Vector as PVector;
use parry3d_f64::transformation::vhacd::{VHACD, VHACDParameters};
use parry3d_f64::transformation::{try_convex_hull, voxelization::FillMode};

use super::ObjectModel;
use super::shapes::Sdf;

/// Cells of the interior grid along the longest side.
const GRID: usize = 32;
/// VHACD voxels along the longest side.
const VHACD_RESOLUTION: u32 = 64;
/// VHACD concavity thresholds tried, loosest first.
const CONCAVITY: [f64; 5] = [0.02, 0.01, 0.005, 0.0025, 0.001];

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

/// Convex-hull vertices and triangles of `points` (`None` when they are flat or too few).
pub fn convex_hull(points: &[Vector3<f64>]) -> Option<(Vec<Vector3<f64>>, Vec<[u32; 3]>)> {
    if points.len() < 4 {
        return None;
    }
    let input: Vec<PVector> = points.iter().map(pv).collect();
    let (v, t) = try_convex_hull(&input).ok()?;
    if t.len() < 4 {
        return None;
    }
    Some((v.iter().map(nv).collect(), t))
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
        let whole = match convex_hull(&surface) {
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
                max_convex_hulls: max_pieces as u32,
                fill_mode: FillMode::FloodFill {
                    detect_cavities: false,
                },
                ..VHACDParameters::default()
            };
            let vhacd = VHACD::decompose(&params, &verts, &tris, false);
            let parts = vhacd.voxel_parts();
            let Some(d) = pieces_of(&self.sdf, parts, &points) else {
                continue;
            };
            let spent = d.pieces.len() >= max_pieces;
            if d.error < best.error {
                best = d;
            }
            if best.error <= max_error || spent {
                break;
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
/// within 1.5 voxels of its nearest part's; each piece is the hull of its points.
fn pieces_of(
    sdf: &Sdf,
    parts: &[parry3d_f64::transformation::voxelization::VoxelSet],
    points: &[Vector3<f64>],
) -> Option<Decomposition> {
    let first = parts.first()?;
    let (origin, scale) = (nv(&first.origin), first.scale);
    let mut owner: HashMap<[i64; 3], usize> = HashMap::new();
    let mut centres = Vec::with_capacity(parts.len());
    for (k, part) in parts.iter().enumerate() {
        let mut sum = Vector3::zeros();
        for v in part.voxels() {
            let p = nv(&part.get_voxel_point(v));
            sum += p;
            let c = ((p - origin) / scale).map(|x| x.round() as i64);
            owner.insert([c.x, c.y, c.z], k);
        }
        centres.push(sum / part.voxels().len().max(1) as f64);
    }
    let margin = 1.5;
    let reach = 3i64;
    let mut sets: Vec<Vec<Vector3<f64>>> = vec![Vec::new(); parts.len()];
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
            let k = (0..parts.len())
                .min_by(|&a, &b| (p - centres[a]).norm().total_cmp(&(p - centres[b]).norm()))
                .expect("parts");
            sets[k].push(*p);
            continue;
        };
        let mut taken = vec![false; parts.len()];
        for (d, k) in near {
            if d <= dmin + margin && !taken[k] {
                taken[k] = true;
                sets[k].push(*p);
            }
        }
    }
    let mut pieces = Vec::new();
    let mut error = 0.0f64;
    for set in sets {
        if let Some((v, t)) = convex_hull(&set) {
            if hull_volume(&v, &t) > 0.0 {
                error = error.max(hull_error(sdf, &v, &t));
                pieces.push(v);
            }
        }
    }
    (!pieces.is_empty()).then_some(Decomposition { pieces, error })
}
