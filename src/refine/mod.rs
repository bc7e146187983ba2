//! Grasp refinement (the paper's Sec. II-C, Eq. 3) and the perturbations it is tested on.
//!
//! Refinement minimises, over the hand state (p, rot6d, q),
//!
//!   E_g = w_pen E_pen + w_table E_table + w_spen E_spen + w_joints E_joints
//!       + lambda_c (1 / N_o) sum_j mean_{x in S(H), d_j(x) <= tau} |d_j(x)|
//!       [+ w_fc sum_j E_FC(C_j) + w_dis sum_j sum_{x in C_j} |d_j(x)|]
//!
//! with E_pen (both directions), the table, self-penetration and joint terms of the synthesis
//! energy (Eq. 1, its analytic gradients), S(H) the hand's contact candidates and tau
//! decreasing linearly from `tau_start_mm` to `tau_end_mm` over the iterations (2 -> 1 mm,
//! coarse to fine). The bracketed terms are off in the paper's Eq. 3 (`fc_weight` 0, the
//! default): synthesis's force-closure error and contact distance (Eq. 1) on C_j, the
//! candidate nearest object j on each of its `fc_contacts` nearest links, chosen again every
//! ten iterations ([`RefineOptions::wide`] turns them on). Adam, with separate rates for the
//! position (m), the rotation and the joints (rad); a step that raises the energy is refused
//! and halves the rate (an accepted one lets it grow back), so a grasp already at a minimum
//! stays where it is; joints are clamped to their limits.
//! Each grasp is refined on its own: a batch gives the same rows however it is split.
//!
//! A perturbation moves a grasp's root frame by exactly `pos_mm` in a random direction and
//! turns it by exactly `rot_deg` about a random axis through its origin (joints by up to
//! `joints_rad`, uniform), from a per-grasp seed.
//!
//! - `stages`: stage kinds `perturb` and `refine` (grasps tables in, grasps-shaped tables
//!   out, schema `derived_grasps`).

mod stages;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::energy::{ContactPull, EnergyOptions, Evaluator, Terms, Weights};
use crate::hand::{axis_angle, matrix_to_rot6d, rot6d_to_matrix};
use crate::math::Rng;
use crate::scene::{HandSetup, Scene};

pub use stages::{
    Derived, HandParams, PerturbStage, RefineStage, check_refine_options, register, score,
    state_columns,
};

/// Refinement settings (parameters of the `refine` stage).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineOptions {
    /// Adam iterations.
    pub iterations: usize,
    /// Initial Adam rate of the position (m per step).
    pub step_m: f64,
    /// Initial Adam rate of the rotation (6-D entries, rad per step).
    pub step_rad: f64,
    /// Initial Adam rate of the joints (rad per step).
    pub step_joints_rad: f64,
    /// The contact threshold tau at the first iteration (mm).
    pub tau_start_mm: f64,
    /// ... and at the last (mm).
    pub tau_end_mm: f64,
    /// lambda_c, the weight of the contact pull (per metre of mean distance).
    pub contact_weight: f64,
    /// Hand-object penetration weight (both directions, summed depths).
    pub pen_weight: f64,
    /// Hand-table penetration weight.
    pub table_weight: f64,
    /// Self-penetration weight.
    pub spen_weight: f64,
    /// Joint-limit weight.
    pub joints_weight: f64,
    /// Keypoints of different fingers closer than this penetrate (m).
    pub spen_distance: f64,
    /// Weight of the synthesis force-closure error (Eq. 1's E_FC) of each object on the
    /// nearest points of its `fc_contacts` nearest links, chosen again every
    /// [`FC_RESELECT`] iterations; 0 (default) is the paper's Eq. 3, without it.
    pub fc_weight: f64,
    /// Links per object the force-closure term takes as contacts (1-8).
    pub fc_contacts: usize,
    /// Weight of the summed |distance| of those contacts to their object (Eq. 1's E_dis,
    /// per metre): pulls them onto the surface, where Q1 counts them.
    pub fc_dis_weight: f64,
}

/// Iterations between two choices of the force-closure term's contacts.
pub const FC_RESELECT: usize = 10;

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            iterations: 30,
            step_m: 0.0005,
            step_rad: 0.005,
            step_joints_rad: 0.005,
            tau_start_mm: 2.0,
            tau_end_mm: 1.0,
            contact_weight: 2000.0,
            pen_weight: 200.0,
            table_weight: 100.0,
            spen_weight: 100.0,
            joints_weight: 1.0,
            spen_distance: 0.015,
            fc_weight: 0.0,
            fc_contacts: 4,
            fc_dis_weight: 0.0,
        }
    }
}

