//! The hand model: Shadow Hand kinematics against the published numbers, analytic gradients
//! against finite differences, a second hand written by the test, bad URDFs.

use multigrasp::hand::{HandError, HandModel, HandOptions, MimicMode, PointSet};
use multigrasp::math::Rng;

use crate::common::*;

fn shadow_palm() -> HandModel {
    HandModel::shadow(&HandOptions {
        root: Some("palm".into()),
        ..Default::default()
    })
}

#[test]
fn shadow_zero_pose_fingertips_match_the_published_values() {
    let m = shadow_palm();
    let mut ws = m.workspace();
    m.forward(&m.zero_state(), &mut ws);
    let want = [
        ("fftip", [0.033, 0.0, 0.191]),
        ("mftip", [0.011, 0.0, 0.195]),
        ("rftip", [-0.011, 0.0, 0.191]),
        ("lftip", [-0.033, 0.0, 0.1825]),
        ("thtip", [0.103, -0.0086, 0.098]),
    ];
    for (name, p) in want {
        let l = m.link_index(name).unwrap();
        for k in 0..3 {
            let err = (ws.pos[l][k] - p[k]).abs();
            assert!(
                err < 0.0005,
                "{name}[{k}]: {} vs {} ({:.2} mm)",
                ws.pos[l][k],
                p[k],
                err * 1e3
            );
        }
    }
    // 22 finger joints, 4 of them coupled: 18 dofs; independent mimic: 22.
    assert_eq!(m.dofs.len(), 18);
    let syn = HandModel::shadow_for_synthesis();
    assert_eq!(syn.dofs.len(), 22);
    assert_eq!(syn.state_len(), 31, "31 numbers for 22 joints");
    assert_eq!(syn.keypoints.len(), 31);
    // Rooted at the forearm with the wrist free: 24 dofs, and the palm where the table says.
    let full = HandModel::shadow(&HandOptions::default());
    assert_eq!(full.dofs.len(), 20);
    let mut ws = full.workspace();
    full.forward(&full.zero_state(), &mut ws);
    let palm = full.link_index("palm").unwrap();
    assert!((ws.pos[palm] - nalgebra::Vector3::new(0.0, -0.010, 0.247)).norm() < 1e-12);
    let locked = HandModel::shadow(&HandOptions {
        lock_wrist: true,
        ..Default::default()
    });
    assert_eq!(locked.dofs.len(), 18);
}

/// E = sum_i w_i . x_i + c_i |x_i - z_i|^2 over every point of every set.
struct TestEnergy {
    sets: Vec<PointSet>,
    w: Vec<Vec<[f64; 3]>>,
    z: Vec<Vec<[f64; 3]>>,
    c: f64,
}

impl TestEnergy {
    fn new(m: &HandModel, rng: &mut Rng) -> TestEnergy {
        let (kp, _) = m.keypoint_set();
        let sets = vec![m.penetration_points(1500), m.contact_candidates(10), kp];
        let mut draw = |n: usize, s: f64| -> Vec<[f64; 3]> {
            (0..n)
                .map(|_| [rng.range(-s, s), rng.range(-s, s), rng.range(-s, s)])
                .collect()
        };
        let w = sets.iter().map(|s| draw(s.len(), 1.0)).collect();
        let z = sets.iter().map(|s| draw(s.len(), 0.2)).collect();
        TestEnergy { sets, w, z, c: 3.0 }
    }

    fn value(&self, m: &HandModel, state: &[f64]) -> f64 {
        let mut ws = m.workspace();
        m.forward(state, &mut ws);
        let mut e = 0.0;
        for (si, set) in self.sets.iter().enumerate() {
            let mut x = vec![[0.0; 3]; set.len()];
            ws.transform(set, &mut x);
            for (i, xi) in x.iter().enumerate() {
                for k in 0..3 {
                    let d = xi[k] - self.z[si][i][k];
                    e += self.w[si][i][k] * xi[k] + self.c * d * d;
                }
            }
        }
        e
    }

    fn gradient(&self, m: &HandModel, state: &[f64]) -> Vec<f64> {
        let mut ws = m.workspace();
        m.forward(state, &mut ws);
        for (si, set) in self.sets.iter().enumerate() {
            let mut x = vec![[0.0; 3]; set.len()];
            ws.transform(set, &mut x);
            let g: Vec<[f64; 3]> = x
                .iter()
                .enumerate()
                .map(|(i, xi)| {
                    std::array::from_fn(|k| {
                        self.w[si][i][k] + 2.0 * self.c * (xi[k] - self.z[si][i][k])
                    })
                })
                .collect();
            ws.accumulate(set, &x, &g);
        }
        let mut out = vec![0.0; m.state_len()];
        ws.gradient(m, &mut out);
        out
    }
}

