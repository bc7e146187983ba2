//! Mutated input: valid pipeline files, URDFs, OBJ and STL meshes and grasp tables, mutated
//! (lines deleted, duplicated or swapped; numbers replaced by NaN, infinities, -1, 1e300 or
//! huge integers; values of another type; keys and columns dropped; bytes truncated or
//! flipped), fed to the parsers in this process (thousands of cases) and to the binary
//! (tens). Never a panic, never a hang: an error names the file and what is wrong (exit
//! status 2) and leaves the dataset as it was; an accepted input gives a sane result.
//! Seeded (the same cases every run), no regression files, about a minute in all; each test
//! prints how many cases it tried and how many were accepted and refused.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::ops::Range;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array,
    Int64Array, RecordBatch, StringArray, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use multigrasp::hand::{HandModel, HandOptions, HandSpec, SHADOW_SPEC, SHADOW_URDF};
use multigrasp::object::{CompileOptions, icosphere};
use multigrasp::pipeline::{self, Registry, RunOptions, f32_vectors};
use multigrasp::scene::decode_grasp_states;
use multigrasp::store::{ColumnType, Dataset, Elem, SchemaSet, TableSchema, read_parquet_files};
use proptest::prelude::*;
use proptest::sample::{Index, select};
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};

use crate::common::*;

// ---------------------------------------------------------------------------------------
// The runner, the bounds, the tally.

/// A runner with a fixed seed, `cases` cases, and no regression files.
fn runner(cases: u32, seed: u8) -> TestRunner {
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 64,
        ..Config::default()
    };
    TestRunner::new_with_rng(
        config,
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

/// Runs `f` on a thread of the main thread's stack size; a panic or a run past `limit` is
/// an error saying which.
fn bounded<T: Send + 'static>(
    limit: Duration,
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, String> {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .stack_size(8 << 20)
        .spawn(move || {
            let r = catch_unwind(AssertUnwindSafe(f));
            let _ = tx.send(r);
        })
        .expect("a thread");
    match rx.recv_timeout(limit) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(p)) => Err(format!(
            "panicked: {}",
            p.downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default()
        )),
        Err(_) => Err(format!("hung: no answer within {limit:?}")),
    }
}

/// Cases tried, accepted and refused by one test.
#[derive(Default)]
struct Tally {
    tried: Cell<u32>,
    accepted: Cell<u32>,
    refused: Cell<u32>,
}

impl Tally {
    fn count(&self, accepted: bool) {
        self.tried.set(self.tried.get() + 1);
        let c = if accepted {
            &self.accepted
        } else {
            &self.refused
        };
        c.set(c.get() + 1);
    }

    /// Prints the counts and checks that the mutations reached both outcomes.
    fn report(&self, what: &str, start: Instant, cases: u32, want_accepted: bool) {
        figures(
            &format!("mutate {what}"),
            &format!(
                "mutate: {what}: {} cases tried, {} accepted, {} refused, {:.1} s",
                self.tried.get(),
                self.accepted.get(),
                self.refused.get(),
                start.elapsed().as_secs_f64()
            ),
        );
        assert_eq!(self.tried.get(), cases, "{what}: every case ran once");
        assert!(
            self.refused.get() * 20 >= cases,
            "{what}: under 5% of the mutants were refused: the mutations do not bite"
        );
        if want_accepted {
            assert!(self.accepted.get() > 0, "{what}: no mutant was accepted");
        }
    }
}

fn fail(what: impl std::fmt::Display, input: &[u8]) -> TestCaseError {
    let text = String::from_utf8_lossy(input);
    let shown: String = text.chars().take(4000).collect();
    TestCaseError::fail(format!("{what}\n--- the input ---\n{shown}"))
}

/// Tallies an in-process parse: refused with a message naming one of `names`, or accepted
/// and sound (`check` gave `Ok`); an accepted `what` that `check` finds broken fails.
fn judge<E: std::fmt::Display, B: std::fmt::Display>(
    r: Result<Result<(), B>, E>,
    names: &[&str],
    what: &str,
    input: &[u8],
    tally: &Tally,
) -> Result<(), TestCaseError> {
    match r {
        Err(e) => {
            tally.count(false);
            let msg = e.to_string();
            if !names.iter().any(|n| msg.contains(n)) {
                return Err(fail(
                    format!("the error does not name the file: {msg}"),
                    input,
                ));
            }
        }
        Ok(Err(bad)) => return Err(fail(format!("an accepted {what} is broken: {bad}"), input)),
        Ok(Ok(())) => tally.count(true),
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Mutations of text (pipeline files, URDFs, OBJ and ASCII STL) and of bytes.

/// Which tokens count as values, and what replaces them.
struct Grammar {
    values: fn(&[u8]) -> Vec<Range<usize>>,
    replacements: &'static [&'static str],
    inserts: &'static [&'static str],
}

const NUMBERS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "-1",
    "0",
    "1e300",
    "-1e300",
    "1e-300",
    "2147483648",
    "4294967296",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551616",
    "0.5",
];

const TOML: Grammar = Grammar {
    values: toml_values,
    replacements: &[
        "\"x\"",
        "\"\"",
        "1",
        "-1",
        "0",
        "1.5",
        "nan",
        "inf",
        "true",
        "[]",
        "[1, 2]",
        "[\"a\"]",
        "{}",
        "{ a = 1 }",
        "9223372036854775807",
        "1e300",
        "\"/\"",
        "'''\nx\n'''",
    ],
    inserts: &[
        "",
        "# a comment",
        "[[stage]]",
        "[pipeline]",
        "x = 1",
        "params = 3",
        "[stage.params]",
        "id = \"a\"",
        "kind = \"objects\"",
        "inputs = { rows = \"gen\" }",
        "shards = { count = 4294967295 }",
        "shards = { over = \"rows\", size = 0 }",
        "seed = -1",
        "= =",
        "[[stage.params.objects]]",
    ],
};

const XML: Grammar = Grammar {
    values: xml_values,
    replacements: &[
        "",
        "NaN",
        "nan",
        "inf",
        "-inf",
        "-1",
        "0",
        "1e300",
        "-1e300",
        "x",
        "0 0",
        "1 2 3 4",
        "nan nan nan",
        "1e300 1e300 1e300",
        "0 0 0",
        "1e-300 0 0",
        "package://x/y.stl",
        "revolute",
        "floating",
        "planar",
        "continuous",
        "prismatic",
        "fixed",
        "palm",
        "forearm",
        "rh_FFJ1",
    ],
    inserts: &[
        "",
        "<link name=\"extra\"/>",
        "<joint name=\"j\" type=\"fixed\"><parent link=\"palm\"/><child link=\"palm\"/></joint>",
        "<link name=\"palm\"/>",
        "</robot>",
        "<robot name=\"r\">",
        "<",
        "<!--",
        "<mimic joint=\"nope\"/>",
        "<sphere radius=\"1e300\"/>",
        "<origin xyz=\"1e300 0 0\" rpy=\"nan 0 0\"/>",
    ],
};

