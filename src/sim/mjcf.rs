//! MJCF scenes: the hand (from its model: links, joints with limits, collision primitives,
//! J1-J2 coupling as joint equalities, position actuators) on a 6-DoF actuated base, the
//! placed objects (primitives as MuJoCo geoms, composites as several geoms, everything else
//! as convex hulls) with their masses and friction, and a table.
//!
//! Angles are radians (`<compiler angle="radian"/>`). The base is three world slides and
//! three hinges about the axes of a frame turned to the grasp's rotation, so that small
//! hinge angles are small turns about the pre-grasp orientation (no gimbal lock).

use std::fmt::Write;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::hand::{Drive, HandModel, JointKind, Shape};
use crate::object::{ObjectModel, ShapeSpec};
use crate::scene::PlacedBody;

/// Physics settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimOptions {
    /// Time step (s); 1/200 by default (the protocol runs at 120-240 Hz).
    pub timestep: f64,
    /// Position gain of the finger actuators (N m / rad).
    pub finger_kp: f64,
    /// Position gain of the base slides (N / m).
    pub base_kp: f64,
    /// Position gain of the base hinges (N m / rad).
    pub base_rot_kp: f64,
    /// Sliding friction between hand and objects.
    pub friction: f64,
    /// Joint damping of the fingers (N m s / rad).
    pub finger_damping: f64,
    /// Most convex pieces a non-convex object without MuJoCo primitives (torus, mug mesh,
    /// smooth union) is decomposed into (VHACD); 1 keeps one convex hull of the whole object.
    pub hull_pieces: usize,
    /// The decomposition's error bound (m): how far its pieces may reach outside the object
    /// (one-sided Hausdorff); finer decompositions are tried until it holds or
    /// `hull_pieces` is spent.
    pub hull_error: f64,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            timestep: 0.005,
            finger_kp: 3.0,
            base_kp: 3000.0,
            base_rot_kp: 300.0,
            friction: 1.0,
            finger_damping: 0.1,
            hull_pieces: 8,
            hull_error: 0.002,
        }
    }
}

fn v3(v: &Vector3<f64>) -> String {
    format!("{} {} {}", v.x, v.y, v.z)
}

fn quat(m: &Matrix3<f64>) -> String {
    let q = UnitQuaternion::from_matrix(m);
    format!("{} {} {} {}", q.w, q.i, q.j, q.k)
}

fn uquat(q: &UnitQuaternion<f64>) -> String {
    format!("{} {} {} {}", q.w, q.i, q.j, q.k)
}

/// The MuJoCo name of hand joint `name`.
pub fn joint_name(name: &str) -> String {
    format!("j_{name}")
}

