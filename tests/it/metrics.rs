//! Metrics: Q1 on configurations with known values and against qhull (scipy), PN of a hand
//! pressed into a box, the metrics stage recomputed alone, the report.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;

use multigrasp::math::inscribed_radius;
use multigrasp::metrics::{Contact, contact_wrenches, grasp_geometry, q1};
use multigrasp::object::{CompileOptions, ObjectDef, ObjectSplit, ShapeSpec};
use multigrasp::pipeline::{
    InputSlot, OutputDecl, ParamError, RunOptions, ShardContext, Stage, StageError,
};
use multigrasp::scene::{HandSetup, PlacedBody, Scene, Within};
use multigrasp::store::Dataset;
use nalgebra::{UnitQuaternion, Vector3};

use crate::common::*;

fn sphere_contacts(dirs: &[Vector3<f64>], r: f64) -> Vec<Contact> {
    dirs.iter()
        .map(|d| {
            let n = d.normalize();
            Contact {
                pos: n * r,
                normal: n,
            }
        })
        .collect()
}

fn axes() -> Vec<Vector3<f64>> {
    vec![
        Vector3::x(),
        -Vector3::x(),
        Vector3::y(),
        -Vector3::y(),
        Vector3::z(),
        -Vector3::z(),
    ]
}

/// Q1 by brute force: every D-subset spanning a hyperplane with all points on one side is a
/// facet; the answer is the smallest facet distance (0 if the origin is outside).
fn brute_force_q1(w: &[[f64; 6]]) -> f64 {
    let n = w.len();
    let mut best = f64::INFINITY;
    let mut idx = [0usize; 6];
    fn rec(w: &[[f64; 6]], start: usize, depth: usize, idx: &mut [usize; 6], best: &mut f64) {
        if depth == 6 {
            let base = nalgebra::Vector6::from_row_slice(&w[idx[0]]);
            let m = nalgebra::Matrix6::from_fn(|r, c| {
                if r < 5 {
                    w[idx[r + 1]][c] - base[c]
                } else {
                    0.0
                }
            });
            let svd = m.svd(false, true);
            let vt = svd.v_t.unwrap();
            let sv = svd.singular_values;
            // The null vector: the right singular vector of the smallest singular value;
            // the five differences must be independent (the next smallest is not zero).
            let mut order: Vec<usize> = (0..6).collect();
            order.sort_by(|&a, &b| sv[a].total_cmp(&sv[b]));
            if sv[order[1]] < 1e-9 {
                return;
            }
            let nrm = nalgebra::Vector6::from_iterator((0..6).map(|c| vt[(order[0], c)]));
            let b = nrm.dot(&base);
            let (mut above, mut below) = (false, false);
            for p in w {
                let s = nrm.dot(&nalgebra::Vector6::from_row_slice(p)) - b;
                if s > 1e-9 {
                    above = true;
                }
                if s < -1e-9 {
                    below = true;
                }
            }
            if above && below {
                return;
            }
            // Outward normal points away from the points.
            let dist = if below { b } else { -b };
            *best = best.min(dist);
            return;
        }
        for i in start..w.len() {
            idx[depth] = i;
            rec(w, i + 1, depth + 1, idx, best);
        }
    }
    rec(w, 0, 0, &mut idx, &mut best);
    let _ = n;
    if best > 0.0 { best } else { 0.0 }
}

