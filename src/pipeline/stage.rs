//! The `Stage` trait, the registry of stage kinds, and what a stage sees while it runs.
//!
//! A stage kind is a Rust type with a serde parameter struct (`deny_unknown_fields`), an
//! explicit `CODE_VERSION` and a `run_shard` function. The pipeline engine deserialises and
//! checks the parameters before any work, computes the stage key from them, and calls
//! `run_shard` once per shard, possibly on several threads or in several processes.
//! A stage only reads its inputs and writes batches through the [`ShardContext`]; where
//! the files go and when they become visible is the engine's business.

use std::any::Any;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use arrow_array::RecordBatch;
use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::DeValue;

use super::events::{Event, Observer};
use crate::math::{mix_seed, stage_seed};
use crate::store::{
    SchemaSet, StoreError, TableSchema, TableWriter, WrittenFile, read_parquet_files,
    read_parquet_files_checked,
};

/// An input slot a stage kind reads.
#[derive(Debug, Clone)]
pub struct InputSlot {
    /// Slot name, as written in the pipeline's `inputs = { name = "stage" }`.
    pub name: &'static str,
    /// Schema the input table must have (`None`: any).
    pub schema: Option<&'static str>,
    /// Whether the pipeline must connect it.
    pub required: bool,
}

impl InputSlot {
    /// A slot the pipeline must connect, to a table of `schema`.
    pub fn required(name: &'static str, schema: &'static str) -> InputSlot {
        InputSlot {
            name,
            schema: Some(schema),
            required: true,
        }
    }

    /// A slot the pipeline may leave unconnected.
    pub fn optional(name: &'static str, schema: &'static str) -> InputSlot {
        InputSlot {
            required: false,
            ..InputSlot::required(name, schema)
        }
    }
}

/// A table a stage writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputDecl {
    /// Output name, also the default table name.
    pub name: String,
    /// Schema (a file in `schemas/`).
    pub schema: String,
    /// Hive-style partition `(key, value)` of the table this stage fills, if any.
    pub partition: Option<(String, String)>,
}

impl OutputDecl {
    /// An unpartitioned output whose table is named like the output.
    pub fn new(name: &str, schema: &str) -> OutputDecl {
        OutputDecl {
            name: name.to_string(),
            schema: schema.to_string(),
            partition: None,
        }
    }
}

