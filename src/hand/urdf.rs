//! Loading a hand: URDF (through urdf-rs) plus the optional sidecar `<hand>.toml`, checked
//! link by link and joint by joint before anything is built.
//!
//! Checks: every joint's parent and child exist; no link has two parents; exactly one root;
//! no cycle; every number finite; lower <= upper; axes non-zero; geometry sizes positive;
//! joint types revolute, continuous, prismatic or fixed; mesh files exist (mesh collision
//! geometry is then refused: hands are described with primitives).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use serde::Deserialize;

use super::HandError;
use super::geometry::{Primitive, Shape};
use super::model::{Drive, HandModel, HandOptions, Joint, JointKind, KeypointDef, Link, RawTree};
use super::pose::rpy_to_matrix;

/// The default hand's URDF, embedded so that it works from any directory.
pub const SHADOW_URDF: &str = include_str!("../../datasets/hands/shadow/shadow_hand.urdf");
/// The default hand's sidecar.
pub const SHADOW_SPEC: &str = include_str!("../../datasets/hands/shadow/shadow_hand.toml");

/// The sidecar `<hand>.toml`: what URDF has no place for.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandSpec {
    /// A short name for the hand.
    #[serde(default)]
    pub name: Option<String>,
    /// The palm link.
    #[serde(default)]
    pub palm_link: Option<String>,
    /// Palmar direction in the palm frame.
    #[serde(default)]
    pub palm_normal: Option<[f64; 3]>,
    /// Wrist joints (locked by `HandOptions::lock_wrist`).
    #[serde(default)]
    pub wrist_joints: Vec<String>,
    /// Keypoints.
    #[serde(default)]
    pub keypoints: Vec<KeypointDef>,
}

impl HandSpec {
    /// Parses a sidecar; `file` names it in errors.
    pub fn parse(file: &Path, text: &str) -> Result<HandSpec, HandError> {
        let spec: HandSpec = toml::from_str(text).map_err(|e| HandError::Spec {
            file: file.to_path_buf(),
            field: e
                .span()
                .map(|s| format!("line {}", crate::text::line_of(text, s.start)))
                .unwrap_or_default(),
            message: e.message().to_string(),
        })?;
        for k in &spec.keypoints {
            if k.xyz.iter().any(|v| !v.is_finite()) {
                return Err(HandError::Spec {
                    file: file.to_path_buf(),
                    field: format!("keypoints.{}.xyz", k.name),
                    message: "not a finite number".into(),
                });
            }
        }
        Ok(spec)
    }
}

impl HandModel {
    /// The default hand (Shadow, right) with the given options.
    pub fn shadow(opts: &HandOptions) -> HandModel {
        let file = PathBuf::from("<embedded>/shadow_hand.urdf");
        let spec = HandSpec::parse(&file.with_extension("toml"), SHADOW_SPEC)
            .expect("the embedded sidecar is valid");
        HandModel::from_urdf_str(&file, SHADOW_URDF, spec, opts)
            .expect("the embedded hand is valid")
    }

    /// The default hand as synthesis uses it: rooted at the palm, mimic joints independent.
    pub fn shadow_for_synthesis() -> HandModel {
        HandModel::shadow(&HandOptions::synthesis("palm"))
    }

    /// Loads a URDF file and its sidecar `<file stem>.toml`, if present.
    pub fn load(file: &Path, opts: &HandOptions) -> Result<HandModel, HandError> {
        let text = std::fs::read_to_string(file).map_err(|e| HandError::Io {
            file: file.to_path_buf(),
            message: e.to_string(),
        })?;
        let sidecar = file.with_extension("toml");
        let spec = match std::fs::read_to_string(&sidecar) {
            Ok(t) => HandSpec::parse(&sidecar, &t)?,
            Err(_) => HandSpec::default(),
        };
        HandModel::from_urdf_str(file, &text, spec, opts)
    }

    /// Builds a model from URDF text; `file` names it in errors and anchors relative mesh paths.
    pub fn from_urdf_str(
        file: &Path,
        text: &str,
        spec: HandSpec,
        opts: &HandOptions,
    ) -> Result<HandModel, HandError> {
        let raw = parse_urdf(file, text)?;
        HandModel::build(
            raw,
            spec.keypoints,
            (spec.palm_link, spec.palm_normal),
            spec.wrist_joints,
            opts,
        )
    }
}

