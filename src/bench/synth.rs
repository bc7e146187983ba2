//! `multigrasp bench synth`: synthesis on both cores.
//!
//! - accepted grasps per CPU-hour (the headline): `--size` proposals (default 256: the
//!   eight pairs, 32 each, seeds 10,000 on) through the default schedule (early stopping
//!   included), judged by the default filter; beside it the quality of the accepted grasps:
//!   yield, mean Q1 and its share of zeros, median PN, Div and contacts per object as the
//!   metrics stage measures them, and the scripted lift success of the first 64 accepted
//!   grasps, 5 attempts each;
//! - the same for the paper's schedule (7,500 steps, 6,000 of them MALA, no early
//!   stopping; the defaults before the Grasp'Em issue) on the same proposals: figures
//!   `paper_*`. "Equal quality" compares these two columns;
//! - full-schedule rate: hand-steps per second of the paper-schedule run, every proposal
//!   every step, as earlier binaries report it for their defaults;
//! - throughput: 1,024 dual-object proposals through their first 40 optimisation steps (the
//!   hand still 20-30 cm away, where bounding-sphere exits skip most penetration work);
//! - memory: the peak resident size while 8,192 proposals are optimised 20 steps (the
//!   high-water mark reset before that phase), and that peak above the process's size
//!   before it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::{BenchOptions, Figure, median};
use crate::metrics::{MetricsParams, grasp_metrics, joint_diversity_deg};
use crate::object::{CompileOptions, ObjectModel, default_objects, place};
use crate::scene::{HandSetup, Scene};
use crate::sim::{RolloutParams, rollout_grasp};
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

/// Eight pairs that cover all eight default objects twice.
const PAIRS: [(&str, &str); 8] = [
    ("bulb", "camera"),
    ("cube", "cylinder"),
    ("duck", "knob"),
    ("mouse", "pear"),
    ("bulb", "cube"),
    ("camera", "duck"),
    ("cylinder", "mouse"),
    ("knob", "pear"),
];

/// The default catalog objects, compiled with the default options (the benches' objects).
pub(super) fn default_models() -> anyhow::Result<Vec<Arc<ObjectModel>>> {
    Ok(default_objects()
        .iter()
        .map(|d| {
            d.compile(Path::new("."), &CompileOptions::default())
                .map(Arc::new)
        })
        .collect::<Result<_, _>>()?)
}

pub(super) fn scenes(
    models: &[Arc<ObjectModel>],
    object_points: usize,
) -> anyhow::Result<Vec<Scene>> {
    let refs: Vec<&ObjectModel> = models.iter().map(|m| m.as_ref()).collect();
    let index = |n: &str| {
        models
            .iter()
            .position(|m| m.def.name == n)
            .expect("default object")
    };
    PAIRS
        .iter()
        .enumerate()
        .map(|(i, (a, b))| {
            let combo = [index(a), index(b)];
            let placed = place(&refs, &combo, 0.0375, 0.002, 1000 + i as u64, 5000)
                .ok_or_else(|| anyhow::anyhow!("could not place {a}+{b}"))?;
            Ok(Scene::from_placed(models, &placed, object_points))
        })
        .collect()
}

/// A memory figure of this process from /proc/self/status (`VmHWM`, `VmRSS`), in MB.
fn status_mb(field: &str) -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text
        .lines()
        .find(|l| l.strip_prefix(field).is_some_and(|r| r.starts_with(':')))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub(super) fn peak_rss_mb() -> Option<f64> {
    status_mb("VmHWM")
}

