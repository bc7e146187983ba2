//! The README's commands and snippets, run against the dataset its first command makes
//! (`cargo run --release -- run pipelines/quick.toml`: this checkout's `datasets/quick`),
//! so the docs cannot drift from the program; and the two commands CI runs are the README's.
//!
//! Every indented line that starts with `multigrasp ` runs through `sh -c` with the built
//! binary first on PATH, and so do the commands a run prints as its next steps; every
//! ```python block runs with `python3` (DuckDB and polars, installed by `provision` when
//! missing). Each must exit 0 and print something that is not an error; a query must
//! return rows.

use std::path::Path;
use std::process::Command;

use crate::common::*;

/// The README's `multigrasp ...` command lines and its Python blocks.
fn readme_snippets() -> (Vec<String>, Vec<String>) {
    let (commands, mut blocks) = readme_blocks();
    (commands, blocks.remove("python").unwrap_or_default())
}

/// The README's `multigrasp ...` command lines and its fenced blocks by language.
fn readme_blocks() -> (Vec<String>, std::collections::BTreeMap<String, Vec<String>>) {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let mut commands = Vec::new();
    let mut blocks: std::collections::BTreeMap<String, Vec<String>> = Default::default();
    let mut block: Option<(String, String)> = None;
    for line in text.lines() {
        if let Some((lang, body)) = block.as_mut() {
            if line.starts_with("```") {
                blocks
                    .entry(lang.clone())
                    .or_default()
                    .push(std::mem::take(body));
                block = None;
            } else {
                body.push_str(line);
                body.push('\n');
            }
            continue;
        }
        if let Some(lang) = line.strip_prefix("```") {
            block = Some((lang.trim().to_string(), String::new()));
        } else if let Some(cmd) = line.strip_prefix("    multigrasp ") {
            commands.push(format!("multigrasp {cmd}"));
        }
    }
    (commands, blocks)
}

/// A scratch folder laid out as the README's commands expect — `pipelines/quick.toml` and
/// `datasets/quick` — where `datasets/quick` is this checkout's, the dataset the README's
/// first command (`cargo run --release -- run pipelines/quick.toml`, from the checkout)
/// writes; the files the commands write (report folders, pictures, CSV) stay in scratch.
fn readme_folder() -> Scratch {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dataset = root.join("datasets/quick");
    std::fs::create_dir_all(&dataset).unwrap();
    let s = Scratch::new("readme");
    std::fs::create_dir_all(s.join("pipelines")).unwrap();
    std::fs::create_dir_all(s.join("datasets")).unwrap();
    std::fs::copy(
        root.join("pipelines/quick.toml"),
        s.join("pipelines/quick.toml"),
    )
    .unwrap();
    std::os::unix::fs::symlink(&dataset, s.join("datasets/quick")).unwrap();
    s
}

/// The commands a run prints after `next, to look at ...:` (each under a `#` comment).
fn next_steps(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .skip_while(|l| !l.starts_with("next, to look at "))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter(|l| !l.trim_start().starts_with('#'))
        .map(|l| l.trim().to_string())
        .collect()
}

