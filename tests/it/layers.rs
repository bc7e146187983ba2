//! The module layering of ARCHITECTURE.md, checked on the sources: `cli -> stages ->
//! areas -> energy -> scene -> hand, object -> math`, with each area's `stages` adapter
//! (`stages.rs`, or the files of a `stages/` folder) the only code that reaches the engine
//! (`pipeline`) and the store, and the engine knowing no stage kind. A `use` (or a
//! `crate::` path in code) that breaks a rule fails here with the file and line.
//!
//! The import graph has no circle either: not between modules (`crate::a` naming
//! `crate::b` and back), and not between the files of one module (`super::x`,
//! `crate::area::x` and `self::x` paths between them). A file naming its own module or an
//! enclosing one (`super::Item` from a child, the items its `mod.rs` declares) is not an
//! edge: a `mod.rs` is its folder's facade and shared core.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A path in code: its segments (`crate::a::{b, c::d}` gives `crate a b` and `crate a c d`)
/// and the line it starts on.
type CodePath = (usize, Vec<String>);

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Ident(String),
    Sep,
    Open,
    Close,
    Comma,
    Other,
}

/// The tokens of Rust source that paths are made of, with their lines: comments (and so doc
/// lines), string and character literals are skipped.
fn tokens(text: &str) -> Vec<(usize, Token)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let c: Vec<char> = code.chars().collect();
        let mut k = 0;
        while k < c.len() {
            let ch = c[k];
            if ch.is_ascii_alphanumeric() || ch == '_' {
                let start = k;
                while k < c.len() && (c[k].is_ascii_alphanumeric() || c[k] == '_') {
                    k += 1;
                }
                out.push((i + 1, Token::Ident(c[start..k].iter().collect())));
                continue;
            }
            match ch {
                ':' if c.get(k + 1) == Some(&':') => {
                    out.push((i + 1, Token::Sep));
                    k += 2;
                    continue;
                }
                '{' => out.push((i + 1, Token::Open)),
                '}' => out.push((i + 1, Token::Close)),
                ',' => out.push((i + 1, Token::Comma)),
                '"' => {
                    // A string literal (on one line; what is left of a longer one is skipped).
                    k += 1;
                    while k < c.len() && c[k] != '"' {
                        k += if c[k] == '\\' { 2 } else { 1 };
                    }
                }
                '\'' if c.get(k + 2) == Some(&'\'') => k += 2,
                '\'' if c.get(k + 1) == Some(&'\\') => {
                    // An escape: its closing quote is at least three on.
                    k += 3;
                    while k < c.len() && c[k] != '\'' {
                        k += 1;
                    }
                }
                c if c.is_whitespace() => {}
                _ => out.push((i + 1, Token::Other)),
            }
            k += 1;
        }
    }
    out
}

/// Expands the path (or `use` tree) at `at` after `prefix` into `out`; returns the index of
/// the first token after it.
fn expand(
    t: &[(usize, Token)],
    mut at: usize,
    line: usize,
    prefix: Vec<String>,
    out: &mut Vec<CodePath>,
) -> usize {
    let mut segs = prefix;
    loop {
        match t.get(at).map(|x| &x.1) {
            Some(Token::Ident(name)) => {
                segs.push(name.clone());
                at += 1;
                if t.get(at).map(|x| &x.1) != Some(&Token::Sep) {
                    out.push((line, segs));
                    return at;
                }
                at += 1;
            }
            // A group: each item is a path after the prefix (`x as y` names `x`).
            Some(Token::Open) => {
                at += 1;
                loop {
                    match t.get(at).map(|x| &x.1) {
                        None => return at,
                        Some(Token::Close) => return at + 1,
                        Some(Token::Ident(n)) if n == "as" => at += 2,
                        Some(Token::Ident(_) | Token::Open) => {
                            at = expand(t, at, line, segs.clone(), out)
                        }
                        Some(_) => at += 1,
                    }
                }
            }
            _ => {
                out.push((line, segs));
                return at;
            }
        }
    }
}

