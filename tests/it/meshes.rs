//! Real-world meshes: open, duplicated, non-manifold and flipped meshes repaired with the
//! winding-number sign and agreeing with the closed mesh; garbage still refused; synthesis on
//! each; convex decomposition (VHACD) of non-convex objects for the simulator.

use std::path::Path;

use multigrasp::math::Rng;
use multigrasp::object::{
    CompileOptions, ObjectDef, ObjectModel, ObjectSplit, Repair, ShapeSpec, TriMesh, WindingTree,
    icosphere,
};
use multigrasp::store::{Dataset, query_dataset};
use nalgebra::Vector3;

use crate::common::*;
use crate::objects::write_obj;

type Mesh = (Vec<Vector3<f64>>, Vec<[u32; 3]>);

pub(crate) fn mesh_def(name: &str, path: &Path) -> ObjectDef {
    ObjectDef {
        name: name.into(),
        shape: ShapeSpec::Mesh {
            path: path.to_string_lossy().into_owned(),
            scale: 1.0,
        },
        density: 500.0,
        scale: 1.0,
        split: ObjectSplit::Train,
    }
}

fn compile(def: &ObjectDef, repair: Repair) -> Result<ObjectModel, String> {
    def.compile(
        Path::new("."),
        &CompileOptions {
            repair,
            ..CompileOptions::default()
        },
    )
    .map_err(|e| e.to_string())
}

/// A 6 cm icosphere (5,120 faces) and four damaged copies, each with where its defect is.
fn damaged() -> Vec<(&'static str, Mesh, Option<Vector3<f64>>)> {
    let (v, f) = icosphere(0.03, 4);
    let centroid = |t: &[u32; 3]| t.iter().map(|&i| v[i as usize]).sum::<Vector3<f64>>() / 3.0;
    // A hole: the four faces one level-3 triangle was split into (about 4 mm across).
    let hole_at = centroid(&f[400]);
    let mut holed = f.clone();
    holed.drain(400..404);
    // Duplicates: 60 faces repeated, 20 repeated the other way round.
    let mut dup = f.clone();
    dup.extend_from_slice(&f[0..60]);
    dup.extend(f[60..80].iter().map(|t| [t[0], t[2], t[1]]));
    // A fin: a triangle standing 6 mm out of the surface on an existing edge (an edge of
    // three faces).
    let (a, b) = (f[2000][0], f[2000][1]);
    let mid = (v[a as usize] + v[b as usize]) / 2.0;
    let tip = mid + mid.normalize() * 0.006;
    let mut fin_v = v.clone();
    fin_v.push(tip);
    let mut fin = f.clone();
    fin.push([a, b, (fin_v.len() - 1) as u32]);
    // Flipped faces: every 9th face turned around.
    let flipped: Vec<[u32; 3]> = f
        .iter()
        .enumerate()
        .map(|(i, t)| if i % 9 == 0 { [t[0], t[2], t[1]] } else { *t })
        .collect();
    vec![
        ("closed", (v.clone(), f.clone()), None),
        ("holed", (v.clone(), holed), Some(hole_at)),
        ("duplicated", (v.clone(), dup), None),
        ("fin", (fin_v, fin), Some(mid)),
        ("flipped", (v, flipped), None),
    ]
}

#[test]
fn the_hierarchical_winding_number_agrees_with_the_exact_sum() {
    let (v, f) = icosphere(0.03, 3);
    let tri = |t: &[u32; 3]| t.map(|i| v[i as usize]);
    let tree = WindingTree::new(f.iter().map(tri).collect());
    let mut rng = Rng::new(2);
    for _ in 0..300 {
        let p = Vector3::new(
            rng.range(-0.06, 0.06),
            rng.range(-0.06, 0.06),
            rng.range(-0.06, 0.06),
        );
        let (fast, exact) = (tree.winding_number(&p), tree.winding_number_exact(&p));
        assert!((fast - exact).abs() < 0.02, "{fast} vs {exact} at {p:?}");
        if (p.norm() - 0.03).abs() > 0.002 {
            let want = if p.norm() < 0.03 { 1.0 } else { 0.0 };
            assert!((exact - want).abs() < 1e-9, "{exact} at |p| = {}", p.norm());
        }
    }
    // With a hole, the centre still reads inside (a little under 1).
    let holed = WindingTree::new(f[4..].iter().map(tri).collect());
    let w = holed.winding_number_exact(&Vector3::zeros());
    assert!(w > 0.9 && w < 1.0, "{w}");
    assert!((holed.winding_number(&Vector3::zeros()) - w).abs() < 0.02);
}

