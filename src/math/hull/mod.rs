//! Convex hulls, one module for every dimension the project needs:
//!
//! - `dim`: D-dimensional hulls (beneath-beyond, joggled into general position) and the
//!   inscribed radius about the origin: the 6-D wrench space of Q1;
//! - `triangles`: 3-D hulls as outward triangles, exactly on the points (parry's quickhull):
//!   the faces an object can rest on;
//! - `planar`: 2-D hulls: the outline of a resting face.
//!
//! The 3-D hull and the D = 3 case of `dim` ([`convex_hull_unjoggled`]) agree on which
//! points are hull vertices (tested); the D-dimensional hull stays ours for Q1 (checked
//! against scipy's qhull).

mod dim;
mod planar;
mod triangles;

pub use dim::{
    Hull, HullFailure, convex_hull, convex_hull_unjoggled, inscribed_radius, try_inscribed_radius,
};
pub use planar::planar_hull;
pub use triangles::{HullMesh, TriangleHull, convex_hull_3d, triangulated_hull};

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;

    #[test]
    fn the_3d_hulls_agree_on_their_vertices() {
        let mut rng = crate::math::Rng::new(11);
        for _ in 0..20 {
            let pts: Vec<Vector3<f64>> = (0..200)
                .map(|_| Vector3::new(rng.normal(), rng.normal(), 0.3 * rng.normal()))
                .collect();
            let tri = triangulated_hull(&pts).unwrap();
            let mut a: Vec<usize> = tri.triangles.iter().flatten().copied().collect();
            a.sort_unstable();
            a.dedup();
            let arr: Vec<[f64; 3]> = pts.iter().map(|p| [p.x, p.y, p.z]).collect();
            let dim = convex_hull_unjoggled(&arr).unwrap();
            let mut b: Vec<usize> = dim.facet_vertices().flat_map(|(v, _)| v).collect();
            b.sort_unstable();
            b.dedup();
            assert_eq!(a, b);
            // Euler: a triangulated sphere has 2V - 4 triangles.
            assert_eq!(tri.triangles.len(), 2 * a.len() - 4);
            assert_eq!(dim.facet_count(), 2 * b.len() - 4);
        }
    }

    #[test]
    fn a_square_outline_keeps_its_corners() {
        use nalgebra::Vector2;
        let mut pts = vec![
            Vector2::new(0.0, 0.0),
            Vector2::new(1.0, 0.0),
            Vector2::new(1.0, 1.0),
            Vector2::new(0.0, 1.0),
        ];
        pts.extend((1..10).map(|i| Vector2::new(0.1 * f64::from(i), 0.5)));
        pts.push(Vector2::new(0.5, 0.0)); // on an edge: dropped
        let h = planar_hull(&pts);
        assert_eq!(h.len(), 4);
        assert!(h.contains(&Vector2::new(1.0, 1.0)));
    }
}
