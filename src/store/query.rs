//! SQL over committed tables, through polars.
//!
//! Every logical table of the latest snapshot is registered as a polars `LazyFrame` that
//! scans exactly the snapshot's files (never a glob, so uncommitted files cannot leak in).
//! Partition folders (`grasps/source=synthesis`) add their `key=value` parts as columns.

use std::io::Write;
use std::time::{Duration, Instant};

use polars::prelude::*;
use polars::sql::SQLContext;

use super::{Dataset, Result, StoreError};

/// How `multigrasp query` prints a result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutputFormat {
    /// Aligned columns for a terminal.
    Table,
    /// Comma-separated values with a header line.
    Csv,
    /// A JSON array of row objects.
    Json,
    /// One JSON object per line.
    Ndjson,
    /// A Parquet file.
    Parquet,
}

/// A query's rows and how long it took.
pub struct QueryResult {
    /// The result.
    pub frame: DataFrame,
    /// Time from registering tables to the collected result.
    pub elapsed: Duration,
}

/// Runs `sql` over the latest snapshot of `dataset`.
pub fn query_dataset(dataset: &Dataset, sql: &str) -> Result<QueryResult> {
    let start = Instant::now();
    let snap = dataset.latest()?;
    dataset.check_files_quick(snap.tables.values())?;
    let mut ctx = SQLContext::new();
    for name in snap.table_names() {
        let mut frames = Vec::new();
        for (dir, entry) in snap.parts_of(name) {
            let paths: Vec<PlRefPath> = entry
                .files
                .iter()
                .map(|f| PlRefPath::new(dataset.root().join(&f.path).to_string_lossy().as_ref()))
                .collect();
            if paths.is_empty() {
                continue;
            }
            let args = ScanArgsParquet {
                glob: false,
                ..Default::default()
            };
            let mut lf =
                LazyFrame::scan_parquet_files(paths.into_iter().collect(), args).map_err(|e| {
                    StoreError::Query {
                        message: format!("table {name} ({dir}): {e}"),
                    }
                })?;
            for part in dir.split('/').skip(1) {
                if let Some((k, v)) = part.split_once('=') {
                    lf = lf.with_column(lit(v.to_string()).alias(k));
                }
            }
            frames.push(lf);
        }
        let lf = match frames.len() {
            0 => continue,
            1 => frames.pop().expect("one frame"),
            _ => concat(
                frames,
                UnionArgs {
                    diagonal: true,
                    ..Default::default()
                },
            )
            .map_err(|e| StoreError::Query {
                message: format!("table {name}: {e}"),
            })?,
        };
        ctx.register(name, lf);
    }
    let known = snap.table_names().join(", ");
    let lf = ctx.execute(sql).map_err(|e| StoreError::Query {
        message: explain(e.to_string(), &known),
    })?;
    let frame = lf.collect().map_err(|e| StoreError::Query {
        message: explain(e.to_string(), &known),
    })?;
    Ok(QueryResult {
        frame,
        elapsed: start.elapsed(),
    })
}

fn explain(message: String, known: &str) -> String {
    if message.contains("not found") || message.contains("relation") {
        format!("{message} (tables: {known})")
    } else {
        message
    }
}

/// Prints a result in the chosen format.
pub fn write_result(
    frame: &mut DataFrame,
    format: OutputFormat,
    out: &mut dyn Write,
) -> std::io::Result<()> {
    match format {
        OutputFormat::Table => write_table(frame, out),
        OutputFormat::Csv => write_csv(frame, out),
        OutputFormat::Json => write_json(frame, out, false),
        OutputFormat::Ndjson => write_json(frame, out, true),
        OutputFormat::Parquet => ParquetWriter::new(out)
            .finish(frame)
            .map(|_| ())
            .map_err(std::io::Error::other),
    }
}

/// The value of row `row` of every column.
fn cell(frame: &DataFrame, col: usize, row: usize) -> AnyValue<'_> {
    frame.columns()[col].get(row).unwrap_or(AnyValue::Null)
}

fn text_value(v: &AnyValue<'_>, short: bool) -> String {
    match v {
        AnyValue::Null => String::new(),
        AnyValue::String(s) => s.to_string(),
        AnyValue::StringOwned(s) => s.to_string(),
        AnyValue::Boolean(b) => b.to_string(),
        AnyValue::Float32(x) => x.to_string(),
        AnyValue::Float64(x) => x.to_string(),
        AnyValue::Array(s, _) | AnyValue::List(s) => {
            let n = s.len();
            let shown = if short { n.min(3) } else { n };
            let mut parts: Vec<String> = (0..shown)
                .map(|i| text_value(&s.get(i).unwrap_or(AnyValue::Null), short))
                .collect();
            if shown < n {
                parts.push(format!("… ({n})"));
            }
            format!("[{}]", parts.join(", "))
        }
        other => other.to_string(),
    }
}

