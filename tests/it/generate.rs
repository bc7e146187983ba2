//! The diffusion grasp generator: it learns (the loss of a tiny trainset falls 5x and its
//! samples land near its grasps, an untrained model's do not), one model takes 1-3 objects and ignores the order of an
//! object's points, the noise schedule matches its closed form, checkpoints round-trip
//! bit-exactly and bad ones are refused naming the tensor, NaN stops training naming the
//! batch, the weights' moving average (exact, and exactly resumed), and the stages: staleness, determinism, resuming an interrupted training, and
//! generator.toml: Grasp'Em's stages first, and its refinement settings
//! (`RefineOptions::wide` for every row, the defaults for the paper-refinement row).

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use arrow_array::Array;
use multigrasp::generate::{
    Condition, Diffusion, Example, Generator, LoadError, ModelConfig, NetConfig, Normalisation,
    SampleOptions, Schedule, TrainError, TrainOptions, TrainSet, Trainer, condition, parameters,
    read_model_table, scene_clouds,
};
use multigrasp::hand::{HandModel, PointSet, matrix_to_rot6d};
use multigrasp::math::Rng;
use multigrasp::store::Dataset;
use nalgebra::UnitQuaternion;

use crate::common::*;

/// A small network (fast in tests).
fn tiny_net() -> NetConfig {
    NetConfig {
        width: 32,
        layers: 1,
        heads: 2,
        point_width: 16,
        c1: 32,
        n1: 8,
        r1_m: 0.02,
        c2: 8,
        n2: 4,
        r2_m: 0.04,
        object_embedding: true,
    }
}

fn keypoints(hand: &HandModel, set: &PointSet, state: &[f64]) -> Vec<f32> {
    let mut ws = hand.workspace();
    hand.forward(state, &mut ws);
    let mut x = vec![[0.0; 3]; set.len()];
    ws.transform(set, &mut x);
    x.into_iter().flatten().map(|v| v as f32).collect()
}

/// Four distinct hand poses above a cube-and-cylinder placement, as keypoints.
fn tiny_grasps() -> Vec<Vec<f32>> {
    let hand = HandModel::shadow(&Default::default());
    let (set, _) = hand.keypoint_set();
    let mut rng = Rng::new(7);
    (0..4)
        .map(|k| {
            let mut s = hand.zero_state();
            s[0] = -0.04 + 0.03 * k as f64;
            s[1] = 0.02 * (k % 2) as f64;
            s[2] = 0.12 + 0.01 * k as f64;
            let q = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.3 * k as f64, 0.0);
            s[3..9].copy_from_slice(&matrix_to_rot6d(q.to_rotation_matrix().matrix()));
            for (v, d) in s[9..].iter_mut().zip(&hand.dofs) {
                *v = rng.range(d.lower.max(-1.0), d.upper.min(1.0)) * 0.5;
            }
            keypoints(&hand, &set, &s)
        })
        .collect()
}

fn stats(grasps: &[Vec<f32>]) -> (Vec<f32>, Vec<f32>) {
    let n = grasps.len() as f32;
    let d = grasps[0].len();
    let mean: Vec<f32> = (0..d)
        .map(|i| grasps.iter().map(|g| g[i]).sum::<f32>() / n)
        .collect();
    let std: Vec<f32> = (0..d)
        .map(|i| (grasps.iter().map(|g| (g[i] - mean[i]).powi(2)).sum::<f32>() / n).sqrt())
        .collect();
    (mean, std)
}

/// Object ids and posed surface points of a pair placement.
fn clouds(a: &str, b: &str, seed: u64) -> Vec<(u64, Vec<[f32; 3]>)> {
    scene_clouds(&pair_scene(a, b, seed))
}

fn model_config(norm: Normalisation, net: NetConfig) -> ModelConfig {
    ModelConfig {
        net,
        diffusion: Diffusion::default(),
        norm,
        points_per_object: 256,
        hand: "shadow".into(),
        hand_hash: "test".into(),
        seed: 3,
    }
}

/// Mean keypoint distance (m) between two keypoint vectors.
fn distance(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() / 3;
    (0..n)
        .map(|i| {
            let d: f32 = (0..3).map(|c| (a[3 * i + c] - b[3 * i + c]).powi(2)).sum();
            f64::from(d.sqrt())
        })
        .sum::<f64>()
        / n as f64
}

