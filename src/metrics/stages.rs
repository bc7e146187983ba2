//! Stage kind `metrics`: Q1, penetration depth, contacts per object and contact ratio for
//! every grasp of any grasps table (synthesized now; generated and refined later). It is
//! keyed on its own code version and parameters, so changing a metric recomputes the
//! metrics table and leaves the grasps table alone.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, BooleanArray, Float32Array, StringArray, UInt64Array};
use arrow::record_batch::RecordBatch;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::contacts::{GraspGeometry, grasp_geometry};
use super::q1::try_q1;
use crate::hand::HandError;
use crate::math::HullFailure;
use crate::object::{MAX_OBJECTS, StoredObject, load_object_defs, load_placements};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, column,
};
use crate::scene::{
    DEFAULT_CONTACTS_PER_LINK, HandSetup, Scene, decode_grasp_states, hand_files, placement_scene,
    synthesis_hand,
};
use crate::store::{SchemaSet, int32_vector_column, vector_column};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(MetricsStage);
}

/// Stage kind `metrics`.
pub struct MetricsStage;

/// Parameters of `metrics`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsParams {
    /// The hand the grasps are for: `"shadow"` or a URDF path (as in `synthesize`).
    pub hand: String,
    /// Friction coefficient of the contact pyramids.
    pub mu: f64,
    /// Edges of each friction pyramid.
    pub cone_edges: usize,
    /// A hand point within this distance of an object (or inside it) is in contact (mm).
    pub contact_threshold_mm: f64,
    /// Hand surface points used for contacts and penetration.
    pub pen_points: usize,
    /// Object surface points tested against the hand for penetration.
    pub object_points: usize,
    /// An object counts as held when at least this many links touch it (contact ratio).
    pub min_contacts: usize,
    /// The `source` column (default: the name of the grasps table, e.g. filtered).
    pub source: Option<String>,
}

impl Default for MetricsParams {
    fn default() -> Self {
        MetricsParams {
            hand: "shadow".into(),
            mu: 0.5,
            cone_edges: 8,
            contact_threshold_mm: 5.0,
            pen_points: 1500,
            object_points: 1024,
            min_contacts: 2,
            source: None,
        }
    }
}

impl MetricsParams {
    fn hand_setup(&self) -> Result<Arc<HandSetup>, HandError> {
        // The metrics use no contact candidates; the shared default lets synthesis and the
        // metrics share one prepared hand when their point counts agree.
        HandSetup::shared(&self.hand, self.pen_points, DEFAULT_CONTACTS_PER_LINK)
    }
}

/// One computed row.
struct MetricRow {
    /// `None` when the hull of an object's wrenches failed numerically.
    q1: Option<f64>,
    /// Which object's hull failed (empty when none did).
    q1_failure: String,
    q1_objects: [f64; MAX_OBJECTS],
    pen_mm: f64,
    contacts: [i32; MAX_OBJECTS],
    ratio: f64,
}

impl Stage for MetricsStage {
    type Params = MetricsParams;
    const KIND: &'static str = "metrics";
    // 2: accepted is null (unknown) for grasps without a filter verdict, not true.
    const CODE_VERSION: u32 = 2;
    const ABOUT: &'static str =
        "grasp metrics: Q1 (Ferrari-Canny), penetration depth, contacts per object";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot {
                name: "grasps",
                schema: Some("grasps"),
                required: true,
            },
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

