//! Stage kind `rollout`: K attempts per pre-grasp (small perturbations of the start and of
//! the pre-grasp), each simulated in MuJoCo with a controller; writes `rollouts` (one row per
//! attempt: success, lift per object, failure reason) and `trajectories` (the executed base
//! and joint trajectory, sampled).

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, Int32Array, StringArray, UInt64Array,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::mjcf::{SimOptions, scene_xml};
use super::plan::{Plan, PlanOptions, plan};
use super::rollout::{Outcome, Protocol, Scripted, Start, simulate};
use super::world::{SimError, World};
use crate::hand::{HandError, HandModel, HandOptions};
use crate::math::{Rng, content_id};
use crate::object::{MAX_OBJECTS, StoredObject, load_object_defs, load_placements};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, column,
};
use crate::scene::{
    DEFAULT_CONTACTS_PER_LINK, DEFAULT_OBJECT_POINTS, DEFAULT_PEN_POINTS, HandSetup, Scene,
    decode_grasp_states, grasp_scene_inputs, hand_files, placement_scene, synthesis_hand,
};
use crate::store::{SchemaSet, vector_column};

/// Adds this area's stage kinds; `policy` reads the learned lifting policy of `rollout`'s
/// `controller = "policy"` (none: that controller is refused).
pub fn register(registry: &mut Registry, policy: Option<PolicyLoader>) {
    registry.register(RolloutStage { policy });
}

/// Stage kind `rollout`.
pub struct RolloutStage {
    /// Reads a learned policy (see [`register`]).
    pub policy: Option<PolicyLoader>,
}

/// Parameters of `rollout`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutParams {
    /// The hand (as in `synthesize`).
    pub hand: String,
    /// Attempts per pre-grasp.
    pub attempts: usize,
    /// `"scripted"` (the baseline), `"policy"` (the learned lifting policy of the
    /// `policy` input, trained by `train_policy`) or `"decision"` (the one-step decision
    /// of the `policy` input, trained by `train_decision`) or `"student"` (the point-cloud
    /// student of the `policy` input, distilled by `distill_policy`).
    pub controller: String,
    /// Only grasps the filter accepted (when the input has the column).
    pub accepted_only: bool,
    /// At most this many grasps per shard (the first ones of each), when given.
    pub max_grasps: Option<usize>,
    /// Only grasps of placements in these splits (empty: all; left out of the stage key
    /// when empty, so that older datasets stay fresh).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub splits: Vec<String>,
    /// Only grasps in these specialist bins (0-3, -1 for one object; README, "Specialist
    /// bins"), read from input `bins`, a table of stage kind `bins`. Empty: all, and left
    /// out of the stage key.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub bins: Vec<i32>,
    /// Only grasps of placements of these combinations (as `generate`'s `combos`, e.g.
    /// `"cube+cylinder"`): a specialist per combination. Empty: all, and left out of the
    /// stage key.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub combos: Vec<String>,
    /// Keep each grasp with this probability (0 < sample <= 1), decided by a hash of its
    /// grasp id alone: any stage with the same `sample` keeps the same grasps of a table,
    /// whatever its shards, bins or controller, so that specialists on their bins and a
    /// generalist on all of them roll out the same sample. Applied before `max_grasps`.
    /// Left out: every grasp (and out of the stage key).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sample: Option<f64>,
    /// The name the attempts' perturbation seeds are drawn from in place of the stage id:
    /// rollout stages of one pipeline with the same `seeds` start attempt k of a grasp from
    /// the same perturbed reach, whatever their controller or parameters, so that their
    /// outcomes pair attempt by attempt (another rollout stage's id gives that stage's own
    /// perturbations). Left out: the stage id (and out of the stage key, so that older
    /// datasets stay fresh).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seeds: Option<String>,
    /// Standard deviation of the start and pre-grasp position perturbation (mm).
    pub perturb_mm: f64,
    /// Standard deviation of the pre-grasp joint perturbation (rad).
    pub perturb_rad: f64,
    /// Standard deviation of the hand's rotation perturbation, per base hinge (rad): the
    /// start and every base target turn by the same small rotation.
    pub perturb_rot_rad: f64,
    /// Physics.
    pub sim: SimOptions,
    /// Reaching and squeezing.
    pub plan: PlanOptions,
    /// Timing and success threshold.
    pub protocol: Protocol,
}

