//! `multigrasp run`, `run-shard` and `commit`.

use std::process::ExitCode;

use crate::pipeline::{self, Progress, RunOptions};

use super::PipelineArg;

/// Arguments of `multigrasp run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pipeline: PipelineArg,
    /// Run this stage and the stages it depends on, nothing after it.
    #[arg(long, value_name = "STAGE", conflicts_with = "only")]
    until: Option<String>,
    /// Run only this stage, on the committed versions of its inputs (repeatable).
    #[arg(long, value_name = "STAGE")]
    only: Vec<String>,
    /// Rerun this stage even if it is fresh (repeatable).
    #[arg(long, value_name = "STAGE")]
    force: Vec<String>,
    /// Worker threads (default: all cores).
    #[arg(short = 'j', long, value_name = "N")]
    jobs: Option<usize>,
    /// Print nothing but errors.
    #[arg(short, long)]
    quiet: bool,
}

pub(super) fn run(a: RunArgs) -> anyhow::Result<ExitCode> {
    let p = a.pipeline.load()?;
    let progress = Progress::stderr(a.quiet);
    let opts = RunOptions {
        until: a.until,
        only: a.only,
        force: a.force,
        jobs: a.jobs,
    };
    let summary = pipeline::run(&p, &opts, &progress)?;
    if !a.quiet {
        eprintln!(
            "{}: {} ran, {} fresh; dataset {} at snapshot {} (log {})",
            p.spec.name,
            summary.ran.len(),
            summary.skipped.len(),
            p.spec.dataset.display(),
            summary.snapshot,
            summary.log.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `multigrasp run-shard`.
#[derive(Debug, clap::Args)]
pub struct RunShardArgs {
    #[command(flatten)]
    pipeline: PipelineArg,
    /// The stage.
    #[arg(long, value_name = "STAGE")]
    stage: String,
    /// Shard index, from 0.
    #[arg(long, value_name = "I")]
    shard: u32,
    /// Number of shards the stage has (a check against the pipeline file).
    #[arg(long, value_name = "N")]
    of: u32,
}

pub(super) fn run_shard(a: RunShardArgs) -> anyhow::Result<ExitCode> {
    let p = a.pipeline.load()?;
    let progress = Progress::stderr(true);
    let (fragment, cached) = pipeline::run_shard(&p, &a.stage, a.shard, a.of, &progress)?;
    println!(
        "{} shard {}/{}: {} {}",
        a.stage,
        a.shard,
        a.of,
        if cached { "already done," } else { "done," },
        fragment.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `multigrasp commit`.
#[derive(Debug, clap::Args)]
pub struct CommitArgs {
    #[command(flatten)]
    pipeline: PipelineArg,
    /// The stage whose shards are all in staging.
    #[arg(long, value_name = "STAGE")]
    stage: String,
}

pub(super) fn commit(a: CommitArgs) -> anyhow::Result<ExitCode> {
    let p = a.pipeline.load()?;
    let progress = Progress::stderr(false);
    let snapshot = pipeline::commit(&p, &a.stage, &progress)?;
    println!("{}: committed as snapshot {snapshot}", a.stage);
    Ok(ExitCode::SUCCESS)
}
