//! Keypoint inverse kinematics: FK -> IK -> FK round trips, noise, unreachable targets,
//! determinism across thread counts.

use multigrasp::hand::{HandModel, PointSet, matrix_to_rot6d};
use multigrasp::ik::{IkOptions, Solver};
use multigrasp::math::Rng;
use nalgebra::{UnitQuaternion, Vector3};

/// A random state within the joint limits, the wrist anywhere within 30 cm, any rotation.
fn random_state(hand: &HandModel, rng: &mut Rng) -> Vec<f64> {
    let mut s = hand.zero_state();
    for c in 0..3 {
        s[c] = rng.range(-0.3, 0.3);
    }
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        rng.normal(),
        rng.normal(),
        rng.normal(),
        rng.normal(),
    ));
    s[3..9].copy_from_slice(&matrix_to_rot6d(q.to_rotation_matrix().matrix()));
    for (v, d) in s[9..].iter_mut().zip(&hand.dofs) {
        // Continuous joints have no limits: any angle of one turn.
        *v = rng.range(
            d.lower.max(-std::f64::consts::PI),
            d.upper.min(std::f64::consts::PI),
        );
    }
    s
}

fn keypoints(hand: &HandModel, set: &PointSet, state: &[f64]) -> Vec<f64> {
    let mut ws = hand.workspace();
    hand.forward(state, &mut ws);
    let mut x = vec![[0.0; 3]; set.len()];
    ws.transform(set, &mut x);
    x.into_iter().flatten().collect()
}

fn mean_distance(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() / 3;
    (0..n)
        .map(|i| {
            (Vector3::new(a[3 * i], a[3 * i + 1], a[3 * i + 2])
                - Vector3::new(b[3 * i], b[3 * i + 1], b[3 * i + 2]))
            .norm()
        })
        .sum::<f64>()
        / n as f64
}

#[test]
fn a_thousand_random_states_round_trip_within_a_tenth_of_a_millimetre() {
    let hand = HandModel::shadow_for_synthesis();
    let (set, _) = hand.keypoint_set();
    let mut rng = Rng::new(11);
    let targets: Vec<Vec<f64>> = (0..1000)
        .map(|_| keypoints(&hand, &set, &random_state(&hand, &mut rng)))
        .collect();
    let solver = Solver::new(&hand, &set, IkOptions::default());
    let out = solver.solve_batch(&targets);
    let mut errors: Vec<f64> = Vec::new();
    for (t, s) in targets.iter().zip(&out) {
        // The state is within limits, and the error it reports is its keypoints' own.
        for (v, d) in s.state[9..].iter().zip(&hand.dofs) {
            assert!(*v >= d.lower && *v <= d.upper, "{} = {v}", d.name);
        }
        let e = mean_distance(&keypoints(&hand, &set, &s.state), t);
        assert!((e - s.mean_error_m).abs() < 1e-12);
        errors.push(e);
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    errors.sort_by(f64::total_cmp);
    assert!(
        mean < 1e-4,
        "mean keypoint error {:.4} mm (median {:.4}, worst {:.3} mm)",
        mean * 1000.0,
        errors[500] * 1000.0,
        errors[999] * 1000.0
    );
}

#[test]
fn noisy_targets_fit_near_the_noise_floor() {
    let hand = HandModel::shadow_for_synthesis();
    let (set, _) = hand.keypoint_set();
    let mut rng = Rng::new(12);
    let mut clean = Vec::new();
    let targets: Vec<Vec<f64>> = (0..200)
        .map(|_| {
            let t = keypoints(&hand, &set, &random_state(&hand, &mut rng));
            clean.push(t.clone());
            // 2 mm of noise per keypoint (1.15 mm per coordinate: 2 mm in norm on average).
            t.iter()
                .map(|v| v + rng.normal() * 0.002 / 3f64.sqrt())
                .collect()
        })
        .collect();
    let out = Solver::new(&hand, &set, IkOptions::default()).solve_batch(&targets);
    let residual = out.iter().map(|s| s.mean_error_m).sum::<f64>() / out.len() as f64;
    let noise = targets
        .iter()
        .zip(&clean)
        .map(|(t, c)| mean_distance(t, c))
        .sum::<f64>()
        / targets.len() as f64;
    // The fit cannot be worse than the clean state's own distance to the noisy targets.
    assert!(
        residual <= noise && residual > 0.3 * noise,
        "residual {:.3} mm, noise {:.3} mm",
        residual * 1000.0,
        noise * 1000.0
    );
}

#[test]
fn unreachable_targets_end_finite_with_their_residual() {
    let hand = HandModel::shadow_for_synthesis();
    let (set, _) = hand.keypoint_set();
    let mut rng = Rng::new(13);
    let mut t = keypoints(&hand, &set, &random_state(&hand, &mut rng));
    // The last keypoint (a fingertip) 1 m away from the rest.
    let n = t.len();
    t[n - 3] += 1.0;
    let s = Solver::new(&hand, &set, IkOptions::default()).solve(&t);
    assert!(s.state.iter().all(|v| v.is_finite()), "{:?}", s.state);
    assert!(s.mean_error_m.is_finite() && s.max_error_m.is_finite());
    assert!(s.max_error_m > 0.5, "max error {}", s.max_error_m);
    assert!((mean_distance(&keypoints(&hand, &set, &s.state), &t) - s.mean_error_m).abs() < 1e-12);
    // Garbage in: NaN targets give a finite state too.
    let nan = vec![f64::NAN; n];
    let s = Solver::new(&hand, &set, IkOptions::default()).solve(&nan);
    assert!(s.state.iter().all(|v| v.is_finite()), "{:?}", s.state);
}

#[test]
fn the_same_targets_give_the_same_states_on_one_and_two_threads() {
    let hand = HandModel::shadow_for_synthesis();
    let (set, _) = hand.keypoint_set();
    let mut rng = Rng::new(14);
    let targets: Vec<Vec<f64>> = (0..64)
        .map(|_| keypoints(&hand, &set, &random_state(&hand, &mut rng)))
        .collect();
    let solve = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| Solver::new(&hand, &set, IkOptions::default()).solve_batch(&targets))
    };
    assert_eq!(solve(1), solve(2));
}

#[test]
fn another_urdf_hand_needs_no_code_change() {
    let s = crate::common::Scratch::new("iktri");
    let file = s.join("tri.urdf");
    std::fs::write(&file, crate::hand::THREE_FINGER).unwrap();
    let hand = multigrasp::scene::synthesis_hand(file.to_str().unwrap()).unwrap();
    let (set, _) = hand.keypoint_set();
    assert!(set.len() >= 4, "{} keypoints", set.len());
    let mut rng = Rng::new(15);
    let targets: Vec<Vec<f64>> = (0..200)
        .map(|_| keypoints(&hand, &set, &random_state(&hand, &mut rng)))
        .collect();
    let out = Solver::new(&hand, &set, IkOptions::default()).solve_batch(&targets);
    let mean = out.iter().map(|s| s.mean_error_m).sum::<f64>() / out.len() as f64;
    assert!(mean < 1e-4, "mean keypoint error {:.4} mm", mean * 1000.0);
}