const MESH: Grammar = Grammar {
    values: tokens,
    replacements: &[
        "nan",
        "inf",
        "-inf",
        "-1",
        "0",
        "1e38",
        "1e300",
        "4294967296",
        "99999999999",
        "-99999",
        "x",
        "1/2/3",
        "1//",
        "v",
        "f",
        "vertex",
        "facet",
        "endloop",
        "endsolid",
        "solid",
    ],
    inserts: &[
        "",
        "v nan 0 0",
        "v 1e300 0 0",
        "f 1 2 99999999",
        "f 0 0 0",
        "f -1 -2 -3",
        "f 1",
        "f 1 2 3 4 5 6 7 8",
        "o x",
        "g",
        "usemtl m",
        "mtllib nope.mtl",
        "facet normal 0 0 0",
        "outer loop",
        "vertex 1e38 1e38 1e38",
        "vertex nan 0 0",
        "endloop",
        "endfacet",
        "endsolid",
        "solid x",
    ],
};

#[derive(Debug, Clone)]
enum Op {
    DeleteLine(Index),
    DuplicateLine(Index),
    SwapLines(Index, Index),
    Insert(Index, &'static str),
    Number(Index, &'static str),
    Value(Index, &'static str),
    Truncate(Index),
    Flip(Index, u8),
}

/// One to three mutations of a text in grammar `g`.
fn text_ops(g: &'static Grammar) -> impl Strategy<Value = Vec<Op>> {
    let op = prop_oneof![
        3 => any::<Index>().prop_map(Op::DeleteLine),
        1 => any::<Index>().prop_map(Op::DuplicateLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Op::SwapLines(a, b)),
        1 => (any::<Index>(), select(g.inserts)).prop_map(|(i, s)| Op::Insert(i, s)),
        4 => (any::<Index>(), select(NUMBERS)).prop_map(|(i, s)| Op::Number(i, s)),
        3 => (any::<Index>(), select(g.replacements)).prop_map(|(i, s)| Op::Value(i, s)),
        1 => any::<Index>().prop_map(Op::Truncate),
        1 => (any::<Index>(), 1u8..=255).prop_map(|(i, m)| Op::Flip(i, m)),
    ];
    prop::collection::vec(op, 1..=3)
}

fn lines(b: &[u8]) -> Vec<Vec<u8>> {
    b.split(|&c| c == b'\n').map(|l| l.to_vec()).collect()
}

fn unlines(l: &[Vec<u8>]) -> Vec<u8> {
    l.join(&b'\n')
}

fn replace(b: &mut Vec<u8>, r: Range<usize>, with: &str) {
    b.splice(r, with.bytes());
}

fn apply_text(base: &[u8], ops: &[Op], g: &Grammar) -> Vec<u8> {
    let mut b = base.to_vec();
    for op in ops {
        match op {
            Op::DeleteLine(i) => {
                let mut l = lines(&b);
                l.remove(i.index(l.len()));
                b = unlines(&l);
            }
            Op::DuplicateLine(i) => {
                let mut l = lines(&b);
                let k = i.index(l.len());
                l.insert(k, l[k].clone());
                b = unlines(&l);
            }
            Op::SwapLines(i, j) => {
                let mut l = lines(&b);
                let n = l.len();
                l.swap(i.index(n), j.index(n));
                b = unlines(&l);
            }
            Op::Insert(i, s) => {
                let mut l = lines(&b);
                let k = i.index(l.len() + 1);
                l.insert(k, s.as_bytes().to_vec());
                b = unlines(&l);
            }
            Op::Number(i, s) => {
                let n = numbers(&b);
                if !n.is_empty() {
                    replace(&mut b, n[i.index(n.len())].clone(), s);
                }
            }
            Op::Value(i, s) => {
                let v = (g.values)(&b);
                if !v.is_empty() {
                    replace(&mut b, v[i.index(v.len())].clone(), s);
                }
            }
            Op::Truncate(i) => {
                let k = i.index(b.len() + 1);
                b.truncate(k);
            }
            Op::Flip(i, m) => {
                if !b.is_empty() {
                    let k = i.index(b.len());
                    b[k] ^= m;
                }
            }
        }
    }
    b
}

fn is_word(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// Byte ranges of the numbers in a text (not the digits inside a word such as `rh_FFJ1`).
fn numbers(b: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = b[i].is_ascii_digit()
            || (matches!(b[i], b'-' | b'+' | b'.') && b.get(i + 1).is_some_and(u8::is_ascii_digit));
        if !starts || (i > 0 && (is_word(b[i - 1]) || b[i - 1] == b'.')) {
            i += 1;
            continue;
        }
        let s = i;
        if matches!(b[i], b'-' | b'+') {
            i += 1;
        }
        while i < b.len() && (b[i].is_ascii_digit() || b[i] == b'.') {
            i += 1;
        }
        if i < b.len() && matches!(b[i], b'e' | b'E') {
            let mut j = i + 1;
            if j < b.len() && matches!(b[j], b'-' | b'+') {
                j += 1;
            }
            if j < b.len() && b[j].is_ascii_digit() {
                i = j;
                while i < b.len() && b[i].is_ascii_digit() {
                    i += 1;
                }
            }
        }
        if i < b.len() && is_word(b[i]) {
            // Part of a word (`3d`): not a number.
            while i < b.len() && is_word(b[i]) {
                i += 1;
            }
            continue;
        }
        out.push(s..i);
    }
    out
}

/// TOML values: strings, numbers, booleans and one-line arrays after `=`.
fn toml_values(b: &[u8]) -> Vec<Range<usize>> {
    let mut out = numbers(b);
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'#' => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'"' => {
                let s = i;
                i += 1;
                while i < b.len() && b[i] != b'"' && b[i] != b'\n' {
                    i += 1;
                }
                out.push(s..(i + 1).min(b.len()));
                i += 1;
            }
            b'[' if b[..i].iter().rev().find(|c| !c.is_ascii_whitespace()) == Some(&b'=') => {
                let s = i;
                let mut depth = 0;
                while i < b.len() && b[i] != b'\n' {
                    match b[i] {
                        b'[' => depth += 1,
                        b']' => depth -= 1,
                        _ => {}
                    }
                    i += 1;
                    if depth == 0 {
                        break;
                    }
                }
                out.push(s..i);
            }
            b't' | b'f' if (i == 0 || !is_word(b[i - 1])) => {
                let w = if b[i..].starts_with(b"true") { 4 } else { 5 };
                if (b[i..].starts_with(b"true") || b[i..].starts_with(b"false"))
                    && b.get(i + w).is_none_or(|c| !is_word(*c))
                {
                    out.push(i..i + w);
                }
                i += 1;
            }
            _ => i += 1,
        }
    }
    out.sort_by_key(|r| r.start);
    out
}

/// XML attribute values (between the quotes).
fn xml_values(b: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 1 < b.len() {
        if b[i] == b'=' && b[i + 1] == b'"' {
            let s = i + 2;
            let mut j = s;
            while j < b.len() && b[j] != b'"' {
                j += 1;
            }
            out.push(s..j);
            i = j;
        }
        i += 1;
    }
    out
}

/// Whitespace-separated tokens.
fn tokens(b: &[u8]) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        if b[i].is_ascii_whitespace() {
            i += 1;
            continue;
        }
        let s = i;
        while i < b.len() && !b[i].is_ascii_whitespace() {
            i += 1;
        }
        out.push(s..i);
    }
    out
}

