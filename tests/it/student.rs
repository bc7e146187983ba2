//! Stage kind `distill_policy` and `rollout`'s `controller = "student"` (issue 38): DAgger
//! is real — the rounds aggregate the student's own states, its loss on them falls, the final
//! student lifts within reach of its scripted teacher and at least as well as behaviour
//! cloning on the teacher's states with the same episodes and updates; the table read back
//! by the rollout stage reproduces the distillation's evaluation attempt for attempt; bad
//! settings are refused naming the field.

use std::path::Path;

use arrow_array::{Array, BooleanArray, Float32Array, Int64Array, StringArray};
use multigrasp::pipeline::RunOptions;

use crate::common::{
    Scratch, cli, header, load, read_table, run_in_process, stderr, write_pipeline,
};

/// The student's settings in the test: a small network and camera, two DAgger rounds.
const STUDENT: &str =
    "student = { camera = { pixels = 32, points = 32 } }, dagger = { rounds = 3, epochs = 60 }";

/// Grasps of two duck+pear placements, their scripted rollouts, a student distilled by
/// DAgger from those rollouts' starts (`student` = its settings), the same by behaviour
/// cloning, and the student's rollouts from the same starts.
fn pipeline(ds: &Path, student: &str) -> String {
    let grasps =
        "inputs = { grasps = \"synth\", placements = \"placements\", objects = \"objects\" }";
    let splits =
        "splits = [\"train\", \"test_placement\", \"test_combination\", \"test_geometry\"]";
    let small = "student = { camera = { pixels = 32, points = 32 } }";
    format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"duck\", \"pear\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"duck\", \"pear\"]], per_combo = 2 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 8 }}\n\n\
         [[stage]]\nid = \"scripted\"\nkind = \"rollout\"\n{grasps}\n\
         params = {{ attempts = 2, {splits} }}\n\n\
         [[stage]]\nid = \"student\"\nkind = \"distill_policy\"\n{grasps}\n\
         params = {{ {splits}, attempts = 2, seeds = \"scripted\", {student} }}\n\n\
         [[stage]]\nid = \"bc\"\nkind = \"distill_policy\"\n{grasps}\n\
         params = {{ {splits}, attempts = 2, seeds = \"scripted\", {small}, dagger = {{ mode = \"bc\", rounds = 3, epochs = 60 }} }}\n\
         outputs = {{ policy = \"bc_policy\", distill_log = \"bc_log\" }}\n\n\
         [[stage]]\nid = \"student_rollouts\"\nkind = \"rollout\"\n\
         inputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\", policy = \"student.policy\" }}\n\
         params = {{ attempts = 2, {splits}, controller = \"student\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"student_rollouts\", trajectories = \"student_trajectories\" }}\n",
        header("stu", ds, 5)
    )
}

/// A distill_log: (round, actor, episodes, success, samples, loss) per row.
type Rounds = Vec<(i64, String, i64, f32, i64, f32)>;

