//! `multigrasp report`: the paper's Table I columns per source and split, from every
//! metrics table of a dataset: Q1, PN, diversity, time per grasp (and success rate once
//! rollouts exist), the rollouts by controller and the paired comparisons, as text, and
//! with `--html` as a folder with plots and pictures.
//!
//! - `tables`: the report's data (Table I, the rollouts), read once from the snapshot;
//! - `html`: the HTML report drawn from that data and the dataset's tables.

mod html;
mod paper;
mod tables;

pub(super) use tables::synthesis_metrics_table;

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::store::Dataset;
use tables::{
    CONTROLLER_COLUMNS, CONTROLLER_NOTE, PAIRED_COLUMNS, PAIRED_NOTE, TABLE_ONE_COLUMNS,
    TABLE_ONE_NOTE, UNJUDGED_NOTE, read_rollouts, table_one,
};

/// Arguments of `multigrasp report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Dataset directory.
    dataset: PathBuf,
    /// Include rejected grasps (default: accepted only, as in Table I).
    #[arg(long)]
    all: bool,
    /// Also write the report as a self-contained HTML folder (index.html, plots, contact
    /// sheets) into this directory.
    #[arg(long, value_name = "DIR")]
    html: Option<PathBuf>,
    /// The paper's Tables I(a) and II(a-c) instead, over dual-object grasps: each cell ours
    /// beside the paper's figure, "-" where the dataset has not run that setting (with
    /// --html: in the HTML report too).
    #[arg(long, conflicts_with = "all")]
    paper: bool,
}

pub(super) fn report(a: ReportArgs) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let snap = ds.latest()?;
    let rollouts = read_rollouts(&ds, &snap)?;
    let table = table_one(&ds, &snap, a.all, 1, &rollouts.scripted)?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "dataset {} (snapshot {}){}",
        a.dataset.display(),
        snap.id,
        if a.all { "" } else { ", accepted grasps" }
    )?;
    if a.paper {
        // The paper's tables are of dual-object grasps.
        let pairs = table_one(&ds, &snap, false, 2, &rollouts.scripted)?;
        let paper = paper::paper_tables(&snap, &pairs, &rollouts);
        for t in &paper {
            write_paper_table(&mut out, t)?;
        }
        if let Some(dir) = &a.html {
            let index = html::write_report(&ds, &snap, &a.dataset, &table, &rollouts, &paper, dir)?;
            writeln!(out, "wrote {}", index.display())?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    let line = |c: &[String]| {
        format!(
            "{:<12} {:<17} {:>8} {:>8} {:>8} {:>8} {:>8} {:>10} {:>10} {:>8}",
            c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9]
        )
    };
    let header: Vec<String> = TABLE_ONE_COLUMNS.iter().map(|c| c.to_string()).collect();
    writeln!(out, "{}", line(&header))?;
    for row in &table.rows {
        writeln!(out, "{}", line(row))?;
    }
    if table.unjudged {
        writeln!(out, "{UNJUDGED_NOTE}")?;
    }
    writeln!(out, "{TABLE_ONE_NOTE}")?;
    let controllers = &rollouts.controllers;
    if !controllers.is_empty() {
        writeln!(out, "\nrollouts by controller")?;
        let line = |c: &[String]| {
            format!(
                "{:<16} {:<17} {:<10} {:<22} {:>7} {:>9} {:>8}",
                c[0], c[1], c[2], c[3], c[4], c[5], c[6]
            )
        };
        let header: Vec<String> = CONTROLLER_COLUMNS.iter().map(|c| c.to_string()).collect();
        writeln!(out, "{}", line(&header))?;
        for row in controllers {
            writeln!(out, "{}", line(row))?;
        }
        writeln!(out, "{CONTROLLER_NOTE}")?;
    }
    if !rollouts.paired.is_empty() {
        writeln!(out, "\npaired comparisons (the same perturbed starts)")?;
        let line = |c: &[String]| {
            format!(
                "{:<16} {:<17} {:<22} {:<22} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6}",
                c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9]
            )
        };
        let header: Vec<String> = PAIRED_COLUMNS.iter().map(|c| c.to_string()).collect();
        writeln!(out, "{}", line(&header))?;
        for row in &rollouts.paired {
            writeln!(out, "{}", line(row))?;
        }
        writeln!(out, "{PAIRED_NOTE}")?;
    }
    if let Some(dir) = &a.html {
        let index = html::write_report(&ds, &snap, &a.dataset, &table, &rollouts, &[], dir)?;
        writeln!(out, "wrote {}", index.display())?;
    }
    Ok(ExitCode::SUCCESS)
}

/// One of the paper's tables as text, each column as wide as its widest cell.
fn write_paper_table(out: &mut impl Write, t: &paper::PaperTable) -> std::io::Result<()> {
    let mut widths: Vec<usize> = t.columns.iter().map(|c| c.chars().count()).collect();
    for row in &t.rows {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.chars().count());
        }
    }
    let line = |cells: &[String]| {
        cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect::<Vec<_>>()
            .join("  ")
            .trim_end()
            .to_string()
    };
    writeln!(out, "\n{}", t.title)?;
    writeln!(out, "{}", line(&t.columns))?;
    for row in &t.rows {
        writeln!(out, "{}", line(row))?;
    }
    writeln!(out, "{}", t.note)
}
