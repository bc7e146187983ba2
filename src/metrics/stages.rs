//! Stage kind `metrics`: Q1, penetration depth, contacts per object and contact ratio for
//! every grasp of any grasps table (synthesized now; generated and refined later). It is
//! keyed on its own code version and parameters, so changing a metric recomputes the
//! metrics table and leaves the grasps table alone.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, Int32Array, StringArray, UInt64Array,
};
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
    DEFAULT_CONTACTS_PER_LINK, HandSetup, Scene, Within, decode_grasp_states, grasp_scene_inputs,
    grasp_scenes, hand_files, synthesis_hand,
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
    /// Also compute `q1_all`, Q1 with every hand point within the threshold as a contact
    /// (the all-points convention; slower than the per-link Q1).
    pub all_points_q1: bool,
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
            all_points_q1: true,
        }
    }
}

impl MetricsParams {
    /// The prepared hand, shared with synthesis when the point counts agree.
    pub fn hand_setup(&self) -> Result<Arc<HandSetup>, HandError> {
        // The metrics use no contact candidates; the shared default lets synthesis and the
        // metrics share one prepared hand when their point counts agree.
        HandSetup::shared(&self.hand, self.pen_points, DEFAULT_CONTACTS_PER_LINK)
    }

    /// Which hand points near an object the contacts keep (all of them for `q1_all`).
    fn within(&self) -> Within {
        if self.all_points_q1 {
            Within::All
        } else {
            Within::NearestPerLink
        }
    }
}

/// The metrics of one grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspMetrics {
    /// Q1, one contact per link, smallest over objects; `None` when an object's hull failed
    /// numerically.
    pub q1: Option<f64>,
    /// Which object's hull failed (empty when none did).
    pub q1_failure: String,
    /// All-points Q1 (`None` when not asked for or a hull failed).
    pub q1_all: Option<f64>,
    /// Q1 per object slot (NaN where the hull failed).
    pub q1_objects: [f64; MAX_OBJECTS],
    /// Deepest penetration, both directions (mm).
    pub pen_mm: f64,
    /// Links touching each object slot.
    pub contacts: [i32; MAX_OBJECTS],
    /// Fraction of the objects touched by at least `min_contacts` links.
    pub ratio: f64,
}

impl Stage for MetricsStage {
    type Params = MetricsParams;
    const KIND: &'static str = "metrics";
    // 2: accepted is null (unknown) for grasps without a filter verdict, not true.
    // 3: q1_all (all-points convention) and the grasp_contacts table.
    const CODE_VERSION: u32 = 3;
    const ABOUT: &'static str =
        "grasp metrics: Q1 (Ferrari-Canny), penetration depth, contacts per object";

    fn inputs(&self) -> Vec<InputSlot> {
        grasp_scene_inputs()
    }

