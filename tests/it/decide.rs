//! Stage kind `train_decision` and `rollout`'s `controller = "decision"` (issue 37): the
//! branches start exactly where a scripted rollout with the same `seeds` starts and their
//! arm 0 is that rollout; a model with one arm drives rollouts identical to the scripted
//! ones; the trained model read back picks, attempt by attempt, the arm whose branch the
//! decided rollout then reproduces; the same rows on one thread and on two; the fit's loss
//! falls; bad settings are refused naming the field.

use std::collections::BTreeMap;
use std::path::Path;

use arrow_array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Int32Array, StringArray, UInt64Array,
};
use multigrasp::pipeline::RunOptions;

use crate::common::{
    Scratch, cli, header, load, read_table, run_in_process, stderr, table_hashes, write_pipeline,
};

/// Grasps of one cube+cylinder placement, their scripted rollouts, a decision trained on
/// them with those rollouts' starts (`decide` = its extra params), its rollouts from the same
/// starts, and a one-arm decision with its rollouts.
fn pipeline(ds: &Path, decide: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 4, steps = 400, mala_steps = 300 }}\n\n\
         [[stage]]\nid = \"scripted\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 3, accepted_only = false }}\n\n\
         [[stage]]\nid = \"decide\"\nkind = \"train_decision\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"], accepted_only = false, attempts = 3, seeds = \"scripted\", fit = {{ iterations = 300, log_every = 50 }}, {decide} }}\n\n\
         [[stage]]\nid = \"decided\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\", policy = \"decide.policy\" }}\n\
         params = {{ attempts = 3, accepted_only = false, controller = \"decision\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"decided_rollouts\", trajectories = \"decided_trajectories\" }}\n\n\
         [[stage]]\nid = \"one_arm\"\nkind = \"train_decision\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"], accepted_only = false, attempts = 1, fit = {{ iterations = 10 }}, decide = {{ scales = [1.0], levels = [0.0] }} }}\n\
         outputs = {{ policy = \"one_arm_policy\", decision_log = \"one_arm_log\", decision_data = \"one_arm_data\" }}\n\n\
         [[stage]]\nid = \"one_arm_rollouts\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\", policy = \"one_arm.policy\" }}\n\
         params = {{ attempts = 3, accepted_only = false, controller = \"decision\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"one_arm_rollouts\", trajectories = \"one_arm_trajectories\" }}\n",
        header("dec", ds, 5)
    )
}

const ARMS: &str = "decide = { probe_s = -0.25, scales = [1.0, 2.0], levels = [0.0, 0.3] }";

/// A rollouts table by (grasp id, attempt): success, end and highest lifts, steps, detail.
type Attempts = BTreeMap<(u64, i32), (bool, Vec<f32>, Vec<f32>, i32, String, u64)>;

