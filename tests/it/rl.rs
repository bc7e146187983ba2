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
        init_log_std: -0.5,
        scale_rewards: false,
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

/// The network's tensors by name.
fn tensors(ppo: &Ppo<PointReach>) -> std::collections::BTreeMap<String, Vec<f32>> {
    ppo.parameters()
        .into_iter()
        .map(|(name, _, values)| (name, values))
        .collect()
}

fn is_actor(name: &str) -> bool {
    name.starts_with("actor") || name.starts_with("mean") || name == "log_std"
}

#[test]
fn a_critic_burn_in_leaves_the_actor_unchanged_then_the_actor_learns() {
    let mut ppo = Ppo::new(
        envs(8, 2),
        PpoConfig {
            burn_in: 2,
            ..config(2)
        },
    );
    let start = tensors(&ppo);
    for k in 0..2 {
        let it = ppo.iterate();
        assert!(it.burn_in, "iteration {k} is a burn-in");
        let now = tensors(&ppo);
        for (name, v) in &now {
            if is_actor(name) {
                assert_eq!(v, &start[name], "{name} after burn-in iteration {k}");
            } else {
                assert_ne!(
                    v, &start[name],
                    "{name}: the critic learns during the burn-in"
                );
            }
        }
    }
    let it = ppo.iterate();
    assert!(!it.burn_in);
    let now = tensors(&ppo);
    for name in ["actor1.weight", "mean.weight", "log_std"] {
        assert_ne!(now[name], start[name], "{name} moves after the burn-in");
    }
    // Without a burn-in the first iteration moves the actor already.
    let mut plain = Ppo::new(envs(8, 2), config(2));
    plain.iterate();
    assert_ne!(tensors(&plain)["mean.weight"], start["mean.weight"]);
}

#[test]
fn zero_init_starts_the_action_mean_at_zero_and_keeps_every_other_weight() {
    let net = |zero_init: bool| {
        tensors(&Ppo::new(
            envs(4, 3),
            PpoConfig {
                zero_init,
                ..config(3)
            },
        ))
    };
    let (plain, zero) = (net(false), net(true));
    for (name, v) in &zero {
        if name.starts_with("mean.") {
            assert!(v.iter().all(|x| *x == 0.0), "{name}");
            assert!(name == "mean.bias" || plain[name].iter().any(|x| *x != 0.0));
        } else {
            assert_eq!(v, &plain[name], "{name}");
        }
    }
    // Its mean action is zero for any observation: the residual policy is the baseline
    // (a_zero_action_policy_is_the_scripted_rollout_... below runs that policy).
    let mut ppo = Ppo::new(
        envs(4, 3),
        PpoConfig {
            zero_init: true,
            ..config(3)
        },
    );
    let obs = burn::tensor::Tensor::<2>::from_data(
        burn::tensor::TensorData::new(vec![0.3f32, -2.0, 0.7, 5.0, 1.0, -1.0], [2, 3]),
        &burn::tensor::Device::flex(),
    );
    let (mu, _) = burn::module::Module::valid(ppo.model()).forward(obs);
    assert!(
        mu.into_data()
            .try_into_vec::<f32>()
            .unwrap()
            .iter()
            .all(|v| *v == 0.0)
    );
    // ... and it learns: the mean layer gets a gradient.
    ppo.iterate();
    assert!(tensors(&ppo)["mean.weight"].iter().any(|v| *v != 0.0));
}

