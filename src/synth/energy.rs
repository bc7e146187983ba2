//! The synthesis energy of the paper's Eq. (1), for any number of objects, with its
//! analytic gradient with respect to the hand state (p, rot6d, q):
//!
//!   E = w_fc sum_j E_FC(x_j) + w_dis sum_j sum_i |d_j(x_ji)|
//!     + w_pen (sum_points sum_j relu(-d_j(x)) + sum_j sum_{s in O_j} relu(-d_hand(s)))
//!     + w_table sum_points relu(-z) + w_spen sum_pairs relu(delta - |k_a - k_b|)
//!     + w_joints sum_k relu(q_k - q_max) + relu(q_min - q_k)
//!
//! x_j are the chosen contact candidates of object j (3-4, switched stochastically by the
//! optimiser), d_j the object's signed distance, the penetration points are spread over the
//! hand's collision geometry, s are surface samples of the objects, k are keypoints of
//! different fingers. The contact normals of E_FC are the objects' SDF gradients at the
//! contacts; their derivative is a Hessian-vector product of the SDF, taken as a central
//! difference of its analytic gradient. Each term is reported separately.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::force_closure::force_closure_error;
use super::setup::{HandSetup, Scene};
use crate::hand::Workspace;

/// Most objects per grasp.
pub const MAX_OBJECTS: usize = crate::object::MAX_OBJECTS;

/// Weights of the energy terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Weights {
    /// Force closure.
    pub fc: f64,
    /// Contact distance.
    pub dis: f64,
    /// Hand-object penetration (both directions).
    pub pen: f64,
    /// Hand-table penetration.
    pub table: f64,
    /// Hand self-penetration.
    pub spen: f64,
    /// Joint limits.
    pub joints: f64,
}

impl Default for Weights {
    fn default() -> Self {
        Weights {
            fc: 1.0,
            dis: 100.0,
            pen: 100.0,
            table: 100.0,
            spen: 100.0,
            joints: 1.0,
        }
    }
}

/// Settings of the energy besides the weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnergyOptions {
    /// Weights.
    pub weights: Weights,
    /// E_FC margin: relu(E_FC - margin).
    pub fc_margin: f64,
    /// Keypoints of different fingers closer than this penetrate (m).
    pub spen_distance: f64,
    /// Divide torque arms by the object's radius (dimensionless torques); otherwise torques
    /// are about the centre of mass in metres, as in the reference implementation.
    pub fc_normalize_torque: bool,
}

/// The energy terms of one hand state (unweighted), and diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Terms {
    /// Weighted total.
    pub total: f64,
    /// Force-closure error per object.
    pub fc: [f64; MAX_OBJECTS],
    /// Sum of |d| over the contacts (m).
    pub dis: f64,
    /// Penetration depth summed over hand points inside objects (m).
    pub pen_hand: f64,
    /// Penetration depth summed over object points inside the hand (m).
    pub pen_object: f64,
    /// Depth of hand points below the table, summed (m).
    pub table: f64,
    /// Self-penetration (m).
    pub spen: f64,
    /// Joint-limit violation (rad).
    pub joints: f64,
    /// Deepest penetration, both directions (m).
    pub max_pen: f64,
    /// Deepest point below the table (m).
    pub max_table: f64,
    /// Mean |d| over contacts (m).
    pub contact_mean: f64,
}

impl Terms {
    /// The largest per-object force-closure error.
    pub fn fc_max(&self, n_objects: usize) -> f64 {
        self.fc[..n_objects].iter().copied().fold(0.0, f64::max)
    }
}

/// Evaluates the energy for one placement; holds the scratch buffers of one proposal.
pub struct Evaluator<'a> {
    hand: &'a HandSetup,
    scene: &'a Scene,
    opts: EnergyOptions,
    /// Forward kinematics of the last evaluated state.
    pub ws: Workspace,
    x_pen: Vec<[f64; 3]>,
    g_pen: Vec<[f64; 3]>,
    x_kp: Vec<[f64; 3]>,
    g_kp: Vec<[f64; 3]>,
    near_links: Vec<usize>,
}