    fn outputs(&self, _: &MetricsParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("metrics", "metrics"),
            OutputDecl::new("grasp_contacts", "grasp_contacts"),
        ]
    }

    fn check(&self, p: &MetricsParams) -> Result<(), ParamError> {
        // mu = 0 collapses every friction cone to its normal: the 6-D wrench hull is flat
        // and Q1 is 0 for every grasp.
        ParamError::check_above("mu", p.mu, 0.0, 2.0)?;
        ParamError::check_count("cone_edges", p.cone_edges, 3, 64)?;
        ParamError::check_above("contact_threshold_mm", p.contact_threshold_mm, 0.0, 50.0)?;
        ParamError::check_count("pen_points", p.pen_points, 10, 20_000)?;
        ParamError::check_count("object_points", p.object_points, 1, 4096)?;
        ParamError::check_count("min_contacts", p.min_contacts, 1, 64)?;
        if p.source.as_deref().is_some_and(|s| s.trim().is_empty()) {
            return Err(ParamError::new(
                "source",
                "must not be empty (leave it out for the grasps table's name)",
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
        let table = input.table.clone();
        let source = p.source.clone().unwrap_or_else(|| table.clone());
        let range = ctx.shard.rows_of(input.rows);
        let batches = input.read_rows(range)?;
        let scenes = grasp_scenes(&batches, &placements, &objects, p.object_points)?;
        let threshold = p.contact_threshold_mm / 1000.0;
        let within = p.within();
        for b in &batches {
            let n = b.num_rows();
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let states = decode_grasp_states(b, &hand.model, &table)?;
            let (rows, geometry): (Vec<GraspMetrics>, Vec<GraspGeometry>) = (0..n)
                .into_par_iter()
                .map(|i| {
                    let scene = &scenes[&pids.value(i)];
                    let mut ws = hand.model.workspace();
                    hand.model.forward(&states[i], &mut ws);
                    let g = grasp_geometry(&hand, scene, &ws, threshold, within);
                    (metrics_of(&g, scene, p), g)
                })
                .unzip();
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
            let optional = |f: fn(&GraspMetrics) -> Option<f64>| -> ArrayRef {
                Arc::new(Float32Array::from(
                    rows.iter()
                        .map(|r| f(r).map(|v| v as f32))
                        .collect::<Vec<_>>(),
                ))
            };
            let columns: Vec<ArrayRef> = vec![
                pass("grasp_id")?,
                pass("placement_id")?,
                pass("combo_id")?,
                pass("n_objects")?,
                pass("split")?,
                Arc::new(StringArray::from(vec![source.as_str(); n])),
                Arc::new(BooleanArray::from(accepted)),
                optional(|r| r.q1),
                optional(|r| r.q1_all),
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
            let batch = RecordBatch::try_new(SchemaSet::shipped_arrow("metrics", &[]), columns)
                .map_err(StageError::batch("metrics"))?;
            ctx.write("metrics", &batch)?;
            let contacts = contact_rows(b, pids, &geometry, &scenes, &hand)?;
            let batch =
                RecordBatch::try_new(SchemaSet::shipped_arrow("grasp_contacts", &[]), contacts)
                    .map_err(StageError::batch("grasp_contacts"))?;
            ctx.write("grasp_contacts", &batch)?;
        }
        Ok(())
    }
}

/// The metrics of one grasp from its geometry.
fn metrics_of(g: &GraspGeometry, scene: &Scene, p: &MetricsParams) -> GraspMetrics {
    let k = scene.bodies.len();
    let mut q1_objects = [0.0; MAX_OBJECTS];
    let mut contacts = [0i32; MAX_OBJECTS];
    let mut held = 0;
    let mut failed = Vec::new();
    for (j, q) in object_q1s(g, scene, p.mu, p.cone_edges)
        .into_iter()
        .enumerate()
    {
        q1_objects[j] = q.unwrap_or_else(|e| {
            failed.push(format!("object {j}: {e}"));
            f64::NAN
        });
        contacts[j] = g.links[j].len() as i32;
        if g.links[j].len() >= p.min_contacts {
            held += 1;
        }
    }
    let q1_all = if p.all_points_q1 {
        scene
            .bodies
            .iter()
            .zip(&g.all_points)
            .map(|(b, c)| try_q1(c, &b.centre, b.radius, p.mu, p.cone_edges).ok())
            .collect::<Option<Vec<f64>>>()
            .map(|q| grasp_min(&q))
    } else {
        None
    };
    GraspMetrics {
        q1: failed.is_empty().then(|| grasp_min(&q1_objects[..k])),
        q1_failure: failed.join("; "),
        q1_all,
        q1_objects,
        pen_mm: g.pen * 1000.0,
        contacts,
        ratio: held as f64 / k.max(1) as f64,
    }
}

/// The `grasp_contacts` columns of one batch: one row per grasp, object and touching link.
fn contact_rows(
    b: &RecordBatch,
    pids: &UInt64Array,
    geometry: &[GraspGeometry],
    scenes: &HashMap<u64, Scene>,
    hand: &HandSetup,
) -> Result<Vec<ArrayRef>, StageError> {
    let gids = column::<UInt64Array>(b, "grasp_id")?;
    let (mut gid, mut pid, mut object, mut link) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut pos, mut normal, mut dist, mut centre, mut radius) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, g) in geometry.iter().enumerate() {
        let scene = &scenes[&pids.value(i)];
        for (j, (cs, body)) in g.links.iter().zip(&scene.bodies).enumerate() {
            for c in cs {
                gid.push(gids.value(i));
                pid.push(pids.value(i));
                object.push(j as i32);
                link.push(hand.model.links[c.link].name.as_str());
                pos.extend(c.contact.pos.iter().map(|&v| v as f32));
                normal.extend(c.contact.normal.iter().map(|&v| v as f32));
                dist.push((c.distance * 1000.0) as f32);
                centre.extend(body.centre.iter().map(|&v| v as f32));
                radius.push(body.radius as f32);
            }
        }
    }
    Ok(vec![
        Arc::new(UInt64Array::from(gid)),
        Arc::new(UInt64Array::from(pid)),
        Arc::new(Int32Array::from(object)),
        Arc::new(StringArray::from(link)),
        Arc::new(vector_column(pos, 3)),
        Arc::new(vector_column(normal, 3)),
        Arc::new(Float32Array::from(dist)),
        Arc::new(vector_column(centre, 3)),
        Arc::new(Float32Array::from(radius)),
    ])
}

/// The metrics of a grasp from its state, as the `metrics` stage computes them (for
/// benchmarks and tools).
pub fn grasp_metrics(
    hand: &HandSetup,
    scene: &Scene,
    state: &[f64],
    p: &MetricsParams,
) -> GraspMetrics {
    let mut ws = hand.model.workspace();
    hand.model.forward(state, &mut ws);
    let g = grasp_geometry(
        hand,
        scene,
        &ws,
        p.contact_threshold_mm / 1000.0,
        p.within(),
    );
    metrics_of(&g, scene, p)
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
        .map(|(j, b)| try_q1(&g.contacts(j), &b.centre, b.radius, mu, edges))
        .collect()
}

/// A grasp's Q1: the smallest of its objects'.
fn grasp_min(q1s: &[f64]) -> f64 {
    q1s.iter().copied().fold(f64::INFINITY, f64::min).max(0.0)
}
