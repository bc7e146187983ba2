//! The energy's shortcuts keep its values: the "surely outside" bound never skips a point
//! inside a shape, the samples' grid finds every sample a sphere holds, and the evaluator's
//! penetration terms equal a brute-force sum over every point, link and object.

use std::path::Path;

use multigrasp::energy::{EnergyOptions, Evaluator};
use multigrasp::math::Rng;
use multigrasp::object::{
    CompileOptions, ObjectModel, default_objects, held_out_objects, icosphere,
};
use multigrasp::scene::{Buckets, HandSetup};
use multigrasp::synth::{InitOptions, initial_proposal};
use nalgebra::Vector3;

use crate::common::*;

/// Every catalog and held-out shape, and a mesh (queried through its grid).
fn shapes() -> Vec<ObjectModel> {
    let s = Scratch::new("bound-mesh");
    let (v, f) = icosphere(0.03, 3);
    let file = s.join("ico.obj");
    crate::objects::write_obj(&file, &v, &f);
    let mut defs = default_objects();
    defs.extend(held_out_objects());
    defs.push(crate::meshes::mesh_def("ico", &file));
    defs.iter()
        .map(|d| {
            d.compile(Path::new("."), &CompileOptions::default())
                .unwrap()
        })
        .collect()
}

#[test]
fn the_outside_bound_never_skips_a_point_inside_and_skips_most_far_ones() {
    for m in shapes() {
        let b = m.outside_bound();
        let (lo, hi) = m.sdf.bounds();
        let (lo, hi) = (lo - Vector3::repeat(0.02), hi + Vector3::repeat(0.02));
        let mut rng = Rng::new(3);
        let (mut far, mut far_skipped, mut near) = (0, 0, 0);
        for _ in 0..60_000 {
            let p = Vector3::new(
                rng.range(lo.x, hi.x),
                rng.range(lo.y, hi.y),
                rng.range(lo.z, hi.z),
            );
            let d = m.sdf.distance(&p);
            let skipped = b.surely_outside(&p);
            assert!(
                !skipped || d > 0.0,
                "{}: {p:?} (d = {d}) skipped as surely outside",
                m.def.name
            );
            if d > 2.0 * b.slack {
                far += 1;
                far_skipped += usize::from(skipped);
            }
            near += usize::from(d.abs() < 1e-3);
        }
        // Useful: points a little beyond the slack are skipped, nearly all of them.
        assert!(
            far_skipped as f64 >= 0.95 * far as f64,
            "{}: skipped {far_skipped} of {far} points farther than {:.1} mm",
            m.def.name,
            2e3 * b.slack
        );
        assert!(near > 0, "{}: the samples reach the surface", m.def.name);
        // The slack grows with the measured Lipschitz constant: the duck's composite
        // SDF has 6.7 (a true distance 1), so its points are skipped from 12 mm out.
        assert!(
            b.lipschitz >= 1.0 && b.slack < 0.002 * b.lipschitz,
            "{}: Lipschitz {}, slack {}",
            m.def.name,
            b.lipschitz,
            b.slack
        );
    }
}

#[test]
fn the_samples_grid_finds_every_sample_within_a_sphere() {
    let mut rng = Rng::new(9);
    let points: Vec<[f64; 3]> = (0..500)
        .map(|_| {
            [
                rng.range(-0.05, 0.05),
                rng.range(-0.05, 0.05),
                rng.range(0.0, 0.08),
            ]
        })
        .collect();
    let grid = Buckets::new(&points, 0.01);
    for _ in 0..300 {
        let c = Vector3::new(
            rng.range(-0.08, 0.08),
            rng.range(-0.08, 0.08),
            rng.range(-0.03, 0.11),
        );
        let r = rng.range(0.001, 0.04);
        let mut found = vec![false; points.len()];
        grid.near(&c, r, |i| {
            assert!(!found[i], "point {i} reported twice");
            found[i] = true;
        });
        for (i, p) in points.iter().enumerate() {
            if (Vector3::from(*p) - c).norm_squared() <= r * r {
                assert!(found[i], "point {i} within {r} of {c:?} not found");
            }
        }
    }
}

#[test]
fn penetration_terms_equal_a_brute_force_sum_over_every_point_and_link() {
    let hand = HandSetup::new(multigrasp::hand::HandModel::shadow_for_synthesis(), 800, 10);
    let init = InitOptions {
        standoff_min: -0.01,
        standoff_max: 0.03,
        ..Default::default()
    };
    let mut checked = (0, 0);
    for (k, (a, b)) in [("cube", "cylinder"), ("duck", "bulb"), ("camera", "pear")]
        .iter()
        .enumerate()
    {
        let scene = pair_scene(a, b, 20 + k as u64);
        let mut eval = Evaluator::new(&hand, &scene, EnergyOptions::default());
        for seed in 0..25 {
            let mut rng = Rng::new(100 * k as u64 + seed);
            let (state, contacts) = initial_proposal(&hand, &scene, &init, 4, &mut rng);
            let t = eval.evaluate(&state, &contacts, None);
            // Brute force: every penetration point against every object, every object
            // sample against every link primitive.
            let mut ws = hand.model.workspace();
            hand.model.forward(&state, &mut ws);
            let mut world = vec![[0.0; 3]; hand.pen_points.len()];
            ws.transform(&hand.pen_points, &mut world);
            let (mut pen_hand, mut table, mut deepest) = (0.0, 0.0, 0.0f64);
            for x in &world {
                if x[2] < 0.0 {
                    table -= x[2];
                }
                for body in &scene.bodies {
                    let d = body.sdf_world(&Vector3::from(*x)).0;
                    if d < 0.0 {
                        pen_hand -= d;
                        deepest = deepest.max(-d);
                    }
                }
            }
            let mut pen_object = 0.0;
            for body in &scene.bodies {
                for s in &body.surface {
                    let sw = Vector3::from(*s);
                    let mut best: Option<f64> = None;
                    for (l, link) in hand.model.links.iter().enumerate() {
                        let local = ws.rot[l].transpose() * (sw - ws.pos[l]);
                        for prim in &link.geometry {
                            let d = prim.sdf_link(&local).0;
                            if d < 0.0 && best.is_none_or(|b| d < b) {
                                best = Some(d);
                            }
                        }
                    }
                    if let Some(d) = best {
                        pen_object -= d;
                        deepest = deepest.max(-d);
                    }
                }
            }
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + x.abs());
            assert!(
                close(t.pen_hand_m, pen_hand),
                "{a}+{b} {seed}: {} vs {pen_hand}",
                t.pen_hand_m
            );
            assert!(
                close(t.table_m, table),
                "{a}+{b} {seed}: {} vs {table}",
                t.table_m
            );
            assert!(
                close(t.pen_object_m, pen_object),
                "{a}+{b} {seed}: {} vs {pen_object}",
                t.pen_object_m
            );
            assert!(close(t.max_pen_m, deepest), "{a}+{b} {seed}");
            checked.0 += usize::from(pen_hand > 0.0);
            checked.1 += usize::from(pen_object > 0.0);
        }
    }
    // The states do press into the objects, both ways.
    assert!(checked.0 >= 10 && checked.1 >= 10, "{checked:?}");
}
