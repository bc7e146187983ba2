//! The point-cloud student of the paper's Sec. III-C, distilled from a teacher by DAgger
//! (Ross et al. 2011) as UniDexGrasp does: the student never sees the objects' state, only
//! what a fixed depth camera sees of them, and the hand's own proprioception.
//!
//! - The camera ([`Camera`]) stands `distance_m` from the objects' centre at the pre-grasp
//!   (raised by half the lift, so that the lifted objects stay in view), looking at it from
//!   `azimuth_deg` about the vertical and `elevation_deg` above the table. Its image is
//!   `pixels` x `pixels` rays over `fov_deg` (MuJoCo's ray casting against every moving geom:
//!   the hand occludes the objects as it does for a real camera). The rays that end on an
//!   object give its visible points, taken in the hand frame with Gaussian noise of
//!   `noise_mm`, and resampled to `points` (every k-th hit, or the hits repeated when fewer;
//!   all zero when no object is seen). Each point is (x, y, z in decimetres, the one-hot of
//!   the object it lies on): a segmented cloud, as a robot's would be after segmentation.
//! - The student ([`StudentNet`] in burn, [`StudentPolicy`] in plain Rust to act) is a
//!   PointNet: a shared two-layer ReLU MLP over the points, max-pooled, concatenated with the
//!   normalised proprioception (the first [`proprio_len`] values of the lifting
//!   environment's observation), two ReLU layers and a tanh.
//! - Its actions are targets, not residuals on the scripted controller, so that a scripted
//!   teacher has something to teach: base offsets across (times `move_m`) and up (times
//!   `lift_m`), base hinge offsets (times `turn_rad`) and joint offsets (times `q_rad`) from
//!   the hold, the scripted controller's targets at the end of the reach (the pre-grasp the
//!   attempt aims at: the goal every policy of the paper is given). One action holds for a
//!   control step.
//! - The teacher is the scripted controller (squeeze, then lift): its label at a state is its
//!   target at that instant in the same terms, clipped to [-1, 1]. Round 0 lets the teacher
//!   act; each later round lets the student act (DAgger with beta = 0), the teacher labels
//!   every state the student visits, the labelled states join the set, and the student is
//!   trained on all of them again (MSE, AdamW, `epochs` passes per round). Mode `bc` lets the
//!   teacher act in every round instead: behaviour cloning on the teacher's states with the
//!   same number of episodes and updates, the comparison DAgger is judged against.
//!
//! Determinism: episodes depend only on their task and seed (they run in parallel on rayon
//! in any order); the minibatch order comes from the options' seed; burn's CPU kernels may
//! sum in another order on another thread count, so the same seed and thread count give the
//! same student.

use std::sync::Arc;
use std::time::Instant;

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Vector3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::layout::{OBJECT_SLOTS, proprio_len};
use super::lift::{Data, LiftTask, diverged, hand_frame, unstable};
use super::policy::Dense;
use super::ppo::{ObsNorm, seeded};
use crate::math::{Rng, mix_seed};
use crate::nn::Tensors;
use crate::scene::PlacedBody;
use crate::sim::{
    Action, Controller, Ended, LiftPolicy, Observation, Outcome, Plan, Protocol, Sample, World,
    judge, read_view, write_targets,
};

/// The student's observation and action layout: a policy table records it, and a table of
/// another layout is refused.
pub const STUDENT_LAYOUT: &str = "student-v1: proprioception (hand pose/velocity, q, qdot, q - q_goal, time left); depth-camera points of the objects in the hand frame (x, y, z in dm, object one-hot x 5); actions: base position (3), base hinges (3), joints (one per dof), offsets from the pre-grasp hold";

/// Values per point of the cloud.
pub const POINT_FEATURES: usize = 3 + OBJECT_SLOTS;

/// The depth camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Camera {
    /// Distance from the objects' centre (m).
    pub distance_m: f64,
    /// Direction to the camera about the vertical, from the world's x axis (degrees).
    pub azimuth_deg: f64,
    /// Its height above the table plane (degrees).
    pub elevation_deg: f64,
    /// Field of view, both ways (degrees).
    pub fov_deg: f64,
    /// Image size: this many rays each way.
    pub pixels: usize,
    /// Standard deviation of the depth noise of each point (mm).
    pub noise_mm: f64,
    /// Points the student sees.
    pub points: usize,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            distance_m: 0.6,
            azimuth_deg: 0.0,
            elevation_deg: 50.0,
            fov_deg: 36.0,
            pixels: 48,
            noise_mm: 2.0,
            points: 64,
        }
    }
}

