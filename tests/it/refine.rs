//! Refinement (Eq. 3): perturbed accepted grasps come back (PN under 2 mm, more grasps
//! holding every object than without the contact term; grasps further off with the wide
//! schedule, not the paper's; their force-closure error lower with the force-closure term),
//! unperturbed ones barely move, the
//! gradient of the refinement energy matches finite differences, a grasps table of another
//! dof count is refused; the stages write grasps-shaped tables that metrics and filter read.

use std::sync::{Arc, OnceLock};

use arrow_array::{ArrayRef, RecordBatch, UInt64Array};
use multigrasp::energy::Evaluator;
use multigrasp::math::Rng;
use multigrasp::metrics::{MetricsParams, grasp_geometry, grasp_metrics};
use multigrasp::refine::{Perturbation, RefineOptions, perturb, refine};
use multigrasp::scene::{HandSetup, Scene, Within, decode_grasp_states};
use multigrasp::store::{Dataset, query_dataset};
use multigrasp::synth::{Measures, SynthParams, Thresholds, synthesize_one};

use crate::common::*;

/// Scenes, and grasps by scene index.
type Fixture = (Vec<Scene>, Vec<(usize, Vec<f64>)>);

/// Accepted grasps of two pairs (the paper's full synthesis schedule, 7,500 steps of which
/// 6,000 annealed, no early stopping: refinement is judged on grasps as that schedule makes
/// them), with their scenes.
fn accepted() -> &'static Fixture {
    static CELL: OnceLock<Fixture> = OnceLock::new();
    CELL.get_or_init(|| {
        use rayon::prelude::*;
        let mut params = SynthParams {
            steps: 7500,
            mala_steps: 6000,
            ..SynthParams::default()
        };
        params.schedule.stop_above.clear();
        let hand = params.hand_setup().unwrap();
        let scenes = vec![
            pair_scene("cube", "cylinder", 11),
            pair_scene("duck", "pear", 5),
        ];
        let jobs: Vec<(usize, u64)> = (0..2)
            .flat_map(|s| (0..8u64).map(move |k| (s, 100 * s as u64 + k)))
            .collect();
        let grasps: Vec<(usize, Vec<f64>)> = jobs
            .par_iter()
            .with_max_len(1)
            .filter_map(|&(s, seed)| {
                let (p, _) = synthesize_one(&hand, &scenes[s], &params, seed);
                let m = Measures::of(&p.terms, 2);
                Thresholds::default()
                    .judge(&m)
                    .is_none()
                    .then_some((s, p.state))
            })
            .collect();
        assert!(grasps.len() >= 4, "only {} accepted", grasps.len());
        (scenes, grasps)
    })
}

fn hand() -> Arc<HandSetup> {
    SynthParams::default().hand_setup().unwrap()
}

/// Three perturbations of each grasp, each from its own seed (`seed` + 31 k + i).
fn perturbed(
    hand: &HandSetup,
    grasps: &[(usize, Vec<f64>)],
    p: &Perturbation,
    seed: u64,
) -> Vec<(usize, Vec<f64>)> {
    let limits: Vec<(f64, f64)> = hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    (0..3)
        .flat_map(|k| {
            let limits = &limits;
            grasps.iter().enumerate().map(move |(i, (s, g))| {
                let mut rng = Rng::new(seed + 31 * k + i as u64);
                (*s, perturb(g, p, limits, &mut rng))
            })
        })
        .collect()
}

/// Three perturbations of each grasp further off than the paper's tau: 10 mm, 5 degrees,
/// joints by up to 0.15 rad (a generator's samples are about 5 mm off per keypoint).
fn far_off(hand: &HandSetup, grasps: &[(usize, Vec<f64>)]) -> Vec<(usize, Vec<f64>)> {
    let far = Perturbation {
        pos_mm: 10.0,
        rot_deg: 5.0,
        joints_rad: 0.15,
    };
    perturbed(hand, grasps, &far, 900)
}

/// Mean keypoint displacement (m) between two sets of the same grasps.
fn mean_shift(hand: &HandSetup, a: &[(usize, Vec<f64>)], b: &[(usize, Vec<f64>)]) -> f64 {
    a.iter()
        .zip(b)
        .map(|((_, x), (_, y))| hand.keypoint_shift(x, y))
        .sum::<f64>()
        / a.len() as f64
}

/// Each grasp refined in its scene.
fn refined(
    hand: &HandSetup,
    scenes: &[Scene],
    set: &[(usize, Vec<f64>)],
    opts: &RefineOptions,
) -> Vec<(usize, Vec<f64>)> {
    set.iter()
        .map(|(s, g)| (*s, refine(hand, &scenes[*s], g, opts).state))
        .collect()
}

