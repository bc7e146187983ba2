//! The executors over `run-shard` / `commit`: worker processes, and a real single-node Slurm
//! (started by `tools/slurm/slurm-up.sh` when it is not running; `.ci/run` starts it). Each
//! test checks the tables themselves (BLAKE3 of every committed file against a local
//! `multigrasp run`), never only job states.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use crate::common::*;

/// Two stages, 6 and 4 shards; each `gen` shard takes 1.5 s so one can be killed mid-run.
fn pipeline_text(dataset: &Path) -> String {
    format!(
        "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\n\
         params = {{ rows = 6000, per_placement = 50, delay_ms = 1500 }}\n\
         shards = {{ count = 6 }}\n\n\
         [[stage]]\nid = \"sum\"\nkind = \"table_summary\"\ninputs = {{ rows = \"gen\" }}\n\
         shards = {{ over = \"rows\", size = 1500 }}\n",
        header("cluster", dataset, 11)
    )
}

/// The committed table files of a dataset (everything outside `_meta`) with their hashes.
fn tables(dataset: &Path) -> BTreeMap<String, String> {
    let t: BTreeMap<String, String> = tree_digest(dataset)
        .into_iter()
        .filter(|(k, v)| !k.starts_with("_meta") && v != "dir")
        .collect();
    assert!(
        t.keys().filter(|k| k.ends_with(".parquet")).count() >= 10,
        "{t:?}"
    );
    t
}

/// The tables a local `multigrasp run` makes of the test pipeline (computed once).
fn local_tables() -> &'static BTreeMap<String, String> {
    static LOCAL: OnceLock<BTreeMap<String, String>> = OnceLock::new();
    LOCAL.get_or_init(|| {
        let s = Scratch::new("cluster-local");
        let ds = s.join("ds");
        let file = write_pipeline(&s.path, "p", &pipeline_text(&ds));
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        tables(&ds)
    })
}

/// `SLURM_CONF` of a running single-node Slurm; starts one when there is none (Debian's
/// slurm-wlm, as root: `tools/slurm/slurm-up.sh`), or says why it cannot.
fn slurm_conf() -> Result<&'static str, String> {
    static CONF: OnceLock<Result<String, String>> = OnceLock::new();
    CONF.get_or_init(|| {
        let base = std::env::var("SLURM_BASE").unwrap_or_else(|_| "/tmp/slurm-ci".into());
        let conf = format!("{base}/slurm.conf");
        let up = || {
            Command::new("sinfo")
                .args(["-h", "-o", "%T"])
                .env("SLURM_CONF", &conf)
                .output()
                .is_ok_and(|o| {
                    let s = String::from_utf8_lossy(&o.stdout);
                    o.status.success() && s.lines().any(|l| l == "idle" || l == "mixed")
                })
        };
        if !up() {
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/slurm/slurm-up.sh");
            let out = Command::new("bash")
                .arg(&script)
                .env("SLURM_BASE", &base)
                .output()
                .map_err(|e| format!("cannot run bash: {e}"))?;
            if !(out.status.success() && up()) {
                return Err(format!(
                    "these tests need Slurm: {} could not start one (it installs Debian's \
                     slurm-wlm and starts slurmctld + slurmd as root):\n{}{}",
                    script.display(),
                    stdout(&out),
                    stderr(&out)
                ));
            }
        }
        Ok(conf)
    })
    .as_deref()
    .map_err(Clone::clone)
}

fn mg(cwd: &Path, args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .env(
            "SLURM_CONF",
            slurm_conf().expect("the test checked for Slurm"),
        )
        .output()
        .expect("the binary runs")
}

