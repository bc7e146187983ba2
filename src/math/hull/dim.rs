//! Convex hulls in D dimensions (beneath-beyond): the 6-D grasp wrench space of Q1 and the
//! 3-D hulls that objects rest on.
//!
//! The hull is built incrementally: a starting simplex of D + 1 affinely independent
//! points, then every other point replaces the facets it sees by a cone of new facets over
//! the horizon. Facets are simplices with unit outward normals and offsets (n . x = b on
//! the facet) and know their neighbours across each ridge. Wrench sets are degenerate by
//! construction (the eight edges of a friction pyramid share a plane), so [`convex_hull`]
//! first moves the points by a deterministic joggle of 1e-10 of the set's size, which puts
//! them in general position and changes distances by about that much.
//! [`convex_hull_unjoggled`] keeps the points as given (points within 1e-10 of the set's
//! size of a facet's plane count as on it), for surfaces whose faces must stay exact.
//!
//! [`inscribed_radius`] is the distance from the origin to the hull's boundary (0 when the
//! origin is not strictly inside): the Ferrari-Canny Q1 of a wrench set.

use std::collections::HashMap;

#[derive(Debug, Clone)]
struct Facet<const D: usize> {
    verts: [u16; D],
    normal: [f64; D],
    offset: f64,
    neighbors: [u32; D],
    alive: bool,
}

/// A convex hull: points and facets (unit normal, offset).
#[derive(Debug, Clone)]
pub struct Hull<const D: usize> {
    /// The (joggled) points.
    pub points: Vec<[f64; D]>,
    facets: Vec<Facet<D>>,
}

impl<const D: usize> Hull<D> {
    /// Live facets as (unit outward normal, offset).
    pub fn facets(&self) -> impl Iterator<Item = (&[f64; D], f64)> {
        self.facets
            .iter()
            .filter(|f| f.alive)
            .map(|f| (&f.normal, f.offset))
    }

    /// Number of live facets.
    pub fn facet_count(&self) -> usize {
        self.facets.iter().filter(|f| f.alive).count()
    }

    /// Live facets as (vertex indices into [`Hull::points`], unit outward normal).
    pub fn facet_vertices(&self) -> impl Iterator<Item = ([usize; D], &[f64; D])> {
        self.facets
            .iter()
            .filter(|f| f.alive)
            .map(|f| (f.verts.map(usize::from), &f.normal))
    }
}

#[inline]
fn dot<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for k in 0..D {
        s += a[k] * b[k];
    }
    s
}

/// A unit vector orthogonal to the D - 1 rows (Gaussian elimination with full pivoting);
/// `None` when the rows are (nearly) dependent.
fn null_vector<const D: usize>(rows: &mut [[f64; D]], scale: f64) -> Option<[f64; D]> {
    let m = D - 1;
    let mut cols: [usize; D] = std::array::from_fn(|i| i);
    for r in 0..m {
        // Full pivot among rows r.. and columns r..
        let (mut pr, mut pc, mut best) = (r, r, 0.0);
        for (i, row) in rows.iter().enumerate().take(m).skip(r) {
            for c in r..D {
                let v = row[cols[c]].abs();
                if v > best {
                    best = v;
                    pr = i;
                    pc = c;
                }
            }
        }
        if best <= 1e-13 * scale {
            return None;
        }
        rows.swap(r, pr);
        cols.swap(r, pc);
        let piv = rows[r][cols[r]];
        for i in 0..m {
            if i == r {
                continue;
            }
            let f = rows[i][cols[r]] / piv;
            if f != 0.0 {
                for c in r..D {
                    let col = cols[c];
                    rows[i][col] -= f * rows[r][col];
                }
            }
        }
    }
    // The free column is cols[D - 1]: set it to 1, solve the diagonal system.
    let mut x = [0.0; D];
    let free = cols[D - 1];
    x[free] = 1.0;
    for r in 0..m {
        x[cols[r]] = -rows[r][free] / rows[r][cols[r]];
    }
    let n = dot(&x, &x).sqrt();
    if !n.is_finite() || n == 0.0 {
        return None;
    }
    for v in &mut x {
        *v /= n;
    }
    Some(x)
}

/// An incremental hull under construction.
struct Builder<const D: usize> {
    hull: Hull<D>,
    inside: [f64; D],
    scale: f64,
    eps: f64,
    in_hull: Vec<bool>,
    mark: Vec<u32>,
    stamp: u32,
    visible: Vec<u32>,
    stack: Vec<u32>,
    ridge_map: HashMap<[u16; D], (u32, usize)>,
}

