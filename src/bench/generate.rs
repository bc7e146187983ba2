//! `multigrasp bench generate`: the diffusion generator on both cores.
//!
//! The model is the `train_generator` default (width 96, 3 blocks, 32 tokens per object,
//! T = 100). Training data: the eight pair placements of `bench synth`, 64 hand poses each
//! (random wrist positions 8-16 cm above the objects' centre, palm down within 0.6 rad,
//! joints uniform in their limits) as keypoints: kinematically consistent, so IK on the
//! samples behaves as on a trained model's. Figures:
//!
//! - training: seconds per step and samples/s at batch 64 (8 placements x 8 grasps, two
//!   objects each), medians over `--runs` timed steps after warm-up; the bench trains
//!   `--size` steps (default 150) so the sampled keypoints are near the poses; the same for
//!   `pipelines/generator.toml`'s model (width 128, 4 blocks: `*_w128l4`), `--runs` timed
//!   steps after two of warm-up;
//! - generation of 256 grasps for one dual-object placement: sampling (25 strided steps,
//!   the `generate` default), keypoint IK, refinement (Eq. 3: the paper's settings, the
//!   `generate` default, and [`RefineOptions::wide`], what `pipelines/generator.toml` uses),
//!   and the totals with each, medians over `--runs`; the mean IK keypoint error of the
//!   samples;
//! - peak resident memory after generating (reset first, where the kernel allows) and after
//!   training.

use std::time::Instant;

use nalgebra::UnitQuaternion;
use rayon::prelude::*;

