//! A dataset directory: opening and creating it, the writer lock, the commit protocol,
//! crash recovery and verification.
//!
//! Commit protocol for one stage's output (see the module docs of `store` for the layout):
//! 1. every shard writes its files under `_meta/staging/<stage-key>/out/<table>/` and syncs;
//! 2. snapshot N+1 is published by exclusive create (`link(2)`): this is the commit point;
//! 3. each staged table folder is exchanged atomically with the live one, and the previous
//!    version moves to `_meta/replaced/<N+1>/<table>/`.
//!
//! A crash before 2 leaves snapshot N valid (the staged shards are reused by the next run);
//! a crash after 2 is rolled forward by [`Dataset::recover`], which the next writer runs.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::fsutil::{create_dirs, create_exclusive, exchange_dirs, sync_dir};
use super::hash::hash_file;
use super::snapshot::{Snapshot, StageRecord, TableEntry};
use super::time::now_rfc3339;
use super::{Result, StoreError};

const META: &str = "_meta";
const MARKER: &str = "dataset.json";

/// A dataset directory.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
}

/// One table folder of a stage commit.
#[derive(Debug, Clone)]
pub struct TableCommit {
    /// The table folder relative to the dataset root (`grasps`, `grasps/source=synthesis`).
    pub dir: String,
    /// Its snapshot entry (file paths relative to the dataset root, at their final place).
    pub entry: TableEntry,
    /// The complete folder, in staging, that becomes the live folder.
    pub staged: PathBuf,
}

/// Something `verify` found wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Problem {
    /// A committed file is not there.
    Missing {
        /// The file.
        path: String,
        /// Its table.
        table: String,
        /// The stage that made it.
        stage: String,
    },
    /// A committed file has another size than committed (truncated or appended to).
    Size {
        /// The file.
        path: String,
        /// Its table.
        table: String,
        /// The stage that made it.
        stage: String,
        /// Size in the snapshot.
        expected: u64,
        /// Size on disk.
        actual: u64,
    },
    /// A committed file has other contents than committed.
    Hash {
        /// The file.
        path: String,
        /// Its table.
        table: String,
        /// The stage that made it.
        stage: String,
    },
    /// A Parquet file in a table folder that no snapshot lists as live.
    Unlisted {
        /// The file.
        path: String,
    },
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Problem::Missing { path, table, stage } => {
                write!(f, "missing: {path} (table {table}, made by stage {stage})")
            }
            Problem::Size {
                path,
                table,
                stage,
                expected,
                actual,
            } => write!(
                f,
                "corrupt: {path} (table {table}, made by stage {stage}): {actual} bytes, committed with {expected} (truncated or changed)"
            ),
            Problem::Hash { path, table, stage } => {
                write!(
                    f,
                    "corrupt: {path} (table {table}, made by stage {stage}): contents differ from the committed hash"
                )
            }
            Problem::Unlisted { path } => {
                write!(f, "unlisted: {path} is not part of the latest snapshot")
            }
        }
    }
}

/// What `verify` checked and found.
#[derive(Debug, Clone)]
pub struct VerifyReport {
    /// The snapshot checked against.
    pub snapshot: u64,
    /// Files rehashed.
    pub files: usize,
    /// Bytes rehashed.
    pub bytes: u64,
    /// Tables checked.
    pub tables: usize,
    /// Problems, in path order.
    pub problems: Vec<Problem>,
}

/// The writer lock of a dataset, held until dropped. The kernel releases it if the
/// process dies, so a crashed writer never blocks the next one.
#[derive(Debug)]
pub struct WriterLock {
    file: File,
    dataset: PathBuf,
}

impl Drop for WriterLock {
    fn drop(&mut self) {
        // Leave the lock file as it was before we took it: empty.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

impl WriterLock {
    /// The dataset this lock guards.
    pub fn dataset(&self) -> &Path {
        &self.dataset
    }
}

impl Dataset {
    /// Opens an existing dataset.
    pub fn open(path: &Path) -> Result<Dataset> {
        match fs::metadata(path) {
            Ok(m) if m.is_file() => {
                return Err(StoreError::PathIsFile {
                    path: path.to_path_buf(),
                });
            }
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StoreError::NoDataset {
                    path: path.to_path_buf(),
                });
            }
            Err(e) => {
                return Err(StoreError::Io {
                    path: path.to_path_buf(),
                    source: e,
                });
            }
        }
        if !path.join(META).join(MARKER).is_file() {
            return Err(StoreError::NotADataset {
                path: path.to_path_buf(),
            });
        }
        Ok(Dataset {
            root: path.to_path_buf(),
        })
    }

