//! From a parsed spec to a plan: kinds and parameters resolved against a registry, input
//! and output tables connected, and per stage its key and whether it is fresh, stale (and
//! why) or missing with respect to a snapshot.
//!
//! Stage key = BLAKE3 of the canonical JSON of (kind, CODE_VERSION, canonical params,
//! pipeline seed, input table versions, shard count, output folders), so a change anywhere
//! upstream reaches every
//! dependant's key. A table's version is BLAKE3 of its stage key and its files' hashes: a
//! forced rerun that writes other bytes makes its dependants stale, one that writes the
//! same bytes does not. The key of shard i of n is BLAKE3(stage key, i).

use std::collections::BTreeMap;
use std::sync::Arc;

use toml::de::DeTable;

use super::spec::{InputSpec, PipelineSpec, Sharding, SpecError, StageSpec};
use super::stage::{DynStage, OutputDecl, Prepared, Registry};
use crate::store::{InputRef, SchemaSet, Snapshot, StageRecord, TableSchema, hash_file, hash_hex};
use crate::text::line_of;

/// An input slot connected to a table of an upstream stage.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolvedInput {
    /// The upstream stage id.
    pub stage: String,
    /// The table folder it writes.
    pub dir: String,
}

/// An output with its table.
#[derive(Debug, Clone)]
pub struct ResolvedOutput {
    /// What the stage declared.
    pub decl: OutputDecl,
    /// Logical table name (after renames).
    pub table: String,
    /// Table folder.
    pub dir: String,
    /// Schema.
    pub schema: Arc<TableSchema>,
}

/// A stage ready to be keyed and run.
#[derive(Clone)]
pub struct PlannedStage {
    /// Stage id.
    pub id: String,
    /// Stage kind.
    pub kind: String,
    /// The kind's implementation.
    pub stage: Arc<dyn DynStage>,
    /// Checked parameters.
    pub params: Prepared,
    /// Inputs by slot.
    pub inputs: BTreeMap<String, ResolvedInput>,
    /// Outputs.
    pub outputs: Vec<ResolvedOutput>,
    /// Sharding.
    pub sharding: Sharding,
    /// Line of the stage in the pipeline file.
    pub line: usize,
}

/// A pipeline resolved against a registry, stages in dependency order.
#[derive(Clone)]
pub struct Pipeline {
    /// The parsed file.
    pub spec: PipelineSpec,
    /// Stages, each after its inputs.
    pub stages: Vec<PlannedStage>,
}

/// Why a stage has no key yet.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// An input table is not committed (its stage has not run).
    #[error("input {slot} (table {table} of stage {stage}) is not committed")]
    InputNotCommitted {
        /// The input slot.
        slot: String,
        /// The table folder.
        table: String,
        /// The stage that writes it.
        stage: String,
    },
    /// A file outside the dataset that the stage reads (a URDF, a mesh) cannot be read.
    #[error("cannot read {}: {message}", file.display())]
    ExternalFile {
        /// The file.
        file: std::path::PathBuf,
        /// The system's message.
        message: String,
    },
}

/// A stage's key and what it was computed from.
#[derive(Debug, Clone, PartialEq)]
pub struct StageKey {
    /// The key.
    pub key: String,
    /// Number of shards.
    pub shards: u32,
    /// Inputs as committed.
    pub inputs: BTreeMap<String, InputRef>,
    /// BLAKE3 of each external file the stage reads.
    pub files: BTreeMap<String, String>,
}

/// Freshness of a stage with respect to a snapshot.
#[derive(Debug, Clone, PartialEq)]
pub enum StageState {
    /// Its committed tables match its current key.
    Fresh,
    /// It ran before, but something changed: the reasons.
    Stale(Vec<String>),
    /// It never ran in this dataset.
    Missing,
}

/// One line of `multigrasp status`.
#[derive(Debug, Clone)]
pub struct StageStatus {
    /// Stage id.
    pub id: String,
    /// Stage kind.
    pub kind: String,
    /// Freshness.
    pub state: StageState,
    /// The key, when its inputs are committed and fresh.
    pub key: Option<StageKey>,
    /// Snapshot of the committed version, if any.
    pub committed_in: Option<u64>,
}

