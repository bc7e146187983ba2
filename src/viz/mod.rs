//! Pictures of grasps: a software rasteriser over meshes of the hand's collision primitives
//! and the objects' surfaces, contact sheets, rollout strips, glTF export and SVG plots.
//! No GPU, no OpenGL, no font files.
//!
//! - `mesh`: triangle meshes of primitives and of signed-distance surfaces (surface nets);
//! - `picture`: [`Picture`], the coloured meshes of a grasp in its placement;
//! - `raster`: [`Camera`], [`render`] (depth buffer, shadow map, supersampling);
//! - `sheet`, `font`: contact sheets and strips with labels;
//! - `encode`, `gltf`: PNG, GIF and `.glb` files;
//! - `plot`: SVG plots (plotters);
//! - `stages`: grasps and rollout frames from a dataset (the only file here that reads tables).

pub mod encode;
pub mod font;
pub mod gltf;
pub mod mesh;
pub mod picture;
pub mod plot;
pub mod raster;
pub mod sheet;
pub mod stages;

pub use mesh::{Mesh, sdf_mesh, shape_mesh};
pub use picture::{Part, PartKind, Picture};
pub use raster::{Camera, Image, NOTHING, RenderOptions, View, render};
pub use stages::{Frame, GraspRow, Grasps, rollout_frames};

use nalgebra::Vector3;

use crate::hand::HandModel;

/// The camera for `view` that fits everything but the table of `picture` into an image of
/// `opts`' size; `approach` is the hand's approach direction (for [`View::Approach`]).
pub fn camera_for(
    picture: &Picture,
    view: View,
    approach: Vector3<f64>,
    opts: &RenderOptions,
) -> Camera {
    let (centre, radius) = picture.bounding_sphere(false);
    Camera::fit(
        view,
        centre,
        radius,
        approach,
        opts.width as f64 / opts.height.max(1) as f64,
    )
}

/// The approach direction of a hand state: the palm's normal, turned to the state.
pub fn approach_of(hand: &HandModel, state: &[f64]) -> Vector3<f64> {
    picture::root_rotation(state) * hand.palm_normal
}
