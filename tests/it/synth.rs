//! Synthesis: the energy's gradient against finite differences (total and each term), force
//! closure on known configurations, a short run that works, determinism, bad parameters.

use std::path::Path;

use multigrasp::energy::{EnergyOptions, Evaluator, Weights, force_closure_error};
use multigrasp::math::Rng;
use multigrasp::pipeline::RunOptions;
use multigrasp::scene::{HandSetup, Scene};
use multigrasp::store::{Dataset, query_dataset};
use multigrasp::synth::{SynthParams, initial_proposal, synthesize_one};
use nalgebra::Vector3;

use crate::common::*;

/// A state with the hand pressed into the objects: close standoff, some steps of descent.
fn near_state(hand: &HandSetup, scene: &Scene, seed: u64) -> (Vec<f64>, Vec<u16>) {
    let mut rng = Rng::new(seed);
    let init = multigrasp::synth::InitOptions {
        standoff_min: 0.04,
        standoff_max: 0.06,
        ..Default::default()
    };
    initial_proposal(hand, scene, &init, 4, &mut rng)
}

#[test]
fn energy_gradient_matches_finite_differences_for_every_term() {
    let hand = HandSetup::new(multigrasp::hand::HandModel::shadow_for_synthesis(), 600, 10);
    let scene = pair_scene("cube", "cylinder", 3);
    let one = |name: &str| {
        let mut w = Weights {
            fc: 0.0,
            dis: 0.0,
            pen: 0.0,
            table: 0.0,
            spen: 0.0,
            joints: 0.0,
        };
        match name {
            "fc" => w.fc = 1.0,
            "dis" => w.dis = 1.0,
            "pen" => w.pen = 1.0,
            "table" => w.table = 1.0,
            "spen" => w.spen = 1.0,
            "joints" => w.joints = 1.0,
            _ => w = Weights::default(),
        }
        w
    };
    let mut checked_nonzero = std::collections::BTreeSet::new();
    for term in ["fc", "dis", "pen", "table", "spen", "joints", "total"] {
        let opts = EnergyOptions {
            weights: one(term),
            fc_margin: 0.0,
            spen_distance: if term == "spen" { 0.05 } else { 0.02 },
            fc_normalize_torque: term == "fc",
            pull: None,
        };
        let mut eval = Evaluator::new(&hand, &scene, opts);
        let mut checked = 0;
        for seed in 0..6u64 {
            let (mut s, c) = near_state(&hand, &scene, seed);
            // Push some joints past their limits so the joint term is active.
            s[9] = hand.model.dofs[0].upper + 0.1;
            s[14] = hand.model.dofs[5].lower - 0.05;
            // Lower the hand so that some points sink into the table.
            if term == "table" {
                s[2] -= 0.12;
            }
            let mut g = vec![0.0; s.len()];
            let e0 = eval.evaluate(&s, &c, Some(&mut g)).total;
            if e0 > 0.0 {
                checked_nonzero.insert(term);
            }
            let scale = g.iter().fold(0.0f64, |a, b| a.max(b.abs())).max(1e-9);
            for k in 0..s.len() {
                let h = 1e-7;
                let at = |d: f64, eval: &mut Evaluator<'_>| {
                    let mut x = s.clone();
                    x[k] += d;
                    eval.evaluate(&x, &c, None).total
                };
                let (ep, em) = (at(h, &mut eval), at(-h, &mut eval));
                let (fwd, bwd) = ((ep - e0) / h, (e0 - em) / h);
                // Skip coordinates where the energy has a kink within h (relu, |d|, box SDF).
                if (fwd - bwd).abs() > 1e-3 * scale.max(1.0) {
                    continue;
                }
                let fd = (ep - em) / (2.0 * h);
                let rel = (fd - g[k]).abs() / g[k].abs().max(fd.abs()).max(1e-3 * scale);
                assert!(
                    rel < 1e-4,
                    "{term}, seed {seed}, state[{k}]: analytic {} vs fd {fd} (rel {rel:.2e})",
                    g[k]
                );
                checked += 1;
            }
        }
        assert!(checked > 150, "{term}: only {checked} coordinates checked");
    }
    for term in ["fc", "dis", "pen", "table", "spen", "joints", "total"] {
        assert!(
            checked_nonzero.contains(term),
            "{term} was never active in the test states"
        );
    }
}