fn finite3(v: &[f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Parses URDF text into a checked tree: links (collision primitives, inertials), then
/// joints (links, limits, mimics), then the tree's shape (one root, no cycle).
fn parse_urdf(file: &Path, text: &str) -> Result<RawTree, HandError> {
    let robot = urdf_rs::read_from_string(text).map_err(|e| HandError::Parse {
        file: file.to_path_buf(),
        message: e.to_string(),
    })?;
    if robot.links.is_empty() {
        return Err(tree_err(file, "the URDF has no links".into()));
    }
    let mut index: BTreeMap<&str, usize> = BTreeMap::new();
    let mut links = Vec::with_capacity(robot.links.len());
    for l in &robot.links {
        if index.insert(l.name.as_str(), links.len()).is_some() {
            return Err(link_err(file, &l.name, "defined twice".into()));
        }
        links.push(read_link(file, l)?);
    }
    let (joints, parent_of) = read_joints(file, &robot, &index)?;
    let root = find_root(file, &links, &joints, &parent_of)?;
    Ok(RawTree {
        file: file.to_path_buf(),
        name: robot.name,
        links,
        joints,
        root,
    })
}

fn link_err(file: &Path, link: &str, message: String) -> HandError {
    HandError::Link {
        file: file.to_path_buf(),
        link: link.to_string(),
        message,
    }
}

fn joint_err(file: &Path, joint: &str, message: String) -> HandError {
    HandError::Joint {
        file: file.to_path_buf(),
        joint: joint.to_string(),
        message,
    }
}

fn tree_err(file: &Path, message: String) -> HandError {
    HandError::Tree {
        file: file.to_path_buf(),
        message,
    }
}

/// One link: its collision primitives and its inertial, checked.
fn read_link(file: &Path, l: &urdf_rs::Link) -> Result<Link, HandError> {
    let geometry = l
        .collision
        .iter()
        .enumerate()
        .map(|(ci, c)| read_collision(file, &l.name, ci, c))
        .collect::<Result<Vec<_>, _>>()?;
    let inertial = &l.inertial;
    let mass = inertial.mass.value;
    if !mass.is_finite() || mass < 0.0 {
        return Err(link_err(
            file,
            &l.name,
            format!("mass must be finite and not negative, got {mass}"),
        ));
    }
    let i = &inertial.inertia;
    let inertia = [i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz];
    if inertia.iter().any(|v| !v.is_finite()) || !finite3(&inertial.origin.xyz.0) {
        return Err(link_err(
            file,
            &l.name,
            "inertial has a number that is not finite".into(),
        ));
    }
    Ok(Link {
        name: l.name.clone(),
        parent: None,
        joint: None,
        geometry,
        mass,
        com: Vector3::from(inertial.origin.xyz.0),
        inertia,
    })
}

/// Collision element `ci` of link `link` as a primitive; meshes are refused (after checking
/// that the file exists, so a typo and an unsupported mesh read differently).
fn read_collision(
    file: &Path,
    link: &str,
    ci: usize,
    c: &urdf_rs::Collision,
) -> Result<Primitive, HandError> {
    let what = format!("collision {ci}");
    if !finite3(&c.origin.xyz.0) || !finite3(&c.origin.rpy.0) {
        return Err(link_err(
            file,
            link,
            format!(
                "{what}: origin has a number that is not finite ({:?} {:?})",
                c.origin.xyz.0, c.origin.rpy.0
            ),
        ));
    }
    let positive = |name: &str, v: f64| -> Result<f64, HandError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(link_err(
                file,
                link,
                format!("{what}: {name} must be positive, got {v}"),
            ))
        }
    };
    let shape = match &c.geometry {
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere {
            radius: positive("sphere radius", *radius)?,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: positive("capsule radius", *radius)?,
            half_length: 0.5 * positive("capsule length", *length)?,
        },
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: positive("cylinder radius", *radius)?,
            half_length: 0.5 * positive("cylinder length", *length)?,
        },
        urdf_rs::Geometry::Box { size } => Shape::Box {
            half: [
                0.5 * positive("box size x", size.0[0])?,
                0.5 * positive("box size y", size.0[1])?,
                0.5 * positive("box size z", size.0[2])?,
            ],
        },
        urdf_rs::Geometry::Mesh { filename, .. } => {
            let path = resolve_mesh(file, filename);
            if !path.as_ref().is_some_and(|p| p.is_file()) {
                return Err(link_err(
                    file,
                    link,
                    format!(
                        "{what}: mesh file {filename:?} not found{}",
                        path.map(|p| format!(" (looked for {})", p.display()))
                            .unwrap_or_default()
                    ),
                ));
            }
            return Err(link_err(
                file,
                link,
                format!(
                    "{what}: mesh collision geometry ({filename}) is not supported for hands; \
                     describe the link with capsules, cylinders, boxes or spheres"
                ),
            ));
        }
    };
    Ok(Primitive {
        shape,
        rot: rpy_to_matrix(c.origin.rpy.0),
        pos: Vector3::from(c.origin.xyz.0),
    })
}

