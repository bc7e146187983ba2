//! `multigrasp lineage`: the stage, parameters and inputs behind a table, recursively.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::store::{Dataset, Snapshot, StoreError};

/// Arguments of `multigrasp lineage`.
#[derive(Debug, clap::Args)]
pub struct LineageArgs {
    /// Dataset directory.
    dataset: PathBuf,
    /// Table name (or a partition folder such as grasps/source=synthesis).
    table: String,
    /// Print the lineage as JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn lineage(a: LineageArgs) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let snap = ds.latest()?;
    let dirs: Vec<String> = if snap.tables.contains_key(&a.table) {
        vec![a.table.clone()]
    } else {
        snap.parts_of(&a.table)
            .map(|(d, _)| d.to_string())
            .collect()
    };
    if dirs.is_empty() {
        return Err(StoreError::UnknownTable {
            dataset: a.dataset.clone(),
            table: a.table.clone(),
            known: snap.table_names().join(", "),
        }
        .into());
    }
    let mut out = std::io::stdout().lock();
    if a.json {
        let mut chain = Vec::new();
        let mut seen = BTreeSet::new();
        for d in &dirs {
            collect_json(&snap, d, &mut seen, &mut chain);
        }
        writeln!(out, "{}", serde_json::to_string_pretty(&chain)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(
        out,
        "dataset {} (snapshot {})",
        a.dataset.display(),
        snap.id
    )?;
    let mut seen = BTreeSet::new();
    for d in &dirs {
        print_table(&mut out, &snap, d, 0, &mut seen)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(
    out: &mut dyn Write,
    snap: &Snapshot,
    dir: &str,
    depth: usize,
    seen: &mut BTreeSet<String>,
) -> std::io::Result<()> {
    let pad = "  ".repeat(depth);
    let Some(t) = snap.tables.get(dir) else {
        return writeln!(out, "{pad}{dir}: no longer in the dataset");
    };
    writeln!(
        out,
        "{pad}{dir}  ({} rows, {} files, schema {} v{}, committed in snapshot {})",
        t.rows,
        t.files.len(),
        t.schema,
        t.schema_version,
        t.committed_in
    )?;
    if !seen.insert(dir.to_string()) {
        return writeln!(out, "{pad}  (see above)");
    }
    let Some(s) = snap.stages.get(&t.stage) else {
        return writeln!(out, "{pad}  stage {}: no record", t.stage);
    };
    writeln!(
        out,
        "{pad}  stage   {} (kind {} v{})",
        t.stage, s.kind, s.code_version
    )?;
    writeln!(out, "{pad}  key     {}", s.key)?;
    writeln!(out, "{pad}  shards  {}   seed {}", s.shards, s.seed)?;
    writeln!(out, "{pad}  params  {}", s.params)?;
    if let Some(run) = &s.run_id {
        writeln!(out, "{pad}  run     {run}")?;
    }
    if s.inputs.is_empty() {
        writeln!(out, "{pad}  inputs  none")?;
    }
    for (slot, inp) in &s.inputs {
        let current = snap
            .tables
            .get(&inp.table)
            .is_some_and(|t| t.version == inp.version);
        writeln!(
            out,
            "{pad}  input   {slot} <- {} (snapshot {}{})",
            inp.table,
            inp.snapshot,
            if current { "" } else { ", since replaced" }
        )?;
        if current {
            print_table(out, snap, &inp.table, depth + 2, seen)?;
        }
    }
    Ok(())
}

fn collect_json(
    snap: &Snapshot,
    dir: &str,
    seen: &mut BTreeSet<String>,
    chain: &mut Vec<serde_json::Value>,
) {
    if !seen.insert(dir.to_string()) {
        return;
    }
    let Some(t) = snap.tables.get(dir) else {
        return;
    };
    let stage = snap.stages.get(&t.stage);
    chain.push(serde_json::json!({
        "table": dir,
        "rows": t.rows,
        "schema": t.schema,
        "schema_version": t.schema_version,
        "committed_in": t.committed_in,
        "stage": t.stage,
        "record": stage,
    }));
    if let Some(s) = stage {
        for inp in s.inputs.values() {
            collect_json(snap, &inp.table, seen, chain);
        }
    }
}
