//! Ferrari-Canny Q1: the radius of the largest ball about the origin inside the convex hull
//! of the contact wrenches (0 when the origin is outside).
//!
//! Each contact (position x on the object's surface, outward normal n) contributes the
//! edges of a friction pyramid: f_k = -n + mu (cos a_k t1 + sin a_k t2), k = 0..edges, with
//! unit normal component and t1, t2 an orthonormal tangent basis; the wrench is
//! w_k = [f_k; (x - c) x f_k / r], torques about the centre of mass c normalised by the
//! object's maximum radius r. The hull is exact (see `hull`).

use nalgebra::Vector3;

use crate::math::{HullFailure, try_inscribed_radius};

/// A contact on an object: surface position and outward normal (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Position on the object's surface.
    pub pos: Vector3<f64>,
    /// Outward unit normal of the object there.
    pub normal: Vector3<f64>,
}

/// The wrenches of a set of contacts.
pub fn contact_wrenches(
    contacts: &[Contact],
    centre: &Vector3<f64>,
    radius: f64,
    mu: f64,
    edges: usize,
) -> Vec<[f64; 6]> {
    let mut out = Vec::with_capacity(contacts.len() * edges);
    for c in contacts {
        let n_in = -c.normal.normalize();
        let helper = if n_in.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let t1 = (helper - n_in * n_in.dot(&helper)).normalize();
        let t2 = n_in.cross(&t1);
        let arm = (c.pos - centre) / radius;
        for k in 0..edges {
            let a = std::f64::consts::TAU * k as f64 / edges as f64;
            let f = n_in + (t1 * a.cos() + t2 * a.sin()) * mu;
            let t = arm.cross(&f);
            out.push([f.x, f.y, f.z, t.x, t.y, t.z]);
        }
    }
    out
}

/// Q1 of a set of contacts on one object (a numerical failure of the hull reads as 0; see
/// [`try_q1`]).
pub fn q1(contacts: &[Contact], centre: &Vector3<f64>, radius: f64, mu: f64, edges: usize) -> f64 {
    try_q1(contacts, centre, radius, mu, edges).unwrap_or(0.0)
}

/// Q1 of a set of contacts on one object, or the hull's numerical failure (the value is
/// then unknown, not 0).
pub fn try_q1(
    contacts: &[Contact],
    centre: &Vector3<f64>,
    radius: f64,
    mu: f64,
    edges: usize,
) -> Result<f64, HullFailure> {
    if contacts.is_empty() {
        return Ok(0.0);
    }
    try_inscribed_radius(&contact_wrenches(contacts, centre, radius, mu, edges))
}