/// Waits until some shard of the dataset's staging has a running marker; returns it.
fn running_marker(ds: &Path, within: Duration) -> serde_json::Value {
    let t0 = Instant::now();
    let staging = ds.join("_meta/staging");
    loop {
        if let Ok(keys) = std::fs::read_dir(&staging) {
            for k in keys.flatten() {
                if let Ok(files) = std::fs::read_dir(k.path().join("shards")) {
                    for f in files.flatten() {
                        let name = f.file_name().to_string_lossy().into_owned();
                        // Not a marker still being written (`.tmp-<pid>-<name>`): a
                        // worker killed before its rename never had a running marker.
                        if name.ends_with(".running.json")
                            && !name.starts_with(".tmp-")
                            && let Ok(text) = std::fs::read_to_string(f.path())
                            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&text)
                        {
                            return v;
                        }
                    }
                }
            }
        }
        assert!(t0.elapsed() < within, "no shard started within {within:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The log files of a stage's shards: shard -> number of attempts that logged.
fn log_counts(ds: &Path, stage: &str) -> BTreeMap<u32, usize> {
    let mut counts = BTreeMap::new();
    for d in std::fs::read_dir(ds.join("_meta/logs")).unwrap().flatten() {
        if !d
            .file_name()
            .to_string_lossy()
            .starts_with(&format!("{stage}-"))
        {
            continue;
        }
        for f in std::fs::read_dir(d.path()).unwrap().flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if let Some(rest) = name.strip_prefix("shard-") {
                let shard: u32 = rest[..5].parse().unwrap();
                *counts.entry(shard).or_default() += 1;
            }
        }
    }
    counts
}

fn submission_records(ds: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(ds.join("_meta/submissions"))
        .map(|r| r.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn slurm_runs_the_pipeline_as_job_arrays_with_the_tables_of_a_local_run() {
    require!(
        "cluster::slurm_runs_the_pipeline_as_job_arrays_with_the_tables_of_a_local_run",
        slurm_conf()
    );
    let s = Scratch::new("slurm");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &pipeline_text(&ds));
    let f = file.to_str().unwrap();
    let t0 = Instant::now();
    let out = mg(&s.path, &["run", f, "--executor", "slurm", "--wait"]);
    let slurm_s = t0.elapsed().as_secs_f64();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}{}",
        stdout(&out),
        stderr(&out)
    );
    let text = stdout(&out);
    assert!(
        text.contains("gen: shards 0,1,2,3,4,5 of 6 as array job"),
        "{text}"
    );
    assert!(
        text.contains("done: gen (snapshot 1), sum (snapshot 2)"),
        "{text}"
    );
    assert_eq!(
        &tables(&ds),
        local_tables(),
        "Slurm and local tables differ"
    );
    // One log per shard, written by the job itself (so the jobs really ran our command).
    let gen_logs = log_counts(&ds, "gen");
    assert_eq!(gen_logs, (0..6).map(|i| (i, 1)).collect(), "{gen_logs:?}");
    assert_eq!(log_counts(&ds, "sum").len(), 4);
    eprintln!("slurm: the two-stage pipeline took {slurm_s:.1} s through sbatch");

    // A second submission of the fresh pipeline submits nothing.
    let records = submission_records(&ds);
    assert_eq!(records.len(), 1);
    let out = mg(&s.path, &["run", f, "--executor", "slurm"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("nothing submitted"),
        "{}",
        stdout(&out)
    );
    assert_eq!(submission_records(&ds), records);
    let status = stdout(&mg(&s.path, &["status", f]));
    assert!(!status.contains("submission"), "{status}");
}

#[test]
fn slurm_detects_a_cancelled_shard_and_resume_computes_only_it() {
    require!(
        "cluster::slurm_detects_a_cancelled_shard_and_resume_computes_only_it",
        slurm_conf()
    );
    let s = Scratch::new("slurm-kill");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &pipeline_text(&ds));
    let f = file.to_str().unwrap();
    let out = mg(&s.path, &["run", f, "--executor", "slurm"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let marker = running_marker(&ds, Duration::from_secs(60));
    // While it runs, a second submission is refused (nothing is submitted twice).
    let out = mg(&s.path, &["run", f, "--executor", "slurm"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("is still running"),
        "{}",
        stderr(&out)
    );
    assert_eq!(submission_records(&ds).len(), 1);
    let job = marker["job"].as_str().expect("a job id").to_string();
    let shard = marker["shard"].as_u64().unwrap();
    assert!(
        job.ends_with(&format!("_{shard}")),
        "{job} runs shard {shard}"
    );
    let c = Command::new("scancel")
        .arg(&job)
        .env(
            "SLURM_CONF",
            slurm_conf().expect("the test checked for Slurm"),
        )
        .status()
        .unwrap();
    assert!(c.success());

    // The commit job finds the shard missing and the submission fails, naming job and log.
    let record = submission_records(&ds)[0].clone();
    let t0 = Instant::now();
    loop {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&record).unwrap()).unwrap();
        if v["state"] == "failed" {
            break;
        }
        assert_ne!(v["state"], "done", "a cancelled shard went unnoticed: {v}");
        assert!(t0.elapsed() < Duration::from_secs(90), "{v}");
        std::thread::sleep(Duration::from_millis(200));
    }
    let status = stdout(&mg(&s.path, &["status", f]));
    assert!(
        status.contains(&format!(
            "shard {shard}: failed: killed by SIGTERM (job {job}"
        )),
        "{status}"
    );
    assert!(
        status.contains(&format!("shard-{shard:05}.job-")),
        "the log is named: {status}"
    );
    assert!(status.contains("5 done, 0 running, 1 failed"), "{status}");

    let out = mg(
        &s.path,
        &["run", f, "--executor", "slurm", "--resume", "--wait"],
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}{}",
        stdout(&out),
        stderr(&out)
    );
    assert!(
        stdout(&out).contains(&format!("gen: shards {shard} of 6 as array job")),
        "only the cancelled shard is resubmitted: {}",
        stdout(&out)
    );
    let logs = log_counts(&ds, "gen");
    for i in 0..6u32 {
        let want = if u64::from(i) == shard { 2 } else { 1 };
        assert_eq!(logs[&i], want, "shard {i}: {logs:?}");
    }
    assert_eq!(&tables(&ds), local_tables());
}

