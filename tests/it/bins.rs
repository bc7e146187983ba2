//! Specialist bins: the object centres' line in the palm plane, four bins of 45 degrees.

use arrow_array::{Array, Float32Array, Int32Array, UInt64Array};
use multigrasp::hand::{HandModel, rot6d_to_matrix};
use multigrasp::scene::bins::{LineBin, PalmAxes, line_bin};
use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::common::*;

#[test]
fn lines_along_across_and_diagonal_to_the_fingers_fall_in_their_bins() {
    let axes = PalmAxes::of(&HandModel::shadow_for_synthesis());
    assert!((axes.normal.norm() - 1.0).abs() < 1e-12);
    assert!(axes.normal.dot(&axes.forward).abs() < 1e-12);
    let o = Vector3::zeros();
    let id = Matrix3::identity();
    let (f, s, n) = (axes.forward, axes.side, axes.normal);
    for (dir, bin, az) in [
        (f, 0, 0.0),
        (-f, 0, 0.0),
        (f + s, 1, 45.0),
        (s, 2, 90.0),
        (s - f, 3, 135.0),
        (f * 0.2 + s, 2, 78.69),
    ] {
        let l = line_bin(&axes, &id, &o, &dir);
        assert_eq!(l.bin, bin, "{dir:?}: {l:?}");
        assert!((l.azimuth_deg - az).abs() < 0.01, "{dir:?}: {l:?}");
        assert!(l.elevation_deg.abs() < 1e-9, "{l:?}");
        // A line has no sign.
        assert_eq!(line_bin(&axes, &id, &dir, &o).bin, bin);
    }
    let up = line_bin(&axes, &id, &o, &(n + f));
    assert_eq!(up.bin, 0);
    assert!((up.elevation_deg - 45.0).abs() < 1e-9, "{up:?}");
    let same = line_bin(&axes, &id, &o, &o);
    assert_eq!(same.bin, LineBin::NONE.bin);
}