/// Median over samples of the distance to the nearest training grasp (mm).
fn median_nearest_mm(samples: &[Vec<f32>], train: &[Vec<f32>]) -> f64 {
    let mut d: Vec<f64> = samples
        .iter()
        .map(|s| {
            train
                .iter()
                .map(|t| distance(s, t))
                .fold(f64::INFINITY, f64::min)
                * 1e3
        })
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

#[test]
fn a_tiny_trainset_is_learnt_and_reproduced() {
    let grasps = tiny_grasps();
    let (mean, std) = stats(&grasps);
    let norm = Normalisation::keypoints(&mean, &std);
    let net = tiny_net();
    let cond = condition(&clouds("cube", "cylinder", 11), &norm, &net.grouping());
    let examples: Vec<Example> = grasps
        .iter()
        .enumerate()
        .map(|(i, g)| Example {
            grasp_id: i as u64,
            placement: 0,
            x0: norm.encode(g),
        })
        .collect();
    let set = TrainSet::new(vec![cond.clone()], examples);
    let cfg = model_config(norm, net).fitted(&set);
    let opts = TrainOptions {
        steps: 1500,
        placements_per_batch: 1,
        grasps_per_placement: 32,
        lr: 5e-3,
        ..TrainOptions::default()
    };
    let untrained = Generator::from_trained(
        Trainer::new(&set, cfg.clone(), opts, None)
            .unwrap()
            .into_model(),
        cfg.clone(),
    );
    let mut trainer = Trainer::new(&set, cfg.clone(), opts, None).unwrap();
    let mut losses = Vec::new();
    while !trainer.done() {
        losses.push(trainer.step().unwrap().loss);
    }
    let first: f32 = losses[..20].iter().sum::<f32>() / 20.0;
    let last: f32 = losses[losses.len() - 50..].iter().sum::<f32>() / 50.0;
    eprintln!("loss {first} -> {last}");
    assert!(last * 5.0 < first, "loss {first} -> {last}: not 5x lower");
    let model = Generator::from_trained(trainer.into_model(), cfg);
    let sample = SampleOptions {
        sampling_steps: 100,
        eta: 1.0,
        sample_batch: 64,
    };
    let trained_mm = median_nearest_mm(&model.sample(&cond, 32, 1, &sample), &grasps);
    let untrained_mm = median_nearest_mm(&untrained.sample(&cond, 32, 1, &sample), &grasps);
    eprintln!("trained {trained_mm:.2} mm, untrained {untrained_mm:.2} mm");
    // 1,500 steps of a width-32 model: about 4.8 mm (the median sample's mean keypoint
    // distance to its nearest training grasp; 7.5 mm with isotropic noise), against about
    // 30 mm untrained (its shaped noise already keeps to the span of the four grasps).
    assert!(
        trained_mm < 6.0,
        "trained samples are {trained_mm:.1} mm from the trainset"
    );
    assert!(
        untrained_mm > 20.0 && trained_mm * 5.0 < untrained_mm,
        "untrained samples are {untrained_mm:.1} mm from the trainset"
    );
    // The same seed, the same samples.
    assert_eq!(
        model.sample(&cond, 4, 9, &sample),
        model.sample(&cond, 4, 9, &sample)
    );
}

#[test]
fn one_model_takes_one_to_three_objects_and_ignores_point_order() {
    let grasps = tiny_grasps();
    let (mean, std) = stats(&grasps);
    let norm = Normalisation::keypoints(&mean, &std);
    let net = tiny_net();
    let pair = clouds("cube", "cylinder", 11);
    let triple: Vec<(u64, Vec<[f32; 3]>)> = pair
        .iter()
        .cloned()
        .chain(
            clouds("duck", "pear", 5)
                .into_iter()
                .take(1)
                .map(|(_, p)| (9, p)),
        )
        .collect();
    let single = vec![pair[0].clone()];
    let conds: Vec<Condition> = [&single, &pair, &triple]
        .iter()
        .map(|o| condition(o, &norm, &net.grouping()))
        .collect();
    assert_eq!(
        conds.iter().map(|c| c.groupings.len()).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
    // A trainset over all three object counts trains (batches keep one count each).
    let examples: Vec<Example> = (0..3)
        .flat_map(|p| {
            grasps
                .iter()
                .enumerate()
                .map(move |(i, g)| (p, i, g.clone()))
        })
        .map(|(p, i, g)| Example {
            grasp_id: (10 * p + i) as u64,
            placement: p,
            x0: norm.encode(&g),
        })
        .collect();
    let set = TrainSet::new(conds.clone(), examples);
    let cfg = model_config(norm.clone(), net).fitted(&set);
    let opts = TrainOptions {
        steps: 6,
        placements_per_batch: 2,
        grasps_per_placement: 4,
        ..TrainOptions::default()
    };
    let mut trainer = Trainer::new(&set, cfg.clone(), opts, None).unwrap();
    while !trainer.done() {
        assert!(trainer.step().unwrap().loss.is_finite());
    }
    let model = Generator::from_trained(trainer.into_model(), cfg.clone());
    let sample = SampleOptions {
        sampling_steps: 4,
        eta: 0.0,
        sample_batch: 8,
    };
    for c in &conds {
        let s = model.sample(c, 3, 2, &sample);
        assert_eq!(s.len(), 3);
        assert!(
            s.iter()
                .all(|g| g.len() == 93 && g.iter().all(|v| v.is_finite()))
        );
    }
    // Shuffling an object's points changes nothing (FPS and the ball query work on
    // positions; max-pooling forgets order).
    let mut shuffled = pair.clone();
    let mut rng = Rng::new(5);
    let pts = &mut shuffled[1].1;
    for i in (1..pts.len()).rev() {
        pts.swap(i, rng.below(i as u64 + 1) as usize);
    }
    let a = model.sample(&conds[1], 4, 3, &sample);
    let b = model.sample(&condition(&shuffled, &norm, &net.grouping()), 4, 3, &sample);
    for (x, y) in a.iter().zip(&b) {
        for (u, v) in x.iter().zip(y) {
            assert!((u - v).abs() < 1e-4, "{u} vs {v}");
        }
    }
}

#[test]
fn the_noise_schedule_matches_its_closed_form() {
    let s = Schedule::linear(100, 1e-4, 1e-2);
    let mut rng = Rng::new(1);
    let x0 = 0.7f64;
    for t in [0usize, 10, 50, 99] {
        let (a, b) = s.noising(t);
        let n = 20_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| f64::from(a) * x0 + f64::from(b) * rng.normal())
            .collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
        let ab: f64 = (0..=t).map(|i| 1.0 - s.betas[i]).product();
        assert!((m - ab.sqrt() * x0).abs() < 0.02, "t {t}: mean {m}");
        assert!(
            (v - (1.0 - ab)).abs() < 0.05 * (1.0 - ab) + 1e-4,
            "t {t}: var {v}"
        );
    }
    // The oracle: the true noise as the prediction recovers x_0 with the full ancestral
    // sampler too (eta 1, no fresh noise where it would be added: zero noise).
    let x0 = [0.3f32, -1.2, 0.7];
    let e = [0.5f32, 0.1, -0.9];
    let (a, b) = s.noising(99);
    let mut x: Vec<f32> = (0..3).map(|i| a * x0[i] + b * e[i]).collect();
    let ts = s.timesteps(100);
    for w in ts.windows(2) {
        // With eta 1 the step's noise stands in for part of eps; give it eps itself so
        // x_t stays on the same forward path.
        s.step(&mut x, &e, w[0], Some(w[1]), 0.0, &[0.0; 3]);
    }
    s.step(&mut x, &e, 0, None, 0.0, &[0.0; 3]);
    for i in 0..3 {
        assert!((x[i] - x0[i]).abs() < 1e-4, "{x:?}");
    }
}

/// The tiny grasps on one cube-and-cylinder placement (grasp ids from `first_id`), and the
/// small network's configuration fitted to them.
fn tiny_set(first_id: u64) -> (TrainSet, ModelConfig) {
    let grasps = tiny_grasps();
    let (mean, std) = stats(&grasps);
    let norm = Normalisation::keypoints(&mean, &std);
    let cond = condition(
        &clouds("cube", "cylinder", 11),
        &norm,
        &tiny_net().grouping(),
    );
    let set = TrainSet::new(
        vec![cond],
        grasps
            .iter()
            .enumerate()
            .map(|(i, g)| Example {
                grasp_id: first_id + i as u64,
                placement: 0,
                x0: norm.encode(g),
            })
            .collect(),
    );
    let cfg = model_config(norm, tiny_net()).fitted(&set);
    (set, cfg)
}

/// Parameters as (path, shape, values) -> stored tensors by path.
fn by_name(v: &[(String, Vec<usize>, Vec<f32>)]) -> BTreeMap<String, (Vec<usize>, Vec<f32>)> {
    v.iter()
        .map(|(n, s, x)| (n.clone(), (s.clone(), x.clone())))
        .collect()
}

/// A run of `opts.steps` steps interrupted after 3: the weights, the optimiser state and the
/// weights' average (when there is one) stored, then resumed from them and finished.
fn resumed_after_three<'a>(
    set: &'a TrainSet,
    cfg: &ModelConfig,
    opts: TrainOptions,
    scratch: &str,
) -> Trainer<'a> {
    let mut first = Trainer::new(set, cfg.clone(), opts, None).unwrap();
    for _ in 0..3 {
        first.step().unwrap();
    }
    let dir = Scratch::new(scratch);
    let file = dir.join("optimizer.bpk");
    let ids = first.save_optimizer(&file).unwrap();
    let at3 = by_name(&first.parameters());
    let mut second =
        Trainer::resume(set, cfg.clone(), opts, Some((3, &at3, Some((&ids, &file))))).unwrap();
    if let Some(avg) = first.average() {
        second.set_average(&by_name(avg)).unwrap();
    }
    while !second.done() {
        second.step().unwrap();
    }
    second
}

