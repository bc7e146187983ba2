//! Stage kind `train_policy` and the learned controller of `rollout`: the same seed and
//! thread count give the same policy table; the policy drives rollouts that the report
//! lists as their own controller; a policy of another hand or observation layout is
//! refused naming the mismatch; a killed training resumes from its checkpoint; rollout
//! stages with the same `seeds` start from the same perturbed reaches, and the report pairs
//! a learned controller with the scripted one attempt by attempt.

use std::path::Path;

use multigrasp::pipeline::RunOptions;
use multigrasp::rl::{LAYOUT, read_policy};
use multigrasp::store::Dataset;

use crate::common::{
    Scratch, cli, find_file, header, load, query_count, read_table, run_in_process, stderr, stdout,
    table_hashes, tree_digest, write_pipeline,
};

/// Grasps of one cube+cylinder placement (4 short proposals), a tiny policy trained on
/// them, and the policy's rollouts (`rollout` = the rollout stage's params).
fn pipeline(ds: &Path, train: &str, rollout: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 4, steps = 400, mala_steps = 300 }}\n\n\
         [[stage]]\nid = \"policy\"\nkind = \"train_policy\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"], \
         variants = 1, envs = 4, checkpoint_every = 1, {train} }}\n\n\
         [[stage]]\nid = \"policy_rollouts\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\", policy = \"policy\" }}\n\
         params = {{ attempts = 2, {rollout} }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n",
        header("pol", ds, 3)
    )
}

/// Runs pipeline file `file` in this process on two threads.
fn run_on_two_threads(file: &Path) {
    run_in_process(
        &load(file, &multigrasp::stages::builtin()),
        &RunOptions {
            jobs: Some(2),
            ..Default::default()
        },
    );
}

#[test]
fn the_same_seed_gives_the_same_policy_table_and_the_policy_drives_rollouts() {
    let s = Scratch::new("policy_stage");
    let mut tables = Vec::new();
    for k in 0..2 {
        let ds = s.join(&format!("ds{k}"));
        let file = write_pipeline(
            &s.path,
            &format!("p{k}"),
            &pipeline(
                &ds,
                "iterations = 3",
                "controller = \"policy\", max_grasps = 2",
            ),
        );
        run_on_two_threads(&file);
        let d = Dataset::open(&ds).unwrap();
        assert_eq!(
            query_count(&d, "SELECT count(*) AS n FROM policy_log"),
            3,
            "one log row per iteration"
        );
        assert_eq!(
            query_count(&d, "SELECT max(env_steps) AS n FROM policy_log"),
            3 * 4 * 16,
            "iterations x environments x horizon"
        );
        assert_eq!(
            query_count(
                &d,
                "SELECT count(*) AS n FROM rollouts WHERE controller = 'policy'"
            ),
            4,
            "2 grasps x 2 attempts, all with the policy"
        );
        tables.push((table_hashes(&ds, "policy"), table_hashes(&ds, "policy_log")));
        // The table reads back: the hand, its layout, the iterations.
        let (cfg, tensors) = read_policy(&read_table(&ds, "policy"), "policy").unwrap();
        assert_eq!(cfg.iteration, 3);
        assert_eq!(cfg.layout, LAYOUT);
        assert_eq!(cfg.hand, "shadow_hand_right");
        assert!(tensors.contains_key("actor1.weight") && tensors.contains_key("log_std"));
    }
    assert_eq!(tables[0].0, tables[1].0, "the same policy table");

    // The report gives the policy its own row (next to nothing scripted here).
    let ds = s.join("ds0");
    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--all"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let row = text
        .lines()
        .find(|l| l.contains(" policy ") && l.contains("rollouts"))
        .unwrap_or_else(|| panic!("{text}"));
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(&cols[4..6], ["2", "4"], "{row}");
}

