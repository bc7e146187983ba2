//! `multigrasp bench rl`: the lifting environment and PPO on the bench pre-grasps.
//!
//! - tasks: the accepted pre-grasps of `bench sim` (eight pairs, 32 proposals), each
//!   reached once by the scripted reach and kept as the episodes' start;
//! - `--size` environments (default 512, the paper's count) cycling over the tasks, PPO
//!   with a horizon of 16 control steps (25 Hz, 8 MuJoCo steps of 5 ms each);
//! - control steps per second of environments + policy inference (the rollouts of at least
//!   7 iterations, two whole episodes: total steps over total time), and the update time
//!   (4 epochs x 4 minibatches, median), and the training loop's own rate (rollouts and
//!   updates); peak resident memory;
//!   environments reset after a diverging simulation (counted);
//! - both geometries on the same pre-grasps: the evaluation geometry of every rollout stage
//!   (each non-convex object in up to `sim.hull_pieces` = 8 convex pieces) and the training
//!   geometry a `train_policy` stage may choose with `sim = { hull_pieces = 1 }` (one convex
//!   hull per object; figures prefixed `train_geometry_`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::sim::{PreGrasps, pregrasps};
use super::synth::{peak_rss_mb, reset_peak_rss};
use super::{BenchOptions, Figure, median};
use crate::rl::{Env, Envs, LiftConfig, LiftEnv, LiftTask, Ppo, PpoConfig};
use crate::sim::{RolloutParams, rollout_setup};

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let setup = pregrasps(opts.verbose)?;
    let mut figures = Vec::new();
    for (prefix, pieces) in [("", setup.rp.sim.hull_pieces), ("train_geometry_", 1)] {
        let mut rp = setup.rp.clone();
        rp.sim.hull_pieces = pieces;
        if opts.verbose {
            eprintln!("geometry: up to {pieces} convex pieces per non-convex object");
        }
        figures.extend(measure(opts, &setup, &rp, prefix)?);
    }
    Ok(figures)
}

/// The environments and PPO on the pre-grasps compiled with `rp`'s physics; figure names
/// start with `prefix`.
fn measure(
    opts: &BenchOptions,
    setup: &PreGrasps,
    rp: &RolloutParams,
    prefix: &str,
) -> anyhow::Result<Vec<Figure>> {
    let PreGrasps {
        scenes,
        syn,
        exec,
        pre,
        ..
    } = setup;
    let fig = |metric: &str, value: f64, unit: &str| {
        Figure::new("rl", &format!("{prefix}{metric}"), value, unit)
    };
    let t = Instant::now();
    let tasks: Vec<LiftTask> = pre
        .par_iter()
        .filter_map(|(s, state)| {
            let scene = &scenes[*s];
            let (world, plan) = rollout_setup(exec, syn, scene, state, rp).ok()?;
            LiftTask::new(Arc::new(world), &plan, &rp.protocol, &scene.bodies).ok()
        })
        .collect();
    if tasks.is_empty() {
        anyhow::bail!("no pre-grasp could be reached without the simulation diverging");
    }
    if opts.verbose {
        eprintln!(
            "{} tasks (reached) in {:.1} s",
            tasks.len(),
            t.elapsed().as_secs_f64()
        );
    }
    let n = opts.size.unwrap_or(512) as usize;
    let tasks = Arc::new(tasks);
    let diverged = Arc::new(AtomicU64::new(0));
    // The baseline on the same tasks: a zero action is the scripted controller.
    let baseline: Vec<(f64, bool)> = (0..tasks.len())
        .into_par_iter()
        .map(|i| {
            let mut env = LiftEnv::new(tasks.clone(), LiftConfig::default(), diverged.clone());
            let mut obs = vec![0.0; env.obs_len()];
            env.reset_to(i, &mut obs);
            let zero = vec![0.0; env.act_len()];
            let mut ret = 0.0;
            loop {
                let out = env.step(&zero, &mut obs);
                ret += f64::from(out.reward);
                if out.done {
                    return (ret, out.success);
                }
            }
        })
        .collect();
    let scripted = baseline.iter().filter(|b| b.1).count() as f64 / baseline.len() as f64;
    if opts.verbose {
        eprintln!(
            "scripted (zero action) on the tasks: success {scripted:.3}, returns {:?}",
            baseline
                .iter()
                .map(|b| format!("{:.1}", b.0))
                .collect::<Vec<_>>()
        );
    }
    let _ = reset_peak_rss();
    let envs: Vec<LiftEnv> = (0..n)
        .map(|_| LiftEnv::new(tasks.clone(), LiftConfig::default(), diverged.clone()))
        .collect();
    // PPO's defaults are the lifting task's: horizon 16, exploration near the baseline (std
    // e^-1.6 = 0.2 of the residuals' range; e^-0.5 = 0.6, PPO's usual start, shakes the
    // objects out of the hand: returns fell from -7 to -100), scaled rewards.
    let cfg = PpoConfig::default();
    let mut ppo = Ppo::new(Envs::new(envs, 1), cfg);
    // Iterations see different phases of the 50-step episodes (the squeeze's contacts cost
    // more than the hold): the rate is taken over at least two whole episodes (7 iterations
    // of 16 steps), as total steps over total rollout time.
    let (mut rates, mut updates) = (Vec::new(), Vec::new());
    let (mut steps, mut rollout_s, mut update_s) = (0usize, 0.0f64, 0.0f64);
    for run in 0..opts.runs.max(7) {
        let it = ppo.iterate();
        let rate = (n * cfg.horizon) as f64 / it.rollout_s;
        steps += n * cfg.horizon;
        rollout_s += it.rollout_s;
        update_s += it.update_s;
        if opts.verbose {
            eprintln!(
                "iteration {}: {rate:.0} control steps/s, update {:.2} s, {} episodes ended, \
                 success {:.3}, mean return {:.2}",
                run + 1,
                it.update_s,
                it.episodes.len(),
                it.episodes.success_rate(),
                it.episodes.mean_return()
            );
        }
        rates.push(rate);
        updates.push(it.update_s);
    }
    let mut figures = vec![
        fig("tasks", tasks.len() as f64, "pre-grasps"),
        fig("environments", n as f64, "envs"),
        fig("scripted_success", scripted, "fraction"),
        fig("control_steps_per_s", steps as f64 / rollout_s, "1/s"),
        fig(
            "control_steps_per_s_median_iteration",
            median(&mut rates),
            "1/s",
        ),
        fig("update_s_per_iteration", median(&mut updates), "s"),
        // The whole loop as `train_policy` runs it: rollouts and updates.
        fig(
            "training_steps_per_s",
            steps as f64 / (rollout_s + update_s),
            "1/s",
        ),
        fig(
            "diverged_episodes",
            diverged.load(Ordering::Relaxed) as f64,
            "episodes",
        ),
    ];
    if let Some(mb) = peak_rss_mb() {
        figures.push(fig("peak_rss_mb", mb, "MB"));
    }
    Ok(figures)
}