#[test]
fn q1_known_configurations() {
    let r = 0.03;
    let c = Vector3::zeros();
    // Frictionless contacts on a sphere cannot resist any torque: 0.
    assert_eq!(q1(&sphere_contacts(&axes(), r), &c, r, 0.0, 8), 0.0);
    // Two antipodal frictional contacts cannot resist torsion about their axis: 0.
    assert_eq!(
        q1(
            &sphere_contacts(&[Vector3::x(), -Vector3::x()], r),
            &c,
            r,
            0.5,
            8
        ),
        0.0
    );
    // All contacts on one side: 0.
    let one_side = [
        Vector3::new(0.1, 0.0, 1.0),
        Vector3::new(-0.1, 0.0, 1.0),
        Vector3::new(0.0, 0.1, 1.0),
    ];
    assert_eq!(q1(&sphere_contacts(&one_side, r), &c, r, 0.5, 8), 0.0);
    // Symmetric frictional contacts: positive, growing with friction, invariant under a
    // rotation of the whole configuration.
    let six = sphere_contacts(&axes(), r);
    let q_lo = q1(&six, &c, r, 0.3, 8);
    let q_hi = q1(&six, &c, r, 0.8, 8);
    assert!(q_lo > 0.0 && q_hi > q_lo, "{q_lo} {q_hi}");
    let rot = UnitQuaternion::from_euler_angles(0.3, -0.7, 1.1);
    let turned: Vec<Contact> = six
        .iter()
        .map(|k| Contact {
            pos: rot * k.pos,
            normal: rot * k.normal,
        })
        .collect();
    // Turning the pyramids' edges with the contacts keeps the set congruent only up to the
    // tangent basis; with 16 edges the difference is small.
    let (a, b) = (q1(&six, &c, r, 0.5, 16), q1(&turned, &c, r, 0.5, 16));
    assert!((a - b).abs() < 0.02 * a, "{a} vs {b}");
    // Against an independent brute-force facet enumeration on a small set (3 contacts x 4 edges).
    let three = sphere_contacts(
        &[
            Vector3::new(1.0, 0.0, 0.2),
            Vector3::new(-0.5, 0.86, 0.2),
            Vector3::new(-0.5, -0.86, -0.3),
        ],
        r,
    );
    let mut closures = 0;
    for mu in [0.3, 0.7, 1.2] {
        let w = contact_wrenches(&three, &c, r, mu, 4);
        let (ours, brute) = (inscribed_radius(&w), brute_force_q1(&w));
        assert!((ours - brute).abs() < 1e-6, "mu {mu}: {ours} vs {brute}");
        if brute > 0.0 {
            closures += 1;
        }
    }
    assert!(
        closures >= 1,
        "the brute-force check must see a force closure"
    );
    // A hull whose inradius is known exactly: the 6-D cross-polytope scaled by 2.
    let mut cross = Vec::new();
    for i in 0..6 {
        for s in [2.0, -2.0] {
            let mut p = [0.0; 6];
            p[i] = s;
            cross.push(p);
        }
    }
    assert!((inscribed_radius(&cross) - 2.0 / 6f64.sqrt()).abs() < 1e-8);
}

const QHULL: &str = r#"
import json, sys
import numpy as np
from scipy.spatial import ConvexHull
sets = json.load(sys.stdin)
out = []
for pts in sets:
    h = ConvexHull(np.array(pts))
    d = -h.equations[:, -1]
    out.append(float(d.min()) if d.min() > 0 else 0.0)
print(json.dumps(out))
"#;

