//! Objects: analytic shapes and meshes with signed distances, mass properties, surface
//! point clouds, resting poses, and tabletop placements of object combinations.
//!
//! - `shapes`: [`ShapeSpec`] (what pipeline files and tables say) and [`Sdf`] (compiled:
//!   distance and gradient) for primitives and composites;
//! - `mesh`: OBJ/STL loading, watertightness and orientation checks, exact mesh distance;
//! - `sdf`: voxel grids with trilinear value and gradient (meshes are queried through them);
//! - `bound`: a coarse test that a point is surely outside a shape (skips exact distances);
//! - `model`: an object compiled with volume, mass, centre, radius, samples, rest poses;
//! - `rest`: stable resting poses, in closed form for primitives, from the convex hull else;
//! - `catalog`: the default objects and the held-out geometries;
//! - `placement`: combinations, placements without overlap, splits;
//! - `stages`: stage kinds `objects` and `placements`.

mod bound;
mod catalog;
mod mesh;
mod model;
mod pieces;
mod placement;
mod rest;
mod sdf;
mod shapes;
mod stages;
mod winding;

pub use bound::{BOUND_CELL, OutsideBound};
pub use catalog::{default_held_out_pairs, default_objects, held_out_objects};
pub use mesh::{MeshReport, Repair, TriMesh, icosphere, read_mesh_file};
pub use model::{
    CompileOptions, MAX_OBJECTS, ObjectDef, ObjectModel, ObjectSplit, integrate,
    object_point_cloud, surface_samples,
};
pub use pieces::Decomposition;
pub use placement::{PlacedObject, SPLITS, multisets, place, split_of, too_close};
pub use rest::{RestPose, analytic_rest_poses, rest_poses};
pub use sdf::VoxelGrid;
pub use shapes::{Sdf, ShapeSpec};
pub use stages::{
    Catalog, ObjectsParams, ObjectsStage, PlacementRow, PlacementsParams, PlacementsStage,
    StoredObject, check_splits, decode_placements, load_object_defs, load_objects, load_placements,
    register, unknown_combo,
};
pub use winding::{WindingTree, solid_angle};

use std::path::PathBuf;

/// Errors of object definitions and meshes; each names the object, field or file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ObjectError {
    /// A definition has a bad value.
    #[error("object {object:?}: {field}: {message}")]
    Invalid {
        /// The object.
        object: String,
        /// The field (`shape.parts[1].radius`).
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A mesh file does not exist.
    #[error("mesh file {} not found", path.display())]
    MissingFile {
        /// The file.
        path: PathBuf,
    },
    /// A mesh file is unreadable, empty, degenerate, open or inconsistently oriented.
    #[error("mesh {}: {message}", path.display())]
    Mesh {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A combination cannot be placed on the table without overlap.
    #[error(
        "could not place {combo} without overlap in {tries} tries (span {span_m} m); raise span or lower clearance"
    )]
    Unplaceable {
        /// The combination (`cube+pear`).
        combo: String,
        /// Attempts made.
        tries: usize,
        /// The span the objects were placed in (m).
        span_m: f64,
    },
}
