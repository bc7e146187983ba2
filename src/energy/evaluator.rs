//! The energy of the paper's Eq. (1), for any number of objects, with its analytic gradient
//! with respect to the hand state (p, rot6d, q):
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
//! difference of its analytic gradient. Each term is reported separately. Refinement adds
//! the contact pull of Eq. (3) ([`ContactPull`]).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::force_closure::force_closure_error;
use crate::hand::Workspace;
use crate::object::MAX_OBJECTS;
use crate::scene::{HandSetup, PlacedBody, Scene};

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
        // fc 2 and pen 200 (were 1 and 100) with dimensionless torques: chosen on quick.toml's
        // proposals and `bench defaults` (see the README's synthesis section).
        Weights {
            fc: 2.0,
            dis: 100.0,
            pen: 200.0,
            table: 100.0,
            spen: 100.0,
            joints: 1.0,
        }
    }
}

/// Contacts per object of Eq. (1) (synthesis's default; what refinement and generation
/// rescore with).
pub const DEFAULT_CONTACTS_PER_OBJECT: usize = 4;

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
    /// The contact pull of the refinement energy (Eq. 3); `None` in synthesis.
    pub pull: Option<ContactPull>,
}

impl Default for EnergyOptions {
    /// Eq. (1) as synthesis takes it by default (default weights, no margin, dimensionless
    /// torques, no contact pull): the energy that refined and generated grasps are scored
    /// with.
    fn default() -> Self {
        EnergyOptions {
            weights: Weights::default(),
            fc_margin: 0.0,
            spen_distance: 0.015,
            fc_normalize_torque: true,
            pull: None,
        }
    }
}

/// The contact term of the refinement energy (the paper's Eq. 3): for each object, the mean
/// |d| of the hand's contact candidates whose signed distance to it is at most `tau`,
/// averaged over the objects and weighted by `weight`. It pulls the fingers near a surface
/// onto it (the paper writes the term with a minus sign and d the distance; minimising
/// |d| is its stated intent: "guide floating fingers toward nearby object surfaces").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactPull {
    /// lambda_c.
    pub weight: f64,
    /// Candidates at most this far outside an object (or inside it) are pulled (m).
    pub tau: f64,
}

/// The energy terms of one hand state (unweighted), and diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Terms {
    /// Weighted total.
    pub total: f64,
    /// Force-closure error per object.
    pub fc: [f64; MAX_OBJECTS],
    /// Sum of |d| over the contacts (m).
    pub dis_m: f64,
    /// Penetration depth summed over hand points inside objects (m).
    pub pen_hand_m: f64,
    /// Penetration depth summed over object points inside the hand (m).
    pub pen_object_m: f64,
    /// Depth of hand points below the table, summed (m).
    pub table_m: f64,
    /// Self-penetration (m).
    pub spen_m: f64,
    /// Joint-limit violation (rad).
    pub joints_rad: f64,
    /// Deepest penetration, both directions (m).
    pub max_pen_m: f64,
    /// Deepest point below the table (m).
    pub max_table_m: f64,
    /// Mean |d| over contacts (m).
    pub contact_mean_m: f64,
    /// The contact pull (Eq. 3): mean over objects of the mean |d| of the candidates within
    /// tau (m); 0 without a pull.
    pub pull_m: f64,
    /// Candidates within tau of some object (counted once per object).
    pub pull_points: usize,
}

impl Terms {
    /// The largest per-object force-closure error.
    pub fn fc_max(&self, n_objects: usize) -> f64 {
        self.fc[..n_objects].iter().copied().fold(0.0, f64::max)
    }
}

/// Most contact candidates per object (`contacts_per_object` is checked against it).
const MAX_CONTACTS: usize = 8;

/// The contact candidates of one object at one state.
struct ContactPoints {
    /// World positions.
    x: [Vector3<f64>; MAX_CONTACTS],
    /// SDF gradients there.
    g: [Vector3<f64>; MAX_CONTACTS],
    /// Unit normals (the gradients normalised).
    n: [Vector3<f64>; MAX_CONTACTS],
    /// Signed distances (m).
    d: [f64; MAX_CONTACTS],
}

impl Default for ContactPoints {
    fn default() -> Self {
        ContactPoints {
            x: [Vector3::zeros(); MAX_CONTACTS],
            g: [Vector3::zeros(); MAX_CONTACTS],
            n: [Vector3::zeros(); MAX_CONTACTS],
            d: [0.0; MAX_CONTACTS],
        }
    }
}