#[test]
fn damaged_meshes_are_repaired_and_agree_with_the_closed_mesh() {
    let s = Scratch::new("repair");
    let mut models = Vec::new();
    for (name, (v, f), _) in damaged() {
        let file = s.join(&format!("{name}.obj"));
        write_obj(&file, &v, &f);
        let def = mesh_def(name, &file);
        let m = compile(&def, Repair::Auto).unwrap_or_else(|e| panic!("{name}: {e}"));
        let r = m.mesh_report.clone().unwrap();
        match name {
            "closed" => assert!(!r.repaired && m.warnings.is_empty(), "{r:?}"),
            "holed" => assert!(r.repaired && r.boundary_edges > 0, "{r:?}"),
            "duplicated" => assert!(r.repaired && r.duplicate_faces == 80, "{r:?}"),
            "fin" => assert!(
                r.repaired && r.nonmanifold_edges == 1 && r.dropped_faces == 1,
                "{r:?}"
            ),
            "flipped" => assert!(r.repaired && r.reoriented_faces == 569, "{r:?}"),
            _ => unreachable!(),
        }
        if name != "closed" {
            // Said as a warning, naming the object and the defect.
            assert!(
                m.warnings
                    .iter()
                    .any(|w| w.contains(name) && w.contains("repaired")),
                "{:?}",
                m.warnings
            );
            // Refused under repair = "none", naming the file.
            let e = compile(&def, Repair::None).unwrap_err();
            assert!(e.contains(&format!("{name}.obj")), "{e}");
        }
        models.push((name, m));
    }
    let closed = &models[0].1;
    let mut rng = Rng::new(5);
    // 1,000 probes: half in the box around the ball, half within 1 cm of its surface.
    let probes: Vec<Vector3<f64>> = (0..1000)
        .map(|i| {
            if i % 2 == 0 {
                Vector3::new(
                    rng.range(-0.045, 0.045),
                    rng.range(-0.045, 0.045),
                    rng.range(-0.045, 0.045),
                )
            } else {
                let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                d * (0.03 + rng.range(-0.01, 0.01))
            }
        })
        .collect();
    for ((name, m), (_, _, defect)) in models.iter().zip(damaged()).skip(1) {
        let mut worst: f64 = 0.0;
        for p in &probes {
            let (a, b) = (closed.sdf.distance(p), m.sdf.distance(p));
            let near_defect = defect.is_some_and(|c| (p - c).norm() < 0.005);
            if !near_defect {
                assert_eq!(
                    a < 0.0,
                    b < 0.0,
                    "{name}: sign differs at {p:?} ({a} vs {b})"
                );
                worst = worst.max((a - b).abs());
            } else {
                assert!((a - b).abs() < 0.002, "{name} near its defect: {a} vs {b}");
            }
        }
        assert!(worst < 0.001, "{name}: {:.3} mm", worst * 1e3);
        // Mass properties from the grid agree with the closed mesh's exact ones.
        assert!(
            (m.volume / closed.volume - 1.0).abs() < 0.01,
            "{name}: volume {} vs {}",
            m.volume,
            closed.volume
        );
        assert!(m.centre.norm() < 5e-4, "{name}: centre {:?}", m.centre);
    }
}

#[test]
fn garbage_is_still_refused_with_its_cause() {
    let p = Path::new("soup.obj");
    // A soup of random triangles separates nothing.
    let mut rng = Rng::new(9);
    let mut v = Vec::new();
    let mut f = Vec::new();
    for i in 0..300u32 {
        for _ in 0..3 {
            v.push(Vector3::new(
                rng.range(-0.03, 0.03),
                rng.range(-0.03, 0.03),
                rng.range(-0.03, 0.03),
            ));
        }
        f.push([3 * i, 3 * i + 1, 3 * i + 2]);
    }
    let e = TriMesh::with_repair(p, v, f, Repair::Auto)
        .unwrap_err()
        .to_string();
    assert!(e.contains("soup.obj") && e.contains("not a solid"), "{e}");
    // An open sheet bounds no volume.
    let sheet = vec![
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(0.05, 0.0, 0.0),
        Vector3::new(0.05, 0.05, 0.0),
        Vector3::new(0.0, 0.05, 0.0),
    ];
    let e = TriMesh::with_repair(p, sheet, vec![[0, 1, 2], [0, 2, 3]], Repair::Auto)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a solid"), "{e}");
}