/// The scene for one placement: `hand` should be built with coupled mimic joints and rooted
/// where synthesis rooted it; `base_rot` is the rotation the base hinges turn about.
pub fn scene_xml(
    hand: &HandModel,
    base_rot: &Matrix3<f64>,
    objects: &[PlacedBody],
    opts: &SimOptions,
) -> String {
    let mut x = String::new();
    let _ = writeln!(x, "<mujoco model=\"multigrasp\">");
    let _ = writeln!(x, "  <compiler angle=\"radian\" autolimits=\"true\"/>");
    let _ = writeln!(
        x,
        "  <option timestep=\"{}\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"10\" jacobian=\"sparse\"/>",
        opts.timestep
    );
    let _ = writeln!(x, "  <default>");
    let _ = writeln!(
        x,
        "    <geom friction=\"{} 0.005 0.0001\" condim=\"4\" solref=\"0.01 1\"/>",
        opts.friction
    );
    let _ = writeln!(x, "  </default>");
    // Convex hulls of shapes MuJoCo has no primitive for.
    let _ = writeln!(x, "  <asset>");
    let mut geoms: Vec<Vec<String>> = Vec::new();
    for (j, o) in objects.iter().enumerate() {
        let mut g = Vec::new();
        let mut meshes = Vec::new();
        object_geoms(&o.model, j, opts, &mut g, &mut meshes);
        for (name, verts) in meshes {
            let _ = write!(x, "    <mesh name=\"{name}\" vertex=\"");
            for v in verts {
                let _ = write!(x, "{} {} {} ", v.x, v.y, v.z);
            }
            let _ = writeln!(x, "\"/>");
        }
        geoms.push(g);
    }
    let _ = writeln!(x, "  </asset>");
    let _ = writeln!(x, "  <worldbody>");
    let _ = writeln!(
        x,
        "    <geom name=\"table\" type=\"plane\" size=\"1 1 0.05\" contype=\"2\" conaffinity=\"1\"/>"
    );
    // The base: world slides, then hinges about a frame turned to the grasp rotation.
    let _ = writeln!(x, "    <body name=\"base\" gravcomp=\"1\">");
    for (axis, name) in [("1 0 0", "x"), ("0 1 0", "y"), ("0 0 1", "z")] {
        let _ = writeln!(
            x,
            "      <joint name=\"base_{name}\" type=\"slide\" axis=\"{axis}\" damping=\"50\"/>"
        );
    }
    let _ = writeln!(
        x,
        "      <inertial pos=\"0 0 0\" mass=\"0.5\" diaginertia=\"0.001 0.001 0.001\"/>"
    );
    let _ = writeln!(
        x,
        "      <body name=\"wrist\" quat=\"{}\" gravcomp=\"1\">",
        quat(base_rot)
    );
    for (axis, name) in [("1 0 0", "rx"), ("0 1 0", "ry"), ("0 0 1", "rz")] {
        let _ = writeln!(
            x,
            "        <joint name=\"base_{name}\" type=\"hinge\" axis=\"{axis}\" damping=\"5\"/>"
        );
    }
    let _ = writeln!(
        x,
        "        <inertial pos=\"0 0 0\" mass=\"0.2\" diaginertia=\"0.0005 0.0005 0.0005\"/>"
    );
    // The hand's root frame is the wrist frame: at the base position, turned to base_rot.
    let _ = writeln!(
        x,
        "        <body name=\"h_{}\" gravcomp=\"1\">",
        hand.links[0].name
    );
    write_link(&mut x, hand, 0, 5, opts);
    let _ = writeln!(x, "        </body>");
    let _ = writeln!(x, "      </body>");
    let _ = writeln!(x, "    </body>");
    for (j, (o, g)) in objects.iter().zip(&geoms).enumerate() {
        let m = &o.model;
        // The object's own inertia about its centre of mass (object frame), floored so a
        // degenerate sliver stays simulable.
        let mass = m.mass.max(1e-3);
        let floor = 1e-9;
        let i = m.inertia * (mass / m.mass.max(1e-12));
        let inertia = format!(
            "{} {} {} {} {} {}",
            i[(0, 0)].max(floor),
            i[(1, 1)].max(floor),
            i[(2, 2)].max(floor),
            i[(0, 1)],
            i[(0, 2)],
            i[(1, 2)]
        );
        let _ = writeln!(
            x,
            "    <body name=\"obj{j}\" pos=\"{}\" quat=\"{}\">",
            v3(&o.pos),
            uquat(&o.rot)
        );
        let _ = writeln!(x, "      <freejoint name=\"obj{j}_free\"/>");
        let _ = writeln!(
            x,
            "      <inertial pos=\"{}\" mass=\"{mass}\" fullinertia=\"{inertia}\"/>",
            v3(&m.centre),
        );
        for line in g {
            let _ = writeln!(x, "      {line}");
        }
        let _ = writeln!(x, "    </body>");
    }
    let _ = writeln!(x, "  </worldbody>");
    // Coupled joints (URDF mimic) as equalities: joint1 = offset + multiplier * joint2.
    let _ = writeln!(x, "  <equality>");
    for j in &hand.joints {
        if let (
            Drive::Mimic {
                dof,
                multiplier,
                offset,
            },
            Some(_),
        ) = (j.drive, &j.mimic)
        {
            let master = &hand.joints[hand.dofs[dof].joint].name;
            let _ = writeln!(
                x,
                "    <joint joint1=\"{}\" joint2=\"{}\" polycoef=\"{offset} {multiplier} 0 0 0\"/>",
                joint_name(&j.name),
                joint_name(master)
            );
        }
    }
    let _ = writeln!(x, "  </equality>");
    let _ = writeln!(x, "  <actuator>");
    for name in ["x", "y", "z"] {
        let _ = writeln!(
            x,
            "    <position name=\"a_base_{name}\" joint=\"base_{name}\" kp=\"{}\"/>",
            opts.base_kp
        );
    }
    for name in ["rx", "ry", "rz"] {
        let _ = writeln!(
            x,
            "    <position name=\"a_base_{name}\" joint=\"base_{name}\" kp=\"{}\"/>",
            opts.base_rot_kp
        );
    }
    for d in &hand.dofs {
        let _ = writeln!(
            x,
            "    <position name=\"a_{}\" joint=\"{}\" kp=\"{}\" ctrlrange=\"{} {}\"/>",
            d.name,
            joint_name(&d.name),
            opts.finger_kp,
            d.lower,
            d.upper
        );
    }
    let _ = writeln!(x, "  </actuator>");
    let _ = writeln!(x, "</mujoco>");
    x
}

