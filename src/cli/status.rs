//! `multigrasp status`: fresh / stale / missing per stage, and why.

use std::io::Write;
use std::process::ExitCode;

use crate::pipeline::StageState;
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
    let snap = match Dataset::open(&p.spec.dataset) {
        Ok(ds) => ds.latest()?,
        // No dataset yet: everything is missing.
        Err(StoreError::NoDataset { .. }) => Snapshot::empty(),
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
    }
    Ok(ExitCode::SUCCESS)
}
