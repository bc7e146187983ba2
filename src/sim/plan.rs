//! From a synthesized pre-grasp to a rollout plan: the reaching path and the squeeze.
//!
//! Reaching starts with an open hand `reach_back_m` back along the approach direction (the
//! palmar normal) and interpolates linearly in (p, q) to the pre-grasp (the rotation is the
//! pre-grasp's throughout); the interior waypoints are then optimised to remove
//! hand-object and hand-table penetration while keeping the path smooth (gradient descent
//! on penetration + lambda * sum of squared second differences, end points fixed). The
//! squeeze pushes every link in contact (within `contact_mm`) toward its object along the
//! contact normal, through the transpose of the point Jacobian, scaled so that the largest
//! joint moves `squeeze_rad` past the pre-grasp.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::rollout::{Protocol, Scripted, Start};
use crate::energy::{EnergyOptions, Evaluator, Weights};
use crate::hand::{HandModel, PointSet, rot6d_to_matrix};
use crate::scene::{HandSetup, Scene, Within, nearest_per_link};

/// Planning settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanOptions {
    /// Start this far back along the approach direction (m).
    pub reach_back_m: f64,
    /// Reach waypoints, end points included.
    pub waypoints: usize,
    /// Iterations of the path optimisation.
    pub path_iterations: usize,
    /// Weight of smoothness against penetration.
    pub smoothness: f64,
    /// Links closer than this to an object are squeezed toward it (mm).
    pub contact_mm: f64,
    /// The largest joint moves this far past the pre-grasp when squeezing (rad).
    pub squeeze_rad: f64,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            reach_back_m: 0.15,
            waypoints: 12,
            path_iterations: 40,
            smoothness: 50.0,
            contact_mm: 10.0,
            squeeze_rad: 0.3,
        }
    }
}

/// A rollout plan for one pre-grasp.
pub struct Plan {
    /// The pre-grasp rotation (the base hinges turn about it).
    pub rotation: Matrix3<f64>,
    /// Where the rollout starts.
    pub start: Start,
    /// The scripted controller for it.
    pub controller: Scripted,
    /// Links found in contact at the pre-grasp.
    pub contact_links: usize,
    /// Per placed object, the squeeze of the links touching it alone: a direction over the
    /// execution model's dofs, scaled so that its largest joint moves 1 rad (all zero when
    /// no link touches the object). The learned policy's extra squeeze moves along it.
    pub object_squeeze: Vec<Vec<f64>>,
}

/// Maps a state of the synthesis model (`syn`) to the execution model's dofs (by name).
pub fn to_execution(exec: &HandModel, syn: &HandModel, q_syn: &[f64]) -> Vec<f64> {
    let mut q = by_name(exec, syn, q_syn);
    for (v, d) in q.iter_mut().zip(&exec.dofs) {
        *v = v.clamp(d.lower, d.upper);
    }
    q
}

/// Values over the synthesis model's dofs as the execution model's (by name; dofs the
/// synthesis model lacks get 0), without the joint limits' clamp (for directions).
fn by_name(exec: &HandModel, syn: &HandModel, v: &[f64]) -> Vec<f64> {
    exec.dofs
        .iter()
        .map(|d| {
            syn.dofs
                .iter()
                .position(|s| s.name == d.name)
                .map_or(0.0, |k| v[k])
        })
        .collect()
}

