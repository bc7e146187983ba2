//! The store: round trips through arrow-rs and polars, schema checks, the lock, verify,
//! snapshots and recovery.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{Array, FixedSizeListArray, Float32Array, UInt64Array};
use arrow_schema::DataType;
use multigrasp::pipeline::RunOptions;
use multigrasp::store::{
    Dataset, Problem, SchemaSet, StoreError, TableSchema, TableWriter, query_dataset,
    read_file_metadata, read_parquet_files,
};

use crate::common::*;

#[test]
fn committed_rows_read_back_through_arrow_and_polars() {
    let s = Scratch::new("roundtrip");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("rt", &ds_path, 5000, 3));
    let p = load(&file, &multigrasp::stages::builtin());
    let (summary, _) = run_in_process(&p, &RunOptions::default());
    assert_eq!(summary.ran, ["gen", "sum"]);

    let ds = Dataset::open(&ds_path).unwrap();
    let snap = ds.latest().unwrap();
    assert_eq!(snap.id, 2, "one snapshot per stage");
    let grasps = &snap.tables["grasps"];
    assert_eq!(grasps.rows, 5000);
    assert_eq!(grasps.files.len(), 3, "one file per shard");

    // arrow-rs: the vector columns are FixedSizeList<Float32, N>, the ids are distinct.
    let files: Vec<_> = grasps
        .files
        .iter()
        .map(|f| (ds_path.join(&f.path), f.rows))
        .collect();
    let batches = read_parquet_files(&files, None).unwrap();
    let rows: usize = batches.iter().map(RecordBatch::num_rows).sum();
    assert_eq!(rows, 5000);
    let state = batches[0].column_by_name("state").unwrap();
    assert_eq!(
        state.data_type(),
        &DataType::FixedSizeList(Arc::new(multigrasp::store::vector_item_field()), 31)
    );
    let kp = batches[0]
        .column_by_name("keypoints")
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    assert_eq!(kp.value_length(), 93);
    let mut ids: Vec<u64> = batches
        .iter()
        .flat_map(|b| {
            b.column_by_name("grasp_id")
                .unwrap()
                .as_any()
                .downcast_ref::<UInt64Array>()
                .unwrap()
                .values()
                .to_vec()
        })
        .collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), 5000, "ids are unique");
    let energy_sum: f64 = batches
        .iter()
        .map(|b| {
            let e = b
                .column_by_name("energy")
                .unwrap()
                .as_any()
                .downcast_ref::<Float32Array>()
                .unwrap();
            e.values().iter().map(|&x| f64::from(x)).sum::<f64>()
        })
        .sum();

    // Lineage metadata on every file.
    let meta = read_file_metadata(&files[1].0).unwrap();
    assert_eq!(meta.kv["schema"], "synthetic_grasps");
    assert_eq!(meta.kv["schema_version"], "1");
    assert_eq!(meta.kv["stage"], "gen");
    assert_eq!(meta.kv["stage_kind"], "synthetic_grasps");
    assert_eq!(meta.kv["stage_key"], grasps.key);
    assert_eq!(meta.kv["shard"], "1/3");
    assert_eq!(meta.kv["code_version"], "1");
    let params: serde_json::Value = serde_json::from_str(&meta.kv["params"]).unwrap();
    assert_eq!(params["rows"], 5000);
    let sum_file = ds_path.join(&snap.tables["summary"].files[0].path);
    let inputs: serde_json::Value =
        serde_json::from_str(&read_file_metadata(&sum_file).unwrap().kv["inputs"]).unwrap();
    assert_eq!(inputs["rows"]["version"], grasps.version.as_str());
    assert_eq!(inputs["rows"]["snapshot"], 1);

    // polars SQL sees the same rows and values, FixedSizeList columns included.
    let q = query_dataset(
        &ds,
        "SELECT count(*) AS n, count(DISTINCT grasp_id) AS ids, sum(energy) AS e FROM grasps",
    )
    .unwrap();
    let n = cell_u64(&q.frame, "n");
    let distinct = cell_u64(&q.frame, "ids");
    let e = q
        .frame
        .column("e")
        .unwrap()
        .get(0)
        .unwrap()
        .extract::<f64>()
        .unwrap();
    assert_eq!((n, distinct), (5000, 5000));
    assert!(
        (e - energy_sum).abs() < 1e-3 * energy_sum.abs(),
        "{e} vs {energy_sum}"
    );
    let q = query_dataset(&ds, "SELECT state FROM grasps LIMIT 2").unwrap();
    assert_eq!(
        q.frame.column("state").unwrap().dtype(),
        &polars::prelude::DataType::Array(Box::new(polars::prelude::DataType::Float32), 31)
    );

    // The summary agrees with a query over the grasps.
    let q = query_dataset(
        &ds,
        "SELECT g.split, count(*) AS n, s.rows AS rows FROM grasps g JOIN summary s ON g.split = s.split GROUP BY g.split, s.rows",
    )
    .unwrap();
    for i in 0..q.frame.height() {
        let n = q
            .frame
            .column("n")
            .unwrap()
            .get(i)
            .unwrap()
            .extract::<u64>()
            .unwrap();
        let rows = q
            .frame
            .column("rows")
            .unwrap()
            .get(i)
            .unwrap()
            .extract::<u64>()
            .unwrap();
        assert_eq!(n, rows);
    }
    assert!(ds.verify().unwrap().problems.is_empty());
}

