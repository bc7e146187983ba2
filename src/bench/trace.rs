//! `multigrasp bench synth-trace` (an experiment, not a figure): per proposal of the bench
//! pairs, the energy and the filter's measures at checkpoint steps and at the end, with the
//! final grasp's Q1 when accepted, as JSON lines in `--dir` (default: the temp directory),
//! for choosing early-stopping rules and schedules. Settings from the environment:
//! MG_STEPS, MG_MALA, MG_SCALE (schedule periods and select_every scaled by it), MG_STOP
//! (`step:energy,...`, the early-stopping checkpoints; empty: none), MG_SEED (first seed,
//! 10,000); each unset: the synthesis defaults.

use std::io::Write;
use std::time::Instant;

use rayon::prelude::*;

use super::synth::{default_models, scenes};
use super::{BenchOptions, Figure};
use crate::metrics::{MetricsParams, grasp_metrics};
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

fn env(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models = default_models()?;
    let mut params = SynthParams::default();
    params.steps = env("MG_STEPS", params.steps as f64) as usize;
    params.mala_steps = env("MG_MALA", params.mala_steps as f64) as usize;
    let scale = env("MG_SCALE", 1.0);
    let sc = &mut params.schedule;
    let scaled = |v: usize| ((v as f64 * scale).round() as usize).max(1);
    sc.step_period = scaled(sc.step_period);
    sc.temp_period = scaled(sc.temp_period);
    sc.select_every = scaled(sc.select_every);
    if let Ok(stops) = std::env::var("MG_STOP") {
        sc.stop_above = stops
            .split(',')
            .filter_map(|p| {
                let (a, b) = p.split_once(':')?;
                Some((a.parse().ok()?, b.parse().ok()?))
            })
            .collect();
    }
    let metrics = MetricsParams::default();
    let synth_scenes = scenes(&models, params.object_points)?;
    let measured = scenes(&models, metrics.object_points)?;
    let hand = params.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let judge = metrics.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = opts.size.unwrap_or(256) as usize;
    let t = Instant::now();
    let rows: Vec<serde_json::Value> = (0..n)
        .into_par_iter()
        .with_max_len(1)
        .map(|i| {
            let s = i % synth_scenes.len();
            let t0 = Instant::now();
            let seed = env("MG_SEED", 10_000.0) as u64 + i as u64;
            let (p, _) = synthesize_one(&hand, &synth_scenes[s], &params, seed);
            let secs = t0.elapsed().as_secs_f64();
            let m = Measures::of(&p.terms, synth_scenes[s].bodies.len());
            let verdict = Thresholds::default().judge(&m);
            let q1 = verdict
                .is_none()
                .then(|| grasp_metrics(&judge, &measured[s], &p.state, &metrics).q1)
                .flatten();
            let energy: Vec<f32> = p.trace.iter().map(|e| e.0).collect();
            serde_json::json!({
                "i": i, "scene": s, "secs": secs,
                "accepted": verdict.is_none(),
                "reason": verdict.map(|v| v.name()),
                "fc_max": m.fc_max, "pen_mm": m.pen_mm, "contact_mm": m.contact_mm,
                "q1": q1, "total": p.terms.total, "steps": p.steps, "stopped": p.stopped,
                "energy": energy.iter().step_by(50).collect::<Vec<_>>(),
            })
        })
        .collect();
    let dir = opts.dir.clone().unwrap_or_else(std::env::temp_dir);
    let path = dir.join("synth-trace.jsonl");
    let mut f = std::fs::File::create(&path)?;
    for r in &rows {
        writeln!(f, "{r}")?;
    }
    eprintln!(
        "wrote {} ({n} proposals, {:.1} s)",
        path.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(vec![Figure::new(
        "synth-trace",
        "seconds",
        t.elapsed().as_secs_f64(),
        "s",
    )])
}