impl RefineOptions {
    /// Settings for grasps that start a few millimetres off their contacts (a generator
    /// whose IK error is millimetres, not the paper's < 1 mm; `pipelines/generator.toml`
    /// uses these): tau from 40 mm down to 1 mm over 400 iterations, so that fingers the
    /// penetration term pushes out are pulled back onto the surface, with the contact and
    /// penetration weights raised (20,000 and 1,500), and synthesis's force-closure term on
    /// each object's four nearest links (weight 5, their distances 200), which the
    /// contact pull alone does not ask for.
    pub fn wide() -> RefineOptions {
        RefineOptions {
            iterations: 400,
            tau_start_mm: 40.0,
            contact_weight: 20_000.0,
            pen_weight: 1_500.0,
            fc_weight: 5.0,
            fc_dis_weight: 200.0,
            ..RefineOptions::default()
        }
    }

    /// The contact term at iteration `t`.
    pub fn pull(&self, t: usize) -> ContactPull {
        ContactPull {
            weight: self.contact_weight,
            tau: self.tau(t),
        }
    }

    /// The energy options of Eq. (3) at threshold `tau` (m).
    pub fn energy_options(&self, tau: f64) -> EnergyOptions {
        EnergyOptions {
            weights: Weights {
                fc: self.fc_weight,
                dis: self.fc_dis_weight,
                pen: self.pen_weight,
                table: self.table_weight,
                spen: self.spen_weight,
                joints: self.joints_weight,
            },
            fc_margin: 0.0,
            spen_distance: self.spen_distance,
            fc_normalize_torque: true,
            pull: Some(ContactPull {
                weight: self.contact_weight,
                tau,
            }),
        }
    }

    /// tau at iteration `t` of `iterations` (m): linear from start to end.
    pub fn tau(&self, t: usize) -> f64 {
        let f = if self.iterations > 1 {
            t as f64 / (self.iterations - 1) as f64
        } else {
            1.0
        };
        (self.tau_start_mm + f * (self.tau_end_mm - self.tau_start_mm)) / 1000.0
    }
}

/// A refined grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// The refined state [p, rot6d (orthonormal), q].
    pub state: Vec<f64>,
    /// Eq. (3)'s terms at the start (tau_start) ...
    pub before: Terms,
    /// ... and at the end (tau_end).
    pub after: Terms,
}

/// Refines one grasp of `scene` from `state` (Eq. 3).
pub fn refine(hand: &HandSetup, scene: &Scene, state: &[f64], opts: &RefineOptions) -> Refined {
    let n = state.len();
    let limits: Vec<(f64, f64)> = hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let mut eval = Evaluator::new(hand, scene, opts.energy_options(opts.tau(0)));
    let with_fc = (opts.fc_weight > 0.0 || opts.fc_dis_weight > 0.0) && opts.fc_contacts > 0;
    let mut contacts: Vec<u16> = Vec::new();
    let mut s = state.to_vec();
    let mut g = vec![0.0; n];
    if with_fc {
        hand.model.forward(&s, &mut eval.ws);
        contacts = nearest_links(&eval, hand, scene, opts.fc_contacts);
    }
    let before = eval.evaluate(&s, &contacts, Some(&mut g));
    let mut current = before.total;
    let (b1, b2) = (0.9f64, 0.999f64);
    let (mut m, mut v) = (vec![0.0; n], vec![0.0; n]);
    let mut trial = vec![0.0; n];
    let mut g_trial = vec![0.0; n];
    // A step that raises the energy is refused and halves the rate; an accepted one lets
    // it grow back (as synthesis's Adam refinement does).
    let mut rate = 1.0f64;
    let iterations = opts.iterations;
    for t in 0..iterations {
        eval.set_pull(Some(opts.pull(t)));
        if with_fc && t > 0 && t % FC_RESELECT == 0 {
            // New contacts, chosen at the current state (its kinematics alone), and its energy
            // taken again with them.
            hand.model.forward(&s, &mut eval.ws);
            contacts = nearest_links(&eval, hand, scene, opts.fc_contacts);
            g.iter_mut().for_each(|x| *x = 0.0);
            current = eval.evaluate(&s, &contacts, Some(&mut g)).total;
        }
        let k = (t + 1) as i32;
        for i in 0..n {
            m[i] = b1 * m[i] + (1.0 - b1) * g[i];
            v[i] = b2 * v[i] + (1.0 - b2) * g[i] * g[i];
            let mh = m[i] / (1.0 - b1.powi(k));
            let vh = v[i] / (1.0 - b2.powi(k));
            let lr = match i {
                0..3 => opts.step_m,
                3..9 => opts.step_rad,
                _ => opts.step_joints_rad,
            } * rate;
            trial[i] = s[i] - lr * mh / (vh.sqrt() + 1e-12);
        }
        for (x, (lo, hi)) in trial[9..].iter_mut().zip(&limits) {
            *x = x.clamp(*lo, *hi);
        }
        g_trial.iter_mut().for_each(|x| *x = 0.0);
        let e = eval.evaluate(&trial, &contacts, Some(&mut g_trial)).total;
        if e.is_finite() && e <= current && g_trial.iter().all(|x| x.is_finite()) {
            std::mem::swap(&mut s, &mut trial);
            std::mem::swap(&mut g, &mut g_trial);
            current = e;
            rate = (rate * 1.2).min(1.0);
        } else {
            rate *= 0.5;
        }
    }
    let r = matrix_to_rot6d(&rot6d_to_matrix(&s[3..9]));
    s[3..9].copy_from_slice(&r);
    eval.set_pull(
        opts.energy_options(opts.tau(iterations.saturating_sub(1)))
            .pull,
    );
    let after = eval.evaluate(&s, &contacts, None);
    Refined {
        state: s,
        before,
        after,
    }
}