/// Plans the rollout of the synthesis-model state `state` ([p, rot6d, q]).
pub fn plan(
    exec: &HandModel,
    syn: &HandSetup,
    scene: &Scene,
    state: &[f64],
    opts: &PlanOptions,
    protocol: &Protocol,
) -> Plan {
    let m = &syn.model;
    let n = m.state_len();
    let rot = rot6d_to_matrix(&state[3..9]);
    let p_pre = Vector3::new(state[0], state[1], state[2]);
    let approach = rot * m.palm_normal;
    let mut open = state.to_vec();
    for (k, d) in m.dofs.iter().enumerate() {
        open[9 + k] = 0.0f64.clamp(d.lower, d.upper);
    }
    let start_p = p_pre - approach * opts.reach_back_m;
    open[..3].copy_from_slice(&[start_p.x, start_p.y, start_p.z]);

    // Linear path, then the interior optimised against penetration.
    let w = opts.waypoints.max(2);
    let mut path: Vec<Vec<f64>> = (0..w)
        .map(|i| {
            let f = i as f64 / (w - 1) as f64;
            (0..n).map(|c| open[c] + f * (state[c] - open[c])).collect()
        })
        .collect();
    let eopts = EnergyOptions {
        weights: Weights {
            fc: 0.0,
            dis: 0.0,
            pen: 100.0,
            table: 100.0,
            spen: 0.0,
            joints: 0.0,
        },
        fc_margin: 0.0,
        spen_distance: 0.0,
        fc_normalize_torque: false,
        pull: None,
    };
    let mut eval = Evaluator::new(syn, scene, eopts);
    let no_contacts: Vec<u16> = Vec::new();
    for _ in 0..opts.path_iterations {
        for i in 1..w - 1 {
            let mut g = vec![0.0; n];
            let e = eval.evaluate(&path[i], &no_contacts, Some(&mut g));
            for c in 0..n {
                if (3..9).contains(&c) {
                    g[c] = 0.0; // the rotation stays the pre-grasp's
                    continue;
                }
                g[c] +=
                    opts.smoothness * 2.0 * (2.0 * path[i][c] - path[i - 1][c] - path[i + 1][c]);
            }
            let norm = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 && (e.total > 0.0 || norm > 1e-9) {
                let step = 0.002 / norm;
                for c in 0..n {
                    path[i][c] -= step * g[c];
                }
            }
        }
    }
    for p in path.iter_mut() {
        for (k, d) in m.dofs.iter().enumerate() {
            p[9 + k] = p[9 + k].clamp(d.lower, d.upper);
        }
    }

    // Squeeze: Jacobian transpose of the contact points toward their objects.
    let mut ws = m.workspace();
    m.forward(state, &mut ws);
    let mut world = vec![[0.0; 3]; syn.pen_points.len()];
    ws.transform(&syn.pen_points, &mut world);
    let threshold = opts.contact_mm / 1000.0;
    let mut pts = Vec::new();
    let mut dirs = Vec::new();
    let mut body_of = Vec::new();
    for (j, b) in scene.bodies.iter().enumerate() {
        let near = nearest_per_link(
            &syn.pen_points,
            &world,
            b,
            threshold,
            m.links.len(),
            Within::NearestPerLink,
        );
        for (l, v) in near.per_link.into_iter().enumerate() {
            if let Some(p) = v {
                let local = Vector3::from(syn.pen_points.local[p.index]);
                pts.push((l, local, Vector3::zeros()));
                dirs.push(-p.gradient / p.gradient.norm().max(1e-12));
                body_of.push(j);
            }
        }
    }
    let contact_links = pts.len();
    let mut q_squeeze: Vec<f64> = state[9..].to_vec();
    let mut per_object = vec![vec![0.0; m.dofs.len()]; scene.bodies.len()];
    if !pts.is_empty() {
        let set = PointSet::from_points(pts.clone());
        // from_points groups by link; keep the push directions in the same order.
        let mut order: Vec<usize> = (0..pts.len()).collect();
        order.sort_by_key(|&i| pts[i].0);
        let dirs: Vec<Vector3<f64>> = order.iter().map(|&i| dirs[i]).collect();
        let mut xw = vec![[0.0; 3]; set.len()];
        ws.transform(&set, &mut xw);
        let mut jac = vec![0.0; 3 * set.len() * n];
        ws.point_jacobian(m, &set, &xw, &mut jac);
        let mut dq = vec![0.0; m.dofs.len()];
        for (i, d) in dirs.iter().enumerate() {
            let own = &mut per_object[body_of[order[i]]];
            for k in 0..m.dofs.len() {
                for r in 0..3 {
                    let v = jac[(3 * i + r) * n + 9 + k] * d[r];
                    dq[k] += v;
                    own[k] += v;
                }
            }
        }
        let max = dq.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        if max > 0.0 {
            for (k, d) in m.dofs.iter().enumerate() {
                q_squeeze[k] =
                    (q_squeeze[k] + dq[k] / max * opts.squeeze_rad).clamp(d.lower, d.upper);
            }
        }
    }

    let object_squeeze = per_object
        .iter()
        .map(|dq| {
            let max = dq.iter().fold(0.0f64, |a, b| a.max(b.abs()));
            let unit: Vec<f64> = dq
                .iter()
                .map(|v| if max > 0.0 { v / max } else { 0.0 })
                .collect();
            by_name(exec, m, &unit)
        })
        .collect();
    let waypoints: Vec<([f64; 3], Vec<f64>)> = path
        .iter()
        .map(|s| ([s[0], s[1], s[2]], to_execution(exec, m, &s[9..])))
        .collect();
    let start = Start {
        base: waypoints[0].0,
        base_rot: [0.0; 3],
        q: waypoints[0].1.clone(),
        objects: Start::poses_of(&scene.bodies),
    };
    Plan {
        rotation: rot,
        start,
        controller: Scripted {
            waypoints,
            squeeze: to_execution(exec, m, &q_squeeze),
            base_rot: [0.0; 3],
            protocol: *protocol,
        },
        contact_links,
        object_squeeze,
    }
}
