//! Rollouts: a controller drives the base and finger actuators from the reach start to the
//! end of the lift; success means every object's centre of mass ends more than `success_m`
//! above where it started. A failure is one of four categories (`not_lifted`, `dropped`,
//! `unstable`, `scene`) with its numbers in words beside it; instability (non-finite or
//! exploding state) is such a failure, never a crash.

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_data::MjtWarning;
use mujoco_rs::wrappers::mj_model::traits::ModelType;
use serde::{Deserialize, Serialize};

use super::world::World;
use crate::scene::PlacedBody;

/// Timing and thresholds of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Protocol {
    /// Reaching time (s).
    pub reach_s: f64,
    /// Closing time (s).
    pub squeeze_s: f64,
    /// Lifting time (s).
    pub lift_s: f64,
    /// Holding time at the top (s).
    pub hold_s: f64,
    /// How far the base lifts (m).
    pub lift_m: f64,
    /// An object counts as lifted above this height gain (m).
    pub success_m: f64,
    /// Record a trajectory sample every this many steps.
    pub record_every: usize,
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol {
            reach_s: 1.0,
            squeeze_s: 0.5,
            lift_s: 1.0,
            hold_s: 0.5,
            lift_m: 0.2,
            success_m: 0.10,
            record_every: 20,
        }
    }
}

impl Protocol {
    /// Total duration (s).
    pub fn duration(&self) -> f64 {
        self.reach_s + self.squeeze_s + self.lift_s + self.hold_s
    }
}

/// What a controller sees.
pub struct Observation<'a> {
    /// Time since the start (s).
    pub time: f64,
    /// Base joint positions (x, y, z, rx, ry, rz).
    pub base: [f64; 6],
    /// Hand degrees of freedom.
    pub q: &'a [f64],
    /// Object positions (world).
    pub objects: &'a [[f64; 3]],
}

/// What a controller commands: position targets.
#[derive(Debug, Clone, PartialEq)]
pub struct Action {
    /// Base targets (x, y, z, rx, ry, rz).
    pub base: [f64; 6],
    /// Hand dof targets.
    pub q: Vec<f64>,
}

/// Drives a rollout. The scripted baseline is one implementation; a learned policy is
/// another.
pub trait Controller {
    /// Name recorded in the rollouts table.
    fn name(&self) -> &str;
    /// Targets for the next step.
    fn act(&mut self, obs: &Observation<'_>, action: &mut Action);
}

/// Where a rollout starts.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    /// Base position (the hand root's position).
    pub base: [f64; 3],
    /// Base hinge angles (rad) about the frame turned to the grasp's rotation (zero: the
    /// grasp's own rotation).
    pub base_rot: [f64; 3],
    /// Hand dofs.
    pub q: Vec<f64>,
    /// Object poses: position and quaternion (w, x, y, z).
    pub objects: Vec<([f64; 3], [f64; 4])>,
}

impl Start {
    /// Writes this start into a state's positions (`qpos` of `world`'s model).
    pub fn pose(&self, world: &World, qpos: &mut [f64]) {
        for k in 0..3 {
            qpos[world.base_qpos[k]] = self.base[k];
            qpos[world.base_qpos[3 + k]] = self.base_rot[k];
        }
        for (a, v) in world.dof_qpos.iter().zip(&self.q) {
            qpos[*a] = *v;
        }
        for (j, (p, q)) in self.objects.iter().enumerate() {
            let a = world.object_qpos[j];
            qpos[a..a + 3].copy_from_slice(p);
            qpos[a + 3..a + 7].copy_from_slice(q);
        }
    }

    /// Targets that hold this start.
    pub fn action(&self) -> Action {
        Action {
            base: [
                self.base[0],
                self.base[1],
                self.base[2],
                self.base_rot[0],
                self.base_rot[1],
                self.base_rot[2],
            ],
            q: self.q.clone(),
        }
    }

    /// The poses of placed objects, as `objects` holds them.
    pub fn poses_of(bodies: &[PlacedBody]) -> Vec<([f64; 3], [f64; 4])> {
        bodies
            .iter()
            .map(|b| {
                let q = b.rot.quaternion();
                ([b.pos.x, b.pos.y, b.pos.z], [q.w, q.i, q.j, q.k])
            })
            .collect()
    }
}