#[derive(Debug, Clone)]
enum BinOp {
    Truncate(Index),
    Flip(Index, u8),
    Zero(Index, u8),
    /// A little-endian u32 at a 4-byte boundary.
    U32(Index, u32),
    /// A little-endian f32 at a 4-byte boundary.
    F32(Index, f32),
    /// The format's count field: a binary STL's triangle count, a Parquet footer's length.
    Count(u32),
}

const U32S: &[u32] = &[0, 1, 3, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 1_000_000];
const F32S: &[f32] = &[
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    0.0,
    -1.0,
];

fn bin_ops() -> impl Strategy<Value = Vec<BinOp>> {
    let op = prop_oneof![
        1 => any::<Index>().prop_map(BinOp::Truncate),
        2 => (any::<Index>(), 1u8..=255).prop_map(|(i, m)| BinOp::Flip(i, m)),
        1 => (any::<Index>(), 1u8..=64).prop_map(|(i, n)| BinOp::Zero(i, n)),
        1 => (any::<Index>(), select(U32S)).prop_map(|(i, v)| BinOp::U32(i, v)),
        2 => (any::<Index>(), select(F32S)).prop_map(|(i, v)| BinOp::F32(i, v)),
        1 => select(U32S).prop_map(BinOp::Count),
    ];
    prop::collection::vec(op, 1..=3)
}

fn apply_bin(base: &[u8], ops: &[BinOp], count_at: fn(usize) -> Option<usize>) -> Vec<u8> {
    let mut b = base.to_vec();
    let put = |b: &mut Vec<u8>, at: usize, v: [u8; 4]| {
        if at + 4 <= b.len() {
            b[at..at + 4].copy_from_slice(&v);
        }
    };
    for op in ops {
        let n = b.len();
        match op {
            BinOp::Truncate(i) => b.truncate(i.index(n + 1)),
            BinOp::Flip(i, m) if n > 0 => b[i.index(n)] ^= m,
            BinOp::Zero(i, len) if n > 0 => {
                let s = i.index(n);
                for c in &mut b[s..(s + *len as usize).min(n)] {
                    *c = 0;
                }
            }
            BinOp::U32(i, v) if n >= 4 => put(&mut b, i.index(n / 4) * 4, v.to_le_bytes()),
            BinOp::F32(i, v) if n >= 4 => put(&mut b, i.index(n / 4) * 4, v.to_le_bytes()),
            BinOp::Count(v) => {
                if let Some(at) = count_at(n) {
                    put(&mut b, at, v.to_le_bytes());
                }
            }
            _ => {}
        }
    }
    b
}

// ---------------------------------------------------------------------------------------
// Pipeline files.

fn registry() -> &'static Registry {
    static R: OnceLock<Registry> = OnceLock::new();
    R.get_or_init(multigrasp::stages::builtin)
}

/// What a resolved pipeline is, for comparing two: per stage, its id, kind, parameters and
/// sharding.
fn pipeline_shape(p: &pipeline::Pipeline) -> Vec<String> {
    p.stages
        .iter()
        .map(|s| {
            format!(
                "{} {} {} {:?} {:?}",
                s.id, s.kind, s.params.canonical, s.sharding, s.inputs
            )
        })
        .collect()
}

/// A NaN in a stage's `params`, as a dotted path, if the TOML document has one.
fn nan_param(doc: &toml::Table) -> Option<String> {
    fn walk(v: &toml::Value, path: String) -> Option<String> {
        match v {
            toml::Value::Float(f) if f.is_nan() => Some(path),
            toml::Value::Table(t) => t.iter().find_map(|(k, v)| walk(v, format!("{path}.{k}"))),
            toml::Value::Array(a) => a
                .iter()
                .enumerate()
                .find_map(|(i, v)| walk(v, format!("{path}[{i}]"))),
            _ => None,
        }
    }
    let stages = doc.get("stage")?.as_array()?;
    stages
        .iter()
        .enumerate()
        .find_map(|(i, s)| walk(s.as_table()?.get("params")?, format!("stage[{i}].params")))
}

/// The pipelines mutated in process: the shipped quick pipeline, the two-stage pipeline of
/// the tests, and a chain with every parameter table spelled out.
fn pipeline_bases(dir: &Path) -> Vec<String> {
    let quick =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/quick.toml"))
            .unwrap();
    let ds = dir.join("ds");
    let chain = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\n\
         [stage.params]\ncatalog = \"train\"\npoints = 256\ngrid_resolution = 32\nsurface_samples = 500\n\n\
         [[stage.params.objects]]\nname = \"ball\"\nshape = {{ type = \"mesh\", path = \"{}\", scale = 0.001 }}\n\
         density = 700.0\nsplit = \"test_geometry\"\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ sizes = [1, 2], per_combo = 2 }}\nshards = {{ count = 2 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\n\
         inputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 8, object_points = 256, max_per_combo = 1, \
         schedule = {{ noise = 0.1, temp_period = 30 }}, weights = {{ fc = 1.0, dis = 100.0, pen = 100.0 }} }}\n\
         shards = {{ over = \"placements\", size = 4 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ mu = 0.5, min_contacts = 2 }}\n\n\
         [[stage]]\nid = \"roll\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 3, max_grasps = 4, perturb_rot_rad = 0.1, protocol = {{ lift_s = 1.0, hold_s = 0.5 }}, sim = {{ friction = 1.0 }}, plan = {{ waypoints = 10 }} }}\n",
        header("chain", &ds, 3),
        dir.join("ball.obj").display()
    );
    vec![quick, gen_and_summary("gen", &ds, 300, 2), chain]
}