/// The student's settings: control, action ranges, camera, network.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudentConfig {
    /// Actions per second.
    pub control_hz: f64,
    /// Base offset across (x, y) from the hold at full action (m).
    pub move_m: f64,
    /// Base offset up (z) from the hold at full action (m): the lift.
    pub lift_m: f64,
    /// Base hinge offset at full action (rad).
    pub turn_rad: f64,
    /// Joint target offset at full action (rad).
    pub q_rad: f64,
    /// What the student sees.
    pub camera: Camera,
    /// Width of the point MLP (and of the pooled feature).
    pub width: usize,
    /// Width of the two layers after the pooling.
    pub hidden: usize,
}

impl Default for StudentConfig {
    fn default() -> Self {
        StudentConfig {
            control_hz: 25.0,
            move_m: 0.03,
            lift_m: 0.25,
            turn_rad: 0.2,
            q_rad: 0.5,
            camera: Camera::default(),
            width: 64,
            hidden: 256,
        }
    }
}

impl StudentConfig {
    /// The first setting out of range, as (field, what is wrong), with field names as a
    /// stage's `student` parameter spells them.
    pub fn problem(&self) -> Option<(&'static str, String)> {
        let c = &self.camera;
        let ranges: [(&'static str, f64, f64, f64); 10] = [
            ("student.control_hz", self.control_hz, 1.0, 500.0),
            ("student.move_m", self.move_m, 0.001, 2.0),
            ("student.lift_m", self.lift_m, 0.001, 2.0),
            ("student.turn_rad", self.turn_rad, 0.001, 3.2),
            ("student.q_rad", self.q_rad, 0.001, 3.2),
            ("student.camera.distance_m", c.distance_m, 0.05, 10.0),
            ("student.camera.fov_deg", c.fov_deg, 1.0, 150.0),
            ("student.camera.elevation_deg", c.elevation_deg, -89.0, 89.0),
            ("student.camera.azimuth_deg", c.azimuth_deg, -360.0, 360.0),
            ("student.camera.noise_mm", c.noise_mm, 0.0, 100.0),
        ];
        for (field, v, lo, hi) in ranges {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Some((field, format!("must be a number in [{lo}, {hi}], got {v}")));
            }
        }
        let counts: [(&'static str, usize, usize, usize); 4] = [
            ("student.camera.pixels", c.pixels, 2, 512),
            ("student.camera.points", c.points, 1, 4096),
            ("student.width", self.width, 1, 4096),
            ("student.hidden", self.hidden, 1, 4096),
        ];
        for (field, v, lo, hi) in counts {
            if !(lo..=hi).contains(&v) {
                return Some((field, format!("must be in {lo}..={hi}, got {v}")));
            }
        }
        None
    }

    /// Action values for a hand of `dofs` degrees of freedom.
    pub fn act_len(dofs: usize) -> usize {
        6 + dofs
    }
}

/// Where the camera is and which way its rays go, for one attempt.
struct Eye {
    pos: [f64; 3],
    rays: Vec<[f64; 3]>,
}

impl Eye {
    /// The camera of `task`, aimed at its objects' centre in the pre-grasp state `data`.
    fn new(cam: &Camera, task: &LiftTask, data: &Data) -> Eye {
        let w = task.world();
        let n = w.object_body.len().max(1) as f64;
        let mut c = w
            .object_body
            .iter()
            .map(|&b| {
                let x = data.xipos()[b];
                Vector3::new(x[0], x[1], x[2])
            })
            .fold(Vector3::zeros(), |a, x| a + x)
            / n;
        c.z += 0.5 * task.protocol().lift_m;
        let (az, el) = (cam.azimuth_deg.to_radians(), cam.elevation_deg.to_radians());
        let dir = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let pos = c + cam.distance_m * dir;
        let forward = -dir;
        let right = forward.cross(&Vector3::z()).normalize();
        let up = right.cross(&forward);
        let half = (0.5 * cam.fov_deg.to_radians()).tan();
        let k = cam.pixels;
        let mut rays = Vec::with_capacity(k * k);
        for i in 0..k {
            for j in 0..k {
                let u = half * (2.0 * (j as f64 + 0.5) / k as f64 - 1.0);
                let v = half * (1.0 - 2.0 * (i as f64 + 0.5) / k as f64);
                let r = (forward + u * right + v * up).normalize();
                rays.push([r.x, r.y, r.z]);
            }
        }
        Eye {
            pos: [pos.x, pos.y, pos.z],
            rays,
        }
    }

