//! The kinematic tree of a hand and its degrees of freedom.
//!
//! Links are stored parents first (depth-first from the root, children in file order), so
//! forward kinematics is one pass forwards and its gradient one pass backwards. Each
//! non-root link has exactly one parent joint. A joint is driven by a degree of freedom of
//! the state, follows another joint (URDF `mimic`, when coupled), is locked at a value, or
//! is fixed.

use std::collections::BTreeMap;
use std::path::PathBuf;

use nalgebra::{Matrix3, Vector3};

use super::HandError;
use super::geometry::Primitive;

/// Joint types multigrasp handles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about an axis, with limits.
    Revolute,
    /// Rotation about an axis, unlimited.
    Continuous,
    /// Translation along an axis, with limits.
    Prismatic,
    /// No motion.
    Fixed,
}

/// What sets a joint's value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Drive {
    /// `q[dof]` of the state.
    Dof(usize),
    /// `multiplier * q[dof] + offset` (a coupled mimic joint).
    Mimic {
        /// The master's degree of freedom.
        dof: usize,
        /// Multiplier.
        multiplier: f64,
        /// Offset.
        offset: f64,
    },
    /// A constant.
    Locked(f64),
    /// A fixed joint.
    Fixed,
}

/// A joint of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// URDF name.
    pub name: String,
    /// Type.
    pub kind: JointKind,
    /// Parent link index.
    pub parent: usize,
    /// Child link index.
    pub child: usize,
    /// Rotation of the joint frame in the parent frame.
    pub origin_rot: Matrix3<f64>,
    /// Position of the joint frame in the parent frame.
    pub origin_pos: Vector3<f64>,
    /// Unit axis in the joint (child) frame.
    pub axis: Vector3<f64>,
    /// Lower limit (rad or m; -inf when unlimited).
    pub lower: f64,
    /// Upper limit (rad or m; +inf when unlimited).
    pub upper: f64,
    /// Effort limit (N m or N).
    pub effort: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// The URDF mimic: (master joint, multiplier, offset).
    pub mimic: Option<(String, f64, f64)>,
    /// What sets its value.
    pub drive: Drive,
}

/// A link of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    /// URDF name.
    pub name: String,
    /// Parent link index (`None` for the root).
    pub parent: Option<usize>,
    /// Index of the joint from the parent.
    pub joint: Option<usize>,
    /// Collision primitives in the link frame.
    pub geometry: Vec<Primitive>,
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass in the link frame.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass (ixx, ixy, ixz, iyy, iyz, izz), link frame axes.
    pub inertia: [f64; 6],
}

/// A degree of freedom of the hand state.
#[derive(Debug, Clone, PartialEq)]
pub struct Dof {
    /// The joint it drives.
    pub joint: usize,
    /// The joint's name.
    pub name: String,
    /// Lower limit.
    pub lower: f64,
    /// Upper limit.
    pub upper: f64,
}

/// A keypoint: a named point attached to a link.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct KeypointDef {
    /// Name.
    pub name: String,
    /// Link it is attached to.
    pub link: String,
    /// Position in the link frame.
    pub xyz: [f64; 3],
}

/// How mimic joints are treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MimicMode {
    /// A mimic joint follows its master (execution; the real hand's tendon coupling).
    #[default]
    Coupled,
    /// A mimic joint is a degree of freedom of its own (synthesis may do this).
    Independent,
}

/// Choices made when a URDF becomes a model.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HandOptions {
    /// The link whose pose is the free root pose (default: the URDF root). Links above it
    /// are dropped.
    pub root: Option<String>,
    /// Joints held at a value.
    pub locked: BTreeMap<String, f64>,
    /// Lock the sidecar's `wrist_joints` at 0.
    pub lock_wrist: bool,
    /// Mimic joints coupled or independent.
    pub mimic: MimicMode,
}

