//! Incremental recomputation: what reruns after a change of params, of code version, of
//! nothing; status reasons; --until, --only, --force; stages registered by a test.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use multigrasp::pipeline::{
    self, Event, InputSlot, OutputDecl, Pipeline, Registry, RunOptions, ShardContext, Stage,
    StageError, StageState,
};
use multigrasp::store::Dataset;
use serde::{Deserialize, Serialize};

use crate::common::*;

/// A test stage kind: copies a synthetic grasps table, counting the shards it runs.
struct Copy<const V: u32> {
    shards_run: Arc<AtomicUsize>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct CopyParams {
    note: String,
}

impl<const V: u32> Stage for Copy<V> {
    type Params = CopyParams;
    const KIND: &'static str = "copy";
    const CODE_VERSION: u32 = V;
    const ABOUT: &'static str = "copies its input (tests)";

    fn inputs(&self) -> Vec<InputSlot> {
        vec![InputSlot {
            name: "src",
            schema: Some("synthetic_grasps"),
            required: true,
        }]
    }

    fn outputs(&self, _: &CopyParams) -> Vec<OutputDecl> {
        vec![OutputDecl::new("copied", "synthetic_grasps")]
    }

    fn run_shard(&self, _: &CopyParams, ctx: &mut ShardContext<'_>) -> Result<(), StageError> {
        self.shards_run.fetch_add(1, Ordering::SeqCst);
        let input = ctx.input("src")?;
        let range = ctx.shard.rows.clone().unwrap_or(0..input.rows);
        for b in input.read_rows(range)? {
            ctx.write("copied", &b)?;
        }
        Ok(())
    }
}

fn registry<const V: u32>(counter: &Arc<AtomicUsize>) -> Registry {
    let mut r = multigrasp::stages::builtin();
    r.register(Copy::<V> {
        shards_run: counter.clone(),
    });
    r
}

/// gen -> copy -> sum, plus an independent `other`.
fn text(ds: &std::path::Path, rows: u64, sum_params: &str, copy_note: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"gen\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = {rows} }}\nshards = {{ count = 4 }}\n\n\
         [[stage]]\nid = \"copy\"\nkind = \"copy\"\ninputs = {{ src = \"gen\" }}\nparams = {{ note = \"{copy_note}\" }}\nshards = {{ over = \"src\", size = 300 }}\n\n\
         [[stage]]\nid = \"sum\"\nkind = \"table_summary\"\ninputs = {{ rows = \"copy\" }}\nparams = {{ {sum_params} }}\n\n\
         [[stage]]\nid = \"other\"\nkind = \"synthetic_grasps\"\nparams = {{ rows = 50 }}\noutputs = {{ grasps = \"other_grasps\" }}\n",
        header("inc", ds, 3)
    )
}

fn resolve(s: &Scratch, text: &str, reg: &Registry) -> Pipeline {
    let file = write_pipeline(&s.path, "inc", text);
    load(&file, reg)
}

fn state_of(p: &Pipeline, ds: &std::path::Path, id: &str) -> StageState {
    let snap = Dataset::open(ds).unwrap().latest().unwrap();
    p.status(&snap)
        .into_iter()
        .find(|s| s.id == id)
        .unwrap()
        .state
}

