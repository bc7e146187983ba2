//! `multigrasp report --paper`: the paper's Tables I and II with our figure in each cell
//! beside the paper's, every cell from a table of the dataset, "-" where the setting was not
//! run. The settings are recognised by lineage, not by name:
//!
//! - a metrics row is Syn-* when its grasps were made by a `synthesize` stage and Gen-* by a
//!   `generate` stage; Table IIa's variants by that stage's parameters and its model's
//!   (w/o Refinement: `refine = false`; Joint Pos.: a model trained with `output = "joints"`;
//!   w/o Obj Embd.: one trained with `object_embedding = false`); the suffix is the split:
//!   Pl `test_placement`, Com `test_combination`, Geo `test_geometry`;
//! - a rollout attempt counts for a specialist when it was driven by a policy trained on some
//!   but not all of the four pair bins (`bins`: Table IIb's w/o Spe-Com), on some
//!   combinations (`combos`: w/o Spe-Pl) or on both (the paper's own specialists, Ours), for
//!   the generalist when by a policy trained on all bins and combinations or with no selection (whatever bins the rollout itself selected), for "w/o RL" when the scripted controller drove it, and for
//!   "w/o RL, no squeeze" when that controller had `plan.squeeze_rad = 0`; an attempt driven
//!   by the point-cloud student (`controller = "student"`, a `distill_policy` table) counts
//!   for Table I's student column, the paper's second success figure; one driven by a
//!   decision that rehearsed each grasp (`controller = "decision"`, a `train_decision` with
//!   `fit.per_grasp`) for its "rehearsed" column, which the paper does not have;
//! - Table IIc's rows by the driving policy's training: `env.goal = false` is w/o Goal;
//!   with `curriculum`, `mixed = true` is w/o Curr., no `generated` input w/o Adpt., and
//!   the rest Ours* (such policies count for no specialist or generalist cell);
//! - and the wall time of each part: the committed stages by kind.

use std::collections::BTreeMap;

use super::tables::{Rollouts, TableOne, grasps_origin};
use crate::store::{Snapshot, StageRecord};

/// One of the report's paper tables, formatted.
pub(crate) struct PaperTable {
    /// Heading.
    pub title: String,
    /// Column names.
    pub columns: Vec<String>,
    /// Rows of cells, "ours (paper)" where the paper has a figure.
    pub rows: Vec<Vec<String>>,
    /// What the cells mean.
    pub note: String,
}

/// The paper's Table I(a): Q1, PN, Div, time, success specialist / generalist. `None`: not
/// in the paper; "?": illegible in the copy this project works from.
const TABLE_ONE: [(&str, [Option<&str>; 5]); 4] = [
    (
        "Syn-Pl",
        [
            Some("0.30"),
            Some("1.64"),
            Some("8.54"),
            Some(">1200"),
            Some("68.34 / 44.13"),
        ],
    ),
    (
        "Gen-Pl",
        [
            Some("0.29"),
            Some("1.67"),
            Some("9.24"),
            Some("12.29"),
            Some("40.20 / 30.24"),
        ],
    ),
    (
        "Gen-Com",
        [Some("?"), Some("?"), Some("8.45"), Some("?"), Some("?")],
    ),
    (
        "Gen-Geo",
        [
            Some("0.29"),
            Some("1.54"),
            Some("9.14"),
            Some("12.29"),
            Some("- / 15.65"),
        ],
    ),
];

/// Where a metrics row's grasps come from, as the paper's settings name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Made {
    Synthesized,
    Generated,
    GeneratedUnrefined,
    GeneratedJoints,
    GeneratedNoEmbedding,
}

/// The kind of the stage that made `origin` (a grasps table), as a [`Made`].
fn made_by(snap: &Snapshot, origin: &str) -> Option<Made> {
    let rec = stage_of(snap, origin)?;
    match rec.kind.as_str() {
        "synthesize" => Some(Made::Synthesized),
        "generate" => {
            let model = rec
                .inputs
                .get("model")
                .and_then(|i| stage_of(snap, &i.table))
                .map(|m| &m.params);
            let model_param = |name: &str| model.and_then(|p| p.get(name));
            let refine = rec.params.get("refine").and_then(|v| v.as_bool());
            let variants = [
                (
                    Made::GeneratedJoints,
                    model_param("output").and_then(|v| v.as_str()) == Some("joints"),
                ),
                (
                    Made::GeneratedNoEmbedding,
                    model_param("object_embedding").and_then(|v| v.as_bool()) == Some(false),
                ),
                (Made::GeneratedUnrefined, refine == Some(false)),
            ];
            let on: Vec<Made> = variants.iter().filter(|v| v.1).map(|v| v.0).collect();
            match on[..] {
                [] => Some(Made::Generated),
                [one] => Some(one),
                // Two ablations at once are none of the paper's rows.
                _ => None,
            }
        }
        _ => None,
    }
}