impl Default for RolloutParams {
    fn default() -> Self {
        RolloutParams {
            hand: "shadow".into(),
            attempts: 5,
            controller: "scripted".into(),
            accepted_only: true,
            max_grasps: None,
            splits: Vec::new(),
            bins: Vec::new(),
            combos: Vec::new(),
            sample: None,
            seeds: None,
            perturb_mm: 3.0,
            perturb_rad: 0.02,
            perturb_rot_rad: 0.02,
            sim: SimOptions::default(),
            plan: PlanOptions::default(),
            protocol: Protocol::default(),
        }
    }
}

impl RolloutParams {
    /// The prepared synthesis-model hand the reaching planner works with.
    pub fn planning_hand(&self) -> Result<Arc<HandSetup>, HandError> {
        HandSetup::shared(&self.hand, DEFAULT_PEN_POINTS, DEFAULT_CONTACTS_PER_LINK)
    }

    /// The execution model: the synthesis root, J1 coupled to J2.
    pub fn execution_hand(&self, syn: &HandModel) -> Result<HandModel, HandError> {
        let root = syn.links[0].name.clone();
        let opts = HandOptions {
            root: Some(root),
            ..Default::default()
        };
        if self.hand == "shadow" {
            Ok(HandModel::shadow(&opts))
        } else {
            HandModel::load(std::path::Path::new(&self.hand), &opts)
        }
    }
}

/// One attempt's result.
pub struct AttemptRow {
    /// The grasp.
    pub grasp: usize,
    /// Attempt index.
    pub attempt: usize,
    /// Seed of the perturbation.
    pub seed: u64,
    /// What happened.
    pub outcome: Outcome,
}

/// A learned controller for the lift, as the `rollout` stage runs it with `controller =
/// "policy"`: the `rl` area provides it (the engine's registry plugs it in through
/// [`register`]), so that this area needs nothing of the trainer.
pub trait LiftPolicy: Send + Sync {
    /// One attempt: the scripted reach of `plan` in `world` (exactly as the scripted
    /// rollout's first `protocol.reach_s`), then the policy for the squeeze, lift and hold;
    /// judged by [`super::rollout::judge`] like every rollout. `grasp`: the grasp's id (a
    /// policy may hold a choice per grasp).
    fn attempt(
        &self,
        world: &Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        bodies: &[crate::scene::PlacedBody],
        grasp: u64,
    ) -> Outcome;
}