/// One recorded instant.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Step index.
    pub step: usize,
    /// Time (s).
    pub time: f64,
    /// Base joints.
    pub base: [f64; 6],
    /// Hand dofs.
    pub q: Vec<f64>,
    /// Object heights.
    pub objects_z: Vec<f64>,
}

/// The outcome of one rollout.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Every object lifted.
    pub success: bool,
    /// Height gain per object (m).
    pub lifts: Vec<f64>,
    /// Why it failed, as a category (empty on success): `not_lifted` (an object never rose
    /// above the success height), `dropped` (it did, and ended below), `unstable` (the
    /// simulation diverged), `scene` (the scene did not compile).
    pub failure: String,
    /// The failure in words, with its numbers (empty on success).
    pub detail: String,
    /// Highest height gain per object during the rollout (m).
    pub max_lifts: Vec<f64>,
    /// Steps simulated.
    pub steps: usize,
    /// Recorded samples.
    pub trajectory: Vec<Sample>,
}

/// The divergence warning MuJoCo raised for a state (it resets such a state itself), if any.
pub fn divergence<M: ModelType>(data: &MjData<M>) -> Option<MjtWarning> {
    let w = data.warning();
    [
        MjtWarning::mjWARN_BADQPOS,
        MjtWarning::mjWARN_BADQVEL,
        MjtWarning::mjWARN_BADQACC,
    ]
    .into_iter()
    .find(|k| w[*k as usize].number > 0)
}

/// A controller's view of a state: base joints, hand dofs, object positions.
pub fn read_view<M: ModelType>(
    data: &MjData<M>,
    world: &World,
    base: &mut [f64; 6],
    q: &mut [f64],
    objects: &mut [[f64; 3]],
) {
    let qpos = data.qpos();
    for k in 0..6 {
        base[k] = qpos[world.base_qpos[k]];
    }
    for (v, a) in q.iter_mut().zip(&world.dof_qpos) {
        *v = qpos[*a];
    }
    for (o, &b) in objects.iter_mut().zip(&world.object_body) {
        *o = data.xpos()[b];
    }
}

/// Writes a controller's targets into the actuator controls (base first, then the dofs).
pub fn write_targets<M: ModelType>(data: &mut MjData<M>, action: &Action) {
    let ctrl = data.ctrl_mut();
    ctrl[..6].copy_from_slice(&action.base);
    for (c, v) in ctrl[6..6 + action.q.len()].iter_mut().zip(&action.q) {
        *c = *v;
    }
}

/// Simulates one rollout.
pub fn simulate(
    world: &World,
    start: &Start,
    protocol: &Protocol,
    controller: &mut dyn Controller,
) -> Outcome {
    let mut run = Run::new(world, start, protocol);
    let steps = run.steps;
    run.advance(world, controller, steps);
    run.finish(world, protocol)
}

/// A rollout in progress: the simulation state and what the protocol's verdict needs (the
/// start heights, the highest heights so far, the samples, an instability found). It
/// advances to a given step and can be cloned there, so that several controllers can go on
/// from one shared state; [`simulate`] is one `Run` from the first step to the last.
#[derive(Clone)]
pub struct Run<'w> {
    /// The simulation state.
    pub data: MjData<&'w MjModel>,
    /// Steps simulated so far.
    pub step: usize,
    /// Steps of the whole protocol.
    pub steps: usize,
    /// The targets in force (a controller updates them in place).
    pub action: Action,
    start_z: Vec<f64>,
    max_z: Vec<f64>,
    q: Vec<f64>,
    objects: Vec<[f64; 3]>,
    trajectory: Vec<Sample>,
    record_every: usize,
    failure: String,
    detail: String,
}