/// A parameter that is well-formed TOML but not acceptable (NaN, out of range, ...).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{field}: {message}")]
pub struct ParamError {
    /// The parameter.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl ParamError {
    /// A new error for `field`.
    pub fn new(field: &str, message: impl Into<String>) -> ParamError {
        ParamError {
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// `v` is finite and in [lo, hi].
    pub fn check_closed(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ParamError> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(ParamError::new(
                field,
                format!("must be in [{lo}, {hi}], got {v}"),
            ))
        }
    }

    /// `v` is finite and in (lo, hi]: above `lo`, at most `hi`.
    pub fn check_above(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ParamError> {
        if v.is_finite() && v > lo && v <= hi {
            Ok(())
        } else {
            Err(ParamError::new(
                field,
                format!("must be in ({lo}, {hi}], got {v}"),
            ))
        }
    }

    /// `v` is finite and in [lo, hi): at least `lo`, below `hi`.
    pub fn check_below(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ParamError> {
        if v.is_finite() && v >= lo && v < hi {
            Ok(())
        } else {
            Err(ParamError::new(
                field,
                format!("must be in [{lo}, {hi}), got {v}"),
            ))
        }
    }

    /// A count in lo..=hi.
    pub fn check_count(field: &str, v: usize, lo: usize, hi: usize) -> Result<(), ParamError> {
        if (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(ParamError::new(
                field,
                format!("must be in {lo}..={hi}, got {v}"),
            ))
        }
    }
}

/// Errors a stage reports while running. Each names the table, column, row or object a
/// user needs to find the problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StageError {
    /// Reading or writing a table failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The stage asked for an input slot it does not have.
    #[error("no input slot {slot:?}")]
    NoInput {
        /// The slot.
        slot: String,
    },
    /// The stage wrote to an output it did not declare.
    #[error("no output {output:?}")]
    NoOutput {
        /// The output.
        output: String,
    },
    /// An input table that must have rows has none.
    #[error("input {slot} (table {table}) has no rows: {consequence}")]
    EmptyInput {
        /// The input slot.
        slot: String,
        /// The table connected to it.
        table: String,
        /// What cannot be done without rows.
        consequence: &'static str,
    },
    /// An input batch lacks a column, or has it with another type.
    #[error("{table} has no column {column} of type {expected}")]
    Column {
        /// The table (or slot) the batch came from.
        table: String,
        /// The column.
        column: String,
        /// The Arrow type expected.
        expected: String,
    },
    /// A row refers to an id that the table it names does not contain.
    #[error("{referrer} refers to {what} {id}, which the {table} table lacks")]
    MissingRow {
        /// What refers to it (`placement 123`, `a grasp`).
        referrer: String,
        /// What is missing (`object`, `placement`).
        what: &'static str,
        /// Its id.
        id: u64,
        /// The table that should have it.
        table: &'static str,
    },
    /// A row of an input table cannot be decoded.
    #[error("{table} table: {column} of row {row}: {message}")]
    BadRow {
        /// The table.
        table: &'static str,
        /// The column.
        column: &'static str,
        /// The row (within its batch).
        row: usize,
        /// What is wrong.
        message: String,
    },
    /// A parameter found unacceptable only once the stage runs.
    #[error(transparent)]
    Param(#[from] ParamError),
    /// A parameter names something the inputs do not have (an object, a combination).
    #[error("{field}: unknown {what} {name:?} ({known})")]
    UnknownName {
        /// The parameter.
        field: &'static str,
        /// What kind of thing (`object`).
        what: &'static str,
        /// The name given.
        name: String,
        /// What exists, as a list for the message.
        known: String,
    },
    /// A typed error of the area that runs the stage (a hand, an object, a grasps table
    /// made for another hand, ...); areas convert theirs with `From` in their adapters.
    #[error(transparent)]
    Area(Box<dyn std::error::Error + Send + Sync + 'static>),
    /// Assembling an output batch failed (a bug: the stage and its schema disagree).
    #[error("building a {table} batch: {source}")]
    Batch {
        /// The output table.
        table: &'static str,
        /// Arrow's error.
        source: arrow_schema::ArrowError,
    },
    /// The stage's code panicked; the message is the panic's.
    #[error("panicked: {message}")]
    Panicked {
        /// The panic message.
        message: String,
    },
    /// The run was cancelled.
    #[error("cancelled")]
    Cancelled,
}

impl StageError {
    /// An area's typed error.
    pub fn area(e: impl std::error::Error + Send + Sync + 'static) -> StageError {
        StageError::Area(Box::new(e))
    }

    /// A [`StageError::Batch`] maker for output `table`, for `map_err`.
    pub fn batch(table: &'static str) -> impl Fn(arrow_schema::ArrowError) -> StageError {
        move |source| StageError::Batch { table, source }
    }

    /// A [`StageError::Column`] for `column` of `table`, expected to be of type `expected`.
    pub fn column(table: &str, column: &str, expected: &str) -> StageError {
        StageError::Column {
            table: table.to_string(),
            column: column.to_string(),
            expected: expected.to_string(),
        }
    }
}

/// Column `name` of an input batch as array type `T`, or an error naming it.
pub fn column<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> Result<&'a T, StageError> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| StageError::Column {
            table: "input".into(),
            column: name.to_string(),
            expected: short_type_name::<T>(),
        })
}

/// The values of vector column `name` (`FixedSizeList<Float32, N>`) of an input batch of
/// table `table`, flat, with N.
pub fn f32_vectors(
    b: &RecordBatch,
    table: &str,
    name: &str,
) -> Result<(Vec<f32>, usize), StageError> {
    let a = column::<arrow_array::FixedSizeListArray>(b, name)?;
    let v = a
        .values()
        .as_any()
        .downcast_ref::<arrow_array::Float32Array>()
        .ok_or_else(|| StageError::column(table, name, "FixedSizeList<Float32>"))?;
    Ok((v.values().to_vec(), a.value_length() as usize))
}

/// A type's name without module paths (`PrimitiveArray<Float32Type>`), for messages.
fn short_type_name<T>() -> String {
    let full = std::any::type_name::<T>();
    let mut out = String::new();
    let mut token = String::new();
    for c in full.chars().chain(std::iter::once(' ')) {
        if c.is_alphanumeric() || c == '_' || c == ':' {
            token.push(c);
        } else {
            out.push_str(token.rsplit("::").next().unwrap_or(""));
            token.clear();
            if c != ' ' || !out.is_empty() {
                out.push(c);
            }
        }
    }
    out.trim().to_string()
}

/// A stage kind.
pub trait Stage: Send + Sync + 'static {
    /// Parameters, from the pipeline file's `params` table.
    type Params: Serialize + DeserializeOwned + Send + Sync + 'static;
    /// Name used as `kind = "..."` in pipeline files.
    const KIND: &'static str;
    /// Bump it whenever the stage computes something different for the same inputs:
    /// every table it wrote before becomes stale.
    const CODE_VERSION: u32;
    /// One line for `multigrasp stages` and error messages.
    const ABOUT: &'static str;