/// Four contacts on a sphere's equator (at +-x and +-y, normals through the centre) with
/// 4-edge pyramids. The q1 module's tangent bases give each contact the friction edges
/// +-mu along the two axes tangent to it (y and z at +-x, x and z at +-y). Normal forces
/// pass through the centre, so each edge's wrench is [n + mu t, mu (a x t)] with arm
/// a = -n (radius-normalised). Take the pure-torque direction v = (0, 0, 0, 1, 1, 1)/sqrt(3):
/// v . w = mu (a x t) . (1, 1, 1)/sqrt(3), and a x t is a unit axis for every edge, so every
/// contact's best edge reaches exactly mu/sqrt(3): the hull has a supporting facet at that
/// distance, Q1 <= mu/sqrt(3). No direction does better (over pure torques the support is
/// mu |v_t|_inf >= mu/sqrt(3); scipy's qhull agrees that mixed directions are no lower), so
/// Q1 = mu/sqrt(3): 0.288675 for mu = 0.5.
#[test]
fn q1_of_four_equatorial_contacts_is_mu_over_sqrt_3() {
    let r = 0.03;
    let c = Vector3::zeros();
    let four = sphere_contacts(
        &[Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y()],
        r,
    );
    for mu in [0.2, 0.5, 0.8] {
        let q = q1(&four, &c, r, mu, 4);
        let expected = mu / 3f64.sqrt();
        assert!(
            (q - expected).abs() < 1e-9,
            "mu {mu}: Q1 {q}, derived {expected}"
        );
    }
    // Finer pyramids approach the friction cone from inside: never above the 4-edge
    // pyramid's circumscribing cone, and growing towards it with the edge count.
    let q8 = q1(&four, &c, r, 0.5, 8);
    let q64 = q1(&four, &c, r, 0.5, 64);
    assert!(q8 > 0.2887 && q64 > q8, "{q8} {q64}");
}

#[test]
fn q1_agrees_with_qhull_within_1e_6() {
    let python = require!(
        "metrics::q1_agrees_with_qhull_within_1e_6",
        crate::provision::python_readers()
    );
    let r = 0.04;
    let c = Vector3::new(0.0, 0.0, 0.01);
    let mut rng = multigrasp::math::Rng::new(3);
    let mut sets = Vec::new();
    let mut ours = Vec::new();
    for k in 0..40 {
        // 4-6 contacts on a sphere about c, some in force closure and some not.
        let n = 4 + k % 3;
        let dirs: Vec<Vector3<f64>> = (0..n)
            .map(|_| {
                Vector3::new(
                    rng.normal(),
                    rng.normal(),
                    rng.normal() + if k % 4 == 0 { 2.0 } else { 0.0 },
                )
            })
            .collect();
        let contacts: Vec<Contact> = sphere_contacts(&dirs, r)
            .into_iter()
            .map(|x| Contact {
                pos: x.pos + c,
                normal: x.normal,
            })
            .collect();
        let w = contact_wrenches(&contacts, &c, r, 0.5, 8);
        ours.push(inscribed_radius(&w));
        sets.push(w.iter().map(|p| p.to_vec()).collect::<Vec<_>>());
    }
    let mut child = Command::new(&python)
        .args(["-c", QHULL])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    use std::io::Write;
    child
        .stdin
        .take()
        .unwrap()
        .write_all(serde_json::to_string(&sets).unwrap().as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "scipy's qhull failed (`pip install scipy`; .ci/run does it): {}",
        stderr(&out)
    );
    let theirs: Vec<f64> = serde_json::from_slice(&out.stdout).unwrap();
    let mut positive = 0;
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        assert!((a - b).abs() < 1e-6, "set {i}: ours {a} vs qhull {b}");
        if *b > 0.0 {
            positive += 1;
        }
    }
    assert!(
        (10..=35).contains(&positive),
        "a mix of closures and not: {positive}"
    );
}