fn attempts(ds: &Path, table: &str) -> Attempts {
    let mut out = BTreeMap::new();
    for b in read_table(ds, table) {
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let g = col("grasp_id");
        let g = g.as_any().downcast_ref::<UInt64Array>().unwrap();
        let a = col("attempt");
        let a = a.as_any().downcast_ref::<Int32Array>().unwrap();
        let ok = col("success");
        let ok = ok.as_any().downcast_ref::<BooleanArray>().unwrap();
        let steps = col("steps");
        let steps = steps.as_any().downcast_ref::<Int32Array>().unwrap();
        let detail = col("failure_detail");
        let detail = detail.as_any().downcast_ref::<StringArray>().unwrap();
        let seed = col("seed");
        let seed = seed.as_any().downcast_ref::<UInt64Array>().unwrap();
        let list = |n: &str, i: usize| -> Vec<f32> {
            let c = col(n);
            let l = c.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
            let v = l.value(i);
            v.as_any()
                .downcast_ref::<Float32Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        for i in 0..b.num_rows() {
            out.insert(
                (g.value(i), a.value(i)),
                (
                    ok.value(i),
                    list("lift", i),
                    list("max_lift", i),
                    steps.value(i),
                    detail.value(i).to_string(),
                    seed.value(i),
                ),
            );
        }
    }
    out
}

/// decision_data by (grasp id, attempt): seed, reached, per-arm lifted, chosen arm.
type Branched = BTreeMap<(u64, i32), (u64, bool, Vec<f32>, i32)>;

fn branches(ds: &Path, table: &str) -> Branched {
    let mut out = BTreeMap::new();
    for b in read_table(ds, table) {
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let g = col("grasp_id");
        let g = g.as_any().downcast_ref::<UInt64Array>().unwrap();
        let a = col("attempt");
        let a = a.as_any().downcast_ref::<Int32Array>().unwrap();
        let s = col("seed");
        let s = s.as_any().downcast_ref::<UInt64Array>().unwrap();
        let r = col("reached");
        let r = r.as_any().downcast_ref::<BooleanArray>().unwrap();
        let c = col("chosen");
        let c = c.as_any().downcast_ref::<Int32Array>().unwrap();
        let l = col("lifted");
        let l = l.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
        for i in 0..b.num_rows() {
            let v = l.value(i);
            let v = v
                .as_any()
                .downcast_ref::<Float32Array>()
                .unwrap()
                .values()
                .to_vec();
            out.insert(
                (g.value(i), a.value(i)),
                (s.value(i), r.value(i), v, c.value(i)),
            );
        }
    }
    out
}

fn run_on(file: &Path, jobs: usize) {
    run_in_process(
        &load(file, &multigrasp::stages::builtin()),
        &RunOptions {
            jobs: Some(jobs),
            ..Default::default()
        },
    );
}

#[test]
fn a_decision_branches_from_the_scripted_starts_and_its_rollouts_follow_its_choices() {
    let s = Scratch::new("decide_stage");
    let mut hashes = Vec::new();
    for jobs in [1, 2] {
        let ds = s.join(&format!("ds{jobs}"));
        let file = write_pipeline(&s.path, &format!("p{jobs}"), &pipeline(&ds, ARMS));
        run_on(&file, jobs);
        hashes.push((
            table_hashes(&ds, "decision_data"),
            table_hashes(&ds, "policy"),
            table_hashes(&ds, "decided_rollouts"),
        ));
    }
    assert_eq!(hashes[0], hashes[1], "the same rows on one thread and two");
    let ds = s.join("ds2");
    let scripted = attempts(&ds, "rollouts");
    let data = branches(&ds, "decision_data");
    assert_eq!(scripted.len(), 12, "4 grasps x 3 attempts");
    assert_eq!(
        data.keys().collect::<Vec<_>>(),
        scripted.keys().collect::<Vec<_>>()
    );
    let arms = 2 * 2 * 2;
    let mut differ = 0;
    for (k, (seed, reached, lifted, _)) in &data {
        let r = &scripted[k];
        assert_eq!(*seed, r.5, "{k:?}: the scripted rollout's start");
        assert!(*reached, "{k:?}");
        assert_eq!(lifted.len(), arms);
        assert_eq!(
            lifted[0] == 1.0,
            r.0,
            "{k:?}: arm 0 is the scripted rollout"
        );
        differ += usize::from(lifted.iter().any(|v| *v != lifted[0]));
    }
    // The read-back model decides as the trained one: each decided rollout lifts exactly
    // when its chosen arm's branch did.
    let decided = attempts(&ds, "decided_rollouts");
    for (k, (_, _, lifted, chosen)) in &data {
        assert!((0..arms as i32).contains(chosen));
        assert_eq!(
            decided[k].0,
            lifted[*chosen as usize] == 1.0,
            "{k:?} arm {chosen}"
        );
    }
    // One arm: the scripted controller, row for row.
    let one = attempts(&ds, "one_arm_rollouts");
    assert_eq!(one, scripted);
    // The fit: a log row every 50 steps and at 0, its loss falling from ln 2.
    let log = read_table(&ds, "decision_log");
    let loss: Vec<f32> = log
        .iter()
        .flat_map(|b| {
            let c = b.column_by_name("loss").unwrap();
            c.as_any()
                .downcast_ref::<Float32Array>()
                .unwrap()
                .values()
                .to_vec()
        })
        .collect();
    assert_eq!(loss.len(), 7);
    assert!((loss[0] - std::f32::consts::LN_2).abs() < 1e-6, "{loss:?}");
    assert!(loss[6] < loss[0], "{loss:?}");
    eprintln!("{differ} of 12 attempts where the arms differ");
}

#[test]
fn bad_decision_settings_are_refused_naming_the_field() {
    let s = Scratch::new("decide_bad");
    let ds = s.join("ds");
    for (decide, field) in [
        ("decide = { levels = [0.1, 0.2] }", "decide.levels"),
        ("decide = { scales = [2.0] }", "decide.scales"),
        ("decide = { probe_s = nan }", "decide.probe_s"),
        ("decide = { probe_s = 2.0 }", "decide.probe_s"),
        ("fit = { lr = 0.0 }", "fit.lr"),
    ] {
        let text =
            pipeline(&ds, decide).replace("fit = { iterations = 300, log_every = 50 }, ", "");
        let file = write_pipeline(&s.path, "p", &text);
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{decide}: {err}");
        assert!(err.contains(field), "{field}: {err}");
        assert!(!ds.join("policy").exists(), "nothing written");
    }
}

/// A `train_decision` stage `id` that pools the `decision_data` tables `pooled` (slot ->
/// stage output) with its own `attempts`.
fn pooled_stage(id: &str, attempts: usize, pooled: &[&str], decide: &str) -> String {
    let inputs: String = pooled
        .iter()
        .enumerate()
        .map(|(k, t)| format!(", pooled_{} = \"{t}\"", k + 1))
        .collect();
    format!(
        "\n[[stage]]\nid = \"{id}\"\nkind = \"train_decision\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\"{inputs} }}\n\
         params = {{ splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"], accepted_only = false, attempts = {attempts}, fit = {{ iterations = 300, log_every = 50 }}, {decide} }}\n\
         outputs = {{ policy = \"{id}_policy\", decision_log = \"{id}_log\", decision_data = \"{id}_data\" }}\n"
    )
}