impl Pipeline {
    /// Resolves kinds, parameters, inputs and outputs; errors name the file, line and field.
    pub fn resolve(
        spec: PipelineSpec,
        registry: &Registry,
        schemas: &SchemaSet,
    ) -> Result<Pipeline, SpecError> {
        let mut stages = {
            let doc = DeTable::parse(&spec.text).map_err(|e| SpecError {
                file: spec.file.clone(),
                line: e.span().map(|s| line_of(&spec.text, s.start)),
                field: String::new(),
                message: e.message().to_string(),
            })?;
            let r = Resolver {
                spec: &spec,
                doc,
                registry,
                schemas,
            };
            let stages = spec
                .stages
                .iter()
                .map(|s| r.plan_stage(s))
                .collect::<Result<Vec<_>, _>>()?;
            r.check_distinct_outputs(&stages)?;
            stages
        };
        Resolver::connect_inputs(&spec, &mut stages)?;
        let order = spec.topological_order()?;
        let mut by_index: Vec<Option<PlannedStage>> = stages.into_iter().map(Some).collect();
        let stages = order
            .into_iter()
            .map(|i| by_index[i].take().expect("each index once"))
            .collect();
        Ok(Pipeline { spec, stages })
    }

    /// The planned stage with id `id`.
    pub fn stage(&self, id: &str) -> Option<&PlannedStage> {
        self.stages.iter().find(|s| s.id == id)
    }

    /// Ids of `id` and every stage it depends on, transitively.
    pub fn ancestors_of(&self, id: &str) -> Vec<String> {
        let mut out = vec![id.to_string()];
        let mut i = 0;
        while i < out.len() {
            if let Some(s) = self.stage(&out[i]) {
                for inp in s.inputs.values() {
                    if !out.contains(&inp.stage) {
                        out.push(inp.stage.clone());
                    }
                }
            }
            i += 1;
        }
        out
    }

    /// The key of a stage given the committed tables of `snap`, or why it has none
    /// (an input is not committed).
    pub fn stage_key(&self, stage: &PlannedStage, snap: &Snapshot) -> Result<StageKey, KeyError> {
        let mut inputs = BTreeMap::new();
        for (slot, input) in &stage.inputs {
            let entry = snap
                .tables
                .get(&input.dir)
                .ok_or_else(|| KeyError::InputNotCommitted {
                    slot: slot.clone(),
                    table: input.dir.clone(),
                    stage: input.stage.clone(),
                })?;
            inputs.insert(
                slot.clone(),
                InputRef {
                    table: input.dir.clone(),
                    version: entry.version.clone(),
                    snapshot: entry.committed_in,
                },
            );
        }
        let shards = match &stage.sharding {
            Sharding::Count(n) => *n,
            Sharding::Over { slot, size } => {
                let rows = snap.tables[&stage.inputs[slot].dir].rows;
                u32::try_from(rows.div_ceil(*size).max(1)).unwrap_or(u32::MAX)
            }
        };
        let versions: BTreeMap<&str, &str> = inputs
            .iter()
            .map(|(k, v)| (k.as_str(), v.version.as_str()))
            .collect();
        let outputs: Vec<&str> = stage.outputs.iter().map(|o| o.dir.as_str()).collect();
        let mut files = BTreeMap::new();
        for f in &stage.params.files {
            let (hash, _) = hash_file(f).map_err(|e| KeyError::ExternalFile {
                file: f.clone(),
                message: e.to_string(),
            })?;
            files.insert(f.display().to_string(), hash);
        }
        let mut doc = serde_json::json!({
            "kind": stage.kind,
            "code_version": stage.stage.code_version(),
            "params": stage.params.canonical,
            "seed": self.spec.seed,
            "inputs": versions,
            "shards": shards,
            "outputs": outputs,
        });
        if !files.is_empty() {
            doc["files"] = serde_json::to_value(&files).expect("json");
        }
        Ok(StageKey {
            key: hash_hex(doc.to_string().as_bytes()),
            shards,
            inputs,
            files,
        })
    }