#[test]
fn force_closure_knows_good_from_one_sided() {
    let r = 0.03;
    let c = Vector3::zeros();
    let score = |dirs: &[Vector3<f64>]| {
        let x: Vec<Vector3<f64>> = dirs.iter().map(|d| d * r).collect();
        let mut gx = vec![Vector3::zeros(); dirs.len()];
        let mut gn = vec![Vector3::zeros(); dirs.len()];
        force_closure_error(&x, dirs, &c, r, 0.0, 1.0, &mut gx, &mut gn)
    };
    // Opposing contacts on a sphere: two antipodal pairs, or a tetrahedron of normals.
    let opposing = [Vector3::x(), -Vector3::x(), Vector3::z(), -Vector3::z()];
    assert!(score(&opposing) < 1e-12);
    let t = 1.0 / 3f64.sqrt();
    let tetra = [
        Vector3::new(t, t, t),
        Vector3::new(t, -t, -t),
        Vector3::new(-t, t, -t),
        Vector3::new(-t, -t, t),
    ];
    assert!(score(&tetra) < 1e-12);
    // All on one side.
    let one_sided: Vec<Vector3<f64>> = [(0.2, 0.0), (-0.2, 0.0), (0.0, 0.2), (0.0, -0.2)]
        .iter()
        .map(|(a, b)| Vector3::new(*a, *b, 1.0).normalize())
        .collect();
    assert!(score(&one_sided) > 14.0, "{}", score(&one_sided));
}

#[test]
fn a_short_run_lowers_the_energy_and_finds_grasps_that_pass() {
    let params = SynthParams {
        steps: 3000,
        mala_steps: 2400,
        ..Default::default()
    };
    let hand = params.hand_setup().unwrap();
    let scene = pair_scene("cube", "cylinder", 11);
    let opts = EnergyOptions {
        weights: params.weights,
        fc_margin: params.fc_margin,
        spen_distance: params.spen_distance,
        fc_normalize_torque: params.fc_normalize_torque,
        pull: None,
    };
    let mut eval = Evaluator::new(&hand, &scene, opts);
    let (mut before, mut after, mut accepted) = (0.0, 0.0, Vec::new());
    let n = 12;
    for seed in 0..n {
        let mut rng = Rng::new(seed);
        let (s, c) = initial_proposal(&hand, &scene, &params.init, 4, &mut rng);
        before += eval.evaluate(&s, &c, None).total;
        let (p, _) = synthesize_one(&hand, &scene, &params, seed);
        after += p.terms.total;
        let m = multigrasp::synth::Measures::of(&p.terms, 2);
        if multigrasp::synth::Thresholds::default().judge(&m).is_none() {
            accepted.push(m.pen_mm);
        }
    }
    assert!(
        after < 0.2 * before,
        "mean energy {:.2} -> {:.2}",
        before / n as f64,
        after / n as f64
    );
    assert!(!accepted.is_empty(), "no accepted grasp in {n}");
    assert!(accepted.iter().all(|&p| p < 5.0), "{accepted:?}");
}

fn pipeline(ds: &Path, synth: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\", \"duck\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"], [\"duck\", \"cube\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ {synth} }}\nshards = {{ over = \"placements\", size = 1 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n",
        header("syn", ds, 5)
    )
}

#[test]
fn same_seed_gives_the_same_grasps_with_one_or_two_threads() {
    let s = Scratch::new("synthdet");
    let mut files = Vec::new();
    for jobs in [1, 2] {
        let ds = s.join(&format!("ds{jobs}"));
        let file = write_pipeline(
            &s.path,
            &format!("p{jobs}"),
            &pipeline(&ds, "proposals = 6, steps = 60, mala_steps = 50"),
        );
        run_in_process(
            &load(&file, &multigrasp::stages::builtin()),
            &RunOptions {
                jobs: Some(jobs),
                ..Default::default()
            },
        );
        let snap = Dataset::open(&ds).unwrap().latest().unwrap();
        files.push(
            snap.tables["grasps"]
                .files
                .iter()
                .map(|f| f.blake3.clone())
                .collect::<Vec<_>>(),
        );
        let d = Dataset::open(&ds).unwrap();
        let q = query_dataset(
            &d,
            "SELECT count(*) AS n, count(DISTINCT grasp_id) AS u FROM filtered",
        )
        .unwrap();
        let n = cell_u64(&q.frame, "n");
        let u = cell_u64(&q.frame, "u");
        assert_eq!((n, u), (12, 12));
    }
    assert_eq!(files[0], files[1]);
}

