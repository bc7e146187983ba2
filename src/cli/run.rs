//! `multigrasp run` (in this process, in worker processes, or on Slurm), `run-shard`,
//! `commit`, and the commit step of a Slurm submission.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::pipeline::executor::{self, SlurmOptions, Submitted};
use crate::pipeline::{self, Progress, RunOptions};

use super::PipelineArg;

/// Where the shards of a run are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExecutorArg {
    /// Threads of this process (the default).
    Local,
    /// `-j N` worker processes of `multigrasp run-shard` on this machine.
    Processes,
    /// Slurm: one job array per stage over `run-shard`, a commit job after it.
    Slurm,
}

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
    /// Worker threads (local) or worker processes (processes); default: all cores.
    #[arg(short = 'j', long, value_name = "N")]
    jobs: Option<usize>,
    /// Print nothing but errors.
    #[arg(short, long)]
    quiet: bool,
    /// Where shards run: this process, worker processes, or Slurm job arrays.
    #[arg(long, value_enum, default_value = "local")]
    executor: ExecutorArg,
    /// Slurm: submit to this partition.
    #[arg(long, value_name = "P")]
    partition: Option<String>,
    /// Slurm: at most N shards of a stage run at once.
    #[arg(long, value_name = "N")]
    array_limit: Option<u32>,
    /// Slurm: one more argument for every sbatch call (repeatable), e.g. --sbatch-arg=--time=1:00:00.
    #[arg(long, value_name = "ARG", allow_hyphen_values = true)]
    sbatch_arg: Vec<String>,
    /// Slurm: take over an unfinished submission, resubmitting only missing or failed shards.
    /// Processes: accepted (finished shards in staging are never recomputed).
    #[arg(long)]
    resume: bool,
    /// Slurm: follow the submission until it is done or failed (exit 0 or 2).
    #[arg(long)]
    wait: bool,
}

pub(super) fn run(a: RunArgs) -> anyhow::Result<ExitCode> {
    let slurm_only =
        a.partition.is_some() || a.array_limit.is_some() || !a.sbatch_arg.is_empty() || a.wait;
    if a.executor != ExecutorArg::Slurm && slurm_only {
        anyhow::bail!("--partition, --array-limit, --sbatch-arg and --wait need --executor slurm");
    }
    let p = a.pipeline.load()?;
    let progress = Progress::stderr(a.quiet);
    let opts = RunOptions {
        until: a.until,
        only: a.only,
        force: a.force,
        jobs: a.jobs,
    };
    let quiet = a.quiet;
    let say = |line: &str| {
        if !quiet {
            eprintln!("{line}");
        }
    };
    match a.executor {
        ExecutorArg::Local => {}
        ExecutorArg::Processes => {
            let workers = a
                .jobs
                .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let s =
                executor::run_processes(&a.pipeline.pipeline, &p, &opts, workers, &progress, &say)?;
            say(&format!(
                "{}: {} ran in worker processes; dataset {} at snapshot {}",
                p.spec.name,
                s.ran.len(),
                p.spec.dataset.display(),
                s.snapshot
            ));
            if !quiet {
                eprint!("{}", next_steps(&p.spec.dataset, &p.spec.name));
            }
            return Ok(ExitCode::SUCCESS);
        }
        ExecutorArg::Slurm => {
            let slurm = SlurmOptions {
                partition: a.partition,
                array_limit: a.array_limit,
                sbatch_args: a.sbatch_arg,
            };
            return submit(
                &a.pipeline.pipeline,
                &p,
                &opts,
                &slurm,
                a.resume,
                a.wait,
                &say,
            );
        }
    }
    // A stage that fails names the pipeline file it belongs to (its parameters are there).
    // (Errors that already start with the file's path, as the pipeline's own checks do, keep
    // their words.)
    let file = a.pipeline.pipeline.display().to_string();
    let summary = pipeline::run(&p, &opts, &progress).map_err(|e| {
        if e.to_string().starts_with(&file) {
            anyhow::Error::new(e)
        } else {
            anyhow::Error::new(e).context(format!("pipeline {file}"))
        }
    })?;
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
        eprint!("{}", next_steps(&p.spec.dataset, &p.spec.name));
    }
    Ok(ExitCode::SUCCESS)
}