impl HandOptions {
    /// The setting synthesis uses: the palm is the root, mimic joints are independent.
    pub fn synthesis(palm: &str) -> HandOptions {
        HandOptions {
            root: Some(palm.to_string()),
            mimic: MimicMode::Independent,
            ..HandOptions::default()
        }
    }
}

/// A validated URDF, before options are applied.
#[derive(Debug, Clone)]
pub(crate) struct RawTree {
    pub file: PathBuf,
    pub name: String,
    pub links: Vec<Link>,
    pub joints: Vec<Joint>,
    pub root: usize,
}

/// A hand: kinematic tree, degrees of freedom, keypoints.
#[derive(Debug, Clone)]
pub struct HandModel {
    /// Robot name from the URDF.
    pub name: String,
    /// Where it was loaded from.
    pub file: PathBuf,
    /// Links, parents first; `links[0]` is the root.
    pub links: Vec<Link>,
    /// Joints; `links[i].joint` indexes them.
    pub joints: Vec<Joint>,
    /// Degrees of freedom, in state order.
    pub dofs: Vec<Dof>,
    /// Keypoints.
    pub keypoints: Vec<KeypointDef>,
    /// The palm link, if known.
    pub palm_link: Option<usize>,
    /// Palmar direction in the palm link frame.
    pub palm_normal: Vector3<f64>,
    /// Wrist joints named by the sidecar.
    pub wrist_joints: Vec<String>,
    /// Children of each link.
    pub(crate) children: Vec<Vec<usize>>,
    /// For each link, the joints from the root down to it that move it.
    pub(crate) chain: Vec<Vec<usize>>,
}

impl HandModel {
    /// A digest of the model's content (links, joints, limits, geometry, keypoints; not the
    /// path it was loaded from): 16 hex digits of BLAKE3 over its full description. Grasps
    /// tables carry it, so a grasp is never measured or simulated on an edited hand.
    pub fn content_hash(&self) -> String {
        let mut m = self.clone();
        m.file = PathBuf::new();
        blake3::hash(format!("{m:?}").as_bytes()).to_hex()[..16].to_string()
    }

    /// Length of a state vector: 3 + 6 + number of dofs.
    pub fn state_len(&self) -> usize {
        9 + self.dofs.len()
    }

    /// Index of a link by name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Index of a joint by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Leaf links (no children): the fingertips of a hand.
    pub fn leaves(&self) -> Vec<usize> {
        (0..self.links.len())
            .filter(|&l| self.children[l].is_empty())
            .collect()
    }

    /// Joint values from a state's `q`.
    #[inline]
    pub fn joint_value(&self, joint: usize, q: &[f64]) -> f64 {
        match self.joints[joint].drive {
            Drive::Dof(k) => q[k],
            Drive::Mimic {
                dof,
                multiplier,
                offset,
            } => multiplier * q[dof] + offset,
            Drive::Locked(v) => v,
            Drive::Fixed => 0.0,
        }
    }

    /// The identity pose with all joints at 0 clamped into their limits.
    pub fn zero_state(&self) -> Vec<f64> {
        let mut s = vec![0.0; self.state_len()];
        s[3] = 1.0;
        s[7] = 1.0;
        for (k, d) in self.dofs.iter().enumerate() {
            s[9 + k] = 0.0f64.clamp(d.lower, d.upper);
        }
        s
    }