    /// The cloud of state `data` (`cam.points` x [`POINT_FEATURES`] values) into `out`.
    fn capture(
        &self,
        cam: &Camera,
        data: &mut Data,
        world: &World,
        rng: &mut Rng,
        out: &mut Vec<f32>,
    ) {
        let (geoms, dist) = data.multi_ray(
            &self.pos,
            &self.rays,
            None,
            false,
            None,
            4.0 * cam.distance_m,
            None,
        );
        let body_of = world.model.geom_bodyid();
        let mut hits: Vec<(usize, Vector3<f64>)> = Vec::new();
        for ((g, d), r) in geoms.iter().zip(&dist).zip(&self.rays) {
            let Some(g) = *g else { continue };
            if *d < 0.0 {
                continue;
            }
            let body = body_of[g] as usize;
            if let Some(slot) = world.object_body.iter().position(|&b| b == body) {
                let x = Vector3::new(
                    self.pos[0] + d * r[0],
                    self.pos[1] + d * r[1],
                    self.pos[2] + d * r[2],
                );
                hits.push((slot, x));
            }
        }
        let (p, rot) = hand_frame(data, world);
        let rt = rot.transpose();
        let sigma = cam.noise_mm / 1000.0;
        out.clear();
        let n = hits.len();
        for k in 0..cam.points {
            if n == 0 {
                out.extend([0.0; POINT_FEATURES]);
                continue;
            }
            let (slot, x) = if n >= cam.points {
                hits[k * n / cam.points]
            } else {
                hits[k % n]
            };
            let noise = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
            let local = rt * (x + noise - p);
            out.extend(local.iter().map(|v| (10.0 * v) as f32));
            out.extend((0..OBJECT_SLOTS).map(|s| f32::from(u8::from(s == slot))));
        }
    }
}

/// Who acts in an episode.
#[derive(Clone, Copy)]
pub enum Actor<'a> {
    /// The teacher: its own label is the action.
    Teacher,
    /// A student.
    Student(&'a StudentPolicy),
}

/// One labelled state: what the student saw and what the teacher would do.
#[derive(Debug, Clone, PartialEq)]
pub struct Visit {
    /// Proprioception (raw).
    pub proprio: Vec<f32>,
    /// The cloud.
    pub cloud: Vec<f32>,
    /// The teacher's action.
    pub label: Vec<f32>,
}

/// One episode of an attempt: how it ended, and (when asked) its labelled states and
/// trajectory samples.
pub struct Episode {
    /// Success, as every rollout judges it.
    pub success: bool,
    /// The end, for [`judge`].
    pub ended: Ended,
    /// Labelled states, one per control step (when recorded).
    pub visits: Vec<Visit>,
    /// Trajectory samples, one per control step and the last state (when recorded).
    pub trajectory: Vec<Sample>,
}

/// The scripted targets at `time` (its view read from `data`).
fn scripted_at(
    task: &LiftTask,
    ctrl: &mut crate::sim::Scripted,
    data: &Data,
    time: f64,
    view: &mut View,
    action: &mut Action,
) {
    read_view(
        data,
        task.world(),
        &mut view.base,
        &mut view.q,
        &mut view.objects,
    );
    let obs = Observation {
        time,
        base: view.base,
        q: &view.q,
        objects: &view.objects,
    };
    ctrl.act(&obs, action);
}

/// The buffers a controller's view lives in.
struct View {
    base: [f64; 6],
    q: Vec<f64>,
    objects: Vec<[f64; 3]>,
}

/// Runs one episode of `task` from its pre-grasp with `actor` acting at the student's
/// control rate; `seed` draws the camera noise. `record`: keep the labelled states;
/// `trajectory`: keep a trajectory sample per control step.
pub fn episode(
    task: &LiftTask,
    cfg: &StudentConfig,
    actor: Actor<'_>,
    seed: u64,
    record: bool,
    trajectory: bool,
) -> Episode {
    let world = task.world().clone();
    let protocol = *task.protocol();
    let dofs = task.dofs();
    let mut data = task.start();
    let eye = Eye::new(&cfg.camera, task, &data);
    let mut rng = Rng::new(seed);
    let dt = world.model.opt().timestep;
    let (substeps, steps) = task.schedule(cfg.control_hz);
    let reach = (protocol.reach_s / dt).round() as usize;
    let mut ctrl = task.controller().clone();
    let mut view = View {
        base: [0.0; 6],
        q: vec![0.0; dofs],
        objects: vec![[0.0; 3]; world.object_body.len()],
    };
    let blank = || Action {
        base: [0.0; 6],
        q: vec![0.0; dofs],
    };
    // The hold: the scripted targets at the end of the reach.
    let mut hold = blank();
    scripted_at(
        task,
        &mut ctrl,
        &data,
        protocol.reach_s,
        &mut view,
        &mut hold,
    );
    let scale = |k: usize| {
        if k < 2 {
            cfg.move_m
        } else if k == 2 {
            cfg.lift_m
        } else if k < 6 {
            cfg.turn_rad
        } else {
            cfg.q_rad
        }
    };
    let n_act = StudentConfig::act_len(dofs);
    let (mut target, mut applied) = (blank(), blank());
    let mut label = vec![0.0f32; n_act];
    let mut action = vec![0.0f32; n_act];
    let (mut proprio, mut cloud) = (Vec::new(), Vec::new());
    let mut visits = Vec::new();
    let mut samples = Vec::new();
    let mut max_lifts = task.heights(&data);
    let sample = |data: &Data, view: &mut View, step: usize| {
        read_view(data, &world, &mut view.base, &mut view.q, &mut view.objects);
        Sample {
            step,
            time: step as f64 * dt,
            base: view.base,
            q: view.q.clone(),
            objects_z: view.objects.iter().map(|o| o[2]).collect(),
        }
    };
    for k in 0..steps {
        let step = reach + k * substeps;
        if trajectory {
            samples.push(sample(&data, &mut view, step));
        }
        let mut p = Vec::with_capacity(proprio_len(dofs));
        task.proprioception(&data, 1.0 - k as f64 / steps as f64, &mut p);
        proprio.clear();
        proprio.extend(
            p.iter()
                .map(|v| if v.is_finite() { *v as f32 } else { 0.0 }),
        );
        eye.capture(&cfg.camera, &mut data, &world, &mut rng, &mut cloud);
        // The teacher's label: its targets now, as offsets from the hold.
        scripted_at(
            task,
            &mut ctrl,
            &data,
            step as f64 * dt,
            &mut view,
            &mut target,
        );
        let offsets = target
            .base
            .iter()
            .zip(&hold.base)
            .chain(target.q.iter().zip(&hold.q));
        for (i, (t, h)) in offsets.enumerate() {
            label[i] = ((t - h) / scale(i)).clamp(-1.0, 1.0) as f32;
        }
        match actor {
            Actor::Teacher => action.copy_from_slice(&label),
            Actor::Student(s) => s.act(&proprio, &cloud, &mut action),
        }
        if record {
            visits.push(Visit {
                proprio: proprio.clone(),
                cloud: cloud.clone(),
                label: label.clone(),
            });
        }
        for i in 0..6 {
            applied.base[i] = hold.base[i] + scale(i) * f64::from(action[i]);
        }
        for (i, v) in applied.q.iter_mut().enumerate() {
            *v = hold.q[i] + cfg.q_rad * f64::from(action[6 + i]);
        }
        write_targets(&mut data, &applied);
        for sub in 0..substeps {
            data.step();
            if diverged(&data) {
                let at = step + sub + 1;
                return Episode {
                    success: false,
                    ended: unstable(
                        format!(
                            "the simulation diverged under the student at t = {:.3} s",
                            at as f64 * dt
                        ),
                        world.object_body.len(),
                        at,
                    ),
                    visits,
                    trajectory: samples,
                };
            }
        }
        for (m, h) in max_lifts.iter_mut().zip(task.heights(&data)) {
            *m = m.max(h);
        }
    }
    if trajectory {
        samples.push(sample(&data, &mut view, reach + steps * substeps));
    }
    let lifts = task.heights(&data);
    let success = lifts.iter().all(|&h| h > protocol.success_m);
    Episode {
        success,
        ended: Ended {
            lifts,
            max_lifts,
            failure: String::new(),
            detail: String::new(),
            finite: data.qpos().iter().all(|v| v.is_finite()),
            steps: reach + steps * substeps,
        },
        visits,
        trajectory: samples,
    }
}

/// What a student's policy table's `config` column holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudentPolicyConfig {
    /// Observation/action layout ([`STUDENT_LAYOUT`] when trained by this build).
    pub layout: String,
    /// The controller kind (`"student"`), so that a student's table is told from a PPO
    /// policy's by its first field.
    pub controller: String,
    /// The execution hand's name.
    pub hand: String,
    /// Its model hash.
    pub hand_hash: String,
    /// Its degrees of freedom.
    pub dofs: usize,
    /// Proprioception values.
    pub proprio_len: usize,
    /// Action values.
    pub act_len: usize,
    /// Control, action ranges, camera, network.
    pub student: StudentConfig,
    /// The proprioception's normaliser (fitted on the teacher's round).
    pub obs_norm: ObsNorm,
    /// DAgger rounds done after the teacher's.
    pub rounds: usize,
    /// Labelled states it was trained on.
    pub samples: usize,
}