#[test]
fn names_that_match_no_placement_are_refused_with_the_known_ones() {
    // A typo in combos, or an object count or split no placement has, would select nothing
    // and synthesize no grasp: refused when the stage runs, with what the placements have.
    let s = Scratch::new("synthnames");
    for (name, params, expect) in [
        (
            "combo_typo",
            "combos = [\"cube+cylindr\"]",
            &[
                "combos: unknown combination \"cube+cylindr\"",
                "cube+cylinder",
            ][..],
        ),
        (
            "count",
            "n_objects = [3]",
            &["n_objects: unknown object count \"3\"", "have: 2"][..],
        ),
        (
            "absent_split",
            "splits = [\"test_placement\"]",
            &["splits: unknown split \"test_placement\""][..],
        ),
    ] {
        let ds = s.join(name);
        let text = pipeline(
            &ds,
            &format!("proposals = 2, steps = 5, mala_steps = 5, {params}"),
        );
        let file = write_pipeline(&s.path, name, &text);
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(&format!("{name}.toml")), "{name}: {err}");
        for e in expect {
            assert!(err.contains(e), "{name}: expected {e:?} in {err}");
        }
        let snap = Dataset::open(&ds).unwrap().latest().unwrap();
        assert!(
            !snap.tables.contains_key("grasps"),
            "{name}: no grasps committed"
        );
    }
}

#[test]
fn bad_synthesis_parameters_are_refused() {
    let s = Scratch::new("synthbad");
    let ds = s.join("ds");
    for (name, params, expect) in [
        (
            "nan_weight",
            "weights = { dis = nan }",
            "params.weights.dis",
        ),
        (
            "mala_over_steps",
            "steps = 10, mala_steps = 20",
            "params.mala_steps",
        ),
        ("zero_proposals", "proposals = 0", "params.proposals"),
        (
            "contacts",
            "contacts_per_object = 0",
            "params.contacts_per_object",
        ),
        ("split", "splits = [\"tarin\"]", "unknown split \"tarin\""),
        (
            "negative_step",
            "schedule = { step = -0.1 }",
            "params.schedule.step",
        ),
        ("hand", "hand = \"no/such/hand.urdf\"", "params.hand"),
    ] {
        let file = write_pipeline(&s.path, name, &pipeline(&ds, params));
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(
            stderr(&out).contains(expect),
            "{name}: expected {expect:?} in {}",
            stderr(&out)
        );
        assert!(!ds.exists(), "{name}: nothing written");
    }
    // No combinations at all: refused at plan time (it would make an empty placements
    // table and nothing to synthesize).
    let text = pipeline(&ds, "proposals = 2, steps = 5, mala_steps = 5").replace(
        "combos = [[\"cube\", \"cylinder\"], [\"duck\", \"cube\"]]",
        "combos = []",
    );
    let file = write_pipeline(&s.path, "empty", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("stage \"placements\".params.combos: is empty"),
        "{}",
        stderr(&out)
    );
    assert!(!ds.exists(), "nothing written");
}

