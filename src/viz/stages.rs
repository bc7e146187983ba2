//! The adapter between the dataset and pictures (the only file of `viz` that reads tables):
//! the grasps of any table with the grasp columns in their placements, with the hand their
//! lineage names, and the recorded frames of a rollout.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use arrow_array::RecordBatch;
use arrow_array::{Array, FixedSizeListArray, Float32Array, Int32Array, UInt64Array};
use nalgebra::{Matrix3, Vector3};

use super::picture::Picture;
use crate::hand::{HandModel, axis_angle, matrix_to_rot6d, rot6d_to_matrix};
use crate::object::{PlacementRow, StoredObject, decode_placements};
use crate::scene::{Scene, decode_grasp_states, placement_scene, synthesis_hand};
use crate::sim::RolloutParams;
use crate::store::{Dataset, Snapshot, TableEntry, read_parquet_files};

/// Surface samples per object in scenes built for pictures (only drawn, never tested).
const OBJECT_POINTS: usize = 64;

/// Every batch of a table, given as a folder (`grasps`) or a logical name whose partitions
/// are read in folder order.
pub fn read_table(ds: &Dataset, snap: &Snapshot, table: &str) -> anyhow::Result<Vec<RecordBatch>> {
    let entries = table_entries(snap, table)?;
    ds.check_files_quick(entries.iter().copied())?;
    let mut out = Vec::new();
    for t in entries {
        let files: Vec<(PathBuf, u64)> = t
            .files
            .iter()
            .map(|f| (ds.root().join(&f.path), f.rows))
            .collect();
        out.extend(read_parquet_files(&files, None)?);
    }
    Ok(out)
}

/// The committed folders of a table name.
pub fn table_entries<'a>(snap: &'a Snapshot, table: &str) -> anyhow::Result<Vec<&'a TableEntry>> {
    if let Some(t) = snap.tables.get(table) {
        return Ok(vec![t]);
    }
    let parts: Vec<&TableEntry> = snap.tables.values().filter(|t| t.table == table).collect();
    if parts.is_empty() {
        bail!(
            "no table {table:?} in snapshot {} (tables: {})",
            snap.id,
            snap.table_names().join(", ")
        );
    }
    Ok(parts)
}

/// The stage that wrote a table (its first folder's).
fn producer<'a>(snap: &'a Snapshot, table: &str) -> Option<&'a crate::store::StageRecord> {
    let entries = table_entries(snap, table).ok()?;
    snap.stages.get(&entries.first()?.stage)
}

/// The input `slot` of the stage that wrote `table`, or of the stages up its `grasps`
/// inputs (a filter reads only grasps; the synthesis before it read the placements).
fn lineage_input(snap: &Snapshot, table: &str, slot: &str) -> Option<String> {
    let mut at = table.to_string();
    for _ in 0..=snap.stages.len() {
        let rec = producer(snap, &at)?;
        if let Some(i) = rec.inputs.get(slot) {
            return Some(i.table.clone());
        }
        at = rec.inputs.get("grasps")?.table.clone();
    }
    None
}

/// The hand reference (`"shadow"` or a URDF path) the stages behind `table` were given.
fn lineage_hand(snap: &Snapshot, table: &str) -> String {
    let mut at = table.to_string();
    for _ in 0..=snap.stages.len() {
        let Some(rec) = producer(snap, &at) else {
            break;
        };
        if let Some(h) = rec.params.get("hand").and_then(|h| h.as_str()) {
            return h.to_string();
        }
        match rec.inputs.get("grasps") {
            Some(i) => at = i.table.clone(),
            None => break,
        }
    }
    "shadow".into()
}

/// One grasp, decoded.
#[derive(Debug, Clone)]
pub struct GraspRow {
    /// Its id.
    pub id: u64,
    /// Its placement.
    pub placement: u64,
    /// Hand state [p, rot6d, q] of the synthesis model.
    pub state: Vec<f64>,
}

