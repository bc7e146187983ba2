//! The report's data, computed once from a snapshot and shown by both the text report
//! (`mod.rs`) and the HTML one (`html`): the paper's Table I columns per source and split,
//! from every metrics table (Q1, PN, diversity, time per grasp, success once rollouts
//! exist); the rollouts by controller; the paired comparisons of a learned controller with
//! the scripted one on shared starts.

use std::collections::BTreeMap;
use std::path::PathBuf;

use arrow_array::RecordBatch;
use arrow_array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Int32Array, StringArray, UInt64Array,
};

use crate::metrics::joint_diversity_deg;
use crate::store::{Dataset, Snapshot, StoreError, TableEntry, read_parquet_files};

#[derive(Default)]
struct Group {
    grasps: usize,
    used: usize,
    /// Rows without a filter verdict (`accepted` null): used, and marked in the report.
    unjudged: usize,
    /// Rows the filter accepted.
    accepted: usize,
    q1: f64,
    /// Rows with a Q1 value (null where the wrench hull failed).
    q1_known: usize,
    pen: f64,
    q: Vec<f32>,
    attempts: usize,
    successes: usize,
}

/// Column `name` of a batch as array type `T`, when it has one of that type (the report
/// skips tables without the columns it reads).
fn column_of<T: Clone + 'static>(b: &RecordBatch, name: &str) -> Option<T> {
    b.column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>().cloned())
}

/// Every batch of a committed table, after a quick check of its files.
fn read_table(ds: &Dataset, t: &TableEntry) -> anyhow::Result<Vec<RecordBatch>> {
    ds.check_files_quick([t])?;
    let files: Vec<(PathBuf, u64)> = t
        .files
        .iter()
        .map(|f| (ds.root().join(&f.path), f.rows))
        .collect();
    Ok(read_parquet_files(&files, None)?)
}

/// The columns of Table I as the report prints them.
pub(crate) const TABLE_ONE_COLUMNS: [&str; 10] = [
    "source",
    "split",
    "grasps",
    "used",
    "Q1",
    "PN mm",
    "Div deg",
    "CPU s/prop",
    "CPU s/acc",
    "success",
];

/// The note under Table I when some grasps were never judged by a filter.
pub(crate) const UNJUDGED_NOTE: &str =
    "(* grasps no filter judged (accepted is null): every one of them is used)";

/// What the columns of Table I mean.
pub(crate) const TABLE_ONE_NOTE: &str = "(Q1 and PN: means over the grasps used, Q1 over those whose wrench hull did not fail; Div: mean per-joint standard deviation; CPU s/prop and s/acc: process CPU time of the stage that made the grasps, per proposal and per accepted grasp, - where not recorded; success: successful rollout attempts of the grasps used, - without rollouts)";

/// What the controllers table means.
pub(crate) const CONTROLLER_NOTE: &str = "(one row per grasps table, split, controller and rollouts table: grasps rolled out, attempts, share of attempts that lifted every object above success_m; Table I's success column counts the scripted controller only)";

/// Table I of a snapshot: one row of [`TABLE_ONE_COLUMNS`] cells per (metrics table,
/// source, split).
pub(crate) struct TableOne {
    /// The rows, formatted as printed.
    pub rows: Vec<[String; 10]>,
    /// Some grasps had no filter verdict (their source is marked `*`).
    pub unjudged: bool,
    /// The metrics tables the rows come from, in row order (one per row).
    pub tables: Vec<String>,
}

