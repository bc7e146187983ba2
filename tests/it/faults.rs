//! Faults at every stage kind: `multigrasp run` killed (SIGKILL) at many random moments of
//! a small pipeline that has every shipped stage kind, the dataset on a full disk at several
//! points, a read-only dataset and one whose `_meta` is gone. After each fault `verify`
//! passes and nothing committed is lost; the rerun gives the tables of a clean run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use multigrasp::store::{Dataset, OutputFormat, query_dataset, write_result};

use crate::common::*;

/// Every shipped stage kind, small: about 10 s on two threads here. The generator keeps a
/// checkpoint every 20 of its 80 steps (its resumed continuation is exact); the policy
/// keeps none (`checkpoint_every` past its iterations: a resumed policy is not the
/// bit-for-bit continuation, so a killed policy stage starts again and is exact).
pub(crate) fn every_kind(ds: &Path, policy_checkpoints: usize) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"], points = 256 }}\nshards = {{ count = 2 }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 2, test_fraction = 0.0, held_out_pairs = [] }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 8, steps = 300, mala_steps = 200 }}\nshards = {{ over = \"placements\", size = 1 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"bins\"\nkind = \"bins\"\ninputs = {{ grasps = \"filter\", placements = \"placements\" }}\n\n\
         [[stage]]\nid = \"trainset\"\nkind = \"assemble\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", object_points = \"objects\" }}\n\
         params = {{ accepted_only = false, dedup_mm = 0.0, points_per_object = 128 }}\n\n\
         [[stage]]\nid = \"generator\"\nkind = \"train_generator\"\n\
         inputs = {{ trainset = \"trainset\", trainset_points = \"trainset\", keypoint_stats = \"trainset\" }}\n\
         params = {{ width = 32, layers = 1, point_width = 16, c1 = 32, n1 = 8, c2 = 8, n2 = 4, \
         placements_per_batch = 2, grasps_per_placement = 4, steps = 80, checkpoint_every = 20 }}\n\n\
         [[stage]]\nid = \"generated\"\nkind = \"generate\"\n\
         inputs = {{ model = \"generator\", placements = \"placements\", objects = \"objects\", object_points = \"objects\" }}\n\
         params = {{ splits = [\"train\"], sampling_steps = 4, per_placement = 2 }}\n\n\
         [[stage]]\nid = \"perturbed\"\nkind = \"perturb\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ accepted_only = false }}\n\n\
         [[stage]]\nid = \"refined\"\nkind = \"refine\"\ninputs = {{ grasps = \"perturbed\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ iterations = 20 }}\n\n\
         [[stage]]\nid = \"rollouts\"\nkind = \"rollout\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 2, accepted_only = false }}\nshards = {{ count = 2 }}\n\n\
         [[stage]]\nid = \"policy\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ splits = [\"train\"], variants = 1, envs = 4, iterations = 6, checkpoint_every = {policy_checkpoints} }}\n\n\
         [[stage]]\nid = \"policy_rollouts\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\", policy = \"policy\" }}\n\
         params = {{ attempts = 2, accepted_only = false, controller = \"policy\", max_grasps = 4, seeds = \"rollouts\" }}\n\
         outputs = {{ rollouts = \"policy_rollouts\", trajectories = \"policy_trajectories\" }}\n",
        header("every", ds, 5)
    )
}

/// `every_kind`'s stages in plan order.
const ORDER: [&str; 14] = [
    "objects",
    "placements",
    "synth",
    "filter",
    "metrics",
    "bins",
    "trainset",
    "generator",
    "generated",
    "perturbed",
    "refined",
    "rollouts",
    "policy",
    "policy_rollouts",
];

/// The stage kinds `every_kind` uses: every kind the program ships but the test fixtures'.
const KINDS: [&str; 13] = [
    "objects",
    "placements",
    "synthesize",
    "filter",
    "metrics",
    "assemble",
    "train_generator",
    "generate",
    "perturb",
    "refine",
    "rollout",
    "train_policy",
    "bins",
];

