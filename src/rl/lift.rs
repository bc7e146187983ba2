//! The lifting environment of the paper's Sec. III-A: one episode is one pre-grasp. The
//! rollout stage's scene and scripted reach bring the hand to the pre-grasp (computed once
//! per task and kept as a MuJoCo state); from there the policy acts at `control_hz` for the
//! squeeze, the lift and the hold, with MuJoCo substeps in between.
//!
//! Actions (all in [-1, 1]) are residuals on the scripted baseline, so that a zero action
//! is the baseline: base position offsets (times `move_m`), base hinge offsets (times
//! `turn_rad`) and joint target offsets (times `q_rad`) from the scripted targets of the
//! same instant. With `smooth` > 0 the applied residual is a low-pass filter of the
//! actions, `r_t = smooth * r_(t-1) + (1 - smooth) * a_t` (`r` = 0 at the start), so that
//! exploration noise moves the fingers slowly rather than shaking them every control step;
//! the observation then ends with `r_(t-1)` (one value per action), which keeps it Markov.
//! With `squeeze_rad` > 0 the actions end with one extra squeeze per object slot: object
//! j's action times `squeeze_rad` moves the fingers further along the plan's squeeze of
//! the links touching j (scaled so that its largest joint moves `squeeze_rad` at full
//! action; absent objects' slots do nothing), so that the policy can grip a slipping
//! object harder without finding that direction among the joints one by one.
//!
//! Observations are in the hand frame (the wrist body's position and rotation), so turning
//! the whole scene about the vertical axis leaves them unchanged; their layout, and the
//! settings ([`LiftConfig`]) that set it, are [`super::layout`]'s.
//!
//! Reward of a control step (Eq. 4):
//!
//! ```text
//! w_lift * min_j h_j + w_succ * [all h_j > bonus_m]
//!   - w_rot * |rotation residue| - w_q * mean |q - q_goal| - w_obj * mean_j |p_j - goal_j|
//! ```
//!
//! with h_j the height gain of object j since the start of the rollout and p_j its position
//! in the hand frame. Success exactly as the rollout stage: every object more than
//! `success_m` above its start at the end. A diverging simulation ends the episode as a
//! failure and is counted; it never reaches the update as a NaN.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Rotation3, Vector3};

use super::curriculum::TaskDraw;
use super::env::{Env, Outcome};
use super::layout::{LiftConfig, OBJECT_SLOTS, OBJECT_VALUES, act_len, obs_len};
use super::policy::Policy;
use crate::math::Rng;
use crate::scene::PlacedBody;
use crate::sim::{
    Action, Controller, Ended, Observation, Outcome as Rollout, Plan, Protocol, Sample, Scripted,
    World, divergence, judge, read_view, write_targets,
};

/// The simulation state of one environment, on a model shared by all of them.
pub(super) type Data = MjData<Arc<MjModel>>;

/// A saved MuJoCo state.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Positions.
    pub qpos: Vec<f64>,
    /// Velocities.
    pub qvel: Vec<f64>,
    /// Controls.
    pub ctrl: Vec<f64>,
    /// The constraint solver's warm start (without it a resumed state steps differently
    /// in the last bits).
    pub warmstart: Vec<f64>,
}

/// One pre-grasp to learn on: its world, its scripted plan, and the state after the reach.
pub struct LiftTask {
    world: Arc<World>,
    controller: Scripted,
    protocol: Protocol,
    /// The state at the end of the reach: where episodes start.
    pub pregrasp: Snapshot,
    /// Object centre-of-mass heights at the start of the rollout (before the reach).
    pub start_z: Vec<f64>,
    /// Hand position and rotation at the pre-grasp (world).
    pub goal_pose: (Vector3<f64>, Matrix3<f64>),
    /// Hand dofs at the pre-grasp (the scripted reach's last targets).
    pub goal_q: Vec<f64>,
    /// Object positions in the hand frame at the pre-grasp.
    pub goal_objects: Vec<Vector3<f64>>,
    /// Object half extents in their own frames.
    pub extents: Vec<[f64; 3]>,
    /// Per object, the plan's squeeze of the links touching it (hand dofs, largest 1).
    object_squeeze: Vec<Vec<f64>>,
    /// Velocity (dof) addresses: base joints, hand dofs, objects' free joints.
    vel: Velocities,
}