/// Every `crate::`, `super::` and `self::` path a source file names in code, expanded.
fn code_paths(file: &Path) -> Vec<CodePath> {
    let t = tokens(&std::fs::read_to_string(file).unwrap());
    let mut out = Vec::new();
    let mut at = 0;
    while at < t.len() {
        let starts = matches!(&t[at].1, Token::Ident(n) if n == "crate" || n == "super" || n == "self")
            && t.get(at + 1).map(|x| &x.1) == Some(&Token::Sep)
            && (at == 0 || t[at - 1].1 != Token::Sep);
        if starts {
            at = expand(&t, at, t[at].0, Vec::new(), &mut out);
        } else {
            at += 1;
        }
    }
    out
}

/// Every `crate::<module>` a source file names in code (comments and doc lines skipped).
fn crate_refs(file: &Path) -> Vec<(usize, String)> {
    code_paths(file)
        .into_iter()
        .filter(|(_, p)| p.len() > 1 && p[0] == "crate")
        .map(|(line, p)| (line, p[1].clone()))
        .fold(Vec::new(), |mut out, r| {
            // `use crate::a::{b, c}` names `a` once.
            if out.last() != Some(&r) {
                out.push(r);
            }
            out
        })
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
        // The synthetic fixtures draw their splits from the object area's names.
        "synthetic" => &["math", "pipeline", "store", "object"],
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

/// The top-level module of a file under `src` (`None` for the crate roots and binaries).
fn module_of(rel: &Path) -> Option<String> {
    let module = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy()
        .trim_end_matches(".rs")
        .to_string();
    (!["lib", "main", "bin"].contains(&module.as_str())).then_some(module)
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
        let Some(module) = module_of(rel) else {
            continue;
        };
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

/// The import graph of the sources under `src`: between files (module paths such as
/// `generate/stages/assemble.rs`), each edge with the file and line that makes it, and
/// between top-level modules.
struct Graph {
    files: BTreeMap<String, BTreeMap<String, (String, usize)>>,
    modules: BTreeMap<String, BTreeMap<String, (String, usize)>>,
}

/// The module path of a file under `src` (`a/b.rs` and `a/b/mod.rs` are `a b`).
fn module_path(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap();
    if last != "mod.rs" {
        parts.push(last.trim_end_matches(".rs").to_string());
    }
    parts
}

fn import_graph(src: &Path) -> Graph {
    let mut by_path: BTreeMap<Vec<String>, String> = BTreeMap::new();
    let files: Vec<(PathBuf, String, Vec<String>)> = sources(src)
        .into_iter()
        .filter_map(|f| {
            let rel = f.strip_prefix(src).unwrap().to_path_buf();
            module_of(&rel)?;
            let name = rel.to_string_lossy().replace('\\', "/");
            let path = module_path(&rel);
            by_path.insert(path.clone(), name.clone());
            Some((f, name, path))
        })
        .collect();
    let mut graph = Graph {
        files: BTreeMap::new(),
        modules: BTreeMap::new(),
    };
    for (file, name, here) in &files {
        graph.files.entry(name.clone()).or_default();
        graph.modules.entry(here[0].clone()).or_default();
        for (line, p) in code_paths(file) {
            // `super` in `a/b.rs` and in `a/b/mod.rs` (both module `a b`) is `a`.
            let mut at: Vec<String> = match p[0].as_str() {
                "crate" => Vec::new(),
                "self" => here.clone(),
                _ => here[..here.len() - 1].to_vec(),
            };
            // The deepest module the path names.
            let mut target = at.clone();
            for seg in &p[1..] {
                match seg.as_str() {
                    "super" => {
                        at.pop();
                        target = at.clone();
                    }
                    "self" => {}
                    _ => {
                        at.push(seg.clone());
                        if !by_path.contains_key(&at) {
                            break;
                        }
                        target = at.clone();
                    }
                }
            }
            let Some(first) = target.first() else {
                continue;
            };
            if first != &here[0] {
                graph
                    .modules
                    .entry(here[0].clone())
                    .or_default()
                    .entry(first.clone())
                    .or_insert((name.clone(), line));
                continue;
            }
            // Naming oneself or an enclosing module (its facade) is no edge.
            if here.starts_with(&target) {
                continue;
            }
            if let Some(to) = by_path.get(&target) {
                graph
                    .files
                    .entry(name.clone())
                    .or_default()
                    .entry(to.clone())
                    .or_insert((name.clone(), line));
            }
        }
    }
    graph
}

/// The circles of a graph: its strongly connected components of more than one node, each
/// sorted, with the edges inside it as `file:line: a -> b`.
fn circles(
    edges: &BTreeMap<String, BTreeMap<String, (String, usize)>>,
) -> Vec<(Vec<String>, Vec<String>)> {
    let reach = |from: &str| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.to_string()];
        while let Some(n) = todo.pop() {
            for m in edges.get(&n).into_iter().flat_map(|e| e.keys()) {
                if seen.insert(m.clone()) {
                    todo.push(m.clone());
                }
            }
        }
        seen
    };
    let reached: BTreeMap<&String, BTreeSet<String>> =
        edges.keys().map(|n| (n, reach(n))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for n in edges.keys() {
        if done.contains(n) || !reached[n].contains(n) {
            continue;
        }
        let members: Vec<String> = edges
            .keys()
            .filter(|m| reached[n].contains(*m) && reached[*m].contains(n))
            .cloned()
            .collect();
        let mut why = Vec::new();
        for a in &members {
            for (b, (file, line)) in &edges[a] {
                if members.contains(b) {
                    why.push(format!("{file}:{line}: {a} -> {b}"));
                }
            }
        }
        done.extend(members.iter().cloned());
        out.push((members, why));
    }
    out
}

#[test]
fn no_file_imports_one_that_imports_it_back() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let found = circles(&import_graph(&src).files);
    let broken: Vec<String> = found
        .iter()
        .map(|(members, why)| format!("{}:\n  {}", members.join(" <-> "), why.join("\n  ")))
        .collect();
    assert!(broken.is_empty(), "import circles:\n{}", broken.join("\n"));
}

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let found = circles(&import_graph(&src).modules);
    let broken: Vec<String> = found
        .iter()
        .map(|(members, why)| format!("{}:\n  {}", members.join(" <-> "), why.join("\n  ")))
        .collect();
    assert!(broken.is_empty(), "module circles:\n{}", broken.join("\n"));
}