/// For each object of `scene` in order, the contact candidates nearest to it on its `k`
/// nearest links (by |signed distance|, at the kinematics `eval` holds): the contacts of the
/// force-closure term, `k` per object. (`scene::nearest_per_link` ranks a link's points by
/// signed distance, deepest first, and within a threshold; here every link counts.)
fn nearest_links(eval: &Evaluator<'_>, hand: &HandSetup, scene: &Scene, k: usize) -> Vec<u16> {
    let cands = &hand.contacts;
    let n_links = hand.model.links.len();
    let mut out = Vec::with_capacity(k * scene.bodies.len());
    for b in &scene.bodies {
        let mut best: Vec<Option<(f64, usize)>> = vec![None; n_links];
        for c in 0..cands.link.len() {
            let (d, _) = b.sdf_world(&eval.contact_position(c));
            let l = cands.link[c];
            if best[l].is_none_or(|(bd, _)| d.abs() < bd) {
                best[l] = Some((d.abs(), c));
            }
        }
        let mut links: Vec<(f64, usize)> = best.into_iter().flatten().collect();
        if links.is_empty() {
            // A hand without contact candidates: no force-closure term.
            return Vec::new();
        }
        links.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for i in 0..k {
            // Fewer links than contacts (a tiny hand): the nearest ones again.
            let (_, c) = links[i % links.len()];
            out.push(c as u16);
        }
    }
    out
}

/// Perturbation sizes (parameters of the `perturb` stage).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Perturbation {
    /// The root frame moves exactly this far, in a random direction (mm).
    pub pos_mm: f64,
    /// ... and turns exactly this much about a random axis through its origin (degrees).
    pub rot_deg: f64,
    /// Each joint moves by up to this much, uniform, clamped to its limits (rad).
    pub joints_rad: f64,
}

impl Default for Perturbation {
    fn default() -> Self {
        Perturbation {
            pos_mm: 5.0,
            rot_deg: 3.0,
            joints_rad: 0.0,
        }
    }
}

/// A random unit vector.
fn unit(rng: &mut Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let n = v.norm();
        if n > 1e-6 {
            return v / n;
        }
    }
}

/// `state` perturbed by `p` with random numbers from `rng`; joints stay within `limits`.
pub fn perturb(state: &[f64], p: &Perturbation, limits: &[(f64, f64)], rng: &mut Rng) -> Vec<f64> {
    let mut s = state.to_vec();
    let dp = unit(rng) * (p.pos_mm / 1000.0);
    for k in 0..3 {
        s[k] += dp[k];
    }
    let turn = axis_angle(&unit(rng), p.rot_deg.to_radians());
    let r = matrix_to_rot6d(&(turn * rot6d_to_matrix(&state[3..9])));
    s[3..9].copy_from_slice(&r);
    for (x, (lo, hi)) in s[9..].iter_mut().zip(limits) {
        if p.joints_rad > 0.0 {
            *x += rng.range(-p.joints_rad, p.joints_rad);
        }
        *x = x.clamp(*lo, *hi);
    }
    s
}
