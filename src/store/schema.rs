//! Table schemas, read from the files in `schemas/` (one TOML file per table).
//!
//! The files are the single source of truth for what a table holds: column names, types,
//! units and meanings, and a schema version. They are embedded in the binary (so the
//! program works from any directory) and every batch a stage writes is checked against
//! its schema before it reaches a Parquet file.
//!
//! Column types are written as `bool`, `int32`, `int64`, `uint32`, `uint64`, `float32`,
//! `float64`, `utf8`, or a fixed-size vector `float32[N]`, `int32[N]`, `uint64[N]` (Arrow
//! `FixedSizeList<_, N>`). `float32[*]` is a vector whose length the stage chooses at write
//! time (for example the number of joints of the hand in use); each file records the length
//! in its Arrow schema.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::{DataType, Field, Schema};
use serde::Deserialize;

use super::StoreError;

/// The element type of a vector column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elem {
    /// `float32`.
    Float32,
    /// `int32`.
    Int32,
    /// `uint64`.
    UInt64,
}

impl Elem {
    fn arrow(&self) -> DataType {
        match self {
            Elem::Float32 => DataType::Float32,
            Elem::Int32 => DataType::Int32,
            Elem::UInt64 => DataType::UInt64,
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Elem::Float32 => "float32",
            Elem::Int32 => "int32",
            Elem::UInt64 => "uint64",
        }
    }
}

/// The type of one column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ColumnType {
    /// Arrow `Boolean`.
    Bool,
    /// Arrow `Int32`.
    Int32,
    /// Arrow `Int64`.
    Int64,
    /// Arrow `UInt32`.
    UInt32,
    /// Arrow `UInt64`.
    UInt64,
    /// Arrow `Float32`.
    Float32,
    /// Arrow `Float64`.
    Float64,
    /// Arrow `Utf8`.
    Utf8,
    /// Arrow `FixedSizeList<elem, N>`; `None` means the length is chosen at write time.
    Vector(Elem, Option<usize>),
}

impl ColumnType {
    /// Parses the spelling used in schema files.
    pub fn parse(text: &str) -> Option<ColumnType> {
        let t = text.trim();
        Some(match t {
            "bool" => ColumnType::Bool,
            "int32" => ColumnType::Int32,
            "int64" => ColumnType::Int64,
            "uint32" => ColumnType::UInt32,
            "uint64" => ColumnType::UInt64,
            "float32" => ColumnType::Float32,
            "float64" => ColumnType::Float64,
            "utf8" => ColumnType::Utf8,
            _ => {
                let (elem, rest) = t.split_once('[')?;
                let elem = match elem {
                    "float32" => Elem::Float32,
                    "int32" => Elem::Int32,
                    "uint64" => Elem::UInt64,
                    _ => return None,
                };
                let inner = rest.strip_suffix(']')?;
                if inner == "*" {
                    ColumnType::Vector(elem, None)
                } else {
                    let n: usize = inner.parse().ok()?;
                    if n == 0 {
                        return None;
                    }
                    ColumnType::Vector(elem, Some(n))
                }
            }
        })
    }

    /// Whether an Arrow type is an instance of this column type.
    pub fn matches(&self, dt: &DataType) -> bool {
        match (self, dt) {
            (ColumnType::Bool, DataType::Boolean)
            | (ColumnType::Int32, DataType::Int32)
            | (ColumnType::Int64, DataType::Int64)
            | (ColumnType::UInt32, DataType::UInt32)
            | (ColumnType::UInt64, DataType::UInt64)
            | (ColumnType::Float32, DataType::Float32)
            | (ColumnType::Float64, DataType::Float64)
            | (ColumnType::Utf8, DataType::Utf8) => true,
            (ColumnType::Vector(elem, n), DataType::FixedSizeList(item, len)) => {
                item.data_type() == &elem.arrow()
                    && n.is_none_or(|n| usize::try_from(*len).is_ok_and(|len| len == n))
            }
            _ => false,
        }
    }

    /// The Arrow type; `vec_len` is used for `float32[*]` columns.
    pub fn arrow_type(&self, vec_len: Option<usize>) -> DataType {
        match self {
            ColumnType::Bool => DataType::Boolean,
            ColumnType::Int32 => DataType::Int32,
            ColumnType::Int64 => DataType::Int64,
            ColumnType::UInt32 => DataType::UInt32,
            ColumnType::UInt64 => DataType::UInt64,
            ColumnType::Float32 => DataType::Float32,
            ColumnType::Float64 => DataType::Float64,
            ColumnType::Utf8 => DataType::Utf8,
            ColumnType::Vector(elem, n) => {
                let len = n.or(vec_len).unwrap_or(1);
                DataType::FixedSizeList(Arc::new(item_field(elem.arrow())), len as i32)
            }
        }
    }
}

