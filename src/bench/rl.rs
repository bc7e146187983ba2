//! `multigrasp bench rl`: the lifting environment and PPO on the bench pre-grasps.
//!
//! - tasks: the accepted pre-grasps of `bench sim` (eight pairs, 32 proposals), each
//!   reached once by the scripted reach and kept as the episodes' start;
//! - `--size` environments (default 512, the paper's count) cycling over the tasks, PPO
//!   with a horizon of 16 control steps (25 Hz, 8 MuJoCo steps of 5 ms each);
//! - per iteration: control steps per second of environments + policy inference (the
//!   rollout), and the update time (4 epochs x 4 minibatches); peak resident memory;
//!   environments reset after a diverging simulation (counted).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::sim::{PreGrasps, pregrasps};
use super::synth::{peak_rss_mb, reset_peak_rss};
use super::{BenchOptions, Figure, median};
use crate::rl::{Envs, LiftConfig, LiftEnv, LiftTask, Ppo, PpoConfig};
use crate::sim::rollout_setup;

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let PreGrasps {
        scenes,
        syn,
        exec,
        rp,
        pre,
    } = pregrasps(opts.verbose)?;
    let t = Instant::now();
    let tasks: Vec<LiftTask> = pre
        .par_iter()
        .filter_map(|(s, state)| {
            let scene = &scenes[*s];
            let (world, plan) = rollout_setup(&exec, &syn, scene, state, &rp).ok()?;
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
    let _ = reset_peak_rss();
    let envs: Vec<LiftEnv> = (0..n)
        .map(|_| LiftEnv::new(tasks.clone(), LiftConfig::default(), diverged.clone()))
        .collect();
    let cfg = PpoConfig {
        horizon: 16,
        ..PpoConfig::default()
    };
    let mut ppo = Ppo::new(Envs::new(envs, 1), cfg);
    let (mut rates, mut updates) = (Vec::new(), Vec::new());
    for run in 0..opts.runs.max(1) {
        let it = ppo.iterate();
        let rate = (n * cfg.horizon) as f64 / it.rollout_s;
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
        Figure::new("rl", "tasks", tasks.len() as f64, "pre-grasps"),
        Figure::new("rl", "environments", n as f64, "envs"),
        Figure::new("rl", "control_steps_per_s", median(&mut rates), "1/s"),
        Figure::new("rl", "update_s_per_iteration", median(&mut updates), "s"),
        Figure::new(
            "rl",
            "diverged_episodes",
            diverged.load(Ordering::Relaxed) as f64,
            "episodes",
        ),
    ];
    if let Some(mb) = peak_rss_mb() {
        figures.push(Figure::new("rl", "peak_rss_mb", mb, "MB"));
    }
    Ok(figures)
}