/// Tables whose rows hold wall times (`seconds`, and rates): compared without them.
const TIMED: [(&str, &str); 2] = [("training_log", "step"), ("policy_log", "iteration")];

/// What a dataset's latest snapshot holds, as comparable text per table: stage key, rows
/// and the BLAKE3 of every file; for the timed logs, their rows as CSV without `seconds`.
pub(crate) fn contents(ds: &Path) -> BTreeMap<String, String> {
    let d = Dataset::open(ds).unwrap();
    let snap = d.latest().unwrap();
    snap.tables
        .iter()
        .map(|(name, t)| {
            let text = match TIMED.iter().find(|(n, _)| n == name) {
                Some((_, order)) => {
                    let cols: Vec<String> = multigrasp::store::SchemaSet::builtin()
                        .get(&t.schema)
                        .unwrap()
                        .columns
                        .iter()
                        .map(|c| c.name.clone())
                        .filter(|c| c != "seconds" && c != "samples_per_s")
                        .collect();
                    let mut q = query_dataset(
                        &d,
                        &format!("SELECT {} FROM {name} ORDER BY {order}", cols.join(", ")),
                    )
                    .unwrap();
                    let mut out = Vec::new();
                    write_result(&mut q.frame, OutputFormat::Csv, &mut out).unwrap();
                    format!("{} rows\n{}", t.rows, String::from_utf8(out).unwrap())
                }
                None => format!(
                    "key {} rows {} files {:?}",
                    t.key,
                    t.rows,
                    t.files.iter().map(|f| &f.blake3).collect::<Vec<_>>()
                ),
            };
            (name.clone(), text)
        })
        .collect()
}

/// The tables a clean run of `every_kind` makes (computed once), and its wall time.
pub(crate) fn clean_every_kind() -> &'static (BTreeMap<String, String>, Duration) {
    static CLEAN: OnceLock<(BTreeMap<String, String>, Duration)> = OnceLock::new();
    CLEAN.get_or_init(|| {
        let s = Scratch::new("faults-clean");
        let ds = s.join("ds");
        let file = write_pipeline(&s.path, "every", &every_kind(&ds, 1000));
        let t = Instant::now();
        let out = cli(
            &s.path,
            &["run", file.to_str().unwrap(), "-j", "2", "--quiet"],
        );
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        let took = t.elapsed();
        let snap = Dataset::open(&ds).unwrap().latest().unwrap();
        let kinds: std::collections::BTreeSet<&str> =
            snap.stages.values().map(|s| s.kind.as_str()).collect();
        assert_eq!(
            kinds,
            KINDS.into_iter().collect(),
            "the pipeline has every stage kind"
        );
        (contents(&ds), took)
    })
}

/// Where the run whose log is newest was when it stopped: the stage of its last event
/// (`<stage> (commit)` after a commit, `startup` before any stage began).
fn last_moment(ds: &Path) -> String {
    let Ok(rd) = std::fs::read_dir(ds.join("_meta/runs")) else {
        return "startup".into();
    };
    let mut logs: Vec<PathBuf> = rd.filter_map(Result::ok).map(|e| e.path()).collect();
    logs.sort();
    let Some(last) = logs.last() else {
        return "startup".into();
    };
    let text = std::fs::read_to_string(last).unwrap_or_default();
    let events: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let started = events.iter().rev().find(|e| {
        matches!(
            e["event"].as_str(),
            Some("stage_start" | "stage_commit" | "shard_done" | "shard_progress")
        )
    });
    match started {
        None => "startup".into(),
        Some(e) if e["event"] == "stage_commit" => {
            format!("after {}", e["stage"].as_str().unwrap_or("?"))
        }
        Some(e) => e["stage"].as_str().unwrap_or("?").to_string(),
    }
}

/// The run logs of `ds`.
fn run_logs(ds: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(ds.join("_meta/runs"))
        .map(|rd| rd.filter_map(Result::ok).map(|e| e.path()).collect())
        .unwrap_or_default()
}

