//! Snapshots: the commit records of a dataset.
//!
//! Snapshot N is `_meta/snapshots/<N, 8 digits>.json`. It lists every live table with its
//! files (path, rows, bytes, BLAKE3) and every stage that produced them with the inputs,
//! parameters and code version behind its key. Snapshot N+1 is snapshot N plus one
//! stage's change; the latest snapshot is the truth about what a dataset holds.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// One commit of a dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Format version of snapshot files.
    pub format: u32,
    /// Snapshot number, from 1; 0 is the empty dataset and has no file.
    pub id: u64,
    /// The snapshot this one was derived from.
    pub parent: Option<u64>,
    /// Creation time, RFC 3339 UTC.
    pub created: String,
    /// The program that wrote it.
    pub writer: String,
    /// The run that wrote it, if any.
    pub run_id: Option<String>,
    /// What changed, in words.
    pub message: String,
    /// Live tables by folder (`grasps`, or `grasps/source=synthesis` for a partition).
    pub tables: BTreeMap<String, TableEntry>,
    /// Stages behind the live tables, by stage id.
    pub stages: BTreeMap<String, StageRecord>,
}

/// A committed table folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableEntry {
    /// The table name that queries use; partitions of one table share it.
    pub table: String,
    /// Schema name (a file in `schemas/`).
    pub schema: String,
    /// Schema version the files were written with.
    pub schema_version: u32,
    /// Version id of this table's contents: BLAKE3 of the stage key and the files' hashes,
    /// so a rerun that writes the same bytes keeps its dependants fresh.
    pub version: String,
    /// Key of the stage that wrote it (names its staging folder).
    #[serde(default)]
    pub key: String,
    /// Id of the stage that wrote it.
    pub stage: String,
    /// Snapshot in which this version was committed.
    pub committed_in: u64,
    /// Total rows.
    pub rows: u64,
    /// The files, sorted by path.
    pub files: Vec<FileEntry>,
}

/// One committed Parquet file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Path relative to the dataset root, with `/` separators.
    pub path: String,
    /// Rows in the file.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// Hex BLAKE3 of the whole file.
    pub blake3: String,
    /// Modification time (ns since the epoch) when committed: a file whose time differs is
    /// rehashed before it is read (copies change times; bit flips change hashes).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mtime_ns: Option<u64>,
}

/// The stage behind committed tables: everything its key was computed from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// Stage kind.
    pub kind: String,
    /// The kind's `CODE_VERSION` when it ran.
    pub code_version: u32,
    /// Canonical parameters (defaults filled in, keys sorted).
    pub params: serde_json::Value,
    /// Pipeline seed.
    pub seed: u64,
    /// Input tables by slot name.
    pub inputs: BTreeMap<String, InputRef>,
    /// Number of shards.
    pub shards: u32,
    /// BLAKE3 of each external file it read (meshes, URDFs).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub files: BTreeMap<String, String>,
    /// The stage key.
    pub key: String,
    /// Table folders it wrote.
    pub outputs: Vec<String>,
    /// Snapshot in which it was committed.
    pub committed_in: u64,
    /// The run that computed it.
    pub run_id: Option<String>,
    /// Wall time of its shards, summed (ms): neither CPU time nor the stage's elapsed time
    /// when shards ran in parallel. Snapshots written before the rename call it `cpu_ms`.
    #[serde(default, alias = "cpu_ms")]
    pub shard_wall_ms: u64,
    /// Process CPU time (user + system) spent computing its shards (ms), measured with
    /// getrusage; `None` when some shard came from a process that did not record it.
    #[serde(default, rename = "process_cpu_ms")]
    pub cpu_ms: Option<u64>,
    /// Elapsed time of the run that committed it, from its start to the commit (ms).
    #[serde(default)]
    pub elapsed_ms: Option<u64>,
}

/// An input table as a stage saw it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct InputRef {
    /// Table folder.
    pub table: String,
    /// Version id of the table contents.
    pub version: String,
    /// Snapshot in which that version was committed.
    pub snapshot: u64,
}

impl Snapshot {
    /// The format version this program writes.
    pub const FORMAT: u32 = 1;

    /// The empty dataset (snapshot 0).
    pub fn empty() -> Snapshot {
        Snapshot {
            format: Self::FORMAT,
            ..Snapshot::default()
        }
    }

    /// File name of snapshot `id`.
    pub fn file_name(id: u64) -> String {
        format!("{id:08}.json")
    }

    /// Table folders of the logical table `name`.
    pub fn parts_of<'a>(
        &'a self,
        name: &'a str,
    ) -> impl Iterator<Item = (&'a str, &'a TableEntry)> {
        self.tables
            .iter()
            .filter(move |(_, t)| t.table == name)
            .map(|(k, t)| (k.as_str(), t))
    }

    /// Logical table names, sorted and deduplicated.
    pub fn table_names(&self) -> Vec<&str> {
        let mut names: Vec<&str> = self.tables.values().map(|t| t.table.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        names
    }
}
