//! What a run reports, and who listens: the NDJSON event log in `_meta/runs/`, the live
//! progress lines on the terminal, and anything else implementing [`Observer`].

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::Path;
use std::sync::Mutex;
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use crate::store::now_rfc3339;

/// One thing that happened during a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
#[non_exhaustive]
pub enum Event {
    /// The run began.
    RunStart {
        /// Run id.
        run_id: String,
        /// Pipeline name.
        pipeline: String,
        /// Dataset directory.
        dataset: String,
        /// Latest snapshot at the start.
        snapshot: u64,
        /// Worker threads.
        jobs: usize,
    },
    /// Crash recovery repaired something.
    Recovered {
        /// What it did.
        action: String,
    },
    /// A stage is fresh and was not run.
    StageSkip {
        /// Stage id.
        stage: String,
        /// Its key.
        key: String,
        /// Snapshot of the committed version.
        snapshot: u64,
    },
    /// A stage starts.
    StageStart {
        /// Stage id.
        stage: String,
        /// Stage kind.
        kind: String,
        /// Its key.
        key: String,
        /// Number of shards.
        shards: u32,
        /// Shards already computed by an earlier, interrupted run (or by `run-shard`).
        cached: u32,
        /// Why it runs.
        reasons: Vec<String>,
    },
    /// A shard finished.
    ShardDone {
        /// Stage id.
        stage: String,
        /// Shard index.
        shard: u32,
        /// Rows written, over all outputs.
        rows: u64,
        /// Wall time.
        ms: u64,
    },
    /// A shard reported progress of its own (a training stage: steps and loss).
    ShardProgress {
        /// Stage id.
        stage: String,
        /// Shard index.
        shard: u32,
        /// Units done.
        done: u64,
        /// Units in all.
        total: u64,
        /// What the shard says (for example the loss).
        message: String,
    },
    /// A shard failed.
    ShardFailed {
        /// Stage id.
        stage: String,
        /// Shard index.
        shard: u32,
        /// The error.
        error: String,
    },
    /// A stage's tables were committed.
    StageCommit {
        /// Stage id.
        stage: String,
        /// New snapshot.
        snapshot: u64,
        /// Rows over all outputs.
        rows: u64,
        /// Wall time of the stage.
        ms: u64,
    },
    /// A stage failed; nothing of it was committed.
    StageFailed {
        /// Stage id.
        stage: String,
        /// Shards that failed.
        failed: u32,
        /// The first error.
        error: String,
    },
    /// The run ended.
    RunEnd {
        /// Whether everything asked for is fresh now.
        ok: bool,
        /// Stages run.
        ran: u32,
        /// Stages skipped as fresh.
        skipped: u32,
        /// Latest snapshot at the end.
        snapshot: u64,
        /// Wall time.
        ms: u64,
    },
}

/// Receives events; called from worker threads.
pub trait Observer: Send + Sync {
    /// One event.
    fn event(&self, event: &Event);
}

/// Sends every event to several observers.
#[derive(Default)]
pub struct Fanout<'a> {
    observers: Vec<&'a dyn Observer>,
}

impl<'a> Fanout<'a> {
    /// An empty fan-out.
    pub fn new() -> Self {
        Fanout::default()
    }

    /// Adds an observer.
    pub fn with(mut self, o: &'a dyn Observer) -> Self {
        self.observers.push(o);
        self
    }
}

impl Observer for Fanout<'_> {
    fn event(&self, event: &Event) {
        for o in &self.observers {
            o.event(event);
        }
    }
}

/// Keeps every event (for tests and summaries).
#[derive(Default)]
pub struct Collect(pub Mutex<Vec<Event>>);

impl Observer for Collect {
    fn event(&self, event: &Event) {
        self.0.lock().expect("not poisoned").push(event.clone());
    }
}

/// The NDJSON event log: one JSON object per line with `t` (time) and `run` (run id).
pub struct EventLog {
    run_id: String,
    out: Mutex<BufWriter<File>>,
}

