//! A one-step lifting decision (issue 37): the scripted controller reaches, squeezes and
//! starts the lift; `probe_s` seconds into the lift, when the objects' response to it can be
//! seen, a learned model picks one *arm*, an extra squeeze for each object, and the rest of
//! the rollout is the scripted lift with that squeeze added (ramped in over `ramp_s`).
//!
//! An arm scales the plan's squeeze by one of `scales` and gives each of the first two
//! objects one of `levels` (rad): the fingers move that much further along the plan's
//! squeeze of the links touching that object alone ([`crate::sim::Plan::object_squeeze`],
//! largest joint 1 rad). Arm 0 (scale 1, every level 0) is the scripted controller, bit
//! for bit. A decision can also be taken during the squeeze (`probe_s` < 0), where the
//! contacts have formed but the squeeze is not yet done.
//!
//! Learning is supervised with full feedback: for every training attempt the simulation
//! runs once to the decision, and from a copy of that state every arm runs on to the end,
//! so each attempt says which arms lift (the hindsight labels). One logistic model per arm
//! predicts its success from the [`FEATURES`] seen at the decision; the policy takes the
//! arm of highest predicted success (ties: the lower arm).

use std::sync::Arc;

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::scene::PlacedBody;
use crate::sim::{
    Action, Controller, LiftPolicy, Observation, Outcome, Plan, Protocol, Run, Scripted, World,
};

/// Object slots an arm and the features cover (the first objects of a placement).
pub const DECISION_SLOTS: usize = 2;
/// Values per object slot in the features.
pub const SLOT_FEATURES: usize = 10;
/// Length of a feature vector.
pub const FEATURES: usize = DECISION_SLOTS * SLOT_FEATURES;
/// What the features hold, recorded with a model (a model of another layout is refused).
pub const DECISION_LAYOUT: &str = "decide-v2: per object slot (2): present, lag (cm), lag rate (cm/s), displacement in the hand (cm), tilt (rad), finger press (rad), rise (cm), hand contacts, normal force from the hand and from the table (object weights)";

/// When the decision is taken and what it can choose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecideConfig {
    /// Seconds into the lift at which the decision is taken (0: as the lift starts;
    /// negative: during the squeeze, down to minus `protocol.squeeze_s`).
    pub probe_s: f64,
    /// The chosen squeeze ramps in over this long (s).
    pub ramp_s: f64,
    /// Factors of the plan's squeeze (how far its targets move past the pre-grasp) an arm
    /// can choose, the first 1: from the decision on, the squeeze still to come and the
    /// part already done are scaled by it (ramped in over `ramp_s`).
    pub scales: Vec<f64>,
    /// Extra squeeze levels per object (rad), ascending, the first 0.
    pub levels: Vec<f64>,
    /// The lag rate is measured over this window before the decision (s).
    pub rate_s: f64,
}

impl Default for DecideConfig {
    fn default() -> Self {
        DecideConfig {
            probe_s: -0.25,
            ramp_s: 0.1,
            scales: vec![1.0, 0.5, 1.3333, 1.6667, 2.0, 2.6667],
            levels: vec![0.0],
            rate_s: 0.05,
        }
    }
}

impl DecideConfig {
    /// The arms: a squeeze scale and one extra squeeze per object slot, every combination,
    /// the scale varying slowest, then the first slot's level (arm 0: the scripted
    /// controller).
    pub fn arms(&self) -> Vec<Arm> {
        let l = &self.levels;
        let mut arms = Vec::with_capacity(self.scales.len() * l.len() * l.len());
        for s in &self.scales {
            for a in l {
                for b in l {
                    arms.push(Arm {
                        scale: *s,
                        extra: [*a, *b],
                    });
                }
            }
        }
        arms
    }