#[test]
fn every_readme_command_and_snippet_runs_on_the_quick_dataset() {
    let python = require!(
        "readme::every_readme_command_and_snippet_runs_on_the_quick_dataset",
        crate::provision::python_readers()
    );
    let (commands, blocks) = readme_snippets();
    assert!(commands.len() >= 5, "{commands:?}");
    assert!(blocks.len() >= 2, "{blocks:?}");
    let s = readme_folder();
    // The README's first command made the dataset (CI runs it first): every stage is fresh
    // and this run only checks so. Without it, this run makes it.
    let out = cli(&s.path, &["run", "pipelines/quick.toml"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    // It ends with what to type next: the report, the HTML report and the best grasp.
    let next = next_steps(&stderr(&out));
    assert_eq!(next.len(), 3, "{}", stderr(&out));
    assert!(next[0].ends_with(" report datasets/quick"), "{next:?}");
    assert!(
        next[1].ends_with(" report datasets/quick --html quick-report"),
        "{next:?}"
    );
    assert!(
        next[2].contains(" render datasets/quick --table metrics "),
        "{next:?}"
    );
    let bin_dir = Path::new(bin()).parent().unwrap().to_path_buf();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    // The binary is built as `multigrasp`; the commands call it by that name.
    assert!(bin_dir.join("multigrasp").is_file());
    for cmd in next.iter().chain(&commands) {
        let out = Command::new("sh")
            .args(["-c", cmd])
            .current_dir(&s.path)
            .env("PATH", &path)
            .output()
            .unwrap();
        let (o, e) = (stdout(&out), stderr(&out));
        assert_eq!(out.status.code(), Some(0), "{cmd}\n{o}\n{e}");
        if cmd.contains(" query ") && !cmd.contains('>') {
            assert!(!o.contains("(0 rows)"), "{cmd} returned no rows:\n{o}");
        }
        if cmd.contains('>') {
            let file = cmd.rsplit('>').next().unwrap().trim();
            let written = std::fs::read_to_string(s.join(file)).unwrap();
            assert!(written.lines().count() >= 2, "{cmd} wrote {written:?}");
        } else {
            assert!(!o.trim().is_empty(), "{cmd} printed nothing");
        }
    }
    assert!(s.join("best.png").is_file() && s.join("quick-report/index.html").is_file());
    for (i, code) in blocks.iter().enumerate() {
        let out = Command::new(&python)
            .args(["-c", code])
            .current_dir(&s.path)
            .output()
            .expect("python runs");
        let (o, e) = (stdout(&out), stderr(&out));
        assert_eq!(
            out.status.code(),
            Some(0),
            "python block {i}:\n{code}\n{o}\n{e}"
        );
        assert!(
            o.contains("train"),
            "python block {i} printed no split:\n{o}"
        );
    }
}

/// Every ```toml block of the README runs: a whole pipeline file as it stands, a stage
/// fragment under a pipeline header of its own (with the mesh file it names made here).
#[test]
fn every_readme_toml_example_runs() {
    let (_, blocks) = readme_blocks();
    let tomls = blocks.get("toml").cloned().unwrap_or_default();
    assert!(tomls.len() >= 2, "{tomls:?}");
    for (i, block) in tomls.iter().enumerate() {
        let s = Scratch::new(&format!("readmetoml{i}"));
        let text = if block.contains("[pipeline]") {
            block.clone()
        } else {
            format!("[pipeline]\nname = \"readme{i}\"\ndataset = \"ds\"\n\n{block}")
        };
        // A closed mesh for the mesh examples: a 60 mm cube, in millimetres.
        std::fs::create_dir_all(s.join("meshes")).unwrap();
        let mut obj = String::new();
        for v in 0..8 {
            let c = |bit: usize| if v & bit != 0 { 30.0 } else { -30.0 };
            obj.push_str(&format!("v {} {} {}\n", c(1), c(2), c(4)));
        }
        for f in [
            [1, 3, 2],
            [2, 3, 4],
            [5, 6, 7],
            [6, 8, 7],
            [1, 2, 5],
            [2, 6, 5],
            [3, 7, 4],
            [4, 7, 8],
            [1, 5, 3],
            [3, 5, 7],
            [2, 4, 6],
            [4, 8, 6],
        ] {
            obj.push_str(&format!("f {} {} {}\n", f[0], f[1], f[2]));
        }
        std::fs::write(s.join("meshes/mug.obj"), obj).unwrap();
        std::fs::write(s.join("p.toml"), &text).unwrap();
        let out = cli(&s.path, &["run", "p.toml"]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "block {i}:\n{text}\n{}",
            stderr(&out)
        );
        // Every stage the block declares ran and committed rows.
        let out = cli(&s.path, &["status", "p.toml"]);
        let status = stdout(&out);
        assert!(
            !status.contains("stale") && !status.contains("never"),
            "{status}"
        );
        let ds = if block.contains("[pipeline]") {
            let line = block.lines().find(|l| l.starts_with("dataset")).unwrap();
            s.join(line.split('"').nth(1).unwrap())
        } else {
            s.join("ds")
        };
        let d = multigrasp::store::Dataset::open(&ds).unwrap();
        let snap = d.latest().unwrap();
        assert!(
            snap.tables.values().all(|t| t.rows > 0),
            "block {i}: {snap:?}"
        );
        if block.contains("name = \"mug\"") {
            let names = query_count(
                &d,
                "SELECT count(*) AS n FROM objects WHERE name IN ('cube', 'pear', 'ball', 'mug')",
            );
            assert_eq!(names, 4, "block {i}");
        }
    }
}

/// The README's two commands as `.ci/readme-commands` reads them out of `readme`.
fn ci_commands(readme: &Path) -> Vec<String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join(".ci/readme-commands");
    let out = Command::new("bash")
        .arg(&script)
        .arg(readme)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    stdout(&out).lines().map(str::to_string).collect()
}

#[test]
fn ci_runs_the_two_commands_as_the_readme_writes_them() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let ours = ci_commands(&root.join("README.md"));
    assert_eq!(ours.len(), 2, "{ours:?}");
    assert!(ours[0].contains("cargo run --release -- run pipelines/quick.toml"));
    assert!(ours[1].contains("cargo test --release"));
    // Each is a line of the README's section, as it stands there.
    let section = &readme[readme.find("## The two commands").unwrap()..];
    for c in &ours {
        assert!(section.contains(&format!("\n    {c}\n")), "{c}");
    }
    // Editing the README's command changes what CI runs, and nothing else does.
    let s = Scratch::new("ci-commands");
    let edited = readme.replacen(
        &format!("    {}\n", ours[1]),
        &format!("    {} --no-fail-fast\n", ours[1]),
        1,
    );
    assert_ne!(edited, readme);
    std::fs::write(s.join("README.md"), edited).unwrap();
    let theirs = ci_commands(&s.join("README.md"));
    assert_eq!(
        theirs,
        [ours[0].clone(), format!("{} --no-fail-fast", ours[1])]
    );
    // .ci/run takes its commands from there and has no copy of its own.
    let ci = std::fs::read_to_string(root.join(".ci/run")).unwrap();
    let code: Vec<&str> = ci
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .collect();
    assert!(
        code.iter()
            .any(|l| l.contains(".ci/readme-commands README.md"))
    );
    assert!(
        !code.iter().any(|l| l.contains("cargo test")
            || l.contains("cargo run")
            || l.contains("cargo build")),
        "{code:?}"
    );
}
