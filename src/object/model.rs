//! An object ready for use: its definition compiled into a signed distance, with volume,
//! mass, centre of mass, maximum radius, surface samples and resting poses.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::ObjectError;
use super::bound::{BOUND_CELL, OutsideBound};
use super::mesh::{MeshReport, Repair, TriMesh, read_mesh_file};
use super::rest::{RestPose, analytic_rest_poses, rest_poses};
use super::sdf::VoxelGrid;
use super::shapes::{Sdf, ShapeSpec};
use crate::hand::rpy_to_matrix;

/// Most objects in one placement (the width of the fixed-size columns).
pub const MAX_OBJECTS: usize = 5;

/// Which split an object belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ObjectSplit {
    /// Seen in training.
    #[default]
    Train,
    /// Held out: unseen geometry.
    TestGeometry,
}

impl ObjectSplit {
    /// The name used in tables.
    pub fn as_str(&self) -> &'static str {
        match self {
            ObjectSplit::Train => "train",
            ObjectSplit::TestGeometry => "test_geometry",
        }
    }
}

/// An object as the catalog or a pipeline file defines it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDef {
    /// Unique name.
    pub name: String,
    /// Its shape (metres).
    pub shape: ShapeSpec,
    /// Density (kg/m^3).
    #[serde(default = "default_density")]
    pub density: f64,
    /// Uniform scale applied to the shape.
    #[serde(default = "one")]
    pub scale: f64,
    /// Split.
    #[serde(default)]
    pub split: ObjectSplit,
}

fn default_density() -> f64 {
    500.0
}

fn one() -> f64 {
    1.0
}

/// A compiled object.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// The definition.
    pub def: ObjectDef,
    /// Signed distance in the object frame.
    pub sdf: Sdf,
    /// Volume (m^3).
    pub volume: f64,
    /// Mass (kg).
    pub mass: f64,
    /// Centre of mass in the object frame.
    pub centre: Vector3<f64>,
    /// Inertia tensor about the centre of mass, object frame (kg m^2), of the uniform
    /// density over the object's volume.
    pub inertia: Matrix3<f64>,
    /// Largest distance from the centre of mass to the surface.
    pub radius: f64,
    /// BLAKE3 of the mesh file(s), when the shape has meshes.
    pub mesh_hash: Option<String>,
    /// What the mesh checks found.
    pub mesh_report: Option<MeshReport>,
    /// Surface samples (position, outward normal), object frame, spread evenly.
    pub surface: Vec<(Vector3<f64>, Vector3<f64>)>,
    /// Stable resting poses on a table.
    pub rest: Vec<RestPose>,
    /// Warnings for the user (mesh repairs, implausible sizes), one line each.
    pub warnings: Vec<String>,
    /// Convex decompositions already computed, by their parameters.
    pub(crate) pieces_cache: super::pieces::PiecesCache,
    /// The "surely outside" test of the signed distance, built on first use.
    pub(crate) outside_bound: Arc<OnceLock<OutsideBound>>,
}

impl ObjectModel {
    /// The test that a point (object frame) is surely outside the object, at
    /// [`BOUND_CELL`]: built on first use (a few tens of milliseconds) and shared by every
    /// placement of the object.
    pub fn outside_bound(&self) -> &OutsideBound {
        self.outside_bound
            .get_or_init(|| OutsideBound::new(&self.sdf, BOUND_CELL))
    }
}

/// Grid resolution and sampling used when compiling.
#[derive(Debug, Clone, Copy)]
pub struct CompileOptions {
    /// Mesh SDF grid nodes along the longest side.
    pub grid_resolution: usize,
    /// Surface samples kept (for stability, radius and collision checks).
    pub surface_samples: usize,
    /// What to do with open, non-manifold or inconsistently oriented meshes.
    pub repair: Repair,
}

impl Default for CompileOptions {
    fn default() -> Self {
        CompileOptions {
            grid_resolution: 64,
            surface_samples: 2000,
            repair: Repair::Auto,
        }
    }
}

/// A hand-held object's mesh is between these extents (m); outside, the units are suspect.
const PLAUSIBLE_EXTENT: (f64, f64) = (0.01, 1.0);