#[test]
fn synthesis_finds_accepted_grasps_on_every_repaired_mesh() {
    let s = Scratch::new("repairsynth");
    let mut objects = String::new();
    for (name, (v, f), _) in damaged() {
        let file = s.join(&format!("{name}.obj"));
        write_obj(&file, &v, &f);
        objects.push_str(&format!(
            "[[stage.params.objects]]\nname = \"{name}\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n",
            file.display()
        ));
    }
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n[stage.params]\ncatalog = \"none\"\npoints = 256\n{objects}\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ sizes = [1], per_combo = 1, test_fraction = 0.0 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 8, steps = 1500, mala_steps = 1200 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n",
        header("repairsynth", &ds, 3)
    );
    let file = write_pipeline(&s.path, "m", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    // The repairs are said once per object, before any work.
    let err = stderr(&out);
    for name in ["holed", "duplicated", "fin", "flipped"] {
        assert!(
            err.contains(&format!("warning: object \"{name}\": mesh repaired")),
            "{err}"
        );
    }
    let d = Dataset::open(&ds).unwrap();
    // The mesh report is in the objects table.
    let q = query_dataset(
        &d,
        "SELECT name, mesh_repaired, mesh_boundary_edges, mesh_nonmanifold_edges, \
         mesh_dropped_faces, mesh_components FROM objects ORDER BY name",
    )
    .unwrap();
    let f = &q.frame;
    assert_eq!(
        column_strings(f, "name"),
        ["closed", "duplicated", "fin", "flipped", "holed"]
    );
    assert_eq!(
        column_i64(f, "mesh_boundary_edges")[4],
        6,
        "a hole of one triangle split in four"
    );
    assert_eq!(column_i64(f, "mesh_nonmanifold_edges")[2], 1);
    assert_eq!(column_i64(f, "mesh_dropped_faces")[1], 80);
    assert_eq!(column_i64(f, "mesh_components")[0], 1);
    let q = query_dataset(
        &d,
        "SELECT combo_id, sum(CAST(accepted AS INT)) AS n FROM filtered GROUP BY combo_id ORDER BY combo_id",
    )
    .unwrap();
    let accepted = column_i64(&q.frame, "n");
    assert_eq!(accepted.len(), 5, "{}", q.frame);
    assert!(
        accepted.iter().all(|&n| n > 0),
        "no accepted grasp on a mesh:\n{}",
        q.frame
    );
}

/// A closed cylinder mesh (axis z, centred), `n` segments.
fn cylinder_mesh(r: f64, h: f64, n: u32) -> Mesh {
    let mut v = vec![
        Vector3::new(0.0, 0.0, -h / 2.0),
        Vector3::new(0.0, 0.0, h / 2.0),
    ];
    for i in 0..n {
        let a = std::f64::consts::TAU * i as f64 / n as f64;
        v.push(Vector3::new(r * a.cos(), r * a.sin(), -h / 2.0));
        v.push(Vector3::new(r * a.cos(), r * a.sin(), h / 2.0));
    }
    let mut f = Vec::new();
    for i in 0..n {
        let j = (i + 1) % n;
        let (b0, t0, b1, t1) = (2 + 2 * i, 3 + 2 * i, 2 + 2 * j, 3 + 2 * j);
        f.push([b0, b1, t1]);
        f.push([b0, t1, t0]);
        f.push([0, b1, b0]);
        f.push([1, t0, t1]);
    }
    (v, f)
}

