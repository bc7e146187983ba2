//! Specialist bins (Sec. III-B and IV of the paper): grasps are clustered by the direction
//! of the line joining the object centres in the hand's frame. The line is taken in the palm
//! plane of the hand's root frame, as an orientation (a line has no sign, so it is folded
//! to [0, 180) degrees from the fingers' direction), and cut into four bins of 45 degrees:
//! bin 0 along the fingers (and the forearm), bin 2 across the palm, bins 1 and 3 the
//! diagonals. Its angle out of the palm plane is kept beside it. A single object has no line:
//! bin -1.

use nalgebra::{Matrix3, Vector3};

use crate::hand::HandModel;

/// Bins of a line's orientation in the palm plane.
pub const BINS: i32 = 4;

/// The palm plane of a hand in its root frame: the palm normal, the fingers' direction in
/// the plane and the third axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PalmAxes {
    /// Palmar direction (unit).
    pub normal: Vector3<f64>,
    /// The root frame's z axis (the fingers' direction of the shipped hand) in the plane.
    pub forward: Vector3<f64>,
    /// `normal x forward`.
    pub side: Vector3<f64>,
}

impl PalmAxes {
    /// The axes of `hand` at its zero pose: the palm link's palmar direction in the root
    /// frame.
    pub fn of(hand: &HandModel) -> PalmAxes {
        let palm = hand.palm_link.unwrap_or(0);
        let mut ws = hand.workspace();
        hand.forward(&hand.zero_state(), &mut ws);
        PalmAxes::from_normal(ws.rot[palm] * hand.palm_normal)
    }

    /// The axes of a palm normal (root frame): `forward` is the z axis projected onto the
    /// plane, or the x axis where the normal is along z.
    pub fn from_normal(normal: Vector3<f64>) -> PalmAxes {
        let normal = normal.normalize();
        let onto = |a: Vector3<f64>| a - normal * normal.dot(&a);
        let mut forward = onto(Vector3::z());
        if forward.norm() < 1e-6 {
            forward = onto(Vector3::x());
        }
        let forward = forward.normalize();
        PalmAxes {
            normal,
            forward,
            side: normal.cross(&forward),
        }
    }
}

/// A grasp's bin and the line's angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineBin {
    /// 0..BINS, or -1 without a line.
    pub bin: i32,
    /// Orientation of the line in the palm plane from `forward` towards `side`, in [0, 180).
    pub azimuth_deg: f64,
    /// Angle of the line out of the palm plane, in [0, 90].
    pub elevation_deg: f64,
}

impl LineBin {
    /// A grasp of one object (or of objects at one point): no line, bin -1, NaN angles.
    pub const NONE: LineBin = LineBin {
        bin: -1,
        azimuth_deg: f64::NAN,
        elevation_deg: f64::NAN,
    };
}

/// The bin of the line from `a` to `b` (object centres, world frame) seen from a hand whose
/// root is rotated by `rot` (hand to world).
pub fn line_bin(
    axes: &PalmAxes,
    rot: &Matrix3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
) -> LineBin {
    let d = rot.transpose() * (b - a);
    let len = d.norm();
    if len < 1e-9 {
        return LineBin::NONE;
    }
    let d = d / len;
    let (x, y, z) = (d.dot(&axes.forward), d.dot(&axes.side), d.dot(&axes.normal));
    let azimuth_deg = y.atan2(x).to_degrees().rem_euclid(180.0);
    let elevation_deg = z.abs().min(1.0).asin().to_degrees();
    LineBin {
        bin: ((azimuth_deg / (180.0 / f64::from(BINS))).round() as i32).rem_euclid(BINS),
        azimuth_deg,
        elevation_deg,
    }
}
