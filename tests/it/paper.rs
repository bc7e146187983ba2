//! `multigrasp report --paper`: the paper's Tables I and II from a tiny dataset that runs
//! some settings (Syn-Pl, Gen-Pl, Gen-Pl without refinement, a specialist, the generalist,
//! the scripted controller with and without its squeeze) and not others.

use crate::common::*;
use multigrasp::pipeline::column;

/// A line of `text` that starts with `label` followed by two spaces (a table row).
fn row<'a>(text: &'a str, label: &str) -> &'a str {
    text.lines()
        .find(|l| l.strip_prefix(label).is_some_and(|r| r.starts_with("  ")))
        .unwrap_or_else(|| panic!("no row {label:?} in\n{text}"))
}

/// The cells of a table row (columns are two or more spaces apart).
fn cells(line: &str) -> Vec<String> {
    line.split("  ")
        .map(str::trim)
        .filter(|c| !c.is_empty())
        .map(String::from)
        .collect()
}

/// Success in percent with two decimals of the rows of `table` where `predicate` holds.
fn success(ds: &std::path::Path, table: &str, predicate: &str) -> String {
    let d = multigrasp::store::Dataset::open(ds).unwrap();
    let n = query_count(
        &d,
        &format!("SELECT count(*) AS n FROM {table} WHERE {predicate}"),
    );
    let k = query_count(
        &d,
        &format!("SELECT count(*) AS n FROM {table} WHERE {predicate} AND success"),
    );
    assert!(n > 0, "{table} where {predicate}: no rows");
    format!("{:.2}", 100.0 * k as f64 / n as f64)
}