/// Median PN (mm), the share of grasps with two or more links on every object as the
/// metrics stage counts them (within 5 mm, penetrating links included), and the share with
/// two or more links *touching* every object (within 5 mm and no more than 1 mm inside).
fn quality(scenes: &[Scene], grasps: &[(usize, Vec<f64>)]) -> (f64, f64, f64) {
    let mp = MetricsParams {
        all_points_q1: false,
        ..Default::default()
    };
    let judge = mp.hand_setup().unwrap();
    let m: Vec<_> = grasps
        .iter()
        .map(|(s, g)| grasp_metrics(&judge, &scenes[*s], g, &mp))
        .collect();
    let mut pn: Vec<f64> = m.iter().map(|g| g.pen_mm).collect();
    pn.sort_by(f64::total_cmp);
    let held = m.iter().filter(|g| g.ratio >= 1.0).count() as f64 / m.len() as f64;
    let touching = grasps
        .iter()
        .filter(|(s, g)| {
            let scene = &scenes[*s];
            let mut ws = judge.model.workspace();
            judge.model.forward(g, &mut ws);
            grasp_geometry(&judge, scene, &ws, 0.005, Within::NearestPerLink).holds_touching(
                scene.bodies.len(),
                2,
                0.001,
            )
        })
        .count() as f64
        / grasps.len() as f64;
    (pn[pn.len() / 2], held, touching)
}

#[test]
fn refinement_repairs_perturbed_grasps_and_leaves_good_ones_alone() {
    let (scenes, grasps) = accepted();
    let hand = hand();
    let perturbed = perturbed(&hand, grasps, &Perturbation::default(), 500);
    let run = |opts: &RefineOptions, set: &[(usize, Vec<f64>)]| refined(&hand, scenes, set, opts);
    let opts = RefineOptions::default();
    let refined = run(&opts, &perturbed);
    let (pn_before, held_before, touch_before) = quality(scenes, &perturbed);
    let (pn_orig, held_orig, touch_orig) = quality(scenes, grasps);
    eprintln!(
        "original: {} grasps, PN {pn_orig:.2} mm, held {held_orig:.3}, touching {touch_orig:.3}",
        grasps.len()
    );
    let (pn_after, held_after, touch_after) = quality(scenes, &refined);
    // Without the contact term (penetration alone) fingers are pushed off the objects.
    let no_pull = run(
        &RefineOptions {
            contact_weight: 0.0,
            ..opts
        },
        &perturbed,
    );
    let (_, held_no_pull, touch_no_pull) = quality(scenes, &no_pull);
    eprintln!(
        "{} grasps: PN {pn_before:.2} -> {pn_after:.2} mm, held {held_before:.3} -> {held_after:.3} (without the contact term {held_no_pull:.3}), touching {touch_before:.3} -> {touch_after:.3} (without {touch_no_pull:.3})",
        perturbed.len()
    );
    assert!(pn_before > 2.0, "the perturbation penetrates: {pn_before}");
    assert!(pn_after < 2.0, "median PN after refinement {pn_after}");
    // The metrics count a penetrating link as a contact, so the perturbation (which pushes
    // fingers into one object as it pulls them from the other) inflates the share;
    // refinement brings it back to the originals' share, well above penetration alone.
    assert!(
        held_after >= held_orig,
        "original {held_orig}, refined {held_after}"
    );
    assert!(held_after > held_no_pull, "{held_no_pull} vs {held_after}");
    // Good grasps stay (mean keypoint displacement under 1 mm).
    let shift = mean_shift(&hand, grasps, &run(&opts, grasps));
    assert!(
        shift < 0.001,
        "unperturbed grasps moved {:.3} mm",
        shift * 1000.0
    );
    // Exactly 5 mm and 3 degrees.
    let (_, g0) = &grasps[0];
    let p0 = &perturbed[0].1;
    let moved = ((0..3).map(|c| (p0[c] - g0[c]).powi(2)).sum::<f64>()).sqrt();
    assert!((moved - 0.005).abs() < 1e-9, "{moved}");
    let r0 = multigrasp::hand::rot6d_to_matrix(&g0[3..9]);
    let r1 = multigrasp::hand::rot6d_to_matrix(&p0[3..9]);
    let angle = ((r1 * r0.transpose()).trace() - 1.0).clamp(-2.0, 2.0) / 2.0;
    assert!(
        (angle.acos().to_degrees() - 3.0).abs() < 1e-6,
        "{}",
        angle.acos().to_degrees()
    );
}

