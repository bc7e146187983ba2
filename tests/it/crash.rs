//! Crash safety: `multigrasp run` killed with SIGKILL in the middle of a sharded stage,
//! then rerun, gives exactly the rows of a clean run; nothing partial is ever visible.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use multigrasp::store::{Dataset, query_dataset};

use crate::common::*;

/// gen (committed quickly) -> slow (16 slow shards).
fn pipeline_text(ds: &Path) -> String {
    format!(
        "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = 4000 }}\nshards = {{ count = 4 }}\n\n\
         [[stage]]\nid = \"slow\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = 32000, delay_ms = 150 }}\n\
         shards = {{ count = 16 }}\noutputs = {{ grasps = \"slow_grasps\" }}\n\n\
         [[stage]]\nid = \"sum\"\nkind = \"table_summary\"\ninputs = {{ rows = \"slow\" }}\n",
        header("crash", ds, 11)
    )
}

fn shard_done_count(ds: &Path) -> usize {
    let Ok(rd) = std::fs::read_dir(ds.join("_meta/runs")) else {
        return 0;
    };
    rd.filter_map(Result::ok)
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .map(|t| {
            t.lines()
                .filter(|l| l.contains("\"shard_done\"") && l.contains("\"slow\""))
                .count()
        })
        .sum()
}

/// Everything of a table, in a canonical order, as CSV text.
fn table_csv(ds: &Path, table: &str) -> String {
    let d = Dataset::open(ds).unwrap();
    let mut q = query_dataset(
        &d,
        &format!(
            "SELECT grasp_id, placement_id, split, energy, pen_mm FROM {table} ORDER BY grasp_id"
        ),
    )
    .unwrap();
    let mut out = Vec::new();
    multigrasp::store::write_result(&mut q.frame, multigrasp::store::OutputFormat::Csv, &mut out)
        .unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn a_killed_run_resumes_to_exactly_the_clean_result() {
    let s = Scratch::new("crash");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "crash", &pipeline_text(&ds));

    let mut child = Command::new(bin())
        .args(["run", file.to_str().unwrap(), "-j", "2", "--quiet"])
        .current_dir(&s.path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while shard_done_count(&ds) < 4 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the run made no progress"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it was killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let done_before_kill = shard_done_count(&ds);
    assert!(
        done_before_kill < 16,
        "killed mid-stage ({done_before_kill} shards done)"
    );

    // What a reader can see now: exactly the committed `gen` table, nothing of `slow`.
    let d = Dataset::open(&ds).unwrap();
    let snap = d.latest().unwrap();
    assert_eq!(snap.id, 1, "only gen was committed");
    let listed: Vec<String> = snap
        .tables
        .values()
        .flat_map(|t| t.files.iter().map(|f| f.path.clone()))
        .collect();
    assert_eq!(
        visible_parquet(&ds),
        listed,
        "no partial or uncommitted files visible"
    );
    assert!(d.verify().unwrap().problems.is_empty());

    // Rerun: the finished shards are reused, the rest computed.
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "-j", "2"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let log_dir = ds.join("_meta/runs");
    let mut logs: Vec<_> = std::fs::read_dir(&log_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    logs.sort();
    let last = std::fs::read_to_string(logs.last().unwrap()).unwrap();
    let events: Vec<serde_json::Value> = last
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .collect();
    let start = events
        .iter()
        .find(|e| e["event"] == "stage_start" && e["stage"] == "slow")
        .expect("slow ran again");
    let cached = start["cached"].as_u64().unwrap();
    assert!(
        cached >= 4,
        "resumed from the finished shards (cached {cached})"
    );
    let computed = events
        .iter()
        .filter(|e| e["event"] == "shard_done" && e["stage"] == "slow")
        .count() as u64;
    assert_eq!(
        computed + cached,
        16,
        "each shard computed once more at most"
    );
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "stage_skip" && e["stage"] == "gen"),
        "gen was fresh"
    );

    // A clean run elsewhere gives the same rows and the same stage keys.
    let clean = s.join("clean");
    let clean_file = write_pipeline(&s.path, "clean", &pipeline_text(&clean));
    let out = cli(
        &s.path,
        &["run", clean_file.to_str().unwrap(), "-j", "2", "--quiet"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let a = Dataset::open(&ds).unwrap().latest().unwrap();
    let b = Dataset::open(&clean).unwrap().latest().unwrap();
    for t in ["grasps", "slow_grasps", "summary"] {
        assert_eq!(a.tables[t].key, b.tables[t].key, "stage key of {t}");
        assert_eq!(
            a.tables[t].version, b.tables[t].version,
            "content version of {t}"
        );
        assert_eq!(a.tables[t].rows, b.tables[t].rows);
        let hashes = |s: &multigrasp::store::Snapshot| {
            s.tables[t]
                .files
                .iter()
                .map(|f| f.blake3.clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(hashes(&a), hashes(&b), "identical files for {t}");
    }
    assert_eq!(a.tables["slow_grasps"].rows, 32000);
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(
        &d,
        "SELECT count(*) AS n, count(DISTINCT grasp_id) AS u FROM slow_grasps",
    )
    .unwrap();
    let n = cell_u64(&q.frame, "n");
    let u = cell_u64(&q.frame, "u");
    assert_eq!((n, u), (32000, 32000), "no duplicates");
    assert_eq!(
        table_csv(&ds, "slow_grasps"),
        table_csv(&clean, "slow_grasps")
    );
    assert_eq!(visible_parquet(&ds).len(), visible_parquet(&clean).len());
    assert!(d.verify().unwrap().problems.is_empty());
    // Staging is empty again.
    let staging = ds.join("_meta/staging");
    assert!(
        !staging.exists() || std::fs::read_dir(&staging).unwrap().next().is_none(),
        "staging left over"
    );
}
