//! Stage kinds `objects` (the objects, their resting poses and surface point clouds) and
//! `placements` (tabletop layouts of object combinations, with splits).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use arrow_array::RecordBatch;
use arrow_array::{
    Array, ArrayRef, BooleanArray, Float32Array, Int32Array, StringArray, UInt64Array,
};
use serde::{Deserialize, Serialize};

use super::ObjectError;
use super::catalog::{default_held_out_pairs, default_objects, held_out_objects};
use super::mesh::Repair;
use super::model::{CompileOptions, MAX_OBJECTS, ObjectDef, ObjectModel, object_point_cloud};
use super::placement::{multisets, place, split_of};
use crate::math::content_id;
use crate::pipeline::{
    InputSlot, OutputDecl, ParamError, Registry, ShardContext, Stage, StageError, column,
};

/// Adds this area's stage kinds.
pub fn register(registry: &mut Registry) {
    registry.register(ObjectsStage).register(PlacementsStage);
}

impl From<ObjectError> for StageError {
    fn from(e: ObjectError) -> StageError {
        StageError::area(e)
    }
}
use crate::store::{SchemaSet, int32_vector_column, uint64_vector_column, vector_column};

/// Stage kind `objects`.
pub struct ObjectsStage;

/// Which catalog objects to include.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Catalog {
    /// The eight training objects and the four held-out geometries.
    Default,
    /// Only the eight training objects.
    Train,
    /// None (only `objects` given in the pipeline file).
    None,
}

/// Parameters of `objects`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObjectsParams {
    /// Catalog objects to start from.
    pub catalog: Catalog,
    /// Keep only these catalog objects (by name).
    pub names: Option<Vec<String>>,
    /// More objects: analytic shapes or meshes (paths relative to the current directory).
    pub objects: Vec<ObjectDef>,
    /// Points in each object's surface point cloud (for the learned models).
    pub points: usize,
    /// Mesh SDF grid nodes along the longest side.
    pub grid_resolution: usize,
    /// Surface samples used for stability, radius and collision checks.
    pub surface_samples: usize,
    /// Meshes with holes, duplicated faces, non-manifold edges or flipped faces: `"auto"`
    /// repairs them (inside/outside from the winding number, a warning with what was found),
    /// `"none"` refuses them.
    #[serde(skip_serializing_if = "Repair::is_default")]
    pub repair: Repair,
}

impl Default for ObjectsParams {
    fn default() -> Self {
        ObjectsParams {
            catalog: Catalog::Default,
            names: None,
            objects: Vec::new(),
            points: 1024,
            grid_resolution: 64,
            surface_samples: 2000,
            repair: Repair::Auto,
        }
    }
}

