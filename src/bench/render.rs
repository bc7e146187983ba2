//! `multigrasp bench render`: a 640 x 480 picture of a two-object grasp (meshing of the
//! objects' surfaces included on the first, cached after), and a 4 x 4 contact sheet of 320
//! x 240 tiles (16 grasps: pictures built, rendered, tiled), on all cores.

use std::time::Instant;

use rayon::prelude::*;

use super::synth::{default_models, scenes};
use super::{BenchOptions, Figure, median};
use crate::synth::{SynthParams, synthesize_one};
use crate::viz::sheet::contact_sheet;
use crate::viz::{Picture, RenderOptions, View, approach_of, camera_for, render};

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let runs = opts.runs.max(1);
    let models = default_models()?;
    let synth = SynthParams {
        steps: 300,
        mala_steps: 250,
        ..SynthParams::default()
    };
    let scenes = scenes(&models, synth.object_points)?;
    let hand = synth.hand_setup().map_err(|e| anyhow::anyhow!("{e}"))?;
    if opts.verbose {
        eprintln!(
            "16 grasps (300 synthesis steps each) over {} scenes...",
            scenes.len()
        );
    }
    let grasps: Vec<(usize, Vec<f64>)> = (0..16usize)
        .into_par_iter()
        .map(|i| {
            let s = i % scenes.len();
            (
                s,
                synthesize_one(&hand, &scenes[s], &synth, 7_000 + i as u64)
                    .0
                    .state,
            )
        })
        .collect();
    let one = RenderOptions::default();
    let (s0, state0) = &grasps[0];
    let t = Instant::now();
    let picture = Picture::of_grasp(&hand.model, state0, &scenes[*s0]);
    let cam = camera_for(
        &picture,
        View::Front,
        approach_of(&hand.model, state0),
        &one,
    );
    let img = render(&picture, &cam, &one);
    let first = t.elapsed().as_secs_f64();
    std::hint::black_box(&img);
    let mut times = Vec::new();
    for _ in 0..runs.max(3) {
        let t = Instant::now();
        let picture = Picture::of_grasp(&hand.model, state0, &scenes[*s0]);
        let cam = camera_for(
            &picture,
            View::Front,
            approach_of(&hand.model, state0),
            &one,
        );
        std::hint::black_box(render(&picture, &cam, &one));
        times.push(t.elapsed().as_secs_f64());
    }
    let single = median(&mut times);
    if opts.verbose {
        eprintln!(
            "640x480, {} triangles: {:.3} s (first, meshing included: {first:.3} s)",
            picture.triangles(),
            single
        );
    }
    let tile = RenderOptions {
        width: 320,
        height: 240,
        ..RenderOptions::default()
    };
    let mut sheets = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let tiles: Vec<_> = grasps
            .iter()
            .enumerate()
            .map(|(i, (s, state))| {
                let p = Picture::of_grasp(&hand.model, state, &scenes[*s]);
                let cam = camera_for(&p, View::Front, approach_of(&hand.model, state), &tile);
                (render(&p, &cam, &tile), format!("grasp {i}"))
            })
            .collect();
        std::hint::black_box(contact_sheet(&tiles, 4));
        sheets.push(t.elapsed().as_secs_f64());
    }
    let sheet = median(&mut sheets);
    if opts.verbose {
        eprintln!("4x4 sheet of 320x240 tiles: {sheet:.3} s");
    }
    Ok(vec![
        Figure::new("render", "png_640x480_s", single, "s"),
        Figure::new("render", "first_640x480_s", first, "s"),
        Figure::new("render", "triangles", picture.triangles() as f64, "1"),
        Figure::new("render", "sheet_4x4_s", sheet, "s"),
    ])
}
