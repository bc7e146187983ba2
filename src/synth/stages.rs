//! Stage kinds `synthesize` (every proposal of every placement, optimised) and `filter`
//! (the acceptance verdict, with thresholds as parameters, so changing a threshold does not
//! rerun synthesis).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, Int32Array, StringArray, UInt64Array,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::filter::{Measures, Thresholds};
use super::init::{InitOptions, initial_proposal};
use super::mala::{Proposal, Schedule, optimize};
use crate::energy::{
    DEFAULT_CONTACTS_PER_OBJECT, EnergyOptions, Evaluator, Terms, Weights, term_columns,
};
use crate::hand::{HandError, HandModel};
use crate::math::{Rng, content_id};
use crate::object::{MAX_OBJECTS, PlacementRow, StoredObject, decode_placements, load_object_defs};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError,
};
use crate::scene::{
    DEFAULT_CONTACTS_PER_LINK, DEFAULT_OBJECT_POINTS, DEFAULT_PEN_POINTS, HandSetup, Scene,
    hand_files, placement_scene, synthesis_hand,
};
use crate::store::{SchemaSet, int32_vector_column, vector_column};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(SynthesizeStage).register(FilterStage);
}

/// Stage kind `synthesize`.
pub struct SynthesizeStage;

/// Parameters of `synthesize`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SynthParams {
    /// `"shadow"` (built in) or the path of a URDF (with its sidecar `.toml`).
    pub hand: String,
    /// Proposals per placement.
    pub proposals: usize,
    /// Optimisation steps in all.
    pub steps: usize,
    /// Of which annealed Langevin (MALA) steps; the rest is Adam refinement.
    pub mala_steps: usize,
    /// Contacts per object (3 or 4 in the field).
    pub contacts_per_object: usize,
    /// Hand penetration points.
    pub pen_points: usize,
    /// Object surface points tested against the hand.
    pub object_points: usize,
    /// Contact candidates per link.
    pub contacts_per_link: usize,
    /// Energy weights.
    pub weights: Weights,
    /// Force-closure margin (the reference release uses 0.2): the energy and the stored
    /// `e_fc_objects` are relu(E_FC - margin), so the filter's `fc_max` bounds the excess of
    /// E_FC over the margin, not E_FC itself.
    pub fc_margin: f64,
    /// Keypoints of different fingers closer than this count as self-penetration (m).
    pub spen_distance: f64,
    /// Torque arms of the force-closure error divided by the object radius (the default:
    /// dimensionless torques, as Q1 takes them, so the filter's `fc_max` bounds torque
    /// imbalance as much as force imbalance). false: torques about the centre of mass in
    /// metres, as the reference implementation does; their part of E_FC is then about 1e-3
    /// of the force part and the filter tests force balance only.
    pub fc_normalize_torque: bool,
    /// Step and temperature schedules.
    pub schedule: Schedule,
    /// Initialisation.
    pub init: InitOptions,
    /// Only placements with these object counts (empty: all).
    pub n_objects: Vec<usize>,
    /// Only placements of these splits (empty: all).
    pub splits: Vec<String>,
    /// Only placements of these combinations, by combo id such as "cube+pear" (empty: all).
    pub combos: Vec<String>,
    /// Only the first this many placements of each combination.
    pub max_per_combo: Option<usize>,
    /// Also write the output `synthesis_log` (table of that name unless renamed): per shard
    /// and step, the proposals' mean and median energy and the share of accepted steps.
    /// Off by default, so several synthesize stages in one pipeline need no renaming, and
    /// left out of the stage key when off.
    #[serde(skip_serializing_if = "is_false")]
    pub log: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl Default for SynthParams {
    fn default() -> Self {
        let energy = EnergyOptions::default();
        SynthParams {
            hand: "shadow".into(),
            proposals: 64,
            steps: 7500,
            mala_steps: 6000,
            contacts_per_object: DEFAULT_CONTACTS_PER_OBJECT,
            pen_points: DEFAULT_PEN_POINTS,
            object_points: DEFAULT_OBJECT_POINTS,
            contacts_per_link: DEFAULT_CONTACTS_PER_LINK,
            weights: energy.weights,
            fc_margin: energy.fc_margin,
            spen_distance: energy.spen_distance,
            fc_normalize_torque: energy.fc_normalize_torque,
            schedule: Schedule::default(),
            init: InitOptions::default(),
            n_objects: Vec::new(),
            splits: Vec::new(),
            combos: Vec::new(),
            max_per_combo: None,
            log: false,
        }
    }
}