impl ObjectsParams {
    /// The object definitions these parameters select, in order.
    pub fn definitions(&self) -> Result<Vec<ObjectDef>, ParamError> {
        let mut defs = match self.catalog {
            Catalog::Default => {
                let mut d = default_objects();
                d.extend(held_out_objects());
                d
            }
            Catalog::Train => default_objects(),
            Catalog::None => Vec::new(),
        };
        if let Some(names) = &self.names {
            for n in names {
                if !defs.iter().any(|d| &d.name == n) {
                    return Err(ParamError::new(
                        "names",
                        format!(
                            "unknown object {n:?} (catalog: {})",
                            defs.iter()
                                .map(|d| d.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ));
                }
            }
            defs.retain(|d| names.contains(&d.name));
        }
        for o in &self.objects {
            if defs.iter().any(|d| d.name == o.name) {
                return Err(ParamError::new(
                    "objects",
                    format!("object name {:?} is used twice", o.name),
                ));
            }
            defs.push(o.clone());
        }
        if defs.is_empty() {
            return Err(ParamError::new("names", "no objects selected"));
        }
        Ok(defs)
    }

    fn compile_options(&self) -> CompileOptions {
        CompileOptions {
            grid_resolution: self.grid_resolution,
            surface_samples: self.surface_samples,
            repair: self.repair,
        }
    }
}

/// What the objects table's `params` column holds: enough to rebuild the object exactly.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredObject {
    /// The definition.
    pub def: ObjectDef,
    /// Grid resolution used for meshes.
    pub grid_resolution: usize,
    /// Surface samples used.
    pub surface_samples: usize,
    /// Mesh repair (absent: the default, `auto`).
    #[serde(default, skip_serializing_if = "Repair::is_default")]
    pub repair: Repair,
}

impl StoredObject {
    /// Compiles (once per process for identical definitions).
    pub fn compile(&self) -> Result<Arc<ObjectModel>, StageError> {
        static CACHE: OnceLock<Mutex<HashMap<String, Arc<ObjectModel>>>> = OnceLock::new();
        let key = serde_json::to_string(self).expect("json");
        let cache = CACHE.get_or_init(|| Mutex::new(HashMap::new()));
        if let Some(m) = cache.lock().expect("not poisoned").get(&key) {
            return Ok(m.clone());
        }
        let m = Arc::new(self.def.compile(
            Path::new("."),
            &CompileOptions {
                grid_resolution: self.grid_resolution,
                surface_samples: self.surface_samples,
                repair: self.repair,
            },
        )?);
        cache.lock().expect("not poisoned").insert(key, m.clone());
        Ok(m)
    }
}

impl Stage for ObjectsStage {
    type Params = ObjectsParams;
    const KIND: &'static str = "objects";
    const CODE_VERSION: u32 = 2;
    const ABOUT: &'static str =
        "objects (catalog, shapes, meshes) with mass, resting poses and point clouds";

    fn inputs(&self) -> Vec<InputSlot> {
        Vec::new()
    }

    fn outputs(&self, _: &ObjectsParams) -> Vec<OutputDecl> {
        vec![
            OutputDecl::new("objects", "objects"),
            OutputDecl::new("rest_poses", "rest_poses"),
            OutputDecl::new("object_points", "object_points"),
        ]
    }

    fn check(&self, p: &ObjectsParams) -> Result<(), ParamError> {
        ParamError::check_count("points", p.points, 1, 16_384)?;
        ParamError::check_count("grid_resolution", p.grid_resolution, 8, 512)?;
        ParamError::check_count("surface_samples", p.surface_samples, 100, 100_000)?;
        if p.points > p.surface_samples {
            return Err(ParamError::new(
                "points",
                format!(
                    "{} points cannot be drawn from {} surface samples",
                    p.points, p.surface_samples
                ),
            ));
        }
        let defs = p.definitions()?;
        // Check every definition now (meshes are loaded and checked), so bad input is
        // refused before any work and with the dataset untouched.
        for (i, d) in p.objects.iter().enumerate() {
            let field = format!("objects[{i}] ({})", d.name);
            d.validate(Path::new("."))
                .map_err(|e| ParamError::new(&field, e.to_string()))?;
            // Compiled too (meshes loaded, resting poses found), so that an object that
            // cannot rest on a table is refused now, not half-way through the stage; what
            // was repaired or looks wrong is said now too.
            let m = d
                .compile(Path::new("."), &p.compile_options())
                .map_err(|e| ParamError::new(&field, e.to_string()))?;
            for w in &m.warnings {
                eprintln!("warning: {w}");
            }
        }
        let _ = defs;
        Ok(())
    }

    fn external_files(&self, p: &ObjectsParams) -> Vec<PathBuf> {
        p.objects
            .iter()
            .flat_map(|d| d.mesh_files(Path::new(".")))
            .collect()
    }

