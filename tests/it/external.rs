//! External readers: DuckDB and polars from PyPI read a committed table folder by glob,
//! FixedSizeList columns included, and DuckDB's `parquet_kv_metadata` shows the lineage.
//! `.ci/run` installs them (`pip install duckdb polars`).

use std::process::Command;

use multigrasp::pipeline::RunOptions;
use multigrasp::store::{Dataset, query_dataset};

use crate::common::*;

const SCRIPT: &str = r#"
import json, sys
ds = sys.argv[1]
glob = ds + "/grasps/*.parquet"
out = {}
import duckdb
con = duckdb.connect()
(out["duck_rows"], out["duck_energy"], out["duck_state_min"], out["duck_state_max"],
 out["duck_kp_min"], out["duck_kp_max"]) = con.execute(
    f"SELECT count(*), sum(energy), min(len(state)), max(len(state)), min(len(keypoints)), "
    f"max(len(keypoints)) FROM read_parquet('{glob}')"
).fetchone()
out["duck_state_type"] = str(con.execute(f"SELECT typeof(state) FROM read_parquet('{glob}') LIMIT 1").fetchone()[0])
out["duck_state0"] = con.execute(f"SELECT state[1] FROM read_parquet('{glob}') ORDER BY grasp_id LIMIT 1").fetchone()[0]
kv = con.execute(
    f"SELECT file_name, decode(key) AS k, decode(value) AS v FROM parquet_kv_metadata('{glob}')"
).fetchall()
out["kv_files"] = len({r[0] for r in kv})
out["kv"] = {r[1]: r[2] for r in kv if r[1] in ("schema", "stage", "stage_key", "code_version", "params", "inputs")}
import polars as pl
lf = pl.scan_parquet(glob)
df = lf.select(pl.len().alias("n"), pl.col("energy").sum().alias("e")).collect()
out["polars_rows"] = int(df["n"][0])
out["polars_energy"] = float(df["e"][0])
schema = lf.collect_schema()
out["polars_state_type"] = str(schema["state"])
out["polars_kp_width"] = schema["keypoints"].size
print(json.dumps(out))
"#;

#[test]
fn duckdb_and_polars_read_committed_tables_by_glob() {
    let python = require!(
        "external::duckdb_and_polars_read_committed_tables_by_glob",
        crate::provision::python_readers()
    );
    let s = Scratch::new("external");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("ext", &ds, 4000, 3));
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions::default(),
    );
    let d = Dataset::open(&ds).unwrap();
    let snap = d.latest().unwrap();
    let q = query_dataset(&d, "SELECT sum(energy) AS e FROM grasps").unwrap();
    let energy = q
        .frame
        .column("e")
        .unwrap()
        .get(0)
        .unwrap()
        .extract::<f64>()
        .unwrap();
    let q = query_dataset(&d, "SELECT state FROM grasps ORDER BY grasp_id LIMIT 1").unwrap();
    let state0 = match q.frame.column("state").unwrap().get(0).unwrap() {
        polars::prelude::AnyValue::Array(s, _) => s.f32().unwrap().get(0).unwrap(),
        other => panic!("{other:?}"),
    };

    let out = Command::new(&python)
        .args(["-c", SCRIPT, ds.to_str().unwrap()])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    assert!(
        out.status.success(),
        "the reader script failed (are duckdb and polars installed? `pip install duckdb polars`; .ci/run does it):\n{}",
        stderr(&out)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["duck_rows"], 4000);
    assert_eq!(v["polars_rows"], 4000);
    assert_eq!(
        (&v["duck_state_min"], &v["duck_state_max"]),
        (&31.into(), &31.into())
    );
    assert_eq!(
        (&v["duck_kp_min"], &v["duck_kp_max"]),
        (&93.into(), &93.into())
    );
    // Parquet has no fixed-size list type: DuckDB reads the vectors as lists of floats
    // (polars restores the fixed size from the Arrow schema stored in the file).
    assert_eq!(v["duck_state_type"], "FLOAT[]");
    assert_eq!(v["polars_state_type"], "Array(Float32, shape=(31,))");
    assert_eq!(v["polars_kp_width"], 93);
    for key in ["duck_energy", "polars_energy"] {
        let e = v[key].as_f64().unwrap();
        assert!(
            (e - energy).abs() < 1e-3 * energy.abs(),
            "{key}: {e} vs {energy}"
        );
    }
    assert!((v["duck_state0"].as_f64().unwrap() - f64::from(state0)).abs() < 1e-7);
    // Lineage readable from SQL, on every file.
    assert_eq!(v["kv_files"], 3);
    let kv = &v["kv"];
    assert_eq!(kv["schema"], "synthetic_grasps");
    assert_eq!(kv["stage"], "gen");
    assert_eq!(kv["stage_key"], snap.tables["grasps"].key.as_str());
    assert_eq!(kv["code_version"], "1");
    let params: serde_json::Value = serde_json::from_str(kv["params"].as_str().unwrap()).unwrap();
    assert_eq!(params["rows"], 4000);
    assert_eq!(kv["inputs"], "{}");
}
