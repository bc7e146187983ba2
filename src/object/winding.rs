//! The generalised winding number of a triangle soup (Jacobson et al. 2013): the signed solid
//! angle the triangles subtend at a point, over 4 pi. It is 1 inside a closed, outward
//! surface and 0 outside, and degrades gracefully where the surface has holes, fins or
//! duplicated faces, which is why repaired meshes take their inside/outside from it.
//!
//! Evaluated hierarchically (Barill et al. 2018, first order): a bounding-volume hierarchy
//! whose nodes keep their triangles' vector area and area-weighted centre; a node seen from
//! farther than `FAR` times its radius contributes as a dipole, nearer nodes open up, and
//! leaves sum exact solid angles (Van Oosterom and Strackee 1983).

use std::f64::consts::PI;

use nalgebra::Vector3;

/// A node is replaced by its dipole when the point is this many node radii from its centre.
const FAR: f64 = 3.0;
/// Triangles per leaf.
const LEAF: usize = 4;

/// Triangles indexed for winding-number queries.
#[derive(Debug, Clone)]
pub struct WindingTree {
    tris: Vec<[Vector3<f64>; 3]>,
    nodes: Vec<Node>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    /// Area-weighted centre of the node's triangles.
    centre: Vector3<f64>,
    /// Sum of the triangles' vector areas (area times outward normal).
    area: Vector3<f64>,
    /// Largest distance from `centre` to a vertex of the node's triangles.
    radius: f64,
    /// Leaf: first triangle, count > 0. Inner: left child (right is left + 1), count == 0.
    start: u32,
    count: u32,
}

/// The signed solid angle of triangle `t` seen from `p` (positive from behind its
/// counter-clockwise face, i.e. from the inside of an outward surface).
#[inline]
pub fn solid_angle(p: &Vector3<f64>, t: &[Vector3<f64>; 3]) -> f64 {
    let a = t[0] - p;
    let b = t[1] - p;
    let c = t[2] - p;
    let (la, lb, lc) = (a.norm(), b.norm(), c.norm());
    let det = a.dot(&b.cross(&c));
    let div = la * lb * lc + a.dot(&b) * lc + a.dot(&c) * lb + b.dot(&c) * la;
    2.0 * det.atan2(div)
}

impl WindingTree {
    /// Indexes the triangles (vertex positions, counter-clockwise from outside).
    pub fn new(tris: Vec<[Vector3<f64>; 3]>) -> WindingTree {
        let mut tree = WindingTree {
            tris,
            nodes: Vec::new(),
        };
        if tree.tris.is_empty() {
            return tree;
        }
        let n = tree.tris.len();
        tree.nodes.push(tree.summary(0, n));
        let mut stack = vec![(0usize, 0usize, n)];
        while let Some((node, start, end)) = stack.pop() {
            if end - start <= LEAF {
                continue;
            }
            // Split at the median centroid along the longest axis of the centroids.
            let (lo, hi) = tree.tris[start..end].iter().fold(
                (
                    Vector3::repeat(f64::INFINITY),
                    Vector3::repeat(f64::NEG_INFINITY),
                ),
                |(lo, hi), t| {
                    let c = (t[0] + t[1] + t[2]) / 3.0;
                    (lo.inf(&c), hi.sup(&c))
                },
            );
            let axis = (hi - lo).imax();
            let mid = (start + end) / 2;
            tree.tris[start..end].select_nth_unstable_by(mid - start, |a, b| {
                (a[0][axis] + a[1][axis] + a[2][axis])
                    .total_cmp(&(b[0][axis] + b[1][axis] + b[2][axis]))
            });
            let left = tree.nodes.len();
            let (l, r) = (tree.summary(start, mid), tree.summary(mid, end));
            tree.nodes.push(l);
            tree.nodes.push(r);
            tree.nodes[node].start = left as u32;
            tree.nodes[node].count = 0;
            stack.push((left, start, mid));
            stack.push((left + 1, mid, end));
        }
        tree
    }

    /// A leaf node over triangles `start..end` (turned into an inner node when split).
    fn summary(&self, start: usize, end: usize) -> Node {
        let mut area = Vector3::zeros();
        let mut weighted = Vector3::zeros();
        let mut total = 0.0;
        for t in &self.tris[start..end] {
            let va = (t[1] - t[0]).cross(&(t[2] - t[0])) * 0.5;
            let a = va.norm();
            area += va;
            weighted += (t[0] + t[1] + t[2]) * (a / 3.0);
            total += a;
        }
        let centre = if total > 0.0 {
            weighted / total
        } else {
            self.tris[start][0]
        };
        let radius = self.tris[start..end]
            .iter()
            .flatten()
            .map(|v| (v - centre).norm())
            .fold(0.0, f64::max);
        Node {
            centre,
            area,
            radius,
            start: start as u32,
            count: (end - start) as u32,
        }
    }

    /// The winding number at `p`: about 1 inside, 0 outside.
    pub fn winding_number(&self, p: &Vector3<f64>) -> f64 {
        if self.nodes.is_empty() {
            return 0.0;
        }
        let mut sum = 0.0;
        // Median splits keep the depth under log2 of the triangle count, so a fixed stack
        // suffices (no allocation per query: the grid bake makes 262,144 of them).
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            let r = node.centre - p;
            let d = r.norm();
            if d > FAR * node.radius {
                sum += node.area.dot(&r) / (d * d * d);
            } else if node.count > 0 {
                let s = node.start as usize;
                for t in &self.tris[s..s + node.count as usize] {
                    sum += solid_angle(p, t);
                }
            } else {
                stack[sp] = node.start;
                stack[sp + 1] = node.start + 1;
                sp += 2;
            }
        }
        sum / (4.0 * PI)
    }

    /// The exact winding number (every triangle), for checks.
    pub fn winding_number_exact(&self, p: &Vector3<f64>) -> f64 {
        self.tris.iter().map(|t| solid_angle(p, t)).sum::<f64>() / (4.0 * PI)
    }
}
