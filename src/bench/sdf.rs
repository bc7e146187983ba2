//! `multigrasp bench sdf`: signed distance + gradient queries per second on one thread,
//! for a mesh SDF grid (an icosphere at resolution 64, trilinear) and for the analytic
//! composite catalog objects (duck: smooth union of three transformed ellipsoids; camera:
//! union of a rounded box and a transformed cylinder); and the time to bake a 64^3 grid of
//! a closed and of an open 5,000-triangle mesh (repair and winding-number sign included) on
//! all threads.

use std::path::Path;
use std::time::Instant;

use nalgebra::Vector3;

use super::{BenchOptions, Figure, median};
use crate::math::Rng;
use crate::object::{CompileOptions, Repair, Sdf, TriMesh, VoxelGrid, default_objects, icosphere};

fn rate(sdf: &Sdf, points: &[Vector3<f64>], runs: usize) -> f64 {
    let mut rates = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        let mut acc = 0.0;
        for p in points {
            let (d, g) = sdf.eval(p);
            acc += d + g.x;
        }
        std::hint::black_box(acc);
        rates.push(points.len() as f64 / t.elapsed().as_secs_f64());
    }
    median(&mut rates)
}

pub(super) fn bench(opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    let n = opts.size.unwrap_or(2_000_000) as usize;
    let runs = opts.runs.max(1);
    let mut rng = Rng::new(3);
    let (v, f) = icosphere(0.03, 4);
    let (mesh, _) = TriMesh::new(Path::new("<icosphere>"), v, f)?;
    let (lo, hi) = mesh.bounds();
    let grid = VoxelGrid::sample(lo, hi, 0.01, 64, &|p| mesh.signed_distance(p).0);
    let grid = Sdf::Grid(std::sync::Arc::new(grid));
    let in_box = |rng: &mut Rng, lo: Vector3<f64>, hi: Vector3<f64>| -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.range(lo.x, hi.x),
                    rng.range(lo.y, hi.y),
                    rng.range(lo.z, hi.z),
                )
            })
            .collect()
    };
    let pts = in_box(&mut rng, lo, hi);
    let grid_rate = rate(&grid, &pts, runs);
    if opts.verbose {
        eprintln!("grid (64^3 icosphere): {:.1} M queries/s", grid_rate / 1e6);
    }
    let mut figures = vec![Figure::new("sdf", "grid_queries_per_s", grid_rate, "1/s")];
    for name in ["duck", "camera"] {
        let def = default_objects()
            .into_iter()
            .find(|d| d.name == name)
            .expect("catalog object");
        let m = def.compile(Path::new("."), &CompileOptions::default())?;
        let (lo, hi) = m.sdf.bounds();
        let pts = in_box(&mut rng, lo, hi);
        let r = rate(&m.sdf, &pts, runs);
        if opts.verbose {
            eprintln!("{name} (analytic composite): {:.1} M queries/s", r / 1e6);
        }
        figures.push(Figure::new(
            "sdf",
            &format!("{name}_queries_per_s"),
            r,
            "1/s",
        ));
    }
    // Baking: the level-4 icosphere (5,120 triangles), closed and with a hole of 20 faces.
    let (v, f) = icosphere(0.03, 4);
    let mut open = f.clone();
    open.drain(100..120);
    for (name, faces) in [("closed", f.clone()), ("open", open)] {
        let mut times = Vec::new();
        for _ in 0..runs {
            let t = Instant::now();
            let (mesh, _) = TriMesh::with_repair(
                Path::new("<icosphere>"),
                v.clone(),
                faces.clone(),
                Repair::Auto,
            )?;
            let (lo, hi) = mesh.bounds();
            let margin = 0.1 * (hi - lo).max() + 0.005;
            let grid = VoxelGrid::sample(lo, hi, margin, 64, &|p| mesh.signed_distance(p).0);
            std::hint::black_box(grid.bytes());
            times.push(t.elapsed().as_secs_f64());
        }
        let t = median(&mut times);
        if opts.verbose {
            eprintln!(
                "bake 64^3, {name} mesh of {} triangles: {t:.3} s",
                faces.len()
            );
        }
        figures.push(Figure::new("sdf", &format!("bake_{name}_mesh_s"), t, "s"));
    }
    let sphere = Sdf::Sphere(0.03);
    let pts = in_box(&mut rng, Vector3::repeat(-0.04), Vector3::repeat(0.04));
    figures.push(Figure::new(
        "sdf",
        "sphere_queries_per_s",
        rate(&sphere, &pts, runs),
        "1/s",
    ));
    figures.push(Figure::new("sdf", "threads", 1.0, "threads"));
    Ok(figures)
}
