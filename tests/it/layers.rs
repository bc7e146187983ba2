//! The module layering of ARCHITECTURE.md, checked on the sources: `cli -> stages ->
//! areas -> energy -> scene -> hand, object -> math`, with each area's `stages` adapter
//! (`stages.rs`, or the files of a `stages/` folder) the only code that reaches the engine
//! (`pipeline`) and the store, and the engine knowing no stage kind.
//! A `use` (or a `crate::` path in code) that breaks a rule fails here with the file and line.

use std::path::{Path, PathBuf};

/// Every `crate::<module>` a source file names in code (comments and doc lines skipped).
fn crate_refs(file: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(file).unwrap();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(at) = rest.find("crate::") {
            let tail = &rest[at + "crate::".len()..];
            let name: String = tail
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.push((i + 1, name));
            }
            rest = tail;
        }
        // Grouped imports: `use crate::{a, b::c}`.
        if let Some(at) = code.find("crate::{") {
            let inner = &code[at + "crate::{".len()..];
            for part in inner.split([',', '}']) {
                let name: String = part
                    .trim()
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                if !name.is_empty() {
                    out.push((i + 1, name));
                }
            }
        }
    }
    out
}

fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(sources(&p));
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// Modules each module may name (besides itself). An area's `stages` adapter may also name
/// `pipeline` and `store`.
fn allowed(module: &str) -> &'static [&'static str] {
    match module {
        "math" | "text" | "nn" => &[],
        "store" => &["math"],
        "pipeline" => &["store", "math", "text"],
        "hand" => &["math", "text"],
        "ik" => &["hand", "math"],
        "object" => &["hand", "math"],
        "scene" => &["hand", "object", "math"],
        // The energy of a posed hand in a scene (Eq. 1): below every area that uses it, so
        // that rollouts and refinement need a scene and an energy, never synthesis.
        "energy" => &["scene", "hand", "object", "math"],
        "synth" => &["energy", "scene", "hand", "object", "math"],
        "metrics" => &["scene", "hand", "object", "math"],
        "sim" => &["energy", "scene", "hand", "object", "math"],
        "refine" => &["energy", "scene", "hand", "object", "math"],
        "generate" => &[
            "refine", "energy", "ik", "scene", "hand", "object", "math", "nn",
        ],
        "rl" => &["sim", "scene", "hand", "object", "math", "nn"],
        "viz" => &["sim", "scene", "hand", "object", "math"],
        "synthetic" => &["math", "pipeline", "store"],
        "stages" => &[
            "pipeline",
            "synthetic",
            "object",
            "synth",
            "metrics",
            "sim",
            "refine",
            "generate",
            "rl",
        ],
        // The edge: the command line and the benchmarks may use everything.
        _ => &[
            "stages",
            "pipeline",
            "store",
            "energy",
            "synth",
            "metrics",
            "sim",
            "refine",
            "generate",
            "rl",
            "viz",
            "scene",
            "hand",
            "ik",
            "object",
            "math",
            "text",
            "nn",
            "synthetic",
            "bench",
            "cli",
        ],
    }
}

/// Whether a file is its area's adapter: `stages.rs`, or a file of the area's `stages/`.
fn is_adapter(rel: &Path) -> bool {
    rel.file_name().is_some_and(|f| f == "stages.rs")
        || rel
            .components()
            .nth(1)
            .is_some_and(|c| c.as_os_str() == "stages")
            && rel.components().count() > 2
}

#[test]
fn modules_depend_downward_only() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut broken = Vec::new();
    for file in sources(&src) {
        let rel = file.strip_prefix(&src).unwrap();
        let module = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy()
            .trim_end_matches(".rs")
            .to_string();
        if ["lib", "main"].contains(&module.as_str()) {
            continue;
        }
        let adapter = is_adapter(rel);
        for (line, name) in crate_refs(&file) {
            let ok = name == module
                || allowed(&module).contains(&name.as_str())
                || (adapter && ["pipeline", "store"].contains(&name.as_str()));
            if !ok {
                broken.push(format!(
                    "{}:{line}: {module} names crate::{name}",
                    rel.display()
                ));
            }
        }
    }
    assert!(broken.is_empty(), "layering broken:\n{}", broken.join("\n"));
}

#[test]
fn the_rule_catches_an_upward_import() {
    // The checker itself can fail: a file naming a module above it is reported.
    let dir = std::env::temp_dir().join(format!("multigrasp-layers-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("x.rs");
    std::fs::write(&f, "use crate::synth::Evaluator;\n// crate::sim in a comment\nuse crate::{math, scene::Scene};\n").unwrap();
    let refs = crate_refs(&f);
    std::fs::remove_dir_all(&dir).unwrap();
    let names: Vec<&str> = refs.iter().map(|(_, n)| n.as_str()).collect();
    assert_eq!(names, ["synth", "math", "scene"]);
    assert!(!allowed("hand").contains(&"synth"));
}

#[test]
fn rollouts_and_refinement_need_an_energy_not_synthesis() {
    // The energy of Eq. (1) is its own module below synthesis, refinement and reaching.
    for user in ["sim", "refine", "generate", "energy"] {
        assert!(!allowed(user).contains(&"synth"), "{user} may name synth");
    }
    for user in ["synth", "sim", "refine", "generate"] {
        assert!(
            allowed(user).contains(&"energy"),
            "{user} may not name energy"
        );
    }
}