#[test]
fn a_kl_target_adapts_the_learning_rate_within_its_bounds() {
    let lrs = |target_kl: f64, iterations: usize| {
        let mut ppo = Ppo::new(
            envs(8, 4),
            PpoConfig {
                target_kl,
                ..config(4)
            },
        );
        let mut seen = vec![ppo.lr()];
        for _ in 0..iterations {
            let it = ppo.iterate();
            assert_eq!(
                it.lr,
                *seen.last().unwrap(),
                "the iteration reports its rate"
            );
            seen.push(ppo.lr());
        }
        seen
    };
    let lr = config(4).lr;
    // A target no update stays under: the rate falls by 1.5 each time, to lr / 100.
    let low = lrs(1e-12, 14);
    assert!((low[1] - lr / 1.5).abs() < 1e-15, "{low:?}");
    assert!((low[14] - lr / 100.0).abs() < 1e-15, "{low:?}");
    // A target every update stays far under: it rises by 1.5, to lr * 10.
    let high = lrs(1e3, 7);
    assert!((high[1] - lr * 1.5).abs() < 1e-15, "{high:?}");
    assert!((high[7] - lr * 10.0).abs() < 1e-12, "{high:?}");
    // Off: fixed.
    assert!(lrs(0.0, 3).iter().all(|v| *v == lr));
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

// ---------------------------------------------------------------------------------------
// The lifting environment.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use multigrasp::hand::{matrix_to_rot6d, rot6d_to_matrix};
use multigrasp::rl::{LiftConfig, LiftEnv, LiftTask};
use multigrasp::scene::Scene;
use multigrasp::sim::{RolloutParams, World, rollout_setup, simulate};
use multigrasp::synth::SynthParams;
use nalgebra::{UnitQuaternion, Vector3};

use crate::common::pair_scene;
use crate::sim::good_grasp;

/// A single cylinder and a grasp the synthesis accepted for it (computed once).
fn cylinder_grasp() -> &'static (Scene, Vec<f64>) {
    static G: std::sync::OnceLock<(Scene, Vec<f64>)> = std::sync::OnceLock::new();
    G.get_or_init(|| {
        let scene = pair_scene("cylinder", "cylinder", 5);
        let scene = Scene {
            bodies: vec![scene.bodies[0].clone()],
        };
        let state = good_grasp(&scene, 12);
        (scene, state)
    })
}

fn task(scene: &Scene, state: &[f64]) -> (LiftTask, World, multigrasp::sim::Plan) {
    let p = RolloutParams::default();
    let syn = SynthParams::default().hand_setup().unwrap();
    let exec = p.execution_hand(&syn.model).unwrap();
    let (world, plan) = rollout_setup(&exec, &syn, scene, state, &p).unwrap();
    let (w2, _) = rollout_setup(&exec, &syn, scene, state, &p).unwrap();
    let t = LiftTask::new(Arc::new(w2), &plan, &p.protocol, &scene.bodies).unwrap();
    (t, world, plan)
}

/// The scene and grasp turned by `angle` about the vertical axis through the origin.
fn turned(scene: &Scene, state: &[f64], angle: f64) -> (Scene, Vec<f64>) {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
    let bodies = scene
        .bodies
        .iter()
        .map(|b| {
            let mut b = b.clone();
            b.pos = rz * b.pos;
            b.centre = rz * b.centre;
            b.rot = rz * b.rot;
            for s in &mut b.surface {
                let v = rz * Vector3::new(s[0], s[1], s[2]);
                *s = [v.x, v.y, v.z];
            }
            b
        })
        .collect();
    let mut s = state.to_vec();
    let p = rz * Vector3::new(s[0], s[1], s[2]);
    s[..3].copy_from_slice(&[p.x, p.y, p.z]);
    let r = rz.to_rotation_matrix().matrix() * rot6d_to_matrix(&s[3..9]);
    s[3..9].copy_from_slice(&matrix_to_rot6d(&r));
    (Scene { bodies }, s)
}

#[test]
fn the_lift_environment_starts_where_the_rollout_stage_reaches_and_sees_in_hand_frame() {
    let (scene, state) = cylinder_grasp();
    let (t, world, plan) = task(scene, state);
    // The rollout stage's own simulation of the same plan, sampled at the end of the reach.
    let p = RolloutParams::default();
    let protocol = multigrasp::sim::Protocol {
        record_every: 1,
        ..p.protocol
    };
    let out = simulate(&world, &plan.start, &protocol, &mut plan.controller.clone());
    let reach = (p.protocol.reach_s / world.model.opt().timestep).round() as usize;
    let at = &out.trajectory[reach];
    assert_eq!(at.step, reach);
    for k in 0..6 {
        assert_eq!(t.pregrasp.qpos[world.base_qpos[k]], at.base[k], "base {k}");
    }
    for (i, &a) in world.dof_qpos.iter().enumerate() {
        assert_eq!(t.pregrasp.qpos[a], at.q[i], "dof {i}");
    }
    // (Samples record object heights from MuJoCo's body positions, computed before the
    // step's integration: one 5 ms step behind qpos.)
    let dz = (t.pregrasp.qpos[world.object_qpos[0] + 2] - at.objects_z[0]).abs();
    assert!(dz < 1e-4, "object height differs by {dz} m");

    // Reset: that state, finite observations; the whole scene turned about the vertical
    // axis gives the same observations (hand coordinates), up to the reach's rounding.
    let diverged = Arc::new(AtomicU64::new(0));
    let pregrasp = t.pregrasp.clone();
    let mut env = LiftEnv::new(Arc::new(vec![t]), LiftConfig::default(), diverged.clone());
    let mut obs = vec![0.0; env.obs_len()];
    env.reset_to(0, &mut obs);
    assert_eq!(env.state().unwrap().qpos, pregrasp.qpos);
    assert_eq!(env.state().unwrap().qvel, pregrasp.qvel);
    assert!(obs.iter().all(|v| v.is_finite()));
    let (scene2, state2) = turned(scene, state, 0.9);
    let (t2, _, _) = task(&scene2, &state2);
    let mut env2 = LiftEnv::new(Arc::new(vec![t2]), LiftConfig::default(), diverged);
    let mut obs2 = vec![0.0; env2.obs_len()];
    env2.reset_to(0, &mut obs2);
    let worst = obs
        .iter()
        .zip(&obs2)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!("turned scene: largest observation difference {worst:.2e}");
    assert!(
        worst < 2e-3,
        "observations change with a turn of the scene: {worst}"
    );
    // ... while the world state did turn: the hand's world position is another.
    let (a, b) = (env.state().unwrap().qpos, env2.state().unwrap().qpos);
    let moved = (0..2).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max);
    assert!(moved > 0.01, "the turned scene is not turned ({moved} m)");
}