    /// Applies options to a validated tree: re-root it, lock joints, give every moving
    /// joint its drive (a dof, a lock, or a mimic of a dof), then keypoints and the palm.
    pub(crate) fn build(
        raw: RawTree,
        keypoints: Vec<KeypointDef>,
        palm: (Option<String>, Option<[f64; 3]>),
        wrist_joints: Vec<String>,
        opts: &HandOptions,
    ) -> Result<HandModel, HandError> {
        let root = raw.root_for(opts)?;
        let locked = raw.locked_joints(opts, &wrist_joints)?;
        let (links, mut joints) = raw.rerooted(root);
        let dofs = assign_drives(&mut joints, &locked, opts.mimic);
        if opts.mimic == MimicMode::Coupled {
            couple_mimics(&raw.file, &mut joints, &links, &locked)?;
        }
        let (children, chain) = children_and_chains(&links, &joints);
        let keypoints = if keypoints.is_empty() {
            derived_keypoints(&links, &joints, &children)
        } else {
            raw.surviving_keypoints(keypoints, &links)?
        };
        let palm_link = match &palm.0 {
            Some(name) => Some(palm_link_index(&raw.file, &links, name)?),
            None => None,
        };
        let mut model = HandModel {
            name: raw.name,
            file: raw.file,
            links,
            joints,
            dofs,
            keypoints,
            palm_link,
            palm_normal: Vector3::new(0.0, -1.0, 0.0),
            wrist_joints,
            children,
            chain,
        };
        model.palm_normal = match palm.1 {
            Some(n) => Vector3::from(n).normalize(),
            None => model.derived_palm_normal(),
        };
        Ok(model)
    }

    /// Without a sidecar: the mean palmar direction of the palm's child chains, expressed in
    /// the palm (or root) frame at the zero pose.
    fn derived_palm_normal(&self) -> Vector3<f64> {
        let palm = self.palm_link.unwrap_or(0);
        let mut ws = self.workspace();
        let zero = self.zero_state();
        self.forward(&zero, &mut ws);
        let mut sum = Vector3::zeros();
        for l in 0..self.links.len() {
            if let Some(n) = self.palmar_direction(l)
                && self.is_descendant(l, palm)
                && l != palm
            {
                sum += ws.rot[palm].transpose() * (ws.rot[l] * n);
            }
        }
        if sum.norm() > 1e-9 {
            sum.normalize()
        } else {
            Vector3::new(0.0, -1.0, 0.0)
        }
    }

    /// Whether `l` is `ancestor` or below it.
    pub fn is_descendant(&self, mut l: usize, ancestor: usize) -> bool {
        loop {
            if l == ancestor {
                return true;
            }
            match self.links[l].parent {
                Some(p) => l = p,
                None => return false,
            }
        }
    }

    /// The palmar side of a link in its own frame: the direction its nearest moving parent
    /// joint (with an axis across the link) pushes its long axis; `None` for links that
    /// nothing moves or that have no collision geometry.
    pub fn palmar_direction(&self, l: usize) -> Option<Vector3<f64>> {
        let link = &self.links[l];
        let prim = link.geometry.first()?;
        let long = prim.rot * Vector3::z();
        // Walk up to the nearest movable joint whose axis is not along the link.
        let mut cur = l;
        let mut to_link = Matrix3::identity(); // rotation from `cur` frame to link l frame
        loop {
            let ji = self.links[cur].joint?;
            let j = &self.joints[ji];
            let axis_in_l = to_link * j.axis;
            if j.kind != JointKind::Fixed && j.kind != JointKind::Prismatic {
                let n = axis_in_l.cross(&long);
                if n.norm() > 0.3 {
                    return Some(n.normalize());
                }
            }
            to_link *= j.origin_rot.transpose();
            cur = j.parent;
        }
    }
}

impl RawTree {
    fn tree_err(&self, message: String) -> HandError {
        HandError::Tree {
            file: self.file.clone(),
            message,
        }
    }

    /// The link the options root the hand at (default: the URDF root).
    fn root_for(&self, opts: &HandOptions) -> Result<usize, HandError> {
        match &opts.root {
            None => Ok(self.root),
            Some(name) => self
                .links
                .iter()
                .position(|l| &l.name == name)
                .ok_or_else(|| {
                    self.tree_err(format!("root link {name:?} is not a link of this hand"))
                }),
        }
    }