    /// Freshness of every stage with respect to `snap`, in dependency order.
    pub fn status(&self, snap: &Snapshot) -> Vec<StageStatus> {
        let mut out: Vec<StageStatus> = Vec::with_capacity(self.stages.len());
        for st in &self.stages {
            let record = snap.stages.get(&st.id);
            let upstream_pending: Vec<String> = st
                .inputs
                .values()
                .filter_map(|inp| {
                    let up = out.iter().find(|o| o.id == inp.stage)?;
                    match up.state {
                        StageState::Fresh => None,
                        StageState::Stale(_) => Some(format!("inputs: {} is stale", up.id)),
                        StageState::Missing => Some(format!("inputs: {} is missing", up.id)),
                    }
                })
                .collect();
            let (state, key) = if !upstream_pending.is_empty() {
                let state = if record.is_some() {
                    StageState::Stale(upstream_pending)
                } else {
                    StageState::Missing
                };
                (state, None)
            } else {
                match self.stage_key(st, snap) {
                    Err(_) => (StageState::Missing, None),
                    Ok(k) => (self.judge(st, &k, record, snap), Some(k)),
                }
            };
            out.push(StageStatus {
                id: st.id.clone(),
                kind: st.kind.clone(),
                state,
                key,
                committed_in: record.map(|r| r.committed_in),
            });
        }
        out
    }

    /// Freshness of a stage whose key is `key`, against its committed record: fresh when
    /// the keys agree and its tables are live, otherwise stale with the reasons.
    pub fn judge(
        &self,
        st: &PlannedStage,
        key: &StageKey,
        record: Option<&StageRecord>,
        snap: &Snapshot,
    ) -> StageState {
        let Some(rec) = record else {
            return StageState::Missing;
        };
        let outputs_live = st.outputs.iter().all(|o| {
            snap.tables
                .get(&o.dir)
                .is_some_and(|t| t.key == rec.key && t.stage == st.id)
        });
        if rec.key == key.key && outputs_live {
            return StageState::Fresh;
        }
        let mut why = Vec::new();
        if rec.kind != st.kind {
            why.push(format!("kind: {} -> {}", rec.kind, st.kind));
        }
        if rec.code_version != st.stage.code_version() {
            why.push(format!(
                "code: v{} -> v{}",
                rec.code_version,
                st.stage.code_version()
            ));
        }
        if !same_params(&rec.params, &st.params.canonical) {
            why.push(format!(
                "params: {}",
                params_diff(&rec.params, &st.params.canonical)
            ));
        }
        if rec.seed != self.spec.seed {
            why.push(format!("seed: {} -> {}", rec.seed, self.spec.seed));
        }
        for (slot, now) in &key.inputs {
            match rec.inputs.get(slot) {
                Some(was) if was.version == now.version && was.table == now.table => {}
                Some(was) if was.table != now.table => why.push(format!(
                    "inputs: {slot} now reads {} (was {})",
                    now.table, was.table
                )),
                Some(was) => why.push(format!(
                    "inputs: {slot} ({}) changed (snapshot {} -> {})",
                    now.table, was.snapshot, now.snapshot
                )),
                None => why.push(format!("inputs: {slot} is new")),
            }
        }
        for slot in rec.inputs.keys() {
            if !key.inputs.contains_key(slot) {
                why.push(format!("inputs: {slot} was removed"));
            }
        }
        for (f, h) in &key.files {
            match rec.files.get(f) {
                Some(was) if was == h => {}
                Some(_) => why.push(format!("files: {f} changed")),
                None => why.push(format!("files: {f} is new")),
            }
        }
        for f in rec.files.keys() {
            if !key.files.contains_key(f) {
                why.push(format!("files: {f} is no longer read"));
            }
        }
        if rec.shards != key.shards {
            why.push(format!("shards: {} -> {}", rec.shards, key.shards));
        }
        let dirs: Vec<String> = st.outputs.iter().map(|o| o.dir.clone()).collect();
        if rec.outputs != dirs {
            why.push(format!("outputs: {:?} -> {:?}", rec.outputs, dirs));
        }
        if why.is_empty() && !outputs_live {
            why.push("outputs: a table it wrote was replaced or removed".to_string());
        }
        if why.is_empty() {
            why.push("key changed".to_string());
        }
        StageState::Stale(why)
    }
}

