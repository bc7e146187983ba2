//! `multigrasp bench defaults`: the synthesis defaults against their alternatives, on the
//! same proposals (same scenes, same seeds, same start poses).
//!
//! Synthesis draws the same random numbers in every variant, so the start poses are equal
//! and the runs differ only by the settings.
//!
//! Variants: `default` (today's `SynthParams::default()`), `noise` (the Langevin noise
//! flipped: 0.5 step sizes when the default is 0, 0 otherwise), `torque` (the force-closure
//! torque convention flipped) and `previous` (the defaults before the fidelity issue: noise 0,
//! torques in metres, force-closure weight 1, penetration weight 100, contacts re-chosen every
//! 500 steps). Each runs `--size` proposals (default 256: the
//! eight pairs of `bench synth`, 32 each) through the full schedule, is judged by the default
//! filter, and its accepted grasps are measured as the `metrics` stage does (default
//! parameters): yield, mean Q1 (one contact per link) and its share of zeros, mean all-points
//! Q1, median PN, Div (mean per-joint standard deviation, degrees) and hand-steps/s.

use std::time::Instant;

use rayon::prelude::*;

use super::synth::{default_models, scenes};
use super::{BenchOptions, Figure, median};
use crate::energy::Weights;
use crate::metrics::{MetricsParams, grasp_metrics, joint_diversity_deg};
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

/// The variants compared, by name.
fn variants() -> Vec<(&'static str, SynthParams)> {
    let default = SynthParams::default();
    let mut noise = default.clone();
    noise.schedule.noise = if default.schedule.noise > 0.0 {
        0.0
    } else {
        0.5
    };
    let mut torque = default.clone();
    torque.fc_normalize_torque = !default.fc_normalize_torque;
    let mut previous = default.clone();
    previous.schedule.noise = 0.0;
    previous.fc_normalize_torque = false;
    previous.schedule.select_every = 500;
    previous.weights = Weights {
        fc: 1.0,
        pen: 100.0,
        ..default.weights
    };
    vec![
        ("default", default),
        ("noise", noise),
        ("torque", torque),
        ("previous", previous),
    ]
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models = default_models()?;
    let metrics = MetricsParams::default();
    let measured = scenes(&models, metrics.object_points)?;
    let judge_hand = metrics.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = opts.size.unwrap_or(256) as usize;
    let mut figures = Vec::new();
    for (name, params) in variants() {
        let synth_scenes = scenes(&models, params.object_points)?;
        let hand = params.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
        let jobs: Vec<(usize, u64)> = (0..n)
            .map(|i| (i % synth_scenes.len(), 10_000 + i as u64))
            .collect();
        let t = Instant::now();
        let states: Vec<(usize, Option<Vec<f64>>)> = jobs
            .par_iter()
            .with_max_len(1)
            .map(|&(s, seed)| {
                let (p, _) = synthesize_one(&hand, &synth_scenes[s], &params, seed);
                let m = Measures::of(&p.terms, synth_scenes[s].bodies.len());
                (
                    s,
                    Thresholds::default().judge(&m).is_none().then_some(p.state),
                )
            })
            .collect();
        let secs = t.elapsed().as_secs_f64();
        let accepted: Vec<(usize, Vec<f64>)> = states
            .into_iter()
            .filter_map(|(s, st)| st.map(|st| (s, st)))
            .collect();
        let quality: Vec<_> = accepted
            .par_iter()
            .map(|(s, st)| grasp_metrics(&judge_hand, &measured[*s], st, &metrics))
            .collect();
        let q1: Vec<f64> = quality.iter().filter_map(|m| m.q1).collect();
        let q1_all: Vec<f64> = quality.iter().filter_map(|m| m.q1_all).collect();
        let mut pen: Vec<f64> = quality.iter().map(|m| m.pen_mm).collect();
        let q: Vec<f32> = accepted
            .iter()
            .flat_map(|(_, st)| st[9..].iter().map(|&v| v as f32))
            .collect();
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let zeros = q1.iter().filter(|&&v| v == 0.0).count() as f64 / q1.len().max(1) as f64;
        let rate = (n * params.steps) as f64 / secs;
        if opts.verbose {
            eprintln!(
                "{name}: yield {:.3}, Q1 {:.4} ({:.0}% zeros), all-points Q1 {:.4}, PN {:.2} mm, \
                 {rate:.0} hand-steps/s",
                accepted.len() as f64 / n as f64,
                mean(&q1),
                zeros * 100.0,
                mean(&q1_all),
                median(&mut pen.clone()),
            );
        }
        let f = |metric: &str, value: f64, unit: &str| {
            Figure::new("defaults", &format!("{name}_{metric}"), value, unit)
        };
        figures.push(f("yield", accepted.len() as f64 / n as f64, "fraction"));
        figures.push(f("q1_mean", mean(&q1), "1"));
        figures.push(f("q1_zero_fraction", zeros, "fraction"));
        figures.push(f("q1_all_points_mean", mean(&q1_all), "1"));
        figures.push(f("pn_median_mm", median(&mut pen), "mm"));
        figures.push(f(
            "div_deg",
            joint_diversity_deg(&q, judge_hand.model.dofs.len()),
            "deg",
        ));
        figures.push(f("hand_steps_per_s", rate, "1/s"));
    }
    figures.push(Figure::new("defaults", "proposals", n as f64, "proposals"));
    Ok(figures)
}