/// A student ready to act.
#[derive(Debug, Clone)]
pub struct StudentPolicy {
    /// What its table says of it.
    pub config: StudentPolicyConfig,
    point1: Dense,
    point2: Dense,
    head1: Dense,
    head2: Dense,
    out: Dense,
}

impl StudentPolicy {
    /// The student of `tensors` (paths as [`StudentNet`] names them).
    pub fn new(config: StudentPolicyConfig, tensors: &Tensors) -> Result<StudentPolicy, String> {
        let point1 = Dense::of(tensors, "point1", POINT_FEATURES)?;
        let point2 = Dense::of(tensors, "point2", point1.outputs)?;
        let head1 = Dense::of(tensors, "head1", point2.outputs + config.proprio_len)?;
        let head2 = Dense::of(tensors, "head2", head1.outputs)?;
        let out = Dense::of(tensors, "out", head2.outputs)?;
        if out.outputs != config.act_len {
            return Err(format!(
                "tensor out.weight gives {} actions, the config says {}",
                out.outputs, config.act_len
            ));
        }
        if config.obs_norm.mean.len() != config.proprio_len {
            return Err(format!(
                "the observation normaliser has {} values, the config says {}",
                config.obs_norm.mean.len(),
                config.proprio_len
            ));
        }
        Ok(StudentPolicy {
            config,
            point1,
            point2,
            head1,
            head2,
            out,
        })
    }

