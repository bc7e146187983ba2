//! Link-attached point sets: penetration points spread over all collision geometry in
//! proportion to area, contact candidates on the palmar side of each link, keypoints.
//! Points are grouped by link so that kinematics runs one tight loop per link.

use nalgebra::Vector3;

use super::geometry::{Shape, SurfacePoint, apportion};
use super::model::HandModel;

/// Points attached to links, grouped by link, with unit normals (zero where a point has
/// none, such as keypoints).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointSet {
    /// Link of each point.
    pub link: Vec<usize>,
    /// Position in the link frame.
    pub local: Vec<[f64; 3]>,
    /// Outward normal in the link frame.
    pub normals: Vec<[f64; 3]>,
    /// `(link, start, end)` of each group.
    pub ranges: Vec<(usize, usize, usize)>,
}

impl PointSet {
    /// Builds a set from `(link, position, normal)`, grouping by link (stable within a link).
    pub fn from_points(mut pts: Vec<(usize, Vector3<f64>, Vector3<f64>)>) -> PointSet {
        pts.sort_by_key(|p| p.0);
        let mut set = PointSet::default();
        for (l, p, n) in pts {
            set.push(l, &p, &n);
        }
        set
    }

    /// Appends a point; consecutive points of one link share a group.
    pub fn push(&mut self, link: usize, pos: &Vector3<f64>, normal: &Vector3<f64>) {
        if self.ranges.last().is_none_or(|r| r.0 != link) {
            self.ranges.push((link, self.link.len(), self.link.len()));
        }
        self.link.push(link);
        self.local.push([pos.x, pos.y, pos.z]);
        self.normals.push([normal.x, normal.y, normal.z]);
        self.ranges.last_mut().expect("pushed").2 += 1;
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.link.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.link.is_empty()
    }
}

impl HandModel {
    /// `count` points spread over every collision primitive in proportion to its area.
    pub fn penetration_points(&self, count: usize) -> PointSet {
        let prims: Vec<(usize, &super::geometry::Primitive)> = self
            .links
            .iter()
            .enumerate()
            .flat_map(|(l, link)| link.geometry.iter().map(move |p| (l, p)))
            .collect();
        let areas: Vec<f64> = prims.iter().map(|(_, p)| p.shape.area()).collect();
        let mut pts = Vec::with_capacity(count);
        for ((l, prim), n) in prims.iter().zip(apportion(count, &areas)) {
            for s in prim.surface_samples_link(n) {
                pts.push((*l, s.pos, s.normal));
            }
        }
        PointSet::from_points(pts)
    }

    /// About `per_link` contact candidates on the palmar side of every link with collision
    /// geometry: on capsules and cylinders a band of stations along the link at +-30 degrees
    /// about the palmar direction; on boxes a grid on the face that looks most palmar (the
    /// palm gets twice as many). Normals are the surface normals.
    pub fn contact_candidates(&self, per_link: usize) -> PointSet {
        let mut pts = Vec::new();
        let palm = self.palm_link.unwrap_or(0);
        for (l, link) in self.links.iter().enumerate() {
            let Some(first) = link.geometry.first() else {
                continue;
            };
            let palmar = if l == palm {
                Some(self.palm_normal)
            } else {
                self.palmar_direction(l)
            };
            let Some(palmar) = palmar else { continue };
            let count = if l == palm { 2 * per_link } else { per_link };
            // The largest primitive of the link carries its candidates.
            let prim = link
                .geometry
                .iter()
                .max_by(|a, b| a.shape.area().total_cmp(&b.shape.area()))
                .unwrap_or(first);
            let local_palmar = prim.rot.transpose() * palmar;
            let samples = palmar_samples(&prim.shape, &local_palmar, count);
            for s in samples {
                pts.push((l, prim.rot * s.pos + prim.pos, prim.rot * s.normal));
            }
        }
        PointSet::from_points(pts)
    }

    /// The keypoints as a point set (in keypoint order) and their names.
    pub fn keypoint_set(&self) -> (PointSet, Vec<String>) {
        // In keypoint order: a link that appears twice apart gets two groups.
        let mut set = PointSet::default();
        let mut names = Vec::new();
        for k in &self.keypoints {
            let l = self.link_index(&k.link).expect("keypoint links exist");
            set.push(l, &Vector3::from(k.xyz), &Vector3::zeros());
            names.push(k.name.clone());
        }
        (set, names)
    }
}

/// Points on the palmar side of a shape; `palmar` is a unit direction in the shape frame.
fn palmar_samples(shape: &Shape, palmar: &Vector3<f64>, n: usize) -> Vec<SurfacePoint> {
    let mut out = Vec::with_capacity(n);
    match *shape {
        Shape::Capsule {
            radius,
            half_length,
        }
        | Shape::Cylinder {
            radius,
            half_length,
        } => {
            // Palmar direction projected across the axis; two rows at +-30 degrees.
            let across = Vector3::new(palmar.x, palmar.y, 0.0);
            let across = if across.norm() > 1e-9 {
                across.normalize()
            } else {
                Vector3::x()
            };
            let side = Vector3::z().cross(&across);
            let rows = if n >= 4 { 2 } else { 1 };
            let stations = n.div_ceil(rows);
            let mut k = 0;
            for s in 0..stations {
                let z = -half_length + 2.0 * half_length * (s as f64 + 0.5) / stations as f64;
                for r in 0..rows {
                    if k == n {
                        break;
                    }
                    let angle = if rows == 1 {
                        0.0
                    } else if r == 0 {
                        -std::f64::consts::FRAC_PI_6
                    } else {
                        std::f64::consts::FRAC_PI_6
                    };
                    let normal = across * angle.cos() + side * angle.sin();
                    out.push(SurfacePoint {
                        pos: normal * radius + Vector3::new(0.0, 0.0, z),
                        normal,
                    });
                    k += 1;
                }
            }
        }
        Shape::Sphere { radius } => {
            // A cap of directions around the palmar one.
            for d in super::geometry::fibonacci_sphere(4 * n) {
                if out.len() == n {
                    break;
                }
                if d.dot(palmar) > 0.5 {
                    out.push(SurfacePoint {
                        pos: d * radius,
                        normal: d,
                    });
                }
            }
        }
        Shape::Box { half } => {
            // A near-square grid on the face whose normal is closest to the palmar direction.
            let axis = (0..3)
                .max_by(|&a, &b| palmar[a].abs().total_cmp(&palmar[b].abs()))
                .unwrap_or(1);
            let sign = if palmar[axis] >= 0.0 { 1.0 } else { -1.0 };
            out.extend(super::geometry::box_face_grid(&half, axis, sign, n));
        }
    }
    out
}