/// Reads the policy of a `rollout` shard's `policy` input for the execution hand `exec`,
/// refusing one trained for another hand or observation layout.
pub type PolicyLoader =
    fn(&ShardContext<'_>, &HandModel, &RolloutParams) -> Result<Arc<dyn LiftPolicy>, StageError>;

/// One attempt's start and scripted controller: the plan perturbed by the attempt's seed
/// (start and pre-grasp position, base rotation, pre-grasp joints), as every controller's
/// attempts start.
pub fn perturbed(base: &Plan, p: &RolloutParams, seed: u64) -> (Start, Scripted) {
    let mut rng = Rng::new(seed);
    let mut ctrl = base.controller.clone();
    let mut start = base.start.clone();
    let sp = p.perturb_mm / 1000.0;
    let dp = [rng.normal() * sp, rng.normal() * sp, rng.normal() * sp];
    for w in ctrl.waypoints.iter_mut() {
        for k in 0..3 {
            w.0[k] += dp[k];
        }
    }
    for k in 0..3 {
        start.base[k] += dp[k];
    }
    let dr = [
        rng.normal() * p.perturb_rot_rad,
        rng.normal() * p.perturb_rot_rad,
        rng.normal() * p.perturb_rot_rad,
    ];
    start.base_rot = dr;
    ctrl.base_rot = dr;
    for (i, v) in ctrl.squeeze.iter_mut().enumerate() {
        let d = rng.normal() * p.perturb_rad;
        *v += d;
        if let Some(last) = ctrl.waypoints.last_mut() {
            last.1[i] += d;
        }
    }
    (start, ctrl)
}

/// Runs the attempts of one grasp (the kernel of the stage and of the benchmark), with the
/// scripted controller or, when given, a learned lifting policy (`grasp`: the grasp's id,
/// for a policy that holds a choice per grasp).
#[allow(clippy::too_many_arguments)]
pub fn rollout_grasp(
    exec: &HandModel,
    syn: &HandSetup,
    scene: &Scene,
    state: &[f64],
    grasp: u64,
    p: &RolloutParams,
    seeds: &[u64],
    policy: Option<&dyn LiftPolicy>,
) -> Vec<(u64, Outcome)> {
    let objects = &scene.bodies;
    let (world, base) = match rollout_setup(exec, syn, scene, state, p) {
        Ok(w) => w,
        Err(e) => {
            return seeds
                .iter()
                .map(|&s| {
                    (
                        s,
                        Outcome {
                            success: false,
                            lifts: vec![f64::NAN; objects.len()],
                            failure: "scene".into(),
                            detail: e.to_string(),
                            max_lifts: vec![f64::NAN; objects.len()],
                            steps: 0,
                            trajectory: Vec::new(),
                        },
                    )
                })
                .collect();
        }
    };
    let world = Arc::new(world);
    seeds
        .iter()
        .map(|&seed| {
            let (start, mut ctrl) = perturbed(&base, p, seed);
            let outcome = match policy {
                None => simulate(&world, &start, &p.protocol, &mut ctrl),
                Some(pol) => {
                    let plan = Plan {
                        rotation: base.rotation,
                        start,
                        controller: ctrl,
                        contact_links: base.contact_links,
                        object_squeeze: base.object_squeeze.clone(),
                    };
                    pol.attempt(&world, &plan, &p.protocol, objects, grasp)
                }
            };
            (seed, outcome)
        })
        .collect()
}

/// The compiled scene and the unperturbed plan (reach, squeeze, lift) of one pre-grasp,
/// as every attempt of [`rollout_grasp`] starts from them.
pub fn rollout_setup(
    exec: &HandModel,
    syn: &HandSetup,
    scene: &Scene,
    state: &[f64],
    p: &RolloutParams,
) -> Result<(World, Plan), SimError> {
    let base = plan(exec, syn, scene, state, &p.plan, &p.protocol);
    let xml = scene_xml(exec, &base.rotation, &scene.bodies, &p.sim);
    let world = World::new(&xml, exec, scene.bodies.len())?;
    Ok((world, base))
}

impl Stage for RolloutStage {
    type Params = RolloutParams;
    const KIND: &'static str = "rollout";
    // 2: categorical failures with failure_detail and max_lift; heights of the centre of mass.
    // 3: rotation perturbation; object inertia from the object's own mass distribution.
    // 4: convex decompositions. 5: sparse constraint Jacobians (MuJoCo's `jacobian`).
    const CODE_VERSION: u32 = 5;
    const ABOUT: &'static str =
        "physics rollouts in MuJoCo: reach, squeeze, lift; success per attempt";

    fn inputs(&self) -> Vec<InputSlot> {
        let mut slots = grasp_scene_inputs();
        slots.push(InputSlot::optional("policy", "policy"));
        slots.push(InputSlot::optional("bins", "grasp_bins"));
        slots
    }

    fn outputs(&self, _: &RolloutParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("rollouts", "rollouts"),
            OutputDecl::new("trajectories", "trajectories"),
        ]
    }

    fn check(&self, p: &RolloutParams) -> Result<(), ParamError> {
        let above = ParamError::check_above;
        let closed = ParamError::check_closed;
        ParamError::check_count("attempts", p.attempts, 1, 1000)?;
        check_bins(&p.bins)?;
        check_combos(&p.combos)?;
        check_sample(p.sample)?;
        if p.max_grasps == Some(0) {
            return Err(ParamError::new(
                "max_grasps",
                "must be at least 1 (leave it out for every grasp)",
            ));
        }
        crate::object::check_splits("splits", &p.splits, true)?;
        if !["scripted", "policy", "decision", "student"].contains(&p.controller.as_str()) {
            return Err(ParamError::new(
                "controller",
                format!(
                    "unknown controller {:?} (controllers: scripted, policy, decision, student)",
                    p.controller
                ),
            ));
        }
        if p.seeds.as_deref().is_some_and(|n| n.trim().is_empty()) {
            return Err(ParamError::new(
                "seeds",
                "must name a seed stream (for example another rollout stage's id), or be left out",
            ));
        }
        above("sim.timestep", p.sim.timestep, 0.0, 0.05)?;
        // Zero or negative values here give 0-step phases, 0/0 lifts or a hand that cannot
        // move; very large ones make MuJoCo diverge or a rollout last for ever: refused
        // before any work.
        above("sim.finger_kp", p.sim.finger_kp, 0.0, 1e3)?;
        above("sim.base_kp", p.sim.base_kp, 0.0, 1e6)?;
        above("sim.base_rot_kp", p.sim.base_rot_kp, 0.0, 1e5)?;
        above("sim.friction", p.sim.friction, 0.0, 5.0)?;
        closed("sim.finger_damping", p.sim.finger_damping, 0.0, 100.0)?;
        ParamError::check_count("sim.hull_pieces", p.sim.hull_pieces, 1, 64)?;
        above("sim.hull_error", p.sim.hull_error, 0.0, 0.05)?;
        above("plan.contact_mm", p.plan.contact_mm, 0.0, 50.0)?;
        closed("plan.reach_back_m", p.plan.reach_back_m, 0.0, 1.0)?;
        closed("plan.smoothness", p.plan.smoothness, 0.0, 1e6)?;
        closed(
            "plan.squeeze_rad",
            p.plan.squeeze_rad,
            0.0,
            std::f64::consts::PI,
        )?;
        ParamError::check_count("plan.path_iterations", p.plan.path_iterations, 0, 10_000)?;
        closed("perturb_mm", p.perturb_mm, 0.0, 50.0)?;
        closed("perturb_rad", p.perturb_rad, 0.0, 0.5)?;
        closed("perturb_rot_rad", p.perturb_rot_rad, 0.0, 0.5)?;
        // Each moving phase lasts at least one step; none more than a minute.
        let dt = p.sim.timestep;
        above("protocol.reach_s", p.protocol.reach_s, 0.0, 60.0)?;
        above("protocol.squeeze_s", p.protocol.squeeze_s, 0.0, 60.0)?;
        above("protocol.lift_s", p.protocol.lift_s, 0.0, 60.0)?;
        closed("protocol.hold_s", p.protocol.hold_s, 0.0, 60.0)?;
        for (name, v) in [
            ("protocol.reach_s", p.protocol.reach_s),
            ("protocol.squeeze_s", p.protocol.squeeze_s),
            ("protocol.lift_s", p.protocol.lift_s),
        ] {
            if v < dt {
                return Err(ParamError::new(
                    name,
                    format!("{v} s is shorter than one step (sim.timestep = {dt} s)"),
                ));
            }
        }
        above("protocol.lift_m", p.protocol.lift_m, 0.0, 1.0)?;
        above("protocol.success_m", p.protocol.success_m, 0.0, 1.0)?;
        ParamError::check_count("plan.waypoints", p.plan.waypoints, 2, 1000)?;
        if p.protocol.record_every == 0 {
            return Err(ParamError::new(
                "protocol.record_every",
                "must be at least 1",
            ));
        }
        if p.protocol.success_m > p.protocol.lift_m {
            return Err(ParamError::new(
                "protocol.success_m",
                format!(
                    "{} m is above the lift itself (protocol.lift_m = {} m): no attempt could succeed",
                    p.protocol.success_m, p.protocol.lift_m
                ),
            ));
        }
        synthesis_hand(&p.hand)
            .map(|_| ())
            .map_err(|e| ParamError::new("hand", e.to_string()))
    }

    fn external_files(&self, p: &RolloutParams) -> Vec<std::path::PathBuf> {
        hand_files(&p.hand)
    }

    fn run_shard(&self, p: &RolloutParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let syn = p.planning_hand()?;
        let exec = p.execution_hand(&syn.model)?;
        let policy = match (p.controller.as_str(), ctx.input("policy").is_ok()) {
            ("policy" | "decision" | "student", true) => {
                let load = self.policy.ok_or_else(|| {
                    StageError::area(RolloutError(format!(
                        "this build has no learned controller (controller = {:?})",
                        p.controller
                    )))
                })?;
                Some(load(ctx, &exec, p)?)
            }
            ("policy", false) => {
                return Err(StageError::area(RolloutError(
                    "controller = \"policy\" needs a policy input (inputs.policy = \"<train_policy stage>.policy\")".into(),
                )));
            }
            ("decision", false) => {
                return Err(StageError::area(RolloutError(
                    "controller = \"decision\" needs a policy input (inputs.policy = \"<train_decision stage>.policy\")".into(),
                )));
            }
            ("student", false) => {
                return Err(StageError::area(RolloutError(
                    "controller = \"student\" needs a policy input (inputs.policy = \"<distill_policy stage>.policy\")".into(),
                )));
            }
            (_, true) => {
                return Err(StageError::area(RolloutError(format!(
                    "a policy input was given but controller = {:?}: set controller = \"policy\" (train_policy), \"decision\" (train_decision) or \"student\" (distill_policy), or drop the input",
                    p.controller
                ))));
            }
            _ => None,
        };
        let RolloutInputs {
            grasps,
            scenes,
            placements,
        } = rollout_inputs(ctx, p, &syn)?;
        let seeds: Vec<Vec<u64>> = grasps
            .iter()
            .map(|(gid, _, _)| {
                (0..p.attempts)
                    .map(|a| attempt_seed(ctx, p.seeds.as_deref(), *gid, a))
                    .collect()
            })
            .collect();
        let results: Vec<Vec<AttemptRow>> = grasps
            .par_iter()
            .zip(seeds.par_iter())
            .enumerate()
            .with_max_len(1)
            .map(|(gi, ((gid, pid, state), seeds))| {
                rollout_grasp(
                    &exec,
                    &syn,
                    &scenes[pid],
                    state,
                    *gid,
                    p,
                    seeds,
                    policy.as_deref(),
                )
                .into_iter()
                .enumerate()
                .map(|(a, (seed, outcome))| AttemptRow {
                    grasp: gi,
                    attempt: a,
                    seed,
                    outcome,
                })
                .collect()
            })
            .collect();
        let rows: Vec<AttemptRow> = results.into_iter().flatten().collect();
        let n_dof = exec.dofs.len();
        let (rb, tb) = batches(&rows, &grasps, &placements, &p.controller, n_dof)?;
        ctx.writer("trajectories")?
            .set_vector_len("q", n_dof.max(1));
        ctx.write("rollouts", &rb)?;
        ctx.write("trajectories", &tb)
    }
}