/// Resets the process's peak resident size to its current size; returns that size (MB), or
/// `None` where the kernel does not offer the reset.
pub(super) fn reset_peak_rss() -> Option<f64> {
    std::fs::write("/proc/self/clear_refs", "5").ok()?;
    status_mb("VmRSS")
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let threads = rayon::current_num_threads();
    let params = SynthParams::default();
    let models = default_models()?;
    let scenes = scenes(&models, params.object_points)?;
    let hand: Arc<HandSetup> = params.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut figures = Vec::new();

    // Throughput: 1,024 proposals, 40 steps each.
    let short = SynthParams {
        steps: 40,
        mala_steps: 40,
        ..params.clone()
    };
    let jobs: Vec<(usize, u64)> = (0..1024).map(|i| (i % scenes.len(), i as u64)).collect();
    let mut rates = Vec::new();
    for run in 0..opts.runs.max(1) {
        let t = Instant::now();
        let n: usize = jobs
            .par_iter()
            .with_max_len(1)
            .map(|&(s, seed)| synthesize_one(&hand, &scenes[s], &short, seed).0.steps)
            .sum();
        let rate = n as f64 / t.elapsed().as_secs_f64();
        if opts.verbose {
            eprintln!("throughput run {}: {:.0} hand-steps/s", run + 1, rate);
        }
        rates.push(rate);
    }
    figures.push(Figure::new(
        "synth",
        "hand_steps_per_s",
        median(&mut rates),
        "1/s",
    ));
    figures.push(Figure::new(
        "synth",
        "throughput_batch",
        1024.0,
        "proposals",
    ));

    // Yield and quality: the default schedule (the headline) and the paper's (7,500 steps,
    // 6,000 MALA, no early stopping: the defaults before the Grasp'Em issue), on the same
    // proposals.
    let n = opts.size.unwrap_or(256) as usize;
    let quality_ctx = QualityContext::new(&models, &hand)?;
    let mut paper = params.clone();
    paper.steps = 7500;
    paper.mala_steps = 6000;
    paper.schedule.stop_above.clear();
    for (prefix, p) in [("", &params), ("paper_", &paper)] {
        let run = yield_run(&hand, &scenes, p, n, threads, opts.verbose);
        let quality = quality_ctx.measure(&run.accepted, opts.verbose);
        let f = |metric: &str, value: f64, unit: &str| {
            Figure::new("synth", &format!("{prefix}{metric}"), value, unit)
        };
        let mut pens = run.synth_pen_mm.clone();
        let mut add = vec![
            f(
                "accepted_per_cpu_hour",
                run.accepted_per_cpu_hour(),
                "grasps/CPU-h",
            ),
            f("yield", run.accepted.len() as f64 / n as f64, "fraction"),
            f("q1_mean", quality.q1_mean, "1"),
            f("q1_zero_fraction", quality.q1_zero_fraction, "fraction"),
            f("pn_median_mm", quality.pn_median_mm, "mm"),
            f("div_deg", quality.div_deg, "deg"),
            f("contacts_per_object", quality.contacts_per_object, "links"),
            f("lift_success", quality.lift_success, "fraction"),
            f("lift_attempts", quality.lift_attempts as f64, "attempts"),
            f("accepted_median_pen_mm", median(&mut pens), "mm"),
            f("steps_per_proposal", run.steps as f64 / n as f64, "steps"),
            f("stopped_early", run.stopped as f64 / n as f64, "fraction"),
            f("run_hand_steps_per_s", run.steps as f64 / run.secs, "1/s"),
            f("yield_run_s", run.secs, "s"),
        ];
        for (why, count) in &run.rejected {
            add.push(f(&format!("rejected_{why}"), *count as f64, "proposals"));
        }
        if prefix.is_empty() {
            figures.splice(0..0, add.drain(..1));
        } else {
            // The headline rate: hand-steps per second over the whole paper schedule, from
            // start poses 20-30 cm away to contact, every proposal every step (the figure
            // earlier binaries report for their defaults).
            figures.insert(
                1,
                Figure::new(
                    "synth",
                    "full_schedule_hand_steps_per_s",
                    run.steps as f64 / run.secs,
                    "1/s",
                ),
            );
        }
        figures.extend(add);
    }
    figures.push(Figure::new(
        "synth",
        "yield_proposals",
        n as f64,
        "proposals",
    ));

    // Peak memory with 8,192 proposals: the high-water mark is reset first (Linux's
    // clear_refs 5), so it measures this phase, not the earlier ones; the baseline is what
    // the process holds before it (objects, scenes, the hand).
    let baseline = reset_peak_rss();
    let mem = SynthParams {
        steps: 20,
        mala_steps: 20,
        ..params
    };
    let jobs: Vec<(usize, u64)> = (0..8192)
        .map(|i| (i % scenes.len(), 50_000 + i as u64))
        .collect();
    let kept: Vec<Vec<f64>> = jobs
        .par_iter()
        .map(|&(s, seed)| synthesize_one(&hand, &scenes[s], &mem, seed).0.state)
        .collect();
    std::hint::black_box(&kept);
    if let Some(mb) = peak_rss_mb() {
        figures.push(Figure::new("synth", "peak_memory_8192_mb", mb, "MB"));
        if let Some(before) = baseline {
            figures.push(Figure::new(
                "synth",
                "peak_memory_8192_above_baseline_mb",
                mb - before,
                "MB",
            ));
        }
    }
    figures.push(Figure::new("synth", "threads", threads as f64, "threads"));
    Ok(figures)
}

