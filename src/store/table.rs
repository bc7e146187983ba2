//! Parquet files of a table: the writer (arrow-rs, schema-checked, hashed while written)
//! and readers for stages.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::BufWriter;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::{DataType, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use super::hash::HashingWriter;
use super::{Result, StoreError, TableSchema};

/// Rows per Parquet row group: small enough for parallel scans, large enough for
/// good compression.
const ROW_GROUP_ROWS: usize = 64 * 1024;

/// A file that a [`TableWriter`] finished.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenFile {
    /// Where the file is.
    pub path: PathBuf,
    /// Rows in it.
    pub rows: u64,
    /// Size in bytes.
    pub bytes: u64,
    /// Hex BLAKE3 of its bytes.
    pub blake3: String,
}

type Sink = HashingWriter<BufWriter<File>>;

/// Writes one Parquet file of a table. Every batch is checked against the table schema;
/// the file appears under its final name only once it is complete and synced.
pub struct TableWriter {
    table: String,
    schema: Arc<TableSchema>,
    metadata: Vec<KeyValue>,
    tmp_path: PathBuf,
    final_path: PathBuf,
    writer: Option<ArrowWriter<Sink>>,
    vec_lens: BTreeMap<String, usize>,
    rows: u64,
}

impl TableWriter {
    /// Prepares a writer for `path`; nothing is created until the first batch or
    /// [`TableWriter::finish`]. `metadata` becomes the file's key-value metadata, with the
    /// schema name and version added.
    pub fn new(
        path: &Path,
        table: &str,
        schema: Arc<TableSchema>,
        metadata: BTreeMap<String, String>,
    ) -> TableWriter {
        let mut kv: Vec<KeyValue> = vec![
            KeyValue::new("schema".to_string(), schema.name.clone()),
            KeyValue::new("schema_version".to_string(), schema.version.to_string()),
            KeyValue::new("table".to_string(), table.to_string()),
        ];
        kv.extend(metadata.into_iter().map(|(k, v)| KeyValue::new(k, v)));
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        TableWriter {
            table: table.to_string(),
            schema,
            metadata: kv,
            tmp_path: path.with_file_name(format!(".{name}.tmp-{}", std::process::id())),
            final_path: path.to_path_buf(),
            writer: None,
            vec_lens: BTreeMap::new(),
            rows: 0,
        }
    }

    /// Sets the length of a `float32[*]` column, for files that may have no rows.
    pub fn set_vector_len(&mut self, column: &str, len: usize) {
        self.vec_lens.insert(column.to_string(), len);
    }