#[test]
fn a_scripted_lift_earns_more_than_a_hand_that_grasps_air() {
    let (scene, state) = cylinder_grasp();
    let episode = |state: &[f64]| {
        let (t, _, _) = task(scene, state);
        let diverged = Arc::new(AtomicU64::new(0));
        let mut env = LiftEnv::new(Arc::new(vec![t]), LiftConfig::default(), diverged.clone());
        let mut obs = vec![0.0; env.obs_len()];
        env.reset_to(0, &mut obs);
        let zero = vec![0.0; env.act_len()];
        let mut ret = 0.0;
        loop {
            let out = env.step(&zero, &mut obs);
            assert!(obs.iter().all(|v| v.is_finite()));
            ret += f64::from(out.reward);
            if out.done {
                return (
                    ret,
                    out.success,
                    diverged.load(std::sync::atomic::Ordering::Relaxed),
                );
            }
        }
    };
    // A zero action is the scripted baseline: it lifts this grasp.
    let (lift, ok, d) = episode(state);
    let mut far = state.clone();
    far[2] += 0.10;
    let (air, air_ok, _) = episode(&far);
    eprintln!("return: scripted lift {lift:.2} (success {ok}), hand 10 cm above {air:.2}");
    assert_eq!(d, 0);
    assert!(ok, "the scripted baseline lifts this grasp");
    assert!(!air_ok);
    assert!(lift > air + 5.0, "{lift} vs {air}");
}

/// An environment on the one-cylinder grasp.
fn cylinder_env(cfg: LiftConfig) -> LiftEnv {
    let (scene, state) = cylinder_grasp();
    let (t, _, _) = task(scene, state);
    LiftEnv::new(Arc::new(vec![t]), cfg, Arc::new(AtomicU64::new(0)))
}

#[test]
fn smoothed_residuals_follow_the_low_pass_filter_and_are_observed() {
    let smooth = LiftConfig {
        smooth: 0.8,
        ..LiftConfig::default()
    };
    let (mut plain, mut smoothed) = (cylinder_env(LiftConfig::default()), cylinder_env(smooth));
    let act = plain.act_len();
    // The observation ends with the applied residual (6 + dofs values) only when smoothing.
    assert_eq!(smoothed.obs_len(), plain.obs_len() + act);
    let (mut o1, mut o2) = (vec![0.0; plain.obs_len()], vec![0.0; smoothed.obs_len()]);
    plain.reset_to(0, &mut o1);
    smoothed.reset_to(0, &mut o2);
    assert!(o2[plain.obs_len()..].iter().all(|v| *v == 0.0));
    // Zero actions: the residual stays zero, the same simulation bit for bit.
    let zero = vec![0.0; act];
    for _ in 0..3 {
        plain.step(&zero, &mut o1);
        smoothed.step(&zero, &mut o2);
    }
    assert_eq!(plain.state().unwrap().qpos, smoothed.state().unwrap().qpos);
    assert_eq!(o1[..], o2[..plain.obs_len()]);
    // A constant action a: r_k = (1 - 0.8^k) a after k steps.
    let mut a = vec![0.0f32; act];
    a[6] = 0.5;
    let mut want = 0.0f64;
    for _ in 0..4 {
        plain.step(&zero, &mut o1);
        smoothed.step(&a, &mut o2);
        want = 0.8 * want + 0.2 * 0.5;
        let got = o2[plain.obs_len() + 6];
        assert!((f64::from(got) - want).abs() < 1e-6, "{got} vs {want}");
    }
    assert!((want - 0.5 * (1.0 - 0.8f64.powi(4))).abs() < 1e-12);
    // ... and it moved the finger's target: the simulation differs from the zero-action one.
    assert_ne!(plain.state().unwrap().qpos, smoothed.state().unwrap().qpos);
}