impl std::fmt::Display for ColumnType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ColumnType::Bool => f.write_str("bool"),
            ColumnType::Int32 => f.write_str("int32"),
            ColumnType::Int64 => f.write_str("int64"),
            ColumnType::UInt32 => f.write_str("uint32"),
            ColumnType::UInt64 => f.write_str("uint64"),
            ColumnType::Float32 => f.write_str("float32"),
            ColumnType::Float64 => f.write_str("float64"),
            ColumnType::Utf8 => f.write_str("utf8"),
            ColumnType::Vector(e, Some(n)) => write!(f, "{}[{n}]", e.name()),
            ColumnType::Vector(e, None) => write!(f, "{}[*]", e.name()),
        }
    }
}

/// The child field of every float vector column: non-null `Float32` named `item`.
pub fn vector_item_field() -> Field {
    item_field(DataType::Float32)
}

/// The child field of a vector column: non-null, named `item`.
pub fn item_field(dt: DataType) -> Field {
    Field::new("item", dt, false)
}

/// One column of a table schema.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnSchema {
    /// Column name.
    pub name: String,
    /// Column type.
    pub ty: ColumnType,
    /// Physical unit (`m`, `rad`, `mm`, ...); empty when dimensionless or not numeric.
    pub unit: String,
    /// What the column means.
    pub meaning: String,
    /// Whether nulls are allowed.
    pub nullable: bool,
}

