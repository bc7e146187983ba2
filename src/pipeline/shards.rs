//! What a stage's staging folder says about each of its shards. `run-shard` leaves, next to
//! the fragments of finished shards (written by `exec`):
//!
//! ```text
//! _meta/staging/<key>/shards/00003.json          fragment: the shard is done
//! _meta/staging/<key>/shards/00003.running.json  a process computes it; the file's mtime is
//!                                                 its heartbeat, renewed every 2 s
//! _meta/staging/<key>/shards/00003.failed.json   it stopped: an error, or a signal (scancel)
//! ```
//!
//! The executors and `multigrasp status` judge shards by these files, never by a scheduler's
//! job states: a job that Slurm calls COMPLETED without a fragment is a missing shard, and a
//! marker whose heartbeat stopped (a SIGKILL, a lost node) is a lost one.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};

use crate::store::{StoreError, now_rfc3339, process_alive, write_atomic};

/// How often a running shard renews its heartbeat.
pub const HEARTBEAT: Duration = Duration::from_secs(2);
/// A running marker older than this (no heartbeat) belongs to a lost shard.
pub const LOST_AFTER: Duration = Duration::from_secs(30);
/// The environment variable through which an executor tells `run-shard` where its log goes
/// (`%A` is replaced by `SLURM_ARRAY_JOB_ID`, `%5a` by the shard index in five digits, as
/// Slurm's `--output` patterns do).
pub const LOG_ENV: &str = "MULTIGRASP_SHARD_LOG";

/// One attempt at a shard: who computes it, where its output goes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// Shard index.
    pub shard: u32,
    /// Scheduler job id (`12_3` for task 3 of array job 12), when run by one.
    pub job: Option<String>,
    /// Host name.
    pub host: String,
    /// Process id on that host.
    pub pid: u32,
    /// The attempt's log file, when an executor gave one.
    pub log: Option<String>,
    /// When it started (RFC 3339).
    pub started: String,
}

/// How an attempt ended without a fragment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Failure {
    /// The attempt.
    #[serde(flatten)]
    pub attempt: Attempt,
    /// What went wrong.
    pub error: String,
    /// When (RFC 3339).
    pub at: String,
}

/// A shard as the staging folder shows it.
#[derive(Debug, Clone, PartialEq)]
pub enum ShardState {
    /// Its fragment and files are in staging.
    Done,
    /// A process renews its heartbeat (`age`: since the last one).
    Running {
        /// The attempt.
        attempt: Attempt,
        /// Time since the last heartbeat.
        age: Duration,
    },
    /// A marker whose process is gone or whose heartbeat stopped.
    Lost {
        /// The attempt.
        attempt: Attempt,
        /// Time since the last heartbeat.
        age: Duration,
        /// The process is known to be gone (same host, no such pid).
        gone: bool,
    },
    /// The last attempt failed.
    Failed(Failure),
    /// Never started (or started by an older program that left no marker).
    NotStarted,
}

impl ShardState {
    /// Whether an executor should (re)submit this shard.
    pub fn needs_work(&self) -> bool {
        matches!(
            self,
            ShardState::Lost { .. } | ShardState::Failed(_) | ShardState::NotStarted
        )
    }

    /// One line about a shard that is not done: what happened, its job and its log.
    pub fn describe(&self) -> String {
        let whose = |a: &Attempt| {
            let mut s = match &a.job {
                Some(j) => format!("job {j}, pid {} on {}", a.pid, a.host),
                None => format!("pid {} on {}", a.pid, a.host),
            };
            if let Some(log) = &a.log {
                s.push_str(&format!(", log {log}"));
            }
            s
        };
        match self {
            ShardState::Done => "done".into(),
            ShardState::Running { attempt, age } => format!(
                "running ({}; heartbeat {:.0} s ago)",
                whose(attempt),
                age.as_secs_f64()
            ),
            ShardState::Lost {
                attempt,
                gone: true,
                ..
            } => {
                format!("lost: its process is gone ({})", whose(attempt))
            }
            ShardState::Lost { attempt, age, .. } => format!(
                "lost: no heartbeat for {:.0} s ({})",
                age.as_secs_f64(),
                whose(attempt)
            ),
            ShardState::Failed(f) => format!("failed: {} ({})", f.error, whose(&f.attempt)),
            ShardState::NotStarted => "not started".into(),
        }
    }
}