    /// What is wrong with these settings, if anything (field name, message).
    pub fn problem(&self, protocol: &Protocol) -> Option<(&'static str, String)> {
        let finite = |v: f64| v.is_finite() && v >= 0.0;
        if !(self.probe_s.is_finite()
            && self.probe_s >= -protocol.squeeze_s
            && self.probe_s < protocol.lift_s)
        {
            return Some((
                "decide.probe_s",
                format!(
                    "must be at least -protocol.squeeze_s ({} s) and less than protocol.lift_s ({} s), got {}",
                    -protocol.squeeze_s, protocol.lift_s, self.probe_s
                ),
            ));
        }
        let sc = &self.scales;
        if sc.is_empty()
            || sc.len() > 8
            || sc[0] != 1.0
            || sc.iter().any(|v| !v.is_finite() || *v < 0.0 || *v > 10.0)
        {
            return Some((
                "decide.scales",
                format!(
                    "needs 1 to 8 factors in [0, 10], the first 1 (arm 0 is the scripted controller), got {sc:?}"
                ),
            ));
        }
        if !finite(self.ramp_s) || self.ramp_s > 10.0 {
            return Some((
                "decide.ramp_s",
                format!("must be in [0, 10] s, got {}", self.ramp_s),
            ));
        }
        if !finite(self.rate_s)
            || self.rate_s <= 0.0
            || self.rate_s > protocol.reach_s + protocol.squeeze_s + self.probe_s
        {
            return Some((
                "decide.rate_s",
                format!(
                    "must be above 0 and at most the time to the decision ({} s), got {}",
                    protocol.reach_s + protocol.squeeze_s + self.probe_s,
                    self.rate_s
                ),
            ));
        }
        let l = &self.levels;
        if l.is_empty() || l.len() > 8 {
            return Some((
                "decide.levels",
                format!("needs 1 to 8 levels, got {}", l.len()),
            ));
        }
        if l[0] != 0.0 {
            return Some((
                "decide.levels",
                format!(
                    "the first level must be 0 (arm 0 is the scripted controller), got {}",
                    l[0]
                ),
            ));
        }
        if l.iter().any(|v| !v.is_finite() || *v < 0.0 || *v > 1.0)
            || l.windows(2).any(|w| w[1] <= w[0])
        {
            return Some((
                "decide.levels",
                format!("must be ascending, each in [0, 1] rad, got {l:?}"),
            ));
        }
        None
    }
}

/// What an arm does from the decision on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arm {
    /// Factor of the plan's squeeze.
    pub scale: f64,
    /// Extra squeeze per object slot (rad at the largest joint).
    pub extra: [f64; DECISION_SLOTS],
}

impl Arm {
    /// The scripted controller's arm.
    pub const NONE: Arm = Arm {
        scale: 1.0,
        extra: [0.0; DECISION_SLOTS],
    };
}

/// The scripted controller with an arm's squeeze from `from` seconds on.
#[derive(Debug, Clone)]
pub struct Squeezing {
    /// The scripted baseline it adds to.
    pub scripted: Scripted,
    /// Per object, the plan's squeeze direction of the links touching it alone.
    pub directions: Vec<Vec<f64>>,
    /// The arm in force from `from` on.
    pub arm: Arm,
    /// When the extra squeeze starts (s).
    pub from: f64,
    /// Ramp time (s).
    pub ramp_s: f64,
}

impl Controller for Squeezing {
    fn name(&self) -> &str {
        "decision"
    }

    fn act(&mut self, obs: &Observation<'_>, action: &mut Action) {
        self.scripted.act(obs, action);
        if obs.time < self.from {
            return;
        }
        let f = if self.ramp_s > 0.0 {
            ((obs.time - self.from) / self.ramp_s).clamp(0.0, 1.0)
        } else {
            1.0
        };
        if self.arm.scale != 1.0 {
            // The squeeze done so far (the scripted targets past the last waypoint), scaled.
            let p = &self.scripted.protocol;
            let done = ((obs.time - p.reach_s) / p.squeeze_s).clamp(0.0, 1.0);
            let k = f * done * (self.arm.scale - 1.0);
            if let Some(last) = self.scripted.waypoints.last() {
                for ((v, s), l) in action.q.iter_mut().zip(&self.scripted.squeeze).zip(&last.1) {
                    *v += k * (s - l);
                }
            }
        }
        for (e, dir) in self.arm.extra.iter().zip(&self.directions) {
            if *e == 0.0 {
                continue;
            }
            for (v, d) in action.q.iter_mut().zip(dir) {
                *v += f * e * d;
            }
        }
    }
}

/// The hand frame (base body position and rotation) of a state.
fn hand_frame(run: &Run<'_>, world: &World) -> (Vector3<f64>, Matrix3<f64>) {
    let p = run.data.xpos()[world.base_body];
    let m = run.data.xmat()[world.base_body];
    (
        Vector3::new(p[0], p[1], p[2]),
        Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]),
    )
}

/// What the features compare with: the reference state (the lift's start, or the start of the rate window when that comes first).
struct Reference {
    hand_z: f64,
    objects_z: Vec<f64>,
    in_hand: Vec<Vector3<f64>>,
    rotations: Vec<UnitQuaternion<f64>>,
}