/// A table schema: the contents of one file in `schemas/`.
#[derive(Debug, Clone, PartialEq)]
pub struct TableSchema {
    /// Schema name (the file name without `.toml`).
    pub name: String,
    /// Schema version; bump it whenever the columns change.
    pub version: u32,
    /// One line on what the table is.
    pub description: String,
    /// The columns, in file order (a schema that `extends` another starts with its columns).
    pub columns: Vec<ColumnSchema>,
    /// The schema whose columns come first.
    pub extends: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSchema {
    name: String,
    version: u32,
    #[serde(default)]
    description: String,
    #[serde(default)]
    extends: Option<String>,
    columns: Vec<RawColumn>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawColumn {
    name: String,
    #[serde(rename = "type")]
    ty: String,
    #[serde(default)]
    unit: String,
    #[serde(default)]
    meaning: String,
    #[serde(default)]
    nullable: bool,
}

impl TableSchema {
    /// Parses a schema file; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<TableSchema, StoreError> {
        let bad = |field: String, message: String| StoreError::Schema {
            file: file.to_string(),
            field,
            message,
        };
        let raw: RawSchema = toml::from_str(text).map_err(|e| bad(String::new(), e.to_string()))?;
        if raw.columns.is_empty() {
            return Err(bad(
                "columns".into(),
                "a table needs at least one column".into(),
            ));
        }
        let mut columns = Vec::with_capacity(raw.columns.len());
        for (i, c) in raw.columns.into_iter().enumerate() {
            let field = format!("columns[{i}] ({})", c.name);
            let ty = ColumnType::parse(&c.ty)
                .ok_or_else(|| bad(field.clone(), format!("unknown column type {:?}", c.ty)))?;
            if columns.iter().any(|x: &ColumnSchema| x.name == c.name) {
                return Err(bad(field, "duplicate column name".into()));
            }
            columns.push(ColumnSchema {
                name: c.name,
                ty,
                unit: c.unit,
                meaning: c.meaning,
                nullable: c.nullable,
            });
        }
        Ok(TableSchema {
            name: raw.name,
            version: raw.version,
            description: raw.description,
            columns,
            extends: raw.extends,
        })
    }

    /// The Arrow schema; `vec_lens` gives the length of each `float32[*]` column by name.
    pub fn arrow_schema(&self, vec_lens: &BTreeMap<String, usize>) -> Schema {
        Schema::new(
            self.columns
                .iter()
                .map(|c| {
                    Field::new(
                        &c.name,
                        c.ty.arrow_type(vec_lens.get(&c.name).copied()),
                        c.nullable,
                    )
                })
                .collect::<Vec<_>>(),
        )
    }

    /// Checks that a batch has exactly this schema's columns, in order, with matching types
    /// and no nulls where none are allowed.
    pub fn check_batch(&self, batch: &RecordBatch) -> Result<(), BatchMismatch> {
        let schema = batch.schema();
        let fields = schema.fields();
        if fields.len() != self.columns.len() {
            return Err(BatchMismatch::Columns {
                got: fields.iter().map(|f| f.name().to_string()).collect(),
                want: self.columns.iter().map(|c| c.name.clone()).collect(),
            });
        }
        for (i, (f, c)) in fields.iter().zip(&self.columns).enumerate() {
            if f.name() != &c.name {
                return Err(BatchMismatch::Name {
                    index: i,
                    got: f.name().to_string(),
                    want: c.name.clone(),
                });
            }
            if !c.ty.matches(f.data_type()) {
                return Err(BatchMismatch::Type {
                    column: c.name.clone(),
                    got: f.data_type().to_string(),
                    want: c.ty.to_string(),
                });
            }
            if !c.nullable && batch.column(i).null_count() > 0 {
                return Err(BatchMismatch::Nulls {
                    column: c.name.clone(),
                });
            }
        }
        Ok(())
    }

    /// The schema of a column by name.
    pub fn column(&self, name: &str) -> Option<&ColumnSchema> {
        self.columns.iter().find(|c| c.name == name)
    }
}

/// The schema files of `schemas/`, compiled into the binary.
const EMBEDDED: &[(&str, &str)] = &[
    (
        "decision_data",
        include_str!("../../schemas/decision_data.toml"),
    ),
    (
        "decision_log",
        include_str!("../../schemas/decision_log.toml"),
    ),
    (
        "derived_grasps",
        include_str!("../../schemas/derived_grasps.toml"),
    ),
    (
        "distill_log",
        include_str!("../../schemas/distill_log.toml"),
    ),
    (
        "filtered_grasps",
        include_str!("../../schemas/filtered_grasps.toml"),
    ),
    ("grasp_bins", include_str!("../../schemas/grasp_bins.toml")),
    (
        "grasp_contacts",
        include_str!("../../schemas/grasp_contacts.toml"),
    ),
    (
        "generated_grasps",
        include_str!("../../schemas/generated_grasps.toml"),
    ),
    (
        "generator_model",
        include_str!("../../schemas/generator_model.toml"),
    ),
    ("grasps", include_str!("../../schemas/grasps.toml")),
    (
        "keypoint_stats",
        include_str!("../../schemas/keypoint_stats.toml"),
    ),
    ("metrics", include_str!("../../schemas/metrics.toml")),
    (
        "object_points",
        include_str!("../../schemas/object_points.toml"),
    ),
    ("objects", include_str!("../../schemas/objects.toml")),
    ("placements", include_str!("../../schemas/placements.toml")),
    ("policy", include_str!("../../schemas/policy.toml")),
    ("policy_log", include_str!("../../schemas/policy_log.toml")),
    ("rest_poses", include_str!("../../schemas/rest_poses.toml")),
    ("rollouts", include_str!("../../schemas/rollouts.toml")),
    (
        "synthetic_grasps",
        include_str!("../../schemas/synthetic_grasps.toml"),
    ),
    (
        "synthesis_log",
        include_str!("../../schemas/synthesis_log.toml"),
    ),
    (
        "table_summary",
        include_str!("../../schemas/table_summary.toml"),
    ),
    (
        "training_log",
        include_str!("../../schemas/training_log.toml"),
    ),
    ("trainset", include_str!("../../schemas/trainset.toml")),
    (
        "trainset_points",
        include_str!("../../schemas/trainset_points.toml"),
    ),
    (
        "trajectories",
        include_str!("../../schemas/trajectories.toml"),
    ),
];

/// All known table schemas by name.
#[derive(Debug, Clone, Default)]
pub struct SchemaSet {
    schemas: BTreeMap<String, Arc<TableSchema>>,
}

impl SchemaSet {
    /// The schemas shipped in `schemas/`.
    pub fn builtin() -> &'static SchemaSet {
        static SET: std::sync::OnceLock<SchemaSet> = std::sync::OnceLock::new();
        SET.get_or_init(|| {
            let mut set = SchemaSet::default();
            for (name, text) in EMBEDDED {
                let file = format!("schemas/{name}.toml");
                let schema = TableSchema::parse(&file, text)
                    .unwrap_or_else(|e| panic!("embedded schema is invalid: {e}"));
                assert_eq!(&schema.name, name, "{file}: name must match the file name");
                set.insert(schema);
            }
            set.resolve_extends()
                .unwrap_or_else(|e| panic!("embedded schemas: {e}"));
            set
        })
    }