#[test]
fn checkpoints_round_trip_and_bad_ones_are_refused() {
    let (set, cfg) = tiny_set(100);
    let opts = TrainOptions {
        steps: 3,
        placements_per_batch: 1,
        grasps_per_placement: 4,
        ..TrainOptions::default()
    };
    let mut t = Trainer::new(&set, cfg.clone(), opts, None).unwrap();
    while !t.done() {
        t.step().unwrap();
    }
    let stored = by_name(&t.parameters());
    // Bit-exact round trip.
    let g = Generator::load(cfg.clone(), &stored).unwrap();
    for (n, s, v) in parameters(&g.model) {
        let (s0, v0) = &stored[&n];
        assert_eq!(&s, s0, "{n}");
        assert!(
            v.iter().zip(v0).all(|(a, b)| a.to_bits() == b.to_bits()),
            "{n} changed"
        );
    }
    // A missing tensor, a wrong shape (another width), an extra tensor: refused by name.
    let mut missing = stored.clone();
    missing.remove("blocks.0.cross_attn.key.weight");
    let e = Generator::load(cfg.clone(), &missing).err().unwrap();
    assert_eq!(
        e,
        LoadError::Missing("blocks.0.cross_attn.key.weight".into())
    );
    let mut wide = cfg.clone();
    wide.net.width = 48;
    match Generator::load(wide, &stored).err().unwrap() {
        LoadError::Shape { name, .. } => assert!(!name.is_empty()),
        other => panic!("{other}"),
    }
    let mut extra = stored.clone();
    extra.insert("head.extra".into(), (vec![1], vec![0.0]));
    assert!(
        Generator::load(cfg.clone(), &extra)
            .err()
            .unwrap()
            .to_string()
            .contains("head.extra")
    );
    // Resuming loads the weights and continues the step count.
    let r = Trainer::new(
        &set,
        cfg.clone(),
        TrainOptions { steps: 5, ..opts },
        Some((3, &stored)),
    )
    .unwrap();
    assert_eq!(r.step_count(), 3);
    let r_params = r.parameters();
    assert!(r_params.iter().all(|(n, _, v)| v == &stored[n].1));
    // An exact continuation: 3 steps, the optimiser state saved, 2 more = 5 straight.
    let five_opts = TrainOptions { steps: 5, ..opts };
    let mut straight = Trainer::new(&set, cfg.clone(), five_opts, None).unwrap();
    while !straight.done() {
        straight.step().unwrap();
    }
    let second = resumed_after_three(&set, &cfg, five_opts, "generate_optim");
    for ((n, _, a), (_, _, b)) in straight.parameters().iter().zip(second.parameters().iter()) {
        assert!(
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{n}: the resumed run differs"
        );
    }
    // NaN in a batch stops training with the step and the batch's grasps.
    let bad = TrainSet::new(
        set.conditions.clone(),
        vec![Example {
            grasp_id: 4242,
            placement: 0,
            x0: vec![f32::NAN; 93],
        }],
    );
    let mut t = Trainer::new(&bad, cfg.clone(), opts, None).unwrap();
    match t.step() {
        Err(TrainError::NotFinite { step, grasps, .. }) => {
            assert_eq!(step, 0);
            assert!(grasps.contains("4242"), "{grasps}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn the_weights_average_is_their_moving_average_and_resumes_exactly() {
    let (set, cfg) = tiny_set(0);
    let opts = TrainOptions {
        steps: 5,
        placements_per_batch: 1,
        grasps_per_placement: 4,
        ema: 0.5,
        ..TrainOptions::default()
    };
    // The average, step by step: decay min(0.5, (1 + s) / (10 + s)) of the weights after
    // step s, starting from the initial weights.
    let mut t = Trainer::new(&set, cfg.clone(), opts, None).unwrap();
    let mut expect = t.parameters();
    assert_eq!(t.average().unwrap(), &expect[..]);
    while !t.done() {
        t.step().unwrap();
        let s = t.step_count() as f64;
        let d = 0.5f64.min((1.0 + s) / (10.0 + s)) as f32;
        for (a, (_, _, v)) in expect.iter_mut().zip(t.parameters()) {
            for (x, y) in a.2.iter_mut().zip(v) {
                *x = d * *x + (1.0 - d) * y;
            }
        }
    }
    let avg = t.average().unwrap().to_vec();
    assert_eq!(avg, expect);
    assert_ne!(avg, t.parameters(), "the average is not the last weights");
    assert_eq!(t.trained_parameters(), avg);
    // The model for inference has the average's weights.
    let model = t.into_model();
    for ((n, _, a), (_, _, b)) in parameters(&model).iter().zip(&avg) {
        assert!(
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{n}: the model is not the average"
        );
    }
    // Without `ema` there is no average and the trained weights are the last ones.
    let mut plain =
        Trainer::new(&set, cfg.clone(), TrainOptions { ema: 0.0, ..opts }, None).unwrap();
    plain.step().unwrap();
    assert!(plain.average().is_none());
    assert_eq!(plain.trained_parameters(), plain.parameters());
    // An exact continuation with the average: 3 steps, the optimiser state and the
    // average stored, 2 more = 5 straight, bit for bit.
    let mut second = resumed_after_three(&set, &cfg, opts, "generate_average");
    for ((n, _, a), (_, _, b)) in avg.iter().zip(second.average().unwrap()) {
        assert!(
            a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{n}: the resumed average differs"
        );
    }
    // A stored average without a tensor, or with another shape, is refused by name.
    let stored = by_name(&avg);
    let mut missing = stored.clone();
    missing.remove("blocks.0.cross_attn.key.weight");
    let e = second.set_average(&missing).err().unwrap().to_string();
    assert!(e.contains("blocks.0.cross_attn.key.weight"), "{e}");
    let mut wrong = stored.clone();
    wrong.get_mut("blocks.0.cross_attn.key.weight").unwrap().0 = vec![1, 1];
    let e = second.set_average(&wrong).err().unwrap().to_string();
    assert!(
        e.contains("blocks.0.cross_attn.key.weight") && e.contains("[1, 1]"),
        "{e}"
    );
}

fn pipeline(ds: &Path, train: &str, generate: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"], points = 256 }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 2, test_fraction = 0.0, held_out_pairs = [] }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 4, steps = 150, mala_steps = 100 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"trainset\"\nkind = \"assemble\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", object_points = \"objects\" }}\n\
         params = {{ accepted_only = false, dedup_mm = 0.0, points_per_object = 128 }}\n\n\
         [[stage]]\nid = \"generator\"\nkind = \"train_generator\"\n\
         inputs = {{ trainset = \"trainset\", trainset_points = \"trainset\", keypoint_stats = \"trainset\" }}\n\
         params = {{ width = 32, layers = 1, point_width = 16, c1 = 32, n1 = 8, c2 = 8, n2 = 4, \
         placements_per_batch = 2, grasps_per_placement = 4, {train} }}\n\n\
         [[stage]]\nid = \"generated\"\nkind = \"generate\"\n\
         inputs = {{ model = \"generator\", placements = \"placements\", objects = \"objects\", object_points = \"objects\" }}\n\
         params = {{ splits = [\"train\"], sampling_steps = 4, {generate} }}\n\n\
         [[stage]]\nid = \"gen_metrics\"\nkind = \"metrics\"\n\
         inputs = {{ grasps = \"generated\", placements = \"placements\", objects = \"objects\" }}\n",
        header("gen", ds, 2)
    )
}

fn ran(stderr_text: &str) -> Vec<String> {
    stderr_text
        .lines()
        .filter(|l| l.contains("  done: "))
        .map(|l| l.split_whitespace().next().unwrap_or("").to_string())
        .collect()
}

/// Runs the pipeline of `pipeline(ds, train, generate)` (must succeed) and returns the stages
/// that ran.
fn rerun(s: &Scratch, ds: &Path, train: &str, generate: &str) -> Vec<String> {
    let file = write_pipeline(&s.path, "gen", &pipeline(ds, train, generate));
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    ran(&stderr(&out))
}

#[test]
fn the_stages_train_generate_and_recompute_only_what_changed() {
    let s = Scratch::new("generate_stages");
    let ds = s.join("ds");
    let file = write_pipeline(
        &s.path,
        "gen",
        &pipeline(&ds, "steps = 20", "per_placement = 3"),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    // Two train placements x 3 grasps; the training log ends at the last step.
    assert_eq!(query_count(&d, "SELECT count(*) AS n FROM generated"), 6);
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM generated WHERE source = 'generated' AND refined AND ik_mean_mm >= 0"
        ),
        6
    );
    assert_eq!(
        query_count(&d, "SELECT max(step) AS n FROM training_log"),
        20
    );
    assert_eq!(query_count(&d, "SELECT count(*) AS n FROM metrics"), 6);
    // The model table reads back into the configured model.
    let (cfg, step, tensors) = read_model_table(&read_table(&ds, "model"), "model").unwrap();
    assert_eq!(step, 20);
    let g = Generator::load(cfg, &tensors).unwrap();
    assert_eq!(parameters(&g.model).len(), tensors.len());
    // A dropped chunk (the second of a tensor): refused naming the tensor.
    let batches = read_table(&ds, "model");
    let b = &batches[0];
    let chunks = b
        .column_by_name("chunk")
        .unwrap()
        .as_any()
        .downcast_ref::<arrow_array::Int32Array>()
        .unwrap();
    let drop = (0..b.num_rows()).find(|&i| chunks.value(i) == 1).unwrap();
    let keep: arrow_array::BooleanArray = (0..b.num_rows()).map(|i| Some(i != drop)).collect();
    let cut = arrow_select::filter::filter_record_batch(b, &keep).unwrap();
    let name = b
        .column_by_name("tensor")
        .unwrap()
        .as_any()
        .downcast_ref::<arrow_array::StringArray>()
        .unwrap()
        .value(drop)
        .to_string();
    let mut cut_batches = vec![cut];
    cut_batches.extend(batches[1..].iter().cloned());
    let e = read_model_table(&cut_batches, "model")
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains(&name) && e.contains("truncated"), "{e}");

    // per_placement changed: only generate and after.
    assert_eq!(
        rerun(&s, &ds, "steps = 20", "per_placement = 2"),
        vec!["generated", "gen_metrics"]
    );
    // The refinement's settings changed: only generate and after, and other rows.
    let before = table_hashes(&ds, "generated");
    assert_eq!(
        rerun(
            &s,
            &ds,
            "steps = 20",
            "per_placement = 2, refinement = { iterations = 5, tau_start_mm = 20.0 }",
        ),
        vec!["generated", "gen_metrics"]
    );
    assert_ne!(table_hashes(&ds, "generated"), before);
    // A model parameter changed: training and everything after it.
    assert_eq!(
        rerun(&s, &ds, "steps = 20, lr = 0.002", "per_placement = 2"),
        vec!["generator", "generated", "gen_metrics"]
    );
    // `ema = 0` is the default spelt out (the same stage key as before the parameter
    // existed); an average of the weights is another model.
    assert_eq!(
        rerun(
            &s,
            &ds,
            "steps = 20, lr = 0.002, ema = 0.0",
            "per_placement = 2"
        ),
        Vec::<String>::new()
    );
    assert_eq!(
        rerun(
            &s,
            &ds,
            "steps = 20, lr = 0.002, ema = 0.9",
            "per_placement = 2"
        ),
        vec!["generator", "generated", "gen_metrics"]
    );
    let (_, _, averaged) = read_model_table(&read_table(&ds, "model"), "model").unwrap();
    rerun(&s, &ds, "steps = 20, lr = 0.002", "per_placement = 2");
    let (_, _, last) = read_model_table(&read_table(&ds, "model"), "model").unwrap();
    assert_ne!(averaged, last, "the averaged model is the last weights");
    let file = s.path.join("gen.toml");
    // Sampling is a function of the model and the seed: generating again from the same
    // model table gives the same rows, byte for byte.
    let before = table_hashes(&ds, "generated");
    let out = cli(
        &s.path,
        &["run", file.to_str().unwrap(), "--force", "generated"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(table_hashes(&ds, "generated"), before);
    // The same pipeline in another dataset trains the same model: flex's parallel sums may
    // associate differently from run to run, so the weights agree within 1e-4 (in practice
    // they are usually bit-identical).
    let ds2 = s.join("ds2");
    let file2 = write_pipeline(
        &s.path,
        "gen2",
        &pipeline(&ds2, "steps = 20, lr = 0.002", "per_placement = 2"),
    );
    let out = cli(&s.path, &["run", file2.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let (_, _, a) = read_model_table(&read_table(&ds, "model"), "model").unwrap();
    let (_, _, b) = read_model_table(&read_table(&ds2, "model"), "model").unwrap();
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, (_, va)) in &a {
        let vb = &b[name].1;
        let worst = va
            .iter()
            .zip(vb)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(worst <= 1e-4, "{name}: the two trainings differ by {worst}");
    }
}

#[test]
fn bad_generator_input_is_refused() {
    let s = Scratch::new("generate_bad");
    let ds = s.join("ds");
    // Training parameters, then the refinement's (checked like the refine stage's, named in
    // full).
    for (name, train, generate, expect) in [
        ("heads", "steps = 5, heads = 3", "", "params.heads"),
        ("warmup", "steps = 5, warmup = 2.0", "", "params.warmup"),
        ("lr", "steps = 5, lr = nan", "", "params.lr"),
        ("ema", "steps = 5, ema = 1.0", "", "params.ema"),
        ("output", "steps = 5, output = \"angles\"", "", "output"),
        (
            "split",
            "steps = 5, splits = [\"tran\"]",
            "",
            "unknown split",
        ),
        (
            "tau",
            "steps = 5",
            ", refinement = { tau_start_mm = 80.0 }",
            "params.refinement.tau_start_mm",
        ),
        (
            "weight",
            "steps = 5",
            ", refinement = { pen_weight = nan }",
            "params.refinement.pen_weight",
        ),
        (
            "fc",
            "steps = 5",
            ", refinement = { fc_weight = -1.0 }",
            "params.refinement.fc_weight",
        ),
        (
            "fc_contacts",
            "steps = 5",
            ", refinement = { fc_weight = 5.0, fc_contacts = 9 }",
            "params.refinement.fc_contacts",
        ),
        (
            "unknown",
            "steps = 5",
            ", refinement = { tau_mm = 3.0 }",
            "tau_mm",
        ),
    ] {
        let generate = format!("per_placement = 2{generate}");
        let file = write_pipeline(&s.path, name, &pipeline(&ds, train, &generate));
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(expect), "{name}: {}", stderr(&out));
        assert!(!ds.exists(), "{name}: nothing written");
    }
    // No grasps of the chosen split: a clear error, exit 2, the earlier stages kept.
    let file = write_pipeline(
        &s.path,
        "empty",
        &pipeline(
            &ds,
            "steps = 5, splits = [\"test_geometry\"]",
            "per_placement = 2",
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("no grasps of the chosen splits"),
        "{}",
        stderr(&out)
    );
    let d = Dataset::open(&ds).unwrap();
    assert!(d.latest().unwrap().tables.contains_key("trainset"));
    assert!(!d.latest().unwrap().tables.contains_key("model"));
}

#[test]
fn an_interrupted_training_resumes_from_its_checkpoint() {
    let s = Scratch::new("generate_resume");
    let ds = s.join("ds");
    let file = write_pipeline(
        &s.path,
        "gen",
        &pipeline(
            &ds,
            "steps = 1200, checkpoint_every = 40, log_every = 20, ema = 0.99",
            "per_placement = 1",
        ),
    );
    let mut child = Command::new(bin())
        .args(["run", file.to_str().unwrap()])
        .current_dir(&s.path)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    // A checkpoint: the weights, written last, beside the weights' average of its step.
    let weights = loop {
        if let Some(f) = find_file(&ds, "checkpoint.parquet") {
            break f;
        }
        assert!(
            started.elapsed() < Duration::from_secs(300),
            "no checkpoint written"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before a checkpoint"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(300));
    child.kill().unwrap();
    child.wait().unwrap();
    let companions = |prefix: &str| {
        std::fs::read_dir(weights.parent().unwrap())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
            .count()
    };
    assert!(weights.is_file());
    assert!(companions("checkpoint_average-") >= 1);
    assert!(
        companions("optimizer-") >= 2,
        "the optimiser state and its index"
    );
    // Rerun with fewer steps left than it took: it says where it resumes and finishes.
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stderr(&out);
    let at: u64 = text
        .split("resumed from the checkpoint of step ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .and_then(|n| {
            n.trim_end_matches(|c: char| !c.is_ascii_digit())
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("no resume message: {text}"));
    assert!(at >= 40 && at.is_multiple_of(40), "{at}");
    let d = Dataset::open(&ds).unwrap();
    assert_eq!(
        query_count(&d, "SELECT max(step) AS n FROM training_log"),
        1200
    );
    // The log keeps the intervals before the checkpoint (from the first run).
    assert_eq!(
        query_count(&d, "SELECT count(*) AS n FROM training_log"),
        60
    );
}

#[test]
fn generator_toml_refines_with_the_wide_settings_on_graspem() {
    // The README and `RefineOptions::wide` describe what generator.toml's Gen rows use: the
    // file must say the same, and its paper-refinement row must keep the defaults. It trains
    // on Grasp'Em: its first stages are graspem.toml's, word for word, so that running it
    // after graspem.toml reuses that build instead of synthesizing again.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let read = |name: &str| -> toml::Value {
        let text = std::fs::read_to_string(root.join("pipelines").join(name)).unwrap();
        toml::from_str(&text).unwrap()
    };
    let (file, graspem) = (read("generator.toml"), read("graspem.toml"));
    assert_eq!(file["pipeline"]["dataset"], graspem["pipeline"]["dataset"]);
    let stages = file["stage"].as_array().unwrap();
    let built = graspem["stage"].as_array().unwrap();
    assert_eq!(
        &stages[..built.len()],
        &built[..],
        "graspem.toml's stages first"
    );
    let wide = multigrasp::refine::RefineOptions::wide();
    let mut rows = Vec::new();
    for stage in stages
        .iter()
        .filter(|s| s["kind"].as_str() == Some("generate"))
    {
        let id = stage["id"].as_str().unwrap();
        let params = &stage["params"];
        if params.get("refine").and_then(|v| v.as_bool()) == Some(false) {
            continue;
        }
        let refinement: multigrasp::refine::RefineOptions = match params.get("refinement") {
            Some(v) => v.clone().try_into().unwrap(),
            None => multigrasp::refine::RefineOptions::default(),
        };
        if id.ends_with("_paper") {
            assert_eq!(
                refinement,
                multigrasp::refine::RefineOptions::default(),
                "{id}"
            );
        } else {
            assert_eq!(refinement, wide, "{id}");
            rows.push(id);
        }
    }
    // The scaling table: Gen-Pl, Gen-Com and Gen-Geo for each trainset size.
    for r in ["432", "5k", "20k", "all"] {
        for set in ["pl", "com", "geo"] {
            let id = format!("gen_{set}_{r}");
            assert!(
                rows.contains(&id.as_str()),
                "{id} refined with the wide settings"
            );
        }
    }
    assert!(wide.tau_start_mm > 10.0 * multigrasp::refine::RefineOptions::default().tau_start_mm);
    assert!(wide.fc_weight > 0.0);
}

#[test]
fn generate_refuses_a_combination_no_placement_has_naming_the_ones_there_are() {
    let s = Scratch::new("generate_combo_typo");
    let ds = s.join("ds");
    let file = write_pipeline(
        &s.path,
        "typo",
        &pipeline(
            &ds,
            "steps = 20",
            "per_placement = 1, combos = [\"cube+cylindr\"]",
        ),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("typo.toml")
            && err.contains("\"cube+cylindr\"")
            && err.contains("the placements have: cube+cylinder"),
        "{err}"
    );
    let snap = Dataset::open(&ds).unwrap().latest().unwrap();
    assert!(
        snap.tables.contains_key("model"),
        "the stages before it ran"
    );
    assert!(!snap.tables.contains_key("generated"), "nothing generated");
}

#[test]
fn held_out_placements_give_a_validation_curve_from_fixed_batches() {
    let s = Scratch::new("generate_validation");
    let ds = s.join("ds");
    // Two placements: validation = 2 leaves nothing to train on.
    let file = write_pipeline(
        &s.path,
        "gen",
        &pipeline(&ds, "steps = 20, validation = 2", "per_placement = 1"),
    );
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(
            "validation: 2 held-out placements leave none to train on (the trainset has 2)"
        ),
        "{}",
        stderr(&out)
    );

    let train = "steps = 20, log_every = 5, validation = 1, validation_batches = 3";
    rerun(&s, &ds, train, "per_placement = 1");
    let d = Dataset::open(&ds).unwrap();
    let curve = |d: &Dataset| {
        let f = multigrasp::store::query_dataset(
            d,
            "SELECT step, loss, val_loss FROM training_log ORDER BY step",
        )
        .unwrap()
        .frame;
        let col = |name: &str| -> Vec<f32> {
            column_strings(&f, name)
                .iter()
                .map(|v| v.parse().expect("a number, no nulls"))
                .collect()
        };
        (column_i64(&f, "step"), col("loss"), col("val_loss"))
    };
    let (steps, loss, val) = curve(&d);
    assert_eq!(steps, [5, 10, 15, 20]);
    assert!(val.iter().all(|v| v.is_finite() && *v > 0.0), "{val:?}");
    assert_ne!(val, loss, "the held-out loss is its own measurement");
    // The same batches every time: a forced rerun gives the same curve.
    let file = write_pipeline(&s.path, "gen", &pipeline(&ds, train, "per_placement = 1"));
    let out = cli(
        &s.path,
        &[
            "run",
            file.to_str().unwrap(),
            "--force",
            "generator",
            "--quiet",
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(curve(&Dataset::open(&ds).unwrap()).2, val);
    // Without validation the column is there and null, and the stage key has no new field.
    rerun(&s, &ds, "steps = 20, log_every = 5", "per_placement = 1");
    let d = Dataset::open(&ds).unwrap();
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM training_log WHERE val_loss IS NULL"
        ),
        4
    );
    let snap = d.latest().unwrap();
    let rec = &snap.stages[&snap.tables["training_log"].stage];
    assert!(rec.params.get("validation").is_none(), "{}", rec.params);
}