    /// Opens an existing dataset to read it. A commit that a killed writer left half done
    /// (its snapshot published, its table folders not yet swapped in) is finished first when
    /// no writer holds the lock and the folder is writable, so that the table folders, which
    /// DuckDB and polars read by glob, hold the latest snapshot's files; otherwise (a writer
    /// is running, a read-only file system) nothing is touched and the next writer finishes
    /// it. What was done is printed to stderr.
    pub fn open_for_reading(path: &Path) -> Result<Dataset> {
        let ds = Dataset::open(path)?;
        // The lock only when there is something to finish: a reader that took it on every
        // read would turn away a `run` started at that moment.
        if ds.unfinished_commit().unwrap_or(false)
            && let Ok(lock) = ds.lock()
        {
            for action in ds.finish_commits(&lock).unwrap_or_default() {
                eprintln!("{}: {action}", path.display());
            }
        }
        Ok(ds)
    }

    /// Opens a dataset, creating it if `path` does not exist or is an empty directory.
    pub fn open_or_create(path: &Path) -> Result<Dataset> {
        match fs::metadata(path) {
            Ok(m) if m.is_file() => Err(StoreError::PathIsFile {
                path: path.to_path_buf(),
            }),
            Ok(_) if path.join(META).join(MARKER).is_file() => Dataset::open(path),
            Ok(_) => {
                let empty = fs::read_dir(path)
                    .map_err(StoreError::io(path))?
                    .next()
                    .is_none();
                if !empty {
                    return Err(StoreError::NotADataset {
                        path: path.to_path_buf(),
                    });
                }
                Dataset::init(path)
            }
            Err(_) => Dataset::init(path),
        }
    }

    fn init(path: &Path) -> Result<Dataset> {
        let meta = path.join(META);
        create_dirs(&meta.join("snapshots"))?;
        create_dirs(&meta.join("runs"))?;
        let lock = meta.join("lock");
        if !lock.exists() {
            File::create(&lock).map_err(StoreError::io(&lock))?;
        }
        let marker = serde_json::json!({
            "format": "multigrasp-dataset",
            "version": 1,
            "created": now_rfc3339(),
        });
        let text = serde_json::to_string_pretty(&marker).expect("json") + "\n";
        create_exclusive(&meta.join(MARKER), text.as_bytes())?;
        sync_dir(path)?;
        Ok(Dataset {
            root: path.to_path_buf(),
        })
    }

    /// The dataset directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `_meta/`.
    pub fn meta_dir(&self) -> PathBuf {
        self.root.join(META)
    }