#[test]
fn the_circle_check_finds_a_circle_and_only_circles() {
    // Two files of one module that import each other (one of them through a grouped,
    // multi-line `use`) and two modules that do; a child naming its own module's items is
    // not a circle, nor is a path in a comment or a string.
    let dir = std::env::temp_dir().join(format!("multigrasp-circles-{}", std::process::id()));
    let src = dir.join("src");
    std::fs::create_dir_all(src.join("a")).unwrap();
    std::fs::write(src.join("lib.rs"), "mod a;\nmod b;\nmod c;\n").unwrap();
    std::fs::write(
        src.join("a/mod.rs"),
        "mod x;\nmod y;\npub use x::X;\npub struct Core;\n",
    )
    .unwrap();
    std::fs::write(
        src.join("a/x.rs"),
        "use super::Core;\nuse super::{\n    y::Y,\n};\npub struct X;\nfn f() { crate::b::g(); }\n",
    )
    .unwrap();
    std::fs::write(src.join("a/y.rs"), "use crate::a::x::X;\npub struct Y;\n").unwrap();
    std::fs::write(src.join("b.rs"), "use crate::a::X;\npub fn g() {}\n").unwrap();
    std::fs::write(
        src.join("c.rs"),
        "// use crate::a::X;\nconst S: &str = \"crate::b::g\";\nuse crate::b::g;\n",
    )
    .unwrap();
    let graph = import_graph(&src);
    std::fs::remove_dir_all(&dir).unwrap();
    let files: Vec<Vec<String>> = circles(&graph.files).into_iter().map(|c| c.0).collect();
    assert_eq!(files, [vec!["a/x.rs".to_string(), "a/y.rs".to_string()]]);
    let modules: Vec<Vec<String>> = circles(&graph.modules).into_iter().map(|c| c.0).collect();
    assert_eq!(modules, [vec!["a".to_string(), "b".to_string()]]);
    assert!(graph.modules["c"].keys().eq(["b"]));
}
