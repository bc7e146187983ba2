//! Stage kind `synthesize`: every proposal of every placement, optimised — a fixed number
//! per placement, or (`accepted_per_combo`) as many as it takes to reach a target of
//! accepted grasps per combination (`target`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array, Int32Array, RecordBatch, StringArray, UInt64Array};
use rayon::prelude::*;

use super::super::init::initial_proposal;
use super::super::mala::{Proposal, optimize};
use super::SynthParams;
use super::params::{CODE_VERSION, check_names, check_params, placements_matching};
use super::target::{self, Previous};
use crate::energy::{Evaluator, Terms, term_columns};
use crate::hand::HandModel;
use crate::math::{Rng, content_id};
use crate::object::{MAX_OBJECTS, PlacementRow, StoredObject, load_object_defs};
use crate::pipeline::{InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError};
use crate::scene::{HandSetup, Scene, hand_files, placement_scene};
use crate::store::{SchemaSet, int32_vector_column, vector_column};

/// Stage kind `synthesize`.
pub struct SynthesizeStage;

fn placements_in(ctx: &ShardContext<'_>, p: &SynthParams) -> Result<Vec<PlacementRow>, StageError> {
    let input = ctx.input("placements")?;
    if input.rows == 0 {
        return Err(StageError::EmptyInput {
            slot: "placements".into(),
            table: input.dir.clone(),
            consequence: "nothing to synthesize",
        });
    }
    if !(p.combos.is_empty() && p.splits.is_empty() && p.n_objects.is_empty()) {
        check_names(&input.read_all()?, p)?;
    }
    let range = ctx.shard.rows_of(input.rows);
    placements_matching(&input.read_rows(range)?, p)
}

/// The energy trace of one proposal: per step, the energy and whether the step was taken.
type Trace = Vec<(f32, bool)>;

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
    const CODE_VERSION: u32 = CODE_VERSION;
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
        if ctx.cancelled() {
            return Err(StageError::Cancelled);
        }
        let shape = Shape::of(&hand, p);
        let work = Work {
            hand: &hand,
            scenes: &scenes,
            placements: &placements,
            p,
            shape,
        };
        let (batch, traces) = match p.accepted_per_combo {
            None => {
                let jobs: Vec<(usize, usize)> = (0..placements.len())
                    .flat_map(|i| (0..p.proposals).map(move |k| (i, k)))
                    .collect();
                let (rows, traces) = work.optimise(ctx, &jobs);
                (work.batch(&rows)?, traces)
            }
            Some(target) => until_target(ctx, &work, target)?,
        };
        {
            let w = ctx.writer("grasps")?;
            w.set_vector_len("q", shape.n_dof);
            w.set_vector_len("keypoints", shape.n_kp);
            w.set_vector_len("contacts", shape.cpo);
        }
        ctx.write("grasps", &batch)?;
        if p.log {
            let log = synthesis_log(&traces, p.mala_steps, ctx.shard.index)?;
            ctx.write("synthesis_log", &log)?;
        }
        Ok(())
    }
}

/// The vector lengths of a grasps row.
#[derive(Debug, Clone, Copy)]
struct Shape {
    n_dof: usize,
    n_kp: usize,
    cpo: usize,
}

impl Shape {
    fn of(hand: &HandSetup, p: &SynthParams) -> Shape {
        Shape {
            n_dof: hand.model.dofs.len(),
            n_kp: 3 * hand.keypoints.len(),
            cpo: MAX_OBJECTS * p.contacts_per_object,
        }
    }
}

/// What a shard optimises proposals for: the hand, its placements and their scenes.
struct Work<'a> {
    hand: &'a HandSetup,
    scenes: &'a [Scene],
    placements: &'a [PlacementRow],
    p: &'a SynthParams,
    shape: Shape,
}