impl EventLog {
    /// Creates `path`.
    pub fn create(path: &Path, run_id: &str) -> std::io::Result<EventLog> {
        Ok(EventLog {
            run_id: run_id.to_string(),
            out: Mutex::new(BufWriter::new(File::create(path)?)),
        })
    }
}

impl Observer for EventLog {
    fn event(&self, event: &Event) {
        let mut v = serde_json::to_value(event).expect("events serialise");
        if let Some(m) = v.as_object_mut() {
            m.insert("t".into(), now_rfc3339().into());
            m.insert("run".into(), self.run_id.clone().into());
        }
        let mut out = self.out.lock().expect("not poisoned");
        // Each line is flushed: a killed run still leaves its log up to the kill.
        let _ = writeln!(out, "{v}");
        let _ = out.flush();
    }
}

/// By shard, the latest (done, total, unit) it reported.
type ShardUnits = BTreeMap<u32, (u64, u64, String)>;

/// Live progress on stderr: one line per stage with shards done / cached / failed and an
/// ETA on a terminal; one summary line per stage otherwise.
pub struct Progress {
    multi: MultiProgress,
    bars: Mutex<BTreeMap<String, (ProgressBar, u32, u32)>>,
    tenths: Mutex<BTreeMap<String, u64>>,
    /// The latest (done, total, unit) each shard of a stage reported, by stage and shard.
    units: Mutex<BTreeMap<String, ShardUnits>>,
    enabled: bool,
}