impl<'w> Run<'w> {
    /// A rollout of `world` posed at `start`, before its first step.
    pub fn new(world: &'w World, start: &Start, protocol: &Protocol) -> Run<'w> {
        let mut data = MjData::new(&*world.model);
        start.pose(world, data.qpos_mut());
        data.forward();
        let start_z: Vec<f64> = world
            .object_body
            .iter()
            .map(|&b| data.xipos()[b][2])
            .collect();
        let dt = world.model.opt().timestep;
        let steps = (protocol.duration() / dt).round() as usize;
        Run {
            data,
            step: 0,
            steps,
            action: start.action(),
            max_z: start_z.clone(),
            start_z,
            q: vec![0.0; world.dof_qpos.len()],
            objects: vec![[0.0; 3]; world.object_body.len()],
            trajectory: Vec::with_capacity(steps / protocol.record_every.max(1) + 2),
            record_every: protocol.record_every,
            failure: String::new(),
            detail: String::new(),
        }
    }

    /// Whether the rollout has ended (all its steps done, or the simulation diverged).
    pub fn ended(&self) -> bool {
        self.step >= self.steps || !self.failure.is_empty()
    }

    /// Object centre-of-mass heights at the start (m).
    pub fn start_z(&self) -> &[f64] {
        &self.start_z
    }

    /// Steps on with `controller` until step `until` (at most the protocol's last), or
    /// until the simulation diverges.
    pub fn advance(&mut self, world: &World, controller: &mut dyn Controller, until: usize) {
        let dt = world.model.opt().timestep;
        let until = until.min(self.steps);
        while self.step < until && self.failure.is_empty() {
            let step = self.step;
            let data = &mut self.data;
            let mut base = [0.0; 6];
            read_view(data, world, &mut base, &mut self.q, &mut self.objects);
            for (&b, m) in world.object_body.iter().zip(&mut self.max_z) {
                *m = m.max(data.xipos()[b][2]);
            }
            if !data.qpos().iter().all(|v| v.is_finite() && v.abs() < 1e3) {
                self.failure = "unstable".into();
                self.detail = format!(
                    "the state left the finite range at t = {:.3} s",
                    step as f64 * dt
                );
                break;
            }
            if self.record_every > 0 && step.is_multiple_of(self.record_every) {
                self.trajectory.push(Sample {
                    step,
                    time: step as f64 * dt,
                    base,
                    q: self.q.clone(),
                    objects_z: self.objects.iter().map(|o| o[2]).collect(),
                });
            }
            let obs = Observation {
                time: step as f64 * dt,
                base,
                q: &self.q,
                objects: &self.objects,
            };
            controller.act(&obs, &mut self.action);
            write_targets(data, &self.action);
            data.step();
            self.step = step + 1;
            // MuJoCo resets a diverging state itself and counts a warning: a failure too.
            if let Some(k) = divergence(data) {
                self.failure = "unstable".into();
                self.detail = format!(
                    "MuJoCo reset a diverging state ({k:?}) at t = {:.3} s",
                    self.step as f64 * dt
                );
            }
        }
    }

    /// The protocol's verdict on the rollout as it stands.
    pub fn finish(self, world: &World, protocol: &Protocol) -> Outcome {
        let data = &self.data;
        let lifts: Vec<f64> = world
            .object_body
            .iter()
            .zip(&self.start_z)
            .map(|(&b, z0)| {
                let z = data.xipos()[b][2];
                if z.is_finite() { z - z0 } else { f64::NAN }
            })
            .collect();
        let max_lifts: Vec<f64> = self
            .max_z
            .iter()
            .zip(&self.start_z)
            .map(|(m, z0)| m - z0)
            .collect();
        let finite = data.qpos().iter().all(|v| v.is_finite());
        judge(
            Ended {
                lifts,
                max_lifts,
                failure: self.failure,
                detail: self.detail,
                finite,
                steps: self.step,
            },
            self.trajectory,
            protocol,
        )
    }
}

/// How a rollout ended, before it is judged: height gains at the end and at their highest,
/// an instability found on the way (empty when none), whether the final state is finite,
/// and the steps simulated.
pub struct Ended {
    /// Height gain of each object at the end (m).
    pub lifts: Vec<f64>,
    /// Highest height gain of each object (m).
    pub max_lifts: Vec<f64>,
    /// `"unstable"` when the simulation diverged, else empty.
    pub failure: String,
    /// Its words.
    pub detail: String,
    /// Every position of the final state is finite.
    pub finite: bool,
    /// Steps simulated.
    pub steps: usize,
}

/// The protocol's verdict on a rollout (success, or which failure and its numbers in
/// words); every controller's rollouts are judged by this one function.
pub fn judge(e: Ended, trajectory: Vec<Sample>, protocol: &Protocol) -> Outcome {
    let Ended {
        lifts,
        max_lifts,
        mut failure,
        mut detail,
        finite,
        steps,
    } = e;
    if failure.is_empty() && !finite {
        failure = "unstable".into();
        detail = "non-finite state at the end".into();
    }
    let success = failure.is_empty() && lifts.iter().all(|l| *l > protocol.success_m);
    if failure.is_empty() && !success {
        let short: Vec<usize> = (0..lifts.len())
            .filter(|&j| lifts[j].is_nan() || lifts[j] <= protocol.success_m)
            .collect();
        // Dropped: every object that ended low had been above the success height.
        let dropped = short.iter().all(|&j| max_lifts[j] > protocol.success_m);
        failure = if dropped { "dropped" } else { "not_lifted" }.into();
        let words: Vec<String> = short
            .iter()
            // Rounded to millimetres, without a "-0".
            .map(|&j| {
                format!(
                    "object {j} rose {:.0} mm (at most {:.0} mm)",
                    (lifts[j] * 1000.0).round() + 0.0,
                    (max_lifts[j] * 1000.0).round() + 0.0
                )
            })
            .collect();
        detail = format!(
            "needs {:.0} mm: {}",
            protocol.success_m * 1000.0,
            words.join(", ")
        );
    }
    Outcome {
        success,
        lifts,
        failure,
        detail,
        max_lifts,
        steps,
        trajectory,
    }
}

/// The scripted baseline: reach along waypoints while the fingers move from open to the
/// pre-grasp, squeeze (every in-contact link pushed toward its object along the contact
/// normal, as joint targets past the pre-grasp), lift the base, hold.
#[derive(Debug, Clone)]
pub struct Scripted {
    /// Reach waypoints: base position and finger targets, evenly spread over the reach.
    pub waypoints: Vec<([f64; 3], Vec<f64>)>,
    /// Finger targets while squeezing and lifting.
    pub squeeze: Vec<f64>,
    /// Base hinge targets throughout (rad; zero: the grasp's rotation).
    pub base_rot: [f64; 3],
    /// The protocol.
    pub protocol: Protocol,
}

impl Controller for Scripted {
    fn name(&self) -> &str {
        "scripted"
    }

