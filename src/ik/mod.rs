//! Keypoint inverse kinematics: the hand state `[p, rot6d, q]` whose keypoints match given
//! target keypoints, for any hand with a keypoint sidecar.
//!
//! Damped least squares (Levenberg-Marquardt) on the analytic keypoint Jacobian of
//! [`Workspace::point_jacobian`], with the rotation updated on the manifold: the unknowns
//! are a position step, an angular velocity w (R <- exp(w) R, so the 6-D representation
//! never degenerates) and joint steps, clamped to the joint limits after every step
//! (projected LM). A step is kept only when it lowers the squared residual; the damping
//! grows (x4) on a rejected step and shrinks (/3) on a kept one. The start: joints at a
//! fraction of their range, the wrist rotation and position from a least-squares (Kabsch)
//! fit of that pose's keypoints to the targets. When the mean keypoint error stays above the
//! tolerance, the solve restarts from the next joint fraction and the best result is kept.
//! Every target is solved on its own (no shared state), so a batch gives the same states on
//! any number of threads.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;

use crate::hand::{HandModel, PointSet, Workspace, matrix_to_rot6d, rot6d_to_matrix};

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Levenberg-Marquardt iterations per start.
    pub iterations: usize,
    /// Stop (and do not restart) once the mean keypoint error is below this (m).
    pub tolerance_m: f64,
    /// Joint fractions of the starts, from each joint's lower limit (one start each, in
    /// order, until one converges).
    pub starts: &'static [f64],
    /// Initial damping, relative to the diagonal of J^T J.
    pub damping: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            iterations: 60,
            tolerance_m: 2e-5,
            starts: &[0.3, 0.6, 0.1, 0.85],
            damping: 1e-3,
        }
    }
}

/// The result of one solve.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// The hand state `[p, rot6d, q]`, joints within their limits.
    pub state: Vec<f64>,
    /// Mean distance between the state's keypoints and the targets (m; infinite when the
    /// targets are not finite numbers).
    pub mean_error_m: f64,
    /// Largest keypoint distance (m).
    pub max_error_m: f64,
    /// LM iterations taken, over all starts.
    pub iterations: usize,
    /// Starts used (1 when the first converged).
    pub starts: usize,
}

/// A keypoint IK solver for one hand: the model (rooted as the states are) and its keypoints.
pub struct Solver<'a> {
    model: &'a HandModel,
    keypoints: &'a PointSet,
    opts: IkOptions,
}

/// Scratch buffers of one solve.
struct Scratch {
    ws: Workspace,
    world: Vec<[f64; 3]>,
    jac: Vec<f64>,
}