fn stage_of<'a>(snap: &'a Snapshot, table: &str) -> Option<&'a StageRecord> {
    snap.tables
        .get(table)
        .and_then(|t| snap.stages.get(&t.stage))
}

/// The paper's suffix for a split.
fn suffix(split: &str) -> Option<&'static str> {
    match split {
        "test_placement" => Some("Pl"),
        "test_combination" => Some("Com"),
        "test_geometry" => Some("Geo"),
        _ => None,
    }
}

/// Who drove a rollouts table's attempts, in the paper's terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Driver {
    /// A policy of some bins and some combinations: the paper's specialists.
    SpecialistBoth,
    /// Of some combinations, every bin (Table IIb's w/o Spe-Pl).
    SpecialistCombo,
    /// Of some bins, every combination (w/o Spe-Com).
    Specialist,
    Generalist,
    /// A policy trained with the curriculum and its generated grasps (Table IIc's Ours*).
    Curriculum,
    /// Trained without goal observations and rewards (`env.goal = false`: w/o Goal).
    NoGoal,
    /// With the curriculum's periods but no generated grasps (w/o Adpt.).
    NoAdaptation,
    /// With every pool at once (`curriculum.mixed`: w/o Curr.).
    NoCurriculum,
    Student,
    /// A one-step decision that rehearsed each grasp (`train_decision` with
    /// `fit.per_grasp`): issue 37's privileged teacher.
    Rehearsed,
    Scripted,
    ScriptedNoSqueeze,
}

fn driver(snap: &Snapshot, rollouts: &str, controller: &str) -> Option<Driver> {
    let rec = stage_of(snap, rollouts)?;
    match controller {
        "scripted" => {
            let squeeze = rec
                .params
                .get("plan")
                .and_then(|p| p.get("squeeze_rad"))
                .and_then(|v| v.as_f64());
            Some(if squeeze == Some(0.0) {
                Driver::ScriptedNoSqueeze
            } else {
                Driver::Scripted
            })
        }
        "student" => Some(Driver::Student),
        // A decision learned across grasps is none of the paper's drivers.
        "decision" => {
            let per_grasp = rec
                .inputs
                .get("policy")
                .and_then(|i| stage_of(snap, &i.table))
                .and_then(|p| p.params.get("fit"))
                .and_then(|f| f.get("per_grasp"))
                .and_then(|v| v.as_bool());
            (per_grasp == Some(true)).then_some(Driver::Rehearsed)
        }
        "policy" => {
            let policy = rec
                .inputs
                .get("policy")
                .and_then(|i| stage_of(snap, &i.table));
            if let Some(d) = policy.and_then(curriculum_driver) {
                return Some(d);
            }
            let by_bin = policy.is_some_and(|p| specialist_bins(p.params.get("bins")));
            let by_combo = policy.is_some_and(|p| {
                p.params
                    .get("combos")
                    .and_then(|v| v.as_array())
                    .is_some_and(|a| !a.is_empty())
            });
            Some(match (by_bin, by_combo) {
                (true, true) => Driver::SpecialistBoth,
                (false, true) => Driver::SpecialistCombo,
                (true, false) => Driver::Specialist,
                (false, false) => Driver::Generalist,
            })
        }
        _ => None,
    }
}

/// Table IIc's driver of a policy's training stage, where its curriculum or goal settings
/// make it one of the rows: w/o Goal before the curriculum's own.
fn curriculum_driver(policy: &StageRecord) -> Option<Driver> {
    let p = &policy.params;
    if p.get("env")
        .and_then(|e| e.get("goal"))
        .and_then(|v| v.as_bool())
        == Some(false)
    {
        return Some(Driver::NoGoal);
    }
    let c = p.get("curriculum")?;
    Some(if c.get("mixed").and_then(|v| v.as_bool()) == Some(true) {
        Driver::NoCurriculum
    } else if policy.inputs.contains_key("generated") {
        Driver::Curriculum
    } else {
        Driver::NoAdaptation
    })
}

