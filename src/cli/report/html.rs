//! `multigrasp report --html DIR`: the report as one self-contained folder (index.html,
//! SVG plots, PNG contact sheets and a rollout strip), no network. Every figure's caption
//! names the table and snapshot it was made from. A small script counts the images that
//! loaded and marks the page (`data-images-loaded` / `data-images-total` on the body),
//! showing a warning when one did not.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use arrow_array::{Array, FixedSizeListArray, Float32Array, Int32Array, UInt64Array};
use polars::prelude::{AnyValue, DataFrame};

use super::paper::PaperTable;
use super::tables::{
    CONTROLLER_COLUMNS, CONTROLLER_NOTE, PAIRED_COLUMNS, PAIRED_NOTE, Rollouts, TABLE_ONE_COLUMNS,
    TABLE_ONE_NOTE, TableOne, UNJUDGED_NOTE, synthesis_metrics_table,
};
use crate::cli::render::{grasp_image, rollout_images, sheet_of};
use crate::store::{Dataset, Snapshot, query_dataset};
use crate::viz::encode::{write_file, write_png};
use crate::viz::plot::{Drawn, histogram_svg, lines_svg, rate_bars_svg};
use crate::viz::sheet::{contact_sheet, strip};
use crate::viz::{RenderOptions, View, rollout_frames};

/// A figure of the report.
struct Figure {
    /// File under the folder; `None` for a plot with too little data, whose sentence
    /// (`Drawn::Sentence`) stands in the caption's place.
    file: Option<String>,
    /// Heading.
    title: String,
    /// What it shows and where from.
    caption: String,
}