/// What the rollout stage (and `train_policy`) read from their inputs: the grasps to roll
/// out (grasp id, placement id, synthesis-model state) after `accepted_only`, `splits` and
/// `max_grasps`, the scene of each of their placements, and the placements.
pub struct RolloutInputs {
    /// (grasp id, placement id, state), in table order.
    pub grasps: Vec<(u64, u64, Vec<f64>)>,
    /// Scenes by placement id.
    pub scenes: HashMap<u64, Scene>,
    /// The placements table's rows by id.
    pub placements: HashMap<u64, crate::object::PlacementRow>,
}

/// Refuses a specialist bin that does not exist.
pub fn check_bins(bins: &[i32]) -> Result<(), ParamError> {
    match bins
        .iter()
        .find(|b| !(-1..crate::scene::bins::BINS).contains(*b))
    {
        Some(b) => Err(ParamError::new(
            "bins",
            format!(
                "unknown bin {b} (bins: 0-{}, -1 for one object)",
                crate::scene::bins::BINS - 1
            ),
        )),
        None => Ok(()),
    }
}

/// Checks a `combos` selection: names, each once.
pub fn check_combos(combos: &[String]) -> Result<(), ParamError> {
    for (i, c) in combos.iter().enumerate() {
        if c.trim().is_empty() {
            return Err(ParamError::new("combos", "a combination must be named"));
        }
        if combos[..i].contains(c) {
            return Err(ParamError::new("combos", format!("{c:?} is named twice")));
        }
    }
    Ok(())
}