impl ObjectDef {
    /// Checks sizes, exponents and scales; `base` resolves relative mesh paths.
    pub fn validate(&self, base: &Path) -> Result<(), ObjectError> {
        let bad = |field: &str, message: String| ObjectError::Invalid {
            object: self.name.clone(),
            field: field.to_string(),
            message,
        };
        if self.name.is_empty() {
            return Err(bad("name", "must not be empty".into()));
        }
        // Combination ids join names with '+': a name with '+' (or spaces, '#') would make
        // two different combinations read the same.
        if let Some(c) = self
            .name
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || "_-.".contains(*c)))
        {
            return Err(bad(
                "name",
                format!("{c:?} is not allowed (letters, digits, '_', '-', '.')"),
            ));
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(bad(
                "scale",
                format!("must be positive, got {}", self.scale),
            ));
        }
        if !(self.density.is_finite() && (10.0..=25_000.0).contains(&self.density)) {
            return Err(bad(
                "density",
                format!(
                    "must be in [10, 25000] kg/m^3 (foam to tungsten), got {}",
                    self.density
                ),
            ));
        }
        validate_shape(&self.shape, "shape", base, &bad)
    }

    /// Compiles the definition (meshes are loaded, checked and sampled into grids).
    pub fn compile(&self, base: &Path, opts: &CompileOptions) -> Result<ObjectModel, ObjectError> {
        self.validate(base)?;
        let mut meshes = Vec::new();
        let inner = compile_shape(&self.shape, base, opts, &mut meshes)?;
        let sdf = if self.scale == 1.0 {
            inner
        } else {
            Sdf::Scale(self.scale, Box::new(inner))
        };
        let seed = crate::math::stage_seed(0, &self.name);
        // A single mesh at the top: exact mass properties and surface samples from it.
        let single_mesh = match (&self.shape, meshes.as_slice()) {
            (ShapeSpec::Mesh { .. }, [(m, _, _)]) => Some(m),
            _ => None,
        };
        let mut warnings = Vec::new();
        for (m, report, _) in &meshes {
            let defects = report.defects();
            if report.repaired {
                warnings.push(format!(
                    "object {:?}: mesh repaired ({}); inside/outside from the winding number",
                    self.name,
                    defects.join(", ")
                ));
            } else if report.flipped {
                warnings.push(format!(
                    "object {:?}: every face of the mesh pointed inward; all {} turned around",
                    self.name, report.reoriented_faces
                ));
            }
            let (lo, hi) = m.bounds();
            let extent = (hi - lo).max() * self.scale;
            if !(PLAUSIBLE_EXTENT.0..=PLAUSIBLE_EXTENT.1).contains(&extent) {
                let hint = if extent > PLAUSIBLE_EXTENT.1 {
                    "millimetres or centimetres? try scale = 0.001 or 0.01"
                } else {
                    "too small for a hand; try a larger scale"
                };
                warnings.push(format!(
                    "object {:?}: the mesh is {extent:.3} m across, implausible for a hand-held object ({hint})",
                    self.name
                ));
            }
        }
        // A repaired mesh's own volume integrals are not trusted (it may be open): its mass
        // properties come from the signed-distance grid like a composite's.
        let exact_mesh = single_mesh.filter(|m| !m.is_repaired());
        let (volume, centre, second) = match exact_mesh {
            Some(m) => {
                let (v, c) = m.volume_and_centroid();
                let (v, c) = (v * self.scale.powi(3), c * self.scale);
                // Second moment about the origin, scaled (length^5), then about the centre.
                let s = m.second_moment() * self.scale.powi(5) - c * c.transpose() * v;
                (v, c, s)
            }
            None => integrate(&sdf),
        };
        let surface = match single_mesh {
            Some(m) => m
                .sample_surface(opts.surface_samples, seed)
                .into_iter()
                .map(|(p, n)| (p * self.scale, n))
                .collect(),
            None => surface_samples(&sdf, opts.surface_samples, seed),
        };
        let radius = surface
            .iter()
            .map(|(p, _)| (p - centre).norm())
            .fold(0.0, f64::max);
        let hull_points: Vec<Vector3<f64>> = match single_mesh {
            Some(m) => m.vertices.iter().map(|v| v * self.scale).collect(),
            None => surface.iter().map(|(p, _)| *p).collect(),
        };
        // Primitives rest in closed form; composites and meshes on their convex hull (meshes
        // on a vertex, exactly; composites refined on their SDF).
        let rest = match analytic_rest_poses(&self.shape, self.scale) {
            Some(r) => r,
            None => rest_poses(
                &hull_points,
                &surface,
                &centre,
                single_mesh.is_none().then_some(&sdf),
            ),
        };
        if rest.is_empty() {
            return Err(ObjectError::Invalid {
                object: self.name.clone(),
                field: "shape".into(),
                message: "found no stable resting pose on a table".into(),
            });
        }
        let mesh_hash = if meshes.is_empty() {
            None
        } else {
            let mut h = blake3::Hasher::new();
            for (_, _, hash) in &meshes {
                h.update(hash.as_bytes());
            }
            Some(if meshes.len() == 1 {
                meshes[0].2.clone()
            } else {
                h.finalize().to_hex().to_string()
            })
        };
        Ok(ObjectModel {
            def: self.clone(),
            sdf,
            volume,
            mass: volume * self.density,
            centre,
            inertia: (Matrix3::identity() * second.trace() - second) * self.density,
            radius,
            mesh_hash,
            mesh_report: meshes.first().map(|(_, r, _)| r.clone()),
            surface,
            rest,
            warnings,
            pieces_cache: Default::default(),
            outside_bound: Default::default(),
        })
    }

    /// Mesh files the shape refers to (resolved against `base`).
    pub fn mesh_files(&self, base: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        collect_meshes(&self.shape, base, &mut out);
        out
    }
}