fn write_link(x: &mut String, hand: &HandModel, l: usize, indent: usize, opts: &SimOptions) {
    let pad = " ".repeat(2 * indent);
    let link = &hand.links[l];
    let mass = link.mass.max(1e-3);
    let i = link.inertia;
    let diag = [i[0].max(1e-7), i[3].max(1e-7), i[5].max(1e-7)];
    let _ = writeln!(
        x,
        "{pad}<inertial pos=\"{}\" mass=\"{mass}\" diaginertia=\"{} {} {}\"/>",
        v3(&link.com),
        diag[0],
        diag[1],
        diag[2]
    );
    for (k, p) in link.geometry.iter().enumerate() {
        let (ty, size) = match p.shape {
            Shape::Sphere { radius } => ("sphere", format!("{radius}")),
            Shape::Capsule {
                radius,
                half_length,
            } => ("capsule", format!("{radius} {half_length}")),
            Shape::Cylinder {
                radius,
                half_length,
            } => ("cylinder", format!("{radius} {half_length}")),
            Shape::Box { half } => ("box", format!("{} {} {}", half[0], half[1], half[2])),
        };
        let _ = writeln!(
            x,
            "{pad}<geom name=\"g_{}_{k}\" type=\"{ty}\" size=\"{size}\" pos=\"{}\" quat=\"{}\" contype=\"1\" conaffinity=\"2\"/>",
            link.name,
            v3(&p.pos),
            quat(&p.rot)
        );
    }
    for &c in &hand.children[l] {
        let j = &hand.joints[hand.links[c].joint.expect("child has a joint")];
        let _ = writeln!(
            x,
            "{pad}<body name=\"h_{}\" pos=\"{}\" quat=\"{}\" gravcomp=\"1\">",
            hand.links[c].name,
            v3(&j.origin_pos),
            quat(&j.origin_rot)
        );
        let inner = " ".repeat(2 * (indent + 1));
        let kind = match j.kind {
            JointKind::Revolute | JointKind::Continuous => Some("hinge"),
            JointKind::Prismatic => Some("slide"),
            JointKind::Fixed => None,
        };
        let locked = matches!(j.drive, Drive::Locked(_) | Drive::Fixed);
        if let (Some(kind), false) = (kind, locked) {
            let range = if j.lower.is_finite() && j.upper.is_finite() {
                format!(" range=\"{} {}\"", j.lower, j.upper)
            } else {
                String::new()
            };
            let _ = writeln!(
                x,
                "{inner}<joint name=\"{}\" type=\"{kind}\" axis=\"{}\"{range} damping=\"{}\" armature=\"0.0005\"/>",
                joint_name(&j.name),
                v3(&j.axis),
                opts.finger_damping
            );
        }
        write_link(x, hand, c, indent + 1, opts);
        let _ = writeln!(x, "{pad}</body>");
    }
}