/// Computes Table I over every metrics table of `snap`, its success column from the
/// scripted rollouts of [`Rollouts::scripted`]; over the grasps of at least `min_objects`
/// objects (1: all).
pub(crate) fn table_one(
    ds: &Dataset,
    snap: &Snapshot,
    all: bool,
    min_objects: i32,
    rollouts: &BTreeMap<String, Outcomes>,
) -> anyhow::Result<TableOne> {
    let metric_tables: Vec<(&String, &TableEntry)> = snap
        .tables
        .iter()
        .filter(|(_, t)| t.schema == "metrics")
        .collect();
    if metric_tables.is_empty() {
        return Err(StoreError::UnknownTable {
            dataset: ds.root().to_path_buf(),
            table: "metrics".into(),
            known: snap.table_names().join(", "),
        }
        .into());
    }
    ds.check_files_quick(metric_tables.iter().map(|(_, t)| *t))?;
    let no_rollouts = BTreeMap::new();
    let mut table = TableOne {
        rows: Vec::new(),
        unjudged: false,
        tables: Vec::new(),
    };
    for (dir, entry) in metric_tables {
        let Some(stage) = snap.stages.get(&entry.stage) else {
            continue;
        };
        // The grasps behind the metrics: their joint values, the time that made them, and
        // the rollouts of the same grasps only (those whose input descends from the same
        // producing table: a sweep of two synthesize stages keeps its rows apart).
        let grasps = stage.inputs.get("grasps").and_then(|i| {
            let origin = grasps_origin(snap, &i.table);
            snap.tables.get(&i.table).map(|g| (g, origin))
        });
        let (q_by_id, cpu_s, rollouts) = match &grasps {
            Some((g, origin)) => (
                grasp_joints(ds, g)?,
                producing_cpu_s(snap, origin),
                rollouts.get(origin).unwrap_or(&no_rollouts),
            ),
            None => (BTreeMap::new(), None, &no_rollouts),
        };
        let groups = metric_groups(ds, entry, all, min_objects, rollouts, &q_by_id)?;
        let n_dof = q_by_id.values().next().map_or(0, Vec::len);
        // CPU seconds of the producing stage per proposal (every row it made) and per
        // grasp the filter accepted (over the whole table: a stage's time is not split).
        let proposals: usize = groups.values().map(|g| g.grasps).sum();
        let accepted: usize = groups.values().map(|g| g.accepted).sum();
        let per = |n: usize| cpu_s.filter(|_| n > 0).map(|c| c / n as f64);
        let times = (per(proposals), per(accepted));
        for ((source, split), g) in &groups {
            table.unjudged |= g.unjudged > 0;
            table.rows.push(row_cells(source, split, g, n_dof, times));
            table.tables.push(dir.clone());
        }
    }
    Ok(table)
}

/// The table a grasps table's rows were made in: itself, or what a filter read.
pub(crate) fn grasps_origin(snap: &Snapshot, table: &str) -> String {
    let mut dir = table.to_string();
    for _ in 0..snap.tables.len() {
        let up = snap
            .tables
            .get(&dir)
            .and_then(|t| snap.stages.get(&t.stage))
            .filter(|rec| rec.kind == "filter")
            .and_then(|rec| rec.inputs.get("grasps"));
        match up {
            Some(i) => dir = i.table.clone(),
            None => break,
        }
    }
    dir
}

/// The metrics table a dataset's pictures lead with: the one of synthesized grasps when there
/// is one (a table of generated grasps may sort first by name but is not the dataset's
/// point), else the first metrics table by name.
pub(crate) fn synthesis_metrics_table(snap: &Snapshot) -> Option<String> {
    let mut names: Vec<&str> = snap
        .tables
        .values()
        .filter(|t| t.schema == "metrics")
        .map(|t| t.table.as_str())
        .collect();
    names.sort();
    names.dedup();
    let synthesized = |table: &str| {
        let grasps = snap
            .tables
            .get(table)
            .and_then(|t| snap.stages.get(&t.stage))
            .and_then(|rec| rec.inputs.get("grasps"))?;
        let origin = grasps_origin(snap, &grasps.table);
        let kind = &snap.stages.get(&snap.tables.get(&origin)?.stage)?.kind;
        Some(kind == "synthesize")
    };
    names
        .iter()
        .find(|t| synthesized(t) == Some(true))
        .or(names.first())
        .map(|t| t.to_string())
}

/// Rollout attempts and successes by grasp id.
pub(crate) type Outcomes = BTreeMap<u64, (usize, usize)>;

/// What the report shows of a snapshot's rollouts, from one read of each rollouts table.
pub(crate) struct Rollouts {
    /// The scripted baseline's outcomes, grouped by the origin of the grasps rolled out
    /// (see [`grasps_origin`]): Table I's success column.
    pub scripted: BTreeMap<String, Outcomes>,
    /// The controllers table: one row of [`CONTROLLER_COLUMNS`] per (grasps origin, split,
    /// controller, rollouts table), so that a learned controller and the scripted baseline on
    /// the same grasps stand side by side.
    pub controllers: Vec<[String; 7]>,
    /// The paired comparisons: one row of [`PAIRED_COLUMNS`] per learned controller's
    /// rollouts table and scripted one that share perturbed starts.
    pub paired: Vec<[String; 10]>,
    /// Attempts and successes of dual-object grasps (the paper's tables are over pairs) per
    /// (grasps origin, split, controller, rollouts table).
    pub counts: Vec<(Key, usize, usize)>,
}

