//! Pictures: renders land where the geometry projects, removing the hand changes exactly
//! its pixels, the bytes are reproducible; the CLI's PNG, contact sheet, strip, GIF and glTF
//! files read back; the HTML report opens in headless Chromium with every image loaded and
//! the Table I numbers of `multigrasp report`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use multigrasp::pipeline::RunOptions;
use multigrasp::store::Dataset;
use multigrasp::viz::{
    Grasps, NOTHING, PartKind, Picture, RenderOptions, View, approach_of, camera_for, gltf, render,
};

use crate::common::*;

/// A small dataset with grasps, metrics, a synthesis log, rollouts and trajectories, made
/// once for every test here.
fn dataset() -> &'static Path {
    static DS: OnceLock<(Scratch, PathBuf)> = OnceLock::new();
    &DS.get_or_init(|| {
        let s = Scratch::new("viz");
        let ds = s.join("ds");
        let text = format!(
            "{}[[stage]]\nid = \"objects\"\nkind = \"objects\"\nparams = {{ names = [\"cube\", \"cylinder\"] }}\n\n\
             [[stage]]\nid = \"placements\"\nkind = \"placements\"\ninputs = {{ objects = \"objects\" }}\n\
             params = {{ combos = [[\"cube\", \"cylinder\"]], per_combo = 1 }}\n\n\
             [[stage]]\nid = \"synth\"\nkind = \"synthesize\"\ninputs = {{ placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ proposals = 4, steps = 400, mala_steps = 300, log = true }}\n\n\
             [[stage]]\nid = \"metrics\"\nkind = \"metrics\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\n\
             [[stage]]\nid = \"rollout\"\nkind = \"rollout\"\ninputs = {{ grasps = \"synth\", placements = \"placements\", objects = \"objects\" }}\n\
             params = {{ attempts = 1 }}\n",
            header("viz", &ds, 4)
        );
        let file = write_pipeline(&s.path, "viz", &text);
        run_in_process(
            &load(&file, &multigrasp::stages::builtin()),
            &RunOptions::default(),
        );
        (s, ds)
    })
    .1
}

fn first_grasp(ds: &Dataset) -> u64 {
    let q = multigrasp::store::query_dataset(
        ds,
        "SELECT grasp_id FROM grasps ORDER BY grasp_id LIMIT 1",
    )
    .unwrap();
    cell_u64(&q.frame, "grasp_id")
}

/// The pixel box (x0, y0, x1, y1) the corners of a world box project to.
fn projected_box(
    cam: &multigrasp::viz::Camera,
    (lo, hi): (nalgebra::Vector3<f64>, nalgebra::Vector3<f64>),
    w: usize,
    h: usize,
) -> [f64; 4] {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for k in 0..8 {
        let c = nalgebra::Vector3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        );
        let p = cam.project(&c, w, h).expect("in front of the camera");
        b = [
            b[0].min(p[0]),
            b[1].min(p[1]),
            b[2].max(p[0]),
            b[3].max(p[1]),
        ];
    }
    b
}