fn random_state(m: &HandModel, rng: &mut Rng) -> Vec<f64> {
    let mut s = vec![0.0; m.state_len()];
    for v in s.iter_mut().take(3) {
        *v = rng.range(-0.2, 0.2);
    }
    // A 6-D rotation that is not orthonormal: Gram-Schmidt is part of what is tested.
    for v in s.iter_mut().take(9).skip(3) {
        *v = rng.range(-1.5, 1.5);
    }
    for (k, d) in m.dofs.iter().enumerate() {
        let (lo, hi) = if d.lower.is_finite() {
            (d.lower, d.upper)
        } else {
            (-3.0, 3.0)
        };
        s[9 + k] = rng.range(lo, hi);
    }
    s
}

/// Central differences in f64 against the analytic gradient; relative error < 1e-5.
fn check_gradient(m: &HandModel, seed: u64) {
    let mut rng = Rng::new(seed);
    let e = TestEnergy::new(m, &mut rng);
    for _ in 0..3 {
        let s = random_state(m, &mut rng);
        let g = e.gradient(m, &s);
        let scale = g.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for k in 0..s.len() {
            let h = 1e-6;
            let mut sp = s.clone();
            sp[k] += h;
            let mut sm = s.clone();
            sm[k] -= h;
            let fd = (e.value(m, &sp) - e.value(m, &sm)) / (2.0 * h);
            let rel = (fd - g[k]).abs() / g[k].abs().max(fd.abs()).max(1e-4 * scale);
            assert!(
                rel < 1e-5,
                "{}: state[{k}]: analytic {} vs fd {fd} (rel {rel:.2e})",
                m.name,
                g[k]
            );
        }
    }
}

#[test]
fn gradients_match_central_differences() {
    // Coupled mimic joints, rooted at the forearm with the wrist free.
    check_gradient(&HandModel::shadow(&HandOptions::default()), 1);
    // As synthesis uses it: palm root, mimic independent.
    check_gradient(&HandModel::shadow_for_synthesis(), 2);
}

#[test]
fn keypoint_jacobian_matches_central_differences() {
    let m = HandModel::shadow(&HandOptions::default());
    let (kp, _) = m.keypoint_set();
    let mut rng = Rng::new(5);
    let s = random_state(&m, &mut rng);
    let mut ws = m.workspace();
    let n = m.state_len();
    let at = |state: &[f64], ws: &mut multigrasp::hand::Workspace| {
        m.forward(state, ws);
        let mut x = vec![[0.0; 3]; kp.len()];
        ws.transform(&kp, &mut x);
        x
    };
    let x = at(&s, &mut ws);
    let mut jac = vec![0.0; 3 * kp.len() * n];
    ws.point_jacobian(&m, &kp, &x, &mut jac);
    for c in 0..n {
        let h = 1e-6;
        let mut sp = s.clone();
        sp[c] += h;
        let mut sm = s.clone();
        sm[c] -= h;
        let (xp, xm) = (at(&sp, &mut ws), at(&sm, &mut ws));
        for i in 0..kp.len() {
            for k in 0..3 {
                let fd = (xp[i][k] - xm[i][k]) / (2.0 * h);
                let a = jac[(3 * i + k) * n + c];
                assert!(
                    (fd - a).abs() < 1e-7,
                    "d x[{i}][{k}] / d s[{c}]: {a} vs {fd}"
                );
            }
        }
    }
}

#[test]
fn kinematics_loop_does_not_allocate() {
    let m = HandModel::shadow_for_synthesis();
    let pts = m.penetration_points(1500);
    let mut ws = m.workspace();
    let mut x = vec![[0.0; 3]; pts.len()];
    let g = vec![[0.1, -0.2, 0.3]; pts.len()];
    let mut out = vec![0.0; m.state_len()];
    let s = m.zero_state();
    let count = || multigrasp::bench::alloc::thread_allocations().expect("counting allocator");
    let before = count();
    for _ in 0..100 {
        m.forward(&s, &mut ws);
        ws.transform(&pts, &mut x);
        ws.accumulate(&pts, &x, &g);
        ws.gradient(&m, &mut out);
    }
    // Each count() makes one probe allocation of its own.
    assert_eq!(count() - before - 1, 0, "heap allocations in the loop");
}