    fn run_shard(&self, p: &ObjectsParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        let defs = p.definitions()?;
        let mine = ctx.shard.split(defs.len() as u64);
        let n = p.points;
        let mut rows = ObjectRows::default();
        for d in &defs[mine.start as usize..mine.end as usize] {
            let stored = StoredObject {
                def: d.clone(),
                grid_resolution: p.grid_resolution,
                surface_samples: p.surface_samples,
                repair: p.repair,
            };
            let params = serde_json::to_string(&stored).expect("json");
            let m = stored.compile()?;
            let id = content_id(
                "object",
                &format!("{params}/{}", m.mesh_hash.clone().unwrap_or_default()),
            );
            rows.push(id, &params, &m, n, ctx.item_seed(id));
        }
        let schema = |name: &str| SchemaSet::shipped_arrow(name, &[]);
        let pts_schema =
            SchemaSet::shipped_arrow("object_points", &[("points", 3 * n), ("normals", 3 * n)]);
        let (objects, rest, points) = rows.finish();
        ctx.write(
            "objects",
            &RecordBatch::try_new(schema("objects"), objects)
                .map_err(StageError::batch("objects"))?,
        )?;
        ctx.write(
            "rest_poses",
            &RecordBatch::try_new(schema("rest_poses"), rest)
                .map_err(StageError::batch("rest_poses"))?,
        )?;
        ctx.writer("object_points")?.set_vector_len("points", 3 * n);
        ctx.writer("object_points")?
            .set_vector_len("normals", 3 * n);
        ctx.write(
            "object_points",
            &RecordBatch::try_new(pts_schema, points)
                .map_err(StageError::batch("object_points"))?,
        )?;
        Ok(())
    }
}

#[derive(Default)]
struct ObjectRows {
    id: Vec<u64>,
    name: Vec<String>,
    kind: Vec<&'static str>,
    params: Vec<String>,
    mesh_hash: Vec<String>,
    scale: Vec<f32>,
    density: Vec<f32>,
    mass: Vec<f32>,
    volume: Vec<f32>,
    centre: Vec<f32>,
    radius: Vec<f32>,
    split: Vec<&'static str>,
    n_rest: Vec<i32>,
    mesh_repaired: Vec<bool>,
    mesh_boundary_edges: Vec<i32>,
    mesh_nonmanifold_edges: Vec<i32>,
    mesh_flipped_faces: Vec<i32>,
    mesh_dropped_faces: Vec<i32>,
    mesh_components: Vec<i32>,
    // rest poses
    r_id: Vec<u64>,
    r_name: Vec<String>,
    r_index: Vec<i32>,
    r_rot: Vec<f32>,
    r_height: Vec<f32>,
    r_weight: Vec<f32>,
    r_margin: Vec<f32>,
    // point clouds
    p_id: Vec<u64>,
    p_name: Vec<String>,
    p_points: Vec<f32>,
    p_normals: Vec<f32>,
}

impl ObjectRows {
    fn push(&mut self, id: u64, params: &str, m: &ObjectModel, n: usize, seed: u64) {
        use super::shapes::ShapeSpec;
        self.id.push(id);
        self.name.push(m.def.name.clone());
        self.kind.push(match &m.def.shape {
            ShapeSpec::Mesh { .. } => "mesh",
            ShapeSpec::Union { .. }
            | ShapeSpec::SmoothUnion { .. }
            | ShapeSpec::Transform { .. }
            | ShapeSpec::Scale { .. } => "composite",
            _ => "primitive",
        });
        self.params.push(params.to_string());
        self.mesh_hash.push(m.mesh_hash.clone().unwrap_or_default());
        self.scale.push(m.def.scale as f32);
        self.density.push(m.def.density as f32);
        self.mass.push(m.mass as f32);
        self.volume.push(m.volume as f32);
        self.centre.extend(m.centre.iter().map(|v| *v as f32));
        self.radius.push(m.radius as f32);
        self.split.push(m.def.split.as_str());
        self.n_rest.push(m.rest.len() as i32);
        let r = m.mesh_report.clone().unwrap_or_default();
        self.mesh_repaired.push(r.repaired);
        self.mesh_boundary_edges.push(r.boundary_edges as i32);
        self.mesh_nonmanifold_edges.push(r.nonmanifold_edges as i32);
        self.mesh_flipped_faces.push(r.reoriented_faces as i32);
        self.mesh_dropped_faces
            .push((r.dropped_faces + r.duplicate_faces) as i32);
        self.mesh_components.push(r.components as i32);
        for (i, r) in m.rest.iter().enumerate() {
            self.r_id.push(id);
            self.r_name.push(m.def.name.clone());
            self.r_index.push(i as i32);
            let q = r.rotation.quaternion();
            self.r_rot
                .extend([q.w as f32, q.i as f32, q.j as f32, q.k as f32]);
            self.r_height.push(r.height as f32);
            self.r_weight.push(r.weight as f32);
            self.r_margin.push(r.margin as f32);
        }
        let cloud = object_point_cloud(m, n, seed);
        self.p_id.push(id);
        self.p_name.push(m.def.name.clone());
        for (p, nn) in cloud {
            self.p_points.extend(p.iter().map(|v| *v as f32));
            self.p_normals.extend(nn.iter().map(|v| *v as f32));
        }
    }

