//! `multigrasp render`: a grasp as a PNG or `.glb`, a contact sheet of the grasps an SQL
//! predicate picks, or the frames of a rollout as a strip or an animated GIF.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};

use crate::store::{Dataset, Snapshot};
use crate::viz::encode::{write_file, write_gif, write_png};
use crate::viz::sheet::{contact_sheet, strip};
use crate::viz::{
    Frame, Grasps, Image, RenderOptions, View, approach_of, camera_for, gltf, render,
    rollout_frames, stages,
};

/// Arguments of `multigrasp render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Dataset directory.
    pub dataset: PathBuf,
    /// The table: any with grasp rows (grasps, a filter's or the generator's output, metrics,
    /// rollouts: their grasps are drawn) or a trajectories table (a rollout's frames).
    #[arg(long)]
    pub table: String,
    /// The grasp to draw (for a trajectories table: the grasp whose rollout to draw).
    /// Without it (and without --where or --grid): the first row in --order-by order.
    #[arg(long)]
    pub id: Option<u64>,
    /// A contact sheet of the rows where this SQL predicate holds, e.g. "q1 > 0.02".
    #[arg(long = "where", value_name = "PREDICATE")]
    pub predicate: Option<String>,
    /// The sheet's tiles, columns x rows (a contact sheet even without --where).
    #[arg(long, value_name = "CxR")]
    pub grid: Option<String>,
    /// Order of the rows, SQL (default: grasp_id), e.g. "q1 DESC": the sheet's tiles, or
    /// which row is drawn when no --id is given.
    #[arg(long, value_name = "SQL")]
    pub order_by: Option<String>,
    /// The column printed under each tile (default: q1, success or energy, the first the
    /// table has).
    #[arg(long, value_name = "COLUMN")]
    pub label: Option<String>,
    /// The rollout attempt (trajectories tables).
    #[arg(long, default_value_t = 0)]
    pub attempt: i32,
    /// Frames in a rollout strip (spread evenly over the recorded samples; a GIF shows all).
    #[arg(long, default_value_t = 6)]
    pub frames: usize,
    /// Output file: .png (default), .gif (rollouts) or .glb (one grasp as glTF 2.0).
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Image size (one grasp), or tile size (sheets and strips), WxH.
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// Camera.
    #[arg(long, value_enum, default_value = "front")]
    pub view: View,
    /// No shadows.
    #[arg(long)]
    pub no_shadows: bool,
    /// Samples per pixel along each axis.
    #[arg(long, default_value_t = 2)]
    pub supersample: usize,
}

fn parse_pair(text: &str, what: &str) -> anyhow::Result<(usize, usize)> {
    let bad = || format!("{what} {text:?}: expected two positive numbers like 640x480");
    let (a, b) = text.split_once(['x', 'X']).with_context(bad)?;
    let (a, b): (usize, usize) = (
        a.trim().parse().with_context(bad)?,
        b.trim().parse().with_context(bad)?,
    );
    if a == 0 || b == 0 || a > 8192 || b > 8192 {
        bail!("{what} {text:?}: each side must be 1..=8192");
    }
    Ok((a, b))
}

pub(super) fn render_cmd(a: RenderArgs) -> anyhow::Result<ExitCode> {
    if a.supersample == 0 || a.supersample > 4 {
        bail!("--supersample {}: must be 1..=4", a.supersample);
    }
    if a.frames == 0 {
        bail!("--frames 0: a strip needs at least one frame");
    }
    let ds = Dataset::open_for_reading(&a.dataset)?;
    let snap = ds.latest()?;
    let entries = stages::table_entries(&snap, &a.table)?;
    let start = Instant::now();
    let out = if entries.iter().all(|t| t.schema == "trajectories") {
        rollout(&a, &ds, &snap)?
    } else if a.id.is_none() && (a.predicate.is_some() || a.grid.is_some()) {
        sheet(&a, &ds, &snap)?
    } else {
        single(&a, &ds, &snap)?
    };
    println!(
        "wrote {} ({:.2} s)",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

fn options(a: &RenderArgs, default: (usize, usize)) -> anyhow::Result<RenderOptions> {
    let (width, height) = match &a.size {
        Some(s) => parse_pair(s, "--size")?,
        None => default,
    };
    Ok(RenderOptions {
        width,
        height,
        shadows: !a.no_shadows,
        supersample: a.supersample,
    })
}

fn extension(p: &Path) -> String {
    p.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

fn single(a: &RenderArgs, ds: &Dataset, snap: &Snapshot) -> anyhow::Result<PathBuf> {
    if a.grid.is_some() {
        bail!("--grid with --id: a contact sheet draws the rows --where picks, not one grasp");
    }
    if let Some(l) = &a.label {
        bail!(
            "--label {l}: the column printed under a contact sheet's tiles (--where or --grid); one grasp has no label"
        );
    }
    let id = chosen_id(a, ds)?;
    let table = stages::grasps_table_of(snap, &a.table)?;
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("{}-{id}.png", file_stem(&table))));
    match extension(&out).as_str() {
        "glb" => {
            let picture = Grasps::load(ds, snap, &table)?.picture(id)?;
            write_file(&out, &gltf::glb(&picture))?
        }
        "png" => {
            let opts = options(a, (640, 480))?;
            write_png(&out, &grasp_image(ds, snap, &a.table, id, a.view, &opts)?)?;
        }
        other => bail!(
            "-o {}: unknown image type {other:?} (use .png or .glb)",
            out.display()
        ),
    }
    Ok(out)
}

/// Grasp `id` of `table` (its hand state in `table` or in the grasps its stage read) drawn
/// from `view`.
pub(crate) fn grasp_image(
    ds: &Dataset,
    snap: &Snapshot,
    table: &str,
    id: u64,
    view: View,
    opts: &RenderOptions,
) -> anyhow::Result<Image> {
    let grasps = Grasps::load(ds, snap, &stages::grasps_table_of(snap, table)?)?;
    tile_of(&grasps, id, view, opts)
}

/// The grasp to draw: --id, or the first row of the table in --order-by order.
fn chosen_id(a: &RenderArgs, ds: &Dataset) -> anyhow::Result<u64> {
    match a.id {
        Some(id) => Ok(id),
        None => stages::select(ds, &a.table, None, a.order_by.as_deref(), None, 1)?
            .first()
            .map(|r| r.0)
            .with_context(|| format!("table {:?} has no rows", a.table)),
    }
}

fn file_stem(table: &str) -> String {
    table.replace(['/', '='], "_")
}

/// The label column for a table: the first of q1, success, energy it has.
fn default_label(snap: &Snapshot, table: &str) -> Option<String> {
    let entries = stages::table_entries(snap, table).ok()?;
    let schema = crate::store::SchemaSet::builtin().get(&entries.first()?.schema)?;
    ["q1", "success", "energy"]
        .into_iter()
        .find(|c| schema.column(c).is_some())
        .map(str::to_string)
}

/// A contact sheet `cols` tiles wide of the grasps `rows` names (ids of `table`'s rows,
/// whose hand states are in `table` or the grasps its stage read), with the id and
/// `label: text` under each tile.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sheet_of(
    ds: &Dataset,
    snap: &Snapshot,
    table: &str,
    rows: &[(u64, Option<String>)],
    label: Option<&str>,
    cols: usize,
    view: View,
    opts: &RenderOptions,
) -> anyhow::Result<Image> {
    let grasps = Grasps::load(ds, snap, &stages::grasps_table_of(snap, table)?)?;
    let mut tiles = Vec::with_capacity(rows.len());
    for (id, text) in rows {
        let caption = match (label, text) {
            (Some(l), Some(t)) => format!("{id}\n{l} {t}"),
            _ => id.to_string(),
        };
        tiles.push((tile_of(&grasps, *id, view, opts)?, caption));
    }
    Ok(contact_sheet(&tiles, cols))
}