    fn act(&mut self, obs: &Observation<'_>, action: &mut Action) {
        let p = &self.protocol;
        let t = obs.time;
        let n = self.waypoints.len();
        let last = &self.waypoints[n - 1];
        if t < p.reach_s && n > 1 {
            let s = (t / p.reach_s).clamp(0.0, 1.0) * (n - 1) as f64;
            let i = (s.floor() as usize).min(n - 2);
            let f = s - i as f64;
            let (a, b) = (&self.waypoints[i], &self.waypoints[i + 1]);
            for k in 0..3 {
                action.base[k] = a.0[k] + f * (b.0[k] - a.0[k]);
            }
            for (v, (x, y)) in action.q.iter_mut().zip(a.1.iter().zip(&b.1)) {
                *v = x + f * (y - x);
            }
        } else if t < p.reach_s + p.squeeze_s {
            action.base[..3].copy_from_slice(&last.0);
            let f = ((t - p.reach_s) / p.squeeze_s).clamp(0.0, 1.0);
            for (v, (x, y)) in action.q.iter_mut().zip(last.1.iter().zip(&self.squeeze)) {
                *v = x + f * (y - x);
            }
        } else {
            let f = ((t - p.reach_s - p.squeeze_s) / p.lift_s).clamp(0.0, 1.0);
            action.base[..3].copy_from_slice(&last.0);
            action.base[2] = last.0[2] + f * p.lift_m;
            action.q.copy_from_slice(&self.squeeze);
        }
        action.base[3..].copy_from_slice(&self.base_rot);
    }
}