/// What to type next to look at a dataset a run wrote: its report in the terminal and as
/// HTML, and a picture of its best grasp when it has a metrics table; each command on a
/// line of its own under a shell comment that says what it does (so the lines can be pasted
/// as they are). The commands name this binary as it can be typed here (`multigrasp` when
/// it is on PATH, else its path).
pub(super) fn next_steps(dataset: &Path, name: &str) -> String {
    let ds = crate::text::shell_word(&dataset.display().to_string());
    let bin = typed_binary();
    let html = crate::text::shell_word(&format!("{name}-report"));
    let mut lines = vec![
        (
            format!("{bin} report {ds}"),
            "Table I: quality, time and success per source and split".to_string(),
        ),
        (
            format!("{bin} report {ds} --html {html}"),
            format!("the same with plots and pictures: then open {html}/index.html"),
        ),
    ];
    let best = crate::store::Dataset::open(dataset)
        .and_then(|d| d.latest())
        .ok()
        .and_then(|snap| super::report::synthesis_metrics_table(&snap));
    if let Some(table) = best {
        lines.push((
            format!(
                "{bin} render {ds} --table {table} --order-by \"q1 DESC NULLS LAST\" -o best.png"
            ),
            "the grasp with the highest Q1, as a picture (best.png)".to_string(),
        ));
    }
    let mut out = format!("next, to look at {ds}:\n");
    for (cmd, what) in lines {
        out.push_str(&format!("  # {what}\n  {cmd}\n"));
    }
    out
}

/// This binary as a user would type it from the current directory.
fn typed_binary() -> String {
    let Ok(exe) = std::env::current_exe() else {
        return "multigrasp".into();
    };
    let on_path = exe.parent().is_some_and(|dir| {
        std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|d| d == dir))
    });
    let name = exe.file_name().map(|n| n.to_string_lossy().into_owned());
    if on_path && let Some(n) = name {
        return n;
    }
    let shown = std::env::current_dir()
        .ok()
        .and_then(|cwd| exe.strip_prefix(&cwd).ok().map(Path::to_path_buf))
        .unwrap_or(exe);
    crate::text::shell_word(&shown.display().to_string())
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
    pipeline::shards::catch_termination();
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

fn submit(
    file: &std::path::Path,
    p: &pipeline::Pipeline,
    opts: &RunOptions,
    slurm: &SlurmOptions,
    resume: bool,
    wait: bool,
    say: &dyn Fn(&str),
) -> anyhow::Result<ExitCode> {
    let (path, sub) = match executor::submit_slurm(file, p, opts, slurm, resume)? {
        Submitted::Nothing => {
            println!(
                "{}: every selected stage is fresh; nothing submitted",
                p.spec.name
            );
            return Ok(ExitCode::SUCCESS);
        }
        Submitted::Started(path, sub) => (path, sub),
    };
    println!("submission {} ({})", sub.id, path.display());
    if let Some(st) = sub.stages.first() {
        match &st.array_job {
            Some(job) => println!(
                "{}: shards {} of {} as array job {job}, commit job {} (logs in {})",
                st.stage,
                list(&st.submitted),
                st.shards,
                st.commit_job.as_deref().unwrap_or("-"),
                st.logs
            ),
            None => println!(
                "{}: all {} shards already in staging; commit job {}",
                st.stage,
                st.shards,
                st.commit_job.as_deref().unwrap_or("-")
            ),
        }
    }
    if !wait {
        println!(
            "each commit job submits the next stale stage; follow with `multigrasp status {}`",
            file.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let done = executor::wait_for(&path, p, say)?;
    let committed: Vec<String> = done
        .stages
        .iter()
        .map(|s| {
            format!(
                "{} (snapshot {})",
                s.stage,
                s.committed_in.map_or("-".into(), |c| c.to_string())
            )
        })
        .collect();
    println!("submission {} done: {}", done.id, committed.join(", "));
    Ok(ExitCode::SUCCESS)
}

/// Shard indices as `0,1,5`.
pub(super) fn list(shards: &[u32]) -> String {
    shards
        .iter()
        .map(u32::to_string)
        .collect::<Vec<_>>()
        .join(",")
}

/// Arguments of the commit job of a Slurm submission (not for people).
#[derive(Debug, clap::Args)]
pub struct SubmissionStepArgs {
    /// The submission record.
    record: PathBuf,
    /// The stage whose array this job follows.
    #[arg(long, value_name = "STAGE")]
    stage: String,
}

pub(super) fn submission_step(a: SubmissionStepArgs) -> anyhow::Result<ExitCode> {
    let sub = executor::read_submission(&a.record)?;
    let registry = crate::stages::builtin();
    let p = pipeline::load(
        std::path::Path::new(&sub.pipeline),
        &registry,
        Some(std::path::Path::new(&sub.dataset)),
    )?;
    let progress = Progress::stderr(false);
    match executor::submission_step(&a.record, &p, &a.stage, &progress)? {
        Some(snapshot) => println!("{}: committed as snapshot {snapshot}", a.stage),
        None => println!("submission {} is no longer running: nothing to do", sub.id),
    }
    Ok(ExitCode::SUCCESS)
}