/// Rollouts `{name}_rollouts` of the decision model `policy` from the scripted starts.
fn decided_stage(name: &str, policy: &str) -> String {
    format!(
        "\n[[stage]]\nid = \"{name}_rollouts\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\", policy = \"{policy}\" }}\n\
         params = {{ attempts = 3, accepted_only = false, controller = \"decision\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"{name}_rollouts\", trajectories = \"{name}_trajectories\" }}\n"
    )
}

#[test]
fn a_decision_fits_on_branches_pooled_from_earlier_stages() {
    let s = Scratch::new("decide_pooled");
    let ds = s.join("ds");
    let text = pipeline(&ds, ARMS)
        + &pooled_stage("pooled", 0, &["decide.decision_data"], ARMS)
        + &pooled_stage(
            "twice",
            1,
            &["decide.decision_data", "decide.decision_data"],
            ARMS,
        )
        + &decided_stage("pooled", "pooled.policy");
    let file = write_pipeline(&s.path, "p", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(0), "{err}");
    // The source's 12 attempts (4 grasps x 3), once and twice, beside each stage's own.
    assert!(
        err.contains("0 attempts of this stage and 12 pooled (decision_data: 12)"),
        "{err}"
    );
    assert!(
        err.contains(
            "4 attempts of this stage and 24 pooled (decision_data: 12, decision_data: 12)"
        ),
        "{err}"
    );
    assert_eq!(branches(&ds, "pooled_data").len(), 0, "nothing branched");
    assert_eq!(
        branches(&ds, "twice_data").len(),
        4,
        "its own attempt per grasp"
    );
    // Fitted on the same attempts (features as stored, at f32), the pooled model is the
    // source's to within the rounding, and decides as it does, attempt for attempt.
    let tensors = |table: &str| {
        multigrasp::pipeline::read_tensor_table(&read_table(&ds, table), table, |m| panic!("{m}"))
            .unwrap()
            .2
    };
    let (a, b) = (tensors("policy"), tensors("pooled_policy"));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, (_, va)) in &a {
        let worst = va
            .iter()
            .zip(&b[name].1)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-3, "{name}: {worst}");
    }
    assert_eq!(
        attempts(&ds, "pooled_rollouts"),
        attempts(&ds, "decided_rollouts")
    );

    // Refused by name, exit 2: nothing to fit on, and branches of other arms.
    for (stage, says) in [
        (
            pooled_stage("empty", 0, &[], ARMS),
            "attempts = 0 branches nothing",
        ),
        (
            pooled_stage("mixed", 1, &["one_arm.decision_data"], ARMS),
            "input pooled_1 (table \"one_arm_data\"): 1 arms per attempt, this stage's decide settings have 8",
        ),
    ] {
        let file = write_pipeline(&s.path, "bad", &(pipeline(&ds, ARMS) + &stage));
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(says), "{says}: {err}");
    }
}