    #[allow(clippy::type_complexity)]
    fn finish(self) -> (Vec<ArrayRef>, Vec<ArrayRef>, Vec<ArrayRef>) {
        let n = self.p_points.len() / self.p_id.len().max(1);
        let objects: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(self.id)),
            Arc::new(StringArray::from(self.name)),
            Arc::new(StringArray::from(self.kind)),
            Arc::new(StringArray::from(self.params)),
            Arc::new(StringArray::from(self.mesh_hash)),
            Arc::new(Float32Array::from(self.scale)),
            Arc::new(Float32Array::from(self.density)),
            Arc::new(Float32Array::from(self.mass)),
            Arc::new(Float32Array::from(self.volume)),
            Arc::new(vector_column(self.centre, 3)),
            Arc::new(Float32Array::from(self.radius)),
            Arc::new(StringArray::from(self.split)),
            Arc::new(Int32Array::from(self.n_rest)),
            Arc::new(BooleanArray::from(self.mesh_repaired)),
            Arc::new(Int32Array::from(self.mesh_boundary_edges)),
            Arc::new(Int32Array::from(self.mesh_nonmanifold_edges)),
            Arc::new(Int32Array::from(self.mesh_flipped_faces)),
            Arc::new(Int32Array::from(self.mesh_dropped_faces)),
            Arc::new(Int32Array::from(self.mesh_components)),
        ];
        let rest: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(self.r_id)),
            Arc::new(StringArray::from(self.r_name)),
            Arc::new(Int32Array::from(self.r_index)),
            Arc::new(vector_column(self.r_rot, 4)),
            Arc::new(Float32Array::from(self.r_height)),
            Arc::new(Float32Array::from(self.r_weight)),
            Arc::new(Float32Array::from(self.r_margin)),
        ];
        let points: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(self.p_id)),
            Arc::new(StringArray::from(self.p_name)),
            Arc::new(vector_column(self.p_points, n.max(1))),
            Arc::new(vector_column(self.p_normals, n.max(1))),
        ];
        (objects, rest, points)
    }
}

/// Stage kind `placements`.
pub struct PlacementsStage;

/// Parameters of `placements`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlacementsParams {
    /// Combination sizes (1 = single objects, 2 = pairs, ... up to 5).
    pub sizes: Vec<usize>,
    /// Explicit combinations by object name (replaces `sizes`).
    pub combos: Option<Vec<Vec<String>>>,
    /// At most this many combinations per size (a seeded choice), when given.
    pub max_per_size: Option<usize>,
    /// Placements per combination.
    pub per_combo: usize,
    /// Half-width (m) of the square the centres of mass are drawn from, for pairs; larger
    /// combinations get span * sqrt(n / 2).
    pub span: f64,
    /// Smallest gap between two objects (m).
    pub clearance: f64,
    /// Fraction of each training combination's placements held out as unseen placements.
    pub test_fraction: f64,
    /// Pairs held out as unseen combinations (default: each training object with the next).
    pub held_out_pairs: Option<Vec<[String; 2]>>,
    /// Tries per placement before giving up.
    pub max_attempts: usize,
}

