//! Objects: analytic SDFs against closed forms and finite differences, mesh SDFs against
//! the analytic sphere, mesh checks, placements on the table, splits, determinism, bad input.

use std::path::Path;

use multigrasp::math::Rng;
use multigrasp::object::{
    CompileOptions, ObjectDef, ObjectSplit, Sdf, ShapeSpec, TriMesh, default_objects,
    held_out_objects, icosphere,
};
use multigrasp::pipeline::RunOptions;
use multigrasp::store::{Dataset, query_dataset};
use nalgebra::Vector3;

use crate::common::*;

fn random_point(rng: &mut Rng, s: f64) -> Vector3<f64> {
    Vector3::new(rng.range(-s, s), rng.range(-s, s), rng.range(-s, s))
}

#[test]
fn analytic_sdfs_match_closed_forms() {
    let mut rng = Rng::new(1);
    for _ in 0..2000 {
        let p = random_point(&mut rng, 0.08);
        // Sphere.
        assert!((Sdf::Sphere(0.03).distance(&p) - (p.norm() - 0.03)).abs() < 1e-15);
        // Box, independently: outside part + inside part.
        let h = [0.02, 0.03, 0.015];
        let q = Vector3::new(p.x.abs() - h[0], p.y.abs() - h[1], p.z.abs() - h[2]);
        let want = q.sup(&Vector3::zeros()).norm() + q.max().min(0.0);
        assert!((Sdf::Box(h).distance(&p) - want).abs() < 1e-15);
        // Rounded box = box shrunk by r, minus r.
        assert!(
            (Sdf::RoundedBox([0.015, 0.025, 0.01], 0.005).distance(&p)
                - (Sdf::Box([0.015, 0.025, 0.01]).distance(&p) - 0.005))
                .abs()
                < 1e-15
        );
        // Capsule: distance to the segment minus r.
        let c = Vector3::new(0.0, 0.0, p.z.clamp(-0.02, 0.02));
        assert!((Sdf::Capsule(0.01, 0.02).distance(&p) - ((p - c).norm() - 0.01)).abs() < 1e-15);
        // Cylinder.
        let rho = (p.x * p.x + p.y * p.y).sqrt();
        let (dr, dz) = (rho - 0.025, p.z.abs() - 0.04);
        let want = dr.max(dz).min(0.0) + (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
        assert!((Sdf::Cylinder(0.025, 0.04).distance(&p) - want).abs() < 1e-15);
        // Torus.
        let want = ((rho - 0.03).powi(2) + p.z * p.z).sqrt() - 0.01;
        assert!((Sdf::Torus(0.03, 0.01).distance(&p) - want).abs() < 1e-15);
        // Ellipsoid: the sign is exact.
        let r = [0.03, 0.05, 0.02];
        let f = (p.x / r[0]).powi(2) + (p.y / r[1]).powi(2) + (p.z / r[2]).powi(2);
        let d = Sdf::Ellipsoid(r).distance(&p);
        assert_eq!(d < 0.0, f < 1.0, "{p:?}");
        // Superquadric: sign exact; with e1 = e2 = 1 and equal radii it is the sphere.
        let d = Sdf::Superquadric([0.03; 3], 1.0, 1.0).distance(&p);
        assert!((d - (p.norm() - 0.03)).abs() < 1e-12);
        let sq = Sdf::Superquadric([0.03, 0.02, 0.025], 0.5, 0.7);
        let fx = ((p.x / 0.03).abs().powf(2.0 / 0.7) + (p.y / 0.02).abs().powf(2.0 / 0.7))
            .powf(0.7 / 0.5)
            + (p.z / 0.025).abs().powf(2.0 / 0.5);
        assert_eq!(sq.distance(&p) < 0.0, fx < 1.0);
        // Union = min; smooth union below min and equal to it far from the seam.
        let (a, b) = (
            Sdf::Sphere(0.02),
            Sdf::Transform(
                nalgebra::Matrix3::identity(),
                Vector3::new(0.03, 0.0, 0.0),
                Box::new(Sdf::Sphere(0.02)),
            ),
        );
        let (da, db) = (a.distance(&p), b.distance(&p));
        assert_eq!(
            Sdf::Union(vec![a.clone(), b.clone()]).distance(&p),
            da.min(db)
        );
        let s = Sdf::SmoothUnion(vec![a, b], 0.01).distance(&p);
        assert!(s <= da.min(db) + 1e-15);
        if (da - db).abs() >= 0.01 {
            assert!((s - da.min(db)).abs() < 1e-15);
        }
        // Scale.
        let scaled = Sdf::Scale(2.0, Box::new(Sdf::Sphere(0.01)));
        assert!((scaled.distance(&p) - (p.norm() - 0.02)).abs() < 1e-15);
    }
    // Ellipsoid on its axes is exact.
    let e = Sdf::Ellipsoid([0.03, 0.05, 0.02]);
    assert!((e.distance(&Vector3::new(0.05, 0.0, 0.0)) - 0.02).abs() < 1e-15);
    assert!((e.distance(&Vector3::new(0.0, 0.0, 0.01)) + 0.01).abs() < 1e-15);
    // A pointed cone: on its axis inside, the nearer of the base and the side.
    let cone = Sdf::Cone(0.03, 0.0, 0.03);
    let sin_a = 0.03 / (0.03f64.powi(2) + 0.06f64.powi(2)).sqrt();
    for z in [-0.02, 0.0, 0.02] {
        let want = -(z + 0.03f64).min((0.03 - z) * sin_a);
        assert!(
            (cone.distance(&Vector3::new(0.0, 0.0, z)) - want).abs() < 1e-12,
            "{z}"
        );
    }
    assert!(
        (cone.distance(&Vector3::new(0.0, 0.0, 0.05)) - 0.02).abs() < 1e-12,
        "above the apex"
    );
    assert!(
        (cone.distance(&Vector3::new(0.0, 0.0, -0.05)) - 0.02).abs() < 1e-12,
        "below the base"
    );
}

/// Central differences against the analytic gradient, away from kinks.
fn check_gradient(name: &str, sdf: &Sdf, scale: f64, seed: u64) {
    let mut rng = Rng::new(seed);
    let h = 1e-7;
    let mut checked = 0;
    for _ in 0..1500 {
        let p = random_point(&mut rng, scale);
        let (_, g) = sdf.eval(&p);
        let mut kink = false;
        let mut fd = Vector3::zeros();
        for k in 0..3 {
            let mut pp = p;
            pp[k] += h;
            let mut pm = p;
            pm[k] -= h;
            let (fp, f0, fm) = (sdf.distance(&pp), sdf.distance(&p), sdf.distance(&pm));
            if ((fp - f0) / h - (f0 - fm) / h).abs() > 1e-3 {
                kink = true;
            }
            fd[k] = (fp - fm) / (2.0 * h);
        }
        if kink {
            continue;
        }
        checked += 1;
        assert!(
            (fd - g).norm() < 1e-5 * fd.norm().max(1.0),
            "{name} at {p:?}: analytic {g:?} vs fd {fd:?}"
        );
    }
    assert!(checked > 1000, "{name}: too few smooth points ({checked})");
}

#[test]
fn sdf_gradients_match_finite_differences() {
    let shapes = [
        ("sphere", Sdf::Sphere(0.03)),
        ("box", Sdf::Box([0.02, 0.03, 0.015])),
        ("rounded box", Sdf::RoundedBox([0.015, 0.025, 0.01], 0.005)),
        ("cylinder", Sdf::Cylinder(0.025, 0.04)),
        ("capsule", Sdf::Capsule(0.01, 0.02)),
        ("ellipsoid", Sdf::Ellipsoid([0.03, 0.05, 0.02])),
        ("torus", Sdf::Torus(0.03, 0.01)),
        ("cone", Sdf::Cone(0.03, 0.005, 0.03)),
        (
            "superquadric",
            Sdf::Superquadric([0.03, 0.02, 0.025], 0.5, 0.7),
        ),
    ];
    for (i, (name, s)) in shapes.iter().enumerate() {
        check_gradient(name, s, 0.08, i as u64);
    }
    // Composites: every catalog object and held-out geometry.
    for d in default_objects().into_iter().chain(held_out_objects()) {
        let m = d
            .compile(Path::new("."), &CompileOptions::default())
            .unwrap();
        check_gradient(&d.name, &m.sdf, 0.07, 99);
    }
    let scaled = Sdf::Scale(
        1.7,
        Box::new(Sdf::Transform(
            multigrasp::hand::rpy_to_matrix([0.3, -0.2, 1.1]),
            Vector3::new(0.01, -0.02, 0.005),
            Box::new(Sdf::Box([0.02, 0.01, 0.015])),
        )),
    );
    check_gradient("scaled transformed box", &scaled, 0.08, 7);
}

pub(crate) fn write_obj(path: &Path, v: &[Vector3<f64>], f: &[[u32; 3]]) {
    let mut s = String::new();
    for p in v {
        s.push_str(&format!("v {} {} {}\n", p.x, p.y, p.z));
    }
    for t in f {
        s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
    }
    std::fs::write(path, s).unwrap();
}

fn write_stl(path: &Path, v: &[Vector3<f64>], f: &[[u32; 3]]) {
    let mut s = String::from("solid t\n");
    for t in f {
        s.push_str("facet normal 0 0 0\nouter loop\n");
        for &i in t {
            let p = v[i as usize];
            s.push_str(&format!("vertex {} {} {}\n", p.x, p.y, p.z));
        }
        s.push_str("endloop\nendfacet\n");
    }
    s.push_str("endsolid t\n");
    std::fs::write(path, s).unwrap();
}

fn mesh_object(path: &Path) -> ObjectDef {
    crate::meshes::mesh_def("ico", path)
}

#[test]
fn mesh_sdf_of_an_icosphere_matches_the_sphere() {
    let s = Scratch::new("icosphere");
    let (v, f) = icosphere(0.03, 4);
    let opts = CompileOptions {
        grid_resolution: 64,
        surface_samples: 2000,
        ..CompileOptions::default()
    };
    for (ext, write) in [
        ("obj", write_obj as fn(&Path, &[Vector3<f64>], &[[u32; 3]])),
        ("stl", write_stl),
    ] {
        let file = s.join(&format!("ico.{ext}"));
        write(&file, &v, &f);
        let m = mesh_object(&file).compile(Path::new("."), &opts).unwrap();
        let mut rng = Rng::new(4);
        let mut worst: f64 = 0.0;
        for _ in 0..20000 {
            let p = random_point(&mut rng, 0.04);
            let exact = p.norm() - 0.03;
            if exact.abs() > 0.01 {
                continue;
            }
            worst = worst.max((m.sdf.distance(&p) - exact).abs());
        }
        assert!(worst < 0.0005, "{ext}: worst error {:.3} mm", worst * 1e3);
        // Mass properties from the mesh: the icosphere's volume is just under the sphere's.
        let sphere = 4.0 / 3.0 * std::f64::consts::PI * 0.03f64.powi(3);
        assert!(
            m.volume < sphere && m.volume > 0.99 * sphere,
            "{}",
            m.volume / sphere
        );
        assert!(m.centre.norm() < 1e-6);
        assert!(m.mesh_hash.as_ref().is_some_and(|h| h.len() == 64));
        check_gradient(&format!("grid {ext}"), &m.sdf, 0.035, 5);
    }
    // Exact mesh distance agrees with the sphere to the tessellation error.
    let (mesh, report) = TriMesh::new(Path::new("ico"), v.clone(), f.clone()).unwrap();
    assert!(!report.flipped);
    let mut rng = Rng::new(8);
    for _ in 0..2000 {
        let p = random_point(&mut rng, 0.05);
        let (d, _) = mesh.signed_distance(&p);
        assert!(
            (d - (p.norm() - 0.03)).abs() < 0.0002,
            "{d} vs {}",
            p.norm() - 0.03
        );
    }
}

#[test]
fn a_mesh_whose_faces_all_point_inward_is_turned_around_and_said_so() {
    let (v, f) = icosphere(0.03, 2);
    let inward: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
    let (mesh, report) = TriMesh::new(Path::new("inward"), v.clone(), inward.clone()).unwrap();
    assert!(report.flipped && !report.repaired, "{report:?}");
    assert_eq!(report.reoriented_faces, f.len(), "every face counted");
    // Turned around, it is the outward sphere.
    assert!(mesh.signed_distance(&Vector3::zeros()).0 < -0.029);
    // Compiled as an object: a warning, and the count the objects table stores.
    let s = Scratch::new("inward-mesh");
    let file = s.join("inward.obj");
    write_obj(&file, &v, &inward);
    let m = crate::meshes::mesh_def("inward", &file)
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap();
    assert!(
        m.warnings
            .iter()
            .any(|w| w.contains("pointed inward") && w.contains(&f.len().to_string())),
        "{:?}",
        m.warnings
    );
    assert_eq!(m.mesh_report.unwrap().reoriented_faces, f.len());
}

#[test]
fn meshes_with_holes_or_flipped_faces_are_reported() {
    let (v, f) = icosphere(0.03, 2);
    let p = Path::new("test.obj");
    let mut holed = f.clone();
    holed.remove(10);
    let e = TriMesh::new(p, v.clone(), holed).unwrap_err().to_string();
    assert!(
        e.contains("test.obj") && e.contains("not watertight") && e.contains("hole"),
        "{e}"
    );
    let mut flipped = f.clone();
    flipped[3].swap(1, 2);
    let e = TriMesh::new(p, v.clone(), flipped).unwrap_err().to_string();
    assert!(
        e.contains("inconsistent face orientation") && e.contains("flipped faces"),
        "{e}"
    );
    // Every face inward: consistent, fixed, and said so.
    let inward: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
    let (m, report) = TriMesh::new(p, v.clone(), inward).unwrap();
    assert!(report.flipped && report.volume < 0.0);
    assert!(
        m.signed_distance(&Vector3::zeros()).0 < 0.0,
        "the centre is inside after the fix"
    );
    let e = TriMesh::new(p, v.clone(), Vec::new())
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty"), "{e}");
    let line = vec![Vector3::zeros(), Vector3::x(), Vector3::x() * 2.0];
    let e = TriMesh::new(p, line, vec![[0, 1, 2]])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("degenerate: all 1 triangles have zero area"),
        "{e}"
    );
    // Squashed flat, the two halves of the sphere weld into edges shared four times.
    let flat: Vec<Vector3<f64>> = v.iter().map(|q| Vector3::new(q.x, q.y, 0.0)).collect();
    let e = TriMesh::new(p, flat, f.clone()).unwrap_err().to_string();
    assert!(
        e.contains("not a manifold") || e.contains("degenerate"),
        "{e}"
    );
    // A face that points past the vertex list is refused, not indexed (it panicked before).
    let mut past = f.clone();
    past[7] = [0, 1, v.len() as u32 + 5];
    let e = TriMesh::new(p, v.clone(), past).unwrap_err().to_string();
    assert!(
        e.contains("test.obj")
            && e.contains(&format!(
                "face 7 refers to vertex {} of {}",
                v.len() + 5,
                v.len()
            )),
        "{e}"
    );
    let mut nan = v.clone();
    nan[3].y = f64::NAN;
    let e = TriMesh::new(p, nan, f).unwrap_err().to_string();
    assert!(
        e.contains("vertex 3 has a coordinate that is not a finite number"),
        "{e}"
    );
}