/// A closed torus mesh around the y axis, centred at `c`.
fn torus_mesh(c: Vector3<f64>, major: f64, minor: f64, n: u32, m: u32) -> Mesh {
    let mut v = Vec::new();
    for i in 0..n {
        let u = std::f64::consts::TAU * i as f64 / n as f64;
        for j in 0..m {
            let w = std::f64::consts::TAU * j as f64 / m as f64;
            let rho = major + minor * w.cos();
            v.push(c + Vector3::new(rho * u.cos(), minor * w.sin(), rho * u.sin()));
        }
    }
    let id = |i: u32, j: u32| (i % n) * m + (j % m);
    let mut f = Vec::new();
    for i in 0..n {
        for j in 0..m {
            let (a, b, cc, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            f.push([a, cc, b]);
            f.push([a, d, cc]);
        }
    }
    (v, f)
}

fn inside_hull(verts: &[Vector3<f64>], x: &Vector3<f64>) -> bool {
    let (v, t) = multigrasp::math::convex_hull_3d(verts).unwrap();
    t.iter().all(|f| {
        let [a, b, c] = f.map(|i| v[i as usize]);
        (b - a).cross(&(c - a)).dot(&(x - a)) <= 1e-12
    })
}

#[test]
fn a_mug_mesh_is_decomposed_and_its_handle_stays_open() {
    let s = Scratch::new("mug");
    // A cup and a handle ring that pierces its wall: two closed, intersecting components,
    // which the repair takes as their union.
    let (mut v, mut f) = cylinder_mesh(0.03, 0.08, 48);
    let (tv, tf) = torus_mesh(Vector3::new(0.045, 0.0, 0.0), 0.02, 0.005, 48, 16);
    let base = v.len() as u32;
    v.extend(tv);
    f.extend(tf.iter().map(|t| t.map(|i| i + base)));
    let file = s.join("mug.obj");
    write_obj(&file, &v, &f);
    let m = compile(&mesh_def("mug", &file), Repair::Auto).unwrap();
    let r = m.mesh_report.clone().unwrap();
    assert!(
        r.repaired && r.components == 2 && r.dropped_faces > 0,
        "{r:?}"
    );
    // The handle's hole is outside the object and outside every piece; one hull fills it.
    let hole = Vector3::new(0.045, 0.0, 0.0);
    assert!(m.sdf.distance(&hole) > 0.005);
    let whole = m.convex_decomposition(1, 0.002);
    assert_eq!(whole.pieces.len(), 1);
    assert!(inside_hull(&whole.pieces[0], &hole));
    let d = m.convex_decomposition(8, 0.002);
    assert!(d.pieces.len() >= 3, "{} pieces", d.pieces.len());
    for p in &d.pieces {
        assert!(!inside_hull(p, &hole), "a piece fills the handle");
    }
    assert!(d.error < whole.error, "{} vs {}", d.error, whole.error);
    // Deterministic: a fresh compile decomposes to the same bits.
    let again = compile(&mesh_def("mug", &file), Repair::Auto)
        .unwrap()
        .convex_decomposition(8, 0.002);
    assert_eq!(*again, *d);
    // The cup's axis and the handle's far side are covered (no cracks).
    for x in [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, 0.035),
        Vector3::new(0.065, 0.0, 0.0),
        Vector3::new(0.045, 0.0, 0.02),
    ] {
        assert!(
            d.pieces.iter().any(|p| inside_hull(p, &x)),
            "crack at {x:?}"
        );
    }
}

#[test]
fn the_simulator_scene_counts_the_pieces_of_a_torus() {
    use multigrasp::scene::PlacedBody;
    use multigrasp::sim::{SimOptions, scene_xml};
    let torus = std::sync::Arc::new(
        ObjectDef {
            name: "torus".into(),
            shape: ShapeSpec::Torus {
                major: 0.03,
                minor: 0.01,
            },
            density: 500.0,
            scale: 1.0,
            split: ObjectSplit::TestGeometry,
        }
        .compile(Path::new("."), &CompileOptions::default())
        .unwrap(),
    );
    let hand = multigrasp::hand::HandModel::shadow(&multigrasp::hand::HandOptions {
        root: Some("palm".into()),
        ..Default::default()
    });
    let body = PlacedBody::new(
        torus.clone(),
        nalgebra::UnitQuaternion::identity(),
        Vector3::new(0.0, 0.0, 0.01),
        64,
    );
    let count = |opts: &SimOptions| {
        scene_xml(
            &hand,
            &nalgebra::Matrix3::identity(),
            std::slice::from_ref(&body),
            opts,
        )
        .matches("type=\"mesh\" mesh=\"hull0_")
        .count()
    };
    let default = SimOptions::default();
    let pieces = count(&default);
    assert!(
        pieces >= 6 && pieces <= default.hull_pieces,
        "{pieces} pieces"
    );
    assert_eq!(
        count(&SimOptions {
            hull_pieces: 1,
            ..default
        }),
        1
    );
    let d = torus.convex_decomposition(default.hull_pieces, default.hull_error);
    assert_eq!(d.pieces.len(), pieces);
    // MuJoCo compiles the pieces, and the hole stays free: a point at the torus's centre is
    // outside every piece MuJoCo built (its own hulls of our vertices).
    let xml = scene_xml(
        &hand,
        &nalgebra::Matrix3::identity(),
        std::slice::from_ref(&body),
        &default,
    );
    multigrasp::sim::World::new(&xml, &hand, 0).unwrap();
    for p in &d.pieces {
        assert!(!inside_hull(p, &Vector3::zeros()), "a piece fills the hole");
    }
}