impl Progress {
    /// Progress on stderr; `quiet` prints nothing.
    pub fn stderr(quiet: bool) -> Progress {
        let live = !quiet && std::io::stderr().is_terminal();
        // Not a terminal: no bars, but still one line per stage (logs, CI).
        let target = if live {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        Progress {
            multi: MultiProgress::with_draw_target(target),
            bars: Mutex::new(BTreeMap::new()),
            tenths: Mutex::new(BTreeMap::new()),
            units: Mutex::new(BTreeMap::new()),
            enabled: !quiet,
        }
    }

    /// What the shards of `stage` reported so far, summed, when they share one unit:
    /// `"; 1200/1536 accepted in the 3 shards that reported"`; empty otherwise.
    fn reported(&self, stage: &str) -> String {
        let units = self.units.lock().expect("not poisoned");
        let Some(shards) = units.get(stage) else {
            return String::new();
        };
        let Some((_, _, unit)) = shards.values().next() else {
            return String::new();
        };
        if unit.is_empty() || !shards.values().all(|(_, _, u)| u == unit) {
            return String::new();
        }
        let (done, total) = shards
            .values()
            .fold((0, 0), |(d, t), (a, b, _)| (d + a, t + b));
        format!(
            "; {done}/{total} {unit} in the {} shards that reported",
            shards.len()
        )
    }

    fn println(&self, text: String) {
        if !self.enabled {
            return;
        }
        if self.multi.is_hidden() {
            eprintln!("{text}");
        } else {
            let _ = self.multi.println(text);
        }
    }
}

impl Observer for Progress {
    fn event(&self, event: &Event) {
        let mut bars = self.bars.lock().expect("not poisoned");
        match event {
            Event::Recovered { action } => self.println(format!("recovered: {action}")),
            Event::StageSkip {
                stage, snapshot, ..
            } => self.println(format!("{stage:>14}  fresh (snapshot {snapshot})")),
            Event::StageStart {
                stage,
                shards,
                cached,
                reasons,
                ..
            } => {
                let bar = self.multi.add(ProgressBar::new(u64::from(*shards)));
                bar.set_style(
                    ProgressStyle::with_template(
                        "{prefix:>14}  [{bar:28}] {pos}/{len} shards {msg}  {elapsed} (ETA {eta})",
                    )
                    .expect("valid template")
                    .progress_chars("=> "),
                );
                bar.set_prefix(stage.clone());
                bar.set_position(u64::from(*cached));
                bar.set_message(format!("({cached} cached, 0 failed)"));
                bar.enable_steady_tick(Duration::from_millis(250));
                if !reasons.is_empty() {
                    self.println(format!("{stage:>14}  runs: {}", reasons.join("; ")));
                }
                bars.insert(stage.clone(), (bar, *cached, 0));
            }
            Event::ShardProgress {
                stage,
                shard,
                done,
                total,
                message,
            } => {
                // The unit is the message's first word ("accepted, 898 proposals ...").
                let unit: String = message
                    .split(|c: char| !c.is_alphanumeric() && c != '_')
                    .next()
                    .unwrap_or("")
                    .to_string();
                self.units
                    .lock()
                    .expect("not poisoned")
                    .entry(stage.clone())
                    .or_default()
                    .insert(*shard, (*done, *total, unit));
                if let Some((bar, ..)) = bars.get(stage) {
                    if self.multi.is_hidden() {
                        // Logs: a line at every tenth of the way, and every line at the
                        // end (a stage's summary lines: what it fitted, pooled, dropped).
                        let tenth = *done * 10 / (*total).max(1);
                        let mut printed = self.tenths.lock().expect("not poisoned");
                        let last = printed.insert(format!("{stage}/{shard}"), tenth);
                        if last != Some(tenth) || *done == *total {
                            drop(printed);
                            drop(bars);
                            self.println(format!(
                                "{stage:>14}  shard {shard}: {done}/{total} {message}"
                            ));
                        }
                    } else if bar.length() == Some(1) || bar.length() == Some(*total) {
                        // A one-shard stage: the bar follows the shard's own units.
                        bar.set_length(*total);
                        bar.set_position(*done);
                        bar.set_message(message.clone());
                    } else {
                        bar.set_message(format!(
                            "shard {shard}: {done}/{total} {message}{}",
                            self.reported(stage)
                        ));
                    }
                }
            }
            Event::ShardDone { stage, .. } => {
                if let Some((bar, cached, failed)) = bars.get(stage) {
                    bar.inc(1);
                    bar.set_message(format!("({cached} cached, {failed} failed)"));
                    let (pos, len) = (bar.position(), bar.length().unwrap_or(0));
                    if self.multi.is_hidden() && len >= 10 && pos < len {
                        // Logs of long stages: a line at every tenth of the shards, with
                        // the time so far and the time to go at that pace.
                        let tenth = pos * 10 / len;
                        let key = format!("{stage}/shards");
                        let mut printed = self.tenths.lock().expect("not poisoned");
                        if printed.insert(key, tenth) != Some(tenth) {
                            drop(printed);
                            let elapsed = bar.elapsed().as_secs_f64();
                            let ran = pos.saturating_sub(u64::from(*cached)).max(1);
                            let eta = elapsed / ran as f64 * (len - pos) as f64;
                            let line = format!(
                                "{stage:>14}  {pos}/{len} shards ({cached} cached) in {elapsed:.0} s, \
                                 about {eta:.0} s to go{}",
                                self.reported(stage)
                            );
                            drop(bars);
                            self.println(line);
                        }
                    }
                }
            }
            Event::ShardFailed {
                stage,
                shard,
                error,
            } => {
                if let Some((bar, cached, failed)) = bars.get_mut(stage) {
                    *failed += 1;
                    bar.inc(1);
                    bar.set_message(format!("({cached} cached, {failed} failed)"));
                }
                self.println(format!("{stage:>14}  shard {shard} failed: {error}"));
            }
            Event::StageCommit {
                stage,
                snapshot,
                rows,
                ms,
            } => {
                if let Some((bar, ..)) = bars.remove(stage) {
                    bar.finish_and_clear();
                }
                self.println(format!(
                    "{stage:>14}  done: {rows} rows in {:.1} s -> snapshot {snapshot}",
                    *ms as f64 / 1000.0
                ));
            }
            Event::StageFailed {
                stage,
                failed,
                error,
            } => {
                if let Some((bar, ..)) = bars.remove(stage) {
                    bar.abandon();
                }
                self.println(format!("{stage:>14}  FAILED ({failed} shards): {error}"));
            }
            _ => {}
        }
    }
}