    /// `_meta/runs/`.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join(META).join("runs")
    }

    /// `_meta/staging/<stage_key>/`: shard files and manifest fragments of a stage.
    pub fn staging_dir(&self, stage_key: &str) -> PathBuf {
        self.root.join(META).join("staging").join(stage_key)
    }

    fn snapshots_dir(&self) -> PathBuf {
        self.root.join(META).join("snapshots")
    }

    /// The numbers of all snapshots, ascending.
    pub fn snapshot_ids(&self) -> Result<Vec<u64>> {
        let dir = self.snapshots_dir();
        let mut ids = Vec::new();
        for entry in fs::read_dir(&dir).map_err(StoreError::io(&dir))? {
            let entry = entry.map_err(StoreError::io(&dir))?;
            let name = entry.file_name();
            let name = name.to_string_lossy();
            if let Some(stem) = name.strip_suffix(".json")
                && stem.len() == 8
                && let Ok(id) = stem.parse::<u64>()
            {
                ids.push(id);
            }
        }
        ids.sort_unstable();
        Ok(ids)
    }

    /// Reads snapshot `id` (0 is the empty dataset).
    pub fn snapshot(&self, id: u64) -> Result<Snapshot> {
        if id == 0 {
            return Ok(Snapshot::empty());
        }
        let path = self.snapshots_dir().join(Snapshot::file_name(id));
        let text = fs::read_to_string(&path).map_err(StoreError::io(&path))?;
        let snap: Snapshot =
            serde_json::from_str(&text).map_err(|e| StoreError::CorruptSnapshot {
                path: path.clone(),
                message: e.to_string(),
            })?;
        if snap.id != id {
            return Err(StoreError::CorruptSnapshot {
                path,
                message: format!("file says it is snapshot {}", snap.id),
            });
        }
        Ok(snap)
    }

    /// The latest snapshot (the empty one if nothing was committed yet).
    pub fn latest(&self) -> Result<Snapshot> {
        let id = self.snapshot_ids()?.last().copied().unwrap_or(0);
        self.snapshot(id)
    }

    /// Takes the writer lock, or says who holds it.
    pub fn lock(&self) -> Result<WriterLock> {
        let path = self.root.join(META).join("lock");
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(StoreError::io(&path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let field = |name: &str| {
                    text.lines()
                        .find_map(|l| l.strip_prefix(name).map(|v| v.trim().to_string()))
                };
                return Err(StoreError::Locked {
                    dataset: self.root.clone(),
                    pid: field("pid ").and_then(|p| p.parse().ok()).unwrap_or(0),
                    since: field("since ").unwrap_or_else(|| "an unknown time".into()),
                });
            }
            Err(fs::TryLockError::Error(e)) => return Err(StoreError::Io { path, source: e }),
        }
        let holder = format!("pid {}\nsince {}\n", std::process::id(), now_rfc3339());
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(holder.as_bytes()))
            .map_err(StoreError::io(&path))?;
        Ok(WriterLock {
            file,
            dataset: self.root.clone(),
        })
    }

    /// Publishes one stage's output as snapshot N+1 and swaps its table folders in.
    ///
    /// Tables the stage wrote before but no longer writes leave the snapshot; a table
    /// folder another stage owned changes owner. Replaced folders are kept under
    /// `_meta/replaced/<N+1>/`.
    pub fn commit_stage(
        &self,
        _lock: &WriterLock,
        stage_id: &str,
        mut record: StageRecord,
        tables: Vec<TableCommit>,
        run_id: Option<&str>,
    ) -> Result<Snapshot> {
        let base = self.latest()?;
        let id = base.id + 1;
        let mut next = base.clone();
        next.format = Snapshot::FORMAT;
        next.id = id;
        next.parent = Some(base.id);
        next.created = now_rfc3339();
        next.writer = format!("multigrasp {}", env!("CARGO_PKG_VERSION"));
        next.run_id = run_id.map(str::to_string);
        next.message = format!("stage {stage_id} ({})", record.kind);

        let new_dirs: BTreeSet<&str> = tables.iter().map(|t| t.dir.as_str()).collect();
        let mut dropped: Vec<String> = Vec::new();
        if let Some(old) = base.stages.get(stage_id) {
            for dir in &old.outputs {
                if !new_dirs.contains(dir.as_str()) {
                    next.tables.remove(dir);
                    dropped.push(dir.clone());
                }
            }
        }
        // A folder another stage wrote changes hands: that stage no longer owns it.
        for (other_id, other) in next.stages.iter_mut() {
            if other_id != stage_id {
                other.outputs.retain(|d| !new_dirs.contains(d.as_str()));
            }
        }
        next.stages
            .retain(|other_id, s| other_id == stage_id || !s.outputs.is_empty());
        for t in &tables {
            let mut entry = t.entry.clone();
            entry.committed_in = id;
            next.tables.insert(t.dir.clone(), entry);
        }
        record.committed_in = id;
        record.outputs = tables.iter().map(|t| t.dir.clone()).collect();
        next.stages.insert(stage_id.to_string(), record);

        let text = serde_json::to_string_pretty(&next).expect("snapshot serialises") + "\n";
        let path = self.snapshots_dir().join(Snapshot::file_name(id));
        if !create_exclusive(&path, text.as_bytes())? {
            return Err(StoreError::SnapshotRace {
                dataset: self.root.clone(),
                id,
            });
        }
        // Committed. What follows is roll-forward work that `recover` repeats after a crash.
        for t in &tables {
            self.swap_in(&t.staged, &t.dir, id)?;
        }
        for dir in dropped {
            self.retire(&dir, id)?;
        }
        Ok(next)
    }

    /// Makes `staged` the live folder `dir`, moving the previous one to `_meta/replaced/`.
    fn swap_in(&self, staged: &Path, dir: &str, snapshot: u64) -> Result<()> {
        let live = self.root.join(dir);
        if live.is_dir() {
            exchange_dirs(staged, &live)?;
            let keep = self.replaced_dir(snapshot, dir);
            create_dirs(keep.parent().expect("has parent"))?;
            fs::rename(staged, &keep).map_err(StoreError::io(staged))?;
        } else {
            create_dirs(live.parent().expect("has parent"))?;
            fs::rename(staged, &live).map_err(StoreError::io(staged))?;
        }
        sync_dir(live.parent().expect("has parent"))
    }

    /// Moves a live folder that left the snapshot to `_meta/replaced/`.
    fn retire(&self, dir: &str, snapshot: u64) -> Result<()> {
        let live = self.root.join(dir);
        if live.is_dir() {
            let keep = self.replaced_dir(snapshot, dir);
            create_dirs(keep.parent().expect("has parent"))?;
            fs::rename(&live, &keep).map_err(StoreError::io(&live))?;
        }
        Ok(())
    }

    fn replaced_dir(&self, snapshot: u64, dir: &str) -> PathBuf {
        let mut keep = self
            .root
            .join(META)
            .join("replaced")
            .join(format!("{snapshot:08}"))
            .join(dir);
        // Never overwrite something kept earlier (a second recovery of the same snapshot).
        let mut n = 1;
        while keep.exists() {
            keep = self
                .root
                .join(META)
                .join("replaced")
                .join(format!("{snapshot:08}.{n}"))
                .join(dir);
            n += 1;
        }
        keep
    }

    /// Whether table folder `dir` holds exactly the files of `entry`.
    fn folder_matches(&self, dir: &str, entry: &TableEntry) -> Result<bool> {
        let want: BTreeSet<String> = entry.files.iter().map(|f| f.path.clone()).collect();
        Ok(self.parquet_files_under(dir)? == want)
    }

    /// Whether some table folder does not hold its latest snapshot's files (a commit cut off
    /// before its swap, or files moved by hand): what [`Dataset::finish_commits`] looks at.
    fn unfinished_commit(&self) -> Result<bool> {
        let snap = self.latest()?;
        for (dir, entry) in &snap.tables {
            if !self.folder_matches(dir, entry)? {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Finishes the swaps of a commit interrupted after its snapshot was published: the
    /// first part of [`Dataset::recover`], which moves nothing else.
    pub fn finish_commits(&self, _lock: &WriterLock) -> Result<Vec<String>> {
        let snap = self.latest()?;
        let mut actions = Vec::new();
        for (dir, entry) in &snap.tables {
            if self.folder_matches(dir, entry)? {
                continue;
            }
            let staged = self.staging_dir(&entry.key).join("out").join(dir);
            let staged_has_all = entry.files.iter().all(|f| {
                let name = Path::new(&f.path).file_name().unwrap_or_default();
                staged.join(name).is_file()
            });
            if staged_has_all {
                self.swap_in(&staged, dir, snap.id)?;
                actions.push(format!("finished committing {dir} (snapshot {})", snap.id));
            }
        }
        Ok(actions)
    }

    /// Brings the table folders in line with the latest snapshot after a crash: finishes
    /// interrupted swaps from staging and moves unlisted Parquet files out of the table
    /// folders (into `_meta/replaced/`). Returns what it did, one line per action.
    pub fn recover(&self, lock: &WriterLock) -> Result<Vec<String>> {
        let mut actions = self.finish_commits(lock)?;
        let snap = self.latest()?;
        // Anything still in a table folder that the snapshot does not list is moved aside.
        let listed: BTreeSet<&str> = snap
            .tables
            .values()
            .flat_map(|t| t.files.iter().map(|f| f.path.as_str()))
            .collect();
        for rel in self.all_table_parquet_files()? {
            if !listed.contains(rel.as_str()) {
                let from = self.root.join(&rel);
                let to = self.replaced_dir(snap.id, "unlisted").join(&rel);
                create_dirs(to.parent().expect("has parent"))?;
                fs::rename(&from, &to).map_err(StoreError::io(&from))?;
                actions.push(format!("moved unlisted {rel} to {}", self.rel(&to)));
            }
        }
        // Staging of committed stages holds only leftovers of finished swaps.
        for entry in snap.tables.values() {
            let dir = self.staging_dir(&entry.key);
            if dir.is_dir() {
                self.drain_committed_staging(&dir, snap.id)?;
            }
        }
        Ok(actions)
    }

    fn drain_committed_staging(&self, staging: &Path, snapshot: u64) -> Result<()> {
        let out = staging.join("out");
        let leftovers = if out.is_dir() {
            walk_files(&out)?
                .into_iter()
                .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
                .collect()
        } else {
            Vec::new()
        };
        for file in leftovers {
            let rel = file.strip_prefix(&out).expect("under out");
            let to = self.replaced_dir(snapshot, "staging-leftovers").join(rel);
            create_dirs(to.parent().expect("has parent"))?;
            fs::rename(&file, &to).map_err(StoreError::io(&file))?;
        }
        fs::remove_dir_all(staging).map_err(StoreError::io(staging))
    }

    /// Removes temporary files that dead writers left in a staging folder.
    pub fn clean_staging(&self, stage_key: &str) -> Result<usize> {
        let dir = self.staging_dir(stage_key);
        if !dir.is_dir() {
            return Ok(0);
        }
        let mut removed = 0;
        for file in walk_files(&dir)? {
            let name = file.file_name().unwrap_or_default().to_string_lossy();
            if let Some(pid) = name
                .rsplit_once(".tmp-")
                .and_then(|(_, p)| p.parse::<u32>().ok())
                && !process_alive(pid)
            {
                fs::remove_file(&file).map_err(StoreError::io(&file))?;
                removed += 1;
            }
        }
        Ok(removed)
    }

    /// Parquet files currently in a table folder, as dataset-relative paths.
    fn parquet_files_under(&self, dir: &str) -> Result<BTreeSet<String>> {
        let abs = self.root.join(dir);
        if !abs.is_dir() {
            return Ok(BTreeSet::new());
        }
        Ok(walk_files(&abs)?
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
            .map(|p| self.rel(&p))
            .collect())
    }

    /// Every Parquet file outside `_meta/`, as dataset-relative paths.
    fn all_table_parquet_files(&self) -> Result<Vec<String>> {
        let mut out = Vec::new();
        for entry in fs::read_dir(&self.root).map_err(StoreError::io(&self.root))? {
            let entry = entry.map_err(StoreError::io(&self.root))?;
            if entry.file_name() == META || !entry.path().is_dir() {
                continue;
            }
            for p in walk_files(&entry.path())? {
                if p.extension().is_some_and(|e| e == "parquet") {
                    out.push(self.rel(&p));
                }
            }
        }
        out.sort();
        Ok(out)
    }

    /// A path relative to the dataset root with `/` separators.
    pub fn rel(&self, path: &Path) -> String {
        let rel = path.strip_prefix(&self.root).unwrap_or(path);
        rel.components()
            .map(|c| c.as_os_str().to_string_lossy())
            .collect::<Vec<_>>()
            .join("/")
    }

    /// Cheap checks of committed files before they are read: present, of the committed
    /// size, ending in the Parquet magic. Names the first bad file.
    pub fn check_files_quick<'a>(
        &self,
        entries: impl IntoIterator<Item = &'a TableEntry>,
    ) -> Result<()> {
        for entry in entries {
            for f in &entry.files {
                let path = self.root.join(&f.path);
                let meta = fs::metadata(&path).map_err(|_| StoreError::CorruptTable {
                    path: path.clone(),
                    table: entry.table.clone(),
                    stage: entry.stage.clone(),
                    message: format!("missing (committed in snapshot {})", entry.committed_in),
                })?;
                if meta.len() != f.bytes {
                    return Err(StoreError::CorruptTable {
                        path,
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                        message: format!(
                            "{} bytes on disk, committed with {} (truncated or changed)",
                            meta.len(),
                            f.bytes
                        ),
                    });
                }
                let mut tail = [0u8; 4];
                let mut file = File::open(&path).map_err(StoreError::io(&path))?;
                let magic_ok = f.bytes >= 12
                    && file.seek(SeekFrom::End(-4)).is_ok()
                    && file.read_exact(&mut tail).is_ok()
                    && &tail == b"PAR1";
                if !magic_ok {
                    return Err(StoreError::CorruptTable {
                        path,
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                        message: "does not end in the Parquet footer magic".into(),
                    });
                }
                // Touched since the commit: worth a rehash before anyone reads it.
                if f.mtime_ns.is_some() && mtime_ns(&path) != f.mtime_ns {
                    let (hash, _) = hash_file(&path)?;
                    if hash != f.blake3 {
                        return Err(StoreError::CorruptTable {
                            path,
                            table: entry.table.clone(),
                            stage: entry.stage.clone(),
                            message: "modified since it was committed (contents differ from the committed hash)".into(),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Rehashes committed files of some tables; names the first that differs.
    pub fn check_files_full<'a>(
        &self,
        entries: impl IntoIterator<Item = &'a TableEntry>,
    ) -> Result<()> {
        let entries: Vec<&TableEntry> = entries.into_iter().collect();
        self.check_files_quick(entries.iter().copied())?;
        for entry in entries {
            for f in &entry.files {
                let path = self.root.join(&f.path);
                let (hash, _) = hash_file(&path)?;
                if hash != f.blake3 {
                    return Err(StoreError::CorruptTable {
                        path,
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                        message: "contents differ from the committed hash".into(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Rehashes every file of the latest snapshot and looks for unlisted files.
    pub fn verify(&self) -> Result<VerifyReport> {
        let snap = self.latest()?;
        let mut problems = Vec::new();
        let mut files = 0;
        let mut bytes = 0;
        for entry in snap.tables.values() {
            for f in &entry.files {
                let path = self.root.join(&f.path);
                let Ok(meta) = fs::metadata(&path) else {
                    problems.push(Problem::Missing {
                        path: f.path.clone(),
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                    });
                    continue;
                };
                if meta.len() != f.bytes {
                    problems.push(Problem::Size {
                        path: f.path.clone(),
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                        expected: f.bytes,
                        actual: meta.len(),
                    });
                    continue;
                }
                let (hash, len) = hash_file(&path)?;
                files += 1;
                bytes += len;
                if hash != f.blake3 {
                    problems.push(Problem::Hash {
                        path: f.path.clone(),
                        table: entry.table.clone(),
                        stage: entry.stage.clone(),
                    });
                }
            }
        }
        let listed: BTreeSet<&str> = snap
            .tables
            .values()
            .flat_map(|t| t.files.iter().map(|f| f.path.as_str()))
            .collect();
        for rel in self.all_table_parquet_files()? {
            if !listed.contains(rel.as_str()) {
                problems.push(Problem::Unlisted { path: rel });
            }
        }
        problems.sort_by(|a, b| problem_path(a).cmp(problem_path(b)));
        Ok(VerifyReport {
            snapshot: snap.id,
            files,
            bytes,
            tables: snap.tables.len(),
            problems,
        })
    }

    /// Row counts and file lists of the latest snapshot, by table folder.
    pub fn table_files(&self, snap: &Snapshot) -> BTreeMap<String, Vec<(PathBuf, u64)>> {
        snap.tables
            .iter()
            .map(|(dir, t)| {
                (
                    dir.clone(),
                    t.files
                        .iter()
                        .map(|f| (self.root.join(&f.path), f.rows))
                        .collect(),
                )
            })
            .collect()
    }
}

fn problem_path(p: &Problem) -> &str {
    match p {
        Problem::Missing { path, .. }
        | Problem::Size { path, .. }
        | Problem::Hash { path, .. }
        | Problem::Unlisted { path } => path,
    }
}

/// All files under a directory, recursively, sorted.
fn walk_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in fs::read_dir(&d).map_err(StoreError::io(&d))? {
            let entry = entry.map_err(StoreError::io(&d))?;
            let ty = entry.file_type().map_err(StoreError::io(entry.path()))?;
            if ty.is_dir() {
                stack.push(entry.path());
            } else if ty.is_file() {
                out.push(entry.path());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// A file's modification time in nanoseconds since the epoch.
pub fn mtime_ns(path: &Path) -> Option<u64> {
    let t = fs::metadata(path).ok()?.modified().ok()?;
    Some(t.duration_since(std::time::UNIX_EPOCH).ok()?.as_nanos() as u64)
}

/// Whether a process with this id exists (on Linux, through `/proc`).
pub fn process_alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    if cfg!(target_os = "linux") {
        Path::new(&format!("/proc/{pid}")).exists()
    } else {
        true
    }
}
