//! The `multigrasp` command line: flags defined once with clap, one file per subcommand.
//!
//! Exit status is a contract: 0 success, 2 any error (bad input, refused or failed work),
//! with a message on stderr that names the file and field at fault. A closed stdout
//! (`multigrasp query ... | head`) is not an error.

mod bench;
mod hand;
mod lineage;
mod query;
mod render;
mod report;
mod run;
mod show;
mod stages;
mod status;
mod verify;

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Multi-object dexterous grasps: synthesize, store, learn, generate and evaluate.
#[derive(Debug, Parser)]
#[command(name = "multigrasp", version, about, long_about = None)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the stale stages of a pipeline (fresh ones are skipped).
    Run(run::RunArgs),
    /// Show each stage of a pipeline as fresh, stale or missing, and why; runs nothing.
    Status(status::StatusArgs),
    /// Run one shard of a stage in this process (for cluster job arrays); no commit.
    RunShard(run::RunShardArgs),
    /// Publish a stage whose shards were all computed by `run-shard`.
    Commit(run::CommitArgs),
    /// The commit job of a Slurm submission: commit a stage, submit the next.
    #[command(hide = true)]
    SubmissionStep(run::SubmissionStepArgs),
    /// Run SQL over the committed tables of a dataset.
    Query(query::QueryArgs),
    /// Show the stage, parameters and inputs behind a table, up to the sources.
    Lineage(lineage::LineageArgs),
    /// List the tables (rows, files, size) and snapshots of a dataset.
    Show(show::ShowArgs),
    /// Rehash every committed file; name missing, corrupt or unlisted files.
    Verify(verify::VerifyArgs),
    /// Print the paper's Table I columns (Q1, PN, Div, time) per source and split.
    Report(report::ReportArgs),
    /// Draw a grasp (PNG, glTF), a contact sheet of grasps, or a rollout (strip, GIF).
    Render(render::RenderArgs),
    /// List the stage kinds and table schemas this program knows.
    Stages(stages::StagesArgs),
    /// Inspect a hand (URDF): joints, limits, points, forward kinematics.
    Hand(hand::HandArgs),
    /// Run a benchmark (build with --release).
    Bench(bench::BenchArgs),
}

/// Keeps freed memory in the process instead of handing it back to the kernel after each
/// tensor: glibc serves allocations over 128 KiB with fresh `mmap`s (zeroed, faulted in page
/// by page) and trims the heap's top as soon as 128 KiB are free, so a training step, which
/// allocates and frees tens of megabytes, paid about a tenth of its time in page faults
/// and zeroing (`bench generate`: 255 -> 290 samples/s for generator.toml's model).
/// Allocations under 32 MiB now come from the heap, which keeps what it grew to.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only sets allocator parameters; it is called before any thread
    // starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

/// Parses the process arguments and runs the command.
pub fn main() -> ExitCode {
    tune_allocator();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    if let Err(e) = crate::nn::check_device() {
        let _ = writeln!(std::io::stderr().lock(), "error: {e}");
        return ExitCode::from(2);
    }
    match execute(cli) {
        Ok(code) => code,
        Err(e) => {
            if is_broken_pipe(&e) {
                return ExitCode::SUCCESS;
            }
            // Each cause once: most errors already quote their source in their own text.
            let mut text = e.to_string();
            for cause in e.chain().skip(1) {
                let cause = cause.to_string();
                if !text.contains(&cause) {
                    text = format!("{text}: {cause}");
                }
            }
            let _ = writeln!(std::io::stderr().lock(), "error: {text}");
            ExitCode::from(2)
        }
    }
}

/// Runs a parsed command.
pub fn execute(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Run(a) => run::run(a),
        Command::Status(a) => status::status(a),
        Command::RunShard(a) => run::run_shard(a),
        Command::Commit(a) => run::commit(a),
        Command::SubmissionStep(a) => run::submission_step(a),
        Command::Query(a) => query::query(a),
        Command::Lineage(a) => lineage::lineage(a),
        Command::Show(a) => show::show(a),
        Command::Verify(a) => verify::verify(a),
        Command::Report(a) => report::report(a),
        Command::Render(a) => render::render_cmd(a),
        Command::Stages(a) => stages::stages(a),
        Command::Hand(a) => hand::hand(a),
        Command::Bench(a) => bench::bench(a),
    }
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Arguments shared by the commands that take a pipeline file.
#[derive(Debug, clap::Args)]
pub struct PipelineArg {
    /// Pipeline file (TOML), e.g. pipelines/quick.toml.
    pub pipeline: PathBuf,
    /// Use this dataset directory instead of the one the pipeline file names.
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
}

impl PipelineArg {
    /// Loads and resolves the pipeline against the built-in stage kinds.
    pub fn load(&self) -> anyhow::Result<crate::pipeline::Pipeline> {
        let registry = crate::stages::builtin();
        Ok(crate::pipeline::load(
            &self.pipeline,
            &registry,
            self.dataset.as_deref(),
        )?)
    }
}

/// Formats a duration in milliseconds for people: seconds below two minutes, minutes below
/// two hours, hours above.
pub(crate) fn human_duration(ms: u64) -> String {
    let s = ms as f64 / 1e3;
    if s < 120.0 {
        format!("{s:.1} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.2} h", s / 3600.0)
    }
}

/// Formats a byte count for people.
pub(crate) fn human_bytes(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1e9 {
        format!("{:.2} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.1} kB", b / 1e3)
    } else {
        format!("{bytes} B")
    }
}