/// Whether a run log of `ds` not in `old` (the run just started) says `stage` has started.
fn stage_started(ds: &Path, stage: &str, old: &[PathBuf]) -> bool {
    let needle = format!("\"stage\":\"{stage}\"");
    run_logs(ds).iter().filter(|p| !old.contains(p)).any(|log| {
        std::fs::read_to_string(log).is_ok_and(|t| {
            t.lines()
                .any(|l| l.contains("\"stage_start\"") && l.contains(&needle))
        })
    })
}

/// A small deterministic generator for the kill moments (xorshift).
struct Moments(u64);

impl Moments {
    fn next(&mut self, lo: f64, hi: f64) -> Duration {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        let u = (self.0 >> 11) as f64 / (1u64 << 53) as f64;
        Duration::from_secs_f64(lo + u * (hi - lo))
    }
}

/// After a kill: what a reader sees is exactly the latest snapshot's files, `verify` is
/// clean, and every table committed before the kill is still there, unchanged.
fn check_after_kill(ds: &Path, before: &BTreeMap<String, String>) {
    let Ok(d) = Dataset::open(ds) else {
        assert!(
            before.is_empty(),
            "a dataset with committed tables must open"
        );
        return;
    };
    if d.latest().is_err() {
        assert!(before.is_empty(), "committed snapshots vanished");
        return;
    }
    // `verify`, as a user runs it: it first finishes a commit the kill left half done (the
    // snapshot published, its folders not yet swapped in), as the next run would.
    let out = cli(ds.parent().unwrap(), &["verify", ds.to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "verify: {}{}",
        stdout(&out),
        stderr(&out)
    );
    let snap = d.latest().unwrap();
    let mut listed: Vec<String> = snap
        .tables
        .values()
        .flat_map(|t| t.files.iter().map(|f| f.path.clone()))
        .collect();
    listed.sort();
    listed.dedup();
    assert_eq!(visible_parquet(ds), listed, "no partial files visible");
    let now = contents(ds);
    for (t, text) in before {
        assert_eq!(
            now.get(t),
            Some(text),
            "committed table {t} changed or lost"
        );
    }
}

#[test]
fn killed_at_thirty_random_moments_every_stage_kind_resumes_to_the_clean_tables() {
    let (clean, clean_took) = clean_every_kind();
    let s = Scratch::new("faults-kill");
    let mut moments = Moments(0x9e37_79b9_7f4a_7c15);
    let mut hits: BTreeMap<String, usize> = BTreeMap::new();
    let mut kills = 0;
    let mut chains = 0;
    let started = Instant::now();
    // Chains of kill and resume on one fresh dataset each: each run of a chain is killed
    // while a stage not yet committed (the one hit least so far) is running, a random moment after
    // its start (some land in its shards, some in its commit; the window doubles with each
    // kill of the same stage, so that a long stage gets done), until a run completes. At least two
    // chains, and new ones until 30 kills have landed.
    while kills < 30 || chains < 2 {
        chains += 1;
        assert!(
            started.elapsed() < Duration::from_secs(400),
            "{kills} kills in 400 s: the runs make no progress"
        );
        let ds = s.join(&format!("ds{chains}"));
        let file = write_pipeline(&s.path, &format!("p{chains}"), &every_kind(&ds, 1000));
        let mut tries: BTreeMap<&str, i32> = BTreeMap::new();
        loop {
            let before = if ds.join("_meta").exists() {
                contents(&ds)
            } else {
                BTreeMap::new()
            };
            let committed = Dataset::open(&ds)
                .and_then(|d| d.latest())
                .map(|s| s.stages.keys().cloned().collect::<Vec<_>>())
                .unwrap_or_default();
            // The uncommitted stage hit least so far (plan order breaks ties).
            let target = ORDER
                .iter()
                .copied()
                .filter(|s| !committed.iter().any(|c| c == s))
                .min_by_key(|s| hits.get(*s).copied().unwrap_or(0));
            let window = target.map_or(0.0, |t| {
                let n = tries.entry(t).or_default();
                *n += 1;
                0.02 * 2f64.powi(*n - 1)
            });
            let old_logs = run_logs(&ds);
            let mut child = Command::new(bin())
                .args(["run", file.to_str().unwrap(), "-j", "2", "--quiet"])
                .current_dir(&s.path)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap();
            let mut kill_at = None;
            let finished = loop {
                if let Some(st) = child.try_wait().unwrap() {
                    break Some(st);
                }
                match (kill_at, target) {
                    (Some(at), _) if Instant::now() >= at => break None,
                    (None, Some(stage)) if stage_started(&ds, stage, &old_logs) => {
                        kill_at = Some(Instant::now() + moments.next(0.0, window));
                    }
                    _ => {}
                }
                std::thread::sleep(Duration::from_millis(2));
            };
            if let Some(st) = finished {
                let out = child.wait_with_output().unwrap();
                assert_eq!(
                    st.code(),
                    Some(0),
                    "{}",
                    String::from_utf8_lossy(&out.stderr)
                );
                break;
            }
            child.kill().unwrap(); // SIGKILL
            child.wait().unwrap();
            kills += 1;
            // Where it landed: in the target stage when the kill left it uncommitted (in
            // its shards or its commit), else where the log says the run was.
            let done = Dataset::open(&ds)
                .and_then(|d| d.latest())
                .is_ok_and(|s| target.is_some_and(|t| s.stages.contains_key(t)));
            let at = match target {
                Some(t) if !done => t.to_string(),
                _ => last_moment(&ds),
            };
            *hits.entry(at).or_default() += 1;
            check_after_kill(&ds, &before);
        }
        // The chain's dataset now holds exactly the clean run's tables.
        assert_eq!(&contents(&ds), clean, "chain {chains}");
        let staging = ds.join("_meta/staging");
        assert!(
            !staging.exists() || std::fs::read_dir(&staging).unwrap().next().is_none(),
            "staging left over"
        );
    }
    let hit_stages = hits
        .keys()
        .filter(|k| !k.starts_with("after") && *k != "startup");
    figures(
        "faults kill",
        &format!(
            "{kills} kills (SIGKILL) in {chains} chains ({:.0} s; a clean run {:.1} s); where they landed: {hits:?}",
            started.elapsed().as_secs_f64(),
            clean_took.as_secs_f64()
        ),
    );
    assert!(
        hit_stages.count() >= 10,
        "kills spread over the stages: {hits:?}"
    );
}

/// Bytes free for an unprivileged writer on the file system of `dir`.
fn free_bytes(dir: &Path) -> u64 {
    let c = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()).unwrap();
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut st) }, 0);
    st.f_bavail as u64 * st.f_frsize as u64
}

