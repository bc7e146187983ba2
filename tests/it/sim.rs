//! Physics rollouts: joint tracking and limits, stability over many random rollouts, failure
//! recorded for an unstable simulation, a good power grasp lifts, a hand 10 cm away never
//! succeeds, determinism of the rollout table.

use multigrasp::hand::{HandModel, HandOptions};
use multigrasp::math::Rng;
use multigrasp::pipeline::RunOptions;
use multigrasp::scene::Scene;
use multigrasp::sim::{
    Action, Controller, Observation, Protocol, RolloutParams, SimOptions, Start, World,
    rollout_grasp, scene_xml, simulate,
};
use multigrasp::store::{Dataset, query_dataset};
use multigrasp::synth::{SynthParams, Thresholds, synthesize_one};
use nalgebra::Matrix3;

use crate::common::*;

fn exec_hand() -> HandModel {
    HandModel::shadow(&HandOptions {
        root: Some("palm".into()),
        ..Default::default()
    })
}

/// Holds constant targets.
struct Hold(Vec<f64>, [f64; 3]);

impl Controller for Hold {
    fn name(&self) -> &str {
        "hold"
    }
    fn act(&mut self, _: &Observation<'_>, a: &mut Action) {
        a.base[..3].copy_from_slice(&self.1);
        a.base[3..].copy_from_slice(&[0.0; 3]);
        a.q.copy_from_slice(&self.0);
    }
}

#[test]
fn joint_targets_are_tracked_and_limits_hold() {
    let hand = exec_hand();
    let rot = Matrix3::from_columns(&[
        nalgebra::Vector3::x(),
        nalgebra::Vector3::z(),
        -nalgebra::Vector3::y(),
    ]);
    let xml = scene_xml(&hand, &rot, &[], &SimOptions::default());
    let world = World::new(&xml, &hand, 0).unwrap();
    let mut rng = Rng::new(4);
    let protocol = Protocol {
        reach_s: 1.5,
        squeeze_s: 0.0,
        lift_s: 0.0,
        hold_s: 0.0,
        record_every: 10,
        ..Default::default()
    };
    for _ in 0..5 {
        // Targets inside the limits, J1 equal to J2 as the coupling demands.
        let target: Vec<f64> = hand
            .dofs
            .iter()
            .map(|d| rng.range(d.lower + 0.05, d.upper - 0.05))
            .collect();
        let base = [0.0, 0.0, 0.3];
        let start = Start {
            base,
            base_rot: [0.0; 3],
            q: vec![0.0; hand.dofs.len()],
            objects: Vec::new(),
        };
        let out = simulate(&world, &start, &protocol, &mut Hold(target.clone(), base));
        assert!(out.failure.is_empty(), "{}", out.failure);
        let last = out.trajectory.last().unwrap();
        for (k, d) in hand.dofs.iter().enumerate() {
            let err = (last.q[k] - target[k]).abs();
            assert!(err < 0.02, "{}: steady-state error {err:.4} rad", d.name);
        }
        for s in &out.trajectory {
            for (k, d) in hand.dofs.iter().enumerate() {
                assert!(
                    s.q[k] >= d.lower - 0.01 && s.q[k] <= d.upper + 0.01,
                    "{} left its limits: {}",
                    d.name,
                    s.q[k]
                );
            }
        }
    }
}

#[test]
fn a_thousand_random_rollouts_stay_finite_and_an_unstable_one_is_a_recorded_failure() {
    let hand = exec_hand();
    let scene = pair_scene("cube", "cylinder", 2);
    let objects = &scene.bodies;
    let rot = Matrix3::from_columns(&[
        nalgebra::Vector3::x(),
        nalgebra::Vector3::z(),
        -nalgebra::Vector3::y(),
    ]);
    let world = World::new(
        &scene_xml(&hand, &rot, objects, &SimOptions::default()),
        &hand,
        2,
    )
    .unwrap();
    let protocol = Protocol {
        reach_s: 0.15,
        squeeze_s: 0.05,
        lift_s: 0.1,
        hold_s: 0.0,
        record_every: 0,
        ..Default::default()
    };
    let mut rng = Rng::new(9);
    for i in 0..1000 {
        let q: Vec<f64> = hand
            .dofs
            .iter()
            .map(|d| rng.range(d.lower, d.upper))
            .collect();
        let base = [
            rng.range(-0.08, 0.08),
            rng.range(-0.08, 0.08),
            rng.range(0.03, 0.25),
        ];
        let start = Start {
            base,
            base_rot: [0.0; 3],
            q: q.clone(),
            objects: Start::poses_of(&scene.bodies),
        };
        let target: Vec<f64> = hand
            .dofs
            .iter()
            .map(|d| rng.range(d.lower, d.upper))
            .collect();
        let out = simulate(
            &world,
            &start,
            &protocol,
            &mut Hold(target, [base[0], base[1], base[2] - 0.05]),
        );
        assert!(
            out.lifts.iter().all(|l| l.is_finite()),
            "rollout {i}: {:?}",
            out.lifts
        );
        assert!(
            !out.failure.starts_with("unstable"),
            "rollout {i}: {}",
            out.failure
        );
    }
    // Absurd gains and a long step: MuJoCo diverges; we record it, we do not crash.
    let wild = SimOptions {
        timestep: 0.05,
        finger_kp: 1e7,
        base_kp: 1e9,
        ..Default::default()
    };
    let world = World::new(&scene_xml(&hand, &rot, objects, &wild), &hand, 2).unwrap();
    let start = Start {
        base: [0.0, 0.0, 0.05],
        base_rot: [0.0; 3],
        q: vec![0.0; hand.dofs.len()],
        objects: Start::poses_of(&scene.bodies),
    };
    let target: Vec<f64> = hand.dofs.iter().map(|d| d.upper).collect();
    let out = simulate(
        &world,
        &start,
        &Protocol::default(),
        &mut Hold(target, [0.3, -0.3, -0.2]),
    );
    assert!(!out.success);
    assert_eq!(out.failure, "unstable", "{}", out.detail);
    assert!(out.detail.contains("at t = "), "{}", out.detail);
}

