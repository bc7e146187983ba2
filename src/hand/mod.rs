//! Hand models: any URDF hand as a kinematic tree with collision primitives, batched
//! forward kinematics with analytic gradients, surface points, contact candidates,
//! keypoints and a signed distance to the hand.
//!
//! - `urdf`: URDF (urdf-rs) and the optional `<hand>.toml` sidecar -> [`HandModel`], checked:
//!   unknown links, two roots, cycles, limits, NaN, meshes;
//! - `model`: the tree, its degrees of freedom (mimic joints coupled or independent, joints
//!   locked, any link as the root of the free pose);
//! - `kinematics`: forward kinematics into a [`Workspace`], link-attached points, and the
//!   Jacobian-transpose gradient dE/d(p, rot6d, q) from dE/dx of the points;
//! - `geometry`: primitives with exact signed distances, areas, surface samples;
//! - `points`: penetration points, palmar contact candidates, keypoints ([`PointSet`]);
//! - `distance`: signed distance from world points to the posed hand;
//! - `pose`: the 6-D rotation representation and its derivative, rpy, axis-angle.
//!
//! The hand state is `[p (3), rot6d (6), q (n_dof)]`: the pose of the root link in the world
//! and the joint values in [`HandModel::dofs`] order.

mod distance;
mod geometry;
mod kinematics;
mod model;
mod points;
mod pose;
mod urdf;

pub use distance::HandDistance;
pub use geometry::{Primitive, Shape, SurfacePoint, apportion, fibonacci_sphere};
pub use kinematics::{PointGradient, Workspace};
pub use model::{
    Dof, Drive, HandModel, HandOptions, Joint, JointKind, KeypointDef, Link, MimicMode,
};
pub use points::PointSet;
pub use pose::{Rot6dFrame, axis_angle, matrix_to_rot6d, rot6d_to_matrix, rpy_to_matrix};
pub use urdf::{HandSpec, SHADOW_SPEC, SHADOW_URDF};

use std::path::PathBuf;

/// Errors of hand loading. Each names the file and the joint or link at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum HandError {
    /// The file cannot be read.
    #[error("{}: cannot read: {message}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The system's message.
        message: String,
    },
    /// Not XML, or not URDF.
    #[error("{}: not a valid URDF file: {message}", file.display())]
    Parse {
        /// The file.
        file: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A joint is wrong: unknown links, bad limits, unsupported type, bad mimic, ...
    #[error("{}: joint {joint:?}: {message}", file.display())]
    Joint {
        /// The file.
        file: PathBuf,
        /// The joint.
        joint: String,
        /// What is wrong.
        message: String,
    },
    /// A link is wrong: bad geometry, missing mesh, two parents, ...
    #[error("{}: link {link:?}: {message}", file.display())]
    Link {
        /// The file.
        file: PathBuf,
        /// The link.
        link: String,
        /// What is wrong.
        message: String,
    },
    /// The tree as a whole is wrong: no root, two roots, a cycle, bad options.
    #[error("{}: {message}", file.display())]
    Tree {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The sidecar `<hand>.toml` is wrong.
    #[error("{}: {field}{sep}{message}", file.display(), sep = if field.is_empty() { "" } else { ": " })]
    Spec {
        /// The sidecar file.
        file: PathBuf,
        /// The field at fault.
        field: String,
        /// What is wrong.
        message: String,
    },
}