impl Work<'_> {
    /// Optimises proposal `k` of placement `i` for every `(i, k)` of `jobs`, in parallel;
    /// the rows and the energy traces, in `jobs` order.
    fn optimise(
        &self,
        ctx: &ShardContext<'_>,
        jobs: &[(usize, usize)],
    ) -> (Vec<GraspRow>, Vec<Trace>) {
        let seeds: Vec<(u64, u64)> = jobs
            .iter()
            .map(|&(i, k)| {
                // The random stream of proposal k of a placement (already distinct per
                // stage through the stage seed); the id adds the stage id, so two
                // synthesize stages in one dataset (a sweep) never share an id.
                let item = format!("{}/{}/{k}", ctx.pipeline_seed, self.placements[i].id);
                let seed = ctx.item_seed(content_id("grasp", &item));
                let id = content_id("grasp", &format!("{}/{item}", ctx.stage_id));
                (id, seed)
            })
            .collect();
        let p = self.p;
        jobs.par_iter()
            .zip(seeds.par_iter())
            .with_max_len(1)
            .map(|(&(i, k), &(id, seed))| {
                let (mut prop, kp) = synthesize_one(self.hand, &self.scenes[i], p, seed);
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
            .unzip()
    }

    /// The grasps batch of `rows`.
    fn batch(&self, rows: &[GraspRow]) -> Result<RecordBatch, StageError> {
        let s = self.shape;
        grasp_batch(
            rows,
            self.placements,
            &self.hand.model,
            s.n_dof,
            s.n_kp,
            s.cpo,
        )
    }
}

/// Where a kept row comes from: a batch of the previous output, or one computed here.
#[derive(Debug, Clone, Copy)]
enum Source {
    Previous(usize, usize),
    Computed(usize, usize),
}

/// `synthesize` towards `target` accepted grasps per combination (see `target`): rounds of
/// proposals per placement until each reaches its quota, rows of the previous output reused
/// where they are the same proposals, and each placement's rows cut at the shortest prefix
/// that reaches its quota. Progress: accepted grasps of this shard against its quotas.
fn until_target(
    ctx: &ShardContext<'_>,
    work: &Work<'_>,
    target: usize,
) -> Result<(RecordBatch, Vec<Trace>), StageError> {
    let p = work.p;
    let n = work.placements.len();
    let quota = target::quotas(ctx, p, work.placements, target)?;
    let thresholds = p.accept.unwrap_or_default();
    // Every kept row ends up in one batch of the computed rows' schema; previous rows are
    // only taken when theirs is the same.
    let empty = work.batch(&[])?;
    let same_types = |b: &RecordBatch| {
        b.schema().fields().iter().map(|f| f.data_type()).eq(empty
            .schema()
            .fields()
            .iter()
            .map(|f| f.data_type()))
    };
    let previous: Option<Previous> =
        target::previous(ctx, p)?.filter(|prev| prev.batches.iter().all(same_types));
    let mut verdicts: Vec<Vec<bool>> = vec![Vec::new(); n];
    let mut sources: Vec<Vec<Source>> = vec![Vec::new(); n];
    let mut traces: Vec<Vec<Trace>> = vec![Vec::new(); n];
    // The previous rows of each placement, in proposal order, as far as they go and no
    // further than its quota needs.
    if let Some(prev) = &previous {
        let mut judged: BTreeMap<usize, Vec<bool>> = BTreeMap::new();
        for (i, pl) in work.placements.iter().enumerate() {
            let mut accepted = 0;
            for k in 0..p.proposals {
                if accepted >= quota[i] {
                    break;
                }
                let Some(&(b, r)) = prev.rows.get(&(pl.id, k as i32)) else {
                    break;
                };
                let ok = match judged.entry(b) {
                    std::collections::btree_map::Entry::Occupied(e) => e.get()[r],
                    std::collections::btree_map::Entry::Vacant(e) => {
                        e.insert(target::accepted_rows(&prev.batches[b], &thresholds)?)[r]
                    }
                };
                accepted += usize::from(ok);
                verdicts[i].push(ok);
                sources[i].push(Source::Previous(b, r));
                traces[i].push(Vec::new());
            }
        }
    }
    let total_quota: usize = quota.iter().sum();
    let accepted_of = |v: &[Vec<bool>]| -> usize {
        v.iter()
            .zip(&quota)
            .map(|(v, q)| v.iter().filter(|x| **x).count().min(*q))
            .sum()
    };
    let mut computed: Vec<RecordBatch> = Vec::new();
    let reused: usize = verdicts.iter().map(Vec::len).sum();
    let mut optimised = 0usize;
    loop {
        let mut jobs = Vec::new();
        for i in 0..n {
            let done = verdicts[i].len();
            let accepted = verdicts[i].iter().filter(|v| **v).count();
            let more = target::next_round(done, accepted, quota[i], p.proposals);
            jobs.extend((done..done + more).map(|k| (i, k)));
        }
        if jobs.is_empty() {
            break;
        }
        if ctx.cancelled() {
            return Err(StageError::Cancelled);
        }
        let (rows, round_traces) = work.optimise(ctx, &jobs);
        optimised += rows.len();
        let batch = work.batch(&rows)?;
        let ok = target::accepted_rows(&batch, &thresholds)?;
        let bi = computed.len();
        for (r, ((&(i, _), trace), ok)) in jobs.iter().zip(round_traces).zip(ok).enumerate() {
            verdicts[i].push(ok);
            sources[i].push(Source::Computed(bi, r));
            traces[i].push(trace);
        }
        computed.push(batch);
        ctx.progress(
            accepted_of(&verdicts) as u64,
            total_quota as u64,
            format!("accepted, {optimised} proposals optimised"),
        );
    }
    ctx.progress(
        accepted_of(&verdicts) as u64,
        total_quota as u64,
        format!("accepted; {optimised} proposals optimised, {reused} reused"),
    );
    // Each placement's rows: the shortest prefix that reaches its quota, gathered into one
    // batch (source 0 is the empty batch, which sets the schema; then the computed
    // batches, then the previous ones).
    let previous_batches: &[RecordBatch] = previous.as_ref().map_or(&[], |p| &p.batches);
    let mut all: Vec<&RecordBatch> = vec![&empty];
    all.extend(computed.iter());
    all.extend(previous_batches.iter());
    let mut indices = Vec::new();
    let mut kept_traces = Vec::new();
    for i in 0..n {
        let keep = target::prefix_reaching(&verdicts[i], quota[i]);
        for (src, trace) in sources[i][..keep].iter().zip(&mut traces[i]) {
            indices.push(match *src {
                Source::Computed(b, r) => (1 + b, r),
                Source::Previous(b, r) => (1 + computed.len() + b, r),
            });
            kept_traces.push(std::mem::take(trace));
        }
    }
    let batch = arrow_select::interleave::interleave_record_batch(&all, &indices)
        .map_err(StageError::batch("grasps"))?;
    Ok((batch, kept_traces))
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
