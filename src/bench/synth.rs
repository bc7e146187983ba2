//! `multigrasp bench synth`: synthesis on both cores with the default schedule.
//!
//! - full-schedule rate (the headline): hand-steps per second of the yield run below, all
//!   7,500 steps of every proposal, as the `synthesize` stage pays them;
//! - throughput: 1,024 dual-object proposals (eight pairs of the default objects, 128 each)
//!   through their first 40 optimisation steps (the hand still 20-30 cm away, where
//!   bounding-sphere exits skip most penetration work): hand-steps per second;
//! - yield: a full run (7,500 steps, 6,000 of them MALA) on `--size` proposals (default
//!   256: the eight pairs, 32 each), judged by the default filter: the fraction accepted,
//!   the median penetration of the accepted, accepted grasps per CPU-hour;
//! - memory: the peak resident size while 8,192 proposals are optimised 20 steps (the
//!   high-water mark reset before that phase), and that peak above the process's size
//!   before it.

use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use super::{BenchOptions, Figure, median};
use crate::object::{CompileOptions, ObjectModel, default_objects, place};
use crate::scene::{HandSetup, Scene};
use crate::synth::{Criterion, Measures, SynthParams, Thresholds, synthesize_one};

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

    // Yield with the default schedule.
    let n = opts.size.unwrap_or(256) as usize;
    let jobs: Vec<(usize, u64)> = (0..n)
        .map(|i| (i % scenes.len(), 10_000 + i as u64))
        .collect();
    let t = Instant::now();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(Option<Criterion>, f64, f64)> = jobs
        .par_iter()
        .with_max_len(1)
        .map(|&(s, seed)| {
            let (p, _) = synthesize_one(&hand, &scenes[s], &params, seed);
            let k = scenes[s].bodies.len();
            let m = Measures::of(&p.terms, k);
            let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if opts.verbose && d.is_multiple_of(32) {
                eprintln!(
                    "yield run: {d}/{n} proposals ({:.0} s)",
                    t.elapsed().as_secs_f64()
                );
            }
            (Thresholds::default().judge(&m), m.pen_mm, m.fc_max)
        })
        .collect();
    let secs = t.elapsed().as_secs_f64();
    // The headline rate: hand-steps per second over the whole default schedule, from start
    // poses 20-30 cm away to contact, as the synthesize stage pays it.
    figures.insert(
        0,
        Figure::new(
            "synth",
            "full_schedule_hand_steps_per_s",
            (n * params.steps) as f64 / secs,
            "1/s",
        ),
    );
    let accepted: Vec<&(Option<Criterion>, f64, f64)> =
        results.iter().filter(|r| r.0.is_none()).collect();
    let yield_ = accepted.len() as f64 / n as f64;
    let mut pens: Vec<f64> = accepted.iter().map(|r| r.1).collect();
    figures.push(Figure::new("synth", "yield", yield_, "fraction"));
    figures.push(Figure::new(
        "synth",
        "yield_proposals",
        n as f64,
        "proposals",
    ));
    figures.push(Figure::new(
        "synth",
        "accepted_median_pen_mm",
        median(&mut pens),
        "mm",
    ));
    figures.push(Figure::new(
        "synth",
        "accepted_per_cpu_hour",
        accepted.len() as f64 / (secs * threads as f64) * 3600.0,
        "grasps/CPU-h",
    ));
    figures.push(Figure::new("synth", "yield_run_s", secs, "s"));
    let mut fails: std::collections::BTreeMap<&str, usize> = Default::default();
    for r in &results {
        if let Some(why) = r.0 {
            *fails.entry(why.name()).or_default() += 1;
        }
    }
    for (why, count) in fails {
        figures.push(Figure::new(
            "synth",
            &format!("rejected_{why}"),
            count as f64,
            "proposals",
        ));
    }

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