    /// Puts the columns of each `extends` base in front of the schema's own.
    pub fn resolve_extends(&mut self) -> Result<(), StoreError> {
        let names: Vec<String> = self.schemas.keys().cloned().collect();
        for name in names {
            let s = self.schemas[&name].clone();
            let Some(base) = &s.extends else { continue };
            let b = self.schemas.get(base).ok_or_else(|| StoreError::Schema {
                file: format!("schemas/{name}.toml"),
                field: "extends".into(),
                message: format!("no schema named {base:?}"),
            })?;
            if b.extends.is_some() {
                return Err(StoreError::Schema {
                    file: format!("schemas/{name}.toml"),
                    field: "extends".into(),
                    message: "a base schema may not extend another".into(),
                });
            }
            let mut cols = b.columns.clone();
            for c in &s.columns {
                if cols.iter().any(|x| x.name == c.name) {
                    return Err(StoreError::Schema {
                        file: format!("schemas/{name}.toml"),
                        field: c.name.clone(),
                        message: format!("column already defined by {base}"),
                    });
                }
                cols.push(c.clone());
            }
            let mut full = (*s).clone();
            full.columns = cols;
            self.schemas.insert(name, Arc::new(full));
        }
        Ok(())
    }

    /// Adds (or replaces) a schema.
    pub fn insert(&mut self, schema: TableSchema) {
        self.schemas.insert(schema.name.clone(), Arc::new(schema));
    }

    /// Looks up a schema.
    pub fn get(&self, name: &str) -> Option<&Arc<TableSchema>> {
        self.schemas.get(name)
    }

    /// The Arrow schema of a table shipped in `schemas/`, with the length of each
    /// `float32[*]` column given by name. Panics for a name that is not shipped: stages
    /// name their own output schemas, so that is a programming error.
    pub fn shipped_arrow(name: &str, vec_lens: &[(&str, usize)]) -> Arc<Schema> {
        let lens: BTreeMap<String, usize> =
            vec_lens.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        Arc::new(
            SchemaSet::builtin()
                .get(name)
                .unwrap_or_else(|| panic!("schema {name:?} is not shipped"))
                .arrow_schema(&lens),
        )
    }

    /// Schema names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.schemas.keys().map(String::as_str)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_vector_types() {
        assert_eq!(
            ColumnType::parse("float32[31]"),
            Some(ColumnType::Vector(Elem::Float32, Some(31)))
        );
        assert_eq!(
            ColumnType::parse("float32[*]"),
            Some(ColumnType::Vector(Elem::Float32, None))
        );
        assert_eq!(
            ColumnType::parse("uint64[5]"),
            Some(ColumnType::Vector(Elem::UInt64, Some(5)))
        );
        assert_eq!(ColumnType::parse("bool[3]"), None);
        assert_eq!(ColumnType::parse("float32[0]"), None);
        assert_eq!(ColumnType::parse("float33"), None);
    }

    #[test]
    fn builtin_schemas_load() {
        let set = SchemaSet::builtin();
        let g = set.get("synthetic_grasps").unwrap();
        assert_eq!(
            g.column("state").unwrap().ty,
            ColumnType::Vector(Elem::Float32, Some(31))
        );
        assert_eq!(g.columns.len(), 14);
    }
}

/// How a batch differs from the schema it is written under.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum BatchMismatch {
    /// Other columns than the schema's.
    #[error("columns {got:?} do not match the schema's {want:?}")]
    Columns {
        /// The batch's columns.
        got: Vec<String>,
        /// The schema's.
        want: Vec<String>,
    },
    /// A column in the schema's place has another name.
    #[error("column {index} is named {got:?}, the schema says {want:?}")]
    Name {
        /// Position of the column.
        index: usize,
        /// The batch's name.
        got: String,
        /// The schema's.
        want: String,
    },
    /// A column has another type.
    #[error("column {column:?} has type {got}, the schema says {want}")]
    Type {
        /// The column.
        column: String,
        /// The batch's type.
        got: String,
        /// The schema's.
        want: String,
    },
    /// A column the schema declares non-nullable has nulls.
    #[error("column {column:?} has nulls, the schema forbids them")]
    Nulls {
        /// The column.
        column: String,
    },
}
