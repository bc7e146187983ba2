//! `multigrasp stages`: the stage kinds and table schemas this program knows.

use std::io::Write;
use std::process::ExitCode;

use crate::store::SchemaSet;

/// Arguments of `multigrasp stages`.
#[derive(Debug, clap::Args)]
pub struct StagesArgs {
    /// Also list every schema's columns.
    #[arg(long)]
    schemas: bool,
}

pub(super) fn stages(a: StagesArgs) -> anyhow::Result<ExitCode> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "stage kinds:")?;
    for (kind, st) in crate::stages::builtin().iter() {
        let inputs: Vec<&str> = st.inputs().iter().map(|s| s.name).collect();
        writeln!(
            out,
            "  {kind} v{}  inputs [{}]  {}",
            st.code_version(),
            inputs.join(", "),
            st.about()
        )?;
    }
    let set = SchemaSet::builtin();
    writeln!(out, "schemas:")?;
    for name in set.names() {
        let s = set.get(name).expect("listed");
        writeln!(out, "  {name} v{}  {}", s.version, s.description)?;
        if a.schemas {
            for c in &s.columns {
                let unit = if c.unit.is_empty() {
                    String::new()
                } else {
                    format!(" [{}]", c.unit)
                };
                writeln!(
                    out,
                    "      {:16} {:12}{unit}  {}",
                    c.name,
                    c.ty.to_string(),
                    c.meaning
                )?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