impl<'a> Evaluator<'a> {
    /// An evaluator for a hand and a scene.
    pub fn new(hand: &'a HandSetup, scene: &'a Scene, opts: EnergyOptions) -> Evaluator<'a> {
        Evaluator {
            ws: hand.model.workspace(),
            x_pen: vec![[0.0; 3]; hand.pen_points.len()],
            g_pen: vec![[0.0; 3]; hand.pen_points.len()],
            x_kp: vec![[0.0; 3]; hand.keypoints.len()],
            g_kp: vec![[0.0; 3]; hand.keypoints.len()],
            near_links: Vec::with_capacity(hand.model.links.len()),
            hand,
            scene,
            opts,
        }
    }

    /// The world position of contact candidate `c` (after an evaluation).
    pub fn contact_position(&self, c: usize) -> Vector3<f64> {
        let l = self.hand.contacts.link[c];
        self.ws.rot[l] * Vector3::from(self.hand.contacts.local[c]) + self.ws.pos[l]
    }

    /// The contact part of the energy for object `j` (weighted force closure + contact
    /// distance) with candidates `cs`, at the last evaluated state.
    pub fn contact_energy(&self, j: usize, cs: &[u16]) -> f64 {
        let b = &self.scene.bodies[j];
        let w = self.opts.weights;
        let mut xs = [Vector3::zeros(); 8];
        let mut ns = [Vector3::zeros(); 8];
        let mut dis = 0.0;
        for (k, &c) in cs.iter().enumerate() {
            let x = self.contact_position(c as usize);
            let (d, g) = b.sdf_world(&x);
            xs[k] = x;
            ns[k] = g / g.norm().max(1e-12);
            dis += d.abs();
        }
        let mut gx = [Vector3::zeros(); 8];
        let mut gn = [Vector3::zeros(); 8];
        let r = if self.opts.fc_normalize_torque {
            b.radius
        } else {
            1.0
        };
        let fc = force_closure_error(
            &xs[..cs.len()],
            &ns[..cs.len()],
            &b.centre,
            r,
            self.opts.fc_margin,
            0.0,
            &mut gx[..cs.len()],
            &mut gn[..cs.len()],
        );
        w.fc * fc + w.dis * dis
    }

    /// World keypoints of the last evaluated state.
    pub fn keypoints(&self) -> &[[f64; 3]] {
        &self.x_kp
    }

    /// Energy terms at `state` with `contacts` (per object `contacts.len() / n_objects`
    /// candidate indices); adds the gradient to `grad` when given (length state_len).
    pub fn evaluate(
        &mut self,
        state: &[f64],
        contacts: &[u16],
        mut grad: Option<&mut [f64]>,
    ) -> Terms {
        let w = self.opts.weights;
        let hand = self.hand;
        let model = &hand.model;
        let want_grad = grad.is_some();
        model.forward(state, &mut self.ws);
        let mut t = Terms::default();

        // Hand penetration points: inside objects, below the table.
        self.ws.transform(&hand.pen_points, &mut self.x_pen);
        let mut any_pen_grad = false;
        for (x, g) in self.x_pen.iter().zip(self.g_pen.iter_mut()) {
            *g = [0.0; 3];
            if x[2] < 0.0 {
                t.table -= x[2];
                t.max_table = t.max_table.max(-x[2]);
                g[2] -= w.table;
                any_pen_grad = true;
            }
            for b in &self.scene.bodies {
                let dx = x[0] - b.centre.x;
                let dy = x[1] - b.centre.y;
                let dz = x[2] - b.centre.z;
                if dx * dx + dy * dy + dz * dz > b.radius * b.radius {
                    continue;
                }
                let (d, gd) = b.sdf_world(&Vector3::from(*x));
                if d < 0.0 {
                    t.pen_hand -= d;
                    t.max_pen = t.max_pen.max(-d);
                    g[0] -= w.pen * gd.x;
                    g[1] -= w.pen * gd.y;
                    g[2] -= w.pen * gd.z;
                    any_pen_grad = true;
                }
            }
        }
        if want_grad && any_pen_grad {
            self.ws
                .accumulate(&hand.pen_points, &self.x_pen, &self.g_pen);
        }

        // Object points inside the hand, tested against the links near each object.
        for b in &self.scene.bodies {
            self.near_links.clear();
            for (l, (c, r)) in hand.link_bounds.iter().enumerate() {
                if *r < 0.0 {
                    continue;
                }
                let cw = self.ws.rot[l] * Vector3::from(*c) + self.ws.pos[l];
                if (cw - b.centre).norm() < r + b.radius {
                    self.near_links.push(l);
                }
            }
            if self.near_links.is_empty() {
                continue;
            }
            for s in &b.surface {
                let sw = Vector3::from(*s);
                let mut best: Option<(f64, Vector3<f64>, usize)> = None;
                for &l in &self.near_links {
                    let (c, r) = hand.link_bounds[l];
                    let cw = self.ws.rot[l] * Vector3::from(c) + self.ws.pos[l];
                    if (sw - cw).norm_squared() > r * r {
                        continue;
                    }
                    let local = self.ws.rot[l].transpose() * (sw - self.ws.pos[l]);
                    for prim in &model.links[l].geometry {
                        let (d, g) = prim.sdf_link(&local);
                        if d < 0.0 && best.is_none_or(|bb| d < bb.0) {
                            best = Some((d, self.ws.rot[l] * g, l));
                        }
                    }
                }
                if let Some((d, g, l)) = best {
                    t.pen_object -= d;
                    t.max_pen = t.max_pen.max(-d);
                    if want_grad {
                        let gw = g * w.pen;
                        self.ws.add_point_gradient(l, s, &[gw.x, gw.y, gw.z]);
                    }
                }
            }
        }

        // Contacts: distance to the surface and force closure, per object.
        let n_obj = self.scene.bodies.len();
        let per = contacts.len() / n_obj.max(1);
        let mut xs = [Vector3::zeros(); 8];
        let mut ns = [Vector3::zeros(); 8];
        let mut gs = [Vector3::zeros(); 8];
        let mut gx = [Vector3::zeros(); 8];
        let mut gn = [Vector3::zeros(); 8];
        let mut dsign = [0.0; 8];
        let mut count = 0usize;
        for (j, b) in self.scene.bodies.iter().enumerate() {
            let cs = &contacts[j * per..(j + 1) * per];
            for (k, &c) in cs.iter().enumerate() {
                let x = self.contact_position(c as usize);
                let (d, g) = b.sdf_world(&x);
                xs[k] = x;
                gs[k] = g;
                let gn_len = g.norm().max(1e-12);
                ns[k] = g / gn_len;
                dsign[k] = if d >= 0.0 { 1.0 } else { -1.0 };
                t.dis += d.abs();
                count += 1;
                gx[k] = g * (w.dis * dsign[k]);
                gn[k] = Vector3::zeros();
            }
            t.fc[j] = force_closure_error(
                &xs[..per],
                &ns[..per],
                &b.centre,
                if self.opts.fc_normalize_torque {
                    b.radius
                } else {
                    1.0
                },
                self.opts.fc_margin,
                w.fc,
                &mut gx[..per],
                &mut gn[..per],
            );
            if want_grad {
                let eps = b.model.sdf.hvp_eps();
                for k in 0..per {
                    // dE/dx through the normal: H (I - n n^T) gn / |g|.
                    let n = ns[k];
                    let v = (gn[k] - n * n.dot(&gn[k])) / gs[k].norm().max(1e-12);
                    let vn = v.norm();
                    if vn > 0.0 {
                        let u = v / vn;
                        let gp = b.sdf_world(&(xs[k] + u * eps)).1;
                        let gm = b.sdf_world(&(xs[k] - u * eps)).1;
                        gx[k] += (gp - gm) * (vn / (2.0 * eps));
                    }
                    let l = hand.contacts.link[cs[k] as usize];
                    let xk = xs[k];
                    self.ws.add_point_gradient(
                        l,
                        &[xk.x, xk.y, xk.z],
                        &[gx[k].x, gx[k].y, gx[k].z],
                    );
                }
            }
        }
        t.contact_mean = if count > 0 { t.dis / count as f64 } else { 0.0 };

        // Self-penetration between keypoints of different fingers.
        self.ws.transform(&hand.keypoints, &mut self.x_kp);
        self.g_kp.iter_mut().for_each(|g| *g = [0.0; 3]);
        let delta = self.opts.spen_distance;
        let mut any_spen = false;
        for &(a, b) in &hand.spen_pairs {
            let d = Vector3::from(self.x_kp[a]) - Vector3::from(self.x_kp[b]);
            let dist = d.norm();
            if dist < delta && dist > 1e-12 {
                t.spen += delta - dist;
                let g = d / dist * w.spen;
                for k in 0..3 {
                    self.g_kp[a][k] -= g[k];
                    self.g_kp[b][k] += g[k];
                }
                any_spen = true;
            }
        }
        if want_grad && any_spen {
            self.ws.accumulate(&hand.keypoints, &self.x_kp, &self.g_kp);
        }

        // Joint limits.
        let q = &state[9..];
        for (k, d) in model.dofs.iter().enumerate() {
            if q[k] > d.upper {
                t.joints += q[k] - d.upper;
                if let Some(g) = grad.as_deref_mut() {
                    g[9 + k] += w.joints;
                }
            } else if q[k] < d.lower {
                t.joints += d.lower - q[k];
                if let Some(g) = grad.as_deref_mut() {
                    g[9 + k] -= w.joints;
                }
            }
        }

        if let Some(g) = grad {
            self.ws.gradient(model, g);
        }
        t.total = w.fc * t.fc.iter().sum::<f64>()
            + w.dis * t.dis
            + w.pen * (t.pen_hand + t.pen_object)
            + w.table * t.table
            + w.spen * t.spen
            + w.joints * t.joints;
        t
    }
}
