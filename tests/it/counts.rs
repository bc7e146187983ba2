//! More objects (the paper's Fig. 4): one, three and five rods through placements,
//! synthesis, metrics, rollouts and the HTML report's sheet of the best grasp per count.

use arrow_array::{Array, FixedSizeListArray, Float32Array, Int32Array, StringArray};

use crate::common::*;

#[test]
fn one_three_and_five_rods_are_placed_synthesized_rolled_out_and_drawn_per_count() {
    let s = Scratch::new("counts");
    let ds = s.join("ds");
    // A filter that accepts everything, so that a short synthesis still gives every count
    // accepted grasps to measure, roll out and draw.
    let text = format!(
        "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\n\
         [stage.params]\ncatalog = \"none\"\npoints = 256\n\
         [[stage.params.objects]]\nname = \"rod\"\nshape = {{ type = \"cylinder\", radius = 0.015, height = 0.10 }}\n\n\
         [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
         params = {{ sizes = [1, 3, 5], per_combo = 1, test_fraction = 0.0, max_attempts = 100000 }}\n\n\
         [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ proposals = 2, steps = 40, mala_steps = 30 }}\nshards = {{ over = \"placements\", size = 1 }}\n\n\
         [[stage]]\nid = \"filter\"\nkind = \"filter\"\ninputs = {{ grasps = \"synth\" }}\n\
         params = {{ fc_max = 1e6, contact_mm = 1e6, pen_mm = 1e6, table_mm = 1e6, spen_mm = 1e6, joints = 1e6 }}\n\n\
         [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\n\
         [[stage]]\nid = \"rollouts\"\nkind = \"rollout\"\ninputs = {{ grasps = \"filter\", placements = \"placements\", objects = \"objects\" }}\n\
         params = {{ attempts = 1, max_grasps = 1 }}\nshards = {{ over = \"grasps\", size = 2 }}\n",
        header("counts", &ds, 5)
    );
    let file = write_pipeline(&s.path, "counts", &text);
    let out = cli(&s.path, &["run", file.to_str().unwrap(), "--quiet"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));

    // One placement per count, each with that many rods standing apart.
    let placements: Vec<_> = read_table(&ds, "placements")
        .iter()
        .flat_map(|b| multigrasp::object::decode_placements(b).unwrap())
        .collect();
    let mut counts: Vec<usize> = placements.iter().map(|p| p.bodies.len()).collect();
    counts.sort_unstable();
    assert_eq!(counts, [1, 3, 5]);

    // Two proposals per placement; contact slots filled for the placement's objects only.
    let mut per_count = std::collections::BTreeMap::new();
    for b in read_table(&ds, "filtered") {
        let n = b.column_by_name("n_objects").unwrap();
        let n = n.as_any().downcast_ref::<Int32Array>().unwrap();
        let combo = b.column_by_name("combo_id").unwrap();
        let combo = combo.as_any().downcast_ref::<StringArray>().unwrap();
        let contacts = b.column_by_name("contacts").unwrap();
        let contacts = contacts
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .unwrap();
        for i in 0..b.num_rows() {
            let k = n.value(i) as usize;
            *per_count.entry(k).or_insert(0) += 1;
            assert_eq!(combo.value(i), vec!["rod"; k].join("+"));
            let c = contacts.value(i);
            let c = c.as_any().downcast_ref::<Int32Array>().unwrap();
            let per = c.len() / 5;
            for slot in 0..5 {
                let used = (0..per).filter(|&j| c.value(slot * per + j) >= 0).count();
                assert_eq!(used, if slot < k { per } else { 0 }, "{k} objects: {c:?}");
            }
        }
    }
    assert_eq!(
        per_count.into_iter().collect::<Vec<_>>(),
        [(1, 2), (3, 2), (5, 2)]
    );

    // A rollout of a five-rod grasp follows all five rods.
    let mut five = 0;
    for b in read_table(&ds, "rollouts") {
        let n = b.column_by_name("n_objects").unwrap();
        let n = n.as_any().downcast_ref::<Int32Array>().unwrap();
        let lift = b.column_by_name("max_lift").unwrap();
        let lift = lift.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
        for i in 0..b.num_rows() {
            let l = lift.value(i);
            let l = l.as_any().downcast_ref::<Float32Array>().unwrap();
            let k = n.value(i) as usize;
            for j in 0..l.len() {
                if j < k {
                    assert!(l.value(j).is_finite(), "{k} objects: {l:?}");
                } else {
                    assert_eq!(l.value(j), 0.0, "{k} objects: {l:?}");
                }
            }
            five += usize::from(k == 5);
        }
    }
    assert_eq!(five, 1, "one attempt of the first five-rod grasp");

    // The report's sheet: the best grasp of each of the three counts.
    let out = cli(
        &s.path,
        &[
            "report",
            ds.to_str().unwrap(),
            "--html",
            s.join("report").to_str().unwrap(),
        ],
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let sheet = s.join("report/figures/objects-per-count.png");
    let (w, h) = image_size(&sheet);
    assert_eq!(
        w,
        3 * 240 + 4 * 4,
        "three tiles of 240 px in a row, 4 px apart"
    );
    assert!(
        (180..2 * 180).contains(&h),
        "one row of 180 px tiles and labels: {h}"
    );
    let html = std::fs::read_to_string(s.join("report/index.html")).unwrap();
    assert!(
        html.contains("for each number of objects that has one (1, 3, 5)"),
        "{html}"
    );
}

/// Width and height of a PNG, from its header.
fn image_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[1..4], b"PNG", "{}", path.display());
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    (be(16), be(20))
}
