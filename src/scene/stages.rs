//! The adapter between tables and scenes: the scene of a row of a placements table, and
//! the hand states of a grasps table. The only file of `scene` that knows about tables.

use std::collections::{BTreeMap, HashMap};

use arrow_array::RecordBatch;
use arrow_array::{Array, StringArray, UInt64Array};
use nalgebra::{UnitQuaternion, Vector3};

use super::{PlacedBody, Scene};
use crate::hand::{HandError, HandModel};
use crate::object::{PlacementRow, StoredObject};
use crate::pipeline::{InputSlot, StageError, column, f32_vectors};

impl From<HandError> for StageError {
    fn from(e: HandError) -> StageError {
        StageError::area(e)
    }
}

/// A grasps table that does not fit the hand it is read with.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum GraspsError {
    /// The table names another hand than the one it is read with.
    #[error(
        "the grasps of table {table:?} are for hand {table_hand:?}, the stage uses hand {hand:?} (set params.hand to the hand the grasps were made with)"
    )]
    OtherHand {
        /// The grasps table.
        table: String,
        /// The hand in use.
        hand: String,
        /// The hand the table names (its `hand` column).
        table_hand: String,
    },
    /// The table names this hand but was made with a different model of it (an edited URDF
    /// or sidecar, or another version of the built-in hand).
    #[error(
        "the grasps of table {table:?} were made with another model of hand {hand:?} (model hash {table_hash}, the stage's is {hash}): the URDF or its sidecar changed since; rerun synthesis with this hand"
    )]
    EditedHand {
        /// The grasps table.
        table: String,
        /// The hand in use.
        hand: String,
        /// Its content hash.
        hash: String,
        /// The table's `hand_hash`.
        table_hash: String,
    },
    /// The table's joint vectors have another length than the hand's degrees of freedom.
    #[error(
        "the grasps of table {table:?} have {table_dofs} joint values (column q), the hand {hand:?} has {hand_dofs} dofs (set params.hand)"
    )]
    HandMismatch {
        /// The grasps table.
        table: String,
        /// The hand in use.
        hand: String,
        /// Its degrees of freedom.
        hand_dofs: usize,
        /// The length of the table's joint vectors.
        table_dofs: usize,
    },
}

/// The scene of one placement: its objects (compiled from `objects`, the stored definitions
/// by id) posed as placed, `object_points` surface samples each.
pub fn placement_scene(
    placement: u64,
    bodies: &[(u64, UnitQuaternion<f64>, Vector3<f64>)],
    objects: &BTreeMap<u64, StoredObject>,
    object_points: usize,
) -> Result<Scene, StageError> {
    let bodies = bodies
        .iter()
        .map(|(o, q, t)| {
            let m = objects
                .get(o)
                .ok_or_else(|| StageError::MissingRow {
                    referrer: format!("placement {placement}"),
                    what: "object",
                    id: *o,
                    table: "objects",
                })?
                .compile()?;
            Ok(PlacedBody::new(m, *q, *t, object_points))
        })
        .collect::<Result<Vec<_>, StageError>>()?;
    Ok(Scene { bodies })
}

/// The scene of every placement the grasps of `batches` name (`placement_id`), each built
/// once, `object_points` surface samples per object.
pub fn grasp_scenes(
    batches: &[RecordBatch],
    placements: &HashMap<u64, PlacementRow>,
    objects: &BTreeMap<u64, StoredObject>,
    object_points: usize,
) -> Result<HashMap<u64, Scene>, StageError> {
    let mut scenes: HashMap<u64, Scene> = HashMap::new();
    for b in batches {
        let pids = column::<UInt64Array>(b, "placement_id")?;
        for i in 0..b.num_rows() {
            let pid = pids.value(i);
            if scenes.contains_key(&pid) {
                continue;
            }
            let pl = placements.get(&pid).ok_or_else(|| StageError::MissingRow {
                referrer: "a grasp".into(),
                what: "placement",
                id: pid,
                table: "placements",
            })?;
            scenes.insert(
                pid,
                placement_scene(pid, &pl.bodies, objects, object_points)?,
            );
        }
    }
    Ok(scenes)
}

/// The input slots of a stage that reads a grasps table in its scenes: `grasps` (any table
/// with the grasps columns), `placements`, `objects`.
pub fn grasp_scene_inputs() -> Vec<InputSlot> {
    vec![
        InputSlot::required("grasps", "grasps"),
        InputSlot::required("placements", "placements"),
        InputSlot::required("objects", "objects"),
    ]
}

/// The hand states [p, rot6d, q] of a batch of a grasps table, one per row; the joint values
/// must match `hand`'s degrees of freedom, and the table's `hand` column (when it has one)
/// must name `hand`. The table's `wrist_pos` and `wrist_rot` columns
/// hold the pose of the hand's root link (the palm for synthesis), whatever its name.
/// `table` names the table in errors.
pub fn decode_grasp_states(
    b: &RecordBatch,
    hand: &HandModel,
    table: &str,
) -> Result<Vec<Vec<f64>>, StageError> {
    if let Some(names) = b
        .column_by_name("hand")
        .and_then(|c| c.as_any().downcast_ref::<StringArray>())
        && let Some(other) = (0..names.len())
            .map(|i| names.value(i))
            .find(|n| *n != hand.name)
    {
        return Err(StageError::area(GraspsError::OtherHand {
            table: table.to_string(),
            hand: hand.name.clone(),
            table_hand: other.to_string(),
        }));
    }
    if let Some(hashes) = b
        .column_by_name("hand_hash")
        .and_then(|c| c.as_any().downcast_ref::<StringArray>())
    {
        let ours = hand.content_hash();
        if let Some(other) = (0..hashes.len())
            .map(|i| hashes.value(i))
            .find(|h| *h != ours)
        {
            return Err(StageError::area(GraspsError::EditedHand {
                table: table.to_string(),
                hand: hand.name.clone(),
                hash: ours,
                table_hash: other.to_string(),
            }));
        }
    }
    let (pos, pos_len) = f32_vectors(b, table, "wrist_pos")?;
    if pos_len != 3 {
        return Err(StageError::column(
            table,
            "wrist_pos",
            "FixedSizeList<Float32, 3>",
        ));
    }
    let (rot, rot_len) = f32_vectors(b, table, "wrist_rot")?;
    if rot_len != 6 {
        return Err(StageError::column(
            table,
            "wrist_rot",
            "FixedSizeList<Float32, 6>",
        ));
    }
    let (q, n_dof) = f32_vectors(b, table, "q")?;
    if n_dof != hand.dofs.len() {
        return Err(StageError::area(GraspsError::HandMismatch {
            table: table.to_string(),
            hand: hand.name.clone(),
            hand_dofs: hand.dofs.len(),
            table_dofs: n_dof,
        }));
    }
    Ok((0..b.num_rows())
        .map(|i| {
            let mut state = Vec::with_capacity(9 + n_dof);
            state.extend(pos[3 * i..3 * i + 3].iter().map(|v| f64::from(*v)));
            state.extend(rot[6 * i..6 * i + 6].iter().map(|v| f64::from(*v)));
            state.extend(q[n_dof * i..n_dof * (i + 1)].iter().map(|v| f64::from(*v)));
            state
        })
        .collect())
}
