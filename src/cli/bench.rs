//! `multigrasp bench NAME`: throughput figures, as text or one JSON object per line.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::bench::{BENCHES, BenchOptions};

/// Arguments of `multigrasp bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Benchmark name (`multigrasp bench list` lists them).
    name: String,
    /// One JSON object per figure: {"bench", "metric", "value", "unit"}.
    #[arg(long)]
    json: bool,
    /// Repetitions; figures are medians.
    #[arg(long, default_value_t = 3)]
    runs: usize,
    /// Problem size (rows for `store`).
    #[arg(long)]
    size: Option<u64>,
    /// Worker threads (default: all cores).
    #[arg(short = 'j', long)]
    jobs: Option<usize>,
    /// Scratch directory (default: the system temp directory).
    #[arg(long)]
    dir: Option<PathBuf>,
}

pub(super) fn bench(a: BenchArgs) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    if a.name == "list" {
        for (name, about) in BENCHES {
            writeln!(out, "{name:10} {about}")?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; benchmark figures need --release");
    }
    let figures = crate::bench::run(
        &a.name,
        &BenchOptions {
            runs: a.runs,
            size: a.size,
            jobs: a.jobs,
            dir: a.dir,
            verbose: !a.json,
        },
    )?;
    for f in figures {
        if a.json {
            writeln!(out, "{}", serde_json::to_string(&f)?)?;
        } else {
            writeln!(
                out,
                "{:10} {:20} {:>16.4} {}",
                f.bench, f.metric, f.value, f.unit
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