#[test]
fn any_urdf_hand_and_mesh_objects_work_without_code_change() {
    let s = Scratch::new("synthany");
    let urdf = s.join("tri.urdf");
    std::fs::write(&urdf, crate::hand::THREE_FINGER).unwrap();
    let (v, f) = multigrasp::object::icosphere(0.025, 3);
    let mesh = s.join("ball.obj");
    let mut text = String::new();
    for p in &v {
        text.push_str(&format!("v {} {} {}\n", p.x, p.y, p.z));
    }
    for t in &f {
        text.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
    }
    std::fs::write(&mesh, text).unwrap();
    let ds = s.join("ds");
    let pipeline = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n[stage.params]\nnames = [\"cube\"]\n\
         [[stage.params.objects]]\nname = \"ball\"\nshape = {{ type = \"mesh\", path = \"{}\" }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"ball\", \"cube\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ hand = \"{}\", proposals = 4, steps = 80, mala_steps = 60, contacts_per_object = 3 }}\n",
        header("any", &ds, 1),
        mesh.display(),
        urdf.display()
    );
    let file = write_pipeline(&s.path, "any", &pipeline);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(
        &d,
        "SELECT hand, q, keypoints, contacts, energy FROM grasps",
    )
    .unwrap();
    assert_eq!(q.frame.height(), 4);
    assert_eq!(
        q.frame.column("hand").unwrap().get(0).unwrap().str_value(),
        "tri"
    );
    // The three-finger hand with independent mimic joints: 6 dofs, 7 derived keypoints.
    assert_eq!(
        q.frame.column("q").unwrap().dtype(),
        &polars::prelude::DataType::Array(Box::new(polars::prelude::DataType::Float32), 6)
    );
    assert_eq!(
        q.frame.column("keypoints").unwrap().dtype(),
        &polars::prelude::DataType::Array(Box::new(polars::prelude::DataType::Float32), 21)
    );
    // The same hand and mesh draw without code changes: one part per link with geometry,
    // the mesh object among the parts, and a picture with hand pixels in it.
    let snap = d.latest().unwrap();
    let grasps = multigrasp::viz::Grasps::load(&d, &snap, "grasps").unwrap();
    assert_eq!(grasps.hand.name, "tri");
    let id = *grasps.rows.keys().next().unwrap();
    let picture = grasps.picture(id).unwrap();
    let links = grasps
        .hand
        .links
        .iter()
        .filter(|l| !l.geometry.is_empty())
        .count();
    let hand_parts = picture
        .parts
        .iter()
        .filter(|p| matches!(p.kind, multigrasp::viz::PartKind::Hand(_)))
        .count();
    assert_eq!(hand_parts, links);
    assert!(
        picture
            .parts
            .iter()
            .any(|p| p.name == "ball" && p.mesh.triangles.len() > 500)
    );
    let png = s.join("tri.png");
    let out = cli(
        &s.path,
        &[
            "render",
            ds.to_str().unwrap(),
            "--table",
            "grasps",
            "--size",
            "160x120",
            "-o",
            png.to_str().unwrap(),
        ],
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    // Editing the URDF makes synthesis stale, naming the file.
    std::fs::write(
        &urdf,
        crate::hand::THREE_FINGER.replace("upper=\"1.5\"", "upper=\"1.4\""),
    )
    .unwrap();
    let out = cli(&s.path, &["status", file.to_str().unwrap()]);
    assert!(
        stdout(&out).contains(&format!("files: {} changed", urdf.display())),
        "{}",
        stdout(&out)
    );
}

#[test]
fn a_sliced_grasps_batch_decodes_its_own_rows() {
    // arrow-rs slices a FixedSizeList's child with it, so `.values()` of a sliced column
    // starts at the slice: the decoder must give rows 1..3, not rows 0..2.
    use arrow_array::ArrayRef;
    use arrow_array::RecordBatch;
    use arrow_schema::{Field, Schema};
    use std::sync::Arc;
    let hand = multigrasp::hand::HandModel::shadow_for_synthesis();
    let n_dof = hand.dofs.len();
    let rows = 4;
    let col = |len: usize, base: f32| -> ArrayRef {
        let v: Vec<f32> = (0..rows * len).map(|i| base + i as f32).collect();
        Arc::new(multigrasp::store::vector_column(v, len))
    };
    let cols = vec![col(3, 0.0), col(6, 100.0), col(n_dof, 1000.0)];
    let fields: Vec<Field> = ["wrist_pos", "wrist_rot", "q"]
        .iter()
        .zip(&cols)
        .map(|(n, c)| Field::new(*n, c.data_type().clone(), false))
        .collect();
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap();
    let all = multigrasp::scene::decode_grasp_states(&batch, &hand, "grasps").unwrap();
    let sliced =
        multigrasp::scene::decode_grasp_states(&batch.slice(1, 2), &hand, "grasps").unwrap();
    assert_eq!(sliced, all[1..3].to_vec());
    assert_eq!(sliced[0][0], 3.0); // wrist_pos of row 1
    assert_eq!(sliced[1][3], 112.0); // wrist_rot[0] of row 2
    assert_eq!(sliced[1][9], 1000.0 + (2 * n_dof) as f64); // q[0] of row 2
}

#[test]
fn grasps_of_another_hand_are_refused_naming_both() {
    use arrow_array::RecordBatch;
    use arrow_array::{ArrayRef, StringArray};
    use arrow_schema::{Field, Schema};
    use std::sync::Arc;
    let hand = multigrasp::hand::HandModel::shadow_for_synthesis();
    let n_dof = hand.dofs.len();
    let batch_with = |name: &str, hash: &str| {
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(vec![name; 2])),
            Arc::new(StringArray::from(vec![hash; 2])),
            Arc::new(multigrasp::store::vector_column(vec![0.0; 6], 3)),
            Arc::new(multigrasp::store::vector_column(vec![0.0; 12], 6)),
            Arc::new(multigrasp::store::vector_column(
                vec![0.0; 2 * n_dof],
                n_dof,
            )),
        ];
        let fields: Vec<Field> = ["hand", "hand_hash", "wrist_pos", "wrist_rot", "q"]
            .iter()
            .zip(&cols)
            .map(|(n, c)| Field::new(*n, c.data_type().clone(), false))
            .collect();
        RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
    };
    let batch_for = |name: &str| batch_with(name, &hand.content_hash());
    // Same dof count, other hand: refused with both names.
    let e = multigrasp::scene::decode_grasp_states(&batch_for("allegro_22"), &hand, "grasps")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("\"allegro_22\"") && e.contains(&format!("{:?}", hand.name)),
        "{e}"
    );
    assert_eq!(
        multigrasp::scene::decode_grasp_states(&batch_for(&hand.name), &hand, "grasps")
            .unwrap()
            .len(),
        2
    );
    // Same name, edited model (one joint limit moved): refused with both model hashes.
    let mut edited = hand.clone();
    edited.dofs[3].upper -= 0.1;
    assert_ne!(edited.content_hash(), hand.content_hash());
    let e = multigrasp::scene::decode_grasp_states(&batch_for(&hand.name), &edited, "grasps")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("another model of hand")
            && e.contains(&hand.content_hash())
            && e.contains(&edited.content_hash()),
        "{e}"
    );
    // Where the model was loaded from is not part of it.
    let mut moved = hand.clone();
    moved.file = std::path::PathBuf::from("/elsewhere/hand.urdf");
    assert_eq!(moved.content_hash(), hand.content_hash());
}