    /// Input slots.
    fn inputs(&self) -> Vec<InputSlot>;
    /// Tables written for these parameters.
    fn outputs(&self, params: &Self::Params) -> Vec<OutputDecl>;
    /// Checks values that types cannot (NaN, ranges, files); the default accepts everything.
    fn check(&self, params: &Self::Params) -> Result<(), ParamError> {
        let _ = params;
        Ok(())
    }
    /// Files outside the dataset that the stage reads (meshes, URDFs): their contents are
    /// part of the stage key, so editing one makes the stage stale.
    fn external_files(&self, params: &Self::Params) -> Vec<std::path::PathBuf> {
        let _ = params;
        Vec::new()
    }
    /// Computes one shard.
    fn run_shard(
        &self,
        params: &Self::Params,
        ctx: &mut ShardContext<'_>,
    ) -> Result<(), StageError>;
}

/// Parameters deserialised and checked, with their canonical JSON form.
#[derive(Clone)]
pub struct Prepared {
    /// Canonical parameters: every field, defaults filled in, keys sorted.
    pub canonical: serde_json::Value,
    /// Outputs for these parameters.
    pub outputs: Vec<OutputDecl>,
    /// Files outside the dataset the stage reads.
    pub files: Vec<std::path::PathBuf>,
    typed: Arc<dyn Any + Send + Sync>,
}

/// Why parameters were refused, with the position in the pipeline file when known.
#[derive(Debug, Clone)]
pub struct ParamsError {
    /// Byte range in the pipeline file.
    pub span: Option<Range<usize>>,
    /// The parameter, when known.
    pub field: Option<String>,
    /// The message.
    pub message: String,
}

/// The object-safe face of a [`Stage`], used by the registry and the engine.
pub trait DynStage: Send + Sync {
    /// See [`Stage::KIND`].
    fn kind(&self) -> &'static str;
    /// See [`Stage::CODE_VERSION`].
    fn code_version(&self) -> u32;
    /// See [`Stage::ABOUT`].
    fn about(&self) -> &'static str;
    /// See [`Stage::inputs`].
    fn inputs(&self) -> Vec<InputSlot>;
    /// Deserialises and checks parameters (`None`: all defaults).
    fn prepare(&self, params: Option<Spanned<DeValue<'_>>>) -> Result<Prepared, ParamsError>;
    /// Runs one shard with prepared parameters.
    fn run_shard(&self, params: &Prepared, ctx: &mut ShardContext<'_>) -> Result<(), StageError>;
}

struct Registered<S>(S);

impl<S: Stage> DynStage for Registered<S> {
    fn kind(&self) -> &'static str {
        S::KIND
    }

    fn code_version(&self) -> u32 {
        S::CODE_VERSION
    }

    fn about(&self) -> &'static str {
        S::ABOUT
    }

    fn inputs(&self) -> Vec<InputSlot> {
        self.0.inputs()
    }