fn object_z(run: &Run<'_>, world: &World) -> Vec<f64> {
    world
        .object_body
        .iter()
        .map(|&b| run.data.xipos()[b][2])
        .collect()
}

fn in_hand(run: &Run<'_>, world: &World) -> Vec<Vector3<f64>> {
    let (p, r) = hand_frame(run, world);
    world
        .object_body
        .iter()
        .map(|&b| {
            let x = run.data.xipos()[b];
            r.transpose() * (Vector3::new(x[0], x[1], x[2]) - p)
        })
        .collect()
}

fn rotations(run: &Run<'_>, world: &World) -> Vec<UnitQuaternion<f64>> {
    world
        .object_qpos
        .iter()
        .map(|&a| {
            let q = &run.data.qpos()[a + 3..a + 7];
            UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
        })
        .collect()
}

/// Each object's lag behind the hand since the lift started (m).
fn lags(run: &Run<'_>, world: &World, at: &Reference) -> Vec<f64> {
    let hand = hand_frame(run, world).0.z - at.hand_z;
    object_z(run, world)
        .iter()
        .zip(&at.objects_z)
        .map(|(z, z0)| hand - (z - z0))
        .collect()
}

/// Per object: its contacts with the hand, and the normal force on it from the hand and
/// from the table (the world body), each in units of
/// the object's weight. The forces are the constraint solver's of the last step.
fn contact_forces(run: &Run<'_>, world: &World) -> Vec<(f64, f64, f64)> {
    let m = &world.model;
    let body = m.geom_bodyid();
    let mass = m.body_mass();
    let g = m.opt().gravity[2].abs().max(1e-9);
    let mut out = vec![(0.0, 0.0, 0.0); world.object_body.len()];
    let object = |b: usize| world.object_body.iter().position(|&o| o == b);
    for (i, c) in run.data.contact().iter().enumerate() {
        let (b1, b2) = (
            body[c.geom[0] as usize] as usize,
            body[c.geom[1] as usize] as usize,
        );
        let f = run.data.contact_force(i)[0].abs();
        for (a, b) in [(b1, b2), (b2, b1)] {
            let Some(j) = object(a) else { continue };
            if object(b).is_some() {
                continue;
            }
            let w = (mass[a] * g).max(1e-9);
            // The table is the world's; every other body that is not an object, the hand's.
            if b == 0 {
                out[j].2 += f / w;
            } else {
                out[j].0 += 1.0;
                out[j].1 += f / w;
            }
        }
    }
    out
}

/// The step at which the decision of `cfg` is taken.
pub fn decision_step(world: &World, protocol: &Protocol, cfg: &DecideConfig) -> usize {
    let dt = world.model.opt().timestep;
    ((protocol.reach_s + protocol.squeeze_s + cfg.probe_s) / dt).round() as usize
}

/// Runs `run` on with `controller` to the decision of `cfg` and returns the features there,
/// or `None` when the rollout ended first (it diverged). `directions`: the plan's squeeze
/// per object. Lags, displacements and tilts are counted from the reference state: the
/// lift's start, or the start of the rate window when that comes first.
pub fn run_to_decision(
    run: &mut Run<'_>,
    world: &World,
    controller: &mut dyn Controller,
    directions: &[Vec<f64>],
    protocol: &Protocol,
    cfg: &DecideConfig,
) -> Option<[f64; FEATURES]> {
    let dt = world.model.opt().timestep;
    let lift_step = ((protocol.reach_s + protocol.squeeze_s) / dt).round() as usize;
    let decide_step = decision_step(world, protocol, cfg);
    let window = ((cfg.rate_s / dt).round() as usize).max(1);
    let rate_step = decide_step.saturating_sub(window);
    let reference_step = lift_step.min(rate_step);
    run.advance(world, controller, reference_step);
    if run.ended() {
        return None;
    }
    let reference = Reference {
        hand_z: hand_frame(run, world).0.z,
        objects_z: object_z(run, world),
        in_hand: in_hand(run, world),
        rotations: rotations(run, world),
    };
    run.advance(world, controller, rate_step);
    let before = lags(run, world, &reference);
    run.advance(world, controller, decide_step);
    if run.ended() || run.step != decide_step {
        return None;
    }
    let now = lags(run, world, &reference);
    let elapsed = (decide_step - rate_step) as f64 * dt;
    let moved = in_hand(run, world);
    let turned = rotations(run, world);
    let z = object_z(run, world);
    let forces = contact_forces(run, world);
    let q = run.data.qpos();
    let ctrl = run.data.ctrl();
    let mut x = [0.0; FEATURES];
    for j in 0..DECISION_SLOTS.min(world.object_body.len()) {
        let dir = &directions[j];
        let norm: f64 = dir.iter().map(|d| d.abs()).sum();
        let press = if norm > 0.0 {
            dir.iter()
                .zip(&world.dof_qpos)
                .enumerate()
                .map(|(k, (d, &a))| d * (ctrl[6 + k] - q[a]))
                .sum::<f64>()
                / norm
        } else {
            0.0
        };
        let o = j * SLOT_FEATURES;
        x[o] = 1.0;
        x[o + 1] = 100.0 * now[j];
        x[o + 2] = 100.0 * (now[j] - before[j]) / elapsed;
        x[o + 3] = 100.0 * (moved[j] - reference.in_hand[j]).norm();
        x[o + 4] = reference.rotations[j].angle_to(&turned[j]);
        x[o + 5] = press;
        x[o + 6] = 100.0 * (z[j] - run.start_z()[j]);
        let (n, hand, table) = forces[j];
        x[o + 7] = n;
        x[o + 8] = hand;
        x[o + 9] = table;
    }
    Some(x)
}