/// The best of a few synthesized grasps for a scene, by energy, among the accepted.
pub fn good_grasp(scene: &Scene, n: u64) -> Vec<f64> {
    let params = SynthParams {
        steps: 3000,
        mala_steps: 2400,
        ..Default::default()
    };
    let hand = params.hand_setup().unwrap();
    let mut best: Option<(f64, Vec<f64>)> = None;
    for seed in 0..n {
        let (p, _) = synthesize_one(&hand, scene, &params, seed);
        let k = scene.bodies.len();
        let m = multigrasp::synth::Measures::of(&p.terms, k);
        if Thresholds::default().judge(&m).is_none()
            && best.as_ref().is_none_or(|b| p.terms.total < b.0)
        {
            best = Some((p.terms.total, p.state.clone()));
        }
    }
    best.expect("an accepted grasp").1
}

#[test]
fn a_good_power_grasp_lifts_and_a_hand_10_cm_away_never_does() {
    let scene = pair_scene("cylinder", "cylinder", 5);
    let scene = Scene {
        bodies: vec![scene.bodies[0].clone()],
    };
    let state = good_grasp(&scene, 12);
    let p = RolloutParams::default();
    let syn = SynthParams::default().hand_setup().unwrap();
    let exec = p.execution_hand(&syn.model).unwrap();
    let seeds: Vec<u64> = (0..5).collect();
    let outcomes = rollout_grasp(&exec, &syn, &scene, &state, 0, &p, &seeds, None);
    let ok = outcomes.iter().filter(|o| o.1.success).count();
    assert!(
        ok >= 3,
        "{ok}/5 lifted: {:?}",
        outcomes
            .iter()
            .map(|o| o.1.failure.clone())
            .collect::<Vec<_>>()
    );
    // The same grasp 10 cm above: the hand closes on air and lifts nothing.
    let mut far = state.clone();
    far[2] += 0.10;
    let outcomes = rollout_grasp(&exec, &syn, &scene, &far, 0, &p, &seeds, None);
    assert!(
        outcomes.iter().all(|o| !o.1.success),
        "a hand 10 cm away lifted something"
    );
    // An object left on the table never counts as lifted.
    for o in &outcomes {
        assert!(o.1.lifts[0].abs() < 0.02, "{:?}", o.1.lifts);
        assert_eq!(o.1.failure, "not_lifted", "{}", o.1.detail);
        assert!(
            o.1.detail.starts_with("needs 100 mm: object 0 rose"),
            "{}",
            o.1.detail
        );
    }
}

#[test]
fn the_rollout_stage_writes_the_same_table_for_the_same_seed() {
    let s = Scratch::new("rollouts");
    let mut hashes = Vec::new();
    for jobs in [1, 2] {
        let ds = s.join(&format!("ds{jobs}"));
        let text = format!(
            "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
             [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
             params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
             [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ proposals = 4, steps = 400, mala_steps = 300 }}\n\n\
             [[stage]]\nid = \"rollout\"\nkind = \"rollout\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ attempts = 2 }}\n\n\
             [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n",
            header("roll", &ds, 4)
        );
        let file = write_pipeline(&s.path, &format!("r{jobs}"), &text);
        run_in_process(
            &load(&file, &multigrasp::stages::builtin()),
            &RunOptions {
                jobs: Some(jobs),
                ..Default::default()
            },
        );
        let d = Dataset::open(&ds).unwrap();
        let snap = d.latest().unwrap();
        assert_eq!(snap.tables["rollouts"].rows, 8, "4 grasps x 2 attempts");
        assert!(snap.tables["trajectories"].rows > 8);
        assert_eq!(
            query_count(
                &d,
                "SELECT count(*) AS n FROM rollouts WHERE failure = '' AND NOT success"
            ),
            0,
            "a failure always has a reason"
        );
        assert_eq!(
            query_count(
                &d,
                "SELECT count(*) AS n FROM rollouts WHERE failure NOT IN \
                 ('', 'not_lifted', 'dropped', 'unstable', 'scene') \
                 OR (failure <> '' AND failure_detail = '')"
            ),
            0,
            "failures are categories, each with its detail"
        );
        hashes.push(["rollouts", "trajectories"].map(|t| {
            snap.tables[t]
                .files
                .iter()
                .map(|f| f.blake3.clone())
                .collect::<Vec<_>>()
        }));
    }
    assert_eq!(hashes[0], hashes[1]);
    // The report's success column is the share of successful attempts.
    let ds = s.join("ds2");
    let d = Dataset::open(&ds).unwrap();
    let q = query_dataset(
        &d,
        "SELECT CAST(sum(CAST(success AS INT)) AS DOUBLE) / count(*) AS s FROM rollouts",
    )
    .unwrap();
    let rate = q
        .frame
        .column("s")
        .unwrap()
        .get(0)
        .unwrap()
        .extract::<f64>()
        .unwrap();
    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--all"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let row = text
        .lines()
        .find(|l| l.starts_with("grasps"))
        .unwrap_or_else(|| panic!("{text}"));
    let cols: Vec<&str> = row.split_whitespace().collect();
    assert_eq!(cols[2], "4", "{row}");
    assert_eq!(cols[9], format!("{:.1}%", 100.0 * rate), "{row}");
}
