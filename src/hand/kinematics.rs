//! Forward kinematics and its analytic gradient (Jacobian transpose).
//!
//! Forward: for every link, parents first, `R_c = R_p R_origin R(axis, q)` and
//! `t_c = t_p + R_p t_origin` (+ `R_c axis q` for prismatic joints); link-attached points
//! are `x = R_l x_local + t_l`.
//!
//! Backward: given dE/dx for link-attached points, each link collects the force
//! `F_l = sum g` and the torque about the world origin `T_l = sum x x g` of its points;
//! passing links children-first sums them over subtrees, and then
//!
//! - revolute joint with world axis a at o: dE/dq = a . (T_sub - o x F_sub);
//! - prismatic joint: dE/dq = a . F_sub;
//! - root position: dE/dp = F_total; root rotation: from the torque about p,
//!   `T_total - p x F_total`, through the 6-D representation (see `pose`);
//! - a coupled mimic joint adds `multiplier x` its own dE/dq to its master's.
//!
//! Cost O(points + links); nothing is allocated after [`HandModel::workspace`].

use nalgebra::{Matrix3, Vector3};

use super::model::{Drive, HandModel, JointKind};
use super::points::PointSet;
use super::pose::{Rot6dFrame, axis_angle};

/// Per-link poses and gradient accumulators for one hand state. Reuse it across calls.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// World rotation of each link.
    pub rot: Vec<Matrix3<f64>>,
    /// World position of each link frame.
    pub pos: Vec<Vector3<f64>>,
    force: Vec<Vector3<f64>>,
    torque: Vec<Vector3<f64>>,
    frame: Rot6dFrame,
}

impl HandModel {
    /// A workspace sized for this hand.
    pub fn workspace(&self) -> Workspace {
        let n = self.links.len();
        Workspace {
            rot: vec![Matrix3::identity(); n],
            pos: vec![Vector3::zeros(); n],
            force: vec![Vector3::zeros(); n],
            torque: vec![Vector3::zeros(); n],
            frame: Rot6dFrame::new(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
        }
    }

    /// Poses every link for `state = [p, rot6d, q]` and clears the gradient accumulators.
    pub fn forward(&self, state: &[f64], ws: &mut Workspace) {
        debug_assert_eq!(state.len(), self.state_len(), "state length");
        let q = &state[9..];
        ws.frame = Rot6dFrame::new(&state[3..9]);
        ws.rot[0] = Matrix3::from_columns(&[ws.frame.b1, ws.frame.b2, ws.frame.b3]);
        ws.pos[0] = Vector3::new(state[0], state[1], state[2]);
        for l in 1..self.links.len() {
            let j = &self.joints[self.links[l].joint.expect("non-root link")];
            let p = j.parent;
            let rp = ws.rot[p];
            let base_rot = rp * j.origin_rot;
            let base_pos = ws.pos[p] + rp * j.origin_pos;
            let value = self.joint_value(self.links[l].joint.expect("non-root"), q);
            match j.kind {
                JointKind::Revolute | JointKind::Continuous => {
                    ws.rot[l] = base_rot * axis_angle(&j.axis, value);
                    ws.pos[l] = base_pos;
                }
                JointKind::Prismatic => {
                    ws.rot[l] = base_rot;
                    ws.pos[l] = base_pos + base_rot * (j.axis * value);
                }
                JointKind::Fixed => {
                    ws.rot[l] = base_rot;
                    ws.pos[l] = base_pos;
                }
            }
        }
        ws.clear_gradient();
    }
}

/// Fills dE/dx (third argument) of state `i`'s world points (second argument).
pub type PointGradient<'a> = dyn Fn(usize, &[[f64; 3]], &mut [[f64; 3]]) + Sync + 'a;

impl HandModel {
    /// World positions of a point set for a batch of states (`states` holds `n` states of
    /// `state_len` numbers each; `out` gets `n * set.len()` points, state by state), on the
    /// rayon pool; one workspace per worker, no allocation per state.
    pub fn points_batch(&self, states: &[f64], set: &PointSet, out: &mut [[f64; 3]]) {
        use rayon::prelude::*;
        let len = self.state_len();
        assert_eq!(states.len() % len, 0, "whole states");
        assert_eq!(
            out.len(),
            states.len() / len * set.len(),
            "one point per state and point"
        );
        if set.is_empty() {
            return;
        }
        out.par_chunks_mut(set.len())
            .zip(states.par_chunks(len))
            .for_each_init(
                || self.workspace(),
                |ws, (o, s)| {
                    self.forward(s, ws);
                    ws.transform(set, o);
                },
            );
    }

