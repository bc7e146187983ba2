//! Rotations: the 6-D representation of the hand's root rotation (first two columns of R,
//! Gram-Schmidt), its derivative, roll-pitch-yaw (URDF) and Rodrigues' formula.
//!
//! R = [b1 b2 b3] with b1 = a1/|a1|, b2 = normalise(a2 - (b1.a2) b1), b3 = b1 x b2, for
//! rot6d = (a1, a2). A change (da1, da2) turns R by the angular velocity
//!
//!   w = b1 [(b3.da2)/n2 - (b1.a2)(b3.da1)/(n1 n2)] - b2 (b3.da1)/n1 + b3 (b2.da1)/n1
//!
//! (n1 = |a1|, n2 = |a2 - (b1.a2) b1|), which gives the gradient of any function of R from
//! the torque tau = dE/dw alone: dE/da1 = -(b1.a2)/(n1 n2) tau1 b3 - tau2/n1 b3 + tau3/n1 b2,
//! dE/da2 = tau1/n2 b3, with tau_k = tau.b_k.

use nalgebra::{Matrix3, Vector3};

/// The rotation of a 6-D representation (columns a1 = rot6d[0..3], a2 = rot6d[3..6]).
/// Degenerate inputs (zero or parallel columns) give the nearest well-defined frame.
pub fn rot6d_to_matrix(r: &[f64]) -> Matrix3<f64> {
    let f = Rot6dFrame::new(r);
    Matrix3::from_columns(&[f.b1, f.b2, f.b3])
}

/// The 6-D representation of a rotation: its first two columns.
pub fn matrix_to_rot6d(m: &Matrix3<f64>) -> [f64; 6] {
    [
        m[(0, 0)],
        m[(1, 0)],
        m[(2, 0)],
        m[(0, 1)],
        m[(1, 1)],
        m[(2, 1)],
    ]
}

/// The orthonormal frame of a 6-D representation with what its derivative needs.
#[derive(Debug, Clone, Copy)]
pub struct Rot6dFrame {
    /// First column of R.
    pub b1: Vector3<f64>,
    /// Second column of R.
    pub b2: Vector3<f64>,
    /// Third column of R.
    pub b3: Vector3<f64>,
    n1: f64,
    n2: f64,
    b1_dot_a2: f64,
}

impl Rot6dFrame {
    /// Gram-Schmidt of (a1, a2).
    pub fn new(r: &[f64]) -> Rot6dFrame {
        let a1 = Vector3::new(r[0], r[1], r[2]);
        let a2 = Vector3::new(r[3], r[4], r[5]);
        let mut n1 = a1.norm();
        let b1 = if n1 > 1e-12 {
            a1 / n1
        } else {
            n1 = 1e-12;
            Vector3::x()
        };
        let d = b1.dot(&a2);
        let u2 = a2 - b1 * d;
        let mut n2 = u2.norm();
        let b2 = if n2 > 1e-12 {
            u2 / n2
        } else {
            n2 = 1e-12;
            any_perpendicular(&b1)
        };
        Rot6dFrame {
            b1,
            b2,
            b3: b1.cross(&b2),
            n1,
            n2,
            b1_dot_a2: d,
        }
    }

    /// Adds to `out[0..6]` the gradient with respect to (a1, a2) of a function whose
    /// gradient with respect to the rotation's angular velocity (world frame) is `torque`.
    pub fn backward_torque(&self, torque: &Vector3<f64>, out: &mut [f64]) {
        let t1 = torque.dot(&self.b1);
        let t2 = torque.dot(&self.b2);
        let t3 = torque.dot(&self.b3);
        let ga1 = self.b3 * (-self.b1_dot_a2 / (self.n1 * self.n2) * t1 - t2 / self.n1)
            + self.b2 * (t3 / self.n1);
        let ga2 = self.b3 * (t1 / self.n2);
        for k in 0..3 {
            out[k] += ga1[k];
            out[3 + k] += ga2[k];
        }
    }

    /// The 3x6 map from (da1, da2) to the angular velocity of R (world frame).
    pub fn omega_jacobian(&self) -> [[f64; 6]; 3] {
        let mut j = [[0.0; 6]; 3];
        let c1 = -self.b1_dot_a2 / (self.n1 * self.n2);
        for row in 0..3 {
            for k in 0..3 {
                // w = b1 (c1 b3.da1 + b3.da2/n2) - b2 (b3.da1)/n1 + b3 (b2.da1)/n1
                j[row][k] = self.b1[row] * c1 * self.b3[k] - self.b2[row] * self.b3[k] / self.n1
                    + self.b3[row] * self.b2[k] / self.n1;
                j[row][3 + k] = self.b1[row] * self.b3[k] / self.n2;
            }
        }
        j
    }
}

fn any_perpendicular(v: &Vector3<f64>) -> Vector3<f64> {
    let other = if v.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    (other - v * v.dot(&other)).normalize()
}

/// URDF roll-pitch-yaw (fixed axes x, then y, then z): R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn rpy_to_matrix(rpy: [f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// Rotation by `angle` about the unit vector `axis` (Rodrigues).
#[inline]
pub fn axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rot6d_round_trips_and_is_orthonormal() {
        let m = rpy_to_matrix([0.3, -1.1, 2.0]);
        let r = matrix_to_rot6d(&m);
        assert!((rot6d_to_matrix(&r) - m).norm() < 1e-12);
        let skewed = [2.0, 0.1, -0.3, 0.5, 1.5, 0.2];
        let m = rot6d_to_matrix(&skewed);
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rpy_matches_successive_rotations() {
        let rpy = [0.4, 0.7, -0.2];
        let want = axis_angle(&Vector3::z(), rpy[2])
            * axis_angle(&Vector3::y(), rpy[1])
            * axis_angle(&Vector3::x(), rpy[0]);
        assert!((rpy_to_matrix(rpy) - want).norm() < 1e-12);
    }

    #[test]
    fn torque_gradient_matches_finite_differences() {
        // E(R) = w . (R v): its angular-velocity gradient is (R v) x w.
        let w = Vector3::new(0.3, -0.8, 0.5);
        let v = Vector3::new(1.0, 2.0, -0.5);
        let e = |r: &[f64]| w.dot(&(rot6d_to_matrix(r) * v));
        let r = [1.2, 0.3, -0.4, 0.2, 0.9, 0.6];
        let f = Rot6dFrame::new(&r);
        let torque = (rot6d_to_matrix(&r) * v).cross(&w);
        let mut g = [0.0; 6];
        f.backward_torque(&torque, &mut g);
        for i in 0..6 {
            let h = 1e-6;
            let mut rp = r;
            rp[i] += h;
            let mut rm = r;
            rm[i] -= h;
            let fd = (e(&rp) - e(&rm)) / (2.0 * h);
            assert!((fd - g[i]).abs() < 1e-8, "{i}: {fd} vs {}", g[i]);
        }
        // And the Jacobian gives the same numbers.
        let j = f.omega_jacobian();
        for i in 0..6 {
            let gi: f64 = (0..3).map(|k| torque[k] * j[k][i]).sum();
            assert!((gi - g[i]).abs() < 1e-12);
        }
    }
}
