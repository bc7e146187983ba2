//! The force-closure error of DFC (Liu et al. 2021), per object:
//!
//!   E_FC = || G n ||^2 = || sum_i n_i ||^2 + || sum_i ((x_i - c) / r) x n_i ||^2
//!
//! with contacts x_i, unit object normals n_i at the contacts, torques taken about the
//! object's centre of mass c, with arms in metres (r = 1, the reference implementation's
//! choice) or divided by the object's maximum radius r (dimensionless). Zero means the contact normals can balance any small disturbance by
//! equal pushes; a one-sided grasp scores about the square of the number of contacts.
//! The margin variant returns relu(E - margin).

use nalgebra::Vector3;

/// The error and its gradients with respect to each contact position and normal (added to
/// `grad_x` and `grad_n`, scaled by `weight`).
#[allow(clippy::too_many_arguments)]
pub fn force_closure_error(
    x: &[Vector3<f64>],
    n: &[Vector3<f64>],
    centre: &Vector3<f64>,
    radius: f64,
    margin: f64,
    weight: f64,
    grad_x: &mut [Vector3<f64>],
    grad_n: &mut [Vector3<f64>],
) -> f64 {
    let inv_r = 1.0 / radius;
    let mut f = Vector3::zeros();
    let mut t = Vector3::zeros();
    for (xi, ni) in x.iter().zip(n) {
        f += ni;
        t += ((xi - centre) * inv_r).cross(ni);
    }
    let e = f.norm_squared() + t.norm_squared();
    if e <= margin {
        return 0.0;
    }
    for i in 0..x.len() {
        let a = (x[i] - centre) * inv_r;
        grad_n[i] += (f * 2.0 + t.cross(&a) * 2.0) * weight;
        grad_x[i] += n[i].cross(&t) * (2.0 * inv_r * weight);
    }
    e - margin
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fc(x: &[Vector3<f64>], n: &[Vector3<f64>]) -> f64 {
        let mut gx = vec![Vector3::zeros(); x.len()];
        let mut gn = vec![Vector3::zeros(); x.len()];
        force_closure_error(x, n, &Vector3::zeros(), 0.03, 0.0, 1.0, &mut gx, &mut gn)
    }

    #[test]
    fn opposing_contacts_on_a_sphere_score_zero_one_sided_high() {
        let r = 0.03;
        // Four contacts: two antipodal pairs, normals outward.
        let dirs = [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y()];
        let x: Vec<Vector3<f64>> = dirs.iter().map(|d| d * r).collect();
        assert!(fc(&x, &dirs) < 1e-20);
        // All four on one side.
        let side: Vec<Vector3<f64>> = [(0.1, 0.0), (-0.1, 0.0), (0.0, 0.1), (0.0, -0.1)]
            .iter()
            .map(|(a, b)| Vector3::new(*a, *b, 1.0).normalize())
            .collect();
        let x: Vec<Vector3<f64>> = side.iter().map(|d| d * r).collect();
        assert!(fc(&x, &side) > 15.0);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let mut rng = crate::math::Rng::new(1);
        let mut v = || {
            Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            )
        };
        let x: Vec<Vector3<f64>> = (0..4).map(|_| v() * 0.03).collect();
        let n: Vec<Vector3<f64>> = (0..4).map(|_| v()).collect();
        let c = v() * 0.01;
        let e = |x: &[Vector3<f64>], n: &[Vector3<f64>]| {
            let mut gx = vec![Vector3::zeros(); 4];
            let mut gn = vec![Vector3::zeros(); 4];
            force_closure_error(x, n, &c, 0.04, 0.0, 1.0, &mut gx, &mut gn)
        };
        let mut gx = vec![Vector3::zeros(); 4];
        let mut gn = vec![Vector3::zeros(); 4];
        force_closure_error(&x, &n, &c, 0.04, 0.0, 1.0, &mut gx, &mut gn);
        let h = 1e-7;
        for i in 0..4 {
            for k in 0..3 {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i][k] += h;
                xm[i][k] -= h;
                let fd = (e(&xp, &n) - e(&xm, &n)) / (2.0 * h);
                assert!((fd - gx[i][k]).abs() < 1e-5 * fd.abs().max(1.0));
                let (mut np, mut nm) = (n.clone(), n.clone());
                np[i][k] += h;
                nm[i][k] -= h;
                let fd = (e(&x, &np) - e(&x, &nm)) / (2.0 * h);
                assert!((fd - gn[i][k]).abs() < 1e-5 * fd.abs().max(1.0));
            }
        }
    }
}