/// Whether a policy's training `bins` make it a specialist: some bins, not all four of the
/// pairs' (a policy over bins 0-3 is the generalist of the pairs).
fn specialist_bins(bins: Option<&serde_json::Value>) -> bool {
    let bins: Vec<i64> = bins
        .and_then(|v| v.as_array())
        .map(|a| a.iter().filter_map(|b| b.as_i64()).collect())
        .unwrap_or_default();
    !bins.is_empty() && !(0..crate::scene::bins::BINS as i64).all(|b| bins.contains(&b))
}

/// Rollout attempts and successes by (made, split, driver).
type Outcomes = BTreeMap<(Made, String, Driver), (usize, usize)>;

/// [`ByOrigin`] pooled by what made each origin's grasps.
fn outcomes(snap: &Snapshot, by_origin: &ByOrigin) -> Outcomes {
    let mut out = Outcomes::new();
    for ((origin, split, d), (n, k)) in by_origin {
        let Some(made) = made_by(snap, origin) else {
            continue;
        };
        let e = out.entry((made, split.clone(), *d)).or_default();
        e.0 += n;
        e.1 += k;
    }
    out
}

/// Rollout attempts and successes by (grasps origin, split, driver): the rows of one
/// setting apart, where a dataset has several (generator.toml's trainset sizes).
type ByOrigin = BTreeMap<(String, String, Driver), (usize, usize)>;

fn outcomes_by_origin(snap: &Snapshot, rollouts: &Rollouts) -> ByOrigin {
    let mut out = ByOrigin::new();
    for ((origin, split, ctrl, table), n, k) in &rollouts.counts {
        let Some(d) = driver(snap, table, ctrl) else {
            continue;
        };
        let e = out.entry((origin.clone(), split.clone(), d)).or_default();
        e.0 += n;
        e.1 += k;
    }
    out
}

fn origin_rate(o: &ByOrigin, origin: &str, split: &str, d: Driver) -> String {
    percent(o.get(&(origin.to_string(), split.to_string(), d)))
}

/// Successes in percent of (attempts, successes), "-" where there were none.
fn percent(counts: Option<&(usize, usize)>) -> String {
    match counts {
        Some(&(n, k)) if n > 0 => format!("{:.2}", 100.0 * k as f64 / n as f64),
        _ => "-".into(),
    }
}

/// "ours (paper)", or ours alone where the paper has no figure.
fn cell(ours: &str, paper: Option<&str>) -> String {
    match paper {
        Some(p) => format!("{ours} ({p})"),
        None => ours.to_string(),
    }
}

fn rate(o: &Outcomes, made: Made, split: &str, d: Driver) -> String {
    percent(o.get(&(made, split.to_string(), d)))
}

/// The specialists' figure of Table I and IIc: the paper's own (per bin and combination)
/// where they drove, else the specialists per bin.
fn specialists(rate: impl Fn(Driver) -> String) -> String {
    match rate(Driver::SpecialistBoth) {
        r if r != "-" => r,
        _ => rate(Driver::Specialist),
    }
}

/// Table I's rows of one setting: (metrics table, cells of Table I) per source.
fn setting_rows<'a>(
    snap: &Snapshot,
    one: &'a TableOne,
    made: Made,
    split: &str,
) -> Vec<(&'a str, &'a [String; 10])> {
    one.rows
        .iter()
        .zip(&one.tables)
        .filter(|(row, metrics)| {
            row[1] == split
                && !judged_by_filter(snap, metrics)
                && stage_of(snap, metrics)
                    .and_then(|rec| rec.inputs.get("grasps"))
                    .and_then(|g| made_by(snap, &grasps_origin(snap, &g.table)))
                    == Some(made)
        })
        .map(|(row, metrics)| (metrics.as_str(), row))
        .collect()
}

/// Whether a filter stage read `metrics` as its `metrics` input (to judge Q1): those are
/// the measures of the grasps before that filter, and the setting's row is the one of the
/// metrics of the filter's own output.
fn judged_by_filter(snap: &Snapshot, metrics: &str) -> bool {
    snap.stages.values().any(|rec| {
        rec.kind == "filter"
            && rec
                .inputs
                .get("metrics")
                .is_some_and(|i| i.table == metrics)
    })
}