#[test]
fn worker_processes_match_run_and_resume_after_a_killed_worker() {
    let s = Scratch::new("procs");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &pipeline_text(&ds));
    let f = file.to_str().unwrap();
    let out = cli(&s.path, &["run", f, "--executor", "processes", "-j", "3"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(&tables(&ds), local_tables());

    // Kill one worker (SIGKILL: no chance to say goodbye) while it computes its shard.
    let ds2 = s.join("ds2");
    let child = Command::new(bin())
        .args([
            "run",
            f,
            "--dataset",
            ds2.to_str().unwrap(),
            "--executor",
            "processes",
            "-j",
            "2",
        ])
        .current_dir(&s.path)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let marker = running_marker(&ds2, Duration::from_secs(30));
    let pid = marker["pid"].as_u64().unwrap() as i32;
    let shard = marker["shard"].as_u64().unwrap();
    // SAFETY: sends a signal to a process this test started (a grandchild).
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains(&format!("shard {shard}: lost: its process is gone"))
            && err.contains("the worker was killed by signal 9 (SIGKILL)")
            && err.contains(&format!("shard-{shard:05}.pid-")),
        "{err}"
    );
    assert!(visible_parquet(&ds2).is_empty(), "nothing committed");

    let out = cli(
        &s.path,
        &[
            "run",
            f,
            "--dataset",
            ds2.to_str().unwrap(),
            "--executor",
            "processes",
            "-j",
            "2",
            "--resume",
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("5 of 6 shards already in staging, 1 to run"),
        "{}",
        stderr(&out)
    );
    assert_eq!(&tables(&ds2), local_tables());
}

#[test]
fn slurm_flags_need_the_slurm_executor() {
    let s = Scratch::new("exec-flags");
    let file = write_pipeline(&s.path, "p", &pipeline_text(&s.join("ds")));
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--wait"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("need --executor slurm"),
        "{}",
        stderr(&out)
    );
    assert!(!s.join("ds").exists(), "nothing was created");
}

fn slurm_conf_path() -> &'static str {
    slurm_conf().expect("the test checked for Slurm")
}

