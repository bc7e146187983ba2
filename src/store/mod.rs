//! The on-disk dataset store: Parquet tables with lineage, published by snapshots.
//!
//! A dataset is a directory:
//!
//! ```text
//! <dataset>/
//!   _meta/dataset.json               marks the directory as a multigrasp dataset
//!   _meta/lock                       writer lock (flock), holder's pid and start time inside
//!   _meta/snapshots/00000001.json    one file per commit, created exclusively, never rewritten
//!   _meta/runs/<run-id>.ndjson       event log of each pipeline run
//!   _meta/staging/<stage-key>/       shard files and manifest fragments before they are committed
//!   _meta/replaced/<snapshot>/...    table folders replaced by a later commit (kept, not deleted)
//!   <table>/part-<key>-<shard>.parquet
//! ```
//!
//! Files are written by arrow-rs with the schema of `schemas/` and key-value metadata that
//! names the stage, its key, code version, canonical parameters and input tables. A table
//! folder is swapped in whole by an atomic directory exchange after its snapshot is
//! published, so a reader globbing `<table>/*.parquet` only ever sees one committed version.
//!
//! Files: `schema` (schema files), `table` (Parquet writer and reader), `snapshot` (the
//! commit records), `dataset` (directory, lock, commit protocol, recovery, verify), `query`
//! (polars SQL over committed tables), `fsutil` (fsync and atomic renames), `hash`, `time`.

mod dataset;
mod fsutil;
mod hash;
mod query;
mod schema;
mod snapshot;
mod table;
mod time;

pub use dataset::{
    Dataset, Problem, TableCommit, VerifyReport, WriterLock, mtime_ns, process_alive,
};
pub use fsutil::{sync_dir, write_atomic};
pub use hash::{HashingWriter, hash_file, hash_hex};
pub use query::{OutputFormat, QueryResult, query_dataset, write_result};
pub use schema::{
    BatchMismatch, ColumnSchema, ColumnType, Elem, SchemaSet, TableSchema, item_field,
    vector_item_field,
};
pub use snapshot::{FileEntry, InputRef, Snapshot, StageRecord, TableEntry};
pub use table::{
    FileMetadata, TableWriter, WrittenFile, int32_vector_column, read_file_metadata,
    read_parquet_files, read_parquet_files_checked, uint64_vector_column, vector_column,
};
pub use time::{now_rfc3339, now_unix_ms};

use std::path::{Path, PathBuf};

/// Errors of the store. Each names the file, table or field a user needs to look at.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    /// A schema file is malformed.
    #[error("{file}: {field}{sep}{message}", sep = if field.is_empty() { "" } else { ": " })]
    Schema {
        /// The schema file.
        file: String,
        /// The field at fault (empty when the whole file is).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A stage asked for a schema that `schemas/` does not have.
    #[error("no schema named {name:?} (known: {known})")]
    UnknownSchema {
        /// The missing schema.
        name: String,
        /// Known schema names, comma separated.
        known: String,
    },
    /// A batch does not match the schema of the table it is written to.
    #[error("table {table} (schema {schema}): {mismatch}")]
    SchemaMismatch {
        /// The table being written.
        table: String,
        /// The schema it should follow.
        schema: String,
        /// What differs.
        mismatch: BatchMismatch,
    },
    /// An I/O error on a path.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The dataset path exists but is a file.
    #[error("dataset path {} is a file, not a directory", path.display())]
    PathIsFile {
        /// The path given.
        path: PathBuf,
    },
    /// The dataset directory does not exist.
    #[error("dataset {} does not exist (a run of its pipeline creates it)", path.display())]
    NoDataset {
        /// The path given.
        path: PathBuf,
    },
    /// The directory is not a dataset.
    #[error("{} is not a multigrasp dataset (no _meta/dataset.json)", path.display())]
    NotADataset {
        /// The path given.
        path: PathBuf,
    },
    /// Another process holds the writer lock.
    #[error("dataset {} is locked by pid {pid} since {since}", dataset.display())]
    Locked {
        /// The dataset.
        dataset: PathBuf,
        /// The holder's process id (0 when unknown).
        pid: u32,
        /// When the holder took the lock (RFC 3339, UTC).
        since: String,
    },
    /// A snapshot file cannot be read.
    #[error("{}: corrupt snapshot: {message}", path.display())]
    CorruptSnapshot {
        /// The snapshot file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Another writer published the same snapshot number first.
    #[error("snapshot {id} of dataset {} was published by another writer", dataset.display())]
    SnapshotRace {
        /// The dataset.
        dataset: PathBuf,
        /// The snapshot number.
        id: u64,
    },
    /// A table is not in the latest snapshot.
    #[error("dataset {} has no table {table:?} (tables: {known})", dataset.display())]
    UnknownTable {
        /// The dataset.
        dataset: PathBuf,
        /// The table asked for.
        table: String,
        /// Committed tables, comma separated.
        known: String,
    },
    /// A committed file is missing, truncated or corrupt.
    #[error("{}: {message} (run `multigrasp verify` on the dataset)", path.display())]
    CorruptFile {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A file of a committed table is missing, truncated or corrupt (found before reading).
    #[error(
        "{}: {message}: table {table} (made by stage {stage}) cannot be read, and nothing was computed from it. `multigrasp verify` on the dataset lists every damaged file; `multigrasp run PIPELINE --force {stage}` computes the table again",
        path.display()
    )]
    CorruptTable {
        /// The file.
        path: PathBuf,
        /// Its table.
        table: String,
        /// The stage that made it.
        stage: String,
        /// What is wrong.
        message: String,
    },
    /// Parquet or Arrow failed on a file.
    #[error("{}: {message}", path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The library's message.
        message: String,
    },
    /// A SQL query failed.
    #[error("query failed: {message}")]
    Query {
        /// The library's message, with the table or file when known.
        message: String,
    },
}

impl StoreError {
    pub(crate) fn io(path: impl AsRef<Path>) -> impl FnOnce(std::io::Error) -> StoreError {
        let path = path.as_ref().to_path_buf();
        move |source| StoreError::Io { path, source }
    }
}

/// Result of store operations.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;
