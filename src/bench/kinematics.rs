//! `multigrasp bench kinematics`: forward kinematics of the Shadow Hand (as synthesis uses
//! it: palm root, 22 joints), 1,500 link-attached points, and the full gradient back to
//! (p, rot6d, q), on one thread. The per-point gradient is a cheap stand-in for an energy
//! (a pull toward a target), so the figure is the kinematics' own cost.

use std::time::Instant;

use super::{BenchOptions, Figure, median};
use crate::hand::HandModel;
use crate::math::Rng;

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let m = HandModel::shadow_for_synthesis();
    let points = opts.size.unwrap_or(1500) as usize;
    let pts = m.penetration_points(points);
    let mut rng = Rng::new(1);
    // A pool of random states within the joint limits.
    let states: Vec<Vec<f64>> = (0..256)
        .map(|_| {
            let mut s = m.zero_state();
            for v in s.iter_mut().take(3) {
                *v = rng.range(-0.1, 0.1);
            }
            for v in s.iter_mut().take(9).skip(3) {
                *v = rng.range(-1.0, 1.0);
            }
            for (k, d) in m.dofs.iter().enumerate() {
                s[9 + k] = rng.range(d.lower, d.upper);
            }
            s
        })
        .collect();
    let mut ws = m.workspace();
    let mut x = vec![[0.0; 3]; pts.len()];
    let mut g = vec![[0.0; 3]; pts.len()];
    let mut grad = vec![0.0; m.state_len()];
    let target = [0.02, -0.05, 0.1];
    let mut eval = |s: &[f64]| {
        m.forward(s, &mut ws);
        ws.transform(&pts, &mut x);
        for (gi, xi) in g.iter_mut().zip(&x) {
            *gi = [xi[0] - target[0], xi[1] - target[1], xi[2] - target[2]];
        }
        ws.accumulate(&pts, &x, &g);
        grad.iter_mut().for_each(|v| *v = 0.0);
        ws.gradient(&m, &mut grad);
        std::hint::black_box(&grad);
    };
    // Warm up, then time batches of about 0.3 s.
    for s in &states {
        eval(s);
    }
    let per_run = 20_000usize;
    let mut rates = Vec::new();
    let mut allocs = None;
    for run in 0..opts.runs.max(1) {
        let before = super::alloc::thread_allocations();
        let t = Instant::now();
        for i in 0..per_run {
            eval(&states[i % states.len()]);
        }
        let secs = t.elapsed().as_secs_f64();
        let after = super::alloc::thread_allocations();
        if let (Some(a), Some(b)) = (before, after) {
            // The probe inside thread_allocations itself allocates once.
            allocs = Some((b - a).saturating_sub(1) as f64 / per_run as f64);
        }
        rates.push(per_run as f64 / secs);
        if opts.verbose {
            eprintln!(
                "run {}/{}: {:.0} evaluations/s ({:.2} us each)",
                run + 1,
                opts.runs.max(1),
                per_run as f64 / secs,
                secs / per_run as f64 * 1e6
            );
        }
    }
    let rate = median(&mut rates);
    let mut figures = vec![
        Figure::new("kinematics", "evaluations_per_s", rate, "1/s"),
        Figure::new("kinematics", "us_per_evaluation", 1e6 / rate, "us"),
        Figure::new("kinematics", "points", pts.len() as f64, "points"),
        Figure::new("kinematics", "dofs", m.dofs.len() as f64, "dofs"),
        Figure::new("kinematics", "threads", 1.0, "threads"),
    ];
    match allocs {
        Some(a) => figures.push(Figure::new(
            "kinematics",
            "allocations_per_evaluation",
            a,
            "allocations",
        )),
        None if opts.verbose => eprintln!(
            "allocations are not counted by this binary: `multigrasp-counting bench kinematics` \
             counts them"
        ),
        None => {}
    }
    Ok(figures)
}
