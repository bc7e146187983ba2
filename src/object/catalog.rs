//! The default objects: eight household-sized stand-ins for the Grasp'Em set (bulb,
//! camera, cube, cylinder, duck, knob, mouse, pear), built from primitives so that their
//! signed distances are exact or nearly so and they are watertight by construction, and
//! four held-out geometries for the unseen-geometry split (torus, cone, capsule,
//! superquadric). Sizes in metres; each fits a hand next to another object.

use super::model::{ObjectDef, ObjectSplit};
use super::shapes::ShapeSpec;

fn at(xyz: [f64; 3], shape: ShapeSpec) -> ShapeSpec {
    ShapeSpec::Transform {
        xyz,
        rpy: [0.0; 3],
        shape: Box::new(shape),
    }
}

fn turned(xyz: [f64; 3], rpy: [f64; 3], shape: ShapeSpec) -> ShapeSpec {
    ShapeSpec::Transform {
        xyz,
        rpy,
        shape: Box::new(shape),
    }
}

fn def(name: &str, density: f64, split: ObjectSplit, shape: ShapeSpec) -> ObjectDef {
    ObjectDef {
        name: name.to_string(),
        shape,
        density,
        scale: 1.0,
        split,
    }
}

/// The eight training objects, in catalog order.
pub fn default_objects() -> Vec<ObjectDef> {
    use ObjectSplit::Train;
    vec![
        // A light bulb: glass globe on a screw base.
        def(
            "bulb",
            300.0,
            Train,
            ShapeSpec::SmoothUnion {
                k: 0.008,
                parts: vec![
                    at([0.0, 0.0, 0.012], ShapeSpec::Sphere { radius: 0.028 }),
                    at(
                        [0.0, 0.0, -0.026],
                        ShapeSpec::Cylinder {
                            radius: 0.0125,
                            height: 0.03,
                        },
                    ),
                ],
            },
        ),
        // A compact camera: rounded body with a lens.
        def(
            "camera",
            700.0,
            Train,
            ShapeSpec::Union {
                parts: vec![
                    ShapeSpec::RoundedBox {
                        half_extents: [0.04, 0.0175, 0.026],
                        radius: 0.005,
                    },
                    turned(
                        [0.012, -0.024, 0.0],
                        [std::f64::consts::FRAC_PI_2, 0.0, 0.0],
                        ShapeSpec::Cylinder {
                            radius: 0.013,
                            height: 0.016,
                        },
                    ),
                ],
            },
        ),
        // A 5 cm cube with slightly rounded edges.
        def(
            "cube",
            600.0,
            Train,
            ShapeSpec::RoundedBox {
                half_extents: [0.025, 0.025, 0.025],
                radius: 0.002,
            },
        ),
        // A cylinder, 2.5 cm radius, 8 cm tall.
        def(
            "cylinder",
            500.0,
            Train,
            ShapeSpec::Cylinder {
                radius: 0.025,
                height: 0.08,
            },
        ),
        // A rubber duck: blended body, head and beak.
        def(
            "duck",
            250.0,
            Train,
            ShapeSpec::SmoothUnion {
                k: 0.01,
                parts: vec![
                    ShapeSpec::Ellipsoid {
                        radii: [0.036, 0.026, 0.022],
                    },
                    at(
                        [0.02, 0.0, 0.03],
                        ShapeSpec::Ellipsoid {
                            radii: [0.016, 0.015, 0.016],
                        },
                    ),
                    at(
                        [0.038, 0.0, 0.028],
                        ShapeSpec::Ellipsoid {
                            radii: [0.011, 0.007, 0.004],
                        },
                    ),
                ],
            },
        ),
        // A door knob: wide short cylinder on a stem.
        def(
            "knob",
            700.0,
            Train,
            ShapeSpec::SmoothUnion {
                k: 0.004,
                parts: vec![
                    at(
                        [0.0, 0.0, 0.012],
                        ShapeSpec::Cylinder {
                            radius: 0.028,
                            height: 0.024,
                        },
                    ),
                    at(
                        [0.0, 0.0, -0.016],
                        ShapeSpec::Cylinder {
                            radius: 0.01,
                            height: 0.032,
                        },
                    ),
                ],
            },
        ),
        // A computer mouse.
        def(
            "mouse",
            400.0,
            Train,
            ShapeSpec::Ellipsoid {
                radii: [0.03, 0.05, 0.018],
            },
        ),
        // A pear: two blended spheres and a stalk.
        def(
            "pear",
            900.0,
            Train,
            ShapeSpec::SmoothUnion {
                k: 0.018,
                parts: vec![
                    at([0.0, 0.0, -0.012], ShapeSpec::Sphere { radius: 0.03 }),
                    at([0.0, 0.0, 0.026], ShapeSpec::Sphere { radius: 0.019 }),
                    at(
                        [0.0, 0.0, 0.048],
                        ShapeSpec::Cylinder {
                            radius: 0.0025,
                            height: 0.012,
                        },
                    ),
                ],
            },
        ),
    ]
}

/// The held-out geometries (split `test_geometry`).
pub fn held_out_objects() -> Vec<ObjectDef> {
    use ObjectSplit::TestGeometry;
    vec![
        def(
            "torus",
            500.0,
            TestGeometry,
            ShapeSpec::Torus {
                major: 0.026,
                minor: 0.011,
            },
        ),
        def(
            "cone",
            500.0,
            TestGeometry,
            ShapeSpec::Cone {
                radius: 0.03,
                height: 0.06,
                top_radius: 0.004,
            },
        ),
        def(
            "capsule",
            500.0,
            TestGeometry,
            ShapeSpec::Capsule {
                radius: 0.016,
                length: 0.05,
            },
        ),
        def(
            "rounded_cube",
            500.0,
            TestGeometry,
            ShapeSpec::Superquadric {
                radii: [0.026, 0.026, 0.026],
                e1: 0.4,
                e2: 0.4,
            },
        ),
    ]
}

/// The default held-out pairs for the unseen-combination split: each object with the next
/// in catalog order, cyclically, so that all eight objects appear.
pub fn default_held_out_pairs() -> Vec<[String; 2]> {
    let names: Vec<String> = default_objects().into_iter().map(|d| d.name).collect();
    (0..names.len())
        .map(|i| [names[i].clone(), names[(i + 1) % names.len()].clone()])
        .collect()
}
