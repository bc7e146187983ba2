//! Benchmarks behind `multigrasp bench NAME`: each returns figures (metric, value, unit)
//! measured on the real code paths, as medians over several runs. Build with `--release`.
//!
//! Files: `store` (write + commit throughput, query latency), `kinematics` (hand FK and
//! gradient), `sdf` (object distance queries and grid baking), `decompose` (convex decomposition), `ik` (keypoint inverse kinematics), `refine` (grasp refinement), `generate` (the diffusion generator), `synth` (grasp synthesis), `defaults` (the synthesis defaults
//! against their alternatives), `metrics` (Q1), `alloc`
//! (allocation counting), `sim` (MuJoCo rollouts), `rl` (the lifting environment and PPO), `render` (pictures). Later areas add theirs here.

pub mod alloc;
mod decompose;
mod defaults;
mod generate;
mod ik;
mod kinematics;
mod metrics;
mod refine;
mod render;
mod rl;
mod sdf;
mod sim;
mod store;
mod synth;
mod trace;

/// One measured figure.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Figure {
    /// Benchmark name.
    pub bench: String,
    /// What was measured.
    pub metric: String,
    /// The value.
    pub value: f64,
    /// Its unit.
    pub unit: String,
}

impl Figure {
    /// A figure of benchmark `bench`.
    pub fn new(bench: &str, metric: &str, value: f64, unit: &str) -> Figure {
        Figure {
            bench: bench.to_string(),
            metric: metric.to_string(),
            value,
            unit: unit.to_string(),
        }
    }
}

/// Settings common to every benchmark.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Repetitions; figures are medians.
    pub runs: usize,
    /// Problem size, when the benchmark has one (rows for `store`).
    pub size: Option<u64>,
    /// Worker threads (default: all cores).
    pub jobs: Option<usize>,
    /// Scratch directory (default: the system temp directory).
    pub dir: Option<std::path::PathBuf>,
    /// Progress lines on stderr.
    pub verbose: bool,
}

/// Benchmark names with one line each.
pub const BENCHES: &[(&str, &str)] = &[
    (
        "store",
        "write + commit 1,000,000 grasp-like rows; filter + group-by query over them",
    ),
    (
        "kinematics",
        "Shadow Hand FK + 1,500 link points + full gradient to (p, rot6d, q), one thread",
    ),
    (
        "sdf",
        "SDF queries (mesh grid, composites; one thread); 64^3 bakes of closed and open meshes",
    ),
    (
        "decompose",
        "how each catalog object enters MuJoCo: primitives, or VHACD pieces, error and time",
    ),
    (
        "metrics",
        "metrics stage work per synthesized grasp (FK, contacts, PN, Q1); Q1 alone; one thread",
    ),
    (
        "synth",
        "grasp synthesis: accepted grasps per CPU-hour and their quality (default and paper schedules); hand-steps/s; memory",
    ),
    (
        "synth-trace",
        "experiment: per-proposal energies at checkpoints and final verdicts, as JSON lines",
    ),
    (
        "ik",
        "keypoint inverse kinematics: 2,000 reachable Shadow Hand targets on both cores",
    ),
    (
        "refine",
        "grasp refinement (Eq. 3): 256 perturbed grasps of 2 objects on both cores; PN, contacts",
    ),
    (
        "generate",
        "diffusion generator: training samples/s at batch 64; 256 grasps (sample, IK, refine); memory",
    ),
    (
        "defaults",
        "synthesis defaults vs alternatives on the same 256 proposals: yield, Q1, PN, Div",
    ),
    (
        "sim",
        "MuJoCo rollouts: steps/s per core (hand + 2 objects, 200 Hz); 512 grasps x 5 attempts",
    ),
    (
        "render",
        "pictures: a 640x480 render of a two-object grasp; a 4x4 contact sheet of 320x240 tiles",
    ),
    (
        "rl",
        "lifting environment + PPO: control steps/s of 512 environments, update time, memory; evaluation and training geometry",
    ),
];

/// Runs benchmark `name`, on `opts.jobs` worker threads when set (its own pool; the
/// global one otherwise).
pub fn run(name: &str, opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    match opts.jobs {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build()?
            .install(|| run_here(name, opts)),
        None => run_here(name, opts),
    }
}

fn run_here(name: &str, opts: &BenchOptions) -> anyhow::Result<Vec<Figure>> {
    match name {
        "store" => store::bench(opts),
        "kinematics" => kinematics::bench(opts),
        "sdf" => sdf::bench(opts),
        "decompose" => decompose::bench(opts),
        "synth" => synth::bench(opts),
        "synth-trace" => trace::bench(opts),
        "metrics" => metrics::bench(opts),
        "defaults" => defaults::bench(opts),
        "ik" => ik::bench(opts),
        "refine" => refine::bench(opts),
        "generate" => generate::bench(opts),
        "sim" => sim::bench(opts),
        "rl" => rl::bench(opts),
        "render" => render::bench(opts),
        _ => anyhow::bail!(
            "unknown benchmark {name:?} (benchmarks: {})",
            BENCHES.iter().map(|b| b.0).collect::<Vec<_>>().join(", ")
        ),
    }
}

/// The median of some values (the mean of the middle two for an even count).
pub fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}