#[test]
fn pn_of_a_hand_pressed_into_a_box_is_the_depth() {
    let hand = HandSetup::new(
        multigrasp::hand::HandModel::shadow_for_synthesis(),
        1500,
        10,
    );
    let boxdef = ObjectDef {
        name: "slab".into(),
        shape: ShapeSpec::Box {
            half_extents: [0.008, 0.015, 0.02],
        },
        density: 500.0,
        scale: 1.0,
        split: ObjectSplit::Train,
    };
    let m = Arc::new(
        boxdef
            .compile(Path::new("."), &CompileOptions::default())
            .unwrap(),
    );
    // The box stands on the table, top at z = 0.04.
    let scene = Scene {
        bodies: vec![PlacedBody::new(
            m,
            UnitQuaternion::identity(),
            Vector3::new(0.011, 0.0, 0.02),
            4096,
        )],
    };
    for depth in [0.001, 0.003, 0.006] {
        // Palm frame -> world: x -> x, y -> z (so the palmar side -y faces down), z (the
        // fingers) -> -y. The palm's palmar face (y = -0.011) sits `depth` below the box top,
        // its centre over the box; the thumb and fingers stay clear of the box.
        let rot = nalgebra::Matrix3::from_columns(&[Vector3::x(), Vector3::z(), -Vector3::y()]);
        let target = Vector3::new(0.011, 0.0, 0.04 - depth);
        let p = target - rot * Vector3::new(0.011, -0.011, 0.038);
        let mut state = hand.model.zero_state();
        state[..3].copy_from_slice(&[p.x, p.y, p.z]);
        state[3..9].copy_from_slice(&multigrasp::hand::matrix_to_rot6d(&rot));
        let mut ws = hand.model.workspace();
        hand.model.forward(&state, &mut ws);
        let g = grasp_geometry(&hand, &scene, &ws, 0.005, Within::All);
        assert!(
            (g.pen - depth).abs() < 0.0001,
            "depth {depth}: PN {:.4} mm",
            g.pen * 1000.0
        );
        assert!(!g.links[0].is_empty());
        // Every link's nearest point is one of the points within the threshold.
        assert!(g.all_points[0].len() >= g.links[0].len());
    }
}

/// The real metrics stage under a bumped version number.
struct MetricsBumped;

impl Stage for MetricsBumped {
    type Params = multigrasp::metrics::MetricsParams;
    const KIND: &'static str = "metrics";
    const CODE_VERSION: u32 = multigrasp::metrics::MetricsStage::CODE_VERSION + 1;
    const ABOUT: &'static str = "metrics, one version on (test)";
    fn inputs(&self) -> Vec<InputSlot> {
        multigrasp::metrics::MetricsStage.inputs()
    }
    fn outputs(&self, p: &Self::Params) -> Vec<OutputDecl> {
        multigrasp::metrics::MetricsStage.outputs(p)
    }
    fn check(&self, p: &Self::Params) -> Result<(), ParamError> {
        multigrasp::metrics::MetricsStage.check(p)
    }
    fn run_shard(&self, p: &Self::Params, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        multigrasp::metrics::MetricsStage.run_shard(p, ctx)
    }
}

fn metrics_pipeline(ds: &Path, mu: f64) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 6, steps = 1500, mala_steps = 1200 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ mu = {mu} }}\n",
        header("met", ds, 2)
    )
}

#[test]
fn a_metric_change_recomputes_the_metrics_table_only() {
    let s = Scratch::new("metricsinc");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "m", &metrics_pipeline(&ds, 0.5));
    let p = load(&file, &multigrasp::stages::builtin());
    let (sum, _) = run_in_process(&p, &RunOptions::default());
    assert_eq!(
        sum.ran,
        ["objects", "placements", "synth", "filter", "metrics"]
    );
    let d = Dataset::open(&ds).unwrap();
    let grasps_version = d.latest().unwrap().tables["grasps"].version.clone();
    // Version bump of the metrics kind: metrics alone, and the event log says so.
    let mut reg = multigrasp::stages::builtin();
    reg.register(MetricsBumped);
    let p2 = load(&file, &reg);
    let (sum, ev) = run_in_process(&p2, &RunOptions::default());
    assert_eq!(started(&ev), ["metrics"]);
    assert_eq!(skipped(&ev), ["objects", "placements", "synth", "filter"]);
    let log = std::fs::read_to_string(&sum.log).unwrap();
    let v = multigrasp::metrics::MetricsStage::CODE_VERSION;
    let reason = format!("\"reasons\":[\"code: v{v} -> v{}\"]", v + 1);
    assert!(log.contains(&reason), "{log}");
    // A metric parameter: metrics alone again.
    let file = write_pipeline(&s.path, "m", &metrics_pipeline(&ds, 0.8));
    let (_, ev) = run_in_process(&load(&file, &reg), &RunOptions::default());
    assert_eq!(started(&ev), ["metrics"]);
    let snap = d.latest().unwrap();
    assert_eq!(
        snap.tables["grasps"].version, grasps_version,
        "grasps untouched"
    );
    assert_eq!(snap.tables["metrics"].rows, 6);
    // The report prints Table I's columns for it.
    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--all"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("Q1")
            && text.contains("PN mm")
            && text.contains("Div deg")
            && text.contains("CPU s/prop")
            && text.contains("CPU s/acc"),
        "{text}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("filtered"))
        .unwrap_or_else(|| panic!("{text}"));
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols[2], "6", "{row}");
    assert!(
        cols[7].parse::<f64>().unwrap() > 0.0,
        "time per grasp: {row}"
    );
}