/// Checks a `sample` fraction.
pub fn check_sample(sample: Option<f64>) -> Result<(), ParamError> {
    match sample {
        Some(f) if !(f > 0.0 && f <= 1.0) => Err(ParamError::new(
            "sample",
            format!("must be in (0, 1], got {f}"),
        )),
        _ => Ok(()),
    }
}

/// Whether `sample` keeps grasp `id`: a hash of the id alone, below `fraction` of its range.
pub fn sampled(id: u64, fraction: f64) -> bool {
    let h = blake3::hash(&[b"multigrasp sample ".as_slice(), &id.to_le_bytes()].concat());
    let x = u64::from_le_bytes(h.as_bytes()[..8].try_into().expect("8 bytes"));
    (x as f64) < fraction * 2f64.powi(64)
}

/// The grasp ids in `bins` according to input `bins` (None: no selection).
fn grasps_in_bins(
    ctx: &ShardContext<'_>,
    bins: &[i32],
) -> Result<Option<std::collections::HashSet<u64>>, StageError> {
    if bins.is_empty() {
        return Ok(None);
    }
    let input = ctx.input("bins").map_err(|_| {
        ParamError::new(
            "bins",
            "selects grasps by specialist bin: connect input `bins` to a stage of kind `bins`",
        )
    })?;
    let mut ids = std::collections::HashSet::new();
    for b in input.read_all()? {
        let g = column::<UInt64Array>(&b, "grasp_id")?;
        let k = column::<arrow_array::Int32Array>(&b, "bin")?;
        for i in 0..b.num_rows() {
            if bins.contains(&k.value(i)) {
                ids.insert(g.value(i));
            }
        }
    }
    Ok(Some(ids))
}