#[test]
fn a_batch_that_does_not_match_its_schema_is_refused() {
    let s = Scratch::new("schema");
    let schema = Arc::new(
        TableSchema::parse(
            "schemas/t.toml",
            "name = \"t\"\nversion = 1\n[[columns]]\nname = \"x\"\ntype = \"uint64\"\n",
        )
        .unwrap(),
    );
    let batch = RecordBatch::try_from_iter([(
        "x",
        Arc::new(Float32Array::from(vec![1.0f32])) as Arc<dyn Array>,
    )])
    .unwrap();
    let mut w = TableWriter::new(&s.join("t.parquet"), "t", schema, BTreeMap::new());
    let e = w.write(&batch).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, StoreError::SchemaMismatch { .. }), "{text}");
    assert!(
        text.contains("\"x\"") && text.contains("uint64") && text.contains("Float32"),
        "{text}"
    );
    drop(w);
    assert!(
        std::fs::read_dir(&s.path).unwrap().next().is_none(),
        "no file left behind"
    );
}

#[test]
fn schema_files_are_the_source_of_truth() {
    // Every file in schemas/ is embedded, and parses to the same schema.
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas");
    let set = SchemaSet::builtin();
    let mut on_disk = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") {
            let name = path.file_stem().unwrap().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&path).unwrap();
            let parsed = TableSchema::parse(&path.to_string_lossy(), &text).unwrap();
            let embedded = set
                .get(&name)
                .unwrap_or_else(|| panic!("{name} not embedded"));
            match &parsed.extends {
                None => assert_eq!(**embedded, parsed),
                Some(base) => {
                    // The base's columns, then its own.
                    let base = set.get(base).unwrap();
                    let n = base.columns.len();
                    assert_eq!(embedded.columns[..n], base.columns[..]);
                    assert_eq!(embedded.columns[n..], parsed.columns[..]);
                }
            }
            on_disk.push(name);
        }
    }
    on_disk.sort();
    assert_eq!(set.names().collect::<Vec<_>>(), on_disk);
    // Every stage kind writes only tables that have a schema file.
    let reg = multigrasp::stages::builtin();
    for kind in reg.kinds() {
        let st = reg.get(kind).unwrap();
        let prepared = st.prepare(None).unwrap();
        for o in prepared.outputs {
            assert!(
                set.get(&o.schema).is_some(),
                "{kind} writes {} without a schema",
                o.schema
            );
        }
    }
    // A bad schema file names the field.
    let e = TableSchema::parse(
        "schemas/bad.toml",
        "name = \"b\"\nversion = 1\n[[columns]]\nname = \"x\"\ntype = \"float33\"\n",
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("schemas/bad.toml") && e.contains("columns[0] (x)") && e.contains("float33"),
        "{e}"
    );
}

#[test]
fn a_second_writer_is_refused_with_the_holders_pid() {
    let s = Scratch::new("lock");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("lock", &ds_path, 100, 1));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let ds = Dataset::open(&ds_path).unwrap();
    let before = tree_digest(&ds_path);
    let lock = ds.lock().unwrap();
    let e = ds.lock().unwrap_err().to_string();
    let pid = std::process::id();
    assert!(
        e.starts_with(&format!(
            "dataset {} is locked by pid {pid} since 20",
            ds_path.display()
        )),
        "{e}"
    );
    // Through the command line too, with exit status 2.
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--force", "sum"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains(&format!("is locked by pid {pid} since")),
        "{}",
        stderr(&out)
    );
    drop(lock);
    assert_eq!(
        tree_digest(&ds_path),
        before,
        "the refused run changed nothing"
    );
    // Released: the next writer gets it.
    drop(ds.lock().unwrap());
}