impl Default for PlacementsParams {
    fn default() -> Self {
        PlacementsParams {
            sizes: vec![1, 2],
            combos: None,
            max_per_size: None,
            per_combo: 4,
            span: 0.0375,
            clearance: 0.002,
            test_fraction: 0.125,
            held_out_pairs: None,
            max_attempts: 5000,
        }
    }
}

/// Every placement of input `slot` (a placements table) by id.
pub fn load_placements(
    ctx: &ShardContext<'_>,
    slot: &str,
) -> Result<HashMap<u64, PlacementRow>, StageError> {
    let mut out = HashMap::new();
    for b in ctx.input(slot)?.read_all()? {
        for pl in decode_placements(&b)? {
            out.insert(pl.id, pl);
        }
    }
    Ok(out)
}

/// The first of `combos` that no placement has (a typo), with the combinations there are,
/// sorted: for a stage's refusal that lists them.
pub fn unknown_combo<'a, 'p>(
    placements: &'p HashMap<u64, PlacementRow>,
    combos: impl IntoIterator<Item = &'a String>,
) -> Option<(&'a String, Vec<&'p str>)> {
    let bad = combos
        .into_iter()
        .find(|c| !placements.values().any(|pl| &pl.combo == *c))?;
    let known: std::collections::BTreeSet<&str> =
        placements.values().map(|pl| pl.combo.as_str()).collect();
    Some((bad, known.into_iter().collect()))
}

/// The definitions of a committed objects table by id, in table order (compile what you
/// need with [`StoredObject::compile`]).
pub fn load_object_defs(
    ctx: &ShardContext<'_>,
    slot: &str,
) -> Result<Vec<(u64, StoredObject)>, StageError> {
    let input = ctx.input(slot)?;
    let mut out = Vec::new();
    for b in input.read_all()? {
        let ids = column::<UInt64Array>(&b, "object_id")?;
        let params = column::<StringArray>(&b, "params")?;
        for i in 0..b.num_rows() {
            let stored: StoredObject =
                serde_json::from_str(params.value(i)).map_err(|e| StageError::BadRow {
                    table: "objects",
                    column: "params",
                    row: i,
                    message: e.to_string(),
                })?;
            out.push((ids.value(i), stored));
        }
    }
    Ok(out)
}

/// The objects of a committed objects table, compiled, in table order.
pub fn load_objects(
    ctx: &ShardContext<'_>,
    slot: &str,
) -> Result<Vec<(u64, Arc<ObjectModel>)>, StageError> {
    load_object_defs(ctx, slot)?
        .into_iter()
        .map(|(id, s)| Ok((id, s.compile()?)))
        .collect()
}

/// A placement job: combination (object indices) and index within it.
struct Job {
    combo: Vec<usize>,
    index: usize,
}

impl PlacementsParams {
    fn span_for(&self, n: usize) -> f64 {
        if n <= 2 {
            self.span
        } else {
            self.span * (n as f64 / 2.0).sqrt()
        }
    }

    fn test_placements(&self) -> usize {
        if self.per_combo < 2 || self.test_fraction <= 0.0 {
            return 0;
        }
        ((self.per_combo as f64 * self.test_fraction).round() as usize).clamp(1, self.per_combo - 1)
    }

