//! The training set: near-duplicates dropped, combinations capped round-robin, the
//! selection independent of row order; the stage's tables agree with their inputs
//! (keypoints, posed object clouds, statistics) and bad parameters are refused.

use std::path::Path;

use arrow_array::{Array, FixedSizeListArray, Float32Array, RecordBatch, UInt64Array};
use multigrasp::generate::{Candidate, keypoint_stats, select};
use multigrasp::store::Dataset;

use crate::common::*;

fn cand(id: u64, placement: u64, combo: &str, energy: f64, shift_mm: f32) -> Candidate {
    Candidate {
        id,
        placement,
        combo: combo.into(),
        energy,
        keypoints: (0..93)
            .map(|i| i as f32 * 0.001 + shift_mm / 1000.0)
            .collect(),
    }
}

#[test]
fn near_duplicates_go_and_combinations_are_capped_round_robin() {
    let cands = vec![
        cand(1, 10, "a+b", 2.0, 0.0),
        cand(2, 10, "a+b", 1.0, 0.5), // within 1 mm of grasp 1 and lower: it stays, 1 goes
        cand(3, 10, "a+b", 3.0, 5.0),
        cand(4, 11, "a+b", 1.5, 0.0), // another placement: no duplicate of 1 or 2
        cand(5, 11, "a+b", 0.5, 9.0),
        cand(6, 20, "c+d", 9.0, 0.0),
    ];
    assert_eq!(select(&cands, 0.001, None), vec![1, 2, 3, 4, 5]);
    assert_eq!(select(&cands, 0.0, None), vec![0, 1, 2, 3, 4, 5]);
    // Cap 3 for a+b: placement 10's best (2), placement 11's best (5), then 10's next (3).
    assert_eq!(select(&cands, 0.001, Some(3)), vec![1, 2, 4, 5]);
    // Row order does not matter.
    let mut rev = cands.clone();
    rev.reverse();
    let ids = |v: &[Candidate], k: Vec<usize>| -> Vec<u64> {
        let mut out: Vec<u64> = k.into_iter().map(|i| v[i].id).collect();
        out.sort();
        out
    };
    assert_eq!(
        ids(&rev, select(&rev, 0.001, Some(3))),
        ids(&cands, select(&cands, 0.001, Some(3)))
    );
    let st = keypoint_stats(cands.iter().map(|c| c.keypoints.as_slice()));
    assert_eq!(st.count, 6);
    assert!(
        (st.mean[0] - (0.5 + 5.0 + 9.0) / 6000.0).abs() < 1e-7,
        "{}",
        st.mean[0]
    );
    assert!(st.std.iter().all(|s| *s > 0.0));
}

fn floats(b: &RecordBatch, name: &str) -> (Vec<f32>, usize) {
    let a = b
        .column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let v = a.values().as_any().downcast_ref::<Float32Array>().unwrap();
    (v.values().to_vec(), a.value_length() as usize)
}

/// (grasp id, keypoints) of every row of a table.
fn keypoints_by_id(ds: &Path, table: &str) -> Vec<(u64, Vec<f32>)> {
    let mut out = Vec::new();
    for b in read_table(ds, table) {
        let ids = b
            .column_by_name("grasp_id")
            .unwrap()
            .as_any()
            .downcast_ref::<UInt64Array>()
            .unwrap()
            .clone();
        let (k, n) = floats(&b, "keypoints");
        for i in 0..b.num_rows() {
            out.push((ids.value(i), k[i * n..(i + 1) * n].to_vec()));
        }
    }
    out
}

fn pipeline(ds: &Path, assemble: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\", \"duck\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"], [\"duck\", \"duck\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 5, steps = 200, mala_steps = 150 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"trainset\"\nkind = \"assemble\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", object_points = \"objects\", metrics = \"metrics\" }}\n\
         params = {{ {assemble} }}\n",
        header("asm", ds, 4)
    )
}