/// `fit.per_grasp`: a teacher that rehearses the grasps it will lift. Branched on a stream of
/// its own, each grasp gets the arm that lifted most of its attempts (ties: the lower), the
/// policy table lists it, and the rollouts from the scripted starts take that arm whatever
/// the features show: each lifts exactly when the scripted-start branch of that arm did. A
/// fit on the same branches pooled lists the same arms.
#[test]
fn a_per_grasp_decision_takes_each_grasps_most_lifting_arm() {
    let s = Scratch::new("decide_per_grasp");
    let ds = s.join("ds");
    let per_grasp = |id: &str, attempts: usize, pooled: &[&str]| {
        pooled_stage(id, attempts, pooled, ARMS).replace(
            "fit = { iterations = 300, log_every = 50 }",
            "fit = { iterations = 300, log_every = 50, per_grasp = true }",
        )
    };
    let text = pipeline(&ds, ARMS)
        + &per_grasp("rehearse", 3, &[])
        + &per_grasp("rehearse_pooled", 0, &["rehearse.decision_data"])
        + &decided_stage("rehearsed", "rehearse.policy");
    let file = write_pipeline(&s.path, "p", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.contains("per grasp: 4 grasps"), "{err}");
    // The arms as the branches of its own stream say (3 attempts of each of 4 grasps).
    let own = branches(&ds, "rehearse_data");
    let scripted_starts = branches(&ds, "decision_data");
    assert_eq!(own.len(), 12);
    let mut want: BTreeMap<u64, Vec<f32>> = BTreeMap::new();
    for ((g, _), (seed, reached, lifted, _)) in &own {
        assert!(*reached);
        assert!(
            scripted_starts.values().all(|b| b.0 != *seed),
            "a stream of its own"
        );
        let c = want.entry(*g).or_insert_with(|| vec![0.0; lifted.len()]);
        for (n, l) in c.iter_mut().zip(lifted) {
            *n += l;
        }
    }
    let most = |c: &Vec<f32>| {
        let mut best = 0;
        for (a, n) in c.iter().enumerate() {
            if *n > c[best] {
                best = a;
            }
        }
        best
    };
    let want: Vec<(u64, usize)> = want.iter().map(|(g, c)| (*g, most(c))).collect();
    let listed = |table: &str| -> Vec<(u64, usize)> {
        let (config, _, _) =
            multigrasp::pipeline::read_tensor_table(&read_table(&ds, table), table, |m| {
                panic!("{m}")
            })
            .unwrap();
        let v: serde_json::Value = serde_json::from_str(&config).unwrap();
        serde_json::from_value(v["grasp_arms"].clone()).unwrap()
    };
    assert!(
        want.iter().any(|(_, a)| *a != 0),
        "some grasp leaves the scripted arm: {want:?}"
    );
    assert_eq!(listed("rehearse_policy"), want);
    assert_eq!(listed("rehearse_pooled_policy"), want, "pooled: the same");
    for ((g, _), (_, _, _, chosen)) in &own {
        let arm = want.iter().find(|(id, _)| id == g).unwrap().1;
        assert_eq!(*chosen as usize, arm, "grasp {g}: its arm on every attempt");
    }
    // From the scripted starts, each rollout lifts exactly when its grasp's arm did there.
    let rehearsed = attempts(&ds, "rehearsed_rollouts");
    assert_eq!(rehearsed.len(), 12);
    for ((g, a), (_, _, lifted, _)) in &scripted_starts {
        let arm = want.iter().find(|(id, _)| id == g).unwrap().1;
        assert_eq!(
            rehearsed[&(*g, *a)].0,
            lifted[arm] == 1.0,
            "grasp {g} attempt {a} arm {arm}"
        );
    }
    eprintln!("per-grasp arms {want:?}");
}