    /// Combinations (object indices) for objects named `names`.
    fn combinations(
        &self,
        names: &[String],
        stage_seed: u64,
    ) -> Result<Vec<Vec<usize>>, StageError> {
        if let Some(list) = &self.combos {
            return list
                .iter()
                .map(|c| {
                    let mut ix = c
                        .iter()
                        .map(|n| {
                            names.iter().position(|x| x == n).ok_or_else(|| {
                                StageError::UnknownName {
                                    field: "combos",
                                    what: "object",
                                    name: n.clone(),
                                    known: format!("objects: {}", names.join(", ")),
                                }
                            })
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    ix.sort_unstable();
                    Ok(ix)
                })
                .collect();
        }
        let mut out = Vec::new();
        for &k in &self.sizes {
            let mut all = multisets(names.len(), k);
            if let Some(max) = self.max_per_size
                && all.len() > max
            {
                let mut rng = crate::math::Rng::new(stage_seed ^ k as u64);
                for i in (1..all.len()).rev() {
                    let j = rng.below(i as u64 + 1) as usize;
                    all.swap(i, j);
                }
                all.truncate(max);
                all.sort();
            }
            out.extend(all);
        }
        Ok(out)
    }
}

impl Stage for PlacementsStage {
    type Params = PlacementsParams;
    const KIND: &'static str = "placements";
    const CODE_VERSION: u32 = 1;
    const ABOUT: &'static str =
        "tabletop placements of object combinations, with train/test splits";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![InputSlot {
            name: "objects",
            schema: Some("objects"),
            required: true,
        }]
    }

    fn outputs(&self, _: &PlacementsParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("placements", "placements")]
    }

    fn check(&self, p: &PlacementsParams) -> Result<(), ParamError> {
        if p.sizes.is_empty() && p.combos.is_none() {
            return Err(ParamError::new(
                "sizes",
                "give at least one combination size",
            ));
        }
        if let Some(bad) = p.sizes.iter().find(|&&s| s == 0 || s > MAX_OBJECTS) {
            return Err(ParamError::new(
                "sizes",
                format!("{bad} is not in 1..={MAX_OBJECTS}"),
            ));
        }
        if let Some(c) = p
            .combos
            .as_ref()
            .and_then(|c| c.iter().find(|c| c.is_empty() || c.len() > MAX_OBJECTS))
        {
            return Err(ParamError::new(
                "combos",
                format!("{c:?} must have 1..={MAX_OBJECTS} objects"),
            ));
        }
        // Repeated sizes or combinations would give repeated placement ids.
        let mut sizes = p.sizes.clone();
        sizes.sort_unstable();
        if sizes.windows(2).any(|w| w[0] == w[1]) {
            return Err(ParamError::new(
                "sizes",
                format!("{:?} repeats a size", p.sizes),
            ));
        }
        if let Some(combos) = &p.combos {
            if combos.is_empty() {
                return Err(ParamError::new(
                    "combos",
                    "is empty: give at least one combination (or leave it out for sizes)",
                ));
            }
            let mut seen = std::collections::BTreeSet::new();
            for c in combos {
                let mut key = c.clone();
                key.sort();
                if !seen.insert(key) {
                    return Err(ParamError::new(
                        "combos",
                        format!("{c:?} is given twice (the order of names does not matter)"),
                    ));
                }
            }
        }
        if p.max_per_size == Some(0) {
            return Err(ParamError::new(
                "max_per_size",
                "must be at least 1 (leave it out for every combination)",
            ));
        }
        ParamError::check_count("per_combo", p.per_combo, 1, 100_000)?;
        ParamError::check_above("span", p.span, 0.0, 0.5)?;
        ParamError::check_closed("clearance", p.clearance, 0.0, 0.05)?;
        if !(0.0..1.0).contains(&p.test_fraction) {
            return Err(ParamError::new(
                "test_fraction",
                format!("must be in [0, 1), got {}", p.test_fraction),
            ));
        }
        ParamError::check_count("max_attempts", p.max_attempts, 1, 1_000_000)?;
        Ok(())
    }