/// One training attempt: the features at the decision and, per arm, whether it lifted.
#[derive(Debug, Clone, PartialEq)]
pub struct Branches {
    /// The features at the decision (`None`: the rollout ended before it).
    pub features: Option<[f64; FEATURES]>,
    /// Per arm, the rollout's outcome from there (every arm the same when it ended first).
    pub outcomes: Vec<Outcome>,
}

/// The squeeze controller of `plan` for `cfg`, with no extra squeeze yet.
fn squeezing(plan: &Plan, protocol: &Protocol, cfg: &DecideConfig) -> Squeezing {
    Squeezing {
        scripted: plan.controller.clone(),
        directions: plan.object_squeeze.clone(),
        arm: Arm::NONE,
        from: protocol.reach_s + protocol.squeeze_s + cfg.probe_s,
        ramp_s: cfg.ramp_s,
    }
}

/// Runs one attempt of `plan` to the decision, then every arm on from a copy of that state.
pub fn branch(world: &World, plan: &Plan, protocol: &Protocol, cfg: &DecideConfig) -> Branches {
    let arms = cfg.arms();
    let mut ctrl = squeezing(plan, protocol, cfg);
    let mut run = Run::new(world, &plan.start, protocol);
    let features = run_to_decision(
        &mut run,
        world,
        &mut ctrl,
        &plan.object_squeeze,
        protocol,
        cfg,
    );
    if features.is_none() {
        let steps = run.steps;
        run.advance(world, &mut ctrl, steps);
        let o = run.finish(world, protocol);
        return Branches {
            features,
            outcomes: vec![o; arms.len()],
        };
    }
    let outcomes = arms
        .iter()
        .map(|arm| {
            let mut r = run.clone();
            let mut c = ctrl.clone();
            c.arm = *arm;
            let steps = r.steps;
            r.advance(world, &mut c, steps);
            r.finish(world, protocol)
        })
        .collect();
    Branches { features, outcomes }
}

/// What a decision model records besides its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DecisionConfig {
    /// The feature layout ([`DECISION_LAYOUT`] when trained by this build).
    pub layout: String,
    /// The execution hand's name.
    pub hand: String,
    /// Its model hash.
    pub hand_hash: String,
    /// Its degrees of freedom.
    pub dofs: usize,
    /// When it decides and among which arms.
    pub decide: DecideConfig,
    /// Training attempts it learnt from.
    pub attempts: usize,
    /// Fitting iterations.
    pub iterations: usize,
    /// Per-grasp arms (`fit.per_grasp`), sorted by grasp id: each grasp the fit saw
    /// branched, with the arm that lifted most of its attempts. A listed grasp takes its arm
    /// whatever the features show; any other grasp the feature model's. Empty: the feature
    /// model for every grasp.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub grasp_arms: Vec<(u64, usize)>,
}

/// A trained decision: a feature standardisation and one logistic model per arm, its
/// values held at f32 precision (as the table stores them) so that the model read back
/// decides exactly as the one trained.
#[derive(Debug, Clone, PartialEq)]
pub struct DecisionModel {
    /// Settings and provenance.
    pub config: DecisionConfig,
    /// Feature means.
    pub mean: Vec<f64>,
    /// Feature standard deviations (1 where a feature does not vary).
    pub std: Vec<f64>,
    /// Per arm, a bias then one weight per feature (on standardised features).
    pub weights: Vec<Vec<f64>>,
}