/// A full synthesis run of `n` proposals (the eight pairs in turn, seeds 10,000 on), judged
/// by the default filter.
struct YieldRun {
    /// The accepted proposals: scene index and state.
    accepted: Vec<(usize, Vec<f64>)>,
    /// The synthesis-side penetration of the accepted (mm).
    synth_pen_mm: Vec<f64>,
    /// Rejections by criterion.
    rejected: BTreeMap<&'static str, usize>,
    /// Optimisation steps taken, all proposals.
    steps: usize,
    /// Proposals stopped early.
    stopped: usize,
    /// Wall time and threads.
    secs: f64,
    threads: usize,
}

impl YieldRun {
    fn accepted_per_cpu_hour(&self) -> f64 {
        self.accepted.len() as f64 / (self.secs * self.threads as f64) * 3600.0
    }
}

fn yield_run(
    hand: &HandSetup,
    scenes: &[Scene],
    params: &SynthParams,
    n: usize,
    threads: usize,
    verbose: bool,
) -> YieldRun {
    let t = Instant::now();
    let done = AtomicUsize::new(0);
    let results: Vec<_> = (0..n)
        .into_par_iter()
        .with_max_len(1)
        .map(|i| {
            let s = i % scenes.len();
            let (p, _) = synthesize_one(hand, &scenes[s], params, 10_000 + i as u64);
            let m = Measures::of(&p.terms, scenes[s].bodies.len());
            let d = done.fetch_add(1, Ordering::Relaxed) + 1;
            if verbose && d.is_multiple_of(32) {
                eprintln!(
                    "yield run ({} steps): {d}/{n} proposals ({:.0} s)",
                    params.steps,
                    t.elapsed().as_secs_f64()
                );
            }
            (s, Thresholds::default().judge(&m), m.pen_mm, p)
        })
        .collect();
    let secs = t.elapsed().as_secs_f64();
    let mut run = YieldRun {
        accepted: Vec::new(),
        synth_pen_mm: Vec::new(),
        rejected: BTreeMap::new(),
        steps: 0,
        stopped: 0,
        secs,
        threads,
    };
    for (s, verdict, pen, p) in results {
        run.steps += p.steps;
        run.stopped += usize::from(p.stopped);
        match verdict {
            None => {
                run.accepted.push((s, p.state));
                run.synth_pen_mm.push(pen);
            }
            Some(why) => *run.rejected.entry(why.name()).or_default() += 1,
        }
    }
    run
}

/// The attempts of the lift check: the first `LIFT_GRASPS` accepted grasps, `LIFT_ATTEMPTS`
/// perturbed attempts each, with the scripted controller.
const LIFT_GRASPS: usize = 64;
const LIFT_ATTEMPTS: u64 = 5;