fn tile_of(grasps: &Grasps, id: u64, view: View, opts: &RenderOptions) -> anyhow::Result<Image> {
    let picture = grasps.picture(id)?;
    let state = &grasps.row(id)?.state;
    let cam = camera_for(&picture, view, approach_of(&grasps.hand, state), opts);
    Ok(render(&picture, &cam, opts))
}

fn sheet(a: &RenderArgs, ds: &Dataset, snap: &Snapshot) -> anyhow::Result<PathBuf> {
    let grid = match &a.grid {
        Some(g) => parse_pair(g, "--grid")?,
        None => (4, 4),
    };
    let opts = options(a, (320, 240))?;
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("{}-sheet.png", file_stem(&a.table))));
    if extension(&out) != "png" {
        bail!("-o {}: a contact sheet is a .png", out.display());
    }
    let default = default_label(snap, &a.table);
    let label = a.label.as_deref().or(default.as_deref());
    let rows = stages::select(
        ds,
        &a.table,
        a.predicate.as_deref(),
        a.order_by.as_deref(),
        label,
        grid.0 * grid.1,
    )?;
    if rows.is_empty() {
        bail!(
            "no rows of table {:?}{}",
            a.table,
            a.predicate
                .as_ref()
                .map_or("".into(), |p| format!(" where {p}"))
        );
    }
    let img = sheet_of(ds, snap, &a.table, &rows, label, grid.0, a.view, &opts)?;
    write_png(&out, &img)?;
    eprintln!("{} grasps on a {}x{} sheet", rows.len(), grid.0, grid.1);
    Ok(out)
}

/// `count` frames of a rollout spread evenly over its samples (all of them when `count` is
/// at least their number), each labelled with its time, under one camera fitted to the first
/// and last frames together (fitted to the first alone, the hand would rise out of the
/// picture as it lifts).
pub(crate) fn rollout_images(
    frames: &[Frame],
    count: usize,
    view: View,
    opts: &RenderOptions,
) -> Vec<(Image, String)> {
    let mut both = frames[0].picture.clone();
    both.parts
        .extend(frames[frames.len() - 1].picture.parts.iter().cloned());
    let cam = camera_for(&both, view, frames[0].approach, opts);
    let n = count.clamp(1, frames.len());
    (0..n)
        .map(|k| {
            let f = &frames[if n == 1 {
                0
            } else {
                k * (frames.len() - 1) / (n - 1)
            }];
            (render(&f.picture, &cam, opts), format!("t {:.2} s", f.time))
        })
        .collect()
}

fn rollout(a: &RenderArgs, ds: &Dataset, snap: &Snapshot) -> anyhow::Result<PathBuf> {
    let id = chosen_id(a, ds)?;
    let frames = rollout_frames(ds, snap, &a.table, id, a.attempt)?;
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("rollout-{id}-{}.png", a.attempt)));
    let gif = match extension(&out).as_str() {
        "gif" => true,
        "png" => false,
        other => bail!(
            "-o {}: unknown image type {other:?} (use .png or .gif)",
            out.display()
        ),
    };
    let opts = options(a, (320, 240))?;
    let count = if gif { frames.len() } else { a.frames };
    let images = rollout_images(&frames, count, a.view, &opts);
    if gif {
        let step = if frames.len() > 1 {
            (frames[1].time - frames[0].time).max(0.01)
        } else {
            0.1
        };
        let imgs: Vec<Image> = images.into_iter().map(|(i, _)| i).collect();
        write_gif(&out, &imgs, (step * 1000.0) as u32)?;
    } else {
        write_png(&out, &strip(&images))?;
    }
    Ok(out)
}
