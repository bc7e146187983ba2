//! Stage kind `filter`: the acceptance verdict, with thresholds as parameters, so changing
//! a threshold does not rerun synthesis. With input `metrics` (a metrics table of the same
//! grasps) and `min_q1`, a grasp must also reach force closure as the metrics measure it.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, RecordBatch, StringArray, UInt64Array,
};

use super::super::filter::{Measures, Thresholds};
use crate::pipeline::{InputSlot, OutputDecl, ParamError, ShardContext, Stage, StageError, column};
use crate::store::SchemaSet;

/// The filter's measures of each row of a grasps batch, from its stored (float32) columns:
/// what stage `filter` judges, and `synthesize` counts towards a target.
pub(super) fn row_measures(b: &RecordBatch) -> Result<Vec<Measures>, StageError> {
    let f32col = |name: &str| -> Result<Float32Array, StageError> {
        b.column_by_name(name)
            .and_then(|c| c.as_any().downcast_ref::<Float32Array>().cloned())
            .ok_or_else(|| StageError::column("grasps", name, "Float32"))
    };
    let (fc, contact, pen, table, spen, joints) = (
        f32col("e_fc")?,
        f32col("contact_mm")?,
        f32col("pen_mm")?,
        f32col("table_mm")?,
        f32col("e_spen")?,
        f32col("e_joints")?,
    );
    Ok((0..b.num_rows())
        .map(|i| Measures {
            fc_max: f64::from(fc.value(i)),
            contact_mm: f64::from(contact.value(i)),
            pen_mm: f64::from(pen.value(i)),
            table_mm: f64::from(table.value(i)),
            spen_mm: f64::from(spen.value(i)) * 1000.0,
            joints: f64::from(joints.value(i)),
            q1: None,
        })
        .collect())
}

/// Every grasp's Q1 (the least over its objects; NaN where it could not be measured) from
/// input `metrics`.
fn q1_by_grasp(ctx: &ShardContext<'_>) -> Result<HashMap<u64, f64>, StageError> {
    let mut out = HashMap::new();
    for b in ctx.input("metrics")?.read_all()? {
        let ids = column::<UInt64Array>(&b, "grasp_id")?;
        let q1 = column::<Float32Array>(&b, "q1")?;
        for i in 0..b.num_rows() {
            let v = if q1.is_null(i) {
                f64::NAN
            } else {
                f64::from(q1.value(i))
            };
            out.insert(ids.value(i), v);
        }
    }
    Ok(out)
}

/// Stage kind `filter`.
pub struct FilterStage;

impl Stage for FilterStage {
    type Params = Thresholds;
    const KIND: &'static str = "filter";
    // 2: reject_reason is the criterion's name alone (was "fc 0.734 > 0.25").
    const CODE_VERSION: u32 = 2;
    const ABOUT: &'static str = "marks grasps accepted or rejected by thresholds on their energy terms (and, with a metrics input and min_q1, on Q1)";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![
            InputSlot {
                name: "grasps",
                schema: Some("grasps"),
                required: true,
            },
            InputSlot::optional("metrics", "metrics"),
        ]
    }

    fn outputs(&self, _: &Thresholds) -> Vec<OutputDecl> {
        vec![OutputDecl::new("filtered", "filtered_grasps")]
    }

    fn check(&self, p: &Thresholds) -> Result<(), ParamError> {
        p.validate().map_err(|(f, m)| ParamError::new(f, m))
    }

    fn run_shard(&self, p: &Thresholds, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let q1s = match (p.min_q1, ctx.input("metrics").is_ok()) {
            (Some(_), true) => Some(q1_by_grasp(ctx)?),
            (Some(_), false) => {
                return Err(ParamError::new(
                    "min_q1",
                    "judges Q1, which the grasps table does not hold: connect input `metrics` to a metrics stage of these grasps",
                )
                .into());
            }
            (None, _) => None,
        };
        let input = ctx.input("grasps")?;
        let range = ctx.shard.rows_of(input.rows);
        let schema = SchemaSet::builtin()
            .get("filtered_grasps")
            .expect("shipped schema")
            .clone();
        for b in input.read_rows(range)? {
            let mut accepted = Vec::with_capacity(b.num_rows());
            let mut reasons = Vec::with_capacity(b.num_rows());
            let ids = column::<UInt64Array>(&b, "grasp_id")?;
            for (i, mut m) in row_measures(&b)?.into_iter().enumerate() {
                if let Some(q1s) = &q1s {
                    let id = ids.value(i);
                    let q1 = q1s.get(&id).ok_or_else(|| StageError::MissingRow {
                        referrer: "a grasp of input `grasps`".into(),
                        what: "grasp",
                        id,
                        table: "metrics",
                    })?;
                    m.q1 = Some(*q1);
                }
                let r = p.judge(&m);
                accepted.push(r.is_none());
                reasons.push(r.map_or("", |c| c.name()));
            }
            // The grasps columns of the input (a derived table's own columns are left out),
            // then the verdict.
            let mut cols: Vec<ArrayRef> = Vec::with_capacity(schema.columns.len());
            let mut fields: Vec<arrow_schema::FieldRef> = Vec::with_capacity(cols.capacity());
            for c in &schema.columns[..schema.columns.len() - 2] {
                let (i, f) = b
                    .schema()
                    .column_with_name(&c.name)
                    .map(|(i, f)| (i, f.clone()))
                    .ok_or_else(|| StageError::column("grasps", &c.name, &c.ty.to_string()))?;
                cols.push(b.column(i).clone());
                fields.push(Arc::new(f));
            }
            cols.push(Arc::new(BooleanArray::from(accepted)));
            cols.push(Arc::new(StringArray::from(reasons)));
            let extra = schema.arrow_schema(&BTreeMap::new());
            let k = extra.fields().len();
            fields.push(extra.fields()[k - 2].clone());
            fields.push(extra.fields()[k - 1].clone());
            let out = RecordBatch::try_new(Arc::new(arrow_schema::Schema::new(fields)), cols)
                .map_err(StageError::batch("filtered"))?;
            ctx.write("filtered", &out)?;
        }
        Ok(())
    }
}