/// Mutated pipeline files through `pipeline::load` (parse and resolve): refused with the file,
/// a line or field, and a message; or accepted, and then the same pipeline as the original
/// when the TOML means the same, and no NaN accepted as a parameter.
#[test]
fn mutated_pipeline_files_are_refused_by_name_or_mean_what_they_say() {
    const CASES: u32 = 2400;
    let s = Scratch::new("mutate-pipelines");
    std::fs::write(s.join("ball.obj"), obj_text(&icosphere(30.0, 1))).unwrap();
    let bases = pipeline_bases(&s.path);
    let mut shapes = Vec::new();
    for (i, b) in bases.iter().enumerate() {
        let f = s.join(&format!("base{i}.toml"));
        std::fs::write(&f, b).unwrap();
        let p = pipeline::load(&f, registry(), None).unwrap_or_else(|e| panic!("base {i}: {e}"));
        shapes.push(pipeline_shape(&p));
    }
    let tally = Tally::default();
    let start = Instant::now();
    let strategy = (0..bases.len(), text_ops(&TOML));
    runner(CASES, 1)
        .run(&strategy, |(which, ops)| {
            let text = apply_text(bases[which].as_bytes(), &ops, &TOML);
            let file = s.join("mutant.toml");
            std::fs::write(&file, &text).unwrap();
            let f = file.clone();
            let r = bounded(Duration::from_secs(10), move || {
                pipeline::load(&f, registry(), None).map(|p| pipeline_shape(&p))
            })
            .map_err(|e| fail(e, &text))?;
            match r {
                Err(e) => {
                    tally.count(false);
                    let msg = e.to_string();
                    if e.file != file || !msg.starts_with(&file.display().to_string()) {
                        return Err(fail(
                            format!("the error does not name the file: {msg}"),
                            &text,
                        ));
                    }
                    if e.line.is_none() && e.field.is_empty() {
                        return Err(fail(format!("no line and no field: {msg}"), &text));
                    }
                    if e.message.trim().is_empty() {
                        return Err(fail(format!("no message: {msg}"), &text));
                    }
                }
                Ok(shape) => {
                    tally.count(true);
                    let doc: Option<toml::Table> = std::str::from_utf8(&text)
                        .ok()
                        .and_then(|t| toml::from_str(t).ok());
                    let doc = doc.ok_or_else(|| fail("accepted a file that is not TOML", &text))?;
                    if let Some(path) = nan_param(&doc) {
                        return Err(fail(format!("accepted NaN at {path}"), &text));
                    }
                    let base: toml::Table = toml::from_str(&bases[which]).unwrap();
                    if doc == base && shape != shapes[which] {
                        return Err(fail(
                            format!(
                                "the same TOML resolved differently:\n{shape:#?}\nvs\n{:#?}",
                                shapes[which]
                            ),
                            &text,
                        ));
                    }
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("pipeline files (in process)", start, CASES, true);
}

/// Runs the binary with a wall-clock bound; stdout and stderr go to files (no pipe fills).
fn run_bounded(
    cwd: &Path,
    args: &[&str],
    limit: Duration,
) -> Result<(Option<i32>, String), String> {
    let out = cwd.join(".stdout");
    let err = cwd.join(".stderr");
    let mut child = Command::new(bin())
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .expect("the binary starts");
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let stderr = std::fs::read_to_string(&err).unwrap_or_default();
            if status.code().is_none() {
                use std::os::unix::process::ExitStatusExt;
                return Err(format!("killed by signal {:?}: {stderr}", status.signal()));
            }
            return Ok((status.code(), stderr));
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!(
                "hung: `multigrasp {}` ran past {limit:?}",
                args.join(" ")
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Checks one run of the binary: exit 0, or exit 2 with a message naming `names` (any of
/// them) and the dataset unchanged; never a panic, a signal or a hang.
fn check_cli(
    code: Option<i32>,
    err: &str,
    names: &[&str],
    before: &BTreeMap<String, String>,
    ds: &Path,
    input: &[u8],
    tally: &Tally,
) -> Result<(), TestCaseError> {
    if err.contains("panicked") {
        return Err(fail(format!("a panic: {err}"), input));
    }
    match code {
        Some(0) => tally.count(true),
        Some(2) => {
            tally.count(false);
            if !names.iter().any(|n| err.contains(n)) {
                return Err(fail(
                    format!("the error names none of {names:?}: {err}"),
                    input,
                ));
            }
            if ds.exists() {
                // What is committed: the tables and the snapshots. A run that fails in a
                // stage leaves its event log (`_meta/runs/`) and may leave finished shards
                // in staging for the next run; neither is part of the dataset's contents.
                let kept =
                    |k: &&String| !k.starts_with("_meta/runs/") && !k.starts_with("_meta/staging/");
                let after = tree_digest(ds);
                let changed: Vec<&String> = after
                    .iter()
                    .filter(|(k, v)| before.get(*k) != Some(*v))
                    .map(|(k, _)| k)
                    .chain(before.keys().filter(|k| !after.contains_key(*k)))
                    .filter(kept)
                    .collect();
                if !changed.is_empty() {
                    return Err(fail(
                        format!("a refused run changed the dataset ({changed:?}): {err}"),
                        input,
                    ));
                }
            }
        }
        other => return Err(fail(format!("exit status {other:?}: {err}"), input)),
    }
    Ok(())
}

/// Mutated pipeline files through `multigrasp run` (a two-stage pipeline over a committed
/// dataset) and `multigrasp status` (the quick pipeline).
#[test]
fn mutated_pipeline_files_through_the_binary() {
    const CASES: u32 = 48;
    let s = Scratch::new("mutate-pipeline-cli");
    let ds = s.join("ds");
    let good = gen_and_summary("gen", &ds, 300, 2);
    let file = write_pipeline(&s.path, "good", &good);
    run_in_process(&load(&file, registry()), &RunOptions::default());
    let quick =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines/quick.toml"))
            .unwrap()
            .replace("datasets/quick", "ds");
    let bases = [good, quick];
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 2)
        .run(&(0..2usize, text_ops(&TOML)), |(which, ops)| {
            let text = apply_text(bases[which].as_bytes(), &ops, &TOML);
            let file = s.join("mutant.toml");
            std::fs::write(&file, &text).unwrap();
            let before = tree_digest(&ds);
            let cmd = if which == 0 { "run" } else { "status" };
            let args: &[&str] = if cmd == "run" {
                &["run", "-q", file.to_str().unwrap()]
            } else {
                &["status", file.to_str().unwrap()]
            };
            let (code, err) =
                run_bounded(&s.path, args, Duration::from_secs(60)).map_err(|e| fail(e, &text))?;
            check_cli(code, &err, &["mutant.toml"], &before, &ds, &text, &tally)?;
            if code == Some(0) && cmd == "run" {
                // Whatever ran, the original dataset still verifies.
                let report = Dataset::open(&ds).unwrap().verify().unwrap();
                if !report.problems.is_empty() {
                    return Err(fail(format!("{:?}", report.problems), &text));
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("pipeline files (binary)", start, CASES, true);
}

// ---------------------------------------------------------------------------------------
// URDFs (and the hand sidecar).

fn shadow_spec() -> HandSpec {
    HandSpec::parse(Path::new("shadow_hand.toml"), SHADOW_SPEC).unwrap()
}

/// What an accepted hand must be: finite link poses at zero and mid-range states, finite
/// surface points, and as many state numbers as 9 + dofs.
fn check_hand(m: &HandModel) -> Result<(), String> {
    if m.state_len() != 9 + m.dofs.len() {
        return Err(format!(
            "state_len {} for {} dofs",
            m.state_len(),
            m.dofs.len()
        ));
    }
    let mut ws = m.workspace();
    let mut mid = m.zero_state();
    for (k, d) in m.dofs.iter().enumerate() {
        if d.lower.is_finite() && d.upper.is_finite() {
            mid[9 + k] = 0.5 * (d.lower + d.upper);
        }
        if d.lower.is_nan() || d.upper.is_nan() || d.lower > d.upper {
            return Err(format!("dof {}: limits {} {}", d.name, d.lower, d.upper));
        }
    }
    for state in [m.zero_state(), mid] {
        m.forward(&state, &mut ws);
        if let Some(l) = ws.pos.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(format!("link {} at {:?}", m.links[l].name, ws.pos[l]));
        }
    }
    let pts = m.penetration_points(200);
    let mut x = vec![[0.0; 3]; pts.len()];
    ws.transform(&pts, &mut x);
    if x.iter().flatten().any(|v| !v.is_finite()) {
        return Err("a surface point is not finite".into());
    }
    Ok(())
}

/// Mutated Shadow Hand URDFs and sidecars through `HandModel::from_urdf_str`: refused with
/// the file named, or a hand whose kinematics and surface points are finite.
#[test]
fn mutated_urdfs_are_refused_by_name_or_give_a_working_hand() {
    const CASES: u32 = 700;
    let spec = shadow_spec();
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 3)
        .run(
            &(0..4usize, text_ops(&XML), text_ops(&TOML)),
            |(which, xml_ops, toml_ops)| {
                // Three in four mutate the URDF, one the sidecar.
                let (urdf, sidecar) = if which < 3 {
                    (apply_text(SHADOW_URDF.as_bytes(), &xml_ops, &XML), None)
                } else {
                    (
                        SHADOW_URDF.as_bytes().to_vec(),
                        Some(apply_text(SHADOW_SPEC.as_bytes(), &toml_ops, &TOML)),
                    )
                };
                let input = sidecar.clone().unwrap_or_else(|| urdf.clone());
                let spec = spec.clone();
                let u = urdf.clone();
                let r = bounded(Duration::from_secs(10), move || {
                    let spec = match &sidecar {
                        Some(t) => {
                            HandSpec::parse(Path::new("mutant.toml"), &String::from_utf8_lossy(t))?
                        }
                        None => spec,
                    };
                    let text = String::from_utf8_lossy(&u);
                    let m = HandModel::from_urdf_str(
                        Path::new("mutant.urdf"),
                        &text,
                        spec,
                        &HandOptions::default(),
                    )?;
                    Ok::<_, multigrasp::hand::HandError>(check_hand(&m))
                })
                .map_err(|e| fail(e, &input))?;
                judge(r, &["mutant.urdf", "mutant.toml"], "hand", &input, &tally)
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("URDFs and sidecars (in process)", start, CASES, true);
}

/// Mutated URDFs through `multigrasp hand info`.
#[test]
fn mutated_urdfs_through_the_binary() {
    const CASES: u32 = 24;
    let s = Scratch::new("mutate-urdf-cli");
    let ds = s.join("none");
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 4)
        .run(&text_ops(&XML), |ops| {
            let urdf = apply_text(SHADOW_URDF.as_bytes(), &ops, &XML);
            std::fs::write(s.join("mutant.urdf"), &urdf).unwrap();
            std::fs::write(s.join("mutant.toml"), SHADOW_SPEC).unwrap();
            let (code, err) = run_bounded(
                &s.path,
                &["hand", "info", "mutant.urdf", "--points", "300"],
                Duration::from_secs(30),
            )
            .map_err(|e| fail(e, &urdf))?;
            check_cli(
                code,
                &err,
                &["mutant.urdf", "mutant.toml"],
                &BTreeMap::new(),
                &ds,
                &urdf,
                &tally,
            )
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("URDFs (binary)", start, CASES, true);
}

// ---------------------------------------------------------------------------------------
// Meshes.

fn obj_text((v, f): &(Vec<nalgebra::Vector3<f64>>, Vec<[u32; 3]>)) -> String {
    let mut s = String::from("# an icosphere\no ball\n");
    for p in v {
        s.push_str(&format!("v {} {} {}\n", p.x, p.y, p.z));
    }
    for t in f {
        s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
    }
    s
}

fn stl_ascii((v, f): &(Vec<nalgebra::Vector3<f64>>, Vec<[u32; 3]>)) -> String {
    let mut s = String::from("solid ball\n");
    for t in f {
        s.push_str("  facet normal 0 0 0\n    outer loop\n");
        for &i in t {
            let p = v[i as usize];
            s.push_str(&format!("      vertex {} {} {}\n", p.x, p.y, p.z));
        }
        s.push_str("    endloop\n  endfacet\n");
    }
    s.push_str("endsolid ball\n");
    s
}

fn stl_binary((v, f): &(Vec<nalgebra::Vector3<f64>>, Vec<[u32; 3]>)) -> Vec<u8> {
    let mut b = vec![0u8; 80];
    b.extend_from_slice(&(f.len() as u32).to_le_bytes());
    for t in f {
        b.extend_from_slice(&[0u8; 12]);
        for &i in t {
            for k in 0..3 {
                b.extend_from_slice(&(v[i as usize][k] as f32).to_le_bytes());
            }
        }
        b.extend_from_slice(&[0u8; 2]);
    }
    b
}

/// The three mesh files mutated: a 4 cm icosphere (320 faces) as OBJ, ASCII STL and binary STL.
fn mesh_bases() -> [(&'static str, Vec<u8>); 3] {
    let m = icosphere(0.02, 2);
    [
        ("obj", obj_text(&m).into_bytes()),
        ("stl", stl_ascii(&m).into_bytes()),
        ("stl", stl_binary(&m)),
    ]
}

#[derive(Debug, Clone)]
enum MeshOps {
    Text(Vec<Op>),
    Bin(Vec<BinOp>),
}

fn mesh_ops() -> impl Strategy<Value = (usize, MeshOps)> {
    prop_oneof![
        (0..2usize, text_ops(&MESH)).prop_map(|(i, o)| (i, MeshOps::Text(o))),
        (Just(2usize), bin_ops()).prop_map(|(i, o)| (i, MeshOps::Bin(o))),
        // Binary ops on the text formats too: truncation and flipped bytes.
        (0..2usize, bin_ops()).prop_map(|(i, o)| (i, MeshOps::Bin(o))),
    ]
}

fn mutate_mesh(bases: &[(&str, Vec<u8>)], which: usize, ops: &MeshOps) -> Vec<u8> {
    match ops {
        MeshOps::Text(o) => apply_text(&bases[which].1, o, &MESH),
        MeshOps::Bin(o) => apply_bin(&bases[which].1, o, |n| (n >= 84).then_some(80)),
    }
}

/// What an accepted object must be: finite, positive volume, mass and radius, a finite
/// signed distance at its centre, and surface samples.
fn check_object(m: &multigrasp::object::ObjectModel) -> Result<(), String> {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !ok(m.volume) || !ok(m.mass) || !ok(m.radius) {
        return Err(format!(
            "volume {} mass {} radius {}",
            m.volume, m.mass, m.radius
        ));
    }
    if !m.sdf.distance(&m.centre).is_finite() || m.surface.is_empty() {
        return Err("no finite distance at the centre, or no surface samples".into());
    }
    if m.rest.is_empty() {
        return Err("no resting pose".into());
    }
    Ok(())
}

/// Mutated OBJ and STL files through `ObjectDef::compile`: refused with the file named, or an
/// object with finite, positive mass properties.
#[test]
fn mutated_meshes_are_refused_by_name_or_give_a_sound_object() {
    const CASES: u32 = 600;
    let s = Scratch::new("mutate-meshes");
    let bases = mesh_bases();
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 5)
        .run(&mesh_ops(), |(which, ops)| {
            let bytes = mutate_mesh(&bases, which, &ops);
            let file = s.join(&format!("mutant.{}", bases[which].0));
            std::fs::write(&file, &bytes).unwrap();
            let def = crate::meshes::mesh_def("mutant", &file);
            let r = bounded(Duration::from_secs(20), move || {
                let opts = CompileOptions {
                    grid_resolution: 16,
                    surface_samples: 200,
                    ..CompileOptions::default()
                };
                def.compile(Path::new("."), &opts).map(|m| check_object(&m))
            })
            .map_err(|e| fail(e, &bytes))?;
            judge(r, &[&file.display().to_string()], "object", &bytes, &tally)
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("OBJ and STL meshes (in process)", start, CASES, true);
}

/// An objects stage of one mesh (small grids), over a committed dataset.
fn mesh_pipeline(ds: &Path, mesh: &str) -> String {
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\n\
         [stage.params]\ncatalog = \"none\"\npoints = 64\ngrid_resolution = 16\nsurface_samples = 200\n\n\
         [[stage.params.objects]]\nname = \"ball\"\nshape = {{ type = \"mesh\", path = \"{mesh}\" }}\n",
        header("mesh", ds, 1)
    )
}

/// Mutated meshes through `multigrasp run` of an objects stage.
#[test]
fn mutated_meshes_through_the_binary() {
    const CASES: u32 = 30;
    let s = Scratch::new("mutate-mesh-cli");
    let ds = s.join("ds");
    let bases = mesh_bases();
    for (ext, bytes) in &bases {
        std::fs::write(s.join(&format!("good.{ext}")), bytes).unwrap();
    }
    let good = write_pipeline(&s.path, "good", &mesh_pipeline(&ds, "good.obj"));
    let (code, err) = run_bounded(
        &s.path,
        &["run", "-q", good.to_str().unwrap()],
        Duration::from_secs(60),
    )
    .unwrap();
    assert_eq!(code, Some(0), "{err}");
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 6)
        .run(&mesh_ops(), |(which, ops)| {
            let bytes = mutate_mesh(&bases, which, &ops);
            let name = format!("mutant.{}", bases[which].0);
            std::fs::write(s.join(&name), &bytes).unwrap();
            let file = write_pipeline(&s.path, "p", &mesh_pipeline(&ds, &name));
            let before = tree_digest(&ds);
            let (code, err) = run_bounded(
                &s.path,
                &["run", "-q", file.to_str().unwrap()],
                Duration::from_secs(60),
            )
            .map_err(|e| fail(e, &bytes))?;
            check_cli(code, &err, &[&name], &before, &ds, &bytes, &tally)
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("OBJ and STL meshes (binary)", start, CASES, true);
}

// ---------------------------------------------------------------------------------------
// Grasp tables.

/// A valid batch of `schema` with `n` rows: grasps of `hand` (its name, hash and dofs).
fn valid_batch(schema: &TableSchema, n: usize, hand: &HandModel) -> RecordBatch {
    let mut fields = Vec::new();
    let mut cols: Vec<ArrayRef> = Vec::new();
    for c in &schema.columns {
        let (arr, dt): (ArrayRef, DataType) = match &c.ty {
            ColumnType::Bool => {
                let a = BooleanArray::from((0..n).map(|i| i % 2 == 0).collect::<Vec<_>>());
                (Arc::new(a), DataType::Boolean)
            }
            ColumnType::Int32 => {
                let v = if c.name == "n_objects" { 2 } else { 1 };
                (Arc::new(Int32Array::from(vec![v; n])), DataType::Int32)
            }
            ColumnType::Int64 => (Arc::new(Int64Array::from(vec![1i64; n])), DataType::Int64),
            ColumnType::UInt32 => (
                Arc::new(arrow_array::UInt32Array::from(vec![1u32; n])),
                DataType::UInt32,
            ),
            ColumnType::UInt64 => (
                Arc::new(UInt64Array::from((0..n as u64).collect::<Vec<_>>())),
                DataType::UInt64,
            ),
            ColumnType::Float32 => (
                Arc::new(Float32Array::from(
                    (0..n).map(|i| 0.01 * i as f32).collect::<Vec<_>>(),
                )),
                DataType::Float32,
            ),
            ColumnType::Float64 => (
                Arc::new(Float64Array::from(vec![0.5; n])),
                DataType::Float64,
            ),
            ColumnType::Utf8 => {
                let v = match c.name.as_str() {
                    "hand" => hand.name.clone(),
                    "hand_hash" => hand.content_hash(),
                    "split" => "train".into(),
                    "combo_id" => "cube+cylinder".into(),
                    _ => "x".into(),
                };
                (Arc::new(StringArray::from(vec![v; n])), DataType::Utf8)
            }
            ColumnType::Vector(elem, len) => {
                let len = len.unwrap_or(match c.name.as_str() {
                    "q" => hand.dofs.len(),
                    "keypoints" => 93,
                    _ => 10,
                });
                let a = match elem {
                    Elem::Float32 => {
                        let unit = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0];
                        let v: Vec<f32> = (0..n * len)
                            .map(|i| {
                                if len == 6 {
                                    unit[i % 6]
                                } else {
                                    0.001 * (i % 7) as f32
                                }
                            })
                            .collect();
                        multigrasp::store::vector_column(v, len)
                    }
                    Elem::Int32 => multigrasp::store::int32_vector_column(
                        (0..n * len).map(|i| (i % 3) as i32 - 1).collect(),
                        len,
                    ),
                    Elem::UInt64 => multigrasp::store::uint64_vector_column(
                        (0..n * len as u64 as usize).map(|i| i as u64).collect(),
                        len,
                    ),
                };
                let dt = a.data_type().clone();
                (Arc::new(a), dt)
            }
            other => panic!("no test values for {other:?}"),
        };
        fields.push(Field::new(&c.name, dt, c.nullable));
        cols.push(arr);
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
}

#[derive(Debug, Clone, Copy)]
enum Special {
    Nan,
    Inf,
    NegInf,
    Huge,
    Negative,
    Zero,
}

#[derive(Debug, Clone)]
enum ColOp {
    Drop(Index),
    Rename(Index),
    Swap(Index, Index),
    /// The column as another type: 0 utf8, 1 float64, 2 int64, 3 bool, 4 float32, 5 uint64,
    /// 6 float32[len].
    Retype(Index, u8, usize),
    /// Every value of the column set to a special value.
    Values(Index, Special),
    Nulls(Index),
    NoRows,
    Duplicate(Index),
}

fn col_ops() -> impl Strategy<Value = Vec<ColOp>> {
    let special = select(vec![
        Special::Nan,
        Special::Inf,
        Special::NegInf,
        Special::Huge,
        Special::Negative,
        Special::Zero,
    ]);
    let op = prop_oneof![
        2 => any::<Index>().prop_map(ColOp::Drop),
        1 => any::<Index>().prop_map(ColOp::Rename),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| ColOp::Swap(a, b)),
        3 => (any::<Index>(), 0u8..7, select(vec![0usize, 1, 2, 3, 5, 6, 21, 23, 1000]))
            .prop_map(|(i, t, l)| ColOp::Retype(i, t, l)),
        4 => (any::<Index>(), special).prop_map(|(i, s)| ColOp::Values(i, s)),
        1 => any::<Index>().prop_map(ColOp::Nulls),
        1 => Just(ColOp::NoRows),
        1 => any::<Index>().prop_map(ColOp::Duplicate),
    ];
    prop::collection::vec(op, 1..=2)
}

fn special_f32(s: Special) -> f32 {
    match s {
        Special::Nan => f32::NAN,
        Special::Inf => f32::INFINITY,
        Special::NegInf => f32::NEG_INFINITY,
        Special::Huge => 3e38,
        Special::Negative => -1.0,
        Special::Zero => 0.0,
    }
}

/// A column with every value set to `s` (in the column's own type).
fn special_column(a: &ArrayRef, s: Special) -> ArrayRef {
    let n = a.len();
    let i64v = match s {
        Special::Huge | Special::Inf => i64::MAX,
        Special::Negative | Special::NegInf => -1,
        Special::Nan | Special::Zero => 0,
    };
    match a.data_type() {
        DataType::Float32 => Arc::new(Float32Array::from(vec![special_f32(s); n])),
        DataType::Float64 => Arc::new(Float64Array::from(vec![f64::from(special_f32(s)); n])),
        DataType::Int32 => Arc::new(Int32Array::from(vec![
            i64v.clamp(i32::MIN as i64, i32::MAX as i64)
                as i32;
            n
        ])),
        DataType::Int64 => Arc::new(Int64Array::from(vec![i64v; n])),
        DataType::UInt64 => Arc::new(UInt64Array::from(vec![
            if i64v < 0 {
                u64::MAX
            } else {
                i64v as u64
            };
            n
        ])),
        DataType::Utf8 => Arc::new(StringArray::from(vec![
            match s {
                Special::Zero => String::new(),
                Special::Huge => "x".repeat(100_000),
                _ => "nan".to_string(),
            };
            n
        ])),
        DataType::FixedSizeList(item, len) => {
            let l = *len as usize;
            match item.data_type() {
                DataType::Float32 => Arc::new(multigrasp::store::vector_column(
                    vec![special_f32(s); n * l],
                    l,
                )),
                DataType::Int32 => Arc::new(multigrasp::store::int32_vector_column(
                    vec![i64v.clamp(i32::MIN as i64, i32::MAX as i64) as i32; n * l],
                    l,
                )),
                _ => a.clone(),
            }
        }
        _ => a.clone(),
    }
}

fn retype(a: &ArrayRef, to: u8, len: usize) -> ArrayRef {
    let n = a.len();
    match to {
        0 => Arc::new(StringArray::from(vec!["1.5"; n])),
        1 => Arc::new(Float64Array::from(vec![1.5; n])),
        2 => Arc::new(Int64Array::from(vec![7i64; n])),
        3 => Arc::new(BooleanArray::from(vec![true; n])),
        4 => Arc::new(Float32Array::from(vec![0.25f32; n])),
        5 => Arc::new(UInt64Array::from(vec![3u64; n])),
        _ if len == 0 => Arc::new(FixedSizeListArray::new_null(
            Arc::new(multigrasp::store::vector_item_field()),
            0,
            n,
        )),
        _ => Arc::new(multigrasp::store::vector_column(vec![0.1; n * len], len)),
    }
}

fn apply_cols(base: &RecordBatch, ops: &[ColOp]) -> RecordBatch {
    let mut fields: Vec<Field> = base
        .schema()
        .fields()
        .iter()
        .map(|f| f.as_ref().clone())
        .collect();
    let mut cols: Vec<ArrayRef> = base.columns().to_vec();
    for op in ops {
        let n = cols.len();
        if n == 0 {
            break;
        }
        match op {
            ColOp::Drop(i) => {
                let k = i.index(n);
                fields.remove(k);
                cols.remove(k);
            }
            ColOp::Rename(i) => {
                let k = i.index(n);
                fields[k] = fields[k]
                    .clone()
                    .with_name(format!("{}_x", fields[k].name()));
            }
            ColOp::Swap(i, j) => {
                let (a, b) = (i.index(n), j.index(n));
                fields.swap(a, b);
                cols.swap(a, b);
            }
            ColOp::Retype(i, t, l) => {
                let k = i.index(n);
                cols[k] = retype(&cols[k], *t, *l);
                fields[k] = Field::new(fields[k].name(), cols[k].data_type().clone(), true);
            }
            ColOp::Values(i, s) => {
                let k = i.index(n);
                cols[k] = special_column(&cols[k], *s);
                fields[k] = Field::new(fields[k].name(), cols[k].data_type().clone(), true);
            }
            ColOp::Nulls(i) => {
                let k = i.index(n);
                cols[k] = arrow_array::new_null_array(cols[k].data_type(), cols[k].len());
                fields[k] = fields[k].clone().with_nullable(true);
            }
            ColOp::NoRows => {
                cols = cols.iter().map(|c| c.slice(0, 0)).collect();
            }
            ColOp::Duplicate(i) => {
                let k = i.index(n);
                fields.push(fields[k].clone());
                cols.push(cols[k].clone());
            }
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
}

fn parquet_bytes(b: &RecordBatch) -> Vec<u8> {
    let mut out = Vec::new();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut out, b.schema(), None).unwrap();
    w.write(b).unwrap();
    w.close().unwrap();
    out
}

#[derive(Debug, Clone)]
enum TableOps {
    Cols(Vec<ColOp>),
    Bytes(Vec<BinOp>),
}

fn table_ops() -> impl Strategy<Value = TableOps> {
    prop_oneof![
        3 => col_ops().prop_map(TableOps::Cols),
        1 => bin_ops().prop_map(TableOps::Bytes),
    ]
}

/// The bytes of a mutated table file, and the batch written (for column mutations).
fn mutate_table(base: &RecordBatch, ops: &TableOps) -> (Vec<u8>, Option<RecordBatch>) {
    match ops {
        TableOps::Cols(o) => {
            let b = apply_cols(base, o);
            (parquet_bytes(&b), Some(b))
        }
        TableOps::Bytes(o) => (
            apply_bin(&parquet_bytes(base), o, |n| n.checked_sub(8)),
            None,
        ),
    }
}

/// Mutated grasps tables through the readers a stage uses: `read_parquet_files`, an input
/// table's `read_all` (checked against the schema), `decode_grasp_states` and `f32_vectors`
/// (also on batches the schema check refuses): an error that names the file, or the column;
/// a table the schema check passes decodes to states of the hand's length; never a panic.
#[test]
fn mutated_grasp_tables_are_refused_by_name_or_decode() {
    const CASES: u32 = 1500;
    let s = Scratch::new("mutate-tables");
    let hand = Arc::new(HandModel::shadow_for_synthesis());
    let schema = SchemaSet::builtin().get("grasps").unwrap().clone();
    let base = valid_batch(&schema, 6, &hand);
    schema.check_batch(&base).unwrap();
    let names: Vec<String> = schema.columns.iter().map(|c| c.name.clone()).collect();
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 7)
        .run(&table_ops(), |ops| {
            let (bytes, _) = mutate_table(&base, &ops);
            let file = s.join("grasps.parquet");
            std::fs::write(&file, &bytes).unwrap();
            let (f, hand, names) = (file.clone(), hand.clone(), names.clone());
            let r = bounded(Duration::from_secs(10), move || -> Result<(), String> {
                let shown = f.display().to_string();
                let names_column = |m: &str| names.iter().any(|n| m.contains(n.as_str()));
                let raw = match read_parquet_files(&[(f.clone(), 6)], None) {
                    Ok(b) => b,
                    Err(e) if e.to_string().contains(&shown) => return Err(e.to_string()),
                    Err(e) => {
                        return Err(format!("BAD the read error does not name the file: {e}"));
                    }
                };
                // The decoders on whatever the file holds: an error naming a column, or states.
                for b in &raw {
                    let decoded = decode_grasp_states(b, &hand, "grasps");
                    let kp = f32_vectors(b, "grasps", "keypoints");
                    for e in [decoded.err(), kp.err()].into_iter().flatten() {
                        let m = e.to_string();
                        if !names_column(&m) && !m.contains("hand") {
                            return Err(format!("BAD a decoder error names no column: {m}"));
                        }
                    }
                }
                // What a stage reads: checked against the schema.
                let input = pipeline::InputTable {
                    slot: "grasps".into(),
                    dir: "grasps".into(),
                    table: "grasps".into(),
                    schema: "grasps".into(),
                    version: "v".into(),
                    snapshot: 1,
                    rows: 6,
                    files: vec![(f.clone(), 6)],
                };
                let batches = match input.read_all() {
                    Ok(b) => b,
                    Err(e) => {
                        let m = e.to_string();
                        if !m.contains(&shown) || !(names_column(&m) || m.contains("columns")) {
                            return Err(format!(
                                "BAD the schema error names no file or column: {m}"
                            ));
                        }
                        return Err(m);
                    }
                };
                let named = |e: multigrasp::pipeline::StageError| {
                    let m = e.to_string();
                    if names_column(&m) || m.contains("hand") {
                        m
                    } else {
                        format!("BAD a decoder error names no column: {m}")
                    }
                };
                for b in &batches {
                    let states = decode_grasp_states(b, &hand, "grasps").map_err(named)?;
                    let (kp, len) = f32_vectors(b, "grasps", "keypoints").map_err(named)?;
                    if states.len() != b.num_rows()
                        || states.iter().any(|s| s.len() != hand.state_len())
                    {
                        return Err("BAD states of the wrong length".into());
                    }
                    if kp.len() != len * b.num_rows() {
                        return Err("BAD keypoints of the wrong length".into());
                    }
                }
                Ok(())
            })
            .map_err(|e| fail(format!("{e} ({ops:?})"), &[]))?;
            match r {
                Ok(()) => tally.count(true),
                Err(m) if m.starts_with("BAD ") => return Err(fail(format!("{m} ({ops:?})"), &[])),
                Err(_) => tally.count(false),
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("grasp tables (in process)", start, CASES, true);
}

/// Mutated grasp tables through `multigrasp run`: a committed grasps file replaced by a
/// mutant (the snapshot's size, hash and rows updated to match, as a hand-edited dataset
/// would be), then a summary of it forced to rerun.
#[test]
fn mutated_grasp_tables_through_the_binary() {
    const CASES: u32 = 30;
    let s = Scratch::new("mutate-table-cli");
    let ds = s.join("ds");
    let good = gen_and_summary("gen", &ds, 300, 2);
    let file = write_pipeline(&s.path, "good", &good);
    run_in_process(&load(&file, registry()), &RunOptions::default());
    let base = {
        let batches = read_table(&ds, "grasps");
        arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap()
    };
    let d = Dataset::open(&ds).unwrap();
    let snap_id = *d.snapshot_ids().unwrap().last().unwrap();
    let snap_file = ds
        .join("_meta/snapshots")
        .join(format!("{snap_id:08}.json"));
    assert!(snap_file.is_file(), "{}", snap_file.display());
    let snap_text = std::fs::read_to_string(&snap_file).unwrap();
    let victim = d.latest().unwrap().tables["grasps"].files[0].path.clone();
    let victim_bytes = std::fs::read(ds.join(&victim)).unwrap();
    let tally = Tally::default();
    let start = Instant::now();
    runner(CASES, 8)
        .run(&table_ops(), |ops| {
            let (bytes, batch) = mutate_table(&base, &ops);
            let path = ds.join(&victim);
            std::fs::write(&path, &bytes).unwrap();
            // The snapshot made to agree with the file.
            let mut snap: serde_json::Value = serde_json::from_str(&snap_text).unwrap();
            let entry = &mut snap["tables"]["grasps"]["files"][0];
            entry["bytes"] = (bytes.len() as u64).into();
            entry["blake3"] = blake3::hash(&bytes).to_hex().to_string().into();
            entry["mtime_ns"] = multigrasp::store::mtime_ns(&path).into();
            if let Some(b) = &batch {
                entry["rows"] = (b.num_rows() as u64).into();
            }
            let rows: u64 = snap["tables"]["grasps"]["files"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| f["rows"].as_u64().unwrap())
                .sum();
            snap["tables"]["grasps"]["rows"] = rows.into();
            std::fs::write(&snap_file, serde_json::to_string_pretty(&snap).unwrap()).unwrap();
            let before = tree_digest(&ds);
            let (code, err) = run_bounded(
                &s.path,
                &["run", "-q", "--force", "sum", file.to_str().unwrap()],
                Duration::from_secs(60),
            )
            .map_err(|e| fail(e, format!("{ops:?}").as_bytes()))?;
            let r = check_cli(
                code,
                &err,
                &[&victim],
                &before,
                &ds,
                format!("{ops:?}").as_bytes(),
                &tally,
            );
            // The committed state restored for the next case (a successful run committed a
            // new snapshot: remove it).
            for id in Dataset::open(&ds).unwrap().snapshot_ids().unwrap() {
                if id > snap_id {
                    std::fs::remove_file(ds.join("_meta/snapshots").join(format!("{id:08}.json")))
                        .unwrap();
                }
            }
            std::fs::write(&path, &victim_bytes).unwrap();
            std::fs::write(&snap_file, &snap_text).unwrap();
            r
        })
        .unwrap_or_else(|e| panic!("{e}"));
    tally.report("grasp tables (binary)", start, CASES, true);
}
