//! `multigrasp bench sim`: MuJoCo rollouts of synthesized dual-object pre-grasps.
//!
//! - pre-grasps: 32 proposals (the eight pairs of `bench synth`, four each) through the
//!   default synthesis schedule; those the default filter accepts are rolled out (when none
//!   is, the benchmark stops with an error rather than time rejected grasps);
//! - speed per core: simulation steps per second of the hand with two objects at the default
//!   200 Hz, one thread, timing only the stepping (one rollout per pre-grasp, scripted
//!   controller);
//! - protocol: `--size` grasps (default 512, the paper's protocol; the pre-grasps cycled)
//!   x 5 attempts on all cores, planning and scene compilation included: wall time, the
//!   success rate of the attempts and the end-to-end steps per second.

use std::time::Instant;

use rayon::prelude::*;

use super::synth::scenes;
use super::{BenchOptions, Figure, median};
use crate::sim::{RolloutParams, World, plan, rollout_grasp, scene_xml, simulate};
use crate::synth::{Measures, SynthParams, Thresholds, synthesize_one};

/// What the rollout benchmarks start from: the bench scenes, the hands, the rollout
/// parameters and the accepted pre-grasps (scene index, state).
pub(super) struct PreGrasps {
    pub scenes: Vec<crate::scene::Scene>,
    pub syn: std::sync::Arc<crate::scene::HandSetup>,
    pub exec: crate::hand::HandModel,
    pub rp: RolloutParams,
    pub pre: Vec<(usize, Vec<f64>)>,
}

/// Synthesizes 32 proposals (the eight bench pairs, four each) and keeps those the default
/// filter accepts; an error when none is.
pub(super) fn pregrasps(verbose: bool) -> anyhow::Result<PreGrasps> {
    let sp = SynthParams::default();
    let models = super::synth::default_models()?;
    let scenes = scenes(&models, sp.object_points)?;
    let syn = sp.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    let rp = RolloutParams::default();
    let exec = rp
        .execution_hand(&syn.model)
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let t = Instant::now();
    let proposals: Vec<(usize, Vec<f64>, bool)> = (0..32usize)
        .into_par_iter()
        .with_max_len(1)
        .map(|i| {
            let s = i % scenes.len();
            let (p, _) = synthesize_one(&syn, &scenes[s], &sp, 70_000 + i as u64);
            let k = scenes[s].bodies.len();
            let m = Measures::of(&p.terms, k);
            (s, p.state, Thresholds::default().judge(&m).is_none())
        })
        .collect();
    let accepted = proposals.iter().filter(|p| p.2).count();
    if accepted == 0 {
        anyhow::bail!(
            "none of the 32 synthesized proposals passed the default filter: there are no \
             accepted pre-grasps to roll out (the benchmark refuses to time rejected ones)"
        );
    }
    let pre: Vec<(usize, Vec<f64>)> = proposals
        .into_iter()
        .filter(|p| p.2)
        .map(|p| (p.0, p.1))
        .collect();
    if verbose {
        eprintln!(
            "{} pre-grasps ({accepted} of 32 accepted) in {:.1} s",
            pre.len(),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(PreGrasps {
        scenes,
        syn,
        exec,
        rp,
        pre,
    })
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let threads = rayon::current_num_threads();
    let PreGrasps {
        scenes,
        syn,
        exec,
        rp,
        pre,
    } = pregrasps(opts.verbose)?;
    let mut figures = vec![Figure::new("sim", "pre_grasps", pre.len() as f64, "grasps")];

    // Steps per second on one thread: the stepping only.
    let worlds: Vec<_> = pre
        .iter()
        .map(|(s, state)| {
            let pl = plan(&exec, &syn, &scenes[*s], state, &rp.plan, &rp.protocol);
            let objects = &scenes[*s].bodies;
            let xml = scene_xml(&exec, &pl.rotation, objects, &rp.sim);
            World::new(&xml, &exec, objects.len()).map(|w| (w, pl))
        })
        .collect::<Result<_, _>>()?;
    let mut rates = Vec::new();
    for run in 0..opts.runs.max(1) {
        let mut steps = 0usize;
        let mut secs = 0.0;
        for (w, pl) in &worlds {
            let mut ctrl = pl.controller.clone();
            let t = Instant::now();
            steps += simulate(w, &pl.start, &rp.protocol, &mut ctrl).steps;
            secs += t.elapsed().as_secs_f64();
        }
        let rate = steps as f64 / secs;
        if opts.verbose {
            eprintln!("one thread, run {}: {rate:.0} steps/s", run + 1);
        }
        rates.push(rate);
    }
    figures.push(Figure::new(
        "sim",
        "steps_per_s_per_core",
        median(&mut rates),
        "1/s",
    ));
    figures.push(Figure::new("sim", "timestep", rp.sim.timestep, "s"));

    // The protocol: grasps x attempts on all cores.
    let n = opts.size.unwrap_or(512) as usize;
    let mut walls = Vec::new();
    let mut success = 0.0;
    let mut steps_rate = 0.0;
    for run in 0..opts.runs.max(1) {
        let t = Instant::now();
        let done = std::sync::atomic::AtomicUsize::new(0);
        let outcomes: Vec<(usize, usize)> = (0..n)
            .into_par_iter()
            .with_max_len(1)
            .map(|g| {
                let (s, state) = &pre[g % pre.len()];
                let seeds: Vec<u64> = (0..rp.attempts as u64)
                    .map(|a| (g as u64) << 8 | a)
                    .collect();
                let out =
                    rollout_grasp(&exec, &syn, &scenes[*s], state, g as u64, &rp, &seeds, None);
                let d = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if opts.verbose && d.is_multiple_of(64) {
                    eprintln!(
                        "protocol run {}: {d}/{n} grasps ({:.0} s)",
                        run + 1,
                        t.elapsed().as_secs_f64()
                    );
                }
                (
                    out.iter().filter(|o| o.1.success).count(),
                    out.iter().map(|o| o.1.steps).sum(),
                )
            })
            .collect();
        let secs = t.elapsed().as_secs_f64();
        let ok: usize = outcomes.iter().map(|o| o.0).sum();
        let steps: usize = outcomes.iter().map(|o| o.1).sum();
        success = ok as f64 / (n * rp.attempts) as f64;
        steps_rate = steps as f64 / secs;
        walls.push(secs);
    }
    figures.push(Figure::new("sim", "protocol_grasps", n as f64, "grasps"));
    figures.push(Figure::new(
        "sim",
        "protocol_attempts",
        rp.attempts as f64,
        "per grasp",
    ));
    figures.push(Figure::new(
        "sim",
        "protocol_wall_s",
        median(&mut walls),
        "s",
    ));
    figures.push(Figure::new(
        "sim",
        "protocol_steps_per_s",
        steps_rate,
        "1/s",
    ));
    figures.push(Figure::new("sim", "success_rate", success, "fraction"));
    figures.push(Figure::new("sim", "threads", threads as f64, "threads"));
    Ok(figures)
}