impl SynthParams {
    /// The prepared hand, built once per process for the same settings.
    pub fn hand_setup(&self) -> Result<Arc<HandSetup>, HandError> {
        HandSetup::shared(&self.hand, self.pen_points, self.contacts_per_link)
    }

    /// The synthesis energy's options (weights, margin, torque convention).
    pub fn energy_options(&self) -> EnergyOptions {
        EnergyOptions {
            weights: self.weights,
            fc_margin: self.fc_margin,
            spen_distance: self.spen_distance,
            fc_normalize_torque: self.fc_normalize_torque,
            pull: None,
        }
    }
}

fn check_params(p: &SynthParams) -> Result<(), ParamError> {
    let count = ParamError::check_count;
    let closed = ParamError::check_closed;
    let above = ParamError::check_above;
    count("proposals", p.proposals, 1, 100_000)?;
    count("steps", p.steps, 1, 1_000_000)?;
    if p.mala_steps > p.steps {
        return Err(ParamError::new(
            "mala_steps",
            format!("must not exceed steps ({} > {})", p.mala_steps, p.steps),
        ));
    }
    count("contacts_per_object", p.contacts_per_object, 1, 8)?;
    count("pen_points", p.pen_points, 10, 20_000)?;
    count("object_points", p.object_points, 1, 4096)?;
    count("contacts_per_link", p.contacts_per_link, 1, 64)?;
    let w = &p.weights;
    for (name, v) in [
        ("weights.fc", w.fc),
        ("weights.dis", w.dis),
        ("weights.pen", w.pen),
        ("weights.table", w.table),
        ("weights.spen", w.spen),
        ("weights.joints", w.joints),
    ] {
        closed(name, v, 0.0, 1e6)?;
    }
    if w.fc == 0.0 && w.dis == 0.0 && w.pen == 0.0 {
        return Err(ParamError::new(
            "weights",
            "fc, dis and pen are all 0: nothing would pull the hand to a grasp",
        ));
    }
    closed("fc_margin", p.fc_margin, 0.0, 1.0)?;
    closed("spen_distance", p.spen_distance, 0.0, 0.05)?;
    let s = &p.schedule;
    above("schedule.step", s.step, 0.0, 0.1)?;
    above("schedule.step_decay", s.step_decay, 0.0, 1.0)?;
    above("schedule.temperature", s.temperature, 0.0, 1e6)?;
    above("schedule.temp_decay", s.temp_decay, 0.0, 1.0)?;
    count("schedule.step_period", s.step_period, 1, 1_000_000)?;
    count("schedule.temp_period", s.temp_period, 1, 1_000_000)?;
    closed(
        "schedule.switch_probability",
        s.switch_probability,
        0.0,
        1.0,
    )?;
    closed("schedule.noise", s.noise, 0.0, 10.0)?;
    if !(0.0..1.0).contains(&s.mu) {
        return Err(ParamError::new(
            "schedule.mu",
            format!("must be in [0, 1), got {}", s.mu),
        ));
    }
    above("schedule.refine_step", s.refine_step, 0.0, 0.1)?;
    count("schedule.select_every", s.select_every, 0, 1_000_000)?;
    let i = &p.init;
    above("init.standoff_min", i.standoff_min, 0.0, 1.0)?;
    if !(i.standoff_max.is_finite() && i.standoff_max >= i.standoff_min && i.standoff_max <= 1.0) {
        return Err(ParamError::new(
            "init.standoff_max",
            format!(
                "must be in [init.standoff_min, 1] m, got {}",
                i.standoff_max
            ),
        ));
    }
    closed("init.max_tilt_deg", i.max_tilt_deg, 0.0, 90.0)?;
    above("init.joint_fraction", i.joint_fraction, 0.0, 1.0)?;
    if p.max_per_combo == Some(0) {
        return Err(ParamError::new(
            "max_per_combo",
            "must be at least 1 (leave it out for all placements)",
        ));
    }
    if let Some(bad) = p.combos.iter().find(|c| c.trim().is_empty()) {
        return Err(ParamError::new(
            "combos",
            format!("{bad:?} is not a combination (names joined by '+', e.g. \"cube+pear\")"),
        ));
    }
    if let Some(bad) = p.n_objects.iter().find(|&&n| n == 0 || n > MAX_OBJECTS) {
        return Err(ParamError::new(
            "n_objects",
            format!("{bad} is not in 1..={MAX_OBJECTS}"),
        ));
    }
    const SPLITS: [&str; 4] = [
        "train",
        "test_placement",
        "test_combination",
        "test_geometry",
    ];
    if let Some(bad) = p.splits.iter().find(|s| !SPLITS.contains(&s.as_str())) {
        return Err(ParamError::new(
            "splits",
            format!("unknown split {bad:?} (splits: {})", SPLITS.join(", ")),
        ));
    }
    let model = synthesis_hand(&p.hand).map_err(|e| ParamError::new("hand", e.to_string()))?;
    let cands = model.contact_candidates(p.contacts_per_link).len();
    if cands == 0 || cands > u16::MAX as usize {
        return Err(ParamError::new(
            "hand",
            format!("the hand has {cands} contact candidates"),
        ));
    }
    Ok(())
}

