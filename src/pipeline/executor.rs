//! Executors over the `run-shard` / `commit` contract, for work that outgrows one process:
//!
//! - `processes`: N worker processes on this machine, each running `multigrasp run-shard`;
//!   the executor commits a stage once all its shards are in staging;
//! - `slurm`: for the first stale stage, one job array over its missing shards and a commit
//!   job after it (`--dependency=afterany`); the commit job commits the stage and submits the
//!   next stale stage the same way, so every stage's shard count is known when it is
//!   submitted (a stage sharded over its input's rows has as many shards as that input has
//!   rows, known only once it is committed).
//!
//! Both walk the plan with the same function ([`next_stage`]) and judge shards by the
//! staging folder ([`super::shards`]), not by process exit codes or job states. A Slurm
//! submission is a record, `_meta/submissions/<id>.json`, that its commit jobs update; with
//! `--wait` the submitting command follows it to the end.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::events::Observer;
use super::exec::{
    RunError, RunOptions, StageShards, check_options, commit, selected_stages, shard_states,
};
use super::plan::{Pipeline, StageState};
use super::shards::{LOG_ENV, ShardState};
use crate::store::{Dataset, StoreError, now_rfc3339, write_atomic};
use crate::text::sh_quote;

/// Errors of the process and Slurm executors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExecError {
    /// The engine refused or failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The store refused or failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A program (sbatch, a worker) could not be started or refused.
    #[error("{program}: {message}")]
    Command {
        /// The program.
        program: String,
        /// What went wrong (its stderr, or the OS error).
        message: String,
    },
    /// Shards of a stage ended without their files; nothing of the stage was committed.
    #[error(
        "stage {stage}: {} of {shards} shards did not finish (the others are kept in staging; \
         rerun with --resume to compute only these):\n{}",
        failures.len(),
        failures.join("\n")
    )]
    ShardsFailed {
        /// Stage id.
        stage: String,
        /// Shards of the stage.
        shards: u32,
        /// One line per unfinished shard.
        failures: Vec<String>,
    },
    /// An earlier submission of this dataset has not finished.
    #[error(
        "submission {id} of this dataset is still running ({record}); `multigrasp status` shows \
         its shards: add --resume to resubmit only what is missing or failed"
    )]
    Busy {
        /// Its id.
        id: String,
        /// Its record.
        record: PathBuf,
    },
    /// A submission stopped with an error (recorded by its commit job).
    #[error("submission {id} failed: {error}{hint}")]
    SubmissionFailed {
        /// Its id.
        id: String,
        /// The recorded error.
        error: String,
        /// What to do about it (empty, or a line of its own).
        hint: String,
    },
    /// A submission's jobs left the queue without the submission finishing.
    #[error(
        "submission {id}: its jobs ({jobs}) left the queue but the submission did not finish; \
         logs in {logs}; rerun the same command with --resume to resubmit only what is missing"
    )]
    Stalled {
        /// Its id.
        id: String,
        /// The jobs last seen.
        jobs: String,
        /// The log folder.
        logs: String,
    },
    /// A Slurm client command is not on PATH (checked before anything is submitted).
    #[error(
        "--executor slurm needs Slurm's `{program}`, which is not on PATH ({path}); nothing was \
         submitted: install Slurm's client commands (Debian/Ubuntu: `apt install slurm-client`; \
         on a cluster often `module load slurm`), or add the folder that holds `{program}` to PATH"
    )]
    SlurmMissing {
        /// The program.
        program: String,
        /// The PATH searched.
        path: String,
    },
    /// `--partition` (or `--sbatch-arg=--partition=...`) names no partition of the cluster.
    #[error(
        "Slurm has no partition `{partition}` (`sinfo` lists: {known}); nothing was submitted: \
         pass one of those to --partition, or leave --partition out for the default one"
    )]
    NoPartition {
        /// The partition asked for.
        partition: String,
        /// The partitions `sinfo` lists.
        known: String,
    },
    /// `sbatch --test-only` refused the options every job of the submission would get.
    #[error(
        "sbatch refuses the job options of this submission (`{args}`, from --partition, \
         --array-limit and --sbatch-arg); nothing was submitted:\n{message}"
    )]
    Refused {
        /// The options tried.
        args: String,
        /// sbatch's stderr.
        message: String,
    },
    /// A submission record could not be read.
    #[error("{path}: not a submission record: {message}")]
    BadRecord {
        /// The record.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// The next stage to run at or after plan position `from`: selected, and stale or forced.
pub struct NextStage {
    /// Its position in the plan.
    pub index: usize,
    /// Its id.
    pub stage: String,
    /// Why it runs.
    pub reasons: Vec<String>,
    /// Its shards as staging shows them.
    pub shards: StageShards,
}

/// Finds the next stage to run at or after plan position `from` (the stages before it are
/// committed, so its key is known).
pub fn next_stage(
    pipeline: &Pipeline,
    dataset: &Dataset,
    selected: &BTreeSet<String>,
    force: &[String],
    from: usize,
) -> Result<Option<NextStage>, ExecError> {
    let snap = dataset.latest()?;
    for (index, st) in pipeline.stages.iter().enumerate().skip(from) {
        if !selected.contains(&st.id) {
            continue;
        }
        let key = pipeline
            .stage_key(st, &snap)
            .map_err(|reason| RunError::NotReady {
                stage: st.id.clone(),
                reason,
                hint: "; run the pipeline without --only to compute it",
            })?;
        let reasons = match pipeline.judge(st, &key, snap.stages.get(&st.id), &snap) {
            StageState::Fresh if force.contains(&st.id) => vec!["forced".to_string()],
            StageState::Fresh => continue,
            StageState::Stale(r) => r,
            StageState::Missing => vec!["never ran".to_string()],
        };
        let shards = shard_states(pipeline, dataset, &snap, &st.id)?;
        return Ok(Some(NextStage {
            index,
            stage: st.id.clone(),
            reasons,
            shards,
        }));
    }
    Ok(None)
}

/// Where the logs of a stage's shards go: `_meta/logs/<stage>-<key prefix>/`.
pub fn logs_dir(dataset: &Path, stage: &str, key: &str) -> PathBuf {
    dataset
        .join("_meta")
        .join("logs")
        .join(format!("{stage}-{}", &key[..12.min(key.len())]))
}

fn absolute(path: &Path) -> Result<PathBuf, ExecError> {
    std::fs::canonicalize(path).map_err(|e| ExecError::Command {
        program: "multigrasp".into(),
        message: format!("{}: {e}", path.display()),
    })
}

fn this_program() -> Result<PathBuf, ExecError> {
    std::env::current_exe().map_err(|e| ExecError::Command {
        program: "multigrasp".into(),
        message: format!("cannot find its own executable: {e}"),
    })
}

/// Lines for the shards of a stage that are not done.
fn unfinished(shards: &StageShards, extra: impl Fn(u32) -> Option<String>) -> Vec<String> {
    shards
        .states
        .iter()
        .enumerate()
        .filter(|(_, s)| **s != ShardState::Done)
        .map(|(i, s)| {
            let mut line = format!("  shard {i}: {}", s.describe());
            if let Some(e) = extra(i as u32) {
                line.push_str("; ");
                line.push_str(&e);
            }
            line
        })
        .collect()
}

/// What an executor did.
#[derive(Debug, Clone, Default)]
pub struct ExecSummary {
    /// Stages committed, in order.
    pub ran: Vec<String>,
    /// Latest snapshot at the end.
    pub snapshot: u64,
}

/// Runs the stale stages of a pipeline with `workers` processes of `multigrasp run-shard`
/// each, committing each stage when all its shards are in staging. Shards already in
/// staging (an interrupted run) are not recomputed. `say` gets one line per event.
pub fn run_processes(
    file: &Path,
    pipeline: &Pipeline,
    opts: &RunOptions,
    workers: usize,
    observer: &dyn Observer,
    say: &dyn Fn(&str),
) -> Result<ExecSummary, ExecError> {
    check_options(pipeline, opts)?;
    let workers = workers.max(1);
    let dataset = Dataset::open_or_create(&pipeline.spec.dataset)?;
    let selected = selected_stages(pipeline, opts);
    let program = this_program()?;
    let file = absolute(file)?;
    let root = absolute(dataset.root())?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / workers).max(1).to_string();
    let mut summary = ExecSummary::default();
    let mut from = 0;
    while let Some(next) = next_stage(pipeline, &dataset, &selected, &opts.force, from)? {
        from = next.index + 1;
        let n = next.shards.states.len() as u32;
        let todo = next.shards.todo();
        say(&format!(
            "{}: {} ({}); {} of {n} shards already in staging, {} to run in {workers} processes",
            next.stage,
            next.reasons.join("; "),
            next.shards.key.get(..12).unwrap_or(""),
            next.shards.done(),
            todo.len()
        ));
        let logs = logs_dir(&root, &next.stage, &next.shards.key);
        std::fs::create_dir_all(&logs).map_err(StoreError::io(&logs))?;
        let spawn = |shard: u32| -> Result<Child, ExecError> {
            let log = logs.join(format!("shard-{shard:05}.pid-{}.log", std::process::id()));
            let out = std::fs::File::create(&log).map_err(StoreError::io(&log))?;
            let err = out.try_clone().map_err(StoreError::io(&log))?;
            let mut cmd = Command::new(&program);
            cmd.arg("run-shard")
                .arg(&file)
                .arg("--dataset")
                .arg(&root)
                .args(["--stage", &next.stage])
                .args(["--shard", &shard.to_string(), "--of", &n.to_string()])
                .env(LOG_ENV, &log)
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(err);
            if std::env::var_os("RAYON_NUM_THREADS").is_none() {
                cmd.env("RAYON_NUM_THREADS", &threads);
            }
            cmd.spawn().map_err(|e| ExecError::Command {
                program: program.display().to_string(),
                message: e.to_string(),
            })
        };
        let mut queue = todo.into_iter();
        let mut live: Vec<(u32, Child, Instant)> = Vec::new();
        let mut exits: Vec<(u32, ExitStatus)> = Vec::new();
        loop {
            while live.len() < workers {
                let Some(shard) = queue.next() else { break };
                live.push((shard, spawn(shard)?, Instant::now()));
            }
            if live.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
            let mut i = 0;
            while i < live.len() {
                let status = live[i].1.try_wait().map_err(|e| ExecError::Command {
                    program: program.display().to_string(),
                    message: e.to_string(),
                })?;
                match status {
                    Some(status) => {
                        let (shard, _, t0) = live.swap_remove(i);
                        if status.success() {
                            say(&format!(
                                "{}: shard {shard}/{n} done in {:.1} s",
                                next.stage,
                                t0.elapsed().as_secs_f64()
                            ));
                        } else {
                            say(&format!(
                                "{}: shard {shard}/{n} {}",
                                next.stage,
                                describe_exit(status)
                            ));
                            exits.push((shard, status));
                        }
                    }
                    None => i += 1,
                }
            }
        }
        // Shards another process was computing when this run started: wait for them.
        let shards = loop {
            let snap = dataset.latest()?;
            let s = shard_states(pipeline, &dataset, &snap, &next.stage)?;
            if s.states
                .iter()
                .any(|st| matches!(st, ShardState::Running { .. }))
            {
                std::thread::sleep(Duration::from_millis(200));
                continue;
            }
            break s;
        };
        if shards.done() < shards.states.len() {
            let failures = unfinished(&shards, |i| {
                exits
                    .iter()
                    .find(|(s, _)| *s == i)
                    .map(|(_, st)| format!("the worker {}", describe_exit(*st)))
            });
            return Err(ExecError::ShardsFailed {
                stage: next.stage,
                shards: n,
                failures,
            });
        }
        summary.snapshot = commit(pipeline, &next.stage, observer)?;
        summary.ran.push(next.stage);
    }
    if summary.ran.is_empty() {
        summary.snapshot = dataset.latest()?.id;
    }
    Ok(summary)
}