#[test]
fn surface_points_contacts_and_distance() {
    let m = shadow_palm();
    let pts = m.penetration_points(1500);
    assert_eq!(pts.len(), 1500);
    // In proportion to area, per link.
    let total: f64 = m
        .links
        .iter()
        .flat_map(|l| &l.geometry)
        .map(|p| p.shape.area())
        .sum();
    for (l, link) in m.links.iter().enumerate() {
        let area: f64 = link.geometry.iter().map(|p| p.shape.area()).sum();
        let n = pts.link.iter().filter(|&&x| x == l).count() as f64;
        assert!(
            (n - 1500.0 * area / total).abs() <= 2.0,
            "{}: {n}",
            link.name
        );
    }
    let mut ws = m.workspace();
    let mut rng = Rng::new(9);
    let s = random_state(&m, &mut rng);
    m.forward(&s, &mut ws);
    let bounds = m.link_bounds();
    let mut x = vec![[0.0; 3]; pts.len()];
    ws.transform(&pts, &mut x);
    // Every penetration point is on the hand's surface (or inside an overlapping primitive).
    for xi in &x {
        let d = m.signed_distance(&ws, &bounds, xi, 1.0).unwrap().distance;
        assert!(d < 1e-9, "{d}");
    }
    // Contact candidates: 10 per phalanx, 20 on the palm, normals on the palmar side.
    let c = m.contact_candidates(10);
    assert_eq!(c.len(), 20 + 16 * 10);
    for (i, &l) in c.link.iter().enumerate() {
        let palmar = if Some(l) == m.palm_link {
            m.palm_normal
        } else {
            m.palmar_direction(l).unwrap()
        };
        let n = nalgebra::Vector3::from(c.normals[i]);
        assert!(
            n.dot(&palmar) > 0.5,
            "{}: {n:?} vs {palmar:?}",
            m.links[l].name
        );
    }
    // A point 5 mm inside the palm's palmar face; the culled distance is the brute-force one.
    m.forward(&m.zero_state(), &mut ws);
    let d = m
        .signed_distance(&ws, &bounds, &[0.011, -0.006, 0.038], 1.0)
        .unwrap();
    assert!((d.distance + 0.005).abs() < 1e-12, "{}", d.distance);
    assert!((d.gradient[1] + 1.0).abs() < 1e-12);
    for _ in 0..500 {
        let p = [
            rng.range(-0.08, 0.12),
            rng.range(-0.06, 0.06),
            rng.range(-0.05, 0.25),
        ];
        let culled = m.signed_distance(&ws, &bounds, &p, f64::INFINITY).unwrap();
        let brute = m
            .links
            .iter()
            .enumerate()
            .flat_map(|(l, link)| {
                let local = ws.rot[l].transpose() * (nalgebra::Vector3::from(p) - ws.pos[l]);
                link.geometry.iter().map(move |g| g.sdf_link(&local).0)
            })
            .fold(f64::INFINITY, f64::min);
        assert!((culled.distance - brute).abs() < 1e-12);
        // Gradient against central differences.
        let h = 1e-7;
        for k in 0..3 {
            let mut pp = p;
            pp[k] += h;
            let mut pm = p;
            pm[k] -= h;
            let fd = (m
                .signed_distance(&ws, &bounds, &pp, f64::INFINITY)
                .unwrap()
                .distance
                - m.signed_distance(&ws, &bounds, &pm, f64::INFINITY)
                    .unwrap()
                    .distance)
                / (2.0 * h);
            assert!(
                (fd - culled.gradient[k]).abs() < 1e-4
                    || (fd.abs() < 1.0 && culled.distance.abs() < 1e-9),
                "{fd} vs {:?}",
                culled.gradient
            );
        }
    }
}

