//! `multigrasp hand info [URDF]` and `multigrasp hand fk [URDF] --q ...`: inspect a hand.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::hand::{Drive, HandModel, HandOptions, JointKind, MimicMode};

/// Arguments of `multigrasp hand`.
#[derive(Debug, clap::Args)]
pub struct HandArgs {
    #[command(subcommand)]
    command: HandCommand,
}

#[derive(Debug, clap::Subcommand)]
enum HandCommand {
    /// Joints, limits, degrees of freedom, links and point counts of a hand.
    Info(HandInfoArgs),
    /// Fingertip and keypoint positions for a joint configuration.
    Fk(HandFkArgs),
}

/// Options shared by the hand commands.
#[derive(Debug, clap::Args)]
struct HandSource {
    /// URDF file (default: the built-in Shadow Hand). A `<name>.toml` beside it adds
    /// keypoints and the palm.
    urdf: Option<PathBuf>,
    /// The link whose pose is the free root pose (default: the URDF root).
    #[arg(long)]
    root: Option<String>,
    /// Treat mimic joints as independent degrees of freedom (as synthesis may).
    #[arg(long)]
    independent_mimic: bool,
    /// Lock the wrist joints named by the sidecar at 0.
    #[arg(long)]
    lock_wrist: bool,
}

impl HandSource {
    fn load(&self) -> anyhow::Result<HandModel> {
        let opts = HandOptions {
            root: self.root.clone(),
            lock_wrist: self.lock_wrist,
            mimic: if self.independent_mimic {
                MimicMode::Independent
            } else {
                MimicMode::Coupled
            },
            ..HandOptions::default()
        };
        Ok(match &self.urdf {
            Some(p) => HandModel::load(p, &opts)?,
            None => {
                // Validate the options against the embedded hand with a clear error.
                let file = PathBuf::from("<embedded>/shadow_hand.urdf");
                let spec = crate::hand::HandSpec::parse(
                    &file.with_extension("toml"),
                    crate::hand::SHADOW_SPEC,
                )?;
                HandModel::from_urdf_str(&file, crate::hand::SHADOW_URDF, spec, &opts)?
            }
        })
    }
}

#[derive(Debug, clap::Args)]
struct HandInfoArgs {
    #[command(flatten)]
    source: HandSource,
    /// Penetration points to sample.
    #[arg(long, default_value_t = 1500)]
    points: usize,
    /// Contact candidates per link.
    #[arg(long, default_value_t = 10)]
    contacts_per_link: usize,
}

#[derive(Debug, clap::Args)]
struct HandFkArgs {
    #[command(flatten)]
    source: HandSource,
    /// Joint values in dof order (comma separated), or `zero`, `mid` (middle of each range).
    #[arg(long, default_value = "zero", allow_hyphen_values = true)]
    q: String,
    /// Root position x,y,z (m).
    #[arg(long, default_value = "0,0,0", allow_hyphen_values = true)]
    position: String,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub(super) fn hand(a: HandArgs) -> anyhow::Result<ExitCode> {
    match a.command {
        HandCommand::Info(a) => info(a),
        HandCommand::Fk(a) => fk(a),
    }
}

fn info(a: HandInfoArgs) -> anyhow::Result<ExitCode> {
    let m = a.source.load()?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "hand {} ({})", m.name, m.file.display())?;
    writeln!(
        out,
        "root {}, {} links, {} joints, {} degrees of freedom; state = p (3) + rot6d (6) + q ({}) = {}",
        m.links[0].name,
        m.links.len(),
        m.joints.len(),
        m.dofs.len(),
        m.dofs.len(),
        m.state_len()
    )?;
    writeln!(out)?;
    writeln!(
        out,
        "{:<12} {:<10} {:<28} {:>9} {:>9}  drive",
        "joint", "type", "parent -> child", "lower", "upper"
    )?;
    for j in &m.joints {
        let kind = match j.kind {
            JointKind::Revolute => "revolute",
            JointKind::Continuous => "continuous",
            JointKind::Prismatic => "prismatic",
            JointKind::Fixed => "fixed",
        };
        let drive = match j.drive {
            Drive::Dof(k) => format!("q[{k}]"),
            Drive::Mimic {
                dof,
                multiplier,
                offset,
            } => format!("{multiplier} * q[{dof}] ({}) + {offset}", m.dofs[dof].name),
            Drive::Locked(v) => format!("locked at {v}"),
            Drive::Fixed => "-".to_string(),
        };
        writeln!(
            out,
            "{:<12} {:<10} {:<28} {:>9.4} {:>9.4}  {drive}",
            j.name,
            kind,
            format!("{} -> {}", m.links[j.parent].name, m.links[j.child].name),
            j.lower,
            j.upper
        )?;
    }
    writeln!(out)?;
    let pen = m.penetration_points(a.points);
    let contacts = m.contact_candidates(a.contacts_per_link);
    let (kp, _) = m.keypoint_set();
    writeln!(
        out,
        "{:<14} {:>10} {:>10} {:>9} {:>9}",
        "link", "primitives", "area cm2", "pen pts", "contacts"
    )?;
    for (l, link) in m.links.iter().enumerate() {
        let area: f64 = link.geometry.iter().map(|p| p.shape.area()).sum::<f64>() + 0.0;
        let count = |set: &crate::hand::PointSet| set.link.iter().filter(|&&x| x == l).count();
        writeln!(
            out,
            "{:<14} {:>10} {:>10.2} {:>9} {:>9}",
            link.name,
            link.geometry.len(),
            area * 1e4,
            count(&pen),
            count(&contacts)
        )?;
    }
    writeln!(out)?;
    writeln!(
        out,
        "points: {} penetration, {} contact candidates, {} keypoints; palm {} (palmar {:?})",
        pen.len(),
        contacts.len(),
        kp.len(),
        m.palm_link.map_or("?", |p| m.links[p].name.as_str()),
        [m.palm_normal.x, m.palm_normal.y, m.palm_normal.z]
    )?;
    Ok(ExitCode::SUCCESS)
}