/// A path from a pipeline file: relative to `base` (left as written when `base` is ".").
pub fn resolve(base: &Path, path: &str) -> PathBuf {
    if base.as_os_str().is_empty() || base == Path::new(".") {
        PathBuf::from(path)
    } else {
        base.join(path)
    }
}

fn collect_meshes(s: &ShapeSpec, base: &Path, out: &mut Vec<PathBuf>) {
    match s {
        ShapeSpec::Mesh { path, .. } => out.push(resolve(base, path)),
        ShapeSpec::Union { parts } | ShapeSpec::SmoothUnion { parts, .. } => {
            for p in parts {
                collect_meshes(p, base, out);
            }
        }
        ShapeSpec::Transform { shape, .. } | ShapeSpec::Scale { shape, .. } => {
            collect_meshes(shape, base, out)
        }
        _ => {}
    }
}

fn validate_shape(
    s: &ShapeSpec,
    at: &str,
    base: &Path,
    bad: &dyn Fn(&str, String) -> ObjectError,
) -> Result<(), ObjectError> {
    let pos = |field: &str, v: f64| -> Result<(), ObjectError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(bad(
                &format!("{at}.{field}"),
                format!("must be positive, got {v}"),
            ))
        }
    };
    let nonneg = |field: &str, v: f64| -> Result<(), ObjectError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(bad(
                &format!("{at}.{field}"),
                format!("must be zero or positive, got {v}"),
            ))
        }
    };
    match s {
        ShapeSpec::Sphere { radius } => pos("radius", *radius),
        ShapeSpec::Box { half_extents } => half_extents
            .iter()
            .try_for_each(|v| pos("half_extents", *v)),
        ShapeSpec::RoundedBox {
            half_extents,
            radius,
        } => {
            half_extents
                .iter()
                .try_for_each(|v| pos("half_extents", *v))?;
            pos("radius", *radius)?;
            if half_extents.iter().any(|h| h <= radius) {
                return Err(bad(
                    &format!("{at}.radius"),
                    "must be smaller than every half extent".into(),
                ));
            }
            Ok(())
        }
        ShapeSpec::Cylinder { radius, height } => {
            pos("radius", *radius)?;
            pos("height", *height)
        }
        ShapeSpec::Capsule { radius, length } => {
            pos("radius", *radius)?;
            nonneg("length", *length)
        }
        ShapeSpec::Ellipsoid { radii } => radii.iter().try_for_each(|v| pos("radii", *v)),
        ShapeSpec::Torus { major, minor } => {
            pos("major", *major)?;
            pos("minor", *minor)?;
            if minor >= major {
                return Err(bad(
                    &format!("{at}.minor"),
                    "must be smaller than major".into(),
                ));
            }
            Ok(())
        }
        ShapeSpec::Cone {
            radius,
            height,
            top_radius,
        } => {
            pos("radius", *radius)?;
            pos("height", *height)?;
            nonneg("top_radius", *top_radius)
        }
        ShapeSpec::Superquadric { radii, e1, e2 } => {
            radii.iter().try_for_each(|v| pos("radii", *v))?;
            for (name, e) in [("e1", e1), ("e2", e2)] {
                if !(e.is_finite() && *e >= 0.1 && *e <= 2.0) {
                    return Err(bad(
                        &format!("{at}.{name}"),
                        format!("must be in [0.1, 2], got {e}"),
                    ));
                }
            }
            Ok(())
        }
        ShapeSpec::Union { parts } | ShapeSpec::SmoothUnion { parts, .. } => {
            if parts.is_empty() {
                return Err(bad(
                    &format!("{at}.parts"),
                    "needs at least one part".into(),
                ));
            }
            if let ShapeSpec::SmoothUnion { k, .. } = s {
                pos("k", *k)?;
            }
            for (i, p) in parts.iter().enumerate() {
                validate_shape(p, &format!("{at}.parts[{i}]"), base, bad)?;
            }
            Ok(())
        }
        ShapeSpec::Transform { xyz, rpy, shape } => {
            if xyz.iter().any(|v| !v.is_finite()) {
                return Err(bad(&format!("{at}.xyz"), "must be finite numbers".into()));
            }
            if rpy.iter().any(|v| !v.is_finite()) {
                return Err(bad(&format!("{at}.rpy"), "must be finite numbers".into()));
            }
            validate_shape(shape, &format!("{at}.shape"), base, bad)
        }
        ShapeSpec::Scale { factor, shape } => {
            pos("factor", *factor)?;
            validate_shape(shape, &format!("{at}.shape"), base, bad)
        }
        ShapeSpec::Mesh { path, scale } => {
            pos("scale", *scale)?;
            let p = resolve(base, path);
            if !p.is_file() {
                return Err(ObjectError::MissingFile { path: p });
            }
            Ok(())
        }
    }
}

