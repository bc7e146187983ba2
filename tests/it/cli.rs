//! The command line: query formats, show, lineage, status, run-shard + commit, bench; the
//! shipped pipeline files.

use std::path::Path;
use std::process::Command;

use multigrasp::store::Dataset;

use crate::common::*;

fn committed(s: &Scratch) -> (std::path::PathBuf, std::path::PathBuf) {
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("cli", &ds, 1000, 2));
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    (ds, file)
}

#[test]
fn query_prints_table_csv_json_and_parquet() {
    let s = Scratch::new("query");
    let (ds, _) = committed(&s);
    let d = ds.to_str().unwrap();
    let sql = "SELECT split, rows FROM summary ORDER BY split";
    let expected = Dataset::open(&ds).unwrap();
    let q = multigrasp::store::query_dataset(&expected, sql).unwrap();
    let splits: Vec<String> = (0..q.frame.height())
        .map(|i| {
            q.frame
                .column("split")
                .unwrap()
                .get(i)
                .unwrap()
                .str_value()
                .to_string()
        })
        .collect();
    let rows: Vec<u64> = (0..q.frame.height())
        .map(|i| {
            q.frame
                .column("rows")
                .unwrap()
                .get(i)
                .unwrap()
                .extract::<u64>()
                .unwrap()
        })
        .collect();
    assert_eq!(rows.iter().sum::<u64>(), 1000);

    let out = cli(&s.path, &["query", d, sql, "--format", "csv"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let mut want = String::from("split,rows\n");
    for (sp, r) in splits.iter().zip(&rows) {
        want.push_str(&format!("{sp},{r}\n"));
    }
    assert_eq!(stdout(&out), want);

    let out = cli(&s.path, &["query", d, sql, "--format", "json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v.as_array().unwrap().len(), splits.len());
    assert_eq!(v[0]["split"], splits[0].as_str());
    assert_eq!(v[0]["rows"], rows[0]);
    let out = cli(&s.path, &["query", d, sql, "--format", "ndjson"]);
    assert_eq!(stdout(&out).lines().count(), splits.len());
    assert!(stdout(&out).starts_with("{\"split\":"), "column order kept");

    // Aligned table: header, rule, rows, count; numbers right-aligned.
    let out = cli(&s.path, &["query", d, sql]);
    let text = stdout(&out);
    let lines: Vec<&str> = text.lines().collect();
    assert!(
        lines[0].starts_with("split") && lines[0].ends_with("rows"),
        "{text}"
    );
    assert!(lines[1].chars().all(|c| c == '-' || c == ' '));
    assert_eq!(lines.len(), splits.len() + 3);
    assert_eq!(lines.last().unwrap(), &format!("({} rows)", splits.len()));
    let width = lines[0].len();
    assert!(
        lines[2..lines.len() - 1].iter().all(|l| l.len() == width),
        "{text}"
    );

    // Vectors are shown, abbreviated in the table and whole in JSON.
    let out = cli(
        &s.path,
        &[
            "query",
            d,
            "SELECT state FROM grasps LIMIT 1",
            "--format",
            "json",
        ],
    );
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v[0]["state"].as_array().unwrap().len(), 31);
    let out = cli(&s.path, &["query", d, "SELECT state FROM grasps LIMIT 1"]);
    assert!(stdout(&out).contains("… (31)]"), "{}", stdout(&out));

    // Parquet to a file, readable again.
    let pq = s.join("out.parquet");
    let out = cli(
        &s.path,
        &[
            "query",
            d,
            sql,
            "--format",
            "parquet",
            "-o",
            pq.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let meta = multigrasp::store::read_file_metadata(&pq).unwrap();
    assert_eq!(meta.rows as usize, splits.len());

    // An unknown table: exit 2 and the list of tables.
    let out = cli(&s.path, &["query", d, "SELECT * FROM nope"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("grasps, summary"), "{}", stderr(&out));
    // Bad SQL: exit 2.
    let out = cli(&s.path, &["query", d, "SELEC 1"]);
    assert_eq!(out.status.code(), Some(2));
    // Not a dataset.
    let out = cli(&s.path, &["query", s.path.to_str().unwrap(), "SELECT 1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("is not a multigrasp dataset"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn show_lineage_and_status_describe_the_dataset() {
    let s = Scratch::new("describe");
    let (ds, file) = committed(&s);
    let d = ds.to_str().unwrap();
    let snap = Dataset::open(&ds).unwrap().latest().unwrap();

    let out = cli(&s.path, &["show", d]);
    let text = stdout(&out);
    assert!(text.contains("at snapshot 2"), "{text}");
    let grasps_line = text.lines().find(|l| l.starts_with("grasps ")).unwrap();
    let cols: Vec<&str> = grasps_line.split_whitespace().collect();
    assert_eq!(cols[1], "1000", "{grasps_line}");
    assert_eq!(cols[2], "2", "two files");
    assert!(text.contains("stage sum (table_summary)"), "{text}");

    let out = cli(&s.path, &["lineage", d, "summary"]);
    let text = stdout(&out);
    assert!(
        text.contains("stage   sum (kind table_summary v1)"),
        "{text}"
    );
    assert!(
        text.contains(&format!("key     {}", snap.tables["summary"].key)),
        "{text}"
    );
    assert!(
        text.contains("input   rows <- grasps (snapshot 1)"),
        "{text}"
    );
    assert!(
        text.contains("stage   gen (kind synthetic_grasps v1)"),
        "{text}"
    );
    assert!(text.contains("\"rows\":1000"), "params shown: {text}");
    let out = cli(&s.path, &["lineage", d, "summary", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&stdout(&out)).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    assert_eq!(v[1]["record"]["params"]["rows"], 1000);
    let out = cli(&s.path, &["lineage", d, "nope"]);
    assert_eq!(out.status.code(), Some(2));

    let out = cli(&s.path, &["status", file.to_str().unwrap()]);
    let text = stdout(&out);
    assert!(
        text.lines()
            .any(|l| l.starts_with("gen ") && l.contains("fresh")),
        "{text}"
    );
    // Change gen's rows: gen stale for its params, sum for its input.
    let text2 = std::fs::read_to_string(&file)
        .unwrap()
        .replace("rows = 1000", "rows = 1001");
    std::fs::write(&file, text2).unwrap();
    let out = cli(&s.path, &["status", file.to_str().unwrap()]);
    let text = stdout(&out);
    assert!(
        text.contains("stale    params: rows 1000 -> 1001"),
        "{text}"
    );
    assert!(text.contains("stale    inputs: gen is stale"), "{text}");
    // status ran nothing.
    assert_eq!(Dataset::open(&ds).unwrap().latest().unwrap().id, 2);
}

#[test]
fn run_shard_in_separate_processes_then_commit() {
    let s = Scratch::new("shards");
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = 900 }}\nshards = {{ count = 3 }}\n",
        header("sh", &ds, 5)
    );
    let file = write_pipeline(&s.path, "sh", &text);
    let f = file.to_str().unwrap();
    // The dataset must exist first (a cluster run creates it with the upstream stages).
    let out = cli(
        &s.path,
        &[
            "run-shard",
            f,
            "--stage",
            "gen",
            "--shard",
            "0",
            "--of",
            "3",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("does not exist"), "{}", stderr(&out));
    multigrasp::store::Dataset::open_or_create(&ds).unwrap();

    // Wrong shard count is refused.
    let out = cli(
        &s.path,
        &[
            "run-shard",
            f,
            "--stage",
            "gen",
            "--shard",
            "0",
            "--of",
            "4",
        ],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("gives this stage 3 shards"),
        "{}",
        stderr(&out)
    );
    // Commit before all shards exist names the missing ones.
    let children: Vec<_> = (0..2)
        .map(|i| {
            std::process::Command::new(bin())
                .args([
                    "run-shard",
                    f,
                    "--stage",
                    "gen",
                    "--shard",
                    &i.to_string(),
                    "--of",
                    "3",
                ])
                .current_dir(&s.path)
                .output()
        })
        .collect();
    for c in children {
        assert!(c.unwrap().status.success());
    }
    assert!(
        visible_parquet(&ds).is_empty(),
        "shards are not visible before commit"
    );
    let out = cli(&s.path, &["commit", f, "--stage", "gen"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("1 of 3 shards are not in staging (missing: 2)"),
        "{}",
        stderr(&out)
    );
    let out = cli(
        &s.path,
        &[
            "run-shard",
            f,
            "--stage",
            "gen",
            "--shard",
            "2",
            "--of",
            "3",
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let out = cli(
        &s.path,
        &[
            "run-shard",
            f,
            "--stage",
            "gen",
            "--shard",
            "2",
            "--of",
            "3",
        ],
    );
    assert!(stdout(&out).contains("already done"), "{}", stdout(&out));
    let out = cli(&s.path, &["commit", f, "--stage", "gen"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    // Same files as a local run.
    let local = s.join("local");
    let lfile = write_pipeline(
        &s.path,
        "local",
        &text.replace(&ds.display().to_string(), &local.display().to_string()),
    );
    let out = cli(&s.path, &["run", lfile.to_str().unwrap()]);
    assert!(out.status.success());
    let a = Dataset::open(&ds).unwrap().latest().unwrap();
    let b = Dataset::open(&local).unwrap().latest().unwrap();
    let files = |s: &multigrasp::store::Snapshot| {
        s.tables["grasps"]
            .files
            .iter()
            .map(|f| (f.path.clone(), f.blake3.clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(files(&a), files(&b));
    // And a run afterwards finds it fresh.
    let out = cli(&s.path, &["run", f]);
    assert!(stderr(&out).contains("0 ran, 1 fresh"), "{}", stderr(&out));
}

#[test]
fn bench_store_prints_one_json_object_per_figure() {
    let s = Scratch::new("bench");
    let out = cli(
        &s.path,
        &[
            "bench",
            "store",
            "--json",
            "--size",
            "3000",
            "--runs",
            "1",
            "--dir",
            s.path.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let figures: Vec<serde_json::Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    for f in &figures {
        assert_eq!(f["bench"], "store");
        assert!(
            f["metric"].is_string() && f["value"].is_number() && f["unit"].is_string(),
            "{f}"
        );
    }
    let metric = |m: &str| {
        figures.iter().find(|f| f["metric"] == m).unwrap()["value"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(metric("rows"), 3000.0);
    assert!(metric("write_rows_per_s") > 0.0);
    assert!(metric("query_s") > 0.0);
    let out = cli(&s.path, &["bench", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("unknown benchmark \"nope\" (benchmarks: store"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn bench_rl_times_the_evaluation_and_the_training_geometry() {
    let s = Scratch::new("benchrl");
    let out = cli(
        &s.path,
        &["bench", "rl", "--json", "--size", "8", "--runs", "1"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let figures: Vec<serde_json::Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let metric = |m: &str| {
        figures
            .iter()
            .find(|f| f["metric"] == m)
            .unwrap_or_else(|| panic!("no figure {m} in {figures:?}"))["value"]
            .as_f64()
            .unwrap()
    };
    // Every figure of the evaluation geometry has its training-geometry twin.
    let plain: Vec<&str> = figures
        .iter()
        .filter_map(|f| f["metric"].as_str())
        .filter(|m| !m.starts_with("train_geometry_"))
        .collect();
    assert!(plain.contains(&"control_steps_per_s"), "{plain:?}");
    for m in &plain {
        let twin = metric(&format!("train_geometry_{m}"));
        assert!(twin.is_finite(), "{m}: {twin}");
    }
    for prefix in ["", "train_geometry_"] {
        assert_eq!(metric(&format!("{prefix}environments")), 8.0);
        assert!(metric(&format!("{prefix}tasks")) >= 1.0);
        let success = metric(&format!("{prefix}scripted_success"));
        assert!((0.0..=1.0).contains(&success), "{success}");
        let env = metric(&format!("{prefix}control_steps_per_s"));
        let loop_rate = metric(&format!("{prefix}training_steps_per_s"));
        assert!(
            env > 0.0 && loop_rate > 0.0 && loop_rate < env,
            "{env} {loop_rate}"
        );
    }
}

#[test]
fn the_shipped_pipelines_load_and_quick_ends_in_rollouts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut names = Vec::new();
    for e in std::fs::read_dir(&root).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "toml") {
            let p = load(&path, &multigrasp::stages::builtin());
            names.push(path.file_name().unwrap().to_string_lossy().to_string());
            if names.last().unwrap() == "quick.toml" {
                let last = p.stages.last().unwrap();
                assert_eq!(last.kind, "rollout");
                assert_eq!(last.inputs["grasps"].stage, "filter", "{:?}", last.inputs);
            }
        }
    }
    names.sort();
    assert!(names.contains(&"quick.toml".to_string()), "{names:?}");
    assert!(names.len() >= 3, "{names:?}");
}

#[test]
fn only_the_counting_binary_counts_allocations() {
    let s = Scratch::new("benchalloc");
    let figures = |exe: &str| -> Vec<serde_json::Value> {
        let out = Command::new(exe)
            .args(["bench", "kinematics", "--json", "--runs", "1"])
            .current_dir(&s.path)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        stdout(&out)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let allocs = |f: &[serde_json::Value]| {
        f.iter()
            .find(|f| f["metric"] == "allocations_per_evaluation")
            .map(|f| f["value"].as_f64().unwrap())
    };
    // The production binary has the system allocator: no figure.
    assert_eq!(allocs(&figures(bin())), None);
    // The counting one measures the kinematics loop: it allocates nothing.
    assert_eq!(
        allocs(&figures(env!("CARGO_BIN_EXE_multigrasp-counting"))),
        Some(0.0)
    );
}