use super::synth::{default_models, peak_rss_mb, reset_peak_rss, scenes};
use super::{BenchOptions, Figure, median};
use crate::generate::{
    Diffusion, Example, Generator, ModelConfig, NetConfig, Normalisation, SampleOptions,
    TrainOptions, TrainSet, Trainer, condition, keypoint_stats, scene_clouds,
};
use crate::hand::matrix_to_rot6d;
use crate::ik::Solver;
use crate::math::Rng;
use crate::refine::{RefineOptions, refine};
use crate::synth::SynthParams;

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let runs = opts.runs.max(1);
    let models = default_models()?;
    let all = scenes(&models, 512)?;
    let hand = SynthParams::default()
        .hand_setup()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Poses and their keypoints per placement.
    let mut rng = Rng::new(31);
    let mut grasps: Vec<(usize, Vec<f32>)> = Vec::new();
    let mut ws = hand.model.workspace();
    for (p, scene) in all.iter().enumerate() {
        let c = scene.mean_centre();
        for _ in 0..64 {
            let mut s = hand.model.zero_state();
            s[0] = c.x + rng.range(-0.03, 0.03);
            s[1] = c.y + rng.range(-0.03, 0.03);
            s[2] = c.z + rng.range(0.08, 0.16);
            let q = UnitQuaternion::from_euler_angles(
                std::f64::consts::PI + rng.range(-0.6, 0.6),
                rng.range(-0.6, 0.6),
                rng.range(-3.1, 3.1),
            );
            s[3..9].copy_from_slice(&matrix_to_rot6d(q.to_rotation_matrix().matrix()));
            for (v, d) in s[9..].iter_mut().zip(&hand.model.dofs) {
                *v = rng.range(d.lower, d.upper);
            }
            hand.model.forward(&s, &mut ws);
            let mut x = vec![[0.0; 3]; hand.keypoints.len()];
            ws.transform(&hand.keypoints, &mut x);
            grasps.push((p, x.into_iter().flatten().map(|v| v as f32).collect()));
        }
    }
    let st = keypoint_stats(grasps.iter().map(|(_, g)| g.as_slice()));
    let mean: Vec<f32> = st.mean.iter().map(|v| *v as f32).collect();
    let std: Vec<f32> = st.std.iter().map(|v| *v as f32).collect();
    let norm = Normalisation::keypoints(&mean, &std);
    let net = NetConfig::default();
    let conds: Vec<_> = (0..all.len())
        .map(|i| condition(&scene_clouds(&all[i]), &norm, &net.grouping()))
        .collect();
    let examples: Vec<Example> = grasps
        .iter()
        .enumerate()
        .map(|(i, (p, g))| Example {
            grasp_id: i as u64,
            placement: *p,
            x0: norm.encode(g),
        })
        .collect();
    let set = TrainSet::new(conds.clone(), examples);
    let cfg = ModelConfig {
        net,
        diffusion: Diffusion::default(),
        norm,
        points_per_object: 512,
        hand: hand.model.name.clone(),
        hand_hash: hand.model.content_hash(),
        seed: 5,
    }
    .fitted(&set);
    let steps = opts.size.unwrap_or(150) as usize;
    let topts = TrainOptions {
        steps: steps.max(runs + 2),
        ..TrainOptions::default()
    };
    let mut figures = Vec::new();
    let _ = reset_peak_rss();
    let mut trainer = Trainer::new(&set, cfg.clone(), topts, None)?;
    let mut times = Vec::new();
    let mut last = 0.0;
    while !trainer.done() {
        let t0 = Instant::now();
        let r = trainer.step()?;
        times.push(t0.elapsed().as_secs_f64());
        last = r.loss;
        if opts.verbose && r.step % 25 == 0 {
            eprintln!("step {} loss {:.4}", r.step, r.loss);
        }
    }
    let batch = (topts.placements_per_batch * topts.grasps_per_placement) as f64;
    let mut timed: Vec<f64> = times[2..].to_vec();
    let step_s = median(&mut timed);
    figures.push(Figure::new("generate", "train_step_b64_s", step_s, "s"));
    figures.push(Figure::new(
        "generate",
        "train_samples_per_s",
        batch / step_s,
        "samples/s",
    ));
    figures.push(Figure::new(
        "generate",
        "train_final_loss",
        f64::from(last),
        "mse",
    ));
    if let Some(mb) = peak_rss_mb() {
        figures.push(Figure::new("generate", "train_peak_rss_mb", mb, "MB"));
    }
    // generator.toml's model (width 128, 4 blocks, learning rate 3e-3): step time only.
    let big = ModelConfig {
        net: NetConfig {
            width: 128,
            layers: 4,
            ..cfg.net
        },
        ..cfg.clone()
    };
    let big_opts = TrainOptions {
        steps: runs + 2,
        lr: 3e-3,
        ..TrainOptions::default()
    };
    let mut big_trainer = Trainer::new(&set, big, big_opts, None)?;
    let mut big_times = Vec::new();
    while !big_trainer.done() {
        let t0 = Instant::now();
        big_trainer.step()?;
        big_times.push(t0.elapsed().as_secs_f64());
    }
    let big_step_s = median(&mut big_times[2..].to_vec());
    figures.push(Figure::new(
        "generate",
        "train_step_b64_w128l4_s",
        big_step_s,
        "s",
    ));
    figures.push(Figure::new(
        "generate",
        "train_samples_per_s_w128l4",
        batch / big_step_s,
        "samples/s",
    ));
    let generator = Generator::from_trained(trainer.into_model(), cfg);
    let sample = SampleOptions::default();
    let solver = Solver::new(&hand.model, &hand.keypoints, Default::default());
    let (paper, wide) = (RefineOptions::default(), RefineOptions::wide());
    let (mut ts, mut ti, mut tr, mut tt, mut ik_mm) = (vec![], vec![], vec![], vec![], vec![]);
    let (mut trw, mut ttw) = (vec![], vec![]);
    let _ = reset_peak_rss();
    for r in 0..runs {
        let t0 = Instant::now();
        let samples = generator.sample(&conds[1], 256, 100 + r as u64, &sample);
        let t1 = Instant::now();
        let targets: Vec<Vec<f64>> = samples
            .iter()
            .map(|s| s.iter().map(|v| f64::from(*v)).collect())
            .collect();
        let sol = solver.solve_batch(&targets);
        let t2 = Instant::now();
        let refined = |ropts: &RefineOptions| -> Vec<Vec<f64>> {
            sol.par_iter()
                .with_max_len(1)
                .map(|s| refine(&hand, &all[1], &s.state, ropts).state)
                .collect()
        };
        anyhow::ensure!(refined(&paper).len() == 256, "256 grasps");
        let t3 = Instant::now();
        anyhow::ensure!(refined(&wide).len() == 256, "256 grasps");
        let t4 = Instant::now();
        ts.push((t1 - t0).as_secs_f64());
        ti.push((t2 - t1).as_secs_f64());
        tr.push((t3 - t2).as_secs_f64());
        tt.push((t3 - t0).as_secs_f64());
        trw.push((t4 - t3).as_secs_f64());
        ttw.push(((t2 - t0) + (t4 - t3)).as_secs_f64());
        ik_mm.push(sol.iter().map(|s| s.mean_error_m).sum::<f64>() / sol.len() as f64 * 1e3);
    }
    for (metric, v) in [
        ("generate_256_sample_s", &mut ts),
        ("generate_256_ik_s", &mut ti),
        ("generate_256_refine_s", &mut tr),
        ("generate_256_total_s", &mut tt),
        ("generate_256_refine_wide_s", &mut trw),
        ("generate_256_total_wide_s", &mut ttw),
    ] {
        figures.push(Figure::new("generate", metric, median(v), "s"));
    }
    figures.push(Figure::new(
        "generate",
        "ik_mean_error_mm",
        median(&mut ik_mm),
        "mm",
    ));
    if let Some(mb) = peak_rss_mb() {
        figures.push(Figure::new(
            "generate",
            "generate_256_peak_rss_mb",
            mb,
            "MB",
        ));
    }
    Ok(figures)
}