/// A table of the report: a heading, column names and rows of cells.
struct HtmlTable {
    id: String,
    title: String,
    caption: String,
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn sql(ds: &Dataset, q: &str) -> anyhow::Result<DataFrame> {
    Ok(query_dataset(ds, q)
        .with_context(|| format!("report query {q:?}"))?
        .frame)
}

fn number(v: AnyValue<'_>) -> Option<f64> {
    match v {
        AnyValue::Float32(x) => Some(f64::from(x)),
        AnyValue::Float64(x) => Some(x),
        AnyValue::Int32(x) => Some(f64::from(x)),
        AnyValue::Int64(x) => Some(x as f64),
        AnyValue::UInt32(x) => Some(f64::from(x)),
        AnyValue::UInt64(x) => Some(x as f64),
        _ => None,
    }
}

fn num_at(f: &DataFrame, col: &str, row: usize) -> Option<f64> {
    f.column(col).ok()?.get(row).ok().and_then(number)
}

fn text_at(f: &DataFrame, col: &str, row: usize) -> String {
    match f.column(col).ok().and_then(|c| c.get(row).ok()) {
        Some(AnyValue::String(s)) => s.to_string(),
        Some(AnyValue::StringOwned(s)) => s.to_string(),
        Some(AnyValue::Null) | None => String::new(),
        Some(v) => v.to_string(),
    }
}

/// The logical names of the tables of one schema, sorted.
fn tables_of(snap: &Snapshot, schema: &str) -> Vec<String> {
    let mut names: Vec<String> = snap
        .tables
        .values()
        .filter(|t| t.schema == schema)
        .map(|t| t.table.clone())
        .collect();
    names.sort();
    names.dedup();
    names
}

/// Writes the report folder; returns the path of its index.html.
pub(super) fn write_report(
    ds: &Dataset,
    snap: &Snapshot,
    dataset: &Path,
    table_one: &TableOne,
    rollouts: &Rollouts,
    paper: &[PaperTable],
    dir: &Path,
) -> anyhow::Result<PathBuf> {
    let figures_dir = dir.join("figures");
    std::fs::create_dir_all(&figures_dir)
        .with_context(|| format!("creating {}", figures_dir.display()))?;
    let snap_note = format!("snapshot {}", snap.id);
    let mut figures: Vec<Figure> = Vec::new();
    let mut tables: Vec<HtmlTable> = paper
        .iter()
        .enumerate()
        .map(|(i, t)| HtmlTable {
            id: format!("paper-{i}"),
            title: t.title.clone(),
            caption: format!("{} From {snap_note}.", t.note),
            columns: t.columns.clone(),
            rows: t.rows.clone(),
        })
        .collect();
    let mut svg = |name: &str, drawn: Drawn, title: String, caption: String| {
        match drawn {
            Drawn::Svg(text) => {
                write_file(&figures_dir.join(name), text.as_bytes())?;
                figures.push(Figure {
                    file: Some(format!("figures/{name}")),
                    title,
                    caption,
                });
            }
            Drawn::Sentence(sentence) => figures.push(Figure {
                file: None,
                title,
                caption: format!("{sentence} {caption}"),
            }),
        }
        anyhow::Ok(())
    };

    // Q1 and PN by source, from every metrics table (grasps used as in Table I).
    let metrics = tables_of(snap, "metrics");
    for m in &metrics {
        let f = sql(
            ds,
            &format!(
                "SELECT source, q1, pen_mm FROM {m} WHERE accepted IS NULL OR accepted ORDER BY grasp_id"
            ),
        )?;
        let mut q1: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        let mut pn: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for i in 0..f.height() {
            let s = text_at(&f, "source", i);
            if let Some(v) = num_at(&f, "q1", i) {
                q1.entry(s.clone()).or_default().push(v);
            }
            if let Some(v) = num_at(&f, "pen_mm", i) {
                pn.entry(s).or_default().push(v);
            }
        }
        let q1: Vec<(String, Vec<f64>)> = q1.into_iter().collect();
        let pn: Vec<(String, Vec<f64>)> = pn.into_iter().collect();
        svg(
            &format!("{m}-q1.svg"),
            histogram_svg(&format!("Q1 by source ({m})"), "Q1", &q1, 20)?,
            format!("Q1 by source ({m})"),
            format!("Histogram of Q1 of the accepted grasps, per source. Table {m}, {snap_note}."),
        )?;
        svg(
            &format!("{m}-pn.svg"),
            histogram_svg(&format!("Penetration by source ({m})"), "PN (mm)", &pn, 20)?,
            format!("Penetration by source ({m})"),
            format!(
                "Histogram of the deepest hand-object penetration (mm) of the accepted grasps, per source. Table {m}, {snap_note}."
            ),
        )?;
        let f = sql(
            ds,
            &format!(
                "SELECT combo_id, split, COUNT(*) AS grasps, SUM(CASE WHEN accepted THEN 1 ELSE 0 END) AS accepted, AVG(q1) AS q1, AVG(pen_mm) AS pn FROM {m} GROUP BY combo_id, split ORDER BY combo_id, split"
            ),
        )?;
        tables.push(HtmlTable {
            id: format!("combos-{m}"),
            title: format!("Per combination and split ({m})"),
            caption: format!(
                "Grasps, accepted grasps, mean Q1 and mean PN (mm) over all grasps of each object combination and split. Table {m}, {snap_note}."
            ),
            columns: ["combination", "split", "grasps", "accepted", "Q1", "PN mm"]
                .map(String::from)
                .to_vec(),
            rows: (0..f.height())
                .map(|i| {
                    vec![
                        text_at(&f, "combo_id", i),
                        text_at(&f, "split", i),
                        num_at(&f, "grasps", i).map_or("-".into(), |v| format!("{v:.0}")),
                        num_at(&f, "accepted", i).map_or("-".into(), |v| format!("{v:.0}")),
                        num_at(&f, "q1", i).map_or("-".into(), |v| format!("{v:.4}")),
                        num_at(&f, "pn", i).map_or("-".into(), |v| format!("{v:.2}")),
                    ]
                })
                .collect(),
        });
    }

    // Success per combination and split, from every rollouts table.
    let rollout_tables = tables_of(snap, "rollouts");
    for r in &rollout_tables {
        let f = sql(
            ds,
            &format!(
                "SELECT combo_id, split, controller, SUM(CASE WHEN success THEN 1 ELSE 0 END) AS ok, COUNT(*) AS n FROM {r} GROUP BY combo_id, split, controller ORDER BY combo_id, split, controller"
            ),
        )?;
        let mut combos: Vec<String> = (0..f.height())
            .map(|i| text_at(&f, "combo_id", i))
            .collect();
        combos.dedup();
        let mut splits: Vec<String> = (0..f.height()).map(|i| text_at(&f, "split", i)).collect();
        splits.sort();
        splits.dedup();
        let mut rate: BTreeMap<(String, String), (f64, f64)> = BTreeMap::new();
        let mut rows = Vec::new();
        for i in 0..f.height() {
            let (ok, n) = (
                num_at(&f, "ok", i).unwrap_or(0.0),
                num_at(&f, "n", i).unwrap_or(0.0),
            );
            let e = rate
                .entry((text_at(&f, "combo_id", i), text_at(&f, "split", i)))
                .or_default();
            e.0 += ok;
            e.1 += n;
            rows.push(vec![
                text_at(&f, "combo_id", i),
                text_at(&f, "split", i),
                text_at(&f, "controller", i),
                format!("{n:.0}"),
                format!("{:.1}%", 100.0 * ok / n.max(1.0)),
            ]);
        }
        let groups: Vec<(String, Vec<Option<f64>>)> = splits
            .iter()
            .map(|s| {
                (
                    s.clone(),
                    combos
                        .iter()
                        .map(|c| {
                            rate.get(&(c.clone(), s.clone()))
                                .map(|(k, n)| k / n.max(1.0))
                        })
                        .collect(),
                )
            })
            .collect();
        svg(
            &format!("{r}-success.svg"),
            rate_bars_svg(
                &format!("Lift success per combination ({r})"),
                &combos,
                &groups,
            )?,
            format!("Lift success per combination and split ({r})"),
            format!(
                "Share of rollout attempts in which every object was lifted, per object combination and split. Table {r}, {snap_note}."
            ),
        )?;
        tables.push(HtmlTable {
            id: format!("success-{r}"),
            title: format!("Rollouts per combination, split and controller ({r})"),
            caption: format!("Rollout attempts and their success rate. Table {r}, {snap_note}."),
            columns: ["combination", "split", "controller", "attempts", "success"]
                .map(String::from)
                .to_vec(),
            rows,
        });
    }

    // Synthesis energy and acceptance over the optimisation steps.
    for t in tables_of(snap, "synthesis_log") {
        let f = sql(
            ds,
            &format!(
                "SELECT step, AVG(energy) AS energy, AVG(accept_rate) AS accept FROM {t} GROUP BY step ORDER BY step"
            ),
        )?;
        let pts = |c: &str| -> Vec<(f64, f64)> {
            (0..f.height())
                .filter_map(|i| Some((num_at(&f, "step", i)?, num_at(&f, c, i)?)))
                .collect()
        };
        svg(
            &format!("{t}-energy.svg"),
            lines_svg(
                &format!("Synthesis energy ({t})"),
                "step",
                "mean energy",
                &[("energy".into(), pts("energy"))],
                true,
            )?,
            format!("Synthesis energy over steps ({t})"),
            format!(
                "Mean total energy (Eq. 1) of the proposals at each annealing step, over every shard. Table {t}, {snap_note}."
            ),
        )?;
        svg(
            &format!("{t}-acceptance.svg"),
            lines_svg(
                &format!("Metropolis acceptance ({t})"),
                "step",
                "accepted fraction",
                &[("acceptance".into(), pts("accept"))],
                false,
            )?,
            format!("Metropolis acceptance over steps ({t})"),
            format!(
                "Fraction of proposals whose Metropolis-adjusted step was accepted at each step. Table {t}, {snap_note}."
            ),
        )?;
    }

    // Training curves of every learned stage.
    for t in tables_of(snap, "training_log") {
        // Logs written before the held-out column existed have no val_loss.
        let f = sql(
            ds,
            &format!("SELECT step, loss, val_loss FROM {t} ORDER BY step"),
        )
        .or_else(|_| sql(ds, &format!("SELECT step, loss FROM {t} ORDER BY step")))?;
        let series = |col: &str| -> Vec<(f64, f64)> {
            (0..f.height())
                .filter_map(|i| Some((num_at(&f, "step", i)?, num_at(&f, col, i)?)))
                .collect()
        };
        let mut lines = vec![("loss".to_string(), series("loss"))];
        let held = series("val_loss");
        if !held.is_empty() {
            lines.push(("held out".to_string(), held));
        }
        svg(
            &format!("{t}-loss.svg"),
            lines_svg(
                &format!("Training loss ({t})"),
                "step",
                "loss",
                &lines,
                true,
            )?,
            format!("Training loss ({t})"),
            format!(
                "Mean training loss per logging interval{}. Table {t}, {snap_note}.",
                if lines.len() > 1 {
                    ", and the loss on the held-out placements (validation)"
                } else {
                    ""
                }
            ),
        )?;
    }

    // Each controller on its grasps, side by side, and paired where they share starts.
    if !rollouts.controllers.is_empty() {
        tables.push(HtmlTable {
            id: "controllers".into(),
            title: "Rollouts by controller".into(),
            caption: format!("{} {snap_note}.", CONTROLLER_NOTE),
            columns: CONTROLLER_COLUMNS.map(String::from).to_vec(),
            rows: rollouts.controllers.iter().map(|r| r.to_vec()).collect(),
        });
    }
    if !rollouts.paired.is_empty() {
        tables.push(HtmlTable {
            id: "paired".into(),
            title: "Paired comparisons".into(),
            caption: format!("{} {snap_note}.", PAIRED_NOTE),
            columns: PAIRED_COLUMNS.map(String::from).to_vec(),
            rows: rollouts.paired.iter().map(|r| r.to_vec()).collect(),
        });
    }

    // The lifting policy's training: success of the episodes that ended (with exploration
    // noise) and their mean return against environment steps.
    for t in tables_of(snap, "policy_log") {
        let f = sql(
            ds,
            &format!(
                "SELECT env_steps, success_rate, mean_return FROM {t} WHERE episodes > 0 ORDER BY iteration"
            ),
        )?;
        let series = |col: &str| -> Vec<(f64, f64)> {
            (0..f.height())
                .filter_map(|i| Some((num_at(&f, "env_steps", i)?, num_at(&f, col, i)?)))
                .filter(|(_, v)| v.is_finite())
                .collect()
        };
        svg(
            &format!("{t}-success.svg"),
            lines_svg(
                &format!("Lifting policy: training success ({t})"),
                "environment steps",
                "success rate",
                &[("success".into(), series("success_rate"))],
                false,
            )?,
            format!("Lifting policy: training success ({t})"),
            format!(
                "Success of the training episodes (exploration noise on) that ended in each PPO iteration, against control steps of all environments. Table {t}, {snap_note}."
            ),
        )?;
        svg(
            &format!("{t}-return.svg"),
            lines_svg(
                &format!("Lifting policy: mean return ({t})"),
                "environment steps",
                "return",
                &[("return".into(), series("mean_return"))],
                false,
            )?,
            format!("Lifting policy: mean return ({t})"),
            format!(
                "Mean undiscounted Eq. (4) return of the episodes that ended. Table {t}, {snap_note}."
            ),
        )?;
    }

    // Contact sheets: best and worst grasps by Q1 and by lift.
    let tile = RenderOptions {
        width: 240,
        height: 180,
        ..RenderOptions::default()
    };
    let mut png = |name: &str, img: &crate::viz::Image, title: String, caption: String| {
        write_png(&figures_dir.join(name), img)?;
        figures.push(Figure {
            file: Some(format!("figures/{name}")),
            title,
            caption,
        });
        anyhow::Ok(())
    };
    for m in &metrics {
        for (order, word) in [("q1 DESC", "best"), ("q1 ASC", "worst")] {
            let rows = crate::viz::stages::select(
                ds,
                m,
                Some("(accepted IS NULL OR accepted) AND q1 IS NOT NULL"),
                Some(&format!("{order}, grasp_id")),
                Some("q1"),
                8,
            )?;
            if rows.is_empty() {
                continue;
            }
            let img = sheet_of(ds, snap, m, &rows, Some("q1"), 4, View::Front, &tile)?;
            png(
                &format!("{m}-{word}-q1.png"),
                &img,
                format!("The {} {word} grasps by Q1 ({m})", rows.len()),
                format!(
                    "Accepted grasps with the {} Q1, grasp id and Q1 under each. Table {m}, {snap_note}.",
                    if word == "best" { "highest" } else { "lowest" }
                ),
            )?;
        }
    }
    // Fig. 4: with three or more object counts, the best grasp of each count side by side.
    let counts = best_per_count(ds, &metrics)?;
    if counts.len() >= 3 {
        let mut tiles = Vec::with_capacity(counts.len());
        for (n, (m, id, q1)) in &counts {
            let img = grasp_image(ds, snap, m, *id, View::Front, &tile)?;
            let noun = if *n == 1 { "object" } else { "objects" };
            tiles.push((img, format!("{n} {noun}\nq1 {q1:.4} ({m})")));
        }
        let shown: Vec<String> = counts.keys().map(|n| n.to_string()).collect();
        png(
            "objects-per-count.png",
            &contact_sheet(&tiles, tiles.len().min(5)),
            "The best grasp of each object count".to_string(),
            format!(
                "The grasp with the highest Q1 (of those a filter accepted, or all where none judged them) for each number of objects that has one ({}), its metrics table under it, from tables {}; a count with no such grasp has no tile. {snap_note}.",
                shown.join(", "),
                metrics.join(", ")
            ),
        )?;
    }
    for r in &rollout_tables {
        let lifts = grasp_lifts(ds, snap, r)?;
        let mut ranked: Vec<(u64, f64)> = lifts.into_iter().collect();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let n = ranked.len().min(8);
        for (word, pick) in [
            ("best", ranked[..n].to_vec()),
            (
                "worst",
                ranked[ranked.len() - n..].iter().rev().copied().collect(),
            ),
        ] {
            if pick.is_empty() {
                continue;
            }
            let rows: Vec<(u64, Option<String>)> = pick
                .iter()
                .map(|(id, l)| (*id, Some(format!("{:.1}cm", 100.0 * l))))
                .collect();
            let img = sheet_of(ds, snap, r, &rows, Some("lift"), 4, View::Front, &tile)?;
            png(
                &format!("{r}-{word}-lift.png"),
                &img,
                format!("The {} {word} grasps by lift ({r})", rows.len()),
                format!(
                    "Pre-grasps whose rollouts lifted the {} (the lowest object's height gain, mean over attempts). Table {r}, {snap_note}.",
                    if word == "best" { "most" } else { "least" }
                ),
            )?;
        }
    }
    // Reach, squeeze, lift: the frames of the rollout that lifted most (attempt 0).
    let best = match rollout_tables.first() {
        Some(r) => grasp_lifts(ds, snap, r)?
            .into_iter()
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0))),
        None => None,
    };
    if let Some((grasp, lift)) = best {
        for t in tables_of(snap, "trajectories") {
            // A trajectories table of other grasps has no samples of this one.
            let Ok(frames) = rollout_frames(ds, snap, &t, grasp, 0) else {
                continue;
            };
            let opts = RenderOptions {
                width: 200,
                height: 150,
                ..RenderOptions::default()
            };
            let images = rollout_images(&frames, 6, View::Front, &opts);
            png(
                &format!("{t}-strip.png"),
                &strip(&images),
                format!("Reach, squeeze and lift ({t})"),
                format!(
                    "Frames of the rollout of grasp {grasp}, attempt 0 (the grasp whose rollouts lifted most: {:.1} cm), objects at their recorded heights. Table {t}, {snap_note}.",
                    100.0 * lift
                ),
            )?;
            break;
        }
    }

    let lead = lead_picture(ds, snap, &figures_dir, &snap_note)?;
    let html = page(dataset, snap, table_one, lead.as_ref(), &tables, &figures);
    let index = dir.join("index.html");
    write_file(&index, html.as_bytes())?;
    Ok(index)
}

