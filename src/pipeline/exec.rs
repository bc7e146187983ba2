//! Running a plan: stale stages in dependency order, each stage's shards on a rayon pool,
//! every finished shard kept in staging with a manifest fragment (so an interrupted run
//! resumes where it stopped), and one snapshot per stage once all its shards are done.
//!
//! `run-shard` runs one shard in its own process without the writer lock (a cluster job
//! array runs many at once); `commit` publishes a stage whose shards are all in staging.

use std::collections::{BTreeMap, BTreeSet};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::events::{Event, EventLog, Fanout, Observer};
use super::plan::{KeyError, Pipeline, PlannedStage, StageKey, StageState, shard_key};
use super::shards::{ShardGuard, ShardState, read_markers};
use super::spec::SpecError;
use super::stage::{InputTable, OutputTarget, PreviousOutput, ShardContext, ShardInfo, StageError};
use crate::store::{
    Dataset, FileEntry, Snapshot, StageRecord, StoreError, TableCommit, TableEntry, WriterLock,
    now_rfc3339,
};

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// The pipeline file or the command line is wrong.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The store refused or failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stage has no key yet: an input table is not committed or an external file is
    /// unreadable.
    #[error("stage {stage}: {reason}{hint}")]
    NotReady {
        /// Stage id.
        stage: String,
        /// Why it has no key.
        reason: KeyError,
        /// What to do about it (may be empty).
        hint: &'static str,
    },
    /// `run-shard` was asked for a shard the pipeline does not give the stage.
    #[error(
        "stage {stage}: the pipeline gives this stage {shards} shards; asked for shard {shard} of {of}"
    )]
    NoSuchShard {
        /// Stage id.
        stage: String,
        /// Shards the pipeline gives the stage.
        shards: u32,
        /// The shard asked for.
        shard: u32,
        /// The shard count asked for.
        of: u32,
    },
    /// `commit` found shards of the stage missing from staging.
    #[error(
        "stage {stage}: {} of {shards} shards are not in staging (missing: {})",
        missing.len(),
        missing.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
    )]
    ShardsMissing {
        /// Stage id.
        stage: String,
        /// Shards of the stage.
        shards: u32,
        /// The shards not in staging.
        missing: Vec<u32>,
    },
    /// Shards of a stage failed; nothing of it was committed.
    #[error("stage {stage}: shard {shard} failed: {error}{more}", more = if *failed > 1 { format!(" ({failed} shards failed)") } else { String::new() })]
    StageFailed {
        /// Stage id.
        stage: String,
        /// First failed shard.
        shard: u32,
        /// Its error.
        error: Box<StageError>,
        /// Number of failed shards.
        failed: u32,
    },
}

/// What to run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Run this stage and what it depends on, nothing after it.
    pub until: Option<String>,
    /// Run only these stages (on the committed versions of their inputs).
    pub only: Vec<String>,
    /// Rerun these stages even when fresh.
    pub force: Vec<String>,
    /// Worker threads (default: all cores).
    pub jobs: Option<usize>,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Run id.
    pub run_id: String,
    /// Stages run, in order.
    pub ran: Vec<String>,
    /// Stages skipped as fresh.
    pub skipped: Vec<String>,
    /// Latest snapshot at the end.
    pub snapshot: u64,
    /// The event log.
    pub log: PathBuf,
}

/// The manifest fragment a finished shard leaves in staging.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Fragment {
    stage: String,
    key: String,
    shard: u32,
    of: u32,
    shard_key: String,
    files: Vec<FragmentFile>,
    ms: u64,
    /// CPU time (user + system) of the process while it computed this shard, when the
    /// shard had the process to itself (`run-shard`); `None` when shards shared a process.
    #[serde(default)]
    cpu_ms: Option<u64>,
    pid: u32,
    finished: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct FragmentFile {
    dir: String,
    name: String,
    rows: u64,
    bytes: u64,
    blake3: String,
    #[serde(default)]
    mtime_ns: Option<u64>,
}