/// A tmpfs of `bytes` mounted at a scratch folder, unmounted on drop. Mounting needs root
/// (CI runs as root), as the Slurm tests do.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    fn new(dir: PathBuf, bytes: u64) -> Tmpfs {
        assert_eq!(
            unsafe { libc::geteuid() },
            0,
            "the disk-full tests mount a small tmpfs, which needs root (CI runs as root)"
        );
        std::fs::create_dir_all(&dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}")])
            .arg("tmpfs")
            .arg(&dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "mount: {}", stderr(&out));
        Tmpfs { dir }
    }

    /// Remounts read-only (`true`) or read-write.
    fn read_only(&self, ro: bool) {
        let out = Command::new("mount")
            .args(["-o", if ro { "remount,ro" } else { "remount,rw" }])
            .arg(&self.dir)
            .output()
            .unwrap();
        assert!(out.status.success(), "remount: {}", stderr(&out));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.dir).output();
    }
}

/// `--only` for each stage before `stage` in `every_kind`'s plan order (none of them
/// depends on it): a run with these commits everything `stage` could need.
fn before(stage: &str) -> Vec<&'static str> {
    let i = ORDER.iter().position(|s| *s == stage).unwrap();
    ORDER[..i].iter().flat_map(|s| ["--only", s]).collect()
}