/// Time per grasp from a Table I row: per accepted grasp where a filter judged them, else
/// per grasp made.
fn time_of(row: &[String; 10]) -> &str {
    if row[8] != "-" { &row[8] } else { &row[7] }
}

/// The paper's Tables I(a) and II(a-c), ours beside the paper's.
pub(crate) fn paper_tables(
    snap: &Snapshot,
    one: &TableOne,
    rollouts: &Rollouts,
) -> Vec<PaperTable> {
    let by_origin = outcomes_by_origin(snap, rollouts);
    let o = outcomes(snap, &by_origin);
    let split_of = |setting: &str| match setting.rsplit('-').next() {
        Some("Pl") => "test_placement",
        Some("Com") => "test_combination",
        _ => "test_geometry",
    };
    debug_assert!(TABLE_ONE.iter().all(|(s, _)| suffix(split_of(s)).is_some()));

    // Table I(a).
    let mut rows = Vec::new();
    for (setting, paper) in TABLE_ONE {
        let made = if setting.starts_with("Syn") {
            Made::Synthesized
        } else {
            Made::Generated
        };
        let split = split_of(setting);
        // The paper's second figure is its student's.
        let paper_student = paper[4].map(|p| p.rsplit(" / ").next().unwrap_or(p));
        // Table I's success cells (spec / gen, student, scripted, rehearsed) from one way of
        // counting a driver's attempts.
        let success_cells = |rate: &dyn Fn(Driver) -> String| {
            [
                cell(
                    &format!("{} / {}", specialists(rate), rate(Driver::Generalist)),
                    paper[4],
                ),
                cell(&rate(Driver::Student), paper_student),
                rate(Driver::Scripted),
                rate(Driver::Rehearsed),
            ]
        };
        let pooled = success_cells(&|d| rate(&o, made, split, d));
        let found = setting_rows(snap, one, made, split);
        if found.is_empty() {
            let mut r = vec![setting.to_string()];
            r.extend(paper[..4].iter().map(|p| cell("-", *p)));
            r.extend(pooled.iter().cloned());
            r.push("-".into());
            rows.push(r);
        }
        for (metrics, row) in found {
            // The success of this row's own grasps (a setting's rows pooled would give
            // every trainset size of generator.toml one figure).
            let origin = stage_of(snap, metrics)
                .and_then(|rec| rec.inputs.get("grasps"))
                .map(|g| grasps_origin(snap, &g.table));
            let success = match &origin {
                Some(origin) => success_cells(&|d| origin_rate(&by_origin, origin, split, d)),
                None => pooled.clone(),
            };
            let mut r = vec![setting.to_string()];
            r.push(cell(&row[4], paper[0]));
            r.push(cell(&row[5], paper[1]));
            r.push(cell(&row[6], paper[2]));
            r.push(cell(time_of(row), paper[3]));
            r.extend(success);
            r.push(format!("{metrics}: {}", row[0].trim_end_matches('*')));
            rows.push(r);
        }
    }
    let mut tables = vec![PaperTable {
        title: "Table I(a): our method".into(),
        columns: [
            "setting",
            "Q1",
            "PN mm",
            "Div deg",
            "time s",
            "success % spec / gen (paper: spec / student)",
            "student %",
            "scripted %",
            "rehearsed %",
            "from",
        ]
        .map(String::from)
        .to_vec(),
        rows,
        note: "(each cell: ours (the paper's); - where not run, ? where the paper's figure is illegible in the copy here. Over dual-object grasps. Q1, PN, Div: Table I's, over the setting's split's grasps that a filter accepted, or all where none judged them; our Div is the mean per-joint standard deviation, the paper's the mean variance. Time: ours CPU seconds per grasp (per accepted one for synthesis) on this machine's cores, the paper's GPU seconds per batch of 256 (synthesis: over 1,200). Success: rollout attempts of the setting's grasps that lifted every object, driven by specialists (policies trained on some combinations and some of the four bins, the paper's, where they drove; else on some bins) / by our generalist (one state-based policy for all bins, the paper's w/o Spe of Table IIb); the paper's second figure is its point-cloud student distilled from the specialists. Student: attempts driven by our point-cloud student (distill_policy, controller = \"student\"), distilled from the teacher its stage names (the scripted controller until a learned one beats it), beside the paper's student. Scripted: our scripted controller, which the paper does not have. Rehearsed: a one-step squeeze decision that rehearsed each of the setting's grasps in simulation before its attempts (train_decision with fit.per_grasp, controller = \"decision\"; README \"One-step decision\"): a privileged teacher, which the paper does not have.)".into(),
    }];

    // Table II(a): the generative model, on unseen placements. Success by one driver for
    // every row: the specialists, as the paper, where each row that was rolled out has them,
    // else the generalist.
    let variants = [
        Made::Generated,
        Made::GeneratedJoints,
        Made::GeneratedNoEmbedding,
        Made::GeneratedUnrefined,
    ];
    let rolled = |m: Made, d: Driver| rate(&o, m, "test_placement", d) != "-";
    let by_specialists = variants.iter().any(|&m| rolled(m, Driver::Specialist))
        && variants.iter().all(|&m| {
            rolled(m, Driver::Specialist)
                || !(rolled(m, Driver::Generalist) || rolled(m, Driver::Scripted))
        });
    let (iia_driver, iia_word) = if by_specialists {
        (Driver::Specialist, "spec")
    } else {
        (Driver::Generalist, "gen")
    };
    let gen_row = |label: &str, made: Made, paper: [Option<&str>; 3]| {
        let split = "test_placement";
        let found = setting_rows(snap, one, made, split);
        let (q1, pn) = found
            .first()
            .map_or(("-".to_string(), "-".to_string()), |(_, r)| {
                (r[4].clone(), r[5].clone())
            });
        vec![
            label.to_string(),
            cell(&q1, paper[0]),
            cell(&pn, paper[1]),
            cell(&rate(&o, made, split, iia_driver), paper[2]),
        ]
    };
    tables.push(PaperTable {
        title: "Table II(a): the generative model (Gen-Pl)".into(),
        columns: vec![
            "setting".into(),
            "Q1".into(),
            "PN mm".into(),
            format!("success % {iia_word}"),
        ],
        rows: vec![
            gen_row("Ours", Made::Generated, [Some("0.29"), Some("1.67"), Some("40.20")]),
            gen_row(
                "Joint Pos.",
                Made::GeneratedJoints,
                [Some("0.18"), Some("5.50"), Some("19.31")],
            ),
            gen_row(
                "w/o Obj Embd.",
                Made::GeneratedNoEmbedding,
                [Some("?"), Some("1.38"), Some("37.21")],
            ),
            gen_row(
                "w/o Refinement",
                Made::GeneratedUnrefined,
                [Some("0.29"), Some("7.68"), Some("16.24")],
            ),
        ],
        note: "(generated grasps of unseen placements; success: the specialists', as the paper's, where every row rolled out has them, else the generalist's for every row (the column says which). Joint Pos.: a generator trained with output = \"joints\"; w/o Obj Embd.: one trained with object_embedding = false; w/o Refinement: a generate stage with refine = false.)".into(),
    });

    // Table II(b): specialists, on Gen-Pl.
    let gp = |d: Driver| rate(&o, Made::Generated, "test_placement", d);
    tables.push(PaperTable {
        title: "Table II(b): specialist settings (Gen-Pl)".into(),
        columns: ["setting", "success %"].map(String::from).to_vec(),
        rows: vec![
            vec!["Ours".into(), cell(&gp(Driver::SpecialistBoth), Some("40.20"))],
            vec!["w/o Spe-Pl".into(), cell(&gp(Driver::SpecialistCombo), Some("29.09"))],
            vec!["w/o Spe-Com".into(), cell(&gp(Driver::Specialist), Some("26.23"))],
            vec!["w/o Spe".into(), cell(&gp(Driver::Generalist), Some("37.34"))],
        ],
        note: "(the paper's specialists are per placement bin and combination: Ours; per combination only: w/o Spe-Pl; per placement bin only: w/o Spe-Com. Ours: policies trained with both `bins` (some of the four) and `combos`; w/o Spe-Pl: with `combos` alone; w/o Spe-Com: with `bins` alone; one teacher: w/o Spe, our generalist.)".into(),
    });

    // Table II(c): other RL designs, on Gen-Pl.
    let ours = match (
        gp(Driver::Curriculum),
        specialists(gp),
        gp(Driver::Generalist),
    ) {
        (c, _, _) if c != "-" => c,
        (_, spec, _) if spec != "-" => spec,
        (_, _, g) => g,
    };
    tables.push(PaperTable {
        title: "Table II(c): other RL designs (Gen-Pl)".into(),
        columns: ["setting", "success %"].map(String::from).to_vec(),
        rows: vec![
            vec!["Ours*".into(), cell(&ours, Some("45.25"))],
            vec!["w/o RL".into(), cell(&gp(Driver::Scripted), Some("1.37"))],
            vec![
                "w/o RL, no squeeze".into(),
                cell(&gp(Driver::ScriptedNoSqueeze), None),
            ],
            vec!["w/o Goal".into(), cell(&gp(Driver::NoGoal), Some("16.79"))],
            vec!["w/o Adpt.".into(), cell(&gp(Driver::NoAdaptation), Some("25.05"))],
            vec!["w/o Curr.".into(), cell(&gp(Driver::NoCurriculum), Some("24.88"))],
        ],
        note: "(Ours*: a policy trained with the curriculum (train_policy's `curriculum` and its `generated` grasps) where one drove, else the specialists', as the paper's four, else the generalist's; the paper's on a subset of objects. w/o RL: our scripted controller (reach, squeeze, lift), and without its squeeze (plan.squeeze_rad = 0: reach, close to the pre-grasp, lift), which is nearer the paper's. w/o Goal: a policy trained with env.goal = false; w/o Adpt.: with the curriculum's periods but no generated grasps; w/o Curr.: with curriculum.mixed = true, every pool from the start. Policies of these rows count for no other cell.)".into(),
    });
    tables.push(wall_times(snap));
    tables
}

