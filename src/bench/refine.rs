//! `multigrasp bench refine`: grasp refinement (Eq. 3) on both cores, and what it does.
//!
//! Accepted grasps come from a full-schedule synthesis of 8 proposals for each of the first
//! four pairs of `bench synth` (default filter). `--size` perturbed copies of them (default
//! 256: each accepted grasp in turn, 5 mm and 3 degrees in random directions, as the `perturb`
//! stage does) are refined with the default settings; the figures are the time for the batch,
//! grasps/s, and, measured as the `metrics` stage does, the median penetration (PN), the share
//! of grasps touching every object with at least two links and the mean Q1 of the perturbed
//! and the refined grasps (and the share with two links within 2 mm of every object); the
//! mean keypoint displacement refinement gives the unperturbed accepted grasps; the share
//! holding every object with two links that touch it without sinking in more than 1 mm
//! (`*_touching_fraction`); and the same
//! with tau starting at 5 mm instead of the paper's 2 mm (`tau5_*`) and without the contact
//! term (`pen_only_*`).

use std::time::Instant;

use rayon::prelude::*;

use super::synth::{default_models, scenes};
use super::{BenchOptions, Figure, median};
use crate::math::Rng;
use crate::metrics::{GraspMetrics, MetricsParams, grasp_geometry, grasp_metrics};
use crate::refine::{Perturbation, RefineOptions, perturb, refine};
use crate::scene::Within;
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