    fn run_shard(
        &self,
        p: &PlacementsParams,
        ctx: &mut ShardContext<'_>,
    ) -> Result<(), StageError> {
        let objects = load_objects(ctx, "objects")?;
        let names: Vec<String> = objects.iter().map(|(_, m)| m.def.name.clone()).collect();
        let models: Vec<&ObjectModel> = objects.iter().map(|(_, m)| m.as_ref()).collect();
        let stage_seed = ctx.item_seed(u64::MAX);
        let combos = p.combinations(&names, stage_seed)?;
        let held_names = match &p.held_out_pairs {
            Some(h) => h.clone(),
            None => {
                let train: Vec<&String> = names
                    .iter()
                    .zip(&models)
                    .filter(|(_, m)| m.def.split == super::model::ObjectSplit::Train)
                    .map(|(n, _)| n)
                    .collect();
                // The default pairs among the training objects present; else cyclic pairs.
                let defaults: Vec<[String; 2]> = default_held_out_pairs()
                    .into_iter()
                    .filter(|[a, b]| train.contains(&a) && train.contains(&b))
                    .collect();
                if defaults.len() == 8 || train.len() < 3 {
                    defaults
                } else {
                    (0..train.len())
                        .map(|i| [train[i].clone(), train[(i + 1) % train.len()].clone()])
                        .collect()
                }
            }
        };
        let held: Vec<[usize; 2]> = held_names
            .iter()
            .map(|[a, b]| {
                let f = |n: &String| {
                    names
                        .iter()
                        .position(|x| x == n)
                        .ok_or_else(|| StageError::UnknownName {
                            field: "held_out_pairs",
                            what: "object",
                            name: n.clone(),
                            known: format!("objects: {}", names.join(", ")),
                        })
                };
                Ok([f(a)?, f(b)?])
            })
            .collect::<Result<_, StageError>>()?;
        let jobs: Vec<Job> = combos
            .iter()
            .flat_map(|c| {
                (0..p.per_combo).map(move |index| Job {
                    combo: c.clone(),
                    index,
                })
            })
            .collect();
        let mine = ctx.shard.split(jobs.len() as u64);
        let test_n = p.test_placements();
        let mut rows = PlacementRows::default();
        for job in &jobs[mine.start as usize..mine.end as usize] {
            if ctx.cancelled() {
                return Err(StageError::Cancelled);
            }
            let combo_id = job
                .combo
                .iter()
                .map(|&o| names[o].as_str())
                .collect::<Vec<_>>()
                .join("+");
            let key = format!("{combo_id}#{}", job.index);
            let id = content_id("placement", &format!("{}/{key}", ctx.pipeline_seed));
            let seed = ctx.item_seed(id);
            let span = p.span_for(job.combo.len());
            let placed = place(&models, &job.combo, span, p.clearance, seed, p.max_attempts)
                .ok_or_else(|| {
                    StageError::from(ObjectError::Unplaceable {
                        combo: combo_id.clone(),
                        tries: p.max_attempts,
                        span_m: span,
                    })
                })?;
            let split = split_of(&job.combo, &models, &held, job.index, test_n, p.per_combo);
            rows.id.push(id);
            rows.combo.push(combo_id);
            rows.n.push(job.combo.len() as i32);
            rows.index.push(job.index as i32);
            rows.split.push(split);
            rows.seed.push(seed);
            for slot in 0..MAX_OBJECTS {
                match placed.get(slot) {
                    Some(po) => {
                        rows.object_ids.push(objects[po.object].0);
                        let q = po.rotation.quaternion();
                        rows.poses.extend(
                            [
                                po.position.x,
                                po.position.y,
                                po.position.z,
                                q.w,
                                q.i,
                                q.j,
                                q.k,
                            ]
                            .map(|v| v as f32),
                        );
                        rows.rest.push(po.rest as i32);
                    }
                    None => {
                        rows.object_ids.push(0);
                        rows.poses.extend([0.0f32; 7]);
                        rows.rest.push(-1);
                    }
                }
            }
        }
        let batch = RecordBatch::try_new(
            SchemaSet::shipped_arrow("placements", &[]),
            vec![
                Arc::new(UInt64Array::from(rows.id)),
                Arc::new(StringArray::from(rows.combo)),
                Arc::new(Int32Array::from(rows.n)),
                Arc::new(Int32Array::from(rows.index)),
                Arc::new(uint64_vector_column(rows.object_ids, MAX_OBJECTS)),
                Arc::new(vector_column(rows.poses, 7 * MAX_OBJECTS)),
                Arc::new(int32_vector_column(rows.rest, MAX_OBJECTS)),
                Arc::new(StringArray::from(rows.split)),
                Arc::new(UInt64Array::from(rows.seed)),
            ],
        )
        .map_err(StageError::batch("placements"))?;
        ctx.write("placements", &batch)
    }
}