fn placements_pipeline(ds: &Path, shards: u32) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ sizes = [1, 2], per_combo = 4 }}\nshards = {{ count = {shards} }}\n",
        header("place", ds, 3)
    )
}

#[test]
fn placements_rest_on_the_table_without_overlap_and_splits_are_right() {
    let s = Scratch::new("placements");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &placements_pipeline(&ds, 3));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(&d, "SELECT name, params, split FROM objects").unwrap();
    let mut models = std::collections::BTreeMap::new();
    let q2 = query_dataset(&d, "SELECT object_id, params FROM objects").unwrap();
    for i in 0..q2.frame.height() {
        let id = q2
            .frame
            .column("object_id")
            .unwrap()
            .get(i)
            .unwrap()
            .extract::<u64>()
            .unwrap();
        let params = q2
            .frame
            .column("params")
            .unwrap()
            .get(i)
            .unwrap()
            .str_value()
            .to_string();
        let stored: multigrasp::object::StoredObject = serde_json::from_str(&params).unwrap();
        models.insert(id, stored.compile().unwrap());
    }
    assert_eq!(q.frame.height(), 12);

    let q = query_dataset(
        &d,
        "SELECT placement_id, combo_id, n_objects, object_ids, poses, split FROM placements",
    )
    .unwrap();
    let n = q.frame.height();
    assert_eq!(
        n,
        (12 + 78) * 4,
        "12 singles + 78 pairs of 12 objects, 4 each"
    );
    let col = |name: &str, i: usize| q.frame.column(name).unwrap().get(i).unwrap();
    let mut by_split: std::collections::BTreeMap<String, std::collections::BTreeSet<String>> =
        Default::default();
    let mut ids = std::collections::BTreeSet::new();
    let mut rng = Rng::new(2);
    for i in 0..n {
        let combo = col("combo_id", i).str_value().to_string();
        let split = col("split", i).str_value().to_string();
        by_split
            .entry(split.clone())
            .or_default()
            .insert(combo.clone());
        assert!(
            ids.insert(col("placement_id", i).extract::<u64>().unwrap()),
            "ids unique"
        );
        let k = col("n_objects", i).extract::<i32>().unwrap() as usize;
        let objs: Vec<u64> = match col("object_ids", i) {
            polars::prelude::AnyValue::Array(s, _) => {
                s.u64().unwrap().into_no_null_iter().collect()
            }
            o => panic!("{o:?}"),
        };
        let poses: Vec<f64> = match col("poses", i) {
            polars::prelude::AnyValue::Array(s, _) => s
                .f32()
                .unwrap()
                .into_no_null_iter()
                .map(f64::from)
                .collect(),
            o => panic!("{o:?}"),
        };
        assert!(objs[k..].iter().all(|&o| o == 0), "unused slots are zero");
        let placed: Vec<(
            &multigrasp::object::ObjectModel,
            nalgebra::UnitQuaternion<f64>,
            Vector3<f64>,
        )> = (0..k)
            .map(|j| {
                let pz = &poses[7 * j..7 * j + 7];
                let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    pz[3], pz[4], pz[5], pz[6],
                ));
                (
                    models[&objs[j]].as_ref(),
                    q,
                    Vector3::new(pz[0], pz[1], pz[2]),
                )
            })
            .collect();
        // Only check every third placement in full (the grid test is the slow part).
        if i % 3 != 0 {
            continue;
        }
        for (m, rot, pos) in &placed {
            let world_sdf = |x: &Vector3<f64>| m.sdf.distance(&(rot.inverse() * (x - pos)));
            let com = rot * m.centre + pos;
            // Centres of mass within +-span (pairs and singles: 3.75 cm) of the common centre.
            assert!(
                com.x.abs() <= 0.0375 + 1e-6 && com.y.abs() <= 0.0375 + 1e-6,
                "{combo}: {com:?}"
            );
            // Resting on the table: nothing below -0.5 mm, something below +0.5 mm.
            let r = m.radius;
            let (mut touches, mut below) = (false, false);
            let steps = (2.0 * r / 0.001) as i32;
            for a in 0..=steps {
                for b in 0..=steps {
                    let x = com.x - r + a as f64 * 0.001;
                    let y = com.y - r + b as f64 * 0.001;
                    if world_sdf(&Vector3::new(x, y, 0.0005)) <= 0.0 {
                        touches = true;
                    }
                    if world_sdf(&Vector3::new(x, y, -0.0005)) < 0.0 {
                        below = true;
                    }
                }
            }
            assert!(
                touches && !below,
                "{combo} ({}): touches {touches}, below {below}",
                m.def.name
            );
        }
        // No object-object penetration: random points inside one are outside the other.
        for a in 0..placed.len() {
            for b in 0..placed.len() {
                if a == b {
                    continue;
                }
                let (ma, ra, pa) = &placed[a];
                let (mb, rb, pb) = &placed[b];
                for _ in 0..3000 {
                    let local = Vector3::new(
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                    ) * ma.radius
                        + ma.centre;
                    if ma.sdf.distance(&local) >= 0.0 {
                        continue;
                    }
                    let w = ra * local + pa;
                    assert!(
                        mb.sdf.distance(&(rb.inverse() * (w - pb))) > 0.0,
                        "{combo}: objects overlap"
                    );
                }
            }
        }
    }
    // Splits: disjoint by combination where they must be, complete, as defined.
    let total: usize = 4;
    assert_eq!(
        by_split.keys().cloned().collect::<Vec<_>>(),
        [
            "test_combination",
            "test_geometry",
            "test_placement",
            "train"
        ]
    );
    let held = multigrasp::object::default_held_out_pairs();
    let held_ids: std::collections::BTreeSet<String> = held
        .iter()
        .map(|[a, b]| {
            let mut v = [a.clone(), b.clone()];
            v.sort();
            v.join("+")
        })
        .collect();
    assert_eq!(
        by_split["test_combination"], held_ids,
        "the eight held-out pairs"
    );
    let covered: std::collections::BTreeSet<&str> =
        held_ids.iter().flat_map(|c| c.split('+')).collect();
    assert_eq!(covered.len(), 8, "held-out pairs cover all eight objects");
    for c in &by_split["test_geometry"] {
        assert!(
            c.split('+')
                .any(|o| ["torus", "cone", "capsule", "rounded_cube"].contains(&o)),
            "{c}"
        );
    }
    for c in &by_split["train"] {
        assert!(
            !by_split["test_combination"].contains(c) && !by_split["test_geometry"].contains(c)
        );
    }
    // Training combinations: 8 singles + 36 pairs - 8 held out = 36; one placement of 4 held out.
    assert_eq!(by_split["train"].len(), 36);
    assert_eq!(by_split["test_placement"], by_split["train"]);
    let rows = |split: &str| {
        query_count(
            &d,
            &format!("SELECT count(*) AS n FROM placements WHERE split = '{split}'"),
        )
    };
    assert_eq!(rows("train"), 36 * (total as u64 - 1));
    assert_eq!(rows("test_placement"), 36);
    assert_eq!(
        rows("train") + rows("test_placement") + rows("test_combination") + rows("test_geometry"),
        n as u64
    );
}