#[test]
fn reject_reasons_are_categories_and_a_threshold_change_reruns_only_the_filter() {
    let s = Scratch::new("filterreasons");
    let ds = s.join("ds");
    let text = pipeline(&ds, "proposals = 6, steps = 40, mala_steps = 30");
    let file = write_pipeline(&s.path, "p", &text);
    let reg = multigrasp::stages::builtin();
    run_in_process(&load(&file, &reg), &RunOptions::default());
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(
        &d,
        "SELECT reject_reason AS r, count(*) AS n FROM filtered GROUP BY reject_reason \
         ORDER BY reject_reason",
    )
    .unwrap();
    let col = q.frame.column("r").unwrap();
    let reasons: Vec<String> = (0..q.frame.height())
        .map(|i| match col.get(i).unwrap() {
            polars::prelude::AnyValue::String(s) => s.to_string(),
            polars::prelude::AnyValue::StringOwned(s) => s.to_string(),
            other => panic!("reject_reason {other:?}"),
        })
        .collect();
    let known: Vec<&str> = multigrasp::synth::Criterion::ALL
        .iter()
        .map(|c| c.name())
        .collect();
    assert!(
        reasons
            .iter()
            .all(|r| r.is_empty() || known.contains(&r.as_str())),
        "{reasons:?}"
    );
    // 40 steps from 20-30 cm away: most proposals fail, each under one category.
    assert!(reasons.iter().any(|r| !r.is_empty()), "{reasons:?}");
    assert!(
        reasons.len() <= 1 + known.len(),
        "one group per category: {reasons:?}"
    );
    let every_row_labelled = query_count(
        &d,
        "SELECT count(*) AS n FROM filtered WHERE reject_reason <> '' OR accepted",
    );
    assert_eq!(every_row_labelled, 12);
    // A looser threshold: the filter alone reruns, synthesis is reused.
    let grasps_version = d.latest().unwrap().tables["grasps"].version.clone();
    let looser = text.replace(
        "inputs = { grasps = \"synth\" }\n",
        "inputs = { grasps = \"synth\" }\nparams = { fc_max = 10.0, contact_mm = 500.0 }\n",
    );
    assert_ne!(looser, text);
    let file = write_pipeline(&s.path, "p", &looser);
    let (_, ev) = run_in_process(&load(&file, &reg), &RunOptions::default());
    assert_eq!(started(&ev), ["filter"]);
    assert_eq!(skipped(&ev), ["objects", "placements", "synth"]);
    let snap = d.latest().unwrap();
    assert_eq!(snap.tables["grasps"].version, grasps_version);
}
