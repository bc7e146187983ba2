//! Initial proposals around a placement: the palm above the objects, facing them, tilted
//! at random within a cone about the vertical, at a random standoff along its normal, with
//! a random roll; joints uniform in the lower half of their ranges; contacts drawn
//! uniformly from the candidates.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::hand::matrix_to_rot6d;
use crate::math::Rng;
use crate::scene::{HandSetup, Scene};

/// Initialisation settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitOptions {
    /// Nearest palm-centre distance from the objects' centre (m).
    pub standoff_min: f64,
    /// Farthest palm-centre distance from the objects' centre (m).
    pub standoff_max: f64,
    /// Largest tilt of the approach direction from vertical (degrees).
    pub max_tilt_deg: f64,
    /// Fraction of each joint's range, from its lower limit, that joints start in.
    pub joint_fraction: f64,
}

impl Default for InitOptions {
    fn default() -> Self {
        InitOptions {
            standoff_min: 0.2,
            standoff_max: 0.3,
            max_tilt_deg: 60.0,
            joint_fraction: 0.5,
        }
    }
}

/// An initial hand state and contacts (`per_object` per object).
pub fn initial_proposal(
    hand: &HandSetup,
    scene: &Scene,
    opts: &InitOptions,
    per_object: usize,
    rng: &mut Rng,
) -> (Vec<f64>, Vec<u16>) {
    let model = &hand.model;
    // Approach direction: uniform over the spherical cap within max_tilt of +z.
    let cos_max = opts.max_tilt_deg.to_radians().cos();
    let z = 1.0 - rng.uniform() * (1.0 - cos_max);
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let dir = Vector3::new(r * phi.cos(), r * phi.sin(), z);
    let centre = scene.mean_centre();
    let standoff = rng.range(opts.standoff_min, opts.standoff_max);
    let palm_world = centre + dir * standoff;
    // Palm frame: palmar normal -> -dir; the finger direction at a random roll about dir.
    let n_p = model.palm_normal.normalize();
    let z_p = {
        let zz = Vector3::z() - n_p * n_p.dot(&Vector3::z());
        if zz.norm() > 1e-6 {
            zz.normalize()
        } else {
            (Vector3::x() - n_p * n_p.x).normalize()
        }
    };
    let local = Matrix3::from_columns(&[n_p, z_p, n_p.cross(&z_p)]);
    let e1 = -dir;
    let helper = if e1.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let a = (helper - e1 * e1.dot(&helper)).normalize();
    let b = e1.cross(&a);
    let roll = rng.range(0.0, std::f64::consts::TAU);
    let e2 = a * roll.cos() + b * roll.sin();
    let world = Matrix3::from_columns(&[e1, e2, e1.cross(&e2)]);
    let rot = world * local.transpose();
    let p = palm_world - rot * hand.palm_centre;
    let mut state = vec![0.0; model.state_len()];
    state[..3].copy_from_slice(&[p.x, p.y, p.z]);
    state[3..9].copy_from_slice(&matrix_to_rot6d(&rot));
    for (k, d) in model.dofs.iter().enumerate() {
        let (lo, hi) = if d.lower.is_finite() && d.upper.is_finite() {
            (d.lower, d.upper)
        } else {
            (-std::f64::consts::PI, std::f64::consts::PI)
        };
        state[9 + k] = lo + rng.uniform() * opts.joint_fraction * (hi - lo);
    }
    let n_cand = hand.contacts.len() as u64;
    let mut contacts = Vec::with_capacity(per_object * scene.bodies.len());
    for _ in &scene.bodies {
        for _ in 0..per_object {
            contacts.push(rng.below(n_cand) as u16);
        }
    }
    (state, contacts)
}
