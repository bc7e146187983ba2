//! Bad input, one test each: a message that names the file and the line or field, exit
//! status 2, and the dataset byte-for-byte unchanged.

use std::path::Path;

use multigrasp::pipeline::RunOptions;

use crate::common::*;

/// A dataset with committed tables, and its digest.
fn committed_dataset(
    s: &Scratch,
) -> (
    std::path::PathBuf,
    std::collections::BTreeMap<String, String>,
) {
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "good", &gen_and_summary("good", &ds, 2000, 2));
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions::default(),
    );
    let digest = tree_digest(&ds);
    (ds, digest)
}

/// Runs `multigrasp run` on pipeline text; checks exit 2, the message, and no change.
fn refused(name: &str, body: &str, expect: &[&str]) {
    let s = Scratch::new(name);
    let (ds, before) = committed_dataset(&s);
    let text = format!("{}{body}", header(name, &ds, 7));
    let file = write_pipeline(&s.path, name, &text);
    for cmd in ["run", "status"] {
        let out = cli(&s.path, &[cmd, file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{cmd}: {err}");
        assert!(
            err.contains(&format!("{name}.toml")),
            "{cmd}: names the file: {err}"
        );
        for e in expect {
            assert!(err.contains(e), "{cmd}: expected {e:?} in: {err}");
        }
    }
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
}

#[test]
fn unknown_stage_kind() {
    refused(
        "unknown_kind",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasp\"\n",
        &[
            ":8:",
            "stage \"a\".kind",
            "unknown stage kind \"synthetic_grasp\"",
            "synthetic_grasps",
        ],
    );
}

#[test]
fn unknown_param() {
    refused(
        "unknown_param",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\nparams = { rows = 10, rowz = 3 }\n",
        &[":9:", "stage \"a\".params.rowz", "unknown field `rowz`"],
    );
}

#[test]
fn mistyped_param() {
    refused(
        "mistyped_param",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\n\n[stage.params]\nper_placement = 4\nrows = \"many\"\n",
        &[
            ":12:",
            "stage \"a\".params.rows",
            "invalid type: string \"many\"",
        ],
    );
}

#[test]
fn nan_param() {
    refused(
        "nan_param",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\nparams = { accept_below = nan }\n",
        &[":9:", "stage \"a\".params.accept_below", "finite"],
    );
}

#[test]
fn missing_input_stage() {
    refused(
        "missing_input",
        "[[stage]]\nid = \"sum\"\nkind = \"table_summary\"\ninputs = { rows = \"gen\" }\n",
        &[
            ":9:",
            "stage \"sum\".inputs.rows",
            "missing input: no stage \"gen\"",
        ],
    );
}

#[test]
fn missing_input_slot() {
    refused(
        "missing_slot",
        "[[stage]]\nid = \"sum\"\nkind = \"table_summary\"\n",
        &[
            ":7:",
            "stage \"sum\".inputs",
            "missing input: kind table_summary needs input \"rows\"",
        ],
    );
}

#[test]
fn cycle() {
    refused(
        "cycle",
        "[[stage]]\nid = \"a\"\nkind = \"table_summary\"\ninputs = { rows = \"b\" }\n\n\
         [[stage]]\nid = \"b\"\nkind = \"table_summary\"\ninputs = { rows = \"a\" }\n",
        &["cycle: a -> b -> a", ":7:", "stage \"a\".inputs"],
    );
}

#[test]
fn duplicate_stage_id() {
    refused(
        "duplicate_id",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\n\n[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\n",
        &[
            ":11:",
            "stage \"a\".id",
            "duplicate stage id (first defined on line 7)",
        ],
    );
}

#[test]
fn not_toml() {
    refused(
        "not_toml",
        "[[stage]\nid = \"a\"\n",
        &[":6:", "unclosed array table"],
    );
    let s = Scratch::new("binary");
    let file = s.join("binary.toml");
    std::fs::write(&file, [0xffu8, 0xfe, 0x00, 0x12]).unwrap();
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("binary.toml"), "{}", stderr(&out));
}

#[test]
fn stage_param_out_of_range() {
    refused(
        "zero_per_placement",
        "[[stage]]\nid = \"a\"\nkind = \"synthetic_grasps\"\nparams = { per_placement = 0 }\n",
        &[":9:", "stage \"a\".params.per_placement", "at least 1"],
    );
}

/// A rollout stage after objects, placements and synthesis, with `params` for it.
fn rollout_chain(params: &str) -> String {
    format!(
        "[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\n\
         inputs = {{ placements = \"placements\", objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"roll\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {params}\n"
    )
}

#[test]
fn rollout_zero_or_negative_durations_refused_at_plan_time() {
    for (name, params, field, message) in [
        (
            "zero_lift",
            "{ protocol = { lift_s = 0.0 } }",
            "stage \"roll\".params.protocol.lift_s",
            "must be in (0, 60], got 0",
        ),
        (
            "negative_hold",
            "{ protocol = { hold_s = -0.5 } }",
            "stage \"roll\".params.protocol.hold_s",
            "must be in [0, 60], got -0.5",
        ),
        (
            "zero_friction",
            "{ sim = { friction = 0.0 } }",
            "stage \"roll\".params.sim.friction",
            "must be in (0, 5], got 0",
        ),
        (
            "one_waypoint",
            "{ plan = { waypoints = 1 } }",
            "stage \"roll\".params.plan.waypoints",
            "must be in 2..=1000, got 1",
        ),
        (
            "endless_reach",
            "{ protocol = { reach_s = 1e9 } }",
            "stage \"roll\".params.protocol.reach_s",
            "must be in (0, 60], got 1000000000",
        ),
        (
            "squeeze_under_a_step",
            "{ protocol = { squeeze_s = 0.001 } }",
            "stage \"roll\".params.protocol.squeeze_s",
            "shorter than one step",
        ),
        (
            "wild_rotation",
            "{ perturb_rot_rad = 2.0 }",
            "stage \"roll\".params.perturb_rot_rad",
            "must be in [0, 0.5], got 2",
        ),
        (
            "no_grasps",
            "{ max_grasps = 0 }",
            "stage \"roll\".params.max_grasps",
            "at least 1",
        ),
        (
            "success_above_lift",
            "{ protocol = { success_m = 0.3 } }",
            "stage \"roll\".params.protocol.success_m",
            "no attempt could succeed",
        ),
    ] {
        refused(name, &rollout_chain(params), &[":24:", field, message]);
    }
}

#[test]
fn dataset_path_is_a_file() {
    let s = Scratch::new("dsfile");
    let ds = s.join("not-a-dir");
    std::fs::write(&ds, b"hello").unwrap();
    let file = write_pipeline(&s.path, "p", &gen_and_summary("p", &ds, 10, 1));
    for args in [
        vec!["run", file.to_str().unwrap()],
        vec!["query", ds.to_str().unwrap(), "SELECT 1"],
        vec!["show", ds.to_str().unwrap()],
        vec!["verify", ds.to_str().unwrap()],
    ] {
        let out = cli(&s.path, &args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(
            stderr(&out).contains(&format!("dataset path {} is a file", ds.display())),
            "{args:?}: {}",
            stderr(&out)
        );
    }
    assert_eq!(std::fs::read(&ds).unwrap(), b"hello");
}

fn corrupt_then_refuse(name: &str, damage: impl Fn(&Path)) {
    let s = Scratch::new(name);
    let (ds, _) = committed_dataset(&s);
    let snap = multigrasp::store::Dataset::open(&ds)
        .unwrap()
        .latest()
        .unwrap();
    let victim = snap.tables["grasps"].files[1].path.clone();
    damage(&ds.join(&victim));
    let before = tree_digest(&ds);
    // A query over the table names the file.
    let out = cli(
        &s.path,
        &["query", ds.to_str().unwrap(), "SELECT count(*) FROM grasps"],
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains(&victim), "query: {}", stderr(&out));
    // A run whose stale stage reads the table names the file and writes nothing.
    let file = write_pipeline(
        &s.path,
        "downstream",
        &format!(
            "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = 2000 }}\n\
             shards = {{ count = 2 }}\n\n[[stage]]\nid = \"sum\"\nkind = \"table_summary\"\n\
             inputs = {{ rows = \"gen\" }}\nparams = {{ max_energy = 1.0 }}\n",
            header("good", &ds, 7)
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains(&victim), "run: {}", stderr(&out));
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
}

#[test]
fn truncated_parquet_file() {
    corrupt_then_refuse("truncated", |f| {
        let len = std::fs::metadata(f).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(f)
            .unwrap()
            .set_len(len / 2)
            .unwrap();
    });
}

#[test]
fn corrupted_parquet_file() {
    corrupt_then_refuse("corrupted", |f| {
        let mut bytes = std::fs::read(f).unwrap();
        let n = bytes.len();
        for b in &mut bytes[n / 3..n / 3 + 64] {
            *b = !*b;
        }
        std::fs::write(f, bytes).unwrap();
    });
}

/// A synthesize stage after objects and placements, with `params` for it.
fn synth_chain(params: &str) -> String {
    format!(
        "[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\n\
         inputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {params}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n"
    )
}

#[test]
fn synthesis_and_metrics_parameters_out_of_range_are_refused_by_name() {
    for (name, text, field, message) in [
        (
            "no_object_points",
            synth_chain("{ object_points = 0 }"),
            "stage \"synth\".params.object_points",
            "must be in 1..=4096, got 0",
        ),
        (
            "zero_temp_period",
            synth_chain("{ schedule = { temp_period = 0 } }"),
            "stage \"synth\".params.schedule.temp_period",
            "got 0",
        ),
        (
            "all_pulls_off",
            synth_chain("{ weights = { fc = 0.0, dis = 0.0, pen = 0.0 } }"),
            "stage \"synth\".params.weights",
            "nothing would pull",
        ),
        (
            "huge_noise",
            synth_chain("{ schedule = { noise = 100.0 } }"),
            "stage \"synth\".params.schedule.noise",
            "must be in [0, 10], got 100",
        ),
        (
            "far_start",
            synth_chain("{ init = { standoff_max = 10.0 } }"),
            "stage \"synth\".params.init.standoff_max",
            "got 10",
        ),
        (
            "no_combo",
            synth_chain("{ max_per_combo = 0 }"),
            "stage \"synth\".params.max_per_combo",
            "at least 1",
        ),
        (
            "frictionless_q1",
            synth_chain("{}").replace(
                "inputs = { grasps = \"synth\"",
                "params = { mu = 0.0 }\ninputs = { grasps = \"synth\"",
            ),
            "stage \"metrics\".params.mu",
            "must be in (0, 2], got 0",
        ),
        (
            "no_min_contacts",
            synth_chain("{}").replace(
                "inputs = { grasps = \"synth\"",
                "params = { min_contacts = 0 }\ninputs = { grasps = \"synth\"",
            ),
            "stage \"metrics\".params.min_contacts",
            "must be in 1..=64, got 0",
        ),
    ] {
        refused(name, &text, &[field, message]);
    }
}

/// `MULTIGRASP_DEVICE` naming a device this build lacks (wgpu without the `wgpu` feature, or
/// no device at all): exit 2 before anything runs, the variable named, the dataset unchanged.
#[test]
fn unknown_device() {
    let s = Scratch::new("unknown_device");
    let (ds, before) = committed_dataset(&s);
    let file = write_pipeline(&s.path, "device", &gen_and_summary("device", &ds, 3000, 2));
    let wgpu_built = cfg!(feature = "wgpu");
    for (value, expect) in [
        ("tpu", "MULTIGRASP_DEVICE=\"tpu\" names no device"),
        ("wgpu", "build with `--features wgpu`"),
    ] {
        if value == "wgpu" && wgpu_built {
            continue;
        }
        let out = std::process::Command::new(bin())
            .args(["run", file.to_str().unwrap()])
            .current_dir(&s.path)
            .env("MULTIGRASP_DEVICE", value)
            .output()
            .unwrap();
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{value}: {err}");
        assert!(
            err.contains(expect),
            "{value}: expected {expect:?} in: {err}"
        );
    }
    assert_eq!(tree_digest(&ds), before, "the dataset changed");
}