/// A rollouts table's rows of one controller, grasps origin and split: (origin, split,
/// controller, table).
pub(crate) type Key = (String, String, String, String);

/// Each attempt's perturbation seed (where the table has it) and success, by (grasp id,
/// attempt).
type Starts = BTreeMap<(u64, i32), (Option<u64>, bool)>;

/// Reads every rollouts table of `snap` once into [`Rollouts`].
pub(crate) fn read_rollouts(ds: &Dataset, snap: &Snapshot) -> anyhow::Result<Rollouts> {
    let mut scripted: BTreeMap<String, Outcomes> = BTreeMap::new();
    let mut attempts: BTreeMap<Key, Starts> = BTreeMap::new();
    let mut pairs: BTreeMap<Key, (usize, usize)> = BTreeMap::new();
    for (dir, t) in snap.tables.iter().filter(|(_, t)| t.schema == "rollouts") {
        let Some(input) = snap
            .stages
            .get(&t.stage)
            .and_then(|rec| rec.inputs.get("grasps"))
        else {
            continue;
        };
        let origin = grasps_origin(snap, &input.table);
        let outcomes = scripted.entry(origin.clone()).or_default();
        for b in read_table(ds, t)? {
            let (Some(ids), Some(ok)) = (
                column_of::<UInt64Array>(&b, "grasp_id"),
                column_of::<BooleanArray>(&b, "success"),
            ) else {
                continue;
            };
            let ctrl = column_of::<StringArray>(&b, "controller");
            let split = column_of::<StringArray>(&b, "split");
            let attempt = column_of::<Int32Array>(&b, "attempt");
            let seed = column_of::<UInt64Array>(&b, "seed");
            let objects = column_of::<Int32Array>(&b, "n_objects");
            for i in 0..b.num_rows() {
                if ctrl.as_ref().is_none_or(|c| c.value(i) == "scripted") {
                    let e = outcomes.entry(ids.value(i)).or_default();
                    e.0 += 1;
                    e.1 += usize::from(ok.value(i));
                }
                if let (Some(ctrl), Some(split), Some(attempt)) = (&ctrl, &split, &attempt) {
                    let key = (
                        origin.clone(),
                        split.value(i).to_string(),
                        ctrl.value(i).to_string(),
                        dir.clone(),
                    );
                    if objects.as_ref().is_none_or(|n| n.value(i) == 2) {
                        let e = pairs.entry(key.clone()).or_default();
                        e.0 += 1;
                        e.1 += usize::from(ok.value(i));
                    }
                    attempts.entry(key).or_default().insert(
                        (ids.value(i), attempt.value(i)),
                        (seed.as_ref().map(|s| s.value(i)), ok.value(i)),
                    );
                }
            }
        }
    }
    let controllers = attempts
        .iter()
        .map(|((origin, split, ctrl, table), starts)| {
            let grasps: std::collections::BTreeSet<u64> = starts.keys().map(|k| k.0).collect();
            let lifted = starts.values().filter(|v| v.1).count();
            [
                origin.clone(),
                split.clone(),
                ctrl.clone(),
                table.clone(),
                grasps.len().to_string(),
                starts.len().to_string(),
                percent(lifted, starts.len()),
            ]
        })
        .collect();
    let counts = pairs.into_iter().map(|(key, (n, k))| (key, n, k)).collect();
    Ok(Rollouts {
        scripted,
        controllers,
        paired: paired_rows(&attempts),
        counts,
    })
}

/// `k` of `n` as a percentage with one decimal.
fn percent(k: usize, n: usize) -> String {
    format!("{:.1}%", 100.0 * k as f64 / n.max(1) as f64)
}