#[derive(Default)]
struct PlacementRows {
    id: Vec<u64>,
    combo: Vec<String>,
    n: Vec<i32>,
    index: Vec<i32>,
    object_ids: Vec<u64>,
    poses: Vec<f32>,
    rest: Vec<i32>,
    split: Vec<&'static str>,
    seed: Vec<u64>,
}

/// One row of a placements table, decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementRow {
    /// Placement id.
    pub id: u64,
    /// Combination id (`cube+pear`).
    pub combo: String,
    /// Split.
    pub split: String,
    /// Index of the placement within its combination.
    pub index: usize,
    /// Objects: id, rotation, position of the object frame.
    pub bodies: Vec<(u64, nalgebra::UnitQuaternion<f64>, nalgebra::Vector3<f64>)>,
}

/// Decodes a batch of a placements table.
pub fn decode_placements(b: &RecordBatch) -> Result<Vec<PlacementRow>, StageError> {
    let ids = column::<UInt64Array>(b, "placement_id")?;
    let combo = column::<StringArray>(b, "combo_id")?;
    let n = column::<Int32Array>(b, "n_objects")?;
    let index = column::<Int32Array>(b, "index")?;
    let split = column::<StringArray>(b, "split")?;
    let objs = column::<arrow_array::FixedSizeListArray>(b, "object_ids")?;
    let poses = column::<arrow_array::FixedSizeListArray>(b, "poses")?;
    let ov = objs
        .values()
        .as_any()
        .downcast_ref::<UInt64Array>()
        .ok_or_else(|| StageError::column("placements", "object_ids", "FixedSizeList<UInt64>"))?;
    let pv = poses
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| StageError::column("placements", "poses", "FixedSizeList<Float32>"))?;
    Ok((0..b.num_rows())
        .map(|i| PlacementRow {
            id: ids.value(i),
            combo: combo.value(i).to_string(),
            split: split.value(i).to_string(),
            index: index.value(i) as usize,
            bodies: (0..n.value(i) as usize)
                .map(|j| {
                    let f = |c: usize| f64::from(pv.value(i * 7 * MAX_OBJECTS + 7 * j + c));
                    (
                        ov.value(i * MAX_OBJECTS + j),
                        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                            f(3),
                            f(4),
                            f(5),
                            f(6),
                        )),
                        nalgebra::Vector3::new(f(0), f(1), f(2)),
                    )
                })
                .collect(),
        })
        .collect())
}

/// Refuses a name in `splits` (parameter `field`) that is not a split, listing the splits,
/// and an empty list unless `empty_ok` (where empty means every split).
pub fn check_splits(
    field: &'static str,
    splits: &[String],
    empty_ok: bool,
) -> Result<(), ParamError> {
    if splits.is_empty() && !empty_ok {
        return Err(ParamError::new(
            field,
            format!("name at least one split ({})", super::SPLITS.join(", ")),
        ));
    }
    if let Some(bad) = splits.iter().find(|s| !super::SPLITS.contains(&s.as_str())) {
        return Err(ParamError::new(
            field,
            format!(
                "unknown split {bad:?} (splits: {})",
                super::SPLITS.join(", ")
            ),
        ));
    }
    Ok(())
}