fn placements_in(ctx: &ShardContext<'_>, p: &SynthParams) -> Result<Vec<PlacementRow>, StageError> {
    let input = ctx.input("placements")?;
    if input.rows == 0 {
        return Err(StageError::EmptyInput {
            slot: "placements".into(),
            table: input.dir.clone(),
            consequence: "nothing to synthesize",
        });
    }
    let range = ctx.shard.rows_of(input.rows);
    let mut out = Vec::new();
    for b in input.read_rows(range)? {
        out.extend(decode_placements(&b)?.into_iter().filter(|pl| {
            (p.n_objects.is_empty() || p.n_objects.contains(&pl.bodies.len()))
                && (p.splits.is_empty() || p.splits.contains(&pl.split))
                && (p.combos.is_empty() || p.combos.contains(&pl.combo))
                && p.max_per_combo.is_none_or(|m| pl.index < m)
        }));
    }
    Ok(out)
}

/// One optimised proposal.
struct GraspRow {
    grasp_id: u64,
    placement: usize,
    proposal: usize,
    seed: u64,
    state: Vec<f64>,
    keypoints: Vec<f64>,
    contacts: Vec<i32>,
    terms: Terms,
    steps: usize,
    accepted_steps: usize,
}

/// Synthesizes one proposal for a scene (the kernel of the stage and the benchmark).
pub fn synthesize_one(
    hand: &HandSetup,
    scene: &Scene,
    p: &SynthParams,
    seed: u64,
) -> (Proposal, Vec<f64>) {
    let mut rng = Rng::new(seed);
    let (state, contacts) = initial_proposal(hand, scene, &p.init, p.contacts_per_object, &mut rng);
    let mut eval = Evaluator::new(hand, scene, p.energy_options());
    let limits: Vec<(f64, f64)> = hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let mut state = state;
    if p.schedule.clamp_joints {
        for (v, (lo, hi)) in state[9..].iter_mut().zip(&limits) {
            *v = v.clamp(*lo, *hi);
        }
    }
    let mut prop = Proposal::new(&mut eval, state, contacts);
    optimize(
        &mut eval,
        &mut prop,
        &p.schedule,
        p.steps,
        p.mala_steps,
        scene.bodies.len(),
        hand.contacts.len(),
        &limits,
        &mut rng,
    );
    // Keypoints of the final state.
    let mut g = vec![0.0; prop.state.len()];
    prop.terms = eval.evaluate(&prop.state, &prop.contacts, Some(&mut g));
    let kp = eval.keypoints().iter().flatten().copied().collect();
    (prop, kp)
}