    /// Gradients for a batch of states: `grad_points(i, world, grad)` fills dE/dx of state
    /// `i`'s points; `out` gets each state's dE/d(state) (same layout as `states`).
    pub fn gradient_batch(
        &self,
        states: &[f64],
        set: &PointSet,
        grad_points: &PointGradient<'_>,
        out: &mut [f64],
    ) {
        use rayon::prelude::*;
        let len = self.state_len();
        assert_eq!(states.len(), out.len(), "one gradient per state");
        out.par_chunks_mut(len)
            .zip(states.par_chunks(len))
            .enumerate()
            .for_each_init(
                || {
                    (
                        self.workspace(),
                        vec![[0.0; 3]; set.len()],
                        vec![[0.0; 3]; set.len()],
                    )
                },
                |(ws, x, g), (i, (o, s))| {
                    self.forward(s, ws);
                    ws.transform(set, x);
                    grad_points(i, x, g);
                    ws.accumulate(set, x, g);
                    o.iter_mut().for_each(|v| *v = 0.0);
                    ws.gradient(self, o);
                },
            );
    }
}

impl Workspace {
    /// Zeroes the force and torque accumulators.
    pub fn clear_gradient(&mut self) {
        self.force.iter_mut().for_each(|f| *f = Vector3::zeros());
        self.torque.iter_mut().for_each(|t| *t = Vector3::zeros());
    }

    /// World positions of a point set (after [`HandModel::forward`]).
    pub fn transform(&self, set: &PointSet, out: &mut [[f64; 3]]) {
        debug_assert_eq!(out.len(), set.len());
        for &(l, a, b) in &set.ranges {
            self.transform_link(l, &set.local[a..b], &mut out[a..b]);
        }
    }

    /// World positions of points `local` rigidly attached to link `l`.
    #[inline]
    pub fn transform_link(&self, l: usize, local: &[[f64; 3]], out: &mut [[f64; 3]]) {
        let r = &self.rot[l];
        let t = &self.pos[l];
        let (r00, r01, r02) = (r[(0, 0)], r[(0, 1)], r[(0, 2)]);
        let (r10, r11, r12) = (r[(1, 0)], r[(1, 1)], r[(1, 2)]);
        let (r20, r21, r22) = (r[(2, 0)], r[(2, 1)], r[(2, 2)]);
        for (o, p) in out.iter_mut().zip(local) {
            o[0] = r00 * p[0] + r01 * p[1] + r02 * p[2] + t.x;
            o[1] = r10 * p[0] + r11 * p[1] + r12 * p[2] + t.y;
            o[2] = r20 * p[0] + r21 * p[1] + r22 * p[2] + t.z;
        }
    }

    /// World directions of a point set's normals.
    pub fn rotate_normals(&self, set: &PointSet, out: &mut [[f64; 3]]) {
        for &(l, a, b) in &set.ranges {
            let r = &self.rot[l];
            for (o, n) in out[a..b].iter_mut().zip(&set.normals[a..b]) {
                let v = r * Vector3::from(*n);
                *o = [v.x, v.y, v.z];
            }
        }
    }

    /// Adds dE/dx of a point set's world points `world` to the link accumulators.
    pub fn accumulate(&mut self, set: &PointSet, world: &[[f64; 3]], grad: &[[f64; 3]]) {
        for &(l, a, b) in &set.ranges {
            self.accumulate_link(l, &world[a..b], &grad[a..b]);
        }
    }

