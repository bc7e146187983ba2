//! Synthesis towards a target of accepted grasps per combination (`accepted_per_combo`):
//! each placement stops at its quota, the rows do not depend on threads, shards or early
//! stopping's refills, and a rerun with a larger target optimises only the missing
//! proposals, keeping the rows it had.

use std::path::Path;

use multigrasp::pipeline::{Event, RunOptions};
use multigrasp::store::{Dataset, query_dataset};

use crate::common::*;

/// Two combinations of two placements each; short optimisations judged by lenient
/// thresholds (the mechanism is under test, not the grasps), the same for the filter.
fn pipeline(ds: &Path, target: usize, shards: &str, extra: &str) -> String {
    let accept = "fc_max = 4.0, contact_mm = 40.0, pen_mm = 40.0, table_mm = 40.0";
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\", \"duck\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"], [\"duck\", \"cube\"]], per_combo = 2 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 48, accepted_per_combo = {target}, steps = 90, mala_steps = 80, accept = {{ {accept} }}{extra} }}\n\
         shards = {shards}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\nparams = {{ {accept} }}\n",
        header("target", ds, 7)
    )
}

fn run(dir: &Path, name: &str, text: &str, jobs: usize) -> Vec<Event> {
    let file = write_pipeline(dir, name, text);
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions {
            jobs: Some(jobs),
            ..Default::default()
        },
    )
    .1
}

/// Every row of `grasps`, in grasp id order.
fn rows(ds: &Path) -> polars::prelude::DataFrame {
    let d = Dataset::open(ds).unwrap();
    query_dataset(&d, "SELECT * FROM grasps ORDER BY grasp_id")
        .unwrap()
        .frame
}

/// (optimised, reused) proposals that the synth stage's shards reported, summed.
fn work(events: &[Event]) -> (usize, usize) {
    let mut last: std::collections::BTreeMap<u32, (usize, usize)> = Default::default();
    for e in events {
        if let Event::ShardProgress {
            stage,
            shard,
            message,
            ..
        } = e
            && stage == "synth"
            && let Some(rest) = message.strip_prefix("accepted; ")
        {
            let nums: Vec<usize> = rest
                .split(|c: char| !c.is_ascii_digit())
                .filter_map(|w| w.parse().ok())
                .collect();
            last.insert(*shard, (nums[0], nums[1]));
        }
    }
    last.values().fold((0, 0), |(a, b), (c, d)| (a + c, b + d))
}

#[test]
fn each_placement_stops_at_its_share_of_the_target() {
    let s = Scratch::new("target-stop");
    let ds = s.join("ds");
    run(
        &s.path,
        "p",
        &pipeline(&ds, 5, "{ over = \"placements\", size = 1 }", ""),
        2,
    );
    let d = Dataset::open(&ds).unwrap();
    // Two placements per combination: a quota of 3 each (5 / 2, rounded up).
    let q = query_dataset(
        &d,
        "SELECT placement_id, count(*) AS n, sum(CASE WHEN accepted THEN 1 ELSE 0 END) AS acc, \
         max(proposal) AS last FROM filtered GROUP BY placement_id ORDER BY placement_id",
    )
    .unwrap()
    .frame;
    assert_eq!(q.height(), 4);
    for i in 0..4 {
        let get = |c: &str| {
            q.column(c)
                .unwrap()
                .get(i)
                .unwrap()
                .extract::<i64>()
                .unwrap()
        };
        let (n, acc, last) = (get("n"), get("acc"), get("last"));
        // Proposals 0..n, no gaps; stopped at the third accepted one, or at 48 without it.
        assert_eq!(last, n - 1);
        if n < 48 {
            assert_eq!(acc, 3, "placement {i}: {n} proposals");
            let id = q
                .column("placement_id")
                .unwrap()
                .get(i)
                .unwrap()
                .to_string();
            let row = query_dataset(
                &d,
                &format!(
                    "SELECT accepted FROM filtered WHERE CAST(placement_id AS VARCHAR) = '{id}' \
                     AND proposal = {last}"
                ),
            )
            .unwrap()
            .frame;
            assert_eq!(
                row.column("accepted").unwrap().get(0).unwrap(),
                polars::prelude::AnyValue::Boolean(true),
                "the last proposal kept is the quota's last accepted one"
            );
        } else {
            assert!(acc <= 3);
        }
    }
    let total = query_count(&d, "SELECT count(*) AS n FROM filtered WHERE accepted");
    assert!((10..=12).contains(&total), "{total} accepted");
}

