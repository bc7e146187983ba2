//! Helpers shared by the integration tests: scratch directories, pipeline files, runs of
//! the real binary, and digests of whole directory trees.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use multigrasp::object::{CompileOptions, ObjectModel, default_objects, place};
use multigrasp::pipeline::{self, Collect, Event, Pipeline, Registry, RunOptions, RunSummary};
use multigrasp::scene::Scene;
use multigrasp::store::{Dataset, read_parquet_files};

/// A scratch directory removed on drop.
pub struct Scratch {
    pub path: PathBuf,
}

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        static N: AtomicUsize = AtomicUsize::new(0);
        let path = std::env::temp_dir().join(format!(
            "multigrasp-it-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap();
        Scratch { path }
    }

    pub fn join(&self, p: &str) -> PathBuf {
        self.path.join(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// The rows of a table of the dataset's latest snapshot, read back from its Parquet files.
pub fn read_table(ds: &Path, table: &str) -> Vec<arrow_array::RecordBatch> {
    let d = Dataset::open(ds).unwrap();
    let snap = d.latest().unwrap();
    let t = &snap.tables[table];
    let files: Vec<_> = t.files.iter().map(|f| (ds.join(&f.path), f.rows)).collect();
    read_parquet_files(&files, None).unwrap()
}

/// The BLAKE3 hashes of a table's files in the dataset's latest snapshot.
pub fn table_hashes(ds: &Path, table: &str) -> Vec<String> {
    let d = Dataset::open(ds).unwrap();
    let snap = d.latest().unwrap();
    snap.tables[table]
        .files
        .iter()
        .map(|f| f.blake3.clone())
        .collect()
}

/// The first file named `name` under `dir`, at any depth.
pub fn find_file(dir: &Path, name: &str) -> Option<PathBuf> {
    for e in std::fs::read_dir(dir).ok()?.flatten() {
        let p = e.path();
        if p.is_dir() {
            if let Some(f) = find_file(&p, name) {
                return Some(f);
            }
        } else if p.file_name().is_some_and(|n| n == name) {
            return Some(p);
        }
    }
    None
}

/// The `multigrasp` binary built with these tests.
pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_multigrasp")
}

/// Runs the binary with arguments in `cwd`.
pub fn cli(cwd: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("the binary runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A pipeline header for dataset `dataset`.
pub fn header(name: &str, dataset: &Path, seed: u64) -> String {
    format!(
        "[pipeline]\nname = \"{name}\"\ndataset = \"{}\"\nseed = {seed}\n\n",
        dataset.display()
    )
}

/// Writes a pipeline file and returns its path.
pub fn write_pipeline(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

/// Loads a pipeline against a registry.
pub fn load(file: &Path, registry: &Registry) -> Pipeline {
    pipeline::load(file, registry, None).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs a pipeline in process and returns the summary and every event.
pub fn run_in_process(p: &Pipeline, opts: &RunOptions) -> (RunSummary, Vec<Event>) {
    let events = Collect::default();
    let summary = pipeline::run(p, opts, &events).unwrap_or_else(|e| panic!("run failed: {e}"));
    let events = events.0.into_inner().unwrap();
    (summary, events)
}

/// Ids of the stages that started (ran) according to some events.
pub fn started(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::StageStart { stage, .. } => Some(stage.clone()),
            _ => None,
        })
        .collect()
}

/// Ids of the stages skipped as fresh.
pub fn skipped(events: &[Event]) -> Vec<String> {
    events
        .iter()
        .filter_map(|e| match e {
            Event::StageSkip { stage, .. } => Some(stage.clone()),
            _ => None,
        })
        .collect()
}

/// Every file and directory under `dir` with a hash of its bytes (directories: "dir").
pub fn tree_digest(dir: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let rel = e
                .path()
                .strip_prefix(dir)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            if e.file_type().unwrap().is_dir() {
                out.insert(rel, "dir".into());
                stack.push(e.path());
            } else {
                let bytes = std::fs::read(e.path()).unwrap();
                out.insert(rel, blake3::hash(&bytes).to_hex().to_string());
            }
        }
    }
    out
}

/// Parquet files under the table folders of a dataset (not `_meta`), relative paths.
pub fn visible_parquet(dataset: &Path) -> Vec<String> {
    let mut v: Vec<String> = tree_digest(dataset)
        .into_keys()
        .filter(|k| !k.starts_with("_meta") && k.ends_with(".parquet"))
        .collect();
    v.sort();
    v
}

/// A small two-stage pipeline: synthetic grasps (sharded) and their per-split summary.
pub fn gen_and_summary(name: &str, dataset: &Path, rows: u64, shards: u32) -> String {
    format!(
        "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = {rows} }}\n\
         shards = {{ count = {shards} }}\n\n\
         [[stage]]\nid = \"sum\"\nkind = \"table_summary\"\ninputs = {{ rows = \"gen\" }}\n",
        header(name, dataset, 7)
    )
}

/// Two default objects placed on the table (seeded); one object when `a == b`.
pub fn pair_scene(a: &str, b: &str, seed: u64) -> Scene {
    let models: Vec<Arc<ObjectModel>> = default_objects()
        .into_iter()
        .filter(|d| d.name == a || d.name == b)
        .map(|d| {
            Arc::new(
                d.compile(Path::new("."), &CompileOptions::default())
                    .unwrap(),
            )
        })
        .collect();
    let refs: Vec<&ObjectModel> = models.iter().map(|m| m.as_ref()).collect();
    let combo: Vec<usize> = (0..models.len()).collect();
    let placed = place(&refs, &combo, 0.0375, 0.002, seed, 5000).unwrap();
    Scene::from_placed(&models, &placed, 256)
}

/// The unsigned integer in the first row of `column` of a query result.
pub fn cell_u64(frame: &polars::prelude::DataFrame, column: &str) -> u64 {
    frame
        .column(column)
        .unwrap_or_else(|e| panic!("{column}: {e}"))
        .get(0)
        .unwrap()
        .extract::<u64>()
        .unwrap()
}

/// Every value of `column` of a query result, in row order, through `value`.
fn column_values<T>(
    frame: &polars::prelude::DataFrame,
    column: &str,
    value: impl Fn(polars::prelude::AnyValue) -> T,
) -> Vec<T> {
    let c = frame
        .column(column)
        .unwrap_or_else(|e| panic!("{column}: {e}"));
    (0..frame.height())
        .map(|i| value(c.get(i).unwrap()))
        .collect()
}

/// Every value of a string `column` of a query result, in row order.
pub fn column_strings(frame: &polars::prelude::DataFrame, column: &str) -> Vec<String> {
    column_values(frame, column, |v| v.str_value().to_string())
}

/// Every value of an integer `column` of a query result, in row order, as i64.
pub fn column_i64(frame: &polars::prelude::DataFrame, column: &str) -> Vec<i64> {
    column_values(frame, column, |v| v.extract::<i64>().unwrap())
}

/// The single number a `SELECT count(*) AS n ...` query over a dataset returns.
pub fn query_count(d: &multigrasp::store::Dataset, sql: &str) -> u64 {
    let q = multigrasp::store::query_dataset(d, sql).unwrap_or_else(|e| panic!("{sql}: {e}"));
    cell_u64(&q.frame, "n")
}

/// Prints a test's figures and keeps them in `<target>/tmp/figures/<name>.txt`, which
/// `.ci/run` prints after the tests (a passing test's output is captured): the figures the
/// README's "Reliability" section quotes.
pub fn figures(name: &str, text: &str) {
    println!("{text}");
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("figures");
    let _ = std::fs::create_dir_all(&dir);
    let _ = std::fs::write(dir.join(format!("{name}.txt")), format!("{text}\n"));
}