/// Every contact candidate of one object at one state ([`Evaluator::candidates`]): its unit
/// normal n, torque ((x - c) / r) x n and |d|, so that the contact energy of any choice of
/// candidates, w_fc relu(|sum n|^2 + |sum torque|^2 - margin) + w_dis sum |d|, is sums.
#[derive(Debug, Clone, Default)]
pub struct Candidates {
    normal: Vec<Vector3<f64>>,
    torque: Vec<Vector3<f64>>,
    distance: Vec<f64>,
    /// (w_fc, w_dis, margin).
    weights: (f64, f64, f64),
}

impl Candidates {
    /// The contact energy of candidates `cs`.
    pub fn energy(&self, cs: &[u16]) -> f64 {
        let (mut f, mut t, mut dis) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for &c in cs {
            let c = c as usize;
            f += self.normal[c];
            t += self.torque[c];
            dis += self.distance[c];
        }
        self.of(&f, &t, dis)
    }

    /// The energy of summed force `f`, torque `t` and distance `dis`.
    #[inline]
    fn of(&self, f: &Vector3<f64>, t: &Vector3<f64>, dis: f64) -> f64 {
        let (w_fc, w_dis, margin) = self.weights;
        w_fc * (f.norm_squared() + t.norm_squared() - margin).max(0.0) + w_dis * dis
    }