/// Median PN, share holding every object with two or more links, mean Q1.
fn quality(m: &[GraspMetrics]) -> (f64, f64, f64) {
    let mut pn: Vec<f64> = m.iter().map(|g| g.pen_mm).collect();
    let held = m.iter().filter(|g| g.ratio >= 1.0).count() as f64 / m.len().max(1) as f64;
    let q1 = m.iter().map(|g| g.q1.unwrap_or(0.0)).sum::<f64>() / m.len().max(1) as f64;
    (median(&mut pn), held, q1)
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models = default_models()?;
    let synth = SynthParams::default();
    let hand = synth.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let metrics = MetricsParams::default();
    let judge = metrics.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let all = scenes(&models, synth.object_points)?;
    let measured_all = scenes(&models, metrics.object_points)?;
    let (pairs, per_pair) = (4usize, 8usize);
    if opts.verbose {
        eprintln!(
            "synthesizing {} proposals (full schedule) ...",
            pairs * per_pair
        );
    }
    let jobs: Vec<(usize, u64)> = (0..pairs)
        .flat_map(|p| (0..per_pair as u64).map(move |k| (p, 7000 + 100 * p as u64 + k)))
        .collect();
    let accepted: Vec<(usize, Vec<f64>)> = jobs
        .par_iter()
        .with_max_len(1)
        .filter_map(|&(p, seed)| {
            let (prop, _) = synthesize_one(&hand, &all[p], &synth, seed);
            let m = Measures::of(&prop.terms, all[p].bodies.len());
            Thresholds::default()
                .judge(&m)
                .is_none()
                .then_some((p, prop.state))
        })
        .collect();
    anyhow::ensure!(!accepted.is_empty(), "no proposal was accepted");
    let n = opts.size.unwrap_or(256) as usize;
    let by = Perturbation::default();
    let limits: Vec<(f64, f64)> = hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let perturbed: Vec<(usize, Vec<f64>)> = (0..n)
        .map(|i| {
            let (p, s) = &accepted[i % accepted.len()];
            (
                *p,
                perturb(s, &by, &limits, &mut Rng::new(90_000 + i as u64)),
            )
        })
        .collect();
    let ropts = RefineOptions::default();
    // The paper's tau (2 -> 1 mm) against a wider start (5 -> 1 mm).
    let wide = RefineOptions {
        tau_start_mm: 5.0,
        ..ropts
    };
    let run_with = |o: &RefineOptions, batch: &[(usize, Vec<f64>)]| -> Vec<Vec<f64>> {
        batch
            .par_iter()
            .with_max_len(1)
            .map(|(p, s)| refine(&hand, &all[*p], s, o).state)
            .collect()
    };
    let run = |batch: &[(usize, Vec<f64>)]| run_with(&ropts, batch);
    let mut times = Vec::new();
    let mut refined = Vec::new();
    for r in 0..opts.runs.max(1) {
        let t = Instant::now();
        refined = run(&perturbed);
        let s = t.elapsed().as_secs_f64();
        if opts.verbose {
            eprintln!("run {}: {n} grasps refined in {s:.2} s", r + 1);
        }
        times.push(s);
    }
    let tight = MetricsParams {
        contact_threshold_mm: 2.0,
        all_points_q1: false,
        ..MetricsParams::default()
    };
    let measure_with = |mp: &MetricsParams,
                        states: &mut dyn Iterator<Item = (usize, &Vec<f64>)>|
     -> Vec<GraspMetrics> {
        states
            .map(|(p, s)| grasp_metrics(&judge, &measured_all[p], s, mp))
            .collect()
    };
    let measure =
        |states: &mut dyn Iterator<Item = (usize, &Vec<f64>)>| measure_with(&metrics, states);
    let held_2mm = |states: &mut dyn Iterator<Item = (usize, &Vec<f64>)>| {
        quality(&measure_with(&tight, states)).1
    };
    let tight_before = held_2mm(&mut perturbed.iter().map(|(p, s)| (*p, s)));
    let tight_after = held_2mm(&mut perturbed.iter().zip(&refined).map(|((p, _), s)| (*p, s)));
    let tight_original = held_2mm(&mut accepted.iter().map(|(p, s)| (*p, s)));
    let original = quality(&measure(&mut accepted.iter().map(|(p, s)| (*p, s))));
    let before = quality(&measure(&mut perturbed.iter().map(|(p, s)| (*p, s))));
    let after = quality(&measure(
        &mut perturbed.iter().zip(&refined).map(|((p, _), s)| (*p, s)),
    ));
    let shift_of = |moved: &[Vec<f64>]| {
        accepted
            .iter()
            .zip(moved)
            .map(|((_, a), b)| hand.keypoint_shift(a, b))
            .sum::<f64>()
            / accepted.len() as f64
    };
    let shift = shift_of(&run(&accepted));
    let wide_refined = run_with(&wide, &perturbed);
    let wide_after = quality(&measure(
        &mut perturbed
            .iter()
            .zip(&wide_refined)
            .map(|((p, _), s)| (*p, s)),
    ));
    let wide_tight = held_2mm(
        &mut perturbed
            .iter()
            .zip(&wide_refined)
            .map(|((p, _), s)| (*p, s)),
    );
    let wide_shift = shift_of(&run_with(&wide, &accepted));
    // Penetration alone (no contact term), for what the contact term does.
    let pen_only = RefineOptions {
        contact_weight: 0.0,
        ..ropts
    };
    let pen_only_states = run_with(&pen_only, &perturbed);
    let pen_only_after = quality(&measure(
        &mut perturbed
            .iter()
            .zip(&pen_only_states)
            .map(|((p, _), s)| (*p, s)),
    ));
    // The share holding every object with two links that touch it without sinking in more
    // than 1 mm (-1 mm <= d <= 5 mm): contacts the perturbation cannot fake by penetration.
    let touching = |states: &mut dyn Iterator<Item = (usize, &Vec<f64>)>| -> f64 {
        let mut n = 0usize;
        let mut held = 0usize;
        for (p, s) in states {
            let scene = &measured_all[p];
            let mut ws = judge.model.workspace();
            judge.model.forward(s, &mut ws);
            let g = grasp_geometry(&judge, scene, &ws, 0.005, Within::NearestPerLink);
            held += usize::from(g.holds_touching(scene.bodies.len(), 2, 0.001));
            n += 1;
        }
        held as f64 / n.max(1) as f64
    };
    let touch_original = touching(&mut accepted.iter().map(|(p, s)| (*p, s)));
    let touch_before = touching(&mut perturbed.iter().map(|(p, s)| (*p, s)));
    let touch_after = touching(&mut perturbed.iter().zip(&refined).map(|((p, _), s)| (*p, s)));
    let touch_pen_only = touching(
        &mut perturbed
            .iter()
            .zip(&pen_only_states)
            .map(|((p, _), s)| (*p, s)),
    );
    let t = median(&mut times);
    let b = "refine";
    Ok(vec![
        Figure::new(b, "seconds", t, "s"),
        Figure::new(b, "grasps_per_s", n as f64 / t, "1/s"),
        Figure::new(b, "grasps", n as f64, "grasps"),
        Figure::new(b, "accepted_parents", accepted.len() as f64, "grasps"),
        Figure::new(b, "original_median_pn_mm", original.0, "mm"),
        Figure::new(b, "original_held_fraction", original.1, "fraction"),
        Figure::new(b, "original_mean_q1", original.2, "Q1"),
        Figure::new(b, "perturbed_median_pn_mm", before.0, "mm"),
        Figure::new(b, "perturbed_held_fraction", before.1, "fraction"),
        Figure::new(b, "perturbed_mean_q1", before.2, "Q1"),
        Figure::new(b, "refined_median_pn_mm", after.0, "mm"),
        Figure::new(b, "refined_held_fraction", after.1, "fraction"),
        Figure::new(b, "refined_mean_q1", after.2, "Q1"),
        Figure::new(b, "original_held_2mm_fraction", tight_original, "fraction"),
        Figure::new(b, "perturbed_held_2mm_fraction", tight_before, "fraction"),
        Figure::new(b, "refined_held_2mm_fraction", tight_after, "fraction"),
        Figure::new(b, "original_touching_fraction", touch_original, "fraction"),
        Figure::new(b, "perturbed_touching_fraction", touch_before, "fraction"),
        Figure::new(b, "refined_touching_fraction", touch_after, "fraction"),
        Figure::new(b, "unperturbed_keypoint_shift_mm", shift * 1000.0, "mm"),
        Figure::new(b, "tau5_refined_median_pn_mm", wide_after.0, "mm"),
        Figure::new(b, "tau5_refined_held_fraction", wide_after.1, "fraction"),
        Figure::new(b, "tau5_refined_held_2mm_fraction", wide_tight, "fraction"),
        Figure::new(b, "tau5_refined_mean_q1", wide_after.2, "Q1"),
        Figure::new(
            b,
            "tau5_unperturbed_keypoint_shift_mm",
            wide_shift * 1000.0,
            "mm",
        ),
        Figure::new(b, "pen_only_refined_median_pn_mm", pen_only_after.0, "mm"),
        Figure::new(
            b,
            "pen_only_refined_held_fraction",
            pen_only_after.1,
            "fraction",
        ),
        Figure::new(b, "pen_only_refined_mean_q1", pen_only_after.2, "Q1"),
        Figure::new(
            b,
            "pen_only_refined_touching_fraction",
            touch_pen_only,
            "fraction",
        ),
        Figure::new(b, "threads", rayon::current_num_threads() as f64, "threads"),
    ])
}