/// The grasps of a table with what it takes to draw them.
pub struct Grasps {
    /// The table.
    pub table: String,
    /// Snapshot read.
    pub snapshot: u64,
    /// The hand.
    pub hand: HandModel,
    /// Its reference as the stages were given it.
    pub hand_ref: String,
    /// Rows by id.
    pub rows: BTreeMap<u64, GraspRow>,
    placements: HashMap<u64, PlacementRow>,
    objects: BTreeMap<u64, StoredObject>,
}

impl Grasps {
    /// Reads the grasps of `table` (any table with `grasp_id`, `placement_id`, `wrist_pos`,
    /// `wrist_rot` and `q`) and the placements and objects its lineage read.
    pub fn load(ds: &Dataset, snap: &Snapshot, table: &str) -> anyhow::Result<Grasps> {
        let batches = read_table(ds, snap, table)?;
        let hand_ref = lineage_hand(snap, table);
        let hand = synthesis_hand(&hand_ref)
            .with_context(|| format!("the hand {hand_ref:?} of table {table:?}"))?;
        let mut rows = BTreeMap::new();
        for b in &batches {
            let states = decode_grasp_states(b, &hand, table)?;
            let ids = u64_column(b, table, "grasp_id")?;
            let pids = u64_column(b, table, "placement_id")?;
            for (i, state) in states.into_iter().enumerate() {
                let id = ids.value(i);
                rows.insert(
                    id,
                    GraspRow {
                        id,
                        placement: pids.value(i),
                        state,
                    },
                );
            }
        }
        let placements_table = lineage_input(snap, table, "placements")
            .with_context(|| format!("no placements table in the lineage of {table:?}"))?;
        let objects_table = lineage_input(snap, table, "objects")
            .with_context(|| format!("no objects table in the lineage of {table:?}"))?;
        let mut placements = HashMap::new();
        for b in read_table(ds, snap, &placements_table)? {
            for p in decode_placements(&b)? {
                placements.insert(p.id, p);
            }
        }
        Ok(Grasps {
            table: table.to_string(),
            snapshot: snap.id,
            hand,
            hand_ref,
            rows,
            placements,
            objects: read_objects(ds, snap, &objects_table)?,
        })
    }

    /// The row of grasp `id`.
    pub fn row(&self, id: u64) -> anyhow::Result<&GraspRow> {
        self.rows.get(&id).with_context(|| {
            format!(
                "no grasp {id} in table {:?} ({} rows)",
                self.table,
                self.rows.len()
            )
        })
    }

    /// The scene of a placement.
    pub fn scene(&self, placement: u64) -> anyhow::Result<Scene> {
        let pl = self
            .placements
            .get(&placement)
            .with_context(|| format!("no placement {placement} in the grasps' lineage"))?;
        Ok(placement_scene(
            placement,
            &pl.bodies,
            &self.objects,
            OBJECT_POINTS,
        )?)
    }

    /// The picture of grasp `id` in its placement.
    pub fn picture(&self, id: u64) -> anyhow::Result<Picture> {
        let row = self.row(id)?;
        let scene = self.scene(row.placement)?;
        Ok(Picture::of_grasp(&self.hand, &row.state, &scene))
    }
}

fn u64_column<'a>(b: &'a RecordBatch, table: &str, name: &str) -> anyhow::Result<&'a UInt64Array> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<UInt64Array>())
        .with_context(|| format!("table {table:?} has no uint64 column {name:?}"))
}

fn read_objects(
    ds: &Dataset,
    snap: &Snapshot,
    table: &str,
) -> anyhow::Result<BTreeMap<u64, StoredObject>> {
    let mut out = BTreeMap::new();
    for b in read_table(ds, snap, table)? {
        let ids = u64_column(&b, table, "object_id")?;
        let params = b
            .column_by_name("params")
            .and_then(|c| c.as_any().downcast_ref::<arrow_array::StringArray>())
            .with_context(|| format!("table {table:?} has no utf8 column \"params\""))?;
        for i in 0..b.num_rows() {
            let stored: StoredObject = serde_json::from_str(params.value(i))
                .with_context(|| format!("table {table:?}, object {}: params", ids.value(i)))?;
            out.insert(ids.value(i), stored);
        }
    }
    Ok(out)
}