/// Reads a shard's grasps (slot `grasps`, this shard's rows), placements and objects as
/// [`RolloutInputs`].
pub fn rollout_inputs(
    ctx: &ShardContext<'_>,
    p: &RolloutParams,
    syn: &HandSetup,
) -> Result<RolloutInputs, StageError> {
    rollout_inputs_of(ctx, p, syn, "grasps")
}

/// [`rollout_inputs`] with the grasps of input slot `slot`: this shard's rows of slot
/// `grasps`, every row of any other (a second grasps table of the same placements).
pub fn rollout_inputs_of(
    ctx: &ShardContext<'_>,
    p: &RolloutParams,
    syn: &HandSetup,
    slot: &str,
) -> Result<RolloutInputs, StageError> {
    let objects: BTreeMap<u64, StoredObject> =
        load_object_defs(ctx, "objects")?.into_iter().collect();
    let placements = load_placements(ctx, "placements")?;
    let in_bins = grasps_in_bins(ctx, &p.bins)?;
    if let Some((c, known)) = crate::object::unknown_combo(&placements, &p.combos) {
        return Err(StageError::area(RolloutError(format!(
            "combos: no placement of input `placements` is a {c:?} (combinations: {})",
            known.join(", ")
        ))));
    }
    let input = ctx.input(slot)?;
    let range = if slot == "grasps" {
        ctx.shard.rows_of(input.rows)
    } else {
        0..input.rows
    };
    // The grasps to roll out: (grasp id, placement id, state).
    let mut grasps: Vec<(u64, u64, Vec<f64>)> = Vec::new();
    for b in input.read_rows(range)? {
        let ids = column::<UInt64Array>(&b, "grasp_id")?;
        let pids = column::<UInt64Array>(&b, "placement_id")?;
        let acc = b
            .column_by_name("accepted")
            .and_then(|c| c.as_any().downcast_ref::<BooleanArray>().cloned());
        let split = b
            .column_by_name("split")
            .and_then(|c| c.as_any().downcast_ref::<StringArray>().cloned());
        let states = decode_grasp_states(&b, &syn.model, &input.table)?;
        for (i, state) in states.into_iter().enumerate() {
            if p.accepted_only && acc.as_ref().is_some_and(|a| !a.value(i)) {
                continue;
            }
            if !p.splits.is_empty()
                && !split
                    .as_ref()
                    .is_some_and(|s| p.splits.iter().any(|x| x == s.value(i)))
            {
                continue;
            }
            if in_bins.as_ref().is_some_and(|k| !k.contains(&ids.value(i))) {
                continue;
            }
            if !p.combos.is_empty()
                && !placements
                    .get(&pids.value(i))
                    .is_some_and(|pl| p.combos.contains(&pl.combo))
            {
                continue;
            }
            if p.sample.is_some_and(|f| !sampled(ids.value(i), f)) {
                continue;
            }
            grasps.push((ids.value(i), pids.value(i), state));
        }
    }
    if let Some(m) = p.max_grasps {
        grasps.truncate(m);
    }
    let mut scenes: HashMap<u64, Scene> = HashMap::new();
    for (_, pid, _) in &grasps {
        if scenes.contains_key(pid) {
            continue;
        }
        let pl = placements.get(pid).ok_or_else(|| StageError::MissingRow {
            referrer: "a grasp".into(),
            what: "placement",
            id: *pid,
            table: "placements",
        })?;
        let scene = placement_scene(*pid, &pl.bodies, &objects, DEFAULT_OBJECT_POINTS)?;
        scenes.insert(*pid, scene);
    }
    Ok(RolloutInputs {
        grasps,
        scenes,
        placements,
    })
}