/// The paired comparisons: each learned controller's rollouts table against each scripted
/// one of the same grasps and split, over the attempts that started from the same
/// perturbed reach (same grasp, attempt and seed).
fn paired_rows(attempts: &BTreeMap<Key, Starts>) -> Vec<[String; 10]> {
    let mut rows = Vec::new();
    for ((origin, split, ctrl, table), learned) in attempts {
        if ctrl == "scripted" {
            continue;
        }
        for ((o, s, c, base), scripted) in attempts {
            if c != "scripted" || o != origin || s != split {
                continue;
            }
            let (mut n, mut wins, mut base_wins, mut gained, mut lost) = (0, 0, 0, 0, 0);
            for (key, &(seed, ok)) in learned {
                let Some(&(base_seed, base_ok)) = scripted.get(key) else {
                    continue;
                };
                if seed.is_none() || seed != base_seed {
                    continue;
                }
                n += 1;
                wins += usize::from(ok);
                base_wins += usize::from(base_ok);
                gained += usize::from(ok && !base_ok);
                lost += usize::from(!ok && base_ok);
            }
            if n == 0 {
                continue;
            }
            rows.push([
                origin.clone(),
                split.clone(),
                table.clone(),
                base.clone(),
                n.to_string(),
                percent(wins, n),
                percent(base_wins, n),
                gained.to_string(),
                lost.to_string(),
                format!("{:.3}", mcnemar_p(gained, lost)),
            ]);
        }
    }
    rows
}

/// The exact two-sided McNemar test: the probability, with `gained + lost` discordant
/// pairs each equally likely to fall either way, of a split at least as uneven as the one
/// seen.
pub(crate) fn mcnemar_p(gained: usize, lost: usize) -> f64 {
    let n = gained + lost;
    if n == 0 {
        return 1.0;
    }
    // Binomial(n, 1/2) terms in logs: ln C(n, i) - n ln 2, summed up to min(gained, lost).
    let mut ln_c = 0.0f64;
    let mut tail = 0.0f64;
    for i in 0..=gained.min(lost) {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (ln_c - n as f64 * std::f64::consts::LN_2).exp();
    }
    (2.0 * tail).min(1.0)
}

/// The columns of the paired comparisons.
pub(crate) const PAIRED_COLUMNS: [&str; 10] = [
    "grasps of",
    "split",
    "rollouts",
    "scripted",
    "attempts",
    "learned",
    "baseline",
    "gained",
    "lost",
    "p",
];

/// What the paired comparisons mean.
pub(crate) const PAIRED_NOTE: &str = "(each learned controller's rollouts against each scripted rollouts table of the same grasps and split, over the attempts that started from the same perturbed reach, which rollout stages with the same `seeds` share: success of each, attempts only the learned controller lifted (gained) and only the scripted one (lost), and the exact two-sided McNemar p of that split)";

/// The columns of the controllers table.
pub(crate) const CONTROLLER_COLUMNS: [&str; 7] = [
    "grasps of",
    "split",
    "controller",
    "rollouts",
    "grasps",
    "attempts",
    "success",
];

/// The joint values of a grasps table by grasp id.
fn grasp_joints(ds: &Dataset, g: &TableEntry) -> anyhow::Result<BTreeMap<u64, Vec<f32>>> {
    let mut q_by_id: BTreeMap<u64, Vec<f32>> = BTreeMap::new();
    for b in read_table(ds, g)? {
        let ids = column_of::<UInt64Array>(&b, "grasp_id");
        let q = column_of::<FixedSizeListArray>(&b, "q");
        if let (Some(ids), Some(q)) = (ids, q) {
            let n = q.value_length() as usize;
            let vals = q.values().as_any().downcast_ref::<Float32Array>().cloned();
            if let Some(vals) = vals {
                for i in 0..b.num_rows() {
                    q_by_id.insert(ids.value(i), vals.values()[i * n..(i + 1) * n].to_vec());
                }
            }
        }
    }
    Ok(q_by_id)
}

/// Process CPU seconds of the stage that made a grasps table's rows, read from its
/// `origin` (see [`grasps_origin`]); `None` where the stage did not record it.
fn producing_cpu_s(snap: &Snapshot, origin: &str) -> Option<f64> {
    let rec = snap
        .tables
        .get(origin)
        .and_then(|t| snap.stages.get(&t.stage))?;
    rec.cpu_ms.map(|ms| ms as f64 / 1000.0)
}