/// MuJoCo geoms for an object: primitives where MuJoCo has them, the parts of (hard) unions
/// of primitives, and for everything else (meshes, tori, smooth unions) the convex pieces of
/// its decomposition as vertex meshes.
fn object_geoms(
    m: &ObjectModel,
    j: usize,
    opts: &SimOptions,
    out: &mut Vec<String>,
    meshes: &mut Vec<(String, Vec<Vector3<f64>>)>,
) {
    let attrs = "contype=\"2\" conaffinity=\"3\"";
    match primitive_parts(m) {
        Some(parts) => {
            for (k, (ty, size, rot, pos)) in parts.into_iter().enumerate() {
                out.push(format!(
                    "<geom name=\"o{j}_{k}\" type=\"{ty}\" size=\"{size}\" pos=\"{}\" quat=\"{}\" {attrs}/>",
                    v3(&pos),
                    quat(&rot)
                ));
            }
        }
        None => {
            // The convex pieces of the decomposition (one hull when the object is nearly
            // convex).
            let decomposition = m.convex_decomposition(opts.hull_pieces, opts.hull_error);
            for (k, verts) in decomposition.pieces.iter().enumerate() {
                let name = format!("hull{j}_{k}");
                meshes.push((name.clone(), verts.clone()));
                out.push(format!(
                    "<geom name=\"o{j}_hull{k}\" type=\"mesh\" mesh=\"{name}\" {attrs}/>"
                ));
            }
        }
    }
}

/// The object as MuJoCo primitives (a primitive, or a hard union of transformed ones), or
/// `None` when it needs a convex decomposition.
fn primitive_parts(m: &ObjectModel) -> Option<Vec<Part>> {
    let mut ok = true;
    let mut parts = Vec::new();
    collect_parts(
        &m.def.shape,
        &Matrix3::identity(),
        &Vector3::zeros(),
        m.def.scale,
        &mut parts,
        &mut ok,
    );
    ok.then_some(parts)
}

/// How an object enters the simulator: `None` when as MuJoCo primitives (their count
/// alongside), else its convex decomposition under `opts`.
pub fn collision_geometry(
    m: &ObjectModel,
    opts: &SimOptions,
) -> (usize, Option<std::sync::Arc<crate::object::Decomposition>>) {
    match primitive_parts(m) {
        Some(parts) => (parts.len(), None),
        None => {
            let d = m.convex_decomposition(opts.hull_pieces, opts.hull_error);
            (d.pieces.len(), Some(d))
        }
    }
}

type Part = (&'static str, String, Matrix3<f64>, Vector3<f64>);

fn collect_parts(
    s: &ShapeSpec,
    rot: &Matrix3<f64>,
    pos: &Vector3<f64>,
    scale: f64,
    out: &mut Vec<Part>,
    ok: &mut bool,
) {
    match s {
        ShapeSpec::Sphere { radius } => {
            out.push(("sphere", format!("{}", radius * scale), *rot, *pos))
        }
        ShapeSpec::Box { half_extents: h }
        | ShapeSpec::RoundedBox {
            half_extents: h, ..
        } => out.push((
            "box",
            format!("{} {} {}", h[0] * scale, h[1] * scale, h[2] * scale),
            *rot,
            *pos,
        )),
        ShapeSpec::Cylinder { radius, height } => out.push((
            "cylinder",
            format!("{} {}", radius * scale, height * scale / 2.0),
            *rot,
            *pos,
        )),
        ShapeSpec::Capsule { radius, length } => out.push((
            "capsule",
            format!("{} {}", radius * scale, length * scale / 2.0),
            *rot,
            *pos,
        )),
        ShapeSpec::Ellipsoid { radii: r } => out.push((
            "ellipsoid",
            format!("{} {} {}", r[0] * scale, r[1] * scale, r[2] * scale),
            *rot,
            *pos,
        )),
        ShapeSpec::Union { parts } => {
            for p in parts {
                collect_parts(p, rot, pos, scale, out, ok);
            }
        }
        ShapeSpec::Transform { xyz, rpy, shape } => {
            let r = crate::hand::rpy_to_matrix(*rpy);
            let p = pos + rot * (Vector3::from(*xyz) * scale);
            collect_parts(shape, &(rot * r), &p, scale, out, ok);
        }
        ShapeSpec::Scale { factor, shape } => {
            collect_parts(shape, rot, pos, scale * factor, out, ok)
        }
        _ => *ok = false,
    }
}
