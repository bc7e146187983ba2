//! `multigrasp status`: fresh / stale / missing per stage, and why; for stages with shards
//! in staging, which are done, running, failed or lost (from the staging markers, with job
//! ids and log paths), and the Slurm submissions still under way.

use std::io::Write;
use std::process::ExitCode;

use crate::pipeline::executor::{self, SubmissionState};
use crate::pipeline::shards::ShardState;
use crate::pipeline::{StageState, shard_states};
use crate::store::{Dataset, Snapshot, StoreError};

use super::PipelineArg;

/// Arguments of `multigrasp status`.
#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    pipeline: PipelineArg,
}

pub(super) fn status(a: StatusArgs) -> anyhow::Result<ExitCode> {
    let p = a.pipeline.load()?;
    let (dataset, snap) = match Dataset::open(&p.spec.dataset) {
        Ok(ds) => {
            let snap = ds.latest()?;
            (Some(ds), snap)
        }
        // No dataset yet: everything is missing.
        Err(StoreError::NoDataset { .. }) => (None, Snapshot::empty()),
        Err(e) => return Err(e.into()),
    };
    let rows = p.status(&snap);
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "pipeline {} -> {} (snapshot {})",
        p.spec.name,
        p.spec.dataset.display(),
        snap.id
    )?;
    let idw = rows.iter().map(|r| r.id.len()).max().unwrap_or(5).max(5);
    let kindw = rows.iter().map(|r| r.kind.len()).max().unwrap_or(4).max(4);
    writeln!(
        out,
        "{:idw$}  {:kindw$}  {:7}  why",
        "stage", "kind", "state"
    )?;
    for r in rows {
        let (state, why) = match &r.state {
            StageState::Fresh => (
                "fresh",
                format!(
                    "key {} (snapshot {})",
                    r.key.as_ref().map_or("", |k| &k.key[..12]),
                    r.committed_in.unwrap_or(0)
                ),
            ),
            StageState::Stale(reasons) => ("stale", reasons.join("; ")),
            StageState::Missing => ("missing", "never ran in this dataset".to_string()),
        };
        writeln!(out, "{:idw$}  {:kindw$}  {state:7}  {why}", r.id, r.kind)?;
        if r.state == StageState::Fresh {
            continue;
        }
        let Some(ds) = &dataset else { continue };
        let Ok(shards) = shard_states(&p, ds, &snap, &r.id) else {
            continue;
        };
        if shards.states.iter().all(|s| *s == ShardState::NotStarted) {
            continue;
        }
        let count = |f: fn(&ShardState) -> bool| shards.states.iter().filter(|s| f(s)).count();
        writeln!(
            out,
            "{:idw$}  shards: {} done, {} running, {} failed, {} lost, {} not started (of {})",
            "",
            shards.done(),
            count(|s| matches!(s, ShardState::Running { .. })),
            count(|s| matches!(s, ShardState::Failed(_))),
            count(|s| matches!(s, ShardState::Lost { .. })),
            count(|s| *s == ShardState::NotStarted),
            shards.states.len()
        )?;
        for (i, s) in shards.states.iter().enumerate() {
            if matches!(
                s,
                ShardState::Running { .. } | ShardState::Failed(_) | ShardState::Lost { .. }
            ) {
                writeln!(out, "{:idw$}    shard {i}: {}", "", s.describe())?;
            }
        }
    }
    if let Some(ds) = &dataset {
        // The latest submission, while it runs or when it failed.
        let latest = executor::submissions(ds.root())?
            .pop()
            .filter(|(_, s)| matches!(s.state, SubmissionState::Running | SubmissionState::Failed));
        if let Some((path, sub)) = latest {
            writeln!(
                out,
                "submission {} (slurm, {}): {}",
                sub.id,
                path.display(),
                match sub.state {
                    SubmissionState::Running => "running".to_string(),
                    _ => format!("failed: {}", sub.error.as_deref().unwrap_or("?")),
                }
            )?;
            for st in &sub.stages {
                let submitted = super::run::list(&st.submitted);
                writeln!(
                    out,
                    "  {}: submitted shards {} of {} (array job {}), commit job {}{}",
                    st.stage,
                    if submitted.is_empty() {
                        "none"
                    } else {
                        &submitted
                    },
                    st.shards,
                    st.array_job.as_deref().unwrap_or("-"),
                    st.commit_job.as_deref().unwrap_or("-"),
                    st.committed_in
                        .map_or(String::new(), |c| format!(", committed in snapshot {c}"))
                )?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