#[test]
fn the_wide_schedule_brings_back_grasps_the_papers_cannot() {
    // Grasps further off than the paper's tau (10 mm and 5 degrees, the joints by up to
    // 0.15 rad; a generator's samples are about 5 mm off per keypoint): the paper's
    // schedule takes them out of the objects but cannot pull the fingers back, the wide one
    // (tau from 40 mm) does.
    let (scenes, grasps) = accepted();
    let hand = hand();
    let perturbed = far_off(&hand, grasps);
    let run = |opts: &RefineOptions| refined(&hand, scenes, &perturbed, opts);
    let (pn_paper, _, touch_paper) = quality(scenes, &run(&RefineOptions::default()));
    let (pn_wide, _, touch_wide) = quality(scenes, &run(&RefineOptions::wide()));
    let (pn_before, _, touch_before) = quality(scenes, &perturbed);
    eprintln!(
        "{} grasps: PN {pn_before:.2} mm, touching {touch_before:.3}; paper's schedule PN {pn_paper:.2}, touching {touch_paper:.3}; wide PN {pn_wide:.2}, touching {touch_wide:.3}",
        perturbed.len()
    );
    // Good grasps move more than with the paper's schedule (they are pulled onto the
    // surface from 40 mm): the wide schedule is for samples, not for finished grasps.
    let shift = mean_shift(
        &hand,
        grasps,
        &refined(&hand, scenes, grasps, &RefineOptions::wide()),
    );
    eprintln!(
        "unperturbed grasps move {:.2} mm with the wide schedule",
        shift * 1e3
    );
    assert!(pn_wide < 2.0, "median PN after the wide schedule {pn_wide}");
    assert!(
        touch_wide > touch_paper + 0.2,
        "touching every object: paper {touch_paper}, wide {touch_wide}"
    );
}

#[test]
fn the_force_closure_term_closes_what_the_contact_pull_leaves_open() {
    // The wide schedule with and without synthesis's force-closure term (and the distance
    // of its contacts) on grasps 10 mm / 5 degrees off: the term lowers the force-closure
    // error of each object's four nearest links and keeps PN under 2 mm.
    let (scenes, grasps) = accepted();
    let hand = hand();
    let perturbed = far_off(&hand, grasps);
    let with = RefineOptions::wide();
    assert!(with.fc_weight > 0.0);
    let without = RefineOptions {
        fc_weight: 0.0,
        fc_dis_weight: 0.0,
        ..with
    };
    // E_FC of a set on the nearest links (no iteration: the contacts chosen, the terms taken).
    let fc_error = |set: &[(usize, Vec<f64>)]| {
        let look = RefineOptions {
            iterations: 0,
            ..with
        };
        set.iter()
            .map(|(s, g)| refine(&hand, &scenes[*s], g, &look).after.fc_max(2))
            .sum::<f64>()
            / set.len() as f64
    };
    let (a, b) = (
        refined(&hand, scenes, &perturbed, &with),
        refined(&hand, scenes, &perturbed, &without),
    );
    let (fc_with, fc_without, fc_orig) = (fc_error(&a), fc_error(&b), fc_error(grasps));
    let (pn_with, _, touch_with) = quality(scenes, &a);
    let (pn_without, _, touch_without) = quality(scenes, &b);
    eprintln!(
        "{} grasps: mean E_FC (nearest links) accepted {fc_orig:.3}, refined with the term {fc_with:.3}, without {fc_without:.3}; PN {pn_with:.2} / {pn_without:.2} mm, touching {touch_with:.3} / {touch_without:.3}",
        perturbed.len()
    );
    assert!(
        fc_with < 0.8 * fc_without,
        "E_FC with the term {fc_with}, without {fc_without}"
    );
    assert!(pn_with < 2.0, "median PN with the term {pn_with}");
}

#[test]
fn the_refinement_gradient_matches_finite_differences() {
    let (scenes, grasps) = accepted();
    let hand = hand();
    // The joint-limit term has a kink at the limits the perturbation clamps to; its
    // gradient is checked with synthesis's.
    let opts = RefineOptions {
        joints_weight: 0.0,
        ..Default::default()
    };
    let limits: Vec<(f64, f64)> = hand.model.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let mut checked = 0;
    for (k, (s, g)) in grasps.iter().take(4).enumerate() {
        let state = perturb(
            g,
            &Perturbation::default(),
            &limits,
            &mut Rng::new(k as u64),
        );
        // tau 3 mm: more candidates in the band, so the contact term is exercised.
        let mut eval = Evaluator::new(&hand, &scenes[*s], opts.energy_options(0.003));
        let mut grad = vec![0.0; state.len()];
        let t = eval.evaluate(&state, &[], Some(&mut grad));
        assert!(t.pull_points > 0, "no candidate within tau");
        let eps = 1e-7;
        for c in [0, 1, 2, 4, 9, 12, 17, 24] {
            let mut sp = state.clone();
            sp[c] += eps;
            let mut sm = state.clone();
            sm[c] -= eps;
            let fd = (eval.evaluate(&sp, &[], None).total - eval.evaluate(&sm, &[], None).total)
                / (2.0 * eps);
            let scale = fd.abs().max(grad[c].abs()).max(1.0);
            // A candidate crossing tau or the surface within eps makes a jump: skip those.
            if (fd - grad[c]).abs() > 0.05 * scale && (fd - grad[c]).abs() > 1e3 * eps * scale {
                let jump = (eval.evaluate(&sp, &[], None).pull_points
                    != eval.evaluate(&sm, &[], None).pull_points)
                    as usize;
                assert!(jump == 1, "coordinate {c}: analytic {} vs fd {fd}", grad[c]);
                continue;
            }
            checked += 1;
        }
    }
    assert!(checked >= 24, "only {checked} coordinates checked");
}