    fn prepare(&self, params: Option<Spanned<DeValue<'_>>>) -> Result<Prepared, ParamsError> {
        let span = params.as_ref().map(|p| p.span());
        if let Some(p) = &params
            && let Some((field, span)) = first_non_finite(p, "")
        {
            return Err(ParamsError {
                span: Some(span),
                field: Some(field),
                message: "must be a finite number, not nan or inf".into(),
            });
        }
        let typed: S::Params = match params {
            Some(v) => {
                serde::Deserialize::deserialize(serde::de::IntoDeserializer::into_deserializer(v))
            }
            None => S::Params::deserialize_empty(),
        }
        .map_err(|e: toml::de::Error| ParamsError {
            span: e.span().or(span.clone()),
            field: None,
            message: e.message().to_string(),
        })?;
        self.0.check(&typed).map_err(|e| ParamsError {
            span: span.clone(),
            field: Some(e.field.clone()),
            message: e.message,
        })?;
        let canonical = serde_json::to_value(&typed).map_err(|e| ParamsError {
            span,
            field: None,
            message: format!("parameters do not serialise: {e}"),
        })?;
        Ok(Prepared {
            canonical,
            outputs: self.0.outputs(&typed),
            files: self.0.external_files(&typed),
            typed: Arc::new(typed),
        })
    }

    fn run_shard(&self, params: &Prepared, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let typed = params
            .typed
            .downcast_ref::<S::Params>()
            .expect("parameters prepared by the same stage");
        self.0.run_shard(typed, ctx)
    }
}

/// The first float in a TOML value that is `nan` or `inf`, with its path and position.
fn first_non_finite(v: &Spanned<DeValue<'_>>, path: &str) -> Option<(String, Range<usize>)> {
    match v.get_ref() {
        DeValue::Float(f) => {
            let text = f.as_str().trim_start_matches(['+', '-']);
            (text == "nan" || text == "inf").then(|| (path.to_string(), v.span()))
        }
        DeValue::Table(t) => t.iter().find_map(|(k, v)| {
            let p = if path.is_empty() {
                k.get_ref().to_string()
            } else {
                format!("{path}.{}", k.get_ref())
            };
            first_non_finite(v, &p)
        }),
        DeValue::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, v)| first_non_finite(v, &format!("{path}[{i}]"))),
        _ => None,
    }
}

/// Deserialising parameters from an empty table (no `params` in the pipeline file).
trait DeserializeEmpty: Sized {
    fn deserialize_empty() -> Result<Self, toml::de::Error>;
}

impl<T: DeserializeOwned> DeserializeEmpty for T {
    fn deserialize_empty() -> Result<Self, toml::de::Error> {
        let de = toml::de::ValueDeserializer::parse("{}")?;
        T::deserialize(de)
    }
}

/// Stage kinds by name.
#[derive(Clone, Default)]
pub struct Registry {
    kinds: BTreeMap<&'static str, Arc<dyn DynStage>>,
}

impl Registry {
    /// An empty registry; [`crate::stages::builtin`] fills one with the kinds this program
    /// ships (the engine itself knows none).
    pub fn new() -> Registry {
        Registry::default()
    }

    /// Adds a stage kind, replacing one of the same name.
    pub fn register<S: Stage>(&mut self, stage: S) -> &mut Self {
        self.kinds.insert(S::KIND, Arc::new(Registered(stage)));
        self
    }

    /// Looks up a kind.
    pub fn get(&self, kind: &str) -> Option<&Arc<dyn DynStage>> {
        self.kinds.get(kind)
    }

    /// Kind names, sorted.
    pub fn kinds(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.kinds.keys().copied()
    }

    /// All kinds with their stage objects.
    pub fn iter(&self) -> impl Iterator<Item = (&'static str, &Arc<dyn DynStage>)> {
        self.kinds.iter().map(|(k, v)| (*k, v))
    }
}

/// Which part of the work a shard does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShardInfo {
    /// Shard number, from 0.
    pub index: u32,
    /// Number of shards.
    pub count: u32,
    /// For stages sharded `over` an input: the rows of that input this shard owns.
    pub rows: Option<Range<u64>>,
}

