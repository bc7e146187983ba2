//! Tensor tables: a trained network stored as a table like any other (hashed, verified,
//! snapshotted, with lineage). One row per fixed-size chunk of each named tensor, with the
//! tensor's shape, the training step and a configuration (JSON) on every row. The
//! generator's checkpoints (schema `generator_model`) and the lifting policy (schema
//! `policy`) share these columns.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_array::{FixedSizeListArray, Int32Array, Int64Array, StringArray};

use super::stage::{StageError, column, f32_vectors};
use crate::store::{SchemaSet, int32_vector_column, vector_column};

/// Values per row (`values` is `float32[1024]`).
pub const TENSOR_CHUNK: usize = 1024;

/// Tensors by path: (shape, values).
pub type TensorMap = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// The rows of a tensor table of schema `schema` for `tensors` (path, shape, values) at
/// `step`, each row carrying `config`.
pub fn tensor_batch(
    schema: &'static str,
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    step: usize,
    config: &str,
) -> Result<RecordBatch, StageError> {
    let (mut name, mut shape, mut chunk, mut values) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (n, s, v) in tensors {
        let mut dims = [0i32; 4];
        for (i, d) in s.iter().enumerate().take(4) {
            dims[i] = *d as i32;
        }
        for (c, piece) in v.chunks(TENSOR_CHUNK).enumerate() {
            name.push(n.clone());
            shape.extend(dims);
            chunk.push(c as i32);
            values.extend_from_slice(piece);
            values.resize(values.len() + TENSOR_CHUNK - piece.len(), 0.0);
        }
    }
    let rows = name.len();
    RecordBatch::try_new(
        SchemaSet::shipped_arrow(schema, &[]),
        vec![
            Arc::new(StringArray::from(name)),
            Arc::new(int32_vector_column(shape, 4)),
            Arc::new(Int32Array::from(chunk)),
            Arc::new(vector_column(values, TENSOR_CHUNK)),
            Arc::new(Int64Array::from(vec![step as i64; rows])),
            Arc::new(StringArray::from(vec![config; rows])),
        ],
    )
    .map_err(StageError::batch(schema))
}

/// One stored chunk of a tensor: its index and values.
type Chunk = (i32, Vec<f32>);

/// A tensor table read back: its configuration (as stored), step and tensors. Truncated,
/// inconsistent or non-finite tensors are refused through `bad` (given a message naming
/// the tensor); `table` names the table in column errors.
pub fn read_tensor_table(
    batches: &[RecordBatch],
    table: &str,
    bad: impl Fn(String) -> StageError,
) -> Result<(String, usize, TensorMap), StageError> {
    let mut config: Option<String> = None;
    let mut step = 0usize;
    let mut parts: BTreeMap<String, (Vec<usize>, Vec<Chunk>)> = BTreeMap::new();
    for b in batches {
        let names = column::<StringArray>(b, "tensor")?;
        let shape_col = column::<FixedSizeListArray>(b, "shape")?;
        let shape = shape_col
            .values()
            .as_any()
            .downcast_ref::<Int32Array>()
            .ok_or_else(|| StageError::column(table, "shape", "FixedSizeList<Int32>"))?
            .values()
            .to_vec();
        let chunks = column::<Int32Array>(b, "chunk")?;
        let (values, len) = f32_vectors(b, table, "values")?;
        let steps = column::<Int64Array>(b, "step")?;
        let configs = column::<StringArray>(b, "config")?;
        if b.num_rows() > 0 && len != TENSOR_CHUNK {
            return Err(bad(format!(
                "values hold {len} numbers per row, expected {TENSOR_CHUNK}"
            )));
        }
        for i in 0..b.num_rows() {
            let c = configs.value(i);
            match &config {
                None => config = Some(c.to_string()),
                Some(k) if k != c => return Err(bad("rows disagree on the model config".into())),
                _ => {}
            }
            step = steps.value(i).max(0) as usize;
            let dims: Vec<usize> = shape[4 * i..4 * i + 4]
                .iter()
                .take_while(|d| **d > 0)
                .map(|d| *d as usize)
                .collect();
            let e = parts
                .entry(names.value(i).to_string())
                .or_insert_with(|| (dims.clone(), Vec::new()));
            if e.0 != dims {
                return Err(bad(format!(
                    "tensor {}: rows disagree on its shape",
                    names.value(i)
                )));
            }
            e.1.push((chunks.value(i), values[len * i..len * (i + 1)].to_vec()));
        }
    }
    let config = config.ok_or_else(|| bad("the table has no rows (no model)".into()))?;
    let mut tensors = BTreeMap::new();
    for (name, (dims, mut pieces)) in parts {
        pieces.sort_by_key(|(c, _)| *c);
        let numel: usize = dims.iter().product();
        let want = numel.div_ceil(TENSOR_CHUNK);
        let ok = pieces.len() == want
            && pieces
                .iter()
                .enumerate()
                .all(|(i, (c, _))| *c as usize == i);
        if !ok {
            return Err(bad(format!(
                "tensor {name} is truncated or has duplicate chunks: {} of {want} chunks",
                pieces.len()
            )));
        }
        let mut v: Vec<f32> = pieces.into_iter().flat_map(|(_, p)| p).collect();
        v.truncate(numel);
        if v.iter().any(|x| !x.is_finite()) {
            return Err(bad(format!(
                "tensor {name} holds values that are not finite"
            )));
        }
        tensors.insert(name, (dims, v));
    }
    Ok((config, step, tensors))
}