#[test]
fn a_scene_turned_90_degrees_about_the_palm_normal_moves_each_grasp_two_bins() {
    let s = Scratch::new("bins");
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"], points = 256 }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"], [\"cube\"]], per_combo = 3, test_fraction = 0.0, held_out_pairs = [] }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 8, steps = 40, mala_steps = 20 }}\n\n\
         [[stage]]\nid = \"bins\"\nkind = \"bins\"\ninputs = {{ grasps = \"synth\", placements = \"placements\" }}\n",
        header("bins", &ds, 3)
    );
    let file = write_pipeline(&s.path, "bins", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    let hand = HandModel::shadow_for_synthesis();
    let axes = PalmAxes::of(&hand);
    let placements: Vec<_> = read_table(&ds, "placements")
        .iter()
        .flat_map(|b| multigrasp::object::decode_placements(b).unwrap())
        .collect();
    let grasps = read_table(&ds, "grasps");
    let bins = read_table(&ds, "bins");
    let col = |b: &arrow_array::RecordBatch, n: &str| b.column_by_name(n).unwrap().clone();
    let mut by_grasp = std::collections::HashMap::new();
    for b in &bins {
        let g = col(b, "grasp_id");
        let g = g.as_any().downcast_ref::<UInt64Array>().unwrap();
        let k = col(b, "bin");
        let k = k.as_any().downcast_ref::<Int32Array>().unwrap();
        let a = col(b, "azimuth_deg");
        let a = a.as_any().downcast_ref::<Float32Array>().unwrap();
        for i in 0..b.num_rows() {
            by_grasp.insert(g.value(i), (k.value(i), a.value(i)));
        }
    }
    let (mut pairs, mut singles) = (0, 0);
    let mut seen = std::collections::BTreeSet::new();
    for b in &grasps {
        let states = multigrasp::scene::decode_grasp_states(b, &hand, "grasps").unwrap();
        let g = col(b, "grasp_id");
        let g = g.as_any().downcast_ref::<UInt64Array>().unwrap();
        let p = col(b, "placement_id");
        let p = p.as_any().downcast_ref::<UInt64Array>().unwrap();
        for (i, st) in states.iter().enumerate() {
            let (bin, az) = by_grasp[&g.value(i)];
            let pl = placements.iter().find(|r| r.id == p.value(i)).unwrap();
            if pl.bodies.len() == 1 {
                assert_eq!(bin, -1);
                assert!(az.is_nan());
                singles += 1;
                continue;
            }
            let rot = rot6d_to_matrix(&st[3..9]);
            let (a, c) = (pl.bodies[0].2, pl.bodies[1].2);
            let here = line_bin(&axes, &rot, &a, &c);
            assert_eq!(
                (here.bin, here.azimuth_deg as f32),
                (bin, az),
                "the stage's row"
            );
            // The objects turned 90 degrees about the palm normal through the hand's root.
            let pivot = Vector3::new(st[0], st[1], st[2]);
            let turn = Rotation3::from_axis_angle(
                &Unit::new_normalize(rot * axes.normal),
                90f64.to_radians(),
            );
            let turned = line_bin(
                &axes,
                &rot,
                &(pivot + turn * (a - pivot)),
                &(pivot + turn * (c - pivot)),
            );
            assert_eq!(turned.bin, (bin + 2) % 4, "{here:?} -> {turned:?}");
            let moved = (turned.azimuth_deg - here.azimuth_deg).rem_euclid(180.0);
            assert!((moved - 90.0).abs() < 1e-6, "{here:?} -> {turned:?}");
            assert!((turned.elevation_deg - here.elevation_deg).abs() < 1e-6);
            seen.insert(bin);
            pairs += 1;
        }
    }
    assert_eq!(by_grasp.len(), pairs + singles, "one row per grasp");
    assert!(
        pairs >= 24 && singles >= 24,
        "{pairs} pair and {singles} single grasps"
    );
    println!("bins: {pairs} pair grasps in bins {seen:?}, {singles} singles");

    // A rollout (and so a specialist's training, which reads its grasps the same way) of
    // bin 2 only: exactly the grasps the bins table puts there.
    let want: std::collections::BTreeSet<u64> = by_grasp
        .iter()
        .filter(|(_, (b, _))| *b == 2)
        .map(|(g, _)| *g)
        .collect();
    assert!(!want.is_empty());
    let rollout = |bins: &str, with_input: bool| {
        format!(
            "{text}\n[[stage]]\nid = \"roll\"\nkind = \"rollout\"\n\
             inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\"{} }}\n\
             params = {{ attempts = 1, accepted_only = false, bins = {bins} }}\n",
            if with_input { ", bins = \"bins\"" } else { "" }
        )
    };
    for (name, bins, with_input, expect) in [
        (
            "unknown_bin",
            "[7]",
            true,
            "bins: unknown bin 7 (bins: 0-3, -1 for one object)",
        ),
        ("no_input", "[2]", false, "connect input `bins`"),
    ] {
        let f = write_pipeline(&s.path, name, &rollout(bins, with_input));
        let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(expect), "{name}: {}", stderr(&out));
    }
    let f = write_pipeline(&s.path, "roll", &rollout("[2]", true));
    let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(
        grasp_ids(&ds, "rollouts"),
        want,
        "the rolled-out grasps are bin 2's"
    );

    // `sample`: the grasps whose id hashes under the fraction, whatever else selects; a
    // fraction outside (0, 1] is refused.
    let sampled = |sample: &str| {
        format!(
            "{text}{}shards = {{ count = 3 }}\n",
            rollout_of_synth("half", &format!("sample = {sample}"))
        )
    };
    let f = write_pipeline(&s.path, "bad_sample", &sampled("1.5"));
    let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("sample: must be in (0, 1], got 1.5"),
        "{}",
        stderr(&out)
    );
    let f = write_pipeline(&s.path, "half", &sampled("0.5"));
    let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let half = grasp_ids(&ds, "half");
    let keep: std::collections::BTreeSet<u64> = by_grasp
        .keys()
        .copied()
        .filter(|&g| multigrasp::sim::sampled(g, 0.5))
        .collect();
    assert_eq!(half, keep);
    assert!(
        !keep.is_empty() && keep.len() < by_grasp.len(),
        "{} of {}",
        keep.len(),
        by_grasp.len()
    );

    // `combos`: the grasps of those combinations' placements (here the single cubes, bin
    // -1); a combination no placement has, or one named twice, is refused by name.
    let by_combo = |combos: &str| {
        format!(
            "{text}{}",
            rollout_of_synth("cubes", &format!("combos = {combos}"))
        )
    };
    for (name, combos, expect) in [
        (
            "unknown_combo",
            "[\"cube+sphere\"]",
            "combos: no placement of input `placements` is a \"cube+sphere\" (combinations: cube, cube+cylinder)",
        ),
        (
            "twice",
            "[\"cube\", \"cube\"]",
            "combos: \"cube\" is named twice",
        ),
    ] {
        let f = write_pipeline(&s.path, name, &by_combo(combos));
        let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(expect), "{name}: {}", stderr(&out));
    }
    let f = write_pipeline(&s.path, "cubes", &by_combo("[\"cube\"]"));
    let out = cli(&s.path, &["run", f.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let singles: std::collections::BTreeSet<u64> = by_grasp
        .iter()
        .filter(|(_, (bin, _))| *bin == -1)
        .map(|(g, _)| *g)
        .collect();
    assert!(!singles.is_empty() && singles.len() < by_grasp.len());
    assert_eq!(grasp_ids(&ds, "cubes"), singles, "the single cubes' grasps");
}

/// A rollout stage `id` (tables `id` and `id_trajectories`) of every grasp of `synth`, one
/// attempt each, with the selection `params`.
fn rollout_of_synth(id: &str, params: &str) -> String {
    format!(
        "\n[[stage]]\nid = \"{id}\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 1, accepted_only = false, {params} }}\n\
         outputs = {{ rollouts = \"{id}\", trajectories = \"{id}_trajectories\" }}\n"
    )
}

/// The grasp ids of a table's rows.
fn grasp_ids(ds: &std::path::Path, table: &str) -> std::collections::BTreeSet<u64> {
    let mut ids = std::collections::BTreeSet::new();
    for b in read_table(ds, table) {
        let g = b.column_by_name("grasp_id").unwrap();
        let g = g.as_any().downcast_ref::<UInt64Array>().unwrap();
        ids.extend(g.values().iter().copied());
    }
    ids
}