fn compile_shape(
    s: &ShapeSpec,
    base: &Path,
    opts: &CompileOptions,
    meshes: &mut Vec<(TriMesh, MeshReport, String)>,
) -> Result<Sdf, ObjectError> {
    Ok(match s {
        ShapeSpec::Sphere { radius } => Sdf::Sphere(*radius),
        ShapeSpec::Box { half_extents } => Sdf::Box(*half_extents),
        ShapeSpec::RoundedBox {
            half_extents,
            radius,
        } => Sdf::RoundedBox(half_extents.map(|h| h - radius), *radius),
        ShapeSpec::Cylinder { radius, height } => Sdf::Cylinder(*radius, 0.5 * height),
        ShapeSpec::Capsule { radius, length } => Sdf::Capsule(*radius, 0.5 * length),
        ShapeSpec::Ellipsoid { radii } => Sdf::Ellipsoid(*radii),
        ShapeSpec::Torus { major, minor } => Sdf::Torus(*major, *minor),
        ShapeSpec::Cone {
            radius,
            height,
            top_radius,
        } => Sdf::Cone(*radius, *top_radius, 0.5 * height),
        ShapeSpec::Superquadric { radii, e1, e2 } => Sdf::Superquadric(*radii, *e1, *e2),
        ShapeSpec::Union { parts } => Sdf::Union(
            parts
                .iter()
                .map(|p| compile_shape(p, base, opts, meshes))
                .collect::<Result<_, _>>()?,
        ),
        ShapeSpec::SmoothUnion { parts, k } => Sdf::SmoothUnion(
            parts
                .iter()
                .map(|p| compile_shape(p, base, opts, meshes))
                .collect::<Result<_, _>>()?,
            *k,
        ),
        ShapeSpec::Transform { xyz, rpy, shape } => Sdf::Transform(
            rpy_to_matrix(*rpy),
            Vector3::from(*xyz),
            Box::new(compile_shape(shape, base, opts, meshes)?),
        ),
        ShapeSpec::Scale { factor, shape } => {
            Sdf::Scale(*factor, Box::new(compile_shape(shape, base, opts, meshes)?))
        }
        ShapeSpec::Mesh { path, scale } => {
            let file = resolve(base, path);
            let bytes = std::fs::read(&file)
                .map_err(|_| ObjectError::MissingFile { path: file.clone() })?;
            let hash = blake3::hash(&bytes).to_hex().to_string();
            let (pos, faces) = read_mesh_file(&file, *scale)?;
            let (mesh, report) = TriMesh::with_repair(&file, pos, faces, opts.repair)?;
            let (lo, hi) = mesh.bounds();
            let margin = 0.1 * (hi - lo).max() + 0.005;
            let grid = VoxelGrid::sample(lo, hi, margin, opts.grid_resolution, &|p| {
                mesh.signed_distance(p).0
            });
            meshes.push((mesh, report, hash));
            Sdf::Grid(Arc::new(grid))
        }
    })
}