#[test]
fn same_seed_gives_identical_placements_whatever_the_thread_count() {
    let s = Scratch::new("placedet");
    let mut hashes = Vec::new();
    for (jobs, shards) in [(1, 2), (2, 2), (2, 5)] {
        let ds = s.join(&format!("ds{jobs}-{shards}"));
        let file = write_pipeline(
            &s.path,
            &format!("p{jobs}{shards}"),
            &placements_pipeline(&ds, shards),
        );
        run_in_process(
            &load(&file, &multigrasp::stages::builtin()),
            &RunOptions {
                jobs: Some(jobs),
                ..Default::default()
            },
        );
        let d = Dataset::open(&ds).unwrap();
        let snap = d.latest().unwrap();
        let q = query_dataset(&d, "SELECT * FROM placements ORDER BY placement_id").unwrap();
        let mut out = Vec::new();
        let mut frame = q.frame;
        multigrasp::store::write_result(&mut frame, multigrasp::store::OutputFormat::Csv, &mut out)
            .unwrap();
        let files: Vec<String> = snap.tables["placements"]
            .files
            .iter()
            .map(|f| f.blake3.clone())
            .collect();
        hashes.push((blake3::hash(&out).to_hex().to_string(), files, shards));
    }
    assert_eq!(hashes[0], hashes[1], "1 and 2 threads: identical files");
    assert_eq!(hashes[0].0, hashes[2].0, "2 and 5 shards: identical rows");
}