/// What the rollout stage refuses about its controller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct RolloutError(pub String);

/// The perturbation seed of attempt `attempt` of grasp `grasp`: from the stage's own seeds,
/// or with `seeds` from those a stage of that id would have.
pub fn attempt_seed(
    ctx: &ShardContext<'_>,
    seeds: Option<&str>,
    grasp: u64,
    attempt: usize,
) -> u64 {
    let item = content_id("rollout", &format!("{grasp}/{attempt}"));
    match seeds {
        None => ctx.item_seed(item),
        Some(name) => ctx.item_seed_of(name, item),
    }
}

type Batches = (RecordBatch, RecordBatch);

fn batches(
    rows: &[AttemptRow],
    grasps: &[(u64, u64, Vec<f64>)],
    placements: &HashMap<u64, crate::object::PlacementRow>,
    controller: &str,
    n_dof: usize,
) -> Result<Batches, StageError> {
    let pl = |r: &AttemptRow| &placements[&grasps[r.grasp].1];
    let slots = |v: &[f64]| -> Vec<f32> {
        (0..MAX_OBJECTS)
            .map(|j| v.get(j).map_or(0.0, |x| *x as f32))
            .collect()
    };
    let lifts: Vec<f32> = rows.iter().flat_map(|r| slots(&r.outcome.lifts)).collect();
    let max_lifts: Vec<f32> = rows
        .iter()
        .flat_map(|r| slots(&r.outcome.max_lifts))
        .collect();
    let rcols: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(
            rows.iter()
                .map(|r| content_id("rollout", &format!("{}/{}", grasps[r.grasp].0, r.attempt)))
                .collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| grasps[r.grasp].0).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| grasps[r.grasp].1).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| pl(r).combo.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| pl(r).split.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            rows.iter()
                .map(|r| pl(r).bodies.len() as i32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            rows.iter().map(|r| r.attempt as i32).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(vec![controller; rows.len()])),
        Arc::new(BooleanArray::from(
            rows.iter().map(|r| r.outcome.success).collect::<Vec<_>>(),
        )),
        Arc::new(vector_column(lifts, MAX_OBJECTS)),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| r.outcome.failure.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| r.outcome.detail.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(vector_column(max_lifts, MAX_OBJECTS)),
        Arc::new(Int32Array::from(
            rows.iter()
                .map(|r| r.outcome.steps as i32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.seed).collect::<Vec<_>>(),
        )),
    ];
    let rb = RecordBatch::try_new(SchemaSet::shipped_arrow("rollouts", &[]), rcols)
        .map_err(StageError::batch("rollouts"))?;
    let samples: Vec<(&AttemptRow, &super::rollout::Sample)> = rows
        .iter()
        .flat_map(|r| r.outcome.trajectory.iter().map(move |s| (r, s)))
        .collect();
    let mut oz = Vec::with_capacity(samples.len() * MAX_OBJECTS);
    for (_, s) in &samples {
        for j in 0..MAX_OBJECTS {
            oz.push(s.objects_z.get(j).map_or(0.0, |v| *v as f32));
        }
    }
    let tcols: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(
            samples
                .iter()
                .map(|(r, _)| grasps[r.grasp].0)
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            samples
                .iter()
                .map(|(r, _)| r.attempt as i32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            samples
                .iter()
                .map(|(_, s)| s.step as i32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(Float32Array::from(
            samples
                .iter()
                .map(|(_, s)| s.time as f32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(vector_column(
            samples
                .iter()
                .flat_map(|(_, s)| s.base.map(|v| v as f32))
                .collect(),
            6,
        )),
        Arc::new(vector_column(
            samples
                .iter()
                .flat_map(|(_, s)| s.q.iter().map(|v| *v as f32).collect::<Vec<_>>())
                .collect(),
            n_dof.max(1),
        )),
        Arc::new(vector_column(oz, MAX_OBJECTS)),
    ];
    let tb = RecordBatch::try_new(
        SchemaSet::shipped_arrow("trajectories", &[("q", n_dof.max(1))]),
        tcols,
    )
    .map_err(StageError::batch("trajectories"))?;
    Ok((rb, tb))
}

#[cfg(test)]
mod tests {
    use super::sampled;

    #[test]
    fn a_sample_keeps_about_its_fraction_by_id_alone() {
        let kept = (0..20_000u64).filter(|&id| sampled(id, 0.1)).count();
        assert!((1_800..2_200).contains(&kept), "{kept} of 20,000 at 0.1");
        assert!((0..1000u64).all(|id| sampled(id, 1.0)));
        // A smaller fraction keeps a subset of a larger one's.
        assert!((0..5000u64).all(|id| !sampled(id, 0.2) || sampled(id, 0.4)));
    }
}
