//! `multigrasp bench metrics`, on one thread:
//!
//! - the metrics stage's per-grasp work (forward kinematics, contacts, penetration in both
//!   directions, Q1; with and without the all-points Q1) on real grasps: 64 proposals
//!   synthesized with the default schedule on the eight pairs of `bench synth` (on both
//!   cores, not timed), the accepted ones measured;
//! - Q1 alone of two-object grasps with 4 contacts per object and 8-edge friction pyramids
//!   (64 wrenches per grasp, two 6-D hulls). Contacts are surface samples of the cube and the
//!   cylinder chosen in opposing pairs (so that most sets are in force closure and the hull
//!   search runs to its end).

use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;
use rayon::prelude::*;

use super::synth::{default_models, scenes};
use super::{BenchOptions, Figure, median};
use crate::math::Rng;
use crate::metrics::{Contact, MetricsParams, grasp_metrics, q1};
use crate::object::{CompileOptions, default_objects};
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let mut figures = stage_work(opts)?;
    figures.extend(q1_alone(opts)?);
    Ok(figures)
}

/// The metrics stage's per-grasp work on synthesized grasps.
fn stage_work(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models = default_models()?;
    let synth = SynthParams::default();
    let synth_scenes = scenes(&models, synth.object_points)?;
    let hand = synth.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    if opts.verbose {
        eprintln!("synthesizing 64 proposals (default schedule, both cores)...");
    }
    let grasps: Vec<(usize, Vec<f64>)> = (0..64usize)
        .into_par_iter()
        .with_max_len(1)
        .filter_map(|i| {
            let s = i % synth_scenes.len();
            let (p, _) = synthesize_one(&hand, &synth_scenes[s], &synth, 20_000 + i as u64);
            let m = Measures::of(&p.terms, synth_scenes[s].bodies.len());
            Thresholds::default()
                .judge(&m)
                .is_none()
                .then_some((s, p.state))
        })
        .collect();
    anyhow::ensure!(!grasps.is_empty(), "no proposal was accepted");
    let all = MetricsParams::default();
    let measured = scenes(&models, all.object_points)?;
    let judge = all.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let per_link = MetricsParams {
        all_points_q1: false,
        ..all.clone()
    };
    let mut figures = Vec::new();
    for (name, p) in [("per_link", &per_link), ("with_all_points", &all)] {
        let mut rates = Vec::new();
        for _ in 0..opts.runs.max(1) {
            let t = Instant::now();
            for (s, state) in &grasps {
                std::hint::black_box(grasp_metrics(&judge, &measured[*s], state, p));
            }
            rates.push(grasps.len() as f64 / t.elapsed().as_secs_f64());
        }
        let rate = median(&mut rates);
        if opts.verbose {
            eprintln!("stage work, {name}: {rate:.0} grasps/s");
        }
        figures.push(Figure::new(
            "metrics",
            &format!("stage_grasps_per_s_{name}"),
            rate,
            "1/s",
        ));
    }
    figures.push(Figure::new(
        "metrics",
        "stage_grasps_measured",
        grasps.len() as f64,
        "grasps",
    ));
    Ok(figures)
}

/// Q1 alone on hand-picked contact sets.
fn q1_alone(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models: Vec<_> = default_objects()
        .into_iter()
        .filter(|d| d.name == "cube" || d.name == "cylinder")
        .map(|d| d.compile(Path::new("."), &CompileOptions::default()))
        .collect::<Result<_, _>>()?;
    let n = opts.size.unwrap_or(2000) as usize;
    let mut rng = Rng::new(7);
    // Contact sets: two opposing pairs per object (along two random directions).
    let grasps: Vec<Vec<Vec<Contact>>> = (0..n)
        .map(|_| {
            models
                .iter()
                .map(|m| {
                    let mut cs = Vec::with_capacity(4);
                    for _ in 0..2 {
                        let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                        let hi = m
                            .surface
                            .iter()
                            .max_by(|a, b| a.1.dot(&d).total_cmp(&b.1.dot(&d)))
                            .expect("samples");
                        let lo = m
                            .surface
                            .iter()
                            .min_by(|a, b| a.1.dot(&d).total_cmp(&b.1.dot(&d)))
                            .expect("samples");
                        cs.push(Contact {
                            pos: hi.0,
                            normal: hi.1,
                        });
                        cs.push(Contact {
                            pos: lo.0,
                            normal: lo.1,
                        });
                    }
                    cs
                })
                .collect()
        })
        .collect();
    let mut rates = Vec::new();
    let mut positive = 0;
    for run in 0..opts.runs.max(1) {
        let t = Instant::now();
        positive = 0;
        for g in &grasps {
            let q = g
                .iter()
                .zip(&models)
                .map(|(cs, m)| q1(cs, &m.centre, m.radius, 0.5, 8))
                .fold(f64::INFINITY, f64::min);
            if q > 0.0 {
                positive += 1;
            }
            std::hint::black_box(q);
        }
        let rate = n as f64 / t.elapsed().as_secs_f64();
        if opts.verbose {
            eprintln!("run {}: {rate:.0} grasps/s", run + 1);
        }
        rates.push(rate);
    }
    Ok(vec![
        Figure::new("metrics", "q1_grasps_per_s", median(&mut rates), "1/s"),
        Figure::new("metrics", "objects_per_grasp", 2.0, "objects"),
        Figure::new("metrics", "contacts_per_object", 4.0, "contacts"),
        Figure::new("metrics", "cone_edges", 8.0, "edges"),
        Figure::new(
            "metrics",
            "force_closure_fraction",
            positive as f64 / n as f64,
            "fraction",
        ),
        Figure::new("metrics", "threads", 1.0, "threads"),
    ])
}