pub const THREE_FINGER: &str = r#"<?xml version="1.0"?>
<robot name="tri">
  <link name="base">
    <collision><origin xyz="0 0 0.02"/><geometry><box size="0.06 0.02 0.04"/></geometry></collision>
  </link>
  <link name="slider">
    <collision><geometry><sphere radius="0.01"/></geometry></collision>
  </link>
  <joint name="slide" type="prismatic">
    <parent link="base"/><child link="slider"/>
    <origin xyz="0 -0.015 0.02"/><axis xyz="0 0 1"/>
    <limit lower="-0.01" upper="0.02" effort="5" velocity="1"/>
  </joint>
  <link name="a1"><collision><origin xyz="0 0 0.015"/><geometry><capsule radius="0.008" length="0.03"/></geometry></collision></link>
  <link name="a2"><collision><origin xyz="0 0 0.012"/><geometry><cylinder radius="0.007" length="0.024"/></geometry></collision></link>
  <link name="b1"><collision><origin xyz="0 0 0.015" rpy="0 0 0.3"/><geometry><capsule radius="0.008" length="0.03"/></geometry></collision></link>
  <link name="b2"><collision><origin xyz="0 0 0.012"/><geometry><capsule radius="0.007" length="0.024"/></geometry></collision></link>
  <link name="c1"><collision><origin xyz="0 0 0.015"/><geometry><capsule radius="0.008" length="0.03"/></geometry></collision></link>
  <joint name="a_base" type="revolute"><parent link="base"/><child link="a1"/><origin xyz="0.02 0 0.04" rpy="0 0.2 0"/><axis xyz="1 0 0"/><limit lower="-0.5" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="a_tip" type="revolute"><parent link="a1"/><child link="a2"/><origin xyz="0 0 0.03"/><axis xyz="1 0 0"/><limit lower="0" upper="1.5" effort="1" velocity="1"/>
    <mimic joint="a_base" multiplier="0.5" offset="0.1"/></joint>
  <joint name="b_base" type="continuous"><parent link="base"/><child link="b1"/><origin xyz="-0.02 0 0.04" rpy="0 -0.2 0.4"/><axis xyz="1 0.2 0"/></joint>
  <joint name="b_tip" type="revolute"><parent link="b1"/><child link="b2"/><origin xyz="0 0 0.03"/><axis xyz="1 0 0"/><limit lower="0" upper="1.5" effort="1" velocity="1"/></joint>
  <joint name="c_base" type="revolute"><parent link="base"/><child link="c1"/><origin xyz="0 0.0 0.04" rpy="3.14159 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"#;

