//! Stage kind `generate`: grasps sampled from a model table per placement, through IK and
//! (optionally) refinement, as a grasps-shaped `generated_grasps` table scored with the
//! energy of Eq. (1).

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{BooleanArray, Float32Array, StringArray, UInt64Array};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::common::{GeneratorError, check_splits, object_clouds, posed_clouds, read_model_table};
use crate::generate::data::{Output, condition};
use crate::generate::train::{Generator, SampleOptions};
use crate::math::content_id;
use crate::object::{MAX_OBJECTS, PlacementRow, load_placements};
use crate::pipeline::{InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError};
use crate::refine::HandParams;
use crate::store::SchemaSet;

/// Parameters of `generate`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GenerateParams {
    /// The hand and its point sets (must be the hand the model was trained on).
    #[serde(flatten)]
    pub hand: HandParams,
    /// Placements of these splits.
    pub splits: Vec<String>,
    /// Only these combinations (object names joined by '+'), when given.
    pub combos: Option<Vec<String>>,
    /// At most this many placements per combination (in placement order), when given.
    pub max_per_combo: Option<usize>,
    /// Grasps sampled per placement.
    pub per_placement: usize,
    /// The sampler.
    #[serde(flatten)]
    pub sample: SampleOptions,
    /// Refine each grasp after IK (Eq. 3); false is Table IIa's "w/o refinement".
    pub refine: bool,
    /// The refinement's settings (a table, the `refine` stage's parameters; its defaults,
    /// the paper's tau 2 -> 1 mm over 30 iterations, when left out). The paper's schedule
    /// assumes a generator within 1 mm of a grasp; one a few millimetres off needs a wider
    /// start (see `pipelines/generator.toml`).
    pub refinement: crate::refine::RefineOptions,
    /// The `source` column.
    pub source: String,
}

impl Default for GenerateParams {
    fn default() -> Self {
        GenerateParams {
            hand: HandParams::default(),
            splits: vec!["test_placement".into()],
            combos: None,
            max_per_combo: None,
            per_placement: 16,
            sample: SampleOptions::default(),
            refine: true,
            refinement: crate::refine::RefineOptions::default(),
            source: "generated".into(),
        }
    }
}

/// Stage kind `generate`.
pub struct GenerateStage;