/// The rows of a metrics table grouped by (source, split), with the rollouts and joint
/// values of the grasps used (accepted ones unless `all`).
fn metric_groups(
    ds: &Dataset,
    entry: &TableEntry,
    all: bool,
    min_objects: i32,
    rollouts: &Outcomes,
    q_by_id: &BTreeMap<u64, Vec<f32>>,
) -> anyhow::Result<BTreeMap<(String, String), Group>> {
    let mut groups: BTreeMap<(String, String), Group> = BTreeMap::new();
    for b in read_table(ds, entry)? {
        let n_objects = column_of::<Int32Array>(&b, "n_objects");
        let s = |name: &str| column_of::<StringArray>(&b, name);
        let (Some(source), Some(split)) = (s("source"), s("split")) else {
            continue;
        };
        let ids = column_of::<UInt64Array>(&b, "grasp_id");
        let acc = column_of::<BooleanArray>(&b, "accepted");
        let f = |name: &str| column_of::<Float32Array>(&b, name);
        let (Some(ids), Some(acc), Some(q1), Some(pen)) = (ids, acc, f("q1"), f("pen_mm")) else {
            continue;
        };
        for i in 0..b.num_rows() {
            if n_objects.as_ref().is_some_and(|n| n.value(i) < min_objects) {
                continue;
            }
            let g = groups
                .entry((source.value(i).to_string(), split.value(i).to_string()))
                .or_default();
            g.grasps += 1;
            if acc.is_null(i) {
                g.unjudged += 1;
            } else if acc.value(i) {
                g.accepted += 1;
            } else if !all {
                continue;
            }
            g.used += 1;
            if let Some((n, k)) = rollouts.get(&ids.value(i)) {
                g.attempts += n;
                g.successes += k;
            }
            if q1.is_valid(i) {
                g.q1 += f64::from(q1.value(i));
                g.q1_known += 1;
            }
            g.pen += f64::from(pen.value(i));
            if let Some(q) = q_by_id.get(&ids.value(i)) {
                g.q.extend_from_slice(q);
            }
        }
    }
    Ok(groups)
}

/// The cells of one line of the table: a group's counts and means.
fn row_cells(
    source: &str,
    split: &str,
    g: &Group,
    n_dof: usize,
    (per_proposal, per_accepted): (Option<f64>, Option<f64>),
) -> [String; 10] {
    let mean = |v: f64, digits: usize| {
        if g.used > 0 {
            format!("{:.*}", digits, v / g.used as f64)
        } else {
            "-".into()
        }
    };
    let source = if g.unjudged > 0 {
        format!("{source}*")
    } else {
        source.to_string()
    };
    [
        source,
        split.to_string(),
        g.grasps.to_string(),
        g.used.to_string(),
        if g.q1_known > 0 {
            format!("{:.4}", g.q1 / g.q1_known as f64)
        } else {
            "-".into()
        },
        mean(g.pen, 2),
        if g.used > 1 {
            format!("{:.2}", joint_diversity_deg(&g.q, n_dof))
        } else {
            "-".into()
        },
        per_proposal.map_or("-".into(), |t| format!("{t:.3}")),
        per_accepted.map_or("-".into(), |t| format!("{t:.3}")),
        if g.attempts > 0 {
            format!("{:.1}%", 100.0 * g.successes as f64 / g.attempts as f64)
        } else {
            "-".into()
        },
    ]
}

#[cfg(test)]
mod tests {
    use super::mcnemar_p;

    #[test]
    fn the_exact_mcnemar_test_matches_the_binomial_tail() {
        // Values of 2 * sum_{i <= min} C(n, i) / 2^n, computed with exact integers.
        for (gained, lost, p) in [
            (50, 42, 0.465_707_445_773_062_5),
            (34, 55, 0.033_416_721_602_097_6),
            (3, 0, 0.25),
            (1200, 1100, 0.038_966_852_683_820_58),
        ] {
            let got = mcnemar_p(gained, lost);
            assert!(
                (got - p).abs() < 1e-9 * p.max(1e-3),
                "{gained}/{lost}: {got} vs {p}"
            );
            assert_eq!(got, mcnemar_p(lost, gained), "symmetric");
        }
        assert_eq!(mcnemar_p(0, 0), 1.0);
        assert_eq!(mcnemar_p(5, 5), 1.0, "an even split is capped at 1");
    }
}
