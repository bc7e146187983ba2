//! Stage kinds `perturb` and `refine`: a grasps table (any table with the grasps columns:
//! synthesized, filtered, generated, derived) in, a `derived_grasps` table out, with the
//! grasps columns recomputed at the new states, the parent's id and a source. `metrics`,
//! `filter` and `rollout` read the output as they read synthesized grasps.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Int32Array, StringArray, UInt64Array,
};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{Perturbation, RefineOptions, perturb, refine};
use crate::energy::{EnergyOptions, Evaluator, Terms, select_contacts, term_columns};
use crate::math::{Rng, content_id};
use crate::object::{MAX_OBJECTS, StoredObject, load_object_defs, load_placements};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, column,
};
use crate::scene::{
    DEFAULT_CONTACTS_PER_LINK, DEFAULT_OBJECT_POINTS, DEFAULT_PEN_POINTS, HandSetup, Scene,
    decode_grasp_states, grasp_scene_inputs, grasp_scenes, hand_files, synthesis_hand,
};
use crate::store::{SchemaSet, vector_column};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(PerturbStage).register(RefineStage);
}

/// The hand and point counts both stages share (those of `synthesize` by default, so the
/// stored contact indices name the same candidates).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandParams {
    /// `"shadow"` or a URDF path, as in `synthesize`.
    pub hand: String,
    /// Hand penetration points.
    pub pen_points: usize,
    /// Object surface points tested against the hand.
    pub object_points: usize,
    /// Contact candidates per link (as the grasps were synthesized with).
    pub contacts_per_link: usize,
}

impl Default for HandParams {
    fn default() -> Self {
        HandParams {
            hand: "shadow".into(),
            pen_points: DEFAULT_PEN_POINTS,
            object_points: DEFAULT_OBJECT_POINTS,
            contacts_per_link: DEFAULT_CONTACTS_PER_LINK,
        }
    }
}

impl HandParams {
    /// Checks the point counts and that the hand loads.
    pub fn check(&self) -> Result<(), ParamError> {
        ParamError::check_count("pen_points", self.pen_points, 10, 20_000)?;
        ParamError::check_count("object_points", self.object_points, 1, 4096)?;
        ParamError::check_count("contacts_per_link", self.contacts_per_link, 1, 64)?;
        synthesis_hand(&self.hand)
            .map(|_| ())
            .map_err(|e| ParamError::new("hand", e.to_string()))
    }
}

/// Parameters of `perturb`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PerturbParams {
    /// The hand and its point sets.
    #[serde(flatten)]
    pub hand: HandParams,
    /// How far.
    #[serde(flatten)]
    pub by: Perturbation,
    /// Only the grasps the filter accepted, when the input has a verdict.
    pub accepted_only: bool,
    /// The `source` column.
    pub source: String,
}

impl Default for PerturbParams {
    fn default() -> Self {
        PerturbParams {
            hand: HandParams::default(),
            by: Perturbation::default(),
            accepted_only: true,
            source: "perturbed".into(),
        }
    }
}

/// Parameters of `refine`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineParams {
    /// The hand and its point sets.
    #[serde(flatten)]
    pub hand: HandParams,
    /// The optimisation.
    #[serde(flatten)]
    pub refine: RefineOptions,
    /// Only the grasps the filter accepted, when the input has a verdict.
    pub accepted_only: bool,
    /// The `source` column.
    pub source: String,
}

impl Default for RefineParams {
    fn default() -> Self {
        RefineParams {
            hand: HandParams::default(),
            refine: RefineOptions::default(),
            accepted_only: false,
            source: "refined".into(),
        }
    }
}

/// Checks refinement settings; `prefix` is put before each field's name in an error (for
/// settings nested in another stage's parameters, e.g. `"refinement."`).
pub fn check_refine_options(r: &RefineOptions, prefix: &str) -> Result<(), ParamError> {
    let name = |field: &str| format!("{prefix}{field}");
    ParamError::check_count(&name("iterations"), r.iterations, 0, 100_000)?;
    ParamError::check_closed(&name("step_m"), r.step_m, 0.0, 0.05)?;
    ParamError::check_closed(&name("step_rad"), r.step_rad, 0.0, 0.5)?;
    ParamError::check_closed(&name("step_joints_rad"), r.step_joints_rad, 0.0, 0.5)?;
    ParamError::check_closed(&name("tau_start_mm"), r.tau_start_mm, 0.0, 50.0)?;
    ParamError::check_closed(&name("tau_end_mm"), r.tau_end_mm, 0.0, 50.0)?;
    for (field, v) in [
        ("contact_weight", r.contact_weight),
        ("pen_weight", r.pen_weight),
        ("table_weight", r.table_weight),
        ("spen_weight", r.spen_weight),
        ("joints_weight", r.joints_weight),
        ("fc_weight", r.fc_weight),
        ("fc_dis_weight", r.fc_dis_weight),
    ] {
        ParamError::check_closed(&name(field), v, 0.0, 1e7)?;
    }
    ParamError::check_count(&name("fc_contacts"), r.fc_contacts, 1, 8)?;
    ParamError::check_closed(&name("spen_distance"), r.spen_distance, 0.0, 0.05)
}