impl Stage for SynthesizeStage {
    type Params = SynthParams;
    const KIND: &'static str = "synthesize";
    // 2: grasp ids include the stage id (unique across stages of one dataset).
    // 3: the hand_hash column.
    const CODE_VERSION: u32 = 3;
    const ABOUT: &'static str =
        "multi-object grasp synthesis: augmented DFC energy, annealed Langevin + Metropolis";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot {
                name: "placements",
                schema: Some("placements"),
                required: true,
            },
            InputSlot {
                name: "objects",
                schema: Some("objects"),
                required: true,
            },
        ]
    }

    fn outputs(&self, p: &SynthParams) -> Vec<OutputDecl> {
        let mut out = vec![OutputDecl::new("grasps", "grasps")];
        if p.log {
            out.push(OutputDecl::new("synthesis_log", "synthesis_log"));
        }
        out
    }

    fn check(&self, p: &SynthParams) -> Result<(), ParamError> {
        check_params(p)
    }

    fn external_files(&self, p: &SynthParams) -> Vec<PathBuf> {
        hand_files(&p.hand)
    }

    fn run_shard(&self, p: &SynthParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        // Only the objects this shard's placements use are compiled.
        let objects: BTreeMap<u64, StoredObject> =
            load_object_defs(ctx, "objects")?.into_iter().collect();
        let placements = placements_in(ctx, p)?;
        let hand = p.hand_setup()?;
        let scenes: Vec<Scene> = placements
            .iter()
            .map(|pl| placement_scene(pl.id, &pl.bodies, &objects, p.object_points))
            .collect::<Result<_, StageError>>()?;
        let jobs: Vec<(usize, usize)> = (0..placements.len())
            .flat_map(|i| (0..p.proposals).map(move |k| (i, k)))
            .collect();
        let cancel = ctx.cancelled();
        if cancel {
            return Err(StageError::Cancelled);
        }
        let seeds: Vec<(u64, u64)> = jobs
            .iter()
            .map(|&(i, k)| {
                // The random stream of proposal k of a placement (already distinct per
                // stage through the stage seed); the id adds the stage id, so two
                // synthesize stages in one dataset (a sweep) never share an id.
                let item = format!("{}/{}/{k}", ctx.pipeline_seed, placements[i].id);
                let seed = ctx.item_seed(content_id("grasp", &item));
                let id = content_id("grasp", &format!("{}/{item}", ctx.stage_id));
                (id, seed)
            })
            .collect();
        let (rows, traces): (Vec<GraspRow>, Vec<Vec<(f32, bool)>>) = jobs
            .par_iter()
            .zip(seeds.par_iter())
            .with_max_len(1)
            .map(|(&(i, k), &(id, seed))| {
                let (mut prop, kp) = synthesize_one(&hand, &scenes[i], p, seed);
                let trace = std::mem::take(&mut prop.trace);
                let mut contacts = vec![-1i32; MAX_OBJECTS * p.contacts_per_object];
                for (c, v) in prop.contacts.iter().enumerate() {
                    contacts[c] = i32::from(*v);
                }
                let row = GraspRow {
                    grasp_id: id,
                    placement: i,
                    proposal: k,
                    seed,
                    state: prop.state.clone(),
                    keypoints: kp,
                    contacts,
                    terms: prop.terms,
                    steps: prop.steps,
                    accepted_steps: prop.accepted,
                };
                (row, trace)
            })
            .unzip();
        let n_dof = hand.model.dofs.len();
        let n_kp = 3 * hand.keypoints.len();
        let cpo = MAX_OBJECTS * p.contacts_per_object;
        let batch = grasp_batch(&rows, &placements, &hand.model, n_dof, n_kp, cpo)?;
        {
            let w = ctx.writer("grasps")?;
            w.set_vector_len("q", n_dof);
            w.set_vector_len("keypoints", n_kp);
            w.set_vector_len("contacts", cpo);
        }
        ctx.write("grasps", &batch)?;
        if p.log {
            let log = synthesis_log(&traces, p.mala_steps, ctx.shard.index)?;
            ctx.write("synthesis_log", &log)?;
        }
        Ok(())
    }
}