/// The wall time of each part: the dataset's committed stages by kind, in the order that
/// each kind first committed.
fn wall_times(snap: &Snapshot) -> PaperTable {
    /// A kind's stages: first snapshot, count, elapsed (and how many untimed), the shards'
    /// wall times summed, CPU (`None` where some shard did not record it).
    struct Part<'a> {
        kind: &'a str,
        first: u64,
        stages: usize,
        elapsed_ms: u64,
        untimed: usize,
        shard_wall_ms: u64,
        cpu_ms: Option<u64>,
    }
    impl Part<'_> {
        fn add(&mut self, rec: &StageRecord) {
            self.first = self.first.min(rec.committed_in);
            self.stages += 1;
            match rec.elapsed_ms {
                Some(ms) => self.elapsed_ms += ms,
                None => self.untimed += 1,
            }
            self.shard_wall_ms += rec.shard_wall_ms;
            self.cpu_ms = self.cpu_ms.zip(rec.cpu_ms).map(|(a, b)| a + b);
        }
        fn row(&self) -> Vec<String> {
            let human = crate::cli::human_duration;
            let mut elapsed = human(self.elapsed_ms);
            if self.untimed > 0 {
                elapsed = format!("{elapsed} ({} untimed)", self.untimed);
            }
            vec![
                self.kind.to_string(),
                self.stages.to_string(),
                elapsed,
                human(self.shard_wall_ms),
                self.cpu_ms.map_or("-".into(), human),
            ]
        }
    }
    let part = |kind| Part {
        kind,
        first: u64::MAX,
        stages: 0,
        elapsed_ms: 0,
        untimed: 0,
        shard_wall_ms: 0,
        cpu_ms: Some(0),
    };
    let mut parts: Vec<Part> = Vec::new();
    let mut all = part("all");
    for rec in snap.stages.values() {
        let i = match parts.iter().position(|p| p.kind == rec.kind) {
            Some(i) => i,
            None => {
                parts.push(part(&rec.kind));
                parts.len() - 1
            }
        };
        parts[i].add(rec);
        all.add(rec);
    }
    parts.sort_by_key(|p| (p.first, p.kind));
    let mut rows: Vec<Vec<String>> = parts.iter().map(Part::row).collect();
    rows.push(all.row());
    PaperTable {
        title: "Wall time of each part".into(),
        columns: ["stage kind", "stages", "elapsed", "shards' wall", "CPU"]
            .map(String::from)
            .to_vec(),
        rows,
        note: "(every committed stage of the dataset by kind, in the order each kind first committed. Elapsed: each stage's time in the run that committed it, from its start to its commit, so a stage resumed across runs counts its last run only, and one whose shards all came from `run-shard` counts its commit; shards' wall: every shard's own wall time, summed, wherever and whenever it ran (over the real time where shards ran side by side); CPU: user + system time of the shards' processes, summed over their threads, - where some shard did not record it.)".into(),
    }
}