/// What `squeue` says of one job or array task (`PENDING`, `RUNNING`, ...; empty when gone).
fn squeue_state(job: &str) -> String {
    let out = Command::new("squeue")
        .args(["-h", "-o", "%T", "-j", job])
        .env("SLURM_CONF", slurm_conf_path())
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

fn scancel(job: &str) {
    let out = Command::new("scancel")
        .arg(job)
        .env("SLURM_CONF", slurm_conf_path())
        .output()
        .unwrap();
    assert!(out.status.success(), "scancel {job}: {}", stderr(&out));
}

/// No stage is left half-done in staging.
fn assert_staging_empty(ds: &Path) {
    let staging = ds.join("_meta/staging");
    let left: Vec<String> = std::fs::read_dir(&staging)
        .map(|r| {
            r.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    assert!(left.is_empty(), "staging left over: {left:?}");
}

#[test]
fn slurm_wait_names_cancelled_array_tasks_and_resume_completes_with_local_tables() {
    require!(
        "cluster::slurm_wait_names_cancelled_array_tasks_and_resume_completes_with_local_tables",
        slurm_conf()
    );
    let s = Scratch::new("slurm-cancel-wait");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &pipeline_text(&ds));
    let f = file.to_str().unwrap();
    let (out_path, err_path) = (s.join("wait.out"), s.join("wait.err"));
    // At most 2 tasks at once: the last ones wait (PENDING) behind the first (1.5 s each).
    let mut child = Command::new(bin())
        .args([
            "run",
            f,
            "--executor",
            "slurm",
            "--array-limit",
            "2",
            "--wait",
        ])
        .current_dir(&s.path)
        .env("SLURM_CONF", slurm_conf_path())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let marker = running_marker(&ds, Duration::from_secs(60));
    let job = marker["job"].as_str().expect("a job id").to_string();
    let shard = marker["shard"].as_u64().unwrap() as u32;
    let array = job.split('_').next().unwrap().to_string();
    assert_eq!(job, format!("{array}_{shard}"));
    let pending = if shard == 5 { 4 } else { 5 };
    let pending_task = format!("{array}_{pending}");
    assert_eq!(squeue_state(&pending_task), "PENDING", "{pending_task}");
    // One running task (SIGTERM, mid-shard) and one still queued.
    scancel(&job);
    scancel(&pending_task);

    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if t0.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            panic!(
                "--wait did not end within 90 s: {}",
                std::fs::read_to_string(&err_path).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let err = std::fs::read_to_string(&err_path).unwrap();
    assert_eq!(status.code(), Some(2), "{err}");
    for want in [
        "stage gen: 2 of 6 shards did not finish".to_string(),
        "rerun with --resume to compute only these".to_string(),
        format!("shard {shard}: failed: killed by SIGTERM (job {job}, pid "),
        format!(
            "shard {pending}: not started; array task {pending_task} left the queue without \
             running it (cancelled while pending?)"
        ),
    ] {
        assert!(err.contains(&want), "missing {want:?} in:\n{err}");
    }
    assert!(visible_parquet(&ds).is_empty(), "nothing of gen committed");

    let out = mg(
        &s.path,
        &["run", f, "--executor", "slurm", "--resume", "--wait"],
    );
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}{}",
        stdout(&out),
        stderr(&out)
    );
    let (a, b) = (shard.min(pending), shard.max(pending));
    assert!(
        stdout(&out).contains(&format!("gen: shards {a},{b} of 6 as array job")),
        "only the two cancelled shards are resubmitted: {}",
        stdout(&out)
    );
    // The cancelled running shard logged twice, the cancelled pending one once (it never
    // ran before), the others once: no finished shard was computed again.
    let logs = log_counts(&ds, "gen");
    for i in 0..6u32 {
        let want = if i == shard { 2 } else { 1 };
        assert_eq!(logs.get(&i), Some(&want), "shard {i}: {logs:?}");
    }
    assert_eq!(
        &tables(&ds),
        local_tables(),
        "Slurm (after --resume) and local tables differ"
    );
    assert_staging_empty(&ds);
    let v = mg(&s.path, &["verify", ds.to_str().unwrap()]);
    assert_eq!(v.status.code(), Some(0), "{}{}", stdout(&v), stderr(&v));
    assert!(stdout(&v).starts_with("ok: "), "{}", stdout(&v));
}

/// A dataset whose `gen` is committed and whose `sum` is stale, so that a Slurm run has
/// work to submit; and the pipeline file.
fn half_done(s: &Scratch) -> (PathBuf, PathBuf) {
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &gen_and_summary("faults", &ds, 600, 2));
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--until", "gen"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(!visible_parquet(&ds).is_empty());
    (ds, file)
}