#[test]
fn grasps_no_filter_judged_have_an_unknown_verdict_and_the_report_says_so() {
    let s = Scratch::new("metricsunjudged");
    let ds = s.join("ds");
    let text = metrics_pipeline(&ds, 0.5)
        .replace(
            "proposals = 6, steps = 1500, mala_steps = 1200",
            "proposals = 3, steps = 30, mala_steps = 20",
        )
        .replace(
            "grasps = \"filter\", placements",
            "grasps = \"synth\", placements",
        );
    let file = write_pipeline(&s.path, "m", &text);
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions::default(),
    );
    let d = Dataset::open(&ds).unwrap();
    let unknown = query_count(
        &d,
        "SELECT count(*) AS n FROM metrics WHERE accepted IS NULL",
    );
    assert_eq!(unknown, 3, "no verdict is not 'accepted'");
    let out = cli(&s.path, &["report", ds.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let row = text
        .lines()
        .find(|l| l.starts_with("grasps*"))
        .unwrap_or_else(|| panic!("{text}"));
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!((cols[2], cols[3]), ("3", "3"), "{row}");
    assert!(text.contains("no filter judged"), "{text}");
}

#[test]
fn a_sweep_of_two_synthesize_stages_keeps_ids_and_report_rows_apart() {
    let s = Scratch::new("sweep");
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth_a\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 3, steps = 20, mala_steps = 10 }}\n\n\
         [[stage]]\nid = \"synth_b\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 3, steps = 30, mala_steps = 10 }}\noutputs = {{ grasps = \"grasps_b\" }}\n\n\
         [[stage]]\nid = \"metrics_a\"\nkind = \"metrics\"\ninputs = {{ grasps = \"synth_a\", placements = \"placements\", objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"metrics_b\"\nkind = \"metrics\"\ninputs = {{ grasps = \"synth_b\", placements = \"placements\", objects = \"objects\" }}\n\
         outputs = {{ metrics = \"metrics_b\", grasp_contacts = \"grasp_contacts_b\" }}\n\n\
         [[stage]]\nid = \"roll_a\"\nkind = \"rollout\"\ninputs = {{ grasps = \"synth_a\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 1, max_grasps = 2 }}\n",
        header("sweep", &ds, 4)
    );
    let file = write_pipeline(&s.path, "sweep", &text);
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions::default(),
    );
    let d = Dataset::open(&ds).unwrap();
    let n = query_count(
        &d,
        "SELECT count(*) AS n FROM grasps a JOIN grasps_b b ON a.grasp_id = b.grasp_id",
    );
    assert_eq!(n, 0, "two stages of one dataset share grasp ids");
    // The report: one row per source, and the rollouts of synth_a count for it alone.
    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--all"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let row = |source: &str| -> Vec<String> {
        text.lines()
            .find(|l| l.split_whitespace().next() == Some(source))
            .unwrap_or_else(|| panic!("no {source} row in\n{text}"))
            .split_whitespace()
            .map(str::to_string)
            .collect()
    };
    let (a, b) = (row("grasps*"), row("grasps_b*"));
    assert_eq!((a[2].as_str(), b[2].as_str()), ("3", "3"), "{text}");
    assert!(a[9].ends_with('%'), "synth_a has rollouts: {text}");
    assert_eq!(b[9], "-", "synth_b has none of its own: {text}");
}