fn refused_objects(name: &str, params: &str, expect: &[&str]) {
    let s = Scratch::new(name);
    let ds = s.join("ds");
    // A committed dataset first, to check that nothing changes.
    let good = write_pipeline(
        &s.path,
        "good",
        &format!(
            "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\"] }}\n",
            header("good", &ds, 0)
        ),
    );
    assert!(
        cli(&s.path, &["run", good.to_str().unwrap(), "-q"])
            .status
            .success()
    );
    let before = tree_digest(&ds);
    let file = write_pipeline(
        &s.path,
        name,
        &format!(
            "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n{params}\n",
            header("bad", &ds, 0)
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("{name}.toml")), "{err}");
    for e in expect {
        assert!(err.contains(e), "expected {e:?} in {err}");
    }
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
}

#[test]
fn bad_objects_are_refused_with_named_errors() {
    refused_objects(
        "unknown_object",
        "params = { names = [\"cube\", \"teapot\"] }",
        &["params.names", "unknown object \"teapot\"", "bulb"],
    );
    refused_objects(
        "zero_scale",
        "[[stage.params.objects]]\nname = \"ball\"\nscale = 0.0\nshape = { type = \"sphere\", radius = 0.02 }\n",
        &["objects[0] (ball)", "scale", "must be positive, got 0"],
    );
    refused_objects(
        "negative_radius",
        "[[stage.params.objects]]\nname = \"ball\"\nshape = { type = \"sphere\", radius = -0.02 }\n",
        &["objects[0] (ball)", "shape.radius", "must be positive"],
    );
    refused_objects(
        "missing_mesh",
        "[[stage.params.objects]]\nname = \"mug\"\nshape = { type = \"mesh\", path = \"meshes/mug.obj\" }\n",
        &["objects[0] (mug)", "mesh file meshes/mug.obj not found"],
    );
    let s = Scratch::new("mesh_inputs");
    let empty = s.join("empty.obj");
    std::fs::write(&empty, "# nothing\n").unwrap();
    refused_objects(
        "empty_mesh",
        &format!(
            "[[stage.params.objects]]\nname = \"e\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n",
            empty.display()
        ),
        &["objects[0] (e)", "empty.obj", "empty"],
    );
    let degenerate = s.join("flat.obj");
    std::fs::write(&degenerate, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").unwrap();
    refused_objects(
        "degenerate_mesh",
        &format!(
            "[[stage.params.objects]]\nname = \"d\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n",
            degenerate.display()
        ),
        &["objects[0] (d)", "flat.obj", "degenerate"],
    );
    let (v, mut f) = icosphere(0.02, 1);
    f.pop();
    let holed = s.join("holed.obj");
    write_obj(&holed, &v, &f);
    // Refused when repair is off; repaired by default (tests/it/meshes.rs).
    refused_objects(
        "holed_mesh",
        &format!(
            "[stage.params]\nrepair = \"none\"\n[[stage.params.objects]]\nname = \"h\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n",
            holed.display()
        ),
        &["objects[0] (h)", "holed.obj", "not watertight"],
    );
    // Garbage is refused even with repair on: two triangles far apart enclose nothing.
    let soup = s.join("soup.obj");
    std::fs::write(
        &soup,
        "v 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nv 0 0 0.1\nv 0.05 0 0.1\nv 0 0.07 0.1\nf 1 2 3\nf 4 5 6\n",
    )
    .unwrap();
    refused_objects(
        "soup_mesh",
        &format!(
            "[[stage.params.objects]]\nname = \"s\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n",
            soup.display()
        ),
        &["objects[0] (s)", "soup.obj", "not a solid"],
    );
}

#[test]
fn a_mesh_object_goes_through_the_stages_and_its_file_is_tracked() {
    let s = Scratch::new("meshstage");
    let (v, f) = icosphere(0.025, 3);
    let mesh = s.join("ball.stl");
    write_stl(&mesh, &v, &f);
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n[stage.params]\nnames = [\"cube\"]\npoints = 256\n\
         [[stage.params.objects]]\nname = \"ball\"\nsplit = \"test_geometry\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\nparams = {{ per_combo = 2 }}\n",
        header("mesh", &ds, 1),
        mesh.display()
    );
    let file = write_pipeline(&s.path, "m", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(
        &d,
        "SELECT name, kind, mesh_hash, split FROM objects ORDER BY name",
    )
    .unwrap();
    assert_eq!(
        q.frame.column("kind").unwrap().get(0).unwrap().str_value(),
        "mesh"
    );
    assert_eq!(
        q.frame.column("split").unwrap().get(0).unwrap().str_value(),
        "test_geometry"
    );
    let pts = query_dataset(&d, "SELECT points FROM object_points").unwrap();
    assert_eq!(
        pts.frame.column("points").unwrap().dtype(),
        &polars::prelude::DataType::Array(Box::new(polars::prelude::DataType::Float32), 768)
    );
    let rows = query_count(&d, "SELECT count(*) AS n FROM placements");
    assert_eq!(rows, (2 + 3) * 2, "2 singles + 3 pairs, 2 each");
    // Editing the mesh makes the objects stage stale, naming the file.
    let (v2, f2) = icosphere(0.026, 3);
    write_stl(&mesh, &v2, &f2);
    let out = cli(&s.path, &["status", file.to_str().unwrap()]);
    assert!(
        stdout(&out).contains(&format!("files: {} changed", mesh.display())),
        "{}",
        stdout(&out)
    );
    assert!(
        stdout(&out).contains("inputs: objects is stale"),
        "{}",
        stdout(&out)
    );
}

#[test]
fn primitives_rest_in_closed_form_as_the_hull_method_finds() {
    use multigrasp::object::{analytic_rest_poses, rest_poses};
    for (shape, poses) in [
        (
            ShapeSpec::Box {
                half_extents: [0.02, 0.03, 0.015],
            },
            6,
        ),
        (
            ShapeSpec::Cylinder {
                radius: 0.02,
                height: 0.06,
            },
            3,
        ),
        (
            ShapeSpec::Ellipsoid {
                radii: [0.03, 0.04, 0.015],
            },
            2,
        ),
        (
            ShapeSpec::Torus {
                major: 0.03,
                minor: 0.01,
            },
            2,
        ),
        (
            ShapeSpec::Cone {
                radius: 0.03,
                height: 0.05,
                top_radius: 0.0,
            },
            2,
        ),
    ] {
        let def = ObjectDef {
            name: "p".into(),
            shape: shape.clone(),
            density: 500.0,
            scale: 1.0,
            split: ObjectSplit::Train,
        };
        let m = def
            .compile(Path::new("."), &CompileOptions::default())
            .unwrap();
        let analytic = analytic_rest_poses(&shape, 1.0).unwrap();
        assert_eq!(analytic.len(), poses, "{shape:?}");
        assert_eq!(m.rest, analytic, "the object uses the closed form");
        assert!((analytic.iter().map(|r| r.weight).sum::<f64>() - 1.0).abs() < 1e-12);
        // Each closed-form pose rests exactly on the table: lowest surface point at z = 0.
        for r in &analytic {
            let lowest = m
                .surface
                .iter()
                .map(|(p, _)| (r.rotation * p).z + r.height)
                .fold(f64::INFINITY, f64::min);
            assert!(
                lowest > -1e-9 && lowest < 0.0005,
                "{shape:?}: lowest {lowest}"
            );
        }
        // The hull method finds the same resting directions (the rolling cylinder and cone
        // give several azimuths of one lying pose, and weights differ).
        let hull: Vec<Vector3<f64>> = m.surface.iter().map(|(p, _)| *p).collect();
        let found = rest_poses(&hull, &m.surface, &m.centre, Some(&m.sdf));
        for f in &found {
            let down = f.rotation.inverse() * -Vector3::z();
            // Shapes of revolution about z: any azimuth of a resting direction rests alike.
            let revolved = matches!(
                shape,
                ShapeSpec::Cylinder { .. } | ShapeSpec::Cone { .. } | ShapeSpec::Torus { .. }
            );
            let matched = analytic.iter().any(|a| {
                let ad = a.rotation.inverse() * -Vector3::z();
                let same = ad.dot(&down) > 0.999 || (revolved && (ad.z - down.z).abs() < 0.02);
                same && (a.height - f.height).abs() < 0.0005
            });
            assert!(
                matched,
                "{shape:?}: hull pose down {down:?} h {} not in the closed form",
                f.height
            );
        }
    }
}

#[test]
fn inertia_of_a_box_and_a_mesh_sphere_matches_the_closed_forms() {
    // A box from the SDF grid integration: I_xx = m (b^2 + c^2) / 3 with half extents
    // (a, b, c), no products of inertia.
    let (a, b, c) = (0.02, 0.03, 0.015);
    let def = ObjectDef {
        name: "b".into(),
        shape: ShapeSpec::Box {
            half_extents: [a, b, c],
        },
        density: 500.0,
        scale: 1.0,
        split: ObjectSplit::Train,
    };
    let m = def
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap();
    let exact = [
        m.mass * (b * b + c * c) / 3.0,
        m.mass * (a * a + c * c) / 3.0,
        m.mass * (a * a + b * b) / 3.0,
    ];
    for k in 0..3 {
        let rel = (m.inertia[(k, k)] - exact[k]).abs() / exact[k];
        assert!(
            rel < 0.02,
            "axis {k}: {} vs {}",
            m.inertia[(k, k)],
            exact[k]
        );
        for l in 0..3 {
            if l != k {
                assert!(m.inertia[(k, l)].abs() < 1e-3 * exact[k], "{}", m.inertia);
            }
        }
    }
    // A mesh sphere from its tetrahedra: 2/5 m r^2 (the icosphere is slightly inside the
    // sphere, and its own mass is used, so the agreement is to its faceting), and scaling the
    // mesh by s scales the inertia by s^5 at fixed density.
    let s = Scratch::new("inertia");
    let (v, f) = icosphere(0.03, 4);
    let file = s.join("ico.obj");
    write_obj(&file, &v, &f);
    let sphere = mesh_object(&file)
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap();
    let expected = 0.4 * sphere.mass * 0.03 * 0.03;
    for k in 0..3 {
        let rel = (sphere.inertia[(k, k)] - expected).abs() / expected;
        assert!(rel < 0.01, "{} vs {expected}", sphere.inertia[(k, k)]);
    }
    let mut twice = mesh_object(&file);
    twice.scale = 2.0;
    let big = twice
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap();
    let ratio = big.inertia[(0, 0)] / sphere.inertia[(0, 0)];
    assert!((ratio - 32.0).abs() < 1e-6, "{ratio}");
}

#[test]
fn a_torus_enters_the_simulator_in_convex_pieces_that_keep_its_hole() {
    use multigrasp::math::triangulated_hull;
    let compile = |shape: ShapeSpec| {
        ObjectDef {
            name: "p".into(),
            shape,
            density: 500.0,
            scale: 1.0,
            split: ObjectSplit::Train,
        }
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap()
    };
    let inside_hull = |verts: &[Vector3<f64>], x: &Vector3<f64>| {
        let h = triangulated_hull(verts).unwrap();
        h.triangles.iter().all(|t| {
            let [a, b, c] = t.map(|i| h.points[i]);
            (b - a).cross(&(c - a)).dot(&(x - a)) <= 0.0
        })
    };
    let torus = compile(ShapeSpec::Torus {
        major: 0.03,
        minor: 0.01,
    });
    // One hull of the whole torus covers its centre; the pieces do not.
    let whole = torus.convex_pieces(1);
    assert_eq!(whole.len(), 1);
    let centre = Vector3::zeros();
    assert!(inside_hull(&whole[0], &centre));
    let pieces = torus.convex_pieces(8);
    assert!(pieces.len() >= 6, "{} pieces", pieces.len());
    for p in &pieces {
        assert!(!inside_hull(p, &centre), "a piece fills the hole");
    }
    // Every point of the ring's core circle is inside some piece (no cracks).
    for i in 0..72 {
        let a = std::f64::consts::TAU * i as f64 / 72.0;
        let x = Vector3::new(0.03 * a.cos(), 0.03 * a.sin(), 0.0);
        assert!(pieces.iter().any(|p| inside_hull(p, &x)), "crack at {a}");
    }
    // A convex shape stays one hull.
    let cone = compile(ShapeSpec::Cone {
        radius: 0.03,
        height: 0.05,
        top_radius: 0.0,
    });
    assert_eq!(cone.convex_pieces(8).len(), 1);
}