    /// For slot `k` of `cs`, the candidate (of the first `n`) that gives the lowest contact
    /// energy with the other slots as they are, and that energy.
    pub fn best_for_slot(&self, cs: &[u16], k: usize, n: usize) -> (u16, f64) {
        let (mut f, mut t, mut dis) = (Vector3::zeros(), Vector3::zeros(), 0.0);
        for (i, &c) in cs.iter().enumerate() {
            if i != k {
                let c = c as usize;
                f += self.normal[c];
                t += self.torque[c];
                dis += self.distance[c];
            }
        }
        let mut best = (cs[k], f64::INFINITY);
        for c in 0..n.min(self.normal.len()) {
            let e = self.of(
                &(f + self.normal[c]),
                &(t + self.torque[c]),
                dis + self.distance[c],
            );
            if e < best.1 {
                best = (c as u16, e);
            }
        }
        best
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
    x_c: Vec<[f64; 3]>,
    g_c: Vec<[f64; 3]>,
    near: Vec<(usize, f64, Vector3<f64>)>,
    /// The links near the object being tested: (link, world centre, radius) of their
    /// bounding spheres.
    near_links: Vec<(usize, Vector3<f64>, f64)>,
    /// Per group of penetration points (one link's): whether it was tested this evaluation.
    live: Vec<bool>,
    /// Per surface sample of the object being tested: the near links whose spheres hold it.
    mask: Vec<u64>,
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
            x_c: Vec::new(),
            g_c: Vec::new(),
            near: Vec::new(),
            near_links: Vec::with_capacity(hand.model.links.len()),
            live: Vec::with_capacity(hand.pen_points.ranges.len()),
            mask: Vec::new(),
            hand,
            scene,
            opts,
        }
    }

    /// The contact pull in use (the refinement lowers its tau as it goes).
    pub fn set_pull(&mut self, pull: Option<ContactPull>) {
        self.opts.pull = pull;
    }

    /// The world position of contact candidate `c` (after an evaluation).
    pub fn contact_position(&self, c: usize) -> Vector3<f64> {
        let l = self.hand.contacts.link[c];
        self.ws.rot[l] * Vector3::from(self.hand.contacts.local[c]) + self.ws.pos[l]
    }

    /// Every contact candidate's force, torque and distance contribution for object `j` at
    /// the last evaluated state, into `out`: what choosing contacts reads, one SDF
    /// evaluation per candidate rather than one per candidate tried in each slot.
    pub fn candidates(&self, j: usize, out: &mut Candidates) {
        let b = &self.scene.bodies[j];
        let inv_r = 1.0 / self.torque_arm_scale(b);
        let n = self.hand.contacts.len();
        out.normal.clear();
        out.torque.clear();
        out.distance.clear();
        for c in 0..n {
            let x = self.contact_position(c);
            let (d, g) = b.sdf_world(&x);
            let normal = g / g.norm().max(1e-12);
            out.normal.push(normal);
            out.torque.push(((x - b.centre) * inv_r).cross(&normal));
            out.distance.push(d.abs());
        }
        let w = self.opts.weights;
        out.weights = (w.fc, w.dis, self.opts.fc_margin);
    }

    /// Positions, SDF gradients, unit normals and signed distances of object `b`'s contact
    /// candidates `cs` at the last evaluated state.
    fn contact_points(&self, b: &PlacedBody, cs: &[u16]) -> ContactPoints {
        let mut c = ContactPoints::default();
        for (k, &i) in cs.iter().enumerate() {
            let x = self.contact_position(i as usize);
            let (d, g) = b.sdf_world(&x);
            c.x[k] = x;
            c.g[k] = g;
            c.n[k] = g / g.norm().max(1e-12);
            c.d[k] = d;
        }
        c
    }

    /// What torque arms are divided by in the force-closure error: the object's radius
    /// (dimensionless torques) or 1 (metres).
    fn torque_arm_scale(&self, b: &PlacedBody) -> f64 {
        if self.opts.fc_normalize_torque {
            b.radius
        } else {
            1.0
        }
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
        let want_grad = grad.is_some();
        self.hand.model.forward(state, &mut self.ws);
        let mut t = Terms::default();
        self.hand_points_inside(&mut t, want_grad);
        self.object_points_inside_hand(&mut t, want_grad);
        self.contact_terms(contacts, &mut t, want_grad);
        self.self_penetration(&mut t, want_grad);
        self.contact_pull(&mut t, want_grad);
        self.joint_limits(&state[9..], &mut t, grad.as_deref_mut());
        if let Some(g) = grad {
            self.ws.gradient(&self.hand.model, g);
        }
        let w = self.opts.weights;
        t.total = w.fc * t.fc.iter().sum::<f64>()
            + w.dis * t.dis_m
            + w.pen * (t.pen_hand_m + t.pen_object_m)
            + w.table * t.table_m
            + w.spen * t.spen_m
            + w.joints * t.joints_rad
            + self.opts.pull.map_or(0.0, |p| p.weight * t.pull_m);
        t
    }

    /// The contact pull of Eq. (3) (`pull`), when the options have one.
    fn contact_pull(&mut self, t: &mut Terms, want_grad: bool) {
        let Some(pull) = self.opts.pull else {
            return;
        };
        let hand = self.hand;
        let n = hand.contacts.len();
        self.x_c.resize(n, [0.0; 3]);
        self.ws.transform(&hand.contacts, &mut self.x_c);
        self.g_c.clear();
        self.g_c.resize(n, [0.0; 3]);
        let n_obj = self.scene.bodies.len().max(1) as f64;
        let mut any = false;
        for b in &self.scene.bodies {
            self.near.clear();
            let reach = b.radius + pull.tau;
            for (i, x) in self.x_c.iter().enumerate() {
                let x = Vector3::from(*x);
                if (x - b.centre).norm_squared() > reach * reach {
                    continue;
                }
                let (d, g) = b.sdf_world(&x);
                if d <= pull.tau {
                    self.near.push((i, d, g));
                }
            }
            if self.near.is_empty() {
                continue;
            }
            let k = self.near.len() as f64;
            t.pull_m += self.near.iter().map(|(_, d, _)| d.abs()).sum::<f64>() / (k * n_obj);
            t.pull_points += self.near.len();
            let scale = pull.weight / (k * n_obj);
            for &(i, d, g) in &self.near {
                let s = if d >= 0.0 { scale } else { -scale };
                for c in 0..3 {
                    self.g_c[i][c] += s * g[c];
                }
            }
            any = true;
        }
        if want_grad && any {
            self.ws.accumulate(&hand.contacts, &self.x_c, &self.g_c);
        }
    }

    /// Hand penetration points inside objects and below the table (`pen_hand`, `table`).
    fn hand_points_inside(&mut self, t: &mut Terms, want_grad: bool) {
        let w = self.opts.weights;
        let hand = self.hand;
        let bodies = &self.scene.bodies;
        let mut any_pen_grad = false;
        self.live.clear();
        for (r, &(l, a, b)) in hand.pen_points.ranges.iter().enumerate() {
            // A link whose points all lie above the table and outside every object's
            // bounding sphere contributes nothing: skip its points (they are neither moved
            // nor tested, and their gradient is not accumulated).
            let (c, reach) = hand.pen_bounds[r];
            let cw = self.ws.rot[l] * Vector3::from(c) + self.ws.pos[l];
            // (A nanometre of slack keeps the skip exact under rounding.)
            let far = cw.z > reach + 1e-9
                && bodies
                    .iter()
                    .all(|body| (cw - body.centre).norm() > reach + body.radius + 1e-9);
            self.live.push(!far);
            if far {
                continue;
            }
            self.ws
                .transform_link(l, &hand.pen_points.local[a..b], &mut self.x_pen[a..b]);
            for (x, g) in self.x_pen[a..b].iter().zip(self.g_pen[a..b].iter_mut()) {
                *g = [0.0; 3];
                if x[2] < 0.0 {
                    t.table_m -= x[2];
                    t.max_table_m = t.max_table_m.max(-x[2]);
                    g[2] -= w.table;
                    any_pen_grad = true;
                }
                for body in bodies {
                    let dx = x[0] - body.centre.x;
                    let dy = x[1] - body.centre.y;
                    let dz = x[2] - body.centre.z;
                    if dx * dx + dy * dy + dz * dz > body.radius * body.radius {
                        continue;
                    }
                    let Some((d, gd)) = body.sdf_world_unless_outside(&Vector3::from(*x)) else {
                        continue;
                    };
                    if d < 0.0 {
                        t.pen_hand_m -= d;
                        t.max_pen_m = t.max_pen_m.max(-d);
                        g[0] -= w.pen * gd.x;
                        g[1] -= w.pen * gd.y;
                        g[2] -= w.pen * gd.z;
                        any_pen_grad = true;
                    }
                }
            }
        }
        if want_grad && any_pen_grad {
            for (r, &(l, a, b)) in hand.pen_points.ranges.iter().enumerate() {
                if self.live[r] {
                    self.ws
                        .accumulate_link(l, &self.x_pen[a..b], &self.g_pen[a..b]);
                }
            }
        }
    }

    /// Object surface samples inside the hand, tested against the links whose bounding
    /// spheres reach each object (`pen_object`).
    fn object_points_inside_hand(&mut self, t: &mut Terms, want_grad: bool) {
        let w = self.opts.weights;
        let hand = self.hand;
        let model = &hand.model;
        for b in &self.scene.bodies {
            // The links whose bounding spheres reach the object, with their world centres.
            self.near_links.clear();
            for (l, (c, r)) in hand.link_bounds.iter().enumerate() {
                if *r < 0.0 {
                    continue;
                }
                let cw = self.ws.rot[l] * Vector3::from(*c) + self.ws.pos[l];
                if (cw - b.centre).norm() < r + b.radius {
                    self.near_links.push((l, cw, *r));
                }
            }
            if self.near_links.is_empty() {
                continue;
            }
            // Which near links' spheres each sample lies in (bit j: near link j), found
            // through the samples' grid; then the samples in order, as a scan of every
            // (sample, link) pair would take them.
            let by_mask = self.near_links.len() <= 64;
            self.mask.clear();
            self.mask
                .resize(b.surface.len(), if by_mask { 0 } else { u64::MAX });
            if by_mask {
                for (j, &(_, cw, r)) in self.near_links.iter().enumerate() {
                    let mask = &mut self.mask;
                    b.buckets.near(&cw, r, |i| {
                        let sw = Vector3::from(b.surface[i]);
                        if (sw - cw).norm_squared() <= r * r {
                            mask[i] |= 1 << j;
                        }
                    });
                }
            }
            for (si, s) in b.surface.iter().enumerate() {
                let mut bits = self.mask[si];
                if bits == 0 {
                    continue;
                }
                let sw = Vector3::from(*s);
                let mut best: Option<(f64, Vector3<f64>, usize)> = None;
                for (j, &(l, cw, r)) in self.near_links.iter().enumerate() {
                    if by_mask {
                        if bits & (1 << j) == 0 {
                            continue;
                        }
                        bits &= !(1 << j);
                    } else if (sw - cw).norm_squared() > r * r {
                        continue;
                    }
                    let local = self.ws.rot[l].transpose() * (sw - self.ws.pos[l]);
                    for prim in &model.links[l].geometry {
                        let (d, g) = prim.sdf_link(&local);
                        if d < 0.0 && best.is_none_or(|bb| d < bb.0) {
                            best = Some((d, self.ws.rot[l] * g, l));
                        }
                    }
                    if by_mask && bits == 0 {
                        break;
                    }
                }
                if let Some((d, g, l)) = best {
                    t.pen_object_m -= d;
                    t.max_pen_m = t.max_pen_m.max(-d);
                    if want_grad {
                        let gw = g * w.pen;
                        self.ws.add_point_gradient(l, s, &[gw.x, gw.y, gw.z]);
                    }
                }
            }
        }
    }

    /// Contact distance and force closure per object (`dis`, `fc`, `contact_mean`); the
    /// gradient of the contact normals is an SDF Hessian-vector product.
    fn contact_terms(&mut self, contacts: &[u16], t: &mut Terms, want_grad: bool) {
        let w = self.opts.weights;
        let scene = self.scene;
        let n_obj = scene.bodies.len();
        let per = contacts.len() / n_obj.max(1);
        let mut count = 0usize;
        for (j, b) in scene.bodies.iter().enumerate() {
            let cs = &contacts[j * per..(j + 1) * per];
            let c = self.contact_points(b, cs);
            let mut gx = [Vector3::zeros(); MAX_CONTACTS];
            let mut gn = [Vector3::zeros(); MAX_CONTACTS];
            for k in 0..cs.len() {
                let dsign = if c.d[k] >= 0.0 { 1.0 } else { -1.0 };
                t.dis_m += c.d[k].abs();
                count += 1;
                gx[k] = c.g[k] * (w.dis * dsign);
            }
            t.fc[j] = force_closure_error(
                &c.x[..per],
                &c.n[..per],
                &b.centre,
                self.torque_arm_scale(b),
                self.opts.fc_margin,
                w.fc,
                &mut gx[..per],
                &mut gn[..per],
            );
            if want_grad {
                let eps = b.model.sdf.hvp_eps();
                for k in 0..per {
                    // dE/dx through the normal: H (I - n n^T) gn / |g|.
                    let n = c.n[k];
                    let v = (gn[k] - n * n.dot(&gn[k])) / c.g[k].norm().max(1e-12);
                    let vn = v.norm();
                    if vn > 0.0 {
                        let u = v / vn;
                        let gp = b.sdf_world(&(c.x[k] + u * eps)).1;
                        let gm = b.sdf_world(&(c.x[k] - u * eps)).1;
                        gx[k] += (gp - gm) * (vn / (2.0 * eps));
                    }
                    let l = self.hand.contacts.link[cs[k] as usize];
                    let xk = c.x[k];
                    self.ws.add_point_gradient(
                        l,
                        &[xk.x, xk.y, xk.z],
                        &[gx[k].x, gx[k].y, gx[k].z],
                    );
                }
            }
        }
        t.contact_mean_m = if count > 0 {
            t.dis_m / count as f64
        } else {
            0.0
        };
    }

    /// Keypoints of different fingers closer than `spen_distance` (`spen`).
    fn self_penetration(&mut self, t: &mut Terms, want_grad: bool) {
        let w = self.opts.weights;
        let hand = self.hand;
        self.ws.transform(&hand.keypoints, &mut self.x_kp);
        self.g_kp.iter_mut().for_each(|g| *g = [0.0; 3]);
        let delta = self.opts.spen_distance;
        let mut any_spen = false;
        for &(a, b) in &hand.spen_pairs {
            let d = Vector3::from(self.x_kp[a]) - Vector3::from(self.x_kp[b]);
            let dist = d.norm();
            if dist < delta && dist > 1e-12 {
                t.spen_m += delta - dist;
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
    }

    /// Joint values `q` outside their limits (`joints`); its gradient goes straight into
    /// `grad`'s joint entries.
    fn joint_limits(&self, q: &[f64], t: &mut Terms, mut grad: Option<&mut [f64]>) {
        let w = self.opts.weights;
        for (k, d) in self.hand.model.dofs.iter().enumerate() {
            if q[k] > d.upper {
                t.joints_rad += q[k] - d.upper;
                if let Some(g) = grad.as_deref_mut() {
                    g[9 + k] += w.joints;
                }
            } else if q[k] < d.lower {
                t.joints_rad += d.lower - q[k];
                if let Some(g) = grad.as_deref_mut() {
                    g[9 + k] -= w.joints;
                }
            }
        }
    }
}