/// The key of shard `index` of a stage.
pub fn shard_key(stage_key: &str, index: u32) -> String {
    hash_hex(format!("{stage_key}/{index}").as_bytes())
}

/// Two parameter values, equal but for the last bit of a number: a recorded value is read
/// back by serde_json, whose float parsing may land one ulp off the value it printed (an
/// `f32` parameter such as 0.015 prints as 0.014999999664723873 and can read back as
/// ...871). The stage key is hashed from the printed text, so this only keeps such numbers
/// out of the "why" of a stage stale for another reason.
fn same_params(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
            _ => x == y,
        },
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same_params(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_params(v, w)))
        }
        _ => a == b,
    }
}

/// `a 1 -> 2, b added` for two canonical parameter objects.
fn params_diff(old: &serde_json::Value, new: &serde_json::Value) -> String {
    let (Some(o), Some(n)) = (old.as_object(), new.as_object()) else {
        return format!("{old} -> {new}");
    };
    let mut parts = Vec::new();
    for (k, nv) in n {
        match o.get(k) {
            Some(ov) if same_params(ov, nv) => {}
            Some(ov) => parts.push(format!("{k} {ov} -> {nv}")),
            None => parts.push(format!("{k} = {nv} (new)")),
        }
    }
    for k in o.keys() {
        if !n.contains_key(k) {
            parts.push(format!("{k} removed"));
        }
    }
    parts.join(", ")
}

/// What resolving a pipeline file needs at hand: the spec, its TOML document (for the
/// positions of parameters), the registry and the schemas.
struct Resolver<'a> {
    spec: &'a PipelineSpec,
    doc: toml::Spanned<DeTable<'a>>,
    registry: &'a Registry,
    schemas: &'a SchemaSet,
}

/// An error at `line` of the pipeline file, for `field`.
fn spec_error(spec: &PipelineSpec, line: usize, field: String, message: String) -> SpecError {
    SpecError {
        file: spec.file.clone(),
        line: Some(line),
        field,
        message,
    }
}