#[test]
fn a_render_shows_each_part_inside_its_projected_box_and_the_hand_exactly_where_it_was() {
    let ds = Dataset::open(dataset()).unwrap();
    let snap = ds.latest().unwrap();
    let grasps = Grasps::load(&ds, &snap, "grasps").unwrap();
    let id = first_grasp(&ds);
    let picture = grasps.picture(id).unwrap();
    let opts = RenderOptions {
        width: 200,
        height: 150,
        shadows: false,
        supersample: 1,
    };
    let state = &grasps.row(id).unwrap().state;
    let cam = camera_for(
        &picture,
        View::Front,
        approach_of(&grasps.hand, state),
        &opts,
    );
    let img = render(&picture, &cam, &opts);
    let kind = |p: u32| (p != NOTHING).then(|| picture.parts[p as usize].kind);
    let count =
        |f: &dyn Fn(Option<PartKind>) -> bool| img.parts.iter().filter(|p| f(kind(**p))).count();
    let hand_px = count(&|k| matches!(k, Some(PartKind::Hand(_))));
    let obj_px = [0, 1].map(|j| count(&|k| k == Some(PartKind::Object(j))));
    assert!(hand_px > 200, "hand pixels {hand_px}");
    assert!(obj_px.iter().all(|n| *n > 30), "object pixels {obj_px:?}");
    assert!(
        count(&|k| k == Some(PartKind::Table)) > 1000,
        "the table shows"
    );
    // Every pixel of a part lies in the projection of that part's bounding box.
    type Keep = Box<dyn Fn(PartKind) -> bool>;
    let groups: Vec<(&str, Keep)> = vec![
        ("hand", Box::new(|k| matches!(k, PartKind::Hand(_)))),
        ("object 0", Box::new(|k| k == PartKind::Object(0))),
        ("object 1", Box::new(|k| k == PartKind::Object(1))),
    ];
    for (name, keep) in &groups {
        let b = projected_box(&cam, picture.bounds_of(keep), opts.width, opts.height);
        for y in 0..opts.height {
            for x in 0..opts.width {
                if kind(img.parts[y * opts.width + x]).is_some_and(keep) {
                    let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                    assert!(
                        px >= b[0] - 1.0
                            && px <= b[2] + 1.0
                            && py >= b[1] - 1.0
                            && py <= b[3] + 1.0,
                        "{name} pixel ({x}, {y}) outside its box {b:?}"
                    );
                }
            }
        }
    }
    // Without the hand (same camera, no shadows): exactly the hand's pixels change.
    let bare = render(&picture.without_hand(), &cam, &opts);
    let mut changed = 0;
    for i in 0..img.parts.len() {
        let was_hand = matches!(kind(img.parts[i]), Some(PartKind::Hand(_)));
        let differs = img.rgb[3 * i..3 * i + 3] != bare.rgb[3 * i..3 * i + 3];
        assert_eq!(
            differs, was_hand,
            "pixel {i}: hand {was_hand}, changed {differs}"
        );
        changed += usize::from(differs);
    }
    assert_eq!(changed, hand_px);
    // With shadows the hand's shadow darkens what it falls on, and nothing else moves.
    let lit = RenderOptions {
        shadows: true,
        ..opts
    };
    let shadowed = render(&picture, &cam, &lit);
    assert_eq!(
        shadowed.parts, img.parts,
        "shadows change colours, not parts"
    );
    let darker = (0..img.parts.len())
        .filter(|&i| img.parts[i] != NOTHING && shadowed.rgb[3 * i] < img.rgb[3 * i])
        .count();
    assert!(darker > 100, "{darker} pixels in shadow");
}

#[test]
fn the_same_grasp_renders_to_the_same_bytes_with_one_or_two_threads() {
    let ds = Dataset::open(dataset()).unwrap();
    let snap = ds.latest().unwrap();
    let grasps = Grasps::load(&ds, &snap, "grasps").unwrap();
    let id = first_grasp(&ds);
    let picture = grasps.picture(id).unwrap();
    let opts = RenderOptions {
        width: 160,
        height: 120,
        ..RenderOptions::default()
    };
    let cam = camera_for(&picture, View::Side, nalgebra::Vector3::z(), &opts);
    let bytes: Vec<Vec<u8>> = [1, 2, 2]
        .iter()
        .map(|&n| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap();
            pool.install(|| {
                multigrasp::viz::encode::png_bytes(&render(&picture, &cam, &opts)).unwrap()
            })
        })
        .collect();
    assert_eq!(bytes[0], bytes[1]);
    assert_eq!(bytes[1], bytes[2]);
}