    /// The table this writer belongs to.
    pub fn table(&self) -> &str {
        &self.table
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Appends a batch.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.schema
            .check_batch(batch)
            .map_err(|mismatch| StoreError::SchemaMismatch {
                table: self.table.clone(),
                schema: self.schema.name.clone(),
                mismatch,
            })?;
        if self.writer.is_none() {
            let schema = batch.schema();
            self.open(schema)?;
        }
        let writer = self.writer.as_mut().expect("opened above");
        writer.write(batch).map_err(|e| StoreError::Parquet {
            path: self.tmp_path.clone(),
            message: e.to_string(),
        })?;
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    fn open(&mut self, schema: Arc<Schema>) -> Result<()> {
        if let Some(dir) = self.tmp_path.parent() {
            fs::create_dir_all(dir).map_err(StoreError::io(dir))?;
        }
        let file = File::create(&self.tmp_path).map_err(StoreError::io(&self.tmp_path))?;
        let sink = HashingWriter::new(BufWriter::with_capacity(1 << 20, file));
        let props = writer_properties(&schema, self.metadata.clone());
        let writer =
            ArrowWriter::try_new(sink, schema, Some(props)).map_err(|e| StoreError::Parquet {
                path: self.tmp_path.clone(),
                message: e.to_string(),
            })?;
        self.writer = Some(writer);
        Ok(())
    }

    /// Completes the file: footer, fsync, rename to the final name.
    pub fn finish(mut self) -> Result<WrittenFile> {
        if self.writer.is_none() {
            let schema = Arc::new(self.schema.arrow_schema(&self.vec_lens));
            self.open(schema)?;
        }
        let writer = self.writer.take().expect("opened above");
        let sink = writer.into_inner().map_err(|e| StoreError::Parquet {
            path: self.tmp_path.clone(),
            message: e.to_string(),
        })?;
        let (blake3, bytes) = sink.digest();
        let file = sink.into_inner().into_inner().map_err(|e| StoreError::Io {
            path: self.tmp_path.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(StoreError::io(&self.tmp_path))?;
        drop(file);
        fs::rename(&self.tmp_path, &self.final_path).map_err(StoreError::io(&self.final_path))?;
        Ok(WrittenFile {
            path: self.final_path.clone(),
            rows: self.rows,
            bytes,
            blake3,
        })
    }
}

impl Drop for TableWriter {
    fn drop(&mut self) {
        if self.writer.is_some() {
            // Abandoned (an error or a panic in the stage): leave no temporary file behind.
            let _ = fs::remove_file(&self.tmp_path);
        }
    }
}

/// Encoding choices: vectors of floats are written plain (dictionaries do not help
/// random-looking floats and cost time), strings get dictionaries, everything zstd level 1.
fn writer_properties(schema: &Schema, metadata: Vec<KeyValue>) -> WriterProperties {
    let mut b = WriterProperties::builder()
        .set_created_by(format!("multigrasp {}", env!("CARGO_PKG_VERSION")))
        .set_key_value_metadata(Some(metadata))
        .set_max_row_group_row_count(Some(ROW_GROUP_ROWS))
        .set_compression(Compression::ZSTD(
            ZstdLevel::try_new(1).expect("valid level"),
        ))
        .set_dictionary_enabled(false)
        .set_statistics_enabled(EnabledStatistics::Chunk);
    for field in schema.fields() {
        match field.data_type() {
            DataType::Utf8 => {
                b = b.set_column_dictionary_enabled(ColumnPath::from(field.name().as_str()), true);
            }
            DataType::FixedSizeList(..) => {
                // Vectors: no statistics (min/max of a vector's elements filter nothing) and
                // no compression (float noise does not compress, and zstd would cost time).
                let path = ColumnPath::new(vec![
                    field.name().to_string(),
                    "list".to_string(),
                    "item".to_string(),
                ]);
                b = b
                    .set_column_statistics_enabled(path.clone(), EnabledStatistics::None)
                    .set_column_compression(path, Compression::UNCOMPRESSED);
            }
            _ => {}
        }
    }
    b.build()
}

/// Key-value metadata and row count of a Parquet file, from its footer.
#[derive(Debug, Clone)]
pub struct FileMetadata {
    /// Rows in the file.
    pub rows: u64,
    /// Key-value metadata.
    pub kv: BTreeMap<String, String>,
}

/// Reads the footer of a Parquet file.
pub fn read_file_metadata(path: &Path) -> Result<FileMetadata> {
    let file = File::open(path).map_err(StoreError::io(path))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| StoreError::CorruptFile {
            path: path.to_path_buf(),
            message: format!("not a readable Parquet file: {e}"),
        })?;
    let meta = builder.metadata().file_metadata();
    let kv = meta
        .key_value_metadata()
        .map(|kvs| {
            kvs.iter()
                .map(|kv| (kv.key.clone(), kv.value.clone().unwrap_or_default()))
                .collect()
        })
        .unwrap_or_default();
    Ok(FileMetadata {
        rows: meta.num_rows() as u64,
        kv,
    })
}

/// Reads rows `range` (global row numbers across the files, in order) of a list of
/// Parquet files with known row counts; `None` reads everything.
pub fn read_parquet_files(
    files: &[(PathBuf, u64)],
    range: Option<Range<u64>>,
) -> Result<Vec<RecordBatch>> {
    read_files(files, range, None)
}

/// [`read_parquet_files`], every batch checked against `schema`: a file that lacks a
/// column, has one of another type, or nulls where the schema forbids them is named with
/// the column (what a stage reads, so that no stage meets a column it cannot decode).
pub fn read_parquet_files_checked(
    files: &[(PathBuf, u64)],
    range: Option<Range<u64>>,
    schema: &TableSchema,
) -> Result<Vec<RecordBatch>> {
    read_files(files, range, Some(schema))
}

fn read_files(
    files: &[(PathBuf, u64)],
    range: Option<Range<u64>>,
    schema: Option<&TableSchema>,
) -> Result<Vec<RecordBatch>> {
    let total: u64 = files.iter().map(|(_, n)| n).sum();
    let range = range.unwrap_or(0..total);
    let mut batches = Vec::new();
    let mut start = 0u64;
    for (path, rows) in files {
        let file_range = start..start + rows;
        start += rows;
        let lo = range.start.max(file_range.start);
        let hi = range.end.min(file_range.end);
        if lo >= hi {
            continue;
        }
        let bad = |e: &dyn std::fmt::Display| StoreError::CorruptFile {
            path: path.clone(),
            message: format!("cannot read Parquet: {e}"),
        };
        let file = File::open(path).map_err(StoreError::io(path))?;
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| bad(&e))?
            .with_batch_size(16 * 1024)
            .with_offset((lo - file_range.start) as usize)
            .with_limit((hi - lo) as usize)
            .build()
            .map_err(|e| bad(&e))?;
        for batch in reader {
            let batch = batch.map_err(|e| bad(&e))?;
            if let Some(schema) = schema {
                schema
                    .check_batch(&batch)
                    .map_err(|e| StoreError::Parquet {
                        path: path.clone(),
                        message: format!("does not match schema {}: {e}", schema.name),
                    })?;
            }
            batches.push(batch);
        }
    }
    Ok(batches)
}

/// A `FixedSizeList<Float32, len>` column from row-major values (`values.len()` must be a
/// multiple of `len`).
pub fn vector_column(values: Vec<f32>, len: usize) -> arrow_array::FixedSizeListArray {
    assert!(
        len > 0 && values.len().is_multiple_of(len),
        "values must fill whole vectors"
    );
    arrow_array::FixedSizeListArray::new(
        Arc::new(super::schema::vector_item_field()),
        len as i32,
        Arc::new(arrow_array::Float32Array::from(values)),
        None,
    )
}

/// A `FixedSizeList<UInt64, len>` column from row-major values.
pub fn uint64_vector_column(values: Vec<u64>, len: usize) -> arrow_array::FixedSizeListArray {
    assert!(
        len > 0 && values.len().is_multiple_of(len),
        "values must fill whole vectors"
    );
    arrow_array::FixedSizeListArray::new(
        Arc::new(super::schema::item_field(DataType::UInt64)),
        len as i32,
        Arc::new(arrow_array::UInt64Array::from(values)),
        None,
    )
}

/// A `FixedSizeList<Int32, len>` column from row-major values.
pub fn int32_vector_column(values: Vec<i32>, len: usize) -> arrow_array::FixedSizeListArray {
    assert!(
        len > 0 && values.len().is_multiple_of(len),
        "values must fill whole vectors"
    );
    arrow_array::FixedSizeListArray::new(
        Arc::new(super::schema::item_field(DataType::Int32)),
        len as i32,
        Arc::new(arrow_array::Int32Array::from(values)),
        None,
    )
}
