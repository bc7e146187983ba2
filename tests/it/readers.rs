//! Readers during commits: DuckDB and polars (from PyPI) read `grasps/*.parquet` in a loop,
//! by the glob the README's examples use, while the multigrasp binary commits twenty new
//! snapshots of that table. Every read that returns rows must return one whole snapshot:
//! the files of one stage key, all of its shards, and exactly its row count. A read may
//! fail (a file listed by the glob is swapped out before it is opened): such a read returns
//! nothing and is counted, never a mix of two snapshots.

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};

use multigrasp::store::Dataset;

use crate::common::*;

/// Reads `DS/grasps/*.parquet` until `STOP` exists, then prints one JSON object: the reads
/// (per read, the key, files and rows of each stage key it saw) and the failed reads.
const SCRIPT: &str = r#"
import json, os, sys
lib, ds, stop = sys.argv[1], sys.argv[2], sys.argv[3]
glob = ds + "/grasps/*.parquet"
key = r"part-([0-9a-f]+)-\d+-of-(\d+)\.parquet"
reads, failed = [], []
if lib == "duckdb":
    import duckdb
    con = duckdb.connect()
    def read():
        return con.execute(
            f"SELECT regexp_extract(filename, '{key}', 1) AS k, "
            f"max(CAST(regexp_extract(filename, '{key}', 2) AS INTEGER)) AS of, "
            f"count(DISTINCT filename) AS files, count(*) AS n "
            f"FROM read_parquet('{glob}', filename=true) GROUP BY k"
        ).fetchall()
else:
    import polars as pl
    def read():
        df = (pl.scan_parquet(glob, include_file_paths="f")
                .group_by(pl.col("f").str.extract(key, 1).alias("k"))
                .agg(pl.col("f").str.extract(key, 2).cast(pl.Int64).max().alias("of"),
                     pl.col("f").n_unique().alias("files"), pl.len().alias("n"))
                .collect())
        return df.rows()
while not os.path.exists(stop):
    try:
        reads.append([list(r) for r in read()])
    except Exception as e:
        failed.append(type(e).__name__ + ": " + str(e).splitlines()[0][:200])
print(json.dumps({"reads": reads, "failed": failed}))
"#;

fn pipeline(ds: &std::path::Path, i: u64) -> String {
    // Each commit a different row count, so that a table of mixed or missing shards shows.
    gen_and_summary("readers", ds, 3000 + 97 * i, 3)
}

#[test]
fn duckdb_and_polars_reading_during_twenty_commits_never_see_a_mixed_table() {
    let python = require!(
        "readers::duckdb_and_polars_reading_during_twenty_commits_never_see_a_mixed_table",
        crate::provision::python_readers()
    );
    let s = Scratch::new("readers");
    let ds = s.join("ds");
    let file = s.join("p.toml");
    let commit = |i: u64| {
        std::fs::write(&file, pipeline(&ds, i)).unwrap();
        let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
        assert_eq!(out.status.code(), Some(0), "commit {i}: {}", stderr(&out));
    };
    commit(0);
    let stop = s.join("stop");
    let start = |lib: &str| -> Child {
        Command::new(&python)
            .args(["-c", SCRIPT, lib, ds.to_str().unwrap()])
            .arg(&stop)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot run {python}: {e}"))
    };
    let readers = [("duckdb", start("duckdb")), ("polars", start("polars"))];
    // Let both import and read the first snapshot before the commits begin.
    std::thread::sleep(std::time::Duration::from_secs(3));
    for i in 1..=20 {
        commit(i);
    }
    std::fs::write(&stop, "").unwrap();

    // Every committed snapshot's key and row count.
    let d = Dataset::open(&ds).unwrap();
    let mut committed: BTreeMap<String, u64> = BTreeMap::new();
    for n in d.snapshot_ids().unwrap() {
        let snap = d.snapshot(n).unwrap();
        let t = &snap.tables["grasps"];
        committed.insert(t.key[..12].to_string(), t.rows);
    }
    assert_eq!(committed.len(), 21, "{committed:?}");

    let mut figures = Vec::new();
    for (lib, child) in readers {
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "{lib} reader: {}", stderr(&out));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let reads = v["reads"].as_array().unwrap();
        let failed = v["failed"].as_array().unwrap();
        let mut seen = std::collections::BTreeSet::new();
        for read in reads {
            let groups = read.as_array().unwrap();
            assert_eq!(groups.len(), 1, "{lib}: one read saw two snapshots: {read}");
            let g = groups[0].as_array().unwrap();
            let key = g[0].as_str().unwrap();
            let (of, files, rows) = (g[1].as_u64(), g[2].as_u64(), g[3].as_u64());
            assert_eq!(
                (of, files),
                (Some(3), Some(3)),
                "{lib}: a read with missing shards: {read}"
            );
            assert_eq!(
                committed.get(key).copied(),
                rows,
                "{lib}: a read of snapshot {key} with another row count: {read}"
            );
            seen.insert(key.to_string());
        }
        for f in failed {
            // A glob that listed files of a snapshot swapped out before they were opened.
            let f = f.as_str().unwrap();
            assert!(
                f.contains("No such file")
                    || f.contains("No files found")
                    || f.contains("not found")
                    || f.contains("does not exist")
                    || f.contains("IO Error"),
                "{lib}: a read failed for another reason: {f}"
            );
        }
        assert!(
            seen.len() >= 10 && reads.len() >= 40,
            "{lib}: {} reads saw only {} snapshots",
            reads.len(),
            seen.len()
        );
        figures.push(format!(
            "{lib}: {} whole reads of {} of the 21 snapshots, {} reads failed (file swapped out), 0 mixed or partial",
            reads.len(),
            seen.len(),
            failed.len()
        ));
        if let Some(f) = failed.first() {
            figures.push(format!("  e.g. {}", f.as_str().unwrap_or("")));
        }
    }
    crate::common::figures(
        "readers",
        &format!("readers during 20 commits:\n  {}", figures.join("\n  ")),
    );
}