impl<'a> Solver<'a> {
    /// A solver; `keypoints` are the model's keypoint set ([`HandModel::keypoint_set`]).
    pub fn new(model: &'a HandModel, keypoints: &'a PointSet, opts: IkOptions) -> Solver<'a> {
        Solver {
            model,
            keypoints,
            opts,
        }
    }

    /// Solves every target (each `3 * keypoints` numbers, x y z per keypoint) in parallel.
    pub fn solve_batch(&self, targets: &[Vec<f64>]) -> Vec<IkSolution> {
        targets
            .par_iter()
            .with_max_len(1)
            .map(|t| self.solve(t))
            .collect()
    }

    /// Solves one target.
    pub fn solve(&self, target: &[f64]) -> IkSolution {
        let k = self.keypoints.len();
        assert_eq!(target.len(), 3 * k, "3 numbers per keypoint");
        let mut s = Scratch {
            ws: self.model.workspace(),
            world: vec![[0.0; 3]; k],
            jac: vec![0.0; 3 * k * self.model.state_len()],
        };
        if target.iter().any(|v| !v.is_finite()) {
            // Nothing to fit: the first start's joints at the origin, an unbounded error.
            let mut state = self.model.zero_state();
            let f = self.opts.starts.first().copied().unwrap_or(0.5);
            for (v, d) in state[9..].iter_mut().zip(&self.model.dofs) {
                *v = joint_start(d.lower, d.upper, f);
            }
            return IkSolution {
                state,
                mean_error_m: f64::INFINITY,
                max_error_m: f64::INFINITY,
                iterations: 0,
                starts: 0,
            };
        }
        let mut best: Option<IkSolution> = None;
        let mut iterations = 0;
        for (i, &fraction) in self.opts.starts.iter().enumerate() {
            let start = self.start(target, fraction, &mut s);
            let (state, its) = self.refine(start, target, &mut s);
            iterations += its;
            let (mean, max) = self.errors(&state, target, &mut s);
            if best.as_ref().is_none_or(|b| mean < b.mean_error_m) {
                best = Some(IkSolution {
                    state,
                    mean_error_m: mean,
                    max_error_m: max,
                    iterations: 0,
                    starts: i + 1,
                });
            }
            if mean <= self.opts.tolerance_m {
                break;
            }
        }
        let mut best = best.expect("at least one start");
        best.iterations = iterations;
        best
    }

    /// Mean and largest keypoint distance of `state` to `target`.
    fn errors(&self, state: &[f64], target: &[f64], s: &mut Scratch) -> (f64, f64) {
        self.model.forward(state, &mut s.ws);
        s.ws.transform(self.keypoints, &mut s.world);
        let d: Vec<f64> = s
            .world
            .iter()
            .enumerate()
            .map(|(i, x)| {
                (Vector3::from(*x)
                    - Vector3::new(target[3 * i], target[3 * i + 1], target[3 * i + 2]))
                .norm()
            })
            .collect();
        let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
        (mean, d.iter().copied().fold(0.0, f64::max))
    }

    /// Joints at `fraction` of their range, the wrist fitted to the targets (Kabsch).
    fn start(&self, target: &[f64], fraction: f64, s: &mut Scratch) -> Vec<f64> {
        let mut state = self.model.zero_state();
        for (v, d) in state[9..].iter_mut().zip(&self.model.dofs) {
            *v = joint_start(d.lower, d.upper, fraction);
        }
        self.model.forward(&state, &mut s.ws);
        s.ws.transform(self.keypoints, &mut s.world);
        // Keypoints in the root frame at this pose (the root is at the origin, unrotated).
        let k = self.keypoints.len();
        let src: Vec<Vector3<f64>> = s.world.iter().map(|x| Vector3::from(*x)).collect();
        let dst: Vec<Vector3<f64>> = (0..k)
            .map(|i| Vector3::new(target[3 * i], target[3 * i + 1], target[3 * i + 2]))
            .collect();
        let (rot, pos) = kabsch(&src, &dst);
        state[..3].copy_from_slice(pos.as_slice());
        state[3..9].copy_from_slice(&matrix_to_rot6d(&rot));
        state
    }

    /// Levenberg-Marquardt from `state`; returns the final state and the iterations taken.
    fn refine(&self, mut state: Vec<f64>, target: &[f64], s: &mut Scratch) -> (Vec<f64>, usize) {
        let n_dof = self.model.dofs.len();
        let n = 6 + n_dof;
        let k = self.keypoints.len();
        let full = self.model.state_len();
        let mut lambda = self.opts.damping;
        // The scratch holds the forward kinematics of the current state throughout: posed
        // here, and by the trial that became the current state.
        let mut r = self.residual(&state, target, s);
        let mut cost = r.norm_squared();
        let mut taken = 0;
        for _ in 0..self.opts.iterations {
            taken += 1;
            s.ws.point_jacobian(self.model, self.keypoints, &s.world, &mut s.jac);
            let p = Vector3::new(state[0], state[1], state[2]);
            let mut j = DMatrix::<f64>::zeros(3 * k, n);
            for i in 0..k {
                let rel = Vector3::from(s.world[i]) - p;
                for c in 0..3 {
                    let row = 3 * i + c;
                    j[(row, c)] = 1.0;
                    for (d, col) in (0..n_dof).zip(6..) {
                        j[(row, col)] = s.jac[row * full + 9 + d];
                    }
                }
                // d x / d w_a = e_a x (x - p)
                for a in 0..3 {
                    let d = Vector3::ith(a, 1.0).cross(&rel);
                    for c in 0..3 {
                        j[(3 * i + c, 3 + a)] = d[c];
                    }
                }
            }
            let jtj = j.transpose() * &j;
            let jtr = j.transpose() * &r;
            let mut improved = false;
            for _ in 0..8 {
                let mut a = jtj.clone();
                for d in 0..n {
                    a[(d, d)] += lambda * jtj[(d, d)].max(1e-9) + 1e-12;
                }
                let Some(step) = a.cholesky().map(|c| c.solve(&jtr)) else {
                    lambda *= 4.0;
                    continue;
                };
                let trial = self.apply(&state, &step);
                let rt = self.residual(&trial, target, s);
                let c = rt.norm_squared();
                if c.is_finite() && c < cost {
                    state = trial;
                    r = rt;
                    cost = c;
                    lambda = (lambda / 3.0).max(1e-9);
                    improved = true;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved || cost / k as f64 <= (0.1 * self.opts.tolerance_m).powi(2) {
                break;
            }
        }
        (state, taken)
    }

    /// `state` moved by `step` = [dp, w, dq]: rotation on the manifold, joints clamped.
    fn apply(&self, state: &[f64], step: &DVector<f64>) -> Vec<f64> {
        let mut out = state.to_vec();
        for c in 0..3 {
            out[c] += step[c];
        }
        let w = Vector3::new(step[3], step[4], step[5]);
        let rot = rot6d_to_matrix(&state[3..9]);
        let turned = exp_so3(&w) * rot;
        out[3..9].copy_from_slice(&matrix_to_rot6d(&turned));
        for (d, dof) in self.model.dofs.iter().enumerate() {
            out[9 + d] = (state[9 + d] + step[6 + d]).clamp(dof.lower, dof.upper);
        }
        out
    }

    /// target - keypoints(state), stacked (forward kinematics left in the scratch).
    fn residual(&self, state: &[f64], target: &[f64], s: &mut Scratch) -> DVector<f64> {
        self.model.forward(state, &mut s.ws);
        s.ws.transform(self.keypoints, &mut s.world);
        DVector::from_iterator(
            target.len(),
            s.world.iter().flatten().zip(target).map(|(x, t)| t - x),
        )
    }
}

/// A joint's start value at `fraction` of its range; a joint without finite limits (a
/// continuous joint) starts at `fraction` of a turn around 0, within any one-sided limit.
fn joint_start(lower: f64, upper: f64, fraction: f64) -> f64 {
    if lower.is_finite() && upper.is_finite() {
        lower + fraction * (upper - lower)
    } else {
        (std::f64::consts::TAU * (fraction - 0.5)).clamp(lower, upper)
    }
}

/// The rotation exp([w]x) (Rodrigues).
fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let angle = w.norm();
    if angle < 1e-12 {
        return Matrix3::identity();
    }
    nalgebra::Rotation3::from_scaled_axis(*w).into_inner()
}

/// The rotation and translation (R, t) minimising sum |R a_i + t - b_i|^2 (Kabsch, with the
/// reflection fixed).
pub fn kabsch(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> (Matrix3<f64>, Vector3<f64>) {
    let n = a.len().max(1) as f64;
    let ca = a.iter().sum::<Vector3<f64>>() / n;
    let cb = b.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (x, y) in a.iter().zip(b) {
        h += (x - ca) * (y - cb).transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return (Matrix3::identity(), cb - ca);
    };
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    (r, cb - r * ca)
}
