//! Stage kind `assemble`: the training set from a (filtered) grasps table, its placements
//! and object points, and optionally the grasps' metrics. One shard: the near-duplicate
//! removal, the balance per combination and the statistics see every grasp.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, StringArray, UInt64Array,
};
use serde::{Deserialize, Serialize};

use super::common::{check_splits, object_clouds};
use crate::generate::assemble::{Candidate, keypoint_stats, select};
use crate::object::{MAX_OBJECTS, load_placements};
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError, column, f32_vectors,
};
use crate::store::{SchemaSet, uint64_vector_column, vector_column};

/// Stage kind `assemble`.
pub struct AssembleStage;

/// Parameters of `assemble`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AssembleParams {
    /// Placements of these splits only.
    pub splits: Vec<String>,
    /// Only grasps the filter accepted (when the input has a verdict).
    pub accepted_only: bool,
    /// Two grasps of one placement closer than this (mean keypoint distance, mm) are
    /// near-duplicates: the one of higher energy is dropped (0: keep both).
    pub dedup_mm: f64,
    /// At most this many grasps per combination (none: all).
    pub max_per_combo: Option<usize>,
    /// Surface points per object in `trainset_points`.
    pub points_per_object: usize,
}

impl Default for AssembleParams {
    fn default() -> Self {
        AssembleParams {
            splits: vec!["train".into()],
            accepted_only: true,
            dedup_mm: 1.0,
            max_per_combo: None,
            points_per_object: 512,
        }
    }
}