    /// Its tensors: (path, shape, values), as [`StudentNet`] names them.
    pub fn tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let layers = [
            ("point1", &self.point1),
            ("point2", &self.point2),
            ("head1", &self.head1),
            ("head2", &self.head2),
            ("out", &self.out),
        ];
        layers.iter().flat_map(|(n, d)| d.tensors(n)).collect()
    }

    /// The action for raw proprioception and a cloud.
    pub fn act(&self, proprio: &[f32], cloud: &[f32], action: &mut [f32]) {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        let mut pooled = vec![f32::NEG_INFINITY; self.point2.outputs];
        for point in cloud.chunks(POINT_FEATURES) {
            self.point1.apply(point, &mut a);
            a.iter_mut().for_each(|v| *v = v.max(0.0));
            self.point2.apply(&a, &mut b);
            for (m, v) in pooled.iter_mut().zip(&b) {
                *m = m.max(v.max(0.0));
            }
        }
        pooled.extend(self.config.obs_norm.apply(proprio));
        self.head1.apply(&pooled, &mut a);
        a.iter_mut().for_each(|v| *v = v.max(0.0));
        self.head2.apply(&a, &mut b);
        b.iter_mut().for_each(|v| *v = v.max(0.0));
        self.out.apply(&b, &mut a);
        for (o, v) in action.iter_mut().zip(&a) {
            *o = v.tanh();
        }
    }
}

/// The student in burn, for training.
#[derive(Module, Debug)]
pub struct StudentNet {
    point1: Linear,
    point2: Linear,
    head1: Linear,
    head2: Linear,
    out: Linear,
}

impl StudentNet {
    /// A network for `proprio` proprioception values and `act` actions, weights from `seed`.
    pub fn new(
        proprio: usize,
        act: usize,
        cfg: &StudentConfig,
        seed: u64,
        device: &Device,
    ) -> StudentNet {
        let net = StudentNet {
            point1: LinearConfig::new(POINT_FEATURES, cfg.width).init(device),
            point2: LinearConfig::new(cfg.width, cfg.width).init(device),
            head1: LinearConfig::new(cfg.width + proprio, cfg.hidden).init(device),
            head2: LinearConfig::new(cfg.hidden, cfg.hidden).init(device),
            out: LinearConfig::new(cfg.hidden, act).init(device),
        };
        seeded(net, seed, 0.0)
    }

    /// Actions `[B, A]` of clouds `[B, P, F]` and normalised proprioception `[B, O]`.
    pub fn forward(&self, cloud: Tensor<3>, proprio: Tensor<2>) -> Tensor<2> {
        let h = relu(self.point2.forward(relu(self.point1.forward(cloud))));
        let [b, _, w] = h.dims();
        let pooled = h.max_dim(1).reshape([b, w]);
        let z = Tensor::cat(vec![pooled, proprio], 1);
        tanh(
            self.out
                .forward(relu(self.head2.forward(relu(self.head1.forward(z))))),
        )
    }
}

/// Behaviour cloning or DAgger.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The student acts after the teacher's round; the teacher labels what it visits.
    Dagger,
    /// The teacher acts in every round (behaviour cloning on its states alone).
    Bc,
}

/// How the student is distilled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerOptions {
    /// `dagger` or `bc`.
    pub mode: Mode,
    /// Rounds after the teacher's (0: behaviour cloning on the teacher's round).
    pub rounds: usize,
    /// Passes over the aggregated set after each round.
    pub epochs: usize,
    /// Minibatch size.
    pub batch: usize,
    /// AdamW learning rate.
    pub lr: f64,
    /// Seed of the weights and the minibatch order (the camera noise is drawn from each
    /// attempt's start, [`noise_seed`]).
    pub seed: u64,
}