impl ShardInfo {
    /// The part of `0..total` this shard owns when work is split evenly.
    pub fn split(&self, total: u64) -> Range<u64> {
        let n = u64::from(self.count.max(1));
        let i = u64::from(self.index);
        (total * i / n)..(total * (i + 1) / n)
    }

    /// The rows of an input of `total` rows this shard works on: the rows it was given
    /// when sharded `over` that input, else its even part of them.
    pub fn rows_of(&self, total: u64) -> Range<u64> {
        self.rows.clone().unwrap_or_else(|| self.split(total))
    }
}

/// A committed table connected to an input slot.
#[derive(Debug, Clone)]
pub struct InputTable {
    /// The slot.
    pub slot: String,
    /// Table folder in the dataset.
    pub dir: String,
    /// Logical table name.
    pub table: String,
    /// Schema name.
    pub schema: String,
    /// Version id of the contents.
    pub version: String,
    /// Snapshot that committed this version.
    pub snapshot: u64,
    /// Total rows.
    pub rows: u64,
    /// Files (absolute paths) with their row counts, in order.
    pub files: Vec<(PathBuf, u64)>,
}

impl InputTable {
    /// Reads all rows.
    pub fn read_all(&self) -> Result<Vec<RecordBatch>, StageError> {
        self.read(None)
    }

    /// Reads rows `range` (row numbers across the table's files).
    pub fn read_rows(&self, range: Range<u64>) -> Result<Vec<RecordBatch>, StageError> {
        self.read(Some(range))
    }

    /// Reads rows, each batch checked against the table's schema when it is a shipped one
    /// (a file edited by hand that lacks a column or has one of another type is named).
    fn read(&self, range: Option<Range<u64>>) -> Result<Vec<RecordBatch>, StageError> {
        Ok(match SchemaSet::builtin().get(&self.schema) {
            Some(schema) => read_parquet_files_checked(&self.files, range, schema)?,
            None => read_parquet_files(&self.files, range)?,
        })
    }
}

/// What a stage committed before to one of its outputs: the table and the record of the
/// stage run behind it (kind, code version, parameters, seed, inputs). A stage that can
/// extend its previous rows (synthesis towards a larger target) reads it; it is none of the
/// stage key, and a stage must check the record itself before trusting a row.
#[derive(Debug, Clone)]
pub struct PreviousOutput {
    /// The committed table.
    pub table: InputTable,
    /// The stage record it was committed with.
    pub record: crate::store::StageRecord,
}

/// Where one output of a shard goes.
#[derive(Debug, Clone)]
pub(crate) struct OutputTarget {
    pub decl: OutputDecl,
    pub table: String,
    pub dir: String,
    pub schema: Arc<TableSchema>,
    pub file: PathBuf,
    pub metadata: BTreeMap<String, String>,
}

/// What a running shard can see and do.
pub struct ShardContext<'a> {
    /// The stage id in the pipeline.
    pub stage_id: &'a str,
    /// This shard.
    pub shard: ShardInfo,
    /// The pipeline seed.
    pub pipeline_seed: u64,
    stage_seed: u64,
    inputs: &'a BTreeMap<String, InputTable>,
    previous: &'a BTreeMap<String, PreviousOutput>,
    targets: &'a [OutputTarget],
    writers: BTreeMap<String, TableWriter>,
    cancel: &'a AtomicBool,
    observer: &'a dyn Observer,
    scratch: PathBuf,
}