#[test]
fn slurm_without_sbatch_on_path_is_refused_before_anything_is_written() {
    let s = Scratch::new("no-sbatch");
    let (ds, file) = half_done(&s);
    let f = file.to_str().unwrap();
    let empty = s.join("empty-bin");
    std::fs::create_dir_all(&empty).unwrap();
    let run = |args: &[&str]| {
        Command::new(bin())
            .args(args)
            .current_dir(&s.path)
            .env("PATH", &empty)
            .output()
            .unwrap()
    };
    let before = tree_digest(&ds);
    let fresh = s.join("new-ds");
    for args in [
        vec!["run", f, "--executor", "slurm", "--wait"],
        vec!["run", f, "--executor", "slurm", "--resume"],
        vec![
            "run",
            f,
            "--executor",
            "slurm",
            "--dataset",
            fresh.to_str().unwrap(),
        ],
    ] {
        let out = run(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.starts_with(&format!(
                "error: --executor slurm needs Slurm's `sbatch`, which is not on PATH \
                 (PATH={}); nothing was submitted: install Slurm's client commands \
                 (Debian/Ubuntu: `apt install slurm-client`",
                empty.display()
            )) && err.contains("add the folder that holds `sbatch` to PATH"),
            "{args:?}: {err}"
        );
        assert!(stdout(&out).is_empty(), "{}", stdout(&out));
    }
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
    assert!(!fresh.exists(), "a dataset was created");

    // A fresh pipeline submits nothing and needs no Slurm.
    let out = cli(&s.path, &["run", f]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let out = run(&["run", f, "--executor", "slurm", "--wait"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("faults: every selected stage is fresh; nothing submitted"),
        "{}",
        stdout(&out)
    );
}

#[test]
fn slurm_refuses_a_partition_that_does_not_exist_naming_the_ones_that_do() {
    require!(
        "cluster::slurm_refuses_a_partition_that_does_not_exist_naming_the_ones_that_do",
        slurm_conf()
    );
    let s = Scratch::new("no-partition");
    let (ds, file) = half_done(&s);
    let f = file.to_str().unwrap();
    let listed = Command::new("sinfo")
        .args(["--all", "-h", "-o", "%P"])
        .env("SLURM_CONF", slurm_conf_path())
        .output()
        .unwrap();
    let known: Vec<String> = stdout(&listed)
        .lines()
        .map(|l| match l.trim().strip_suffix('*') {
            Some(n) => format!("{n} (default)"),
            None => l.trim().to_string(),
        })
        .collect();
    assert!(!known.is_empty());
    let before = tree_digest(&ds);
    let fresh = s.join("new-ds");
    let cases: Vec<(Vec<&str>, String)> = vec![
        (
            vec!["--partition", "nosuch", "--wait"],
            format!(
                "error: Slurm has no partition `nosuch` (`sinfo` lists: {}); nothing was \
                 submitted: pass one of those to --partition, or leave --partition out for \
                 the default one\n",
                known.join(", ")
            ),
        ),
        (
            vec!["--sbatch-arg=--partition=nosuch2", "--resume"],
            "error: Slurm has no partition `nosuch2`".into(),
        ),
        (
            vec!["--sbatch-arg=--time=bogus"],
            "error: sbatch refuses the job options of this submission (`--job-name=mg-check \
             --array=0 --cpus-per-task=1 --time=bogus`, from --partition, --array-limit and \
             --sbatch-arg); nothing was submitted:\nsbatch: error: Invalid --time specification"
                .into(),
        ),
    ];
    for (extra, want) in &cases {
        for dataset in [None, Some(fresh.to_str().unwrap())] {
            let mut args = vec!["run", f, "--executor", "slurm"];
            args.extend(extra.iter().copied());
            if let Some(d) = dataset {
                args.extend(["--dataset", d]);
            }
            let out = mg(&s.path, &args);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
            assert!(
                stderr(&out).starts_with(want.as_str()),
                "{args:?}: {}",
                stderr(&out)
            );
        }
    }
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
    assert!(!fresh.exists(), "a dataset was created");
}
