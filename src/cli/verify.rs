//! `multigrasp verify`: rehash every committed file against the latest snapshot.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::store::Dataset;

use super::human_bytes;

/// Arguments of `multigrasp verify`.
#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    /// Dataset directory.
    dataset: PathBuf,
}

pub(super) fn verify(a: VerifyArgs) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let report = ds.verify()?;
    let mut out = std::io::stdout().lock();
    for p in &report.problems {
        writeln!(out, "{p}")?;
    }
    if report.problems.is_empty() {
        writeln!(
            out,
            "ok: {} files ({}) in {} tables match snapshot {}",
            report.files,
            human_bytes(report.bytes),
            report.tables,
            report.snapshot
        )?;
        Ok(ExitCode::SUCCESS)
    } else {
        anyhow::bail!(
            "dataset {}: {} problem(s) against snapshot {} (listed above)",
            a.dataset.display(),
            report.problems.len(),
            report.snapshot
        )
    }
}
