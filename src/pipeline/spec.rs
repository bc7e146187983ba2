//! Pipeline files: TOML text -> [`PipelineSpec`], checked for structure only (sections,
//! stage ids, input references, sharding, cycles). Kinds and parameters are checked when
//! the spec is resolved against a registry (`plan`).
//!
//! ```toml
//! [pipeline]
//! name = "quick"
//! dataset = "datasets/quick"   # relative to the current directory
//! seed = 0
//!
//! [[stage]]
//! id = "placements"
//! kind = "placements"
//! inputs = { objects = "objects" }          # slot = "stage" or "stage.output"; a bare
//!                                           # stage with several outputs means the one
//!                                           # named like the slot
//! params = { combos = "pairs", per_combo = 4 }
//! shards = { over = "placements", size = 8 }  # or { count = 4 }
//! outputs = { placements = "placements" }   # optional: output -> table name
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::path::{Path, PathBuf};

use crate::text::line_of;
use serde::Deserialize;
use toml::Spanned;

/// A problem in a pipeline file, located by line and field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{}: {}{message}", file.display(), line.map(|l| format!(":{l}")).unwrap_or_default(), if field.is_empty() { String::new() } else { format!("{field}: ") })]
pub struct SpecError {
    /// The pipeline file.
    pub file: PathBuf,
    /// Line, from 1, when known.
    pub line: Option<usize>,
    /// The field at fault (`stage "synth".params.steps`), may be empty.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// How a stage is split into shards.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sharding {
    /// A fixed number of shards.
    Count(u32),
    /// One shard per `size` rows of an input slot.
    Over {
        /// The input slot.
        slot: String,
        /// Rows per shard.
        size: u64,
    },
}

/// Where an input slot's table comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputSpec {
    /// The producing stage id.
    pub stage: String,
    /// Its output name, when given as `stage.output`.
    pub output: Option<String>,
    /// Line of the reference.
    pub line: usize,
}

/// One `[[stage]]` of a pipeline file.
#[derive(Debug, Clone)]
pub struct StageSpec {
    /// Stage id, unique in the pipeline.
    pub id: String,
    /// Stage kind.
    pub kind: String,
    /// Input slots.
    pub inputs: BTreeMap<String, InputSpec>,
    /// Sharding.
    pub shards: Sharding,
    /// Output renames: output name -> table name.
    pub outputs: BTreeMap<String, String>,
    /// Line of the `[[stage]]` header (its `id`).
    pub line: usize,
    /// Line of `kind`.
    pub kind_line: usize,
    /// Index among the file's stages.
    pub index: usize,
}