/// Volume, centre of mass and second moment about the centre (the integral of
/// (x - c)(x - c)^T over the volume) by integrating the occupancy clamp(1/2 - d/h) over a grid
/// of cells of size h (anti-aliased, so errors shrink with h squared on smooth surfaces).
pub fn integrate(sdf: &Sdf) -> (f64, Vector3<f64>, Matrix3<f64>) {
    let (lo, hi) = sdf.bounds();
    let n = 96usize;
    let ext = hi - lo;
    let h = ext.max() / n as f64;
    let counts = [
        (ext.x / h).ceil() as usize + 1,
        (ext.y / h).ceil() as usize + 1,
        (ext.z / h).ceil() as usize + 1,
    ];
    let mut vol = 0.0;
    let mut m1 = Vector3::zeros();
    let mut m2 = Matrix3::zeros();
    for k in 0..counts[2] {
        for j in 0..counts[1] {
            for i in 0..counts[0] {
                let p = lo + Vector3::new(i as f64 + 0.5, j as f64 + 0.5, k as f64 + 0.5) * h
                    - Vector3::repeat(0.5 * h);
                let occ = (0.5 - sdf.distance(&p) / h).clamp(0.0, 1.0);
                vol += occ;
                m1 += p * occ;
                m2 += p * p.transpose() * occ;
            }
        }
    }
    let cell = h * h * h;
    if vol <= 0.0 {
        return (0.0, Vector3::zeros(), Matrix3::zeros());
    }
    let c = m1 / vol;
    // Each cell's own second moment (h^2/12 per axis) is added to its point mass.
    let own = Matrix3::identity() * (h * h / 12.0);
    let second = (m2 / vol - c * c.transpose() + own) * (vol * cell);
    (vol * cell, c, second)
}

/// `n` points on the zero level set, spread evenly: candidates drawn in a thin band around
/// the surface, projected onto it along the gradient, then thinned by farthest-point
/// sampling. Deterministic for a seed.
pub fn surface_samples(sdf: &Sdf, n: usize, seed: u64) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    let (lo, hi) = sdf.bounds();
    let ext = hi - lo;
    let band = 0.02 * ext.max();
    let mut rng = crate::math::Rng::new(seed);
    let want = 4 * n;
    let mut cand: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::with_capacity(want);
    let mut tries = 0usize;
    while cand.len() < want && tries < want * 2000 {
        tries += 1;
        let mut p = Vector3::new(
            lo.x + ext.x * rng.uniform(),
            lo.y + ext.y * rng.uniform(),
            lo.z + ext.z * rng.uniform(),
        );
        let (d, _) = sdf.eval(&p);
        if d.abs() > band {
            continue;
        }
        for _ in 0..6 {
            let (d, g) = sdf.eval(&p);
            let gn = g.norm();
            if gn < 1e-12 || d.abs() < 1e-9 {
                break;
            }
            p -= g * (d / (gn * gn));
        }
        let (d, g) = sdf.eval(&p);
        if d.abs() < 1e-6 && g.norm() > 1e-12 {
            cand.push((p, g.normalize()));
        }
    }
    farthest_point_sampling(&cand, n)
}

/// Greedy farthest-point subset of `n` points (starting from the first).
pub fn farthest_point_sampling(
    points: &[(Vector3<f64>, Vector3<f64>)],
    n: usize,
) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    if points.len() <= n {
        return points.to_vec();
    }
    let mut chosen = Vec::with_capacity(n);
    let mut dist = vec![f64::INFINITY; points.len()];
    let mut cur = 0usize;
    for _ in 0..n {
        chosen.push(points[cur]);
        let c = points[cur].0;
        let mut best = (0usize, -1.0);
        for (i, (p, _)) in points.iter().enumerate() {
            let d = (p - c).norm_squared();
            if d < dist[i] {
                dist[i] = d;
            }
            if dist[i] > best.1 {
                best = (i, dist[i]);
            }
        }
        cur = best.0;
    }
    chosen
}

/// `n` surface points with normals for the learned models: a farthest-point subset of the
/// object's surface samples when it has enough, else fresh samples; deterministic.
pub fn object_point_cloud(m: &ObjectModel, n: usize, seed: u64) -> Vec<([f64; 3], [f64; 3])> {
    let pts = if m.surface.len() >= n {
        farthest_point_sampling(&m.surface, n)
    } else {
        surface_samples(&m.sdf, n, seed)
    };
    pts.into_iter()
        .map(|(p, q)| ([p.x, p.y, p.z], [q.x, q.y, q.z]))
        .collect()
}