#[test]
fn a_second_hand_loads_and_works_with_no_code_change() {
    let s = Scratch::new("trihand");
    let file = s.join("tri.urdf");
    std::fs::write(&file, THREE_FINGER).unwrap();
    for mimic in [MimicMode::Coupled, MimicMode::Independent] {
        let m = HandModel::load(
            &file,
            &HandOptions {
                mimic,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(m.links.len(), 7);
        assert_eq!(
            m.dofs.len(),
            if mimic == MimicMode::Coupled { 5 } else { 6 }
        );
        assert_eq!(
            m.keypoints.len(),
            7,
            "derived: root + every moved link + leaves"
        );
        let pts = m.penetration_points(600);
        assert_eq!(pts.len(), 600);
        assert!(m.contact_candidates(8).len() >= 8 * 5);
        check_gradient(&m, 11);
    }
    // FK: the slider moves along z, the mimic joint follows its master.
    let m = HandModel::load(&file, &HandOptions::default()).unwrap();
    let mut st = m.zero_state();
    let slide = m.dofs.iter().position(|d| d.name == "slide").unwrap();
    let a = m.dofs.iter().position(|d| d.name == "a_base").unwrap();
    st[9 + slide] = 0.015;
    st[9 + a] = 0.8;
    let mut ws = m.workspace();
    m.forward(&st, &mut ws);
    let sl = m.link_index("slider").unwrap();
    assert!((ws.pos[sl] - nalgebra::Vector3::new(0.0, -0.015, 0.035)).norm() < 1e-12);
    let a1 = m.link_index("a1").unwrap();
    let a2 = m.link_index("a2").unwrap();
    let rel = ws.rot[a1].transpose() * ws.rot[a2];
    let angle = rel[(2, 1)].atan2(rel[(1, 1)]);
    assert!(
        (angle - (0.5 * 0.8 + 0.1)).abs() < 1e-12,
        "mimic angle {angle}"
    );
    // And the command line sees it.
    let out = cli(&s.path, &["hand", "info", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("0.5 * q[1] (a_base) + 0.1"),
        "{}",
        stdout(&out)
    );
}

fn bad(name: &str, text: &str, expect: &[&str]) {
    let s = Scratch::new(name);
    let file = s.join(&format!("{name}.urdf"));
    std::fs::write(&file, text).unwrap();
    let e = HandModel::load(&file, &HandOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains(&format!("{name}.urdf")), "{msg}");
    for x in expect {
        assert!(msg.contains(x), "expected {x:?} in {msg}");
    }
    let out = cli(&s.path, &["hand", "info", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains(expect[0]), "{}", stderr(&out));
    let _: HandError = e;
}

fn with_joint(extra: &str) -> String {
    format!("<robot name=\"r\"><link name=\"a\"/><link name=\"b\"/>{extra}</robot>")
}

#[test]
fn bad_urdfs_name_the_joint_or_link() {
    bad("not_xml", "this is <not xml", &["not a valid URDF file"]);
    bad(
        "unknown_parent",
        &with_joint(
            r#"<joint name="j" type="revolute"><parent link="nope"/><child link="b"/><axis xyz="1 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint>"#,
        ),
        &["joint \"j\"", "parent link \"nope\" is not defined"],
    );
    bad(
        "two_roots",
        &with_joint(""),
        &["two root links (\"a\" and \"b\")"],
    );
    bad(
        "cycle",
        r#"<robot name="r"><link name="r0"/><link name="a"/><link name="b"/>
           <joint name="j0" type="fixed"><parent link="r0"/><child link="a"/></joint>
           <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
           <joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#,
        &["link \"a\"", "child of two joints"],
    );
    bad(
        "pure_cycle",
        r#"<robot name="r"><link name="a"/><link name="b"/>
           <joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint>
           <joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint></robot>"#,
        &["cycle", "link \"b\""],
    );
    bad(
        "limits",
        &with_joint(
            r#"<joint name="knee" type="revolute"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/><limit lower="1.2" upper="0.5" effort="1" velocity="1"/></joint>"#,
        ),
        &["joint \"knee\"", "lower limit 1.2 is above upper limit 0.5"],
    );
    bad(
        "nan_origin",
        &with_joint(
            r#"<joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 NaN 0"/><axis xyz="1 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/></joint>"#,
        ),
        &["joint \"j\"", "origin", "not finite"],
    );
    bad(
        "missing_mesh",
        r#"<robot name="r"><link name="a"><collision><geometry><mesh filename="package://hand/meshes/palm.stl"/></geometry></collision></link></robot>"#,
        &[
            "link \"a\"",
            "mesh file \"package://hand/meshes/palm.stl\" not found",
        ],
    );
    bad(
        "negative_radius",
        r#"<robot name="r"><link name="a"><collision><geometry><sphere radius="-0.01"/></geometry></collision></link></robot>"#,
        &["link \"a\"", "sphere radius must be positive"],
    );
    // A mesh that exists is refused with a clear message (hands use primitives).
    let s = Scratch::new("mesh_present");
    std::fs::write(s.join("palm.stl"), b"solid x\nendsolid x\n").unwrap();
    let file = s.join("h.urdf");
    std::fs::write(&file, r#"<robot name="r"><link name="a"><collision><geometry><mesh filename="palm.stl"/></geometry></collision></link></robot>"#).unwrap();
    let e = HandModel::load(&file, &HandOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("link \"a\"") && e.contains("not supported for hands"),
        "{e}"
    );
    // Bad options: an unknown root link.
    let e = HandModel::load(&file.with_file_name("x.urdf"), &HandOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.urdf") && e.contains("cannot read"), "{e}");
    let out = cli(&s.path, &["hand", "info", "--root", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("root link \"nope\" is not a link"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn batched_kinematics_match_one_state_at_a_time() {
    let m = HandModel::shadow_for_synthesis();
    let pts = m.penetration_points(300);
    let mut rng = Rng::new(21);
    let n = 37;
    let states: Vec<f64> = (0..n).flat_map(|_| random_state(&m, &mut rng)).collect();
    let mut batch = vec![[0.0; 3]; n * pts.len()];
    m.points_batch(&states, &pts, &mut batch);
    let target = [0.01, 0.02, 0.03];
    let grad_points = |_: usize, x: &[[f64; 3]], g: &mut [[f64; 3]]| {
        for (gi, xi) in g.iter_mut().zip(x) {
            *gi = std::array::from_fn(|k| xi[k] - target[k]);
        }
    };
    let mut grads = vec![0.0; states.len()];
    m.gradient_batch(&states, &pts, &grad_points, &mut grads);
    let mut ws = m.workspace();
    let len = m.state_len();
    for i in 0..n {
        let s = &states[i * len..(i + 1) * len];
        m.forward(s, &mut ws);
        let mut x = vec![[0.0; 3]; pts.len()];
        ws.transform(&pts, &mut x);
        assert_eq!(&batch[i * pts.len()..(i + 1) * pts.len()], &x[..]);
        let mut g = vec![[0.0; 3]; pts.len()];
        grad_points(i, &x, &mut g);
        ws.accumulate(&pts, &x, &g);
        let mut one = vec![0.0; len];
        ws.gradient(&m, &mut one);
        assert_eq!(&grads[i * len..(i + 1) * len], &one[..]);
    }
}