#[test]
fn a_full_disk_at_each_kind_of_write_loses_nothing_and_the_rerun_is_clean() {
    // The policy keeps checkpoints here (every 2 of 6 iterations) so that the disk can fill
    // while one is written; the reference is a clean run of the same pipeline.
    let reference = {
        let s = Scratch::new("faults-disk-ref");
        let ds = s.join("ds");
        let file = write_pipeline(&s.path, "every", &every_kind(&ds, 2));
        let out = cli(
            &s.path,
            &["run", file.to_str().unwrap(), "-j", "2", "--quiet"],
        );
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        contents(&ds)
    };
    let s = Scratch::new("faults-disk");
    // (stage it fills in, bytes left free when it starts, what the message must name)
    let cases: [(&str, u64, &str); 4] = [
        ("synth", 8 << 10, "staging"),
        ("generator", 12 << 10, "optimizer-"),
        ("policy", 12 << 10, "checkpoint"),
        ("rollouts", 40 << 10, ""),
    ];
    let mut hit = Vec::new();
    for (k, (stage, free, names)) in cases.into_iter().enumerate() {
        let fs = Tmpfs::new(s.join(&format!("fs{k}")), 64 << 20);
        let ds = fs.dir.join("ds");
        let file = write_pipeline(&s.path, &format!("p{k}"), &every_kind(&ds, 2));
        let f = file.to_str().unwrap();
        let mut args = vec!["run", f, "-j", "2", "--quiet"];
        args.extend(before(stage));
        let out = cli(&s.path, &args);
        assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
        let committed = contents(&ds);
        // Fill the disk to leave `free` bytes.
        let filler = fs.dir.join("filler");
        let size = free_bytes(&fs.dir).saturating_sub(free);
        std::fs::write(&filler, vec![0u8; size as usize]).unwrap();
        let out = cli(&s.path, &["run", f, "-j", "2", "--quiet"]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{stage}: {err}");
        assert!(err.contains("No space left on device"), "{stage}: {err}");
        assert!(
            err.contains(names) && err.contains(&format!("stage {stage}")),
            "{stage}: the message names the stage and {names:?}: {err}"
        );
        let at = last_moment(&ds);
        hit.push(format!(
            "{stage} ({at}): {}",
            err.lines().next().unwrap_or("")
        ));
        check_after_kill(&ds, &committed);
        // Space again: the rerun completes with the clean run's tables.
        std::fs::remove_file(&filler).unwrap();
        let out = cli(&s.path, &["run", f, "-j", "2", "--quiet"]);
        assert_eq!(out.status.code(), Some(0), "{stage}: {}", stderr(&out));
        assert_eq!(
            contents(&ds),
            reference,
            "{stage}: the rerun after the full disk"
        );
        let staging = ds.join("_meta/staging");
        assert!(
            !staging.exists() || std::fs::read_dir(&staging).unwrap().next().is_none(),
            "{stage}: staging left over"
        );
    }

    // The commit: `refined` run again and again with one more page free each time, from a
    // disk already full to one with room for everything, so that the space runs out at each
    // write in turn (the lock, the run log, the shard's file, its fragment, the snapshot).
    let fs = Tmpfs::new(s.join("fs-commit"), 64 << 20);
    let ds = fs.dir.join("ds");
    let file = write_pipeline(&s.path, "commit", &every_kind(&ds, 2));
    let f = file.to_str().unwrap();
    let mut args = vec!["run", f, "-j", "2", "--quiet"];
    args.extend(before("refined"));
    let out = cli(&s.path, &args);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let committed = contents(&ds);
    let refined = || contents(&ds).get("refined").cloned();
    let (mut at_commit, mut fitted) = (0, false);
    for pages in 0..24u64 {
        let filler = fs.dir.join("filler");
        let size = free_bytes(&fs.dir).saturating_sub(pages * 4096);
        std::fs::write(&filler, vec![0u8; size as usize]).unwrap();
        let args = [
            "run", f, "-j", "2", "--quiet", "--only", "refined", "--force", "refined",
        ];
        let out = cli(&s.path, &args);
        let err = stderr(&out);
        if out.status.code() == Some(0) {
            // Room enough: the table is the clean run's.
            assert_eq!(
                refined(),
                reference.get("refined").cloned(),
                "{pages} pages free"
            );
            hit.push(format!("refined with {pages} pages free: committed"));
            std::fs::remove_file(&filler).unwrap();
            fitted = true;
            break;
        }
        assert_eq!(out.status.code(), Some(2), "{pages} pages: {err}");
        assert!(
            err.contains("No space left on device"),
            "{pages} pages: {err}"
        );
        assert_eq!(
            err.matches("No space left on device").count(),
            1,
            "the cause once: {err}"
        );
        at_commit += usize::from(err.contains("_meta/snapshots"));
        let line = err.lines().next().unwrap_or("");
        let place = line
            .split(['\'', ' '])
            .find(|w| w.contains("/ds/"))
            .unwrap_or("?");
        hit.push(format!(
            "refined with {pages} pages free: {}",
            place.split("/ds/").nth(1).unwrap_or(place)
        ));
        check_after_kill(&ds, &committed);
        std::fs::remove_file(&filler).unwrap();
        let out = cli(
            &s.path,
            &["run", f, "-j", "2", "--quiet", "--only", "refined"],
        );
        assert_eq!(
            out.status.code(),
            Some(0),
            "{pages} pages: {}",
            stderr(&out)
        );
        assert_eq!(
            refined(),
            reference.get("refined").cloned(),
            "{pages} pages: the rerun"
        );
    }
    assert!(fitted, "refined never fitted: {hit:?}");
    assert!(
        at_commit >= 1,
        "no run ran out of space at the commit: {hit:?}"
    );
    figures(
        "faults disk",
        &format!("disk full at {} points:\n  {}", hit.len(), hit.join("\n  ")),
    );
}

#[test]
fn a_read_only_dataset_is_read_but_not_written_and_one_without_meta_is_refused() {
    let (clean, _) = clean_every_kind();
    let s = Scratch::new("faults-ro");
    let fs = Tmpfs::new(s.join("fs"), 64 << 20);
    let ds = fs.dir.join("ds");
    let file = write_pipeline(&s.path, "every", &every_kind(&ds, 1000));
    let f = file.to_str().unwrap();
    let out = cli(
        &s.path,
        &["run", f, "-j", "2", "--quiet", "--until", "filter"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let digest = tree_digest(&ds);
    fs.read_only(true);
    // Reading works: verify, query, show.
    let d = ds.to_str().unwrap();
    let out = cli(&s.path, &["verify", d]);
    assert_eq!(out.status.code(), Some(0), "verify: {}", stderr(&out));
    let out = cli(&s.path, &["query", d, "SELECT count(*) AS n FROM filtered"]);
    assert_eq!(out.status.code(), Some(0), "query: {}", stderr(&out));
    assert!(stdout(&out).contains("16"), "{}", stdout(&out));
    // Writing is refused with the cause and the place.
    let out = cli(&s.path, &["run", f, "-j", "2", "--quiet"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("Read-only file system"), "{err}");
    assert!(err.contains(d), "names the dataset: {err}");
    fs.read_only(false);
    assert_eq!(
        tree_digest(&ds),
        digest,
        "the read-only dataset is unchanged"
    );
    let out = cli(&s.path, &["run", f, "-j", "2", "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(&contents(&ds), clean);

    // Without its _meta, the folder is not taken for a new dataset: the table folders stay.
    std::fs::remove_dir_all(ds.join("_meta")).unwrap();
    let digest = tree_digest(&ds);
    let out = cli(&s.path, &["run", f, "-j", "2", "--quiet"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("_meta") && err.contains(d), "{err}");
    assert_eq!(tree_digest(&ds), digest, "nothing written without _meta");
    for cmd in [&["verify", d][..], &["query", d, "SELECT 1"][..]] {
        let out = cli(&s.path, cmd);
        assert_eq!(out.status.code(), Some(2), "{cmd:?}: {}", stderr(&out));
        assert!(stderr(&out).contains("_meta"), "{cmd:?}: {}", stderr(&out));
    }
}

/// Flips the byte in the middle of `path`, keeping its size and modification time (bit rot).
fn flip_middle_byte(path: &Path) {
    let mtime = std::fs::metadata(path).unwrap().modified().unwrap();
    let mut bytes = std::fs::read(path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    std::fs::write(path, &bytes).unwrap();
    std::fs::File::options()
        .write(true)
        .open(path)
        .unwrap()
        .set_modified(mtime)
        .unwrap();
}

#[test]
fn a_flipped_byte_or_a_truncated_file_is_named_and_never_computed_from() {
    let s = Scratch::new("faults-corrupt");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "every", &every_kind(&ds, 1000));
    let f = file.to_str().unwrap();
    let d = ds.to_str().unwrap();
    let out = cli(
        &s.path,
        &["run", f, "-j", "2", "--quiet", "--until", "metrics"],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let good = contents(&ds);
    let snap = Dataset::open(&ds).unwrap().latest().unwrap();
    let grasps = snap.tables["grasps"].files[0].path.clone();
    let filtered = snap.tables["filtered"].files[0].path.clone();

    // A flipped byte (size and mtime kept) in synth's grasps, a truncated filtered file.
    flip_middle_byte(&ds.join(&grasps));
    let len = std::fs::metadata(ds.join(&filtered)).unwrap().len();
    let truncated_copy = std::fs::read(ds.join(&filtered)).unwrap();
    std::fs::File::options()
        .write(true)
        .open(ds.join(&filtered))
        .unwrap()
        .set_len(len / 2)
        .unwrap();
    let digest = tree_digest(&ds);

    let out = cli(&s.path, &["verify", d]);
    assert_eq!(out.status.code(), Some(2));
    let text = stdout(&out);
    assert!(
        text.contains(&format!(
            "corrupt: {grasps} (table grasps, made by stage synth): contents differ"
        )),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "corrupt: {filtered} (table filtered, made by stage filter): {} bytes, committed with {len}",
            len / 2
        )),
        "{text}"
    );

    // A stage that reads the flipped table refuses before computing anything.
    let out = cli(
        &s.path,
        &[
            "run", f, "-j", "2", "--quiet", "--force", "filter", "--until", "filter",
        ],
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&grasps)
            && err.contains("table grasps (made by stage synth)")
            && err.contains("--force synth"),
        "{err}"
    );
    // Readers of the truncated table refuse it too (the size is checked before reading).
    let out = cli(&s.path, &["query", d, "SELECT count(*) FROM filtered"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&filtered) && err.contains("table filtered"),
        "{err}"
    );
    let out = cli(
        &s.path,
        &[
            "run", f, "-j", "2", "--quiet", "--force", "metrics", "--until", "metrics",
        ],
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--force filter"), "{}", stderr(&out));
    assert_eq!(tree_digest(&ds), digest, "the refused runs wrote nothing");

    // The advice works: forcing the stages that made them writes the tables again.
    std::fs::write(ds.join(&filtered), &truncated_copy).unwrap();
    let out = cli(
        &s.path,
        &[
            "run", f, "-j", "2", "--quiet", "--force", "synth", "--until", "metrics",
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert_eq!(contents(&ds), good);
    let out = cli(&s.path, &["verify", d]);
    assert_eq!(out.status.code(), Some(0), "{}", stdout(&out));
    figures(
        "faults corrupt",
        "corruptions: a flipped byte (size and mtime kept) in grasps, a truncated filtered file: \
         verify named both, 2 stage runs and 1 query refused with the table, file and the \
         stage to force; the forced rerun restored the clean tables",
    );
}