fn check_source(s: &str) -> Result<(), ParamError> {
    if s.trim().is_empty() {
        return Err(ParamError::new("source", "must not be empty"));
    }
    Ok(())
}

/// Stage kind `perturb`.
pub struct PerturbStage;

impl Stage for PerturbStage {
    type Params = PerturbParams;
    const KIND: &'static str = "perturb";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "grasps moved by a fixed distance and angle in random directions (test input for refine)";

    fn inputs(&self) -> Vec<InputSlot> {
        grasp_scene_inputs()
    }

    fn outputs(&self, _: &PerturbParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("perturbed", "derived_grasps")]
    }

    fn check(&self, p: &PerturbParams) -> Result<(), ParamError> {
        p.hand.check()?;
        ParamError::check_closed("pos_mm", p.by.pos_mm, 0.0, 1000.0)?;
        ParamError::check_closed("rot_deg", p.by.rot_deg, 0.0, 180.0)?;
        ParamError::check_closed("joints_rad", p.by.joints_rad, 0.0, 3.2)?;
        check_source(&p.source)
    }

    fn external_files(&self, p: &PerturbParams) -> Vec<PathBuf> {
        hand_files(&p.hand.hand)
    }

    fn run_shard(&self, p: &PerturbParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let by = p.by;
        let stage_id = ctx.stage_id.to_string();
        let seeds = |ctx: &ShardContext<'_>, parents: &[u64]| -> Vec<u64> {
            parents.iter().map(|&id| ctx.item_seed(id)).collect()
        };
        derive(
            ctx,
            "perturbed",
            &p.hand,
            p.accepted_only,
            &p.source,
            0,
            &stage_id,
            seeds,
            &|hand, _scene, state, seed| {
                let limits: Vec<(f64, f64)> =
                    hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
                perturb(state, &by, &limits, &mut Rng::new(seed))
            },
        )
    }
}

/// Stage kind `refine`.
pub struct RefineStage;

impl Stage for RefineStage {
    type Params = RefineParams;
    const KIND: &'static str = "refine";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "grasp refinement (Eq. 3): penetration out, near fingers onto the surface, tau 2 -> 1 mm";

    fn inputs(&self) -> Vec<InputSlot> {
        grasp_scene_inputs()
    }

    fn outputs(&self, _: &RefineParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("refined", "derived_grasps")]
    }

    fn check(&self, p: &RefineParams) -> Result<(), ParamError> {
        p.hand.check()?;
        check_refine_options(&p.refine, "")?;
        check_source(&p.source)
    }

    fn external_files(&self, p: &RefineParams) -> Vec<PathBuf> {
        hand_files(&p.hand.hand)
    }

    fn run_shard(&self, p: &RefineParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let opts = p.refine;
        let stage_id = ctx.stage_id.to_string();
        derive(
            ctx,
            "refined",
            &p.hand,
            p.accepted_only,
            &p.source,
            opts.iterations,
            &stage_id,
            |_, parents| vec![0; parents.len()],
            &|hand, scene, state, _| refine(hand, scene, state, &opts).state,
        )
    }
}

/// How a derived state is made from (hand, scene, parent state, seed).
type Make<'a> = dyn Fn(&HandSetup, &Scene, &[f64], u64) -> Vec<f64> + Sync + 'a;

/// One derived grasp before it becomes columns.
pub struct Derived {
    /// The hand state `[p, rot6d, q]`.
    pub state: Vec<f64>,
    /// Its keypoints (x y z each).
    pub keypoints: Vec<f64>,
    /// The energy terms.
    pub terms: Terms,
    /// Contact indices per object slot (-1 unused), `per_slot * MAX_OBJECTS`.
    pub contacts: Vec<i32>,
    /// Objects in the scene.
    pub n_objects: usize,
}