impl<const D: usize> Builder<D> {
    /// Joggles the points by `joggle` of the set's size (none when 0) and builds the
    /// starting simplex; `None` when they do not span D dimensions. Points less than `eps`
    /// of the size above a facet count as on it.
    fn new(points: &[[f64; D]], joggle: f64, eps: f64) -> Option<Builder<D>> {
        let n = points.len();
        if n <= D || n > u16::MAX as usize {
            return None;
        }
        let scale = points
            .iter()
            .map(|p| dot(p, p).sqrt())
            .fold(0.0f64, f64::max)
            .max(1e-300);
        // Deterministic joggle into general position.
        let mut rng = crate::math::Rng::new(0x9e37_79b9);
        let pts: Vec<[f64; D]> = if joggle > 0.0 {
            points
                .iter()
                .map(|p| {
                    let mut q = *p;
                    for v in &mut q {
                        *v += (rng.uniform() * 2.0 - 1.0) * joggle * scale;
                    }
                    q
                })
                .collect()
        } else {
            points.to_vec()
        };
        // Starting simplex: greedily the point farthest from the affine span so far.
        let mut chosen: Vec<usize> = Vec::with_capacity(D + 1);
        let mut basis: Vec<[f64; D]> = Vec::with_capacity(D);
        let first = (0..n)
            .max_by(|&a, &b| dot(&pts[a], &pts[a]).total_cmp(&dot(&pts[b], &pts[b])))
            .expect("points");
        chosen.push(first);
        let residual = |p: &[f64; D], basis: &[[f64; D]]| -> [f64; D] {
            let mut r: [f64; D] = std::array::from_fn(|k| p[k] - pts[first][k]);
            for b in basis {
                let d = dot(&r, b);
                for k in 0..D {
                    r[k] -= d * b[k];
                }
            }
            r
        };
        for _ in 0..D {
            let mut best = (usize::MAX, 0.0);
            for (i, p) in pts.iter().enumerate() {
                if chosen.contains(&i) {
                    continue;
                }
                let r = residual(p, &basis);
                let len = dot(&r, &r).sqrt();
                if len > best.1 {
                    best = (i, len);
                }
            }
            if best.0 == usize::MAX || best.1 <= 1e-9 * scale {
                return None;
            }
            let mut r = residual(&pts[best.0], &basis);
            let len = dot(&r, &r).sqrt();
            for v in &mut r {
                *v /= len;
            }
            basis.push(r);
            chosen.push(best.0);
        }
        let mut inside = [0.0; D];
        for &c in &chosen {
            for k in 0..D {
                inside[k] += pts[c][k] / (D + 1) as f64;
            }
        }
        let mut hull = Hull {
            points: pts,
            facets: Vec::with_capacity(64 * D),
        };
        // Facets of the simplex: facet f omits chosen[f].
        for omit in 0..=D {
            let verts: Vec<u16> = chosen
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != omit)
                .map(|(_, &v)| v as u16)
                .collect();
            let verts: [u16; D] = verts.try_into().expect("D vertices");
            let (normal, offset) = plane(&hull.points, &verts, &inside, scale)?;
            hull.facets.push(Facet {
                verts,
                normal,
                offset,
                neighbors: [0; D],
                alive: true,
            });
        }
        // Across the ridge without vertex chosen[g] lies facet g.
        for f in 0..=D {
            for k in 0..D {
                let v = hull.facets[f].verts[k];
                let g = chosen
                    .iter()
                    .position(|&c| c as u16 == v)
                    .expect("vertex of simplex");
                hull.facets[f].neighbors[k] = g as u32;
            }
        }
        let mut in_hull = vec![false; n];
        for &c in &chosen {
            in_hull[c] = true;
        }
        Some(Builder {
            hull,
            inside,
            scale,
            eps: eps * scale,
            in_hull,
            mark: Vec::new(),
            stamp: 0,
            visible: Vec::new(),
            stack: Vec::new(),
            ridge_map: HashMap::new(),
        })
    }

    #[inline]
    fn above(&self, f: usize, x: &[f64; D]) -> f64 {
        let fc = &self.hull.facets[f];
        dot(&fc.normal, x) - fc.offset
    }

    /// Adds point `p`, which facet `start` sees: its visible facets are replaced by a cone
    /// over their horizon. Returns the range of new facet ids; `None` on numerical failure.
    fn add(&mut self, p: usize, start: u32) -> Option<std::ops::Range<usize>> {
        let x = self.hull.points[p];
        self.in_hull[p] = true;
        self.stamp += 1;
        let stamp = self.stamp;
        if self.mark.len() < self.hull.facets.len() {
            self.mark.resize(self.hull.facets.len(), 0);
        }
        self.visible.clear();
        self.stack.clear();
        self.stack.push(start);
        self.mark[start as usize] = stamp;
        while let Some(f) = self.stack.pop() {
            self.visible.push(f);
            for k in 0..D {
                let g = self.hull.facets[f as usize].neighbors[k];
                if self.mark[g as usize] != stamp && self.above(g as usize, &x) > self.eps {
                    self.mark[g as usize] = stamp;
                    self.stack.push(g);
                }
            }
        }
        self.ridge_map.clear();
        let first_new = self.hull.facets.len();
        for vi in 0..self.visible.len() {
            let f = self.visible[vi];
            for k in 0..D {
                let g = self.hull.facets[f as usize].neighbors[k];
                if self.mark[g as usize] == stamp {
                    continue;
                }
                let mut verts = self.hull.facets[f as usize].verts;
                verts[k] = p as u16;
                let (normal, offset) = plane(&self.hull.points, &verts, &self.inside, self.scale)?;
                let id = self.hull.facets.len() as u32;
                let mut neighbors = [u32::MAX; D];
                neighbors[k] = g;
                for j in 0..D {
                    if self.hull.facets[g as usize].neighbors[j] == f {
                        self.hull.facets[g as usize].neighbors[j] = id;
                    }
                }
                self.hull.facets.push(Facet {
                    verts,
                    normal,
                    offset,
                    neighbors,
                    alive: true,
                });
            }
        }
        for &f in &self.visible {
            self.hull.facets[f as usize].alive = false;
        }
        // Link the new facets with each other across the ridges through p.
        for id in first_new..self.hull.facets.len() {
            let verts = self.hull.facets[id].verts;
            for j in 0..D {
                if verts[j] == p as u16 {
                    continue;
                }
                let mut key = verts;
                key[j] = u16::MAX;
                key.sort_unstable();
                match self.ridge_map.remove(&key) {
                    Some((other, oj)) => {
                        self.hull.facets[id].neighbors[j] = other;
                        self.hull.facets[other as usize].neighbors[oj] = id as u32;
                    }
                    None => {
                        self.ridge_map.insert(key, (id as u32, j));
                    }
                }
            }
        }
        if !self.ridge_map.is_empty() {
            // An unmatched ridge: the horizon was not closed (numerical trouble).
            return None;
        }
        Some(first_new..self.hull.facets.len())
    }
}