fn describe_exit(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(9)) => "was killed by signal 9 (SIGKILL)".into(),
        (None, Some(15)) => "was killed by signal 15 (SIGTERM)".into(),
        (None, Some(s)) => format!("was killed by signal {s}"),
        (None, None) => "ended".into(),
    }
}

// ---------------------------------------------------------------------------------------
// Slurm

/// How jobs are submitted to Slurm.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// At most this many shards of an array run at once (`--array=...%N`).
    pub array_limit: Option<u32>,
    /// More arguments for every sbatch call (`--account=...`, `--time=...`).
    pub sbatch_args: Vec<String>,
}

/// The state of a submission.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubmissionState {
    /// Jobs are queued or running.
    Running,
    /// Every selected stage is committed.
    Done,
    /// A commit job stopped it (the error says why).
    Failed,
    /// A later `--resume` took over.
    Superseded,
}

/// One submitted stage: its array over the missing shards and the commit job after it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SubmittedStage {
    /// Stage id.
    pub stage: String,
    /// Its key (names its staging folder).
    pub key: String,
    /// Shards of the stage.
    pub shards: u32,
    /// Shards already in staging when it was submitted.
    pub done_before: u32,
    /// The shards submitted in the array.
    pub submitted: Vec<u32>,
    /// The array job (none when every shard was already done).
    pub array_job: Option<String>,
    /// Jobs the commit job waits for (the array, and jobs of shards already running).
    pub waits_for: Vec<String>,
    /// The commit job.
    pub commit_job: Option<String>,
    /// Where the shards' logs go.
    pub logs: String,
    /// The snapshot its commit made.
    pub committed_in: Option<u64>,
    /// When it was submitted.
    pub at: String,
}