fn log_events(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn only_what_changed_is_recomputed() {
    let s = Scratch::new("incremental");
    let ds = s.join("ds");
    let count = Arc::new(AtomicUsize::new(0));
    let reg1 = registry::<1>(&count);

    // First run: everything, copy sharded over its input (1000 rows / 300 = 4 shards).
    let p = resolve(&s, &text(&ds, 1000, "", "a"), &reg1);
    let (sum1, _) = run_in_process(&p, &RunOptions::default());
    assert_eq!(sum1.ran, ["gen", "copy", "sum", "other"]);
    assert_eq!(count.load(Ordering::SeqCst), 4);

    // Unchanged: nothing reruns, and the event log says so.
    let (sum2, ev) = run_in_process(&p, &RunOptions::default());
    assert!(sum2.ran.is_empty(), "{:?}", sum2.ran);
    assert_eq!(skipped(&ev), ["gen", "copy", "sum", "other"]);
    let log = log_events(&sum2.log);
    assert!(log.iter().all(|e| e["event"] != "stage_start"), "{log:?}");
    assert_eq!(log.iter().filter(|e| e["event"] == "stage_skip").count(), 4);
    assert_eq!(log.last().unwrap()["event"], "run_end");
    assert_eq!(log.last().unwrap()["ran"], 0);
    assert_eq!(sum2.snapshot, sum1.snapshot, "no new snapshot");

    // One stage's params: that stage only (it has no dependants).
    let p = resolve(&s, &text(&ds, 1000, "max_energy = 1.0", "a"), &reg1);
    match state_of(&p, &ds, "sum") {
        StageState::Stale(why) => assert_eq!(why, ["params: max_energy null -> 1.0"]),
        other => panic!("{other:?}"),
    }
    assert_eq!(state_of(&p, &ds, "gen"), StageState::Fresh);
    let (_, ev) = run_in_process(&p, &RunOptions::default());
    assert_eq!(started(&ev), ["sum"]);

    // Upstream params: the stage and its dependants, not the independent stage.
    let p = resolve(&s, &text(&ds, 1200, "max_energy = 1.0", "a"), &reg1);
    match state_of(&p, &ds, "copy") {
        StageState::Stale(why) => assert_eq!(why, ["inputs: gen is stale"]),
        other => panic!("{other:?}"),
    }
    let before = count.load(Ordering::SeqCst);
    let (_, ev) = run_in_process(&p, &RunOptions::default());
    assert_eq!(started(&ev), ["gen", "copy", "sum"]);
    assert_eq!(skipped(&ev), ["other"]);
    assert_eq!(count.load(Ordering::SeqCst) - before, 4, "1200 rows / 300");

    // A CODE_VERSION bump: that stage and its dependants.
    let reg2 = registry::<2>(&count);
    let p = resolve(&s, &text(&ds, 1200, "max_energy = 1.0", "a"), &reg2);
    match state_of(&p, &ds, "copy") {
        StageState::Stale(why) => assert_eq!(why, ["code: v1 -> v2"]),
        other => panic!("{other:?}"),
    }
    let (_, ev) = run_in_process(&p, &RunOptions::default());
    assert_eq!(started(&ev), ["copy", "sum"]);
    assert_eq!(skipped(&ev), ["gen", "other"]);

    // And the rows still add up.
    let d = Dataset::open(&ds).unwrap();
    let snap = d.latest().unwrap();
    assert_eq!(snap.tables["copied"].rows, 1200);
    assert_eq!(snap.tables["copied"].files.len(), 4);
    assert_eq!(snap.tables["other_grasps"].rows, 50);
}

#[test]
fn until_only_and_force_select_stages() {
    let s = Scratch::new("select");
    let ds = s.join("ds");
    let count = Arc::new(AtomicUsize::new(0));
    let reg = registry::<1>(&count);
    let p = resolve(&s, &text(&ds, 600, "", "a"), &reg);

    let (sum, _) = run_in_process(
        &p,
        &RunOptions {
            until: Some("copy".into()),
            ..Default::default()
        },
    );
    assert_eq!(sum.ran, ["gen", "copy"]);
    assert_eq!(state_of(&p, &ds, "sum"), StageState::Missing);

    // --only runs a stage on the committed versions of its inputs.
    let (sum, _) = run_in_process(
        &p,
        &RunOptions {
            only: vec!["sum".into()],
            ..Default::default()
        },
    );
    assert_eq!(sum.ran, ["sum"]);
    // ... and is refused, with the reason, when an input was never committed.
    let renamed = text(&ds, 600, "", "a")
        .replace("id = \"copy\"", "id = \"copy_b\"")
        .replace("{ rows = \"copy\" }", "{ rows = \"copy_b\" }")
        .replace(
            "shards = { over = \"src\", size = 300 }",
            "shards = { over = \"src\", size = 300 }\noutputs = { copied = \"copied_b\" }",
        );
    let p_b = resolve(&s, &renamed, &reg);
    let e = pipeline::run(
        &p_b,
        &RunOptions {
            only: vec!["sum".into()],
            ..Default::default()
        },
        &multigrasp::pipeline::Collect::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("stage sum: input rows (table copied_b of stage copy_b) is not committed"),
        "{e}"
    );

    // --force reruns a fresh stage; same key, so its dependants stay fresh.
    let (_, ev) = run_in_process(&p, &RunOptions::default());
    let before = count.load(Ordering::SeqCst);
    let (_, ev2) = run_in_process(
        &p,
        &RunOptions {
            force: vec!["copy".into()],
            ..Default::default()
        },
    );
    assert_eq!(started(&ev), ["other"]);
    assert_eq!(started(&ev2), ["copy"]);
    assert!(count.load(Ordering::SeqCst) > before);
    let reasons: Vec<&Vec<String>> = ev2
        .iter()
        .filter_map(|e| match e {
            Event::StageStart { reasons, .. } => Some(reasons),
            _ => None,
        })
        .collect();
    assert_eq!(reasons, [&vec!["forced".to_string()]]);

    // An unknown stage id in a flag is an error naming the flag.
    let e = pipeline::run(
        &p,
        &RunOptions {
            force: vec!["nope".into()],
            ..Default::default()
        },
        &multigrasp::pipeline::Collect::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("--force") && e.contains("no stage \"nope\""),
        "{e}"
    );
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let s = Scratch::new("threads");
    let mut keys = Vec::new();
    let mut digests = Vec::new();
    for jobs in [1, 2] {
        let ds = s.join(&format!("ds{jobs}"));
        let reg = multigrasp::stages::builtin();
        let file = write_pipeline(
            &s.path,
            &format!("p{jobs}"),
            &gen_and_summary("t", &ds, 3000, 5),
        );
        let p = load(&file, &reg);
        run_in_process(
            &p,
            &RunOptions {
                jobs: Some(jobs),
                ..Default::default()
            },
        );
        let snap = Dataset::open(&ds).unwrap().latest().unwrap();
        keys.push(snap.tables["grasps"].version.clone());
        digests.push(
            snap.tables
                .values()
                .flat_map(|t| t.files.iter().map(|f| (f.path.clone(), f.blake3.clone())))
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(keys[0], keys[1]);
    assert_eq!(
        digests[0], digests[1],
        "byte-identical files with 1 and 2 threads"
    );
}