impl Default for DaggerOptions {
    fn default() -> Self {
        DaggerOptions {
            mode: Mode::Dagger,
            rounds: 4,
            epochs: 50,
            batch: 256,
            lr: 1e-3,
            seed: 0,
        }
    }
}

impl DaggerOptions {
    /// The first setting out of range, as (field, what is wrong).
    pub fn problem(&self) -> Option<(&'static str, String)> {
        if self.rounds > 100 {
            return Some((
                "dagger.rounds",
                format!("must be at most 100, got {}", self.rounds),
            ));
        }
        if !(1..=10_000).contains(&self.epochs) {
            return Some((
                "dagger.epochs",
                format!("must be in 1..=10000, got {}", self.epochs),
            ));
        }
        if !(1..=65_536).contains(&self.batch) {
            return Some((
                "dagger.batch",
                format!("must be in 1..=65536, got {}", self.batch),
            ));
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.lr <= 1.0) {
            return Some((
                "dagger.lr",
                format!("must be a number in (0, 1], got {}", self.lr),
            ));
        }
        None
    }
}

/// One round of the distillation.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundLog {
    /// 0: the teacher's round; the last row (`actor` "evaluation") is the final student's.
    pub round: usize,
    /// `teacher`, `student` or `evaluation` (the final student, collecting nothing).
    pub actor: &'static str,
    /// Episodes run.
    pub episodes: usize,
    /// Their success.
    pub success: f64,
    /// Labelled states in the set after the round.
    pub samples: usize,
    /// Mean squared error of the last pass over the set (NaN for the evaluation).
    pub loss: f64,
    /// Seconds of the round (episodes and training).
    pub seconds: f64,
}

/// The labelled states so far.
#[derive(Default)]
struct Set {
    proprio: Vec<f32>,
    cloud: Vec<f32>,
    label: Vec<f32>,
    len: usize,
}

impl Set {
    fn push(&mut self, v: Visit) {
        self.proprio.extend(v.proprio);
        self.cloud.extend(v.cloud);
        self.label.extend(v.label);
        self.len += 1;
    }
}

/// The student's trainer.
struct Trainer {
    net: Option<StudentNet>,
    optim: ModuleOptimizer,
    device: Device,
    rng: Rng,
}

impl Trainer {
    /// `epochs` passes over `set` in minibatches; the mean loss of the last pass.
    fn train(&mut self, set: &Set, norm: &ObsNorm, epochs: usize, opts: &DaggerOptions) -> f64 {
        let o = norm.mean.len();
        let c = set.cloud.len() / set.len.max(1);
        let a = set.label.len() / set.len.max(1);
        let points = c / POINT_FEATURES;
        let proprio = norm.apply(&set.proprio);
        let mut net = self.net.take().expect("a network");
        let mut last = f64::NAN;
        for _ in 0..epochs {
            let mut order: Vec<usize> = (0..set.len).collect();
            for i in (1..order.len()).rev() {
                order.swap(i, self.rng.below(i as u64 + 1) as usize);
            }
            let (mut sum, mut n) = (0.0, 0usize);
            for chunk in order.chunks(opts.batch) {
                let m = chunk.len();
                let gather = |src: &[f32], width: usize| -> Vec<f32> {
                    chunk
                        .iter()
                        .flat_map(|&i| src[i * width..(i + 1) * width].iter().copied())
                        .collect()
                };
                let cloud = Tensor::<3>::from_data(
                    TensorData::new(gather(&set.cloud, c), [m, points, POINT_FEATURES]),
                    &self.device,
                );
                let x = Tensor::<2>::from_data(
                    TensorData::new(gather(&proprio, o), [m, o]),
                    &self.device,
                );
                let y = Tensor::<2>::from_data(
                    TensorData::new(gather(&set.label, a), [m, a]),
                    &self.device,
                );
                let loss = (net.forward(cloud, x) - y).powi_scalar(2).mean();
                let v = loss.clone().into_data().try_into_vec::<f32>().expect("f32")[0];
                sum += f64::from(v) * m as f64;
                n += m;
                let grads = GradientsParams::from_grads(loss.backward(), &net);
                net = self.optim.step(opts.lr, net, grads);
            }
            last = sum / n.max(1) as f64;
        }
        self.net = Some(net);
        last
    }

    fn tensors(&self) -> Tensors {
        crate::nn::parameters(self.net.as_ref().expect("a network"))
            .into_iter()
            .map(|(name, shape, values)| (name, (shape, values)))
            .collect()
    }
}

/// Why a distillation stopped early.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cancelled;