    /// The joints held at a value: the options' locks and, with `lock_wrist`, the wrist
    /// joints at 0; each must be a joint of the hand.
    fn locked_joints(
        &self,
        opts: &HandOptions,
        wrist_joints: &[String],
    ) -> Result<BTreeMap<String, f64>, HandError> {
        let mut locked = opts.locked.clone();
        if opts.lock_wrist {
            for w in wrist_joints {
                locked.entry(w.clone()).or_insert(0.0);
            }
        }
        for name in locked.keys() {
            if !self.joints.iter().any(|j| &j.name == name) {
                return Err(
                    self.tree_err(format!("locked joint {name:?} is not a joint of this hand"))
                );
            }
        }
        Ok(locked)
    }

    /// Links and joints in depth-first order from `root` (children in the file order of
    /// their joints), re-indexed; links above the root are dropped.
    fn rerooted(&self, root: usize) -> (Vec<Link>, Vec<Joint>) {
        let mut kids: Vec<Vec<usize>> = vec![Vec::new(); self.links.len()];
        for (ji, j) in self.joints.iter().enumerate() {
            kids[j.parent].push(ji);
        }
        let mut order: Vec<usize> = Vec::new(); // old link indices
        let mut via: Vec<Option<usize>> = Vec::new(); // old joint index into each
        let mut stack: Vec<(usize, Option<usize>)> = vec![(root, None)];
        while let Some((l, j)) = stack.pop() {
            order.push(l);
            via.push(j);
            for &ji in kids[l].iter().rev() {
                stack.push((self.joints[ji].child, Some(ji)));
            }
        }
        let new_index: BTreeMap<usize, usize> =
            order.iter().enumerate().map(|(n, &o)| (o, n)).collect();
        let mut links = Vec::with_capacity(order.len());
        let mut joints: Vec<Joint> = Vec::with_capacity(order.len());
        for (n, (&old, &j)) in order.iter().zip(&via).enumerate() {
            let mut link = self.links[old].clone();
            match j {
                None => {
                    link.parent = None;
                    link.joint = None;
                }
                Some(ji) => {
                    let mut joint = self.joints[ji].clone();
                    joint.parent = new_index[&joint.parent];
                    joint.child = n;
                    link.parent = Some(joint.parent);
                    link.joint = Some(joints.len());
                    joints.push(joint);
                }
            }
            links.push(link);
        }
        (links, joints)
    }

    /// The sidecar's keypoints on links that survived re-rooting; each must name a link of
    /// the URDF.
    fn surviving_keypoints(
        &self,
        keypoints: Vec<KeypointDef>,
        links: &[Link],
    ) -> Result<Vec<KeypointDef>, HandError> {
        for k in &keypoints {
            if !self.links.iter().any(|l| l.name == k.link) {
                return Err(HandError::Spec {
                    file: self.file.with_extension("toml"),
                    field: format!("keypoints.{}", k.name),
                    message: format!("link {:?} is not a link of the URDF", k.link),
                });
            }
        }
        Ok(keypoints
            .into_iter()
            .filter(|k| links.iter().any(|l| l.name == k.link))
            .collect())
    }
}

/// Gives each joint its drive: fixed, locked, its own dof, or (coupled mimics) fixed until
/// [`couple_mimics`] resolves it. Returns the dofs in joint order.
fn assign_drives(
    joints: &mut [Joint],
    locked: &BTreeMap<String, f64>,
    mimic: MimicMode,
) -> Vec<Dof> {
    let mut dofs = Vec::new();
    for (ji, j) in joints.iter_mut().enumerate() {
        j.drive = if j.kind == JointKind::Fixed {
            Drive::Fixed
        } else if let Some(&v) = locked.get(&j.name) {
            Drive::Locked(v)
        } else if j.mimic.is_some() && mimic == MimicMode::Coupled {
            Drive::Fixed // resolved by couple_mimics
        } else {
            dofs.push(Dof {
                joint: ji,
                name: j.name.clone(),
                lower: j.lower,
                upper: j.upper,
            });
            Drive::Dof(dofs.len() - 1)
        };
    }
    dofs
}