/// One recorded instant of a rollout, ready to draw.
pub struct Frame {
    /// Time (s).
    pub time: f64,
    /// The hand and objects at that instant.
    pub picture: Picture,
    /// The hand's approach direction (its palm's normal) at that instant.
    pub approach: Vector3<f64>,
}

/// The recorded frames of the rollout of grasp `grasp_id` (attempt `attempt`) in a
/// trajectories table. The hand is the execution model posed by the recorded base joints
/// and joint positions; objects are drawn at their placement's pose raised by their
/// recorded height change (the table records heights, not full poses).
pub fn rollout_frames(
    ds: &Dataset,
    snap: &Snapshot,
    table: &str,
    grasp_id: u64,
    attempt: i32,
) -> anyhow::Result<Vec<Frame>> {
    let rec = producer(snap, table).with_context(|| format!("table {table:?} has no stage"))?;
    let grasps_table = rec
        .inputs
        .get("grasps")
        .map(|i| i.table.clone())
        .with_context(|| format!("the stage that wrote {table:?} read no grasps"))?;
    let params: RolloutParams = serde_json::from_value(rec.params.clone())
        .with_context(|| format!("the parameters of the stage that wrote {table:?}"))?;
    let grasps = Grasps::load(ds, snap, &grasps_table)?;
    let row = grasps.row(grasp_id)?;
    let scene = grasps.scene(row.placement)?;
    let exec = params
        .execution_hand(&grasps.hand)
        .with_context(|| format!("the execution hand of {table:?}"))?;
    let pre = rot6d_to_matrix(&row.state[3..9]);
    // (step, time, base joints, joint positions, object heights) of each sample.
    type Sample = (i32, f64, [f64; 6], Vec<f64>, Vec<f64>);
    let mut samples: Vec<Sample> = Vec::new();
    for b in read_table(ds, snap, table)? {
        let ids = u64_column(&b, table, "grasp_id")?;
        let att = b
            .column_by_name("attempt")
            .and_then(|c| c.as_any().downcast_ref::<Int32Array>())
            .with_context(|| format!("table {table:?} has no int32 column \"attempt\""))?;
        let step = b
            .column_by_name("step")
            .and_then(|c| c.as_any().downcast_ref::<Int32Array>())
            .with_context(|| format!("table {table:?} has no int32 column \"step\""))?;
        let time = b
            .column_by_name("time")
            .and_then(|c| c.as_any().downcast_ref::<Float32Array>())
            .with_context(|| format!("table {table:?} has no float32 column \"time\""))?;
        let base = vectors(&b, table, "base")?;
        let q = vectors(&b, table, "q")?;
        let z = vectors(&b, table, "objects_z")?;
        for i in 0..b.num_rows() {
            if ids.value(i) != grasp_id || att.value(i) != attempt {
                continue;
            }
            let mut bj = [0.0; 6];
            bj.copy_from_slice(&base[i]);
            samples.push((
                step.value(i),
                f64::from(time.value(i)),
                bj,
                q[i].clone(),
                z[i].clone(),
            ));
        }
    }
    if samples.is_empty() {
        bail!("table {table:?} has no samples of grasp {grasp_id}, attempt {attempt}");
    }
    samples.sort_by_key(|s| s.0);
    let z0 = samples[0].4.clone();
    Ok(samples
        .into_iter()
        .map(|(_, time, base, q, z)| {
            let rot: Matrix3<f64> = pre
                * axis_angle(&Vector3::x(), base[3])
                * axis_angle(&Vector3::y(), base[4])
                * axis_angle(&Vector3::z(), base[5]);
            let mut state = vec![base[0], base[1], base[2]];
            state.extend_from_slice(&matrix_to_rot6d(&rot));
            state.extend(
                exec.dofs
                    .iter()
                    .enumerate()
                    .map(|(k, _)| q.get(k).copied().unwrap_or(0.0)),
            );
            let mut moved = scene.clone();
            for (j, b) in moved.bodies.iter_mut().enumerate() {
                let dz = z.get(j).copied().unwrap_or(0.0) - z0.get(j).copied().unwrap_or(0.0);
                b.pos.z += dz;
                b.centre.z += dz;
            }
            Frame {
                time,
                picture: Picture::of_grasp(&exec, &state, &moved),
                approach: rot * exec.palm_normal,
            }
        })
        .collect())
}