/// Makes one derived row per (kept) input grasp with `make(hand, scene, state, seed)`, and
/// writes them with the grasps columns recomputed at the new states.
#[allow(clippy::too_many_arguments)]
fn derive(
    ctx: &mut ShardContext<'_>,
    output: &str,
    hp: &HandParams,
    accepted_only: bool,
    source: &str,
    steps: usize,
    stage_id: &str,
    seeds: impl Fn(&ShardContext<'_>, &[u64]) -> Vec<u64>,
    make: &Make<'_>,
) -> Result<(), StageError> {
    let objects: BTreeMap<u64, StoredObject> =
        load_object_defs(ctx, "objects")?.into_iter().collect();
    let placements = load_placements(ctx, "placements")?;
    let hand = HandSetup::shared(&hp.hand, hp.pen_points, hp.contacts_per_link)?;
    let input = ctx.input("grasps")?;
    let table = input.table.clone();
    let range = ctx.shard.rows_of(input.rows);
    let batches: Vec<RecordBatch> = input
        .read_rows(range)?
        .into_iter()
        .map(|b| keep_accepted(b, accepted_only))
        .collect::<Result<_, _>>()?;
    let scenes = grasp_scenes(&batches, &placements, &objects, hp.object_points)?;
    let rescore = EnergyOptions::default();
    let n_cand = hand.contacts.len();
    for b in batches.iter().filter(|b| b.num_rows() > 0) {
        if ctx.cancelled() {
            return Err(StageError::Cancelled);
        }
        let states = decode_grasp_states(b, &hand.model, &table)?;
        let pids = column::<UInt64Array>(b, "placement_id")?;
        let parents = column::<UInt64Array>(b, "grasp_id")?.values().to_vec();
        let contacts = column::<FixedSizeListArray>(b, "contacts")?;
        let per_slot = contacts.value_length() as usize / MAX_OBJECTS;
        let cvals = contacts
            .values()
            .as_any()
            .downcast_ref::<Int32Array>()
            .ok_or_else(|| StageError::column("grasps", "contacts", "FixedSizeList<Int32>"))?
            .values()
            .to_vec();
        let row_seeds = seeds(ctx, &parents);
        let rows: Vec<Derived> = (0..b.num_rows())
            .into_par_iter()
            .with_max_len(1)
            .map(|i| {
                let scene = &scenes[&pids.value(i)];
                let state = make(&hand, scene, &states[i], row_seeds[i]);
                let k = scene.bodies.len();
                let stored = &cvals[i * per_slot * MAX_OBJECTS..(i + 1) * per_slot * MAX_OBJECTS];
                let (terms, kp, chosen) =
                    score(&hand, scene, &state, stored, per_slot, n_cand, k, rescore);
                Derived {
                    state,
                    keypoints: kp,
                    terms,
                    contacts: chosen,
                    n_objects: k,
                }
            })
            .collect();
        let mut out = state_columns(&hand, &rows, per_slot, steps);
        out.insert(
            "grasp_id",
            Arc::new(UInt64Array::from(
                parents
                    .iter()
                    .map(|p| content_id("grasp", &format!("{stage_id}/{p}")))
                    .collect::<Vec<_>>(),
            )),
        );
        let n_dof = hand.model.dofs.len();
        let n_kp = 3 * hand.keypoints.len();
        let n = rows.len();
        out.insert("parent_grasp_id", Arc::new(UInt64Array::from(parents)));
        out.insert("source", Arc::new(StringArray::from(vec![source; n])));
        let lens = [
            ("q", n_dof.max(1)),
            ("keypoints", n_kp.max(1)),
            ("contacts", per_slot * MAX_OBJECTS),
        ];
        let schema = SchemaSet::shipped_arrow("derived_grasps", &lens);
        let columns = schema
            .fields()
            .iter()
            .map(|f| match out.remove(f.name().as_str()) {
                Some(c) => Ok(c),
                // Passed through: placement, combination, split, proposal, hand, seed.
                None => b
                    .column_by_name(f.name())
                    .cloned()
                    .ok_or_else(|| StageError::column("grasps", f.name(), "its schema's type")),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let batch = RecordBatch::try_new(schema, columns).map_err(StageError::batch("grasps"))?;
        {
            let w = ctx.writer(output)?;
            for (name, len) in lens {
                w.set_vector_len(name, len);
            }
        }
        ctx.write(output, &batch)?;
    }
    Ok(())
}

/// The columns of `grasps` that follow from the states: pose, joints, keypoints, contacts,
/// the energy terms, `steps` (as given) and `accepted_steps` (0).
pub fn state_columns(
    hand: &HandSetup,
    rows: &[Derived],
    per_slot: usize,
    steps: usize,
) -> BTreeMap<&'static str, ArrayRef> {
    let mut out: BTreeMap<&'static str, ArrayRef> = BTreeMap::new();
    let n_dof = hand.model.dofs.len();
    let n_kp = 3 * hand.keypoints.len();
    let flat = |a: usize, z: usize| -> Vec<f32> {
        rows.iter()
            .flat_map(|r| r.state[a..z].iter().map(|v| *v as f32))
            .collect()
    };
    out.insert("wrist_pos", Arc::new(vector_column(flat(0, 3), 3)));
    out.insert("wrist_rot", Arc::new(vector_column(flat(3, 9), 6)));
    out.insert(
        "q",
        Arc::new(vector_column(flat(9, 9 + n_dof), n_dof.max(1))),
    );
    out.insert(
        "keypoints",
        Arc::new(vector_column(
            rows.iter()
                .flat_map(|r| r.keypoints.iter().map(|v| *v as f32))
                .collect(),
            n_kp.max(1),
        )),
    );
    out.insert(
        "contacts",
        Arc::new(crate::store::int32_vector_column(
            rows.iter().flat_map(|r| r.contacts.clone()).collect(),
            per_slot * MAX_OBJECTS,
        )),
    );
    let terms: Vec<(Terms, usize)> = rows.iter().map(|r| (r.terms, r.n_objects)).collect();
    for (name, col) in [
        "energy",
        "e_fc",
        "e_fc_objects",
        "e_dis",
        "e_pen",
        "e_table",
        "e_spen",
        "e_joints",
        "pen_mm",
        "table_mm",
        "contact_mm",
    ]
    .into_iter()
    .zip(term_columns(&terms))
    {
        out.insert(name, col);
    }
    let n = rows.len();
    out.insert("steps", Arc::new(Int32Array::from(vec![steps as i32; n])));
    out.insert("accepted_steps", Arc::new(Int32Array::from(vec![0; n])));
    out
}

/// The rows of `b` the filter accepted when `accepted_only` and `b` has a verdict.
fn keep_accepted(b: RecordBatch, accepted_only: bool) -> Result<RecordBatch, StageError> {
    let Some(acc) = b
        .column_by_name("accepted")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
        .filter(|_| accepted_only)
    else {
        return Ok(b);
    };
    let mask: BooleanArray = (0..acc.len())
        .map(|i| Some(acc.is_valid(i) && acc.value(i)))
        .collect();
    arrow_select::filter::filter_record_batch(&b, &mask).map_err(StageError::batch("grasps"))
}

/// The synthesis energy (Eq. 1, default weights) at `state` with the stored contacts (the
/// best candidates for the pose where a slot has none), its keypoints and the contacts used.
#[allow(clippy::too_many_arguments)]
pub fn score(
    hand: &HandSetup,
    scene: &Scene,
    state: &[f64],
    stored: &[i32],
    per_slot: usize,
    n_cand: usize,
    k: usize,
    opts: EnergyOptions,
) -> (Terms, Vec<f64>, Vec<i32>) {
    let mut eval = Evaluator::new(hand, scene, opts);
    let used = &stored[..k * per_slot];
    let valid = used.iter().all(|&c| c >= 0 && (c as usize) < n_cand);
    let contacts: Vec<u16> = if valid {
        used.iter().map(|&c| c as u16).collect()
    } else {
        let mut contacts = vec![0; k * per_slot];
        let mut grad = vec![0.0; state.len()];
        let mut terms = eval.evaluate(state, &contacts, Some(&mut grad));
        select_contacts(
            &mut eval,
            state,
            &mut contacts,
            &mut terms,
            &mut grad,
            k,
            n_cand,
        );
        contacts
    };
    let terms = eval.evaluate(state, &contacts, None);
    let kp = eval.keypoints().iter().flatten().copied().collect();
    let mut chosen = vec![-1i32; per_slot * MAX_OBJECTS];
    for (c, v) in contacts.iter().enumerate() {
        chosen[c] = i32::from(*v);
    }
    (terms, kp, chosen)
}