/// The synthesis log of one shard: per step, the mean and median energy of the proposals
/// that took it and the fraction whose step was accepted.
fn synthesis_log(
    traces: &[Vec<(f32, bool)>],
    mala_steps: usize,
    shard: u32,
) -> Result<RecordBatch, StageError> {
    let steps = traces.iter().map(Vec::len).max().unwrap_or(0);
    let (mut step, mut phase, mut proposals) = (Vec::new(), Vec::new(), Vec::new());
    let (mut mean_e, mut median_e, mut rate) = (Vec::new(), Vec::new(), Vec::new());
    let mut energies = Vec::with_capacity(traces.len());
    for t in 0..steps {
        energies.clear();
        let mut accepted = 0usize;
        for tr in traces.iter().filter(|tr| tr.len() > t) {
            energies.push(tr[t].0);
            accepted += usize::from(tr[t].1);
        }
        let n = energies.len();
        let mean = energies.iter().map(|e| f64::from(*e)).sum::<f64>() / n as f64;
        energies.sort_by(f32::total_cmp);
        let median = if n % 2 == 1 {
            energies[n / 2]
        } else {
            (energies[n / 2 - 1] + energies[n / 2]) / 2.0
        };
        step.push(t as i32);
        phase.push(if t < mala_steps { "langevin" } else { "adam" });
        proposals.push(n as i32);
        mean_e.push(mean as f32);
        median_e.push(median);
        rate.push(accepted as f32 / n as f32);
    }
    let rows = step.len();
    RecordBatch::try_new(
        SchemaSet::shipped_arrow("synthesis_log", &[]),
        vec![
            Arc::new(arrow_array::Int32Array::from(vec![shard as i32; rows])),
            Arc::new(arrow_array::Int32Array::from(step)),
            Arc::new(arrow_array::StringArray::from(phase)),
            Arc::new(arrow_array::Int32Array::from(proposals)),
            Arc::new(Float32Array::from(mean_e)),
            Arc::new(Float32Array::from(median_e)),
            Arc::new(Float32Array::from(rate)),
        ],
    )
    .map_err(StageError::batch("synthesis_log"))
}

fn grasp_batch(
    rows: &[GraspRow],
    placements: &[PlacementRow],
    hand: &HandModel,
    n_dof: usize,
    n_kp: usize,
    cpo: usize,
) -> Result<RecordBatch, StageError> {
    let flat = |f: &dyn Fn(&GraspRow) -> Vec<f32>| rows.iter().flat_map(f).collect::<Vec<f32>>();
    let n_objects = |r: &GraspRow| placements[r.placement].bodies.len();
    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.grasp_id).collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            rows.iter()
                .map(|r| placements[r.placement].id)
                .collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| placements[r.placement].combo.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            rows.iter().map(|r| n_objects(r) as i32).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(
            rows.iter()
                .map(|r| placements[r.placement].split.as_str())
                .collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            rows.iter().map(|r| r.proposal as i32).collect::<Vec<_>>(),
        )),
        Arc::new(StringArray::from(vec![hand.name.as_str(); rows.len()])),
        Arc::new(StringArray::from(vec![
            hand.content_hash().as_str();
            rows.len()
        ])),
        Arc::new(vector_column(
            flat(&|r| r.state[..3].iter().map(|v| *v as f32).collect()),
            3,
        )),
        Arc::new(vector_column(
            flat(&|r| r.state[3..9].iter().map(|v| *v as f32).collect()),
            6,
        )),
        Arc::new(vector_column(
            flat(&|r| r.state[9..].iter().map(|v| *v as f32).collect()),
            n_dof.max(1),
        )),
        Arc::new(vector_column(
            flat(&|r| r.keypoints.iter().map(|v| *v as f32).collect()),
            n_kp.max(1),
        )),
        Arc::new(int32_vector_column(
            rows.iter().flat_map(|r| r.contacts.clone()).collect(),
            cpo,
        )),
    ];
    let terms: Vec<(Terms, usize)> = rows.iter().map(|r| (r.terms, n_objects(r))).collect();
    columns.extend(term_columns(&terms));
    columns.extend::<[ArrayRef; 3]>([
        Arc::new(Int32Array::from(
            rows.iter().map(|r| r.steps as i32).collect::<Vec<_>>(),
        )),
        Arc::new(Int32Array::from(
            rows.iter()
                .map(|r| r.accepted_steps as i32)
                .collect::<Vec<_>>(),
        )),
        Arc::new(UInt64Array::from(
            rows.iter().map(|r| r.seed).collect::<Vec<_>>(),
        )),
    ]);
    let schema = SchemaSet::shipped_arrow(
        "grasps",
        &[
            ("q", n_dof.max(1)),
            ("keypoints", n_kp.max(1)),
            ("contacts", cpo),
        ],
    );
    RecordBatch::try_new(schema, columns).map_err(StageError::batch("grasps"))
}