/// Drives each mimic joint from the dof (or lock) at the end of its mimic chain, composing
/// the multipliers and offsets along the way.
fn couple_mimics(
    file: &std::path::Path,
    joints: &mut [Joint],
    links: &[Link],
    locked: &BTreeMap<String, f64>,
) -> Result<(), HandError> {
    for ji in 0..joints.len() {
        if joints[ji].kind == JointKind::Fixed
            || locked.contains_key(&joints[ji].name)
            || joints[ji].mimic.is_none()
        {
            continue;
        }
        let joint_err = |message: String| HandError::Joint {
            file: file.to_path_buf(),
            joint: joints[ji].name.clone(),
            message,
        };
        // value(cur) = m * value(master) + o, composed along the chain.
        let (mut mult, mut off) = (1.0, 0.0);
        let mut cur = ji;
        let mut steps = 0;
        let drive = loop {
            let Some((master, m, o)) = joints[cur].mimic.clone() else {
                break joints[cur].drive;
            };
            off += mult * o;
            mult *= m;
            let Some(mi) = joints.iter().position(|j| j.name == master) else {
                return Err(joint_err(format!(
                    "mimics joint {master:?}, which is not part of the hand rooted at {:?}",
                    links[0].name
                )));
            };
            cur = mi;
            steps += 1;
            if steps > joints.len() {
                return Err(joint_err("mimic joints form a cycle".into()));
            }
            if joints[cur].mimic.is_none() || locked.contains_key(&joints[cur].name) {
                break joints[cur].drive;
            }
        };
        joints[ji].drive = match drive {
            Drive::Dof(dof) => Drive::Mimic {
                dof,
                multiplier: mult,
                offset: off,
            },
            Drive::Locked(v) => Drive::Locked(mult * v + off),
            _ => Drive::Locked(off),
        };
    }
    Ok(())
}

/// Children of each link, and each link's chain of moving joints from the root.
fn children_and_chains(links: &[Link], joints: &[Joint]) -> (Vec<Vec<usize>>, Vec<Vec<usize>>) {
    let mut children = vec![Vec::new(); links.len()];
    for (i, l) in links.iter().enumerate() {
        if let Some(p) = l.parent {
            children[p].push(i);
        }
    }
    let mut chain: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for i in 1..links.len() {
        let p = links[i].parent.expect("non-root");
        let mut c = chain[p].clone();
        let j = links[i].joint.expect("non-root");
        if !matches!(joints[j].drive, Drive::Fixed | Drive::Locked(_)) {
            c.push(j);
        }
        chain[i] = c;
    }
    (children, chain)
}

/// The index of the sidecar's palm link among the re-rooted links.
fn palm_link_index(file: &std::path::Path, links: &[Link], name: &str) -> Result<usize, HandError> {
    links
        .iter()
        .position(|l| l.name == name)
        .ok_or_else(|| HandError::Spec {
            file: file.with_extension("toml"),
            field: "palm_link".into(),
            message: format!(
                "{name:?} is not a link of the hand rooted at {:?}",
                links[0].name
            ),
        })
}

/// Keypoints of a hand without a sidecar: the root origin, the origin of every link that a
/// joint moves, and the origin of every leaf.
fn derived_keypoints(
    links: &[Link],
    joints: &[Joint],
    children: &[Vec<usize>],
) -> Vec<KeypointDef> {
    let mut out = vec![KeypointDef {
        name: format!("{}_origin", links[0].name),
        link: links[0].name.clone(),
        xyz: [0.0; 3],
    }];
    for (i, l) in links.iter().enumerate().skip(1) {
        let j = &joints[l.joint.expect("non-root")];
        let moved = j.kind != JointKind::Fixed;
        let leaf = children[i].is_empty();
        if moved || leaf {
            out.push(KeypointDef {
                name: format!("{}_origin", l.name),
                link: l.name.clone(),
                xyz: [0.0; 3],
            });
        }
    }
    out
}