#[test]
fn the_trainset_tables_agree_with_their_inputs() {
    let s = Scratch::new("assemble");
    let ds = s.join("ds");
    let all_splits =
        "splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"]";
    let file = write_pipeline(
        &s.path,
        "asm",
        &pipeline(
            &ds,
            &format!("{all_splits}, accepted_only = false, dedup_mm = 0.0, points_per_object = 64"),
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    // Every grasp (no dedup, no filter): 2 placements x 5.
    assert_eq!(query_count(&d, "SELECT count(*) AS n FROM trainset"), 10);
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM trainset t JOIN metrics m ON t.grasp_id = m.grasp_id \
             WHERE t.contact_ratio = m.contact_ratio AND t.split = m.split"
        ),
        10
    );
    // Keypoints as in the grasps table, statistics over them.
    let by_id: std::collections::HashMap<u64, Vec<f32>> =
        keypoints_by_id(&ds, "filtered").into_iter().collect();
    let mut sum = vec![0.0f64; 93];
    let trainset = keypoints_by_id(&ds, "trainset");
    for (id, k) in &trainset {
        assert_eq!(k.len(), 93);
        assert_eq!(k, &by_id[id]);
        for c in 0..93 {
            sum[c] += f64::from(k[c]);
        }
    }
    let rows = trainset.len();
    let stats = read_table(&ds, "keypoint_stats");
    let (mean, _) = floats(&stats[0], "mean");
    for c in 0..93 {
        assert!(
            (f64::from(mean[c]) - sum[c] / rows as f64).abs() < 1e-6,
            "coordinate {c}"
        );
    }
    // One cloud per (placement, object slot), 64 points, posed: on the table or above it,
    // within the objects' reach of the common centre, normals of unit length.
    assert_eq!(
        query_count(&d, "SELECT count(*) AS n FROM trainset_points"),
        4
    );
    for b in read_table(&ds, "trainset_points") {
        let (p, n) = floats(&b, "points");
        let (nr, _) = floats(&b, "normals");
        assert_eq!(n, 64 * 3);
        for j in 0..p.len() / 3 {
            assert!(
                p[3 * j + 2] > -0.001,
                "point below the table: {}",
                p[3 * j + 2]
            );
            assert!(p[3 * j].abs() < 0.2 && p[3 * j + 1].abs() < 0.2);
            let len = (nr[3 * j].powi(2) + nr[3 * j + 1].powi(2) + nr[3 * j + 2].powi(2)).sqrt();
            assert!((len - 1.0).abs() < 1e-3, "{len}");
        }
    }
    // Same-object pair: the two slots name the same object id.
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM (SELECT placement_id, count(DISTINCT object_id) AS k, max(name) AS nm FROM trainset_points GROUP BY placement_id) WHERE nm = 'duck' AND k = 1"
        ),
        1
    );
    // Only the train split with defaults (accepted, 1 mm dedup): a subset.
    let file = write_pipeline(&s.path, "asm2", &pipeline(&ds, "dedup_mm = 1.0"));
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    let kept = query_count(&d, "SELECT count(*) AS n FROM trainset");
    let eligible = query_count(
        &d,
        "SELECT count(*) AS n FROM filtered WHERE accepted AND split = 'train'",
    );
    assert!(kept <= eligible, "{kept} > {eligible}");
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM trainset WHERE split <> 'train'"
        ),
        0
    );
}

#[test]
fn bad_assembly_parameters_are_refused() {
    let s = Scratch::new("assemblebad");
    let ds = s.join("ds");
    for (name, params, expect) in [
        ("split", "splits = [\"tran\"]", "unknown split \"tran\""),
        ("nosplit", "splits = []", "params.splits"),
        ("dedup", "dedup_mm = nan", "params.dedup_mm"),
        ("cap", "max_per_combo = 0", "params.max_per_combo"),
        (
            "points",
            "points_per_object = 0",
            "params.points_per_object",
        ),
    ] {
        let file = write_pipeline(&s.path, name, &pipeline(&ds, params));
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(expect), "{name}: {}", stderr(&out));
        assert!(!ds.exists(), "{name}: nothing written");
    }
}