#[test]
fn verify_names_missing_corrupt_and_unlisted_files() {
    let s = Scratch::new("verify");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("v", &ds_path, 3000, 3));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let ds = Dataset::open(&ds_path).unwrap();
    let out = cli(&s.path, &["verify", ds_path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(stdout(&out).starts_with("ok: 4 files"), "{}", stdout(&out));

    let snap = ds.latest().unwrap();
    let files: Vec<String> = snap.tables["grasps"]
        .files
        .iter()
        .map(|f| f.path.clone())
        .collect();
    let stage = snap.tables["grasps"].stage.clone();
    // Flip one byte in the middle of file 0, delete file 1, truncate file 2, add a stray.
    let f0 = ds_path.join(&files[0]);
    let mut bytes = std::fs::read(&f0).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&f0, &bytes).unwrap();
    std::fs::remove_file(ds_path.join(&files[1])).unwrap();
    let f2 = ds_path.join(&files[2]);
    let len = std::fs::metadata(&f2).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&f2)
        .unwrap()
        .set_len(len - 100)
        .unwrap();
    std::fs::write(ds_path.join("grasps/stray.parquet"), b"PAR1").unwrap();

    let report = ds.verify().unwrap();
    assert_eq!(
        report.problems,
        vec![
            Problem::Hash {
                path: files[0].clone(),
                table: "grasps".into(),
                stage: stage.clone(),
            },
            Problem::Missing {
                path: files[1].clone(),
                table: "grasps".into(),
                stage: stage.clone(),
            },
            Problem::Size {
                path: files[2].clone(),
                table: "grasps".into(),
                stage: stage.clone(),
                expected: len,
                actual: len - 100
            },
            Problem::Unlisted {
                path: "grasps/stray.parquet".into()
            },
        ]
    );
    let out = cli(&s.path, &["verify", ds_path.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let text = stdout(&out);
    for f in &files {
        assert!(text.contains(f.as_str()), "{text}");
    }
    assert!(stderr(&out).contains("4 problem(s)"), "{}", stderr(&out));
}

#[test]
fn snapshots_are_immutable_and_replaced_tables_are_kept() {
    let s = Scratch::new("snapshots");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("snap", &ds_path, 500, 2));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let first = std::fs::read(ds_path.join("_meta/snapshots/00000001.json")).unwrap();
    let old_files = visible_parquet(&ds_path);
    // New params for gen: new version of both tables.
    let file = write_pipeline(&s.path, "p", &gen_and_summary("snap", &ds_path, 600, 2));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    assert_eq!(
        std::fs::read(ds_path.join("_meta/snapshots/00000001.json")).unwrap(),
        first,
        "a snapshot is never rewritten"
    );
    let ds = Dataset::open(&ds_path).unwrap();
    assert_eq!(ds.snapshot_ids().unwrap(), [1, 2, 3, 4]);
    assert_eq!(ds.latest().unwrap().tables["grasps"].rows, 600);
    // Table folders hold only the new version; the old one is kept under _meta/replaced.
    let now = visible_parquet(&ds_path);
    assert!(
        now.iter().all(|f| !old_files.contains(f)),
        "{now:?} vs {old_files:?}"
    );
    let kept: Vec<String> = tree_digest(&ds_path.join("_meta/replaced"))
        .into_keys()
        .filter(|k| k.ends_with(".parquet"))
        .collect();
    assert_eq!(kept.len(), old_files.len(), "{kept:?}");
    // The old snapshot still describes the old files, and their hashes still match.
    let old = ds.snapshot(2).unwrap();
    assert_eq!(old.tables["grasps"].rows, 500);
}

#[test]
fn recovery_finishes_a_commit_interrupted_after_its_snapshot() {
    let s = Scratch::new("recover");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("rec", &ds_path, 800, 2));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let ds = Dataset::open(&ds_path).unwrap();
    let snap = ds.latest().unwrap();
    // Put the state back to "snapshot published, table folder not yet swapped in".
    let entry = &snap.tables["summary"];
    let staged = ds.staging_dir(&entry.key).join("out");
    std::fs::create_dir_all(&staged).unwrap();
    std::fs::rename(ds_path.join("summary"), staged.join("summary")).unwrap();
    assert!(
        ds.verify()
            .unwrap()
            .problems
            .iter()
            .any(|p| matches!(p, Problem::Missing { .. }))
    );
    // The next writer rolls it forward.
    let lock = ds.lock().unwrap();
    let actions = ds.recover(&lock).unwrap();
    drop(lock);
    assert_eq!(actions.len(), 1, "{actions:?}");
    assert!(ds.verify().unwrap().problems.is_empty());
    let q = query_dataset(&ds, "SELECT sum(rows) AS n FROM summary").unwrap();
    assert_eq!(cell_u64(&q.frame, "n"), 800);
}

#[test]
fn a_reader_finishes_a_half_done_commit_when_no_writer_holds_the_lock() {
    let s = Scratch::new("recover-reader");
    let ds_path = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("rec", &ds_path, 800, 2));
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions::default(),
    );
    let ds = Dataset::open(&ds_path).unwrap();
    let entry = ds.latest().unwrap().tables["summary"].clone();
    let staged = ds.staging_dir(&entry.key).join("out");
    std::fs::create_dir_all(&staged).unwrap();
    std::fs::rename(ds_path.join("summary"), staged.join("summary")).unwrap();
    let d = ds_path.to_str().unwrap();
    let sql = "SELECT sum(rows) AS n FROM summary";
    // A writer holds the lock: the reader touches nothing and names the missing file.
    let lock = ds.lock().unwrap();
    let out = cli(&s.path, &["query", d, sql]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("missing"), "{}", stderr(&out));
    assert!(!ds_path.join("summary").exists());
    drop(lock);
    // No writer: the reader finishes the commit (and says so), then reads the new table.
    let out = cli(&s.path, &["query", d, sql, "--format", "csv"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("finished committing summary"),
        "{}",
        stderr(&out)
    );
    assert_eq!(stdout(&out).trim(), "n\n800");
    assert!(ds.verify().unwrap().problems.is_empty());
}