/// Joggle of [`convex_hull`] and [`inscribed_radius`], relative to the set's size.
const JOGGLE: f64 = 1e-10;
/// Tolerance of "above a facet" after joggling, relative to the set's size.
const EPS_JOGGLED: f64 = 1e-12;
/// Tolerance of "above a facet" without joggling, relative to the set's size.
const EPS_EXACT: f64 = 1e-10;

/// Builds the hull of `points` (at most 65,535), joggled into general position. `None`
/// when they do not span D dimensions.
pub fn convex_hull<const D: usize>(points: &[[f64; D]]) -> Option<Hull<D>> {
    build(Builder::new(points, JOGGLE, EPS_JOGGLED)?, points.len())
}

/// Builds the hull of `points` (at most 65,535) as given: no joggle, and points within
/// 1e-10 of the set's size of a facet's plane are not added. `None` when they do not span
/// D dimensions or the construction fails numerically.
pub fn convex_hull_unjoggled<const D: usize>(points: &[[f64; D]]) -> Option<Hull<D>> {
    build(Builder::new(points, 0.0, EPS_EXACT)?, points.len())
}

fn build<const D: usize>(mut b: Builder<D>, n: usize) -> Option<Hull<D>> {
    for p in 0..n {
        if b.in_hull[p] {
            continue;
        }
        let x = b.hull.points[p];
        let Some(start) =
            (0..b.hull.facets.len()).find(|&f| b.hull.facets[f].alive && b.above(f, &x) > b.eps)
        else {
            continue;
        };
        b.add(p, start as u32)?;
    }
    Some(b.hull)
}

/// The hyperplane through D points, oriented away from `inside`.
fn plane<const D: usize>(
    pts: &[[f64; D]],
    verts: &[u16; D],
    inside: &[f64; D],
    scale: f64,
) -> Option<([f64; D], f64)> {
    let base = pts[verts[0] as usize];
    let mut rows: Vec<[f64; D]> = (1..D)
        .map(|i| {
            let v = pts[verts[i] as usize];
            std::array::from_fn(|k| v[k] - base[k])
        })
        .collect();
    let mut n = null_vector(&mut rows, scale)?;
    let mut b = dot(&n, &base);
    if dot(&n, inside) > b {
        for v in &mut n {
            *v = -*v;
        }
        b = -b;
    }
    Some((n, b))
}

/// The hull construction failed numerically: a horizon that did not close, or a facet
/// through nearly dependent points. The set's value is unknown (not 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the convex hull failed numerically (a horizon did not close)")]
pub struct HullFailure;

