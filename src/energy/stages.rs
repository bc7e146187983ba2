//! The adapter between the energy and tables: no stage kind of its own, the energy columns
//! every grasps-shaped table carries (`energy` to `contact_mm`), written by synthesis,
//! perturbation, refinement and generation alike. The only file of `energy` that knows
//! about tables.

use std::sync::Arc;

use arrow_array::{ArrayRef, Float32Array};

use super::evaluator::Terms;
use crate::object::MAX_OBJECTS;
use crate::store::vector_column;

/// The energy columns of a grasps table (`energy` to `contact_mm`, in schema order) for
/// grasps with these terms and object counts.
pub fn term_columns(terms: &[(Terms, usize)]) -> Vec<ArrayRef> {
    let f32s = |f: &dyn Fn(&Terms, usize) -> f64| -> ArrayRef {
        Arc::new(Float32Array::from(
            terms
                .iter()
                .map(|(t, n)| f(t, *n) as f32)
                .collect::<Vec<_>>(),
        ))
    };
    vec![
        f32s(&|t, _| t.total),
        f32s(&|t, n| t.fc_max(n)),
        Arc::new(vector_column(
            terms
                .iter()
                .flat_map(|(t, _)| t.fc.map(|v| v as f32))
                .collect(),
            MAX_OBJECTS,
        )),
        f32s(&|t, _| t.dis_m),
        f32s(&|t, _| t.pen_hand_m + t.pen_object_m),
        f32s(&|t, _| t.table_m),
        f32s(&|t, _| t.spen_m),
        f32s(&|t, _| t.joints_rad),
        f32s(&|t, _| t.max_pen_m * 1000.0),
        f32s(&|t, _| t.max_table_m * 1000.0),
        f32s(&|t, _| t.contact_mean_m * 1000.0),
    ]
}