#[test]
fn target_rows_are_the_same_for_any_threads_shards_or_early_stopping_refills() {
    let s = Scratch::new("target-det");
    let stop = ", schedule = { stop_above = [[30, 40.0], [60, 12.0]] }";
    let mut frames = Vec::new();
    for (name, jobs, shards) in [
        (
            "one-thread-four-shards",
            1,
            "{ over = \"placements\", size = 1 }",
        ),
        (
            "two-threads-four-shards",
            2,
            "{ over = \"placements\", size = 1 }",
        ),
        ("two-threads-one-shard", 2, "{ count = 1 }"),
    ] {
        let ds = s.join(name);
        run(&s.path, name, &pipeline(&ds, 5, shards, stop), jobs);
        frames.push((name, rows(&ds)));
    }
    let (first, a) = &frames[0];
    assert!(a.height() > 12, "{}", a.height());
    // Early stopping stopped some proposals (fewer steps than the schedule's 90).
    let d = Dataset::open(&s.join(first)).unwrap();
    assert!(query_count(&d, "SELECT count(*) AS n FROM grasps WHERE steps < 90") > 0);
    for (name, b) in &frames[1..] {
        assert!(a.equals(b), "{first} and {name} differ");
    }
}

#[test]
fn a_larger_target_optimises_only_the_missing_proposals() {
    let s = Scratch::new("target-grow");
    let shards = "{ over = \"placements\", size = 1 }";
    let ds = s.join("ds");
    let first = run(&s.path, "small", &pipeline(&ds, 4, shards, ""), 2);
    let small = rows(&ds);
    let (optimised, reused) = work(&first);
    assert_eq!((optimised >= small.height(), reused), (true, 0));
    // The larger target on the same dataset reuses every row it had.
    let grown = run(&s.path, "large", &pipeline(&ds, 8, shards, ""), 2);
    let large = rows(&ds);
    let (optimised, reused) = work(&grown);
    assert_eq!(reused, small.height(), "every earlier row is reused");
    // ... and gives the rows a fresh run with that target gives, for less work.
    let fresh = s.join("fresh");
    let (fresh_optimised, _) = work(&run(&s.path, "fresh", &pipeline(&fresh, 8, shards, ""), 2));
    assert!(
        large.equals(&rows(&fresh)),
        "extended and fresh runs differ"
    );
    assert!(
        optimised >= large.height() - small.height() && optimised < fresh_optimised,
        "optimised {optimised} for {} new rows (a fresh run: {fresh_optimised})",
        large.height() - small.height()
    );
    // A smaller target again optimises nothing.
    let shrunk = run(&s.path, "again", &pipeline(&ds, 4, shards, ""), 2);
    assert_eq!(work(&shrunk).0, 0);
    assert!(small.equals(&rows(&ds)));
}

/// Raising the per-placement maximum (`proposals`) is the other way to grow a capped run
/// (Grasp'Em's 1,024 kept some pairs under their target): the rerun reuses every row it had
/// and gives the rows of a fresh run with the larger maximum.
#[test]
fn a_larger_proposal_cap_optimises_only_the_missing_proposals() {
    let s = Scratch::new("target-cap");
    let shards = "{ over = \"placements\", size = 1 }";
    let capped = |ds: &Path, cap: usize| {
        pipeline(ds, 40, shards, "").replace("proposals = 48", &format!("proposals = {cap}"))
    };
    let ds = s.join("ds");
    run(&s.path, "capped", &capped(&ds, 6), 2);
    let small = rows(&ds);
    assert_eq!(
        small.height(),
        4 * 6,
        "a quota of 20 spends every proposal of the cap"
    );
    let grown = run(&s.path, "uncapped", &capped(&ds, 12), 2);
    let large = rows(&ds);
    let (optimised, reused) = work(&grown);
    assert_eq!(reused, small.height(), "every earlier row is reused");
    assert_eq!(
        optimised,
        large.height() - small.height(),
        "only the new proposals"
    );
    let fresh = s.join("fresh");
    run(&s.path, "fresh", &capped(&fresh, 12), 2);
    assert!(
        large.equals(&rows(&fresh)),
        "extended and fresh runs differ"
    );
}