    fn outputs(&self, _: &MetricsParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("metrics", "metrics")]
    }

    fn check(&self, p: &MetricsParams) -> Result<(), ParamError> {
        if !(p.mu.is_finite() && p.mu >= 0.0) {
            return Err(ParamError::new(
                "mu",
                format!("must be zero or positive, got {}", p.mu),
            ));
        }
        if !(3..=64).contains(&p.cone_edges) {
            return Err(ParamError::new("cone_edges", "must be in 3..=64"));
        }
        if !(p.contact_threshold_mm.is_finite() && p.contact_threshold_mm > 0.0) {
            return Err(ParamError::new("contact_threshold_mm", "must be positive"));
        }
        if p.pen_points < 10 || p.object_points == 0 {
            return Err(ParamError::new(
                "pen_points",
                "need at least 10 hand and 1 object points",
            ));
        }
        synthesis_hand(&p.hand)
            .map(|_| ())
            .map_err(|e| ParamError::new("hand", e.to_string()))
    }

    fn external_files(&self, p: &MetricsParams) -> Vec<std::path::PathBuf> {
        hand_files(&p.hand)
    }

    fn run_shard(&self, p: &MetricsParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        // Only the objects this shard's placements use are compiled.
        let objects: BTreeMap<u64, StoredObject> =
            load_object_defs(ctx, "objects")?.into_iter().collect();
        let placements = load_placements(ctx, "placements")?;
        let hand = p.hand_setup()?;
        let input = ctx.input("grasps")?;
        let source = p.source.clone().unwrap_or_else(|| input.table.clone());
        let range = ctx
            .shard
            .rows
            .clone()
            .unwrap_or_else(|| ctx.shard.split(input.rows));
        let batches = input.read_rows(range)?;
        let mut scenes: HashMap<u64, Scene> = HashMap::new();
        for b in &batches {
            let pids = column::<UInt64Array>(b, "placement_id")?;
            for i in 0..b.num_rows() {
                let pid = pids.value(i);
                if scenes.contains_key(&pid) {
                    continue;
                }
                let pl = placements.get(&pid).ok_or_else(|| StageError::MissingRow {
                    referrer: "a grasp".into(),
                    what: "placement",
                    id: pid,
                    table: "placements",
                })?;
                scenes.insert(
                    pid,
                    placement_scene(pid, &pl.bodies, &objects, p.object_points)?,
                );
            }
        }
        let threshold = p.contact_threshold_mm / 1000.0;
        let schema = SchemaSet::builtin()
            .get("metrics")
            .expect("shipped schema")
            .arrow_schema(&BTreeMap::new());
        for b in &batches {
            let n = b.num_rows();
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let states = decode_grasp_states(b, &hand.model)?;
            let rows: Vec<MetricRow> = (0..n)
                .into_par_iter()
                .map(|i| {
                    let scene = &scenes[&pids.value(i)];
                    let mut ws = hand.model.workspace();
                    hand.model.forward(&states[i], &mut ws);
                    let g = grasp_geometry(&hand, scene, &ws, threshold);
                    let mut q1_objects = [0.0; MAX_OBJECTS];
                    let mut contacts = [0i32; MAX_OBJECTS];
                    let mut held = 0;
                    let mut failed = Vec::new();
                    let q1s = object_q1s(&g, scene, p.mu, p.cone_edges);
                    for (j, q) in q1s.into_iter().enumerate() {
                        q1_objects[j] = q.unwrap_or_else(|e| {
                            failed.push(format!("object {j}: {e}"));
                            f64::NAN
                        });
                        contacts[j] = g.contacts[j].len() as i32;
                        if g.contacts[j].len() >= p.min_contacts {
                            held += 1;
                        }
                    }
                    let k = scene.bodies.len();
                    MetricRow {
                        q1: failed.is_empty().then(|| grasp_min(&q1_objects[..k])),
                        q1_failure: failed.join("; "),
                        q1_objects,
                        pen_mm: g.pen * 1000.0,
                        contacts,
                        ratio: held as f64 / k.max(1) as f64,
                    }
                })
                .collect();
            // The filter's verdict when the input has one; unknown (null) otherwise.
            let accepted: Vec<Option<bool>> = match b
                .column_by_name("accepted")
                .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
            {
                Some(a) => (0..n).map(|i| a.is_valid(i).then(|| a.value(i))).collect(),
                None => vec![None; n],
            };
            let pass = |name: &str| -> Result<ArrayRef, StageError> {
                b.column_by_name(name)
                    .cloned()
                    .ok_or_else(|| StageError::column("grasps", name, "its schema's type"))
            };
            let columns: Vec<ArrayRef> = vec![
                pass("grasp_id")?,
                pass("placement_id")?,
                pass("combo_id")?,
                pass("n_objects")?,
                pass("split")?,
                Arc::new(StringArray::from(vec![source.as_str(); n])),
                Arc::new(BooleanArray::from(accepted)),
                Arc::new(Float32Array::from(
                    rows.iter()
                        .map(|r| r.q1.map(|v| v as f32))
                        .collect::<Vec<_>>(),
                )),
                Arc::new(vector_column(
                    rows.iter()
                        .flat_map(|r| r.q1_objects.map(|v| v as f32))
                        .collect(),
                    MAX_OBJECTS,
                )),
                Arc::new(Float32Array::from(
                    rows.iter().map(|r| r.pen_mm as f32).collect::<Vec<_>>(),
                )),
                Arc::new(int32_vector_column(
                    rows.iter().flat_map(|r| r.contacts).collect(),
                    MAX_OBJECTS,
                )),
                Arc::new(Float32Array::from(
                    rows.iter().map(|r| r.ratio as f32).collect::<Vec<_>>(),
                )),
                Arc::new(StringArray::from(
                    rows.iter()
                        .map(|r| r.q1_failure.as_str())
                        .collect::<Vec<_>>(),
                )),
            ];
            let batch = RecordBatch::try_new(Arc::new(schema.clone()), columns)
                .map_err(StageError::batch("metrics"))?;
            ctx.write("metrics", &batch)?;
        }
        Ok(())
    }
}

/// Q1 of a grasp from its state (for benchmarks and tools).
pub fn grasp_q1(
    hand: &HandSetup,
    scene: &Scene,
    state: &[f64],
    mu: f64,
    edges: usize,
    threshold: f64,
) -> (f64, f64) {
    let mut ws = hand.model.workspace();
    hand.model.forward(state, &mut ws);
    let g = grasp_geometry(hand, scene, &ws, threshold);
    let q1s: Vec<f64> = object_q1s(&g, scene, mu, edges)
        .into_iter()
        .map(|q| q.unwrap_or(0.0))
        .collect();
    (grasp_min(&q1s), g.pen)
}

/// Q1 of each object of the scene from the grasp's contacts on it.
fn object_q1s(
    g: &GraspGeometry,
    scene: &Scene,
    mu: f64,
    edges: usize,
) -> Vec<Result<f64, HullFailure>> {
    scene
        .bodies
        .iter()
        .enumerate()
        .map(|(j, b)| try_q1(&g.contacts[j], &b.centre, b.radius, mu, edges))
        .collect()
}

/// A grasp's Q1: the smallest of its objects'.
fn grasp_min(q1s: &[f64]) -> f64 {
    q1s.iter().copied().fold(f64::INFINITY, f64::min).max(0.0)
}