/// What accepted grasps are measured with: the metrics stage's defaults and hand, the
/// rollout stage's defaults and execution hand, and the scenes of both.
struct QualityContext {
    metrics: MetricsParams,
    judge: Arc<HandSetup>,
    measured: Vec<Scene>,
    syn: Arc<HandSetup>,
    rollout: RolloutParams,
    exec: crate::hand::HandModel,
    scenes: Vec<Scene>,
}

/// The quality of a set of accepted grasps.
struct Quality {
    q1_mean: f64,
    q1_zero_fraction: f64,
    pn_median_mm: f64,
    div_deg: f64,
    contacts_per_object: f64,
    lift_success: f64,
    lift_attempts: usize,
}

impl QualityContext {
    fn new(models: &[Arc<ObjectModel>], syn: &Arc<HandSetup>) -> anyhow::Result<Self> {
        let metrics = MetricsParams::default();
        let rollout = RolloutParams::default();
        Ok(QualityContext {
            judge: metrics.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?,
            measured: scenes(models, metrics.object_points)?,
            exec: rollout
                .execution_hand(&syn.model)
                .map_err(|e| anyhow::anyhow!("{e}"))?,
            scenes: scenes(models, SynthParams::default().object_points)?,
            syn: syn.clone(),
            metrics,
            rollout,
        })
    }

    /// Q1 (mean and share of zeros), PN (median), Div and contacts per object as the
    /// metrics stage measures them; the scripted lift success of the first 64 grasps.
    fn measure(&self, accepted: &[(usize, Vec<f64>)], verbose: bool) -> Quality {
        let m: Vec<_> = accepted
            .par_iter()
            .map(|(s, st)| grasp_metrics(&self.judge, &self.measured[*s], st, &self.metrics))
            .collect();
        let q1: Vec<f64> = m.iter().filter_map(|m| m.q1).collect();
        let mut pn: Vec<f64> = m.iter().map(|m| m.pen_mm).collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let contacts: Vec<f64> = m
            .iter()
            .zip(accepted)
            .flat_map(|(m, (s, _))| {
                m.contacts[..self.measured[*s].bodies.len()]
                    .iter()
                    .map(|&c| f64::from(c))
            })
            .collect();
        let q: Vec<f32> = accepted
            .iter()
            .flat_map(|(_, st)| st[9..].iter().map(|&v| v as f32))
            .collect();
        let t = Instant::now();
        let lifted: Vec<usize> = accepted
            .iter()
            .take(LIFT_GRASPS)
            .enumerate()
            .collect::<Vec<_>>()
            .par_iter()
            .with_max_len(1)
            .map(|(g, (s, st))| {
                let seeds: Vec<u64> = (0..LIFT_ATTEMPTS).map(|a| (*g as u64) << 8 | a).collect();
                rollout_grasp(
                    &self.exec,
                    &self.syn,
                    &self.scenes[*s],
                    st,
                    *g as u64,
                    &self.rollout,
                    &seeds,
                    None,
                )
                .iter()
                .filter(|o| o.1.success)
                .count()
            })
            .collect();
        let attempts = lifted.len() * LIFT_ATTEMPTS as usize;
        if verbose {
            eprintln!(
                "lift check: {} of {attempts} attempts ({:.0} s)",
                lifted.iter().sum::<usize>(),
                t.elapsed().as_secs_f64()
            );
        }
        Quality {
            q1_mean: mean(&q1),
            q1_zero_fraction: q1.iter().filter(|&&v| v == 0.0).count() as f64
                / q1.len().max(1) as f64,
            pn_median_mm: median(&mut pn),
            div_deg: joint_diversity_deg(&q, self.judge.model.dofs.len()),
            contacts_per_object: mean(&contacts),
            lift_success: lifted.iter().sum::<usize>() as f64 / attempts.max(1) as f64,
            lift_attempts: attempts,
        }
    }
}
