//! `multigrasp bench ik`: keypoint inverse kinematics of the Shadow Hand on both cores.
//! Targets are the 31 keypoints of random states (joints uniform within their limits, the
//! wrist anywhere within 30 cm, any rotation), so every target is reachable; the figures are
//! solves per second, the mean and worst keypoint error, the share under 0.1 mm and the
//! iterations per solve.

use std::time::Instant;

use nalgebra::{Quaternion, UnitQuaternion};

use super::{BenchOptions, Figure, median};
use crate::hand::{HandModel, matrix_to_rot6d};
use crate::ik::{IkOptions, Solver};
use crate::math::Rng;

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let hand = HandModel::shadow_for_synthesis();
    let (set, _) = hand.keypoint_set();
    let n = opts.size.unwrap_or(2000) as usize;
    let mut rng = Rng::new(21);
    let mut ws = hand.workspace();
    let mut x = vec![[0.0; 3]; set.len()];
    let targets: Vec<Vec<f64>> = (0..n)
        .map(|_| {
            let mut s = hand.zero_state();
            for c in 0..3 {
                s[c] = rng.range(-0.3, 0.3);
            }
            let q = UnitQuaternion::from_quaternion(Quaternion::new(
                rng.normal(),
                rng.normal(),
                rng.normal(),
                rng.normal(),
            ));
            s[3..9].copy_from_slice(&matrix_to_rot6d(q.to_rotation_matrix().matrix()));
            for (v, d) in s[9..].iter_mut().zip(&hand.dofs) {
                *v = rng.range(d.lower, d.upper);
            }
            hand.forward(&s, &mut ws);
            ws.transform(&set, &mut x);
            x.iter().flatten().copied().collect()
        })
        .collect();
    let solver = Solver::new(&hand, &set, IkOptions::default());
    let mut rates = Vec::new();
    let mut last = Vec::new();
    for run in 0..opts.runs.max(1) {
        let t = Instant::now();
        last = solver.solve_batch(&targets);
        let rate = n as f64 / t.elapsed().as_secs_f64();
        if opts.verbose {
            eprintln!("run {}: {rate:.0} solves/s", run + 1);
        }
        rates.push(rate);
    }
    let mut errors: Vec<f64> = last.iter().map(|s| s.mean_error_m * 1000.0).collect();
    let mean = errors.iter().sum::<f64>() / n.max(1) as f64;
    let under = errors.iter().filter(|&&e| e < 0.1).count() as f64 / n.max(1) as f64;
    let iterations = last.iter().map(|s| s.iterations).sum::<usize>() as f64 / n.max(1) as f64;
    let starts = last.iter().map(|s| s.starts).sum::<usize>() as f64 / n.max(1) as f64;
    errors.sort_by(f64::total_cmp);
    Ok(vec![
        Figure::new("ik", "solves_per_s", median(&mut rates), "1/s"),
        Figure::new("ik", "mean_error_mm", mean, "mm"),
        Figure::new("ik", "worst_error_mm", *errors.last().unwrap_or(&0.0), "mm"),
        Figure::new("ik", "under_0_1_mm_fraction", under, "fraction"),
        Figure::new("ik", "iterations_per_solve", iterations, "iterations"),
        Figure::new("ik", "starts_per_solve", starts, "starts"),
        Figure::new("ik", "targets", n as f64, "targets"),
        Figure::new(
            "ik",
            "threads",
            rayon::current_num_threads() as f64,
            "threads",
        ),
    ])
}