/// The joints, checked, and the joint that parents each child link (by link index).
fn read_joints(
    file: &Path,
    robot: &urdf_rs::Robot,
    index: &BTreeMap<&str, usize>,
) -> Result<(Vec<Joint>, BTreeMap<usize, String>), HandError> {
    let mut joints = Vec::with_capacity(robot.joints.len());
    let mut parent_of: BTreeMap<usize, String> = BTreeMap::new();
    let mut names = BTreeSet::new();
    for j in &robot.joints {
        if !names.insert(j.name.as_str()) {
            return Err(joint_err(file, &j.name, "defined twice".into()));
        }
        let link_of = |role: &str, link: &str| {
            index.get(link).copied().ok_or_else(|| {
                joint_err(
                    file,
                    &j.name,
                    format!("{role} link {link:?} is not defined"),
                )
            })
        };
        let parent = link_of("parent", &j.parent.link)?;
        let child = link_of("child", &j.child.link)?;
        if let Some(first) = parent_of.insert(child, j.name.clone()) {
            return Err(link_err(
                file,
                &j.child.link,
                format!("is the child of two joints ({first:?} and {:?})", j.name),
            ));
        }
        joints.push(read_joint(file, robot, j, parent, child)?);
    }
    Ok((joints, parent_of))
}

/// One joint between links `parent` and `child`: origin, type, axis, limits, mimic.
fn read_joint(
    file: &Path,
    robot: &urdf_rs::Robot,
    j: &urdf_rs::Joint,
    parent: usize,
    child: usize,
) -> Result<Joint, HandError> {
    if !finite3(&j.origin.xyz.0) || !finite3(&j.origin.rpy.0) {
        return Err(joint_err(
            file,
            &j.name,
            format!(
                "origin has a number that is not finite (xyz {:?}, rpy {:?})",
                j.origin.xyz.0, j.origin.rpy.0
            ),
        ));
    }
    let kind = match &j.joint_type {
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        other => {
            return Err(joint_err(
                file,
                &j.name,
                format!("type {other:?} is not supported (revolute, continuous, prismatic, fixed)"),
            ));
        }
    };
    let axis = Vector3::from(j.axis.xyz.0);
    if kind != JointKind::Fixed && (!finite3(&j.axis.xyz.0) || axis.norm() < 1e-9) {
        return Err(joint_err(
            file,
            &j.name,
            format!("axis {:?} is not a direction", j.axis.xyz.0),
        ));
    }
    let (lower, upper) = joint_limits(file, j, kind)?;
    let mimic = read_mimic(file, robot, j)?;
    Ok(Joint {
        name: j.name.clone(),
        kind,
        parent,
        child,
        origin_rot: rpy_to_matrix(j.origin.rpy.0),
        origin_pos: Vector3::from(j.origin.xyz.0),
        axis: if kind == JointKind::Fixed {
            Vector3::z()
        } else {
            axis.normalize()
        },
        lower,
        upper,
        effort: j.limit.effort,
        velocity: j.limit.velocity,
        mimic,
        drive: Drive::Fixed,
    })
}