/// The closest point of triangle `t` to `p`, by brute force: the plane projection when it
/// falls inside, else the nearest point of the three edges.
fn closest_on_triangle(p: &Vector3<f64>, t: &[Vector3<f64>; 3]) -> Vector3<f64> {
    let n = (t[1] - t[0]).cross(&(t[2] - t[0])).normalize();
    let q = p - n * (p - t[0]).dot(&n);
    let inside = (0..3).all(|k| {
        let (a, b) = (t[k], t[(k + 1) % 3]);
        (b - a).cross(&(q - a)).dot(&n) >= 0.0
    });
    if inside {
        return q;
    }
    (0..3)
        .map(|k| {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let s = ((p - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
            a + (b - a) * s
        })
        .min_by(|x, y| (p - x).norm().total_cmp(&(p - y).norm()))
        .unwrap()
}

#[test]
fn parry_mesh_distances_match_brute_force_and_rest_poses_match_the_recorded_ones() {
    // Signed distance through parry's mesh (closed: pseudo-normal sign; repaired: winding
    // sign) against the nearest of all triangles and the exact winding number.
    let (v, f) = icosphere(0.03, 2);
    let tris: Vec<[Vector3<f64>; 3]> = f.iter().map(|t| t.map(|i| v[i as usize])).collect();
    let exact = WindingTree::new(tris.clone());
    let (closed, _) = TriMesh::new(Path::new("ico"), v.clone(), f.clone()).unwrap();
    let mut open_f = f.clone();
    open_f.remove(7);
    let (open, _) =
        TriMesh::with_repair(Path::new("ico"), v.clone(), open_f, Repair::Auto).unwrap();
    let open_tris: Vec<_> = tris
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 7)
        .map(|(_, t)| *t)
        .collect();
    let mut rng = Rng::new(21);
    for _ in 0..2000 {
        let p = Vector3::new(
            rng.range(-0.05, 0.05),
            rng.range(-0.05, 0.05),
            rng.range(-0.05, 0.05),
        );
        for (mesh, tris) in [(&closed, &tris), (&open, &open_tris)] {
            let d = tris
                .iter()
                .map(|t| (p - closest_on_triangle(&p, t)).norm())
                .fold(f64::INFINITY, f64::min);
            let inside = exact.winding_number_exact(&p) > 0.5;
            let want = if inside { -d } else { d };
            let (got, _) = mesh.signed_distance(&p);
            assert!((got - want).abs() < 1e-12, "{got} vs {want} at {p:?}");
        }
    }
    // Resting poses on parry's hull against those of the hand-written hull it replaced,
    // recorded from `pipelines/quick.toml` (float32): same poses, rotations, weights and
    // margins; heights (refined on the signed distance for composites) within 1 um.
    let text = include_str!("../data/rest_poses_before_parry.csv");
    let defs: Vec<ObjectDef> = multigrasp::object::default_objects()
        .into_iter()
        .chain(multigrasp::object::held_out_objects())
        .collect();
    let mut rows = 0;
    for def in &defs {
        let m = def
            .compile(Path::new("."), &CompileOptions::default())
            .unwrap();
        let recorded: Vec<Vec<f64>> = text
            .lines()
            .skip(1)
            .filter(|l| l.split(',').next() == Some(def.name.as_str()))
            .map(|l| {
                l.split(',')
                    .skip(1)
                    .map(|x| {
                        x.trim_matches(|c| " \"[]".contains(c))
                            .parse::<f64>()
                            .unwrap()
                    })
                    .collect()
            })
            .collect();
        assert_eq!(m.rest.len(), recorded.len(), "{}: pose count", def.name);
        for (r, want) in m.rest.iter().zip(&recorded) {
            let q = r.rotation.quaternion();
            let got = [r.height, r.weight, r.margin, q.w, q.i, q.j, q.k];
            for (k, (g, w)) in got.iter().zip(&want[1..]).enumerate() {
                assert!(
                    (g - w).abs() < 1e-6,
                    "{} pose {}: field {k}: {g} vs {w}",
                    def.name,
                    want[0]
                );
            }
            rows += 1;
        }
    }
    assert_eq!(rows, text.lines().count() - 1);
}