/// Distils a student from the scripted teacher on `tasks` (every round runs each task once),
/// each with the seed of its camera noise ([`noise_seed`] of its plan): the teacher's round,
/// `opts.rounds` more (their noise drawn from the task's seed and the round), then an
/// evaluation of the final student with the task's own seed, so that the rollout stage's
/// attempts from the same starts reproduce the evaluation exactly. `config`
/// gives the table's configuration (its normaliser, rounds and samples are filled in here);
/// `report` hears each round; `cancelled` is asked between rounds.
pub fn distill(
    tasks: &[(LiftTask, u64)],
    mut config: StudentPolicyConfig,
    opts: &DaggerOptions,
    mut report: impl FnMut(&RoundLog),
    cancelled: impl Fn() -> bool,
) -> Result<(StudentPolicy, Vec<RoundLog>), Cancelled> {
    let cfg = config.student;
    let device = Device::flex().autodiff();
    let net = StudentNet::new(
        config.proprio_len,
        config.act_len,
        &cfg,
        mix_seed(opts.seed, 0x0073_7475),
        &device,
    );
    let mut trainer = Trainer {
        net: Some(net),
        optim: AdamWConfig::new().with_weight_decay(0.0).init(),
        device,
        rng: Rng::new(mix_seed(opts.seed, 0x0062_6174_6368)),
    };
    let mut set = Set::default();
    let mut student: Option<StudentPolicy> = None;
    let mut log = Vec::new();
    let run = |round: usize, actor: Actor<'_>, record: bool| -> Vec<Episode> {
        tasks
            .par_iter()
            .with_max_len(1)
            .map(|(t, seed)| {
                let seed = if round > opts.rounds {
                    *seed
                } else {
                    mix_seed(*seed, round as u64 + 1)
                };
                episode(t, &cfg, actor, seed, record, false)
            })
            .collect()
    };
    let rate =
        |eps: &[Episode]| eps.iter().filter(|e| e.success).count() as f64 / eps.len().max(1) as f64;
    for round in 0..=opts.rounds + 1 {
        if cancelled() {
            return Err(Cancelled);
        }
        let clock = Instant::now();
        let evaluation = round > opts.rounds;
        let actor = match (&student, opts.mode) {
            (Some(s), _) if evaluation => Actor::Student(s),
            (Some(s), Mode::Dagger) => Actor::Student(s),
            _ => Actor::Teacher,
        };
        let episodes = run(round, actor, !evaluation);
        let success = rate(&episodes);
        let name = match actor {
            Actor::Teacher => "teacher",
            Actor::Student(_) if evaluation => "evaluation",
            Actor::Student(_) => "student",
        };
        let mut loss = f64::NAN;
        if !evaluation {
            for e in episodes {
                for v in e.visits {
                    set.push(v);
                }
            }
            if round == 0 {
                config.obs_norm = ObsNorm::new(config.proprio_len);
                config.obs_norm.update(&set.proprio);
            }
            loss = trainer.train(&set, &config.obs_norm, opts.epochs, opts);
            config.rounds = round;
            config.samples = set.len;
            let s = StudentPolicy::new(config.clone(), &trainer.tensors())
                .expect("the trainer's own tensors fit its configuration");
            student = Some(s);
        }
        let row = RoundLog {
            round,
            actor: name,
            episodes: tasks.len(),
            success,
            samples: set.len,
            loss,
            seconds: clock.elapsed().as_secs_f64(),
        };
        report(&row);
        log.push(row);
    }
    Ok((student.expect("at least the teacher's round"), log))
}

/// The seed of the camera noise of one attempt, from where the attempt starts (the rollout
/// stage draws every attempt's perturbation from its own seed), so that the same attempt
/// sees the same noise in the distillation's evaluation and in the rollout stage.
pub fn noise_seed(plan: &Plan) -> u64 {
    plan.start
        .base
        .iter()
        .chain(&plan.start.base_rot)
        .fold(0x0063_616d, |h, v| mix_seed(h, v.to_bits()))
}

/// A student as the rollout stage runs it (`controller = "student"`).
pub struct StudentLift(pub StudentPolicy);