/// The picture the report opens with: the synthesized grasp with the highest Q1 among the
/// accepted (or unjudged) ones, from [`synthesis_metrics_table`], with its numbers.
fn lead_picture(
    ds: &Dataset,
    snap: &Snapshot,
    figures_dir: &Path,
    snap_note: &str,
) -> anyhow::Result<Option<Figure>> {
    let Some(m) = synthesis_metrics_table(snap) else {
        return Ok(None);
    };
    let f = sql(
        ds,
        &format!(
            "SELECT grasp_id, combo_id, q1, pen_mm FROM {m} WHERE (accepted IS NULL OR accepted) AND q1 IS NOT NULL ORDER BY q1 DESC, grasp_id LIMIT 1"
        ),
    )?;
    let Some(AnyValue::UInt64(id)) = f.column("grasp_id").ok().and_then(|c| c.get(0).ok()) else {
        return Ok(None);
    };
    let opts = RenderOptions {
        width: 640,
        height: 480,
        ..RenderOptions::default()
    };
    let img = grasp_image(ds, snap, &m, id, View::Front, &opts)?;
    let file = "figures/lead.png";
    write_png(&figures_dir.join("lead.png"), &img)?;
    Ok(Some(Figure {
        file: Some(file.into()),
        title: "The best synthesized grasp".into(),
        caption: format!(
            "Grasp {id} ({}): Q1 {}, PN {} mm, the highest Q1 of the grasps Table I uses. Table {m}, {snap_note}.",
            text_at(&f, "combo_id", 0),
            num_at(&f, "q1", 0).map_or("-".into(), |v| format!("{v:.4}")),
            num_at(&f, "pen_mm", 0).map_or("-".into(), |v| format!("{v:.2}")),
        ),
    }))
}