fn marker(shards_dir: &Path, shard: u32, what: &str) -> PathBuf {
    shards_dir.join(format!("{shard:05}.{what}.json"))
}

/// The markers of one shard: running (with its heartbeat age) and failed, if present.
pub(crate) fn read_markers(shards_dir: &Path, shard: u32) -> ShardState {
    let running = marker(shards_dir, shard, "running");
    if let Ok(text) = std::fs::read_to_string(&running)
        && let Ok(attempt) = serde_json::from_str::<Attempt>(&text)
    {
        let age = std::fs::metadata(&running)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| SystemTime::now().duration_since(t).ok())
            .unwrap_or_default();
        let gone = attempt.host == host_name() && !process_alive(attempt.pid);
        return if gone || age > LOST_AFTER {
            ShardState::Lost { attempt, age, gone }
        } else {
            ShardState::Running { attempt, age }
        };
    }
    let failed = marker(shards_dir, shard, "failed");
    if let Ok(text) = std::fs::read_to_string(&failed)
        && let Ok(f) = serde_json::from_str::<Failure>(&text)
    {
        return ShardState::Failed(f);
    }
    ShardState::NotStarted
}

/// This machine's host name.
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `len` bytes into the buffer it is given.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if rc != 0 {
        return "unknown".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// The scheduler's id of this process's job, if it runs in one (Slurm).
fn job_id() -> Option<String> {
    let var = |k: &str| std::env::var(k).ok().filter(|v| !v.is_empty());
    match (var("SLURM_ARRAY_JOB_ID"), var("SLURM_ARRAY_TASK_ID")) {
        (Some(a), Some(t)) => Some(format!("{a}_{t}")),
        _ => var("SLURM_JOB_ID"),
    }
}

/// The log path an executor announced through [`LOG_ENV`].
fn log_path(shard: u32) -> Option<String> {
    let pattern = std::env::var(LOG_ENV).ok().filter(|v| !v.is_empty())?;
    let array = std::env::var("SLURM_ARRAY_JOB_ID").unwrap_or_default();
    Some(
        pattern
            .replace("%A", &array)
            .replace("%5a", &format!("{shard:05}")),
    )
}

/// The signal that asked this process to stop (0: none).
static SIGNALLED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    SIGNALLED.store(sig, Ordering::SeqCst);
}

/// Makes SIGTERM and SIGINT (what `scancel` and Ctrl-C send) end a running shard with a
/// failure marker that names the signal, instead of leaving a marker to go stale. For
/// processes that run one shard (`run-shard`); call before [`ShardGuard::start`].
pub fn catch_termination() {
    let handler: extern "C" fn(libc::c_int) = on_signal;
    for sig in [libc::SIGTERM, libc::SIGINT] {
        // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
        unsafe {
            libc::signal(sig, handler as libc::sighandler_t);
        }
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        _ => "a signal",
    }
}

/// The running marker of a shard and its heartbeat, for as long as the shard computes.
pub(crate) struct ShardGuard {
    running: PathBuf,
    failed: PathBuf,
    attempt: Attempt,
    stop: Arc<AtomicBool>,
    beat: Option<JoinHandle<()>>,
}