/// Recomputes each object's Q1 from the `grasp_contacts` rows with scipy's qhull, as a
/// user with their own tool would, and compares with the metrics table's `q1_objects`.
const RECOMPUTE_Q1: &str = r#"
import json, sys, glob
import numpy as np, polars as pl
from scipy.spatial import ConvexHull
ds, mu, edges = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
contacts = pl.read_parquet(glob.glob(ds + "/grasp_contacts/*.parquet"))
metrics = pl.read_parquet(glob.glob(ds + "/metrics/*.parquet"))
worst, compared, miscounted, positive = 0.0, 0, 0, 0
for (gid, obj), rows in contacts.group_by(["grasp_id", "object"]):
    m = metrics.filter(pl.col("grasp_id") == gid)
    miscounted += int(m["contacts_objects"][0][obj] != len(rows))
    w = []
    for p, n, c, r in zip(rows["position"], rows["normal"], rows["centre"], rows["radius_m"]):
        p, n, c = np.array(p, float), np.array(n, float), np.array(c, float)
        ni = -n / np.linalg.norm(n)
        h = np.array([1.0, 0, 0]) if abs(ni[0]) < 0.9 else np.array([0, 1.0, 0])
        t1 = h - ni * ni.dot(h); t1 /= np.linalg.norm(t1); t2 = np.cross(ni, t1)
        for k in range(edges):
            a = 2 * np.pi * k / edges
            f = ni + mu * (np.cos(a) * t1 + np.sin(a) * t2)
            w.append(np.r_[f, np.cross((p - c) / r, f)])
    try:
        q = max(0.0, -ConvexHull(np.array(w)).equations[:, -1].max())
    except Exception:
        q = 0.0  # fewer than 7 affinely independent wrenches: no 6-D interior
    stored = m["q1_objects"][0][obj]
    worst = max(worst, abs(q - stored)); compared += 1; positive += int(q > 0)
print(json.dumps({"compared": compared, "worst": worst, "miscounted": miscounted, "positive": positive}))
"#;

#[test]
fn grasp_contacts_let_scipy_recompute_q1_and_all_points_q1_is_never_lower() {
    let python = require!(
        "metrics::grasp_contacts_let_scipy_recompute_q1_and_all_points_q1_is_never_lower",
        crate::provision::python_readers()
    );
    let s = Scratch::new("metricscontacts");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "m", &metrics_pipeline(&ds, 0.5));
    let p = load(&file, &multigrasp::stages::builtin());
    run_in_process(&p, &RunOptions::default());
    let d = Dataset::open(&ds).unwrap();
    assert!(query_count(&d, "SELECT count(*) AS n FROM grasp_contacts") > 0);
    // More contacts can only enlarge the wrench hull: q1_all >= q1 (float32 rounding aside).
    let lower = query_count(
        &d,
        "SELECT count(*) AS n FROM metrics WHERE q1_all IS NULL OR q1_all < q1 - 0.000001",
    );
    assert_eq!(lower, 0);
    let out = Command::new(&python)
        .args(["-c", RECOMPUTE_Q1, ds.to_str().unwrap(), "0.5", "8"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        v["positive"].as_u64().unwrap() > 0,
        "some Q1 above zero: {v}"
    );
    // One row per touching link: as many per grasp and object as contacts_objects says.
    assert_eq!(v["miscounted"], 0, "{v}");
    // Positions and normals are stored as float32: agreement to 1e-4.
    assert!(v["worst"].as_f64().unwrap() < 1e-4, "{v}");
}