impl Resolver<'_> {
    fn at(&self, line: usize, field: String, message: String) -> SpecError {
        spec_error(self.spec, line, field, message)
    }

    /// One stage: its kind, checked parameters, input slots and outputs (inputs are
    /// connected once every stage is planned).
    fn plan_stage(&self, s: &StageSpec) -> Result<PlannedStage, SpecError> {
        let field = format!("stage \"{}\"", s.id);
        let stage = self.registry.get(&s.kind).ok_or_else(|| {
            self.at(
                s.kind_line,
                format!("{field}.kind"),
                format!(
                    "unknown stage kind {:?} (known kinds: {})",
                    s.kind,
                    self.registry.kinds().collect::<Vec<_>>().join(", ")
                ),
            )
        })?;
        let params = self.prepare_params(s, stage.as_ref(), &field)?;
        self.check_input_slots(s, stage.as_ref(), &field)?;
        let outputs = self.resolve_outputs(s, &params, &field)?;
        Ok(PlannedStage {
            id: s.id.clone(),
            kind: s.kind.clone(),
            stage: stage.clone(),
            params,
            inputs: BTreeMap::new(),
            outputs,
            sharding: s.shards.clone(),
            line: s.line,
        })
    }

    /// The stage's `params` table deserialised and checked by its kind; an error points at
    /// the parameter (its line and dotted name) when it can.
    fn prepare_params(
        &self,
        s: &StageSpec,
        stage: &dyn DynStage,
        field: &str,
    ) -> Result<Prepared, SpecError> {
        let text = &self.spec.text;
        let params_table = self
            .doc
            .get_ref()
            .get("stage")
            .and_then(|st| st.get_ref().get(s.index))
            .and_then(|st| st.get_ref().get("params"))
            .cloned();
        stage.prepare(params_table.clone()).map_err(|e| {
            let line = e
                .span
                .clone()
                .map(|sp| line_of(text, sp.start))
                .unwrap_or(s.line);
            let name = e.field.clone().or_else(|| {
                let offset = e.span.as_ref()?.start;
                let toml::de::DeValue::Table(t) = params_table.as_ref()?.get_ref() else {
                    return None;
                };
                t.iter()
                    .find(|(k, v)| {
                        k.span().contains(&offset)
                            || v.span().contains(&offset)
                            || v.span().end == offset
                    })
                    .map(|(k, _)| k.get_ref().to_string())
            });
            // A named parameter we can point at more precisely than the table.
            let line = match (&e.field, &params_table) {
                (Some(f), Some(p)) => p
                    .get_ref()
                    .get(f.as_str())
                    .map(|v| line_of(text, v.span().start))
                    .unwrap_or(line),
                _ => line,
            };
            let field = match name {
                Some(n) => format!("{field}.params.{n}"),
                None => format!("{field}.params"),
            };
            self.at(line, field, format!("{} (kind {})", e.message, s.kind))
        })
    }

    /// Required input slots present, none unknown.
    fn check_input_slots(
        &self,
        s: &StageSpec,
        stage: &dyn DynStage,
        field: &str,
    ) -> Result<(), SpecError> {
        let slots = stage.inputs();
        for slot in &slots {
            if slot.required && !s.inputs.contains_key(slot.name) {
                return Err(self.at(
                    s.line,
                    format!("{field}.inputs"),
                    format!("missing input: kind {} needs input {:?}", s.kind, slot.name),
                ));
            }
        }
        for (name, input) in &s.inputs {
            if !slots.iter().any(|sl| sl.name == name) {
                return Err(self.at(
                    input.line,
                    format!("{field}.inputs.{name}"),
                    format!(
                        "kind {} has no input {name:?} (inputs: {})",
                        s.kind,
                        slots.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The outputs for these parameters, renamed as the file asks, with their schemas.
    fn resolve_outputs(
        &self,
        s: &StageSpec,
        params: &Prepared,
        field: &str,
    ) -> Result<Vec<ResolvedOutput>, SpecError> {
        for name in s.outputs.keys() {
            if !params.outputs.iter().any(|o| &o.name == name) {
                return Err(self.at(
                    s.line,
                    format!("{field}.outputs.{name}"),
                    format!(
                        "kind {} has no output {name:?} (outputs: {})",
                        s.kind,
                        params
                            .outputs
                            .iter()
                            .map(|o| o.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let mut outputs = Vec::new();
        for decl in &params.outputs {
            let table = s.outputs.get(&decl.name).unwrap_or(&decl.name).clone();
            if table.is_empty()
                || table.starts_with('_')
                || !table
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(self.at(
                    s.line,
                    format!("{field}.outputs.{}", decl.name),
                    format!(
                        "{table:?} is not a table name (letters, digits, '_', '-'; not starting with '_')"
                    ),
                ));
            }
            let dir = match &decl.partition {
                Some((k, v)) => format!("{table}/{k}={v}"),
                None => table.clone(),
            };
            let schema = self.schemas.get(&decl.schema).cloned().ok_or_else(|| {
                self.at(
                    s.line,
                    format!("{field}.outputs.{}", decl.name),
                    format!(
                        "kind {} writes schema {:?}, which schemas/ lacks",
                        s.kind, decl.schema
                    ),
                )
            })?;
            outputs.push(ResolvedOutput {
                decl: decl.clone(),
                table,
                dir,
                schema,
            });
        }
        Ok(outputs)
    }

    /// Two stages may not write the same table folder.
    fn check_distinct_outputs(&self, stages: &[PlannedStage]) -> Result<(), SpecError> {
        let mut owners: BTreeMap<&str, &str> = BTreeMap::new();
        for st in stages {
            for o in &st.outputs {
                if let Some(first) = owners.insert(o.dir.as_str(), st.id.as_str()) {
                    return Err(self.at(
                        st.line,
                        format!("stage \"{}\".outputs", st.id),
                        format!(
                            "table {} is also written by stage {first:?}; rename one with outputs = {{ {} = \"...\" }}",
                            o.dir, o.decl.name
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Connects every input slot to a table folder of its upstream stage, checking the
    /// schema the slot asks for.
    fn connect_inputs(spec: &PipelineSpec, stages: &mut [PlannedStage]) -> Result<(), SpecError> {
        let outputs_of: BTreeMap<String, Vec<ResolvedOutput>> = stages
            .iter()
            .map(|s| (s.id.clone(), s.outputs.clone()))
            .collect();
        for (st, s) in stages.iter_mut().zip(&spec.stages) {
            let slots = st.stage.inputs();
            for (slot, input) in &s.inputs {
                let field = format!("stage \"{}\".inputs.{slot}", s.id);
                let chosen = pick_output(spec, &outputs_of[&input.stage], slot, input, &field)?;
                if let Some(want) = slots
                    .iter()
                    .find(|sl| sl.name == slot)
                    .and_then(|sl| sl.schema)
                    && chosen.schema.name != want
                    && chosen.schema.extends.as_deref() != Some(want)
                {
                    return Err(spec_error(
                        spec,
                        input.line,
                        field,
                        format!(
                            "input {slot:?} needs a table of schema {want}, stage {:?} writes {}",
                            input.stage, chosen.schema.name
                        ),
                    ));
                }
                st.inputs.insert(
                    slot.clone(),
                    ResolvedInput {
                        stage: input.stage.clone(),
                        dir: chosen.dir.clone(),
                    },
                );
            }
        }
        Ok(())
    }
}

/// The upstream output an input takes: the one it names, the only one, or the one named
/// like the slot.
fn pick_output<'u>(
    spec: &PipelineSpec,
    ups: &'u [ResolvedOutput],
    slot: &str,
    input: &InputSpec,
    field: &str,
) -> Result<&'u ResolvedOutput, SpecError> {
    let names = || {
        ups.iter()
            .map(|u| u.decl.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match &input.output {
        Some(o) => ups.iter().find(|u| &u.decl.name == o).ok_or_else(|| {
            spec_error(
                spec,
                input.line,
                field.to_string(),
                format!(
                    "missing input: stage {:?} has no output {o:?} (outputs: {})",
                    input.stage,
                    names()
                ),
            )
        }),
        None if ups.len() == 1 => Ok(&ups[0]),
        None => ups.iter().find(|u| u.decl.name == slot).ok_or_else(|| {
            spec_error(
                spec,
                input.line,
                field.to_string(),
                format!(
                    "stage {:?} writes {} tables; say which with \"{}.<output>\" (outputs: {})",
                    input.stage,
                    ups.len(),
                    input.stage,
                    names()
                ),
            )
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_number_read_back_one_ulp_off_is_no_change() {
        let old: serde_json::Value =
            serde_json::json!({"r1_m": 0.014999999664723871_f64, "width": 96, "a": [1.0, 2.0]});
        let new = serde_json::json!({"r1_m": f64::from(0.015_f32), "width": 128, "a": [1.0, 2.0]});
        assert_eq!(params_diff(&old, &new), "width 96 -> 128");
        let moved = serde_json::json!({"r1_m": 0.016, "width": 96, "a": [1.0, 2.5]});
        assert_eq!(
            params_diff(&old, &moved),
            "a [1.0,2.0] -> [1.0,2.5], r1_m 0.014999999664723871 -> 0.016"
        );
    }
}