#[test]
fn without_goal_the_goal_observations_are_zero_and_the_reward_is_the_lift_alone() {
    let no_goal = LiftConfig {
        goal: false,
        ..LiftConfig::default()
    };
    let (mut plain, mut blind) = (cylinder_env(LiftConfig::default()), cylinder_env(no_goal));
    assert_eq!(plain.obs_len(), blind.obs_len(), "the same layout");
    let dofs = plain.act_len() - 6;
    // q - q_goal, and the object's position - goal position (slot 0: after its mask and
    // position).
    let q_goal = 12 + 2 * dofs..12 + 3 * dofs;
    let slot = multigrasp::rl::layout::proprio_len(dofs);
    let obj_goal = slot + 4..slot + 7;
    let goal_index = |i: usize| q_goal.contains(&i) || obj_goal.contains(&i);
    let (mut o1, mut o2) = (vec![0.0; plain.obs_len()], vec![0.0; blind.obs_len()]);
    plain.reset_to(0, &mut o1);
    blind.reset_to(0, &mut o2);
    // Zero actions: the same simulation; every observation but the goal's is the same.
    let zero = vec![0.0; plain.act_len()];
    let (mut residue, mut lift) = (0.0f64, 0.0f64);
    for _ in 0..30 {
        let a = plain.step(&zero, &mut o1);
        let b = blind.step(&zero, &mut o2);
        assert_eq!(plain.state().unwrap().qpos, blind.state().unwrap().qpos);
        for i in 0..o1.len() {
            if goal_index(i) {
                assert_eq!(o2[i], 0.0, "goal observation {i}");
            } else {
                assert_eq!(o1[i], o2[i], "observation {i}");
            }
        }
        // Without goal, the reward is w_lift * min h + the bonus: never below the one
        // with the residue terms.
        let h = blind.heights();
        let c = LiftConfig::default();
        let min_h = h.iter().cloned().fold(f64::INFINITY, f64::min).max(0.0);
        let want = c.w_lift * min_h
            + if h.iter().all(|&x| x > c.bonus_m) {
                c.w_succ
            } else {
                0.0
            };
        assert!(
            (f64::from(b.reward) - want).abs() < 1e-5,
            "{} vs {want}",
            b.reward
        );
        residue += f64::from(b.reward - a.reward);
        lift += want;
    }
    // ... and with the goal the residue terms were there (the hand moves off its goal).
    assert!(residue > 1e-3, "residue terms {residue}, lift {lift}");
    assert!(
        o1.iter()
            .enumerate()
            .any(|(i, v)| goal_index(i) && *v != 0.0),
        "the plain environment observes its goal"
    );
}

