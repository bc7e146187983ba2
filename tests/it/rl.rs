//! The PPO trainer on its toy task: it learns (success from near 0 to > 80% within a fixed
//! budget), the same seed gives the same policy, and environments step the same on any
//! number of threads.

use multigrasp::rl::{Env, Envs, PointReach, Ppo, PpoConfig};

fn envs(n: usize, seed: u64) -> Envs<PointReach> {
    Envs::new(vec![PointReach::default(); n], seed)
}

fn config(seed: u64) -> PpoConfig {
    PpoConfig {
        horizon: 40,
        lr: 3e-3,
        seed,
        ..PpoConfig::default()
    }
}

#[test]
fn ppo_learns_the_point_reaching_task() {
    let mut ppo = Ppo::new(envs(32, 1), config(1));
    // The untrained policy (mean action about zero, as initialised) rarely stops at the goal.
    let before = ppo.evaluate(200);
    assert!(before.len() >= 300, "{} episodes", before.len());
    let mut curve = Vec::new();
    for _ in 0..60 {
        let it = ppo.iterate();
        assert!(it.policy_loss.is_finite() && it.value_loss.is_finite());
        curve.push((it.env_steps, it.episodes.success_rate()));
    }
    let after = ppo.evaluate(200);
    eprintln!(
        "success {:.3} -> {:.3} after {} env steps; training curve {:?}",
        before.success_rate(),
        after.success_rate(),
        curve.last().unwrap().0,
        curve
            .iter()
            .step_by(10)
            .map(|(s, r)| format!("{s}:{r:.2}"))
            .collect::<Vec<_>>()
    );
    assert!(
        before.success_rate() < 0.15,
        "untrained {}",
        before.success_rate()
    );
    assert!(
        after.success_rate() > 0.8,
        "trained {} (curve {curve:?})",
        after.success_rate()
    );
    assert!(after.mean_return() > before.mean_return() + 2.0);
}

#[test]
fn the_same_seed_gives_the_same_policy() {
    let run = |seed: u64| {
        let mut ppo = Ppo::new(
            envs(8, seed),
            PpoConfig {
                horizon: 20,
                ..config(seed)
            },
        );
        let stats: Vec<(u64, f64, f64)> = (0..3)
            .map(|_| {
                let it = ppo.iterate();
                (it.env_steps, it.policy_loss, it.episodes.mean_return())
            })
            .collect();
        let norm = ppo.obs_norm().clone();
        let weights = ppo
            .model()
            .log_std()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        (stats, norm, weights, ppo.evaluate(20))
    };
    let (a, b, c) = (run(5), run(5), run(6));
    assert_eq!(a, b);
    assert_ne!(a.0, c.0, "another seed, another run");
}

#[test]
fn environments_step_alike_on_one_and_many_threads() {
    let go = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut e = envs(16, 3);
            let mut seen = Vec::new();
            for k in 0..50 {
                let acts: Vec<f32> = (0..16).map(|i| ((i + k) % 5) as f32 * 0.5 - 1.0).collect();
                let (out, ended) = e.step(&acts);
                seen.push((out, ended));
            }
            (seen, e.observations().to_vec())
        })
    };
    assert_eq!(go(1), go(3));
    let mut one = PointReach::default();
    assert_eq!((one.obs_len(), one.act_len()), (3, 1));
    let mut rng = multigrasp::math::Rng::new(1);
    let mut obs = [0.0; 3];
    one.reset(&mut rng, &mut obs);
    assert_eq!(obs[2], 1.0, "a whole episode ahead");
}
