//! `multigrasp bench decompose`: how each catalog and held-out object enters the simulator
//! under the default settings (8 pieces at most, 2 mm error bound): MuJoCo primitives, or a
//! VHACD convex decomposition with its piece count, its one-sided Hausdorff error and the
//! time to compute it (once per object and process; one thread).

use std::path::Path;
use std::time::Instant;

use super::{BenchOptions, Figure, median};
use crate::object::{CompileOptions, default_objects, held_out_objects};
use crate::sim::{SimOptions, collision_geometry};

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let sim = SimOptions::default();
    let mut figures = Vec::new();
    for def in default_objects().into_iter().chain(held_out_objects()) {
        let compiled = def.compile(Path::new("."), &CompileOptions::default())?;
        let mut times = Vec::new();
        let mut result = (0, None);
        for _ in 0..opts.runs.max(1) {
            let mut m = compiled.clone();
            m.pieces_cache = Default::default();
            let t = Instant::now();
            result = collision_geometry(&m, &sim);
            times.push(t.elapsed().as_secs_f64());
        }
        let name = &def.name;
        match &result {
            (n, None) => {
                if opts.verbose {
                    eprintln!("{name}: {n} MuJoCo primitive(s)");
                }
                figures.push(Figure::new(
                    "decompose",
                    &format!("{name}_primitives"),
                    *n as f64,
                    "geoms",
                ));
            }
            (n, Some(d)) => {
                let t = median(&mut times);
                if opts.verbose {
                    eprintln!(
                        "{name}: {n} convex piece(s), error {:.2} mm, {t:.2} s",
                        d.error * 1e3
                    );
                }
                figures.push(Figure::new(
                    "decompose",
                    &format!("{name}_pieces"),
                    *n as f64,
                    "pieces",
                ));
                figures.push(Figure::new(
                    "decompose",
                    &format!("{name}_error_mm"),
                    d.error * 1e3,
                    "mm",
                ));
                figures.push(Figure::new("decompose", &format!("{name}_s"), t, "s"));
            }
        }
    }
    Ok(figures)
}