#[test]
fn squeeze_actions_move_the_fingers_along_the_plans_squeeze_of_each_object() {
    let (scene, state) = cylinder_grasp();
    let (_, _, plan) = task(scene, state);
    // One object: its own squeeze is the scripted squeeze's direction, largest joint 1.
    assert_eq!(plan.object_squeeze.len(), 1);
    let u = &plan.object_squeeze[0];
    let last = &plan.controller.waypoints.last().unwrap().1;
    let moved: Vec<f64> = plan
        .controller
        .squeeze
        .iter()
        .zip(last)
        .map(|(s, l)| s - l)
        .collect();
    let max = u.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    assert!((max - 1.0).abs() < 1e-12, "largest {max}");
    // Each joint moved by squeeze_rad (0.3) * u, or less where its limit clamped it.
    for (k, (a, m)) in u.iter().zip(&moved).enumerate() {
        let full = 0.3 * a;
        let clamped = m.abs() <= full.abs() + 1e-12 && m * full >= 0.0;
        assert!(
            (full - m).abs() < 1e-9 || clamped,
            "joint {k}: {m} vs {full}"
        );
    }
    let exact = u
        .iter()
        .zip(&moved)
        .filter(|(a, b)| (0.3 * **a - **b).abs() < 1e-9 && a.abs() > 0.1)
        .count();
    assert!(
        exact > 0,
        "no joint moved by exactly squeeze_rad * u: {u:?} vs {moved:?}"
    );

    let squeeze = LiftConfig {
        squeeze_rad: 0.5,
        ..LiftConfig::default()
    };
    let (mut plain, mut squeezing) = (cylinder_env(LiftConfig::default()), cylinder_env(squeeze));
    // One squeeze action per object slot after the joint offsets; the observation is the same.
    assert_eq!(squeezing.act_len(), plain.act_len() + 5);
    assert_eq!(squeezing.obs_len(), plain.obs_len());
    let (mut o1, mut o2) = (vec![0.0; plain.obs_len()], vec![0.0; squeezing.obs_len()]);
    plain.reset_to(0, &mut o1);
    squeezing.reset_to(0, &mut o2);
    // Zero actions, and a squeeze for an absent object: the baseline bit for bit.
    let zero = vec![0.0; plain.act_len()];
    let mut absent = vec![0.0f32; squeezing.act_len()];
    absent[plain.act_len() + 3] = 1.0;
    for _ in 0..3 {
        plain.step(&zero, &mut o1);
        squeezing.step(&absent, &mut o2);
    }
    assert_eq!(plain.state().unwrap().qpos, squeezing.state().unwrap().qpos);
    assert_eq!(o1, o2);
    // A full squeeze on the object: the joints move further along its direction.
    let mut full = vec![0.0f32; squeezing.act_len()];
    full[plain.act_len()] = 1.0;
    for _ in 0..5 {
        plain.step(&zero, &mut o1);
        squeezing.step(&full, &mut o2);
    }
    let dofs = u.len();
    let along: f64 = (0..dofs)
        .map(|k| u[k] * f64::from(o2[12 + k] - o1[12 + k]))
        .sum();
    assert!(along > 0.05, "moved {along} rad along the squeeze");
}

// ---------------------------------------------------------------------------------------
// The learned controller in the rollout stage.

use std::collections::BTreeMap;

use multigrasp::rl::{ActorCritic, ObsNorm, Policy, PolicyConfig, policy_attempt};
use multigrasp::sim::{LiftPolicy, Outcome as RolloutOutcome, Plan, Protocol, rollout_grasp};

struct Learned(Policy);

impl LiftPolicy for Learned {
    fn attempt(
        &self,
        world: &Arc<World>,
        plan: &Plan,
        protocol: &Protocol,
        bodies: &[multigrasp::scene::PlacedBody],
        _: u64,
    ) -> RolloutOutcome {
        policy_attempt(world, plan, protocol, bodies, &self.0)
    }
}

/// A policy of the real network's shapes whose action is always zero (the mean layer's
/// weights and biases zeroed), or a constant `bias` on every action value.
fn constant_policy(dofs: usize, bias: f32) -> Policy {
    let (obs, act) = (
        multigrasp::rl::layout::obs_len(dofs, &LiftConfig::default()),
        multigrasp::rl::layout::act_len(dofs, &LiftConfig::default()),
    );
    // The zero-action policy is the network `zero_init` makes; a constant one has biases.
    let cfg = PpoConfig {
        zero_init: true,
        ..PpoConfig::default()
    };
    let device = burn::tensor::Device::flex();
    let net = ActorCritic::new(obs, act, &cfg, &device);
    let mut tensors = BTreeMap::new();
    for (name, shape, mut values) in multigrasp::nn::parameters(&net) {
        if name.starts_with("mean.") {
            assert!(values.iter().all(|v| *v == 0.0), "{name} starts at zero");
        }
        if name == "mean.bias" {
            values.iter_mut().for_each(|v| *v = bias);
        }
        tensors.insert(name, (shape, values));
    }
    let config = PolicyConfig {
        layout: multigrasp::rl::LAYOUT.into(),
        hand: "shadow".into(),
        hand_hash: String::new(),
        dofs,
        obs_len: obs,
        act_len: act,
        lift: LiftConfig::default(),
        ppo: cfg,
        obs_norm: ObsNorm::new(obs),
        return_norm: ObsNorm::new(1),
        iteration: 0,
        env_steps: 0,
    };
    Policy::new(config, &tensors).unwrap()
}