#[test]
fn rollouts_with_the_same_seeds_share_their_starts_and_the_report_pairs_them() {
    let s = Scratch::new("policy_paired");
    let ds = s.join("ds");
    // `scripted` draws its own perturbations; `again` (the same parameters) and the policy
    // take them with `seeds = "scripted"`; `other` (no `seeds`) draws its own.
    let rollout = |id: &str, extra: &str| {
        format!(
            "[[stage]]\nid = \"{id}\"\nkind = \"rollout\"\n\
             inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\"{} }}\n\
             params = {{ attempts = 2, max_grasps = 2{extra} }}\n\
             outputs = {{ rollouts = \"r_{id}\", trajectories = \"t_{id}\" }}\n\n",
            if extra.contains("policy") {
                ", policy = \"policy\""
            } else {
                ""
            }
        )
    };
    let text = pipeline(
        &ds,
        "iterations = 1",
        "controller = \"policy\", max_grasps = 1",
    ) + &rollout("scripted", "")
        + &rollout("again", ", seeds = \"scripted\"")
        + &rollout("other", "")
        + &rollout("learned", ", controller = \"policy\", seeds = \"scripted\"");
    let file = write_pipeline(&s.path, "p", &text);
    run_on_two_threads(&file);
    let d = Dataset::open(&ds).unwrap();
    let same = |t: &str, on: &str| {
        query_count(
            &d,
            &format!(
                "SELECT count(*) AS n FROM r_scripted a JOIN {t} b USING (grasp_id, attempt) WHERE {on}"
            ),
        )
    };
    assert_eq!(
        same("r_again", "a.seed = b.seed"),
        4,
        "2 grasps x 2 attempts"
    );
    assert_eq!(same("r_learned", "a.seed = b.seed"), 4);
    assert_eq!(
        same("r_other", "a.seed = b.seed"),
        0,
        "its own perturbations"
    );
    assert_eq!(same("r_other", "true"), 4);
    // The same parameters from the same starts: the same rollouts.
    assert_eq!(
        same(
            "r_again",
            "a.success = b.success AND a.steps = b.steps AND a.lift = b.lift AND a.max_lift = b.max_lift"
        ),
        4
    );

    // The report pairs the policy with both scripted tables that share its starts, and
    // counts what each lifted alone (in the text and in the HTML page).
    let html = s.join("html");
    let out = cli(
        &s.path,
        &[
            "report",
            ds.to_str().unwrap(),
            "--all",
            "--html",
            html.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let section = text
        .split("paired comparisons")
        .nth(1)
        .unwrap_or_else(|| panic!("{text}"));
    let rows: Vec<Vec<&str>> = section
        .lines()
        .map(|l| l.split_whitespace().collect::<Vec<_>>())
        .filter(|c| c.len() == 10 && c[2] == "r_learned")
        .collect();
    let bases: Vec<&str> = rows.iter().map(|c| c[3]).collect();
    assert_eq!(bases, ["r_again", "r_scripted"], "{section}");
    let gained = same("r_learned", "b.success AND NOT a.success");
    let lost = same("r_learned", "a.success AND NOT b.success");
    for c in &rows {
        assert_eq!(c[4], "4", "{section}");
        assert_eq!(c[7..9], [gained.to_string(), lost.to_string()], "{section}");
        let p: f64 = c[9].parse().unwrap();
        assert!((0.0..=1.0).contains(&p), "{section}");
        if gained == lost {
            assert_eq!(c[9], "1.000", "{section}");
        }
    }
    assert!(
        !section.lines().any(|l| l.contains("r_other")),
        "no pairing across other starts: {section}"
    );
    let page = std::fs::read_to_string(html.join("index.html")).unwrap();
    let table = &page[page.find("id=\"paired\"").expect("a paired table")..];
    let table = &table[..table.find("</table>").unwrap()];
    let cells = format!("<td>{gained}</td><td>{lost}</td>");
    assert!(
        table.matches("<td>r_learned</td>").count() == 2 && table.matches(&cells).count() == 2,
        "{table}"
    );
}

#[test]
fn a_policy_for_another_hand_or_observation_layout_is_refused() {
    let s = Scratch::new("policy_refused");
    let ds = s.join("ds");
    let file = write_pipeline(
        &s.path,
        "p",
        &pipeline(
            &ds,
            "iterations = 1",
            "controller = \"policy\", max_grasps = 1",
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let (cfg, _) = read_policy(&read_table(&ds, "policy"), "policy").unwrap();
    let dofs = cfg.dofs;
    // The table's own hand hash fits; another hash or another layout does not.
    cfg.check_fits("policy", &cfg.hand, &cfg.hand_hash, dofs)
        .unwrap();
    let e = cfg
        .check_fits("policy", "my_hand", "0123abcd", dofs)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("policy table policy") && e.contains("my_hand") && e.contains(&cfg.hand_hash),
        "{e}"
    );
    let e = cfg
        .check_fits("policy", &cfg.hand, &cfg.hand_hash, dofs + 2)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("observes") && e.contains(&cfg.obs_len.to_string()),
        "{e}"
    );
    let mut other = cfg.clone();
    other.layout = "lift-v0".into();
    let e = other
        .check_fits("policy", &cfg.hand, &cfg.hand_hash, dofs)
        .unwrap_err()
        .to_string();
    assert!(e.contains("lift-v0"), "{e}");

    // A rollout asked for the policy without the input: refused, naming what is missing;
    // the dataset keeps what it had.
    let before = tree_digest(&ds);
    let text = pipeline(
        &ds,
        "iterations = 1",
        "controller = \"policy\", max_grasps = 1",
    )
    .replace(", policy = \"policy\" }", " }");
    let file = write_pipeline(&s.path, "p2", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_ne!(out.status.code(), Some(0));
    let err = stderr(&out);
    assert!(err.contains("needs a policy input"), "{err}");
    let after = tree_digest(&ds);
    let committed = |t: &std::collections::BTreeMap<String, String>| {
        t.iter()
            .filter(|(k, _)| !k.contains("_meta/runs") && !k.contains("_staging"))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        committed(&before).len(),
        committed(&after).len(),
        "nothing committed or lost"
    );
}

#[test]
fn a_killed_training_resumes_from_its_checkpoint() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let s = Scratch::new("policy_resume");
    let ds = s.join("ds");
    let text = pipeline(
        &ds,
        "iterations = 40, envs = 32",
        "controller = \"policy\", max_grasps = 1",
    )
    .replace("envs = 4, checkpoint_every = 1, ", "checkpoint_every = 4, ");
    let file = write_pipeline(&s.path, "p", &text);
    let mut child = Command::new(crate::common::bin())
        .args(["run", file.to_str().unwrap()])
        .current_dir(&s.path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    loop {
        if find_file(&ds, "checkpoint.json").is_some() {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no checkpoint written"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before a checkpoint"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let err = stderr(&out);
    let at: i64 = err
        .split("resumed from the checkpoint of iteration ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resume message: {err}"));
    assert!(at >= 4 && at % 4 == 0 && at < 40, "{at}");
    let d = Dataset::open(&ds).unwrap();
    // The log is whole: one row per iteration, from the first run up to the checkpoint.
    assert_eq!(query_count(&d, "SELECT count(*) AS n FROM policy_log"), 40);
    assert_eq!(
        query_count(&d, "SELECT count(DISTINCT iteration) AS n FROM policy_log"),
        40
    );
    assert_eq!(
        query_count(&d, "SELECT max(env_steps) AS n FROM policy_log"),
        40 * 32 * 16
    );
}

#[test]
fn a_smoothing_factor_squeeze_or_seed_stream_out_of_range_is_refused_naming_the_field() {
    let s = Scratch::new("policy_bad_env");
    let ds = s.join("ds");
    // (the training's extra parameters, the rollout's, the field, the range the error gives;
    // NaN is refused before the range check, as every NaN parameter.)
    for (train, rollout, field, range) in [
        (", env = { smooth = 1.0 }", "", "env.smooth", "[0, 1)"),
        (", env = { smooth = -0.1 }", "", "env.smooth", "[0, 1)"),
        (", env = { smooth = nan }", "", "env.smooth", ""),
        (
            ", env = { squeeze_rad = 1.5 }",
            "",
            "env.squeeze_rad",
            "[0, 1]",
        ),
        (
            ", env = { squeeze_rad = -0.1 }",
            "",
            "env.squeeze_rad",
            "[0, 1]",
        ),
        ("", ", seeds = \" \"", "seeds", "seed stream"),
    ] {
        let file = write_pipeline(
            &s.path,
            "p",
            &pipeline(
                &ds,
                &format!("iterations = 1{train}"),
                &format!("controller = \"policy\", max_grasps = 1{rollout}"),
            ),
        );
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{field} {train}{rollout}: {err}"
        );
        assert!(err.contains(field) && err.contains(range), "{err}");
        assert!(!ds.join("policy").exists(), "nothing written");
    }
}

/// The policy stage's inputs in [`pipeline`], and the same with a `generated` grasps table.
const POLICY_INPUTS: &str = "inputs = { grasps = \"synth\", placements = \"placements\", objects = \"objects\" }\nparams = { splits";

#[test]
fn a_curriculum_draws_from_its_three_pools_and_a_generated_input_needs_one() {
    let s = Scratch::new("policy_curriculum");
    let ds = s.join("ds");
    // A second synthesis stage's grasps stand in for generated ones (any grasps table of the
    // same placements).
    let with_generated = |train: &str| {
        pipeline(&ds, train, "controller = \"policy\", max_grasps = 1").replace(
            POLICY_INPUTS,
            &POLICY_INPUTS.replace(" }\n", ", generated = \"synth2\" }\n"),
        ) + "\n[[stage]]\nid = \"synth2\"\nkind = \"synthesize\"\n\
             inputs = { placements = \"placements\", objects = \"objects\" }\n\
             params = { proposals = 3, steps = 400, mala_steps = 300 }\n\
             outputs = { grasps = \"grasps2\" }\n"
    };
    // Refused by name, exit 2, nothing of the policy written: generated grasps without a
    // curriculum, with specialist bins, and a share outside [0, 1].
    for (train, says) in [
        ("iterations = 2", "input `generated`: only the curriculum"),
        (
            "iterations = 2, bins = [0], curriculum = { exact = 1 }",
            "input `generated` with params.bins",
        ),
        (
            "iterations = 2, curriculum = { generated_fraction = 1.5 }",
            "curriculum.generated_fraction",
        ),
    ] {
        let text = with_generated(train);
        let text = if train.contains("bins") {
            text.replace(
                "objects = \"objects\", generated",
                "objects = \"objects\", bins = \"bins\", generated",
            ) + "\n[[stage]]\nid = \"bins\"\nkind = \"bins\"\ninputs = { grasps = \"synth\", placements = \"placements\" }\n"
        } else {
            text
        };
        let file = write_pipeline(&s.path, "p", &text);
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{train}: {err}");
        assert!(err.contains(says), "{train}: {err}");
        assert!(!ds.join("policy").exists(), "{train}: no policy written");
    }

    // The curriculum: period 1 on the exact reaches (one per synthetic grasp), period 2 on
    // the perturbed synthetic and generated ones, period 3 mostly generated.
    let file = write_pipeline(
        &s.path,
        "p",
        &with_generated(
            "iterations = 4, curriculum = { exact = 1, imprecise = 2, generated_fraction = 0.75 }",
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(0), "{err}");
    let d = Dataset::open(&ds).unwrap();
    let synth = query_count(&d, "SELECT count(*) AS n FROM grasps");
    let generated = query_count(&d, "SELECT count(*) AS n FROM grasps2");
    let line = err
        .lines()
        .find(|l| l.contains("curriculum: "))
        .unwrap_or_else(|| panic!("no curriculum line: {err}"));
    // One reach per grasp, each stable here (variants = 1).
    assert!(
        line.contains(&format!(
            "{synth} tasks ({synth} grasps x 1 reaches, 0 unstable dropped), 4 environments; curriculum: {synth} exact synthetic, {synth} perturbed synthetic, {generated} generated tasks ({generated} generated grasps x 1 reaches); periods of 1 and 2 iterations, then 75% generated"
        )),
        "{line}"
    );
    // Each iteration's line says its period and the pools' shares.
    for (k, period, draws) in [
        (1, 1, "[1.00, 0.00, 0.00]"),
        (2, 2, "[0.00, 0.50, 0.50]"),
        (3, 2, "[0.00, 0.50, 0.50]"),
        (4, 3, "[0.00, 0.25, 0.75]"),
    ] {
        let want =
            format!("curriculum period {period} (draws {draws} of exact, synthetic, generated)");
        let line = err
            .lines()
            .find(|l| l.contains(&format!("policy  shard 0: {k}/4 ")))
            .unwrap_or_else(|| panic!("no line of iteration {k}: {err}"));
        assert!(line.contains(&want), "{line}");
    }
    assert_eq!(query_count(&d, "SELECT count(*) AS n FROM policy_log"), 4);
    // The policy drove its rollouts.
    assert!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM rollouts WHERE controller = 'policy'"
        ) > 0
    );
}