fn check_ids(pipeline: &Pipeline, flag: &str, ids: &[String]) -> Result<(), RunError> {
    for id in ids {
        if pipeline.stage(id).is_none() {
            return Err(SpecError {
                file: pipeline.spec.file.clone(),
                line: None,
                field: flag.to_string(),
                message: format!(
                    "no stage {id:?} in this pipeline (stages: {})",
                    pipeline
                        .stages
                        .iter()
                        .map(|s| s.id.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }
            .into());
        }
    }
    Ok(())
}

fn thread_pool(jobs: Option<usize>) -> rayon::ThreadPool {
    let n = jobs
        .filter(|&j| j > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("multigrasp-{i}"))
        .build()
        .expect("a thread pool")
}

/// The stages `--only` / `--until` select (all when neither is given).
pub(crate) fn selected_stages(pipeline: &Pipeline, opts: &RunOptions) -> BTreeSet<String> {
    if !opts.only.is_empty() {
        opts.only.iter().cloned().collect()
    } else if let Some(until) = &opts.until {
        pipeline.ancestors_of(until).into_iter().collect()
    } else {
        pipeline.stages.iter().map(|s| s.id.clone()).collect()
    }
}

/// Checks that the stage ids of `--until`, `--only` and `--force` exist.
pub(crate) fn check_options(pipeline: &Pipeline, opts: &RunOptions) -> Result<(), RunError> {
    check_ids(pipeline, "--until", opts.until.as_slice())?;
    check_ids(pipeline, "--only", &opts.only)?;
    check_ids(pipeline, "--force", &opts.force)
}

/// Runs what is stale (or forced) among the selected stages.
pub fn run(
    pipeline: &Pipeline,
    opts: &RunOptions,
    observer: &dyn Observer,
) -> Result<RunSummary, RunError> {
    check_options(pipeline, opts)?;
    let started = Instant::now();
    let dataset = Dataset::open_or_create(&pipeline.spec.dataset)?;
    let lock = dataset.lock()?;
    let recovered = dataset.recover(&lock)?;
    let mut snap = dataset.latest()?;

    let selected = selected_stages(pipeline, opts);

    // Before anything is written: rehash the committed inputs of the stages that will run,
    // so a corrupt table is refused with the dataset untouched.
    let status = pipeline.status(&snap);
    let will_run: BTreeSet<&str> = status
        .iter()
        .filter(|s| {
            selected.contains(&s.id) && (s.state != StageState::Fresh || opts.force.contains(&s.id))
        })
        .map(|s| s.id.as_str())
        .collect();
    let mut to_check: BTreeSet<&str> = BTreeSet::new();
    for st in pipeline
        .stages
        .iter()
        .filter(|s| will_run.contains(s.id.as_str()))
    {
        for inp in st.inputs.values() {
            let rebuilt = will_run.contains(inp.stage.as_str()) && selected.contains(&inp.stage);
            if !rebuilt && snap.tables.contains_key(&inp.dir) {
                to_check.insert(inp.dir.as_str());
            }
        }
    }
    dataset.check_files_full(to_check.iter().map(|d| &snap.tables[*d]))?;

    let jobs = opts
        .jobs
        .filter(|&j| j > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let run_id = format!(
        "{}-{}",
        now_rfc3339().replace([':', '-'], "").replace('.', ""),
        std::process::id()
    );
    let runs = dataset.runs_dir();
    std::fs::create_dir_all(&runs).map_err(StoreError::io(&runs))?;
    let log_path = runs.join(format!("{run_id}.ndjson"));
    let log = EventLog::create(&log_path, &run_id).map_err(StoreError::io(&log_path))?;
    let obs = Fanout::new().with(&log).with(observer);
    obs.event(&Event::RunStart {
        run_id: run_id.clone(),
        pipeline: pipeline.spec.name.clone(),
        dataset: pipeline.spec.dataset.display().to_string(),
        snapshot: snap.id,
        jobs,
    });
    for action in recovered {
        obs.event(&Event::Recovered { action });
    }

    let pool = thread_pool(Some(jobs));
    let cancel = AtomicBool::new(false);
    let mut ran = Vec::new();
    let mut skipped = Vec::new();
    let result = (|| -> Result<(), RunError> {
        for st in &pipeline.stages {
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
            let state = pipeline.judge(st, &key, snap.stages.get(&st.id), &snap);
            let forced = opts.force.contains(&st.id);
            if state == StageState::Fresh && !forced {
                obs.event(&Event::StageSkip {
                    stage: st.id.clone(),
                    key: key.key.clone(),
                    snapshot: snap.stages[&st.id].committed_in,
                });
                skipped.push(st.id.clone());
                continue;
            }
            let reasons = match state {
                StageState::Fresh => vec!["forced".to_string()],
                StageState::Stale(r) => r,
                StageState::Missing => vec!["never ran".to_string()],
            };
            let work = StageRun::new(&dataset, pipeline, st, &key, &snap, Some(&run_id));
            snap = work.run_and_commit(&lock, &pool, &obs, &cancel, reasons, true)?;
            ran.push(st.id.clone());
        }
        Ok(())
    })();
    obs.event(&Event::RunEnd {
        ok: result.is_ok(),
        ran: ran.len() as u32,
        skipped: skipped.len() as u32,
        snapshot: snap.id,
        ms: started.elapsed().as_millis() as u64,
    });
    drop(lock);
    result?;
    Ok(RunSummary {
        run_id,
        ran,
        skipped,
        snapshot: snap.id,
        log: log_path,
    })
}

/// Runs one shard of a stage in this process, without the writer lock, and leaves its
/// files and manifest fragment in staging. Returns the fragment's path and whether the
/// shard had already been computed.
pub fn run_shard(
    pipeline: &Pipeline,
    stage_id: &str,
    shard: u32,
    of: u32,
    observer: &dyn Observer,
) -> Result<(PathBuf, bool), RunError> {
    check_ids(pipeline, "--stage", &[stage_id.to_string()])?;
    let st = pipeline.stage(stage_id).expect("checked");
    let dataset = Dataset::open(&pipeline.spec.dataset)?;
    let snap = dataset.latest()?;
    let key = pipeline
        .stage_key(st, &snap)
        .map_err(|reason| RunError::NotReady {
            stage: st.id.clone(),
            reason,
            hint: "",
        })?;
    if of != key.shards || shard >= of {
        return Err(RunError::NoSuchShard {
            stage: st.id.clone(),
            shards: key.shards,
            shard,
            of,
        });
    }
    let work = StageRun::new(&dataset, pipeline, st, &key, &snap, None);
    let path = work.fragment_path(shard);
    if work.cached(shard).is_some() {
        return Ok((path, true));
    }
    let cancel = AtomicBool::new(false);
    let guard = ShardGuard::start(&work.staging.join("shards"), shard)?;
    let result = work.run_one(shard, observer, &cancel, true);
    guard.finish(result.as_ref().err().map(|e| e.to_string()));
    result.map_err(|e| RunError::StageFailed {
        stage: st.id.clone(),
        shard,
        error: Box::new(e),
        failed: 1,
    })?;
    Ok((path, false))
}

/// The shards of one stage as its staging folder shows them (for the current key).
#[derive(Debug, Clone)]
pub struct StageShards {
    /// Stage id.
    pub stage: String,
    /// The stage key the shards belong to.
    pub key: String,
    /// Per shard, in order.
    pub states: Vec<ShardState>,
}

impl StageShards {
    /// Shards that are done.
    pub fn done(&self) -> usize {
        self.states
            .iter()
            .filter(|s| **s == ShardState::Done)
            .count()
    }

    /// Shards an executor should (re)submit.
    pub fn todo(&self) -> Vec<u32> {
        (0..self.states.len() as u32)
            .filter(|&i| self.states[i as usize].needs_work())
            .collect()
    }
}

/// Reads the staging folder of a stage's current key: which shards are done, running,
/// failed, lost or not started. Fails when the stage has no key yet (inputs not committed).
pub fn shard_states(
    pipeline: &Pipeline,
    dataset: &Dataset,
    snap: &Snapshot,
    stage_id: &str,
) -> Result<StageShards, RunError> {
    check_ids(pipeline, "--stage", &[stage_id.to_string()])?;
    let st = pipeline.stage(stage_id).expect("checked");
    let key = pipeline
        .stage_key(st, snap)
        .map_err(|reason| RunError::NotReady {
            stage: st.id.clone(),
            reason,
            hint: "",
        })?;
    let work = StageRun::new(dataset, pipeline, st, &key, snap, None);
    let dir = work.staging.join("shards");
    let states = (0..key.shards)
        .map(|i| match work.cached(i) {
            Some(_) => ShardState::Done,
            None => read_markers(&dir, i),
        })
        .collect();
    Ok(StageShards {
        stage: st.id.clone(),
        key: key.key.clone(),
        states,
    })
}

/// Publishes a stage whose shards are all in staging (from `run-shard`), computing nothing.
pub fn commit(
    pipeline: &Pipeline,
    stage_id: &str,
    observer: &dyn Observer,
) -> Result<u64, RunError> {
    check_ids(pipeline, "--stage", &[stage_id.to_string()])?;
    let st = pipeline.stage(stage_id).expect("checked");
    let dataset = Dataset::open(&pipeline.spec.dataset)?;
    let lock = dataset.lock()?;
    for action in dataset.recover(&lock)? {
        observer.event(&Event::Recovered { action });
    }
    let snap = dataset.latest()?;
    let key = pipeline
        .stage_key(st, &snap)
        .map_err(|reason| RunError::NotReady {
            stage: st.id.clone(),
            reason,
            hint: "",
        })?;
    let work = StageRun::new(&dataset, pipeline, st, &key, &snap, None);
    let missing: Vec<u32> = (0..key.shards)
        .filter(|&i| work.cached(i).is_none())
        .collect();
    if !missing.is_empty() {
        return Err(RunError::ShardsMissing {
            stage: st.id.clone(),
            shards: key.shards,
            missing,
        });
    }
    let pool = thread_pool(Some(1));
    let cancel = AtomicBool::new(false);
    let snap = work.run_and_commit(
        &lock,
        &pool,
        observer,
        &cancel,
        vec!["commit".into()],
        false,
    )?;
    Ok(snap.id)
}

/// One stage with a fixed key: where its shards go, and how they are run and committed.
struct StageRun<'a> {
    dataset: &'a Dataset,
    pipeline: &'a Pipeline,
    stage: &'a PlannedStage,
    key: &'a StageKey,
    inputs: BTreeMap<String, InputTable>,
    previous: BTreeMap<String, PreviousOutput>,
    staging: PathBuf,
    run_id: Option<&'a str>,
    over_rows: Option<u64>,
}

impl<'a> StageRun<'a> {
    fn new(
        dataset: &'a Dataset,
        pipeline: &'a Pipeline,
        stage: &'a PlannedStage,
        key: &'a StageKey,
        snap: &Snapshot,
        run_id: Option<&'a str>,
    ) -> StageRun<'a> {
        let inputs = stage
            .inputs
            .iter()
            .map(|(slot, inp)| {
                let t = &snap.tables[&inp.dir];
                (slot.clone(), input_table(dataset, slot, &inp.dir, t))
            })
            .collect::<BTreeMap<_, _>>();
        let over_rows = match &stage.sharding {
            super::spec::Sharding::Over { slot, .. } => Some(inputs[slot].rows),
            super::spec::Sharding::Count(_) => None,
        };
        // What this stage committed before, output by output, for stages that extend
        // their previous rows instead of computing them again.
        let previous = stage
            .outputs
            .iter()
            .filter_map(|o| {
                let t = snap.tables.get(&o.dir).filter(|t| t.stage == stage.id)?;
                let record = snap.stages.get(&stage.id)?.clone();
                let table = input_table(dataset, &o.decl.name, &o.dir, t);
                Some((o.decl.name.clone(), PreviousOutput { table, record }))
            })
            .collect();
        StageRun {
            dataset,
            pipeline,
            stage,
            key,
            inputs,
            previous,
            staging: dataset.staging_dir(&key.key),
            run_id,
            over_rows,
        }
    }

    fn fragment_path(&self, shard: u32) -> PathBuf {
        self.staging.join("shards").join(format!("{shard:05}.json"))
    }

    fn file_name(&self, shard: u32) -> String {
        format!(
            "part-{}-{shard:05}-of-{:05}.parquet",
            &self.key.key[..12],
            self.key.shards
        )
    }

    /// The fragment of a shard that finished earlier, if its files are all in place.
    fn cached(&self, shard: u32) -> Option<Fragment> {
        let text = std::fs::read_to_string(self.fragment_path(shard)).ok()?;
        let frag: Fragment = serde_json::from_str(&text).ok()?;
        let ok = frag.key == self.key.key
            && frag.shard == shard
            && frag.files.len() == self.stage.outputs.len()
            && frag.files.iter().all(|f| {
                let p = self.staging.join("out").join(&f.dir).join(&f.name);
                std::fs::metadata(p).is_ok_and(|m| m.len() == f.bytes)
            });
        ok.then_some(frag)
    }

    fn shard_info(&self, index: u32) -> ShardInfo {
        let rows = match (&self.stage.sharding, self.over_rows) {
            (super::spec::Sharding::Over { size, .. }, Some(total)) => {
                let lo = (u64::from(index) * size).min(total);
                Some(lo..(lo + size).min(total))
            }
            _ => None,
        };
        ShardInfo {
            index,
            count: self.key.shards,
            rows,
        }
    }

    fn targets(&self, shard: u32) -> Vec<OutputTarget> {
        let inputs: BTreeMap<&str, serde_json::Value> = self
            .key
            .inputs
            .iter()
            .map(|(slot, r)| {
                (
                    slot.as_str(),
                    serde_json::json!({"table": r.table, "version": r.version, "snapshot": r.snapshot}),
                )
            })
            .collect();
        let base: BTreeMap<String, String> = [
            ("stage", self.stage.id.clone()),
            ("stage_kind", self.stage.kind.clone()),
            ("stage_key", self.key.key.clone()),
            ("shard", format!("{shard}/{}", self.key.shards)),
            ("shard_key", shard_key(&self.key.key, shard)),
            ("code_version", self.stage.stage.code_version().to_string()),
            ("params", self.stage.params.canonical.to_string()),
            ("seed", self.pipeline.spec.seed.to_string()),
            ("inputs", serde_json::to_string(&inputs).expect("json")),
            ("multigrasp_version", env!("CARGO_PKG_VERSION").to_string()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        self.stage
            .outputs
            .iter()
            .map(|o| OutputTarget {
                decl: o.decl.clone(),
                table: o.table.clone(),
                dir: o.dir.clone(),
                schema: o.schema.clone(),
                file: self
                    .staging
                    .join("out")
                    .join(&o.dir)
                    .join(self.file_name(shard)),
                metadata: base.clone(),
            })
            .collect()
    }

    /// Computes one shard and leaves its files and fragment in staging.
    /// `alone`: the shard has the process to itself, so the process's CPU time is its own.
    fn run_one(
        &self,
        shard: u32,
        observer: &dyn Observer,
        cancel: &AtomicBool,
        alone: bool,
    ) -> Result<Fragment, StageError> {
        let started = Instant::now();
        let cpu_before = process_cpu_ms();
        let targets = self.targets(shard);
        let ctx = ShardContext::new(
            &self.stage.id,
            self.shard_info(shard),
            self.pipeline.spec.seed,
            &self.inputs,
            &self.previous,
            &targets,
            cancel,
            observer,
            self.staging.join("scratch").join(format!("{shard:05}")),
        );
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let mut ctx = ctx;
            self.stage.stage.run_shard(&self.stage.params, &mut ctx)?;
            ctx.finish()
        }));
        let written = match outcome {
            Ok(r) => r,
            Err(panic) => {
                let text = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                Err(StageError::Panicked { message: text })
            }
        };
        let written = match written {
            Ok(w) => w,
            Err(e) => {
                observer.event(&Event::ShardFailed {
                    stage: self.stage.id.clone(),
                    shard,
                    error: e.to_string(),
                });
                return Err(e);
            }
        };
        let frag = Fragment {
            stage: self.stage.id.clone(),
            key: self.key.key.clone(),
            shard,
            of: self.key.shards,
            shard_key: shard_key(&self.key.key, shard),
            files: written
                .iter()
                .map(|(dir, f)| FragmentFile {
                    dir: dir.clone(),
                    name: f
                        .path
                        .file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned(),
                    rows: f.rows,
                    bytes: f.bytes,
                    blake3: f.blake3.clone(),
                    mtime_ns: crate::store::mtime_ns(&f.path),
                })
                .collect(),
            ms: started.elapsed().as_millis() as u64,
            cpu_ms: alone.then(|| process_cpu_ms().saturating_sub(cpu_before)),
            pid: std::process::id(),
            finished: now_rfc3339(),
        };
        let path = self.fragment_path(shard);
        let dir = path.parent().expect("has parent");
        std::fs::create_dir_all(dir).map_err(StoreError::io(dir))?;
        for out_dir in written.iter().filter_map(|(_, f)| f.path.parent()) {
            crate::store::sync_dir(out_dir)?;
        }
        let text = serde_json::to_string_pretty(&frag).expect("json") + "\n";
        crate::store::write_atomic(&path, text.as_bytes())?;
        observer.event(&Event::ShardDone {
            stage: self.stage.id.clone(),
            shard,
            rows: frag.files.iter().map(|f| f.rows).sum(),
            ms: frag.ms,
        });
        Ok(frag)
    }

    /// Runs the shards not yet in staging (when `compute`), then commits the stage.
    fn run_and_commit(
        &self,
        lock: &WriterLock,
        pool: &rayon::ThreadPool,
        observer: &dyn Observer,
        cancel: &AtomicBool,
        reasons: Vec<String>,
        compute: bool,
    ) -> Result<Snapshot, RunError> {
        let started = Instant::now();
        self.dataset.clean_staging(&self.key.key)?;
        let n = self.key.shards;
        let mut fragments: Vec<Option<Fragment>> = (0..n).map(|i| self.cached(i)).collect();
        let cached = fragments.iter().filter(|f| f.is_some()).count() as u32;
        // CPU time: the shards computed here share this process, whose CPU time over the
        // compute phase is theirs (stages run one at a time); shards from other processes
        // bring their own figure, when they recorded one.
        let cached_cpu: Option<u64> = fragments.iter().flatten().map(|f| f.cpu_ms).sum();
        let cpu_before = process_cpu_ms();
        observer.event(&Event::StageStart {
            stage: self.stage.id.clone(),
            kind: self.stage.kind.clone(),
            key: self.key.key.clone(),
            shards: n,
            cached,
            reasons,
        });
        if compute {
            let todo: Vec<u32> = (0..n)
                .filter(|&i| fragments[i as usize].is_none())
                .collect();
            let results: Vec<(u32, Result<Fragment, StageError>)> = pool.install(|| {
                todo.par_iter()
                    .with_max_len(1)
                    .map(|&i| (i, self.run_one(i, observer, cancel, false)))
                    .collect()
            });
            let mut failures: Vec<(u32, StageError)> = Vec::new();
            for (i, r) in results {
                match r {
                    Ok(f) => fragments[i as usize] = Some(f),
                    Err(e) => failures.push((i, e)),
                }
            }
            let failed = failures.len() as u32;
            if let Some((shard, error)) = failures.into_iter().next() {
                observer.event(&Event::StageFailed {
                    stage: self.stage.id.clone(),
                    failed,
                    error: error.to_string(),
                });
                return Err(RunError::StageFailed {
                    stage: self.stage.id.clone(),
                    shard,
                    error: Box::new(error),
                    failed,
                });
            }
        }
        let fragments: Vec<Fragment> = fragments
            .into_iter()
            .map(|f| f.expect("all shards done"))
            .collect();
        let cpu_ms = cached_cpu.map(|c| c + process_cpu_ms().saturating_sub(cpu_before));

        let mut tables = Vec::new();
        let mut total_rows = 0;
        for o in &self.stage.outputs {
            let mut files = Vec::new();
            for frag in &fragments {
                for f in frag.files.iter().filter(|f| f.dir == o.dir) {
                    files.push(FileEntry {
                        path: format!("{}/{}", o.dir, f.name),
                        rows: f.rows,
                        bytes: f.bytes,
                        blake3: f.blake3.clone(),
                        mtime_ns: f.mtime_ns,
                    });
                }
            }
            files.sort_by(|a, b| a.path.cmp(&b.path));
            let rows = files.iter().map(|f| f.rows).sum();
            let mut h = blake3::Hasher::new();
            h.update(self.key.key.as_bytes());
            for f in &files {
                h.update(f.blake3.as_bytes());
            }
            let version = h.finalize().to_hex().to_string();
            total_rows += rows;
            tables.push(TableCommit {
                dir: o.dir.clone(),
                entry: TableEntry {
                    table: o.table.clone(),
                    schema: o.schema.name.clone(),
                    schema_version: o.schema.version,
                    version,
                    key: self.key.key.clone(),
                    stage: self.stage.id.clone(),
                    committed_in: 0,
                    rows,
                    files,
                },
                staged: self.staging.join("out").join(&o.dir),
            });
        }
        let record = StageRecord {
            kind: self.stage.kind.clone(),
            code_version: self.stage.stage.code_version(),
            params: self.stage.params.canonical.clone(),
            seed: self.pipeline.spec.seed,
            inputs: self.key.inputs.clone(),
            shards: n,
            files: self.key.files.clone(),
            key: self.key.key.clone(),
            outputs: Vec::new(),
            committed_in: 0,
            run_id: self.run_id.map(str::to_string),
            shard_wall_ms: fragments.iter().map(|f| f.ms).sum(),
            cpu_ms,
            elapsed_ms: Some(started.elapsed().as_millis() as u64),
        };
        let snap = self
            .dataset
            .commit_stage(lock, &self.stage.id, record, tables, self.run_id)?;
        // The files moved into the table folders; the fragments are spent.
        let _ = std::fs::remove_dir_all(&self.staging);
        observer.event(&Event::StageCommit {
            stage: self.stage.id.clone(),
            snapshot: snap.id,
            rows: total_rows,
            ms: started.elapsed().as_millis() as u64,
        });
        Ok(snap)
    }
}

/// CPU time (user + system) this process has used so far, in milliseconds.
/// Committed table `t` (folder `dir`) as a stage reads it through `slot`.
fn input_table(dataset: &Dataset, slot: &str, dir: &str, t: &TableEntry) -> InputTable {
    InputTable {
        slot: slot.to_string(),
        dir: dir.to_string(),
        table: t.table.clone(),
        schema: t.schema.clone(),
        version: t.version.clone(),
        snapshot: t.committed_in,
        rows: t.rows,
        files: t
            .files
            .iter()
            .map(|f| (dataset.root().join(&f.path), f.rows))
            .collect(),
    }
}

fn process_cpu_ms() -> u64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) } != 0 {
        return 0;
    }
    let ms = |t: libc::timeval| t.tv_sec as u64 * 1000 + t.tv_usec as u64 / 1000;
    ms(usage.ru_utime) + ms(usage.ru_stime)
}

/// Path helper for tests and tools: where the fragment of a shard lives.
pub fn fragment_path(dataset: &Path, stage_key: &str, shard: u32) -> PathBuf {
    dataset
        .join("_meta")
        .join("staging")
        .join(stage_key)
        .join("shards")
        .join(format!("{shard:05}.json"))
}