fn json_value(v: &AnyValue<'_>) -> serde_json::Value {
    use serde_json::Value as J;
    match v {
        AnyValue::Null => J::Null,
        AnyValue::Boolean(b) => J::Bool(*b),
        AnyValue::String(s) => J::String(s.to_string()),
        AnyValue::StringOwned(s) => J::String(s.to_string()),
        AnyValue::Int8(x) => J::from(*x),
        AnyValue::Int16(x) => J::from(*x),
        AnyValue::Int32(x) => J::from(*x),
        AnyValue::Int64(x) => J::from(*x),
        AnyValue::UInt8(x) => J::from(*x),
        AnyValue::UInt16(x) => J::from(*x),
        AnyValue::UInt32(x) => J::from(*x),
        AnyValue::UInt64(x) => J::from(*x),
        AnyValue::Float32(x) => serde_json::Number::from_f64(f64::from(*x))
            .map(J::Number)
            .unwrap_or(J::Null),
        AnyValue::Float64(x) => serde_json::Number::from_f64(*x)
            .map(J::Number)
            .unwrap_or(J::Null),
        AnyValue::Array(s, _) | AnyValue::List(s) => J::Array(
            (0..s.len())
                .map(|i| json_value(&s.get(i).unwrap_or(AnyValue::Null)))
                .collect(),
        ),
        other => J::String(other.to_string()),
    }
}

fn write_table(frame: &DataFrame, out: &mut dyn Write) -> std::io::Result<()> {
    let names: Vec<String> = frame
        .columns()
        .iter()
        .map(|c| c.name().to_string())
        .collect();
    let rows: Vec<Vec<String>> = (0..frame.height())
        .map(|r| {
            (0..names.len())
                .map(|c| text_value(&cell(frame, c, r), true))
                .collect()
        })
        .collect();
    let numeric: Vec<bool> = frame
        .columns()
        .iter()
        .map(|c| c.dtype().is_primitive_numeric())
        .collect();
    let widths: Vec<usize> = (0..names.len())
        .map(|c| {
            rows.iter()
                .map(|r| r[c].chars().count())
                .chain([names[c].chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String], out: &mut dyn Write| -> std::io::Result<()> {
        let mut s = String::new();
        for (c, text) in cells.iter().enumerate() {
            if c > 0 {
                s.push_str("  ");
            }
            let pad = widths[c] - text.chars().count();
            let last = c + 1 == cells.len();
            if numeric[c] {
                s.extend(std::iter::repeat_n(' ', pad));
                s.push_str(text);
            } else {
                s.push_str(text);
                if !last {
                    s.extend(std::iter::repeat_n(' ', pad));
                }
            }
        }
        writeln!(out, "{}", s.trim_end())
    };
    line(&names, out)?;
    let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
    line(&rule, out)?;
    for r in &rows {
        line(r, out)?;
    }
    writeln!(out, "({} rows)", frame.height())
}

fn csv_field(text: String) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text
    }
}

fn write_csv(frame: &DataFrame, out: &mut dyn Write) -> std::io::Result<()> {
    let names: Vec<String> = frame
        .columns()
        .iter()
        .map(|c| csv_field(c.name().to_string()))
        .collect();
    writeln!(out, "{}", names.join(","))?;
    for r in 0..frame.height() {
        let cells: Vec<String> = (0..names.len())
            .map(|c| csv_field(text_value(&cell(frame, c, r), false)))
            .collect();
        writeln!(out, "{}", cells.join(","))?;
    }
    Ok(())
}

fn write_json(frame: &DataFrame, out: &mut dyn Write, lines: bool) -> std::io::Result<()> {
    let names: Vec<String> = frame
        .columns()
        .iter()
        .map(|c| c.name().to_string())
        .collect();
    if !lines {
        write!(out, "[")?;
    }
    for r in 0..frame.height() {
        // Written by hand to keep the column order (serde_json maps sort their keys).
        let fields: Vec<String> = names
            .iter()
            .enumerate()
            .map(|(c, n)| {
                format!(
                    "{}:{}",
                    serde_json::Value::String(n.clone()),
                    json_value(&cell(frame, c, r))
                )
            })
            .collect();
        let text = format!("{{{}}}", fields.join(","));
        if lines {
            writeln!(out, "{text}")?;
        } else {
            write!(out, "{}{text}", if r > 0 { ",\n " } else { "" })?;
        }
    }
    if !lines {
        writeln!(out, "]")?;
    }
    Ok(())
}