fn parse_list(text: &str, what: &str) -> anyhow::Result<Vec<f64>> {
    text.split(',')
        .map(|v| {
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("{what}: {v:?} is not a number"))?;
            anyhow::ensure!(x.is_finite(), "{what}: {v:?} is not a finite number");
            Ok(x)
        })
        .collect()
}

fn fk(a: HandFkArgs) -> anyhow::Result<ExitCode> {
    let m = a.source.load()?;
    let mut state = m.zero_state();
    let p = parse_list(&a.position, "--position")?;
    anyhow::ensure!(p.len() == 3, "--position needs 3 numbers, got {}", p.len());
    state[..3].copy_from_slice(&p);
    match a.q.as_str() {
        "zero" => {}
        "mid" => {
            for (k, d) in m.dofs.iter().enumerate() {
                state[9 + k] = if d.lower.is_finite() && d.upper.is_finite() {
                    0.5 * (d.lower + d.upper)
                } else {
                    0.0
                };
            }
        }
        list => {
            let q = parse_list(list, "--q")?;
            anyhow::ensure!(
                q.len() == m.dofs.len(),
                "--q needs {} values (dofs: {}), got {}",
                m.dofs.len(),
                m.dofs
                    .iter()
                    .map(|d| d.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                q.len()
            );
            for (k, (v, d)) in q.iter().zip(&m.dofs).enumerate() {
                if *v < d.lower - 1e-9 || *v > d.upper + 1e-9 {
                    eprintln!(
                        "warning: {} = {v} is outside its limits [{}, {}]",
                        d.name, d.lower, d.upper
                    );
                }
                state[9 + k] = *v;
            }
        }
    }
    let mut ws = m.workspace();
    m.forward(&state, &mut ws);
    let (kp, names) = m.keypoint_set();
    let mut world = vec![[0.0; 3]; kp.len()];
    ws.transform(&kp, &mut world);
    let tips: Vec<(String, [f64; 3])> = m
        .leaves()
        .into_iter()
        .map(|l| {
            (
                m.links[l].name.clone(),
                [ws.pos[l].x, ws.pos[l].y, ws.pos[l].z],
            )
        })
        .collect();
    let mut out = std::io::stdout().lock();
    if a.json {
        let v = serde_json::json!({
            "dofs": m.dofs.iter().map(|d| d.name.clone()).collect::<Vec<_>>(),
            "q": state[9..].to_vec(),
            "tips": tips.iter().map(|(n, p)| serde_json::json!({"link": n, "xyz": p})).collect::<Vec<_>>(),
            "keypoints": names.iter().zip(&world).map(|(n, p)| serde_json::json!({"name": n, "xyz": p})).collect::<Vec<_>>(),
        });
        writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    writeln!(out, "fingertips (leaf links, world frame, m):")?;
    for (n, p) in &tips {
        writeln!(out, "  {n:<16} {:>9.5} {:>9.5} {:>9.5}", p[0], p[1], p[2])?;
    }
    writeln!(out, "keypoints:")?;
    for (n, p) in names.iter().zip(&world) {
        writeln!(out, "  {n:<22} {:>9.5} {:>9.5} {:>9.5}", p[0], p[1], p[2])?;
    }
    Ok(ExitCode::SUCCESS)
}