#[test]
fn a_grasps_table_of_another_dof_count_is_refused() {
    let hand = hand();
    let n = 1;
    let f = |v: Vec<f32>, len: usize| -> ArrayRef {
        Arc::new(multigrasp::store::vector_column(v, len)) as ArrayRef
    };
    let batch = RecordBatch::try_from_iter(vec![
        (
            "grasp_id",
            Arc::new(UInt64Array::from(vec![1u64; n])) as ArrayRef,
        ),
        ("wrist_pos", f(vec![0.0; 3], 3)),
        ("wrist_rot", f(vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0], 6)),
        ("q", f(vec![0.0; 20], 20)),
    ])
    .unwrap();
    let e = decode_grasp_states(&batch, &hand.model, "perturbed")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("the grasps of table \"perturbed\" have 20 joint values")
            && e.contains("22 dofs"),
        "{e}"
    );
}

#[test]
fn perturb_and_refine_stages_feed_metrics_and_filter() {
    let s = Scratch::new("refinestages");
    let ds = s.join("ds");
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 6, steps = 400, mala_steps = 300 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"perturbed\"\nkind = \"perturb\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ accepted_only = false }}\n\n\
         [[stage]]\nid = \"refined\"\nkind = \"refine\"\ninputs = {{ grasps = \"perturbed\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ iterations = 20 }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"refined\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ source = \"refined\" }}\n\n\
         [[stage]]\nid = \"refiltered\"\nkind = \"filter\"\ninputs = {{ grasps = \"refined\" }}\n\
         outputs = {{ filtered = \"refined_filtered\" }}\n",
        header("refst", &ds, 3)
    );
    let file = write_pipeline(&s.path, "refst", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let d = Dataset::open(&ds).unwrap();
    // One derived row per parent, ids new, parents kept, sources set.
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM refined r JOIN perturbed p ON r.parent_grasp_id = p.grasp_id \
             WHERE r.source = 'refined' AND p.source = 'perturbed' AND r.grasp_id <> p.grasp_id"
        ),
        6
    );
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM perturbed p JOIN filtered f ON p.parent_grasp_id = f.grasp_id \
             WHERE p.placement_id = f.placement_id AND p.hand_hash = f.hand_hash"
        ),
        6
    );
    assert_eq!(
        query_count(
            &d,
            "SELECT count(*) AS n FROM metrics WHERE source = 'refined'"
        ),
        6
    );
    assert_eq!(
        query_count(&d, "SELECT count(*) AS n FROM refined_filtered"),
        6
    );
    // The stored energy terms are those of the stored states: refinement lowered the
    // penetration of the perturbed grasps.
    let sum = |table: &str| -> f64 {
        let q = query_dataset(&d, &format!("SELECT sum(e_pen) AS s FROM {table}")).unwrap();
        q.frame
            .column("s")
            .unwrap()
            .get(0)
            .unwrap()
            .extract::<f64>()
            .unwrap()
    };
    let (before, after) = (sum("perturbed"), sum("refined"));
    assert!(after < before, "{before} -> {after}");
    // Same pipeline, same rows: a second run recomputes nothing.
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("0 ran") || stdout(&out).contains("0 ran"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn bad_refinement_parameters_are_refused() {
    let s = Scratch::new("refinebad");
    let ds = s.join("ds");
    for (name, params, expect) in [
        ("nan", "step_m = nan", "params.step_m"),
        ("tau", "tau_start_mm = -1.0", "params.tau_start_mm"),
        ("weight", "contact_weight = -5.0", "params.contact_weight"),
        ("unknown", "tau_mm = 2.0", "tau_mm"),
    ] {
        let text = format!(
            "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
             [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
             params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
             [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ proposals = 2, steps = 5, mala_steps = 5 }}\n\n\
             [[stage]]\nid = \"refined\"\nkind = \"refine\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ {params} }}\n",
            header("refbad", &ds, 3)
        );
        let file = write_pipeline(&s.path, name, &text);
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {}", stderr(&out));
        assert!(stderr(&out).contains(expect), "{name}: {}", stderr(&out));
        assert!(!ds.exists(), "{name}: nothing written");
    }
}