#[test]
fn report_paper_lists_every_row_with_ours_where_run_and_dashes_where_not() {
    let s = Scratch::new("paper");
    let ds = s.join("ds");
    let loose =
        "fc_max = 1e6, contact_mm = 1e6, pen_mm = 1e6, table_mm = 1e6, spen_mm = 1e6, joints = 1e6";
    let objs = "placements = \"placements\", objects = \"objects\"";
    let text = format!(
        "{header}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 2, test_fraction = 0.5, held_out_pairs = [] }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ {objs} }}\n\
         params = {{ proposals = 3, steps = 40, mala_steps = 30 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\nparams = {{ {loose} }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", {objs} }}\n\n\
         [[stage]]\nid = \"trainset\"\nkind = \"assemble\"\n\
         inputs = {{ grasps = \"filter\", placements = \"placements\", object_points = \"objects\", metrics = \"metrics\" }}\n\n\
         [[stage]]\nid = \"generator\"\nkind = \"train_generator\"\n\
         inputs = {{ trainset = \"trainset\", trainset_points = \"trainset\", keypoint_stats = \"trainset\" }}\n\
         params = {{ steps = 4, width = 32, layers = 1, placements_per_batch = 1, grasps_per_placement = 2 }}\n\n\
         [[stage]]\nid = \"generated\"\nkind = \"generate\"\n\
         inputs = {{ model = \"generator\", {objs}, object_points = \"objects\" }}\n\
         params = {{ splits = [\"test_placement\"], per_placement = 3 }}\n\n\
         [[stage]]\nid = \"unrefined\"\nkind = \"generate\"\n\
         inputs = {{ model = \"generator\", {objs}, object_points = \"objects\" }}\n\
         params = {{ splits = [\"test_placement\"], per_placement = 3, refine = false }}\n\
         outputs = {{ generated = \"unrefined\" }}\n\n\
         [[stage]]\nid = \"joints_model\"\nkind = \"train_generator\"\n\
         inputs = {{ trainset = \"trainset\", trainset_points = \"trainset\", keypoint_stats = \"trainset\" }}\n\
         params = {{ output = \"joints\", steps = 4, width = 32, layers = 1, placements_per_batch = 1, grasps_per_placement = 2 }}\n\
         outputs = {{ model = \"joints_model\", training_log = \"joints_log\" }}\n\n\
         [[stage]]\nid = \"joint_pos\"\nkind = \"generate\"\n\
         inputs = {{ model = \"joints_model\", {objs}, object_points = \"objects\" }}\n\
         params = {{ splits = [\"test_placement\"], per_placement = 3 }}\n\
         outputs = {{ generated = \"joint_pos\" }}\n\n\
         [[stage]]\nid = \"joint_pos_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"joint_pos\", {objs} }}\n\
         outputs = {{ metrics = \"joint_pos_metrics\", grasp_contacts = \"joint_pos_contacts\" }}\n\n\
         [[stage]]\nid = \"noemb_model\"\nkind = \"train_generator\"\n\
         inputs = {{ trainset = \"trainset\", trainset_points = \"trainset\", keypoint_stats = \"trainset\" }}\n\
         params = {{ object_embedding = false, steps = 4, width = 32, layers = 1, placements_per_batch = 1, grasps_per_placement = 2 }}\n\
         outputs = {{ model = \"noemb_model\", training_log = \"noemb_log\" }}\n\n\
         [[stage]]\nid = \"noemb\"\nkind = \"generate\"\n\
         inputs = {{ model = \"noemb_model\", {objs}, object_points = \"objects\" }}\n\
         params = {{ splits = [\"test_placement\"], per_placement = 3 }}\n\
         outputs = {{ generated = \"noemb\" }}\n\n\
         [[stage]]\nid = \"noemb_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"noemb\", {objs} }}\n\
         outputs = {{ metrics = \"noemb_metrics\", grasp_contacts = \"noemb_contacts\" }}\n\n\
         [[stage]]\nid = \"generated_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"generated\", {objs} }}\n\
         outputs = {{ metrics = \"generated_metrics\", grasp_contacts = \"generated_contacts\" }}\n\n\
         [[stage]]\nid = \"unrefined_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"unrefined\", {objs} }}\n\
         outputs = {{ metrics = \"unrefined_metrics\", grasp_contacts = \"unrefined_contacts\" }}\n\n\
         [[stage]]\nid = \"bins\"\nkind = \"bins\"\ninputs = {{ grasps = \"filter\", placements = \"placements\" }}\n",
        header = header("paper", &ds, 2)
    );
    let file = write_pipeline(&s.path, "paper", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    // A specialist on the bin of the first training grasp (a bin that has grasps), and a
    // policy over all four pair bins, which is the generalist.
    let d = multigrasp::store::Dataset::open(&ds).unwrap();
    let bin = query_count(
        &d,
        "SELECT CAST(b.bin AS BIGINT) AS n FROM bins b JOIN filtered f ON b.grasp_id = f.grasp_id WHERE f.split = 'train' ORDER BY f.grasp_id LIMIT 1",
    );
    let text = format!(
        "{text}\n\
         [[stage]]\nid = \"specialist\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs}, bins = \"bins\" }}\n\
         params = {{ bins = [{bin}], max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"specialist\", policy_log = \"specialist_log\" }}\n\n\
         [[stage]]\nid = \"generalist\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs}, bins = \"bins\" }}\n\
         params = {{ bins = [0, 1, 2, 3], max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"generalist\", policy_log = \"generalist_log\" }}\n\n\
         [[stage]]\nid = \"by_combo\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs} }}\n\
         params = {{ combos = [\"cube+cylinder\"], max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"by_combo\", policy_log = \"by_combo_log\" }}\n\n\
         [[stage]]\nid = \"by_both\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs}, bins = \"bins\" }}\n\
         params = {{ bins = [{bin}], combos = [\"cube+cylinder\"], max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"by_both\", policy_log = \"by_both_log\" }}\n\n\
         [[stage]]\nid = \"gen_by_combo\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"by_combo\" }}\n\
         params = {{ attempts = 2, controller = \"policy\", seeds = \"scripted\", combos = [\"cube+cylinder\"] }}\n\
         outputs = {{ rollouts = \"gen_by_combo\", trajectories = \"gen_by_combo_trajectories\" }}\n\n\
         [[stage]]\nid = \"gen_by_both\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"by_both\" }}\n\
         params = {{ attempts = 2, controller = \"policy\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"gen_by_both\", trajectories = \"gen_by_both_trajectories\" }}\n\n\
         [[stage]]\nid = \"scripted\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs} }}\n\
         params = {{ attempts = 2 }}\noutputs = {{ rollouts = \"scripted\", trajectories = \"scripted_trajectories\" }}\n\n\
         [[stage]]\nid = \"no_squeeze\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs} }}\n\
         params = {{ attempts = 2, seeds = \"scripted\", plan = {{ squeeze_rad = 0.0 }} }}\n\
         outputs = {{ rollouts = \"no_squeeze\", trajectories = \"no_squeeze_trajectories\" }}\n\n\
         [[stage]]\nid = \"by_specialist\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"specialist\" }}\n\
         params = {{ attempts = 2, controller = \"policy\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"by_specialist\", trajectories = \"by_specialist_trajectories\" }}\n\n\
         [[stage]]\nid = \"by_generalist\"\nkind = \"rollout\"\ninputs = {{ grasps = \"filter\", {objs}, policy = \"generalist\" }}\n\
         params = {{ attempts = 2, controller = \"policy\", splits = [\"test_placement\"] }}\n\
         outputs = {{ rollouts = \"by_generalist\", trajectories = \"by_generalist_trajectories\" }}\n\n\
         [[stage]]\nid = \"gen_by_generalist\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"generalist\" }}\n\
         params = {{ attempts = 2, controller = \"policy\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"gen_by_generalist\", trajectories = \"gen_by_generalist_trajectories\" }}\n\n\
         [[stage]]\nid = \"raw_by_generalist\"\nkind = \"rollout\"\ninputs = {{ grasps = \"unrefined\", {objs}, policy = \"generalist\" }}\n\
         params = {{ attempts = 2, controller = \"policy\" }}\n\
         outputs = {{ rollouts = \"raw_by_generalist\", trajectories = \"raw_by_generalist_trajectories\" }}\n\n\
         [[stage]]\nid = \"student\"\nkind = \"distill_policy\"\ninputs = {{ grasps = \"filter\", {objs} }}\n\
         params = {{ max_grasps = 2, attempts = 1, dagger = {{ rounds = 1, epochs = 2 }} }}\n\
         outputs = {{ policy = \"student_policy\" }}\n\n\
         [[stage]]\nid = \"by_student\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"student.policy\" }}\n\
         params = {{ attempts = 2, controller = \"student\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"by_student\", trajectories = \"by_student_trajectories\" }}\n\n\
         [[stage]]\nid = \"rehearse\"\nkind = \"train_decision\"\ninputs = {{ grasps = \"generated\", {objs} }}\n\
         params = {{ splits = [\"test_placement\"], attempts = 1, fit = {{ per_grasp = true }} }}\n\
         outputs = {{ policy = \"rehearse_policy\", decision_data = \"rehearse_data\", decision_log = \"rehearse_log\" }}\n\n\
         [[stage]]\nid = \"by_rehearsal\"\nkind = \"rollout\"\ninputs = {{ grasps = \"generated\", {objs}, policy = \"rehearse.policy\" }}\n\
         params = {{ attempts = 2, controller = \"decision\", seeds = \"scripted\" }}\n\
         outputs = {{ rollouts = \"by_rehearsal\", trajectories = \"by_rehearsal_trajectories\" }}\n\n\
         [[stage]]\nid = \"gen_train\"\nkind = \"generate\"\n\
         inputs = {{ model = \"generator\", {objs}, object_points = \"objects\" }}\n\
         params = {{ splits = [\"train\"], per_placement = 2 }}\n\
         outputs = {{ generated = \"gen_train\" }}\n{curricula}",
        curricula = [
            ("cur", "", true),
            ("cur_no_goal", ", env = { goal = false }", true),
            ("cur_no_adapt", "", false),
            ("cur_mixed", ", curriculum = { exact = 1, imprecise = 1, mixed = true }", true),
        ]
        .iter()
        .map(|(id, extra, generated)| {
            let curriculum = if extra.contains("curriculum") {
                ""
            } else {
                ", curriculum = { exact = 1, imprecise = 1 }"
            };
            let gen_input = if *generated { ", generated = \"gen_train\"" } else { "" };
            format!(
                "\n[[stage]]\nid = \"{id}\"\nkind = \"train_policy\"\n\
                 inputs = {{ grasps = \"filter\", {objs}{gen_input} }}\n\
                 params = {{ max_grasps = 2, variants = 1, envs = 2, iterations = 3{curriculum}{extra} }}\n\
                 outputs = {{ policy = \"{id}\", policy_log = \"{id}_log\" }}\n\n\
                 [[stage]]\nid = \"gen_by_{id}\"\nkind = \"rollout\"\n\
                 inputs = {{ grasps = \"generated\", {objs}, policy = \"{id}\" }}\n\
                 params = {{ attempts = 2, controller = \"policy\", seeds = \"scripted\" }}\n\
                 outputs = {{ rollouts = \"gen_by_{id}\", trajectories = \"gen_by_{id}_trajectories\" }}\n"
            )
        })
        .collect::<String>()
    );
    let file = write_pipeline(&s.path, "paper", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    let html = s.join("html");
    let out = cli(
        &s.path,
        &[
            "report",
            ds.to_str().unwrap(),
            "--paper",
            "--html",
            html.to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let plain = stdout(&cli(&s.path, &["report", ds.to_str().unwrap()]));

    // Every row of the paper's tables, the paper's figure beside ours.
    for (label, paper) in [
        ("Syn-Pl", "(0.30)"),
        ("Gen-Pl", "(0.29)"),
        ("Gen-Com", "(8.45)"),
        ("Gen-Geo", "(1.54)"),
        ("Ours", "(0.29)"),
        ("Joint Pos.", "(0.18)"),
        ("w/o Obj Embd.", "(1.38)"),
        ("w/o Refinement", "(7.68)"),
        ("w/o Spe-Pl", "(29.09)"),
        ("w/o Spe-Com", "(26.23)"),
        ("w/o Spe", "(37.34)"),
        ("Ours*", "(45.25)"),
        ("w/o RL", "(1.37)"),
        ("w/o RL, no squeeze", ""),
        ("w/o Goal", "(16.79)"),
        ("w/o Adpt.", "(25.05)"),
        ("w/o Curr.", "(24.88)"),
    ] {
        assert!(
            row(&text, label).contains(paper),
            "{label}: {}",
            row(&text, label)
        );
    }

    // Syn-Pl, Gen-Pl and Table IIa: Table I's cells of the test placements' rows.
    let table_one = |source: &str| -> Vec<&str> {
        plain
            .lines()
            .find(|l| l.starts_with(&format!("{source} ")) && l.contains("test_placement"))
            .unwrap_or_else(|| panic!("no {source} test_placement row in\n{plain}"))
            .split_whitespace()
            .collect()
    };
    let syn = table_one("filtered");
    let syn_row = cells(row(&text, "Syn-Pl"));
    assert_eq!(
        syn_row[1..4],
        [
            format!("{} (0.30)", syn[4]),
            format!("{} (1.64)", syn[5]),
            format!("{} (8.54)", syn[6])
        ],
        "{syn_row:?}"
    );
    assert_eq!(syn_row[9], "metrics: filtered");
    let generated = table_one("generated*");
    let gen_row = cells(row(&text, "Gen-Pl"));
    assert_eq!(
        gen_row[1],
        format!("{} (0.29)", generated[4]),
        "{gen_row:?}"
    );
    assert_eq!(gen_row[9], "generated_metrics: generated");
    // Unrun settings: ours is "-".
    for label in ["Gen-Com", "Gen-Geo"] {
        let r = cells(row(&text, label));
        assert!(
            r[1].starts_with("- (") && r[8] == "-" && r[9] == "-",
            "{r:?}"
        );
    }
    for (label, source, paper) in [
        ("Joint Pos.", "joint_pos*", ["(0.18)", "(5.50)"]),
        ("w/o Obj Embd.", "noemb*", ["(?)", "(1.38)"]),
        ("w/o Refinement", "unrefined*", ["(0.29)", "(7.68)"]),
    ] {
        let t = table_one(source);
        let r = cells(row(&text, label));
        assert_eq!(
            r[1..3],
            [
                format!("{} {}", t[4], paper[0]),
                format!("{} {}", t[5], paper[1])
            ],
            "{label}: {r:?}"
        );
    }

    // Success: each cell from its rollouts table, counted here with SQL.
    let placement = "split = 'test_placement'";
    let spec = success(&ds, "by_specialist", placement);
    let syn_generalist = success(&ds, "by_generalist", placement);
    let generalist = success(&ds, "gen_by_generalist", placement);
    let raw_generalist = success(&ds, "raw_by_generalist", placement);
    let scripted = success(&ds, "scripted", placement);
    let no_squeeze = success(&ds, "no_squeeze", placement);
    let both = success(&ds, "gen_by_both", placement);
    let combo = success(&ds, "gen_by_combo", placement);
    let last = |label: &str| cells(row(&text, label)).last().unwrap().clone();
    assert_eq!(last("w/o Spe-Com"), format!("{spec} (26.23)"));
    assert_eq!(last("w/o Spe"), format!("{generalist} (37.34)"));
    assert_eq!(last("w/o RL"), format!("{scripted} (1.37)"));
    assert_eq!(last("w/o RL, no squeeze"), no_squeeze);
    // Table IIc: the curriculum's policy is Ours*, each ablation its own row.
    for (label, table, paper) in [
        ("Ours*", "gen_by_cur", "45.25"),
        ("w/o Goal", "gen_by_cur_no_goal", "16.79"),
        ("w/o Adpt.", "gen_by_cur_no_adapt", "25.05"),
        ("w/o Curr.", "gen_by_cur_mixed", "24.88"),
    ] {
        let ours = success(&ds, table, placement);
        assert_ne!(ours, "-", "{table} rolled out");
        assert_eq!(last(label), format!("{ours} ({paper})"), "{label}");
    }
    // Table IIb: specialists by bin and combination (Ours), by combination (w/o Spe-Pl).
    let iib = |label: &str| {
        let t = &text[text.find("Table II(b)").unwrap()..];
        cells(row(t, label)).last().unwrap().clone()
    };
    assert_eq!(iib("Ours"), format!("{both} (40.20)"));
    assert_eq!(iib("w/o Spe-Pl"), format!("{combo} (29.09)"));
    // Table IIa: the unrefined grasps had only the generalist, so every row is the
    // generalist's, and Joint Pos., never rolled out, is "-".
    assert!(text.contains("success % gen"), "{text}");
    let iia = |label: &str| {
        let t = &text[text.find("Table II(a)").unwrap()..];
        cells(row(t, label)).last().unwrap().clone()
    };
    assert_eq!(iia("Ours"), format!("{generalist} (40.20)"));
    assert_eq!(iia("w/o Refinement"), format!("{raw_generalist} (16.24)"));
    assert_eq!(iia("Joint Pos."), "- (19.31)");
    // Table I: specialist / generalist, and the scripted controller beside them.
    assert_eq!(
        syn_row[5],
        format!("- / {syn_generalist} (68.34 / 44.13)"),
        "a policy over all four bins is the generalist"
    );
    assert_eq!(gen_row[5], format!("{both} / {generalist} (40.20 / 30.24)"));
    assert_eq!(gen_row[7], scripted);
    // The student column: its rollouts' success beside the paper's student (its second
    // figure); "-" where no student drove a setting's grasps.
    let student = success(&ds, "by_student", placement);
    assert_eq!(gen_row[6], format!("{student} (30.24)"), "{gen_row:?}");
    assert_eq!(syn_row[6], "- (44.13)", "{syn_row:?}");
    assert_eq!(cells(row(&text, "Gen-Geo"))[6], "- (15.65)");
    // The rehearsed column: the decision that rehearsed each grasp drove Gen-Pl only.
    let rehearsed = success(&ds, "by_rehearsal", placement);
    assert_eq!(gen_row[8], rehearsed, "{gen_row:?}");
    assert_eq!(syn_row[8], "-", "{syn_row:?}");

    // The wall time of each part: every committed stage, by kind.
    let wall = &text[text.find("Wall time of each part").unwrap()..];
    let snap = multigrasp::store::Dataset::open(&ds)
        .unwrap()
        .latest()
        .unwrap();
    let of_kind = |kind: &str| snap.stages.values().filter(|r| r.kind == kind).count();
    for kind in [
        "synthesize",
        "generate",
        "train_policy",
        "train_decision",
        "rollout",
    ] {
        let r = cells(row(wall, kind));
        assert_eq!(r[1], of_kind(kind).to_string(), "{kind}: {r:?}");
        assert!(
            r[2].ends_with(" s") || r[2].ends_with(" min"),
            "{kind}: {r:?}"
        );
    }
    assert_eq!(of_kind("rollout"), 14);
    assert_eq!(cells(row(wall, "all"))[1], snap.stages.len().to_string());

    // The HTML report holds the same tables.
    let page = std::fs::read_to_string(html.join("index.html")).unwrap();
    for title in [
        "Table I(a): our method",
        "Table II(a): the generative model (Gen-Pl)",
        "Table II(b): specialist settings (Gen-Pl)",
        "Table II(c): other RL designs (Gen-Pl)",
    ] {
        assert!(page.contains(title), "{title}");
    }
    assert!(page.contains(&format!("{spec} (26.23)")));
}

/// Two Syn-Pl rows of one dataset (two synthesis stages, as generator.toml has a Gen-Pl row per
/// trainset size), on placements of single objects and pairs: each row's scripted success is
/// its own rollouts' over dual-object attempts, never the setting's pooled figure, and never
/// counts the singles.
#[test]
fn report_paper_gives_each_row_its_own_pairs_success() {
    let s = Scratch::new("paper_rows");
    let ds = s.join("ds");
    let objs = "placements = \"placements\", objects = \"objects\"";
    let mut text = format!(
        "{header}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ sizes = [1, 2], per_combo = 2, test_fraction = 0.5, held_out_pairs = [] }}\n",
        header = header("paper_rows", &ds, 3)
    );
    for (row, proposals, steps) in [("syn_a", 4, 400), ("syn_b", 3, 250)] {
        text.push_str(&format!(
            "\n[[stage]]\nid = \"{row}\"\nkind = \"synthesize\"\ninputs = {{ {objs} }}\n\
             params = {{ proposals = {proposals}, steps = {steps}, mala_steps = {steps} }}\n\
             outputs = {{ grasps = \"{row}\" }}\n\n\
             [[stage]]\nid = \"{row}_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"{row}\", {objs} }}\n\
             outputs = {{ metrics = \"{row}_metrics\", grasp_contacts = \"{row}_contacts\" }}\n\n\
             [[stage]]\nid = \"{row}_rollouts\"\nkind = \"rollout\"\ninputs = {{ grasps = \"{row}\", {objs} }}\n\
             params = {{ attempts = 3 }}\n\
             outputs = {{ rollouts = \"{row}_rollouts\", trajectories = \"{row}_trajectories\" }}\n"
        ));
    }
    let file = write_pipeline(&s.path, "paper_rows", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--paper"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = stdout(&out);
    let syn_rows: Vec<Vec<String>> = text
        .lines()
        .filter(|l| l.starts_with("Syn-Pl  "))
        .map(cells)
        .collect();
    assert_eq!(syn_rows.len(), 2, "one Syn-Pl row per synthesis:\n{text}");

    let pairs = "split = 'test_placement' AND n_objects = 2";
    let every = "split = 'test_placement'";
    let mut figures = Vec::new();
    for row in ["syn_a", "syn_b"] {
        let r = syn_rows
            .iter()
            .find(|r| r.last().unwrap() == &format!("{row}_metrics: {row}"))
            .unwrap_or_else(|| panic!("no Syn-Pl row of {row}:\n{text}"));
        let own = success(&ds, &format!("{row}_rollouts"), pairs);
        assert_eq!(r[7], own, "{row}: its own pairs' scripted success");
        figures.push((own, success(&ds, &format!("{row}_rollouts"), every)));
    }
    // The checks above could not tell the right count from a wrong one if the figures
    // coincided: the two rows differ, and each row's singles move its figure.
    assert_ne!(figures[0].0, figures[1].0, "{figures:?}");
    assert!(
        figures.iter().all(|(pairs, all)| pairs != all),
        "{figures:?}"
    );
}

/// A second filter with a Q1 floor (`min_q1`, input `metrics`): it accepts exactly the grasps
/// whose Q1 is above the floor, says "q1" for the others, and Table I's Syn-Pl row is then
/// the metrics of its output, not those of the grasps before it. `min_q1` without a metrics
/// input, or in synthesis, is refused with exit status 2, naming the field, the dataset
/// unchanged.
#[test]
fn a_q1_floor_accepts_exactly_the_grasps_above_it_and_table_one_reads_its_metrics() {
    let s = Scratch::new("paper_fc");
    let ds = s.join("ds");
    let loose =
        "fc_max = 1e6, contact_mm = 1e6, pen_mm = 1e6, table_mm = 1e6, spen_mm = 1e6, joints = 1e6";
    let objs = "placements = \"placements\", objects = \"objects\"";
    let base = format!(
        "{header}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 2, test_fraction = 0.5, held_out_pairs = [] }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ {objs} }}\n\
         params = {{ proposals = 6, steps = 600, mala_steps = 500 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\nparams = {{ {loose} }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", {objs} }}\n",
        header = header("paper_fc", &ds, 4)
    );
    let file = write_pipeline(&s.path, "paper_fc", &base);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let q1s: Vec<(u64, f32)> = {
        let mut v = Vec::new();
        for b in read_table(&ds, "metrics") {
            let ids = column::<arrow_array::UInt64Array>(&b, "grasp_id").unwrap();
            let q = column::<arrow_array::Float32Array>(&b, "q1").unwrap();
            for i in 0..b.num_rows() {
                let null = arrow_array::Array::is_null(q, i);
                v.push((ids.value(i), if null { f32::NAN } else { q.value(i) }));
            }
        }
        v
    };
    // A floor between the measured values, so that grasps fall on both sides of it.
    let mut values: Vec<f32> = q1s.iter().map(|r| r.1).filter(|v| v.is_finite()).collect();
    values.sort_by(f32::total_cmp);
    values.dedup();
    assert!(values.len() >= 2, "too few distinct Q1 values: {q1s:?}");
    let floor = f64::from(values[values.len() / 2 - 1]);

    // Bad settings first: each refused, exit 2, nothing committed (a stage that fails as it
    // runs leaves its event log).
    let committed = |ds: &std::path::Path| {
        let mut t = tree_digest(ds);
        t.retain(|k, _| !k.starts_with("_meta/runs/"));
        t
    };
    let before = committed(&ds);
    let no_metrics = format!(
        "{base}\n[[stage]]\nid = \"filter_fc\"\nkind = \"filter\"\ninputs = {{ grasps = \"filter\" }}\n\
         params = {{ min_q1 = {floor} }}\noutputs = {{ filtered = \"filtered_fc\" }}\n"
    );
    let bad = write_pipeline(&s.path, "paper_fc_bad", &no_metrics);
    let out = cli(&s.path, &["run", bad.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("min_q1"), "{}", stderr(&out));
    let in_synth = base.replace(
        "mala_steps = 500 }",
        "mala_steps = 500, accepted_per_combo = 2, accept = { min_q1 = 0.0 } }",
    );
    let bad = write_pipeline(&s.path, "paper_fc_bad2", &in_synth);
    let out = cli(&s.path, &["run", bad.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("accept.min_q1"), "{}", stderr(&out));
    assert_eq!(committed(&ds), before, "a refused run changed the dataset");

    let text = format!(
        "{base}\n[[stage]]\nid = \"filter_fc\"\nkind = \"filter\"\ninputs = {{ grasps = \"filter\", metrics = \"metrics\" }}\n\
         params = {{ {loose}, min_q1 = {floor} }}\noutputs = {{ filtered = \"filtered_fc\" }}\n\n\
         [[stage]]\nid = \"metrics_fc\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter_fc\", {objs} }}\n\
         outputs = {{ metrics = \"metrics_fc\", grasp_contacts = \"contacts_fc\" }}\n"
    );
    let file = write_pipeline(&s.path, "paper_fc", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let mut verdicts = std::collections::BTreeMap::new();
    for b in read_table(&ds, "filtered_fc") {
        let ids = column::<arrow_array::UInt64Array>(&b, "grasp_id").unwrap();
        let acc = column::<arrow_array::BooleanArray>(&b, "accepted").unwrap();
        let why = column::<arrow_array::StringArray>(&b, "reject_reason").unwrap();
        for i in 0..b.num_rows() {
            verdicts.insert(ids.value(i), (acc.value(i), why.value(i).to_string()));
        }
    }
    assert_eq!(verdicts.len(), q1s.len());
    let (mut kept, mut dropped) = (0, 0);
    for (id, q1) in &q1s {
        let (accepted, why) = &verdicts[id];
        let above = f64::from(*q1) > floor;
        assert_eq!(*accepted, above, "grasp {id}: Q1 {q1}, floor {floor}");
        if above {
            kept += 1;
            assert_eq!(why, "");
        } else {
            dropped += 1;
            assert_eq!(why, "q1", "grasp {id}");
        }
    }
    assert!(kept > 0 && dropped > 0, "kept {kept}, dropped {dropped}");

    // Table I's Syn-Pl row is the Q1-filtered grasps' metrics alone, and its Q1 is theirs.
    let out = cli(&s.path, &["report", ds.to_str().unwrap(), "--paper"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let report = stdout(&out);
    let syn: Vec<Vec<String>> = report
        .lines()
        .filter(|l| l.starts_with("Syn-Pl  "))
        .map(cells)
        .collect();
    assert_eq!(syn.len(), 1, "{report}");
    assert_eq!(
        syn[0].last().unwrap(),
        "metrics_fc: filtered_fc",
        "{report}"
    );
    let d = multigrasp::store::Dataset::open(&ds).unwrap();
    let below = query_count(
        &d,
        &format!(
            "SELECT count(*) AS n FROM metrics_fc WHERE accepted AND split = 'test_placement' AND n_objects = 2 AND NOT (q1 > {floor})"
        ),
    );
    assert_eq!(below, 0, "an accepted grasp at or below the floor");
}