/// Where the velocities of the joints an observation reads live in `qvel`.
struct Velocities {
    base: [usize; 6],
    dofs: Vec<usize>,
    objects: Vec<usize>,
}

impl Velocities {
    fn of(world: &World) -> Velocities {
        let m = &world.model;
        Velocities {
            base: world.base_qpos.map(|a| dof_of(m, a)),
            dofs: world.dof_qpos.iter().map(|&a| dof_of(m, a)).collect(),
            objects: world.object_qpos.iter().map(|&a| dof_of(m, a)).collect(),
        }
    }
}

/// The hand frame: the base body's position and rotation (world).
pub(super) fn hand_frame(data: &Data, world: &World) -> (Vector3<f64>, Matrix3<f64>) {
    let p = data.xpos()[world.base_body];
    let m = data.xmat()[world.base_body];
    (
        Vector3::new(p[0], p[1], p[2]),
        Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]),
    )
}

/// Whether the simulation has diverged (a MuJoCo warning, or a position out of bounds).
pub(super) fn diverged(data: &Data) -> bool {
    divergence(data).is_some() || !data.qpos().iter().all(|v| v.is_finite() && v.abs() < 1e3)
}

impl LiftTask {
    /// Runs the scripted reach of `plan` in `world` (exactly as the rollout stage's first
    /// `protocol.reach_s` seconds) and keeps the state at its end. `bodies`: the placed
    /// objects (for their extents). Fails when the reach diverges.
    pub fn new(
        world: Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        bodies: &[PlacedBody],
    ) -> Result<LiftTask, String> {
        let mut data = MjData::new(world.model.clone());
        let start = &plan.start;
        start.pose(&world, data.qpos_mut());
        data.forward();
        let start_z: Vec<f64> = world
            .object_body
            .iter()
            .map(|&b| data.xipos()[b][2])
            .collect();
        let dt = world.model.opt().timestep;
        let reach_steps = (protocol.reach_s / dt).round() as usize;
        let mut controller = plan.controller.clone();
        let n_dof = world.dof_qpos.len();
        let mut action = start.action();
        let (mut base, mut q) = ([0.0; 6], vec![0.0; n_dof]);
        let mut objects = vec![[0.0; 3]; world.object_body.len()];
        for step in 0..reach_steps {
            read_view(&data, &world, &mut base, &mut q, &mut objects);
            let obs = Observation {
                time: step as f64 * dt,
                base,
                q: &q,
                objects: &objects,
            };
            controller.act(&obs, &mut action);
            write_targets(&mut data, &action);
            data.step();
            if diverged(&data) {
                return Err(format!(
                    "the reach diverged at t = {:.3} s",
                    (step + 1) as f64 * dt
                ));
            }
        }
        let pregrasp = Snapshot {
            qpos: data.qpos().to_vec(),
            qvel: data.qvel().to_vec(),
            ctrl: data.ctrl().to_vec(),
            warmstart: data.qacc_warmstart().to_vec(),
        };
        // The goal: where the scripted reach ends (its last waypoint), with the hinges at
        // the plan's turn, in the world.
        let (p_now, r_now) = hand_frame(&data, &world);
        let goal_q = controller
            .waypoints
            .last()
            .map_or(q.clone(), |w| w.1.clone());
        let goal_objects = world
            .object_body
            .iter()
            .map(|&b| {
                let x = data.xipos()[b];
                r_now.transpose() * (Vector3::new(x[0], x[1], x[2]) - p_now)
            })
            .collect();
        let extents = bodies
            .iter()
            .map(|b| {
                let r = b.rot.to_rotation_matrix();
                let mut lo = [f64::INFINITY; 3];
                let mut hi = [f64::NEG_INFINITY; 3];
                for s in &b.surface {
                    let l = r.transpose() * (Vector3::new(s[0], s[1], s[2]) - b.pos);
                    for k in 0..3 {
                        lo[k] = lo[k].min(l[k]);
                        hi[k] = hi[k].max(l[k]);
                    }
                }
                [0, 1, 2].map(|k| {
                    if hi[k] >= lo[k] {
                        0.5 * (hi[k] - lo[k])
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        Ok(LiftTask {
            vel: Velocities::of(&world),
            world,
            controller,
            protocol: *protocol,
            pregrasp,
            start_z,
            goal_pose: (p_now, r_now),
            goal_q,
            goal_objects,
            extents,
            object_squeeze: plan.object_squeeze.clone(),
        })
    }

    /// The hand's degrees of freedom.
    pub fn dofs(&self) -> usize {
        self.world.dof_qpos.len()
    }

    /// The scene.
    pub fn world(&self) -> &Arc<World> {
        &self.world
    }

    /// The scripted controller of the attempt (its plan, perturbed).
    pub fn controller(&self) -> &Scripted {
        &self.controller
    }

    /// The protocol's timing and threshold.
    pub fn protocol(&self) -> &Protocol {
        &self.protocol
    }

    /// A simulation state at the pre-grasp, where episodes start.
    pub(super) fn start(&self) -> Data {
        let mut data = MjData::new(self.world.model.clone());
        data.qpos_mut().copy_from_slice(&self.pregrasp.qpos);
        data.qvel_mut().copy_from_slice(&self.pregrasp.qvel);
        data.ctrl_mut().copy_from_slice(&self.pregrasp.ctrl);
        data.forward();
        data.qacc_warmstart_mut()
            .copy_from_slice(&self.pregrasp.warmstart);
        data
    }

    /// Control substeps per action at `control_hz`, and actions per episode (the squeeze,
    /// lift and hold).
    pub(super) fn schedule(&self, control_hz: f64) -> (usize, usize) {
        let dt = self.world.model.opt().timestep;
        let substeps = ((1.0 / control_hz) / dt).round().max(1.0) as usize;
        let p = &self.protocol;
        let episode_s = p.squeeze_s + p.lift_s + p.hold_s;
        let steps = ((episode_s / dt).round() as usize / substeps).max(1);
        (substeps, steps)
    }

    /// Object height gains since the rollout's start (m) in state `d`.
    pub(super) fn heights(&self, d: &Data) -> Vec<f64> {
        self.world
            .object_body
            .iter()
            .zip(&self.start_z)
            .map(|(&b, z0)| d.xipos()[b][2] - z0)
            .collect()
    }

    /// The hand's own part of the observation (the first [`super::layout::proprio_len`]
    /// values of the layout): its pose relative to the pre-grasp and velocity in the hand
    /// frame, q, q velocity, q - q_goal and the time left.
    pub(super) fn proprioception(&self, d: &Data, time_left: f64, out: &mut Vec<f64>) {
        let w = &self.world;
        let (p, r) = hand_frame(d, w);
        let rt = r.transpose();
        let (gp, gr) = &self.goal_pose;
        out.extend((rt * (p - gp)).iter());
        let rel = Rotation3::from_matrix_unchecked(gr.transpose() * r);
        out.extend(rel.scaled_axis().iter());
        let qvel = d.qvel();
        let qpos = d.qpos();
        // Slides' velocities are world velocities; the hinges' are already about hand axes.
        let vb = &self.vel.base;
        let v = Vector3::new(qvel[vb[0]], qvel[vb[1]], qvel[vb[2]]);
        out.extend((rt * v).iter());
        for &k in &vb[3..] {
            out.push(qvel[k]);
        }
        for &a in &w.dof_qpos {
            out.push(qpos[a]);
        }
        for &k in &self.vel.dofs {
            out.push(qvel[k]);
        }
        for (i, &a) in w.dof_qpos.iter().enumerate() {
            out.push(qpos[a] - self.goal_q[i]);
        }
        out.push(time_left);
    }
}

/// The velocity (dof) address of the joint whose position starts at qpos address `qadr`.
fn dof_of(model: &MjModel, qadr: usize) -> usize {
    let q = model.jnt_qposadr();
    let j = (0..q.len())
        .find(|&j| q[j] as usize == qadr)
        .expect("a joint at this qpos address");
    model.jnt_dofadr()[j] as usize
}

/// The lifting environment over a set of tasks (pre-grasps) of one hand.
pub struct LiftEnv {
    tasks: Arc<Vec<LiftTask>>,
    /// How a reset draws its task: uniformly over `tasks` when absent, else by the
    /// curriculum's pools.
    draw: Option<Arc<TaskDraw>>,
    cfg: LiftConfig,
    task: usize,
    data: Option<Data>,
    step: usize,
    steps: usize,
    substeps: usize,
    dofs: usize,
    diverged: Arc<AtomicU64>,
    drive: Drive,
    /// The residual applied at the last step, one value per action (the filter's state
    /// with `smooth` > 0).
    applied: Vec<f64>,
}

/// The scripted controller of the current episode's task and the buffers its view and
/// targets live in (set at each reset, reused by every step).
struct Drive {
    controller: Scripted,
    base: [f64; 6],
    q: Vec<f64>,
    objects: Vec<[f64; 3]>,
    action: Action,
}

impl Drive {
    fn new(t: &LiftTask) -> Drive {
        let n = t.dofs();
        Drive {
            controller: t.controller.clone(),
            base: [0.0; 6],
            q: vec![0.0; n],
            objects: vec![[0.0; 3]; t.world.object_body.len()],
            action: Action {
                base: [0.0; 6],
                q: vec![0.0; n],
            },
        }
    }
}

impl LiftEnv {
    /// An environment drawing its episodes from `tasks` (all of one hand). `diverged`
    /// counts episodes that ended because the simulation diverged.
    pub fn new(tasks: Arc<Vec<LiftTask>>, cfg: LiftConfig, diverged: Arc<AtomicU64>) -> LiftEnv {
        assert!(!tasks.is_empty(), "at least one task");
        let dofs = tasks[0].dofs();
        assert!(tasks.iter().all(|t| t.dofs() == dofs), "tasks of one hand");
        let drive = Drive::new(&tasks[0]);
        LiftEnv {
            tasks,
            draw: None,
            cfg,
            task: 0,
            data: None,
            step: 0,
            steps: 1,
            substeps: 1,
            dofs,
            diverged,
            drive,
            applied: vec![0.0; act_len(dofs, &cfg)],
        }
    }

    /// Resets draw their task from `draw`'s pools (of this environment's task list).
    pub fn with_draw(mut self, draw: Arc<TaskDraw>) -> LiftEnv {
        assert!(
            draw.pools().iter().all(|r| r.end <= self.tasks.len()),
            "pools within the task list"
        );
        self.draw = Some(draw);
        self
    }

    /// The task of the current episode.
    pub fn task(&self) -> usize {
        self.task
    }

    /// The simulation state of the current episode.
    pub fn state(&self) -> Option<Snapshot> {
        let d = self.data.as_ref()?;
        Some(Snapshot {
            qpos: d.qpos().to_vec(),
            qvel: d.qvel().to_vec(),
            ctrl: d.ctrl().to_vec(),
            warmstart: d.qacc_warmstart().to_vec(),
        })
    }

    /// Starts an episode on task `task` (what [`Env::reset`] does after drawing it).
    pub fn reset_to(&mut self, task: usize, obs: &mut [f32]) {
        self.task = task;
        let t = &self.tasks[task];
        (self.substeps, self.steps) = t.schedule(self.cfg.control_hz);
        self.step = 0;
        self.data = Some(t.start());
        self.drive = Drive::new(t);
        self.applied.iter_mut().for_each(|v| *v = 0.0);
        let h = self.heights();
        self.observe(obs, &h);
    }

    /// Object height gains since the rollout's start (m).
    pub fn heights(&self) -> Vec<f64> {
        self.tasks[self.task].heights(self.data.as_ref().expect("an episode"))
    }

    /// A trajectory sample of the current state (as the rollout stage records them).
    pub fn sample(&self) -> Sample {
        let t = &self.tasks[self.task];
        let d = self.data.as_ref().expect("an episode");
        let (mut base, mut q) = ([0.0; 6], vec![0.0; self.dofs]);
        let mut objects = vec![[0.0; 3]; t.world.object_body.len()];
        read_view(d, &t.world, &mut base, &mut q, &mut objects);
        let dt = t.world.model.opt().timestep;
        let step = (t.protocol.reach_s / dt).round() as usize + self.step * self.substeps;
        Sample {
            step,
            time: step as f64 * dt,
            base,
            q,
            objects_z: objects.iter().map(|o| o[2]).collect(),
        }
    }

    fn observe(&self, obs: &mut [f32], heights: &[f64]) {
        let t = &self.tasks[self.task];
        let w = &t.world;
        let d = self.data.as_ref().expect("an episode");
        let (p, r) = hand_frame(d, w);
        let rt = r.transpose();
        let mut out: Vec<f64> = Vec::with_capacity(obs.len());
        t.proprioception(d, 1.0 - self.step as f64 / self.steps as f64, &mut out);
        if !self.cfg.goal {
            // q - q_goal: the last dofs values before the time left.
            let n = out.len();
            out[n - 1 - self.dofs..n - 1]
                .iter_mut()
                .for_each(|v| *v = 0.0);
        }
        let qvel = d.qvel();
        for j in 0..OBJECT_SLOTS {
            if j >= w.object_body.len() {
                out.extend([0.0; OBJECT_VALUES]);
                continue;
            }
            let b = w.object_body[j];
            let x = d.xipos()[b];
            let local = rt * (Vector3::new(x[0], x[1], x[2]) - p);
            out.push(1.0);
            out.extend(local.iter());
            if self.cfg.goal {
                out.extend((local - t.goal_objects[j]).iter());
            } else {
                out.extend([0.0; 3]);
            }
            // The object's free joint: linear velocity first (world frame).
            let k = t.vel.objects[j];
            let vel = Vector3::new(qvel[k], qvel[k + 1], qvel[k + 2]);
            out.extend((rt * vel).iter());
            out.push(heights[j]);
            out.extend(t.extents[j]);
            let m = d.xmat()[b];
            let ro = Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
            let rel = rt * ro;
            for c in 0..2 {
                for k in 0..3 {
                    out.push(rel[(k, c)]);
                }
            }
        }
        if self.cfg.smooth > 0.0 {
            out.extend(&self.applied);
        }
        debug_assert_eq!(out.len(), obs.len());
        for (o, v) in obs.iter_mut().zip(out) {
            *o = if v.is_finite() { v as f32 } else { 0.0 };
        }
    }

    /// The reward terms of the current state (Eq. 4), and whether every object is above
    /// the bonus height.
    fn reward(&self, h: &[f64]) -> f64 {
        let c = &self.cfg;
        let t = &self.tasks[self.task];
        let w = &t.world;
        let d = self.data.as_ref().expect("an episode");
        let min_h = h.iter().cloned().fold(f64::INFINITY, f64::min).max(0.0);
        let bonus = h.iter().all(|&x| x > c.bonus_m);
        let lift = c.w_lift * min_h + if bonus { c.w_succ } else { 0.0 };
        if !c.goal {
            return lift;
        }
        let (p, r) = hand_frame(d, w);
        let rot = Rotation3::from_matrix_unchecked(t.goal_pose.1.transpose() * r).angle();
        let qpos = d.qpos();
        let q_res = w
            .dof_qpos
            .iter()
            .zip(&t.goal_q)
            .map(|(&a, g)| (qpos[a] - g).abs())
            .sum::<f64>()
            / w.dof_qpos.len().max(1) as f64;
        let obj_res = w
            .object_body
            .iter()
            .zip(&t.goal_objects)
            .map(|(&b, g)| {
                let x = d.xipos()[b];
                (r.transpose() * (Vector3::new(x[0], x[1], x[2]) - p) - g).norm()
            })
            .sum::<f64>()
            / w.object_body.len().max(1) as f64;
        lift - c.w_rot * rot - c.w_q * q_res - c.w_obj * obj_res
    }
}

impl Env for LiftEnv {
    fn obs_len(&self) -> usize {
        obs_len(self.dofs, &self.cfg)
    }

    fn act_len(&self) -> usize {
        act_len(self.dofs, &self.cfg)
    }

    fn reset(&mut self, rng: &mut Rng, obs: &mut [f32]) {
        let task = match &self.draw {
            None => (rng.next_u64() % self.tasks.len() as u64) as usize,
            Some(d) => d.pick(rng),
        };
        self.reset_to(task, obs);
    }

    fn step(&mut self, a: &[f32], obs: &mut [f32]) -> Outcome {
        let tasks = self.tasks.clone();
        let t = &tasks[self.task];
        let cfg = self.cfg;
        let dt = t.world.model.opt().timestep;
        let mut bad = false;
        // The residual this step applies: the action, or its low-pass filter.
        for (r, x) in self.applied.iter_mut().zip(a) {
            let x = f64::from(*x);
            *r = if cfg.smooth > 0.0 {
                cfg.smooth * *r + (1.0 - cfg.smooth) * x
            } else {
                x
            };
        }
        let a = &self.applied;
        {
            let data = self.data.as_mut().expect("an episode");
            let Drive {
                controller,
                base,
                q,
                objects,
                action,
            } = &mut self.drive;
            for sub in 0..self.substeps {
                // The same instants as the rollout stage's (step index times dt).
                let reach = (t.protocol.reach_s / dt).round() as usize;
                let time = (reach + self.step * self.substeps + sub) as f64 * dt;
                read_view(data, &t.world, base, q, objects);
                let obs_c = Observation {
                    time,
                    base: *base,
                    q,
                    objects,
                };
                controller.act(&obs_c, action);
                for k in 0..3 {
                    action.base[k] += cfg.move_m * a[k];
                    action.base[3 + k] += cfg.turn_rad * a[3 + k];
                }
                for (i, v) in action.q.iter_mut().enumerate() {
                    *v += cfg.q_rad * a[6 + i];
                }
                if cfg.squeeze_rad > 0.0 {
                    let extra = &a[6 + self.dofs..];
                    for (u, x) in t.object_squeeze.iter().zip(extra) {
                        for (v, d) in action.q.iter_mut().zip(u) {
                            *v += cfg.squeeze_rad * x * d;
                        }
                    }
                }
                write_targets(data, action);
                data.step();
                if diverged(data) {
                    bad = true;
                    break;
                }
            }
        }
        self.step += 1;
        if bad {
            self.diverged.fetch_add(1, Ordering::Relaxed);
            // The state is garbage: report a neutral observation of the start instead.
            let task = self.task;
            self.reset_to(task, obs);
            return Outcome {
                reward: 0.0,
                done: true,
                success: false,
            };
        }
        let h = self.heights();
        let reward = self.reward(&h);
        let done = self.step >= self.steps;
        let success = done && h.iter().all(|&h| h > t.protocol.success_m);
        self.observe(obs, &h);
        Outcome {
            reward: reward as f32,
            done,
            success,
        }
    }
}

/// The end of an attempt whose simulation diverged (or whose reach did) after `steps`.
pub(super) fn unstable(detail: String, objects: usize, steps: usize) -> Ended {
    Ended {
        lifts: vec![f64::NAN; objects],
        max_lifts: vec![f64::NAN; objects],
        failure: "unstable".into(),
        detail,
        finite: false,
        steps,
    }
}

/// One rollout attempt of the rollout stage with the learned controller: the scripted
/// reach of `plan` (as [`LiftTask::new`]), then `policy`'s mean actions at its control rate
/// for the squeeze, lift and hold; judged like every rollout ([`judge`]). Trajectory samples
/// are taken at each control step after the reach (when the protocol records any).
pub fn policy_attempt(
    world: &Arc<World>,
    plan: &Plan,
    protocol: &Protocol,
    bodies: &[PlacedBody],
    policy: &Policy,
) -> Rollout {
    let n = world.object_body.len();
    let unstable = |detail: String, steps: usize, trajectory: Vec<Sample>| {
        judge(unstable(detail, n, steps), trajectory, protocol)
    };
    let task = match LiftTask::new(world.clone(), plan, protocol, bodies) {
        Ok(t) => t,
        Err(e) => return unstable(e, 0, Vec::new()),
    };
    let diverged = Arc::new(AtomicU64::new(0));
    let mut env = LiftEnv::new(Arc::new(vec![task]), policy.config.lift, diverged.clone());
    let mut obs = vec![0.0; env.obs_len()];
    env.reset_to(0, &mut obs);
    let mut action = vec![0.0; env.act_len()];
    let mut max_lifts = env.heights();
    let mut trajectory = Vec::new();
    let record = protocol.record_every > 0;
    let dt = world.model.opt().timestep;
    let reach = (protocol.reach_s / dt).round() as usize;
    for k in 1.. {
        if record {
            trajectory.push(env.sample());
        }
        policy.act(&obs, &mut action);
        let out = env.step(&action, &mut obs);
        if diverged.load(Ordering::Relaxed) > 0 {
            return unstable(
                format!(
                    "the simulation diverged under the policy at t = {:.3} s",
                    (reach + k * env.substeps) as f64 * dt
                ),
                reach + k * env.substeps,
                trajectory,
            );
        }
        let h = env.heights();
        for (m, x) in max_lifts.iter_mut().zip(&h) {
            *m = m.max(*x);
        }
        if out.done {
            if record {
                trajectory.push(env.sample());
            }
            let finite = env
                .data
                .as_ref()
                .is_some_and(|d| d.qpos().iter().all(|v| v.is_finite()));
            return judge(
                Ended {
                    lifts: h,
                    max_lifts,
                    failure: String::new(),
                    detail: String::new(),
                    finite,
                    steps: reach + env.step * env.substeps,
                },
                trajectory,
                protocol,
            );
        }
    }
    unreachable!("an episode ends after its steps")
}
