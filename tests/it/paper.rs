//! `multigrasp report --paper`: the paper's Tables I and II from a tiny dataset that runs
//! some settings (Syn-Pl, Gen-Pl, Gen-Pl without refinement, a specialist, the generalist,
//! the scripted controller with and without its squeeze) and not others.

use crate::common::*;

/// A line of `text` that starts with `label` followed by two spaces (a table row).
fn row<'a>(text: &'a str, label: &str) -> &'a str {
    text.lines()
        .find(|l| l.strip_prefix(label).is_some_and(|r| r.starts_with("  ")))
        .unwrap_or_else(|| panic!("no row {label:?} in\n{text}"))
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
         [[stage]]\nid = \"generated_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"generated\", {objs} }}\n\
         outputs = {{ metrics = \"generated_metrics\", grasp_contacts = \"generated_contacts\" }}\n\n\
         [[stage]]\nid = \"unrefined_metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"unrefined\", {objs} }}\n\
         outputs = {{ metrics = \"unrefined_metrics\", grasp_contacts = \"unrefined_contacts\" }}\n\n\
         [[stage]]\nid = \"bins\"\nkind = \"bins\"\ninputs = {{ grasps = \"filter\", placements = \"placements\" }}\n\n\
         [[stage]]\nid = \"specialist\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs}, bins = \"bins\" }}\n\
         params = {{ bins = [0, 1, 2, 3], max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"specialist\", policy_log = \"specialist_log\" }}\n\n\
         [[stage]]\nid = \"generalist\"\nkind = \"train_policy\"\ninputs = {{ grasps = \"filter\", {objs} }}\n\
         params = {{ max_grasps = 2, variants = 1, envs = 2, iterations = 1 }}\n\
         outputs = {{ policy = \"generalist\", policy_log = \"generalist_log\" }}\n\n\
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
         outputs = {{ rollouts = \"by_generalist\", trajectories = \"by_generalist_trajectories\" }}\n",
        header = header("paper", &ds, 2)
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
        ("w/o Obj Embd.", "- (1.38)"),
        ("w/o Refinement", "(7.68)"),
        ("w/o Spe-Pl", "- (29.09)"),
        ("w/o Spe-Com", "(26.23)"),
        ("w/o Spe", "(37.34)"),
        ("Ours*", "(45.25)"),
        ("w/o RL", "(1.37)"),
        ("w/o RL, no squeeze", ""),
        ("w/o Goal", "- (16.79)"),
        ("w/o Adpt.", "- (25.05)"),
        ("w/o Curr.", "- (24.88)"),
    ] {
        assert!(
            row(&text, label).contains(paper),
            "{label}: {}",
            row(&text, label)
        );
    }

    // Syn-Pl and Gen-Pl: Table I's cells of the test placements' rows.
    let table_one = |source: &str| -> Vec<&str> {
        plain
            .lines()
            .find(|l| l.starts_with(&format!("{source} ")) && l.contains("test_placement"))
            .unwrap_or_else(|| panic!("no {source} test_placement row in\n{plain}"))
            .split_whitespace()
            .collect()
    };
    let syn = table_one("filtered");
    let syn_row = row(&text, "Syn-Pl");
    assert!(
        syn_row.starts_with(&format!(
            "Syn-Pl   {} (0.30)  {} (1.64)  {} (8.54)",
            syn[4], syn[5], syn[6]
        )),
        "{syn_row}\n{syn:?}"
    );
    assert!(syn_row.ends_with("metrics: filtered"), "{syn_row}");
    let gen_row = row(&text, "Gen-Pl");
    let generated = table_one("generated*");
    assert!(
        gen_row.contains(&format!("{} (0.29)", generated[4])),
        "{gen_row}\n{generated:?}"
    );
    assert!(
        gen_row.ends_with("generated_metrics: generated"),
        "{gen_row}"
    );
    // Unrun settings: ours is "-".
    for label in ["Gen-Com", "Gen-Geo"] {
        let r = row(&text, label);
        assert!(r.contains("- (") && r.ends_with("  -"), "{r}");
    }
    let joints = table_one("joint_pos*");
    assert!(
        row(&text, "Joint Pos.").contains(&format!("{} (0.18)  {} (5.50)", joints[4], joints[5])),
        "{}",
        row(&text, "Joint Pos.")
    );
    let unrefined = table_one("unrefined*");
    assert!(
        row(&text, "w/o Refinement")
            .contains(&format!("{} (0.29)  {} (7.68)", unrefined[4], unrefined[5])),
        "{}",
        row(&text, "w/o Refinement")
    );

    // Success: each cell from its rollouts table, counted here with SQL.
    let spec = success(&ds, "by_specialist", "split = 'test_placement'");
    let generalist = success(&ds, "by_generalist", "split = 'test_placement'");
    let scripted = success(&ds, "scripted", "split = 'test_placement'");
    let no_squeeze = success(&ds, "no_squeeze", "split = 'test_placement'");
    assert!(
        row(&text, "w/o Spe-Com").contains(&format!("{spec} (26.23)")),
        "{text}"
    );
    assert!(
        row(&text, "w/o RL").contains(&format!("{scripted} (1.37)")),
        "{text}"
    );
    assert!(
        row(&text, "w/o RL, no squeeze").ends_with(&no_squeeze),
        "{text}"
    );
    // No generalist rolled out generated grasps: w/o Spe is "-", Ours* the specialist's.
    assert!(row(&text, "w/o Spe").contains("- (37.34)"), "{text}");
    assert!(
        row(&text, "Ours*").contains(&format!("{spec} (45.25)")),
        "{text}"
    );
    // Syn-Pl: the generalist drove the synthesized grasps of the test placement.
    assert!(
        syn_row.contains(&format!("- / {generalist} (68.34 / 44.13)")),
        "{syn_row}"
    );
    assert!(
        gen_row.contains(&format!("{spec} / - (40.20 / 30.24)")),
        "{gen_row}"
    );
    assert!(gen_row.contains(&format!("  {scripted}  ")), "{gen_row}");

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