impl Stage for AssembleStage {
    type Params = AssembleParams;
    const KIND: &'static str = "assemble";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "the generator's training set: kept grasps, object clouds per placement, keypoint stats";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot::required("grasps", "grasps"),
            InputSlot::required("placements", "placements"),
            InputSlot::required("object_points", "object_points"),
            InputSlot::optional("metrics", "metrics"),
        ]
    }

    fn outputs(&self, _: &AssembleParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("trainset", "trainset"),
            OutputDecl::new("trainset_points", "trainset_points"),
            OutputDecl::new("keypoint_stats", "keypoint_stats"),
        ]
    }

    fn check(&self, p: &AssembleParams) -> Result<(), ParamError> {
        check_splits(&p.splits)?;
        ParamError::check_closed("dedup_mm", p.dedup_mm, 0.0, 100.0)?;
        if p.max_per_combo == Some(0) {
            return Err(ParamError::new(
                "max_per_combo",
                "must be at least 1 (leave it out for no cap)",
            ));
        }
        ParamError::check_count("points_per_object", p.points_per_object, 1, 65_536)
    }

    fn run_shard(&self, p: &AssembleParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let placements = load_placements(ctx, "placements")?;
        let metrics = match ctx.input("metrics") {
            Ok(_) => metrics_by_grasp(ctx)?,
            Err(_) => HashMap::new(),
        };
        let input = ctx.input("grasps")?;
        let table = input.table.clone();
        let batches = input.read_all()?;
        // Candidates: (batch, row) of every grasp of the chosen splits (accepted ones).
        let mut at: Vec<(usize, usize)> = Vec::new();
        let mut cands: Vec<Candidate> = Vec::new();
        let mut kp_len = None;
        for (bi, b) in batches.iter().enumerate() {
            let ids = column::<UInt64Array>(b, "grasp_id")?;
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let combos = column::<StringArray>(b, "combo_id")?;
            let splits = column::<StringArray>(b, "split")?;
            let energy = column::<Float32Array>(b, "energy")?;
            let (kps, n) = f32_vectors(b, &table, "keypoints")?;
            if *kp_len.get_or_insert(n) != n {
                return Err(StageError::column("grasps", "keypoints", "one length"));
            }
            let accepted = b
                .column_by_name("accepted")
                .and_then(|c| c.as_any().downcast_ref::<BooleanArray>())
                .filter(|_| p.accepted_only);
            for i in 0..b.num_rows() {
                if accepted.is_some_and(|a| !(a.is_valid(i) && a.value(i)))
                    || !p.splits.iter().any(|s| s == splits.value(i))
                {
                    continue;
                }
                at.push((bi, i));
                cands.push(Candidate {
                    id: ids.value(i),
                    placement: pids.value(i),
                    combo: combos.value(i).to_string(),
                    energy: f64::from(energy.value(i)),
                    keypoints: kps[n * i..n * (i + 1)].to_vec(),
                });
            }
        }
        let kept = select(&cands, p.dedup_mm / 1000.0, p.max_per_combo);
        let n_kp = kp_len.unwrap_or(0).max(1);
        let stats = keypoint_stats(kept.iter().map(|&k| cands[k].keypoints.as_slice()));
        let stats_batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("keypoint_stats", &[("mean", n_kp), ("std", n_kp)]),
            vec![
                Arc::new(UInt64Array::from(vec![stats.count as u64])),
                Arc::new(vector_column(pad(&stats.mean, n_kp), n_kp)),
                Arc::new(vector_column(pad(&stats.std, n_kp), n_kp)),
            ],
        )
        .map_err(StageError::batch("keypoint_stats"))?;
        {
            let w = ctx.writer("keypoint_stats")?;
            w.set_vector_len("mean", n_kp);
            w.set_vector_len("std", n_kp);
        }
        ctx.write("keypoint_stats", &stats_batch)?;

        // The trainset, batch by batch in input order.
        let mut used_placements = BTreeSet::new();
        let mut rows_of: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for &k in &kept {
            let (bi, i) = at[k];
            rows_of.entry(bi).or_default().push(i);
            used_placements.insert(cands[k].placement);
        }
        for (bi, rows) in rows_of {
            let b = &batches[bi];
            let idx =
                arrow_array::UInt32Array::from(rows.iter().map(|&i| i as u32).collect::<Vec<_>>());
            let take = |name: &str| -> Result<ArrayRef, StageError> {
                let c = b
                    .column_by_name(name)
                    .ok_or_else(|| StageError::column("grasps", name, "its schema's type"))?;
                arrow_select::take::take(c, &idx, None).map_err(StageError::batch("trainset"))
            };
            let ids = column::<UInt64Array>(b, "grasp_id")?;
            let pids = column::<UInt64Array>(b, "placement_id")?;
            let mut object_ids = Vec::with_capacity(rows.len() * MAX_OBJECTS);
            for &i in &rows {
                let pl = placements
                    .get(&pids.value(i))
                    .ok_or_else(|| StageError::MissingRow {
                        referrer: format!("grasp {}", ids.value(i)),
                        what: "placement",
                        id: pids.value(i),
                        table: "placements",
                    })?;
                let mut slots = [0u64; MAX_OBJECTS];
                for (s, body) in pl.bodies.iter().enumerate() {
                    slots[s] = body.0;
                }
                object_ids.extend(slots);
            }
            let metric = |f: fn(&(Option<f32>, f32)) -> Option<f32>| -> ArrayRef {
                Arc::new(Float32Array::from(
                    rows.iter()
                        .map(|&i| metrics.get(&ids.value(i)).and_then(f))
                        .collect::<Vec<_>>(),
                ))
            };
            let n_dof = column::<FixedSizeListArray>(b, "q")?.value_length() as usize;
            let mut columns: Vec<ArrayRef> = Vec::new();
            for name in ["grasp_id", "placement_id", "combo_id", "n_objects", "split"] {
                columns.push(take(name)?);
            }
            columns.push(Arc::new(uint64_vector_column(object_ids, MAX_OBJECTS)));
            for name in [
                "hand",
                "hand_hash",
                "wrist_pos",
                "wrist_rot",
                "q",
                "keypoints",
                "energy",
                "e_fc",
                "e_pen",
                "pen_mm",
                "contact_mm",
            ] {
                columns.push(take(name)?);
            }
            columns.push(metric(|m| m.0));
            columns.push(metric(|m| Some(m.1)));
            let schema =
                SchemaSet::shipped_arrow("trainset", &[("q", n_dof.max(1)), ("keypoints", n_kp)]);
            let batch =
                RecordBatch::try_new(schema, columns).map_err(StageError::batch("trainset"))?;
            {
                let w = ctx.writer("trainset")?;
                w.set_vector_len("q", n_dof.max(1));
                w.set_vector_len("keypoints", n_kp);
            }
            ctx.write("trainset", &batch)?;
        }

        // The object clouds of the training placements, posed.
        let clouds = object_clouds(ctx, p.points_per_object)?;
        let k = p.points_per_object;
        let (mut pid, mut slot, mut oid, mut name, mut pts, mut nrm) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        for id in &used_placements {
            let pl = &placements[id];
            for (s, (o, rot, pos)) in pl.bodies.iter().enumerate() {
                let (n, p_obj, n_obj) = clouds.get(o).ok_or_else(|| StageError::MissingRow {
                    referrer: format!("placement {id}"),
                    what: "object",
                    id: *o,
                    table: "object_points",
                })?;
                pid.push(*id);
                slot.push(s as i32);
                oid.push(*o);
                name.push(n.clone());
                for (x, g) in p_obj.iter().zip(n_obj) {
                    let w = rot * x + pos;
                    let nw = rot * g;
                    pts.extend([w.x as f32, w.y as f32, w.z as f32]);
                    nrm.extend([nw.x as f32, nw.y as f32, nw.z as f32]);
                }
            }
        }
        let batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("trainset_points", &[("points", 3 * k), ("normals", 3 * k)]),
            vec![
                Arc::new(UInt64Array::from(pid)),
                Arc::new(arrow_array::Int32Array::from(slot)),
                Arc::new(UInt64Array::from(oid)),
                Arc::new(StringArray::from(name)),
                Arc::new(vector_column(pts, 3 * k)),
                Arc::new(vector_column(nrm, 3 * k)),
            ],
        )
        .map_err(StageError::batch("trainset_points"))?;
        {
            let w = ctx.writer("trainset_points")?;
            w.set_vector_len("points", 3 * k);
            w.set_vector_len("normals", 3 * k);
        }
        ctx.write("trainset_points", &batch)
    }
}

/// `v` as f32, padded with zeros to `n` (an empty trainset has empty statistics).
fn pad(v: &[f64], n: usize) -> Vec<f32> {
    let mut out: Vec<f32> = v.iter().map(|x| *x as f32).collect();
    out.resize(n, 0.0);
    out
}

/// Q1 (null where unknown) and contact ratio by grasp id, from the metrics input.
fn metrics_by_grasp(
    ctx: &ShardContext<'_>,
) -> Result<HashMap<u64, (Option<f32>, f32)>, StageError> {
    let mut out = HashMap::new();
    for b in ctx.input("metrics")?.read_all()? {
        let ids = column::<UInt64Array>(&b, "grasp_id")?;
        let q1 = column::<Float32Array>(&b, "q1")?;
        let ratio = column::<Float32Array>(&b, "contact_ratio")?;
        for i in 0..b.num_rows() {
            let q = q1.is_valid(i).then(|| q1.value(i));
            out.insert(ids.value(i), (q, ratio.value(i)));
        }
    }
    Ok(out)
}