/// Stage kind `filter`.
pub struct FilterStage;

impl Stage for FilterStage {
    type Params = Thresholds;
    const KIND: &'static str = "filter";
    // 2: reject_reason is the criterion's name alone (was "fc 0.734 > 0.25").
    const CODE_VERSION: u32 = 2;
    const ABOUT: &'static str =
        "marks grasps accepted or rejected by thresholds on their energy terms";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![InputSlot {
            name: "grasps",
            schema: Some("grasps"),
            required: true,
        }]
    }

    fn outputs(&self, _: &Thresholds) -> Vec<OutputDecl> {
        vec![OutputDecl::new("filtered", "filtered_grasps")]
    }

    fn check(&self, p: &Thresholds) -> Result<(), ParamError> {
        p.validate().map_err(|(f, m)| ParamError::new(f, m))
    }

    fn run_shard(&self, p: &Thresholds, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let input = ctx.input("grasps")?;
        let range = ctx.shard.rows_of(input.rows);
        let schema = SchemaSet::builtin()
            .get("filtered_grasps")
            .expect("shipped schema")
            .clone();
        for b in input.read_rows(range)? {
            let f32col = |name: &str| -> Result<Float32Array, StageError> {
                b.column_by_name(name)
                    .and_then(|c| c.as_any().downcast_ref::<Float32Array>().cloned())
                    .ok_or_else(|| StageError::column("grasps", name, "Float32"))
            };
            let (fc, contact, pen, table, spen, joints) = (
                f32col("e_fc")?,
                f32col("contact_mm")?,
                f32col("pen_mm")?,
                f32col("table_mm")?,
                f32col("e_spen")?,
                f32col("e_joints")?,
            );
            let mut accepted = Vec::with_capacity(b.num_rows());
            let mut reasons = Vec::with_capacity(b.num_rows());
            for i in 0..b.num_rows() {
                let m = Measures {
                    fc_max: f64::from(fc.value(i)),
                    contact_mm: f64::from(contact.value(i)),
                    pen_mm: f64::from(pen.value(i)),
                    table_mm: f64::from(table.value(i)),
                    spen_mm: f64::from(spen.value(i)) * 1000.0,
                    joints: f64::from(joints.value(i)),
                };
                let r = p.judge(&m);
                accepted.push(r.is_none());
                reasons.push(r.map_or("", |c| c.name()));
            }
            // The grasps columns of the input (a derived table's own columns are left out),
            // then the verdict.
            let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.columns.len());
            let mut fields: Vec<arrow_schema::FieldRef> = Vec::with_capacity(cols.capacity());
            for c in &schema.columns[..schema.columns.len() - 2] {
                let (i, f) = b
                    .schema()
                    .column_with_name(&c.name)
                    .map(|(i, f)| (i, f.clone()))
                    .ok_or_else(|| StageError::column("grasps", &c.name, &c.ty.to_string()))?;
                cols.push(b.column(i).clone());
                fields.push(Arc::new(f));
            }
            cols.push(Arc::new(BooleanArray::from(accepted)));
            cols.push(Arc::new(StringArray::from(reasons)));
            let extra = schema.arrow_schema(&BTreeMap::new());
            let k = extra.fields().len();
            fields.push(extra.fields()[k - 2].clone());
            fields.push(extra.fields()[k - 1].clone());
            let out = RecordBatch::try_new(Arc::new(arrow_schema::Schema::new(fields)), cols)
                .map_err(StageError::batch("filtered"))?;
            ctx.write("filtered", &out)?;
        }
        Ok(())
    }
}