impl ShardGuard {
    /// Writes the running marker and starts the heartbeat.
    pub(crate) fn start(shards_dir: &Path, shard: u32) -> Result<ShardGuard, StoreError> {
        std::fs::create_dir_all(shards_dir).map_err(StoreError::io(shards_dir))?;
        let attempt = Attempt {
            shard,
            job: job_id(),
            host: host_name(),
            pid: std::process::id(),
            log: log_path(shard),
            started: now_rfc3339(),
        };
        let running = marker(shards_dir, shard, "running");
        let failed = marker(shards_dir, shard, "failed");
        let text = serde_json::to_string_pretty(&attempt).expect("json") + "\n";
        write_atomic(&running, text.as_bytes())?;
        let stop = Arc::new(AtomicBool::new(false));
        let beat = {
            let (stop, running, failed, attempt) = (
                stop.clone(),
                running.clone(),
                failed.clone(),
                attempt.clone(),
            );
            std::thread::Builder::new()
                .name("multigrasp-heartbeat".into())
                .spawn(move || heartbeat(&stop, &running, &failed, &attempt))
                .map_err(StoreError::io(shards_dir))?
        };
        Ok(ShardGuard {
            running,
            failed,
            attempt,
            stop,
            beat: Some(beat),
        })
    }

    /// Ends the attempt: on success the markers go (the fragment says it all), on failure a
    /// failure marker stays with the error.
    pub(crate) fn finish(mut self, error: Option<String>) {
        self.stop_beat();
        match error {
            None => {
                let _ = std::fs::remove_file(&self.failed);
            }
            Some(error) => write_failure(&self.failed, &self.attempt, error),
        }
        let _ = std::fs::remove_file(&self.running);
    }

    fn stop_beat(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.beat.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ShardGuard {
    fn drop(&mut self) {
        // A panic between start and finish: the marker stops beating and reads as lost.
        self.stop_beat();
    }
}

fn write_failure(path: &Path, attempt: &Attempt, error: String) {
    let f = Failure {
        attempt: attempt.clone(),
        error,
        at: now_rfc3339(),
    };
    let text = serde_json::to_string_pretty(&f).expect("json") + "\n";
    let _ = write_atomic(path, text.as_bytes());
}

fn heartbeat(stop: &AtomicBool, running: &Path, failed: &Path, attempt: &Attempt) {
    let tick = Duration::from_millis(100);
    let mut since = Duration::ZERO;
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(tick);
        since += tick;
        let sig = SIGNALLED.load(Ordering::SeqCst);
        if sig != 0 {
            write_failure(failed, attempt, format!("killed by {}", signal_name(sig)));
            let _ = std::fs::remove_file(running);
            std::process::exit(128 + sig);
        }
        if since >= HEARTBEAT {
            since = Duration::ZERO;
            if let Ok(f) = std::fs::File::options().append(true).open(running) {
                let _ = f.set_modified(SystemTime::now());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markers_say_running_done_failed_and_lost() {
        let dir = std::env::temp_dir().join(format!("mg-markers-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(read_markers(&dir, 0), ShardState::NotStarted);
        let g = ShardGuard::start(&dir, 0).unwrap();
        match read_markers(&dir, 0) {
            ShardState::Running { attempt, .. } => {
                assert_eq!(attempt.pid, std::process::id());
                assert_eq!(attempt.shard, 0);
            }
            other => panic!("{other:?}"),
        }
        g.finish(Some("boom".into()));
        match read_markers(&dir, 0) {
            ShardState::Failed(f) => assert_eq!(f.error, "boom"),
            other => panic!("{other:?}"),
        }
        // A new attempt that succeeds clears the failure.
        ShardGuard::start(&dir, 0).unwrap().finish(None);
        assert_eq!(read_markers(&dir, 0), ShardState::NotStarted);
        // A marker of a process that no longer exists on this host is lost.
        let dead = Attempt {
            shard: 1,
            job: None,
            host: host_name(),
            pid: u32::MAX - 1,
            log: None,
            started: now_rfc3339(),
        };
        std::fs::write(
            marker(&dir, 1, "running"),
            serde_json::to_string(&dead).unwrap(),
        )
        .unwrap();
        assert!(matches!(read_markers(&dir, 1), ShardState::Lost { .. }));
        assert!(read_markers(&dir, 1).needs_work());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
