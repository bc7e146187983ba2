//! `multigrasp bench metrics`: Q1 of two-object grasps with 4 contacts per object and 8-edge
//! friction pyramids (64 wrenches per grasp, two 6-D hulls), on one thread. Contacts are
//! surface samples of the cube and the cylinder chosen in opposing pairs (so that most
//! sets are in force closure and the hull search runs to its end).

use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;

use super::{BenchOptions, Figure, median};
use crate::math::Rng;
use crate::metrics::{Contact, q1};
use crate::object::{CompileOptions, default_objects};

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let models: Vec<_> = default_objects()
        .into_iter()
        .filter(|d| d.name == "cube" || d.name == "cylinder")
        .map(|d| d.compile(Path::new("."), &CompileOptions::default()))
        .collect::<Result<_, _>>()?;
    let n = opts.size.unwrap_or(2000) as usize;
    let mut rng = Rng::new(7);
    // Contact sets: two opposing pairs per object (along two random directions).
    let grasps: Vec<Vec<Vec<Contact>>> = (0..n)
        .map(|_| {
            models
                .iter()
                .map(|m| {
                    let mut cs = Vec::with_capacity(4);
                    for _ in 0..2 {
                        let d = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
                        let hi = m
                            .surface
                            .iter()
                            .max_by(|a, b| a.1.dot(&d).total_cmp(&b.1.dot(&d)))
                            .expect("samples");
                        let lo = m
                            .surface
                            .iter()
                            .min_by(|a, b| a.1.dot(&d).total_cmp(&b.1.dot(&d)))
                            .expect("samples");
                        cs.push(Contact {
                            pos: hi.0,
                            normal: hi.1,
                        });
                        cs.push(Contact {
                            pos: lo.0,
                            normal: lo.1,
                        });
                    }
                    cs
                })
                .collect()
        })
        .collect();
    let mut rates = Vec::new();
    let mut positive = 0;
    for run in 0..opts.runs.max(1) {
        let t = Instant::now();
        positive = 0;
        for g in &grasps {
            let q = g
                .iter()
                .zip(&models)
                .map(|(cs, m)| q1(cs, &m.centre, m.radius, 0.5, 8))
                .fold(f64::INFINITY, f64::min);
            if q > 0.0 {
                positive += 1;
            }
            std::hint::black_box(q);
        }
        let rate = n as f64 / t.elapsed().as_secs_f64();
        if opts.verbose {
            eprintln!("run {}: {rate:.0} grasps/s", run + 1);
        }
        rates.push(rate);
    }
    Ok(vec![
        Figure::new("metrics", "q1_grasps_per_s", median(&mut rates), "1/s"),
        Figure::new("metrics", "objects_per_grasp", 2.0, "objects"),
        Figure::new("metrics", "contacts_per_object", 4.0, "contacts"),
        Figure::new("metrics", "cone_edges", 8.0, "edges"),
        Figure::new(
            "metrics",
            "force_closure_fraction",
            positive as f64 / n as f64,
            "fraction",
        ),
        Figure::new("metrics", "threads", 1.0, "threads"),
    ])
}