fn rounds(ds: &Path, table: &str) -> Rounds {
    let mut out = Vec::new();
    for b in read_table(ds, table) {
        let col = |n: &str| b.column_by_name(n).unwrap().clone();
        let i64s = |n: &str| {
            col(n)
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        let f32s = |n: &str| {
            col(n)
                .as_any()
                .downcast_ref::<Float32Array>()
                .unwrap()
                .values()
                .to_vec()
        };
        let actor = col("actor");
        let actor = actor.as_any().downcast_ref::<StringArray>().unwrap();
        let (round, episodes, samples) = (i64s("round"), i64s("episodes"), i64s("samples"));
        let (success, loss) = (f32s("success"), f32s("loss"));
        for i in 0..b.num_rows() {
            out.push((
                round[i],
                actor.value(i).to_string(),
                episodes[i],
                success[i],
                samples[i],
                loss[i],
            ));
        }
    }
    out.sort_by_key(|r| r.0);
    out
}

fn successes(ds: &Path, table: &str) -> (usize, usize) {
    let mut n = (0, 0);
    for b in read_table(ds, table) {
        let c = b.column_by_name("success").unwrap();
        let c = c.as_any().downcast_ref::<BooleanArray>().unwrap();
        n.0 += (0..c.len()).filter(|&i| c.value(i)).count();
        n.1 += c.len();
    }
    n
}

#[test]
fn dagger_distils_the_scripted_teacher_into_a_point_cloud_student_that_rollouts_reproduce() {
    let s = Scratch::new("student_stage");
    let ds = s.join("ds");
    let file = write_pipeline(&s.path, "p", &pipeline(&ds, STUDENT));
    run_in_process(
        &load(&file, &multigrasp::stages::builtin()),
        &RunOptions {
            jobs: Some(2),
            ..Default::default()
        },
    );
    let dagger = rounds(&ds, "distill_log");
    let bc = rounds(&ds, "bc_log");
    let actors = |r: &Rounds| r.iter().map(|x| x.1.clone()).collect::<Vec<_>>();
    eprintln!("rounds {dagger:?} / {bc:?}");
    assert_eq!(
        actors(&dagger),
        ["teacher", "student", "student", "student", "evaluation"]
    );
    assert_eq!(
        actors(&bc),
        ["teacher", "teacher", "teacher", "teacher", "evaluation"]
    );
    let (scripted_ok, attempts) = successes(&ds, "rollouts");
    assert!(
        attempts >= 8,
        "the accepted grasps x 2 attempts: {attempts}"
    );
    let n = attempts as i64;
    for r in dagger.iter().chain(&bc) {
        assert_eq!(r.2, n, "every attempt runs once a round: {r:?}");
    }
    // Each training round adds its states (50 control steps an attempt, fewer only when one
    // diverged); the evaluation adds none.
    for log in [&dagger, &bc] {
        assert!(log[0].4 > 0 && log[0].4 <= n * 50, "{log:?}");
        for r in 1..4 {
            assert!(log[r].4 > log[r - 1].4, "{log:?}");
        }
        assert_eq!(log[4].4, log[3].4, "{log:?}");
        assert!(log[4].5.is_nan(), "{log:?}");
    }
    // The teacher's own round is the scripted controller at the student's control rate: the
    // same attempts as the scripted rollouts, lifted as often within two attempts.
    let one = 1.0 / attempts as f32;
    let teacher = dagger[0].3;
    let scripted = scripted_ok as f32 / attempts as f32;
    assert!(teacher >= 0.25, "a teacher worth distilling: {teacher}");
    assert!(
        (teacher - scripted).abs() <= 2.0 * one + 1e-6,
        "{teacher} vs {scripted}"
    );
    assert_eq!(dagger[0].3, bc[0].3, "the same teacher's round");
    // The student learns the teacher's actions: the squared error on the aggregated set is
    // a small fraction of the actions' range.
    let loss = dagger[3].5;
    assert!(loss < 0.005, "{dagger:?}");
    // The final student lifts within 10 points of its teacher, and at least as often as
    // behaviour cloning on the teacher's states alone.
    let (student, cloned) = (dagger[4].3, bc[4].3);
    assert!(student >= teacher - 0.1 - 1e-6, "{dagger:?}");
    assert!(student >= cloned, "DAgger {student} vs BC {cloned}");
    eprintln!(
        "scripted {scripted}, teacher {teacher}, student (DAgger) {student}, behaviour cloning {cloned}; rounds {dagger:?} / {bc:?}"
    );
    // The table read back drives the rollout stage's attempts from the same starts with the
    // same camera noise: the evaluation, attempt for attempt.
    let (ok, total) = successes(&ds, "student_rollouts");
    assert_eq!(total, attempts);
    assert_eq!(
        ok as f32 / total as f32,
        student,
        "the rollouts reproduce the evaluation"
    );

    // A student rollout without its table is refused, naming what is missing.
    let text = pipeline(&ds, STUDENT).replace(", policy = \"student.policy\"", "");
    let file = write_pipeline(&s.path, "q", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap()]);
    let err = stderr(&out);
    assert_ne!(out.status.code(), Some(0), "{err}");
    assert!(
        err.contains("controller = \"student\" needs a policy input"),
        "{err}"
    );
}

#[test]
fn bad_student_settings_are_refused_naming_the_field() {
    let s = Scratch::new("student_bad");
    let ds = s.join("ds");
    for (student, field) in [
        (
            "student = { camera = { points = 0 } }",
            "student.camera.points",
        ),
        ("student = { lift_m = nan }", "student.lift_m"),
        ("dagger = { epochs = 0 }", "dagger.epochs"),
        (
            "dagger = { mode = \"dag\" }",
            "params.dagger: unknown variant `dag`",
        ),
    ] {
        let text = pipeline(&ds, student);
        let file = write_pipeline(&s.path, "p", &text);
        let out = cli(&s.path, &["run", file.to_str().unwrap()]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{student}: {err}");
        assert!(err.contains(field), "{field}: {err}");
        assert!(!ds.join("policy").exists(), "nothing written");
    }
}