/// A parsed pipeline file.
#[derive(Debug, Clone)]
pub struct PipelineSpec {
    /// The file it came from.
    pub file: PathBuf,
    /// Its text (kept for parameter positions).
    pub text: String,
    /// Pipeline name.
    pub name: String,
    /// Description.
    pub description: String,
    /// Dataset directory.
    pub dataset: PathBuf,
    /// Pipeline seed.
    pub seed: u64,
    /// Stages, in file order.
    pub stages: Vec<StageSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDoc {
    pipeline: Spanned<RawHeader>,
    #[serde(default)]
    stage: Vec<Spanned<RawStage>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHeader {
    name: Spanned<String>,
    dataset: Spanned<String>,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    description: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStage {
    id: Spanned<String>,
    kind: Spanned<String>,
    #[serde(default)]
    inputs: BTreeMap<String, Spanned<String>>,
    #[serde(default)]
    params: Option<serde::de::IgnoredAny>,
    #[serde(default)]
    shards: Option<Spanned<RawShards>>,
    #[serde(default)]
    outputs: BTreeMap<String, Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawShards {
    count: Option<u32>,
    over: Option<String>,
    size: Option<u64>,
}

impl PipelineSpec {
    /// Reads and parses a pipeline file.
    pub fn load(file: &Path) -> Result<PipelineSpec, SpecError> {
        let bytes = std::fs::read(file).map_err(|e| SpecError {
            file: file.to_path_buf(),
            line: None,
            field: String::new(),
            message: format!("cannot read pipeline file: {e}"),
        })?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let at = e.utf8_error().valid_up_to();
            let bytes = e.as_bytes();
            SpecError {
                file: file.to_path_buf(),
                line: Some(bytes[..at].iter().filter(|&&c| c == b'\n').count() + 1),
                field: String::new(),
                message: format!("not UTF-8 text (byte 0x{:02x})", bytes[at]),
            }
        })?;
        PipelineSpec::parse(file, &text)
    }

    /// Parses pipeline text; `file` names it in errors.
    pub fn parse(file: &Path, text: &str) -> Result<PipelineSpec, SpecError> {
        let err = |span: Option<Range<usize>>, field: &str, message: String| SpecError {
            file: file.to_path_buf(),
            line: span.map(|s| line_of(text, s.start)),
            field: field.to_string(),
            message,
        };
        let raw: RawDoc = toml::from_str(text).map_err(|e| {
            let message = e.message().to_string();
            let what = if e.span().is_some_and(|s| s.start == 0 && s.end == 0)
                || message.contains("missing field `pipeline`")
            {
                "pipeline file needs a [pipeline] table with name and dataset: ".to_string()
            } else {
                String::new()
            };
            err(e.span(), "", format!("{what}{message}"))
        })?;
        let header = raw.pipeline.get_ref();
        if header.name.get_ref().trim().is_empty() {
            return Err(err(
                Some(header.name.span()),
                "pipeline.name",
                "must not be empty".into(),
            ));
        }
        if header.dataset.get_ref().trim().is_empty() {
            return Err(err(
                Some(header.dataset.span()),
                "pipeline.dataset",
                "must not be empty".into(),
            ));
        }
        if raw.stage.is_empty() {
            return Err(err(None, "stage", "the pipeline has no [[stage]]".into()));
        }

        let mut stages: Vec<StageSpec> = Vec::new();
        let mut seen: BTreeMap<String, usize> = BTreeMap::new();
        for (index, st) in raw.stage.iter().enumerate() {
            let st = st.get_ref();
            let id = st.id.get_ref().clone();
            let line = line_of(text, st.id.span().start);
            let field = format!("stage \"{id}\"");
            if id.is_empty()
                || !id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(err(
                    Some(st.id.span()),
                    &format!("stage[{index}].id"),
                    format!("{id:?}: stage ids use letters, digits, '_' and '-'"),
                ));
            }
            if let Some(first) = seen.get(&id) {
                return Err(err(
                    Some(st.id.span()),
                    &format!("{field}.id"),
                    format!("duplicate stage id (first defined on line {first})"),
                ));
            }
            seen.insert(id.clone(), line);

            let mut inputs = BTreeMap::new();
            for (slot, target) in &st.inputs {
                let (stage, output) = match target.get_ref().split_once('.') {
                    Some((s, o)) => (s.to_string(), Some(o.to_string())),
                    None => (target.get_ref().clone(), None),
                };
                inputs.insert(
                    slot.clone(),
                    InputSpec {
                        stage,
                        output,
                        line: line_of(text, target.span().start),
                    },
                );
            }

            let shards = match &st.shards {
                None => Sharding::Count(1),
                Some(s) => {
                    let span = s.span();
                    let s = s.get_ref();
                    match (s.count, &s.over, s.size) {
                        (Some(0), None, None) => {
                            return Err(err(
                                Some(span),
                                &format!("{field}.shards.count"),
                                "must be at least 1".into(),
                            ));
                        }
                        (Some(n), None, None) => Sharding::Count(n),
                        (None, Some(slot), size) => {
                            let size = size.unwrap_or(1);
                            if size == 0 {
                                return Err(err(
                                    Some(span),
                                    &format!("{field}.shards.size"),
                                    "must be at least 1".into(),
                                ));
                            }
                            if !st.inputs.contains_key(slot) {
                                return Err(err(
                                    Some(span),
                                    &format!("{field}.shards.over"),
                                    format!("{slot:?} is not one of this stage's inputs"),
                                ));
                            }
                            Sharding::Over {
                                slot: slot.clone(),
                                size,
                            }
                        }
                        _ => {
                            return Err(err(
                                Some(span),
                                &format!("{field}.shards"),
                                "give either count = N or over = \"input\" with size = N".into(),
                            ));
                        }
                    }
                }
            };
            let _ = &st.params;
            stages.push(StageSpec {
                id,
                kind: st.kind.get_ref().clone(),
                inputs,
                shards,
                outputs: st
                    .outputs
                    .iter()
                    .map(|(k, v)| (k.clone(), v.get_ref().clone()))
                    .collect(),
                line,
                kind_line: line_of(text, st.kind.span().start),
                index,
            });
        }

        // Every input names a stage of this pipeline.
        for s in &stages {
            for (slot, input) in &s.inputs {
                if !seen.contains_key(&input.stage) {
                    return Err(SpecError {
                        file: file.to_path_buf(),
                        line: Some(input.line),
                        field: format!("stage \"{}\".inputs.{slot}", s.id),
                        message: format!(
                            "missing input: no stage {:?} in this pipeline (stages: {})",
                            input.stage,
                            stages
                                .iter()
                                .map(|s| s.id.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    });
                }
                if input.stage == s.id {
                    return Err(SpecError {
                        file: file.to_path_buf(),
                        line: Some(input.line),
                        field: format!("stage \"{}\".inputs.{slot}", s.id),
                        message: "cycle: the stage reads its own output".into(),
                    });
                }
            }
        }
        let spec = PipelineSpec {
            file: file.to_path_buf(),
            text: text.to_string(),
            name: header.name.get_ref().clone(),
            description: header.description.clone(),
            dataset: PathBuf::from(header.dataset.get_ref()),
            seed: header.seed,
            stages,
        };
        spec.topological_order()?;
        Ok(spec)
    }

    /// Stage indices so that every stage comes after its inputs; a cycle is an error
    /// that names it.
    pub fn topological_order(&self) -> Result<Vec<usize>, SpecError> {
        let index: BTreeMap<&str, usize> = self
            .stages
            .iter()
            .enumerate()
            .map(|(i, s)| (s.id.as_str(), i))
            .collect();
        // 0 = unvisited, 1 = on the stack, 2 = done.
        let mut mark = vec![0u8; self.stages.len()];
        let mut order = Vec::with_capacity(self.stages.len());
        fn visit(
            spec: &PipelineSpec,
            index: &BTreeMap<&str, usize>,
            i: usize,
            mark: &mut [u8],
            path: &mut Vec<usize>,
            order: &mut Vec<usize>,
        ) -> Result<(), SpecError> {
            match mark[i] {
                2 => return Ok(()),
                1 => {
                    let start = path.iter().position(|&p| p == i).unwrap_or(0);
                    let mut names: Vec<&str> = path[start..]
                        .iter()
                        .map(|&p| spec.stages[p].id.as_str())
                        .collect();
                    names.push(spec.stages[i].id.as_str());
                    return Err(SpecError {
                        file: spec.file.clone(),
                        line: Some(spec.stages[i].line),
                        field: format!("stage \"{}\".inputs", spec.stages[i].id),
                        message: format!("cycle: {}", names.join(" -> ")),
                    });
                }
                _ => {}
            }
            mark[i] = 1;
            path.push(i);
            // Visit inputs in a fixed order so that the plan is deterministic.
            let deps: BTreeSet<usize> = spec.stages[i]
                .inputs
                .values()
                .filter_map(|inp| index.get(inp.stage.as_str()).copied())
                .collect();
            for d in deps {
                visit(spec, index, d, mark, path, order)?;
            }
            path.pop();
            mark[i] = 2;
            order.push(i);
            Ok(())
        }
        let mut path = Vec::new();
        for i in 0..self.stages.len() {
            visit(self, &index, i, &mut mark, &mut path, &mut order)?;
        }
        Ok(order)
    }

    /// The stage with id `id`.
    pub fn stage(&self, id: &str) -> Option<&StageSpec> {
        self.stages.iter().find(|s| s.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PipelineSpec, SpecError> {
        PipelineSpec::parse(Path::new("p.toml"), text)
    }

    const HEAD: &str = "[pipeline]\nname = \"t\"\ndataset = \"d\"\n";

    #[test]
    fn orders_stages_after_their_inputs() {
        let text = format!(
            "{HEAD}[[stage]]\nid = \"b\"\nkind = \"k\"\ninputs = {{ x = \"a\" }}\n\
             [[stage]]\nid = \"a\"\nkind = \"k\"\n"
        );
        let spec = parse(&text).unwrap();
        let order: Vec<&str> = spec
            .topological_order()
            .unwrap()
            .into_iter()
            .map(|i| spec.stages[i].id.as_str())
            .collect();
        assert_eq!(order, ["a", "b"]);
    }

    #[test]
    fn names_a_cycle() {
        let text = format!(
            "{HEAD}[[stage]]\nid = \"a\"\nkind = \"k\"\ninputs = {{ x = \"b\" }}\n\
             [[stage]]\nid = \"b\"\nkind = \"k\"\ninputs = {{ x = \"a\" }}\n"
        );
        let e = parse(&text).unwrap_err();
        assert!(e.message.contains("cycle: a -> b -> a"), "{e}");
        assert_eq!(e.line, Some(5));
    }
}