impl Stage for GenerateStage {
    type Params = GenerateParams;
    const KIND: &'static str = "generate";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "grasps sampled from a trained generator per placement: denoise, IK, refine (Eq. 3)";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("model", "generator_model"),
            InputSlot::required("placements", "placements"),
            InputSlot::required("objects", "objects"),
            InputSlot::required("object_points", "object_points"),
        ]
    }

    fn outputs(&self, _: &GenerateParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("generated", "generated_grasps")]
    }

    fn check(&self, p: &GenerateParams) -> Result<(), ParamError> {
        p.hand.check()?;
        check_splits(&p.splits)?;
        if p.max_per_combo == Some(0) {
            return Err(ParamError::new(
                "max_per_combo",
                "must be at least 1 (leave it out for every placement)",
            ));
        }
        ParamError::check_count("per_placement", p.per_placement, 1, 1_000_000)?;
        ParamError::check_count("sampling_steps", p.sample.sampling_steps, 1, 10_000)?;
        ParamError::check_closed("eta", p.sample.eta, 0.0, 1.0)?;
        ParamError::check_count("sample_batch", p.sample.sample_batch, 1, 65_536)?;
        crate::refine::check_refine_options(&p.refinement, "refinement.")?;
        if p.source.trim().is_empty() {
            return Err(ParamError::new("source", "must not be empty"));
        }
        Ok(())
    }

    fn external_files(&self, p: &GenerateParams) -> Vec<std::path::PathBuf> {
        crate::scene::hand_files(&p.hand.hand)
    }

    fn run_shard(&self, p: &GenerateParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let model_input = ctx.input("model")?;
        let model_table = model_input.table.clone();
        let (cfg, _, tensors) = read_model_table(&model_input.read_all()?, &model_table)?;
        let hand = crate::scene::HandSetup::shared(
            &p.hand.hand,
            p.hand.pen_points,
            p.hand.contacts_per_link,
        )?;
        let hash = hand.model.content_hash();
        if cfg.hand != hand.model.name || cfg.hand_hash != hash {
            return Err(StageError::area(GeneratorError::OtherHand {
                table: model_table,
                model_hand: cfg.hand.clone(),
                model_hash: cfg.hand_hash.clone(),
                hand: hand.model.name.clone(),
                hash: hash.clone(),
            }));
        }
        let norm_dim = match cfg.norm.output {
            Output::Keypoints => 3 * hand.keypoints.len(),
            Output::Joints => 9 + hand.model.dofs.len(),
        };
        if cfg.norm.dim() != norm_dim {
            return Err(StageError::area(GeneratorError::ModelTable {
                table: model_table,
                message: format!(
                    "the model generates {} values per grasp, the hand needs {norm_dim}",
                    cfg.norm.dim()
                ),
            }));
        }
        let generator = Generator::load(cfg, &tensors).map_err(|e| {
            StageError::area(GeneratorError::ModelTable {
                table: model_table.clone(),
                message: e.to_string(),
            })
        })?;
        let placements = load_placements(ctx, "placements")?;
        let objects: BTreeMap<u64, crate::object::StoredObject> =
            crate::object::load_object_defs(ctx, "objects")?
                .into_iter()
                .collect();
        let clouds = object_clouds(ctx, generator.cfg.points_per_object)?;
        // A combination no placement has is a typo: refused, listing the ones there are.
        if let Some((bad, known)) =
            crate::object::unknown_combo(&placements, p.combos.iter().flatten())
        {
            return Err(StageError::UnknownName {
                field: "combos",
                what: "combination",
                name: bad.clone(),
                known: format!("the placements have: {}", known.join(", ")),
            });
        }
        let chosen = choose_placements(&placements, p);
        let range = ctx.shard.split(chosen.len() as u64);
        let stage_id = ctx.stage_id.to_string();
        let per_slot = crate::energy::DEFAULT_CONTACTS_PER_OBJECT;
        let rescore = crate::energy::EnergyOptions::default();
        let solver = crate::ik::Solver::new(&hand.model, &hand.keypoints, Default::default());
        let refine_opts = p.refinement;
        let done_total = range.end - range.start;
        for (done, &pid) in chosen[range.start as usize..range.end as usize]
            .iter()
            .enumerate()
        {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let pl = &placements[&pid];
            let posed = posed_clouds(pl, &clouds)?;
            let cond = condition(&posed, &generator.cfg.norm, &generator.cfg.net.grouping());
            let seed = ctx.item_seed(pid);
            let samples = generator.sample(&cond, p.per_placement, seed, &p.sample);
            let scene =
                crate::scene::placement_scene(pid, &pl.bodies, &objects, p.hand.object_points)?;
            // Hand states: IK on generated keypoints, or the generated state itself.
            let (states, ik): (Vec<Vec<f64>>, Vec<(f32, f32)>) = match generator.cfg.norm.output {
                Output::Keypoints => {
                    let targets: Vec<Vec<f64>> = samples
                        .iter()
                        .map(|s| s.iter().map(|v| f64::from(*v)).collect())
                        .collect();
                    solver
                        .solve_batch(&targets)
                        .into_iter()
                        .map(|s| {
                            (
                                s.state,
                                ((s.mean_error_m * 1e3) as f32, (s.max_error_m * 1e3) as f32),
                            )
                        })
                        .unzip()
                }
                Output::Joints => samples
                    .iter()
                    .map(|s| (joint_state(&hand.model, s), (0.0, 0.0)))
                    .unzip(),
            };
            let k = scene.bodies.len();
            let unset = vec![-1i32; per_slot * MAX_OBJECTS];
            let rows: Vec<crate::refine::Derived> = states
                .into_par_iter()
                .with_max_len(1)
                .map(|s| {
                    let state = if p.refine {
                        crate::refine::refine(&hand, &scene, &s, &refine_opts).state
                    } else {
                        s
                    };
                    let (terms, keypoints, contacts) = crate::refine::score(
                        &hand,
                        &scene,
                        &state,
                        &unset,
                        per_slot,
                        hand.contacts.len(),
                        k,
                        rescore,
                    );
                    crate::refine::Derived {
                        state,
                        keypoints,
                        terms,
                        contacts,
                        n_objects: k,
                    }
                })
                .collect();
            let n = rows.len();
            let mut out =
                crate::refine::state_columns(&hand, &rows, per_slot, p.sample.sampling_steps);
            let ids: Vec<u64> = (0..n)
                .map(|i| content_id("grasp", &format!("{stage_id}/{pid}/{i}")))
                .collect();
            out.insert("grasp_id", Arc::new(UInt64Array::from(ids)));
            out.insert("placement_id", Arc::new(UInt64Array::from(vec![pid; n])));
            out.insert(
                "combo_id",
                Arc::new(StringArray::from(vec![pl.combo.as_str(); n])),
            );
            out.insert(
                "n_objects",
                Arc::new(arrow_array::Int32Array::from(vec![k as i32; n])),
            );
            out.insert(
                "split",
                Arc::new(StringArray::from(vec![pl.split.as_str(); n])),
            );
            out.insert(
                "proposal",
                Arc::new(arrow_array::Int32Array::from(
                    (0..n as i32).collect::<Vec<_>>(),
                )),
            );
            out.insert(
                "hand",
                Arc::new(StringArray::from(vec![hand.model.name.as_str(); n])),
            );
            out.insert(
                "hand_hash",
                Arc::new(StringArray::from(vec![hash.as_str(); n])),
            );
            out.insert("seed", Arc::new(UInt64Array::from(vec![seed; n])));
            out.insert(
                "source",
                Arc::new(StringArray::from(vec![p.source.as_str(); n])),
            );
            out.insert(
                "ik_mean_mm",
                Arc::new(Float32Array::from(
                    ik.iter().map(|e| e.0).collect::<Vec<_>>(),
                )),
            );
            out.insert(
                "ik_max_mm",
                Arc::new(Float32Array::from(
                    ik.iter().map(|e| e.1).collect::<Vec<_>>(),
                )),
            );
            out.insert("refined", Arc::new(BooleanArray::from(vec![p.refine; n])));
            let n_dof = hand.model.dofs.len();
            let lens = [
                ("q", n_dof.max(1)),
                ("keypoints", (3 * hand.keypoints.len()).max(1)),
                ("contacts", per_slot * MAX_OBJECTS),
            ];
            let schema = SchemaSet::shipped_arrow("generated_grasps", &lens);
            let columns = schema
                .fields()
                .iter()
                .map(|f| {
                    out.remove(f.name().as_str())
                        .ok_or_else(|| StageError::column("generated", f.name(), "a value"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let batch =
                RecordBatch::try_new(schema, columns).map_err(StageError::batch("generated"))?;
            {
                let w = ctx.writer("generated")?;
                for (name, len) in lens {
                    w.set_vector_len(name, len);
                }
            }
            ctx.write("generated", &batch)?;
            ctx.progress(done as u64 + 1, done_total, format!("placement {pid}"));
        }
        Ok(())
    }
}

/// The placements `generate` samples for, in id order.
fn choose_placements(placements: &HashMap<u64, PlacementRow>, p: &GenerateParams) -> Vec<u64> {
    let mut ids: Vec<&PlacementRow> = placements
        .values()
        .filter(|pl| p.splits.contains(&pl.split))
        .filter(|pl| p.combos.as_ref().is_none_or(|c| c.contains(&pl.combo)))
        .collect();
    ids.sort_by_key(|pl| (pl.combo.clone(), pl.index, pl.id));
    let mut per: HashMap<&str, usize> = HashMap::new();
    let mut out: Vec<u64> = ids
        .into_iter()
        .filter(|pl| {
            let c = per.entry(pl.combo.as_str()).or_default();
            *c += 1;
            p.max_per_combo.is_none_or(|m| *c <= m)
        })
        .map(|pl| pl.id)
        .collect();
    out.sort_unstable();
    out
}

/// A generated hand state: the rotation's two columns as generated (the kinematics
/// orthonormalises them), joints clamped to their limits.
fn joint_state(model: &crate::hand::HandModel, v: &[f32]) -> Vec<f64> {
    let mut s: Vec<f64> = v.iter().map(|x| f64::from(*x)).collect();
    for (j, d) in model.dofs.iter().enumerate() {
        s[9 + j] = s[9 + j].clamp(d.lower, d.upper);
    }
    s
}
