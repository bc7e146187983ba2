//! `multigrasp show`: tables, row counts and snapshots of a dataset.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::store::Dataset;

use super::human_bytes;

/// Arguments of `multigrasp show`.
#[derive(Debug, clap::Args)]
pub struct ShowArgs {
    /// Dataset directory.
    dataset: PathBuf,
    /// How many of the latest snapshots to list.
    #[arg(long, default_value_t = 20)]
    snapshots: usize,
}

pub(super) fn show(a: ShowArgs) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let snap = ds.latest()?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "dataset {} at snapshot {}",
        a.dataset.display(),
        snap.id
    )?;
    writeln!(out)?;
    let w = snap
        .tables
        .keys()
        .map(String::len)
        .max()
        .unwrap_or(5)
        .max(5);
    writeln!(
        out,
        "{:w$}  {:>12}  {:>6}  {:>10}  {:>8}  stage",
        "table", "rows", "files", "size", "snapshot"
    )?;
    for (dir, t) in &snap.tables {
        let bytes: u64 = t.files.iter().map(|f| f.bytes).sum();
        writeln!(
            out,
            "{dir:w$}  {:>12}  {:>6}  {:>10}  {:>8}  {} ({})",
            t.rows,
            t.files.len(),
            human_bytes(bytes),
            t.committed_in,
            t.stage,
            snap.stages.get(&t.stage).map_or("?", |s| s.kind.as_str())
        )?;
    }
    if snap.tables.is_empty() {
        writeln!(out, "(no tables)")?;
    }
    writeln!(out)?;
    let ids = ds.snapshot_ids()?;
    writeln!(out, "snapshots ({} in all, latest first):", ids.len())?;
    for id in ids.iter().rev().take(a.snapshots) {
        let s = ds.snapshot(*id)?;
        writeln!(out, "  {:>6}  {}  {}", s.id, s.created, s.message)?;
    }
    Ok(ExitCode::SUCCESS)
}