fn png_size(path: &Path) -> (u32, u32, Vec<u8>) {
    let file = std::io::BufReader::new(std::fs::File::open(path).unwrap());
    let mut reader = png::Decoder::new(file).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Distinct colours of an 8-bit RGB or RGBA buffer.
fn colours(buf: &[u8], channels: usize) -> usize {
    let mut set = std::collections::BTreeSet::new();
    for px in buf.chunks(channels) {
        set.insert([px[0], px[1], px[2]]);
    }
    set.len()
}

#[test]
fn the_render_command_writes_pngs_sheets_strips_gifs_and_gltf_that_read_back() {
    let ds_path = dataset();
    let ds = Dataset::open(ds_path).unwrap();
    let id = first_grasp(&ds).to_string();
    let s = Scratch::new("render-cli");
    let d = ds_path.to_str().unwrap();
    let before = tree_digest(ds_path);

    let one = s.join("one.png");
    let o = cli(
        &s.path,
        &[
            "render",
            d,
            "--table",
            "grasps",
            "--id",
            &id,
            "-o",
            one.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (w, h, buf) = png_size(&one);
    assert_eq!((w, h), (640, 480));
    assert!(colours(&buf, 3) > 200, "a shaded picture, not a flat one");
    for view in ["side", "top", "approach"] {
        let f = s.join(&format!("{view}.png"));
        let o = cli(
            &s.path,
            &[
                "render",
                d,
                "--table",
                "grasps",
                "--id",
                &id,
                "--view",
                view,
                "--size",
                "320x200",
                "-o",
                f.to_str().unwrap(),
            ],
        );
        assert!(o.status.success(), "{view}: {}", stderr(&o));
        assert_eq!(png_size(&f).0, 320);
    }

    // A contact sheet of the metrics rows a predicate picks, tiles labelled with Q1.
    let sheet = s.join("sheet.png");
    let o = cli(
        &s.path,
        &[
            "render",
            d,
            "--table",
            "metrics",
            "--where",
            "q1 IS NOT NULL OR q1 IS NULL",
            "--grid",
            "2x2",
            "--size",
            "120x90",
            "-o",
            sheet.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (w, h, _) = png_size(&sheet);
    let label = 2 * (7 + 3) + 3; // two lines (id, then q1) of 7 font pixels, padded
    assert_eq!(
        (w, h),
        (2 * 120 + 3 * 4, 2 * (90 + label) + 3 * 4),
        "2x2 tiles of 4 grasps"
    );

    // A rollout strip and its GIF, one frame per recorded sample.
    let samples = query_count(
        &ds,
        &format!("SELECT count(*) AS n FROM trajectories WHERE grasp_id = {id} AND attempt = 0"),
    ) as usize;
    assert!(samples > 3);
    let strip = s.join("strip.png");
    let o = cli(
        &s.path,
        &[
            "render",
            d,
            "--table",
            "trajectories",
            "--id",
            &id,
            "--frames",
            "3",
            "--size",
            "100x80",
            "-o",
            strip.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&strip).0, 3 * 100 + 4 * 4);
    let anim = s.join("roll.gif");
    let o = cli(
        &s.path,
        &[
            "render",
            d,
            "--table",
            "trajectories",
            "--id",
            &id,
            "--size",
            "80x60",
            "-o",
            anim.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let mut dec = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&anim).unwrap())
        .unwrap();
    let mut frames = 0;
    while dec.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, samples);

    // glTF: valid, one node per part under a root, bounds equal to the picture's.
    let glb = s.join("grasp.glb");
    let o = cli(
        &s.path,
        &[
            "render",
            d,
            "--table",
            "grasps",
            "--id",
            &id,
            "-o",
            glb.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = ::gltf::Gltf::from_slice(&std::fs::read(&glb).unwrap()).expect("a valid glTF");
    let snap = ds.latest().unwrap();
    let picture = Grasps::load(&ds, &snap, "grasps")
        .unwrap()
        .picture(id.parse().unwrap())
        .unwrap();
    assert_eq!(doc.nodes().count(), picture.parts.len() + 1);
    let root = doc.nodes().next().unwrap();
    assert_eq!(root.children().count(), picture.parts.len());
    let (lo, hi) = picture.bounds(true);
    let mut glo = [f64::INFINITY; 3];
    let mut ghi = [f64::NEG_INFINITY; 3];
    for mesh in doc.meshes() {
        for prim in mesh.primitives() {
            let b = prim.bounding_box();
            for a in 0..3 {
                glo[a] = glo[a].min(f64::from(b.min[a]));
                ghi[a] = ghi[a].max(f64::from(b.max[a]));
            }
        }
    }
    for a in 0..3 {
        assert!(
            (glo[a] - lo[a]).abs() < 1e-6 && (ghi[a] - hi[a]).abs() < 1e-6,
            "axis {a}"
        );
    }
    assert_eq!(
        root.transform().decomposed().1,
        gltf::Z_UP_TO_Y_UP.map(|v| v as f32)
    );

    // Bad requests: exit 2, named, nothing written, the dataset untouched.
    for (args, needle) in [
        (vec!["--table", "nope", "--id", "1"], "nope"),
        (vec!["--table", "grasps", "--id", "12345"], "no grasp 12345"),
        (
            vec!["--table", "grasps", "--id", &id, "--size", "0x10"],
            "--size",
        ),
        (
            vec!["--table", "grasps", "--id", &id, "-o", "x.bmp"],
            "x.bmp",
        ),
        (
            vec!["--table", "metrics", "--where", "no_such_column > 1"],
            "no_such_column",
        ),
    ] {
        let mut full = vec!["render", d];
        full.extend(args.iter().copied());
        let o = cli(&s.path, &full);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
    }
    assert!(!s.join("x.bmp").exists());
    assert_eq!(
        tree_digest(ds_path),
        before,
        "rendering never writes to the dataset"
    );
}

fn browser(chromium: &Path, args: &[&str]) -> std::process::Output {
    let home = Scratch::new("chromium-home");
    Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--virtual-time-budget=8000",
        ])
        .args(args)
        .env("HOME", &home.path)
        .output()
        .expect("chromium runs")
}

#[test]
fn the_html_report_opens_in_chromium_with_every_image_and_the_table_i_numbers() {
    let chromium = require!(
        "viz::the_html_report_opens_in_chromium_with_every_image_and_the_table_i_numbers",
        crate::provision::chromium()
    );
    let ds_path = dataset();
    let s = Scratch::new("report-html");
    let out = s.join("report");
    let o = cli(
        &s.path,
        &[
            "report",
            ds_path.to_str().unwrap(),
            "--html",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let index = out.join("index.html");
    assert!(index.is_file());
    let html = std::fs::read_to_string(&index).unwrap();
    // Q1 of this tiny set may be one value: a sentence stands in for that histogram.
    assert!(
        html.contains("-q1.svg") || html.contains("is Q1 = "),
        "the report has Q1's histogram or its sentence"
    );
    for needle in [
        "-pn.svg",
        "-success.svg",
        "synthesis_log-energy.svg",
        "-best-q1.png",
        "-worst-lift.png",
        "trajectories-strip.png",
        "figures/lead.png",
    ] {
        assert!(html.contains(needle), "the report has {needle}");
    }
    // The first screen: the best synthesized grasp, then Table I.
    let lead = html.find("id=\"lead\"").expect("a lead picture");
    assert!(lead < html.find("id=\"table-i\"").unwrap());
    assert!(out.join("figures/lead.png").is_file());
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "no network"
    );
    let url = format!("file://{}", index.display());
    let dom = browser(&chromium, &["--dump-dom", &url]);
    let dom = String::from_utf8_lossy(&dom.stdout).into_owned();
    let attr = |name: &str| -> usize {
        let at = dom
            .find(&format!("{name}=\""))
            .unwrap_or_else(|| panic!("{name} in {dom}"));
        let rest = &dom[at + name.len() + 2..];
        rest[..rest.find('"').unwrap()].parse().unwrap()
    };
    let total = attr("data-images-total");
    assert!(total >= 8, "{total} images");
    assert_eq!(attr("data-images-loaded"), total, "every image loaded");
    // Table I in the page equals the report's text, row by row.
    let table = &dom[dom.find("id=\"table-i\"").unwrap()..];
    let table = &table[..table.find("</table>").unwrap()];
    let page_rows: Vec<Vec<String>> = table
        .split("<tr>")
        .skip(2)
        .map(|r| {
            r.split("<td>")
                .skip(1)
                .map(|c| c[..c.find("</td>").unwrap()].to_string())
                .collect()
        })
        .collect();
    let text_rows: Vec<Vec<String>> = text
        .lines()
        .skip(2)
        .take_while(|l| !l.starts_with('('))
        .map(|l| l.split_whitespace().map(str::to_string).collect())
        .collect();
    assert!(!text_rows.is_empty());
    assert_eq!(page_rows, text_rows);
    // The screenshot is a page, not a blank.
    let shot = s.join("shot.png");
    let o = browser(
        &chromium,
        &[
            &format!("--screenshot={}", shot.display()),
            "--window-size=1200,1600",
            &url,
        ],
    );
    assert!(shot.is_file(), "{}", String::from_utf8_lossy(&o.stderr));
    let (w, _, buf) = png_size(&shot);
    assert_eq!(w, 1200);
    let channels = buf.len() / (1200 * 1600);
    assert!(
        colours(&buf, channels) > 50,
        "the screenshot shows text and figures"
    );
}

#[test]
fn a_picture_of_a_scene_without_a_hand_has_objects_and_a_table_only() {
    let scene = pair_scene("cube", "cylinder", 3);
    let p = Picture::of_scene(&scene);
    let kinds: Vec<PartKind> = p.parts.iter().map(|x| x.kind).collect();
    assert_eq!(
        kinds,
        vec![PartKind::Object(0), PartKind::Object(1), PartKind::Table]
    );
    let (lo, hi) = p.bounds(false);
    assert!(
        lo.z > -1e-3 && hi.z > 0.02,
        "objects rest on the table: {lo} {hi}"
    );
}
