//! `multigrasp query`: SQL over the committed tables (polars).

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use crate::store::{Dataset, OutputFormat, query_dataset, write_result};

/// Output formats of `multigrasp query`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Format {
    /// Aligned columns.
    Table,
    /// Comma-separated values.
    Csv,
    /// A JSON array of objects.
    Json,
    /// One JSON object per line.
    Ndjson,
    /// A Parquet file (to --output or a non-terminal stdout).
    Parquet,
}

/// Arguments of `multigrasp query`.
#[derive(Debug, clap::Args)]
pub struct QueryArgs {
    /// Dataset directory.
    dataset: PathBuf,
    /// SQL; every committed table is a relation named like the table.
    sql: String,
    /// Output format.
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
    /// Write to this file instead of stdout.
    #[arg(short, long, value_name = "FILE")]
    output: Option<PathBuf>,
    /// Print the query time on stderr.
    #[arg(long)]
    time: bool,
}

pub(super) fn query(a: QueryArgs) -> anyhow::Result<ExitCode> {
    let format = match a.format {
        Format::Table => OutputFormat::Table,
        Format::Csv => OutputFormat::Csv,
        Format::Json => OutputFormat::Json,
        Format::Ndjson => OutputFormat::Ndjson,
        Format::Parquet => OutputFormat::Parquet,
    };
    if format == OutputFormat::Parquet && a.output.is_none() && std::io::stdout().is_terminal() {
        anyhow::bail!("--format parquet writes binary: give --output FILE or redirect stdout");
    }
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let mut result = query_dataset(&ds, &a.sql)?;
    if a.time {
        eprintln!("query: {:.3} s", result.elapsed.as_secs_f64());
    }
    match &a.output {
        Some(path) => {
            let mut f = std::io::BufWriter::new(
                std::fs::File::create(path)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?,
            );
            write_result(&mut result.frame, format, &mut f)?;
            f.flush()?;
        }
        None => {
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            write_result(&mut result.frame, format, &mut out)?;
            out.flush()?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