fn f32_round(v: f64) -> f64 {
    v as f32 as f64
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

impl DecisionModel {
    /// The predicted log-odds of success of each arm.
    pub fn scores(&self, x: &[f64; FEATURES]) -> Vec<f64> {
        let z: Vec<f64> = (0..FEATURES)
            .map(|k| (x[k] - self.mean[k]) / self.std[k])
            .collect();
        self.weights
            .iter()
            .map(|w| w[0] + z.iter().zip(&w[1..]).map(|(a, b)| a * b).sum::<f64>())
            .collect()
    }

    /// The arm for an attempt of grasp `grasp`: its own arm when the model lists it
    /// (`fit.per_grasp`), else the feature model's choice for `x`.
    pub fn choose_for(&self, grasp: u64, x: &[f64; FEATURES]) -> usize {
        match self.grasp_arm(grasp) {
            Some(a) => a,
            None => self.choose(x),
        }
    }

    /// The arm the model lists for grasp `grasp`, if it lists one.
    pub fn grasp_arm(&self, grasp: u64) -> Option<usize> {
        let g = &self.config.grasp_arms;
        g.binary_search_by_key(&grasp, |(id, _)| *id)
            .ok()
            .map(|i| g[i].1)
    }

    /// The arm of highest predicted success (the lowest of equals).
    pub fn choose(&self, x: &[f64; FEATURES]) -> usize {
        first_max(&self.scores(x))
    }

    /// The model as named tensors (the `policy` table's rows).
    pub fn tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let f = |v: &[f64]| v.iter().map(|x| *x as f32).collect::<Vec<f32>>();
        let arms = self.weights.len();
        vec![
            ("decision.mean".into(), vec![FEATURES], f(&self.mean)),
            ("decision.std".into(), vec![FEATURES], f(&self.std)),
            (
                "decision.weights".into(),
                vec![arms, FEATURES + 1],
                self.weights.iter().flat_map(|w| f(w)).collect(),
            ),
        ]
    }

    /// The model from its configuration and tensors; says what does not fit.
    pub fn from_tensors(config: DecisionConfig, t: &crate::nn::Tensors) -> Result<Self, String> {
        let get = |name: &str, shape: &[usize]| -> Result<Vec<f64>, String> {
            let (s, v) = t
                .get(name)
                .ok_or_else(|| format!("tensor {name} is missing"))?;
            if s.as_slice() != shape {
                return Err(format!("tensor {name} has shape {s:?}, expected {shape:?}"));
            }
            Ok(v.iter().map(|x| *x as f64).collect())
        };
        let arms = config.decide.arms().len();
        let g = &config.grasp_arms;
        if let Some(w) = g.windows(2).find(|w| w[1].0 <= w[0].0) {
            return Err(format!(
                "its grasp_arms must be sorted by grasp id, each once: {:?} comes after {:?}",
                w[1], w[0]
            ));
        }
        if let Some(e) = g.iter().find(|(_, a)| *a >= arms) {
            return Err(format!(
                "its grasp_arms entry {e:?} names an arm its {arms} arms do not have"
            ));
        }
        let mean = get("decision.mean", &[FEATURES])?;
        let std = get("decision.std", &[FEATURES])?;
        if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) || mean.iter().any(|m| !m.is_finite()) {
            return Err(
                "tensor decision.std or decision.mean holds a non-finite or non-positive value"
                    .into(),
            );
        }
        let w = get("decision.weights", &[arms, FEATURES + 1])?;
        if w.iter().any(|v| !v.is_finite()) {
            return Err("tensor decision.weights holds a non-finite value".into());
        }
        Ok(DecisionModel {
            config,
            mean,
            std,
            weights: w.chunks(FEATURES + 1).map(|c| c.to_vec()).collect(),
        })
    }
}

/// How the per-arm models are fitted: full-batch gradient descent on the mean logistic
/// loss plus `l2` times the squared weights (not the bias).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FitOptions {
    /// Gradient steps.
    pub iterations: usize,
    /// Step size.
    pub lr: f64,
    /// Weight decay.
    pub l2: f64,
    /// Record the loss every this many steps.
    pub log_every: usize,
    /// Also give every branched grasp the arm that lifted most of its attempts (ties: the
    /// lower arm), which it then takes whatever the features show ([`grasp_arms`]): a
    /// teacher that rehearses the very grasps it will lift, on attempts of its own stream.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub per_grasp: bool,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            iterations: 2000,
            lr: 0.5,
            l2: 0.05,
            log_every: 100,
            per_grasp: false,
        }
    }
}