/// A joint's limits: unbounded for continuous joints, zero for fixed ones, else as written
/// (lower <= upper).
fn joint_limits(file: &Path, j: &urdf_rs::Joint, kind: JointKind) -> Result<(f64, f64), HandError> {
    let (lower, upper) = (j.limit.lower, j.limit.upper);
    if lower.is_nan() || upper.is_nan() {
        return Err(joint_err(
            file,
            &j.name,
            format!("limit is not a number (lower {lower}, upper {upper})"),
        ));
    }
    match kind {
        JointKind::Continuous => Ok((f64::NEG_INFINITY, f64::INFINITY)),
        JointKind::Fixed => Ok((0.0, 0.0)),
        _ if lower > upper => Err(joint_err(
            file,
            &j.name,
            format!("lower limit {lower} is above upper limit {upper}"),
        )),
        _ => Ok((lower, upper)),
    }
}

/// A joint's mimic (master joint, multiplier, offset), checked.
fn read_mimic(
    file: &Path,
    robot: &urdf_rs::Robot,
    j: &urdf_rs::Joint,
) -> Result<Option<(String, f64, f64)>, HandError> {
    let Some(m) = &j.mimic else {
        return Ok(None);
    };
    let mult = m.multiplier.unwrap_or(1.0);
    let off = m.offset.unwrap_or(0.0);
    if !mult.is_finite() || !off.is_finite() {
        return Err(joint_err(
            file,
            &j.name,
            "mimic multiplier or offset is not finite".into(),
        ));
    }
    if !robot.joints.iter().any(|o| o.name == m.joint) {
        return Err(joint_err(
            file,
            &j.name,
            format!("mimics joint {:?}, which is not defined", m.joint),
        ));
    }
    Ok(Some((m.joint.clone(), mult, off)))
}

/// The one root link (the only link without a parent joint), with every link reachable from
/// it (else the joints form a cycle).
fn find_root(
    file: &Path,
    links: &[Link],
    joints: &[Joint],
    parent_of: &BTreeMap<usize, String>,
) -> Result<usize, HandError> {
    let roots: Vec<usize> = (0..links.len())
        .filter(|i| !parent_of.contains_key(i))
        .collect();
    let root = match roots.as_slice() {
        [r] => *r,
        [] => {
            let in_cycle = joints
                .first()
                .map(|j| links[j.child].name.clone())
                .unwrap_or_default();
            return Err(tree_err(
                file,
                format!("no root link: the joints form a cycle (through link {in_cycle:?})"),
            ));
        }
        [a, b, ..] => {
            return Err(tree_err(
                file,
                format!(
                    "two root links ({:?} and {:?}): every link but one needs a parent joint",
                    links[*a].name, links[*b].name
                ),
            ));
        }
    };
    let mut seen = vec![false; links.len()];
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        seen[l] = true;
        for j in joints.iter().filter(|j| j.parent == l) {
            if !seen[j.child] {
                stack.push(j.child);
            }
        }
    }
    if let Some(l) = seen.iter().position(|s| !s) {
        return Err(tree_err(
            file,
            format!(
                "link {:?} is not connected to the root {:?}: the joints form a cycle through it",
                links[l].name, links[root].name
            ),
        ));
    }
    Ok(root)
}

/// Where a mesh filename points: `package://pkg/rest` is looked up as `rest` under the URDF's
/// folder and its parents; `file://` and plain paths are taken relative to the URDF.
fn resolve_mesh(urdf: &Path, filename: &str) -> Option<PathBuf> {
    let dir = urdf.parent().unwrap_or(Path::new("."));
    if let Some(rest) = filename.strip_prefix("package://") {
        let rest = rest.split_once('/').map(|(_, r)| r).unwrap_or(rest);
        let mut d = Some(dir);
        while let Some(cur) = d {
            let p = cur.join(rest);
            if p.is_file() {
                return Some(p);
            }
            d = cur.parent();
        }
        return Some(dir.join(rest));
    }
    let f = filename.strip_prefix("file://").unwrap_or(filename);
    let p = Path::new(f);
    Some(if p.is_absolute() {
        p.to_path_buf()
    } else {
        dir.join(p)
    })
}
