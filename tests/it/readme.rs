//! The README's commands and snippets, run against the dataset its first command makes
//! (`multigrasp run pipelines/quick.toml`), so the docs cannot drift from the program.
//!
//! Every indented line that starts with `multigrasp ` runs through `sh -c` with the built
//! binary first on PATH; every ```python block runs with `python3` (DuckDB and polars, as
//! .ci/run installs them). Each must exit 0 and print something that is not an error; a
//! query must return rows.

use std::path::Path;
use std::process::Command;

use crate::common::*;

/// The README's `multigrasp ...` command lines and its Python blocks.
fn readme_snippets() -> (Vec<String>, Vec<String>) {
    let text =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md")).unwrap();
    let mut commands = Vec::new();
    let mut python = Vec::new();
    let mut block: Option<(String, String)> = None;
    for line in text.lines() {
        if let Some((lang, body)) = block.as_mut() {
            if line.starts_with("```") {
                if lang == "python" {
                    python.push(std::mem::take(body));
                }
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
    (commands, python)
}

#[test]
fn every_readme_command_and_snippet_runs_on_the_quick_dataset() {
    let (commands, python) = readme_snippets();
    assert!(commands.len() >= 5, "{commands:?}");
    assert!(python.len() >= 2, "{python:?}");
    let s = Scratch::new("readme");
    // The README's first command, in a folder of its own: the shipped pipeline file.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    std::fs::create_dir_all(s.join("pipelines")).unwrap();
    std::fs::copy(
        root.join("pipelines/quick.toml"),
        s.join("pipelines/quick.toml"),
    )
    .unwrap();
    let out = cli(&s.path, &["run", "pipelines/quick.toml"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let bin_dir = Path::new(bin()).parent().unwrap().to_path_buf();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    // The binary is built as `multigrasp`; the commands call it by that name.
    assert!(bin_dir.join("multigrasp").is_file());
    for cmd in &commands {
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
    for (i, code) in python.iter().enumerate() {
        let out = Command::new("python3")
            .args(["-c", code])
            .current_dir(&s.path)
            .output()
            .expect("python3 runs (.ci/run installs duckdb and polars)");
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