#[test]
fn a_zero_action_policy_is_the_scripted_rollout_and_a_constant_one_is_not() {
    let (scene, state) = cylinder_grasp();
    let p = RolloutParams::default();
    let syn = SynthParams::default().hand_setup().unwrap();
    let exec = p.execution_hand(&syn.model).unwrap();
    let seeds = [11u64, 12, 13];
    let scripted = rollout_grasp(&exec, &syn, scene, state, 0, &p, &seeds, None);
    let zero = Learned(constant_policy(exec.dofs.len(), 0.0));
    let learned = rollout_grasp(&exec, &syn, scene, state, 0, &p, &seeds, Some(&zero));
    for ((s, a), (_, b)) in scripted.iter().zip(&learned) {
        eprintln!(
            "seed {s}: scripted {} {:?}, zero policy {} {:?}",
            a.success, a.lifts, b.success, b.lifts
        );
        assert_eq!(a.success, b.success, "seed {s}");
        assert_eq!(a.failure, b.failure, "seed {s}");
        for (x, y) in a.lifts.iter().zip(&b.lifts) {
            assert!((x - y).abs() < 1e-9, "seed {s}: lift {x} vs {y}");
        }
        assert_eq!(a.steps, b.steps, "the same number of MuJoCo steps");
    }
    assert!(scripted.iter().any(|(_, o)| o.success), "the grasp lifts");
    // Fingers opened as far as the residuals go (all joint offsets -1): nothing is held.
    let open = Learned(constant_policy(exec.dofs.len(), -1.0));
    let opened = rollout_grasp(&exec, &syn, scene, state, 0, &p, &seeds, Some(&open));
    assert!(
        opened.iter().all(|(_, o)| !o.success),
        "{:?}",
        opened.iter().map(|(_, o)| &o.detail).collect::<Vec<_>>()
    );
}

/// A decision model that lists an arm for one grasp takes it for that grasp's attempts
/// only: rolled out as another grasp, its features pick the scripted arm and the rows are
/// the scripted ones; as the listed grasp, the squeeze undone (scale 0) moves the objects
/// otherwise. `rollout_grasp` hands the policy the grasp id it rolls out.
#[test]
fn a_decision_takes_the_arm_it_lists_for_the_grasp_being_rolled_out() {
    use multigrasp::rl::decide::{
        DECISION_LAYOUT, DecideConfig, DecisionConfig, DecisionLift, DecisionModel, FEATURES,
    };
    let (scene, state) = cylinder_grasp();
    let p = RolloutParams::default();
    let syn = SynthParams::default().hand_setup().unwrap();
    let exec = p.execution_hand(&syn.model).unwrap();
    let seeds = [11u64, 12, 13];
    let mut weights = vec![vec![0.0; FEATURES + 1]; 2];
    weights[0][0] = 1.0; // the features always pick arm 0
    let model = DecisionModel {
        config: DecisionConfig {
            layout: DECISION_LAYOUT.into(),
            hand: exec.name.clone(),
            hand_hash: exec.content_hash(),
            dofs: exec.dofs.len(),
            decide: DecideConfig {
                scales: vec![1.0, 0.0],
                ..DecideConfig::default()
            },
            attempts: 0,
            iterations: 0,
            grasp_arms: vec![(7, 1)],
        },
        mean: vec![0.0; FEATURES],
        std: vec![1.0; FEATURES],
        weights,
    };
    let lift = DecisionLift(model);
    let scripted = rollout_grasp(&exec, &syn, scene, state, 0, &p, &seeds, None);
    let unlisted = rollout_grasp(&exec, &syn, scene, state, 8, &p, &seeds, Some(&lift));
    let listed = rollout_grasp(&exec, &syn, scene, state, 7, &p, &seeds, Some(&lift));
    let lifts = |r: &[(u64, RolloutOutcome)]| -> Vec<(bool, Vec<f64>)> {
        r.iter()
            .map(|(_, o)| (o.success, o.lifts.clone()))
            .collect()
    };
    assert_eq!(
        lifts(&unlisted),
        lifts(&scripted),
        "another grasp: scripted"
    );
    let moved = scripted
        .iter()
        .zip(&listed)
        .filter(|((_, a), (_, b))| {
            a.lifts
                .iter()
                .zip(&b.lifts)
                .any(|(x, y)| (x - y).abs() > 1e-4)
        })
        .count();
    eprintln!(
        "scripted {:?}, listed grasp {:?}",
        lifts(&scripted),
        lifts(&listed)
    );
    assert_eq!(
        moved,
        seeds.len(),
        "the listed grasp's arm on every attempt"
    );
}