/// [`try_inscribed_radius`], with a numerical failure read as 0.
pub fn inscribed_radius<const D: usize>(points: &[[f64; D]]) -> f64 {
    try_inscribed_radius(points).unwrap_or(0.0)
}

/// The distance from the origin to the boundary of the hull of `points`, 0 when the origin
/// is not strictly inside (or the points do not span D dimensions); an error when the
/// construction fails numerically.
///
/// Only the part of the hull near the origin is built (as in the expanding-polytope
/// algorithm): take the facet nearest the origin; if no point lies beyond it, it is a facet
/// of the full hull and its distance is the answer; otherwise add the farthest point beyond
/// it and repeat.
pub fn try_inscribed_radius<const D: usize>(points: &[[f64; D]]) -> Result<f64, HullFailure> {
    let Some(mut b) = Builder::new(points, JOGGLE, EPS_JOGGLED) else {
        return Ok(0.0);
    };
    let mut heap: std::collections::BinaryHeap<std::cmp::Reverse<(OrdF64, u32)>> =
        (0..b.hull.facets.len())
            .map(|f| std::cmp::Reverse((OrdF64(b.hull.facets[f].offset), f as u32)))
            .collect();
    let n = b.hull.points.len();
    while let Some(std::cmp::Reverse((_, f))) = heap.pop() {
        if !b.hull.facets[f as usize].alive {
            continue;
        }
        // The support point in the facet's normal direction.
        let mut best = (usize::MAX, b.eps);
        for p in 0..n {
            if b.in_hull[p] {
                continue;
            }
            let a = b.above(f as usize, &b.hull.points[p]);
            if a > best.1 {
                best = (p, a);
            }
        }
        if best.0 == usize::MAX {
            let r = b.hull.facets[f as usize].offset;
            return Ok(if r > 0.0 { r } else { 0.0 });
        }
        match b.add(best.0, f) {
            Some(new) => {
                for id in new {
                    heap.push(std::cmp::Reverse((
                        OrdF64(b.hull.facets[id].offset),
                        id as u32,
                    )));
                }
            }
            None => return Err(HullFailure),
        }
    }
    Ok(0.0)
}

/// f64 ordered by `total_cmp`, for the heap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OrdF64(f64);

impl Eq for OrdF64 {}

impl PartialOrd for OrdF64 {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for OrdF64 {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cross_polytope_and_cube_have_known_inradii() {
        // Cross-polytope +-e_i: facets at distance 1/sqrt(6).
        let mut pts = Vec::new();
        for i in 0..6 {
            let mut p = [0.0; 6];
            p[i] = 1.0;
            pts.push(p);
            p[i] = -1.0;
            pts.push(p);
        }
        let r = inscribed_radius(&pts);
        assert!((r - 1.0 / 6f64.sqrt()).abs() < 1e-8, "{r}");
        let h = convex_hull(&pts).unwrap();
        assert_eq!(h.facet_count(), 64);
        // The 6-cube: inradius 1.
        let cube: Vec<[f64; 6]> = (0..64)
            .map(|m: usize| std::array::from_fn(|k| if m >> k & 1 == 1 { 1.0 } else { -1.0 }))
            .collect();
        assert!((inscribed_radius(&cube) - 1.0).abs() < 1e-8);
        // The nearest-facet search agrees with the full hull.
        let mut rng = crate::math::Rng::new(2);
        for _ in 0..50 {
            let pts: Vec<[f64; 6]> = (0..40)
                .map(|_| std::array::from_fn(|_| rng.normal()))
                .collect();
            let full = convex_hull(&pts).unwrap();
            let m = full
                .facets()
                .map(|(_, b)| b)
                .fold(f64::INFINITY, f64::min)
                .max(0.0);
            assert!((inscribed_radius(&pts) - m).abs() < 1e-9);
        }
        // Shifted so the origin is outside: 0.
        let shifted: Vec<[f64; 6]> = cube
            .iter()
            .map(|p| std::array::from_fn(|k| p[k] + if k == 0 { 1.5 } else { 0.0 }))
            .collect();
        assert_eq!(inscribed_radius(&shifted), 0.0);
    }

    #[test]
    fn every_point_is_inside_every_facet() {
        let mut rng = crate::math::Rng::new(5);
        for _ in 0..20 {
            let pts: Vec<[f64; 6]> = (0..40)
                .map(|_| std::array::from_fn(|_| rng.normal()))
                .collect();
            let h = convex_hull(&pts).unwrap();
            for (n, b) in h.facets() {
                for p in &h.points {
                    assert!(dot(n, p) <= b + 1e-9, "{} > {b}", dot(n, p));
                }
            }
        }
    }
}
