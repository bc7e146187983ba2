//! What some tests need from outside the project, provisioned by the tests themselves on
//! first use, so that `cargo test --release` passes on a fresh machine as the README writes
//! it: Python's DuckDB, polars and scipy (`pip install -r tools/python-requirements.txt`),
//! a headless Chromium (`tools/setup-chromium.sh`, Debian's package, as root) and a
//! single-node Slurm (`tools/slurm/slurm-up.sh`, as root; see `cluster`).
//!
//! Where provisioning is impossible here (no root for apt, no network), the test that needs
//! it is skipped with the reason printed as `SKIPPED <test>: <reason>`. With
//! `MULTIGRASP_REQUIRE_ALL=1` in the environment (`.ci/run` sets it) a skip is a failure, so
//! CI never passes with a test left out.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The environment variable that turns every skip into a failure.
pub const REQUIRE_ALL: &str = "MULTIGRASP_REQUIRE_ALL";

/// Skips the calling test (returns from it) when `$need` is an error; the value otherwise.
macro_rules! require {
    ($test:expr, $need:expr) => {
        match $need {
            Ok(v) => v,
            Err(why) => {
                $crate::provision::skipped($test, &why);
                return;
            }
        }
    };
}

/// Reports a skipped test: printed (to the test's output and to the terminal, which
/// `cargo test` does not capture), or a panic under `MULTIGRASP_REQUIRE_ALL=1`.
pub fn skipped(test: &str, why: &str) {
    let line = format!("SKIPPED {test}: {why}");
    if std::env::var(REQUIRE_ALL).is_ok_and(|v| v == "1") {
        panic!("{line} ({REQUIRE_ALL}=1: nothing may be skipped)");
    }
    println!("{line}");
    eprintln!("{line}");
    if std::env::var_os("MULTIGRASP_SKIP_QUIET").is_some() {
        return;
    }
    if let Ok(mut tty) = std::fs::OpenOptions::new().write(true).open("/dev/tty") {
        use std::io::Write;
        let _ = writeln!(tty, "{line}");
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Python interpreter (`$PYTHON` or `python3`) with DuckDB, polars and scipy importable,
/// installed with pip from `tools/python-requirements.txt` when they are missing.
pub fn python_readers() -> Result<String, String> {
    static READY: OnceLock<Result<String, String>> = OnceLock::new();
    READY
        .get_or_init(|| {
            let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
            let imports = || {
                Command::new(&python)
                    .args(["-c", "import duckdb, polars, scipy"])
                    .output()
                    .is_ok_and(|o| o.status.success())
            };
            if imports() {
                return Ok(python);
            }
            let reqs = root().join("tools/python-requirements.txt");
            eprintln!("installing the Python readers: {python} -m pip install -r {reqs:?}");
            let out = Command::new(&python)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                ])
                .arg("-r")
                .arg(&reqs)
                .output()
                .map_err(|e| format!("cannot run {python}: {e}"))?;
            if out.status.success() && imports() {
                Ok(python)
            } else {
                Err(format!(
                    "DuckDB, polars and scipy for {python} could not be installed with pip \
                     (-r {}): {}",
                    reqs.display(),
                    String::from_utf8_lossy(&out.stderr).trim()
                ))
            }
        })
        .clone()
}

/// A headless Chromium (`chromium-headless-shell` or `chromium`), installed from Debian's
/// packages by `tools/setup-chromium.sh` when there is none.
pub fn chromium() -> Result<PathBuf, String> {
    static READY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    READY
        .get_or_init(|| {
            let script = root().join("tools/setup-chromium.sh");
            let out = Command::new("bash")
                .arg(&script)
                .output()
                .map_err(|e| format!("cannot run {}: {e}", script.display()))?;
            let path = String::from_utf8_lossy(&out.stdout)
                .lines()
                .last()
                .unwrap_or("")
                .trim()
                .to_string();
            if out.status.success() && Path::new(&path).is_file() {
                Ok(PathBuf::from(path))
            } else {
                Err(format!(
                    "no headless Chromium, and {} could not install one: {}",
                    script.display(),
                    String::from_utf8_lossy(&out.stderr).trim()
                ))
            }
        })
        .clone()
}

#[test]
fn a_skip_is_a_failure_when_everything_is_required() {
    // `skipped` itself: printed normally, a panic under MULTIGRASP_REQUIRE_ALL=1 (the
    // variable is read, not set, here: the test runs in a child process of its own).
    let me = std::env::current_exe().unwrap();
    let run = |require: Option<&str>| {
        let mut c = Command::new(&me);
        c.args([
            "--exact",
            "provision::a_test_that_skips",
            "--include-ignored",
            "--nocapture",
        ]);
        c.env_remove(REQUIRE_ALL).env("MULTIGRASP_SKIP_QUIET", "1");
        if let Some(v) = require {
            c.env(REQUIRE_ALL, v);
        }
        c.output().unwrap()
    };
    let free = run(None);
    assert!(free.status.success(), "{free:?}");
    assert!(String::from_utf8_lossy(&free.stdout).contains("SKIPPED a_test_that_skips: why"));
    let strict = run(Some("1"));
    assert!(!strict.status.success(), "{strict:?}");
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&strict.stdout),
        String::from_utf8_lossy(&strict.stderr)
    );
    assert!(said.contains("nothing may be skipped"), "{said}");
}

/// The child of the test above: a test that always skips.
#[test]
#[ignore = "run by a_skip_is_a_failure_when_everything_is_required"]
fn a_test_that_skips() {
    let need: Result<(), String> = Err("why".into());
    require!("a_test_that_skips", need);
    unreachable!();
}
