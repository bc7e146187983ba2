//! `multigrasp bench store`: write and commit grasp-like rows through the real pipeline
//! engine (stage `synthetic_grasps`, sharded, on all cores), then time a filter + group-by
//! query through the same code as `multigrasp query`, in process and as a command, and the
//! read-time checks of the table's files (quick: size, footer, touched files rehashed; full:
//! every file rehashed).

use std::path::PathBuf;
use std::time::Instant;

use super::{BenchOptions, Figure, median};
use crate::pipeline::{self, Collect, PipelineSpec, RunOptions};
use crate::store::{Dataset, query_dataset};

/// The query that is timed.
pub const QUERY: &str = "SELECT split, n_objects, count(*) AS grasps, avg(energy) AS mean_energy, \
     max(pen_mm) AS max_pen_mm FROM grasps WHERE accepted AND pen_mm < 5.0 \
     GROUP BY split, n_objects ORDER BY split, n_objects";

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let rows = opts.size.unwrap_or(1_000_000);
    let runs = opts.runs.max(1);
    let jobs = opts
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let shards = (jobs * 4).max(4);
    let scratch: PathBuf = opts
        .dir
        .clone()
        .unwrap_or_else(std::env::temp_dir)
        .join(format!("multigrasp-bench-store-{}", std::process::id()));
    let registry = crate::stages::builtin();
    let (mut write_s, mut query_s, mut query_cli_s) = (Vec::new(), Vec::new(), Vec::new());
    let (mut quick_s, mut full_s) = (Vec::new(), Vec::new());
    let mut bytes = 0u64;
    for run in 0..runs {
        let _ = std::fs::remove_dir_all(&scratch);
        let text = format!(
            "[pipeline]\nname = \"bench-store\"\ndataset = \"{}\"\nseed = {run}\n\n\
             [[stage]]\nid = \"grasps\"\nkind = \"synthetic_grasps\"\n\
             params = {{ rows = {rows} }}\nshards = {{ count = {shards} }}\n",
            scratch.display()
        );
        let spec = PipelineSpec::parse(std::path::Path::new("<bench store>"), &text)?;
        let p = pipeline::Pipeline::resolve(spec, &registry, crate::store::SchemaSet::builtin())?;
        let quiet = Collect::default();
        let t = Instant::now();
        pipeline::run(
            &p,
            &RunOptions {
                jobs: Some(jobs),
                ..Default::default()
            },
            &quiet,
        )?;
        let w = t.elapsed().as_secs_f64();
        write_s.push(w);

        let ds = Dataset::open(&scratch)?;
        let snap = ds.latest()?;
        anyhow::ensure!(
            snap.tables["grasps"].rows == rows,
            "wrote {} rows, expected {rows}",
            snap.tables["grasps"].rows
        );
        bytes = snap.tables["grasps"].files.iter().map(|f| f.bytes).sum();
        let q = query_dataset(&ds, QUERY)?;
        anyhow::ensure!(q.frame.height() > 0, "the benchmark query returned no rows");
        query_s.push(q.elapsed.as_secs_f64());
        // What the read-time checks cost on this table: the quick one every reader runs
        // (size, footer magic, a rehash only of files touched since the commit) and the full
        // rehash a pipeline run does of the tables its stages read.
        let table = &snap.tables["grasps"];
        let t = Instant::now();
        ds.check_files_quick([table])?;
        quick_s.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        ds.check_files_full([table])?;
        full_s.push(t.elapsed().as_secs_f64());

        // The same query as a user runs it: a fresh `multigrasp query` process.
        if let Ok(exe) = std::env::current_exe() {
            let t = Instant::now();
            let out = std::process::Command::new(exe)
                .args([
                    "query",
                    &scratch.to_string_lossy(),
                    QUERY,
                    "--format",
                    "csv",
                ])
                .output()?;
            anyhow::ensure!(
                out.status.success(),
                "multigrasp query failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            query_cli_s.push(t.elapsed().as_secs_f64());
        }
        if opts.verbose {
            eprintln!(
                "run {}/{runs}: write+commit {w:.3} s ({:.0} rows/s), query {:.3} s, command {:.3} s",
                run + 1,
                rows as f64 / w,
                query_s.last().copied().unwrap_or(f64::NAN),
                query_cli_s.last().copied().unwrap_or(f64::NAN),
            );
        }
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let w = median(&mut write_s);
    let mut figures = vec![
        Figure::new("store", "rows", rows as f64, "rows"),
        Figure::new("store", "write_rows_per_s", rows as f64 / w, "rows/s"),
        Figure::new("store", "write_commit_s", w, "s"),
        Figure::new("store", "bytes_per_row", bytes as f64 / rows as f64, "B"),
        Figure::new("store", "query_s", median(&mut query_s), "s"),
        Figure::new("store", "check_quick_s", median(&mut quick_s), "s"),
        Figure::new("store", "check_full_s", median(&mut full_s), "s"),
    ];
    if !query_cli_s.is_empty() {
        figures.push(Figure::new(
            "store",
            "query_command_s",
            median(&mut query_cli_s),
            "s",
        ));
    }
    figures.push(Figure::new("store", "threads", jobs as f64, "threads"));
    figures.push(Figure::new("store", "runs", runs as f64, "runs"));
    Ok(figures)
}