/// One fitting record: the mean logistic loss over arms and attempts, and the fraction of
/// the attempts that the arm the model would pick lifts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitRow {
    /// Gradient steps done.
    pub iteration: usize,
    /// Mean logistic loss (nats).
    pub loss: f64,
    /// Success of the chosen arms on the training attempts.
    pub picked: f64,
}

/// Fits one logistic model per arm to `labels` (per attempt, per arm: lifted) from
/// `features`; the result is rounded to f32 like the stored model. `config` is recorded.
pub fn fit(
    config: DecisionConfig,
    features: &[[f64; FEATURES]],
    labels: &[Vec<bool>],
    opts: &FitOptions,
) -> (DecisionModel, Vec<FitRow>) {
    let n = features.len().max(1) as f64;
    let arms = config.decide.arms().len();
    let mut mean = vec![0.0; FEATURES];
    let mut std = vec![0.0; FEATURES];
    for x in features {
        for k in 0..FEATURES {
            mean[k] += x[k] / n;
        }
    }
    for x in features {
        for k in 0..FEATURES {
            std[k] += (x[k] - mean[k]).powi(2) / n;
        }
    }
    let mean: Vec<f64> = mean.into_iter().map(f32_round).collect();
    let std: Vec<f64> = std
        .into_iter()
        .map(|v| {
            if v.sqrt() > 1e-6 {
                f32_round(v.sqrt())
            } else {
                1.0
            }
        })
        .collect();
    let z: Vec<Vec<f64>> = features
        .iter()
        .map(|x| (0..FEATURES).map(|k| (x[k] - mean[k]) / std[k]).collect())
        .collect();
    let mut model = DecisionModel {
        config,
        mean,
        std,
        weights: vec![vec![0.0; FEATURES + 1]; arms],
    };
    let mut log = Vec::new();
    let record = |model: &DecisionModel, iteration: usize, log: &mut Vec<FitRow>| {
        let mut loss = 0.0;
        let mut picked = 0.0;
        for (x, y) in features.iter().zip(labels) {
            let s = model.scores(x);
            for (v, l) in s.iter().zip(y) {
                // log(1 + e^-v) for a success, log(1 + e^v) for a failure, stably.
                let m = if *l { -v } else { *v };
                loss += m.max(0.0) + (-m.abs()).exp().ln_1p();
            }
            if y[model.choose(x)] {
                picked += 1.0;
            }
        }
        log.push(FitRow {
            iteration,
            loss: loss / (n * arms as f64),
            picked: picked / n,
        });
    };
    record(&model, 0, &mut log);
    let mut g = [0.0; FEATURES + 1];
    for it in 1..=opts.iterations {
        for a in 0..arms {
            g.iter_mut().for_each(|v| *v = 0.0);
            let w = &model.weights[a];
            for (zi, y) in z.iter().zip(labels) {
                let v = w[0] + zi.iter().zip(&w[1..]).map(|(p, q)| p * q).sum::<f64>();
                let r = sigmoid(v) - if y[a] { 1.0 } else { 0.0 };
                g[0] += r / n;
                for k in 0..FEATURES {
                    g[k + 1] += r * zi[k] / n;
                }
            }
            let w = &mut model.weights[a];
            for k in 0..=FEATURES {
                let decay = if k == 0 { 0.0 } else { 2.0 * opts.l2 * w[k] };
                w[k] -= opts.lr * (g[k] + decay);
            }
        }
        if it == opts.iterations || (opts.log_every > 0 && it % opts.log_every == 0) {
            let rounded = DecisionModel {
                weights: model
                    .weights
                    .iter()
                    .map(|w| w.iter().map(|v| f32_round(*v)).collect())
                    .collect(),
                ..model.clone()
            };
            record(&rounded, it, &mut log);
        }
    }
    for w in model.weights.iter_mut() {
        w.iter_mut().for_each(|v| *v = f32_round(*v));
    }
    (model, log)
}

/// Per grasp of `grasps` (one id per attempt, beside its `labels`), the arm that lifted
/// most of its attempts, the lowest of equals (arm 0, the scripted controller, where none
/// lifts more); sorted by grasp id.
pub fn grasp_arms(grasps: &[u64], labels: &[Vec<bool>]) -> Vec<(u64, usize)> {
    let mut counts: std::collections::BTreeMap<u64, Vec<usize>> = Default::default();
    for (g, y) in grasps.iter().zip(labels) {
        let c = counts.entry(*g).or_insert_with(|| vec![0; y.len()]);
        for (n, l) in c.iter_mut().zip(y) {
            *n += usize::from(*l);
        }
    }
    counts
        .into_iter()
        .map(|(g, c)| (g, first_max(&c)))
        .collect()
}