/// A fixed-size float32 list column as one vector per row.
fn vectors(b: &RecordBatch, table: &str, name: &str) -> anyhow::Result<Vec<Vec<f64>>> {
    let col = b
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>())
        .with_context(|| format!("table {table:?} has no float32 list column {name:?}"))?;
    let n = col.value_length() as usize;
    let values = col
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .with_context(|| format!("table {table:?}: column {name:?} is not float32"))?;
    Ok((0..b.num_rows())
        .map(|i| {
            values.values()[i * n..(i + 1) * n]
                .iter()
                .map(|v| f64::from(*v))
                .collect()
        })
        .collect())
}

/// The file name without directories, for captions.
pub fn file_label(path: &Path) -> String {
    path.file_name()
        .map(|f| f.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// The table holding the hand states of the grasps a table lists: itself when it has the
/// grasp columns (`wrist_pos`), else the grasps its stage read (a metrics table's, say).
pub fn grasps_table_of(snap: &Snapshot, table: &str) -> anyhow::Result<String> {
    let entries = table_entries(snap, table)?;
    let has_states = entries.iter().all(|t| {
        crate::store::SchemaSet::builtin()
            .get(&t.schema)
            .is_some_and(|s| s.column("wrist_pos").is_some())
    });
    if has_states {
        return Ok(table.to_string());
    }
    producer(snap, table)
        .and_then(|rec| rec.inputs.get("grasps"))
        .map(|i| i.table.clone())
        .with_context(|| {
            format!("table {table:?} has no hand states (wrist_pos) and its stage read no grasps")
        })
}

/// Grasp ids of `table` and the text of column `label` (when given), chosen by SQL: rows
/// where `predicate` holds (all without one), in `order` (grasp id without one), at most
/// `limit`.
pub fn select(
    ds: &Dataset,
    table: &str,
    predicate: Option<&str>,
    order: Option<&str>,
    label: Option<&str>,
    limit: usize,
) -> anyhow::Result<Vec<(u64, Option<String>)>> {
    let label_sql = label.map_or(String::new(), |l| format!(", {l} AS label"));
    let sql = format!(
        "SELECT grasp_id{label_sql} FROM {table}{} ORDER BY {} LIMIT {limit}",
        predicate.map_or(String::new(), |p| format!(" WHERE {p}")),
        order.unwrap_or("grasp_id"),
    );
    let result = crate::store::query_dataset(ds, &sql).with_context(|| format!("query {sql:?}"))?;
    let frame = result.frame;
    let ids = frame
        .column("grasp_id")
        .and_then(|c| c.u64().cloned())
        .with_context(|| format!("{sql:?}: grasp_id is not a uint64 column"))?;
    let labels = label.and_then(|_| frame.column("label").ok().cloned());
    Ok((0..frame.height())
        .filter_map(|i| {
            let id = ids.get(i)?;
            let text = labels.as_ref().map(|c| match c.get(i) {
                Ok(polars::prelude::AnyValue::Float32(x)) => format!("{x:.4}"),
                Ok(polars::prelude::AnyValue::Float64(x)) => format!("{x:.4}"),
                Ok(polars::prelude::AnyValue::Null) => "-".into(),
                Ok(polars::prelude::AnyValue::String(s)) => s.to_string(),
                Ok(v) => v.to_string(),
                Err(_) => "-".into(),
            });
            Some((id, text))
        })
        .collect())
}