impl LiftPolicy for StudentLift {
    fn attempt(
        &self,
        world: &Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        bodies: &[PlacedBody],
        _: u64,
    ) -> Outcome {
        let task = match LiftTask::new(world.clone(), plan, protocol, bodies) {
            Ok(t) => t,
            Err(e) => {
                return judge(
                    unstable(e, world.object_body.len(), 0),
                    Vec::new(),
                    protocol,
                );
            }
        };
        let cfg = &self.0.config.student;
        let e = episode(
            &task,
            cfg,
            Actor::Student(&self.0),
            noise_seed(plan),
            false,
            protocol.record_every > 0,
        );
        judge(e.ended, e.trajectory, protocol)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(proprio: usize, act: usize, width: usize) -> StudentPolicyConfig {
        StudentPolicyConfig {
            layout: STUDENT_LAYOUT.into(),
            controller: "student".into(),
            hand: "toy".into(),
            hand_hash: String::new(),
            dofs: act - 6,
            proprio_len: proprio,
            act_len: act,
            student: StudentConfig {
                width,
                hidden: 16,
                ..StudentConfig::default()
            },
            obs_norm: ObsNorm::new(proprio),
            rounds: 0,
            samples: 0,
        }
    }

    /// `n` samples of random clouds, proprioception and labels in [-0.8, 0.8].
    fn toy_set(n: usize, points: usize, proprio: usize, act: usize, rng: &mut Rng) -> Set {
        let mut set = Set::default();
        for _ in 0..n {
            set.push(Visit {
                proprio: (0..proprio).map(|_| rng.normal() as f32).collect(),
                cloud: (0..points * POINT_FEATURES)
                    .map(|_| rng.normal() as f32)
                    .collect(),
                label: (0..act).map(|_| rng.range(-0.8, 0.8) as f32).collect(),
            });
        }
        set
    }

    #[test]
    fn the_plain_student_acts_as_the_burn_network_and_a_tiny_set_is_reproduced() {
        let (proprio, act, points) = (5, 8, 6);
        let mut rng = Rng::new(7);
        let set = toy_set(4, points, proprio, act, &mut rng);
        let mut cfg = config(proprio, act, 12);
        cfg.obs_norm.update(&set.proprio);
        let device = Device::flex().autodiff();
        let opts = DaggerOptions {
            batch: 4,
            lr: 1e-2,
            ..DaggerOptions::default()
        };
        let mut trainer = Trainer {
            net: Some(StudentNet::new(proprio, act, &cfg.student, 3, &device)),
            optim: AdamWConfig::new().with_weight_decay(0.0).init(),
            device: device.clone(),
            rng: Rng::new(1),
        };
        let first = trainer.train(&set, &cfg.obs_norm, 1, &opts);
        let last = trainer.train(&set, &cfg.obs_norm, 400, &opts);
        assert!(first > 0.05, "{first}");
        assert!(last < 1e-3, "the loss falls from {first} to {last}");
        // The plain-Rust student, from the trainer's tensors, gives the network's actions.
        let student = StudentPolicy::new(cfg.clone(), &trainer.tensors()).unwrap();
        let net = trainer.net.as_ref().unwrap();
        let x = cfg.obs_norm.apply(&set.proprio);
        let out = net.forward(
            Tensor::<3>::from_data(
                TensorData::new(set.cloud.clone(), [4, points, POINT_FEATURES]),
                &device,
            ),
            Tensor::<2>::from_data(TensorData::new(x, [4, proprio]), &device),
        );
        let burn = out.into_data().try_into_vec::<f32>().unwrap();
        let mut a = vec![0.0; act];
        for i in 0..4 {
            student.act(
                &set.proprio[i * proprio..(i + 1) * proprio],
                &set.cloud[i * points * POINT_FEATURES..(i + 1) * points * POINT_FEATURES],
                &mut a,
            );
            for (k, v) in a.iter().enumerate() {
                assert!((v - burn[i * act + k]).abs() < 1e-5, "{i} {k}: {v} vs burn");
                let label = set.label[i * act + k];
                assert!((v - label).abs() < 0.1, "{i} {k}: {v} vs label {label}");
            }
        }
        // Its tensors round-trip, and a table of another shape is refused by name.
        let again = StudentPolicy::new(
            cfg.clone(),
            &student
                .tensors()
                .into_iter()
                .map(|(n, s, v)| (n, (s, v)))
                .collect(),
        )
        .unwrap();
        again.act(
            &set.proprio[..proprio],
            &set.cloud[..points * POINT_FEATURES],
            &mut a,
        );
        let mut b = vec![0.0; act];
        student.act(
            &set.proprio[..proprio],
            &set.cloud[..points * POINT_FEATURES],
            &mut b,
        );
        assert_eq!(a, b);
        let mut wrong = cfg;
        wrong.act_len = act + 1;
        let e = StudentPolicy::new(wrong, &trainer.tensors()).unwrap_err();
        assert!(e.contains("out.weight"), "{e}");
    }

    #[test]
    fn out_of_range_settings_are_named() {
        assert_eq!(StudentConfig::default().problem(), None);
        assert_eq!(DaggerOptions::default().problem(), None);
        let mut c = StudentConfig::default();
        c.camera.fov_deg = f64::NAN;
        assert_eq!(c.problem().unwrap().0, "student.camera.fov_deg");
        let mut c = StudentConfig::default();
        c.camera.pixels = 1;
        assert_eq!(c.problem().unwrap().0, "student.camera.pixels");
        let d = DaggerOptions {
            lr: 0.0,
            ..DaggerOptions::default()
        };
        assert_eq!(d.problem().unwrap().0, "dagger.lr");
    }
}