/// The index of the largest value, the lowest of equals (0 for an empty slice).
fn first_max<T: PartialOrd>(v: &[T]) -> usize {
    let mut best = 0;
    for (a, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = a;
        }
    }
    best
}

/// The decision as the `rollout` stage runs it (`controller = "decision"`).
pub struct DecisionLift(pub DecisionModel);

/// One attempt with a decision model: the scripted controller to the decision, then the
/// arm the model picks.
pub fn decision_attempt(
    world: &World,
    plan: &Plan,
    protocol: &Protocol,
    model: &DecisionModel,
    grasp: u64,
) -> Outcome {
    let cfg = &model.config.decide;
    let arms = cfg.arms();
    let mut ctrl = squeezing(plan, protocol, cfg);
    let mut run = Run::new(world, &plan.start, protocol);
    if let Some(x) = run_to_decision(
        &mut run,
        world,
        &mut ctrl,
        &plan.object_squeeze,
        protocol,
        cfg,
    ) {
        ctrl.arm = arms[model.choose_for(grasp, &x)];
    }
    let steps = run.steps;
    run.advance(world, &mut ctrl, steps);
    run.finish(world, protocol)
}

impl LiftPolicy for DecisionLift {
    fn attempt(
        &self,
        world: &Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        _: &[PlacedBody],
        grasp: u64,
    ) -> Outcome {
        decision_attempt(world, plan, protocol, &self.0, grasp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Rng;

    fn config(levels: Vec<f64>) -> DecisionConfig {
        DecisionConfig {
            layout: DECISION_LAYOUT.into(),
            hand: "toy".into(),
            hand_hash: String::new(),
            dofs: 0,
            decide: DecideConfig {
                scales: vec![1.0],
                levels,
                ..DecideConfig::default()
            },
            attempts: 0,
            iterations: 0,
            grasp_arms: Vec::new(),
        }
    }

    /// A contextual bandit: of four arms, arm 1 pays when the second feature is positive,
    /// arm 2 when it is negative, arms 0 and 3 (mostly) never; the fitted model picks the
    /// paying arm of nearly every context, and its loss falls.
    #[test]
    fn the_fitted_decision_finds_the_best_arm_of_a_toy_bandit() {
        let mut rng = Rng::new(7);
        let (mut xs, mut ys) = (Vec::new(), Vec::new());
        for _ in 0..400 {
            let mut x = [0.0; FEATURES];
            for v in x.iter_mut() {
                *v = rng.normal();
            }
            let pos = x[1] > 0.0;
            ys.push(vec![rng.uniform() < 0.05, pos, !pos, false]);
            xs.push(x);
        }
        let cfg = config(vec![0.0, 0.3]);
        assert_eq!(cfg.decide.arms().len(), 4);
        let opts = FitOptions {
            l2: 0.01,
            ..FitOptions::default()
        };
        let (model, log) = fit(cfg, &xs, &ys, &opts);
        let first = log[0];
        let last = *log.last().unwrap();
        assert!(
            (first.loss - std::f64::consts::LN_2).abs() < 1e-9,
            "{first:?}"
        );
        assert!(last.loss < 0.3 * first.loss, "{first:?} -> {last:?}");
        assert!(last.picked > 0.97, "{last:?}");
        // Fresh contexts: the rule, not the sample, was learnt.
        let mut right = 0;
        for _ in 0..200 {
            let mut x = [0.0; FEATURES];
            for v in x.iter_mut() {
                *v = rng.normal();
            }
            let want = if x[1] > 0.0 { 1 } else { 2 };
            right += usize::from(model.choose(&x) == want);
        }
        assert!(right >= 180, "{right} of 200 (chance: 50)");
        // The model read back from its tensors decides the same.
        let t: crate::nn::Tensors = model
            .tensors()
            .into_iter()
            .map(|(n, s, v)| (n, (s, v)))
            .collect();
        let back = DecisionModel::from_tensors(model.config.clone(), &t).unwrap();
        assert_eq!(back, model);
    }

    /// Per grasp, the arm that lifted most of its attempts (ties: the lower); a listed grasp
    /// takes it whatever the features, another grasp the feature model's choice; the list
    /// survives the configuration's JSON, and a list out of order or naming a missing arm is
    /// refused.
    #[test]
    fn per_grasp_arms_are_the_most_lifting_and_override_the_features() {
        let y = |v: [u8; 3]| v.iter().map(|b| *b == 1).collect::<Vec<bool>>();
        let ids = [9, 9, 9, 4, 4, 7];
        let labels = [
            y([0, 1, 1]),
            y([0, 0, 1]),
            y([1, 1, 0]),
            y([1, 0, 1]),
            y([0, 1, 0]),
            y([0, 0, 0]),
        ];
        let arms = grasp_arms(&ids, &labels);
        // Grasp 9: arm 1 and arm 2 lift twice each, the lower wins; grasp 4: arms 0, 1
        // and 2 once each; grasp 7: nothing lifts, the scripted arm.
        assert_eq!(arms, vec![(4, 0), (7, 0), (9, 1)]);
        let mut cfg = config(vec![0.0]);
        cfg.decide.scales = vec![1.0, 2.0, 3.0];
        cfg.grasp_arms = vec![(4, 2), (9, 1)];
        let mut w = vec![vec![0.0; FEATURES + 1]; 3];
        w[0][0] = 1.0; // the feature model always picks arm 0
        let model = DecisionModel {
            config: serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap(),
            mean: vec![0.0; FEATURES],
            std: vec![1.0; FEATURES],
            weights: w,
        };
        let x = [0.5; FEATURES];
        assert_eq!(model.config.grasp_arms, cfg.grasp_arms, "through JSON");
        assert_eq!(model.choose(&x), 0);
        assert_eq!(model.choose_for(4, &x), 2);
        assert_eq!(model.choose_for(9, &x), 1);
        assert_eq!(
            model.choose_for(5, &x),
            0,
            "an unlisted grasp: the features"
        );
        let t: crate::nn::Tensors = model
            .tensors()
            .into_iter()
            .map(|(n, s, v)| (n, (s, v)))
            .collect();
        assert_eq!(
            DecisionModel::from_tensors(model.config.clone(), &t).unwrap(),
            model
        );
        for bad in [vec![(9, 1), (4, 2)], vec![(4, 3)], vec![(4, 1), (4, 2)]] {
            let c = DecisionConfig {
                grasp_arms: bad.clone(),
                ..model.config.clone()
            };
            let e = DecisionModel::from_tensors(c, &t).unwrap_err();
            assert!(e.contains("grasp_arms"), "{bad:?}: {e}");
        }
        // Without per-grasp arms the configuration's JSON is as before (stage keys hold).
        let plain = serde_json::to_string(&config(vec![0.0])).unwrap();
        assert!(!plain.contains("grasp_arms"), "{plain}");
        let fit = serde_json::to_string(&FitOptions::default()).unwrap();
        assert!(!fit.contains("per_grasp"), "{fit}");
    }

    #[test]
    fn arms_start_with_the_scripted_controller_and_bad_settings_are_named() {
        let cfg = DecideConfig {
            scales: vec![1.0, 2.0],
            levels: vec![0.0, 0.1, 0.2],
            ..DecideConfig::default()
        };
        let arms = cfg.arms();
        assert_eq!(arms.len(), 18);
        assert_eq!(arms[0], Arm::NONE);
        assert_eq!(arms[5].extra, [0.1, 0.2]);
        assert_eq!(arms[9].scale, 2.0);
        let p = Protocol::default();
        assert_eq!(cfg.problem(&p), None);
        let bad = |c: DecideConfig| c.problem(&p).map(|(f, _)| f);
        for (c, field) in [
            (
                DecideConfig {
                    levels: vec![0.1],
                    ..cfg.clone()
                },
                "decide.levels",
            ),
            (
                DecideConfig {
                    levels: vec![0.0, 0.2, 0.1],
                    ..cfg.clone()
                },
                "decide.levels",
            ),
            (
                DecideConfig {
                    scales: vec![2.0],
                    ..cfg.clone()
                },
                "decide.scales",
            ),
            (
                DecideConfig {
                    probe_s: f64::NAN,
                    ..cfg.clone()
                },
                "decide.probe_s",
            ),
            (
                DecideConfig {
                    probe_s: -0.6,
                    ..cfg.clone()
                },
                "decide.probe_s",
            ),
            (
                DecideConfig {
                    probe_s: 1.0,
                    ..cfg.clone()
                },
                "decide.probe_s",
            ),
            (
                DecideConfig {
                    rate_s: 0.0,
                    ..cfg.clone()
                },
                "decide.rate_s",
            ),
        ] {
            assert_eq!(bad(c), Some(field));
        }
    }
}