impl<'a> ShardContext<'a> {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        stage_id: &'a str,
        shard: ShardInfo,
        pipeline_seed: u64,
        inputs: &'a BTreeMap<String, InputTable>,
        previous: &'a BTreeMap<String, PreviousOutput>,
        targets: &'a [OutputTarget],
        cancel: &'a AtomicBool,
        observer: &'a dyn Observer,
        scratch: PathBuf,
    ) -> ShardContext<'a> {
        ShardContext {
            stage_id,
            shard,
            pipeline_seed,
            stage_seed: stage_seed(pipeline_seed, stage_id),
            inputs,
            previous,
            targets,
            writers: BTreeMap::new(),
            cancel,
            observer,
            scratch,
        }
    }

    /// Reports progress within the shard (`done` of `total` units, and a short message such
    /// as the current loss): the progress line shows it, the run's event log records it.
    /// Call it now and then, not per item.
    pub fn progress(&self, done: u64, total: u64, message: impl Into<String>) {
        self.observer.event(&Event::ShardProgress {
            stage: self.stage_id.to_string(),
            shard: self.shard.index,
            done,
            total,
            message: message.into(),
        });
    }

    /// A folder of this shard's own in the stage's staging area, kept across interrupted
    /// runs of the same stage key and removed when the stage commits: where a long shard
    /// keeps what lets it resume (a training checkpoint). Created on first use.
    pub fn scratch_dir(&self) -> Result<&std::path::Path, StoreError> {
        std::fs::create_dir_all(&self.scratch).map_err(StoreError::io(&self.scratch))?;
        Ok(&self.scratch)
    }

    /// The table connected to input slot `slot`.
    pub fn input(&self, slot: &str) -> Result<&InputTable, StageError> {
        self.inputs.get(slot).ok_or_else(|| StageError::NoInput {
            slot: slot.to_string(),
        })
    }

    /// What this stage committed to output `output` before this run, if it did (see
    /// [`PreviousOutput`]).
    pub fn previous_output(&self, output: &str) -> Option<&PreviousOutput> {
        self.previous.get(output)
    }

    /// A seed for item `index` of this stage: a function of (pipeline seed, stage id,
    /// index) only, so results do not depend on sharding or threads.
    pub fn item_seed(&self, index: u64) -> u64 {
        mix_seed(self.stage_seed, index)
    }

    /// The seed stage `stage_id` of this pipeline would draw for item `index` (what
    /// [`ShardContext::item_seed`] gives there): for stages that share a random stream with
    /// another stage by name.
    pub fn item_seed_of(&self, stage_id: &str, index: u64) -> u64 {
        mix_seed(stage_seed(self.pipeline_seed, stage_id), index)
    }

    /// Whether the run is being cancelled; long shards should check it now and then.
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// Appends a batch to output `output`.
    pub fn write(&mut self, output: &str, batch: &RecordBatch) -> Result<(), StageError> {
        self.writer(output)?.write(batch)?;
        Ok(())
    }

    /// The writer of output `output` (for settings such as vector lengths).
    pub fn writer(&mut self, output: &str) -> Result<&mut TableWriter, StageError> {
        if !self.writers.contains_key(output) {
            let t = self
                .targets
                .iter()
                .find(|t| t.decl.name == output)
                .ok_or_else(|| StageError::NoOutput {
                    output: output.to_string(),
                })?;
            let w = TableWriter::new(&t.file, &t.table, t.schema.clone(), t.metadata.clone());
            self.writers.insert(output.to_string(), w);
        }
        Ok(self.writers.get_mut(output).expect("inserted above"))
    }

    /// Finishes every output (an output that got no rows gets an empty file).
    pub(crate) fn finish(mut self) -> Result<Vec<(String, WrittenFile)>, StageError> {
        let mut done = Vec::new();
        for t in self.targets {
            let w = match self.writers.remove(&t.decl.name) {
                Some(w) => w,
                None => TableWriter::new(&t.file, &t.table, t.schema.clone(), t.metadata.clone()),
            };
            done.push((t.dir.clone(), w.finish()?));
        }
        Ok(done)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_in_messages_lose_their_paths() {
        assert_eq!(
            short_type_name::<arrow_array::Float32Array>(),
            "PrimitiveArray<Float32Type>"
        );
        assert_eq!(
            short_type_name::<arrow_array::FixedSizeListArray>(),
            "FixedSizeListArray"
        );
        let b = RecordBatch::new_empty(Arc::new(arrow_schema::Schema::empty()));
        let e = column::<arrow_array::StringArray>(&b, "split").unwrap_err();
        assert_eq!(
            e.to_string(),
            "input has no column split of type GenericByteArray<GenericStringType<i32>>"
        );
    }
}