/// A Slurm submission of a pipeline: `_meta/submissions/<id>.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Submission {
    /// Its id (time and process).
    pub id: String,
    /// Pipeline name.
    pub pipeline_name: String,
    /// The pipeline file, absolute.
    pub pipeline: String,
    /// The dataset, absolute.
    pub dataset: String,
    /// The folder relative paths in the pipeline file resolve against (the jobs' `--chdir`).
    pub workdir: String,
    /// The multigrasp binary the jobs run, absolute.
    pub program: String,
    /// Selected stages (by `--only` / `--until`).
    pub selected: Vec<String>,
    /// Forced stages.
    pub force: Vec<String>,
    /// sbatch options.
    pub slurm: SlurmOptions,
    /// Stages submitted so far, in order.
    pub stages: Vec<SubmittedStage>,
    /// Where it stands.
    pub state: SubmissionState,
    /// Why it failed.
    pub error: Option<String>,
    /// Created (RFC 3339).
    pub created: String,
    /// Last updated (RFC 3339).
    pub updated: String,
}

/// The folder of submission records.
pub fn submissions_dir(dataset: &Path) -> PathBuf {
    dataset.join("_meta").join("submissions")
}

/// Reads a submission record.
pub fn read_submission(path: &Path) -> Result<Submission, ExecError> {
    let text = std::fs::read_to_string(path).map_err(StoreError::io(path))?;
    serde_json::from_str(&text).map_err(|e| ExecError::BadRecord {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The submission records of a dataset, oldest first.
pub fn submissions(dataset: &Path) -> Result<Vec<(PathBuf, Submission)>, ExecError> {
    let dir = submissions_dir(dataset);
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(Vec::new());
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    paths
        .into_iter()
        .map(|p| read_submission(&p).map(|s| (p, s)))
        .collect()
}

fn save(path: &Path, sub: &mut Submission) -> Result<(), ExecError> {
    sub.updated = now_rfc3339();
    let text = serde_json::to_string_pretty(sub).expect("json") + "\n";
    write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// `0-3,5,7-8`: Slurm's array index list.
fn index_list(shards: &[u32]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < shards.len() {
        let mut j = i;
        while j + 1 < shards.len() && shards[j + 1] == shards[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            shards[i].to_string()
        } else {
            format!("{}-{}", shards[i], shards[j])
        });
        i = j + 1;
    }
    out.join(",")
}

/// Runs a Slurm client program; its stdout, or an error with its stderr.
fn slurm(program: &str, args: &[String], env: &[(&str, &str)]) -> Result<String, ExecError> {
    let mut cmd = Command::new(program);
    cmd.args(args).stdin(Stdio::null());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().map_err(|e| ExecError::Command {
        program: program.into(),
        message: if e.kind() == std::io::ErrorKind::NotFound {
            format!("not found ({e}): is Slurm's client installed and on PATH?")
        } else {
            e.to_string()
        },
    })?;
    if !out.status.success() {
        return Err(ExecError::Command {
            program: format!("{program} {}", args.join(" ")),
            message: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn sbatch(
    sub: &Submission,
    job_name: &str,
    mut args: Vec<String>,
    wrap: String,
    env: &[(&str, &str)],
) -> Result<String, ExecError> {
    let mut all = vec![
        "--parsable".to_string(),
        format!("--job-name={job_name}"),
        format!("--chdir={}", sub.workdir),
    ];
    if let Some(p) = &sub.slurm.partition {
        all.push(format!("--partition={p}"));
    }
    all.append(&mut args);
    // The user's arguments last, so that they win (`--cpus-per-task=8` for threaded stages).
    all.extend(sub.slurm.sbatch_args.iter().cloned());
    all.push("--wrap".into());
    all.push(wrap);
    let out = slurm("sbatch", &all, env)?;
    // `--parsable` prints `jobid` or `jobid;cluster`.
    Ok(out.split(';').next().unwrap_or("").trim().to_string())
}

/// The Slurm client commands a submission (and its commit jobs) run.
const SLURM_PROGRAMS: [&str; 5] = ["sbatch", "sinfo", "squeue", "scontrol", "scancel"];

/// Where `program` is on PATH, if it is (an executable file).
fn on_path(program: &str) -> Option<PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(program))
        .find(|p| {
            std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
        })
}

/// The partitions the jobs of a submission go to: `--partition`, unless `--sbatch-arg`
/// names one (those come last on sbatch's command line, so they win); `a,b` is two.
fn requested_partitions(opts: &SlurmOptions) -> Vec<String> {
    let mut p = opts.partition.clone();
    let mut args = opts.sbatch_args.iter();
    while let Some(a) = args.next() {
        if let Some(v) = a.strip_prefix("--partition=") {
            p = Some(v.to_string());
        } else if a == "--partition" || a == "-p" {
            p = args.next().cloned();
        } else if let Some(v) = a.strip_prefix("-p")
            && !a.starts_with("--")
            && !v.is_empty()
        {
            p = Some(v.to_string());
        }
    }
    p.map(|p| {
        p.split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(String::from)
            .collect()
    })
    .unwrap_or_default()
}

/// Checks, before anything is written or submitted, that a submission can go through:
/// Slurm's client commands are on PATH, the partition exists (`sinfo`), and sbatch accepts
/// the options every job gets (`sbatch --test-only`, which submits nothing).
pub fn check_slurm(opts: &SlurmOptions) -> Result<(), ExecError> {
    for program in SLURM_PROGRAMS {
        if on_path(program).is_none() {
            return Err(ExecError::SlurmMissing {
                program: program.into(),
                path: format!(
                    "PATH={}",
                    std::env::var("PATH").unwrap_or_else(|_| "(unset)".into())
                ),
            });
        }
    }
    let wanted = requested_partitions(opts);
    if !wanted.is_empty() {
        let listed = slurm(
            "sinfo",
            &["--all", "--noheader", "--format=%P"].map(String::from),
            &[],
        )?;
        // `%P` marks the default partition with a `*`.
        let mut known: Vec<(String, bool)> = Vec::new();
        for line in listed.lines().map(str::trim).filter(|l| !l.is_empty()) {
            let (name, default) = match line.strip_suffix('*') {
                Some(n) => (n.to_string(), true),
                None => (line.to_string(), false),
            };
            if !known.iter().any(|(n, _)| *n == name) {
                known.push((name, default));
            }
        }
        for w in &wanted {
            if !known.iter().any(|(n, _)| n == w) {
                return Err(ExecError::NoPartition {
                    partition: w.clone(),
                    known: if known.is_empty() {
                        "none".into()
                    } else {
                        known
                            .iter()
                            .map(|(n, d)| {
                                if *d {
                                    format!("{n} (default)")
                                } else {
                                    n.clone()
                                }
                            })
                            .collect::<Vec<_>>()
                            .join(", ")
                    },
                });
            }
        }
    }
    let mut args: Vec<String> = vec!["--job-name=mg-check".into()];
    if let Some(p) = &opts.partition {
        args.push(format!("--partition={p}"));
    }
    let mut array = "--array=0".to_string();
    if let Some(limit) = opts.array_limit {
        array.push_str(&format!("%{limit}"));
    }
    args.push(array);
    args.push("--cpus-per-task=1".into());
    args.extend(opts.sbatch_args.iter().cloned());
    let mut cmd = Command::new("sbatch");
    cmd.arg("--test-only")
        .args(&args)
        .args(["--wrap", "true"])
        .stdin(Stdio::null());
    let out = cmd.output().map_err(|e| ExecError::Command {
        program: "sbatch".into(),
        message: e.to_string(),
    })?;
    if !out.status.success() {
        return Err(ExecError::Refused {
            args: args.join(" "),
            message: String::from_utf8_lossy(&out.stderr).trim().to_string(),
        });
    }
    Ok(())
}

/// Jobs (of these ids) the scheduler still has queued or running.
fn still_queued(jobs: &[String]) -> bool {
    if jobs.is_empty() {
        return false;
    }
    let args = vec![
        "-h".to_string(),
        "-t".into(),
        "PD,R,CG,CF,S".into(),
        "-o".into(),
        "%i".into(),
        "-j".into(),
        jobs.join(","),
    ];
    slurm("squeue", &args, &[]).is_ok_and(|out| !out.is_empty())
}

/// Submits the next stale stage at or after plan position `from` (an array over its
/// missing shards and a commit job), or marks the submission done when none is left.
fn advance(
    path: &Path,
    sub: &mut Submission,
    pipeline: &Pipeline,
    dataset: &Dataset,
    from: usize,
) -> Result<(), ExecError> {
    let selected: BTreeSet<String> = sub.selected.iter().cloned().collect();
    let Some(next) = next_stage(pipeline, dataset, &selected, &sub.force, from)? else {
        sub.state = SubmissionState::Done;
        return save(path, sub);
    };
    let n = next.shards.states.len() as u32;
    let todo = next.shards.todo();
    let logs = logs_dir(Path::new(&sub.dataset), &next.stage, &next.shards.key);
    std::fs::create_dir_all(&logs).map_err(StoreError::io(&logs))?;
    let mut waits_for: Vec<String> = Vec::new();
    // Shards still computing from an earlier submission: wait for their jobs too.
    for s in &next.shards.states {
        if let ShardState::Running { attempt, .. } = s
            && let Some(job) = &attempt.job
        {
            let array = job.split('_').next().unwrap_or(job).to_string();
            if !waits_for.contains(&array) {
                waits_for.push(array);
            }
        }
    }
    let name = format!("mg-{}-{}", sub.pipeline_name, next.stage);
    let array_job = if todo.is_empty() {
        None
    } else {
        let mut spec = index_list(&todo);
        if let Some(limit) = sub.slurm.array_limit {
            spec.push_str(&format!("%{limit}"));
        }
        let pattern = logs.join("shard-%5a.job-%A.log").display().to_string();
        let wrap = format!(
            "exec {} run-shard {} --dataset {} --stage {} --shard \"$SLURM_ARRAY_TASK_ID\" --of {n}",
            sh_quote(&sub.program),
            sh_quote(&sub.pipeline),
            sh_quote(&sub.dataset),
            sh_quote(&next.stage)
        );
        let args = vec![
            format!("--array={spec}"),
            "--cpus-per-task=1".into(),
            format!("--output={pattern}"),
        ];
        Some(sbatch(sub, &name, args, wrap, &[(LOG_ENV, &pattern)])?)
    };
    waits_for.extend(array_job.iter().cloned());
    let mut args = vec![
        "--hold".to_string(),
        format!(
            "--output={}",
            logs.join("commit.job-%j.log").display().to_string()
        ),
    ];
    if !waits_for.is_empty() {
        args.push(format!("--dependency=afterany:{}", waits_for.join(":")));
    }
    let wrap = format!(
        "exec {} submission-step {} --stage {}",
        sh_quote(&sub.program),
        sh_quote(&path.display().to_string()),
        sh_quote(&next.stage)
    );
    let commit_job = match sbatch(sub, &format!("{name}-commit"), args, wrap, &[]) {
        Ok(j) => j,
        Err(e) => {
            // No commit job would ever commit the array's shards: do not leave it queued.
            if let Some(a) = &array_job {
                let _ = slurm("scancel", std::slice::from_ref(a), &[]);
            }
            return Err(e);
        }
    };
    sub.stages.push(SubmittedStage {
        stage: next.stage.clone(),
        key: next.shards.key.clone(),
        shards: n,
        done_before: next.shards.done() as u32,
        submitted: todo,
        array_job,
        waits_for,
        commit_job: Some(commit_job.clone()),
        logs: logs.display().to_string(),
        committed_in: None,
        at: now_rfc3339(),
    });
    // The commit job is held until the record names it, so it never reads an older record.
    save(path, sub)?;
    slurm("scontrol", &["release".to_string(), commit_job], &[])?;
    Ok(())
}

/// What [`submit_slurm`] did.
#[derive(Debug, Clone)]
pub enum Submitted {
    /// Every selected stage was fresh: nothing was submitted.
    Nothing,
    /// A submission started (its record and its first stage).
    Started(PathBuf, Box<Submission>),
}

/// Submits a pipeline to Slurm: the first stale stage's array and commit job; the commit
/// jobs submit what follows. With `resume`, an unfinished earlier submission of the dataset
/// is superseded (its queued jobs cancelled; shards still running are waited for);
/// otherwise it is refused.
pub fn submit_slurm(
    file: &Path,
    pipeline: &Pipeline,
    opts: &RunOptions,
    slurm_opts: &SlurmOptions,
    resume: bool,
) -> Result<Submitted, ExecError> {
    check_options(pipeline, opts)?;
    let selected = selected_stages(pipeline, opts);
    // Before anything is written: is there work, and can Slurm take it? (A fresh pipeline
    // submits nothing and needs no Slurm; a new dataset has every stage to run.)
    let work = if pipeline.spec.dataset.join("_meta/dataset.json").is_file() {
        let d = Dataset::open(&pipeline.spec.dataset)?;
        next_stage(pipeline, &d, &selected, &opts.force, 0)?.is_some()
    } else {
        true
    };
    if work {
        check_slurm(slurm_opts)?;
    }
    let dataset = Dataset::open_or_create(&pipeline.spec.dataset)?;
    let root = absolute(dataset.root())?;
    for (path, mut old) in submissions(&root)? {
        if old.state == SubmissionState::Failed {
            // What it left in staging is taken over by this submission.
            old.state = SubmissionState::Superseded;
            save(&path, &mut old)?;
            continue;
        }
        if old.state != SubmissionState::Running {
            continue;
        }
        if !resume {
            return Err(ExecError::Busy {
                id: old.id,
                record: path,
            });
        }
        // The old chain stops: its commit job and the queued (not yet started) shards go.
        old.state = SubmissionState::Superseded;
        save(&path, &mut old)?;
        if let Some(last) = old.stages.last() {
            let mut ids: Vec<String> = last.commit_job.iter().cloned().collect();
            if let Some(a) = &last.array_job {
                let _ = slurm("scancel", &["--state=PENDING".to_string(), a.clone()], &[]);
            }
            ids.retain(|j| !j.is_empty());
            if !ids.is_empty() {
                let _ = slurm("scancel", &ids, &[]);
            }
        }
    }
    let first = next_stage(pipeline, &dataset, &selected, &opts.force, 0)?;
    if first.is_none() {
        return Ok(Submitted::Nothing);
    }
    let program = this_program()?;
    let workdir = absolute(Path::new("."))?;
    let id = format!(
        "{}-{}",
        now_rfc3339().replace([':', '-'], "").replace('.', ""),
        std::process::id()
    );
    let dir = submissions_dir(&root);
    std::fs::create_dir_all(&dir).map_err(StoreError::io(&dir))?;
    let path = dir.join(format!("{id}.json"));
    let mut sub = Submission {
        id,
        pipeline_name: pipeline.spec.name.clone(),
        pipeline: absolute(file)?.display().to_string(),
        dataset: root.display().to_string(),
        workdir: workdir.display().to_string(),
        program: program.display().to_string(),
        selected: pipeline
            .stages
            .iter()
            .filter(|s| selected.contains(&s.id))
            .map(|s| s.id.clone())
            .collect(),
        force: opts.force.clone(),
        slurm: slurm_opts.clone(),
        stages: Vec::new(),
        state: SubmissionState::Running,
        error: None,
        created: now_rfc3339(),
        updated: String::new(),
    };
    save(&path, &mut sub)?;
    if let Err(e) = advance(&path, &mut sub, pipeline, &dataset, 0) {
        sub.state = SubmissionState::Failed;
        sub.error = Some(e.to_string());
        save(&path, &mut sub)?;
        return Err(e);
    }
    Ok(Submitted::Started(path, Box::new(sub)))
}

/// The commit job of a submitted stage: commits it when all its shards are in staging and
/// submits the next stale stage; otherwise records which shards did not finish and why.
pub fn submission_step(
    path: &Path,
    pipeline: &Pipeline,
    stage: &str,
    observer: &dyn Observer,
) -> Result<Option<u64>, ExecError> {
    let mut sub = read_submission(path)?;
    if sub.state != SubmissionState::Running {
        return Ok(None);
    }
    let result = (|| -> Result<u64, ExecError> {
        let dataset = Dataset::open(Path::new(&sub.dataset))?;
        let snapshot = match commit(pipeline, stage, observer) {
            Ok(s) => s,
            Err(RunError::ShardsMissing { shards, .. }) => {
                let snap = dataset.latest()?;
                let states = shard_states(pipeline, &dataset, &snap, stage)?;
                let submitted = sub.stages.iter().rev().find(|s| s.stage == stage);
                // A task cancelled while pending never ran `run-shard`: say which one.
                let never_ran = |i: u32| {
                    let st = submitted?;
                    let job = st.array_job.as_ref()?;
                    (st.submitted.contains(&i)
                        && states.states.get(i as usize) == Some(&ShardState::NotStarted))
                    .then(|| {
                        format!(
                            "array task {job}_{i} left the queue without running it \
                             (cancelled while pending?)"
                        )
                    })
                };
                return Err(ExecError::ShardsFailed {
                    stage: stage.into(),
                    shards,
                    failures: unfinished(&states, never_ran),
                });
            }
            Err(e) => return Err(e.into()),
        };
        if let Some(s) = sub.stages.iter_mut().rev().find(|s| s.stage == stage) {
            s.committed_in = Some(snapshot);
        }
        let index = pipeline.stages.iter().position(|s| s.id == stage);
        let from = index.map_or(pipeline.stages.len(), |i| i + 1);
        advance(path, &mut sub, pipeline, &dataset, from)?;
        Ok(snapshot)
    })();
    match result {
        Ok(s) => Ok(Some(s)),
        Err(e) => {
            sub.state = SubmissionState::Failed;
            sub.error = Some(e.to_string());
            save(path, &mut sub)?;
            Err(e)
        }
    }
}

/// Follows a submission until it is done (`Ok`) or failed; `say` gets a line whenever a
/// stage commits or its count of finished shards changes.
pub fn wait_for(
    path: &Path,
    pipeline: &Pipeline,
    say: &dyn Fn(&str),
) -> Result<Submission, ExecError> {
    let mut last_line = String::new();
    let mut quiet_since = Instant::now();
    loop {
        let sub = read_submission(path)?;
        match sub.state {
            SubmissionState::Done => return Ok(sub),
            SubmissionState::Failed | SubmissionState::Superseded => {
                let error = sub
                    .error
                    .unwrap_or_else(|| "superseded by a later --resume".into());
                let hint = if sub.state == SubmissionState::Failed && !error.contains("--resume") {
                    "\nonce its cause is fixed, rerun the same command with --resume to \
                     resubmit only what is missing or failed (committed stages and finished \
                     shards are kept)"
                        .to_string()
                } else {
                    String::new()
                };
                return Err(ExecError::SubmissionFailed {
                    id: sub.id,
                    error,
                    hint,
                });
            }
            SubmissionState::Running => {}
        }
        if let Some(st) = sub.stages.last() {
            let dataset = Dataset::open(Path::new(&sub.dataset))?;
            let snap = dataset.latest()?;
            if let Ok(s) = shard_states(pipeline, &dataset, &snap, &st.stage) {
                let line = format!(
                    "{}: {} of {} shards done{}",
                    st.stage,
                    s.done(),
                    st.shards,
                    match &st.array_job {
                        Some(a) => format!(
                            " (array job {a}, commit job {})",
                            st.commit_job.as_deref().unwrap_or("-")
                        ),
                        None => String::new(),
                    }
                );
                if line != last_line {
                    say(&line);
                    last_line = line;
                }
            }
            // Every few seconds: are the jobs it waits on still there?
            if quiet_since.elapsed() > Duration::from_secs(5) {
                quiet_since = Instant::now();
                let mut jobs: Vec<String> = st.waits_for.clone();
                jobs.extend(st.commit_job.iter().cloned());
                if !still_queued(&jobs) {
                    std::thread::sleep(Duration::from_millis(500));
                    let again = read_submission(path)?;
                    if again.state == SubmissionState::Running
                        && again.stages.len() == sub.stages.len()
                    {
                        return Err(ExecError::Stalled {
                            id: sub.id,
                            jobs: jobs.join(", "),
                            logs: st.logs.clone(),
                        });
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(300));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_index_lists_compress_runs() {
        assert_eq!(index_list(&[0, 1, 2, 3]), "0-3");
        assert_eq!(index_list(&[3]), "3");
        assert_eq!(index_list(&[0, 1, 3, 5, 6, 7]), "0-1,3,5-7");
    }

    #[test]
    fn the_partition_checked_is_the_one_sbatch_would_use() {
        let opts = |partition: Option<&str>, args: &[&str]| SlurmOptions {
            partition: partition.map(String::from),
            array_limit: None,
            sbatch_args: args.iter().map(|a| a.to_string()).collect(),
        };
        assert!(requested_partitions(&opts(None, &["--time=1:00"])).is_empty());
        assert_eq!(requested_partitions(&opts(Some("cpu"), &[])), ["cpu"]);
        // --sbatch-arg values come last on sbatch's command line, so they win.
        for args in [
            &["--partition=gpu,big"][..],
            &["--partition", "gpu,big"],
            &["-p", "gpu,big"],
            &["-pgpu,big"],
        ] {
            assert_eq!(
                requested_partitions(&opts(Some("cpu"), args)),
                ["gpu", "big"],
                "{args:?}"
            );
        }
        assert_eq!(
            requested_partitions(&opts(Some("cpu"), &["--parsable"])),
            ["cpu"]
        );
    }
}