/// The grasp with the highest Q1 of each object count over the metrics tables, of those a
/// filter accepted or none judged (ties: the first table, then the smallest grasp id):
/// count -> (table, grasp id, Q1).
fn best_per_count(
    ds: &Dataset,
    metrics: &[String],
) -> anyhow::Result<BTreeMap<usize, (String, u64, f64)>> {
    let mut best: BTreeMap<usize, (String, u64, f64)> = BTreeMap::new();
    for m in metrics {
        let used = "(accepted IS NULL OR accepted) AND q1 IS NOT NULL";
        let counts = sql(
            ds,
            &format!("SELECT DISTINCT n_objects FROM {m} WHERE {used} ORDER BY n_objects"),
        )?;
        for i in 0..counts.height() {
            let Some(n) = num_at(&counts, "n_objects", i) else {
                continue;
            };
            let f = sql(
                ds,
                &format!(
                    "SELECT grasp_id, q1 FROM {m} WHERE {used} AND n_objects = {n} ORDER BY q1 DESC, grasp_id LIMIT 1"
                ),
            )?;
            let id = f.column("grasp_id").ok().and_then(|c| c.get(0).ok());
            let (Some(AnyValue::UInt64(id)), Some(q1)) = (id, num_at(&f, "q1", 0)) else {
                continue;
            };
            if best.get(&(n as usize)).is_none_or(|b| q1 > b.2) {
                best.insert(n as usize, (m.clone(), id, q1));
            }
        }
    }
    Ok(best)
}