    /// Adds dE/dx for points of link `l` at `world` with gradients `grad`.
    #[inline]
    pub fn accumulate_link(&mut self, l: usize, world: &[[f64; 3]], grad: &[[f64; 3]]) {
        let (mut fx, mut fy, mut fz) = (0.0, 0.0, 0.0);
        let (mut tx, mut ty, mut tz) = (0.0, 0.0, 0.0);
        for (x, g) in world.iter().zip(grad) {
            fx += g[0];
            fy += g[1];
            fz += g[2];
            tx += x[1] * g[2] - x[2] * g[1];
            ty += x[2] * g[0] - x[0] * g[2];
            tz += x[0] * g[1] - x[1] * g[0];
        }
        self.force[l] += Vector3::new(fx, fy, fz);
        self.torque[l] += Vector3::new(tx, ty, tz);
    }

    /// Adds dE/dx for one world point `x` rigidly attached to link `link`.
    #[inline]
    pub fn add_point_gradient(&mut self, link: usize, x: &[f64; 3], g: &[f64; 3]) {
        let (x, g) = (Vector3::from(*x), Vector3::from(*g));
        self.force[link] += g;
        self.torque[link] += x.cross(&g);
    }

    /// Turns the accumulated link forces into dE/d(state), added to `out` (length
    /// `state_len`). Consumes the accumulators (they hold subtree sums afterwards).
    pub fn gradient(&mut self, model: &HandModel, out: &mut [f64]) {
        debug_assert_eq!(out.len(), model.state_len());
        for l in (1..model.links.len()).rev() {
            let ji = model.links[l].joint.expect("non-root");
            let j = &model.joints[ji];
            let f = self.force[l];
            let t = self.torque[l];
            let dof_grad = |kind: JointKind| -> f64 {
                let a = self.rot[l] * j.axis;
                match kind {
                    JointKind::Revolute | JointKind::Continuous => {
                        a.dot(&(t - self.pos[l].cross(&f)))
                    }
                    JointKind::Prismatic => a.dot(&f),
                    JointKind::Fixed => 0.0,
                }
            };
            match j.drive {
                Drive::Dof(k) => out[9 + k] += dof_grad(j.kind),
                Drive::Mimic {
                    dof, multiplier, ..
                } => out[9 + dof] += multiplier * dof_grad(j.kind),
                Drive::Locked(_) | Drive::Fixed => {}
            }
            self.force[j.parent] += f;
            self.torque[j.parent] += t;
        }
        let f = self.force[0];
        let about_p = self.torque[0] - self.pos[0].cross(&f);
        out[0] += f.x;
        out[1] += f.y;
        out[2] += f.z;
        self.frame.backward_torque(&about_p, &mut out[3..9]);
    }

    /// The Jacobian of a point set's world points with respect to the state, row-major
    /// `(3 * points) x state_len`, written to `out`. `world` are the points' positions.
    pub fn point_jacobian(
        &self,
        model: &HandModel,
        set: &PointSet,
        world: &[[f64; 3]],
        out: &mut [f64],
    ) {
        let n = model.state_len();
        debug_assert_eq!(out.len(), 3 * set.len() * n);
        out.iter_mut().for_each(|v| *v = 0.0);
        let jw = self.frame.omega_jacobian();
        let p = self.pos[0];
        for &(l, a, b) in &set.ranges {
            for i in a..b {
                let x = Vector3::from(world[i]);
                let r = x - p;
                let rows = 3 * i;
                for k in 0..3 {
                    out[(rows + k) * n + k] = 1.0;
                }
                // dx = w x r, w = Jw da  =>  dx/da_c = Jw[:, c] x r
                for c in 0..6 {
                    let w = Vector3::new(jw[0][c], jw[1][c], jw[2][c]);
                    let d = w.cross(&r);
                    for k in 0..3 {
                        out[(rows + k) * n + 3 + c] = d[k];
                    }
                }
                for &ji in &model.chain[l] {
                    let j = &model.joints[ji];
                    let (dof, mult) = match j.drive {
                        Drive::Dof(k) => (k, 1.0),
                        Drive::Mimic {
                            dof, multiplier, ..
                        } => (dof, multiplier),
                        _ => continue,
                    };
                    let axis = self.rot[j.child] * j.axis;
                    let d = match j.kind {
                        JointKind::Prismatic => axis,
                        _ => axis.cross(&(x - self.pos[j.child])),
                    } * mult;
                    for k in 0..3 {
                        out[(rows + k) * n + 9 + dof] += d[k];
                    }
                }
            }
        }
    }
}
