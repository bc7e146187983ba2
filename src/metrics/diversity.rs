//! Diversity of a set of grasps: the mean over joints of the standard deviation of each
//! joint angle across the grasps, in degrees. (The paper says "variance"; the public code
//! reports this standard deviation, and so do we.)

/// Mean per-joint standard deviation (degrees) of joint vectors `q` (radians), each of
/// length `n_dof`; 0 for fewer than two grasps.
pub fn joint_diversity_deg(q: &[f32], n_dof: usize) -> f64 {
    if n_dof == 0 || q.len() < 2 * n_dof {
        return 0.0;
    }
    let n = q.len() / n_dof;
    let mut total = 0.0;
    for j in 0..n_dof {
        let mean: f64 = (0..n).map(|i| f64::from(q[i * n_dof + j])).sum::<f64>() / n as f64;
        let var: f64 = (0..n)
            .map(|i| (f64::from(q[i * n_dof + j]) - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        total += var.sqrt();
    }
    (total / n_dof as f64).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn diversity_of_known_sets() {
        // Two grasps, one joint: 0 and 2 rad -> std 1 rad.
        assert!((joint_diversity_deg(&[0.0, 2.0], 1) - 1f64.to_degrees()).abs() < 1e-9);
        // Identical grasps: 0.
        assert_eq!(joint_diversity_deg(&[0.3, 0.5, 0.3, 0.5], 2), 0.0);
        assert_eq!(joint_diversity_deg(&[0.3], 1), 0.0);
    }
}