/// The mean over attempts of each grasp's lowest object lift, from a rollouts table.
fn grasp_lifts(ds: &Dataset, snap: &Snapshot, table: &str) -> anyhow::Result<BTreeMap<u64, f64>> {
    let mut sums: BTreeMap<u64, (f64, usize)> = BTreeMap::new();
    {
        for b in crate::viz::stages::read_table(ds, snap, table)? {
            let ids = b
                .column_by_name("grasp_id")
                .and_then(|c| c.as_any().downcast_ref::<UInt64Array>().cloned());
            let n = b
                .column_by_name("n_objects")
                .and_then(|c| c.as_any().downcast_ref::<Int32Array>().cloned());
            let lift = b
                .column_by_name("lift")
                .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>().cloned());
            let (Some(ids), Some(n), Some(lift)) = (ids, n, lift) else {
                continue;
            };
            let k = lift.value_length() as usize;
            let Some(v) = lift
                .values()
                .as_any()
                .downcast_ref::<Float32Array>()
                .cloned()
            else {
                continue;
            };
            for i in 0..b.num_rows() {
                let used = (n.value(i).max(1) as usize).min(k);
                let low = (0..used)
                    .map(|j| f64::from(v.value(i * k + j)))
                    .fold(f64::INFINITY, f64::min);
                let e = sums.entry(ids.value(i)).or_default();
                e.0 += low;
                e.1 += 1;
            }
        }
    }
    Ok(sums
        .into_iter()
        .map(|(id, (s, n))| (id, s / n as f64))
        .collect())
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em auto;max-width:1100px;color:#222}\
table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}\
td:first-child,td:nth-child(2),th{text-align:left}th{background:#eee}\
figure{margin:1.5em 0}figcaption,.caption{color:#555;font-size:0.9em}\
img{max-width:100%;border:1px solid #ddd}figure.lead{margin:0.5em 0}figure.lead img{width:480px}.warn{background:#fdd;padding:0.5em}";

const SCRIPT: &str = "window.addEventListener('load',function(){var im=Array.prototype.slice.call(document.images);\
var ok=im.filter(function(i){return i.complete&&i.naturalWidth>0;}).length;\
document.body.setAttribute('data-images-loaded',String(ok));document.body.setAttribute('data-images-total',String(im.length));\
if(ok<im.length){var p=document.createElement('p');p.className='warn';p.textContent=(im.length-ok)+' of '+im.length+' images did not load';document.body.insertBefore(p,document.body.firstChild);}});";

fn table_html(out: &mut String, id: &str, columns: &[String], rows: &[Vec<String>]) {
    let _ = write!(out, "<table id=\"{}\"><thead><tr>", esc(id));
    for c in columns {
        let _ = write!(out, "<th>{}</th>", esc(c));
    }
    out.push_str("</tr></thead><tbody>\n");
    for r in rows {
        out.push_str("<tr>");
        for c in r {
            let _ = write!(out, "<td>{}</td>", esc(c));
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</tbody></table>\n");
}

fn page(
    dataset: &Path,
    snap: &Snapshot,
    table_one: &TableOne,
    lead: Option<&Figure>,
    tables: &[HtmlTable],
    figures: &[Figure],
) -> String {
    let mut h = String::new();
    let title = format!("multigrasp report: {}", dataset.display());
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head>\n<body>\n<h1>{}</h1>\n<p>Snapshot {}, {} tables. Made by multigrasp {}.</p>\n",
        esc(&title),
        esc(&title),
        snap.id,
        snap.tables.len(),
        env!("CARGO_PKG_VERSION")
    );
    if let Some(f) = lead {
        let _ = writeln!(
            h,
            "<figure id=\"lead\" class=\"lead\"><img src=\"{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
            esc(f.file.as_deref().unwrap_or_default()),
            esc(&f.title),
            esc(&f.caption)
        );
    }
    h.push_str("<h2>Table I</h2>\n");
    let _ = writeln!(
        h,
        "<p class=\"caption\">Per source and split, accepted grasps. Tables {}, snapshot {}.</p>",
        esc(&{
            let mut t = table_one.tables.clone();
            t.dedup();
            t.join(", ")
        }),
        snap.id
    );
    let columns: Vec<String> = TABLE_ONE_COLUMNS.iter().map(|c| c.to_string()).collect();
    let rows: Vec<Vec<String>> = table_one.rows.iter().map(|r| r.to_vec()).collect();
    table_html(&mut h, "table-i", &columns, &rows);
    if table_one.unjudged {
        let _ = writeln!(h, "<p class=\"caption\">{}</p>", esc(UNJUDGED_NOTE));
    }
    let _ = writeln!(h, "<p class=\"caption\">{}</p>", esc(TABLE_ONE_NOTE));
    for t in tables {
        let _ = writeln!(
            h,
            "<h2>{}</h2>\n<p class=\"caption\">{}</p>",
            esc(&t.title),
            esc(&t.caption)
        );
        table_html(&mut h, &t.id, &t.columns, &t.rows);
    }
    h.push_str("<h2>Figures</h2>\n");
    for (k, f) in figures.iter().enumerate() {
        let body = match &f.file {
            Some(file) => format!("<img src=\"{}\" alt=\"{}\">", esc(file), esc(&f.title)),
            None => String::new(),
        };
        let _ = writeln!(
            h,
            "<figure id=\"figure-{n}\"><h3>Figure {n}. {}</h3>{body}<figcaption>Figure {n}. {}</figcaption></figure>",
            esc(&f.title),
            esc(&f.caption),
            n = k + 1
        );
    }
    let _ = write!(h, "<script>{SCRIPT}</script>\n</body></html>\n");
    h
}
